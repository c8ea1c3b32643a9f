"""Identity and timing of the MAVSDK link (periods in vehicle seconds, see ``link.py``).

By default the tracker is the companion 1:191, as with the pymavlink link; ``gcs_failsafe``
is what the operator declared about ArduCopter's GCS failsafe (``domain/gcs_failsafe.py``;
by default it must cover the tracker, or the vehicle is not flown).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from gcs_tracker.errors import ConfigError
from gcs_tracker.service.domain.gcs_failsafe import CHECKED, GcsFailsafePolicy
from gcs_tracker.service.ports import TAKEOFF_TOLERANCE_FRAC, TAKEOFF_TOLERANCE_M


@dataclass(frozen=True)
class MavsdkLinkConfig:
    """Timing in vehicle seconds, divided by ``speed`` for a faster-than-real-time vehicle."""

    speed: float = 1.0
    prestream_s: float = 1.0
    source_system: int = 1
    source_component: int = 191  # MAV_COMP_ID_ONBOARD_COMPUTER
    takeoff_tolerance_m: float = TAKEOFF_TOLERANCE_M
    takeoff_tolerance_frac: float = TAKEOFF_TOLERANCE_FRAC
    close_grace_s: float = 5.0  # wall s: requests still running at close end as they would
    close_drain_s: float = 5.0  # wall s: removing the connection, then what it makes fail
    gcs_failsafe: GcsFailsafePolicy = CHECKED  # ArduCopter: gcs_failsafe.py

    def __post_init__(self) -> None:
        if not (math.isfinite(self.speed) and self.speed > 0.0):
            raise ConfigError(f"link speed must be finite and > 0, got {self.speed!r}")
        if not (math.isfinite(self.prestream_s) and self.prestream_s > 0.0):
            raise ConfigError("MavsdkLinkConfig.prestream_s must be finite and > 0")
        for name in ("close_grace_s", "close_drain_s"):
            if not (math.isfinite(value := getattr(self, name)) and value >= 0.0):
                raise ConfigError(f"MavsdkLinkConfig.{name} must be finite and >= 0")
        if not (1 <= self.source_system <= 255 and 1 <= self.source_component <= 255):
            raise ConfigError("MAVLink source system and component must be 1..255")
