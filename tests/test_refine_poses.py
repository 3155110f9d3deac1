"""Pose-level maximum-likelihood refinement (AX = YB on SE(3)) and RANSAC over views, against simulator truth."""

from __future__ import annotations

import numpy as np
import pytest

from handeyecal.camera import CameraModel
from handeyecal.errors import DegenerateDataError, InvalidInputError
from handeyecal.refine import ransac_views, refine_poses, tangent_error
from handeyecal.refine.posegraph import _PoseModel, decoupled_covariance, pnp_covariance
from handeyecal.refine.robust import best_closed_form
from handeyecal.se3 import invert, se3_exp, skew, so3_exp, so3_log, transform_points, translation_distance
from handeyecal.simulate import NoiseModel, simulate_poses
from handeyecal.simulate.poses import perturb_camera
from handeyecal.targets import TargetSpec
from test_refine_reprojection import dense_jacobian, fd_jacobian

SETUPS = ("eye_in_hand", "eye_to_hand")
NOISE = NoiseModel(robot_rot_deg=0.02, robot_trans_mm=0.1, cam_rot_deg=0.05, cam_trans_mm=0.2)


def start(ds, seed=0):
    rng = np.random.default_rng(seed + 50)
    s = [0.01] * 3 + [0.005] * 3
    return se3_exp(rng.normal(scale=s)) @ ds.scene.X, se3_exp(rng.normal(scale=s)) @ ds.scene.Y


def true_cov_left(ds, noise=NOISE):
    """The simulator's camera noise (decoupled: camera axes, about the target origin) in the left tangent."""
    rs = np.deg2rad(noise.cam_rot_deg) * np.array([1.0, 1.0, noise.cam_roll_factor])
    ts = 1e-3 * noise.cam_trans_mm * np.array([1.0, 1.0, noise.cam_depth_factor])
    dec = np.diag(np.r_[rs**2, ts**2])
    n = ds.T_cam_target.shape[0]
    Minv = np.tile(np.eye(6), (n, 1, 1))
    Minv[:, 3:, :3] = skew(ds.T_cam_target[:, :3, 3])
    return Minv @ dec @ np.swapaxes(Minv, 1, 2)


@pytest.mark.parametrize("setup", SETUPS)
@pytest.mark.parametrize("with_cov", [False, True])
@pytest.mark.parametrize("robot_free", [True, False])
def test_pose_model_jacobian_matches_finite_differences(setup, with_cov, robot_free):
    ds = simulate_poses(setup, 5, NoiseModel(cam_rot_deg=0.5, cam_trans_mm=2.0), rng=1)
    L_inv = np.linalg.inv(np.linalg.cholesky(decoupled_covariance(true_cov_left(ds), ds.T_cam_target))) \
        if with_cov else None
    model = _PoseModel(setup, ds.T_base_ee, ds.T_cam_target, ds.scene.X, ds.scene.Y, L_inv, robot_free)
    x = np.random.default_rng(2).normal(size=model.n_params) * 1e-2
    J, J_fd = dense_jacobian(model, x), fd_jacobian(model, x)
    assert np.max(np.abs(J - J_fd).max(axis=0) / (np.abs(J_fd).max(axis=0) + 1e-12)) < 1e-6


def test_decoupled_covariance_matches_sampling():
    rng = np.random.default_rng(3)
    C = se3_exp(np.array([0.3, -0.2, 0.1, 0.05, -0.02, 0.5]))[None]
    A = rng.normal(size=(6, 6)) * np.r_[[1e-3] * 3, [1e-3] * 3][:, None]
    cov = A @ A.T
    xi = rng.multivariate_normal(np.zeros(6), cov, size=50000)
    Cm = se3_exp(xi) @ C[0]
    e = np.concatenate([so3_log(Cm[:, :3, :3] @ C[0, :3, :3].T), Cm[:, :3, 3] - C[0, :3, 3]], axis=1)
    np.testing.assert_allclose(decoupled_covariance(cov[None], C)[0], np.cov(e.T), rtol=0.05,
                               atol=0.02 * np.abs(cov).max())


def test_pnp_covariance_matches_repeated_pnp():
    cv2 = pytest.importorskip("cv2")
    cam = CameraModel(K=np.array([[1100.0, 0, 960], [0, 1100, 600], [0, 0, 1]]), dist=np.zeros(5))
    P = TargetSpec("chessboard", 9, 6, 0.025).object_points()
    C = se3_exp(np.array([0.3, -0.2, 0.1, -0.1, -0.05, 0.5]))
    uv = cam.project(transform_points(C, P))
    rng = np.random.default_rng(4)
    xis = []
    for _ in range(400):
        noisy = uv + rng.normal(scale=0.5, size=uv.shape)
        ok, rvec, tvec = cv2.solvePnP(P, noisy, cam.K, cam.dist, flags=cv2.SOLVEPNP_ITERATIVE)
        assert ok
        Ce = np.eye(4)
        Ce[:3, :3] = so3_exp(rvec.ravel())
        Ce[:3, 3] = tvec.ravel()
        xis.append(tangent_error(Ce, C))
    emp = np.cov(np.array(xis).T)
    pred = pnp_covariance(C, P, cam, 0.5)
    np.testing.assert_allclose(np.sqrt(np.diag(pred)), np.sqrt(np.diag(emp)), rtol=0.15)


@pytest.mark.parametrize("setup", SETUPS)
def test_noise_free_poses_are_recovered_exactly(setup):
    ds = simulate_poses(setup, 10, rng=5)
    X0, Y0 = start(ds, 5)
    res = refine_poses(ds.T_base_ee, ds.T_cam_target, setup, X0, Y0, ransac=False)
    assert np.abs(tangent_error(res.X, ds.scene.X)).max() < 1e-9
    assert np.abs(tangent_error(res.Y, ds.scene.Y)).max() < 1e-9


@pytest.mark.parametrize("setup", SETUPS)
def test_per_axis_camera_noise_is_estimated(setup):
    ds = simulate_poses(setup, 30, NOISE, rng=6)
    X0, Y0 = start(ds, 6)
    res = refine_poses(ds.T_base_ee, ds.T_cam_target, setup, X0, Y0, ransac=False)
    # the robot noise is modelled (errors in variables); only its translation part, which is not separable from
    # the camera's (isotropic in every view), is absorbed into the camera translation components
    assert not res.extra["robot_noise_absorbed"] and res.extra["robot_translation_absorbed"]
    cam_t = res.extra["sigma_cam_translation_mm"]
    # depth is the worst-determined axis (simulated 0.8 mm against 0.2 mm lateral; the absorbed robot
    # translation noise, 0.1 mm, adds to every axis)
    assert cam_t[2] > 1.5 * max(cam_t[0], cam_t[1])
    assert cam_t[2] == pytest.approx(0.8, rel=0.35)
    assert res.extra["sigma_cam_rotation_deg"][2] < 0.6 * res.extra["sigma_cam_rotation_deg"][0]  # roll: 0.3x
    assert res.uncertainty.mahalanobis2(ds.scene.X) < res.uncertainty.region_threshold(0.999)


@pytest.mark.parametrize("setup", SETUPS)
def test_given_camera_covariances_get_a_unit_variance_factor(setup):
    ds = simulate_poses(setup, 25, NOISE, rng=7)
    X0, Y0 = start(ds, 7)
    res = refine_poses(ds.T_base_ee, ds.T_cam_target, setup, X0, Y0, cov_cam=true_cov_left(ds), ransac=False)
    assert not res.extra["robot_noise_absorbed"]
    assert res.extra["cam_variance_factor"] == pytest.approx(1.0, abs=0.5)
    assert res.sigma_robot_rotation_deg == pytest.approx(0.02, rel=0.6)
    assert res.uncertainty.mahalanobis2(ds.scene.X) < res.uncertainty.region_threshold(0.999)
    # fully known noise: the covariance is used as it is
    known = refine_poses(ds.T_base_ee, ds.T_cam_target, setup, X0, Y0, cov_cam=true_cov_left(ds),
                         sigma_robot=(np.deg2rad(0.02), 1e-4), estimate_noise=False, ransac=False)
    assert not known.uncertainty.noise_estimated


@pytest.mark.parametrize("setup", SETUPS)
def test_refinement_beats_the_closed_forms(setup):
    errs_ml, errs_cf = [], []
    for seed in range(8):
        ds = simulate_poses(setup, 20, NOISE, rng=100 + seed)
        cf = best_closed_form(ds.T_base_ee, ds.T_cam_target, setup)
        res = refine_poses(ds.T_base_ee, ds.T_cam_target, setup, cf.X, cf.Y, ransac=False)
        errs_ml.append(translation_distance(res.X, ds.scene.X))
        errs_cf.append(translation_distance(cf.X, ds.scene.X))
    assert np.median(errs_ml) < np.median(errs_cf)


@pytest.mark.parametrize("setup", SETUPS)
@pytest.mark.parametrize("fraction", [0.2, 0.4])
def test_ransac_and_view_tests_remove_wrong_poses(setup, fraction):
    noise = NoiseModel(robot_rot_deg=0.02, robot_trans_mm=0.1, cam_rot_deg=0.05, cam_trans_mm=0.2,
                       outlier_fraction=fraction)
    ds = simulate_poses(setup, 25, noise, rng=8)
    res = refine_poses(ds.T_base_ee, ds.T_cam_target, setup)
    assert res.ransac is not None
    excluded = np.zeros(25, bool)
    excluded[list(res.views.excluded)] = True
    assert excluded[ds.outliers].all()
    # at most one good view lost (measured false-exclusion rate of the default noise model: 0.45% per view)
    assert np.sum(excluded & ~ds.outliers) <= 1
    for i in res.views.excluded:
        assert "robot pose disagrees" in res.views.reason[i]
    e = tangent_error(res.X, ds.scene.X)
    assert np.all(np.abs(e) < 4.0 * np.sqrt(np.diag(res.uncertainty.cov_X)))
    # the closed forms on the same data are far off: 20 of the refinement's sigmas
    cf = best_closed_form(ds.T_base_ee, ds.T_cam_target, setup)
    assert translation_distance(cf.X, ds.scene.X) > 20e-3 * np.linalg.norm(res.uncertainty.sigma_translation_mm())


def test_ransac_result_and_errors():
    ds = simulate_poses("eye_in_hand", 12, NoiseModel(outlier_fraction=0.25, robot_rot_deg=0.01), rng=9)
    rr = ransac_views(ds.T_base_ee, ds.T_cam_target, "eye_in_hand")
    assert (~rr.inliers == ds.outliers).all()
    assert rr.n_samples >= 30
    with pytest.raises(DegenerateDataError, match="at least 4 views"):
        ransac_views(ds.T_base_ee[:3], ds.T_cam_target[:3], "eye_in_hand")


def test_noise_fixed_far_below_the_datas_says_so():
    """The camera covariances and robot noise given as 1 % of the simulated ones: no view passes its test; the
    error says the noise was fixed and names views with their evidence."""
    ds = simulate_poses("eye_in_hand", 10, NOISE, rng=12)
    with pytest.raises(DegenerateDataError) as info:
        refine_poses(ds.T_base_ee, ds.T_cam_target, "eye_in_hand", *start(ds, 12), cov_cam=1e-4 * true_cov_left(ds),
                     sigma_robot=(np.deg2rad(2e-4), 1e-6), estimate_noise=False)
    msg = str(info.value)
    assert "of 10 views are consistent" in msg and "noise was fixed at sigma_robot" in msg, msg
    assert "robot pose disagrees with the target pose" in msg and "\n" not in msg, msg


def test_bad_inputs_raise_clear_errors():
    ds = simulate_poses("eye_to_hand", 6, NOISE, rng=10)
    X0, Y0 = start(ds, 10)
    with pytest.raises(InvalidInputError, match="T_base_ee has 6 poses but T_cam_target has 5"):
        refine_poses(ds.T_base_ee, ds.T_cam_target[:5], "eye_to_hand", X0, Y0)
    cov = true_cov_left(ds)
    with pytest.raises(InvalidInputError, match=r"cov_cam: expected a finite \(6, 6, 6\)"):
        refine_poses(ds.T_base_ee, ds.T_cam_target, "eye_to_hand", X0, Y0, cov_cam=cov[:5])
    bad = cov.copy()
    bad[3] = -bad[3]
    with pytest.raises(InvalidInputError, match=r"cov_cam\[3\]: not positive definite"):
        refine_poses(ds.T_base_ee, ds.T_cam_target, "eye_to_hand", X0, Y0, cov_cam=bad)
    asym = cov.copy()
    asym[2, 0, 1] += 1.0
    with pytest.raises(InvalidInputError, match=r"cov_cam\[2\]: not symmetric"):
        refine_poses(ds.T_base_ee, ds.T_cam_target, "eye_to_hand", X0, Y0, cov_cam=asym)
    with pytest.raises(InvalidInputError, match="needs both cov_cam and sigma_robot"):
        refine_poses(ds.T_base_ee, ds.T_cam_target, "eye_to_hand", X0, Y0, estimate_noise=False)
    with pytest.raises(DegenerateDataError, match="only 2 views"):
        refine_poses(ds.T_base_ee[:2], ds.T_cam_target[:2], "eye_to_hand", X0, Y0)
    with pytest.raises(InvalidInputError, match="sigma_robot"):
        refine_poses(ds.T_base_ee, ds.T_cam_target, "eye_to_hand", X0, Y0, sigma_robot=(0.0, 1e-4))
    ds = simulate_poses("eye_to_hand", 12, NOISE, rng=10)
    flipped = ds.T_cam_target.copy()
    flipped[0] = invert(flipped[0])  # still a valid transform: accepted, and reported as an outlier view
    res = refine_poses(ds.T_base_ee, flipped, "eye_to_hand")
    assert res.views.excluded == (0,)
    assert res.extra["camera_components"] == "per_axis"
    small = refine_poses(ds.T_base_ee[1:8], ds.T_cam_target[1:8], "eye_to_hand")
    assert small.extra["camera_components"] == "pooled"
    assert small.views.used.all()


def test_camera_noise_covariance_from_the_simulator_is_what_perturb_camera_draws():
    # the test helper true_cov_left matches the simulator's camera noise (so the test above is meaningful)
    ds = simulate_poses("eye_in_hand", 1, rng=11)
    rng = np.random.default_rng(12)
    C = np.repeat(ds.T_cam_target, 20000, axis=0)
    Cm = perturb_camera(C, NOISE, rng)
    xi = tangent_error(Cm, C)
    Li = np.linalg.inv(np.linalg.cholesky(true_cov_left(ds)[0]))
    np.testing.assert_allclose(Li @ np.cov(xi.T) @ Li.T, np.eye(6), atol=0.04)  # whitened: the identity
