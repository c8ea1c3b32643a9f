"""The session report (tools/report.py reading the logs, sim/session_report.py drawing them).

A session folder written here in the demo's formats (truth logs, status log, metrics)
becomes one HTML file that needs nothing else: every picture a PNG in a data: URI, no
address outside the file, the reasons escaped; the rejections and refused fixes listed,
the target states read from the status log, a .tlog named. ``gcs-tracker simulate``
writes the same report for an offline session. The demo's own report is opened offline
in a browser by tests/test_ui_browser.py.
"""

from __future__ import annotations

import base64
import json
import math
import re
from pathlib import Path

import numpy as np
import pytest

from gcs_tracker.core.geodesy import GeoOrigin, enu_to_geodetic
from gcs_tracker.tools.report import main, session_data

HOME = GeoOrigin(47.397742, 8.545594, 488.0)
T0 = 1_800_000_000.0
EVIL = "<script>alert(1)</script> too far"


def _write_session(folder: Path, with_metrics: bool = True) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    with (folder / "vehicle.jsonl").open("w") as fh:
        for k in range(400):  # 40 s at 10 Hz: climb, then fly east at 2 m/s, 30 m up
            t = T0 + 0.1 * k
            east = max(0.0, 0.2 * (k - 100))
            lat, lon, _ = enu_to_geodetic(HOME, [east, 5.0, 0.0])
            row = {"t_s": 0.1 * k, "t_unix_s": t, "lat_deg": float(lat), "lon_deg": float(lon),
                   "alt_m": min(30.0, 0.3 * k), "roll_rad": 0.05, "pitch_rad": -0.1,
                   "thrust": 0.5, "mode": "OFFBOARD" if k >= 100 else "AUTO.TAKEOFF",
                   "armed": True}  # fmt: skip
            fh.write(json.dumps(row) + "\n")
    with (folder / "targets.jsonl").open("w") as fh:
        for k in range(11, 40):
            for j in range(3):
                lat, lon, _ = enu_to_geodetic(HOME, [2.0 * (k - 10) + 5 * j, 10.0 * j, 0.0])
                row = {"t_s": T0 + k, "id": f"t{j}", "lat_deg": float(lat), "lon_deg": float(lon)}
                fh.write(json.dumps(row) + "\n")
    with (folder / "status.jsonl").open("w") as fh:
        for k in range(11, 40):
            states = {"t0": "active", "t1": "active" if k < 25 else "stale",
                      "t2": "active" if k < 30 else "rejected"}  # fmt: skip
            targets = [
                {"id": tid, "state": st, "age_s": 0.5, "reason": EVIL if st == "rejected" else None}
                for tid, st in states.items()
            ]
            doc = {"t_s": T0 + k, "targets": targets, "desired_alt_m": 30.0 + 0.1 * k,
                   "fix_rejections": {"unconfirmed": 3, "too_far": k // 10}}  # fmt: skip
            fh.write(json.dumps(doc) + "\n")
        fh.write("not json\n")  # a torn last line is skipped
    if with_metrics:
        metrics = {"out_of_frame_pct": 12.5, "normalized_flight_time_pct": 97.0,
                   "mean_altitude_m": 29.0, "camera": "fixed", "fov_h_deg": 60.0,
                   "fov_v_deg": 40.0, "z_max_m": 120.0}  # fmt: skip
        (folder / "metrics.json").write_text(json.dumps(metrics))


def test_the_report_is_one_self_contained_file(tmp_path: Path) -> None:
    folder = tmp_path / "session"
    _write_session(folder)
    (folder / "flight.tlog").write_bytes(b"\x00")
    assert main([str(folder)]) == 0
    text = (folder / "report.html").read_text()
    assert len(text.encode()) < 5 * 1024 * 1024
    # nothing from outside: no address, no other file; every picture embedded and a PNG
    assert not re.search(r"(src|href)\s*=\s*['\"](?!data:)", text)
    assert "http://" not in text and "https://" not in text
    pictures = re.findall(r"src='data:image/png;base64,([A-Za-z0-9+/=]+)'", text)
    assert len(pictures) == 3  # ground tracks, altitude and tilt, target states
    assert all(base64.b64decode(p)[:8] == b"\x89PNG\r\n\x1a\n" for p in pictures)
    # what it says
    assert "<script>alert" not in text and "&lt;script&gt;alert(1)&lt;/script&gt; too far" in text
    assert "<td>out_of_frame_pct</td><td>12.5</td>" in text
    assert "<td>too_far</td><td>3</td>" in text  # the last status's refusal counts
    assert "flight.tlog" in text
    assert "<td>30.0</td><td>t2</td>" in text  # rejected 30 s after the first vehicle sample


def test_the_report_data_follow_the_logs(tmp_path: Path) -> None:
    folder = tmp_path / "session"
    _write_session(folder)
    data = session_data(folder)
    assert data.camera.name == "fixed" and math.degrees(data.camera.fov_v_rad) == pytest.approx(40)
    assert data.z_max_m == 120.0
    assert data.vehicle_enu_m[-1, 0] == pytest.approx(0.2 * 299, abs=0.05)
    assert data.vehicle_enu_m[-1, 1] == pytest.approx(0.0, abs=0.05)  # from its first position
    assert data.theta_rad[0] == pytest.approx(0.1)  # paper theta = -MAVLink pitch
    assert sorted(data.targets) == ["t0", "t1", "t2"]
    assert data.targets["t2"][0, 1:] == pytest.approx([2.0 + 10.0, 20.0 - 5.0], abs=0.05)
    states = dict(data.states)
    assert states[T0 + 24]["t1"] == "active" and states[T0 + 25]["t1"] == "stale"
    assert [(t - T0, tid) for t, tid, _ in data.rejections] == [(30.0, "t2")]
    assert data.planned is not None and data.planned[0, 1] == pytest.approx(31.1)


def test_without_metrics_the_logs_are_scored(tmp_path: Path) -> None:
    folder = tmp_path / "session"
    _write_session(folder, with_metrics=False)
    data = session_data(folder)
    assert 0.0 <= data.metrics["out_of_frame_pct"] <= 100.0
    assert any("scored from the truth logs" in n for n in data.notes)


def test_a_folder_without_logs_is_refused_clearly(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main([str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "vehicle.jsonl" in err and not (tmp_path / "report.html").exists()


def test_simulate_writes_the_same_report(tmp_path: Path) -> None:
    from gcs_tracker.sim.simulate_cli import main as simulate

    out = tmp_path / "sim"
    code = simulate(["--scenario", "walk", "--rogue", "--duration-s", "30", "--source",
                     "synthetic", "--out", str(out)])  # fmt: skip
    assert code == 0
    text = (out / "report.html").read_text()
    assert len(re.findall(r"src='data:image/png;base64,", text)) == 3
    assert "offline session" in text and "out_of_frame_pct" in text
    assert np.isfinite(
        json.loads((out / "metrics.json").read_text())["metrics"]["out_of_frame_pct"]
    )
