"""Systematic robot pose error without joint angles: a correlated prior over the views, and what it adds to the
uncertainty of X and Y.

A real arm's recorded flange poses are off by its kinematic errors (link lengths, joint zeros), which are smooth
functions of the configuration: views taken near each other share most of their error. The noise model of the
refinement treats each view's robot pose error as independent, so the part of the error the views share moves X
(and Y) without showing in the residuals, and its covariance is too small: on a simulated UR5e with sub-millimetre
DH errors and no joint angles given, the truth lay inside the reported 95 % region of X in half the seeds
(``benchmarks/stability.py``). When the joint angles are given, the pipeline estimates the DH errors instead
(:mod:`handeyecal.refine.kinematic_model`); without them this module covers their effect.

Model: each used view's flange pose error ``e_i = (omega_i, dp_i)`` (rotation vector and flange origin shift, both
in the base frame, where an arm's error field is smooth: a wrist roll moves neither) is the sum of a Gaussian
process over the views and white noise::

    cov(e_i, e_j) = k(i, j) diag(s_r² I3, s_t² I3) + [i = j] diag(w_r² I3, w_t² I3),
    k(i, j) = exp(-(|p_i - p_j|² / L_m² + angle(R_i, R_j)² / L_rad²) / 2),

with correlation lengths ``L_m`` = 1 m and ``L_rad`` = 2 rad. Kinematic errors change over about a radian of joint
motion, but what X absorbs without a trace is the part of the error the views share, and the kernel's length is what
links it to the part the residuals show: measured on a simulated UR5e with 0.3 mm / 0.03 deg DH errors, no joints,
16 seeds (pose level), the truth fell inside the 95 % region eye-to-hand in 6 of 16 seeds with 0.5 m / 1 rad, 13
with 1 m / 2 rad and 12 with 2 m / 4 rad; eye-in-hand in 15, 16 and 15 (a likelihood-weighted average over the three
lengths gave 9 eye-to-hand: the residuals do not tell the lengths apart). On the real sets the longer lengths also
bring the jackknife closer to what the model expects of it (ViSP 2023 0.44 / 0.61 against 0.37 / 0.54, translation /
rotation). The four scales are estimated by restricted maximum likelihood (REML) from each view's flange correction
(the flange pose its image implies through X and Y, against the recorded one): REML integrates out X and Y, whose
fit absorbs part of any error, so the scales are not biased low by that absorption. White residuals give ``s ~ 0``
(no inflation); residuals that are similar for nearby views give ``s > 0``. The correlated part's effect on the
estimate is ``G K_s G^T`` with ``G`` the sensitivity of the weighted least-squares estimate of ``(xi_X, xi_Y)`` to
the views' flange errors: that covariance is added to the noise model's (:meth:`Uncertainty.with_systematic`).

What no data can show is not covered: the part of the error common to every view that X or Y absorbs exactly (a
constant flange-frame error for an eye-in-hand X, a constant base-frame error for an eye-to-hand X) is seen only
through the correlation that links it to the part that varies. Eye-to-hand, where a UR's parallel shoulder and
elbow joints give a rotation error almost constant in the base frame, this covers little (measured in
``benchmarks/stability.py``).

Written by hand: no library fits a Gaussian-process prior on SE(3) pose errors with the fixed effects (X, Y)
integrated out; the optimisation is scipy's.

The math core: never imports OpenCV.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike
from scipy.optimize import minimize
from scipy.spatial.transform import Rotation

from ..errors import InvalidInputError
from ..se3 import as_transforms, invert, se3_exp

Array = np.ndarray

__all__ = [
    "CORRELATION_LENGTH_M",
    "CORRELATION_LENGTH_RAD",
    "SystematicRobotError",
    "expected_jackknife",
    "systematic_robot_error",
]

#: Correlation lengths of an arm's systematic pose error over the flange poses: metres of flange travel ...
CORRELATION_LENGTH_M = 1.0
#: ... and radians of flange rotation.
CORRELATION_LENGTH_RAD = 2.0
#: Above this many views the error is estimated from this many, evenly spread over the dataset (the REML's dense
#: 6N x 6N matrices: 288 MB each at 1,000 views). An error the views share does not average out with more views,
#: so its effect on X from 100 views stands for that from all (2.6 s of CPU at 100 views, 14 s at 200);
#: ``n_views`` says how many were used.
MAX_VIEWS = 100
#: A correlated scale below this fraction of the white one (in variance) is taken as absent.
NEGLIGIBLE = 1e-3


@dataclass(frozen=True, eq=False)
class SystematicRobotError:
    """The correlated robot pose error the views show, and its effect on X and Y.

    Attributes
    ----------
    sigma_rotation_deg, sigma_translation_mm : float
        Estimated scale of the correlated part (per axis, degrees and millimetres); 0 when the residuals show none.
    white_rotation_deg, white_translation_mm : float
        Estimated scale of the independent part (robot and camera noise seen at the flange).
    length_m, length_rad : float
        Correlation lengths of the prior.
    mean_correlation : float
        Mean prior correlation between two different views (``k(i, j)``, i != j).
    cov : ndarray, shape (12, 12)
        What the correlated part adds to the covariance of ``(xi_X, xi_Y)`` (left tangent, rotation first): rad²,
        rad·m, m².
    shares : ndarray, shape (2, 12, 12)
        ``cov`` split by the two scales (rotation, translation) it is linear in.
    log_scale_cov : ndarray, shape (2, 2)
        Covariance of the estimated ``log s_r²`` and ``log s_t²`` (REML, inverse Hessian); zero rows for a scale at
        its lower bound.
    loglik_gain : float
        REML log-likelihood of the model over the white-only model (>= 0): the evidence for a correlated error.
    n_views : int
        Views it was estimated from.
    jackknife_excess : ndarray, shape (12, 12)
        What a jackknife over these views is expected to show beyond the covariance of the estimate, under this
        model (white and correlated errors; :func:`expected_jackknife`), same tangent and units as ``cov``. An
        error the views share moves every leave-one-view-out refit alike, so the jackknife sees only the part
        that differs from view to view (a negative share); each fold's leverage makes the jackknife of a linear
        estimate larger than its covariance (a positive share, present without correlated error too).
    """

    sigma_rotation_deg: float
    sigma_translation_mm: float
    white_rotation_deg: float
    white_translation_mm: float
    length_m: float
    length_rad: float
    mean_correlation: float
    cov: Array
    shares: Array = field(default_factory=lambda: np.zeros((2, 12, 12)))
    log_scale_cov: Array = field(default_factory=lambda: np.zeros((2, 2)))
    loglik_gain: float = 0.0
    n_views: int = 0
    jackknife_excess: Array = field(default_factory=lambda: np.zeros((12, 12)))

    @property
    def present(self) -> bool:
        """Whether a correlated error was found (either scale above zero)."""
        return bool(self.sigma_rotation_deg > 0 or self.sigma_translation_mm > 0)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready summary (without the covariance)."""
        return {
            "model": "Gaussian process over the flange poses (base frame), REML",
            "sigma_rotation_deg": self.sigma_rotation_deg,
            "sigma_translation_mm": self.sigma_translation_mm,
            "white_rotation_deg": self.white_rotation_deg,
            "white_translation_mm": self.white_translation_mm,
            "correlation_length_m": self.length_m,
            "correlation_length_deg": float(np.rad2deg(self.length_rad)),
            "mean_correlation": self.mean_correlation,
            "loglik_gain": self.loglik_gain,
            "n_views": self.n_views,
        }


def _implied_flange(setup: str, X: Array, Y: Array, C: Array) -> Array:
    """The flange poses (N, 4, 4) the target poses imply through X and Y (``docs/conventions.md``)."""
    if setup == "eye_in_hand":  # T_base_ee T_ee_cam T_cam_target = T_base_target
        return Y @ invert(C) @ invert(X)
    return X @ C @ invert(Y)  # T_base_ee T_ee_target = T_base_cam T_cam_target


def _corrections(setup: str, X: Array, Y: Array, C: Array, E: Array) -> Array:
    """Each view's implied flange pose against the recorded one, (N, 6): rotation vector (rad) and origin shift (m),
    both in the base frame."""
    F = _implied_flange(setup, X, Y, C)
    w = Rotation.from_matrix(F[:, :3, :3] @ np.transpose(E[:, :3, :3], (0, 2, 1))).as_rotvec()
    return np.hstack([w, F[:, :3, 3] - E[:, :3, 3]])


def _jacobian(setup: str, X: Array, Y: Array, C: Array, E: Array, h: float = 1e-7) -> tuple[Array, Array]:
    """The stacked corrections (6N,) and their Jacobian (6N, 12) in the left tangents of X and Y (central
    differences: the corrections are smooth, and twelve evaluations of a vectorised function cost nothing)."""
    c0 = _corrections(setup, X, Y, C, E).ravel()
    J = np.empty((c0.size, 12))
    for k in range(12):
        d = np.zeros(6)
        d[k % 6] = h
        P, M = se3_exp(d), se3_exp(-d)
        if k < 6:
            cp, cm = _corrections(setup, P @ X, Y, C, E), _corrections(setup, M @ X, Y, C, E)
        else:
            cp, cm = _corrections(setup, X, P @ Y, C, E), _corrections(setup, X, M @ Y, C, E)
        J[:, k] = (cp - cm).ravel() / (2 * h)
    return c0, J


def _kernel(E: Array, length_m: float, length_rad: float) -> Array:
    """Prior correlation (N, N), unitless, of the views' errors from their flange poses ``T_base_ee`` (N, 4, 4),
    metres; ``length_m`` in metres, ``length_rad`` in radians."""
    p = E[:, :3, 3]
    d2 = np.sum((p[:, None] - p[None]) ** 2, axis=-1) / length_m**2
    rel = np.einsum("iab,jcb->ijac", E[:, :3, :3], E[:, :3, :3])
    ang = np.arccos(np.clip((np.trace(rel, axis1=2, axis2=3) - 1.0) / 2.0, -1.0, 1.0))
    return np.exp(-0.5 * (d2 + ang**2 / length_rad**2))


class _Reml:
    """Restricted log-likelihood of the corrections under ``V(theta) = kron(K, S_s) + W_w`` with the fixed effects
    ``J`` (the tangents of X and Y) integrated out; ``theta`` = log of (s_r², s_t², w_r², w_t²).

    REML is the likelihood of the residual contrasts ``y = Q^T c``, ``Q`` an orthonormal basis of the complement of
    ``J``'s columns: ``y ~ N(0, sum_k exp(theta_k) A_k)`` with ``A_k = Q^T V_k Q`` fixed, so each evaluation is one
    Cholesky factorisation of a (6N - 12) matrix, and the gradient is analytic."""

    def __init__(self, c: Array, J: Array, K: Array) -> None:
        n = K.shape[0]
        self.rot = np.tile(np.r_[True, True, True, False, False, False], n)
        self.K_rot = np.kron(K, np.diag([1.0, 1, 1, 0, 0, 0]))
        self.K_tr = np.kron(K, np.diag([0.0, 0, 0, 1, 1, 1]))
        U, sv, _ = np.linalg.svd(J, full_matrices=True)
        rank = int(np.sum(sv > sv[0] * 1e-10))
        Q = U[:, rank:]
        self.y = Q.T @ c
        self.A = np.stack([Q.T @ self.K_rot @ Q, Q.T @ self.K_tr @ Q, (Q.T * self.rot) @ Q, (Q.T * ~self.rot) @ Q])

    def nll_grad(self, theta: Array) -> tuple[float, Array]:
        w = np.exp(theta)
        M = np.tensordot(w, self.A, axes=1)
        try:
            L = np.linalg.cholesky(M)
        except np.linalg.LinAlgError:
            return 1e300, np.zeros(4)
        Li = np.linalg.inv(L)
        Mi = Li.T @ Li
        a = Mi @ self.y
        f = float(np.sum(np.log(np.diag(L))) + 0.5 * self.y @ a)
        g = 0.5 * w * (np.einsum("ij,kji->k", Mi, self.A) - np.einsum("i,kij,j->k", a, self.A, a))
        return f, g

    def nll(self, theta: Array) -> float:
        return self.nll_grad(theta)[0]


def _hessian(f: Any, x: Array, h: float = 1e-3) -> Array:
    """Central-difference Hessian of a scalar function."""
    n = x.size
    H = np.empty((n, n))
    for i in range(n):
        for j in range(i, n):
            ei, ej = np.eye(n)[i] * h, np.eye(n)[j] * h
            H[i, j] = H[j, i] = (f(x + ei + ej) - f(x + ei - ej) - f(x - ei + ej) + f(x - ei - ej)) / (4 * h * h)
    return H


def expected_jackknife(J: Array, weights: Array, V: Array, information: Array | None = None) -> Array:
    """Expected leave-one-view-out jackknife covariance of a weighted least-squares estimate whose observation
    errors have covariance ``V``.

    The estimate is ``xi = A^-1 J^T W c`` with ``A = J^T W J`` (plus ``information``, a prior's, which every fold
    keeps). Dropping view i (its six rows) moves it by ``d_i = -(A - A_i)^-1 J_i^T W_i r_i``, ``r = (I - J G) c``
    the residuals, ``G = A^-1 J^T W`` (the exact downdate of a linear estimate), so each move is linear in the
    errors, ``d_i = M_i c``, and the jackknife ``(n - 1)/n sum_i (d_i - dbar)(d_i - dbar)^T`` has the expectation
    ``(n - 1)/n sum_i (M_i - Mbar) V (M_i - Mbar)^T``. With ``V`` the correlated part of the errors this is the
    share of its covariance ``G V G^T`` that a jackknife over the views can see: an error common to all views
    moves no fold against another.

    Written by hand: the closed form of a linear estimator's jackknife is a few lines of algebra that no library
    provides for arbitrary correlated errors.

    Parameters
    ----------
    J : ndarray, shape (6N, p)
        The observations' Jacobian, six rows per view.
    weights : ndarray, shape (6N,)
        The estimate's weights (diagonal ``W``).
    V : ndarray, shape (6N, 6N)
        Covariance of the observation errors whose jackknife is wanted.
    information : ndarray, shape (p, p), optional
        Information every fold keeps (a prior on components of the estimate).

    Returns
    -------
    ndarray, shape (p, p)
    """
    m, p = J.shape
    n = m // 6
    JW = J.T * weights  # (p, 6N)
    A = JW @ J + (0.0 if information is None else np.asarray(information, dtype=np.float64))
    G = np.linalg.solve(A, JW)
    R = np.eye(m) - J @ G  # residuals r = R c
    B = np.empty((n, p, 6))
    for i in range(n):  # B_i = -(A - A_i)^-1 J_i^T W_i
        rows = slice(6 * i, 6 * i + 6)
        Ai = JW[:, rows] @ J[rows]
        try:
            B[i] = -np.linalg.solve(A - Ai, JW[:, rows])
        except np.linalg.LinAlgError:  # a view the estimate cannot do without: its fold is undetermined
            B[i] = np.nan
    ok = np.isfinite(B).all(axis=(1, 2))
    B, idx = B[ok], np.flatnonzero(ok)
    k = idx.size
    if k < 2:
        return np.zeros((p, p))
    RV = R @ V @ R.T
    blocks = RV.reshape(n, 6, n, 6)[idx][:, :, idx]  # (k, 6, k, 6): cov(r_i, r_j)
    # sum_i M_i V M_i^T - k Mbar V Mbar^T, with M_i = B_i R_i and Mbar = (1/k) sum_i M_i
    ar = np.arange(k)
    diag = np.einsum("iba,iac,idc->bd", B, blocks[ar, :, ar, :], B)
    S = np.einsum("iba,iajc->bjc", B, blocks).reshape(p, 6 * k)  # sum_i M_i V R_j^T, then times B_j^T
    full = S @ np.transpose(B, (1, 0, 2)).reshape(p, 6 * k).T
    return (k - 1) / k * (diag - full / k)


def systematic_robot_error(
    setup: str,
    X: ArrayLike,
    Y: ArrayLike,
    T_base_ee: ArrayLike,
    T_cam_target: ArrayLike,
    *,
    length_m: float = CORRELATION_LENGTH_M,
    length_rad: float = CORRELATION_LENGTH_RAD,
    prior_information: ArrayLike | None = None,
) -> SystematicRobotError:
    """Estimate the correlated robot pose error of the views and what it adds to the covariance of X and Y.

    Parameters
    ----------
    setup : {"eye_in_hand", "eye_to_hand"}
    X, Y : array_like, shape (4, 4)
        The calibration (``T_ee_cam`` and ``T_base_target``, or ``T_base_cam`` and ``T_ee_target``), metres.
    T_base_ee : array_like, shape (N, 4, 4)
        The recorded flange poses of the views the calibration used, metres.
    T_cam_target : array_like, shape (N, 4, 4)
        Their target poses in the camera frame (of a target of the size the calibration used), metres.
    length_m, length_rad : float
        Correlation lengths of the prior (module docstring).
    prior_information : array_like, shape (12, 12), optional
        Information of the user's values for components of X and Y in ``(xi_X, xi_Y)`` (left tangent, rotation
        first; ``J^T J`` of the whitened rows, :func:`handeyecal.lowdof.prior_rows`): the estimate's sensitivity
        to the views' errors is that of the estimate with them (motion about one axis: no view error moves X along
        the axis when the user gave that translation).

    Returns
    -------
    SystematicRobotError

    Raises
    ------
    InvalidInputError
        Bad shapes or lengths, or fewer than 4 views.
    """
    X = as_transforms(X, "X", single=True)
    Y = as_transforms(Y, "Y", single=True)
    E = as_transforms(T_base_ee, "T_base_ee")
    C = as_transforms(T_cam_target, "T_cam_target")
    if setup not in ("eye_in_hand", "eye_to_hand"):
        raise InvalidInputError(f"setup: expected eye_in_hand or eye_to_hand, got {setup!r}")
    if E.shape != C.shape:
        raise InvalidInputError(f"T_base_ee and T_cam_target: expected equal counts, got {len(E)} and {len(C)}")
    n = E.shape[0]
    if n < 4:
        raise InvalidInputError(f"systematic robot error: needs at least 4 views (12 parameters absorb 2), got {n}")
    if not (length_m > 0 and length_rad > 0):
        raise InvalidInputError(f"correlation lengths: expected positive, got {length_m} m and {length_rad} rad")
    if n > MAX_VIEWS:  # the REML is O(N³) in time and O(N²) in memory: fit on evenly spread views
        keep_views = np.unique(np.linspace(0, n - 1, MAX_VIEWS).round().astype(np.intp))
        E, C = E[keep_views], C[keep_views]
        n = E.shape[0]
    c, J = _jacobian(setup, X, Y, C, E)
    P = None if prior_information is None else np.asarray(prior_information, dtype=np.float64)
    K = _kernel(E, length_m, length_rad)
    fit = _fit(c, J, K, P)
    sr, st, wr, wt = fit["scales"]
    return SystematicRobotError(
        sigma_rotation_deg=float(np.rad2deg(np.sqrt(sr))), sigma_translation_mm=float(1e3 * np.sqrt(st)),
        white_rotation_deg=float(np.rad2deg(np.sqrt(wr))), white_translation_mm=float(1e3 * np.sqrt(wt)),
        length_m=float(length_m), length_rad=float(length_rad),
        mean_correlation=float(np.mean(K[~np.eye(n, dtype=bool)])), cov=fit["shares"].sum(axis=0),
        shares=fit["shares"], log_scale_cov=fit["log_cov"], loglik_gain=fit["gain"], n_views=n,
        jackknife_excess=fit["excess"],
    )


def _fit(c: Array, J: Array, K: Array, prior_information: Array | None) -> dict[str, Any]:
    """REML fit of the four scales for one kernel ``K`` (N, N), and the correlated part's effect on X and Y:
    ``nll`` (the REML negative log-likelihood at the optimum), ``scales`` (s_r², s_t², w_r², w_t²; rad², m²),
    ``keep`` (which correlated scale is above :data:`NEGLIGIBLE`), ``shares`` (2, 12, 12), ``log_cov`` (2, 2),
    ``excess`` (12, 12, :attr:`SystematicRobotError.jackknife_excess`) and ``gain``."""
    reml = _Reml(c, J, K)
    v_r = float(np.mean(c[reml.rot] ** 2)) + 1e-18
    v_t = float(np.mean(c[~reml.rot] ** 2)) + 1e-18
    lo = np.log([v_r * 1e-8, v_t * 1e-8, v_r * 1e-8, v_t * 1e-8])
    hi = np.log([v_r * 1e3, v_t * 1e3, v_r * 1e3, v_t * 1e3])
    best = None
    for f in (0.05, 0.5, 0.95):  # the likelihood can have separate optima: start from several splits
        x0 = np.log([f * v_r, f * v_t, (1 - f) * v_r, (1 - f) * v_t])
        res = minimize(reml.nll_grad, x0, jac=True, method="L-BFGS-B", bounds=list(zip(lo, hi, strict=True)))
        if best is None or res.fun < best.fun:
            best = res
    theta = np.array(best.x)

    def white_only(t: Array) -> tuple[float, Array]:  # the correlated scales at their lower bound
        f, g = reml.nll_grad(np.r_[lo[:2], t])
        return f, g[2:]

    white = minimize(white_only, np.log([v_r, v_t]), jac=True, method="L-BFGS-B",
                     bounds=list(zip(lo[2:], hi[2:], strict=True)))
    gain = max(0.0, float(white.fun - best.fun))
    sr, st, wr, wt = np.exp(theta)
    keep = np.array([sr > NEGLIGIBLE * wr, st > NEGLIGIBLE * wt])
    sr, st = (sr if keep[0] else 0.0), (st if keep[1] else 0.0)
    # sensitivity of the weighted least-squares estimate to the views' errors, weighed as the model says
    Wd = 1.0 / np.where(reml.rot, wr + sr, wt + st)
    A = J.T @ (Wd[:, None] * J)
    if prior_information is not None:
        A = A + prior_information
    G = np.linalg.solve(A, J.T * Wd)  # (12, 6N)
    shares = np.stack([G @ (s * Kc) @ G.T for s, Kc in ((sr, reml.K_rot), (st, reml.K_tr))])
    # the jackknife's expectation under the whole model (white and correlated), less the estimate's covariance
    V = np.diag(np.where(reml.rot, wr, wt)) + sr * reml.K_rot + st * reml.K_tr
    excess = expected_jackknife(J, Wd, V, prior_information) - G @ V @ G.T
    log_cov = np.zeros((2, 2))
    if keep.any():
        H = _hessian(reml.nll, theta)
        try:
            inv = np.linalg.inv(H)
        except np.linalg.LinAlgError:
            inv = np.full((4, 4), np.nan)
        idx = np.flatnonzero(keep)
        if np.isfinite(inv).all() and (np.diag(inv)[idx] > 0).all():
            log_cov[np.ix_(idx, idx)] = inv[np.ix_(idx, idx)]
        else:  # a flat likelihood: the scale is barely determined
            log_cov[idx, idx] = 2.0
    return {"nll": float(best.fun), "scales": (float(sr), float(st), float(wr), float(wt)), "keep": keep,
            "shares": shares, "log_cov": log_cov, "excess": excess, "gain": gain}
