"""Truth log: one JSON object per line at a fixed simulated rate.

Fields (SI units, radians; attitude exactly as ATTITUDE reports it):

``t_s`` simulated seconds since boot; ``lat_deg``, ``lon_deg`` WGS84; ``alt_m`` altitude
above ground (= above home; the paper's z); ``alt_amsl_m``; ``north_m``, ``east_m``,
``down_m`` relative to home; ``vn_m_s``, ``ve_m_s``, ``vd_m_s``; ``roll_rad``,
``pitch_rad``, ``yaw_rad``; ``thrust`` actual normalised thrust 0..1 (0.5 hovers);
``mode`` PX4 label (e.g. ``OFFBOARD``); ``armed``; ``failsafe``; from the MAVLink endpoint
``setpoints_rx`` (SET_ATTITUDE_TARGETs received so far from trusted peers) and
``peers`` (live peers); with a gimbal (``gimbal_manager.py``) the camera's actual
attitude ``gimbal_q`` (w, x, y, z, earth frame: NED, yaw from north), ``gimbal_pitch_deg``
(from the horizon, -90 nadir), ``gimbal_yaw_deg`` (from the heading) and
``gimbal_primary`` (system, component in primary control, 0 0 for nobody); and, when the endpoint
runs on a wall clock, ``t_unix_s``: the shared scaled clock at that instant,
``anchor + speed * (unix_now - anchor)`` (Unix time at ``--speed 1``), the same clock
the gcs-tracker replayer and service use with the same ``--clock-anchor``.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any

from sim_vehicle.autopilot import Autopilot
from sim_vehicle.errors import ParamError
from sim_vehicle.geo import Home


def truth_record(ap: Autopilot, home: Home, t_unix_s: float | None = None) -> dict[str, Any]:
    """The log line for the autopilot's current state (``t_unix_s`` added if given)."""
    s = ap.state
    n, e, d = (float(v) for v in s.pos_ned_m[0])
    lat, lon, alt_amsl = home.to_geodetic(n, e, d)
    vn, ve, vd = (float(v) for v in s.vel_ned_m_s[0])
    record: dict[str, Any] = {
        "t_s": round(ap.t_s, 6),
        "lat_deg": lat,
        "lon_deg": lon,
        "alt_m": -d,
        "alt_amsl_m": alt_amsl,
        "north_m": n,
        "east_m": e,
        "down_m": d,
        "vn_m_s": vn,
        "ve_m_s": ve,
        "vd_m_s": vd,
        "roll_rad": float(s.roll_rad[0]),
        "pitch_rad": float(s.pitch_rad[0]),
        "yaw_rad": float(s.yaw_rad[0]),
        "thrust": float(s.thrust01[0]),
        "mode": ap.mode.label,
        "armed": ap.armed,
        "failsafe": ap.failsafe_active,
    }
    if t_unix_s is not None:
        record["t_unix_s"] = t_unix_s
    return record


class TruthLog:
    """Writes :func:`truth_record` lines every ``1 / rate_hz`` simulated seconds.

    Use as a context manager, or call :meth:`close`; the file is flushed about once per
    simulated second and on close.
    """

    def __init__(self, path: str | Path, home: Home, rate_hz: float = 10.0) -> None:
        if not (math.isfinite(rate_hz) and rate_hz > 0.0):
            raise ParamError(f"truth log rate must be > 0 Hz, got {rate_hz!r}")
        self.path = Path(path)
        self.home = home
        self.period_s = 1.0 / rate_hz
        self._next_t_s = 0.0
        self._next_flush_t_s = 1.0
        self.lines = 0
        self._file: IO[str] | None = self.path.open("w", encoding="utf-8")

    def maybe_write(
        self,
        ap: Autopilot,
        clock: Callable[[], float] | None = None,
        extra: dict[str, Any] | None = None,
    ) -> None:
        """Write a line if one is due at the autopilot's current time.

        ``clock`` returns the shared scaled Unix time (logged as ``t_unix_s``); ``extra``
        fields are added (the endpoint's ``setpoints_rx``, ``peers``).
        """
        if self._file is None or ap.t_s + 1e-9 < self._next_t_s:
            return
        record = truth_record(ap, self.home, None if clock is None else clock())
        if extra:
            record.update(extra)
        self._file.write(json.dumps(record, separators=(",", ":")) + "\n")
        self.lines += 1
        # Next due time on the fixed grid, skipping any missed slots.
        k = math.floor((ap.t_s + 1e-9) / self.period_s) + 1
        self._next_t_s = k * self.period_s
        if ap.t_s >= self._next_flush_t_s:
            self._file.flush()
            self._next_flush_t_s = ap.t_s + 1.0

    def close(self) -> None:
        if self._file is not None:
            self._file.flush()
            self._file.close()
            self._file = None

    def __enter__(self) -> TruthLog:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
