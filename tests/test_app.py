"""The service wiring (gcs_tracker/service/app/service.py) with an in-memory link and fix source.

The link here is a tiny scripted autopilot (arms, climbs on take-off, reports telemetry,
records every command and setpoint with its time); the fix source is a list. The
tracker is a recording stand-in whose command is a known function of the observation,
so the frame conversions (ENU/NED, paper/MAVLink signs) are checked against an
independent computation.
"""

from __future__ import annotations

import asyncio
import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pytest
from lead_fix import LeadFixSource
from virtual_time import LoopClock, run_virtual

from gcs_tracker.clock import ScaledClock
from gcs_tracker.core.geodesy import GeoOrigin, enu_to_geodetic
from gcs_tracker.errors import BrokerRefusedError, InputError, LinkError
from gcs_tracker.service.adapters.fake.fix_source import MemoryFixSource
from gcs_tracker.service.adapters.fake.status_sink import MemoryStatusSink
from gcs_tracker.service.app.service import TrackerService
from gcs_tracker.service.app.service_config import ServiceConfig
from gcs_tracker.service.app.tracker_worker import apply_and_step
from gcs_tracker.service.domain.exit_reasons import ExitReason
from gcs_tracker.service.domain.fix_gate import FixGate, GateConfig
from gcs_tracker.service.domain.fix_schema import TargetFix, encode_fix
from gcs_tracker.service.ports import MODE_HOLD, MODE_LAND, MODE_OFFBOARD, VehicleTelemetry

HOME = GeoOrigin(47.3977, 8.5456, 488.0)


@dataclass
class ScriptedVehicle:
    """An in-memory autopilot speaking ports.VehicleLink: enough for handshake and exit."""

    clock: ScaledClock
    pos_enu_m: tuple[float, float] = (12.0, -7.0)
    vel_ned_m_s: tuple[float, float, float] = (1.5, -0.5, 0.2)
    roll_rad: float = 0.1
    pitch_rad: float = -0.05
    refuse_arm: bool = False
    telemetry_stops_after_s: float | None = None
    heartbeat: bool = True
    armed: bool = False
    mode: str = "AUTO.READY"
    alt_m: float = 0.0
    streaming: bool = False
    events: list[tuple[str, Any]] = field(default_factory=list)
    setpoints: list[tuple[float, float, float, float]] = field(default_factory=list)

    async def connect(self, timeout_s: float = 10.0) -> None:
        if not self.heartbeat:
            await asyncio.sleep(timeout_s)
            raise LinkError("connect: no HEARTBEAT from the vehicle")
        self.events.append(("heartbeat", None))

    def _snapshot(self) -> VehicleTelemetry:
        lat, lon, _ = enu_to_geodetic(HOME, [*self.pos_enu_m, 0.0])
        north, east = self.pos_enu_m[1], self.pos_enu_m[0]
        return VehicleTelemetry(
            t_s=1.0,
            pos_ned_m=(north, east, -self.alt_m),
            vel_ned_m_s=self.vel_ned_m_s,
            roll_rad=self.roll_rad,
            pitch_rad=self.pitch_rad,
            yaw_rad=0.0,
            lat_deg=float(lat),
            lon_deg=float(lon),
            alt_m=self.alt_m,
            armed=self.armed,
            mode=self.mode,
            received_monotonic_s=time.monotonic(),
            home=HOME,
        )

    def latest_telemetry(self) -> VehicleTelemetry:
        return self._snapshot()

    def round_trip_s(self) -> float | None:
        return None  # an in-memory link: no delay to measure

    async def telemetry(self) -> Any:
        t0 = asyncio.get_running_loop().time()
        while True:
            await self.clock.sleep(0.05)
            elapsed = self.clock.speed * (asyncio.get_running_loop().time() - t0)
            if self.telemetry_stops_after_s is not None and elapsed > self.telemetry_stops_after_s:
                await asyncio.sleep(3600)
            yield self._snapshot()

    async def arm(self, timeout_s: float = 5.0) -> None:
        if self.refuse_arm:
            raise LinkError("arm: COMMAND_ACK DENIED")
        self.armed = True
        self.events.append(("arm", None))

    async def takeoff(self, alt_m: float, timeout_s: float = 60.0) -> None:
        if not self.armed:
            raise LinkError("takeoff: refused, disarmed")
        self.events.append(("takeoff", alt_m))
        self.mode = "AUTO.TAKEOFF"
        await self.clock.sleep(0.3)
        self.alt_m = alt_m

    async def start_attitude_control(
        self,
        roll_rad: float = 0.0,
        pitch_rad: float = 0.0,
        thrust01: float = 0.5,
        timeout_s: float = 5.0,
    ) -> None:
        self.events.append(("stream", (roll_rad, pitch_rad, thrust01)))
        self.streaming = True
        self.mode = MODE_OFFBOARD
        self.events.append(("mode", MODE_OFFBOARD))

    async def send_attitude(self, roll_rad: float, pitch_rad: float, thrust01: float) -> None:
        t = asyncio.get_running_loop().time()
        self.setpoints.append((t, roll_rad, pitch_rad, thrust01))
        self.events.append(("setpoint", self.mode))

    async def hold(self, timeout_s: float = 5.0) -> None:
        self.mode = MODE_HOLD
        self.events.append(("mode", MODE_HOLD))

    async def land(self, timeout_s: float = 5.0) -> None:
        self.mode = MODE_LAND
        self.events.append(("mode", MODE_LAND))


@dataclass(frozen=True)
class Cmd:
    phi_rad: float
    theta_rad: float
    thrust: float


@dataclass(frozen=True)
class Out:
    """The fields of core.tracker.TrackerOutput the service reads."""

    command: Cmd
    plan: Any = None
    z_plan_m: float = math.nan
    predicted_in_frame: float = math.nan
    rejections: tuple[Any, ...] = ()


@dataclass
class RecordingTracker:
    """Stand-in for core/tracker.py: records calls; command = f(observation)."""

    fixes: list[tuple[str, float, np.ndarray]] = field(default_factory=list)
    obs: list[Any] = field(default_factory=list)
    stale: list[str] = field(default_factory=list)
    dropped: list[str] = field(default_factory=list)
    step_times: list[float] = field(default_factory=list)
    fix_times: list[float] = field(default_factory=list)

    def add_fix(self, target_id: str, t_s: float, pos_m: Any, **kw: Any) -> None:
        if self.fixes and any(f[0] == target_id and f[1] >= t_s for f in self.fixes):
            raise InputError(f"fix of {target_id} not newer")
        self.fixes.append((target_id, t_s, np.asarray(pos_m)))
        self.fix_times.append(time.perf_counter())

    def mark_stale(self, target_id: str) -> None:
        self.stale.append(target_id)

    def drop(self, target_id: str) -> None:
        self.dropped.append(target_id)

    def step(self, obs: Any) -> Out:
        self.obs.append(obs)
        self.step_times.append(time.perf_counter())
        # a known command: phi = 0.2, theta = 0.1, T = 0.3
        return Out(Cmd(0.2, 0.1, 0.3), predicted_in_frame=0.8)


def primed_source(clock: ScaledClock, tid: str = "lead") -> LeadFixSource:
    """A fix source whose ``tid`` sends fixes over home until one is admitted (the
    service takes off at the first; an allow-list naming ``tid``, or ``TRUST_ALL``);
    :func:`led` tells it when."""
    return LeadFixSource(clock, HOME, tid)


def led(svc: TrackerService, source: LeadFixSource) -> TrackerService:
    """``source`` stops its lead fixes once ``svc`` has admitted one."""
    source.admitted = svc.state.fix_admitted.is_set
    return svc


async def _feed(svc: TrackerService, source: MemoryFixSource, fixes: list[TargetFix]) -> None:
    """The first fix once the origin is known (it takes the vehicle up: no flight without
    targets; a ``lead`` fix over home if there are none), the rest 0.2 scaled s apart once
    the vehicle is tracking (GPS times kept)."""
    while svc.state.config.origin_mode != "first_fix" and svc.origin is None:
        await asyncio.sleep(0.005)
    first, rest = (fixes[0], fixes[1:]) if fixes else (_fix_at("lead", svc.clock.now_s(), 0, 0), [])
    source.put(*encode_fix(first))
    while not svc.tracking:
        await asyncio.sleep(0.005)
    for fix in rest:
        await svc.clock.sleep(0.2)
        source.put(*encode_fix(fix))


Sink = MemoryStatusSink


def _service(
    vehicle: ScriptedVehicle,
    clock: ScaledClock,
    gate: GateConfig | None = None,
    **cfg: Any,
) -> tuple[TrackerService, RecordingTracker, Sink, MemoryFixSource]:
    tracker = RecordingTracker()
    sink = Sink()
    source = MemoryFixSource()
    config = ServiceConfig(**{"max_duration_s": 3.0, **cfg})
    link: Any = vehicle  # the part of ports.VehicleLink the service uses
    svc = TrackerService(
        tracker, link, source, FixGate(gate or GateConfig(allow=TRUST_ALL)), sink, config, clock
    )
    return svc, tracker, sink, source


async def _run(svc: TrackerService, source: MemoryFixSource, fixes: list[TargetFix]) -> ExitReason:
    feeder = asyncio.create_task(_feed(svc, source, fixes))
    try:
        return await asyncio.wait_for(svc.run(), timeout=10)
    finally:
        feeder.cancel()


def _fix_at(tid: str, t_s: float, east_m: float, north_m: float) -> TargetFix:
    lat, lon, _ = enu_to_geodetic(HOME, [east_m, north_m, 0.0])
    return TargetFix(tid, t_s, float(lat), float(lon))


async def test_handshake_order_tracks_and_holds_at_the_end() -> None:
    clock = ScaledClock(speed=5.0, anchor_s=time.time())
    veh = ScriptedVehicle(clock)
    svc, tracker, sink, source = _service(veh, clock)
    now = clock.now_s()
    fixes = [_fix_at("a", now + 0.1 * i, 30.0 + i, -40.0) for i in range(5)]
    reason = await _run(svc, source, fixes)
    assert reason is ExitReason.STOPPED
    kinds = [e[0] if e[0] != "mode" else f"mode:{e[1]}" for e in veh.events]
    # heartbeat, arm, take-off, level-hover stream then OFFBOARD, setpoints, ..., hold
    assert kinds[:5] == ["heartbeat", "arm", "takeoff", "stream", f"mode:{MODE_OFFBOARD}"]
    assert veh.events[2] == ("takeoff", ServiceConfig().start_alt_m)
    assert veh.events[3] == ("stream", (0.0, 0.0, 0.5))
    assert kinds[-1] == f"mode:{MODE_HOLD}"
    assert kinds.count("setpoint") > 20
    # every setpoint was sent before the final hold: never after it, never mid-command
    assert "setpoint" not in kinds[kinds.index(f"mode:{MODE_HOLD}") :]
    # the fixes reached the tracker through the real parser and gate, in the local ENU
    # plane of the vehicle's home (the geodetic origin when none is configured)
    assert [f[0] for f in tracker.fixes] == ["a"] * 5
    np.testing.assert_allclose(tracker.fixes[0][2], [30.0, -40.0], atol=0.01)
    np.testing.assert_allclose(tracker.fixes[4][2], [34.0, -40.0], atol=0.01)
    assert svc.status()["intake"]["accepted"] == 5
    assert sink.docs and sink.docs[-1]["tracking"] is True
    assert svc.origin == HOME


async def test_frames_observation_and_command_conversion() -> None:
    clock = ScaledClock(speed=5.0, anchor_s=time.time())
    veh = ScriptedVehicle(clock)
    svc, tracker, _, source = _service(veh, clock, max_duration_s=1.0)
    await _run(svc, source, [])
    assert tracker.obs, "the control loop never stepped"
    obs = tracker.obs[-1]
    # ENU position from the geodetic position around home; z = height above home
    np.testing.assert_allclose(obs.pos_m, [12.0, -7.0, ServiceConfig().start_alt_m], atol=0.01)
    # NED velocity (1.5 north, -0.5 east, 0.2 down) -> ENU (-0.5, 1.5, -0.2)
    np.testing.assert_allclose(obs.vel_m_s, [-0.5, 1.5, -0.2])
    # paper phi = roll, theta = -pitch (docs/ARCHITECTURE.md, "Frames")
    assert obs.phi_rad == pytest.approx(0.1)
    assert obs.theta_rad == pytest.approx(0.05)
    assert abs(obs.t_s - clock.now_s()) < 2.0  # the scaled clock, same as the fixes'
    # command (phi 0.2, theta 0.1, T 0.3) -> roll 0.2, pitch -0.1, thrust (1 + 0.3) / 2
    _, roll, pitch, thrust01 = veh.setpoints[-1]
    assert (roll, pitch) == pytest.approx((0.2, -0.1))
    assert thrust01 == pytest.approx(0.65)


def test_setpoint_stream_is_steady_on_its_deadline_grid() -> None:
    """The send schedule on virtual time (tests/virtual_time.py): with no fresh command,
    a setpoint at every slot of the 40 Hz grid t0 + k / rate (none early, none late,
    no drift); the control loop's fresh commands (10 Hz) go out at once, in between.
    (The real lateness through the broker and UDP is the benchmark's figure:
    gcs_tracker/tools/latency_bench.py.)"""
    rate_hz, out = 40.0, {}

    async def scenario() -> None:
        clock = LoopClock(speed=1.0)
        veh = ScriptedVehicle(clock)
        tracker = LoopTimedTracker()
        config = ServiceConfig(setpoint_rate_hz=rate_hz, max_duration_s=1.5)
        link: Any = veh
        source = primed_source(clock)
        svc = led(TrackerService(
            tracker, link, source, FixGate(GateConfig(allow=TRUST_ALL)), Sink(),
            config, clock,
            stepper=InlineStepper(tracker),
        ), source)  # fmt: skip
        out.update(reason=await svc.run(), svc=svc, veh=veh, tracker=tracker)

    run_virtual(scenario())
    assert out["reason"] is ExitReason.STOPPED
    lateness = np.asarray(out["svc"].setpoint_lateness_s)
    assert lateness.size > 40
    np.testing.assert_allclose(lateness, 0.0, atol=1e-9)  # every slot on its deadline
    sends = np.array([t for t, *_ in out["veh"].setpoints])
    steps = np.array(out["tracker"].step_times)
    assert steps.size >= 10
    # each fresh command is sent at its step's instant
    np.testing.assert_allclose([sends[sends >= t][0] for t in steps], steps, atol=1e-9)
    # the rest sit exactly on the grid t0 + k / rate, one per slot, none skipped
    fresh = np.isin(np.round(sends, 9), np.round(steps, 9))
    grid = sends[~fresh]
    k = (grid - grid[0]) * rate_hz
    np.testing.assert_allclose(k, np.round(k), atol=1e-6)
    np.testing.assert_array_equal(np.diff(np.round(k)), 1)


async def test_refused_arm_is_a_handshake_failure_and_nothing_is_flown() -> None:
    clock = ScaledClock(speed=5.0)
    veh = ScriptedVehicle(clock, refuse_arm=True)
    svc, tracker, _, source = _service(veh, clock)
    reason = await _run(svc, source, [])
    assert reason is ExitReason.HANDSHAKE_FAILED
    assert int(reason) == 3
    assert not veh.setpoints and not tracker.obs
    assert ("mode", MODE_HOLD) not in veh.events  # never armed: nothing to hold


async def test_no_heartbeat_is_a_handshake_failure() -> None:
    clock = ScaledClock(speed=10.0)
    veh = ScriptedVehicle(clock, heartbeat=False)
    svc, _, _, source = _service(veh, clock, heartbeat_timeout_s=1.0)
    assert await _run(svc, source, []) is ExitReason.HANDSHAKE_FAILED


def test_lost_telemetry_stops_and_lands_when_configured() -> None:
    """On virtual time: telemetry goes silent 2.5 scaled s after it began; the service
    stops TELEMETRY_LOST telemetry_timeout (1 s) later, not before, and lands."""
    out: dict[str, Any] = {}

    async def scenario() -> None:
        clock = LoopClock(speed=5.0)
        veh = ScriptedVehicle(clock, telemetry_stops_after_s=2.5)
        tracker = LoopTimedTracker()
        config = ServiceConfig(max_duration_s=30.0, telemetry_timeout_s=1.0, on_exit="land")
        link: Any = veh
        source = primed_source(clock)
        svc = led(TrackerService(
            tracker, link, source, FixGate(GateConfig(allow=TRUST_ALL)), Sink(),
            config, clock,
            stepper=InlineStepper(tracker),
        ), source)  # fmt: skip
        t0 = asyncio.get_running_loop().time()
        reason = await svc.run()
        scaled_s = clock.speed * (asyncio.get_running_loop().time() - t0)
        out.update(reason=reason, veh=veh, scaled_s=scaled_s)

    run_virtual(scenario())
    reason, veh = out["reason"], out["veh"]
    assert reason is ExitReason.TELEMETRY_LOST
    assert int(reason) == 4
    assert veh.events[-1] == ("mode", MODE_LAND)
    # the last sample came at 2.5 scaled s (one every 0.05 s); stopped 1 s after it
    assert out["scaled_s"] == pytest.approx(2.5 + 1.0, abs=0.06)


async def test_request_stop_like_sigterm_holds() -> None:
    clock = ScaledClock(speed=5.0)
    veh = ScriptedVehicle(clock)
    svc, _, _, source = _service(veh, clock, max_duration_s=None)
    feeder = asyncio.create_task(_feed(svc, source, []))  # the first fix takes it up
    task = asyncio.create_task(svc.run())
    deadline = asyncio.get_running_loop().time() + 30.0  # a guard: tracking is awaited
    while not svc.tracking:
        assert not task.done() and asyncio.get_running_loop().time() < deadline
        await asyncio.sleep(0.01)
    feeder.cancel()
    svc.request_stop()
    assert await asyncio.wait_for(task, timeout=5) is ExitReason.STOPPED
    assert veh.events[-1] == ("mode", MODE_HOLD)


@dataclass
class StallingTracker(RecordingTracker):
    """Steps normally ``good_steps`` times, then hangs (``hang``) or fails every step."""

    good_steps: int = 5
    hang: bool = True

    def step(self, obs: Any) -> Out:
        if len(self.obs) >= self.good_steps:
            if self.hang:
                time.sleep(1.5)  # a hung worker (wall seconds, longer than the age limit)
            raise InputError("the tracker is broken")
        return super().step(obs)


@pytest.mark.parametrize("hang", [True, False])
async def test_a_stalled_tracker_stops_the_stream_and_holds(hang: bool) -> None:
    clock = ScaledClock(speed=5.0)
    veh = ScriptedVehicle(clock)
    tracker = StallingTracker(hang=hang)
    config = ServiceConfig(max_duration_s=30.0, max_command_age_s=0.5)
    link: Any = veh
    source = primed_source(clock)
    svc = led(
        TrackerService(
            tracker,
            link,
            source,
            FixGate(GateConfig(allow=TRUST_ALL)),
            Sink(),
            config,
            clock,
        ),
        source,
    )
    reason = await asyncio.wait_for(svc.run(), timeout=10)
    assert reason is ExitReason.TRACKER_STALLED
    assert int(reason) == 7
    assert veh.events[-1] == ("mode", MODE_HOLD)
    assert svc.counters.stale_commands >= 1
    # the stale command was re-sent for at most max_command_age after the last fresh
    # one reached the loop (both on the loop's clock: the worker thread's scheduling
    # does not enter), then never again
    sends = [t for t, *_ in veh.setpoints]
    assert max(sends) - svc.state.command_t <= clock.wall_s(0.5) + 1e-9
    kinds = [e[0] for e in veh.events]
    assert "setpoint" not in kinds[kinds.index("mode", 5) :]  # none after the hold


async def test_bad_fixes_are_counted_and_change_nothing() -> None:
    clock = ScaledClock(speed=5.0, anchor_s=time.time())
    veh = ScriptedVehicle(clock)
    svc, tracker, _, source = _service(veh, clock, max_duration_s=2.0)
    now = clock.now_s()
    source.put("gcs-tracker/targets/a/fix", b'{"v": 1, "lat_deg": "x"}')  # wrong type
    source.put("gcs-tracker/targets/a/fix", b"{not json")
    good = _fix_at("a", now, 5.0, 5.0)
    late = _fix_at("a", now - 1.0, 5.0, 5.0)  # older than the accepted one: out of order
    future = _fix_at("b", now + 600.0, 1.0, 1.0)
    await _run(svc, source, [good, good, late, future, _fix_at("b", now, 1.0, 1.0)])
    assert [f[0] for f in tracker.fixes] == ["a", "b"]
    status = svc.status()
    assert status["intake"]["accepted"] == 2
    assert status["intake"]["rejected"] == 5
    rejections = status["fix_rejections"]
    assert rejections["duplicate"] == 1 and rejections["out_of_order"] == 1
    assert rejections["from_future"] == 1 and rejections["malformed_json"] == 1
    assert svc.tracking  # the service carried on


async def test_silent_target_goes_stale_then_dropped_and_says_so() -> None:
    clock = ScaledClock(speed=10.0, anchor_s=time.time())
    veh = ScriptedVehicle(clock)
    svc, tracker, _, source = _service(
        veh,
        clock,
        GateConfig(allow=TRUST_ALL, stale_after_s=2.0, drop_after_s=6.0, max_age_s=4.0),
        max_duration_s=12.0,
    )
    status_seen: list[dict[str, Any]] = []

    async def watch() -> None:
        while True:
            await clock.sleep(0.5)
            status_seen.append(svc.status())

    watcher = asyncio.create_task(watch())
    await _run(svc, source, [_fix_at("quiet", clock.now_s() + 0.2, 0.0, 0.0)])
    watcher.cancel()
    assert tracker.stale == ["quiet"]
    assert tracker.dropped == ["quiet"]
    assert any(s["stale"] == ["quiet"] for s in status_seen)
    final = svc.status()
    assert final["dropped"] == ["quiet"]
    assert "no fix for" in final["targets"][0]["reason"]


def test_scaled_clock_runs_faster_about_its_anchor() -> None:
    clock = ScaledClock(speed=4.0, anchor_s=time.time() - 10.0)
    # 10 s of wall time since the anchor are 40 scaled seconds
    assert clock.now_s() - clock.anchor_s == pytest.approx(40.0, abs=0.05)
    assert clock.wall_s(8.0) == 2.0
    with pytest.raises(ValueError, match="speed"):
        ScaledClock(speed=0.0)
    assert abs(ScaledClock().now_s() - time.time()) < 0.01


def test_config_is_validated() -> None:
    with pytest.raises(ValueError, match="setpoint_rate_hz"):
        ServiceConfig(setpoint_rate_hz=200.0)
    with pytest.raises(ValueError, match="on_exit"):
        ServiceConfig(on_exit="crash")
    with pytest.raises(ValueError, match="fixed"):
        ServiceConfig(origin_mode="fixed")


class InlineStepper:
    """A Stepper that applies and steps on the event loop itself (the stand-in tracker
    is instant), so a virtual-time loop sees every step at its scheduled instant."""

    def __init__(self, tracker: Any) -> None:
        self.tracker = tracker

    async def start(self) -> None:
        return None

    async def step(self, ops: Any, obs: Any) -> Any:
        return apply_and_step(self.tracker, ops, obs)

    async def close(self) -> None:
        return None


@dataclass
class LoopTimedTracker(RecordingTracker):
    """The recording stand-in, with its step and fix times read from the loop's clock."""

    def add_fix(self, target_id: str, t_s: float, pos_m: Any, **kw: Any) -> None:
        super().add_fix(target_id, t_s, pos_m, **kw)
        self.fix_times[-1] = asyncio.get_running_loop().time()

    def step(self, obs: Any) -> Out:
        out = super().step(obs)
        self.step_times[-1] = asyncio.get_running_loop().time()
        return out


@pytest.mark.parametrize("on_gps_second", [False, True])
def test_control_grid_phase_locks_to_fix_epochs(on_gps_second: bool) -> None:
    """The step schedule against the fix epochs, on virtual time (tests/virtual_time.py):
    fixes of one GPS epoch arrive together once a second; the epoch is stepped on as
    soon as it is in (coalescing: FIX_QUIET_S for an epoch with a new target, none once
    every active target has sent), and the steps stay dt apart (never closer than
    dt / 2). Fixes on the GPS second find the grid locked from the first epoch on; at
    an arbitrary phase the first epoch may wait up to dt / 2, the next ones do not.
    The fresh command goes out at once: the setpoint carrying an epoch is sent at its
    step's instant. Every number here is the schedule's, none the machine's."""
    from gcs_tracker.service.app.control import FIX_COALESCE_MAX_S, FIX_QUIET_S

    dt_s = 0.1
    schedule: dict[str, Any] = {}

    async def scenario() -> None:
        clock = LoopClock(speed=1.0)
        veh = ScriptedVehicle(clock)
        tracker = LoopTimedTracker()
        source = primed_source(clock, "a")  # the first admitted fix takes it up
        config = ServiceConfig(max_duration_s=3.2)
        link: Any = veh
        svc = led(TrackerService(
            tracker, link, source, FixGate(GateConfig(allow=TRUST_ALL)), Sink(), config, clock,
            stepper=InlineStepper(tracker),
        ), source)  # fmt: skip
        loop = asyncio.get_running_loop()
        epochs: list[float] = []

        async def feed() -> None:
            while not svc.tracking:
                await asyncio.sleep(0.01)
            if on_gps_second:
                await asyncio.sleep(1.0 - clock.now_s() % 1.0 + 0.001)  # 1 ms after it
            else:
                await asyncio.sleep(0.037)  # an arbitrary phase against the control grid
            for k in range(3):
                epochs.append(loop.time())
                for tid in ("b", "c", "a"):  # "a" (the lead) known: the new ones first
                    source.put(*encode_fix(_fix_at(tid, clock.now_s(), 10.0 * k, 0.0)))
                await asyncio.sleep(1.0)

        feeder = asyncio.create_task(feed())
        reason = await svc.run()
        feeder.cancel()
        schedule.update(
            reason=reason, epochs=epochs, steps=tracker.step_times, fixes=tracker.fix_times,
            setpoints=[t for t, *_ in veh.setpoints], n_fixes=len(tracker.fixes),
        )  # fmt: skip

    run_virtual(scenario())
    assert schedule["reason"] is ExitReason.STOPPED
    assert schedule["n_fixes"] == 1 + 9  # the one before take-off, then three epochs
    steps = np.array(schedule["steps"])
    gaps = np.diff(steps)
    assert gaps.min() >= 0.5 * dt_s - 1e-9  # never two steps closer than dt / 2
    assert np.median(gaps) == pytest.approx(dt_s, abs=0.001)  # (+ the lock's 0.8 ms)
    epochs = np.array(schedule["epochs"])
    assert epochs.size == 3
    carrying = [steps[steps >= t][0] for t in epochs]  # the step each epoch's fixes reach
    delays = np.array(carrying) - epochs
    # the first epoch brings new targets: stepped after FIX_QUIET_S of quiet (or at
    # dt / 2 after the last step, unlocked); then all are known: stepped at once
    assert delays[0] == pytest.approx(FIX_QUIET_S, abs=1e-6) or (
        not on_gps_second and FIX_QUIET_S < delays[0] <= 0.5 * dt_s + FIX_COALESCE_MAX_S
    )
    np.testing.assert_allclose(delays[1:], 0.0, atol=1e-6)
    # each epoch's fixes were applied just before its step, none earlier than it arrived
    fixes = np.array(schedule["fixes"][1:]).reshape(3, 3)
    assert np.all(fixes >= epochs[:, None]) and np.all(fixes <= np.array(carrying)[:, None])
    # the fresh command is sent at the step, not at the next setpoint slot
    sends = np.array(schedule["setpoints"])
    first_send = np.array([sends[sends >= t][0] for t in carrying])
    np.testing.assert_allclose(first_send, carrying, atol=1e-6)


# ------------------------------------------------ the stale-command limit (virtual time)


def test_the_stale_command_limit_defaults_to_one_second() -> None:
    """1 s, the autopilot's own offboard-loss timeout (PX4 COM_OF_LOSS_T): in the
    service's defaults and in the service as the shipped configuration builds it."""
    from gcs_tracker.config import run
    from gcs_tracker.config.settings import DEFAULT_CONFIG, load_settings

    assert ServiceConfig().max_command_age_s == 1.0
    shipped = run.service_config(load_settings(DEFAULT_CONFIG), max_duration_s=None)
    assert shipped.max_command_age_s == 1.0


class HangingStepper(InlineStepper):
    """Steps ``good_steps`` times, then never answers again (a hung worker)."""

    def __init__(self, tracker: Any, good_steps: int = 5) -> None:
        super().__init__(tracker)
        self.good_steps = good_steps

    async def step(self, ops: Any, obs: Any) -> Any:
        if obs is not None and len(self.tracker.obs) >= self.good_steps:
            await asyncio.sleep(3600.0)
        return await super().step(ops, obs)


@dataclass
class WatchingVehicle(ScriptedVehicle):
    """Records, with each setpoint, the age of the service's command and its exit reason."""

    service: Any = None
    sends: list[tuple[float, float, Any]] = field(default_factory=list)
    hold_t: float | None = None

    async def send_attitude(self, roll_rad: float, pitch_rad: float, thrust01: float) -> None:
        t = asyncio.get_running_loop().time()
        self.sends.append((t, self.service.state.command_t, self.service.exit_reason))
        await super().send_attitude(roll_rad, pitch_rad, thrust01)

    async def hold(self, timeout_s: float = 5.0) -> None:
        self.hold_t = asyncio.get_running_loop().time()
        await super().hold(timeout_s)


@pytest.mark.parametrize("failure", ["hung", "failing"])
def test_no_stale_setpoint_leaves_and_none_after_tracker_stalled(failure: str) -> None:
    """With the default limit, a tracker that stops producing commands (hung, or every
    step failing) stops the stream exactly when the command turns 1 s old: every
    setpoint sent carries a command at most 1 s old, none is sent once TRACKER_STALLED
    is decided, and the vehicle is held within one setpoint period of the limit."""
    out: dict[str, Any] = {}

    async def scenario() -> None:
        clock = LoopClock(speed=1.0)
        veh = WatchingVehicle(clock)
        tracker: RecordingTracker
        if failure == "hung":
            tracker = LoopTimedTracker()
            stepper: Any = HangingStepper(tracker)
        else:
            tracker = StallingTracker(hang=False)
            stepper = InlineStepper(tracker)
        config = ServiceConfig(max_duration_s=30.0)  # the default max_command_age_s
        link: Any = veh
        gate = FixGate(GateConfig(allow=TRUST_ALL))
        source = primed_source(clock)
        svc = led(TrackerService(
            tracker, link, source, gate, Sink(), config, clock, stepper=stepper,
        ), source)  # fmt: skip
        veh.service = svc
        out.update(reason=await svc.run(), veh=veh, svc=svc, config=config)

    run_virtual(scenario())
    veh, svc, config = out["veh"], out["svc"], out["config"]
    assert out["reason"] is ExitReason.TRACKER_STALLED
    max_age_s = 1.0  # the default limit, pinned (not read back from the config)
    period_s = 1.0 / config.setpoint_rate_hz
    assert svc.counters.steps == 5  # five good commands, then none
    last_command_t = svc.state.command_t
    ages = np.array([t - made for t, made, _ in veh.sends])
    assert ages.max() <= max_age_s + 1e-9  # no stale setpoint left
    assert ages.max() > max_age_s - period_s  # the last command was streamed up to the limit
    assert all(reason is None for *_, reason in veh.sends)  # none after TRACKER_STALLED
    assert veh.hold_t is not None
    assert max_age_s < veh.hold_t - last_command_t <= max_age_s + period_s + 1e-9
    assert svc.counters.stale_commands == 1
    assert veh.events[-1] == ("mode", MODE_HOLD)


async def test_first_fix_origin_mode() -> None:
    clock = ScaledClock(speed=5.0, anchor_s=time.time())
    veh = ScriptedVehicle(clock)
    svc, tracker, _, source = _service(veh, clock, origin_mode="first_fix", max_duration_s=2.0)
    now = clock.now_s()
    first = _fix_at("a", now, 100.0, 50.0)
    await _run(svc, source, [first, _fix_at("a", now + 0.5, 110.0, 50.0)])
    assert svc.origin is not None
    assert (svc.origin.lat_deg, svc.origin.lon_deg) == (first.lat_deg, first.lon_deg)
    np.testing.assert_allclose(tracker.fixes[0][2], [0.0, 0.0], atol=1e-6)
    np.testing.assert_allclose(tracker.fixes[1][2], [10.0, 0.0], atol=0.01)
    # the vehicle, 100 m west and 50 m south of that first fix (at home + (12, -7))
    np.testing.assert_allclose(tracker.obs[-1].pos_m[:2], [12.0 - 100.0, -7.0 - 50.0], atol=0.02)


async def test_real_tracker_flies_the_fake_vehicle_over_the_targets() -> None:
    """E2's in-memory PX4-like vehicle, the real core Tracker, fixes through the real
    parser and gate: the vehicle leaves home for a group 40 m east and 30 m north,
    and ends above it (the command signs and frames are right end to end)."""
    from gcs_tracker.core.params import EstimatorParams, TrackerParams
    from gcs_tracker.core.tracker import Tracker
    from gcs_tracker.service.adapters.fake.link import FakeLink, FakeVehicleParams

    speed = 4.0  # the 3 s command age (below) is 0.75 wall s: room on a loaded machine
    clock = ScaledClock(speed=speed, anchor_s=time.time())
    home = FakeVehicleParams().home
    # the fake's offboard-loss failsafe no sooner than the 3 s command age below
    link = FakeLink(FakeVehicleParams(offboard_loss_s=3.0), speed=speed)
    params = TrackerParams(estimator=EstimatorParams(n_particles=30))
    tracker = Tracker(params, np.random.default_rng(1))
    source = MemoryFixSource()
    svc = TrackerService(
        tracker,
        link,
        source,
        FixGate(GateConfig(allow=TRUST_ALL)),
        Sink(),
        ServiceConfig(start_alt_m=20.0, max_duration_s=25.0, max_command_age_s=3.0),
        clock,
    )

    async def targets() -> None:  # four walkers standing 40 m east, 30 m north of home
        for _ in range(30):  # from the start: the first fix takes the vehicle up
            now = clock.now_s()
            for i, (de, dn) in enumerate(((0, 0), (4, 0), (0, 4), (4, 4))):
                lat, lon, _ = enu_to_geodetic(home, [40.0 + de, 30.0 + dn, 0.0])
                source.put(*encode_fix(TargetFix(f"w{i}", now, float(lat), float(lon))))
            await clock.sleep(1.0)

    feeder = asyncio.create_task(targets())
    reason = await asyncio.wait_for(svc.run(), timeout=60)
    feeder.cancel()
    assert reason is ExitReason.STOPPED
    telem = link.latest_telemetry()
    assert telem is not None
    north, east, down = telem.pos_ned_m
    assert math.hypot(east - 42.0, north - 32.0) < 5.0  # over the group's centre
    assert -down > 5.0 and link.mode == MODE_HOLD  # left hovering
    status = svc.status()
    assert status["service"]["step_errors"] == 0
    assert status["predicted_in_frame_share"] is not None


async def test_process_stepper_steps_exactly_as_in_process() -> None:
    """The service's tracker in a child process gives the very commands the same tracker
    gives in this process (same seed, same operations), reports refusals, and stops."""
    from functools import partial

    from gcs_tracker.core.params import EstimatorParams, TrackerParams
    from gcs_tracker.core.tracker import Tracker, VehicleObservation
    from gcs_tracker.service.app.tracker_worker import (
        AddFix,
        MarkStale,
        ProcessStepper,
        ThreadStepper,
        TrackerOp,
    )

    params = TrackerParams(estimator=EstimatorParams(n_particles=20))
    factory = partial(Tracker, params, np.random.default_rng(7))
    local = ThreadStepper(factory())
    remote = ProcessStepper(factory)
    await remote.start()
    try:
        for k in range(5):
            ops: list[TrackerOp] = [
                AddFix(f"t{i}", 100.0 + k, np.array([10.0 * i + k, 5.0]), 1.0, 0.5)
                for i in range(3)
            ]
            if k == 2:
                ops.append(MarkStale("nobody"))
            obs = VehicleObservation(100.5 + k, np.array([0.0, 0.0, 20.0]), np.zeros(3), 0.0, 0.0)
            a = await local.step(ops, obs)
            b = await remote.step(ops, obs)
            # the same numbers (to rounding: the child's BLAS is single-threaded)
            assert a.output is not None and b.output is not None
            ca, cb = a.output.command, b.output.command
            np.testing.assert_allclose(
                [cb.phi_rad, cb.theta_rad, cb.thrust], [ca.phi_rad, ca.theta_rad, ca.thrust],
                rtol=1e-12, atol=1e-14,
            )  # fmt: skip
            np.testing.assert_allclose(b.output.reference, a.output.reference, rtol=1e-12)
            assert b.refusals == a.refusals
            assert len(b.refusals) == (k == 2)  # marking an unknown target stale is refused
            assert k != 2 or "nobody" in b.refusals[0]
        bad_obs = VehicleObservation(0.0, np.array([0.0, 0.0, 20.0]), np.zeros(3), 0.0, 0.0)
        result = await remote.step([], bad_obs)  # older than the last: refused
        assert result.output is None and isinstance(result.error, InputError)
    finally:
        await remote.close()
        await remote.close()  # idempotent
    with pytest.raises(LinkError):
        await remote.step([], None)


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--speed", "0"], "--speed"),
        (["--set", "camera.fov_h_deg=500"], "camera.fov_h_deg"),
        (["--set", "rates.control_hz=20"], "1 / horizon.dt_s"),
        (["--set", "nonsense.key=1"], "nonsense"),
        (["--link", "udpbcast:127.0.0.1:5760"], "unsupported scheme 'udpbcast'"),
        (["--link", "/dev/ttyS0:12345"], "12345 baud is not a standard rate"),
        (["--config", "/nonexistent.toml"], "does not exist"),
    ],
)
def test_gcs_tracker_refuses_bad_configuration_with_exit_code_2(
    argv: list[str], message: str, capsys: pytest.CaptureFixture[str]
) -> None:
    from gcs_tracker.config import run

    assert run.main(argv) == 2
    assert message in capsys.readouterr().err


# ------------------------------------------------------------ the step schedule (pure)

from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from gcs_tracker.service.domain.control_grid import ControlGrid  # noqa: E402

TRUST_ALL = ("*",)  # every id trusted from its first fix: these tests are about the loop

DT = 0.1
MARGIN = 0.008


def _simulate_grid(
    arrivals: list[float], coalesce_s: float, t_end: float, start: float = 0.0
) -> tuple[list[float], list[bool]]:
    """An event loop that wakes exactly on time: the steps, and per epoch whether the
    grid stepped on it at once."""
    grid = ControlGrid(period_s=DT, next_t=start, margin_s=MARGIN, ticks_per_epoch=10)
    steps: list[float] = []
    at_once: list[bool] = []
    pending = sorted(arrivals)
    while True:
        fix_t = pending[0] + coalesce_s if pending else math.inf
        if min(fix_t, grid.next_t) > t_end:
            return steps, at_once
        if fix_t < grid.next_t:
            pending.pop(0)
            stepped = grid.fix(fix_t)
            at_once.append(stepped)
            if stepped:
                steps.append(fix_t)
        else:
            now = grid.next_t
            grid.tick(now)
            steps.append(now)


@settings(max_examples=200, deadline=None)
@given(
    arrivals=st.lists(st.floats(0.0, 10.0), max_size=40),
    coalesce_s=st.floats(0.0, 0.015),
)
def test_grid_steps_are_never_closer_than_dt_half_nor_much_further_than_dt(
    arrivals: list[float], coalesce_s: float
) -> None:
    steps, _ = _simulate_grid(arrivals, coalesce_s, 12.0)
    gaps = np.diff(steps)
    assert np.all(gaps >= DT / 2 - 1e-9)
    assert np.all(gaps <= DT + MARGIN + 1e-9)


@settings(max_examples=200, deadline=None)
@given(
    phase=st.floats(0.0, 1.0, exclude_max=True),
    jitter=st.lists(st.floats(-0.003, 0.003), min_size=8, max_size=8),
    coalesce_s=st.floats(0.0, 0.002),
)
def test_grid_locks_onto_gps_epochs_by_the_second_one(
    phase: float, jitter: list[float], coalesce_s: float
) -> None:
    """Epochs once a second with a few ms of jitter, any phase against the grid: from
    the second epoch on, every one is stepped on as it arrives (the first may wait up
    to dt / 2 while the grid re-phases)."""
    arrivals = [1.0 + phase + k + j for k, j in enumerate(jitter)]
    steps, at_once = _simulate_grid(arrivals, coalesce_s, 10.5)
    assert len(at_once) == 8
    step_t = np.array(steps)
    waits = [step_t[step_t >= a + coalesce_s - 1e-12][0] - (a + coalesce_s) for a in arrivals]
    assert waits[0] <= DT / 2 + 1e-9
    assert max(waits[1:]) < 1e-6


def test_grid_validates_its_period() -> None:
    with pytest.raises(ValueError, match="period_s"):
        ControlGrid(period_s=0.0, next_t=0.0)
    with pytest.raises(ValueError, match="margin_s"):
        ControlGrid(period_s=0.1, next_t=0.0, margin_s=0.2)


def _confirm(fut: asyncio.Future[None]) -> None:
    if not fut.done():
        fut.set_result(None)


class ConfirmingSink:
    """A status sink that waits for its publication's confirmation as aiomqtt does.

    ``aiomqtt.Client.publish`` awaits the broker's confirmation through
    ``asyncio.wait_for``; on Python 3.11 that returns (rather than raising) when the
    task is cancelled in the loop iteration where the confirmation arrives. The first
    publication here is confirmed exactly then: by a callback on the supervisor task,
    which runs right after the TaskGroup's own (that cancels every task); later ones
    are confirmed 10 ms later, as a live broker would.
    """

    def __init__(self) -> None:
        self.pending: asyncio.Future[None] | None = None
        self.n_published = 0

    async def publish(self, status: dict[str, Any]) -> None:
        loop = asyncio.get_running_loop()
        fut: asyncio.Future[None] = loop.create_future()
        if self.pending is None:
            self.pending = fut
        else:
            loop.call_later(0.01, _confirm, fut)
        await asyncio.wait_for(fut, timeout=30.0)
        self.n_published += 1

    async def publish_event(self, event: Any) -> None:
        pass


async def test_stop_while_a_status_publication_is_confirmed_still_ends_and_holds() -> None:
    # the demo's "tracker_exit_code: -9": SIGTERM arrived as a status publication was
    # confirmed; the status task swallowed the TaskGroup's cancel and kept publishing, the
    # group never ended, and the vehicle was left to the autopilot's failsafe
    clock = ScaledClock(speed=5.0)
    veh = ScriptedVehicle(clock)
    sink = ConfirmingSink()
    config = ServiceConfig(max_duration_s=None, status_rate_hz=20.0)
    link: Any = veh
    source = primed_source(clock)
    svc = led(
        TrackerService(
            RecordingTracker(),
            link,
            source,
            FixGate(GateConfig(allow=TRUST_ALL)),
            sink,
            config,
            clock,
        ),
        source,
    )
    task = asyncio.create_task(svc.run())
    deadline = time.monotonic() + 5.0
    while not (svc.tracking and sink.pending is not None):
        assert time.monotonic() < deadline, "the service never started tracking"
        await asyncio.sleep(0.01)
    supervisor = next(t for t in asyncio.all_tasks() if t.get_name() == "supervisor")
    pending = sink.pending
    supervisor.add_done_callback(lambda _: pending.set_result(None))
    svc.request_stop()
    done, _ = await asyncio.wait([task], timeout=5.0)
    if not done:  # leave nothing running for the next test
        task.cancel()
        await asyncio.wait([task], timeout=5.0)
    assert done, "the service did not stop: a task swallowed the TaskGroup's cancellation"
    assert task.result() is ExitReason.STOPPED
    assert pending.done()
    assert veh.events[-1] == ("mode", MODE_HOLD)


class GatedSource(LeadFixSource):
    """A fix source whose broker accepts it when ``accept`` is set, or refuses it."""

    def __init__(self, clock: ScaledClock) -> None:
        super().__init__(clock, HOME)
        self.accept = asyncio.Event()
        self.refuse = False

    async def wait_connected(self) -> None:
        await self.accept.wait()
        if self.refuse:
            raise BrokerRefusedError("refused: bad username or password")


@pytest.mark.parametrize("refuse", [False, True])
async def test_take_off_waits_for_the_broker_to_accept(refuse: bool) -> None:
    clock = ScaledClock(speed=5.0)
    veh = ScriptedVehicle(clock)
    source = GatedSource(clock)
    source.refuse = refuse
    link: Any = veh
    svc = TrackerService(RecordingTracker(), link, source, FixGate(GateConfig(allow=("lead",))),
                         Sink(), ServiceConfig(max_duration_s=1.0), clock)  # fmt: skip
    led(svc, source)
    task = asyncio.create_task(svc.run())
    await clock.sleep(2.0)
    assert [e[0] for e in veh.events] == ["heartbeat"]  # connected, nothing armed
    source.accept.set()
    reason = await asyncio.wait_for(task, timeout=10)
    kinds = [e[0] for e in veh.events]
    if refuse:
        assert reason is ExitReason.BROKER_REFUSED and int(reason) == 10
        assert kinds == ["heartbeat"] and not veh.setpoints
    else:
        assert reason is ExitReason.STOPPED
        assert kinds[1:3] == ["arm", "takeoff"]
