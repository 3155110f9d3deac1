"""Pose planning (``handeyecal.plan``, ``handeyecal plan``): constraints, predicted error against simulation,
planned against random poses, the pose writer, the next best pose and the command line."""

from __future__ import annotations

import itertools
import json
from pathlib import Path

import numpy as np
import pytest
import yaml
from scipy.stats import chi2, f

from handeyecal.cli import main
from handeyecal.io.poses import PoseSpec, load_poses, pose_text
from handeyecal.kinematics import get_robot
from handeyecal.plan import (
    STOP_FRACTION,
    PlanSetup,
    Workspace,
    next_best_pose,
    plan_header,
    plan_poses,
    predicted_sigma,
    views_information,
)
from handeyecal.refine import CornerObservations, crlb_reprojection, view_information
from handeyecal.se3 import invert, rotation_distance
from handeyecal.simulate.dataset import _plan_views, _robot_placement, default_camera, default_target
from handeyecal.simulate.poses import monte_carlo_x_errors

SIGMA_ROBOT = (float(np.deg2rad(0.02)), 0.15e-3)


@pytest.fixture(scope="module")
def setup_ur5e() -> PlanSetup:
    robot = get_robot("ur5e")
    target = default_target("chessboard")
    X, Y = _robot_placement("eye_in_hand", target, robot, np.random.default_rng(0))
    return PlanSetup("eye_in_hand", default_camera(), target, X, Y, robot=robot, distance_m=(0.35, 0.65),
                     max_tilt_deg=35.0, min_separation_deg=6.0, min_separation_mm=25.0, sigma_px=0.3,
                     sigma_robot=SIGMA_ROBOT, n_candidates=300)


@pytest.fixture(scope="module")
def plan8(setup_ur5e):
    return plan_poses(setup_ur5e, 8, rng=3)


def _mahalanobis(e: np.ndarray, cov: np.ndarray) -> np.ndarray:
    return np.einsum("ki,ij,kj->k", e, np.linalg.inv(cov), e)


def test_view_information_adds_up_to_the_crlb(plan8, setup_ur5e):
    ps = setup_ur5e
    P = ps.target.object_points()
    n = plan8.n_views
    uv = [ps.camera.project((plan8.T_cam_target[i][:3, :3] @ P.T).T + plan8.T_cam_target[i][:3, 3]) for i in range(n)]
    obs = CornerObservations.from_views([np.arange(len(P))] * n, uv, P)
    crlb = crlb_reprojection(obs, plan8.T_base_ee, ps.camera, ps.setup, ps.X, ps.Y, ps.sigma_px, SIGMA_ROBOT)
    info = view_information(obs, plan8.T_base_ee, ps.camera, ps.setup, ps.X, ps.Y, ps.sigma_px, SIGMA_ROBOT)
    assert info.shape == (n, 12, 12)
    np.testing.assert_allclose(np.linalg.inv(info.sum(0)), crlb, rtol=1e-6, atol=1e-14)


def test_planned_poses_meet_every_constraint(plan8, setup_ur5e):
    ps = setup_ur5e
    E, C = plan8.T_base_ee, plan8.T_cam_target
    assert E.shape == (8, 4, 4) and plan8.q is not None
    robot = ps.robot
    lo = np.array([lim[0] for lim in robot.joint_limits])
    hi = np.array([lim[1] for lim in robot.joint_limits])
    x0, y0, x1, y1 = ps.target.extent()
    outline = np.vstack([ps.target.object_points(), [[x0, y0, 0], [x1, y0, 0], [x1, y1, 0], [x0, y1, 0]]])
    centre = np.array([(x0 + x1) / 2, (y0 + y1) / 2, 0.0])
    for i in range(8):
        # the target pose is the one the flange pose gives through X and Y (eye-in-hand: E X C = Y)
        np.testing.assert_allclose(E[i] @ ps.X @ C[i], ps.Y, atol=1e-9)
        p = (C[i][:3, :3] @ outline.T).T + C[i][:3, 3]
        assert np.all(p[:, 2] > 0)
        uv = ps.camera.project(p)
        assert np.all((uv >= ps.margin_px) & (uv <= np.array([ps.camera.width, ps.camera.height]) - 1 - ps.margin_px))
        c = C[i][:3, :3] @ centre + C[i][:3, 3]
        dist = np.linalg.norm(c)
        assert ps.distance_m[0] <= dist <= ps.distance_m[1]
        tilt = np.degrees(np.arccos(abs(C[i][:3, 2] @ c) / dist))
        assert tilt <= ps.max_tilt_deg + 1e-9
        # reachable: the joints are within the limits and give the pose
        q = plan8.q[i]
        assert np.all(q >= lo) and np.all(q <= hi)
        np.testing.assert_allclose(robot.fk(q), E[i], atol=1e-7)
    for i in range(8):
        for j in range(i):
            rot = np.degrees(rotation_distance(E[i][:3, :3], E[j][:3, :3]))
            trans = np.linalg.norm(E[i][:3, 3] - E[j][:3, 3]) * 1e3
            assert rot >= ps.min_separation_deg or trans >= ps.min_separation_mm


def test_workspace_box_and_cone_are_kept(setup_ur5e):
    ps = setup_ur5e
    # the reachable views of the arm set have flange positions around here; a box that cuts them
    E_all = plan_poses(ps, 5, rng=4).T_base_ee
    centre = E_all[:, :3, 3].mean(0)
    ws = Workspace(centre - [0.12, 0.12, 0.1], centre + [0.12, 0.12, 0.1], np.array([0.0, 0.0, -1.0]), 40.0)
    from dataclasses import replace

    plan = plan_poses(replace(ps, robot=None, workspace=ws, n_candidates=600), 6, rng=5)
    p = plan.T_base_ee[:, :3, 3]
    assert np.all(p >= ws.lo) and np.all(p <= ws.hi)
    angle = np.degrees(np.arccos(plan.T_base_ee[:, :3, 2] @ np.array([0.0, 0.0, -1.0])))
    assert np.all(angle <= 40.0)


def test_predicted_sigma_matches_monte_carlo(plan8, setup_ur5e):
    """Sum over K trials of the Mahalanobis distance of X's error under the predicted covariance: chi-square with
    6K degrees of freedom when the prediction is right; two-sided 0.1 % bounds."""
    ps = setup_ur5e
    K = 60
    e = monte_carlo_x_errors(ps.setup, plan8.T_base_ee, plan8.T_cam_target, ps.X, ps.Y, ps.camera,
                             ps.target.object_points(), ps.sigma_px, ps.sigma_robot, K, rng=11)
    cov = np.linalg.inv(plan8.info.sum(0))[:6, :6]
    total = _mahalanobis(e, cov).sum()
    assert chi2.ppf(0.0005, 6 * K) < total < chi2.ppf(0.9995, 6 * K)
    # the reported sigmas: rotation (deg) and X's origin (mm), against the simulated origin error t_est - t_true
    np.testing.assert_allclose(plan8.sigma_rotation_deg, np.degrees(np.sqrt(np.diag(cov)[:3])), rtol=1e-9)
    from handeyecal.se3 import se3_exp

    X_est = se3_exp(e) @ ps.X
    dt = X_est[:, :3, 3] - ps.X[:3, 3]
    t = ps.X[:3, 3]
    J = np.hstack([-np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]]), np.eye(3)])
    cov_t = J @ cov @ J.T  # dt = v + omega x t
    np.testing.assert_allclose(plan8.sigma_translation_mm, np.sqrt(np.diag(cov_t)) * 1e3, rtol=1e-9)
    assert chi2.ppf(0.0005, 3 * K) < _mahalanobis(dt, cov_t).sum() < chi2.ppf(0.9995, 3 * K)


def test_planned_beats_random_at_the_same_n(plan8, setup_ur5e):
    """Simulated mean squared error of X (rotation and translation) with the planned poses is below that of the
    simulator's random look-at poses at the same N, by more than the F(3K, 3K) 0.1 % bound of the ratio."""
    ps = setup_ur5e
    K = 40
    scene, _ = _plan_views(ps.setup, 8, ps.camera, ps.target, np.random.default_rng(21), robot=ps.robot,
                           distance_m=ps.distance_m, tilt_max_deg=ps.max_tilt_deg, roll_max_deg=90.0,
                           min_feature_px=ps.min_feature_px, X=ps.X, Y=ps.Y)
    kw = dict(camera=ps.camera, object_points=ps.target.object_points(), sigma_px=ps.sigma_px,
              sigma_robot=ps.sigma_robot, n_trials=K)
    e_plan = monte_carlo_x_errors(ps.setup, plan8.T_base_ee, plan8.T_cam_target, ps.X, ps.Y, rng=31, **kw)
    e_rand = monte_carlo_x_errors(ps.setup, scene.T_base_ee, scene.T_cam_target, ps.X, ps.Y, rng=32, **kw)
    bound = f.ppf(0.001, 3 * K, 3 * K)
    for sl in (slice(0, 3), slice(3, 6)):
        ratio = np.sum(e_plan[:, sl] ** 2) / np.sum(e_rand[:, sl] ** 2)
        assert ratio < bound < 1.0
    # and the prediction says so too
    p_rand = predicted_sigma(views_information(ps, scene.T_base_ee, scene.T_cam_target).sum(0), ps.X)
    assert np.linalg.norm(plan8.sigma_rotation_deg) < np.linalg.norm(p_rand[0])
    assert np.linalg.norm(plan8.sigma_translation_mm) < np.linalg.norm(p_rand[1])


@pytest.mark.parametrize("block", [
    {"preset": "ur"}, {"preset": "kuka"}, {"preset": "abb"}, {"preset": "fanuc"},
    {"format": "matrix", "matrix_order": "column_major", "length_unit": "mm"},
    {"format": "xyz_quat", "quaternion_order": "xyzw"},
    {"format": "xyz_euler", "euler": "ZYX", "angle_unit": "deg", "length_unit": "mm"},
    {"format": "xyz_rotvec", "invert": True},
])
def test_written_poses_read_back_the_same(tmp_path, plan8, setup_ur5e, block):
    path = tmp_path / "poses.txt"
    spec = PoseSpec.layout_from_config(block, path)
    sigma = (plan8.sigma_rotation_deg, plan8.sigma_translation_mm)
    path.write_text(pose_text(plan8.T_base_ee, spec, plan_header(setup_ur5e, 8, sigma, spec)))
    back = load_poses({"file": "poses.txt", **block}, base_dir=tmp_path, what="robot_poses").T
    np.testing.assert_allclose(back, plan8.T_base_ee, atol=1e-12)
    first = path.read_text().splitlines()[:2]
    assert first[0].startswith("# handeyecal plan: 8 flange poses T_base_ee")
    assert f"{plan8.sigma_rotation_deg[0]:.4f}" in first[1] and f"{plan8.sigma_translation_mm[2]:.3f}" in first[1]


def test_next_best_pose_reduces_the_error_and_says_when_to_stop(plan8, setup_ur5e):
    ps = setup_ur5e
    few = plan8.info[:4].sum(0)
    nxt = next_best_pose(ps, few, plan8.T_base_ee[:4], rng=2)
    assert np.linalg.norm(nxt.sigma_after[0]) < np.linalg.norm(nxt.sigma_now[0])
    assert np.linalg.norm(nxt.sigma_after[1]) < np.linalg.norm(nxt.sigma_now[1])
    assert not nxt.stop and "stop helping" not in nxt.message
    np.testing.assert_allclose(nxt.sigma_now[0], predicted_sigma(few, ps.X)[0])
    # the pose proposed is one the arm reaches, and its information is what the prediction added
    np.testing.assert_allclose(ps.robot.fk(nxt.q), nxt.T_base_ee, atol=1e-7)
    C = invert(ps.X) @ invert(nxt.T_base_ee) @ ps.Y
    added = views_information(ps, nxt.T_base_ee[None], C[None])[0]
    np.testing.assert_allclose(nxt.sigma_after[0], predicted_sigma(few + added, ps.X)[0], rtol=1e-9)
    # a session as informative as 100 times the plan: one more pose changes the error by far less than 5 %
    many = 100 * plan8.info.sum(0)
    done = next_best_pose(ps, many, plan8.T_base_ee, rng=2)
    assert done.stop and max(done.improvement) < STOP_FRACTION
    assert "More poses stop helping" in done.message and "systematic" in done.message


@pytest.mark.parametrize("block, suffix", [
    ({"files": "poses/pose_*.yaml", "format": "pose_vector_yaml"}, ".yaml"),  # ViSP: one vpPoseVector per file
    ({"files": "poses/pose_*.json", "format": "matrix", "matrix_order": "column_major", "json_key": "O_T_EE"},
     ".json"),  # libfranka's O_T_EE, column-major, one JSON per view
    ({"files": "poses/pose_*.txt", "preset": "ur"}, ".txt"),
    ({"file": "poses.json", "format": "xyz_quat", "quaternion_order": "xyzw"}, ".json"),
    ({"file": "poses.yaml", "preset": "abb", "json_key": "poses"}, ".yaml"),
])
def test_written_pose_files_read_back_the_same(tmp_path, plan8, setup_ur5e, block, suffix):
    """Every file kind the reader takes: one file per pose (a folder), JSON and YAML with or without a key."""
    from handeyecal.io.poses import write_poses

    spec_block = {k: v for k, v in block.items() if k not in ("file", "files")}
    out = tmp_path / ("poses" if "files" in block else block["file"])
    spec = PoseSpec.layout_from_config({**spec_block, **({"files": "x"} if "files" in block else {})}, out)
    header = plan_header(setup_ur5e, 8, (plan8.sigma_rotation_deg, plan8.sigma_translation_mm), spec)
    written = write_poses(out, plan8.T_base_ee, spec, header)
    assert len(written) == (8 if "files" in block else 1) and all(p.suffix == suffix for p in written)
    back = load_poses(block, base_dir=tmp_path, what="robot_poses").T
    np.testing.assert_allclose(back, plan8.T_base_ee, atol=1e-12)


def _plan_config(tmp_path: Path, ps: PlanSetup, **plan_extra) -> Path:
    cam = {"K": ps.camera.K.tolist(), "dist": ps.camera.dist.tolist(), "width": ps.camera.width,
           "height": ps.camera.height}
    cfg = {"setup": ps.setup, "target": ps.target.to_dict(), "camera": cam,
           "robot_poses": {"file": "poses.csv", "preset": "kuka"},
           "plan": {"robot": "ur5e", "X": {"matrix": ps.X.tolist()}, "Y": {"matrix": ps.Y.tolist()},
                    "distance_m": list(ps.distance_m), "max_tilt_deg": ps.max_tilt_deg, "candidates": 200,
                    **plan_extra}}
    path = tmp_path / "plan.yaml"
    path.write_text(yaml.safe_dump(cfg, sort_keys=False))
    return path


def test_cli_plan_writes_readable_poses(tmp_path, setup_ur5e, capsys):
    cfg = _plan_config(tmp_path, setup_ur5e)
    out = tmp_path / "poses.csv"
    assert main(["plan", str(cfg), "--views", "6", "--out", str(out)]) == 0
    T = load_poses({"file": "poses.csv", "preset": "kuka"}, base_dir=tmp_path).T
    assert T.shape == (6, 4, 4)
    side = json.loads((tmp_path / "poses.csv.plan.json").read_text())
    np.testing.assert_allclose(np.array(side["T_base_ee"]), T, atol=1e-12)
    lines = out.read_text().splitlines()
    assert lines[0].startswith("# handeyecal plan: 6 flange poses") and "format kuka, mm, deg" in lines[0]
    assert " ".join(f"{v:.4f}" for v in side["predicted_sigma"]["rotation_deg"]) in lines[1]
    assert lines[3] == "X,Y,Z,A,B,C"
    # the joints reach the poses written
    robot = get_robot("ur5e")
    np.testing.assert_allclose(robot.fk(np.array(side["joints_rad"])), T, atol=1e-7)


@pytest.mark.parametrize("edit, expected", [
    ({"max_tilt_deg": 120}, "plan.max_tilt_deg: expected a value in (0, 90], got 120"),
    ({"robot": "ur3"}, "plan.robot: expected one of"),
    ({"workspace": {"min": [0, 0, 0], "max": [1, 1, 1]}}, "plan: give exactly one of 'robot'"),
    ({"distance_m": [0.7, 0.3]}, "plan.distance_m: expected 0 < near < far"),
    ({"sqaure": 1}, "unknown key 'sqaure'"),
])
def test_cli_plan_bad_config_is_one_line(tmp_path, setup_ur5e, capsys, edit, expected):
    cfg = _plan_config(tmp_path, setup_ur5e, **edit)
    code = main(["plan", str(cfg), "--views", "6", "--out", str(tmp_path / "p.csv")])
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert len(err.splitlines()) == 1 and "Traceback" not in err
    assert str(cfg) in err and " line " in err and expected in err
    assert not (tmp_path / "p.csv").exists()


def test_cli_plan_next_on_a_partial_dataset(tmp_path, capsys):
    """The demo dataset (a rendered UR5e session) with a plan block: the next pose and the prediction."""
    import shutil

    from handeyecal.simulate.dataset import ensure_demo_dataset

    data = tmp_path / "demo"
    shutil.copytree(ensure_demo_dataset(), data)
    cfg = yaml.safe_load((data / "config.yaml").read_text())
    cfg["plan"] = {"robot": "ur5e", "distance_m": [0.37, 0.7], "max_tilt_deg": 35, "candidates": 200}
    (data / "config.yaml").write_text(yaml.safe_dump(cfg))
    out = tmp_path / "next.csv"
    assert main(["plan", str(data / "config.yaml"), "--next", "--out", str(out), "--cache",
                 str(tmp_path / "cache")]) == 0
    assert any((tmp_path / "cache").iterdir())  # the detections are kept for the next run
    side = json.loads((tmp_path / "next.csv.plan.json").read_text())
    now, after = side["predicted_sigma_now"], side["predicted_sigma_after"]
    assert np.linalg.norm(after["rotation_deg"]) < np.linalg.norm(now["rotation_deg"])
    assert side["stop"] == (max(side["improvement"].values()) < STOP_FRACTION)
    back = load_poses({**cfg["robot_poses"], "file": "next.csv"}, base_dir=tmp_path).T
    np.testing.assert_allclose(back[0], np.array(side["T_base_ee"]), atol=1e-12)
    assert "predicted one-sigma of T_ee_cam (root-sum-square over the axes): now" in capsys.readouterr().out
    assert main(["plan", str(data / "config.yaml"), "--out", str(out)]) == 2  # neither --views nor --next
    assert "give exactly one of --views N" in capsys.readouterr().err
    assert main(["plan", str(data / "config.yaml"), "--views", "2", "--out", str(out)]) == 2
    assert "--views: expected at least 3 poses" in capsys.readouterr().err


# ----------------------------------------------------------------------------------------------------------------
# coverage (result.json coverage, the report's Coverage section)
# ----------------------------------------------------------------------------------------------------------------
def test_rotation_axis_coverage_one_axis_and_all_axes():
    from handeyecal.diagnose.coverage import rotation_axis_coverage
    from handeyecal.se3 import make_transform, so3_exp

    rng = np.random.default_rng(0)
    axis = np.array([0.0, 0.6, 0.8])
    E1 = np.stack([make_transform(so3_exp(axis * a), rng.normal(size=3)) for a in np.linspace(-0.6, 0.6, 7)])
    one = rotation_axis_coverage("eye_in_hand", E1)
    assert one["frame"] == "flange" and one["n_motions"] == 21
    np.testing.assert_allclose(one["eigenvalues"], [1.0, 0.0, 0.0], atol=1e-9)
    assert abs(np.dot(one["least_covered_axis"], axis)) < 1e-6
    E3 = np.stack([make_transform(so3_exp(rng.normal(scale=0.5, size=3)), rng.normal(size=3)) for _ in range(12)])
    spread = rotation_axis_coverage("eye_to_hand", E3)
    assert spread["frame"] == "base" and min(spread["eigenvalues"]) > 0.15
    np.testing.assert_allclose(sum(spread["eigenvalues"]), 1.0, atol=1e-12)


def test_image_coverage_counts_cells_and_hull():
    from handeyecal.diagnose.coverage import image_coverage

    # corners filling exactly the top-left quarter of a 1200 x 900 image (12 x 9 cells of 100 px)
    u, v = np.meshgrid(np.arange(0, 600, 10.0) + 0.5, np.arange(0, 450, 10.0) + 0.5)
    out = image_coverage([np.column_stack([u.ravel(), v.ravel()])], 1200, 900)
    assert out["grid"] == [12, 9]
    assert out["covered_fraction"] == pytest.approx(6 * 5 / 108)  # rows 0-4 (450 px reaches into the 5th)
    assert out["hull_fraction"] == pytest.approx((590 * 440) / (1200 * 900), rel=1e-9)


def test_sigma_by_n_never_increases_and_ends_at_the_total(plan8, setup_ur5e):
    from handeyecal.diagnose.coverage import sigma_by_n

    curve = sigma_by_n(plan8.info, setup_ur5e.X)
    assert [c["n"] for c in curve] == list(range(3, 9))
    r = [c["rotation_deg"] for c in curve if c["rotation_deg"] is not None]
    t = [c["translation_mm"] for c in curve if c["translation_mm"] is not None]
    assert all(b <= a * (1 + 1e-12) for a, b in itertools.pairwise(r))
    assert all(b <= a * (1 + 1e-12) for a, b in itertools.pairwise(t))
    assert r[-1] == pytest.approx(np.linalg.norm(plan8.sigma_rotation_deg), rel=1e-9)
    assert t[-1] == pytest.approx(np.linalg.norm(plan8.sigma_translation_mm), rel=1e-9)


def test_cli_plan_impossible_constraints_are_one_line(tmp_path, setup_ur5e, capsys):
    """A focus range at which the board's squares are too small to detect: no candidate, a data error (exit 3)."""
    cfg = _plan_config(tmp_path, setup_ur5e, distance_m=[4.0, 5.0])
    code = main(["plan", str(cfg), "--views", "6", "--out", str(tmp_path / "p.csv")])
    err = capsys.readouterr().err.strip()
    assert code == 3 and len(err.splitlines()) == 1 and "Traceback" not in err
    assert "none of 200 sampled views meets the constraints" in err and "distance 4-5 m" in err
    assert not (tmp_path / "p.csv").exists()


def test_eye_to_hand_plan_with_a_workspace(setup_ur5e):
    """Eye-to-hand (camera fixed, target on the flange), no arm model: a box and a cone (the flange z axis within
    60 deg of pointing back at the camera); the target poses follow
    from X = T_base_cam and Y = T_ee_target, and the prediction holds against simulation."""
    from dataclasses import replace

    robot = get_robot("ur5e")
    X, Y = _robot_placement("eye_to_hand", setup_ur5e.target, robot, np.random.default_rng(1))
    ps = replace(setup_ur5e, setup="eye_to_hand", X=X, Y=Y, robot=None, n_candidates=800,
                 workspace=Workspace(np.array([-1.0, -1.0, 0.0]), np.array([1.0, 1.0, 1.0]), -X[:3, 2], 60.0))
    plan = plan_poses(ps, 6, rng=2)
    E, C = plan.T_base_ee, plan.T_cam_target
    np.testing.assert_allclose(E @ Y, X @ C, atol=1e-9)  # T_base_ee T_ee_target = T_base_cam T_cam_target
    cos = E[:, :3, 2] @ -X[:3, 2]  # the flange faces the camera: its z within 60 deg of minus the optical axis
    assert np.all(np.degrees(np.arccos(np.clip(cos, -1, 1))) <= 60.0 + 1e-9)
    assert np.all((E[:, :3, 3] >= -1.0) & (E[:, :3, 3] <= 1.0)) and np.all(E[:, 2, 3] >= 0.0)
    K = 40
    e = monte_carlo_x_errors(ps.setup, E, C, X, Y, ps.camera, ps.target.object_points(), ps.sigma_px,
                             ps.sigma_robot, K, rng=5)
    cov = np.linalg.inv(plan.info.sum(0))[:6, :6]
    assert chi2.ppf(0.0005, 6 * K) < _mahalanobis(e, cov).sum() < chi2.ppf(0.9995, 6 * K)


def test_ik_of_a_redundant_arm():
    """The Panda has 7 joints for 6 pose residuals: its inverse kinematics (the planner's reachability) works."""
    robot = get_robot("panda")
    rng = np.random.default_rng(3)
    q_true = np.array(robot.q_home) + rng.uniform(-0.3, 0.3, 7)
    T = robot.fk(q_true)
    q, ok = robot.ik(T, robot.q_home, rng=1)
    assert ok and q.shape == (7,)
    np.testing.assert_allclose(robot.fk(q), T, atol=1e-8)
    lo, hi = np.array(robot.joint_limits).T
    assert np.all(q >= lo) and np.all(q <= hi)


def test_the_information_of_data_is_the_refinements_own():
    """The per-view information the report's curve and ``plan --next`` use (at the refinement's estimates and
    noise) adds up to the refinement's own covariance of X, and the predicted one-sigma is the one the result
    quotes (rotation, and X's origin)."""
    from handeyecal.diagnose.coverage import refinement_information
    from handeyecal.refine import refine_reprojection
    from handeyecal.simulate.poses import make_scene, perturb_robot

    cam, tg = default_camera(distortion="none"), default_target()
    sc = make_scene("eye_in_hand", 12, rng=4, distance_m=(0.4, 0.6), tilt_max_deg=35)
    P, n = tg.object_points(), 12
    rng = np.random.default_rng(0)
    uv = cam.project(np.einsum("nij,pj->npi", sc.T_cam_target[:, :3, :3], P) + sc.T_cam_target[:, None, :3, 3])
    uv = uv.reshape(-1, 2) + rng.normal(scale=0.3, size=(n * len(P), 2))
    obs = CornerObservations(np.repeat(np.arange(n), len(P)), np.tile(P, (n, 1)), uv)
    E = perturb_robot(sc.T_base_ee, 0.02, 0.15, rng)
    res = refine_reprojection(obs, E, cam, "eye_in_hand", sc.X, sc.Y, view_dof=None, robust_loss=None, ransac=False)
    info = refinement_information(res, obs, cam, "eye_in_hand")
    d = np.sqrt(np.diag(res.uncertainty.cov_X))  # compared in units of the sigmas (correlations to 1e-3)
    np.testing.assert_allclose(np.linalg.inv(info.sum(0))[:6, :6] / np.outer(d, d),
                               res.uncertainty.cov_X / np.outer(d, d), atol=1e-3)
    rot, trans = predicted_sigma(info.sum(0), res.X)
    np.testing.assert_allclose(rot, res.uncertainty.sigma_X_rotation_deg, rtol=1e-4)
    np.testing.assert_allclose(trans, res.uncertainty.sigma_X_translation_mm, rtol=1e-4)
