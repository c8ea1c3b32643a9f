"""The simulated autopilot as ArduCopter: its modes, arming, guided control and failsafe.

Same truth model, wind and internal position controller as the PX4 personality
(:class:`sim_vehicle.autopilot.Autopilot`, whose physics loop this class reuses); what
differs is what ArduCopter does with commands (facts from ArduCopter 4.5's
``mode_guided.cpp``, ``GCS_Mavlink.cpp``, ``AP_Arming_Copter.cpp``, ``events.cpp``):

* Boots in STABILIZE. Arming (from a ground station) is allowed in STABILIZE, GUIDED,
  GUIDED_NOGPS and LOITER, refused (MAV_RESULT_FAILED, "Arm: Mode not armable") in RTL,
  LAND and BRAKE. Disarming in the air needs the force magic 21196.
* Take-off: MAV_CMD_NAV_TAKEOFF in GUIDED (or LOITER), armed and on the ground; param7 is
  the altitude *above home* (``ModeGuided::do_user_takeoff_start``). Anything else is
  MAV_RESULT_FAILED. After the climb GUIDED holds the position and altitude reached.
* SET_ATTITUDE_TARGET is obeyed in GUIDED and GUIDED_NOGPS (guided's angle submode).
  Its thrust is a climb rate (0.5 level, 1 = +WPNAV_SPEED_UP, 0 = -WPNAV_SPEED_DN), flown
  by the vertical velocity loop, unless GUID_OPTIONS bit 3 is set: then it is thrust,
  raised by 1 / cos(target tilt) while ATC_ANGLE_BOOST is 1 (``get_throttle_boosted``).
* Guided timeout: with no attitude target for GUID_TIMEOUT s the vehicle levels (yaw
  kept), holds its altitude (climb rate 0, thrust reading dropped) and *stays in GUIDED*
  (``ModeGuided::angle_control_run``); nothing is announced. Only a new target resumes.
* GCS failsafe: once a HEARTBEAT from SYSID_MYGCS has been seen, its absence for
  FS_GCS_TIMEOUT s while armed and flying triggers FS_GCS_ENABLE's action (1 RTL,
  5 LAND; 0 off, the default). A returning HEARTBEAT clears it; the mode stays.
* LAND descends at WPNAV_SPEED_DN, below LAND_ALT_LOW at LAND_SPEED, and disarms at
  touchdown (``landed_disarm_s``). RTL climbs to RTL_ALT (or stays higher), flies home
  and lands there. In other modes a landed, armed vehicle disarms after DISARM_DELAY s.
* NAV_RETURN_TO_LAUNCH switches to RTL; DO_REPOSITION (armed and flying) switches to
  GUIDED, holding at the new point (``handle_command_int_do_reposition``).
* Battery (the shared :mod:`battery` model): the simulator's ArduCopter is set up as with
  BATT_FS_LOW_ACT 2 and BATT_FS_CRT_ACT 1 (ArduCopter's defaults are 0, no action): it
  warns at the low share, switches to RTL at the critical one and to LAND at the emergency
  one, whatever the mode, GUIDED included.
* No RC: STABILIZE flies level at hover thrust, as the PX4 personality's MANUAL.
"""

from __future__ import annotations

import math

import numpy as np

from sim_vehicle.arducopter_flight import guided_thrust01, rtl_step
from sim_vehicle.arducopter_gcs_failsafe import GcsFailsafe
from sim_vehicle.arducopter_modes import CopterMode
from sim_vehicle.arducopter_params import CopterParams
from sim_vehicle.autopilot import (
    SEVERITY_INFO,
    SEVERITY_WARNING,
    AttitudeSetpoint,
    Autopilot,
    AutopilotParams,
    CommandResult,
    LandedState,
    Outcome,
    SetpointOutcome,
)
from sim_vehicle.battery import BatteryAction, failsafe_action
from sim_vehicle.position_controller import AttitudeThrust, attitude_for_velocity, velocity_setpoint

_ARMABLE = (CopterMode.STABILIZE, CopterMode.GUIDED, CopterMode.GUIDED_NOGPS, CopterMode.LOITER)
_HOLDING = (CopterMode.LOITER, CopterMode.BRAKE)
_RETURNING = (CopterMode.RTL, CopterMode.LAND)

# GUIDED submodes (ModeGuided::SubMode, the ones flown here)
SUB_TAKEOFF = "takeoff"
SUB_HOLD = "hold"  # position hold: entry (velaccel at zero), after take-off, after a bad target
SUB_ANGLE = "angle"


class ArduCopter(Autopilot):
    """One simulated ArduCopter (see module doc). ``boot_params``: parameter values at boot."""

    def __init__(
        self,
        params: AutopilotParams,
        rng: np.random.Generator,
        boot_params: dict[str, float] | None = None,
        mode: CopterMode = CopterMode.STABILIZE,
    ) -> None:
        super().__init__(params, rng)
        self.copter = CopterParams(boot_params)
        self._cmode = mode
        self._sub = SUB_ANGLE if mode is CopterMode.GUIDED_NOGPS else SUB_HOLD
        self._climb_m_s = 0.0  # climb-rate reading of the last target
        self._thrust = 0.0  # thrust reading of the last target (GUID_OPTIONS bit 3)
        self._use_thrust = False
        self._timed_out = False
        self._rtl_stage = ""
        self._gcs = GcsFailsafe()

    # ------------------------------------------------------------------ state
    @property
    def mode(self) -> CopterMode:  # type: ignore[override]
        return self._cmode

    @property
    def guided_submode(self) -> str:
        return self._sub

    @property
    def failsafe_active(self) -> bool:
        return self._gcs.active

    @property
    def landed_state(self) -> LandedState:
        if self.landed():
            return LandedState.ON_GROUND
        if self._armed and self._cmode is CopterMode.GUIDED and self._sub == SUB_TAKEOFF:
            return LandedState.TAKEOFF
        if self._armed and (self._cmode is CopterMode.LAND or self._rtl_stage == "land"):
            return LandedState.LANDING
        return LandedState.IN_AIR

    def heartbeat_mode(self) -> tuple[int, int]:
        position_control = not (self._cmode.in_guided and self._sub == SUB_ANGLE)
        return self._cmode.base_mode(self._armed, position_control), self._cmode.custom_mode

    def _enter_mode(self, mode: CopterMode) -> None:
        if mode is not self._cmode:
            self._announce(SEVERITY_INFO, f"Mode {self._cmode.label} -> {mode.label}")
        self._cmode = mode
        n, e, d = self._pos()
        self._hold_ned_m = (n, e, d)
        self._rtl_stage = "climb" if mode is CopterMode.RTL else ""
        if mode is CopterMode.GUIDED_NOGPS:
            self._level_target()
            self._sub = SUB_ANGLE
        else:
            self._sub = SUB_HOLD

    def _level_target(self) -> None:
        """``angle_control_start``: level at the current yaw, climb rate 0, no thrust reading."""
        yaw = float(self._state.yaw_rad[0])
        self._sp_cmd = AttitudeThrust(0.0, 0.0, yaw, self.params.hex.hover_thrust01)
        self._sp_rates = None
        self._climb_m_s = 0.0
        self._use_thrust = False
        self._last_sp_t_s = self._t_s

    # --------------------------------------------------------------- commands
    def command_arm(self, arm: bool, force: bool = False) -> Outcome:
        if arm:
            if self._armed:
                return Outcome(CommandResult.ACCEPTED)
            if self._cmode not in _ARMABLE and not force:
                return self._deny(CommandResult.FAILED, "Arm: Mode not armable")
            if not self.landed() and not force:
                return self._deny(CommandResult.FAILED, "Arm: not landed")
            self._armed = True
            self._armed_on_ground_s = 0.0
            self._landed_for_s = 0.0
            self._has_flown = not self.landed()
            self._announce(SEVERITY_INFO, "Arming motors")
            return Outcome(CommandResult.ACCEPTED)
        if not self._armed:
            return Outcome(CommandResult.ACCEPTED)
        if not self.landed() and not force:
            return self._deny(CommandResult.FAILED, "Disarm: flying (force with 21196)")
        self._disarm("Disarming motors")
        return Outcome(CommandResult.ACCEPTED)

    def command_set_mode(self, mode: CopterMode) -> Outcome:  # type: ignore[override]
        """DO_SET_MODE / SET_MODE to a flown mode: always possible here (GPS and home ok).

        The mode it is in already is accepted and changes nothing (``Copter::set_mode``).
        """
        if mode is not self._cmode:
            self._enter_mode(mode)
        return Outcome(CommandResult.ACCEPTED)

    def command_takeoff(self, alt_rel_m: float | None = None) -> Outcome:
        """MAV_CMD_NAV_TAKEOFF to ``alt_rel_m`` above home (``Mode::do_user_takeoff``)."""
        if self._cmode not in (CopterMode.GUIDED, CopterMode.LOITER):
            return self._deny(CommandResult.FAILED, f"Takeoff: not in {self._cmode.label}")
        if not self._armed:
            return self._deny(CommandResult.FAILED, "Takeoff: not armed")
        if not self.landed():
            return self._deny(CommandResult.FAILED, "Takeoff: already flying")
        if alt_rel_m is None or not (math.isfinite(alt_rel_m) and self.alt_m < alt_rel_m <= 1000.0):
            return self._deny(CommandResult.FAILED, f"Takeoff: altitude {alt_rel_m!r} m refused")
        self._takeoff_alt_m = alt_rel_m
        n, e, _ = self._pos()
        self._hold_ned_m = (n, e, -alt_rel_m)
        self._sub = SUB_TAKEOFF
        self._announce(SEVERITY_INFO, f"Takeoff to {alt_rel_m:g} m")
        return Outcome(CommandResult.ACCEPTED)

    def command_land(self) -> Outcome:
        """MAV_CMD_NAV_LAND: ArduCopter switches to LAND."""
        self._enter_mode(CopterMode.LAND)
        return Outcome(CommandResult.ACCEPTED)

    def command_return(self) -> Outcome:
        """MAV_CMD_NAV_RETURN_TO_LAUNCH: ArduCopter switches to RTL."""
        return self.command_set_mode(CopterMode.RTL)

    def command_reposition(self, target_ned_m: tuple[float, float, float]) -> Outcome:
        """MAV_CMD_DO_REPOSITION: GUIDED, holding at ``target_ned_m`` (flying only)."""
        if not all(math.isfinite(v) for v in target_ned_m) or -target_ned_m[2] < 1.0:
            return self._deny(CommandResult.DENIED, f"Reposition: bad target {target_ned_m!r}")
        if not self._armed or self.landed():
            return self._deny(CommandResult.FAILED, "Reposition: not flying")
        self._enter_mode(CopterMode.GUIDED)
        self._hold_ned_m = target_ned_m
        return Outcome(CommandResult.ACCEPTED)

    def guided_attitude(
        self, sp: AttitudeSetpoint, climb_or_thrust: float, use_thrust: bool
    ) -> SetpointOutcome:
        """A decoded SET_ATTITUDE_TARGET (``ModeGuided::set_angle``); ignored outside guided."""
        if not self._cmode.in_guided:
            self._count("setpoint_ignored_not_guided")
            return SetpointOutcome.STORED
        values = [v for v in (sp.roll_rad, sp.pitch_rad, sp.yaw_rad) if v is not None]
        values += [*(sp.body_rates_rad_s or ()), climb_or_thrust]
        if not all(math.isfinite(v) for v in values):
            self._count("setpoint_rejected_invalid")
            return SetpointOutcome.REJECTED_INVALID
        if sp.roll_rad is not None and sp.pitch_rad is not None and sp.yaw_rad is not None:
            self._sp_cmd = AttitudeThrust(sp.roll_rad, sp.pitch_rad, sp.yaw_rad, 0.0)
            self._sp_rates = None
        else:  # rate-only: integrated from the attitude held so far
            if self._sub != SUB_ANGLE or self._sp_cmd is None:
                self._level_target()
            self._sp_rates = sp.body_rates_rad_s
        self._last_sp_t_s = self._t_s
        self._sub = SUB_ANGLE
        self._use_thrust = use_thrust
        self._timed_out = False
        if use_thrust:
            self._thrust = climb_or_thrust
        else:
            self._climb_m_s = climb_or_thrust
        if not self._armed:
            self._count("setpoint_ignored_disarmed")
            return SetpointOutcome.IGNORED_DISARMED
        self._count("setpoint_applied")
        return SetpointOutcome.APPLIED

    def guided_init(self) -> None:
        """An invalid target (``mode_guided.init(true)``): GUIDED holds where it is."""
        self._count("setpoint_guided_init")
        if self._cmode.in_guided:
            self._enter_mode(self._cmode)

    def gcs_heartbeat(self, system_id: int) -> None:
        """A HEARTBEAT arrived from ``system_id``; SYSID_MYGCS's keeps the failsafe away."""
        if system_id == int(self.copter["SYSID_MYGCS"]) and self._gcs.heartbeat(self._t_s):
            self._announce(SEVERITY_INFO, "GCS Failsafe Cleared")

    # ------------------------------------------------------------------- tick
    def _check_battery(self) -> None:
        """The battery failsafe (module doc): warn, then RTL, then LAND."""
        state = self.battery.charge_state
        action = failsafe_action(state, self._charge_state, self._armed and not self.landed())
        self._charge_state = state
        share = f"{100.0 * self.battery.remaining_share:.0f} %"
        if action is BatteryAction.WARN:
            self._announce(SEVERITY_WARNING, f"Battery 1 is low: {share} remaining")
        elif action is BatteryAction.RETURN and self._cmode not in _RETURNING:
            self._count("failsafe_battery_return")
            self._announce(SEVERITY_WARNING, f"Battery 1 is critical ({share}): RTL")
            self._enter_mode(CopterMode.RTL)
        elif action is BatteryAction.LAND and self._cmode is not CopterMode.LAND:
            self._count("failsafe_battery_land")
            self._announce(SEVERITY_WARNING, f"Battery 1 is critical ({share}): LAND")
            self._enter_mode(CopterMode.LAND)

    def _check_failsafe(self) -> None:
        c = self.copter
        if (
            self._cmode.in_guided
            and self._sub == SUB_ANGLE
            and not self._timed_out
            and self._t_s - self._last_sp_t_s > c.guided_timeout_s
        ):
            self._level_target()  # angle_control_run's timeout: level, climb 0, stay GUIDED
            self._timed_out = True
            self._count("guided_attitude_timeout")
        action = int(c["FS_GCS_ENABLE"])
        flying = self._armed and not self.landed()
        if self._gcs.due(self._t_s, flying, bool(action), c["FS_GCS_TIMEOUT"]):
            self._count("failsafe_gcs")
            self._announce(SEVERITY_WARNING, "GCS Failsafe")
            self._enter_mode(CopterMode.RTL if action == 1 else CopterMode.LAND)

    def _command(self, dt: float) -> AttitudeThrust:
        p = self.params
        yaw = float(self._state.yaw_rad[0])
        if not self._armed:
            return AttitudeThrust(0.0, 0.0, yaw, 0.0)
        mode = self._cmode
        if mode.in_guided and self._sub == SUB_ANGLE:
            return self._angle_command(dt)
        taking_off = mode is CopterMode.GUIDED and self._sub == SUB_TAKEOFF
        if self.landed() and not taking_off:
            return AttitudeThrust(0.0, 0.0, yaw, p.idle_thrust01)
        if mode is CopterMode.STABILIZE:
            return AttitudeThrust(0.0, 0.0, yaw, p.hex.hover_thrust01)
        pos = self._pos()
        if taking_off and -pos[2] >= self._takeoff_alt_m - p.takeoff_done_margin_m:
            self._sub = SUB_HOLD
            self._announce(SEVERITY_INFO, f"Takeoff complete at {self._takeoff_alt_m:g} m")
        if mode is CopterMode.RTL:
            self._rtl_stage, self._hold_ned_m = rtl_step(
                self._rtl_stage, self._hold_ned_m, pos, self.copter.rtl_alt_m
            )
        vn, ve, vd = velocity_setpoint(pos, self._hold_ned_m, p.control)
        if mode is CopterMode.LAND or self._rtl_stage == "land":
            low = self.alt_m < self.copter.land_alt_low_m
            vd = self.copter.land_speed_m_s if low else self.copter.descent_max_m_s
        v = self._state.vel_ned_m_s[0]
        vel = (float(v[0]), float(v[1]), float(v[2]))
        cmd = attitude_for_velocity(vel, (vn, ve, vd), yaw, p.hex, p.control)
        return AttitudeThrust(
            cmd.roll_rad, cmd.pitch_rad, cmd.yaw_rad, max(cmd.thrust01, p.idle_thrust01)
        )

    def _angle_command(self, dt: float) -> AttitudeThrust:
        """Guided's angle submode: the target attitude; thrust, or the climb-rate loop."""
        att = self._offboard_command(dt)  # the target attitude, body rates integrated
        climbing = self._thrust > 0.0 if self._use_thrust else self._climb_m_s > 0.0
        if self.landed() and not climbing:
            return AttitudeThrust(0.0, 0.0, att.yaw_rad, self.params.idle_thrust01)
        s = self._state
        thrust01 = guided_thrust01(
            att,
            (float(s.roll_rad[0]), float(s.pitch_rad[0])),
            float(s.vel_ned_m_s[0, 2]),
            (self._use_thrust, self._thrust if self._use_thrust else self._climb_m_s),
            self.copter,
            self.params,
        )
        return AttitudeThrust(att.roll_rad, att.pitch_rad, att.yaw_rad, thrust01)

    def _taking_off(self) -> bool:
        return self._cmode is CopterMode.GUIDED and self._sub == SUB_TAKEOFF

    def _update_landing(self, dt: float) -> None:
        """Touchdown disarm in LAND / RTL; DISARM_DELAY s on the ground in any other mode."""
        if not self._armed:
            return
        if self.alt_m > 0.5:
            self._has_flown = True
        if not self.landed():
            self._landed_for_s = 0.0
            self._armed_on_ground_s = 0.0
            return
        if self._cmode is CopterMode.LAND or self._rtl_stage == "land":
            self._landed_for_s += dt
            if self._landed_for_s >= self.params.landed_disarm_s:
                self._disarm("Disarming motors: landed")
                self._count("auto_disarm_landed")
                self._has_flown = False
            return
        delay_s = self.copter["DISARM_DELAY"]
        if delay_s > 0 and not self._taking_off():
            self._armed_on_ground_s += dt
            if self._armed_on_ground_s >= delay_s:
                self._disarm(f"Disarming motors: landed for {delay_s:g} s")
                self._count("auto_disarm_preflight")
