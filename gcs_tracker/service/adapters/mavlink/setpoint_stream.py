"""The SET_ATTITUDE_TARGET keep-alive: the latest setpoint re-sent for a while.

PX4 leaves OFFBOARD when the setpoint stream stops, so the link re-sends the caller's
latest setpoint every ``setpoint_period_s`` for up to ``setpoint_hold_s`` after the
caller last sent one; past that the stream pauses (counted once in ``setpoints_stale``)
and the autopilot's own setpoint-loss failsafe decides.
"""

from __future__ import annotations

import asyncio
import logging
import math
import time
from collections.abc import Callable
from typing import Any

from gcs_tracker.service.adapters.mavlink.messages import (
    ATTITUDE_TYPE_MASK,
    VehicleState,
    euler_to_quaternion,
)

log = logging.getLogger(__name__)


class SetpointStream:
    """The latest attitude setpoint and its keep-alive (periods in wall seconds)."""

    def __init__(
        self, mav: Any, state: VehicleState, send: Callable[[Any], bool],
        count: Callable[..., None], t0_monotonic_s: float,
        period_wall_s: float, hold_wall_s: float,
    ) -> None:  # fmt: skip
        self._mav = mav
        self._state = state
        self._send = send
        self._count = count
        self._t0 = t0_monotonic_s
        self._period_s = period_wall_s
        self._hold_s = hold_wall_s
        self._setpoint: tuple[float, float, float] | None = None
        self._set_at = -math.inf
        self._sent_at = -math.inf
        self._stale = False
        self.streaming = False

    def update(self, roll_rad: float, pitch_rad: float, thrust01: float) -> None:
        """A new setpoint from the caller: send it now and keep it streaming."""
        self._setpoint = (roll_rad, pitch_rad, thrust01)
        self._set_at = time.monotonic()
        self._stale = False
        self.send_now()
        self.streaming = True

    def stop(self) -> None:
        """End the stream (the vehicle is in a mode that needs none)."""
        self._setpoint = None
        self.streaming = False

    def send_now(self) -> None:
        """One SET_ATTITUDE_TARGET of the current setpoint (quaternion, yaw 0)."""
        assert self._setpoint is not None and self._state.target is not None
        roll, pitch, thrust01 = self._setpoint
        t_ms = int(1000.0 * (time.monotonic() - self._t0)) & 0xFFFFFFFF
        msg = self._mav.set_attitude_target_encode(
            t_ms,
            *self._state.target,
            ATTITUDE_TYPE_MASK,
            euler_to_quaternion(roll, pitch, 0.0),
            0.0,
            0.0,
            0.0,
            thrust01,
        )
        if self._send(msg):
            self._sent_at = time.monotonic()
            self._count(setpoints_sent=1)

    async def run(self) -> None:
        """Re-send the setpoint each period it was not sent, until the stream ends."""
        period, hold = self._period_s, self._hold_s
        while self.streaming:
            await asyncio.sleep(period)
            now = time.monotonic()
            if self._setpoint is None or now - self._sent_at < 0.9 * period:
                continue
            if now - self._set_at > hold:
                if not self._stale:
                    self._stale = True
                    self._count(setpoints_stale=1)
                    log.warning("no new setpoint for %.2f s: keep-alive stream paused", hold)
                continue
            self.send_now()
