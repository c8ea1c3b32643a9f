"""Trace readers, cleaning and kinematics: on every shared real file, on malformed files,
and on synthetic arrays with known answers."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gcs_tracker.core.geodesy import GeoOrigin, enu_to_geodetic
from gcs_tracker.errors import TraceError
from gcs_tracker.sim import trace_cleaning as tc
from gcs_tracker.sim.traces import (
    CATALOGUE,
    TRACES_ENV,
    CatalogueEntry,
    RawTrack,
    Trace,
    apply_windows,
    load_entry,
    make_traces,
    read_raw,
    read_traces,
    traces_dir,
)

EARTH_R_M = 6371008.8  # mean radius, for an independent haversine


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
def shared_dir() -> Path:
    try:
        return traces_dir()
    except TraceError as exc:
        pytest.skip(str(exc))


@pytest.fixture(scope="module")
def raw_tracks(shared_dir: Path) -> dict[str, list[RawTrack]]:
    """Each shared file read once (FIT decoding is the slow part of this module)."""
    return {e.path: read_raw(shared_dir / e.path) for e in CATALOGUE}


@pytest.fixture(scope="module")
def loaded(raw_tracks: dict[str, list[RawTrack]]) -> dict[str, list[Trace]]:
    """What load_entry gives, built from the cached raw tracks."""
    return {
        e.path: apply_windows(make_traces(raw_tracks[e.path], e.kind), e.windows_s, e.path)
        for e in CATALOGUE
    }


def test_load_entry_equals_read_clean_window(
    shared_dir: Path, loaded: dict[str, list[Trace]]
) -> None:
    entry = next(e for e in CATALOGUE if e.path == "gpsbabel/mtk_logger_m241.gpx")
    direct = load_entry(entry, root=shared_dir)
    assert [tr.source for tr in direct] == [tr.source for tr in loaded[entry.path]]
    for a, b in zip(direct, loaded[entry.path], strict=True):
        assert np.array_equal(a.pos_m, b.pos_m)


# ------------------------------------------------------------------ shared real traces


@pytest.mark.parametrize("entry", CATALOGUE, ids=lambda e: e.path.split("/")[-1])
def test_reader_reproduces_manifest_speeds(
    raw_tracks: dict[str, list[RawTrack]], entry: CatalogueEntry
) -> None:
    """Raw fixes, consecutive haversine speeds: the MANIFEST's median and p95."""
    raws = raw_tracks[entry.path]
    speeds = np.concatenate([haversine_speeds(r.t_s, r.lat_deg, r.lon_deg) for r in raws])
    assert np.median(speeds) == pytest.approx(entry.median_speed_m_s, rel=0.05)
    assert np.percentile(speeds, 95) == pytest.approx(entry.p95_speed_m_s, rel=0.05)


@pytest.mark.parametrize("entry", CATALOGUE, ids=lambda e: e.path.split("/")[-1])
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
    assert len(loaded["tracklib/DC_polar_pos.gpx"]) == 10  # one Trace per <trk>
    mtk = loaded["gpsbabel/mtk_logger_m241.gpx"]
    assert len(mtk) == 2  # the two driving windows; the walk between is left out
    assert mtk[0].t_s[-1] <= 600 and mtk[1].t_s[0] >= 1200
    bus = loaded["movingpandas/304 to UL 2019-02-18 0745.gpx"]
    assert bus[0].report is not None and bus[0].report.max_bridged_gap_s >= 100  # bus stops
    assert np.any(bus[0].flags & tc.FLAG_BRIDGED)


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


def test_env_var_overrides_and_missing_dir_is_clear(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    monkeypatch.setenv(TRACES_ENV, str(tmp_path))
    assert traces_dir() == tmp_path
    monkeypatch.setenv(TRACES_ENV, str(tmp_path / "absent"))
    with pytest.raises(TraceError, match=TRACES_ENV):
        traces_dir()


# ------------------------------------------------------------------- malformed files


def test_truncated_gpx_raises(shared_dir: Path, tmp_path: Path) -> None:
    text = (shared_dir / "gpsbabel/bike~gpx.gpx").read_text()
    bad = tmp_path / "cut.gpx"
    bad.write_text(text[: len(text) // 2])
    with pytest.raises(TraceError, match=r"cut\.gpx"):
        read_traces(bad, "bike")


def test_truncated_fit_raises(shared_dir: Path, tmp_path: Path) -> None:
    data = (shared_dir / "python-fitparse/developer-types-sample.fit").read_bytes()
    bad = tmp_path / "cut.fit"
    bad.write_bytes(data[:5000])
    with pytest.raises(TraceError, match=r"cut\.fit"):
        read_traces(bad, "walk")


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
        ("track.kml", b"<kml/>"),
    ],
)
def test_malformed_files_raise_trace_error(tmp_path: Path, name: str, content: bytes) -> None:
    path = tmp_path / name
    path.write_bytes(content)
    with pytest.raises(TraceError):
        read_traces(path, "walk")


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
