"""Seeded sessions give pinned metrics: a change to the numerics cannot pass silently.

The values below were produced by the code before the per-step speed-ups (commit
4d4c24e) and must stay as they are (to 1e-9) under any change that only makes the loop
faster. A change that is meant to alter the controller's or the planner's behaviour
changes them on purpose: regenerate them with ``python tests/test_seeded_sessions.py``
and say so in the commit.

The cases cover the constrained MPC with the fixed camera and the rejection of a rogue,
the gimbaled camera with a link delay, a steady wind and noisy, late fixes (the delay
compensation and the offset-free state), and the paper's gain mode.
"""

from __future__ import annotations

import json
import sys
from dataclasses import replace
from typing import Any

import pytest

from gcs_tracker.sim.closed_loop import SimConfig, simulate_batch
from gcs_tracker.sim.scenarios import recordings
from gcs_tracker.sim.studies import ChunkTask, particle_generator, run_chunk, scenario_for_run
from gcs_tracker.sim.studies import study_configs as configs
from sim_vehicle.wind import WindParams

KEYS = (
    "out_of_frame_pct",
    "normalized_flight_time_pct",
    "mean_altitude_m",
    "mean_tilt_deg",
    "peak_altitude_m",
    "p95_tilt_deg",
    "tilt_over_40_s",
    "mean_frame_error_m",
    "time_to_frame_all_s",
)


def _run(case: str) -> list[dict[str, Any]]:
    """The per-run metrics of one case (real traces, seed 1)."""
    traces = tuple(recordings("walk") or ())
    if case == "fixed_rejection":  # rejection study row 3: fixed camera, rejection on
        cfg = configs("rejection")[3]
        out = run_chunk(ChunkTask(cfg, 3, (0, 2), 1, SimConfig(duration_s=120.0), 100, traces))
        return [{k: r[k] for k in (*KEYS, "n_rejections", "rogue_rejected")} for r in out]
    if case == "gimbaled_delay_wind":  # row 0 flown over a 0.2 s link, in wind, noisy fixes
        cfg = configs("rejection")[0]
        sim = SimConfig(
            duration_s=90.0, link_delay_s=0.2, wind=WindParams(), gps_noise_m=2.0,
            gps_speed_noise_m_s=0.3, gps_course_noise_rad=0.05, gps_latency_s=0.35,
        )  # fmt: skip
        out = run_chunk(ChunkTask(cfg, 0, (1, 3), 1, sim, 100, traces))
        return [{k: r[k] for k in KEYS} for r in out]
    assert case == "fixed_gain"  # row 2 (fixed, no rejection) with the paper's gain
    cfg = configs("rejection")[2]
    params = replace(cfg.tracker_params(100), mpc_mode="gain")
    runs = (0, 1)
    scenarios = [scenario_for_run(cfg, 1, r, traces, 90.0) for r in runs]
    rngs = [particle_generator(1, 2, r) for r in runs]
    recs = simulate_batch(scenarios, SimConfig(params=params, duration_s=90.0), rngs)
    return [{k: rec.metrics[k] for k in KEYS} for rec in recs]


#: produced by ``python tests/test_seeded_sessions.py`` on the code of commit 4d4c24e
PINNED: dict[str, list[dict[str, float]]] = {
    "fixed_rejection": [
        {
            "out_of_frame_pct": 22.860717264386988,
            "normalized_flight_time_pct": 94.78873386717277,
            "mean_altitude_m": 88.34774158789382,
            "mean_tilt_deg": 8.536014185887908,
            "peak_altitude_m": 185.69449728446975,
            "p95_tilt_deg": 37.99999999999417,
            "tilt_over_40_s": 0.0,
            "mean_frame_error_m": 32.23747236298941,
            "time_to_frame_all_s": 0.0,
            "n_rejections": 1,
            "rogue_rejected": 1.0,
        },
        {
            "out_of_frame_pct": 19.50792326939116,
            "normalized_flight_time_pct": 96.61206887970908,
            "mean_altitude_m": 87.83642298747888,
            "mean_tilt_deg": 8.101555284396852,
            "peak_altitude_m": 184.49105764144022,
            "p95_tilt_deg": 37.99428251452206,
            "tilt_over_40_s": 0.0,
            "mean_frame_error_m": 28.354135725153238,
            "time_to_frame_all_s": 0.0,
            "n_rejections": 1,
            "rogue_rejected": 1.0,
        },
    ],
    "gimbaled_delay_wind": [
        {
            "out_of_frame_pct": 0.0,
            "normalized_flight_time_pct": 87.83949555476806,
            "mean_altitude_m": 98.97396514336836,
            "mean_tilt_deg": 15.12443359463031,
            "peak_altitude_m": 152.7566710231436,
            "p95_tilt_deg": 31.227176749330447,
            "tilt_over_40_s": 0.0,
            "mean_frame_error_m": 2.20073576129437,
            "time_to_frame_all_s": 0.0,
        },
        {
            "out_of_frame_pct": 0.0,
            "normalized_flight_time_pct": 86.94567221852668,
            "mean_altitude_m": 113.63050135874253,
            "mean_tilt_deg": 13.027188545579012,
            "peak_altitude_m": 185.51826271943563,
            "p95_tilt_deg": 28.17701026429524,
            "tilt_over_40_s": 0.0,
            "mean_frame_error_m": 1.9363974389623957,
            "time_to_frame_all_s": 0.0,
        },
    ],
    "fixed_gain": [
        {
            "out_of_frame_pct": 18.09788654060067,
            "normalized_flight_time_pct": 89.21974917994325,
            "mean_altitude_m": 134.4596325127533,
            "mean_tilt_deg": 1.3689443933425733,
            "peak_altitude_m": 200.19190097902745,
            "p95_tilt_deg": 2.8414728052934675,
            "tilt_over_40_s": 0.0,
            "mean_frame_error_m": 2.8745586435017585,
            "time_to_frame_all_s": 0.0,
        },
        {
            "out_of_frame_pct": 0.22246941045606225,
            "normalized_flight_time_pct": 93.0574340598893,
            "mean_altitude_m": 81.38285509920041,
            "mean_tilt_deg": 1.5298751974223466,
            "peak_altitude_m": 130.00954245191704,
            "p95_tilt_deg": 4.097420513616631,
            "tilt_over_40_s": 0.0,
            "mean_frame_error_m": 2.277241483333532,
            "time_to_frame_all_s": 0.0,
        },
    ],
}


@pytest.mark.parametrize("case", sorted(PINNED))
def test_seeded_session_metrics_are_pinned(case: str) -> None:
    got = _run(case)
    assert len(got) == len(PINNED[case])
    for run, (g, want) in enumerate(zip(got, PINNED[case], strict=True)):
        for k, v in want.items():
            assert g[k] == pytest.approx(v, rel=1e-9, abs=1e-9, nan_ok=True), (case, run, k)


def test_the_cases_exercise_what_they_claim() -> None:
    assert any(r["n_rejections"] >= 1 and r["rogue_rejected"] == 1.0
               for r in PINNED["fixed_rejection"])  # fmt: skip
    assert set(PINNED) == {"fixed_rejection", "gimbaled_delay_wind", "fixed_gain"}


if __name__ == "__main__":  # print the PINNED table of the code in the import path
    table = {c: _run(c) for c in ("fixed_rejection", "gimbaled_delay_wind", "fixed_gain")}
    json.dump(table, sys.stdout, indent=4)
