"""RANSAC over views (``refine.ransac_views``): its robust noise scale against the simulator's ground truth."""

from __future__ import annotations

import numpy as np
from scipy import stats

from handeyecal.refine import ransac_views
from handeyecal.simulate import NoiseModel, simulate_poses

SETUPS = ("eye_in_hand", "eye_to_hand")
CHI3_MEDIAN = float(np.sqrt(stats.chi2.ppf(0.5, 3)))


def _truth_discrepancy(setup, ds):
    """Rotation (deg) and translation (mm) of each view's camera-frame discrepancy at the true X and Y, written
    out here (``inv(Y B_i) A_i X``, docs/conventions.md) so that the test does not trust problem.py."""
    from handeyecal.se3 import invert, rotation_angle

    A = ds.T_base_ee if setup == "eye_in_hand" else invert(ds.T_base_ee)
    D = invert(ds.scene.Y @ invert(ds.T_cam_target)) @ (A @ ds.scene.X)
    return np.rad2deg(rotation_angle(D[:, :3, :3])), 1e3 * np.linalg.norm(D[:, :3, 3], axis=1)


def test_ransac_scale_is_the_scale_of_the_good_views():
    """With 40 % of the flange poses grossly wrong (10 deg / 50 mm), the reported per-axis scales are those of the
    good views' discrepancies (at the truth: median length / median of chi(3)), not inflated by the outliers.

    Measured over 40 runs (20 views each), ratio reported / truth-based scale: geometric mean 0.91 (rotation) and
    0.92 (translation), per-run spread 0.15 in log (so 0.024 for the mean of 40; the ratio is below 1 because the
    fitted X, Y absorb part of the discrepancies). A scale re-estimated from all views (the outliers included)
    reads 1.33 and 1.42. Bounds 0.8-1.1: more than 4 standard errors from both."""
    logs = []
    for k in range(40):
        setup = SETUPS[k % 2]
        noise = NoiseModel(robot_rot_deg=0.02, robot_trans_mm=0.1, cam_rot_deg=0.05, cam_trans_mm=0.2,
                           outlier_fraction=0.4)
        ds = simulate_poses(setup, 20, noise, rng=k // 2)
        rr = ransac_views(ds.T_base_ee, ds.T_cam_target, setup)
        good = ~ds.outliers
        assert not rr.inliers[ds.outliers].any()
        r, t = _truth_discrepancy(setup, ds)
        s_rot, s_trans = np.median(r[good]) / CHI3_MEDIAN, np.median(t[good]) / CHI3_MEDIAN
        logs.append(np.log([rr.sigma_rotation_deg / s_rot, rr.sigma_translation_mm / s_trans]))
    ratio = np.exp(np.mean(logs, axis=0))
    assert np.all((ratio > 0.8) & (ratio < 1.1)), ratio

