"""Read the robot's joint angles per view (the ``joints`` config block), for the joint-offset refinement.

One row of J numbers per view, in view order, from one text/CSV file (``file:``; whitespace, commas or semicolons,
``#`` comments, an optional header line) or one JSON/YAML file per view (``files:`` with ``json_key``, e.g.
Franka's ``joint_pose``). Angles in radians unless ``angle_unit: deg``. ``model`` names the arm's nominal
kinematics (:data:`handeyecal.kinematics.ROBOTS`), or ``dh`` gives its Denavit-Hartenberg table (``convention``
standard or modified, ``a``, ``d`` in metres, ``alpha``, optional ``theta_offset`` in radians, optional
``flange_d``). A row that cannot be read is a :class:`~handeyecal.errors.DataError` naming its file and line.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..errors import ConfigError, DataError
from .poses import check_keys
from .rows import read_rows, row_files

__all__ = ["JOINT_KEYS", "JointSpec", "JointTable", "load_joints"]

#: Keys of the ``joints`` config block.
JOINT_KEYS = ("model", "dh", "file", "files", "json_key", "angle_unit")
#: Keys of ``joints.dh``.
DH_KEYS = ("convention", "a", "d", "alpha", "theta_offset", "flange_d")


@dataclass(frozen=True)
class JointSpec:
    """Where the joint angles are (the ``joints`` config block).

    Parameters
    ----------
    model : str
        Built-in arm (``ur5e``, ``ur10e``, ``panda``, ``fr3``), or ``"dh"`` for a table given in the config.
    paths : tuple of Path
        One file with a row per view (``one_per_file=False``) or one file per view, in view order.
    one_per_file : bool
    json_key : str or None
        Key of the joint angles in each JSON/YAML file.
    angle_unit : {"rad", "deg"}
    robot : DHRobot
        The kinematics the offsets refer to (the built-in arm, or the config's table).
    """

    model: str
    paths: tuple[Path, ...]
    one_per_file: bool = False
    json_key: str | None = None
    angle_unit: str = "rad"
    robot: Any = None

    def __post_init__(self) -> None:
        if self.robot is None:
            from ..kinematics import get_robot

            object.__setattr__(self, "robot", get_robot(self.model))

    @classmethod
    def from_config(cls, block: Any, base_dir: str | os.PathLike[str]) -> JointSpec:
        """Check a ``joints`` block; paths relative to ``base_dir``.

        Raises
        ------
        ConfigError
            Unknown key, unknown model, both or neither of ``file``/``files``, a glob matching nothing.
        """
        from ..kinematics import ROBOTS

        if not isinstance(block, Mapping):
            raise ConfigError(f"joints: expected a mapping with 'model' and 'file' or 'files', got {block!r}")
        check_keys(block, JOINT_KEYS, "joints")
        if ("model" in block) == ("dh" in block):
            raise ConfigError("joints: give exactly one of 'model' (a built-in arm) or 'dh' (its DH table)")
        robot = None
        if "dh" in block:
            model, robot = "dh", _dh_robot(block["dh"])
        else:
            model = str(block.get("model", "")).strip().lower()
            revolute = sorted(k for k, r in ROBOTS.items() if not r.has_prismatic)
            if model in ROBOTS and ROBOTS[model].has_prismatic:
                raise ConfigError(
                    f"joints.model: {model} has a prismatic joint; joint-offset and DH calibration support "
                    f"revolute arms only ({', '.join(revolute)}): leave the joints block out (for a SCARA, give "
                    "the height in the prior: block)"
                )
            if model not in ROBOTS:
                raise ConfigError(
                    f"joints.model: expected one of {', '.join(revolute)} (the arm's kinematics), "
                    f"got {block.get('model')!r}; or give its table as joints.dh"
                )
        paths, one, key = row_files(block, base_dir, "joints")
        unit = block.get("angle_unit", "rad")
        if unit not in ("rad", "deg"):
            raise ConfigError(f"joints.angle_unit: expected rad or deg, got {unit!r}")
        return cls(model, paths, one, key, unit, robot)


@dataclass(frozen=True)
class JointTable:
    """Joint angles per view.

    Attributes
    ----------
    q : ndarray, shape (N, J)
        Radians.
    sources : tuple of str
        ``file:line`` (or file name) of each row.
    """

    q: NDArray[np.float64]
    sources: tuple[str, ...]

    def __len__(self) -> int:
        return int(self.q.shape[0])


def _dh_robot(block: Any) -> Any:
    """A :class:`~handeyecal.kinematics.DHRobot` from the ``joints.dh`` block."""
    from ..errors import InvalidInputError
    from ..kinematics import DHRobot
    from . import to_float

    if not isinstance(block, Mapping):
        raise ConfigError(f"joints.dh: expected a mapping with keys {', '.join(DH_KEYS)}, got {block!r}")
    check_keys(block, DH_KEYS, "joints.dh")
    for key in ("convention", "a", "d", "alpha"):
        if key not in block:
            raise ConfigError(f"joints.dh.{key}: missing (keys: {', '.join(DH_KEYS)}; metres and radians)")
    vals = {}
    for key in ("a", "d", "alpha", "theta_offset"):
        if key in block:
            v = block[key]
            if isinstance(v, (str, bytes)) or not isinstance(v, (list, tuple)):
                raise ConfigError(f"joints.dh.{key}: expected a list with one number per joint, got {v!r}")
            vals[key] = tuple(to_float(x, f"joints.dh.{key}") for x in v)
    try:
        return DHRobot(name="DH table from the config", convention=str(block["convention"]),
                       flange_d=to_float(block.get("flange_d", 0.0), "joints.dh.flange_d"), **vals)
    except InvalidInputError as exc:
        raise ConfigError(f"joints.dh: {exc}") from None


def load_joints(spec: JointSpec, n_views: int) -> JointTable:
    """Read the joint angles of every view.

    Parameters
    ----------
    spec : JointSpec
    n_views : int
        Number of views (one row each).

    Returns
    -------
    JointTable

    Raises
    ------
    DataError
        A row that is not J numbers (file and line named), a missing key, a row count other than ``n_views``.
    """
    q, sources = read_rows(spec.paths, spec.one_per_file, spec.json_key, spec.robot.n_joints, n_views,
                           "joint angles", "joints")
    if spec.angle_unit == "deg":
        q = np.deg2rad(q)
    elif np.abs(q).max() > 2 * np.pi + 1e-6:
        k = int(np.argmax(np.abs(q).max(axis=1)))
        raise DataError(
            f"{sources[k]}: joint angle {np.abs(q[k]).max():.4g} is beyond 2 pi; are the angles in degrees? "
            "(set joints.angle_unit: deg)"
        )
    return JointTable(q, tuple(sources))
