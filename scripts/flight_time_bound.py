"""Flight-time bound of the buffer study's bike and car rows (buffer 0, z_max 1000 m).

Runs the study's sessions (same seed, runs and random streams as ``gcs-tracker study
buffer``) and prints, per configuration, the flight time (%) of:

- ``oracle now``: the least nadir path framing the true targets at every instant
  (:func:`gcs_tracker.sim.flight_bound.oracle_path`), flown by the truth model;
- ``oracle t+H``: the same, framing the truth H ahead;
- ``oracle, tilted frame`` (fixed camera): the body-fixed camera's tilted frame at the
  steady lean the group's speed needs
  (:func:`gcs_tracker.sim.flight_bound.fixed_camera_oracle_path`), on the fixes' 1 s grid;
- ``rule alt``: the group's path at the altitude today's rule asks (every particle at
  t + H framed, through the tracker's altitude ramp);
- ``measured``: the sessions' own thrust;

then the altitudes over time (oracle, oracle at t + H, plan, vehicle) and the thrust
budget of the flown sessions (:func:`gcs_tracker.sim.flight_bound.thrust_budget`).

    .venv/bin/python scripts/flight_time_bound.py --seed 1 --runs 35
"""

from __future__ import annotations

import argparse
from dataclasses import replace

import numpy as np

from gcs_tracker.sim.closed_loop import SimConfig, simulate_batch
from gcs_tracker.sim.flight_bound import (
    SMOOTH_S,
    fixed_camera_oracle_path,
    flight_time_pct,
    oracle_path,
    path_thrust01,
    ramped_altitude_m,
    thrust_budget,
)
from gcs_tracker.sim.metrics import tilt_rad
from gcs_tracker.sim.studies import particle_generator, scenario_for_run, study_configs
from gcs_tracker.sim.traces import scan_catalogue

SNAP_S = (30.0, 60.0, 120.0, 180.0, 240.0, 299.9)


def _row(kind: str, camera: str, seed: int, runs: int) -> None:
    configs = study_configs("buffer")
    ci, cfg = next(
        (i, c)
        for i, c in enumerate(configs)
        if c.target_kind == kind and c.camera == camera and c.buffer == 0.0
    )
    traces = scan_catalogue(kind).require().traces
    base = SimConfig()
    params = cfg.tracker_params(200)
    sim = replace(base, params=params)
    scenarios = [scenario_for_run(cfg, seed, r, traces, sim.duration_s) for r in range(runs)]
    rngs = [particle_generator(seed, ci, r) for r in range(runs)]
    recs = simulate_batch(scenarios, sim, rngs)
    t = recs[0].t_s
    truth = np.stack([r.target_pos_m for r in recs])  # (B, N, T, 2)
    hexp = sim.hex
    horizon_s = params.horizon.horizon_s
    cam, alt = params.camera, params.altitude
    now_pos, now_need = oracle_path(t, truth, cam, alt, sim.start_alt_m)
    h_pos, h_need = oracle_path(t, truth, cam, alt, sim.start_alt_m, lead_s=horizon_s)
    plan_z = np.stack([r.planned_z_m for r in recs])
    rule_pos = h_pos.copy()
    rule_pos[..., 2] = ramped_altitude_m(
        t, plan_z, params.horizon, alt, sim.start_alt_m, cam.gimbaled
    )

    def ft(pos: np.ndarray, steady: bool = False) -> float:
        th = path_thrust01(t, pos, hexp, SMOOTH_S, with_acceleration=not steady)
        return float(np.mean(flight_time_pct(t, th, hexp)))

    vel = np.stack([r.vehicle_vel_m_s for r in recs])
    tilt = np.stack([tilt_rad(r.phi_rad, -r.theta_rad) for r in recs])
    thrust = np.stack([r.thrust01 for r in recs])
    budget = {k: float(np.mean(v)) for k, v in thrust_budget(t, vel, tilt, thrust, hexp).items()}
    measured = float(np.mean([r.metrics["normalized_flight_time_pct"] for r in recs]))
    oof = float(np.mean([r.metrics["out_of_frame_pct"] for r in recs]))
    span = t[-1] - t[0]
    climb = {
        "oracle now": float(np.mean(now_pos[:, -1, 2] - sim.start_alt_m) / span),
        "oracle t+H": float(np.mean(h_pos[:, -1, 2] - sim.start_alt_m) / span),
        "rule alt": float(np.mean(rule_pos[:, -1, 2] - sim.start_alt_m) / span),
        "measured": float(np.mean([r.vehicle_pos_m[-1, 2] - r.vehicle_pos_m[0, 2] for r in recs]))
        / span,
    }
    print(f"\n### {kind}, {camera} (seed {seed}, {runs} runs; out of frame {oof:.1f} %)\n")
    print("| path | flight time % | steady (no accel.) % | net climb m/s | end alt m |")
    print("|---|---|---|---|---|")
    for name, pos in (("oracle now", now_pos), ("oracle t+H", h_pos), ("rule alt", rule_pos)):
        end = float(np.mean(pos[:, -1, 2]))
        print(f"| {name} | {ft(pos):.1f} | {ft(pos, True):.1f} | {climb[name]:.2f} | {end:.0f} |")
    if camera == "fixed":  # the tilted frame at the steady lean, on the 1 s grid of the fixes
        every = round(1.0 / sim.dt_s)
        t1, truth1 = t[::every], truth[:, ::every]
        f_pos, _ = fixed_camera_oracle_path(t1, truth1, cam, alt, sim.start_alt_m, hexp)
        n_pos, _ = oracle_path(t1, truth1, cam, alt, sim.start_alt_m)
        f_ft, f_st, n_ft, n_st = (
            float(np.mean(flight_time_pct(t1, path_thrust01(t1, q, hexp, SMOOTH_S, acc), hexp)))
            for q in (f_pos, n_pos)
            for acc in (True, False)
        )
        f_end = float(np.mean(f_pos[:, -1, 2]))
        print(
            f"| oracle, tilted frame (1 s grid; nadir there {n_ft:.1f} / {n_st:.1f}) | "
            f"{f_ft:.1f} | {f_st:.1f} | {(f_end - sim.start_alt_m) / span:.2f} | {f_end:.0f} |"
        )
    end_meas = float(np.mean([r.vehicle_pos_m[-1, 2] for r in recs]))
    print(
        f"| measured | {measured:.1f} | {budget['steady']:.1f} | {climb['measured']:.2f} | "
        f"{end_meas:.0f} |"
    )
    print("\nAltitude (m, mean over runs): t s | oracle now | oracle t+H | plan | vehicle")
    veh_z = np.stack([r.vehicle_pos_m[:, 2] for r in recs])
    for s in SNAP_S:
        k = int(np.argmin(np.abs(t - s)))
        print(
            f"  {t[k]:6.1f} | {now_need[:, k].mean():6.0f} | {h_need[:, k].mean():6.0f} | "
            f"{plan_z[:, k].mean():6.0f} | {veh_z[:, k].mean():6.0f}"
        )
    late = t > 30.0
    cover = float(np.mean(plan_z[:, late] >= h_need[:, late] - 1e-6) * 100.0)
    excess = float(np.mean(plan_z[:, late] - h_need[:, late]))
    print(
        f"  plan >= oracle t+H on {cover:.1f} % of samples after 30 s; mean excess {excess:.0f} m"
    )
    lean_group = ft(np.concatenate([now_pos[..., :2], np.full_like(now_pos[..., :1], 100.0)], -1))
    print(
        "Thrust budget (flight time %): measured {measured:.1f}; hover(1+0.06 vz)/cos(tilt) "
        "{tilt_climb:.1f}; steady at the vehicle's velocity {steady:.1f}; lean alone "
        "{lean_alone:.1f}; lean from drag at the vehicle's speed {speed_lean:.1f}; ".format(
            **budget
        )
        + f"lean the group's path needs (level) {lean_group:.1f}"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--runs", type=int, default=35)
    parser.add_argument("--kind", choices=("bike", "car"), nargs="*", default=["bike", "car"])
    parser.add_argument(
        "--camera", choices=("gimbaled", "fixed"), nargs="*", default=["gimbaled", "fixed"]
    )
    args = parser.parse_args()
    for kind in args.kind:
        for camera in args.camera:
            _row(kind, camera, args.seed, args.runs)


if __name__ == "__main__":
    main()
