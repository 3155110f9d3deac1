"""Continuous capture (issue 15): streams read, interpolated, clock offset estimated, paired, calibrated, every
capability against the simulator's ground truth (``handeyecal.simulate.streams``)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from handeyecal import calibrate_poses
from handeyecal.camera import CameraModel
from handeyecal.cli import main
from handeyecal.diagnose.checks import check_time_skew
from handeyecal.errors import ConfigError, DataError
from handeyecal.io.config import parse_config
from handeyecal.se3 import rotation_distance
from handeyecal.simulate.poses import NoiseModel
from handeyecal.simulate.streams import (
    simulate_streams,
    write_bag,
    write_joint_csv,
    write_stream_csv,
    write_tum,
)
from handeyecal.streams import (
    PoseInterpolator,
    TimedPoses,
    blur_weights,
    coarse_offset,
    pair_streams,
    refine_offset,
    select_keyframes,
)
from handeyecal.streams.reader import joints_to_poses, read_camera_info, read_joint_stream, read_pose_stream


def _x_error(X, X_true):
    return float(np.rad2deg(rotation_distance(X[:3, :3], X_true[:3, :3]))), float(
        1e3 * np.linalg.norm(X[:3, 3] - X_true[:3, 3]))


def _exact(**kw):
    """Streams without noise (the interpolation and the offset are then all that is measured)."""
    return simulate_streams(noise=NoiseModel(), jitter_s=0.0, drop_fraction=0.0, burst_s=0.0, outlier_fraction=0.0,
                            exposure_s=0.0, **kw)


# ------------------------------------------------------------------------------------------------------------------
# interpolation
# ------------------------------------------------------------------------------------------------------------------
def test_interpolation_matches_the_true_motion_between_samples():
    fine = _exact(duration_s=4, robot_rate_hz=1000, rng=2)  # the truth, densely
    sparse = fine.robot.subset(np.arange(0, len(fine.robot), 10))  # 100 Hz
    mid = fine.robot.subset(np.arange(5, len(fine.robot) - 10, 10))  # halfway between the sparse samples
    for method, tol_mm in (("cubic", 0.005), ("linear", 0.2)):
        T = PoseInterpolator(sparse, method)(mid.t)
        err_mm = 1e3 * np.linalg.norm(T[:, :3, 3] - mid.T[:, :3, 3], axis=1).max()
        err_deg = np.rad2deg(rotation_distance(T[:, :3, :3], mid.T[:, :3, :3])).max()
        assert err_mm < tol_mm, (method, err_mm)
        assert err_deg < 0.01, (method, err_deg)
    # cubic translation is better than linear on a smooth motion
    lin = PoseInterpolator(sparse, "linear")(mid.t)
    cub = PoseInterpolator(sparse, "cubic")(mid.t)
    assert np.abs(cub[:, :3, 3] - mid.T[:, :3, 3]).max() < 0.1 * np.abs(lin[:, :3, 3] - mid.T[:, :3, 3]).max()


def test_interpolation_refuses_gaps_and_extrapolation_naming_them():
    s = _exact(duration_s=4, robot_rate_hz=200, robot_gap=(2.0, 0.25), rng=1)
    ip = PoseInterpolator(s.robot)
    reasons = ip.check([2.1, -5.0, 100.0, 1.0])
    assert "gap" in reasons[0] and "2.000" in reasons[0] and "0.25" in reasons[0]
    assert reasons[1].startswith("before the start") and reasons[2].startswith("after the end")
    assert reasons[3] == ""
    with pytest.raises(DataError, match=r"at 2.100000 s: in a gap of simulated robot stream: no sample from 2.000 "
                                        r"to 2.255 s"):
        ip([1.0, 2.1])
    assert ip.gaps and abs(ip.gaps[0][1] - ip.gaps[0][0] - 0.255) < 0.01


def test_streams_with_timestamps_out_of_order_are_refused_with_the_sample():
    with pytest.raises(DataError, match=r"sample 2 .*not after"):
        TimedPoses(np.array([0.0, 1.0, 0.5]), np.tile(np.eye(4), (3, 1, 1)), "robot.csv")


# ------------------------------------------------------------------------------------------------------------------
# clock offset
# ------------------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("setup,offset", [("eye_in_hand", 0.0), ("eye_in_hand", 0.5), ("eye_to_hand", -0.8),
                                          ("eye_in_hand", -0.12)])
def test_coarse_offset_needs_no_hand_eye_transform(setup, offset):
    s = simulate_streams(setup, duration_s=20, offset_s=offset, rng=4)
    c = coarse_offset(s.robot, s.camera, max_offset_s=1.0)
    assert abs(c.offset_s - offset) < 0.02, c.offset_s
    assert c.peak_correlation > 0.5
    assert not np.isfinite(c.runner_up_correlation) or c.runner_up_correlation < c.peak_correlation
    assert c.lags_s.min() == pytest.approx(-1.0) and c.lags_s.max() == pytest.approx(1.0)


def test_fine_offset_error_is_within_its_sigma_two_sided():
    """z = (estimate - truth) / sigma over seeds: mean of z^2 inside the two-sided 99 % chi-square band, and every
    error under 1 ms on 30 Hz streams."""
    from scipy.stats import chi2

    z = []
    for seed in range(8):
        s = simulate_streams(duration_s=12, offset_s=0.1 + 0.01 * seed, rng=10 + seed, outlier_fraction=0.0)
        ip = PoseInterpolator(s.robot)
        f = refine_offset(ip, s.camera.t, s.camera.T, s.setup, s.X, s.Y, s.offset_s + 0.004)
        err = f.offset_s - s.offset_s
        assert abs(err) < 1e-3, err
        z.append(err / f.sigma_s)
    m = float(np.sum(np.square(z)))
    assert chi2.ppf(0.005, len(z)) < m < chi2.ppf(0.995, len(z)), z


# ------------------------------------------------------------------------------------------------------------------
# pairing, keyframes, the calibration
# ------------------------------------------------------------------------------------------------------------------
def test_pair_streams_recovers_offset_and_x_and_beats_nearest_timestamp_pairing():
    s = simulate_streams(duration_s=20, offset_s=0.1, rng=7, robot_gap=(8.0, 0.3))
    p = pair_streams(s.robot, s.camera, s.setup, n_keyframes=60)
    assert abs(p.offset_s - 0.1) < 1e-3
    assert p.offset_source == "estimated" and 0 < p.offset_sigma_s < 1e-3
    np.testing.assert_allclose(p.t_robot, p.t_camera + p.offset_s)
    dropped = p.dropped
    assert dropped and all("gap" in r for _, r in dropped)  # the images in the robot gap, each with the reason
    in_gap = (s.camera.t + 0.1 > 8.0) & (s.camera.t + 0.1 < 8.3)
    assert {i for i, _ in dropped} >= set(np.flatnonzero(in_gap[:-1] & in_gap[1:]).tolist())
    res = calibrate_poses(p.T_base_ee, p.T_cam_target, setup=s.setup)
    r_deg, t_mm = _x_error(res.X, s.X)
    assert r_deg < 0.1 and t_mm < 1.5, (r_deg, t_mm)
    # the naive pairing (nearest robot sample to the camera's own timestamp) is far worse
    k = np.clip(np.searchsorted(s.robot.t, p.t_camera), 0, len(s.robot) - 1)
    naive = calibrate_poses(s.robot.T[k], p.T_cam_target, setup=s.setup, method="park")
    nr, nt = _x_error(naive.X, s.X)
    assert nt > 3 * t_mm and nr > 2 * r_deg, (nr, nt, r_deg, t_mm)


def test_a_given_offset_is_used_as_given():
    s = simulate_streams(duration_s=8, offset_s=-0.3, rng=3)
    p = pair_streams(s.robot, s.camera, s.setup, offset=-0.3, n_keyframes=None)
    assert p.coarse is None and p.fine is None and p.offset_sigma_s == 0
    assert p.camera_index.size == len(s.camera) - len(p.dropped)


def test_keyframes_prefer_sharp_images_and_spread_rotations():
    s = simulate_streams(duration_s=20, exposure_s=0.02, blur_fail_deg=5.0, rng=5)
    p = pair_streams(s.robot, s.camera, s.setup, offset=s.offset_s, exposure_s=0.02, n_keyframes=40)
    blur_all = s.blur_deg
    blur_kf = s.blur_deg[p.camera_index]
    assert np.median(blur_kf) < 0.7 * np.median(blur_all), (np.median(blur_kf), np.median(blur_all))
    # smooth weights: half at the reference blur, monotone
    b = np.deg2rad(np.linspace(0, 1, 50))
    w = blur_weights(b, 0.1)
    assert w[0] == 1 and np.all(np.diff(w) < 0) and blur_weights(np.deg2rad(0.1), 0.1) == pytest.approx(0.5)
    # spread: the keyframes' rotations cover more than the same number of consecutive images
    E = p.T_base_ee
    k, _ = select_keyframes(E, np.ones(len(E)), 10)
    spread = np.rad2deg(rotation_distance(E[k][:, None, :3, :3], E[k][None, :, :3, :3])).mean()
    block = np.rad2deg(rotation_distance(E[:10][:, None, :3, :3], E[:10][None, :, :3, :3])).mean()
    assert spread > block


def test_camera_outliers_do_not_move_the_offset():
    s = simulate_streams(duration_s=15, offset_s=0.25, outlier_fraction=0.05, rng=9)
    assert s.outliers.sum() > 10
    p = pair_streams(s.robot, s.camera, s.setup, n_keyframes=50)
    assert abs(p.offset_s - 0.25) < 1e-3


def test_joint_stream_through_the_arm_model():
    s = simulate_streams(duration_s=15, offset_s=0.05, motion="joints", robot_model="ur5e", rng=2)
    from handeyecal.streams.reader import TimedJoints

    E = joints_to_poses(TimedJoints(s.robot.t, s.joints, tuple(f"j{i}" for i in range(6))), "ur5e")
    np.testing.assert_allclose(E.T, s.robot.T, atol=1e-12)
    p = pair_streams(E, s.camera, s.setup, n_keyframes=50)
    assert abs(p.offset_s - 0.05) < 1e-3
    res = calibrate_poses(p.T_base_ee, p.T_cam_target, setup=s.setup)
    assert _x_error(res.X, s.X)[1] < 2.0


# ------------------------------------------------------------------------------------------------------------------
# readers: files written here, without ROS
# ------------------------------------------------------------------------------------------------------------------
def test_bag_written_here_is_read_back(tmp_path):
    s = simulate_streams(duration_s=3, motion="joints", rng=1)
    cam = CameraModel(np.array([[800.0, 0, 320], [0, 800, 240], [0, 0, 1]]), np.array([0.1, -0.05, 0, 0, 0]),
                      640, 480)
    names = [f"joint_{i}" for i in range(6)]
    write_bag(tmp_path / "rec", s.robot, s.camera, parent_frame="base_link", child_frame="tool0",
              joints=(s.robot.t, s.joints, names), camera_info=cam, static={("world", "base_link"): np.eye(4)})
    r = read_pose_stream({"file": "rec", "format": "bag", "topic": "/tf", "parent_frame": "base_link",
                          "child_frame": "tool0"}, tmp_path)
    # ROS stamps are unsigned: the writer shifts every stream by the same 1000 s
    np.testing.assert_allclose(r.t - 1000.0, s.robot.t, atol=1e-8)
    np.testing.assert_allclose(r.T, s.robot.T, atol=1e-12)
    inv = read_pose_stream({"file": "rec", "format": "bag", "topic": "/tf", "parent_frame": "tool0",
                            "child_frame": "base_link"}, tmp_path)
    np.testing.assert_allclose(inv.T @ r.T, np.tile(np.eye(4), (len(r), 1, 1)), atol=1e-12)
    c = read_pose_stream({"file": "rec", "format": "bag", "topic": "/target_pose"}, tmp_path)
    np.testing.assert_allclose(c.t - 1000.0, s.camera.t, atol=1e-8)
    np.testing.assert_allclose(c.T, s.camera.T, atol=1e-12)
    j = read_joint_stream({"file": "rec", "topic": "/joint_states", "joint_names": names[::-1]}, tmp_path)
    np.testing.assert_allclose(j.q, s.joints[:, ::-1], atol=1e-12)
    ci = read_camera_info(tmp_path / "rec")
    np.testing.assert_allclose(ci.K, cam.K) and np.testing.assert_allclose(ci.dist, cam.dist)
    assert (ci.width, ci.height) == (640, 480)
    with pytest.raises(DataError, match=r"no transform between 'base_link' and 'camera'.*base_link->tool0, "
                                        r"world->base_link"):
        read_pose_stream({"file": "rec", "format": "bag", "topic": "/tf", "parent_frame": "base_link",
                          "child_frame": "camera"}, tmp_path)
    with pytest.raises(DataError, match=r"no topic '/pose'.*topics: /camera_info"):
        read_pose_stream({"file": "rec", "format": "bag", "topic": "/pose"}, tmp_path)
    with pytest.raises(DataError, match=r"topic /joint_states: expected PoseStamped.*found sensor_msgs/msg/JointSt"):
        read_pose_stream({"file": "rec", "format": "bag", "topic": "/joint_states"}, tmp_path)
    with pytest.raises(ConfigError, match="parent_frame and child_frame"):
        read_pose_stream({"file": "rec", "format": "bag", "topic": "/tf"}, tmp_path)


def test_csv_and_tum_streams_round_trip_with_units(tmp_path):
    s = simulate_streams(duration_s=2, motion="joints", rng=3)
    write_stream_csv(tmp_path / "robot.csv", s.robot, length_unit="mm")
    write_tum(tmp_path / "cam.tum", s.camera)
    write_joint_csv(tmp_path / "joints.csv", s.robot.t, s.joints, unit="deg")
    r = read_pose_stream({"file": "robot.csv", "format": "xyz_quat", "length_unit": "mm"}, tmp_path)
    np.testing.assert_allclose(r.t, s.robot.t, atol=1e-9)
    np.testing.assert_allclose(r.T, s.robot.T, atol=1e-8)
    c = read_pose_stream({"file": "cam.tum", "format": "tum"}, tmp_path)
    np.testing.assert_allclose(c.T, s.camera.T, atol=1e-8)
    j = read_joint_stream({"file": "joints.csv", "angle_unit": "deg"}, tmp_path)
    np.testing.assert_allclose(j.q, s.joints, atol=1e-8)
    (tmp_path / "bad.tum").write_text("0.0 1 2 3 0 0 0 1\n0.1 1 2 3 0 0 1\n")
    with pytest.raises(DataError, match=r"bad.tum line 2: expected 8 numbers .*found 7"):
        read_pose_stream({"file": "bad.tum", "format": "tum"}, tmp_path)
    (tmp_path / "nohdr.csv").write_text("a,x,y,z,qw,qx,qy,qz\n0,0,0,0,1,0,0,0\n")
    with pytest.raises(DataError, match=r"nohdr.csv line 1: expected a header with a time column"):
        read_pose_stream({"file": "nohdr.csv", "format": "xyz_quat"}, tmp_path)


# ------------------------------------------------------------------------------------------------------------------
# config, command line, report
# ------------------------------------------------------------------------------------------------------------------
def _stream_config(tmp_path, s, keyframes=40):
    write_bag(tmp_path / "rec", s.robot, s.camera)
    (tmp_path / "config.yaml").write_text(
        "setup: eye_in_hand\n"
        "streams:\n"
        "  robot: {file: rec, format: bag, topic: /tf, parent_frame: base, child_frame: tool0}\n"
        "  camera: {file: rec, format: bag, topic: /target_pose}\n"
        f"  keyframes: {keyframes}\n")
    return tmp_path / "config.yaml"


def test_calibrate_command_runs_a_streams_config(tmp_path, capsys):
    s = simulate_streams(duration_s=12, offset_s=-0.2, rng=11, robot_gap=(5.0, 0.3))
    cfg = _stream_config(tmp_path, s, keyframes=30)
    out = tmp_path / "out"
    assert main(["calibrate", str(cfg), "--out", str(out), "--quiet"]) == 0, capsys.readouterr().err
    d = json.loads((out / "result.json").read_text())
    st = d["streams"]
    assert abs(st["offset"]["value_ms"] + 200.0) < 1.0 and st["offset"]["source"] == "estimated"
    assert st["offset"]["coarse"]["curve_lags_ms"] and st["n_keyframes"] == 30
    assert st["n_dropped"] > 0 and all("gap" in x["reason"] for x in st["dropped"])
    X = np.asarray(d["hand_eye"]["matrix"])
    assert _x_error(X, s.X)[1] < 2.0
    html = (out / "report.html").read_text()
    assert 'id="streams"' in html and 'id="fig-offset"' in html and 'id="streams-dropped"' in html


def test_streams_config_errors_are_one_line(tmp_path, capsys):
    s = simulate_streams(duration_s=2, rng=1)
    cfg = _stream_config(tmp_path, s)
    raw = {"setup": "eye_in_hand", "streams": {"robot": {"file": "rec", "format": "bag"}, "camera": {"file": "rec"}},
           "robot_poses": {"file": "rec", "format": "xyz_quat"}}
    with pytest.raises(ConfigError, match="streams: replaces robot_poses"):
        parse_config(raw, tmp_path)
    with pytest.raises(ConfigError, match="exactly one of 'robot'"):
        parse_config({"setup": "eye_in_hand", "streams": {"camera": {"file": "rec"}}}, tmp_path)
    with pytest.raises(ConfigError, match=r"streams\.keyframes"):
        parse_config({"setup": "eye_in_hand", "streams": {"robot": {"file": "rec"}, "camera": {"file": "rec"},
                                                          "keyframes": 1}}, tmp_path)
    cfg.write_text(cfg.read_text().replace("/target_pose", "/nothing"))
    code = main(["calibrate", str(cfg), "--out", str(tmp_path / "o"), "--quiet"])
    err = capsys.readouterr().err
    assert code == 3 and "Traceback" not in err
    assert err.strip().splitlines() == ["handeyecal: error: rec: no topic '/nothing' in the bag; topics: /target_pose "
                                        "(geometry_msgs/msg/PoseStamped), /tf (tf2_msgs/msg/TFMessage)"]


# ------------------------------------------------------------------------------------------------------------------
# the stop-and-go skew check
# ------------------------------------------------------------------------------------------------------------------
def test_time_skew_check_warns_on_skewed_stop_and_go_timestamps():
    rng = np.random.default_rng(0)
    t_robot = np.cumsum(rng.uniform(3, 6, 20))  # a stop every few seconds
    ok = check_time_skew(t_robot, t_robot + rng.normal(0, 0.002, 20))
    assert not ok.findings
    const = check_time_skew(t_robot, t_robot + 0.35 + rng.normal(0, 0.002, 20))
    assert [f.code for f in const.findings] == ["time_offset"]
    assert const.findings[0].severity == "warning" and abs(const.figures["median_offset_s"] - 0.35) < 0.01
    t_cam = t_robot + rng.normal(0, 0.002, 20)
    t_cam[[4, 11]] += [0.8, -0.5]  # two images paired with the pose of another moment
    skew = check_time_skew(t_robot, t_cam)
    assert [f.code for f in skew.findings] == ["time_skew"] and skew.figures["skewed_views"] == [4, 11]


def test_stop_and_go_run_with_skewed_timestamps_warns(tmp_path, capsys):
    """A pose-level stop-and-go config whose timestamps file shows a constant 0.4 s skew: the run warns
    (``time_offset``), and names the views whose own skew differs."""
    from handeyecal.simulate import simulate_poses
    from handeyecal.simulate.streams import _atomic_text

    ds = simulate_poses("eye_in_hand", 15, rng=4)
    write_stream_csv(tmp_path / "robot.csv", TimedPoses(np.arange(15.0), ds.T_base_ee, "robot"))
    write_stream_csv(tmp_path / "cam.csv", TimedPoses(np.arange(15.0), ds.T_cam_target, "cam"))
    rng = np.random.default_rng(1)
    t_robot = np.cumsum(rng.uniform(3, 6, 15))
    t_cam = t_robot + 0.4 + rng.normal(0, 0.002, 15)
    t_cam[7] += 0.9
    _atomic_text(tmp_path / "times.csv", "robot_s,camera_s\n" + "".join(f"{a:.6f},{b:.6f}\n"
                                                                       for a, b in zip(t_robot, t_cam, strict=True)))
    (tmp_path / "config.yaml").write_text(
        "setup: eye_in_hand\n"
        "robot_poses: {file: robot.csv, format: xyz_quat, quaternion_order: wxyz}\n"
        "target_poses: {file: cam.csv, format: xyz_quat, quaternion_order: wxyz}\n"
        "timestamps: {file: times.csv}\n")
    out = tmp_path / "out"
    assert main(["calibrate", str(tmp_path / "config.yaml"), "--out", str(out), "--quiet", "--no-report"]) == 0
    text = (out / "result.json").read_text()
    d = json.loads(text)
    found = [f for f in _findings(d) if f.get("code") in ("time_offset", "time_skew")]
    codes = {f["code"]: f for f in found}
    assert codes["time_offset"]["severity"] == "warning" and abs(codes["time_offset"]["value"] - 0.4) < 0.01
    assert codes["time_skew"]["severity"] == "warning" and 7 in codes["time_skew"]["views"]


def _findings(node):
    if isinstance(node, dict):
        if "code" in node and "severity" in node:
            yield node
        for v in node.values():
            yield from _findings(v)
    elif isinstance(node, list):
        for v in node:
            yield from _findings(v)


def test_image_stream_in_a_bag_detected_and_calibrated(tmp_path, capsys):
    """Rendered images (motion blur from the simulated motion) in a ROS 2 bag: detected, posed, paired with the
    tf stream at the estimated offset; a blank image is listed as dropped with the reason."""
    from handeyecal.simulate.dataset import default_camera, default_target
    from handeyecal.simulate.render import Renderer
    from handeyecal.simulate.texture import make_texture

    cam = default_camera(320, 240, distortion="none")
    tgt = default_target("chessboard")
    s = simulate_streams(duration_s=4, camera_rate_hz=10, offset_s=0.08, outlier_fraction=0.0, drop_fraction=0.0,
                         burst_s=0.0, rng=21)
    ren = Renderer(cam, make_texture(tgt))
    rng = np.random.default_rng(0)
    ims = [ren.render(T, rng=rng, motion_blur_px=float(np.deg2rad(b) * cam.K[0, 0]))
           for T, b in zip(s.T_cam_target_true, s.blur_deg, strict=True)]
    ims[5] = np.full_like(ims[5], 128)  # the target not found
    write_bag(tmp_path / "rec", s.robot, images=(s.camera.t, ims), camera_info=cam, compressed=True)
    (tmp_path / "config.yaml").write_text(
        "setup: eye_in_hand\n"
        "target: {type: chessboard, cols: 9, rows: 6, square: 0.025}\n"
        "streams:\n"
        "  robot: {file: rec, format: bag, topic: /tf, parent_frame: base, child_frame: tool0}\n"
        "  camera: {file: rec, format: bag, topic: /camera/image_raw}\n"
        "  keyframes: all\n")
    out = tmp_path / "out"
    assert main(["calibrate", str(tmp_path / "config.yaml"), "--out", str(out), "--quiet", "--no-report"]) == 0, \
        capsys.readouterr().err
    d = json.loads((out / "result.json").read_text())
    st = d["streams"]
    assert st["images"]["n_failed"] >= 1 and st["dropped"][0]["index"] == 5
    assert st["dropped"][0]["reason"].startswith("target not found")
    assert abs(st["offset"]["value_ms"] - 80.0) < 3.0
    r_deg, t_mm = _x_error(np.asarray(d["hand_eye"]["matrix"]), s.X)
    assert r_deg < 0.5 and t_mm < 5.0, (r_deg, t_mm)


def test_calibrate_command_with_a_joint_csv_stream_and_a_tum_camera_stream(tmp_path, capsys):
    s = simulate_streams(duration_s=12, offset_s=0.3, motion="joints", robot_model="ur5e", rng=8)
    write_joint_csv(tmp_path / "joints.csv", s.robot.t, s.joints, unit="deg")
    write_tum(tmp_path / "cam.tum", s.camera)
    (tmp_path / "config.yaml").write_text(
        "setup: eye_in_hand\n"
        "streams:\n"
        "  joints: {file: joints.csv, model: ur5e, angle_unit: deg}\n"
        "  camera: {file: cam.tum, format: tum}\n"
        "  keyframes: 25\n")
    out = tmp_path / "out"
    assert main(["calibrate", str(tmp_path / "config.yaml"), "--out", str(out), "--quiet", "--no-report"]) == 0, \
        capsys.readouterr().err
    d = json.loads((out / "result.json").read_text())
    assert abs(d["streams"]["offset"]["value_ms"] - 300.0) < 1.0
    assert "(fk of UR5e)" in d["streams"]["robot"]["name"]
    assert _x_error(np.asarray(d["hand_eye"]["matrix"]), s.X)[1] < 2.0


def test_eye_to_hand_streams_at_1000_hz_robot_and_60_hz_camera():
    s = simulate_streams("eye_to_hand", duration_s=12, robot_rate_hz=1000, camera_rate_hz=60, offset_s=-0.45, rng=13)
    p = pair_streams(s.robot, s.camera, s.setup, n_keyframes=60)
    assert abs(p.offset_s + 0.45) < 1e-3 and abs(p.offset_s + 0.45) < 5 * p.offset_sigma_s
    res = calibrate_poses(p.T_base_ee, p.T_cam_target, setup=s.setup)
    r_deg, t_mm = _x_error(res.X, s.X)
    assert r_deg < 0.1 and t_mm < 2.0, (r_deg, t_mm)


def test_simulate_command_writes_a_streams_dataset_that_calibrates(tmp_path, capsys):
    out = tmp_path / "sim"
    assert main(["simulate", "--out", str(out), "--streams", "--duration", "10", "--offset-ms", "-150",
                 "--seed", "3"]) == 0
    truth = json.loads((out / "ground_truth.json").read_text())
    assert truth["offset_s"] == pytest.approx(-0.15)
    cfg = parse_config(__import__("yaml").safe_load((out / "config.yaml").read_text()), out)
    from handeyecal.pipeline import stream_pose_tables

    robot, tracker, info = stream_pose_tables(cfg)
    assert abs(info["offset"]["value_ms"] + 150.0) < 1.0
    res = calibrate_poses(robot.T, tracker.T, setup="eye_in_hand")
    assert _x_error(res.X, np.asarray(truth["X"]))[1] < 2.0
    # the CSV and TUM copies hold the same streams
    r = read_pose_stream({"file": "robot.csv", "format": "xyz_quat"}, out)
    c = read_pose_stream({"file": "camera.tum", "format": "tum"}, out)
    assert len(r) == truth["n_robot"] and len(c) == truth["n_camera"]


# ------------------------------------------------------------------------------------------------------------------
# a camera stream known only up to scale (visual odometry, monocular SfM): camera_motion_scale with streams
# ------------------------------------------------------------------------------------------------------------------
#: Tolerances in standard deviations of the estimate: 4 sigma for one Gaussian quantity (two-sided p = 6e-5 per
#: check); the 6-vector of X's error against chi2(6) at p = 1e-3 (22.46).
Z_TOL = 4.0
CHI2_6_P001 = 22.46


def _x_chi2(d, X_true):
    """Mahalanobis distance squared of result.json's X from the truth under its own covariance (left tangent,
    ``exp(xi) X_true = X``)."""
    from handeyecal.se3 import se3_log

    X = np.asarray(d["hand_eye"]["matrix"])
    xi = se3_log(X @ np.linalg.inv(X_true))
    cov = np.asarray(d["uncertainty"]["cov"])[:6, :6]
    return float(xi @ np.linalg.solve(cov, xi))


def _scale_at(truth_scale, truth_drift, duration_s, tau):
    return truth_scale * np.exp(truth_drift * tau / duration_s)


def test_scaled_tum_camera_stream_with_a_clock_offset_calibrates_end_to_end(tmp_path, capsys):
    """A visual-odometry camera stream (translations times 0.37) 100 ms behind the robot's clock, as TUM, the robot
    stream as CSV: the offset from the rotations alone, then the scale with X; each within its own sigma of the
    truth."""
    s = simulate_streams(duration_s=15, offset_s=0.1, camera_scale=0.37, rng=4)
    np.testing.assert_allclose(s.camera_scale, 0.37)
    write_stream_csv(tmp_path / "robot.csv", s.robot)
    write_tum(tmp_path / "cam.tum", s.camera)
    (tmp_path / "config.yaml").write_text(
        "setup: eye_in_hand\n"
        "camera_motion_scale: unknown\n"
        "streams:\n"
        "  robot: {file: robot.csv, format: xyz_quat}\n"
        "  camera: {file: cam.tum, format: tum}\n"
        "  keyframes: 40\n")
    out = tmp_path / "out"
    assert main(["calibrate", str(tmp_path / "config.yaml"), "--out", str(out), "--quiet", "--no-report"]) == 0, \
        capsys.readouterr().err
    d = json.loads((out / "result.json").read_text())
    off = d["streams"]["offset"]
    assert off["fine"]["sigma_translation_mm"] is None  # the rotation-only adjustment
    assert abs(off["value_ms"] - 100.0) < Z_TOL * off["sigma_ms"], off
    cs = d["refinement"]["camera_scale"]
    assert cs["model"] == "constant"
    assert abs(cs["scale"] - 0.37) < Z_TOL * cs["scale_sigma"], cs
    assert cs["scale_sigma"] / cs["scale"] < 0.02  # measured: 0.5 % for this motion
    assert _x_chi2(d, s.X) < CHI2_6_P001


def test_simulated_drifting_scale_stream_calibrates_with_the_drift(tmp_path, capsys):
    """``handeyecal simulate --streams --camera-scale 0.5 --camera-scale-drift 0.1``: the written config sets
    ``camera_motion_scale: drift``; the calibration gives the scale at the first keyframe and the drift over the
    keyframes' span, each within its sigma of the ground truth's model."""
    sim = tmp_path / "sim"
    assert main(["simulate", "--out", str(sim), "--streams", "--duration", "15", "--offset-ms", "100",
                 "--camera-scale", "0.5", "--camera-scale-drift", "0.1", "--seed", "5"]) == 0
    truth = json.loads((sim / "ground_truth.json").read_text())
    assert truth["camera_scale"] == 0.5 and truth["camera_scale_drift"] == 0.1
    tau = np.asarray(truth["camera_t_capture_s"])
    np.testing.assert_allclose(truth["camera_scale_per_sample"], _scale_at(0.5, 0.1, 15.0, tau))
    cfg = sim / "config.yaml"
    assert "camera_motion_scale: drift" in cfg.read_text()
    cfg.write_text(cfg.read_text() + "  keyframes: 40\n")
    out = tmp_path / "out"
    assert main(["calibrate", str(cfg), "--out", str(out), "--quiet", "--no-report"]) == 0, capsys.readouterr().err
    d = json.loads((out / "result.json").read_text())
    off = d["streams"]["offset"]
    assert abs(off["value_ms"] - 100.0) < Z_TOL * off["sigma_ms"], off
    cs = d["refinement"]["camera_scale"]
    assert cs["model"] == "drift"
    kf = sorted(d["streams"]["keyframes"], key=lambda k: k["t_camera_s"])  # each with its camera sample index
    s_true = np.asarray(truth["camera_scale_per_sample"])[[kf[0]["index"], kf[-1]["index"]]]
    assert abs(cs["scale"] - s_true[0]) < Z_TOL * cs["scale_sigma"], (cs["scale"], s_true, cs["scale_sigma"])
    drift_true = float(np.log(s_true[1] / s_true[0]))
    assert abs(cs["log_drift"] - drift_true) < Z_TOL * cs["log_drift_sigma"], (cs["log_drift"], drift_true)
    assert _x_chi2(d, np.asarray(truth["X"])) < CHI2_6_P001


def test_unknown_camera_scale_with_an_image_stream_is_a_config_error(tmp_path):
    """Images give metric target poses (PnP on the known target): an unknown scale is refused in one line."""
    s = simulate_streams(duration_s=1, camera_rate_hz=5, rng=1)
    write_bag(tmp_path / "rec", s.robot, images=(s.camera.t, [np.zeros((8, 8), np.uint8)] * len(s.camera)))
    raw = {"setup": "eye_in_hand", "camera_motion_scale": "unknown",
           "target": {"type": "chessboard", "cols": 9, "rows": 6, "square": 0.025},
           "streams": {"robot": {"file": "rec", "format": "bag", "topic": "/tf", "parent_frame": "base",
                                 "child_frame": "tool0"},
                       "camera": {"file": "rec", "format": "bag", "topic": "/camera/image_raw"}}}
    with pytest.raises(ConfigError, match=r"^camera_motion_scale: unknown needs a camera pose stream; "
                                          r"streams\.camera is an image topic.*metric") as exc:
        parse_config(raw, tmp_path)
    assert "\n" not in str(exc.value)
    raw["streams"]["camera"]["topic"] = "/target_pose"  # no such topic: not images, so no scale error here
    raw["camera_motion_scale"] = "sometimes"
    with pytest.raises(ConfigError, match="camera_motion_scale: expected one of known, unknown, drift"):
        parse_config(raw, tmp_path)


def test_rotation_only_fine_offset_is_invariant_to_a_drifting_scale():
    """The rotation-only adjustment does not see the camera's translations: a stream scaled by 0.37 with a 20 %
    drift gives the same offset as the metric one (same noise draws), and it is within its sigma of the truth."""
    kw = {"duration_s": 8, "offset_s": 0.1, "rng": 6}
    metric = simulate_streams(**kw)
    scaled = simulate_streams(camera_scale=0.37, camera_scale_drift=0.2, **kw)
    np.testing.assert_allclose(scaled.camera.T[:, :3, :3], metric.camera.T[:, :3, :3])
    interp = PoseInterpolator(metric.robot)
    t = metric.camera.t
    keep = interp.ok(t + 0.08) & interp.ok(t + 0.12)
    start = dict(X0=metric.X, Y0=metric.Y, dt0=0.09, rotation_only=True)
    a = refine_offset(interp, t[keep], metric.camera.T[keep], "eye_in_hand", **start)
    b = refine_offset(interp, t[keep], scaled.camera.T[keep], "eye_in_hand", **start)
    assert a.converged and b.converged and b.rotation_only and np.isnan(b.sigma_translation_mm)
    assert b.offset_s == pytest.approx(a.offset_s, abs=1e-12) and b.sigma_s == pytest.approx(a.sigma_s, rel=1e-9)
    assert abs(b.offset_s - 0.1) < Z_TOL * b.sigma_s, (b.offset_s, b.sigma_s)
    # the full adjustment: its translation rows fit the metric stream, not the scaled one (measured: a residual
    # translation scale of 1.2 mm against 9.0 mm), which the rotation-only one never looks at
    f = refine_offset(interp, t[keep], metric.camera.T[keep], "eye_in_hand", metric.X, metric.Y, 0.09)
    c = refine_offset(interp, t[keep], scaled.camera.T[keep], "eye_in_hand", metric.X, metric.Y, 0.09)
    assert c.sigma_translation_mm > 4 * f.sigma_translation_mm, (c.sigma_translation_mm, f.sigma_translation_mm)
