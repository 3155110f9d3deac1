"""Joint reprojection refinement: Jacobians against finite differences, exact recovery, noise estimation, robustness.

Ground truth comes from the simulator (``handeyecal.simulate.make_scene``) and exact projection of a 9 x 6
chessboard through ``CameraModel.project``, with Gaussian pixel noise and robot noise added.
"""

from __future__ import annotations

import time

import numpy as np
import pytest

from handeyecal.camera import CameraModel
from handeyecal.errors import DegenerateDataError, InvalidInputError
from handeyecal.refine import CornerObservations, crlb_reprojection, refine_reprojection, tangent_error
from handeyecal.refine.reprojection import VIEW_DOF, _Intrinsics, _ReprojectionModel, se3_left_jacobian
from handeyecal.se3 import rotation_distance, se3_exp, transform_points, translation_distance
from handeyecal.simulate import make_scene
from handeyecal.simulate.poses import perturb_robot
from handeyecal.targets import TargetSpec

SETUPS = ("eye_in_hand", "eye_to_hand")
CAM = CameraModel(
    K=np.array([[1100.0, 0.0, 960.0], [0.0, 1100.0, 600.0], [0.0, 0.0, 1.0]]),
    dist=np.array([-0.12, 0.08, 4e-4, -3e-4, -0.01]),
    width=1920,
    height=1200,
)
CAMERAS = {
    "radtan5": CAM,
    "rational8": CameraModel(K=CAM.K, dist=[-0.1, 0.05, 1e-3, -1e-3, 0.01, 0.02, -0.01, 0.005]),
    "fisheye": CameraModel(K=CAM.K, dist=[0.05, -0.01, 0.003, -0.001], model="fisheye"),
}
BOARD = TargetSpec("chessboard", 9, 6, 0.025).object_points()
ROBOT = (np.deg2rad(0.02), 1e-4)


def simulate(setup, n_views=15, sigma_px=0.3, robot=(0.02, 0.1), seed=0, camera=CAM):
    """A scene, its corner observations (Gaussian pixel noise) and the recorded (noisy) flange poses."""
    rng = np.random.default_rng(seed)
    scene = make_scene(setup, n_views, rng=rng)
    uv = camera.project(transform_points(scene.T_cam_target, BOARD[None]))
    uv = uv + rng.normal(scale=sigma_px, size=uv.shape)
    obs = CornerObservations(np.repeat(np.arange(n_views), len(BOARD)), np.tile(BOARD, (n_views, 1)),
                             uv.reshape(-1, 2))
    return scene, obs, perturb_robot(scene.T_base_ee, robot[0], robot[1], rng)


def start(scene, seed=0, rot=0.01, trans=0.005):
    """A start (X0, Y0) off the truth by about a degree and a few millimetres."""
    rng = np.random.default_rng(seed + 100)
    scale = [rot] * 3 + [trans] * 3
    return se3_exp(rng.normal(scale=scale)) @ scene.X, se3_exp(rng.normal(scale=scale)) @ scene.Y


def dense_jacobian(model, x):
    """The model's analytic Jacobian at x as one dense (m, n_params) matrix (global columns, then 6 per view)."""
    _, Jg, Jl = model.evaluate(x)
    J = np.zeros((model.m, model.n_params))
    J[:, : model.ng] = Jg
    if Jl is not None:
        cols = model.ng + 6 * model.row_view[:, None] + np.arange(6)
        np.put_along_axis(J, cols, Jl, axis=1)
    return J


def fd_jacobian(model, x, step=lambda j: 1e-6):
    """Central finite differences of the model's residuals at x, (m, n_params); ``step(j)`` for parameter j."""
    J = np.empty((model.m, model.n_params))
    for j in range(model.n_params):
        e = np.zeros(model.n_params)
        e[j] = step(j)
        J[:, j] = (model.evaluate(x + e)[0] - model.evaluate(x - e)[0]) / (2 * e[j])
    return J


# ------------------------------------------------------------------------------------------------------------
# Jacobians
# ------------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("xi", [np.array([0.3, -1.2, 0.7, 0.1, 0.2, -0.3]), np.array([1e-5, 2e-5, -1e-5, 0.1, 0, 0]),
                                np.array([0.0, 0.0, 3.0, 0.5, -0.2, 0.1])])
def test_se3_left_jacobian_matches_finite_differences(xi):
    # exp(xi + delta) = exp(J_l(xi) delta) exp(xi) to first order; check column by column with central differences
    h = 1e-6
    Jl = se3_left_jacobian(xi)
    for k in range(6):
        d = np.zeros(6)
        d[k] = h
        from handeyecal.se3 import se3_log

        col = (se3_log(se3_exp(xi + d) @ se3_exp(-xi)) - se3_log(se3_exp(xi - d) @ se3_exp(-xi))) / (2 * h)
        np.testing.assert_allclose(Jl[:, k], col, atol=1e-8)


@pytest.mark.parametrize("name", sorted(CAMERAS))
def test_projection_and_its_jacobians(name):
    cam = CAMERAS[name]
    intr = _Intrinsics.from_camera(cam)
    rng = np.random.default_rng(1)
    p = rng.normal(size=(40, 3)) * [0.2, 0.15, 0.1] + [0.0, 0.0, 0.6]
    p[0] = [0.0, 0.0, 0.5]  # on the optical axis (fisheye's series branch)
    uv, Jp, Jt = intr.project(p, want_theta=True)
    np.testing.assert_allclose(uv, cam.project(p), atol=1e-9)
    h = 1e-7
    Jp_fd = np.stack([(intr.project(p + h * e)[0] - intr.project(p - h * e)[0]) / (2 * h) for e in np.eye(3)], -1)
    np.testing.assert_allclose(Jp, Jp_fd, rtol=1e-6, atol=1e-4)
    cols = []
    for e in np.eye(intr.theta.size):
        up = intr.with_theta(intr.theta + h * e).project(p)[0]
        dn = intr.with_theta(intr.theta - h * e).project(p)[0]
        cols.append((up - dn) / (2 * h))
    np.testing.assert_allclose(Jt, np.stack(cols, -1), rtol=1e-6, atol=1e-4)


@pytest.mark.parametrize("setup", SETUPS)
@pytest.mark.parametrize("name", sorted(CAMERAS))
@pytest.mark.parametrize("scale_free", [False, True])
def test_model_jacobian_matches_finite_differences(setup, name, scale_free):
    cam = CAMERAS[name]
    scene, obs, E = simulate(setup, n_views=4, seed=2, camera=cam)
    intr = _Intrinsics.from_camera(cam)
    free = np.arange(intr.theta.size)
    model = _ReprojectionModel(setup, obs.xyz_target, obs.uv, obs.view, E, intr, free, scene.X, scene.Y, True,
                               scale_free, 1.07)
    rng = np.random.default_rng(3)
    x = rng.normal(size=model.n_params) * 1e-2  # away from the reference: exercises the exp chain rule
    x[12 : 12 + free.size] = 0.0
    J = dense_jacobian(model, x)
    J_fd = fd_jacobian(model, x, lambda j: 1e-6 if not 12 <= j < 12 + free.size
                       else 1e-4 * max(1.0, abs(intr.theta[free[j - 12]])))
    scale = np.abs(J_fd).max(axis=0) + 1e-12
    assert np.max(np.abs(J - J_fd).max(axis=0) / scale) < 5e-6


@pytest.mark.parametrize("setup", SETUPS)
def test_recentred_jacobian_is_the_derivative_after_recentring(setup):
    scene, obs, E = simulate(setup, n_views=3, seed=4)
    intr = _Intrinsics.from_camera(CAM)
    model = _ReprojectionModel(setup, obs.xyz_target, obs.uv, obs.view, E, intr, np.zeros(0, np.intp),
                               scene.X, scene.Y, True, True, 0.95)
    x = np.random.default_rng(5).normal(size=model.n_params) * 1e-2
    _, Jg_rec, _ = model.evaluate(x, recentred=True)
    x0 = model.recentre(x)
    _, Jg0, _ = model.evaluate(x0)
    np.testing.assert_allclose(Jg_rec, Jg0, atol=1e-12)


# ------------------------------------------------------------------------------------------------------------
# exact recovery and accuracy
# ------------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("setup", SETUPS)
@pytest.mark.parametrize("name", ["radtan5", "fisheye"])
def test_noise_free_data_is_recovered_exactly(setup, name):
    cam = CAMERAS[name]
    scene, obs, _ = simulate(setup, n_views=8, sigma_px=0.0, seed=6, camera=cam)
    X0, Y0 = start(scene, 6)
    res = refine_reprojection(obs, scene.T_base_ee, cam, setup, X0, Y0)
    assert np.rad2deg(rotation_distance(res.X, scene.X)) < 1e-8
    assert translation_distance(res.X, scene.X) < 1e-9
    assert translation_distance(res.Y, scene.Y) < 1e-9
    assert res.reprojection_rms_px < 1e-6
    assert res.views.used.all()


@pytest.mark.parametrize("setup", SETUPS)
def test_noise_scales_are_estimated_and_error_is_within_the_reported_uncertainty(setup):
    scene, obs, E = simulate(setup, n_views=20, sigma_px=0.4, robot=(0.03, 0.15), seed=7)
    X0, Y0 = start(scene, 7)
    res = refine_reprojection(obs, E, CAM, setup, X0, Y0)
    assert res.converged
    assert res.sigma_px == pytest.approx(0.4, rel=0.05)  # 2,000 redundant pixel residuals
    assert res.sigma_robot_rotation_deg == pytest.approx(0.03, rel=0.4)  # a few dozen robot residuals
    assert res.sigma_robot_translation_mm == pytest.approx(0.15, rel=0.5)
    # the true X is inside the reported 99.9% region, and the per-axis sigmas are of the right size
    assert res.uncertainty.mahalanobis2(scene.X) < res.uncertainty.region_threshold(0.999)
    e = tangent_error(res.X, scene.X)
    assert np.all(np.abs(e) < 4.5 * np.sqrt(np.diag(res.uncertainty.cov_X)))
    # alpha = 1e-3 per view; in the eye-in-hand seed one flange pose is a genuine 4-sigma draw of the simulator
    assert len(res.views.excluded) <= 1
    assert res.redundancy["corners"] > 1500
    # two-sided: the reported covariance is within a factor 2.2 of the Cramer-Rao bound at the true noise (on the
    # views used), in every direction of (X, Y); measured generalized eigenvalues 0.57-1.40 (the robot noise is
    # estimated from a few dozen residuals: 0.020-0.023 deg for 0.03). Twice or half the covariance fails.
    from scipy.linalg import eigh

    keep = res.views.used[obs.view]
    renum = np.cumsum(res.views.used) - 1
    used_obs = CornerObservations(renum[obs.view[keep]], obs.xyz_target[keep], obs.uv[keep])
    crlb = crlb_reprojection(used_obs, scene.T_base_ee[res.views.used], CAM, setup, scene.X, scene.Y, 0.4,
                             (np.deg2rad(0.03), 0.15e-3))
    ratio = eigh(res.uncertainty.cov, crlb, eigvals_only=True)
    assert 0.45 < ratio.min() and ratio.max() < 2.2, ratio


@pytest.mark.parametrize("setup", SETUPS)
def test_a_fold_started_from_the_full_fit_reaches_the_cold_folds_optimum(setup):
    # the pipeline's leave-one-out folds start from the full fit: its X, Y, noise scales and flange corrections
    scene, obs, E = simulate(setup, n_views=14, sigma_px=0.3, robot=(0.03, 0.15), seed=3)
    X0, Y0 = start(scene, 3)
    full = refine_reprojection(obs, E, CAM, setup, X0, Y0, view_dof=VIEW_DOF, reject_views=False)
    keep = np.arange(14) != 5
    sel = keep[obs.view]
    fold_obs = CornerObservations(np.cumsum(keep)[obs.view[sel]] - 1, obs.xyz_target[sel], obs.uv[sel])
    kw = dict(view_dof=VIEW_DOF, reject_views=False)
    cold = refine_reprojection(fold_obs, E[keep], CAM, setup, full.X, full.Y, **kw)
    noise = (full.sigma_px, full.sigma_robot_rotation_rad, full.sigma_robot_translation_m)
    warm = refine_reprojection(fold_obs, E[keep], CAM, setup, full.X, full.Y, **kw, noise_start=noise,
                               T_base_ee_start=full.T_base_ee[keep])
    assert cold.converged and warm.converged
    assert warm.n_vce_iterations < cold.n_vce_iterations
    # the same optimum to well within the solver's tolerance on the scales (1e-3): X and Y to 1e-3 of their sigma
    sd = np.sqrt(np.diag(cold.uncertainty.cov))
    assert np.all(np.abs(tangent_error(warm.X, cold.X)) < 1e-3 * sd[:6])
    assert np.all(np.abs(tangent_error(warm.Y, cold.Y)) < 1e-3 * sd[6:])
    assert warm.sigma_px == pytest.approx(cold.sigma_px, rel=1e-3)
    assert warm.sigma_robot_rotation_rad == pytest.approx(cold.sigma_robot_rotation_rad, rel=2e-3)
    assert warm.sigma_robot_translation_m == pytest.approx(cold.sigma_robot_translation_m, rel=2e-3)
    np.testing.assert_allclose(warm.uncertainty.cov, cold.uncertainty.cov, rtol=5e-3, atol=1e-3 * sd.min() ** 2)


@pytest.mark.parametrize("setup", SETUPS)
def test_modelling_robot_noise_beats_taking_robot_poses_as_exact(setup):
    # the documented motivation for the default: over a few seeds, the median error of X is smaller
    errs_model, errs_exact = [], []
    for seed in range(5):
        scene, obs, E = simulate(setup, n_views=15, sigma_px=0.1, robot=(0.02, 0.1), seed=20 + seed)
        X0, Y0 = start(scene, seed)
        full = refine_reprojection(obs, E, CAM, setup, X0, Y0, reject_views=False)
        exact = refine_reprojection(obs, E, CAM, setup, X0, Y0, sigma_robot=(0.0, 0.0), reject_views=False)
        errs_model.append(translation_distance(full.X, scene.X))
        errs_exact.append(translation_distance(exact.X, scene.X))
    assert np.median(errs_model) < 0.7 * np.median(errs_exact)


@pytest.mark.parametrize("setup", SETUPS)
def test_fixed_noise_scales_at_the_truth_give_the_crlb_as_covariance(setup):
    # at noise-free data started at the truth, the reported covariance is the inverse Fisher information there
    scene, obs, _ = simulate(setup, n_views=10, sigma_px=0.0, seed=8)
    res = refine_reprojection(obs, scene.T_base_ee, CAM, setup, scene.X, scene.Y, sigma_px=0.3,
                              sigma_robot=ROBOT, estimate_noise=False, robust_loss=None)
    crlb = crlb_reprojection(obs, scene.T_base_ee, CAM, setup, scene.X, scene.Y, 0.3, ROBOT)
    np.testing.assert_allclose(res.uncertainty.cov, crlb, rtol=1e-6, atol=1e-18)
    assert not res.uncertainty.noise_estimated


@pytest.mark.parametrize("setup", SETUPS)
def test_scipy_least_squares_reaches_the_same_optimum(setup):
    from handeyecal.refine.reprojection import _adjust

    scene, obs, E = simulate(setup, n_views=6, seed=9)
    intr = _Intrinsics.from_camera(CAM)
    X0, Y0 = start(scene, 9)
    sols = {}
    costs = {}
    for solver in ("schur", "scipy"):
        model = _ReprojectionModel(setup, obs.xyz_target, obs.uv, obs.view, E, intr, np.zeros(0, np.intp), X0, Y0,
                                   True)
        st = _adjust(model, np.zeros(model.n_params), np.array([0.3, *ROBOT]), np.zeros(3, bool),
                     np.full(3, 1e-9), None, np.zeros(model.m, bool), solver=solver)
        sols[solver] = model.unpack(st.x)
        costs[solver] = float(np.sum(st.residuals**2))
        sigma = np.sqrt(np.diag(st.cov.gg))
    # the same minimum: equal costs, and the solutions agree to a tiny fraction of their uncertainty
    assert costs["schur"] <= costs["scipy"] * (1 + 1e-10)
    assert costs["scipy"] <= costs["schur"] * (1 + 1e-8)
    for k, (a, b) in enumerate(zip(sols["schur"][:2], sols["scipy"][:2], strict=True)):
        assert np.all(np.abs(tangent_error(a, b)) < 1e-3 * sigma[6 * k : 6 * k + 6])


@pytest.mark.parametrize("setup", SETUPS)
def test_extrapolated_iteration_stops_closer_to_the_fixed_point_in_fewer_iterations(setup, monkeypatch):
    # With the Student-t view blocks and every noise scale estimated, the joint iteration converges linearly (EM on
    # the scales, IRLS on the parameters); the extrapolation (solver._Extrapolation) adds the remaining steps along
    # the slow direction. Reference: the plain iteration run to a tolerance 1e-3 times the default's.
    from handeyecal.refine import solver
    from handeyecal.refine.robust import RobustLoss

    scene, obs, E = simulate(setup, n_views=8, sigma_px=0.3, robot=(0.03, 0.15), seed=21)
    X0, Y0 = start(scene, 21)
    intr = _Intrinsics.from_camera(CAM)

    def run(extrapolate):
        model = _ReprojectionModel(setup, obs.xyz_target, obs.uv, obs.view, E, intr, np.zeros(0, np.intp), X0, Y0,
                                   True, view_dof=VIEW_DOF)
        st = solver.solve(model, np.zeros(model.n_params), np.array([0.5, np.deg2rad(0.05), 2e-4]),
                          np.ones(3, bool), np.array([1e-6, 1e-7, 1e-8]), RobustLoss(), extrapolate=extrapolate)
        return model.unpack(st.x)[:2], st

    plain, st_plain = run(False)
    fast, st_fast = run(True)
    monkeypatch.setattr(solver, "VCE_STEP_SE", 1e-6)
    monkeypatch.setitem(solver.adjust.__kwdefaults__, "vce_tol", 1e-9)
    monkeypatch.setitem(solver.adjust.__kwdefaults__, "max_iter", 5000)
    ref, st_ref = run(False)
    assert st_plain.converged and st_fast.converged and st_ref.converged
    assert st_fast.n_iter < st_plain.n_iter
    sd = np.sqrt(np.diag(st_ref.cov.gg))[:12]

    def dist(sol):  # largest tangent component of (X, Y) from the reference, in the reference's sigmas
        return max(np.max(np.abs(tangent_error(a, b)) / sd[6 * k : 6 * k + 6])
                   for k, (a, b) in enumerate(zip(sol, ref, strict=True)))

    # the plain iteration stops within a few 1e-3 sigma of its fixed point; the extrapolated one within 1e-3
    assert dist(fast) < 1e-3
    assert dist(fast) <= dist(plain) + 1e-4
    np.testing.assert_allclose(st_fast.scales, st_ref.scales, rtol=1e-3)
    # and the fixed point is the estimate the other tests check against the truth: X within 4.5 sigma of it
    assert np.all(np.abs(tangent_error(ref[0], scene.X)) < 4.5 * sd[:6])


@pytest.mark.parametrize("setup", SETUPS)
def test_intrinsics_are_refined_jointly(setup):
    scene, obs, E = simulate(setup, n_views=20, sigma_px=0.2, seed=10)
    K = CAM.K.copy()
    K[0, 0] += 8.0
    K[1, 1] -= 6.0
    K[0, 2] += 4.0
    wrong = CameraModel(K=K, dist=CAM.dist * [0.8, 1.2, 1.0, 1.0, 1.0], width=CAM.width, height=CAM.height)
    X0, Y0 = start(scene, 10)
    res = refine_reprojection(obs, E, wrong, setup, X0, Y0, refine_intrinsics=True)
    u = res.uncertainty
    assert u.intrinsics_names == ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3")
    true = np.r_[CAM.K[0, 0], CAM.K[1, 1], CAM.K[0, 2], CAM.K[1, 2], CAM.dist]
    got = np.r_[res.camera.K[0, 0], res.camera.K[1, 1], res.camera.K[0, 2], res.camera.K[1, 2], res.camera.dist]
    assert np.all(np.abs(got - true) < 5.0 * np.sqrt(np.diag(u.cov_intrinsics)))
    assert abs(res.camera.K[0, 0] - CAM.K[0, 0]) < 2.0
    assert translation_distance(res.X, scene.X) < 1e-3
    # wrong intrinsics held fixed: a clearly worse fit
    fixed = refine_reprojection(obs, E, wrong, setup, X0, Y0, reject_views=False)
    assert fixed.reprojection_rms_px > 1.5 * res.reprojection_rms_px


@pytest.mark.parametrize("setup", SETUPS)
def test_target_scale_is_estimated_when_the_configured_size_is_wrong(setup):
    # the printed board is 12 % larger than configured (the ViSP 2025 data's case): the configured points are the
    # true ones / 1.12, and the PnP poses made with them have their translations / 1.12
    scene, obs, E = simulate(setup, n_views=15, sigma_px=0.3, seed=31)
    s_true = 1.12
    wrong = CornerObservations(obs.view, obs.xyz_target / s_true, obs.uv)
    C_wrong = scene.T_cam_target.copy()
    C_wrong[:, :3, 3] /= s_true
    res = refine_reprojection(wrong, E, CAM, setup, T_cam_target=C_wrong, estimate_target_scale=True)
    assert abs(res.target_scale - s_true) < 4.0 * res.target_scale_sigma
    assert res.target_scale_sigma < 0.005 * s_true
    e = tangent_error(res.X, scene.X)
    assert np.all(np.abs(e) < 4.5 * np.sqrt(np.diag(res.uncertainty.cov_X)))
    assert res.views.used.all()
    # held at the configured size the same data give a translation error many times the reported sigma
    fixed = refine_reprojection(wrong, E, CAM, setup, T_cam_target=C_wrong, reject_views=False)
    sig_t = np.sqrt(np.diag(fixed.uncertainty.cov_X)[3:])
    assert np.max(np.abs(tangent_error(fixed.X, scene.X)[3:]) / sig_t) > 10.0
    # given as a known factor (a measured board), it is held and the answer matches the estimated one's truth
    given = refine_reprojection(wrong, E, CAM, setup, T_cam_target=C_wrong, target_scale=s_true)
    assert given.target_scale == s_true and given.target_scale_sigma is None
    assert np.all(np.abs(tangent_error(given.X, scene.X)) < 4.5 * np.sqrt(np.diag(given.uncertainty.cov_X)))


@pytest.mark.parametrize("setup", SETUPS)
def test_target_scale_of_a_right_board_is_one_within_its_sigma(setup):
    scene, obs, E = simulate(setup, n_views=15, sigma_px=0.3, seed=32)
    res = refine_reprojection(obs, E, CAM, setup, T_cam_target=scene.T_cam_target, estimate_target_scale=True)
    assert abs(res.target_scale - 1.0) < 4.0 * res.target_scale_sigma
    assert "target.log_scale" not in res.uncertainty.intrinsics_names


# ------------------------------------------------------------------------------------------------------------
# robustness
# ------------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("setup", SETUPS)
def test_gross_corner_outliers_do_not_move_the_result(setup):
    scene, obs, E = simulate(setup, n_views=15, sigma_px=0.3, seed=11)
    X0, Y0 = start(scene, 11)
    clean = refine_reprojection(obs, E, CAM, setup, X0, Y0)
    rng = np.random.default_rng(12)
    uv = obs.uv.copy()
    bad = rng.choice(obs.n_points, size=obs.n_points // 25, replace=False)  # 4% of corners off by 10-30 px
    uv[bad] += rng.uniform(10, 30, size=(bad.size, 1)) * rng.choice([-1, 1], size=(bad.size, 2))
    dirty = CornerObservations(obs.view, obs.xyz_target, uv)
    res = refine_reprojection(dirty, E, CAM, setup, X0, Y0)
    plain = refine_reprojection(dirty, E, CAM, setup, X0, Y0, robust_loss=None, reject_views=False)
    sig = np.sqrt(np.diag(clean.uncertainty.cov_X))
    assert np.all(np.abs(tangent_error(res.X, clean.X)) < 0.3 * sig)
    assert res.sigma_px == pytest.approx(clean.sigma_px, rel=0.05)
    # every displaced corner is found, and (almost) no good one
    found = ~res.corner_inliers
    assert found[bad].all() and found.sum() <= bad.size + 2
    assert res.views.corner_outliers.sum() == found.sum()
    # what the robust treatment protects against
    assert plain.sigma_px > 2.0 * clean.sigma_px
    assert np.max(np.abs(tangent_error(plain.X, clean.X)) / sig) > 1.0


@pytest.mark.parametrize("setup", SETUPS)
def test_views_with_wrong_robot_poses_are_excluded_or_down_weighted_with_evidence(setup):
    scene, obs, E = simulate(setup, n_views=20, sigma_px=0.3, seed=13)
    rng = np.random.default_rng(14)
    bad = np.array([2, 7, 11, 16])  # 20% of the views: a wrong pose was recorded
    gross = [2, 11]  # off by degrees and centimetres: excluded; the others by less: weighed down by the t model
    E_bad = E.copy()
    for i, (rot, trans) in zip(bad, [(5.0, 20.0), (0.5, 2.0), (20.0, 100.0), (0.2, 0.0)], strict=True):
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        E_bad[i] = E_bad[i] @ se3_exp(np.r_[np.deg2rad(rot) * axis, 1e-3 * trans * axis[::-1]])
    X0, Y0 = start(scene, 13)
    clean = refine_reprojection(obs, E, CAM, setup, X0, Y0, view_dof=VIEW_DOF)
    res = refine_reprojection(obs, E_bad, CAM, setup, X0, Y0, view_dof=VIEW_DOF)
    assert res.views.excluded == tuple(gross)
    for i in gross:
        assert "robot pose disagrees with the image" in res.views.reason[i]
    for i in bad:
        assert res.views.innovation_p[i] < 1e-3
    assert res.views.robot_correction_deg[11] == pytest.approx(20.0, abs=0.5)
    good = np.setdiff1d(np.arange(20), bad)
    # 0.5 deg and 0.2 deg against a robot noise of 0.02 deg: their robot poses count for less
    assert res.views.weight[7] < 0.1
    assert res.views.weight[16] < 0.7
    assert np.all(res.views.weight[good] > 0.3)
    assert np.all(clean.views.weight > 0.3)
    sig = np.sqrt(np.diag(clean.uncertainty.cov_X))
    assert np.all(np.abs(tangent_error(res.X, scene.X)) < 5.0 * sig)
    assert len(res.views.summary()) == 2
    # the Gaussian model with the hard test (view_dof=None, the API's default) excludes all four
    hard = refine_reprojection(obs, E_bad, CAM, setup, X0, Y0)
    assert hard.views.excluded == tuple(bad)


def test_view_with_garbage_corners_is_excluded():
    setup = "eye_in_hand"
    scene, obs, E = simulate(setup, n_views=12, sigma_px=0.3, seed=15)
    uv = obs.uv.copy()
    rows = obs.view == 5
    uv[rows] += np.random.default_rng(16).normal(scale=4.0, size=(rows.sum(), 2))  # a blurred, misdetected view
    X0, Y0 = start(scene, 15)
    res = refine_reprojection(CornerObservations(obs.view, obs.xyz_target, uv), E, CAM, setup, X0, Y0)
    assert 5 in res.views.excluded
    assert "corners do not fit" in res.views.reason[5] or "robot pose" in res.views.reason[5]
    assert res.sigma_px == pytest.approx(0.3, rel=0.1)


def test_views_without_corners_are_reported_not_used():
    setup = "eye_to_hand"
    scene, obs, E = simulate(setup, n_views=10, seed=17)
    keep = (obs.view != 3) & ~((obs.view == 6) & (np.arange(obs.n_points) % 54 > 2))
    sub = CornerObservations(obs.view[keep], obs.xyz_target[keep], obs.uv[keep])
    X0, Y0 = start(scene, 17)
    res = refine_reprojection(sub, E, CAM, setup, X0, Y0)
    assert res.views.reason[3] == "no corners detected"
    assert res.views.reason[6] == "only 3 corners (need 4)"
    assert not res.views.used[3] and not res.views.used[6]
    assert res.T_base_ee.shape == (10, 4, 4)


# ------------------------------------------------------------------------------------------------------------
# inputs and speed
# ------------------------------------------------------------------------------------------------------------
def test_bad_inputs_raise_clear_errors():
    scene, obs, E = simulate("eye_in_hand", n_views=5, seed=18)
    X0, Y0 = start(scene, 18)
    with pytest.raises(InvalidInputError, match=r"view\[\d+\] = 4 but T_base_ee has only 4 poses"):
        refine_reprojection(obs, E[:4], CAM, "eye_in_hand", X0, Y0)
    with pytest.raises(InvalidInputError, match="expected shape"):
        CornerObservations(obs.view, obs.xyz_target[:, :2], obs.uv)
    bad_uv = obs.uv.copy()
    bad_uv[7] = np.nan
    with pytest.raises(InvalidInputError, match=r"uv\[7\] \(view 0\)"):
        CornerObservations(obs.view, obs.xyz_target, bad_uv)
    with pytest.raises(InvalidInputError, match="setup"):
        refine_reprojection(obs, E, CAM, "eye_on_base", X0, Y0)
    with pytest.raises(InvalidInputError, match="needs both sigma_px and sigma_robot"):
        refine_reprojection(obs, E, CAM, "eye_in_hand", X0, Y0, estimate_noise=False, sigma_px=0.5)
    with pytest.raises(InvalidInputError, match="a start"):
        refine_reprojection(obs, E, CAM, "eye_in_hand")
    with pytest.raises(InvalidInputError, match="unknown parameter"):
        refine_reprojection(obs, E, CAM, "eye_in_hand", X0, Y0, refine_intrinsics=["fx", "skew"])
    with pytest.raises(InvalidInputError, match="robust_loss"):
        refine_reprojection(obs, E, CAM, "eye_in_hand", X0, Y0, robust_loss="tukey")
    few = obs.view < 2
    with pytest.raises(DegenerateDataError, match="only 2 views"):
        refine_reprojection(CornerObservations(obs.view[few], obs.xyz_target[few], obs.uv[few]), E, CAM,
                            "eye_in_hand", X0, Y0)


def test_noise_fixed_far_below_the_datas_says_so():
    """Robot poses declared exact (sigma 0) and 0.3 px, on data with 0.1 deg / 1 mm robot noise: the views fail
    their tests; the error says the noise was fixed, names views with their evidence, and stays one line."""
    scene, obs, E = simulate("eye_in_hand", n_views=10, robot=(0.1, 1.0), seed=21)
    with pytest.raises(DegenerateDataError) as info:
        refine_reprojection(obs, E, CAM, "eye_in_hand", scene.X, scene.Y, sigma_px=0.3, sigma_robot=(0.0, 0.0))
    msg = str(info.value)
    assert "of 10 views are consistent" in msg and "noise was fixed at sigma_px = 0.3 px" in msg, msg
    assert "view 0: robot pose disagrees with the image" in msg and "more" in msg and "\n" not in msg, msg


def test_from_views_builds_stacked_observations():
    spec = TargetSpec("chessboard", 9, 6, 0.025)
    P = spec.object_points()
    obs = CornerObservations.from_views([np.array([0, 5, 53]), np.array([], int), np.array([1, 2, 3, 4])],
                                        [np.ones((3, 2)), np.zeros((0, 2)), np.zeros((4, 2))], P)
    assert obs.view.tolist() == [0, 0, 0, 2, 2, 2, 2]
    np.testing.assert_array_equal(obs.xyz_target[2], P[53])
    assert obs.counts(3).tolist() == [3, 0, 4]
    with pytest.raises(InvalidInputError, match="view 0: point id 54 outside"):
        CornerObservations.from_views([np.array([54])], [np.zeros((1, 2))], P)


def test_twenty_view_refinement_is_fast():
    scene, obs, E = simulate("eye_in_hand", n_views=20, seed=19)
    X0, Y0 = start(scene, 19)
    refine_reprojection(obs, E, CAM, "eye_in_hand", X0, Y0)  # warm up imports and caches
    t = time.perf_counter()
    res = refine_reprojection(obs, E, CAM, "eye_in_hand", X0, Y0)
    elapsed = time.perf_counter() - t
    assert res.converged
    assert elapsed < 2.0  # typically 0.2-0.4 s; generous for a loaded CI machine


@pytest.mark.parametrize("setup", SETUPS)
def test_ransac_start_survives_heavy_contamination(setup):
    # 30% of the recorded robot poses are wrong by 10 deg / 50 mm; no start is given: RANSAC over the PnP poses
    # provides it, and the result matches the refinement of the clean views
    cv2 = pytest.importorskip("cv2")
    from handeyecal.se3 import so3_exp

    scene, obs, E = simulate(setup, n_views=20, sigma_px=0.3, seed=21)
    C = np.tile(np.eye(4), (20, 1, 1))
    uv = obs.uv.reshape(20, -1, 2)
    for i in range(20):
        ok, rvec, tvec = cv2.solvePnP(BOARD, uv[i], CAM.K, CAM.dist, flags=cv2.SOLVEPNP_ITERATIVE)
        assert ok
        C[i, :3, :3] = so3_exp(rvec.ravel())
        C[i, :3, 3] = tvec.ravel()
    rng = np.random.default_rng(22)
    bad = np.sort(rng.choice(20, size=6, replace=False))
    E_bad = E.copy()
    for i in bad:
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        E_bad[i] = E_bad[i] @ se3_exp(np.r_[np.deg2rad(10.0) * axis, 0.05 * rng.normal(size=3) / np.sqrt(3)])
    res = refine_reprojection(obs, E_bad, CAM, setup, T_cam_target=C)
    assert res.ransac is not None
    assert res.views.excluded == tuple(bad)
    keep = ~np.isin(obs.view, bad)
    local = np.cumsum(~np.isin(np.arange(20), bad)) - 1
    sub = CornerObservations(local[obs.view[keep]], obs.xyz_target[keep], obs.uv[keep])
    good = np.setdiff1d(np.arange(20), bad)
    ref = refine_reprojection(sub, E[good], CAM, setup, T_cam_target=C[good], ransac=False)
    sig = np.sqrt(np.diag(ref.uncertainty.cov_X))
    assert np.all(np.abs(tangent_error(res.X, ref.X)) < 0.05 * sig)
    assert np.all(np.abs(tangent_error(res.X, scene.X)) < 5.0 * sig)


def test_wrong_pnp_poses_are_readmitted_when_their_corners_agree():
    # a planar PnP flip (here: three views' PnP poses off by 8 deg) makes RANSAC drop those views at the pose
    # level; their corners agree with the robot, so the image-level tests bring them back
    setup = "eye_in_hand"
    scene, obs, E = simulate(setup, n_views=15, sigma_px=0.3, seed=23)
    C = scene.T_cam_target.copy()
    flipped = [3, 8, 12]
    for i in flipped:
        C[i] = C[i] @ se3_exp(np.r_[np.deg2rad(8.0), 0.0, 0.0, 0.0, 0.0, 0.0])
    res = refine_reprojection(obs, E, CAM, setup, T_cam_target=C)
    assert not res.ransac.inliers[flipped].any()
    assert res.views.used.all()
    X0, Y0 = start(scene, 23)
    ref = refine_reprojection(obs, E, CAM, setup, X0, Y0)
    # the same optimum: the Student-t scale's EM step converges linearly, to 1e-3 in the scales, so two starts agree
    # to well under a percent of sigma
    assert np.all(np.abs(tangent_error(res.X, ref.X)) < 1e-2 * np.sqrt(np.diag(ref.uncertainty.cov_X)))
