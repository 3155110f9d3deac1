"""Intrinsics loaders: OpenCV FileStorage (YAML 1.0 / 1.2, XML), ROS camera_info, Kalibr, ViSP XML, JSON, inline;
the save/load round trip read back by OpenCV itself; ambiguities and bad values fail with the file named."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from handeyecal.camera import CameraModel
from handeyecal.errors import ConfigError, DataError
from handeyecal.io import load_intrinsics, save_intrinsics_yaml

DATASETS = Path(__file__).resolve().parents[1] / ".." / "shared" / "datasets"

K = np.array([[612.5, 0.0, 321.25], [0.0, 611.75, 243.5], [0.0, 0.0, 1.0]])
D5 = np.array([0.11, -0.25, 0.001, -0.002, 0.09])
D8 = np.array([0.11, -0.25, 0.001, -0.002, 0.09, 0.02, -0.01, 0.005])
D4_FISHEYE = np.array([0.05, -0.01, 0.002, -0.0005])


def _need(path: Path) -> Path:
    if not path.exists():
        pytest.skip(f"dataset not present: {path}")
    return path


def _write_opencv(path: Path, entries: dict) -> Path:
    """Write with OpenCV's own FileStorage (an independent writer)."""
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    for k, v in entries.items():
        fs.write(k, v)
    fs.release()
    return path


# ----------------------------------------------------------------------------------------------------------------
# real files
# ----------------------------------------------------------------------------------------------------------------
@pytest.mark.realdata
def test_pumpkin_opencv_yaml_1_0():
    ex = _need(DATASETS / "pumpkin-eih-chessboard" / "examples")
    cam = load_intrinsics(ex / "camera_parameters.yml")  # keys Intrinsic, Distortion (1x5), ImageSize
    np.testing.assert_allclose(
        cam.K, [[594.65421977080757, 0, 318.95083647593350], [0, 593.42384004754933, 241.16646927225455], [0, 0, 1]]
    )
    np.testing.assert_allclose(
        cam.dist,
        [
            0.087826090834368570,
            0.29436496536755258,
            1.8166280244650944e-04,
            -1.7104723188065712e-03,
            -1.6206291002291602,
        ],
    )
    assert (cam.width, cam.height, cam.model) == (640, 480, "pinhole")
    cam2 = load_intrinsics(ex / "eih" / "intrinsics.yml")  # Distortion stored 5x1
    assert cam2.dist.shape == (5,)
    np.testing.assert_allclose(cam2.K, cam.K, rtol=1e-8)


@pytest.mark.realdata
def test_visp_xml_without_distortion():
    d = _need(DATASETS / "visp-franka" / "apps" / "calibration" / "hand-eye" / "data-eye-in-hand")
    cam = load_intrinsics(d / "franka_camera.xml")
    np.testing.assert_allclose(
        cam.K, [[607.5931396484375, 0, 323.46282958984375], [0, 607.574951171875, 243.25529479980469], [0, 0, 1]]
    )
    np.testing.assert_array_equal(cam.dist, np.zeros(5))
    assert not np.signbit(cam.dist).any()  # ViSP writes "<kud>-0</kud>"
    assert (cam.width, cam.height) == (640, 480)


@pytest.mark.realdata
def test_franka_data_json_intrinsics():
    f = _need(DATASETS / "franka-charuco-kvasios" / "data" / "captured-data" / "pose_00" / "data.json")
    cam = load_intrinsics(f)
    np.testing.assert_allclose(cam.K[0, 0], 634.578369140625)
    np.testing.assert_allclose(cam.K[1, 2], 358.99456787109375)
    np.testing.assert_allclose(
        cam.dist,
        [-0.06063492223620415, 0.07267043739557266, -0.000246976938797161, 0.0005311704007908702, -0.02355414256453514],
    )
    assert (cam.width, cam.height) == (0, 0)  # data.json does not record the image size


# ----------------------------------------------------------------------------------------------------------------
# written files
# ----------------------------------------------------------------------------------------------------------------
def test_visp_kud_converts_exactly_to_opencv_k1(tmp_path):
    kud = -0.21
    f = tmp_path / "camera.xml"
    f.write_text(
        '<?xml version="1.0"?>\n<root>\n  <camera>\n    <name>Camera</name>\n    <image_width>640</image_width>\n'
        "    <image_height>480</image_height>\n    <model>\n      <type>perspectiveProjWithoutDistortion</type>\n"
        "      <px>600</px><py>601</py><u0>320</u0><v0>240</v0>\n    </model>\n    <model>\n"
        "      <type>perspectiveProjWithDistortion</type>\n      <px>605</px><py>606</py><u0>321</u0><v0>241</v0>\n"
        f"      <kud>{kud}</kud>\n      <kdu>0.22</kdu>\n    </model>\n  </camera>\n</root>\n"
    )
    cam = load_intrinsics(f)  # the model with distortion is taken when both are stored
    # ViSP (vpCameraParameters.h): x' = x (1 + kud r^2), u = u0 + px x'; compare on points over the image
    rng = np.random.default_rng(3)
    p = np.column_stack([rng.uniform(-0.4, 0.4, 50), rng.uniform(-0.3, 0.3, 50), np.ones(50)])
    x, y = p[:, 0], p[:, 1]
    r2 = x * x + y * y
    uv_visp = np.column_stack([321 + 605 * x * (1 + kud * r2), 241 + 606 * y * (1 + kud * r2)])
    np.testing.assert_allclose(cam.project(p), uv_visp, atol=1e-10)
    uv_cv, _ = cv2.projectPoints(p, np.zeros(3), np.zeros(3), cam.K, cam.dist)
    np.testing.assert_allclose(uv_cv.reshape(-1, 2), uv_visp, atol=1e-8)


def test_visp_kannala_brandt_is_refused(tmp_path):
    f = tmp_path / "kb.xml"
    f.write_text("<root><camera><model><type>ProjWithKannalaBrandtDistortion</type><px>1</px></model></camera></root>")
    with pytest.raises(ConfigError, match=r"kb\.xml: ViSP model 'ProjWithKannalaBrandtDistortion' is not supported"):
        load_intrinsics(f)


def test_opencv5_yaml_and_xml_with_K_D_keys(tmp_path):
    yml = _write_opencv(
        tmp_path / "cam.yml", {"K": K, "D": D8.reshape(1, -1), "image_width": 1280, "image_height": 720}
    )
    assert yml.read_text().startswith("%YAML")
    cam = load_intrinsics(yml)
    np.testing.assert_array_equal(cam.K, K)
    np.testing.assert_array_equal(cam.dist, D8)
    assert (cam.width, cam.height) == (1280, 720)
    xml = _write_opencv(
        tmp_path / "cam.xml",
        {"cameraMatrix": K, "distCoeffs": D5.reshape(-1, 1), "imageSize": np.array([[640, 480]], dtype=np.int32)},
    )
    cam = load_intrinsics(xml)
    np.testing.assert_array_equal(cam.dist, D5)
    assert (cam.width, cam.height) == (640, 480)


@pytest.mark.parametrize(
    ("model", "coeffs", "expect_model"),
    [("plumb_bob", D5, "pinhole"), ("rational_polynomial", D8, "pinhole"), ("equidistant", D4_FISHEYE, "fisheye")],
)
def test_ros_camera_info_yaml(tmp_path, model, coeffs, expect_model):
    f = tmp_path / "camera_info.yaml"
    f.write_text(
        "image_width: 640\nimage_height: 480\ncamera_name: narrow_stereo\ncamera_matrix:\n  rows: 3\n  cols: 3\n"
        f"  data: {K.ravel().tolist()}\ndistortion_model: {model}\ndistortion_coefficients:\n  rows: 1\n"
        f"  cols: {coeffs.size}\n  data: {coeffs.tolist()}\nrectification_matrix:\n  rows: 3\n  cols: 3\n"
        "  data: [1, 0, 0, 0, 1, 0, 0, 0, 1]\nprojection_matrix:\n  rows: 3\n  cols: 4\n"
        f"  data: {np.hstack([K, np.zeros((3, 1))]).ravel().tolist()}\n"
    )
    cam = load_intrinsics(f)
    assert cam.model == expect_model and (cam.width, cam.height) == (640, 480)
    np.testing.assert_array_equal(cam.dist, coeffs)
    np.testing.assert_array_equal(cam.K, K)


def test_kalibr_camchain(tmp_path):
    f = tmp_path / "camchain.yaml"
    f.write_text(
        "cam0:\n  camera_model: pinhole\n  intrinsics: [612.5, 611.75, 321.25, 243.5]\n"
        "  distortion_model: equidistant\n  distortion_coeffs: [0.05, -0.01, 0.002, -0.0005]\n"
        "  resolution: [752, 480]\n  rostopic: /cam0/image_raw\n"
    )
    cam = load_intrinsics(f)
    assert cam.model == "fisheye" and (cam.width, cam.height) == (752, 480)
    np.testing.assert_array_equal(cam.K, K)
    np.testing.assert_array_equal(cam.dist, D4_FISHEYE)
    f.write_text(f.read_text() + f.read_text().replace("cam0", "cam1"))
    with pytest.raises(ConfigError, match=r"camchain\.yaml: holds 2 cameras \(cam0, cam1\)"):
        load_intrinsics(f)


def test_inline_mapping_and_fx_fy_json(tmp_path):
    cam = load_intrinsics({"K": K.tolist(), "dist": D5.tolist(), "model": "pinhole", "width": 640, "height": 480})
    np.testing.assert_array_equal(cam.K, K)
    cam0 = load_intrinsics({"K": K.ravel().tolist(), "dist": []})
    assert cam0.dist.size == 0
    f = tmp_path / "rs.json"
    f.write_text(
        '{"fx": 612.5, "fy": 611.75, "cx": 321.25, "cy": 243.5, "coeffs": [0,0,0,0,0], "dist": [0.1, 0, 0, 0]}'
    )
    cam = load_intrinsics(f, model="pinhole")
    np.testing.assert_array_equal(cam.K, K)


@pytest.mark.parametrize(
    "camera",
    [
        CameraModel(K=K, dist=D5, width=640, height=480),
        CameraModel(K=K, dist=D8, width=640, height=480),
        CameraModel(K=K, dist=D5[:4], width=640, height=480),
        CameraModel(K=K, dist=np.zeros(0), width=640, height=480),
        CameraModel(K=K, dist=D4_FISHEYE, width=752, height=480, model="fisheye"),
    ],
)
def test_save_round_trip_read_by_opencv_and_by_us(tmp_path, camera):
    path = save_intrinsics_yaml(camera, tmp_path / "intrinsics.yaml")
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    np.testing.assert_array_equal(fs.getNode("camera_matrix").mat(), K)
    d_cv = fs.getNode("distortion_coefficients").mat().ravel()
    assert int(fs.getNode("image_width").real()) == camera.width
    fs.release()
    back = load_intrinsics(path)
    assert back.model == camera.model and (back.width, back.height) == (camera.width, camera.height)
    np.testing.assert_array_equal(back.K, camera.K)
    np.testing.assert_array_equal(back.dist, d_cv)
    # 0 or 4 pinhole coefficients are padded to 5 with zeros: the same model, the same projection
    np.testing.assert_array_equal(back.dist[: camera.dist.size], camera.dist)
    assert not np.any(back.dist[camera.dist.size :])
    p = np.array([[0.1, -0.2, 1.0], [-0.3, 0.25, 1.5]])
    np.testing.assert_allclose(back.project(p), camera.project(p), atol=1e-12)


# ----------------------------------------------------------------------------------------------------------------
# ambiguity and bad input
# ----------------------------------------------------------------------------------------------------------------
def test_four_coefficients_need_a_model(tmp_path):
    f = _write_opencv(tmp_path / "c.yaml", {"camera_matrix": K, "distortion_coefficients": D4_FISHEYE})
    with pytest.raises(
        ConfigError,
        match=r"c\.yaml: 4 distortion coefficients are pinhole \(k1 k2 p1 p2\) or "
        r"fisheye \(k1 k2 k3 k4\).*set camera\.model",
    ):
        load_intrinsics(f)
    assert load_intrinsics(f, model="fisheye").model == "fisheye"
    assert load_intrinsics(f, model="pinhole").model == "pinhole"


def test_conflicts_and_missing_keys(tmp_path):
    f = tmp_path / "c.yaml"
    f.write_text(f"K: {K.tolist()}\ncamera_matrix: {(K * 2).tolist()}\nD: []\n")
    with pytest.raises(
        ConfigError,
        match=r"c\.yaml: both 'camera_matrix' and 'K' give the camera matrix, with "
        r"different values",
    ):
        load_intrinsics(f)
    f.write_text(f"K: {K.tolist()}\n")
    with pytest.raises(ConfigError, match=r"c\.yaml: no distortion coefficients; .*dist: \[\]"):
        load_intrinsics(f)
    f.write_text(f"K: {K.tolist()}\nD: {D4_FISHEYE.tolist()}\ndistortion_model: equidistant\n")
    with pytest.raises(ConfigError, match=r"the file describes a fisheye camera but camera\.model is pinhole"):
        load_intrinsics(f, model="pinhole")
    f.write_text("focal: 600\n")
    with pytest.raises(
        ConfigError, match=r"c\.yaml: no camera matrix; expected one of camera_matrix, K, .*keys: focal"
    ):
        load_intrinsics(f)
    with pytest.raises(ConfigError, match=r"camera\.intrinsics: .*nope\.yaml does not exist"):
        load_intrinsics(tmp_path / "nope.yaml")


def test_invalid_values_are_data_errors_naming_the_file(tmp_path):
    bad = K.copy()
    bad[1, 0] = 5.0
    f = _write_opencv(tmp_path / "bad.yml", {"camera_matrix": bad, "distortion_coefficients": D5})
    with pytest.raises(DataError, match=r"bad\.yml: camera matrix K: expected \[\[fx, s, cx\], \[0, fy, cy\]"):
        load_intrinsics(f)
    g = _write_opencv(tmp_path / "d3.yml", {"camera_matrix": K, "distortion_coefficients": D5[:3]})
    with pytest.raises(
        DataError,
        match=r"d3\.yml: distortion \(pinhole\): expected 0 or 4 or 5 or 8 coefficients, "
        r"got 3",
    ):
        load_intrinsics(g)
    h = _write_opencv(tmp_path / "d14.yml", {"camera_matrix": K, "distortion_coefficients": np.r_[D8, 0.01, 0, 0, 0]})
    with pytest.raises(ConfigError, match=r"d14\.yml: 12 distortion coefficients with non-zero thin-prism"):
        load_intrinsics(h)


@pytest.mark.parametrize(
    ("dist", "model"),
    [([-0.1, 0.02, 0.001, -0.002, 0.003], "pinhole"), ([-0.1, 0.02, 0.001, -0.002], "pinhole"),
     ([-0.1, 0.02, 0.001, -0.002, 0.003, 0.1, 0.2, 0.3], "pinhole"), ([0.1, -0.02, 0.003, -0.001], "fisheye")],
)
def test_ros_camera_info_written_is_read_back_exactly(dist, model, tmp_path):
    import yaml

    from handeyecal.io.intrinsics import camera_info_yaml_text

    cam = CameraModel(K=[[500.123456789, 0, 320.5], [0, 501.25, 240.75], [0, 0, 1]], dist=dist, width=640, height=480,
                      model=model)
    text = camera_info_yaml_text(cam, "wrist_camera", "written by a test")
    doc = yaml.safe_load(text)  # the plain YAML that camera_calibration_parsers reads
    assert doc["camera_name"] == "wrist_camera"
    assert doc["distortion_model"] == {"fisheye": "equidistant"}.get(model, "plumb_bob" if len(dist) < 8
                                                                     else "rational_polynomial")
    assert doc["projection_matrix"]["data"][:3] == [500.123456789, 0.0, 320.5]
    p = tmp_path / "camera_info.yaml"
    p.write_text(text)
    back = load_intrinsics(p)
    assert back.model == model and (back.width, back.height) == (640, 480)
    np.testing.assert_array_equal(back.K, cam.K)
    np.testing.assert_array_equal(back.dist[: len(dist)], cam.dist)
    assert not np.any(back.dist[len(dist):])
