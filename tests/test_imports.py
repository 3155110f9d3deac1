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
