"""A cache of parsed trace files: each file's raw tracks, stored once as plain arrays.

Parsing a FIT file (fitdecode, pure Python) takes seconds, and every study, session and
benchmark start reads the same catalogue files. :func:`read_raw_cached` returns what
:func:`gcs_tracker.sim.trace_readers.read_raw` returns for a file, from
``<cache>/<key>.npz`` when that exists. The key is the SHA-256 of the file's name and
bytes (and of :data:`FORMAT`), so an edited or renamed file is parsed afresh; the reader's
warnings are stored with the tracks and logged again, as the reader logs them, whenever
the tracks come from the cache. A file the reader refuses is never cached (its
TraceError is raised each time).

The cache folder is ``$GCS_TRACKER_TRACE_CACHE`` if set (``off`` disables the cache),
else ``$XDG_CACHE_HOME/gcs-tracker/traces``, else ``~/.cache/gcs-tracker/traces``. A cache
file that cannot be read (damaged, another format) is parsed afresh and replaced; a folder
that cannot be written only costs the parse. The ``.npz`` files hold arrays and a JSON
text, and are loaded without pickle.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from gcs_tracker.sim.trace_readers import RawTrack, read_raw

#: where the cache is kept ("off": no cache)
CACHE_ENV = "GCS_TRACKER_TRACE_CACHE"
#: part of every key: change it when a reader or RawTrack changes what a file gives
FORMAT = 1

_log = logging.getLogger(__name__)
_reader_log = logging.getLogger("gcs_tracker.sim.trace_readers")


def cache_dir() -> Path | None:
    """The cache folder (module docstring), or None when the cache is off."""
    env = os.environ.get(CACHE_ENV)
    if env:
        return None if env.strip().lower() == "off" else Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "gcs-tracker" / "traces"


def cache_key(path: Path) -> str:
    """SHA-256 (hex) of :data:`FORMAT`, the file's name and its bytes."""
    h = hashlib.sha256(f"gcs-tracker traces {FORMAT}\0{path.name}\0".encode())
    h.update(path.read_bytes())
    return h.hexdigest()


def _load(file: Path) -> list[RawTrack] | None:
    """The tracks stored in ``file``, or None if it is absent or unreadable."""
    if not file.is_file():
        return None
    try:
        with np.load(file, allow_pickle=False) as z:
            meta = json.loads(str(z["meta"]))
            return [
                RawTrack(
                    name=str(m["name"]),
                    epoch_s=float(m["epoch_s"]),
                    t_s=np.asarray(z[f"t_s_{i}"], dtype=np.float64),
                    lat_deg=np.asarray(z[f"lat_deg_{i}"], dtype=np.float64),
                    lon_deg=np.asarray(z[f"lon_deg_{i}"], dtype=np.float64),
                    alt_m=np.asarray(z[f"alt_m_{i}"], dtype=np.float64),
                    warnings=tuple(str(w) for w in m["warnings"]),
                )
                for i, m in enumerate(meta)
            ]
    except (OSError, ValueError, KeyError, TypeError) as exc:  # damaged: parse afresh
        _log.info("trace cache file %s unreadable (%s); parsing the trace again", file, exc)
        return None


def _store(file: Path, tracks: list[RawTrack]) -> None:
    """Write ``tracks`` to ``file`` atomically; a folder that cannot be written is skipped."""
    meta = [{"name": t.name, "epoch_s": t.epoch_s, "warnings": list(t.warnings)} for t in tracks]
    arrays: dict[str, Any] = {"meta": np.array(json.dumps(meta))}
    for i, t in enumerate(tracks):
        arrays |= {f"t_s_{i}": t.t_s, f"lat_deg_{i}": t.lat_deg, f"lon_deg_{i}": t.lon_deg}
        arrays[f"alt_m_{i}"] = t.alt_m
    try:
        file.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=file.parent, suffix=".tmp")
        try:
            with os.fdopen(fd, "wb") as fh:
                np.savez(fh, **arrays)
            os.replace(tmp, file)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
    except OSError as exc:
        _log.info("trace cache %s not written (%s)", file, exc)


def read_raw_cached(path: str | os.PathLike[str]) -> list[RawTrack]:
    """:func:`read_raw` of ``path``, through the cache (module docstring)."""
    p = Path(path)
    folder = cache_dir()
    if folder is None or not p.is_file():
        return read_raw(p)  # the reader says what is wrong with a missing file
    file = folder / f"{cache_key(p)}.npz"
    tracks = _load(file)
    if tracks is None:
        tracks = read_raw(p)
        _store(file, tracks)
        return tracks
    for t in tracks:
        for w in t.warnings:
            _reader_log.warning("%s", w)
    return tracks
