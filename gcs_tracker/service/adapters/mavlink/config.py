"""Identity and timing of the MAVLink link (periods in vehicle seconds, see ``link.py``).

Identity: by default the tracker is a companion of the vehicle (system id 1, component
MAV_COMP_ID_ONBOARD_COMPUTER = 191, HEARTBEAT MAV_TYPE_ONBOARD_CONTROLLER with
MAV_AUTOPILOT_INVALID), never QGroundControl's 255:190, so that COMMAND_ACKs addressed
to a ground station on the same link are not taken for ours. ``signing_key`` (32 bytes)
turns on MAVLink 2 signing (``signing.py``). ``gcs_failsafe``: what the operator declared
about ArduCopter's GCS failsafe (``domain/gcs_failsafe.py``; by default it must cover the
tracker, or the vehicle is not flown).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

from pymavlink.dialects.v20 import common as mavlink2

from gcs_tracker.errors import ConfigError
from gcs_tracker.service.domain.gcs_failsafe import CHECKED, GcsFailsafePolicy
from gcs_tracker.service.ports import TAKEOFF_TOLERANCE_FRAC, TAKEOFF_TOLERANCE_M


@dataclass(frozen=True)
class MavlinkLinkConfig:
    """Identity and timing of the link (periods in vehicle seconds, see module doc)."""

    source_system: int = 1
    source_component: int = mavlink2.MAV_COMP_ID_ONBOARD_COMPUTER
    companion_type: Literal["gcs", "onboard"] = "onboard"
    signing_key: bytes | None = field(default=None, repr=False)  # never in a repr or log
    signing_link_id: int = 0
    speed: float = 1.0
    heartbeat_period_s: float = 1.0
    setpoint_period_s: float = 0.05
    setpoint_hold_s: float = 0.5
    prestream_s: float = 1.0
    command_attempt_s: float = 1.0
    takeoff_tolerance_m: float = TAKEOFF_TOLERANCE_M
    takeoff_tolerance_frac: float = TAKEOFF_TOLERANCE_FRAC
    gcs_failsafe: GcsFailsafePolicy = CHECKED

    def __post_init__(self) -> None:
        if not (1 <= self.source_system <= 255 and 0 <= self.source_component <= 255):
            raise ConfigError("MAVLink source system must be 1..255, component 0..255")
        if self.signing_key is not None and len(self.signing_key) != 32:
            raise ConfigError(f"MAVLink signing key must be 32 bytes, got {len(self.signing_key)}")
        if not 0 <= self.signing_link_id <= 255:
            raise ConfigError("MAVLink signing link id must be 0..255")
        if not (math.isfinite(self.speed) and self.speed > 0.0):
            raise ConfigError(f"link speed must be finite and > 0, got {self.speed!r}")
        for name, value in (
            ("heartbeat_period_s", self.heartbeat_period_s),
            ("setpoint_period_s", self.setpoint_period_s),
            ("setpoint_hold_s", self.setpoint_hold_s),
            ("prestream_s", self.prestream_s),
            ("command_attempt_s", self.command_attempt_s),
        ):
            if not (math.isfinite(value) and value > 0.0):
                raise ConfigError(f"MavlinkLinkConfig.{name} must be finite and > 0")

    def wall_s(self, vehicle_s: float) -> float:
        """A vehicle-time interval in wall-clock seconds."""
        return vehicle_s / self.speed
