"""MAVSDK (the native ``mavsdk`` 4.x binding) flies sim_vehicle as it would a PX4 autopilot.

Connect over UDP loopback, read telemetry (position, health, mode), set the takeoff
altitude (parameter protocol), arm, take off, start offboard attitude control, fly east
with positive roll, stop offboard (Hold), land and watch the auto-disarm. Skipped with
the reason if the binding or its bundled library cannot be loaded here.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterator
from typing import Any

import pytest

try:
    from mavsdk import ComponentType, Configuration, ConnectionResult, Mavsdk
    from mavsdk.plugins.action import Action
    from mavsdk.plugins.offboard import Attitude, Offboard
    from mavsdk.plugins.telemetry import FlightMode, Telemetry
except Exception as exc:  # ImportError, or the bundled libcmavsdk.so failing to load
    pytest.skip(f"mavsdk binding unavailable: {exc!r}", allow_module_level=True)

from test_sim_vehicle_mavlink import running_vehicle

from sim_vehicle.geo import Home

pytestmark = pytest.mark.integration

SPEED = 5.0


def _until(cond: Callable[[], Any], wall_s: float, what: str) -> Any:
    deadline = time.monotonic() + wall_s
    while time.monotonic() < deadline:
        value = cond()
        if value:
            return value
        time.sleep(0.02)
    raise AssertionError(f"timed out waiting for {what}")


@pytest.fixture
def mavsdk_system() -> Iterator[tuple[Any, Any]]:
    # 3 s setpoint timeout: MAVSDK's 20 Hz setpoint thread may be descheduled on a busy host.
    with running_vehicle(speed=SPEED, offboard_loss_timeout_s=3.0) as ep:
        assert ep.local_address is not None
        sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
        try:
            result = sdk.add_any_connection(f"udpout://127.0.0.1:{ep.local_address[1]}")
            assert result == ConnectionResult.SUCCESS
            system = sdk.first_autopilot(10.0)
            assert system is not None, "MAVSDK found no autopilot"
            yield system, ep
        finally:
            sdk.destroy()


def test_mavsdk_telemetry_arm_takeoff_offboard_attitude_land(mavsdk_system) -> None:
    system, ep = mavsdk_system
    telemetry, action, offboard = Telemetry(system), Action(system), Offboard(system)

    health = _until(
        lambda: (h := telemetry.health()).is_armable and h.is_global_position_ok and h,
        5.0,
        "health",
    )
    assert health.is_home_position_ok and health.is_local_position_ok
    home = Home()
    pos = telemetry.position()
    assert pos.latitude_deg == pytest.approx(home.lat_deg, abs=1e-6)
    assert pos.longitude_deg == pytest.approx(home.lon_deg, abs=1e-6)
    assert pos.relative_altitude_m == pytest.approx(0.0, abs=0.05)
    assert telemetry.flight_mode() == FlightMode.HOLD and not telemetry.armed()

    action.set_takeoff_altitude(8.0)  # PARAM_SET MIS_TAKEOFF_ALT
    assert action.get_takeoff_altitude() == pytest.approx(8.0)
    action.arm()
    _until(telemetry.armed, 2.0, "armed")
    action.takeoff()
    _until(lambda: telemetry.position().relative_altitude_m > 7.6, 10.0, "takeoff altitude")
    _until(lambda: telemetry.flight_mode() == FlightMode.HOLD, 3.0, "Hold after takeoff")
    assert telemetry.in_air()
    settle_from_s = ep.ap.t_s  # the climb overshoots a little; Hold settles on 8 m in 4 s
    _until(lambda: ep.ap.t_s >= settle_from_s + 4.0, 60.0, "4 simulated s")
    # MIS_TAKEOFF_ALT as set (8 m), not the vehicle's boot value (10 m)
    assert telemetry.position().relative_altitude_m == pytest.approx(8.0, abs=0.2)

    roll_deg = 10.0
    thrust = 0.5 / math.cos(math.radians(roll_deg))
    offboard.set_attitude(Attitude(roll_deg, 0.0, 0.0, thrust))  # MAVSDK streams it at 20 Hz
    east0 = float(ep.ap.state.pos_ned_m[0, 1])
    offboard.start()
    assert offboard.is_active()
    _until(lambda: telemetry.flight_mode() == FlightMode.OFFBOARD, 2.0, "OFFBOARD")
    _until(lambda: telemetry.velocity_ned().east_m_s > 1.0, 5.0, "eastward speed")
    att = telemetry.attitude_euler()
    assert att.roll_deg == pytest.approx(roll_deg, abs=0.5)
    assert abs(telemetry.velocity_ned().north_m_s) < 0.05
    _until(lambda: ep.ap.state.pos_ned_m[0, 1] > east0 + 1.0, 5.0, "moving east")
    assert abs(float(ep.ap.state.pos_ned_m[0, 0])) < 0.05
    offboard.stop()
    _until(lambda: telemetry.flight_mode() == FlightMode.HOLD, 2.0, "Hold after offboard stop")

    action.land()
    _until(lambda: not telemetry.armed(), 20.0, "auto-disarm after landing")
    assert telemetry.position().relative_altitude_m == pytest.approx(0.0, abs=0.05)
    assert ep.ap.counters.get("failsafe_setpoint_loss", 0) == 0
    assert "rx_handler_errors" not in ep.counters
