"""Nonlinear hexcopter truth model, batch-vectorised over a leading runs dimension.

This is the *plant* the trackers are tested against, deliberately separate from the
controller's linear model (eq. 2.9-2.20 of the paper). Conventions are MAVLink's:
positions and velocities in NED (north, east, down) metres; aerospace Euler angles
roll / pitch / yaw (Z-Y-X, roll positive right wing down, pitch positive nose up,
yaw 0 = north); thrust normalised 0..1 as in SET_ATTITUDE_TARGET.

Model (per run; every array carries a leading batch dimension ``B``)::

    attitude:  d(angle)/dt = clip(k_att * (angle_cmd - angle), +-rate_max)    (Table 3.1)
    thrust:    d(thrust01)/dt = k_T * (thrust01_cmd - thrust01)                (Table 3.1)
    velocity:  dv/dt = R(roll, pitch, yaw) [0, 0, -thrust01 * TW * g]^T + [0, 0, g]^T
                       - D (v - w)                              (eq. 3.1, physical units)

with ``k_att = 5 1/s``, ``rate_max = 90 deg/s``, commanded tilt limited to 45 deg,
``k_T = 2 1/s``, thrust-to-weight ratio ``TW = 2`` (thrust01 = 0.5 hovers),
``D = diag(c_d, c_d, c_dz)``, ``c_d = g tan(45 deg) / 22 m/s`` (a 22 m/s terminal speed
at 45 deg of lean while holding altitude; eq. 3.2 in physical units, docs/MODEL.md,
"Linear vehicle model") and ``c_dz = 0.06 g`` in 1/s; ``w`` is the wind (air-relative drag).

Integration, exact where the model allows it:

* the rate-limited first-order lags of roll, pitch (and yaw) have a piecewise closed
  form (a linear slew at ``rate_max`` until the error falls to ``rate_max / k_att``,
  then an exponential), used as is; the thrust lag is an exact exponential;
* the velocity equation is linear with constant coefficients given the specific force,
  so it is integrated by an exponential integrator (ETD) with the specific force
  interpolated quadratically through its values at the start, middle and end of the
  step. This is third-order accurate in the forcing and unconditionally stable in the
  drag, which at dt = 0.1 s matches a tight-tolerance ODE solve to millimetres.

Ground: altitude 0 (``pos_ned_m[:, 2] == 0``) is the ground. A run on the ground whose
net vertical force over the step does not lift it stays put with zero velocity; a run
that would sink below the ground is stopped on it (downward velocity removed).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from sim_vehicle.errors import ParamError, StateError

FloatArray = NDArray[np.float64]

G_M_S2 = 9.80665


@dataclass(frozen=True)
class HexParams:
    """Hexcopter truth-model parameters; defaults are the paper's Table 3.1.

    The Table's "time constants" 5 and 2 are rates in 1/s (docs/MODEL.md); drag is in
    physical units (1/s) so that accelerations are in m/s^2.
    """

    att_rate_per_s: float = 5.0  # tau_phi = tau_theta, a rate (time constant 0.2 s)
    rate_max_rad_s: float = math.radians(90.0)  # |phi_dot|, |theta_dot| max
    tilt_max_rad: float = math.radians(45.0)  # |phi|, |theta| max, and total lean
    limit_total_lean: bool = True  # also cap the total lean angle (safer reading, notes)
    yaw_rate_per_s: float = 2.0  # yaw lag (not in Table 3.1; yaw is held in the paper)
    yaw_rate_max_rad_s: float = math.radians(45.0)
    thrust_rate_per_s: float = 2.0  # tau_T, a rate (time constant 0.5 s)
    thrust01_min: float = 0.1  # T = -0.8 with thrust01 = (1 + T) / 2 (Table 3.1 footnote)
    thrust01_max: float = 1.0  # T = +1
    thrust_to_weight: float = 2.0  # full thrust is 2 g, so thrust01 = 0.5 hovers (--hover-thrust)
    v_max_m_s: float = 22.0  # terminal horizontal speed at tilt_max
    c_dz_g: float = 0.06  # the paper's c_dz, per m/s in units of g
    g_m_s2: float = G_M_S2

    def __post_init__(self) -> None:
        positive = (
            "att_rate_per_s",
            "rate_max_rad_s",
            "yaw_rate_per_s",
            "yaw_rate_max_rad_s",
            "thrust_rate_per_s",
            "thrust_to_weight",
            "v_max_m_s",
            "c_dz_g",
            "g_m_s2",
        )
        for name in positive:
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ParamError(f"HexParams.{name} must be finite and > 0, got {value!r}")
        if not 0.0 < self.tilt_max_rad < math.pi / 2:
            raise ParamError(
                f"HexParams.tilt_max_rad must be in (0, pi/2), got {self.tilt_max_rad!r}"
            )
        if not 0.0 <= self.thrust01_min < self.thrust01_max <= 1.0:
            raise ParamError(
                "HexParams thrust limits must satisfy 0 <= thrust01_min < thrust01_max <= 1, "
                f"got {self.thrust01_min!r}, {self.thrust01_max!r}"
            )

    @property
    def c_d_per_s(self) -> float:
        """Horizontal linear drag in 1/s: eq. 3.2 in physical units, g tan(tilt_max) / v_max."""
        return self.g_m_s2 * math.tan(self.tilt_max_rad) / self.v_max_m_s

    @property
    def c_dz_per_s(self) -> float:
        """Vertical linear drag in 1/s: the paper's 0.06 times g."""
        return self.g_m_s2 * self.c_dz_g

    @property
    def hover_thrust01(self) -> float:
        """Normalised thrust that balances gravity when level (0.5 for TW = 2)."""
        return 1.0 / self.thrust_to_weight


@dataclass(frozen=True)
class HexState:
    """State of ``B`` independent vehicles (NED, aerospace Euler angles).

    Attributes
    ----------
    pos_ned_m : ndarray, shape (B, 3)
        North, east, down position in metres; ``-pos_ned_m[:, 2]`` is altitude above ground.
    vel_ned_m_s : ndarray, shape (B, 3)
        Velocity over ground, NED, m/s.
    roll_rad, pitch_rad, yaw_rad : ndarray, shape (B,)
        Z-Y-X Euler angles as MAVLink ATTITUDE reports them.
    thrust01 : ndarray, shape (B,)
        Actual normalised collective thrust, 0..1 (``thrust_to_weight`` g at 1).
    """

    pos_ned_m: FloatArray
    vel_ned_m_s: FloatArray
    roll_rad: FloatArray
    pitch_rad: FloatArray
    yaw_rad: FloatArray
    thrust01: FloatArray

    def __post_init__(self) -> None:
        pos = self.pos_ned_m
        if pos.ndim != 2 or pos.shape[1] != 3:
            raise StateError(f"pos_ned_m must have shape (B, 3), got {pos.shape}")
        b = pos.shape[0]
        if self.vel_ned_m_s.shape != (b, 3):
            raise StateError(f"vel_ned_m_s must have shape ({b}, 3), got {self.vel_ned_m_s.shape}")
        for name in ("roll_rad", "pitch_rad", "yaw_rad", "thrust01"):
            shape = getattr(self, name).shape
            if shape != (b,):
                raise StateError(f"{name} must have shape ({b},), got {shape}")

    @property
    def batch(self) -> int:
        """Number of runs ``B``."""
        return int(self.pos_ned_m.shape[0])

    @property
    def alt_m(self) -> FloatArray:
        """Altitude above ground, shape (B,)."""
        return -self.pos_ned_m[:, 2]


def hover_state(batch: int, alt_m: ArrayLike, params: HexParams | None = None) -> HexState:
    """Vehicles at rest, level, yaw 0, at hover thrust, at altitude ``alt_m``.

    Parameters
    ----------
    batch : int
        Number of runs ``B`` (>= 1).
    alt_m : float or array_like, shape (B,)
        Altitude above ground (>= 0); 0 puts the vehicles on the ground.
    params : HexParams, optional
        Used for the hover thrust (default ``HexParams()``).

    Examples
    --------
    >>> s = hover_state(2, 10.0)
    >>> s.pos_ned_m[:, 2].tolist(), s.thrust01.tolist()
    ([-10.0, -10.0], [0.5, 0.5])
    """
    p = params if params is not None else HexParams()
    if batch < 1:
        raise StateError(f"batch must be >= 1, got {batch}")
    alt = np.broadcast_to(np.asarray(alt_m, dtype=np.float64), (batch,))
    if not np.all(np.isfinite(alt)) or np.any(alt < 0.0):
        raise StateError("alt_m must be finite and >= 0")
    pos = np.zeros((batch, 3))
    pos[:, 2] = -alt
    zeros = np.zeros(batch)
    return HexState(
        pos_ned_m=pos,
        vel_ned_m_s=np.zeros((batch, 3)),
        roll_rad=zeros.copy(),
        pitch_rad=zeros.copy(),
        yaw_rad=zeros.copy(),
        thrust01=np.full(batch, p.hover_thrust01),
    )


def thrust_axis_ned(roll_rad: FloatArray, pitch_rad: FloatArray, yaw_rad: FloatArray) -> FloatArray:
    """Unit vector of the thrust (body -z axis) in NED, full Z-Y-X rotation.

    Parameters
    ----------
    roll_rad, pitch_rad, yaw_rad : ndarray, shape (...,), broadcastable

    Returns
    -------
    ndarray, shape (..., 3)
        ``-R[:, 2]`` with ``R = Rz(yaw) Ry(pitch) Rx(roll)`` (body to NED). Level gives
        (0, 0, -1); positive roll at yaw 0 tips it east, positive pitch south.
    """
    cr, sr = np.cos(roll_rad), np.sin(roll_rad)
    cp, sp = np.cos(pitch_rad), np.sin(pitch_rad)
    cy, sy = np.cos(yaw_rad), np.sin(yaw_rad)
    spcr = sp * cr
    return np.stack((-(cy * spcr + sy * sr), -(sy * spcr - cy * sr), -(cp * cr)), axis=-1)


def limit_attitude_command(
    roll_cmd_rad: FloatArray, pitch_cmd_rad: FloatArray, params: HexParams
) -> tuple[FloatArray, FloatArray]:
    """Clamp roll and pitch commands to ``tilt_max`` each and (optionally) in total lean.

    The total lean (angle between the thrust axis and the vertical, ``acos(cos r cos p)``)
    is capped by shrinking the horizontal part of the thrust axis along its own direction,
    which keeps the direction of the commanded acceleration.

    Returns
    -------
    roll_rad, pitch_rad : ndarray, shape (B,)
    """
    lim = params.tilt_max_rad
    roll = np.clip(roll_cmd_rad, -lim, lim)
    pitch = np.clip(pitch_cmd_rad, -lim, lim)
    if not params.limit_total_lean:
        return roll, pitch
    # Thrust axis (up to sign) at yaw 0: n = (sin p cos r, -sin r, cos p cos r).
    cr = np.cos(roll)
    nx = np.sin(pitch) * cr
    ny = -np.sin(roll)
    h = np.hypot(nx, ny)  # sin(total lean)
    s_max = math.sin(lim)
    too_much = h > s_max
    if not np.any(too_much):
        return roll, pitch
    scale = np.where(too_much, s_max / np.maximum(h, 1e-300), 1.0)
    nx, ny = nx * scale, ny * scale
    nz = np.sqrt(np.maximum(1.0 - nx * nx - ny * ny, 0.0))
    return np.arcsin(-ny), np.arctan2(nx, nz)


def _rate_limited_lag(
    x: FloatArray, cmd: FloatArray, rate_per_s: float, max_rate: float, dt_s: FloatArray
) -> FloatArray:
    """Exact solution of dx/dt = clip(k (cmd - x), +-max_rate) after ``dt_s`` (broadcast)."""
    e = cmd - x
    ae = np.abs(e)
    knee = max_rate / rate_per_s  # error below which the lag is not rate-limited
    t_slew = np.maximum((ae - knee) / max_rate, 0.0)  # time spent slewing at max_rate
    ae_new = np.where(
        t_slew >= dt_s,
        ae - max_rate * dt_s,
        np.minimum(ae, knee) * np.exp(-rate_per_s * np.maximum(dt_s - t_slew, 0.0)),
    )
    return np.asarray(cmd - np.sign(e) * ae_new, dtype=np.float64)


def _wrap_pi(a: FloatArray) -> FloatArray:
    return np.asarray((a + np.pi) % (2.0 * np.pi) - np.pi, dtype=np.float64)


@functools.lru_cache(maxsize=16)  # a session steps with one h and one drag
def _phi_functions(z: float) -> tuple[float, float, float, float, float]:
    """exp(-z) and phi_1..phi_4 at -z (ETD weights), accurate for every z >= 0."""
    x = -z
    if abs(x) < 1.0:
        # phi_k(x) = sum_j x^j / (j + k)!: 20 terms leave an error below 1e-19 for |x| < 1.
        out = []
        for k in range(1, 5):
            term = 1.0 / math.factorial(k)
            acc = term
            for j in range(1, 21):
                term *= x / (j + k)
                acc += term
            out.append(acc)
        return math.exp(x), out[0], out[1], out[2], out[3]
    e = math.exp(x)
    p1 = (e - 1.0) / x  # phi_{k+1}(x) = (phi_k(x) - 1/k!) / x; loses < 20 ulp for |x| >= 1
    p2 = (p1 - 1.0) / x
    p3 = (p2 - 0.5) / x
    p4 = (p3 - 1.0 / 6.0) / x
    return e, p1, p2, p3, p4


_COMMAND_NAMES = ("roll_cmd_rad", "pitch_cmd_rad", "thrust01_cmd")


def _command_block(values: tuple[ArrayLike, ArrayLike, ArrayLike], batch: int) -> FloatArray:
    """Roll, pitch and thrust commands as one validated (3, B) array."""
    out = np.empty((3, batch))
    for i, value in enumerate(values):
        arr = np.asarray(value, dtype=np.float64)
        if arr.shape not in ((), (batch,)):
            raise StateError(
                f"{_COMMAND_NAMES[i]} must be a scalar or shape ({batch},), got {arr.shape}"
            )
        out[i] = arr
    finite = np.isfinite(out)
    if not finite.all():
        bad = [_COMMAND_NAMES[i] for i in range(3) if not finite[i].all()]
        raise StateError(f"{', '.join(bad)} must be finite")
    return out


def _specific_force(
    roll: FloatArray,
    pitch: FloatArray,
    cos_yaw: FloatArray,
    sin_yaw: FloatArray,
    thrust01: FloatArray,
    params: HexParams,
) -> FloatArray:
    """Thrust plus gravity per unit mass, NED m/s^2, component-major: shape (3, *roll.shape).

    Component-major (3, ..., B) keeps numpy's inner loops long (over the runs); the same
    maths as :func:`thrust_axis_ned` times the thrust, plus gravity.
    """
    cr, sr = np.cos(roll), np.sin(roll)
    spcr = np.sin(pitch) * cr
    force = thrust01 * (params.thrust_to_weight * params.g_m_s2)
    out = np.empty((3, *np.shape(roll)))
    out[0] = -(cos_yaw * spcr + sin_yaw * sr) * force
    out[1] = -(sin_yaw * spcr - cos_yaw * sr) * force
    out[2] = params.g_m_s2 - np.cos(pitch) * cr * force
    return out


def step(
    state: HexState,
    roll_cmd_rad: ArrayLike,
    pitch_cmd_rad: ArrayLike,
    thrust01_cmd: ArrayLike,
    dt_s: float,
    params: HexParams | None = None,
    wind_ned_m_s: ArrayLike | None = None,
    yaw_cmd_rad: ArrayLike | None = None,
) -> HexState:
    """Advance every run by ``dt_s`` with the commands held over the step (zero-order hold).

    Parameters
    ----------
    state : HexState
        Batch of ``B`` vehicles.
    roll_cmd_rad, pitch_cmd_rad : float or array_like, shape (B,)
        Commanded Euler angles; clamped to ``tilt_max`` (and the total-lean limit).
    thrust01_cmd : float or array_like, shape (B,)
        Commanded normalised thrust; clamped to ``[thrust01_min, thrust01_max]``.
    dt_s : float
        Step length (> 0); the integration is stable and accurate at 0.1 s.
    params : HexParams, optional
        Default ``HexParams()``.
    wind_ned_m_s : array_like, shape (3,) or (B, 3), optional
        Wind velocity (where the air goes), held over the step; drag acts on v - wind.
    yaw_cmd_rad : float or array_like, shape (B,), optional
        Commanded yaw; ``None`` holds the current yaw.

    Returns
    -------
    HexState
        The state at ``t + dt_s`` (new arrays; the input is not modified).

    Examples
    --------
    >>> s = step(hover_state(1, 10.0), 0.0, 0.0, 0.5, 0.1)
    >>> bool(np.allclose(s.pos_ned_m, [[0.0, 0.0, -10.0]]))
    True
    """
    p = params if params is not None else HexParams()
    h = float(dt_s)
    if not (math.isfinite(h) and h > 0.0):
        raise StateError(f"dt_s must be finite and > 0, got {dt_s!r}")
    b = state.batch
    cmd = _command_block((roll_cmd_rad, pitch_cmd_rad, thrust01_cmd), b)
    roll_c, pitch_c = limit_attitude_command(cmd[0], cmd[1], p)
    thrust_c = np.clip(cmd[2], p.thrust01_min, p.thrust01_max)
    if wind_ned_m_s is None:
        wind = np.zeros(3)
    else:
        wind = np.asarray(wind_ned_m_s, dtype=np.float64)
        if wind.shape not in ((3,), (b, 3)) or not np.all(np.isfinite(wind)):
            raise StateError(
                f"wind_ned_m_s must be finite with shape (3,) or ({b}, 3), got {wind.shape}"
            )

    # Attitude and thrust at s = h/2 and s = h, exact (rate-limited) lags; shape (2, B).
    taus = np.array([[0.5 * h], [h]])
    att = _rate_limited_lag(
        np.stack((state.roll_rad, state.pitch_rad))[None],
        np.stack((roll_c, pitch_c))[None],
        p.att_rate_per_s,
        p.rate_max_rad_s,
        taus[..., None],
    )  # (2 times, 2 angles, B)
    thrust = thrust_c + (state.thrust01 - thrust_c) * np.exp(-p.thrust_rate_per_s * taus)
    roll3 = np.concatenate((state.roll_rad[None], att[:, 0]))  # s = 0, h/2, h: (3, B)
    pitch3 = np.concatenate((state.pitch_rad[None], att[:, 1]))
    thrust3 = np.concatenate((state.thrust01[None], thrust))
    if yaw_cmd_rad is None:
        yaw1 = state.yaw_rad.copy()
        cos_yaw, sin_yaw = np.cos(state.yaw_rad), np.sin(state.yaw_rad)  # (B,), held
    else:
        err = _wrap_pi(_command_block((yaw_cmd_rad, 0.0, 0.0), b)[0] - state.yaw_rad)
        yaw2 = _rate_limited_lag(
            state.yaw_rad, state.yaw_rad + err, p.yaw_rate_per_s, p.yaw_rate_max_rad_s, taus
        )
        yaw3 = np.concatenate((state.yaw_rad[None], yaw2))
        yaw1 = _wrap_pi(yaw2[1])
        cos_yaw, sin_yaw = np.cos(yaw3), np.sin(yaw3)

    # Specific force at s = 0, h/2, h in one evaluation: (3 components, 3 times, B).
    f = _specific_force(roll3, pitch3, cos_yaw, sin_yaw, thrust3, p)
    f0, fm, f1 = f[:, 0], f[:, 1], f[:, 2]  # (3, B) each
    # Forcing f(s) = f0 + k1 s + k2 s^2 through the three samples.
    k1 = (4.0 * fm - 3.0 * f0 - f1) / h
    k2 = 2.0 * (f0 - 2.0 * fm + f1) / (h * h)

    # du/ds = -c u + f(s), u = v - wind (eq. 3.1 with air-relative drag), c per axis:
    # u(h) = e^{-ch} u0 + h phi1 f0 + h^2 phi2 k1 + 2 h^3 phi3 k2, and its integral for p.
    wh, wz = _phi_functions(p.c_d_per_s * h), _phi_functions(p.c_dz_per_s * h)
    e, p1, p2, p3, p4 = (np.array([[a], [a], [c]]) for a, c in zip(wh, wz, strict=True))
    w = wind.reshape(-1, 3).T  # (3, 1) or (3, B)
    u0 = state.vel_ned_m_s.T - w
    vel1 = w + e * u0 + (h * p1) * f0 + (h * h * p2) * k1 + (2.0 * h**3 * p3) * k2
    pos1 = (
        state.pos_ned_m.T
        + w * h
        + (h * p1) * u0
        + (h * h * p2) * f0
        + (h**3 * p3) * k1
        + (2.0 * h**4 * p4) * k2
    )

    # Ground contact at altitude 0 (down = 0).
    net_down = (f0[2] + 4.0 * fm[2] + f1[2]) / 6.0  # Simpson mean of the net vertical force
    grounded = (state.pos_ned_m[:, 2] >= 0.0) & (net_down >= 0.0)
    if np.any(grounded):
        pos1[:, grounded] = state.pos_ned_m[grounded].T
        pos1[2, grounded] = 0.0
        vel1[:, grounded] = 0.0
    below = pos1[2] > 0.0
    if np.any(below):
        pos1[2, below] = 0.0
        vel1[2, below] = np.minimum(vel1[2, below], 0.0)

    return HexState(
        pos_ned_m=pos1.T,  # (B, 3) views of component-major arrays
        vel_ned_m_s=vel1.T,
        roll_rad=att[1, 0],
        pitch_rad=att[1, 1],
        yaw_rad=yaw1,
        thrust01=thrust[1],
    )
