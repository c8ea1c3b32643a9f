"""The simulated autopilot: PX4-like modes, arming, failsafes, over the truth model.

Pure logic, no I/O: time enters only through :meth:`Autopilot.tick`, which advances the
simulated clock by ``params.physics_dt_s``. The truth model, the clock, the setpoint store
and the tick loop are :class:`vehicle_core.VehicleCore`'s (shared with ArduCopter); the
value types are in :mod:`autopilot_types` (importable from here as well). The MAVLink
endpoint turns packets into the ``command_*`` / :meth:`Autopilot.attitude_target` calls
and reads the state back.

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

import math

import numpy as np

from sim_vehicle import return_to_launch as rtl
from sim_vehicle.autopilot_types import (
    SEVERITY_INFO,
    SEVERITY_NOTICE,
    SEVERITY_WARNING,
    AttitudeSetpoint,
    AutopilotParams,
    CommandResult,
    LandedState,
    Outcome,
    SetpointOutcome,
    StatusEvent,
)
from sim_vehicle.battery import BatteryAction, failsafe_action
from sim_vehicle.position_controller import (
    AttitudeThrust,
    attitude_for_velocity,
    velocity_setpoint,
)
from sim_vehicle.px4_modes import FlightMode
from sim_vehicle.vehicle_core import VehicleCore

__all__ = [  # the value types live in autopilot_types; importers find them here too
    "SEVERITY_INFO",
    "SEVERITY_NOTICE",
    "SEVERITY_WARNING",
    "AttitudeSetpoint",
    "Autopilot",
    "AutopilotParams",
    "CommandResult",
    "LandedState",
    "Outcome",
    "SetpointOutcome",
    "StatusEvent",
]

_ARMABLE = (
    FlightMode.MANUAL,
    FlightMode.POSCTL,
    FlightMode.AUTO_LOITER,
    FlightMode.AUTO_TAKEOFF,
    FlightMode.OFFBOARD,
)


class Autopilot(VehicleCore):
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
        super().__init__(params, rng)
        self._mode = mode
        self._mis_takeoff_alt_m = params.takeoff_alt_m  # parameter MIS_TAKEOFF_ALT
        self._takeoff_alt_m = params.takeoff_alt_m  # target of the current take-off
        self._failsafe_since_s: float | None = None
        self._rtl: rtl.RtlStep | None = None

    # ------------------------------------------------------------------ state
    @property
    def mode(self) -> FlightMode:
        return self._mode

    @property
    def failsafe_active(self) -> bool:
        return self._failsafe_since_s is not None

    @property
    def landed_state(self) -> LandedState:
        if self.landed():
            return LandedState.ON_GROUND
        if self._armed and self._mode is FlightMode.AUTO_TAKEOFF:
            return LandedState.TAKEOFF
        if self._armed and self._mode is FlightMode.AUTO_LAND:
            return LandedState.LANDING
        return LandedState.IN_AIR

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
        super()._disarm(text)
        self._failsafe_since_s = None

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
        """An offboard attitude setpoint (SET_ATTITUDE_TARGET): stored in any mode (the
        stream is what OFFBOARD needs), flown only armed and in OFFBOARD."""
        if not self._store_setpoint(sp):
            return SetpointOutcome.REJECTED_INVALID
        if not self._armed:
            self._count("setpoint_ignored_disarmed")
            return SetpointOutcome.IGNORED_DISARMED
        if self._mode is not FlightMode.OFFBOARD:
            self._count("setpoint_stored_not_offboard")
            return SetpointOutcome.STORED
        self._count("setpoint_applied")
        return SetpointOutcome.APPLIED

    # ------------------------------------------------------------------- tick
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
