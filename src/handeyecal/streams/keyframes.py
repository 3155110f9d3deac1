"""Motion-blur weights and the choice of informative keyframes.

The blur of an image is the angle its view sweeps during the exposure: ``b = exposure * (|omega| + |v| / depth)``
radians, ``omega`` and ``v`` the flange's angular (rad/s) and linear (m/s) velocity at the image time and
``depth`` the target's distance from the camera (m). Its weight is smooth, ``w = 1 / (1 + (b / b_ref)^2)``: a
sharp image counts fully, one blurred by ``b_ref`` half, never a cut at a threshold.

Keyframes are chosen greedily: each next one maximises its weight times its distance to the keyframes chosen so
far (geodesic rotation angle of the flange poses, radians, plus translation distance over ``length_scale_m``), so
that the kept images are sharp and spread over the motion (distinct rotations make AX = XB informative).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

Array = NDArray[np.float64]

__all__ = ["blur_angle", "blur_weights", "select_keyframes"]

#: Default exposure, seconds, and the blur angle that halves an image's weight (0.1 deg, about 1.7 px at a focal
#: length of 1000 px).
EXPOSURE_S = 0.01
BLUR_REF_DEG = 0.1


def blur_angle(omega: ArrayLike, v: ArrayLike, depth_m: ArrayLike, exposure_s: float) -> Array:
    """The angle (rad) the view sweeps in the exposure, (N,): ``exposure * (|omega| + |v| / depth)``.

    ``omega`` (N, 3) rad/s and ``v`` (N, 3) m/s the flange's velocities, ``depth_m`` (N,) the target's distance.
    """
    omega = np.asarray(omega, dtype=np.float64)
    v = np.asarray(v, dtype=np.float64)
    d = np.maximum(np.asarray(depth_m, dtype=np.float64), 1e-3)
    return exposure_s * (np.linalg.norm(omega, axis=-1) + np.linalg.norm(v, axis=-1) / d)


def blur_weights(blur_rad: ArrayLike, blur_ref_deg: float = BLUR_REF_DEG) -> Array:
    """Smooth weights ``1 / (1 + (b / b_ref)^2)`` of blur angles (rad), (N,) in (0, 1]."""
    b = np.asarray(blur_rad, dtype=np.float64) / np.deg2rad(blur_ref_deg)
    return 1.0 / (1.0 + b * b)


def select_keyframes(T_base_ee: ArrayLike, weights: ArrayLike, n_keyframes: int,
                     length_scale_m: float = 0.1) -> tuple[NDArray[np.intp], Array]:
    """Greedy choice of ``n_keyframes`` sharp, spread-out images.

    Parameters
    ----------
    T_base_ee : array_like, shape (N, 4, 4)
        The images' flange poses, metres.
    weights : array_like, shape (N,)
        The blur weights (:func:`blur_weights`).
    n_keyframes : int
        How many to keep (all when N is not larger).
    length_scale_m : float
        The translation that counts as much as one radian of rotation.

    Returns
    -------
    idx : ndarray of int, shape (K,)
        The keyframes, in time order.
    score : ndarray, shape (K,)
        Each one's score when chosen (weight times distance to the ones before; the first: its weight), in the order
        of ``idx``.
    """
    E = np.asarray(T_base_ee, dtype=np.float64)
    w = np.asarray(weights, dtype=np.float64)
    n = E.shape[0]
    if n <= n_keyframes:
        return np.arange(n), w.copy()
    R, p = E[:, :3, :3], E[:, :3, 3]
    chosen = [int(np.argmax(w))]
    score = [float(w[chosen[0]])]
    dmin = np.full(n, np.inf)
    for _ in range(n_keyframes - 1):
        j = chosen[-1]
        # geodesic angle from the trace of R_j^T R_i (one dot product per image)
        rot = np.arccos(np.clip((np.einsum("ab,nab->n", R[j], R) - 1.0) / 2.0, -1.0, 1.0))
        dmin = np.minimum(dmin, rot + np.linalg.norm(p - p[j], axis=1) / length_scale_m)
        s = w * dmin
        k = int(np.argmax(s))
        chosen.append(k)
        score.append(float(s[k]))
    order = np.argsort(chosen)
    return np.asarray(chosen, dtype=np.intp)[order], np.asarray(score)[order]
