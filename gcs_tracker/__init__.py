"""gcs-tracker: keep several moving ground targets in one multirotor's camera frame.

Layers (checked by import-linter, see pyproject.toml):

- :mod:`gcs_tracker.core` -- the paper's algorithm as pure numpy functions (no I/O).
- :mod:`gcs_tracker.sim` -- offline closed-loop Monte-Carlo simulation and trade studies.
- :mod:`gcs_tracker.service` -- the real-time asyncio service (MQTT in, MAVLink out).
"""

__version__ = "0.1.0"
