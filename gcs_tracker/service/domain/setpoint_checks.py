"""What every vehicle link refuses before it sends: attitude setpoints and take-off heights.

The adapters (``adapters.mavlink``, ``adapters.mavsdk``, ``adapters.fake``) call these
first, so a bad value is refused the same way whichever link carries it;
``service.ports`` re-exports them beside the port they belong to.
"""

from __future__ import annotations

import math

from gcs_tracker.errors import InputError

# takeoff() returns once the height is within max(0.5 m, 5 % of the target) of it
TAKEOFF_TOLERANCE_M = 0.5
TAKEOFF_TOLERANCE_FRAC = 0.05


def check_attitude_setpoint(roll_rad: float, pitch_rad: float, thrust01: float) -> None:
    """What every adapter's ``send_attitude`` refuses before anything is sent.

    Raises
    ------
    InputError
        Unless all three are finite, ``|roll_rad|, |pitch_rad| < pi/2`` and
        ``0 <= thrust01 <= 1``.
    """
    if not all(math.isfinite(v) for v in (roll_rad, pitch_rad, thrust01)) or not (
        abs(roll_rad) < 0.5 * math.pi and abs(pitch_rad) < 0.5 * math.pi and 0 <= thrust01 <= 1
    ):
        raise InputError(
            f"attitude setpoint out of range: roll {roll_rad!r} rad, pitch {pitch_rad!r} "
            f"rad (|.| < pi/2), thrust {thrust01!r} (0..1)"
        )


def takeoff_tolerance_m(
    alt_m: float,
    tolerance_m: float = TAKEOFF_TOLERANCE_M,
    tolerance_frac: float = TAKEOFF_TOLERANCE_FRAC,
) -> float:
    """How far below ``alt_m`` a take-off counts as done: ``max(tolerance_m, frac * alt_m)``."""
    return max(tolerance_m, tolerance_frac * alt_m)


def check_takeoff_altitude(alt_m: float) -> None:
    """What every adapter's ``takeoff`` refuses: ``InputError`` unless finite and > 0 m."""
    if not (math.isfinite(alt_m) and alt_m > 0.0):
        raise InputError(f"takeoff altitude must be finite and > 0 m, got {alt_m!r}")
