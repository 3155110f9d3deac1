"""Import costs that the command pays on every run stay out: numpy for ``import handeyecal``, ``scipy.stats``
(about 0.5 s) for the whole pipeline; every public name still resolves."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import handeyecal

SRC = str(Path(__file__).resolve().parents[1] / "src")


def _modules_after(code: str) -> set[str]:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([SRC, os.environ.get("PYTHONPATH", "")])}
    out = subprocess.run([sys.executable, "-c", code + "\nimport sys; print('\\n'.join(sys.modules))"],
                         capture_output=True, text=True, check=True, env=env).stdout
    return set(out.split())


def test_import_handeyecal_loads_no_numpy():
    assert "numpy" not in _modules_after("import handeyecal")


def test_the_pipeline_imports_no_scipy_stats():
    mods = _modules_after("import handeyecal.pipeline, handeyecal.diagnose, handeyecal.export, handeyecal.report")
    assert "scipy.stats" not in mods
    assert "matplotlib" not in mods  # the report's figures import it when they are drawn


def test_every_public_name_resolves():
    for name in handeyecal.__all__:
        assert getattr(handeyecal, name) is not None, name


def test_planning_imports_no_opencv():
    """The planner is math: sampling, kinematics and Fisher information, no OpenCV (docs/conventions.md)."""
    code = (
        "import numpy as np\n"
        "from handeyecal.camera import CameraModel\n"
        "from handeyecal.kinematics import get_robot\n"
        "from handeyecal.plan import PlanSetup, plan_poses\n"
        "from handeyecal.se3 import make_transform, so3_exp\n"
        "from handeyecal.targets import TargetSpec\n"
        "cam = CameraModel(np.array([[800.0, 0, 640], [0, 800, 480], [0, 0, 1]]), np.zeros(5), 1280, 960)\n"
        "X = make_transform(so3_exp([0, 0, 0.3]), [0.035, -0.03, 0.055])\n"
        "Y = make_transform(so3_exp([np.pi, 0, 0]), [-0.6, 0.1, -0.05])\n"
        "ps = PlanSetup('eye_in_hand', cam, TargetSpec('chessboard', cols=9, rows=6, square=0.025), X, Y,\n"
        "               robot=get_robot('ur5e'), distance_m=(0.35, 0.6), n_candidates=80)\n"
        "plan_poses(ps, 4)"
    )
    mods = _modules_after(code)
    assert "cv2" not in mods and "matplotlib" not in mods


def test_rosbags_is_imported_only_to_read_or_write_a_bag():
    mods = _modules_after("import handeyecal.pipeline, handeyecal.streams, handeyecal.simulate.streams, "
                          "handeyecal.streams.reader, handeyecal.io.config")
    assert not any(m == "rosbags" or m.startswith("rosbags.") for m in mods)


def test_the_calibrate_command_line_does_not_import_the_simulator():
    """``simulate``'s options come from ``handeyecal.simulate.dataset``: only that command imports it to parse."""
    parse = "from handeyecal import cli\ncli._parser({argv!r}).parse_args({argv!r})"
    mods = _modules_after(parse.format(argv=["calibrate", "c.yaml", "--out", "o"]))
    assert "handeyecal.simulate.dataset" not in mods and "numpy" not in mods
    assert "handeyecal.simulate.dataset" in _modules_after(parse.format(argv=["simulate", "--out", "o"]))
