"""Simulators with exact ground truth: pose-level scenes and rendered image datasets.

- :func:`simulate_poses` makes seeded hand-eye scenes for both setups with ground-truth X and Y, realistic look-at
  robot motions, and noise models for the robot (flange pose noise, outliers) and the camera (anisotropic target
  pose noise, depth dominant).
- :func:`simulate_dataset` renders images of any target type through an exact camera model
  (:mod:`~handeyecal.simulate.render`, :mod:`~handeyecal.simulate.texture`), optionally with a 6-axis arm's
  kinematics (:mod:`~handeyecal.simulate.robot`), and writes a dataset folder with its ground truth
  (:mod:`~handeyecal.simulate.dataset`); :func:`ensure_demo_dataset` gives the demo dataset.

Conventions: ``docs/conventions.md``.
"""

from __future__ import annotations

from .dataset import (
    DEMO_SETTINGS,
    GroundTruth,
    SimulatedDataset,
    add_simulate_arguments,
    default_camera,
    default_target,
    demo_dataset_path,
    ensure_demo_dataset,
    noise_preset,
    read_ground_truth,
    render_dataset,
    render_demo_dataset,
    run_simulate,
    simulate_dataset,
    write_dataset,
    write_pose_dataset,
)
from .poses import LOW_DOF_ROBOTS, NoiseModel, PoseDataset, PoseScene, make_lowdof_scene, make_scene, simulate_poses
from .render import ImageModel, Renderer, render_reflectance
from .robot import UR5E, UR10E, DHRobot, KinematicErrors, get_robot
from .texture import TargetTexture, make_texture

__all__ = [
    "DEMO_SETTINGS",
    "LOW_DOF_ROBOTS",
    "UR5E",
    "UR10E",
    "DHRobot",
    "GroundTruth",
    "ImageModel",
    "KinematicErrors",
    "NoiseModel",
    "PoseDataset",
    "PoseScene",
    "Renderer",
    "SimulatedDataset",
    "TargetTexture",
    "add_simulate_arguments",
    "default_camera",
    "default_target",
    "demo_dataset_path",
    "ensure_demo_dataset",
    "get_robot",
    "make_lowdof_scene",
    "make_scene",
    "make_texture",
    "noise_preset",
    "read_ground_truth",
    "render_dataset",
    "render_demo_dataset",
    "render_reflectance",
    "run_simulate",
    "simulate_dataset",
    "simulate_poses",
    "write_dataset",
    "write_pose_dataset",
]
