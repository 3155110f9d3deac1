"""Camera motion known only up to scale (monocular structure from motion, visual odometry): the scale as a parameter
of the pose-level refinement (issue 15).

Model (``docs/conventions.md``, "Camera motion up to scale"): the measured target pose of view i is
``(R_cam_target_i, s_i t_cam_target_i)``, the true one with its translation multiplied by an unknown positive scale
(measured length units per metre)

    s_i = s0_i * exp(a_seg(i) + k tau_i),

``s0`` the closed form's value (:func:`closed_form_scale`, Andreff with scale, which the measured translations are
divided by before the refinement, so that the refinement starts in metres at ``a = 0``), ``a`` the log of the
refinement's correction, and, with drift, ``k`` the change of log scale over the sequence: ``tau_i`` in [0, 1]
the views' times (or their order) mapped to the first and last view. Without drift ``k = 0``. With segments
(a visual odometry re-initialised between runs: each run its own unit) every segment has its own ``a_j`` and
closed-form ``s0`` (from its own views), the drift ``k`` shared; one segment by default. The rotations are
unaffected (a monocular reconstruction determines them fully); X's and Y's translations stay in the robot's
metres. The log parameterisation keeps the scale positive and makes its first-order sigma relative
(``sigma_s / s = sigma_a``).

The translation rows of the target-pose block become ``t_meas / s0 - exp(a + k tau_i) t_pred``, so their Jacobians
with respect to X, Y and the flange perturbations are those of the metric block times ``exp(a + k tau_i)``, and
``d/da = -exp(a + k tau_i) t_pred``, ``d/dk = tau_i d/da``.

Observability: the scale is the ratio of the camera's translations to what the robot's motion implies for them;
the hand-eye rotation then comes from rotations about at least two axes, as without scale, and the camera must
translate. :func:`closed_form_scale` refuses data that do not determine it (the closed form's linear system),
and :func:`check_determined` data whose refined scale has a relative sigma above :data:`MAX_LOG_SCALE_SIGMA`.

This module is part of the math core and never imports OpenCV.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..errors import DegenerateDataError, InvalidInputError
from ..formulation import absolute_form, motion_form
from ..se3 import as_transforms
from ..solvers.axxb import solve_axxb_andreff_scale
from ..solvers.pairing import make_pairs
from .blocks import Linearization, State, VectorParameter
from .posegraph import TrackerPoseBlock, _predicted_T_cam_target

Array = NDArray[np.float64]

__all__ = ["MAX_LOG_SCALE_SIGMA", "CameraScale", "ScaledTrackerPoseBlock", "as_segments", "check_determined",
           "closed_form_scale",
           "normalised_times", "scale_summary", "scaled_start"]

#: Largest relative sigma (of log s) of a scale that counts as determined: beyond it (50 %) the data do not
#: measure the camera's length unit and X's translation is not to be trusted.
MAX_LOG_SCALE_SIGMA = 0.5


def normalised_times(n: int, view_times: ArrayLike | None) -> Array:
    """``tau`` (n,) in [0, 1]: the views' times mapped linearly to the first (0) and the last (1) view, or
    their order ``i / (n - 1)`` without times.

    Raises
    ------
    InvalidInputError
        Times of the wrong length, not finite, or all equal.
    """
    if view_times is None:
        return np.arange(n, dtype=np.float64) / max(n - 1, 1)
    t = np.asarray(view_times, dtype=np.float64).ravel()
    if t.size != n or not np.isfinite(t).all():
        raise InvalidInputError(f"view_times: expected {n} finite times, got {t.size}")
    span = float(t.max() - t.min())
    if not span > 0:
        raise InvalidInputError("view_times: all views have the same time; a scale drift needs them spread")
    return (t - t.min()) / span


def closed_form_scale(T_base_ee: Array, T_cam_target: Array, setup: str, *, pairing: str = "auto",
                      rng: np.random.Generator | int | None = 0) -> tuple[Array, float]:
    """The closed-form X and camera scale: Andreff with scale (:func:`handeyecal.solvers.solve_axxb_andreff_scale`)
    over the views' motions.

    Parameters
    ----------
    T_base_ee : ndarray, shape (N, 4, 4)
        Flange poses, metres.
    T_cam_target : ndarray, shape (N, 4, 4)
        Target poses, translations in the unknown unit.
    setup : {"eye_in_hand", "eye_to_hand"}
    pairing, rng
        As for :func:`handeyecal.calibrate_poses`.

    Returns
    -------
    X : ndarray, shape (4, 4)
        Translation in metres.
    s : float
        The scale in this module's sense: measured camera length units per metre (the solver's factor inverted).

    Raises
    ------
    DegenerateDataError
        The motions do not determine X and the scale together (no rotation about two axes, no camera translation,
        or translations inconsistent with the robot's); the message says which.
    """
    A, B = absolute_form(setup, T_base_ee, T_cam_target)
    pairs = make_pairs(A, strategy=pairing, rng=rng)
    X, factor = solve_axxb_andreff_scale(*motion_form(A, B, pairs))
    return X, 1.0 / factor


def as_segments(n: int, segments: ArrayLike | None) -> NDArray[np.intp]:
    """Segment codes (n,) 0..m-1 in order of first appearance from the user's labels (any hashable ints), or all 0.

    Raises
    ------
    InvalidInputError
        Labels of the wrong length, or a segment with fewer than 3 views (its scale then undetermined).
    """
    if segments is None:
        return np.zeros(n, np.intp)
    lab = np.asarray(segments).ravel()
    if lab.size != n:
        raise InvalidInputError(f"scale_segments: expected {n} labels (one per view), got {lab.size}")
    _, first, inv = np.unique(lab, return_index=True, return_inverse=True)
    rank = np.empty(first.size, np.intp)
    rank[np.argsort(first)] = np.arange(first.size)  # codes in order of first appearance
    codes = rank[inv.ravel()].astype(np.intp)
    counts = np.bincount(codes)
    if counts.min() < 3:
        j = int(np.argmin(counts))
        raise InvalidInputError(f"scale_segments: segment {lab[np.flatnonzero(codes == j)[0]].item()!r} has "
                                f"{counts[j]} views; each needs at least 3 (its own scale)")
    return codes


def scaled_start(T_base_ee: ArrayLike, T_cam_target: ArrayLike, setup: str, cov_cam: ArrayLike | None,
                 drift: bool, view_times: ArrayLike | None, rng: np.random.Generator | int | None = 0,
                 segments: ArrayLike | None = None) -> tuple[CameraScale, Array, Array, Array | None]:
    """The refinement's scale model and its inputs in metres: the closed-form scale ``s0`` (of each segment,
    :func:`closed_form_scale` on its views), the flange poses (as given: they are metric), the target poses with
    their translations divided by their ``s0``, and their covariances (left tangent) with the translation rows
    and columns divided by it.

    Raises
    ------
    InvalidInputError
        Bad poses, view times or segments.
    DegenerateDataError
        As :func:`closed_form_scale` (for a segment: the message names it).
    """
    E = as_transforms(T_base_ee, "T_base_ee")
    C = as_transforms(T_cam_target, "T_cam_target").copy()
    n = E.shape[0]
    if C.shape[0] != n:
        raise InvalidInputError(f"T_base_ee has {n} poses but T_cam_target has {C.shape[0]}")
    tau = normalised_times(n, view_times if drift else None)
    seg = as_segments(n, segments)
    s0 = np.empty(n)
    for j in range(int(seg.max()) + 1):
        idx = np.flatnonzero(seg == j)
        try:
            s0[idx] = closed_form_scale(E[idx], C[idx], setup, rng=rng)[1]
        except DegenerateDataError as exc:
            if segments is None:
                raise
            raise DegenerateDataError(f"scale segment {j + 1} ({idx.size} views): {exc}", quantity=exc.quantity,
                                      value=exc.value) from exc
    C[:, :3, 3] /= s0[:, None]
    if cov_cam is not None:
        m = np.ones((n, 6))
        m[:, 3:] = 1.0 / s0[:, None]
        cov_cam = np.asarray(cov_cam, dtype=np.float64) * m[:, :, None] * m[:, None, :]
    return CameraScale(s0, tau, drift, seg), E, C, cov_cam


@dataclass(frozen=True)
class CameraScale:
    """What the refinement knows of the camera's scale: the closed form's ``s0`` per view, the views' ``tau``,
    whether a drift is estimated, and the views' segments (each its own scale).

    Attributes
    ----------
    s0 : ndarray, shape (n,)
        The measured translations are divided by it before the refinement (measured units per metre; constant
        within a segment).
    tau : ndarray, shape (n,)
        Normalised view times (:func:`normalised_times`).
    drift : bool
        Estimate ``k`` (log scale change over the sequence, shared by the segments) besides the ``a_j``.
    segment : ndarray of int, shape (n,)
        Each view's segment 0..m-1 (:func:`as_segments`); one ``a_j`` per segment.
    n_segments : int
        m (kept when a subset of the views misses a segment).
    """

    s0: Array
    tau: Array
    drift: bool = False
    segment: NDArray[np.intp] | None = None
    n_segments: int = 0

    def __post_init__(self) -> None:
        n = np.size(self.tau)
        object.__setattr__(self, "s0", np.broadcast_to(np.asarray(self.s0, dtype=np.float64), (n,)).copy())
        if self.segment is None:
            object.__setattr__(self, "segment", np.zeros(n, np.intp))
        if not self.n_segments:
            object.__setattr__(self, "n_segments", int(self.segment.max()) + 1 if n else 1)

    @property
    def size(self) -> int:
        """Number of scale parameters: one per segment (``a_j``), plus ``k`` with drift."""
        return self.n_segments + int(self.drift)

    def subset(self, idx: NDArray[np.intp] | slice) -> CameraScale:
        """The same model over the views ``idx``."""
        return CameraScale(self.s0[idx], self.tau[idx], self.drift, self.segment[idx], self.n_segments)

    def parameter(self, ref: Array) -> VectorParameter:
        """The parameter block ``camera_scale`` = ``(a_0, ..., a_{m-1}[, k])`` at ``ref``."""
        names = (("camera.log_scale",) if self.n_segments == 1 else
                 tuple(f"camera.log_scale.{j}" for j in range(self.n_segments)))
        return VectorParameter("camera_scale", ref, names + (("camera.log_scale_drift",) if self.drift else ()))

    def block(self, C_meas: Array, L_inv: Array | None, pooled: bool, robust: bool) -> ScaledTrackerPoseBlock:
        """The target-pose block with the scale (``C_meas`` already divided by ``s0``)."""
        return ScaledTrackerPoseBlock(C_meas, L_inv, pooled, robust, self)

    def factors(self, x: Array) -> Array:
        """``exp(a_seg(i) + k tau_i)`` (n,) at the parameter values ``x``."""
        k = x[self.n_segments] if self.drift else 0.0
        return np.exp(x[self.segment] + k * self.tau)

    def per_view(self, x: Array) -> Array:
        """The scale of each view ``s_i`` (n,), measured units per metre."""
        return self.s0 * self.factors(x)

    def factor_jacobian(self, f: Array) -> Array:
        """``d f_i / d x`` (n, size): ``f_i`` in the view's segment column, ``tau_i f_i`` in the drift's."""
        n = f.size
        J = np.zeros((n, self.size))
        J[np.arange(n), self.segment] = f
        if self.drift:
            J[:, self.n_segments] = self.tau * f
        return J


class ScaledTrackerPoseBlock(TrackerPoseBlock):
    """:class:`handeyecal.refine.posegraph.TrackerPoseBlock` with the camera's translations scaled by
    ``exp(a_seg(i) + k tau_i)`` (module notes); reads the parameter block ``camera_scale`` too. Whitened after
    the scaling when covariances (of the measured poses divided by ``s0``) are given."""

    def __init__(self, C_meas: Array, L_inv: Array | None, pooled: bool, robust: bool, model: CameraScale) -> None:
        super().__init__(C_meas, L_inv, pooled, robust)
        self.L_scaled, self.L_inv = L_inv, None  # the metric block's rows unwhitened; whitened here
        self.model = model

    def linearize(self, st: State) -> Linearization:
        x = np.asarray(st["camera_scale"], dtype=np.float64)
        f = self.model.factors(x)  # (n,)
        lin = super().linearize(st)  # the metric rows' Jacobians; their rotation part does not read the scale
        n = f.size
        t_pred = _predicted_T_cam_target(st.setup, st["X"], st["Y"], st.E)[:, :3, 3]
        e = lin.r.reshape(n, 6).copy()
        e[:, 3:] = self.C_meas[:, :3, 3] - f[:, None] * t_pred
        row_f = np.ones((n, 6))
        row_f[:, 3:] = f[:, None]
        row_f = row_f.ravel()
        J = {k: v * row_f[:, None] for k, v in lin.J.items()}
        Jd = lin.J_flange * row_f[:, None]
        Js = np.zeros((n, 6, self.model.size))
        Js[:, 3:, :] = -t_pred[:, :, None] * self.model.factor_jacobian(f)[:, None, :]
        if self.L_scaled is not None:
            L = self.L_scaled
            e = np.einsum("vij,vj->vi", L, e)
            J = {k: (L @ v.reshape(n, 6, -1)).reshape(6 * n, -1) for k, v in J.items()}
            Jd = (L @ Jd.reshape(n, 6, 6)).reshape(6 * n, 6)
            Js = L @ Js
        J["camera_scale"] = Js.reshape(6 * n, -1)
        return Linearization(e.ravel(), J, J_flange=Jd)


def check_determined(sigma_log: Array) -> None:
    """Refuse a scale the data do not determine: relative sigma of any ``a_j`` above :data:`MAX_LOG_SCALE_SIGMA`.

    Raises
    ------
    DegenerateDataError
        With the measured sigma.
    """
    sd = float(np.max(sigma_log))
    if not sd <= MAX_LOG_SCALE_SIGMA:
        raise DegenerateDataError(
            f"the camera's scale is not determined by the motions (relative sigma {sd:.3g} > "
            f"{MAX_LOG_SCALE_SIGMA:g}): it needs the camera to translate while the robot rotates about at least two "
            "axes", quantity="scale_sigma_rel", value=sd)


def scale_summary(model: CameraScale, x: Array, cov: Array) -> dict[str, Any]:
    """JSON-ready account of the estimated scale: ``scale`` (at the first view, measured units per metre) and its
    one-sigma ``scale_sigma`` (first order, ``s * sigma_a``), the closed form's value, with drift the scale at the
    last view and ``log_drift`` (k) with its sigma, with several segments each one's scale and sigma at its first
    view (``segments``), and the per-view scales.

    Parameters
    ----------
    model : CameraScale
    x : ndarray, shape (size,)
        ``(a_0, ..., a_{m-1}[, k])``.
    cov : ndarray, shape (size, size)
        Their covariance.
    """
    s = model.per_view(x)
    sd = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    m = model.n_segments
    first = [int(np.flatnonzero(model.segment == j)[0]) if np.any(model.segment == j) else None for j in range(m)]
    s_seg = [None if i is None else float(model.s0[i] * np.exp(x[j])) for j, i in enumerate(first)]
    s_first = s_seg[int(model.segment[0])]
    out: dict[str, Any] = {
        "model": ("drift" if model.drift else "constant") + (" per segment" if m > 1 else ""),
        "scale": s_first,
        "scale_sigma": s_first * float(sd[int(model.segment[0])]),
        "log_scale_sigma": float(sd[int(model.segment[0])]),
        "closed_form_scale": float(model.s0[0]),
        "unit": "measured camera length units per metre",
        "per_view": s.tolist(),
    }
    if m > 1:
        out["segments"] = [{"first_view": i, "scale": v, "scale_sigma": None if v is None else v * float(sd[j]),
                            "log_scale_sigma": float(sd[j]), "closed_form_scale": None if i is None
                            else float(model.s0[i])} for j, (i, v) in enumerate(zip(first, s_seg, strict=True))]
    if model.drift:
        k = m
        out.update({"log_drift": float(x[k]), "log_drift_sigma": float(sd[k]),
                    "scale_last": float(s[np.argmax(model.tau)]),
                    "correlation": float(cov[0, k] / (sd[0] * sd[k])) if sd[0] > 0 and sd[k] > 0 else 0.0})
    return out
