"""What both simulated autopilots share: the truth model, the clock, the setpoint store.

:class:`VehicleCore` owns the simulated hexcopter (:mod:`dynamics`, one vehicle), the
wind, the battery, the simulated clock and the announcements; :meth:`VehicleCore.tick`
advances them by ``params.physics_dt_s``, asking the personality (:class:`autopilot.
Autopilot`, PX4; :class:`arducopter.ArduCopter`) for its failsafes, its attitude command
and its landing logic. The attitude setpoint a ground station streams is stored here
(:meth:`VehicleCore._store_setpoint`) and flown by :meth:`VehicleCore._offboard_command`
(body rates integrated, thrust clamped) when the personality's mode obeys it.
"""

from __future__ import annotations

import math

import numpy as np

from sim_vehicle import dynamics
from sim_vehicle.attitude_math import body_rates_to_euler_rates, wrap_pi
from sim_vehicle.autopilot_types import (
    SEVERITY_INFO,
    SEVERITY_WARNING,
    AttitudeSetpoint,
    AutopilotParams,
    CommandResult,
    Outcome,
    StatusEvent,
)
from sim_vehicle.battery import Battery
from sim_vehicle.dynamics import HexState
from sim_vehicle.position_controller import AttitudeThrust
from sim_vehicle.wind import WindParams, WindState, advance_wind, initial_wind, wind_ned_m_s


class VehicleCore:
    """The shared part of a simulated autopilot (see module doc); not flown by itself.

    Parameters
    ----------
    params : AutopilotParams
    rng : numpy.random.Generator
        The only source of randomness (wind gusts).
    """

    def __init__(self, params: AutopilotParams, rng: np.random.Generator) -> None:
        self.params = params
        self._rng = rng
        self._t_s = 0.0
        self._ticks = 0
        hover = dynamics.hover_state(1, 0.0, params.hex)
        self._state: HexState = HexState(
            hover.pos_ned_m,
            hover.vel_ned_m_s,
            hover.roll_rad,
            hover.pitch_rad,
            hover.yaw_rad,
            np.zeros(1),  # motors off at boot
        )
        self._wind: WindState = initial_wind(1, params.wind, rng)
        self._armed = False
        self._hold_ned_m = (0.0, 0.0, 0.0)
        self._sp_cmd: AttitudeThrust | None = None
        self._sp_rates: tuple[float, float, float] | None = None
        self._last_sp_t_s = -math.inf
        self._has_flown = False
        self._landed_for_s = 0.0
        self._armed_on_ground_s = 0.0
        self._euler_rates = (0.0, 0.0, 0.0)
        self._events: list[StatusEvent] = []
        self.counters: dict[str, int] = {}
        self.battery = Battery(params.battery)
        self._charge_state = self.battery.charge_state

    # ------------------------------------------------------------------ state
    @property
    def t_s(self) -> float:
        """Simulated time since boot."""
        return self._t_s

    @property
    def state(self) -> HexState:
        """Truth state (batch of one)."""
        return self._state

    @property
    def armed(self) -> bool:
        return self._armed

    @property
    def euler_rates_rad_s(self) -> tuple[float, float, float]:
        """Roll, pitch, yaw rates over the last tick."""
        return self._euler_rates

    @property
    def hold_target_ned_m(self) -> tuple[float, float, float]:
        """Where the internal position controller holds (LOITER / POSCTL / LAND / TAKEOFF)."""
        return self._hold_ned_m

    @property
    def alt_m(self) -> float:
        """Altitude above the ground (home), m."""
        return float(-self._state.pos_ned_m[0, 2])

    def landed(self) -> bool:
        """On the ground and (nearly) at rest."""
        speed = float(np.linalg.norm(self._state.vel_ned_m_s[0]))
        return self.alt_m <= 0.02 and speed < 0.3

    def setpoint_stream_alive(self) -> bool:
        """An attitude setpoint arrived within ``offboard_loss_timeout_s``."""
        return self._t_s - self._last_sp_t_s <= self.params.offboard_loss_timeout_s

    def drain_events(self) -> list[StatusEvent]:
        """Announcements since the last call (oldest first)."""
        events, self._events = self._events, []
        return events

    def _count(self, key: str) -> None:
        self.counters[key] = self.counters.get(key, 0) + 1

    def _announce(self, severity: int, text: str) -> None:
        self._events.append(StatusEvent(self._t_s, severity, text))

    def _deny(self, result: CommandResult, reason: str) -> Outcome:
        self._count(f"command_{result.name.lower()}")
        self._announce(SEVERITY_WARNING, reason)
        return Outcome(result, reason)

    def _pos(self) -> tuple[float, float, float]:
        p = self._state.pos_ned_m[0]
        return float(p[0]), float(p[1]), float(p[2])

    def _disarm(self, text: str) -> None:
        self._armed = False
        self._announce(SEVERITY_INFO, text)

    # ------------------------------------------------------------- setpoints
    def _store_setpoint(self, sp: AttitudeSetpoint) -> bool:
        """Validate and keep an attitude setpoint (False: invalid, counted, not kept).

        Thrust None keeps the previous thrust; a rate-only setpoint keeps the previous
        attitude (the vehicle's own before the first setpoint) and integrates its rates.
        """
        values = [v for v in (sp.roll_rad, sp.pitch_rad, sp.yaw_rad, sp.thrust01) if v is not None]
        if sp.body_rates_rad_s is not None:
            values.extend(sp.body_rates_rad_s)
        attitude_given = (
            sp.roll_rad is not None and sp.pitch_rad is not None and sp.yaw_rad is not None
        )
        if (
            not all(math.isfinite(v) for v in values)
            or (not attitude_given and sp.body_rates_rad_s is None)
            or (sp.thrust01 is not None and not -1e-6 <= sp.thrust01 <= 1.0 + 1e-6)
        ):
            self._count("setpoint_rejected_invalid")
            return False
        self._last_sp_t_s = self._t_s
        prev = self._sp_cmd
        if prev is None:
            s = self._state
            prev = AttitudeThrust(
                float(s.roll_rad[0]),
                float(s.pitch_rad[0]),
                float(s.yaw_rad[0]),
                self.params.hex.hover_thrust01,
            )
        thrust = prev.thrust01 if sp.thrust01 is None else sp.thrust01
        if sp.roll_rad is not None and sp.pitch_rad is not None and sp.yaw_rad is not None:
            self._sp_cmd = AttitudeThrust(sp.roll_rad, sp.pitch_rad, sp.yaw_rad, thrust)
            self._sp_rates = None
        else:
            self._sp_cmd = AttitudeThrust(prev.roll_rad, prev.pitch_rad, prev.yaw_rad, thrust)
            self._sp_rates = sp.body_rates_rad_s
        return True

    def _offboard_command(self, dt: float) -> AttitudeThrust:
        """The stored setpoint as flown: body rates integrated (tilt-limited), thrust clamped."""
        p = self.params
        cmd = self._sp_cmd
        if cmd is None:  # cannot happen: entry requires a stream; be safe anyway
            return AttitudeThrust(0.0, 0.0, float(self._state.yaw_rad[0]), p.hex.hover_thrust01)
        if self._sp_rates is not None:
            rd, pd, yd = body_rates_to_euler_rates(cmd.roll_rad, cmd.pitch_rad, *self._sp_rates)
            lim = p.hex.tilt_max_rad
            cmd = AttitudeThrust(
                min(max(cmd.roll_rad + rd * dt, -lim), lim),
                min(max(cmd.pitch_rad + pd * dt, -lim), lim),
                wrap_pi(cmd.yaw_rad + yd * dt),
                cmd.thrust01,
            )
            self._sp_cmd = cmd
        return AttitudeThrust(
            cmd.roll_rad,
            cmd.pitch_rad,
            cmd.yaw_rad,
            min(max(cmd.thrust01, p.idle_thrust01), p.hex.thrust01_max),
        )

    # ------------------------------------------------------------------- tick
    def tick(self) -> None:
        """Advance the simulation by ``params.physics_dt_s``."""
        p = self.params
        dt = p.physics_dt_s
        self._ticks += 1
        self._t_s = self._ticks * dt  # no drift from summing dt
        self._check_failsafe()
        cmd = self._command(dt)
        wind = None
        if p.wind != WindParams():
            self._wind = advance_wind(self._wind, dt, p.wind, self._rng)
            wind = wind_ned_m_s(self._wind, p.wind)
        before = self._state
        self._state = dynamics.step(
            before,
            cmd.roll_rad,
            cmd.pitch_rad,
            cmd.thrust01,
            dt,
            p.hex,
            wind,
            yaw_cmd_rad=cmd.yaw_rad,
        )
        self._euler_rates = (
            float(self._state.roll_rad[0] - before.roll_rad[0]) / dt,
            float(self._state.pitch_rad[0] - before.pitch_rad[0]) / dt,
            wrap_pi(float(self._state.yaw_rad[0] - before.yaw_rad[0])) / dt,
        )
        self._update_landing(dt)
        self.battery.advance(dt, float(self._state.thrust01[0]), p.hex.hover_thrust01, self._armed)
        self._check_battery()

    # ------------------------------------------------- the personality's part
    def _check_failsafe(self) -> None:
        """Before the command of a tick: the personality's failsafes."""
        raise NotImplementedError

    def _command(self, dt: float) -> AttitudeThrust:
        """The attitude and thrust the personality's mode flies this tick."""
        raise NotImplementedError

    def _update_landing(self, dt: float) -> None:
        """After the physics step: touchdown and auto-disarm."""
        raise NotImplementedError

    def _check_battery(self) -> None:
        """After the battery drained: the low-battery failsafe."""
        raise NotImplementedError
