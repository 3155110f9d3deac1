"""The correlated robot pose error (no joint angles given): judged against the simulator's truth where the arm's
kinematics really differ from the nominal model (the model is then wrong: its kernel is not the arm's), on a
perfect arm (it must then add next to nothing), and on its own model."""

from __future__ import annotations

import numpy as np
import pytest

from handeyecal import calibrate_poses
from handeyecal.errors import InvalidInputError
from handeyecal.kinematics import get_robot
from handeyecal.refine.systematic import _corrections, _kernel, systematic_robot_error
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


def _coverage(mm: float, deg: float, seeds: range):
    before, after, d2, growth = [], [], [], []
    for seed in seeds:
        scene, E, C = _session(seed, mm, deg)
        r = calibrate_poses(E, C, "eye_in_hand")
        err = systematic_robot_error("eye_in_hand", r.X, r.Y, E, C)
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
