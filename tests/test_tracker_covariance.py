"""Tracker poses with their covariances (``target_pose_covariance``): reading, conversion, and the pose-level
adjustment they weight, against simulator truth."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from handeyecal.cli import main
from handeyecal.errors import ConfigError, DataError
from handeyecal.io.config import load_config
from handeyecal.io.covariance import CovarianceSpec, load_pose_covariances
from handeyecal.refine import tangent_error
from handeyecal.refine.posegraph import decoupled_covariance, left_covariance
from handeyecal.se3 import se3_exp, se3_log, so3_exp
from handeyecal.simulate import NoiseModel, simulate_poses

ROS = np.array([3, 4, 5, 0, 1, 2])  # rotation-first index -> ROS (x y z rx ry rz) position


def _random_decoupled(rng, n, rot_deg=0.05, lateral_mm=0.1, depth_mm=0.6):
    """Per-view covariances of (rotation about the camera axes at the target origin, origin translation),
    rotation first, SI units: depth worst, every view's axes turned and correlated differently."""
    out = np.empty((n, 6, 6))
    for i in range(n):
        Q = so3_exp(rng.normal(size=3))
        S = np.diag(np.r_[[np.deg2rad(rot_deg)] * 3, 1e-3 * lateral_mm, 1e-3 * lateral_mm, 1e-3 * depth_mm])
        B = np.eye(6)
        B[:3, :3] = Q
        A = B @ S
        A[3:, :3] = 0.3 * rng.normal(size=(3, 3)) * 1e-3 * lateral_mm / np.deg2rad(rot_deg) * S[:3, :3]
        out[i] = A @ A.T
    return out


def _measure(C_true, cov_dec, rng):
    """Target poses with decoupled errors drawn from ``cov_dec``: R' = exp(w) R, t' = t + d."""
    C = C_true.copy()
    for i, S in enumerate(cov_dec):
        e = np.linalg.cholesky(S) @ rng.normal(size=6)
        C[i, :3, :3] = so3_exp(e[:3]) @ C_true[i, :3, :3]
        C[i, :3, 3] = C_true[i, :3, 3] + e[3:]
    return C


def _ros_rows(cov_dec, length_scale=1.0):
    """36 values per view, ROS order and convention, translation in metres / length_scale."""
    u = np.r_[np.ones(3), np.full(3, 1.0 / length_scale)]
    rows = []
    for S in cov_dec:
        ros = np.empty((6, 6))
        ros[np.ix_(ROS, ROS)] = S * np.outer(u, u)
        rows.append(" ".join(f"{v:.17g}" for v in ros.ravel()))
    return "\n".join(rows) + "\n"


def test_left_covariance_inverts_decoupled_and_matches_sampling():
    rng = np.random.default_rng(0)
    C = se3_exp(np.array([[0.3, -0.2, 0.1, 0.05, -0.02, 0.6]]))
    dec = _random_decoupled(rng, 1)
    left = left_covariance(dec, C)
    np.testing.assert_allclose(decoupled_covariance(left, C), dec, rtol=1e-12, atol=1e-20)
    # sample decoupled errors, read them back as left perturbations of the pose
    draws = np.linalg.cholesky(dec[0]) @ rng.normal(size=(6, 40000))
    T = np.repeat(C, draws.shape[1], axis=0)
    T[:, :3, :3] = so3_exp(draws[:3].T) @ C[0, :3, :3]
    T[:, :3, 3] = C[0, :3, 3] + draws[3:].T
    xi = se3_log(T @ np.linalg.inv(C[0]))
    np.testing.assert_allclose(np.cov(xi.T), left[0], rtol=0.05, atol=0.03 * np.abs(left[0]).max())


def test_ros_layout_is_read_into_rotation_first_si_units(tmp_path):
    rng = np.random.default_rng(1)
    dec = _random_decoupled(rng, 4)
    (tmp_path / "cov.txt").write_text("# x y z rx ry rz, mm and rad\n" + _ros_rows(dec, 1e-3))
    spec = CovarianceSpec.from_config({"file": "cov.txt", "length_unit": "mm"}, tmp_path)
    np.testing.assert_allclose(load_pose_covariances(spec, 4), dec, rtol=1e-12, atol=1e-22)
    for i in range(4):  # one JSON file per view, a dumped ROS message
        ros = np.empty((6, 6))
        ros[np.ix_(ROS, ROS)] = dec[i]
        (tmp_path / f"pose_{i}.json").write_text(json.dumps({"pose": {}, "covariance": ros.ravel().tolist()}))
    spec = CovarianceSpec.from_config({"files": "pose_*.json", "json_key": "covariance"}, tmp_path)
    np.testing.assert_allclose(load_pose_covariances(spec, 4), dec, rtol=1e-12, atol=1e-22)
    for i in range(4):  # `ros2 topic echo` of a PoseWithCovarianceStamped: the covariance is under pose.covariance
        ros = np.empty((6, 6))
        ros[np.ix_(ROS, ROS)] = dec[i]
        body = "\n".join(f"  - {float(v)!r}" for v in ros.ravel())
        (tmp_path / f"msg_{i}.yaml").write_text(
            "header:\n  frame_id: camera\npose:\n  pose:\n    position: {x: 0.1, y: 0.0, z: 0.5}\n"
            f"    orientation: {{x: 0.0, y: 0.0, z: 0.0, w: 1.0}}\n  covariance:\n{body}\n")
    spec = CovarianceSpec.from_config({"files": "msg_*.yaml", "json_key": "pose.covariance"}, tmp_path)
    np.testing.assert_allclose(load_pose_covariances(spec, 4), dec, rtol=1e-12, atol=1e-22)
    spec = CovarianceSpec.from_config({"files": "msg_*.yaml", "json_key": "pose.cov"}, tmp_path)
    with pytest.raises(DataError, match=r"msg_0.yaml: no key 'pose.cov' \(target_pose_covariance.json_key\)"):
        load_pose_covariances(spec, 4)


def test_bad_covariance_files_are_named_with_their_line(tmp_path):
    dec = _random_decoupled(np.random.default_rng(2), 3)
    good = _ros_rows(dec).splitlines()
    (tmp_path / "cov.txt").write_text("")
    spec = CovarianceSpec.from_config({"file": "cov.txt"}, tmp_path)

    def check(lines, message):
        (tmp_path / "cov.txt").write_text("\n".join(lines) + "\n")
        with pytest.raises(DataError, match=message):
            load_pose_covariances(spec, 3)

    check([good[0], " ".join(good[1].split()[:35]), good[2]], r"cov.txt line 2: expected 36 covariance values")
    check([good[0], good[1], good[2].replace(good[2].split()[0], "abc", 1)], r"cov.txt line 3: expected 36")
    check(good[:2], r"cov.txt: 2 rows of covariance values .* but 3 views")
    asym = np.array(good[1].split(), dtype=float)
    asym[1] += 1e-3 * np.abs(asym).max()
    check([good[0], " ".join(map(str, asym)), good[2]], r"cov.txt:2: the covariance is not symmetric")
    neg = np.array(good[2].split(), dtype=float)
    neg[0] = -neg[0]  # a negative variance of x
    check([good[0], good[1], " ".join(map(str, neg))], r"cov.txt:3: the covariance is not positive definite")
    with pytest.raises(ConfigError, match="length_unit: expected m or mm"):
        CovarianceSpec.from_config({"file": "cov.txt", "length_unit": "cm"}, tmp_path)
    with pytest.raises(ConfigError, match="exactly one of 'file'"):
        CovarianceSpec.from_config({}, tmp_path)


def _write_tracker_config(tmp_path, ds, C, cov_dec=None, length_unit="m"):
    def rows(T):
        quat = Rotation.from_matrix(T[:, :3, :3]).as_quat()  # x, y, z, w
        return "\n".join(",".join(f"{v:.15g}" for v in (*t[:3, 3], w, x, y, z))
                         for t, (x, y, z, w) in zip(T, quat, strict=True)) + "\n"

    (tmp_path / "robot.csv").write_text(rows(ds.T_base_ee))
    (tmp_path / "tracker.csv").write_text(rows(C))
    fmt = "format: xyz_quat, quaternion_order: wxyz"
    text = (f"setup: {ds.scene.setup}\nrobot_poses: {{file: robot.csv, {fmt}}}\n"
            f"target_poses: {{file: tracker.csv, {fmt}}}\n")
    if cov_dec is not None:
        (tmp_path / "cov.txt").write_text(_ros_rows(cov_dec, 1e-3 if length_unit == "mm" else 1.0))
        text += f"target_pose_covariance: {{file: cov.txt, length_unit: {length_unit}}}\n"
    cfg = tmp_path / "config.yaml"
    cfg.write_text(text)
    return cfg


@pytest.mark.parametrize("setup", ["eye_in_hand", "eye_to_hand"])
def test_tracker_config_with_covariances_end_to_end(tmp_path, setup):
    """Anisotropic tracker noise that differs from view to view, its covariances given in ROS layout (mm): the
    adjustment is weighted by them (variance factor about 1), X lies within its reported uncertainty, and the
    leave-one-out folds run the same estimator. (Against per-axis noise estimated without them, X is about as
    accurate with this noise, ``benchmarks/tracker_covariance.py``; the gain shows where the noise differs in size
    from view to view, ``benchmarks/kinematics.py``.)"""
    rng = np.random.default_rng(3)
    ds = simulate_poses(setup, 20, NoiseModel(robot_rot_deg=0.01, robot_trans_mm=0.05), rng=3)
    dec = _random_decoupled(rng, 20)
    C = _measure(ds.T_cam_target, dec, rng)
    res = {}
    for name, cov in (("cov", dec), ("plain", None)):
        (tmp_path / name).mkdir()
        cfg = _write_tracker_config(tmp_path / name, ds, C, cov, length_unit="mm")
        assert main(["calibrate", str(cfg), "--out", str(tmp_path / name / "out"), "--quiet"]) == 0
        res[name] = json.loads((tmp_path / name / "out" / "result.json").read_text())
    # the report's refinement table says which camera noise model was used, and what became of the robot's
    page = {k: (tmp_path / k / "out" / "report.html").read_text(encoding="utf-8") for k in res}
    assert "variance factor of the given covariances" in page["cov"] and "absorbed into" not in page["cov"]
    # without covariances the robot noise is modelled too (errors in variables), not absorbed
    assert "estimated per camera axis" in page["plain"] and "absorbed into" not in page["plain"]
    assert "robot noise [deg / mm]" in page["plain"]
    assert "corner noise" not in page["cov"] + page["plain"]
    r = res["cov"]
    assert r["method"] == "ml_poses"
    noise = r["refinement"]["camera_noise"]
    assert noise["model"] == "given covariances" and 0.4 < noise["variance_factor"] < 2.5, noise
    assert res["plain"]["refinement"]["camera_noise"]["model"] == "estimated per camera axis"
    assert r["validation"]["loo"]["fit"] == "pose_refinement"
    e = tangent_error(np.array(r["hand_eye"]["matrix"]), ds.scene.X)
    sig = np.sqrt(np.diag(np.array(r["uncertainty"]["cov"])[:6, :6]))  # X's block, left tangent
    assert np.all(np.abs(e) < 4.5 * sig), (e, sig)


def test_covariance_block_needs_tracker_poses(tmp_path):
    (tmp_path / "robot.csv").write_text("0 0 0 1 0 0 0\n")
    (tmp_path / "cov.txt").write_text(" ".join(["0"] * 36) + "\n")
    (tmp_path / "c.yaml").write_text(
        "setup: eye_in_hand\nimages: '*.png'\ntarget: {type: chessboard, cols: 9, rows: 6, square: 0.02}\n"
        "robot_poses: {file: robot.csv, format: xyz_quat}\ntarget_pose_covariance: {file: cov.txt}\n")
    (tmp_path / "a.png").write_bytes(b"")
    with pytest.raises(ConfigError, match="target_pose_covariance: only with target_poses"):
        load_config(tmp_path / "c.yaml")


def test_cli_names_the_bad_covariance_row(tmp_path, capsys):
    ds = simulate_poses("eye_in_hand", 8, NoiseModel(robot_rot_deg=0.01, robot_trans_mm=0.05), rng=4)
    dec = _random_decoupled(np.random.default_rng(4), 8)
    cfg = _write_tracker_config(tmp_path, ds, ds.T_cam_target, dec)
    lines = (tmp_path / "cov.txt").read_text().splitlines()
    lines[5] = " ".join(lines[5].split()[:30])
    (tmp_path / "cov.txt").write_text("\n".join(lines) + "\n")
    assert main(["calibrate", str(cfg), "--out", str(tmp_path / "out"), "--quiet"]) != 0
    err = capsys.readouterr().err.strip()
    assert "cov.txt line 6: expected 36 covariance values (6x6, row-major), found 30" in err
    assert len(err.splitlines()) == 1 and "Traceback" not in err
    assert not (tmp_path / "out" / "result.json").exists()


def test_covariances_pay_off_when_views_differ_in_noise():
    """Each view's noise also scaled by 0.5-3x (near and far views): weighting by the given covariances makes X
    more accurate than one per-axis noise for all views and keeps the 50 % and 95 % regions honest
    (``benchmarks/tracker_covariance.py``, 30 seeds, eye-in-hand: median 0.25 against 0.33 mm, truth inside the
    region 100 % against 80 %)."""
    from handeyecal.refine import refine_poses
    from test_pose_eiv import binomial_bounds, check_coverage, coverage_counts

    err, runs = {"cov": [], "plain": []}, []
    for seed in range(16):
        rng = np.random.default_rng(500 + seed)
        ds = simulate_poses("eye_in_hand", 20, NoiseModel(robot_rot_deg=0.01, robot_trans_mm=0.05), rng=seed)
        dec = _random_decoupled(rng, 20) * (rng.uniform(0.5, 3.0, 20) ** 2)[:, None, None]
        C = _measure(ds.T_cam_target, dec, rng)
        for name, kw in (("cov", {"cov_cam": left_covariance(dec, C)}), ("plain", {})):
            r = refine_poses(ds.T_base_ee, C, "eye_in_hand", reject_views=False, **kw)
            err[name].append(np.linalg.norm(tangent_error(r.X, ds.scene.X)[3:]))
            if name == "cov":
                u = r.uncertainty
                runs.append((u.mahalanobis2(ds.scene.X), [u.region_threshold(0.5), u.region_threshold(0.95)]))
    assert np.median(err["cov"]) < 0.8 * np.median(err["plain"]), err
    # the 50 % and 95 % regions, each count within its two-sided binomial range for 16 runs (a covariance 4x too
    # large or too small fails it: checked on the same runs)
    counts = coverage_counts(runs)
    assert check_coverage(counts, len(runs)), (counts, [binomial_bounds(len(runs), p) for p in (0.5, 0.95)])
    assert not check_coverage(coverage_counts(runs, factor=4.0), len(runs))
    assert not check_coverage(coverage_counts(runs, factor=0.25), len(runs))
