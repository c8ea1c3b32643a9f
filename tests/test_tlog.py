"""``.tlog``: the writer's format read back by pymavlink's own log reader and by
``mavlogdump.py``; our reader's tolerance of cut and garbled records; the link recording
what it sends and receives; a vehicle trajectory rebuilt from a log; the MAVSDK refusal."""

from __future__ import annotations

import asyncio
import os
import shutil
import socket
import struct
import subprocess
import sys
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from gcs_tracker.config import run
from gcs_tracker.errors import ConfigError, InputError
from gcs_tracker.service.adapters.mavlink.link import MavlinkLink
from gcs_tracker.service.adapters.mavlink.tlog import TlogRead, TlogWriter, read_tlog
from gcs_tracker.tools.tlog_track import vehicle_rows_from_tlog

T0_S = 1_700_000_000.0
OFFBOARD = 6 << 16  # PX4 main mode 6
ARMED_CUSTOM = mavlink2.MAV_MODE_FLAG_SAFETY_ARMED | mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED


class StepClock:
    """A clock that advances 10 ms per reading (each record gets its own stamp)."""

    def __init__(self) -> None:
        self.t_s = T0_S

    def __call__(self) -> float:
        self.t_s += 0.01
        return self.t_s


def _session(
    path: Path, autopilot: int = mavlink2.MAV_AUTOPILOT_PX4, custom_mode: int = OFFBOARD
) -> list[tuple[float, str]]:
    """A short vehicle session in a tlog: (stamp, type) of every record written."""
    clock = StepClock()
    writer = TlogWriter(path, clock)
    veh = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    gcs = mavlink2.MAVLink(None, srcSystem=1, srcComponent=191)
    msgs = [
        (veh, veh.heartbeat_encode(13, autopilot, ARMED_CUSTOM, custom_mode, 4, 3)),
        (veh, veh.global_position_int_encode(0, 473977420, 85455940, 500000, 12000, 0, 0, 0, 0)),
        (veh, veh.attitude_encode(10, 0.1, -0.2, 0.0, 0, 0, 0)),
        (gcs, gcs.set_attitude_target_encode(0, 1, 1, 7, [1, 0, 0, 0], 0, 0, 0, 0.6)),
        (veh, veh.global_position_int_encode(100, 473977430, 85455950, 501000, 13000, 0, 0, 0, 0)),
        (gcs, gcs.heartbeat_encode(18, 8, 0, 0, 4)),
    ]
    written = []
    for mav, msg in msgs:
        writer.write(msg.pack(mav))
        written.append((clock.t_s, msg.get_type()))
    writer.close()
    return written


def test_records_are_a_big_endian_microsecond_stamp_then_the_frame(tmp_path: Path) -> None:
    path = tmp_path / "s.tlog"
    written = _session(path)
    data = path.read_bytes()
    (stamp_us,) = struct.unpack(">Q", data[:8])
    assert stamp_us == round(written[0][0] * 1e6)
    assert data[8] == 0xFD  # a MAVLink 2 frame follows at once
    assert [t for _, t in written] == [m.get_type() for _, m in read_tlog(path)]
    assert [s for s, _ in written] == pytest.approx([s for s, _ in read_tlog(path)], abs=1e-6)


def test_pymavlinks_own_log_reader_reads_it(tmp_path: Path) -> None:
    """The reader behind mavlogdump.py, MAVExplorer and MAVProxy's replay."""
    from pymavlink import mavutil

    path = tmp_path / "s.tlog"
    written = _session(path)
    log = mavutil.mavlink_connection(str(path), dialect="common")
    got = []
    while (msg := log.recv_match()) is not None:
        got.append((msg._timestamp, msg.get_type()))
    assert [t for _, t in got] == [t for _, t in written]
    assert [s for s, _ in got] == pytest.approx([s for s, _ in written], abs=1e-5)


def test_mavlogdump_lists_the_messages(tmp_path: Path) -> None:
    script = shutil.which("mavlogdump.py", path=str(Path(sys.executable).parent))
    if script is None:
        pytest.skip("pymavlink's mavlogdump.py is not installed")
    path = tmp_path / "s.tlog"
    _session(path)
    out = subprocess.run(
        [sys.executable, script, "--types", "HEARTBEAT,ATTITUDE,SET_ATTITUDE_TARGET", str(path)],
        capture_output=True, text=True, timeout=60, check=True,
    ).stdout  # fmt: skip
    kinds = [line.split()[2] for line in out.splitlines() if line.strip()]
    assert kinds == ["HEARTBEAT", "ATTITUDE", "SET_ATTITUDE_TARGET", "HEARTBEAT"]


def test_a_cut_last_record_and_garbage_are_counted_not_fatal(tmp_path: Path) -> None:
    path = tmp_path / "s.tlog"
    written = _session(path)
    data = path.read_bytes()
    (tmp_path / "cut.tlog").write_bytes(data[:-5])
    report = TlogRead()
    got = list(read_tlog(tmp_path / "cut.tlog", report))
    assert len(got) == len(written) - 1 and report.bad_records == 1
    assert "cut short" in (report.first_error or "")
    first_len = 8 + 10 + data[9] + 2  # stamp + v2 header + payload + CRC
    (tmp_path / "junk.tlog").write_bytes(data[:first_len] + b"\x00junk\x01" + data[first_len:])
    report = TlogRead()
    got = list(read_tlog(tmp_path / "junk.tlog", report))
    assert [m.get_type() for _, m in got] == [t for _, t in written]
    assert report.bad_records == 1
    flipped = bytearray(data)
    flipped[first_len - 1] ^= 0xFF  # the first frame's CRC
    (tmp_path / "crc.tlog").write_bytes(bytes(flipped))
    report = TlogRead()
    assert len(list(read_tlog(tmp_path / "crc.tlog", report))) == len(written) - 1
    assert report.bad_records == 1
    with pytest.raises(InputError, match="cannot read tlog"):
        list(read_tlog(tmp_path / "missing.tlog"))


def test_signed_frames_are_read_at_their_full_length(tmp_path: Path) -> None:
    """A MAVLink 2 frame with a signature is 13 bytes longer: the next record follows it."""
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    mav.signing.secret_key = bytes(range(32))
    mav.signing.sign_outgoing = True
    mav.signing.timestamp = 1
    path = tmp_path / "signed.tlog"
    writer = TlogWriter(path, StepClock())
    for k in range(3):
        writer.write(mav.attitude_encode(k, 0.1 * k, 0.0, 0.0, 0, 0, 0).pack(mav))
    writer.close()
    report = TlogRead()
    got = list(read_tlog(path, report))
    assert [m.time_boot_ms for _, m in got] == [0, 1, 2] and report.bad_records == 0


def test_a_vehicle_trajectory_from_a_tlog(tmp_path: Path) -> None:
    path = tmp_path / "s.tlog"
    written = _session(path)
    rows, skipped, first = vehicle_rows_from_tlog(path)
    assert skipped == 1 and "before" in (first or "")  # the first position: no setpoint yet
    (row,) = rows
    assert row["t_s"] == row["t_unix_s"] == pytest.approx(written[4][0], abs=1e-6)
    assert (row["lat_deg"], row["lon_deg"]) == pytest.approx((47.397743, 8.545595))
    assert row["alt_m"] == pytest.approx(13.0)  # relative_alt, mm -> m (not the AMSL 501)
    assert (row["roll_rad"], row["pitch_rad"]) == pytest.approx((0.1, -0.2))
    assert row["thrust"] == pytest.approx(0.6)
    assert (row["mode"], row["armed"]) == ("OFFBOARD", True)


def test_an_arducopter_tlog_names_its_modes_as_arducopter_does(tmp_path: Path) -> None:
    """custom_mode 4 of an ArduPilot hexarotor is GUIDED (PX4's table would say UNKNOWN)."""
    path = tmp_path / "copter.tlog"
    _session(path, mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA, 4)
    (row,) = vehicle_rows_from_tlog(path)[0]
    assert (row["mode"], row["armed"]) == ("GUIDED", True)


def test_a_tlog_without_a_vehicle_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "gcs.tlog"
    writer = TlogWriter(path, StepClock())
    gcs = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
    writer.write(gcs.heartbeat_encode(6, 8, 0, 0, 4).pack(gcs))
    writer.close()
    with pytest.raises(InputError, match="holds no vehicle position"):
        vehicle_rows_from_tlog(path)


async def test_the_link_records_what_it_sends_and_receives(tmp_path: Path) -> None:
    vehicle = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    vehicle.bind(("127.0.0.1", 0))
    vehicle.setblocking(False)
    port = vehicle.getsockname()[1]
    writer = TlogWriter(tmp_path / "link.tlog", StepClock())
    link = MavlinkLink(f"udpout:127.0.0.1:{port}", tlog=writer)
    veh = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    try:
        connecting = asyncio.create_task(link.connect(timeout_s=5.0))
        loop = asyncio.get_running_loop()
        _, addr = await asyncio.wait_for(loop.sock_recvfrom(vehicle, 4096), 5.0)
        vehicle.sendto(veh.heartbeat_encode(2, 12, 0, 0, 3).pack(veh), addr)
        await connecting
        await link.send_attitude(0.1, 0.0, 0.55)
        await asyncio.sleep(0.05)
    finally:
        await link.close()
        writer.close()
        vehicle.close()
    got = [
        (m.get_type(), m.get_srcSystem(), m.get_srcComponent()) for _, m in read_tlog(writer.path)
    ]
    assert ("HEARTBEAT", 1, 1) in got  # received from the vehicle
    assert ("HEARTBEAT", 1, 191) in got  # our own, sent
    sent = [m for _, m in read_tlog(writer.path) if m.get_type() == "SET_ATTITUDE_TARGET"]
    assert sent and sent[0].thrust == pytest.approx(0.55)
    stamps = [t for t, _ in read_tlog(writer.path)]
    assert stamps == sorted(stamps) and stamps[0] > T0_S


def test_a_tlog_is_refused_with_the_mavsdk_backend(tmp_path: Path, capsys) -> None:
    from gcs_tracker.config.settings import Settings

    settings = Settings.model_validate({"mavlink": {"backend": "mavsdk"}})
    with pytest.raises(ConfigError, match="--tlog needs the pymavlink backend"):
        run.check_tlog_backend(settings, tmp_path / "x.tlog")
    run.check_tlog_backend(settings, None)
    code = run.main(["--backend", "mavsdk", "--tlog", str(tmp_path / "x.tlog")])
    assert code == run.CONFIG_ERROR_EXIT
    assert "--tlog needs the pymavlink backend" in capsys.readouterr().err
    assert not (tmp_path / "x.tlog").exists()  # refused before anything was opened


def test_sim_vehicle_tlog_records_only_what_it_sent(tmp_path: Path) -> None:
    """sim-vehicle with nobody to talk to writes nothing it did not send."""
    path = tmp_path / "v.tlog"
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    subprocess.run(
        [sys.executable, "-m", "sim_vehicle", "--link", "udpin:127.0.0.1:0", "--speed", "20",
         "--duration", "2", "--tlog", str(path)],
        capture_output=True, timeout=60, check=True, env=env,
    )  # fmt: skip
    assert path.exists() and path.stat().st_size == 0
