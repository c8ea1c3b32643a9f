"""The benchmark command runs and reports every figure (values are not asserted: a benchmark)."""

from __future__ import annotations

import json
import math
import subprocess
import sys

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


@pytest.mark.integration
@pytest.mark.slow
def test_bench_service_measures_a_short_session() -> None:
    """The live benchmark flies: fixes reach setpoints through Mosquitto and sim-vehicle.

    A subprocess with a deadline, so a benchmark that waits for take-off before it starts
    the fixes (no flight without targets) fails here instead of hanging a user's shell.
    """
    cmd = [sys.executable, "-m", "gcs_tracker.cli", "bench", "--service", "--n-targets", "2",
           "--duration-s", "2", "--particles", "50", "--json"]  # fmt: skip
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=240, check=False)
    assert done.returncode == 0, done.stderr[-2000:]
    (res,) = [json.loads(line) for line in done.stdout.splitlines() if line.startswith("{")]
    assert res["targets"] == 2 and res["particles"] == 50 and res["ui"] is False
    assert res["fixes"] > 0 and res["grid_sends"] > 0 and res["stopped_early"] is None
    assert 0.0 < res["latency_p50_ms"] <= res["latency_p99_ms"] <= res["latency_max_ms"]
