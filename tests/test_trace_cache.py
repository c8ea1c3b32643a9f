"""The trace cache: the same tracks as a fresh parse, keyed by content, warnings kept."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pytest

from gcs_tracker.sim import trace_cache
from gcs_tracker.sim.trace_cache import CACHE_ENV, cache_dir, read_raw_cached
from gcs_tracker.sim.trace_readers import RawTrack, read_raw
from gcs_tracker.sim.traces import VENDORED_DIR

FIT = VENDORED_DIR / "python-fitparse/developer-types-sample.fit"
GPX = VENDORED_DIR / "movingpandas/304 to UL 2019-02-18 0745.gpx"


def _same(a: list[RawTrack], b: list[RawTrack]) -> None:
    assert len(a) == len(b)
    for x, y in zip(a, b, strict=True):
        assert (x.name, x.epoch_s, x.warnings) == (y.name, y.epoch_s, y.warnings)
        for f in ("t_s", "lat_deg", "lon_deg", "alt_m"):
            assert getattr(x, f).dtype == np.float64
            assert np.array_equal(getattr(x, f), getattr(y, f), equal_nan=True), f


@pytest.fixture
def cache(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> Path:
    folder = tmp_path / "cache"
    monkeypatch.setenv(CACHE_ENV, str(folder))
    return folder


def _no_parse(monkeypatch: pytest.MonkeyPatch) -> None:
    def refuse(path: object) -> list[RawTrack]:
        raise AssertionError(f"parsed {path} although it is cached")

    monkeypatch.setattr(trace_cache, "read_raw", refuse)


@pytest.mark.parametrize("src", [FIT, GPX], ids=["fit", "gpx"])
def test_a_cached_file_gives_the_tracks_of_a_fresh_parse_without_parsing(
    src: Path, cache: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    fresh = read_raw(src)
    _same(read_raw_cached(src), fresh)  # parsed and stored
    assert len(list(cache.glob("*.npz"))) == 1
    _no_parse(monkeypatch)
    _same(read_raw_cached(src), fresh)  # from the cache


def test_an_edited_file_is_parsed_afresh(cache: Path, tmp_path: Path) -> None:
    data = FIT.read_bytes()
    f = tmp_path / "t.fit"
    f.write_bytes(data)
    whole = read_raw_cached(f)
    f.write_bytes(data[:5000])  # same name, other content: cut mid-file
    cut = read_raw_cached(f)
    assert 0 < cut[0].t_s.size < whole[0].t_s.size and cut[0].warnings
    _same(cut, read_raw(f))
    assert len(list(cache.glob("*.npz"))) == 2


def test_a_damaged_file_keeps_and_logs_its_warning_from_the_cache(
    cache: Path, tmp_path: Path, caplog: pytest.LogCaptureFixture, monkeypatch: pytest.MonkeyPatch
) -> None:
    f = tmp_path / "cut.fit"
    f.write_bytes(FIT.read_bytes()[:5000])
    first = read_raw_cached(f)
    _no_parse(monkeypatch)
    caplog.clear()  # the parse logged it once; the cached read logs it again
    with caplog.at_level(logging.WARNING, logger="gcs_tracker.sim.trace_readers"):
        again = read_raw_cached(f)
    _same(again, first)
    assert "cut.fit: FIT file damaged" in caplog.text


def test_an_unreadable_file_is_refused_each_time_and_never_cached(
    cache: Path, tmp_path: Path
) -> None:
    from gcs_tracker.errors import TraceError

    f = tmp_path / "cut.fit"
    f.write_bytes(FIT.read_bytes()[:100])  # definitions only: no fix
    for _ in range(2):
        with pytest.raises(TraceError, match=r"cut\.fit: not a readable FIT file"):
            read_raw_cached(f)
    assert not cache.exists() or not list(cache.glob("*.npz"))


def test_a_damaged_cache_file_is_replaced(cache: Path) -> None:
    read_raw_cached(GPX)
    (stored,) = cache.glob("*.npz")
    stored.write_bytes(b"not an npz")
    _same(read_raw_cached(GPX), read_raw(GPX))
    assert stored.stat().st_size > 100  # rewritten


def test_off_disables_and_an_unwritable_folder_only_costs_the_parse(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    monkeypatch.setenv(CACHE_ENV, "off")
    assert cache_dir() is None
    _same(read_raw_cached(GPX), read_raw(GPX))
    blocker = tmp_path / "file"
    blocker.write_text("a file where the folder would be")
    monkeypatch.setenv(CACHE_ENV, str(blocker / "cache"))
    _same(read_raw_cached(GPX), read_raw(GPX))


def test_default_folder_follows_xdg(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.delenv(CACHE_ENV, raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    assert cache_dir() == tmp_path / "gcs-tracker" / "traces"
