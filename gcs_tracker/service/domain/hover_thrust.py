"""Hover-thrust estimate: the MAVLink thrust01 that balances gravity, from telemetry.

The core plans a non-dimensional thrust T with gravity removed (0 hovers) and has no
integral action; :mod:`gcs_tracker.frames` maps it to MAVLink as
``thrust01 = hover01 * (1 + T)``. A real airframe hovers at some ``hover01`` nobody
told us exactly (PX4's MPC_THR_HOVER, 0.3-0.6); a wrong one is a steady vertical force
the MPC reads as a disturbance it cannot cancel. This module estimates it, in the spirit
of PX4's hover-thrust estimator (a scalar Kalman filter of a slowly drifting constant).

Vertical model (z up, as the paper's eq. 2.10 row of z with the MAVLink thrust)::

    dv_up/dt = g * (thrust01 / hover01) * cos(roll) cos(pitch) - g - c_dz * g * v_up

so one sample measures ::

    hover01 = g * thrust01 * cos(roll) cos(pitch) / (dv_up/dt + g * (1 + c_dz * v_up))

``dv_up/dt`` is the finite difference of the telemetry's NED vertical velocity;
``thrust01`` is the commanded one passed through the vehicle's own thrust lag
(``thrust_rate_per_s``, Table 3.1's tau_T as a rate); acceleration, thrust, tilt and
speed are low-passed alike (``lpf_tau_s``), so they stay in step. The ratio feeds a
scalar Kalman filter (random-walk state, measurement noise scaled by the sample
interval so the telemetry rate does not change its confidence), rate-limited
(``max_rate_per_s``) and clipped to ``[min01, max01]``. Non-finite input is ignored and
counted; so are out-of-order samples, strong tilts, near-free-fall and innovations past
the gate. Pure: numpy-free arithmetic on floats, no I/O, time enters as arguments.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from gcs_tracker.frames import HOVER_THRUST01_MAX, HOVER_THRUST01_MIN

G_M_S2 = 9.80665

COUNTER_NAMES = (
    "samples",  # update() calls
    "updates",  # samples that moved the estimate
    "non_finite",  # a NaN / inf input: ignored
    "out_of_order",  # time not after the previous sample's: ignored
    "gaps",  # a gap longer than max_gap_s: the signals restarted
    "warming_up",  # within lpf_tau_s of a (re)start: filters only
    "tilted",  # cos(roll) cos(pitch) below min_vertical: no measurement
    "ill_conditioned",  # (a_up + g (1 + c_dz v)) / g below min_support: no measurement
    "gated",  # |measurement - estimate| above innovation_gate: rejected
    "rate_limited",  # the step was cut to max_rate_per_s
)


@dataclass(frozen=True)
class HoverThrustConfig:
    """Tuning of :class:`HoverThrustEstimator`; every field is validated.

    Parameters
    ----------
    initial01 : float
        Starting estimate (the configured ``vehicle.hover_thrust01``).
    min01, max01 : float
        Bounds of the estimate, within [0.1, 0.9].
    lpf_tau_s : float
        Time constant (s) of the first-order low-pass of acceleration, thrust and tilt.
    thrust_rate_per_s : float
        The vehicle's thrust lag as a rate (1/s); ``math.inf`` for none.
    c_dz_g : float
        Vertical linear drag in units of g per m/s (the paper's c_dz).
    initial_std : float
        Standard deviation of the starting estimate.
    process_std_per_sqrt_s : float
        Random-walk drift of the hover thrust (per sqrt(s)): battery sag, payload.
    meas_std_sqrt_s : float
        Noise of the ratio measurement as a density (sqrt(s)): a sample of interval dt
        has variance ``meas_std_sqrt_s**2 / dt``.
    max_rate_per_s : float
        The estimate moves at most this much per second.
    innovation_gate : float
        A measurement further than this from the estimate is rejected (counted).
    min_vertical : float
        No measurement while ``cos(roll) cos(pitch)`` is below this.
    min_support : float
        No measurement while the thrust needed is below this fraction of weight.
    max_gap_s : float
        A longer silence between samples restarts the finite difference and filters.
    """

    initial01: float = 0.5
    min01: float = HOVER_THRUST01_MIN
    max01: float = HOVER_THRUST01_MAX
    lpf_tau_s: float = 0.4
    thrust_rate_per_s: float = 2.0
    c_dz_g: float = 0.06
    initial_std: float = 0.1
    process_std_per_sqrt_s: float = 0.005
    meas_std_sqrt_s: float = 0.02
    max_rate_per_s: float = 0.05
    innovation_gate: float = 0.25
    min_vertical: float = 0.7
    min_support: float = 0.3
    max_gap_s: float = 0.5

    def __post_init__(self) -> None:
        for name in (
            "lpf_tau_s",
            "thrust_rate_per_s",
            "initial_std",
            "meas_std_sqrt_s",
            "max_rate_per_s",
            "innovation_gate",
            "max_gap_s",
        ):
            value = getattr(self, name)
            if not value > 0.0:  # NaN fails too; thrust_rate_per_s may be inf
                raise ValueError(f"HoverThrustConfig.{name} must be > 0, got {value!r}")
        for name in ("c_dz_g", "process_std_per_sqrt_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"HoverThrustConfig.{name} must be finite and >= 0, got {value!r}")
        if not HOVER_THRUST01_MIN <= self.min01 < self.max01 <= HOVER_THRUST01_MAX:
            raise ValueError(
                f"HoverThrustConfig bounds must satisfy {HOVER_THRUST01_MIN} <= min01 < max01"
                f" <= {HOVER_THRUST01_MAX}, got {self.min01!r}, {self.max01!r}"
            )
        if not self.min01 <= self.initial01 <= self.max01:
            raise ValueError(
                f"HoverThrustConfig.initial01 must be in [{self.min01}, {self.max01}],"
                f" got {self.initial01!r}"
            )
        if not 0.0 < self.min_vertical <= 1.0 or not 0.0 < self.min_support < 1.0:
            raise ValueError("HoverThrustConfig: min_vertical in (0, 1], min_support in (0, 1)")


@dataclass
class _Signals:
    """The previous sample and the low-passed signals since the last (re)start."""

    t_s: float
    v_up_m_s: float
    thrust01: float  # after the vehicle's thrust lag
    vertical: float
    since_start_s: float = 0.0
    acc_lp: float | None = None  # low-passed dv_up/dt, m/s^2
    thrust_lp: float = 0.0
    vertical_lp: float = 1.0
    v_lp: float = 0.0


@dataclass
class HoverThrustEstimator:
    """Scalar Kalman estimate of the hover thrust01 (see the module docstring).

    >>> est = HoverThrustEstimator(HoverThrustConfig(initial01=0.5))
    >>> est.estimate01
    0.5
    """

    config: HoverThrustConfig = field(default_factory=HoverThrustConfig)
    counters: dict[str, int] = field(default_factory=lambda: dict.fromkeys(COUNTER_NAMES, 0))
    _h: float = field(init=False)
    _p: float = field(init=False)
    _sig: _Signals | None = field(init=False, default=None)

    def __post_init__(self) -> None:
        self._h = float(self.config.initial01)
        self._p = self.config.initial_std**2

    @property
    def estimate01(self) -> float:
        """The current hover thrust01, always within ``[min01, max01]``."""
        return self._h

    def restart(self) -> None:
        """Forget the previous sample (e.g. the commands were not ours); keep the estimate."""
        self._sig = None

    def update(
        self,
        t_s: float,
        vel_down_m_s: float,
        roll_rad: float,
        pitch_rad: float,
        thrust01_cmd: float,
    ) -> float:
        """One telemetry sample with the thrust01 being commanded; returns the estimate.

        Parameters
        ----------
        t_s : float
            Vehicle time of the sample (s), increasing.
        vel_down_m_s : float
            NED vertical velocity (m/s, down positive).
        roll_rad, pitch_rad : float
            Aerospace attitude.
        thrust01_cmd : float
            The thrust01 commanded since the previous sample (0..1).
        """
        c = self.config
        self.counters["samples"] += 1
        values = (t_s, vel_down_m_s, roll_rad, pitch_rad, thrust01_cmd)
        if not all(math.isfinite(v) for v in values):
            self.counters["non_finite"] += 1
            return self._h
        v_up = -float(vel_down_m_s)
        vertical = math.cos(roll_rad) * math.cos(pitch_rad)
        cmd = min(max(float(thrust01_cmd), 0.0), 1.0)
        sig = self._sig
        if sig is None:
            self._sig = _Signals(t_s, v_up, cmd, vertical)
            return self._h
        dt = t_s - sig.t_s
        if dt <= 0.0:
            self.counters["out_of_order"] += 1
            return self._h
        if dt > c.max_gap_s:
            self.counters["gaps"] += 1
            self._sig = _Signals(t_s, v_up, cmd, vertical)
            return self._h
        # the vehicle's thrust lag, exact for a command held over dt (Table 3.1 tau_T)
        thrust_new = cmd + (sig.thrust01 - cmd) * math.exp(-c.thrust_rate_per_s * dt)
        acc_up = (v_up - sig.v_up_m_s) / dt  # mean over [t - dt, t] ...
        thrust_mid = 0.5 * (sig.thrust01 + thrust_new)  # ... and the inputs over it
        vertical_mid = 0.5 * (sig.vertical + vertical)
        v_mid = 0.5 * (sig.v_up_m_s + v_up)
        alpha = 1.0 - math.exp(-dt / c.lpf_tau_s)
        if sig.acc_lp is None:
            sig.acc_lp, sig.thrust_lp, sig.vertical_lp, sig.v_lp = (
                acc_up,
                thrust_mid,
                vertical_mid,
                v_mid,
            )
        else:
            sig.acc_lp += alpha * (acc_up - sig.acc_lp)
            sig.thrust_lp += alpha * (thrust_mid - sig.thrust_lp)
            sig.vertical_lp += alpha * (vertical_mid - sig.vertical_lp)
            sig.v_lp += alpha * (v_mid - sig.v_lp)
        sig.t_s, sig.v_up_m_s, sig.thrust01, sig.vertical = t_s, v_up, thrust_new, vertical
        sig.since_start_s += dt
        self._p += c.process_std_per_sqrt_s**2 * dt  # predict: random walk
        if sig.since_start_s < c.lpf_tau_s:
            self.counters["warming_up"] += 1
            return self._h
        if sig.vertical_lp < c.min_vertical:
            self.counters["tilted"] += 1
            return self._h
        support = (sig.acc_lp + G_M_S2 * (1.0 + c.c_dz_g * sig.v_lp)) / G_M_S2
        if support < c.min_support:
            self.counters["ill_conditioned"] += 1
            return self._h
        z = sig.thrust_lp * sig.vertical_lp / support  # the ratio measurement of hover01
        innovation = z - self._h
        if abs(innovation) > c.innovation_gate:
            self.counters["gated"] += 1
            return self._h
        r = c.meas_std_sqrt_s**2 / dt
        gain = self._p / (self._p + r)  # scalar Kalman gain
        step = gain * innovation
        limit = c.max_rate_per_s * dt
        if abs(step) > limit:  # cut the step, and take only that share of the information
            self.counters["rate_limited"] += 1
            gain *= limit / abs(step)
            step = math.copysign(limit, step)
        self._h = min(max(self._h + step, c.min01), c.max01)
        self._p *= 1.0 - gain
        self.counters["updates"] += 1
        return self._h
