"""Exports: every file parsed back the way its consumer reads it (shell words, Python AST, XML, YAML, loadtxt) and
compared with the matrix through independent formulas; atomic writes leave a previous result intact on failure."""

from __future__ import annotations

import ast
import json
import os
import shlex
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
import yaml

from handeyecal.errors import InvalidInputError
from handeyecal.export import transform_fields, urdf_joint, write_exports
from handeyecal.io import atomic_output_dir, atomic_write_text, load_poses


def Rx(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def Ry(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def Rz(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def quat_xyzw_to_R(x, y, z, w):
    n = np.sqrt(x * x + y * y + z * z + w * w)
    x, y, z, w = x / n, y / n, z / n, w / n
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def rodrigues(v):
    v = np.asarray(v, float)
    th = np.linalg.norm(v)
    k = v / th
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(th) * K + (1 - np.cos(th)) * K @ K


def make_T(R, t):
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    return T


CASES = {
    # a typical wrist camera: about 90 deg about z plus a tilt
    "generic": make_T(Rz(1.58) @ Ry(0.12) @ Rx(-0.07), [0.0577, -0.0339, -0.0423]),
    # pitch exactly 90 deg: URDF rpy is at gimbal lock
    "gimbal": make_T(Rz(0.4) @ Ry(np.pi / 2) @ Rx(0.0), [0.1, 0.0, 0.2]),
    # a rotation of nearly 180 deg (quaternion w near 0)
    "near_pi": make_T(
        rodrigues(np.array([0.3, -0.8, 0.52]) / np.linalg.norm([0.3, -0.8, 0.52]) * (np.pi - 1e-7)), [-0.2, 0.3, 0.05]
    ),
}


def _flags(words):
    """Flag -> value of a static_transform_publisher argument list."""
    out = {}
    it = iter(words)
    for w in it:
        if w.startswith("--"):
            out[w[2:]] = next(it)
    return out


def _T_from_flags(f):
    R = quat_xyzw_to_R(*(float(f[k]) for k in ("qx", "qy", "qz", "qw")))
    return make_T(R, [float(f[k]) for k in ("x", "y", "z")])


@pytest.mark.parametrize("case", list(CASES))
def test_every_export_reproduces_the_matrix(tmp_path, case):
    T = CASES[case]
    T_other = make_T(Rz(-0.3), [0.5, 0.1, 0.0])
    paths = write_exports(
        tmp_path,
        T,
        "tool0",
        "camera_color_optical_frame",
        other=(T_other, "base", "target"),
        provenance={"command": "handeyecal calibrate calib.yaml", "inputs_sha256": "ab12"},
    )
    by_suffix = {p.name: p for p in paths}
    assert set(by_suffix) == {
        "hand_eye_static_tf.sh",
        "hand_eye.launch.py",
        "hand_eye.urdf",
        "hand_eye.yaml",
        "hand_eye_matrix.txt",
    }

    # shell: the words a POSIX shell would pass to ros2
    sh = by_suffix["hand_eye_static_tf.sh"]
    assert os.access(sh, os.X_OK)
    exec_line = next(line for line in sh.read_text().splitlines() if line.startswith("exec "))
    words = shlex.split(exec_line)
    assert words[1:5] == ["ros2", "run", "tf2_ros", "static_transform_publisher"] and words[-1] == "$@"
    f = _flags(words)
    assert (f["frame-id"], f["child-frame-id"]) == ("tool0", "camera_color_optical_frame")
    np.testing.assert_allclose(_T_from_flags(f), T, atol=1e-12)

    # launch file: valid Python; the Node's arguments parsed from the AST, not by importing launch
    tree = ast.parse(by_suffix["hand_eye.launch.py"].read_text())
    nodes = [n for n in ast.walk(tree) if isinstance(n, ast.Call) and getattr(n.func, "id", "") == "Node"]
    assert len(nodes) == 1
    kw = {k.arg: ast.literal_eval(k.value) for k in nodes[0].keywords}
    assert kw["package"] == "tf2_ros" and kw["executable"] == "static_transform_publisher"
    np.testing.assert_allclose(_T_from_flags(_flags(kw["arguments"])), T, atol=1e-12)

    # URDF: R = Rz(yaw) Ry(pitch) Rx(roll) from the elementary matrices
    joint = ET.fromstring(by_suffix["hand_eye.urdf"].read_text())
    assert joint.tag == "joint" and joint.get("type") == "fixed"
    assert joint.find("parent").get("link") == "tool0"
    assert joint.find("child").get("link") == "camera_color_optical_frame"
    origin = joint.find("origin")
    xyz = [float(v) for v in origin.get("xyz").split()]
    roll, pitch, yaw = (float(v) for v in origin.get("rpy").split())
    np.testing.assert_allclose(make_T(Rz(yaw) @ Ry(pitch) @ Rx(roll), xyz), T, atol=1e-9)

    # YAML: every representation agrees with the matrix
    doc = yaml.safe_load(by_suffix["hand_eye.yaml"].read_text())
    assert doc["transform"] == "T_tool0_camera_color_optical_frame" and doc["parent_frame"] == "tool0"
    np.testing.assert_array_equal(doc["matrix"], T)
    qw, qx, qy, qz = doc["quaternion_wxyz"]
    assert doc["quaternion_xyzw"] == [qx, qy, qz, qw]
    np.testing.assert_allclose(quat_xyzw_to_R(qx, qy, qz, qw), T[:3, :3], atol=1e-12)
    np.testing.assert_allclose(rodrigues(doc["rotation_vector_rad"]), T[:3, :3], atol=1e-9)
    r, p, y = doc["rpy_rad"]
    np.testing.assert_allclose(Rz(y) @ Ry(p) @ Rx(r), T[:3, :3], atol=1e-9)
    assert doc["translation_m"] == T[:3, 3].tolist()
    np.testing.assert_array_equal(doc["other"]["matrix"], T_other)
    assert doc["other"]["transform"] == "T_base_target"
    assert doc["provenance"]["command"] == "handeyecal calibrate calib.yaml"
    assert doc["provenance"]["generator"].startswith("handeyecal ")

    # plain text: numpy reads it; the first 4 rows are the transform, exactly
    txt = by_suffix["hand_eye_matrix.txt"]
    M = np.loadtxt(txt)
    np.testing.assert_array_equal(M[:4], T)
    np.testing.assert_array_equal(M[4:], T_other)
    header = txt.read_text().splitlines()[0]
    assert "'camera_color_optical_frame' in frame 'tool0'" in header


def test_matrix_text_reads_back_as_a_pose_file(tmp_path):
    T = CASES["generic"]
    (path,) = write_exports(tmp_path, T, "ee", "cam", formats=["txt"])
    table = load_poses({"files": str(path), "format": "matrix"})
    np.testing.assert_allclose(table.T[0], T, atol=1e-15)


def test_transform_fields_for_result_json():
    T = CASES["near_pi"]
    fields = transform_fields(T)
    assert set(fields) == {"matrix", "quaternion_wxyz", "translation_m", "rotation_vector_rad"}
    json.dumps(fields)  # JSON-ready
    w, x, y, z = fields["quaternion_wxyz"]
    assert w >= 0
    np.testing.assert_allclose(quat_xyzw_to_R(x, y, z, w), T[:3, :3], atol=1e-12)
    rv = np.array(fields["rotation_vector_rad"])
    assert np.linalg.norm(rv) == pytest.approx(np.pi - 1e-7, abs=1e-9)
    np.testing.assert_allclose(rodrigues(rv), T[:3, :3], atol=1e-9)
    assert fields["translation_m"] == [-0.2, 0.3, 0.05]


def test_bad_inputs_fail_before_any_file_is_written(tmp_path):
    T = CASES["generic"]
    write_exports(tmp_path, T, "tool0", "cam")
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir()}
    bad = T.copy()
    bad[0, 0] += 0.01
    with pytest.raises(InvalidInputError, match=r"T_tool0_cam\[0\]: rotation is not orthonormal"):
        write_exports(tmp_path, bad, "tool0", "cam")
    with pytest.raises(InvalidInputError, match=r"child frame name: expected a ROS frame id .*got 'my cam'"):
        write_exports(tmp_path, T, "tool0", "my cam")
    with pytest.raises(InvalidInputError, match=r"formats: unknown 'json'"):
        write_exports(tmp_path, T, "tool0", "cam", formats=["yaml", "json"])
    assert {p.name: p.read_bytes() for p in tmp_path.iterdir()} == before


def test_urdf_escapes_and_xml_comment_safety():
    text = urdf_joint(CASES["generic"], "ee", "cam", comment="run --with flags & <stuff>")
    joint = ET.fromstring(text)  # "--" inside the comment would make the XML invalid
    assert joint.find("child").get("link") == "cam"


# ----------------------------------------------------------------------------------------------------------------
# atomic writes
# ----------------------------------------------------------------------------------------------------------------
def test_atomic_write_keeps_old_file_when_the_replace_fails(tmp_path, monkeypatch):
    target = tmp_path / "result.yaml"
    atomic_write_text(target, "good: 1\n")
    assert oct(target.stat().st_mode & 0o777) == oct(0o666 & ~_umask())

    def boom(src, dst):
        raise OSError("disk full")

    monkeypatch.setattr(os, "replace", boom)
    with pytest.raises(OSError, match="disk full"):
        atomic_write_text(target, "half")
    monkeypatch.undo()
    assert target.read_text() == "good: 1\n"
    assert [p.name for p in tmp_path.iterdir()] == ["result.yaml"]  # no temporary file left behind


def _umask() -> int:
    m = os.umask(0)
    os.umask(m)
    return m


def test_atomic_output_dir_replaces_only_on_success(tmp_path):
    out = tmp_path / "run"
    with atomic_output_dir(out) as d:
        (d / "result.json").write_text('{"ok": 1}')
    assert (out / "result.json").read_text() == '{"ok": 1}'
    with pytest.raises(RuntimeError, match="solver failed"), atomic_output_dir(out) as d:
        (d / "result.json").write_text('{"ok": 0}')
        raise RuntimeError("solver failed")
    assert (out / "result.json").read_text() == '{"ok": 1}'  # the previous good result survives
    with atomic_output_dir(out) as d:
        (d / "other.txt").write_text("new")
    assert sorted(p.name for p in out.iterdir()) == ["other.txt"]  # replaced as a whole
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]  # no temporary or backup directories left
    assert Path(out).stat().st_mode & 0o777 == 0o777 & ~_umask()


def test_verdict_warning_heads_every_export_file_in_its_comment_syntax(tmp_path):
    from handeyecal.export import verdict_reasons, verdict_warning

    assert verdict_warning({"level": "good", "reasons": ["all fine"]}) == "" and verdict_warning(None) == ""
    verdict = {"level": "usable", "reasons": ["old text"], "details": [
        {"grade": "good", "code": "loo", "what": "held-out error", "value": "0.3 mm", "limit": "good below 2 mm"},
        {"grade": "usable", "code": "sigma", "what": "uncertainty of X", "value": "3.1 mm", "limit": "good below 2 mm",
         "cause": "few views", "advice": "add views", "views": [3]},
    ]}
    # the details of the verdict's grade first, with value, limit, views, cause and advice
    assert verdict_reasons(verdict)[0] == ("uncertainty of X: 3.1 mm (good below 2 mm) (views 3); likely cause: "
                                           "few views; add views")
    assert verdict_reasons({"level": "usable", "reasons": ["a  b", "c"]}, 1) == ["a b"]
    warning = verdict_warning(verdict)
    assert warning.splitlines()[0].startswith("WARNING: handeyecal verdict USABLE (not good)")
    T = np.eye(4)
    T[:3, 3] = [0.1, 0.2, 0.3]
    paths = write_exports(tmp_path, T, "tool0", "camera", other=(np.eye(4), "base", "target"), warning=warning)
    texts = {p.suffix if p.name != "hand_eye.launch.py" else ".launch.py": p.read_text() for p in paths}
    assert texts[".sh"].splitlines()[1].startswith("# WARNING: handeyecal verdict USABLE")
    assert texts[".launch.py"].startswith("# WARNING: handeyecal verdict USABLE")
    assert texts[".urdf"].splitlines()[1].startswith("  WARNING: handeyecal verdict USABLE")
    assert texts[".yaml"].startswith("# WARNING") and texts[".txt"].startswith("# WARNING")
    for text in texts.values():
        assert "uncertainty of X: 3.1 mm (good below 2 mm)" in text
    # the script tells whoever runs it, on stderr, and each file still reads back as its consumer reads it
    echo = next(line for line in texts[".sh"].splitlines() if line.startswith("echo "))
    assert shlex.split(echo) == ["echo", "handeyecal: WARNING: handeyecal verdict USABLE (not good): check the "
                                 "reasons before relying on this transform (the reasons are at the top of this "
                                 "script)", ">&2"]
    ast.parse(texts[".launch.py"])
    ET.fromstring("<r>" + texts[".urdf"] + "</r>")
    assert yaml.safe_load(texts[".yaml"])["translation_m"] == [0.1, 0.2, 0.3]
    np.testing.assert_array_equal(np.loadtxt(tmp_path / "hand_eye_matrix.txt")[:4], T)
