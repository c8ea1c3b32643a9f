"""``gcs-tracker [run]``: parse the command line, load the settings, run the service.

``gcs-tracker --link udpout:127.0.0.1:14550 --mqtt mqtt://127.0.0.1:1883
[--config config/default.toml] [--backend pymavlink|mavsdk] [--speed N]``

The settings flags (:data:`gcs_tracker.flags.SETTINGS_FLAGS`, the same as
``check-config``'s) override the configuration file and the environment
(``GCS_TRACKER_*``); ``--set section.key=value`` sets any setting and wins over them.
SIGINT and SIGTERM stop the service cleanly (the vehicle is left hovering or landing).
The exit code says why it stopped: 0 on request, 2 for a configuration error, otherwise
:class:`gcs_tracker.service.domain.exit_reasons.ExitReason` (3 handshake failed,
4 telemetry lost, 5 link failed, 6 fix intake failed, 7 tracker stalled: no fresh
command for ``max_command_age_s``, setpoints stopped and the vehicle held; 8 command
lost: the vehicle left OFFBOARD or disarmed without our asking, setpoints stopped and
nothing commanded, since someone else has command).
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import logging
import math
import signal
import sys
import time
from functools import partial
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any

import numpy as np

from gcs_tracker.errors import ConfigError, GcsTrackerError, LinkError
from gcs_tracker.flags import SETTINGS_FLAGS, add_flags, parser

if TYPE_CHECKING:  # the modules themselves load lazily: --help stays fast
    from gcs_tracker.config.settings import Settings
    from gcs_tracker.service.adapters.mavlink.link import MavlinkLink
    from gcs_tracker.service.adapters.mavlink.tlog import TlogWriter
    from gcs_tracker.service.adapters.mavsdk.link import MavsdkLink
    from gcs_tracker.service.app.service_config import ServiceConfig
    from gcs_tracker.service.domain.service_event import ServiceEvent
    from gcs_tracker.service.ports import StatusSink

log = logging.getLogger("gcs_tracker.config.run")

CONFIG_ERROR_EXIT = 2


def _configured() -> dict[str, object]:
    from gcs_tracker.config.settings import configured_values

    return configured_values()


def build_parser() -> argparse.ArgumentParser:
    """The options of ``gcs-tracker [run]``: the settings flags and the clock's."""
    p = parser(
        "gcs-tracker",
        "Run the tracker service. Settings come from the file (--config), the environment "
        "(GCS_TRACKER_SECTION__KEY), the flags below and --set, each winning over the one "
        "before.",
    )
    add_flags(p, SETTINGS_FLAGS, configured=_configured)
    add_flags(p, ["--speed", "--clock-anchor-s", "--max-duration-s", "--status-log", "--tlog"])
    return p


def service_config(settings: Settings, max_duration_s: float | None) -> ServiceConfig:
    """ServiceConfig from the settings; ConfigError if the rates disagree with the MPC."""
    from gcs_tracker.service.app.service_config import ServiceConfig
    from gcs_tracker.service.domain.hover_thrust import HoverThrustConfig

    dt_s = settings.horizon.dt_s
    if abs(settings.rates.control_hz * dt_s - 1.0) > 1e-6:
        raise ConfigError(
            f"rates.control_hz ({settings.rates.control_hz}) must be 1 / horizon.dt_s "
            f"({1.0 / dt_s:g}): the tracker integrates its commands over dt"
        )
    m = settings.mavlink
    v = settings.vehicle
    try:
        return ServiceConfig(
            setpoint_rate_hz=settings.rates.setpoint_hz,
            control_rate_hz=settings.rates.control_hz,
            status_rate_hz=settings.rates.status_hz,
            start_alt_m=settings.altitude.start_alt_m,
            heartbeat_timeout_s=m.heartbeat_timeout_s,
            takeoff_timeout_s=m.takeoff_timeout_s,
            command_timeout_s=m.command_timeout_s,
            telemetry_timeout_s=m.telemetry_timeout_s,
            on_exit=m.on_exit,
            delay_compensation=m.delay_compensation,
            max_delay_s=m.max_delay_ms / 1e3,
            max_telemetry_age_s=m.max_telemetry_age_ms / 1e3,
            return_below_battery_share=m.return_below_battery_share,
            fix_topics=settings.mqtt.fix_topics(),
            max_payload_bytes=settings.mqtt.max_payload_bytes,
            max_owntracks_payload_bytes=settings.mqtt.max_owntracks_payload_bytes,
            origin_mode=settings.origin.mode,
            origin=settings.origin.to_geo_origin(),
            max_duration_s=max_duration_s,
            status_forget_s=settings.targets.status_forget_s,
            log_interval_s=settings.targets.log_interval_s,
            hover_thrust01=v.hover_thrust01,
            hover_estimator=HoverThrustConfig(
                initial01=v.hover_thrust01,
                thrust_rate_per_s=v.thrust_rate_per_s,  # the lag the MPC assumes too
                c_dz_g=v.c_dz_g,
            )
            if v.estimate_hover_thrust
            else None,
        )
    except ValueError as exc:
        raise ConfigError(str(exc)) from None


MAVSDK_MISSING = (
    "the mavsdk backend needs MAVSDK-Python, which is not installed: "
    "pip install 'gcs-tracker[mavsdk]' (or choose --backend pymavlink)"
)


def require_backend(backend: str) -> None:
    """ConfigError if the backend's library cannot be imported (a missing extra)."""
    if backend != "mavsdk":
        return
    try:
        import gcs_tracker.service.adapters.mavsdk.link  # noqa: F401 (imports mavsdk)
    except ImportError as exc:
        if exc.name is None or not exc.name.startswith("mavsdk"):
            raise
        raise ConfigError(MAVSDK_MISSING) from exc


def make_link(
    settings: Settings, speed: float, tlog: TlogWriter | None = None
) -> MavlinkLink | MavsdkLink:
    """The vehicle link of the configured backend, at the shared clock's speed.

    ``tlog`` records the link's messages (pymavlink only: MAVSDK does its own MAVLink,
    so :func:`check_tlog_backend` refuses the combination first).
    """
    from gcs_tracker.service.domain.gcs_failsafe import GcsFailsafePolicy

    m = settings.mavlink
    policy = GcsFailsafePolicy(m.allow_without_gcs_failsafe, m.gcs_failsafe_sysid)
    if m.backend == "mavsdk":
        require_backend("mavsdk")
        from gcs_tracker.service.adapters.mavsdk.link import MavsdkLink, MavsdkLinkConfig

        ids = {"source_system": m.system_id, "source_component": m.component_id}
        return MavsdkLink(m.link, MavsdkLinkConfig(speed=speed, gcs_failsafe=policy, **ids))
    from gcs_tracker.service.adapters.mavlink.config import MavlinkLinkConfig
    from gcs_tracker.service.adapters.mavlink.link import MavlinkLink
    from gcs_tracker.service.adapters.mavlink.signing import read_signing_key

    key = None if m.signing_key_file is None else read_signing_key(m.signing_key_file)
    # the link's own 20 Hz keep-alive only fills in if the service's stream stalls
    config = MavlinkLinkConfig(
        source_system=m.system_id,
        source_component=m.component_id,
        signing_key=key,
        speed=speed,
        heartbeat_period_s=1.0 / settings.rates.heartbeat_hz,
        gcs_failsafe=policy,
    )
    return MavlinkLink(m.link, config, tlog)


def check_tlog_backend(settings: Settings, tlog: Path | None) -> None:
    """ConfigError if a ``.tlog`` is asked of the MAVSDK backend (it cannot record one)."""
    if tlog is not None and settings.mavlink.backend == "mavsdk":
        raise ConfigError(
            "--tlog needs the pymavlink backend: MAVSDK encodes and decodes MAVLink "
            "inside its own library, so its messages cannot be recorded"
        )


class _TeeStatus:
    """The MQTT status sink, and optionally a JSONL file of every document."""

    def __init__(self, sink: StatusSink, fh: IO[str] | None) -> None:
        self._sink = sink
        self._fh = fh

    async def publish(self, status: dict[str, Any]) -> None:
        if self._fh is not None:
            self._fh.write(json.dumps(status, default=str) + "\n")
            self._fh.flush()
        await self._sink.publish(status)

    async def publish_event(self, event: ServiceEvent) -> None:
        await self._sink.publish_event(event)


async def serve(
    settings: Settings,
    speed: float,
    anchor_s: float,
    max_duration_s: float | None,
    status_log: Path | None,
    tlog_path: Path | None = None,
) -> int:
    """Build the parts, install the signal handlers, run; the exit code."""
    from gcs_tracker.clock import ScaledClock
    from gcs_tracker.config.follow_target_section import make_follow_target
    from gcs_tracker.config.ui_section import make_page
    from gcs_tracker.core.tracker import Tracker
    from gcs_tracker.service.adapters.mqtt.fix_source import MqttFixSource
    from gcs_tracker.service.adapters.mqtt.status_sink import MqttStatusSink
    from gcs_tracker.service.app.service import TrackerService
    from gcs_tracker.service.app.tracker_worker import ProcessStepper
    from gcs_tracker.service.domain.exit_reasons import ExitReason
    from gcs_tracker.service.domain.fix_gate import FixGate

    config = service_config(settings, max_duration_s)
    params = settings.to_tracker_params()
    # the core runs in a process of its own: the event loop keeps the setpoint timing
    stepper = ProcessStepper(partial(Tracker, params, np.random.default_rng(settings.seed)))
    source = MqttFixSource(settings.to_mqtt_config())
    status = MqttStatusSink(
        source, topic=settings.mqtt.status_topic, events_topic=settings.mqtt.events_topic
    )
    clock = ScaledClock(speed=speed, anchor_s=anchor_s)
    page = make_page(settings.ui, settings.mqtt, params)  # [ui]: the operator's page, or None
    follow = make_follow_target(settings.follow_target, clock.now_s)  # [follow_target] or None
    async with contextlib.AsyncExitStack() as stack:
        if follow is not None:  # bound before anything is opened or flown
            try:
                await stack.enter_async_context(follow)
            except LinkError as exc:
                log.error("follow_target.link cannot be opened: %s", exc)
                return int(ExitReason.INTAKE_FAILED)
        fh = None
        if status_log is not None:
            fh = stack.enter_context(open(status_log, "a", encoding="utf-8"))  # noqa: SIM115
        tlog = None
        if tlog_path is not None:
            from gcs_tracker.service.adapters.mavlink.tlog import TlogWriter

            tlog = TlogWriter(tlog_path, clock.now_s)
            stack.callback(tlog.close)  # after the link (the stack unwinds in reverse)
        link = make_link(settings, speed, tlog)
        await stack.enter_async_context(link)  # closed when the stack unwinds
        gimbal_cfg = settings.camera.to_gimbal_config()  # both links carry a .gimbal
        gimbal = getattr(link, "gimbal", None) if gimbal_cfg is not None else None
        service = TrackerService(
            None,
            link,
            source,
            FixGate(settings.to_gate_config()),
            _TeeStatus(status, fh),
            config,
            clock,
            stepper=stepper,
            view=None if page is None else page[0],
            view_config=None if page is None else page[1],
            more_sources=None if follow is None else {"follow-target-intake": follow},
            gimbal=None if gimbal_cfg is None else (gimbal, gimbal_cfg),
        )
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            with contextlib.suppress(RuntimeError, ValueError):  # not the main thread
                loop.add_signal_handler(sig, service.request_stop)
        reason = await service.run()
    return int(reason)


def main(argv: list[str]) -> int:
    """Run the tracker service until a signal, lost telemetry or a failure."""
    args = build_parser().parse_args(argv)
    try:
        if not (math.isfinite(args.speed) and args.speed > 0):
            raise ConfigError(f"--speed must be a number > 0, got {args.speed!r}")
        from gcs_tracker.config.settings import settings_from_args

        settings = settings_from_args(args)
        service_config(settings, args.max_duration_s)  # fail early, before any socket
        check_tlog_backend(settings, args.tlog)
        require_backend(settings.mavlink.backend)
        from gcs_tracker.config.ui_section import page_auth_parts

        page_auth_parts(settings.ui, settings.mqtt)  # a page off loopback needs credentials
    except GcsTrackerError as exc:
        print(f"gcs-tracker: {exc}", file=sys.stderr)
        return CONFIG_ERROR_EXIT
    logging.basicConfig(
        level=getattr(logging, settings.log_level),
        format="%(asctime)s tracker %(levelname)s %(name)s: %(message)s",
    )
    # the control step runs in a worker thread; a short GIL switch interval keeps the
    # event loop (setpoint stream, telemetry) from waiting up to 5 ms for it
    sys.setswitchinterval(0.0005)
    anchor_s = time.time() if args.clock_anchor_s is None else float(args.clock_anchor_s)
    if args.clock_anchor_s is None and args.speed != 1.0:
        log.warning("--speed without --clock-anchor-s: fix times will not match this clock")
    from threadpoolctl import threadpool_limits

    try:
        # the tracker's matrix products are small: BLAS threads only contend on few cores
        with threadpool_limits(limits=1, user_api="blas"):
            return asyncio.run(
                serve(
                    settings,
                    args.speed,
                    anchor_s,
                    args.max_duration_s,
                    args.status_log,
                    args.tlog,
                )
            )
    except GcsTrackerError as exc:
        print(f"gcs-tracker: {exc}", file=sys.stderr)
        return CONFIG_ERROR_EXIT
