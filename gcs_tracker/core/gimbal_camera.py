"""A gimbal camera's actual attitude as the camera model's body-fixed attitude plus a yaw.

The camera model (:mod:`camera`) projects for a body-fixed camera looking along body z
with yaw 0: image ``v`` along body x, ``u`` along body y. A gimbal camera's attitude is
reported (GIMBAL_DEVICE_ATTITUDE_STATUS, earth frame) as the rotation ``R_g`` (NED, Z-Y-X)
of a frame whose x axis is the optical axis: pitch -90 deg looks straight down. The same
camera as a body-fixed one is

    R_eq = R_g R_y(+90 deg)

(its z is the optical axis ``R_g x``, its x the image's up ``-R_g z``, its y the image's
right ``R_g y``), so at nadir with yaw 0 ``R_eq`` is the identity: the model's nadir
camera. ``R_eq = R_z(psi) R_y(theta) R_x(phi)`` gives MAVLink roll ``phi`` and pitch
``theta`` for the model, and the yaw ``psi`` is taken out by turning each ground offset
from the vehicle by ``psi`` (a NED yaw of ``psi`` is a counter-clockwise turn of ``psi``
in the paper's east-north plane): ``r . R_z(psi) a = (R_z(-psi) r) . a``.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]


def quaternion_to_matrix(q_wxyz: npt.ArrayLike) -> FloatArray:
    """Rotation matrices of unit quaternions (w, x, y, z). Shape (..., 4) -> (..., 3, 3)."""
    q = np.asarray(q_wxyz, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = (q[..., i] for i in range(4))
    rows = [
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ]
    return np.stack([np.stack(r, axis=-1) for r in rows], axis=-2)


def camera_attitude_from_gimbal(
    q_earth_wxyz: npt.ArrayLike,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """MAVLink (roll, pitch, yaw) of the equivalent body-fixed camera, each shape (...).

    ``q_earth_wxyz`` (..., 4): the gimbal's attitude in NED, yaw from north.

    Examples
    --------
    >>> import math
    >>> s = math.sqrt(0.5)
    >>> [round(float(a), 6) for a in camera_attitude_from_gimbal([s, 0.0, -s, 0.0])]
    [0.0, 0.0, 0.0]
    """
    r_g = quaternion_to_matrix(q_earth_wxyz)
    r_y90 = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])  # R_y(+90 deg)
    r = r_g @ r_y90
    roll = np.arctan2(r[..., 2, 1], r[..., 2, 2])
    pitch = np.arctan2(-r[..., 2, 0], np.hypot(r[..., 2, 1], r[..., 2, 2]))
    yaw = np.arctan2(r[..., 1, 0], r[..., 0, 0])
    return roll, pitch, yaw


def turn_about(
    points_m: npt.ArrayLike, centre_m: npt.ArrayLike, yaw_rad: npt.ArrayLike
) -> FloatArray:
    """East/north points turned about ``centre_m`` by ``R_z(-yaw)`` of NED (see module doc).

    ``points_m`` (..., T, n, 2), ``centre_m`` (..., n, 2 or 3: its first two are used),
    ``yaw_rad`` (..., n). A target ahead of a camera yawed ``yaw`` comes out north.
    """
    p = np.asarray(points_m, dtype=np.float64)
    c = np.asarray(centre_m, dtype=np.float64)[..., None, :, :2]
    psi = np.asarray(yaw_rad, dtype=np.float64)[..., None, :]
    d = p - c
    cos, sin = np.cos(psi), np.sin(psi)
    # (east, north) -> (cos e - sin n, sin e + cos n): counter-clockwise by psi
    turned = np.stack([cos * d[..., 0] - sin * d[..., 1], sin * d[..., 0] + cos * d[..., 1]], -1)
    out: FloatArray = c + turned
    return out
