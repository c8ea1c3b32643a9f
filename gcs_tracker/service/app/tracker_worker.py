"""Where the service's Tracker runs: a worker thread, or a child process of its own.

The service never calls the core from its event loop: each control step hands the
queued operations (:class:`AddFix`, :class:`MarkStale`, :class:`DropTarget`) and the
vehicle observation to a *stepper*, which applies them in order and steps, off the loop.

* :class:`ThreadStepper` runs the given tracker in a worker thread (tests inspect it);
  the numerics still share the GIL with the event loop.
* :class:`ProcessStepper` builds the tracker in a child process from a picklable
  factory and talks to it over a pipe: the event loop (setpoint stream, telemetry,
  intake) keeps its timing whatever the step costs. The service uses it.

Both return a :class:`StepResult`. The boundary is typed end to end: the operations are
frozen dataclasses (picklable), the tracker is anything with the core
:class:`~gcs_tracker.core.tracker.Tracker`'s four methods (:class:`SteppableTracker`),
and the result carries the core's :class:`~gcs_tracker.core.tracker.TrackerOutput`.
"""

from __future__ import annotations

import asyncio
import contextlib
import multiprocessing as mp
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from multiprocessing.connection import Connection
from multiprocessing.process import BaseProcess
from typing import ClassVar, Protocol

import numpy as np
import numpy.typing as npt

from gcs_tracker.core.tracker import TrackerOutput, VehicleObservation
from gcs_tracker.errors import InputError, LinkError


@dataclass(frozen=True)
class AddFix:
    """A GPS fix for the tracker, already in the local ENU frame (``pos_m`` shape (2,))."""

    name: ClassVar[str] = "add_fix"
    target_id: str
    t_s: float
    pos_m: npt.NDArray[np.float64]
    speed_m_s: float | None
    cog_rad: float | None


@dataclass(frozen=True)
class MarkStale:
    """The target sent no fix for ``stale_after_s``: plan without it."""

    name: ClassVar[str] = "mark_stale"
    target_id: str


@dataclass(frozen=True)
class DropTarget:
    """The target sent no fix for ``drop_after_s``: forget it."""

    name: ClassVar[str] = "drop"
    target_id: str


TrackerOp = AddFix | MarkStale | DropTarget


class SteppableTracker(Protocol):
    """What a stepper needs of the tracker: the core ``Tracker``'s public methods."""

    def add_fix(
        self,
        target_id: str,
        t_s: float,
        pos_m: npt.ArrayLike,
        speed_m_s: float | None = None,
        cog_rad: float | None = None,
    ) -> None: ...

    def mark_stale(self, target_id: str) -> None: ...

    def drop(self, target_id: str) -> None: ...

    def step(self, obs: VehicleObservation) -> TrackerOutput: ...


@dataclass(frozen=True)
class StepResult:
    """One step's outcome: the output (None if not stepped), refusals, the step's error."""

    output: TrackerOutput | None
    refusals: tuple[str, ...] = ()
    error: InputError | None = None


def apply_op(tracker: SteppableTracker, op: TrackerOp) -> None:
    """One queued operation on the tracker (InputError if the tracker refuses it)."""
    match op:
        case AddFix():
            tracker.add_fix(
                op.target_id, op.t_s, op.pos_m, speed_m_s=op.speed_m_s, cog_rad=op.cog_rad
            )
        case MarkStale():
            tracker.mark_stale(op.target_id)
        case DropTarget():
            tracker.drop(op.target_id)


def apply_and_step(
    tracker: SteppableTracker, ops: Sequence[TrackerOp], obs: VehicleObservation | None
) -> StepResult:
    """Apply the queued operations in order, then step if there is an observation.

    A refused operation (``InputError``) is reported and changes nothing; so is a
    refused observation.
    """
    refusals = []
    for op in ops:
        try:
            apply_op(tracker, op)
        except InputError as exc:
            refusals.append(f"{op.name} {op.target_id}: {exc}")
    if obs is None:
        return StepResult(None, tuple(refusals))
    try:
        return StepResult(tracker.step(obs), tuple(refusals))
    except InputError as exc:
        return StepResult(None, tuple(refusals), exc)


class Stepper(Protocol):
    """Runs the tracker off the event loop."""

    async def start(self) -> None: ...

    async def step(
        self, ops: Sequence[TrackerOp], obs: VehicleObservation | None
    ) -> StepResult: ...

    async def close(self) -> None: ...


class ThreadStepper:
    """The tracker object itself, stepped in a worker thread."""

    def __init__(self, tracker: SteppableTracker) -> None:
        self.tracker = tracker

    async def start(self) -> None:
        return None

    async def step(self, ops: Sequence[TrackerOp], obs: VehicleObservation | None) -> StepResult:
        return await asyncio.to_thread(apply_and_step, self.tracker, ops, obs)

    async def close(self) -> None:
        return None


# the pipe's messages: the child sends ("ready", None) once, then ("result", StepResult)
ChildMessage = tuple[str, StepResult | None]
StepRequest = tuple[Sequence[TrackerOp], VehicleObservation | None]


def serve_tracker(conn: Connection, factory: Callable[[], SteppableTracker]) -> None:
    """The child process: build the tracker, then serve step requests until None."""
    import signal

    from threadpoolctl import threadpool_limits

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent decides when to stop
    with threadpool_limits(limits=1, user_api="blas"):
        tracker = factory()
        conn.send(("ready", None))
        while True:
            try:
                request: StepRequest | None = conn.recv()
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

    def __init__(
        self, factory: Callable[[], SteppableTracker], start_timeout_s: float = 60.0
    ) -> None:
        self._factory = factory
        self._start_timeout_s = start_timeout_s
        self._conn: Connection | None = None
        self._proc: BaseProcess | None = None

    async def start(self) -> None:
        ctx = mp.get_context("spawn")
        parent, child = ctx.Pipe()
        self._proc = ctx.Process(
            target=serve_tracker, args=(child, self._factory), name="tracker-core", daemon=True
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

    async def _recv(self) -> ChildMessage:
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
            message: ChildMessage = conn.recv()
        except EOFError:
            raise LinkError("the tracker process died") from None
        return message

    async def step(self, ops: Sequence[TrackerOp], obs: VehicleObservation | None) -> StepResult:
        if self._conn is None:
            raise LinkError("the tracker process is not running")
        request: StepRequest = (list(ops), obs)
        self._conn.send(request)
        kind, result = await self._recv()
        if kind != "result" or result is None:
            raise LinkError(f"unexpected message {kind!r} from the tracker process")
        return result

    async def close(self) -> None:
        """Ask the child to stop; terminate it if it does not. Idempotent."""
        conn, proc = self._conn, self._proc
        self._conn = None
        self._proc = None
        if conn is not None:
            with contextlib.suppress(OSError, BrokenPipeError):
                conn.send(None)
            conn.close()
        if proc is not None:
            await asyncio.to_thread(proc.join, 5.0)
            if proc.is_alive():
                proc.terminate()
                await asyncio.to_thread(proc.join, 5.0)
