"""The companion's own HEARTBEAT, and small texts the link's messages use."""

from __future__ import annotations

import asyncio
from collections.abc import Callable
from typing import Any

from pymavlink.dialects.v20 import common as mavlink2

from gcs_tracker.service.ports import VehicleTelemetry


async def heartbeat_loop(
    mav: Any, send: Callable[[Any], bool], count: Callable[..., None],
    companion_type: str, period_wall_s: float,
) -> None:  # fmt: skip
    """The companion HEARTBEAT (GCS or onboard controller) every ``period_wall_s``."""
    kind = (
        mavlink2.MAV_TYPE_GCS if companion_type == "gcs" else mavlink2.MAV_TYPE_ONBOARD_CONTROLLER
    )
    while True:
        msg = mav.heartbeat_encode(
            kind, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, mavlink2.MAV_STATE_ACTIVE
        )
        if send(msg):
            count(heartbeats_sent=1)
        await asyncio.sleep(period_wall_s)


def height_text(snap: VehicleTelemetry | None) -> str:
    """The height above home for a message (``unknown`` before any telemetry)."""
    return "unknown" if snap is None else f"{snap.height_m:.1f} m"
