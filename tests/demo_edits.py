"""Edits of a copy of the shipped demo dataset that the command-line tests make to it (errors users make)."""

from __future__ import annotations

from pathlib import Path


def shift_robot_pose(folder: Path, view: int = 5, dx_m: float = 0.03, dz_m: float = -0.02) -> None:
    """Move one recorded flange position in ``folder/robot_poses.csv`` by (dx, 0, dz) metres in the base frame
    (a pose table out of step with the images): 36 mm by default, a gross error the refinement excludes."""
    poses = folder / "robot_poses.csv"
    lines = poses.read_text().splitlines()
    row = [float(v) for v in lines[view + 1].split(",")]  # line 0 is the header
    row[0] += dx_m
    row[2] += dz_m
    lines[view + 1] = ",".join(repr(v) for v in row)
    poses.write_text("\n".join(lines) + "\n")


def invert_robot_poses(folder: Path) -> None:
    """Rewrite ``folder/robot_poses.csv`` with every pose inverted (T_ee_base instead of T_base_ee), as a controller
    export the other way round."""
    from scipy.spatial.transform import Rotation

    from handeyecal.io.poses import load_poses
    from handeyecal.se3 import invert

    poses = load_poses({"file": str(folder / "robot_poses.csv"), "format": "xyz_quat", "quaternion_order": "wxyz"})
    Ti = invert(poses.T)
    q = Rotation.from_matrix(Ti[:, :3, :3]).as_quat(scalar_first=True)
    rows = ["x,y,z,qw,qx,qy,qz"] + [",".join(f"{v:.12g}" for v in (*t, *qq))
                                    for t, qq in zip(Ti[:, :3, 3], q, strict=True)]
    (folder / "robot_poses.csv").write_text("\n".join(rows) + "\n")
