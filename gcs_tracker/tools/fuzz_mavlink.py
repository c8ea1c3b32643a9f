"""Fuzzing the MAVLink receive paths of the tracker's link and of sim-vehicle.

Datagrams from :mod:`gcs_tracker.tools.fuzz_frames` go in-process, without a socket,
into the function a UDP datagram reaches: ``MavlinkLink._on_bytes`` (decoder,
:class:`VehicleState`, command acknowledgements) and
``SimVehicleEndpoint.on_datagram`` (parser, :class:`CommandHandler`, the autopilot),
whose physics is stepped and telemetry streamed between datagrams. The invariants
after each datagram are in :func:`_check_tracker` and :func:`_check_vehicle`.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from pathlib import Path

import numpy as np

from gcs_tracker.service.adapters.mavlink.link import MavlinkLink
from gcs_tracker.service.ports import VehicleTelemetry
from gcs_tracker.tools.fuzz_findings import TargetReport, all_finite
from gcs_tracker.tools.fuzz_frames import SURELY_BAD, TO_TRACKER, TO_VEHICLE, datagram
from sim_vehicle.autopilot import Autopilot, AutopilotParams
from sim_vehicle.geo import Home
from sim_vehicle.link_spec import LinkSpec
from sim_vehicle.mavlink_endpoint import SimVehicleEndpoint

PEER = ("127.0.0.1", 14550)
MAX_ABS_POS_M = 1e7  # a local position further than this from the origin is not a vehicle
MAX_ABS_VEL_M_S = 1e3
TICKS_EVERY = 10  # sim-vehicle: physics steps (and telemetry) every this many datagrams
VEHICLE_GARBLED = ("rx_bad_data", "rx_truncated_datagrams", "rx_garbled_datagrams",
                   "rx_parse_errors")  # fmt: skip


def telemetry_problems(t: VehicleTelemetry) -> list[str]:
    """What is non-finite or physically impossible in one telemetry snapshot."""
    out = []
    values = (t.t_s, *t.pos_ned_m, *t.vel_ned_m_s, t.roll_rad, t.pitch_rad, t.yaw_rad)
    if not all(math.isfinite(v) for v in values):
        out.append(f"non-finite telemetry {values}")
        return out
    if not (abs(t.roll_rad) <= math.pi + 1e-6 and abs(t.pitch_rad) <= math.pi / 2 + 1e-6):
        out.append(f"attitude roll {t.roll_rad}, pitch {t.pitch_rad} out of range")
    if not abs(t.yaw_rad) <= 2 * math.pi + 1e-6:
        out.append(f"yaw {t.yaw_rad} out of range")
    if max(abs(v) for v in t.pos_ned_m) > MAX_ABS_POS_M:
        out.append(f"position {t.pos_ned_m} beyond {MAX_ABS_POS_M} m")
    if max(abs(v) for v in t.vel_ned_m_s) > MAX_ABS_VEL_M_S:
        out.append(f"velocity {t.vel_ned_m_s} beyond {MAX_ABS_VEL_M_S} m/s")
    if not (math.isnan(t.lat_deg) or (-90 <= t.lat_deg <= 90 and -180 <= t.lon_deg <= 180)):
        out.append(f"lat/lon {t.lat_deg}, {t.lon_deg} out of range")
    b = t.battery_remaining_frac
    if not (math.isnan(b) or 0.0 <= b <= 1.0):
        out.append(f"battery fraction {b}")
    return out


def _check_tracker(link: MavlinkLink, before: tuple[int, int], target: tuple[int, int] | None,
                   old: VehicleTelemetry | None, mutation: str) -> list[str]:  # fmt: skip
    broken = []
    n = link.counters()
    if n.packets_received != before[0] + 1:
        broken.append(f"packets_received {before[0]} -> {n.packets_received}")
    if mutation in SURELY_BAD and n.bad_packets <= before[1]:
        broken.append(f"a {mutation} datagram was not counted as bad")
    if target is not None and link.target != target:
        broken.append(f"the autopilot changed from {target} to {link.target}")
    snap = link.latest_telemetry()
    if snap is not None and snap is not old:
        broken += telemetry_problems(snap)
    return broken


def run_tracker(n_inputs: int, seed: int, out: Path,
                progress: Callable[[int], None] | None = None) -> TargetReport:  # fmt: skip
    """Drive ``n_inputs`` datagrams into the tracker's MAVLink link."""
    report = TargetReport("mavlink-tracker", seed, out)
    link = MavlinkLink("udpout:127.0.0.1:14550")
    for index in range(n_inputs):
        mutation, data = datagram(seed, index, TO_TRACKER, first="HEARTBEAT")
        report.mutations[mutation] += 1
        n = link.counters()
        before, target, old = (
            (n.packets_received, n.bad_packets),
            link.target,
            link.latest_telemetry(),
        )
        report.n_inputs += 1
        try:
            link._on_bytes(data)
        except Exception as exc:  # an escape: the finding this tool exists for
            report.record("crash", index, mutation, f"{type(exc).__name__}: {exc}", data, None)
            link = MavlinkLink("udpout:127.0.0.1:14550")
            continue
        bad = link.counters().bad_packets > before[1]
        report.outcomes["bad" if bad else "good"] += 1
        for what in _check_tracker(link, before, target, old, mutation):
            report.record("corruption", index, mutation, what, data, None)
        if progress is not None:
            progress(index)
    n = link.counters()
    report.outcomes.update(telemetry_updates=n.telemetry_updates,
                           heartbeats=n.heartbeats_received)  # fmt: skip
    return report.finish()


class _LastWarning(logging.Handler):
    """The text of sim-vehicle's last handler-error warning (its caught exceptions)."""

    def __init__(self) -> None:
        super().__init__(logging.WARNING)
        self.text = ""

    def emit(self, record: logging.LogRecord) -> None:
        self.text = record.getMessage()


def _vehicle() -> SimVehicleEndpoint:
    ap = Autopilot(AutopilotParams(), np.random.default_rng(0))
    # a budget no sample exhausts: the fuzzer drives the parser and the dispatch, and one
    # sender's flood would otherwise be dropped before parsing (rx_rate_limited)
    link = LinkSpec("udpin", "127.0.0.1", 0)
    return SimVehicleEndpoint(ap, link, Home(), peer_rate_hz=1e12, peer_burst=1e12)


def _vehicle_state(ep: SimVehicleEndpoint) -> tuple[object, ...]:
    ap = ep.ap
    return (ap.t_s, ap.state, ap.hold_target_ned_m, ap.euler_rates_rad_s, ap.takeoff_alt_m)


def _check_vehicle(ep: SimVehicleEndpoint, before: dict[str, int], mutation: str) -> list[str]:
    broken = []
    c = ep.counters
    if c.get("rx_datagrams", 0) != before.get("rx_datagrams", 0) + 1:
        broken.append("rx_datagrams did not count the datagram")
    if mutation in SURELY_BAD and all(c.get(k, 0) == before.get(k, 0) for k in VEHICLE_GARBLED):
        broken.append(f"a {mutation} datagram was not counted as garbled")
    state = _vehicle_state(ep)
    if not all_finite(state):
        broken.append(f"non-finite vehicle state {state}")
    elif float(np.max(np.abs(ep.ap.state.pos_ned_m))) > MAX_ABS_POS_M:
        broken.append(f"vehicle position {ep.ap.state.pos_ned_m} beyond {MAX_ABS_POS_M} m")
    return broken


def run_vehicle(n_inputs: int, seed: int, out: Path,
                progress: Callable[[int], None] | None = None) -> TargetReport:  # fmt: skip
    """Drive ``n_inputs`` datagrams into sim-vehicle's endpoint, stepping its physics."""
    report = TargetReport("mavlink-vehicle", seed, out)
    caught = _LastWarning()
    endpoint_log = logging.getLogger("sim_vehicle.mavlink_endpoint")
    endpoint_log.addHandler(caught)
    ep = _vehicle()
    try:
        for index in range(n_inputs):
            mutation, data = datagram(seed, index, TO_VEHICLE)
            report.mutations[mutation] += 1
            before = dict(ep.counters)
            report.n_inputs += 1
            try:
                ep.on_datagram(data, PEER)
                if index % TICKS_EVERY == TICKS_EVERY - 1:
                    for _ in range(5):
                        ep.ap.tick()
                        ep._emit_due()
            except Exception as exc:  # on_datagram "never raises": a finding
                report.record("crash", index, mutation, f"{type(exc).__name__}: {exc}", data, None)
                ep = _vehicle()
                continue
            errors = ep.counters.get("rx_handler_errors", 0) - before.get("rx_handler_errors", 0)
            if errors:  # an exception its last-resort handler caught: a bug it survived
                report.record("crash", index, mutation, f"handler error: {caught.text}", data, None)
            bad = any(ep.counters.get(k, 0) > before.get(k, 0) for k in VEHICLE_GARBLED)
            report.outcomes["bad" if bad else "good"] += 1
            for what in _check_vehicle(ep, before, mutation):
                report.record("corruption", index, mutation, what, data, None)
            if progress is not None:
                progress(index)
    finally:
        endpoint_log.removeHandler(caught)
    report.outcomes.update(
        {k: v for k, v in ep.counters.items() if k.startswith(("cmd_", "setpoint_"))}
    )
    report.outcomes.update(armed_at_end=int(ep.ap.armed), sim_time_s=int(ep.ap.t_s))
    return report.finish()
