"""Forward prediction of the controller's state over the link delay (batch, pure).

Over a link with one-way delays, an observation received at controller time ``t`` shows
the vehicle as it was at ``t - d_obs`` (the downlink delay, the observation's age), and a
command sent at ``t`` acts from ``t + d_cmd`` (the uplink delay). The command the MPC
computes at ``t`` should therefore be computed from the state at ``t + d_cmd``. Between
``t - d_obs`` and ``t + d_cmd`` the vehicle flies the commands already sent: at vehicle
time ``s`` it holds the latest command sent at or before ``s - d_cmd``.

:func:`predict_state` integrates the linear model (eq. 2.11-2.12, exactly, by the
matrix exponential) over that window with those commands held piecewise: in each piece
the commanded angles ``phi_c, theta_c`` are the piece's command (their rates are zero
while held) and ``T_d`` its thrust. :class:`CommandHistory` keeps the commands sent, with
their send times, for the runs of a batch.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np
import numpy.typing as npt

from gcs_tracker.core.params import VehicleParams
from gcs_tracker.core.vehicle_model import (
    NX,
    PHI_C,
    THETA_C,
    U_THRUST,
    continuous_model,
    discretize_zoh,
)
from gcs_tracker.errors import InputError

FloatArray = npt.NDArray[np.float64]

#: Commands kept at most (at 10 Hz: 12.8 s, far beyond any delay the tracker flies).
MAX_HISTORY = 128
_EPS_S = 1e-9
QUANTUM_S = 1e-3  # pieces are integrated in whole milliseconds (exact powers of one step)
MAX_CACHED = 4096


class CommandHistory:
    """The commands sent to ``B`` vehicles, each with its send time (controller clock).

    Parameters
    ----------
    n_runs : int
        ``B``.
    """

    def __init__(self, n_runs: int) -> None:
        self.n_runs = n_runs
        self._t_s: deque[float] = deque(maxlen=MAX_HISTORY)
        self._cmd: deque[FloatArray] = deque(maxlen=MAX_HISTORY)

    def __len__(self) -> int:
        return len(self._t_s)

    def record(
        self, t_s: float, phi_c: FloatArray, theta_c: FloatArray, thrust_cmd: FloatArray
    ) -> None:
        """A command sent at ``t_s``: angles ``(B,)`` rad and model-frame ``T_d`` ``(B,)``."""
        if self._t_s and t_s < self._t_s[-1]:
            raise ValueError(f"command at t={t_s} s is older than the last ({self._t_s[-1]} s)")
        self._t_s.append(t_s)
        self._cmd.append(np.column_stack([phi_c, theta_c, thrust_cmd]).astype(np.float64))

    def pieces(
        self, t0_s: float, t1_s: float, cmd_delay_s: float
    ) -> list[tuple[float, FloatArray | None]]:
        """The commands in force at the vehicle over ``[t0_s, t1_s]``, as (duration, command).

        The command in force at ``s`` is the latest one sent at or before ``s -
        cmd_delay_s``; ``None`` where no recorded command had arrived yet (the state's
        own commanded angles and thrust stay). Durations sum to ``t1_s - t0_s``.
        """
        arrivals = [t + cmd_delay_s for t in self._t_s]
        out: list[tuple[float, FloatArray | None]] = []
        s = t0_s
        while s < t1_s - _EPS_S:
            in_force = [i for i, a in enumerate(arrivals) if a <= s + _EPS_S]
            later = [a for a in arrivals if a > s + _EPS_S]
            end = min([t1_s, *later])
            out.append((end - s, self._cmd[in_force[-1]] if in_force else None))
            s = end
        return out


class DelayPredictor:
    """Integrates the linear model over the delay window (transitions cached per duration).

    Parameters
    ----------
    vehicle : VehicleParams
    """

    def __init__(self, vehicle: VehicleParams) -> None:
        a, b = continuous_model(vehicle)
        # x -> [x, T_d]: one augmented step of QUANTUM_S with T_d held (exact ZOH)
        ad, bd = discretize_zoh(a, b, QUANTUM_S)
        self._step = np.eye(NX + 1)
        self._step[:NX, :NX], self._step[:NX, NX] = ad, bd[:, U_THRUST]
        self._zoh: dict[int, tuple[FloatArray, FloatArray]] = {}

    def _transition(self, n_quanta: int) -> tuple[FloatArray, FloatArray]:
        """``(Ad, Bd[:, T_d])`` over ``n_quanta * QUANTUM_S`` (powers of the exact step)."""
        hit = self._zoh.get(n_quanta)
        if hit is None:
            m = np.linalg.matrix_power(self._step, n_quanta)
            hit = (np.ascontiguousarray(m[:NX, :NX]), m[:NX, NX].copy())
            if len(self._zoh) < MAX_CACHED:
                self._zoh[n_quanta] = hit
        return hit

    def predict(self, x: FloatArray, pieces: list[tuple[float, FloatArray | None]]) -> FloatArray:
        """``x`` (B, 11) carried through ``pieces`` (:meth:`CommandHistory.pieces`).

        In a piece with a command, ``phi_c, theta_c`` are set to it and ``T_d`` is its
        thrust; in a piece without one, the state's ``phi_c, theta_c`` are held and
        ``T_d`` is the state's ``T`` (no change asked). Durations are rounded to whole
        ``QUANTUM_S``. Returns a new array.
        """
        out = np.array(x, dtype=np.float64, copy=True)
        if out.ndim != 2 or out.shape[1] != NX:
            raise ValueError(f"x must have shape (B, {NX}), got {out.shape}")
        for h_s, cmd in pieces:
            n_quanta = round(h_s / QUANTUM_S) if math.isfinite(h_s) else 0
            if n_quanta <= 0:
                continue
            ad, bd_t = self._transition(n_quanta)
            if cmd is None:
                t_d = out[:, 2].copy()
            else:
                out[:, PHI_C], out[:, THETA_C] = cmd[:, 0], cmd[:, 1]
                t_d = cmd[:, 2]
            out = out @ ad.T + t_d[:, None] * bd_t[None, :]
        return out


def predict_state(
    x: FloatArray,
    history: CommandHistory,
    t_s: float,
    obs_age_s: float,
    cmd_delay_s: float,
    predictor: DelayPredictor,
) -> FloatArray:
    """The state at ``t_s + cmd_delay_s`` from an observation of age ``obs_age_s``. (batch)

    Parameters
    ----------
    x : ndarray, shape (B, 11)
        The state as observed (it describes the vehicle at ``t_s - obs_age_s``).
    history : CommandHistory
        The commands sent before ``t_s``.
    t_s : float
        Controller time now.
    obs_age_s, cmd_delay_s : float
        Downlink and uplink delays, >= 0.

    Returns
    -------
    ndarray, shape (B, 11)
        ``x`` itself (a copy) when both delays are zero.
    """
    if not (obs_age_s >= 0.0 and cmd_delay_s >= 0.0):
        raise ValueError(f"delays must be >= 0, got {obs_age_s!r}, {cmd_delay_s!r}")
    pieces = history.pieces(t_s - obs_age_s, t_s + cmd_delay_s, cmd_delay_s)
    return predictor.predict(x, pieces)


class DelayCompensator:
    """A batch's command history and predictor: what the tracking cycle holds.

    Parameters
    ----------
    n_runs : int
    vehicle : VehicleParams
    """

    def __init__(self, n_runs: int, vehicle: VehicleParams) -> None:
        self.history = CommandHistory(n_runs)
        self._predictor = DelayPredictor(vehicle)

    def state_at_action(
        self, x: FloatArray, t_s: float, obs_age_s: float, cmd_delay_s: float
    ) -> FloatArray:
        """``x`` carried to ``t_s + cmd_delay_s``; its ``T``, ``phi_c``, ``theta_c`` kept.

        ``T`` is the controller's own estimate, its response to the thrust commanded
        until ``t_s``, which with a constant uplink delay is the vehicle's ``T`` at
        ``t_s + cmd_delay_s``; ``phi_c, theta_c`` are the latest command, the one in
        force then.
        """
        if obs_age_s == 0.0 and cmd_delay_s == 0.0:
            return x
        if not (0.0 <= obs_age_s < math.inf and 0.0 <= cmd_delay_s < math.inf):
            raise InputError(f"link delays must be finite and >= 0: {obs_age_s!r}, {cmd_delay_s!r}")
        out = predict_state(x, self.history, t_s, obs_age_s, cmd_delay_s, self._predictor)
        out[:, 2], out[:, PHI_C], out[:, THETA_C] = x[:, 2], x[:, PHI_C], x[:, THETA_C]
        return out
