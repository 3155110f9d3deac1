"""handeyecal: robot hand-eye calibration.

Pose-level API (math core, no OpenCV): :func:`calibrate_poses`, :func:`solve_axxb`, :func:`solve_axyb`.
The image pipeline: :func:`load_config` then :func:`run_calibration` (``handeyecal calibrate`` on the command line).
Conventions for frames, units and parameters: ``docs/conventions.md``.
"""

from __future__ import annotations

from typing import Any

from ._version import __version__
from .errors import (
    ConfigError,
    DataError,
    DegenerateDataError,
    DetectionError,
    HandEyeError,
    InvalidInputError,
    UsageError,
)

# Everything else is imported on first use: ``import handeyecal`` imports no numpy, scipy or OpenCV (the command
# line sets its BLAS thread default before numpy loads, ``handeyecal.cli.main``).
_LAZY = {
    "CameraModel": ("handeyecal.camera", "CameraModel"),
    "HandEyeResult": ("handeyecal.problem", "HandEyeResult"),
    "calibrate_poses": ("handeyecal.problem", "calibrate_poses"),
    "AXXB_METHODS": ("handeyecal.solvers", "AXXB_METHODS"),
    "AXYB_METHODS": ("handeyecal.solvers", "AXYB_METHODS"),
    "solve_axxb": ("handeyecal.solvers", "solve_axxb"),
    "solve_axyb": ("handeyecal.solvers", "solve_axyb"),
    "TargetSpec": ("handeyecal.targets", "TargetSpec"),
    "load_config": ("handeyecal.io.config", "load_config"),
    "run_calibration": ("handeyecal.pipeline", "run_calibration"),
    "write_outputs": ("handeyecal.pipeline", "write_outputs"),
    "load_poses": ("handeyecal.io.poses", "load_poses"),
    "load_intrinsics": ("handeyecal.io.intrinsics", "load_intrinsics"),
    "write_exports": ("handeyecal.export", "write_exports"),
    "refine_reprojection": ("handeyecal.refine", "refine_reprojection"),
    "refine_poses": ("handeyecal.refine", "refine_poses"),
    "CornerObservations": ("handeyecal.refine", "CornerObservations"),
    "diagnose": ("handeyecal.diagnose", "diagnose"),
}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        import importlib

        module, attr = _LAZY[name]
        return getattr(importlib.import_module(module), attr)
    raise AttributeError(f"module 'handeyecal' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY))


__all__ = [
    "AXXB_METHODS",
    "AXYB_METHODS",
    "CameraModel",
    "ConfigError",
    "CornerObservations",
    "DataError",
    "DegenerateDataError",
    "DetectionError",
    "HandEyeError",
    "HandEyeResult",
    "InvalidInputError",
    "TargetSpec",
    "UsageError",
    "__version__",
    "calibrate_poses",
    "diagnose",
    "load_config",
    "load_intrinsics",
    "load_poses",
    "refine_poses",
    "refine_reprojection",
    "run_calibration",
    "solve_axxb",
    "solve_axyb",
    "write_exports",
    "write_outputs",
]
