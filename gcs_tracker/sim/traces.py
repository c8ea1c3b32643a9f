"""``Trace`` (a cleaned, uniformly resampled track) and the catalogue of real GPS traces.

:mod:`gcs_tracker.sim.trace_readers` turns a file into raw tracks (time, latitude,
longitude); :func:`make_traces` projects them onto the local plane (origin = the first
fix, :mod:`gcs_tracker.core.geodesy`), cleans them (:mod:`gcs_tracker.sim.trace_cleaning`),
resamples to a uniform grid and derives speed, course and accelerations.

Where the catalogue's files are found: the folder named by the environment variable
``GCS_TRACKER_TRACES`` first (if set), then the traces shipped in the repository,
``data/traces`` (:data:`VENDORED_DIR`, next to the package in a checkout or an editable
install). Entries found in neither are skipped and reported (:class:`CatalogueScan`);
:func:`load_catalogue` raises when none of the requested kind is found.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from gcs_tracker.core.geodesy import GeoOrigin, geodetic_to_enu
from gcs_tracker.errors import TraceError
from gcs_tracker.sim.trace_cache import read_raw_cached
from gcs_tracker.sim.trace_cleaning import (
    KINDS,
    CleaningOptions,
    CleaningReport,
    clean_fixes,
    kinematics,
    resample,
)
from gcs_tracker.sim.trace_readers import RawTrack

FloatArray = npt.NDArray[np.float64]

TRACES_ENV = "GCS_TRACKER_TRACES"
#: the traces shipped with the repository (``<repo>/data/traces``)
VENDORED_DIR = Path(__file__).resolve().parents[2] / "data" / "traces"

_log = logging.getLogger(__name__)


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
    """Read (through :mod:`gcs_tracker.sim.trace_cache`), clean and resample a trace file:
    one Trace per track segment."""
    return make_traces(read_raw_cached(path), kind, dt_s=dt_s, min_duration_s=min_duration_s)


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


# --------------------------------------------------------------------------- catalogue

#: licences whose files the repository ships in data/traces (the others need GCS_TRACKER_TRACES)
SHIPPABLE_LICENCES = frozenset({"MIT", "BSD-3-Clause", "Apache-2.0", "public domain"})


@dataclass(frozen=True)
class CatalogueEntry:
    """One real trace file (data/traces/MANIFEST.md): kind, path, good windows, speeds, licence."""

    kind: str
    path: str  # "<source>/<file>", relative to a traces folder
    windows_s: tuple[tuple[float, float], ...] | None  # seconds from the first fix; None = whole
    median_speed_m_s: float
    p95_speed_m_s: float
    licence: str

    @property
    def shipped(self) -> bool:
        """Whether the repository ships this file (its licence allows it)."""
        return self.licence in SHIPPABLE_LICENCES


_FP, _GB = "python-fitparse", "gpsbabel"  # the two sources with several files
CATALOGUE: tuple[CatalogueEntry, ...] = (
    CatalogueEntry("walk", f"{_FP}/developer-types-sample.fit", None, 2.00, 2.50, "MIT"),
    CatalogueEntry("walk", "deephaven-examples/ThursMorn.fit", None, 1.65, 2.49, "public domain"),
    CatalogueEntry("walk", f"{_GB}/vitovtt-sample.gpx", None, 1.71, 2.79, "GPL-2.0+"),
    CatalogueEntry("walk", "tracklib/DC_polar_pos.gpx", None, 1.39, 1.57, "CeCILL-C"),  # each <trk>
    CatalogueEntry(
        "bike",
        f"{_FP}/2019-02-17-062644-ELEMNT-297E-195-0.fit",
        ((7200.0, 10800.0),),
        6.35,
        8.54,
        "MIT",
    ),
    CatalogueEntry(
        "bike", f"{_FP}/Edge810-Vector-2013-08-16-15-35-10.fit", None, 8.92, 13.30, "MIT"
    ),
    CatalogueEntry("bike", "tormoder-fit/garmin.fit", None, 7.83, 12.19, "MIT"),
    CatalogueEntry("bike", f"{_GB}/bike~gpx.gpx", None, 5.39, 8.63, "GPL-2.0+"),
    CatalogueEntry("car", "barefoot/x0001-001.json", ((0.0, 360.0),), 11.91, 28.79, "Apache-2.0"),
    CatalogueEntry("car", f"{_GB}/sbn-v13.gpx", ((1800.0, 2700.0),), 9.64, 25.20, "GPL-2.0+"),
    CatalogueEntry(
        "car",
        f"{_GB}/mtk_logger_m241.gpx",
        ((0.0, 600.0), (1200.0, 1788.0)),
        9.39,
        16.85,
        "GPL-2.0+",
    ),
    CatalogueEntry(
        "car", "movingpandas/304 to UL 2019-02-18 0745.gpx", None, 6.17, 11.26, "BSD-3-Clause"
    ),
)


@dataclass(frozen=True)
class TraceFolder:
    """A folder searched for catalogue files; ``label`` is how reports name it."""

    path: Path
    label: str


def trace_folders() -> tuple[TraceFolder, ...]:
    """The folders searched, in order: ``$GCS_TRACKER_TRACES`` (if set), then data/traces.

    Raises
    ------
    TraceError
        If ``GCS_TRACKER_TRACES`` is set but names no folder.
    """
    folders = []
    env = os.environ.get(TRACES_ENV, "")
    if env:
        path = Path(env).expanduser()
        if not path.is_dir():
            raise TraceError(
                f"{TRACES_ENV}={env} is not a folder; point it at a folder holding extra "
                "traces as <source>/<file> (the layout of data/traces), or unset it"
            )
        folders.append(TraceFolder(path.resolve(), f"{TRACES_ENV}={path}"))
    if VENDORED_DIR.is_dir() and all(f.path != VENDORED_DIR for f in folders):
        folders.append(TraceFolder(VENDORED_DIR, "data/traces"))
    return tuple(folders)


def _folders(root: Path | None) -> tuple[TraceFolder, ...]:
    return trace_folders() if root is None else (TraceFolder(Path(root), str(root)),)


def _where(folders: Sequence[TraceFolder]) -> str:
    names = [f.label for f in folders] or ["nowhere (data/traces is absent)"]
    unset = "" if os.environ.get(TRACES_ENV) else f"; {TRACES_ENV} is not set"
    return f"{' or '.join(names)}{unset}"


def _locate(entry: CatalogueEntry, folders: Sequence[TraceFolder]) -> TraceFolder | None:
    return next((f for f in folders if (f.path / entry.path).is_file()), None)


def load_entry(entry: CatalogueEntry, dt_s: float = 1.0, root: Path | None = None) -> list[Trace]:
    """Read one catalogue file (from ``root``, else the first folder holding it) and apply
    its good windows (several Traces possible)."""
    folders = _folders(root)
    folder = _locate(entry, folders)
    if folder is None:
        raise TraceError(f"{entry.path} ({entry.licence}) not found in {_where(folders)}")
    traces = read_traces(folder.path / entry.path, entry.kind, dt_s=dt_s)
    return apply_windows(traces, entry.windows_s, entry.path)


@dataclass(frozen=True)
class LoadedEntry:
    """A catalogue file that was read: from which folder, and the Traces it gave."""

    entry: CatalogueEntry
    folder: TraceFolder
    traces: tuple[Trace, ...]


@dataclass(frozen=True)
class CatalogueScan:
    """What :func:`scan_catalogue` found: the files read, and those absent (skipped)."""

    kind: str | None
    folders: tuple[TraceFolder, ...]
    loaded: tuple[LoadedEntry, ...]
    missing: tuple[CatalogueEntry, ...]

    @property
    def traces(self) -> list[Trace]:
        return [tr for le in self.loaded for tr in le.traces]

    def summary(self) -> str:
        """Which files were loaded from where, and which were skipped (one line each)."""
        what = f"real {self.kind or 'GPS'} traces"
        n_all = len(self.loaded) + len(self.missing)
        lines = [
            f"{what}: {len(self.loaded)} of {n_all} catalogue files loaded "
            f"({len(self.traces)} recordings)"
        ]
        lines += [
            f"  loaded {le.entry.path} ({le.entry.licence}) from {le.folder.label}"
            for le in self.loaded
        ]
        lines += [
            f"  skipped {e.path} ({e.licence}): not found in {_where(self.folders)}"
            for e in self.missing
        ]
        return "\n".join(lines)

    def require(self) -> CatalogueScan:
        """This scan, or a TraceError if it found no file at all."""
        if not self.loaded:
            raise TraceError(
                f"no real {self.kind or 'GPS'} trace found in {_where(self.folders)} "
                f"(looked for: {', '.join(e.path for e in self.missing) or 'nothing'}); "
                f"point {TRACES_ENV} at a folder holding them, or ask for synthetic targets"
            )
        return self

    def as_dict(self) -> dict[str, Any]:
        """JSON form for study and session outputs."""
        return {
            "kind": self.kind,
            "folders": [f.label for f in self.folders],
            "loaded": [
                {
                    "file": le.entry.path,
                    "licence": le.entry.licence,
                    "folder": le.folder.label,
                    "recordings": [tr.source for tr in le.traces],
                }
                for le in self.loaded
            ],
            "missing": [{"file": e.path, "licence": e.licence} for e in self.missing],
        }


def scan_catalogue(
    kind: str | None = None, dt_s: float = 1.0, root: Path | None = None
) -> CatalogueScan:
    """Read every catalogue file (of one kind if given) that a folder holds; note the rest.

    ``root`` searches that one folder instead of :func:`trace_folders`. A file that is
    present but unreadable raises TraceError: only absent files are skipped.
    """
    if kind is not None and kind not in KINDS:
        raise TraceError(f"unknown target kind {kind!r}; expected one of {KINDS}")
    folders = _folders(root)
    loaded, missing = [], []
    for entry in CATALOGUE:
        if kind is not None and entry.kind != kind:
            continue
        folder = _locate(entry, folders)
        if folder is None:
            missing.append(entry)
            continue
        traces = read_traces(folder.path / entry.path, entry.kind, dt_s=dt_s)
        windowed = apply_windows(traces, entry.windows_s, entry.path)
        loaded.append(LoadedEntry(entry, folder, tuple(windowed)))
    return CatalogueScan(kind, folders, tuple(loaded), tuple(missing))


def load_catalogue(
    kind: str | None = None, dt_s: float = 1.0, root: Path | None = None
) -> list[Trace]:
    """The real traces (of one kind if given), windows applied; absent files are logged
    as skipped. TraceError if none is found (see :meth:`CatalogueScan.require`)."""
    scan = scan_catalogue(kind, dt_s=dt_s, root=root).require()
    if scan.missing:
        _log.warning(
            "%d catalogue trace file(s) not found in %s, skipped: %s",
            len(scan.missing),
            _where(scan.folders),
            ", ".join(f"{e.path} ({e.licence})" for e in scan.missing),
        )
    return scan.traces
