"""MavsdkRequests.call: a request's timeout and errors, and the caller's cancellation, which
must never be swallowed (the service's task group would wait for the task for ever)."""

from __future__ import annotations

import asyncio
from typing import Any

import pytest

pytest.importorskip("mavsdk.asyncio", reason="needs MAVSDK 4 (native binding with mavsdk.asyncio)")
from gcs_tracker.errors import LinkError
from gcs_tracker.service.adapters.mavsdk.requests import MavsdkRequests


@pytest.mark.parametrize("turns", range(6))
async def test_a_cancel_as_the_request_completes_is_raised(turns: int) -> None:
    """The cancel arrives ``turns`` loop turns after the request's result: whatever the
    turn, the caller ends cancelled (Python 3.11's ``asyncio.wait_for`` returned the
    result instead in one of them, and the setpoint task looped on after the stop)."""
    requests = MavsdkRequests(lambda **_: None)
    result: asyncio.Future[int] = asyncio.get_running_loop().create_future()

    async def request() -> int:
        return await result

    caller = asyncio.create_task(requests.call("set_attitude", request, 5.0, command=False))
    await asyncio.sleep(0)
    result.set_result(1)
    for _ in range(turns):
        await asyncio.sleep(0)
    if caller.done():  # the result came first: nothing to cancel
        assert caller.result() == 1
        return
    caller.cancel()
    with pytest.raises(asyncio.CancelledError):
        await caller


async def test_a_timeout_and_a_failure_are_link_errors_and_counted() -> None:
    counts: dict[str, int] = {}

    def count(**increments: int) -> None:
        for k, v in increments.items():
            counts[k] = counts.get(k, 0) + v

    requests = MavsdkRequests(count)
    never: asyncio.Future[Any] = asyncio.get_running_loop().create_future()

    async def hangs() -> Any:
        return await never

    async def fails() -> Any:
        raise RuntimeError("from the C side")

    with pytest.raises(LinkError, match=r"arm: timed out after 0\.1 s"):
        await requests.call("arm", hangs, 0.1)
    assert requests.in_flight  # it runs on, followed to its end
    with pytest.raises(LinkError, match="hold: failed, RuntimeError: from the C side"):
        await requests.call("hold", fails, 1.0)
    assert counts == {"commands_sent": 2, "commands_failed": 2}
    never.set_result(None)
    await asyncio.sleep(0.01)
    assert not requests.in_flight
