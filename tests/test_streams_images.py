"""An image folder as the camera stream (``format: images``): times from a CSV or from the file names, through the
detection pipeline, end to end against the simulator's truth (rendered images with the simulated motion blur)."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from handeyecal.cli import main
from handeyecal.errors import ConfigError, DataError
from handeyecal.io.config import parse_config
from handeyecal.se3 import rotation_distance
from handeyecal.simulate.streams import simulate_streams, write_bag
from handeyecal.streams.reader import image_folder_times

CAMERA = ("camera: {K: [[%r, 0, %r], [0, %r, %r], [0, 0, 1]], dist: [], width: 320, height: 240}\n")


def _render(tmp_path):
    from handeyecal.simulate.dataset import default_camera, default_target
    from handeyecal.simulate.render import Renderer
    from handeyecal.simulate.texture import make_texture

    cam = default_camera(320, 240, distortion="none")
    s = simulate_streams(duration_s=4, camera_rate_hz=10, offset_s=0.08, outlier_fraction=0.0, drop_fraction=0.0,
                         burst_s=0.0, rng=21)
    ren = Renderer(cam, make_texture(default_target("chessboard")))
    rng = np.random.default_rng(0)
    ims = [ren.render(T, rng=rng, motion_blur_px=float(np.deg2rad(b) * cam.K[0, 0]))
           for T, b in zip(s.T_cam_target_true, s.blur_deg, strict=True)]
    ims[5] = np.full_like(ims[5], 128)  # the target not found
    write_bag(tmp_path / "rec", s.robot)  # the robot's /tf, its clock shifted by the writer's 1000 s
    (tmp_path / "frames").mkdir()
    return cam, s, ims


def _config(tmp_path, cam, camera_block):
    K = cam.K
    (tmp_path / "config.yaml").write_text(
        "setup: eye_in_hand\n"
        "target: {type: chessboard, cols: 9, rows: 6, square: 0.025}\n"
        + CAMERA % (float(K[0, 0]), float(K[0, 2]), float(K[1, 1]), float(K[1, 2]))
        + "streams:\n"
        "  robot: {file: rec, format: bag, topic: /tf, parent_frame: base, child_frame: tool0}\n"
        f"  camera: {camera_block}\n"
        "  keyframes: all\n")
    return tmp_path / "config.yaml"


def _check(tmp_path, capsys, cfg, s):
    out = tmp_path / "out"
    assert main(["calibrate", str(cfg), "--out", str(out), "--quiet", "--no-report"]) == 0, capsys.readouterr().err
    d = json.loads((out / "result.json").read_text())
    st = d["streams"]
    assert st["images"]["n_failed"] >= 1 and st["dropped"][0]["index"] == 5
    assert st["dropped"][0]["reason"].startswith("target not found")
    assert abs(st["offset"]["value_ms"] - 80.0) < 3.0
    X = np.asarray(d["hand_eye"]["matrix"])
    r_deg = float(np.rad2deg(rotation_distance(X[:3, :3], s.X[:3, :3])))
    t_mm = float(1e3 * np.linalg.norm(X[:3, 3] - s.X[:3, 3]))
    assert r_deg < 0.5 and t_mm < 5.0, (r_deg, t_mm)
    return d


def test_image_folder_with_a_times_csv_is_detected_and_calibrated(tmp_path, capsys):
    cam, s, ims = _render(tmp_path)
    rows = ["frame,stamp_ms"]
    for k, (t, im) in enumerate(zip(s.camera.t, ims, strict=True)):  # names not in time order: the CSV decides
        name = f"img_{(k * 7) % len(ims):03d}_{k}.png"
        cv2.imwrite(str(tmp_path / "frames" / name), im)
        rows.append(f"{name},{1e3 * (t + 1000.0):.4f}")
    (tmp_path / "frames" / "notes.txt").write_text("not an image")
    (tmp_path / "times.csv").write_text("\n".join(rows) + "\n")
    cfg = _config(tmp_path, cam, "{file: frames, format: images, times: times.csv, time_column: stamp_ms, "
                                 "time_unit: ms}")
    listed = image_folder_times({"file": "frames", "format": "images", "times": "times.csv",
                                 "time_column": "stamp_ms", "time_unit": "ms"}, tmp_path)
    np.testing.assert_allclose([t for t, _, _ in listed], s.camera.t + 1000.0, atol=1e-6)
    _check(tmp_path, capsys, cfg, s)


def test_image_folder_with_times_in_the_file_names(tmp_path, capsys):
    cam, s, ims = _render(tmp_path)
    for t, im in zip(s.camera.t, ims, strict=True):
        cv2.imwrite(str(tmp_path / "frames" / f"cam0_{round(1e6 * (t + 1000.0))}us.png"), im)
    cfg = _config(tmp_path, cam, r"{file: frames, format: images, time_pattern: 'cam0_(\d+)us', time_unit: us}")
    _check(tmp_path, capsys, cfg, s)


def test_image_folder_errors_are_one_line(tmp_path):
    (tmp_path / "frames").mkdir()
    cv2.imwrite(str(tmp_path / "frames" / "a_1.5.png"), np.zeros((8, 8), np.uint8))
    cv2.imwrite(str(tmp_path / "frames" / "b.png"), np.zeros((8, 8), np.uint8))
    (tmp_path / "times.csv").write_text("t,image\n0.0,a_1.5.png\n0.1,missing.png\n")
    (tmp_path / "robot.tum").write_text("0 0 0 0 0 0 0 1\n1 0 0 0 0 0 0 1\n")
    base = {"setup": "eye_in_hand", "target": {"type": "chessboard", "cols": 9, "rows": 6, "square": 0.025},
            "streams": {"robot": {"file": "robot.tum", "format": "tum"},
                        "camera": {"file": "frames", "format": "images"}}}
    with pytest.raises(ConfigError, match="exactly one of 'times'"):
        parse_config(base, tmp_path)
    base["streams"]["camera"]["times"] = "nope.csv"
    with pytest.raises(ConfigError, match=r"streams.camera.times: .*nope.csv not found"):
        parse_config(base, tmp_path)
    with pytest.raises(DataError, match=r"^times.csv line 3: image 'missing.png' not found in "):
        image_folder_times({"file": "frames", "format": "images", "times": "times.csv"}, tmp_path)
    with pytest.raises(DataError, match=r"^b.png: the file name does not match streams.camera.time_pattern"):
        image_folder_times({"file": "frames", "format": "images", "time_pattern": r"_(\d+\.\d+)"}, tmp_path)
    with pytest.raises(ConfigError, match="has no group"):
        image_folder_times({"file": "frames", "format": "images", "time_pattern": r"\d+"}, tmp_path)
    base["streams"]["camera"]["times"] = "times.csv"
    base["camera_motion_scale"] = "unknown"
    with pytest.raises(ConfigError, match="image topic or folder"):
        parse_config(base, tmp_path)
