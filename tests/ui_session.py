"""A running service with its operator's page, in a thread of its own, for the page's tests.

The real :class:`TrackerService` (the core Tracker in a worker thread) flies the in-memory
:class:`FakeLink` vehicle at ``speed`` times real time; the fixes of walking targets go
through the in-memory fix source (the real gate and intake); the page is the real
:class:`PageServer` (Starlette on uvicorn) on a real socket. A test drives it from its own
thread: :meth:`UiSession.silence` stops one target's fixes, :meth:`UiSession.stop` ends the
service. The browser then talks to it over TCP like any page.
"""

from __future__ import annotations

import asyncio
import math
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from gcs_tracker.clock import ScaledClock
from gcs_tracker.core.geodesy import enu_to_geodetic
from gcs_tracker.core.params import CameraParams, EstimatorParams, TrackerParams
from gcs_tracker.core.tracker import Tracker
from gcs_tracker.service.adapters.fake.fix_source import MemoryFixSource
from gcs_tracker.service.adapters.fake.link import FakeLink, FakeVehicleParams
from gcs_tracker.service.adapters.fake.status_sink import MemoryStatusSink
from gcs_tracker.service.adapters.web.server import PageAuth, PageServer
from gcs_tracker.service.app.service import TrackerService
from gcs_tracker.service.app.service_config import ServiceConfig
from gcs_tracker.service.app.view import ViewConfig
from gcs_tracker.service.domain.exit_reasons import ExitReason
from gcs_tracker.service.domain.fix_gate import FixGate, GateConfig
from gcs_tracker.service.domain.fix_schema import TargetFix, TargetKind, encode_fix

IDS = ("t0", "t1", "t2", "t3", "t4")


@dataclass
class UiSession:
    """See the module docstring; ``host``, ``port`` (0: free) and ``auth`` of the page."""

    host: str = "127.0.0.1"
    port: int = 0
    auth: PageAuth = field(default_factory=PageAuth)
    speed: float = 2.0
    camera: CameraParams = field(default_factory=CameraParams)
    silent: set[str] = field(default_factory=set)
    server: PageServer | None = None
    service: TrackerService | None = None
    reason: ExitReason | None = None
    error: BaseException | None = None  # the fix feeder's, if it failed
    _loop: asyncio.AbstractEventLoop | None = None
    _thread: threading.Thread | None = None
    _ready: threading.Event = field(default_factory=threading.Event)

    @property
    def url(self) -> str:
        assert self.server is not None
        return f"http://127.0.0.1:{self.server.port}/"

    def start(self, timeout_s: float = 60.0) -> UiSession:
        self._thread = threading.Thread(target=self._run, name="ui-session", daemon=True)
        self._thread.start()
        if not self._ready.wait(timeout_s):
            raise RuntimeError("the service did not start tracking in time")
        return self

    def silence(self, target_id: str) -> None:
        """Stop sending ``target_id``'s fixes (it goes stale, then is dropped)."""
        self.silent.add(target_id)

    def stop(self, timeout_s: float = 30.0) -> None:
        loop = self._loop
        if loop is not None and self.service is not None and not loop.is_closed():
            loop.call_soon_threadsafe(self.service.request_stop)
        if self._thread is not None:
            self._thread.join(timeout_s)

    def _run(self) -> None:
        asyncio.run(self._main())

    async def _main(self) -> None:
        self._loop = asyncio.get_running_loop()
        clock = ScaledClock(speed=self.speed)
        params = TrackerParams(camera=self.camera, estimator=EstimatorParams(n_particles=100))
        link = FakeLink(FakeVehicleParams(), speed=self.speed)
        source = MemoryFixSource()
        self.server = PageServer(self.host, self.port, self.auth)
        self.server.bind()
        self.service = TrackerService(
            Tracker(params, np.random.default_rng(0)),
            link,
            source,
            FixGate(GateConfig(allow=IDS)),
            MemoryStatusSink(),
            # the page is under test, not the machine: a loaded one may hold the tracker's
            # worker for a while (tests/test_app.py tests the stall limit on virtual time)
            ServiceConfig(start_alt_m=20.0, origin_mode="home", max_command_age_s=5.0),
            clock,
            view=self.server,
            view_config=ViewConfig(camera=self.camera, rate_hz=10.0),
        )
        feeder = asyncio.create_task(self._feed(source, clock))
        self.reason = await self.service.run()
        if feeder.done() and feeder.exception() is not None:
            self.error = feeder.exception()
        feeder.cancel()

    async def _feed(self, source: MemoryFixSource, clock: ScaledClock) -> None:
        """Five walkers, one fix each per GPS second, from the start: the tracker takes off at
        its first admitted fix; the session is ready once the vehicle is tracking."""
        service = self.service
        assert service is not None
        home = FakeVehicleParams().home
        t0_s = math.floor(clock.now_s())
        while True:
            t = math.floor(clock.now_s())
            await clock.sleep(t + 1.0 - clock.now_s())
            if service.tracking:
                self._ready.set()
            t_s = t + 1.0
            walked_s = t_s - t0_s
            for j, tid in enumerate(IDS):  # a ring of 12 m walking east at 1 m/s, fanning out
                if tid in self.silent:
                    continue
                east = 12.0 * math.cos(2 * math.pi * j / 5) + 1.0 * walked_s
                north = 12.0 * math.sin(2 * math.pi * j / 5) + 0.2 * (j - 2) * walked_s
                lat, lon, _ = enu_to_geodetic(home, [east, north, 0.0])
                fix = TargetFix(tid, t_s, float(lat), float(lon), kind=TargetKind.WALK)
                source.put(*encode_fix(fix))


def wait_for(predicate, timeout_s: float, what: str, poll_s: float = 0.1):  # type: ignore[no-untyped-def]
    """Poll ``predicate`` until it returns a true value (returned); AssertionError at the end."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(poll_s)
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
