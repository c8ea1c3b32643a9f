"""Recorded GPS tracks: readers (GPX, Garmin FIT, barefoot JSON, CSV/JSON), ``Trace``
and the catalogue of the shared real traces.

A reader turns a file into raw tracks (time, latitude, longitude); :func:`make_traces`
projects them onto the local plane (origin = the first fix,
:mod:`gcs_tracker.core.geodesy`), cleans them (:mod:`gcs_tracker.sim.trace_cleaning`),
resamples to a uniform grid and derives speed, course and accelerations. Every way a
file can be unreadable ends in :class:`gcs_tracker.errors.TraceError`.

The shared traces live outside the repository, at ``<repo>/../shared/data/traces``
or wherever the environment variable ``GCS_TRACKER_TRACES`` points.
"""

from __future__ import annotations

import csv
import json
import os
import re
from collections.abc import Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from gcs_tracker.core.geodesy import GeoOrigin, geodetic_to_enu
from gcs_tracker.errors import TraceError
from gcs_tracker.sim.trace_cleaning import (
    KINDS,
    CleaningOptions,
    CleaningReport,
    clean_fixes,
    kinematics,
    resample,
)

FloatArray = npt.NDArray[np.float64]

TRACES_ENV = "GCS_TRACKER_TRACES"
_SEMICIRCLE_DEG = 180.0 / 2.0**31  # FIT positions are int32 semicircles


@dataclass(frozen=True)
class RawTrack:
    """One track as read from a file: ``t_s`` seconds since ``epoch_s`` (UNIX time of
    the file's first fix), WGS84 degrees, optional altitude; all shape (n,)."""

    name: str
    epoch_s: float
    t_s: FloatArray
    lat_deg: FloatArray
    lon_deg: FloatArray
    alt_m: FloatArray


@dataclass(frozen=True)
class Trace:
    """A cleaned track on a uniform time grid in the local plane.

    Attributes
    ----------
    kind : str
        "walk", "bike" or "car".
    source : str
        File name (and track/window) it came from, or "synthetic:<kind>:<seed>".
    t_s : ndarray, shape (n,)
        Uniform grid, seconds since the file's first fix.
    pos_m : ndarray, shape (n, 2)
        East/north metres around ``origin``.
    speed_m_s, cog_rad, a_lon_m_s2, a_lat_m_s2 : ndarray, shape (n,)
        Finite-difference kinematics (course 0 = north, clockwise).
    flags : ndarray of uint8, shape (n,)
        ``trace_cleaning.FLAG_*`` bits per sample.
    report : CleaningReport or None
        What cleaning did to the file's track (None for synthetic tracks).
    origin : GeoOrigin or None
        The local plane's origin (the file's first fix).
    """

    kind: str
    source: str
    t_s: FloatArray
    pos_m: FloatArray
    speed_m_s: FloatArray
    cog_rad: FloatArray
    a_lon_m_s2: FloatArray
    a_lat_m_s2: FloatArray
    flags: npt.NDArray[np.uint8]
    report: CleaningReport | None = None
    origin: GeoOrigin | None = None

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise TraceError(f"unknown target kind {self.kind!r}; expected one of {KINDS}")
        n = self.t_s.shape[0]
        if self.pos_m.shape != (n, 2) or any(
            getattr(self, f).shape != (n,)
            for f in ("speed_m_s", "cog_rad", "a_lon_m_s2", "a_lat_m_s2", "flags")
        ):
            raise TraceError("Trace arrays disagree in length")

    @property
    def dt_s(self) -> float:
        return float(self.t_s[1] - self.t_s[0])

    @property
    def duration_s(self) -> float:
        return float(self.t_s[-1] - self.t_s[0])

    def window(self, t0_s: float, t1_s: float) -> Trace:
        """The samples with ``t0_s <= t_s <= t1_s`` (same origin and times)."""
        m = (self.t_s >= t0_s - 1e-9) & (self.t_s <= t1_s + 1e-9)
        if np.count_nonzero(m) < 2:
            raise TraceError(f"window {t0_s}-{t1_s} s holds fewer than two samples")
        return Trace(
            kind=self.kind,
            source=f"{self.source}[{t0_s:g}-{t1_s:g}s]",
            t_s=self.t_s[m],
            pos_m=self.pos_m[m],
            speed_m_s=self.speed_m_s[m],
            cog_rad=self.cog_rad[m],
            a_lon_m_s2=self.a_lon_m_s2[m],
            a_lat_m_s2=self.a_lat_m_s2[m],
            flags=self.flags[m],
            report=self.report,
            origin=self.origin,
        )


def trace_from_positions(
    kind: str,
    source: str,
    t_s: FloatArray,
    pos_m: FloatArray,
    flags: npt.NDArray[np.uint8] | None = None,
    report: CleaningReport | None = None,
    origin: GeoOrigin | None = None,
) -> Trace:
    """Build a :class:`Trace` from uniformly sampled positions (derives the kinematics)."""
    dt = float(t_s[1] - t_s[0])
    kin = kinematics(pos_m, dt)
    return Trace(
        kind=kind,
        source=source,
        t_s=t_s,
        pos_m=pos_m,
        speed_m_s=kin.speed_m_s,
        cog_rad=kin.cog_rad,
        a_lon_m_s2=kin.a_lon_m_s2,
        a_lat_m_s2=kin.a_lat_m_s2,
        flags=np.zeros(t_s.shape, dtype=np.uint8) if flags is None else flags,
        report=report,
        origin=origin,
    )


# ----------------------------------------------------------------------------- readers


def _raw(
    name: str,
    times: Sequence[float],
    lat: Sequence[float],
    lon: Sequence[float],
    alt: Sequence[float] | None = None,
) -> RawTrack:
    t = np.asarray(times, dtype=np.float64)
    if t.size == 0:
        raise TraceError(f"{name}: no time-stamped position fixes")
    la = np.asarray(lat, dtype=np.float64)
    lo = np.asarray(lon, dtype=np.float64)
    al = np.zeros_like(t) if alt is None else np.asarray(alt, dtype=np.float64)
    ok = np.isfinite(t) & np.isfinite(la) & np.isfinite(lo)
    ok &= (np.abs(la) <= 90.0) & (np.abs(lo) <= 180.0)
    if not np.any(ok):
        raise TraceError(f"{name}: no fix with a finite, valid latitude/longitude")
    t, la, lo, al = t[ok], la[ok], lo[ok], al[ok]
    epoch = float(t[0])
    return RawTrack(name, epoch, t - epoch, la, lo, np.nan_to_num(al))


def read_gpx(path: Path) -> list[RawTrack]:
    """Each ``<trk>`` of a GPX file (its segments concatenated) as one raw track."""
    import gpxpy
    import gpxpy.gpx

    try:
        with path.open(encoding="utf-8", errors="replace") as fh:
            gpx = gpxpy.parse(fh)
    except (gpxpy.gpx.GPXException, ValueError, OSError) as exc:  # GPXXMLSyntaxException too
        raise TraceError(f"{path.name}: not a readable GPX file ({exc})") from exc
    tracks = []
    for k, trk in enumerate(gpx.tracks):
        pts = [p for seg in trk.segments for p in seg.points if p.time is not None]
        if not pts:
            continue
        tracks.append(
            _raw(
                f"{path.name}#trk{k}",
                [p.time.timestamp() for p in pts if p.time is not None],
                [p.latitude for p in pts],
                [p.longitude for p in pts],
                [np.nan if p.elevation is None else p.elevation for p in pts],
            )
        )
    if not tracks:
        raise TraceError(f"{path.name}: GPX file holds no time-stamped track points")
    return tracks


def read_fit(path: Path) -> list[RawTrack]:
    """The ``record`` messages of a Garmin FIT file with a position (semicircles)."""
    import fitdecode

    times: list[float] = []
    lat: list[float] = []
    lon: list[float] = []
    alt: list[float] = []
    try:
        with fitdecode.FitReader(str(path), check_crc=fitdecode.CrcCheck.DISABLED) as fr:
            for frame in fr:
                if not (isinstance(frame, fitdecode.FitDataMessage) and frame.name == "record"):
                    continue
                vals = {f.name: f.value for f in frame.fields}
                la, lo, ts = (
                    vals.get("position_lat"),
                    vals.get("position_long"),
                    vals.get("timestamp"),
                )
                if la is None or lo is None or not isinstance(ts, datetime):
                    continue
                a = vals.get("enhanced_altitude", vals.get("altitude"))
                times.append(ts.timestamp())
                lat.append(float(la) * _SEMICIRCLE_DEG)
                lon.append(float(lo) * _SEMICIRCLE_DEG)
                alt.append(float(a) if isinstance(a, int | float) else np.nan)
    except (fitdecode.FitError, OSError, ValueError, TypeError, KeyError) as exc:
        raise TraceError(f"{path.name}: not a readable FIT file ({exc})") from exc
    if not times:
        raise TraceError(f"{path.name}: FIT file holds no record with a position")
    return [_raw(path.name, times, lat, lon, alt)]


_WKT_POINT = re.compile(
    r"^\s*POINT\s*\(\s*([-+0-9.eE]+)\s+([-+0-9.eE]+)(?:\s+([-+0-9.eE]+))?\s*\)\s*$"
)


def _parse_time(value: Any, name: str) -> float:
    """ISO-8601 / 'YYYY-mm-dd HH:MM:SS+zzzz' strings (UTC if naive) or numbers -> UNIX s."""
    if isinstance(value, int | float):
        return float(value)
    if not isinstance(value, str):
        raise TraceError(f"{name}: time {value!r} is neither a number nor a string")
    text = value.strip().replace("Z", "+00:00")
    try:
        ts = datetime.fromisoformat(text)
    except ValueError:
        try:
            ts = datetime.strptime(text, "%Y-%m-%d %H:%M:%S%z")
        except ValueError as exc:
            raise TraceError(f"{name}: unreadable time {value!r}") from exc
    if ts.tzinfo is None:
        ts = ts.replace(tzinfo=UTC)
    return ts.timestamp()


def _records_to_track(name: str, records: Sequence[dict[str, Any]]) -> RawTrack:
    """Rows of the simple form (t_s or time, lat_deg, lon_deg[, alt_m]) or barefoot
    rows (WKT ``point`` "POINT(lon lat)" and ``time``)."""
    times: list[float] = []
    lat: list[float] = []
    lon: list[float] = []
    alt: list[float] = []
    for k, rec in enumerate(records):
        if not isinstance(rec, dict):
            raise TraceError(f"{name}: row {k} is not an object")
        try:
            if "point" in rec:
                m = _WKT_POINT.match(str(rec["point"]))
                if m is None:
                    raise TraceError(f"{name}: row {k}: unreadable WKT point {rec['point']!r}")
                lo_, la_ = float(m.group(1)), float(m.group(2))
                al_ = float(m.group(3)) if m.group(3) else np.nan
            else:
                la_, lo_ = float(rec["lat_deg"]), float(rec["lon_deg"])
                al_ = float(rec["alt_m"]) if rec.get("alt_m") not in (None, "") else np.nan
            t_raw = rec["t_s"] if rec.get("t_s") not in (None, "") else rec["time"]
        except KeyError as exc:
            raise TraceError(f"{name}: row {k} lacks the field {exc.args[0]!r}") from exc
        except (TypeError, ValueError) as exc:
            raise TraceError(f"{name}: row {k}: {exc}") from exc
        times.append(_parse_time(t_raw, name))
        lat.append(la_)
        lon.append(lo_)
        alt.append(al_)
    return _raw(name, times, lat, lon, alt)


def read_json(path: Path) -> list[RawTrack]:
    """A JSON list of rows (barefoot WKT form or the simple form)."""
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise TraceError(f"{path.name}: not a readable JSON file ({exc})") from exc
    if not isinstance(data, list):
        raise TraceError(f"{path.name}: expected a JSON list of fixes, got {type(data).__name__}")
    return [_records_to_track(path.name, data)]


def read_csv(path: Path) -> list[RawTrack]:
    """A CSV with a header: ``t_s`` or ``time`` (ISO), ``lat_deg``, ``lon_deg``[, ``alt_m``]."""
    try:
        with path.open(newline="", encoding="utf-8") as fh:
            rows = list(csv.DictReader(fh))
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise TraceError(f"{path.name}: not a readable CSV file ({exc})") from exc
    return [_records_to_track(path.name, rows)]


_READERS = {".gpx": read_gpx, ".fit": read_fit, ".json": read_json, ".csv": read_csv}


def read_raw(path: str | os.PathLike[str]) -> list[RawTrack]:
    """Read any supported file (by suffix) into raw tracks; TraceError if unreadable."""
    p = Path(path)
    reader = _READERS.get(p.suffix.lower())
    if reader is None:
        raise TraceError(f"{p.name}: unsupported trace format {p.suffix!r} (gpx, fit, json, csv)")
    if not p.is_file():
        raise TraceError(f"{p}: no such trace file")
    if p.stat().st_size == 0:
        raise TraceError(f"{p.name}: the file is empty")
    return reader(p)


def make_traces(
    raw_tracks: Sequence[RawTrack],
    kind: str,
    dt_s: float = 1.0,
    options: CleaningOptions | None = None,
    min_duration_s: float = 30.0,
) -> list[Trace]:
    """Project, clean and resample raw tracks; one Trace per clean segment.

    The local origin is the first fix of the first track (so all tracks of one file
    share a plane). Segments shorter than ``min_duration_s`` are dropped.
    """
    if not raw_tracks:
        raise TraceError("no raw tracks given")
    opts = CleaningOptions.for_kind(kind) if options is None else options
    first = raw_tracks[0]
    origin = GeoOrigin(float(first.lat_deg[0]), float(first.lon_deg[0]), 0.0)
    out: list[Trace] = []
    for raw in raw_tracks:
        enu = geodetic_to_enu(origin, raw.lat_deg, raw.lon_deg, 0.0)
        t_file = raw.t_s + (raw.epoch_s - first.epoch_s)
        segments, report = clean_fixes(t_file, enu[:, :2], opts)
        for k, seg in enumerate(segments):
            if seg.t_s[-1] - seg.t_s[0] < min_duration_s:
                continue
            t, pos, flags = resample(seg, dt_s)
            name = raw.name if len(segments) == 1 else f"{raw.name}#seg{k}"
            out.append(trace_from_positions(kind, name, t, pos, flags, report, origin))
    if not out:
        raise TraceError(
            f"{raw_tracks[0].name}: no segment of at least {min_duration_s:g} s after cleaning"
        )
    return out


def read_traces(
    path: str | os.PathLike[str], kind: str, dt_s: float = 1.0, min_duration_s: float = 30.0
) -> list[Trace]:
    """Read, clean and resample a trace file: one Trace per track segment."""
    return make_traces(read_raw(path), kind, dt_s=dt_s, min_duration_s=min_duration_s)


# --------------------------------------------------------------------------- catalogue


@dataclass(frozen=True)
class CatalogueEntry:
    """One shared trace file (MANIFEST.md): kind, path, good windows, manifest speeds."""

    kind: str
    path: str  # relative to the traces directory
    windows_s: tuple[tuple[float, float], ...] | None  # seconds from the first fix; None = whole
    median_speed_m_s: float
    p95_speed_m_s: float


CATALOGUE: tuple[CatalogueEntry, ...] = (
    CatalogueEntry("walk", "python-fitparse/developer-types-sample.fit", None, 2.00, 2.50),
    CatalogueEntry("walk", "deephaven-examples/ThursMorn.fit", None, 1.65, 2.49),
    CatalogueEntry("walk", "gpsbabel/vitovtt-sample.gpx", None, 1.71, 2.79),
    CatalogueEntry("walk", "tracklib/DC_polar_pos.gpx", None, 1.39, 1.57),  # each <trk>
    CatalogueEntry(
        "bike",
        "python-fitparse/2019-02-17-062644-ELEMNT-297E-195-0.fit",
        ((7200.0, 10800.0),),
        6.35,
        8.54,
    ),
    CatalogueEntry(
        "bike", "python-fitparse/Edge810-Vector-2013-08-16-15-35-10.fit", None, 8.92, 13.30
    ),
    CatalogueEntry("bike", "tormoder-fit/garmin.fit", None, 7.83, 12.19),
    CatalogueEntry("bike", "gpsbabel/bike~gpx.gpx", None, 5.39, 8.63),
    CatalogueEntry("car", "barefoot/x0001-001.json", ((0.0, 360.0),), 11.91, 28.79),
    CatalogueEntry("car", "gpsbabel/sbn-v13.gpx", ((1800.0, 2700.0),), 9.64, 25.20),
    CatalogueEntry(
        "car", "gpsbabel/mtk_logger_m241.gpx", ((0.0, 600.0), (1200.0, 1788.0)), 9.39, 16.85
    ),
    CatalogueEntry("car", "movingpandas/304 to UL 2019-02-18 0745.gpx", None, 6.17, 11.26),
)


def traces_dir() -> Path:
    """The shared traces directory: ``$GCS_TRACKER_TRACES`` or ``<repo>/../shared/data/traces``.

    Raises
    ------
    TraceError
        If the directory does not exist (say where it was looked for).
    """
    env = os.environ.get(TRACES_ENV)
    path = Path(env) if env else Path(__file__).resolve().parents[2].parent / "shared/data/traces"
    if not path.is_dir():
        raise TraceError(
            f"shared GPS traces not found at {path}; set {TRACES_ENV} to the folder holding "
            "MANIFEST.md, or use the synthetic generator (gcs_tracker.sim.generator)"
        )
    return path


def apply_windows(
    traces: Sequence[Trace], windows_s: tuple[tuple[float, float], ...] | None, name: str = ""
) -> list[Trace]:
    """Cut traces to good windows (seconds from the file's first fix); None keeps all.

    A window overlapping several clean segments gives one Trace per overlap of at least
    30 s."""
    if windows_s is None:
        return list(traces)
    out = []
    for t0, t1 in windows_s:
        for tr in traces:
            lo, hi = max(t0, tr.t_s[0]), min(t1, tr.t_s[-1])
            if hi - lo >= 30.0:
                out.append(tr.window(lo, hi))
    if not out:
        raise TraceError(f"{name}: no good window survives cleaning")
    return out


def load_entry(entry: CatalogueEntry, dt_s: float = 1.0, root: Path | None = None) -> list[Trace]:
    """Read one catalogue file and apply its good windows (several Traces possible)."""
    base = traces_dir() if root is None else root
    traces = read_traces(base / entry.path, entry.kind, dt_s=dt_s)
    return apply_windows(traces, entry.windows_s, entry.path)


def load_catalogue(
    kind: str | None = None, dt_s: float = 1.0, root: Path | None = None
) -> list[Trace]:
    """All shared traces (of one kind if given), windows applied."""
    if kind is not None and kind not in KINDS:
        raise TraceError(f"unknown target kind {kind!r}; expected one of {KINDS}")
    out: list[Trace] = []
    for entry in CATALOGUE:
        if kind is None or entry.kind == kind:
            out.extend(load_entry(entry, dt_s=dt_s, root=root))
    return out
