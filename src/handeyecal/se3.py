"""SO(3) and SE(3) toolkit on stacked arrays.

Conventions (frames, units, tangent order, perturbation side) are in ``docs/conventions.md``: ``T_a_b`` maps
points from frame b to frame a; tangent vectors are ``xi = (omega, v)``, rotation first; perturbations are applied
on the left, ``exp(xi) @ T``.

Conversions between rotation representations (matrices, quaternions, rotation vectors, the 24 Euler conventions)
are delegated to :class:`scipy.spatial.transform.Rotation`. Written here is only what scipy lacks: the skew
matrix, SE(3) exp/log with their small-angle branches, Tsai-Lenz's modified Rodrigues parameters, dual
quaternions, projection onto SO(3), and validation of stacked transforms with messages that name the bad index.

This module is part of the math core and never imports OpenCV.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation

from .errors import InvalidInputError

__all__ = [
    "adjoint",
    "as_transforms",
    "dual_quaternion_from_transform",
    "invert",
    "make_transform",
    "matrix_from_tsai_rodrigues",
    "project_to_so3",
    "quaternion_wxyz",
    "relative_motions",
    "rotation_angle",
    "rotation_distance",
    "se3_exp",
    "se3_log",
    "skew",
    "so3_exp",
    "so3_left_jacobian",
    "so3_log",
    "transform_fields",
    "transform_from_dual_quaternion",
    "transform_from_rotvec",
    "transform_points",
    "translation_distance",
    "tsai_rodrigues_from_matrix",
    "unskew",
]

Array = NDArray[np.float64]

#: Default tolerance of the orthonormality check at the public boundary (max abs entry of R^T R - I).
ORTHONORMAL_TOL = 1e-6


# ----------------------------------------------------------------------------------------------------------------
# validation (the public boundary)
# ----------------------------------------------------------------------------------------------------------------
def as_transforms(T: ArrayLike, name: str = "T", *, tol: float = ORTHONORMAL_TOL, single: bool = False) -> Array:
    """Validate and coerce a transform or a stack of transforms.

    Parameters
    ----------
    T : array_like, shape (4, 4) or (N, 4, 4)
        Homogeneous transforms (see ``docs/conventions.md``).
    name : str
        Name used in error messages, for example ``"T_base_ee"``.
    tol : float
        Largest allowed absolute entry of ``R^T R - I``.
    single : bool
        If true, a single (4, 4) transform is expected and returned; otherwise the result is always (N, 4, 4).

    Returns
    -------
    ndarray, shape (N, 4, 4) or (4, 4), float64
        A C-contiguous copy.

    Raises
    ------
    InvalidInputError
        Wrong shape, non-finite entries, a bottom row other than (0, 0, 0, 1), a rotation that is not orthonormal
        or has determinant -1. The message names the index and the offending value.
    """
    arr = np.array(T, dtype=np.float64, copy=True)
    if single:
        if arr.shape != (4, 4):
            raise InvalidInputError(f"{name}: expected a (4, 4) transform, got an array of shape {arr.shape}")
        stack = arr[None]
    else:
        if arr.shape == (4, 4):
            arr = arr[None]
        if arr.ndim != 3 or arr.shape[1:] != (4, 4):
            raise InvalidInputError(f"{name}: expected shape (N, 4, 4) or (4, 4), got {arr.shape}")
        stack = arr
    if not np.isfinite(stack).all():  # whole-stack checks first; the per-transform ones only to name the culprit
        i = int(np.flatnonzero(~np.isfinite(stack).all(axis=(1, 2)))[0])
        raise InvalidInputError(f"{name}[{i}]: contains NaN or infinity", index=i)
    if not ((stack[:, 3, :3] == 0.0).all() and (stack[:, 3, 3] == 1.0).all()):  # else exactly (0, 0, 0, 1)
        bottom_err = np.abs(stack[:, 3, :] - np.array([0.0, 0.0, 0.0, 1.0])).max(axis=1)
        if (bottom_err > 1e-9).any():
            i = int(np.argmax(bottom_err))
            raise InvalidInputError(
                f"{name}[{i}]: bottom row must be (0, 0, 0, 1), got {np.array2string(stack[i, 3], precision=6)}",
                index=i,
            )
    R = stack[:, :3, :3]
    orth_err = np.abs((np.matmul(R.transpose(0, 2, 1), R) - np.eye(3)).reshape(-1, 9)).max(axis=1)
    if (orth_err > tol).any():
        i = int(np.argmax(orth_err))
        raise InvalidInputError(
            f"{name}[{i}]: rotation is not orthonormal (max |R^T R - I| = {orth_err[i]:.3g}, tolerance {tol:g})",
            index=i,
        )
    # the triple product (r0 x r1) . r2, written out: several times faster than LAPACK on stacks of 3x3
    det = (R[:, 0, 0] * (R[:, 1, 1] * R[:, 2, 2] - R[:, 1, 2] * R[:, 2, 1])
           - R[:, 0, 1] * (R[:, 1, 0] * R[:, 2, 2] - R[:, 1, 2] * R[:, 2, 0])
           + R[:, 0, 2] * (R[:, 1, 0] * R[:, 2, 1] - R[:, 1, 1] * R[:, 2, 0]))
    if (det < 0).any():
        i = int(np.flatnonzero(det < 0)[0])
        raise InvalidInputError(
            f"{name}[{i}]: rotation has determinant {det[i]:.6f}, expected +1 (a reflection, not a rotation)",
            index=i,
        )
    return np.ascontiguousarray(arr)


# ----------------------------------------------------------------------------------------------------------------
# basic algebra
# ----------------------------------------------------------------------------------------------------------------
def skew(v: ArrayLike) -> Array:
    """Skew-symmetric (cross-product) matrix.

    Parameters
    ----------
    v : array_like, shape (..., 3)

    Returns
    -------
    ndarray, shape (..., 3, 3)
        ``skew(v) @ w == cross(v, w)``.
    """
    v = np.asarray(v, dtype=np.float64)
    S = np.zeros((*v.shape[:-1], 3, 3))
    S[..., 0, 1] = -v[..., 2]
    S[..., 0, 2] = v[..., 1]
    S[..., 1, 0] = v[..., 2]
    S[..., 1, 2] = -v[..., 0]
    S[..., 2, 0] = -v[..., 1]
    S[..., 2, 1] = v[..., 0]
    return S


def unskew(S: ArrayLike) -> Array:
    """Vector of the skew-symmetric part of ``S`` (..., 3, 3) -> (..., 3); inverse of :func:`skew`."""
    S = np.asarray(S, dtype=np.float64)
    return 0.5 * np.stack(
        [S[..., 2, 1] - S[..., 1, 2], S[..., 0, 2] - S[..., 2, 0], S[..., 1, 0] - S[..., 0, 1]], axis=-1
    )


def make_transform(R: ArrayLike, t: ArrayLike) -> Array:
    """Build homogeneous transforms from rotations (..., 3, 3) and translations (..., 3) -> (..., 4, 4)."""
    R = np.asarray(R, dtype=np.float64)
    t = np.asarray(t, dtype=np.float64)
    shape = np.broadcast_shapes(R.shape[:-2], t.shape[:-1])
    T = np.zeros((*shape, 4, 4))
    T[..., :3, :3] = R
    T[..., :3, 3] = t
    T[..., 3, 3] = 1.0
    return T


def invert(T: ArrayLike) -> Array:
    """Inverse of rigid transforms (..., 4, 4): ``invert(T_a_b) == T_b_a``, using R^T (exact for rotations)."""
    T = np.asarray(T, dtype=np.float64)
    R = T[..., :3, :3]
    Rt = np.swapaxes(R, -1, -2)
    return make_transform(Rt, -np.einsum("...ij,...j->...i", Rt, T[..., :3, 3]))


def transform_points(T_a_b: ArrayLike, p_b: ArrayLike) -> Array:
    """Map points (..., M, 3) given in frame b to frame a with ``T_a_b`` (..., 4, 4)."""
    T_a_b = np.asarray(T_a_b, dtype=np.float64)
    p_b = np.asarray(p_b, dtype=np.float64)
    return np.einsum("...ij,...mj->...mi", T_a_b[..., :3, :3], p_b) + T_a_b[..., None, :3, 3]


def relative_motions(T: ArrayLike, pairs: ArrayLike) -> Array:
    """Relative motions ``inv(T[i]) @ T[j]`` for each pair (i, j).

    Parameters
    ----------
    T : array_like, shape (N, 4, 4)
        Absolute poses ``A_i`` of the form ``A_i X = Y B_i`` (see ``docs/conventions.md``).
    pairs : array_like of int, shape (P, 2)

    Returns
    -------
    ndarray, shape (P, 4, 4)
    """
    T = np.asarray(T, dtype=np.float64)
    pairs = np.asarray(pairs, dtype=np.intp).reshape(-1, 2)
    return invert(T[pairs[:, 0]]) @ T[pairs[:, 1]]


# ----------------------------------------------------------------------------------------------------------------
# SO(3)
# ----------------------------------------------------------------------------------------------------------------
def so3_exp(omega: ArrayLike) -> Array:
    """Rotation matrices (..., 3, 3) from rotation vectors (..., 3) in radians."""
    omega = np.asarray(omega, dtype=np.float64)
    flat = omega.reshape(-1, 3)
    return Rotation.from_rotvec(flat).as_matrix().reshape(*omega.shape[:-1], 3, 3)


def so3_log(R: ArrayLike) -> Array:
    """Rotation vectors (..., 3) of rotation matrices (..., 3, 3); angle in [0, pi].

    scipy converts through the quaternion with Shepperd's method, which stays accurate near 0 and near pi
    (where the naive ``arccos((trace - 1) / 2)`` formula loses all precision in the axis).
    """
    R = np.asarray(R, dtype=np.float64)
    flat = R.reshape(-1, 3, 3)
    return Rotation.from_matrix(flat).as_rotvec().reshape(*R.shape[:-2], 3)


def rotation_angle(R: ArrayLike) -> Array:
    """Geodesic rotation angle in radians (...,) of rotations (..., 3, 3), accurate over the whole [0, pi].

    Uses ``atan2(|axis part|, cos part)``, well conditioned at both ends, unlike ``arccos``.
    """
    R = np.asarray(R, dtype=np.float64)
    s = np.linalg.norm(unskew(R), axis=-1)
    c = 0.5 * (np.trace(R, axis1=-2, axis2=-1) - 1.0)
    return np.arctan2(s, c)


def rotation_distance(R1: ArrayLike, R2: ArrayLike) -> Array:
    """Geodesic distance ``|log(R1^T R2)|`` in radians between rotations (..., 3, 3); accepts 4x4 transforms too."""
    R1 = np.asarray(R1, dtype=np.float64)[..., :3, :3]
    R2 = np.asarray(R2, dtype=np.float64)[..., :3, :3]
    return rotation_angle(np.swapaxes(R1, -1, -2) @ R2)


def translation_distance(T1: ArrayLike, T2: ArrayLike) -> Array:
    """Euclidean distance of the translation parts of transforms (..., 4, 4), in the input length unit."""
    T1 = np.asarray(T1, dtype=np.float64)
    T2 = np.asarray(T2, dtype=np.float64)
    return np.linalg.norm(T1[..., :3, 3] - T2[..., :3, 3], axis=-1)


def project_to_so3(M: ArrayLike) -> Array:
    """Nearest rotation matrix (Frobenius norm) to each (..., 3, 3) matrix, by SVD with det fixed to +1."""
    M = np.asarray(M, dtype=np.float64)
    U, _, Vt = np.linalg.svd(M)
    d = np.sign(np.linalg.det(U @ Vt))
    d = np.where(d == 0, 1.0, d)
    D = np.zeros(M.shape)
    D[..., 0, 0] = 1.0
    D[..., 1, 1] = 1.0
    D[..., 2, 2] = d
    return U @ D @ Vt


def so3_left_jacobian(omega: ArrayLike) -> Array:
    """Left Jacobian J(omega) of SO(3), shape (..., 3, 3), with the series branch for small angles.

    ``J = I + (1 - cos t)/t^2 [w] + (t - sin t)/t^3 [w]^2``; it maps the translation part of a twist to the
    translation of its exponential: ``exp((omega, v)) = (exp(omega), J(omega) v)``.
    """
    omega = np.asarray(omega, dtype=np.float64)
    t = np.linalg.norm(omega, axis=-1)[..., None, None]
    W = skew(omega)
    W2 = W @ W
    small = t < 1e-4
    ts = np.where(small, 1.0, t)
    a = np.where(small, 0.5 - t**2 / 24.0, (1.0 - np.cos(ts)) / ts**2)
    b = np.where(small, 1.0 / 6.0 - t**2 / 120.0, (ts - np.sin(ts)) / ts**3)
    return np.eye(3) + a * W + b * W2


def _so3_left_jacobian_inv(omega: Array) -> Array:
    """Inverse of :func:`so3_left_jacobian`, (..., 3) -> (..., 3, 3), valid for angles below 2 pi."""
    t = np.linalg.norm(omega, axis=-1)[..., None, None]
    W = skew(omega)
    small = t < 1e-4
    ts = np.where(small, 1.0, t)
    c = np.where(small, 1.0 / 12.0 + t**2 / 720.0, (1.0 - ts * np.sin(ts) / (2.0 * (1.0 - np.cos(ts)))) / ts**2)
    return np.eye(3) - 0.5 * W + c * (W @ W)


# ----------------------------------------------------------------------------------------------------------------
# SE(3)
# ----------------------------------------------------------------------------------------------------------------
def se3_exp(xi: ArrayLike) -> Array:
    """Exponential of twists ``xi = (omega, v)`` (..., 6), rotation first, -> transforms (..., 4, 4)."""
    xi = np.asarray(xi, dtype=np.float64)
    omega, v = xi[..., :3], xi[..., 3:]
    R = so3_exp(omega)
    t = np.einsum("...ij,...j->...i", so3_left_jacobian(omega), v)
    return make_transform(R, t)


def se3_log(T: ArrayLike) -> Array:
    """Logarithm of transforms (..., 4, 4) -> twists ``(omega, v)`` (..., 6), rotation angle in [0, pi]."""
    T = np.asarray(T, dtype=np.float64)
    omega = so3_log(T[..., :3, :3])
    v = np.einsum("...ij,...j->...i", _so3_left_jacobian_inv(omega), T[..., :3, 3])
    return np.concatenate([omega, v], axis=-1)


def transform_from_rotvec(rotvec: ArrayLike, t: ArrayLike) -> Array:
    """Transforms (..., 4, 4) from rotation vectors (..., 3) in radians and translations (..., 3)."""
    return make_transform(so3_exp(rotvec), t)


def quaternion_wxyz(R: ArrayLike) -> Array:
    """Unit quaternions (w, x, y, z) (..., 4) of rotations (..., 3, 3) or transforms (..., 4, 4), with w >= 0."""
    R = np.asarray(R, dtype=np.float64)[..., :3, :3]
    q = Rotation.from_matrix(R.reshape(-1, 3, 3)).as_quat(canonical=True, scalar_first=True)
    return q.reshape(*R.shape[:-2], 4)


def transform_fields(T: ArrayLike) -> dict[str, Any]:
    """JSON-ready fields of a transform (``result.json`` and the exports).

    Parameters
    ----------
    T : array_like, shape (4, 4)
        A rigid transform ``T_a_b`` (``docs/conventions.md``), translation in metres.

    Returns
    -------
    dict
        ``matrix`` (4x4 nested lists, row-major), ``quaternion_wxyz`` (unit, w >= 0), ``translation_m`` (3,),
        ``rotation_vector_rad`` (axis * angle, angle in [0, pi]).
    """
    T = as_transforms(T, "T", single=True)
    return {
        "matrix": T.tolist(),
        "quaternion_wxyz": quaternion_wxyz(T).tolist(),
        "translation_m": T[:3, 3].tolist(),
        "rotation_vector_rad": so3_log(T[:3, :3]).tolist(),
    }


# ----------------------------------------------------------------------------------------------------------------
# Tsai-Lenz modified Rodrigues parameters: P = 2 sin(theta / 2) k
# ----------------------------------------------------------------------------------------------------------------
def tsai_rodrigues_from_matrix(R: ArrayLike) -> Array:
    """Tsai-Lenz's modified Rodrigues vector ``P = 2 sin(theta/2) k`` (..., 3) of rotations (..., 3, 3).

    Not scipy's ``as_mrp`` (which is ``tan(theta/4) k``). ``|P| <= 2``; the map is one-to-one for theta < pi.
    """
    rv = so3_log(R)
    theta = np.linalg.norm(rv, axis=-1, keepdims=True)
    # 2 sin(theta/2) / theta -> 1 as theta -> 0
    scale = np.where(theta > 1e-12, 2.0 * np.sin(0.5 * theta) / np.where(theta > 1e-12, theta, 1.0), 1.0)
    return rv * scale


def matrix_from_tsai_rodrigues(P: ArrayLike) -> Array:
    """Rotation (..., 3, 3) from ``P = 2 sin(theta/2) k``, Tsai-Lenz's formula

    ``R = (1 - |P|^2/2) I + 1/2 (P P^T + sqrt(4 - |P|^2) skew(P))``.
    """
    P = np.asarray(P, dtype=np.float64)
    n2 = np.sum(P * P, axis=-1)[..., None, None]
    return (
        (1.0 - 0.5 * n2) * np.eye(3)
        + 0.5 * (P[..., :, None] * P[..., None, :] + np.sqrt(np.clip(4.0 - n2, 0.0, None)) * skew(P))
    )


# ----------------------------------------------------------------------------------------------------------------
# dual quaternions (w, x, y, z) real part first, then dual part
# ----------------------------------------------------------------------------------------------------------------
def _qmul(p: Array, q: Array) -> Array:
    """Hamilton product of quaternions (..., 4) in (w, x, y, z) order."""
    pw, px, py, pz = np.moveaxis(p, -1, 0)
    qw, qx, qy, qz = np.moveaxis(q, -1, 0)
    return np.stack(
        [
            pw * qw - px * qx - py * qy - pz * qz,
            pw * qx + px * qw + py * qz - pz * qy,
            pw * qy - px * qz + py * qw + pz * qx,
            pw * qz + px * qy - py * qx + pz * qw,
        ],
        axis=-1,
    )


def dual_quaternion_from_transform(T: ArrayLike) -> tuple[Array, Array]:
    """Unit dual quaternions ``(q_r, q_d)`` of transforms (..., 4, 4).

    ``q_r`` (..., 4) is the rotation quaternion (w, x, y, z) with w >= 0 and ``q_d = 1/2 (0, t) q_r``.
    """
    T = np.asarray(T, dtype=np.float64)
    qr = quaternion_wxyz(T)
    tq = np.concatenate([np.zeros((*T.shape[:-2], 1)), T[..., :3, 3]], axis=-1)
    return qr, 0.5 * _qmul(tq, qr)


def transform_from_dual_quaternion(qr: ArrayLike, qd: ArrayLike) -> Array:
    """Transforms (..., 4, 4) from dual quaternions; ``qr`` is normalised, ``qd`` made orthogonal to it first."""
    qr = np.asarray(qr, dtype=np.float64)
    qd = np.asarray(qd, dtype=np.float64)
    n = np.linalg.norm(qr, axis=-1, keepdims=True)
    qr = qr / n
    qd = qd / n
    qd = qd - np.sum(qr * qd, axis=-1, keepdims=True) * qr
    conj = qr * np.array([1.0, -1.0, -1.0, -1.0])
    t = 2.0 * _qmul(qd, conj)[..., 1:]
    R = Rotation.from_quat(qr.reshape(-1, 4), scalar_first=True).as_matrix().reshape(*qr.shape[:-1], 3, 3)
    return make_transform(R, t)


def adjoint(T: ArrayLike) -> Array:
    """Adjoints (..., 6, 6) of transforms (..., 4, 4) for twists ``(omega, v)``, rotation first:
    ``T exp(xi) inv(T) = exp(Ad(T) xi)``, ``Ad = [[R, 0], [skew(t) R, R]]`` (t in metres)."""
    T = np.asarray(T, dtype=np.float64)
    R, t = T[..., :3, :3], T[..., :3, 3]
    out = np.zeros((*T.shape[:-2], 6, 6))
    out[..., :3, :3] = R
    out[..., 3:, 3:] = R
    out[..., 3:, :3] = skew(t) @ R
    return out
