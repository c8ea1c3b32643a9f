"""Seeded sessions give pinned metrics: a change to the numerics cannot pass silently.

The values below were produced by the constrained MPC with the reference shaping
(``core/reference_shaping.py``) and must stay as they are (to 1e-9) under any change that
only makes the loop faster. A change meant to alter the controller's or the planner's
behaviour changes them on purpose: regenerate them with ``python tests/test_seeded_sessions.py``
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


#: produced by ``python tests/test_seeded_sessions.py`` with the ramp's gap-scheduled descent
#: and the prediction's 6-node Lobatto panels of at most 1.5 s
PINNED: dict[str, list[dict[str, float]]] = {
    "fixed_rejection": [
        {
            "out_of_frame_pct": 18.006672226855713,
            "normalized_flight_time_pct": 94.73599364912502,
            "mean_altitude_m": 111.65631530528786,
            "mean_tilt_deg": 6.958650982197886,
            "peak_altitude_m": 186.8977360353938,
            "p95_tilt_deg": 35.26667874958103,
            "tilt_over_40_s": 0.0,
            "mean_frame_error_m": 26.3999462612577,
            "time_to_frame_all_s": 0.0,
            "n_rejections": 1,
            "rogue_rejected": 1.0,
        },
        {
            "out_of_frame_pct": 14.020016680567135,
            "normalized_flight_time_pct": 94.4673297395116,
            "mean_altitude_m": 113.18693671231341,
            "mean_tilt_deg": 6.224176767016128,
            "peak_altitude_m": 184.50720611606832,
            "p95_tilt_deg": 35.666488563105226,
            "tilt_over_40_s": 0.0,
            "mean_frame_error_m": 23.172556048571572,
            "time_to_frame_all_s": 0.0,
            "n_rejections": 1,
            "rogue_rejected": 1.0,
        },
    ],
    "gimbaled_delay_wind": [
        {
            "out_of_frame_pct": 0.0,
            "normalized_flight_time_pct": 88.75068559375397,
            "mean_altitude_m": 95.62098114791911,
            "mean_tilt_deg": 13.26775720811185,
            "peak_altitude_m": 149.31174470918273,
            "p95_tilt_deg": 28.229678448176927,
            "tilt_over_40_s": 0.0,
            "mean_frame_error_m": 1.5486213340541435,
            "time_to_frame_all_s": 0.0,
        },
        {
            "out_of_frame_pct": 0.0,
            "normalized_flight_time_pct": 87.7405942396759,
            "mean_altitude_m": 110.5953004883106,
            "mean_tilt_deg": 11.699365370033302,
            "peak_altitude_m": 178.2484465222257,
            "p95_tilt_deg": 25.880605450047803,
            "tilt_over_40_s": 0.0,
            "mean_frame_error_m": 1.3610567745192756,
            "time_to_frame_all_s": 0.0,
        },
    ],
    "fixed_gain": [
        {
            "out_of_frame_pct": 18.898776418242495,
            "normalized_flight_time_pct": 89.20877393632921,
            "mean_altitude_m": 128.21572704079136,
            "mean_tilt_deg": 1.5782714851774602,
            "peak_altitude_m": 199.94889417547,
            "p95_tilt_deg": 3.230915077803092,
            "tilt_over_40_s": 0.0,
            "mean_frame_error_m": 2.947195504696222,
            "time_to_frame_all_s": 0.0,
        },
        {
            "out_of_frame_pct": 0.46718576195773104,
            "normalized_flight_time_pct": 93.16100527866041,
            "mean_altitude_m": 77.73736330619006,
            "mean_tilt_deg": 1.7829248947523249,
            "peak_altitude_m": 127.16913506143172,
            "p95_tilt_deg": 5.448960586921636,
            "tilt_over_40_s": 0.0,
            "mean_frame_error_m": 2.570062140308718,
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
