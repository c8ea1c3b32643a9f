"""A broker outage in the real loop (a measurement, not a test).

``.venv/bin/python scripts/broker_outage.py OUT SPEED OUTAGE_S``: the demo's processes
(authenticated Mosquitto, sim-vehicle, tracker, replay) track for 25 scaled s, the broker
is stopped for OUTAGE_S scaled s and restarted on the same port, they track 25 s more.
Prints, from the truth logs: the vehicle's drift during the outage and while held (from
``targets.stale_after_s`` = 5 s into it), its peak ground speed (0.5 s windows) before and
after, and the targets' peak speed; the reconnect times are in OUT/tracker.log and
OUT/replay.log ("MQTT connected") against ``t_up_unix``.
"""

import contextlib
import json
import sys
import time
from pathlib import Path

import numpy as np

from gcs_tracker.core.geodesy import GeoOrigin, geodetic_to_enu
from gcs_tracker.tools.demo import (
    HOME,
    DemoOptions,
    start_broker,
    vehicle_args,
)
from gcs_tracker.tools.processes import ChildProcesses, mosquitto_binary, wait_tcp
from gcs_tracker.tools.status_log import wait_running, wait_tracking
from gcs_tracker.tools.vehicle_links import start_vehicle

out = Path(sys.argv[1])
speed = float(sys.argv[2])
outage_s = float(sys.argv[3])
out.mkdir(parents=True, exist_ok=True)
for n in ("vehicle.jsonl", "targets.jsonl", "status.jsonl"):
    (out / n).unlink(missing_ok=True)
opts = DemoOptions(speed=speed, out=out, duration_s=200)
procs = ChildProcesses()
anchor = time.time()
scaled = [f"--speed={speed:g}", f"--clock-anchor-s={anchor!r}"]
try:
    url, kind, cred = start_broker(procs, out, None)
    port = int(url.rsplit(":", 1)[1])
    link = start_vehicle(procs, out, vehicle_args(out, opts, anchor), "udp", contextlib.ExitStack())
    tracker = procs.start(
        "tracker",
        [
            sys.executable,
            "-m",
            "gcs_tracker.cli",
            f"--link={link}",
            f"--mqtt={url}",
            *cred["tracker"],
            *scaled,
            f"--status-log={out / 'status.jsonl'}",
            "--set=origin.mode=home",
        ],
        out,
    )
    wait_running(tracker, out / "status.jsonl", 90)
    procs.start(  # the tracker takes off at the first admitted fix
        "replay",
        [
            sys.executable,
            "-m",
            "gcs_tracker.cli",
            "replay",
            "--scenario=walk",
            "--seed=0",
            *scaled,
            f"--mqtt={url}",
            *cred["replay"],
            f"--origin={HOME}",
            f"--targets-log={out / 'targets.jsonl'}",
            "--duration-s=200",
            "--source=synthetic",
            "-v",
        ],
        out,
    )
    wait_tracking(tracker, out / "status.jsonl", 90)
    time.sleep(25 / speed)
    t_down = time.time()
    procs.stop("broker")
    time.sleep(outage_s / speed)
    proc = procs.start("broker", [mosquitto_binary(), "-c", str(out / "mosquitto.conf")], out)
    wait_tcp(port, proc, 15.0, "broker")
    t_up = time.time()
    time.sleep(25 / speed)
    print("tracker alive:", tracker.poll() is None)
    procs.stop("replay")
    procs.stop("tracker", 20)
    time.sleep(1)
    procs.stop("sim-vehicle")
    procs.stop("broker")
finally:
    procs.stop_all()
# scaled times
ts_down = anchor + (t_down - anchor) * speed
ts_up = anchor + (t_up - anchor) * speed
origin = GeoOrigin(*map(float, HOME.split(",")))
V = [json.loads(l) for l in (out / "vehicle.jsonl").read_text().splitlines() if l.strip()]
t = np.array([anchor + (r["t_unix_s"] - anchor) * speed for r in V])
enu = np.array([geodetic_to_enu(origin, r["lat_deg"], r["lon_deg"])[:2] for r in V])
T = [json.loads(l) for l in (out / "targets.jsonl").read_text().splitlines() if l.strip()]


def spd(a, b):
    m = (t >= a) & (t <= b)
    tt, pp = t[m], enu[m]
    # speed over 0.5 s windows
    v = []
    for i in range(len(tt)):
        j = np.searchsorted(tt, tt[i] + 0.5)
        if j < len(tt):
            v.append(np.linalg.norm(pp[j] - pp[i]) / (tt[j] - tt[i]))
    return max(v) if v else float("nan")


m = (t >= ts_down) & (t <= ts_up)
p0 = enu[np.argmax(t >= ts_down)]
drift = np.max(np.linalg.norm(enu[m] - p0, axis=1))
ids = sorted({r["id"] for r in T})
tt_t = {i: np.array([r["t_s"] for r in T if r["id"] == i]) for i in ids}
pt = {
    i: np.array(
        [geodetic_to_enu(origin, r["lat_deg"], r["lon_deg"])[:2] for r in T if r["id"] == i]
    )
    for i in ids
}
tgt_speed = max(
    np.max(np.linalg.norm(np.diff(pt[i], axis=0), axis=1) / np.diff(tt_t[i])) for i in ids
)
# status: first fix after broker back
S = [json.loads(l) for l in (out / "status.jsonl").read_text().splitlines() if l.strip()]
stale = ts_down + 5.0
ms = (t >= stale) & (t <= ts_up)
drift_hold = float(np.max(np.linalg.norm(enu[ms] - enu[np.argmax(t >= stale)], axis=1)))
print(
    json.dumps(
        {
            "outage_scaled_s": ts_up - ts_down,
            "t_up_unix": t_up,
            "drift_while_held_m": drift_hold,
            "drift_during_outage_m": float(drift),
            "peak_speed_before_m_s": spd(ts_down - 20, ts_down),
            "peak_speed_after_m_s": spd(ts_up, ts_up + 25 - 1),
            "max_target_speed_m_s": float(tgt_speed),
        },
        indent=1,
    )
)
