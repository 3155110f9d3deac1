"""Stability and model error: the Student-t view model weighs views smoothly, and the jackknife over views makes
the reported uncertainty cover what the noise model misses.

Ground truth throughout: a linear estimator whose jackknife is exactly unbiased, and simulated calibrations."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from scipy import stats

from handeyecal.diagnose import verdict
from handeyecal.diagnose.validation import stability_report
from handeyecal.errors import InvalidInputError
from handeyecal.refine import Uncertainty, refine_reprojection, tangent_error
from handeyecal.refine.reprojection import VIEW_DOF
from handeyecal.refine.robust import StudentBlocks
from handeyecal.refine.uncertainty import jackknife_stability
from handeyecal.se3 import se3_exp
from test_refine_reprojection import CAM, simulate, start


def _binomial_bounds(p: float, n: int, alpha: float = 1e-3) -> tuple[float, float]:
    """Two-sided acceptance interval of an empirical fraction of n trials with success probability p."""
    lo, hi = stats.binom.ppf([alpha / 2, 1 - alpha / 2], n, p)
    return lo / n, hi / n


def _linear_folds(rng, n, Sigma1, s, X_true, Y_true):
    """A mean over n views' 12-vectors (covariance s² Sigma1 each) as the estimate of (xi_X, xi_Y): the full
    estimate, its folds (each without one view) and the noise model's covariance Sigma1 / n (right for s = 1)."""
    L = np.linalg.cholesky(Sigma1)
    x = s * rng.standard_normal((n, 12)) @ L.T
    full = x.mean(axis=0)
    folds = (n * full - x) / (n - 1)

    def pose(e, T):
        return se3_exp(e) @ T

    X, Y = pose(full[:6], X_true), pose(full[6:], Y_true)
    Xf = np.stack([pose(f[:6], X_true) for f in folds])
    Yf = np.stack([pose(f[6:], Y_true) for f in folds])
    unc = Uncertainty("eye_in_hand", X, Y, Sigma1 / n)
    return unc, Xf, Yf


@pytest.fixture(scope="module")
def linear_case():
    rng = np.random.default_rng(3)
    A = rng.normal(size=(12, 12))
    Sigma1 = 1e-6 * (A @ A.T / 12 + 0.2 * np.eye(12))  # small: the tangent is linear to 1e-6
    X_true = se3_exp(np.r_[0.3, -0.2, 1.0, 0.05, 0.02, 0.1])
    Y_true = se3_exp(np.r_[-0.5, 0.1, 0.2, 0.4, -0.3, 0.6])
    return Sigma1, X_true, Y_true


def test_jackknife_spread_is_unbiased_and_covers_a_model_that_is_too_optimistic(linear_case):
    Sigma1, X_true, Y_true = linear_case
    rng = np.random.default_rng(4)
    n, reps = 12, 300
    for s, want_factor in ((1.0, 1.0), (2.0, 4.0)):
        spread, inside, inside_model = [], [], []
        for _ in range(reps):
            unc, Xf, Yf = _linear_folds(rng, n, Sigma1, s, X_true, Y_true)
            honest, stab = jackknife_stability(unc, Xf, Yf)
            spread.append(stab.spread)
            inside.append(honest.contains(X_true))
            inside_model.append(unc.contains(X_true))
            assert stab.factor == max(1.0, stab.spread)
            assert honest.model_error_factor == pytest.approx(stab.factor)
        # the spread estimates s² without bias: its sd is about sqrt(2 / (6 (n - 1))) per rep
        sd = np.sqrt(2.0 / (6 * (n - 1))) * want_factor / np.sqrt(reps)
        assert abs(np.mean(spread) - want_factor) < 4 * sd, (s, np.mean(spread))
        lo, hi = _binomial_bounds(0.95, reps)
        if s == 1.0:  # the model holds: max(1, spread) errs on the safe side, by little
            assert lo <= np.mean(inside) <= 0.995
            assert lo <= np.mean(inside_model) <= hi
        else:  # the model's variance is 4x too small: it covers far less, the jackknife's region 95 %
            assert lo <= np.mean(inside) <= hi, np.mean(inside)
            assert np.mean(inside_model) < 0.6


def test_jackknife_stability_figures_and_findings(linear_case):
    Sigma1, X_true, Y_true = linear_case
    rng = np.random.default_rng(5)
    n = 10
    unc, Xf, Yf = _linear_folds(rng, n, Sigma1, 1.0, X_true, Y_true)
    # one view that the estimate rests on: without it, X moves by 30 sigma of one view
    Xf = Xf.copy()
    Xf[4] = se3_exp(np.r_[0.0, 0.0, 0.0, 30 * np.sqrt(Sigma1[3, 3]), 0.0, 0.0]) @ Xf[4]
    honest, stab = jackknife_stability(unc, Xf, Yf, views=np.arange(10, 20))
    assert stab.views[stab.worst] == 14
    assert stab.share.max() > 0.5 and stab.factor > 2.0
    assert stab.move_sigma[stab.worst] > stab.move_sigma[np.arange(n) != stab.worst].max()
    assert honest.sigma_X_translation_mm[0] > unc.sigma_X_translation_mm[0]
    rep = stability_report(stab, [f"img{i}" for i in range(20)])
    codes = {f.code: f for f in rep.findings}
    assert set(codes) == {"model_error", "rests_on_one_view"}
    assert codes["rests_on_one_view"].views == (14,) and "img14" in codes["rests_on_one_view"].message
    assert codes["rests_on_one_view"].severity == "warning"
    d = rep.to_dict()
    assert d["largest_move"]["view"] == 14
    # without that view's excess, nothing is flagged
    unc2, Xf2, Yf2 = _linear_folds(rng, n, Sigma1, 1.0, X_true, Y_true)
    _, stab2 = jackknife_stability(unc2, Xf2, Yf2)
    assert not [f for f in stability_report(stab2).findings if f.code == "rests_on_one_view"]
    # the result's last view was excluded (no fold for it): its folds still name views by the N names
    _, stab3 = jackknife_stability(unc, Xf[:9], Yf[:9], views=np.arange(9))
    rep3 = stability_report(stab3, [f"img{i}" for i in range(10)])
    assert next(f for f in rep3.findings if f.code == "rests_on_one_view").views == (4,)
    with pytest.raises(InvalidInputError, match="at least 3"):
        jackknife_stability(unc, Xf[:2], Yf[:2])


def test_student_blocks_weights_are_the_cost_derivative():
    rows = np.ones(12, bool)
    tb = StudentBlocks(rows, np.repeat([0, 1], 6), 2, 4.0)
    rs = np.r_[np.full(6, 0.5), np.full(6, 3.0)]  # q = 1.5 and 54
    q = tb.mahalanobis2(rs)
    np.testing.assert_allclose(q, [1.5, 54.0])
    np.testing.assert_allclose(tb.weights(q), [10 / 5.5, 10 / 58])
    np.testing.assert_allclose(tb.relative_weights(q), [1.0, 10 / 58])
    # the cost's derivative is the weight (IRLS is the cost's Gauss-Newton), and the cost is q for small q
    h = 1e-6
    for qq in (1.5, 54.0):
        d = (tb.rho(np.array([qq + h, qq + h])) - tb.rho(np.array([qq - h, qq - h]))) / (2 * h)
        np.testing.assert_allclose(d, tb.weights(np.array([qq, qq])), rtol=1e-6)
    np.testing.assert_allclose(tb.rho(np.array([1e-8, 1e-8])), [1e-8 * 10 / 4] * 2, rtol=1e-6)
    with pytest.raises(InvalidInputError):
        StudentBlocks(rows, np.repeat([0, 1], 6), 2, 0.0)


def test_a_view_a_little_off_moves_the_result_a_little():
    """The t model's point: a view whose robot pose is off by a few noise sigmas is weighed down, not cut, so the
    result with and without it differs by a fraction of its sigma (the hard test switched it in or out)."""
    setup = "eye_in_hand"
    scene, obs, E = simulate(setup, n_views=15, sigma_px=0.3, seed=21)
    X0, Y0 = start(scene, 21)
    moves = []
    for rot_deg in (0.06, 0.08, 0.10, 0.12):  # robot noise 0.02 deg: 3-6 sigma per axis
        E_off = E.copy()
        E_off[3] = E_off[3] @ se3_exp(np.r_[np.deg2rad(rot_deg), 0.0, 0.0, 0.0, 0.0, 0.0])
        res = refine_reprojection(obs, E_off, CAM, setup, X0, Y0, view_dof=VIEW_DOF)
        assert res.views.used[3]
        moves.append(res.X)
        assert 0.0 < res.views.weight[3] <= 1.0
    res = refine_reprojection(obs, E, CAM, setup, X0, Y0, view_dof=VIEW_DOF)
    sig = np.sqrt(np.diag(res.uncertainty.cov_X))
    steps = [np.max(np.abs(tangent_error(a, b)) / sig) for a, b in itertools.pairwise(moves)]
    assert max(steps) < 0.5, steps  # no jump between neighbouring sizes of the error
    assert np.all(np.abs(tangent_error(moves[-1], scene.X)) < 5 * sig)


def test_verdict_grades_x_on_its_uncertainty_not_on_the_held_out_noise():
    class Loo:  # a held-out error of 6 mm (a noisy camera) with an X known to 0.3 mm
        findings = ()

        def summary(self):
            return {"median_center_mm": 6.0, "median_rotation_deg": 0.1}

    v = verdict(None, Loo(), uncertainty=np.r_[np.deg2rad([0.02] * 3), [1e-4] * 3])
    assert v.level == "good", v.reasons
    assert any("held-out views' own noise" in r for r in v.reasons)
    v = verdict(None, Loo())  # without an uncertainty the held-out error still grades
    assert v.level == "do_not_use"


def test_the_t_models_covariance_errs_on_the_safe_side_with_gaussian_noise():
    """The pipeline's Student-t view model on data whose noise is Gaussian (the noise model's own case): its
    covariance is somewhat larger than the true one, never smaller. Measured over 200 seeds: mean Mahalanobis^2 / 12
    = 0.84 (covariance about 1.2x the true one); 40 seeds here, 40 s. Without the cap on the t's IRLS weights (they
    exceed 1 for views that fit better than typical) it was optimistic: the 95 % region covered 87 % of 60 seeds."""
    import test_uncertainty as U
    from honesty import mahalanobis_bounds

    runs = []
    for k, seed in enumerate(range(5000, 5040)):
        setup = ("eye_in_hand", "eye_to_hand")[k % 2]
        rng = np.random.default_rng(seed)
        scene = U.make_scene(setup, 20, rng=rng)
        uv = U.CAM.project(U.transform_points(scene.T_cam_target, U.BOARD[None]))
        uv = uv + rng.normal(scale=0.3, size=uv.shape)
        obs = U.CornerObservations(np.repeat(np.arange(20), len(U.BOARD)), np.tile(U.BOARD, (20, 1)),
                                   uv.reshape(-1, 2))
        E = U.perturb_robot(scene.T_base_ee, 0.02, 0.1, rng)
        s = [0.01] * 3 + [0.005] * 3
        X0, Y0 = se3_exp(rng.normal(scale=s)) @ scene.X, se3_exp(rng.normal(scale=s)) @ scene.Y
        res = refine_reprojection(obs, E, U.CAM, setup, X0, Y0, reject_views=False, view_dof=VIEW_DOF)
        runs.append(res.uncertainty.mahalanobis2(scene.X, scene.Y))
    ratio = float(np.mean(runs) / 12)
    lo_honest, hi_honest = mahalanobis_bounds(len(runs), 12)
    assert ratio <= hi_honest, ratio  # not optimistic: an honest covariance passes this, a 1.25x small one rarely
    assert ratio >= 0.6 * lo_honest, ratio  # and not much more than 1.2x conservative
