"""Configs and published references of the public datasets in ``../shared/datasets`` (never copied into the repo).

Each entry gives the dataset folder (relative to ``../shared/datasets``), a config (paths relative to that folder)
and, where the dataset publishes one, the reference hand-eye transform quoted in its ``SOURCE.md``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

DATASETS_DIR = Path(__file__).resolve().parents[1] / ".." / "shared" / "datasets"

VISP_EIH_EMC = np.array(
    [
        [-0.01100860563, -0.9999153181, 0.006940255266, 0.05771480338],
        [0.9999285371, -0.01097586361, 0.004738265792, -0.03392606387],
        [-0.004661689251, 0.006991920994, 0.9999646902, -0.04227445451],
        [0, 0, 0, 1],
    ]
)
VISP_2023_EMC = np.array(
    [
        [0.9997661247, -0.02056658567, 0.006686659472, -0.03609519439],
        [0.02054910044, 0.9997852711, 0.002673221616, -0.05872368236],
        [-0.006740202695, -0.002535191578, 0.9999740709, 0.03030957892],
        [0, 0, 0, 1],
    ]
)
VISP_ETH_RMC = np.array(
    [
        [-0.01610494501, -0.1392259042, -0.9901296775, 0.9540358034],
        [0.9998441996, -0.009398452743, -0.01494140425, -0.05123574465],
        [-0.007225456468, -0.9902160455, 0.1393555743, 0.4762201018],
        [0, 0, 0, 1],
    ]
)


def _franka_reference() -> np.ndarray:
    from scipy.spatial.transform import Rotation

    T = np.eye(4)
    T[:3, :3] = Rotation.from_quat([-0.01298, -0.01437, 0.71736, 0.69643]).as_matrix()  # x, y, z, w
    T[:3, 3] = [0.04889, 0.00826, -0.03861]
    return T


_VISP_EIH = "visp-franka/apps/calibration/hand-eye/data-eye-in-hand"
_VISP_ETH = "visp-franka/apps/calibration/hand-eye/data-eye-to-hand"
_VISP_2023 = "visp-franka/visp-2023-tutorial-snapshot/tutorial/calibration"

#: name -> (folder, config, reference X or None, expected number of images)
DATASETS: dict[str, tuple[str, dict, np.ndarray | None, int]] = {
    "visp_eye_in_hand": (
        _VISP_EIH,
        {
            "setup": "eye_in_hand",
            "images": "franka_image-*.png",
            "target": {"type": "chessboard", "cols": 9, "rows": 6, "square": 0.0236},
            "camera": {"intrinsics": "franka_camera.xml"},
            "robot_poses": {"files": "franka_pose_rPe_*.yaml", "format": "pose_vector_yaml"},
        },
        VISP_EIH_EMC,
        8,
    ),
    "visp_2023_eye_in_hand": (
        _VISP_2023,
        {
            "setup": "eye_in_hand",
            "images": "image-*.png",
            "target": {"type": "chessboard", "cols": 9, "rows": 6, "square": 0.0262},
            "camera": {"intrinsics": "camera.xml"},
            "robot_poses": {"files": "pose_fPe_*.yaml", "format": "pose_vector_yaml"},
        },
        VISP_2023_EMC,
        8,
    ),
    "visp_eye_to_hand": (
        _VISP_ETH,
        {
            "setup": "eye_to_hand",
            "images": "franka_image-*.png",
            "target": {"type": "apriltag", "marker": 0.048, "dictionary": "tag36h11", "tag_id": 10},
            "camera": {"intrinsics": "franka_camera.xml"},
            "robot_poses": {"files": "franka_pose_rPe_*.yaml", "format": "pose_vector_yaml"},
        },
        VISP_ETH_RMC,
        8,
    ),
    "franka_charuco": (
        "franka-charuco-kvasios",
        {
            "setup": "eye_in_hand",
            "images": "data/captured-data/pose_*/image.png",
            "target": {"type": "charuco", "cols": 5, "rows": 7, "square": 0.034, "marker": 0.028,
                       "dictionary": "DICT_6X6_250"},
            "camera": {"intrinsics": "data/captured-data/pose_00/data.json"},
            "robot_poses": {"files": "data/captured-data/pose_*/data.json", "format": "matrix", "json_key": "O_T_EE"},
            # the controller recorded the joint angles with each pose: the refinement estimates the arm's offsets
            "joints": {"model": "panda", "files": "data/captured-data/pose_*/data.json", "json_key": "joint_pose"},
        },
        _franka_reference(),
        12,
    ),
    "pumpkin": (
        "pumpkin-eih-chessboard/examples",
        {
            "setup": "eye_in_hand",
            "images": "eih/*_Color.png",
            "target": {"type": "chessboard", "cols": 9, "rows": 6, "square": 18, "length_unit": "mm"},
            "camera": {"intrinsics": "camera_parameters.yml"},
            "robot_poses": {"file": "robot_poses.yaml", "format": "xyz_rotvec"},
        },
        None,
        16,
    ),
    "leo038": (
        "leo038-eih-chessboard",
        {
            "setup": "eye_in_hand",
            "images": "collect_data/images*.jpg",
            "target": {"type": "chessboard", "cols": 11, "rows": 8, "square": 0.035},
            "robot_poses": {"file": "collect_data/poses.txt", "format": "xyz_euler", "euler": "xyz"},
        },
        None,
        20,
    ),
}


def dataset_config(name: str, tmp_path: Path, top: dict | None = None, **target_overrides) -> Path:
    """Write the dataset's config with absolute paths into ``tmp_path`` (skips when the datasets are absent).

    ``target_overrides`` replace keys of the ``target`` block (for example ``square=0.02``), ``top`` top-level keys
    (for example ``{"method": "park"}``).
    """
    import yaml

    folder, cfg, _, _ = DATASETS[name]
    root = (DATASETS_DIR / folder).resolve()
    if not root.is_dir():
        pytest.skip(f"public dataset not available at {root}")
    cfg = {k: (dict(v) if isinstance(v, dict) else v) for k, v in cfg.items()}
    cfg["target"].update(target_overrides)
    cfg.update(top or {})
    cfg["images"] = str(root / cfg["images"])
    if "camera" in cfg:
        cfg["camera"]["intrinsics"] = str(root / cfg["camera"]["intrinsics"])
    for block in ("robot_poses", "joints"):
        rp = cfg.get(block) or {}
        for key in ("file", "files"):
            if key in rp:
                rp[key] = str(root / rp[key])
    tmp_path.mkdir(parents=True, exist_ok=True)
    path = tmp_path / f"{name}.yaml"
    path.write_text(yaml.safe_dump(cfg, sort_keys=False))
    return path
