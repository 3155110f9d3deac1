"""Coverage of a dataset: of the rotation axes, of the image, and the predicted error of X against the number of
views (``result.json`` ``coverage``, the report's Coverage section).

- **Rotation axes.** The relative rotations between every pair of used views, as the hand-eye equations see them
  (eye-in-hand ``inv(T_base_ee_i) @ T_base_ee_j``, axes in the flange frame; eye-to-hand
  ``T_base_ee_i @ inv(T_base_ee_j)``, axes in the base frame). Their axes' scatter matrix
  ``M = sum_k theta_k a_k a_k^T / sum_k theta_k`` (weighted by the angle, radians) has eigenvalues summing to 1:
  (1/3, 1/3, 1/3) for axes spread in every direction, (1, 0, 0) for a single axis (the translation along it is
  then not determined). The eigenvector of the smallest is the least covered axis.
- **Image.** The used views' detected corners counted in a grid of 12 cells across the image (and square cells
  down it); the fraction of cells with a corner, and the area of the corners' convex hull over the image's. Empty
  regions leave the lens model unconstrained there.
- **Predicted error against N.** The predicted one-sigma of X (root-sum-square over its three axes, rotation deg
  and translation mm) with the first n used views, n = 3 .. N, from each view's Fisher information in the
  refinement's model at its estimate and estimated noise (:func:`handeyecal.refine.view_information`, the views
  in dataset order; ``refinement.predicted_sigma_by_n``): noise only, without the model error the reported
  uncertainty adds; with a ``joints`` block the arm's kinematic parameters are held at their estimates in it (the
  curve is then a little optimistic). Its slope shows whether more views of the same kind are worth taking;
  ``handeyecal plan --next`` finds the best next one and says when more stop helping
  (:data:`handeyecal.plan.STOP_FRACTION`).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..se3 import so3_log

Array = NDArray[np.float64]

__all__ = [
    "IMAGE_GRID_COLUMNS",
    "coverage_summary",
    "image_coverage",
    "refinement_information",
    "rotation_axis_coverage",
    "sigma_by_n",
]

#: Cells across the image in the image-coverage grid (square cells down it).
IMAGE_GRID_COLUMNS = 12
#: Motions rotating less than this (degrees) carry no axis.
_MIN_ANGLE_DEG = 1.0


def rotation_axis_coverage(setup: str, T_base_ee: Array) -> dict[str, Any]:
    """Spread of the rotation axes of the motions between every pair of views (module docstring).

    Parameters
    ----------
    setup : {"eye_in_hand", "eye_to_hand"}
    T_base_ee : ndarray, shape (N, 4, 4)
        The used views' flange poses.

    Returns
    -------
    dict
        ``frame`` (``"flange"`` or ``"base"``), ``n_motions`` (pairs rotating at least 1 deg), ``eigenvalues``
        (3, descending, sum 1), ``least_covered_axis`` (3, unit, in ``frame``), ``median_angle_deg``; the
        eigenvalues and axis are None with fewer than 2 such motions.
    """
    E = np.asarray(T_base_ee, float)
    i, j = np.triu_indices(E.shape[0], 1)
    if setup == "eye_in_hand":
        R = np.swapaxes(E[i, :3, :3], 1, 2) @ E[j, :3, :3]
        frame = "flange"
    else:
        R = E[i, :3, :3] @ np.swapaxes(E[j, :3, :3], 1, 2)
        frame = "base"
    w = so3_log(R) if len(i) else np.zeros((0, 3))
    theta = np.linalg.norm(w, axis=1)
    keep = theta >= np.deg2rad(_MIN_ANGLE_DEG)
    out: dict[str, Any] = {"frame": frame, "n_motions": int(keep.sum()), "eigenvalues": None,
                           "least_covered_axis": None,
                           "median_angle_deg": float(np.degrees(np.median(theta[keep]))) if keep.any() else None}
    if keep.sum() < 2:
        return out
    a = w[keep] / theta[keep, None]
    M = np.einsum("k,ki,kj->ij", theta[keep], a, a) / theta[keep].sum()
    ev, vec = np.linalg.eigh(M)
    axis = vec[:, 0] * (1.0 if vec[np.argmax(np.abs(vec[:, 0])), 0] >= 0 else -1.0)
    out["eigenvalues"] = [float(v) for v in ev[::-1]]
    out["least_covered_axis"] = [float(v) for v in axis]
    return out


def image_coverage(uv: Sequence[Array], width: int, height: int) -> dict[str, Any]:
    """How much of the image the used views' corners cover.

    Parameters
    ----------
    uv : sequence of ndarray, each (M_i, 2)
        Detected corners of the used views, pixels.
    width, height : int
        Image size, pixels.

    Returns
    -------
    dict
        ``grid`` ([columns, rows]), ``covered_fraction`` (cells with at least one corner), ``hull_fraction`` (the
        convex hull of all corners over the image area), ``n_points``.
    """
    from scipy.spatial import ConvexHull, QhullError

    pts = np.concatenate([np.asarray(p, float).reshape(-1, 2) for p in uv]) if uv else np.zeros((0, 2))
    nx = IMAGE_GRID_COLUMNS
    ny = max(1, round(nx * height / width))
    counts, _, _ = np.histogram2d(pts[:, 0], pts[:, 1], bins=(nx, ny),
                                  range=((-0.5, width - 0.5), (-0.5, height - 0.5)))
    hull = 0.0
    if len(pts) >= 3:
        try:
            hull = float(ConvexHull(pts).volume) / (width * height)  # a 2-D hull's "volume" is its area
        except QhullError:  # collinear corners
            hull = 0.0
    return {"grid": [nx, ny], "covered_fraction": float(np.mean(counts > 0)), "hull_fraction": hull,
            "n_points": int(len(pts))}


def sigma_by_n(info: Array, X: Array, extra: Array | None = None) -> list[dict[str, float | int | None]]:
    """Predicted one-sigma of X with the first n views (root-sum-square over the axes), n = 3 .. N.

    Parameters
    ----------
    info : ndarray, shape (N, 12, 12)
        Each view's information on (X, Y), in dataset order (:func:`handeyecal.refine.view_information`).
    X : ndarray, shape (4, 4)
        The hand-eye transform (the translation error is that of its origin, :func:`handeyecal.plan.predicted_sigma`).
    extra : ndarray, shape (12, 12), optional
        Information added to every partial sum: the config's ``prior:`` values (a SCARA's height).

    Returns
    -------
    list of dict
        ``{"n", "rotation_deg", "translation_mm"}``, None where the first n views do not determine X.
    """
    from ..plan import sigma_curve

    return [{"n": n, "rotation_deg": None if np.isnan(r) else r, "translation_mm": None if np.isnan(t) else t}
            for n, r, t in sigma_curve(np.asarray(info, float), X, extra=extra)]


def refinement_information(refinement: Any, obs: Any, camera: Any, setup: str) -> Array:
    """Each view's information on (X, Y) from a refinement's own data, shape (N, 12, 12).

    Parameters
    ----------
    refinement : handeyecal.refine.RefinementResult
        Its X, Y, estimated flange poses, noise, corner inliers and used views.
    obs : CornerObservations
        The corners it was fitted to.
    camera : CameraModel
        The intrinsics (the refinement's own when it refined them).
    setup : {"eye_in_hand", "eye_to_hand"}

    Returns
    -------
    ndarray, shape (N, 12, 12)
        Zero for the views the refinement did not use; gross corner outliers are left out.
    """
    from ..refine import CornerObservations, view_information

    r = refinement
    keep = np.ones(obs.n_points, bool) if r.corner_inliers is None else np.asarray(r.corner_inliers, bool).copy()
    keep &= np.asarray(r.views.used, bool)[obs.view]
    sub = CornerObservations(obs.view[keep], obs.xyz_target[keep], obs.uv[keep])
    s_rob = (float(r.sigma_robot_rotation_rad), float(r.sigma_robot_translation_m))
    cam = r.camera if r.camera is not None else camera
    return view_information(sub, r.T_base_ee, cam, setup, r.X, r.Y, max(float(r.sigma_px), 1e-6),
                            s_rob if min(s_rob) > 0 else None)


def coverage_summary(setup: str, T_base_ee: Array, uv: Sequence[Array] | None,
                     image_size: tuple[int, int] | None) -> dict[str, Any]:
    """``result.json`` ``coverage``: rotation axes of the used views and image coverage of their corners.

    Parameters
    ----------
    setup : {"eye_in_hand", "eye_to_hand"}
    T_base_ee : ndarray, shape (N, 4, 4)
        The used views' flange poses.
    uv : sequence of ndarray or None
        Their detected corners, pixels (None without images).
    image_size : (int, int) or None
        (width, height), pixels.
    """
    return {
        "rotation_axes": rotation_axis_coverage(setup, T_base_ee),
        "image": None if uv is None or image_size is None else image_coverage(uv, *image_size),
    }
