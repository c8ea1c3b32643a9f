"""Simulated hexcopter autopilot: a MAVLink peer for gcs-tracker (never imports gcs_tracker).

``sim_vehicle.dynamics`` is the batch-vectorised nonlinear truth model; the autopilot,
its MAVLink endpoint and the truth log run it in (scaled) real time behind ``sim-vehicle``.
"""

__all__: list[str] = []
