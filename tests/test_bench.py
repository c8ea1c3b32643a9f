"""The benchmark command runs and reports every figure (values are not asserted: a benchmark)."""

from __future__ import annotations

import json
import math

import pytest

from gcs_tracker.bench import main

KEYS = (
    "predict_ns_per_particle_step",
    "mpc_gain_step_us",
    "mpc_qp_step_us",
    "cycle_ms_5_targets",
    "cycle_ms_50_targets",
)


def test_bench_json_quick(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["--json", "--quick"]) == 0
    res = json.loads(capsys.readouterr().out)
    for key in KEYS:
        value = res[key]
        assert isinstance(value, float) and math.isfinite(value) and value > 0.0, key
    assert res["blas_threads"] == "1"
    assert res["particles_per_target"] == 1000 and res["horizon_points"] == 51


def test_bench_sim_times_a_batch_of_sessions(capsys: pytest.CaptureFixture[str]) -> None:
    args = ["--sim", "--runs", "2", "--duration-s", "3", "--particles", "10", "--json"]
    assert main(args) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["runs"] == 2 and res["duration_s"] == 3.0 and res["particles"] == 10
    assert res["cpu_s_per_session"] > 0.0 and math.isfinite(res["wall_s_per_session"])
    assert 0.0 <= res["mean_out_of_frame_pct"] <= 100.0
