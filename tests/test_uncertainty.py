"""Uncertainty: block-arrow inverses against dense algebra, point errors against sampling, and the honesty of the
reported covariance checked by Monte Carlo over many simulated calibrations."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import sparse, stats

from handeyecal.camera import CameraModel
from handeyecal.errors import DegenerateDataError, InvalidInputError
from handeyecal.refine import (
    CornerObservations,
    Uncertainty,
    point_covariance,
    quadratic_form_quantile,
    refine_poses,
    refine_reprojection,
    tangent_error,
)
from handeyecal.refine.uncertainty import (
    NormalBlocks,
    marginal_covariance,
    normal_blocks,
    variance_component_information,
)
from handeyecal.se3 import se3_exp, transform_points
from handeyecal.simulate import NoiseModel, make_scene, simulate_poses
from handeyecal.simulate.poses import perturb_robot
from handeyecal.targets import TargetSpec

CAM = CameraModel(K=np.array([[1100.0, 0.0, 960.0], [0.0, 1100.0, 600.0], [0.0, 0.0, 1.0]]),
                  dist=np.array([-0.12, 0.08, 4e-4, -3e-4, -0.01]), width=1920, height=1200)
BOARD = TargetSpec("chessboard", 9, 6, 0.025).object_points()


def random_block_problem(rng, ng=5, nv=4, rows_per_view=9, n_groups=2):
    """A random block-arrow least-squares Jacobian and its dense form."""
    m = nv * rows_per_view
    Jg = rng.normal(size=(m, ng))
    Jl = rng.normal(size=(m, 6))
    row_view = np.repeat(np.arange(nv), rows_per_view)
    group = rng.integers(0, n_groups, size=m)
    J = np.zeros((m, ng + 6 * nv))
    J[:, :ng] = Jg
    for k in range(m):
        J[k, ng + 6 * row_view[k] : ng + 6 * row_view[k] + 6] = Jl[k]
    S = sparse.csr_matrix((np.ones(m), (row_view, np.arange(m))), shape=(nv, m))
    return Jg, Jl, row_view, group, J, S


def test_schur_marginal_covariance_equals_the_dense_inverse():
    rng = np.random.default_rng(0)
    Jg, Jl, _, _, J, S = random_block_problem(rng)
    w = rng.uniform(0.5, 1.5, size=J.shape[0])
    C = marginal_covariance(normal_blocks(Jg, Jl, S, w, 4))
    full = np.linalg.inv(J.T @ (w[:, None] * J))
    np.testing.assert_allclose(C.gg, full[:5, :5], rtol=1e-9, atol=1e-12)
    for v in range(4):
        np.testing.assert_allclose(C.gl[v], full[:5, 5 + 6 * v : 11 + 6 * v], rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(C.ll[v], full[5 + 6 * v : 11 + 6 * v, 5 + 6 * v : 11 + 6 * v], rtol=1e-9,
                                   atol=1e-12)


def test_shares_and_variance_component_information_equal_dense_formulas():
    rng = np.random.default_rng(1)
    Jg, Jl, _, group, J, S = random_block_problem(rng, n_groups=3)
    blocks = []
    for g in range(3):
        sel = group == g
        blocks.append(normal_blocks(Jg[sel], Jl[sel], S[:, sel], np.ones(sel.sum()), 4))
    N = blocks[0] + blocks[1] + blocks[2]
    C = marginal_covariance(N)
    full = np.linalg.inv(J.T @ J)
    Nk = [J[group == g].T @ J[group == g] for g in range(3)]
    # shares C N_k C of the global block add up to the covariance
    shares = [C.sandwich_gg(b) for b in blocks]
    for b, Nd in zip(shares, Nk, strict=True):
        np.testing.assert_allclose(b, (full @ Nd @ full)[:5, :5], rtol=1e-8, atol=1e-12)
    np.testing.assert_allclose(sum(shares), C.gg, rtol=1e-8, atol=1e-12)
    # restricted-likelihood information of log variance components
    n_rows = np.bincount(group, minlength=3)
    info = variance_component_information(C, blocks, n_rows)
    dense = np.empty((3, 3))
    for k in range(3):
        for m in range(3):
            dense[k, m] = 0.5 * ((k == m) * (n_rows[k] - 2 * np.trace(full @ Nk[k])) + np.trace(full @ Nk[k] @ full
                                                                                                   @ Nk[m]))
    np.testing.assert_allclose(info, dense, rtol=1e-8, atol=1e-10)


def test_singular_information_raises_with_the_weak_direction():
    N = NormalBlocks(np.diag([1.0, 1.0, 0.0]), np.zeros((0, 3, 6)), np.zeros((0, 6, 6)))
    with pytest.raises(DegenerateDataError, match="weakest direction mostly along c"):
        marginal_covariance(N, ("a", "b", "c"))


@pytest.mark.parametrize("given_in", ["b", "a"])
def test_point_covariance_matches_sampled_transforms(given_in):
    rng = np.random.default_rng(2)
    T = se3_exp(np.array([0.4, -0.3, 1.1, 0.3, -0.2, 0.5]))
    A = rng.normal(size=(6, 6)) * np.r_[[1e-3] * 3, [5e-4] * 3][:, None]
    cov6 = A @ A.T
    p = np.array([0.05, -0.1, 0.4])
    c, _ = point_covariance(cov6, T, p, given_in)
    xi = rng.multivariate_normal(np.zeros(6), cov6, size=40000)
    Ts = se3_exp(xi) @ T
    if given_in == "b":
        q = np.einsum("nij,j->ni", Ts[:, :3, :3], p) + Ts[:, :3, 3]
    else:
        from handeyecal.se3 import invert

        Ti = invert(Ts)
        q = np.einsum("nij,j->ni", Ti[:, :3, :3], p) + Ti[:, :3, 3]
    emp = np.cov(q.T)
    np.testing.assert_allclose(c, emp, rtol=0.05, atol=0.03 * np.abs(emp).max())


def test_quadratic_form_quantile_is_exact():
    # isotropic: the chi-square quantile
    assert quadratic_form_quantile([4.0, 4.0, 4.0], 0.95) == pytest.approx(2.0 * np.sqrt(stats.chi2.ppf(0.95, 3)))
    # anisotropic: against a large sample
    lam = np.array([9.0, 1.0, 0.04])
    r = quadratic_form_quantile(lam, 0.95)
    z = np.random.default_rng(3).standard_normal((400000, 3)) * np.sqrt(lam)
    assert np.mean(np.linalg.norm(z, axis=1) <= r) == pytest.approx(0.95, abs=0.002)
    assert quadratic_form_quantile([1.0], 0.95) == pytest.approx(1.959964, rel=1e-5)


def test_tangent_error_is_the_left_perturbation():
    rng = np.random.default_rng(4)
    T = se3_exp(rng.normal(size=6))
    xi = rng.normal(size=6) * 0.1
    np.testing.assert_allclose(tangent_error(se3_exp(xi) @ T, T), xi, atol=1e-12)


def test_position_error_frames_and_values():
    rng = np.random.default_rng(5)
    A = rng.normal(size=(12, 12)) * 1e-3
    X = se3_exp(np.array([0.1, 0.2, 0.3, 0.04, -0.03, 0.06]))
    Y = se3_exp(np.array([3.0, 0.1, 0.0, 0.5, 0.0, 0.05]))
    u = Uncertainty("eye_in_hand", X, Y, A @ A.T)
    tip = np.array([0.0, 0.0, 0.25])
    pe = u.position_error(tip, "ee")  # a tool tip in the flange frame: its error in the camera frame
    assert (pe.given_frame, pe.error_frame) == ("ee", "cam")
    c, _ = point_covariance(u.cov_X, X, tip, "a")
    np.testing.assert_allclose(pe.cov_mm2, 1e6 * c)
    assert pe.sigma_radial_mm == pytest.approx(np.sqrt(np.trace(pe.cov_mm2)))
    assert pe.radius_mm == pytest.approx(quadratic_form_quantile(np.linalg.eigvalsh(pe.cov_mm2), 0.95))
    seen = u.position_error([0.0, 0.1, 0.6], "cam")  # a point seen by the camera: its error in the flange frame
    assert seen.error_frame == "ee"
    assert u.position_error([0.1, 0.0, 0.0], "target").error_frame == "base"
    assert "mm" in str(pe)
    np.testing.assert_allclose(u.sigma_translation_mm("X"),
                               1e3 * np.sqrt(np.diag(point_covariance(u.cov_X, X, np.zeros(3), "b")[0])))
    with pytest.raises(InvalidInputError, match="frame: expected one of"):
        u.position_error(tip, "tool0")
    with pytest.raises(InvalidInputError, match="point_m"):
        u.position_error([1.0, 2.0], "cam")
    assert u.region_threshold(0.95) == pytest.approx(stats.chi2.ppf(0.95, 6))
    np.testing.assert_allclose(u.interval_factor(0.95), 1.959964, rtol=1e-5)


# ------------------------------------------------------------------------------------------------------------
# Monte Carlo: is the reported uncertainty honest?
# ------------------------------------------------------------------------------------------------------------
def _reprojection_run(setup, seed, n_views=20, sigma_px=0.3, robot=(0.02, 0.1)):
    rng = np.random.default_rng(seed)
    scene = make_scene(setup, n_views, rng=rng)
    uv = CAM.project(transform_points(scene.T_cam_target, BOARD[None]))
    uv = uv + rng.normal(scale=sigma_px, size=uv.shape)
    obs = CornerObservations(np.repeat(np.arange(n_views), len(BOARD)), np.tile(BOARD, (n_views, 1)),
                             uv.reshape(-1, 2))
    E = perturb_robot(scene.T_base_ee, robot[0], robot[1], rng)
    s = [0.01] * 3 + [0.005] * 3
    X0, Y0 = se3_exp(rng.normal(scale=s)) @ scene.X, se3_exp(rng.normal(scale=s)) @ scene.Y
    res = refine_reprojection(obs, E, CAM, setup, X0, Y0, reject_views=False)
    u = res.uncertainty
    e = tangent_error(res.X, scene.X)
    inside_axis = np.abs(e) <= u.interval_factor(0.95) * np.sqrt(np.diag(u.cov_X))
    # predicted position error of a point 0.5 m in front of the camera, in X's parent frame
    p_cam = np.array([0.02, -0.01, 0.5])
    pe = u.position_error(p_cam, "cam")
    p_true = scene.X[:3, :3] @ p_cam + scene.X[:3, 3]
    p_est = res.X[:3, :3] @ p_cam + res.X[:3, 3]
    inside_point = 1e3 * np.linalg.norm(p_est - p_true) <= pe.radius_mm
    return u.contains(scene.X), inside_axis, inside_point


def _coverage(seeds):
    inside, axes, points = [], [], []
    for k, seed in enumerate(seeds):
        setup = ("eye_in_hand", "eye_to_hand")[k % 2]
        a, b, c = _reprojection_run(setup, seed)
        inside.append(a)
        axes.append(b)
        points.append(c)
    return np.mean(inside), np.mean(axes), np.mean(points)


def test_reported_95_percent_regions_are_honest_fast():
    # 60 calibrations (both setups, noise scales estimated from each dataset's own 20 views)
    # measured: 0.933 (6-dof region), 0.931 (per axis), 0.900 (point radius); 200 seeds: 0.930, 0.936, 0.945
    cov6, per_axis, point = _coverage(range(5000, 5060))
    assert 0.90 <= cov6 <= 0.99
    assert 0.91 <= per_axis <= 0.98  # 360 per-axis checks
    assert 0.85 <= point <= 0.99  # 60 checks: binomial sd 3%


@pytest.mark.slow
def test_reported_95_percent_regions_are_honest_200_seeds():
    cov6, per_axis, point = _coverage(range(7000, 7200))
    assert 0.92 <= cov6 <= 0.98
    assert 0.93 <= per_axis <= 0.97
    assert 0.92 <= point <= 0.98


def test_pose_level_regions_are_honest():
    """40 runs with the noise estimated: the truth inside the 50 % and the 95 % region, each count within its
    two-sided binomial range (``test_pose_eiv.binomial_bounds``; the 95 % level alone cannot see a covariance
    that is too large with 40 runs, the 50 % level can)."""
    from test_pose_eiv import binomial_bounds, check_coverage, coverage_counts

    runs = []
    for k, seed in enumerate(range(300, 340)):
        setup = ("eye_in_hand", "eye_to_hand")[k % 2]
        noise = NoiseModel(robot_rot_deg=0.02, robot_trans_mm=0.1, cam_rot_deg=0.05, cam_trans_mm=0.2)
        ds = simulate_poses(setup, 20, noise, rng=seed)
        rng = np.random.default_rng(seed)
        s = [0.01] * 3 + [0.005] * 3
        X0, Y0 = se3_exp(rng.normal(scale=s)) @ ds.scene.X, se3_exp(rng.normal(scale=s)) @ ds.scene.Y
        res = refine_poses(ds.T_base_ee, ds.T_cam_target, setup, X0, Y0, reject_views=False, ransac=False)
        u = res.uncertainty
        runs.append((u.mahalanobis2(ds.scene.X), [u.region_threshold(0.5), u.region_threshold(0.95)]))
    counts = coverage_counts(runs)
    assert check_coverage(counts, len(runs)), (counts, [binomial_bounds(len(runs), p) for p in (0.5, 0.95)])
    assert not check_coverage(coverage_counts(runs, factor=4.0), len(runs))
    assert not check_coverage(coverage_counts(runs, factor=0.25), len(runs))
