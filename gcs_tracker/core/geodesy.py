"""WGS84 <-> local tangent plane (east, north, up) around a fixed origin.

The paper assumes a flat earth in a local tangent plane: x east, y north, z up.
The conversion is delegated to pymap3d (pure-Python, well kept); this module only
fixes the frame and the units so the rest of the code never touches degrees.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import pymap3d

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class GeoOrigin:
    """Origin of the local east/north/up plane (WGS84, ellipsoidal height)."""

    lat_deg: float
    lon_deg: float
    alt_m: float = 0.0

    def __post_init__(self) -> None:
        if not (np.isfinite(self.lat_deg) and -90.0 <= self.lat_deg <= 90.0):
            raise ValueError(f"origin latitude {self.lat_deg!r} is not in [-90, 90] deg")
        if not (np.isfinite(self.lon_deg) and -180.0 <= self.lon_deg <= 180.0):
            raise ValueError(f"origin longitude {self.lon_deg!r} is not in [-180, 180] deg")
        if not np.isfinite(self.alt_m):
            raise ValueError(f"origin altitude {self.alt_m!r} is not finite")


def geodetic_to_enu(
    origin: GeoOrigin,
    lat_deg: npt.ArrayLike,
    lon_deg: npt.ArrayLike,
    alt_m: npt.ArrayLike = 0.0,
) -> FloatArray:
    """Convert WGS84 points to east/north/up metres around ``origin``.

    Returns an array of shape ``(..., 3)`` (east, north, up).
    """
    e, n, u = pymap3d.geodetic2enu(
        np.asarray(lat_deg, dtype=np.float64),
        np.asarray(lon_deg, dtype=np.float64),
        np.asarray(alt_m, dtype=np.float64),
        origin.lat_deg,
        origin.lon_deg,
        origin.alt_m,
    )
    return np.stack(np.broadcast_arrays(e, n, u), axis=-1).astype(np.float64)


def enu_to_geodetic(origin: GeoOrigin, enu_m: npt.ArrayLike) -> FloatArray:
    """Convert east/north/up metres around ``origin`` to (lat_deg, lon_deg, alt_m)."""
    enu = np.asarray(enu_m, dtype=np.float64)
    if enu.shape[-1] != 3:
        raise ValueError(f"enu_m must end in a dimension of 3, got shape {enu.shape}")
    lat, lon, alt = pymap3d.enu2geodetic(
        enu[..., 0], enu[..., 1], enu[..., 2], origin.lat_deg, origin.lon_deg, origin.alt_m
    )
    return np.stack(np.broadcast_arrays(lat, lon, alt), axis=-1).astype(np.float64)
