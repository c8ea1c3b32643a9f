"""Where the service's Tracker runs: a worker thread, or a child process of its own.

The service never calls the core from its event loop: each control step hands the
queued operations (fixes, stale, drop) and the vehicle observation to a *stepper*,
which applies them in order and steps, off the loop.

* :class:`ThreadStepper` runs the given tracker in a worker thread (tests inspect it);
  the numerics still share the GIL with the event loop.
* :class:`ProcessStepper` builds the tracker in a child process from a picklable
  factory and talks to it over a pipe: the event loop (setpoint stream, telemetry,
  intake) keeps its timing whatever the step costs. The service uses it.

Both return ``(output or None, refusal messages, InputError or None)``.
"""

from __future__ import annotations

import asyncio
import contextlib
import multiprocessing as mp
from collections.abc import Callable
from multiprocessing.connection import Connection
from typing import Any, Protocol

from gcs_tracker.errors import InputError, LinkError

Op = tuple[str, str, tuple[Any, ...]]  # ("add_fix" | "mark_stale" | "drop", target id, args)
StepResult = tuple[Any, list[str], InputError | None]


def apply_and_step(tracker: Any, ops: list[Op], obs: Any | None) -> StepResult:
    """Apply the queued operations in order, then step if there is an observation.

    A refused operation (``InputError``) is reported and changes nothing; so is a
    refused observation.
    """
    refusals = []
    for op, tid, args in ops:
        try:
            if op == "add_fix":
                t_s, pos, speed, course = args
                tracker.add_fix(tid, t_s, pos, speed_m_s=speed, cog_rad=course)
            elif op == "mark_stale":
                tracker.mark_stale(tid)
            elif op == "drop":
                tracker.drop(tid)
            else:
                raise InputError(f"unknown tracker operation {op!r}")
        except InputError as exc:
            refusals.append(f"{op} {tid}: {exc}")
    if obs is None:
        return None, refusals, None
    try:
        return tracker.step(obs), refusals, None
    except InputError as exc:
        return None, refusals, exc


class Stepper(Protocol):
    async def start(self) -> None: ...
    async def step(self, ops: list[Op], obs: Any | None) -> StepResult: ...
    async def close(self) -> None: ...


class ThreadStepper:
    """The tracker object itself, stepped in a worker thread."""

    def __init__(self, tracker: Any) -> None:
        self.tracker = tracker

    async def start(self) -> None:
        return None

    async def step(self, ops: list[Op], obs: Any | None) -> StepResult:
        return await asyncio.to_thread(apply_and_step, self.tracker, ops, obs)

    async def close(self) -> None:
        return None


def _child(conn: Connection, factory: Callable[[], Any]) -> None:
    """The child process: build the tracker, then serve step requests until None."""
    import signal

    from threadpoolctl import threadpool_limits

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent decides when to stop
    with threadpool_limits(limits=1, user_api="blas"):
        tracker = factory()
        conn.send(("ready", None))
        while True:
            try:
                request = conn.recv()
            except EOFError:
                return
            if request is None:
                return
            ops, obs = request
            conn.send(("result", apply_and_step(tracker, ops, obs)))


class ProcessStepper:
    """A tracker built by ``factory()`` in a child process (spawned: a clean interpreter).

    Parameters
    ----------
    factory : picklable callable returning the tracker, e.g.
        ``functools.partial(Tracker, params, numpy.random.default_rng(seed))``.
    start_timeout_s : float
        How long the child may take to import the core and build its tables.
    """

    def __init__(self, factory: Callable[[], Any], start_timeout_s: float = 60.0) -> None:
        self._factory = factory
        self._start_timeout_s = start_timeout_s
        self._conn: Connection | None = None
        self._proc: Any = None

    async def start(self) -> None:
        ctx = mp.get_context("spawn")
        parent, child = ctx.Pipe()
        self._proc = ctx.Process(
            target=_child, args=(child, self._factory), name="tracker-core", daemon=True
        )
        self._proc.start()
        child.close()
        self._conn = parent
        try:
            async with asyncio.timeout(self._start_timeout_s):
                kind, _ = await self._recv()
        except TimeoutError:
            await self.close()
            raise LinkError("the tracker process did not start in time") from None
        if kind != "ready":
            raise LinkError(f"the tracker process said {kind!r} instead of ready")

    async def _recv(self) -> Any:
        conn = self._conn
        if conn is None:
            raise LinkError("the tracker process is not running")
        loop = asyncio.get_running_loop()
        ready: asyncio.Future[None] = loop.create_future()
        fd = conn.fileno()

        def readable() -> None:
            if not ready.done():
                ready.set_result(None)

        loop.add_reader(fd, readable)
        try:
            await ready
        finally:
            loop.remove_reader(fd)
        try:
            return conn.recv()
        except EOFError:
            raise LinkError("the tracker process died") from None

    async def step(self, ops: list[Op], obs: Any | None) -> StepResult:
        if self._conn is None:
            raise LinkError("the tracker process is not running")
        self._conn.send((ops, obs))
        kind, result = await self._recv()
        if kind != "result":
            raise LinkError(f"unexpected message {kind!r} from the tracker process")
        out, refusals, error = result
        return out, list(refusals), error

    async def close(self) -> None:
        """Ask the child to stop; terminate it if it does not. Idempotent."""
        conn, proc = self._conn, self._proc
        self._conn = self._proc = None
        if conn is not None:
            with contextlib.suppress(OSError, BrokenPipeError):
                conn.send(None)
            conn.close()
        if proc is not None:
            await asyncio.to_thread(proc.join, 5.0)
            if proc.is_alive():
                proc.terminate()
                await asyncio.to_thread(proc.join, 5.0)
