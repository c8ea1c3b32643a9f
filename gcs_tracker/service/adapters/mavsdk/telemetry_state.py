"""MAVSDK's telemetry updates folded into :class:`ports.VehicleTelemetry` snapshots.

Each ``on_*`` takes one MAVSDK update (attitude, position/velocity NED, global position,
home, armed, flight mode, battery); an update with impossible values raises
``InputError`` and is not kept. After every kept update ``on_change(published)`` is
called (``published``: a new snapshot was made).
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import AsyncIterator, Callable
from typing import Any

from mavsdk.asyncio import MavsdkError

from gcs_tracker.core.geodesy import GeoOrigin
from gcs_tracker.errors import InputError
from gcs_tracker.service.ports import VehicleTelemetry

log = logging.getLogger(__name__)

# MAVSDK's FlightMode names -> PX4's mode names (as mavlink_link reports them).
_MODE_NAMES = {
    "READY": "AUTO.READY",
    "TAKEOFF": "AUTO.TAKEOFF",
    "HOLD": "AUTO.LOITER",
    "MISSION": "AUTO.MISSION",
    "RETURN_TO_LAUNCH": "AUTO.RTL",
    "LAND": "AUTO.LAND",
    "FOLLOW_ME": "AUTO.FOLLOW_TARGET",
}


#: what MAVSDK's Hold is on ArduCopter: it reports LOITER and BRAKE alike (and its own
#: Action.hold commands BRAKE), so the name says both
COPTER_HOLD = "LOITER|BRAKE"
# ... -> ArduCopter's mode names, as MAVSDK maps them (Offboard is GUIDED; GUIDED_NOGPS and
# the modes not listed are Unknown to MAVSDK).
_COPTER_MODE_NAMES = {
    "OFFBOARD": "GUIDED",
    "HOLD": COPTER_HOLD,
    "LAND": "LAND",
    "RETURN_TO_LAUNCH": "RTL",
    "MANUAL": "STABILIZE",
    "STABILIZED": "STABILIZE",
    "ACRO": "ACRO",
    "ALTCTL": "ALT_HOLD",
    "POSCTL": "POSHOLD",
    "MISSION": "AUTO",
    "FOLLOW_ME": "FOLLOW",
}


def px4_mode_from_mavsdk(mode_name: str) -> str:
    """``FlightMode.HOLD.name`` -> ``"AUTO.LOITER"``; unchanged for OFFBOARD, POSCTL, ..."""
    return _MODE_NAMES.get(mode_name, mode_name)


def mode_from_mavsdk(autopilot: str, mode_name: str) -> str:
    """MAVSDK's FlightMode name in the firmware's names (``"ardupilot"``: ArduCopter's)."""
    if autopilot == "ardupilot":
        return _COPTER_MODE_NAMES.get(mode_name, "UNKNOWN")
    return px4_mode_from_mavsdk(mode_name)


class MavsdkTelemetry:
    """The latest of each MAVSDK telemetry stream, and the snapshot made from them."""

    def __init__(self, on_change: Callable[[bool], None]) -> None:
        self._on_change = on_change
        self._att: tuple[float, float, float, float] | None = None  # t_s, roll, pitch, yaw
        self._pv: tuple[tuple[float, float, float], tuple[float, float, float]] | None = None
        self._gpos: tuple[float, float, float] = (math.nan, math.nan, math.nan)
        self._home: GeoOrigin | None = None
        self.armed = False
        self.mode = "UNKNOWN"
        self.autopilot = "px4"  # whose mode names: set by the link once the firmware is known
        self._battery_frac = math.nan
        self.snapshot: VehicleTelemetry | None = None
        self.seq = 0

    def on_attitude(self, e: Any) -> None:
        vals = (math.radians(e.roll_deg), math.radians(e.pitch_deg), math.radians(e.yaw_deg))
        if not all(math.isfinite(v) for v in vals):
            raise InputError(f"attitude not finite: {vals}")
        self._att = (e.timestamp_us * 1e-6, *vals)
        self._publish()

    def on_position_velocity(self, pv: Any) -> None:
        p, v = pv.position, pv.velocity
        pos = (float(p.north_m), float(p.east_m), float(p.down_m))
        vel = (float(v.north_m_s), float(v.east_m_s), float(v.down_m_s))
        if not all(math.isfinite(x) for x in (*pos, *vel)):
            raise InputError(f"position/velocity not finite: {pos}, {vel}")
        self._pv = (pos, vel)
        self._publish()

    def on_position(self, p: Any) -> None:
        lat, lon = float(p.latitude_deg), float(p.longitude_deg)
        rel = float(p.relative_altitude_m)
        # checked before it is kept (NaN: unknown, as VehicleTelemetry allows): a stored
        # bad position would make every later snapshot fail
        ok_lat = math.isnan(lat) or -90.0 <= lat <= 90.0
        ok_lon = math.isnan(lon) or -180.0 <= lon <= 180.0
        if not (ok_lat and ok_lon and not math.isinf(rel)):
            raise InputError(f"position out of range: lat {lat}, lon {lon}, relative alt {rel}")
        self._gpos = (lat, lon, rel)
        self._publish()

    def on_home(self, h: Any) -> None:
        self._home = GeoOrigin(h.latitude_deg, h.longitude_deg, h.absolute_altitude_m)

    def on_armed(self, armed: Any) -> None:
        self.armed = bool(armed)
        self._publish()

    def on_mode(self, mode: Any) -> None:
        self.mode = mode_from_mavsdk(self.autopilot, mode.name)
        self._publish()

    def on_battery(self, b: Any) -> None:
        pct = float(b.remaining_percent)
        self._battery_frac = pct / 100.0 if math.isfinite(pct) and 0 <= pct <= 100 else math.nan

    def _publish(self) -> None:
        if self._att is None or self._pv is None:
            self._on_change(False)
            return
        lat, lon, rel = self._gpos
        self.snapshot = VehicleTelemetry(
            t_s=self._att[0],
            pos_ned_m=self._pv[0],
            vel_ned_m_s=self._pv[1],
            roll_rad=self._att[1],
            pitch_rad=self._att[2],
            yaw_rad=self._att[3],
            lat_deg=lat,
            lon_deg=lon,
            alt_m=rel,
            armed=self.armed,
            mode=self.mode,
            received_monotonic_s=time.monotonic(),
            battery_remaining_frac=self._battery_frac,
            home=self._home,
            autopilot=self.autopilot,
        )
        self.seq += 1
        self._on_change(True)


async def consume(
    subscribe: Callable[[], AsyncIterator[Any]],
    on: Callable[[Any], None],
    bad: Callable[[], None],
    changed: Callable[[], None],
) -> None:
    """Feed one MAVSDK subscription to ``on``, then ``changed()``; an update ``on`` cannot
    read is counted with ``bad()`` and skipped. A subscription that dies is logged (the
    others go on)."""
    try:
        async for item in subscribe():
            try:
                on(item)
            except (InputError, ValueError, TypeError, AttributeError) as exc:
                bad()
                log.debug("MAVSDK update skipped: %s", exc)
            changed()
    except MavsdkError as exc:
        log.error("MAVSDK subscription %s ended: %s", getattr(subscribe, "__name__", "?"), exc)
