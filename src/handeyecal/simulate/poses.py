"""Pose-level hand-eye simulator with exact ground truth.

A scene is a set of true poses satisfying the setup's equation exactly (``docs/conventions.md``):

- eye-in-hand: ``T_base_ee_i @ T_ee_cam @ T_cam_target_i = T_base_target``;
- eye-to-hand: ``T_base_ee_i @ T_ee_target = T_base_cam @ T_cam_target_i``.

Views are "look-at" poses: the camera sits on a spherical cap around the target, its optical axis aimed near the
target centre, tilted up to ``tilt_max_deg`` from the target normal and rolled about its optical axis. This is how
people move a robot for hand-eye calibration, and it gives the rotation diversity the problem needs.

Measured poses are the true ones perturbed by a :class:`NoiseModel`: robot noise on the flange pose (right
perturbation, in the flange frame), camera noise on the target pose (anisotropic, in the camera frame, depth
dominant, rotation applied about the target origin), and optional outlier views.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..problem import SETUPS, frame_names
from ..se3 import invert, make_transform, se3_exp, so3_exp

Array = NDArray[np.float64]

__all__ = [
    "LOW_DOF_ROBOTS",
    "NoiseModel",
    "PoseDataset",
    "PoseScene",
    "apply_outliers",
    "look_at",
    "make_lowdof_scene",
    "make_scene",
    "monte_carlo_x_errors",
    "perturb_camera",
    "perturb_robot",
    "simulate_poses",
]



@dataclass(frozen=True)
class PoseScene:
    """True poses of a simulated hand-eye scene.

    Attributes
    ----------
    setup : {"eye_in_hand", "eye_to_hand"}
    X : ndarray, shape (4, 4)
        The hand-eye transform: ``T_ee_cam`` (eye-in-hand) or ``T_base_cam`` (eye-to-hand). Metres.
    Y : ndarray, shape (4, 4)
        The other unknown: ``T_base_target`` (eye-in-hand) or ``T_ee_target`` (eye-to-hand).
    T_base_ee : ndarray, shape (N, 4, 4)
        True flange poses in the robot base.
    T_cam_target : ndarray, shape (N, 4, 4)
        True target poses in the camera frame.
    """

    setup: str
    X: Array
    Y: Array
    T_base_ee: Array
    T_cam_target: Array

    @property
    def n_views(self) -> int:
        """Number of views N."""
        return int(self.T_base_ee.shape[0])

    @property
    def X_name(self) -> str:
        """Frame name of X (``"T_ee_cam"`` or ``"T_base_cam"``)."""
        return frame_names(self.setup)[0]

    @property
    def Y_name(self) -> str:
        """Frame name of Y (``"T_base_target"`` or ``"T_ee_target"``)."""
        return frame_names(self.setup)[1]


@dataclass(frozen=True)
class NoiseModel:
    """Noise added to the true poses (one-sigma values, per axis).

    Parameters
    ----------
    robot_rot_deg, robot_trans_mm : float
        Flange pose noise, isotropic, applied in the flange frame: ``T_base_ee @ exp(delta)``.
    cam_rot_deg : float
        Target pose rotation noise about the camera's x and y axes (out-of-plane tilt of the target), applied about
        the target origin. Rotation about the optical axis gets ``cam_rot_deg * cam_roll_factor``.
    cam_roll_factor : float
        Ratio of in-plane to out-of-plane rotation noise (in-plane rotation is much better determined).
    cam_trans_mm : float
        Lateral (x, y in the camera frame) translation noise of the target pose.
    cam_depth_factor : float
        Depth (z) noise as a multiple of the lateral noise; planar PnP determines depth worst.
    outlier_fraction : float
        Fraction of views whose robot pose is replaced by a grossly wrong one (a wrong pose recorded).
    outlier_rot_deg, outlier_trans_mm : float
        Size of the error of an outlier pose.
    """

    robot_rot_deg: float = 0.0
    robot_trans_mm: float = 0.0
    cam_rot_deg: float = 0.0
    cam_roll_factor: float = 0.3
    cam_trans_mm: float = 0.0
    cam_depth_factor: float = 4.0
    outlier_fraction: float = 0.0
    outlier_rot_deg: float = 10.0
    outlier_trans_mm: float = 50.0


@dataclass(frozen=True)
class PoseDataset:
    """A scene with measured (noisy) poses.

    Attributes
    ----------
    scene : PoseScene
        The ground truth.
    T_base_ee : ndarray, shape (N, 4, 4)
        Measured flange poses.
    T_cam_target : ndarray, shape (N, 4, 4)
        Measured target poses.
    noise : NoiseModel
    outliers : ndarray of bool, shape (N,)
        Views whose robot pose was made an outlier.
    seed : int or None
    camera_scale : ndarray, shape (N,)
        The true scale of each view's measured target translation (measured units per metre: the measured
        ``T_cam_target`` translation is ``camera_scale[i]`` times the metric one, noise included); ones for metric
        poses, empty for datasets made before it existed.
    camera_segment : ndarray of int, shape (N,)
        Each view's scale segment (``simulate_poses(segment_scales=...)``); zeros for one segment.
    """

    scene: PoseScene
    T_base_ee: Array
    T_cam_target: Array
    noise: NoiseModel = field(default_factory=NoiseModel)
    outliers: NDArray[np.bool_] = field(default_factory=lambda: np.zeros(0, dtype=bool))
    seed: int | None = None
    camera_scale: Array = field(default_factory=lambda: np.ones(0))
    camera_segment: NDArray[np.intp] = field(default_factory=lambda: np.zeros(0, np.intp))

    @property
    def setup(self) -> str:
        """The setup of the scene."""
        return self.scene.setup


def look_at(eye: Array, target: Array, up_hint: Array, roll: float = 0.0) -> Array:
    """Camera pose (4, 4) in the frame of its arguments, z axis from ``eye`` towards ``target``.

    Parameters
    ----------
    eye, target, up_hint : ndarray, shape (3,)
        Camera centre, the point looked at, and a direction that becomes roughly the image's "up" (-y).
    roll : float
        Extra rotation about the optical axis, radians.
    """
    z = target - eye
    z = z / np.linalg.norm(z)
    x = np.cross(-up_hint, z)
    if np.linalg.norm(x) < 1e-9:  # up hint parallel to the optical axis: any perpendicular will do
        x = np.cross([1.0, 0.0, 0.0], z) if abs(z[0]) < 0.9 else np.cross([0.0, 1.0, 0.0], z)
    x = x / np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.column_stack([x, y, z]) @ so3_exp(np.array([0.0, 0.0, roll]))
    return make_transform(R, eye)


def _random_rotation_near(rng: np.random.Generator, base_rotvec: Array, spread_deg: float) -> Array:
    return so3_exp(np.asarray(base_rotvec)) @ so3_exp(rng.normal(scale=np.deg2rad(spread_deg), size=3))


def make_scene(
    setup: str = "eye_in_hand",
    n_views: int = 20,
    *,
    rng: np.random.Generator | int | None = None,
    distance_m: tuple[float, float] = (0.35, 0.65),
    tilt_max_deg: float = 35.0,
    roll_max_deg: float = 90.0,
    target_center: tuple[float, float, float] = (0.1, 0.07, 0.0),
    aim_jitter_m: float = 0.03,
    X: Array | None = None,
    Y: Array | None = None,
    robot: str = "arm",
    wobble_deg: float = 0.0,
) -> PoseScene:
    """Make a seeded scene of ``n_views`` true poses for either setup.

    Parameters
    ----------
    setup : {"eye_in_hand", "eye_to_hand"}
    n_views : int
    rng : numpy.random.Generator or int or None
        Randomness source (a seed makes the scene deterministic).
    distance_m : (float, float)
        Range of camera-to-target-centre distances, metres.
    tilt_max_deg : float
        Largest angle between the viewing direction and the target normal, degrees.
    roll_max_deg : float
        Camera roll about the optical axis is uniform in +- this, degrees.
    target_center : (float, float, float)
        The point of the target the camera aims at, in the target frame, metres.
    aim_jitter_m : float
        Standard deviation of the aim point around the target centre, metres.
    X, Y : ndarray, shape (4, 4), optional
        Ground-truth transforms; random realistic ones by default (see :class:`PoseScene`).
    robot : {"arm", "scara", "five_axis", "gantry"}
        ``"arm"`` (default): a 6-axis arm (look-at views as above). The others: :func:`make_lowdof_scene` (which
        then takes ``distance_m``, ``X``, ``Y`` and ``wobble_deg``, not the look-at parameters).
    wobble_deg : float
        Low-DOF robots only (:func:`make_lowdof_scene`).

    Returns
    -------
    PoseScene
    """
    if setup not in SETUPS:
        raise ValueError(f"setup: expected one of {SETUPS}, got {setup!r}")
    if robot != "arm":
        return make_lowdof_scene(setup, n_views, robot, rng=rng, distance_m=distance_m, wobble_deg=wobble_deg,
                                 target_center=target_center, X=X, Y=Y)
    rng = np.random.default_rng(rng)
    c = np.asarray(target_center, dtype=float)
    # Viewing directions on the cap around the target normal. The target's z points into the board, so the camera
    # sits on the -z side: camera centre = c - d * n with n within tilt_max of +z.
    tilts = np.deg2rad(tilt_max_deg) * np.sqrt(rng.uniform(0.0, 1.0, n_views))
    azimuths = rng.uniform(0.0, 2 * np.pi, n_views)
    dists = rng.uniform(*distance_m, n_views)
    rolls = np.deg2rad(roll_max_deg) * rng.uniform(-1.0, 1.0, n_views)
    T_target_cam = np.empty((n_views, 4, 4))
    for i in range(n_views):
        n = np.array(
            [np.sin(tilts[i]) * np.cos(azimuths[i]), np.sin(tilts[i]) * np.sin(azimuths[i]), np.cos(tilts[i])]
        )
        eye = c - dists[i] * n
        aim = c + np.r_[rng.normal(scale=aim_jitter_m, size=2), 0.0]
        T_target_cam[i] = look_at(eye, aim, up_hint=np.array([0.0, -1.0, 0.0]), roll=rolls[i])
    T_cam_target = invert(T_target_cam)

    if setup == "eye_in_hand":
        if X is None:  # camera on the flange: a few cm off-axis, looking roughly along the flange z, rotated in roll
            X = make_transform(
                _random_rotation_near(rng, [0.0, 0.0, rng.uniform(-np.pi, np.pi)], 5.0),
                rng.normal([0.04, -0.03, 0.06], 0.02),
            )
        if Y is None:  # target on the table in front of the robot, printed face up (its z points down)
            Y = make_transform(
                _random_rotation_near(rng, [np.pi, 0.0, 0.0], 10.0) @ so3_exp([0, 0, rng.uniform(-np.pi, np.pi)]),
                rng.normal([0.5, 0.0, 0.05], [0.05, 0.1, 0.02]),
            )
        T_base_ee = Y @ T_target_cam @ invert(X)
    else:
        if X is None:  # camera on a tripod about 1 m from the robot, looking back at the workspace
            X = make_transform(
                look_at(np.array([1.1, 0.1, 0.6]), np.array([0.45, 0.0, 0.35]), np.array([0.0, 0.0, 1.0]))[:3, :3]
                @ so3_exp(rng.normal(scale=np.deg2rad(3.0), size=3)),
                rng.normal([1.1, 0.1, 0.6], 0.05),
            )
        if Y is None:  # target held by the gripper, a few cm from the flange, facing away from it
            Y = make_transform(
                _random_rotation_near(rng, [0.0, 0.0, rng.uniform(-np.pi, np.pi)], 8.0),
                rng.normal([0.0, 0.0, 0.08], [0.02, 0.02, 0.02]) - np.r_[c[:2], 0.0],
            )
        T_base_ee = X @ T_cam_target @ invert(Y)
    return PoseScene(setup=setup, X=np.asarray(X, float), Y=np.asarray(Y, float), T_base_ee=T_base_ee,
                     T_cam_target=T_cam_target)


#: Low-DOF robots of :func:`make_lowdof_scene`.
LOW_DOF_ROBOTS = ("scara", "five_axis", "gantry")


def make_lowdof_scene(
    setup: str = "eye_in_hand",
    n_views: int = 20,
    robot: str = "scara",
    *,
    rng: np.random.Generator | int | None = None,
    distance_m: tuple[float, float] = (0.35, 0.6),
    wobble_deg: float = 0.0,
    yaw_range_deg: float = 90.0,
    pitch_range_deg: float = 30.0,
    target_center: tuple[float, float, float] = (0.1, 0.07, 0.0),
    X: Array | None = None,
    Y: Array | None = None,
) -> PoseScene:
    """True poses of a low-DOF robot (pose level): a SCARA / 4-axis palletiser, or a 5-axis arm.

    Flange orientations (base frame), the flange's z axis pointing down:

    - ``"scara"``: ``Rz(yaw_i) @ Rx(pi)``, yaw uniform in +- ``yaw_range_deg``: every rotation is about the base
      z axis, so the translation of X (and Y) along it is not determined by the motion
      (``handeyecal.lowdof``). ``wobble_deg`` > 0 tilts each flange by a random rotation about the base x and y
      axes (normal, that sigma per axis, degrees): a nearly-SCARA motion whose rotation axes span a few degrees;
    - ``"five_axis"``: ``Rz(yaw_i) @ Ry(pitch_i) @ Rx(pi) @ Rz(roll_i)``: base yaw, a wrist pitch uniform in
      +- ``pitch_range_deg`` and a tool roll (a 5-axis arm's J1, J2+J3+J4 and J5): rotations about several axes,
      every component determined;
    - ``"gantry"``: ``Rz(c_i) @ Ry(b_i) @ Rx(pi)``: a Cartesian robot (translations along the base x, y, z) with a
      two-axis wrist, C about the vertical (uniform in +- ``yaw_range_deg``) then B tilting about the turned
      horizontal axis (uniform in +- ``pitch_range_deg``): rotations about two axes, which determine every
      component (a gantry with a one-axis wrist, C only, is the ``"scara"`` pose set: one rotation axis).

    Positions follow the orientations so that the camera sees the target: eye-in-hand, the camera (on the flange,
    looking along its z, down) is placed on its optical axis at ``distance_m`` from the target centre on a table;
    eye-to-hand, the camera looks up from below the workspace and the target (under the flange, face down) is
    placed on the camera's line of sight, within 5 degrees of its optical axis.

    Parameters
    ----------
    setup : {"eye_in_hand", "eye_to_hand"}
    n_views : int
    robot : {"scara", "five_axis", "gantry"}
    rng : numpy.random.Generator or int or None
    distance_m : (float, float)
        Range of camera-to-target-centre distances, metres.
    wobble_deg, yaw_range_deg, pitch_range_deg : float
        Degrees (above).
    target_center : (float, float, float)
        The target point the camera aims at, target frame, metres.
    X, Y : ndarray, shape (4, 4), optional
        Ground truth; realistic random ones by default (see :class:`PoseScene`).

    Returns
    -------
    PoseScene
    """
    if setup not in SETUPS:
        raise ValueError(f"setup: expected one of {SETUPS}, got {setup!r}")
    if robot not in LOW_DOF_ROBOTS:
        raise ValueError(f"robot: expected 'arm' or one of {LOW_DOF_ROBOTS}, got {robot!r}")
    rng = np.random.default_rng(rng)
    down = so3_exp([np.pi, 0.0, 0.0])
    yaw = np.deg2rad(yaw_range_deg) * rng.uniform(-1.0, 1.0, n_views)
    R = so3_exp(np.c_[np.zeros((n_views, 2)), yaw]) @ down
    if robot == "gantry":
        tilt = np.deg2rad(pitch_range_deg) * rng.uniform(-1.0, 1.0, n_views)
        R = (so3_exp(np.c_[np.zeros((n_views, 2)), yaw]) @ so3_exp(np.c_[np.zeros(n_views), tilt,
                                                                          np.zeros(n_views)]) @ down)
    if robot == "five_axis":
        pitch = np.deg2rad(pitch_range_deg) * rng.uniform(-1.0, 1.0, n_views)
        roll = rng.uniform(-np.pi, np.pi, n_views)
        R = (so3_exp(np.c_[np.zeros((n_views, 2)), yaw]) @ so3_exp(np.c_[np.zeros(n_views), pitch,
                                                                           np.zeros(n_views)])
             @ down @ so3_exp(np.c_[np.zeros((n_views, 2)), roll]))
    if wobble_deg > 0:
        R = so3_exp(np.c_[rng.normal(scale=np.deg2rad(wobble_deg), size=(n_views, 2)), np.zeros(n_views)]) @ R
    dists = rng.uniform(*distance_m, n_views)
    c_t = np.asarray(target_center, dtype=float)  # the target point the camera aims at (target frame)
    E = np.tile(np.eye(4), (n_views, 1, 1))
    E[:, :3, :3] = R
    if setup == "eye_in_hand":
        if X is None:  # camera a few cm off the flange axis, looking along the flange z, small tilt, any roll
            X = make_transform(_random_rotation_near(rng, [0.0, 0.0, rng.uniform(-np.pi, np.pi)], 4.0),
                               rng.normal([0.05, -0.02, 0.08], 0.02))
        if Y is None:  # target on the table, printed face up (its z points down, into the table)
            Y = make_transform(so3_exp([np.pi, 0.0, 0.0]) @ so3_exp([0.0, 0.0, rng.uniform(-np.pi, np.pi)]),
                               rng.normal([0.4, 0.1, 0.0], [0.05, 0.05, 0.01]))
        c_base = Y[:3, :3] @ c_t + Y[:3, 3]
        R_cam = R @ X[:3, :3]
        aim = c_base + np.c_[rng.normal(scale=0.03, size=(n_views, 2)), np.zeros(n_views)]
        p_cam = aim - dists[:, None] * R_cam[:, :, 2]
        E[:, :3, 3] = p_cam - R @ X[:3, 3]
        T_cam_target = invert(E @ X) @ Y
    else:
        if X is None:  # camera below the workspace looking up (base z), any roll
            X = make_transform(so3_exp([0.0, 0.0, rng.uniform(-np.pi, np.pi)])
                               @ so3_exp(rng.normal(scale=np.deg2rad(2.0), size=3)),
                               rng.normal([0.35, 0.0, -0.1], 0.02))
        if Y is None:  # target under the flange, face down (its z points up, into the board, away from the camera)
            R_Y = so3_exp([np.pi, 0.0, 0.0]) @ so3_exp([0.0, 0.0, rng.uniform(-np.pi, np.pi)])
            Y = make_transform(R_Y, rng.normal([0.0, 0.0, 0.06], [0.01, 0.01, 0.01]) - R_Y @ c_t)
        # line of sight within 5 deg of the optical axis (base frame)
        u = so3_exp(np.c_[rng.normal(scale=np.deg2rad(5.0), size=(n_views, 2)), np.zeros(n_views)]) @ X[:3, 2]
        c_goal = X[:3, 3] + dists[:, None] * u  # where the target centre goes (base)
        E[:, :3, 3] = c_goal - R @ (Y[:3, :3] @ c_t + Y[:3, 3])
        T_cam_target = invert(X) @ E @ Y
    return PoseScene(setup=setup, X=np.asarray(X, float), Y=np.asarray(Y, float), T_base_ee=E,
                     T_cam_target=T_cam_target)


def perturb_robot(T_base_ee: Array, rot_deg: float, trans_mm: float, rng: np.random.Generator) -> Array:
    """Flange poses with isotropic noise in the flange frame: ``T_base_ee @ exp((omega, v))``, shape (N, 4, 4)."""
    n = T_base_ee.shape[0]
    xi = np.concatenate(
        [rng.normal(scale=np.deg2rad(rot_deg), size=(n, 3)), rng.normal(scale=trans_mm * 1e-3, size=(n, 3))], axis=1
    )
    return T_base_ee @ se3_exp(xi)


def perturb_camera(T_cam_target: Array, noise: NoiseModel, rng: np.random.Generator) -> Array:
    """Target poses with anisotropic camera noise, shape (N, 4, 4).

    Rotation noise (camera frame, about the target origin): sigma ``cam_rot_deg`` about x and y, and
    ``cam_rot_deg * cam_roll_factor`` about z. Translation noise (camera frame): ``cam_trans_mm`` in x, y and
    ``cam_trans_mm * cam_depth_factor`` in z.
    """
    n = T_cam_target.shape[0]
    rs = np.deg2rad(noise.cam_rot_deg) * np.array([1.0, 1.0, noise.cam_roll_factor])
    ts = noise.cam_trans_mm * 1e-3 * np.array([1.0, 1.0, noise.cam_depth_factor])
    R_delta = so3_exp(rng.normal(size=(n, 3)) * rs)
    out = T_cam_target.copy()
    out[:, :3, :3] = R_delta @ T_cam_target[:, :3, :3]
    out[:, :3, 3] = T_cam_target[:, :3, 3] + rng.normal(size=(n, 3)) * ts
    return out


def apply_outliers(T_base_ee: Array, noise: NoiseModel, rng: np.random.Generator) -> tuple[Array, NDArray[np.bool_]]:
    """Replace ``round(noise.outlier_fraction * N)`` random flange poses by grossly wrong ones.

    An outlier is ``T_base_ee @ exp((omega, v))`` with ``|omega| = outlier_rot_deg`` and ``|v| = outlier_trans_mm``
    in random directions (a wrong pose recorded).

    Returns
    -------
    T_base_ee : ndarray, shape (N, 4, 4)
        A copy with the outliers.
    outliers : ndarray of bool, shape (N,)
    """
    T_base_ee = np.array(T_base_ee, dtype=np.float64, copy=True)
    n_views = T_base_ee.shape[0]
    outliers = np.zeros(n_views, dtype=bool)
    n_out = int(round(noise.outlier_fraction * n_views))
    if n_out:
        idx = rng.choice(n_views, size=n_out, replace=False)
        outliers[idx] = True
        axes = rng.normal(size=(n_out, 3))
        axes /= np.linalg.norm(axes, axis=1, keepdims=True)
        dirs = rng.normal(size=(n_out, 3))
        dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
        xi = np.concatenate(
            [axes * np.deg2rad(noise.outlier_rot_deg), dirs * noise.outlier_trans_mm * 1e-3], axis=1
        )
        T_base_ee[idx] = T_base_ee[idx] @ se3_exp(xi)
    return T_base_ee, outliers


def simulate_poses(
    setup: str = "eye_in_hand",
    n_views: int = 20,
    noise: NoiseModel | None = None,
    *,
    rng: np.random.Generator | int | None = None,
    scale: float = 1.0,
    scale_drift: float = 0.0,
    segment_scales: tuple[float, ...] | None = None,
    **scene_kwargs,
) -> PoseDataset:
    """Simulate a hand-eye dataset at the pose level: a :func:`make_scene` plus measurement noise.

    Parameters
    ----------
    setup : {"eye_in_hand", "eye_to_hand"}
    n_views : int
    noise : NoiseModel, optional
        Noise-free when omitted.
    rng : numpy.random.Generator or int or None
        Seed or generator; the same seed gives the same dataset.
    scale : float
        Camera motion known only up to scale (monocular SfM, visual odometry): the measured target translations
        are those of the noisy metric poses times ``s_i = scale * exp(scale_drift * i / (N - 1))`` (measured
        units per metre; the camera noise scales with them, as a reconstruction's does). 1 for metric poses.
    scale_drift : float
        Change of log scale from the first view to the last (0: constant scale); ``0.05`` is a 5 % slow drift.
    segment_scales : tuple of float, optional
        The views split into ``len(segment_scales)`` consecutive runs of (nearly) equal length, run j's scale
        multiplied by ``segment_scales[j]`` (a visual odometry re-initialised between runs);
        ``PoseDataset.camera_segment`` labels them.
    **scene_kwargs
        Passed to :func:`make_scene`.

    Returns
    -------
    PoseDataset

    Examples
    --------
    >>> from handeyecal.simulate import NoiseModel, simulate_poses
    >>> ds = simulate_poses("eye_in_hand", 15, NoiseModel(robot_rot_deg=0.02, robot_trans_mm=0.1), rng=1)
    >>> ds.T_base_ee.shape, ds.scene.X_name
    ((15, 4, 4), 'T_ee_cam')
    """
    seed = rng if isinstance(rng, int) else None
    rng = np.random.default_rng(rng)
    noise = noise or NoiseModel()
    scene = make_scene(setup, n_views, rng=rng, **scene_kwargs)
    T_base_ee = perturb_robot(scene.T_base_ee, noise.robot_rot_deg, noise.robot_trans_mm, rng)
    T_cam_target = perturb_camera(scene.T_cam_target, noise, rng)
    T_base_ee, outliers = apply_outliers(T_base_ee, noise, rng)
    if not (np.isfinite(scale) and scale > 0 and np.isfinite(scale_drift)):
        raise ValueError(f"scale: expected a positive number and a finite drift, got {scale!r}, {scale_drift!r}")
    s = scale * np.exp(scale_drift * np.arange(n_views) / max(n_views - 1, 1))
    seg = np.zeros(n_views, np.intp)
    if segment_scales is not None:
        f = np.asarray(segment_scales, dtype=np.float64)
        if not (f.size and np.isfinite(f).all() and (f > 0).all()):
            raise ValueError(f"segment_scales: expected positive numbers, got {segment_scales!r}")
        seg = (np.arange(n_views) * f.size // n_views).astype(np.intp)
        s = s * f[seg]
    T_cam_target[:, :3, 3] *= s[:, None]
    return PoseDataset(scene=scene, T_base_ee=T_base_ee, T_cam_target=T_cam_target, noise=noise,
                       outliers=outliers, seed=seed, camera_scale=s, camera_segment=seg)


def monte_carlo_x_errors(
    setup: str,
    T_base_ee: Array,
    T_cam_target: Array,
    X: Array,
    Y: Array,
    camera: Any,
    object_points: Array,
    sigma_px: float,
    sigma_robot: tuple[float, float],
    n_trials: int,
    *,
    rng: np.random.Generator | int | None = None,
) -> Array:
    """Errors of the maximum-likelihood X over simulated corner measurements of fixed true poses.

    Each trial measures every target point of every view at its exact projection plus Gaussian noise
    ``sigma_px`` per image axis (what a detector returns from the rendered images, without the rendering), and
    records each flange pose with the robot noise (:func:`perturb_robot`); then estimates X and Y with
    :func:`handeyecal.refine.refine_reprojection` (the pipeline's estimator, noise scales given, Gaussian loss,
    started at the truth) and returns the error of X.

    Parameters
    ----------
    setup : {"eye_in_hand", "eye_to_hand"}
    T_base_ee, T_cam_target : ndarray, shape (N, 4, 4)
        True flange and target poses satisfying the setup's equation with X and Y, metres.
    X, Y : ndarray, shape (4, 4)
        The true transforms (``docs/conventions.md``).
    camera : CameraModel
    object_points : ndarray, shape (P, 3)
        The target's points, target frame, metres.
    sigma_px : float
        Corner noise, pixels.
    sigma_robot : (float, float)
        Flange noise per axis (rotation rad, translation m).
    n_trials : int
    rng : numpy.random.Generator or int or None

    Returns
    -------
    ndarray, shape (n_trials, 6)
        ``tangent_error(X_est, X)``: rotation (rad) then translation (m).
    """
    from ..refine import CornerObservations, refine_reprojection
    from ..refine.uncertainty import tangent_error

    rng = np.random.default_rng(rng)
    P = np.asarray(object_points, float)
    n = T_base_ee.shape[0]
    uv0 = camera.project(np.einsum("nij,pj->npi", T_cam_target[:, :3, :3], P) + T_cam_target[:, None, :3, 3])
    view = np.repeat(np.arange(n), P.shape[0])
    xyz = np.tile(P, (n, 1))
    out = np.empty((n_trials, 6))
    for k in range(n_trials):
        uv = uv0.reshape(-1, 2) + rng.normal(scale=sigma_px, size=(view.size, 2))
        E = perturb_robot(T_base_ee, np.rad2deg(sigma_robot[0]), sigma_robot[1] * 1e3, rng)
        res = refine_reprojection(CornerObservations(view, xyz, uv), E, camera, setup, X, Y, robust_loss=None,
                                  sigma_px=sigma_px, sigma_robot=sigma_robot, estimate_noise=False,
                                  reject_views=False, ransac=False, view_dof=None)
        out[k] = tangent_error(res.X, X)
    return out
