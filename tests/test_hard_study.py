"""The hard-case study: its configurations, its JSON keys, its checks."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from gcs_tracker.sim import study_cli
from gcs_tracker.sim.hard_report import flight_time_lines, hard_checks
from gcs_tracker.sim.studies import HARD_KEYS, aggregate, study_configs


def test_configurations_cover_kinds_cameras_rogue_and_both_ceilings() -> None:
    cfgs = study_configs("hard")
    combos = {(c.target_kind, c.camera, c.rogue, c.z_max_m) for c in cfgs}
    assert len(cfgs) == len(combos) == 16
    assert {c.target_kind for c in cfgs} == {"bike", "car"}
    assert {c.z_max_m for c in cfgs} == {200.0, 1000.0}
    assert all(c.buffer == 0.0 and c.rejection and c.fov_deg == 70.0 for c in cfgs)


def test_rows_carry_the_largest_value_over_runs() -> None:
    cfg = study_configs("hard")[0]
    runs = [
        {"tilt_over_40_s": 0.3, "peak_altitude_m": 150.0},
        {"tilt_over_40_s": 2.5, "peak_altitude_m": 120.0},
        {"tilt_over_40_s": 0.0, "peak_altitude_m": 201.0},
    ]
    row = aggregate(cfg, runs, seed=3)
    assert row["tilt_over_40_s_max"] == 2.5 and row["peak_altitude_m_max"] == 201.0
    assert row["tilt_over_40_s"] == pytest.approx(2.8 / 3)


def _row(**kw: object) -> dict[str, object]:
    base: dict[str, object] = {
        "camera": "fixed", "target_kind": "bike", "rogue": False, "z_max_m": 1000.0,
        "out_of_frame_pct": 9.0, "normalized_flight_time_pct": 91.0,
        "tilt_over_40_s_max": 0.5, "peak_altitude_m_max": 300.0,
    }  # fmt: skip
    return base | kw


@pytest.mark.parametrize(
    ("change", "failed"),
    [
        ({}, None),
        ({"out_of_frame_pct": 10.5}, "out of frame 10.5 %"),
        ({"camera": "gimbaled"}, "out of frame 9.0 % <= 1 %"),
        ({"normalized_flight_time_pct": 89.0}, "flight time 89.0 %"),
        ({"tilt_over_40_s_max": 1.2}, "at most 1.2 s"),
        ({"z_max_m": 200.0, "peak_altitude_m_max": 200.6}, "highest peak 200.6 m"),
    ],
)
def test_checks_fail_exactly_past_each_limit(change: dict[str, object], failed: str | None) -> None:
    checks = hard_checks([_row(**change)])
    bad = [text for ok, text in checks if not ok]
    assert bad == ([] if failed is None else [t for t in bad if failed in t])
    if failed is not None:
        assert len(bad) == 1


def test_cli_writes_exactly_the_listed_keys(tmp_path: Path) -> None:
    args = ["hard", "--runs", "1", "--duration-s", "20", "--particles", "20", "--workers", "1"]
    code = study_cli.main([*args, "--out", str(tmp_path), "--no-progress"])
    assert code == 0
    rows = json.loads((tmp_path / "hard.json").read_text())
    assert len(rows) == 16
    assert all(list(r) == list(HARD_KEYS) for r in rows)
    assert all(r["runs"] == 1 and r["seed"] == 1 for r in rows)
    md = (tmp_path / "hard.md").read_text()
    # 8 rows of each kind in the table, 2 more in the flight-time breakdown
    assert md.count("| bike |") == 10 and md.count("| car |") == 10 and "## Checks" in md
    assert "## What the flight time is made of" in md


def test_flight_time_breakdown_divides_the_lean_only_figure_by_the_climb() -> None:
    row = {"target_kind": "bike", "camera": "fixed", "rogue": False, "z_max_m": 1000.0,
           "normalized_flight_time_pct": 89.0, "lean_only_flight_time_pct": 95.4,
           "climb_rate_m_s": 1.0}  # fmt: skip
    lines = flight_time_lines([row, {**row, "rogue": True}, {**row, "z_max_m": 200.0}])
    assert len(lines) == 3  # header, rule and the one no-rogue z_max 1000 m row
    assert lines[2] == "| bike | fixed | 89.0 | 95.4 | 1.00 | 90.0 |"  # 95.4 / 1.06
