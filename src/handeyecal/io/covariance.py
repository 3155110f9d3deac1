"""Read the covariance of each tracker pose (the ``target_pose_covariance`` config block).

With ``target_poses`` from an external tracker, its per-measurement uncertainty weights the pose-level adjustment
(:func:`handeyecal.refine.refine_poses`, ``cov_cam``). The layout is ROS's ``geometry_msgs/PoseWithCovariance``:
36 numbers per view, the 6x6 matrix row-major, in the order (x, y, z, rotation about x, rotation about y, rotation
about z), all in the camera frame: the translation error of the target's origin, and the rotation error about the
camera's axes at that origin (``R' = exp(dtheta) R``). Translation variances are in ``length_unit`` squared
(``m`` by default, or ``mm``), rotation variances in rad². One row per view from one text/CSV file (``file``),
or one JSON/YAML file per view (``files`` with ``json_key``: ``pose.covariance`` of a ``ros2 topic echo`` dump).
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

__all__ = ["COVARIANCE_KEYS", "CovarianceSpec", "load_pose_covariances"]

#: Keys of the ``target_pose_covariance`` config block.
COVARIANCE_KEYS = ("file", "files", "json_key", "length_unit")
_LENGTH = {"m": 1.0, "mm": 1e-3}
#: ROS order (x, y, z, rx, ry, rz) -> rotation first (rx, ry, rz, x, y, z), as handeyecal's tangents.
_ROTATION_FIRST = np.array([3, 4, 5, 0, 1, 2])


@dataclass(frozen=True)
class CovarianceSpec:
    """Where the tracker poses' covariances are (the ``target_pose_covariance`` block).

    Parameters
    ----------
    paths : tuple of Path
        One file with a row per view (``one_per_file=False``) or one file per view, in view order.
    one_per_file : bool
    json_key : str or None
    length_unit : {"m", "mm"}
        Unit of the translation; its variances are in this unit squared.
    """

    paths: tuple[Path, ...]
    one_per_file: bool = False
    json_key: str | None = None
    length_unit: str = "m"

    @classmethod
    def from_config(cls, block: Any, base_dir: str | os.PathLike[str]) -> CovarianceSpec:
        """Check a ``target_pose_covariance`` block; paths relative to ``base_dir``.

        Raises
        ------
        ConfigError
            Unknown key, both or neither of ``file``/``files``, a glob matching nothing, an unknown unit.
        """
        name = "target_pose_covariance"
        if not isinstance(block, Mapping):
            raise ConfigError(f"{name}: expected a mapping with 'file' or 'files', got {block!r}")
        check_keys(block, COVARIANCE_KEYS, name)
        paths, one, key = row_files(block, base_dir, name)
        unit = block.get("length_unit", "m")
        if unit not in _LENGTH:
            raise ConfigError(f"{name}.length_unit: expected m or mm, got {unit!r}")
        return cls(paths, one, key, unit)


def load_pose_covariances(spec: CovarianceSpec, n_views: int) -> NDArray[np.float64]:
    """Read every view's covariance and bring it to handeyecal's order and units.

    Parameters
    ----------
    spec : CovarianceSpec
    n_views : int

    Returns
    -------
    ndarray, shape (n_views, 6, 6)
        Covariance of (rotation about the camera axes at the target origin [rad], translation of the target origin
        in the camera frame [m]): rotation first, rad², rad·m, m² (the "decoupled" error of
        :func:`handeyecal.refine.posegraph.decoupled_covariance`; :func:`handeyecal.refine.posegraph.left_covariance`
        turns it into the left tangent ``refine_poses`` takes).

    Raises
    ------
    DataError
        A row that is not 36 numbers, a matrix that is not symmetric or not positive definite (file and line
        named), a row count other than ``n_views``.
    """
    rows, sources = read_rows(spec.paths, spec.one_per_file, spec.json_key, 36, n_views,
                              "covariance values (6x6, row-major)", "target_pose_covariance")
    cov = rows.reshape(n_views, 6, 6)
    scale = np.abs(cov).max(axis=(1, 2))
    asym = np.abs(cov - np.swapaxes(cov, 1, 2)).max(axis=(1, 2)) / np.where(scale > 0, scale, 1.0)
    if (asym > 1e-6).any():
        i = int(np.argmax(asym > 1e-6))
        raise DataError(f"{sources[i]}: the covariance is not symmetric (relative asymmetry {asym[i]:.2g}); "
                        "expected 36 values row-major, ROS order x y z rx ry rz")
    cov = cov[:, _ROTATION_FIRST][:, :, _ROTATION_FIRST]
    u = np.r_[np.ones(3), np.full(3, _LENGTH[spec.length_unit])]
    cov = 0.5 * (cov + np.swapaxes(cov, 1, 2)) * np.outer(u, u)
    for i in range(n_views):
        d = np.sqrt(np.clip(np.diag(cov[i]), 0.0, None))
        ok = d.min() > 0
        if ok:
            ev = np.linalg.eigvalsh(cov[i] / np.outer(d, d))  # correlation matrix: scale-free
            ok = ev.min() > 1e-10
        if not ok:
            raise DataError(f"{sources[i]}: the covariance is not positive definite (a zero or negative variance, "
                            "or correlations that cannot be)")
    return cov
