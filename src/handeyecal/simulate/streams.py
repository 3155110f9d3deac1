"""Simulated continuous capture: a robot stream and a camera stream on offset clocks, with exact ground truth.

The camera moves smoothly around the target (sums of sinusoids of azimuth, elevation, distance and roll about the
optical axis, so rotations are about varied axes), or the arm's joints do (``motion="joints"``, a built-in arm's
forward kinematics). The robot stream samples the flange pose at ``robot_rate_hz`` on the robot's clock with flange
pose noise; the camera stream gives the target pose at ``camera_rate_hz`` with PnP-like noise
(:func:`handeyecal.simulate.poses.perturb_camera`), stamped on the camera's clock: an image taken at robot time
``tau`` is stamped ``tau - offset_s`` plus timestamp jitter. Motion blur (the angle swept in the exposure) inflates
the noise of fast images and loses the ones beyond ``blur_fail_deg`` (a failed detection); frames are dropped at
random and in a burst; a few target poses are outliers (a wrong PnP solution). A visual-odometry / monocular-SfM
camera stream (``camera_scale``, ``camera_scale_drift``) has its translations multiplied by a scale that changes
slowly with the capture time (the noise scaled with them, as a reconstruction's is).

Writers: :func:`write_stream_csv` (``t`` and ``x, y, z, qw, qx, qy, qz``), :func:`write_tum` (TUM trajectory
format, ``t x y z qx qy qz qw``), :func:`write_joint_csv` and :func:`write_bag` (a ROS 2 bag made with the
``rosbags`` package: ``/tf`` with the flange pose, ``/tf_static``, a ``geometry_msgs/PoseStamped`` target pose
topic, ``sensor_msgs/JointState`` and ``sensor_msgs/CameraInfo``), so the readers are tested on files made without
ROS. Conventions: ``docs/conventions.md``.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..se3 import invert, make_transform, quaternion_wxyz, so3_exp, transform_from_rotvec
from ..streams.interpolate import TimedPoses
from .poses import NoiseModel, perturb_camera, perturb_robot

Array = NDArray[np.float64]

__all__ = ["SimulatedStreams", "simulate_streams", "write_bag", "write_joint_csv", "write_stream_csv",
           "write_stream_dataset", "write_tum"]

#: The default noise: a good arm (0.01 deg, 0.05 mm) and a PnP target pose (0.05 deg tilt, 0.2 mm lateral).
STREAM_NOISE = NoiseModel(robot_rot_deg=0.01, robot_trans_mm=0.05, cam_rot_deg=0.05, cam_trans_mm=0.2)


@dataclass(frozen=True)
class SimulatedStreams:
    """Two streams and their ground truth.

    Attributes
    ----------
    setup : str
    X, Y : ndarray, shape (4, 4)
        The true hand-eye transform and the other unknown (``T_ee_cam``, ``T_base_target`` eye-in-hand;
        ``T_base_cam``, ``T_ee_target`` eye-to-hand).
    robot : TimedPoses
        Measured ``T_base_ee`` on the robot's clock.
    camera : TimedPoses
        Measured ``T_cam_target`` on the camera's clock.
    offset_s : float
        The true offset (robot clock minus camera clock), seconds.
    t_capture : ndarray, shape (M,)
        Each camera sample's true capture time on the robot's clock, seconds.
    blur_deg : ndarray, shape (M,)
        Each camera sample's blur angle, degrees.
    outliers : ndarray of bool, shape (M,)
        Camera samples whose pose is an outlier.
    n_lost_blur, n_dropped : int
        Frames lost to blur, frames dropped (random and the burst), not in ``camera``.
    joints : ndarray, shape (N, J) or None
        The measured joint angles of the robot samples (``motion="joints"``), radians.
    T_cam_target_true : ndarray, shape (M, 4, 4)
        The true target pose of each camera sample (to render its image).
    robot_model : str or None
        The built-in arm of ``joints``.
    camera_scale : ndarray, shape (M,)
        Each camera sample's true scale, measured translation units per metre (its measured ``T_cam_target``
        translation is this times the metric one, noise included): ``camera_scale * exp(camera_scale_drift *
        t_capture / duration_s)`` of :func:`simulate_streams`; ones for a metric stream.
    """

    setup: str
    X: Array = field(repr=False)
    Y: Array = field(repr=False)
    robot: TimedPoses = field(repr=False)
    camera: TimedPoses = field(repr=False)
    offset_s: float
    t_capture: Array = field(repr=False)
    blur_deg: Array = field(repr=False)
    outliers: NDArray[np.bool_] = field(repr=False)
    n_lost_blur: int = 0
    n_dropped: int = 0
    joints: Array | None = field(default=None, repr=False)
    robot_model: str | None = None
    T_cam_target_true: Array | None = field(default=None, repr=False)
    camera_scale: Array = field(default_factory=lambda: np.ones(0), repr=False)


def _sines(t: Array, amp: Array, freq: Array, phase: Array) -> Array:
    """Sum of sinusoids: (len(t),) for amplitude / frequency (Hz) / phase arrays (K,)."""
    return (amp[None, :] * np.sin(2 * np.pi * freq[None, :] * t[:, None] + phase[None, :])).sum(axis=1)


def _look_at_many(eye: Array, target: Array, roll: Array) -> Array:
    """Camera poses (N, 4, 4) at ``eye`` (N, 3) looking at ``target`` (3,), image up near +z of the frame."""
    z = target[None, :] - eye
    z /= np.linalg.norm(z, axis=1, keepdims=True)
    up = np.array([0.0, 0.0, 1.0])
    x = np.cross(-up[None, :], z)
    x /= np.linalg.norm(x, axis=1, keepdims=True)
    y = np.cross(z, x)
    R = np.stack([x, y, z], axis=2) @ so3_exp(np.stack([np.zeros_like(roll), np.zeros_like(roll), roll], axis=1))
    return make_transform(R, eye)


class _Trajectory:
    """The true relative pose ``T_cam_target(tau)`` (pose motion) or joint angles ``q(tau)``, at robot times."""

    def __init__(self, rng: np.random.Generator, motion: str, robot_model: str | None, n_sines: int = 3,
                 speed: float = 1.0, sweep_deg_s: float = 0.0, amplitude: float = 1.0) -> None:
        self.motion = motion
        self.sweep = np.deg2rad(sweep_deg_s)
        k = n_sines
        if motion == "pose":
            # azimuth, elevation (rad), distance (m), roll (rad): amplitudes, frequencies 0.05-0.3 Hz
            amps = [np.deg2rad(35), np.deg2rad(15), 0.08, np.deg2rad(30)]
            self.p = [(amplitude * rng.uniform(0.4, 1.0, k) * a / np.sqrt(k), speed * rng.uniform(0.05, 0.3, k),
                       rng.uniform(0, 2 * np.pi, k)) for a in amps]
        else:
            from ..kinematics import get_robot

            self.arm = get_robot(robot_model or "ur5e")
            J = self.arm.n_joints
            self.q0 = np.asarray(self.arm.q_home, dtype=np.float64)
            self.p = [(rng.uniform(0.4, 1.0, k) * np.deg2rad(12) / np.sqrt(k), speed * rng.uniform(0.05, 0.3, k),
                       rng.uniform(0, 2 * np.pi, k)) for _ in range(J)]

    def cam_target(self, tau: Array) -> Array:
        """``T_cam_target`` (N, 4, 4) of the pose motion."""
        az, el, dist, roll = (_sines(tau, *p) for p in self.p)
        az = az + self.sweep * tau
        el = el + np.deg2rad(50)
        dist = dist + 0.5
        eye = np.stack([dist * np.cos(el) * np.cos(az), dist * np.cos(el) * np.sin(az), dist * np.sin(el)], axis=1)
        centre = np.array([0.1, 0.07, 0.0])
        # target frame: z into the board (down in this frame: the camera looks from +z)
        T_target_cam = _look_at_many(eye, np.zeros(3), roll)
        flip = make_transform(np.diag([1.0, -1.0, -1.0]), centre)  # T_target_F: F's origin at the board centre
        return invert(flip @ T_target_cam)

    def joints(self, tau: Array) -> Array:
        """Joint angles (N, J), radians."""
        return self.q0[None, :] + np.stack([_sines(tau, *p) for p in self.p], axis=1)


def _unknowns(setup: str, rng: np.random.Generator) -> tuple[Array, Array]:
    """Plausible true X, Y (the flange-to-camera offset of a wrist camera; a target half a metre away)."""
    X = transform_from_rotvec(rng.normal(scale=0.1, size=3), np.array([0.03, -0.05, 0.08]) + rng.normal(0, .01, 3))
    Y = transform_from_rotvec(rng.normal(scale=0.5, size=3), np.array([0.6, 0.1, 0.05]) + rng.normal(0, .05, 3))
    return (X, Y) if setup == "eye_in_hand" else (Y, X)


def simulate_streams(
    setup: str = "eye_in_hand",
    *,
    duration_s: float = 30.0,
    robot_rate_hz: float = 250.0,
    camera_rate_hz: float = 30.0,
    offset_s: float = 0.0,
    jitter_s: float = 0.5e-3,
    robot_jitter_s: float = 0.0,
    drop_fraction: float = 0.03,
    burst_s: float = 0.5,
    outlier_fraction: float = 0.01,
    noise: NoiseModel = STREAM_NOISE,
    exposure_s: float = 0.005,
    blur_fail_deg: float = 1.0,
    blur_ref_deg: float = 0.1,
    robot_gap: tuple[float, float] | None = None,
    motion: str = "pose",
    robot_model: str | None = None,
    camera_scale: float = 1.0,
    camera_scale_drift: float = 0.0,
    speed: float = 1.0,
    sweep_deg_s: float = 0.0,
    amplitude: float = 1.0,
    rng: np.random.Generator | int | None = 0,
) -> SimulatedStreams:
    """Simulate a robot stream and a camera stream of one continuous motion.

    Parameters
    ----------
    setup : {"eye_in_hand", "eye_to_hand"}
    duration_s : float
        Length of the camera stream, seconds; the robot stream covers it with ``|offset_s| + 1.5`` s either side.
    robot_rate_hz, camera_rate_hz : float
        Sampling rates, Hz.
    offset_s : float
        Clock offset (robot clock minus camera clock), seconds.
    jitter_s : float
        Standard deviation of the camera timestamps' error (the capture moment is exact), seconds.
    robot_jitter_s : float
        Standard deviation of the robot timestamps' error, seconds.
    drop_fraction : float
        Fraction of camera frames dropped at random.
    burst_s : float
        Length of one burst of consecutive dropped camera frames (0: none), seconds.
    outlier_fraction : float
        Fraction of camera frames whose target pose is grossly wrong (``noise.outlier_rot_deg``,
        ``noise.outlier_trans_mm``).
    noise : NoiseModel
        Robot and camera noise (one sigma; the camera's is that of a sharp image).
    exposure_s : float
        The exposure, seconds; the camera noise of an image blurred by ``b`` is multiplied by
        ``sqrt(1 + (b / blur_ref_deg)^2)``.
    blur_fail_deg : float
        Images blurred by more are lost (the target not found).
    robot_gap : (start, length) or None
        A gap in the robot stream (robot-clock seconds), for the gap refusal.
    motion : {"pose", "joints"}
        Smooth motion of the camera around the target, or of the arm's joints (``robot_model``, default
        ``"ur5e"``; the robot stream then carries the joint angles too).
    camera_scale : float
        The camera stream known only up to scale (monocular SfM, visual odometry): its translations are the noisy
        metric ones times ``s(tau) = camera_scale * exp(camera_scale_drift * tau / duration_s)``, ``tau`` the
        capture time on the robot's clock (measured units per metre). 1 for a metric stream.
    camera_scale_drift : float
        Change of log scale over the stream (``tau`` from 0 to ``duration_s``); 0 for a constant scale.
    speed : float
        Multiplies the motion's frequencies (0.05-0.3 Hz at 1): the same path, ``speed`` times faster (the
        same random draws otherwise, so a fast stream is comparable with a slow one).
    sweep_deg_s : float
        With ``motion="pose"``: the camera also circles the target at this azimuth rate, degrees per second (a
        sweep: the velocity has a steady part, so a clock offset error moves every pose the same way).
    amplitude : float
        With ``motion="pose"``: multiplies the sinusoids' amplitudes (azimuth 35 deg, elevation 15 deg, distance
        80 mm, roll 30 deg at most at 1).
    rng : Generator, int or None

    Returns
    -------
    SimulatedStreams

    Raises
    ------
    ValueError
        A scale that is not positive or a drift that is not finite.
    """
    if not (np.isfinite(camera_scale) and camera_scale > 0 and np.isfinite(camera_scale_drift)):
        raise ValueError(f"camera scale: expected a positive number and a finite drift, got {camera_scale!r}, "
                         f"{camera_scale_drift!r}")
    rng = np.random.default_rng(rng)
    X, Y = _unknowns(setup, rng)
    if not (np.isfinite(speed) and speed > 0):
        raise ValueError(f"speed: expected a positive number, got {speed!r}")
    traj = _Trajectory(rng, motion, robot_model, speed=speed, sweep_deg_s=sweep_deg_s,
                        amplitude=amplitude)
    if motion == "joints":  # the unknowns put the target half a metre in front of the camera at the home pose
        E0 = traj.arm.fk(traj.q0)
        C0 = make_transform(np.diag([1.0, -1.0, -1.0]) @ so3_exp(np.array([np.pi, 0, 0])), [-0.1, -0.07, 0.5])
        if setup == "eye_in_hand":
            X = transform_from_rotvec(np.zeros(3), [0.0, -0.06, 0.05])
            Y = E0 @ X @ C0
        else:
            Y = transform_from_rotvec(np.zeros(3), [0.0, 0.0, 0.05])
            X = E0 @ Y @ invert(C0)

    def truth(tau: Array) -> tuple[Array, Array, Array | None]:
        """True (T_base_ee, T_cam_target, q) at robot times."""
        if motion == "pose":
            C = traj.cam_target(tau)
            E = Y @ invert(C) @ invert(X) if setup == "eye_in_hand" else X @ C @ invert(Y)
            return E, C, None
        q = traj.joints(tau)
        E = traj.arm.fk(q)
        C = invert(X) @ invert(E) @ Y if setup == "eye_in_hand" else invert(X) @ E @ Y
        return E, C, q

    pad = abs(offset_s) + 1.5
    tr = np.arange(-pad, duration_s + pad, 1.0 / robot_rate_hz)
    if robot_gap is not None:
        tr = tr[(tr < robot_gap[0]) | (tr > robot_gap[0] + robot_gap[1])]
    E_true, _, q_true = truth(tr)
    E_meas = perturb_robot(E_true, noise.robot_rot_deg, noise.robot_trans_mm, rng)
    t_rob = tr + (rng.normal(0, robot_jitter_s, tr.size) if robot_jitter_s > 0 else 0.0)
    t_rob = np.maximum.accumulate(t_rob + np.arange(tr.size) * 1e-12)
    q_meas = None if q_true is None else q_true + rng.normal(0, np.deg2rad(noise.robot_rot_deg) / 3, q_true.shape)
    if q_meas is not None:
        E_meas = traj.arm.fk(q_meas)

    tau = np.arange(0.0, duration_s, 1.0 / camera_rate_hz)  # capture moments, robot clock
    _, C_true, _ = truth(tau)
    # blur: the angle swept in the exposure, from the true motion
    h = 1e-3
    Ea, _, _ = truth(tau - h / 2)
    Eb, _, _ = truth(tau + h / 2)
    from ..se3 import so3_log

    om = np.linalg.norm(so3_log(np.einsum("nji,njk->nik", Ea[:, :3, :3], Eb[:, :3, :3])), axis=1) / h
    vel = np.linalg.norm(Eb[:, :3, 3] - Ea[:, :3, 3], axis=1) / h
    blur = np.rad2deg(exposure_s * (om + vel / np.linalg.norm(C_true[:, :3, 3], axis=1)))
    factor = np.sqrt(1.0 + (blur / blur_ref_deg) ** 2)
    C_meas = C_true.copy()
    unit = perturb_camera(C_true, noise, rng)
    # scale each image's noise by its blur factor (the perturbation's log, scaled)
    from ..se3 import se3_exp, se3_log

    d = se3_log(unit @ invert(C_true))
    C_meas = se3_exp(d * factor[:, None]) @ C_true
    out = rng.random(tau.size) < outlier_fraction
    if out.any():
        k = int(out.sum())
        ax = rng.normal(size=(k, 3))
        ax /= np.linalg.norm(ax, axis=1, keepdims=True)
        bad = transform_from_rotvec(ax * np.deg2rad(noise.outlier_rot_deg), rng.normal(size=(k, 3))
                                    * noise.outlier_trans_mm * 1e-3 / np.sqrt(3))
        C_meas[out] = bad @ C_meas[out]
    scale = camera_scale * np.exp(camera_scale_drift * tau / duration_s)
    C_meas[:, :3, 3] *= scale[:, None]
    keep = blur <= blur_fail_deg
    n_blur = int((~keep).sum())
    drop = rng.random(tau.size) < drop_fraction
    if burst_s > 0:
        b0 = rng.uniform(0.3, 0.7) * duration_s
        drop |= (tau >= b0) & (tau < b0 + burst_s)
    drop &= keep
    keep &= ~drop
    stamps = tau - offset_s + (rng.normal(0, jitter_s, tau.size) if jitter_s > 0 else 0.0)
    keep &= np.r_[True, np.diff(stamps) > 0]  # jitter larger than a period would reorder frames: drop those
    robot = TimedPoses(t_rob, E_meas, "simulated robot stream")
    camera = TimedPoses(stamps[keep], C_meas[keep], "simulated camera stream")
    return SimulatedStreams(setup, X, Y, robot, camera, float(offset_s), tau[keep], blur[keep], out[keep], n_blur,
                            int(drop.sum()), q_meas, None if q_meas is None else traj.arm.name, C_true[keep],
                            scale[keep])


# ----------------------------------------------------------------------------------------------------------------
# writers
# ----------------------------------------------------------------------------------------------------------------
def _atomic_text(path: str | os.PathLike[str], text: str) -> None:
    from ..io.atomic import atomic_write_text

    atomic_write_text(Path(path), text)


def write_stream_csv(path: str | os.PathLike[str], stream: TimedPoses, length_unit: str = "m") -> None:
    """A CSV with a header ``t,x,y,z,qw,qx,qy,qz``: seconds, translation in ``length_unit`` (m or mm)."""
    s = 1e3 if length_unit == "mm" else 1.0
    q = quaternion_wxyz(stream.T[:, :3, :3])
    p = stream.T[:, :3, 3] * s
    lines = ["t,x,y,z,qw,qx,qy,qz"]
    lines += [f"{t:.9f}," + ",".join(f"{v:.9g}" for v in (*pp, *qq)) for t, pp, qq in zip(stream.t, p, q, strict=True)]
    _atomic_text(path, "\n".join(lines) + "\n")


def write_tum(path: str | os.PathLike[str], stream: TimedPoses) -> None:
    """The TUM trajectory format: ``timestamp tx ty tz qx qy qz qw`` per line, seconds and metres."""
    q = quaternion_wxyz(stream.T[:, :3, :3])
    p = stream.T[:, :3, 3]
    lines = ["# timestamp tx ty tz qx qy qz qw"]
    lines += [f"{t:.9f} " + " ".join(f"{v:.9g}" for v in (*pp, qq[1], qq[2], qq[3], qq[0]))
              for t, pp, qq in zip(stream.t, p, q, strict=True)]
    _atomic_text(path, "\n".join(lines) + "\n")


def write_joint_csv(path: str | os.PathLike[str], t: Array, q: Array, unit: str = "rad") -> None:
    """A CSV with a header ``t,q1,...,qJ``: seconds, joint angles in ``unit`` (rad or deg)."""
    qq = np.rad2deg(q) if unit == "deg" else q
    lines = ["t," + ",".join(f"q{j + 1}" for j in range(q.shape[1]))]
    lines += [f"{tt:.9f}," + ",".join(f"{v:.9g}" for v in row) for tt, row in zip(t, qq, strict=True)]
    _atomic_text(path, "\n".join(lines) + "\n")


def write_bag(
    path: str | os.PathLike[str],
    robot: TimedPoses | None = None,
    camera: TimedPoses | None = None,
    *,
    parent_frame: str = "base",
    child_frame: str = "tool0",
    tf_topic: str = "/tf",
    pose_topic: str = "/target_pose",
    camera_frame: str = "camera",
    joints: tuple[Array, Array, list[str]] | None = None,
    joint_topic: str = "/joint_states",
    camera_info: Any = None,
    camera_info_topic: str = "/camera_info",
    static: dict[tuple[str, str], Array] | None = None,
    images: tuple[Array, list[NDArray[np.uint8]]] | None = None,
    image_topic: str = "/camera/image_raw",
    compressed: bool = False,
    tf_chain: list[tuple[str, str, str]] | None = None,
) -> None:
    """Write streams into a new ROS 2 bag (a folder) with the ``rosbags`` package (no ROS needed).

    Parameters
    ----------
    path : path
        The bag folder; it must not exist.
    robot : TimedPoses, optional
        ``T_parent_child`` as ``tf2_msgs/TFMessage`` on ``tf_topic`` (header stamp = sample time).
    camera : TimedPoses, optional
        ``T_cam_target`` as ``geometry_msgs/PoseStamped`` on ``pose_topic`` (frame ``camera_frame``).
    joints : (t (N,), q (N, J) radians, names), optional
        ``sensor_msgs/JointState`` on ``joint_topic``.
    camera_info : CameraModel, optional
        One ``sensor_msgs/CameraInfo`` on ``camera_info_topic``.
    static : mapping {(parent, child): (4, 4)}, optional
        Transforms on ``/tf_static`` (one message, at the start).
    images : (t (M,), list of (H, W) uint8 arrays), optional
        Grey images on ``image_topic``: ``sensor_msgs/Image`` (mono8), or ``CompressedImage`` (PNG) with
        ``compressed``.
    tf_chain : list of (parent, child, kind), optional
        The robot transform ``T_parent_frame_child_frame`` published as a chain of TF edges instead of one: the
        edges in order from ``parent_frame`` to ``child_frame``, ``kind`` ``"static"`` (a fixed transform on
        ``/tf_static``), ``"dynamic"`` (on ``tf_topic`` at every robot sample, all the dynamic edges of a sample in
        one message, as ``robot_state_publisher`` does), ``"inverted"`` (dynamic, published as ``child -> parent``)
        or ``"sparse"`` (dynamic, at every second robot sample only). Every dynamic edge but the last moves on its
        own (a smooth swing); the last one is what makes the chain's product the robot pose at each sample.

    Stream times are seconds; negative times are shifted so the bag starts at 1000 s (ROS stamps are unsigned),
    the same shift for every stream.
    """
    from rosbags.rosbag2 import Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    M = ts.types
    Header, Time = M["std_msgs/msg/Header"], M["builtin_interfaces/msg/Time"]
    Vec, Quat = M["geometry_msgs/msg/Vector3"], M["geometry_msgs/msg/Quaternion"]
    Point, Pose = M["geometry_msgs/msg/Point"], M["geometry_msgs/msg/Pose"]
    TS, TF = M["geometry_msgs/msg/TransformStamped"], M["tf2_msgs/msg/TFMessage"]
    Transform, PoseStamped = M["geometry_msgs/msg/Transform"], M["geometry_msgs/msg/PoseStamped"]
    shift = 1000.0

    def stamp(t: float) -> Any:
        ns = int(round((t + shift) * 1e9))
        return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)

    def quat(R: Array) -> Any:
        w, x, y, z = quaternion_wxyz(R)
        return Quat(x=float(x), y=float(y), z=float(z), w=float(w))

    def tfs(t: float, T: Array, parent: str, child: str) -> Any:
        p = T[:3, 3]
        return TS(header=Header(stamp=stamp(t), frame_id=parent), child_frame_id=child,
                  transform=Transform(translation=Vec(x=float(p[0]), y=float(p[1]), z=float(p[2])),
                                      rotation=quat(T[:3, :3])))

    msgs: list[tuple[float, str, Any, str]] = []
    t_first = min([s.t[0] for s in (robot, camera) if s is not None] + ([joints[0][0]] if joints else []))
    if static:
        msgs.append((t_first, "/tf_static", TF(transforms=[tfs(t_first, T, a, b) for (a, b), T in static.items()]),
                     "tf2_msgs/msg/TFMessage"))
    if robot is not None and tf_chain:
        msgs += _chain_messages(robot, tf_chain, parent_frame, child_frame, tf_topic, tfs, TF, t_first)
    elif robot is not None:
        msgs += [(t, tf_topic, TF(transforms=[tfs(t, T, parent_frame, child_frame)]), "tf2_msgs/msg/TFMessage")
                 for t, T in zip(robot.t, robot.T, strict=True)]
    if camera is not None:
        for t, T in zip(camera.t, camera.T, strict=True):
            p = T[:3, 3]
            msgs.append((t, pose_topic, PoseStamped(header=Header(stamp=stamp(t), frame_id=camera_frame),
                                                    pose=Pose(position=Point(x=float(p[0]), y=float(p[1]),
                                                                             z=float(p[2])),
                                                              orientation=quat(T[:3, :3]))),
                         "geometry_msgs/msg/PoseStamped"))
    if joints is not None:
        JS = M["sensor_msgs/msg/JointState"]
        tj, qj, names = joints
        for t, q in zip(tj, qj, strict=True):
            msgs.append((t, joint_topic, JS(header=Header(stamp=stamp(t), frame_id=""), name=list(names),
                                            position=np.asarray(q, dtype=np.float64),
                                            velocity=np.zeros(0), effort=np.zeros(0)), "sensor_msgs/msg/JointState"))
    if camera_info is not None:
        CI, ROI = M["sensor_msgs/msg/CameraInfo"], M["sensor_msgs/msg/RegionOfInterest"]
        K = np.asarray(camera_info.K, dtype=np.float64)
        P = np.zeros((3, 4))
        P[:, :3] = K
        msgs.append((t_first, camera_info_topic, CI(
            header=Header(stamp=stamp(t_first), frame_id=camera_frame), height=int(camera_info.height),
            width=int(camera_info.width), distortion_model="plumb_bob",
            d=np.asarray(camera_info.dist, dtype=np.float64), k=K.ravel(), r=np.eye(3).ravel(), p=P.ravel(),
            binning_x=0, binning_y=0, roi=ROI(x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)),
            "sensor_msgs/msg/CameraInfo"))
    if images is not None:
        import cv2

        ti, ims = images
        for t, im in zip(ti, ims, strict=True):
            hdr = Header(stamp=stamp(t), frame_id=camera_frame)
            if compressed:
                _, buf = cv2.imencode(".png", im)
                msgs.append((t, image_topic, M["sensor_msgs/msg/CompressedImage"](
                    header=hdr, format="png", data=np.asarray(buf, dtype=np.uint8).ravel()),
                    "sensor_msgs/msg/CompressedImage"))
            else:
                msgs.append((t, image_topic, M["sensor_msgs/msg/Image"](
                    header=hdr, height=im.shape[0], width=im.shape[1], encoding="mono8", is_bigendian=0,
                    step=im.shape[1], data=np.ascontiguousarray(im, dtype=np.uint8).ravel()),
                    "sensor_msgs/msg/Image"))
    msgs.sort(key=lambda m: m[0])
    with Writer(Path(path), version=9) as w:
        conns: dict[str, Any] = {}
        for _, topic, _, typ in msgs:
            if topic not in conns:
                conns[topic] = w.add_connection(topic, typ, typestore=ts)
        for t, topic, msg, typ in msgs:
            w.write(conns[topic], int(round((t + shift) * 1e9)), ts.serialize_cdr(msg, typ))


def _chain_messages(robot: TimedPoses, chain: list[tuple[str, str, str]], parent: str, child: str, topic: str,
                    tfs: Any, TF: Any, t_first: float) -> list[tuple[float, str, Any, str]]:
    """The TF messages of :func:`write_bag`'s ``tf_chain``: ``(t, topic, message, type)``."""
    kinds = ("static", "dynamic", "inverted", "sparse")
    linked = all(chain[j][1] == chain[j + 1][0] for j in range(len(chain) - 1))
    if chain[0][0] != parent or chain[-1][1] != child or not linked:
        raise ValueError(f"tf_chain: expected edges from {parent!r} to {child!r}, each starting where the previous "
                         f"ends, got {chain!r}")
    if any(k not in kinds for _, _, k in chain):
        raise ValueError(f"tf_chain: edge kinds are {', '.join(kinds)}, got {[k for _, _, k in chain]!r}")
    dyn = [j for j, (_, _, k) in enumerate(chain) if k != "static"]
    if not dyn:
        raise ValueError("tf_chain: needs at least one dynamic edge")
    n, t = len(robot), robot.t
    E = np.empty((len(chain), n, 4, 4))
    for j, (_, _, k) in enumerate(chain):
        if k == "static":  # a fixed link transform
            E[j] = transform_from_rotvec(np.array([0.3, -0.2, 0.5]) * (j + 1) / len(chain),
                                         np.array([0.05, 0.02, 0.1 * (j + 1)]))
        elif j != dyn[-1]:  # a joint swinging on its own
            ang = 0.4 * np.sin(2 * np.pi * 0.3 * t + j)
            E[j] = transform_from_rotvec(np.stack([0.3 * ang, 0.2 * ang, ang], axis=1),
                                         np.array([0.0, 0.0, 0.08]))
    last = dyn[-1]
    before = np.tile(np.eye(4), (n, 1, 1))
    for j in range(last):
        before = before @ E[j]
    after = np.tile(np.eye(4), (n, 1, 1))
    for j in range(len(chain) - 1, last, -1):
        after = E[j] @ after
    E[last] = invert(before) @ robot.T @ invert(after)
    out: list[tuple[float, str, Any, str]] = []
    static = [tfs(t_first, E[j][0], a, b) for j, (a, b, k) in enumerate(chain) if k == "static"]
    if static:
        out.append((t_first, "/tf_static", TF(transforms=static), "tf2_msgs/msg/TFMessage"))
    for i in range(n):
        tr = []
        for j, (a, b, k) in enumerate(chain):
            if k == "static" or (k == "sparse" and i % 2):
                continue
            tr.append(tfs(t[i], invert(E[j][i]), b, a) if k == "inverted" else tfs(t[i], E[j][i], a, b))
        out.append((t[i], topic, TF(transforms=tr), "tf2_msgs/msg/TFMessage"))
    return out


def write_stream_dataset(out: str | os.PathLike[str], *, setup: str = "eye_in_hand", duration_s: float = 30.0,
                         robot_rate_hz: float = 250.0, camera_rate_hz: float = 30.0, offset_s: float = 0.1,
                         camera_scale: float = 1.0, camera_scale_drift: float = 0.0, seed: int = 0,
                         overwrite: bool = False) -> Path:
    """A continuous-capture dataset folder (``handeyecal simulate --streams``): ``rec/`` (a ROS 2 bag: ``/tf``
    ``base -> tool0`` and ``/target_pose``), ``robot.csv`` and ``camera.tum`` (the same streams), ``config.yaml``
    (a ``streams:`` config reading the bag) and ``ground_truth.json`` (X, Y, the offset in seconds).

    With ``camera_scale`` / ``camera_scale_drift`` (:func:`simulate_streams`: a visual-odometry camera stream) the
    config sets ``camera_motion_scale: unknown`` (``drift`` with a drift) and the ground truth gives the scale model
    and each camera sample's scale.

    Raises
    ------
    UsageError
        ``out`` exists and is not empty, without ``overwrite``.
    """
    import json
    import shutil

    from ..errors import UsageError
    from ..io.atomic import atomic_write_text

    path = Path(out)
    if path.exists() and any(path.iterdir()):
        if not overwrite:
            raise UsageError(f"--out: {path} is not empty; give --overwrite to replace it")
        shutil.rmtree(path)
    path.mkdir(parents=True, exist_ok=True)
    s = simulate_streams(setup, duration_s=duration_s, robot_rate_hz=robot_rate_hz, camera_rate_hz=camera_rate_hz,
                         offset_s=offset_s, camera_scale=camera_scale, camera_scale_drift=camera_scale_drift,
                         rng=seed)
    scaled = camera_scale != 1.0 or camera_scale_drift != 0.0
    mode = "drift" if camera_scale_drift != 0.0 else "unknown"
    scale_yaml = (f"# the camera stream known only up to scale (scale {camera_scale:g}, log drift "
                  f"{camera_scale_drift:g})\ncamera_motion_scale: {mode}\n") if scaled else ""
    write_bag(path / "rec", s.robot, s.camera)
    write_stream_csv(path / "robot.csv", s.robot)
    write_tum(path / "camera.tum", s.camera)
    atomic_write_text(path / "config.yaml", (
        f"# simulated continuous capture: offset {1e3 * offset_s:g} ms (robot clock minus camera clock)\n"
        f"setup: {setup}\n"
        f"{scale_yaml}"
        "streams:\n"
        "  robot: {file: rec, format: bag, topic: /tf, parent_frame: base, child_frame: tool0}\n"
        "  camera: {file: rec, format: bag, topic: /target_pose}\n"
        "  # the same streams as files: robot: {file: robot.csv, format: xyz_quat}, camera: {file: camera.tum, "
        "format: tum}\n"))
    atomic_write_text(path / "ground_truth.json", json.dumps({
        "setup": setup, "X": s.X.tolist(), "Y": s.Y.tolist(), "offset_s": s.offset_s,
        "n_camera": len(s.camera), "n_robot": len(s.robot), "n_outliers": int(s.outliers.sum()),
        "n_lost_blur": s.n_lost_blur, "n_dropped": s.n_dropped,
        "camera_scale": camera_scale, "camera_scale_drift": camera_scale_drift,
        "camera_scale_model": "s(tau) = camera_scale * exp(camera_scale_drift * tau / duration_s), tau the capture "
                              "time on the robot clock, s in measured camera translation units per metre",
        "duration_s": duration_s, "camera_t_capture_s": s.t_capture.tolist(),
        "camera_scale_per_sample": s.camera_scale.tolist()}, indent=2) + "\n")
    return path
