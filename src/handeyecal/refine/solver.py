"""The refinements' solver: robust weighted least squares with the noise scales estimated, and the covariance.

One solver for both levels (:mod:`handeyecal.refine.reprojection`, :mod:`handeyecal.refine.posegraph`), on a
:class:`handeyecal.refine.blocks.Problem` (or anything with its ``ng, nv, m, group, row_view, evaluate,
recentre``). The parameters are a few global ones and 6 per view (the flange nuisance), so the normal matrix is
block-arrow shaped: each Levenberg-Marquardt step is solved by the Schur complement on the per-view blocks
(:func:`_schur_step`), the noise scale of each group of rows is estimated by variance-component estimation
(Fisher scoring on the restricted likelihood, Förstner's iteration as its fallback, EM for Student-t groups,
:meth:`_Engine.vce`), and the covariance of the global parameters is the inverse of the Schur complement
(:func:`handeyecal.refine.uncertainty.marginal_covariance`).

This module is part of the math core and never imports OpenCV.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray
from scipy import sparse
from scipy.optimize import least_squares

from ..errors import InvalidInputError
from .robust import RobustLoss, StudentBlocks, masked_rho, row_rho_and_weights, view_indicator
from .uncertainty import (
    MarginalCovariance,
    NormalBlocks,
    marginal_covariance,
    normal_blocks,
    variance_component_information,
    view_padding,
)

Array = NDArray[np.float64]

__all__ = ["adjust", "solve"]

#: The iterations have converged when their steps are below this many standard errors: the scale step in those
#: of the scales, the Levenberg-Marquardt step in those of the parameters.
VCE_STEP_SE = 1e-3
#: Largest change of a log variance (since it was computed) at which the scales' information is reused.
INFO_REUSE = 0.1


@dataclass
class _AdjustState:
    x: Array
    scales: Array
    cov: MarginalCovariance
    redundancy: Array
    weights: Array
    residuals: Array  # whitened
    n_iter: int
    nfev: int
    converged: bool
    blocks: list = field(default_factory=list)
    estimated: NDArray[np.bool_] | None = None
    view_weight: Array | None = None  # (nv,) Student-t weights of the views' robot pose blocks

    def shares(self, n_rows: Array, n: int = 12) -> tuple[Array, Array]:
        """Per-group shares (K, n, n) of the covariance of the first n global parameters, and the covariance
        (K, K) of the estimated log variance components (zero for given scales)."""
        T = np.array([self.cov.sandwich_gg(b)[:n, :n] for b in self.blocks])
        K = len(self.blocks)
        est = self.estimated if self.estimated is not None else np.zeros(K, bool)
        V = np.zeros((K, K))
        idx = np.flatnonzero(est)
        if idx.size:
            sub = variance_component_information(self.cov, [self.blocks[i] for i in idx], np.asarray(n_rows)[idx])
            try:
                V[np.ix_(idx, idx)] = np.linalg.inv(sub)
            except np.linalg.LinAlgError:
                V[np.ix_(idx, idx)] = np.linalg.pinv(sub)
        return T, V


class _Whitened:
    """Residuals, weights, gradient and per-group normal blocks at one point, for given noise scales."""

    def __init__(self, eng: _Engine, r: Array, Jg: Array, Jl: Array | None, scales: Array,
                 cap_t: bool = False) -> None:
        inv_s = 1.0 / scales[eng.group]
        self.rs = r * inv_s
        Jgs = Jg * inv_s[:, None]
        Jls = Jl * inv_s[:, None] if Jl is not None else None
        rho, self.w = row_rho_and_weights(eng.loss, eng.robust_idx, self.rs)
        self.view_weight = None
        if eng.t_blocks is not None:
            tb = eng.t_blocks
            q = tb.mahalanobis2(self.rs)
            self.view_weight = tb.weights(q)
            self.w[tb.rows] = (tb.relative_weights(q) if cap_t else self.view_weight)[tb.view]
            rho[tb.rows] = 0.0
            self.cost = float(np.sum(rho) + np.sum(tb.rho(q)))
        else:
            self.cost = float(np.sum(rho))
        wr = self.w * self.rs
        self.grad_g = Jgs.T @ wr
        self.grad_l = np.asarray(eng.S @ (wr[:, None] * Jls)) if eng.nv else np.zeros((0, 6))
        self.blocks = [
            normal_blocks(Jgs[sel], Jls[sel] if eng.nv else None, Sg, self.w[sel], eng.nv, c, pad)
            for sel, Sg, c, pad in zip(eng.take, eng.S_groups, eng.per_view, eng.pads, strict=True)
        ]
        N = self.blocks[0]
        for b in self.blocks[1:]:
            N = N + b
        self.N = N


def _as_slice(mask: NDArray[np.bool_]) -> slice | NDArray[np.bool_]:
    """``mask`` (m,) as the slice of its true entries when they are contiguous, else ``mask`` itself."""
    idx = np.flatnonzero(mask)
    if idx.size and idx[-1] - idx[0] + 1 == idx.size:
        return slice(int(idx[0]), int(idx[-1]) + 1)
    return mask


def _per_view(row_view: NDArray[np.intp], nv: int) -> int | None:
    """c when the rows are view by view, c each (``repeat(arange(nv), c)``; the pose level's groups), else None."""
    if nv == 0 or row_view.size == 0 or row_view.size % nv:
        return None
    c = row_view.size // nv
    return c if np.array_equal(row_view, np.repeat(np.arange(nv), c)) else None


class _Engine:
    """The rows' noise model at the problem's layout: groups, robust rows, Student-t blocks; the scale update."""

    def __init__(self, model, loss: RobustLoss | None, robust_rows: NDArray[np.bool_], n_groups: int,
                 t_blocks: StudentBlocks | None = None) -> None:
        self.model = model
        self.loss = loss
        self.t_blocks = t_blocks
        if t_blocks is not None:
            robust_rows = robust_rows & ~t_blocks.rows
        self.robust_rows = robust_rows
        self.robust_idx = np.flatnonzero(robust_rows) if loss is not None and robust_rows.any() else None
        self.group = model.group
        self.nv = model.nv
        self.G = n_groups
        self.sel = [model.group == g for g in range(n_groups)]
        # a group's rows as a slice where they are contiguous (the corners): a view of the arrays, not a copy
        self.take = [_as_slice(sel) for sel in self.sel]
        self.S = view_indicator(model.row_view, model.nv) if model.nv else None
        self.S_groups = [self.S[:, s] if model.nv else None for s in self.sel]
        self.per_view = [_per_view(model.row_view[s], model.nv) for s in self.sel]
        self.pads = [view_padding(Sg) if Sg is not None and c is None else None
                     for Sg, c in zip(self.S_groups, self.per_view, strict=True)]
        self.n_per_group = np.array([s.sum() for s in self.sel])
        self.robust_group = np.array([loss is not None and bool(robust_rows[s].any()) for s in self.sel])
        self.t_group = np.array([t_blocks is not None and bool(t_blocks.rows[s].any()) for s in self.sel])
        # damping of the scoring step, adapted from the last two steps (see vce)
        self._beta = 1.0
        self._prev: tuple[NDArray[np.intp], Array] | None = None
        self._info: tuple[NDArray[np.intp], Array, Array] | None = None
        #: Size of the last scale step in its own standard errors (``step^T I step``), for the convergence test.
        self.step_mahalanobis = np.inf
        #: The information (K, K) of the log scales the last step used (zero outside the estimated groups).
        self.step_info: Array | None = None

    def reset_damping(self) -> None:
        """Forget the last step (after the point moved by something other than the iteration's own step)."""
        self._beta = 1.0
        self._prev = None

    def vce(self, wh: _Whitened, scales: Array, estimate, floors, cov: MarginalCovariance) -> tuple[Array, Array]:
        """Förstner's variance-component update; returns (new scales, redundancies).

        Groups on a robust loss use the trimmed, weighted sum of squares (``RobustLoss.scale_terms``) with its
        Gaussian consistency factor at the group's residual spread ``sqrt(red / n)``.
        """
        red = np.array([self.n_per_group[g] - cov.trace_with(wh.blocks[g]) for g in range(self.G)])
        new = scales.copy()
        num = np.zeros(self.G)
        for g in range(self.G):
            s = self.sel[g]
            if self.t_group[g]:  # EM for the Student-t scale: the weighted sum of squares
                num[g] = float(np.sum(wh.w[s] * wh.rs[s] ** 2))
            elif self.robust_group[g]:
                num[g] = float(np.sum(self.loss.scale_terms(wh.rs[s]))) / self.loss.kappa(
                    np.sqrt(max(red[g], 1e-9) / self.n_per_group[g]))
            else:
                num[g] = float(np.sum(wh.rs[s] ** 2))
        idx = np.flatnonzero(estimate & (red > 0.5))
        self.step_mahalanobis = 0.0
        if idx.size == 0:
            return new, red
        # Fisher scoring on the restricted likelihood of theta = log s²: score_k = (num_k - red_k) / 2, step
        # I^-1 score with the full information (Förstner's iteration is its diagonal approximation, which crawls
        # along the ridge where two groups explain the same residuals), each step capped at a factor e in s².
        # Where the scoring step disagrees in sign with Förstner's (robust weights and trimming make the score
        # jump when an outlier crosses the trim), Förstner's own step is taken: it is the safe fixed-point update.
        # A group already at its fixed point (Förstner's step below 2 % in s²) has a sign that is round-off: it
        # does not veto the scoring step (measured at the pose level, where robot and camera rotation noise share
        # a ridge: vetoed, Förstner crawled along it for 100 iterations; with this, 13-16).
        forstner = np.log(np.maximum(num[idx], 1e-30) / red[idx])
        score = 0.5 * (num[idx] - red[idx])
        info = self._information(cov, wh, scales, idx)
        self.step_info = np.zeros((self.G, self.G))
        self.step_info[np.ix_(idx, idx)] = info
        try:
            step = np.linalg.solve(info, score)
        except np.linalg.LinAlgError:
            step = forstner
        if not (np.all(np.isfinite(step)) and np.all((np.sign(step) == np.sign(forstner)) | (abs(forstner) < 0.02))):
            step = forstner
        # Student-t groups: their weights move with the scale, which the score above ignores (it cycles between
        # two values where the group is weakly determined); the EM step is the monotone fixed-point update
        t = self.t_group[idx]
        step[t] = forstner[t]
        step = self._damped(idx, step, info)
        step = np.clip(step, -1.0, 1.0)
        new[idx] = np.maximum(scales[idx] * np.exp(0.5 * step), floors[idx])
        return new, red


    def _information(self, cov: MarginalCovariance, wh: _Whitened, scales: Array, idx: NDArray[np.intp]) -> Array:
        """The scales' Fisher information on ``idx``, reused while no scale has moved by more than
        ``INFO_REUSE`` in log variance since it was computed.

        It is the costliest part of an iteration (a few hundred operations per view and pair of groups) and
        changes slowly with the scales; Fisher scoring with an information a few per cent off converges to the
        same point (the score is exact), and the damping absorbs the difference in the step's length.
        """
        c = self._info
        if c is not None and np.array_equal(c[0], idx) and np.max(np.abs(2.0 * np.log(scales / c[1]))) < INFO_REUSE:
            return c[2]
        # entry (k, l) involves groups k and l only: the estimated groups' blocks suffice
        info = variance_component_information(cov, [wh.blocks[i] for i in idx], self.n_per_group[idx])
        self._info = (idx.copy(), scales.copy(), info)
        return info

    def _damped(self, idx: NDArray[np.intp], step: Array, info: Array) -> Array:
        """The scoring step times a damping factor estimated from the last two steps.

        The robust groups' score (trimmed, Huber-weighted sums) is not the gradient of a likelihood, and along
        the ridge where two groups explain the same residuals the expected information misjudges its slope:
        measured at the pose level eye-to-hand (robot rotation against camera roll), each full step overshot by
        a factor of about 1.85 and the iteration oscillated with ratio -0.85 for 50-75 iterations. The secant
        along the previous step ``p`` (taken as ``beta p_raw``) gives the gain ``g = (1 - rho) / beta`` with
        ``rho = s^T I p_raw / p_raw^T I p_raw`` the part of the previous raw step the new raw step ``s`` repeats;
        the next factor is ``1 / g`` (between 0.2 and 1), which makes such an oscillation vanish in a step or two
        and leaves a well-modelled iteration (g = 1) undamped.
        """
        self.step_mahalanobis = float(step @ info @ step)
        prev = self._prev
        if prev is not None and np.array_equal(prev[0], idx):
            p = prev[1]
            pp = float(p @ info @ p)
            if pp > 1e-12 and self.step_mahalanobis > 1e-12:
                rho = float(step @ info @ p) / pp
                gain = (1.0 - rho) / self._beta
                self._beta = float(np.clip(1.0 / gain, 0.2, 1.0)) if gain > 0 else 1.0
        else:
            self._beta = 1.0
        self._prev = (idx.copy(), step.copy())
        return self._beta * step


class _Extrapolation:
    """Aitken extrapolation of the joint iteration (parameters and log scales) along its slowest mode.

    With the Student-t view blocks both halves of an iteration converge linearly: the scales' EM step (the t
    weights move with the scale) and the parameters' IRLS step (the weights move with the residuals). Measured on
    the public datasets' leave-one-out folds (pumpkin), the late steps shrank by a near-constant factor of 0.7-0.85
    along one direction for 20-30 iterations, and the iteration stopped about 1e-3 sigma short of its fixed point
    in X. When the last three steps ``D_k`` (the parameter step and the log-scale step of an iteration) point the
    same way (successive cosines above ``COS``, in the normal matrix's metric for the parameters and the scales'
    information for the scales) and shrink by similar ratios (all within ``Q_TOL`` of each other, their mean q in
    ``Q_RANGE``), the sum of the remaining steps, ``q / (1 - q) D_k``, is added at once. The iteration then goes
    on as before and its own stopping rule decides: the extrapolation only moves the point it continues from
    (pumpkin's folds: 44 iterations to 30, and 3-10x closer to the fixed point when they stop).
    """

    COS = 0.99
    Q_TOL = 0.1
    Q_RANGE = (0.3, 0.98)

    def __init__(self) -> None:
        self.hist: list[tuple[Array, Array, Array]] = []

    def jumped(self) -> None:
        """Start the history again (the point moved by an extrapolation)."""
        self.hist = []

    def push(self, N: NormalBlocks, dg: Array, dl: Array, dtheta: Array, info: Array | None
             ) -> tuple[Array, Array, Array] | None:
        """Record an iteration's steps (global (ng,), per-view (nv, 6), log scales (K,)); return the increments
        ``(dg, dl, dtheta)`` to add, or None."""
        self.hist = [*self.hist[-2:], (dg.copy(), dl.copy(), dtheta.copy())]
        if len(self.hist) < 3:
            return None
        qs = []
        Nd = [_n_times(N, g, lv) for g, lv, _ in self.hist]
        for k in (0, 1):
            (g0, l0, t0), (g1, l1, t1) = self.hist[k], self.hist[k + 1]
            pp, pc, cc = _dot(g0, l0, Nd[k]), _dot(g1, l1, Nd[k]), _dot(g1, l1, Nd[k + 1])
            if pp <= 0 or cc <= 0 or pc / np.sqrt(pp * cc) < self.COS:
                return None
            qs.append(np.sqrt(cc / pp))
            if info is not None and np.any(t0 @ info):
                tp, tc, tt = t0 @ info @ t0, t0 @ info @ t1, t1 @ info @ t1
                if tp <= 0 or tt <= 0 or tc / np.sqrt(tp * tt) < self.COS:
                    return None
                qs.append(np.sqrt(tt / tp))
        q = np.array(qs)
        if q.max() - q.min() > self.Q_TOL or not (self.Q_RANGE[0] <= q.mean() <= self.Q_RANGE[1]):
            return None
        q_last = float(q[len(q) // 2:].mean())  # the ratios of the last pair of steps
        f = q_last / (1.0 - q_last)
        g, lv, t = self.hist[-1]
        return f * g, f * lv, f * t


def _n_times(N: NormalBlocks, g: Array, lv: Array) -> tuple[Array, Array]:
    """The block-arrow product ``N (g, l)``: global part (ng,) and per-view part (nv, 6)."""
    if not lv.size:
        return N.gg @ g, lv
    return N.gg @ g + np.tensordot(N.gl, lv, axes=([0, 2], [0, 1])), (g @ N.gl) + (N.ll @ lv[:, :, None])[:, :, 0]


def _dot(g: Array, lv: Array, y: tuple[Array, Array]) -> float:
    """``(g, l) . y`` for vectors split into global and per-view parts."""
    return float(g @ y[0] + np.vdot(lv, y[1]))


def _schur_step(N: NormalBlocks, grad_g: Array, grad_l: Array, lam: float) -> tuple[Array, Array]:
    """Levenberg-Marquardt step of a block-arrow system, solved by the Schur complement on the view blocks."""
    A = N.gg + lam * np.diag(np.diag(N.gg) + 1e-12)
    if N.ll.shape[0] == 0:
        return np.linalg.solve(A, -grad_g), np.zeros((0, 6))
    diag_l = np.einsum("vii->vi", N.ll) + 1e-12
    D = N.ll + lam * diag_l[:, :, None] * np.eye(6)
    Dinv = np.linalg.inv(D)
    G = N.gl @ Dinv
    Sc = A - np.tensordot(G, N.gl, axes=([0, 2], [0, 2]))
    rhs = -grad_g + np.tensordot(G, grad_l, axes=([0, 2], [0, 1]))
    d = np.sqrt(np.clip(np.diag(Sc), 1e-300, None))
    dg = np.linalg.solve(Sc / np.outer(d, d), rhs / d) / d
    dl = -(Dinv @ (grad_l + np.swapaxes(N.gl, 1, 2) @ dg)[:, :, None])[:, :, 0]
    return dg, dl


def adjust(
    model,
    x0: Array,
    scales0: Array,
    estimate: NDArray[np.bool_],
    floors: Array,
    loss: RobustLoss | None,
    robust_rows: NDArray[np.bool_],
    *,
    solver: str = "schur",
    max_iter: int = 100,
    vce_tol: float = 1e-3,
    param_names: tuple[str, ...] | None = None,
    t_blocks: StudentBlocks | None = None,
    extrapolate: bool = False,
) -> _AdjustState:
    """Robust weighted least squares with the noise scales estimated by variance-component estimation.

    ``model`` provides ``ng, nv, m, group, row_view, evaluate(x) -> (r, Jg, Jl), recentre(x) -> x``. The scales
    are updated with Förstner's formula ``s_k² <- s_k² * sum_{j in k} w_j r~_j² / (kappa_k * red_k)`` (r~ the
    whitened residuals, w their robust weights, kappa the loss's Gaussian consistency factor,
    ``red_k = n_k - tr(N^-1 N_k)`` the group's redundancy; as a damped Fisher-scoring step, :meth:`_Engine.vce`)
    until they change by less than ``vce_tol`` (relative) or by less than ``VCE_STEP_SE`` of their standard
    errors, and the parameters' last step is below ``VCE_STEP_SE`` of theirs.

    ``solver="schur"`` (default) interleaves the scale updates with Levenberg-Marquardt steps solved by a Schur
    complement on the per-view blocks: exact steps in O(N), about 10-30 evaluations in all. It is written here
    because scipy has no block-sparse solver: ``least_squares`` on the same sparse Jacobian (``solver="scipy"``,
    trust-region with LSMR, kept for cross-checks) needs roughly 80 evaluations per solve and one solve per scale
    update, about 50x slower at 20 views (measured); its dense exact mode does an SVD of the whole Jacobian per
    step.

    ``extrapolate``: where the joint iteration of parameters and scales converges linearly along one direction
    (the Student-t view blocks' EM and IRLS), add the remaining steps' sum at once (:class:`_Extrapolation`); the
    same fixed point and stopping rule, in fewer iterations and closer to the fixed point when it stops. Off by
    default (the pose level has not been measured with it); the image level turns it on.
    """
    if solver == "scipy":
        if t_blocks is not None:
            raise InvalidInputError("solver='scipy' has no Student-t view blocks: use solver='schur'")
        return _adjust_scipy(model, x0, scales0, estimate, floors, loss, robust_rows, max_vce=max_iter,
                             vce_tol=vce_tol, param_names=param_names)
    if solver != "schur":
        raise InvalidInputError(f"solver: expected 'schur' or 'scipy', got {solver!r}")
    eng = _Engine(model, loss, robust_rows, scales0.size, t_blocks)
    ng = model.ng
    scales = scales0.astype(float).copy()
    x = model.recentre(x0)
    r, Jg, Jl = model.evaluate(x)
    nfev = 1
    wh = _Whitened(eng, r, Jg, Jl, scales)
    lam = 1e-4
    converged = False
    cov = marginal_covariance(wh.N, param_names)
    red = np.zeros(scales.size)
    gn_done = False
    # A scale whose group keeps less than one degree of freedom (redundancy < 1) for 3 iterations is not
    # determined by the data (its likelihood is flat, often drifting to the boundary 0 when two groups explain
    # the same residuals): it is frozen there. It still counts as estimated for the predictive regions.
    active_est = estimate.copy()
    starved = np.zeros(scales.size, int)
    acc = _Extrapolation() if extrapolate else None
    scales_before = scales.copy()
    for it in range(max_iter):
        # scale update at the current point
        vce_ok = True
        scales_before = scales
        if active_est.any() and it > 0:
            new, red = eng.vce(wh, scales, active_est, floors, cov)
            starved = np.where(active_est & (red < 1.0), starved + 1, 0)
            freeze = starved >= 3
            if freeze.any():
                active_est &= ~freeze
                new[freeze] = scales[freeze]
            at_floor = (new <= floors * (1 + 1e-12)) & (scales <= floors * (1 + 1e-12))
            # converged: every scale moves less than vce_tol (relative), or the step is below VCE_STEP_SE of the
            # scales' standard errors (weakly determined scales move a lot for a statistically nothing)
            vce_ok = bool(np.all((np.abs(np.log(new / scales)) < vce_tol) | ~active_est | at_floor)) or (
                eng.step_mahalanobis < VCE_STEP_SE**2 and not freeze.any())
            if not np.array_equal(new, scales):
                scales = new
                wh = _Whitened(eng, r, Jg, Jl, scales)
        if gn_done and vce_ok:
            converged = True
            break
        if not active_est.any() and gn_done:
            converged = True
            break
        # Levenberg-Marquardt step with the current scales
        accepted = False
        for _ in range(12):
            dg, dl = _schur_step(wh.N, wh.grad_g, wh.grad_l, lam)
            xt = x.copy()
            xt[:ng] += dg
            if model.nv:
                xt[ng:] += dl.ravel()
            rt, Jgt, Jlt = model.evaluate(xt, recentred=True)
            nfev += 1
            wt = _Whitened(eng, rt, Jgt, Jlt, scales)
            if np.isfinite(wt.cost) and wt.cost <= wh.cost:
                accepted = True
                break
            lam *= 10.0
        if not accepted:
            gn_done = True  # no descent possible: at the optimum to machine precision
            if not active_est.any():
                converged = True
                break
            continue
        decrease = wh.cost - wt.cost
        x = model.recentre(xt)
        r, Jg, Jl = rt, Jgt, Jlt
        wh = wt
        lam = max(lam * 0.3, 1e-10)
        cov = marginal_covariance(wh.N, param_names)
        step = max(float(np.max(np.abs(dg))), float(np.max(np.abs(dl))) if dl.size else 0.0)
        # the whitened cost falls by about dx^T N dx: below VCE_STEP_SE² the step moved the parameters by less
        # than VCE_STEP_SE of their standard errors (a tolerance relative to the cost, 1e-10, took a dozen
        # more steps at 1000 views chasing each small scale change)
        gn_done = decrease <= VCE_STEP_SE**2 or step < 1e-13
        if gn_done and not active_est.any():
            converged = True
            break
        if acc is not None:
            jump = acc.push(wh.N, dg, dl, np.log(scales / scales_before), eng.step_info)
            if jump is not None and not gn_done:
                jg, jl, jt = jump
                big = float(np.max(np.abs(jt), initial=0.0))
                if big > 0.5:  # at most a factor e in a variance, as the scale step (the same cap)
                    jg, jl, jt = jg * (0.5 / big), jl * (0.5 / big), jt * (0.5 / big)
                xt = x.copy()
                xt[:ng] += jg
                if model.nv:
                    xt[ng:] += jl.ravel()
                x = model.recentre(xt)
                moved = active_est & (jt != 0)
                scales = np.where(moved, np.maximum(scales * np.exp(jt), floors), scales)
                r, Jg, Jl = model.evaluate(x)
                nfev += 1
                wh = _Whitened(eng, r, Jg, Jl, scales)
                cov = marginal_covariance(wh.N, param_names)
                eng.reset_damping()
                acc.jumped()
    cov = marginal_covariance(wh.N, param_names)
    if estimate.any():
        _, red = eng.vce(wh, scales, estimate, floors, cov)
    else:
        red = np.array([eng.n_per_group[g] - cov.trace_with(wh.blocks[g]) for g in range(eng.G)])
    blocks = wh.blocks
    if t_blocks is not None:
        # The reported covariance counts a view's robot pose for at most what the Gaussian model with the same
        # scale would: the t's IRLS weights exceed 1 for views that fit better than typical ((nu + p) / nu at a
        # perfect fit), which is not information (with Gaussian noise the 95 % region covered 87 % of 60 seeds
        # with them). With the cap the t model errs on the safe side on Gaussian data: mean Mahalanobis^2 / dof
        # 0.84 over 200 seeds (covariance about 1.2x the true one; tests/test_stability.py). A sandwich (the t's
        # expected Fisher information as bread, the blocks' observed scores as meat) gave the same figure.
        wc = _Whitened(eng, r, Jg, Jl, scales, cap_t=True)
        cov, blocks = marginal_covariance(wc.N, param_names), wc.blocks
    return _AdjustState(x, scales, cov, red, wh.w, wh.rs, it + 1, nfev, converged, blocks, estimate.copy(),
                        wh.view_weight)


def _adjust_scipy(model, x0, scales0, estimate, floors, loss, robust_rows, *, max_vce, vce_tol, param_names):
    """``scipy.optimize.least_squares`` (trust region, sparse Jacobian, LSMR) nested in the scale iteration."""
    eng = _Engine(model, loss, robust_rows, scales0.size)
    ng, nv, m = model.ng, model.nv, model.m
    if nv:
        width = ng + 6
        indptr = np.arange(m + 1) * width
        cols = np.empty((m, width), np.intp)
        cols[:, :ng] = np.arange(ng)
        cols[:, ng:] = ng + 6 * model.row_view[:, None] + np.arange(6)
        indices = cols.ravel()
    n_par = ng + 6 * nv
    rho = masked_rho(loss, robust_rows)
    scales = scales0.astype(float).copy()
    x = model.recentre(x0)
    nfev = 0
    converged = False
    for it in range(max_vce):
        inv_s = 1.0 / scales[model.group]
        cache: dict = {}

        def ev(xx, cache=cache):
            key = xx.tobytes()
            if cache.get("key") != key:
                cache["key"] = key
                cache["val"] = model.evaluate(xx)
            return cache["val"]

        def fun(xx, inv_s=inv_s):
            return ev(xx)[0] * inv_s

        def jac(xx, inv_s=inv_s):
            _, Jg, Jl = ev(xx)
            if not nv:
                return Jg * inv_s[:, None]
            data = np.concatenate([Jg, Jl], axis=1) * inv_s[:, None]
            return sparse.csr_matrix((data.ravel(), indices, indptr), shape=(m, n_par))

        dense = n_par <= 300  # small problems: the exact (SVD) trust-region step; large: LSMR on the sparse J
        sol = least_squares(
            fun, x, jac=(lambda xx, j=jac: j(xx).toarray()) if (nv and dense) else jac, method="trf", loss=rho,
            x_scale="jac", tr_solver="exact" if (dense or not nv) else "lsmr",
            ftol=1e-14, xtol=1e-14, gtol=1e-14, max_nfev=500,
        )
        nfev += sol.nfev
        x = model.recentre(sol.x)
        r, Jg, Jl = model.evaluate(x)
        wh = _Whitened(eng, r, Jg, Jl, scales)
        cov = marginal_covariance(wh.N, param_names)
        new, red = eng.vce(wh, scales, estimate, floors, cov)
        at_floor = (new <= floors * (1 + 1e-12)) & (scales <= floors * (1 + 1e-12))
        done = bool(np.all((np.abs(np.log(new / scales)) < vce_tol) | ~estimate | at_floor))
        state = _AdjustState(x, scales.copy(), cov, red, wh.w, wh.rs, it + 1, nfev, done, wh.blocks,
                             estimate.copy())
        if done:
            converged = True
            break
        scales = new
    state.converged = converged
    return state


def solve(problem, x0: Array, scales0: Array, estimate: NDArray[np.bool_], floors: Array,
          loss: RobustLoss | None, **kwargs) -> _AdjustState:
    """:func:`adjust` on a :class:`handeyecal.refine.blocks.Problem`, with the robust rows, the Student-t view
    blocks and the parameter names its residual and parameter blocks declare."""
    t_blocks = problem.student_blocks() if loss is not None else None
    return adjust(problem, x0, scales0, estimate, floors, loss, problem.robust_rows() & (loss is not None),
                  param_names=problem.param_names, t_blocks=t_blocks, **kwargs)
