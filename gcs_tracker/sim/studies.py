"""The paper's trade studies (section 3.4): Table 3.2, Fig. 3.5 and Fig. 3.7, reproduced.

A study is a list of configurations (:class:`StudyConfig`); each configuration is run
``runs`` times on random scenarios from the real GPS traces, in fixed-size chunks of
runs that are simulated together as one batch (:func:`closed_loop.simulate_batch`).
Chunks are independent tasks for :func:`runner.run_tasks` (local processes or Dask).

Reproducibility: run ``r`` of a study with seed ``s`` uses the scenario drawn from
``SeedSequence([s, r])``, the same for every configuration of the study (common random
numbers: the gimbaled and the fixed camera, with and without rejection, see *the same
runs*, so their differences are paired); the particle noise of a chunk comes from
``SeedSequence([s, config_index, first_run, 1])``. Chunks never depend on the number of
workers or on the scheduler, so the output is a function of the seed alone.

Paper settings (docs/MODEL.md, "Simulation set-up"): 5 targets per run from one recording
of the chosen kind; 300 s sessions; 1 Hz fixes; H = 5 s; dt = 0.1 s.

- ``rejection`` (Table 3.2): walking targets plus one rogue whose heading is turned by
  150-180 deg (either sign) against the group, z_max 200 m, FOV 70 deg, buffer 0, both
  cameras, rejection off and on.
- ``buffer`` (Fig. 3.5): buffer 0-50 %, no rejection, z_max 1000 m, walk/bike/car, both
  cameras, FOV 70 deg.
- ``fov`` (Fig. 3.7): walking targets, buffer 0, no rejection, z_max 1000 m, FOV 30-110 deg.
- ``hard`` (beyond the paper): bikes and cars, both cameras, with and without the
  standard rogue, buffer 0, FOV 70 deg, rejection on, z_max 200 and 1000 m; its JSON rows
  carry exactly :data:`HARD_KEYS`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, replace
from typing import Any

import numpy as np

from gcs_tracker.core.params import (
    AltitudeParams,
    CameraParams,
    EstimatorParams,
    RejectionParams,
    TrackerParams,
)
from gcs_tracker.errors import ConfigError
from gcs_tracker.sim.closed_loop import SimConfig, simulate_batch
from gcs_tracker.sim.metrics import tilt_rad, time_average
from gcs_tracker.sim.runner import run_tasks
from gcs_tracker.sim.scenarios import Scenario, make_scenario
from gcs_tracker.sim.traces import Trace

STUDIES = ("rejection", "buffer", "fov", "hard")
BUFFERS = (0.0, 0.1, 0.2, 0.3, 0.4, 0.5)
FOVS_DEG = (30.0, 50.0, 70.0, 90.0, 110.0)
METRICS = (
    "out_of_frame_pct",
    "normalized_flight_time_pct",
    "mean_altitude_m",
    "mean_tilt_deg",
    "peak_altitude_m",
    "time_to_frame_all_s",
    "n_rejections",
    "rogue_rejected",
    "lean_only_flight_time_pct",
    "climb_rate_m_s",
    "p95_tilt_deg",
    "tilt_over_40_s",
    "mean_frame_error_m",
)
#: metrics whose largest value over the runs a row also carries, as ``<metric>_max``
MAX_METRICS = ("tilt_over_40_s", "peak_altitude_m")
#: the keys of a row of ``hard.json``
HARD_KEYS = (
    "camera",
    "target_kind",
    "rogue",
    "z_max_m",
    "runs",
    "seed",
    "out_of_frame_pct",
    "normalized_flight_time_pct",
    "mean_altitude_m",
    "mean_tilt_deg",
    "p95_tilt_deg",
    "tilt_over_40_s_max",
    "peak_altitude_m_max",
)


@dataclass(frozen=True)
class StudyConfig:
    """One configuration (one row of a study's output)."""

    study: str
    camera: str  # "gimbaled" | "fixed"
    rejection: bool
    target_kind: str
    buffer: float
    fov_deg: float
    z_max_m: float
    rogue: bool

    def tracker_params(self, n_particles: int) -> TrackerParams:
        """The TrackerParams of this configuration (every other parameter at its default)."""
        fov = math.radians(self.fov_deg)
        return TrackerParams(
            camera=CameraParams(
                gimbaled=self.camera == "gimbaled", fov_h_rad=fov, fov_v_rad=fov, buffer=self.buffer
            ),
            altitude=replace(AltitudeParams(), z_max_m=self.z_max_m),
            estimator=replace(EstimatorParams(), n_particles=n_particles),
            rejection=replace(RejectionParams(), enabled=self.rejection),
        )


def study_configs(study: str) -> list[StudyConfig]:
    """The configurations of one study, in the order of the paper's table or figure."""
    cams = ("gimbaled", "fixed")
    if study == "rejection":
        return [
            StudyConfig(study, cam, rej, "walk", 0.0, 70.0, 200.0, True)
            for cam in cams
            for rej in (False, True)
        ]
    if study == "buffer":
        return [
            StudyConfig(study, cam, False, kind, b, 70.0, 1000.0, False)
            for kind in ("walk", "bike", "car")
            for cam in cams
            for b in BUFFERS
        ]
    if study == "fov":
        return [
            StudyConfig(study, cam, False, "walk", 0.0, fov, 1000.0, False)
            for cam in cams
            for fov in FOVS_DEG
        ]
    if study == "hard":
        return [
            StudyConfig(study, cam, True, kind, 0.0, 70.0, z_max, rogue)
            for kind in ("bike", "car")
            for cam in cams
            for rogue in (False, True)
            for z_max in (200.0, 1000.0)
        ]
    raise ConfigError(f"unknown study {study!r}; expected one of {STUDIES}")


@dataclass(frozen=True)
class ChunkTask:
    """A batch of runs of one configuration: everything a worker needs, picklable."""

    config: StudyConfig
    config_index: int
    run_indices: tuple[int, ...]
    seed: int
    sim: SimConfig
    n_particles: int
    traces: tuple[Trace, ...]


def scenario_for_run(
    config: StudyConfig, seed: int, run: int, traces: Sequence[Trace], duration_s: float
) -> Scenario:
    """Run ``run``'s scenario: ``scenarios.make_scenarios(kind, n, seed)[run]`` for any n."""
    rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(run,)))
    return make_scenario(
        config.target_kind, rng, duration_s=duration_s, rogue=config.rogue, traces=traces
    )


def particle_generator(seed: int, config_index: int, run: int) -> np.random.Generator:
    """The generator of run ``run`` of configuration ``config_index`` (fix noise, particles)."""
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(run, 1 + config_index)))


def run_chunk(task: ChunkTask) -> list[dict[str, Any]]:
    """Simulate one chunk of runs as one batch; per-run metrics in ``run_indices`` order."""
    cfg = task.config
    scenarios = [
        scenario_for_run(cfg, task.seed, r, task.traces, task.sim.duration_s)
        for r in task.run_indices
    ]
    rngs = [particle_generator(task.seed, task.config_index, r) for r in task.run_indices]
    sim = replace(task.sim, params=cfg.tracker_params(task.n_particles))
    records = simulate_batch(scenarios, sim, rngs)
    out = []
    for rec in records:
        m = dict(rec.metrics)
        # what the flight time is made of: the lean alone (thrust 1/cos(tilt) times hover)
        # and the net climb rate (held against the vertical drag c_dz')
        tilt = tilt_rad(rec.phi_rad, rec.theta_rad)
        m["lean_only_flight_time_pct"] = float(100.0 / time_average(1.0 / np.cos(tilt), rec.t_s))
        z = rec.vehicle_pos_m[:, 2]
        m["climb_rate_m_s"] = float((z[-1] - z[0]) / (rec.t_s[-1] - rec.t_s[0]))
        m["n_rejections"] = len(rec.rejections)
        m["rogue_rejected"] = float(
            any(j in rec.rogue_indices for _, j in rec.rejections) if rec.rogue_indices else np.nan
        )
        m["bad_fixes"] = rec.bad_fixes
        m["source"] = rec.source
        out.append(m)
    return out


def _mean_se(values: Sequence[float]) -> tuple[float, float]:
    a = np.asarray(values, dtype=np.float64)
    a = a[np.isfinite(a)]
    if a.size == 0:
        return math.nan, math.nan
    se = float(a.std(ddof=1) / math.sqrt(a.size)) if a.size > 1 else math.nan
    return float(a.mean()), se


def aggregate(config: StudyConfig, runs: list[dict[str, Any]], seed: int) -> dict[str, Any]:
    """One output row: the configuration's settings, then mean and standard error per metric."""
    row: dict[str, Any] = {k: v for k, v in asdict(config).items() if k not in ("study",)}
    row["runs"] = len(runs)
    row["seed"] = seed
    for m in METRICS:
        mean, se = _mean_se([r.get(m, math.nan) for r in runs])
        row[m] = mean
        row[m + "_se"] = se
    for m in MAX_METRICS:
        finite = [v for v in (float(r.get(m, math.nan)) for r in runs) if math.isfinite(v)]
        row[m + "_max"] = max(finite) if finite else math.nan
    row["per_run"] = {m: [r.get(m, math.nan) for r in runs] for m in METRICS}
    row["per_run"]["source"] = [str(r.get("source", "")) for r in runs]
    return row


def json_rows(study: str, rows: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """The rows as stored in ``<study>.json``: no ``per_run``; ``hard``: :data:`HARD_KEYS`."""
    if study == "hard":
        return [{k: r[k] for k in HARD_KEYS} for r in rows]
    return [{k: v for k, v in r.items() if k != "per_run"} for r in rows]


def session_settings(sim: SimConfig, params: TrackerParams) -> dict[str, float]:
    """What every session of a row ran with; the report states it from the row."""
    return {
        "duration_s": sim.duration_s,
        "gps_rate_hz": sim.gps_rate_hz,
        "horizon_s": params.horizon.horizon_s,
        "dt_s": params.horizon.dt_s,
        "n_particles": params.estimator.n_particles,
    }


#: the session settings a row records (:func:`session_settings`), as reports state them
_SESSION_TEXT: tuple[tuple[str, str], ...] = (
    ("duration_s", "{} s sessions"),
    ("gps_rate_hz", "{} Hz GPS fixes"),
    ("horizon_s", "H = {} s"),
    ("dt_s", "dt = {} s"),
    ("n_particles", "{} particles per target"),
)


def session_text(rows: Sequence[Mapping[str, Any]]) -> str:
    """The session settings the rows ran with (every distinct value; "not recorded" if absent)."""
    parts = []
    for key, text in _SESSION_TEXT:
        values = sorted({float(r[key]) for r in rows if key in r})
        shown = " / ".join(f"{v:g}" for v in values)
        parts.append(text.format(shown) if values else f"{key} not recorded")
    return ", ".join(parts)


def run_study(
    study: str,
    runs: int,
    seed: int,
    *,
    traces_by_kind: dict[str, list[Trace]],
    sim: SimConfig | None = None,
    n_particles: int = 200,
    chunk_runs: int = 35,
    workers: int | None = None,
    scheduler: str | None = None,
    progress: bool = True,
) -> list[dict[str, Any]]:
    """Run every configuration of ``study`` ``runs`` times; one aggregated row per configuration.

    Parameters
    ----------
    study : {"rejection", "buffer", "fov", "hard"}
    runs : int
        Monte-Carlo runs per configuration (35 in the paper).
    seed : int
        The study's seed (the output is a function of it).
    traces_by_kind : dict
        Real traces per target kind (``traces.load_catalogue(kind)``).
    sim : SimConfig, optional
        Session settings (duration, GPS rate, noise, latency); its ``params`` are
        replaced per configuration.
    n_particles : int
        Particles per target (200).
    chunk_runs : int
        Runs simulated together as one batch (a task).
    workers, scheduler : see :func:`runner.run_tasks`.
    progress : bool
        Show a progress bar.

    Returns
    -------
    list of dict
        One row per configuration: its settings, the session settings
        (:func:`session_settings`), then mean and standard error per metric.
    """
    if runs < 1:
        raise ConfigError(f"runs must be >= 1, got {runs}")
    if chunk_runs < 1:
        raise ConfigError(f"chunk_runs must be >= 1, got {chunk_runs}")
    configs = study_configs(study)
    base = sim if sim is not None else SimConfig()
    tasks: list[ChunkTask] = []
    for ci, cfg in enumerate(configs):
        if not traces_by_kind.get(cfg.target_kind):
            raise ConfigError(f"no traces of kind {cfg.target_kind!r} for the {study} study")
        for start in range(0, runs, chunk_runs):
            idx = tuple(range(start, min(start + chunk_runs, runs)))
            tasks.append(
                ChunkTask(
                    cfg, ci, idx, seed, base, n_particles, tuple(traces_by_kind[cfg.target_kind])
                )
            )
    results = run_tasks(
        run_chunk,
        tasks,
        weights=[len(t.run_indices) for t in tasks],
        workers=workers,
        scheduler=scheduler,
        progress=progress,
        desc=f"{study} study",
    )
    per_config: list[list[dict[str, Any]]] = [[] for _ in configs]
    for task, res in zip(tasks, results, strict=True):
        per_config[task.config_index].extend(res)
    return [
        aggregate(cfg, res, seed) | session_settings(base, cfg.tracker_params(n_particles))
        for cfg, res in zip(configs, per_config, strict=True)
    ]
