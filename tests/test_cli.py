"""The command line: the main job on the shipped demo data, and the errors users hit (one line, exit code, no
traceback, a previous good result never overwritten)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from demo_edits import invert_robot_poses, shift_robot_pose
from handeyecal.cli import main
from handeyecal.refine import tangent_error
from handeyecal.se3 import rotation_distance, translation_distance
from handeyecal.simulate.dataset import ensure_demo_dataset, read_ground_truth


@pytest.fixture
def demo_copy(tmp_path) -> Path:
    src = ensure_demo_dataset()
    dst = tmp_path / "data"
    shutil.copytree(src, dst)
    return dst


def _run(argv, capsys):
    code = main(argv)
    cap = capsys.readouterr()
    return code, cap.out, cap.err


def test_calibrate_demo_recovers_ground_truth_within_noise(demo_copy, tmp_path, capsys):
    out = tmp_path / "out"
    code, stdout, err = _run(["calibrate", str(demo_copy / "config.yaml"), "--out", str(out), "--workers", "1"],
                             capsys)
    assert code == 0, err
    data = json.loads((out / "result.json").read_text())
    truth = read_ground_truth(demo_copy)
    X = np.array(data["hand_eye"]["matrix"])
    # The demo has robot noise 0.02 deg / 0.1 mm per view and ~0.1 px corner noise over 13 views: a closed form
    # lands within a few sigma / sqrt(13) of the truth, i.e. well inside 0.1 deg / 1 mm.
    assert np.rad2deg(rotation_distance(X, truth.X)) < 0.1
    assert translation_distance(X, truth.X) * 1e3 < 1.0
    assert data["hand_eye"]["name"] == "T_ee_cam" and data["other"]["name"] == "T_base_target"
    # the motion-blurred view is listed with its reason, not dropped
    views = data["views"]
    assert len(views) == 14 and sum(v["used"] for v in views) == 13
    bad = next(v for v in views if not v["used"])
    assert bad["image"].endswith("view_02.png") and "no chessboard 9x6 found" in bad["reason"]
    assert "T_ee_cam" in stdout and "view_02.png" in stdout
    # the intrinsics used, for ROS: camera_info.yaml reads back as the result's camera
    from handeyecal.io import load_intrinsics

    cam = load_intrinsics(out / "camera_info.yaml")
    np.testing.assert_array_equal(cam.K, np.array(data["intrinsics"]["K"]))
    assert (cam.width, cam.height) == (640, 480)


def test_json_output_is_the_result_file(demo_copy, tmp_path, capsys):
    out = tmp_path / "out"
    code, stdout, _ = _run(["calibrate", str(demo_copy / "config.yaml"), "--out", str(out), "--json"], capsys)
    assert code == 0
    printed = json.loads(stdout)
    written = json.loads((out / "result.json").read_text())
    assert printed["hand_eye"] == written["hand_eye"]


def test_demo_command_reports_error_against_truth(tmp_path, capsys):
    code, stdout, _ = _run(["demo", "--out", str(tmp_path / "demo")], capsys)
    assert code == 0
    assert "error vs truth" in stdout and (tmp_path / "demo" / "result.json").is_file()
    # the view the simulator blurred on purpose is named as such (ground_truth.json records it)
    assert ("deliberate fault  view 2 (images/view_02.png) was spoiled on purpose by the simulator: the robot was "
            "still moving during the exposure") in stdout and "linear motion blur; the calibration: not used" in stdout


def _error_line(err: str) -> str:
    # the stage lines ("handeyecal: detecting ...") may precede it; the error is one line, no traceback
    lines = [ln for ln in err.strip().splitlines()
             if ln.strip() and not (ln.startswith("handeyecal: ") and not ln.startswith("handeyecal: error: "))]
    assert len(lines) == 1, err  # one line, no traceback
    assert "Traceback" not in err
    return lines[0]


def test_missing_config_is_a_usage_error(tmp_path, capsys):
    code, _, err = _run(["calibrate", str(tmp_path / "nope.yaml"), "--out", str(tmp_path / "o")], capsys)
    assert code == 2
    assert "nope.yaml" in _error_line(err)


def test_pose_count_mismatch(demo_copy, tmp_path, capsys):
    poses = demo_copy / "robot_poses.csv"
    poses.write_text("".join(poses.read_text().splitlines(keepends=True)[:-1]))  # drop the last pose
    code, _, err = _run(["calibrate", str(demo_copy / "config.yaml"), "--out", str(tmp_path / "o")], capsys)
    assert code == 3
    assert "14 images but 13 robot poses" in _error_line(err)


def test_unparseable_pose_line_names_file_and_line(demo_copy, tmp_path, capsys):
    poses = demo_copy / "robot_poses.csv"
    lines = poses.read_text().splitlines(keepends=True)
    lines[3] = "0.1,0.2,0.3,1.0,0.0,0.0\n"  # a number missing on the third pose (line 4)
    poses.write_text("".join(lines))
    code, _, err = _run(["calibrate", str(demo_copy / "config.yaml"), "--out", str(tmp_path / "o")], capsys)
    line = _error_line(err)
    assert code == 3
    assert "robot_poses.csv" in line and "line 4" in line and "6" in line


def test_board_size_matching_nothing_suggests_the_inner_corner_count(demo_copy, tmp_path, capsys):
    cfg = demo_copy / "config.yaml"
    cfg.write_text(cfg.read_text().replace("cols: 9, rows: 6", "cols: 10, rows: 7"))
    code, _, err = _run(["calibrate", str(cfg), "--out", str(tmp_path / "o"), "--workers", "1"], capsys)
    line = _error_line(err)
    assert code == 3
    assert "found in none of the 14 images" in line and "inner-corner count" in line
    # one summary naming the count the images do show, not the same reason once per image
    assert "images/view_00.png shows a 9x6 chessboard: set target: {cols: 9, rows: 6}" in line, line
    assert line.count("no chessboard") <= 1 and len(line) < 400, line


def test_a_reason_shared_by_many_views_is_said_once():
    from handeyecal.pipeline import _grouped_reasons

    failed = [(f"images/view_{i:02d}.png", "no chessboard 10x7 found") for i in range(14)]
    failed.append(("images/view_14.png", "image unreadable"))
    text = _grouped_reasons(failed)
    assert text == ("no chessboard 10x7 found (14 views: images/view_00.png, images/view_01.png, images/view_02.png "
                    "and 11 more); image unreadable (1 view: images/view_14.png)")


def test_translation_in_wrong_unit_is_caught(demo_copy, tmp_path, capsys):
    cfg = demo_copy / "config.yaml"
    poses = demo_copy / "robot_poses.csv"
    rows = poses.read_text().splitlines()
    scaled = [rows[0]] + [",".join(f"{float(v) * (1000 if k < 3 else 1)!r}" for k, v in enumerate(r.split(",")))
                          for r in rows[1:]]
    poses.write_text("\n".join(scaled) + "\n")  # millimetres, while the config says m
    code, _, err = _run(["calibrate", str(cfg), "--out", str(tmp_path / "o")], capsys)
    line = _error_line(err)
    assert code == 2  # a configuration error (the unit the config declares), not a data error
    assert "length_unit" in line and "mm" in line


def test_failed_run_never_overwrites_a_good_result(demo_copy, tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["calibrate", str(demo_copy / "config.yaml"), "--out", str(out), "--quiet"]) == 0
    before = {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()}
    poses = demo_copy / "robot_poses.csv"
    poses.write_text("".join(poses.read_text().splitlines(keepends=True)[:-2]))
    capsys.readouterr()
    assert main(["calibrate", str(demo_copy / "config.yaml"), "--out", str(out), "--quiet"]) == 3
    after = {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()}
    assert after == before


def test_refining_intrinsics_with_the_hand_eye_transform(demo_copy, tmp_path, capsys):
    cfg = demo_copy / "config.yaml"
    cfg.write_text(cfg.read_text() + "refine: {intrinsics: true}\n")
    out = tmp_path / "out"
    assert main(["calibrate", str(cfg), "--out", str(out), "--quiet", "--no-report"]) == 0
    data = json.loads((out / "result.json").read_text())
    assert data["intrinsics"]["source"] == "refined (start: given)"
    K = np.array(data["intrinsics"]["K"])
    sigma = data["refinement"]["camera_sigma"]
    truth = read_ground_truth(demo_copy)
    K_true = np.array(json.loads((demo_copy / "ground_truth.json").read_text())["settings"]["camera"]["K"])
    # the refined focal lengths and principal point lie within 5 reported sigmas of the simulator's truth
    for name, (r, c) in {"fx": (0, 0), "fy": (1, 1), "cx": (0, 2), "cy": (1, 2)}.items():
        assert abs(K[r, c] - K_true[r, c]) < 5 * sigma[name], (name, K[r, c], K_true[r, c], sigma[name])
    X = np.array(data["hand_eye"]["matrix"])
    assert translation_distance(X, truth.X) * 1e3 < 1.0


def test_refine_block_is_checked(demo_copy, tmp_path, capsys):
    cfg = demo_copy / "config.yaml"
    cfg.write_text(cfg.read_text() + "refine: {sigma_robot_rotation_deg: 0.02}\n")
    code, _, err = _run(["calibrate", str(cfg), "--out", str(tmp_path / "o")], capsys)
    assert code == 2 and "give both sigma_robot_rotation_deg and sigma_robot_translation_mm" in _error_line(err)


def test_timestamps_flag_views_whose_pose_belongs_to_another_moment(demo_copy, tmp_path, capsys):
    rows = ["robot_s,camera_s"]
    for i in range(14):
        skew = 0.8 if i in (5, 9) else 0.0  # two images taken 0.8 s after their robot pose was read
        rows.append(f"{10.0 * i!r},{10.0 * i + 0.01 + skew!r}")
    (demo_copy / "times.csv").write_text("\n".join(rows) + "\n")
    cfg = demo_copy / "config.yaml"
    cfg.write_text(cfg.read_text() + "timestamps: {file: times.csv}\n")
    out = tmp_path / "out"
    main(["calibrate", str(cfg), "--out", str(out), "--quiet", "--no-report"])
    data = json.loads((out / "result.json").read_text())
    skew = [f for f in data["checks"]["findings"] if f["code"] == "time_skew"]
    assert skew and sorted(skew[0]["views"]) == [5, 9]  # dataset view indices (view 2 is not used)


def test_timestamps_row_count_is_checked(demo_copy, tmp_path, capsys):
    (demo_copy / "times.csv").write_text("0 0\n1 1\n")
    cfg = demo_copy / "config.yaml"
    cfg.write_text(cfg.read_text() + "timestamps: {file: times.csv}\n")
    code, _, err = _run(["calibrate", str(cfg), "--out", str(tmp_path / "o")], capsys)
    assert code == 3 and "times.csv: 2 timestamp rows but 14 views" in _error_line(err)


def test_a_wrong_square_size_is_measured_from_the_robot_motion(demo_copy, tmp_path, capsys):
    # the board is printed at 25 mm but configured as 22.5 mm (a printer's "fit to page" does this): the robot's
    # metric translations measure the true size, and the default refine.target_scale: auto uses it
    cfg = demo_copy / "config.yaml"
    cfg.write_text(cfg.read_text().replace("square: 0.025", "square: 0.0225"))
    truth = read_ground_truth(demo_copy)
    out = tmp_path / "auto"
    code, _, err = _run(["calibrate", str(cfg), "--out", str(out), "--quiet", "--no-report"], capsys)
    assert code == 0, err
    data = json.loads((out / "result.json").read_text())
    target = data["refinement"]["target"]
    assert target["estimated"] and target["configured_size_mm"] == pytest.approx(22.5)
    assert abs(target["measured_size_mm"] - 25.0) < 4 * target["measured_size_sigma_mm"]
    assert target["measured_size_sigma_mm"] < 0.25
    finding = next(f for f in data["checks"]["findings"] if f["code"] == "scale_mismatch")
    assert finding["severity"] == "warning" and "the result uses the measured size" in finding["message"]
    # X lies within its reported uncertainty of the truth (tangent error, the uncertainty's own parametrisation)
    X = np.array(data["hand_eye"]["matrix"])
    sigma_mm = np.array(data["uncertainty"]["T_ee_cam"]["sigma_translation_mm"])
    err_mm = np.abs(tangent_error(X, truth.X)[3:]) * 1e3
    assert np.all(err_mm < 4.5 * sigma_mm), (err_mm, sigma_mm)
    assert data["validation"]["loo"]["summary"]["median_center_mm"] < 1.0
    # the report's robot-predicted corners use the measured size too: they land on the detected ones
    from handeyecal.report import detections_from_cache, view_corners

    pred = [c.rms_pred_px for c in view_corners(data, detections_from_cache(out, data)).values() if c.n_points]
    assert len(pred) == 13 and max(pred) < 2.0, pred
    # held at the configured size: the scale finding is an error, the verdict "do not use", and X is off
    fixed = tmp_path / "fixed"
    cfg.write_text(cfg.read_text() + "refine: {target_scale: fixed}\n")
    code, _, _ = _run(["calibrate", str(cfg), "--out", str(fixed), "--quiet", "--no-report"], capsys)
    data = json.loads((fixed / "result.json").read_text())
    assert code == 3 and data["verdict"]["level"] == "do_not_use"
    assert not data["refinement"]["target"]["estimated"]
    assert next(f for f in data["checks"]["findings"] if f["code"] == "scale_mismatch")["severity"] == "error"
    assert translation_distance(np.array(data["hand_eye"]["matrix"]), truth.X) * 1e3 > 3.0


def test_target_scale_mode_is_checked(demo_copy, tmp_path, capsys):
    cfg = demo_copy / "config.yaml"
    cfg.write_text(cfg.read_text() + "refine: {target_scale: yes}\n")
    code, _, err = _run(["calibrate", str(cfg), "--out", str(tmp_path / "o")], capsys)
    assert code == 2 and "refine.target_scale: expected one of auto, estimate, fixed, got True" in _error_line(err)


def test_inverted_robot_poses_are_named_and_the_advised_key_fixes_them(demo_copy, tmp_path, capsys):
    # the controller exported the base in the flange frame (T_ee_base): the checks say so and name the fix,
    # robot_poses: {invert: true}, which gives the ground truth back
    cfg = demo_copy / "config.yaml"
    invert_robot_poses(demo_copy)
    code, _, _ = _run(["calibrate", str(cfg), "--out", str(tmp_path / "bad"), "--quiet", "--no-report"], capsys)
    data = json.loads((tmp_path / "bad" / "result.json").read_text())
    assert code == 3
    finding = next(f for f in data["checks"]["findings"] if f["code"] == "inverted_robot_poses")
    assert "robot_poses: {invert: true}" in finding["advice"]
    cfg.write_text(cfg.read_text().replace("angle_unit: rad}", "angle_unit: rad, invert: true}"))
    code, _, err = _run(["calibrate", str(cfg), "--out", str(tmp_path / "good"), "--quiet", "--no-report"], capsys)
    assert code == 0, err
    data = json.loads((tmp_path / "good" / "result.json").read_text())
    assert not [f for f in data["checks"]["findings"] if f["code"] == "inverted_robot_poses"]
    truth = read_ground_truth(demo_copy)
    assert translation_distance(np.array(data["hand_eye"]["matrix"]), truth.X) * 1e3 < 1.0


def test_a_wrong_robot_pose_is_excluded_and_the_verdict_rests_on_the_rest(demo_copy, tmp_path, capsys):
    """One recorded pose 36 mm off (a pose table out of step): the pair check names the view, the refinement
    excludes it with its evidence, and the verdict is "usable" (the result does not use that view, but it is
    worth a look), not "do not use"; X stays at the truth."""
    shift_robot_pose(demo_copy)  # view 5, 36 mm off
    out = tmp_path / "out"
    code, _, err = _run(["calibrate", str(demo_copy / "config.yaml"), "--out", str(out), "--quiet", "--no-report"],
                        capsys)
    data = json.loads((out / "result.json").read_text())
    assert code == 0, err
    assert data["verdict"]["level"] == "usable", data["verdict"]
    view = data["views"][5]
    assert not view["used"] and view["reason"].startswith("excluded by the refinement: robot pose disagrees")
    pair = next(f for f in data["checks"]["findings"] if f["code"] == "pair_inconsistency")
    assert pair["severity"] == "warning" and pair["views"] == [5]
    assert pair["message"].endswith("the refinement excluded this view from the result")
    truth = read_ground_truth(demo_copy)
    assert translation_distance(np.array(data["hand_eye"]["matrix"]), truth.X) * 1e3 < 1.0


def test_intrinsics_for_another_resolution_are_refused(demo_copy, tmp_path, capsys):
    intr = demo_copy / "intrinsics.yaml"
    intr.write_text(intr.read_text().replace("image_width: 640", "image_width: 1280").replace(
        "image_height: 480", "image_height: 960"))
    code, _, err = _run(["calibrate", str(demo_copy / "config.yaml"), "--out", str(tmp_path / "o")], capsys)
    assert code == 3
    line = _error_line(err)
    assert "view_00.png: image is 640x480 pixels but the intrinsics are for 1280x960" in line, line


def _export_heads(folder: Path) -> dict[str, str]:
    """The first comment lines of every export file, comment markers kept."""
    names = ["hand_eye_static_tf.sh", "hand_eye.launch.py", "hand_eye.urdf", "hand_eye.yaml", "hand_eye_matrix.txt",
             "camera_info.yaml"]
    return {n: "\n".join((folder / n).read_text().splitlines()[:3]) for n in names}


def test_a_do_not_use_run_keeps_the_previous_result_unless_forced(demo_copy, tmp_path, capsys):
    """A good result in --out, then a run that ends in "do not use" (the square size configured 10 % wrong and held
    fixed): the good result.json and exports stay byte for byte, the new run goes to OUT/rejected/, every one of its
    export files starts with the verdict in its own comment syntax, and the terminal says where each one is;
    --force replaces the previous result."""
    cfg = demo_copy / "config.yaml"
    out = tmp_path / "out"
    assert main(["calibrate", str(cfg), "--out", str(out), "--quiet", "--no-report"]) == 0
    before = {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()}
    assert "WARNING" not in "".join(_export_heads(out).values())  # a good run's exports carry no warning
    cfg.write_text(cfg.read_text().replace("square: 0.025", "square: 0.0225") + "refine: {target_scale: fixed}\n")
    capsys.readouterr()
    code, _, err = _run(["calibrate", str(cfg), "--out", str(out), "--no-report"], capsys)
    assert code == 3
    assert {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()} == before
    rejected = json.loads((out / "rejected" / "result.json").read_text())
    assert rejected["verdict"]["level"] == "do_not_use"
    assert rejected["provenance"]["previous_result_kept"] == str(out / "result.json")
    assert f"{out / 'result.json'} and its exports are kept" in err and str(out / "rejected") in err
    heads = _export_heads(out / "rejected")
    marker = {"hand_eye_static_tf.sh": "# WARNING", "hand_eye.launch.py": "# WARNING", "hand_eye.urdf": "  WARNING",
              "hand_eye.yaml": "# WARNING", "hand_eye_matrix.txt": "# WARNING", "camera_info.yaml": "# WARNING"}
    for name, head in heads.items():
        lines = head.splitlines()
        first = lines[1] if name.endswith((".sh", ".urdf")) else lines[0]  # after #!/bin/sh and <!--
        assert first.startswith(marker[name] + ": handeyecal verdict DO NOT USE"), (name, head)
        assert "scale_mismatch" in head, (name, head)  # the main reason follows
    # the files still parse as what they are
    import ast
    import xml.etree.ElementTree as ET

    import yaml

    ast.parse((out / "rejected" / "hand_eye.launch.py").read_text())
    ET.fromstring("<r>" + (out / "rejected" / "hand_eye.urdf").read_text() + "</r>")
    yaml.safe_load((out / "rejected" / "hand_eye.yaml").read_text())
    assert np.loadtxt(out / "rejected" / "hand_eye_matrix.txt").shape == (8, 4)
    # --force: the "do not use" result replaces the previous one
    assert main(["calibrate", str(cfg), "--out", str(out), "--quiet", "--no-report", "--force"]) == 3
    forced = json.loads((out / "result.json").read_text())
    assert forced["verdict"]["level"] == "do_not_use" and "previous_result_kept" not in forced["provenance"]
    assert (out / "hand_eye_matrix.txt").read_text().startswith("# WARNING: handeyecal verdict DO NOT USE")


def test_the_summary_piped_has_stage_lines_whole_lines_and_each_finding_once(demo_copy, tmp_path, capsys):
    """Piped (capsys is no terminal): stage lines on stderr for solve, checks and every leave-one-out count; the
    summary on stdout not wrapped at 80 columns, image names whole and relative to the config's folder, each
    finding printed once (the verdict's reason that restates it is not printed again), the quaternion in both
    orders and the point-error line saying what the point is."""
    long_dir = "images_of_the_calibration_session_on_the_second_cell_with_the_new_camera_mount_and_lens"
    (demo_copy / "images").rename(demo_copy / long_dir)
    cfg = demo_copy / "config.yaml"
    cfg.write_text(cfg.read_text().replace("images: images/*.png", f"images: {long_dir}/*.png"))
    shift_robot_pose(demo_copy)  # one pose 36 mm off: a pair_inconsistency warning, verdict usable
    code, out, err = _run(["calibrate", str(cfg), "--out", str(tmp_path / "o"), "--no-report", "--workers", "1"],
                          capsys)
    assert code == 0, err
    assert "handeyecal: solving over 13 views" in err and "handeyecal: checking the data" in err
    assert "handeyecal: leave-one-view-out fold 1/13" in err and "handeyecal: leave-one-view-out fold 13/13" in err
    assert "handeyecal: done in" in err
    data = json.loads((tmp_path / "o" / "result.json").read_text())
    assert any(r.startswith("pair_inconsistency:") for r in data["verdict"]["reasons"])
    assert any(d["title"] == "robot and camera motions disagree" for d in data["verdict"]["details"])
    assert out.count("pair_inconsistency") == 1, out
    assert any(len(line) > 100 for line in out.splitlines())  # not hard-wrapped at 80 columns
    # the unused view's image name whole, on one line with its view number, relative to the config's folder
    assert any(f"view 2   {long_dir}/view_02.png  not used: no detection" in line for line in out.splitlines()), out
    q = data["hand_eye"]["quaternion_wxyz"]
    wxyz = " ".join(f"{v: .6f}" for v in q)
    xyzw = " ".join(f"{v: .6f}" for v in [*q[1:], q[0]])
    assert f"wxyz {wxyz};  xyzw (ROS) {xyzw}" in out
    point = next(line for line in out.splitlines() if "point error" in line)
    assert "on the camera's optical axis at the median target distance" in point and "position error in ee" in point


def test_shown_paths_are_normalised_and_relative_to_the_config_folder(tmp_path):
    from handeyecal.pipeline import _display

    base = (tmp_path / "cfg").resolve()
    assert _display(base / "sub" / ".." / "images" / "a.png", base) == "images/a.png"
    outside = _display(base / ".." / "other" / "b.png", base)
    assert outside == str(tmp_path.resolve() / "other" / "b.png") and ".." not in outside


def test_config_help_prints_the_shipped_reference_and_calibrate_help_points_to_it(capsys):
    from importlib.resources import files

    shipped = files("handeyecal").joinpath("data", "config.md").read_text(encoding="utf-8")
    code, out, _ = _run(["config-help"], capsys)
    assert code == 0 and out == shipped and "## `robot_poses` and `target_poses`" in out
    # single source: docs/config.md points at the shipped file instead of repeating it
    docs = Path(__file__).resolve().parents[1] / "docs" / "config.md"
    assert "src/handeyecal/data/config.md" in docs.read_text() and len(docs.read_text()) < 400
    with pytest.raises(SystemExit):
        main(["calibrate", "--help"])
    assert "handeyecal config-help" in capsys.readouterr().out


def test_simulate_options_have_help_with_defaults_and_its_hint_is_a_working_command(tmp_path, capsys):
    import shlex

    from handeyecal.cli import _parser

    sim = next(a for a in _parser()._subparsers._group_actions[0].choices.items() if a[0] == "simulate")[1]
    for action in sim._actions:
        if action.dest in ("help",):
            continue
        assert action.help and ("default" in action.help or action.required), action.option_strings
    out = tmp_path / "ds"
    code, stdout, _ = _run(["simulate", "--out", str(out), "--views", "6", "--width", "640", "--height", "480",
                            "--failures", "0", "--seed", "1", "--clean-images"], capsys)
    assert code == 0
    hint = next(line for line in stdout.splitlines() if "calibrate with:" in line).split("calibrate with:")[1]
    argv = shlex.split(hint)
    assert argv[:2] == ["handeyecal", "calibrate"] and "--out" in argv
    code, _, err = _run([*argv[1:], "--quiet", "--no-report"], capsys)
    assert code in (0, 3), err  # it runs (the verdict of 6 views is its business)
    assert (Path(argv[argv.index("--out") + 1]) / "result.json").is_file()


def test_a_single_apriltag_without_tag_id_uses_the_one_id_seen_and_says_so(tmp_path, capsys):
    import yaml

    from handeyecal.simulate import ImageModel, simulate_dataset
    from handeyecal.simulate.dataset import default_camera
    from handeyecal.targets import TargetSpec

    data = simulate_dataset(tmp_path / "ds", target=TargetSpec("apriltag", marker=0.08, dictionary="tag36h11",
                                                               tag_id=5),
                            n_views=8, camera=default_camera(640, 480, "none"), seed=3, n_failures=0,
                            image=ImageModel.clean())
    cfg = data.path / "config.yaml"
    doc = yaml.safe_load(cfg.read_text())
    assert doc["target"].pop("tag_id") == 5
    cfg.write_text(yaml.safe_dump(doc))
    code, out, err = _run(["calibrate", str(cfg), "--out", str(tmp_path / "o"), "--no-report"], capsys)
    assert code in (0, 3), err  # the verdict of 8 views is not the point here
    note = "target.tag_id not given: using tag 5, the only tag36h11 id in the images (seen in 8 of 8)"
    assert note in err and note in out
    result = json.loads((tmp_path / "o" / "result.json").read_text())
    assert result["target"]["tag_id"] == 5 and result["notes"] == [note] and result["n_used"] >= 6
    # a second tag in some images: the config must choose, and the error names the ids it could choose from
    other = simulate_dataset(tmp_path / "ds6", target=TargetSpec("apriltag", marker=0.08, dictionary="tag36h11",
                                                                 tag_id=6),
                             n_views=3, camera=default_camera(640, 480, "none"), seed=4, n_failures=0,
                             image=ImageModel.clean())
    images = sorted((data.path / "images").iterdir())
    for k, src in enumerate(sorted((other.path / "images").iterdir())):
        shutil.copyfile(src, images[k])
    code, _, err = _run(["calibrate", str(cfg), "--out", str(tmp_path / "o2"), "--no-report"], capsys)
    assert code == 2
    assert ("target.tag_id: not given, and the images show several tag36h11 tags: 5 (in 5 images), 6 (in 3 images); "
            "set target.tag_id") in _error_line(err)


def test_the_inversion_fix_is_one_line_to_paste(demo_copy, tmp_path, capsys):
    """Robot poses exported inverted: the summary prints the config's robot_poses line with invert: true, and
    pasting it over the config's own line gives the ground truth back."""
    cfg = demo_copy / "config.yaml"
    invert_robot_poses(demo_copy)
    code, out, _ = _run(["calibrate", str(cfg), "--out", str(tmp_path / "bad"), "--no-report"], capsys)
    assert code == 3
    lines = out.splitlines()
    k = next(i for i, line in enumerate(lines) if line.strip().startswith("fix "))
    assert str(cfg.name) in lines[k]
    fix = lines[k + 1].strip()
    assert fix.startswith("robot_poses: {") and fix.endswith("invert: true}"), fix
    text = "\n".join(fix if line.startswith("robot_poses:") else line for line in cfg.read_text().splitlines())
    cfg.write_text(text + "\n")
    code, _, err = _run(["calibrate", str(cfg), "--out", str(tmp_path / "good"), "--quiet", "--no-report"], capsys)
    assert code == 0, err
    data = json.loads((tmp_path / "good" / "result.json").read_text())
    truth = read_ground_truth(demo_copy)
    assert translation_distance(np.array(data["hand_eye"]["matrix"]), truth.X) * 1e3 < 1.0


def test_target_poses_invert_key_reads_camera_in_target_poses(demo_copy, tmp_path, capsys):
    """A tracker that gives the camera in the target frame (T_target_cam): the check names target_poses:
    {invert: true}, the summary prints the config's line with it to paste, and that gives the ground truth back."""
    truth = read_ground_truth(demo_copy)
    from handeyecal.se3 import invert

    Tt = invert(truth.T_cam_target_true)
    (demo_copy / "tracker.txt").write_text("\n".join(" ".join(f"{v:.15g}" for v in T.ravel()) for T in Tt) + "\n")
    cfg = demo_copy / "tracker.yaml"
    base = ("setup: eye_in_hand\nrobot_poses: {file: robot_poses.csv, format: xyz_quat, quaternion_order: wxyz}\n"
            "target_poses: {file: tracker.txt, format: matrix%s}\n")
    cfg.write_text(base % "")
    code, out, _ = _run(["calibrate", str(cfg), "--out", str(tmp_path / "bad"), "--no-report"], capsys)
    data = json.loads((tmp_path / "bad" / "result.json").read_text())
    finding = next(f for f in data["checks"]["findings"] if f["code"] == "inverted_target_poses")
    assert code == 3 and "target_poses: {invert: true}" in finding["advice"]
    # the summary prints the whole line to paste, and it is the key the advice names
    fix = "target_poses: {file: tracker.txt, format: matrix, invert: true}"
    assert f"\n                    {fix}\n" in out, out
    cfg.write_text(cfg.read_text().replace("target_poses: {file: tracker.txt, format: matrix}", fix))
    code, _, err = _run(["calibrate", str(cfg), "--out", str(tmp_path / "good"), "--quiet", "--no-report"], capsys)
    assert code == 0, err
    data = json.loads((tmp_path / "good" / "result.json").read_text())
    assert translation_distance(np.array(data["hand_eye"]["matrix"]), truth.X) * 1e3 < 1.0


def test_images_outside_the_config_folder_are_shown_without_dotdot(demo_copy, tmp_path, capsys):
    """A config in a sub-folder naming ../images: result.json's image names are absolute and normalised (no ..),
    and the summary names the images' folder once and each image relative to it."""
    sub = demo_copy / "configs"
    sub.mkdir()
    text = (demo_copy / "config.yaml").read_text()
    for name in ("images/", "intrinsics.yaml", "robot_poses.csv"):
        text = text.replace(name, "../" + name)
    (sub / "config.yaml").write_text(text)
    code, out, err = _run(["calibrate", str(sub / "config.yaml"), "--out", str(tmp_path / "o"), "--no-report"],
                          capsys)
    assert code == 0, err
    data = json.loads((tmp_path / "o" / "result.json").read_text())
    images = [v["image"] for v in data["views"]]
    assert all(".." not in i and Path(i).is_absolute() for i in images), images[:2]
    assert images[2] == str((demo_copy / "images" / "view_02.png").resolve())
    assert ".." not in data["provenance"]["config"]
    assert f"  images            in {(demo_copy / 'images').resolve()} (outside the config's folder" in out
    assert "    view 2   view_02.png  not used: no detection" in out and "/../" not in out
