"""``gcs-tracker demo``: the whole loop on one machine, as separate processes over sockets.

1. an MQTT broker: the one at ``--mqtt``, else Debian's ``mosquitto`` on a free loopback
   port with authentication (fresh passwords for ``tracker`` and ``replay`` and the ACL of
   :mod:`gcs_tracker.tools.broker_auth`, in ``DIR/broker-auth``), else the embedded amqtt
   broker (:mod:`gcs_tracker.tools.embedded_broker`; loopback only, the same fresh
   passwords, no ACL). At ``--mqtt`` the credential and TLS flags (``--mqtt-username``,
   ``--mqtt-password-file``, ...; or ``$GCS_TRACKER_MQTT__PASSWORD``) are passed to both
   the tracker and the replay;
2. ``sim-vehicle`` (the simulated hexcopter autopilot, as PX4 or with ``--autopilot
   ardupilot`` as ArduCopter) on a free UDP port (or TCP, or a pseudo-terminal serial
   pair: ``--vehicle-link``, :mod:`gcs_tracker.tools.vehicle_links`), writing its truth
   log ``DIR/vehicle.jsonl`` and its MAVLink log ``DIR/vehicle.tlog``;
3. the tracker (``gcs-tracker --link udpout:... --mqtt ...``), status in
   ``DIR/status.jsonl``, MAVLink log ``DIR/tracker.tlog`` (pymavlink backend), with the
   operator's page on a free loopback port (``demo: ui at http://...``; ``--no-ui`` leaves
   it off);
4. once the tracker runs (it arms and takes off only at the first admitted fix),
   ``gcs-tracker replay`` publishes the scenario's targets (drawn for ``--duration-s``
   as ``gcs-tracker simulate`` draws them, so both fly the same targets for a seed, and
   running on through the take-off: :func:`replay_args`), writing ``DIR/targets.jsonl``
   (``--targets-over mavlink``: ``gcs-tracker follow-me`` sends them as FOLLOW_TARGET to
   ``follow_target.link``, each a MAVLink system the tracker trusts); it is stopped
   ``--duration-s`` simulated seconds after the vehicle is in attitude control (PX4
   OFFBOARD, ArduCopter GUIDED: only that is scored).

Every process runs the same scaled clock (``--speed``, one ``--clock-anchor-s``; sim-vehicle
names it ``--clock-anchor``). Then it shuts down cleanly, tracker first (the vehicle is
left hovering in its hold mode: PX4 AUTO.LOITER, ArduCopter LOITER), then the vehicle,
then the broker; scores the truth logs with ``gcs-tracker score``'s code
(:mod:`gcs_tracker.sim.metrics`; the tilt and the peak against the tracker's own
``altitude.z_max_m``: :mod:`gcs_tracker.tools.score_limits`), scores the session's
``.tlog`` the same way (``from_tlog`` in the metrics), prints the metrics and writes
``DIR/metrics.json``, the plot ``DIR/demo.png`` and the session report
``DIR/report.html`` (:mod:`gcs_tracker.tools.report`). Each process's output is in
``DIR/<name>.log``.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import re
import signal
import socket
import sys
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from gcs_tracker.errors import ConfigError, DemoError, GcsTrackerError
from gcs_tracker.flags import MQTT_SECURITY_FLAGS, Default, add_flags, parser
from gcs_tracker.tools.broker_auth import broker_conf, write_credentials
from gcs_tracker.tools.demo_plot import HOME, plot_demo
from gcs_tracker.tools.processes import (
    ChildProcesses,
    drain,
    free_port,
    mosquitto_binary,
    read_line,
    wait_or_stop,
    wait_tcp,
)
from gcs_tracker.tools.status_log import last_gimbal, wait_running, wait_tracking
from gcs_tracker.tools.vehicle_links import VEHICLE_LINKS, gcs_failsafe_params, start_vehicle

if TYPE_CHECKING:
    from gcs_tracker.config.settings import Settings

TLOG_KEYS = ("out_of_frame_pct", "normalized_flight_time_pct", "mean_altitude_m", "n_samples",
             "p95_tilt_deg", "tilt_over_40_s", "peak_altitude_m")  # fmt: skip
TRACKING_TIMEOUT_S = 60.0  # wall seconds for heartbeat, arm, take-off and attitude control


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
    vehicle_link: str = "udp"  # udp, tcp or serial (tools/vehicle_links.py)
    tracker_settings: tuple[str, ...] = ()  # --set KEY=VALUE for the tracker
    mqtt_flags: tuple[str, ...] = ()  # credential/TLS flags for tracker and replay at --mqtt
    ui: bool = True  # the tracker serves the operator's page
    ui_port: int | None = None  # None: a free loopback port
    targets_over: str = "mqtt"  # mqtt (replay) or mavlink (follow-me: FOLLOW_TARGET over UDP)

    def __post_init__(self) -> None:
        if not (math.isfinite(self.duration_s) and self.duration_s > 0):
            raise ConfigError(f"--duration-s must be > 0, got {self.duration_s!r}")
        if not (math.isfinite(self.speed) and 0 < self.speed <= 50):
            raise ConfigError(f"--speed must be in (0, 50], got {self.speed!r}")
        if not (math.isfinite(self.link_delay_ms) and self.link_delay_ms >= 0):
            raise ConfigError(f"link_delay_ms must be >= 0, got {self.link_delay_ms!r}")
        if self.vehicle_link not in VEHICLE_LINKS or (
            self.link_delay_ms > 0 and self.vehicle_link != "udp"
        ):
            raise ConfigError(f"vehicle link must be one of {VEHICLE_LINKS} (udp with a delay)")


def start_broker(
    procs: ChildProcesses, out: Path, url: str | None, mqtt_flags: tuple[str, ...] = ()
) -> tuple[str, str, dict[str, list[str]]]:
    """The broker URL, what it is (``external``, ``mosquitto`` or ``amqtt``) and the
    credential flags of ``tracker`` and ``replay``: ``mqtt_flags`` for both at ``url``,
    else fresh passwords of the broker started here (both kinds refuse anonymous clients)."""
    if url is not None:
        return url, "external", {"tracker": list(mqtt_flags), "replay": list(mqtt_flags)}
    port = free_port()
    binary = mosquitto_binary()
    auth = out / "broker-auth"
    files = write_credentials(auth, mosquitto=binary is not None)
    flags = {user: [f"--mqtt-username={user}", f"--mqtt-password-file={path}"]
             for user, path in files.items()}  # fmt: skip
    if binary is not None:
        conf = out / "mosquitto.conf"
        conf.write_text(broker_conf(port, auth))
        proc = procs.start("broker", [binary, "-c", str(conf)], out)
        kind = "mosquitto"
    else:
        cmd = [sys.executable, "-m", "gcs_tracker.tools.embedded_broker", "--host=127.0.0.1",
               f"--port={port}", f"--password-dir={auth}"]  # fmt: skip
        proc = procs.start("broker", cmd, out)
        kind = "amqtt"
    wait_tcp(port, proc, 15.0, f"the {kind} broker")
    return f"mqtt://127.0.0.1:{port}", kind, flags


def vehicle_args(out: Path, opts: DemoOptions, anchor: float) -> list[str]:
    """sim-vehicle's options besides ``--link``: the clock, its logs, home and seed.

    Its MIS_TAKEOFF_ALT is the tracker's start altitude (MAVSDK's take-off uses it). As
    ArduCopter, its GCS failsafe watches the tracker (``vehicle_links.gcs_failsafe_params``).
    """
    settings = tracker_settings(opts)
    start_alt_m = settings.altitude.start_alt_m
    failsafe = (
        gcs_failsafe_params(settings.mavlink.system_id, opts.backend, opts.speed)
        if opts.autopilot == "ardupilot" else []
    )  # fmt: skip
    return ["--speed", f"{opts.speed:g}", "--log", str(out / "vehicle.jsonl"),
            "--tlog", str(out / "vehicle.tlog"), "--clock-anchor", repr(anchor),
            "--home", HOME, "--seed", str(opts.seed),
            "--takeoff-alt", f"{start_alt_m:g}", "--autopilot", opts.autopilot,
            *failsafe]  # fmt: skip


def replay_args(opts: DemoOptions) -> list[str]:
    """The targets' scenario options of the replay (or follow-me).

    The scenario is drawn for ``--duration-s`` alone, as ``gcs-tracker simulate`` draws
    it, and runs on through the take-off allowance (``--tail-s``: the tracking timeout in
    scaled seconds), so the demo flies the offline session's targets at every ``--speed``
    (a scenario drawn for the whole replay would start elsewhere on the recording).
    """
    tail_s = TRACKING_TIMEOUT_S * opts.speed
    args = [f"--scenario={opts.scenario}", f"--seed={opts.seed}", f"--source={opts.source}",
            f"--duration-s={opts.duration_s:g}", f"--tail-s={tail_s:g}"]  # fmt: skip
    return [*args, "--rogue"] if opts.rogue else args


def tracker_settings(opts: DemoOptions) -> Settings:
    """The settings the demo's tracker flies with: its configuration and ``--set``
    overrides (the environment included, as the tracker loads them)."""
    from gcs_tracker.config.settings import DEFAULT_CONFIG, load_settings

    return load_settings(opts.config or DEFAULT_CONFIG, opts.tracker_settings)


def tracker_z_max_m(opts: DemoOptions) -> float:
    """The ceiling the demo's tracker flies with (``altitude.z_max_m``)."""
    return tracker_settings(opts).altitude.z_max_m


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


def run_demo(opts: DemoOptions, stop: threading.Event | None = None) -> dict[str, Any]:
    """Run the demo (see the module docstring); the metrics dict (also in metrics.json).
    Setting ``stop`` ends the tracking before ``--duration-s``, then all goes on as after it."""
    opts.out.mkdir(parents=True, exist_ok=True)
    with _exclusive(opts.out):
        return _run_demo(opts, opts.out, stop)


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


def _run_demo(opts: DemoOptions, out: Path, stop: threading.Event | None) -> dict[str, Any]:
    from gcs_tracker.tools.score import (
        TARGET_KEYS,
        VEHICLE_KEYS,
        camera_from_args,
        read_jsonl,
        read_vehicle_log,
        rejection_times,
        score_logs,
    )

    for name in ("vehicle.jsonl", "targets.jsonl", "status.jsonl", "metrics.json", "demo.png",
                 "vehicle.tlog", "tracker.tlog", "report.html"):  # fmt: skip
        (out / name).unlink(missing_ok=True)
    procs = ChildProcesses()
    stack = contextlib.ExitStack()  # the null modem of a serial link
    anchor = time.time()
    scaled = [f"--speed={opts.speed:g}", f"--clock-anchor-s={anchor!r}"]  # gcs-tracker's
    try:
        url, broker_kind, credentials = start_broker(procs, out, opts.mqtt, opts.mqtt_flags)
        print(f"demo: broker {broker_kind} at {url}", flush=True)
        args = vehicle_args(out, opts, anchor)
        link = start_vehicle(procs, out, args, opts.vehicle_link, stack)
        print(f"demo: sim-vehicle at {link} (tracker's view), speed {opts.speed:g}x", flush=True)
        if opts.link_delay_ms > 0:
            port = start_link_delay(procs, out, int(link.rsplit(":", 1)[1]), opts)
            link = f"udpout:127.0.0.1:{port}"
        tlog = [f"--tlog={out / 'tracker.tlog'}"] if opts.backend == "pymavlink" else []
        tracker_cmd = [sys.executable, "-m", "gcs_tracker.cli", f"--link={link}", *tlog,
                       f"--mqtt={url}", *credentials.get("tracker", []), *scaled,
                       f"--camera={opts.camera}",
                       f"--status-log={out / 'status.jsonl'}", "--set=origin.mode=home",
                       f"--fov-deg={opts.fov_deg}", f"--backend={opts.backend}"]  # fmt: skip
        tracker_cmd += [f"--set={kv}" for kv in opts.tracker_settings]
        targets_cmd = ["replay", f"--mqtt={url}", *credentials.get("replay", [])]
        if opts.targets_over == "mavlink":  # each target a MAVLink system (follow_me.py)
            udp = f"127.0.0.1:{free_port(socket.SOCK_DGRAM)}"
            senders = ",".join(f"{201 + i}/190=t{i}" for i in range(55))  # its default ids
            tracker_cmd += ["--set=follow_target.enabled=true", f"--set=follow_target.link="
                            f"udpin:{udp}", f"--set=follow_target.senders={senders}",
                            f"--set=follow_target.kind={opts.scenario}"]  # fmt: skip
            targets_cmd = ["follow-me", f"--follow-target-link=udpout:{udp}"]
        if opts.particles is not None:
            tracker_cmd.append(f"--particles={opts.particles}")
        if opts.config is not None:
            tracker_cmd.append(f"--config={opts.config}")
        ui_port = page_port(opts)
        if ui_port is not None:
            tracker_cmd += ["--ui", f"--ui-port={ui_port}"]
        tracker = procs.start("tracker", tracker_cmd, out)
        if ui_port is not None:
            wait_tcp(ui_port, tracker, TRACKING_TIMEOUT_S, "the tracker's page")
            print(f"demo: ui at http://127.0.0.1:{ui_port}/", flush=True)
        wait_running(tracker, out / "status.jsonl", TRACKING_TIMEOUT_S)
        # no flight without targets: the tracker arms at the first admitted fix, so the
        # replay starts first and runs through the take-off (scored: attitude control only)
        print("demo: tracker waiting for a fix; replaying targets", flush=True)
        replay_cmd = [sys.executable, "-m", "gcs_tracker.cli", *targets_cmd,
                      *replay_args(opts), *scaled, f"--origin={HOME}",
                      f"--targets-log={out / 'targets.jsonl'}"]  # fmt: skip
        replay = procs.start("replay", replay_cmd, out)
        wait_tracking(tracker, out / "status.jsonl", TRACKING_TIMEOUT_S)
        print("demo: tracker took off and is tracking", flush=True)
        # --duration-s of tracking (or until ``stop``), then the replay is stopped
        wait_or_stop(replay, opts.duration_s / opts.speed, stop)
        replay_code = procs.stop("replay")  # its exit code, or it is stopped now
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
        stack.close()
    vehicle = read_jsonl(out / "vehicle.jsonl", VEHICLE_KEYS)
    targets = read_jsonl(out / "targets.jsonl", TARGET_KEYS)
    camera = camera_from_args(opts.camera, opts.fov_deg, opts.fov_deg, 0.0)
    rejected = rejection_times(out / "status.jsonl")
    z_max_m = tracker_z_max_m(opts)
    metrics = score_logs(vehicle.rows, targets.rows, camera, rejected_at=rejected, z_max_m=z_max_m)
    tlog_path = out / ("tracker.tlog" if (out / "tracker.tlog").exists() else "vehicle.tlog")
    rows = read_vehicle_log(tlog_path).rows
    from_tlog = score_logs(rows, targets.rows, camera, rejected_at=rejected, z_max_m=z_max_m)
    metrics["from_tlog"] = {"file": tlog_path.name, **{k: from_tlog[k] for k in TLOG_KEYS}}
    last = vehicle.rows[-1]
    metrics.update(
        scenario=opts.scenario,
        seed=opts.seed,
        rogue=opts.rogue,
        speed=opts.speed,
        broker=broker_kind,
        targets_over=opts.targets_over,
        tracker_exit_code=tracker_code,
        took_off=max(float(r["alt_m"]) for r in vehicle.rows) > 5.0,
        final_mode=last.get("mode"),
        final_armed=last.get("armed"),
        final_alt_m=float(last["alt_m"]),
        rejected_at_s=rejected,
        gimbal=last_gimbal(out / "status.jsonl"),
    )
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n", encoding="utf-8")
    plot_demo(vehicle.rows, targets.rows, out / "status.jsonl", out / "demo.png", metrics)
    from gcs_tracker.tools.report import write_report

    write_report(out, out / "report.html")
    return metrics


def page_port(opts: DemoOptions) -> int | None:
    """The port of the tracker's page, or None without one (off, or no web stack)."""
    if not opts.ui:
        return None
    import importlib.util

    if importlib.util.find_spec("starlette") is None or importlib.util.find_spec("uvicorn") is None:
        print("demo: no ui (install the ui extra: pip install 'gcs-tracker[ui]')", flush=True)
        return None
    return free_port() if opts.ui_port is None else opts.ui_port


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
        "--ui": True,
        "--ui-port": Default(None, "a free loopback port"),
    }
    names = ["--duration-s", "--speed", "--scenario", "--camera", "--fov-deg", "--mqtt",
             *MQTT_SECURITY_FLAGS, "--out", "--seed", "--rogue", "--source", "--config",
             "--backend", "--autopilot", "--particles", "--vehicle-link", "--link-delay-ms",
             "--ui", "--ui-port", "--targets-over"]  # fmt: skip
    add_flags(p, names, own, configured=_configured)
    return p


def mqtt_flags(args: argparse.Namespace) -> tuple[str, ...]:
    """The credential and TLS flags given, as ``--flag=value`` for the children."""
    values = vars(args)
    given = ((f, values[f[2:].replace("-", "_")]) for f in MQTT_SECURITY_FLAGS)
    return tuple(f"{flag}={value}" for flag, value in given if value is not None)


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
            vehicle_link=args.vehicle_link,
            link_delay_ms=args.link_delay_ms,
            mqtt_flags=mqtt_flags(args),
            ui=args.ui,
            ui_port=args.ui_port,
            targets_over=args.targets_over,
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
    tl = metrics["from_tlog"]
    print(f"from {tl['file']:<10} {tl['out_of_frame_pct']:.2f} % out of frame, "
          f"{tl['tilt_over_40_s']:.2f} s >= 40 deg, "
          f"peak {tl['peak_altitude_m']:.1f} m")  # fmt: skip
    if (g := metrics.get("gimbal")) is not None and g.get("state") != "off":
        parts = [str(g["state"])] + [
            text.format(g[key]) for key, text in (("ack_ms", "ACK {} ms"),
            ("nadir_after_s", "at nadir {} s after it"), ("pitch_deg", "pitch {} deg"))
            if g.get(key) is not None
        ]  # fmt: skip
        print("gimbal          " + ", ".join(parts))
    tlogs = "vehicle.tlog, tracker.tlog" if args.backend == "pymavlink" else "vehicle.tlog"
    print(f"wrote           {args.out}/metrics.json, demo.png, report.html, vehicle.jsonl, "
          f"targets.jsonl, {tlogs}")  # fmt: skip
    print(f"wall time       {time.monotonic() - t0:.0f} s")
    return 0
