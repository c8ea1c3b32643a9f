"""Trade studies: a reduced rejection study shows the paper's effects; rows, seeds, CLI."""

from __future__ import annotations

import json
import math
import os
import statistics
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from gcs_tracker.errors import ConfigError
from gcs_tracker.sim import study_cli
from gcs_tracker.sim import traces as traces_mod
from gcs_tracker.sim.closed_loop import SimConfig
from gcs_tracker.sim.studies import (
    ChunkTask,
    StudyConfig,
    aggregate,
    run_chunk,
    run_study,
    study_configs,
)
from gcs_tracker.sim.traces import TRACES_ENV, load_catalogue


@pytest.fixture(scope="module")
def walk_traces() -> list:  # type: ignore[type-arg]
    return load_catalogue("walk")  # the shipped data/traces at least: never skipped


# a pool of one process per core: below the real-time flights' CPU priority (conftest.py)
@pytest.mark.slow
@pytest.mark.batch
def test_reduced_rejection_study_shows_the_effects(walk_traces: list) -> None:  # type: ignore[type-arg]
    rows = run_study(
        "rejection",
        4,
        seed=1,
        traces_by_kind={"walk": walk_traces},
        sim=SimConfig(duration_s=300.0),
        n_particles=60,
        chunk_runs=2,
        progress=False,
    )
    by = {(r["camera"], r["rejection"]): r for r in rows}
    assert len(rows) == 4
    for cam in ("gimbaled", "fixed"):
        off, on = by[(cam, False)], by[(cam, True)]
        assert on["out_of_frame_pct"] < 0.6 * off["out_of_frame_pct"], cam
        assert on["mean_altitude_m"] < off["mean_altitude_m"], cam
        assert on["rogue_rejected"] == 1.0  # the rogue, not a regular target, goes
        assert off["n_rejections"] == 0.0
    for r in rows:
        assert r["normalized_flight_time_pct"] > 90.0
        assert r["runs"] == 4 and r["seed"] == 1 and r["target_kind"] == "walk"
        assert r["fov_deg"] == 70.0 and r["buffer"] == 0.0 and r["z_max_m"] == 200.0


def test_chunking_does_not_change_a_run(walk_traces: list) -> None:  # type: ignore[type-arg]
    cfg = study_configs("rejection")[3]  # fixed camera, rejection on
    sim = SimConfig(duration_s=40.0)
    whole = run_chunk(ChunkTask(cfg, 3, (0, 1), 9, sim, 30, tuple(walk_traces)))
    parts = [run_chunk(ChunkTask(cfg, 3, (r,), 9, sim, 30, tuple(walk_traces))) for r in (0, 1)]
    for a, (b,) in zip(whole, parts, strict=True):
        for k in ("out_of_frame_pct", "normalized_flight_time_pct", "mean_altitude_m"):
            assert a[k] == pytest.approx(b[k], rel=1e-9, abs=1e-9), k
    again = run_chunk(ChunkTask(cfg, 3, (0, 1), 9, sim, 30, tuple(walk_traces)))
    for a, b in zip(whole, again, strict=True):  # reproducible from the seed (to rounding:
        for k in ("out_of_frame_pct", "normalized_flight_time_pct", "mean_tilt_deg"):  # BLAS)
            assert a[k] == pytest.approx(b[k], rel=1e-9, abs=1e-9), k


def test_aggregate_means_and_standard_errors() -> None:
    cfg = StudyConfig("fov", "fixed", False, "walk", 0.0, 90.0, 1000.0, False)
    vals = [10.0, 14.0, 21.0, 13.0]
    runs = [{"out_of_frame_pct": v, "mean_altitude_m": 2 * v} for v in vals]
    row = aggregate(cfg, runs, seed=3)
    assert row["camera"] == "fixed" and row["fov_deg"] == 90.0 and row["runs"] == 4
    assert row["out_of_frame_pct"] == pytest.approx(statistics.fmean(vals))
    se = statistics.stdev(vals) / math.sqrt(len(vals))
    assert row["out_of_frame_pct_se"] == pytest.approx(se)
    assert row["mean_altitude_m_se"] == pytest.approx(2 * se)
    assert math.isnan(row["normalized_flight_time_pct"])  # missing metric: NaN, not 0


def test_study_definitions_follow_the_paper() -> None:
    rej = study_configs("rejection")
    assert [(c.camera, c.rejection) for c in rej] == [
        ("gimbaled", False),
        ("gimbaled", True),
        ("fixed", False),
        ("fixed", True),
    ]
    assert all(c.rogue and c.z_max_m == 200.0 and c.fov_deg == 70.0 for c in rej)
    buf = study_configs("buffer")
    assert {c.target_kind for c in buf} == {"walk", "bike", "car"}
    assert all(not c.rejection and c.z_max_m == 1000.0 for c in buf)
    fov = study_configs("fov")
    assert len({c.fov_deg for c in fov}) >= 4 and all(c.buffer == 0.0 for c in fov)
    with pytest.raises(ConfigError):
        study_configs("nope")
    with pytest.raises(ConfigError):
        run_study("rejection", 0, 1, traces_by_kind={})


def test_study_cli_writes_rows_table_and_plot(
    tmp_path: Path,
    walk_traces: list,  # type: ignore[type-arg]
    capsys: pytest.CaptureFixture[str],
) -> None:
    code = study_cli.main(
        [
            "rejection",
            "--runs",
            "1",
            "--duration-s",
            "30",
            "--particles",
            "20",
            "--workers",
            "1",
            "--out",
            str(tmp_path),
            "--no-progress",
        ]
    )
    assert code == 0
    rows = json.loads((tmp_path / "rejection.json").read_text())
    assert len(rows) == 4
    keys = {"camera", "rejection", "target_kind", "buffer", "fov_deg", "runs", "seed"}
    keys |= {"out_of_frame_pct", "normalized_flight_time_pct", "mean_altitude_m", "mean_tilt_deg"}
    keys |= {"out_of_frame_pct_se", "normalized_flight_time_pct_se", "mean_altitude_m_se"}
    for r in rows:
        assert keys <= set(r)
        assert r["camera"] in ("gimbaled", "fixed") and isinstance(r["rejection"], bool)
    md = (tmp_path / "rejection.md").read_text()
    assert "(paper 61)" in md and "The paper's findings, checked" in md
    # the traces used are named: in the JSON rows, in the report and on stdout
    out = capsys.readouterr().out
    shipped = ["python-fitparse/developer-types-sample.fit", "deephaven-examples/ThursMorn.fit"]
    for r in rows:
        loaded = {x["file"]: x for x in r["traces"]["loaded"]}
        assert set(shipped) <= set(loaded) and r["traces"]["kind"] == "walk"
        assert all(x["folder"] for x in loaded.values())
        assert r["recordings_drawn"] and set(r["recordings_drawn"]) <= {
            s for x in loaded.values() for s in x["recordings"]
        }
    for f in shipped:
        assert f"`{f}` (" in md and f"loaded {f} (" in out
    assert f"drawn in the runs: `{rows[0]['recordings_drawn'][0]}`" in md
    if not os.environ.get(TRACES_ENV):
        assert "not found, so not used: `gpsbabel/vitovtt-sample.gpx` (GPL-2.0+)" in md
        assert "skipped gpsbabel/vitovtt-sample.gpx (GPL-2.0+)" in out
    assert (tmp_path / "rejection.png").stat().st_size > 10_000


def test_tracker_params_of_a_configuration() -> None:
    cfg = StudyConfig("buffer", "fixed", False, "bike", 0.3, 50.0, 1000.0, False)
    p = cfg.tracker_params(n_particles=77)
    assert not p.camera.gimbaled and p.camera.buffer == 0.3
    assert p.camera.fov_h_rad == pytest.approx(np.radians(50.0))
    assert p.altitude.z_max_m == 1000.0 and not p.rejection.enabled
    assert p.estimator.n_particles == 77
    assert replace(cfg, camera="gimbaled").tracker_params(10).camera.gimbaled


def test_study_cli_without_any_real_trace_fails_clearly(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """No silent fallback to synthetic targets: the study stops and says where it looked."""
    monkeypatch.delenv(TRACES_ENV, raising=False)
    monkeypatch.setattr(traces_mod, "VENDORED_DIR", tmp_path / "no-data")
    code = study_cli.main(["fov", "--runs", "1", "--out", str(tmp_path / "out"), "--no-progress"])
    assert code == 2
    err = capsys.readouterr().err
    assert "no real walk trace found" in err and TRACES_ENV in err
    assert not (tmp_path / "out").exists()
