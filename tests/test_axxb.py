"""Contract tests of the AX=XB closed forms, against the simulator's ground truth.

Every method runs through one contract: exact recovery on noise-free data in both setups, error bounded by the
noise, the order of the views and the length unit do not matter, degenerate data raise with the measured figure,
and the singular cases are solved: hand-eye rotations of (nearly) 180 deg, motions of (nearly) 180 deg, quaternion
signs that disagree between A and B, tiny-rotation pairs mixed in.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from handeyecal.errors import DegenerateDataError, InvalidInputError
from handeyecal.se3 import (
    invert,
    make_transform,
    matrix_from_tsai_rodrigues,
    project_to_so3,
    quaternion_wxyz,
    rotation_angle,
    rotation_distance,
    se3_exp,
    skew,
    so3_exp,
    translation_distance,
    tsai_rodrigues_from_matrix,
)
from handeyecal.simulate import NoiseModel, make_scene, simulate_poses
from handeyecal.simulate.poses import perturb_camera, perturb_robot
from handeyecal.solvers import AXXB_METHODS, make_pairs, solve_axxb, solve_axxb_andreff_scale

SETUPS = ("eye_in_hand", "eye_to_hand")


def absolute_form(setup, T_base_ee, T_cam_target):
    """``A_i X = Y B_i`` as in docs/conventions.md, written out here so the test does not trust problem.py.

    eye-in-hand: A_i = T_base_ee_i, X = T_ee_cam, B_i = inv(T_cam_target_i);
    eye-to-hand: A_i = inv(T_base_ee_i), X = T_base_cam, B_i = inv(T_cam_target_i).
    """
    A = T_base_ee if setup == "eye_in_hand" else invert(T_base_ee)
    return A, invert(T_cam_target)


def motions(A_abs, B_abs, pairs):
    """``A_ij = inv(A_i) A_j``, ``B_ij = inv(B_i) B_j`` (docs/conventions.md), written out with numpy."""
    i, j = pairs[:, 0], pairs[:, 1]
    return np.linalg.inv(A_abs[i]) @ A_abs[j], np.linalg.inv(B_abs[i]) @ B_abs[j]


def all_pairs(n):
    return np.stack(np.triu_indices(n, 1), axis=1)


def err(X, X_true):
    """Rotation (rad) and translation (input unit) error."""
    return float(rotation_distance(X, X_true)), float(translation_distance(X, X_true))


def dataset_motions(setup, n, seed, noise=None, strategy="informative", **scene_kwargs):
    ds = simulate_poses(setup, n, noise, rng=seed, **scene_kwargs)
    A_abs, B_abs = absolute_form(setup, ds.T_base_ee, ds.T_cam_target)
    Am, Bm = motions(A_abs, B_abs, make_pairs(A_abs, strategy, rng=0))
    return Am, Bm, ds


def test_ground_truth_mapping_is_the_one_documented():
    """The motion form holds exactly on the simulator's true poses, so the scene's X is the answer."""
    for setup in SETUPS:
        sc = make_scene(setup, 8, rng=1)
        Am, Bm = motions(*absolute_form(setup, sc.T_base_ee, sc.T_cam_target), all_pairs(8))
        np.testing.assert_allclose(Am @ sc.X, sc.X @ Bm, atol=1e-12)


# ----------------------------------------------------------------------------------------------------------------
# the contract, for every method and both setups
# ----------------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("strategy", ["informative", "all", "consecutive"])
@pytest.mark.parametrize("setup", SETUPS)
@pytest.mark.parametrize("method", AXXB_METHODS)
def test_exact_recovery_noise_free(method, setup, strategy):
    for seed in range(3):
        Am, Bm, ds = dataset_motions(setup, 12, seed, strategy=strategy)
        X = solve_axxb(Am, Bm, method)
        r, t = err(X, ds.scene.X)
        assert r < 1e-9 and t < 1e-9, (r, t)
        np.testing.assert_array_equal(X[3], [0, 0, 0, 1])


NOISE = NoiseModel(robot_rot_deg=0.05, robot_trans_mm=0.2, cam_rot_deg=0.05, cam_trans_mm=0.2, cam_depth_factor=4)


def noise_tolerance(noise: NoiseModel, n_views: int) -> tuple[float, float]:
    """(rotation rad, translation m) bound on the error of X from first-order error propagation.

    Every view's rotation is off by ``s_r = sqrt(robot^2 + camera^2)`` per axis (the camera's smaller roll noise
    counted like the tilt, to be conservative). The axis of a motion rotating by theta is then off by about
    ``sqrt(2) s_r / (2 sin(theta/2))`` (two views per motion), about ``sqrt(2) s_r`` for the 60-100 deg
    rotations between these views, and X averages ``n_views`` independent views: ``sqrt(2) s_r / sqrt(n_views)``
    per axis, times sqrt(3) for the norm over three axes. Translation alike with
    ``s_t = sqrt(robot^2 + camera_rms^2 + (lever s_r)^2)``: camera noise lateral and 4x in depth, and the rotation
    noise acting on the 0.65 m lever of the camera-target distance. The bound is 4 times the estimate: a 4-sigma
    bound, which also absorbs the correlation between motions sharing a view.
    """
    s_r = np.deg2rad(np.hypot(noise.robot_rot_deg, noise.cam_rot_deg))
    cam_rms = noise.cam_trans_mm * np.sqrt((2 + noise.cam_depth_factor**2) / 3)
    s_t = np.hypot(1e-3 * np.hypot(noise.robot_trans_mm, cam_rms), 0.65 * s_r)
    gain = np.sqrt(3) * np.sqrt(2) / np.sqrt(n_views)
    return 4 * gain * s_r, 4 * gain * s_t


@pytest.mark.parametrize("setup", SETUPS)
@pytest.mark.parametrize("method", AXXB_METHODS)
def test_error_bounded_by_noise(method, setup):
    for seed in range(5):
        Am, Bm, ds = dataset_motions(setup, 20, seed, NOISE)
        tol_r, tol_t = noise_tolerance(NOISE, 20)
        r, t = err(solve_axxb(Am, Bm, method), ds.scene.X)
        assert r < tol_r, (seed, np.rad2deg(r), np.rad2deg(tol_r))
        assert t < tol_t, (seed, t * 1e3, tol_t * 1e3)


@pytest.mark.parametrize("strategy", ["informative", "all"])
@pytest.mark.parametrize("method", AXXB_METHODS)
def test_invariant_to_view_order(method, strategy):
    rng = np.random.default_rng(7)
    for noise in (None, NOISE):
        ds = simulate_poses("eye_in_hand", 25, noise, rng=3)
        A_abs, B_abs = absolute_form("eye_in_hand", ds.T_base_ee, ds.T_cam_target)
        X0 = solve_axxb(*motions(A_abs, B_abs, make_pairs(A_abs, strategy, rng=0)), method)
        perm = rng.permutation(25)
        A_p, B_p = A_abs[perm], B_abs[perm]
        X1 = solve_axxb(*motions(A_p, B_p, make_pairs(A_p, strategy, rng=0)), method)
        r01, t01 = err(X1, X0)
        if noise is None:
            assert r01 < 1e-9 and t01 < 1e-9
        else:
            r, t = err(X0, ds.scene.X)
            assert r01 <= 0.01 * r and t01 <= 0.01 * t, (r01, r, t01, t)


@pytest.mark.parametrize("method", AXXB_METHODS)
def test_invariant_to_length_unit(method):
    """Millimetre input gives the same rotation (1e-9 rad) and the translation x1000 (1e-9 relative)."""
    for setup in SETUPS:
        Am, Bm, _ = dataset_motions(setup, 20, 4, NOISE)
        X_m = solve_axxb(Am, Bm, method)
        Am_mm, Bm_mm = Am.copy(), Bm.copy()
        Am_mm[:, :3, 3] *= 1000.0
        Bm_mm[:, :3, 3] *= 1000.0
        X_mm = solve_axxb(Am_mm, Bm_mm, method)
        assert rotation_distance(X_m, X_mm) < 1e-9
        np.testing.assert_allclose(X_mm[:3, 3], 1000.0 * X_m[:3, 3], rtol=1e-9, atol=0)


@pytest.mark.parametrize("method", AXXB_METHODS)
def test_invariant_to_the_direction_of_the_motions(method):
    """A motion read the other way (inv(A_k), inv(B_k): from view j to view i) is the same information: the
    solution does not depend on which view of each pair comes first (OpenCV's translation does)."""
    for setup in SETUPS:
        Am, Bm, ds = dataset_motions(setup, 15, 6, NOISE, strategy="all")
        X = solve_axxb(Am, Bm, method)
        flip = np.arange(len(Am)) % 2 == 1  # every other motion reversed
        Ar, Br = Am.copy(), Bm.copy()
        Ar[flip], Br[flip] = invert(Am[flip]), invert(Bm[flip])
        X_r = solve_axxb(Ar, Br, method)
        r, t = err(X, ds.scene.X)
        assert rotation_distance(X, X_r) < 1e-9 * max(r, 1e-3) and translation_distance(X, X_r) < 1e-9 * max(t, 1e-3)


def _textbook_andreff_rotation(Am, Bm):
    """Andreff's linear system stacked row by row, lengths divided by the RMS translation, every row weight 1."""
    n = len(Am)
    L = np.sqrt(0.5 * (np.mean(np.sum(Am[:, :3, 3] ** 2, 1)) + np.mean(np.sum(Bm[:, :3, 3] ** 2, 1))))
    J = np.zeros((n, 12, 12))
    J[:, :9, :9] = np.eye(9) - np.einsum("nij,nkl->nikjl", Am[:, :3, :3], Bm[:, :3, :3]).reshape(n, 9, 9)  # kron
    for i in range(3):  # kron(I_3, t_B^T)
        J[:, 9 + i, 3 * i : 3 * i + 3] = Bm[:, :3, 3] / L
    J[:, 9:, 9:] = np.eye(3) - Am[:, :3, :3]
    rhs = np.zeros((n, 12))
    rhs[:, 9:] = Am[:, :3, 3] / L
    z = np.linalg.lstsq(J.reshape(-1, 12), rhs.reshape(-1), rcond=None)[0]
    Y = z[:9].reshape(3, 3)
    return project_to_so3(Y / np.cbrt(np.linalg.det(Y)))


def test_andreff_rows_weighted_by_their_noise():
    """The rotation rows (no unit) and the translation rows (lengths / RMS translation) of Andreff's system are
    weighted by their noise, estimated from the residuals: the translations count more than with equal weights
    for an accurate robot (0.1 mm), less for a camera's PnP noise (depth 1.2 mm), and in both cases the rotation
    error is lower than that of the equally weighted rows (measured: 12 % and 16 % lower RMS)."""
    for noise in (NoiseModel(robot_rot_deg=0.1, robot_trans_mm=0.1),
                  NoiseModel(cam_rot_deg=0.05, cam_trans_mm=0.3, cam_depth_factor=4)):
        ours, textbook = [], []
        for seed in range(12):
            Am, Bm, ds = dataset_motions("eye_in_hand", 20, 100 + seed, noise, strategy="all")
            ours.append(rotation_distance(solve_axxb(Am, Bm, "andreff"), ds.scene.X))
            textbook.append(rotation_distance(_textbook_andreff_rotation(Am, Bm), ds.scene.X[:3, :3]))
        assert np.sqrt(np.mean(np.square(ours))) < 0.95 * np.sqrt(np.mean(np.square(textbook))), (ours, textbook)


def _unit_axis_procrustes(Am, Bm):
    """Park's rotation step fed unit rotation axes instead of rotation vectors theta * k (a plausible bug): each
    motion then counts the same whatever its angle, so small rotations, whose axes are the noisiest, weigh as much
    as large ones."""
    qa, qb = quaternion_wxyz(Am), quaternion_wxyz(Bm)  # w >= 0
    a = qa[:, 1:] / np.linalg.norm(qa[:, 1:], axis=1, keepdims=True)
    b = qb[:, 1:] / np.linalg.norm(qb[:, 1:], axis=1, keepdims=True)
    return project_to_so3(a.T @ b)  # argmax_R sum a_k^T R b_k


def test_park_weights_motions_by_their_rotation_angle():
    """Park's least squares is over rotation vectors theta * k: with consecutive pairs (motions of very different
    angles) its rotation error is much lower than the same step on unit axes (measured over 20 seeds of 15 views:
    RMS 0.075 vs 0.133 deg eye-in-hand, 0.079 vs 0.145 deg eye-to-hand, ratio 0.55). The bound 0.75 leaves room for
    the ~9 % sampling error of an RMS over 60 error components and fails the unit-axis variant (ratio 1)."""
    noise = NoiseModel(robot_rot_deg=0.05, robot_trans_mm=0.2, cam_rot_deg=0.05, cam_trans_mm=0.3)
    for setup in SETUPS:
        park, unit = [], []
        for seed in range(20):
            Am, Bm, ds = dataset_motions(setup, 15, 300 + seed, noise, strategy="consecutive")
            park.append(rotation_distance(solve_axxb(Am, Bm, "park"), ds.scene.X))
            unit.append(rotation_distance(_unit_axis_procrustes(Am, Bm), ds.scene.X[:3, :3]))
        rms_park, rms_unit = np.sqrt(np.mean(np.square(park))), np.sqrt(np.mean(np.square(unit)))
        assert rms_park < 0.75 * rms_unit, (setup, np.rad2deg(rms_park), np.rad2deg(rms_unit))
        assert np.rad2deg(rms_park) < 0.12  # and it is of the size of the noise (0.05 deg per pose) / sqrt(pairs)


@pytest.mark.parametrize("method", AXXB_METHODS)
def test_weights_drop_a_corrupted_motion(method):
    Am, Bm, ds = dataset_motions("eye_in_hand", 12, 2)
    Bm = Bm.copy()
    Bm[3] = Bm[3] @ se3_exp([0.2, -0.1, 0.1, 0.05, 0.02, -0.03])  # a grossly wrong motion
    r_bad, _ = err(solve_axxb(Am, Bm, method), ds.scene.X)
    assert r_bad > 1e-4  # the corruption matters ...
    w = np.ones(len(Am))
    w[3] = 0.0
    r, t = err(solve_axxb(Am, Bm, method, weights=w), ds.scene.X)
    assert r < 1e-9 and t < 1e-9  # ... and a zero weight removes it


# ----------------------------------------------------------------------------------------------------------------
# singularities
# ----------------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("angle_deg", [179.9, 180.0])
@pytest.mark.parametrize("method", AXXB_METHODS)
def test_hand_eye_rotation_near_180_deg(method, angle_deg):
    """Tsai's P' = tan(theta_X/2) k is infinite at 180 deg: every method must still recover X exactly."""
    for setup, t_X in (("eye_in_hand", [0.05, -0.03, 0.07]), ("eye_to_hand", [1.1, 0.1, 0.6])):
        for axis in ([1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [1.0, -2.0, 0.5]):
            k = np.asarray(axis) / np.linalg.norm(axis)
            X_true = make_transform(so3_exp(np.deg2rad(angle_deg) * k), t_X)
            sc = make_scene(setup, 12, rng=3, X=X_true)
            A_abs, B_abs = absolute_form(setup, sc.T_base_ee, sc.T_cam_target)
            Am, Bm = motions(A_abs, B_abs, make_pairs(A_abs, rng=0))
            r, t = err(solve_axxb(Am, Bm, method), X_true)
            assert r < 1e-9 and t < 1e-9, (setup, axis, r, t)


def _poses_with_half_turns(X, Y, n_generic=4, seed=0):
    """Absolute poses A_i whose motions to pose 0 include exact half turns and a 179.99 deg turn; B_i from X, Y."""
    rng = np.random.default_rng(seed)
    R0 = Rotation.random(random_state=seed + 11).as_matrix()
    turns = [
        np.pi * np.array([1.0, 0.0, 0.0]),
        np.pi * np.array([0.0, 1.0, 0.0]),
        np.pi * np.array([0.6, 0.0, 0.8]),
        np.deg2rad(179.99) * np.array([0.0, 0.6, 0.8]),
        np.pi * np.array([1.0, 1.0, 1.0]) / np.sqrt(3),
    ]
    R = [R0] + [R0 @ so3_exp(w) for w in turns] + list(Rotation.random(n_generic, random_state=seed + 12).as_matrix())
    A = make_transform(np.array(R), rng.normal(scale=0.3, size=(len(R), 3)))
    B = invert(Y) @ A @ X
    return A, B


def _sign_disagreements(Am, Bm, X):
    """Motions whose canonical quaternions (w >= 0) of A and B have opposite signs: q_A . (q_X q_B q_X^*) < 0."""
    qa, qb = quaternion_wxyz(Am), quaternion_wxyz(Bm)
    return int(np.sum(qa[:, 0] * qb[:, 0] + np.einsum("ni,ij,nj->n", qa[:, 1:], X[:3, :3], qb[:, 1:]) < 0))


@pytest.mark.parametrize("method", AXXB_METHODS)
def test_motions_of_180_deg_and_quaternion_signs(method):
    """Half-turn motions: the axis sign, the log branch and q / -q differ between A and B; still exact."""
    n_disagree = 0
    for seed in range(4):
        X = make_transform(Rotation.random(random_state=seed).as_matrix(), [0.05, -0.03, 0.07])
        Y = make_transform(Rotation.random(random_state=seed + 50).as_matrix(), [0.5, 0.1, 0.2])
        A, B = _poses_with_half_turns(X, Y, seed=seed)
        for pairs in (np.array([[0, k] for k in range(1, 6)]), all_pairs(len(A))):
            Am, Bm = motions(A, B, pairs)
            assert np.rad2deg(rotation_angle(Am[:, :3, :3])).max() > 179.99
            n_disagree += _sign_disagreements(Am, Bm, X)
            r, t = err(solve_axxb(Am, Bm, method), X)
            assert r < 1e-9 and t < 1e-9, (seed, r, t)
    assert n_disagree > 0  # the data really have q_A and q_B of opposite signs


def _orthogonal_half_turns(seed, translate=True, n_turns=3):
    """Poses 1..n_turns differ from pose 0 by half turns about orthogonal axes. From the rotations alone these
    motions leave R_X four-fold ambiguous (a half turn about an axis commutes with the half turns about the two
    axes orthogonal to it), so only the translations can fix the axis signs."""
    rng = np.random.default_rng(seed)
    X = make_transform(Rotation.random(random_state=seed).as_matrix(), [0.05, -0.03, 0.07] if translate else 0.0)
    R0 = Rotation.random(random_state=seed + 100).as_matrix()
    R = np.array([R0] + [R0 @ so3_exp(np.pi * e) for e in np.eye(3)[:n_turns]])
    A = make_transform(R, rng.normal(scale=0.3, size=(n_turns + 1, 3)) if translate else np.zeros(3))
    pairs = np.array([[0, k] for k in range(1, n_turns + 1)])
    return (*motions(A, A @ X, pairs), X)


@pytest.mark.parametrize("method", AXXB_METHODS)
def test_half_turns_only(method):
    """Every motion a half turn: solved when the translations decide between the rotation solutions, raised when
    they do not (pure rotations) instead of returning one of the candidates."""
    n_disagree = 0
    for seed in range(12):
        for n_turns in (2, 3):
            Am, Bm, X = _orthogonal_half_turns(seed, n_turns=n_turns)
            n_disagree += _sign_disagreements(Am, Bm, X)
            r, t = err(solve_axxb(Am, Bm, method), X)
            assert r < 1e-9 and t < 1e-9, (seed, n_turns, r, t)
    assert n_disagree > 0
    Am, Bm, X = _orthogonal_half_turns(0, translate=False)
    with pytest.raises(DegenerateDataError, match=r"the rotation of X is ambiguous: .* half turns"):
        solve_axxb(Am, Bm, method)


@pytest.mark.parametrize("method", AXXB_METHODS)
def test_noisy_motions_near_180_deg(method):
    """With noise, half turns come out as 179.9x deg on one side and 180.0x (i.e. the other axis sign) on the other."""
    noise_rad = np.deg2rad(0.05)
    n_disagree = 0
    for seed in range(3):
        rng = np.random.default_rng(seed)
        X = make_transform(Rotation.random(random_state=seed + 3).as_matrix(), [0.05, -0.03, 0.07])
        Y = make_transform(Rotation.random(random_state=seed + 60).as_matrix(), [0.5, 0.1, 0.2])
        A, B = _poses_with_half_turns(X, Y, n_generic=6, seed=seed)
        n = len(A)
        A = A @ se3_exp(np.hstack([rng.normal(scale=noise_rad, size=(n, 3)), rng.normal(scale=2e-4, size=(n, 3))]))
        B = B @ se3_exp(np.hstack([rng.normal(scale=noise_rad, size=(n, 3)), rng.normal(scale=2e-4, size=(n, 3))]))
        Am, Bm = motions(A, B, all_pairs(n))
        n_disagree += _sign_disagreements(Am, Bm, X)
        r, t = err(solve_axxb(Am, Bm, method), X)
        # The bound of noise_tolerance with this noise: 0.05 deg and 0.2 mm per axis on both A_i and B_i, so
        # s_r = sqrt(2) 0.05 deg, s_t = sqrt(s_t_A^2 + s_t_B^2 + (lever s_r)^2) with the 0.4 m typical distance
        # between the poses as lever.
        s_r = np.sqrt(2) * noise_rad
        s_t = np.hypot(np.sqrt(2) * 2e-4, 0.4 * s_r)
        gain = np.sqrt(3) * np.sqrt(2) / np.sqrt(n)
        assert r < 4 * gain * s_r, (seed, r / (4 * gain * s_r))
        assert t < 4 * gain * s_t, (seed, t / (4 * gain * s_t))
    assert n_disagree > 0


@pytest.mark.parametrize("method", AXXB_METHODS)
def test_tiny_rotation_pairs_do_not_wreck_the_result(method):
    """Each view measured twice (fresh noise, same true pose): the pairs of twins rotate by ~0.1 deg, pure noise."""
    for setup in SETUPS:
        for seed in range(3):
            ds1 = simulate_poses(setup, 15, NOISE, rng=seed)
            ds2 = simulate_poses(setup, 15, NOISE, rng=seed)  # same scene ...
            rng = np.random.default_rng(100 + seed)  # ... measured again with fresh noise
            E2 = perturb_robot(ds2.scene.T_base_ee, NOISE.robot_rot_deg, NOISE.robot_trans_mm, rng)
            C2 = perturb_camera(ds2.scene.T_cam_target, NOISE, rng)
            E = np.concatenate([ds1.T_base_ee, E2])
            C = np.concatenate([ds1.T_cam_target, C2])
            A_abs, B_abs = absolute_form(setup, E, C)
            Am, Bm = motions(A_abs, B_abs, all_pairs(30))
            angles = np.rad2deg(rotation_angle(Am[:, :3, :3]))
            assert (angles < 0.5).sum() >= 15  # the twins
            tol_r, tol_t = noise_tolerance(NOISE, 15)
            r, t = err(solve_axxb(Am, Bm, method), ds1.scene.X)
            assert r < tol_r and t < tol_t, (setup, seed, np.rad2deg(r), t * 1e3)
    # noise-free twins: identity motions among the others, still exact
    sc = make_scene("eye_in_hand", 10, rng=5)
    A_abs, B_abs = absolute_form("eye_in_hand", sc.T_base_ee, sc.T_cam_target)
    A_abs, B_abs = np.concatenate([A_abs, A_abs]), np.concatenate([B_abs, B_abs])
    r, t = err(solve_axxb(*motions(A_abs, B_abs, all_pairs(20)), method), sc.X)
    assert r < 1e-9 and t < 1e-9


@pytest.mark.parametrize("method", AXXB_METHODS)
def test_pure_rotations(method):
    """No translation anywhere (a camera at the rotation centre of a spherical wrist): the joint formulations'
    translation rows are all zero, the rotation still follows and the translation is 0."""
    A_abs = make_transform(Rotation.random(8, random_state=1).as_matrix(), np.zeros(3))
    X = make_transform(Rotation.random(random_state=2).as_matrix(), np.zeros(3))
    Am, Bm = motions(A_abs, invert(X) @ A_abs @ X, all_pairs(8))
    r, t = err(solve_axxb(Am, Bm, method), X)
    assert r < 1e-9 and t < 1e-12


# ----------------------------------------------------------------------------------------------------------------
# degenerate data raise, with the measured quantity
# ----------------------------------------------------------------------------------------------------------------
def _consistent(A_abs, seed=0):
    X = make_transform(Rotation.random(random_state=seed).as_matrix(), [0.05, -0.03, 0.07])
    Y = make_transform(Rotation.random(random_state=seed + 1).as_matrix(), [0.5, 0.1, 0.2])
    return invert(Y) @ A_abs @ X


@pytest.mark.parametrize("method", AXXB_METHODS)
def test_two_poses_raise(method):
    sc = make_scene("eye_in_hand", 2, rng=0)
    Am, Bm = motions(*absolute_form("eye_in_hand", sc.T_base_ee, sc.T_cam_target), np.array([[0, 1]]))
    with pytest.raises(DegenerateDataError, match=r"only 1 motion between poses; need at least 2 .* at least 3 poses"):
        solve_axxb(Am, Bm, method)


@pytest.mark.parametrize("method", AXXB_METHODS)
def test_single_rotation_axis_raises(method):
    """A SCARA-like robot: every flange rotation about the base z axis (and so about the flange z)."""
    rng = np.random.default_rng(0)
    angles = np.deg2rad(rng.uniform(-90, 90, 14))
    A_abs = make_transform(so3_exp(angles[:, None] * np.array([0.0, 0.0, 1.0])), rng.normal(scale=0.2, size=(14, 3)))
    Am, Bm = motions(A_abs, _consistent(A_abs), make_pairs(A_abs, rng=0))
    with pytest.raises(DegenerateDataError, match=r"rotation axes of \d+ motions span 0(\.0+)? deg .* need rotations "
                       r"about at least two non-parallel axes .*translation of X along it cannot be determined") as ei:
        solve_axxb(Am, Bm, method)
    assert ei.value.quantity == "axis_spread_deg" and ei.value.value < 1e-6


@pytest.mark.parametrize("method", AXXB_METHODS)
def test_no_rotation_raises(method):
    rng = np.random.default_rng(1)
    A_abs = make_transform(np.broadcast_to(np.eye(3), (10, 3, 3)), rng.normal(scale=0.2, size=(10, 3)))
    Am, Bm = motions(A_abs, _consistent(A_abs), all_pairs(10))
    with pytest.raises(DegenerateDataError, match=r"largest rotation between poses is 0 deg; rotate the flange by at "
                       "least 10-30 deg between poses"):
        solve_axxb(Am, Bm, method)
    # tiny rotations only (0.3 deg): the same, with the figure
    A_abs = A_abs @ make_transform(so3_exp(np.deg2rad(0.15) * rng.normal(size=(10, 3)) / np.sqrt(3)), np.zeros(3))
    Am, Bm = motions(A_abs, _consistent(A_abs), all_pairs(10))
    with pytest.raises(DegenerateDataError, match=r"largest rotation between poses is 0\.\d+ deg") as ei:
        solve_axxb(Am, Bm, method)
    assert ei.value.quantity == "max_rotation_deg" and 0 < ei.value.value < 1


def test_input_errors():
    Am, Bm, _ = dataset_motions("eye_in_hand", 8, 0)
    with pytest.raises(InvalidInputError, match=r"A has \d+, B has \d+"):
        solve_axxb(Am, Bm[:-1])
    with pytest.raises(InvalidInputError, match="method: expected one of tsai, park"):
        solve_axxb(Am, Bm, "opencv")
    with pytest.raises(InvalidInputError, match=r"weights\[2\]"):
        solve_axxb(Am, Bm, weights=np.r_[1.0, 1.0, -1.0, np.ones(len(Am) - 3)])
    with pytest.raises(InvalidInputError, match="weights: expected shape"):
        solve_axxb(Am, Bm, weights=np.ones(3))
    bad = Am.copy()
    bad[1, :3, :3] *= 1.01
    with pytest.raises(InvalidInputError, match=r"A\[1\]: rotation is not orthonormal"):
        solve_axxb(bad, Bm)


# ----------------------------------------------------------------------------------------------------------------
# method specifics
# ----------------------------------------------------------------------------------------------------------------
def test_tsai_is_the_textbook_formula():
    """Away from 180 deg (no pre-rotation, no sign flips), "tsai" is exactly the equations of Tsai and Lenz (the
    translation over the motions read in both directions)."""
    X_true = make_transform(so3_exp([0.3, -0.2, 0.5]), [0.05, -0.03, 0.07])
    Am, Bm, _ = dataset_motions("eye_in_hand", 15, 1, NOISE, X=X_true)
    keep = np.rad2deg(np.minimum(rotation_angle(Am[:, :3, :3]), rotation_angle(Bm[:, :3, :3]))) >= 1.0
    assert np.rad2deg(rotation_angle(Am[:, :3, :3])).max() < 170
    Am, Bm = Am[keep], Bm[keep]
    P_A, P_B = tsai_rodrigues_from_matrix(Am[:, :3, :3]), tsai_rodrigues_from_matrix(Bm[:, :3, :3])
    Pp = np.linalg.lstsq(skew(P_A + P_B).reshape(-1, 3), (P_B - P_A).reshape(-1), rcond=None)[0]
    R_X = matrix_from_tsai_rodrigues(2 * Pp / np.sqrt(1 + Pp @ Pp))
    # translation: (I - R_A) t_X = t_A - R_X t_B over every motion read both ways (A_k and inv(A_k)), half weight
    Ar, Br = np.linalg.inv(Am), np.linalg.inv(Bm)
    C = np.concatenate([(np.eye(3) - Am[:, :3, :3]).reshape(-1, 3), (np.eye(3) - Ar[:, :3, :3]).reshape(-1, 3)])
    d = np.concatenate([(Am[:, :3, 3] - Bm[:, :3, 3] @ R_X.T).reshape(-1),
                        (Ar[:, :3, 3] - Br[:, :3, 3] @ R_X.T).reshape(-1)])
    t_X = np.linalg.lstsq(C, d, rcond=None)[0]
    X = solve_axxb(Am, Bm, "tsai")
    np.testing.assert_allclose(X[:3, :3], R_X, atol=1e-12)
    np.testing.assert_allclose(X[:3, 3], t_X, atol=1e-12)


def test_andreff_unknown_scale():
    for setup in SETUPS:
        Am, Bm, ds = dataset_motions(setup, 15, 2)
        Bs = Bm.copy()
        Bs[:, :3, 3] *= 0.37  # camera translations in an unknown unit (structure from motion)
        X, scale = solve_axxb_andreff_scale(Am, Bs)
        r, t = err(X, ds.scene.X)
        assert r < 1e-9 and t < 1e-9
        assert abs(scale - 1 / 0.37) < 1e-9 * scale
        # each side's length unit can change independently
        Am_mm = Am.copy()
        Am_mm[:, :3, 3] *= 1000
        X_mm, scale_mm = solve_axxb_andreff_scale(Am_mm, Bs)
        assert rotation_distance(X_mm, X) < 1e-9
        np.testing.assert_allclose(X_mm[:3, 3], 1000 * X[:3, 3], rtol=1e-9)
        assert abs(scale_mm - 1000 * scale) < 1e-9 * scale_mm
    # With noise. Look-at views keep the target near the optical axis, so a camera translation is mostly
    # (I - R_B) c, c the target centre in the camera frame: nearly the columns that multiply t_X. The scale is then
    # determined only by the variation of the viewing distance (0.35-0.65 m), and its error (relative, about
    # s_t / (0.3 m sqrt(n)) amplified by that near-collinearity) moves t_X along: the translation bound is 3x the
    # known-scale one, the rotation bound unchanged (rotations do not involve the scale).
    for seed in range(4):
        Am, Bm, ds = dataset_motions("eye_in_hand", 20, seed, NOISE)
        Bs = Bm.copy()
        Bs[:, :3, 3] *= 2.5
        X, scale = solve_axxb_andreff_scale(Am, Bs)
        tol_r, tol_t = noise_tolerance(NOISE, 20)
        r, t = err(X, ds.scene.X)
        assert r < tol_r and t < 3 * tol_t, (seed, r / tol_r, t / tol_t)
        assert abs(scale * 2.5 - 1) < 0.02


def test_andreff_unknown_scale_needs_camera_translation():
    rng = np.random.default_rng(0)
    R = Rotation.random(8, random_state=1).as_matrix()
    A_abs = make_transform(R, rng.normal(scale=0.2, size=(8, 3)))
    X = make_transform(so3_exp([0.1, 0.2, 0.3]), np.zeros(3))  # camera at the flange origin ...
    A_abs[:, :3, 3] = 0.0  # ... and the flange only rotating: the camera never translates
    Am, Bm = motions(A_abs, invert(X) @ A_abs @ X, all_pairs(8))
    with pytest.raises(DegenerateDataError, match="scale cannot be determined"):
        solve_axxb_andreff_scale(Am, Bm)


# ----------------------------------------------------------------------------------------------------------------
# real data
# ----------------------------------------------------------------------------------------------------------------
DATASETS = Path(__file__).resolve().parents[1] / ".." / "shared" / "datasets"


def _franka_charuco():
    """kvasios/franka-handeye: 12 eye-in-hand views with the author's ChArUco target poses (SOURCE.md there)."""
    root = DATASETS / "franka-charuco-kvasios" / "data"
    if not root.is_dir():
        pytest.skip(f"dataset not found: {root}")
    E, C = [], []
    for d in sorted((root / "captured-data").glob("pose_*")):
        j = json.loads((d / "data.json").read_text())
        E.append(np.array(j["O_T_EE"], dtype=float).reshape(4, 4))  # row-major T_base_ee, metres
        C.append(make_transform(so3_exp(np.ravel(j["T_cam_target_rvec"])), np.ravel(j["T_cam_target_tvec"])))
    E = np.array(E)
    E[:, :3, :3] = project_to_so3(E[:, :3, :3])  # stored with ~1e-5 rounding: not orthonormal to 1e-6
    ref = np.array(json.loads((root / "hand-eye-calibration-output" / "calibration_result.json").read_text())[
        "T_cam_gripper"])
    return E, np.array(C), ref


@pytest.mark.realdata
@pytest.mark.parametrize("method", AXXB_METHODS)
def test_real_data_unit_invariance(method):
    """On real data (where OpenCV's Andreff moves by 1.1 deg and 10 mm between metres and millimetres) the result
    is the same transform in either unit, and near the author's published result (OpenCV Daniilidis, with a
    consistency error of 2.8 +- 2.0 mm; a plausibility check only, not a validation)."""
    E, C, ref = _franka_charuco()
    A_abs, B_abs = absolute_form("eye_in_hand", E, C)
    Am, Bm = motions(A_abs, B_abs, make_pairs(A_abs, "all"))
    X = solve_axxb(Am, Bm, method)
    Am[:, :3, 3] *= 1000.0
    Bm[:, :3, 3] *= 1000.0
    X_mm = solve_axxb(Am, Bm, method)
    assert rotation_distance(X, X_mm) < 1e-9
    np.testing.assert_allclose(X_mm[:3, 3], 1000.0 * X[:3, 3], rtol=1e-9)
    assert np.rad2deg(rotation_distance(X, ref)) < 1.0 and translation_distance(X, ref) < 0.003
