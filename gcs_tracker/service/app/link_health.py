"""Link health: the measured round trip, the telemetry's age, and the delays the core flies.

The telemetry task records, per snapshot, when it arrived (``time.monotonic``, wall s) and
the link's round-trip time (:meth:`ports.VehicleLink.round_trip_s`, TIMESYNC on the
pymavlink backend, None on backends that cannot measure it). The one-way delay is taken
as half the round trip (a symmetric link). At a control step the observation's age is
the time since the snapshot arrived plus the one-way delay, and a command sent now acts
after the one-way delay: :func:`step_delays` gives both in scaled seconds, which the
core predicts its state over (:mod:`gcs_tracker.core.delay_compensation`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any


@dataclass
class LinkHealth:
    """What the telemetry task measured (wall seconds, ``time.monotonic``)."""

    rtt_s: float | None = None
    telemetry_rx_t: float | None = None  # arrival of the newest snapshot
    degraded: str | None = None  # why the link was found beyond its limits

    @property
    def one_way_s(self) -> float | None:
        return None if self.rtt_s is None else 0.5 * self.rtt_s

    def telemetry_age_s(self, now_t: float) -> float | None:
        """Age of the newest snapshot: since its arrival, plus the one-way delay if known."""
        if self.telemetry_rx_t is None:
            return None
        return max(0.0, now_t - self.telemetry_rx_t) + (self.one_way_s or 0.0)


def step_delays(health: LinkHealth, now_t: float, speed: float) -> tuple[float, float]:
    """(observation age, command delay) in scaled seconds for a step at ``now_t``."""
    age = health.telemetry_age_s(now_t)
    one_way = health.one_way_s or 0.0
    return (0.0 if age is None else age * speed), one_way * speed


def degraded_reason(
    health: LinkHealth, now_t: float, speed: float, max_delay_s: float, max_age_s: float
) -> str | None:
    """Why the link is beyond its limits (scaled seconds), or None while it is within them."""
    one_way = health.one_way_s
    if one_way is not None and one_way * speed > max_delay_s:
        return f"one-way delay {one_way * speed * 1e3:.0f} ms > limit {max_delay_s * 1e3:.0f} ms"
    age = health.telemetry_age_s(now_t)
    if age is not None and age * speed > max_age_s:
        return f"telemetry age {age * speed * 1e3:.0f} ms > limit {max_age_s * 1e3:.0f} ms"
    return None


def _ms(value_s: float | None) -> float | None:
    return None if value_s is None else round(value_s * 1e3, 1)


def link_status(health: LinkHealth, now_t: float) -> dict[str, Any]:
    """The status document's ``link`` section (ms; null where unmeasured)."""
    return {
        "rtt_ms": _ms(health.rtt_s),
        "one_way_delay_ms": _ms(health.one_way_s),
        "telemetry_age_ms": _ms(health.telemetry_age_s(now_t)),
        "degraded": health.degraded,
    }
