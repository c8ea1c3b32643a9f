"""``score`` with the camera's actual attitude (a gimbal's, from the truth log or a .tlog).

The geometry is checked against an independent projection: for a camera whose optical
axis is the gimbal's x axis, a ground offset ``r`` (NED) seen as ``d = R_g^T r`` has
depth ``d_x``, image right ``d_y`` and image up ``-d_z``.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink2

from gcs_tracker.core.camera import image_coords
from gcs_tracker.core.geodesy import GeoOrigin, enu_to_geodetic
from gcs_tracker.core.gimbal_camera import (
    camera_attitude_from_gimbal,
    quaternion_to_matrix,
    turn_about,
)
from gcs_tracker.core.params import CameraParams
from gcs_tracker.service.adapters.mavlink.tlog import TlogWriter
from gcs_tracker.tools.score import camera_from_args, read_jsonl, score_logs
from gcs_tracker.tools.tlog_track import vehicle_rows_from_tlog

ORIGIN = GeoOrigin(47.397742, 8.545594, 488.0)
T0 = 1_700_000_000.0
ALT = 100.0
FOV = math.radians(70.0)


def _q(roll_deg: float, pitch_deg: float, yaw_deg: float) -> list[float]:
    r, p, y = (math.radians(v) / 2 for v in (roll_deg, pitch_deg, yaw_deg))
    cr, sr, cp, sp, cy, sy = (
        math.cos(r),
        math.sin(r),
        math.cos(p),
        math.sin(p),
        math.cos(y),
        math.sin(y),
    )
    return [
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    ]


def _direct_uv(q: list[float], r_enu: np.ndarray) -> tuple[float, float, float]:
    r_ned = np.array([r_enu[1], r_enu[0], -r_enu[2]])
    d = quaternion_to_matrix(q).T @ r_ned
    t = math.tan(FOV / 2)
    return d[0], d[1] / (d[0] * t), -d[2] / (d[0] * t)


@settings(max_examples=60, deadline=None)
@given(
    st.floats(-25, 25), st.floats(-89, -50), st.floats(-179, 179),
    st.floats(-60, 60), st.floats(-60, 60),
)  # fmt: skip
def test_the_equivalent_attitude_projects_as_the_gimbal_camera(
    roll: float, pitch: float, yaw: float, east: float, north: float
) -> None:
    q = _q(roll, pitch, yaw)
    vp = np.array([3.0, -2.0, ALT])
    target = np.array([[[vp[0] + east, vp[1] + north]]])  # (T=1, n=1, 2)
    c_roll, c_pitch, c_yaw = camera_attitude_from_gimbal(np.array([q]))
    turned = turn_about(target, vp[None, :], c_yaw)
    cam = CameraParams(gimbaled=False, fov_h_rad=FOV, fov_v_rad=FOV)
    # image_coords takes the paper's phi = roll, theta = -pitch (as in_frame_mask converts)
    uv = image_coords(turned[0], vp, c_roll[0], -c_pitch[0], cam)[0]
    depth, u, v = _direct_uv(q, np.array([east, north, -ALT]))
    assert depth > 0
    np.testing.assert_allclose(uv, [u, v], atol=1e-9)


def test_nadir_is_the_models_nadir() -> None:
    roll, pitch, yaw = camera_attitude_from_gimbal(_q(0, -90, 0))
    assert (float(roll), float(pitch), float(yaw)) == pytest.approx((0, 0, 0), abs=1e-12)


def _geo(east: float, north: float) -> tuple[float, float]:
    lat, lon, _ = enu_to_geodetic(ORIGIN, [east, north, 0.0])
    return float(lat), float(lon)


TARGETS = {"east100": (100.0, 0.0), "west100": (-100.0, 0.0), "north100": (0.0, 100.0)}


def _logs(tmp_path: Path, gimbal_q: list[float] | None) -> tuple[list, list]:
    lat0, lon0 = _geo(0.0, 0.0)
    veh = []
    for k in range(101):
        row = {
            "t_s": T0 + 0.1 * k, "lat_deg": lat0, "lon_deg": lon0, "alt_m": ALT,
            "roll_rad": 0.0, "pitch_rad": 0.0, "thrust": 0.5, "mode": "OFFBOARD", "armed": True,
        }  # fmt: skip
        if gimbal_q is not None:
            row["gimbal_q"] = gimbal_q
        veh.append(row)
    tgt = []
    for k in range(11):
        for tid, (e, n) in TARGETS.items():
            lat, lon = _geo(e, n)
            tgt.append({"t_s": T0 + k, "id": tid, "lat_deg": lat, "lon_deg": lon})
    vp, tp = tmp_path / "v.jsonl", tmp_path / "t.jsonl"
    vp.write_text("\n".join(json.dumps(r) for r in veh) + "\n")
    tp.write_text("\n".join(json.dumps(r) for r in tgt) + "\n")
    return read_jsonl(vp, ["t_s"]).rows, read_jsonl(tp, ["t_s"]).rows


GIMBALED = camera_from_args("gimbaled", 70.0, 70.0, 0.0)


def test_without_a_logged_attitude_nadir_is_assumed_and_said(tmp_path: Path) -> None:
    m = score_logs(*_logs(tmp_path, None), GIMBALED)
    assert m["camera_attitude"] == {"logged": 0, "assumed_nadir": 101}
    assert m["out_of_frame_pct"] == pytest.approx(100.0)  # 100 m off at 100 m: tan 45 > tan 35


def test_a_logged_nadir_scores_as_the_assumed_one(tmp_path: Path) -> None:
    assumed = score_logs(*_logs(tmp_path, None), GIMBALED)
    logged = score_logs(*_logs(tmp_path, _q(0, -90, 0)), GIMBALED)
    assert logged["camera_attitude"] == {"logged": 101, "assumed_nadir": 0}
    assert logged["out_of_frame_pct"] == assumed["out_of_frame_pct"]


def test_a_gimbal_looking_east_sees_east_not_west(tmp_path: Path) -> None:
    """Pitch -70 (20 deg off nadir), yaw 90 (east): x in [100 tan(-15), 100 tan 55] at y 0."""
    m = score_logs(*_logs(tmp_path, _q(0, -70, 90)), GIMBALED)
    seen = m["per_target_in_frame_pct"]
    assert seen == {"east100": 100.0, "west100": 0.0, "north100": 0.0}
    m = score_logs(*_logs(tmp_path, _q(0, -70, 0)), GIMBALED)  # the same tilt, north
    assert m["per_target_in_frame_pct"] == {"east100": 0.0, "west100": 0.0, "north100": 100.0}


def test_a_bad_logged_quaternion_falls_back_to_nadir(tmp_path: Path) -> None:
    m = score_logs(*_logs(tmp_path, [0.0, 0.0, 0.0, 0.0]), GIMBALED)
    assert m["camera_attitude"] == {"logged": 0, "assumed_nadir": 101}


def test_the_fixed_camera_ignores_the_gimbal(tmp_path: Path) -> None:
    m = score_logs(*_logs(tmp_path, _q(0, -70, 90)), camera_from_args("fixed", 70.0, 70.0, 0.0))
    assert m["camera_attitude"] == "body" and m["per_target_in_frame_pct"]["east100"] == 0.0


def test_a_tlog_carries_the_gimbal_attitude_turned_to_north(tmp_path: Path) -> None:
    path = tmp_path / "g.tlog"
    clock = iter(T0 + 0.01 * k for k in range(100))
    writer = TlogWriter(path, lambda: next(clock))
    veh = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    gcs = mavlink2.MAVLink(None, srcSystem=1, srcComponent=191)
    armed = mavlink2.MAV_MODE_FLAG_SAFETY_ARMED | mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    q_vehicle = _q(0, -70, 0)  # yaw 0 from the heading
    for mav, msg in [
        (veh, veh.heartbeat_encode(13, 12, armed, 6 << 16, 4, 3)),
        (veh, veh.attitude_encode(10, 0.0, 0.0, math.radians(90.0), 0, 0, 0)),
        (gcs, gcs.set_attitude_target_encode(0, 1, 1, 7, [1, 0, 0, 0], 0, 0, 0, 0.5)),
        (veh, veh.gimbal_device_attitude_status_encode(
            0, 0, 20, 4 | 8 | 32, q_vehicle, 0, 0, 0, 0, math.nan, math.nan, 1)),
        (veh, veh.global_position_int_encode(30, 473977420, 85455940, 588000, 100000, 0, 0, 0, 0)),
        (veh, veh.gimbal_device_attitude_status_encode(
            0, 0, 40, 32, [0.0, 0.0, 0.0, 0.0], 0, 0, 0, 0, 0.0, 0.0, 1)),
    ]:  # fmt: skip
        writer.write(msg.pack(mav))
    writer.close()
    rows, skipped, first = vehicle_rows_from_tlog(path)
    (row,) = rows
    # delta_yaw NaN: ATTITUDE's heading (90 deg) turns it east
    _roll, pitch, yaw = camera_attitude_from_gimbal(np.array(row["gimbal_q"]))
    assert math.degrees(float(pitch)) == pytest.approx(20.0, abs=1e-4)
    assert math.degrees(float(yaw)) == pytest.approx(90.0, abs=1e-4)
    assert skipped == 1 and "not a rotation" in (first or "")
