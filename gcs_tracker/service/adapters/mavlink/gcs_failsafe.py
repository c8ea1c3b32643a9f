"""The GCS failsafe parameters as the pymavlink link reads them, for the check before command.

Which firmware is checked, the operator's opt-out and the refusal are decided in
``domain/gcs_failsafe.py`` (:func:`~gcs_tracker.service.domain.gcs_failsafe.check_gcs_failsafe`);
this module only reads. For a firmware whose GUIDED outlives the setpoints (ArduCopter)
FS_GCS_ENABLE, FS_GCS_TIMEOUT and the ground station's system id (SYSID_MYGCS, or
MAV_GCS_SYSID and MAV_GCS_SYSID_HI from ArduPilot 4.7 on: both names are asked at once)
are read by PARAM_REQUEST_READ; nothing is set. The link checks at ``connect`` (it fails
there, before any command) and again before command if that refused: it takes no command
(no arming, no setpoint, no PARAM_SET) unless they cover the tracker's death, or the
operator accepted the risk.
"""

from __future__ import annotations

from gcs_tracker.service.adapters.mavlink.parameters import ParamExchange
from gcs_tracker.service.domain import gcs_failsafe
from gcs_tracker.service.domain.autopilot_conventions import AutopilotConventions
from gcs_tracker.service.domain.gcs_failsafe import GcsFailsafeParams, GcsFailsafePolicy


async def check_gcs_failsafe(
    params: ParamExchange, conv: AutopilotConventions, policy: GcsFailsafePolicy,
    own_sysid: int, deadline: float,
) -> GcsFailsafeParams | None:  # fmt: skip
    """:func:`gcs_failsafe.check_gcs_failsafe` with the parameters read over ``params``
    (PARAM_REQUEST_READ, each by ``deadline``): the parameters if they cover the tracker,
    None if not checked; FailsafeUncoveredError if they do not or cannot be read.
    """

    async def read_values() -> dict[str, float]:
        values = {gcs_failsafe.ENABLE: await params.read(gcs_failsafe.ENABLE, deadline)}
        values[gcs_failsafe.TIMEOUT] = await params.read(gcs_failsafe.TIMEOUT, deadline)
        name, values[name] = await params.read_first(gcs_failsafe.SYSID_NAMES, deadline)
        if name == "MAV_GCS_SYSID":
            values[gcs_failsafe.SYSID_HI] = await params.read(gcs_failsafe.SYSID_HI, deadline)
        return values

    return await gcs_failsafe.check_gcs_failsafe(read_values, conv, policy, own_sysid)
