"""The dataset config file: one YAML file that says what was measured and how (the reference:
``src/handeyecal/data/config.md``, printed by ``handeyecal config-help``).

:func:`load_config` checks the whole file before anything runs: unknown keys (typos such as ``sqaure``), missing
files, globs that match nothing and contradictory settings are :class:`~handeyecal.errors.ConfigError` (exit
code 2), with the key at fault and the valid choices. :func:`load_pose_tables` then reads the poses and checks
that there is one per image (:class:`~handeyecal.errors.DataError`, exit code 3, otherwise).

Paths in the config are relative to the config file's folder.
"""

from __future__ import annotations

import copy
import math
import os
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..camera import FISHEYE_NAMES, PINHOLE_NAMES, CameraModel
from ..errors import ConfigError, DataError
from ..lowdof import make_priors
from ..problem import SETUPS, frame_names
from ..targets import TARGET_TYPES, TargetSpec
from . import expand_paths, parse_yaml, read_text, to_float, yaml_line_numbers
from .covariance import CovarianceSpec, load_pose_covariances
from .intrinsics import load_intrinsics
from .joints import JointSpec, JointTable, load_joints
from .poses import LENGTH_UNITS, PoseSpec, PoseTable, check_keys, load_poses

__all__ = [
    "CONFIG_KEYS",
    "SETUPS",
    "CalibrationConfig",
    "PlanConfig",
    "load_config",
    "load_plan_config",
    "load_pose_tables",
    "load_timestamps",
    "parse_config",
]

CONFIG_KEYS = (
    "setup",
    "images",
    "target",
    "camera",
    "robot_poses",
    "target_poses",
    "target_pose_covariance",
    "camera_motion_scale",
    "method",
    "frames",
    "uncertainty_points",
    "refine",
    "timestamps",
    "joints",
    "prior",
    "description",
    "plan",
    "streams",
)
#: Keys of the ``plan:`` block (``handeyecal plan``: pose planning).
PLAN_KEYS = ("robot", "workspace", "X", "Y", "distance_m", "max_tilt_deg", "min_separation_deg",
             "min_separation_mm", "sigma_px", "sigma_robot_rotation_deg", "sigma_robot_translation_mm", "criterion",
             "q_start", "candidates", "margin_px", "min_feature_px")
WORKSPACE_KEYS = ("min", "max", "cone_axis", "cone_deg")
TRANSFORM_KEYS = ("xyz", "rotvec_deg", "matrix")
#: Components of a ``prior:`` entry: the translation of X or Y along its parent frame's axes, millimetres.
PRIOR_KEYS = ("tx_mm", "ty_mm", "tz_mm")
#: Keys of the ``refine:`` block (the maximum-likelihood refinement of ``method: auto``).
REFINE_KEYS = ("intrinsics", "sigma_px", "sigma_robot_rotation_deg", "sigma_robot_translation_mm", "target_scale",
               "joint_offsets", "kinematics", "view_dof", "systematic")
#: Values of ``refine.kinematics`` (with a joints block): the joint zero offsets, or every identifiable DH
#: parameter (``handeyecal.refine.kinematic_model``); and the keys of its mapping form.
KINEMATICS_MODELS = ("offsets", "dh")
KINEMATICS_KEYS = ("model", "offset_prior_deg", "length_prior_mm", "twist_prior_deg")
#: The kinematic model when the config does not choose one.
DEFAULT_KINEMATICS = "dh"
#: Values of ``refine.target_scale``: estimate the target's true size when the scale check finds the configured
#: one wrong (``auto``), always, or never.
TARGET_SCALE_MODES = ("auto", "estimate", "fixed")
#: Values of ``camera_motion_scale`` (``target_poses`` or a ``streams:`` camera pose stream): metric target
#: poses, translations up to one unknown scale (monocular SfM / visual odometry), or up to a slowly drifting
#: scale (``calibrate_poses``).
CAMERA_MOTION_SCALES = ("known", "unknown", "drift")
#: Frame names written into the exports (ROS frame ids / URDF links), with their defaults.
DEFAULT_FRAMES = {"base": "base_link", "ee": "tool0", "camera": "camera_optical_frame", "target": "calib_target"}
TARGET_KEYS = (
    "type",
    "cols",
    "rows",
    "square",
    "marker",
    "spacing",
    "dictionary",
    "asymmetric",
    "tag_id",
    "first_id",
    "legacy",
    "length_unit",
)
CAMERA_KEYS = ("intrinsics", "model", "K", "dist", "width", "height")
CAMERA_MODELS = ("pinhole", "fisheye")

#: A target square or marker longer than this (metres) is taken as a unit error.
MAX_TARGET_LENGTH_M = 2.0


@dataclass(frozen=True)
class CalibrationConfig:
    """A parsed, checked dataset config.

    Parameters
    ----------
    setup : {"eye_in_hand", "eye_to_hand"}
    image_paths : tuple of Path
        The images, in natural order (empty when ``target_poses`` replaces them).
    target : TargetSpec or None
        The calibration target (``None`` only with ``target_poses``).
    camera : CameraModel or None
        Known intrinsics, or ``None`` to calibrate them from the images.
    camera_model : {"pinhole", "fisheye"}
        The camera model (of ``camera``, or to calibrate).
    robot_poses : PoseSpec
        Where ``T_base_ee`` per view is read from.
    target_poses : PoseSpec or None
        ``T_cam_target`` per view from an external tracker, instead of images.
    method : str
        Solver name or ``"auto"``.
    frames : dict
        Frame names for the exports: keys ``base``, ``ee``, ``camera``, ``target``.
    uncertainty_points : tuple of (frame, (x, y, z))
        Points (metres) whose predicted position error the result reports: ``frame`` is ``cam`` (a point seen by
        the camera), ``ee`` (a tool tip in the flange frame), ``base`` or ``target``.
    config_path : Path or None
        The config file (``None`` for a config built from a mapping).
    raw : dict
        The config as read (a copy), for provenance.
    timestamps_path : Path or None
        Per-view robot and camera timestamps (``timestamps.file``).
    joints : JointSpec or None
        Per-view joint angles and the arm's model (``joints`` block), for the joint-offset refinement.
    target_pose_covariance : CovarianceSpec or None
        Per-view covariances of the tracker poses (``target_pose_covariance`` block, only with ``target_poses``),
        for the pose-level adjustment.
    camera_motion_scale : {"known", "unknown", "drift"}
        Whether the target poses' translations are metric, known up to one scale or up to a slowly drifting one
        (``camera_motion_scale`` key; ``calibrate_poses(camera_scale=...)``).
    priors : tuple of handeyecal.lowdof.ComponentPrior
        The ``prior:`` block: the user's values (metres inside) for translation components of X and Y, for what
        the motion cannot determine (low-DOF robots).
    streams : StreamsSpec or None
        The ``streams:`` block (continuous capture: a robot or joint stream and a camera stream, paired by time);
        then ``robot_poses`` is None.
    """

    setup: str
    image_paths: tuple[Path, ...]
    target: TargetSpec | None
    camera: CameraModel | None
    camera_model: str
    robot_poses: PoseSpec | None
    target_poses: PoseSpec | None
    method: str = "auto"
    frames: dict[str, str] = field(default_factory=lambda: dict(DEFAULT_FRAMES))
    uncertainty_points: tuple[tuple[str, tuple[float, float, float]], ...] = ()
    refine: dict[str, Any] = field(default_factory=dict)
    timestamps_path: Path | None = None
    joints: JointSpec | None = None
    target_pose_covariance: CovarianceSpec | None = None
    priors: tuple[Any, ...] = ()
    camera_motion_scale: str = "known"
    streams: StreamsSpec | None = None
    config_path: Path | None = None
    raw: dict[str, Any] = field(default_factory=dict, compare=False, repr=False)


#: Keys of the ``streams:`` block.
STREAMS_KEYS = ("robot", "joints", "camera", "offset", "max_offset_s", "interpolation", "max_gap_s", "exposure_s",
                "blur_ref_deg", "keyframes")


@dataclass(frozen=True)
class StreamsSpec:
    """The ``streams:`` block: continuous capture (``handeyecal config-help``).

    Parameters
    ----------
    robot : mapping or None
        The flange pose stream (``T_base_ee``; :func:`handeyecal.streams.reader.read_pose_stream`).
    joints : mapping or None
        Instead of ``robot``: a joint stream and the built-in arm (``model``) whose forward kinematics give the
        flange poses.
    camera : mapping
        The target pose stream (``T_cam_target``: a tracker's, visual odometry's or per-image PnP poses).
    offset : "estimate" or float
        The clock offset (robot clock minus camera clock, seconds), or ``"estimate"`` (default).
    max_offset_s : float
        Search range of the estimate, seconds.
    interpolation : {"cubic", "linear"}
        Translation interpolation of the robot stream (rotation: SLERP).
    max_gap_s : float or None
        Largest robot sample spacing interpolated across, seconds (default 5 median spacings).
    exposure_s, blur_ref_deg : float
        The camera's exposure (0: no blur weighting), seconds, and the blur angle that halves an image's weight.
    keyframes : int or None
        Pairs kept for the calibration (None: all).
    base_dir : Path
        What relative file names refer to.
    """

    robot: Mapping[str, Any] | None
    joints: Mapping[str, Any] | None
    camera: Mapping[str, Any]
    offset: str | float = "estimate"
    max_offset_s: float = 1.0
    interpolation: str = "cubic"
    max_gap_s: float | None = None
    exposure_s: float = 0.01
    blur_ref_deg: float = 0.1
    keyframes: int | None = 100
    base_dir: Path = Path(".")

    @property
    def paths(self) -> list[Path]:
        """The stream files (for the inputs' digest)."""
        out = [self.base_dir / str(b["file"]) for b in (self.robot, self.joints, self.camera) if b is not None]
        if self.camera.get("times") is not None:  # an image folder's times CSV
            out.append(self.base_dir / str(self.camera["times"]))
        return out

    @classmethod
    def from_config(cls, block: Any, base: Path) -> StreamsSpec:
        """Check a ``streams`` block; paths relative to ``base``.

        Raises
        ------
        ConfigError
            Unknown key, not exactly one of robot / joints, no camera, a value out of range, a missing file.
        """
        from ..kinematics import ROBOTS
        from ..streams.reader import STREAM_KEYS

        if not isinstance(block, Mapping):
            raise ConfigError(f"streams: expected a mapping with keys {', '.join(STREAMS_KEYS)}, got {block!r}")
        check_keys(block, STREAMS_KEYS, "streams")
        if (block.get("robot") is None) == (block.get("joints") is None):
            raise ConfigError("streams: give exactly one of 'robot' (a flange pose stream) or 'joints' (a joint "
                              "stream and the arm's model)")
        if block.get("camera") is None:
            raise ConfigError("streams.camera: missing; the target pose stream (T_cam_target with times)")
        for key in ("robot", "joints", "camera"):
            sub = block.get(key)
            if sub is None:
                continue
            if not isinstance(sub, Mapping) or "file" not in sub:
                raise ConfigError(f"streams.{key}: expected a mapping with 'file' (and 'format'), got {sub!r}")
            check_keys(sub, STREAM_KEYS, f"streams.{key}")
            if not (base / str(sub["file"])).expanduser().exists():
                raise ConfigError(f"streams.{key}.file: {base / str(sub['file'])} not found")
            if sub.get("format") == "images":  # an image folder: its times from a CSV or the file names
                if key != "camera":
                    raise ConfigError(f"streams.{key}.format: images is for the camera stream only")
                if (sub.get("times") is None) == (sub.get("time_pattern") is None):
                    raise ConfigError("streams.camera: an image folder needs exactly one of 'times' (a CSV with a "
                                      "time and an image column) or 'time_pattern' (a regular expression whose "
                                      "first group is the time in the file name)")
                if sub.get("times") is not None and not (base / str(sub["times"])).expanduser().is_file():
                    raise ConfigError(f"streams.camera.times: {base / str(sub['times'])} not found")
        j = block.get("joints")
        if j is not None and str(j.get("model", "")).lower() not in ROBOTS:
            raise ConfigError(f"streams.joints.model: expected one of {', '.join(sorted(ROBOTS))}, got "
                              f"{j.get('model')!r}")
        off = block.get("offset", "estimate")
        if off != "estimate":
            off = to_float(off, "streams.offset")
            if not abs(off) <= 60:
                raise ConfigError(f"streams.offset: expected 'estimate' or seconds, got {block['offset']!r}")
        vals: dict[str, Any] = {}
        for key, lo in (("max_offset_s", 1e-3), ("max_gap_s", 1e-6), ("exposure_s", 0.0), ("blur_ref_deg", 1e-6)):
            if block.get(key) is not None:
                v = to_float(block[key], f"streams.{key}")
                if not v >= lo:
                    raise ConfigError(f"streams.{key}: expected a number of at least {lo:g}, got {block[key]!r}")
                vals[key] = v
        interp = block.get("interpolation", "cubic")
        if interp not in ("cubic", "linear"):
            raise ConfigError(f"streams.interpolation: expected cubic or linear, got {interp!r}")
        kf = block.get("keyframes", 100)
        if kf == "all":
            kf = None
        elif isinstance(kf, bool) or not isinstance(kf, int) or kf < 3:
            raise ConfigError(f"streams.keyframes: expected a number of pairs (at least 3) or 'all', got {kf!r}")
        return cls(block.get("robot"), j, block["camera"], off, interpolation=interp, keyframes=kf, base_dir=base,
                   **vals)


def load_config(path: str | os.PathLike[str]) -> CalibrationConfig:
    """Read and check a dataset config YAML file (``handeyecal config-help``).

    Parameters
    ----------
    path : path
        The config file. Relative paths inside it refer to its folder.

    Returns
    -------
    CalibrationConfig

    Raises
    ------
    ConfigError
        The file is missing or invalid YAML, a key is unknown or missing, a value is out of range, a file it names
        does not exist, a glob matches nothing. The message starts with the config file's path and, where it can
        be told, the line of the key at fault (``config.yaml line 4: target: unknown key 'sqaure' ...``).
    DataError
        The intrinsics file it names holds values that are not a valid camera.
    """
    return _from_file(path, lambda raw, p: parse_config(raw, base_dir=p.resolve().parent, config_path=p))


def _from_file(path: str | os.PathLike[str], parse: Any) -> Any:
    """Read the YAML config at ``path`` and ``parse(raw, path)`` it; errors name the file and the key's line."""
    p = Path(path)
    text = read_text(p, "config")
    raw = parse_yaml(text, p.name)
    if raw is None:
        raise ConfigError(f"{p}: the config file is empty")
    try:
        return parse(raw, p)
    except ConfigError as exc:
        raise ConfigError(_in_config_file(str(exc), p, text)) from None


def _in_config_file(message: str, path: Path, text: str) -> str:
    """``message`` of a config error prefixed with the config file and the line of the key at fault: the unknown
    key's own line for a typo, else the line of the top-level key the message starts with."""
    line = None
    typo = re.search(r"unknown key '([^']+)'", message)
    if typo:
        key = re.compile(r"(^|[\s{,])" + re.escape(typo.group(1)) + r"\s*:")
        line = next((k + 1 for k, ln in enumerate(text.splitlines()) if key.search(ln.split("#", 1)[0])), None)
    if line is None:
        top = re.match(r"([A-Za-z_]+)", message)
        line = yaml_line_numbers(text).get(top.group(1)) if top else None
    if message.startswith("config: "):
        message = message[len("config: "):]
    return f"{path}{f' line {line}' if line else ''}: {message}"


def parse_config(
    raw: Mapping[str, Any], base_dir: str | os.PathLike[str] = ".", config_path: str | os.PathLike[str] | None = None
) -> CalibrationConfig:
    """Check a config mapping (as :func:`load_config` does for a file); relative paths refer to ``base_dir``."""
    if not isinstance(raw, Mapping):
        raise ConfigError(f"config: expected a mapping of keys ({', '.join(CONFIG_KEYS)}), got {type(raw).__name__}")
    check_keys(raw, CONFIG_KEYS, "config")
    base = Path(base_dir)

    setup = raw.get("setup")
    if setup not in SETUPS:
        given = "missing" if setup is None else f"got {setup!r}"
        raise ConfigError(
            f"setup: expected eye_in_hand (camera on the flange) or eye_to_hand (camera fixed, target on the "
            f"flange), {given}"
        )

    has_images = raw.get("images") is not None
    has_target_poses = raw.get("target_poses") is not None
    streams = None
    if raw.get("streams") is not None:
        clash = [k for k in ("images", "target_poses", "robot_poses", "timestamps", "joints", "target_pose_covariance")
                 if raw.get(k) is not None]
        if clash:
            raise ConfigError(f"streams: replaces {', '.join(clash)} (the streams give the poses and their times); "
                              f"remove {'it' if len(clash) == 1 else 'them'}")
        streams = StreamsSpec.from_config(raw["streams"], base)
        has_target_poses = True  # the camera stream gives T_cam_target, as a tracker does
    elif has_images == has_target_poses:
        raise ConfigError(
            "config: give exactly one of 'images' (the target is detected in them) or 'target_poses' "
            "(T_cam_target per view from an external tracker)"
        )
    image_paths = expand_paths(raw["images"], base, "images") if has_images else ()

    target = None
    if raw.get("target") is not None:
        target = _parse_target(raw["target"])
    elif has_images:
        raise ConfigError(f"target: missing; the images need a target description (type: {', '.join(TARGET_TYPES)})")

    camera, camera_model = _parse_camera(raw.get("camera"), base)

    if raw.get("robot_poses") is None and streams is None:
        raise ConfigError(
            "robot_poses: missing; where the T_base_ee of each view is read from (handeyecal config-help)"
        )
    robot_poses = PoseSpec.from_config(raw["robot_poses"], base, "robot_poses") if streams is None else None
    target_poses = (PoseSpec.from_config(raw["target_poses"], base, "target_poses")
                    if has_target_poses and streams is None else None)

    method = raw.get("method", "auto")
    if not isinstance(method, str) or not method.strip():
        raise ConfigError(f"method: expected a solver name or 'auto', got {method!r}")
    if raw.get("description") is not None and not isinstance(raw["description"], str):
        raise ConfigError("description: expected free text")

    frames = dict(DEFAULT_FRAMES)
    if raw.get("frames") is not None:
        block = raw["frames"]
        if not isinstance(block, Mapping):
            raise ConfigError(f"frames: expected a mapping with keys {', '.join(DEFAULT_FRAMES)}, got {block!r}")
        check_keys(block, tuple(DEFAULT_FRAMES), "frames")
        for k, v in block.items():
            if not isinstance(v, str) or not re.fullmatch(r"[A-Za-z0-9_/][A-Za-z0-9_./-]*", v):
                raise ConfigError(f"frames.{k}: expected a frame name (letters, digits, _ . / -), got {v!r}")
            frames[k] = v

    points = []
    block = raw.get("uncertainty_points")
    if block is not None:
        if not isinstance(block, Sequence) or isinstance(block, (str, bytes)):
            raise ConfigError("uncertainty_points: expected a list of {frame: cam|ee|base|target, xyz: [x, y, z]}")
        for k, item in enumerate(block):
            if not isinstance(item, Mapping):
                raise ConfigError(f"uncertainty_points[{k}]: expected {{frame: ..., xyz: [x, y, z]}}, got {item!r}")
            check_keys(item, ("frame", "xyz"), f"uncertainty_points[{k}]")
            frame = item.get("frame")
            if frame not in ("cam", "ee", "base", "target"):
                raise ConfigError(f"uncertainty_points[{k}].frame: expected cam, ee, base or target, got {frame!r}")
            xyz = item.get("xyz")
            if not isinstance(xyz, Sequence) or len(xyz) != 3:
                raise ConfigError(f"uncertainty_points[{k}].xyz: expected three numbers in metres, got {xyz!r}")
            points.append((frame, tuple(to_float(v, f"uncertainty_points[{k}].xyz") for v in xyz)))

    refine: dict[str, Any] = {}
    block = raw.get("refine")
    if block is not None:
        if not isinstance(block, Mapping):
            raise ConfigError(f"refine: expected a mapping with keys {', '.join(REFINE_KEYS)}, got {block!r}")
        check_keys(block, REFINE_KEYS, "refine")
        if "intrinsics" in block:
            refine["intrinsics"] = _refined_intrinsics(block["intrinsics"])
        if "joint_offsets" in block:
            refine["joint_offsets"] = _bool_value(block["joint_offsets"], "refine.joint_offsets")
        if "kinematics" in block:
            refine["kinematics"] = _kinematics_value(block["kinematics"])
        if "systematic" in block:  # the correlated robot pose error's share of the uncertainty (no joints block)
            refine["systematic"] = _bool_value(block["systematic"], "refine.systematic")
        if "view_dof" in block:  # the Student-t model of each view's robot pose error; "gaussian" turns it off
            v = block["view_dof"]
            if isinstance(v, str) and v.lower() == "gaussian":
                refine["view_dof"] = None
            elif isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and v > 0):
                raise ConfigError(f"refine.view_dof: expected a positive number of degrees of freedom or "
                                  f"'gaussian', got {v!r}")
            else:
                refine["view_dof"] = float(v)
        if "target_scale" in block:
            mode = block["target_scale"]
            if mode not in TARGET_SCALE_MODES:
                raise ConfigError(
                    f"refine.target_scale: expected one of {', '.join(TARGET_SCALE_MODES)}, got {mode!r}"
                )
            refine["target_scale"] = mode
        for key in REFINE_KEYS[1:4]:
            if key in block:
                v = to_float(block[key], f"refine.{key}")
                if not v >= 0:
                    raise ConfigError(f"refine.{key}: expected a non-negative number, got {block[key]!r}")
                refine[key] = v
        if ("sigma_robot_rotation_deg" in refine) != ("sigma_robot_translation_mm" in refine):
            raise ConfigError("refine: give both sigma_robot_rotation_deg and sigma_robot_translation_mm, or neither")

    timestamps_path = None
    if raw.get("timestamps") is not None:
        block = raw["timestamps"]
        if not isinstance(block, Mapping):
            raise ConfigError(f"timestamps: expected {{file: times.csv}}, got {block!r}")
        check_keys(block, ("file",), "timestamps")
        timestamps_path = (base / str(block.get("file", ""))).expanduser()
        if not timestamps_path.is_file():
            raise ConfigError(f"timestamps.file: {timestamps_path} not found")

    joints = JointSpec.from_config(raw["joints"], base) if raw.get("joints") is not None else None
    for key in ("joint_offsets", "kinematics"):
        if key in refine and joints is None:
            raise ConfigError(f"refine.{key}: needs a joints block (the joint angles of every view and the arm)")
    covariance = None
    if raw.get("target_pose_covariance") is not None:
        if target_poses is None:
            raise ConfigError("target_pose_covariance: only with target_poses (a tracker's poses and their "
                              "covariances); with images the corners give the uncertainty")
        covariance = CovarianceSpec.from_config(raw["target_pose_covariance"], base)

    priors = _parse_priors(raw.get("prior"), setup)
    motion_scale = str(raw.get("camera_motion_scale") or "known").strip()
    if motion_scale not in CAMERA_MOTION_SCALES:
        raise ConfigError(f"camera_motion_scale: expected one of {', '.join(CAMERA_MOTION_SCALES)}, "
                          f"got {raw.get('camera_motion_scale')!r}")
    if motion_scale != "known" and ((target_poses is None and streams is None) or method.strip() != "auto"):
        raise ConfigError(f"camera_motion_scale: {motion_scale} needs target_poses or a streams: camera pose stream "
                          "(poses up to scale, e.g. from structure from motion or visual odometry) and method: auto")
    if motion_scale != "known" and streams is not None:
        from ..streams.reader import is_image_topic

        if is_image_topic(streams.camera, streams.base_dir):
            raise ConfigError(f"camera_motion_scale: {motion_scale} needs a camera pose stream; streams.camera is "
                              "an image topic or folder, whose target poses (PnP on the known target) are metric: "
                              "remove camera_motion_scale")

    return CalibrationConfig(
        setup=setup,
        image_paths=image_paths,
        target=target,
        camera=camera,
        camera_model=camera_model,
        robot_poses=robot_poses,
        target_poses=target_poses,
        method=method.strip(),
        frames=frames,
        uncertainty_points=tuple(points),
        refine=refine,
        timestamps_path=timestamps_path,
        joints=joints,
        target_pose_covariance=covariance,
        camera_motion_scale=motion_scale,
        priors=priors,
        streams=streams,
        config_path=Path(config_path) if config_path is not None else None,
        raw=copy.deepcopy(dict(raw)),
    )


def load_timestamps(config: CalibrationConfig, n_views: int) -> tuple[Any, Any] | None:
    """Read the config's timestamps CSV: per view ``robot_s, camera_s`` (seconds), an optional header line.

    Returns
    -------
    (t_robot, t_camera) : ndarray, shape (N,) each, or None without a ``timestamps`` block.

    Raises
    ------
    DataError
        A line that is not two numbers (file and line named), or a row count other than the number of views.
    """
    import numpy as np

    path = config.timestamps_path
    if path is None:
        return None
    rows = []
    for k, line in enumerate(read_text(path, "timestamps").splitlines(), start=1):
        text = line.split("#", 1)[0].strip()
        if not text:
            continue
        parts = [p for p in re.split(r"[,;\s]+", text) if p]
        try:
            values = [float(p) for p in parts]
        except ValueError:
            if not rows:  # a header line
                continue
            raise DataError(f"{path.name} line {k}: expected two numbers (robot_s, camera_s), found {text!r}") from None
        if len(values) != 2:
            raise DataError(f"{path.name} line {k}: expected two numbers (robot_s, camera_s), found {len(values)}")
        rows.append(values)
    if len(rows) != n_views:
        raise DataError(f"{path.name}: {len(rows)} timestamp rows but {n_views} views")
    t = np.asarray(rows, dtype=float)
    return t[:, 0], t[:, 1]


def load_joint_table(config: CalibrationConfig, n_views: int) -> JointTable | None:
    """The joint angles of every view (``joints`` block; :func:`handeyecal.io.joints.load_joints`), or None."""
    if config.joints is None:
        return None
    return load_joints(config.joints, n_views)


def load_covariance_table(config: CalibrationConfig, n_views: int) -> NDArray[np.float64] | None:
    """The tracker poses' covariances (``target_pose_covariance`` block;
    :func:`handeyecal.io.covariance.load_pose_covariances`: (N, 6, 6), rotation first, SI units), or None."""
    if config.target_pose_covariance is None:
        return None
    return load_pose_covariances(config.target_pose_covariance, n_views)


def load_pose_tables(config: CalibrationConfig) -> tuple[PoseTable, PoseTable | None]:
    """Read the robot poses (and tracker poses, if configured) and check there is one per view.

    Returns
    -------
    robot : PoseTable
        ``T_base_ee`` per view, metres.
    target : PoseTable or None
        ``T_cam_target`` per view (``target_poses`` configs), metres.

    Raises
    ------
    DataError
        A pose cannot be read, or the counts differ ("20 images but 19 robot poses in poses.csv"), or the numbers
        in paired file names disagree (pairing is by natural order).
    ConfigError
        The pose layout is ambiguous or contradicts a file (see :func:`handeyecal.io.load_poses`).
    """
    robot = load_poses(config.robot_poses)
    target = load_poses(config.target_poses) if config.target_poses is not None else None
    if config.image_paths:
        n = len(config.image_paths)
        if len(robot) != n:
            raise DataError(f"{n} images but {len(robot)} robot poses {_where(config.robot_poses)}")
        if config.robot_poses.one_per_file:
            _check_pairing(config.image_paths, "image", config.robot_poses.paths, "robot pose")
    if target is not None:
        if len(target) != len(robot):
            raise DataError(
                f"{len(target)} target poses {_where(config.target_poses)} but {len(robot)} robot poses "
                f"{_where(config.robot_poses)}"
            )
        if config.robot_poses.one_per_file and config.target_poses.one_per_file:
            _check_pairing(config.target_poses.paths, "target pose", config.robot_poses.paths, "robot pose")
    return robot, target


# ----------------------------------------------------------------------------------------------------------------
def _where(spec: PoseSpec | None) -> str:
    if spec is None:
        return ""
    if not spec.one_per_file:
        return f"in {spec.paths[0].name}"
    return f"in {len(spec.paths)} files ({spec.paths[0].name} ... {spec.paths[-1].name})"


_LAST_INT = re.compile(r"(\d+)(?!.*\d)")


def _file_numbers(paths: Sequence[Path]) -> list[int] | None:
    """The last integer in each path (relative to their common folder, without suffix), or None if one has none."""
    if len(paths) < 2:
        return None
    resolved = [p.resolve() for p in paths]
    common = Path(os.path.commonpath([str(p.parent) for p in resolved]))
    out = []
    for r in resolved:
        m = _LAST_INT.search(r.relative_to(common).with_suffix("").as_posix())
        if m is None:
            return None
        out.append(int(m.group(1)))
    return out


def _check_pairing(a: Sequence[Path], a_name: str, b: Sequence[Path], b_name: str) -> None:
    """Views are paired by natural order; when both file lists are numbered, the numbers must move together."""
    na, nb = _file_numbers(a), _file_numbers(b)
    if na is None or nb is None:
        return
    offset = nb[0] - na[0]
    for i, (x, y) in enumerate(zip(na, nb, strict=True)):
        if y - x != offset:
            raise DataError(
                f"view {i}: {a_name} {a[i].name} (number {x}) is paired with {b_name} {b[i].name} (number {y}), but "
                f"view 0 pairs {na[0]} with {nb[0]}; views are paired in natural order, so a file is missing or extra"
            )


def _parse_priors(block: Any, setup: str) -> tuple[Any, ...]:
    """The ``prior:`` block: ``{T_ee_cam: {tz_mm: 85}}`` (given) or ``{tz_mm: {value: 85, sigma: 2}}`` (mm)."""
    from ..errors import InvalidInputError

    if block is None:
        return ()
    names = frame_names(setup)
    if not isinstance(block, Mapping):
        raise ConfigError(f"prior: expected a mapping {{{names[0]}: {{tz_mm: <value>}}}}, got {block!r}")
    check_keys(block, names, "prior")
    spec: dict[str, dict[str, Any]] = {}
    for name, comps in block.items():
        if not isinstance(comps, Mapping):
            raise ConfigError(f"prior.{name}: expected a mapping with keys {', '.join(PRIOR_KEYS)}, got {comps!r}")
        check_keys(comps, PRIOR_KEYS, f"prior.{name}")
        spec[name] = {}
        for key, v in comps.items():
            where = f"prior.{name}.{key}"
            if isinstance(v, Mapping):
                check_keys(v, ("value", "sigma"), where)
                if "value" not in v:
                    raise ConfigError(f"{where}: expected {{value: <mm>, sigma: <mm>}}, got {v!r}")
                value = to_float(v["value"], f"{where}.value")
                sigma = to_float(v["sigma"], f"{where}.sigma") if v.get("sigma") is not None else None
                if sigma is not None and not sigma > 0:
                    raise ConfigError(f"{where}.sigma: expected a positive number of mm, got {v['sigma']!r}")
            else:
                value, sigma = to_float(v, where), None
            spec[name][key[:2]] = (1e-3 * value, None if sigma is None else 1e-3 * sigma)
    try:
        return make_priors(setup, {n: {k: (v if v[1] is not None else v[0]) for k, v in c.items()}
                                   for n, c in spec.items()})
    except InvalidInputError as exc:
        raise ConfigError(str(exc)) from None


def _int_value(v: Any, what: str) -> int:
    x = to_float(v, what)
    if x != int(x):
        raise ConfigError(f"{what}: expected a whole number, got {v!r}")
    return int(x)


def _refined_intrinsics(v: Any) -> bool | tuple[str, ...]:
    """``refine.intrinsics``: true (all), false (none) or a list of parameter names (e.g. ``[k1, k2]``)."""
    if isinstance(v, bool):
        return v
    names = tuple(dict.fromkeys(PINHOLE_NAMES + FISHEYE_NAMES))
    if isinstance(v, str):
        v = [v]
    if isinstance(v, Sequence) and v and all(isinstance(s, str) for s in v):
        bad = [s for s in v if s not in names]
        if not bad:
            return tuple(dict.fromkeys(v))
        raise ConfigError(f"refine.intrinsics: unknown parameter {bad[0]!r}; expected names from {', '.join(names)}")
    raise ConfigError(f"refine.intrinsics: expected true, false or a list of names such as [k1, k2], got {v!r}")


def _kinematics_value(v: Any) -> dict[str, Any]:
    """``refine.kinematics``: a model name, or ``{model: dh, length_prior_mm: 0.5, ...}``."""
    block = {"model": v} if isinstance(v, str) else v
    if not isinstance(block, Mapping):
        raise ConfigError(f"refine.kinematics: expected {' or '.join(KINEMATICS_MODELS)} or a mapping with keys "
                          f"{', '.join(KINEMATICS_KEYS)}, got {v!r}")
    check_keys(block, KINEMATICS_KEYS, "refine.kinematics")
    model = block.get("model", DEFAULT_KINEMATICS)
    if model not in KINEMATICS_MODELS:
        raise ConfigError(f"refine.kinematics: expected one of {', '.join(KINEMATICS_MODELS)}, got {model!r}")
    out: dict[str, Any] = {"model": model}
    for key in KINEMATICS_KEYS[1:]:
        if key in block:
            x = to_float(block[key], f"refine.kinematics.{key}")
            if not x > 0:
                raise ConfigError(f"refine.kinematics.{key}: expected a positive number, got {block[key]!r}")
            out[key] = x
    return out


def _bool_value(v: Any, what: str) -> bool:
    if not isinstance(v, bool):
        raise ConfigError(f"{what}: expected true or false, got {v!r}")
    return v


def _parse_target(block: Any) -> TargetSpec:
    if not isinstance(block, Mapping):
        raise ConfigError(f"target: expected a mapping (type, cols, rows, square, ...), got {block!r}")
    check_keys(block, TARGET_KEYS, "target")
    if "type" not in block:
        raise ConfigError(f"target.type: missing; one of {', '.join(TARGET_TYPES)}")
    unit = block.get("length_unit", "m")
    if unit not in LENGTH_UNITS:
        raise ConfigError(f"target.length_unit: expected one of {', '.join(LENGTH_UNITS)}, got {unit!r}")
    scale = LENGTH_UNITS[unit]
    kw: dict[str, Any] = {"type": block["type"]}
    for key in ("cols", "rows", "tag_id", "first_id"):
        if key in block:
            kw[key] = _int_value(block[key], f"target.{key}")
    for key in ("square", "marker"):
        if key in block:
            value = to_float(block[key], f"target.{key}")
            metres = value * scale
            if metres > MAX_TARGET_LENGTH_M:
                raise ConfigError(
                    f"target.{key}: {value:g} {unit} is implausible for a calibration target; lengths are in metres "
                    f"unless target.length_unit: mm is set"
                )
            kw[key] = metres
    if "spacing" in block:
        kw["spacing"] = to_float(block["spacing"], "target.spacing")  # a fraction of the tag size, no unit
    for key in ("asymmetric", "legacy"):
        if key in block:
            kw[key] = _bool_value(block[key], f"target.{key}")
    if "dictionary" in block:
        if not isinstance(block["dictionary"], str):
            raise ConfigError("target.dictionary: expected a name such as DICT_6X6_250 or tag36h11")
        kw["dictionary"] = block["dictionary"]
    return TargetSpec(**kw)


def _parse_camera(block: Any, base: Path) -> tuple[CameraModel | None, str]:
    if block is None:
        return None, "pinhole"
    if not isinstance(block, Mapping):
        raise ConfigError(f"camera: expected a mapping (intrinsics, model, or K and dist), got {block!r}")
    check_keys(block, CAMERA_KEYS, "camera")
    model = block.get("model")
    if model is not None and model not in CAMERA_MODELS:
        raise ConfigError(f"camera.model: expected pinhole or fisheye, got {model!r}")
    inline = {k: block[k] for k in ("K", "dist", "width", "height") if k in block}
    if "intrinsics" in block and inline:
        raise ConfigError(
            f"camera: give either 'intrinsics' (a file or a mapping) or inline K and dist, not both "
            f"(found intrinsics and {', '.join(inline)})"
        )
    if "intrinsics" in block:
        src = block["intrinsics"]
        cam = load_intrinsics(src, model=model, base_dir=base, what="camera.intrinsics")
    elif inline:
        if "K" not in inline or "dist" not in inline:
            raise ConfigError("camera: inline intrinsics need both K (3x3, pixels) and dist (OpenCV order, may be [])")
        if model is not None:
            inline["model"] = model
        cam = load_intrinsics(inline, model=model, what="camera")
    else:
        return None, model or "pinhole"
    return cam, cam.model


# ----------------------------------------------------------------------------------------------------------------
# the plan: block (handeyecal plan)
# ----------------------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class PlanConfig:
    """A checked config for ``handeyecal plan`` (the ``plan:`` block and what it needs of the rest).

    Parameters
    ----------
    setup : {"eye_in_hand", "eye_to_hand"}
    target : TargetSpec
    camera : CameraModel
        Known intrinsics or a guess (``camera:`` with ``intrinsics`` or inline ``K``, ``dist``, ``width``,
        ``height``).
    layout : dict
        The ``robot_poses`` block: the layout the planned poses are written in.
    X, Y : ndarray, shape (4, 4) or None
        The approximate transforms (``plan.X``: ``T_ee_cam`` / ``T_base_cam``; ``plan.Y``: ``T_base_target`` /
        ``T_ee_target``), metres. Required unless the next pose is planned from data (then estimated).
    options : dict
        The other ``plan:`` values, in the library's units: ``robot`` (a DHRobot), ``workspace`` (lo, hi,
        cone_axis, cone_deg), ``distance_m``, ``max_tilt_deg``, ``min_separation_deg``, ``min_separation_mm``,
        ``sigma_px``, ``sigma_robot`` (rad, m), ``criterion``, ``q_start`` (rad), ``n_candidates``, ``margin_px``,
        ``min_feature_px``.
    data : CalibrationConfig or None
        The whole dataset config (images and the poses taken), for the next best pose.
    config_path : Path
    priors : tuple of handeyecal.lowdof.ComponentPrior
        The ``prior:`` block (metres inside): values of translation components of X or Y; for a robot whose
        every rotation is about one axis (``plan.robot: scara``) the one that fixes the translation along it.
    """

    setup: str
    target: TargetSpec
    camera: CameraModel
    layout: Mapping[str, Any]
    X: NDArray[np.float64] | None
    Y: NDArray[np.float64] | None
    options: dict[str, Any]
    data: CalibrationConfig | None
    config_path: Path
    priors: tuple[Any, ...] = ()


def load_plan_config(path: str | os.PathLike[str], *, with_data: bool = False) -> PlanConfig:
    """Read and check a config for ``handeyecal plan`` (``handeyecal config-help``, section ``plan``).

    Parameters
    ----------
    path : path
        The config file.
    with_data : bool
        Also check it as a dataset config (images and the poses taken so far must exist): ``plan --next``.

    Raises
    ------
    ConfigError
        With the config file, the line of the key at fault and what was expected and found.
    """
    return _from_file(path, lambda raw, p: _parse_plan_config(raw, p.resolve().parent, p, with_data))


def _parse_plan_config(raw: Any, base: Path, path: Path, with_data: bool) -> PlanConfig:
    if not isinstance(raw, Mapping):
        raise ConfigError(f"config: expected a mapping of keys ({', '.join(CONFIG_KEYS)}), got {type(raw).__name__}")
    check_keys(raw, CONFIG_KEYS, "config")
    data = parse_config(raw, base, path) if with_data else None
    setup = raw.get("setup")
    if setup not in SETUPS:
        given = "nothing" if setup is None else repr(setup)
        raise ConfigError(f"setup: expected eye_in_hand or eye_to_hand, got {given}")
    if raw.get("target") is None:
        raise ConfigError(f"target: missing; planning needs the target (type: {', '.join(TARGET_TYPES)})")
    target = _parse_target(raw["target"])
    camera, _ = _parse_camera(raw.get("camera"), base)
    if camera is None:
        raise ConfigError("camera: missing; planning needs intrinsics, known or a guess: {intrinsics: file} or "
                          "{K: [[fx, 0, cx], [0, fy, cy], [0, 0, 1]], dist: [], width: W, height: H}")
    if raw.get("robot_poses") is None:
        raise ConfigError("robot_poses: missing; the layout the planned poses are written in ({preset: ur}, "
                          "{format: xyz_quat, quaternion_order: wxyz, length_unit: mm}, ...)")
    layout = raw["robot_poses"]
    PoseSpec.layout_from_config(layout, path, "robot_poses")  # checked now; the file is written later
    block = raw.get("plan")
    if not isinstance(block, Mapping):
        raise ConfigError("plan: missing or not a mapping; expected keys " + ", ".join(PLAN_KEYS))
    check_keys(block, PLAN_KEYS, "plan")
    opts: dict[str, Any] = {}
    if ("robot" in block) == ("workspace" in block):
        raise ConfigError("plan: give exactly one of 'robot' (a built-in arm: ur5e, ur10e, panda, fr3, scara) or "
                          "'workspace' ({min: [x, y, z], max: [x, y, z], cone_axis: [x, y, z], cone_deg: a})")
    if "robot" in block:
        from ..kinematics import ROBOTS

        name = block["robot"]
        if not isinstance(name, str) or name.strip().lower() not in ROBOTS:
            raise ConfigError(f"plan.robot: expected one of {', '.join(sorted(ROBOTS))}, got {name!r}")
        opts["robot"] = ROBOTS[name.strip().lower()]
    else:
        ws = block["workspace"]
        if not isinstance(ws, Mapping):
            raise ConfigError(f"plan.workspace: expected a mapping with {', '.join(WORKSPACE_KEYS)}, got {ws!r}")
        check_keys(ws, WORKSPACE_KEYS, "plan.workspace")
        lo = _vector(ws.get("min"), 3, "plan.workspace.min", "metres, base frame")
        hi = _vector(ws.get("max"), 3, "plan.workspace.max", "metres, base frame")
        if not np.all(hi > lo):
            raise ConfigError(f"plan.workspace: expected max > min on every axis, got min {lo.tolist()} and max "
                              f"{hi.tolist()}")
        axis = _vector(ws.get("cone_axis", [0.0, 0.0, -1.0]), 3, "plan.workspace.cone_axis", "a direction")
        if not np.linalg.norm(axis) > 0:
            raise ConfigError("plan.workspace.cone_axis: expected a non-zero direction, got [0, 0, 0]")
        cone = to_float(ws.get("cone_deg", 45.0), "plan.workspace.cone_deg")
        if not 0 < cone <= 180:
            raise ConfigError(f"plan.workspace.cone_deg: expected an angle in (0, 180] degrees, got {cone}")
        opts["workspace"] = (lo, hi, axis, cone)
    X = _transform(block["X"], "plan.X") if "X" in block else None
    Y = _transform(block["Y"], "plan.Y") if "Y" in block else None
    if not with_data and (X is None or Y is None):
        names = ("T_ee_cam", "T_base_target") if setup == "eye_in_hand" else ("T_base_cam", "T_ee_target")
        raise ConfigError(f"plan: needs the approximate X ({names[0]}) and Y ({names[1]}) as plan.X and plan.Y, "
                          "each {xyz: [x, y, z] (metres), rotvec_deg: [rx, ry, rz]} or {matrix: 4x4}")
    if "distance_m" in block:
        d = _vector(block["distance_m"], 2, "plan.distance_m", "[near, far] in metres")
        if not 0 < d[0] < d[1]:
            raise ConfigError(f"plan.distance_m: expected 0 < near < far, got {d.tolist()}")
        opts["distance_m"] = (float(d[0]), float(d[1]))
    limits = {"max_tilt_deg": (0, 90), "min_separation_deg": (0, 180), "min_separation_mm": (0, 1e4),
              "sigma_px": (0, 100), "sigma_robot_rotation_deg": (0, 10), "sigma_robot_translation_mm": (0, 100),
              "margin_px": (0, 1e4), "min_feature_px": (0, 1e4)}
    for key, (lo_v, hi_v) in limits.items():
        if key in block:
            v = to_float(block[key], f"plan.{key}")
            if not lo_v <= v <= hi_v or (key in ("max_tilt_deg", "sigma_px") and v == 0):
                opening = "(" if key in ("max_tilt_deg", "sigma_px") else "["
                raise ConfigError(f"plan.{key}: expected a value in {opening}{lo_v:g}, {hi_v:g}], got {block[key]!r}")
            opts[key] = v
    if ("sigma_robot_rotation_deg" in opts) != ("sigma_robot_translation_mm" in opts):
        raise ConfigError("plan: give both sigma_robot_rotation_deg and sigma_robot_translation_mm, or neither")
    if "sigma_robot_rotation_deg" in opts:
        opts["sigma_robot"] = (math.radians(opts.pop("sigma_robot_rotation_deg")),
                               opts.pop("sigma_robot_translation_mm") * 1e-3)
    if "criterion" in block:
        if block["criterion"] not in ("D", "A"):
            raise ConfigError(f"plan.criterion: expected D (log det of X's information) or A (summed variances), "
                              f"got {block['criterion']!r}")
        opts["criterion"] = block["criterion"]
    if "candidates" in block:
        opts["n_candidates"] = _int_value(block["candidates"], "plan.candidates")
        if opts["n_candidates"] < 10:
            raise ConfigError(f"plan.candidates: expected at least 10 sampled views, got {opts['n_candidates']}")
    if "q_start" in block:
        if "robot" not in opts:
            raise ConfigError("plan.q_start: only with plan.robot (a joint configuration of the arm, radians)")
        opts["q_start"] = _vector(block["q_start"], opts["robot"].n_joints, "plan.q_start",
                                  "joint values: radians, metres for a prismatic joint")
    priors = data.priors if data is not None else _parse_priors(raw.get("prior"), setup)
    return PlanConfig(setup=setup, target=target, camera=camera, layout=dict(layout), X=X, Y=Y, options=opts,
                      data=data, config_path=path, priors=tuple(priors))


def _vector(v: Any, n: int, what: str, unit: str) -> NDArray[np.float64]:
    if isinstance(v, (str, bytes)) or not isinstance(v, Sequence) or len(v) != n:
        raise ConfigError(f"{what}: expected {n} numbers ({unit}), got {v!r}")
    return np.array([to_float(x, what) for x in v], dtype=np.float64)


def _transform(v: Any, what: str) -> NDArray[np.float64]:
    """A transform from ``{xyz: [m], rotvec_deg: [deg]}`` or ``{matrix: 4x4}`` (metres)."""
    if not isinstance(v, Mapping):
        raise ConfigError(f"{what}: expected {{xyz: [x, y, z], rotvec_deg: [rx, ry, rz]}} or {{matrix: 4x4}}, "
                          f"got {v!r}")
    check_keys(v, TRANSFORM_KEYS, what)
    from ..errors import InvalidInputError
    from ..se3 import as_transforms, make_transform, so3_exp

    if "matrix" in v:
        if "xyz" in v or "rotvec_deg" in v:
            raise ConfigError(f"{what}: give either matrix or xyz and rotvec_deg, not both")
        rows = v["matrix"]
        if isinstance(rows, (str, bytes)) or not isinstance(rows, Sequence) or len(rows) != 4:
            raise ConfigError(f"{what}.matrix: expected 4 rows of 4 numbers, got {rows!r}")
        M = np.array([_vector(r, 4, f"{what}.matrix", "a row") for r in rows])
        try:
            return as_transforms(M, what, single=True, tol=1e-4)
        except InvalidInputError as exc:
            raise ConfigError(str(exc)) from None
    xyz = _vector(v.get("xyz"), 3, f"{what}.xyz", "metres")
    rv = _vector(v.get("rotvec_deg", [0.0, 0.0, 0.0]), 3, f"{what}.rotvec_deg", "a rotation vector, degrees")
    return make_transform(so3_exp(np.deg2rad(rv)), xyz)
