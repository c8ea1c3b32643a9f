"""The simulated autopilot: PX4-like modes, arming, failsafes, over the truth model.

Pure logic, no I/O: time enters only through :meth:`Autopilot.tick`, which advances the
simulated clock by ``params.physics_dt_s``. The MAVLink endpoint turns packets into the
``command_*`` / :meth:`Autopilot.attitude_target` calls and reads the state back.

PX4 conventions followed (and where this departs from PX4):

* Arming is allowed in MANUAL, POSCTL, AUTO.LOITER, AUTO.TAKEOFF and, with a live
  setpoint stream, OFFBOARD; refused in AUTO.LAND. Disarming in the air needs the
  force magic (param2 = 21196), as PX4's ``MAV_CMD_COMPONENT_ARM_DISARM``.
* Auto-disarm: 2 s after touching down from a flight (``COM_DISARM_LAND``) and 10 s
  after arming without taking off (``COM_DISARM_PRFLT``). After a touchdown disarm the
  mode becomes AUTO.LOITER (PX4 returns to the user's mode; there is no user here).
* OFFBOARD can only be entered while attitude setpoints are streaming (last one younger
  than ``offboard_loss_timeout_s``, PX4's ``COM_OF_LOSS_T``). Setpoints are recorded in any
  mode (that is what makes the stream "present"), but only steer the vehicle when armed
  and in OFFBOARD.
* Setpoint loss in OFFBOARD (armed): after ``offboard_loss_timeout_s`` the vehicle levels
  and holds position (AUTO.LOITER); if no other mode is commanded within
  ``failsafe_land_after_s`` it lands (AUTO.LAND). PX4's ``COM_OBL_RC_ACT`` would pick one
  action; the hold-then-land sequence is this simulator's documented choice.
* NAV_TAKEOFF while disarmed is TEMPORARILY_REJECTED (arm first, then retry).
* No RC exists: MANUAL flies level at hover thrust, POSCTL holds position.
* AUTO.RTL (NAV_RETURN_TO_LAUNCH, or the mode) flies PX4's return
  (:mod:`return_to_launch`); DO_REPOSITION holds at a new point (AUTO.LOITER), in the air.
* The battery (:mod:`battery`) drains with the thrust; PX4's low-battery failsafe
  (``COM_LOW_BAT_ACT`` 3) returns at the critical share and lands at the emergency one,
  whatever the mode, OFFBOARD included.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field

import numpy as np

from sim_vehicle import dynamics
from sim_vehicle import return_to_launch as rtl
from sim_vehicle.attitude_math import body_rates_to_euler_rates, wrap_pi
from sim_vehicle.battery import Battery, BatteryAction, BatteryParams, failsafe_action
from sim_vehicle.dynamics import HexParams, HexState
from sim_vehicle.errors import ParamError
from sim_vehicle.position_controller import (
    AttitudeThrust,
    PositionControlParams,
    attitude_for_velocity,
    velocity_setpoint,
)
from sim_vehicle.px4_modes import FlightMode
from sim_vehicle.wind import WindParams, WindState, advance_wind, initial_wind, wind_ned_m_s


class CommandResult(enum.IntEnum):
    """Outcome of a command; values are MAVLink's MAV_RESULT."""

    ACCEPTED = 0
    TEMPORARILY_REJECTED = 1
    DENIED = 2
    UNSUPPORTED = 3
    FAILED = 4


class LandedState(enum.IntEnum):
    """MAV_LANDED_STATE values reported in EXTENDED_SYS_STATE."""

    ON_GROUND = 1
    IN_AIR = 2
    TAKEOFF = 3
    LANDING = 4


class SetpointOutcome(enum.Enum):
    """What happened to an attitude setpoint."""

    APPLIED = "applied"  # armed and in OFFBOARD: it steers the vehicle
    STORED = "stored"  # armed, not in OFFBOARD: keeps the stream alive only
    IGNORED_DISARMED = "ignored_disarmed"  # disarmed: does not steer anything
    REJECTED_INVALID = "rejected_invalid"  # non-finite or out-of-range values


@dataclass(frozen=True)
class Outcome:
    """Result of a command and, unless accepted, the reason (sent as STATUSTEXT)."""

    result: CommandResult
    reason: str = ""


@dataclass(frozen=True)
class StatusEvent:
    """Something the autopilot announces (STATUSTEXT); severity is MAV_SEVERITY."""

    t_s: float
    severity: int
    text: str


SEVERITY_WARNING = 4
SEVERITY_NOTICE = 5
SEVERITY_INFO = 6


@dataclass(frozen=True)
class AttitudeSetpoint:
    """An offboard attitude setpoint, already decoded from SET_ATTITUDE_TARGET.

    ``roll_rad``/``pitch_rad``/``yaw_rad`` are None when the attitude is ignored (rate-only
    type mask); then ``body_rates_rad_s`` (p, q, r) must be given and is integrated into
    the commanded attitude. ``thrust01`` None keeps the previous thrust (throttle ignored).
    """

    roll_rad: float | None
    pitch_rad: float | None
    yaw_rad: float | None
    thrust01: float | None
    body_rates_rad_s: tuple[float, float, float] | None = None


@dataclass(frozen=True)
class AutopilotParams:
    """Autopilot behaviour; every duration is in simulated seconds."""

    physics_dt_s: float = 0.02  # 50 Hz physics and attitude loop
    takeoff_alt_m: float = 10.0  # MIS_TAKEOFF_ALT (PX4's default is 2.5 m)
    offboard_loss_timeout_s: float = 1.0  # COM_OF_LOSS_T
    failsafe_land_after_s: float = 10.0  # hold this long after setpoint loss, then land
    land_speed_m_s: float = 1.0  # MPC_LAND_SPEED-like final descent speed
    takeoff_done_margin_m: float = 0.3
    idle_thrust01: float = 0.1  # armed minimum (T = -0.8 of Table 3.1)
    landed_disarm_s: float = 2.0  # COM_DISARM_LAND
    preflight_disarm_s: float = 10.0  # COM_DISARM_PRFLT; <= 0 disables
    hex: HexParams = field(default_factory=lambda: HexParams(thrust01_min=0.0))
    control: PositionControlParams = field(default_factory=PositionControlParams)
    wind: WindParams = field(default_factory=WindParams)
    battery: BatteryParams = field(default_factory=BatteryParams)
    rtl: rtl.RtlParams = field(default_factory=rtl.RtlParams)

    def __post_init__(self) -> None:
        for name in (
            "physics_dt_s",
            "takeoff_alt_m",
            "offboard_loss_timeout_s",
            "failsafe_land_after_s",
            "land_speed_m_s",
            "takeoff_done_margin_m",
            "landed_disarm_s",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ParamError(f"AutopilotParams.{name} must be finite and > 0, got {value!r}")
        if not 0.0 <= self.idle_thrust01 < self.hex.hover_thrust01:
            raise ParamError("AutopilotParams.idle_thrust01 must be in [0, hover thrust)")


_ARMABLE = (
    FlightMode.MANUAL,
    FlightMode.POSCTL,
    FlightMode.AUTO_LOITER,
    FlightMode.AUTO_TAKEOFF,
    FlightMode.OFFBOARD,
)


class Autopilot:
    """One simulated vehicle: mode logic, internal position control, truth dynamics.

    Parameters
    ----------
    params : AutopilotParams
    rng : numpy.random.Generator
        The only source of randomness (wind gusts).
    mode : FlightMode
        Mode at boot (AUTO.LOITER, i.e. "Hold", by default).
    """

    def __init__(
        self,
        params: AutopilotParams,
        rng: np.random.Generator,
        mode: FlightMode = FlightMode.AUTO_LOITER,
    ) -> None:
        self.params = params
        self._rng = rng
        self._t_s = 0.0
        self._ticks = 0
        self._state: HexState = dynamics.hover_state(1, 0.0, params.hex)
        self._state = HexState(
            self._state.pos_ned_m,
            self._state.vel_ned_m_s,
            self._state.roll_rad,
            self._state.pitch_rad,
            self._state.yaw_rad,
            np.zeros(1),  # motors off at boot
        )
        self._wind: WindState = initial_wind(1, params.wind, rng)
        self._armed = False
        self._mode = mode
        self._hold_ned_m = (0.0, 0.0, 0.0)
        self._mis_takeoff_alt_m = params.takeoff_alt_m  # parameter MIS_TAKEOFF_ALT
        self._takeoff_alt_m = params.takeoff_alt_m  # target of the current take-off
        self._sp_cmd: AttitudeThrust | None = None
        self._sp_rates: tuple[float, float, float] | None = None
        self._last_sp_t_s = -math.inf
        self._failsafe_since_s: float | None = None
        self._has_flown = False
        self._landed_for_s = 0.0
        self._armed_on_ground_s = 0.0
        self._euler_rates = (0.0, 0.0, 0.0)
        self._events: list[StatusEvent] = []
        self.counters: dict[str, int] = {}
        self.battery = Battery(params.battery)
        self._charge_state = self.battery.charge_state
        self._rtl: rtl.RtlStep | None = None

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
    def mode(self) -> FlightMode:
        return self._mode

    @property
    def euler_rates_rad_s(self) -> tuple[float, float, float]:
        """Roll, pitch, yaw rates over the last tick."""
        return self._euler_rates

    @property
    def hold_target_ned_m(self) -> tuple[float, float, float]:
        """Where the internal position controller holds (LOITER / POSCTL / LAND / TAKEOFF)."""
        return self._hold_ned_m

    @property
    def failsafe_active(self) -> bool:
        return self._failsafe_since_s is not None

    @property
    def alt_m(self) -> float:
        """Altitude above the ground (home), m."""
        return float(-self._state.pos_ned_m[0, 2])

    def landed(self) -> bool:
        """On the ground and (nearly) at rest."""
        speed = float(np.linalg.norm(self._state.vel_ned_m_s[0]))
        return self.alt_m <= 0.02 and speed < 0.3

    @property
    def landed_state(self) -> LandedState:
        if self.landed():
            return LandedState.ON_GROUND
        if self._armed and self._mode is FlightMode.AUTO_TAKEOFF:
            return LandedState.TAKEOFF
        if self._armed and self._mode is FlightMode.AUTO_LAND:
            return LandedState.LANDING
        return LandedState.IN_AIR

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

    def _enter(self, mode: FlightMode) -> None:
        if mode is not self._mode:
            self._announce(SEVERITY_INFO, f"Mode {self._mode.label} -> {mode.label}")
        self._mode = mode
        self._failsafe_since_s = None
        n, e, d = self._pos()
        if mode in (FlightMode.AUTO_LOITER, FlightMode.POSCTL, FlightMode.AUTO_LAND):
            self._hold_ned_m = (n, e, d)
        elif mode is FlightMode.AUTO_TAKEOFF:
            self._hold_ned_m = (n, e, -self._takeoff_alt_m)
        self._rtl = rtl.start((n, e, d), self.params.rtl) if mode is FlightMode.AUTO_RTL else None

    # --------------------------------------------------------------- commands
    def command_arm(self, arm: bool, force: bool = False) -> Outcome:
        """MAV_CMD_COMPONENT_ARM_DISARM."""
        if arm:
            if self._armed:
                return Outcome(CommandResult.ACCEPTED)
            if self._mode not in _ARMABLE:
                return self._deny(
                    CommandResult.DENIED, f"Arming denied: not armable in {self._mode.label}"
                )
            if self._mode is FlightMode.OFFBOARD and not self.setpoint_stream_alive():
                return self._deny(CommandResult.DENIED, "Arming denied: no offboard setpoints")
            if not self.landed() and not force:
                return self._deny(CommandResult.DENIED, "Arming denied: not landed")
            self._armed = True
            self._armed_on_ground_s = 0.0
            self._landed_for_s = 0.0
            self._has_flown = not self.landed()
            if self._mode is FlightMode.AUTO_TAKEOFF:
                self._enter(FlightMode.AUTO_TAKEOFF)
            self._announce(SEVERITY_INFO, "Armed")
            return Outcome(CommandResult.ACCEPTED)
        if not self._armed:
            return Outcome(CommandResult.ACCEPTED)
        if not self.landed() and not force:
            return self._deny(CommandResult.DENIED, "Disarming denied: not landed")
        self._disarm("Disarmed" + (" (forced in the air)" if not self.landed() else ""))
        return Outcome(CommandResult.ACCEPTED)

    def _disarm(self, text: str) -> None:
        self._armed = False
        self._failsafe_since_s = None
        self._announce(SEVERITY_INFO, text)

    def command_set_mode(self, mode: FlightMode) -> Outcome:
        """MAV_CMD_DO_SET_MODE / SET_MODE with a mode the simulator flies."""
        if mode is FlightMode.OFFBOARD and not self.setpoint_stream_alive():
            return self._deny(
                CommandResult.TEMPORARILY_REJECTED,
                "Switching to OFFBOARD denied: no attitude setpoints streaming",
            )
        if mode is FlightMode.AUTO_LAND and not self._armed and self.landed():
            return self._deny(CommandResult.DENIED, "Land denied: already landed and disarmed")
        if mode is FlightMode.AUTO_RTL:
            return self.command_return()
        self._enter(mode)
        return Outcome(CommandResult.ACCEPTED)

    def command_takeoff(self, alt_rel_m: float | None = None) -> Outcome:
        """MAV_CMD_NAV_TAKEOFF; ``alt_rel_m`` above home, None (NaN param7) for MIS_TAKEOFF_ALT.

        As PX4: the parameter's current value (as PARAM_SET left it, else the boot value
        ``params.takeoff_alt_m``); an explicit altitude does not change the parameter.
        """
        if alt_rel_m is not None and not (math.isfinite(alt_rel_m) and 1.0 <= alt_rel_m <= 1000.0):
            return self._deny(
                CommandResult.DENIED, f"Takeoff denied: altitude {alt_rel_m!r} m not in [1, 1000]"
            )
        if not self._armed:
            return self._deny(CommandResult.TEMPORARILY_REJECTED, "Takeoff denied: arm first")
        self._takeoff_alt_m = self._mis_takeoff_alt_m if alt_rel_m is None else alt_rel_m
        self._mode = FlightMode.AUTO_LOITER  # so that _enter announces the switch
        self._enter(FlightMode.AUTO_TAKEOFF)
        return Outcome(CommandResult.ACCEPTED)

    def command_land(self) -> Outcome:
        """MAV_CMD_NAV_LAND at the current position."""
        if not self._armed:
            return self._deny(CommandResult.DENIED, "Land denied: not armed")
        self._enter(FlightMode.AUTO_LAND)
        return Outcome(CommandResult.ACCEPTED)

    def command_return(self) -> Outcome:
        """MAV_CMD_NAV_RETURN_TO_LAUNCH (or the mode AUTO.RTL): in the air only."""
        if not self._armed or self.landed():
            return self._deny(CommandResult.DENIED, "Return denied: not flying")
        self._enter(FlightMode.AUTO_RTL)
        return Outcome(CommandResult.ACCEPTED)

    def command_reposition(self, target_ned_m: tuple[float, float, float]) -> Outcome:
        """MAV_CMD_DO_REPOSITION: hold (AUTO.LOITER) at ``target_ned_m``, in the air only."""
        if not all(math.isfinite(v) for v in target_ned_m) or -target_ned_m[2] < 1.0:
            return self._deny(
                CommandResult.DENIED, f"Reposition denied: bad target {target_ned_m!r}"
            )
        if not self._armed or self.landed():
            return self._deny(CommandResult.TEMPORARILY_REJECTED, "Reposition denied: not flying")
        self._enter(FlightMode.AUTO_LOITER)
        self._hold_ned_m = target_ned_m
        return Outcome(CommandResult.ACCEPTED)

    def set_takeoff_altitude(self, alt_rel_m: float) -> bool:
        """Parameter MIS_TAKEOFF_ALT; False (unchanged) if outside [1, 1000] m.

        Used by the next NAV_TAKEOFF without an altitude; a take-off under way keeps its
        target (PX4 reads the parameter when the take-off starts).
        """
        if not (math.isfinite(alt_rel_m) and 1.0 <= alt_rel_m <= 1000.0):
            return False
        self._mis_takeoff_alt_m = alt_rel_m
        return True

    @property
    def takeoff_alt_m(self) -> float:
        """Parameter MIS_TAKEOFF_ALT, m above home."""
        return self._mis_takeoff_alt_m

    @property
    def takeoff_target_alt_m(self) -> float:
        """Altitude of the current (or last) take-off, m above home."""
        return self._takeoff_alt_m

    def attitude_target(self, sp: AttitudeSetpoint) -> SetpointOutcome:
        """An offboard attitude setpoint (SET_ATTITUDE_TARGET)."""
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
            return SetpointOutcome.REJECTED_INVALID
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
        if not self._armed:
            self._count("setpoint_ignored_disarmed")
            return SetpointOutcome.IGNORED_DISARMED
        if self._mode is not FlightMode.OFFBOARD:
            self._count("setpoint_stored_not_offboard")
            return SetpointOutcome.STORED
        self._count("setpoint_applied")
        return SetpointOutcome.APPLIED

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

    def _check_battery(self) -> None:
        state = self.battery.charge_state
        action = failsafe_action(state, self._charge_state, self._armed and not self.landed())
        self._charge_state = state
        share = f"{100.0 * self.battery.remaining_share:.0f} %"
        if action is BatteryAction.WARN:
            self._announce(SEVERITY_WARNING, f"Low battery: {share} remaining")
        elif action is BatteryAction.RETURN and self._mode not in (
            FlightMode.AUTO_RTL,
            FlightMode.AUTO_LAND,
        ):
            self._count("failsafe_battery_return")
            self._announce(SEVERITY_WARNING, f"Failsafe: battery critical ({share}), returning")
            self._enter(FlightMode.AUTO_RTL)
        elif action is BatteryAction.LAND and self._mode is not FlightMode.AUTO_LAND:
            self._count("failsafe_battery_land")
            self._announce(SEVERITY_WARNING, f"Failsafe: battery emergency ({share}), landing")
            self._enter(FlightMode.AUTO_LAND)

    def _check_failsafe(self) -> None:
        p = self.params
        if self._armed and self._mode is FlightMode.OFFBOARD and not self.setpoint_stream_alive():
            self._enter(FlightMode.AUTO_LOITER)
            self._failsafe_since_s = self._t_s
            self._count("failsafe_setpoint_loss")
            self._announce(
                SEVERITY_WARNING,
                f"Failsafe: no offboard setpoint for {p.offboard_loss_timeout_s:g} s, "
                "holding position",
            )
        elif (
            self._failsafe_since_s is not None
            and self._mode is FlightMode.AUTO_LOITER
            and self._t_s - self._failsafe_since_s >= p.failsafe_land_after_s
        ):
            self._enter(FlightMode.AUTO_LAND)
            self._count("failsafe_land")
            self._announce(
                SEVERITY_WARNING, f"Failsafe: landing after {p.failsafe_land_after_s:g} s of hold"
            )
            self._failsafe_since_s = None

    def _command(self, dt: float) -> AttitudeThrust:
        p = self.params
        s = self._state
        yaw = float(s.yaw_rad[0])
        if not self._armed:
            return AttitudeThrust(0.0, 0.0, yaw, 0.0)
        mode = self._mode
        if mode is FlightMode.OFFBOARD:
            return self._offboard_command(dt)
        if self.landed() and mode is not FlightMode.AUTO_TAKEOFF:
            return AttitudeThrust(0.0, 0.0, yaw, p.idle_thrust01)
        if mode is FlightMode.MANUAL:
            return AttitudeThrust(0.0, 0.0, yaw, p.hex.hover_thrust01)
        pos = self._pos()
        v = s.vel_ned_m_s[0]
        vel = (float(v[0]), float(v[1]), float(v[2]))
        if (
            mode is FlightMode.AUTO_TAKEOFF
            and -pos[2] >= self._takeoff_alt_m - p.takeoff_done_margin_m
        ):
            self._enter(FlightMode.AUTO_LOITER)
            self._hold_ned_m = (pos[0], pos[1], -self._takeoff_alt_m)
            self._announce(SEVERITY_INFO, f"Takeoff complete at {self._takeoff_alt_m:g} m")
        if self._rtl is not None:
            self._rtl = rtl.advance(self._rtl, pos, p.rtl)
            self._hold_ned_m = self._rtl.target_ned_m
        vn, ve, vd = velocity_setpoint(pos, self._hold_ned_m, p.control)
        landing = self._rtl is not None and self._rtl.phase is rtl.RtlPhase.LAND
        if self._mode is FlightMode.AUTO_LAND or landing:
            vd = p.land_speed_m_s if self.alt_m < 5.0 else p.control.max_descent_m_s
        cmd = attitude_for_velocity(vel, (vn, ve, vd), yaw, p.hex, p.control)
        return AttitudeThrust(
            cmd.roll_rad, cmd.pitch_rad, cmd.yaw_rad, max(cmd.thrust01, p.idle_thrust01)
        )

    def _offboard_command(self, dt: float) -> AttitudeThrust:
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

    def _update_landing(self, dt: float) -> None:
        p = self.params
        if not self._armed:
            return
        if self.alt_m > 0.5:
            self._has_flown = True
        if not self.landed():
            self._landed_for_s = 0.0
            self._armed_on_ground_s = 0.0
            return
        if self._has_flown:
            self._landed_for_s += dt
            if self._landed_for_s >= p.landed_disarm_s:
                self._disarm(f"Landing detected, disarmed after {p.landed_disarm_s:g} s")
                self._count("auto_disarm_landed")
                self._after_touchdown_disarm()
                self._has_flown = False
        elif p.preflight_disarm_s > 0.0 and not self._taking_off():
            self._armed_on_ground_s += dt
            if self._armed_on_ground_s >= p.preflight_disarm_s:
                self._disarm(
                    f"Auto-disarmed: no takeoff within {p.preflight_disarm_s:g} s of arming"
                )
                self._count("auto_disarm_preflight")

    def _after_touchdown_disarm(self) -> None:
        """The mode after the touchdown disarm (PX4 returns to the user's mode: LOITER)."""
        self._mode = FlightMode.AUTO_LOITER

    def _taking_off(self) -> bool:
        """A take-off is under way (the pre-flight auto-disarm waits for it)."""
        return self._mode is FlightMode.AUTO_TAKEOFF

    def heartbeat_mode(self) -> tuple[int, int]:
        """HEARTBEAT (base_mode, custom_mode) as this autopilot encodes its mode."""
        return self._mode.base_mode(self._armed), self._mode.custom_mode
