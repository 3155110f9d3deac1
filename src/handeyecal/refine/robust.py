"""Robustness for the refinements: robust losses, per-view consistency tests and RANSAC over views.

Three layers, from fine to coarse:

1. a robust loss (Huber or Cauchy) on individual residuals (corner pixels, robot prior components), in units of
   their standard deviation, so that a few bad corners cannot pull the estimate;
2. a per-view test: each view's robot pose is compared with what its image implies (Baarda-style: the
   discrepancy of the two camera poses under their combined covariance, including the uncertainty of X and Y,
   chi-square with 6 degrees of freedom for a consistent view); a view above the ``1 - alpha`` quantile is
   excluded, and reported with the evidence (the statistic, its p-value, the flange correction the image asks
   for). Views that fail are tested again after each re-fit and come back if they fit;
3. RANSAC over views (:func:`ransac_views`) for heavy contamination: minimal sets of 3 views solved by a closed
   form (``handeyecal.formulation.calibrate_closed_form``), scored by the least median of the per-view residuals,
   so that up to half the views may be wrong without moving the start point of the refinement.

This module is part of the math core and never imports OpenCV. Conventions: ``docs/conventions.md``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray
from scipy import sparse

from .._stats import chi2_ppf
from .._stats import chi2_sf as _chi2_sf
from ..errors import DegenerateDataError, InvalidInputError
from ..se3 import as_transforms

Array = NDArray[np.float64]

__all__ = [
    "LOSSES",
    "RansacResult",
    "RobustLoss",
    "StudentBlocks",
    "ViewDiagnostics",
    "ransac_views",
]

LOSSES = ("huber", "cauchy")


# ----------------------------------------------------------------------------------------------------------------
# robust losses
# ----------------------------------------------------------------------------------------------------------------
#: Width (sigmas) of the taper of the noise-scale trim: residuals count fully below ``scale_trim``, not at all
#: beyond ``scale_trim + TRIM_TAPER``, a raised cosine between.
TRIM_TAPER = 1.0


def _taper(a: Array | float, trim: float) -> Array:
    """Raised-cosine taper of the trim at absolute whitened residuals ``a``: 1 below ``trim``, 0 beyond
    ``trim + TRIM_TAPER``.

    A hard cut made the noise-scale estimate jump whenever a residual near the cut crossed it (about 10 in a
    sum of 1000 at 3 sigma); Fisher scoring of the scales amplified the jumps along the ridge where two groups
    explain the same residuals (pose level eye-to-hand: robot rotation against camera roll) into a cycle that
    never converged.
    """
    u = np.clip((np.asarray(a, dtype=float) - trim) / TRIM_TAPER, 0.0, 1.0)
    return 0.5 * (1.0 + np.cos(np.pi * u))


@lru_cache(maxsize=1)
def _legendre(n: int = 32) -> tuple[Array, Array]:
    """Gauss-Legendre nodes and weights on [0, 1]."""
    x, w = np.polynomial.legendre.leggauss(n)
    return 0.5 * (x + 1.0), 0.5 * w


def _gaussian_consistency(name: str | None, c: float, trim: float, s: float) -> float:
    """``E[w(z) z² t(|z|)] / s²`` for ``z ~ N(0, s²)``, w the loss's IRLS weight (1 for None), t the trim's
    taper (:func:`_taper`).

    The factor by which the trimmed, weighted sum of squares of Gaussian residuals falls short of their plain sum
    of squares, which keeps variance estimates unbiased. ``s`` is the residuals' standard deviation in units of
    the noise scale (``sqrt(redundancy / rows)`` of the group: residuals are smaller than the noise itself).

    The integrand is smooth between the loss threshold, the trim and the taper's end (and negligible beyond 12
    s), so a 32-point Gauss-Legendre rule on each piece is exact to round-off; written out because
    ``scipy.integrate.quad`` costs about a millisecond per call (a Python callback per point), and the solver
    needs the factor for every robust group in every iteration at a new s.
    """
    end = min(trim + TRIM_TAPER, 12.0 * s)
    edges = np.unique(np.clip([0.0, c, trim, trim + TRIM_TAPER, end], 0.0, end))
    x, wq = _legendre()
    lo, width = edges[:-1, None], np.diff(edges)[:, None]
    r = (lo + width * x).ravel()
    q = (width * wq).ravel()
    z = r * r
    if name is None:
        w = np.ones_like(r)
    elif name == "huber":
        w = np.where(r <= c, 1.0, c / np.maximum(r, 1e-300))
    else:
        w = 1.0 / (1.0 + z / (c * c))
    val = float(q @ (w * z * _taper(r, trim) * np.exp(-0.5 * z / (s * s))))
    return float(2.0 * val / (np.sqrt(2.0 * np.pi) * s) / (s * s))


@dataclass(frozen=True)
class RobustLoss:
    """A robust loss on residuals already divided by their standard deviation.

    Parameters
    ----------
    name : {"huber", "cauchy"}
    threshold : float
        Where the loss leaves the quadratic, in standard deviations (Huber: quadratic inside, linear outside;
        Cauchy: ``c^2 log(1 + r^2 / c^2)``). The default 2.5 costs under 1% of efficiency on Gaussian data.
    scale_trim : float
        Residuals beyond this many standard deviations are left out of the noise-scale estimates.
    """

    name: str = "huber"
    threshold: float = 2.5
    scale_trim: float = 3.0

    def __post_init__(self) -> None:
        if self.name not in LOSSES:
            raise InvalidInputError(f"robust_loss: expected one of {', '.join(LOSSES)} or None, got {self.name!r}")
        if not (np.isfinite(self.threshold) and self.threshold > 0):
            raise InvalidInputError(f"robust threshold: expected a positive number of sigmas, got {self.threshold}")
        if not self.scale_trim > self.threshold:
            raise InvalidInputError(
                f"scale_trim ({self.scale_trim}) must exceed the loss threshold ({self.threshold})"
            )

    def kappa(self, s: float = 1.0) -> float:
        """Consistency factor of the trimmed noise-scale estimate for Gaussian residuals of standard deviation s
        (in noise sigmas): ``E[w z² t(|z|)] / s²``, t the trim's taper (smooth in s: a step function of it made
        the score of the noise scales jump, see :func:`_taper`)."""
        s = float(np.clip(float(s), 0.02, 1.0))
        return _gaussian_consistency(self.name, float(self.threshold), float(self.scale_trim), s)

    def scale_terms(self, z: Array) -> Array:
        """Terms ``w z² t(|z|)`` (m,) of the noise-scale estimate for whitened residuals z (m,), t the trim's
        taper (1 below ``scale_trim``, 0 beyond ``scale_trim + TRIM_TAPER``, :func:`_taper`).

        The loss bounds the influence of a gross outlier on the parameters, not on the sum of squares: one
        residual of 100 sigmas adds 250 to a Huber-weighted sum where an inlier adds 1. The noise-scale estimate
        therefore leaves out residuals beyond ``scale_trim`` sigmas (and corrects for what that removes from
        Gaussian residuals, :meth:`kappa`).
        """
        return self.weight(z * z) * z * z * _taper(np.abs(z), self.scale_trim)

    def rho(self, z: Array) -> Array:
        """``(rho, rho', rho'')`` of squared residuals ``z`` (m,) -> (3, m), as ``scipy.optimize.least_squares``
        expects of a callable loss (the derivatives are with respect to z)."""
        c2 = self.threshold**2
        out = np.empty((3, z.size))
        if self.name == "huber":
            inside = z <= c2
            sz = np.sqrt(np.where(inside, 1.0, z))
            out[0] = np.where(inside, z, 2.0 * self.threshold * sz - c2)
            out[1] = np.where(inside, 1.0, self.threshold / sz)
            out[2] = np.where(inside, 0.0, -0.5 * self.threshold / sz**3)
        else:
            t = 1.0 + z / c2
            out[0] = c2 * np.log1p(z / c2)
            out[1] = 1.0 / t
            out[2] = -1.0 / (c2 * t * t)
        return out

    def weight(self, z: Array) -> Array:
        """IRLS weights ``rho'(z)`` (m,) of squared residuals (m,)."""
        return self.rho(z)[1]


@dataclass(frozen=True)
class StudentBlocks:
    """Blocks of whitened residual rows with a multivariate Student-t noise model: one block per view.

    A block of p rows (a view's flange pose correction: 3 rotation and 3 translation components, each divided by
    its noise scale) with squared length ``q`` has the negative log-likelihood ``(nu + p) log(1 + q / nu)`` up to
    constants, and the IRLS weight ``w = (nu + p) / (nu + q)`` on all its rows. So a view whose robot pose
    disagrees with its image more than the noise explains is down-weighted smoothly, in proportion to how far off
    it is, instead of being in or out at a significance level: adding or removing a view that is a little off moves
    the result a little. With the scale estimated by the EM update ``s² <- sum w r² / redundancy`` the model is the
    multivariate t with ``nu`` degrees of freedom (Lange, Little & Taylor 1989); ``nu -> inf`` is the Gaussian.

    A Gaussian core (weight 1 up to a chi-square quantile, the t's tail beyond) was tried and rejected: with its
    scale made consistent for Gaussian blocks, the views that are a little off inflate the scale instead of losing
    weight, and held-out views of the public datasets were predicted worse (pumpkin 1.17 px against 0.73 px for
    the plain t, ViSP eye-to-hand 8.1 against 7.3; ``benchmarks/realdata_loo.py``).

    Attributes
    ----------
    rows : ndarray of bool, shape (m,)
        Rows that belong to a block.
    view : ndarray of int, shape (sum(rows),)
        Block (view) of each of those rows, in row order.
    n_blocks : int
    nu : float
        Degrees of freedom (> 0).
    """

    rows: NDArray[np.bool_]
    view: NDArray[np.intp]
    n_blocks: int
    nu: float

    def __post_init__(self) -> None:
        if not (np.isfinite(self.nu) and self.nu > 0):
            raise InvalidInputError(f"view_dof: expected a positive number of degrees of freedom, got {self.nu!r}")

    @property
    def dim(self) -> Array:
        """Rows per block (n_blocks,)."""
        return np.bincount(self.view, minlength=self.n_blocks).astype(float)

    def mahalanobis2(self, rs: Array) -> Array:
        """Squared length ``q`` (n_blocks,) of each block of the whitened residuals ``rs`` (m,)."""
        return np.bincount(self.view, weights=rs[self.rows] ** 2, minlength=self.n_blocks)

    def weights(self, q: Array) -> Array:
        """IRLS weights (n_blocks,) ``(nu + p) / (nu + q)``."""
        return (self.nu + self.dim) / (self.nu + q)

    def relative_weights(self, q: Array) -> Array:
        """Weights (n_blocks,) relative to a block of typical size (q = p, weight 1), capped at 1: what a view's
        robot pose counts for against one that fits as well as the noise says."""
        return np.minimum(1.0, self.weights(q))

    def rho(self, q: Array) -> Array:
        """Cost of each block (n_blocks,), ``(nu + p) log(1 + q / nu)``."""
        return (self.nu + self.dim) * np.log1p(q / self.nu)


def masked_rho(loss: RobustLoss | None, robust_rows: NDArray[np.bool_]) -> Callable[[Array], Array] | str:
    """A loss for ``least_squares`` that is robust on ``robust_rows`` and quadratic elsewhere (or ``"linear"``)."""
    if loss is None or not robust_rows.any():
        return "linear"
    idx = np.flatnonzero(robust_rows)

    def rho(z: Array) -> Array:
        out = np.empty((3, z.size))
        out[0] = z
        out[1] = 1.0
        out[2] = 0.0
        out[:, idx] = loss.rho(z[idx])
        return out

    return rho


def row_weights(loss: RobustLoss | None, robust_rows: NDArray[np.bool_], r: Array) -> Array:
    """IRLS weights (m,) of whitened residuals ``r`` (m,): the loss weight on robust rows, 1 elsewhere."""
    w = np.ones(r.size)
    if loss is not None and robust_rows.any():
        w[robust_rows] = loss.weight(r[robust_rows] ** 2)
    return w


def row_rho_and_weights(loss: RobustLoss | None, robust: NDArray[np.intp] | None, r: Array) -> tuple[Array, Array]:
    """:func:`row_rho` and :func:`row_weights` (each (m,)) from one evaluation of the loss; ``robust`` the
    positions of the robust rows (None: none)."""
    z = r * r
    w = np.ones(r.size)
    if loss is not None and robust is not None and robust.size:
        rho, dw = loss.rho(z[robust])[:2]
        w[robust] = dw
        z[robust] = rho
    return z, w


def row_rho(loss: RobustLoss | None, robust_rows: NDArray[np.bool_], r: Array) -> Array:
    """Per-row loss ``rho(r^2)`` (m,), which equals ``r^2`` on quadratic rows."""
    z = r * r
    if loss is not None and robust_rows.any():
        z = z.copy()
        z[robust_rows] = loss.rho(z[robust_rows])[0]
    return z


# ----------------------------------------------------------------------------------------------------------------
# batched per-view least squares (6 parameters per view)
# ----------------------------------------------------------------------------------------------------------------
def view_indicator(row_view: NDArray[np.intp], n_views: int) -> sparse.csr_matrix:
    """Sparse (n_views, m) matrix that sums per-row quantities into their view."""
    m = row_view.size
    return sparse.csr_matrix((np.ones(m), (row_view, np.arange(m))), shape=(n_views, m))


def batched_lm(
    evaluate: Callable[[object], tuple[Array, Array]],
    update: Callable[[object, Array], object],
    select: Callable[[object, object, NDArray[np.bool_]], object],
    state: object,
    row_view: NDArray[np.intp],
    n_views: int,
    *,
    loss: RobustLoss | None = None,
    robust_rows: NDArray[np.bool_] | None = None,
    max_iter: int = 40,
) -> tuple[object, Array]:
    """Levenberg-Marquardt on many independent 6-parameter problems at once (one per view).

    Written by hand because scipy has no batched solver: one ``least_squares`` call per view would cost a Python
    round trip per view and iteration, while here every view advances in one vectorised step.

    Parameters
    ----------
    evaluate : callable
        ``evaluate(state) -> (r (m,), J (m, 6))``: whitened residuals and their Jacobian with respect to a
        6-vector increment of each row's view, at ``state``.
    update : callable
        ``update(state, delta (n_views, 6)) -> state``: apply increments.
    select : callable
        ``select(a, b, mask (n_views,)) -> state``: views of ``a`` where mask, else of ``b``.
    state : object
        Start state.
    row_view : ndarray of int, shape (m,)
        View of each residual row.
    n_views : int
    loss : RobustLoss, optional
        Robust loss on ``robust_rows`` (IRLS weights in the normal equations).
    robust_rows : ndarray of bool, shape (m,), optional
    max_iter : int

    Returns
    -------
    state : object
        The optimum.
    cost : ndarray, shape (n_views,)
        Per-view ``sum rho(r^2)`` at the optimum (``sum r^2`` for quadratic rows).
    """
    robust_rows = np.zeros(row_view.size, bool) if robust_rows is None else robust_rows
    S = view_indicator(row_view, n_views)
    r, J = evaluate(state)
    cost = S @ row_rho(loss, robust_rows, r)
    lam = np.full(n_views, 1e-4)
    active = np.ones(n_views, bool)
    for _ in range(max_iter):
        w = row_weights(loss, robust_rows, r)
        N = (S @ (w[:, None, None] * J[:, :, None] * J[:, None, :]).reshape(-1, 36)).reshape(n_views, 6, 6)
        g = S @ (w[:, None] * J * r[:, None])
        damp = lam[:, None] * (np.einsum("vii->vi", N) + 1e-12)
        A = N + damp[:, :, None] * np.eye(6)
        delta = -np.linalg.solve(A, g[:, :, None])[:, :, 0]
        delta[~active] = 0.0
        trial = update(state, delta)
        r_t, J_t = evaluate(trial)
        cost_t = S @ row_rho(loss, robust_rows, r_t)
        ok = (cost_t <= cost) & active
        state = select(trial, state, ok)
        rows_ok = ok[row_view]
        r = np.where(rows_ok, r_t, r)
        J = np.where(rows_ok[:, None], J_t, J)
        decrease = cost - np.where(ok, cost_t, cost)
        cost = np.where(ok, cost_t, cost)
        lam = np.where(ok, lam * 0.2, lam * 10.0)
        small_step = np.abs(delta).max(axis=1) < 1e-12
        done = (ok & ((decrease <= 1e-10 * (1.0 + cost)) | small_step)) | (lam > 1e12)
        active &= ~done
        if not active.any():
            break
    return state, np.asarray(cost)


def start_values(T_base_ee: Array, T_cam_target: Array | None, setup: str, usable: NDArray[np.bool_],
                 X0: Array | None, Y0: Array | None, ransac: bool | str, rng: np.random.Generator | int | None,
                 min_ransac_views: int = 0, closed_form: Any = None,
                 ) -> tuple[Array, Array, NDArray[np.bool_], RansacResult | None]:
    """Start values and the first view selection of a refinement (both levels).

    RANSAC over the ``usable`` views (``ransac=True``, or ``"auto"`` with poses and no start; skipped below
    ``min_ransac_views`` usable views) selects the inliers and, without a start, gives it; else the best closed
    form on the usable views does. Returns ``(X0, Y0, active (n,), ransac_result or None)``. ``closed_form``: that
    of all the views (:func:`best_closed_form`'s), when the caller has it; used instead of solving again where
    the views to solve are all of them.
    """
    active = usable.copy()
    res = None
    if ransac is True or (ransac == "auto" and T_cam_target is not None and X0 is None):
        idx = np.flatnonzero(usable)
        if idx.size >= min_ransac_views:
            res = ransac_views(T_base_ee[idx], T_cam_target[idx], setup, rng=rng,
                               closed_form=closed_form if idx.size == usable.size else None)
            active = np.zeros(usable.size, bool)
            active[idx[res.inliers]] = True
            if X0 is None:
                X0, Y0 = res.X, res.Y
    if X0 is None:
        r0 = (closed_form if closed_form is not None and usable.all()
              else best_closed_form(T_base_ee[usable], T_cam_target[usable], setup))
        X0, Y0 = r0.X, r0.Y
    if Y0 is None:
        raise InvalidInputError("X0 and Y0 must be given together")
    return as_transforms(X0, "X0", single=True), as_transforms(Y0, "Y0", single=True), active, res


# ----------------------------------------------------------------------------------------------------------------
# adjust / test / re-admit rounds (both levels)
# ----------------------------------------------------------------------------------------------------------------
class Rounds(Protocol):
    """What :func:`run_rounds` needs of a refinement level.

    A *selection* is a tuple of boolean masks, the first over the views (which are in the fit); the image level
    adds one over the corners (gross corner outliers out).
    """

    def fit(self, selection: tuple[NDArray[np.bool_], ...]) -> Any:
        """Adjust on the selection; returns the solver's state (with ``n_iter``, ``nfev``)."""

    def test(self, state: Any, selection: tuple[NDArray[np.bool_], ...]) -> tuple[NDArray[np.bool_], ...]:
        """Test every candidate view (and corner) against the fit; returns the selection that passes."""

    def too_few(self, selection: tuple[NDArray[np.bool_], ...]) -> Exception:
        """The error to raise when fewer than 3 views are selected."""


@dataclass
class RoundsResult:
    """The outcome of :func:`run_rounds`: the last fit's state, the final selection (the last fit's, or the
    selection after the last round's tests when ``max_rounds`` ran out), rounds and solver totals."""

    state: Any
    selection: tuple[NDArray[np.bool_], ...]
    rounds: int
    n_iter: int
    nfev: int


def run_rounds(level: Rounds, selection: tuple[NDArray[np.bool_], ...], reject_views: bool,
               max_rounds: int) -> RoundsResult:
    """Adjust, test the views against the fit, exclude those that fail and re-admit those that fit again, until
    the selection repeats (a fixed point or a cycle) or ``max_rounds`` (both levels' outer loop)."""
    seen: list[bytes] = []
    state = None
    rounds = n_iter = nfev = 0
    for _ in range(max_rounds):
        rounds += 1
        if selection[0].sum() < 3:
            raise level.too_few(selection)
        state = level.fit(selection)
        n_iter += state.n_iter
        nfev += state.nfev
        if not reject_views:
            break
        passed = level.test(state, selection)
        if all((p == a).all() for p, a in zip(passed, selection, strict=True)):
            break
        key = b"".join(p.tobytes() for p in passed)
        if key in seen:
            break
        seen.append(b"".join(a.tobytes() for a in selection))
        selection = passed
    return RoundsResult(state, selection, rounds, n_iter, nfev)


# ----------------------------------------------------------------------------------------------------------------
# per-view diagnostics
# ----------------------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ViewDiagnostics:
    """Per-view consistency of a refinement: which views were used, and why the others were not.

    Attributes
    ----------
    used : ndarray of bool, shape (N,)
        Views in the final adjustment.
    innovation_chi2 : ndarray, shape (N,)
        Squared Mahalanobis distance between the camera pose the view's image implies and the one its recorded
        flange pose predicts through X and Y, under their combined covariance (image, robot noise, and for views
        left out of the fit the uncertainty of X and Y). Chi-square with 6 degrees of freedom for a view whose
        robot pose agrees with its image.
    innovation_p : ndarray, shape (N,)
        Its p-value (upper tail).
    robot_correction_deg, robot_correction_mm : ndarray, shape (N,)
        Rotation angle (degrees) and translation length (millimetres) of the flange correction the image asks for:
        the flange pose the camera implies, seen from the recorded one (flange frame). NaN for pose-level input.
    corner_rms_px : ndarray, shape (N,)
        RMS reprojection residual (pixels) of the view with its own best camera pose; NaN for pose-level input.
    corner_scale : ndarray, shape (N,)
        Robust residual scale of the view's corners (1.4826 MAD) in units of the estimated pixel sigma; about 1
        for a view as good as the others. NaN for pose-level input.
    reason : tuple of str
        Why each view was excluded (empty string for used views).
    alpha : float
        Significance level of the tests.
    corner_outliers : ndarray of int, shape (N,)
        Corners of each view left out as gross outliers (0 for pose-level input).
    weight : ndarray, shape (N,)
        Weight of each view's robot pose in the final adjustment under the Student-t view model
        (:class:`StudentBlocks`): about 1 for a view that fits as well as the noise says, less for one that is
        off (0.1: its robot pose counts a tenth), 0 for views left out; 1 for used views without that model.
    """

    used: NDArray[np.bool_]
    innovation_chi2: Array
    innovation_p: Array
    robot_correction_deg: Array
    robot_correction_mm: Array
    corner_rms_px: Array
    corner_scale: Array
    reason: tuple[str, ...]
    alpha: float
    corner_outliers: NDArray[np.intp] = field(default_factory=lambda: np.zeros(0, np.intp))
    weight: Array = field(default_factory=lambda: np.zeros(0))

    def __post_init__(self) -> None:
        if np.asarray(self.corner_outliers).size == 0:
            object.__setattr__(self, "corner_outliers", np.zeros(np.asarray(self.used).size, np.intp))
        if np.asarray(self.weight).size == 0:
            object.__setattr__(self, "weight", np.asarray(self.used, dtype=float))
        for name in ("used", "innovation_chi2", "innovation_p", "robot_correction_deg", "robot_correction_mm",
                     "corner_rms_px", "corner_scale", "corner_outliers", "weight"):
            a = np.array(getattr(self, name))
            a.setflags(write=False)
            object.__setattr__(self, name, a)

    @property
    def excluded(self) -> tuple[int, ...]:
        """Indices of the views left out of the final adjustment."""
        return tuple(int(i) for i in np.flatnonzero(~self.used))

    def summary(self) -> list[str]:
        """One line per excluded view, with its evidence."""
        return [f"view {i}: {self.reason[i]}" for i in self.excluded]


def chi2_sf(x: Array, dof: int) -> Array:
    """Upper-tail probability of the chi-square distribution (vectorised, NaN-safe)."""
    x = np.asarray(x, dtype=float)
    out = np.full(x.shape, np.nan)
    ok = np.isfinite(x)
    out[ok] = _chi2_sf(np.maximum(x[ok], 0.0), dof)
    return out


# ----------------------------------------------------------------------------------------------------------------
# RANSAC over views
# ----------------------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class RansacResult:
    """Consensus of RANSAC over views.

    Attributes
    ----------
    X, Y : ndarray, shape (4, 4)
        Closed-form solution on the inliers (frames as in ``docs/conventions.md``: X is ``T_ee_cam`` or
        ``T_base_cam``, Y is ``T_base_target`` or ``T_ee_target``).
    inliers : ndarray of bool, shape (N,)
    rotation_deg, translation_mm : ndarray, shape (N,)
        Per-view discrepancy of ``A_i X = Y B_i`` under (X, Y) (``handeyecal.formulation.view_residuals``).
    sigma_rotation_deg, sigma_translation_mm : float
        Robust per-axis scale of the inlier discrepancies.
    n_samples : int
        Minimal sets drawn.
    method : str
        Closed form used on the minimal sets.
    """

    X: Array
    Y: Array
    inliers: NDArray[np.bool_]
    rotation_deg: Array
    translation_mm: Array
    sigma_rotation_deg: float
    sigma_translation_mm: float
    n_samples: int
    method: str


def best_closed_form(T_base_ee: Array, T_cam_target: Array, setup: str):
    """The best of several closed forms (:func:`handeyecal.formulation.calibrate_closed_form`), never the ML
    refinement (which starts from this function's result)."""
    from ..formulation import calibrate_closed_form

    return calibrate_closed_form(T_base_ee, T_cam_target, setup=setup, method="closed_form")


#: Median of the chi distribution with 3 degrees of freedom (the length of a 3-vector of unit Gaussians).
_CHI3_MEDIAN = float(np.sqrt(chi2_ppf(0.5, 3)))


def _view_discrepancy(A: Array, B: Array, X: Array, Y: Array) -> tuple[Array, Array]:
    """Rotation (deg) and translation (mm) of ``inv(Y B_i) A_i X`` per view (``formulation.view_residuals``)."""
    from ..formulation import view_residuals

    r, t = view_residuals(A, B, X, Y)
    return r, 1e3 * t


def _robust_scales(rot: Array, trans: Array) -> tuple[float, float]:
    """Per-axis sigma of the discrepancy from the medians of its lengths (consistent for 3D Gaussians)."""
    return (max(float(np.median(rot)) / _CHI3_MEDIAN, 1e-9), max(float(np.median(trans)) / _CHI3_MEDIAN, 1e-9))


def ransac_views(
    T_base_ee: NDArray[np.float64],
    T_cam_target: NDArray[np.float64],
    setup: str,
    *,
    max_samples: int = 300,
    method: str = "shah",
    final_method: str = "closed_form",
    alpha: float = 1e-6,
    confidence: float = 0.999,
    rng: np.random.Generator | int | None = 0,
    closed_form: Any = None,
) -> RansacResult:
    """RANSAC over views: the consensus of closed-form solutions of minimal sets of 3 views.

    Each sample of 3 views is solved by ``handeyecal.solvers.solve_axyb`` (``method``) on the setup's absolute
    form (``handeyecal.formulation.absolute_form``); its score is the least median of the per-view discrepancies over
    all views (rotation and translation each divided by their median over the first samples, so neither unit
    dominates), which needs no threshold and tolerates up to half the views being wrong. Sampling stops when
    ``confidence`` that an all-inlier sample was drawn is reached for the inlier fraction of the best sample so
    far (at least 30 samples, at most ``max_samples``, every one of the ``C(N, 3)`` sets when there are fewer).
    The views of the best sample whose discrepancy is inside the chi-square (6 dof) ``1 - alpha`` region of the
    robust scale are the inliers; X and Y are then solved on the inliers (``calibrate_closed_form``, ``final_method``)
    and the inliers re-selected with scales re-estimated from them, up to three times.

    Parameters
    ----------
    T_base_ee : array_like, shape (N, 4, 4)
        Recorded flange poses in the robot base, metres (``docs/conventions.md``).
    T_cam_target : array_like, shape (N, 4, 4)
        Per-view target poses in the camera frame (from PnP), metres.
    setup : {"eye_in_hand", "eye_to_hand"}
    max_samples : int
        Most minimal sets to draw.
    method : str
        AX=YB closed form for the minimal sets.
    final_method : str
        Closed form for the inlier set (``"closed_form"`` picks the best of several).
    alpha : float
        Significance level of the inlier test. Small by default: RANSAC is there for gross errors (wrong poses,
        flipped PnP solutions); the pose discrepancy's isotropic chi-square ignores the depth-dominant PnP noise,
        so a tight test would drop good views, and the refinements' own per-view tests judge the rest.
    confidence : float
        Probability of having drawn at least one all-inlier minimal set before stopping.
    rng : numpy.random.Generator or int or None
        Randomness of the sampling (fixed by default for reproducible results).
    closed_form : HandEyeResult, optional
        :func:`best_closed_form` of all the views, when the caller has it (``calibrate_poses`` does): the inlier
        solve uses it when every view is an inlier (at 10000 views each solve costs about half a second).

    Returns
    -------
    RansacResult

    Raises
    ------
    DegenerateDataError
        Fewer than 4 views, or no minimal set could be solved, or fewer than 3 inliers.
    """
    from itertools import combinations

    from ..formulation import absolute_form, calibrate_closed_form
    from ..solvers import solve_axyb

    E = as_transforms(T_base_ee, "T_base_ee")
    C = as_transforms(T_cam_target, "T_cam_target")
    if E.shape[0] != C.shape[0]:
        raise InvalidInputError(f"T_base_ee has {E.shape[0]} poses but T_cam_target has {C.shape[0]}")
    n = E.shape[0]
    if n < 4:
        raise DegenerateDataError(f"RANSAC over views needs at least 4 views, got {n}", quantity="n_views", value=n)
    rng = np.random.default_rng(rng)
    A, B = absolute_form(setup, E, C)
    n_sets = n * (n - 1) * (n - 2) // 6
    if n_sets <= max_samples:
        order = [np.array(s) for s in combinations(range(n), 3)]
        rng.shuffle(order)
    else:
        order = None
    seen: set[tuple[int, ...]] = set()
    limit = chi2_ppf(1.0 - alpha, 6)
    rots: list[Array] = []
    transs: list[Array] = []
    norm = None
    best_score, best = np.inf, -1
    needed = max_samples
    tried = 0
    while tried < min(max_samples, n_sets) and (tried < 30 or tried < needed):
        if order is not None:
            s = order[tried]
        else:
            s = np.array(sorted(rng.choice(n, size=3, replace=False).tolist()))
            if tuple(s) in seen:
                continue
            seen.add(tuple(s))
        tried += 1
        try:
            X, Y = solve_axyb(A[s], B[s], method=method)
        except (DegenerateDataError, InvalidInputError, np.linalg.LinAlgError):
            continue
        if not (np.isfinite(X).all() and np.isfinite(Y).all()):
            continue
        r, t = _view_discrepancy(A, B, X, Y)
        rots.append(r)
        transs.append(t)
        if norm is None and (len(rots) >= 30 or tried >= min(max_samples, n_sets)):
            R_, T_ = np.array(rots), np.array(transs)
            norm = (np.median(np.median(R_, axis=1)) + 1e-12, np.median(np.median(T_, axis=1)) + 1e-12)
            scores = np.median(R_, axis=1) / norm[0] + np.median(T_, axis=1) / norm[1]
            best = int(np.argmin(scores))
            best_score = float(scores[best])
        elif norm is not None:
            sc = float(np.median(r) / norm[0] + np.median(t) / norm[1])
            if sc < best_score:
                best_score, best = sc, len(rots) - 1
        if norm is not None and best >= 0:
            s_rot, s_trans = _robust_scales(rots[best], transs[best])
            w = float(np.mean((rots[best] / s_rot) ** 2 + (transs[best] / s_trans) ** 2 <= limit))
            p_good = max(w, 1e-3) ** 3
            needed = int(np.ceil(np.log(1.0 - confidence) / np.log1p(-min(p_good, 1 - 1e-12))))
    if not rots:
        raise DegenerateDataError(
            f"RANSAC: none of {tried} sets of 3 views could be solved (too little rotation between views?)"
        )
    if best < 0:  # fewer samples than the normalisation needs
        R_, T_ = np.array(rots), np.array(transs)
        scores = np.median(R_, axis=1) / (np.median(R_) + 1e-12) + np.median(T_, axis=1) / (np.median(T_) + 1e-12)
        best = int(np.argmin(scores))
    s_rot, s_trans = _robust_scales(rots[best], transs[best])
    inl = (rots[best] / s_rot) ** 2 + (transs[best] / s_trans) ** 2 <= limit
    X = Y = None
    for _ in range(3):
        if inl.sum() < 3:
            raise DegenerateDataError(
                f"RANSAC: only {int(inl.sum())} of {n} views agree with the best closed-form solution; need 3",
                quantity="n_inliers",
                value=float(inl.sum()),
            )
        if closed_form is not None and inl.all() and final_method in ("auto", "closed_form"):
            res = closed_form
        else:
            res = (best_closed_form(E[inl], C[inl], setup) if final_method in ("auto", "closed_form")
                   else calibrate_closed_form(E[inl], C[inl], setup=setup, method=final_method))
        X, Y = res.X, res.Y
        r, t = _view_discrepancy(A, B, X, Y)
        # robust scale from the inliers (an RMS would tighten itself round by round)
        s_rot, s_trans = _robust_scales(r[inl], t[inl])
        new = (r / s_rot) ** 2 + (t / s_trans) ** 2 <= limit
        if (new == inl).all():
            break
        inl = new
    return RansacResult(
        X=np.asarray(X), Y=np.asarray(Y), inliers=inl, rotation_deg=r, translation_mm=t,
        sigma_rotation_deg=s_rot, sigma_translation_mm=s_trans, n_samples=tried, method=method,
    )
