"""The per-view consistency tests of both refinement levels, for views left out of the fit.

A view the fit did not use is tested against a prediction: its innovation's covariance includes the uncertainty of
X and Y (``J_xy C_xy J_xy^T``), which for a fit on few views is a large part of it. Without that term good views
read as inconsistent. Ground truth from the simulator: every view here is good; some are only left out by RANSAC
(a flipped PnP start at the image level; a larger discrepancy at the pose level, where few views are given).
"""

from __future__ import annotations

import numpy as np

from handeyecal.camera import CameraModel
from handeyecal.refine import CornerObservations, refine_poses, refine_reprojection
from handeyecal.se3 import se3_exp, transform_points
from handeyecal.simulate import NoiseModel, make_scene, simulate_poses
from handeyecal.simulate.poses import perturb_robot
from handeyecal.targets import TargetSpec
from honesty import assert_calibrated

SETUPS = ("eye_in_hand", "eye_to_hand")
CAM = CameraModel(K=np.array([[1100.0, 0.0, 960.0], [0.0, 1100.0, 600.0], [0.0, 0.0, 1.0]]),
                  dist=np.array([-0.12, 0.08, 4e-4, -3e-4, -0.01]), width=1920, height=1200)
BOARD = TargetSpec("chessboard", 9, 6, 0.025).object_points()


def simulate(setup, n_views, sigma_px, seed, robot=(0.02, 0.1)):
    """A scene, its corners (exact projection plus Gaussian pixel noise) and the recorded (noisy) flange poses
    (as in tests/test_refine_reprojection.py, written out so that this file only uses the public API)."""
    rng = np.random.default_rng(seed)
    scene = make_scene(setup, n_views, rng=rng)
    uv = CAM.project(transform_points(scene.T_cam_target, BOARD[None]))
    uv = uv + rng.normal(scale=sigma_px, size=uv.shape)
    obs = CornerObservations(np.repeat(np.arange(n_views), len(BOARD)), np.tile(BOARD, (n_views, 1)),
                             uv.reshape(-1, 2))
    return scene, obs, perturb_robot(scene.T_base_ee, robot[0], robot[1], rng)


def test_image_level_views_out_of_the_fit_are_tested_against_a_prediction():
    """10 views, 4 of them with their PnP pose turned by 8 deg (a planar flip): RANSAC fits the other 6, and after
    one round the 4 are tested out of the fit. Their corners agree with the robot, so their innovations are
    chi-square(6) and (almost) all are readmitted.

    Measured over 20 seeds (80 left-out views): mean innovation / 6 = 1.16 (accepted 0.80-1.23), 79 readmitted.
    Without the uncertainty of X and Y in their test: 1.98, and 72 readmitted."""
    chi, readmitted = [], []
    for seed in range(20):
        setup = SETUPS[seed % 2]
        scene, obs, E = simulate(setup, n_views=10, sigma_px=0.3, seed=400 + seed)
        C = scene.T_cam_target.copy()
        flipped = np.array([1, 3, 5, 7])
        C[flipped] = C[flipped] @ se3_exp(np.r_[np.deg2rad(8.0), 0.0, 0.0, 0.0, 0.0, 0.0])
        res = refine_reprojection(obs, E, CAM, setup, T_cam_target=C, max_rounds=1)
        out = ~res.ransac.inliers
        assert out[flipped].all() and out.sum() == 4
        chi.extend(res.views.innovation_chi2[out])
        readmitted.extend(res.views.used[out])
    assert_calibrated(chi, 6, what="innovations of views out of the fit")
    assert np.sum(~np.array(readmitted)) <= 2  # alpha = 1e-3 per view: 0.08 expected


def test_pose_level_views_left_out_by_ransac_are_readmitted():
    """6 views with depth-dominant camera noise (5x the lateral): RANSAC's isotropic test leaves out 61 good views
    over 60 seeds; the pose-level view test, against a prediction from the other views, readmits 27 of them
    (measured). Without the uncertainty of X and Y in that test it readmits 6. At least 16: 3 binomial standard
    deviations below the measured rate, 4 above the broken one. (That more than half stay out is a weakness of the
    pose-level model with 6 views: it estimates its noise from the same few views.)"""
    dropped = readmitted = 0
    for seed in range(60):
        setup = SETUPS[seed % 2]
        noise = NoiseModel(robot_rot_deg=0.02, robot_trans_mm=0.1, cam_rot_deg=0.05, cam_trans_mm=0.2,
                           cam_depth_factor=5.0)
        ds = simulate_poses(setup, 6, noise, rng=400 + seed)
        res = refine_poses(ds.T_base_ee, ds.T_cam_target, setup)
        out = ~res.ransac.inliers
        dropped += int(out.sum())
        readmitted += int(res.views.used[out].sum())
    assert dropped >= 40, dropped  # the scenario: RANSAC leaves good views out
    assert readmitted >= 16, (readmitted, dropped)
