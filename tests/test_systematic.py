"""The correlated robot pose error (no joint angles given): judged against the simulator's truth where the arm's
kinematics really differ from the nominal model (the model is then wrong: its kernel is not the arm's), on a
perfect arm (it must then add next to nothing), and on its own model."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from handeyecal import calibrate_poses
from handeyecal.errors import InvalidInputError
from handeyecal.kinematics import get_robot
from handeyecal.refine.systematic import _corrections, _kernel, expected_jackknife, systematic_robot_error
from handeyecal.refine.uncertainty import jackknife_stability
from handeyecal.se3 import se3_exp
from handeyecal.simulate import KinematicErrors
from handeyecal.simulate.dataset import _default_distances, _plan_views, default_camera, default_target
from handeyecal.simulate.poses import NoiseModel, perturb_camera, perturb_robot

UR5E = get_robot("ur5e")
CAM, TARGET = default_camera(), default_target("chessboard")


def _dh_errors(seed: int, mm: float, deg: float) -> KinematicErrors:
    """As benchmarks/stability.py: a of joints 1-5, d and zeros of joints 2-5 off (the constant-transform ones,
    which no data can tell from X or Y, left exact)."""
    rng = np.random.default_rng(70_000 + seed)
    a, d, th = (rng.normal(scale=s, size=6) for s in (mm, mm, deg))
    a[-1] = d[0] = d[-1] = th[0] = th[-1] = 0.0
    return KinematicErrors(delta_a_mm=tuple(a), delta_d_mm=tuple(d), delta_theta_deg=tuple(th))


def _session(seed: int, mm: float, deg: float, setup: str = "eye_in_hand", n: int = 15):
    """Views a UR5e reaches, the nominal model's flange poses (+ 0.01 deg / 0.05 mm noise) and noisy target poses."""
    true = _dh_errors(seed, mm, deg).true_robot(UR5E)
    rng = np.random.default_rng(seed)
    scene, q = _plan_views(setup, n, CAM, TARGET, rng, robot=true, distance_m=_default_distances(CAM, TARGET),
                           tilt_max_deg=35.0, roll_max_deg=90.0, min_feature_px=12.0, X=None, Y=None)
    E = perturb_robot(UR5E.fk(q), 0.01, 0.05, rng)
    C = perturb_camera(scene.T_cam_target, NoiseModel(cam_rot_deg=0.02, cam_trans_mm=0.1), rng)
    return scene, E, C


def _coverage(mm: float, deg: float, seeds: range, setup: str = "eye_in_hand"):
    before, after, d2, growth = [], [], [], []
    for seed in seeds:
        scene, E, C = _session(seed, mm, deg, setup)
        r = calibrate_poses(E, C, setup)
        err = systematic_robot_error(setup, r.X, r.Y, E, C)
        u = r.uncertainty.with_systematic(err)
        before.append(r.uncertainty.contains(scene.X))
        after.append(u.contains(scene.X))
        d2.append(u.mahalanobis2(scene.X))
        growth.append(np.sqrt(np.trace(u.cov_X[3:, 3:]) / np.trace(r.uncertainty.cov_X[3:, 3:])))
    return np.array(before), np.array(after), np.array(d2), np.array(growth)


def test_unmodelled_arm_errors_are_covered():
    """0.3 mm / 0.03 deg DH errors, no joints: the noise model's 95 % region held the truth in 8 of these 16
    seeds; with the correlated error, at least 13 (its 95 % bound for a true 90 %: P(X <= 12 | 16, 0.9) = 6.8 %),
    and it is not inflated past honesty: the truth's median Mahalanobis² is above 2.5 (a chi-square(6) median is
    5.3; a covariance twice too large gives 2.7)."""
    before, after, d2, growth = _coverage(0.3, 0.03, range(16))
    assert before.sum() <= 10  # the case is real: the noise model alone is optimistic
    assert after.sum() >= 13, (before, after, d2)
    assert np.median(d2) > 2.5, d2
    assert np.median(growth) > 1.2


def test_unmodelled_arm_errors_are_covered_eye_to_hand():
    """The same errors eye-to-hand, where much of a UR's error is nearly constant in the base frame and X absorbs
    it without a trace: the noise model's region held the truth in none of 16 seeds; with the correlated error
    (correlation lengths 1 m / 2 rad; 0.5 m / 1 rad covered 6) at least 12 (P(X <= 11 | 16, 0.9) = 1.7 %), and not
    inflated past honesty (median Mahalanobis² above 2.5)."""
    before, after, d2, _growth = _coverage(0.3, 0.03, range(16), "eye_to_hand")
    assert before.sum() <= 4
    assert after.sum() >= 12, (before, after, d2)
    assert np.median(d2) > 2.5, d2


def test_a_perfect_arm_gets_next_to_nothing():
    """No systematic error: the uncertainty grows by less than a fifth (median over seeds) and keeps its coverage."""
    before, after, _d2, growth = _coverage(0.0, 0.0, range(8))
    assert np.median(growth) < 1.2, growth
    assert after.sum() >= before.sum()


def test_a_constant_flange_error_moves_x_by_itself():
    """Eye-in-hand, every recorded flange pose off by the same flange-frame error D: the views fit X' = D X exactly,
    and the corrections the module computes for X' are zero."""
    scene, _E, _C = _session(3, 0.0, 0.0)
    D = se3_exp(np.r_[np.deg2rad([0.2, -0.1, 0.3]), 0.002, -0.001, 0.003])
    E_rec = scene.T_base_ee @ np.linalg.inv(D)  # the true flange pose is the recorded one times D
    c = _corrections("eye_in_hand", D @ scene.X, scene.Y, scene.T_cam_target, E_rec)
    assert np.abs(c).max() < 1e-9


def test_the_kernel_is_a_correlation_of_the_flange_poses():
    _scene, E, _ = _session(1, 0.0, 0.0)
    K = _kernel(E, 0.5, 1.0)
    assert np.allclose(np.diag(K), 1.0) and np.allclose(K, K.T)
    assert np.linalg.eigvalsh(K).min() > -1e-9
    far = E.copy()
    far[1, :3, 3] += 5.0  # five metres away: uncorrelated
    assert _kernel(far, 0.5, 1.0)[0, 1] < 1e-10


def test_bad_inputs_are_named():
    scene, E, C = _session(0, 0.0, 0.0)
    with pytest.raises(InvalidInputError, match="at least 4 views"):
        systematic_robot_error("eye_in_hand", scene.X, scene.Y, E[:3], C[:3])
    with pytest.raises(InvalidInputError, match="equal counts"):
        systematic_robot_error("eye_in_hand", scene.X, scene.Y, E, C[:5])
    with pytest.raises(InvalidInputError, match="setup"):
        systematic_robot_error("hand", scene.X, scene.Y, E, C)


def _deletion_jackknife(J: np.ndarray, w: np.ndarray, c: np.ndarray) -> np.ndarray:
    """The delete-one-view jackknife covariance of the weighted least-squares estimate, by refitting."""
    n = J.shape[0] // 6
    est = []
    for i in range(n):
        rows = np.r_[0:6 * i, 6 * i + 6:6 * n]
        Jk, wk = J[rows], w[rows]
        est.append(np.linalg.solve((Jk.T * wk) @ Jk, (Jk.T * wk) @ c[rows]))
    d = np.array(est) - np.mean(est, axis=0)
    return (n - 1) / n * d.T @ d


def test_expected_jackknife_is_the_mean_of_real_deletion_refits():
    """A linear problem with correlated errors: the closed form equals the Monte Carlo mean of the jackknife over
    refits to within its sampling error (4 standard errors of the trace), and the same errors taken as
    independent (a plausible bug) are outside it (by about 9 standard errors here)."""
    rng = np.random.default_rng(5)
    n, p = 10, 4
    J = rng.normal(size=(6 * n, p))
    w = rng.uniform(0.5, 2.0, 6 * n)
    pos = rng.uniform(-1, 1, size=(n, 1))
    K = np.kron(np.exp(-0.5 * (pos - pos.T) ** 2 / 1.0**2), np.eye(6))  # views close in `pos` share their error
    V = 2.0 * K + np.diag(rng.uniform(0.1, 0.5, 6 * n))
    L = np.linalg.cholesky(V)
    traces = np.array([np.trace(_deletion_jackknife(J, w, L @ rng.standard_normal(6 * n))) for _ in range(3000)])
    se = traces.std(ddof=1) / np.sqrt(traces.size)
    exact = np.trace(expected_jackknife(J, w, V))
    assert abs(traces.mean() - exact) < 4 * se, (traces.mean(), exact, se)
    independent = np.trace(expected_jackknife(J, w, np.diag(np.diag(V))))
    assert abs(traces.mean() - independent) > 5 * se, (traces.mean(), independent, se)


@pytest.mark.parametrize(("mm", "deg", "setup", "raw_below"), [
    (0.0, 0.0, "eye_in_hand", None),
    (0.3, 0.03, "eye_in_hand", 0.8),
    (0.3, 0.03, "eye_to_hand", 0.6),
])
def test_the_jackknife_is_judged_against_what_the_model_expects_of_it(mm, deg, setup, raw_below):
    """Refits of ``calibrate_poses`` without each view (10 seeds of 15 views): the jackknife's spread over what the
    model expects of it (its shared part invisible to the folds, their leverage added) is near 1 on a perfect arm
    and on one with unmodelled DH errors (mean in [0.65, 1.35]: one seed's spread varies by about 0.3, so the mean
    of 10 by 0.1), while over the reported covariance, whose shared part no fold can see, it reads far below 1 where
    the arm's error is shared (measured 0.63 and 0.41), and would let the factor hide a spread the model lacks."""
    expected, raw = [], []
    for seed in range(10):
        _scene, E, C = _session(seed, mm, deg, setup)
        r = calibrate_poses(E, C, setup)
        u = r.uncertainty.with_systematic(systematic_robot_error(setup, r.X, r.Y, E, C))
        n = len(E)
        folds = [calibrate_poses(E[np.r_[0:i, i + 1:n]], C[np.r_[0:i, i + 1:n]], setup) for i in range(n)]
        Xf, Yf = np.array([f.X for f in folds]), np.array([f.Y for f in folds])
        expected.append(jackknife_stability(u, Xf, Yf)[1].spread)
        raw.append(jackknife_stability(replace(u, cov_jackknife_excess=np.zeros((12, 12))), Xf, Yf)[1].spread)
    assert 0.65 < np.mean(expected) < 1.35, expected
    if raw_below is not None:
        assert np.mean(raw) < raw_below, raw


def test_many_views_are_estimated_from_an_even_subset():
    """Above ``MAX_VIEWS`` views the fit uses that many, evenly spread (its dense 6N x 6N matrices would need
    gigabytes at 1,000 views), and still finds the shared error of a wrong arm."""
    from handeyecal.refine.systematic import MAX_VIEWS

    _scene, E, C = _session(1, 0.3, 0.03, n=MAX_VIEWS + 40)
    r = calibrate_poses(E, C, "eye_in_hand")
    err = systematic_robot_error("eye_in_hand", r.X, r.Y, E, C)
    assert err.n_views == MAX_VIEWS
    assert err.present and np.all(np.isfinite(err.cov))
