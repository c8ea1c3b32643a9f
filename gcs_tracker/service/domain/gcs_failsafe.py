"""Whether ArduCopter's GCS failsafe would catch the tracker's death while it flies GUIDED.

PX4 leaves OFFBOARD on its own when the setpoints stop (``COM_OF_LOSS_T``). ArduCopter
has no such failsafe for GUIDED: ``GUID_TIMEOUT`` (3 s) after the last attitude target it
levels and holds a zero climb rate, but it stays in GUIDED and drifts with the wind. What
can end that is its GCS failsafe: ``FS_GCS_ENABLE`` (0 off, the default; 1 RTL, 3 SmartRTL
or RTL, 4 SmartRTL or Land, 5 Land, 6 DO_LAND_START or RTL, 7 Brake or Land; any other
value falls back to RTL) fires once no HEARTBEAT came from the ground station's system id
for ``FS_GCS_TIMEOUT`` seconds (default 5), while armed. Its ground station is
``SYSID_MYGCS`` (default 255; ArduPilot 4.7 calls it ``MAV_GCS_SYSID`` and adds
``MAV_GCS_SYSID_HI``: with HI >= MAV_GCS_SYSID every id from one to the other counts), and
any HEARTBEAT with that system id counts, whatever its component. In GUIDED, FS_OPTIONS
cannot make it carry on (its "continue" bits are for AUTO and pilot-controlled modes).

So the failsafe covers the tracker when it is on and watches the tracker's own system id,
or a system id the operator says stops with the tracker
(``GcsFailsafePolicy.covering_sysid``). :func:`uncovered` says why not, or None;
:func:`check_gcs_failsafe` is the whole decision before command (which firmware is checked,
the operator's opt-out, the refusal), with the parameters read by the link's own reader.
"""

from __future__ import annotations

import logging
from collections.abc import Awaitable, Callable, Mapping
from dataclasses import dataclass

from gcs_tracker.errors import FailsafeUncoveredError, LinkError
from gcs_tracker.service.domain.autopilot_conventions import AutopilotConventions

ENABLE = "FS_GCS_ENABLE"
TIMEOUT = "FS_GCS_TIMEOUT"
SYSID_NAMES = ("SYSID_MYGCS", "MAV_GCS_SYSID")  # ArduPilot up to 4.6; 4.7 on
SYSID_HI = "MAV_GCS_SYSID_HI"  # 4.7 on, read when MAV_GCS_SYSID answered

FS_GCS_ACTIONS = {
    1: "RTL",
    2: "RTL",  # "RTL or continue the mission in AUTO", removed in 4.0 (FS_OPTIONS instead)
    3: "SmartRTL or RTL",
    4: "SmartRTL or Land",
    5: "Land",
    6: "DO_LAND_START or RTL",
    7: "Brake or Land",
}
FS_GCS_FALLBACK = "RTL"  # what ArduCopter does for a value it does not know
log = logging.getLogger(__name__)

ReadValues = Callable[[], Awaitable[Mapping[str, float]]]  # a link's read of the parameters
RISK_ACCEPTED = (  # logged (a warning) at each start that accepts the risk; %s: the firmware
    "%s: mavlink.allow_without_gcs_failsafe = true: its GCS failsafe is not checked; if the "
    "tracker dies in GUIDED the vehicle levels, holds its altitude and drifts with the wind"
)


@dataclass(frozen=True)
class GcsFailsafePolicy:
    """What the operator declared (settings ``mavlink.allow_without_gcs_failsafe``,
    ``mavlink.gcs_failsafe_sysid``).

    ``accept_risk``: fly ArduCopter without checking its GCS failsafe (the link logs a
    warning each time). ``covering_sysid``: another system id whose HEARTBEAT stops when
    the tracker does; a GCS failsafe watching it covers the tracker too.
    """

    accept_risk: bool = False
    covering_sysid: int | None = None

    def __post_init__(self) -> None:
        if self.covering_sysid is not None and not 1 <= self.covering_sysid <= 255:
            raise ValueError(f"covering_sysid must be 1..255, got {self.covering_sysid}")


CHECKED = GcsFailsafePolicy()  # the default: the failsafe must cover the tracker's own id


@dataclass(frozen=True)
class GcsFailsafeParams:
    """The vehicle's GCS failsafe parameters as it reported them.

    ``gcs_sysid_hi``: ``MAV_GCS_SYSID_HI`` (ArduPilot 4.7 and later), else None.
    """

    enable: int
    timeout_s: float
    gcs_sysid: int
    gcs_sysid_hi: int | None = None

    @property
    def action(self) -> str | None:
        """What the failsafe does when it fires (None: it is off)."""
        if self.enable == 0:
            return None
        return FS_GCS_ACTIONS.get(self.enable, FS_GCS_FALLBACK)

    def watches(self, sysid: int) -> bool:
        """Whether a HEARTBEAT from system ``sysid`` keeps the failsafe away.

        >>> GcsFailsafeParams(5, 5.0, 255).watches(1)
        False
        >>> GcsFailsafeParams(5, 5.0, 1, gcs_sysid_hi=0).watches(1)
        True
        >>> GcsFailsafeParams(5, 5.0, 250, gcs_sysid_hi=255).watches(252)
        True
        """
        hi = self.gcs_sysid_hi
        if hi is not None and hi >= self.gcs_sysid:
            return self.gcs_sysid <= sysid <= hi
        return sysid == self.gcs_sysid

    def watched_text(self) -> str:
        """The watched system ids as the vehicle names them."""
        hi = self.gcs_sysid_hi
        if hi is None:
            return f"SYSID_MYGCS = {self.gcs_sysid}"
        if hi >= self.gcs_sysid:
            return f"MAV_GCS_SYSID..MAV_GCS_SYSID_HI = {self.gcs_sysid}..{hi}"
        return f"MAV_GCS_SYSID = {self.gcs_sysid}"


def uncovered(params: GcsFailsafeParams, own_sysid: int, policy: GcsFailsafePolicy) -> str | None:
    """Why the GCS failsafe would not end a flight whose tracker died, or None if it would.

    >>> uncovered(GcsFailsafeParams(0, 5.0, 1), 1, GcsFailsafePolicy())
    'FS_GCS_ENABLE = 0: the GCS failsafe is off'
    >>> uncovered(GcsFailsafeParams(5, 5.0, 1), 1, GcsFailsafePolicy()) is None
    True
    >>> uncovered(GcsFailsafeParams(5, 5.0, 255), 1, GcsFailsafePolicy(covering_sysid=255))
    """
    if params.action is None:
        return f"FS_GCS_ENABLE = {params.enable}: the GCS failsafe is off"
    watched = [own_sysid] + ([] if policy.covering_sysid is None else [policy.covering_sysid])
    if any(params.watches(sysid) for sysid in watched):
        return None
    declared = "" if policy.covering_sysid is None else f" nor {policy.covering_sysid}"
    return (
        f"{params.watched_text()}: the GCS failsafe watches another ground station's "
        f"HEARTBEAT, not the tracker's system id {own_sysid}{declared}"
    )


def refusal(why: str, own_sysid: int) -> str:
    """The whole message of a refusal to fly: the reason, the risk and the ways out."""
    return (
        f"ArduCopter: not taking command, the GCS failsafe would not catch the tracker's "
        f"death ({why}); in GUIDED the vehicle would then level, hold its altitude and "
        f"drift with the wind. Set FS_GCS_ENABLE (5 Land, 1 RTL) and SYSID_MYGCS = "
        f"{own_sysid} (mavlink.system_id) on the vehicle, or set mavlink.gcs_failsafe_sysid "
        f"to a ground station whose HEARTBEAT stops with the tracker, or accept the risk "
        f"with mavlink.allow_without_gcs_failsafe = true"
    )


def params_from(values: Mapping[str, float]) -> GcsFailsafeParams:
    """The parameters from the values read (``ENABLE``, ``TIMEOUT``, one of
    ``SYSID_NAMES``, and ``SYSID_HI`` with ``MAV_GCS_SYSID``); KeyError if one is missing."""
    sysid_name = next((name for name in SYSID_NAMES if name in values), SYSID_NAMES[0])
    hi = values.get(SYSID_HI) if sysid_name == "MAV_GCS_SYSID" else None
    return GcsFailsafeParams(
        enable=int(values[ENABLE]),
        timeout_s=float(values[TIMEOUT]),
        gcs_sysid=int(values[sysid_name]),
        gcs_sysid_hi=None if hi is None else int(hi),
    )


def check(
    values: Mapping[str, float], own_sysid: int, policy: GcsFailsafePolicy
) -> GcsFailsafeParams:
    """The parameters, if their failsafe covers the tracker.

    Raises
    ------
    FailsafeUncoveredError
        When it does not (:func:`uncovered`), with the whole refusal as its message.
    """
    params = params_from(values)
    why = uncovered(params, own_sysid, policy)
    if why is not None:
        raise FailsafeUncoveredError(why, refusal(why, own_sysid))
    return params


async def check_gcs_failsafe(
    read_values: ReadValues, conv: AutopilotConventions, policy: GcsFailsafePolicy,
    own_sysid: int,
) -> GcsFailsafeParams | None:  # fmt: skip
    """The vehicle's GCS failsafe, if it covers the tracker (None: not checked).

    A firmware that leaves attitude control on its own when the setpoints stop (PX4:
    ``conv.gcs_failsafe_check`` false) is not checked and nothing is read; with the
    operator's opt-out (``policy.accept_risk``) nothing is read either and
    :data:`RISK_ACCEPTED` is logged as a warning, each call. Otherwise ``read_values``
    (the link's reads: ``ENABLE``, ``TIMEOUT``, one of ``SYSID_NAMES`` and, with
    ``MAV_GCS_SYSID``, ``SYSID_HI``) is awaited once and its values checked (:func:`check`).

    Raises
    ------
    FailsafeUncoveredError
        When the failsafe does not cover the tracker, or ``read_values`` raised
        :class:`~gcs_tracker.errors.LinkError`: the vehicle is not flown.
    """
    if not conv.gcs_failsafe_check:
        return None
    if policy.accept_risk:
        log.warning(RISK_ACCEPTED, conv.label)
        return None
    try:
        values = await read_values()
    except LinkError as exc:
        why = f"its parameters could not be read: {exc}"
        raise FailsafeUncoveredError(why, refusal(why, own_sysid)) from exc
    fs = check(values, own_sysid, policy)
    log.info("%s: GCS failsafe %s (FS_GCS_ENABLE %d) %g s after the last HEARTBEAT of %s",
             conv.label, fs.action, fs.enable, fs.timeout_s, fs.watched_text())  # fmt: skip
    return fs
