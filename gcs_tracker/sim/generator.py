"""Synthetic walking, cycling and driving tracks from a seed.

So the project runs without data files, this module draws tracks whose speed and
turn statistics resemble the real traces (data/traces/MANIFEST.md): walkers at 1.2-2 m/s
with pauses, cyclists at 5-9 m/s with a few stops, cars below 18 m/s with stops at
junctions and sharp turns. The result is the same :class:`~gcs_tracker.sim.traces.Trace`
the readers return (kinematics by finite differences of the sampled positions).

Model (integrated at ``substep_s``, sampled every ``dt_s``):

- cruise speed per track drawn from the kind's range; around it an Ornstein-Uhlenbeck
  deviation (time constant ``speed_tau_s``, stationary std ``speed_sigma_m_s``);
- stops arrive as a Poisson process (``stop_rate_per_s``), last a uniform time;
- the speed follows its reference with a first-order lag, bounded accelerations;
- heading: an OU turn-rate wiggle plus discrete turns (Poisson ``turn_rate_per_s``)
  of a uniform angle, executed at the smaller of ``turn_rate_max_rad_s`` and
  ``a_lat_max / v`` (lateral acceleration limit).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from types import MappingProxyType

import numpy as np

from gcs_tracker.errors import TraceError
from gcs_tracker.sim.trace_cleaning import KINDS
from gcs_tracker.sim.traces import Trace, trace_from_positions


@dataclass(frozen=True)
class MotionProfile:
    """Speed and turn statistics of one kind of target (SI units, radians)."""

    cruise_m_s: tuple[float, float]  # uniform range of the per-track cruise speed
    speed_sigma_m_s: float
    speed_tau_s: float
    v_max_m_s: float
    accel_m_s2: float
    decel_m_s2: float
    stop_rate_per_s: float
    stop_s: tuple[float, float]
    wiggle_sigma_rad_s: float
    wiggle_tau_s: float
    turn_rate_per_s: float
    turn_angle_rad: tuple[float, float]
    turn_rate_max_rad_s: float
    a_lat_max_m_s2: float


PROFILES = MappingProxyType(
    {
        "walk": MotionProfile(
            cruise_m_s=(1.3, 1.9),
            speed_sigma_m_s=0.15,
            speed_tau_s=20.0,
            v_max_m_s=2.5,
            accel_m_s2=0.6,
            decel_m_s2=1.0,
            stop_rate_per_s=1.0 / 240.0,
            stop_s=(5.0, 30.0),
            wiggle_sigma_rad_s=math.radians(6.0),
            wiggle_tau_s=4.0,
            turn_rate_per_s=1.0 / 60.0,
            turn_angle_rad=(math.radians(30.0), math.radians(120.0)),
            turn_rate_max_rad_s=math.radians(30.0),
            a_lat_max_m_s2=1.0,
        ),
        "bike": MotionProfile(
            cruise_m_s=(5.5, 8.0),
            speed_sigma_m_s=1.0,
            speed_tau_s=30.0,
            v_max_m_s=13.0,
            accel_m_s2=0.8,
            decel_m_s2=2.0,
            stop_rate_per_s=1.0 / 600.0,
            stop_s=(5.0, 25.0),
            wiggle_sigma_rad_s=math.radians(3.0),
            wiggle_tau_s=5.0,
            turn_rate_per_s=1.0 / 120.0,
            turn_angle_rad=(math.radians(30.0), math.radians(100.0)),
            turn_rate_max_rad_s=math.radians(20.0),
            a_lat_max_m_s2=2.0,
        ),
        "car": MotionProfile(
            cruise_m_s=(9.0, 14.0),
            speed_sigma_m_s=1.5,
            speed_tau_s=30.0,
            v_max_m_s=17.5,
            accel_m_s2=2.0,
            decel_m_s2=3.0,
            stop_rate_per_s=1.0 / 120.0,
            stop_s=(8.0, 40.0),
            wiggle_sigma_rad_s=math.radians(1.5),
            wiggle_tau_s=5.0,
            turn_rate_per_s=1.0 / 60.0,
            turn_angle_rad=(math.radians(60.0), math.radians(100.0)),
            turn_rate_max_rad_s=math.radians(15.0),
            a_lat_max_m_s2=3.0,
        ),
    }
)


def generate_positions(
    profile: MotionProfile,
    duration_s: float,
    rng: np.random.Generator,
    dt_s: float = 1.0,
    substep_s: float = 0.1,
) -> tuple[np.ndarray, np.ndarray]:
    """Integrate the motion model; return ``t_s`` (n,) and east/north ``pos_m`` (n, 2).

    The track starts at the origin, at cruise speed, on a uniformly random course.
    """
    if not duration_s >= 2.0 * dt_s:
        raise TraceError(f"duration_s must be at least two steps, got {duration_s!r}")
    if not 0.0 < substep_s <= dt_s:
        raise TraceError("need 0 < substep_s <= dt_s")
    ratio = round(dt_s / substep_s)
    if abs(ratio * substep_s - dt_s) > 1e-9:
        raise TraceError("dt_s must be an integer multiple of substep_s")
    n_out = math.floor(duration_s / dt_s + 1e-9) + 1
    n_sub = (n_out - 1) * ratio
    h = substep_s
    cruise = rng.uniform(*profile.cruise_m_s)
    v = cruise
    psi = rng.uniform(0.0, 2.0 * math.pi)
    dev = 0.0  # OU speed deviation
    wiggle = 0.0  # OU turn rate
    stop_left = 0.0
    turn_left = 0.0  # signed remaining turn angle
    # exact OU discretisation: x <- a x + sigma sqrt(1 - a^2) w
    a_v = math.exp(-h / profile.speed_tau_s)
    a_w = math.exp(-h / profile.wiggle_tau_s)
    s_v = profile.speed_sigma_m_s * math.sqrt(1.0 - a_v * a_v)
    s_w = profile.wiggle_sigma_rad_s * math.sqrt(1.0 - a_w * a_w)
    p_stop = 1.0 - math.exp(-profile.stop_rate_per_s * h)
    p_turn = 1.0 - math.exp(-profile.turn_rate_per_s * h)
    pos = np.zeros((n_sub + 1, 2))
    x = y = 0.0
    for k in range(n_sub):
        dev = a_v * dev + s_v * rng.standard_normal()
        wiggle = a_w * wiggle + s_w * rng.standard_normal()
        if stop_left <= 0.0 and v > 0.5 * cruise and rng.random() < p_stop:
            stop_left = rng.uniform(*profile.stop_s)
        if turn_left == 0.0 and rng.random() < p_turn:
            turn_left = rng.uniform(*profile.turn_angle_rad) * rng.choice((-1.0, 1.0))
        v_ref = 0.0 if stop_left > 0.0 else min(max(cruise + dev, 0.3 * cruise), profile.v_max_m_s)
        dv = np.clip(v_ref - v, -profile.decel_m_s2 * h, profile.accel_m_s2 * h)
        v = max(0.0, v + float(dv))
        if stop_left > 0.0 and v == 0.0:
            stop_left -= h
        if v > 0.05:
            rate = min(profile.turn_rate_max_rad_s, profile.a_lat_max_m_s2 / max(v, 0.5))
            step = math.copysign(min(abs(turn_left), rate * h), turn_left)
            turn_left -= step
            if abs(turn_left) < 1e-12:
                turn_left = 0.0
            psi += step + wiggle * h
        # course 0 = north, clockwise: east = sin, north = cos
        x += v * math.sin(psi) * h
        y += v * math.cos(psi) * h
        pos[k + 1] = (x, y)
    t = dt_s * np.arange(n_out)
    return t, pos[::ratio]


def generate_trace(
    kind: str,
    duration_s: float,
    rng: np.random.Generator,
    dt_s: float = 1.0,
    pos_noise_m: float = 0.0,
    name: str | None = None,
) -> Trace:
    """A synthetic track of ``kind`` ("walk", "bike", "car") as a :class:`Trace`.

    Parameters
    ----------
    kind : str
    duration_s : float
        Length of the track; samples at ``0, dt, ..., <= duration_s``.
    rng : numpy.random.Generator
        The only source of randomness.
    dt_s : float
        Output grid step (the model integrates at 0.1 s or ``dt_s`` if smaller).
    pos_noise_m : float
        Optional white GPS-like noise (std per axis, metres) added to the positions
        before the kinematics are derived.
    name : str, optional
        ``source`` of the trace (default "synthetic:<kind>").
    """
    if kind not in PROFILES:
        raise TraceError(f"unknown target kind {kind!r}; expected one of {KINDS}")
    t, pos = generate_positions(PROFILES[kind], duration_s, rng, dt_s, min(0.1, dt_s))
    if pos_noise_m > 0.0:
        pos = pos + rng.normal(0.0, pos_noise_m, size=pos.shape)
    return trace_from_positions(kind, name or f"synthetic:{kind}", t, pos)
