"""The firmware-specific steps of the MAVLink link: mode switches, the thrust convention,
the take-off altitude, in the conventions the target's HEARTBEAT named
(``autopilot_modes.identify``; PX4's until then).

``set_mode`` sends MAV_CMD_DO_SET_MODE with the firmware's numbers and waits for the
HEARTBEAT to show the mode; ``check_failsafe`` (at ``connect``) refuses an ArduCopter whose
GCS failsafe would not catch the tracker's death (``gcs_failsafe.py``, read only);
``prepare_command`` checks that again if it has not passed, then makes it read
SET_ATTITUDE_TARGET thrust as thrust (``parameters.prepare_thrust``); it must have
succeeded before ``sent_thrust`` gives a value to send.
"""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import common as mavlink2

from gcs_tracker.errors import LinkError
from gcs_tracker.service.adapters.aio.link_signal import ChangeSignal, time_left
from gcs_tracker.service.adapters.mavlink.autopilot_modes import set_mode_params
from gcs_tracker.service.adapters.mavlink.commands import CommandExchange
from gcs_tracker.service.adapters.mavlink.config import MavlinkLinkConfig
from gcs_tracker.service.adapters.mavlink.gcs_failsafe import check_gcs_failsafe
from gcs_tracker.service.adapters.mavlink.messages import VehicleState
from gcs_tracker.service.adapters.mavlink.parameters import ParamExchange, prepare_thrust
from gcs_tracker.service.domain.autopilot_conventions import PX4, AutopilotConventions


class Firmware:
    """The link's firmware-dependent steps over its command and parameter exchanges."""

    def __init__(
        self, state: VehicleState, commands: CommandExchange, params: ParamExchange,
        changes: ChangeSignal, config: MavlinkLinkConfig,
    ) -> None:  # fmt: skip
        self._state = state
        self._commands = commands
        self._params = params
        self._changes = changes
        self._policy = config.gcs_failsafe  # what the operator declared about it
        self._own_sysid = config.source_system
        self.failsafe_checked = False  # a tracker's death would not leave it flying on
        self.thrust_ready = False  # the firmware reads our thrust as thrust
        self._angle_boost = False  # ... and divides it by cos(tilt) itself

    @property
    def conventions(self) -> AutopilotConventions:
        return self._state.conventions or PX4

    def connected(self) -> None:
        """The target is known: PX4 needs no failsafe check and no thrust set-up."""
        self.failsafe_checked = not self.conventions.gcs_failsafe_check
        self.thrust_ready = self.conventions.thrust_option is None

    async def check_failsafe(self, deadline: float) -> None:
        """ArduCopter: refuse (FailsafeUncoveredError) unless its GCS failsafe covers the
        tracker's death (``gcs_failsafe.py``, read only); once it has, nothing more."""
        if not self.failsafe_checked:
            conv, policy = self.conventions, self._policy
            await check_gcs_failsafe(self._params, conv, policy, self._own_sysid, deadline)
            self.failsafe_checked = True

    async def prepare_command(self, deadline: float) -> None:
        """ArduCopter: its GCS failsafe checked (at ``connect``; again if that refused),
        then GUID_OPTIONS bit 3 set and confirmed and ATC_ANGLE_BOOST read; else refuse (a
        LinkError, nothing commanded)."""
        await self.check_failsafe(deadline)
        if not self.thrust_ready:
            self._angle_boost = await prepare_thrust(self._params, self.conventions, deadline)
            self.thrust_ready = True

    async def prepare_arming(self, deadline: float) -> None:
        """``prepare_command``, then the mode the firmware takes off in (ArduCopter GUIDED)."""
        await self.prepare_command(deadline)
        arm_mode = self.conventions.arm_mode
        if arm_mode is not None and self._state.mode != arm_mode:
            await self.set_mode(arm_mode, deadline)

    def takeoff_params(self, alt_m: float) -> tuple[float, ...]:
        """NAV_TAKEOFF param1..param7 (param7: AMSL for PX4, above home for ArduCopter)."""
        try:
            param7 = self.conventions.takeoff_param7_m(alt_m, self._state.home_amsl_m)
        except ValueError:
            raise LinkError(
                "takeoff: no HOME_POSITION or GLOBAL_POSITION_INT yet (home altitude)"
            ) from None
        nan = math.nan
        return (0.0, 0.0, 0.0, nan, nan, nan, param7)

    def sent_thrust(self, thrust01: float, roll_rad: float, pitch_rad: float) -> float:
        """What to put in SET_ATTITUDE_TARGET.thrust (LinkError before ``prepare_command``)."""
        if not self.thrust_ready:
            raise LinkError(
                "send_attitude: the vehicle would read the thrust as a climb rate "
                "(GUID_OPTIONS bit 3 not confirmed: arm or start_attitude_control first)"
            )
        return self.conventions.sent_thrust(thrust01, roll_rad, pitch_rad, self._angle_boost)

    async def set_mode(self, name: str, deadline: float) -> None:
        """DO_SET_MODE to ``name``; returns once the HEARTBEAT shows it."""
        await self._commands.run(
            mavlink2.MAV_CMD_DO_SET_MODE,
            set_mode_params(self.conventions, name),
            deadline,
            f"switch to {name}",
        )
        await self._changes.wait_until(
            lambda: self._state.mode == name,
            time_left(deadline),
            lambda: f"switch to {name}: accepted but HEARTBEAT shows {self._state.mode}",
        )
