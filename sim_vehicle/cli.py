"""``sim-vehicle``: the simulated hexcopter autopilot as a MAVLink 2 peer (UDP, TCP, serial).

Example::

    sim-vehicle --link udpout:127.0.0.1:14540 --speed 10 --log truth.jsonl

``--link`` takes pymavlink's connection strings (``link_spec.py``): by default
``udpout:127.0.0.1:14540``, as PX4 SITL's offboard link sends to the companion there;
``udpin:HOST:PORT`` listens, ``tcpin:HOST:PORT`` serves one TCP client, ``tcp:HOST:PORT``
connects, ``serial:/dev/ttyX:BAUD`` opens a serial port. ``--speed N`` scales the clock:
N simulated seconds per wall second; all rates, timeouts and ``time_boot_ms`` are
simulated time. With ``udpin:HOST:0`` or ``tcpin:HOST:0`` an ephemeral port is bound.
Once the link is open one line is printed to stdout::

    sim-vehicle: listening udpin:127.0.0.1:40123 sysid 1 speed 10x

Security: ``--trusted-sysids 1,245`` obeys commands only from those MAVLink system
ids (default: everyone's, as PX4 without signing); ``--signing-key FILE`` (32 raw bytes
or 64 hex digits) signs everything sent and refuses whatever is not signed with the key.
Every address that sends valid MAVLink is a peer and gets all telemetry until silent
for ``--peer-timeout`` wall seconds; each may send ``--peer-rate`` datagrams per
simulated second (burst ``--peer-burst``), the rest are dropped and counted.
``--autopilot ardupilot`` flies as ArduCopter (``arducopter.py``: its modes, take-off,
guided attitude control, failsafe and parameters; ``--param NAME=VALUE``, repeatable, sets
an ArduCopter parameter at boot, e.g. ``--param FS_GCS_ENABLE=5``); ``--autopilot
generic`` claims MAV_AUTOPILOT_GENERIC with PX4's behaviour (for testing ground stations
that must refuse it). The default is PX4 (``personality.py``).
The vehicle carries a camera gimbal with a gimbal protocol v2 manager that slews at
most ``--gimbal-rate-deg-s`` per axis (``gimbal.py``); ``--no-gimbal`` leaves it off.

SIGINT / SIGTERM stop it cleanly (the truth log is flushed and closed); the counters
are printed to stderr on exit.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import signal
import sys
from dataclasses import replace
from typing import Any

import numpy as np

from sim_vehicle.autopilot import AutopilotParams
from sim_vehicle.battery import BatteryParams
from sim_vehicle.errors import ParamError, SimVehicleError
from sim_vehicle.geo import Home
from sim_vehicle.gimbal import GimbalParams
from sim_vehicle.link_spec import LISTENING, LinkSpec, parse_link
from sim_vehicle.mavlink_endpoint import SimVehicleEndpoint
from sim_vehicle.personality import PERSONALITIES
from sim_vehicle.signing import load_key
from sim_vehicle.tlog import Tlog
from sim_vehicle.truth_log import TruthLog
from sim_vehicle.wind import WindParams


def _triple(text: str, what: str) -> tuple[float, float, float]:
    try:
        a, b, c = (float(v) for v in text.split(","))
    except ValueError as exc:
        raise ParamError(f"{what} wants three comma-separated numbers, got {text!r}") from exc
    return a, b, c


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="sim-vehicle", description=__doc__.split("\n\n")[0])
    ap.add_argument(
        "--link",
        default="udpout:127.0.0.1:14540",
        help="udpout:HOST:PORT | udpin:HOST:PORT | tcpin:HOST:PORT | tcp:HOST:PORT | "
        "serial:/dev/ttyX[:BAUD]",
    )
    ap.add_argument("--speed", type=float, default=1.0, help="simulated seconds per wall second")
    ap.add_argument("--log", help="truth log (JSON lines)")
    ap.add_argument("--tlog", help="MAVLink telemetry log (.tlog): every message sent and received")
    ap.add_argument(
        "--log-rate", type=float, default=10.0, help="truth log rate, Hz of simulated time"
    )
    ap.add_argument(
        "--home", default="47.397742,8.545594,488.0", help="LAT,LON,ALT (deg, deg, m AMSL)"
    )
    ap.add_argument("--sysid", type=int, default=1, help="MAVLink system id (1-255)")
    ap.add_argument("--compid", type=int, default=1, help="MAVLink component id")
    ap.add_argument("--seed", type=int, default=0, help="seed of the gust generator")
    ap.add_argument("--wind", default="0,0,0", help="steady wind N,E,D in m/s (where the air goes)")
    ap.add_argument(
        "--gust-sigma", type=float, default=0.0, help="gust standard deviation, m/s per axis"
    )
    ap.add_argument("--takeoff-alt", type=float, default=10.0, help="MIS_TAKEOFF_ALT, m above home")
    ap.add_argument(
        "--hover-thrust",
        type=float,
        default=0.5,
        help="thrust01 that hovers (thrust-to-weight 1 / H; a real MPC_THR_HOVER is 0.3-0.6)",
    )
    ap.add_argument("--offboard-timeout", type=float, default=1.0, help="COM_OF_LOSS_T, s")
    ap.add_argument(
        "--failsafe-land-after", type=float, default=10.0, help="hold this long, then land, s"
    )
    ap.add_argument(
        "--clock-anchor", type=float, help="Unix s where the scaled clocks agree (default: now)"
    )
    ap.add_argument("--duration", type=float, help="stop after this much simulated time, s")
    ap.add_argument(
        "--trusted-sysids", help="comma-separated system ids whose commands are obeyed (all)"
    )
    ap.add_argument("--signing-key", help="MAVLink 2 signing key file (32 bytes or 64 hex)")
    ap.add_argument("--peer-timeout", type=float, default=5.0, help="peer ageing, wall s")
    ap.add_argument(
        "--peer-rate", type=float, default=200.0, help="datagrams per simulated s per sender"
    )
    ap.add_argument("--peer-burst", type=float, default=100.0, help="datagrams at once per sender")
    ap.add_argument("--autopilot", choices=sorted(PERSONALITIES), default="px4")
    ap.add_argument(
        "--param", action="append", default=[], metavar="NAME=VALUE",
        help="ArduCopter parameter at boot (--autopilot ardupilot; repeatable)",
    )  # fmt: skip
    ap.add_argument(
        "--battery-mah", type=float, default=10_000.0, help="battery capacity, mAh (6S pack)"
    )
    ap.add_argument("--battery-share", type=float, default=1.0, help="battery charge at boot, 0..1")
    ap.add_argument(
        "--gimbal-rate-deg-s", type=float, default=GimbalParams().rate_max_deg_s,
        help="camera gimbal slew-rate limit per axis, deg/s (default %(default)s)",
    )  # fmt: skip
    ap.add_argument("--no-gimbal", action="store_true", help="carry no gimbal (no gimbal manager)")
    return ap


def _boot_params(items: list[str]) -> dict[str, float]:
    out: dict[str, float] = {}
    for item in items:
        name, sep, value = item.partition("=")
        try:
            out[name.strip().upper()] = float(value)
        except ValueError:
            sep = ""
        if not sep or not name.strip():
            raise ParamError(f"--param wants NAME=VALUE, got {item!r}")
    return out


def _trusted(text: str | None) -> frozenset[int] | None:
    if text is None:
        return None
    try:
        ids = frozenset(int(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise ParamError(f"--trusted-sysids wants comma-separated integers, got {text!r}") from None
    if not ids or not all(1 <= i <= 255 for i in ids):
        raise ParamError(f"--trusted-sysids must list system ids in 1..255, got {text!r}")
    return ids


def _endpoint_options(args: argparse.Namespace) -> dict[str, object]:
    """SimVehicleEndpoint keyword arguments for trust, signing, peers (ParamError if bad)."""
    if not (args.peer_timeout > 0 and args.peer_rate > 0 and args.peer_burst >= 1):
        raise ParamError("--peer-timeout and --peer-rate must be > 0, --peer-burst >= 1")
    return {
        "trusted_sysids": _trusted(args.trusted_sysids),
        "signing_key": None if args.signing_key is None else load_key(args.signing_key),
        "peer_timeout_wall_s": args.peer_timeout,
        "peer_rate_hz": args.peer_rate,
        "peer_burst": args.peer_burst,
        "autopilot": PERSONALITIES[args.autopilot].mav_autopilot,
        "handler_class": PERSONALITIES[args.autopilot].handler,
        "gimbal": None if args.no_gimbal else GimbalParams(rate_max_deg_s=args.gimbal_rate_deg_s),
    }


def _settings(args: argparse.Namespace) -> tuple[LinkSpec, Home, AutopilotParams]:
    if not (args.speed > 0.0 and args.speed <= 1000.0):
        raise ParamError(f"--speed must be in (0, 1000], got {args.speed!r}")
    if not 1 <= args.sysid <= 255 or not 1 <= args.compid <= 255:
        raise ParamError("--sysid and --compid must be in 1..255")
    link = parse_link(args.link)
    home = Home.parse(args.home)
    wind = WindParams(
        mean_ned_m_s=_triple(args.wind, "--wind"),
        gust_sigma_m_s=(args.gust_sigma,) * 3,
    )
    if not 0.0 < args.hover_thrust < 1.0:  # also False for NaN
        raise ParamError(f"--hover-thrust must be in (0, 1), got {args.hover_thrust!r}")
    base = AutopilotParams()
    params = replace(
        base,
        hex=replace(base.hex, thrust_to_weight=1.0 / args.hover_thrust),
        takeoff_alt_m=args.takeoff_alt,
        offboard_loss_timeout_s=args.offboard_timeout,
        failsafe_land_after_s=args.failsafe_land_after,
        wind=wind,
        battery=BatteryParams(capacity_mah=args.battery_mah, initial_share=args.battery_share),
    )
    return link, home, params


async def _serve(
    args: argparse.Namespace,
    link: LinkSpec,
    home: Home,
    params: AutopilotParams,
    options: dict[str, Any],
) -> int:
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    personality = PERSONALITIES[args.autopilot]
    try:
        autopilot = personality.make_vehicle(
            params, np.random.default_rng(args.seed), _boot_params(args.param)
        )
    except SimVehicleError as exc:
        print(f"sim-vehicle: {exc}", file=sys.stderr)
        return 2
    with contextlib.ExitStack() as stack:
        log = stack.enter_context(TruthLog(args.log, home, args.log_rate)) if args.log else None
        tlog = stack.enter_context(Tlog(args.tlog)) if args.tlog else None
        endpoint = SimVehicleEndpoint(
            autopilot, link, home, args.speed, args.sysid, args.compid, log, args.clock_anchor,
            tlog=tlog, **options,
        )  # fmt: skip
        try:
            await endpoint.start()
        except (OSError, SimVehicleError) as exc:
            print(f"sim-vehicle: cannot open {link}: {exc}", file=sys.stderr)
            return 1
        host, port = endpoint.local_address or (link.host, link.port)
        listening = link.kind in LISTENING
        where = f"{link.kind}:{host}:{port}" if listening else str(link)
        verb = {"udpout": "sending to", "tcp": "connecting to", "serial": "open on"}.get(
            link.kind, "listening"
        )
        print(f"sim-vehicle: {verb} {where} sysid {args.sysid} speed {args.speed:g}x", flush=True)
        await endpoint.run(stop, args.duration)
    counters = dict(sorted({**endpoint.counters, **autopilot.counters}.items()))
    print(
        f"sim-vehicle: stopped at t = {autopilot.t_s:.2f} s; counters {json.dumps(counters)}",
        file=sys.stderr,
    )
    return 0


def main(argv: list[str] | None = None) -> int:
    """Entry point (``sim-vehicle`` console script, ``python -m sim_vehicle``)."""
    args = build_parser().parse_args(sys.argv[1:] if argv is None else argv)
    try:
        link, home, params = _settings(args)
        options = _endpoint_options(args)
    except SimVehicleError as exc:
        print(f"sim-vehicle: {exc}", file=sys.stderr)
        return 2
    return asyncio.run(_serve(args, link, home, params, options))
