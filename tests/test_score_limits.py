"""gcs-tracker score's tilt statistics and ceiling check on hand-made, irregular truth logs.

The live samples come at uneven intervals (sim-vehicle logs on a loaded machine: 0.01 to
0.8 s apart), so the seconds at 40 deg of tilt or more must be the sum of the intervals
that start at a steep sample (as :func:`gcs_tracker.sim.metrics.tilt_statistics` defines
them for ``gcs-tracker simulate``), not a count of samples.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gcs_tracker.config.settings import DEFAULT_CONFIG, load_settings
from gcs_tracker.core.geodesy import GeoOrigin, enu_to_geodetic
from gcs_tracker.errors import InputError
from gcs_tracker.sim.metrics import tilt_rad, tilt_statistics
from gcs_tracker.tools.demo import DemoOptions, tracker_z_max_m, vehicle_args
from gcs_tracker.tools.score import camera_from_args, format_metrics, main, score_logs
from gcs_tracker.tools.score_limits import limit_checks

ORIGIN = GeoOrigin(47.397742, 8.545594, 488.0)
T0 = 1_700_000_000.0
STEEP = math.radians(45.0)
LEVEL = 0.1  # rad of roll: 5.7 deg
CAMERA = camera_from_args("gimbaled", 70.0, 70.0, 0.0)


def _vehicle(
    t_s: list[float], roll_rad: list[float], pitch_rad: list[float] | None = None,
    alt_m: list[float] | None = None,
) -> list[dict[str, Any]]:  # fmt: skip
    lat, lon, _ = enu_to_geodetic(ORIGIN, [0.0, 0.0, 0.0])
    pitch = pitch_rad or [0.0] * len(t_s)
    alt = alt_m or [100.0] * len(t_s)
    return [{"t_s": T0 + t, "lat_deg": float(lat), "lon_deg": float(lon), "alt_m": a,
             "roll_rad": r, "pitch_rad": p, "thrust": 0.55, "mode": "OFFBOARD", "armed": True}
            for t, r, p, a in zip(t_s, roll_rad, pitch, alt, strict=True)]  # fmt: skip


def _targets(span_s: float) -> list[dict[str, Any]]:
    lat, lon, _ = enu_to_geodetic(ORIGIN, [10.0, 0.0, 0.0])
    return [{"t_s": T0 + t, "id": "a", "lat_deg": float(lat), "lon_deg": float(lon)}
            for t in np.linspace(0.0, span_s, 11)]  # fmt: skip


def _irregular_log() -> tuple[list[float], list[float]]:
    """100 s: level at 1 Hz, steep for 3 s at 100 Hz (20..23 s), one steep sample at 60 s
    held for 2.5 s, level at 2 Hz from 62.5 s on. Time at 45 deg: 3 + 2.5 = 5.5 s, in 301
    of 434 samples."""
    t = [float(k) for k in range(20)]
    t += [20.0 + 0.01 * k for k in range(300)]
    t += [23.0 + k for k in range(37)]  # 23..59
    t += [60.0]
    t += [62.5 + 0.5 * k for k in range(76)]  # 62.5..100
    roll = [STEEP if 20.0 <= x < 23.0 or x == 60.0 else LEVEL for x in t]
    return t, roll


def test_the_time_at_40_deg_sums_the_logged_intervals_not_the_samples() -> None:
    t, roll = _irregular_log()
    m = score_logs(_vehicle(t, roll), _targets(100.0), CAMERA)
    assert m["n_samples"] == len(t)
    assert m["tilt_over_40_s"] == pytest.approx(5.5, abs=1e-6)
    # counting samples: 301 of 434 (69 s of the 100), or 301 at the 0.1 s nominal (30 s)
    assert m["duration_s"] == pytest.approx(100.0)


def test_the_live_tilt_statistics_are_the_offline_ones() -> None:
    rng = np.random.default_rng(3)
    t = np.cumsum(rng.uniform(0.01, 0.8, 200))
    roll = rng.normal(0.0, 0.5, t.size)
    pitch = rng.normal(0.0, 0.5, t.size)
    m = score_logs(_vehicle(list(t), list(roll), list(pitch)), _targets(float(t[-1])), CAMERA)
    p95, steep = tilt_statistics(tilt_rad(roll, pitch), t)
    assert m["p95_tilt_deg"] == pytest.approx(float(p95), abs=1e-9)
    assert m["tilt_over_40_s"] == pytest.approx(float(steep), abs=1e-5)  # Unix-time rounding
    assert 0.0 < m["tilt_over_40_s"] < float(t[-1] - t[0])


def test_roll_and_pitch_combine_into_the_tilt() -> None:
    # 30 deg of roll and 30 deg of pitch: a tilt of acos(cos^2 30) = 41.4 deg, all along
    t = [0.1 * k for k in range(101)]
    r = math.radians(30.0)
    m = score_logs(_vehicle(t, [r] * 101, [r] * 101), _targets(10.0), CAMERA)
    tilt_deg = math.degrees(math.acos(math.cos(r) ** 2))
    assert m["p95_tilt_deg"] == pytest.approx(tilt_deg, abs=1e-6)
    assert m["tilt_over_40_s"] == pytest.approx(10.0)


@settings(max_examples=25, deadline=None)
@given(
    segments=st.lists(
        st.tuples(st.floats(0.05, 5.0), st.booleans(), st.integers(1, 12)), min_size=1,
        max_size=12,
    ),
    seed=st.integers(0, 2**31),
)  # fmt: skip
def test_a_piecewise_constant_tilt_scores_the_same_however_it_is_sampled(
    segments: list[tuple[float, bool, int]], seed: int
) -> None:
    """Each segment holds one tilt (45 or 5.7 deg) for its duration and is sampled at its
    start and at random instants inside it: the time at 40 deg is the steep segments'
    total duration, whatever the sampling."""
    rng = np.random.default_rng(seed)
    t: list[float] = []
    roll: list[float] = []
    start = 0.0
    for duration, steep, n in segments:
        # inside, clear of the segment's ends (a collision there would swap two tilts)
        inside = np.sort(rng.uniform(start + 1e-3, start + duration - 1e-3, n - 1))
        times = [start, *inside]
        t += times
        roll += [STEEP if steep else LEVEL] * len(times)
        start += duration
    t.append(start)  # the end of the last segment (holds for no time)
    roll.append(LEVEL)
    keep = np.concatenate([[True], np.diff(t) > 1e-5])  # distinct at Unix-time precision
    assert all(k or r == p for k, r, p in zip(keep[1:], roll[1:], roll[:-1], strict=True))
    t = [x for x, k in zip(t, keep, strict=True) if k]
    roll = [x for x, k in zip(roll, keep, strict=True) if k]
    m = score_logs(_vehicle(t, roll), _targets(start), CAMERA)
    want = sum(d for d, steep, _ in segments if steep)
    assert m["tilt_over_40_s"] == pytest.approx(want, abs=1e-4)


def test_the_peak_is_checked_against_the_ceiling_with_its_margin() -> None:
    t = [0.1 * k for k in range(101)]
    for peak_m, ok in ((200.0, True), (200.5, True), (200.6, False), (150.0, True)):
        alt = [150.0] * 101
        alt[37] = peak_m
        m = score_logs(_vehicle(t, [LEVEL] * 101, alt_m=alt), _targets(10.0), CAMERA, z_max_m=200)
        assert m["peak_altitude_m"] == pytest.approx(peak_m)
        assert m["z_max_m"] == 200.0
        assert m["peak_over_z_max_m"] == pytest.approx(peak_m - 200.0)
        assert m["limits"]["peak_ok"] is ok, peak_m
        assert m["limits"]["peak_max_m"] == pytest.approx(200.5)
        text = format_metrics({**m, "fov_h_deg": 70.0, "fov_v_deg": 70.0})
        assert ("within z_max + 0.5 m" in text) is ok
        assert ("ABOVE z_max + 0.5 m" in text) is not ok
        assert "z_max 200 m" in text


def test_the_tilt_time_is_checked_against_one_second() -> None:
    for steep_s, ok in ((0.0, True), (1.0, True), (1.1, False)):
        lim = limit_checks({"tilt_over_40_s": steep_s, "peak_altitude_m": 50.0}, 200.0)
        assert lim["limits"]["tilt_over_40_ok"] is ok, steep_s
        assert lim["limits"]["tilt_over_40_max_s"] == 1.0
    for bad in (0.0, -5.0, float("nan"), float("inf")):
        with pytest.raises(InputError, match="z_max_m"):
            limit_checks({"tilt_over_40_s": 0.0, "peak_altitude_m": 50.0}, bad)


def test_without_a_ceiling_no_limit_is_claimed() -> None:
    t, roll = _irregular_log()
    m = score_logs(_vehicle(t, roll), _targets(100.0), CAMERA)
    assert "limits" not in m and "z_max_m" not in m
    text = format_metrics({**m, "fov_h_deg": 70.0, "fov_v_deg": 70.0})
    assert "tilt >= 40 deg    5.50 s" in text and "z_max" not in text


def _write(tmp_path: Path, alt_m: list[float]) -> list[str]:
    t = [0.1 * k for k in range(len(alt_m))]
    vp, tp = tmp_path / "vehicle.jsonl", tmp_path / "targets.jsonl"
    vp.write_text("".join(json.dumps(r) + "\n" for r in _vehicle(t, [LEVEL] * len(t), None, alt_m)))
    tp.write_text("".join(json.dumps(r) + "\n" for r in _targets(t[-1])))
    return ["--vehicle-log", str(vp), "--targets-log", str(tp)]


def test_cli_checks_the_configured_ceiling_or_the_given_one(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    logs = _write(tmp_path, [150.0] * 50 + [197.0] + [150.0] * 50)
    configured = load_settings(DEFAULT_CONFIG).altitude.z_max_m
    assert main([*logs, "--json"]) == 0
    printed = json.loads(capsys.readouterr().out)
    assert printed["z_max_m"] == configured
    assert printed["limits"]["peak_ok"] is (configured + 0.5 >= 197.0)
    assert main([*logs, "--z-max-m", "150", "--json"]) == 0
    printed = json.loads(capsys.readouterr().out)
    assert printed["z_max_m"] == 150.0 and printed["limits"]["peak_ok"] is False
    assert main([*logs, "--z-max-m", "150"]) == 0
    assert "197.0 m, z_max 150 m (+47.0 m: ABOVE z_max + 0.5 m)" in capsys.readouterr().out
    assert main([*logs, "--z-max-m", "-1"]) == 2
    assert "z_max_m must be a positive number" in capsys.readouterr().err


def test_the_demo_scores_against_the_ceiling_its_tracker_flies_with() -> None:
    assert tracker_z_max_m(DemoOptions()) == load_settings(DEFAULT_CONFIG).altitude.z_max_m
    high = DEFAULT_CONFIG.parent / "high-ceiling.toml"
    assert tracker_z_max_m(DemoOptions(config=high)) == 1000.0
    assert tracker_z_max_m(DemoOptions(tracker_settings=("altitude.z_max_m=300",))) == 300.0


def test_the_vehicle_takes_off_to_the_start_altitude_its_tracker_flies_with(tmp_path: Path) -> None:
    """sim-vehicle's MIS_TAKEOFF_ALT is the tracker's ``altitude.start_alt_m``, ``--set`` too."""
    opts = DemoOptions(tracker_settings=("altitude.start_alt_m=42",))
    args = vehicle_args(tmp_path, opts, 0.0)
    assert args[args.index("--takeoff-alt") + 1] == "42"
