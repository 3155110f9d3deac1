"""The check of given intrinsics against the corners (handeyecal.diagnose.check_distortion): simulated corners
through a known lens, checked with the right camera, with the distortion left out, and through the command line."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from handeyecal.camera import CameraModel
from handeyecal.cli import main
from handeyecal.diagnose import check_distortion
from handeyecal.errors import InvalidInputError
from handeyecal.se3 import make_transform, se3_exp, transform_points, translation_distance
from handeyecal.simulate.dataset import ensure_demo_dataset, read_ground_truth
from handeyecal.targets import TargetSpec

K = np.array([[600.0, 0, 320.0], [0, 600.0, 240.0], [0, 0, 1]])
BOARD = TargetSpec("chessboard", cols=9, rows=6, square=0.025)


def views(camera: CameraModel, n: int, sigma_px: float, seed: int):
    """n views of the board at 0.4-0.6 m across the image: (corners, noisy PnP-like start poses)."""
    rng = np.random.default_rng(seed)
    obj = BOARD.object_points() - [0.1, 0.0625, 0]
    corners, T0 = [], []
    for _ in range(n):
        R = se3_exp(np.concatenate([rng.normal(0, 0.35, 3), [0, 0, 0]]))[:3, :3]
        t = [rng.uniform(-0.12, 0.12), rng.uniform(-0.08, 0.08), rng.uniform(0.4, 0.6)]
        T = make_transform(R, t)
        uv = camera.project(transform_points(T, obj)) + rng.normal(0, sigma_px, (len(obj), 2))
        corners.append((obj, uv))
        T0.append(se3_exp(rng.normal(0, 1e-3, 6)) @ T)  # the PnP pose: close, not exact
    return corners, np.stack(T0)


def test_distortion_left_out_of_the_intrinsics_is_found_and_measured():
    true = CameraModel(K=K, dist=[-0.10, 0, 0, 0, 0], width=640, height=480)
    corners, T0 = views(true, 8, 0.2, seed=1)
    rep = check_distortion(CameraModel(K=K, dist=np.zeros(5), width=640, height=480), corners, T0)
    (f,) = rep.findings
    assert f.code == "distortion_mismatch" and f.severity == "warning"
    fig = rep.figures
    assert abs(fig["k1_fitted"] - -0.10) < 4 * fig["k1_sigma"]  # the true coefficient, within its sigma
    assert fig["k1_sigma"] < 0.01
    assert fig["rms_px_k1"] == pytest.approx(0.2 * np.sqrt(2), rel=0.15)  # left: the corner noise (2-D RMS)
    assert fig["rms_px"] > 1.5 * fig["rms_px_k1"]
    assert "k1 = -0.1" in f.message and "given: 0" in f.message


def test_right_intrinsics_give_no_finding():
    true = CameraModel(K=K, dist=[-0.10, 0.03, 0, 0, 0], width=640, height=480)
    p_values = []
    for seed in range(12):
        corners, T0 = views(true, 6, 0.3, seed=seed)
        rep = check_distortion(true, corners, T0)
        assert rep.findings == ()
        assert rep.figures["shift_rms_px"] < 0.2
        p_values.append(rep.figures["p_value"])
    assert min(p_values) > 1e-4  # F test under its null: no tiny p-values


def test_distortion_too_small_to_matter_is_not_reported():
    """Significant but moving the corners by less than DISTORTION_MIN_SHIFT_PX: no warning."""
    true = CameraModel(K=K, dist=[-0.004, 0, 0, 0, 0], width=640, height=480)
    corners, T0 = views(true, 10, 0.05, seed=3)
    rep = check_distortion(CameraModel(K=K, dist=np.zeros(5), width=640, height=480), corners, T0)
    assert rep.figures["p_value"] < 1e-6
    assert rep.figures["shift_rms_px"] < 0.3
    assert rep.findings == ()


def test_bad_input_is_named():
    cam = CameraModel(K=K, dist=np.zeros(5), width=640, height=480)
    corners, T0 = views(cam, 3, 0.1, seed=0)
    with pytest.raises(InvalidInputError, match="3 corner sets but 2 target poses"):
        check_distortion(cam, corners, T0[:2])
    with pytest.raises(InvalidInputError, match="view 1: expected object points"):
        check_distortion(cam, [corners[0], (corners[1][0], corners[1][1][:5]), corners[2]], T0)


def _demo_without_distortion(tmp_path):
    """A copy of the demo whose intrinsics file has the distortion zeroed (the lens: k1 = -0.12, k2 = 0.06)."""
    data = tmp_path / "data"
    shutil.copytree(ensure_demo_dataset(), data)
    intr = data / "intrinsics.yaml"
    text = intr.read_text()
    start = text.index("data: [ -0.12")
    intr.write_text(text[:start] + "data: [ 0., 0., 0., 0., 0. ]\n")
    return data


def _calibrate(config, out):
    code = main(["calibrate", str(config), "--out", str(out), "--quiet", "--no-report", "--workers", "1"])
    res = json.loads((out / "result.json").read_text())
    assert code == (3 if res["verdict"]["level"] == "do_not_use" else 0)
    X = np.array(res["hand_eye"]["matrix"])
    truth = read_ground_truth(ensure_demo_dataset())
    return res, float(translation_distance(X, truth.X) * 1e3)


def test_calibrate_warns_when_the_intrinsics_lack_the_lens_distortion(tmp_path):
    """The demo's intrinsics with the distortion zeroed: the run says so in result.json and the verdict; the advised
    ``refine.intrinsics: [k1, k2]`` estimates the distortion in the adjustment and recovers X."""
    data = _demo_without_distortion(tmp_path)
    res, err_mm = _calibrate(data / "config.yaml", tmp_path / "o")
    (f,) = [f for f in res["checks"]["findings"] if f["code"] == "distortion_mismatch"]
    assert f["severity"] == "warning" and "refine.intrinsics: [k1]" in f["advice"]
    assert res["checks"]["figures"]["distortion"]["k1_fitted"] < -0.05  # the lens has k1 = -0.12 (and k2)
    assert res["verdict"]["level"] != "good"
    assert any("distortion_mismatch" in r for r in res["verdict"]["reasons"])

    cfg = data / "config.yaml"
    cfg.write_text(cfg.read_text() + "refine: {intrinsics: [k1, k2]}\n")
    fixed, fixed_err_mm = _calibrate(cfg, tmp_path / "k")
    assert fixed["intrinsics"]["source"] == "refined (start: given)"
    assert fixed["intrinsics"]["dist"][0] == pytest.approx(-0.12, abs=0.01)
    assert fixed["intrinsics"]["K"] == res["intrinsics"]["K"]  # only the named parameters move
    assert "distortion" not in fixed["checks"]["figures"]  # the adjustment models it: no check
    assert fixed_err_mm < 0.6 * err_mm and fixed_err_mm < 0.5


def test_demo_intrinsics_pass_the_distortion_check(tmp_path):
    out = tmp_path / "o"
    assert main(["calibrate", str(ensure_demo_dataset() / "config.yaml"), "--out", str(out), "--quiet",
                 "--no-report", "--workers", "1"]) == 0
    res = json.loads((out / "result.json").read_text())
    assert not [f for f in res["checks"]["findings"] if f["code"] == "distortion_mismatch"]
    fig = res["checks"]["figures"]["distortion"]
    assert fig["shift_rms_px"] < 0.1 and fig["p_value"] > 1e-6


def test_k1_variance_by_elimination_equals_the_dense_inverse():
    """The k1 entry of ``(J^T J)^-1`` by eliminating each view's pose block (linear memory) equals the dense
    inverse's on a random Jacobian of the check's structure (rows of a view touch its 6 columns and k1's)."""
    from scipy.sparse import csr_matrix

    from handeyecal.diagnose.intrinsics import _k1_variance

    rng = np.random.default_rng(3)
    n = 7
    view = np.repeat(np.arange(n), rng.integers(8, 20, size=n))
    rows = np.repeat(view, 2)
    J = np.zeros((rows.size, 6 * n + 1))
    for r, v in enumerate(rows):
        J[r, 6 * v:6 * v + 6] = rng.normal(size=6)
    J[:, -1] = rng.normal(size=rows.size)
    dense = float(np.linalg.inv(J.T @ J)[-1, -1])
    assert _k1_variance(csr_matrix(J), view, n) == pytest.approx(dense, rel=1e-9)
    assert _k1_variance(J, view, n) == pytest.approx(dense, rel=1e-9)
