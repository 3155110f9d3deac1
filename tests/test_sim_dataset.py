"""Simulated dataset folders: layout and schema, exact ground truth, determinism, and calibration through the
pipeline to within what the dataset's own noise allows, for both setups."""

from __future__ import annotations

import argparse
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml

from handeyecal import ConfigError, UsageError
from handeyecal.detect import detect_target
from handeyecal.io.config import load_config, load_pose_tables
from handeyecal.io.intrinsics import load_intrinsics
from handeyecal.se3 import invert, rotation_distance, so3_log, transform_points
from handeyecal.simulate import (
    DEMO_SETTINGS,
    UR5E,
    ImageModel,
    KinematicErrors,
    NoiseModel,
    add_simulate_arguments,
    default_camera,
    ensure_demo_dataset,
    read_ground_truth,
    render_dataset,
    run_simulate,
    simulate_dataset,
    write_dataset,
)
from handeyecal.simulate import dataset as dataset_module

SMALL = default_camera(640, 480)


@pytest.fixture(scope="module")
def small_eih() -> object:
    """A small rendered eye-in-hand dataset in memory (chessboard, 5 views, noisy robot)."""
    return render_dataset(setup="eye_in_hand", n_views=5, camera=SMALL, seed=11,
                          noise=NoiseModel(robot_rot_deg=0.05, robot_trans_mm=0.3))


def test_folder_layout_and_config_schema(tmp_path, small_eih):
    d = write_dataset(tmp_path / "ds", small_eih)
    root = d.path
    assert sorted(p.name for p in root.iterdir()) == [
        "config.yaml", "ground_truth.json", "images", "intrinsics.yaml", "robot_poses.csv"]
    assert sorted(p.name for p in (root / "images").iterdir()) == [f"view_{i:02d}.png" for i in range(5)]
    cfg = yaml.safe_load((root / "config.yaml").read_text())
    assert cfg == {
        "setup": "eye_in_hand",
        "images": "images/*.png",
        "target": {"type": "chessboard", "cols": 9, "rows": 6, "square": 0.025},
        "camera": {"intrinsics": "intrinsics.yaml"},
        "robot_poses": {"file": "robot_poses.csv", "format": "xyz_quat", "quaternion_order": "wxyz",
                        "length_unit": "m", "angle_unit": "rad"},
        "method": "auto",
    }
    assert (root / "robot_poses.csv").read_text().splitlines()[0] == "x,y,z,qw,qx,qy,qz"
    # OpenCV reads the intrinsics, and so does the pipeline's config loader
    fs = cv2.FileStorage(str(root / "intrinsics.yaml"), cv2.FILE_STORAGE_READ)
    np.testing.assert_array_equal(fs.getNode("camera_matrix").mat(), SMALL.K)
    np.testing.assert_array_equal(fs.getNode("distortion_coefficients").mat().ravel(), SMALL.dist)
    assert int(fs.getNode("image_width").real()) == 640 and int(fs.getNode("image_height").real()) == 480
    config = load_config(root / "config.yaml")
    np.testing.assert_array_equal(config.camera.K, SMALL.K)
    assert [p.name for p in config.image_paths] == [f"view_{i:02d}.png" for i in range(5)]
    robot, _ = load_pose_tables(config)
    np.testing.assert_allclose(robot.T, small_eih.T_base_ee_reported, atol=1e-15)
    img = cv2.imread(str(root / "images" / "view_03.png"), cv2.IMREAD_UNCHANGED)
    assert img.dtype == np.uint8 and img.shape == (480, 640)
    np.testing.assert_array_equal(img, small_eih.images[3])


@pytest.mark.parametrize(
    ("fmt", "kwargs"),
    [("xyz_rotvec", {}), ("xyz_euler", {"euler": "ZYX"}), ("matrix", {}), ("xyz_quat", {"length_unit": "mm"})],
)
def test_pose_formats_read_back_exactly(tmp_path, small_eih, fmt, kwargs):
    d = write_dataset(tmp_path / fmt, small_eih, pose_format=fmt, **kwargs)
    robot, _ = load_pose_tables(load_config(d.path / "config.yaml"))
    np.testing.assert_allclose(robot.T, small_eih.T_base_ee_reported, atol=1e-12)


@pytest.mark.parametrize(("setup", "robot"), [("eye_in_hand", None), ("eye_to_hand", None), ("eye_to_hand", "ur5e")])
def test_ground_truth_satisfies_the_setup_equation_and_projects_the_points(tmp_path, setup, robot):
    d = simulate_dataset(tmp_path / setup, setup=setup, target="charuco", n_views=4, camera=SMALL, seed=2,
                         robot=robot, n_failures=1, failure_kinds=("out_of_frame",))
    gt = read_ground_truth(d.path)
    assert gt.setup == setup and (gt.X_name, gt.Y_name) == (d.scene.X_name, d.scene.Y_name)
    if setup == "eye_in_hand":  # T_base_ee @ T_ee_cam @ T_cam_target = T_base_target
        lhs, rhs = gt.T_base_ee_true @ gt.X @ gt.T_cam_target_true, np.broadcast_to(gt.Y, (4, 4, 4))
    else:  # T_base_ee @ T_ee_target = T_base_cam @ T_cam_target
        lhs, rhs = gt.T_base_ee_true @ gt.Y, gt.X @ gt.T_cam_target_true
    np.testing.assert_allclose(lhs, rhs, atol=1e-12)
    obj = gt.target.object_points()
    for i in range(4):
        uv = gt.camera.project(transform_points(gt.T_cam_target_true[i], obj[gt.point_ids[i]]))
        np.testing.assert_allclose(gt.point_uv[i], uv, atol=1e-9)
        assert np.isfinite(gt.point_uv[i]).all()
        assert (gt.point_uv[i] >= 0).all() and (gt.point_uv[i] <= [639, 479]).all()
    (i_fail,) = gt.failures
    assert gt.failures[i_fail]["reason"] == "out_of_frame"
    assert gt.failures[i_fail]["expected_detection"] == "partial"  # a ChArUco board is still found in part
    assert 0 < len(gt.point_ids[i_fail]) < len(obj)  # part of the board left the image
    assert all(len(gt.point_ids[i]) == len(obj) for i in range(4) if i != i_fail)
    assert not gt.usable[i_fail] and gt.usable.sum() == 3


def test_same_seed_gives_identical_bytes(tmp_path):
    kw = dict(setup="eye_to_hand", target="apriltag_grid", n_views=3, camera=SMALL, seed=5,
              noise=NoiseModel(robot_rot_deg=0.02, robot_trans_mm=0.1, outlier_fraction=0.34), n_failures=0)
    a = simulate_dataset(tmp_path / "a", **kw).path
    b = simulate_dataset(tmp_path / "b", **kw).path
    files = sorted(p.relative_to(a) for p in a.rglob("*") if p.is_file())
    assert len(files) == 7
    for f in files:
        assert (a / f).read_bytes() == (b / f).read_bytes(), f
    c = simulate_dataset(tmp_path / "c", **{**kw, "seed": 6}).path
    assert (a / "images" / "view_00.png").read_bytes() != (c / "images" / "view_00.png").read_bytes()
    gt = read_ground_truth(a)
    assert gt.outliers.sum() == 1 and gt.raw["seed"] == 5
    assert gt.raw["generator"]["package"] == "handeyecal" and gt.raw["generator"]["version"]


def test_robot_model_truth_is_its_forward_kinematics(tmp_path):
    errs = KinematicErrors(joint_noise_deg=0.01, delta_a_mm=(0, 0.8, -0.5, 0, 0, 0))
    d = simulate_dataset(tmp_path / "ur", setup="eye_in_hand", n_views=4, camera=SMALL, seed=3, robot="ur5e",
                         kinematics=errs)
    gt = read_ground_truth(d.path)
    q_true = np.array([v["joints_true_rad"] for v in gt.raw["views"]])
    q_rep = np.loadtxt(d.path / "robot_joints.csv", delimiter=",", skiprows=1)
    true_arm = errs.true_robot(UR5E)
    np.testing.assert_allclose(true_arm.fk(q_true), gt.T_base_ee_true, atol=1e-12)  # images come from the true arm
    np.testing.assert_allclose(UR5E.fk(q_rep), gt.T_base_ee_reported, atol=1e-12)  # the controller's model reports
    dq = np.rad2deg(q_rep - q_true)
    assert 0.001 < dq.std() < 0.03  # encoder noise of 0.01 deg
    # the wrong link lengths move the reported flange by about a millimetre, not by noise alone
    dt = np.linalg.norm(gt.T_base_ee_reported[:, :3, 3] - gt.T_base_ee_true[:, :3, 3], axis=1) * 1e3
    assert 0.2 < dt.mean() < 3.0
    assert gt.raw["settings"]["true_robot"]["a_m"][1] == pytest.approx(-0.425 + 0.0008)


def test_failure_views_are_recorded_and_fail_to_detect(tmp_path):
    d = simulate_dataset(tmp_path / "f", n_views=6, camera=SMALL, seed=4, n_failures=3,
                         failure_kinds=("motion_blur", "out_of_frame", "defocus"))
    gt = read_ground_truth(d.path)
    assert sorted(f["reason"] for f in gt.failures.values()) == ["defocus", "motion_blur", "out_of_frame"]
    assert [f["index"] for f in gt.raw["failures"]] == sorted(gt.failures)
    for i, f in gt.failures.items():
        assert f["detail"]
        img = cv2.imread(str(d.path / gt.images[i]), cv2.IMREAD_GRAYSCALE)
        if f["reason"] in ("out_of_frame", "defocus"):  # a chessboard needs all its corners, sharply
            assert not detect_target(img, gt.target).ok
    for i in np.flatnonzero(gt.usable):
        img = cv2.imread(str(d.path / gt.images[i]), cv2.IMREAD_GRAYSCALE)
        assert detect_target(img, gt.target).ok


def _consistency_tolerance(gt, views) -> tuple[float, float]:
    """What the dataset's own noise allows for the error of X: from the per-view discrepancy of the setup's
    equation, with the TRUE X and Y, between the reported robot poses and the measured (PnP) target poses.

    A least-squares estimate from N views has an error of about (per-view discrepancy) / sqrt(N); the tolerance is
    four times that, in rotation (deg) and translation (mm); the translation part also carries the rotation
    error over the camera-target lever arm."""
    used = [v.index for v in views if v.used]
    A = gt.T_base_ee_reported[used] if gt.setup == "eye_in_hand" else invert(gt.T_base_ee_reported[used])
    B = invert(np.stack([views[i].T_cam_target for i in used]))
    D = invert(gt.Y @ B) @ (A @ gt.X)
    rot = np.rad2deg(np.linalg.norm(so3_log(D[:, :3, :3]), axis=1))
    trans = np.linalg.norm(D[:, :3, 3], axis=1) * 1e3
    n = len(used)
    rot_tol = 4 * float(np.sqrt(np.mean(rot**2))) / np.sqrt(n)
    lever_mm = float(np.mean(np.linalg.norm(gt.T_cam_target_true[used, :3, 3], axis=1))) * 1e3
    trans_tol = 4 * float(np.sqrt(np.mean(trans**2))) / np.sqrt(n) + np.deg2rad(rot_tol) * lever_mm
    return rot_tol, trans_tol


@pytest.mark.parametrize(("setup", "robot"), [("eye_in_hand", "ur5e"), ("eye_to_hand", None)])
def test_rendered_dataset_calibrates_to_its_ground_truth(tmp_path, setup, robot):
    from handeyecal.pipeline import run_calibration

    d = simulate_dataset(tmp_path / setup, setup=setup, n_views=10, camera=default_camera(800, 600), seed=21,
                         robot=robot, noise=NoiseModel(robot_rot_deg=0.02, robot_trans_mm=0.15), n_failures=1,
                         failure_kinds=("out_of_frame",))
    gt = read_ground_truth(d.path)
    run = run_calibration(load_config(d.path / "config.yaml"), progress=False, workers=1,
                          cache_dir=tmp_path / "cache")
    (i_fail,) = gt.failures
    assert not run.views[i_fail].used and sum(v.used for v in run.views) == 9
    X = run.result.X
    rot_err = float(np.rad2deg(rotation_distance(X, gt.X)))
    trans_err = float(np.linalg.norm(X[:3, 3] - gt.X[:3, 3]) * 1e3)
    rot_tol, trans_tol = _consistency_tolerance(gt, run.views)
    assert rot_err < rot_tol, (rot_err, rot_tol)
    assert trans_err < trans_tol, (trans_err, trans_tol)
    assert rot_tol < 0.1 and trans_tol < 3.0  # the tolerance itself is that of a good calibration
    # the verdict grades the uncertainty of X's origin, not the left tangent's v (which adds the rotation's lever
    # arm about the base origin: for the eye-to-hand camera several times larger)
    (reason,) = [r for r in run.diagnosis["verdict"]["reasons"] if r.startswith("uncertainty of the hand-eye")]
    quoted_mm = float(reason.split(": ")[1].split(" mm")[0])
    sigma_mm = np.linalg.norm(run.result.uncertainty.sigma_X_translation_mm)
    assert quoted_mm == pytest.approx(sigma_mm, rel=5e-3), (reason, sigma_mm)


def test_bad_arguments_raise_typed_errors(tmp_path, small_eih):
    with pytest.raises(ConfigError, match="setup"):
        render_dataset(setup="eye_on_hand")
    with pytest.raises(ConfigError, match="at least 3 views"):
        render_dataset(n_views=2)
    with pytest.raises(ConfigError, match="failures: expected 0 to 2"):
        render_dataset(n_views=5, n_failures=3)
    with pytest.raises(ConfigError, match="need a robot model"):
        render_dataset(kinematics=KinematicErrors(joint_noise_deg=0.1))
    with pytest.raises(ConfigError, match="pose format"):
        write_dataset(tmp_path / "x", small_eih, pose_format="xyz_abc")
    write_dataset(tmp_path / "y", small_eih)
    with pytest.raises(UsageError, match="not empty"):
        write_dataset(tmp_path / "y", small_eih)
    write_dataset(tmp_path / "y", small_eih, overwrite=True, pose_format="matrix")
    assert not (tmp_path / "y" / "robot_joints.csv").exists()


def test_simulate_command_arguments(tmp_path, capsys):
    p = add_simulate_arguments(argparse.ArgumentParser(prog="handeyecal simulate"))
    args = p.parse_args(["--out", str(tmp_path / "cli"), "--target", "circles_asymmetric", "--views", "4",
                         "--width", "640", "--height", "480", "--seed", "9", "--failures", "1",
                         "--pose-format", "xyz_rotvec", "--setup", "eye_to_hand"])
    assert run_simulate(args) == 0
    out = capsys.readouterr().out
    assert "4 views (1 realistic failures)" in out and "handeyecal calibrate" in out
    gt = read_ground_truth(tmp_path / "cli")
    assert gt.target.asymmetric and gt.setup == "eye_to_hand" and len(gt.failures) == 1
    cfg = yaml.safe_load((tmp_path / "cli" / "config.yaml").read_text())
    assert cfg["robot_poses"]["format"] == "xyz_rotvec"


# ----------------------------------------------------------------------------------------------------------------
# the demo dataset
# ----------------------------------------------------------------------------------------------------------------
def test_shipped_demo_dataset_is_complete_and_small():
    path = ensure_demo_dataset()
    assert path == dataset_module.demo_dataset_path()
    gt = read_ground_truth(path)
    assert len(gt.images) == DEMO_SETTINGS["n_views"] and len(gt.failures) == DEMO_SETTINGS["n_failures"]
    total = sum(p.stat().st_size for p in path.rglob("*") if p.is_file())
    assert total < 3_000_000
    load_config(path / "config.yaml")


def test_demo_dataset_renders_again_identically(tmp_path, monkeypatch):
    monkeypatch.setattr(dataset_module, "demo_dataset_path", lambda: tmp_path / "not-shipped")
    cached = ensure_demo_dataset(tmp_path / "cache")
    assert cached.parent == tmp_path / "cache"
    assert ensure_demo_dataset(tmp_path / "cache") == cached  # second call: no render
    shipped = Path(__file__).resolve().parents[1] / "src" / "handeyecal" / "data" / "demo"
    a = read_ground_truth(shipped)
    b = read_ground_truth(cached)
    # The same machine renders the same bytes (test_same_seed_gives_identical_bytes); another platform's libm may
    # round a few pixels differently, so the shipped copy is compared with a tolerance of one grey level.
    for name in ("X", "Y", "T_base_ee_true", "T_base_ee_reported", "T_cam_target_true"):
        np.testing.assert_allclose(getattr(a, name), getattr(b, name), atol=1e-9, err_msg=name)
    assert a.failures == b.failures and a.images == b.images
    assert a.raw["settings"] == b.raw["settings"]
    for name in a.images:
        ia = cv2.imread(str(shipped / name), cv2.IMREAD_UNCHANGED).astype(int)
        ib = cv2.imread(str(cached / name), cv2.IMREAD_UNCHANGED).astype(int)
        assert np.abs(ia - ib).max() <= 1 and np.mean(ia != ib) < 1e-3, name
    shipped_poses = np.loadtxt(shipped / "robot_poses.csv", delimiter=",", skiprows=1)
    np.testing.assert_allclose(shipped_poses, np.loadtxt(cached / "robot_poses.csv", delimiter=",", skiprows=1),
                               atol=1e-12)


def test_image_model_reaches_the_images_and_fisheye_intrinsics_are_read(tmp_path):
    clean = render_dataset(n_views=3, camera=default_camera(320, 240), seed=1, image=ImageModel.clean())
    noisy = render_dataset(n_views=3, camera=default_camera(320, 240), seed=1)
    np.testing.assert_array_equal(clean.scene.T_cam_target, noisy.scene.T_cam_target)  # same views
    assert not np.array_equal(clean.images[0], noisy.images[0])
    assert clean.settings["image"]["full_well"] == 0.0 and noisy.settings["image"]["full_well"] > 0
    fish = default_camera(640, 480, "fisheye")
    d = simulate_dataset(tmp_path / "fish", n_views=3, camera=fish, seed=1)
    cam = load_intrinsics(d.path / "intrinsics.yaml")
    assert cam.model == "fisheye"
    np.testing.assert_array_equal(cam.K, fish.K)
    np.testing.assert_array_equal(cam.dist, fish.dist)


def test_pipeline_locates_tag_corners_through_the_given_distortion(tmp_path):
    """The pipeline gives the tag detector the config's intrinsics, so a single tag seen through a distorting lens
    (default_camera: k1 = -0.12) is located from edges straight in the undistorted image: the corners match the
    renderer's exact projections (fitting straight lines in the distorted pixels is off by ~0.1 px here,
    tests/test_render.py::test_tag_edges_are_fitted_straight_in_the_undistorted_image)."""
    from handeyecal.pipeline import image_views

    d = simulate_dataset(tmp_path / "tag", target="apriltag", n_views=4, camera=SMALL, seed=1, image=ImageModel.clean())
    cfg = load_config(d.path / "config.yaml")
    robot, _ = load_pose_tables(cfg)
    _, source, _, dets, _ = image_views(cfg, robot.T, workers=1)
    assert source == "given"
    err = np.concatenate([det.uv - d.point_uv[i][np.searchsorted(d.point_ids[i], det.point_ids)]
                          for i, det in enumerate(dets)])
    assert err.shape == (16, 2)
    assert np.sqrt(np.mean(err**2)) < 0.03


def test_pipeline_relocates_tag_corners_through_the_calibrated_distortion(tmp_path):
    """Without given intrinsics, tag corners are located again through the distortion calibrated from the first
    detections, and the camera calibrated from those: the focal length and principal point come out within 0.05 px
    of the truth (one pass, with edges fitted straight in the distorted pixels: 0.15 px off on this dataset)."""
    from handeyecal.pipeline import image_views

    d = simulate_dataset(tmp_path / "grid", target="apriltag_grid", n_views=12, camera=SMALL, seed=2,
                         image=ImageModel.clean())
    cfg_dict = yaml.safe_load((d.path / "config.yaml").read_text())
    del cfg_dict["camera"]
    (d.path / "calibrate.yaml").write_text(yaml.safe_dump(cfg_dict))
    cfg = load_config(d.path / "calibrate.yaml")
    robot, _ = load_pose_tables(cfg)
    camera, source, _, _, _ = image_views(cfg, robot.T, workers=1)
    assert source == "calibrated"
    assert np.abs(camera.K - SMALL.K).max() < 0.05
    np.testing.assert_allclose(camera.dist[:2], SMALL.dist[:2], atol=1e-3)


def test_intrinsics_calibrated_from_the_images_are_refined_with_the_hand_eye_transform(tmp_path):
    """No camera block: the intrinsics come from the same corners, and by default they are refined with X, so that
    their error is in X's uncertainty. Two seeds of 15 views against the truth: the truth is inside the default's
    95 % region each time; held at calibrateCamera's estimate (``refine.intrinsics: false``, the old default) it
    is far outside (Mahalanobis² over 100: over 10 seeds its median was about 11,000, the default's 3.6, and the
    default's translation error 8x smaller, 0.011 against 0.092 mm)."""
    from handeyecal.pipeline import run_calibration

    for seed in (100, 101):
        d = simulate_dataset(tmp_path / f"s{seed}", n_views=15, seed=seed)
        cfg_dict = yaml.safe_load((d.path / "config.yaml").read_text())
        del cfg_dict["camera"]
        (d.path / "default.yaml").write_text(yaml.safe_dump(cfg_dict))
        (d.path / "held.yaml").write_text(yaml.safe_dump({**cfg_dict, "refine": {"intrinsics": False}}))
        truth = read_ground_truth(d.path)
        runs = {n: run_calibration(load_config(d.path / f"{n}.yaml"), cache_dir=d.path / "cache", progress=False)
                for n in ("default", "held")}
        assert "camera" in runs["default"].result.refinement and "camera" not in runs["held"].result.refinement
        assert runs["default"].result.uncertainty.contains(truth.X)
        assert runs["held"].result.uncertainty.mahalanobis2(truth.X) > 100
