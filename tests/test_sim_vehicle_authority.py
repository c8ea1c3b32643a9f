"""Command authority and signing against the real sim-vehicle over UDP: a stranger (a
pymavlink station with another system id) takes command with SET_MODE or a forced
disarm; the tracker notices at the first telemetry that shows it (a schedule, not a
latency: no second such report reaches a tracker still tracking), stops streaming
(counted at the vehicle: the truth log's ``setpoints_rx``), exits COMMAND_LOST and
commands nothing. With signing on, the stranger's SET_MODE, disarm and setpoints are refused."""

from __future__ import annotations

import asyncio
import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest
from lead_fix import LeadFixSource
from sim_vehicle_process import ARDUPILOT_SIM, PERSONALITIES, PX4_SIM, SimPersonality, sim_vehicle
from test_sim_vehicle_peers import station

from gcs_tracker.clock import ScaledClock
from gcs_tracker.core.geodesy import GeoOrigin
from gcs_tracker.errors import LinkError
from gcs_tracker.service.adapters.mavlink.config import MavlinkLinkConfig
from gcs_tracker.service.adapters.mavlink.link import MavlinkLink
from gcs_tracker.service.adapters.mavlink.messages import euler_to_quaternion
from gcs_tracker.service.adapters.mavlink.signing import SignedMavlink
from gcs_tracker.service.app.service import TrackerService
from gcs_tracker.service.app.service_config import ServiceConfig
from gcs_tracker.service.domain.autopilot_conventions import conventions
from gcs_tracker.service.domain.exit_reasons import ExitReason
from gcs_tracker.service.domain.fix_gate import FixGate, GateConfig

SPEED = 2.0
POSCTL = 3 << 16  # PX4 custom_mode main mode 3
FORCE_DISARM = 21196.0
KEY = bytes(range(32))
HOME = GeoOrigin(47.397742, 8.545594, 488.0)  # sim-vehicle's default home


@dataclass(frozen=True)
class _Cmd:
    phi_rad: float = 0.0
    theta_rad: float = 0.0
    thrust: float = 0.0


@dataclass(frozen=True)
class _Out:
    command: _Cmd = _Cmd()
    plan: Any = None
    z_plan_m: float = float("nan")
    predicted_in_frame: float = float("nan")
    rejections: tuple[Any, ...] = ()


@dataclass
class HoverTracker:
    """The tracking core's interface, commanding level hover (no targets here)."""

    steps: list[float] = field(default_factory=list)

    def add_fix(self, *a: Any, **kw: Any) -> None: ...
    def mark_stale(self, target_id: str) -> None: ...
    def drop(self, target_id: str) -> None: ...

    def step(self, obs: Any) -> _Out:
        self.steps.append(time.perf_counter())
        return _Out()


class _Sink:
    async def publish(self, status: dict[str, Any]) -> None:
        pass

    async def publish_event(self, event: object) -> None:
        pass


def _watch_telemetry(link: Any, svc: TrackerService, seen: list[tuple[bool, bool]]) -> None:
    """Wrap ``link.telemetry`` so each report the service reads is listed in ``seen`` as
    (the vehicle in our control, the service tracking just before it reads the report)."""
    reports = link.telemetry

    async def telemetry() -> Any:
        async for snap in reports():
            in_control = conventions(snap.autopilot).in_control(snap.armed, snap.mode)
            seen.append((in_control, svc.state.tracking))
            yield snap

    link.telemetry = telemetry


def _truth(path: Path) -> list[dict[str, Any]]:
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


async def _fly(
    port: int, clock: ScaledClock, key: bytes | None, backend: str = "pymavlink",
    max_duration_s: float = 40.0, seen: list[tuple[bool, bool]] | None = None,
) -> tuple[TrackerService, Any]:  # fmt: skip
    address = f"udpout:127.0.0.1:{port}"
    link: Any
    if backend == "mavsdk":
        mavsdk_link = pytest.importorskip("gcs_tracker.service.adapters.mavsdk.link")
        link = mavsdk_link.MavsdkLink(address, mavsdk_link.MavsdkLinkConfig(speed=SPEED))
    else:
        link = MavlinkLink(address, MavlinkLinkConfig(speed=SPEED, signing_key=key))
    config = ServiceConfig(start_alt_m=10.0, max_duration_s=max_duration_s, command_timeout_s=5.0)
    source = LeadFixSource(clock, HOME)  # the first admitted fix takes it up
    gate = FixGate(GateConfig(allow=("lead",)))
    svc = TrackerService(HoverTracker(), link, source, gate, _Sink(), config, clock)
    source.admitted = svc.state.fix_admitted.is_set
    if seen is not None:
        _watch_telemetry(link, svc, seen)
    run = asyncio.create_task(svc.run())
    async with asyncio.timeout(60.0):
        while not svc.tracking:
            assert not run.done(), run.result()
            await asyncio.sleep(0.01)
    await clock.sleep(2.0)  # tracking for a while
    return svc, run


@pytest.mark.slow
@pytest.mark.parametrize(
    ("how", "backend", "sim"),
    [
        ("set_mode", "pymavlink", PX4_SIM),
        ("disarm", "pymavlink", PX4_SIM),
        ("set_mode", "mavsdk", PX4_SIM),
        ("disarm", "mavsdk", PX4_SIM),
        ("set_mode", "pymavlink", ARDUPILOT_SIM),
        ("set_mode", "mavsdk", ARDUPILOT_SIM),
    ],
    ids=lambda v: v.name if isinstance(v, SimPersonality) else v,
)
async def test_a_stranger_takes_command_and_the_tracker_stops_at_once(
    tmp_path: Path, how: str, backend: str, sim: SimPersonality
) -> None:
    """As PX4 (the stranger picks POSCTL) and as ArduCopter (STABILIZE: leaving GUIDED
    is losing command)."""
    anchor = time.time()
    clock = ScaledClock(speed=SPEED, anchor_s=anchor)
    log = tmp_path / "truth.jsonl"
    extra = ("--log", str(log), "--log-rate", "50", "--clock-anchor", str(anchor), *sim.args)
    pilot_mode, pilot_name = sim.pilot_mode
    async with sim_vehicle(SPEED, *extra) as port:
        seen: list[tuple[bool, bool]] = []
        svc, run = await _fly(port, clock, None, backend, seen=seen)
        stranger, beating = await station(port, 77)  # not us, not trusted by anyone
        try:
            if how == "set_mode":
                msg = stranger.mav.set_mode_encode(1, 1, pilot_mode)
            else:
                msg = stranger.mav.command_long_encode(
                    1, 1, 400, 0, 0.0, FORCE_DISARM, 0, 0, 0, 0, 0
                )
            t_sent = clock.now_s()
            stranger.send(msg)
            async with asyncio.timeout(10.0):
                while svc.state.tracking_reason is None:
                    await asyncio.sleep(0.002)
            t_noticed = clock.now_s()
            sent_at_notice = svc.link.counters().setpoints_sent
            reason = await asyncio.wait_for(run, 30.0)
            sent_at_exit = svc.link.counters().setpoints_sent
            # the link open on 1.5 scaled s after the service returned (run.py closes it
            # then): whatever the link's library would still send shows at the vehicle
            await clock.sleep(1.5)
            await svc.link.close()
            t_closed = clock.now_s()
            await clock.sleep(2.0)  # the vehicle logs on: any late setpoint would show
        finally:
            beating.cancel()
            stranger.transport.close()
            await svc.link.close()
    assert reason is ExitReason.COMMAND_LOST
    status = svc.status()
    assert status["tracking"] is False
    assert status["tracking_reason"] == (
        f"command lost: mode {pilot_name}" if how == "set_mode" else "command lost: disarmed"
    )
    print(f"{how}: noticed {t_noticed - t_sent:.3f} scaled s after the stranger's command")
    # noticed by the first report of the stranger's mode or disarm, however long the machine
    # took to deliver it: a report after it (if the service reads one before it stops)
    # finds the service no longer tracking; the link may have seen it first, before any
    last_tracked = max(i for i, (in_control, tracking) in enumerate(seen) if in_control)
    lost = seen[last_tracked + 1 :]
    assert seen[last_tracked][1], seen[last_tracked - 3 :]  # tracking until then
    assert not any(in_control for in_control, _ in lost)  # the stranger's state stands
    assert [tracking for _, tracking in lost].count(True) <= 1, lost[:5]
    rows = _truth(log)
    assert sent_at_exit == sent_at_notice  # not one more from the service
    # counted at the vehicle: no setpoint arrived once the tracker had noticed (0.25
    # scaled s for datagrams already in flight, on a loaded machine). With MAVSDK that
    # includes MAVSDK's own 20 Hz re-send of the last setpoint (it would go on until a
    # few HEARTBEATs show another mode, and after a disarm in OFFBOARD until MAVSDK is
    # destroyed): the link removes its connection when it notices
    after = [r for r in rows if r["t_unix_s"] >= t_noticed + 0.25]
    assert len(after) > 50, len(after)
    assert after[0]["setpoints_rx"] == after[-1]["setpoints_rx"], (after[0], after[-1])
    later = [r for r in rows if r["t_unix_s"] >= t_closed + 1.0]
    assert later[0]["setpoints_rx"] == later[-1]["setpoints_rx"]  # none once closed
    before = [r for r in rows if r["t_unix_s"] <= t_sent]
    assert before[-1]["setpoints_rx"] > 50  # it was streaming before
    # nothing commanded by the tracker afterwards: the stranger's state stands
    if how == "set_mode":
        assert rows[-1]["mode"] == pilot_name, rows[-1]
    else:
        assert rows[-1]["armed"] is False


async def test_with_signing_a_strangers_commands_and_setpoints_are_refused(
    tmp_path: Path,
) -> None:
    """Both ends signed: an unsigned stranger and one with a wrong key try SET_MODE, a
    forced disarm and 80 deg setpoints; none is obeyed, each is counted, tracking goes
    on; a replayed signed command is refused too."""
    key_file = tmp_path / "mavlink.key"
    key_file.write_bytes(KEY)
    anchor = time.time()
    clock = ScaledClock(speed=SPEED, anchor_s=anchor)
    log = tmp_path / "truth.jsonl"
    counters: dict[str, int] = {}
    extra = ("--signing-key", str(key_file), "--log", str(log), "--clock-anchor", str(anchor))
    async with sim_vehicle(SPEED, *extra, counters=counters) as port:
        svc, run = await _fly(port, clock, KEY)
        wrong = SignedMavlink(78, 190, bytes(32))  # a key, not the key
        friend = SignedMavlink(79, 190, KEY)  # the key: its replays must still fail
        unsigned, beat_u = await station(port, 77)
        forged, beat_f = await station(port, 78, mav=wrong)
        signed, beat_s = await station(port, 79, mav=friend)
        try:
            q80 = euler_to_quaternion(1.4, 0.0, 0.0)
            for st in (unsigned, forged):
                st.send(st.mav.set_mode_encode(1, 1, POSCTL))
                st.send(st.mav.command_long_encode(1, 1, 400, 0, 0.0, FORCE_DISARM, 0, 0, 0, 0, 0))
                for _ in range(20):
                    st.send(st.mav.set_attitude_target_encode(0, 1, 1, 7, q80, 0, 0, 0, 1.0))
            # a genuine signed request, then the same bytes again (a replay)
            once = signed.send(signed.mav.command_long_encode(1, 1, 512, 0, 148, 0, 0, 0, 0, 0, 0))
            await clock.sleep(0.5)
            signed.transport.sendto(once)
            await clock.sleep(2.0)
            assert svc.tracking and svc.state.tracking_reason is None
            snap = svc.telemetry
            assert snap is not None and snap.mode == "OFFBOARD" and snap.armed
            assert max(abs(snap.roll_rad), abs(snap.pitch_rad)) < 0.2  # no 80 deg flown
            acks = [m for m in signed.received if m.get_type() == "COMMAND_ACK"]
            assert [a.command for a in acks if a.target_system == 79] == [512]  # once only
            assert not any(m.get_type() == "COMMAND_ACK" for m in unsigned.received)
            link_counts = svc.link.counters()  # type: ignore[attr-defined]
            svc.request_stop()
            assert await asyncio.wait_for(run, 30.0) is ExitReason.STOPPED
        finally:
            for task in (beat_u, beat_f, beat_s):
                task.cancel()
            for st in (unsigned, forged, signed):
                st.transport.close()
    # the vehicle refused and counted them all; the tracker refused theirs to it too
    assert counters.get("rx_signing_unsigned", 0) >= 22, counters
    assert counters.get("rx_signing_bad_signature", 0) >= 22, counters
    assert counters.get("rx_signing_replayed", 0) >= 1, counters
    assert "rx_untrusted_set_mode" not in counters  # refused before any handler saw them
    rows = _truth(log)
    assert all(r["mode"] != "POSCTL" for r in rows)
    assert link_counts.unsigned_refused == 0  # sim-vehicle only speaks signed


async def test_an_unknown_autopilot_is_refused_before_arming() -> None:
    """pymavlink backend, the whole service: HANDSHAKE_FAILED naming the autopilot, and
    the vehicle never saw a command or a setpoint."""
    counters: dict[str, int] = {}
    async with sim_vehicle(SPEED, "--autopilot", "generic", counters=counters) as port:
        clock = ScaledClock(speed=SPEED, anchor_s=time.time())
        link = MavlinkLink(f"udpout:127.0.0.1:{port}", MavlinkLinkConfig(speed=SPEED))
        source = LeadFixSource(clock, HOME)  # a target: only the refusal stops the arming
        svc = TrackerService(
            HoverTracker(), link, source, FixGate(GateConfig(allow=("lead",))), _Sink(),
            ServiceConfig(start_alt_m=10.0), clock,
        )  # fmt: skip
        source.admitted = svc.state.fix_admitted.is_set
        assert await asyncio.wait_for(svc.run(), 30.0) is ExitReason.HANDSHAKE_FAILED
        await link.close()
    assert not [k for k in counters if k.startswith("cmd_")], counters
    assert "rx_setpoints" not in counters


async def test_the_mavsdk_backend_refuses_an_unknown_autopilot_too() -> None:
    mavsdk_link = pytest.importorskip("gcs_tracker.service.adapters.mavsdk.link")
    counters: dict[str, int] = {}
    async with sim_vehicle(SPEED, "--autopilot", "generic", counters=counters) as port:
        link = mavsdk_link.MavsdkLink(f"udpout:127.0.0.1:{port}")
        try:
            with pytest.raises(LinkError, match="not PX4"):
                await link.connect(timeout_s=10.0)
            with pytest.raises(LinkError, match="neither armed nor commanded"):
                await link.arm(timeout_s=2.0)
        finally:
            await link.close()
    assert "cmd_400_accepted" not in counters


@pytest.mark.parametrize("backend", ["pymavlink", "mavsdk"])
@pytest.mark.parametrize("sim", PERSONALITIES, ids=lambda p: p.name)
async def test_a_clean_stop_leaves_the_vehicle_in_its_own_hold_mode(
    tmp_path: Path, backend: str, sim: SimPersonality
) -> None:
    """The whole service: handshake (take-off in the firmware's way), tracking in its
    control mode, then ``max_duration_s`` ends it (STOPPED) and the vehicle is left armed,
    hovering in the firmware's hold mode (PX4 AUTO.LOITER, ArduCopter LOITER), at the
    altitude it tracked at, with no setpoint arriving any more."""
    anchor = time.time()
    clock = ScaledClock(speed=SPEED, anchor_s=anchor)
    log = tmp_path / "truth.jsonl"
    extra = ("--log", str(log), "--log-rate", "20", "--clock-anchor", str(anchor), *sim.args)
    async with sim_vehicle(SPEED, *extra) as port:
        svc, run = await _fly(port, clock, None, backend, max_duration_s=4.0)
        try:
            modes = {r["mode"] for r in _truth(log)[-20:]}
            assert modes == {sim.control_mode}, modes  # tracking in the control mode
            assert await asyncio.wait_for(run, 30.0) is ExitReason.STOPPED
            await svc.link.close()
            t_closed = clock.now_s()
            await clock.sleep(3.0)
        finally:
            await svc.link.close()
    rows = _truth(log)
    last = rows[-1]
    assert last["mode"] in sim.hold_modes and last["armed"], last
    tracked = max(i for i, r in enumerate(rows) if r["mode"] == sim.control_mode)
    held = rows[tracked + 1 :]  # from the switch to the hold on
    assert all(r["mode"] in sim.hold_modes for r in held), {r["mode"] for r in held}
    # hovering where the hold began (the tracker leaves it wherever it tracked), still
    assert abs(last["alt_m"] - held[0]["alt_m"]) < 1.0 and last["alt_m"] > 8.0, last
    assert abs(last["vd_m_s"]) < 0.2 and abs(last["vn_m_s"]) + abs(last["ve_m_s"]) < 0.3, last
    later = [r for r in rows if r["t_unix_s"] >= t_closed + 0.5]
    assert later and later[0]["setpoints_rx"] == later[-1]["setpoints_rx"]
