"""Run the real ``sim-vehicle`` as a subprocess on a free loopback port (for link tests)."""

from __future__ import annotations

import asyncio
import contextlib
import importlib.util
import json
import sys
from collections.abc import AsyncIterator
from dataclasses import dataclass

import numpy as np
import pytest

from gcs_tracker import frames
from gcs_tracker.service.ports import VehicleLink

SPEED = 10.0


@dataclass(frozen=True)
class SimPersonality:
    """sim-vehicle as one firmware: its options and the mode names a link reports."""

    name: str
    args: tuple[str, ...]  # sim-vehicle options
    control_mode: str  # where our setpoints are flown
    hold_modes: tuple[str, ...]  # where hold() leaves it (as a link may report it)
    land_mode: str
    after_takeoff_mode: str  # where a finished take-off leaves it
    pilot_mode: tuple[int, str]  # (custom_mode, name) a stranger switches to: a manual mode
    rtl_mode: str = "AUTO.RTL"  # where return_to_launch leaves it


PX4_SIM = SimPersonality(
    "px4", (), "OFFBOARD", ("AUTO.LOITER",), "AUTO.LAND", "AUTO.LOITER", (3 << 16, "POSCTL")
)
ARDUPILOT_DEFAULTS = ("--autopilot", "ardupilot")  # ArduCopter's own parameters: refused
# its GCS failsafe lands it once the tracker's HEARTBEAT (system 1) stops: the links fly it.
# 30 s, not ArduCopter's 5: MAVSDK heartbeats once a wall second whatever the speed, which
# at 10x is once every 10 vehicle seconds (the pymavlink link scales its period)
ARDUPILOT_GCS_FAILSAFE = ("--param", "FS_GCS_ENABLE=5", "--param", "SYSID_MYGCS=1",
                          "--param", "FS_GCS_TIMEOUT=30")  # fmt: skip
ARDUPILOT_SIM = SimPersonality(
    "ardupilot", (*ARDUPILOT_DEFAULTS, *ARDUPILOT_GCS_FAILSAFE), "GUIDED",
    ("LOITER", "BRAKE", "LOITER|BRAKE"), "LAND", "GUIDED",
    (0, "STABILIZE"), "RTL",
)  # fmt: skip
PERSONALITIES = (PX4_SIM, ARDUPILOT_SIM)


def require_sim_vehicle() -> None:
    if importlib.util.find_spec("sim_vehicle.cli") is None:
        pytest.skip("sim_vehicle (engineer C's simulated autopilot) is not in the tree yet")


@contextlib.asynccontextmanager
async def sim_vehicle(
    speed: float = SPEED,
    *extra: str,
    counters: dict[str, int] | None = None,
    link: str = "udpin:127.0.0.1:0",
) -> AsyncIterator[int]:
    """Start ``python -m sim_vehicle --link LINK``; yield the port it bound (listening
    links; 0 for the others: ``udpout``, ``tcp``, serial).

    ``counters``, if given, is filled with the counters sim-vehicle prints on exit.
    """
    require_sim_vehicle()
    proc = await asyncio.create_subprocess_exec(
        sys.executable,
        "-m",
        "sim_vehicle",
        "--link",
        link,
        "--speed",
        str(speed),
        *extra,
        stdout=asyncio.subprocess.PIPE,
        stderr=asyncio.subprocess.PIPE,
    )
    try:
        assert proc.stdout is not None
        line = (await asyncio.wait_for(proc.stdout.readline(), 20.0)).decode()
        # "sim-vehicle: listening udpin:127.0.0.1:40123 sysid 1 speed 10x"
        words = line.split()
        if len(words) < 3 or words[1] not in ("listening", "sending", "connecting", "open"):
            _, err = await proc.communicate()
            raise RuntimeError(f"sim-vehicle did not start: {line!r} {err.decode()[-500:]}")
        yield int(words[2].rsplit(":", 1)[1]) if words[1] == "listening" else 0
    finally:
        if proc.returncode is None:
            proc.terminate()
            with contextlib.suppress(TimeoutError):
                _, err = await asyncio.wait_for(proc.communicate(), 10.0)
                if counters is not None and b"counters " in err:
                    counters.update(json.loads(err.rsplit(b"counters ", 1)[1]))
            if proc.returncode is None:
                proc.kill()
                await proc.wait()


async def fly_handshake_east_north(
    link: VehicleLink, speed: float = SPEED, sim: SimPersonality = PX4_SIM
) -> None:
    """The service's handshake over any VehicleLink against sim-vehicle, with the frame checks.

    connect -> arm -> takeoff(10 m) -> stream + control mode -> paper phi > 0 must
    accelerate east, paper theta > 0 north (through gcs_tracker.frames) -> hold -> land
    (disarmed). ``sim`` names the firmware sim-vehicle was started as.
    """
    await link.connect(timeout_s=10.0)
    await link.next_telemetry(5.0)
    await link.arm(timeout_s=5.0)
    await link.takeoff(10.0, timeout_s=30.0)
    snap = link.latest_telemetry()
    assert snap is not None and snap.armed and snap.height_m >= 9.5
    await link.start_attitude_control(0.0, 0.0, 0.5, timeout_s=5.0)
    assert link.latest_telemetry().mode == sim.control_mode  # type: ignore[union-attr]

    async def fly(phi: float, theta: float, sim_s: float) -> tuple[np.ndarray, np.ndarray]:
        """(ENU displacement, ENU velocity change) over sim_s of vehicle time with this
        paper attitude (vehicle time: a loaded host slows the simulation, not the test)."""
        roll, pitch, thrust01 = frames.paper_to_mavlink_attitude(phi, theta, 0.0)
        s0 = link.latest_telemetry()
        assert s0 is not None
        guard = asyncio.get_running_loop().time() + 20.0 * sim_s / speed + 10.0
        while (s := link.latest_telemetry()) is not None and s.t_s < s0.t_s + sim_s:
            assert asyncio.get_running_loop().time() < guard, "the vehicle's clock stopped"
            await link.send_attitude(roll, pitch, thrust01)
            await asyncio.sleep(0.01)
        s1 = link.latest_telemetry()
        assert s1 is not None and s1.mode == sim.control_mode
        d_pos = frames.ned_to_enu(s1.pos_ned_m) - frames.ned_to_enu(s0.pos_ned_m)
        d_vel = frames.ned_to_enu(s1.vel_ned_m_s) - frames.ned_to_enu(s0.vel_ned_m_s)
        return d_pos, d_vel

    d_pos, d_vel = await fly(0.1, 0.0, 3.0)  # paper phi: roll right
    assert d_pos[0] > 1.0 and d_vel[0] > 1.0, (d_pos, d_vel)  # east
    assert abs(d_vel[1]) < 0.2 * d_vel[0], (d_pos, d_vel)
    d_pos, d_vel = await fly(0.0, 0.1, 3.0)  # paper theta: MAVLink pitch nose-down
    assert d_vel[1] > 1.0 and d_pos[1] > 1.0, (d_pos, d_vel)  # north
    assert d_vel[0] < 0.3 * d_vel[1], (d_pos, d_vel)  # east speed only decays (drag)
    await link.hold(timeout_s=5.0)
    assert link.latest_telemetry().mode in sim.hold_modes  # type: ignore[union-attr]
    await link.land(timeout_s=5.0)
    async with asyncio.timeout(60.0 / speed + 5.0):
        while (s := await link.next_telemetry(5.0)).armed or s.height_m > 0.3:
            pass


VEHICLE_TAKEOFF_ALT_M = 12.0  # sim-vehicle's --takeoff-alt: its MIS_TAKEOFF_ALT at boot
LINK_TAKEOFF_ALT_M = 20.0  # what the link is asked for: neither the boot value nor 10 m


async def take_off_above_the_vehicle_default(
    link: VehicleLink, speed: float = SPEED, sim: SimPersonality = PX4_SIM
) -> None:
    """The link climbs to LINK_TAKEOFF_ALT_M on a vehicle booted with VEHICLE_TAKEOFF_ALT_M.

    Use with ``sim_vehicle(speed, "--takeoff-alt", str(VEHICLE_TAKEOFF_ALT_M))``. After the
    take-off the vehicle must report its post-take-off mode (PX4 AUTO.LOITER, ArduCopter
    GUIDED), stop climbing, and hold the link's altitude, not the boot value, for 3 s of
    vehicle time.
    """
    await link.connect(timeout_s=10.0)
    await link.next_telemetry(5.0)
    await link.arm(timeout_s=5.0)
    await link.takeoff(LINK_TAKEOFF_ALT_M, timeout_s=60.0 / speed + 5.0)
    async with asyncio.timeout(10.0 / speed + 5.0):
        while (snap := await link.next_telemetry(5.0)).mode != sim.after_takeoff_mode:
            pass
        # ArduCopter is in GUIDED all along: its climb is over once it stops climbing
        while abs(snap.vel_ned_m_s[2]) > 0.2:
            snap = await link.next_telemetry(5.0)
    t0_s, heights_m = snap.t_s, []
    while snap.t_s - t0_s < 3.0:
        snap = await link.next_telemetry(5.0)
        heights_m.append(snap.height_m)
    # the take-off ends 0.3 m short, overshoots < 0.4 m, settles within 0.14 m in 3 s
    assert all(abs(h - LINK_TAKEOFF_ALT_M) < 0.5 for h in heights_m), heights_m
    assert abs(heights_m[-1] - LINK_TAKEOFF_ALT_M) < 0.3, heights_m[-1]
