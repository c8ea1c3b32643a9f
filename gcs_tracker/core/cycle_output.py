"""What one step of the tracking cycle produced for its ``B`` runs (paper frame)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from gcs_tracker.core.mpc import AttitudeCommand
from gcs_tracker.core.rejection import RunRejection

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]


@dataclass(frozen=True)
class CycleOutput:
    """What one step produced for the ``B`` runs (paper frame).

    Attributes
    ----------
    t_s : float
    x_k : ndarray, shape (B, 11)
        The state the MPC used (eq. 2.9).
    u_raw : ndarray, shape (B, 3)
        The MPC's unlimited ``[phidot_c, thetadot_c, T_d]``.
    command : AttitudeCommand
        The limited command, arrays of shape (B,), thrust with the 1/cos feed-forward.
    reference : ndarray, shape (B, K*ny)
        ``[Y~]`` (eq. 2.8).
    hovering : ndarray of bool, shape (B,)
        No active target: holding position.
    plan_xy_m : ndarray, shape (B, S, 2)
        The plan's centres (eq. 2.7); NaN where hovering.
    z_plan_m : ndarray, shape (B,)
        The planned altitude (the hold altitude where hovering).
    z_unclamped_m : ndarray, shape (B,)
        The altitude the targets need before the clamp; NaN where hovering.
    band : ndarray of int, shape (B,)
        The gain-scheduling band in use.
    rejections : tuple of RunRejection
        The rejections made at this step.
    predicted_in_frame : ndarray, shape (B,)
        Predicted share of the active targets' particles in frame; NaN where hovering or
        when the cycle keeps no particles.
    """

    t_s: float
    x_k: FloatArray
    u_raw: FloatArray
    command: AttitudeCommand
    reference: FloatArray
    hovering: BoolArray
    plan_xy_m: FloatArray
    z_plan_m: FloatArray
    z_unclamped_m: FloatArray
    band: npt.NDArray[np.intp]
    rejections: tuple[RunRejection, ...]
    predicted_in_frame: FloatArray


__all__ = ["CycleOutput"]
