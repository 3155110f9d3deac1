"""The full pipeline (config -> detection -> PnP -> calibration -> result.json) on every public dataset.

Skipped cleanly when ``../shared/datasets`` is absent. References are the datasets' published results
(``SOURCE.md`` of each); where our agreement is looser than 0.5 deg / 3 mm the test says why.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from handeyecal.cli import main
from handeyecal.se3 import rotation_distance, translation_distance
from realdata import DATASETS, dataset_config

pytestmark = pytest.mark.realdata


def _calibrate(name, tmp_path, _top=None, **target_overrides):
    cfg = dataset_config(name, tmp_path, top=_top, **target_overrides)
    out = tmp_path / "out"
    code = main(["calibrate", str(cfg), "--out", str(out), "--quiet", "--workers", "1", "--no-report"])
    data = json.loads((out / "result.json").read_text())
    # exit 3 exactly when the verdict is "do not use"; the result is written either way
    assert code == (3 if data["verdict"]["level"] == "do_not_use" else 0)
    return data, out


@pytest.fixture(scope="module")
def default_run(tmp_path_factory):
    """The default calibration of a dataset, run once per module: ``name -> (result.json, output folder)``."""
    runs: dict = {}

    def get(name):
        if name not in runs:
            runs[name] = _calibrate(name, tmp_path_factory.mktemp(name))
        return runs[name]

    return get


@pytest.mark.parametrize("name", sorted(DATASETS))
def test_every_usable_image_is_detected_and_result_is_complete(name, default_run):
    data, out = default_run(name)
    n_images = DATASETS[name][3]
    assert data["n_views"] == n_images
    # every image of these datasets shows the whole target, sharp: a person calls all of them usable, so every
    # one is detected and posed; the refinement may still exclude a view whose robot pose disagrees with its image,
    # and then it says so with the evidence
    for v in data["views"]:
        assert v["n_points"] > 0 and v["reprojection_rms_px"] is not None, (v["image"], v["reason"])
        assert v["reprojection_rms_px"] < 1.5, (v["image"], v["reprojection_rms_px"])
        assert v["used"] or v["reason"].startswith("excluded by the refinement: robot pose disagrees"), v
    X = np.array(data["hand_eye"]["matrix"])
    assert np.allclose(X[:3, :3].T @ X[:3, :3], np.eye(3), atol=1e-9)
    for f in ("hand_eye.urdf", "hand_eye.launch.py", "hand_eye_static_tf.sh", "hand_eye.yaml", "hand_eye_matrix.txt"):
        assert (out / f).is_file()
    prov = data["provenance"]
    assert prov["version"] and prov["command"].startswith("handeyecal calibrate") and len(prov["inputs_sha256"]) == 64


def _distance_to_reference(name, data):
    X = np.array(data["hand_eye"]["matrix"])
    ref = DATASETS[name][2]
    return float(np.rad2deg(rotation_distance(X, ref))), float(translation_distance(X, ref) * 1e3)


@pytest.mark.parametrize("name", ["visp_eye_in_hand", "visp_2023_eye_in_hand", "franka_charuco"])
def test_closed_forms_agree_with_published_reference(name, tmp_path):
    """The published references are closed forms (ViSP's, OpenCV's Daniilidis) on the same data."""
    cfg_method = {"method": "closed_form"}
    data, _ = _calibrate(name, tmp_path, _top=cfg_method)
    rot, trans = _distance_to_reference(name, data)
    assert rot < 0.5 and trans < 3.0, f"{name}: {rot:.3f} deg, {trans:.2f} mm from the published reference"


@pytest.mark.parametrize(
    ("name", "max_deg", "max_mm"),
    [
        # ViSP 2025's reference was computed with the configured 23.6 mm squares, which the motions say are ~26.8 mm
        # (test below): compared with it at its own square size (refine.target_scale: fixed). With the size
        # estimated, the default moves X by ~45 mm along the optical axis (depth x 13 %) and predicts held-out
        # views twice as well. The Franka reference takes the recorded poses as they are: compared without the joint
        # offsets that the default estimates from the recorded joint angles (test below).
        ("visp_eye_in_hand", 0.5, 3.0),
        ("franka_charuco", 0.5, 3.0),
        # ViSP 2023: the maximum-likelihood result sits 0.48 deg / 4.3 mm from ViSP's, whatever view is left out
        # (0.46-0.67 deg, 4.0-5.1 mm); ViSP's own residuals are 0.60 deg / 1.15 mm and its intrinsics ignore
        # distortion (corner RMS at the optimum 0.45 px, against 0.1-0.25 px on the other sets), so the reference
        # itself is uncertain at that level. Closed forms agree with it to 0.5 deg / 3 mm (test above).
        ("visp_2023_eye_in_hand", 0.6, 5.0),
    ],
)
def test_maximum_likelihood_result_agrees_with_published_reference(name, max_deg, max_mm, tmp_path):
    # under the references' own assumptions: the configured square size, the recorded poses without joint offsets
    refine = {"target_scale": "fixed", **({"joint_offsets": False} if "joints" in DATASETS[name][1] else {})}
    data, _ = _calibrate(name, tmp_path, _top={"refine": refine})
    assert data["method"] == "ml_reprojection"
    rot, trans = _distance_to_reference(name, data)
    assert rot < max_deg and trans < max_mm, f"{name}: {rot:.3f} deg, {trans:.2f} mm from the published reference"


@pytest.mark.parametrize(
    ("name", "configured_m", "printed_m"),
    [
        # leo038: SOURCE.md could not check the 35 mm of the third-party scripts; the motions say ~19.5 mm
        ("leo038", 0.035, 0.0195),
        # ViSP 2025: chessboard-data.txt says 23.6 mm; the motions say ~26.5 mm (the 2023 set's board is 26.2 mm)
        ("visp_eye_in_hand", 0.0236, 0.0262),
    ],
)
def test_scale_check_catches_the_wrong_square_size_of_public_datasets(name, configured_m, printed_m, tmp_path):
    data, _ = _calibrate(name, tmp_path, _top={"refine": {"target_scale": "fixed"}})
    scale = [f for f in data["checks"]["findings"] if f["code"] == "scale_mismatch"]
    assert scale, data["checks"]["findings"]
    assert scale[0]["severity"] == "error"
    assert scale[0]["value"] == pytest.approx(configured_m / printed_m, rel=0.1)
    loo_given = data["validation"]["loo"]["summary"]["median_center_mm"]
    # with the square size the motions point to, the held-out views are predicted several times better
    fixed, _ = _calibrate(name, tmp_path / "fixed", square=printed_m)
    assert not [f for f in fixed["checks"]["findings"] if f["code"] == "scale_mismatch"]
    assert fixed["validation"]["loo"]["summary"]["median_center_mm"] < loo_given / 2
    # by default (refine.target_scale: auto) the refinement measures the size itself, says so, and predicts as well
    auto, _ = _calibrate(name, tmp_path / "auto")
    target = auto["refinement"]["target"]
    assert target["estimated"] and target["measured_size_mm"] == pytest.approx(printed_m * 1e3, rel=0.03)
    assert target["measured_size_sigma_mm"] < 0.01 * target["measured_size_mm"]
    finding = next(f for f in auto["checks"]["findings"] if f["code"] == "scale_mismatch")
    assert finding["severity"] == "warning" and "the result uses the measured size" in finding["message"]
    assert auto["validation"]["loo"]["summary"]["median_center_mm"] < loo_given / 2


#: ViSP's own calibration of the D435 colour camera (its eye-to-hand tutorial, SOURCE.md) has k1 = kud = 0.0566
VISP_K1 = 0.0566


@pytest.mark.parametrize(
    ("name", "flagged"),
    [
        # factory intrinsics without distortion (SOURCE.md): the corners show ViSP's own k1
        ("visp_eye_in_hand", True),
        ("visp_2023_eye_in_hand", True),
        ("visp_eye_to_hand", False),  # 8 views x 4 tag corners: too few for the test (p ~ 1e-3), k1 still near
        # intrinsics calibrated with their distortion: nothing to report
        ("pumpkin", False),
        ("franka_charuco", False),
    ],
)
def test_distortion_check_finds_the_missing_lens_distortion_of_factory_intrinsics(name, flagged, default_run):
    data, _ = default_run(name)
    fig = data["checks"]["figures"]["distortion"]
    found = [f for f in data["checks"]["findings"] if f["code"] == "distortion_mismatch"]
    assert bool(found) == flagged, (fig, found)
    if name.startswith("visp"):
        assert fig["k1_given"] == 0.0
        assert abs(fig["k1_fitted"] - VISP_K1) < max(4 * fig["k1_sigma"], 0.01), fig
    else:
        assert fig["shift_rms_px"] < 0.1 and fig["p_value"] > 1e-3, fig


def test_distortion_check_is_skipped_for_intrinsics_calibrated_from_the_images(default_run):
    data, _ = default_run("leo038")
    # calibrated from the images, then refined with the hand-eye transform (the default for such intrinsics)
    assert data["intrinsics"]["source"] == "refined (start: calibrated)"
    assert any("refine.intrinsics: false" in n for n in data["notes"])
    assert "distortion" not in data["checks"]["figures"]


def test_joint_offsets_of_the_franka_arm_explain_its_pose_errors(tmp_path):
    """The Franka set records joint angles with every pose: the refinement estimates the arm's joint offsets, and the
    held-out views are predicted far better than from the recorded poses as they are."""
    data, _ = _calibrate("franka_charuco", tmp_path)
    kin = data["refinement"]["kinematics"]
    assert kin["model"] == "panda" and kin["joints_estimated"] == [2, 3, 4, 5, 6]
    sig = np.array([s for s in kin["joint_offsets_sigma_deg"] if s is not None])
    off = np.array(kin["joint_offsets_deg"])[1:6]
    assert np.all(sig < 0.3)
    assert np.max(np.abs(off) / sig) > 4.0  # offsets the data determine, not noise
    # the used flange poses are the recorded ones moved by the offsets, and the report draws with them
    v = data["views"][0]
    moved = np.array(v["T_base_ee_model"])[:3, 3] - np.array(v["T_base_ee"])[:3, 3]
    assert 0.1e-3 < np.linalg.norm(moved) < 20e-3
    plain, _ = _calibrate("franka_charuco", tmp_path / "plain", _top={"refine": {"joint_offsets": False}})
    assert "kinematics" not in plain["refinement"]
    loo, loo_plain = (d["validation"]["loo"]["summary"] for d in (data, plain))
    assert loo["median_reprojection_rms_px"] < 0.6 * loo_plain["median_reprojection_rms_px"]
    assert loo["median_center_mm"] < 0.6 * loo_plain["median_center_mm"]
