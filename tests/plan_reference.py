"""The plan of eq. 2.7 and its altitude computed from every particle (test reference only).

Production plans from prediction summaries (:func:`gcs_tracker.core.trajectory.plan_trajectory`
on particle means and per-axis extremes at ``t = H``); this module frames every particle,
the direct reading of section 2.2, so that tests can check the summary form against it.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from gcs_tracker.core.camera import required_altitude_m
from gcs_tracker.core.params import AltitudeParams, CameraParams
from gcs_tracker.core.trajectory import Plan, plan_trajectory


def particle_plan(
    particles: npt.NDArray[np.floating],
    active: npt.ArrayLike,
    camera: CameraParams,
    altitude: AltitudeParams,
) -> Plan:
    """Centres from the particle means; altitude from all active particles at ``t = H``.

    ``particles`` (..., T, P, S, 2), ``active`` (..., T).
    """
    p = np.asarray(particles)
    act = np.asarray(active, dtype=bool)
    expected = p.mean(axis=-3, dtype=np.float64)  # (..., T, S, 2), Fig. 2.2
    mask = act[..., None, None]
    lo = np.min(np.where(mask, expected, np.inf), axis=-3)
    hi = np.max(np.where(mask, expected, -np.inf), axis=-3)
    centre = 0.5 * (lo + hi)
    end = p[..., -1, :].astype(np.float64)  # (..., T, P, 2)
    offsets = np.where(act[..., None, None], end - centre[..., None, None, -1, :], 0.0)
    z_need = required_altitude_m(offsets.reshape((*offsets.shape[:-3], -1, 2)), camera)
    z = np.clip(z_need, altitude.z_min_m, altitude.z_max_m)
    return Plan(xy_m=centre, z_m=np.asarray(z, dtype=np.float64), z_unclamped_m=z_need)


def summary_plan(
    particles: npt.NDArray[np.floating],
    active: npt.ArrayLike,
    camera: CameraParams,
    altitude: AltitudeParams,
) -> Plan:
    """The production planner fed with the summaries of ``particles`` (means, extremes at H)."""
    p = np.asarray(particles)
    end = p[..., -1, :]
    return plan_trajectory(
        p.mean(axis=-3, dtype=np.float64),
        end.min(axis=-2).astype(np.float64),
        end.max(axis=-2).astype(np.float64),
        active,
        camera,
        altitude,
    )
