"""The marginalised pose-level solver (``handeyecal.refine.posefast``), ``calibrate_poses``'s default in the plain
case: its linearisation, agreement with the block framework's optimum of the same model, coverage against the
simulator's truth, its advantage over the camera-noise-only model, and the subsampled start at large N."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

import handeyecal
import handeyecal.problem as problem
from handeyecal.refine import crlb_poses, point_covariance, refine_poses
from handeyecal.refine.blocks import State
from handeyecal.refine.posefast import SUBSAMPLE_VIEWS, _Views, _woodbury_inv, refine_poses_fast, start_subsample
from handeyecal.refine.posegraph import TrackerPoseBlock
from handeyecal.se3 import invert, se3_exp, se3_log
from handeyecal.simulate import NoiseModel, simulate_poses
from honesty import assert_calibrated, assert_coverage
from test_pose_eiv import binomial_bounds, sigmas

SETUPS = ("eye_in_hand", "eye_to_hand")
NOISE = NoiseModel(robot_rot_deg=0.03, robot_trans_mm=0.3, cam_rot_deg=0.05, cam_trans_mm=0.2)


@pytest.mark.parametrize("setup", SETUPS)
def test_views_linearisation_is_the_tracker_blocks(setup):
    """Errors and Jacobians of the written-out linearisation equal TrackerPoseBlock's (away from the optimum,
    large noise, so that the rotation errors' inverse Jacobians are far from the identity)."""
    ds = simulate_poses(setup, 25, NoiseModel(robot_rot_deg=0.5, robot_trans_mm=2, cam_rot_deg=0.5, cam_trans_mm=3),
                        rng=1)
    X = se3_exp(np.r_[0.01, 0.02, -0.01, 0.003, 0.002, 0.001]) @ ds.scene.X
    Y = se3_exp(np.r_[-0.02, 0.01, 0.015, -0.002, 0.004, 0.001]) @ ds.scene.Y
    v = _Views(setup, ds.T_base_ee, ds.T_cam_target, X, Y)
    lin = TrackerPoseBlock(ds.T_cam_target, None).linearize(State(setup, {"X": X, "Y": Y}, ds.T_base_ee,
                                                                   np.zeros((25, 6))))
    np.testing.assert_allclose(v.e, lin.r.reshape(25, 6), rtol=0, atol=1e-14)
    np.testing.assert_allclose(v.J[:, :, :6], lin.J["X"].reshape(25, 6, 6), rtol=0, atol=1e-11)
    np.testing.assert_allclose(v.J[:, :, 6:], lin.J["Y"].reshape(25, 6, 6), rtol=0, atol=1e-11)
    np.testing.assert_allclose(v.Jd, lin.J_flange.reshape(25, 6, 6), rtol=0, atol=1e-11)


def test_woodbury_inverse():
    rng = np.random.default_rng(0)
    d = rng.uniform(1e-6, 1e-4, 6)
    Jr = rng.normal(size=(50, 6, 3))
    S = np.diag(d) + 3e-6 * Jr @ np.swapaxes(Jr, 1, 2)
    np.testing.assert_allclose(_woodbury_inv(d, Jr, 3e-6) @ S, np.broadcast_to(np.eye(6), S.shape), atol=1e-9)


def _tangent_sigma_units(res_a, res_b):
    """X's and Y's difference between two results in units of ``res_b``'s standard errors (12,)."""
    d = np.r_[se3_log(res_a.X @ invert(res_b.X)), se3_log(res_a.Y @ invert(res_b.Y))]
    return d / np.sqrt(np.diag(res_b.uncertainty.cov))


def restricted_loglik(setup, E, C, res):
    """The restricted (REML) log-likelihood of a pose-level result's X, Y and noise scales under the model both
    solvers fit, written out independently of either (TrackerPoseBlock's linearisation at the recorded flange
    poses, dense algebra): ``-(sum log|S_i| + log|sum J_i^T S_i^-1 J_i| + sum e_i^T S_i^-1 e_i) / 2`` with
    ``S_i = diag(s_cam²) + s_r² J_d,i[:, :3] J_d,i[:, :3]^T``."""
    n = E.shape[0]
    lin = TrackerPoseBlock(C, None).linearize(State(setup, {"X": res.X, "Y": res.Y}, E, np.zeros((n, 6))))
    e = lin.r.reshape(n, 6)
    J = np.concatenate([lin.J["X"].reshape(n, 6, 6), lin.J["Y"].reshape(n, 6, 6)], axis=2)
    Jr = lin.J_flange.reshape(n, 6, 6)[:, :, :3]
    s_cam = np.r_[np.deg2rad(res.extra["sigma_cam_rotation_deg"]), 1e-3 * res.extra["sigma_cam_translation_mm"]]
    S = np.diag(s_cam**2) + res.sigma_robot_rotation_rad**2 * Jr @ np.swapaxes(Jr, 1, 2)
    W = np.linalg.inv(S)
    M = np.einsum("vai,vab,vbj->ij", J, W, J)
    return -0.5 * (np.linalg.slogdet(S)[1].sum() + np.linalg.slogdet(M)[1] + np.einsum("va,vab,vb->", e, W, e))


@pytest.mark.parametrize("setup", SETUPS)
@pytest.mark.parametrize("n_views", [8, 20])
def test_same_optimum_as_the_block_framework(setup, n_views):
    """The same model (per-axis camera noise, pooled below 10 views, robot rotation noise, Gaussian, no view
    tests, the same start), the robot noise 0.1 deg so that its split from the camera's is determined: the block
    framework (flange poses as nuisance parameters, Schur complement) and the marginalised solver agree on X and Y
    within 0.1 of a standard error and on the standard errors within 10 % (they differ by second-order terms in
    the flange noise: the block path linearises the chain at the flange posteriors, this one at the recorded
    poses), or, where the restricted likelihood has more than one maximum (eye-to-hand the robot's rotation noise
    is weakly separable from the camera's), the marginalised solver's is at least as high as the block path's.
    Six seeds each, at most one of them the second kind."""
    noise = NoiseModel(robot_rot_deg=0.1, robot_trans_mm=0.3, cam_rot_deg=0.05, cam_trans_mm=0.2)
    other_maximum = 0
    for seed in range(6):
        ds = simulate_poses(setup, n_views, noise, rng=40 + seed)
        rng = np.random.default_rng(seed)
        X0 = se3_exp(rng.normal(scale=[0.01] * 3 + [0.005] * 3)) @ ds.scene.X
        Y0 = se3_exp(rng.normal(scale=[0.01] * 3 + [0.005] * 3)) @ ds.scene.Y
        blk = refine_poses(ds.T_base_ee, ds.T_cam_target, setup, X0, Y0, robust_loss=None, reject_views=False,
                           ransac=False)
        fast = refine_poses_fast(ds.T_base_ee, ds.T_cam_target, setup, X0, Y0, robust=False, reject_views=False,
                                 ransac=False)
        assert fast.converged
        assert fast.extra["camera_components"] == blk.extra["camera_components"]
        cov = fast.uncertainty.cov  # the groups' shares add up to it
        np.testing.assert_allclose(fast.uncertainty.cov_shares.sum(axis=0), cov, rtol=0, atol=1e-6 * np.abs(cov).max())
        if np.abs(_tangent_sigma_units(fast, blk)).max() < 0.1:
            np.testing.assert_allclose(np.sqrt(np.diag(fast.uncertainty.cov)),
                                       np.sqrt(np.diag(blk.uncertainty.cov)), rtol=0.1)
            continue
        other_maximum += 1
        l_fast = restricted_loglik(setup, ds.T_base_ee, ds.T_cam_target, fast)
        l_blk = restricted_loglik(setup, ds.T_base_ee, ds.T_cam_target, blk)
        assert l_fast >= l_blk - 1e-6, (seed, l_fast, l_blk, _tangent_sigma_units(fast, blk))
    assert other_maximum <= 1


def test_default_path_is_the_marginalised_solver_and_keeps_the_result_fields():
    """``calibrate_poses``'s plain case runs refine.posefast; the block path (``PLAIN_SOLVER = "block"``) on the
    same data gives the same X within a fraction of its standard error and the same refinement keys."""
    ds = simulate_poses("eye_in_hand", 20, NOISE, rng=5)
    res = handeyecal.calibrate_poses(ds.T_base_ee, ds.T_cam_target, "eye_in_hand")
    problem.PLAIN_SOLVER = "block"
    try:
        blk = handeyecal.calibrate_poses(ds.T_base_ee, ds.T_cam_target, "eye_in_hand")
    finally:
        problem.PLAIN_SOLVER = "posefast"
    assert res.method == blk.method == "ml_poses"
    assert set(res.refinement) == set(blk.refinement)
    assert set(res.refinement["noise"]) == set(blk.refinement["noise"])
    assert res.refinement["camera_noise"]["model"] == blk.refinement["camera_noise"]["model"]
    assert res.refinement["noise"]["sigma_robot_translation_mm"] is None
    assert res.residual_rotation_deg.shape == blk.residual_rotation_deg.shape == (20,)
    assert set(res.candidates) == set(blk.candidates)
    # Huber (per view here, per row there) and the linearisation point differ: a fraction of a standard error
    assert np.abs(_tangent_sigma_units(res, blk)).max() < 0.3


# ----------------------------------------------------------------------------------------------------------------
# coverage and accuracy against the simulator's truth
# ----------------------------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def default_runs():
    """60 ``calibrate_poses`` defaults, both setups, 20 views, robot and camera noise: per run the Mahalanobis
    distance of the true (X, Y) and of X, and the 95 % region's verdict."""
    out = []
    for k, seed in enumerate(range(1300, 1360)):
        setup = SETUPS[k % 2]
        ds = simulate_poses(setup, 20, NOISE, rng=seed)
        u = handeyecal.calibrate_poses(ds.T_base_ee, ds.T_cam_target, setup).uncertainty
        out.append((u.mahalanobis2(ds.scene.X, ds.scene.Y), u.mahalanobis2(ds.scene.X),
                    bool(u.contains(ds.scene.X)), u.mahalanobis2(ds.scene.X) <= u.region_threshold(0.5)))
    return out


def test_default_covers_the_truth_two_sided(default_runs):
    """The pooled Mahalanobis statistics (X and Y, 12 dof; X, 6 dof) inside tests/honesty.py's two-sided bounds
    for 60 runs, and the truth inside the 95 % and the 50 % region as often as the binomial ranges for 60 runs
    allow (the 50 % level sees a covariance that is too large, which the 95 % level cannot with 60 runs)."""
    m2_xy, m2_x, inside95, inside50 = (np.array(c) for c in zip(*default_runs, strict=True))
    assert_calibrated(m2_xy, 12, what="X and Y")
    assert_calibrated(m2_x, 6, what="X")
    assert_coverage(inside95, 0.95, what="95 % region of X")
    lo, hi = binomial_bounds(inside50.size, 0.5)
    assert lo <= int(inside50.sum()) <= hi, (int(inside50.sum()), lo, hi)


def test_the_coverage_check_rejects_a_covariance_3x_off(default_runs):
    """The same runs with the covariance 3x too large or too small fail the pooled check: the test can fail."""
    m2_xy = np.array([r[0] for r in default_runs])
    for c in (3.0, 1.0 / 3.0):
        with pytest.raises(AssertionError, match="outside"):
            assert_calibrated(m2_xy / c, 12)


def _paired_errors(setup, noise, n_views, seeds, **kw):
    """Translation errors of X (mm) of the default model and of the camera-noise-only one (flange poses taken as
    exact), and the pose-level bound's mean squared translation error (mm²), per seed."""
    s_cam, s_rob = sigmas(noise)
    err, err_cam, bound = [], [], []
    for seed in seeds:
        ds = simulate_poses(setup, n_views, noise, rng=seed)
        res = refine_poses_fast(ds.T_base_ee, ds.T_cam_target, setup, reject_views=False, **kw)
        cam = refine_poses_fast(ds.T_base_ee, ds.T_cam_target, setup, reject_views=False, robot_noise=False, **kw)
        err.append(1e3 * np.linalg.norm(res.X[:3, 3] - ds.scene.X[:3, 3]))
        err_cam.append(1e3 * np.linalg.norm(cam.X[:3, 3] - ds.scene.X[:3, 3]))
        B = crlb_poses(ds.scene.T_base_ee, ds.scene.T_cam_target, setup, ds.scene.X, ds.scene.Y, s_rob,
                       sigma_cam=s_cam)[:6, :6]
        bound.append(1e6 * np.trace(point_covariance(B, ds.scene.X, np.zeros(3), "b")[0]))
    return np.square(err), np.square(err_cam), np.array(bound)


@pytest.mark.parametrize("setup", SETUPS)
def test_equal_noise_near_the_bound_and_no_worse_than_the_camera_noise_only_model(setup):
    """Equal robot and camera noise (0.05 deg / 0.5 mm), 15 views: the RMS translation error of X over 16 seeds
    within 1.1x the pose-level bound plus 3 of its sampling sds, and its mean squared error not above the
    camera-noise-only model's by more than 2 standard errors of the paired difference (measured over 64 seeds
    eye-in-hand: RMS 0.948 against 0.947 mm pooled, 0.969 against 0.988 per axis: at equal noise the robot's
    rotation noise, the part the camera-only model misses, is a small share of the error)."""
    noise = NoiseModel(robot_rot_deg=0.05, robot_trans_mm=0.5, cam_rot_deg=0.05, cam_trans_mm=0.5)
    e2, e2_cam, bound = _paired_errors(setup, noise, 15, range(800, 816))
    ratio = np.sqrt(e2.mean() / bound.mean())
    sd = ratio * 0.5 * e2.std() / (e2.mean() * np.sqrt(e2.size))
    assert ratio < 1.1 + 3.0 * sd, (ratio, sd)
    d = e2 - e2_cam
    assert d.mean() < 2.0 * d.std(ddof=1) / np.sqrt(d.size), (np.sqrt(e2.mean()), np.sqrt(e2_cam.mean()))


@pytest.mark.parametrize("setup", SETUPS)
def test_robot_rotation_noise_modelled_beats_the_camera_noise_only_model(setup):
    """Robot rotation noise dominant (0.1 deg / 0.05 mm against the camera's 0.01 deg / 0.1 mm), 20 views, 16
    seeds: the camera-only model takes the flange rotation's lever-arm errors for uncorrelated camera noise; the
    default's mean squared translation error is smaller by more than 2 standard errors of the paired difference
    (measured over 32 seeds: RMS 0.150 against 0.568 mm eye-in-hand, 0.183 against 0.307 eye-to-hand, 5.4 and
    4.8 standard errors), and within 1.1x the bound plus 3 of its sampling sds."""
    noise = NoiseModel(robot_rot_deg=0.1, robot_trans_mm=0.05, cam_rot_deg=0.01, cam_trans_mm=0.1)
    e2, e2_cam, bound = _paired_errors(setup, noise, 20, range(900, 916))
    d = e2 - e2_cam
    assert d.mean() < -2.0 * d.std(ddof=1) / np.sqrt(d.size), (np.sqrt(e2.mean()), np.sqrt(e2_cam.mean()))
    ratio = np.sqrt(e2.mean() / bound.mean())
    sd = ratio * 0.5 * e2.std() / (e2.mean() * np.sqrt(e2.size))
    assert ratio < 1.1 + 3.0 * sd, (ratio, sd)


# ----------------------------------------------------------------------------------------------------------------
# large N: the subsampled start, gross outliers
# ----------------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("setup", SETUPS)
def test_large_n_start_on_a_subsample_excludes_gross_views(setup):
    """400 views (above SUBSAMPLE_VIEWS, so RANSAC and the closed forms run on a subsample): 6 views with a wrong
    flange pose (3-6 deg, 1-3 cm), two of them inside the subsample, are excluded and no good view is (the view
    test at calibrate_poses's alpha 1e-9: 400 good views fail it with probability 4e-7), and the truth is inside
    the 99.9 % region of X and Y (chi-square, 12 dof: the scales' estimation error is negligible at 400 views)."""
    n = 400
    assert n > SUBSAMPLE_VIEWS
    ds = simulate_poses(setup, n, NOISE, rng=7)
    E = ds.T_base_ee.copy()
    sub = start_subsample(n)
    outside = np.setdiff1d(np.arange(n), sub)[[5, 60, 100, 160]]
    bad = np.sort(np.r_[0, 399, outside])  # 0 and 399 are in the evenly spaced subsample, the others not
    assert np.isin([0, 399], sub).all()
    rng = np.random.default_rng(3)
    for i in bad:
        w = rng.normal(size=3)
        w *= np.deg2rad(rng.uniform(3, 6)) / np.linalg.norm(w)
        v = rng.normal(size=3)
        v *= rng.uniform(0.01, 0.03) / np.linalg.norm(v)
        E[i] = E[i] @ se3_exp(np.r_[w, v])
    res = handeyecal.calibrate_poses(E, ds.T_cam_target, setup)
    assert sorted(res.refinement["excluded_views"]) == bad.tolist()
    u = res.uncertainty
    assert u.mahalanobis2(ds.scene.X, ds.scene.Y) <= stats.chi2.ppf(0.999, 12)
    # the same views without the wrong ones in the subsample: its closed form fits every view of it, RANSAC's
    # minimal sets are skipped, and the four wrong views outside it are still found
    E[[0, 399]] = ds.T_base_ee[[0, 399]]
    fast = refine_poses_fast(E, ds.T_cam_target, setup, alpha=1e-9,
                             closed_form=handeyecal.calibrate_poses(E[sub], ds.T_cam_target[sub], setup,
                                                                    method="closed_form"))
    assert fast.ransac.n_samples == 0
    assert list(fast.views.excluded) == outside.tolist()
    assert fast.uncertainty.mahalanobis2(ds.scene.X, ds.scene.Y) <= stats.chi2.ppf(0.999, 12)
