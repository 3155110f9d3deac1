"""Uncertainty of a refined hand-eye calibration.

The refinements are weighted least-squares adjustments whose residuals are divided by their standard deviations
(estimated from the data by variance-component estimation). At the optimum the covariance of all parameters is the
inverse of the Gauss-Newton normal matrix ``N = J^T W J`` (W the robust IRLS weights, 1 for Gaussian inliers).
The parameters are a few global ones (X, Y and optionally intrinsics) and a 6-vector per view (the flange pose
nuisance), so ``N`` is block-arrow shaped; the covariance of the global parameters, with every nuisance
parameter marginalised out, is the inverse of the Schur complement ``S = N_gg - sum_i N_gi N_ii^-1 N_ig``, computed
in O(N) (:func:`marginal_covariance`). The same blocks give the redundancy of each group of observations
(``r_k = n_k - tr(N^-1 N_k)``), which the variance-component estimation needs.

Covariances of X and Y are 6x6 matrices in the tangent space of ``docs/conventions.md``: left perturbation
``X = exp(xi) @ X_hat``, ``xi = (omega, v)``, rotation first (rad², rad·m, m²). :class:`Uncertainty` turns them into
numbers a user can act on: the one-sigma error of each rotation axis (degrees) and of the position of the frame's
origin along each axis (millimetres), and the predicted position error of any point (1-sigma and a 95% radius).

This module is part of the math core and never imports OpenCV.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import optimize, sparse

from .._stats import chi2_cdf, chi2_ppf, norm_ppf
from ..errors import DegenerateDataError, InvalidInputError
from ..se3 import as_transforms, invert, se3_log, skew

Array = NDArray[np.float64]

__all__ = [
    "PositionError",
    "Stability",
    "Uncertainty",
    "jackknife_stability",
    "marginal_covariance",
    "point_covariance",
    "quadratic_form_quantile",
    "tangent_error",
    "variance_component_information",
]


# ----------------------------------------------------------------------------------------------------------------
# block-arrow normal equations
# ----------------------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class NormalBlocks:
    """Normal matrix ``J^T W J`` of a block-arrow problem.

    Attributes
    ----------
    gg : ndarray, shape (ng, ng)
        Global-global block.
    gl : ndarray, shape (nv, ng, 6)
        Global-local block of each view.
    ll : ndarray, shape (nv, 6, 6)
        Local-local (diagonal) block of each view.
    """

    gg: Array
    gl: Array
    ll: Array

    def __add__(self, other: NormalBlocks) -> NormalBlocks:
        return NormalBlocks(self.gg + other.gg, self.gl + other.gl, self.ll + other.ll)


def view_padding(S: sparse.csr_matrix) -> NDArray[np.intp] | None:
    """The rows of each view as an (nv, c) index into the rows, c the most rows of a view, padded with m (the
    index of an appended zero row): for :func:`normal_blocks`' stacked products; None where the padding would
    more than double the rows (views with very unequal numbers of rows: the products with S are then cheaper)."""
    nv, m = S.shape
    counts = np.diff(S.indptr)
    c = int(counts.max(initial=0))
    if c == 0 or nv * c > 2 * m + 64:
        return None
    idx = np.full((nv, c), m, np.intp)
    idx[np.arange(c) < counts[:, None]] = S.indices  # row by row: each view's rows in order
    return idx


def _padded(A: Array, pad: NDArray[np.intp]) -> Array:
    """``A`` (m, k) gathered to (nv, c, k) by a :func:`view_padding` index, zero rows for the padding."""
    ext = np.zeros((A.shape[0] + 1, A.shape[1]))
    ext[:-1] = A
    return ext[pad]


def normal_blocks(Jg: Array, Jl: Array | None, S: sparse.csr_matrix | None, w: Array, nv: int,
                  per_view: int | None = None, pad: NDArray[np.intp] | None = None) -> NormalBlocks:
    """Blocks of ``J^T diag(w) J`` for rows with global Jacobian ``Jg`` (m, ng) and local ``Jl`` (m, 6).

    ``S`` is the (nv, m) view indicator of the rows (``robust.view_indicator``); with ``nv == 0`` there are no
    local parameters. ``per_view``: the rows are view by view, that many each (``row_view == repeat(arange(nv),
    per_view)``), and the sums over each view's rows are broadcast products instead of products with S.
    ``pad``: :func:`view_padding` of S, the same with each view's rows gathered and padded with zero rows (views
    with unequal numbers of rows: the corners of a ChArUco board or of a partly seen one).
    """
    ng = Jg.shape[1]
    Jgw = Jg * w[:, None]
    gg = Jgw.T @ Jg
    if nv == 0 or Jl is None or (S is None and per_view is None):
        return NormalBlocks(gg, np.zeros((0, ng, 6)), np.zeros((0, 6, 6)))
    if per_view is not None:
        # sums of c outer products per view: stacked (k, c) @ (c, 6) products (einsum's optimised path does the
        # same batched product but spends more in planning it, einsum_path, than in the product at these sizes)
        c = per_view
        Jl3 = Jl.reshape(nv, c, 6)
        gl = (np.swapaxes(Jgw.reshape(nv, c, ng), 1, 2) @ Jl3 if Jg.any() else np.zeros((nv, ng, 6)))
        ll = np.swapaxes((Jl * w[:, None]).reshape(nv, c, 6), 1, 2) @ Jl3
        return NormalBlocks(gg, gl, ll)
    Jlw = Jl * w[:, None]
    if pad is not None:
        Jl3 = _padded(Jl, pad)
        gl = np.swapaxes(_padded(Jgw, pad), 1, 2) @ Jl3 if Jg.any() else np.zeros((nv, ng, 6))
        return NormalBlocks(gg, gl, np.swapaxes(_padded(Jlw, pad), 1, 2) @ Jl3)
    if Jg.any():
        gl = (S @ (Jgw[:, :, None] * Jl[:, None, :]).reshape(-1, ng * 6)).reshape(nv, ng, 6)
    else:  # rows that see no global parameter (priors on the nuisance)
        gl = np.zeros((nv, ng, 6))
    ll = (S @ (Jlw[:, :, None] * Jl[:, None, :]).reshape(-1, 36)).reshape(nv, 6, 6)
    return NormalBlocks(gg, gl, ll)


@dataclass(frozen=True)
class MarginalCovariance:
    """Inverse of a block-arrow normal matrix, in the blocks that are ever needed.

    Attributes
    ----------
    gg : ndarray, shape (ng, ng)
        Covariance of the global parameters, nuisance marginalised (inverse of the Schur complement).
    gl : ndarray, shape (nv, ng, 6)
        Cross-covariance of the global parameters and each view's nuisance.
    ll : ndarray, shape (nv, 6, 6)
        Covariance of each view's nuisance.
    """

    gg: Array
    gl: Array
    ll: Array
    Dinv: Array = field(default_factory=lambda: np.zeros((0, 6, 6)))
    G: Array = field(default_factory=lambda: np.zeros((0, 0, 6)))

    def trace_with(self, N: NormalBlocks) -> float:
        """``tr(C @ N)`` for a block-arrow ``N`` (the part of the parameters one observation group determines)."""
        return float(np.sum(self.gg * N.gg) + 2.0 * np.sum(self.gl * N.gl) + np.sum(self.ll * N.ll))

    def sandwich_gg(self, N: NormalBlocks) -> Array:
        """Global block of ``C @ N @ C``: the part of the global covariance that one observation group's
        information ``N`` accounts for (the parts of all groups add up to ``C_gg``)."""
        T = self.gg @ N.gg @ self.gg
        if N.ll.shape[0]:
            cross = self.gg @ np.tensordot(N.gl, self.gl, axes=([0, 2], [0, 2]))
            T = T + cross + cross.T + np.tensordot(self.gl @ N.ll, self.gl, axes=([0, 2], [0, 2]))
        return 0.5 * (T + T.T)


def marginal_covariance(N: NormalBlocks, names: tuple[str, ...] | None = None) -> MarginalCovariance:
    """Invert a block-arrow normal matrix by the Schur complement on the per-view blocks, in O(N).

    Parameters
    ----------
    N : NormalBlocks
    names : tuple of str, optional
        Names of the global parameters, for the error message when they are not determined.

    Raises
    ------
    DegenerateDataError
        The data do not determine the global parameters (the Schur complement is singular).
    """
    ng = N.gg.shape[0]
    if N.ll.shape[0]:
        try:
            Dinv = np.linalg.inv(N.ll)
        except np.linalg.LinAlgError as exc:  # a view's flange pose without any information: cannot happen with priors
            raise DegenerateDataError("a view's flange pose is not determined by its prior and its image") from exc
        G = N.gl @ Dinv  # N_gi D_i^-1
        Sc = N.gg - np.tensordot(G, N.gl, axes=([0, 2], [0, 2]))
    else:
        Dinv = np.zeros((0, 6, 6))
        G = np.zeros((0, ng, 6))
        Sc = N.gg
    Sc = 0.5 * (Sc + Sc.T)
    # Equilibrate before inverting: rotations in rad, translations in m and focal lengths in px differ by 1e6.
    d = np.sqrt(np.clip(np.diag(Sc), 1e-300, None))
    Se = Sc / np.outer(d, d)
    ev = np.linalg.eigvalsh(Se)
    if ev[0] <= 1e-13 * ev[-1]:
        vec = np.linalg.eigh(Se)[1][:, 0]
        worst = int(np.argmax(np.abs(vec)))
        label = names[worst] if names is not None and worst < len(names) else f"global parameter {worst}"
        raise DegenerateDataError(
            f"the data do not determine the calibration: the information matrix is singular (condition "
            f"{ev[-1] / max(ev[0], 1e-300):.2g}), weakest direction mostly along {label}; add views with rotations "
            "about other axes",
            quantity="condition_number",
            value=float(ev[-1] / max(ev[0], 1e-300)),
        )
    Cgg = np.linalg.inv(Se) / np.outer(d, d)
    Cgg = 0.5 * (Cgg + Cgg.T)
    Cgl = -(Cgg @ G)
    Cll = Dinv + np.swapaxes(G, 1, 2) @ Cgg @ G
    return MarginalCovariance(Cgg, Cgl, Cll, Dinv, G)


def variance_component_information(
    cov: MarginalCovariance, blocks: list[NormalBlocks], n_rows: ArrayLike
) -> Array:
    """Fisher information (K, K) of the log variance components ``theta_k = log s_k²`` (restricted likelihood).

    ``I_kl = 1/2 [delta_kl (n_k - 2 tr(C N_k)) + tr(C N_k C N_l)]`` with C the inverse of the whole normal matrix
    and N_k group k's part of it (whitened). For a group that shares no parameter with the others this is
    ``r_k / 2``; groups that compete for the same parameters get a larger variance and correlated estimates.
    ``tr(C N_k C N_l)`` is computed in O(N) from the block-arrow form ``C = B + U C_gg U^T`` with
    ``B = blockdiag(0, D^-1)`` and ``U = [I; -G^T]``, ``G_v = N_gv D_v^-1``: all K groups at once, the sums over
    the views as matrix products of the groups' stacked per-view blocks (one (K ng, 6 nv) x (6 nv, K ng) product
    for the cross terms), not K² separate contractions.
    """
    K = len(blocks)
    n_rows = np.asarray(n_rows, dtype=float)
    Cgg, Dinv, G = cov.gg, cov.Dinv, cov.G
    ng = Cgg.shape[0]
    tr1 = np.array([cov.trace_with(b) for b in blocks])
    U = np.stack([b.gg for b in blocks])  # (K, ng, ng)
    info = np.zeros((K, K))
    if Dinv.shape[0] > 0:
        nv = Dinv.shape[0]
        GL = np.stack([b.gl for b in blocks])  # (K, nv, ng, 6)
        LL = np.stack([b.ll for b in blocks])  # (K, nv, 6, 6)
        Gt = np.swapaxes(G, 1, 2)  # (nv, 6, ng)
        G2 = np.swapaxes(G, 0, 1).reshape(ng, nv * 6)  # G as (ng, (v, a))
        GN = np.swapaxes(np.tensordot(GL, G, axes=([1, 3], [0, 2])), 1, 2)  # sum_v G_v N_k,vg
        LLGt = LL @ Gt  # (K, nv, 6, ng): N_k,vv G_v^T
        GLLG = G2 @ LLGt.reshape(K, nv * 6, ng)  # sum_v G_v N_k,vv G_v^T
        U = U - GN - np.swapaxes(GN, 1, 2) + GLLG
        NU = np.swapaxes(GL, 2, 3) - LLGt  # (N_k U)_v, (K, nv, 6, ng)
        A = Dinv @ LL  # (K, nv, 6, 6)
        info += A.reshape(K, -1) @ np.swapaxes(A, 2, 3).reshape(K, -1).T  # sum_v tr(D^-1 N_k,vv D^-1 N_m,vv)
        # 2 sum_v tr(C_gg (N_m U)_v^T D_v^-1 (N_k U)_v) = 2 sum_(v,a,i) ((N_k U)_v C_gg)_ai (D_v^-1 (N_m U)_v)_ai
        W = (NU.reshape(-1, ng) @ Cgg).reshape(K, -1)
        info += 2.0 * W @ (Dinv @ NU).reshape(K, -1).T
    CU = Cgg @ U
    info += np.einsum("kij,mji->km", CU, CU)
    info = 0.5 * (info + info.T) * 0.5
    info[np.diag_indices(K)] += 0.5 * (n_rows - 2.0 * tr1)
    return info


# ----------------------------------------------------------------------------------------------------------------
# errors of transforms and points
# ----------------------------------------------------------------------------------------------------------------
def tangent_error(T_est: ArrayLike, T_true: ArrayLike) -> Array:
    """Error of an estimate in the tangent convention of the covariances: ``xi`` with ``T_est = exp(xi) @ T_true``.

    Parameters
    ----------
    T_est, T_true : array_like, shape (..., 4, 4)

    Returns
    -------
    ndarray, shape (..., 6)
        ``(omega, v)``, rotation first (radians, metres).
    """
    T_est = np.asarray(T_est, dtype=float)
    T_true = np.asarray(T_true, dtype=float)
    return se3_log(T_est @ invert(T_true))


def point_covariance(cov6: ArrayLike, T_a_b: ArrayLike, p: ArrayLike, given_in: str = "b") -> tuple[Array, Array]:
    """Covariance of a transformed point caused by the uncertainty of the transform.

    Parameters
    ----------
    cov6 : array_like, shape (6, 6)
        Covariance of ``T_a_b`` in the left-perturbation tangent (``docs/conventions.md``).
    T_a_b : array_like, shape (4, 4)
    p : array_like, shape (3,)
        The point, metres, in frame b (``given_in="b"``) or frame a (``given_in="a"``).
    given_in : {"b", "a"}
        ``"b"``: the error of ``T_a_b @ p_b`` in frame a. ``"a"``: the error of ``inv(T_a_b) @ p_a`` in frame b.

    Returns
    -------
    cov : ndarray, shape (3, 3)
        m², in the frame of the mapped point.
    jacobian : ndarray, shape (3, 6)
        Of the mapped point with respect to the tangent perturbation.
    """
    cov6 = np.asarray(cov6, dtype=float)
    T = np.asarray(T_a_b, dtype=float)
    p = np.asarray(p, dtype=float).reshape(3)
    if given_in == "b":
        q = T[:3, :3] @ p + T[:3, 3]  # exp(xi) T p  ~  q + omega x q + v
        Jp = np.hstack([-skew(q), np.eye(3)])
    elif given_in == "a":
        # inv(exp(xi) T) p = inv(T) exp(-xi) p  ~  inv(T) (p - omega x p - v)
        Jp = -T[:3, :3].T @ np.hstack([-skew(p), np.eye(3)])
    else:
        raise InvalidInputError(f"given_in: expected 'a' or 'b', got {given_in!r}")
    return Jp @ cov6 @ Jp.T, Jp


def _sphere_rule(k: int, n: int = 96) -> tuple[Array, Array]:
    """Gauss-Legendre product rule on the positive orthant of the unit sphere S^(k-1), k in {2, 3}: points
    (P, k) and weights (P,) summing to 1."""
    x, w = np.polynomial.legendre.leggauss(n)
    phi = 0.25 * np.pi * (x + 1.0)  # [0, pi/2]
    wphi = 0.25 * np.pi * w
    if k == 2:
        pts = np.stack([np.cos(phi), np.sin(phi)], axis=-1)
        return pts, wphi / wphi.sum()
    c = 0.5 * (x + 1.0)  # cos(theta) in [0, 1]: uniform measure on the sphere
    wc = 0.5 * w
    C, PH = np.meshgrid(c, phi, indexing="ij")
    S = np.sqrt(1.0 - C * C)
    pts = np.stack([S * np.cos(PH), S * np.sin(PH), C], axis=-1).reshape(-1, 3)
    W = (wc[:, None] * wphi[None, :]).ravel()
    return pts, W / W.sum()


def quadratic_form_quantile(eigenvalues: ArrayLike, level: float = 0.95) -> float:
    """Radius ``r`` with ``P(|e| <= r) = level`` for a zero-mean Gaussian vector ``e`` with covariance eigenvalues.

    scipy has no distribution for ``|e|^2 = sum_i lambda_i z_i^2``. Writing ``z = rho * w`` (``rho^2`` chi-square
    with k dof, w uniform on the unit sphere, independent) gives ``P(|e|^2 <= x) = E_w[F_k(x / sum_i lambda_i
    w_i^2)]``, a smooth integral over the sphere, computed with a Gauss-Legendre product rule (exact to about
    1e-9 for any anisotropy) and inverted by a root search.

    Parameters
    ----------
    eigenvalues : array_like, shape (k,), k <= 3
        Eigenvalues of the covariance (non-negative).
    level : float
        Probability in (0, 1).

    Returns
    -------
    float
        The radius, in the square root of the eigenvalues' unit.
    """
    lam = np.clip(np.asarray(eigenvalues, dtype=float).ravel(), 0.0, None)
    if not 0.0 < level < 1.0:
        raise InvalidInputError(f"level: expected a probability in (0, 1), got {level}")
    if lam.size > 3:
        raise InvalidInputError(f"quadratic_form_quantile: supports up to 3 dimensions, got {lam.size}")
    if lam.size == 0 or lam.max() <= 0:
        return 0.0
    k = lam.size
    if k == 1 or np.allclose(lam, lam[0], rtol=1e-12):
        return float(np.sqrt(lam.max() * chi2_ppf(level, k)))
    scale = lam.max()
    pts, W = _sphere_rule(k)
    q = np.clip((pts**2) @ (lam / scale), 1e-300, None)

    def cdf(x: float) -> float:
        return float(W @ chi2_cdf(x / q, k))

    lo = float(chi2_ppf(level, k) * (lam.min() / scale))
    hi = float(chi2_ppf(level, k))  # the isotropic bounds bracket the root
    x = optimize.brentq(lambda x: cdf(x) - level, lo * (1 - 1e-9), hi * (1 + 1e-9), xtol=1e-14, rtol=1e-12)
    return float(np.sqrt(x * scale))


@dataclass(frozen=True)
class PositionError:
    """Predicted error of a point's position caused by the uncertainty of a calibrated transform.

    Attributes
    ----------
    point_m : ndarray, shape (3,)
        The point as given, metres, in ``given_frame``.
    given_frame, error_frame : str
        The frame the point was given in and the frame its mapped position (and error) is expressed in.
    cov_mm2 : ndarray, shape (3, 3)
        Covariance of the mapped position, mm², in ``error_frame`` axes.
    sigma_mm : ndarray, shape (3,)
        One-sigma error along each axis of ``error_frame``, millimetres.
    sigma_radial_mm : float
        RMS length of the error vector (``sqrt(trace(cov))``), millimetres.
    radius_mm : float
        Radius of the sphere that holds the true position with probability ``level``, millimetres (from the
        predictive distribution when noise scales were estimated, see :meth:`Uncertainty.region_threshold`).
    level : float
    """

    point_m: Array
    given_frame: str
    error_frame: str
    cov_mm2: Array
    sigma_mm: Array
    sigma_radial_mm: float
    radius_mm: float
    level: float

    def __str__(self) -> str:
        s = ", ".join(f"{v:.3f}" for v in self.sigma_mm)
        return (
            f"point {np.array2string(self.point_m, precision=4)} m in {self.given_frame}: position error in "
            f"{self.error_frame} 1-sigma ({s}) mm per axis, {self.sigma_radial_mm:.3f} mm RMS, "
            f"{self.radius_mm:.3f} mm at {100 * self.level:g}%"
        )


def _frames(setup: str) -> dict[str, tuple[str, str, str]]:
    """For each transform (``"X"``, ``"Y"``): its name, parent frame and child frame."""
    if setup == "eye_in_hand":
        return {"X": ("T_ee_cam", "ee", "cam"), "Y": ("T_base_target", "base", "target")}
    return {"X": ("T_base_cam", "base", "cam"), "Y": ("T_ee_target", "ee", "target")}


@dataclass(frozen=True)
class Uncertainty:
    """Covariance of the calibrated X and Y, and the errors it predicts.

    Attributes
    ----------
    setup : {"eye_in_hand", "eye_to_hand"}
    X, Y : ndarray, shape (4, 4)
        The estimates (``T_ee_cam`` / ``T_base_target`` or ``T_base_cam`` / ``T_ee_target``).
    cov : ndarray, shape (12, 12)
        Joint covariance of ``(xi_X, xi_Y)`` in the left-perturbation tangent, rotation first
        (``docs/conventions.md``): rad², rad·m, m². Every nuisance parameter (flange poses, and intrinsics unless
        they are listed below) is marginalised out.
    intrinsics_names : tuple of str
        Refined intrinsic parameters (empty when the camera was held fixed).
    cov_intrinsics : ndarray, shape (k, k)
        Their covariance (px² for fx, fy, cx, cy; unitless for distortion coefficients).
    sigma_px, sigma_robot_rotation_rad, sigma_robot_translation_m : float
        Noise scales the covariance was computed with (estimated or given); NaN when not part of the model.
    cov_shares : ndarray, shape (K, 12, 12)
        The part of ``cov`` each observation group accounts for (``C N_k C``; they add up to ``cov``).
    log_scale_cov : ndarray, shape (K, K)
        Covariance of the estimated log variance components ``log s_k²`` (zero rows for given scales). Confidence
        regions account for the estimation of the scales through it (:meth:`region_threshold`).
    model_error_factor : float
        Factor (>= 1) by which ``cov`` was scaled because the views disagree more than the noise model explains
        (:func:`jackknife_stability`); 1 when the noise model's covariance was kept.
    model_error_dof : float
        Degrees of freedom of that factor's estimate (the regions then widen as for a variance estimated with
        them); infinite when no factor was applied.
    systematic : dict or None
        The correlated robot pose error whose effect ``cov`` includes (:meth:`with_systematic`,
        ``SystematicRobotError.to_dict``); None when it is not included.
    cov_systematic : ndarray, shape (12, 12)
        The part of ``cov`` that correlated robot error accounts for (zeros without one).
    cov_jackknife_excess : ndarray, shape (12, 12)
        What a jackknife over the views is expected to show beyond ``cov`` (``SystematicRobotError.jackknife_excess``,
        zeros when not computed): negative for the part of a correlated robot error the views share (it moves all
        leave-one-view-out refits alike), positive for the leverage of single views (a linear estimate's
        delete-one jackknife over-states its variance by about ``1 / (1 - h)``).
    """

    setup: str
    X: Array
    Y: Array
    cov: Array
    intrinsics_names: tuple[str, ...] = ()
    cov_intrinsics: Array = field(default_factory=lambda: np.zeros((0, 0)))
    sigma_px: float = float("nan")
    sigma_robot_rotation_rad: float = float("nan")
    sigma_robot_translation_m: float = float("nan")
    cov_shares: Array = field(default_factory=lambda: np.zeros((0, 12, 12)))
    log_scale_cov: Array = field(default_factory=lambda: np.zeros((0, 0)))
    model_error_factor: float = 1.0
    model_error_dof: float = float("inf")
    systematic: dict | None = None
    cov_systematic: Array = field(default_factory=lambda: np.zeros((12, 12)))
    cov_jackknife_excess: Array = field(default_factory=lambda: np.zeros((12, 12)))
    _cache: dict = field(default_factory=dict, repr=False, compare=False)

    def __post_init__(self) -> None:
        for name in ("X", "Y", "cov", "cov_intrinsics", "cov_shares", "log_scale_cov", "cov_systematic",
                     "cov_jackknife_excess"):
            a = np.array(getattr(self, name), dtype=float)
            a.setflags(write=False)
            object.__setattr__(self, name, a)
        K = self.cov_shares.shape[0]
        if self.log_scale_cov.shape != (K, K):
            raise InvalidInputError(
                f"log_scale_cov: expected shape ({K}, {K}) for {K} groups, got {self.log_scale_cov.shape}"
            )

    # blocks ------------------------------------------------------------------------------------------------------
    @property
    def cov_X(self) -> Array:
        """6x6 covariance of X (left tangent, rotation first)."""
        return self.cov[:6, :6]

    @property
    def cov_Y(self) -> Array:
        """6x6 covariance of Y (left tangent, rotation first)."""
        return self.cov[6:, 6:]

    @property
    def cov_XY(self) -> Array:
        """6x6 cross-covariance of X (rows) and Y (columns)."""
        return self.cov[:6, 6:]

    def _block(self, which: str) -> tuple[Array, Array]:
        if which == "X":
            return self.cov_X, self.X
        if which == "Y":
            return self.cov_Y, self.Y
        raise InvalidInputError(f"which: expected 'X' or 'Y', got {which!r}")

    # text -------------------------------------------------------------------------------------------------------
    def __str__(self) -> str:
        """A few lines: what the size rests on, then X's and Y's one-sigma errors per axis (deg, mm) in their parent
        frames, and the noise scales; ``to_dict`` and the arrays hold the rest."""
        fr = _frames(self.setup)
        lines = [f"Uncertainty of {fr['X'][0]} and {fr['Y'][0]} ({self.setup}; source: {self.source}"
                 + (f", model error factor {self.model_error_factor:.3g}" if self.inflated else "") + ")"]
        for which in ("X", "Y"):
            name, parent, _ = fr[which]
            r = " ".join(f"{v:.3g}" for v in self.sigma_rotation_deg(which))
            t = " ".join(f"{v:.3g}" for v in self.sigma_translation_mm(which))
            lines.append(f"  {name:<14} 1-sigma per axis of {parent}: rotation {r} deg, translation {t} mm")
        noise = []
        if np.isfinite(self.sigma_px):
            noise.append(f"corners {self.sigma_px:.3g} px")
        robot = [f"{v:.3g} {unit}" for v, unit in ((np.rad2deg(self.sigma_robot_rotation_rad), "deg"),
                                                    (1e3 * self.sigma_robot_translation_m, "mm")) if np.isfinite(v)]
        if robot:
            noise.append(f"robot {' / '.join(robot)} per axis")
        if noise:
            lines.append("  noise scales: " + ", ".join(noise)
                         + (" (estimated from the data)" if self.noise_estimated else " (given)"))
        if self.intrinsics_names:
            lines.append(f"  intrinsics refined with it: {', '.join(self.intrinsics_names)}")
        return "\n".join(lines)

    def __repr__(self) -> str:
        """One line: the transforms' one-sigma norms and the source (not the arrays)."""
        fr = _frames(self.setup)
        parts = [f"{fr[w][0]}: {float(np.linalg.norm(self.sigma_rotation_deg(w))):.3g} deg, "
                 f"{float(np.linalg.norm(self.sigma_translation_mm(w))):.3g} mm" for w in ("X", "Y")]
        return f"Uncertainty({self.setup}, {'; '.join(parts)} (norm of the per-axis sigmas), source={self.source!r})"

    @property
    def noise_estimated(self) -> bool:
        """Whether any noise scale the covariance depends on was estimated from the data."""
        return bool(self.log_scale_cov.size and np.any(np.diag(self.log_scale_cov) > 0))

    @property
    def inflated(self) -> bool:
        """Whether ``cov`` is the noise model's covariance scaled up for model error (:func:`jackknife_stability`)."""
        return self.model_error_factor > 1.0

    @property
    def source(self) -> str:
        """What the reported covariance's size rests on: ``"noise model"`` or ``"jackknife over views"``, with
        ``" + correlated robot error"`` when :meth:`with_systematic` added one."""
        base = "jackknife over views" if self.inflated else "noise model"
        return base + (" + correlated robot error" if self.systematic is not None else "")

    def with_systematic(self, error: Any) -> Uncertainty:
        """This uncertainty with the effect of a correlated robot pose error added
        (:func:`handeyecal.refine.systematic.systematic_robot_error`): its covariance joins ``cov`` as more
        shares whose scales were estimated (``log_scale_cov``), so the regions account for their estimation."""
        if self.inflated:
            raise InvalidInputError("with_systematic: add the correlated robot error before the jackknife's factor")
        excess = self.cov_jackknife_excess + getattr(error, "jackknife_excess", np.zeros((12, 12)))
        if not getattr(error, "present", False):  # nothing to add, but the jackknife's leverage stays known
            return replace(self, cov_jackknife_excess=excess, _cache={})
        shares, log_cov = self.cov_shares, self.log_scale_cov
        if shares.shape[0] == 0:  # no noise shares: the noise model's covariance as one share of given scale
            shares, log_cov = self.cov[None], np.zeros((1, 1))
        k, m = log_cov.shape[0], error.log_scale_cov.shape[0]
        lc = np.zeros((k + m, k + m))
        lc[:k, :k] = log_cov
        lc[k:, k:] = error.log_scale_cov
        return replace(self, cov=self.cov + error.cov, cov_shares=np.concatenate([shares, error.shares]),
                       log_scale_cov=lc, systematic=error.to_dict(), cov_systematic=self.cov_systematic + error.cov,
                       cov_jackknife_excess=excess, _cache={})

    def with_scaled_functional(self, row: ArrayLike, factor: float) -> Uncertainty:
        """This uncertainty with the variance of one linear function ``row . (xi_X, xi_Y)`` scaled by ``factor``
        (> 0), and what correlates with it moved along: ``C' = M C M^T``, ``M = I + (sqrt(factor) - 1) C r r^T /
        (r^T C r)``, so ``r^T C' r = factor r^T C r`` and every function uncorrelated with ``r`` keeps its variance.
        The shares get the same ``M`` (they still add up to ``cov``). Used for motion about one axis, whose
        linearised information along the axis counts the noise in the measured tilt as tilt
        (``handeyecal.lowdof``)."""
        r = np.asarray(row, dtype=float).reshape(12)
        if not (np.isfinite(factor) and factor > 0):
            raise InvalidInputError(f"factor: expected a positive number, got {factor!r}")
        Cr = self.cov @ r
        v = float(r @ Cr)
        if v <= 0:
            return self
        M = np.eye(12) + (np.sqrt(factor) - 1.0) * np.outer(Cr, r) / v
        return replace(self, cov=M @ self.cov @ M.T, cov_shares=M @ self.cov_shares @ M.T,
                       cov_systematic=M @ self.cov_systematic @ M.T,
                       cov_jackknife_excess=M @ self.cov_jackknife_excess @ M.T, _cache={})

    def with_model_error(self, factor: float, dof: float) -> Uncertainty:
        """This uncertainty with every covariance scaled by ``factor`` (>= 1), estimated with ``dof`` degrees of
        freedom (see :func:`jackknife_stability`)."""
        if not (np.isfinite(factor) and factor >= 1.0 and dof > 0):
            raise InvalidInputError(f"model error factor: expected >= 1 with dof > 0, got {factor!r}, {dof!r}")
        f = float(factor) / self.model_error_factor if self.inflated else float(factor)
        return replace(self, cov=self.cov * f, cov_intrinsics=self.cov_intrinsics * f,
                       cov_shares=self.cov_shares * f, cov_systematic=self.cov_systematic * f,
                       cov_jackknife_excess=self.cov_jackknife_excess * f, model_error_factor=float(factor),
                       model_error_dof=float(dof), _cache={})

    @property
    def cov_jackknife_expected(self) -> Array:
        """(12, 12): the covariance a jackknife over the views is expected to show under this model,
        ``cov + cov_jackknife_excess`` (``cov`` itself where the excess is not known or would not leave it positive
        definite; :attr:`jackknife_yardstick` says which)."""
        return self._jackknife_expected()[0]

    @property
    def jackknife_yardstick(self) -> str:
        """What :attr:`cov_jackknife_expected` is: ``"expected"`` (``cov + cov_jackknife_excess``),
        ``"reported"`` (no excess known: the reported covariance) or ``"reported (expected not positive
        definite)"``."""
        return self._jackknife_expected()[1]

    def _jackknife_expected(self) -> tuple[Array, str]:
        if not np.any(self.cov_jackknife_excess):
            return self.cov, "reported"
        C = self.cov + self.cov_jackknife_excess
        try:
            np.linalg.cholesky(C[:6, :6])
        except np.linalg.LinAlgError:
            return self.cov, "reported (expected not positive definite)"
        return C, "expected"

    @property
    def _mixed(self) -> bool:
        """The error's distribution is a scale mixture (estimated noise scales or an estimated model error)."""
        return self.noise_estimated or self.inflated

    def _predictive(self, which: str) -> Array:
        """Draws (S, 6) of the error of X or Y from its predictive distribution, whitened by the reported
        covariance (``y`` with ``e = C^1/2 y``), cached.

        The reported covariance ``C`` is the sum of the shares ``T_k = (C N_k C)`` of the observation groups. Their
        noise scales were estimated: the true information of group k is its reported one times
        ``u_k = s_hat_k² / s_k²``, with ``log u`` ~ N(-diag(V)/2, V), V the inverse Fisher information of the log
        variance components (``log_scale_cov``). So the error is Gaussian with covariance
        ``C^1/2 (sum_k u_k W_k)^-1 C^1/2``, ``W_k = C^-1/2 T_k C^-1/2`` (which sum to I), mixed over u.
        Draws use a fixed seed, so reported regions are reproducible (quantiles to about 1%).
        """
        key = ("draws", which)
        if key in self._cache:
            return self._cache[key]
        sl = slice(0, 6) if which == "X" else slice(6, 12)
        C = self.cov[sl, sl]
        rng = np.random.default_rng(20240601)
        n_draws = 20000
        z = rng.standard_normal((n_draws, 6))
        if self.inflated:  # the size of the covariance was estimated from the folds: a t-like mixture over it
            dof = self.model_error_dof
            y = z * np.sqrt(dof / rng.chisquare(dof, size=(n_draws, 1)))
        elif not self.noise_estimated:
            y = z
        else:
            w, V = np.linalg.eigh(C)
            Chi = (V / np.sqrt(np.clip(w, 1e-300, None))) @ V.T
            W = Chi @ self.cov_shares[:, sl, sl] @ Chi
            Vt = np.nan_to_num(0.5 * (self.log_scale_cov + self.log_scale_cov.T), nan=0.0, posinf=1e6, neginf=-1e6)
            # a scale at its floor or on a ridge of the likelihood has a near-singular information: cap the spread
            # of its log variance at sd 2 (a factor e^2 either way) so the draws stay meaningful
            D = np.minimum(1.0, 2.0 / np.sqrt(np.clip(np.diag(Vt), 1e-300, None)))
            Vt = D[:, None] * Vt * D[None, :]
            ev, EV = np.linalg.eigh(Vt)
            root = EV * np.sqrt(np.clip(ev, 0.0, None))
            log_u = rng.standard_normal((n_draws, Vt.shape[0])) @ root.T - 0.5 * np.diag(Vt)
            u = np.exp(np.clip(log_u, -30.0, 30.0))
            A = np.einsum("sk,kij->sij", u, W) + 1e-12 * np.eye(6)
            L = np.linalg.cholesky(A)
            y = np.linalg.solve(np.swapaxes(L, 1, 2), z[:, :, None])[:, :, 0]  # y ~ N(0, A^-1)
        self._cache[key] = y
        return y

    def _whiten_root(self, which: str) -> Array:
        sl = slice(0, 6) if which == "X" else slice(6, 12)
        w, V = np.linalg.eigh(self.cov[sl, sl])
        return (V * np.sqrt(np.clip(w, 0.0, None))) @ V.T

    def region_threshold(self, level: float = 0.95, which: str = "X") -> float:
        """Bound on the squared Mahalanobis distance (under the reported covariance) of the true X or Y, at
        probability ``level``.

        With given noise scales the distance is chi-square with 6 dof. With scales estimated from the data, the
        covariance is an estimate too, and the bound is the quantile of the predictive distribution (see
        :meth:`_predictive`), larger by an amount that shrinks as the redundancy of the estimates grows.
        """
        self._block(which)
        if not self._mixed:
            return float(chi2_ppf(level, 6))
        y = self._predictive(which)
        return float(np.quantile(np.sum(y * y, axis=1), level))

    def interval_factor(self, level: float = 0.95, which: str = "X") -> Array:
        """Multiples (6,) of each tangent component's one-sigma value that give two-sided intervals of probability
        ``level`` (1.96 at 95% with given noise scales; a little more with estimated ones)."""
        self._block(which)
        if not self._mixed:
            return np.full(6, float(norm_ppf(0.5 + 0.5 * level)))
        e = self._predictive(which) @ self._whiten_root(which)
        sl = slice(0, 6) if which == "X" else slice(6, 12)
        return np.quantile(np.abs(e) / np.sqrt(np.diag(self.cov[sl, sl])), level, axis=0)

    def contains(self, X_true: ArrayLike, level: float = 0.95) -> bool:
        """Whether a reference X lies inside the reported ``level`` confidence region of X (6-dof ellipsoid)."""
        return self.mahalanobis2(X_true) <= self.region_threshold(level, "X")

    # per-axis figures --------------------------------------------------------------------------------------------
    def sigma_rotation_deg(self, which: str = "X") -> Array:
        """One-sigma rotation error about each axis of the parent frame, degrees, shape (3,)."""
        cov, _ = self._block(which)
        return np.rad2deg(np.sqrt(np.diag(cov)[:3]))

    def sigma_translation_mm(self, which: str = "X") -> Array:
        """One-sigma error of the child frame's origin along each axis of the parent frame, millimetres, (3,).

        This is the error of the translation part ``t_a_b`` (not of the tangent component ``v``, which for a
        left perturbation also contains the lever arm of the rotation error).
        """
        cov, T = self._block(which)
        c, _ = point_covariance(cov, T, np.zeros(3), "b")
        return 1e3 * np.sqrt(np.diag(c))

    @property
    def sigma_X_rotation_deg(self) -> Array:
        """``sigma_rotation_deg("X")``."""
        return self.sigma_rotation_deg("X")

    @property
    def sigma_X_translation_mm(self) -> Array:
        """``sigma_translation_mm("X")``."""
        return self.sigma_translation_mm("X")

    @property
    def sigma_Y_rotation_deg(self) -> Array:
        """``sigma_rotation_deg("Y")``."""
        return self.sigma_rotation_deg("Y")

    @property
    def sigma_Y_translation_mm(self) -> Array:
        """``sigma_translation_mm("Y")``."""
        return self.sigma_translation_mm("Y")

    # predictions ---------------------------------------------------------------------------------------------------
    def position_error(self, point_m: ArrayLike, frame: str = "cam", level: float = 0.95) -> PositionError:
        """Predicted position error of a point mapped through X (or Y).

        Parameters
        ----------
        point_m : array_like, shape (3,)
            The point in metres, for example a tool tip in the flange frame or an object seen by the camera.
        frame : str
            The frame ``point_m`` is given in: X's child or parent frame (``"cam"`` or ``"ee"`` for eye-in-hand,
            ``"cam"`` or ``"base"`` for eye-to-hand), or Y's (``"target"`` or ``"base"`` / ``"ee"``). The error is
            that of the point's position in the other frame of the same transform (``"cam"`` -> ``"ee"``: where a
            point seen by an eye-in-hand camera is in the flange frame). ``"cam"`` and ``"target"`` select X and Y
            respectively; a parent frame shared by both (``"base"`` eye-in-hand, ``"ee"`` eye-to-hand) is Y's.
        level : float
            Probability of the reported radius.

        Returns
        -------
        PositionError
        """
        fr = _frames(self.setup)
        choice = None
        for which in ("X", "Y"):
            _, parent, child = fr[which]
            if frame == child:
                choice = (which, "b", child, parent)
        if choice is None:
            for which in ("X", "Y"):  # parent frames: Y's wins where both share it
                _, parent, child = fr[which]
                if frame == parent:
                    choice = (which, "a", parent, child)
        if choice is None:
            names = sorted({f for v in fr.values() for f in v[1:]})
            raise InvalidInputError(f"frame: expected one of {', '.join(names)} for {self.setup}, got {frame!r}")
        which, given_in, given, other = choice
        cov6, T = self._block(which)
        p = np.asarray(point_m, dtype=float)
        if p.shape != (3,) or not np.isfinite(p).all():
            raise InvalidInputError(f"point_m: expected a finite (3,) point in metres, got shape {p.shape}")
        c, Jp = point_covariance(cov6, T, p, given_in)
        c_mm = 1e6 * c
        if self._mixed:  # quantile of the predictive error's length
            e_mm = 1e3 * (self._predictive(which) @ self._whiten_root(which)) @ Jp.T
            radius = float(np.quantile(np.linalg.norm(e_mm, axis=1), level))
        else:
            radius = quadratic_form_quantile(np.linalg.eigvalsh(c_mm), level)
        return PositionError(
            point_m=p,
            given_frame=given,
            error_frame=other,
            cov_mm2=c_mm,
            sigma_mm=np.sqrt(np.diag(c_mm)),
            sigma_radial_mm=float(np.sqrt(np.trace(c_mm))),
            radius_mm=radius,
            level=level,
        )

    def mahalanobis2(self, X_true: ArrayLike, Y_true: ArrayLike | None = None) -> float:
        """Squared Mahalanobis distance of the estimate from a reference X (and Y): chi-square with 6 (12) dof
        when the covariance is right and the reference is the truth."""
        X_true = as_transforms(X_true, "X_true", single=True)
        e = tangent_error(self.X, X_true)
        if Y_true is None:
            return float(e @ np.linalg.solve(self.cov_X, e))
        Y_true = as_transforms(Y_true, "Y_true", single=True)
        e = np.concatenate([e, tangent_error(self.Y, Y_true)])
        return float(e @ np.linalg.solve(self.cov, e))

    def to_dict(self) -> dict:
        """JSON-ready summary: per-axis sigmas (deg, mm) of X and Y and the full covariance."""
        fr = _frames(self.setup)
        out: dict = {"setup": self.setup, "tangent": "left perturbation exp(xi) @ T, xi = (omega [rad], v [m])"}
        for which in ("X", "Y"):
            out[fr[which][0]] = {
                "sigma_rotation_deg": self.sigma_rotation_deg(which).tolist(),
                "sigma_translation_mm": self.sigma_translation_mm(which).tolist(),
            }
            if self.systematic is not None:  # what the views' own noise leaves, without the shared robot error
                own = replace(self, cov=self.cov - self.cov_systematic, _cache={})
                out[fr[which][0]]["without_correlated_robot_error"] = {
                    "sigma_rotation_deg": own.sigma_rotation_deg(which).tolist(),
                    "sigma_translation_mm": own.sigma_translation_mm(which).tolist(),
                }
        out["cov"] = self.cov.tolist()
        out["source"] = self.source
        out["model_error_factor"] = self.model_error_factor
        out["model_error_dof"] = self.model_error_dof if np.isfinite(self.model_error_dof) else None
        out["systematic_robot_error"] = self.systematic
        out["region95_mahalanobis2"] = {fr[w][0]: self.region_threshold(0.95, w) for w in ("X", "Y")}
        out["noise"] = {
            "sigma_px": self.sigma_px,
            "sigma_robot_rotation_deg": float(np.rad2deg(self.sigma_robot_rotation_rad)),
            "sigma_robot_translation_mm": 1e3 * self.sigma_robot_translation_m,
        }
        if self.intrinsics_names:
            out["intrinsics"] = {
                n: float(np.sqrt(self.cov_intrinsics[i, i])) for i, n in enumerate(self.intrinsics_names)
            }
        return out


# ----------------------------------------------------------------------------------------------------------------
# model error: the spread over subsets of views
# ----------------------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Stability:
    """How much the result depends on single views, from the leave-one-view-out refits (jackknife).

    Attributes
    ----------
    n_folds : int
        Folds that entered (views used by the result whose fold could be fitted).
    cov_jackknife : ndarray, shape (12, 12)
        Jackknife covariance of ``(xi_X, xi_Y)`` (left tangent, rad², rad·m, m²):
        ``(N - 1) / n sum_k (e_k - e_mean)(e_k - e_mean)^T`` over the n folds, ``e_k`` the tangent of fold k's
        estimate relative to the full one, N the views (``n_views`` of :func:`jackknife_stability`; n by default).
    ratio_translation, ratio_rotation : float
        Jackknife sigma over the sigma the model expects a jackknife to show
        (:attr:`Uncertainty.cov_jackknife_expected`): ``sqrt(tr)`` of the 3x3 covariances of X's origin
        (translation) and of its rotation. About 1 when the model holds.
    spread : float
        ``tr(C_expected^-1 C_jack) / 6`` over X's six components: the jackknife's variance in units of what the model
        expects of it (about 1 when the model holds; unbiased for an estimator linear in the views).
    factor : float
        Variance factor applied to the noise model's covariance, ``max(1, spread)``.
    dof : float
        Degrees of freedom of that factor, ``6 (n - 1)``.
    move_translation_mm, move_rotation_deg : ndarray, shape (n_folds,)
        How far X's origin (mm) and rotation (deg) move when each view is left out.
    move_sigma : ndarray, shape (n_folds,)
        The larger of the two moves in units of the reported sigma (``sqrt(tr)`` of the reported covariance's
        translation or rotation block).
    views : ndarray of int, shape (n_folds,)
        The view each fold left out.
    share : ndarray, shape (n_folds,)
        Each fold's part of the jackknife spread (whitened by the expected covariance of X; sums to 1): a
        result that rests on one view has one share near 1.
    reported_translation, reported_rotation : float
        Jackknife sigma over the reported (model) sigma of X. Below ``ratio_*`` when the model includes a
        correlated robot error, whose shared part no jackknife over views can see.
    yardstick : str
        What ``ratio_*``, ``spread`` and ``factor`` were judged against (:attr:`Uncertainty.jackknife_yardstick`).
    """

    n_folds: int
    cov_jackknife: Array
    ratio_translation: float
    ratio_rotation: float
    spread: float
    factor: float
    dof: float
    move_translation_mm: Array
    move_rotation_deg: Array
    move_sigma: Array
    views: NDArray[np.intp]
    share: Array
    reported_translation: float = float("nan")
    reported_rotation: float = float("nan")
    yardstick: str = "reported"

    @property
    def worst(self) -> int:
        """Position (into ``views``) of the fold that moves X most, in sigmas."""
        return int(np.argmax(self.move_sigma))

    def to_dict(self) -> dict:
        """JSON-ready summary (the largest move with its view, the ratios, the factor)."""
        w = self.worst
        return {
            "n_folds": self.n_folds,
            "jackknife_over_model_sigma": {"translation": self.ratio_translation, "rotation": self.ratio_rotation},
            "jackknife_over_reported_sigma": {"translation": self.reported_translation,
                                              "rotation": self.reported_rotation},
            "yardstick": self.yardstick,
            "spread_over_model": self.spread,
            "variance_factor": self.factor,
            "factor_dof": self.dof,
            "largest_move": {"view": int(self.views[w]), "translation_mm": float(self.move_translation_mm[w]),
                             "rotation_deg": float(self.move_rotation_deg[w]), "sigma": float(self.move_sigma[w])},
            "largest_share": {"view": int(self.views[int(np.argmax(self.share))]), "share": float(self.share.max())},
            "move_sigma": self.move_sigma.tolist(),
            "views": self.views.tolist(),
        }


def _origin_and_rotation(e: Array, X: Array) -> tuple[Array, Array]:
    """Translation of X's origin (m) and rotation (rad) of left-tangent errors ``e`` (k, 6) of X, to first order."""
    w, v = e[:, :3], e[:, 3:]
    return v + np.cross(w, X[:3, 3]), w


def jackknife_stability(unc: Uncertainty, X_folds: ArrayLike, Y_folds: ArrayLike,
                        views: ArrayLike | None = None, n_views: int | None = None) -> tuple[Uncertainty, Stability]:
    """The uncertainty with model error included, and the stability figures, from leave-one-view-out refits.

    The noise model's covariance assumes that every view's errors are independent and as large as the estimated
    noise scales say. On real data (arm kinematics, intrinsics, board flatness) the views disagree more than
    that, and the result then moves more than its covariance allows when a view is left out. The jackknife over
    views (Efron & Stein; Shao & Wu 1989) measures that spread without the noise model: it is consistent for
    the variance of a smooth estimator whether or not the model holds. With 8-20 folds its 6x6 estimate is too
    noisy to use as it is (its largest eigenvalues are biased up several times), so one factor is taken from it:
    the model's covariance is scaled by ``k = max(1, tr(C_e^-1 C_jack) / 6)`` over X's six components. ``k``
    is continuous in the data (no switch between the two), 1 when the model explains the spread, and its
    estimate has about ``6 (n - 1)`` degrees of freedom, which the reported regions account for.

    ``C_e`` is what the model expects the jackknife to show (:attr:`Uncertainty.cov_jackknife_expected`): the
    reported covariance, except that of a correlated robot error only the part that differs between the views
    counts. Judged against the whole covariance, the shared part (which moves every fold alike) would hide a
    view-to-view spread the noise model lacks; judged against the noise model alone, the part of the correlated
    error each view carries would read as model error.

    Parameters
    ----------
    unc : Uncertainty
        The noise model's uncertainty of the full result.
    X_folds, Y_folds : array_like, shape (n, 4, 4)
        The estimates of the folds (each without one of the result's views), metres; rows with NaN are skipped.
    views : array_like of int, shape (n,), optional
        The view each fold left out (default ``0..n-1``).
    n_views : int, optional
        The number of views N the result used, when the folds are an evenly spread subset of them (the validation's
        ``max_folds``): the jackknife ``(N - 1)/N sum_i`` over all N folds is then estimated from the n as
        ``(N - 1)/n sum_i`` (each fold's move is about 1/N, the sum over all N is N times their mean). Default n.

    Returns
    -------
    Uncertainty
        ``unc`` scaled by ``k`` (unchanged when ``k = 1``).
    Stability

    Raises
    ------
    InvalidInputError
        Fewer than 3 usable folds, or shapes that do not match.
    """
    Xf = np.asarray(X_folds, dtype=np.float64)
    Yf = np.asarray(Y_folds, dtype=np.float64)
    if Xf.ndim != 3 or Xf.shape[1:] != (4, 4) or Yf.shape != Xf.shape:
        raise InvalidInputError(f"X_folds, Y_folds: expected (n, 4, 4) each, got {Xf.shape} and {Yf.shape}")
    idx = np.arange(Xf.shape[0]) if views is None else np.asarray(views, dtype=np.intp)
    ok = np.isfinite(Xf).all(axis=(1, 2)) & np.isfinite(Yf).all(axis=(1, 2))
    Xf, Yf, idx = Xf[ok], Yf[ok], idx[ok]
    n = Xf.shape[0]
    if n < 3:
        raise InvalidInputError(f"jackknife: need at least 3 fitted folds, got {n}")
    e = np.concatenate([tangent_error(Xf, unc.X), tangent_error(Yf, unc.Y)], axis=1)
    d = e - e.mean(axis=0)
    N = n if n_views is None else max(int(n_views), n)
    C_jack = (N - 1) / n * (d.T @ d)
    C, yardstick = unc._jackknife_expected()
    t_model, _ = point_covariance(C[:6, :6], unc.X, np.zeros(3), "b")
    t_rep, _ = point_covariance(unc.cov[:6, :6], unc.X, np.zeros(3), "b")
    t_jack, _ = point_covariance(C_jack[:6, :6], unc.X, np.zeros(3), "b")
    ratio_t = float(np.sqrt(np.trace(t_jack) / np.trace(t_model)))
    ratio_r = float(np.sqrt(np.trace(C_jack[:3, :3]) / np.trace(C[:3, :3])))
    rep_t = float(np.sqrt(np.trace(t_jack) / np.trace(t_rep)))
    rep_r = float(np.sqrt(np.trace(C_jack[:3, :3]) / np.trace(unc.cov[:3, :3])))
    Ci = np.linalg.inv(C[:6, :6])
    spread = float(np.trace(Ci @ C_jack[:6, :6])) / 6.0
    k = max(1.0, spread)
    dof = 6.0 * (n - 1)
    out = unc.with_model_error(k, dof) if k > 1.0 else unc
    dt, dr = _origin_and_rotation(e[:, :6], unc.X)
    mv_t, mv_r = 1e3 * np.linalg.norm(dt, axis=1), np.rad2deg(np.linalg.norm(dr, axis=1))
    s_t = 1e3 * np.sqrt(np.trace(t_rep) * k)  # the moves in units of the reported sigma
    s_r = np.rad2deg(np.sqrt(np.trace(unc.cov[:3, :3]) * k))
    q = np.einsum("ki,ij,kj->k", d[:, :6], Ci, d[:, :6])
    share = q / q.sum() if q.sum() > 0 else np.full(n, 1.0 / n)
    stab = Stability(n, C_jack, ratio_t, ratio_r, spread, k, dof, mv_t, mv_r, np.maximum(mv_t / s_t, mv_r / s_r),
                     idx, share, rep_t, rep_r, yardstick)
    return out, stab
