"""Uncertainty: block-arrow inverses against dense algebra, point errors against sampling, and the honesty of the
reported covariance checked by Monte Carlo over many simulated calibrations."""

from __future__ import annotations

import functools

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
from honesty import assert_calibrated, assert_coverage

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
    return _honesty_figures(res.uncertainty, scene.X, scene.Y)


def _honesty_figures(u, X_true, Y_true):
    """What one run says about the honesty of its reported uncertainty ``u``, against the truth."""
    e = tangent_error(u.X, X_true)
    # predicted position error of a point 0.5 m in front of the camera, in X's parent frame
    p_cam = np.array([0.02, -0.01, 0.5])
    pe = u.position_error(p_cam, "cam")
    d_mm = 1e3 * ((u.X[:3, :3] @ p_cam + u.X[:3, 3]) - (X_true[:3, :3] @ p_cam + X_true[:3, 3]))
    return {
        "m2_X": u.mahalanobis2(X_true),  # chi-square 6 for an honest covariance
        "m2_XY": u.mahalanobis2(X_true, Y_true),  # chi-square 12
        "m2_point": float(d_mm @ np.linalg.solve(pe.cov_mm2, d_mm)),  # chi-square 3
        "inside": u.contains(X_true),
        "inside_axis": np.abs(e) <= u.interval_factor(0.95) * np.sqrt(np.diag(u.cov_X)),
        "inside_point": float(np.linalg.norm(d_mm)) <= pe.radius_mm,
    }


def _coverage(seeds):
    runs = [_reprojection_run(("eye_in_hand", "eye_to_hand")[k % 2], seed) for k, seed in enumerate(seeds)]
    return {key: np.array([r[key] for r in runs]) for key in runs[0]}


def _assert_honest(f):
    """Two-sided: the pooled Mahalanobis statistics (most power against a covariance of the wrong size) and the
    coverage of the reported 95 % regions, each inside its interval for the number of runs (tests/honesty.py)."""
    assert_calibrated(f["m2_XY"], 12, what="X and Y")
    assert_calibrated(f["m2_X"], 6, what="X")
    assert_coverage(f["inside"], 0.95, what="6-dof region of X")
    assert_coverage(f["inside_axis"], 0.95, what="per-axis intervals of X")  # 6 per run, nearly independent
    assert_coverage(f["inside_point"], 0.95, what="point radius")


def test_reported_95_percent_regions_are_honest_fast():
    """100 calibrations (both setups, noise scales estimated from each dataset's own 20 views), 20 s.

    Measured: mean Mahalanobis^2 / dof 1.026 (X and Y, 12 dof), 1.032 (X); coverage 0.95. The 12-dof statistic
    over 100 runs accepts 0.871-1.140, so it rejects a covariance 1.25x too large or too small with probability
    0.98 (2x and 4x: 1.00); the 6-dof region's coverage alone (accepted 0.87-1.00 here) cannot see one too large.
    """
    f = _coverage(range(5000, 5100))
    _assert_honest(f)
    # the same runs with the reported covariance c times too large or too small (m2 scales by 1 / c) fail
    for c in (1.25, 0.8, 2.0, 0.5, 4.0, 0.25):
        with pytest.raises(AssertionError, match="outside"):
            assert_calibrated(f["m2_XY"] / c, 12)


@functools.lru_cache(maxsize=1)
def _coverage_200():
    return _coverage(range(7000, 7200))


@pytest.mark.slow
def test_reported_95_percent_regions_are_honest_200_seeds():
    """200 calibrations, 60 s: the 12-dof statistic accepts 0.908-1.098 (power 1.00 against 1.25x either way).

    Measured: 1.080 (X and Y); coverage 0.93 (6-dof region of X). X alone: see the next test."""
    f = _coverage_200()
    assert_calibrated(f["m2_XY"], 12, what="X and Y")
    assert_coverage(f["inside"], 0.95, what="6-dof region of X")
    assert_coverage(f["inside_axis"], 0.95, what="per-axis intervals of X")
    assert_coverage(f["inside_point"], 0.95, what="point radius")


@pytest.mark.slow
@pytest.mark.xfail(strict=True, reason="issue 12: over 200 seeds the reported covariance of X alone is about 15 % "
                   "too small (mean Mahalanobis^2 / 6 = 1.167, accepted 0.871-1.140; median 1.08x chi-square's)")
def test_reported_covariance_of_x_is_honest_200_seeds():
    """The 6-dof statistic of X over the same 200 runs (no extra cost: the runs are shared with the test above).
    Strict: it reports when a change makes X's covariance honest at this resolution."""
    f = _coverage_200()
    assert_calibrated(f["m2_X"], 6, what="X")


def test_pose_level_regions_are_honest():
    """40 pose-level calibrations with the noise estimated (errors-in-variables), both halves' checks: the pooled
    Mahalanobis statistic of X and Y and of X (``tests/honesty.py``: rejects a covariance 2x or 4x off either way)
    and the truth inside the 50 % and the 95 % region, each count within its two-sided binomial range
    (``test_pose_eiv.binomial_bounds``; the 95 % level alone cannot see a covariance that is too large with 40
    runs, the 50 % level can)."""
    from test_pose_eiv import binomial_bounds, check_coverage, coverage_counts

    runs, regions = [], []
    for k, seed in enumerate(range(300, 340)):
        setup = ("eye_in_hand", "eye_to_hand")[k % 2]
        noise = NoiseModel(robot_rot_deg=0.02, robot_trans_mm=0.1, cam_rot_deg=0.05, cam_trans_mm=0.2)
        ds = simulate_poses(setup, 20, noise, rng=seed)
        rng = np.random.default_rng(seed)
        s = [0.01] * 3 + [0.005] * 3
        X0, Y0 = se3_exp(rng.normal(scale=s)) @ ds.scene.X, se3_exp(rng.normal(scale=s)) @ ds.scene.Y
        res = refine_poses(ds.T_base_ee, ds.T_cam_target, setup, X0, Y0, reject_views=False, ransac=False)
        u = res.uncertainty
        runs.append(_honesty_figures(u, ds.scene.X, ds.scene.Y))
        regions.append((u.mahalanobis2(ds.scene.X), [u.region_threshold(0.5), u.region_threshold(0.95)]))
    f = {key: np.array([r[key] for r in runs]) for key in runs[0]}
    assert_calibrated(f["m2_XY"], 12, what="pose level, X and Y")
    assert_calibrated(f["m2_X"], 6, what="pose level, X")
    counts = coverage_counts(regions)
    assert check_coverage(counts, len(regions)), (counts, [binomial_bounds(len(regions), p) for p in (0.5, 0.95)])
    assert not check_coverage(coverage_counts(regions, factor=4.0), len(regions))
    assert not check_coverage(coverage_counts(regions, factor=0.25), len(regions))


def test_printing_an_uncertainty_is_a_short_summary_not_its_arrays():
    import handeyecal
    from handeyecal.simulate import NoiseModel, simulate_poses

    data = simulate_poses("eye_in_hand", n_views=15, rng=1,
                          noise=NoiseModel(robot_rot_deg=0.02, robot_trans_mm=0.1, cam_rot_deg=0.05, cam_trans_mm=0.3))
    unc = handeyecal.calibrate_poses(data.T_base_ee, data.T_cam_target, setup="eye_in_hand").uncertainty
    text = str(unc)
    lines = text.splitlines()
    assert len(text) < 800 and 3 <= len(lines) <= 6, text
    assert lines[0].startswith("Uncertainty of T_ee_cam and T_base_target (eye_in_hand; source: noise model")
    r = " ".join(f"{v:.3g}" for v in unc.sigma_X_rotation_deg)
    t = " ".join(f"{v:.3g}" for v in unc.sigma_X_translation_mm)
    assert f"T_ee_cam       1-sigma per axis of ee: rotation {r} deg, translation {t} mm" in text
    assert "nan" not in text and "[[" not in text
    rep = repr(unc)
    assert rep.startswith("Uncertainty(eye_in_hand, T_ee_cam: ") and len(rep) < 250 and "\n" not in rep


def test_the_readme_pose_level_example_runs():
    from pathlib import Path

    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    section = readme[readme.index("## Pose-level API"):]
    start = section.index("```python\n") + len("```python\n")
    code = section[start:section.index("```\n", start)]
    assert "absolute_form" in code and "simulate_poses" in code and "print(res.uncertainty)" in code
    exec(compile(code, "README.md (pose-level API)", "exec"), {})
