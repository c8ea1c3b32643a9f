"""``gcs-tracker demo``: the whole loop on one machine, as separate processes over sockets.

1. an MQTT broker: the one at ``--mqtt``, else Debian's ``mosquitto`` on a free loopback
   port with authentication (fresh passwords for ``tracker`` and ``replay`` and the ACL of
   :mod:`gcs_tracker.tools.broker_auth`, in ``DIR/broker-auth``), else the embedded amqtt
   broker (:mod:`gcs_tracker.tools.embedded_broker`; anonymous, loopback only);
2. ``sim-vehicle`` (the simulated hexcopter autopilot, as PX4 or with ``--autopilot
   ardupilot`` as ArduCopter) on a free UDP port, writing its truth log ``DIR/vehicle.jsonl``;
3. the tracker (``gcs-tracker --link udp:... --mqtt ...``), status in ``DIR/status.jsonl``;
4. once the tracker is tracking, ``gcs-tracker replay`` publishes the scenario's targets
   for ``--duration-s`` simulated seconds and writes ``DIR/targets.jsonl``.

Every process runs the same scaled clock (``--speed``, one ``--clock-anchor-s``; sim-vehicle
names it ``--clock-anchor``). Then it shuts down cleanly, tracker first (the vehicle is
left hovering in its hold mode: PX4 AUTO.LOITER, ArduCopter LOITER), then the vehicle,
then the broker; scores the truth logs with ``gcs-tracker score``'s code
(:mod:`gcs_tracker.sim.metrics`), prints the metrics and writes ``DIR/metrics.json`` and
the plot ``DIR/demo.png``. Each process's output is in ``DIR/<name>.log``.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import re
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from gcs_tracker.errors import ConfigError, DemoError, GcsTrackerError
from gcs_tracker.flags import Default, add_flags, parser
from gcs_tracker.tools.broker_auth import broker_conf, write_credentials
from gcs_tracker.tools.processes import (
    ChildProcesses,
    drain,
    free_port,
    mosquitto_binary,
    read_line,
    wait_tcp,
)

HOME = "47.397742,8.545594,488.0"  # sim-vehicle's default home; the replay's origin
TRACKING_TIMEOUT_S = 60.0  # wall seconds for heartbeat, arm, take-off and OFFBOARD


@dataclass(frozen=True)
class DemoOptions:
    duration_s: float = 120.0
    speed: float = 4.0
    scenario: str = "walk"
    camera: str = "gimbaled"
    fov_deg: float = 70.0
    mqtt: str | None = None
    out: Path = Path("out/demo")
    seed: int = 0
    rogue: bool = False
    source: str = "auto"
    config: Path | None = None
    particles: int | None = None  # None: the configuration's (200)
    backend: str = "pymavlink"
    autopilot: str = "px4"  # sim-vehicle's personality: "px4" or "ardupilot"
    link_delay_ms: float = 0.0  # one-way, each way (sim_vehicle.link_delay relay), scaled ms
    tracker_settings: tuple[str, ...] = ()  # --set KEY=VALUE for the tracker

    def __post_init__(self) -> None:
        if not (math.isfinite(self.duration_s) and self.duration_s > 0):
            raise ConfigError(f"--duration-s must be > 0, got {self.duration_s!r}")
        if not (math.isfinite(self.speed) and 0 < self.speed <= 50):
            raise ConfigError(f"--speed must be in (0, 50], got {self.speed!r}")
        if not (math.isfinite(self.link_delay_ms) and self.link_delay_ms >= 0):
            raise ConfigError(f"link_delay_ms must be >= 0, got {self.link_delay_ms!r}")


def start_broker(
    procs: ChildProcesses, out: Path, url: str | None
) -> tuple[str, str, dict[str, list[str]]]:
    """The broker URL, what it is (``external``, ``mosquitto`` or ``amqtt``) and the
    credential flags of ``tracker`` and ``replay`` (none for an anonymous broker)."""
    if url is not None:
        return url, "external", {}
    port = free_port()
    binary = mosquitto_binary()
    flags: dict[str, list[str]] = {}
    if binary is not None:
        auth = out / "broker-auth"
        files = write_credentials(auth)
        flags = {user: [f"--mqtt-username={user}", f"--mqtt-password-file={path}"]
                 for user, path in files.items()}  # fmt: skip
        conf = out / "mosquitto.conf"
        conf.write_text(broker_conf(port, auth))
        proc = procs.start("broker", [binary, "-c", str(conf)], out)
        kind = "mosquitto"
    else:
        cmd = [sys.executable, "-m", "gcs_tracker.tools.embedded_broker", "--port", str(port)]
        proc = procs.start("broker", cmd, out)
        kind = "amqtt"
    wait_tcp(port, proc, 15.0, f"the {kind} broker")
    return f"mqtt://127.0.0.1:{port}", kind, flags


def start_vehicle(procs: ChildProcesses, out: Path, opts: DemoOptions, anchor: float) -> int:
    """sim-vehicle on a free UDP port (it binds port 0 and says which); the port.

    Its MIS_TAKEOFF_ALT is the tracker's start altitude (MAVSDK's take-off uses it).
    """
    from gcs_tracker.config.settings import DEFAULT_CONFIG, load_settings

    start_alt_m = load_settings(opts.config or DEFAULT_CONFIG).altitude.start_alt_m
    cmd = [sys.executable, "-m", "sim_vehicle", "--link", "udpin:127.0.0.1:0",
           "--speed", f"{opts.speed:g}", "--log", str(out / "vehicle.jsonl"),
           "--clock-anchor", repr(anchor), "--home", HOME, "--seed", str(opts.seed),
           "--takeoff-alt", f"{start_alt_m:g}", "--autopilot", opts.autopilot]  # fmt: skip
    proc = procs.start("sim-vehicle", cmd, out, stdout_pipe=True)
    if proc.stdout is None:  # stdout_pipe=True: never
        raise DemoError("sim-vehicle has no stdout pipe")
    line = read_line(proc.stdout, 20.0)
    match = re.search(r"udpin:[^:\s]+:(\d+)", line or "")
    if match is None:
        raise DemoError(f"sim-vehicle did not report its port (said {line!r}); see its log")
    drain(proc.stdout, procs.logs[-1])
    return int(match.group(1))


def start_link_delay(procs: ChildProcesses, out: Path, port: int, opts: DemoOptions) -> int:
    """A relay delaying the vehicle link ``link_delay_ms`` each way; its port."""
    cmd = [sys.executable, "-m", "sim_vehicle.link_delay", f"--to=127.0.0.1:{port}",
           f"--delay-ms={opts.link_delay_ms:g}", f"--speed={opts.speed:g}"]  # fmt: skip
    proc = procs.start("link-delay", cmd, out, stdout_pipe=True)
    line = read_line(proc.stdout, 20.0) if proc.stdout is not None else None
    match = re.search(r"udpin:[^:\s]+:(\d+)", line or "")
    if match is None or proc.stdout is None:
        raise DemoError(f"the link-delay relay did not report its port (said {line!r})")
    drain(proc.stdout, procs.logs[-1])
    print(f"demo: link delayed {opts.link_delay_ms:g} ms each way", flush=True)
    return int(match.group(1))


def _last_status(path: Path) -> dict[str, Any] | None:
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except OSError:
        return None
    for line in reversed(lines):
        with contextlib.suppress(ValueError):
            doc = json.loads(line)
            if isinstance(doc, dict):
                return doc
    return None


def wait_tracking(proc: subprocess.Popen[bytes], status_path: Path, timeout_s: float) -> None:
    """Until the tracker's status says it is tracking (vehicle in OFFBOARD)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise DemoError(f"the tracker exited with code {proc.returncode}; see tracker.log")
        doc = _last_status(status_path)
        if doc is not None and doc.get("tracking"):
            return
        time.sleep(0.1)
    raise DemoError(f"the tracker was not tracking after {timeout_s} s; see tracker.log")


def run_demo(opts: DemoOptions) -> dict[str, Any]:
    """Run the demo (see the module docstring); the metrics dict (also in metrics.json)."""
    out = opts.out
    out.mkdir(parents=True, exist_ok=True)
    with _exclusive(out):
        return _run_demo(opts, out)


@contextlib.contextmanager
def _exclusive(out: Path) -> Iterator[None]:
    """One demo per output directory at a time (two would overwrite each other's logs)."""
    import fcntl

    with (out / ".demo.lock").open("w") as lock:
        try:
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            raise DemoError(f"another demo is writing to {out}; use another --out") from None
        yield


def _run_demo(opts: DemoOptions, out: Path) -> dict[str, Any]:
    from gcs_tracker.tools.score import (
        TARGET_KEYS,
        VEHICLE_KEYS,
        camera_from_args,
        read_jsonl,
        rejection_times,
        score_logs,
    )

    for name in ("vehicle.jsonl", "targets.jsonl", "status.jsonl", "metrics.json", "demo.png"):
        (out / name).unlink(missing_ok=True)
    procs = ChildProcesses()
    anchor = time.time()
    scaled = [f"--speed={opts.speed:g}", f"--clock-anchor-s={anchor!r}"]  # gcs-tracker's
    try:
        url, broker_kind, credentials = start_broker(procs, out, opts.mqtt)
        print(f"demo: broker {broker_kind} at {url}", flush=True)
        port = start_vehicle(procs, out, opts, anchor)
        print(f"demo: sim-vehicle on udp 127.0.0.1:{port}, speed {opts.speed:g}x", flush=True)
        if opts.link_delay_ms > 0:
            port = start_link_delay(procs, out, port, opts)
        tracker_cmd = [sys.executable, "-m", "gcs_tracker.cli", f"--link=udp:127.0.0.1:{port}",
                       f"--mqtt={url}", *credentials.get("tracker", []), *scaled,
                       f"--camera={opts.camera}",
                       f"--status-log={out / 'status.jsonl'}", "--set=origin.mode=home",
                       f"--fov-deg={opts.fov_deg}", f"--backend={opts.backend}"]  # fmt: skip
        tracker_cmd += [f"--set={kv}" for kv in opts.tracker_settings]
        if opts.particles is not None:
            tracker_cmd.append(f"--particles={opts.particles}")
        if opts.config is not None:
            tracker_cmd.append(f"--config={opts.config}")
        tracker = procs.start("tracker", tracker_cmd, out)
        wait_tracking(tracker, out / "status.jsonl", TRACKING_TIMEOUT_S)
        print("demo: tracker took off and is tracking; replaying targets", flush=True)
        replay_cmd = [sys.executable, "-m", "gcs_tracker.cli", "replay",
                      f"--scenario={opts.scenario}", f"--seed={opts.seed}", *scaled,
                      f"--mqtt={url}", *credentials.get("replay", []), f"--origin={HOME}",
                      f"--targets-log={out / 'targets.jsonl'}",
                      f"--duration-s={opts.duration_s:g}", f"--source={opts.source}"]  # fmt: skip
        if opts.rogue:
            replay_cmd.append("--rogue")
        replay = procs.start("replay", replay_cmd, out)
        try:
            replay_code = replay.wait(timeout=opts.duration_s / opts.speed + 60.0)
        except subprocess.TimeoutExpired:
            raise DemoError("the replay did not finish in time; see replay.log") from None
        procs.stop("replay")
        if replay_code != 0:
            raise DemoError(f"the replay failed with code {replay_code}; see replay.log")
        if tracker.poll() is not None:
            raise DemoError(f"the tracker stopped early, code {tracker.returncode}")
        tracker_code = procs.stop("tracker", timeout_s=20.0)  # first: the vehicle holds
        time.sleep(min(2.0, 4.0 / opts.speed))  # let the truth log see the hover
        procs.stop("sim-vehicle")
        procs.stop("broker")
    finally:
        procs.stop_all()
    vehicle = read_jsonl(out / "vehicle.jsonl", VEHICLE_KEYS)
    targets = read_jsonl(out / "targets.jsonl", TARGET_KEYS)
    camera = camera_from_args(opts.camera, opts.fov_deg, opts.fov_deg, 0.0)
    rejected = rejection_times(out / "status.jsonl")
    metrics = score_logs(vehicle.rows, targets.rows, camera, rejected_at=rejected)
    last = vehicle.rows[-1]
    metrics.update(
        scenario=opts.scenario,
        seed=opts.seed,
        rogue=opts.rogue,
        speed=opts.speed,
        broker=broker_kind,
        tracker_exit_code=tracker_code,
        took_off=max(float(r["alt_m"]) for r in vehicle.rows) > 5.0,
        final_mode=last.get("mode"),
        final_armed=last.get("armed"),
        final_alt_m=float(last["alt_m"]),
        rejected_at_s=rejected,
    )
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n", encoding="utf-8")
    plot_demo(vehicle.rows, targets.rows, out / "status.jsonl", out / "demo.png", metrics)
    return metrics


def _interrupt(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt


def _configured() -> dict[str, object]:
    from gcs_tracker.config.settings import configured_values

    return configured_values()


def build_parser() -> argparse.ArgumentParser:
    """The options of ``gcs-tracker demo``."""
    p = parser(
        "gcs-tracker demo",
        "The whole loop on one machine, as separate processes over sockets: an MQTT broker, "
        "sim-vehicle, the tracker and the replayed targets; then the metrics, in --out.",
    )
    own = {
        "--duration-s": 120.0,
        "--speed": 4.0,
        "--camera": "gimbaled",
        "--fov-deg": 70.0,
        "--mqtt": Default(None, "start one on a free loopback port"),
        "--out": Path("out/demo"),
        "--seed": 0,
        "--backend": "pymavlink",
    }
    names = ["--duration-s", "--speed", "--scenario", "--camera", "--fov-deg", "--mqtt", "--out",
             "--seed", "--rogue", "--source", "--config", "--backend", "--autopilot",
             "--particles"]  # fmt: skip
    add_flags(p, names, own, configured=_configured)
    return p


def main(argv: list[str]) -> int:
    """Run the demo and print the metrics; 0 on success, 1 if a step failed."""
    args = build_parser().parse_args(argv)
    try:
        opts = DemoOptions(
            duration_s=args.duration_s,
            speed=args.speed,
            scenario=args.scenario,
            camera=args.camera,
            fov_deg=args.fov_deg,
            mqtt=args.mqtt,
            out=args.out,
            seed=args.seed,
            rogue=args.rogue,
            source=args.source,
            config=args.config,
            particles=args.particles,
            backend=args.backend,
            autopilot=args.autopilot,
        )
        t0 = time.monotonic()
        signal.signal(signal.SIGTERM, _interrupt)  # stop the children in order, as Ctrl-C
        metrics = run_demo(opts)
    except GcsTrackerError as exc:
        print(f"gcs-tracker demo: {exc} (logs in {args.out})", file=sys.stderr)
        return 1
    except KeyboardInterrupt:  # every child was stopped on the way out (run_demo's finally)
        print(f"gcs-tracker demo: interrupted (logs in {args.out})", file=sys.stderr)
        return 130
    from gcs_tracker.tools.score import format_metrics

    print(format_metrics(metrics))
    print(f"vehicle left    {metrics['final_mode']} at {metrics['final_alt_m']:.1f} m")
    print(f"wrote           {args.out}/metrics.json, demo.png, vehicle.jsonl, targets.jsonl")
    print(f"wall time       {time.monotonic() - t0:.0f} s")
    return 0


def _iter_status(path: Path) -> Iterator[dict[str, Any]]:
    with contextlib.suppress(OSError), path.open(encoding="utf-8") as fh:
        for line in fh:
            with contextlib.suppress(ValueError):
                doc = json.loads(line)
                if isinstance(doc, dict):
                    yield doc


def plot_demo(
    vehicle_rows: list[dict[str, Any]],
    target_rows: list[dict[str, Any]],
    status_path: Path,
    path: Path,
    metrics: dict[str, Any],
) -> Path:
    """Ground tracks of the targets, the vehicle's path, and altitude (actual, planned)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from gcs_tracker.core.geodesy import GeoOrigin, geodetic_to_enu

    lat, lon, alt = (float(v) for v in HOME.split(","))
    origin = GeoOrigin(lat, lon, alt)
    t0 = float(metrics["t_start_s"])
    fig, (ax_xy, ax_z) = plt.subplots(1, 2, figsize=(12, 5.5), width_ratios=(1.1, 1))
    by_id: dict[str, list[tuple[float, float, float]]] = {}
    for r in target_rows:
        by_id.setdefault(str(r["id"]), []).append((r["t_s"], r["lat_deg"], r["lon_deg"]))
    for tid, pts in sorted(by_id.items()):
        arr = np.array(sorted(pts))
        enu = geodetic_to_enu(origin, arr[:, 1], arr[:, 2])
        (line,) = ax_xy.plot(enu[:, 0], enu[:, 1], lw=1.2, label=f"target {tid}")
        ax_xy.plot(enu[-1, 0], enu[-1, 1], "o", color=line.get_color(), ms=4)
    v_t = np.array([float(r.get("t_unix_s", r["t_s"])) for r in vehicle_rows])
    v_enu = geodetic_to_enu(
        origin,
        np.array([float(r["lat_deg"]) for r in vehicle_rows]),
        np.array([float(r["lon_deg"]) for r in vehicle_rows]),
    )
    v_alt = np.array([float(r["alt_m"]) for r in vehicle_rows])
    ax_xy.plot(v_enu[:, 0], v_enu[:, 1], "k-", lw=1.8, label="vehicle")
    ax_xy.plot(v_enu[0, 0], v_enu[0, 1], "k^", ms=7, label="home")
    ax_xy.set(xlabel="east (m)", ylabel="north (m)", title="ground tracks")
    ax_xy.set_aspect("equal", adjustable="datalim")
    ax_xy.legend(fontsize=8, loc="best")
    ax_z.plot(v_t - t0, v_alt, "k-", label="vehicle altitude")
    plan = [
        (float(d["t_s"]) - t0, float(d["desired_alt_m"]))
        for d in _iter_status(status_path)
        if d.get("desired_alt_m") is not None
    ]
    if plan:
        pt = np.array(plan)
        ax_z.plot(pt[:, 0], pt[:, 1], "--", color="tab:orange", label="planned altitude")
    ax_z.axvspan(0.0, float(metrics["duration_s"]), color="tab:green", alpha=0.08, label="scored")
    ax_z.set(xlabel="time since the first target fix (s)", ylabel="altitude above home (m)")
    ax_z.set_title(
        f"{metrics['camera']} camera: {metrics['out_of_frame_pct']:.1f} % out of frame, "
        f"flight time {metrics['normalized_flight_time_pct']:.1f} %",
        fontsize=10,
    )
    ax_z.legend(fontsize=8, loc="best")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
