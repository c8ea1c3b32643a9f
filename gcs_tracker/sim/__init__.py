"""Offline simulation: target data (real traces, synthetic tracks, scenarios), the
paper's metrics, and the closed-loop Monte-Carlo runs.

- :mod:`gcs_tracker.sim.trace_readers`, :mod:`gcs_tracker.sim.trace_cleaning` and
  :mod:`gcs_tracker.sim.traces`: GPS track readers (GPX, FIT, barefoot JSON, CSV/JSON),
  cleaning, resampling, and the catalogue of real traces (shipped in data/traces, more
  via ``GCS_TRACKER_TRACES``);
- :mod:`gcs_tracker.sim.generator`: synthetic walk/bike/car tracks from a seed;
- :mod:`gcs_tracker.sim.scenarios`: five perturbed targets (+ an optional rogue) per run;
- :mod:`gcs_tracker.sim.metrics`: out-of-frame, normalised flight time, altitude, tilt.

Submodules are imported explicitly; this package imports nothing on its own.
"""
