"""Pose files: every format and preset against ground truth built from independent formulas, real dataset files,
and error messages that name the file, line, what was expected and what was found."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from handeyecal.errors import ConfigError, DataError
from handeyecal.io import load_poses, natural_sort_key
from handeyecal.io.poses import PoseSpec

DATASETS = Path(__file__).resolve().parents[1] / ".." / "shared" / "datasets"


# ----------------------------------------------------------------------------------------------------------------
# independent formulas (no scipy, no code under test)
# ----------------------------------------------------------------------------------------------------------------
def Rx(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def Ry(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def Rz(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def quat_wxyz_to_R(q) -> np.ndarray:
    w, x, y, z = np.asarray(q, float) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def R_to_quat_wxyz(R) -> np.ndarray:
    """Shepperd-free version valid for the test rotations (trace > -1 checked)."""
    tr = np.trace(R)
    assert tr > -0.9
    w = 0.5 * np.sqrt(1 + tr)
    return np.array([w, (R[2, 1] - R[1, 2]) / (4 * w), (R[0, 2] - R[2, 0]) / (4 * w), (R[1, 0] - R[0, 1]) / (4 * w)])


def rodrigues(v) -> np.ndarray:
    v = np.asarray(v, float)
    th = np.linalg.norm(v)
    if th < 1e-15:
        return np.eye(3)
    k = v / th
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(th) * K + (1 - np.cos(th)) * K @ K


def R_to_rotvec(R) -> np.ndarray:
    th = np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1))
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]]) / (2 * np.sin(th))
    return w * th


def make_T(R, t) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    return T


# ground truth: 5 poses with rotations well away from 0 and pi (so the rotvec formula above is exact)
ANGLES = np.array(
    [[0.3, -0.4, 1.2], [-1.1, 0.2, -0.7], [0.05, 0.9, 2.5], [2.0, -0.3, 0.4], [-0.6, -1.2, -2.2]]
)  # (a, b, c) in rad
TRANS_M = np.array([[0.41, -0.02, 0.17], [0.35, 0.22, 0.40], [-0.50, 0.10, 0.65], [0.12, -0.61, 0.33], [0.7, 0.0, 0.2]])


def truth_xyz_extrinsic() -> np.ndarray:
    """R = Rz(c) Ry(b) Rx(a): scipy 'xyz' extrinsic, URDF rpy, FANUC WPR (W=a, P=b, R=c)."""
    return np.stack([make_T(Rz(c) @ Ry(b) @ Rx(a), t) for (a, b, c), t in zip(ANGLES, TRANS_M, strict=True)])


def truth_ZYX_intrinsic() -> np.ndarray:
    """R = Rz(a) Ry(b) Rx(c): scipy 'ZYX' intrinsic, KUKA ABC (A=a, B=b, C=c)."""
    return np.stack([make_T(Rz(a) @ Ry(b) @ Rx(c), t) for (a, b, c), t in zip(ANGLES, TRANS_M, strict=True)])


def write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


def row(values) -> str:
    return " ".join(repr(float(v)) for v in values)


# ----------------------------------------------------------------------------------------------------------------
# matrix
# ----------------------------------------------------------------------------------------------------------------
def test_matrix_16_per_line_whitespace_and_csv(tmp_path):
    T = truth_xyz_extrinsic()
    txt = write(tmp_path / "poses.txt", "# T_base_ee row-major\n" + "\n".join(row(M.ravel()) for M in T) + "\n")
    csv = write(tmp_path / "poses.csv", "\n".join(",".join(repr(float(v)) for v in M.ravel()) for M in T) + "\n")
    for f in (txt, csv):
        table = load_poses({"file": str(f), "format": "matrix"})
        np.testing.assert_allclose(table.T, T, atol=1e-14)
        assert table.sources[0] == f"{f.name}:{2 if f is txt else 1}"
        assert len(table) == 5


def test_matrix_3x4_rows_and_4_row_blocks(tmp_path):
    T = truth_xyz_extrinsic()
    f12 = write(tmp_path / "kitti.txt", "\n".join(row(M[:3].ravel()) for M in T))
    np.testing.assert_allclose(load_poses({"file": str(f12), "format": "matrix"}).T, T, atol=1e-14)
    blocks = write(tmp_path / "blocks.txt", "\n\n".join("\n".join(row(r) for r in M) for M in T))
    table = load_poses({"file": str(blocks), "format": "matrix"})
    np.testing.assert_allclose(table.T, T, atol=1e-14)
    assert table.sources[1] == "blocks.txt:6"


def test_matrix_one_per_file_every_layout(tmp_path):
    T = truth_xyz_extrinsic()
    d = tmp_path / "poses"
    d.mkdir()
    write(d / "pose1.txt", "\n".join(row(r) for r in T[0]))  # 4 lines of 4
    write(d / "pose2.txt", row(T[1].ravel()))  # 16 numbers on one line
    write(d / "pose3.json", json.dumps({"T_base_ee": T[2].tolist()}))  # nested under a key
    write(
        d / "pose4.yaml",
        "%YAML:1.0\n---\nT: !!opencv-matrix\n   rows: 4\n   cols: 4\n   dt: d\n   data: [ "
        + ", ".join(repr(float(v)) for v in T[3].ravel())
        + " ]\n",
    )
    write(d / "pose10.json", json.dumps({"T": T[4].ravel().tolist()}))  # 16 numbers flat, sorts after pose4
    txt = load_poses({"files": str(d / "pose*.txt"), "format": "matrix"})
    np.testing.assert_allclose(txt.T, T[:2], atol=1e-14)
    assert txt.names == ("pose1", "pose2")
    js = load_poses({"files": [str(d / "pose3.json")], "format": "matrix", "json_key": "T_base_ee"})
    np.testing.assert_allclose(js.T[0], T[2], atol=1e-14)
    mixed = load_poses({"files": [str(d / "pose4.yaml"), str(d / "pose10.json")], "format": "matrix", "json_key": "T"})
    np.testing.assert_allclose(mixed.T, T[3:], atol=1e-14)


def test_matrix_column_major_and_list_files(tmp_path):
    T = truth_xyz_extrinsic()
    colmajor = write(tmp_path / "franka.json", json.dumps([M.T.ravel().tolist() for M in T]))
    table = load_poses({"file": str(colmajor), "format": "matrix", "matrix_order": "column_major"})
    np.testing.assert_allclose(table.T, T, atol=1e-14)
    with pytest.raises(DataError, match=r"franka\.json \[0\]: bottom row .*column-major.*matrix_order: column_major"):
        load_poses({"file": str(colmajor), "format": "matrix"})
    nested = write(tmp_path / "poses.yaml", "poses:\n" + "".join(f"  - {M.tolist()}\n" for M in T))
    np.testing.assert_allclose(load_poses({"file": str(nested), "format": "matrix"}).T, T, atol=1e-14)


# ----------------------------------------------------------------------------------------------------------------
# xyz_quat
# ----------------------------------------------------------------------------------------------------------------
def test_xyz_quat_both_orders_mm_and_sign(tmp_path):
    T = truth_xyz_extrinsic()
    q = np.stack([R_to_quat_wxyz(M[:3, :3]) for M in T])
    q[1] *= -1  # q and -q are the same rotation
    t_mm = T[:, :3, 3] * 1000
    wxyz = write(tmp_path / "wxyz.txt", "\n".join(row([*t, *qq]) for t, qq in zip(t_mm, q, strict=True)))
    xyzw = write(
        tmp_path / "xyzw.csv",
        "\n".join(",".join(row([*t, *qq[[1, 2, 3, 0]]]).split()) for t, qq in zip(t_mm, q, strict=True)),
    )
    for f, order in ((wxyz, "wxyz"), (xyzw, "xyzw")):
        table = load_poses({"file": str(f), "format": "xyz_quat", "quaternion_order": order, "length_unit": "mm"})
        np.testing.assert_allclose(table.T, T, atol=1e-12)


def test_xyz_quat_header_names_the_order(tmp_path):
    T = truth_xyz_extrinsic()
    lines = ["name,x,y,z,qx,qy,qz,qw,stamp"]
    for i, M in enumerate(T):
        w, x, y, z = R_to_quat_wxyz(M[:3, :3])
        lines.append(",".join([f"img{i}.png", *row([*M[:3, 3], x, y, z, w]).split(), "123.4"]))
    f = write(tmp_path / "poses.csv", "\n".join(lines))
    table = load_poses({"file": str(f), "format": "xyz_quat"})  # no quaternion_order needed: the header says
    np.testing.assert_allclose(table.T, T, atol=1e-12)
    assert table.names[2] == "img2.png" and table.sources[2] == "poses.csv:4"


def test_quaternion_renormalised_within_tolerance_rejected_beyond(tmp_path):
    q = np.array([0.9, 0.1, -0.3, 0.2])
    q = q / np.linalg.norm(q)
    ok = write(tmp_path / "ok.txt", row([0.1, 0.2, 0.3, *(q * 1.0008)]))
    T = load_poses({"file": str(ok), "format": "xyz_quat", "quaternion_order": "wxyz"}).T[0]
    np.testing.assert_allclose(T[:3, :3], quat_wxyz_to_R(q), atol=1e-12)
    bad = write(tmp_path / "bad.txt", row([0.1, 0.2, 0.3, *q]) + "\n" + row([0.1, 0.2, 0.3, *(q * 0.95)]))
    with pytest.raises(DataError, match=r"bad\.txt line 2: quaternion .* has norm 0\.95\b.*unit quaternion"):
        load_poses({"file": str(bad), "format": "xyz_quat", "quaternion_order": "wxyz"})


def test_seven_numbers_without_quaternion_order_is_a_config_error(tmp_path):
    f = write(tmp_path / "poses.txt", row([0.1, 0.2, 0.3, 1, 0, 0, 0]))
    with pytest.raises(ConfigError, match=r"poses\.txt line 1: .*quaternion_order.*wxyz.*xyzw.*does not guess"):
        load_poses({"file": str(f), "format": "xyz_quat"})


# ----------------------------------------------------------------------------------------------------------------
# xyz_rotvec, xyz_euler, pose_vector_yaml
# ----------------------------------------------------------------------------------------------------------------
def test_xyz_rotvec_and_ur_preset(tmp_path):
    T = truth_xyz_extrinsic()
    rv = np.stack([R_to_rotvec(M[:3, :3]) for M in T])
    np.testing.assert_allclose([rodrigues(v) for v in rv], T[:, :3, :3], atol=1e-12)  # the formula pair is exact
    plain = write(tmp_path / "rotvec.txt", "\n".join(row([*M[:3, 3], *v]) for M, v in zip(T, rv, strict=True)))
    np.testing.assert_allclose(load_poses({"file": str(plain), "format": "xyz_rotvec"}).T, T, atol=1e-12)
    # URScript pose literals, as get_actual_tcp_pose() prints them
    ur = write(
        tmp_path / "ur.txt",
        "\n".join("p[" + ", ".join(row([*M[:3, 3], *v]).split()) + "]" for M, v in zip(T, rv, strict=True)),
    )
    np.testing.assert_allclose(load_poses({"file": str(ur), "preset": "ur"}).T, T, atol=1e-12)
    # values copied from the pendant are in mm: the preset's unit can be overridden
    ur_mm = write(tmp_path / "ur_mm.txt", "\n".join(row([*(M[:3, 3] * 1e3), *v]) for M, v in zip(T, rv, strict=True)))
    np.testing.assert_allclose(load_poses({"file": str(ur_mm), "preset": "ur", "length_unit": "mm"}).T, T, atol=1e-12)


@pytest.mark.parametrize(
    ("euler", "compose"),
    [
        ("xyz", lambda a, b, c: Rz(c) @ Ry(b) @ Rx(a)),
        ("ZYX", lambda a, b, c: Rz(a) @ Ry(b) @ Rx(c)),
        ("zyx", lambda a, b, c: Rx(c) @ Ry(b) @ Rz(a)),
        ("XYZ", lambda a, b, c: Rx(a) @ Ry(b) @ Rz(c)),
        ("ZYZ", lambda a, b, c: Rz(a) @ Ry(b) @ Rz(c)),
        ("zxz", lambda a, b, c: Rz(c) @ Rx(b) @ Rz(a)),
    ],
)
def test_xyz_euler_conventions_deg_mm(tmp_path, euler, compose):
    T = np.stack([make_T(compose(*ang), t) for ang, t in zip(ANGLES, TRANS_M, strict=True)])
    f = write(
        tmp_path / "euler.txt",
        "\n".join(row([*(t * 1e3), *np.rad2deg(a)]) for a, t in zip(ANGLES, TRANS_M, strict=True)),
    )
    table = load_poses(
        {"file": str(f), "format": "xyz_euler", "euler": euler, "length_unit": "mm", "angle_unit": "deg"}
    )
    np.testing.assert_allclose(table.T, T, atol=1e-12)


def test_euler_header_matched_by_axis(tmp_path):
    T = truth_ZYX_intrinsic()  # R = Rz(a) Ry(b) Rx(c): yaw a, pitch b, roll c
    lines = ["roll pitch yaw x y z"] + [row([c, b, a, *t]) for (a, b, c), t in zip(ANGLES, TRANS_M, strict=True)]
    f = write(tmp_path / "rpy.txt", "\n".join(lines))
    np.testing.assert_allclose(load_poses({"file": str(f), "format": "xyz_euler", "euler": "ZYX"}).T, T, atol=1e-12)


def test_kuka_and_fanuc_presets(tmp_path):
    kuka = write(
        tmp_path / "kuka.csv",
        "X;Y;Z;A;B;C\n"
        + "\n".join(";".join(row([*(t * 1e3), *np.rad2deg(a)]).split()) for a, t in zip(ANGLES, TRANS_M, strict=True)),
    )
    np.testing.assert_allclose(load_poses({"file": str(kuka), "preset": "kuka"}).T, truth_ZYX_intrinsic(), atol=1e-12)
    # the same numbers as FANUC W, P, R mean R = Rz(R) Ry(P) Rx(W): a different rotation
    fanuc = write(
        tmp_path / "fanuc.txt",
        "\n".join(row([*(t * 1e3), *np.rad2deg(a)]) for a, t in zip(ANGLES, TRANS_M, strict=True)),
    )
    np.testing.assert_allclose(load_poses({"file": str(fanuc), "preset": "fanuc"}).T, truth_xyz_extrinsic(), atol=1e-12)


def test_abb_preset_q1_is_the_scalar(tmp_path):
    T = truth_xyz_extrinsic()
    lines = ["x, y, z, q1, q2, q3, q4"] + [
        ", ".join(row([*(M[:3, 3] * 1e3), *R_to_quat_wxyz(M[:3, :3])]).split()) for M in T
    ]
    f = write(tmp_path / "abb.csv", "\n".join(lines))
    np.testing.assert_allclose(load_poses({"file": str(f), "preset": "abb"}).T, T, atol=1e-12)


def test_ros_pose_mappings_in_json(tmp_path):
    T = truth_xyz_extrinsic()
    poses = []
    for M in T:
        w, x, y, z = R_to_quat_wxyz(M[:3, :3])
        poses.append(
            {
                "position": dict(zip("xyz", M[:3, 3].tolist(), strict=True)),
                "orientation": {"x": float(x), "y": float(y), "z": float(z), "w": float(w)},
            }
        )
    f = write(tmp_path / "poses.json", json.dumps(poses))
    np.testing.assert_allclose(load_poses({"file": str(f), "format": "xyz_quat"}).T, T, atol=1e-12)


def test_pose_vector_yaml_written_like_visp(tmp_path):
    T = truth_xyz_extrinsic()
    for i, M in enumerate(T, start=1):
        v = [*M[:3, 3], *R_to_rotvec(M[:3, :3])]
        write(
            tmp_path / f"pose_fPe_{i}.yaml", "rows: 6\ncols: 1\ndata: \n" + "".join(f"  - [{float(x)!r}]\n" for x in v)
        )
    table = load_poses({"files": str(tmp_path / "pose_fPe_*.yaml"), "format": "pose_vector_yaml"})
    np.testing.assert_allclose(table.T, T, atol=1e-12)


def test_natural_sort_key():
    names = ["img10.png", "img2.png", "img1.png", "IMG3.png", "img02.png"]
    assert sorted(names, key=natural_sort_key) == ["img1.png", "img02.png", "img2.png", "IMG3.png", "img10.png"]


# ----------------------------------------------------------------------------------------------------------------
# real dataset files
# ----------------------------------------------------------------------------------------------------------------
def _need(path: Path) -> Path:
    if not path.exists():
        pytest.skip(f"dataset not present: {path}")
    return path


@pytest.mark.realdata
def test_pumpkin_rotvec_yaml_and_euler_txt_agree():
    ex = _need(DATASETS / "pumpkin-eih-chessboard" / "examples")
    a = load_poses({"file": str(ex / "robot_poses.yaml"), "format": "xyz_rotvec"})  # declares distance_unit: mm
    b = load_poses(
        {"file": str(ex / "eih" / "location.txt"), "format": "xyz_euler", "euler": "xyz", "length_unit": "mm"}
    )
    assert len(a) == len(b) == 16
    assert a.names[:2] == ("pose1", "pose2") and a.names[-1] == "pose16"
    assert a.sources[0] == "robot_poses.yaml:7" and b.sources[3] == "location.txt:4"
    np.testing.assert_allclose(a.T, b.T, atol=1e-4)
    # independent check of the first pose: [722.42, 38.2, 372.31] mm and a UR rotation vector
    rv = [1.8734140694141388e-01, 3.0741212368011475e00, -1.7650311812758446e-02]
    np.testing.assert_allclose(a.T[0], make_T(rodrigues(rv), [0.72242, 0.0382, 0.37231]), atol=1e-12)
    # location.txt line 1: 722.42,38.20,372.31,-3.1339,0.0623,3.0201 with R = Rz(rz) Ry(ry) Rx(rx)
    np.testing.assert_allclose(
        b.T[0], make_T(Rz(3.0201) @ Ry(0.0623) @ Rx(-3.1339), [0.72242, 0.0382, 0.37231]), atol=1e-12
    )
    with pytest.raises(
        ConfigError,
        match=r"robot_poses\.yaml: the file declares its lengths in mm but "
        r"poses\.length_unit is m",
    ):
        load_poses(PoseSpec(paths=(ex / "robot_poses.yaml",), format="xyz_rotvec", length_unit="m"))
    with pytest.raises(ConfigError, match=r"declares rot_type 'rotation vector' but .*format is xyz_euler"):
        load_poses({"file": str(ex / "robot_poses.yaml"), "format": "xyz_euler", "euler": "xyz"})


@pytest.mark.realdata
def test_visp_pose_vector_files_in_natural_order():
    d = _need(DATASETS / "visp-franka" / "apps" / "calibration" / "hand-eye" / "data-eye-in-hand")
    table = load_poses({"files": str(d / "franka_pose_rPe_*.yaml"), "format": "pose_vector_yaml"})
    assert table.names == tuple(f"franka_pose_rPe_{i}" for i in range(1, 9))
    # franka_pose_rPe_1.yaml: data [0.335091, -0.0321497, 0.30857, -3.01226, 0.0236777, -0.451343]
    expected = make_T(rodrigues([-3.01226, 0.0236777, -0.451343]), [0.335091, -0.0321497, 0.30857])
    np.testing.assert_allclose(table.T[0], expected, atol=1e-12)


@pytest.mark.realdata
def test_franka_data_json_row_major_matches_reference_calibration():
    d = _need(DATASETS / "franka-charuco-kvasios" / "data")
    files = str(d / "captured-data" / "pose_*" / "data.json")
    robot = load_poses({"files": files, "format": "matrix", "json_key": "O_T_EE"})
    target = load_poses(
        {"files": files, "format": "xyz_rotvec", "json_key": ["T_cam_target_tvec", "T_cam_target_rvec"]}
    )
    assert len(robot) == len(target) == 12
    assert robot.names[0] == "pose_00/data" and robot.sources[11].startswith("pose_11/data.json")
    raw = json.loads((d / "captured-data" / "pose_00" / "data.json").read_text())
    M = np.reshape(raw["O_T_EE"], (4, 4))
    # libfranka's matrix is orthonormal only to ~2e-5; the loader projects it onto SO(3), moving entries that much
    err = np.abs(M[:3, :3].T @ M[:3, :3] - np.eye(3)).max()
    assert 1e-6 < err < 1e-4
    np.testing.assert_allclose(robot.T[0], M, atol=err)
    np.testing.assert_allclose(robot.T[0, :3, :3].T @ robot.T[0, :3, :3], np.eye(3), atol=1e-15)
    # eye-in-hand: T_base_target = T_base_ee @ T_ee_cam @ T_cam_target is the same in every view when the poses
    # are read the right way round (a transposed or inverted reading scatters it by decimetres)
    X = np.array(
        json.loads((d / "hand-eye-calibration-output" / "calibration_result.json").read_text())["T_cam_gripper"]
    )
    t_base_target = (robot.T @ X @ target.T)[:, :3, 3]
    assert np.ptp(t_base_target, axis=0).max() < 0.015
    np.testing.assert_allclose(t_base_target.mean(axis=0), [0.400, 0.133, -0.022], atol=0.005)


@pytest.mark.realdata
def test_leo038_euler_xyz_metres():
    f = _need(DATASETS / "leo038-eih-chessboard" / "collect_data" / "poses.txt")
    table = load_poses({"file": str(f), "format": "xyz_euler", "euler": "xyz"})
    assert len(table) == 20 and table.names[0] == "poses[0]"
    first = [float(x) for x in f.read_text().splitlines()[0].split(",")]
    x, y, z, rx, ry, rz = first
    np.testing.assert_allclose(table.T[0], make_T(Rz(rz) @ Ry(ry) @ Rx(rx), [x, y, z]), atol=1e-12)


# ----------------------------------------------------------------------------------------------------------------
# errors: file, line, expected, found
# ----------------------------------------------------------------------------------------------------------------
def test_wrong_count_names_file_line_expected_and_found(tmp_path):
    good = row([0.1, 0.2, 0.3, 1, 0, 0, 0])
    f = write(tmp_path / "poses.csv", "\n".join([good] * 6 + [row([0.1, 0.2, 0.3, 1, 0, 0])]))
    with pytest.raises(DataError) as e:
        load_poses({"file": str(f), "format": "xyz_quat", "quaternion_order": "wxyz"})
    assert str(e.value) == "poses.csv line 7: expected 7 numbers (x y z qw qx qy qz), found 6"


def test_not_a_number_and_header_mismatch(tmp_path):
    f = write(tmp_path / "p.txt", "0.1 0.2 0.3 0 0 abc\n")
    with pytest.raises(DataError, match=r"p\.txt line 1: value 6 is 'abc', not a number"):
        load_poses({"file": str(f), "format": "xyz_rotvec"})
    h = write(tmp_path / "h.csv", "x,y,z,rx,ry,rz\n1,2,3,0,0,0\n1,2,3,0,0\n")
    with pytest.raises(
        DataError,
        match=r"h\.csv line 3: expected 6 columns \(as in the header on line 1: "
        r"x y z rx ry rz\), found 5",
    ):
        load_poses({"file": str(h), "format": "xyz_rotvec", "length_unit": "mm"})


def test_translation_unit_checks(tmp_path):
    f = write(tmp_path / "poses.txt", "0.4 0 0.2 0 0 0\n0.5 0 0.2 0 0 0\n412.0 0 0 0 0 0\n")
    with pytest.raises(ConfigError) as e:  # the unit is the config's: exit 2, not a data error
        load_poses({"file": str(f), "format": "xyz_rotvec"})
    assert "poses.txt line 3: translation 412.0 m is implausible for a robot; is robot_poses.length_unit mm?" in str(
        e.value
    ) or "poses.txt line 3: translation 412.0 m is implausible for a robot; is poses.length_unit mm?" in str(e.value)
    small = write(tmp_path / "metres.txt", "0.4 0 0.2 0 0 0\n0.5 0.1 0.2 0 0 0\n")
    with pytest.raises(ConfigError, match=r"every translation is below 5 mm .*length_unit mm.*length_unit m\)\?"):
        load_poses({"file": str(small), "format": "xyz_rotvec", "length_unit": "mm"})


def test_degrees_read_as_radians_is_caught(tmp_path):
    f = write(tmp_path / "poses.txt", "0.4 0 0.2 178.0 -2.0 90.0\n")
    with pytest.raises(
        ConfigError,
        match=r"poses\.txt line 1: angle 178 exceeds 2 pi with angle_unit rad; "
        r"is poses\.angle_unit deg\?",
    ):
        load_poses({"file": str(f), "format": "xyz_euler", "euler": "xyz"})


def test_bad_matrices(tmp_path):
    M = make_T(Rz(0.3), [0.1, 0.2, 0.3])
    skew = M.copy()
    skew[0, 1] += 0.05
    refl = M.copy()
    refl[:3, 2] *= -1
    f = write(tmp_path / "m.txt", "\n".join(row(x.ravel()) for x in (M, skew)))
    with pytest.raises(
        DataError,
        match=r"m\.txt line 2: the rotation part is not a rotation matrix \(max "
        r"\|R\^T R - I\| = 0\.0478, tolerance 0\.001\)",
    ):
        load_poses({"file": str(f), "format": "matrix"})
    g = write(tmp_path / "r.txt", row(refl.ravel()))
    with pytest.raises(DataError, match=r"r\.txt line 1: the rotation part has determinant -1\.0000, a reflection"):
        load_poses({"file": str(g), "format": "matrix"})
    h = write(tmp_path / "n.txt", row(M.ravel()[:15]))
    with pytest.raises(
        DataError,
        match=r"n\.txt line 1: expected 16 numbers \(a 4x4 matrix, row-major\) or 12 "
        r"\(its top 3 rows\), found 15",
    ):
        load_poses({"file": str(h), "format": "matrix"})


def test_config_level_errors(tmp_path):
    f = write(tmp_path / "p.txt", "0 0 0 0 0 0\n")
    with pytest.raises(
        ConfigError,
        match=r"format: expected one of matrix, xyz_quat, xyz_rotvec, xyz_euler, "
        r"pose_vector_yaml .*got 'xyz_quats' \(did you mean 'xyz_quat'\?\)",
    ):
        load_poses({"file": str(f), "format": "xyz_quats"})
    with pytest.raises(
        ConfigError,
        match=r"unknown key 'quaternion_oder' \(did you mean 'quaternion_order'\?\); "
        r"valid keys: file, files",
    ):
        load_poses({"file": str(f), "format": "xyz_quat", "quaternion_oder": "wxyz"})
    with pytest.raises(ConfigError, match=r"format xyz_euler needs 'euler'"):
        load_poses({"file": str(f), "format": "xyz_euler"})
    with pytest.raises(ConfigError, match=r"euler: expected a scipy Euler convention.*got 'xYz'"):
        load_poses({"file": str(f), "format": "xyz_euler", "euler": "xYz"})
    with pytest.raises(ConfigError, match=r"exactly one of 'file'.*or 'files'"):
        load_poses({"file": str(f), "files": str(f), "format": "xyz_rotvec"})
    with pytest.raises(ConfigError, match=r"missing 'format': one of matrix, .* or 'preset': one of ur, kuka, abb"):
        load_poses({"file": str(f)})
    with pytest.raises(ConfigError, match=r"preset kuka means format 'xyz_euler', but format 'xyz_quat' is given"):
        load_poses({"file": str(f), "preset": "kuka", "format": "xyz_quat"})
    with pytest.raises(ConfigError, match=r"the pattern '.*nothing_\*\.txt' matches no file"):
        load_poses({"files": str(tmp_path / "nothing_*.txt"), "format": "matrix"})


def test_json_key_missing_and_multi_line_per_file(tmp_path):
    d = tmp_path / "views"
    d.mkdir()
    write(d / "data.json", json.dumps({"O_T_EE": np.eye(4).ravel().tolist(), "joint_pose": [0] * 7}))
    with pytest.raises(
        ConfigError,
        match=r"data\.json: no key 'O_T_E'; the file has O_T_EE, joint_pose "
        r"\(did you mean 'O_T_EE'\?\)",
    ):
        load_poses({"files": str(d / "*.json"), "format": "matrix", "json_key": "O_T_E"})
    write(d / "two.txt", "0 0 0 0 0 0\n1 0 0 0 0 0\n")
    with pytest.raises(DataError, match=r"two\.txt: expected one pose \(one line of numbers\) in this file"):
        load_poses({"files": str(d / "two.txt"), "format": "xyz_rotvec"})
