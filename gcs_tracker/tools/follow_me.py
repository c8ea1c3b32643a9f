"""``gcs-tracker follow-me``: a scenario's targets sent as MAVLink FOLLOW_TARGET over UDP.

The same plan, schedule and truth log as ``gcs-tracker replay``
(:func:`tools.replay.build_plan`, :class:`tools.replay.FixSchedule`), but each target is
a MAVLink system of its own, as a phone running MAVSDK's follow-me (or QGroundControl's)
would be: target ``i`` sends from system ``--first-system-id + i``, component 190
(MAV_COMP_ID_MISSIONPLANNER, a ground station's), a HEARTBEAT (MAV_TYPE_GCS) once a
second and a FOLLOW_TARGET per fix (``--gps-rate-hz``, 1 Hz, MAVSDK's rate) to
``--follow-target-link`` (``udpout:HOST:PORT``, the tracker's ``follow_target.link``).

Each FOLLOW_TARGET carries what MAVSDK's plugin sends: ``timestamp`` in ms since the
sender started (on the shared scaled clock), ``est_capabilities`` position and velocity
(bits 0 and 1), lat/lon in degE7, the altitude AMSL (the origin's, targets on the
ground), the velocity north/east/down from the fix's speed and course, and NaN for
the unknown acceleration, rates and position covariance (attitude ``[1, NaN, NaN, NaN]``).
The tracker's settings that trust these senders are printed at the start
(``follow_target.senders=201/190=t0,...``).
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import logging
import math
import socket
import sys
import time
from typing import IO

from pymavlink.dialects.v20 import common as mavlink2

from gcs_tracker.clock import ScaledClock
from gcs_tracker.config.addresses import parse_origin
from gcs_tracker.core.geodesy import GeoOrigin
from gcs_tracker.errors import ConfigError, GcsTrackerError
from gcs_tracker.flags import add_flags, parser
from gcs_tracker.service.domain.fix_schema import TargetFix
from gcs_tracker.service.domain.follow_target import EST_POS, EST_VEL
from gcs_tracker.service.domain.link_address import UdpAddress, parse_link_address
from gcs_tracker.tools.replay import (
    DEFAULT_ORIGIN,
    FixSchedule,
    ReplayPlan,
    build_plan,
    stop_on_signals,
    targets_log,
)

log = logging.getLogger(__name__)

COMPONENT_ID = mavlink2.MAV_COMP_ID_MISSIONPLANNER  # 190, as MAVSDK's and QGC's ground station
NAN3 = [math.nan] * 3


def sender_settings(plan: ReplayPlan, first_system_id: int) -> str:
    """``201/190=t0,202/190=t1,...``: the tracker's ``follow_target.senders`` for a plan."""
    return ",".join(f"{first_system_id + i}/{COMPONENT_ID}={tid}" for i, tid in enumerate(plan.ids))


class FollowTargetSender:
    """One UDP socket; a MAVLink 2 codec per target system (see the module doc)."""

    def __init__(
        self, plan: ReplayPlan, first_system_id: int, host: str, port: int, origin: GeoOrigin,
        boot_s: float,
    ) -> None:  # fmt: skip
        if not 1 <= first_system_id <= 256 - len(plan.ids):
            raise ConfigError(
                f"--first-system-id {first_system_id}: {len(plan.ids)} targets need system "
                "ids up to 255"
            )
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.connect((host, port))
        self._sock.setblocking(False)
        self._codecs = {
            tid: mavlink2.MAVLink(None, first_system_id + i, COMPONENT_ID)
            for i, tid in enumerate(plan.ids)
        }
        self._alt_m = origin.alt_m
        self._boot_s = boot_s  # the senders' "boot": their time stamps count from here
        self.n_sent = 0
        self.n_lost = 0

    def _send(self, mav: mavlink2.MAVLink, msg: mavlink2.MAVLink_message) -> None:
        buf = msg.pack(mav)
        mav.seq = (mav.seq + 1) % 256
        try:
            self._sock.send(buf)
        except OSError as exc:  # nobody listening (ECONNREFUSED) or a full buffer: UDP loses it
            self.n_lost += 1
            log.debug("FOLLOW_TARGET not sent: %s", exc)

    def heartbeats(self) -> None:
        """Each target's HEARTBEAT, as a ground station sends it."""
        for mav in self._codecs.values():
            msg = mav.heartbeat_encode(mavlink2.MAV_TYPE_GCS, mavlink2.MAV_AUTOPILOT_INVALID,
                                       0, 0, mavlink2.MAV_STATE_ACTIVE)  # fmt: skip
            self._send(mav, msg)

    async def send(self, fix: TargetFix) -> None:
        """``fix`` as its target's FOLLOW_TARGET."""
        speed = fix.speed_m_s or 0.0
        course = fix.course_rad or 0.0
        vel = [speed * math.cos(course), speed * math.sin(course), 0.0]
        mav = self._codecs[fix.target_id]
        msg = mav.follow_target_encode(
            max(0, round((fix.t_s - self._boot_s) * 1000.0)),
            EST_POS | (EST_VEL if fix.speed_m_s is not None else 0),
            round(fix.lat_deg * 1e7),
            round(fix.lon_deg * 1e7),
            self._alt_m + fix.alt_m,
            vel,
            NAN3,
            [1.0, math.nan, math.nan, math.nan],
            NAN3,
            NAN3,
            0,
        )
        self._send(mav, msg)
        self.n_sent += 1

    def close(self) -> None:
        self._sock.close()


async def follow_me(
    plan: ReplayPlan,
    sender_args: tuple[int, str, int],
    origin: GeoOrigin,
    clock: ScaledClock,
    truth: IO[str] | None = None,
    start_delay_s: float = 0.0,
    stop: asyncio.Event | None = None,
) -> int:
    """Send the plan's fixes as FOLLOW_TARGET at their scaled times; the number sent."""
    stop = stop if stop is not None else asyncio.Event()
    first_system_id, host, port = sender_args
    schedule = FixSchedule(plan, origin, clock, start_delay_s, truth)
    sender = FollowTargetSender(plan, first_system_id, host, port, origin, schedule.t0_s)

    async def beat() -> None:
        while True:
            sender.heartbeats()
            await asyncio.sleep(clock.wall_s(1.0))

    beats = asyncio.create_task(beat(), name="heartbeats")
    log.info("sending %d targets of %s as FOLLOW_TARGET to %s:%d", len(plan.ids), plan.source,
             host, port)  # fmt: skip
    try:
        await schedule.run(sender.send, stop)
    finally:
        beats.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await beats
        sender.close()
    log.info("follow-me done: %d FOLLOW_TARGET sent, %d lost", sender.n_sent, sender.n_lost)
    return sender.n_sent


def build_parser() -> argparse.ArgumentParser:
    """The options of ``gcs-tracker follow-me``."""
    p = parser(
        "gcs-tracker follow-me",
        "Send a scenario's targets as MAVLink FOLLOW_TARGET over UDP (one system per "
        "target, as MAVSDK's follow-me does), on the shared scaled clock, and write their "
        "truth log.",
    )
    home = f"{DEFAULT_ORIGIN.lat_deg},{DEFAULT_ORIGIN.lon_deg},{DEFAULT_ORIGIN.alt_m:g}"
    own = {"--seed": 0, "--origin": home}
    names = ["--scenario", "--seed", "--rogue", "--source", "--duration-s", "--speed",
             "--clock-anchor-s", "--start-delay-s", "--tail-s", "--follow-target-link",
             "--first-system-id", "--origin", "--targets-log", "--gps-rate-hz",
             "--gps-noise-m", "--verbose"]  # fmt: skip
    add_flags(p, names, own)
    return p


def main(argv: list[str]) -> int:
    """Run the sender; 0 when done or stopped, 2 for bad arguments."""
    args = build_parser().parse_args(argv)
    logging.basicConfig(
        level=logging.INFO if args.verbose else logging.WARNING,
        format="%(asctime)s follow-me %(levelname)s %(message)s",
    )
    try:
        address = parse_link_address(args.follow_target_link)
        if not isinstance(address, UdpAddress) or address.listen:
            raise ConfigError(
                f"--follow-target-link {args.follow_target_link!r}: want udpout:HOST:PORT"
            )
        origin = parse_origin(args.origin)
        anchor = time.time() if args.clock_anchor_s is None else float(args.clock_anchor_s)
        clock = ScaledClock(args.speed, anchor)
        if not (args.duration_s > 0 and args.gps_rate_hz > 0 and args.gps_noise_m >= 0):
            raise ConfigError("need --duration-s > 0, --gps-rate-hz > 0 and --gps-noise-m >= 0")
        plan = build_plan(args.scenario, args.seed, rogue=args.rogue,
                          duration_s=args.duration_s, source=args.source,
                          rate_hz=args.gps_rate_hz, noise_m=args.gps_noise_m,
                          tail_s=args.tail_s)  # fmt: skip
        print(f"follow-me: tracker settings follow_target.senders="
              f"{sender_settings(plan, args.first_system_id)}", flush=True)  # fmt: skip
        return asyncio.run(_run(args, plan, (args.first_system_id, address.host, address.port),
                                origin, clock))  # fmt: skip
    except (GcsTrackerError, ValueError) as exc:
        print(f"gcs-tracker follow-me: {exc}", file=sys.stderr)
        return 2


async def _run(
    args: argparse.Namespace, plan: ReplayPlan, sender_args: tuple[int, str, int],
    origin: GeoOrigin, clock: ScaledClock,
) -> int:  # fmt: skip
    stop = stop_on_signals()
    with targets_log(args.targets_log) as truth:
        await follow_me(plan, sender_args, origin, clock, truth, args.start_delay_s, stop)
    return 0
