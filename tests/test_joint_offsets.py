"""Joint zero-offset errors of the arm, estimated in the reprojection adjustment from the recorded joint angles.

Ground truth: the simulator's arm (UR5e DH) with systematic joint offsets (``KinematicErrors.delta_theta_deg``):
the images come from the true arm, the controller reports the nominal model's pose of its joint readings. The
estimated offsets must match the simulator's within their reported uncertainty, and X must be recovered as if the
robot had no systematic error. The kinematics' derivatives are checked against finite differences, and the Panda
model against the Franka dataset's recorded poses.
"""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from handeyecal.cli import main
from handeyecal.errors import InvalidInputError
from handeyecal.kinematics import PANDA, UR5E, UR10E
from handeyecal.refine import CornerObservations, refine_reprojection, tangent_error
from handeyecal.refine.reprojection import _Intrinsics, _Kinematics, _ReprojectionModel
from handeyecal.se3 import invert, se3_exp, se3_log
from handeyecal.simulate import KinematicErrors, NoiseModel
from handeyecal.simulate.dataset import read_ground_truth, render_dataset, simulate_dataset
from realdata import DATASETS_DIR
from test_refine_reprojection import dense_jacobian, fd_jacobian

OFFSETS_DEG = (0.0, 0.25, -0.2, 0.3, -0.15, 0.0)  # joints 2-5 off; 1 and 6 are absorbed by X and Y


@pytest.mark.parametrize("robot", [UR5E, UR10E, PANDA], ids=lambda r: r.name)
def test_joint_twists_match_finite_differences(robot):
    q = np.random.default_rng(0).uniform(-2, 2, size=(5, robot.n_joints))
    T, K = robot.joint_twists(q)
    np.testing.assert_allclose(T, robot.fk(q), atol=1e-15)
    h = 1e-6
    for j in range(robot.n_joints):
        e = np.zeros(robot.n_joints)
        e[j] = h
        col = se3_log(invert(robot.fk(q - e)) @ robot.fk(q + e)) / (2 * h)
        np.testing.assert_allclose(K[:, :, j], col, atol=1e-8)


def test_panda_model_reproduces_the_franka_controllers_poses():
    root = DATASETS_DIR / "franka-charuco-kvasios" / "data" / "captured-data"
    if not root.is_dir():
        pytest.skip(f"public dataset not available at {root}")
    docs = [json.loads(p.read_text()) for p in sorted(root.glob("pose_*/data.json"))]
    q = np.array([d["joint_pose"] for d in docs])
    E = np.array([np.array(d["O_T_EE"]).reshape(4, 4) for d in docs])
    tool = invert(PANDA.fk(q)) @ E  # O_T_EE = fk(q) @ Franka Hand TCP: the same constant in every view
    assert np.abs(tool - tool[0]).max() < 1e-9
    np.testing.assert_allclose(tool[0][:3, 3], [0.0, 0.0, 0.1034], atol=1e-6)


@pytest.mark.parametrize("setup", ["eye_in_hand", "eye_to_hand"])
@pytest.mark.parametrize("robot_free", [True, False])
def test_model_jacobian_with_joint_offsets_matches_finite_differences(setup, robot_free):
    from test_refine_reprojection import CAM, simulate

    scene, obs, E = simulate(setup, n_views=4, seed=2)
    rng = np.random.default_rng(0)
    q = rng.normal(size=(4, 6))
    tool = se3_exp(np.array([0.3, -0.2, 0.5, 0.01, 0.02, 0.1]))  # a TCP frame that is not the flange
    kin = _Kinematics(UR5E, q, UR5E.fk(q), tool, np.arange(1, 5), np.deg2rad(2.0))
    model = _ReprojectionModel(setup, obs.xyz_target, obs.uv, obs.view, E, _Intrinsics.from_camera(CAM),
                               np.zeros(0, np.intp), scene.X, scene.Y, robot_free, True, 1.03, kin, np.full(4, 0.01))
    x = rng.normal(size=model.n_params) * 1e-2
    J, J_fd = dense_jacobian(model, x), fd_jacobian(model, x)
    scale = np.abs(J_fd).max(axis=0) + 1e-12
    assert np.max(np.abs(J - J_fd).max(axis=0) / scale) < 5e-6


def _arm_views(setup, seed, n_views=16, sigma_px=0.2):
    """A UR5e whose joints 2-5 are off by OFFSETS_DEG; corners projected exactly plus pixel noise."""
    data = render_dataset(setup=setup, n_views=n_views, seed=seed, robot="ur5e",
                          kinematics=KinematicErrors(delta_theta_deg=OFFSETS_DEG),
                          noise=NoiseModel(robot_rot_deg=0.005, robot_trans_mm=0.02))
    rng = np.random.default_rng(seed)
    obj = data.target.object_points()
    uv = [u + rng.normal(scale=sigma_px, size=u.shape) for u in data.point_uv]
    obs = CornerObservations.from_views(data.point_ids, uv, obj)
    return data, obs


@pytest.mark.parametrize("setup", ["eye_in_hand", "eye_to_hand"])
def test_joint_offsets_are_recovered_and_x_with_them(setup):
    data, obs = _arm_views(setup, seed=3)
    E, q = data.T_base_ee_reported, data.q_reported
    res = refine_reprojection(obs, E, data.camera, setup, T_cam_target=data.scene.T_cam_target, joints=q,
                              robot="ur5e")
    est, sig = np.rad2deg(res.joint_offsets), np.rad2deg(res.joint_offsets_sigma)
    assert np.isnan(sig[[0, 5]]).all() and est[0] == est[5] == 0.0
    truth = np.array(OFFSETS_DEG)
    assert np.all(np.abs(est[1:5] - truth[1:5]) < 4.0 * sig[1:5]), (est, sig)
    assert np.all(sig[1:5] < 0.05)
    cov = res.uncertainty.cov_X
    assert np.all(np.abs(tangent_error(res.X, data.scene.X)) < 4.5 * np.sqrt(np.diag(cov)))
    # the same data without the joint angles: the systematic error lands in X and in the robot noise
    plain = refine_reprojection(obs, E, data.camera, setup, T_cam_target=data.scene.T_cam_target)
    assert plain.sigma_robot_rotation_deg > 3 * res.sigma_robot_rotation_deg
    e_plain = np.linalg.norm(tangent_error(plain.X, data.scene.X)[3:])
    e_kin = np.linalg.norm(tangent_error(res.X, data.scene.X)[3:])
    assert e_kin < e_plain


def test_joint_inputs_are_checked():
    data, obs = _arm_views("eye_in_hand", seed=4, n_views=6)
    E, q = data.T_base_ee_reported, data.q_reported
    args = (obs, E, data.camera, "eye_in_hand")
    with pytest.raises(InvalidInputError, match="joints: given without robot"):
        refine_reprojection(*args, T_cam_target=data.scene.T_cam_target, joints=q)
    with pytest.raises(InvalidInputError, match=r"joints: expected shape \(6, 7\)"):
        refine_reprojection(*args, T_cam_target=data.scene.T_cam_target, joints=q, robot="panda")
    swapped = q[:, ::-1]  # joints in the wrong order: the poses no longer belong to them
    with pytest.raises(InvalidInputError, match="is it the right robot, are the joints in order and in radians"):
        refine_reprojection(*args, T_cam_target=data.scene.T_cam_target, joints=swapped, robot="ur5e")


def test_joints_config_block_end_to_end(tmp_path, capsys):
    out = tmp_path / "data"
    simulate_dataset(out, setup="eye_in_hand", n_views=14, seed=5, robot="ur5e",
                     kinematics=KinematicErrors(delta_theta_deg=OFFSETS_DEG),
                     noise=NoiseModel(robot_rot_deg=0.005, robot_trans_mm=0.02))
    cfg = out / "config.yaml"
    base = cfg.read_text()
    cfg.write_text(base + "joints: {model: ur5e, file: robot_joints.csv}\n")
    assert main(["calibrate", str(cfg), "--out", str(tmp_path / "o"), "--quiet", "--no-report"]) == 0
    data = json.loads((tmp_path / "o" / "result.json").read_text())
    kin = data["refinement"]["kinematics"]
    truth = read_ground_truth(out)
    est = np.array(kin["joint_offsets_deg"])
    sig = np.array([np.nan if s is None else s for s in kin["joint_offsets_sigma_deg"]])
    assert np.all(np.abs(est[1:5] - np.array(OFFSETS_DEG)[1:5]) < 4.0 * sig[1:5]), (est, sig)
    X = np.array(data["hand_eye"]["matrix"])
    sigma_mm = np.array(data["uncertainty"]["T_ee_cam"]["sigma_translation_mm"])
    assert np.all(np.abs(tangent_error(X, truth.X)[3:]) * 1e3 < 4.5 * sigma_mm)
    # config errors: one line, exit 2 or 3, no traceback
    capsys.readouterr()
    cfg.write_text(base + "joints: {model: ur3, file: robot_joints.csv}\n")
    assert main(["calibrate", str(cfg), "--out", str(tmp_path / "e1"), "--quiet"]) == 2
    assert "joints.model: expected one of fr3, panda, ur10e, ur5e" in capsys.readouterr().err
    lines = (out / "robot_joints.csv").read_text().splitlines()
    shutil.copy(out / "robot_joints.csv", out / "short.csv")
    (out / "short.csv").write_text("\n".join(lines[:-1]) + "\n")
    cfg.write_text(base + "joints: {model: ur5e, file: short.csv}\n")
    assert main(["calibrate", str(cfg), "--out", str(tmp_path / "e2"), "--quiet"]) == 3
    assert "short.csv: 13 rows of joint angles but 14 views" in capsys.readouterr().err
    (out / "bad.csv").write_text("\n".join([*lines[:3], "0.1, 0.2, oops, 0.4, 0.5, 0.6", *lines[4:]]) + "\n")
    cfg.write_text(base + "joints: {model: ur5e, file: bad.csv}\n")
    assert main(["calibrate", str(cfg), "--out", str(tmp_path / "e3"), "--quiet"]) == 3
    assert "bad.csv line 4: expected 6 joint angles" in capsys.readouterr().err


def test_joints_with_images_or_tracker_poses_and_refine_key_without_joints_refused(tmp_path):
    from handeyecal.errors import ConfigError
    from handeyecal.io.config import parse_config

    (tmp_path / "poses.csv").write_text("0,0,0,1,0,0,0\n")
    (tmp_path / "img.png").write_bytes(b"")
    (tmp_path / "j.csv").write_text("0,0,0,0,0,0\n")
    base = {"setup": "eye_in_hand", "images": "img.png", "target": {"type": "chessboard", "cols": 9, "rows": 6,
            "square": 0.025}, "robot_poses": {"file": "poses.csv", "format": "xyz_quat", "quaternion_order": "wxyz"},
            "joints": {"model": "ur5e", "file": "j.csv"}}
    parse_config(base, tmp_path)  # images: used by method auto (a closed form named by the user has no robot model)
    tracker = {**{k: v for k, v in base.items() if k not in ("images", "target")},
               "target_poses": {"file": "poses.csv", "format": "xyz_quat", "quaternion_order": "wxyz"}}
    assert parse_config(tracker, tmp_path).joints.model == "ur5e"  # the pose-level refinement estimates them too
    no_joints = {k: v for k, v in base.items() if k != "joints"}
    with pytest.raises(ConfigError, match=r"refine\.joint_offsets: needs a joints block"):
        parse_config({**no_joints, "refine": {"joint_offsets": True}}, tmp_path)


def test_an_arm_given_by_its_dh_table_is_the_same_as_the_built_in_one(tmp_path):
    import yaml

    from handeyecal.errors import ConfigError
    from handeyecal.io.config import load_config

    out = tmp_path / "data"
    simulate_dataset(out, setup="eye_in_hand", n_views=10, seed=6, robot="ur5e",
                     kinematics=KinematicErrors(delta_theta_deg=OFFSETS_DEG))
    cfg = out / "config.yaml"
    base = yaml.safe_load(cfg.read_text())
    dh = {"convention": "standard", "a": list(UR5E.a), "d": list(UR5E.d), "alpha": list(UR5E.alpha)}
    results = {}
    for name, block in (("model", {"model": "ur5e"}), ("dh", {"dh": dh})):
        cfg.write_text(yaml.safe_dump({**base, "joints": {**block, "file": "robot_joints.csv"}}))
        assert main(["calibrate", str(cfg), "--out", str(tmp_path / name), "--quiet", "--no-report"]) == 0
        results[name] = json.loads((tmp_path / name / "result.json").read_text())
    for key in ("hand_eye", "other"):
        np.testing.assert_allclose(results["dh"][key]["matrix"], results["model"][key]["matrix"], atol=1e-12)
    assert results["dh"]["refinement"]["kinematics"]["dh"]["a_m"] == list(UR5E.a)
    for bad, message in (
        ({"dh": {**dh, "convention": "craig"}}, "joints.dh: robot 'DH table from the config': convention must be"),
        ({"dh": {k: v for k, v in dh.items() if k != "alpha"}}, r"joints\.dh\.alpha: missing"),
        ({"dh": {**dh, "d": [0.1, 0.2]}}, "joints.dh: robot 'DH table from the config': a, d and alpha must have"),
        ({"dh": dh, "model": "ur5e"}, "joints: give exactly one of 'model'"),
    ):
        cfg.write_text(yaml.safe_dump({**base, "joints": {**bad, "file": "robot_joints.csv"}}))
        with pytest.raises(ConfigError, match=message):
            load_config(cfg)


# ----------------------------------------------------------------------------------------------------------------
# pose level: target poses from an external tracker (refine_poses), with the joint angles
# ----------------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("setup", ["eye_in_hand", "eye_to_hand"])
@pytest.mark.parametrize("robot_free", [True, False])
def test_pose_model_jacobian_with_joint_offsets_matches_finite_differences(setup, robot_free):
    from handeyecal.refine.posegraph import _PoseModel

    data, _ = _arm_views(setup, seed=2, n_views=5)
    rng = np.random.default_rng(1)
    q = data.q_reported
    tool = se3_exp(np.array([0.3, -0.2, 0.5, 0.01, 0.02, 0.1]))
    kin = _Kinematics(UR5E, q, UR5E.fk(q), tool, np.arange(1, 5), np.deg2rad(2.0))
    E = data.T_base_ee_reported @ tool  # a recorded frame that is not the flange
    L_inv = np.tile(np.diag(1.0 / np.r_[[1e-3] * 3, [5e-4] * 3]), (5, 1, 1))
    model = _PoseModel(setup, E, data.scene.T_cam_target, data.scene.X, data.scene.Y, L_inv, robot_free,
                       kin=kin, dq_ref=np.full(4, 0.01))
    x = rng.normal(size=model.n_params) * 1e-2
    J, J_fd = dense_jacobian(model, x), fd_jacobian(model, x)
    assert np.max(np.abs(J - J_fd).max(axis=0) / (np.abs(J_fd).max(axis=0) + 1e-12)) < 1e-6


def _tracker_poses(data, seed, rot_deg=0.01, trans_mm=0.05):
    """The true target poses of the simulated views, measured with isotropic tracker noise (left perturbation)."""
    rng = np.random.default_rng(seed + 100)
    n = data.scene.T_cam_target.shape[0]
    xi = np.concatenate([rng.normal(0, np.deg2rad(rot_deg), (n, 3)), rng.normal(0, trans_mm * 1e-3, (n, 3))], 1)
    return se3_exp(xi) @ data.scene.T_cam_target


@pytest.mark.parametrize("setup", ["eye_in_hand", "eye_to_hand"])
def test_pose_level_joint_offsets_are_recovered_and_x_with_them(setup):
    from handeyecal.refine import refine_poses

    data, _ = _arm_views(setup, seed=7, n_views=20)
    E, q = data.T_base_ee_reported, data.q_reported
    C = _tracker_poses(data, 7)
    res = refine_poses(E, C, setup, joints=q, robot="ur5e")
    est, sig = np.rad2deg(res.joint_offsets), np.rad2deg(res.joint_offsets_sigma)
    truth = np.array(OFFSETS_DEG)
    assert np.isnan(sig[[0, 5]]).all()
    assert np.all(np.abs(est[1:5] - truth[1:5]) < 4.0 * sig[1:5]), (est, sig)
    assert np.all(sig[1:5] < 0.05)
    assert np.all(np.abs(tangent_error(res.X, data.scene.X)) < 4.5 * np.sqrt(np.diag(res.uncertainty.cov_X)))
    plain = refine_poses(E, C, setup)
    e_plain = np.linalg.norm(tangent_error(plain.X, data.scene.X)[3:])
    e_kin = np.linalg.norm(tangent_error(res.X, data.scene.X)[3:])
    assert e_kin < 0.5 * e_plain, (e_kin, e_plain)


@pytest.mark.parametrize("setup", ["eye_in_hand", "eye_to_hand"])
def test_pose_level_joint_offsets_with_per_view_covariances(setup):
    """Tracker poses with anisotropic per-view noise (depth 5x the lateral error), their covariances given: the
    offsets, X and the robot noise are estimated together (this combination once failed on the view test)."""
    from handeyecal.refine import refine_poses

    data, _ = _arm_views(setup, seed=11, n_views=20)
    E, q = data.T_base_ee_reported, data.q_reported
    n = E.shape[0]
    rng = np.random.default_rng(5)
    sd = np.r_[[np.deg2rad(0.01)] * 3, 2e-5, 2e-5, 1e-4]  # rotation rad; lateral and depth translation m
    cov = np.empty((n, 6, 6))
    xi = np.empty((n, 6))
    for i in range(n):
        Q, _ = np.linalg.qr(rng.normal(size=(3, 3)))  # rotation axes of each view's error differ
        B = np.zeros((6, 6))
        B[:3, :3], B[3:, 3:] = Q, np.eye(3)
        cov[i] = B @ np.diag(sd**2) @ B.T
        xi[i] = np.linalg.cholesky(cov[i]) @ rng.normal(size=6)
    C = se3_exp(xi) @ data.scene.T_cam_target
    res = refine_poses(E, C, setup, joints=q, robot="ur5e", cov_cam=cov)
    est, sig = np.rad2deg(res.joint_offsets), np.rad2deg(res.joint_offsets_sigma)
    assert np.all(np.abs(est[1:5] - np.array(OFFSETS_DEG)[1:5]) < 4.0 * sig[1:5]), (est, sig)
    assert np.all(sig[1:5] < 0.05)
    assert np.isfinite(res.sigma_robot_rotation_rad) and np.isfinite(res.sigma_robot_translation_m)
    assert res.views.used.all()
    assert np.all(np.abs(tangent_error(res.X, data.scene.X)) < 4.5 * np.sqrt(np.diag(res.uncertainty.cov_X)))


def test_tracker_config_with_joints_end_to_end(tmp_path):
    """A target_poses config (external tracker) with a joints block: the offsets are estimated and reported, the
    leave-one-out folds estimate them again, and X is closer to the truth than without the joints."""
    from scipy.spatial.transform import Rotation

    data, _ = _arm_views("eye_to_hand", seed=8, n_views=16)
    C = _tracker_poses(data, 8)
    E, q = data.T_base_ee_reported, data.q_reported

    def rows(T):
        quat = Rotation.from_matrix(T[:, :3, :3]).as_quat()  # x, y, z, w
        return "\n".join(",".join(f"{v:.12g}" for v in (*t[:3, 3], w, x, y, z))
                         for t, (x, y, z, w) in zip(T, quat, strict=True)) + "\n"

    (tmp_path / "robot.csv").write_text(rows(E))
    (tmp_path / "tracker.csv").write_text(rows(C))
    (tmp_path / "joints.csv").write_text("\n".join(",".join(f"{v:.12g}" for v in r) for r in q) + "\n")
    fmt = '{format: xyz_quat, quaternion_order: wxyz}'
    base = (f"setup: eye_to_hand\nrobot_poses: {{file: robot.csv, {fmt[1:-1]}}}\n"
            f"target_poses: {{file: tracker.csv, {fmt[1:-1]}}}\n")
    results = {}
    for name, extra in (("joints", "joints: {model: ur5e, file: joints.csv}\n"), ("plain", "")):
        cfg = tmp_path / f"{name}.yaml"
        cfg.write_text(base + extra)
        assert main(["calibrate", str(cfg), "--out", str(tmp_path / name), "--quiet", "--no-report"]) == 0
        results[name] = json.loads((tmp_path / name / "result.json").read_text())
    res = results["joints"]
    assert res["method"] == "ml_poses"
    kin = res["refinement"]["kinematics"]
    assert kin["model"] == "ur5e" and kin["joints_estimated"] == [2, 3, 4, 5]
    est = np.array(kin["joint_offsets_deg"])
    sig = np.array([np.nan if s is None else s for s in kin["joint_offsets_sigma_deg"]])
    assert np.all(np.abs(est[1:5] - np.array(OFFSETS_DEG)[1:5]) < 4.0 * sig[1:5]), (est, sig)
    assert "T_base_ee_model" in res["views"][0]
    assert res["validation"]["loo"]["fit"] == "pose_refinement"
    err = {k: np.linalg.norm(tangent_error(np.array(r["hand_eye"]["matrix"]), data.scene.X)[3:])
           for k, r in results.items()}
    assert err["joints"] < 0.5 * err["plain"], err
    loo = {k: r["validation"]["loo"]["summary"]["median_center_mm"] for k, r in results.items()}
    assert loo["joints"] < loo["plain"], loo
    # the spread of the fixed transform is measured with the flange poses the model used (corrected)
    spread = {k: r["validation"]["consistency"]["std_translation_mm"] for k, r in results.items()}
    assert spread["joints"] < 0.5 * spread["plain"], spread  # with the recorded poses it read 1.98 mm here
