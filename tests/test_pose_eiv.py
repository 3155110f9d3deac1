"""The pose-level errors-in-variables default (robot and camera noise both modelled, their split estimated), its
Cramér-Rao bound, and two-sided coverage of its reported regions, against simulator truth."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from handeyecal.refine import crlb_poses, point_covariance, refine_poses, tangent_error
from handeyecal.simulate import NoiseModel, simulate_poses

SETUPS = ("eye_in_hand", "eye_to_hand")


def binomial_bounds(n: int, p: float, alpha: float = 1e-3) -> tuple[int, int]:
    """Two-sided acceptance range [lo, hi] of a Binomial(n, p) count, each tail at most ``alpha / 2``: a count
    outside it means the coverage is not p (for fixed seeds the test is deterministic; alpha sets how far off
    a covariance must be to fail, about 1.5x in scale at 40 runs)."""
    return int(stats.binom.ppf(alpha / 2, n, p)), int(stats.binom.isf(alpha / 2, n, p))


def sigmas(noise: NoiseModel) -> tuple[np.ndarray, tuple[float, float] | None]:
    """The simulator's camera noise per axis (rad, m; rotation first) and robot noise (rad, m)."""
    s_cam = np.r_[np.deg2rad(noise.cam_rot_deg) * np.array([1.0, 1.0, noise.cam_roll_factor]),
                  1e-3 * noise.cam_trans_mm * np.array([1.0, 1.0, noise.cam_depth_factor])]
    return s_cam, (np.deg2rad(noise.robot_rot_deg), 1e-3 * noise.robot_trans_mm)


# ----------------------------------------------------------------------------------------------------------------
# the noise split
# ----------------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("setup", SETUPS)
def test_errors_in_variables_recovers_the_noise_split(setup):
    """40 views, robot noise larger than the camera's in rotation. Each estimate within 3.5 of its own sd
    (Fisher information of the log variances) of the truth, that sd small where the data determine it (the
    robot's rotation eye-in-hand, the camera's translation); eye-to-hand only the total rotation noise per axis
    is determined (relative sd of a variance from 40 views: sqrt(2 / 40)). The flange
    translation noise, not separable from the camera's (isotropic in every view), shows in the camera's
    translation components (their sum of variances)."""
    noise = NoiseModel(robot_rot_deg=0.05, robot_trans_mm=0.3, cam_rot_deg=0.02, cam_trans_mm=0.2)
    ds = simulate_poses(setup, 40, noise, rng=21)
    res = refine_poses(ds.T_base_ee, ds.T_cam_target, setup, reject_views=False)
    s_cam, s_rob = sigmas(noise)
    V = res.uncertainty.log_scale_cov
    sd = np.sqrt(np.diag(V))
    est_cam = np.deg2rad(np.r_[res.extra["sigma_cam_rotation_deg"]])
    est_t = 1e-3 * np.r_[res.extra["sigma_cam_translation_mm"]]
    assert res.extra["camera_components"] == "per_axis" and res.extra["robot_translation_absorbed"]
    assert np.isnan(res.sigma_robot_translation_m)
    # camera translation: its own noise plus the flange's, per axis (groups 3-5)
    truth_t = np.sqrt(s_cam[3:] ** 2 + s_rob[1] ** 2)
    assert np.all(sd[3:6] < 0.6), sd
    assert np.all(np.abs(np.log(est_t**2 / truth_t**2)) < 3.5 * sd[3:6]), (est_t, truth_t, sd)
    # rotation: the total per camera axis is determined in both setups
    total = est_cam**2 + res.sigma_robot_rotation_rad**2
    truth = s_cam[:3] ** 2 + s_rob[0] ** 2
    assert np.all(np.abs(np.log(total[:2] / truth[:2])) < 3.5 * np.sqrt(2.0 / 40)), (total, truth)
    if setup == "eye_in_hand":
        # and its split, by the lever arm camera-target (half a metre): the robot's within 3.5 sd, that sd small
        assert sd[6] < 0.4, sd
        assert abs(np.log(res.sigma_robot_rotation_rad**2 / s_rob[0] ** 2)) < 3.5 * sd[6]
        assert np.all(np.abs(np.log(est_cam[:2] ** 2 / s_cam[:2] ** 2)) < 3.5 * sd[:2]), (est_cam, s_cam)
    assert res.uncertainty.mahalanobis2(ds.scene.X) < res.uncertainty.region_threshold(0.999)


def test_robot_noise_alone_is_attributed_to_the_robot():
    """Exact target poses, noisy flange poses (eye-in-hand): the robot rotation noise is found, the camera's tilt
    components go to (near) zero. (Not its roll: a rotation about the optical axis hardly moves the target
    origin, which lies near that axis, so roll noise of the flange and of the camera look alike.)"""
    noise = NoiseModel(robot_rot_deg=0.05, robot_trans_mm=0.3)
    ds = simulate_poses("eye_in_hand", 30, noise, rng=22)
    res = refine_poses(ds.T_base_ee, ds.T_cam_target, "eye_in_hand", reject_views=False)
    assert res.sigma_robot_rotation_deg == pytest.approx(0.05, rel=0.3)
    assert np.all(res.extra["sigma_cam_rotation_deg"][:2] < 0.3 * 0.05), res.extra
    # the flange translation noise shows in every camera translation axis, as the same amount
    np.testing.assert_allclose(res.extra["sigma_cam_translation_mm"], 0.3, rtol=0.35)


# ----------------------------------------------------------------------------------------------------------------
# the Cramér-Rao bound, and accuracy against it and against a worse variant
# ----------------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("setup", SETUPS)
def test_crlb_poses_is_the_spread_of_the_ml_estimate_with_the_noise_known(setup):
    """With every noise scale given, the ML estimate's spread over seeds is the bound: the RMS of the error's
    whitened length over 30 seeds is sqrt(6) within its sampling sd (chi2 with 6 x 30 dof: 4 %; tolerance 3 sd).
    A bound that ignored the robot noise (sigma_robot None) is far too small for the same errors."""
    noise = NoiseModel(robot_rot_deg=0.05, robot_trans_mm=0.5, cam_rot_deg=0.05, cam_trans_mm=0.5)
    s_cam, s_rob = sigmas(noise)
    m2, m2_no_robot = [], []
    for seed in range(30):
        ds = simulate_poses(setup, 15, noise, rng=700 + seed)
        cov_left = _left(s_cam, ds.T_cam_target)
        res = refine_poses(ds.T_base_ee, ds.T_cam_target, setup, cov_cam=cov_left, sigma_robot=s_rob,
                           estimate_noise=False, reject_views=False, robust_loss=None, ransac=False,
                           X0=ds.scene.X, Y0=ds.scene.Y)
        e = tangent_error(res.X, ds.scene.X)
        for out, sr in ((m2, s_rob), (m2_no_robot, None)):
            B = crlb_poses(ds.scene.T_base_ee, ds.scene.T_cam_target, setup, ds.scene.X, ds.scene.Y, sr,
                           sigma_cam=s_cam)[:6, :6]
            out.append(float(e @ np.linalg.solve(B, e)))
    mean = np.mean(m2) / 6.0
    assert abs(mean - 1.0) < 3.0 * np.sqrt(2.0 / (6 * 30)), mean
    assert np.mean(m2_no_robot) / 6.0 > 2.0


def _left(s_cam, C):
    from handeyecal.refine.posegraph import left_covariance

    return left_covariance(np.tile(np.diag(s_cam**2), (C.shape[0], 1, 1)), C)


@pytest.mark.parametrize("setup", SETUPS)
def test_default_is_near_the_bound_and_beats_ignoring_the_robot_noise(setup):
    """Equal robot and camera noise, 15 views, every scale estimated: the RMS translation error of X over 16 seeds
    within 1.1x the bound plus 3 of its sampling sds; taking the flange poses as exact (the camera noise alone
    estimated, the old pose-level default in effect) has a larger mean squared error eye-in-hand, and not a
    significantly smaller one eye-to-hand."""
    noise = NoiseModel(robot_rot_deg=0.05, robot_trans_mm=0.5, cam_rot_deg=0.05, cam_trans_mm=0.5)
    s_cam, s_rob = sigmas(noise)
    err, err_exact, bound = [], [], []
    for seed in range(16):
        ds = simulate_poses(setup, 15, noise, rng=800 + seed)
        res = refine_poses(ds.T_base_ee, ds.T_cam_target, setup, reject_views=False)
        exact = refine_poses(ds.T_base_ee, ds.T_cam_target, setup, reject_views=False,
                             sigma_robot=(1e-7, 1e-8))  # flange poses taken as exact
        err.append(1e3 * np.linalg.norm(res.X[:3, 3] - ds.scene.X[:3, 3]))
        err_exact.append(1e3 * np.linalg.norm(exact.X[:3, 3] - ds.scene.X[:3, 3]))
        B = crlb_poses(ds.scene.T_base_ee, ds.scene.T_cam_target, setup, ds.scene.X, ds.scene.Y, s_rob,
                       sigma_cam=s_cam)[:6, :6]
        bound.append(1e6 * np.trace(point_covariance(B, ds.scene.X, np.zeros(3), "b")[0]))
    e2 = np.square(err)
    ratio = np.sqrt(e2.mean() / np.mean(bound))
    sd = ratio * 0.5 * e2.std() / (e2.mean() * np.sqrt(e2.size))
    assert ratio < 1.1 + 3.0 * sd, (ratio, sd)
    # eye-in-hand the default wins outright; eye-to-hand (flange-to-target lever arm of centimetres, the robot's
    # rotation noise weakly separable from the camera's) the two are equal: over 64 seeds RMS 0.868 against
    # 0.871 mm, and on 16 which of them is ahead is a coin flip; there it must not be worse by more than 2
    # standard errors of the paired difference
    d = e2 - np.square(err_exact)
    tol = 0.0 if setup == "eye_in_hand" else 2.0 * d.std(ddof=1) / np.sqrt(d.size)
    assert d.mean() < tol, (np.sqrt(np.mean(e2)), np.sqrt(np.mean(np.square(err_exact))), tol)


# ----------------------------------------------------------------------------------------------------------------
# coverage, two-sided
# ----------------------------------------------------------------------------------------------------------------
def coverage_counts(runs, levels=(0.5, 0.95), factor=1.0):
    """How many runs have the truth inside their reported region at each level, with the reported covariance
    multiplied by ``factor`` (1: as reported; the Mahalanobis distance scales by 1 / factor, the region's bound
    in whitened units does not)."""
    return [sum(m2 / factor <= thr[k] for m2, thr in runs) for k in range(len(levels))]


def check_coverage(counts, n, levels=(0.5, 0.95)):
    """Whether every count lies in the two-sided binomial acceptance range of its level."""
    return all(lo <= c <= hi for c, (lo, hi) in zip(counts, (binomial_bounds(n, p) for p in levels), strict=True))


@pytest.fixture(scope="module")
def default_runs():
    """40 calibrations with the default (every noise scale estimated), both setups, robot and camera noise:
    (Mahalanobis distance of the true X, region bounds at 50 % and 95 %)."""
    out = []
    for k, seed in enumerate(range(900, 940)):
        setup = SETUPS[k % 2]
        noise = NoiseModel(robot_rot_deg=0.03, robot_trans_mm=0.3, cam_rot_deg=0.05, cam_trans_mm=0.2)
        ds = simulate_poses(setup, 20, noise, rng=seed)
        res = refine_poses(ds.T_base_ee, ds.T_cam_target, setup, reject_views=False)
        u = res.uncertainty
        out.append((u.mahalanobis2(ds.scene.X), [u.region_threshold(0.5), u.region_threshold(0.95)]))
    return out


def test_default_regions_cover_the_truth_two_sided(default_runs):
    counts = coverage_counts(default_runs)
    assert check_coverage(counts, len(default_runs)), (counts, [binomial_bounds(40, p) for p in (0.5, 0.95)])


def test_the_coverage_check_rejects_a_covariance_4x_too_large_or_too_small(default_runs):
    """The test of the test: the same runs with the reported covariance inflated 4x or shrunk 4x fail it (the
    95 % level alone cannot see inflation with 40 runs: 0.95^40 = 13 % of honest runs have every truth inside,
    so the 50 % region is checked as well)."""
    n = len(default_runs)
    assert not check_coverage(coverage_counts(default_runs, factor=4.0), n)
    assert not check_coverage(coverage_counts(default_runs, factor=0.25), n)
    assert check_coverage(coverage_counts(default_runs, factor=1.0), n)


def test_refine_and_the_formulation_do_not_import_problem():
    """The dependency runs one way: problem -> refine -> formulation (no module below imports one above)."""
    import ast
    from pathlib import Path

    import handeyecal

    root = Path(handeyecal.__file__).parent
    for path in [root / "formulation.py", *sorted((root / "refine").glob("*.py"))]:
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.ImportFrom):
                mod = (node.module or "").split(".")
                assert "problem" not in mod and (path.name != "formulation.py" or "refine" not in mod), (path, mod)


@pytest.mark.parametrize("setup", SETUPS)
@pytest.mark.parametrize("n_views", [4, 12])
def test_exact_poses_through_the_default_are_recovered_exactly(setup, n_views):
    """Noise-free poses through calibrate_poses (RANSAC start, every scale estimated, all at their floors): X
    exact. (The flange prior held at its floor against camera rows started at round-off made the information
    matrix singular.)"""
    import handeyecal

    ds = simulate_poses(setup, n_views, rng=n_views)
    res = handeyecal.calibrate_poses(ds.T_base_ee, ds.T_cam_target, setup)
    assert np.abs(tangent_error(res.X, ds.scene.X)).max() < 1e-9
