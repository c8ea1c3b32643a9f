"""Who commands the vehicle: the tracker from OFFBOARD confirmed until it lets go.

After the switch to OFFBOARD that the tracker asked for is confirmed, every HEARTBEAT
is checked: while the vehicle is armed and in OFFBOARD the tracker has command. When it
leaves OFFBOARD or disarms without our asking (a pilot, another ground station, a
failsafe), command is lost: the reason is kept and the owner is told once (it stops its
setpoint stream). The tracker releasing command itself (hold, land) is not a loss.
"""

from __future__ import annotations

from collections.abc import Callable


class CommandAuthority:
    """Tracks whether we command the vehicle; ``on_lost(reason)`` is called on a loss.

    Parameters
    ----------
    on_lost : callable
        Called once with the reason (``"disarmed"``, ``"mode AUTO.LOITER"``).
    offboard_mode : str
        The name of the attitude-control mode as the link reports it (``"OFFBOARD"``).
    """

    def __init__(self, on_lost: Callable[[str], None], offboard_mode: str) -> None:
        self._on_lost = on_lost
        self._offboard = offboard_mode
        self.in_command = False
        self.lost: str | None = None  # why command was lost, once it was

    def taken(self, armed: bool, mode: str) -> None:
        """Our switch to OFFBOARD was confirmed: from now on a change is a loss."""
        self.lost = None
        self.in_command = armed and mode == self._offboard

    def release(self) -> None:
        """We let go (hold, land): the mode change that follows is ours."""
        self.in_command = False

    def check(self, armed: bool, mode: str) -> None:
        """A HEARTBEAT's armed flag and mode: still ours, or lost now."""
        if not self.in_command or (armed and mode == self._offboard):
            return
        self.lost = "disarmed" if not armed else f"mode {mode}"
        self.in_command = False
        self._on_lost(self.lost)
