"""Who commands the vehicle: the tracker from attitude control confirmed until it lets go.

After the switch to the attitude-control mode that the tracker asked for (PX4 OFFBOARD,
ArduCopter GUIDED: ``autopilot_conventions.py``) is confirmed, every HEARTBEAT is
checked: while the vehicle is armed and in one of the control modes (ArduCopter obeys
attitude targets in GUIDED and GUIDED_NOGPS) the tracker has command. When it leaves
them or disarms without our asking (a pilot, another ground station, a failsafe),
command is lost: the reason is kept and the owner is told once (it stops its
setpoint stream). The tracker releasing command itself (hold, land, return:
:meth:`CommandAuthority.stand_down`, before the command is sent) is not a loss, and after
a loss the tracker hands nothing back.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable

from gcs_tracker.errors import CommandLostError


class CommandAuthority:
    """Tracks whether we command the vehicle; ``on_lost(reason)`` is called on a loss.

    Parameters
    ----------
    on_lost : callable
        Called once with the reason (``"disarmed"``, ``"mode AUTO.LOITER"``).
    control_modes : str or iterable of str
        The names of the modes in which our setpoints are flown, as the link reports them
        (``"OFFBOARD"``; ``{"GUIDED", "GUIDED_NOGPS"}``); :meth:`use` changes them once
        the firmware is known.
    """

    def __init__(self, on_lost: Callable[[str], None], control_modes: str | Iterable[str]) -> None:
        self._on_lost = on_lost
        self.use(control_modes)
        self.in_command = False
        self.lost: str | None = None  # why command was lost, once it was

    def use(self, control_modes: str | Iterable[str]) -> None:
        """The control modes of the firmware now known."""
        modes = [control_modes] if isinstance(control_modes, str) else control_modes
        self._modes = frozenset(modes)

    def taken(self, armed: bool, mode: str) -> None:
        """Our switch to attitude control was confirmed: from now on a change is a loss."""
        self.lost = None
        self.in_command = armed and mode in self._modes

    def release(self) -> None:
        """We let go (hold, land): the mode change that follows is ours."""
        self.in_command = False

    def stand_down(self) -> None:
        """Before the tracker's own hand-back (hold, land, return): let go, so the mode
        change it asks for is not read as a loss; once command was lost, refuse instead
        with :class:`CommandLostError` (a hand-back then would fight whoever took it).

        >>> a = CommandAuthority(lambda reason: None, "OFFBOARD")
        >>> a.taken(True, "OFFBOARD"); a.stand_down(); a.check(True, "AUTO.RTL"); a.lost
        >>> a.taken(True, "OFFBOARD"); a.check(True, "POSCTL"); a.stand_down()
        Traceback (most recent call last):
        ...
        gcs_tracker.errors.CommandLostError: command lost: mode POSCTL
        """
        if self.lost is not None:
            raise CommandLostError(self.lost)
        self.release()

    def check(self, armed: bool, mode: str) -> None:
        """A HEARTBEAT's armed flag and mode: still ours, or lost now."""
        if not self.in_command or (armed and mode in self._modes):
            return
        self.lost = "disarmed" if not armed else f"mode {mode}"
        self.in_command = False
        self._on_lost(self.lost)
