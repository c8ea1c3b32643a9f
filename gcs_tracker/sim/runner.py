"""Run independent simulation tasks in parallel: local processes by default, Dask on request.

A task is a picklable callable applied to a picklable argument; results come back in the
order of the arguments, whatever order they finish in, so a study's output depends only
on its seed, never on the number of workers or on the scheduler. Each task carries a
``weight`` (the number of Monte-Carlo runs it simulates) so the progress bar counts runs.

Three back ends, one function:

- ``workers == 1``: in this process, one task after the other (simplest to debug);
- ``workers > 1`` (default: the cores this process may use): a local process pool
  (``forkserver`` start method: no fork of a threaded parent); BLAS threads in the workers
  are pinned to one so that N workers use N cores; the tasks are started heaviest first
  (by weight, ties in order), so the workers finish together;
- ``scheduler="tcp://host:port"``: a running ``dask.distributed`` scheduler; the tasks are
  submitted as futures and gathered as they complete.
"""

from __future__ import annotations

import multiprocessing
import os
from collections.abc import Callable, Sequence
from concurrent.futures import Future, ProcessPoolExecutor, as_completed
from typing import Any, TypeVar

from tqdm import tqdm

from gcs_tracker.errors import ConfigError

ArgT = TypeVar("ArgT")
ResT = TypeVar("ResT")

_SINGLE_THREAD_ENV = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


def available_cores() -> int:
    """Number of cores this process may run on (``os.sched_getaffinity`` where available)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


def _single_thread_worker() -> None:
    """Process-pool initializer: one BLAS/OpenMP thread per worker process."""
    for name in _SINGLE_THREAD_ENV:
        os.environ[name] = "1"


def start_order(weights: Sequence[int]) -> list[int]:
    """Task indices heaviest first, ties in their given order.

    A pool that starts the long tasks first ends with the short ones (the remainder
    chunks of a configuration, say), so no worker idles while another runs a long one.
    """
    return sorted(range(len(weights)), key=lambda i: -weights[i])


def _progress(total: int, desc: str, enabled: bool) -> tqdm[Any]:
    return tqdm(total=total, desc=desc, unit="run", disable=not enabled, leave=True)


def run_tasks(
    fn: Callable[[ArgT], ResT],
    args: Sequence[ArgT],
    *,
    weights: Sequence[int] | None = None,
    workers: int | None = None,
    scheduler: str | None = None,
    progress: bool = True,
    desc: str = "",
    connect_timeout_s: float = 10.0,
) -> list[ResT]:
    """Apply ``fn`` to every element of ``args`` and return the results in order.

    Parameters
    ----------
    fn : callable
        A module-level (picklable) function of one argument.
    args : sequence
        The task arguments (picklable).
    weights : sequence of int, optional
        Progress units per task (e.g. Monte-Carlo runs); 1 each by default.
    workers : int, optional
        Local worker processes; default: every core this process may use. 1 runs in
        this process. Ignored when ``scheduler`` is given.
    scheduler : str, optional
        Address of a running ``dask.distributed`` scheduler (``tcp://host:port``).
    progress : bool
        Show a tqdm progress bar (on stderr).
    desc : str
        Label of the progress bar.
    connect_timeout_s : float
        How long to wait for the Dask scheduler before giving up.

    Returns
    -------
    list
        ``[fn(a) for a in args]``, in the order of ``args``.

    Raises
    ------
    ConfigError
        For a bad worker count, a weight list of the wrong length, or an unreachable
        scheduler. Exceptions raised by ``fn`` propagate unchanged.
    """
    n = len(args)
    w = [1] * n if weights is None else [int(x) for x in weights]
    if len(w) != n:
        raise ConfigError(f"weights has {len(w)} entries for {n} tasks")
    if workers is not None and workers < 1:
        raise ConfigError(f"workers must be >= 1, got {workers}")
    if n == 0:
        return []
    if scheduler is not None:
        return _run_dask(fn, args, w, scheduler, progress, desc, connect_timeout_s)
    n_workers = min(available_cores() if workers is None else workers, n)
    if n_workers == 1:
        return _run_serial(fn, args, w, progress, desc)
    return _run_pool(fn, args, w, n_workers, progress, desc)


def _run_serial(
    fn: Callable[[ArgT], ResT], args: Sequence[ArgT], w: list[int], progress: bool, desc: str
) -> list[ResT]:
    out: list[ResT] = []
    with _progress(sum(w), desc, progress) as bar:
        for a, wi in zip(args, w, strict=True):
            out.append(fn(a))
            bar.update(wi)
    return out


def _run_pool(
    fn: Callable[[ArgT], ResT],
    args: Sequence[ArgT],
    w: list[int],
    n_workers: int,
    progress: bool,
    desc: str,
) -> list[ResT]:
    ctx = multiprocessing.get_context("forkserver")
    results: dict[int, ResT] = {}
    with ProcessPoolExecutor(
        max_workers=n_workers, mp_context=ctx, initializer=_single_thread_worker
    ) as pool:
        futures: dict[Future[ResT], int] = {pool.submit(fn, args[i]): i for i in start_order(w)}
        with _progress(sum(w), desc, progress) as bar:
            for fut in as_completed(futures):
                i = futures[fut]
                results[i] = fut.result()
                bar.update(w[i])
    return [results[i] for i in range(len(args))]


def _run_dask(
    fn: Callable[[ArgT], ResT],
    args: Sequence[ArgT],
    w: list[int],
    scheduler: str,
    progress: bool,
    desc: str,
    connect_timeout_s: float,
) -> list[ResT]:
    import dask.distributed

    dist: Any = dask.distributed  # untyped library: keep its calls out of mypy's way

    try:
        client = dist.Client(scheduler, timeout=f"{connect_timeout_s}s")
    except (OSError, TimeoutError) as exc:
        raise ConfigError(f"cannot reach the Dask scheduler at {scheduler!r}: {exc}") from exc
    results: dict[int, ResT] = {}
    try:
        # pure=False: identical arguments are still separate runs (no result caching).
        futures = client.map(fn, list(args), pure=False)
        index = {fut.key: i for i, fut in enumerate(futures)}
        with _progress(sum(w), desc, progress) as bar:
            for fut in dist.as_completed(futures):
                i = index[fut.key]
                results[i] = fut.result()
                bar.update(w[i])
    finally:
        client.close()
    return [results[i] for i in range(len(args))]
