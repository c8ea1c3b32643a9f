"""The MAVSDK link's bounds with fakes of MAVSDK that answer late or never: the ArduCopter
parameter reads end at the caller's deadline, and a connection whose opening outlived
``connect`` is the only one made and is removed at close."""

from __future__ import annotations

import asyncio
from typing import Any, ClassVar

import pytest

pytest.importorskip("mavsdk.asyncio", reason="needs MAVSDK 4 (native binding with mavsdk.asyncio)")
from gcs_tracker.errors import LinkError
from gcs_tracker.service.adapters.aio.link_signal import deadline_after
from gcs_tracker.service.adapters.mavsdk import link as mavsdk_link
from gcs_tracker.service.adapters.mavsdk import thrust_convention
from gcs_tracker.service.adapters.mavsdk.requests import MavsdkRequests
from gcs_tracker.service.domain.autopilot_conventions import ARDUPILOT

HANG_GUARD_S = 30.0  # far beyond every timeout below: reached only when a bound is ignored


class SilentParams:
    """A Param plugin whose reads answer ``answered`` times (bit 3 unset), then never."""

    def __init__(self, answered: int) -> None:
        self.answered = answered
        self.requests: list[str] = []

    async def get_param_int(self, name: str) -> int:
        self.requests.append(f"read {name}")
        if len(self.requests) > self.answered:
            await asyncio.get_running_loop().create_future()
        return 0

    async def set_param_int(self, name: str, value: int) -> None:
        self.requests.append(f"set {name}={value}")


@pytest.fixture
def long_reads(monkeypatch: pytest.MonkeyPatch) -> None:
    """A read's own cap far beyond the hang guard: only the caller's deadline can end it."""
    monkeypatch.setattr(thrust_convention, "READ_TIMEOUT_S", 3600.0)


@pytest.mark.parametrize("answered", [0, 1])  # the first read; the confirmation after the set
async def test_an_unanswered_parameter_read_ends_at_the_callers_deadline(
    long_reads: None, answered: int
) -> None:
    params = SilentParams(answered)
    requests = MavsdkRequests(lambda **_: None)
    async with asyncio.timeout(HANG_GUARD_S):
        with pytest.raises(LinkError, match=r"read GUID_OPTIONS: timed out after 0\.[0-3] s"):
            await thrust_convention.prepare_thrust(
                requests.call, params, ARDUPILOT, deadline_after(0.3)
            )
    assert params.requests[-1] == "read GUID_OPTIONS"
    assert len(params.requests) == (1 if answered == 0 else 3)  # read, (set, read)


async def test_a_passed_deadline_starts_no_request() -> None:
    params = SilentParams(answered=10)
    requests = MavsdkRequests(lambda **_: None)
    with pytest.raises(LinkError, match="read GUID_OPTIONS: no time left before the deadline"):
        await thrust_convention.prepare_thrust(
            requests.call, params, ARDUPILOT, deadline_after(-1.0)
        )
    assert params.requests == [] and not requests.in_flight


class LateMavsdk:
    """MAVSDK whose ``add_any_connection`` answers when the test says, and whose autopilot
        answers ``autopilot_type`` only with a failure once the connection is removed (as MAVSDK
    fails what is left); every connection made and removed is recorded."""

    made: ClassVar[list[LateMavsdk]] = []

    def __init__(self, _config: Any) -> None:
        self.opened: list[asyncio.Future[str]] = []
        self.removed: list[str] = []
        self.cut = asyncio.Event()
        self.destroyed = False
        LateMavsdk.made.append(self)

    async def add_any_connection(self, url: str) -> str:
        opened: asyncio.Future[str] = asyncio.get_running_loop().create_future()
        self.opened.append(opened)
        return await opened

    async def first_autopilot(self, timeout_s: float) -> Any:
        return SilentSystem(self.cut)

    async def remove_connection(self, handle: str) -> None:
        self.removed.append(handle)
        self.cut.set()

    def destroy(self) -> None:
        self.destroyed = True


class SilentSystem:
    def __init__(self, cut: asyncio.Event) -> None:
        self.cut = cut

    async def autopilot_type(self) -> Any:
        await self.cut.wait()
        raise RuntimeError("the connection was removed")


@pytest.fixture
def late_mavsdk(monkeypatch: pytest.MonkeyPatch) -> type[LateMavsdk]:
    LateMavsdk.made = []
    monkeypatch.setattr(mavsdk_link, "Mavsdk", LateMavsdk)
    return LateMavsdk


def _link() -> mavsdk_link.MavsdkLink:
    config = mavsdk_link.MavsdkLinkConfig(close_grace_s=1.0, close_drain_s=1.0)
    return mavsdk_link.MavsdkLink("udpout:127.0.0.1:9", config)


async def test_a_retried_connect_makes_no_second_connection_and_close_removes_the_late_one(
    late_mavsdk: type[LateMavsdk],
) -> None:
    link = _link()
    async with asyncio.timeout(HANG_GUARD_S):
        for _ in range(2):
            with pytest.raises(LinkError, match=r"cannot open .*timed out"):
                await link.connect(timeout_s=0.05)
        (mavsdk,) = late_mavsdk.made
        assert len(mavsdk.opened) == 1  # the retry waited for the pending opening
        mavsdk.opened[0].set_result("conn-1")
        with pytest.raises(LinkError, match=r"autopilot type: timed out after 0\.[0-2] s"):
            await link.connect(timeout_s=0.2)  # opened now; the autopilot never says its type
        assert len(mavsdk.opened) == 1
        await link.close()
    assert mavsdk.removed == ["conn-1"] and mavsdk.destroyed


async def test_a_connection_opened_while_closing_is_removed(
    late_mavsdk: type[LateMavsdk],
) -> None:
    link = _link()
    with pytest.raises(LinkError, match=r"cannot open .*timed out"):
        await link.connect(timeout_s=0.05)
    (mavsdk,) = late_mavsdk.made
    async with asyncio.timeout(HANG_GUARD_S):
        closing = asyncio.create_task(link.close())
        await asyncio.sleep(0)
        mavsdk.opened[0].set_result("conn-1")  # within close's grace
        await closing
    assert mavsdk.removed == ["conn-1"] and mavsdk.destroyed
