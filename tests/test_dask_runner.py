"""The parallel runner: same ordered results serially, on a local process pool and on Dask."""

from __future__ import annotations

import math

import pytest

from gcs_tracker.errors import ConfigError
from gcs_tracker.sim import runner

ARGS = [7, 3, 11, 0, 5, 2, 9]
EXPECTED = [math.factorial(a) for a in ARGS]


def test_serial_keeps_order() -> None:
    assert runner.run_tasks(math.factorial, ARGS, workers=1, progress=False) == EXPECTED


def test_process_pool_keeps_order() -> None:
    out = runner.run_tasks(math.factorial, ARGS, weights=[2] * len(ARGS), workers=2, progress=False)
    assert out == EXPECTED


def test_the_pool_starts_the_heaviest_tasks_first_and_keeps_the_order() -> None:
    assert runner.start_order([15, 35, 35, 15, 35]) == [1, 2, 4, 0, 3]
    assert runner.start_order([1, 1, 1]) == [0, 1, 2]
    weights = [1, 5, 2, 5, 1, 3, 4]
    out = runner.run_tasks(math.factorial, ARGS, weights=weights, workers=2, progress=False)
    assert out == EXPECTED


def test_bad_arguments_are_config_errors() -> None:
    with pytest.raises(ConfigError, match="weights"):
        runner.run_tasks(math.factorial, ARGS, weights=[1], workers=1)
    with pytest.raises(ConfigError, match="workers"):
        runner.run_tasks(math.factorial, ARGS, workers=0)
    assert runner.run_tasks(math.factorial, [], workers=1) == []


@pytest.mark.integration
def test_dask_local_cluster_keeps_order() -> None:
    distributed = pytest.importorskip("dask.distributed")
    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None
    ) as cluster:
        out = runner.run_tasks(
            math.factorial, ARGS, scheduler=cluster.scheduler_address, progress=False
        )
    assert out == EXPECTED


def test_unreachable_scheduler_is_config_error() -> None:
    pytest.importorskip("dask.distributed")
    with pytest.raises(ConfigError, match="Dask scheduler"):
        runner.run_tasks(
            math.factorial,
            ARGS,
            scheduler="tcp://127.0.0.1:9",
            progress=False,
            connect_timeout_s=1.0,
        )


@pytest.mark.integration
@pytest.mark.slow
@pytest.mark.batch  # a two-process cluster: below the real-time flights' CPU priority (conftest.py)
def test_a_study_on_dask_equals_the_local_study() -> None:
    distributed = pytest.importorskip("dask.distributed")
    from gcs_tracker.sim.closed_loop import SimConfig
    from gcs_tracker.sim.studies import run_study
    from gcs_tracker.sim.traces import load_catalogue

    traces = {"walk": load_catalogue("walk")}  # the shipped traces at least
    kw = {"traces_by_kind": traces, "sim": SimConfig(duration_s=20.0), "n_particles": 20}
    local = run_study("fov", 2, 4, workers=1, progress=False, chunk_runs=1, **kw)
    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None
    ) as cluster:
        remote = run_study(
            "fov", 2, 4, scheduler=cluster.scheduler_address, progress=False, chunk_runs=1, **kw
        )
    assert [r["fov_deg"] for r in remote] == [r["fov_deg"] for r in local]
    for a, b in zip(local, remote, strict=True):
        for k in ("out_of_frame_pct", "normalized_flight_time_pct", "mean_altitude_m"):
            assert b[k] == pytest.approx(a[k], rel=1e-9, abs=1e-9), k
