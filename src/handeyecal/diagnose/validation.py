"""Validation after solving: how well does the calibration predict what it has not seen, and should it be used?

- :func:`loo_validation`: leave-one-view-out prediction error. Each view in turn is left out, the calibration is
  fitted on the others (any fit function: the closed forms by default, the maximum-likelihood refinement when
  the caller passes it), and the held-out view's target pose is predicted from its robot pose:
  ``T_cam_target = inv(X) @ inv(A_i) @ Y`` (``A_i = T_base_ee_i`` eye-in-hand, ``T_ee_base_i`` eye-to-hand;
  ``docs/conventions.md``). The error against the measured pose is what a user would see on a new view: it
  contains the calibration's error and the measurement noise of that view.
- :func:`transform_consistency`: the fixed transform Y seen from every view, ``Y_i = A_i @ X @ inv(B_i)``
  (``T_base_target`` eye-in-hand, ``T_ee_target`` eye-to-hand), and its spread.
- :func:`solver_agreement`: every closed-form solver on the same data, and the spread of their hand-eye
  transforms. Agreement proves nothing (swapped inputs give similar answers from every method); disagreement
  beyond the uncertainty means that the data do not fit one rigid model.
- :func:`verdict`: ``"good"``, ``"usable"`` or ``"do_not_use"``, with the reasons.
- :func:`diagnose`: all of the above and the checks before solving (:func:`handeyecal.diagnose.run_checks`) in
  one call, laid out for ``result.json``.

This module is part of the math core and never imports OpenCV.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..camera import CameraModel
from ..errors import DataError, InvalidInputError
from ..problem import absolute_form, calibrate_poses, chordal_mean, frame_names
from ..refine.uncertainty import Stability, Uncertainty, jackknife_stability
from ..se3 import as_transforms, invert, rotation_distance, transform_points
from .checks import (
    SEVERITIES,
    CheckReport,
    Finding,
    _fmt,
    _inputs,
    _list_views,
    _names,
    run_checks,
    worst_severity,
)
from .intrinsics import check_distortion as _check_distortion

Array = NDArray[np.float64]

__all__ = [
    "LEVELS",
    "Agreement",
    "Consistency",
    "Diagnosis",
    "LooReport",
    "StabilityReport",
    "Verdict",
    "diagnose",
    "loo_validation",
    "predict_target_poses",
    "sigmas_X",
    "solver_agreement",
    "stability_report",
    "transform_consistency",
    "verdict",
]

#: Verdict levels, best first.
LEVELS = ("good", "usable", "do_not_use")

#: Verdict thresholds on the median leave-one-out error: "good" below these ...
GOOD_MM = 2.0
GOOD_DEG = 0.2
#: ... "usable" below these, "do_not_use" above.
USABLE_MM = 5.0
USABLE_DEG = 0.5

#: A used view's leave-one-out error is an outlier when it exceeds, over the other used views, their median + this
#: many robust sigmas (1.4826 MAD), twice their median and a floor, and LOO_GAP times the largest of those that are
#: not outliers themselves (see :func:`_outlier_views`).
LOO_K_SIGMA = 3.0
LOO_GAP = 2.0
LOO_FLOOR_MM = 1.0
LOO_FLOOR_DEG = 0.1
LOO_FLOOR_PX = 1.0

#: Solver agreement without an uncertainty: spreads below these are never reported.
AGREEMENT_DEG = 0.5
AGREEMENT_MM = 5.0
#: With an uncertainty: spreads above this many sigmas (norm of the per-axis sigmas) are reported ...
AGREEMENT_K_SIGMA = 5.0
#: ... but never below these.
AGREEMENT_FLOOR_DEG = 0.05
AGREEMENT_FLOOR_MM = 0.5

#: A fit function: ``fit(T_base_ee, T_cam_target, setup)`` returning a result with ``X`` and ``Y`` attributes
#: (:class:`handeyecal.HandEyeResult`, the refinement's result) or a tuple ``(X, Y)``.
FitFunction = Callable[[Array, Array, str], Any]

#: Per-view corners: for each view ``(p_target (M, 3) metres, uv (M, 2) pixels)``, or None for a view without.
Corners = Sequence["tuple[ArrayLike, ArrayLike] | None"]


def _float_list(a: Array) -> list[float | None]:
    return [float(v) if math.isfinite(v) else None for v in np.asarray(a, dtype=np.float64).ravel()]


def _nan_stat(fn: Callable[[Array], Any], a: Array) -> float | None:
    a = np.asarray(a, dtype=np.float64)
    a = a[np.isfinite(a)]
    return float(fn(a)) if a.size else None


def _default_fit(T_base_ee: Array, T_cam_target: Array, setup: str) -> Any:
    return calibrate_poses(T_base_ee, T_cam_target, setup, method="closed_form")


def _as_xy(result: Any) -> tuple[Array, Array]:
    if hasattr(result, "X") and hasattr(result, "Y"):
        X, Y = result.X, result.Y
    else:
        X, Y = result
    return as_transforms(X, "X", single=True), as_transforms(Y, "Y", single=True)


def predict_target_poses(T_base_ee: ArrayLike, X: ArrayLike, Y: ArrayLike, setup: str) -> Array:
    """Target poses in the camera frame predicted from flange poses and a calibration.

    ``A_i X = Y B_i`` with ``B_i = T_target_cam_i`` gives ``T_cam_target_i = inv(X) @ inv(A_i) @ Y``: eye-in-hand
    ``inv(T_ee_cam) @ inv(T_base_ee_i) @ T_base_target``, eye-to-hand ``inv(T_base_cam) @ T_base_ee_i @
    T_ee_target`` (``docs/conventions.md``).

    Parameters
    ----------
    T_base_ee : array_like, shape (N, 4, 4) or (4, 4)
        Flange poses in the robot base, metres.
    X, Y : array_like, shape (4, 4)
        The calibration (``T_ee_cam``, ``T_base_target`` eye-in-hand; ``T_base_cam``, ``T_ee_target``
        eye-to-hand).
    setup : {"eye_in_hand", "eye_to_hand"}

    Returns
    -------
    ndarray, shape (N, 4, 4)
    """
    E = as_transforms(T_base_ee, "T_base_ee")
    X = as_transforms(X, "X", single=True)
    Y = as_transforms(Y, "Y", single=True)
    A, _ = absolute_form(setup, E, E)
    return invert(X) @ invert(A) @ Y


# ----------------------------------------------------------------------------------------------------------------
# leave-one-view-out
# ----------------------------------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class LooReport:
    """Leave-one-view-out prediction errors.

    Attributes
    ----------
    translation_mm : ndarray, shape (N,)
        Distance between the predicted and the measured target origin in the camera frame, millimetres (NaN for a
        view whose fold could not be fitted).
    center_mm : ndarray, shape (N,)
        The same for the point ``center_point_m`` of the target (its centre), millimetres: the error where the
        target actually is, not at its corner.
    rotation_deg : ndarray, shape (N,)
        Rotation angle between the predicted and the measured target pose, degrees.
    reprojection_rms_px : ndarray, shape (N,) or None
        RMS distance between the detected corners and the target points projected under the predicted pose,
        pixels (NaN for views without corners); None without a camera model and corners.
    center_point_m : ndarray, shape (3,)
        The target point of ``center_mm``, target frame, metres.
    T_cam_target_predicted : ndarray, shape (N, 4, 4)
        Each view's target pose predicted by the fit without that view, metres (NaN where the fold failed).
    failed : dict of int to str
        Views whose fold could not be fitted, with the reason.
    fit_name : str
        What fitted the folds.
    findings : tuple of Finding
        ``"loo_outlier"`` (warning): views predicted much worse than the others.
    X_folds, Y_folds : ndarray, shape (N, 4, 4)
        Each fold's estimate of X and Y, metres (NaN where the fold failed): the jackknife's input
        (:func:`handeyecal.refine.uncertainty.jackknife_stability`).
    used : ndarray of bool, shape (N,)
        The views the calibration used (False: excluded by the refinement). The summary and the outlier rule are
        over the used views; the per-view arrays cover all N (an excluded view's fold predicts it from the views
        the result rests on).
    """

    translation_mm: Array
    center_mm: Array
    rotation_deg: Array
    reprojection_rms_px: Array | None
    center_point_m: Array
    T_cam_target_predicted: Array
    failed: dict[int, str] = field(default_factory=dict)
    fit_name: str = ""
    findings: tuple[Finding, ...] = ()
    X_folds: Array = field(default_factory=lambda: np.zeros((0, 4, 4)))
    Y_folds: Array = field(default_factory=lambda: np.zeros((0, 4, 4)))
    used: Array = field(default_factory=lambda: np.zeros(0, dtype=bool))

    def __post_init__(self) -> None:
        n = self.translation_mm.shape[0]
        used = np.ones(n, dtype=bool) if self.used.shape != (n,) else np.asarray(self.used, dtype=bool)
        object.__setattr__(self, "used", used)

    @property
    def n_views(self) -> int:
        """Number of views N."""
        return int(self.translation_mm.shape[0])

    def summary(self) -> dict[str, float | None]:
        """Median and maximum of each error over the used views that could be fitted."""
        out: dict[str, float | None] = {}
        for name, a in (
            ("translation_mm", self.translation_mm),
            ("center_mm", self.center_mm),
            ("rotation_deg", self.rotation_deg),
            ("reprojection_rms_px", self.reprojection_rms_px),
        ):
            if a is None:
                continue
            out[f"median_{name}"] = _nan_stat(np.median, a[self.used])
            out[f"max_{name}"] = _nan_stat(np.max, a[self.used])
        return out

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dictionary: summary, per-view arrays, failures, findings."""
        return {
            "fit": self.fit_name,
            "summary": self.summary(),
            "center_point_m": self.center_point_m.tolist(),
            "translation_mm": _float_list(self.translation_mm),
            "center_mm": _float_list(self.center_mm),
            "rotation_deg": _float_list(self.rotation_deg),
            "reprojection_rms_px": None
            if self.reprojection_rms_px is None
            else _float_list(self.reprojection_rms_px),
            "failed": {str(k): v for k, v in self.failed.items()},
            "used": self.used.tolist(),
            "findings": [f.to_dict() for f in self.findings],
        }


def _check_corners(corners: Corners, n: int) -> list[tuple[Array, Array] | None]:
    if len(corners) != n:
        raise InvalidInputError(f"corners: expected {n} entries, one per view (None for none), got {len(corners)}")
    out: list[tuple[Array, Array] | None] = []
    for i, c in enumerate(corners):
        if c is None:
            out.append(None)
            continue
        p = np.asarray(c[0], dtype=np.float64)
        uv = np.asarray(c[1], dtype=np.float64)
        if p.ndim != 2 or p.shape[1] != 3 or uv.shape != (p.shape[0], 2):
            raise InvalidInputError(
                f"corners[{i}]: expected object points (M, 3) and pixels (M, 2), got {p.shape} and {uv.shape}",
                index=i,
            )
        if not (np.isfinite(p).all() and np.isfinite(uv).all()):
            raise InvalidInputError(f"corners[{i}]: contains NaN or infinity", index=i)
        out.append((p, uv))
    return out


def _outlier_views(err: Array, floor: float, used: NDArray[np.bool_] | None = None
                   ) -> tuple[NDArray[np.intp], float, float]:
    """The used views predicted much worse than the others; the threshold the least clear of them exceeded
    (without outliers: the one the largest error stayed below); the largest error of the rest.

    With the used views' errors sorted, largest first, the m largest are outliers when the m-th exceeds, over the
    rest, ``max(median + LOO_K_SIGMA * 1.4826 MAD, 2 * median, floor)`` (so that it is not measured against a spread
    it inflates itself) and ``LOO_GAP`` times the largest of the rest (a clear gap: the tail of a smooth
    distribution is not an outlier); m is the largest such count, at most half the used views. With fewer than
    five used views nothing is an outlier.
    """
    ok = np.isfinite(err) & (np.ones(err.shape, bool) if used is None else used)
    n = int(ok.sum())
    if n < 5:
        return np.zeros(0, dtype=np.intp), math.inf, math.nan
    order = np.flatnonzero(ok)[np.argsort(-err[ok], kind="stable")]
    e = err[order]
    best, limit = 0, math.inf
    for m in range(1, n // 2 + 1):
        rest = e[m:]
        med = float(np.median(rest))
        mad = 1.4826 * float(np.median(np.abs(rest - med)))
        thr = max(med + LOO_K_SIGMA * mad, 2.0 * med, floor, LOO_GAP * float(rest[0]))
        if m == 1:
            limit = thr
        if e[m - 1] > thr:
            best, limit = m, thr
    return np.sort(order[:best]).astype(np.intp), limit, float(e[best])


def loo_validation(
    T_base_ee: ArrayLike,
    T_cam_target: ArrayLike,
    setup: str,
    *,
    fit: FitFunction | None = None,
    fold_fit: Callable[[NDArray[np.bool_]], Any] | None = None,
    camera: CameraModel | None = None,
    corners: Corners | None = None,
    target_center_m: ArrayLike | None = None,
    view_names: Sequence[str] | None = None,
    joints: ArrayLike | None = None,
    excluded_views: Sequence[int] = (),
    max_folds: int | None = None,
) -> LooReport:
    """Leave-one-view-out prediction error of a calibration.

    For each view k: fit on the other views, predict the target pose of view k from its flange pose
    (:func:`predict_target_poses`) and compare with the measured one: translation of the target origin and of the
    target centre (millimetres), rotation (degrees) and, given a camera model and the view's corners, the RMS
    reprojection error of the corners under the predicted pose (pixels, :meth:`handeyecal.CameraModel.project`).

    Parameters
    ----------
    T_base_ee : array_like, shape (N, 4, 4)
        Flange poses in the robot base, metres (``docs/conventions.md``).
    T_cam_target : array_like, shape (N, 4, 4)
        Measured target poses in the camera frame, metres.
    setup : {"eye_in_hand", "eye_to_hand"}
    fit : callable, optional
        ``fit(T_base_ee, T_cam_target, setup)`` -> a result with ``X`` and ``Y`` (or a tuple ``(X, Y)``) for N-1
        views. Default: ``handeyecal.calibrate_poses(..., method="closed_form")``, the closed forms. A fold whose fit
        raises :class:`~handeyecal.errors.DataError` (degenerate without that view) is recorded in ``failed``.
    fold_fit : callable, optional
        ``fold_fit(keep)`` -> a result with ``X`` and ``Y`` fitted on the views where the boolean mask ``keep``
        (N,) is true; replaces ``fit`` when the estimator needs more than the poses (for example the corners of
        the kept views, as the pipeline's reprojection refinement does). A result with a ``target_scale``
        attribute (the refinement's estimate of the target's true size over the configured one) is judged with
        the target at that size: the corners' points and the measured poses' translations are scaled by it; one
        with a ``camera`` attribute (refined intrinsics) projects the corners with that camera.
    camera : CameraModel, optional
        Intrinsics, for the pixel error (with ``corners``).
    corners : sequence, optional
        One entry per view: ``(p_target (M, 3) metres, uv (M, 2) pixels)``, the target points and where they were
        detected, or None.
    target_center_m : array_like, shape (3,), optional
        The target point whose predicted position ``center_mm`` measures, target frame, metres. Default: the
        centre of all corner object points given, else the target origin.
    view_names : sequence of str, optional
        Names of the views for the messages.
    joints : array_like, shape (N, J), optional
        Joint angles of the views. A fold result with ``kinematic_flange_poses`` (a refinement that estimated the
        arm's joint offsets) predicts the held-out view from its recorded pose corrected by the fold's offsets
        (its joint angles are known; the offsets come from the other views).
    excluded_views : sequence of int
        Positions of the views the calibration excluded: their folds are fitted and reported, but the summary and
        the outlier rule (``"loo_outlier"``, :func:`_outlier_views`) are over the used views.
    max_folds : int, optional
        With more views than this, only this many folds are fitted, evenly spread over the views (each fold is a
        whole refit, so N folds cost N times the calibration: hours at 1,000 views); the others stay NaN and the
        ``"loo_subset"`` note says so. Default: every view.

    Returns
    -------
    LooReport

    Raises
    ------
    InvalidInputError
        Invalid poses, unequal counts, malformed corners.
    DataError
        Fewer than 4 views (each fold needs 3).
    """
    E, C = _inputs(T_base_ee, T_cam_target, setup)
    N = E.shape[0]
    names = _names(view_names, N)
    if N < 4:
        raise DataError(f"leave-one-out validation needs at least 4 views (3 per fold), got {N}")
    corner_list = _check_corners(corners, N) if corners is not None else None
    if target_center_m is not None:
        center = np.asarray(target_center_m, dtype=np.float64).reshape(-1)
        if center.shape != (3,) or not np.isfinite(center).all():
            raise InvalidInputError(f"target_center_m: expected a finite (3,) point, got shape {center.shape}")
    elif corner_list is not None and any(c is not None for c in corner_list):
        pts = np.unique(np.concatenate([c[0] for c in corner_list if c is not None]), axis=0)
        center = 0.5 * (pts.min(axis=0) + pts.max(axis=0))
    else:
        center = np.zeros(3)
    fit_fn = fit or _default_fit
    fit_name = "calibrate_poses(method='closed_form')" if fit is None else getattr(fit, "__name__", type(fit).__name__)
    if fold_fit is not None:
        fit_name = getattr(fold_fit, "__name__", type(fold_fit).__name__)

    trans = np.full(N, np.nan)
    cen = np.full(N, np.nan)
    rot = np.full(N, np.nan)
    px = np.full(N, np.nan) if (camera is not None and corner_list is not None) else None
    C_pred_all = np.full((N, 4, 4), np.nan)
    X_all, Y_all = np.full((N, 4, 4), np.nan), np.full((N, 4, 4), np.nan)
    failed: dict[int, str] = {}
    folds = np.arange(N)
    if max_folds is not None and N > max_folds:
        folds = np.unique(np.linspace(0, N - 1, max(int(max_folds), 3)).round().astype(np.intp))
    for k in folds:
        keep = np.arange(N) != k
        try:
            res = fold_fit(keep) if fold_fit is not None else fit_fn(E[keep], C[keep], setup)
            X, Y = _as_xy(res)
        except DataError as exc:
            failed[k] = str(exc)
            continue
        X_all[k], Y_all[k] = X, Y
        s = float(getattr(res, "target_scale", 1.0))
        C_k = C[k].copy()
        C_k[:3, 3] *= s  # the measured pose of a target of the fitted size (PnP lengths scale with the target)
        E_k = E[k]
        if joints is not None and getattr(res, "joint_offsets", None) is not None:
            E_k = res.kinematic_flange_poses(E[k][None], np.asarray(joints, dtype=np.float64)[k][None])[0]
        C_pred = C_pred_all[k] = predict_target_poses(E_k, X, Y, setup)[0]
        trans[k] = 1e3 * float(np.linalg.norm(C_pred[:3, 3] - C_k[:3, 3]))
        d_center = transform_points(C_pred, s * center[None]) - transform_points(C_k, s * center[None])
        cen[k] = 1e3 * float(np.linalg.norm(d_center))
        rot[k] = float(np.rad2deg(rotation_distance(C_pred, C_k)))
        if px is not None and corner_list is not None and corner_list[k] is not None:
            p, uv = corner_list[k]
            cam = getattr(res, "camera", None) or camera  # a fold that refined the intrinsics projects with its own
            uv_pred = cam.project(transform_points(C_pred, s * p))  # type: ignore[union-attr]
            d2 = np.sum((uv_pred - uv) ** 2, axis=1)
            px[k] = float(np.sqrt(np.mean(d2))) if np.isfinite(d2).all() else math.inf

    findings: list[Finding] = []
    used_mask = np.ones(N, dtype=bool)
    used_mask[np.asarray(list(excluded_views), dtype=np.intp)] = False
    finding = _loo_outlier_finding(cen, rot, px, used_mask, names)
    if finding is not None:
        findings.append(finding)
    if failed:
        findings.append(
            Finding(
                "loo_fold_failed",
                "warning",
                f"without {_list_views(sorted(failed), names)} the other views cannot be solved ("
                + next(iter(failed.values())) + ")",
                "these views carry the only rotation about some axis: add views rotated about other axes",
                value=float(len(failed)),
                unit="views",
                views=tuple(sorted(failed)),
            )
        )
    if folds.size < N:
        findings.append(Finding(
            "loo_subset", "info",
            f"{N} views: the leave-one-view-out validation refits {folds.size} folds, evenly spread over them (each "
            f"fold is a whole calibration); its medians and the jackknife are over those",
            "nothing to do: the evenly spread folds estimate what all of them would show",
            value=float(folds.size), unit="folds",
        ))
    return LooReport(trans, cen, rot, px, center, C_pred_all, failed, fit_name, tuple(findings), X_all, Y_all,
                     used_mask)


def _loo_outlier_finding(cen: Array, rot: Array, px: Array | None, used: NDArray[np.bool_],
                         names: Sequence[str]) -> Finding | None:
    """The ``"loo_outlier"`` warning: used views whose held-out error (target centre mm, rotation deg, corner RMS
    px) is an outlier among the used views (:func:`_outlier_views`), each with its figure, the rest's largest and
    the threshold (how close the decision was)."""
    parts: list[str] = []
    views: set[int] = set()
    worst = (0.0, math.nan, "")  # (error / threshold, error, unit) of the clearest outlier
    for err, floor, unit, digits in ((cen, LOO_FLOOR_MM, "mm", 3), (rot, LOO_FLOOR_DEG, "deg", 3),
                                     (px, LOO_FLOOR_PX, "px", 2)):
        if err is None:
            continue
        out, thr, rest_max = _outlier_views(err, floor, used)
        if not out.size:
            continue
        views.update(out.tolist())
        each = ", ".join(f"{names[k]} {_fmt(float(err[k]), digits)} {unit}" for k in out)
        parts.append(f"{each}, where the other used views reach {_fmt(rest_max, digits)} {unit} "
                     f"(outlier limit {_fmt(thr, digits)} {unit})")
        k = int(out[np.argmax(err[out])])
        if err[k] / thr > worst[0]:
            worst = (float(err[k] / thr), float(err[k]), unit)
    if not views:
        return None
    v = sorted(views)
    return Finding(
        "loo_outlier",
        "warning",
        f"{_list_views(v, names)} ({len(v)} of {int(used.sum())} used views) "
        f"{'is' if len(v) == 1 else 'are'} predicted much worse than the others when left out: "
        + "; ".join(parts),
        "check these views' robot poses (recorded while the arm was still moving? the right pose for the image?) "
        "and their target detections; remove a view that is wrong",
        value=worst[1],
        unit=worst[2],
        views=tuple(v),
    )


# ----------------------------------------------------------------------------------------------------------------
# consistency of the fixed transform
# ----------------------------------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class Consistency:
    """The fixed transform Y (``T_base_target`` or ``T_ee_target``) as seen from every view.

    Attributes
    ----------
    name : str
        Frame name of Y.
    Y_mean : ndarray, shape (4, 4)
        Chordal mean of the per-view ``Y_i = A_i @ X @ inv(B_i)``, metres.
    rotation_deviation_deg, translation_deviation_mm : ndarray, shape (N,)
        Each ``Y_i``'s rotation angle (degrees) and translation distance (millimetres) from ``Y_mean``.
    used : ndarray of bool, shape (N,)
        The views the calibration used: ``Y_mean`` and the statistics (RMS, largest, worst view) are over these;
        the deviations are given for every view.
    """

    name: str
    Y_mean: Array
    rotation_deviation_deg: Array
    translation_deviation_mm: Array
    used: Array = field(default_factory=lambda: np.zeros(0, dtype=bool))

    def __post_init__(self) -> None:
        n = self.rotation_deviation_deg.shape[0]
        used = np.ones(n, dtype=bool) if self.used.shape != (n,) else np.asarray(self.used, dtype=bool)
        object.__setattr__(self, "used", used)

    @property
    def std_rotation_deg(self) -> float:
        """RMS rotation deviation over the used views, degrees."""
        return float(np.sqrt(np.mean(self.rotation_deviation_deg[self.used] ** 2)))

    @property
    def std_translation_mm(self) -> float:
        """RMS translation deviation over the used views, millimetres."""
        return float(np.sqrt(np.mean(self.translation_deviation_mm[self.used] ** 2)))

    @property
    def max_rotation_deg(self) -> float:
        """Largest rotation deviation over the used views, degrees."""
        return float(np.max(self.rotation_deviation_deg[self.used]))

    @property
    def max_translation_mm(self) -> float:
        """Largest translation deviation over the used views, millimetres."""
        return float(np.max(self.translation_deviation_mm[self.used]))

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dictionary."""
        return {
            "name": self.name,
            "std_rotation_deg": self.std_rotation_deg,
            "std_translation_mm": self.std_translation_mm,
            "max_rotation_deg": self.max_rotation_deg,
            "max_translation_mm": self.max_translation_mm,
            "worst_view_rotation": int(np.flatnonzero(self.used)[np.argmax(self.rotation_deviation_deg[self.used])]),
            "worst_view_translation": int(
                np.flatnonzero(self.used)[np.argmax(self.translation_deviation_mm[self.used])]),
            "rotation_deviation_deg": _float_list(self.rotation_deviation_deg),
            "translation_deviation_mm": _float_list(self.translation_deviation_mm),
            "used": self.used.tolist(),
        }


def transform_consistency(T_base_ee: ArrayLike, T_cam_target: ArrayLike, setup: str, X: ArrayLike,
                          used: ArrayLike | None = None) -> Consistency:
    """Spread of the fixed transform Y over the views, given the hand-eye transform X.

    ``Y_i = A_i @ X @ inv(B_i)`` (``docs/conventions.md``): eye-in-hand ``T_base_ee_i @ T_ee_cam @
    T_cam_target_i`` (``T_base_target``), eye-to-hand ``T_ee_base_i @ T_base_cam @ T_cam_target_i``
    (``T_ee_target``). A rigid setup and exact poses give the same ``Y_i`` in every view.

    Parameters
    ----------
    T_base_ee, T_cam_target : array_like, shape (N, 4, 4)
        Measured poses, metres.
    setup : {"eye_in_hand", "eye_to_hand"}
    X : array_like, shape (4, 4)
        The hand-eye transform (``T_ee_cam`` or ``T_base_cam``).
    used : array_like of bool, shape (N,), optional
        The views the calibration used (default all): the mean and the statistics are over these.

    Returns
    -------
    Consistency
    """
    E, C = _inputs(T_base_ee, T_cam_target, setup)
    X = as_transforms(X, "X", single=True)
    n = E.shape[0]
    mask = np.ones(n, dtype=bool) if used is None else np.asarray(used, dtype=bool).reshape(-1)
    if mask.shape != (n,) or not mask.any():
        raise InvalidInputError(f"used: expected {n} flags with at least one True, got shape {mask.shape}")
    A, B = absolute_form(setup, E, C)
    Yi = A @ X @ invert(B)
    Ym = chordal_mean(Yi[mask])
    return Consistency(
        name=frame_names(setup)[1],
        Y_mean=Ym,
        rotation_deviation_deg=np.rad2deg(rotation_distance(Ym, Yi)),
        translation_deviation_mm=1e3 * np.linalg.norm(Yi[:, :3, 3] - Ym[:3, 3], axis=1),
        used=mask,
    )


# ----------------------------------------------------------------------------------------------------------------
# agreement of the closed-form solvers
# ----------------------------------------------------------------------------------------------------------------
def _sigma_norms(uncertainty: ArrayLike | None) -> tuple[float, float] | None:
    """Norms of the rotation (deg) and translation (mm) per-axis sigmas of a (6,) sigma or (6, 6) covariance of
    (rotation, origin translation)."""
    if uncertainty is None:
        return None
    u = np.asarray(uncertainty, dtype=np.float64)
    if u.shape == (6, 6):
        d = np.diag(u)
        if (d < 0).any() or not np.isfinite(d).all():
            raise InvalidInputError("uncertainty: the covariance has negative or non-finite variances")
        sigma = np.sqrt(d)
    elif u.shape == (6,):
        sigma = u
    else:
        raise InvalidInputError(
            f"uncertainty: expected per-axis sigmas (6,) (rad, rad, rad, m, m, m) or a (6, 6) covariance of "
            f"(rotation, origin translation), got shape {u.shape}"
        )
    if (sigma < 0).any() or not np.isfinite(sigma).all():
        raise InvalidInputError("uncertainty: sigmas must be finite and non-negative")
    return float(np.rad2deg(np.linalg.norm(sigma[:3]))), float(1e3 * np.linalg.norm(sigma[3:]))


@dataclass(frozen=True, eq=False)
class Agreement:
    """Hand-eye transforms of every closed-form solver and their spread.

    Attributes
    ----------
    X_by_method : dict of str to ndarray (4, 4)
        X from each solver that ran.
    failed : dict of str to str
        Solvers that raised, with the reason.
    spread_rotation_deg, spread_translation_mm : float
        Largest pairwise rotation angle (degrees) and translation distance (millimetres) between the X's.
    allowed_rotation_deg, allowed_translation_mm : float
        What the uncertainty (or, without one, the default tolerance) allows.
    findings : tuple of Finding
        ``"solver_disagreement"`` (warning) when a spread exceeds what is allowed.
    """

    X_by_method: dict[str, Array]
    failed: dict[str, str]
    spread_rotation_deg: float
    spread_translation_mm: float
    allowed_rotation_deg: float
    allowed_translation_mm: float
    findings: tuple[Finding, ...] = ()

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dictionary."""
        return {
            "methods": sorted(self.X_by_method),
            "failed": dict(self.failed),
            "spread_rotation_deg": self.spread_rotation_deg,
            "spread_translation_mm": self.spread_translation_mm,
            "allowed_rotation_deg": self.allowed_rotation_deg,
            "allowed_translation_mm": self.allowed_translation_mm,
            "X_by_method": {k: v.tolist() for k, v in sorted(self.X_by_method.items())},
            "findings": [f.to_dict() for f in self.findings],
        }


def solver_agreement(
    T_base_ee: ArrayLike,
    T_cam_target: ArrayLike,
    setup: str,
    *,
    methods: Sequence[str] | None = None,
    uncertainty: ArrayLike | None = None,
    k_sigma: float = AGREEMENT_K_SIGMA,
    tolerance_deg: float = AGREEMENT_DEG,
    tolerance_mm: float = AGREEMENT_MM,
) -> Agreement:
    """Solve with every closed form (AX=XB and AX=YB) and measure how far their hand-eye transforms spread.

    With ``uncertainty`` (the calibration's per-axis sigmas of X: rotation, and translation of X's origin; or the
    6x6 covariance of the same six quantities) the spread is reported when it exceeds ``k_sigma`` times the norm of
    the sigmas (rotation and translation separately; never less than 0.05 deg and 0.5 mm); without it, when it
    exceeds ``tolerance_deg`` or ``tolerance_mm``. Closed forms on consistent data differ by about their own
    estimation error (a few times the ML sigma); a spread beyond that means that they weigh data differently that
    do not fit one rigid model (wrong poses, time skew, a flexible mount).

    Parameters
    ----------
    T_base_ee, T_cam_target : array_like, shape (N, 4, 4)
        Measured poses, metres.
    setup : {"eye_in_hand", "eye_to_hand"}
    methods : sequence of str, optional
        Solvers to run; default every one (``handeyecal.AXXB_METHODS + handeyecal.AXYB_METHODS``).
    uncertainty : array_like, shape (6,) or (6, 6), optional
        Per-axis sigmas (rad, rad, rad, m, m, m) of X's rotation and of the translation of its origin
        (``Uncertainty.sigma_X_rotation_deg`` / ``sigma_X_translation_mm`` in SI units), or their covariance. Not
        the left-tangent covariance ``Uncertainty.cov_X``: its ``v`` part also holds the rotation error times the
        lever arm to the parent frame's origin.
    k_sigma, tolerance_deg, tolerance_mm : float
        See above.

    Returns
    -------
    Agreement
    """
    from ..errors import DegenerateDataError
    from ..solvers import AXXB_METHODS, AXYB_METHODS

    E, C = _inputs(T_base_ee, T_cam_target, setup)
    names = tuple(methods) if methods is not None else (*AXXB_METHODS, *AXYB_METHODS)
    Xs: dict[str, Array] = {}
    failed: dict[str, str] = {}
    for m in names:
        try:
            Xs[m] = calibrate_poses(E, C, setup, method=m).X
        except DegenerateDataError as exc:
            failed[m] = str(exc)
    sig = _sigma_norms(uncertainty)
    if sig is None:
        allowed_r, allowed_t = float(tolerance_deg), float(tolerance_mm)
    else:
        allowed_r = max(k_sigma * sig[0], AGREEMENT_FLOOR_DEG)
        allowed_t = max(k_sigma * sig[1], AGREEMENT_FLOOR_MM)
    if len(Xs) < 2:
        return Agreement(Xs, failed, math.nan, math.nan, allowed_r, allowed_t, ())
    S = np.stack(list(Xs.values()))
    i, j = np.triu_indices(len(S), 1)
    d_rot = np.rad2deg(rotation_distance(S[i], S[j]))
    d_tr = 1e3 * np.linalg.norm(S[i, :3, 3] - S[j, :3, 3], axis=1)
    spread_r, spread_t = float(d_rot.max()), float(d_tr.max())
    findings: list[Finding] = []
    if spread_r > allowed_r or spread_t > allowed_t:
        keys = list(Xs)
        kr, kt = int(np.argmax(d_rot)), int(np.argmax(d_tr))
        basis = "the uncertainty explains" if sig is not None else "the default tolerance allows"
        findings.append(
            Finding(
                "solver_disagreement",
                "warning",
                f"the closed-form solvers disagree by up to {_fmt(spread_r, 3)} deg ({keys[i[kr]]} vs "
                f"{keys[j[kr]]}) and {_fmt(spread_t, 3)} mm ({keys[i[kt]]} vs {keys[j[kt]]}); {basis} "
                f"{_fmt(allowed_r, 2)} deg and {_fmt(allowed_t, 2)} mm",
                "the poses do not fit one rigid hand-eye model: look at the pair check and the leave-one-out "
                "errors for the views at fault (wrong poses, time skew, a camera or target that moved)",
                value=spread_t if spread_t / allowed_t >= spread_r / allowed_r else spread_r,
                unit="mm" if spread_t / allowed_t >= spread_r / allowed_r else "deg",
            )
        )
    return Agreement(Xs, failed, spread_r, spread_t, allowed_r, allowed_t, tuple(findings))


# ----------------------------------------------------------------------------------------------------------------
# verdict
# ----------------------------------------------------------------------------------------------------------------
#: Per finding code: its plain-language headline in the verdict (``Reason.title``) and what it usually means
#: (``Reason.cause``; the finding's message has the evidence and its advice what to do).
FINDING_TEXT: dict[str, tuple[str, str]] = {
    "pair_inconsistency": ("robot and camera motions disagree",
        "robot and camera motions that do not match: a wrong robot pose for an image, a pose read "
        "while the arm was moving, or a camera or target that moved"),
    "inverted_robot_poses": ("robot poses inverted",
        "the robot poses are given the other way round (T_ee_base instead of T_base_ee)"),
    "inverted_target_poses": ("target poses inverted",
        "the target poses are given the other way round (T_target_cam instead of T_cam_target)"),
    "inverted_robot_and_target_poses": ("robot and target poses inverted",
        "both pose sets are given the other way round"),
    "swapped_setup": ("wrong setup",
        "the config's setup (eye_in_hand / eye_to_hand) is the wrong one"),
    "negative_target_depth": ("targets behind the camera",
        "target poses behind the camera: inverted target poses or a wrong PnP solution"),
    "scale_mismatch": ("target size or length unit wrong",
        "a wrong square size in the config, or robot translations in another unit than declared"),
    "too_few_views": ("too few views",
        "too few views to determine the transform"),
    "insufficient_rotation": ("too little rotation",
        "the robot rotated too little between views to determine the rotation"),
    "degenerate_axis": ("rotation axes all alike",
        "every motion rotates about nearly the same axis, which leaves a translation undetermined"),
    "low_dof_motion": ("motion about one axis",
        "every motion rotates about one axis (a SCARA), so the translation along it rests on a prior or a small tilt"),
    "weak_axis_spread": ("rotation axes barely spread",
        "the motions' rotation axes span a narrow cone, so one direction is poorly determined"),
    "small_rotations": ("small rotations",
        "small rotations between views: the rotation and the translation along the axes are weak"),
    "time_offset": ("robot and camera clocks offset",
        "robot poses and images recorded at different times"),
    "time_skew": ("poses from another moment",
        "robot poses and images recorded at different times"),
    "distortion_mismatch": ("lens distortion missing from the intrinsics",
        "the given intrinsics lack the lens distortion the corners show"),
    "loo_outlier": ("views predicted much worse than the others",
        "these views' robot poses or detections do not agree with the rest"),
    "loo_subset": ("leave-one-view-out over a subset of the views",
        "many views: each fold is a whole calibration, so an evenly spread subset of folds is fitted"),
    "loo_fold_failed": ("views that cannot be left out",
        "some views carry the only information about a direction"),
    "solver_disagreement": ("closed-form solvers disagree",
        "data that do not fit one rigid hand-eye model"),
    "rests_on_one_view": ("the result rests on one view",
        "one view decides the result: the others do not constrain what it does"),
    "model_error": ("views disagree beyond the noise model",
        "systematic errors the noise model lacks (robot kinematics, intrinsics, target flatness)"),
}


def _title(code: str) -> str | None:
    return FINDING_TEXT[code][0] if code in FINDING_TEXT else None


def _cause(code: str) -> str | None:
    return FINDING_TEXT[code][1] if code in FINDING_TEXT else None


@dataclass(frozen=True)
class Reason:
    """One reason of a verdict, with the figure and the limit it was graded against.

    Attributes
    ----------
    grade : {"good", "usable", "do_not_use", "info"}
        The level this reason alone allows; ``"info"``: quoted as evidence, it did not decide.
    code : str
        ``"uncertainty"``, ``"loo_median"``, ``"consistency"``, ``"no_validation"``, ``"no_fold"`` or the code of
        the finding it quotes.
    what : str
        What was measured.
    value : str or None
        The figure with its unit.
    limit : str or None
        What it was graded against.
    cause : str or None
        The likely cause (for every reason that lowered the level).
    advice : str or None
        What to do.
    views : tuple of int
        The views it names.
    title : str or None
        A plain-language headline for a finding's reason (``FINDING_TEXT``; ``what`` is then the finding's code).
    """

    grade: str
    code: str
    what: str
    value: str | None = None
    limit: str | None = None
    cause: str | None = None
    advice: str | None = None
    views: tuple[int, ...] = ()
    title: str | None = None

    @property
    def text(self) -> str:
        """One line: ``what: value (limit)``."""
        out = self.what if self.value is None else f"{self.what}: {self.value}"
        return out if self.limit is None else f"{out} ({self.limit})"

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dictionary."""
        return {"grade": self.grade, "code": self.code, "what": self.what, "title": self.title, "value": self.value,
                "limit": self.limit, "cause": self.cause, "advice": self.advice, "views": list(self.views)}


@dataclass(frozen=True)
class Verdict:
    """Whether to use the calibration.

    Attributes
    ----------
    level : {"good", "usable", "do_not_use"}
    reasons : tuple of str
        Why, most serious first; never empty (``details[i].text``).
    details : tuple of Reason
        The same reasons with their figure, limit, likely cause and advice.
    """

    level: str
    reasons: tuple[str, ...]
    details: tuple[Reason, ...] = ()

    def __post_init__(self) -> None:
        if self.level not in LEVELS:
            raise InvalidInputError(f"level: expected one of {', '.join(LEVELS)}, got {self.level!r}")
        object.__setattr__(self, "reasons", tuple(self.reasons))
        object.__setattr__(self, "details", tuple(self.details))

    def to_dict(self) -> dict[str, Any]:
        """``{"level": ..., "reasons": [...], "details": [...]}``."""
        return {"level": self.level, "reasons": list(self.reasons), "details": [d.to_dict() for d in self.details]}


_AXES = ("x", "y", "z")


def _worst_held_out(loo_report: LooReport | None, names: Sequence[str] | None) -> tuple[str, tuple[int, ...]]:
    """The used views with the largest held-out error in position (mm), rotation (deg) and pixels, with their
    figures (``"view 1 (3.10 deg), view 7 (19.6 px)"``), and their indices."""
    if loo_report is None or not hasattr(loo_report, "used"):
        return "", ()
    used = loo_report.used
    label = _names(list(names) if names is not None else None, loo_report.n_views)
    picks: dict[int, list[str]] = {}
    for err, unit, digits in ((loo_report.center_mm, "mm", 3), (loo_report.rotation_deg, "deg", 3),
                              (loo_report.reprojection_rms_px, "px", 2)):
        if err is None:
            continue
        e = np.where(used & np.isfinite(err), err, -np.inf)
        if np.isfinite(e).any():
            k = int(np.argmax(e))
            med = float(np.median(err[used & np.isfinite(err)]))
            picks.setdefault(k, []).append(f"{_fmt(float(err[k]), digits)} {unit}, median {_fmt(med, digits)}")
    views = tuple(sorted(picks))
    return ", ".join(f"{label[k]} ({'; '.join(picks[k])})" for k in views), views


def _uncertainty_cause(
    sig_axes: Array, limits: tuple[float, float, float, float], stability: StabilityReport | None,
    loo_report: LooReport | None, pnp_rms_px: float | None, frame: str | None,
    names: Sequence[str] | None = None,
    correlated: bool = False,
) -> tuple[str, str, tuple[int, ...]]:
    """Likely cause, advice and views for an uncertainty of X above the "good" limits: model error (the views
    disagree: scaled by the jackknife), a robot pose error the views share (``correlated``: the uncertainty includes
    :mod:`handeyecal.refine.systematic`'s share) or the noise over the motions given (the least determined axis)."""
    tol_mm, tol_deg, _, _ = limits
    r_deg, t_mm = np.rad2deg(sig_axes[:3]), 1e3 * sig_axes[3:]
    rot_bad = float(np.linalg.norm(r_deg)) / tol_deg >= float(np.linalg.norm(t_mm)) / tol_mm
    axis = int(np.argmax(r_deg if rot_bad else t_mm))
    of = f" of {frame}" if frame else ""
    weak = (f"rotation about the {_AXES[axis]} axis{of} ({_fmt(float(r_deg[axis]), 3)} deg)" if rot_bad else
            f"translation along the {_AXES[axis]} axis{of} ({_fmt(float(t_mm[axis]), 3)} mm)")
    views: tuple[int, ...] = ()
    outliers = [f for f in (loo_report.findings if loo_report is not None else ()) if f.code == "loo_outlier"]
    if outliers:
        views = outliers[0].views
    stab = stability.stability if stability is not None else None
    if stab is not None and stab.factor > 1.5:
        cause = (f"the views disagree with each other: left out one at a time they move the transform "
                 f"{_fmt(stab.ratio_translation, 2)}x (translation) and {_fmt(stab.ratio_rotation, 2)}x (rotation) "
                 f"as far as the model expects, so the uncertainty was scaled by {_fmt(np.sqrt(stab.factor), 3)}; "
                 f"the least determined is the {weak}")
        px = None if loo_report is None else loo_report.summary().get("median_reprojection_rms_px")
        if px is not None and pnp_rms_px is not None and pnp_rms_px > 0 and px > 5 * pnp_rms_px:
            cause += (f". Held-out views are predicted at {_fmt(px, 2)} px (median) where each image fits its own "
                      f"target pose to {_fmt(pnp_rms_px, 2)} px: the robot poses or the rig, not the camera, carry "
                      f"the error")
        worst, views = _worst_held_out(loo_report, names)
        if worst:
            cause += f". Worst predicted when left out: {worst}"
        advice = ("check that each robot pose was recorded with the arm at rest for its image and that camera and "
                  "target are rigidly mounted; give the joint angles (joints block) so the arm's kinematic errors "
                  "are estimated")
        if views:
            advice += "; look first at the views named"
        return cause, advice, views
    if correlated:
        cause = (f"the robot poses share an error that changes smoothly from pose to pose (an arm's kinematic "
                 f"errors; the hand-eye transform absorbs part of it without a trace), estimated from the views' "
                 f"flange corrections; the least determined is the {weak}")
        advice = ("give the joint angles (joints block) so the arm's kinematic errors are estimated rather than "
                  "covered, and spread the views over more of the arm's workspace")
        return cause, advice, views
    cause = f"the measurement noise over the motions given: the least determined is the {weak}"
    advice = ("add views with larger rotations between them (30 deg or more, about different axes), with the "
              "target closer and filling more of the image")
    return cause, advice, views


def verdict(
    check_report: CheckReport | None,
    loo_report: LooReport | None,
    consistency: Consistency | None = None,
    agreement: Agreement | None = None,
    *,
    uncertainty: ArrayLike | None = None,
    tolerance_mm: float = GOOD_MM,
    tolerance_deg: float = GOOD_DEG,
    usable_mm: float = USABLE_MM,
    usable_deg: float = USABLE_DEG,
    uncertainty_source: str = "noise model",
    stability: StabilityReport | None = None,
    pnp_rms_px: float | None = None,
    frame: str | None = None,
    view_names: Sequence[str] | None = None,
) -> Verdict:
    """Say whether the calibration is good, usable or not to be used, and why.

    The rules (each figure against the thresholds; the worst level wins):

    - any finding of severity ``"error"`` (checks, leave-one-out, agreement): ``"do_not_use"``;
    - ``uncertainty`` of X (per-axis sigmas (6,) of its rotation and of its origin's translation, or their 6x6
      covariance; as for :func:`solver_agreement`; it should include model error, see
      :func:`handeyecal.refine.uncertainty.jackknife_stability`): the norms of the rotation and translation sigmas
      below ``tolerance_mm`` and ``tolerance_deg`` (default 2 mm, 0.2 deg) ``"good"``; below ``usable_mm`` and
      ``usable_deg`` (default 5 mm, 0.5 deg) ``"usable"``; above, ``"do_not_use"``;
    - the median leave-one-out error of the target centre (mm) and of the rotation (deg) is quoted as evidence
      (it contains the held-out views' own measurement noise, so it grades a new measurement, not X); without an
      uncertainty it is graded against the same thresholds. Without a leave-one-out report the result is at best
      ``"usable"`` (nothing was predicted);
    - any finding of severity ``"warning"``: at best ``"usable"``.

    The spread of the fixed transform over the views (``consistency``) is quoted among the reasons but does not
    decide: it is the fit's residual, which the leave-one-out error already contains. Every reason that lowered
    the level carries its likely cause and advice (:class:`Reason`).

    Parameters
    ----------
    check_report : CheckReport or None
        From :func:`handeyecal.diagnose.run_checks`.
    loo_report : LooReport or None
        From :func:`loo_validation`.
    consistency : Consistency, optional
        From :func:`transform_consistency` (quoted, not graded).
    agreement : Agreement, optional
        From :func:`solver_agreement`.
    uncertainty : array_like, shape (6,) or (6, 6), optional
    tolerance_mm, tolerance_deg : float
        "good" thresholds.
    usable_mm, usable_deg : float
        "usable" thresholds.
    uncertainty_source : str
        What the uncertainty's size rests on, for the reason's text (``Uncertainty.source``).
    stability : StabilityReport, optional
        The jackknife over views (:func:`stability_report`), to tell model error from noise in the cause.
    pnp_rms_px : float, optional
        Median RMS reprojection error of the views' own target poses, pixels, against which the held-out
        prediction's pixel error is read.
    frame : str, optional
        The frame X's per-axis sigmas are about (its parent frame), for the cause's text.
    view_names : sequence of str, optional
        Names of the views (as for :func:`loo_validation`), for the cause's text.

    Returns
    -------
    Verdict
    """
    if not (0 < tolerance_mm <= usable_mm and 0 < tolerance_deg <= usable_deg):
        raise InvalidInputError(
            "verdict thresholds: expected 0 < tolerance_mm <= usable_mm and 0 < tolerance_deg <= usable_deg, got "
            f"{tolerance_mm}, {usable_mm}, {tolerance_deg}, {usable_deg}"
        )
    reasons: list[tuple[int, Reason]] = []
    limits = (
        f"good below {_fmt(tolerance_mm, 2)} mm and {_fmt(tolerance_deg, 2)} deg, usable below "
        f"{_fmt(usable_mm, 2)} mm and {_fmt(usable_deg, 2)} deg"
    )

    def grade_of(mm: float, deg: float) -> int:
        if mm > usable_mm or deg > usable_deg:
            return 2
        return 1 if mm > tolerance_mm or deg > tolerance_deg else 0

    findings: list[Finding] = []
    for src in (check_report, loo_report, agreement):
        if src is not None:
            findings += list(src.findings)
    for f in findings:
        if f.severity == "error":
            reasons.append((2, Reason("do_not_use", f.code, f.code, f.message, None, _cause(f.code), f.advice,
                                      f.views, _title(f.code))))
    sig = _sigma_norms(uncertainty)
    if loo_report is not None:
        s = loo_report.summary()
        mm, deg = s.get("median_center_mm"), s.get("median_rotation_deg")
        if mm is None or deg is None:
            reasons.append((2, Reason("do_not_use", "no_fold", "no fold of the leave-one-out validation could be "
                                      "fitted", cause="too few views, or views that carry the only information "
                                      "about a direction", advice="add views rotated about other axes")))
        elif sig is not None:
            # With an uncertainty of X the held-out error is evidence, not the grade: it contains the held-out
            # view's own measurement noise, so a noisy camera would read "do not use" even when X is good.
            reasons.append((-1, Reason("info", "loo_median", "median leave-one-view-out prediction error (includes "
                                       "the held-out views' own noise)", f"{_fmt(mm, 3)} mm and {_fmt(deg, 3)} deg")))
        else:
            g = grade_of(mm, deg)
            cause = advice = None
            if g:
                cause = "views predicted from the others land far from where the camera saw the target"
                advice = "look at the per-view leave-one-out errors and the checks for the views at fault"
            reasons.append((g, Reason(LEVELS[g], "loo_median", "median leave-one-view-out prediction error",
                                      f"{_fmt(mm, 3)} mm and {_fmt(deg, 3)} deg", limits, cause, advice)))
    else:
        reasons.append((1, Reason("usable", "no_validation", "no leave-one-out validation: nothing was predicted "
                                  "from data the fit had not seen", cause="fewer than 4 views",
                                  advice="add views so that each can be predicted from the others")))
    if consistency is not None:
        reasons.append((-1, Reason("info", "consistency", f"spread of {consistency.name} over the used views (RMS)",
                                   f"{_fmt(consistency.std_translation_mm, 3)} mm and "
                                   f"{_fmt(consistency.std_rotation_deg, 3)} deg")))
    if sig is not None:
        g = grade_of(sig[1], sig[0])
        cause = advice = None
        views: tuple[int, ...] = ()
        if g:
            u = np.asarray(uncertainty, dtype=np.float64)
            axes = np.sqrt(np.diag(u)) if u.shape == (6, 6) else u
            cause, advice, views = _uncertainty_cause(axes, (tolerance_mm, tolerance_deg, usable_mm, usable_deg),
                                                      stability, loo_report, pnp_rms_px, frame,
                                                      view_names, "correlated robot error" in uncertainty_source)
        reasons.append((g, Reason(LEVELS[g], "uncertainty", f"uncertainty of the hand-eye transform (norm of the "
                                  f"per-axis sigmas; {uncertainty_source})", f"{_fmt(sig[1], 3)} mm and "
                                  f"{_fmt(sig[0], 3)} deg", limits, cause, advice, views)))
    for f in findings:
        if f.severity == "warning":
            reasons.append((1, Reason("usable", f.code, f.code, f.message, None, _cause(f.code), f.advice,
                                      f.views, _title(f.code))))
    level = max([g for g, _ in reasons], default=0)
    level = max(level, 0)
    # the reasons that decided the level first, then the rest (most serious first)
    reasons.sort(key=lambda r: -r[0])
    ordered = [r for g, r in reasons if g == level] + [r for g, r in reasons if g != level]
    if not ordered:
        ordered = [Reason("good", "none", "no findings")]
    return Verdict(LEVELS[level], tuple(r.text for r in ordered), tuple(ordered))


# ----------------------------------------------------------------------------------------------------------------
# everything at once
# ----------------------------------------------------------------------------------------------------------------
def _excluded_views_demoted(checks: CheckReport, excluded_views: Sequence[int]) -> CheckReport:
    """The checks with every error finding that names only views the calibration excluded turned into a warning
    saying so (the data error is real, but the result does not use those views)."""
    out = {int(i) for i in excluded_views}
    found = []
    for f in checks.findings:
        if f.severity == "error" and f.views and set(f.views) <= out:
            these = "this view" if len(f.views) == 1 else "these views"
            f = replace(f, severity="warning", message=f"{f.message}; the refinement excluded {these} from the result")
        found.append(f)
    return CheckReport(_by_severity(found), checks.figures)


def _weighed_views_demoted(checks: CheckReport, weights: Sequence[float], excluded_views: Sequence[int]
                           ) -> CheckReport:
    """The checks with a pair-consistency error turned into a warning with the named views' weights in the refinement
    (those it excluded say so; see :func:`diagnose`)."""
    w = np.asarray(weights, dtype=np.float64)
    out = {int(i) for i in excluded_views}
    found = []
    for f in checks.findings:
        if f.code == "pair_inconsistency" and f.severity == "error" and f.views and max(f.views) < w.size:
            each = ", ".join("excluded" if v in out else _fmt(float(w[v]), 2) for v in f.views)
            f = replace(f, severity="warning", message=f"{f.message}; the refinement weighs them by their fit "
                                                       f"(weights {each}; 1 = as the noise says)")
        found.append(f)
    return CheckReport(_by_severity(found), checks.figures)


def _by_severity(findings: Sequence[Finding]) -> tuple[Finding, ...]:
    """Findings with the most severe first (stable: equal severities keep their order)."""
    return tuple(sorted(findings, key=lambda f: -SEVERITIES.index(f.severity)))


#: A result "rests on one view" when that view's fold carries more than this share of the jackknife spread ...
REST_SHARE = 0.5
#: ... and the spread is this many times the noise model's (variance factor): otherwise one view's large share of a
#: small spread is harmless.
REST_FACTOR = 2.0
#: The pipeline's leave-one-view-out validation fits at most this many folds, evenly spread over the views
#: (``loo_validation(max_folds=)``): each fold is a whole calibration, several seconds at 1,000 views, so all N
#: folds would take hours there; 50 folds give the jackknife's factor about 300 degrees of freedom.
LOO_MAX_FOLDS = 50


@dataclass(frozen=True, eq=False)
class StabilityReport:
    """The jackknife over views (:class:`handeyecal.refine.uncertainty.Stability`) and what it finds."""

    stability: Stability
    findings: tuple[Finding, ...] = ()

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dictionary."""
        return {**self.stability.to_dict(), "findings": [f.to_dict() for f in self.findings]}


def stability_report(stab: Stability, view_names: Sequence[str] | None = None) -> StabilityReport:
    """Findings of the jackknife: model error beyond the noise model (``"model_error"``, info: the reported
    uncertainty is scaled to cover it) and a result that rests on one view (``"rests_on_one_view"``, warning: one
    fold carries more than ``REST_SHARE`` of a spread ``REST_FACTOR`` times the noise model's or more)."""
    # the folds are the views the result used: their indices reach into all N names, not only max(views) + 1
    names = list(view_names) if view_names is not None else _names(None, int(stab.views.max()) + 1)
    found: list[Finding] = []
    if stab.factor > 1.0:
        found.append(Finding(
            "model_error", "info",
            f"the views disagree more than the noise model explains: left out one at a time, they move the hand-eye "
            f"transform {_fmt(stab.ratio_translation, 2)}x (translation) and {_fmt(stab.ratio_rotation, 2)}x "
            f"(rotation) as far as the model expects; the reported uncertainty is scaled by "
            f"{_fmt(np.sqrt(stab.factor), 3)} to cover it (jackknife over {stab.n_folds} views)",
            "systematic errors the model lacks (robot kinematics, intrinsics, board flatness): give the joint "
            "angles (joints block) so the arm's errors are estimated, or add views",
            value=float(np.sqrt(stab.factor)), unit="x",
        ))
    k = int(np.argmax(stab.share))
    if stab.share[k] > REST_SHARE and stab.factor >= REST_FACTOR:
        v = int(stab.views[k])
        found.append(Finding(
            "rests_on_one_view", "warning",
            f"the result rests on {names[v]}: without it the hand-eye transform moves "
            f"{_fmt(float(stab.move_translation_mm[k]), 3)} mm / {_fmt(float(stab.move_rotation_deg[k]), 3)} deg "
            f"({_fmt(float(stab.move_sigma[k]), 2)} sigma), {100 * stab.share[k]:.0f} % of the spread over all views",
            f"check {names[v]}'s robot pose and image; add views near its pose so that no single view decides",
            value=float(stab.share[k]), unit="share", views=(v,),
        ))
    return StabilityReport(stab, tuple(found))


@dataclass(frozen=True, eq=False)
class Diagnosis:
    """Checks, validation and verdict of one calibration; :meth:`to_dict` is the layout of ``result.json``.

    ``uncertainty`` is the calibration's uncertainty with model error included (the input one scaled by the
    jackknife's factor, :func:`handeyecal.refine.uncertainty.jackknife_stability`), None when none was given.
    """

    checks: CheckReport
    loo: LooReport | None
    consistency: Consistency | None
    agreement: Agreement | None
    verdict: Verdict
    stability: StabilityReport | None = None
    uncertainty: Uncertainty | None = None

    def to_dict(self) -> dict[str, Any]:
        """``{"checks": ..., "validation": {"loo", "consistency", "agreement", "stability"}, "verdict": ...}``,
        JSON-ready."""
        return {
            "checks": self.checks.to_dict(),
            "validation": {
                "loo": None if self.loo is None else self.loo.to_dict(),
                "consistency": None if self.consistency is None else self.consistency.to_dict(),
                "agreement": None if self.agreement is None else self.agreement.to_dict(),
                "stability": None if self.stability is None else self.stability.to_dict(),
            },
            "verdict": self.verdict.to_dict(),
        }

    @property
    def worst(self) -> str:
        """Highest severity among all findings (``"ok"`` when there are none)."""
        f = list(self.checks.findings)
        for src in (self.loo, self.agreement, self.stability):
            if src is not None:
                f += list(src.findings)
        return worst_severity(f)


def _median_pnp_rms_px(camera: CameraModel | None, corners: Corners | None, T_cam_target: Array,
                       used: NDArray[np.bool_]) -> float | None:
    """Median over the used views of the RMS reprojection error of each view's corners under its own measured
    target pose, pixels (None without a camera and corners)."""
    if camera is None or corners is None:
        return None
    rms = []
    for k, c in enumerate(corners):
        if c is None or not used[k]:
            continue
        p, uv = np.asarray(c[0], dtype=np.float64), np.asarray(c[1], dtype=np.float64)
        d2 = np.sum((camera.project(transform_points(T_cam_target[k], p)) - uv) ** 2, axis=1)
        if np.isfinite(d2).all():
            rms.append(float(np.sqrt(np.mean(d2))))
    return float(np.median(rms)) if rms else None


def sigmas_X(unc: Uncertainty) -> Array:
    """Per-axis one-sigma of X (6,): rotation (rad) and the translation of its origin (m), the quantities the
    solver agreement and the verdict compare (the tangent's ``v`` would add the rotation's lever arm about the
    parent frame's origin: for an eye-to-hand camera a metre from the base, 0.5 deg adds 9 mm)."""
    return np.r_[np.deg2rad(unc.sigma_X_rotation_deg), 1e-3 * unc.sigma_X_translation_mm]


def diagnose(
    T_base_ee: ArrayLike,
    T_cam_target: ArrayLike,
    setup: str,
    *,
    X: ArrayLike | None = None,
    fit: FitFunction | None = None,
    fold_fit: Callable[[NDArray[np.bool_]], Any] | None = None,
    camera: CameraModel | None = None,
    corners: Corners | None = None,
    target_center_m: ArrayLike | None = None,
    timestamps_robot: ArrayLike | None = None,
    timestamps_camera: ArrayLike | None = None,
    view_names: Sequence[str] | None = None,
    square_m: float | None = None,
    measured_scale: tuple[float, float | None] | None = None,
    joints: ArrayLike | None = None,
    uncertainty: ArrayLike | None = None,
    check_distortion: bool = False,
    T_base_ee_model: ArrayLike | None = None,
    excluded_views: Sequence[int] = (),
    view_weights: Sequence[float] | None = None,
    model_uncertainty: Uncertainty | None = None,
    tolerance_mm: float = GOOD_MM,
    tolerance_deg: float = GOOD_DEG,
    usable_mm: float = USABLE_MM,
    usable_deg: float = USABLE_DEG,
    priors: Sequence[Any] = (),
    max_folds: int | None = None,
) -> Diagnosis:
    """Run the checks (:func:`run_checks`), the validation and the verdict on one data set.

    Parameters
    ----------
    T_base_ee, T_cam_target : array_like, shape (N, 4, 4)
        The poses of the views used, metres (``docs/conventions.md``).
    setup : {"eye_in_hand", "eye_to_hand"}
    X : array_like, shape (4, 4), optional
        The calibration's hand-eye transform, for the consistency figures; default: ``fit`` on all views.
    fit, fold_fit, camera, corners, target_center_m, max_folds
        As for :func:`loo_validation`.
    timestamps_robot, timestamps_camera, view_names, square_m, measured_scale
        As for :func:`run_checks`.
    joints : array_like, shape (N, J), optional
        Joint angles of the views, for folds that estimate joint offsets (:func:`loo_validation`).
    uncertainty : array_like, shape (6,) or (6, 6), optional
        Per-axis sigmas of X's rotation and origin translation, or their covariance (as for
        :func:`solver_agreement`), for the solver agreement and the verdict.
    check_distortion : bool
        With ``camera`` and ``corners`` (and ``T_cam_target`` their PnP poses): test whether the corners show
        radial distortion the camera model lacks (:func:`handeyecal.diagnose.intrinsics.check_distortion`; for
        given intrinsics, not for ones calibrated from the same corners). Its finding joins the checks' findings
        and its figures ``checks.figures["distortion"]``.
    T_base_ee_model : array_like, shape (N, 4, 4), optional
        The flange poses the calibration's model used, when they differ from the recorded ones (recorded poses
        corrected by estimated joint offsets): the spread of the fixed transform is measured with them. The checks
        before solving always see the recorded poses.
    excluded_views : sequence of int
        Positions of views the calibration left out (the refinement's view test). An error finding that names only
        such views becomes a warning that says so: the result does not rest on them, but they are worth a look.
    view_weights : sequence of float, optional
        Each view's weight in the refinement under a heavy-tailed view model (``refinement.view_weights``: below 1
        for a view that fits worse than the noise says). With it, a pair-consistency error becomes a warning that
        gives the named views' weights (or says they were excluded): the refinement weighs such views by their
        fit instead of trusting them (and the jackknife covers what they do to the result), so a view's pair test
        passing or failing near its threshold does not flip the verdict to "do not use".
    model_uncertainty : Uncertainty, optional
        The calibration's uncertainty from its noise model. With it (and ``fold_fit``, the estimator that made the
        result) the leave-one-out folds of the used views give the jackknife over views: the uncertainty is scaled
        up where the views disagree more than the noise model explains (``Diagnosis.uncertainty``), and the
        solver agreement and the verdict use that one (it replaces ``uncertainty``); how far single views move the
        result is in ``Diagnosis.stability``.
    tolerance_mm, tolerance_deg, usable_mm, usable_deg : float
        Verdict thresholds (:func:`verdict`).

    Returns
    -------
    Diagnosis
    """
    checks = run_checks(
        T_base_ee, T_cam_target, setup, timestamps_robot=timestamps_robot, timestamps_camera=timestamps_camera,
        view_names=view_names, square_m=square_m, measured_scale=measured_scale, priors=priors,
    )
    E, C = _inputs(T_base_ee, T_cam_target, setup)
    if check_distortion and camera is not None and corners is not None:
        dist = _check_distortion(camera, corners, C)
        checks = CheckReport(_by_severity(checks.findings + dist.findings), {**checks.figures,
                                                                             "distortion": dist.figures})
    if len(excluded_views):
        checks = _excluded_views_demoted(checks, excluded_views)
    if view_weights is not None:
        checks = _weighed_views_demoted(checks, view_weights, excluded_views)
    C_s = C  # the poses of a target of the measured size, for the figures that compare them with X
    if measured_scale is not None:
        C_s = C.copy()
        C_s[:, :3, 3] *= measured_scale[0]
    loo = cons = agree = None
    used_views = np.ones(E.shape[0], dtype=bool)
    used_views[np.asarray(list(excluded_views), dtype=np.intp)] = False
    try:
        loo = loo_validation(
            E, C, setup, fit=fit, fold_fit=fold_fit, camera=camera, corners=corners, target_center_m=target_center_m,
            view_names=view_names, joints=joints, excluded_views=excluded_views, max_folds=max_folds,
        )
    except DataError:
        loo = None
    stab = None
    honest = model_uncertainty
    if model_uncertainty is not None:
        uncertainty = sigmas_X(model_uncertainty)
    if loo is not None and model_uncertainty is not None and fold_fit is not None:
        ok = used_views & np.isfinite(loo.X_folds).all(axis=(1, 2))
        if ok.sum() >= 3:
            subset = max_folds is not None and len(used_views) > max_folds  # folds over a subset of the views
            honest, s = jackknife_stability(model_uncertainty, loo.X_folds[ok], loo.Y_folds[ok], np.flatnonzero(ok),
                                            n_views=int(used_views.sum()) if subset else None)
            stab = stability_report(s, view_names)
            uncertainty = sigmas_X(honest)
    try:
        if X is not None:
            X_full = as_transforms(X, "X", single=True)
        else:
            X_full = _as_xy((fit or _default_fit)(E, C_s, setup))[0]
        E_c = E if T_base_ee_model is None else as_transforms(T_base_ee_model, "T_base_ee_model")
        cons = transform_consistency(E_c, C_s, setup, X_full, used=used_views)
    except DataError:
        cons = None
    agree = solver_agreement(E, C_s, setup, uncertainty=uncertainty)
    extra = () if stab is None else stab.findings
    v = verdict(
        CheckReport(_by_severity(checks.findings + extra), checks.figures), loo, cons, agree,
        uncertainty=uncertainty, tolerance_mm=tolerance_mm, tolerance_deg=tolerance_deg, usable_mm=usable_mm,
        usable_deg=usable_deg, uncertainty_source="noise model" if honest is None else honest.source,
        stability=stab, pnp_rms_px=_median_pnp_rms_px(camera, corners, C, used_views),
        frame=frame_names(setup)[0].split("_")[1], view_names=view_names,
    )
    return Diagnosis(checks, loo, cons, agree, v, stab, honest)
