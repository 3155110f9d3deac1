"""Every identifiable DH parameter of the arm, estimated in the refinement from the recorded joint angles.

Ground truth: the simulator's arm (UR5e, standard DH) whose true link offsets d, lengths a and joint zeros differ
from the nominal model (``KinematicErrors``); the images come from the true arm, the controller reports the
nominal model's pose of its joint readings. The DH derivatives are checked against finite differences (standard
and modified DH); the parameters reported as absorbed by X and Y are checked to be base or tool errors by forward
kinematics alone; the estimates must match the simulator's errors within their reported sigmas, and X must be
recovered as from a perfect arm.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy import stats

from handeyecal.cli import main
from handeyecal.errors import ConfigError, InvalidInputError
from handeyecal.kinematics import PANDA, UR5E, UR10E
from handeyecal.refine import CornerObservations, refine_poses, refine_reprojection, tangent_error
from handeyecal.refine.kinematic_model import KinematicOptions, _Kinematics, _kinematics
from handeyecal.refine.reprojection import _Intrinsics, _ReprojectionModel
from handeyecal.se3 import invert, se3_exp, se3_log
from handeyecal.simulate import KinematicErrors, NoiseModel
from handeyecal.simulate.dataset import read_ground_truth, render_dataset, simulate_dataset
from test_refine_reprojection import dense_jacobian, fd_jacobian

#: The true arm: link offsets and lengths off by up to 0.5 mm, joint zeros by up to 0.1 deg.
DELTA_A_MM = (0.3, -0.4, 0.5, -0.2, 0.35, 0.0)
DELTA_D_MM = (0.0, 0.25, -0.3, 0.45, -0.4, 0.0)
DELTA_THETA_DEG = (0.0, 0.08, -0.06, 0.1, -0.05, 0.0)
ERRORS = KinematicErrors(delta_a_mm=DELTA_A_MM, delta_d_mm=DELTA_D_MM, delta_theta_deg=DELTA_THETA_DEG)


@pytest.mark.parametrize("robot", [UR5E, UR10E, PANDA], ids=lambda r: r.name)
def test_dh_twists_match_finite_differences(robot):
    q = np.random.default_rng(1).uniform(-2, 2, size=(5, robot.n_joints))
    T, K = robot.dh_twists(q)
    J = robot.n_joints
    assert K.shape == (5, 6, 4 * J)
    np.testing.assert_allclose(T, robot.fk(q), atol=1e-15)
    np.testing.assert_allclose(K[:, :, :J], robot.joint_twists(q)[1], atol=1e-15)
    h = 1e-6
    for c in range(4 * J):
        e = np.zeros(4 * J)
        e[c] = h
        col = se3_log(invert(robot.with_dh_delta(-e).fk(q)) @ robot.with_dh_delta(e).fk(q)) / (2 * h)
        np.testing.assert_allclose(K[:, :, c], col, atol=1e-8, err_msg=robot.dh_parameter_names()[c])


def _absorbed_by_base_or_tool(robot, index, q, h=2e-3):
    """Whether changing one DH parameter moves every flange pose by one constant base or one constant tool
    transform (what X and Y absorb), by forward kinematics alone."""
    e = np.zeros(4 * robot.n_joints)
    e[index] = h
    F, G = robot.fk(q), robot.with_dh_delta(e).fk(q)
    base, tool = G @ invert(F), invert(F) @ G
    return bool(np.abs(base - base[0]).max() < 1e-12 or np.abs(tool - tool[0]).max() < 1e-12)


@pytest.mark.parametrize(("robot", "absorbed", "redundant"), [
    (UR5E, {"joint1.offset", "joint1.d", "joint6.offset", "joint6.d", "joint6.a", "joint6.alpha"},
     {"joint3.d", "joint4.d"}),
    (PANDA, {"joint1.offset", "joint1.d", "joint1.a", "joint1.alpha", "joint7.offset", "joint7.d"}, set()),
], ids=["UR5e standard DH", "Panda modified DH"])
def test_identifiability_holds_what_x_and_y_absorb(robot, absorbed, redundant):
    rng = np.random.default_rng(2)
    q = rng.uniform(-1.5, 1.5, size=(12, robot.n_joints))
    tool = se3_exp(np.array([0.1, -0.2, 0.3, 0.01, 0.0, 0.1]))
    E = robot.fk(q) @ tool
    kin = _kinematics(q, robot, True, None, E, "dh")
    names = robot.dh_parameter_names()
    held = {names[i]: why for i, why in kin.held}
    assert {n for n, why in held.items() if why.startswith("absorbed")} == absorbed
    assert {n for n, why in held.items() if why.startswith("an exact combination")} == redundant
    assert len(kin.free) == 4 * robot.n_joints - len(absorbed) - len(redundant)
    for i in range(4 * robot.n_joints):  # the ground truth of "absorbed": a constant base or tool change
        assert _absorbed_by_base_or_tool(robot, i, q) == (names[i] in absorbed), names[i]
    if redundant:  # the UR's d2, d3, d4 along parallel axes move the flange alike
        e2, e3 = np.zeros(24), np.zeros(24)
        e2[UR5E.n_joints + 1] = e3[UR5E.n_joints + 2] = 1e-3
        np.testing.assert_allclose(robot.with_dh_delta(e2).fk(q), robot.with_dh_delta(e3).fk(q), atol=1e-15)
    # the joint-offset model holds the first and last joint's offsets, as before
    offsets = _kinematics(q, robot, True, None, E, "offsets")
    np.testing.assert_array_equal(offsets.free, np.arange(1, robot.n_joints - 1))


@pytest.mark.parametrize("setup", ["eye_in_hand", "eye_to_hand"])
def test_model_jacobian_with_dh_parameters_matches_finite_differences(setup):
    from test_refine_reprojection import CAM, simulate

    scene, obs, E = simulate(setup, n_views=4, seed=2)
    rng = np.random.default_rng(0)
    q = rng.normal(size=(4, 6))
    tool = se3_exp(np.array([0.3, -0.2, 0.5, 0.01, 0.02, 0.1]))
    free = np.array([1, 3, 7, 9, 14, 15, 20])  # offsets, d, a, alpha of several joints
    kin = _Kinematics(UR5E, q, UR5E.fk(q), tool, free, 1.0, np.deg2rad(0.05) * np.ones(free.size), "dh")
    model = _ReprojectionModel(setup, obs.xyz_target, obs.uv, obs.view, E, _Intrinsics.from_camera(CAM),
                               np.zeros(0, np.intp), scene.X, scene.Y, True, False, 1.0, kin, np.full(7, 0.3))
    x = rng.normal(size=model.n_params) * 1e-2
    J, J_fd = dense_jacobian(model, x), fd_jacobian(model, x)
    assert np.max(np.abs(J - J_fd).max(axis=0) / (np.abs(J_fd).max(axis=0) + 1e-12)) < 5e-6


def _views(setup, seed, errors=ERRORS, n_views=24, sigma_px=0.2):
    data = render_dataset(setup=setup, n_views=n_views, seed=seed, robot="ur5e", kinematics=errors,
                          noise=NoiseModel(robot_rot_deg=0.005, robot_trans_mm=0.02))
    rng = np.random.default_rng(seed)
    uv = [u + rng.normal(scale=sigma_px, size=u.shape) for u in data.point_uv]
    return data, CornerObservations.from_views(data.point_ids, uv, data.target.object_points())


def _identifiable_truth():
    """The simulated errors as the estimated parameters see them: d3 and d4 (held, redundant with d2) in d2."""
    J = 6
    delta = np.r_[np.deg2rad(DELTA_THETA_DEG), 1e-3 * np.array(DELTA_D_MM), 1e-3 * np.array(DELTA_A_MM), np.zeros(J)]
    delta[J + 1] += delta[J + 2] + delta[J + 3]
    delta[[J + 2, J + 3]] = 0.0
    return delta


@pytest.mark.parametrize("setup", ["eye_in_hand", "eye_to_hand"])
def test_dh_errors_are_recovered_and_x_with_them(setup):
    data, obs = _views(setup, seed=3)
    E, q = data.T_base_ee_reported, data.q_reported
    res = refine_reprojection(obs, E, data.camera, setup, T_cam_target=data.scene.T_cam_target, joints=q,
                              robot="ur5e", kinematics="dh")
    kc = res.kinematics
    assert kc.model == "dh"
    truth = _identifiable_truth()
    free = kc.free
    z = (kc.delta[free] - truth[free]) / kc.sigma[free]
    assert np.all(np.abs(z) < 4.0), dict(zip(np.array(kc.names)[free], np.round(z, 2), strict=True))
    # chi-square over the estimated parameters, two-sided (p = 0.001 each side): sigmas neither too small nor loose
    lo, hi = stats.chi2.ppf([1e-3, 1 - 1e-3], free.size)
    assert lo < np.sum(z**2) < hi, (lo, np.sum(z**2), hi)
    # the well-determined ones are determined: the joint offsets to hundredths of a degree
    assert np.all(kc.sigma[1:5] < np.deg2rad(0.05)) and np.all(kc.data_share[1:5] > 0.99)
    assert kc.n_determined >= 8
    # X inside its region (chi-square 6 dof, p = 0.001); benchmarks/kinematics.py --links counts the coverage
    e = tangent_error(res.X, data.scene.X)
    assert float(e @ np.linalg.solve(res.uncertainty.cov_X, e)) < 22.5


def test_dh_model_on_a_perfect_arm_costs_little():
    """A perfect arm: the DH parameters are estimated near zero within their sigmas, X stays within its region,
    and its region is wider than with the joint offsets alone, not narrower."""
    data, obs = _views("eye_in_hand", seed=5, errors=KinematicErrors(), n_views=18)
    E, q = data.T_base_ee_reported, data.q_reported
    args = (obs, E, data.camera, "eye_in_hand")
    dh = refine_reprojection(*args, T_cam_target=data.scene.T_cam_target, joints=q, robot="ur5e", kinematics="dh")
    off = refine_reprojection(*args, T_cam_target=data.scene.T_cam_target, joints=q, robot="ur5e")
    kc = dh.kinematics
    z = kc.delta[kc.free] / kc.sigma[kc.free]
    assert np.all(np.abs(z) < 4.0)
    e_dh = tangent_error(dh.X, data.scene.X)
    assert float(e_dh @ np.linalg.solve(dh.uncertainty.cov_X, e_dh)) < 22.5
    # the extra parameters can only widen X's region: most along the tool axis (z), which the link offsets and
    # lengths of the wrist trade against (3.2x here, bounded by their 0.5 mm prior)
    ratio = np.sqrt(np.diag(dh.uncertainty.cov_X) / np.diag(off.uncertainty.cov_X))
    assert np.all(ratio >= 0.99) and np.all(ratio < 5.0), ratio


@pytest.mark.parametrize("setup", ["eye_in_hand", "eye_to_hand"])
def test_pose_level_dh_errors_are_recovered(setup):
    data, _ = _views(setup, seed=7, n_views=30)
    rng = np.random.default_rng(107)
    n = data.scene.T_cam_target.shape[0]
    xi = np.concatenate([rng.normal(0, np.deg2rad(0.01), (n, 3)), rng.normal(0, 0.05e-3, (n, 3))], 1)
    C = se3_exp(xi) @ data.scene.T_cam_target
    E, q = data.T_base_ee_reported, data.q_reported
    res = refine_poses(E, C, setup, joints=q, robot="ur5e", kinematics="dh")
    kc = res.kinematics
    truth = _identifiable_truth()
    z = (kc.delta[kc.free] - truth[kc.free]) / kc.sigma[kc.free]
    assert np.all(np.abs(z) < 4.0), np.round(z, 2)
    e = tangent_error(res.X, data.scene.X)
    assert float(e @ np.linalg.solve(res.uncertainty.cov_X, e)) < 22.5


def test_kinematic_options_are_checked():
    with pytest.raises(InvalidInputError, match="kinematics: expected one of offsets, dh"):
        KinematicOptions(model="full")
    with pytest.raises(InvalidInputError, match="length_prior_mm: expected a positive number"):
        KinematicOptions(model="dh", length_prior_mm=0.0)
    assert KinematicOptions.of({"model": "dh", "length_prior_mm": 0.2}).length_prior_mm == 0.2
    assert KinematicOptions.of("dh", offset_prior_deg=1.0).offset_prior_deg == 1.0
    with pytest.raises(InvalidInputError, match="kinematics: unknown option 'length_prior'"):
        KinematicOptions.of({"model": "dh", "length_prior": 0.2})


def test_config_with_full_dh_end_to_end(tmp_path):
    from handeyecal.io.config import parse_config

    out = tmp_path / "data"
    simulate_dataset(out, setup="eye_in_hand", n_views=16, seed=5, robot="ur5e", kinematics=ERRORS,
                     noise=NoiseModel(robot_rot_deg=0.005, robot_trans_mm=0.02))
    cfg = out / "config.yaml"
    base = cfg.read_text() + "joints: {model: ur5e, file: robot_joints.csv}\n"
    cfg.write_text(base + "refine: {kinematics: {model: dh, length_prior_mm: 0.5}}\n")
    assert main(["calibrate", str(cfg), "--out", str(tmp_path / "o"), "--quiet", "--no-report"]) == 0
    data = json.loads((tmp_path / "o" / "result.json").read_text())
    kin = data["refinement"]["kinematics"]
    assert kin["kinematic_model"] == "dh" and kin["model"] == "ur5e"
    held = {h["name"]: h["reason"] for h in kin["held"]}
    assert {"joint1.offset", "joint1.d", "joint6.a", "joint3.d", "joint4.d"} <= set(held)
    est = {p["name"]: p for p in kin["parameters"]}
    assert est["joint3.a"]["unit"] == "mm" and est["joint3.a"]["prior_sigma"] == 0.5
    truth = read_ground_truth(out)
    for name, value in (("joint3.a", DELTA_A_MM[2]), ("joint2.a", DELTA_A_MM[1]),
                        ("joint4.offset", DELTA_THETA_DEG[3])):
        assert abs(est[name]["estimate"] - value) < 4 * est[name]["sigma"], (name, est[name])
    X = np.array(data["hand_eye"]["matrix"])
    sigma_mm = np.array(data["uncertainty"]["T_ee_cam"]["sigma_translation_mm"])
    assert np.all(np.abs(tangent_error(X, truth.X)[3:]) * 1e3 < 4.5 * sigma_mm)
    # the views' model poses are the recorded ones corrected by every estimated DH parameter
    assert len(kin["dh_delta"]) == 24 and "T_base_ee_model" in data["views"][0]
    assert data["validation"]["loo"]["fit"]
    for bad, message in (("{kinematics: full}", "refine.kinematics: expected one of offsets, dh"),
                         ("{kinematics: {model: dh, length_prior: 1}}", "refine.kinematics"),
                         ("{kinematics: {model: dh, twist_prior_deg: -1}}", "twist_prior_deg: expected a positive")):
        with pytest.raises(ConfigError, match=message):
            import yaml

            parse_config(yaml.safe_load(base + f"refine: {bad}\n"), out)
