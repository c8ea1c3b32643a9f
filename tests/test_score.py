"""gcs-tracker score on hand-made truth logs whose metrics follow from plane geometry.

The vehicle hovers at 100 m over the origin with a constant roll; four targets: one
below it, one 200 m east (always out), one 50 m north (in), one crossing from 140 m
west to 140 m east at constant speed. A nadir (gimbaled) 70 deg camera sees |x| <= 100 tan 35;
a body-fixed one rolled by phi sees x in [-100 tan(35 + phi), 100 tan(35 - phi)]
(rolled right-wing-down, it looks west). The crossing target's share in frame is the
length of that interval over 280 m.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from gcs_tracker.core.geodesy import GeoOrigin, enu_to_geodetic
from gcs_tracker.tools.score import camera_from_args, main, read_jsonl, score_logs

ORIGIN = GeoOrigin(47.397742, 8.545594, 488.0)
T0 = 1_700_000_000.0
ALT = 100.0
ROLL = 0.1
DURATION = 100.0


def _geo(east: float, north: float) -> tuple[float, float]:
    lat, lon, _ = enu_to_geodetic(ORIGIN, [east, north, 0.0])
    return float(lat), float(lon)


def _write_logs(tmp_path: Path, thrust_second_half: float = 0.5) -> tuple[Path, Path]:
    veh, tgt = [], []
    lat0, lon0 = _geo(0.0, 0.0)
    # 5 s of take-off (not scored: the tracker does not fly yet)
    for k in range(50):
        veh.append(
            {
                "t_s": T0 - 5 + 0.1 * k,
                "lat_deg": lat0,
                "lon_deg": lon0,
                "alt_m": 2.0 * k / 10,
                "roll_rad": 0.0,
                "pitch_rad": 0.0,
                "thrust": 0.9,
                "mode": "AUTO.TAKEOFF",
                "armed": True,
            }
        )
    for k in range(int(DURATION * 10) + 1):
        t = 0.1 * k
        veh.append(
            {
                "t_s": T0 + t,
                "lat_deg": lat0,
                "lon_deg": lon0,
                "alt_m": ALT,
                "roll_rad": ROLL,
                "pitch_rad": 0.0,
                "thrust": 0.5 if t < DURATION / 2 else thrust_second_half,
                "mode": "OFFBOARD",
                "armed": True,
            }
        )
    for k in range(int(DURATION) + 1):
        for tid, (e, n) in {
            "below": (0.0, 0.0),
            "east": (200.0, 0.0),
            "north": (0.0, 50.0),
            "cross": (-140.0 + 280.0 * k / DURATION, 0.0),
        }.items():
            lat, lon = _geo(e, n)
            tgt.append({"t_s": T0 + k, "id": tid, "lat_deg": lat, "lon_deg": lon})
    vp, tp = tmp_path / "vehicle.jsonl", tmp_path / "targets.jsonl"
    vp.write_text("\n".join(json.dumps(r) for r in veh) + "\n")
    tp.write_text("\n".join(json.dumps(r) for r in tgt) + "\n")
    return vp, tp


def test_gimbaled_metrics_match_plane_geometry(tmp_path: Path) -> None:
    vp, tp = _write_logs(tmp_path, thrust_second_half=0.625)
    m = score_logs(
        read_jsonl(vp, ["t_s"]).rows,
        read_jsonl(tp, ["t_s"]).rows,
        camera_from_args("gimbaled", 70.0, 70.0, 0.0),
    )
    half = ALT * math.tan(math.radians(35.0))
    cross_in = 2 * half / 280.0
    assert m["out_of_frame_pct"] == pytest.approx(100 * (1 + (1 - cross_in)) / 4, abs=0.15)
    # mean thrust (0.5 + 0.625) / 2 -> hover / mean
    assert m["normalized_flight_time_pct"] == pytest.approx(100 * 0.5 / 0.5625, abs=0.1)
    assert m["mean_altitude_m"] == pytest.approx(ALT)
    assert m["mean_tilt_deg"] == pytest.approx(math.degrees(ROLL), abs=1e-6)
    assert m["n_samples"] == int(DURATION * 10) + 1  # the take-off is not scored
    assert m["per_target_in_frame_pct"]["east"] == 0.0
    assert m["per_target_in_frame_pct"]["below"] == 100.0
    assert m["camera"] == "gimbaled" and m["fov_h_deg"] == pytest.approx(70.0)


def test_fixed_camera_sees_where_the_roll_points_it(tmp_path: Path) -> None:
    vp, tp = _write_logs(tmp_path)
    m = score_logs(
        read_jsonl(vp, ["t_s"]).rows,
        read_jsonl(tp, ["t_s"]).rows,
        camera_from_args("fixed", 70.0, 70.0, 0.0),
    )
    lo = -ALT * math.tan(math.radians(35.0) + ROLL)
    hi = ALT * math.tan(math.radians(35.0) - ROLL)
    cross_in = (hi - lo) / 280.0
    assert m["per_target_in_frame_pct"]["cross"] == pytest.approx(100 * cross_in, abs=0.15)
    assert m["out_of_frame_pct"] == pytest.approx(100 * (1 + (1 - cross_in)) / 4, abs=0.15)
    assert m["camera"] == "fixed"


def test_cli_json_and_out_file_and_bad_lines(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    vp, tp = _write_logs(tmp_path)
    with vp.open("a") as fh:
        fh.write("{broken\n")
        fh.write(json.dumps({"t_s": T0 + 200, "lat_deg": "x"}) + "\n")
        fh.write(json.dumps({"t_s": float("nan")}) + "\n")
    out = tmp_path / "scored"
    argv = ["--vehicle-log", str(vp), "--targets-log", str(tp), "--json", "--out", str(out)]
    assert main(argv) == 0
    captured = capsys.readouterr()
    printed = json.loads(captured.out)
    assert printed == json.loads((out / "metrics.json").read_text())
    assert printed["bad_lines"] == {"vehicle": 3, "targets": 0}
    assert "skipped 3 bad line(s)" in captured.err
    assert main(["--vehicle-log", str(vp), "--targets-log", str(tp)]) == 0
    assert "out of frame" in capsys.readouterr().out


def test_unusable_logs_are_clear_errors(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    vp, tp = _write_logs(tmp_path)
    empty = tmp_path / "empty.jsonl"
    empty.write_text("\n")
    assert main(["--vehicle-log", str(empty), "--targets-log", str(tp)]) == 2
    assert "no usable line" in capsys.readouterr().err
    assert main(["--vehicle-log", str(tmp_path / "missing.jsonl"), "--targets-log", str(tp)]) == 2
    assert "cannot read" in capsys.readouterr().err
    # targets on another clock: no overlap with the vehicle's samples
    shifted = tmp_path / "shifted.jsonl"
    rows = [json.loads(x) for x in tp.read_text().splitlines()]
    shifted.write_text("\n".join(json.dumps({**r, "t_s": r["t_s"] - T0}) for r in rows))
    assert main(["--vehicle-log", str(vp), "--targets-log", str(shifted)]) == 2
    assert "share a clock" in capsys.readouterr().err
    logs = ["--vehicle-log", str(vp), "--targets-log", str(tp)]
    with pytest.raises(SystemExit) as exc:  # not a number: argparse's usage error
        main([*logs, "--fov-deg", "abc"])
    assert exc.value.code == 2
    assert main([*logs, "--fov-deg", "200"]) == 2
    assert "fov" in capsys.readouterr().err
    # one axis: --fov-h-deg wins over --fov-deg for that axis only
    assert main([*logs, "--fov-deg", "60", "--fov-h-deg", "80", "--json"]) == 0
    printed = json.loads(capsys.readouterr().out)
    assert (printed["fov_h_deg"], printed["fov_v_deg"]) == pytest.approx((80.0, 60.0))


def test_the_window_option_scores_every_armed_sample(tmp_path: Path) -> None:
    vp, tp = _write_logs(tmp_path)
    rows_v, rows_t = read_jsonl(vp, ["t_s"]).rows, read_jsonl(tp, ["t_s"]).rows
    cam = camera_from_args("gimbaled", 70.0, 70.0, 0.0)
    # take-off samples precede the targets' first time: still outside the span
    assert score_logs(rows_v, rows_t, cam, "all")["n_samples"] == int(DURATION * 10) + 1
    early = [{**r, "mode": "AUTO.LOITER"} if r["t_s"] < T0 + 10 else r for r in rows_v]
    assert score_logs(early, rows_t, cam)["duration_s"] == pytest.approx(DURATION - 10, abs=0.11)
    assert score_logs(early, rows_t, cam, "all")["duration_s"] == pytest.approx(DURATION)
    assert np.isfinite(score_logs(early, rows_t, cam)["mean_tilt_deg"])


def test_an_arducopter_take_off_in_guided_is_not_scored(tmp_path: Path) -> None:
    """ArduCopter climbs in GUIDED, the tracker's control mode, before its first setpoint:
    in a truth log, GUIDED samples with no setpoint received yet are not the tracker's."""
    vp, tp = _write_logs(tmp_path)
    rows_v, rows_t = read_jsonl(vp, ["t_s"]).rows, read_jsonl(tp, ["t_s"]).rows
    cam = camera_from_args("gimbaled", 70.0, 70.0, 0.0)
    copter = [
        {**r, "mode": "GUIDED", "setpoints_rx": 0 if r["t_s"] < T0 + 10 else 500} for r in rows_v
    ]
    assert score_logs(copter, rows_t, cam)["duration_s"] == pytest.approx(DURATION - 10, abs=0.11)
    without = [{k: v for k, v in r.items() if k != "setpoints_rx"} for r in copter]
    assert score_logs(without, rows_t, cam)["duration_s"] == pytest.approx(DURATION)


from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402


@settings(max_examples=25, deadline=None)
@given(
    seed=st.integers(0, 2**31),
    shift_s=st.floats(-1e6, 1e6),
    camera=st.sampled_from(["gimbaled", "fixed"]),
)
def test_metrics_do_not_depend_on_the_clock_origin_or_the_target_order(
    seed: int, shift_s: float, camera: str
) -> None:
    rng = np.random.default_rng(seed)
    n, n_t = 60, 4
    t = T0 + np.cumsum(rng.uniform(0.05, 0.2, n))
    xy = np.cumsum(rng.normal(0, 2.0, (n, 2)), axis=0)
    veh = []
    for k in range(n):
        lat, lon = _geo(*xy[k])
        veh.append({"t_s": t[k], "lat_deg": lat, "lon_deg": lon,
                    "alt_m": float(rng.uniform(10, 80)), "roll_rad": float(rng.normal(0, 0.2)),
                    "pitch_rad": float(rng.normal(0, 0.2)), "thrust": float(rng.uniform(0.3, 0.7)),
                    "mode": "OFFBOARD", "armed": True})  # fmt: skip
    tgt = []
    for i in range(n_t):
        p = rng.normal(0, 30.0, 2)
        for k in range(0, n, 5):
            lat, lon = _geo(*(p + 0.3 * k))
            tgt.append({"t_s": t[k], "id": f"x{i}", "lat_deg": lat, "lon_deg": lon})
    cam = camera_from_args(camera, 60.0, 45.0, 0.0)
    a = score_logs(veh, tgt, cam)
    shifted_v = [{**r, "t_s": r["t_s"] + shift_s} for r in veh]
    renamed = {f"x{i}": f"y{n_t - i}" for i in range(n_t)}  # reverses the sorted order
    shifted_t = [{**r, "t_s": r["t_s"] + shift_s, "id": renamed[r["id"]]} for r in reversed(tgt)]
    b = score_logs(shifted_v, shifted_t, cam)
    for key in ("out_of_frame_pct", "normalized_flight_time_pct", "mean_altitude_m",
                "mean_tilt_deg", "peak_altitude_m"):  # fmt: skip
        assert b[key] == pytest.approx(a[key], rel=1e-6, abs=1e-6)
    assert 0.0 <= a["out_of_frame_pct"] <= 100.0
    for old, new in renamed.items():
        assert b["per_target_in_frame_pct"][new] == pytest.approx(
            a["per_target_in_frame_pct"][old], abs=1e-6
        )
