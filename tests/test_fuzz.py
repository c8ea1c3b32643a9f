"""``gcs-tracker fuzz``: a seeded sample of every target finds nothing, and a planted
defect in the code under test is found and reported with a reproducer."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import pytest

from gcs_tracker.service.adapters.mavlink import messages
from gcs_tracker.service.app import fix_intake
from gcs_tracker.tools import fuzz, fuzz_fix
from gcs_tracker.tools.fuzz_frames import datagram
from sim_vehicle.mavlink_commands import CommandHandler

N_SAMPLE = 2000  # inputs per target in CI (the full run: gcs-tracker fuzz, 100 000 each)


@pytest.mark.parametrize("target", sorted(fuzz.TARGETS))
def test_a_seeded_sample_of_each_target_has_no_crash_and_no_corruption(
    target: str, tmp_path: Path
) -> None:
    (report,) = fuzz.fuzz(target, N_SAMPLE, 7, tmp_path)
    assert report.n_inputs == N_SAMPLE
    assert (report.n_crashes, report.n_corruptions) == (0, 0), report.findings[:3]
    # the sample is not vacuous: mostly mutated inputs of many kinds, good and bad outcomes
    assert N_SAMPLE * 0.4 < report.mutations["valid"] < N_SAMPLE * 0.6
    assert len(report.mutations) >= 10
    if target == "fix":
        # the gate confirms new ids, checks plausibility and marks conflicts: most generated
        # fixes are refused now (64 of 2,000 accepted at seed 7); the sample must still accept
        assert report.outcomes["accepted"] > 40 and report.outcomes["tracker_steps"] > 50
        assert {"malformed_json", "schema", "nan", "bad_topic",
                "out_of_order", "duplicate", "too_large"} <= set(report.outcomes)  # fmt: skip
    else:
        assert report.outcomes["good"] > 500 and report.outcomes["bad"] > 500
    if target == "mavlink-tracker":
        assert report.outcomes["telemetry_updates"] > 10
    if target == "mavlink-vehicle":
        assert report.outcomes["cmd_400_accepted"] > 0  # it armed, at least once


def test_the_inputs_depend_on_the_seed_and_index_only() -> None:
    assert datagram(3, 10, ["ATTITUDE"]) == datagram(3, 10, ["ATTITUDE"])
    assert datagram(3, 10, ["ATTITUDE"]) != datagram(4, 10, ["ATTITUDE"])
    a, b = fuzz_fix.FixFuzzState(), fuzz_fix.FixFuzzState()
    assert fuzz_fix.generate(5, 17, a) == fuzz_fix.generate(5, 17, b)


def test_a_crash_in_the_fix_path_is_reported_with_the_input_saved(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    real = fix_intake.parse_fix

    def planted(topic: str, payload: bytes, *args: Any, **kwargs: Any) -> object:
        if b"NaN" in payload:  # a parser that forgot to turn an error into a rejection
            raise ValueError("planted")
        return real(topic, payload, *args, **kwargs)

    monkeypatch.setattr(fix_intake, "parse_fix", planted)
    (report,) = fuzz.fuzz("fix", 600, 7, tmp_path)
    assert report.n_crashes > 0
    first = report.findings[0]
    assert (first.kind, first.seed, first.what) == ("crash", 7, "ValueError: planted")
    assert first.saved is not None and b"NaN" in Path(first.saved).read_bytes()
    assert (
        Path(first.saved)
        .with_suffix(".topic")
        .read_text("utf-8")
        .startswith(("gcs-tracker/targets/", "owntracks/"))
    )


def test_a_gate_that_forgets_a_rejection_count_is_a_corruption(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(fuzz_fix.FixGate, "count", lambda self, reason: None)
    (report,) = fuzz.fuzz("fix", 300, 7, tmp_path)
    assert report.n_corruptions > 0 and report.n_crashes == 0
    assert "rejections by reason" in report.findings[0].what


def test_telemetry_with_impossible_angles_is_a_corruption_the_fuzzer_sees(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(messages, "_PI_F32", math.inf)  # the link's angle check removed
    (report,) = fuzz.fuzz("mavlink-tracker", N_SAMPLE, 7, tmp_path)
    assert report.n_corruptions > 0
    assert any("out of range" in f.what for f in report.findings)


def test_the_command_prints_json_and_exits_0_when_nothing_is_found(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    argv = ["--target", "mavlink-tracker", "--n-inputs", "300", "--seed", "2", "--json",
            "--out", str(tmp_path)]  # fmt: skip
    assert fuzz.main(argv) == 0
    (doc,) = json.loads(capsys.readouterr().out)
    assert (doc["target"], doc["n_inputs"], doc["crashes"], doc["corruptions"]) == (
        "mavlink-tracker",
        300,
        0,
        0,
    )
    assert doc["inputs_per_s"] > 0
    assert fuzz.main(["--target", "fix", "--n-inputs", "0"]) == 2


def test_an_error_sim_vehicle_survived_is_reported_as_a_crash(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    def planted(self: object, msg: object) -> list[object]:
        raise ZeroDivisionError("planted")

    monkeypatch.setattr(CommandHandler, "_timesync", planted)
    (report,) = fuzz.fuzz("mavlink-vehicle", 500, 7, tmp_path)
    assert report.n_crashes > 0
    assert "ZeroDivisionError('planted')" in report.findings[0].what
