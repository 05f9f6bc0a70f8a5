"""Rotations as quaternions and 3x3 matrices, in one convention (numpy only).

Conventions
-----------
* A quaternion is an array of shape (..., 4) ordered ``(w, x, y, z)``: real part first (as
  ``Gf.Quatd`` and UsdSkel's ``rotations`` attribute, once reordered from ``Vt.QuatfArray``'s
  ``(x, y, z, w)`` numpy layout). Products are Hamilton products.
* A rotation matrix is an array of shape (..., 3, 3) in USD's row-vector convention: a row vector
  rotates as ``v @ M``. It is the transpose of the column-vector matrix ``R`` of ``v' = R @ v``;
  a caller holding a column-vector matrix transposes it explicitly (``np.swapaxes(R, -1, -2)``).
* The product ``a * b`` rotates by ``b`` first, then by ``a``; its row-vector matrix is
  ``M(b) @ M(a)``.
* Quaternions are used as given unless ``normalize=True`` is asked for: a non-unit quaternion then
  gives a matrix that is not a rotation, exactly as ``GfMatrix3d::SetRotate(GfQuatd)`` does.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = [
    "quat_multiply",
    "euler_to_quat",
    "quat_to_matrix",
    "matrix_to_quat",
    "nearest_rotation",
    "slerp",
    "sign_continuous",
    "swing_quat",
]

_AXES = "XYZ"


def quat_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product ``a * b`` of ``(w, x, y, z)`` quaternions.

    Parameters
    ----------
    a, b : numpy.ndarray
        (..., 4) quaternions; the leading shapes broadcast.

    Returns
    -------
    numpy.ndarray
        (..., 4) the rotation by ``b`` followed by the rotation by ``a``.
    """
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=-1,
    )


def euler_to_quat(angles_deg: np.ndarray, order: str) -> np.ndarray:
    """Quaternion of Euler angles composed in the listed order (the BVH reading of channels).

    For ``order = "ZXY"`` the result is ``qz(a0) * qx(a1) * qy(a2)``: the last listed axis turns
    first. In matrix terms that is the column-vector ``Rz @ Rx @ Ry``, or the row-vector
    ``My @ Mx @ Mz``.

    Parameters
    ----------
    angles_deg : numpy.ndarray
        (..., n) angles in degrees, one per letter of ``order``.
    order : str
        n axis letters from ``"XYZ"``, e.g. ``"ZXY"``; ``""`` gives the identity.

    Returns
    -------
    numpy.ndarray
        (..., 4) unit quaternions ``(w, x, y, z)``.
    """
    half = np.radians(np.asarray(angles_deg, dtype=np.float64)) * 0.5
    shape = half.shape[:-1]
    if not order:
        q = np.zeros(shape + (4,))
        q[..., 0] = 1.0
        return q
    # contiguous component arrays; multiply by one elementary quaternion (c, s e_a) at a time:
    # w' = w c - s v_a, v'_a = v_a c + s w, v'_b = v_b c + s v_d, v'_d = v_d c - s v_b ((a, b, d) cyclic)
    c = [np.ascontiguousarray(np.cos(half[..., k])) for k in range(len(order))]
    sn = [np.ascontiguousarray(np.sin(half[..., k])) for k in range(len(order))]
    zero = np.zeros(shape)
    a0 = _AXES.index(order[0])
    w = c[0]
    v = [zero, zero, zero]
    v[a0] = sn[0]
    for k in range(1, len(order)):
        a = _AXES.index(order[k])
        b, d = (a + 1) % 3, (a + 2) % 3
        ck, sk = c[k], sn[k]
        w, va, vb, vd = w * ck - sk * v[a], v[a] * ck + sk * w, v[b] * ck + sk * v[d], v[d] * ck - sk * v[b]
        v = [None, None, None]
        v[a], v[b], v[d] = va, vb, vd
    return np.stack([w, v[0], v[1], v[2]], axis=-1)


def quat_to_matrix(q, normalize: bool = False) -> np.ndarray:
    """Row-vector rotation matrices of ``(w, x, y, z)`` quaternions.

    Parameters
    ----------
    q : array_like
        (..., 4) quaternions, real part first.
    normalize : bool
        Divide each quaternion by its length first. When False the quaternion is used as given, as
        ``GfMatrix3d::SetRotate(GfQuatd)`` does (a non-unit quaternion gives no rotation matrix).

    Returns
    -------
    numpy.ndarray
        (..., 3, 3) float64 ``M`` such that a row vector rotates as ``v @ M``.

    Raises
    ------
    ValueError
        The last axis of ``q`` does not have length 4.
    """
    q = np.asarray(q, dtype=np.float64)
    if q.shape[-1:] != (4,):
        raise ValueError(f"quaternions must have shape (..., 4) (w, x, y, z), got {q.shape}")
    comp = np.moveaxis(q, -1, 0)
    if normalize:
        comp = comp / np.sqrt(np.einsum("i...,i...->...", comp, comp))
    w, x, y, z = comp
    r = np.empty(q.shape[:-1] + (3, 3))
    r[..., 0, 0] = 1 - 2 * (y * y + z * z)
    r[..., 0, 1] = 2 * (x * y + w * z)
    r[..., 0, 2] = 2 * (x * z - w * y)
    r[..., 1, 0] = 2 * (x * y - w * z)
    r[..., 1, 1] = 1 - 2 * (x * x + z * z)
    r[..., 1, 2] = 2 * (y * z + w * x)
    r[..., 2, 0] = 2 * (x * z + w * y)
    r[..., 2, 1] = 2 * (y * z - w * x)
    r[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return r


def matrix_to_quat(m) -> np.ndarray:
    """Unit ``(w, x, y, z)`` quaternion of one row-vector rotation matrix (Shepperd's method).

    Parameters
    ----------
    m : array_like
        (3, 3) rotation matrix, row-vector convention (``v @ m``).

    Returns
    -------
    numpy.ndarray
        (4,) unit quaternion ``q`` with ``quat_to_matrix(q) == m`` up to rounding.
    """
    r = np.asarray(m, dtype=np.float64).T  # the column-vector matrix, which the formulas below index
    tr = np.trace(r)
    if tr > 0:
        s = 2.0 * math.sqrt(1.0 + tr)
        q = [0.25 * s, (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s]
    else:
        i = int(np.argmax(np.diag(r)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * math.sqrt(1.0 + r[i, i] - r[j, j] - r[k, k])
        q = [0.0, 0.0, 0.0, 0.0]
        q[0] = (r[k, j] - r[j, k]) / s
        q[1 + i] = 0.25 * s
        q[1 + j] = (r[j, i] + r[i, j]) / s
        q[1 + k] = (r[k, i] + r[i, k]) / s
    q = np.array(q)
    return q / np.linalg.norm(q)


def nearest_rotation(m) -> np.ndarray:
    """Nearest rotation matrices of 3x3 matrices (SVD polar decomposition).

    The nearest rotation of ``m.T`` is the transpose of that of ``m``, so this holds in either
    matrix convention.

    Parameters
    ----------
    m : numpy.ndarray
        (..., 3, 3) matrices.

    Returns
    -------
    numpy.ndarray
        (..., 3, 3) rotations (determinant +1).
    """
    u, _, vt = np.linalg.svd(m)
    r = u @ vt
    neg = np.linalg.det(r) < 0
    if np.any(neg):
        u = u.copy()
        u[neg, :, -1] *= -1
        r = u @ vt
    return r


def slerp(q0, q1, t):
    """Spherical linear interpolation of unit quaternions, shortest arc.

    Parameters
    ----------
    q0, q1 : numpy.ndarray
        (..., 4) unit quaternions ``(w, x, y, z)``.
    t : numpy.ndarray
        Broadcastable to shape (...,): 0 gives ``q0``, 1 gives ``q1`` (up to sign).

    Returns
    -------
    numpy.ndarray
        (..., 4) unit quaternions.
    """
    q0 = np.asarray(q0, dtype=np.float64)
    q1 = np.asarray(q1, dtype=np.float64)
    t = np.asarray(t, dtype=np.float64)[..., None]
    d = np.sum(q0 * q1, axis=-1, keepdims=True)
    q1 = np.where(d < 0, -q1, q1)
    d = np.abs(d)
    theta = np.arccos(np.clip(d, -1.0, 1.0))
    sin = np.sin(theta)
    small = sin < 1e-6
    safe = np.where(small, 1.0, sin)
    a = np.where(small, 1.0 - t, np.sin((1.0 - t) * theta) / safe)
    b = np.where(small, t, np.sin(t * theta) / safe)
    q = a * q0 + b * q1
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def sign_continuous(q) -> np.ndarray:
    """Quaternion tracks with the sign of each frame chosen nearest the previous frame.

    ``q`` and ``-q`` are one rotation; interpolating between frames wants the near one.

    Parameters
    ----------
    q : numpy.ndarray
        (F, J, 4) quaternions, F frames of J tracks.

    Returns
    -------
    numpy.ndarray
        (F, J, 4) ``q`` with some frames negated so that consecutive frames have a dot product >= 0
        (the first frame unchanged).
    """
    flip = np.sum(q[1:] * q[:-1], axis=-1) < 0
    sign = np.concatenate([np.ones((1, q.shape[1])), np.where(np.cumsum(flip, axis=0) % 2, -1.0, 1.0)])
    return q * sign[..., None]


def swing_quat(a, b) -> np.ndarray:
    """Shortest-arc rotations taking unit vectors ``a`` to ``b``.

    Parameters
    ----------
    a, b : array_like
        (..., 3) unit vectors (broadcast together).

    Returns
    -------
    numpy.ndarray
        (n, 4) unit quaternions ``(w, x, y, z)``, ``n`` the broadcast count (at least 1); opposite
        vectors turn by 180 degrees about an axis perpendicular to ``a``.
    """
    a = np.atleast_2d(np.asarray(a, dtype=np.float64))
    b = np.atleast_2d(np.asarray(b, dtype=np.float64))
    a, b = np.broadcast_arrays(a, b)
    a, b = a.reshape(-1, 3), b.reshape(-1, 3)
    d = np.sum(a * b, axis=-1)
    c = np.cross(a, b)
    w = 1.0 + d
    q = np.concatenate([w[:, None], c], axis=1)
    opposite = w < 1e-9
    if np.any(opposite):
        aa = a[opposite]
        perp = np.cross(aa, np.array([1.0, 0.0, 0.0]))
        small = np.linalg.norm(perp, axis=1) < 1e-6
        perp[small] = np.cross(aa[small], np.array([0.0, 1.0, 0.0]))
        q[opposite] = np.concatenate([np.zeros((len(aa), 1)), perp], axis=1)
    return q / np.linalg.norm(q, axis=1, keepdims=True)
