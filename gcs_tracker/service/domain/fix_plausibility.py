"""Is a fix physically plausible for its target? Distance and speed limits (no I/O).

Two checks, each refusing with its own reason:

* ``too_far``: the fix lies farther than ``max_distance_m`` from the reference point
  (the geodetic origin of the local frame, or the vehicle's home before there is one);
  a fix at lat 4.9e-324 (5,000 km off) never reaches the tracker;
* ``implausible_speed``: the great-circle distance from the target's last *accepted*
  fix is more than ``limit * dt + position_slack_m``, where ``dt`` is the GPS time
  between the two and ``limit`` the speed limit of the target's kind. The slack covers
  GPS noise between two close fixes; because the allowance grows with ``dt``, a target
  back after a long gap is judged by what it could have travelled meanwhile, and one
  refused fix never becomes the reference for the next.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from gcs_tracker.errors import ConfigError, FixRejectedError
from gcs_tracker.service.domain.fix_schema import RejectReason, TargetFix, TargetKind, quote

EARTH_RADIUS_M = 6_371_008.8  # mean radius (IUGG)


@dataclass(frozen=True)
class PlausibilityConfig:
    """Speed limits per declared kind (m/s), the noise allowance and the radius (m).

    ``max_speed_m_s`` applies to a target that declared no kind; ``max_distance_m``
    ``None`` turns the radius check off.
    """

    walk_max_speed_m_s: float = 8.0
    bike_max_speed_m_s: float = 25.0
    car_max_speed_m_s: float = 70.0
    max_speed_m_s: float = 70.0
    position_slack_m: float = 10.0
    max_distance_m: float | None = 5_000.0

    def __post_init__(self) -> None:
        for name in (
            "walk_max_speed_m_s",
            "bike_max_speed_m_s",
            "car_max_speed_m_s",
            "max_speed_m_s",
            "position_slack_m",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ConfigError(f"{name} must be finite and >= 0, got {value!r}")
        if self.max_distance_m is not None and not (
            math.isfinite(self.max_distance_m) and self.max_distance_m > 0.0
        ):
            raise ConfigError(f"max_distance_m must be > 0 or None, got {self.max_distance_m!r}")

    def speed_limit_m_s(self, kind: TargetKind | None) -> float:
        """The speed limit of a target of ``kind`` (``max_speed_m_s`` when undeclared)."""
        if kind is TargetKind.WALK:
            return self.walk_max_speed_m_s
        if kind is TargetKind.BIKE:
            return self.bike_max_speed_m_s
        if kind is TargetKind.CAR:
            return self.car_max_speed_m_s
        return self.max_speed_m_s


def distance_m(lat1_deg: float, lon1_deg: float, lat2_deg: float, lon2_deg: float) -> float:
    """Great-circle distance on the mean-radius sphere (haversine), metres.

    >>> round(distance_m(47.0, 8.0, 47.0 + 1e-3, 8.0), 1)  # 0.001 deg of latitude
    111.2
    """
    phi1, phi2 = math.radians(lat1_deg), math.radians(lat2_deg)
    dphi = phi2 - phi1
    dlam = math.radians(lon2_deg - lon1_deg)
    # hav(c) = hav(dphi) + cos(phi1) cos(phi2) hav(dlam)
    h = math.sin(dphi / 2.0) ** 2 + math.cos(phi1) * math.cos(phi2) * math.sin(dlam / 2.0) ** 2
    return 2.0 * EARTH_RADIUS_M * math.asin(min(1.0, math.sqrt(h)))


def check_distance(
    cfg: PlausibilityConfig, fix: TargetFix, reference: tuple[float, float] | None
) -> None:
    """Refuse (``too_far``) a fix beyond ``max_distance_m`` of ``reference`` (lat, lon)."""
    if cfg.max_distance_m is None or reference is None:
        return
    d_m = distance_m(reference[0], reference[1], fix.lat_deg, fix.lon_deg)
    if d_m > cfg.max_distance_m:
        raise FixRejectedError(
            RejectReason.TOO_FAR,
            f"fix of {quote(fix.target_id)} is {d_m:.0f} m from the reference point "
            f"(limit {cfg.max_distance_m:.0f} m)",
        )


def check_speed(
    cfg: PlausibilityConfig,
    fix: TargetFix,
    last_t_s: float,
    last_lat_deg: float,
    last_lon_deg: float,
    kind: TargetKind | None,
) -> None:
    """Refuse (``implausible_speed``) a fix farther from the last accepted one than
    ``limit * dt + position_slack_m`` (``fix.t_s > last_t_s`` is the caller's check)."""
    dt_s = fix.t_s - last_t_s
    limit = cfg.speed_limit_m_s(kind)
    d_m = distance_m(last_lat_deg, last_lon_deg, fix.lat_deg, fix.lon_deg)
    allowed_m = limit * dt_s + cfg.position_slack_m
    if d_m > allowed_m:
        raise FixRejectedError(
            RejectReason.IMPLAUSIBLE_SPEED,
            f"fix of {quote(fix.target_id)} is {d_m:.1f} m from its last accepted one "
            f"{dt_s:.2f} s earlier (limit {limit:g} m/s for kind {kind or 'undeclared'}: "
            f"{allowed_m:.1f} m)",
        )
