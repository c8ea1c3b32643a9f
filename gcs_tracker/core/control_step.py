"""The MPC step of the tracking cycle: the offset-free state, then the constrained QP or eq. 2.27.

:mod:`gcs_tracker.core.tracking_cycle` calls these once per control period for all its
runs; the disturbance model is :mod:`gcs_tracker.core.disturbance`.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from gcs_tracker.core.constrained_mpc import ConstrainedMpc
from gcs_tracker.core.disturbance import (
    DisturbanceObserver,
    effective_reference,
    effective_state,
    true_thrust,
)
from gcs_tracker.core.mpc import MpcTables, mpc_gain_step

FloatArray = npt.NDArray[np.float64]


def mpc_step(
    tables: MpcTables, qp: ConstrainedMpc | None, x_k: FloatArray, y_ref: FloatArray,
    z_m: FloatArray, dist: DisturbanceObserver | None, g_m_s2: float,
) -> FloatArray:  # fmt: skip
    """The raw MPC input (constrained QP or eq. 2.27), in true coordinates.

    With a disturbance estimate, ``x_k`` is the effective state (core.disturbance): the
    reference's camera rows are shifted to match and the thrust is shifted back.
    """
    if dist is not None:
        y_ref = effective_reference(y_ref, dist.d_m_s2, z_m, tables.ny, g_m_s2)
    # constrained (core.constrained_mpc), or eq. 2.27 gain-scheduled on z
    if qp is not None:
        shift = None if dist is None else dist.d_m_s2[:, :2] / g_m_s2
        u = qp.solve(x_k, y_ref, z_m, shift)
    else:
        u = mpc_gain_step(tables, x_k, y_ref, z_m)
    if dist is not None:
        u[:, 2] = true_thrust(u[:, 2], dist.d_m_s2, g_m_s2)
    return u


def offset_free_state(
    dist: DisturbanceObserver | None, x_k: FloatArray, vel_obs_m_s: FloatArray, t_s: float,
    last_t_s: float | None, delayed: bool, dt_s: float, g_m_s2: float,
) -> FloatArray:  # fmt: skip
    """``x_k`` for the MPC: the effective state after updating the disturbance estimate.

    The estimate is held (not updated) across link delays or an irregular step, where the
    one-step prediction it compares with does not apply.
    """
    if dist is None:
        return x_k
    elapsed_s = math.inf if delayed or last_t_s is None else t_s - last_t_s
    dist.update(vel_obs_m_s, elapsed_s, dt_s)
    return effective_state(x_k, dist.d_m_s2, g_m_s2)


__all__ = ["mpc_step", "offset_free_state"]
