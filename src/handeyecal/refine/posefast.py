"""The pose-level maximum-likelihood estimate for the plain case, with each view's flange nuisance marginalised.

:func:`refine_poses_fast` estimates the same model as :func:`handeyecal.refine.refine_poses` without joints,
camera covariances, component priors or a camera scale (``calibrate_poses``'s default): ``A_i X = Y B_i`` on SE(3),
each view's measured target pose with per-axis camera noise (decoupled error: rotation about the target origin and
the origin's translation, camera axes; six components, four below 20 views: :data:`POOLED_BELOW`), each recorded
flange pose with a rotation noise (right perturbation, flange frame) whose size is estimated with them, the flange
translation noise absorbed into the camera translation components (``refine.posegraph``'s module notes say why it
is not separable).

Instead of 6 nuisance parameters per view eliminated by a Schur complement on rebuilt residual blocks, each view's
flange perturbation ``d_i ~ N(0, s_r² I3)`` is marginalised analytically: linearised, the view's camera error is
``e_i = J_i xi + J_d,i d_i + eps_i`` (``xi`` the 12 tangent parameters of X and Y), so ``e_i ~ N(J_i xi, S_i)``
with

``S_i = sum_k s_k² G_k,i``, ``G_k,i`` = the camera axis selectors of group k and ``J_d,i[:, :3] J_d,i[:, :3]^T``
for the robot rotation,

the same likelihood as the Schur complement's to first order in the flange noise. Gauss-Newton on the 12
parameters, the variance components by Fisher scoring on the restricted likelihood (REML; the score and the
information from per-view traces ``tr(P G_k)``, ``tr(P G_k P G_l)`` with the rank-12 projection written out), each
view's weight a Huber weight on its Mahalanobis length (IRLS, threshold at the 99 % point of chi with 6 dof, so a
view as good as the noise says keeps weight 1), the views tested by their innovation and excluded only when they
fail the chi-square test at ``alpha``. Every step is vectorised over the views (batched 6x6 algebra): time and
memory O(N), no loop over views.

This module is part of the math core and never imports OpenCV.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import special

from .._stats import chi2_ppf
from ..errors import DegenerateDataError, InvalidInputError
from ..se3 import _so3_left_jacobian_inv, as_transforms, invert, se3_exp, skew, so3_log
from .posegraph import POOLED_GROUPS, TrackerPoseBlock, _psd
from .reprojection import (
    SIGMA_FLOORS,
    RefinementResult,
    _check_setup,
    _implied_T_base_ee,
    _too_few_views,
)
from .robust import RansacResult, ViewDiagnostics, _robust_scales, chi2_sf, ransac_views, start_values
from .uncertainty import Uncertainty

Array = NDArray[np.float64]

__all__ = ["SUBSAMPLE_VIEWS", "refine_poses_fast", "start_subsample"]

#: Above this many views the start (RANSAC and the closed forms) is computed on this many evenly spaced views and
#: the inlier test then run on all of them (O(N); the start only has to be inside the ML estimate's basin).
SUBSAMPLE_VIEWS = 200
#: Huber threshold on a view's Mahalanobis length (6 dof): the square root of chi-square's 99 % point.
HUBER_C = float(np.sqrt(chi2_ppf(0.99, 6)))
#: The iterations stop when the Gauss-Newton step and the scoring step are below this many standard errors (or
#: every variance changes by less than 0.1 %).
STEP_SE = 1e-2
#: Below this many views the camera noise has four components (tilt about x and y, roll, lateral x and y, depth:
#: PnP's symmetry), six per-axis ones from it on (``refine.posegraph`` pools below 10). With 15 views the two
#: extra components' estimation noise cost accuracy: ``benchmarks/accuracy.py --levels pose --seeds 40``, pooled
#: against per axis, median rotation error over the best closed form's 1.11 against 1.30 (eye-in-hand, 0.05 deg /
#: 0.5 mm on both), median translation 1.09 against 1.24 (eye-to-hand, robot noise only), no regime worse by more
#: than two bootstrap sds against three; at 30 views the two are within 2 % of each other in RMS (both setups,
#: 40 seeds).
POOLED_BELOW = 20
#: A variance's floor relative to the largest one of the same unit, in sigma (:meth:`_Noise.floors2`).
RELATIVE_FLOOR = 1e-2
#: A variance component whose redundancy stays below 1 for this many iterations is frozen (not determined).
STARVED_ITERATIONS = 10


def _huber_kappa(c: float, k: int = 6) -> float:
    """``E[w(q) q] / k`` for ``q ~ chi2(k)`` and the Huber weight ``w = min(1, c / sqrt(q))``: the factor that
    makes the weighted sums of squares consistent for Gaussian views (``E[q; q <= c²] = k P(chi2_{k+2} <= c²)``,
    ``E[sqrt(q); q > c²] = sqrt(2) Gamma((k+1)/2) / Gamma(k/2) P(chi2_{k+1} > c²)``)."""
    c2 = c * c
    inner = k * special.gammainc(0.5 * (k + 2), 0.5 * c2)
    root = np.sqrt(2.0) * np.exp(special.gammaln(0.5 * (k + 1)) - special.gammaln(0.5 * k))
    outer = c * root * special.gammaincc(0.5 * (k + 1), 0.5 * c2)
    return float((inner + outer) / k)


HUBER_KAPPA = _huber_kappa(HUBER_C)


def start_subsample(n: int) -> NDArray[np.intp] | None:
    """The views (evenly spaced, in order) the start is computed on for ``n`` views, or None for all of them."""
    if n <= SUBSAMPLE_VIEWS:
        return None
    return np.unique(np.round(np.linspace(0, n - 1, SUBSAMPLE_VIEWS)).astype(np.intp))


def _start(E: Array, C: Array, setup: str, X0: Array | None, Y0: Array | None, ransac: bool,
           rng: Any, closed_form: Any) -> tuple[Array, Array, NDArray[np.bool_], RansacResult | None]:
    """Start values and first selection: :func:`handeyecal.refine.robust.start_values` up to
    :data:`SUBSAMPLE_VIEWS` views; beyond, RANSAC on the subsample (``closed_form`` is then that of the subsample)
    and its inlier test, with its robust scales, on every view."""
    n = E.shape[0]
    sub = start_subsample(n)
    if sub is None or not ransac:
        return start_values(E, C, setup, np.ones(n, bool), X0, Y0, ransac, rng, min_ransac_views=4,
                            closed_form=closed_form)
    from ..formulation import absolute_form, view_residuals

    limit = chi2_ppf(1.0 - 1e-6, 6)  # ransac_views's default alpha
    res = None
    if closed_form is not None:
        # the caller's best closed form of the subsample, when every view of it passes the per-axis test against it
        # (a gross error in the subsample stands out against the median scale and sends it to RANSAC): what RANSAC
        # would end with, without its minimal sets (30 or more closed-form solves)
        e = _Views(setup, E[sub], C[sub], closed_form.X, closed_form.Y).e
        scale = 1.4826 * np.median(np.abs(e), axis=0) + 1e-15
        if np.all(np.sum((e / scale) ** 2, axis=1) <= limit):
            r, t = view_residuals(*absolute_form(setup, E[sub], C[sub]), closed_form.X, closed_form.Y)
            s_rot, s_trans = _robust_scales(r, 1e3 * t)
            res = RansacResult(X=closed_form.X, Y=closed_form.Y, inliers=np.ones(sub.size, bool), rotation_deg=r,
                               translation_mm=1e3 * t, sigma_rotation_deg=s_rot, sigma_translation_mm=s_trans,
                               n_samples=0, method=closed_form.method)
    # the inlier solve: Shah's closed form (the ML fit starts from it; the best of several would cost a pairing and
    # six solvers again), or the caller's best closed form of the subsample when every view of it is an inlier
    if res is None:
        res = ransac_views(E[sub], C[sub], setup, rng=rng, final_method="shah")
    if closed_form is not None and res.inliers.all() and res.n_samples:
        res = RansacResult(X=closed_form.X, Y=closed_form.Y, inliers=res.inliers, rotation_deg=res.rotation_deg,
                           translation_mm=res.translation_mm, sigma_rotation_deg=res.sigma_rotation_deg,
                           sigma_translation_mm=res.sigma_translation_mm, n_samples=res.n_samples,
                           method=res.method)
    A, B = absolute_form(setup, E, C)
    r, t = view_residuals(A, B, res.X, res.Y)
    t = 1e3 * t
    # the inlier test on every view: ransac_views's (alpha 1e-6), per camera axis (the camera error's robust scale
    # on each axis from the subsample's inliers): its isotropic test left good views out where the depth noise
    # dominates, and every such view costs a second round
    e = _Views(setup, E, C, res.X, res.Y).e
    scale = 1.4826 * np.median(np.abs(e[sub[res.inliers]]), axis=0) + 1e-15
    inl = np.sum((e / scale) ** 2, axis=1) <= limit
    if inl.sum() < 3:
        inl = (r / res.sigma_rotation_deg) ** 2 + (t / res.sigma_translation_mm) ** 2 <= limit
    full = RansacResult(X=res.X, Y=res.Y, inliers=inl, rotation_deg=r, translation_mm=t,
                        sigma_rotation_deg=res.sigma_rotation_deg, sigma_translation_mm=res.sigma_translation_mm,
                        n_samples=res.n_samples, method=res.method)
    X = res.X if X0 is None else as_transforms(X0, "X0", single=True)
    Y = res.Y if Y0 is None else as_transforms(Y0, "Y0", single=True)
    return X, Y, inl, full


def _so3_log_small(R: Array) -> Array:
    """Rotation vectors (n, 3) of rotations (n, 3, 3): ``atan2`` on the axis part below 3 rad (accurate there and
    several times faster than scipy's quaternion route), :func:`handeyecal.se3.so3_log` above."""
    ax = 0.5 * np.stack([R[:, 2, 1] - R[:, 1, 2], R[:, 0, 2] - R[:, 2, 0], R[:, 1, 0] - R[:, 0, 1]], axis=1)
    s = np.linalg.norm(ax, axis=1)
    c = 0.5 * (R[:, 0, 0] + R[:, 1, 1] + R[:, 2, 2] - 1.0)
    th = np.arctan2(s, c)
    f = np.where(s > 1e-12, th / np.where(s > 1e-12, s, 1.0), 1.0 + s * s / 6.0)
    out = ax * f[:, None]
    big = th > 3.0
    if big.any():
        out[big] = so3_log(R[big])
    return out


class _Views:
    """Each view's linearised camera error at (X, Y) with the flange poses as recorded: ``e`` (n, 6), ``J``
    (n, 6, 12) with respect to ``(xi_X, xi_Y)`` (left perturbations), ``Jd`` (n, 6, 6) with respect to the flange
    pose's right perturbation: the error and derivatives of :class:`handeyecal.refine.posegraph.TrackerPoseBlock`
    (``tests/test_posefast.py`` checks they agree) written out for the target origin.

    With ``q_x`` the target origin in X's parent frame (flange eye-in-hand, base eye-to-hand), ``L = R_X^T R_E^T``
    (eye-in-hand) or ``R_X^T R_E`` (eye-to-hand) and ``Jr^-1`` the inverse right Jacobian of the rotation error:
    rotation rows ``[Jr^-1 R_X^T, 0, -Jr^-1 L, 0]``, translation rows ``[-R_X^T [q_x]x, R_X^T, L [t_Y]x, -L]``; the
    flange's columns are X's eye-in-hand, Y's eye-to-hand.
    """

    def __init__(self, setup: str, E: Array, C: Array, X: Array, Y: Array) -> None:
        n = E.shape[0]
        RXt, tX, RY, tY = X[:3, :3].T, X[:3, 3], Y[:3, :3], Y[:3, 3]
        RE, tE = E[:, :3, :3], E[:, :3, 3]
        if setup == "eye_in_hand":
            L = RXt @ np.swapaxes(RE, 1, 2)
            q_x = np.einsum("vji,vj->vi", RE, tY - tE)
        else:
            L = RXt @ RE
            q_x = np.einsum("vij,j->vi", RE, tY) + tE
        R_pred = L @ RY
        t_pred = (q_x - tX) @ RXt.T
        e_rot = _so3_log_small(C[:, :3, :3] @ np.swapaxes(R_pred, 1, 2))
        self.e = np.concatenate([e_rot, C[:, :3, 3] - t_pred], axis=1)
        # e_rot = log(exp(e0) exp(-phi)): de = -Jr^-1(e0) dphi, Jr(e) = Jl(-e)
        Jr_inv = _so3_left_jacobian_inv(-e_rot)
        J = np.zeros((n, 6, 12))
        J[:, :3, :3] = Jr_inv @ RXt
        J[:, :3, 6:9] = -(Jr_inv @ L)
        J[:, 3:, :3] = -(RXt @ skew(q_x))
        J[:, 3:, 3:6] = RXt
        J[:, 3:, 6:9] = L @ skew(tY)
        J[:, 3:, 9:] = -L
        self.J = J
        self.Jd = J[:, :, :6] if setup == "eye_in_hand" else J[:, :, 6:]


class _Noise:
    """The variance components: ``n_cam`` camera groups (per axis, or pooled) and the robot rotation."""

    def __init__(self, pooled: bool) -> None:
        self.cam_group = POOLED_GROUPS if pooled else np.arange(6)
        self.n_cam = int(self.cam_group.max()) + 1
        self.K = self.n_cam + 1
        sel = np.zeros((self.n_cam, 6))
        sel[self.cam_group, np.arange(6)] = 1.0
        self.sel = sel  # (n_cam, 6) the axes of each camera group
        floors = np.array([SIGMA_FLOORS["rot"]] * 3 + [SIGMA_FLOORS["trans"]] * 3)
        self.floors = np.r_[[floors[self.cam_group == g].min() for g in range(self.n_cam)], SIGMA_FLOORS["rot"]]
        rot = np.r_[[bool(np.any(self.cam_group[:3] == g)) for g in range(self.n_cam)], True]
        self.rotation = rot  # (K,) which components are rotation variances (rad²), the others translation (m²)

    def floors2(self, s2: Array) -> Array:
        """The variances' floors at s2: the absolute ones, and ``RELATIVE_FLOOR²`` of the largest variance of the
        same unit (rotation, translation). A variance that small is zero for X and Y, and its rows weighed 1e8 or
        more times the others made the normal matrix and the views' inverses lose their digits (measured: 15
        views, the roll variance driven to 1e-13 rad², Gauss-Newton did not converge in 100 iterations)."""
        rel = np.where(self.rotation, s2[self.rotation].max(), s2[~self.rotation].max()) * RELATIVE_FLOOR**2
        return np.maximum(self.floors**2, rel)

    def atoms(self, s2: Array) -> Array:
        """(K, 7): component k is ``sum_a P[k, a] atom_a`` (camera axes 0..5, the robot rotation) at scales s2."""
        P = np.zeros((self.K, 7))
        P[self.cam_group, np.arange(6)] = s2[self.cam_group]
        P[-1, 6] = s2[-1]
        return P

    def components(self, v: _Views) -> Array:
        """``G_k,i`` (K, n, 6, 6) at unit scales."""
        n = v.e.shape[0]
        G = np.zeros((self.K, n, 6, 6))
        idx = np.arange(6)
        G[: self.n_cam, :, idx, idx] = self.sel[:, None, :]
        Jr = v.Jd[:, :, :3]
        G[-1] = Jr @ np.swapaxes(Jr, 1, 2)
        return G


def _inv3_sym(K: Array) -> tuple[Array, NDArray[np.bool_]]:
    """Inverses of symmetric positive definite (n, 3, 3) by the adjugate, and which of them are well conditioned
    (the determinant above 1e-10 of the product of the diagonal; the others are to be inverted otherwise)."""
    a, b, c = K[:, 0, 0], K[:, 0, 1], K[:, 0, 2]
    d, e, f = K[:, 1, 1], K[:, 1, 2], K[:, 2, 2]
    c00, c01, c02 = d * f - e * e, c * e - b * f, b * e - c * d
    c11, c12, c22 = a * f - c * c, b * c - a * e, a * d - b * b
    det = a * c00 + b * c01 + c * c02
    ok = np.isfinite(det) & (det > 1e-10 * np.abs(a * d * f))
    out = np.stack([c00, c01, c02, c01, c11, c12, c02, c12, c22], axis=1).reshape(-1, 3, 3)
    return out / np.where(ok, det, 1.0)[:, None, None], ok


def _woodbury_inv(d: Array, Jr: Array, sr2: float) -> Array:
    """``(diag(d) + sr2 Jr Jr^T)^-1`` (n, 6, 6) for ``Jr`` (n, 6, 3), by the Woodbury identity (a 3x3 inverse per
    view instead of a 6x6 one): ``D^-1 - D^-1 Jr (I / sr2 + Jr^T D^-1 Jr)^-1 Jr^T D^-1``; views whose 3x3 matrix
    is ill conditioned (variances at their floors next to large ones) are inverted directly."""
    if d.max() > 1e8 * d.min():  # the identity's subtraction would lose the small variances' digits
        return _sym_inv(np.diag(d) + sr2 * (Jr @ np.swapaxes(Jr, 1, 2)))
    Di = 1.0 / d
    DJ = Jr * Di[None, :, None]
    K = np.swapaxes(Jr, 1, 2) @ DJ
    K[:, np.arange(3), np.arange(3)] += 1.0 / sr2
    Ki, ok = _inv3_sym(K)
    W = -(DJ @ Ki @ np.swapaxes(DJ, 1, 2))
    W[:, np.arange(6), np.arange(6)] += Di
    if not ok.all():
        bad = ~ok
        S = np.diag(d) + sr2 * (Jr[bad] @ np.swapaxes(Jr[bad], 1, 2))
        W[bad] = _sym_inv(S)
    return W


def _robust_cost(q: Array, robust: bool) -> float:
    """``sum rho(sqrt(q_i))``: ``q`` below ``HUBER_C²``, ``2 c sqrt(q) - c²`` above (Huber on the views'
    Mahalanobis lengths; the IRLS weight ``min(1, c / sqrt(q))`` is its derivative over ``2 sqrt(q)``), or
    ``sum q`` (Gaussian)."""
    if not robust:
        return float(np.sum(q))
    r = np.sqrt(np.maximum(q, 0.0))
    return float(np.sum(np.where(r <= HUBER_C, q, 2.0 * HUBER_C * r - HUBER_C**2)))


def _inv_scaled(M: Array) -> Array:
    """Inverse of a symmetric positive (semi-)definite matrix after scaling it to unit diagonal (its columns mix
    radians and metres, and variances at their floors weigh some rows 1e8 times more); pseudo-inverse when
    singular."""
    dm = np.sqrt(np.clip(np.diag(M), 1e-300, None))
    Mn = M / np.outer(dm, dm)
    try:
        Mi = np.linalg.inv(Mn)
    except np.linalg.LinAlgError:
        Mi = np.linalg.pinv(Mn, hermitian=True)
    if not np.isfinite(Mi).all():
        Mi = np.linalg.pinv(Mn, hermitian=True)
    return Mi / np.outer(dm, dm)


def _sym_inv(S: Array) -> Array:
    """Inverses of symmetric positive definite (n, 6, 6) (LU: a third of Cholesky's cost in numpy's batched
    routines), symmetrised; LinAlgError when one is not finite."""
    Si = np.linalg.inv(S)
    if not np.isfinite(Si).all():
        raise np.linalg.LinAlgError("singular view covariance")
    return 0.5 * (Si + np.swapaxes(Si, 1, 2))


class _Fit:
    """One fit on a selection of views: X, Y, the scales, the weights and the information at the optimum."""

    X: Array
    Y: Array
    s2: Array  # (K,) variance components
    est: NDArray[np.bool_]  # (K,) still estimated (not frozen)
    w: Array  # (m,) Huber weights of the fitted views
    cov: Array  # (12, 12)
    shares: Array  # (K, 12, 12)
    log_cov: Array  # (K, K)
    red: Array  # (K,)
    n_iter: int
    converged: bool
    d: Array  # (m, 6) the flange perturbations' posterior means


class _Point:
    """The weighted normal equations and the REML quantities at one (X, Y) and scales (m views, K components).

    The components are sums of 7 unit *atoms*: the camera axes ``D_a = e_a e_a^T`` (a = 0..5) and the robot
    rotation ``R_i = Jr_i Jr_i^T`` (``Jr`` the flange rotation's columns of ``J_d``), ``G~_k = s_k² sum_{atoms of
    k} atom``; every trace is written out per atom from the per-view products ``W``, ``W J``, ``W Jr``,
    ``Jr^T W Jr``, ``H = w W J M^-1 J^T W`` (O(m) elementwise work, no K-fold 6x6 products):
    ``tr(W D_a W D_b) = W_ab²``, ``tr(W D_a W R) = |(W Jr)_a|²``, ``tr(W R W R) = |Jr^T W Jr|_F²``, the same with
    one W replaced by H for the projection's correction.
    """

    def __init__(self, v: _Views, s2: Array, noise: _Noise, robust: bool, reml: bool) -> None:
        m = v.e.shape[0]
        Jr = v.Jd[:, :, :3]
        W = _woodbury_inv(s2[noise.cam_group], Jr, s2[-1])
        We = (W @ v.e[:, :, None])[:, :, 0]
        q = np.einsum("vi,vi->v", v.e, We)
        w = np.minimum(1.0, HUBER_C / np.sqrt(np.maximum(q, 1e-300))) if robust else np.ones(m)
        WJ = W @ v.J  # (m, 6, 12)
        wJ = (v.J * w[:, None, None]).reshape(-1, 12)
        M = wJ.T @ WJ.reshape(-1, 12)
        self.M = M = 0.5 * (M + M.T)
        self.g = wJ.T @ We.ravel()
        self.Minv = Minv = _inv_scaled(M)
        self.w, self.We = w, We
        self.cost = _robust_cost(q, robust)
        if not reml:
            return
        P = noise.atoms(s2)  # (K, 7) the components as sums of atoms, with their scales
        rw = np.sqrt(w)
        Z = WJ * rw[:, None, None]
        WJr = W @ Jr  # (m, 6, 3)
        U = (np.swapaxes(Jr, 1, 2) @ WJ) * rw[:, None, None]  # (m, 3, 12) sqrt(w) Jr^T W J
        A = np.empty((7, 12, 12))
        for a in range(6):
            A[a] = Z[:, a, :].T @ Z[:, a, :]
        Uf = U.reshape(-1, 12)
        A[6] = Uf.T @ Uf
        u = np.einsum("vai,va->vi", Jr, We)  # Jr^T W e
        num = np.r_[np.einsum("v,va->a", w, We**2), np.einsum("v,vi->", w, u**2)]
        PW = np.swapaxes(Jr, 1, 2) @ WJr  # (m, 3, 3) Jr^T W Jr
        trWG = np.r_[np.einsum("vaa->a", W), np.einsum("vii->", PW)]
        MA = Minv[None] @ A  # (7, 12, 12)
        red = trWG - np.einsum("kii->k", MA)
        H = ((WJ.reshape(-1, 12) @ Minv).reshape(m, 6, 12) @ np.swapaxes(WJ, 1, 2)) * w[:, None, None]
        Hr = H @ Jr
        Q = np.swapaxes(Jr, 1, 2) @ Hr  # Jr^T H Jr
        T1 = np.empty((7, 7))
        T2 = np.empty((7, 7))
        T1[:6, :6] = np.einsum("vab,vab->ab", W, W)
        T2[:6, :6] = np.einsum("vab,vab->ab", H, W)
        T1[:6, 6] = T1[6, :6] = np.einsum("vac,vac->a", WJr, WJr)
        T2[:6, 6] = T2[6, :6] = np.einsum("vac,vac->a", Hr, WJr)
        T1[6, 6] = float(np.einsum("vij,vij->", PW, PW))
        T2[6, 6] = float(np.einsum("vij,vij->", Q, PW))
        T3 = np.einsum("iab,jba->ij", MA, MA)
        self.A = np.einsum("ka,aij->kij", P, A)
        self.num = P @ num
        self.red = P @ red
        self.info = 0.5 * (P @ (T1 - 2.0 * T2 + T3) @ P.T)


def _fit(setup: str, E: Array, C: Array, X: Array, Y: Array, s2: Array, noise: _Noise, robust: bool,
         estimate: NDArray[np.bool_], max_iter: int = 100) -> _Fit:
    """Gauss-Newton on (X, Y) with IRLS weights, interleaved with REML Fisher scoring of the variance components.

    Each iteration: linearise, the views' covariances ``S_i`` and their inverses ``W_i``, the Huber weights
    ``w_i`` of ``q_i = e_i^T W_i e_i``, the weighted normal matrix ``M = sum w_i J_i^T W_i J_i``; a scoring step on
    ``theta_k = log s_k²`` (score ``(sum w_i e_i^T W_i G~_k W_i e_i / kappa - tr(P G~_k)) / 2`` with
    ``G~_k = s_k² G_k`` and ``tr(P G~_k) = sum tr(W_i G~_k,i) - tr(M^-1 A_k)``, ``A_k = sum w_i J_i^T W_i G~_k,i W_i
    J_i``; information ``tr(P G~_k P G~_l) / 2`` from the same per-view products), then the Gauss-Newton step
    ``-M^-1 sum w_i J_i^T W_i e_i`` with the new scales. A component whose redundancy ``tr(P G~_k)`` stays below 1
    for 3 iterations is not determined by the data: it is frozen (``refine.solver``'s rule).
    """
    K = noise.K
    kappa = HUBER_KAPPA if robust else 1.0
    est = estimate.copy()
    starved = np.zeros(K, int)
    converged = False
    it = 0
    prev_step: Array | None = None
    beta = 1.0
    v_next: _Views | None = None
    for it in range(1, max_iter + 1):  # noqa: B007 (the count is reported after the loop)
        v = _Views(setup, E, C, X, Y) if v_next is None else v_next
        pt = _Point(v, s2, noise, robust, bool(est.any()))
        s_used = s2
        scale_step = 0.0
        if est.any():
            red, info = pt.red, pt.info
            num = pt.num / kappa
            starved = np.where(est & (red < 1.0), starved + 1, 0)
            est &= starved < STARVED_ITERATIONS
            idx = np.flatnonzero(est)
            if idx.size:
                score = 0.5 * (num[idx] - red[idx])
                forstner = np.log(np.maximum(num[idx], 1e-300) / np.maximum(red[idx], 1e-9))
                Ii = info[np.ix_(idx, idx)]
                try:
                    step = np.linalg.solve(Ii, score)
                except np.linalg.LinAlgError:
                    step = forstner
                if not (np.all(np.isfinite(step))
                        and np.all((np.sign(step) == np.sign(forstner)) | (np.abs(forstner) < 0.02))):
                    step = forstner
                # damping from the last two steps (refine.solver._Engine._damped): along the ridge where two
                # components explain the same residuals the scoring step overshoots and would oscillate
                if prev_step is not None and prev_step.shape == step.shape:
                    pp = float(prev_step @ Ii @ prev_step)
                    if pp > 1e-12 and float(step @ Ii @ step) > 1e-12:
                        gain = (1.0 - float(step @ Ii @ prev_step) / pp) / beta
                        beta = float(np.clip(1.0 / gain, 0.2, 1.0)) if gain > 0 else 1.0
                else:
                    beta = 1.0
                prev_step = step.copy()
                step = np.clip(beta * step, -1.0, 1.0)
                scale_step = float(step @ Ii @ step)
                floor2 = noise.floors2(s2)
                new = np.maximum(s2[idx] * np.exp(step), floor2[idx])
                at_floor = (new <= floor2[idx] * (1 + 1e-9)) & (s2[idx] <= floor2[idx] * (1 + 1e-9))
                if np.all(at_floor | (np.abs(np.log(new / s2[idx])) < 1e-3)):
                    scale_step = 0.0
                s2 = s2.copy()
                s2[idx] = new
        # the Gauss-Newton step at the scales it was computed with, halved until the robust cost does not rise
        # (the next linearisation is that of the accepted point)
        dxi = -pt.Minv @ pt.g
        gn = float(dxi @ pt.M @ dxi)
        for _ in range(10):
            Xt, Yt = se3_exp(dxi[:6]) @ X, se3_exp(dxi[6:]) @ Y
            vt = _Views(setup, E, C, Xt, Yt)
            Wt = _woodbury_inv(s_used[noise.cam_group], vt.Jd[:, :, :3], s_used[-1])
            qt = np.einsum("vi,vij,vj->v", vt.e, Wt, vt.e)
            # a step below STEP_SE of the standard errors changes the cost by less than its round-off: accepted
            if gn < STEP_SE**2 or _robust_cost(qt, robust) <= pt.cost * (1.0 + 1e-9):
                X, Y, v_next = Xt, Yt, vt
                break
            dxi = 0.5 * dxi
            gn *= 0.25
        else:
            gn, v_next = 0.0, v  # no descent: at the optimum for these scales to round-off
        if gn < STEP_SE**2 and scale_step < STEP_SE**2:
            converged = True
            break
    # the information, shares and redundancies: those of the last iteration's point when it converged (its last
    # steps are below STEP_SE of the standard errors), else at the final point and scales
    if not (converged and hasattr(pt, "info")):
        v = _Views(setup, E, C, X, Y)
        pt = _Point(v, s2, noise, robust, True)
    log_cov = np.zeros((K, K))
    e_idx = np.flatnonzero(estimate)  # every estimated component counts for the regions (frozen ones too)
    if e_idx.size:
        sub = pt.info[np.ix_(e_idx, e_idx)]
        try:
            log_cov[np.ix_(e_idx, e_idx)] = np.linalg.inv(sub)
        except np.linalg.LinAlgError:
            log_cov[np.ix_(e_idx, e_idx)] = np.linalg.pinv(sub)
    f = _Fit()
    f.X, f.Y, f.s2, f.est, f.w, f.red, f.n_iter, f.converged = X, Y, s2, est, pt.w, pt.red, it, converged
    d = np.zeros((v.e.shape[0], 6))
    d[:, :3] = -s2[-1] * np.einsum("vai,va->vi", v.Jd[:, :, :3], pt.We)
    f.d = d
    f.cov = 0.5 * (pt.Minv + pt.Minv.T)
    f.shares = pt.Minv[None] @ pt.A @ pt.Minv[None]
    f.log_cov = _psd(log_cov)
    return f


def _start_scales(setup: str, E: Array, C: Array, X: Array, Y: Array, noise: _Noise) -> Array:
    """Start variances: half of each camera axis's robust spread to the camera, the mean rotation spread's other
    half to the robot (``refine.posegraph``'s start), none below the floors."""
    e = TrackerPoseBlock(C, None).error(setup, X, Y, E)
    rms2 = np.median(e**2, axis=0) / 0.455 + 1e-24  # median of chi2(1) = 0.455
    cam = np.bincount(noise.cam_group, weights=rms2) / np.bincount(noise.cam_group)
    rob = np.mean(rms2[:3]) / 2.0
    return np.maximum(np.r_[cam / 2.0, rob], noise.floors**2)


def _view_tests(setup: str, E: Array, C: Array, fit: _Fit, noise: _Noise, in_fit: NDArray[np.bool_],
                alpha: float) -> dict[str, Array]:
    """Every view's innovation under its predicted covariance ``S_i`` (plus ``J_i C_xy J_i^T`` for views out of
    the fit, whose error is a prediction); chi-square with 6 dof for a consistent view
    (``refine.posegraph._pose_view_tests``)."""
    v = _Views(setup, E, C, fit.X, fit.Y)
    Jr = v.Jd[:, :, :3]
    Si = _woodbury_inv(fit.s2[noise.cam_group], Jr, fit.s2[-1])
    out = np.flatnonzero(~in_fit)
    if out.size:
        S = np.zeros((out.size, 6, 6))
        S[:, np.arange(6), np.arange(6)] = fit.s2[noise.cam_group]
        S += fit.s2[-1] * (Jr[out] @ np.swapaxes(Jr[out], 1, 2)) + v.J[out] @ fit.cov @ np.swapaxes(v.J[out], 1, 2)
        S = 0.5 * (S + np.swapaxes(S, 1, 2))
        try:
            Si[out] = _sym_inv(S)
        except np.linalg.LinAlgError:  # near-singular: eigenvalues clipped at 1e-3 of the largest
            ev, V = np.linalg.eigh(S)
            ev = np.maximum(ev, 1e-3 * ev.max(axis=1, keepdims=True))
            Si[out] = (V / ev[:, None, :]) @ np.swapaxes(V, 1, 2)
    c1 = np.einsum("vi,vi->v", v.e, (Si @ v.e[:, :, None])[:, :, 0])
    corr = invert(E) @ _implied_T_base_ee(setup, fit.X, fit.Y, C)
    return {
        "innovation": c1, "p": chi2_sf(c1, 6),
        "corr_deg": np.rad2deg(np.linalg.norm(_so3_log_small(corr[:, :3, :3]), axis=1)),
        "corr_mm": 1e3 * np.linalg.norm(corr[:, :3, 3], axis=1),
        "fail": c1 > chi2_ppf(1.0 - alpha, 6),
    }


def refine_poses_fast(
    T_base_ee: ArrayLike,
    T_cam_target: ArrayLike,
    setup: str = "eye_in_hand",
    X0: ArrayLike | None = None,
    Y0: ArrayLike | None = None,
    *,
    robust: bool = True,
    estimate_noise: bool = True,
    reject_views: bool = True,
    alpha: float = 1e-3,
    ransac: bool = True,
    max_rounds: int = 6,
    rng: np.random.Generator | int | None = 0,
    closed_form: Any = None,
    robot_noise: bool = True,
    pooled: bool | None = None,
) -> RefinementResult:
    """Maximum-likelihood ``A_i X = Y B_i`` on SE(3), robot rotation and per-axis camera noise estimated, each
    view's flange nuisance marginalised (module notes); the model of :func:`handeyecal.refine.refine_poses`
    without ``cov_cam``, ``sigma_robot``, joints, priors or camera scale.

    Parameters
    ----------
    T_base_ee : array_like, shape (N, 4, 4)
        Recorded flange poses in the robot base, metres (``docs/conventions.md``).
    T_cam_target : array_like, shape (N, 4, 4)
        Measured target poses in the camera frame, metres.
    setup : {"eye_in_hand", "eye_to_hand"}
    X0, Y0 : array_like, shape (4, 4), optional
        Start values (``T_ee_cam`` / ``T_base_target`` or ``T_base_cam`` / ``T_ee_target``); by default RANSAC's.
    robust : bool
        Huber weights on the views' Mahalanobis lengths (threshold :data:`HUBER_C`); False: Gaussian.
    estimate_noise : bool
        Estimate the variance components (False: held at their start values, the data's robust spreads).
    reject_views : bool
        Exclude views whose innovation fails the chi-square (6 dof) test at ``alpha``; re-test after each round.
    alpha : float
    ransac : bool
        RANSAC over views for the start and the first selection (above :data:`SUBSAMPLE_VIEWS` views on an
        evenly spaced subsample of that many, its inlier test then on all views).
    max_rounds : int
    rng : numpy.random.Generator or int or None
        Randomness of RANSAC.
    closed_form : HandEyeResult, optional
        The best closed form of the views RANSAC runs on (all of them, or :func:`start_subsample`'s), when the
        caller has it.
    robot_noise : bool
        Model the flange rotation noise (default). False: the flange poses taken as exact, the camera noise alone
        estimated (the model the errors-in-variables one replaced; for comparisons).
    pooled : bool, optional
        Four camera noise components (tilt about x and y, roll, lateral x and y, depth) instead of six per-axis
        ones; by default below :data:`POOLED_BELOW` views in the first fit.

    Returns
    -------
    RefinementResult
        As :func:`handeyecal.refine.refine_poses`'s (``camera`` None, the image fields NaN, ``extra`` with the
        per-axis camera noise, ``sigma_robot_translation_m`` NaN: absorbed); ``views.weight`` are the Huber
        weights of the views in the fit (0 for views out).

    Raises
    ------
    InvalidInputError
        Bad shapes.
    DegenerateDataError
        Fewer than 3 consistent views, or data that do not determine X and Y.
    """
    t0 = time.perf_counter()
    _check_setup(setup)
    E = as_transforms(T_base_ee, "T_base_ee")
    C = as_transforms(T_cam_target, "T_cam_target")
    n = E.shape[0]
    if C.shape[0] != n:
        raise InvalidInputError(f"T_base_ee has {n} poses but T_cam_target has {C.shape[0]}")
    if n < 3:
        raise DegenerateDataError(f"only {n} views; need at least 3", quantity="n_views", value=float(n))
    X, Y, active, ransac_res = _start(E, C, setup, None if X0 is None else np.asarray(X0, float),
                                      None if Y0 is None else np.asarray(Y0, float), ransac, rng, closed_form)
    noise = _Noise(pooled=int(active.sum()) < POOLED_BELOW if pooled is None else bool(pooled))
    s2 = _start_scales(setup, E[active], C[active], X, Y, noise)
    estimate = np.full(noise.K, estimate_noise)
    if not robot_noise:
        s2[-1], estimate[-1] = noise.floors[-1] ** 2, False
    seen: list[bytes] = []
    tests: dict[str, Array] | None = None
    fit: _Fit | None = None
    rounds = n_iter = 0
    for _ in range(max_rounds):
        rounds += 1
        if active.sum() < 3:
            raise _too_few_views(active, _reasons(tests, active, alpha), [])
        try:
            fit = _fit(setup, E[active], C[active], X, Y, s2, noise, robust, estimate)
        except np.linalg.LinAlgError as exc:
            raise DegenerateDataError(f"the {int(active.sum())} views do not determine X and Y (singular "
                                      "information)", quantity="n_views", value=float(active.sum())) from exc
        n_iter += fit.n_iter
        X, Y, s2 = fit.X, fit.Y, fit.s2
        if not reject_views:
            break
        tests = _view_tests(setup, E, C, fit, noise, active, alpha)
        passed = ~tests["fail"]
        if (passed == active).all():
            break
        key = passed.tobytes()
        if key in seen:
            break
        seen.append(active.tobytes())
        active = passed
    assert fit is not None
    return _result(setup, E, fit, noise, active, tests, alpha, ransac_res, rounds, n_iter,
                   estimate_noise, robot_noise, time.perf_counter() - t0)


def _reasons(tests: dict[str, Array] | None, active: NDArray[np.bool_], alpha: float) -> list[str]:
    from .posegraph import _pose_reasons

    return _pose_reasons(tests, active, alpha)


def _result(setup: str, E: Array, fit: _Fit, noise: _Noise, active: NDArray[np.bool_],
            tests: dict[str, Array] | None, alpha: float, ransac_res: RansacResult | None, rounds: int, n_iter: int,
            estimated: bool, robot_noise: bool, elapsed: float) -> RefinementResult:
    """The :class:`RefinementResult` of the last fit (the views it used: ``active`` when the rounds converged)."""
    n = E.shape[0]
    nan = np.full(n, np.nan)
    innov, pval, cdeg, cmm = (nan.copy() for _ in range(4)) if tests is None else (
        tests["innovation"], tests["p"], tests["corr_deg"], tests["corr_mm"])
    reasons = _reasons(tests, active, alpha)
    weight = np.zeros(n)
    if fit.w.size == int(active.sum()):
        weight[active] = fit.w
    else:  # max_rounds ran out with a new selection: the fitted views are not those in ``active``
        weight[active] = 1.0
    views = ViewDiagnostics(active, innov, pval, cdeg, cmm, nan, nan, tuple(reasons), alpha, weight=weight)
    sigma = np.sqrt(fit.s2)
    rob_rot = float(sigma[-1])
    K = noise.K + 1  # groups as refine_poses reports them: camera..., robot.rotation, robot.translation
    shares = np.zeros((K, 12, 12))
    shares[: noise.K] = fit.shares
    log_cov = np.zeros((K, K))
    log_cov[: noise.K, : noise.K] = fit.log_cov
    unc = Uncertainty(setup=setup, X=fit.X, Y=fit.Y, cov=fit.cov, sigma_robot_rotation_rad=rob_rot,
                      sigma_robot_translation_m=float("nan"), cov_shares=shares, log_scale_cov=log_cov)
    # the flange poses' posterior means d_i = -Q J_d^T S^-1 e_i (Q = s_r² on the rotation, the translation absorbed)
    E_est = E.copy()
    idx = np.flatnonzero(active)
    if fit.d.shape[0] == idx.size:
        E_est[idx] = E[idx] @ se3_exp(fit.d)
    cam = sigma[: noise.n_cam][noise.cam_group]
    extra = {"sigma_cam_rotation_deg": np.rad2deg(cam[:3]), "sigma_cam_translation_mm": 1e3 * cam[3:6],
             "robot_noise_absorbed": False, "robot_translation_absorbed": True,
             "camera_components": "pooled" if noise.n_cam == 4 else "per_axis", "solver": "posefast"}
    red = {"camera": float(fit.red[: noise.n_cam].sum()), "robot_rotation": float(fit.red[-1]),
           "robot_translation": 0.0}
    return RefinementResult(
        setup=setup, X=fit.X, Y=fit.Y, camera=None, T_base_ee=E_est, uncertainty=unc, views=views,
        sigma_px=float("nan"), sigma_robot_rotation_rad=rob_rot, sigma_robot_translation_m=float("nan"),
        noise_estimated={"camera": estimated, "robot": estimated and robot_noise}, redundancy=red,
        reprojection_rms_px=float("nan"), converged=fit.converged, n_rounds=rounds, n_vce_iterations=n_iter,
        n_evaluations=n_iter + rounds, elapsed_s=elapsed, ransac=ransac_res, extra=extra,
    )
