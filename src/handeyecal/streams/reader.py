"""Reading time-stamped streams: CSV with a time column, the TUM trajectory format, ROS 1 / ROS 2 bags.

A stream is described by a mapping (one entry of the config's ``streams:`` block, ``handeyecal config-help``):

- ``format: tum``: ``timestamp tx ty tz qx qy qz qw`` per line (seconds, metres; ``#`` comments);
- a pose layout of :mod:`handeyecal.io.poses` (``xyz_quat``, ``xyz_rotvec``, ``xyz_euler``, ``matrix`` or a vendor
  preset) for a CSV with a header: the pose fields are read by the pose reader (units, quaternion order, Euler
  convention as for ``robot_poses``), the time from ``time_column`` (default: the first of ``t``, ``time``,
  ``timestamp``, ``stamp``), in ``time_unit`` (s, ms, us, ns);
- ``format: bag``: a ROS 2 bag folder or a ROS 1 ``.bag`` read with ``rosbags`` (no ROS install): ``topic`` of type
  ``geometry_msgs/PoseStamped``, ``PoseWithCovarianceStamped``, ``TransformStamped`` or ``nav_msgs/Odometry``, or
  ``tf2_msgs/TFMessage`` (``/tf`` and ``/tf_static``) with ``parent_frame`` and ``child_frame``: the transform
  ``T_parent_child`` composed along the TF tree's chain between them (each edge inverted where the chain runs
  from child to parent, static edges constant, the moving ones interpolated at the slowest one's stamps);
  ``sensor_msgs/JointState`` for joint streams (``joint_names`` selects and orders the joints). Times are the
  header stamps.

Joint streams (:func:`read_joint_stream`) become flange poses through a built-in arm's forward kinematics
(:func:`joints_to_poses`). Errors name the file, line or topic and what was expected and found.
"""

from __future__ import annotations

import itertools
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..errors import ConfigError, DataError
from ..io.poses import SPEC_KEYS, check_keys, load_poses
from .interpolate import TimedPoses

Array = NDArray[np.float64]

__all__ = ["STREAM_KEYS", "TimedJoints", "image_folder_times", "is_image_topic", "iter_image_stream", "joints_to_poses",
           "read_camera_info", "read_joint_stream", "read_pose_stream"]

#: Keys of one stream's block.
STREAM_KEYS = tuple(k for k in SPEC_KEYS if k not in ("files", "json_key")) + (
    "time_column", "time_unit", "topic", "parent_frame", "child_frame", "joint_names", "model", "camera_info_topic",
    "times", "time_pattern", "image_column")
#: Image file suffixes of an image folder stream (``format: images``).
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".pgm", ".ppm")
#: Default names of the image column of an image folder's times CSV.
IMAGE_NAMES = ("image", "file", "filename", "name", "path", "frame")
IMAGE_TYPES = ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage")
TIME_UNITS = {"s": 1.0, "ms": 1e-3, "us": 1e-6, "ns": 1e-9}
TIME_NAMES = ("t", "time", "timestamp", "stamp", "times", "times")
POSE_TYPES = ("geometry_msgs/msg/PoseStamped", "geometry_msgs/msg/PoseWithCovarianceStamped",
              "geometry_msgs/msg/TransformStamped", "nav_msgs/msg/Odometry", "tf2_msgs/msg/TFMessage")


@dataclass(frozen=True)
class TimedJoints:
    """A joint-angle stream: ``t`` (N,) seconds, ``q`` (N, J) radians, the joint ``names``, ``name`` for messages."""

    t: Array
    q: Array
    names: tuple[str, ...]
    name: str = "joints"


def _path(block: Mapping[str, Any], base: Path, what: str) -> Path:
    f = block.get("file")
    if not isinstance(f, (str, os.PathLike)):
        raise ConfigError(f"{what}.file: expected the stream's file (a CSV, TUM file or bag), got {f!r}")
    p = (base / str(f)).expanduser()
    if not p.exists():
        raise ConfigError(f"{what}.file: {p} not found")
    return p


def _time_scale(block: Mapping[str, Any], what: str) -> float:
    unit = block.get("time_unit", "s")
    if unit not in TIME_UNITS:
        raise ConfigError(f"{what}.time_unit: expected one of {', '.join(TIME_UNITS)}, got {unit!r}")
    return TIME_UNITS[unit]


def _is_bag(block: Mapping[str, Any], p: Path) -> bool:
    return block.get("format") == "bag" or p.suffix in (".bag", ".db3", ".mcap") or (p / "metadata.yaml").exists()


def read_pose_stream(block: Mapping[str, Any], base_dir: str | os.PathLike[str] = ".", what: str = "streams.robot"
                     ) -> TimedPoses:
    """Read a pose stream described by a config block (module docstring).

    Returns
    -------
    TimedPoses
        Seconds on the stream's clock, poses in metres, in time order.

    Raises
    ------
    ConfigError
        Unknown key, missing file, unknown format or time unit, a bag topic or frame not given.
    DataError
        A line or message that is not a pose (file and line, or topic and message number), timestamps that do not
        increase, a topic or transform not in the bag (the message lists what is).
    """
    if not isinstance(block, Mapping):
        raise ConfigError(f"{what}: expected a mapping with 'file' and 'format', got {block!r}")
    check_keys(block, STREAM_KEYS, what)
    base = Path(base_dir)
    p = _path(block, base, what)
    fmt = block.get("format")
    if _is_bag(block, p):
        stream = _bag_poses(p, block, what)
    elif fmt == "tum":
        stream = _tum(p, block, what)
    elif fmt is None:
        raise ConfigError(f"{what}.format: missing; expected tum, bag or a pose layout (xyz_quat, xyz_rotvec, "
                          "xyz_euler, matrix, a preset) for a CSV with a time column")
    else:
        stream = _csv_poses(p, block, base, what)
    if block.get("invert") and (fmt == "tum" or _is_bag(block, p)):
        from ..se3 import invert

        stream = TimedPoses(stream.t, invert(stream.T), stream.name, stream.sources)
    return stream


def _tum(p: Path, block: Mapping[str, Any], what: str) -> TimedPoses:
    from scipy.spatial.transform import Rotation

    rows, src = [], []
    for k, line in enumerate(p.read_text(encoding="utf-8", errors="replace").splitlines(), start=1):
        s = line.split("#", 1)[0].replace(",", " ").split()
        if not s:
            continue
        if len(s) != 8:
            raise DataError(f"{p.name} line {k}: expected 8 numbers (timestamp tx ty tz qx qy qz qw, TUM format), "
                            f"found {len(s)}")
        try:
            rows.append([float(v) for v in s])
        except ValueError:
            raise DataError(f"{p.name} line {k}: expected 8 numbers (TUM format), found {line.strip()!r}") from None
        src.append(f"{p.name}:{k}")
    if not rows:
        raise DataError(f"{p.name}: no pose found (TUM format: timestamp tx ty tz qx qy qz qw per line)")
    a = np.asarray(rows)
    qn = np.linalg.norm(a[:, 4:], axis=1)
    bad = np.flatnonzero(np.abs(qn - 1) > 1e-3)
    if bad.size:
        raise DataError(f"{src[bad[0]].replace(':', ' line ')}: the quaternion (qx qy qz qw) has norm "
                        f"{qn[bad[0]]:.6g}, expected 1")
    T = np.tile(np.eye(4), (a.shape[0], 1, 1))
    T[:, :3, :3] = Rotation.from_quat(a[:, 4:]).as_matrix()
    T[:, :3, 3] = a[:, 1:4]
    return TimedPoses(a[:, 0] * _time_scale(block, what), T, p.name, tuple(src))


def _csv_times(p: Path, block: Mapping[str, Any], what: str) -> tuple[Array, list[str]]:
    """The time column of a CSV with a header, and each row's source (``file:line``)."""
    import re

    col = block.get("time_column")
    header = None
    times, src = [], []
    for k, raw in enumerate(p.read_text(encoding="utf-8", errors="replace").splitlines(), start=1):
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        toks = [t.strip() for t in re.split(r"[,;\s]+", line) if t.strip()]
        if header is None:
            header = [re.sub(r"[^0-9a-z_]", "", t.lower()) for t in toks]
            names = [str(col).lower()] if col is not None else list(TIME_NAMES)
            j = next((header.index(n) for n in names if n in header), None)
            if j is None:
                raise DataError(f"{p.name} line {k}: expected a header with a time column "
                                f"({col if col is not None else ' or '.join(TIME_NAMES[:4])}), found "
                                f"{', '.join(toks)}")
            continue
        try:
            times.append(float(toks[j]))
        except (ValueError, IndexError):
            raise DataError(f"{p.name} line {k}: expected a time in column {header[j]!r}, found "
                            f"{line!r}") from None
        src.append(f"{p.name}:{k}")
    return np.asarray(times) * _time_scale(block, what), src


def _csv_poses(p: Path, block: Mapping[str, Any], base: Path, what: str) -> TimedPoses:
    t, _ = _csv_times(p, block, what)
    spec = {k: v for k, v in block.items() if k in SPEC_KEYS}
    table = load_poses(spec, base_dir=base, what=what)
    if len(table) != t.size:
        raise DataError(f"{p.name}: {t.size} times but {len(table)} poses")
    return TimedPoses(t, table.T, p.name, tuple(table.sources))


def _stamp(msg: Any) -> float:
    h = msg.header.stamp
    return float(h.sec) + 1e-9 * float(h.nanosec)


def _open_bag(p: Path) -> Any:
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    try:
        reader = AnyReader([p], default_typestore=get_typestore(Stores.ROS2_HUMBLE))
        reader.open()
    except Exception as exc:  # rosbags raises its own reader errors for damaged or unknown files
        raise DataError(f"{p}: cannot read as a ROS bag: {exc}") from None
    return reader


def _topic(reader: Any, p: Path, topic: Any, what: str, types: Sequence[str]) -> list[Any]:
    if not isinstance(topic, str) or not topic:
        raise ConfigError(f"{what}.topic: expected the bag topic to read, got {topic!r}")
    conns = [c for c in reader.connections if c.topic == topic]
    if not conns:
        have = ", ".join(sorted(f"{c.topic} ({c.msgtype})" for c in reader.connections)) or "none"
        raise DataError(f"{p.name}: no topic {topic!r} in the bag; topics: {have}")
    bad = [c.msgtype for c in conns if c.msgtype not in types]
    if bad:
        raise DataError(f"{p.name} topic {topic}: expected {' or '.join(t.split('/')[-1] for t in types)}, found "
                        f"{bad[0]}")
    return conns


def _bag_poses(p: Path, block: Mapping[str, Any], what: str) -> TimedPoses:
    from ..se3 import make_transform as mk

    reader = _open_bag(p)
    try:
        topic = block.get("topic", "/tf")
        conns = _topic(reader, p, topic, what, POSE_TYPES)
        tf = conns[0].msgtype == "tf2_msgs/msg/TFMessage"
        parent, child = block.get("parent_frame"), block.get("child_frame")
        if tf and not (isinstance(parent, str) and isinstance(child, str)):
            raise ConfigError(f"{what}: topic {topic} is a TF topic; give parent_frame and child_frame (the "
                              f"transform T_parent_child to read)")
        if tf:
            static = [c for c in reader.connections if c.topic == "/tf_static" and c.topic != topic
                      and c.msgtype == "tf2_msgs/msg/TFMessage"]
            return _tf_chain(reader, p, topic, conns, static, parent.lstrip("/"), child.lstrip("/"), mk)
        t, T, src = [], [], []
        for k, (conn, _, raw) in enumerate(reader.messages(connections=conns)):
            msg = reader.deserialize(raw, conn.msgtype)
            if conn.msgtype.endswith("TransformStamped"):
                M = _tf_matrix(msg.transform, mk)
            else:
                pose = msg.pose.pose if hasattr(msg.pose, "pose") else msg.pose
                M = _pose_matrix(pose, mk, f"{p.name} topic {topic} message {k}")
            t.append(_stamp(msg))
            T.append(M)
            src.append(f"{p.name} {topic} #{k}")
    finally:
        reader.close()
    if not t:
        raise DataError(f"{p.name} topic {topic}: no message")
    order = np.argsort(np.asarray(t), kind="stable")
    return TimedPoses(np.asarray(t)[order], np.asarray(T)[order], f"{p.name} {topic}", tuple(src[i] for i in order))


def _tf_chain(reader: Any, p: Path, topic: str, conns: list[Any], static_conns: list[Any], parent: str, child: str,
              mk: Any) -> TimedPoses:
    """``T_parent_child`` from the TF tree of a bag: the edges of ``topic`` (dynamic) and ``/tf_static`` (static)
    composed along the chain between the two frames (each edge ``T_a_b`` as published, inverted where the chain
    runs from child to parent).

    The times are the stamps of the chain's slowest dynamic edge (fewest samples): the composed pose is only as
    fine as its slowest edge, and its samples are the ones measured; every other dynamic edge is interpolated at
    them (SLERP, linear translation; samples outside another edge's span or in its gaps are left out), static
    edges are constant. An edge with a single message on ``topic`` is constant too. A chain with no dynamic edge
    is refused (a constant, not a stream).
    """
    from ..se3 import invert

    edges: dict[tuple[str, str], dict[str, Any]] = {}
    for is_static, cs in ((False, conns), (True, static_conns)):
        if not cs:
            continue
        for k, (conn, _, raw) in enumerate(reader.messages(connections=cs)):
            msg = reader.deserialize(raw, conn.msgtype)
            for tr in msg.transforms:
                a, b = tr.header.frame_id.lstrip("/"), tr.child_frame_id.lstrip("/")
                e = edges.setdefault((a, b), {"static": is_static, "t": [], "T": [], "src": []})
                e["static"] = e["static"] and is_static
                e["t"].append(_stamp(tr))
                e["T"].append(_tf_matrix(tr.transform, mk))
                e["src"].append(f"{p.name} {conn.topic} #{k}")
    listed = ", ".join(sorted(f"{a}->{b}" for a, b in edges)) or "none"
    path = _tf_path(edges, parent, child)
    if path is None:
        raise DataError(f"{p.name} topic {topic}: no transform between {parent!r} and {child!r}"
                        f"{_tf_missing(edges, parent, child)}; the bag's transforms: {listed}")
    parts = []
    for a, b in path:
        forward = (a, b) in edges
        e = edges[(a, b) if forward else (b, a)]
        t = np.asarray(e["t"])
        order = np.argsort(t, kind="stable")
        t, T = t[order], np.asarray(e["T"])[order]
        keep = np.r_[np.diff(t) > 0, True]  # repeated stamps: the last message of each
        t, T, src = t[keep], T[keep], [e["src"][i] for i in order[keep]]
        parts.append({"edge": f"{a}->{b}", "forward": forward, "t": t, "T": T, "src": src,
                      "static": e["static"] or t.size == 1})
    dynamic = [q for q in parts if not q["static"]]
    chain = " -> ".join([parent] + [b for _, b in path])
    name = f"{p.name} {topic} {parent}->{child}" + (f" (chain {chain})" if len(path) > 1 else "")
    if not dynamic:
        raise DataError(f"{p.name}: the chain {chain} has only static transforms (on /tf_static or sent once); a "
                        f"stream needs a moving one on {topic}")
    base = min(dynamic, key=lambda q: q["t"].size)
    tq = base["t"]
    ok = np.ones(tq.size, dtype=bool)
    mats = []
    for q in parts:
        if q["static"]:
            M = np.broadcast_to(q["T"][-1], (tq.size, 4, 4))
        elif q is base:
            M = q["T"]
        else:
            from .interpolate import PoseInterpolator

            ip = PoseInterpolator(TimedPoses(q["t"], q["T"], f"{p.name} {topic} {q['edge']}"), "linear")
            ok &= ip.ok(tq)
            M = ip.poses(tq)
        mats.append(M if q["forward"] else invert(np.asarray(M)))
    out = np.tile(np.eye(4), (tq.size, 1, 1))
    for M in mats:
        out = out @ M
    if not ok.any():
        raise DataError(f"{p.name} topic {topic}: the dynamic transforms of the chain {chain} do not overlap in "
                        "time")
    return TimedPoses(tq[ok], out[ok], name, tuple(s for s, g in zip(base["src"], ok, strict=True) if g))


def _tf_path(edges: Mapping[tuple[str, str], Any], start: str, goal: str) -> list[tuple[str, str]] | None:
    """The frames' chain from ``start`` to ``goal`` in the (undirected) TF tree, as hops ``(from, to)``; None when
    they are not connected (breadth first: the shortest chain)."""
    nbr: dict[str, list[str]] = {}
    for a, b in edges:
        nbr.setdefault(a, []).append(b)
        nbr.setdefault(b, []).append(a)
    if start not in nbr or goal not in nbr:
        return None
    prev: dict[str, str | None] = {start: None}
    queue = [start]
    while queue:
        f = queue.pop(0)
        if f == goal:
            break
        for g in sorted(nbr[f]):
            if g not in prev:
                prev[g] = f
                queue.append(g)
    if goal not in prev:
        return None
    hops = []
    f = goal
    while prev[f] is not None:
        hops.append((prev[f], f))
        f = prev[f]  # type: ignore[assignment]
    return hops[::-1]


def _tf_missing(edges: Mapping[tuple[str, str], Any], parent: str, child: str) -> str:
    """What the chain lacks, for the error: a frame no transform names, or the two frame trees that a missing
    transform would join."""
    frames = {f for e in edges for f in e}
    absent = [f for f in (parent, child) if f not in frames]
    if absent:
        return " (" + " and ".join(f"{f!r}" for f in absent) + " in no transform)"

    def tree(f: str) -> list[str]:
        seen, todo = {f}, [f]
        while todo:
            g = todo.pop()
            for a, b in edges:
                for x, y in ((a, b), (b, a)):
                    if x == g and y not in seen:
                        seen.add(y)
                        todo.append(y)
        return sorted(seen)

    if len(edges) and (parent, child) not in edges and (child, parent) not in edges:
        return (f" (no chain: missing a transform joining {{{', '.join(tree(parent))}}} to "
                f"{{{', '.join(tree(child))}}})")
    return ""


def _tf_matrix(tr: Any, mk: Any) -> Array:
    from scipy.spatial.transform import Rotation

    q = tr.rotation
    return mk(Rotation.from_quat([q.x, q.y, q.z, q.w]).as_matrix(),
              [tr.translation.x, tr.translation.y, tr.translation.z])


def _pose_matrix(pose: Any, mk: Any, where: str) -> Array:
    from scipy.spatial.transform import Rotation

    q = pose.orientation
    n = float(np.sqrt(q.x ** 2 + q.y ** 2 + q.z ** 2 + q.w ** 2))
    if not abs(n - 1) < 1e-3:
        raise DataError(f"{where}: the orientation quaternion has norm {n:.6g}, expected 1")
    return mk(Rotation.from_quat([q.x, q.y, q.z, q.w]).as_matrix(), [pose.position.x, pose.position.y,
                                                                      pose.position.z])


def read_joint_stream(block: Mapping[str, Any], base_dir: str | os.PathLike[str] = ".",
                      what: str = "streams.joints") -> TimedJoints:
    """Read a joint-angle stream: a CSV with a header (a time column and one column per joint, in joint order;
    ``angle_unit`` rad or deg) or a bag's ``sensor_msgs/JointState`` topic (``joint_names`` picks and orders the
    joints; default the message's order), radians inside.

    Raises
    ------
    ConfigError, DataError
        As :func:`read_pose_stream`; a JointState message without one of ``joint_names`` (named).
    """
    if not isinstance(block, Mapping):
        raise ConfigError(f"{what}: expected a mapping with 'file' and 'model', got {block!r}")
    check_keys(block, STREAM_KEYS, what)
    p = _path(block, Path(base_dir), what)
    unit = block.get("angle_unit", "rad")
    if unit not in ("rad", "deg"):
        raise ConfigError(f"{what}.angle_unit: expected rad or deg, got {unit!r}")
    want = block.get("joint_names")
    if _is_bag(block, p):
        reader = _open_bag(p)
        try:
            topic = block.get("topic", "/joint_states")
            conns = _topic(reader, p, topic, what, ("sensor_msgs/msg/JointState",))
            t, q = [], []
            names: tuple[str, ...] = ()
            for k, (conn, _, raw) in enumerate(reader.messages(connections=conns)):
                msg = reader.deserialize(raw, conn.msgtype)
                have = list(msg.name)
                names = tuple(want) if want else tuple(have)
                missing = [n for n in names if n not in have]
                if missing:
                    raise DataError(f"{p.name} topic {topic} message {k}: no joint {missing[0]!r}; the message has "
                                    f"{', '.join(have)}")
                pos = np.asarray(msg.position, dtype=np.float64)
                t.append(_stamp(msg))
                q.append([pos[have.index(n)] for n in names])
        finally:
            reader.close()
        if not t:
            raise DataError(f"{p.name} topic {topic}: no message")
        qa = np.asarray(q)
        o = np.argsort(np.asarray(t), kind="stable")
        return TimedJoints(np.asarray(t)[o], (np.deg2rad(qa) if unit == "deg" else qa)[o], names, f"{p.name} {topic}")
    t, _ = _csv_times(p, block, what)
    lines = [ln.split("#", 1)[0].strip() for ln in p.read_text(encoding="utf-8").splitlines()]
    lines = [ln for ln in lines if ln]
    import re

    header = [h for h in re.split(r"[,;\s]+", lines[0]) if h]
    tcol = next(i for i, h in enumerate(header) if re.sub(r"[^0-9a-z_]", "", h.lower()) in
                ([str(block["time_column"]).lower()] if block.get("time_column") else TIME_NAMES))
    cols = [i for i in range(len(header)) if i != tcol]
    if want:
        missing = [n for n in want if n not in header]
        if missing:
            raise DataError(f"{p.name} line 1: no column {missing[0]!r}; the header has {', '.join(header)}")
        cols = [header.index(n) for n in want]
    rows = []
    for k, ln in enumerate(lines[1:], start=2):
        toks = [x for x in re.split(r"[,;\s]+", ln) if x]
        try:
            rows.append([float(toks[i]) for i in cols])
        except (ValueError, IndexError):
            raise DataError(f"{p.name}: row {k - 1}: expected {len(cols)} joint angles, found {ln!r}") from None
    qa = np.asarray(rows)
    return TimedJoints(t, np.deg2rad(qa) if unit == "deg" else qa, tuple(header[i] for i in cols), p.name)


def joints_to_poses(joints: TimedJoints, robot: Any) -> TimedPoses:
    """Flange poses ``T_base_ee`` of a joint stream through an arm's forward kinematics (a
    :class:`handeyecal.kinematics.DHRobot` or a built-in name), metres.

    Raises
    ------
    DataError
        The stream's joint count is not the arm's.
    """
    from ..kinematics import get_robot

    arm = get_robot(robot) if isinstance(robot, str) else robot
    if joints.q.ndim != 2 or joints.q.shape[1] != arm.n_joints:
        raise DataError(f"{joints.name}: the arm {arm.name} has {arm.n_joints} joints, the stream "
                        f"{joints.q.shape[1] if joints.q.ndim == 2 else 0} ({', '.join(joints.names)})")
    return TimedPoses(joints.t, arm.fk(joints.q), f"{joints.name} (fk of {arm.name})")


def read_camera_info(path: str | os.PathLike[str], topic: str = "/camera_info") -> Any:
    """The first ``sensor_msgs/CameraInfo`` of a bag's ``topic`` as a :class:`handeyecal.vision.CameraModel`
    (pinhole; ``equidistant`` distortion as the fisheye model).

    Raises
    ------
    DataError
        No such topic, or a message without intrinsics.
    """
    from ..camera import CameraModel

    p = Path(path)
    reader = _open_bag(p)
    try:
        conns = _topic(reader, p, topic, "camera_info", ("sensor_msgs/msg/CameraInfo",))
        for conn, _, raw in reader.messages(connections=conns):
            msg = reader.deserialize(raw, conn.msgtype)
            K = np.asarray(msg.k, dtype=np.float64).reshape(3, 3)
            if not K[0, 0] > 0:
                raise DataError(f"{p.name} topic {topic}: the camera matrix K is zero (an uncalibrated camera)")
            model = "fisheye" if msg.distortion_model == "equidistant" else "pinhole"
            return CameraModel(K=K, dist=np.asarray(msg.d, dtype=np.float64), width=int(msg.width),
                               height=int(msg.height), model=model)
    finally:
        reader.close()
    raise DataError(f"{p.name} topic {topic}: no message")


def is_image_topic(block: Mapping[str, Any], base_dir: str | os.PathLike[str] = ".") -> bool:
    """Whether a stream block is an image stream: a bag topic of images (``sensor_msgs/Image`` or
    ``CompressedImage``) or an image folder (``format: images``)."""
    if block.get("format") == "images":
        return True
    p = (Path(base_dir) / str(block.get("file", ""))).expanduser()
    if not p.exists() or not _is_bag(block, p) or not block.get("topic"):
        return False
    reader = _open_bag(p)
    try:
        return any(c.topic == block["topic"] and c.msgtype in IMAGE_TYPES for c in reader.connections)
    finally:
        reader.close()


def _decode(msg: Any, msgtype: str, where: str) -> NDArray[Any]:
    """An image message as a grey or BGR array."""
    if msgtype.endswith("CompressedImage"):
        import cv2

        img = cv2.imdecode(np.frombuffer(bytes(msg.data), dtype=np.uint8), cv2.IMREAD_UNCHANGED)
        if img is None:
            raise DataError(f"{where}: the compressed image ({msg.format}) cannot be decoded")
        return img
    enc = msg.encoding.lower()
    dtypes = {"mono8": (np.uint8, 1), "8uc1": (np.uint8, 1), "bgr8": (np.uint8, 3), "rgb8": (np.uint8, 3),
              "bgra8": (np.uint8, 4), "rgba8": (np.uint8, 4), "mono16": (np.uint16, 1), "16uc1": (np.uint16, 1)}
    if enc not in dtypes:
        raise DataError(f"{where}: image encoding {msg.encoding!r} is not supported; expected one of "
                        f"{', '.join(dtypes)} (or a CompressedImage)")
    dt, ch = dtypes[enc]
    raw = np.frombuffer(bytes(msg.data), dtype=np.dtype(dt).newbyteorder(">" if msg.is_bigendian else "<"))
    need = int(msg.height) * int(msg.step) // np.dtype(dt).itemsize
    if raw.size < need:
        raise DataError(f"{where}: expected {need} pixels values ({msg.height} rows of step {msg.step}), found "
                        f"{raw.size}")
    rows = raw[:need].reshape(int(msg.height), -1)[:, : int(msg.width) * ch]
    img = rows.reshape(int(msg.height), int(msg.width), ch) if ch > 1 else rows
    if enc.startswith("rgb"):
        img = img[..., [2, 1, 0] + ([3] if ch == 4 else [])]
    return np.ascontiguousarray(img)


def iter_image_stream(block: Mapping[str, Any], base_dir: str | os.PathLike[str] = ".",
                      what: str = "streams.camera") -> Any:
    """The images of a bag topic, one at a time (memory for one image): yields ``(t, image, source)``, seconds
    (header stamp), a grey or BGR array, ``"rec /camera/image_raw #12"``, in bag order.

    Raises
    ------
    ConfigError, DataError
        As :func:`read_pose_stream`; an image that cannot be decoded (named).
    """
    p = _path(block, Path(base_dir), what)
    if block.get("format") == "images":
        yield from _iter_image_folder(p, block, Path(base_dir), what)
        return
    reader = _open_bag(p)
    try:
        topic = block.get("topic")
        conns = _topic(reader, p, topic, what, IMAGE_TYPES)
        for k, (conn, _, raw) in enumerate(reader.messages(connections=conns)):
            msg = reader.deserialize(raw, conn.msgtype)
            where = f"{p.name} topic {topic} message {k}"
            yield _stamp(msg), _decode(msg, conn.msgtype, where), f"{p.name} {topic} #{k}"
    finally:
        reader.close()


def image_folder_times(block: Mapping[str, Any], base_dir: str | os.PathLike[str] = ".",
                       what: str = "streams.camera") -> list[tuple[float, Path, str]]:
    """The images of an image folder stream (``format: images``, ``file`` the folder) and their times, in time order:
    ``(t, path, source)``, seconds on the camera's clock.

    The times come from ``times`` (a CSV with a header: a time column, ``time_column`` / ``time_unit`` as for pose
    CSVs, and an image column, ``image_column``, default the first of ``image``, ``file``, ``filename``, ``name``,
    ``path``, ``frame``: file names relative to the folder) or from ``time_pattern`` (a regular expression searched
    in each image file name, its first group, or the group named ``t``, the time in ``time_unit``).

    Raises
    ------
    ConfigError
        Not a folder; neither or both of ``times`` and ``time_pattern``; a pattern without a group or that does not
        compile; the times file missing.
    DataError
        An image listed in the times file that is not in the folder (file and line), a file name the pattern does
        not match, a time that is not a number, two images with the same time, no image.
    """
    import re

    p = _path(block, Path(base_dir), what)
    if not p.is_dir():
        raise ConfigError(f"{what}.file: {p} is not a folder; format: images reads a folder of images")
    times, pattern = block.get("times"), block.get("time_pattern")
    if (times is None) == (pattern is None):
        raise ConfigError(f"{what}: give exactly one of 'times' (a CSV with a time and an image column) or "
                          "'time_pattern' (a regular expression whose first group is the time in the file name)")
    scale = _time_scale(block, what)
    out: list[tuple[float, Path, str]] = []
    if pattern is not None:
        try:
            rx = re.compile(str(pattern))
        except re.error as exc:
            raise ConfigError(f"{what}.time_pattern: {pattern!r} is not a regular expression: {exc}") from None
        if rx.groups < 1:
            raise ConfigError(f"{what}.time_pattern: {pattern!r} has no group; put the time in parentheses, e.g. "
                              r"'frame_(\d+\.\d+)'")
        g = "t" if "t" in rx.groupindex else 1
        for f in sorted(q for q in p.iterdir() if q.suffix.lower() in IMAGE_SUFFIXES):
            m = rx.search(f.name)
            if m is None:
                raise DataError(f"{f.name}: the file name does not match {what}.time_pattern {pattern!r}")
            try:
                out.append((float(m.group(g)) * scale, f, f.name))
            except (TypeError, ValueError):
                raise DataError(f"{f.name}: the time_pattern group matched {m.group(g)!r}, not a number") from None
    else:
        tp = (Path(base_dir) / str(times)).expanduser()
        if not tp.is_file():
            raise ConfigError(f"{what}.times: {tp} not found")
        t, src = _csv_times(tp, block, what)
        lines = [ln for ln in tp.read_text(encoding="utf-8", errors="replace").splitlines()
                 if ln.split("#", 1)[0].strip()]
        header = [re.sub(r"[^0-9a-z_]", "", h.lower()) for h in re.split(r"[,;\t]+", lines[0]) if h.strip()]
        col = block.get("image_column")
        names = [str(col).lower()] if col is not None else list(IMAGE_NAMES)
        j = next((header.index(n) for n in names if n in header), None)
        if j is None:
            want = col if col is not None else ", ".join(IMAGE_NAMES)
            raise DataError(f"{tp.name} line 1: expected an image column ({want}), found {', '.join(header)}")
        for tt, line, where in zip(t, lines[1:], src, strict=True):
            cells = [c.strip() for c in re.split(r"[,;\t]+", line.split("#", 1)[0].strip())]
            f = p / cells[j] if j < len(cells) else p
            if j >= len(cells) or not f.is_file():
                raise DataError(f"{where.replace(':', ' line ')}: image {cells[j] if j < len(cells) else ''!r} not "
                                f"found in {p}")
            out.append((float(tt), f, f.name))
    if not out:
        raise DataError(f"{p}: no image ({', '.join(IMAGE_SUFFIXES)}) in the folder")
    out.sort(key=lambda r: r[0])
    for a, b in itertools.pairwise(out):
        if not b[0] > a[0]:
            raise DataError(f"{p.name}: images {a[2]} and {b[2]} have the same time {a[0]:.6f} s; times must increase")
    return out


def _iter_image_folder(p: Path, block: Mapping[str, Any], base: Path, what: str) -> Any:
    import cv2

    for t, f, src in image_folder_times(block, base, what):
        img = cv2.imread(str(f), cv2.IMREAD_UNCHANGED)
        if img is None:
            raise DataError(f"{f}: cannot be read as an image")
        yield t, img, f"{p.name}/{src}"
