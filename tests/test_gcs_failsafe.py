"""ArduCopter's GCS failsafe check and the decision before command (``domain/
gcs_failsafe.py``), and the links' reads for it (``adapters/mavlink/gcs_failsafe.py``,
``adapters/mavsdk/gcs_failsafe.py``), with fakes of
the parameter exchange and of MAVSDK's Param plugin: which parameters cover the tracker's
death, what is read (never set), the refusal's reason, the opt-out's warning, and PX4 left
alone."""

from __future__ import annotations

import doctest
import logging
from collections.abc import Awaitable, Callable
from typing import Any

import pytest

from gcs_tracker.errors import FailsafeUncoveredError, LinkError
from gcs_tracker.service.adapters.aio.link_signal import deadline_after
from gcs_tracker.service.adapters.mavlink import gcs_failsafe as mavlink_check
from gcs_tracker.service.domain import gcs_failsafe
from gcs_tracker.service.domain.autopilot_conventions import ARDUPILOT, PX4
from gcs_tracker.service.domain.gcs_failsafe import (
    CHECKED,
    GcsFailsafeParams,
    GcsFailsafePolicy,
    check,
    uncovered,
)

DEFAULTS = {"FS_GCS_ENABLE": 0.0, "FS_GCS_TIMEOUT": 5.0, "SYSID_MYGCS": 255.0}  # ArduCopter's
COVERED = {"FS_GCS_ENABLE": 5.0, "FS_GCS_TIMEOUT": 5.0, "SYSID_MYGCS": 1.0}
V47 = {"FS_GCS_ENABLE": 1.0, "FS_GCS_TIMEOUT": 3.0, "MAV_GCS_SYSID": 200.0,
       "MAV_GCS_SYSID_HI": 210.0}  # fmt: skip


def test_the_module_examples_hold() -> None:
    result = doctest.testmod(gcs_failsafe)
    assert result.attempted >= 5 and result.failed == 0


@pytest.mark.parametrize(
    ("enable", "action"),
    [(0, None), (1, "RTL"), (2, "RTL"), (3, "SmartRTL or RTL"), (4, "SmartRTL or Land"),
     (5, "Land"), (6, "DO_LAND_START or RTL"), (7, "Brake or Land"), (9, "RTL")],
)  # fmt: skip
def test_every_fs_gcs_enable_but_0_is_an_action(enable: int, action: str | None) -> None:
    """ArduCopter's values; one it does not know falls back to RTL (events.cpp)."""
    params = GcsFailsafeParams(enable, 5.0, 1)
    assert params.action == action
    assert (uncovered(params, 1, GcsFailsafePolicy()) is None) is (action is not None)


@pytest.mark.parametrize(
    ("gcs", "hi", "own", "covered"),
    [
        (1, None, 1, True),
        (255, None, 1, False),
        (1, None, 2, False),  # the tracker at system 2, SYSID_MYGCS 1
        (200, 210, 200, True),  # MAV_GCS_SYSID_HI: the range, both ends included
        (200, 210, 210, True),
        (200, 210, 205, True),
        (200, 210, 199, False),
        (200, 210, 211, False),
        (200, 0, 200, True),  # HI below: MAV_GCS_SYSID alone (the default HI is 0)
        (200, 0, 1, False),
        (200, 199, 199, False),
    ],
)
def test_the_failsafe_covers_the_tracker_only_if_it_watches_its_system_id(
    gcs: int, hi: int | None, own: int, covered: bool
) -> None:
    params = GcsFailsafeParams(5, 5.0, gcs, hi)
    why = uncovered(params, own, GcsFailsafePolicy())
    assert (why is None) is covered, why
    if not covered:
        assert "not the tracker's system id" in str(why) and str(own) in str(why)


def test_a_declared_ground_station_that_stops_with_the_tracker_covers_it() -> None:
    qgc = GcsFailsafeParams(5, 5.0, 255)
    assert uncovered(qgc, 1, GcsFailsafePolicy(covering_sysid=255)) is None
    why = uncovered(qgc, 1, GcsFailsafePolicy(covering_sysid=254))
    assert why == (
        "SYSID_MYGCS = 255: the GCS failsafe watches another ground station's HEARTBEAT, "
        "not the tracker's system id 1 nor 254"
    )
    # declared or not, an off failsafe covers nothing
    off = GcsFailsafeParams(0, 5.0, 255)
    assert uncovered(off, 1, GcsFailsafePolicy(covering_sysid=255)) is not None
    with pytest.raises(ValueError, match=r"1\.\.255"):
        GcsFailsafePolicy(covering_sysid=0)


def test_a_refusal_says_why_and_the_ways_out() -> None:
    with pytest.raises(FailsafeUncoveredError) as caught:
        check(DEFAULTS, 7, GcsFailsafePolicy())
    err = caught.value
    assert isinstance(err, LinkError)  # the handshake's failure: exit 3, nothing armed
    assert err.reason == "FS_GCS_ENABLE = 0: the GCS failsafe is off"
    text = str(err)
    for part in ("not taking command", err.reason, "drift with the wind",
                 "SYSID_MYGCS = 7", "mavlink.gcs_failsafe_sysid",
                 "mavlink.allow_without_gcs_failsafe = true"):  # fmt: skip
        assert part in text, part
    fs = check(COVERED, 1, GcsFailsafePolicy())
    assert (fs.enable, fs.timeout_s, fs.gcs_sysid, fs.gcs_sysid_hi) == (5, 5.0, 1, None)


# ---------------------------------------------------------------- the decision before command


class Reader:
    """A link's read of the parameters: counts its calls, answers ``values`` or raises."""

    def __init__(self, values: dict[str, float] | None) -> None:
        self.values = values
        self.calls = 0

    async def __call__(self) -> dict[str, float]:
        self.calls += 1
        if self.values is None:
            raise LinkError("read FS_GCS_TIMEOUT: no PARAM_VALUE")
        return self.values


async def test_the_decision_reads_only_for_a_firmware_that_needs_it(
    caplog: pytest.LogCaptureFixture,
) -> None:
    """One place decides for both links: PX4 and the opt-out read nothing, ArduCopter reads
    once and is refused on its defaults or on a failed read."""
    caplog.set_level(logging.INFO)
    decide = gcs_failsafe.check_gcs_failsafe
    for conv, policy in ((PX4, CHECKED), (PX4, GcsFailsafePolicy(accept_risk=True)),
                         (ARDUPILOT, GcsFailsafePolicy(accept_risk=True))):  # fmt: skip
        reader = Reader(DEFAULTS)
        assert await decide(reader, conv, policy, 1) is None
        assert reader.calls == 0
    warned = [r for r in caplog.records if r.levelno == logging.WARNING]
    assert len(warned) == 1 and "ArduPilot Copter" in warned[0].getMessage()
    reader = Reader(COVERED)
    fs = await decide(reader, ARDUPILOT, CHECKED, 1)
    assert fs is not None and fs.action == "Land" and reader.calls == 1
    with pytest.raises(FailsafeUncoveredError, match="FS_GCS_ENABLE = 0"):
        await decide(Reader(DEFAULTS), ARDUPILOT, CHECKED, 1)
    with pytest.raises(FailsafeUncoveredError, match="could not be read: read FS_GCS_TIMEOUT"):
        await decide(Reader(None), ARDUPILOT, CHECKED, 1)


# ---------------------------------------------------------------- the pymavlink link's reads


class FakeParams:
    """ParamExchange's reads over a dict: a name the vehicle lacks is never answered."""

    def __init__(self, values: dict[str, float]) -> None:
        self.values = values
        self.asked: list[tuple[str, ...]] = []

    async def read(self, name: str, deadline: float) -> float:
        return (await self.read_first((name,), deadline))[1]

    async def read_first(self, names: tuple[str, ...], deadline: float) -> tuple[str, float]:
        self.asked.append(names)
        for name in names:
            if name in self.values:
                return name, self.values[name]
        raise LinkError(f"read parameter {' or '.join(names)}: no PARAM_VALUE")

    async def set(self, *args: Any) -> float:
        raise AssertionError("the failsafe check sets nothing")


async def _pymavlink(values: dict[str, float], policy: GcsFailsafePolicy = CHECKED,
                     conv: Any = ARDUPILOT, own: int = 1) -> tuple[Any, FakeParams]:  # fmt: skip
    params = FakeParams(values)
    fs = await mavlink_check.check_gcs_failsafe(
        params,  # type: ignore[arg-type]
        conv, policy, own, deadline_after(1.0),
    )  # fmt: skip
    return fs, params


async def test_pymavlink_reads_the_three_and_flies_a_covered_arducopter() -> None:
    fs, params = await _pymavlink(COVERED)
    assert fs is not None and fs.action == "Land" and fs.gcs_sysid == 1
    assert params.asked == [("FS_GCS_ENABLE",), ("FS_GCS_TIMEOUT",),
                            ("SYSID_MYGCS", "MAV_GCS_SYSID")]  # fmt: skip


async def test_pymavlink_refuses_arducopter_defaults() -> None:
    with pytest.raises(FailsafeUncoveredError, match="FS_GCS_ENABLE = 0"):
        await _pymavlink(DEFAULTS)
    with pytest.raises(FailsafeUncoveredError, match="SYSID_MYGCS = 255"):
        await _pymavlink({**DEFAULTS, "FS_GCS_ENABLE": 5.0})
    with pytest.raises(FailsafeUncoveredError, match=r"SYSID_MYGCS = 1: .* system id 2"):
        await _pymavlink(COVERED, own=2)


async def test_pymavlink_reads_arducopter_47s_names() -> None:
    fs, params = await _pymavlink(V47, own=205)
    assert fs is not None and (fs.gcs_sysid, fs.gcs_sysid_hi) == (200, 210)
    assert params.asked[-1] == ("MAV_GCS_SYSID_HI",)
    with pytest.raises(FailsafeUncoveredError, match=r"MAV_GCS_SYSID_HI = 200\.\.210"):
        await _pymavlink(V47, own=1)


async def test_pymavlink_refuses_when_the_parameters_cannot_be_read() -> None:
    with pytest.raises(FailsafeUncoveredError, match=r"could not be read.*FS_GCS_TIMEOUT"):
        await _pymavlink({"FS_GCS_ENABLE": 5.0, "SYSID_MYGCS": 1.0})


async def test_px4_is_not_checked_at_all() -> None:
    """PX4 leaves OFFBOARD on its own when the setpoints stop: nothing read, nothing said."""
    fs, params = await _pymavlink(DEFAULTS, conv=PX4)
    assert fs is None and params.asked == []


async def test_the_opt_out_reads_nothing_and_warns_each_time(
    caplog: pytest.LogCaptureFixture,
) -> None:
    caplog.set_level(logging.WARNING)
    for _ in range(2):
        fs, params = await _pymavlink(DEFAULTS, GcsFailsafePolicy(accept_risk=True))
        assert fs is None and params.asked == []
    warnings = [r for r in caplog.records if "allow_without_gcs_failsafe" in r.getMessage()]
    assert len(warnings) == 2 and all(r.levelno == logging.WARNING for r in warnings)
    assert "drifts with the wind" in warnings[0].getMessage()
    caplog.clear()
    await _pymavlink(DEFAULTS, GcsFailsafePolicy(accept_risk=True), conv=PX4)
    assert not caplog.records  # PX4: the setting does not apply, nothing to warn about


# ---------------------------------------------------------------- the MAVSDK link's reads


class FakeParamPlugin:
    """MAVSDK's Param plugin over a dict: ints and floats kept apart, as MAVSDK does."""

    FLOATS = frozenset({"FS_GCS_TIMEOUT"})

    def __init__(self, values: dict[str, float]) -> None:
        self.values = values
        self.asked: list[str] = []

    async def get_param_int(self, name: str) -> int:
        return int(self._get(name, float_param=False))

    async def get_param_float(self, name: str) -> float:
        return self._get(name, float_param=True)

    def _get(self, name: str, float_param: bool) -> float:
        self.asked.append(name)
        if name not in self.values:
            raise LinkError(f"read {name}: timed out")
        if (name in self.FLOATS) is not float_param:
            raise LinkError(f"read {name}: refused, WRONG_TYPE")
        return self.values[name]


async def _call(what: str, fn: Callable[[], Awaitable[Any]], timeout_s: float) -> Any:
    assert timeout_s > 0.0
    return await fn()


async def _mavsdk(values: dict[str, float], policy: GcsFailsafePolicy = CHECKED,
                  conv: Any = ARDUPILOT, own: int = 1) -> tuple[Any, FakeParamPlugin]:  # fmt: skip
    pytest.importorskip("mavsdk")
    from gcs_tracker.service.adapters.mavsdk import gcs_failsafe as mavsdk_check

    plugin = FakeParamPlugin(values)
    fs = await mavsdk_check.check_gcs_failsafe(
        _call, plugin, conv, policy, own, deadline_after(1.0)
    )
    return fs, plugin


async def test_mavsdk_reads_the_three_with_their_types() -> None:
    fs, plugin = await _mavsdk(COVERED)
    assert fs is not None and (fs.enable, fs.timeout_s, fs.gcs_sysid) == (5, 5.0, 1)
    assert plugin.asked == ["FS_GCS_ENABLE", "FS_GCS_TIMEOUT", "SYSID_MYGCS"]


async def test_mavsdk_refuses_as_pymavlink_does() -> None:
    with pytest.raises(FailsafeUncoveredError, match="FS_GCS_ENABLE = 0"):
        await _mavsdk(DEFAULTS)
    with pytest.raises(FailsafeUncoveredError, match="SYSID_MYGCS = 255"):
        await _mavsdk({**DEFAULTS, "FS_GCS_ENABLE": 1.0})
    with pytest.raises(FailsafeUncoveredError, match=r"could not be read.*SYSID_MYGCS"):
        await _mavsdk({"FS_GCS_ENABLE": 5.0, "FS_GCS_TIMEOUT": 5.0})  # neither name


async def test_mavsdk_falls_back_to_arducopter_47s_names() -> None:
    fs, plugin = await _mavsdk(V47, own=201)
    assert fs is not None and (fs.gcs_sysid, fs.gcs_sysid_hi) == (200, 210)
    assert plugin.asked[2:] == ["SYSID_MYGCS", "MAV_GCS_SYSID", "MAV_GCS_SYSID_HI"]


async def test_mavsdk_leaves_px4_alone_and_warns_on_the_opt_out(
    caplog: pytest.LogCaptureFixture,
) -> None:
    fs, plugin = await _mavsdk(DEFAULTS, conv=PX4)
    assert fs is None and plugin.asked == []
    caplog.set_level(logging.WARNING)
    fs, plugin = await _mavsdk(DEFAULTS, GcsFailsafePolicy(accept_risk=True))
    assert fs is None and plugin.asked == []
    assert any("allow_without_gcs_failsafe" in r.getMessage() for r in caplog.records)
