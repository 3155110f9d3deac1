"""DH kinematics of the simulator's robot models, checked against published poses and exact geometric properties."""

from __future__ import annotations

import numpy as np
import pytest

from handeyecal import InvalidInputError
from handeyecal.se3 import invert, make_transform, rotation_distance, so3_exp
from handeyecal.simulate.robot import UR5E, UR10E, KinematicErrors, get_robot, solve_configurations


def _rz(angle: float) -> np.ndarray:
    return make_transform(so3_exp([0.0, 0.0, angle]), np.zeros(3))


def test_ur5e_zero_configuration_is_the_published_stretched_pose():
    # All joints at 0: arm stretched along -x; flange at (a2 + a3, -(d4 + d6), d1 - d5), its z along -y of the base.
    T = UR5E.fk(np.zeros(6))
    np.testing.assert_allclose(T[:3, 3], [-0.425 - 0.3922, -(0.1333 + 0.0996), 0.1625 - 0.0997], atol=1e-12)
    np.testing.assert_allclose(T[:3, :3], [[1, 0, 0], [0, 0, -1], [0, 1, 0]], atol=1e-12)


def test_ur5e_upright_configuration():
    # q = (0, -90, 0, -90, 0, 0) deg: the arm points straight up (derived by hand from the DH table):
    # flange at (0, -(d4 + d6), d1 - a2 - a3 + d5), x axis along -x, z axis along -y of the base.
    T = UR5E.fk([0.0, -np.pi / 2, 0.0, -np.pi / 2, 0.0, 0.0])
    np.testing.assert_allclose(T[:3, 3], [0.0, -0.2329, 0.1625 + 0.425 + 0.3922 + 0.0997], atol=1e-12)
    np.testing.assert_allclose(T[:3, :3], [[-1, 0, 0], [0, 0, -1], [0, -1, 0]], atol=1e-12)


@pytest.mark.parametrize("robot", [UR5E, UR10E], ids=lambda r: r.name)
def test_first_and_last_joint_rotate_about_base_z_and_flange_z(robot):
    rng = np.random.default_rng(3)
    q = np.array(robot.q_home) + rng.normal(scale=0.4, size=6)
    T = robot.fk(q)
    d = 0.37
    q1 = q.copy()
    q1[0] += d
    np.testing.assert_allclose(robot.fk(q1), _rz(d) @ T, atol=1e-12)
    q6 = q.copy()
    q6[5] += d
    np.testing.assert_allclose(robot.fk(q6), T @ _rz(d), atol=1e-12)


def test_stacked_and_single_configurations_agree():
    q = np.random.default_rng(0).normal(size=(5, 6))
    T = UR5E.fk(q)
    assert T.shape == (5, 4, 4)
    for i in range(5):
        np.testing.assert_array_equal(T[i], UR5E.fk(q[i]))


def test_inverse_kinematics_reaches_random_poses():
    rng = np.random.default_rng(7)
    for _ in range(6):
        q_true = np.array(UR5E.q_home) + rng.uniform(-0.5, 0.5, 6)
        T_goal = UR5E.fk(q_true)
        q, ok = UR5E.ik(T_goal, rng=1)
        assert ok
        E = invert(T_goal) @ UR5E.fk(q)
        assert np.linalg.norm(E[:3, 3]) < 1e-9
        assert rotation_distance(E, np.eye(4)) < 1e-9


def test_unreachable_pose_is_reported_not_faked():
    T = make_transform(np.eye(3), [2.0, 0.0, 0.5])  # 2 m away: beyond a UR5e's 0.85 m reach
    q, ok = UR5E.ik(T, restarts=1, rng=0)
    assert not ok
    assert q.shape == (6,)
    views = solve_configurations(UR5E, T[None], rng=0)
    assert not views.ok[0]


def test_link_offset_error_shifts_the_flange_along_base_z():
    # d1 is the height of the shoulder along the base z axis: +1 mm there lifts every flange pose by exactly 1 mm.
    errs = KinematicErrors(delta_d_mm=(1.0, 0, 0, 0, 0, 0))
    true_arm = errs.true_robot(UR5E)
    q = np.random.default_rng(2).normal(size=(4, 6))
    shift = make_transform(np.eye(3), [0.0, 0.0, 1e-3])
    np.testing.assert_allclose(true_arm.fk(q), shift @ UR5E.fk(q), atol=1e-12)
    assert errs.has_systematic and not KinematicErrors(joint_noise_deg=0.01).has_systematic


def test_joint_offset_error_equals_a_joint_angle_change():
    errs = KinematicErrors(delta_theta_deg=(0, 0, 0.5, 0, 0, 0))
    q = np.array(UR5E.q_home)
    q_shifted = q.copy()
    q_shifted[2] += np.deg2rad(0.5)
    np.testing.assert_allclose(errs.true_robot(UR5E).fk(q), UR5E.fk(q_shifted), atol=1e-12)


def test_bad_input_raises_typed_errors():
    with pytest.raises(InvalidInputError, match="6 joint angles"):
        UR5E.fk(np.zeros(5))
    with pytest.raises(InvalidInputError, match="NaN"):
        UR5E.fk([0, 0, np.nan, 0, 0, 0])
    with pytest.raises(InvalidInputError, match="expected one of fr3, panda, scara, ur10e, ur5e"):
        get_robot("ur3")
    with pytest.raises(InvalidInputError, match="expected 6 values"):
        KinematicErrors(delta_a_mm=(1.0, 2.0)).true_robot(UR5E)
    assert get_robot("UR5e") is UR5E
