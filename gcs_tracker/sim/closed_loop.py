"""Offline closed loop: the tracking core against the nonlinear truth model, many runs at once.

No network, no clock, no sleeping: time advances in fixed control steps ``dt`` (0.1 s,
the MPC's step). Per step, for a batch of ``B`` Monte-Carlo runs at once:

1. **GPS fixes.** Every ``1 / gps_rate_hz`` seconds each target's true position (and
   its true speed and course, as a receiver reports them) is sampled, optionally with
   Gaussian noise, and *delivered* ``gps_latency_s`` later, at the first control step at
   or after the arrival time, all of a step's fixes in one ``TrackingCycle.add_fixes``. A
   fix the estimator refuses is counted in ``SessionRecord.bad_fixes`` and changes nothing.
2. **Controller.** The controller sees what a real one sees: the delivered fixes and the
   vehicle's observed position, velocity and attitude (truth, converted from the truth
   model's NED/aerospace frame to the paper's frame by :mod:`gcs_tracker.frames`). It
   predicts particles at fix arrivals, plans, runs the MPC and the rejection, and returns
   an attitude and thrust command (paper frame).
3. **Truth.** The command goes through :mod:`gcs_tracker.frames` to the truth model
   (:func:`sim_vehicle.dynamics.step`, batch-vectorised), which advances every run by
   ``dt``.
4. **Metrics from the truth.** Which true target positions lie inside the *true* camera
   footprint (the exact projection of the tilted frustum, :func:`camera.image_coords`);
   rejected targets count as outside (section 3.4.2).

The controller is :class:`gcs_tracker.core.tracking_cycle.TrackingCycle` over all runs
at once, the same cycle the live :class:`gcs_tracker.core.tracker.Tracker` runs for one
vehicle. Its stored predictions reach one fix interval beyond the horizon
(``E = 1 / gps_rate_hz``).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
import numpy.typing as npt
from threadpoolctl import threadpool_limits

from gcs_tracker import frames
from gcs_tracker.core.camera import frame_centre_m, image_coords, in_frame
from gcs_tracker.core.params import CameraParams, TrackerParams
from gcs_tracker.core.tracking_cycle import TrackingCycle
from gcs_tracker.errors import ConfigError
from gcs_tracker.sim.metrics import mean_frame_error_m, summarize, tilt_rad, tilt_statistics
from gcs_tracker.sim.scenarios import Scenario
from sim_vehicle import dynamics
from sim_vehicle.dynamics import HexParams
from sim_vehicle.wind import WindParams, WindState, advance_wind, initial_wind, wind_ned_m_s

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]


@dataclass(frozen=True)
class SimConfig:
    """Settings of an offline session (the tracker's own parameters are in ``params``).

    Attributes
    ----------
    params : TrackerParams
        Camera, altitude range, estimator, MPC weights, rejection. The control step is
        ``params.horizon.dt_s``.
    duration_s : float
        Session length (300 s).
    gps_rate_hz : float
        Fix rate of every target's receiver (1 Hz).
    gps_noise_m : float
        Standard deviation of the position noise per axis (0: exact fixes).
    gps_speed_noise_m_s, gps_course_noise_rad : float
        Noise on the reported speed and course.
    gps_latency_s : float
        Delay from a fix's GPS time to its delivery to the tracker.
    report_speed_course : bool
        Pass the receiver's speed and course with each fix (else the estimator derives
        them from positions).
    start_offset_m : tuple of float
        Vehicle start position (east, north) relative to the targets' initial centroid.
    start_alt_m : float
        Vehicle start altitude (hovering, level).
    hex : HexParams
        Truth-model parameters.
    wind : WindParams, optional
        Steady wind with Gauss-Markov gusts acting on the truth model (None: still air).
        Each run's gusts come from its own generator.
    link_delay_s : float
        One-way delay of the vehicle link, both ways, in whole control steps (rounded):
        the controller sees the vehicle as it was that long ago, and its command reaches
        the vehicle that much later (a level hover command until the first arrives).
    delay_compensation : bool
        Tell the controller the delay (it predicts its state over it, as the live tracker
        does with the measured delay); False flies the delay blind.
    """

    params: TrackerParams = field(default_factory=TrackerParams)
    duration_s: float = 300.0
    gps_rate_hz: float = 1.0
    gps_noise_m: float = 0.0
    gps_speed_noise_m_s: float = 0.0
    gps_course_noise_rad: float = 0.0
    gps_latency_s: float = 0.0
    report_speed_course: bool = True
    start_offset_m: tuple[float, float] = (0.0, 0.0)
    start_alt_m: float = 20.0
    hex: HexParams = field(default_factory=HexParams)
    wind: WindParams | None = None
    link_delay_s: float = 0.0
    delay_compensation: bool = True

    def __post_init__(self) -> None:
        if not (self.duration_s > 0 and math.isfinite(self.duration_s)):
            raise ConfigError(f"duration_s must be finite and > 0, got {self.duration_s!r}")
        if not self.gps_rate_hz > 0:
            raise ConfigError(f"gps_rate_hz must be > 0, got {self.gps_rate_hz!r}")
        for name in (
            "gps_noise_m",
            "gps_speed_noise_m_s",
            "gps_course_noise_rad",
            "gps_latency_s",
            "link_delay_s",
        ):
            if not getattr(self, name) >= 0:
                raise ConfigError(f"{name} must be >= 0, got {getattr(self, name)!r}")
        if not self.start_alt_m >= 0:
            raise ConfigError(f"start_alt_m must be >= 0, got {self.start_alt_m!r}")

    @property
    def dt_s(self) -> float:
        return self.params.horizon.dt_s

    @property
    def n_steps(self) -> int:
        return round(self.duration_s / self.dt_s)

    @property
    def link_delay_steps(self) -> int:
        return round(self.link_delay_s / self.dt_s)


def target_label(j: int) -> str:
    """How a rejection reason names target ``j`` of a run."""
    return f"target{j:03d}"


@dataclass(frozen=True)
class SessionRecord:
    """One run's truth history, sampled at the start of every control step (``N`` samples).

    Attributes
    ----------
    t_s : ndarray, shape (N,)
    vehicle_pos_m, vehicle_vel_m_s : ndarray, shape (N, 3)
        True ENU position (z = altitude) and velocity.
    phi_rad, theta_rad : ndarray, shape (N,)
        True attitude in the paper's frame.
    thrust01 : ndarray, shape (N,)
        True normalised thrust (0.5 hovers level).
    cmd_phi_rad, cmd_theta_rad, cmd_thrust : ndarray, shape (N,)
        The controller's command (paper frame, T = 0 hovers).
    planned_z_m : ndarray, shape (N,)
    planned_xy_m : ndarray, shape (N, 2)
    target_pos_m : ndarray, shape (N, T, 2)
        True target positions.
    in_frame : ndarray of bool, shape (N, T)
        Inside the true camera footprint and not rejected.
    rejected : ndarray of bool, shape (N, T)
    rejections : tuple of (t_s, target)
    reasons : tuple of str
    rogue_indices : tuple of int
    camera : CameraParams
    source : str
        The recording the targets were made from.
    bad_fixes : int
        Fixes the estimator refused.
    metrics : dict
        :func:`gcs_tracker.sim.metrics.summarize` of this run, plus ``p95_tilt_deg``,
        ``tilt_over_40_s`` (:func:`~gcs_tracker.sim.metrics.tilt_statistics`) and
        ``mean_frame_error_m`` (:func:`~gcs_tracker.sim.metrics.mean_frame_error_m`).
    """

    t_s: FloatArray
    vehicle_pos_m: FloatArray
    vehicle_vel_m_s: FloatArray
    phi_rad: FloatArray
    theta_rad: FloatArray
    thrust01: FloatArray
    cmd_phi_rad: FloatArray
    cmd_theta_rad: FloatArray
    cmd_thrust: FloatArray
    planned_z_m: FloatArray
    planned_xy_m: FloatArray
    target_pos_m: FloatArray
    in_frame: BoolArray
    rejected: BoolArray
    rejections: tuple[tuple[float, int], ...]
    reasons: tuple[str, ...]
    rogue_indices: tuple[int, ...]
    camera: CameraParams
    source: str
    bad_fixes: int
    metrics: dict[str, Any]


@dataclass(frozen=True)
class _Delivery:
    """The fixes that arrive at one control step, every target's, as the cycle takes them.

    Fix ``i`` is run ``run[i]``'s for target ``target[i]``, in the order of arrival (run,
    fix, then target).
    """

    run: npt.NDArray[np.intp]
    target: npt.NDArray[np.intp]
    t_fix_s: FloatArray
    pos_m: FloatArray  # (K, 2)
    speed_m_s: FloatArray | None  # None: not reported
    cog_rad: FloatArray | None


def _deliveries(
    scenarios: Sequence[Scenario], sim: SimConfig, rngs: Sequence[np.random.Generator]
) -> dict[int, _Delivery]:
    """Every run's fixes grouped by the control step at which they arrive.

    The noise comes from each run's own generator, drawn before the loop.
    """
    by_step: dict[int, list[tuple[int, int]]] = {}  # step -> [(run, fix index)]
    t_fix, pos, speed, cog = [], [], [], []
    dt = sim.dt_s
    for b, sc in enumerate(scenarios):
        rng = rngs[b]
        fx = sc.fixes(sim.gps_rate_hz, sim.gps_noise_m, sim.gps_latency_s, rng)
        s = fx.speed_m_s
        c = fx.cog_rad
        if sim.gps_speed_noise_m_s > 0:
            s = np.maximum(s + rng.normal(0.0, sim.gps_speed_noise_m_s, s.shape), 0.0)
        if sim.gps_course_noise_rad > 0:
            c = (c + rng.normal(0.0, sim.gps_course_noise_rad, c.shape)) % (2.0 * math.pi)
        t_fix.append(fx.t_fix_s)
        pos.append(fx.pos_m)
        speed.append(s)
        cog.append(c)
        # delivered at the first control step at or after the arrival time
        steps = np.ceil(fx.t_rx_s / dt - 1e-9).astype(np.int64)
        for m, k in enumerate(steps.tolist()):
            if k < sim.n_steps:
                by_step.setdefault(k, []).append((b, m))
    n_t = scenarios[0].n_targets
    first = np.cumsum([0] + [t.size for t in t_fix])  # each run's first fix, all runs flat
    flat_t = np.concatenate(t_fix)
    flat_pos = np.concatenate([p.transpose(1, 0, 2) for p in pos])  # (fixes, T, 2)
    flat_v, flat_c = (np.concatenate([a.T for a in arrs]) for arrs in (speed, cog))  # (fixes, T)
    out = {}
    for k, arrivals in by_step.items():
        bm = np.array(arrivals, dtype=np.intp)
        i = first[bm[:, 0]] + bm[:, 1]
        out[k] = _Delivery(
            run=np.repeat(bm[:, 0], n_t),
            target=np.tile(np.arange(n_t, dtype=np.intp), bm.shape[0]),
            t_fix_s=np.repeat(flat_t[i], n_t),
            pos_m=flat_pos[i].reshape(-1, 2),
            speed_m_s=flat_v[i].ravel() if sim.report_speed_course else None,
            cog_rad=flat_c[i].ravel() if sim.report_speed_course else None,
        )
    return out


def simulate_batch(
    scenarios: Sequence[Scenario],
    sim: SimConfig,
    rngs: Sequence[np.random.Generator],
) -> list[SessionRecord]:
    """Simulate ``B = len(scenarios)`` sessions at once; one record per scenario.

    Parameters
    ----------
    scenarios : sequence of Scenario
        Same number of targets ``T`` in each.
    sim : SimConfig
    rngs : sequence of numpy.random.Generator
        One per run, its only randomness (fix noise first, then the particles): a run's
        result does not depend on the other runs of the batch.

    Returns
    -------
    list of SessionRecord
    """
    if not scenarios:
        raise ConfigError("simulate_batch needs at least one scenario")
    n_t = scenarios[0].n_targets
    if any(sc.n_targets != n_t for sc in scenarios):
        raise ConfigError("all scenarios of a batch must have the same number of targets")
    if len(rngs) != len(scenarios):
        raise ConfigError(f"need one generator per scenario: {len(rngs)} for {len(scenarios)}")
    # small matrix products: BLAS threads only contend (a 2-core machine ran 10x slower)
    with threadpool_limits(limits=1, user_api="blas"):
        return _simulate_batch(scenarios, sim, rngs)


def _simulate_batch(
    scenarios: Sequence[Scenario],
    sim: SimConfig,
    rngs: Sequence[np.random.Generator],
) -> list[SessionRecord]:
    n_t = scenarios[0].n_targets
    params = sim.params
    cam = params.camera
    dt = sim.dt_s
    n = sim.n_steps
    n_b = len(scenarios)
    t_grid: FloatArray = dt * np.arange(n, dtype=np.float64)
    truth = np.stack([sc.sample(t_grid).transpose(1, 0, 2) for sc in scenarios])  # (B, N, T, 2)
    fixes = _deliveries(scenarios, sim, rngs)
    gusts: list[tuple[np.random.Generator, WindState]] = []
    if sim.wind is not None:
        for rng in rngs:  # a gust stream per run, seeded from the run's generator
            g = np.random.default_rng(int(rng.integers(2**63)))
            gusts.append((g, initial_wind(1, sim.wind, g)))
    ctrl = TrackingCycle(params, n_t, rngs, prediction_cache_s=1.0 / sim.gps_rate_hz)

    start_xy = truth[:, 0].mean(axis=1) + np.asarray(sim.start_offset_m)
    state = dynamics.hover_state(n_b, sim.start_alt_m, sim.hex)
    start_enu = np.column_stack([start_xy, np.full(n_b, sim.start_alt_m)])
    state = replace(state, pos_ned_m=frames.enu_to_ned(start_enu))  # hovering there, level

    rec_pos = np.empty((n_b, n, 3))
    rec_vel = np.empty((n_b, n, 3))
    rec_phi = np.empty((n_b, n))
    rec_theta = np.empty((n_b, n))
    rec_thrust01 = np.empty((n_b, n))
    rec_tilt = np.empty((n_b, n))
    rec_cmd = np.empty((n_b, n, 3))
    rec_plan_z = np.empty((n_b, n))
    rec_plan_xy = np.empty((n_b, n, 2))
    rec_rej = np.empty((n_b, n, n_t), dtype=np.bool_)
    bad_fixes = np.zeros(n_b, dtype=np.int64)
    decisions: list[list[tuple[float, int, str]]] = [[] for _ in range(n_b)]
    n_d = sim.link_delay_steps
    d_s = n_d * dt if sim.delay_compensation else 0.0  # the delay the controller is told
    seen: deque[tuple[FloatArray, ...]] = deque(maxlen=n_d + 1)  # observations in flight
    sent: deque[tuple[FloatArray, ...]] = deque(maxlen=n_d + 1)  # commands in flight
    level = frames.paper_to_mavlink_attitude_array(np.zeros(n_b), np.zeros(n_b), np.zeros(n_b))

    for k in range(n):
        t = float(t_grid[k])
        fx = fixes.get(k)
        if fx is not None:  # a refused fix (code != 0) is counted and changes nothing
            v, c = fx.speed_m_s, fx.cog_rad
            codes = ctrl.add_fixes(fx.run, fx.target, fx.t_fix_s, fx.pos_m, v, c)
            np.add.at(bad_fixes, fx.run[codes != 0], 1)
        pos = frames.ned_to_enu(state.pos_ned_m)
        vel = frames.ned_to_enu(state.vel_ned_m_s)
        phi, theta, _ = frames.mavlink_to_paper_attitude_array(
            state.roll_rad, state.pitch_rad, state.thrust01
        )
        seen.append((pos, vel, phi, theta))
        o_pos, o_vel, o_phi, o_theta = seen[0]  # what the link delivers now
        out = ctrl.step(t, o_pos, o_vel, o_phi, o_theta, obs_age_s=d_s, cmd_delay_s=d_s)
        for r in out.rejections:
            decisions[r.run].append((t, r.target, r.decision.reason_for(target_label(r.target))))
        rec_pos[:, k] = pos
        rec_vel[:, k] = vel
        rec_phi[:, k] = phi
        rec_theta[:, k] = theta
        rec_thrust01[:, k] = state.thrust01
        rec_tilt[:, k] = tilt_rad(state.roll_rad, state.pitch_rad)
        cmd = out.command
        rec_cmd[:, k, 0] = cmd.phi_rad
        rec_cmd[:, k, 1] = cmd.theta_rad
        rec_cmd[:, k, 2] = cmd.thrust
        rec_plan_z[:, k] = out.z_plan_m
        rec_plan_xy[:, k] = out.plan_xy_m[:, 0]
        rec_rej[:, k] = ctrl.rejected
        sent.append(frames.paper_to_mavlink_attitude_array(cmd.phi_rad, cmd.theta_rad, cmd.thrust))
        roll_c, pitch_c, thrust01_c = sent[0] if len(sent) > n_d else level
        wind = None
        if sim.wind is not None:
            wind = np.concatenate([wind_ned_m_s(ws, sim.wind) for _, ws in gusts])
            gusts = [(g, advance_wind(ws, dt, sim.wind, g)) for g, ws in gusts]
        state = dynamics.step(state, roll_c, pitch_c, thrust01_c, dt, sim.hex, wind)

    # truth: targets inside the true (tilted) footprint at every sample, all at once;
    # rejected targets count as outside from their rejection on (section 3.4.2)
    rec_in = in_frame(image_coords(truth, rec_pos, rec_phi, rec_theta, cam))  # (B, N, T)
    rejected_at_s = np.full((n_b, n_t), np.inf)
    for b in range(n_b):
        for t_r, j, _ in decisions[b]:
            rejected_at_s[b, j] = min(rejected_at_s[b, j], t_r)
    met = summarize(
        t_grid, rec_in, rec_pos[..., 2], rec_tilt, rec_thrust01, rejected_at_s=rejected_at_s
    ).to_dict()
    met["p95_tilt_deg"], met["tilt_over_40_s"] = (
        a.tolist() for a in tilt_statistics(rec_tilt, t_grid)
    )
    centre = frame_centre_m(rec_pos, rec_phi, rec_theta, cam)
    met["mean_frame_error_m"] = mean_frame_error_m(centre, rec_plan_xy, t_grid).tolist()
    records = []
    for b, sc in enumerate(scenarios):
        rec = SessionRecord(
            t_s=t_grid,
            vehicle_pos_m=rec_pos[b],
            vehicle_vel_m_s=rec_vel[b],
            phi_rad=rec_phi[b],
            theta_rad=rec_theta[b],
            thrust01=rec_thrust01[b],
            cmd_phi_rad=rec_cmd[b, :, 0],
            cmd_theta_rad=rec_cmd[b, :, 1],
            cmd_thrust=rec_cmd[b, :, 2],
            planned_z_m=rec_plan_z[b],
            planned_xy_m=rec_plan_xy[b],
            target_pos_m=truth[b],
            in_frame=rec_in[b] & ~rec_rej[b],
            rejected=rec_rej[b],
            rejections=tuple((t_r, j) for t_r, j, _ in decisions[b]),
            reasons=tuple(r for _, _, r in decisions[b]),
            rogue_indices=() if sc.rogue is None else (int(sc.rogue),),
            camera=cam,
            source=sc.source,
            bad_fixes=int(bad_fixes[b]),
            metrics={k: (v[b]) for k, v in met.items()},
        )
        records.append(rec)
    return records


def simulate(scenario: Scenario, sim: SimConfig, rng: np.random.Generator) -> SessionRecord:
    """One session (a batch of one, with ``rng`` as its generator)."""
    return simulate_batch([scenario], sim, [rng])[0]
