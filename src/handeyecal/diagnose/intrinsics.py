"""Check of given intrinsics against the detected corners: does the camera model miss radial distortion?

Given intrinsics are often factory values with no distortion at all (RealSense colour streams report zeros), and
no hand-eye solver can tell: the PnP poses are fitted to the corners as well as the model allows and the
hand-eye residual only grows. :func:`check_distortion` asks the corners directly. Every view's target pose is
refined once with the given camera and once with the first radial coefficient ``k1`` free (shared by all views);
an F test on the two sums of squared residuals says whether the extra coefficient explains more than noise. A
significant coefficient that moves the corners by more than a third of a pixel is reported as a warning with both
RMS figures and the fitted ``k1``.

On the public ViSP data (RealSense D435, factory intrinsics without distortion) the three sets give k1 = 0.050,
0.063 and 0.057; ViSP's own calibration of that camera, quoted in its documentation, has k1 = 0.057. The 2025
eye-in-hand set is reported (corners 0.43 -> 0.29 px RMS, moved by 0.81 px); the eye-to-hand set's 32 tag corners
are too few for the test (p = 0.001).

This module is part of the math core and never imports OpenCV.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import replace
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import least_squares
from scipy.sparse import lil_matrix

from .._stats import f_sf
from ..camera import CameraModel
from ..errors import InvalidInputError
from ..se3 import as_transforms, se3_exp
from .checks import CheckReport, Finding, _fmt

Array = NDArray[np.float64]

__all__ = ["DISTORTION_ALPHA", "DISTORTION_MIN_SHIFT_PX", "check_distortion"]

#: The extra ``k1`` must be significant at this level (F test) ...
DISTORTION_ALPHA = 1e-6
#: ... and move the detected corners by at least this much (RMS, pixels), to be reported. On the public datasets
#: whose intrinsics include their distortion the fitted change moves them by 0.04 px or less; on the ViSP sets with
#: factory intrinsics without distortion by 0.5-0.9 px.
DISTORTION_MIN_SHIFT_PX = 0.3


def _with_k1_change(camera: CameraModel, dk1: float) -> CameraModel:
    """``camera`` with its first radial coefficient moved by ``dk1`` (pinhole: padded to 8 coefficients)."""
    d = camera.dist8.copy() if camera.model == "pinhole" else np.asarray(camera.dist, dtype=np.float64).copy()
    d[0] += dk1
    return replace(camera, dist=d)


def _project(camera: CameraModel, obj: Array, view: NDArray[np.intp], T_cam_target: Array) -> Array:
    """Pixels (M, 2) of the target points ``obj`` (M, 3), metres, each seen in view ``view`` (M,) at the pose
    ``T_cam_target[view]`` ((N, 4, 4), metres)."""
    R, t = T_cam_target[view, :3, :3], T_cam_target[view, :3, 3]
    return camera.project(np.einsum("mij,mj->mi", R, obj) + t)


def _fit(camera: CameraModel, obj: Array, uv: Array, view: NDArray[np.intp], T0: Array,
         free_k1: bool) -> tuple[Array, Any]:
    """Least squares over every view's pose (left perturbation in the camera frame) and optionally ``dk1``."""
    n = T0.shape[0]
    n_par = 6 * n + (1 if free_k1 else 0)

    def residuals(x: Array) -> Array:
        cam = _with_k1_change(camera, x[-1]) if free_k1 else camera
        T = se3_exp(x[: 6 * n].reshape(n, 6)) @ T0
        return (_project(cam, obj, view, T) - uv).ravel()

    rows = np.repeat(view, 2)  # u and v of each point
    sparsity = lil_matrix((rows.size, n_par), dtype=int)
    for i in range(n):
        sparsity[np.flatnonzero(rows == i)[:, None], np.arange(6 * i, 6 * i + 6)] = 1
    if free_k1:
        sparsity[:, -1] = 1
    sol = least_squares(residuals, np.zeros(n_par), jac_sparsity=sparsity, x_scale="jac", method="trf")
    return sol.fun, sol


def _k1_variance(jac: Any, view: NDArray[np.intp], n: int) -> float:
    """``(J^T J)^-1`` at the k1 column (its last), by eliminating each view's 6x6 pose block (Schur complement):
    memory and time linear in the views. Each residual row (u and v of one point) depends only on its view's six
    pose parameters and on k1. Written by hand: scipy's sparse solvers would factor the whole (6N + 1) system
    for one diagonal entry of its inverse; the dense inverse needed 5 GB at 1,000 views."""
    rows = np.repeat(view, 2)
    m = rows.size
    J = jac.tocsr() if hasattr(jac, "tocsr") else None
    if J is None:
        Jd = np.asarray(jac)
        P = Jd[np.arange(m)[:, None], 6 * rows[:, None] + np.arange(6)]
        jk = Jd[:, -1]
    else:
        P = J[np.arange(m)[:, None], 6 * rows[:, None] + np.arange(6)].toarray()
        jk = J[:, [J.shape[1] - 1]].toarray().ravel()
    A = np.zeros((n, 6, 6))
    np.add.at(A, rows, P[:, :, None] * P[:, None, :])
    b = np.zeros((n, 6))
    np.add.at(b, rows, P * jk[:, None])
    try:
        x = np.linalg.solve(A, b[:, :, None])[:, :, 0]
    except np.linalg.LinAlgError:
        return math.inf
    schur = float(jk @ jk - np.sum(b * x))
    return 1.0 / schur if schur > 0 else math.inf


def check_distortion(
    camera: CameraModel,
    corners: Sequence[tuple[ArrayLike, ArrayLike]],
    T_cam_target: ArrayLike,
    *,
    alpha: float = DISTORTION_ALPHA,
    min_shift_px: float = DISTORTION_MIN_SHIFT_PX,
) -> CheckReport:
    """Do the detected corners show radial distortion that the given intrinsics do not model?

    Parameters
    ----------
    camera : CameraModel
        The given intrinsics (pinhole or fisheye).
    corners : sequence of (object_points, uv)
        Per view: the detected target points (M_i, 3) in the target frame, metres, and their pixels (M_i, 2).
    T_cam_target : array_like, shape (N, 4, 4)
        The views' PnP target poses (the start of the refit), metres.
    alpha : float
        Significance level of the F test for the extra coefficient.
    min_shift_px : float
        The fitted coefficient must move the detected corners by at least this much (RMS, pixels).

    Returns
    -------
    CheckReport
        A ``distortion_mismatch`` warning when ``k1`` fitted to the corners is significant and moves them by at
        least ``min_shift_px``; ``figures``: ``rms_px`` (given intrinsics), ``rms_px_k1``, ``k1_given``,
        ``k1_fitted``, ``k1_sigma``, ``p_value``, ``dof``, and ``shift_rms_px`` / ``shift_max_px`` (how far the
        fitted coefficient moves the corners). No finding and ``{"skipped": reason}`` when there
        are too few residuals to test.

    Raises
    ------
    InvalidInputError
        Corner and pose counts that differ, or malformed corner arrays.
    """
    T0 = as_transforms(T_cam_target, "T_cam_target")
    if len(corners) != len(T0):
        raise InvalidInputError(f"check_distortion: {len(corners)} corner sets but {len(T0)} target poses")
    objs, uvs = [], []
    for i, (p, q) in enumerate(corners):
        p, q = np.asarray(p, dtype=np.float64), np.asarray(q, dtype=np.float64)
        if p.ndim != 2 or p.shape[1] != 3 or q.shape != (p.shape[0], 2):
            raise InvalidInputError(
                f"check_distortion: view {i}: expected object points (M, 3) and pixels (M, 2), got {p.shape} "
                f"and {q.shape}"
            )
        objs.append(p)
        uvs.append(q)
    n = len(objs)
    view = np.repeat(np.arange(n), [len(p) for p in objs])
    obj, uv = np.concatenate(objs), np.concatenate(uvs)
    m = 2 * view.size
    dof = m - 6 * n - 1
    if dof < 5:
        return CheckReport((), {"skipped": f"too few corners ({view.size}) for {n} views"})
    r0, _ = _fit(camera, obj, uv, view, T0, free_k1=False)
    r1, sol = _fit(camera, obj, uv, view, T0, free_k1=True)
    rss0, rss1 = float(r0 @ r0), float(r1 @ r1)
    rms0, rms1 = math.sqrt(rss0 / (m / 2)), math.sqrt(rss1 / (m / 2))  # per corner (both axes)
    s2 = rss1 / dof
    F = max(rss0 - rss1, 0.0) / max(s2, 1e-300)
    p_value = float(f_sf(F, 1, dof))
    cov_k1 = _k1_variance(sol.jac, view, n) * s2
    k1_given = float(camera.dist[0]) if np.size(camera.dist) else 0.0
    k1_fit = k1_given + float(sol.x[-1])
    # how far the fitted coefficient moves the detected corners (at the refitted poses)
    T = se3_exp(sol.x[: 6 * n].reshape(n, 6)) @ T0
    shift = np.linalg.norm(_project(_with_k1_change(camera, float(sol.x[-1])), obj, view, T)
                           - _project(camera, obj, view, T), axis=1)
    shift_rms = float(np.sqrt(np.mean(shift**2)))
    figures = {
        "rms_px": rms0,
        "rms_px_k1": rms1,
        "k1_given": k1_given,
        "k1_fitted": k1_fit,
        "k1_sigma": math.sqrt(cov_k1) if math.isfinite(cov_k1) else None,
        "p_value": p_value,
        "dof": int(dof),
        "shift_rms_px": shift_rms,
        "shift_max_px": float(shift.max()),
    }
    findings: list[Finding] = []
    if p_value < alpha and shift_rms >= min_shift_px:
        sig = f" +- {_fmt(math.sqrt(cov_k1), 2)}" if math.isfinite(cov_k1) else ""
        findings.append(
            Finding(
                "distortion_mismatch",
                "warning",
                f"the corners show radial distortion the given intrinsics do not model: with k1 = {_fmt(k1_fit, 3)}"
                f"{sig} (given: {_fmt(k1_given, 3)}) they fit with {_fmt(rms1, 3)} px RMS instead of {_fmt(rms0, 3)}"
                f" px, and that distortion moves them by {_fmt(shift_rms, 2)} px RMS (up to "
                f"{_fmt(float(shift.max()), 2)} px), which biases every target pose",
                "calibrate the intrinsics with distortion (factory intrinsics often have none), or let the "
                "adjustment estimate it: refine.intrinsics: [k1] (or [k1, k2]; true refines every intrinsic)",
                value=shift_rms,
                unit="px",
            )
        )
    return CheckReport(tuple(findings), figures)
