"""Trace readers, cleaning and kinematics: on every real file of the catalogue that is
found (the shipped data/traces, plus $GCS_TRACKER_TRACES if set), on malformed files
and on synthetic arrays with known answers; and where the catalogue's files are looked
for, and what is reported when some are absent."""

from __future__ import annotations

import json
import logging
import math
import re
import shutil
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gcs_tracker.core.geodesy import GeoOrigin, enu_to_geodetic
from gcs_tracker.errors import TraceError
from gcs_tracker.sim import trace_cleaning as tc
from gcs_tracker.sim import traces as traces_mod
from gcs_tracker.sim.trace_readers import RawTrack, read_raw
from gcs_tracker.sim.traces import (
    CATALOGUE,
    SHIPPABLE_LICENCES,
    TRACES_ENV,
    VENDORED_DIR,
    CatalogueEntry,
    Trace,
    apply_windows,
    load_catalogue,
    load_entry,
    make_traces,
    read_traces,
    scan_catalogue,
    trace_folders,
)

EARTH_R_M = 6371008.8  # mean radius, for an independent haversine
SHIPPED = tuple(e for e in CATALOGUE if e.shipped)
NOT_SHIPPED = tuple(e for e in CATALOGUE if not e.shipped)
BUS_GPX = "movingpandas/304 to UL 2019-02-18 0745.gpx"


def _found() -> tuple[tuple[CatalogueEntry, Path], ...]:
    """The catalogue files present now: the shipped ones, and more if $GCS_TRACKER_TRACES
    holds them."""
    folders = trace_folders()
    out = []
    for e in CATALOGUE:
        hit = next((f.path / e.path for f in folders if (f.path / e.path).is_file()), None)
        if hit is not None:
            out.append((e, hit))
    return tuple(out)


FOUND = _found()
FOUND_ENTRIES = tuple(e for e, _ in FOUND)


def haversine_speeds(t_s: np.ndarray, lat: np.ndarray, lon: np.ndarray) -> np.ndarray:
    la, lo = np.radians(lat), np.radians(lon)
    h = (
        np.sin(np.diff(la) / 2) ** 2
        + np.cos(la[1:]) * np.cos(la[:-1]) * np.sin(np.diff(lo) / 2) ** 2
    )
    d = 2 * EARTH_R_M * np.arcsin(np.sqrt(h))
    dt = np.diff(t_s)
    ok = dt > 0
    return np.asarray(d[ok] / dt[ok])


@pytest.fixture(scope="module")
def raw_tracks() -> dict[str, list[RawTrack]]:
    """Each file found read once (FIT decoding is the slow part of this module)."""
    return {e.path: read_raw(path) for e, path in FOUND}


@pytest.fixture(scope="module")
def loaded(raw_tracks: dict[str, list[RawTrack]]) -> dict[str, list[Trace]]:
    """What load_entry gives, built from the cached raw tracks."""
    return {
        e.path: apply_windows(make_traces(raw_tracks[e.path], e.kind), e.windows_s, e.path)
        for e in FOUND_ENTRIES
    }


def test_load_entry_equals_read_clean_window(loaded: dict[str, list[Trace]]) -> None:
    entry = next(e for e in CATALOGUE if e.path.endswith("ELEMNT-297E-195-0.fit"))
    direct = load_entry(entry)
    assert [tr.source for tr in direct] == [tr.source for tr in loaded[entry.path]]
    for a, b in zip(direct, loaded[entry.path], strict=True):
        assert np.array_equal(a.pos_m, b.pos_m)
    assert all(tr.t_s[0] >= 7200 - 1 and tr.t_s[-1] <= 10800 + 1 for tr in direct)


# -------------------------------------------------------------------- real traces


def test_every_shipped_file_is_found() -> None:
    """The tests below run on at least the shipped files: nothing is skipped for want of
    data."""
    assert set(SHIPPED) <= set(FOUND_ENTRIES)
    assert len(SHIPPED) == 7 and {e.kind for e in SHIPPED} == {"walk", "bike", "car"}


@pytest.mark.parametrize("entry", FOUND_ENTRIES, ids=lambda e: e.path.split("/")[-1])
def test_reader_reproduces_manifest_speeds(
    raw_tracks: dict[str, list[RawTrack]], entry: CatalogueEntry
) -> None:
    """Raw fixes, consecutive haversine speeds: the MANIFEST's median and p95."""
    raws = raw_tracks[entry.path]
    speeds = np.concatenate([haversine_speeds(r.t_s, r.lat_deg, r.lon_deg) for r in raws])
    assert np.median(speeds) == pytest.approx(entry.median_speed_m_s, rel=0.05)
    assert np.percentile(speeds, 95) == pytest.approx(entry.p95_speed_m_s, rel=0.05)


@pytest.mark.parametrize("entry", FOUND_ENTRIES, ids=lambda e: e.path.split("/")[-1])
def test_cleaned_trace_is_uniform_plausible_and_near_manifest(
    loaded: dict[str, list[Trace]], entry: CatalogueEntry
) -> None:
    traces = loaded[entry.path]
    assert traces
    for tr in traces:
        assert tr.kind == entry.kind
        assert np.allclose(np.diff(tr.t_s), 1.0)
        assert np.all(np.isfinite(tr.pos_m))
        assert tr.speed_m_s.max() <= tc.SPEED_LIMIT_M_S[entry.kind]
        assert np.all((tr.cog_rad >= 0) & (tr.cog_rad < 2 * math.pi))
        if entry.windows_s is not None:
            assert any(t0 - 1 <= tr.t_s[0] and tr.t_s[-1] <= t1 + 1 for t0, t1 in entry.windows_s)
    speeds = np.concatenate([tr.speed_m_s for tr in traces])
    moving = speeds[speeds > 0.5]
    if entry.windows_s is None:  # the MANIFEST's medians are over whole files
        assert np.median(moving) == pytest.approx(entry.median_speed_m_s, rel=0.25)


def test_catalogue_structure(loaded: dict[str, list[Trace]]) -> None:
    bus = loaded[BUS_GPX]
    assert bus[0].report is not None and bus[0].report.max_bridged_gap_s >= 100  # bus stops
    assert np.any(bus[0].flags & tc.FLAG_BRIDGED)
    # the GPL / CeCILL-C files, when $GCS_TRACKER_TRACES supplies them
    if "tracklib/DC_polar_pos.gpx" in loaded:
        assert len(loaded["tracklib/DC_polar_pos.gpx"]) == 10  # one Trace per <trk>
    if "gpsbabel/mtk_logger_m241.gpx" in loaded:
        mtk = loaded["gpsbabel/mtk_logger_m241.gpx"]
        assert len(mtk) == 2  # the two driving windows; the walk between is left out
        assert mtk[0].t_s[-1] <= 600 and mtk[1].t_s[0] >= 1200


def test_walk_glitch_removed(loaded: dict[str, list[Trace]]) -> None:
    (tr,) = loaded["deephaven-examples/ThursMorn.fit"]
    assert tr.report is not None and tr.report.n_glitch >= 1
    near = (tr.t_s > 145) & (tr.t_s < 165)
    assert np.any(tr.flags[near] & tc.FLAG_GLITCH)
    # the 14.9 m/s fix is gone; what remains is the real ~15 m position step smoothed
    # over the next fixes (it persists, so it is not a glitch), below the walk limit
    assert tr.speed_m_s[near].max() < tc.SPEED_LIMIT_M_S["walk"]


def test_bike_repeated_fix_spikes_removed(
    raw_tracks: dict[str, list[RawTrack]], loaded: dict[str, list[Trace]]
) -> None:
    (raw,) = raw_tracks["tormoder-fit/garmin.fit"]
    assert haversine_speeds(raw.t_s, raw.lat_deg, raw.lon_deg).max() > 20.0
    (tr,) = loaded["tormoder-fit/garmin.fit"]
    assert tr.report is not None and tr.report.n_repeated > 0
    assert tr.speed_m_s.max() < 20.0


def test_car_jump_splits_and_window_applies(loaded: dict[str, list[Trace]]) -> None:
    (tr,) = loaded["barefoot/x0001-001.json"]
    assert tr.report is not None and tr.report.n_jumps >= 1  # the 470 m jump at 619 s
    assert tr.t_s[0] >= 0 and tr.t_s[-1] <= 360


# ------------------------------------------------------------------- where files are found


def test_shipped_files_have_their_licence_and_source_and_nothing_else_is_shipped() -> None:
    """Exactly the permissively licensed files are in data/traces, each folder with its
    licence text and a SOURCE.txt naming every file, and the MANIFEST describing it."""
    manifest = (VENDORED_DIR / "MANIFEST.md").read_text()
    assert {e.licence for e in SHIPPED} <= SHIPPABLE_LICENCES
    assert {e.licence for e in NOT_SHIPPED} == {"GPL-2.0+", "CeCILL-C"}
    for e in SHIPPED:
        folder = (VENDORED_DIR / e.path).parent
        assert (VENDORED_DIR / e.path).is_file(), e.path
        assert Path(e.path).name in (folder / "SOURCE.txt").read_text(), e.path
        licences = [p for p in folder.iterdir() if p.name in ("LICENSE", "LICENSE.txt")]
        assert licences or e.licence == "public domain", folder
        assert f"`{e.path}`" in manifest and e.licence in manifest, e.path
    assert "public domain" in (VENDORED_DIR / "deephaven-examples/README.md").read_text()
    for e in NOT_SHIPPED:
        assert not (VENDORED_DIR / e.path).exists(), e.path
        assert not (VENDORED_DIR / e.path.split("/")[0]).exists(), e.path
    data_files = {
        str(p.relative_to(VENDORED_DIR))
        for p in VENDORED_DIR.rglob("*")
        if p.suffix.lower() in (".fit", ".gpx", ".json", ".csv")
    }
    assert data_files == {e.path for e in SHIPPED}


def test_default_search_reads_the_shipped_files_and_names_the_absent(
    monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    monkeypatch.delenv(TRACES_ENV, raising=False)
    assert [f.label for f in trace_folders()] == ["data/traces"]
    scan = scan_catalogue()
    assert [le.entry for le in scan.loaded] == list(SHIPPED)
    assert list(scan.missing) == list(NOT_SHIPPED)
    assert all(le.folder.path == VENDORED_DIR for le in scan.loaded)
    text = scan.summary()
    assert "7 of 12 catalogue files loaded" in text
    for e in NOT_SHIPPED:
        assert f"skipped {e.path} ({e.licence}): not found in data/traces" in text
    assert f"{TRACES_ENV} is not set" in text
    with caplog.at_level(logging.WARNING, logger="gcs_tracker.sim.traces"):
        walks = load_catalogue("walk")
    assert {tr.source for tr in walks} == {"developer-types-sample.fit", "ThursMorn.fit"}
    (record,) = caplog.records
    assert "gpsbabel/vitovtt-sample.gpx (GPL-2.0+)" in record.getMessage()
    assert "tracklib/DC_polar_pos.gpx (CeCILL-C)" in record.getMessage()
    assert "bike~gpx" not in record.getMessage()  # a walk scan notes walk files only


def test_env_folder_supplies_the_gpl_entries(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    """A GPL entry is read from $GCS_TRACKER_TRACES when the folder holds it (here a copy
    of the shipped bus trace under the name of gpsbabel's sbn-v13.gpx), with its window;
    the shipped files still come from data/traces, and what neither holds is noted."""
    (tmp_path / "gpsbabel").mkdir()
    shutil.copy(VENDORED_DIR / BUS_GPX, tmp_path / "gpsbabel/sbn-v13.gpx")
    monkeypatch.setenv(TRACES_ENV, str(tmp_path))
    scan = scan_catalogue("car")
    by_file = {le.entry.path: le for le in scan.loaded}
    assert set(by_file) == {"barefoot/x0001-001.json", BUS_GPX, "gpsbabel/sbn-v13.gpx"}
    gpl = by_file["gpsbabel/sbn-v13.gpx"]
    assert gpl.folder.path == tmp_path.resolve() and gpl.folder.label.startswith(TRACES_ENV)
    assert all(tr.t_s[0] >= 1800 - 1 and tr.t_s[-1] <= 2700 + 1 for tr in gpl.traces)
    assert by_file[BUS_GPX].folder.path == VENDORED_DIR
    assert [e.path for e in scan.missing] == ["gpsbabel/mtk_logger_m241.gpx"]
    info = json.loads(json.dumps(scan.as_dict()))
    assert info["kind"] == "car" and info["folders"][1] == "data/traces"
    row = next(x for x in info["loaded"] if x["file"] == "gpsbabel/sbn-v13.gpx")
    assert row["licence"] == "GPL-2.0+" and row["folder"] == f"{TRACES_ENV}={tmp_path}"
    assert row["recordings"] == [tr.source for tr in gpl.traces]
    assert info["missing"] == [{"file": "gpsbabel/mtk_logger_m241.gpx", "licence": "GPL-2.0+"}]
    # without the variable the same entry is reported missing, not silently dropped
    monkeypatch.delenv(TRACES_ENV)
    again = scan_catalogue("car")
    assert "gpsbabel/sbn-v13.gpx" in [e.path for e in again.missing]
    assert "skipped gpsbabel/sbn-v13.gpx (GPL-2.0+)" in again.summary()


def test_env_folder_wins_over_the_shipped_copy(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    (tmp_path / "barefoot").mkdir()
    shutil.copy(VENDORED_DIR / "barefoot/x0001-001.json", tmp_path / "barefoot")
    monkeypatch.setenv(TRACES_ENV, str(tmp_path))
    entry = next(e for e in CATALOGUE if e.path == "barefoot/x0001-001.json")
    (le,) = [le for le in scan_catalogue("car").loaded if le.entry == entry]
    assert le.folder.path == tmp_path.resolve()


def test_env_not_a_folder_is_a_clear_error(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.setenv(TRACES_ENV, str(tmp_path / "absent"))
    with pytest.raises(TraceError, match=f"{TRACES_ENV}=.*absent is not a folder"):
        trace_folders()
    with pytest.raises(TraceError, match=TRACES_ENV):
        load_catalogue("walk")


def test_present_but_unreadable_file_raises_rather_than_being_skipped(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    (tmp_path / "gpsbabel").mkdir()
    (tmp_path / "gpsbabel/bike~gpx.gpx").write_text("<gpx><trk>cut")
    monkeypatch.setenv(TRACES_ENV, str(tmp_path))
    with pytest.raises(TraceError, match=r"bike~gpx\.gpx"):
        scan_catalogue("bike")


def test_no_trace_at_all_is_an_error_naming_where_it_looked(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    monkeypatch.delenv(TRACES_ENV, raising=False)
    monkeypatch.setattr(traces_mod, "VENDORED_DIR", tmp_path / "not-shipped")
    assert trace_folders() == ()
    scan = scan_catalogue("walk")
    assert not scan.loaded and len(scan.missing) == 4
    with pytest.raises(TraceError, match="no real walk trace found in nowhere"):
        scan.require()
    with pytest.raises(TraceError, match=r"no real bike trace found in .*empty"):
        (tmp_path / "empty").mkdir()
        load_catalogue("bike", root=tmp_path / "empty")
    entry = next(e for e in CATALOGUE if e.kind == "car")
    with pytest.raises(TraceError, match=r"barefoot/x0001-001\.json \(Apache-2\.0\) not found"):
        load_entry(entry)
    with pytest.raises(TraceError, match="unknown target kind"):
        scan_catalogue("boat")


# ------------------------------------------------------------------- malformed files


def test_truncated_gpx_raises(tmp_path: Path) -> None:
    text = (VENDORED_DIR / BUS_GPX).read_text()
    bad = tmp_path / "cut.gpx"
    bad.write_text(text[: len(text) // 2])
    with pytest.raises(TraceError, match=r"cut\.gpx"):
        read_traces(bad, "bike")


def test_fit_cut_before_its_first_fix_raises(tmp_path: Path) -> None:
    data = (VENDORED_DIR / "python-fitparse/developer-types-sample.fit").read_bytes()
    bad = tmp_path / "cut.fit"
    bad.write_bytes(data[:100])  # header and definitions only
    with pytest.raises(TraceError, match=r"cut\.fit: not a readable FIT file"):
        read_raw(bad)


ELEMNT_FIT = "python-fitparse/2019-02-17-062644-ELEMNT-297E-195-0.fit"


def test_fit_without_its_final_crc_keeps_every_fix(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    """The shape of a file a head unit did not finish writing: all records, no CRC."""
    data = (VENDORED_DIR / ELEMNT_FIT).read_bytes()
    (whole,) = read_raw(VENDORED_DIR / ELEMNT_FIT)
    bad = tmp_path / "nocrc.fit"
    bad.write_bytes(data[:-2])
    with caplog.at_level(logging.WARNING, logger="gcs_tracker.sim.trace_readers"):
        (kept,) = read_raw(bad)
    assert kept.t_s.size == whole.t_s.size == 13348
    assert np.array_equal(kept.lat_deg, whole.lat_deg) and whole.warnings == ()
    assert len(kept.warnings) == 1 and "kept the 13348 fixes" in kept.warnings[0]
    assert "nocrc.fit: FIT file damaged" in caplog.text


def test_fit_cut_mid_file_keeps_the_fixes_before_the_cut(tmp_path: Path) -> None:
    data = (VENDORED_DIR / "python-fitparse/developer-types-sample.fit").read_bytes()
    (whole,) = read_raw(VENDORED_DIR / "python-fitparse/developer-types-sample.fit")
    bad = tmp_path / "cut.fit"
    bad.write_bytes(data[:5000])
    (kept,) = read_raw(bad)
    n = kept.t_s.size
    assert 50 < n < whole.t_s.size
    assert np.array_equal(kept.lon_deg, whole.lon_deg[:n])
    assert "cut.fit" in kept.warnings[0] and f"kept the {n} fixes" in kept.warnings[0]


def test_fit_with_a_bad_record_keeps_the_fixes_before_it(tmp_path: Path) -> None:
    """A record header that names an undefined local message type (a corrupt byte)."""
    import fitdecode

    src = VENDORED_DIR / "python-fitparse/developer-types-sample.fit"
    (whole,) = read_raw(src)
    n_before, offset = 0, None
    with fitdecode.FitReader(str(src), keep_raw_chunks=True) as fr:
        for frame in fr:
            if isinstance(frame, fitdecode.FitDataMessage) and frame.name == "record":
                if n_before == 1000:
                    offset = frame.chunk.offset
                    break
                n_before += 1
    assert offset is not None
    data = bytearray(src.read_bytes())
    data[offset] = 0x0F  # normal header, data message of local type 15 (never defined)
    bad = tmp_path / "bad.fit"
    bad.write_bytes(bytes(data))
    (kept,) = read_raw(bad)
    assert kept.t_s.size == 1000  # every record before the bad one has a position
    assert np.array_equal(kept.t_s, whole.t_s[:1000])
    assert "local message 15 not defined" in kept.warnings[0]


GPX_TEMPLATE = (
    '<?xml version="1.0" encoding="UTF-8"?>'
    '<{p}gpx xmlns{colon}="http://www.topografix.com/GPX/1/1" version="1.1" creator="t">'
    "<{p}trk><{p}trkseg>"
    '<{p}trkpt lat="{lat}" lon="8.0"><{p}ele>400</{p}ele><{p}time>{time}</{p}time></{p}trkpt>'
    '<{p}trkpt lat="47.0001" lon="8.0"><{p}time>2024-05-01T10:00:10Z</{p}time></{p}trkpt>'
    "</{p}trkseg></{p}trk></{p}gpx>"
)


def _gpx(prefix: str = "", lat: str = "47.0", time_text: str = "2024-05-01T10:00:00") -> str:
    return GPX_TEMPLATE.format(
        p=f"{prefix}:" if prefix else "",
        colon=f":{prefix}" if prefix else "",
        lat=lat,
        time=time_text,
    )


@pytest.mark.parametrize(
    ("name", "content"),
    [
        ("garbage.fit", bytes(range(256)) * 8),
        ("garbage.gpx", b"\x00\xffnot xml at all<<<"),
        ("empty.gpx", b""),
        ("empty.fit", b""),
        ("empty.json", b""),
        ("notrk.gpx", b'<?xml version="1.0"?><gpx version="1.1" creator="x"></gpx>'),
        ("bad.json", b"{not json"),
        ("dict.json", b'{"a": 1}'),
        ("badrow.json", b'[{"point": "POINT(1 2)"}]'),
        ("badwkt.json", b'[{"point": "LINESTRING(1 2)", "time": "2020-01-01T00:00:00Z"}]'),
        ("nocol.csv", b"t_s,lat_deg\n0,1\n"),
        ("badtime.csv", b"time,lat_deg,lon_deg\nyesterday,1,2\n"),
        ("badnum.csv", b"t_s,lat_deg,lon_deg\n0,north,2\n"),
        ("badts.csv", b"t_s,lat_deg,lon_deg\n0,1,2\nsoon,1,2\n"),
        ("notgpx.gpx", b'<?xml version="1.0"?><kml xmlns="http://www.opengis.net/kml/2.2"/>'),
        ("badpt.gpx", _gpx(lat="north").encode()),
        ("track.kml", b"<kml/>"),
    ],
)
def test_malformed_files_raise_trace_error(tmp_path: Path, name: str, content: bytes) -> None:
    path = tmp_path / name
    path.write_bytes(content)
    with pytest.raises(TraceError, match=re.escape(name)):
        read_traces(path, "walk")


@pytest.mark.parametrize(
    ("content", "message"),
    [
        (b"t_s,lat_deg,lon_deg\n0,north,2\n", "row 0: could not convert string to float: 'north'"),
        (b"t_s,lat_deg,lon_deg\n0,1,2\nsoon,1,2\n", "row 1: t_s 'soon' is not a number of seconds"),
        (b"time,lat_deg,lon_deg\nyesterday,1,2\n", "row 0: unreadable time 'yesterday'"),
    ],
)
def test_a_bad_csv_cell_is_named_in_the_error(tmp_path: Path, content: bytes, message: str) -> None:
    path = tmp_path / "bad.csv"
    path.write_bytes(content)
    with pytest.raises(TraceError, match=re.escape(message)):
        read_raw(path)


def test_csv_with_the_documented_numeric_t_s_column(tmp_path: Path) -> None:
    path = tmp_path / "t.csv"
    path.write_text(
        "t_s,lat_deg,lon_deg,alt_m\n0,47.0,8.0,400\n1.5,47.00001,8.0,401\n3,47.00002,8,\n"
    )
    (raw,) = read_raw(path)
    assert raw.t_s.tolist() == [0.0, 1.5, 3.0] and raw.epoch_s == 0.0
    assert raw.alt_m.tolist() == [400.0, 401.0, 0.0]


def test_csv_saved_by_excel_with_a_bom_crlf_and_semicolons(tmp_path: Path) -> None:
    """Excel's "CSV UTF-8": a byte order mark, CRLF line ends; in many locales ';'."""
    rows = ["t_s,lat_deg,lon_deg", "0,47.0,8.0", "1,47.00001,8.0"]
    for sep in (",", ";", "\t"):
        path = tmp_path / "excel.csv"
        path.write_bytes(b"\xef\xbb\xbf" + "\r\n".join(r.replace(",", sep) for r in rows).encode())
        (raw,) = read_raw(path)
        assert raw.t_s.tolist() == [0.0, 1.0] and raw.lat_deg.tolist() == [47.0, 47.00001]
    path = tmp_path / "excel.json"
    path.write_bytes(
        b"\xef\xbb\xbf" + json.dumps([{"t_s": 0, "lat_deg": 1, "lon_deg": 2}]).encode()
    )
    assert read_raw(path)[0].lon_deg.tolist() == [2.0]


def test_gpx_times_without_a_zone_are_utc_whatever_the_host_zone(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    path = tmp_path / "naive.gpx"
    path.write_text(_gpx(time_text="2024-05-01T10:00:00"))
    utc_s = 1714557600.0  # 2024-05-01T10:00:00Z
    monkeypatch.setenv("TZ", "Asia/Kolkata")  # UTC+5:30
    time.tzset()
    try:
        (raw,) = read_raw(path)
    finally:
        monkeypatch.undo()
        time.tzset()
    assert raw.epoch_s == utc_s
    assert raw.t_s.tolist() == [0.0, 10.0]  # the second point says Z: same zone


def test_gpx_with_a_namespace_prefix_reads_like_the_plain_one(tmp_path: Path) -> None:
    plain, prefixed = tmp_path / "plain.gpx", tmp_path / "prefixed.gpx"
    plain.write_text(_gpx())
    prefixed.write_text(_gpx(prefix="gpx"))
    assert "<gpx:trkpt" in prefixed.read_text()
    (a,), (b,) = read_raw(plain), read_raw(prefixed)
    assert b.t_s.tolist() == a.t_s.tolist() == [0.0, 10.0]
    assert b.lat_deg.tolist() == a.lat_deg.tolist() == [47.0, 47.0001]
    assert b.alt_m.tolist() == [400.0, 0.0]


def test_missing_file_raises(tmp_path: Path) -> None:
    with pytest.raises(TraceError, match="no such"):
        read_traces(tmp_path / "absent.gpx", "walk")


# ----------------------------------------------------------- simple CSV / JSON forms


def _straight_track_geodetic(n: int, speed_m_s: float, course_rad: float) -> np.ndarray:
    origin = GeoOrigin(47.0, 8.0, 0.0)
    t = np.arange(n, dtype=float)
    enu = np.stack(
        [speed_m_s * t * math.sin(course_rad), speed_m_s * t * math.cos(course_rad), 0 * t], -1
    )
    return enu_to_geodetic(origin, enu)


def test_csv_iso_and_json_seconds_give_known_speed_and_course(tmp_path: Path) -> None:
    geo = _straight_track_geodetic(120, 7.0, math.radians(30.0))
    csv_path = tmp_path / "t.csv"
    lines = ["time,lat_deg,lon_deg,alt_m"] + [
        f"2024-05-01T10:{i // 60:02d}:{i % 60:02d}Z,{la:.9f},{lo:.9f},{al:.2f}"
        for i, (la, lo, al) in enumerate(geo)
    ]
    csv_path.write_text("\n".join(lines) + "\n")
    json_path = tmp_path / "t.json"
    json_path.write_text(
        json.dumps(
            [{"t_s": float(i), "lat_deg": la, "lon_deg": lo} for i, (la, lo, _) in enumerate(geo)]
        )
    )
    for path in (csv_path, json_path):
        (tr,) = read_traces(path, "bike")
        assert tr.t_s[0] == 0.0 and tr.t_s[-1] == 119.0
        assert np.allclose(tr.speed_m_s, 7.0, rtol=1e-3)
        assert np.allclose(tr.cog_rad, math.radians(30.0), atol=1e-3)
        assert np.allclose(tr.a_lat_m_s2, 0.0, atol=1e-3)
        assert np.allclose(tr.pos_m[0], 0.0, atol=1e-6)  # origin = first fix


# --------------------------------------------------------------- cleaning (synthetic)


def _line(n: int = 100, v: float = 1.5) -> tuple[np.ndarray, np.ndarray]:
    t = np.arange(n, dtype=float)
    return t, np.stack([v * t, 0.2 * v * t], -1)


def test_single_spike_removed_and_flagged() -> None:
    t, p = _line()
    p[40] += (300.0, 0.0)
    segs, rep = tc.clean_fixes(t, p, tc.CleaningOptions.for_kind("walk"))
    assert rep.n_glitch == 1 and rep.n_segments == 1 and len(segs) == 1
    assert 40.0 not in segs[0].t_s
    _, _, flags = tc.resample(segs[0])
    assert flags[40] & tc.FLAG_GLITCH and not flags[30]


def test_permanent_jump_splits() -> None:
    t, p = _line()
    p[50:] += (2000.0, 0.0)
    segs, rep = tc.clean_fixes(t, p, tc.CleaningOptions.for_kind("walk"))
    assert rep.n_jumps == 1 and len(segs) == 2
    assert segs[0].t_s[-1] == 49.0 and segs[1].t_s[0] == 50.0


def test_repeats_dropped_but_long_stop_kept() -> None:
    t, p = _line()
    p[20:22] = p[19]  # device repeated a fix twice (2 s), then caught up
    p[60:] = p[60:] - p[60] + p[59]  # shift so the track continues from the stop
    p[60:90] = p[59]  # a 31 s stop
    p[90:] += p[59] - p[90] + (1.5, 0.3)
    segs, rep = tc.clean_fixes(t, p, tc.CleaningOptions.for_kind("walk"))
    kept = segs[0].t_s
    assert 20.0 not in kept and 21.0 not in kept  # short repeat dropped
    assert 59.0 in kept and 89.0 in kept and 70.0 not in kept  # stop: first and last kept
    _, pos, _ = tc.resample(segs[0])
    assert np.allclose(pos[60:90], p[59])  # still stationary after resampling
    assert rep.n_repeated == 2 + 29  # fixes 20-21, and 60-88 of the stop 59-89


def test_gaps_bridged_or_split() -> None:
    t, p = _line(200, 1.5)
    keep = np.ones(200, bool)
    keep[50:60] = False  # a 11 s gap: bridged
    keep[120:170] = False  # a 51 s gap with 75 m of motion: split
    segs, rep = tc.clean_fixes(t[keep], p[keep], tc.CleaningOptions.for_kind("walk"))
    assert rep.n_gaps_bridged == 1 and rep.n_gaps_split == 1 and len(segs) == 2
    _, _, flags = tc.resample(segs[0])
    assert np.all(flags[50:60] & tc.FLAG_BRIDGED) and not np.any(flags[:49] & tc.FLAG_BRIDGED)


def test_non_increasing_times_dropped_and_too_few_raise() -> None:
    t = np.array([0.0, 1.0, 1.0, 0.5, 2.0])
    p = np.stack([t, t], -1)
    _, rep = tc.clean_fixes(t, p, tc.CleaningOptions())
    assert rep.n_not_increasing == 2
    with pytest.raises(TraceError):
        tc.clean_fixes([0.0], [[0.0, 0.0]], tc.CleaningOptions())
    with pytest.raises(TraceError):
        tc.CleaningOptions.for_kind("boat")


@settings(max_examples=40, deadline=None)
@given(
    v=st.floats(0.5, 7.0),
    turn=st.floats(-0.1, 0.1),
    spike_at=st.integers(5, 90),
    spike_m=st.floats(100.0, 5000.0),
    angle=st.floats(0.0, 2 * math.pi),
)
def test_property_clean_track_kept_and_spike_removed(
    v: float, turn: float, spike_at: int, spike_m: float, angle: float
) -> None:
    t = np.arange(100, dtype=float)
    psi = turn * t
    vel = v * np.stack([np.sin(psi), np.cos(psi)], -1)
    p = np.cumsum(vel, axis=0)
    opts = tc.CleaningOptions.for_kind("walk")
    segs, rep = tc.clean_fixes(t, p, opts)
    assert len(segs) == 1 and segs[0].t_s.size == 100 and rep.n_glitch == 0
    p2 = p.copy()
    p2[spike_at] += spike_m * np.array([math.cos(angle), math.sin(angle)])
    segs, rep = tc.clean_fixes(t, p2, opts)
    assert rep.n_glitch == 1 and len(segs) == 1
    assert np.array_equal(segs[0].t_s, np.delete(t, spike_at))


# ----------------------------------------------------------------------- kinematics


@settings(max_examples=30, deadline=None)
@given(v=st.floats(1.0, 15.0), r=st.floats(50.0, 500.0), cw=st.booleans())
def test_property_circle_kinematics(v: float, r: float, cw: bool) -> None:
    """Uniform circular motion: speed v, a_lon 0, a_lat = +-v^2/r (clockwise positive)."""
    t = np.arange(200, dtype=float)
    w = v / r * (1 if cw else -1)  # course rate, clockwise positive
    psi = w * t
    # position of a point moving on course psi(t) (0 = north, clockwise)
    pos = np.stack([(1 - np.cos(psi)) / w * v, np.sin(psi) / w * v], -1)
    kin = tc.kinematics(pos, 1.0)
    inner = slice(2, -2)
    # central differences of a chord shrink speed by sinc(w dt)
    assert np.allclose(kin.speed_m_s[inner], v * np.sinc(w / np.pi), rtol=1e-6)
    assert np.allclose(kin.a_lon_m_s2[inner], 0.0, atol=1e-6)
    # the central-difference velocity is exactly tangent, so dpsi/dt = w exactly
    assert np.allclose(kin.a_lat_m_s2[inner], v * np.sinc(w / np.pi) * w, rtol=1e-6)
    if abs(w) < 0.05:  # and for gentle turns that is v^2 / r
        assert np.allclose(kin.a_lat_m_s2[inner], np.sign(w) * v * v / r, rtol=0.01)
    assert np.allclose(tc.wrap_pi(kin.cog_rad[inner] - psi[inner] % (2 * np.pi)), 0, atol=1e-6)


def test_course_held_while_stationary() -> None:
    t = np.arange(30, dtype=float)
    x = np.concatenate([np.arange(10) * 2.0, np.full(10, 18.0), 18.0 + np.arange(1, 11) * 2.0])
    pos = np.stack([x, np.zeros(30)], -1)  # moving east, stop, east again
    kin = tc.kinematics(pos, 1.0)
    assert np.allclose(kin.cog_rad, math.pi / 2)
    assert np.allclose(kin.speed_m_s[12:18], 0.0)
    assert t.size == kin.speed_m_s.size
