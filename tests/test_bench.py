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
    # a cycle holds a prediction of 5 x 1000 x 51 particle-steps and a gain MPC step
    assert res["cycle_ms_5_targets"] * 1e6 > res["predict_ns_per_particle_step"] * 5 * 1000 * 51
    assert res["cycle_ms_50_targets"] > res["cycle_ms_5_targets"]


def test_bench_human_output(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["--quick"]) == 0
    out = capsys.readouterr().out
    assert "ns/particle-step" in out and "MPC step, gain" in out and "planning cycle" in out
