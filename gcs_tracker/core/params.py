"""Parameters of the algorithm as small frozen dataclasses (SI units, radians).

Defaults are the paper's Table 3.1 with the unit fixes of docs/MODEL.md ("Linear vehicle model"):
the attitude and thrust "time constants" 5 and 2 are rates in 1/s, and the drag
coefficients are converted to physical units so that accelerations are in m/s^2:
c_d' = g * tan(phi_max) / v_max (about 0.446 1/s) and c_dz' = g * c_dz.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

G_M_S2 = 9.80665


@dataclass(frozen=True)
class VehicleParams:
    """Hexcopter parameters (Table 3.1)."""

    att_rate_per_s: float = 5.0  # tau_phi = tau_theta (enters A as a rate)
    thrust_rate_per_s: float = 2.0  # tau_T
    v_max_m_s: float = 22.0  # |xdot|_max = |ydot|_max
    c_dz_g: float = 0.06  # the paper's c_dz, in units of g per m/s
    thrust_min: float = -0.8  # non-dimensional, gravity removed: 0 hovers
    thrust_max: float = 1.0
    tilt_max_rad: float = math.radians(45.0)  # limit on |phi|, |theta| and on total lean
    rate_max_rad_s: float = math.radians(90.0)
    g_m_s2: float = G_M_S2
    # total lean the constrained MPC plans within (core/constrained_mpc.py), capped at
    # tilt_max: below it so that the attitude loop's overshoot stays under 40 deg
    lean_plan_max_rad: float = math.radians(38.0)

    def __post_init__(self) -> None:
        for name in ("att_rate_per_s", "thrust_rate_per_s", "v_max_m_s", "rate_max_rad_s"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)!r}")
        if not 0.0 < self.tilt_max_rad < math.pi / 2:
            raise ValueError(f"tilt_max_rad must be in (0, pi/2), got {self.tilt_max_rad!r}")
        if not 0.0 < self.lean_plan_max_rad < math.pi / 2:
            raise ValueError(
                f"lean_plan_max_rad must be in (0, pi/2), got {self.lean_plan_max_rad!r}"
            )
        if not -1.0 < self.thrust_min < 0.0 < self.thrust_max:
            raise ValueError("thrust limits must satisfy -1 < thrust_min < 0 < thrust_max")

    @property
    def lean_qp_rad(self) -> float:
        """The total lean the constrained MPC plans within: ``min(lean_plan_max, tilt_max)``."""
        return min(self.lean_plan_max_rad, self.tilt_max_rad)

    @property
    def c_d_per_s(self) -> float:
        """Horizontal linear drag in 1/s: eq. 3.2 in physical units (notes)."""
        return self.g_m_s2 * math.tan(self.tilt_max_rad) / self.v_max_m_s

    @property
    def c_dz_per_s(self) -> float:
        """Vertical linear drag in 1/s (the paper's 0.06, times g)."""
        return self.g_m_s2 * self.c_dz_g


@dataclass(frozen=True)
class CameraParams:
    """Downward camera: gimbaled (nadir) or body-fixed; rectangular field of view."""

    gimbaled: bool = True
    fov_h_rad: float = math.radians(70.0)  # across the x (east) axis of the image
    fov_v_rad: float = math.radians(70.0)  # across the y (north) axis of the image
    buffer: float = 0.0  # fraction of the half-frame kept free at the edges, [0, 1)

    def __post_init__(self) -> None:
        for name in ("fov_h_rad", "fov_v_rad"):
            v = getattr(self, name)
            if not 0.0 < v < math.pi:
                raise ValueError(f"{name} must be in (0, pi), got {v!r}")
        if not 0.0 <= self.buffer < 1.0:
            raise ValueError(f"buffer must be in [0, 1), got {self.buffer!r}")

    @property
    def name(self) -> str:
        return "gimbaled" if self.gimbaled else "fixed"


@dataclass(frozen=True)
class HorizonParams:
    """Planning horizon (eq. 2.7): t = [0, dt, ..., H], K = H / dt MPC steps."""

    horizon_s: float = 5.0
    dt_s: float = 0.1

    def __post_init__(self) -> None:
        if not (self.horizon_s > 0 and self.dt_s > 0):
            raise ValueError("horizon_s and dt_s must be > 0")
        k = self.horizon_s / self.dt_s
        if abs(k - round(k)) > 1e-9:
            raise ValueError(f"horizon_s / dt_s must be an integer, got {k!r}")

    @property
    def n_steps(self) -> int:
        """K, the number of MPC steps over the horizon."""
        return round(self.horizon_s / self.dt_s)

    @property
    def n_points(self) -> int:
        """K + 1 grid points including t = 0 (51 for the defaults)."""
        return self.n_steps + 1


@dataclass(frozen=True)
class EstimatorParams:
    """Accumulators (eq. 2.4-2.6) and particles (eq. 2.1-2.3)."""

    window_n: int = 10  # N, forgetting window of the accumulators
    n_particles: int = 200
    min_speed_m_s: float = 0.05  # below this, course is not updated (stationary target)

    def __post_init__(self) -> None:
        if self.window_n < 2:
            raise ValueError(f"window_n must be >= 2, got {self.window_n}")
        if self.n_particles < 1:
            raise ValueError(f"n_particles must be >= 1, got {self.n_particles}")


@dataclass(frozen=True)
class AltitudeParams:
    """Allowed altitude range; 10 log-spaced gain-scheduling bands (section 2.3)."""

    z_min_m: float = 10.0
    z_max_m: float = 200.0
    n_bands: int = 10

    def __post_init__(self) -> None:
        if not 0.0 < self.z_min_m < self.z_max_m:
            raise ValueError("need 0 < z_min_m < z_max_m")
        if self.n_bands < 1:
            raise ValueError("n_bands must be >= 1")


@dataclass(frozen=True)
class MpcWeights:
    """Diagonal Q and R per horizon step (eq. 2.22); our tuning (docs/MODEL.md, "Weights")."""

    q_xy: float = 1.0
    q_z: float = 0.3
    q_att: float = 5.0  # phi, theta towards 0 (the zeros of eq. 2.8)
    q_cam: float = 0.02  # x_cam, y_cam rows (non-gimbaled); keep 0.01-0.03 (notes)
    r_rate: float = 2.0  # commanded roll / pitch rate
    r_thrust: float = 20.0


@dataclass(frozen=True)
class RejectionParams:
    """Target rejection (section 2.5)."""

    enabled: bool = True
    ceiling_fraction: float = 0.10  # within 10 % of z_max ...
    dwell_s: float = 2.0  # ... for 2 s
    w_distance: float = 1.0  # eq. 2.28
    w_course: float = 1.0  # eq. 2.29
    w_edge: float = 1.0  # edge-of-frame count
    edge_fraction: float = 0.9  # a target beyond this fraction of the half-frame is "at the edge"
    min_active: int = 2  # never reject below this many active targets


@dataclass(frozen=True)
class TrackerParams:
    """Everything the tracking stack needs, in one value."""

    vehicle: VehicleParams = field(default_factory=VehicleParams)
    camera: CameraParams = field(default_factory=CameraParams)
    horizon: HorizonParams = field(default_factory=HorizonParams)
    estimator: EstimatorParams = field(default_factory=EstimatorParams)
    altitude: AltitudeParams = field(default_factory=AltitudeParams)
    weights: MpcWeights = field(default_factory=MpcWeights)
    rejection: RejectionParams = field(default_factory=RejectionParams)
    mpc_mode: str = "qp"  # "qp" (constrained, core/constrained_mpc.py) or "gain" (the paper)
    offset_free: bool = True  # estimate a constant disturbance (core/disturbance.py)
    lean_feed_forward: bool = True  # lean the plan needs as reference, camera lead (core/lead.py)
    altitude_ramp: bool = True  # altitude ramped over the horizon (core/altitude_ramp.py)
    plan_blend: bool = True  # plan jumps blended in (core/reference_shaping.py)
    nominal_centre: bool = True  # plan centre on the targets' nominal paths (core/nominal_path.py)
    # body-fixed camera: altitude and aim planned in the tilted frame (core/tilted_frame.py);
    # off: measured worse in the closed loop (docs/studies/flight_bound.md)
    tilted_frame_plan: bool = False
    # body-fixed camera: the lead of bounded speed and acceleration (core/bounded_lead.py)
    # instead of the rate-limited lean; off: measured in docs/studies/flight_bound.md
    bounded_lead: bool = False

    def __post_init__(self) -> None:
        if self.mpc_mode not in ("gain", "qp"):
            raise ValueError(f"mpc_mode must be 'gain' or 'qp', got {self.mpc_mode!r}")
