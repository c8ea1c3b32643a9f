"""Readers of recorded GPS tracks: GPX, Garmin FIT, barefoot JSON and simple CSV/JSON.

Each reader turns one file into :class:`RawTrack` objects (time, latitude, longitude,
altitude as logged, fixes with an invalid position dropped) and nothing more: projection,
cleaning and resampling happen in :mod:`gcs_tracker.sim.traces`. Every way a file can be
unreadable ends in :class:`gcs_tracker.errors.TraceError` naming the file.

What real files look like, and how each shape is read:

* GPX times are UTC (the GPX 1.1 schema's ``xsd:dateTime`` in UTC); a time written without
  a zone is taken as UTC, never as the host's local time. Elements are matched by their
  local name in the GPX namespace, so a file that writes ``<gpx:trkpt>`` with a bound
  prefix reads like one with a default namespace.
* A FIT file damaged part way (a bad record, a cut-off end, a missing final CRC) keeps
  the fixes read before the damage; the track carries a warning (also logged) saying
  what was lost. Only a file with no fix before the damage is refused.
* CSV and JSON may start with a UTF-8 byte order mark (Excel's "CSV UTF-8"); a CSV may be
  separated by ``,``, ``;`` or tabs (found from its header line). ``t_s`` is seconds (a
  number, in CSV a numeric text); ``time`` is ISO 8601 (UTC when it has no zone) or
  seconds.
"""

from __future__ import annotations

import csv
import json
import logging
import os
import re
import xml.etree.ElementTree as ET
from collections.abc import Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from gcs_tracker.errors import TraceError

FloatArray = npt.NDArray[np.float64]

_log = logging.getLogger(__name__)
_GPX_NAMESPACES = ("http://www.topografix.com/GPX/1/1", "http://www.topografix.com/GPX/1/0")

_SEMICIRCLE_DEG = 180.0 / 2.0**31  # FIT positions are int32 semicircles


@dataclass(frozen=True)
class RawTrack:
    """One track as read from a file: ``t_s`` seconds since ``epoch_s`` (UNIX time of
    the file's first fix), WGS84 degrees, optional altitude; all shape (n,).
    ``warnings`` says what of the file could not be read (empty when all was)."""

    name: str
    epoch_s: float
    t_s: FloatArray
    lat_deg: FloatArray
    lon_deg: FloatArray
    alt_m: FloatArray
    warnings: tuple[str, ...] = ()


def _raw(
    name: str,
    times: Sequence[float],
    lat: Sequence[float],
    lon: Sequence[float],
    alt: Sequence[float] | None = None,
    warnings: tuple[str, ...] = (),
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
    return RawTrack(name, epoch, t - epoch, la, lo, np.nan_to_num(al), warnings)


def _local(tag: str) -> tuple[str, str]:
    """(namespace, local name) of an ElementTree tag ``{ns}name``."""
    ns, sep, name = tag.rpartition("}")
    return (ns[1:], name) if sep else ("", tag)


def _gpx_children(elem: ET.Element, name: str, ns: str) -> list[ET.Element]:
    return [c for c in elem if _local(c.tag) == (ns, name)]


def _gpx_text(elem: ET.Element, name: str, ns: str) -> str | None:
    found = _gpx_children(elem, name, ns)
    return None if not found or found[0].text is None else found[0].text.strip()


def read_gpx(path: Path) -> list[RawTrack]:
    """Each ``<trk>`` of a GPX 1.0/1.1 file (its segments concatenated) as one raw track.

    Points without a ``<time>`` are skipped; a time without a zone is UTC.
    """
    try:
        root = ET.parse(path).getroot()  # expat refuses entity-expansion bombs
    except (ET.ParseError, OSError, ValueError) as exc:
        raise TraceError(f"{path.name}: not a readable GPX file ({exc})") from exc
    ns, name = _local(root.tag)
    if name != "gpx" or ns not in (*_GPX_NAMESPACES, ""):
        raise TraceError(f"{path.name}: not a GPX file (root element {root.tag!r})")
    tracks = []
    for k, trk in enumerate(_gpx_children(root, "trk", ns)):
        times: list[float] = []
        lat: list[float] = []
        lon: list[float] = []
        alt: list[float] = []
        for seg in _gpx_children(trk, "trkseg", ns):
            for pt in _gpx_children(seg, "trkpt", ns):
                when = _gpx_text(pt, "time", ns)
                if when is None:
                    continue
                ele = _gpx_text(pt, "ele", ns)
                try:
                    lat.append(float(pt.attrib["lat"]))
                    lon.append(float(pt.attrib["lon"]))
                    alt.append(np.nan if ele is None else float(ele))
                except (KeyError, ValueError) as exc:
                    raise TraceError(
                        f"{path.name}: track {k} point {len(times)}: bad lat/lon/ele ({exc})"
                    ) from exc
                times.append(_parse_time(when, path.name))
        if times:
            tracks.append(_raw(f"{path.name}#trk{k}", times, lat, lon, alt))
    if not tracks:
        raise TraceError(f"{path.name}: GPX file holds no time-stamped track points")
    return tracks


def read_fit(path: Path) -> list[RawTrack]:
    """The ``record`` messages of a Garmin FIT file with a position (semicircles).

    Damage part way through (a bad record, a cut-off end, a missing final CRC) keeps the
    fixes before it, with a warning on the track (and in the log); a file with no fix
    before the damage raises TraceError.
    """
    import fitdecode

    times: list[float] = []
    lat: list[float] = []
    lon: list[float] = []
    alt: list[float] = []
    damage: Exception | None = None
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
        if not times:
            raise TraceError(f"{path.name}: not a readable FIT file ({exc})") from exc
        damage = exc
    if not times:
        raise TraceError(f"{path.name}: FIT file holds no record with a position")
    warnings: tuple[str, ...] = ()
    if damage is not None:
        warnings = (
            f"{path.name}: FIT file damaged ({damage}); kept the {len(times)} fixes read "
            "before the damage, nothing after it is read",
        )
        _log.warning("%s", warnings[0])
    return [_raw(path.name, times, lat, lon, alt, warnings)]


_NUMBER = re.compile(r"[-+]?(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?")
_WKT_POINT = re.compile(
    r"^\s*POINT\s*\(\s*([-+0-9.eE]+)\s+([-+0-9.eE]+)(?:\s+([-+0-9.eE]+))?\s*\)\s*$"
)


def _seconds(value: Any, name: str, field: str) -> float:
    """A number of seconds: a JSON number or a numeric text (as every CSV cell is)."""
    if isinstance(value, bool):
        raise TraceError(f"{name}: {field} {value!r} is not a number of seconds")
    if isinstance(value, int | float):
        return float(value)
    try:
        return float(str(value).strip())
    except ValueError as exc:
        raise TraceError(f"{name}: {field} {value!r} is not a number of seconds") from exc


def _parse_time(value: Any, name: str) -> float:
    """ISO-8601 / 'YYYY-mm-dd HH:MM:SS+zzzz' strings (UTC if naive) or seconds -> UNIX s."""
    if isinstance(value, int | float) and not isinstance(value, bool):
        return float(value)
    if not isinstance(value, str):
        raise TraceError(f"{name}: time {value!r} is neither a number nor a string")
    if _NUMBER.fullmatch(value.strip()):
        return float(value)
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
            has_t_s = rec.get("t_s") not in (None, "")
            t_raw = rec["t_s"] if has_t_s else rec["time"]
        except KeyError as exc:
            raise TraceError(f"{name}: row {k} lacks the field {exc.args[0]!r}") from exc
        except (TypeError, ValueError) as exc:
            raise TraceError(f"{name}: row {k}: {exc}") from exc
        where = f"{name}: row {k}"
        times.append(_seconds(t_raw, where, "t_s") if has_t_s else _parse_time(t_raw, where))
        lat.append(la_)
        lon.append(lo_)
        alt.append(al_)
    return _raw(name, times, lat, lon, alt)


def read_json(path: Path) -> list[RawTrack]:
    """A JSON list of rows (barefoot WKT form or the simple form)."""
    try:
        data = json.loads(path.read_text(encoding="utf-8-sig"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise TraceError(f"{path.name}: not a readable JSON file ({exc})") from exc
    if not isinstance(data, list):
        raise TraceError(f"{path.name}: expected a JSON list of fixes, got {type(data).__name__}")
    return [_records_to_track(path.name, data)]


def read_csv(path: Path) -> list[RawTrack]:
    """A CSV with a header: ``t_s`` or ``time`` (ISO), ``lat_deg``, ``lon_deg``[, ``alt_m``].

    A leading byte order mark is dropped; the separator (``,``, ``;`` or tab) is the one
    the header line uses most.
    """
    try:
        with path.open(newline="", encoding="utf-8-sig") as fh:
            header = fh.readline()
            fh.seek(0)
            delimiter = max(",;\t", key=header.count)
            rows = list(csv.DictReader(fh, delimiter=delimiter))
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
