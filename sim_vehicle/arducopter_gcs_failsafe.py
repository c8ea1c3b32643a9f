"""ArduCopter's GCS failsafe (``Copter::failsafe_gcs_check``), as the simulator keeps it.

Armed only by a HEARTBEAT from SYSID_MYGCS: until one is seen nothing triggers. Then,
while armed and flying, a silence longer than FS_GCS_TIMEOUT s triggers it once (the
caller switches to FS_GCS_ENABLE's mode: 1 RTL, 5 LAND; 0 leaves it off). The next
HEARTBEAT from SYSID_MYGCS clears it; the mode stays what it is.
"""

from __future__ import annotations


class GcsFailsafe:
    """The failsafe's state: when SYSID_MYGCS was last heard, and whether it is on."""

    def __init__(self) -> None:
        self.seen_s: float | None = None  # sim time of the last HEARTBEAT from SYSID_MYGCS
        self.active = False

    def heartbeat(self, t_s: float) -> bool:
        """SYSID_MYGCS's HEARTBEAT at ``t_s``; True if that cleared the failsafe."""
        self.seen_s = t_s
        cleared, self.active = self.active, False
        return cleared

    def due(self, t_s: float, flying: bool, enabled: bool, timeout_s: float) -> bool:
        """True once (and the failsafe on) when it triggers at ``t_s``.

        >>> fs = GcsFailsafe()
        >>> fs.due(100.0, True, True, 5.0)  # SYSID_MYGCS never heard
        False
        >>> _ = fs.heartbeat(100.0); fs.due(105.5, True, True, 5.0), fs.due(106.0, True, True, 5.0)
        (True, False)
        >>> fs.heartbeat(107.0), fs.active
        (True, False)
        """
        if not enabled or self.active or self.seen_s is None or not flying:
            return False
        self.active = t_s - self.seen_s > timeout_s
        return self.active
