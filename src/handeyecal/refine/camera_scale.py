"""Camera motion known only up to scale (monocular structure from motion, visual odometry): the scale as a parameter
of the pose-level refinement (issue 15).

Model (``docs/conventions.md``, "Camera motion up to scale"): the measured target pose of view i is
``(R_cam_target_i, s_i t_cam_target_i)``, the true one with its translation multiplied by an unknown positive scale
(measured length units per metre)

    s_i = s0 * exp(a + k tau_i),

``s0`` the closed form's value (:func:`closed_form_scale`, Andreff with scale, which the measured translations are
divided by before the refinement, so that the refinement starts in metres at ``a = 0``), ``a`` the log of the
refinement's correction, and, with drift, ``k`` the change of log scale over the sequence: ``tau_i`` in [0, 1]
the views' times (or their order) mapped to the first and last view. Without drift ``k = 0``. The rotations are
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

__all__ = ["MAX_LOG_SCALE_SIGMA", "CameraScale", "ScaledTrackerPoseBlock", "check_determined", "closed_form_scale",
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


def scaled_start(T_base_ee: ArrayLike, T_cam_target: ArrayLike, setup: str, cov_cam: ArrayLike | None,
                 drift: bool, view_times: ArrayLike | None,
                 rng: np.random.Generator | int | None = 0) -> tuple[CameraScale, Array, Array, Array | None]:
    """The refinement's scale model and its inputs in metres: the closed-form scale ``s0``
    (:func:`closed_form_scale`), the flange poses (as given: they are metric), the target poses with their
    translations divided by ``s0``, and their covariances (left tangent) with the translation rows and columns
    divided by it.

    Raises
    ------
    InvalidInputError
        Bad poses or view times.
    DegenerateDataError
        As :func:`closed_form_scale`.
    """
    E = as_transforms(T_base_ee, "T_base_ee")
    C = as_transforms(T_cam_target, "T_cam_target").copy()
    if C.shape[0] != E.shape[0]:
        raise InvalidInputError(f"T_base_ee has {E.shape[0]} poses but T_cam_target has {C.shape[0]}")
    tau = normalised_times(E.shape[0], view_times if drift else None)
    _, s0 = closed_form_scale(E, C, setup, rng=rng)
    C[:, :3, 3] /= s0
    if cov_cam is not None:
        m = np.r_[np.ones(3), np.full(3, 1.0 / s0)]
        cov_cam = np.asarray(cov_cam, dtype=np.float64) * m[:, None] * m[None, :]
    return CameraScale(s0, tau, drift), E, C, cov_cam


@dataclass(frozen=True)
class CameraScale:
    """What the refinement knows of the camera's scale: the closed form's ``s0``, the views' ``tau`` (n,) and
    whether a drift is estimated.

    Attributes
    ----------
    s0 : float
        The measured translations are divided by it before the refinement (measured units per metre).
    tau : ndarray, shape (n,)
        Normalised view times (:func:`normalised_times`).
    drift : bool
        Estimate ``k`` (log scale change over the sequence) besides ``a``.
    """

    s0: float
    tau: Array
    drift: bool = False

    @property
    def size(self) -> int:
        """Number of scale parameters: 1 (``a``) or 2 (``a``, ``k``)."""
        return 2 if self.drift else 1

    def subset(self, idx: NDArray[np.intp] | slice) -> CameraScale:
        """The same model over the views ``idx``."""
        return CameraScale(self.s0, self.tau[idx], self.drift)

    def parameter(self, ref: Array) -> VectorParameter:
        """The parameter block ``camera_scale`` = ``(a[, k])`` at ``ref``."""
        names = ("camera.log_scale", "camera.log_scale_drift")[: self.size]
        return VectorParameter("camera_scale", ref, names)

    def block(self, C_meas: Array, L_inv: Array | None, pooled: bool, robust: bool) -> ScaledTrackerPoseBlock:
        """The target-pose block with the scale (``C_meas`` already divided by ``s0``)."""
        return ScaledTrackerPoseBlock(C_meas, L_inv, pooled, robust, self.tau, self.drift)

    def factors(self, x: Array) -> Array:
        """``exp(a + k tau_i)`` (n,) at the parameter values ``x = (a[, k])``."""
        return np.exp(x[0] + (x[1] if self.drift else 0.0) * self.tau)

    def per_view(self, x: Array) -> Array:
        """The scale of each view ``s_i`` (n,), measured units per metre."""
        return self.s0 * self.factors(x)


class ScaledTrackerPoseBlock(TrackerPoseBlock):
    """:class:`handeyecal.refine.posegraph.TrackerPoseBlock` with the camera's translations scaled by
    ``exp(a + k tau_i)`` (module notes); reads the parameter block ``camera_scale`` too. Whitened after the
    scaling when covariances (of the measured poses divided by ``s0``) are given."""

    def __init__(self, C_meas: Array, L_inv: Array | None, pooled: bool, robust: bool, tau: Array,
                 drift: bool) -> None:
        super().__init__(C_meas, L_inv, pooled, robust)
        self.L_scaled, self.L_inv = L_inv, None  # the metric block's rows unwhitened; whitened here
        self.tau, self.drift = np.asarray(tau, dtype=np.float64), drift

    def linearize(self, st: State) -> Linearization:
        x = np.asarray(st["camera_scale"], dtype=np.float64)
        f = np.exp(x[0] + (x[1] if self.drift else 0.0) * self.tau)  # (n,)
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
        Js = np.zeros((n, 6, self.drift + 1))
        Js[:, 3:, 0] = -f[:, None] * t_pred
        if self.drift:
            Js[:, 3:, 1] = self.tau[:, None] * Js[:, 3:, 0]
        if self.L_scaled is not None:
            L = self.L_scaled
            e = np.einsum("vij,vj->vi", L, e)
            J = {k: (L @ v.reshape(n, 6, -1)).reshape(6 * n, -1) for k, v in J.items()}
            Jd = (L @ Jd.reshape(n, 6, 6)).reshape(6 * n, 6)
            Js = L @ Js
        J["camera_scale"] = Js.reshape(6 * n, -1)
        return Linearization(e.ravel(), J, J_flange=Jd)


def check_determined(sigma_log: Array) -> None:
    """Refuse a scale the data do not determine: relative sigma of ``a`` above :data:`MAX_LOG_SCALE_SIGMA`.

    Raises
    ------
    DegenerateDataError
        With the measured sigma.
    """
    sd = float(sigma_log[0])
    if not sd <= MAX_LOG_SCALE_SIGMA:
        raise DegenerateDataError(
            f"the camera's scale is not determined by the motions (relative sigma {sd:.3g} > "
            f"{MAX_LOG_SCALE_SIGMA:g}): it needs the camera to translate while the robot rotates about at least two "
            "axes", quantity="scale_sigma_rel", value=sd)


def scale_summary(model: CameraScale, x: Array, cov: Array) -> dict[str, Any]:
    """JSON-ready account of the estimated scale: ``scale`` (at the first view, measured units per metre) and its
    one-sigma ``scale_sigma`` (first order, ``s * sigma_a``), the closed form's value, with drift the scale at the
    last view and ``log_drift`` (k) with its sigma, and the per-view scales.

    Parameters
    ----------
    model : CameraScale
    x : ndarray, shape (1,) or (2,)
        ``(a[, k])``.
    cov : ndarray, shape (size, size)
        Their covariance.
    """
    s = model.per_view(x)
    s_first = float(model.s0 * np.exp(x[0]))
    sd = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    out: dict[str, Any] = {
        "model": "drift" if model.drift else "constant",
        "scale": s_first,
        "scale_sigma": s_first * float(sd[0]),
        "log_scale_sigma": float(sd[0]),
        "closed_form_scale": float(model.s0),
        "unit": "measured camera length units per metre",
        "per_view": s.tolist(),
    }
    if model.drift:
        out.update({"log_drift": float(x[1]), "log_drift_sigma": float(sd[1]),
                    "scale_last": float(s[np.argmax(model.tau)]), "correlation": float(cov[0, 1] / (sd[0] * sd[1]))
                    if sd[0] > 0 and sd[1] > 0 else 0.0})
    return out
