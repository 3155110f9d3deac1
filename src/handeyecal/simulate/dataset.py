"""Rendered hand-eye datasets with exact ground truth, written as folders the pipeline reads as they are.

:func:`simulate_dataset` plans views, renders them and writes::

    out_dir/
      images/view_00.png ...      8-bit grayscale PNG, one per view
      robot_poses.csv             reported T_base_ee per image (default x,y,z,qw,qx,qy,qz, metres, header row)
      robot_joints.csv            reported joint angles, radians (robot model only)
      intrinsics.yaml             OpenCV FileStorage: camera_matrix, distortion_coefficients, image size
      config.yaml                 the dataset config (setup, images, target, camera, robot_poses, method)
      ground_truth.json           X, Y, every view's true and reported poses, true corner pixels, failures, settings

Views (``docs/conventions.md`` for frames):

- look-at poses on a cap around the target (:func:`handeyecal.simulate.poses.make_scene`), or the same poses
  reached by a 6-axis arm (``robot="ur5e"``): each is solved by inverse kinematics and the truth is the forward
  kinematics of the joints found, so poses are ones the arm can take;
- kept only when the whole sheet is in the image and its features are large enough to detect; a configurable
  number are then made *realistic failures* (motion blur, the target partly out of frame, defocus), recorded in
  the ground truth with the reason, as a real session loses a view or two.

Robot-side errors: pose noise and outliers of a :class:`~handeyecal.simulate.poses.NoiseModel` (its camera-side
fields do not apply: the camera side is measured from the images), plus, with a robot model, joint encoder noise
through the kinematics and systematic DH errors (:class:`~handeyecal.simulate.robot.KinematicErrors`).

Everything is seeded: the same arguments and seed give byte-identical images and JSON.
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import shutil
import tempfile
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from .._version import __version__
from ..camera import CameraModel
from ..errors import ConfigError, InvalidInputError, UsageError
from ..se3 import invert, make_transform, so3_exp, transform_points
from ..targets import TAG_TYPES, TARGET_TYPES, TargetSpec
from .poses import NoiseModel, PoseDataset, PoseScene, apply_outliers, look_at, make_scene, perturb_robot
from .render import ImageModel, Renderer, make_background
from .robot import DHRobot, KinematicErrors, get_robot, solve_configurations
from .texture import make_texture

Array = NDArray[np.float64]

__all__ = [
    "DEMO_SETTINGS",
    "FAILURE_KINDS",
    "POSE_FORMATS",
    "GroundTruth",
    "SimulatedDataset",
    "add_simulate_arguments",
    "default_camera",
    "default_target",
    "demo_dataset_path",
    "ensure_demo_dataset",
    "noise_preset",
    "read_ground_truth",
    "render_dataset",
    "render_demo_dataset",
    "run_simulate",
    "simulate_dataset",
    "write_dataset",
    "write_pose_dataset",
]

GROUND_TRUTH_FORMAT = "handeyecal-simulated-dataset/1"
FAILURE_KINDS = ("motion_blur", "out_of_frame", "defocus")
POSE_FORMATS = ("xyz_quat", "xyz_rotvec", "xyz_euler", "matrix")
DISTORTIONS = ("none", "modest", "strong", "fisheye")
TARGET_CHOICES = (*TARGET_TYPES, "circles_asymmetric")
NOISE_PRESETS = ("none", "low", "realistic", "high")


# ----------------------------------------------------------------------------------------------------------------
# presets
# ----------------------------------------------------------------------------------------------------------------
def default_camera(
    width: int = 1280, height: int = 960, distortion: str = "modest", hfov_deg: float = 65.0
) -> CameraModel:
    """A typical industrial camera: square pixels, principal point near the centre, OpenCV distortion.

    Parameters
    ----------
    width, height : int
        Image size, pixels.
    distortion : {"none", "modest", "strong", "fisheye"}
        ``modest``: k1 = -0.12, k2 = 0.06 and a little tangential distortion (a 6-8 mm C-mount lens);
        ``strong``: k1 = -0.3, k2 = 0.12, k3 = -0.02; ``fisheye``: OpenCV's fisheye model with a 120 deg field.
    hfov_deg : float
        Horizontal field of view of the pinhole models, degrees.
    """
    if distortion not in DISTORTIONS:
        raise ConfigError(f"distortion: expected one of {', '.join(DISTORTIONS)}, got {distortion!r}")
    if width < 64 or height < 48:
        raise ConfigError(f"image size: expected at least 64 x 48 pixels, got {width} x {height}")
    if distortion == "fisheye":
        f = 0.5 * width / np.deg2rad(60.0)  # equidistant: r = f * theta, 60 deg at the image's side
        K = np.array([[f, 0.0, (width - 1) / 2 + 1.7], [0.0, f, (height - 1) / 2 - 2.3], [0.0, 0.0, 1.0]])
        return CameraModel(K, np.array([0.02, -0.01, 0.003, -0.001]), width, height, model="fisheye")
    f = 0.5 * width / np.tan(np.deg2rad(hfov_deg) / 2)
    K = np.array([[f, 0.0, (width - 1) / 2 + 0.013 * width], [0.0, f * 1.0008, (height - 1) / 2 - 0.009 * height],
                  [0.0, 0.0, 1.0]])
    dist = {
        "none": np.zeros(5),
        "modest": np.array([-0.12, 0.06, 0.0008, -0.0005, 0.0]),
        "strong": np.array([-0.3, 0.12, 0.001, 0.0007, -0.02]),
    }[distortion]
    return CameraModel(K, dist, width, height)


def default_target(kind: str = "chessboard") -> TargetSpec:
    """A common printed target of each type (sizes of A4/A3 prints).

    ``chessboard`` 9 x 6 inner corners, 25 mm; ``charuco`` 8 x 6 squares of 30 mm, 22 mm DICT_6X6_250 markers;
    ``apriltag_grid`` 6 x 4 tag36h11 tags of 30 mm, spacing 0.3; ``apriltag`` one 80 mm tag36h11, id 0;
    ``circles`` 7 x 5, 30 mm apart, 15 mm diameter; ``circles_asymmetric`` OpenCV's 4 x 11, 18 mm, 12 mm diameter.
    """
    presets = {
        "chessboard": TargetSpec("chessboard", cols=9, rows=6, square=0.025),
        "charuco": TargetSpec("charuco", cols=8, rows=6, square=0.03, marker=0.022, dictionary="DICT_6X6_250"),
        "apriltag_grid": TargetSpec("apriltag_grid", cols=6, rows=4, marker=0.03, spacing=0.3, dictionary="tag36h11"),
        "apriltag": TargetSpec("apriltag", marker=0.08, dictionary="tag36h11", tag_id=0),
        "circles": TargetSpec("circles", cols=7, rows=5, square=0.03, marker=0.015),
        "circles_asymmetric": TargetSpec("circles", cols=4, rows=11, square=0.018, marker=0.012, asymmetric=True),
    }
    if kind not in presets:
        raise ConfigError(f"target: expected one of {', '.join(presets)}, got {kind!r}")
    return presets[kind]


def noise_preset(name: str) -> NoiseModel:
    """Robot-side noise presets: ``none``; ``low`` (0.01 deg, 0.05 mm); ``realistic`` (0.02 deg, 0.15 mm, a
    well-kept industrial arm's reported-pose noise); ``high`` (0.1 deg, 1 mm and 10 % outlier poses)."""
    presets = {
        "none": NoiseModel(),
        "low": NoiseModel(robot_rot_deg=0.01, robot_trans_mm=0.05),
        "realistic": NoiseModel(robot_rot_deg=0.02, robot_trans_mm=0.15),
        "high": NoiseModel(robot_rot_deg=0.1, robot_trans_mm=1.0, outlier_fraction=0.1),
    }
    if name not in presets:
        raise ConfigError(f"noise: expected one of {', '.join(presets)}, got {name!r}")
    return presets[name]


# ----------------------------------------------------------------------------------------------------------------
# results
# ----------------------------------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class SimulatedDataset:
    """A rendered dataset in memory (and, after :func:`write_dataset`, on disk).

    Attributes
    ----------
    scene : PoseScene
        True X, Y, ``T_base_ee`` (N, 4, 4) and ``T_cam_target`` (N, 4, 4), metres.
    T_base_ee_reported : ndarray, shape (N, 4, 4)
        The flange poses the robot reports (with the robot-side errors).
    images : list of ndarray, each (H, W) uint8
    camera : CameraModel
    target : TargetSpec
    point_ids : list of ndarray of int, each (M_i,)
        Ids (indices into ``target.object_points()``) of the target points inside each image.
    point_uv : list of ndarray, each (M_i, 2)
        Their exact pixel positions (``camera.project``), OpenCV's pixel-centre convention.
    failures : dict of int to dict
        Views made realistic failures: ``{"reason": ..., "detail": ..., "expected_detection": ...}``, reason
        ``motion_blur``, ``out_of_frame`` or ``defocus``; expected_detection ``none``, ``partial`` (boards
        detectable in part: ChArUco, AprilTag grids) or ``none_or_degraded`` (a detector may still return points,
        displaced by the blur: only residual checks can reject the view).
    outliers : ndarray of bool, shape (N,)
        Views whose reported robot pose is an outlier.
    q_true, q_reported : ndarray, shape (N, J) or None
        Joint angles of the robot model, radians.
    settings : dict
        Everything needed to reproduce the dataset (JSON-ready).
    path : Path or None
        The folder, once written.
    """

    scene: PoseScene
    T_base_ee_reported: Array
    images: list[NDArray[np.uint8]]
    camera: CameraModel
    target: TargetSpec
    point_ids: list[NDArray[np.int64]]
    point_uv: list[Array]
    failures: dict[int, dict[str, Any]]
    outliers: NDArray[np.bool_]
    q_true: Array | None
    q_reported: Array | None
    settings: dict[str, Any] = field(default_factory=dict)
    path: Path | None = None

    @property
    def n_views(self) -> int:
        """Number of views N (failures included)."""
        return self.scene.n_views


@dataclass(frozen=True, eq=False)
class GroundTruth:
    """The ground truth of a written dataset, read back from ``ground_truth.json`` (see :func:`read_ground_truth`).

    Attributes
    ----------
    setup : str
    X_name, Y_name : str
        ``"T_ee_cam"`` / ``"T_base_target"`` (eye-in-hand) or ``"T_base_cam"`` / ``"T_ee_target"``.
    X, Y : ndarray, shape (4, 4)
    T_base_ee_true, T_base_ee_reported, T_cam_target_true : ndarray, shape (N, 4, 4)
    images : list of str
        Image paths relative to the dataset folder.
    point_ids : list of ndarray of int
    point_uv : list of ndarray, each (M_i, 2)
    failures : dict of int to dict
    outliers : ndarray of bool, shape (N,)
    camera : CameraModel
    target : TargetSpec
    raw : dict
        The whole JSON document.
    """

    setup: str
    X_name: str
    Y_name: str
    X: Array
    Y: Array
    T_base_ee_true: Array
    T_base_ee_reported: Array
    T_cam_target_true: Array
    images: list[str]
    point_ids: list[NDArray[np.int64]]
    point_uv: list[Array]
    failures: dict[int, dict[str, Any]]
    outliers: NDArray[np.bool_]
    camera: CameraModel
    target: TargetSpec
    raw: dict[str, Any]

    @property
    def usable(self) -> NDArray[np.bool_]:
        """Views that are not realistic failures, shape (N,)."""
        ok = np.ones(len(self.images), bool)
        ok[list(self.failures)] = False
        return ok


# ----------------------------------------------------------------------------------------------------------------
# view planning
# ----------------------------------------------------------------------------------------------------------------
def _target_center(target: TargetSpec) -> Array:
    x0, y0, x1, y1 = target.extent()
    return np.array([(x0 + x1) / 2, (y0 + y1) / 2, 0.0])


def _default_distances(camera: CameraModel, target: TargetSpec) -> tuple[float, float]:
    """Distances (metres) at which the target's sheet spans about 85 % to 45 % of the image's shorter side."""
    tex = make_texture(target)
    x0, y0, x1, y1 = tex.sheet
    size = max(x1 - x0, y1 - y0)
    f = float(np.sqrt(camera.K[0, 0] * camera.K[1, 1]))
    if camera.model == "fisheye":
        f *= 0.8
    short = min(camera.width, camera.height)
    return (f * size / (0.85 * short), f * size / (0.45 * short))


def _feature_px(target: TargetSpec, uv: Array) -> float:
    """Smallest projected feature, pixels: the distance between neighbouring grid points (square side, circle
    spacing) or, for tags, half the tag's side (12 px is then 3 px per bit cell of an 8-cell tag36h11)."""
    if target.type in TAG_TYPES:
        quads = uv.reshape(-1, 4, 2)
        return float(np.linalg.norm(quads - np.roll(quads, 1, axis=1), axis=-1).min() / 2.0)
    cols = int(target.cols) - (1 if target.type == "charuco" else 0)
    grid = uv.reshape(-1, cols, 2)
    dx = np.linalg.norm(np.diff(grid, axis=1), axis=-1).min() if cols > 1 else np.inf
    dy = np.linalg.norm(np.diff(grid, axis=0), axis=-1).min() if grid.shape[0] > 1 else np.inf
    return float(min(dx, dy))


def _view_is_good(camera: CameraModel, target: TargetSpec, T_cam_target: Array, *, min_feature_px: float,
                  max_view_angle_deg: float) -> bool:
    """The whole sheet is in the image, in front of the camera, seen at a moderate angle, with detectable features."""
    tex = make_texture(target)
    p_cam = transform_points(T_cam_target, tex.sheet_outline(32))
    if np.any(p_cam[:, 2] <= 0.05):
        return False
    uv_sheet = camera.project(p_cam)
    W, H = camera.width, camera.height
    margin = 2.0
    if not (np.all(uv_sheet[:, 0] >= margin) and np.all(uv_sheet[:, 0] <= W - 1 - margin)
            and np.all(uv_sheet[:, 1] >= margin) and np.all(uv_sheet[:, 1] <= H - 1 - margin)):
        return False
    if camera.model == "pinhole" and np.any(camera.dist):
        # outside the distortion polynomial's monotonic range, projection folds back into the image: reject
        xy = p_cam[:, :2] / p_cam[:, 2:]
        from .render import ray_grid

        if np.hypot(xy[:, 0], xy[:, 1]).max() > ray_grid(camera).max_radius:
            return False
    centre = transform_points(T_cam_target, _target_center(target)[None])[0]
    normal = T_cam_target[:3, 2]
    cos_view = abs(float(normal @ centre)) / float(np.linalg.norm(centre))
    if cos_view < np.cos(np.deg2rad(max_view_angle_deg)) or float(normal @ T_cam_target[:3, 3]) <= 0:
        return False
    uv = camera.project(transform_points(T_cam_target, target.object_points()))
    return _feature_px(target, uv) >= min_feature_px


def _robot_placement(setup: str, target: TargetSpec, robot: DHRobot, rng: np.random.Generator,
                     distance_m: tuple[float, float] = (0.35, 0.6)) -> tuple[Array, Array]:
    """Ground-truth X and Y where the arm can reach the views (UR-style base frame, home pose reaching to -x; a
    SCARA: the target on a table below it, or the camera looking up at it, at the mid-stroke height for the middle
    of ``distance_m``)."""
    c = _target_center(target)
    home = robot.fk(np.array(robot.q_home))
    p_home = home[:3, 3]
    if robot.n_joints < 6:  # a SCARA: flange z down, every rotation about the base z
        mid = float(np.mean(distance_m))
        if setup == "eye_in_hand":  # camera looking along the flange z (down), a few cm off its axis
            X = make_transform(so3_exp([0.0, 0.0, rng.uniform(-np.pi, np.pi)])
                               @ so3_exp(rng.normal(scale=np.deg2rad(3.0), size=3)),
                               rng.normal([0.04, -0.02, 0.08], [0.01, 0.01, 0.005]))
            R_y = so3_exp([np.pi, 0.0, 0.0]) @ so3_exp([0.0, 0.0, rng.uniform(-np.pi, np.pi)])  # face up
            height = p_home[2] - X[2, 3] - mid  # the flange z points down: the camera is X_tz below the flange
            p = np.array([p_home[0], p_home[1], height]) + np.r_[rng.normal(scale=0.02, size=2), 0.0]
            return X, make_transform(R_y, p - R_y @ c)
        R_y = so3_exp([np.pi, 0.0, 0.0]) @ so3_exp([0.0, 0.0, rng.uniform(-np.pi, np.pi)])  # target under it
        Y = make_transform(R_y, np.array([0.0, 0.0, 0.06]) - R_y @ c)
        X = make_transform(so3_exp([0.0, 0.0, rng.uniform(-np.pi, np.pi)])  # camera below, looking up
                           @ so3_exp(rng.normal(scale=np.deg2rad(2.0), size=3)),
                           np.array([p_home[0], p_home[1], p_home[2] - 0.06 - mid]) + rng.normal(scale=0.01, size=3))
        return X, Y
    if setup == "eye_in_hand":
        X = make_transform(  # camera a few cm off the flange axis, looking along the flange z, turned in roll
            so3_exp([0.0, 0.0, rng.uniform(-np.pi, np.pi)]) @ so3_exp(rng.normal(scale=np.deg2rad(4.0), size=3)),
            rng.normal([0.035, -0.03, 0.055], 0.01),
        )
        R_y = so3_exp([np.pi, 0.0, 0.0]) @ so3_exp([0.0, 0.0, rng.uniform(-np.pi, np.pi)])  # face up, z down
        p = np.array([1.25 * p_home[0], p_home[1], 0.0]) + np.r_[rng.normal(scale=0.03, size=2), 0.0]
        Y = make_transform(R_y, p - R_y @ c)
        return X, Y
    # eye-to-hand: camera on a tripod beyond the workspace, looking down at it; target held on the flange, face out
    eye = np.array([2.0 * p_home[0], p_home[1], 0.85]) + rng.normal(scale=0.03, size=3)
    aim = np.array([p_home[0], p_home[1], 0.3])
    X = look_at(eye, aim, np.array([0.0, 0.0, 1.0]), roll=float(rng.uniform(-0.1, 0.1)))
    R_y = so3_exp([np.pi, 0.0, 0.0]) @ so3_exp([0.0, 0.0, rng.uniform(-np.pi, np.pi)])  # target z = -flange z
    Y = make_transform(R_y, np.array([0.0, 0.0, 0.03]) - R_y @ c)  # printed face 3 cm in front of the flange
    return X, Y


def _nominal_configuration(robot: DHRobot, T_goal: Array, rng: np.random.Generator) -> Array:
    """A joint configuration near which the arm reaches a typical pose of the session."""
    seeds = [np.array(robot.q_home)]
    if robot.n_joints == 6:
        seeds.append(np.array([0.0, -1.3, 1.6, -1.9, 1.57, 0.0]))
        seeds.append(np.array([0.0, -1.2, 1.4, 0.6, 1.57, 0.0]))
        seeds.append(np.array([0.0, -1.3, 1.6, -0.3, -1.57, 0.0]))
    for s in seeds:
        views = solve_configurations(robot, T_goal[None], s, rng=rng)
        if views.ok[0]:
            return views.q[0]
    return seeds[0]


def _plan_views(
    setup: str,
    n_views: int,
    camera: CameraModel,
    target: TargetSpec,
    rng: np.random.Generator,
    *,
    robot: DHRobot | None,
    distance_m: tuple[float, float],
    tilt_max_deg: float,
    roll_max_deg: float,
    min_feature_px: float,
    X: Array | None,
    Y: Array | None,
    motion: str = "arm",
    wobble_deg: float = 0.0,
) -> tuple[PoseScene, Array | None]:
    """Good views (and joint configurations with a robot): candidates from make_scene, filtered."""
    center = tuple(float(v) for v in _target_center(target))
    if robot is not None and (X is None or Y is None):
        Xd, Yd = _robot_placement(setup, target, robot, rng, distance_m)
        X = Xd if X is None else X
        Y = Yd if Y is None else Y
    kept_cam: list[Array] = []
    kept_ee: list[Array] = []
    kept_q: list[Array] = []
    q_nominal = None
    for _attempt in range(40):
        batch = max(2 * (n_views - len(kept_cam)), 8)
        sc = make_scene(setup, batch, rng=rng, distance_m=distance_m, tilt_max_deg=tilt_max_deg,
                        roll_max_deg=roll_max_deg, target_center=center, aim_jitter_m=0.1 * (distance_m[0]),
                        X=X, Y=Y, robot=motion, wobble_deg=wobble_deg)
        X, Y = sc.X, sc.Y
        good = [i for i in range(batch) if _view_is_good(camera, target, sc.T_cam_target[i],
                                                         min_feature_px=min_feature_px, max_view_angle_deg=60.0)]
        if robot is None:
            for i in good:
                kept_cam.append(sc.T_cam_target[i])
                kept_ee.append(sc.T_base_ee[i])
        elif good:
            if q_nominal is None:
                q_nominal = _nominal_configuration(robot, sc.T_base_ee[good[0]], rng)
            views = solve_configurations(robot, sc.T_base_ee[good], q_nominal, rng=rng)
            for k in range(len(good)):
                if not views.ok[k]:
                    continue
                T_base_ee = robot.fk(views.q[k])  # the truth is what the joints give
                T_cam_target = (invert(X) @ invert(T_base_ee) @ Y if setup == "eye_in_hand"
                                else invert(X) @ T_base_ee @ Y)
                kept_cam.append(T_cam_target)
                kept_ee.append(T_base_ee)
                kept_q.append(views.q[k])
        if len(kept_cam) >= n_views:
            break
    if len(kept_cam) < n_views:
        raise InvalidInputError(
            f"simulate: found only {len(kept_cam)} of {n_views} views with the whole target in the image"
            + (" that the robot can reach" if robot is not None else "")
            + f" (distance {distance_m[0]:.3f}-{distance_m[1]:.3f} m, tilt up to {tilt_max_deg} deg); "
            "widen the distance range, use a smaller target or a wider camera"
        )
    scene = PoseScene(setup=setup, X=np.asarray(X, float), Y=np.asarray(Y, float),
                      T_base_ee=np.stack(kept_ee[:n_views]), T_cam_target=np.stack(kept_cam[:n_views]))
    q = np.stack(kept_q[:n_views]) if robot is not None else None
    return scene, q


#: Corner noise the planner assumes for simulated images, pixels (a conservative figure: the refinement measures
#: about 0.02 px on the default renderer's 640 x 480 images, ``benchmarks/planning.py --closed-loop``).
PLANNED_SIGMA_PX = 0.1


def _height_prior(scene: PoseScene) -> dict[str, Any]:
    """The ``prior:`` block of a SCARA dataset: X's true translation along the base z axis (eye-in-hand the
    flange z, which points along it), the value a user measures once, millimetres (the config's unit)."""
    return {scene.X_name: {"tz_mm": round(float(scene.X[2, 3]) * 1e3, 6)}}


def _planned_views(
    setup: str,
    n_views: int,
    camera: CameraModel,
    target: TargetSpec,
    rng: np.random.Generator,
    *,
    robot: DHRobot | None,
    distance_m: tuple[float, float],
    tilt_max_deg: float,
    min_feature_px: float,
    X: Array | None,
    Y: Array | None,
    noise: NoiseModel,
) -> tuple[PoseScene, Array | None, dict[str, Any]]:
    """The views :func:`handeyecal.plan.plan_poses` chooses for the simulated setup (the true X, Y and arm),
    restricted to views the renderer accepts (:func:`_view_is_good`); with an arm the truth is ``fk(q)``."""
    from ..plan import PlanSetup, plan_poses, predicted_covariance, prior_information

    if robot is not None and (X is None or Y is None):
        Xd, Yd = _robot_placement(setup, target, robot, rng, distance_m)
    elif X is None or Y is None:
        sc = make_scene(setup, 1, rng=rng, distance_m=distance_m, target_center=tuple(_target_center(target)))
        Xd, Yd = sc.X, sc.Y
    X = Xd if X is None else np.asarray(X, float)
    Y = Yd if Y is None else np.asarray(Y, float)

    def renders(C: Array) -> NDArray[np.bool_]:
        return np.array([_view_is_good(camera, target, c, min_feature_px=min_feature_px, max_view_angle_deg=60.0)
                         for c in C])

    priors: tuple = ()
    if robot is not None and robot.n_joints < 6:  # the dataset gives the height (_height_prior): so does the plan
        from ..lowdof import make_priors

        name = "T_ee_cam" if setup == "eye_in_hand" else "T_base_cam"
        priors = make_priors(setup, {name: {"tz": float(X[2, 3])}})
    ps = PlanSetup(setup, camera, target, X, Y, robot=robot, distance_m=tuple(distance_m), priors=priors,
                   max_tilt_deg=min(float(tilt_max_deg), 89.0), sigma_px=PLANNED_SIGMA_PX,
                   sigma_robot=(float(np.deg2rad(noise.robot_rot_deg)), float(noise.robot_trans_mm) * 1e-3),
                   min_feature_px=min_feature_px, margin_px=2.0, view_filter=renders)
    plan = plan_poses(ps, n_views, rng=rng)
    E = robot.fk(plan.q) if robot is not None and plan.q is not None else plan.T_base_ee
    C = invert(X) @ invert(E) @ Y if setup == "eye_in_hand" else invert(X) @ E @ Y
    info = {"n_views": plan.n_views, "criterion": ps.criterion, "sigma_px": ps.sigma_px,
            "sigma_robot": [ps.sigma_robot[0], ps.sigma_robot[1]], "X_name": ps.X_name,
            "predicted_sigma": {"rotation_deg": [float(v) for v in plan.sigma_rotation_deg],
                                "translation_mm": [float(v) if np.isfinite(v) else None
                                                   for v in plan.sigma_translation_mm]},
            "undetermined": plan.undetermined or None}
    if not plan.undetermined:  # (omega, dt) of X: rad, m
        info["covariance_X"] = predicted_covariance(plan.info.sum(axis=0) + prior_information(ps), X).tolist()
    return PoseScene(setup=setup, X=X, Y=Y, T_base_ee=E, T_cam_target=C), plan.q, info


def _visible_count(camera: CameraModel, target: TargetSpec, T_cam_target: Array) -> int:
    p = transform_points(T_cam_target, target.object_points())
    uv = camera.project(p)
    ok = (p[:, 2] > 0) & (uv[:, 0] >= 0) & (uv[:, 0] <= camera.width - 1) & (uv[:, 1] >= 0)
    return int(np.sum(ok & (uv[:, 1] <= camera.height - 1)))


def _out_of_frame_pose(camera: CameraModel, target: TargetSpec, T_cam_target: Array,
                       rng: np.random.Generator) -> Array | None:
    """The view with the camera turned about its centre so that the target's centre sits on the image border
    (about half of the target outside); None if no such turn leaves part of the target in view."""
    from .render import ray_grid

    grid = ray_grid(camera)
    c = transform_points(T_cam_target, _target_center(target)[None])[0]
    H, W = camera.height, camera.width
    n_all = target.object_points().shape[0]
    options = [(0, +1), (0, -1), (1, +1), (1, -1)]  # (image axis: 0 = u, 1 = v; which border)
    for k in rng.permutation(len(options)):
        axis, side = options[k]
        if axis == 0:
            edge = float(grid.x[H // 2, W - 1 if side > 0 else 0])  # normalised x of the border, centre row
            turn = np.arctan2(c[0], c[2]) - np.arctan(edge)  # about the camera's y axis
            R = so3_exp([0.0, turn, 0.0])
        else:
            edge = float(grid.y[H - 1 if side > 0 else 0, W // 2])
            turn = np.arctan2(c[1], c[2]) - np.arctan(edge)  # about the camera's x axis (y towards z)
            R = so3_exp([-turn, 0.0, 0.0])
        T_new = invert(make_transform(R, np.zeros(3))) @ T_cam_target  # T_cam2_target = T_cam2_cam @ T_cam_target
        n_vis = _visible_count(camera, target, T_new)
        if 0 < n_vis < n_all:
            return T_new
    return None


# ----------------------------------------------------------------------------------------------------------------
# the dataset
# ----------------------------------------------------------------------------------------------------------------
def _as_target(target: TargetSpec | str | dict) -> TargetSpec:
    if isinstance(target, TargetSpec):
        return target
    if isinstance(target, str):
        return default_target(target)
    if isinstance(target, dict):
        return TargetSpec(**target)
    raise ConfigError(f"target: expected a TargetSpec, a preset name or a mapping, got {type(target).__name__}")


def render_dataset(
    *,
    setup: str = "eye_in_hand",
    target: TargetSpec | str | dict = "chessboard",
    n_views: int = 15,
    camera: CameraModel | None = None,
    noise: NoiseModel | None = None,
    seed: int = 0,
    robot: DHRobot | str | None = None,
    kinematics: KinematicErrors | None = None,
    image: ImageModel | None = None,
    n_failures: int = 0,
    failure_kinds: tuple[str, ...] = ("motion_blur", "out_of_frame"),
    distance_m: tuple[float, float] | None = None,
    tilt_max_deg: float = 35.0,
    roll_max_deg: float = 90.0,
    min_feature_px: float = 12.0,
    X: Array | None = None,
    Y: Array | None = None,
    motion: str = "arm",
    wobble_deg: float = 0.0,
    planned: bool = False,
) -> SimulatedDataset:
    """Plan, render and perturb a hand-eye dataset in memory (see :func:`simulate_dataset` for the parameters).

    ``motion``: ``"arm"`` (look-at views of a 6-axis arm) or a low-DOF robot's pose set, ``"scara"`` (every
    rotation about the base z; ``wobble_deg`` tilts each flange a little), ``"five_axis"`` or ``"gantry"``
    (:func:`handeyecal.simulate.poses.make_lowdof_scene`); the low-DOF sets have no arm model (``robot`` None),
    except ``robot="scara"`` (the built-in SCARA's kinematics: its pose set, reached by inverse kinematics).

    ``planned``: the robot poses are the output of :func:`handeyecal.plan.plan_poses` for the simulated setup
    (its true X and Y, camera, target, robot or free poses, the noise's sigmas), the planner's candidates also
    passing the renderer's own view checks so that every planned view renders the whole target; the prediction
    (one-sigma of X per axis) is kept in ``settings["plan"]`` (``ground_truth.json``)."""
    if setup not in ("eye_in_hand", "eye_to_hand"):
        raise ConfigError(f"setup: expected eye_in_hand or eye_to_hand, got {setup!r}")
    if int(n_views) < 3:
        raise ConfigError(f"views: a hand-eye dataset needs at least 3 views, got {n_views}")
    if not 0 <= int(n_failures) < int(n_views) - 2:
        raise ConfigError(f"failures: expected 0 to {int(n_views) - 3} (at least 3 usable views), got {n_failures}")
    bad = [k for k in failure_kinds if k not in FAILURE_KINDS]
    if bad or (n_failures and not failure_kinds):
        raise ConfigError(f"failure kinds: expected some of {', '.join(FAILURE_KINDS)}, got {list(failure_kinds)}")
    if not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ConfigError(f"seed: expected a non-negative integer, got {seed!r}")
    n_views, n_failures, seed = int(n_views), int(n_failures), int(seed)
    tgt = _as_target(target)
    camera = camera or default_camera()
    noise = noise or NoiseModel()
    kinematics = kinematics or KinematicErrors()
    image = image or ImageModel()
    nominal = get_robot(robot) if robot is not None else None
    if nominal is None and (kinematics.joint_noise_deg or kinematics.has_systematic):
        raise ConfigError("kinematic errors (joint noise, DH errors) need a robot model: pass robot='ur5e'")
    true_robot = kinematics.true_robot(nominal) if nominal is not None else None
    distance_m = tuple(distance_m) if distance_m is not None else _default_distances(camera, tgt)

    ss = np.random.SeedSequence(seed)
    s_scene, s_robot, s_fail, s_bg, s_img = ss.spawn(5)
    rng_scene = np.random.default_rng(s_scene)
    low_dof_arm = true_robot is not None and true_robot.n_joints < 6
    if low_dof_arm and motion == "arm":
        motion = "scara"  # the SCARA's own pose set (look-at views are out of its reach)
    if motion != "arm" and true_robot is not None and not (low_dof_arm and motion == "scara"):
        raise ConfigError(f"motion {motion}: a pose set without an arm model; leave robot out (or robot scara "
                          "with motion scara)")
    plan_info = None
    if planned:
        if motion != "arm" and not low_dof_arm:
            raise ConfigError(f"planned: plans the poses of an arm (robot ur5e, ur10e, scara) or free poses, not "
                              f"the pose set of motion {motion}")
        scene, q_true, plan_info = _planned_views(setup, n_views, camera, tgt, rng_scene, robot=true_robot,
                                                  distance_m=distance_m, tilt_max_deg=tilt_max_deg,
                                                  min_feature_px=min_feature_px, X=X, Y=Y, noise=noise)
    else:
        scene, q_true = _plan_views(setup, n_views, camera, tgt, rng_scene, robot=true_robot,
                                    distance_m=distance_m, tilt_max_deg=tilt_max_deg, roll_max_deg=roll_max_deg,
                                    min_feature_px=min_feature_px, X=X, Y=Y, motion=motion,
                                    wobble_deg=wobble_deg)

    # realistic failures
    rng_fail = np.random.default_rng(s_fail)
    failures: dict[int, dict[str, Any]] = {}
    motion_px: dict[int, float] = {}
    defocus_px: dict[int, float] = {}
    T_cam_target = scene.T_cam_target.copy()
    T_base_ee = scene.T_base_ee.copy()
    fail_idx = sorted(int(i) for i in rng_fail.choice(np.arange(1, n_views), size=n_failures, replace=False))
    for k, i in enumerate(fail_idx):
        kind = failure_kinds[k % len(failure_kinds)]
        T_new = _out_of_frame_pose(camera, tgt, T_cam_target[i], rng_fail) if kind == "out_of_frame" else None
        if kind == "out_of_frame" and T_new is None:
            kind = "motion_blur"
        if kind == "out_of_frame":
            T_ee_new = scene.Y @ invert(T_new) @ invert(scene.X) if setup == "eye_in_hand" else \
                scene.X @ T_new @ invert(scene.Y)
            if true_robot is not None:
                views = solve_configurations(true_robot, T_ee_new[None], q_true[i], rng=rng_fail)
                if views.ok[0]:
                    q_true[i] = views.q[0]
                    T_ee_new = true_robot.fk(views.q[0])
                    T_new = (invert(scene.X) @ invert(T_ee_new) @ scene.Y if setup == "eye_in_hand"
                             else invert(scene.X) @ T_ee_new @ scene.Y)
                else:
                    kind = "motion_blur"
            if kind == "out_of_frame":
                T_cam_target[i], T_base_ee[i] = T_new, T_ee_new
                partial = tgt.type in ("charuco", "apriltag_grid")
                failures[i] = {"reason": "out_of_frame",
                               "detail": "the camera was pointed off the target: part of it is outside the image",
                               "expected_detection": "partial" if partial else "none"}
        if kind == "motion_blur":
            motion_px[i] = float(rng_fail.uniform(25.0, 45.0))
            failures[i] = {"reason": "motion_blur",
                           "detail": f"the robot was still moving during the exposure: {motion_px[i]:.1f} px "
                                     "linear motion blur",
                           "expected_detection": "none_or_degraded"}
        elif kind == "defocus":  # blur comparable to the target's features: nothing sharp is left to locate
            uv = camera.project(transform_points(T_cam_target[i], tgt.object_points()))
            defocus_px[i] = float(rng_fail.uniform(0.45, 0.6) * _feature_px(tgt, uv))
            failures[i] = {"reason": "defocus",
                           "detail": f"out of focus: Gaussian blur of sigma {defocus_px[i]:.1f} px",
                           "expected_detection": "none"}
    scene = replace(scene, T_base_ee=T_base_ee, T_cam_target=T_cam_target)

    # robot-side errors
    rng_robot = np.random.default_rng(s_robot)
    q_rep = None
    if nominal is not None:
        q_rep = q_true + rng_robot.normal(scale=np.deg2rad(kinematics.joint_noise_deg), size=q_true.shape)
        T_rep = nominal.fk(q_rep)  # the controller's kinematic model, from its encoder readings
    else:
        T_rep = scene.T_base_ee.copy()
    T_rep = perturb_robot(T_rep, noise.robot_rot_deg, noise.robot_trans_mm, rng_robot)
    T_rep, outliers = apply_outliers(T_rep, noise, rng_robot)

    # images
    tex = make_texture(tgt)
    renderer = Renderer(camera, tex, image)
    W, H = int(camera.width), int(camera.height)
    rng_bg = np.random.default_rng(s_bg)
    big = make_background(int(W * 1.5), int(H * 1.5), image.background, rng_bg)
    obj = tgt.object_points()
    images, ids_list, uv_list = [], [], []
    for i, s in enumerate(s_img.spawn(n_views)):
        rng = np.random.default_rng(s)
        if setup == "eye_in_hand":  # the camera moves over the table: the background moves too
            ox, oy = int(rng.integers(0, big.shape[1] - W + 1)), int(rng.integers(0, big.shape[0] - H + 1))
        else:
            ox, oy = (big.shape[1] - W) // 2, (big.shape[0] - H) // 2
        bg = np.ascontiguousarray(big[oy : oy + H, ox : ox + W])
        irr = renderer.radiance(scene.T_cam_target[i], bg, rng, motion_blur_px=motion_px.get(i, 0.0))
        if i in defocus_px:
            import cv2

            irr = cv2.GaussianBlur(irr, (0, 0), defocus_px[i], borderType=cv2.BORDER_REFLECT)
        images.append(renderer.sensor(irr, rng))
        uv = camera.project(transform_points(scene.T_cam_target[i], obj))
        inside = (np.isfinite(uv).all(axis=1) & (uv[:, 0] >= 0) & (uv[:, 0] <= W - 1)
                  & (uv[:, 1] >= 0) & (uv[:, 1] <= H - 1))
        ids_list.append(np.flatnonzero(inside).astype(np.int64))
        uv_list.append(uv[inside])

    settings = {
        "setup": setup,
        "n_views": n_views,
        "seed": seed,
        "target": tgt.to_dict(),
        "camera": camera.to_dict(),
        "noise": asdict(noise),
        "noise_note": "robot-side fields apply; camera-side (cam_*) fields do not: target poses come from images",
        "robot": nominal.to_dict() if nominal is not None else None,
        "true_robot": true_robot.to_dict() if true_robot is not None and kinematics.has_systematic else None,
        "kinematics": kinematics.to_dict(),
        "image": image.to_dict(),
        "n_failures": n_failures,
        "failure_kinds": list(failure_kinds),
        "distance_m": [float(v) for v in distance_m],
        "tilt_max_deg": float(tilt_max_deg),
        "roll_max_deg": float(roll_max_deg),
        "min_feature_px": float(min_feature_px),
    }
    if motion != "arm":
        settings["motion"] = motion
    if low_dof_arm:  # no SCARA pose determines X's translation along the vertical: the dataset gives it (true)
        settings["prior"] = _height_prior(scene)
    if plan_info is not None:
        settings["plan"] = plan_info
    return SimulatedDataset(scene=scene, T_base_ee_reported=T_rep, images=images, camera=camera, target=tgt,
                            point_ids=ids_list, point_uv=uv_list, failures=failures, outliers=outliers,
                            q_true=q_true, q_reported=q_rep, settings=settings)


# ----------------------------------------------------------------------------------------------------------------
# writing
# ----------------------------------------------------------------------------------------------------------------
def _pose_rows(T: Array, fmt: str, length_unit: str, angle_unit: str, euler: str) -> tuple[list[str], Array]:
    ls = {"m": 1.0, "mm": 1e3}[length_unit]
    as_ = {"rad": 1.0, "deg": 180.0 / np.pi}[angle_unit]
    t = T[:, :3, 3] * ls
    rot = Rotation.from_matrix(T[:, :3, :3])
    if fmt == "xyz_quat":
        return ["x", "y", "z", "qw", "qx", "qy", "qz"], np.column_stack([t, rot.as_quat(canonical=True,
                                                                                         scalar_first=True)])
    if fmt == "xyz_rotvec":
        return ["x", "y", "z", "rx", "ry", "rz"], np.column_stack([t, rot.as_rotvec() * as_])
    if fmt == "xyz_euler":
        names = [{"x": "rx", "y": "ry", "z": "rz"}[c] for c in euler.lower()]
        return ["x", "y", "z", *names], np.column_stack([t, rot.as_euler(euler) * as_])
    M = T.copy()
    M[:, :3, 3] *= ls
    return [], M.reshape(-1, 16)


def _fmt(v: float) -> str:
    return repr(float(v))


def _intrinsics_yaml(camera: CameraModel) -> str:
    """OpenCV FileStorage YAML of the intrinsics (the keys handeyecal.io.intrinsics reads and writes)."""
    from ..io.intrinsics import intrinsics_yaml_text

    return intrinsics_yaml_text(
        camera, "Exact intrinsics of a simulated camera (handeyecal simulate). K in pixels, OpenCV order."
    )


def write_dataset(
    out_dir: str | os.PathLike[str],
    data: SimulatedDataset,
    *,
    pose_format: str = "xyz_quat",
    length_unit: str = "m",
    angle_unit: str | None = None,
    euler: str = "xyz",
    overwrite: bool = False,
    png_compression: int = 1,
) -> SimulatedDataset:
    """Write a dataset folder (layout in the module docstring) that ``handeyecal calibrate`` reads as it is.

    Parameters
    ----------
    out_dir : path
        The folder; created. It must not exist or be empty unless ``overwrite``.
    data : SimulatedDataset
        From :func:`render_dataset`.
    pose_format : {"xyz_quat", "xyz_rotvec", "xyz_euler", "matrix"}
        Layout of ``robot_poses.csv``: ``x,y,z,qw,qx,qy,qz``; ``x,y,z,rx,ry,rz`` (rotation vector); ``x,y,z`` and
        Euler angles in the order of ``euler`` (scipy convention: lowercase extrinsic); or the 4x4 matrix row by row
        (16 numbers, no header).
    length_unit : {"m", "mm"}
    angle_unit : {"rad", "deg"}, optional
        Default rad, deg for Euler angles.
    euler : str
        Euler convention for ``xyz_euler`` (three distinct axes).
    overwrite : bool
        Replace the files of an earlier dataset in ``out_dir``.
    png_compression : int
        zlib level 0-9 of the PNG images (1 is fast; 9 makes noisy images about 8 % smaller, 10 times slower).

    Returns
    -------
    SimulatedDataset
        ``data`` with ``path`` set.
    """
    import cv2
    import yaml

    if pose_format not in POSE_FORMATS:
        raise ConfigError(f"pose format: expected one of {', '.join(POSE_FORMATS)}, got {pose_format!r}")
    if length_unit not in ("m", "mm"):
        raise ConfigError(f"length unit: expected m or mm, got {length_unit!r}")
    angle_unit = angle_unit or ("deg" if pose_format == "xyz_euler" else "rad")
    if angle_unit not in ("rad", "deg"):
        raise ConfigError(f"angle unit: expected rad or deg, got {angle_unit!r}")
    if pose_format == "xyz_euler" and (len(euler) != 3 or len(set(euler.lower())) != 3
                                       or set(euler.lower()) - set("xyz") or not (euler.islower() or euler.isupper())):
        raise ConfigError(f"euler: expected three distinct axes, all lower (extrinsic) or upper case, got {euler!r}")
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise UsageError(f"{out}: exists and is not a folder")
    if out.exists() and any(out.iterdir()):
        if not overwrite:
            raise UsageError(f"{out}: folder is not empty; choose another --out or pass --overwrite")
        for p in (out / "images").glob("view_*.png"):
            p.unlink()
        for name in ("robot_poses.csv", "robot_joints.csv", "intrinsics.yaml", "config.yaml", "ground_truth.json"):
            (out / name).unlink(missing_ok=True)
    (out / "images").mkdir(parents=True, exist_ok=True)

    n = data.n_views
    width = max(2, len(str(n - 1)))
    names = [f"images/view_{i:0{width}d}.png" for i in range(n)]
    for name, img in zip(names, data.images, strict=True):
        ok, buf = cv2.imencode(".png", img, [cv2.IMWRITE_PNG_COMPRESSION, int(png_compression)])
        if not ok:
            raise UsageError(f"{out / name}: PNG encoding failed")
        (out / name).write_bytes(buf.tobytes())

    header, rows = _pose_rows(data.T_base_ee_reported, pose_format, length_unit, angle_unit, euler)
    lines = []
    if header:
        lines.append(",".join(header))
    else:
        lines.append(f"# T_base_ee, 4x4 row-major per line, translation in {length_unit}; one line per image")
    lines += [",".join(_fmt(v) for v in row) for row in rows]
    (out / "robot_poses.csv").write_text("\n".join(lines) + "\n")
    if data.q_reported is not None:
        J = data.q_reported.shape[1]
        jl = [",".join(f"q{j + 1}" for j in range(J))] + [",".join(_fmt(v) for v in q) for q in data.q_reported]
        (out / "robot_joints.csv").write_text("\n".join(jl) + "\n")
    (out / "intrinsics.yaml").write_text(_intrinsics_yaml(data.camera))

    pose_block: dict[str, Any] = {"file": "robot_poses.csv", "format": pose_format}
    if pose_format == "xyz_quat":
        pose_block["quaternion_order"] = "wxyz"
    if pose_format == "xyz_euler":
        pose_block["euler"] = euler
    pose_block["length_unit"] = length_unit
    pose_block["angle_unit"] = angle_unit
    config = {
        "setup": data.scene.setup,
        "images": "images/*.png",
        "target": data.target.to_dict(),
        "camera": {"intrinsics": "intrinsics.yaml"},
        "robot_poses": pose_block,
        "method": "auto",
    }
    if data.settings.get("prior"):  # a SCARA: the height the user measured once (here: the truth)
        config["prior"] = data.settings["prior"]
    text = (f"# Simulated hand-eye dataset (handeyecal {__version__}, seed {data.settings.get('seed')}).\n"
            "# Exact ground truth: ground_truth.json.\n"
            + yaml.safe_dump(config, sort_keys=False, default_flow_style=None, width=200))
    (out / "config.yaml").write_text(text)

    (out / "ground_truth.json").write_text(_ground_truth_json(data, names, pose_format, length_unit, angle_unit,
                                                              euler))
    return replace(data, path=out)


def write_pose_dataset(
    out_dir: str | os.PathLike[str],
    data: PoseDataset,
    *,
    camera_motion_scale: str | None = None,
    overwrite: bool = False,
) -> Path:
    """Write a pose-level dataset folder (no images) that ``handeyecal calibrate`` reads as it is: the measured
    flange poses ``robot_poses.csv`` and target poses ``target_poses.csv`` (``x,y,z,qw,qx,qy,qz``, metres and
    the measured units of a reconstruction up to scale), ``config.yaml`` (``target_poses`` input, with
    ``camera_motion_scale``) and ``ground_truth.json`` (X, Y and each view's true scale).

    Parameters
    ----------
    out_dir : path
        The folder; created. It must not exist or be empty unless ``overwrite``.
    data : PoseDataset
        From :func:`handeyecal.simulate.simulate_poses` (with ``scale`` / ``scale_drift`` for poses up to scale).
    camera_motion_scale : {"known", "unknown", "drift"}, optional
        The config's key; by default ``known`` for metric poses, ``unknown`` for a constant scale other than 1 and
        ``drift`` for a drifting one.
    overwrite : bool

    Returns
    -------
    Path
        The config file.
    """
    import yaml

    out = Path(out_dir)
    if out.exists() and any(out.iterdir()) and not overwrite:
        raise UsageError(f"{out}: exists and is not empty (overwrite to replace)")
    out.mkdir(parents=True, exist_ok=True)
    s = data.camera_scale if data.camera_scale.size else np.ones(data.T_base_ee.shape[0])
    if camera_motion_scale is None:
        camera_motion_scale = ("known" if np.allclose(s, 1.0) else "unknown" if np.allclose(s, s[0]) else "drift")
    for name, T in (("robot_poses.csv", data.T_base_ee), ("target_poses.csv", data.T_cam_target)):
        header, rows = _pose_rows(T, "xyz_quat", "m", "rad", "xyz")
        (out / name).write_text("\n".join([",".join(header)] + [",".join(_fmt(v) for v in r) for r in rows]) + "\n")
    block = {"format": "xyz_quat", "quaternion_order": "wxyz", "length_unit": "m", "angle_unit": "rad"}
    config = {"setup": data.setup, "robot_poses": {"file": "robot_poses.csv", **block},
              "target_poses": {"file": "target_poses.csv", **block}, "camera_motion_scale": camera_motion_scale,
              "method": "auto"}
    path = out / "config.yaml"
    path.write_text(f"# Simulated pose-level hand-eye dataset (handeyecal {__version__}, seed {data.seed}).\n"
                    "# Exact ground truth: ground_truth.json.\n"
                    + yaml.safe_dump(config, sort_keys=False, default_flow_style=None, width=200))
    truth = {"format": "handeyecal-simulated-pose-dataset/1", "setup": data.setup, "seed": data.seed,
             "X": data.scene.X.tolist(), "Y": data.scene.Y.tolist(), "X_name": data.scene.X_name,
             "Y_name": data.scene.Y_name, "camera_scale": s.tolist(),
             "camera_scale_unit": "measured target translation units per metre", "noise": asdict(data.noise)}
    (out / "ground_truth.json").write_text(json.dumps(truth, indent=1) + "\n")
    return path


def _ground_truth_json(data: SimulatedDataset, names: list[str], pose_format: str, length_unit: str,
                       angle_unit: str, euler: str) -> str:
    sc = data.scene
    views = []
    for i in range(data.n_views):
        v: dict[str, Any] = {
            "index": i,
            "image": names[i],
            "T_base_ee_true": sc.T_base_ee[i].tolist(),
            "T_base_ee_reported": data.T_base_ee_reported[i].tolist(),
            "T_cam_target_true": sc.T_cam_target[i].tolist(),
            "outlier_pose": bool(data.outliers[i]),
            "failure": data.failures.get(i),
            "points": {"ids": data.point_ids[i].tolist(), "uv": data.point_uv[i].tolist()},
        }
        if data.q_true is not None:
            v["joints_true_rad"] = data.q_true[i].tolist()
            v["joints_reported_rad"] = data.q_reported[i].tolist()
        views.append(v)
    doc = {
        "format": GROUND_TRUTH_FORMAT,
        "generator": {"package": "handeyecal", "version": __version__,
                      "function": "handeyecal.simulate.simulate_dataset"},
        "seed": data.settings.get("seed"),
        "setup": sc.setup,
        "conventions": "docs/conventions.md: T_a_b maps b to a; metres, radians; pixel centres at integers",
        "X": {"name": sc.X_name, "matrix": sc.X.tolist()},
        "Y": {"name": sc.Y_name, "matrix": sc.Y.tolist()},
        "files": {"images": names, "robot_poses": "robot_poses.csv", "intrinsics": "intrinsics.yaml",
                  "config": "config.yaml",
                  "robot_joints": "robot_joints.csv" if data.q_reported is not None else None},
        "robot_pose_file": {"format": pose_format, "length_unit": length_unit, "angle_unit": angle_unit,
                            "euler": euler if pose_format == "xyz_euler" else None},
        "failures": [{"index": i, "image": names[i], **f} for i, f in sorted(data.failures.items())],
        "settings": data.settings,
        "views": views,
    }
    return json.dumps(doc, indent=1, allow_nan=False) + "\n"


def read_ground_truth(dataset_dir: str | os.PathLike[str]) -> GroundTruth:
    """Read ``ground_truth.json`` of a dataset folder into arrays (see :class:`GroundTruth`)."""
    path = Path(dataset_dir) / "ground_truth.json"
    try:
        doc = json.loads(path.read_text())
    except FileNotFoundError:
        raise UsageError(f"{path}: not found; is {dataset_dir} a simulated dataset folder?") from None
    except json.JSONDecodeError as exc:
        raise ConfigError(f"{path}: not valid JSON ({exc})") from None
    if doc.get("format") != GROUND_TRUTH_FORMAT:
        raise ConfigError(f"{path}: expected format {GROUND_TRUTH_FORMAT!r}, found {doc.get('format')!r}")
    views = doc["views"]
    st = doc["settings"]
    return GroundTruth(
        setup=doc["setup"],
        X_name=doc["X"]["name"],
        Y_name=doc["Y"]["name"],
        X=np.array(doc["X"]["matrix"]),
        Y=np.array(doc["Y"]["matrix"]),
        T_base_ee_true=np.array([v["T_base_ee_true"] for v in views]),
        T_base_ee_reported=np.array([v["T_base_ee_reported"] for v in views]),
        T_cam_target_true=np.array([v["T_cam_target_true"] for v in views]),
        images=[v["image"] for v in views],
        point_ids=[np.array(v["points"]["ids"], dtype=np.int64) for v in views],
        point_uv=[np.array(v["points"]["uv"], dtype=np.float64).reshape(-1, 2) for v in views],
        failures={int(f["index"]): {k: v for k, v in f.items() if k not in ("index", "image")}
                  for f in doc["failures"]},
        outliers=np.array([v["outlier_pose"] for v in views], dtype=bool),
        camera=CameraModel.from_dict(st["camera"]),
        target=TargetSpec(**st["target"]),
        raw=doc,
    )


def simulate_dataset(
    out_dir: str | os.PathLike[str],
    *,
    setup: str = "eye_in_hand",
    target: TargetSpec | str | dict = "chessboard",
    n_views: int = 15,
    camera: CameraModel | None = None,
    noise: NoiseModel | None = None,
    seed: int = 0,
    robot: DHRobot | str | None = None,
    kinematics: KinematicErrors | None = None,
    image: ImageModel | None = None,
    n_failures: int = 0,
    failure_kinds: tuple[str, ...] = ("motion_blur", "out_of_frame"),
    pose_format: str = "xyz_quat",
    length_unit: str = "m",
    angle_unit: str | None = None,
    euler: str = "xyz",
    overwrite: bool = False,
    png_compression: int = 1,
    **plan: Any,
) -> SimulatedDataset:
    """Render a hand-eye dataset with exact ground truth and write it as a folder the pipeline reads.

    Parameters
    ----------
    out_dir : path
        Output folder (must not exist or be empty, unless ``overwrite``).
    setup : {"eye_in_hand", "eye_to_hand"}
    target : TargetSpec or str or dict
        A target, a :func:`default_target` name, or TargetSpec fields.
    n_views : int
        Number of images, realistic failures included.
    camera : CameraModel, optional
        With its image size (default :func:`default_camera`: 1280 x 960, modest distortion).
    noise : NoiseModel, optional
        Robot-side pose noise and outliers (default none; see :func:`noise_preset`).
    seed : int
        Everything random derives from it: same seed, same bytes.
    robot : DHRobot or {"ur5e", "ur10e", "scara"}, optional
        Reach the views with this arm (inverse kinematics); default: free look-at poses. ``"scara"`` (the
        built-in 4-axis SCARA, :data:`handeyecal.kinematics.SCARA`): its pose set, every rotation about the base z.
    kinematics : KinematicErrors, optional
        Joint encoder noise and systematic DH errors (needs ``robot``).
    image : ImageModel, optional
        Photometry (default: realistic blur, vignetting, sensor noise and clutter).
    n_failures : int
        Views made realistic failures (kinds cycled from ``failure_kinds``), recorded with their reason.
    failure_kinds : tuple of {"motion_blur", "out_of_frame", "defocus"}
    pose_format, length_unit, angle_unit, euler, overwrite, png_compression
        See :func:`write_dataset`.
    **plan
        ``distance_m`` (camera-target distance range, default from the target and camera), ``tilt_max_deg`` (35),
        ``roll_max_deg`` (90), ``min_feature_px`` (12), ``X``, ``Y`` (ground-truth transforms), ``motion``,
        ``wobble_deg``, ``planned`` (the poses :func:`handeyecal.plan.plan_poses` chooses; :func:`render_dataset`).

    Returns
    -------
    SimulatedDataset
        With ``path`` set to ``out_dir``.

    Examples
    --------
    >>> import tempfile
    >>> from handeyecal.simulate import simulate_dataset, default_camera
    >>> d = simulate_dataset(tempfile.mkdtemp(), n_views=4, camera=default_camera(320, 240), seed=1)
    >>> sorted(p.name for p in d.path.iterdir())
    ['config.yaml', 'ground_truth.json', 'images', 'intrinsics.yaml', 'robot_poses.csv']
    """
    data = render_dataset(setup=setup, target=target, n_views=n_views, camera=camera, noise=noise, seed=seed,
                          robot=robot, kinematics=kinematics, image=image, n_failures=n_failures,
                          failure_kinds=tuple(failure_kinds), **plan)
    return write_dataset(out_dir, data, pose_format=pose_format, length_unit=length_unit, angle_unit=angle_unit,
                         euler=euler, overwrite=overwrite, png_compression=png_compression)


# ----------------------------------------------------------------------------------------------------------------
# the demo dataset
# ----------------------------------------------------------------------------------------------------------------
#: Settings of the demo dataset shipped in ``handeyecal/data/demo`` (re-render with :func:`render_demo_dataset`).
DEMO_SETTINGS: dict[str, Any] = {
    "setup": "eye_in_hand",
    "target": "chessboard",
    "n_views": 14,
    "camera": {"width": 640, "height": 480, "distortion": "modest"},
    "noise": {"robot_rot_deg": 0.02, "robot_trans_mm": 0.1},
    "robot": "ur5e",
    "kinematics": {"joint_noise_deg": 0.005},
    "n_failures": 1,
    "failure_kinds": ["motion_blur"],
    "seed": 2026,
}
_DEMO_VERSION = "1"


def demo_dataset_path() -> Path:
    """Folder of the demo dataset shipped inside the package (it may be absent from a stripped install)."""
    from importlib.resources import files

    return Path(str(files("handeyecal"))) / "data" / "demo"


def _dataset_complete(path: Path) -> bool:
    try:
        doc = json.loads((path / "ground_truth.json").read_text())
    except (OSError, json.JSONDecodeError):
        return False
    files = doc.get("files", {})
    needed = [*files.get("images", []), files.get("robot_poses"), files.get("intrinsics"), files.get("config")]
    return bool(files.get("images")) and all(n and (path / n).is_file() for n in needed)


def render_demo_dataset(out_dir: str | os.PathLike[str], *, overwrite: bool = False) -> SimulatedDataset:
    """Render the demo dataset (:data:`DEMO_SETTINGS`) into ``out_dir``; deterministic."""
    s = DEMO_SETTINGS
    return simulate_dataset(
        out_dir,
        setup=s["setup"],
        target=s["target"],
        n_views=s["n_views"],
        camera=default_camera(**s["camera"]),
        noise=NoiseModel(**s["noise"]),
        seed=s["seed"],
        robot=s["robot"],
        kinematics=KinematicErrors(**s["kinematics"]),
        n_failures=s["n_failures"],
        failure_kinds=tuple(s["failure_kinds"]),
        overwrite=overwrite,
        png_compression=9,
    )


def _default_cache_dir() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "handeyecal"


def ensure_demo_dataset(cache_dir: str | os.PathLike[str] | None = None) -> Path:
    """The demo dataset's folder: the copy shipped in the package, else a cached render, else rendered now.

    Parameters
    ----------
    cache_dir : path, optional
        Where to render it when the package has no copy (default ``$XDG_CACHE_HOME/handeyecal`` or
        ``~/.cache/handeyecal``); the dataset goes to ``<cache_dir>/demo-<version>``, written atomically.

    Returns
    -------
    Path
        A folder with ``config.yaml``, ``images/``, ``robot_poses.csv``, ``intrinsics.yaml``, ``ground_truth.json``.
    """
    shipped = demo_dataset_path()
    if _dataset_complete(shipped):
        return shipped
    root = Path(cache_dir) if cache_dir is not None else _default_cache_dir()
    target = root / f"demo-{_DEMO_VERSION}"
    if _dataset_complete(target):
        return target
    root.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=".demo-", dir=root))
    try:
        render_demo_dataset(tmp / "demo")
        if target.exists():
            shutil.rmtree(target)
        os.replace(tmp / "demo", target)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return target


# ----------------------------------------------------------------------------------------------------------------
# command line: handeyecal simulate
# ----------------------------------------------------------------------------------------------------------------
def add_simulate_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Add the options of ``handeyecal simulate`` to ``parser`` (a subparser); returns it. Every option's help
    names its default."""
    p = parser
    p.add_argument("--out", required=True, help="output folder (created; must be empty unless --overwrite); required")
    p.add_argument("--preset", choices=["demo"], default=None,
                   help="render a named dataset (demo: the dataset shipped for 'handeyecal demo'); "
                        "other options are then ignored (default: none, the options below)")
    p.add_argument("--setup", choices=["eye_in_hand", "eye_to_hand"], default="eye_in_hand",
                   help="camera on the flange (eye_in_hand) or fixed with the target on the flange (eye_to_hand) "
                        "(default: %(default)s)")
    p.add_argument("--target", choices=TARGET_CHOICES, default="chessboard",
                   help="target type with a common print size (see handeyecal.simulate.default_target) "
                        "(default: %(default)s)")
    p.add_argument("--views", type=int, default=15, help="number of images, failures included (default: %(default)s)")
    p.add_argument("--seed", type=int, default=0,
                   help="random seed; the same seed gives the same bytes (default: %(default)s)")
    p.add_argument("--noise", choices=NOISE_PRESETS, default="realistic",
                   help="robot pose noise: none, low (0.01 deg, 0.05 mm), realistic (0.02 deg, 0.15 mm), "
                        "high (0.1 deg, 1 mm, 10%% outliers) (default: %(default)s)")
    p.add_argument("--robot", choices=["none", "ur5e", "ur10e", "scara"], default="none",
                   help="reach the views with this arm's kinematics and write its joint values (scara: the built-in "
                        "4-axis SCARA, its own pose set; the quill's joint in metres) (default: none, free poses)")
    p.add_argument("--motion", choices=["arm", "scara", "five_axis", "gantry"], default="arm",
                   help="the robot's motion: arm (6-axis look-at views), scara (every rotation about the base z: "
                        "a SCARA or 4-axis palletiser, or a gantry with one wrist axis), five_axis (base yaw, wrist "
                        "pitch, tool roll) or gantry (Cartesian x, y, z with a two-axis wrist: rotations about the "
                        "base z and a tilt about the turned x) (default: %(default)s)")
    p.add_argument("--planned", action="store_true",
                   help="the robot poses are the ones 'handeyecal plan' chooses for this simulated setup (true X, "
                        "Y, camera, target, robot), its prediction in ground_truth.json (default: off, random views)")
    p.add_argument("--wobble-deg", type=float, default=0.0,
                   help="with --motion scara: tilt each flange by this sigma about the base x and y, deg (nearly "
                        "one-axis motion) (default: %(default)s)")
    p.add_argument("--streams", action="store_true",
                   help="a continuous capture instead of images: a ROS 2 bag (tf stream and target pose stream on "
                        "offset clocks), the same streams as CSV and TUM, a streams config and the ground truth "
                        "(default: off)")
    p.add_argument("--duration", type=float, default=30.0, help="with --streams: seconds (default: %(default)s)")
    p.add_argument("--robot-rate", type=float, default=250.0, help="with --streams: Hz (default: %(default)s)")
    p.add_argument("--camera-rate", type=float, default=30.0, help="with --streams: Hz (default: %(default)s)")
    p.add_argument("--offset-ms", type=float, default=100.0,
                   help="with --streams: clock offset, robot minus camera clock, ms (default: %(default)s)")
    p.add_argument("--joint-noise-deg", type=float, default=0.0,
                   help="joint encoder noise, deg (needs --robot) (default: %(default)s)")
    p.add_argument("--failures", type=int, default=1,
                   help="views made realistic failures (default: %(default)s)")
    p.add_argument("--failure-kinds", default="motion_blur,out_of_frame",
                   help=f"comma-separated, cycled: {', '.join(FAILURE_KINDS)} (default: %(default)s)")
    p.add_argument("--width", type=int, default=1280, help="image width, pixels (default: %(default)s)")
    p.add_argument("--height", type=int, default=960, help="image height, pixels (default: %(default)s)")
    p.add_argument("--distortion", choices=DISTORTIONS, default="modest",
                   help="lens distortion of the simulated camera (default: %(default)s)")
    p.add_argument("--clean-images", action="store_true",
                   help="no sensor noise, blur, vignetting or uneven light, only 8-bit quantisation (default: off, "
                        "realistic images)")
    p.add_argument("--supersample", type=int, default=1,
                   help="sub-pixel rays per axis (default: %(default)s)")
    p.add_argument("--pose-format", choices=POSE_FORMATS, default="xyz_quat",
                   help="layout of the robot pose file (handeyecal config-help) (default: %(default)s)")
    p.add_argument("--length-unit", choices=["m", "mm"], default="m",
                   help="unit of the pose file's translations (default: %(default)s)")
    p.add_argument("--angle-unit", choices=["rad", "deg"], default=None,
                   help="unit of the pose file's angles (default: deg for xyz_euler, else rad)")
    p.add_argument("--poses-only", action="store_true",
                   help="write a pose-level dataset (robot and target poses, target_poses config, no images; camera "
                        "noise 0.05 deg, 0.3 mm lateral, 1.2 mm depth unless --noise none) (default: off, rendered "
                        "images)")
    p.add_argument("--camera-scale", type=float, default=1.0,
                   help="with --poses-only or --streams: the target translations up to this scale, measured units "
                        "per metre (monocular SfM, visual odometry; config camera_motion_scale: unknown) "
                        "(default: %(default)s, metric)")
    p.add_argument("--camera-scale-drift", type=float, default=0.0,
                   help="with --poses-only or --streams: log-scale drift from the first view (or the stream's "
                        "start) to the last (config camera_motion_scale: drift) (default: %(default)s)")
    p.add_argument("--overwrite", action="store_true",
                   help="replace an earlier dataset in --out (default: off, refuse a non-empty folder)")
    return p


def _run_simulate_poses(args: argparse.Namespace) -> int:
    """``handeyecal simulate --poses-only``: a pose-level dataset (:func:`write_pose_dataset`), up to scale with
    ``--camera-scale`` / ``--camera-scale-drift``."""
    from .poses import simulate_poses

    noise = noise_preset(args.noise)
    if args.noise != "none":  # the camera noise of a tracker / reconstruction, beside the robot's preset
        noise = replace(noise, cam_rot_deg=0.05, cam_trans_mm=0.3)
    try:
        ds = simulate_poses(args.setup, args.views, noise, rng=args.seed, scale=args.camera_scale,
                            scale_drift=args.camera_scale_drift, robot=args.motion, wobble_deg=args.wobble_deg)
    except ValueError as exc:
        raise UsageError(str(exc)) from exc
    config = write_pose_dataset(args.out, ds, overwrite=args.overwrite)
    print(f"handeyecal simulate: {args.views} pose pairs, {ds.setup}, camera motion scale {args.camera_scale:g} "
          f"(drift {args.camera_scale_drift:g}), written to {config.parent}")
    print(f"  ground truth {ds.scene.X_name}, {ds.scene.Y_name} and the scales: {config.parent / 'ground_truth.json'}")
    results = shlex.quote(str(config.parent.parent / f"{config.parent.name}-results"))
    print(f"  calibrate with: handeyecal calibrate {shlex.quote(str(config))} --out {results}")
    return 0


def run_simulate(args: argparse.Namespace) -> int:
    """Run ``handeyecal simulate`` with parsed arguments; returns the exit code (typed errors propagate)."""
    import time

    t0 = time.perf_counter()
    if getattr(args, "poses_only", False) and args.preset != "demo":
        return _run_simulate_poses(args)
    streams = getattr(args, "streams", False) and args.preset != "demo"
    scale, drift = getattr(args, "camera_scale", 1.0), getattr(args, "camera_scale_drift", 0.0)
    if (scale != 1.0 or drift != 0.0) and not streams:
        raise UsageError("--camera-scale and --camera-scale-drift need --poses-only or --streams (target poses, no "
                         "images)")
    if streams:
        from .streams import write_stream_dataset

        try:
            path = write_stream_dataset(args.out, setup=args.setup, duration_s=args.duration,
                                        robot_rate_hz=args.robot_rate, camera_rate_hz=args.camera_rate,
                                        offset_s=args.offset_ms * 1e-3, camera_scale=scale,
                                        camera_scale_drift=drift, seed=args.seed, overwrite=args.overwrite)
        except ValueError as exc:
            raise UsageError(str(exc)) from exc
        up_to = f", camera motion scale {scale:g} (drift {drift:g})" if scale != 1.0 or drift != 0.0 else ""
        print(f"handeyecal simulate: streams ({args.duration:g} s, robot {args.robot_rate:g} Hz, camera "
              f"{args.camera_rate:g} Hz, offset {args.offset_ms:g} ms{up_to}) written to {path} in "
              f"{time.perf_counter() - t0:.1f} s; ground truth: {path / 'ground_truth.json'}")
        print(f"  next: handeyecal calibrate {shlex.quote(str(path / 'config.yaml'))} --out "
              f"{shlex.quote(str(path.parent / (path.name + '-results')))}")
        return 0
    if args.preset == "demo":
        data = render_demo_dataset(args.out, overwrite=args.overwrite)
    else:
        kinds = tuple(k.strip() for k in str(args.failure_kinds).split(",") if k.strip())
        target = args.target
        image = ImageModel.clean(supersample=args.supersample) if args.clean_images else \
            ImageModel(supersample=args.supersample)
        robot = None if args.robot == "none" else args.robot
        data = simulate_dataset(
            args.out,
            setup=args.setup,
            target=target,
            n_views=args.views,
            camera=default_camera(args.width, args.height, args.distortion),
            noise=noise_preset(args.noise),
            seed=args.seed,
            robot=robot,
            motion=args.motion,
            wobble_deg=args.wobble_deg,
            planned=args.planned,
            kinematics=KinematicErrors(joint_noise_deg=args.joint_noise_deg),
            image=image,
            n_failures=args.failures,
            failure_kinds=kinds,
            pose_format=args.pose_format,
            length_unit=args.length_unit,
            angle_unit=args.angle_unit,
            overwrite=args.overwrite,
        )
    dt = time.perf_counter() - t0
    print(f"handeyecal simulate: {data.n_views} views ({len(data.failures)} realistic failures) of a "
          f"{data.target.type} target, {data.scene.setup}, written to {data.path} in {dt:.1f} s")
    for i, f in sorted(data.failures.items()):
        print(f"  view {i}: {f['reason']} ({f['detail']})")
    print(f"  ground truth {data.scene.X_name} and {data.scene.Y_name}: {data.path / 'ground_truth.json'}")
    if "plan" in data.settings:
        pl = data.settings["plan"]
        tr = " ".join("n/a" if v is None else f"{v:.3f}" for v in pl["predicted_sigma"]["translation_mm"])
        print(f"  planned poses: predicted one-sigma of {pl['X_name']} rotation "
              + " ".join(f"{v:.4f}" for v in pl["predicted_sigma"]["rotation_deg"])
              + f" deg, translation {tr} mm per axis (corners {pl['sigma_px']:g} px assumed)")
    config = shlex.quote(str(data.path / "config.yaml"))
    results = shlex.quote(str(data.path.parent / f"{data.path.name}-results"))
    print(f"  calibrate with: handeyecal calibrate {config} --out {results}")
    return 0
