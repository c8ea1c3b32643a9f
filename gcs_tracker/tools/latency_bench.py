"""Service benchmark: fix-received to setpoint-sent latency and setpoint jitter (not a test).

    gcs-tracker bench --service [--n-targets 5 50] [--duration-s 20]
        [--setpoint-rate-hz 50] [--particles N] [--worker process|thread] [--ui] [--json]

For each target count, a real Mosquitto broker (Debian's; the embedded amqtt one if it is
missing) and a real ``sim-vehicle`` (UDP, real time) run as their own processes; the
tracker service runs in this process (the real :class:`TrackerService`: MQTT intake over
TCP, MAVLink link over UDP, the core Tracker in its own process as in ``gcs-tracker``,
or in a worker thread with ``--worker thread``); a third process
publishes N walking targets' fixes at 1 Hz on the GPS second, as receivers do. It starts
first, since the tracker takes off only after the first admitted fix; the measurement runs
``--duration-s`` from 1.5 s after the vehicle is in OFFBOARD, then the publisher is ended.

Measured inside the service, on one monotonic clock:

* latency: from the intake's receipt of a fix (parsed, admitted) to the first
  SET_ATTITUDE_TARGET sent carrying a command computed with it (``sendto`` returned);
* jitter: how late each send on the setpoint grid ``t0 + k / rate`` went out;
* also the broker's own latency (publisher's ``time.monotonic()`` at publish, logged by
  the publisher, to the receipt) and the Tracker.step time.

The epochs before OFFBOARD and the first 1.5 s in it (warm-up) are not measured.
        browser = None

Targets of issue 4: latency p99 <= 10 ms with 5 targets; jitter p99 <= 5 ms at 50 Hz.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import subprocess
import sys
import tempfile
import time
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from gcs_tracker.config.addresses import mqtt_security
from gcs_tracker.core.geodesy import GeoOrigin, enu_to_geodetic
from gcs_tracker.errors import ToolError
from gcs_tracker.flags import MQTT_SECURITY_FLAGS, add_flags, parser
from gcs_tracker.service.adapters.mqtt.connection import MqttSecurity
from gcs_tracker.service.adapters.mqtt.socket_options import TCP_NODELAY_OPTIONS
from gcs_tracker.tools.broker_auth import broker_conf, write_credentials
from gcs_tracker.tools.processes import free_port, mosquitto_binary, read_line, terminate, wait_tcp

HOME = GeoOrigin(47.397742, 8.545594, 488.0)
#: wall seconds the fix publisher runs ahead of the measurement: connect, arm, take off
TAKE_OFF_ALLOWANCE_S = 90.0


# ------------------------------------------------------------------ the fix publisher


async def publish_targets(
    url: str, n_targets: int, duration_s: float, seed: int, log_path: Path,
    security: MqttSecurity | None = None,
) -> None:  # fmt: skip
    """N walkers around home, one fix each per GPS second; publish times to ``log_path``."""
    import aiomqtt

    from gcs_tracker.config.addresses import parse_mqtt_url
    from gcs_tracker.service.domain.fix_schema import TargetFix, encode_fix

    host, port = parse_mqtt_url(url)
    rng = np.random.default_rng(seed)
    pos = rng.normal(0.0, 15.0, (n_targets, 2))
    heading = rng.uniform(0, 2 * math.pi, n_targets)
    speed = rng.uniform(1.2, 1.8, n_targets)
    with log_path.open("w", encoding="utf-8") as log:
        options = (security or MqttSecurity()).client_options()
        async with aiomqtt.Client(
            host, port, socket_options=TCP_NODELAY_OPTIONS, **options
        ) as client:
            t_next = math.floor(time.time()) + 1.0
            t_end = t_next + duration_s
            while t_next < t_end:
                # the epoch's messages are encoded before its second: N receivers send at
                # once, so the burst is as short as one client can make it
                heading += rng.normal(0.0, 0.05, n_targets)
                pos += speed[:, None] * np.stack([np.sin(heading), np.cos(heading)], -1)
                enu = np.concatenate([pos, np.zeros((n_targets, 1))], axis=1)
                geo = enu_to_geodetic(HOME, enu)
                messages = [
                    encode_fix(
                        TargetFix(
                            f"b{i}",
                            t_next,
                            float(geo[i, 0]),
                            float(geo[i, 1]),
                            speed_m_s=float(speed[i]),
                            course_rad=float(heading[i] % (2 * math.pi)),
                        )
                    )
                    for i in range(n_targets)
                ]
                await asyncio.sleep(max(0.0, t_next - time.time()))
                sent = []
                for i, (topic, payload) in enumerate(messages):
                    sent.append((f"b{i}", time.monotonic()))
                    await client.publish(topic, payload, qos=0)
                for tid, mono_s in sent:
                    log.write(json.dumps({"id": tid, "t_s": t_next, "mono_s": mono_s}) + "\n")
                log.flush()  # the bench ends the publisher with SIGTERM
                t_next += 1.0


# ------------------------------------------------------------------ one measurement


def _start_broker(workdir: Path) -> tuple[subprocess.Popen[bytes], str, dict[str, Path]]:
    """The broker, its URL and the users' password files (Mosquitto, else amqtt)."""
    port = free_port()
    binary = mosquitto_binary()
    files = write_credentials(workdir / "broker-auth", mosquitto=binary is not None)
    if binary is not None:
        conf = workdir / "mosquitto.conf"
        conf.write_text(broker_conf(port, workdir / "broker-auth"))
        cmd = [binary, "-c", str(conf)]
    else:
        cmd = [sys.executable, "-m", "gcs_tracker.tools.embedded_broker", "--port", str(port),
               f"--password-dir={workdir / 'broker-auth'}"]  # fmt: skip
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    wait_tcp(port, proc, 10.0, "the broker")
    return proc, f"mqtt://127.0.0.1:{port}", files


def _start_vehicle() -> tuple[subprocess.Popen[bytes], int]:
    import re

    cmd = [sys.executable, "-m", "sim_vehicle", "--link", "udpin:127.0.0.1:0"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL)
    assert proc.stdout is not None
    line = read_line(proc.stdout, 20.0) or ""
    match = re.search(r"udpin:[^:\s]+:(\d+)", line)
    if match is None:
        proc.kill()
        raise RuntimeError(f"sim-vehicle did not report its port: {line!r}")
    return proc, int(match.group(1))


def _stop(proc: subprocess.Popen[bytes]) -> None:
    terminate(proc, 10.0)


def _pct_ms(values: Any, q: float) -> float:
    a = np.asarray(values, dtype=np.float64)
    return float(np.percentile(a, q) * 1e3) if a.size else math.nan


CHROMIUM = "/usr/bin/chromium"


def open_page(url: str, workdir: Path) -> subprocess.Popen[bytes]:
    """A headless chromium showing ``url`` until terminated (ToolError without chromium)."""
    if not Path(CHROMIUM).exists():
        raise ToolError("--ui needs Debian's chromium (apt-get install chromium)")
    cmd = [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--remote-debugging-port=0",
           f"--user-data-dir={workdir / 'chromium'}", url]  # fmt: skip
    return subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


async def _measure(
    url: str, port: int, n_targets: int, duration_s: float, rate_hz: float, particles: int | None,
    workdir: Path, worker: str, auth: dict[str, Path], ui: bool = False,
) -> dict[str, Any]:  # fmt: skip
    from gcs_tracker.clock import ScaledClock
    from gcs_tracker.config import run
    from gcs_tracker.config.settings import DEFAULT_CONFIG, load_settings
    from gcs_tracker.config.ui_section import make_page
    from gcs_tracker.core.tracker import Tracker
    from gcs_tracker.service.adapters.mqtt.fix_source import MqttFixSource
    from gcs_tracker.service.adapters.mqtt.status_sink import MqttStatusSink
    from gcs_tracker.service.app.service import TrackerService
    from gcs_tracker.service.app.tracker_worker import ProcessStepper, ThreadStepper
    from gcs_tracker.service.domain.fix_gate import FixGate

    overrides = [f"mqtt.url={url}", f"mavlink.link=udpout:127.0.0.1:{port}", "origin.mode=home",
                 f"rates.setpoint_hz={rate_hz}", "log_level=WARNING"]  # fmt: skip
    if particles is not None:
        overrides.append(f"estimator.n_particles={particles}")
    if "tracker" in auth:
        overrides += ["mqtt.username=tracker", f"mqtt.password_file={auth['tracker']}"]
    credentials = []
    if "replay" in auth:  # the publisher publishes many targets, as the replayer
        credentials = ["--mqtt-username=replay", f"--mqtt-password-file={auth['replay']}"]
    if ui:
        overrides += ["ui.enabled=true", "ui.port=0"]
    settings = load_settings(DEFAULT_CONFIG, overrides)
    config = run.service_config(settings, None)
    page = make_page(settings.ui, settings.mqtt, settings.to_tracker_params())
    factory = partial(Tracker, settings.to_tracker_params(), np.random.default_rng(0))
    stepper = ProcessStepper(factory) if worker == "process" else ThreadStepper(factory())
    source = MqttFixSource(settings.to_mqtt_config())
    rx_by_key: dict[tuple[str, float], float] = {}

    def stamp(fix: Any) -> None:  # the broker's latency: receipt time by (id, GPS time)
        rx_by_key[(fix.target_id, fix.t_s)] = time.monotonic()

    async with run.make_link(settings, 1.0) as link:
        service = TrackerService(
            None,
            link,
            source,
            FixGate(settings.to_gate_config()),
            MqttStatusSink(
                source, topic=settings.mqtt.status_topic, events_topic=settings.mqtt.events_topic
            ),
            config,
            ScaledClock(),
            stepper=stepper,
            view=None if page is None else page[0],
            view_config=None if page is None else page[1],
        )
        service.fix_observers.append(stamp)
        task = asyncio.create_task(service.run())
        # no flight without targets: the fixes flow first, then it takes off
        while not service.tracking:
            if task.done():
                raise RuntimeError(f"the service stopped: {task.result()!r}")
            await asyncio.sleep(0.05)
        browser = None
        if page is not None:  # the page open in a browser throughout the measurement
            browser = open_page(page[0].url, workdir)
            async with asyncio.timeout(60.0):
                while page[0].board.n_subscribers == 0:
                    await asyncio.sleep(0.1)
        await asyncio.sleep(1.0)
        service.setpoint_lateness_s.clear()
        service.fix_to_setpoint_s.clear()
        service.counters.step_wall_s.clear()
        pub_log = workdir / f"published-{n_targets}.jsonl"
        publisher = await asyncio.create_subprocess_exec(
            sys.executable, "-m", "gcs_tracker.tools.latency_bench", "--publisher",
            "--mqtt", url, "--n-targets", str(n_targets),
            "--duration-s", str(TAKE_OFF_ALLOWANCE_S + duration_s + 2.0),
            "--publish-log", str(pub_log), *credentials,
        )  # fmt: skip
        try:
            while not service.tracking:
                if task.done():
                    raise RuntimeError(f"the service stopped: {task.result()!r}")
                await asyncio.sleep(0.05)
            if page is not None:  # the page open in a browser throughout the measurement
                browser = open_page(page[0].url, workdir)
                async with asyncio.timeout(60.0):
                    while page[0].board.n_subscribers == 0:
                        await asyncio.sleep(0.1)
            await asyncio.sleep(1.5)  # warm-up: the first epochs in OFFBOARD are not measured
            t_measure = time.monotonic()
            service.setpoint_lateness_s.clear()
            service.fix_to_setpoint_s.clear()
            service.counters.step_wall_s.clear()
            await asyncio.sleep(duration_s)
        finally:
            if publisher.returncode is None:
                publisher.terminate()
            await publisher.wait()
        await asyncio.sleep(0.5)
        lateness = list(service.setpoint_lateness_s)
        latency = list(service.fix_to_setpoint_s)
        steps = list(service.counters.step_wall_s)
        pages: dict[str, Any] = {}
        if page is not None and service.view_recorder is not None:
            publish = list(service.view_recorder.publish_wall_s)
            pages = {**_page_counts(page[0].board), "ui_publish_p50_ms": _pct_ms(publish, 50),
                     "ui_publish_p99_ms": _pct_ms(publish, 99)}  # fmt: skip
        service.request_stop()
        await task
        if browser is not None:
            terminate(browser, 5.0)
    broker = []
    pub_by_epoch: dict[float, list[float]] = {}
    rx_by_epoch: dict[float, list[float]] = {}
    for line in pub_log.read_text().splitlines():
        row = json.loads(line)
        rx = rx_by_key.get((row["id"], row["t_s"]))
        if rx is not None and row["mono_s"] > t_measure:
            broker.append(rx - row["mono_s"])
            pub_by_epoch.setdefault(row["t_s"], []).append(row["mono_s"])
            rx_by_epoch.setdefault(row["t_s"], []).append(rx)
    # how long an epoch's burst lasts: publishing all N, and receiving all N
    pub_spread = [max(v) - min(v) for v in pub_by_epoch.values()]
    rx_spread = [max(v) - min(v) for v in rx_by_epoch.values()]
    # send k went out at grid_k + lateness_k, so interval k - period = lateness diff
    interval_dev = np.abs(np.diff(np.asarray(lateness)))
    return {
        "targets": n_targets,
        "particles": settings.estimator.n_particles,
        "worker": worker,
        "fixes": len(latency),
        "latency_p50_ms": _pct_ms(latency, 50),
        "latency_p99_ms": _pct_ms(latency, 99),
        "latency_max_ms": _pct_ms(latency, 100),
        "latency_slowest_ms": sorted((round(v * 1e3, 2) for v in latency), reverse=True)[:12],
        "fixes_over_10ms": int(np.sum(np.asarray(latency) > 0.010)),
        "publish_burst_p50_ms": _pct_ms(pub_spread, 50),
        "receive_burst_p50_ms": _pct_ms(rx_spread, 50),
        "broker_p50_ms": _pct_ms(broker, 50),
        "broker_p99_ms": _pct_ms(broker, 99),
        "jitter_p50_ms": _pct_ms(lateness, 50),
        "jitter_p99_ms": _pct_ms(lateness, 99),
        "interval_dev_p99_ms": _pct_ms(interval_dev, 99),
        "grid_sends": len(lateness),
        "step_p50_ms": _pct_ms(steps, 50),
        "step_p99_ms": _pct_ms(steps, 99),
        "ui": ui,
        **pages,
    }


def _page_counts(board: Any) -> dict[str, int]:
    """What the page server did while measured: pages open, documents offered, drops."""
    c = board.counters
    return {"ui_pages_open": board.n_subscribers, "ui_documents": c.offered,
            "ui_pages_dropped": c.dropped_slow}  # fmt: skip


def bench(
    targets: list[int],
    duration_s: float,
    rate_hz: float,
    particles: int | None,
    worker: str = "process",
    ui: bool = False,
) -> list[dict[str, Any]]:
    from threadpoolctl import threadpool_limits

    results = []
    sys.setswitchinterval(0.0005)  # as the service's entry point does
    with tempfile.TemporaryDirectory() as tmp, threadpool_limits(limits=1, user_api="blas"):
        workdir = Path(tmp)
        broker, url, auth = _start_broker(workdir)
        try:
            for n in targets:
                vehicle, port = _start_vehicle()
                try:
                    run = _measure(
                        url, port, n, duration_s, rate_hz, particles, workdir, worker, auth, ui
                    )
                    results.append(asyncio.run(run))
                finally:
                    _stop(vehicle)
        finally:
            _stop(broker)
    return results


def _format(r: dict[str, Any]) -> str:
    return (
        f"{r['targets']:>3} targets ({r['particles']} particles, {r['worker']}, "
        f"{r['fixes']} fixes): "
        f"fix->setpoint p50 {r['latency_p50_ms']:.2f} ms, p99 {r['latency_p99_ms']:.2f} ms "
        f"(max {r['latency_max_ms']:.1f}); broker p50 {r['broker_p50_ms']:.2f} ms, "
        f"p99 {r['broker_p99_ms']:.2f} ms; setpoint jitter p50 {r['jitter_p50_ms']:.2f} ms, "
        f"p99 {r['jitter_p99_ms']:.2f} ms ({r['grid_sends']} grid sends); "
        f"Tracker.step p50 {r['step_p50_ms']:.1f} ms, p99 {r['step_p99_ms']:.1f} ms"
        + (
            f"; page open ({r['ui_documents']} documents, each built and offered in "
            f"p50 {r['ui_publish_p50_ms']:.2f} ms, p99 {r['ui_publish_p99_ms']:.2f} ms)"
            if r["ui"]
            else ""
        )
    )


def _configured() -> dict[str, object]:
    from gcs_tracker.config.settings import configured_values

    return configured_values()


def build_parser() -> argparse.ArgumentParser:
    """The options of ``gcs-tracker bench --service`` (and of its fix publisher)."""
    p = parser("gcs-tracker bench --service", __doc__.split("\n")[0])
    names = ["--n-targets", "--duration-s", "--setpoint-rate-hz", "--particles", "--worker",
             "--ui", "--json", "--publisher", "--mqtt", "--publish-log",
             *MQTT_SECURITY_FLAGS]  # fmt: skip
    own = {"--duration-s": 20.0, "--setpoint-rate-hz": 50.0, "--ui": False}
    hidden = ["--publisher", "--mqtt", "--publish-log", *MQTT_SECURITY_FLAGS]
    add_flags(p, names, own, hidden=hidden, configured=_configured)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(sys.argv[1:] if argv is None else argv)
    if args.publisher:
        n_targets = args.n_targets[0]
        security = mqtt_security(args)
        asyncio.run(
            publish_targets(args.mqtt, n_targets, args.duration_s, 1, args.publish_log, security)
        )
        return 0
    results = bench(
        args.n_targets,
        args.duration_s,
        args.setpoint_rate_hz,
        args.particles,
        args.worker,
        args.ui,
    )
    for r in results:
        print(json.dumps(r) if args.json else _format(r))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
