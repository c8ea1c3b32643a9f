"""MAVProxy as the router between sim-vehicle and two ground stations (a measurement).

``.venv/bin/python scripts/mavproxy_router.py [OUT [SPEED [DURATION_S]]]`` (defaults
``out/mavproxy``, 2, 120). Needs MAVProxy in the venv:
``.venv/bin/pip install --no-deps mavproxy pymavlink future pyserial fastcrc``.

1. ``OUT/direct``: the demo as it ships (walk, gimbaled 40 deg, seed 0): sim-vehicle and
   the tracker linked directly over UDP.
2. ``OUT/routed``: the same scenario with MAVProxy in between, as a drone team runs it:
   sim-vehicle sends to MAVProxy's master port as PX4 SITL does
   (``udpout:127.0.0.1:M``; MAVProxy ``--master=udpin:127.0.0.1:M``), and MAVProxy serves
   *one* output port (``--out=udpin:127.0.0.1:P``) to which both the tracker
   (``--link udpout:127.0.0.1:P``) and a second ground station (pymavlink, system 254,
   heartbeating at 1 Hz) connect. ``--streamrate=-1``: MAVProxy leaves the vehicle's
   stream rates alone.

Printed (and written to ``OUT/router.json``): the scores of both runs (and of their
flights seen by a fixed camera, a score that is not 0 when tracking is good), and for each
ground station of the routed run the rate at which it received HEARTBEAT, ATTITUDE,
LOCAL_POSITION_NED and GLOBAL_POSITION_INT over the scored window, against sim-vehicle's
configured rates (``sim_vehicle.telemetry.STREAMS``, simulated seconds). The tracker's
rates come from its ``.tlog``; the second station counts what it receives.
"""

from __future__ import annotations

import json
import shutil
import socket
import sys
import threading
import time
from pathlib import Path

from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink2

from gcs_tracker.service.adapters.mavlink.tlog import read_tlog
from gcs_tracker.tools.demo import (
    HOME,
    DemoOptions,
    run_demo,
    start_broker,
    vehicle_args,
)
from gcs_tracker.tools.processes import ChildProcesses, free_port
from gcs_tracker.tools.score import (
    TARGET_KEYS,
    VEHICLE_KEYS,
    camera_from_args,
    read_jsonl,
    rejection_times,
    score_logs,
)
from gcs_tracker.tools.status_log import wait_tracking
from sim_vehicle.telemetry import STREAMS

FOV_DEG = 40.0
SEED = 0
WATCHED = ("HEARTBEAT", "ATTITUDE", "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT")
CONFIGURED_HZ = {
    name: 1.0 / STREAMS[getattr(mavlink2, f"MAVLINK_MSG_ID_{name}")][1]  # type: ignore[operator]
    for name in WATCHED
}


class SecondStation(threading.Thread):
    """A pymavlink ground station on MAVProxy's output port: heartbeats, counts."""

    def __init__(self, port: int, speed: float, anchor_s: float) -> None:
        super().__init__(name="second-gcs", daemon=True)
        self.conn = mavutil.mavlink_connection(
            f"udpout:127.0.0.1:{port}", source_system=254, source_component=190, dialect="common"
        )
        self.speed, self.anchor_s = speed, anchor_s
        self.stamps: dict[str, list[float]] = {name: [] for name in WATCHED}
        self.stop = threading.Event()

    def run(self) -> None:
        next_beat = 0.0
        while not self.stop.is_set():
            now = time.monotonic()
            if now >= next_beat:
                self.conn.mav.heartbeat_send(6, 8, 0, 0, 4)  # MAV_TYPE_GCS, no autopilot
                next_beat = now + 1.0 / self.speed
            msg = self.conn.recv_match(blocking=True, timeout=0.05)
            if msg is None or msg.get_srcSystem() != 1 or msg.get_srcComponent() != 1:
                continue
            if (kind := msg.get_type()) in self.stamps:
                t = self.anchor_s + self.speed * (time.time() - self.anchor_s)
                self.stamps[kind].append(t)


def rates(stamps: dict[str, list[float]], t0: float, t1: float) -> dict[str, float]:
    """Received per scaled second in [t0, t1], as a share of the configured rate (%)."""
    span = t1 - t0
    return {
        k: 100.0 * sum(t0 <= t <= t1 for t in v) / span / CONFIGURED_HZ[k]
        for k, v in stamps.items()
    }


def tlog_stamps(path: Path) -> dict[str, list[float]]:
    stamps: dict[str, list[float]] = {name: [] for name in WATCHED}
    for t, msg in read_tlog(path):
        if (msg.get_srcSystem(), msg.get_srcComponent()) == (1, 1) and msg.get_type() in stamps:
            stamps[msg.get_type()].append(t)
    return stamps


def routed(out: Path, speed: float, duration_s: float) -> tuple[dict, dict, dict]:
    """The routed run: (metrics, tracker rates %, second station rates %)."""
    binary = shutil.which("mavproxy.py", path=str(Path(sys.executable).parent))
    if binary is None:
        sys.exit("mavproxy.py is not installed in this venv (see the module doc)")
    out.mkdir(parents=True, exist_ok=True)
    for name in ("vehicle.jsonl", "targets.jsonl", "status.jsonl", "tracker.tlog"):
        (out / name).unlink(missing_ok=True)
    opts = DemoOptions(duration_s=duration_s, speed=speed, fov_deg=FOV_DEG, out=out, seed=SEED)
    procs, anchor = ChildProcesses(), time.time()
    scaled = [f"--speed={speed:g}", f"--clock-anchor-s={anchor!r}"]
    master, shared = free_port(socket.SOCK_DGRAM), free_port(socket.SOCK_DGRAM)
    station = None
    try:
        url, _, cred = start_broker(procs, out, None)
        router = [sys.executable, binary, f"--master=udpin:127.0.0.1:{master}",
                  f"--out=udpin:127.0.0.1:{shared}", "--daemon", "--non-interactive",
                  "--streamrate=-1", f"--state-basedir={out}",
                  "--logfile=mavproxy.tlog"]  # fmt: skip
        procs.start("mavproxy", router, out)
        time.sleep(2.0)  # MAVProxy binds its ports (UDP drops what comes before)
        procs.start("sim-vehicle", [sys.executable, "-m", "sim_vehicle", "--link",
                                    f"udpout:127.0.0.1:{master}",
                                    *vehicle_args(out, opts, anchor)], out)  # fmt: skip
        station = SecondStation(shared, speed, anchor)
        station.start()
        tracker = procs.start("tracker", [sys.executable, "-m", "gcs_tracker.cli",
                                          f"--link=udpout:127.0.0.1:{shared}", f"--mqtt={url}",
                                          *cred.get("tracker", []), *scaled, "--camera=gimbaled",
                                          f"--status-log={out / 'status.jsonl'}",
                                          "--set=origin.mode=home", f"--fov-deg={FOV_DEG}",
                                          f"--tlog={out / 'tracker.tlog'}"], out)  # fmt: skip
        wait_tracking(tracker, out / "status.jsonl", 90.0)
        replay = procs.start("replay", [sys.executable, "-m", "gcs_tracker.cli", "replay",
                                        "--scenario=walk", f"--seed={SEED}", *scaled,
                                        f"--mqtt={url}", *cred.get("replay", []),
                                        f"--origin={HOME}",
                                        f"--targets-log={out / 'targets.jsonl'}",
                                        f"--duration-s={duration_s:g}"], out)  # fmt: skip
        replay.wait(timeout=duration_s / speed + 60.0)
        procs.stop("tracker", timeout_s=20.0)
        time.sleep(1.0)
    finally:
        if station is not None:
            station.stop.set()
        procs.stop_all()
    camera = camera_from_args("gimbaled", FOV_DEG, FOV_DEG, 0.0)
    metrics = score_logs(read_jsonl(out / "vehicle.jsonl", VEHICLE_KEYS).rows,
                         read_jsonl(out / "targets.jsonl", TARGET_KEYS).rows, camera,
                         rejected_at=rejection_times(out / "status.jsonl"))  # fmt: skip
    t0, t1 = metrics["t_start_s"], metrics["t_end_s"]
    assert station is not None
    return metrics, rates(tlog_stamps(out / "tracker.tlog"), t0, t1), rates(station.stamps, t0, t1)


def fixed_camera_pct(run: Path) -> float:
    """The run's flight scored with a fixed (body-mounted) camera: tilt moves its footprint,
    so frames are lost and two runs' scores differ where their attitudes do."""
    camera = camera_from_args("fixed", FOV_DEG, FOV_DEG, 0.0)
    m = score_logs(read_jsonl(run / "vehicle.jsonl", VEHICLE_KEYS).rows,
                   read_jsonl(run / "targets.jsonl", TARGET_KEYS).rows, camera,
                   rejected_at=rejection_times(run / "status.jsonl"))  # fmt: skip
    return float(m["out_of_frame_pct"])


def main() -> int:
    out = Path(sys.argv[1] if len(sys.argv) > 1 else "out/mavproxy")
    speed = float(sys.argv[2]) if len(sys.argv) > 2 else 2.0
    duration_s = float(sys.argv[3]) if len(sys.argv) > 3 else 120.0
    direct = run_demo(DemoOptions(duration_s=duration_s, speed=speed, fov_deg=FOV_DEG,
                                  out=out / "direct", seed=SEED))  # fmt: skip
    metrics, tracker_pct, station_pct = routed(out / "routed", speed, duration_s)
    keys = ("out_of_frame_pct", "normalized_flight_time_pct", "mean_altitude_m", "n_samples")
    fixed = {run: fixed_camera_pct(out / run) for run in ("direct", "routed")}
    result = {
        "speed": speed, "duration_s": duration_s, "configured_hz": CONFIGURED_HZ,
        "direct": {k: direct[k] for k in keys}, "routed": {k: metrics[k] for k in keys},
        "fixed_camera_out_of_frame_pct": fixed,
        "tracker_received_pct": tracker_pct, "second_station_received_pct": station_pct,
    }  # fmt: skip
    (out / "router.json").write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
