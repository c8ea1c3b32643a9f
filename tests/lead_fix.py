"""A fix source for tests that fly: the tracker takes off only at its first admitted fix.

:class:`LeadFixSource` is the in-memory source with one "lead" target that sends a fix
(over ``at``, on the scaled clock's time) every ``every_s`` scaled seconds until
``admitted()`` says the service took one (a receiver keeps sending: a fix that came before
the vehicle's home was known is refused, the next one is not), then nothing more of its
own; ``put`` still queues messages as the in-memory source does.
"""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator, Callable

from gcs_tracker.clock import ScaledClock
from gcs_tracker.core.geodesy import GeoOrigin
from gcs_tracker.service.adapters.fake.fix_source import MemoryFixSource
from gcs_tracker.service.domain.fix_schema import TargetFix, encode_fix
from gcs_tracker.service.ports import RawMessage


class LeadFixSource(MemoryFixSource):
    """See the module docstring; set :attr:`admitted` once the service exists."""

    def __init__(
        self, clock: ScaledClock, at: GeoOrigin, tid: str = "lead", every_s: float = 0.1
    ) -> None:
        super().__init__()
        self.clock, self.at, self.tid, self.every_s = clock, at, tid, every_s
        self.admitted: Callable[[], bool] = lambda: False
        self.n_sent = 0

    async def _lead(self) -> None:
        while not self.admitted():
            fix = TargetFix(self.tid, self.clock.now_s(), self.at.lat_deg, self.at.lon_deg)
            self.put(*encode_fix(fix))
            self.n_sent += 1
            await self.clock.sleep(self.every_s)

    async def messages(self) -> AsyncIterator[RawMessage]:
        lead = asyncio.create_task(self._lead())
        try:
            async for message in super().messages():
                yield message
        finally:
            lead.cancel()
