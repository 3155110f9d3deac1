"""Dataset config: parsing into frozen dataclasses, paths relative to the config, typos and missing files caught
with the key named, pose counts checked against the images, and real dataset layouts."""

from __future__ import annotations

import dataclasses
import re
import textwrap
from pathlib import Path

import numpy as np
import pytest

from handeyecal.errors import ConfigError, DataError
from handeyecal.io import load_config, load_pose_tables

DATASETS = Path(__file__).resolve().parents[1] / ".." / "shared" / "datasets"


def _need(path: Path) -> Path:
    if not path.exists():
        pytest.skip(f"dataset not present: {path}")
    return path


def make_dataset(tmp_path: Path, n_images: int = 12, n_poses: int = 12) -> Path:
    """A folder with images img1..imgN (empty files: the config layer never decodes them) and poses.csv."""
    (tmp_path / "images").mkdir()
    for i in range(1, n_images + 1):
        (tmp_path / "images" / f"img{i}.png").write_bytes(b"")
    lines = ["x,y,z,qw,qx,qy,qz"] + [f"{0.4 + 0.01 * i},0.1,{0.3 + 0.005 * i},1,0,0,0" for i in range(n_poses)]
    (tmp_path / "poses.csv").write_text("\n".join(lines) + "\n")
    return tmp_path


def write_config(folder: Path, text: str, name: str = "calib.yaml") -> Path:
    path = folder / name
    path.write_text(textwrap.dedent(text))
    return path


BASE = """\
setup: eye_in_hand
images: images/*.png
target:
  type: chessboard
  cols: 9
  rows: 6
  square: 0.025
camera:
  K: [[600, 0, 320], [0, 600, 240], [0, 0, 1]]
  dist: [0.1, -0.2, 0, 0, 0]
robot_poses:
  file: poses.csv
  format: xyz_quat
method: auto
"""


def test_full_config_parses_into_frozen_dataclasses(tmp_path):
    cfg = load_config(write_config(make_dataset(tmp_path), BASE))
    assert cfg.setup == "eye_in_hand" and cfg.method == "auto"
    assert [p.name for p in cfg.image_paths] == [f"img{i}.png" for i in range(1, 13)]  # natural order
    assert cfg.target.type == "chessboard" and (cfg.target.cols, cfg.target.rows) == (9, 6)
    assert cfg.camera.K[0, 0] == 600 and cfg.camera_model == "pinhole"
    assert cfg.robot_poses.paths[0] == tmp_path.resolve() / "poses.csv"
    assert cfg.target_poses is None and cfg.raw["target"]["square"] == 0.025
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.setup = "eye_to_hand"
    robot, target = load_pose_tables(cfg)
    assert target is None and len(robot) == 12
    np.testing.assert_allclose(robot.T[3, :3, 3], [0.43, 0.1, 0.315])


def test_paths_are_relative_to_the_config_file_not_the_cwd(tmp_path, monkeypatch):
    make_dataset(tmp_path)
    cfg_path = write_config(tmp_path, BASE)
    monkeypatch.chdir(tmp_path / "images")
    cfg = load_config(Path("..") / cfg_path.name)
    assert len(cfg.image_paths) == 12 and cfg.robot_poses.paths[0].is_file()


def test_typos_are_caught_with_the_key_and_the_valid_keys(tmp_path):
    make_dataset(tmp_path)
    with pytest.raises(ConfigError) as e:
        load_config(write_config(tmp_path, BASE.replace("square:", "sqaure:")))
    msg = str(e.value)
    assert "target: unknown key 'sqaure' (did you mean 'square'?)" in msg
    assert "valid keys: type, cols, rows, square, marker, spacing, dictionary" in msg
    # the message names the config file and the typo's line
    cfg = write_config(tmp_path, BASE.replace("robot_poses:", "robot_pose:"))
    line = next(k + 1 for k, ln in enumerate(cfg.read_text().splitlines()) if ln.startswith("robot_pose:"))
    with pytest.raises(ConfigError) as e:
        load_config(cfg)
    assert str(e.value).startswith(f"{cfg} line {line}: unknown key 'robot_pose' (did you mean 'robot_poses'?)")
    nested = write_config(tmp_path, BASE.replace("square:", "sqaure:"))
    line = next(k + 1 for k, ln in enumerate(nested.read_text().splitlines()) if "sqaure:" in ln)
    with pytest.raises(ConfigError, match=rf"^{re.escape(str(nested))} line {line}: target: unknown key 'sqaure'"):
        load_config(nested)
    with pytest.raises(ConfigError, match=r"robot_poses: unknown key 'fromat' \(did you mean 'format'\?\)"):
        load_config(write_config(tmp_path, BASE.replace("  format: xyz_quat", "  fromat: xyz_quat")))
    with pytest.raises(ConfigError, match=r"camera: unknown key 'distortion'"):
        load_config(write_config(tmp_path, BASE.replace("  dist:", "  distortion:")))


def test_missing_files_and_empty_globs(tmp_path):
    make_dataset(tmp_path)
    with pytest.raises(ConfigError, match=r"images: the pattern 'images/\*\.jpg' matches no file \(looked in "):
        load_config(write_config(tmp_path, BASE.replace("images/*.png", "images/*.jpg")))
    with pytest.raises(ConfigError, match=r"robot_poses\.file: .*poses2\.csv does not exist"):
        load_config(write_config(tmp_path, BASE.replace("file: poses.csv", "file: poses2.csv")))
    with pytest.raises(ConfigError, match=r"images: .*img99\.png does not exist"):
        load_config(write_config(tmp_path, BASE.replace("images/*.png", "[images/img1.png, images/img99.png]")))
    with pytest.raises(ConfigError, match=r"config: .*nope\.yaml does not exist"):
        load_config(tmp_path / "nope.yaml")


def test_pose_count_must_match_image_count(tmp_path):
    cfg = load_config(write_config(make_dataset(tmp_path, n_images=20, n_poses=19), BASE))
    with pytest.raises(DataError) as e:
        load_pose_tables(cfg)
    assert str(e.value) == "20 images but 19 robot poses in poses.csv"


def test_paired_file_numbers_must_move_together(tmp_path):
    make_dataset(tmp_path, n_images=3)
    (tmp_path / "poses").mkdir()
    for i in (1, 2, 4):
        (tmp_path / "poses" / f"pose{i}.txt").write_text(f"0.4 0.1 0.{i} 0 0 0\n")
    text = BASE.replace("  file: poses.csv\n  format: xyz_quat", "  files: poses/pose*.txt\n  format: xyz_rotvec")
    cfg = load_config(write_config(tmp_path, text))
    with pytest.raises(
        DataError,
        match=r"view 2: image img3\.png \(number 3\) is paired with robot pose pose4\.txt "
        r"\(number 4\)",
    ):
        load_pose_tables(cfg)


def test_structural_errors(tmp_path):
    make_dataset(tmp_path)
    with pytest.raises(ConfigError, match=r"setup: expected eye_in_hand .* or eye_to_hand .*got 'eye-in-hand'"):
        load_config(write_config(tmp_path, BASE.replace("setup: eye_in_hand", "setup: eye-in-hand")))
    with pytest.raises(ConfigError, match=r"setup: .*missing"):
        load_config(write_config(tmp_path, BASE.replace("setup: eye_in_hand\n", "")))
    with pytest.raises(ConfigError, match=r"exactly one of 'images' .* or 'target_poses'"):
        load_config(write_config(tmp_path, BASE + "target_poses:\n  file: poses.csv\n  format: xyz_quat\n"))
    with pytest.raises(ConfigError, match=r"target: missing"):
        load_config(
            write_config(
                tmp_path, BASE.replace("target:\n  type: chessboard\n  cols: 9\n  rows: 6\n  square: 0.025\n", "")
            )
        )
    with pytest.raises(ConfigError, match=r"target\.type: expected one of chessboard, charuco"):
        load_config(write_config(tmp_path, BASE.replace("type: chessboard", "type: checkerboard")))
    with pytest.raises(ConfigError, match=r"target\.cols: expected a whole number, got 9\.5"):
        load_config(write_config(tmp_path, BASE.replace("cols: 9", "cols: 9.5")))
    with pytest.raises(ConfigError, match=r"camera: give either 'intrinsics' .* not both"):
        load_config(write_config(tmp_path, BASE.replace("camera:\n", "camera:\n  intrinsics: cam.yaml\n")))
    with pytest.raises(ConfigError, match=r"calib\.yaml line 4: invalid YAML: expected ',' or ']'"):
        load_config(write_config(tmp_path, "setup: eye_in_hand\nimages: [a,\n  b: c\n"))


def test_target_lengths_and_units(tmp_path):
    make_dataset(tmp_path)
    cfg = load_config(write_config(tmp_path, BASE.replace("square: 0.025", "square: 25\n  length_unit: mm")))
    assert cfg.target.square == pytest.approx(0.025)
    with pytest.raises(ConfigError, match=r"target\.square: 25 m is implausible .*target\.length_unit: mm"):
        load_config(write_config(tmp_path, BASE.replace("square: 0.025", "square: 25")))
    charuco = BASE.replace(
        "type: chessboard\n  cols: 9\n  rows: 6\n  square: 0.025",
        "type: charuco\n  cols: 5\n  rows: 7\n  square: 34\n  marker: 28\n  length_unit: mm\n"
        "  dictionary: DICT_6X6_250",
    )
    t = load_config(write_config(tmp_path, charuco)).target
    assert (t.square, t.marker, t.dictionary) == (pytest.approx(0.034), pytest.approx(0.028), "DICT_6X6_250")
    # "1e-3" has no dot, so YAML reads it as a string; it is still a number to us
    assert load_config(write_config(tmp_path, BASE.replace("0.025", "25e-3"))).target.square == pytest.approx(0.025)


def test_camera_options(tmp_path):
    make_dataset(tmp_path)
    no_cam = BASE.split("camera:")[0] + "robot_poses:" + BASE.split("robot_poses:")[1]
    cfg = load_config(write_config(tmp_path, no_cam))
    assert cfg.camera is None and cfg.camera_model == "pinhole"
    fish = no_cam.replace("robot_poses:", "camera:\n  model: fisheye\nrobot_poses:")
    cfg = load_config(write_config(tmp_path, fish))
    assert cfg.camera is None and cfg.camera_model == "fisheye"
    (tmp_path / "cam.yaml").write_text(
        "camera_matrix: [[600, 0, 320], [0, 600, 240], [0, 0, 1]]\ndistortion_coefficients: [0.1, 0.01, 0.001, 0]\n"
    )
    file_cam = no_cam.replace("robot_poses:", "camera:\n  intrinsics: cam.yaml\n  model: fisheye\nrobot_poses:")
    cfg = load_config(write_config(tmp_path, file_cam))
    assert cfg.camera.model == "fisheye" and cfg.camera_model == "fisheye"
    with pytest.raises(ConfigError, match=r"cam\.yaml: 4 distortion coefficients are pinhole"):
        load_config(write_config(tmp_path, file_cam.replace("  model: fisheye\n", "")))


def test_view_dof_number_or_gaussian(tmp_path):
    make_dataset(tmp_path)
    for value, parsed in (("4", 4.0), ("2.5", 2.5), ("gaussian", None), ("Gaussian", None)):
        cfg = load_config(write_config(tmp_path, BASE + f"refine: {{view_dof: {value}}}\n"))
        assert cfg.refine["view_dof"] == parsed
    for bad in ("0", "-1", "true", "many", ".inf"):
        with pytest.raises(ConfigError, match=r"refine\.view_dof: expected a positive number of degrees of freedom"):
            load_config(write_config(tmp_path, BASE + f"refine: {{view_dof: {bad}}}\n"))


def test_refined_intrinsics_all_none_or_named(tmp_path):
    make_dataset(tmp_path)
    for value, parsed in [("true", True), ("false", False), ("[k1, k2]", ("k1", "k2")), ("k1", ("k1",)),
                          ("[k1, k1, fx]", ("k1", "fx"))]:
        cfg = load_config(write_config(tmp_path, BASE + f"refine: {{intrinsics: {value}}}\n"))
        assert cfg.refine["intrinsics"] == parsed
    with pytest.raises(ConfigError, match=r"refine\.intrinsics: unknown parameter 'k7'; expected names from fx, fy"):
        load_config(write_config(tmp_path, BASE + "refine: {intrinsics: [k1, k7]}\n"))
    with pytest.raises(ConfigError, match=r"refine\.intrinsics: expected true, false or a list of names"):
        load_config(write_config(tmp_path, BASE + "refine: {intrinsics: 1}\n"))


def test_target_poses_instead_of_images(tmp_path):
    make_dataset(tmp_path)
    (tmp_path / "tracker.txt").write_text("\n".join(f"0.0 0.0 {0.5 + 0.01 * i} 0 0 0" for i in range(12)))
    text = (
        "setup: eye_to_hand\nrobot_poses:\n  file: poses.csv\n  format: xyz_quat\n"
        "target_poses:\n  file: tracker.txt\n  format: xyz_rotvec\n"
    )
    cfg = load_config(write_config(tmp_path, text))
    assert cfg.image_paths == () and cfg.target is None and cfg.target_poses.what == "target_poses"
    robot, target = load_pose_tables(cfg)
    assert len(robot) == len(target) == 12
    (tmp_path / "tracker.txt").write_text("0.0 0.0 0.5 0 0 0\n")
    with pytest.raises(DataError, match=r"1 target poses in tracker\.txt but 12 robot poses in poses\.csv"):
        load_pose_tables(cfg)


# ----------------------------------------------------------------------------------------------------------------
# real dataset layouts (the config lives in tmp_path, paths are absolute)
# ----------------------------------------------------------------------------------------------------------------
@pytest.mark.realdata
def test_visp_eye_in_hand_config(tmp_path):
    d = _need(DATASETS / "visp-franka" / "apps" / "calibration" / "hand-eye" / "data-eye-in-hand").resolve()
    cfg = load_config(
        write_config(
            tmp_path,
            f"""\
        setup: eye_in_hand
        images: {d}/franka_image-*.png
        target: {{type: chessboard, cols: 9, rows: 6, square: 0.0236}}
        camera: {{intrinsics: {d}/franka_camera.xml}}
        robot_poses: {{files: {d}/franka_pose_rPe_*.yaml, format: pose_vector_yaml}}
        """,
        )
    )
    robot, _ = load_pose_tables(cfg)
    assert [p.name for p in cfg.image_paths] == [f"franka_image-{i}.png" for i in range(1, 9)]
    assert robot.names == tuple(f"franka_pose_rPe_{i}" for i in range(1, 9))
    assert cfg.camera.K[0, 0] == pytest.approx(607.5931396484375)


@pytest.mark.realdata
def test_franka_charuco_config_json_poses(tmp_path):
    d = _need(DATASETS / "franka-charuco-kvasios").resolve()
    cfg = load_config(
        write_config(
            tmp_path,
            f"""\
        setup: eye_in_hand
        images: {d}/data/captured-data/pose_*/image.png
        target: {{type: charuco, cols: 5, rows: 7, square: 0.034, marker: 0.028, dictionary: DICT_6X6_250}}
        camera: {{intrinsics: {d}/data/captured-data/pose_00/data.json}}
        robot_poses: {{files: {d}/data/captured-data/pose_*/data.json, format: matrix, json_key: O_T_EE}}
        """,
        )
    )
    robot, _ = load_pose_tables(cfg)
    assert len(cfg.image_paths) == len(robot) == 12
    assert cfg.image_paths[10].parent.name == "pose_10"


@pytest.mark.realdata
def test_pumpkin_config_natural_order(tmp_path):
    ex = _need(DATASETS / "pumpkin-eih-chessboard" / "examples").resolve()
    cfg = load_config(
        write_config(
            tmp_path,
            f"""\
        setup: eye_in_hand
        images: {ex}/eih/*_Color.png
        target: {{type: chessboard, cols: 9, rows: 6, square: 18, length_unit: mm}}
        camera: {{intrinsics: {ex}/camera_parameters.yml}}
        robot_poses: {{file: {ex}/robot_poses.yaml, format: xyz_rotvec}}
        """,
        )
    )
    robot, _ = load_pose_tables(cfg)
    assert [p.name for p in cfg.image_paths][:3] == ["1_Color.png", "2_Color.png", "3_Color.png"]
    assert cfg.image_paths[-1].name == "16_Color.png" and robot.names[-1] == "pose16"
