"""Offset-free tracking: a constant acceleration disturbance, estimated and folded into x_k.

A steady wind pushes the vehicle with a constant horizontal acceleration ``d_x, d_y``
(drag on the air-relative velocity), and a mis-set hover thrust with a vertical one
``d_z``. The linear model of eq. 2.11 with the disturbance,

    xddot = g phi - c_d' xdot + d_x,   yddot = g theta - c_d' ydot + d_y,
    zddot = g T - c_dz' zdot + d_z,

is the undisturbed model in *effective* coordinates ``phi' = phi + d_x / g`` (and
``phi_c'``, likewise ``theta'``, ``theta_c'`` with ``d_y``, and ``T' = T + d_z / g``,
``T_d' = T_d + d_z / g``): the attitude and thrust lags are unchanged by a constant
shift. The MPC therefore runs unchanged on the shifted state (:func:`effective_state`),
its zero attitude reference becomes the lean that holds against the disturbance, and
the thrust it returns is shifted back (:func:`true_thrust`). The body-fixed camera's
rows see the true attitude, so their reference moves by ``-z d / g``
(:func:`effective_reference`).

The estimate (:class:`DisturbanceObserver`) compares the observed velocity with the
model's one-step prediction from the previous effective state and the input the vehicle
received; the error over the step is the unmodelled acceleration, and ``d`` follows it
with time constant ``tau_s`` (integral action), clamped to ``|d| <= d_max``.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from gcs_tracker.core.mpc import AttitudeCommand, vertical_thrust
from gcs_tracker.core.params import VehicleParams
from gcs_tracker.core.vehicle_model import PHI, PHI_C, THETA, THETA_C, THRUST, VX, VZ

FloatArray = npt.NDArray[np.float64]

#: time constant of the estimate (s)
DISTURBANCE_TAU_S = 2.0
#: largest horizontal and vertical disturbance accepted (m/s^2): ~0.3 g
DISTURBANCE_MAX_M_S2 = (3.0, 3.0, 3.0)


def effective_state(x_k: FloatArray, d_m_s2: FloatArray, g_m_s2: float) -> FloatArray:
    """``x_k`` (B, 11) with attitude, commanded attitude and thrust shifted by ``d / g``."""
    x = np.array(x_k, dtype=np.float64)
    s = np.asarray(d_m_s2, dtype=np.float64) / g_m_s2
    x[:, PHI] += s[:, 0]
    x[:, PHI_C] += s[:, 0]
    x[:, THETA] += s[:, 1]
    x[:, THETA_C] += s[:, 1]
    x[:, THRUST] += s[:, 2]
    return x


def effective_reference(
    y_ref: FloatArray, d_m_s2: FloatArray, z_m: FloatArray, ny: int, g_m_s2: float
) -> FloatArray:
    """``[Y~]`` (B, K*ny) in effective coordinates: body-fixed camera rows move by ``-z d/g``.

    The gimbaled reference (``ny = 5``) has no camera rows and is returned as is.
    """
    if ny == 5:
        return y_ref
    y = np.array(y_ref, dtype=np.float64).reshape(y_ref.shape[0], -1, ny)
    shift = np.asarray(z_m, dtype=np.float64)[:, None] * np.asarray(d_m_s2)[:, :2] / g_m_s2
    y[:, :, 5:7] -= shift[:, None, :]  # x - z phi' = x_cam - z d / g
    return y.reshape(y_ref.shape)


def true_thrust(t_d_eff: FloatArray, d_m_s2: FloatArray, g_m_s2: float) -> FloatArray:
    """The model thrust to command for an effective ``T_d'``: ``T_d' - d_z / g``."""
    return np.asarray(t_d_eff - np.asarray(d_m_s2)[:, 2] / g_m_s2, dtype=np.float64)


class DisturbanceObserver:
    """The acceleration disturbance of ``B`` runs (module docstring).

    Parameters
    ----------
    n_runs : int
    ad, bd : ndarray, shape (11, 11) and (11, 3)
        The discrete model (eq. 2.19) over one control period.
    vehicle : VehicleParams
    tau_s : float

    Attributes
    ----------
    d_m_s2 : ndarray, shape (B, 3)
        The estimate (east, north, up).
    """

    def __init__(
        self,
        n_runs: int,
        ad: FloatArray,
        bd: FloatArray,
        vehicle: VehicleParams,
        tau_s: float = DISTURBANCE_TAU_S,
    ) -> None:
        if not tau_s > 0:
            raise ValueError(f"tau_s must be > 0, got {tau_s!r}")
        self._ad, self._bd = ad, bd
        self._g = vehicle.g_m_s2
        self._tau_s = tau_s
        self._max = np.asarray(DISTURBANCE_MAX_M_S2)
        self.d_m_s2 = np.zeros((n_runs, 3))
        self._prev: FloatArray | None = None  # effective x_k of the previous step
        self._u: FloatArray | None = None  # effective input applied since

    def update(self, vel_m_s: FloatArray, elapsed_s: float, dt_s: float) -> None:
        """Correct ``d`` from the velocity observed one step after the last :meth:`record`.

        Skipped when no step was recorded, or when the elapsed time is not about one
        control period (the one-step prediction is for ``dt_s``).
        """
        if self._prev is None or self._u is None or abs(elapsed_s - dt_s) > 0.5 * dt_s:
            return
        # c_einsum, not a batched BLAS product: a run's numbers do not depend on its batch
        pred = np.einsum("ij,bj->bi", self._ad, self._prev) + np.einsum(
            "ij,bj->bi", self._bd, self._u
        )
        err = np.asarray(vel_m_s, dtype=np.float64) - pred[:, VX : VZ + 1]
        # the velocity error over one step is (d - d_hat) dt: follow it with tau_s
        self.d_m_s2 = np.minimum(np.maximum(self.d_m_s2 + err / self._tau_s, -self._max), self._max)

    def record(
        self,
        x_eff: FloatArray,
        phi_c_prev: FloatArray,
        theta_c_prev: FloatArray,
        cmd: AttitudeCommand,
        dt_s: float,
    ) -> None:
        """The effective state the MPC used and the command sent after it (the previous
        commanded angles give its rates; its vertical thrust is shifted here by ``d_z/g``)."""
        self._prev = np.array(x_eff, dtype=np.float64)
        self._u = np.column_stack(
            [
                (cmd.phi_rad - phi_c_prev) / dt_s,
                (cmd.theta_rad - theta_c_prev) / dt_s,
                vertical_thrust(cmd) + self.d_m_s2[:, 2] / self._g,
            ]
        )


__all__ = [
    "DISTURBANCE_TAU_S",
    "DisturbanceObserver",
    "effective_reference",
    "effective_state",
    "true_thrust",
]
