"""TF chains in bags written here with ``rosbags`` (``write_bag(tf_chain=...)``): ``/tf`` and ``/tf_static`` edges
composed between the configured frames, against the simulated flange poses."""

from __future__ import annotations

import numpy as np
import pytest

from handeyecal.errors import DataError
from handeyecal.se3 import invert
from handeyecal.simulate.streams import simulate_streams, write_bag
from handeyecal.streams import pair_streams
from handeyecal.streams.reader import read_pose_stream

CHAIN = [("base", "link1", "dynamic"), ("link1", "link2", "static"), ("link2", "link3", "inverted"),
         ("link3", "flange", "static"), ("flange", "tool0", "dynamic")]


def _bag(tmp_path, chain=CHAIN, **kw):
    s = simulate_streams(duration_s=4, offset_s=0.05, rng=3, **kw)
    write_bag(tmp_path / "rec", s.robot, s.camera, tf_chain=chain, static={("world", "base"): np.eye(4)})
    return s


def _read(tmp_path, parent, child):
    return read_pose_stream({"file": "rec", "format": "bag", "topic": "/tf", "parent_frame": parent,
                             "child_frame": child}, tmp_path)


def test_a_chain_of_static_dynamic_and_inverted_edges_composes_to_the_flange_pose(tmp_path):
    s = _bag(tmp_path)
    r = _read(tmp_path, "base", "tool0")
    np.testing.assert_allclose(r.t - 1000.0, s.robot.t, atol=1e-8)  # the writer's 1000 s shift
    np.testing.assert_allclose(r.T, s.robot.T, atol=1e-9)
    assert "chain base -> link1 -> link2 -> link3 -> flange -> tool0" in r.name
    # the other way round, and through a static edge above the base
    inv = _read(tmp_path, "tool0", "base")
    np.testing.assert_allclose(inv.T, invert(s.robot.T), atol=1e-9)
    w = _read(tmp_path, "world", "tool0")
    np.testing.assert_allclose(w.T, s.robot.T, atol=1e-9)
    # a sub-chain: base -> link3 is the product of its edges, not the robot pose
    sub = _read(tmp_path, "base", "link3")
    assert np.abs(sub.T - s.robot.T).max() > 1e-2


def test_a_sparse_edge_sets_the_times_and_the_others_are_interpolated(tmp_path):
    chain = [("base", "link1", "sparse"), ("link1", "link2", "static"), ("link2", "tool0", "dynamic")]
    s = _bag(tmp_path, chain)
    r = _read(tmp_path, "base", "tool0")
    np.testing.assert_allclose(r.t - 1000.0, s.robot.t[::2], atol=1e-8)  # the slowest edge's stamps
    np.testing.assert_allclose(r.T, s.robot.T[::2], atol=1e-9)  # the fast edge's samples fall on them


def test_a_broken_chain_names_the_missing_edge_in_one_line(tmp_path):
    chain = [("base", "link1", "dynamic"), ("link1", "link2", "static"), ("link2", "tool0", "dynamic")]
    s = simulate_streams(duration_s=2, rng=3)
    write_bag(tmp_path / "rec", s.robot, s.camera, tf_chain=chain)
    # the same bag without its /tf_static topic: the static edge link1 -> link2 was not recorded
    from rosbags.rosbag2 import Reader, Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    with Reader(tmp_path / "rec") as rd, Writer(tmp_path / "cut", version=9) as wr:
        out = {c.id: wr.add_connection(c.topic, c.msgtype, typestore=ts) for c in rd.connections
               if c.topic != "/tf_static"}
        for c, stamp, raw in rd.messages():
            if c.id in out:
                wr.write(out[c.id], stamp, raw)
    with pytest.raises(DataError) as exc:
        read_pose_stream({"file": "cut", "format": "bag", "topic": "/tf", "parent_frame": "base",
                          "child_frame": "tool0"}, tmp_path)
    msg = str(exc.value)
    assert "\n" not in msg
    assert ("no transform between 'base' and 'tool0' (no chain: missing a transform joining {base, link1} to "
            "{link2, tool0}); the bag's transforms: base->link1, link2->tool0") in msg
    with pytest.raises(DataError, match=r"'camera' in no transform\); the bag's transforms: base->link1"):
        read_pose_stream({"file": "rec", "format": "bag", "topic": "/tf", "parent_frame": "base",
                          "child_frame": "camera"}, tmp_path)
    with pytest.raises(DataError, match=r"the chain link1 -> link2 has only static transforms"):
        read_pose_stream({"file": "rec", "format": "bag", "topic": "/tf", "parent_frame": "link1",
                          "child_frame": "link2"}, tmp_path)


def test_a_chain_bag_pairs_with_the_camera_stream(tmp_path):
    s = _bag(tmp_path)
    r = _read(tmp_path, "base", "tool0")
    c = read_pose_stream({"file": "rec", "format": "bag", "topic": "/target_pose"}, tmp_path)
    p = pair_streams(r, c, s.setup, n_keyframes=40)
    assert abs(p.offset_s - s.offset_s) < 1e-3
