"""The GCS failsafe check of the pymavlink link (``domain/gcs_failsafe.py``), before command.

For a firmware whose GUIDED outlives the setpoints (ArduCopter: ``gcs_failsafe_check``)
FS_GCS_ENABLE, FS_GCS_TIMEOUT and the ground station's system id (SYSID_MYGCS, or
MAV_GCS_SYSID and MAV_GCS_SYSID_HI from ArduPilot 4.7 on: both names are asked at once)
are read by PARAM_REQUEST_READ; nothing is set. The link checks at ``connect`` (it fails
there, before any command) and again before command if that refused: it takes no command
(no arming, no setpoint, no PARAM_SET) unless they cover the tracker's death, or the
operator accepted the risk (``GcsFailsafePolicy.accept_risk``: then nothing is read and a
warning is logged).
"""

from __future__ import annotations

import logging

from gcs_tracker.errors import FailsafeUncoveredError, LinkError
from gcs_tracker.service.adapters.mavlink.parameters import ParamExchange
from gcs_tracker.service.domain.autopilot_conventions import AutopilotConventions
from gcs_tracker.service.domain.gcs_failsafe import (
    ENABLE,
    RISK_ACCEPTED,
    SYSID_HI,
    SYSID_NAMES,
    TIMEOUT,
    GcsFailsafeParams,
    GcsFailsafePolicy,
    check,
    refusal,
)

log = logging.getLogger(__name__)


async def check_gcs_failsafe(
    params: ParamExchange, conv: AutopilotConventions, policy: GcsFailsafePolicy,
    own_sysid: int, deadline: float,
) -> GcsFailsafeParams | None:  # fmt: skip
    """The vehicle's GCS failsafe, if it covers the tracker (None: not checked).

    Raises
    ------
    FailsafeUncoveredError
        When it does not, or its parameters cannot be read: the vehicle is not flown.
    """
    if not conv.gcs_failsafe_check:
        return None
    if policy.accept_risk:
        log.warning(RISK_ACCEPTED, conv.label)
        return None
    try:
        values = {ENABLE: await params.read(ENABLE, deadline)}
        values[TIMEOUT] = await params.read(TIMEOUT, deadline)
        name, values[name] = await params.read_first(SYSID_NAMES, deadline)
        if name == "MAV_GCS_SYSID":
            values[SYSID_HI] = await params.read(SYSID_HI, deadline)
    except LinkError as exc:
        why = f"its parameters could not be read: {exc}"
        raise FailsafeUncoveredError(why, refusal(why, own_sysid)) from exc
    fs = check(values, own_sysid, policy)
    log.info("%s: GCS failsafe %s (FS_GCS_ENABLE %d) %g s after the last HEARTBEAT of %s",
             conv.label, fs.action, fs.enable, fs.timeout_s, fs.watched_text())  # fmt: skip
    return fs
