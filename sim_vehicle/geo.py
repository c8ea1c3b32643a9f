"""Home position and the NED -> geodetic conversion of the simulated vehicle.

The simulated world is flat at the home altitude: altitude above ground is ``-down``
and the AMSL altitude is ``home.alt_amsl_m - down`` (the WGS84 ellipsoid/geoid
difference is ignored). Latitude and longitude come from pymap3d's exact NED ->
geodetic transform around home.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import pymap3d

from sim_vehicle.errors import ParamError


@dataclass(frozen=True)
class Home:
    """Home (take-off point, NED origin): WGS84 degrees and metres above mean sea level."""

    lat_deg: float = 47.397742  # PX4 SITL's default home (Zurich)
    lon_deg: float = 8.545594
    alt_amsl_m: float = 488.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.lat_deg) and -90.0 < self.lat_deg < 90.0):
            raise ParamError(f"home latitude must be in (-90, 90) deg, got {self.lat_deg!r}")
        if not (math.isfinite(self.lon_deg) and -180.0 <= self.lon_deg <= 180.0):
            raise ParamError(f"home longitude must be in [-180, 180] deg, got {self.lon_deg!r}")
        if not (math.isfinite(self.alt_amsl_m) and -500.0 <= self.alt_amsl_m <= 9000.0):
            raise ParamError(f"home altitude must be in [-500, 9000] m, got {self.alt_amsl_m!r}")

    @classmethod
    def parse(cls, text: str) -> Home:
        """``"LAT,LON,ALT"`` (degrees, degrees, metres AMSL)."""
        parts = text.split(",")
        if len(parts) != 3:
            raise ParamError(f"--home wants LAT,LON,ALT, got {text!r}")
        try:
            lat, lon, alt = (float(p) for p in parts)
        except ValueError as exc:
            raise ParamError(f"--home wants three numbers LAT,LON,ALT, got {text!r}") from exc
        return cls(lat, lon, alt)

    def to_geodetic(
        self, north_m: float, east_m: float, down_m: float
    ) -> tuple[float, float, float]:
        """(lat_deg, lon_deg, alt_amsl_m) of a NED point relative to home."""
        lat, lon, _ = pymap3d.ned2geodetic(north_m, east_m, 0.0, self.lat_deg, self.lon_deg, 0.0)
        return float(lat), float(lon), self.alt_amsl_m - down_m

    def to_north_east(self, lat_deg: float, lon_deg: float) -> tuple[float, float]:
        """(north_m, east_m) of a WGS84 point on the home plane (inverse of ``to_geodetic``)."""
        n, e, _ = pymap3d.geodetic2ned(lat_deg, lon_deg, 0.0, self.lat_deg, self.lon_deg, 0.0)
        return float(n), float(e)
