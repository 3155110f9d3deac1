"""The clock offset's uncertainty in X's and Y's covariance: the calibration's covariance marginal over the offset.

The calibration of a stream runs in two steps: the offset ``dt`` is estimated by the maximum-likelihood
adjustment over all the images (:func:`~handeyecal.streams.offset.refine_offset`, with X and Y), then X and Y by
the refinement on the keyframes, their flange poses interpolated at ``t + dt_hat``
(:func:`handeyecal.calibrate_poses`). That refinement's covariance ``S`` is conditional on ``dt``: it ignores that
``dt_hat`` has an error, which moves every keyframe's flange pose along the robot's velocity at once (a common
error that no view-by-view noise model or jackknife over views sees).

Why this propagation (and not dt as one more parameter of the keyframe refinement): the offset is determined by
all the images (up to ``MAX_FINE_IMAGES``), the keyframes are a hundred of them; a parameter of the keyframe
refinement would be estimated from the keyframes alone, worse. So the reported X is ``X_kf(dt_hat)`` and, to first
order, with ``theta = (xi_X, xi_Y)``::

    theta_kf(dt_hat) = theta_kf(dt) + G (dt_hat - dt),      G = d theta_kf / d dt          (12,)
    cov = S + G s^2 G^T + G c^T + c G^T,                      c = Cov(theta_kf(dt), dt_hat)  (12,)

``s`` the offset's sigma. ``G`` is measured on the refinement itself: the keyframe refinement re-run from its
solution with the flange poses interpolated at ``t + dt_hat +- h`` (central differences; the same views, the
rejected ones left out). The cross term ``c`` is not zero, because the keyframes are among the images the offset
was estimated from. With linearised maximum-likelihood estimators both, the offset's error is ``s^2`` times the
efficient score ``sum_i (J_i,dt - J_i,theta K)^T W e_i`` over all images (``K = H_theta^-1 H_theta,dt`` of the
offset's adjustment, :attr:`~handeyecal.streams.offset.FineOffset.dt_regression`), and the keyframe estimate's
error ``H_kf^-1 sum_kf J_i,theta^T W e_i``; their covariance is ``c = s^2 (K_kf - K)`` with ``K_kf = -G`` (exact
when both weight the residuals by their noise; approximate here: the offset's adjustment whitens by one rotation
and one translation scale, the refinement by its per-axis noise model). So::

    cov = S + s^2 [K K^T - (K_kf - K)(K_kf - K)^T]

which is ``S + s^2 K K^T`` (the joint adjustment's marginal covariance) when the keyframes are all the images, and
``S`` when the keyframes do not depend on ``dt`` (``G = 0``: at rest). For a rotation-only offset (a camera stream
known only up to scale) ``K`` has no translation part; the offset's error then comes from the rotations alone, and
the translation part of ``c`` is that of the rotation part carried by the translation's regression on the rotation
in ``S`` (``c_t = S_tr S_rr^-1 c_r``: the translation estimate's dependence on the rotation errors).

The term is added as one more share of the covariance with a given scale (``Uncertainty.cov_shares``), after the
jackknife's model error factor (the folds all share the same ``dt_hat``, so their spread does not contain it);
negative eigenvalues of the term (the cross term can lower the variance along some direction; the estimates
of ``G`` and ``K`` can make it slightly indefinite) are set to zero, a conservative choice. Measured coverage
(``tests/test_streams_uncertainty.py``, 20 seeds of an arm's joints at twice the default speed, every image a
keyframe, along the direction the term enlarges most, chi-square(20) band 7.4-40.0): 24.6 with the term, 60.0
without it for a camera stream up to scale; 26.3 and 46.2 for a metric one. With 100 of ~600 images as keyframes
and the default motion the term is a few per cent of X's variance.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..errors import DataError
from ..refine.uncertainty import tangent_error
from .interpolate import PoseInterpolator, TimedPoses

Array = NDArray[np.float64]

__all__ = ["offset_uncertainty"]

#: The central differences' half step, seconds (:func:`offset_uncertainty`).
STEP_S = 1e-4

_ROT = np.array([0, 1, 2, 6, 7, 8])
_TRA = np.array([3, 4, 5, 9, 10, 11])


def offset_uncertainty(result: Any, pairing: Any, robot: TimedPoses | PoseInterpolator, *,
                       interpolation: str = "cubic", max_gap_s: float | None = None, camera_scale: str = "known",
                       step_s: float = STEP_S, rng: int = 0) -> tuple[Any, dict[str, Any]]:
    """The calibration's uncertainty with the clock offset's (module docstring).

    Parameters
    ----------
    result : HandEyeResult
        ``calibrate_poses`` on ``pairing``'s keyframes, in their order (``method="auto"``: with an uncertainty).
    pairing : StreamPairing
        From :func:`~handeyecal.streams.pair_streams`, with the estimated offset (a given offset adds nothing).
    robot : TimedPoses or PoseInterpolator
        The robot stream ``T_base_ee`` (robot clock, metres) the keyframes were interpolated from.
    interpolation, max_gap_s :
        As in :func:`~handeyecal.streams.pair_streams` (for a :class:`TimedPoses`).
    camera_scale : {"known", "unknown", "drift"}
        As given to ``calibrate_poses`` (the refinement is re-run with it).
    step_s : float
        The central differences' half step, seconds. The refinement re-estimates its noise scales, which are
        smallest near the estimated offset and grow quadratically away from it: their effect on X is of second
        order in the step, and it showed above 0.5 ms (simulated 2x-speed arm motion: dX/ddt 0.33 mm/ms at
        0.02-0.2 ms steps, 0.29 at 1 ms, 0.09 at 10 ms); 0.1 ms is well inside and well above the refinement's
        convergence noise (the same to 1 % at 0.02 ms).
    rng : int
        Seed of the re-run refinements.

    Returns
    -------
    result : HandEyeResult
        With ``uncertainty.cov`` marginal over the offset (unchanged without an estimated offset or uncertainty).
    info : dict
        JSON-ready: whether the term was included (and why not), ``dt``'s sigma (ms), ``dX/ddt`` (deg and mm per
        ms, norms), X's one-sigma norms without and with the term, the term's share of X's variance.
    """
    from ..refine.posegraph import refine_poses

    unc = getattr(result, "uncertainty", None)
    fine = pairing.fine
    if fine is None:
        return result, {"included": False, "reason": "the offset was given (no estimate, no uncertainty)"}
    if unc is None:
        return result, {"included": False, "reason": "the calibration has no uncertainty (not method auto)"}
    if not np.isfinite(fine.sigma_s) or fine.sigma_s <= 0:
        return result, {"included": False, "reason": "the offset's sigma is not defined"}
    interp = robot if isinstance(robot, PoseInterpolator) else PoseInterpolator(robot, interpolation, max_gap_s)
    n = pairing.camera_index.size
    kept = np.setdiff1d(np.arange(n), np.asarray(result.refinement.get("excluded_views", []), dtype=np.intp))
    s2 = fine.sigma_s ** 2
    h = float(step_s)
    scaled = camera_scale != "known"
    C = pairing.T_cam_target[kept]
    kw: dict[str, Any] = {"ransac": False, "reject_views": False, "rng": rng}
    if scaled:
        kw.update(camera_scale=True, scale_drift=camera_scale == "drift", view_times=pairing.t_camera[kept])
    theta = []
    for sign in (1.0, -1.0):
        E = interp.poses(pairing.t_robot[kept] + sign * h)
        try:
            ref = refine_poses(E, C, result.setup, result.X, result.Y, **kw)
        except DataError as exc:  # the keyframes' refinement cannot be re-run (too few views left): say so
            return result, {"included": False, "reason": f"the refinement at the offset +- {1e3 * h:g} ms failed: "
                                                          f"{exc}"}
        theta.append(np.r_[tangent_error(ref.X, result.X), tangent_error(ref.Y, result.Y)])
    G = (theta[0] - theta[1]) / (2.0 * h)
    K = fine.dt_regression
    S = np.asarray(unc.cov, dtype=np.float64)
    c = s2 * (-G - K)
    if fine.rotation_only:  # no translation parameters in the offset's adjustment: c_t through S's regression
        c_r = c[_ROT]
        M = S[np.ix_(_TRA, _ROT)] @ np.linalg.pinv(S[np.ix_(_ROT, _ROT)])
        c = np.zeros(12)
        c[_ROT], c[_TRA] = c_r, M @ c_r
    term = s2 * np.outer(G, G) + np.outer(G, c) + np.outer(c, G)
    term = 0.5 * (term + term.T)
    w, V = np.linalg.eigh(term)
    clipped = float(-w[w < 0].sum())
    term = (V * np.clip(w, 0.0, None)) @ V.T
    shares, log_cov = unc.cov_shares, unc.log_scale_cov
    if shares.shape[0] == 0:  # no noise shares: the covariance so far as one share of given scale
        shares, log_cov = S[None], np.zeros((1, 1))
    k = log_cov.shape[0]
    lc = np.zeros((k + 1, k + 1))
    lc[:k, :k] = log_cov
    new = replace(unc, cov=S + term, cov_shares=np.concatenate([shares, term[None]]), log_scale_cov=lc, _cache={})

    def norms(cov: Array) -> tuple[float, float]:
        return (float(np.rad2deg(np.sqrt(np.trace(cov[:3, :3])))), float(1e3 * np.sqrt(np.trace(cov[3:6, 3:6]))))

    r0, t0 = norms(S)
    r1, t1 = norms(new.cov)
    info = {
        "included": True,
        "method": ("propagated: cov = S + s^2 G G^T + G c^T + c G^T, G = dX/ddt of the keyframe refinement "
                   "(central differences), c = s^2 (K_kf - K) the cross term with the offset's adjustment"
                   + (" (rotation-only offset: c's translation part through S's regression)"
                      if fine.rotation_only else "")),
        "sigma_dt_ms": 1e3 * fine.sigma_s,
        "step_ms": 1e3 * h,
        "dX_ddt_rotation_deg_per_ms": float(np.rad2deg(np.linalg.norm(G[:3])) * 1e-3),
        "dX_ddt_translation_mm_per_ms": float(np.linalg.norm(G[3:6])),
        "x_sigma_without": {"rotation_deg": r0, "translation_mm": t0},
        "x_sigma_with": {"rotation_deg": r1, "translation_mm": t1},
        "x_variance_share": float(np.trace(term[:6, :6]) / max(np.trace(new.cov[:6, :6]), 1e-300)),
        "clipped_negative_variance": clipped,
    }
    return replace(result, uncertainty=new), info

