"""``gcs-tracker bench``: timings of the numeric core (a benchmark, not a test).

Measures, on one core (BLAS limited to one thread, see below):

- particle prediction (eq. 2.1-2.3) in ns per particle-step for 5 targets x 1000
  particles x 51 horizon points (and 50 targets), fix ages spread over one 1 Hz fix
  interval as in a 10 Hz planning loop;
- the plan's summary of a prediction (``predict_summary``: particle means and the
  particles at each later ``t + H``, 11 offsets as between 1 Hz fixes) in ns per
  particle and output point (``t + j dt``, not quadrature node), 5 and 50 targets;
- one MPC step in microseconds: the paper's precomputed gain (eq. 2.27) and the
  constrained MPC (DAQP, warm-started, as in the loop; ``mpc_qp_step_us``);
- one full planning cycle in ms: every target's prediction (its summary, as at a fix),
  the trajectory (eq. 2.7-2.8) and the default controller's MPC step;
- with ``--sim``: CPU seconds per offline closed-loop session (:func:`time_sessions`), a
  batch of the rejection study's walking sessions through the tracking cycle.

Every figure is the median of repeated runs. ``--json`` prints one JSON object.

BLAS threads: the measurements run inside ``threadpoolctl.threadpool_limits(1)``, and
``OPENBLAS_NUM_THREADS`` (and friends) default to 1 before numpy is first imported;
``blas_threads`` in the output reports the limit in effect.
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import statistics  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable  # noqa: E402
from dataclasses import dataclass  # noqa: E402

import numpy as np  # noqa: E402
from threadpoolctl import threadpool_info, threadpool_limits  # noqa: E402

from gcs_tracker.core.constrained_mpc import ConstrainedMpc  # noqa: E402
from gcs_tracker.core.mpc import MpcTables, build_mpc, mpc_gain_step  # noqa: E402
from gcs_tracker.core.params import TrackerParams  # noqa: E402
from gcs_tracker.core.particle_predictor import predict_particles  # noqa: E402
from gcs_tracker.core.prediction_summary import PredictionSummary, predict_summary  # noqa: E402
from gcs_tracker.core.target_estimator import ParticleInputs  # noqa: E402
from gcs_tracker.core.trajectory import Plan, plan_trajectory, reference_vector  # noqa: E402
from gcs_tracker.flags import add_flags, parser  # noqa: E402

N_PARTICLES = 1000
SEED = 20260


@dataclass(frozen=True)
class Repeats:
    """How many timed runs, and calls per run for the sub-millisecond steps."""

    predict: int
    mpc_calls: int
    qp_calls: int
    runs: int


FULL = Repeats(predict=31, mpc_calls=2000, qp_calls=200, runs=15)
QUICK = Repeats(predict=2, mpc_calls=20, qp_calls=5, runs=2)


def _median_s(fn: Callable[[], object], runs: int, calls: int = 1) -> float:
    """Median over ``runs`` of the mean wall time of ``calls`` calls, in seconds."""
    fn()  # warm-up: caches, allocator, lazy set-up
    times = []
    for _ in range(runs):
        t0 = time.perf_counter()
        for _ in range(calls):
            fn()
        times.append((time.perf_counter() - t0) / calls)
    return statistics.median(times)


def synthetic_inputs(n_targets: int, rng: np.random.Generator, t_now_s: float) -> ParticleInputs:
    """Targets spread over a few hundred metres with walker-to-car statistics.

    Fix ages are spread over [0, 1) s: a 10 Hz planning loop between 1 Hz fixes.
    """
    speed = rng.uniform(1.5, 18.0, n_targets)
    mean = np.column_stack(
        [
            rng.normal(0.0, 0.5, n_targets),  # a_lat
            rng.normal(0.0, 0.3, n_targets),  # a_lon
            speed,
            rng.uniform(0.0, 2 * np.pi, n_targets),
        ]
    )
    std = np.column_stack(
        [
            rng.uniform(0.05, 0.5, n_targets),
            rng.uniform(0.05, 0.5, n_targets),
            0.1 * speed,
            rng.uniform(0.02, 0.2, n_targets),
        ]
    )
    return ParticleInputs(
        pos_m=rng.uniform(-200.0, 200.0, (n_targets, 2)),
        t_fix_s=t_now_s - rng.uniform(0.0, 1.0, n_targets),
        mean=mean,
        std=std,
    )


def _bench_predict(n_targets: int, params: TrackerParams, reps: Repeats) -> float:
    rng = np.random.default_rng(SEED)
    inputs = synthetic_inputs(n_targets, rng, t_now_s=1000.0)
    h = params.horizon

    def run() -> object:
        return predict_particles(inputs, 1000.0, h, N_PARTICLES, rng)

    seconds = _median_s(run, reps.predict)
    return seconds / (n_targets * N_PARTICLES * h.n_points) * 1e9


def _bench_summary(n_targets: int, params: TrackerParams, reps: Repeats) -> float:
    rng = np.random.default_rng(SEED)
    inputs = synthetic_inputs(n_targets, rng, t_now_s=1000.0)
    h = params.horizon
    n_offsets = 11  # the t + H of the 10 steps between 1 Hz fixes, and the fix's own

    def run() -> object:
        return predict_summary(inputs, 1000.0, h, N_PARTICLES, rng, n_offsets=n_offsets)

    seconds = _median_s(run, reps.predict)
    return seconds / (n_targets * N_PARTICLES * (h.n_points + n_offsets - 1)) * 1e9


def _plan(
    summary: PredictionSummary, params: TrackerParams, active: np.ndarray | None = None
) -> Plan:
    """The plan (eq. 2.7) from a fresh prediction's summary, every target active."""
    ends = summary.endpoints_m[:, :, 0]  # (T, P, 2): the particles at t + H
    act = np.ones(ends.shape[0], bool) if active is None else active
    return plan_trajectory(
        summary.mean_m, ends.min(axis=1), ends.max(axis=1), act, params.camera, params.altitude
    )


def _mpc_case(
    params: TrackerParams, tables: MpcTables
) -> tuple[MpcTables, np.ndarray, np.ndarray, float]:
    """A representative state and reference (hover at 100 m, 20 m off the plan)."""
    rng = np.random.default_rng(SEED)
    inputs = synthetic_inputs(5, rng, t_now_s=0.0)
    plan = _plan(predict_summary(inputs, 0.0, params.horizon, 200, rng), params)
    y_ref = reference_vector(plan, params.camera, params.horizon)
    x_k = np.zeros(11)
    x_k[3:6] = [float(plan.xy_m[0, 0]) + 20.0, float(plan.xy_m[0, 1]), 100.0]
    return tables, x_k, y_ref, 100.0


def _bench_mpc(params: TrackerParams, tables: MpcTables, reps: Repeats) -> tuple[float, float]:
    tables, x_k, y_ref, z = _mpc_case(params, tables)

    def gain() -> object:
        return mpc_gain_step(tables, x_k, y_ref, z)

    gain_us = _median_s(gain, reps.runs, reps.mpc_calls) * 1e6
    qp = ConstrainedMpc(tables, params.vehicle, params.altitude, 1)
    # a slowly moving reference, as in the loop, so warm starts are realistic
    step = np.zeros(tables.ny)
    shifts = [np.tile(step + np.eye(tables.ny)[0] * 0.05 * k, tables.n_steps) for k in range(8)]
    state = {"k": 0}

    def qp_step() -> object:
        state["k"] = (state["k"] + 1) % len(shifts)
        return qp.solve(x_k[None], (y_ref + shifts[state["k"]])[None], [z])

    qp_us = _median_s(qp_step, reps.runs, reps.qp_calls) * 1e6
    return gain_us, qp_us


def _bench_cycle(n_targets: int, params: TrackerParams, tables: MpcTables, reps: Repeats) -> float:
    rng = np.random.default_rng(SEED)
    inputs = synthetic_inputs(n_targets, rng, t_now_s=1000.0)
    active = np.ones(n_targets, bool)
    x_k = np.zeros(11)
    x_k[5] = 100.0
    qp = ConstrainedMpc(tables, params.vehicle, params.altitude, 1)

    def cycle() -> object:  # the default controller (params.mpc_mode)
        summary = predict_summary(inputs, 1000.0, params.horizon, N_PARTICLES, rng)
        plan = _plan(summary, params, active)
        y_ref = reference_vector(plan, params.camera, params.horizon)
        if params.mpc_mode == "qp":
            return qp.solve(x_k[None], y_ref[None], [float(plan.z_m)])
        return mpc_gain_step(tables, x_k, y_ref, float(plan.z_m))

    return _median_s(cycle, reps.runs) * 1e3


def run_benchmarks(quick: bool = False) -> dict[str, float | int | str]:
    """All figures, as one flat dictionary (the ``--json`` object)."""
    reps = QUICK if quick else FULL
    params = TrackerParams()
    with threadpool_limits(limits=1, user_api="blas"):
        blas = sorted(
            {str(i.get("num_threads")) for i in threadpool_info() if i.get("user_api") == "blas"}
        )
        tables = build_mpc(params)
        gain_us, qp_us = _bench_mpc(params, tables, reps)
        res: dict[str, float | int | str] = {
            "predict_ns_per_particle_step": _bench_predict(5, params, reps),
            "predict_ns_per_particle_step_50_targets": _bench_predict(50, params, reps),
            "summary_ns_per_particle_node": _bench_summary(5, params, reps),
            "summary_ns_per_particle_node_50_targets": _bench_summary(50, params, reps),
            "mpc_gain_step_us": gain_us,
            "mpc_qp_step_us": qp_us,
            "cycle_ms_5_targets": _bench_cycle(5, params, tables, reps),
            "cycle_ms_50_targets": _bench_cycle(50, params, tables, reps),
        }
    res.update(
        particles_per_target=N_PARTICLES,
        horizon_points=params.horizon.n_points,
        blas_threads=",".join(blas) or "no BLAS found",
        quick=int(quick),
    )
    return res


def time_sessions(
    n_runs: int = 35,
    duration_s: float = 300.0,
    n_particles: int = 200,
    seed: int = 1,
    config_index: int = 0,
) -> dict[str, float | int | str]:
    """CPU seconds per session of one batch of walking sessions.

    The runs are those of the rejection study's configuration ``config_index`` (walking
    targets with the rogue, 200 m ceiling; 0 = gimbaled without rejection), simulated as
    one batch (:func:`gcs_tracker.sim.closed_loop.simulate_batch`, BLAS on one thread),
    on the real traces where they are available.
    """
    from gcs_tracker.sim import studies
    from gcs_tracker.sim.closed_loop import SimConfig, simulate_batch
    from gcs_tracker.sim.scenarios import recordings

    cfg = studies.study_configs("rejection")[config_index]
    traces = recordings(cfg.target_kind)
    scenarios = [
        studies.scenario_for_run(cfg, seed, r, traces or (), duration_s) for r in range(n_runs)
    ]
    rngs = [studies.particle_generator(seed, config_index, r) for r in range(n_runs)]
    sim = SimConfig(params=cfg.tracker_params(n_particles), duration_s=duration_s)
    cpu0, wall0 = time.process_time(), time.perf_counter()
    records = simulate_batch(scenarios, sim, rngs)
    cpu, wall = time.process_time() - cpu0, time.perf_counter() - wall0
    return {
        "cpu_s_per_session": cpu / n_runs,
        "wall_s_per_session": wall / n_runs,
        "runs": n_runs,
        "duration_s": duration_s,
        "particles": n_particles,
        "config": f"{cfg.camera}, rejection={cfg.rejection}, {cfg.target_kind}",
        "source": records[0].source,
        "mean_out_of_frame_pct": float(np.mean([r.metrics["out_of_frame_pct"] for r in records])),
    }


def build_sim_parser() -> argparse.ArgumentParser:
    """The options of ``gcs-tracker bench --sim``."""
    p = parser(
        "gcs-tracker bench --sim",
        "CPU seconds per offline closed-loop session, one batch of the rejection study's runs.",
    )
    add_flags(
        p,
        ["--sim", "--runs", "--duration-s", "--particles", "--seed", "--study-config", "--json"],
        {"--seed": 1, "--particles": 200},
    )
    return p


def _sim_main(argv: list[str]) -> int:
    args = build_sim_parser().parse_args(argv)
    res = time_sessions(args.runs, args.duration_s, args.particles, args.seed, args.study_config)
    if args.json:
        print(json.dumps(res))
    else:
        print(
            f"{res['runs']} x {res['duration_s']:.0f} s sessions ({res['config']}, "
            f"{res['particles']} particles, {res['source']}): "
            f"{res['cpu_s_per_session']:.3f} s CPU per session "
            f"({res['wall_s_per_session']:.3f} s wall)"
        )
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The options of ``gcs-tracker bench``."""
    p = parser(
        "gcs-tracker bench",
        "Timings of the numeric core on one core (a benchmark, not a test).",
        epilog="gcs-tracker bench --service [--n-targets 5 50 ...]: fix-to-setpoint latency "
        "and setpoint jitter through a real Mosquitto and UDP to sim-vehicle. "
        "gcs-tracker bench --sim [--runs 35 --duration-s 300 ...]: CPU seconds per offline "
        "closed-loop session.",
    )
    add_flags(p, ["--json", "--quick", "--service", "--sim"])
    return p


def main(argv: list[str]) -> int:
    if "--service" in argv:
        # the live service's benchmark (real broker + UDP); imported lazily: asyncio, MQTT
        from gcs_tracker.tools import latency_bench

        return latency_bench.main([a for a in argv if a != "--service"])
    if "--sim" in argv:
        return _sim_main(argv)
    args = build_parser().parse_args(argv)
    res = run_benchmarks(quick=args.quick)
    if args.json:
        print(json.dumps(res))
        return 0
    print(f"numeric core, one core (BLAS threads: {res['blas_threads']}), medians")
    print(f"  {N_PARTICLES} particles per target, {res['horizon_points']} horizon points")
    print(
        f"  prediction, 5 targets     {res['predict_ns_per_particle_step']:8.2f} ns/particle-step"
    )
    print(
        f"  prediction, 50 targets    "
        f"{res['predict_ns_per_particle_step_50_targets']:8.2f} ns/particle-step"
    )
    print(
        f"  summary, 5 targets        {res['summary_ns_per_particle_node']:8.2f} ns/particle-node"
    )
    print(
        f"  summary, 50 targets       "
        f"{res['summary_ns_per_particle_node_50_targets']:8.2f} ns/particle-node"
    )
    print(f"  MPC step, gain (eq. 2.27) {res['mpc_gain_step_us']:8.2f} us")
    print(f"  MPC step, constrained QP  {res['mpc_qp_step_us']:8.2f} us")
    print(f"  planning cycle, 5 targets {res['cycle_ms_5_targets']:8.2f} ms")
    print(f"  planning cycle, 50 targets{res['cycle_ms_50_targets']:8.2f} ms")
    return 0
