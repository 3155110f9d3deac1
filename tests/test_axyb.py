"""Contract tests of the AX=YB (robot-world / hand-eye) closed forms, against the simulator's ground truth.

Every method runs through the same contract: exact recovery on noise-free data, error bounded by the noise, pose
order and length unit do not matter, degenerate data raise, and the singular cases (rotations near 180 deg,
quaternion signs) are solved.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from handeyecal.errors import DegenerateDataError, InvalidInputError
from handeyecal.se3 import (
    invert,
    make_transform,
    quaternion_wxyz,
    rotation_distance,
    so3_exp,
    translation_distance,
)
from handeyecal.simulate import NoiseModel, simulate_poses
from handeyecal.simulate.poses import make_scene
from handeyecal.solvers.axyb import AXYB_METHODS, solve_axyb

SETUPS = ("eye_in_hand", "eye_to_hand")


def absolute_form(setup, T_base_ee, T_cam_target):
    """``A_i X = Y B_i`` as in docs/conventions.md, written out here so the test does not trust problem.py.

    eye-in-hand: ``T_base_ee_i T_ee_cam = T_base_target T_target_cam_i``: A_i = T_base_ee_i, X = T_ee_cam,
    Y = T_base_target, B_i = inv(T_cam_target_i).
    eye-to-hand: ``T_base_ee_i T_ee_target = T_base_cam T_cam_target_i``, i.e. ``T_ee_base_i T_base_cam =
    T_ee_target T_target_cam_i``: A_i = inv(T_base_ee_i), X = T_base_cam, Y = T_ee_target, B_i = inv(T_cam_target_i).
    """
    A = T_base_ee if setup == "eye_in_hand" else invert(T_base_ee)
    return A, invert(T_cam_target)


def errors(X, Y, scene):
    """Rotation (rad) and translation (m) errors of X and Y against the scene's ground truth."""
    return (
        float(rotation_distance(X, scene.X)),
        float(translation_distance(X, scene.X)),
        float(rotation_distance(Y, scene.Y)),
        float(translation_distance(Y, scene.Y)),
    )


def test_ground_truth_mapping_is_the_one_documented():
    """The absolute form above holds exactly on the simulator's true poses (so X, Y are the scene's X, Y)."""
    for setup in SETUPS:
        sc = simulate_poses(setup, 8, rng=1).scene
        A, B = absolute_form(setup, sc.T_base_ee, sc.T_cam_target)
        np.testing.assert_allclose(A @ sc.X, sc.Y @ B, atol=1e-12)


# ----------------------------------------------------------------------------------------------------------------
# the contract, for every method and both setups
# ----------------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("setup", SETUPS)
@pytest.mark.parametrize("method", AXYB_METHODS)
def test_exact_recovery_noise_free(method, setup):
    for seed in range(3):
        sc = simulate_poses(setup, 12, rng=seed).scene
        X, Y = solve_axyb(*absolute_form(setup, sc.T_base_ee, sc.T_cam_target), method=method)
        rx, tx, ry, ty = errors(X, Y, sc)
        assert rx < 1e-9 and ry < 1e-9, (rx, ry)
        assert tx < 1e-9 and ty < 1e-9, (tx, ty)
        assert X.shape == (4, 4) and Y.shape == (4, 4)
        np.testing.assert_array_equal(X[3], [0, 0, 0, 1])


NOISE = NoiseModel(robot_rot_deg=0.05, robot_trans_mm=0.3, cam_rot_deg=0.05, cam_trans_mm=0.3, cam_depth_factor=4)


@pytest.mark.parametrize("setup", SETUPS)
@pytest.mark.parametrize("method", AXYB_METHODS)
def test_error_is_bounded_by_the_noise(method, setup):
    """Error of X and Y within a bound derived from the noise sigmas, the number of views and the rotation spread.

    Per view, the rotation equation ``R_A R_X = R_Y R_B`` is off by the robot and camera rotation noise, per axis
    ``sigma_R = sqrt(sigma_robot^2 + sigma_cam^2)`` (the camera's larger, out-of-plane sigma). X is told apart
    from Y only by how much the poses rotate relative to each other, RMS ``spread`` (rad), so the per-axis error
    of R_X is about ``sigma_R / (sqrt(N) spread)`` and its norm ``sqrt(3)`` times that. The translation equation
    is off by the translation noise (per axis at most ``sigma_t = sqrt(robot^2 + (depth x lateral)^2)``) plus
    the rotation noise times the lever arm |t_B|, with the same ``1 / (sqrt(N) spread)`` factor. A margin of 6
    covers the spread of a single draw: over 200 seeds of this very scene the largest ratio of error to this
    prediction was 3.5 (rotation) and 1.6 (translation). A solver that is 10 times worse than it should be fails.
    """
    n = 20
    sigma_R = np.deg2rad(np.hypot(NOISE.robot_rot_deg, NOISE.cam_rot_deg))
    sigma_t = 1e-3 * np.hypot(NOISE.robot_trans_mm, NOISE.cam_trans_mm * NOISE.cam_depth_factor)
    for seed in range(5):
        ds = simulate_poses(setup, n, NOISE, rng=100 + seed)
        A, B = absolute_form(setup, ds.T_base_ee, ds.T_cam_target)
        R = Rotation.from_matrix(A[:, :3, :3])
        spread = np.sqrt(np.mean(np.sum((R.mean().inv() * R).as_rotvec() ** 2, axis=1)))
        lever = np.sqrt(np.mean(np.sum(B[:, :3, 3] ** 2, axis=1)))
        bound_R = 6 * np.sqrt(3) * sigma_R / (np.sqrt(n) * spread)
        bound_t = 6 * np.sqrt(3) * (sigma_t + lever * sigma_R) / (np.sqrt(n) * spread)
        X, Y = solve_axyb(A, B, method=method)
        rx, tx, ry, ty = errors(X, Y, ds.scene)
        assert rx < bound_R and ry < bound_R, (seed, np.rad2deg([rx, ry, bound_R]))
        assert tx < bound_t and ty < bound_t, (seed, tx, ty, bound_t)
        assert rx > 1e-6  # the noise is really there


@pytest.mark.parametrize("setup", SETUPS)
@pytest.mark.parametrize("method", AXYB_METHODS)
def test_pose_order_does_not_matter(method, setup):
    ds = simulate_poses(setup, 15, NOISE, rng=7)
    A, B = absolute_form(setup, ds.T_base_ee, ds.T_cam_target)
    X, Y = solve_axyb(A, B, method=method)
    perm = np.random.default_rng(0).permutation(15)
    Xp, Yp = solve_axyb(A[perm], B[perm], method=method)
    np.testing.assert_allclose(Xp, X, atol=1e-10)
    np.testing.assert_allclose(Yp, Y, atol=1e-10)


@pytest.mark.parametrize("setup", SETUPS)
@pytest.mark.parametrize("method", AXYB_METHODS)
def test_millimetres_give_the_same_rotation_and_1000_times_the_translation(method, setup):
    """Noisy data given in mm: the rotations are unchanged and the translations scale by exactly 1000.

    (OpenCV's Li mixes metre and unit-less rows in one least-squares system and moves by degrees when fed mm.)
    """
    ds = simulate_poses(setup, 15, NOISE, rng=11)
    A, B = absolute_form(setup, ds.T_base_ee, ds.T_cam_target)
    X, Y = solve_axyb(A, B, method=method)
    A_mm, B_mm = A.copy(), B.copy()
    A_mm[:, :3, 3] *= 1e3
    B_mm[:, :3, 3] *= 1e3
    X_mm, Y_mm = solve_axyb(A_mm, B_mm, method=method)
    assert rotation_distance(X_mm, X) < 1e-10 and rotation_distance(Y_mm, Y) < 1e-10
    np.testing.assert_allclose(X_mm[:3, 3], 1e3 * X[:3, 3], rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(Y_mm[:3, 3], 1e3 * Y[:3, 3], rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("method", AXYB_METHODS)
def test_zero_weight_removes_an_outlier_pose(method):
    ds = simulate_poses("eye_in_hand", 12, rng=3)
    A, B = absolute_form("eye_in_hand", ds.T_base_ee, ds.T_cam_target)
    A[4] = A[4] @ make_transform(so3_exp([0.2, -0.1, 0.1]), [0.05, 0.0, -0.03])  # a grossly wrong robot pose
    X_bad, _ = solve_axyb(A, B, method=method)
    assert rotation_distance(X_bad, ds.scene.X) > 1e-3  # the outlier does spoil the unweighted solution
    w = np.ones(12)
    w[4] = 0.0
    X, Y = solve_axyb(A, B, method=method, weights=w)
    rx, tx, ry, ty = errors(X, Y, ds.scene)
    assert max(rx, ry) < 1e-9 and max(tx, ty) < 1e-9


# ----------------------------------------------------------------------------------------------------------------
# singular cases
# ----------------------------------------------------------------------------------------------------------------
def _hamilton(p, q):
    pw, px, py, pz = np.moveaxis(p, -1, 0)
    qw, qx, qy, qz = np.moveaxis(q, -1, 0)
    return np.stack(
        [
            pw * qw - px * qx - py * qy - pz * qz,
            pw * qx + px * qw + py * qz - pz * qy,
            pw * qy - px * qz + py * qw + pz * qx,
            pw * qz + px * qy - py * qx + pz * qw,
        ],
        axis=-1,
    )


@pytest.mark.parametrize("angle_deg", [180.0, 179.999, 179.0])
@pytest.mark.parametrize("setup", SETUPS)
@pytest.mark.parametrize("method", AXYB_METHODS)
def test_rotations_of_x_and_y_near_180_deg(method, setup, angle_deg):
    axis_x = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    axis_y = np.array([1.0, 0.2, -0.1]) / np.linalg.norm([1.0, 0.2, -0.1])
    X = make_transform(so3_exp(np.deg2rad(angle_deg) * axis_x), [0.05, -0.02, 0.07])
    Y = make_transform(so3_exp(np.deg2rad(angle_deg) * axis_y), [0.6, 0.1, 0.2])
    sc = make_scene(setup, 12, rng=5, X=X, Y=Y)
    Xs, Ys = solve_axyb(*absolute_form(setup, sc.T_base_ee, sc.T_cam_target), method=method)
    rx, tx, ry, ty = errors(Xs, Ys, sc)
    assert max(rx, ry) < 1e-9 and max(tx, ty) < 1e-9, (rx, ry, tx, ty)


@pytest.mark.parametrize("method", AXYB_METHODS)
def test_quaternion_signs_that_disagree_between_views(method):
    """Views whose canonical (w >= 0) quaternions satisfy ``q_A q_X = -q_Y q_B`` and others ``+q_Y q_B``.

    With the target's rotation in the base near 180 deg, the flange rotations straddle 180 deg and their
    canonical quaternions flip sign from view to view. The test first checks that the data really mix both signs
    (a solver summing the quaternion equations without fixing the signs would be wrong), then exact recovery.
    """
    Y = make_transform(so3_exp(np.deg2rad(179.5) * np.array([1.0, 0.0, 0.0])), [0.5, 0.0, 0.05])
    X = make_transform(so3_exp([0.0, 0.0, 0.4]), [0.04, -0.03, 0.06])
    sc = make_scene("eye_in_hand", 16, rng=2, X=X, Y=Y)
    A, B = absolute_form("eye_in_hand", sc.T_base_ee, sc.T_cam_target)
    lhs = _hamilton(quaternion_wxyz(A), quaternion_wxyz(X))
    rhs = _hamilton(quaternion_wxyz(Y), quaternion_wxyz(B))
    signs = np.sign(np.sum(lhs * rhs, axis=1))
    np.testing.assert_allclose(np.abs(np.sum(lhs * rhs, axis=1)), 1.0, atol=1e-12)
    assert (signs > 0).any() and (signs < 0).any(), signs
    Xs, Ys = solve_axyb(A, B, method=method)
    rx, tx, ry, ty = errors(Xs, Ys, sc)
    assert max(rx, ry) < 1e-9 and max(tx, ty) < 1e-9, (rx, ry, tx, ty)


# ----------------------------------------------------------------------------------------------------------------
# degenerate and invalid input
# ----------------------------------------------------------------------------------------------------------------
def _single_axis_poses(n, spin_axis):
    """Exact poses whose relative rotations are all about ``spin_axis`` (in the camera frame)."""
    rng = np.random.default_rng(4)
    X = make_transform(so3_exp([0.1, 0.2, 0.3]), [0.04, -0.03, 0.06])
    Y = make_transform(so3_exp([3.0, 0.1, 0.0]), [0.5, 0.0, 0.05])
    T_target_cam = make_transform(
        so3_exp(rng.uniform(-1.0, 1.0, n)[:, None] * spin_axis) @ so3_exp([0.2, -0.1, 0.0]),
        rng.normal([0.1, 0.07, -0.5], 0.05, size=(n, 3)),
    )
    A = Y @ T_target_cam @ invert(X)
    return A, T_target_cam


@pytest.mark.parametrize("method", AXYB_METHODS)
def test_degenerate_data_raise_with_the_measured_quantity(method):
    ds = simulate_poses("eye_in_hand", 10, rng=0)
    A, B = absolute_form("eye_in_hand", ds.T_base_ee, ds.T_cam_target)
    with pytest.raises(DegenerateDataError, match=r"only 2 poses.*at least 3") as e:
        solve_axyb(A[:2], B[:2], method=method)
    assert e.value.quantity == "n_views" and e.value.value == 2

    A1, B1 = _single_axis_poses(10, np.array([0.0, 0.0, 1.0]))
    with pytest.raises(DegenerateDataError, match=r"single axis \(RMS rotation off the principal axis") as e:
        solve_axyb(A1, B1, method=method)
    assert e.value.quantity == "axis_spread_deg" and e.value.value < 1e-4  # rounding, under a square root

    # pure translations: every pose has the same rotation
    A0, B0 = A.copy(), B.copy()
    A0[:, :3, :3] = A[0, :3, :3]
    B0[:, :3, :3] = B[0, :3, :3]
    with pytest.raises(DegenerateDataError, match=r"hardly rotate \(RMS rotation about their mean") as e:
        solve_axyb(A0, B0, method=method)
    assert e.value.quantity == "rotation_spread_deg" and e.value.value < 1e-4


def test_weights_that_leave_too_few_poses_raise():
    ds = simulate_poses("eye_in_hand", 6, rng=0)
    A, B = absolute_form("eye_in_hand", ds.T_base_ee, ds.T_cam_target)
    with pytest.raises(DegenerateDataError, match=r"only 2 poses with positive weight \(of 6\)"):
        solve_axyb(A, B, weights=[1, 0, 0, 1, 0, 0])


def test_invalid_input_is_named():
    ds = simulate_poses("eye_in_hand", 6, rng=0)
    A, B = absolute_form("eye_in_hand", ds.T_base_ee, ds.T_cam_target)
    with pytest.raises(InvalidInputError, match=r"method: expected one of linear, shah, li, dornaika, got 'tsai'"):
        solve_axyb(A, B, method="tsai")
    with pytest.raises(InvalidInputError, match=r"A has 6 poses but B has 5"):
        solve_axyb(A, B[:5])
    with pytest.raises(InvalidInputError, match=r"B: expected shape \(N, 4, 4\)"):
        solve_axyb(A, B[:, :3])
    bad = B.copy()
    bad[2, 0, 0] = 2.0
    with pytest.raises(InvalidInputError, match=r"B\[2\]: rotation is not orthonormal"):
        solve_axyb(A, bad)
    with pytest.raises(InvalidInputError, match=r"weights: expected shape \(6,\)"):
        solve_axyb(A, B, weights=np.ones(5))
    with pytest.raises(InvalidInputError, match=r"weights\[3\]: expected a finite value >= 0, got -1"):
        solve_axyb(A, B, weights=[1, 1, 1, -1, 1, 1])


@pytest.mark.parametrize("setup", SETUPS)
def test_view_residuals_are_the_camera_frame_discrepancy(setup):
    """``problem.view_residuals`` is the discrepancy ``inv(Y B_i) A_i X`` in the camera frame: a target pose
    measured as ``P_i @ T_cam_target_i`` (P_i an error of the camera's measurement, in the camera frame) gives a
    discrepancy of exactly P_i, so a pure rotation about the camera origin shows no translation. In the base or
    flange frame the same error would show the rotation times the camera's lever arm (about 0.5-1 mm here)."""
    from handeyecal.problem import view_residuals
    from handeyecal.se3 import rotation_angle, se3_exp

    sc = make_scene(setup, 10, rng=11)
    rng = np.random.default_rng(12)
    xi = np.concatenate([rng.normal(scale=np.deg2rad(0.5), size=(10, 3)), rng.normal(scale=1e-3, size=(10, 3))], 1)
    xi[:4, 3:] = 0.0  # rotation only
    xi[4:7, :3] = 0.0  # translation only
    P = se3_exp(xi)
    A, B = absolute_form(setup, sc.T_base_ee, P @ sc.T_cam_target)
    rot_deg, trans = view_residuals(A, B, sc.X, sc.Y)
    np.testing.assert_allclose(rot_deg, np.rad2deg(rotation_angle(P[:, :3, :3])), atol=1e-9)
    np.testing.assert_allclose(trans, np.linalg.norm(P[:, :3, 3], axis=1), atol=1e-12)
    assert np.all(trans[:4] < 1e-12) and np.all(rot_deg[4:7] < 1e-9)
