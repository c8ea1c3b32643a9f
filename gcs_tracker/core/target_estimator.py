"""Per-target state from GPS fixes: latest position, speed, course and accumulators.

Each fix updates the accumulators of eq. 2.4-2.6 for ground speed, course over ground
and the two accelerations obtained by first-order finite differences (section 2.1):

- longitudinal ``a_lon = (v_k - v_{k-1}) / dt``,
- lateral ``a_lat = v_mid * wrap(psi_k - psi_{k-1}) / dt`` with ``v_mid`` the mean
  of the two speeds (the centred speed of the interval; the course difference is
  angle-wrapped so crossing north is a small turn).

Speed and course missing from a fix are derived from the displacement since the
previous fix. Below ``min_speed_m_s`` the course is GPS noise: it is held (not
updated, not accumulated) and the lateral acceleration counts as zero.

Course ``psi`` is measured clockwise from north, so ``xdot = v sin psi`` (east) and
``ydot = v cos psi`` (north), as in eq. 2.1-2.2.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from gcs_tracker.core.accumulators import Accumulator, CircularAccumulator, wrap_2pi, wrap_pi
from gcs_tracker.core.params import EstimatorParams
from gcs_tracker.errors import InputError

FloatArray = npt.NDArray[np.float64]

#: standard deviation given to psi0 when a target's course is still unknown (uniform-ish)
UNKNOWN_COURSE_STD_RAD = math.pi


def _frozen_pos(pos_m: npt.ArrayLike) -> FloatArray:
    pos = np.array(pos_m, dtype=np.float64)
    if pos.shape != (2,):
        raise InputError(f"pos_m must have shape (2,) (east, north), got {pos.shape}")
    if not (math.isfinite(pos[0]) and math.isfinite(pos[1])):
        raise InputError(f"pos_m must be finite, got {pos.tolist()}")
    pos.flags.writeable = False
    return pos


def _check_fix(
    t_s: float, speed_m_s: float | None, cog_rad: float | None
) -> tuple[float, float | None, float | None]:
    t = float(t_s)
    if not math.isfinite(t):
        raise InputError(f"fix time must be finite, got {t_s!r}")
    speed = None if speed_m_s is None else float(speed_m_s)
    if speed is not None and not (math.isfinite(speed) and speed >= 0.0):
        raise InputError(f"speed_m_s must be finite and >= 0, got {speed_m_s!r}")
    cog = None if cog_rad is None else float(cog_rad)
    if cog is not None and not math.isfinite(cog):
        raise InputError(f"cog_rad must be finite, got {cog_rad!r}")
    return t, speed, cog


@dataclass(frozen=True)
class TargetEstimate:
    """What is known about one target after its latest fix.

    Attributes
    ----------
    t_s : float
        GPS time of the latest fix.
    pos_m : ndarray, shape (2,)
        Latest position (east, north) in the local plane; read-only.
    speed_m_s, cog_rad : float
        Latest ground speed and course over ground (clockwise from north, [0, 2 pi));
        always finite: 0.0 while unknown (see ``speed_known``, ``course_known``).
    speed_acc, course_acc, a_lon_acc, a_lat_acc
        Accumulators (eq. 2.4-2.6) of speed, course, longitudinal and lateral
        acceleration.
    n_fixes : int
        Fixes accepted so far.
    speed_known, course_known : bool
        False until a speed / course has been measured or derived (a first fix without
        speed or course leaves them unknown).
    """

    t_s: float
    pos_m: FloatArray
    speed_m_s: float
    cog_rad: float
    speed_acc: Accumulator
    course_acc: CircularAccumulator
    a_lon_acc: Accumulator
    a_lat_acc: Accumulator
    n_fixes: int
    speed_known: bool
    course_known: bool


def new_estimate(
    t_s: float,
    pos_m: npt.ArrayLike,
    speed_m_s: float | None,
    cog_rad: float | None,
    params: EstimatorParams,
) -> TargetEstimate:
    """Start a target's estimate from its first fix.

    Raises
    ------
    InputError
        For non-finite values, a negative speed or a position not of shape (2,).
    """
    t, speed, cog = _check_fix(t_s, speed_m_s, cog_rad)
    pos = _frozen_pos(pos_m)
    n = params.window_n
    speed_acc = Accumulator(n)
    course_acc = CircularAccumulator(n)
    if speed is not None:
        speed_acc = speed_acc.push(speed)
    # a course measured while (nearly) stationary is noise: leave it unknown
    course_known = cog is not None and speed is not None and speed >= params.min_speed_m_s
    if course_known and cog is not None:
        course_acc = course_acc.push(cog)
    return TargetEstimate(
        t_s=t,
        pos_m=pos,
        speed_m_s=0.0 if speed is None else speed,
        cog_rad=wrap_2pi(cog) if (course_known and cog is not None) else 0.0,
        speed_acc=speed_acc,
        course_acc=course_acc,
        a_lon_acc=Accumulator(n),
        a_lat_acc=Accumulator(n),
        n_fixes=1,
        speed_known=speed is not None,
        course_known=course_known,
    )


def update_estimate(
    est: TargetEstimate,
    t_s: float,
    pos_m: npt.ArrayLike,
    speed_m_s: float | None,
    cog_rad: float | None,
    params: EstimatorParams,
) -> TargetEstimate:
    """Fold one new fix into ``est`` and return the new estimate (``est`` is unchanged).

    Parameters
    ----------
    est : TargetEstimate
        The estimate after the previous fix.
    t_s : float
        GPS time of the new fix; must be newer than ``est.t_s``.
    pos_m : array_like, shape (2,)
        Position (east, north) in metres.
    speed_m_s, cog_rad : float or None
        Measured ground speed and course; ``None`` derives them from the displacement.
    params : EstimatorParams

    Raises
    ------
    InputError
        For a fix not newer than ``est.t_s``, non-finite values or a negative speed.
    """
    t, speed, cog = _check_fix(t_s, speed_m_s, cog_rad)
    pos = _frozen_pos(pos_m)
    dt = t - est.t_s
    if not dt > 0.0:
        raise InputError(f"fix at t={t!r} s is not newer than the previous fix at t={est.t_s!r} s")

    disp = pos - est.pos_m
    if speed is None:
        speed = float(math.hypot(disp[0], disp[1]) / dt)
    moving = speed >= params.min_speed_m_s
    if moving and cog is None:
        cog = math.atan2(disp[0], disp[1])  # clockwise from north: atan2(east, north)
    course_updated = moving and cog is not None
    new_cog = wrap_2pi(cog) if (course_updated and cog is not None) else est.cog_rad

    a_lon_acc = est.a_lon_acc
    if est.speed_known:
        a_lon_acc = a_lon_acc.push((speed - est.speed_m_s) / dt)  # finite difference of v

    a_lat_acc = est.a_lat_acc
    if est.speed_known and est.course_known:
        prev_moving = est.speed_m_s >= params.min_speed_m_s
        if course_updated and prev_moving:
            v_mid = 0.5 * (speed + est.speed_m_s)
            # a_lat = v * dpsi/dt, angle-wrapped difference
            a_lat_acc = a_lat_acc.push(v_mid * wrap_pi(new_cog - est.cog_rad) / dt)
        else:
            a_lat_acc = a_lat_acc.push(0.0)  # stopped or starting: no meaningful turn

    course_acc = est.course_acc.push(new_cog) if course_updated else est.course_acc
    return TargetEstimate(
        t_s=t,
        pos_m=pos,
        speed_m_s=speed,
        cog_rad=new_cog,
        speed_acc=est.speed_acc.push(speed),
        course_acc=course_acc,
        a_lon_acc=a_lon_acc,
        a_lat_acc=a_lat_acc,
        n_fixes=est.n_fixes + 1,
        speed_known=True,
        course_known=est.course_known or course_updated,
    )


@dataclass(frozen=True)
class ParticleInputs:
    """Per-target inputs of the particle predictor (eq. 2.1-2.3).

    Attributes
    ----------
    pos_m : ndarray, shape (T, 2)
        Position (east, north) at the latest fix.
    t_fix_s : ndarray, shape (T,)
        Time of the latest fix.
    mean, std : ndarray, shape (T, 4)
        Gaussian means and standard deviations of (a_lat, a_lon, v0, psi0).
    """

    pos_m: FloatArray
    t_fix_s: FloatArray
    mean: FloatArray
    std: FloatArray

    def __post_init__(self) -> None:
        n_t = self.t_fix_s.shape[0] if self.t_fix_s.ndim == 1 else -1
        shapes = {
            "pos_m": (self.pos_m.shape, (n_t, 2)),
            "t_fix_s": (self.t_fix_s.shape, (n_t,)),
            "mean": (self.mean.shape, (n_t, 4)),
            "std": (self.std.shape, (n_t, 4)),
        }
        for name, (got, want) in shapes.items():
            if got != want:
                raise InputError(f"ParticleInputs.{name} has shape {got}, expected {want}")
        for name in ("pos_m", "t_fix_s", "mean", "std"):
            if not np.all(np.isfinite(getattr(self, name))):
                raise InputError(f"ParticleInputs.{name} must be finite")
        if np.any(self.std < 0.0):
            raise InputError("ParticleInputs.std must be >= 0")

    @property
    def n_targets(self) -> int:
        """T, the number of targets."""
        return int(self.t_fix_s.shape[0])


def stack_estimates(ests: Sequence[TargetEstimate]) -> ParticleInputs:
    """Stack estimates into the arrays the particle predictor samples from.

    Means: accumulator means of a_lat and a_lon, the latest measured speed and course.
    Standard deviations: the accumulators' (eq. 2.6); ``pi`` for a course not yet known.
    """
    n_t = len(ests)
    pos = np.zeros((n_t, 2))
    t_fix = np.zeros(n_t)
    mean = np.zeros((n_t, 4))
    std = np.zeros((n_t, 4))
    for i, e in enumerate(ests):
        pos[i] = e.pos_m
        t_fix[i] = e.t_s
        mean[i] = (e.a_lat_acc.mean, e.a_lon_acc.mean, e.speed_m_s, e.cog_rad)
        psi_std = e.course_acc.std if e.course_known else UNKNOWN_COURSE_STD_RAD
        std[i] = (e.a_lat_acc.std, e.a_lon_acc.std, e.speed_acc.std, psi_std)
    return ParticleInputs(pos_m=pos, t_fix_s=t_fix, mean=mean, std=std)
