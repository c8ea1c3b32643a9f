"""The limits a live session is held to, as every study is: the time at a tilt of 40 deg or
more and the peak altitude against the ceiling.

The limits themselves are the hard-case study's (:data:`gcs_tracker.sim.hard_report.STEEP_MAX_S`
and :data:`~gcs_tracker.sim.hard_report.CEILING_MARGIN_M`); ``gcs-tracker score`` and the demo
check a session's ``tilt_over_40_s`` and ``peak_altitude_m`` against them and print the
result (:func:`limit_lines`).
"""

from __future__ import annotations

import math
from typing import Any

from gcs_tracker.errors import InputError


def configured_values() -> dict[str, object]:
    """The default configuration's values by dotted key (empty if it does not load)."""
    from gcs_tracker.config.settings import configured_values as values

    return values()


def configured_z_max_m() -> float | None:
    """The default configuration's ``altitude.z_max_m`` (None if it does not load)."""
    value = configured_values().get("altitude.z_max_m")
    return float(value) if isinstance(value, int | float) else None


def limit_checks(metrics: dict[str, Any], z_max_m: float) -> dict[str, Any]:
    """The session against the limits every study is held to
    (:data:`gcs_tracker.sim.hard_report.STEEP_MAX_S` and ``CEILING_MARGIN_M``).

    Parameters
    ----------
    metrics : dict
        Holds ``tilt_over_40_s`` and ``peak_altitude_m``.
    z_max_m : float
        The ceiling the tracker flew with.

    Returns
    -------
    dict
        ``z_max_m``, ``peak_over_z_max_m`` (peak minus ceiling, negative below it) and
        ``limits``: ``tilt_over_40_max_s``, ``tilt_over_40_ok``, ``peak_max_m`` (z_max +
        the margin) and ``peak_ok``.

    Raises
    ------
    InputError
        If ``z_max_m`` is not a positive finite number.
    """
    from gcs_tracker.sim.hard_report import CEILING_MARGIN_M, STEEP_MAX_S

    if not (math.isfinite(z_max_m) and z_max_m > 0):
        raise InputError(f"z_max_m must be a positive number of metres, got {z_max_m!r}")
    peak_m, steep_s = float(metrics["peak_altitude_m"]), float(metrics["tilt_over_40_s"])
    peak_max_m = z_max_m + CEILING_MARGIN_M
    return {
        "z_max_m": float(z_max_m),
        "peak_over_z_max_m": peak_m - z_max_m,
        "limits": {
            "tilt_over_40_max_s": STEEP_MAX_S,
            "tilt_over_40_ok": steep_s <= STEEP_MAX_S,
            "peak_max_m": peak_max_m,
            "peak_ok": peak_m <= peak_max_m,
        },
    }


def limit_lines(m: dict[str, Any]) -> list[str]:
    """The lines of :func:`gcs_tracker.tools.score.format_metrics` for the tilt time and the
    peak (the peak only with a ceiling: ``limits`` in ``m``)."""
    steep = f"tilt >= 40 deg    {m['tilt_over_40_s']:.2f} s"
    lim = m.get("limits")
    if not isinstance(lim, dict):
        return [steep]
    ok = "within" if lim["tilt_over_40_ok"] else "OVER"
    steep += f" ({ok} the {lim['tilt_over_40_max_s']:g} s limit)"
    margin_m = lim["peak_max_m"] - m["z_max_m"]
    ok = "within" if lim["peak_ok"] else "ABOVE"
    peak = (
        f"peak altitude     {m['peak_altitude_m']:.1f} m, z_max {m['z_max_m']:g} m "
        f"({m['peak_over_z_max_m']:+.1f} m: {ok} z_max + {margin_m:g} m)"
    )
    return [steep, peak]
