"""The main job: from a dataset config to a hand-eye result, every view accounted for.

load config and poses -> detect the target in every image (cached) -> intrinsics (given or calibrated) -> make
symmetric boards' point order consistent -> per-view target pose (PnP) -> calibrate -> ``result.json`` and exports.

Frames and units: ``docs/conventions.md``. Every image gets a :class:`ViewRecord`; a view that is not used says why.
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import json
import os
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from ._version import __version__
from .camera import CameraModel
from .errors import DataError, DegenerateDataError
from .io.config import (
    DEFAULT_KINEMATICS,
    CalibrationConfig,
    load_covariance_table,
    load_joint_table,
    load_pose_tables,
    load_timestamps,
)
from .problem import HandEyeResult, calibrate_poses

if TYPE_CHECKING:
    from .io.poses import PoseTable
    from .refine import Uncertainty

Array = NDArray[np.float64]

__all__ = ["REJECTED_DIR", "CalibrationRun", "ViewRecord", "image_views", "inputs_digest", "output_destination",
           "previous_result", "refine_views", "run_calibration", "write_outputs"]

@dataclass(frozen=True)
class ViewRecord:
    """What happened to one view.

    Attributes
    ----------
    index : int
        Position of the view in the dataset (natural order of the images).
    image : str
        Image path as given (or the pose source for ``target_poses`` configs).
    used : bool
        Whether the view entered the calibration.
    reason : str
        Why not (empty when used); a warning for a used view with an ambiguous planar pose.
    n_points : int
        Target points detected.
    reprojection_rms_px : float or None
        RMS reprojection error of the view's PnP pose, pixels.
    T_base_ee : ndarray, shape (4, 4)
        Reported flange pose, metres.
    T_cam_target : ndarray, shape (4, 4) or None
        Estimated target pose in the camera frame, metres.
    pose_source : str
        Where the robot pose came from (``file:line``).
    residual_rotation_deg, residual_translation_mm : float or None
        Discrepancy of the camera pose through the robot and through the target, for used views.
    T_base_ee_model : ndarray, shape (4, 4) or None
        The flange pose the calibration uses for the view when it corrected the recorded one (estimated joint
        offsets applied to the recorded pose; ``joints`` config block), metres.
    """

    index: int
    image: str
    used: bool
    reason: str
    n_points: int
    reprojection_rms_px: float | None
    T_base_ee: Array
    T_cam_target: Array | None
    pose_source: str
    residual_rotation_deg: float | None = None
    residual_translation_mm: float | None = None
    T_base_ee_model: Array | None = None

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dictionary."""
        return {
            "index": self.index,
            "image": self.image,
            "used": self.used,
            "reason": self.reason,
            "n_points": self.n_points,
            "reprojection_rms_px": self.reprojection_rms_px,
            "pose_source": self.pose_source,
            "T_base_ee": self.T_base_ee.tolist(),
            "T_base_ee_model": None if self.T_base_ee_model is None else self.T_base_ee_model.tolist(),
            "T_cam_target": None if self.T_cam_target is None else self.T_cam_target.tolist(),
            "residual_rotation_deg": self.residual_rotation_deg,
            "residual_translation_mm": self.residual_translation_mm,
        }


@dataclass(frozen=True)
class CalibrationRun:
    """Everything a run produced, for ``result.json``, the exports and the report.

    Attributes
    ----------
    config : CalibrationConfig
    result : HandEyeResult
        The calibration over the used views.
    views : tuple of ViewRecord
        One per view, in dataset order.
    camera : CameraModel or None
        Intrinsics used (``None`` for ``target_poses`` configs).
    intrinsics_source : {"given", "calibrated", "none"}
    intrinsics_rms_px : float or None
        RMS reprojection error of the intrinsics calibration, pixels (calibrated intrinsics only).
    detections : tuple
        The detections (``handeyecal.detect.Detection``), one per image; empty for ``target_poses`` configs.
    diagnosis : dict or None
        Checks, validation and verdict (``result.json``'s keys).
    notes : tuple of str
        What the run decided for the user and says so (a single tag's id taken from the images).
    streams : dict or None
        For a ``streams:`` config: the pairing (:meth:`handeyecal.streams.StreamPairing.to_dict`: the clock offset,
        its cross-correlation curve and refined value, the keyframes, every dropped image with the reason).
    """

    config: CalibrationConfig
    result: HandEyeResult
    views: tuple[ViewRecord, ...]
    camera: CameraModel | None
    intrinsics_source: str
    intrinsics_rms_px: float | None
    detections: tuple[Any, ...] = field(default=(), repr=False)
    diagnosis: dict[str, Any] | None = field(default=None, repr=False)
    notes: tuple[str, ...] = ()
    streams: dict[str, Any] | None = field(default=None, repr=False)

    @property
    def n_used(self) -> int:
        """Number of views that entered the calibration."""
        return sum(v.used for v in self.views)


class _Stages:
    """Stage lines on stderr for the steps that take time (``handeyecal: ...``), on a terminal and when piped.

    A counted step (the leave-one-view-out folds) updates one line in place on a terminal; piped, it prints its
    first and last count and one line at most every ``every_s`` seconds in between.
    """

    def __init__(self, enabled: bool, every_s: float = 5.0) -> None:
        self.enabled = enabled
        self.tty = enabled and sys.stderr.isatty()
        self.every_s = every_s
        self.t0 = time.monotonic()
        self._open = False  # a counter line on the terminal not yet ended

    def line(self, text: str) -> None:
        """Print one stage line."""
        if not self.enabled:
            return
        self._close()
        print(f"handeyecal: {text}", file=sys.stderr, flush=True)

    def counter(self, what: str, n: int) -> Callable[[], None]:
        """A function to call once per item of a step of ``n`` items; it prints ``what k/n``."""
        state = {"k": 0, "last": -np.inf}

        def tick() -> None:
            if not self.enabled:
                return
            state["k"] += 1
            k, now = state["k"], time.monotonic()
            if self.tty:
                print(f"\rhandeyecal: {what} {k}/{n}", end="", file=sys.stderr, flush=True)
                self._open = True
                if k >= n:
                    self._close()
            elif k == 1 or k >= n or now - state["last"] >= self.every_s:
                print(f"handeyecal: {what} {k}/{n}", file=sys.stderr, flush=True)
                state["last"] = now

        return tick

    def elapsed(self) -> float:
        """Seconds since the run started."""
        return time.monotonic() - self.t0

    def _close(self) -> None:
        if self._open:
            print(file=sys.stderr, flush=True)
            self._open = False


def _config_dir(config: CalibrationConfig) -> Path:
    return config.config_path.resolve().parent if config.config_path is not None else Path.cwd()


def _display(path: Path, base: Path) -> str:
    """A path as shown to the user: relative to ``base`` (the config's folder) when it lies under it, else the
    absolute path, normalised either way (no ``..``), never shortened."""
    plain = Path(os.path.normpath(os.path.abspath(path)))
    for p in (plain, path.resolve()):
        try:
            return str(p.relative_to(base))
        except ValueError:
            pass
    return str(plain)


def run_calibration(
    config: CalibrationConfig,
    *,
    cache_dir: str | os.PathLike[str] | None = None,
    progress: bool = True,
    workers: int | None = None,
) -> CalibrationRun:
    """Run the whole pipeline on a checked config.

    Parameters
    ----------
    config : CalibrationConfig
        From :func:`handeyecal.io.config.load_config`.
    cache_dir : path-like, optional
        Where detections are cached (a re-run with other solver settings does not detect again).
    progress : bool
        Show a progress bar for detection (on a terminal only) and stage lines on stderr for the steps after it
        (solve and refine, checks, leave-one-view-out k/n), on a terminal and when piped.
    workers : int, optional
        Detection worker processes (default: one per core).

    Returns
    -------
    CalibrationRun

    Raises
    ------
    DataError
        Poses unreadable or not one per image; fewer than 3 usable views (the message lists why views failed).
    DetectionError
        The target was found in no image.
    DegenerateDataError
        The usable views do not determine the transform.
    """
    stages = _Stages(progress)
    config, notes = _single_tag_id(config)
    for note in notes:
        stages.line(note)
    streams_info = None
    paired = None
    if config.streams is not None:  # continuous capture: the pose pairs from the streams
        stages.line("reading the streams, estimating the clock offset, pairing")
        paired = _pair_config_streams(config)
        robot, tracker, streams_info = _stream_tables(*paired)
    else:
        robot, tracker = load_pose_tables(config)
    base = _config_dir(config)
    n = len(robot)
    timestamps = load_timestamps(config, n)
    joint_table = load_joint_table(config, n)
    joints = None if joint_table is None else joint_table.q
    cov_cam = None
    if tracker is not None and config.target_pose_covariance is not None:
        from .refine.posegraph import left_covariance

        cov_cam = left_covariance(load_covariance_table(config, n), tracker.T)

    if tracker is not None:  # an external tracker gave T_cam_target per view: no images
        T_cam_target = [tracker.T[i] for i in range(n)]
        images = [tracker.sources[i] for i in range(n)]
        reasons = [""] * n
        rms: list[float | None] = [None] * n
        npts = [0] * n
        camera, source, intr_rms, detections = None, "none", None, ()
    else:
        stages.line(f"detecting the {config.target.type} in {n} images")
        camera, source, intr_rms, detections, poses = image_views(config, robot.T, cache_dir, progress, workers)
        config, note = with_intrinsics_default(config, source)
        if note:
            notes = (*notes, note)
            stages.line(note)
        images = [_display(p, base) for p in config.image_paths]
        T_cam_target = [p.T_cam_target if p.ok else None for p in poses]
        reasons = [p.reason for p in poses]  # empty for a good view, a warning for an ambiguous one
        rms = [float(p.rms_px) if p.ok else None for p in poses]
        npts = [d.n_points for d in detections]

    used = [T is not None for T in T_cam_target]
    idx = [i for i in range(n) if used[i]]
    if len(idx) < 3:
        failed = _grouped_reasons([(images[i], reasons[i]) for i in range(n) if not used[i]])
        raise DataError(f"only {len(idx)} of {n} views are usable (need at least 3): {failed}")
    E_used = robot.T[idx]
    C_used = np.stack([T_cam_target[i] for i in idx])

    def view_times(idx: list[int]) -> Array | None:
        """The views' camera times, seconds: the timestamps file's, or for streams each pair's camera-clock time
        (the time a scale drift is a function of)."""
        if streams_info is not None:
            return np.array([streams_info["keyframes"][i]["t_camera_s"] for i in idx])
        return None if timestamps is None else timestamps[1][idx]

    t_solve = stages.elapsed()
    stages.line(f"solving over {len(idx)} views: closed forms, then "
                + ("RANSAC over views and the maximum-likelihood refinement" if config.method == "auto"
                   else f"the {config.method} solver"))
    try:
        result = _solve(config, E_used, C_used, camera, [detections[i] for i in idx] if detections else None,
                        None if joints is None else joints[idx], None if cov_cam is None else cov_cam[idx],
                        view_times(idx))
    except DegenerateDataError as exc:
        raise DegenerateDataError(f"{len(idx)} usable views: {exc}", quantity=exc.quantity, value=exc.value) from exc
    for k in result.refinement.get("excluded_views", []):  # views the refinement found not to fit
        i = idx[k]
        used[i] = False
        reasons[i] = "excluded by the refinement: " + result.refinement["excluded_reasons"][
            result.refinement["excluded_views"].index(k)
        ]

    scale = result.refinement.get("camera_scale")
    if scale is not None:  # poses up to scale: the checks, folds and records see the metric ones
        C_used = C_used.copy()
        C_used[:, :3, 3] /= np.asarray(scale["per_view"])[:, None]
        for k, i in enumerate(idx):
            T_cam_target[i] = C_used[k]
    result = _with_systematic(config, result, E_used, C_used)
    t_check = stages.elapsed()
    stages.line(f"checking the data and the result over {len(idx)} views (checks, leave-one-view-out validation)")
    kin = result.refinement.get("kinematics")
    E_model = None
    if kin is not None and joints is not None:
        E_model = _kinematic_poses(kin, robot.T, joints, config.joints.robot)
    from .diagnose.validation import LOO_MAX_FOLDS

    diagnosis, honest = _diagnose(config, E_used, list(C_used), result, idx, images, camera,
                          [detections[i] for i in idx] if detections else None,
                          None if timestamps is None else (timestamps[0][idx], timestamps[1][idx]),
                          None if joints is None else joints[idx],
                          check_distortion=source == "given" and not config.refine.get("intrinsics", False),
                          T_base_ee_model=None if E_model is None else E_model[idx],
                          cov_cam=None if cov_cam is None else cov_cam[idx],
                          on_fold=stages.counter("leave-one-view-out fold", min(len(idx), LOO_MAX_FOLDS)))
    t_end = stages.elapsed()
    stages.line(f"done in {t_end:.1f} s (detection and poses {t_solve:.1f} s, solve {t_check - t_solve:.1f} s, "
                f"checks and validation {t_end - t_check:.1f} s)")
    if honest is not None:  # the uncertainty with the model error the jackknife over views measured
        result = replace(result, uncertainty=honest)
    if paired is not None and streams_info is not None:  # X's covariance marginal over the estimated clock offset
        from .streams.uncertainty import offset_uncertainty

        spec = config.streams
        assert spec is not None
        result, term = offset_uncertainty(result, paired[2], paired[0], interpolation=spec.interpolation,
                                          max_gap_s=spec.max_gap_s, camera_scale=config.camera_motion_scale)
        streams_info["offset"]["x_uncertainty"] = term
    if diagnosis is not None:
        from .diagnose.coverage import coverage_summary

        kept = [k for k, i in enumerate(idx) if used[i]]
        uv = [detections[idx[k]].uv for k in kept] if detections else None
        diagnosis["coverage"] = coverage_summary(config.setup, E_used[kept], uv,
                                                 None if camera is None else (camera.width, camera.height))

    res_r = dict(zip(idx, result.residual_rotation_deg.tolist(), strict=True))
    res_t = dict(zip(idx, result.residual_translation_mm.tolist(), strict=True))
    views = tuple(
        ViewRecord(
            index=i,
            image=images[i],
            used=used[i],
            reason=reasons[i],
            n_points=npts[i],
            reprojection_rms_px=rms[i],
            T_base_ee=robot.T[i],
            T_cam_target=T_cam_target[i],
            pose_source=robot.sources[i],
            residual_rotation_deg=res_r.get(i),
            residual_translation_mm=res_t.get(i),
            T_base_ee_model=None if E_model is None else E_model[i],
        )
        for i in range(n)
    )
    return CalibrationRun(config, result, views, camera, source, intr_rms, tuple(detections), diagnosis, notes,
                          streams_info)


def stream_pose_tables(config: CalibrationConfig) -> tuple[PoseTable, PoseTable, dict[str, Any]]:
    """Read a ``streams:`` config's streams and pair them (:func:`handeyecal.streams.pair_streams`).

    Returns
    -------
    robot, tracker : PoseTable
        The keyframes' ``T_base_ee`` (the robot stream interpolated at the camera time plus the offset) and
        ``T_cam_target``, metres; sources name the stream and the times.
    info : dict
        :meth:`handeyecal.streams.StreamPairing.to_dict`, for ``result.json``'s ``streams``.

    Raises
    ------
    ConfigError, DataError, DegenerateDataError
        From the readers and the pairing (a file, line or topic named; a gap named).
    """
    return _stream_tables(*_pair_config_streams(config))


def _pair_config_streams(config: CalibrationConfig) -> tuple[Any, Any, Any, list[dict[str, Any]]]:
    """The robot stream, the camera stream, their :class:`~handeyecal.streams.StreamPairing` and the images
    without a target pose, of a ``streams:`` config (:func:`stream_pose_tables`)."""
    from .errors import ConfigError
    from .streams import pair_streams
    from .streams.reader import (
        is_image_topic,
        iter_image_stream,
        joints_to_poses,
        read_camera_info,
        read_joint_stream,
        read_pose_stream,
    )

    spec = config.streams
    assert spec is not None
    if spec.robot is not None:
        robot = read_pose_stream(spec.robot, spec.base_dir, "streams.robot")
    else:
        assert spec.joints is not None
        robot = joints_to_poses(read_joint_stream(spec.joints, spec.base_dir, "streams.joints"),
                                str(spec.joints["model"]).lower())
    failed: list[dict[str, Any]] = []
    if is_image_topic(spec.camera, spec.base_dir):  # images: the target detected in each, its pose by PnP
        from .streams.images import detect_image_stream

        if config.target is None:
            raise ConfigError("target: missing; the image stream streams.camera needs the target's description")
        intr = config.camera
        folder = spec.camera.get("format") == "images"
        if intr is None and folder:
            raise ConfigError("camera: missing; the image folder streams.camera needs the camera's intrinsics "
                              "(camera: {intrinsics: file} or inline K, dist, width, height)")
        if intr is None:
            intr = read_camera_info(spec.base_dir / str(spec.camera["file"]),
                                    str(spec.camera.get("camera_info_topic", "/camera_info")))
        src = Path(str(spec.camera["file"])).name
        camera, failed = detect_image_stream(iter_image_stream(spec.camera, spec.base_dir), config.target, intr,
                                             f"{src}/" if folder else f"{src} {spec.camera['topic']}")
    else:
        camera = read_pose_stream(spec.camera, spec.base_dir, "streams.camera")
    pairing = pair_streams(robot, camera, config.setup, offset=spec.offset, max_offset_s=spec.max_offset_s,
                           interpolation=spec.interpolation, max_gap_s=spec.max_gap_s, exposure_s=spec.exposure_s,
                           blur_ref_deg=spec.blur_ref_deg, n_keyframes=spec.keyframes,
                           camera_scale=config.camera_motion_scale)
    return robot, camera, pairing, failed


def _stream_tables(robot: Any, camera: Any, pairing: Any, failed: list[dict[str, Any]]
                   ) -> tuple[PoseTable, PoseTable, dict[str, Any]]:
    """:func:`stream_pose_tables`'s tables and account from :func:`_pair_config_streams`."""
    from .io.poses import PoseTable

    idx = pairing.camera_index.tolist()
    cam_src = [camera.sources[i] if camera.sources else f"{camera.name}[{i}]" for i in idx]
    names = tuple(f"{camera.name}[{i}] t={t:.4f}s" for i, t in zip(idx, pairing.t_camera, strict=True))
    rob_src = tuple(f"{robot.name} at {t:.4f} s" for t in pairing.t_robot)
    info = pairing.to_dict(camera.t)
    if failed:  # images without a target pose come first in the dropped list (their index: in the image stream)
        info["images"] = {"n_images": len(camera) + len(failed), "n_failed": len(failed)}
        info["dropped"] = [{"index": f["index"], "t_camera_s": f["t_camera_s"], "reason": f["reason"]}
                           for f in failed] + info["dropped"]
        info["n_dropped"] += len(failed)
        info["dropped_by_reason"]["target not found or pose failed"] = len(failed)
    return PoseTable(pairing.T_base_ee, rob_src, names), PoseTable(pairing.T_cam_target, tuple(cam_src), names), info


def _single_tag_id(config: CalibrationConfig) -> tuple[CalibrationConfig, tuple[str, ...]]:
    """A single-tag target (``apriltag``) configured without ``tag_id``: the one id the images show, and a note
    saying so; several ids are a :class:`~handeyecal.errors.ConfigError` naming them (the config must choose)."""
    target = config.target
    raw_target = config.raw.get("target")
    if (target is None or target.type != "apriltag" or not config.image_paths
            or not isinstance(raw_target, dict) or "tag_id" in raw_target):
        return config, ()
    from .detect import tag_ids_seen
    from .errors import ConfigError

    seen = tag_ids_seen(config.image_paths, target.dictionary)
    if len(seen) > 1:
        listed = ", ".join(f"{i} (in {k} images)" for i, k in sorted(seen.items(), key=lambda s: -s[1]))
        raise ConfigError(f"target.tag_id: not given, and the images show several {target.dictionary} tags: "
                          f"{listed}; set target.tag_id to the tag on the target")
    if not seen:
        return config, ()  # detection says that no tag was found
    (tid, k), = seen.items()
    note = (f"target.tag_id not given: using tag {tid}, the only {target.dictionary} id in the images (seen in {k} "
            f"of {len(config.image_paths)})")
    return replace(config, target=replace(target, tag_id=tid)), (note,)


def _grouped_reasons(failed: Sequence[tuple[str, str]], names_shown: int = 3) -> str:
    """Failed views as ``reason (k views: a, b, c and m more)``, one entry per distinct reason, most frequent
    first: a reason shared by every image is said once, not once per image."""
    groups: dict[str, list[str]] = {}
    for name, reason in failed:
        groups.setdefault(reason or "no reason given", []).append(name)
    parts = []
    for reason, names in sorted(groups.items(), key=lambda g: -len(g[1])):
        shown = ", ".join(names[:names_shown]) + (f" and {len(names) - names_shown} more"
                                                    if len(names) > names_shown else "")
        parts.append(f"{reason} ({len(names)} view{'s' if len(names) > 1 else ''}: {shown})")
    return "; ".join(parts)


def _with_systematic(config: CalibrationConfig, result: HandEyeResult, T_base_ee: Array, T_cam_target: Array
                     ) -> HandEyeResult:
    """The result with the correlated robot pose error in its uncertainty (``refine.systematic``, default on): for
    the maximum-likelihood results whose arm errors were not estimated (no ``joints`` block), from the used views'
    flange corrections (:func:`handeyecal.refine.systematic.systematic_robot_error`)."""
    from .refine.systematic import systematic_robot_error

    unc = result.uncertainty
    if (unc is None or not config.refine.get("systematic", True) or "kinematics" in result.refinement
            or result.method not in ("ml_reprojection", "ml_poses")):
        return result
    keep = np.setdiff1d(np.arange(len(T_base_ee)), result.refinement.get("excluded_views", []))
    if keep.size < 4:
        return result
    C = T_cam_target[keep].copy()
    C[:, :3, 3] *= float(result.refinement.get("target", {}).get("scale", 1.0))  # PnP poses of the fitted size
    from .lowdof import prior_rows

    Jp = prior_rows(config.priors, result.X, result.Y)
    err = systematic_robot_error(config.setup, result.X, result.Y, T_base_ee[keep], C,
                                 prior_information=Jp.T @ Jp if config.priors else None)
    return replace(result, uncertainty=unc.with_systematic(err))


def _observations(config: CalibrationConfig, detections: list[Any]) -> Any:
    """Stack the views' detected corners with their target-frame coordinates (``CornerObservations``)."""
    from .refine import CornerObservations

    return CornerObservations.from_views(
        [d.point_ids for d in detections], [d.uv for d in detections], config.target.object_points()
    )


def _solve(
    config: CalibrationConfig,
    T_base_ee: Array,
    T_cam_target: Array,
    camera: CameraModel | None,
    detections: list[Any] | None,
    joints: Array | None = None,
    cov_cam: Array | None = None,
    view_times: Array | None = None,
) -> HandEyeResult:
    """The calibration of the usable views.

    ``method: auto`` with images: the closed forms (for the record and the agreement check), then the joint
    maximum-likelihood adjustment on the corner reprojection error with the robot poses as nuisance parameters and
    the noise scales estimated from the data, started from RANSAC over views and the best closed form on its
    inliers (:func:`refine_views`: with the target's size and the arm's joint offsets estimated when the config
    calls for them). Without images (``target_poses``): the same at the pose level, weighted by the tracker poses'
    covariances ``cov_cam`` ((N, 6, 6), left tangent of ``T_cam_target``: rad², rad·m, m²) when the config gives
    them. A solver name: that closed form
    alone.
    """
    from .problem import absolute_form, one_axis_uncertainty, refinement_summary, view_residuals

    if config.method != "auto" or detections is None or camera is None:
        kin = _kinematics_args(config, joints) if config.method == "auto" else {}
        if config.method == "auto" and cov_cam is not None:
            kin["cov_cam"] = cov_cam
        if config.method == "auto" and config.priors:
            kin["prior"] = config.priors
        if config.camera_motion_scale != "known":  # target poses up to scale (monocular SfM / VO)
            kin["camera_scale"] = config.camera_motion_scale
            if config.camera_motion_scale == "drift" and view_times is not None:  # the camera's times (seconds)
                kin["view_times"] = view_times
        res = calibrate_poses(T_base_ee, T_cam_target, setup=config.setup, method=config.method, **kin)
        if "kinematics" in res.refinement:  # pose level (target_poses) with the arm's joint offsets
            kin_summary = {"model": config.joints.model, **res.refinement["kinematics"]}
            res = replace(res, refinement={**res.refinement, "kinematics": kin_summary})
        return res
    try:
        closed = calibrate_poses(T_base_ee, T_cam_target, setup=config.setup, method="closed_form")
        start = None
    except DegenerateDataError as exc:
        if exc.quantity != "axis_spread_deg":
            raise
        # motion about one axis (a SCARA): the pose-level estimate with the priors is the start (it refuses, naming
        # the config key, what neither the data nor a prior determine)
        closed = start = calibrate_poses(T_base_ee, T_cam_target, setup=config.setup, method="auto",
                                         prior=config.priors)
    opts = config.refine
    try:
        ref = refine_views(config, T_base_ee, T_cam_target, camera, detections, joints, start)
    except DegenerateDataError as exc:
        # The views do not fit one rigid model (a wrong square size, swapped inputs): keep the closed form, say
        # why the refinement could not run; the checks and the verdict then tell the user what to fix.
        return replace(closed, refinement={"start": closed.method, "error": str(exc)})
    if start is not None and "low_dof" in start.refinement:  # the one-axis tilt's noise (problem.one_axis_uncertainty)
        ref = replace(ref, uncertainty=one_axis_uncertainty(ref.uncertainty, _one_axis_motion(start), ref.X,
                                                            config.priors))
    estimate_scale = ref.target_scale_sigma is not None
    C = T_cam_target.copy()
    C[:, :3, 3] *= ref.target_scale  # the PnP poses of a target of the size the refinement used
    E = T_base_ee if joints is None else ref.kinematic_flange_poses(T_base_ee, joints)
    A, B = absolute_form(config.setup, E, C)
    r, t = view_residuals(A, B, ref.X, ref.Y)
    summary = refinement_summary(ref, closed.method)
    summary["predicted_sigma_by_n"] = _predicted_sigma_by_n(config, ref, camera, detections)
    square = config.target.square or config.target.marker if config.target is not None else None
    summary["target"] = {
        "mode": opts.get("target_scale", "auto"),
        "estimated": estimate_scale,
        "scale": float(ref.target_scale),
        "scale_sigma": ref.target_scale_sigma,
        "configured_size_mm": None if not square else 1e3 * square,
        "measured_size_mm": None if not (square and estimate_scale) else 1e3 * square * ref.target_scale,
        "measured_size_sigma_mm": None if not (square and estimate_scale) else 1e3 * square * ref.target_scale_sigma,
    }
    if "kinematics" in summary:
        summary["kinematics"] = {"model": config.joints.model, **summary["kinematics"]}
    if config.refine.get("intrinsics"):
        summary["camera"] = ref.camera.to_dict()
        summary["camera_sigma"] = ref.uncertainty.to_dict().get("intrinsics", {})
    if start is not None:
        summary["start"] = "one_axis"
    summary.update(image_low_dof_summary(config, ref, start))
    return HandEyeResult(config.setup, ref.X, ref.Y, "ml_reprojection", r, t * 1e3, closed.candidates,
                         ref.uncertainty, summary)


def image_low_dof_summary(config: CalibrationConfig, ref: Any, start: HandEyeResult | None) -> dict[str, Any]:
    """``components`` and ``low_dof`` of the image-level result (:func:`handeyecal.problem.low_dof_summary`): the
    components' sources from its covariance; the one-axis figures of the pose-level start, with the sigmas along
    the axis recomputed from the image-level covariance."""
    from .problem import low_dof_summary

    motion = _one_axis_motion(start) if start is not None and "low_dof" in start.refinement else None
    return low_dof_summary(config.setup, ref.X, ref.Y, ref.uncertainty.cov[:12, :12], config.priors, motion)


def _one_axis_motion(start: HandEyeResult) -> Any:
    """The :class:`handeyecal.lowdof.OneAxisMotion` of a one-axis start's ``refinement.low_dof``."""
    from .lowdof import OneAxisMotion

    lo = start.refinement["low_dof"]
    return OneAxisMotion(np.asarray(lo["axis_X"]), np.asarray(lo["axis_Y"]), lo["tilt_rms_deg"],
                         float("inf") if lo["tilt_F"] is None else lo["tilt_F"], lo["tilt_F_crit"],
                         lo["axis_spread_deg"])


def with_intrinsics_default(config: CalibrationConfig, source: str) -> tuple[CalibrationConfig, str | None]:
    """The config with ``refine.intrinsics`` defaulted for intrinsics of this ``source``, and the note that says so.

    Intrinsics calibrated from these very corners (``source == "calibrated"``: no camera block) are refined with X
    unless the config says otherwise, so that their error is in X's uncertainty and the leave-one-view-out folds
    re-estimate them. Held at calibrateCamera's estimate, on simulated 15-view sets the truth lay outside X's 95 %
    region in 10 of 10 seeds (Mahalanobis² in the thousands) and the translation error was 8x larger
    (``tests/test_sim_dataset.py``). Given intrinsics stay as they are.
    """
    if source != "calibrated" or "intrinsics" in config.refine or config.method != "auto":
        return config, None
    return (replace(config, refine={**config.refine, "intrinsics": True}),
            "intrinsics calibrated from these images: refined with the hand-eye transform, so that their "
            "uncertainty is in X's (refine.intrinsics: false holds them at the calibration)")


def refine_views(
    config: CalibrationConfig,
    T_base_ee: Array,
    T_cam_target: Array,
    camera: CameraModel,
    detections: Sequence[Any],
    joints: Array | None = None,
    start: HandEyeResult | None = None,
) -> Any:
    """The pipeline's maximum-likelihood estimator on a set of posed views (``method: auto`` with images).

    RANSAC over views and the best closed form on its inliers, then the joint reprojection adjustment
    (:func:`handeyecal.refine.refine_reprojection`) with the robot poses as nuisance parameters, the noise scales
    estimated unless the config's ``refine:`` block fixes them, each view's robot pose error Student-t
    (``VIEW_DOF``: views that are off weighed down, only gross errors excluded by the test at ``VIEW_TEST_ALPHA``), the
    target's size estimated when ``refine.target_scale`` says so (:func:`_target_scale_start`), and, given the
    views' joint angles (``joints`` block) and unless ``refine.joint_offsets: false``, the arm's joint offsets.

    Parameters
    ----------
    config : CalibrationConfig
    T_base_ee, T_cam_target : ndarray, shape (N, 4, 4)
        Flange poses and the views' PnP target poses (nominal target size), metres.
    camera : CameraModel
    detections : sequence of Detection
        The N views' detections, in the same order.
    joints : ndarray, shape (N, J), optional
        The views' joint angles, radians (``config.joints`` names the arm).
    start : HandEyeResult, optional
        A start (the pose-level estimate, for motion about one axis, which RANSAC's closed forms cannot solve);
        then no RANSAC. The config's ``prior:`` block is used in any case.

    Returns
    -------
    handeyecal.refine.RefinementResult
    """
    from .problem import VIEW_TEST_ALPHA
    from .refine import refine_reprojection
    from .refine.reprojection import VIEW_DOF

    opts = config.refine
    sigma_robot = _fixed_robot_noise(opts)
    s0, estimate_scale = _target_scale_start(config, T_base_ee, T_cam_target)
    X0, Y0 = (None, None) if start is None else (start.X, start.Y)
    return refine_reprojection(_observations(config, list(detections)), T_base_ee, camera, config.setup, X0, Y0,
                               T_cam_target=T_cam_target, ransac=start is None, alpha=VIEW_TEST_ALPHA,
                               priors=config.priors,
                               view_dof=opts.get("view_dof", VIEW_DOF),
                               refine_intrinsics=opts.get("intrinsics", False), sigma_px=opts.get("sigma_px"),
                               sigma_robot=sigma_robot, target_scale=s0, estimate_target_scale=estimate_scale,
                               **_kinematics_args(config, joints))


def _fixed_robot_noise(opts: dict[str, Any]) -> tuple[float, float] | None:
    """The robot noise the config's ``refine`` block fixes, ``(rotation_rad, translation_m)`` per axis, or None."""
    if "sigma_robot_rotation_deg" not in opts:
        return None
    return float(np.deg2rad(opts["sigma_robot_rotation_deg"])), opts["sigma_robot_translation_mm"] * 1e-3


def _kinematics_args(config: CalibrationConfig, joints: Array | None) -> dict[str, Any]:
    """The joint-offset arguments (``joints``, ``robot``) of ``refine_reprojection``, ``refine_poses`` and
    ``calibrate_poses`` for the config: none without joints, or when ``refine.joint_offsets: false``."""
    if joints is None or config.joints is None or not config.refine.get("joint_offsets", True):
        return {}
    from .refine.kinematic_model import KinematicOptions

    return {"joints": joints, "robot": config.joints.robot,
            "kinematics": KinematicOptions(**config.refine.get("kinematics", {"model": DEFAULT_KINEMATICS}))}


def _kinematic_poses(kin: dict[str, Any], T_base_ee: Array, joints: Array, arm: Any) -> Array:
    """Recorded flange poses corrected by the kinematic errors of ``result.refinement["kinematics"]`` (every
    view): its ``dh_delta`` (every DH parameter), or the joint offsets alone."""
    from .kinematics import offset_flange_poses

    if "dh_delta" in kin:
        moved = arm.with_dh_delta(np.asarray(kin["dh_delta"], dtype=np.float64)).fk(joints)
    else:
        moved = arm.fk(joints + np.deg2rad(np.asarray(kin["joint_offsets_deg"], dtype=np.float64)))
    return offset_flange_poses(T_base_ee, np.asarray(kin["tool"], dtype=np.float64), arm.fk(joints), moved)


def _target_scale_start(config: CalibrationConfig, T_base_ee: Array, T_cam_target: Array) -> tuple[float, bool]:
    """Start value of the target's length scale and whether the refinement estimates it (``refine.target_scale``).

    ``auto``: estimated when the scale check (:func:`handeyecal.diagnose.check_scale`) finds the configured size
    wrong by more than its error threshold (3 %) and the ratio is no unit factor (a unit mix-up is a config error
    to fix, not a size to measure); it then starts from the check's ratio. Smaller deviations are left alone: on
    real data they are as often other model errors (intrinsics) as a wrong size, and estimating the scale costs
    translation precision.
    """
    mode = config.refine.get("target_scale", "auto")
    if mode == "fixed":
        return 1.0, False
    from .diagnose.checks import check_scale

    rep = check_scale(T_base_ee, T_cam_target, config.setup)
    ratio = rep.figures.get("ratio")
    if mode == "estimate":
        return (1.0 / ratio if ratio else 1.0), True
    wrong = any(f.code == "scale_mismatch" and f.severity == "error" for f in rep.findings)
    if wrong and ratio and rep.figures.get("unit_factor") is None:
        return 1.0 / ratio, True
    return 1.0, False


def _diagnose(
    config: CalibrationConfig,
    T_base_ee: Array,
    T_cam_target: list[Array],
    result: HandEyeResult,
    idx: list[int],
    images: list[str],
    camera: CameraModel | None,
    detections: list[Any] | None,
    timestamps: tuple[Array, Array] | None = None,
    joints: Array | None = None,
    check_distortion: bool = False,
    T_base_ee_model: Array | None = None,
    cov_cam: Array | None = None,
    on_fold: Callable[[], None] | None = None,
) -> tuple[dict[str, Any], Uncertainty | None]:
    """Checks, leave-one-out validation, jackknife and verdict over the used views, with view indices of the
    dataset (``check_distortion``, ``T_base_ee_model``: as for :func:`handeyecal.diagnose.diagnose`; ``cov_cam``:
    the tracker poses' covariances, for the pose-level folds; ``on_fold``: called after each leave-one-out fold,
    for the progress line); and the result's uncertainty with model error included (None without one).

    The folds refit the result's estimator without each view, on the views the result used: views the refinement
    excluded stay out of every fold (a fold never re-admits what the full fit rejected)."""
    from .diagnose import diagnose
    from .diagnose.validation import LOO_MAX_FOLDS

    target = config.target
    corners = None
    center = None
    square = None
    if target is not None:
        obj = target.object_points()
        x0, y0, x1, y1 = target.extent()
        center = np.array([(x0 + x1) / 2, (y0 + y1) / 2, 0.0])
        square = target.square or target.marker or None
        if detections is not None:
            corners = [(obj[d.point_ids], d.uv) for d in detections]
    fold_fit = None
    excluded = result.refinement.get("excluded_views", [])
    if result.method == "ml_reprojection" and detections is not None and camera is not None:
        fold_fit = _reprojection_fold_fit(config, T_base_ee, camera, detections, result, joints)
    elif result.method == "ml_poses":
        fold_fit = _pose_fold_fit(config, T_base_ee, T_cam_target, result,
                                  joints if "kinematics" in result.refinement else None, cov_cam)
    if fold_fit is not None and excluded:
        inner, out = fold_fit, np.isin(np.arange(len(T_base_ee)), excluded)

        def fold_fit(keep: NDArray[np.bool_]) -> Any:
            return inner(keep & ~out)

        fold_fit.__name__ = getattr(inner, "__name__", "fold_fit")
    if fold_fit is not None and on_fold is not None:
        counted = fold_fit

        def fold_fit(keep: NDArray[np.bool_]) -> Any:
            try:
                return counted(keep)
            finally:
                on_fold()

        fold_fit.__name__ = getattr(counted, "__name__", "fold_fit")
    scale = result.refinement.get("target", {})
    d = diagnose(
        T_base_ee, np.stack(T_cam_target), config.setup, X=result.X, camera=camera, corners=corners,
        target_center_m=center, view_names=image_names([images[i] for i in idx])[0], square_m=square,
        fold_fit=fold_fit,
        measured_scale=(scale["scale"], scale["scale_sigma"]) if scale.get("estimated") else None,
        joints=joints if "kinematics" in result.refinement else None,
        model_uncertainty=result.uncertainty,
        timestamps_robot=None if timestamps is None else timestamps[0],
        timestamps_camera=None if timestamps is None else timestamps[1],
        check_distortion=check_distortion, T_base_ee_model=T_base_ee_model,
        excluded_views=excluded, view_weights=_student_weights(config, result), priors=config.priors,
        max_folds=LOO_MAX_FOLDS,
    )
    return _remap_views(d.to_dict(), idx), d.uncertainty


def _student_weights(config: CalibrationConfig, result: HandEyeResult) -> list[float] | None:
    """The views' weights under the refinement's Student-t view model (``refine.view_dof``), or None when it used
    the Gaussian one or did not run."""
    from .refine.reprojection import VIEW_DOF

    w = result.refinement.get("view_weights")
    if not w or config.refine.get("view_dof", VIEW_DOF) is None:
        return None
    return [float(v) for v in w]


def image_names(images: list[str]) -> tuple[list[str], str | None]:
    """Names of the views' images for messages and the summary: as shown (relative to the config's folder), or,
    where they lie outside it, relative to the folder they share, which is returned too (None when the names are
    the images as given). The file name is never lost."""
    if not any(os.path.isabs(i) for i in images):
        return images, None
    try:
        common = os.path.commonpath([os.path.dirname(i) for i in images])
    except ValueError:  # mixed drives or relative and absolute paths
        return images, None
    if not common:
        return images, None
    return [os.path.relpath(i, common) for i in images], common


def _reprojection_fold_fit(
    config: CalibrationConfig, T_base_ee: Array, camera: CameraModel, detections: list[Any], result: HandEyeResult,
    joints: Array | None = None,
) -> Any:
    """Leave-one-out folds of the reprojection refinement: the same estimator as the result, on the kept views'
    corners, started from the full solution (no RANSAC), with the noise scales estimated again (unless the config
    fixes them) and the target's scale too when the run estimated it. The folds are the jackknife's input: with
    the full run's noise scales held, they moved less than the whole estimator does (pumpkin's jackknife over
    re-runs of ``calibrate`` was 1.53x the reported sigma then, 1.26x now; ``benchmarks/stability.py``)."""
    from .refine import refine_reprojection
    from .refine.reprojection import VIEW_DOF

    scale = result.refinement.get("target", {})
    opts = config.refine

    def reprojection_refinement(keep: NDArray[np.bool_]) -> Any:
        obs = _observations(config, [d for d, k in zip(detections, keep, strict=True) if k])
        return refine_reprojection(obs, T_base_ee[keep], camera, config.setup, result.X, result.Y, ransac=False,
                                   view_dof=opts.get("view_dof", VIEW_DOF), sigma_px=opts.get("sigma_px"),
                                   sigma_robot=_fixed_robot_noise(opts), reject_views=False,
                                   refine_intrinsics=opts.get("intrinsics", False),
                                   target_scale=scale.get("scale", 1.0),
                                   estimate_target_scale=bool(scale.get("estimated")), priors=config.priors,
                                   **_kinematics_args(config, None if joints is None else joints[keep]))

    return reprojection_refinement


def _pose_fold_fit(
    config: CalibrationConfig,
    T_base_ee: Array,
    T_cam_target: list[Array],
    result: HandEyeResult,
    joints: Array | None,
    cov_cam: Array | None,
) -> Any:
    """Leave-one-out folds of the pose-level refinement (``target_poses`` configs), the estimator that made the
    result: weighted by the tracker poses' covariances when given, and with a ``joints`` block estimating the
    arm's joint offsets again (the held-out view is then predicted from its recorded pose corrected by that fold's
    offsets); started from the full solution, without RANSAC. With the camera's scale estimated (``T_cam_target``
    then the metric poses) each fold estimates it again."""
    from .refine import refine_poses

    C = np.stack(T_cam_target)
    # poses up to scale (given here metric, divided by the full fit's scale): each fold estimates it again
    scaled = "camera_scale" in result.refinement
    drift = scaled and result.refinement["camera_scale"]["model"] == "drift"

    def pose_refinement(keep: NDArray[np.bool_]) -> Any:
        kin = {} if joints is None else _kinematics_args(config, joints[keep])
        return refine_poses(T_base_ee[keep], C[keep], config.setup, result.X, result.Y, ransac=False,
                            reject_views=False, cov_cam=None if cov_cam is None else cov_cam[keep],
                            priors=config.priors, camera_scale=scaled, scale_drift=drift, **kin)

    return pose_refinement


def _remap_views(node: Any, idx: list[int]) -> Any:
    """Map view positions among the used views (``views`` lists, ``worst_view_*`` indices) to dataset indices."""
    if isinstance(node, dict):
        out = {}
        for k, v in node.items():
            if k == "views" and isinstance(v, list) and all(isinstance(i, int) for i in v):
                out[k] = [idx[i] for i in v]
            elif k.startswith("worst_view") and isinstance(v, int):
                out[k] = idx[v]
            else:
                out[k] = _remap_views(v, idx)
        return out
    if isinstance(node, list):
        return [_remap_views(v, idx) for v in node]
    return node


def image_views(
    config: CalibrationConfig,
    T_base_ee: Array,
    cache_dir: str | os.PathLike[str] | None = None,
    progress: bool = False,
    workers: int | None = None,
) -> tuple[CameraModel, str, float | None, list[Any], list[Any]]:
    """Detect the target in every image, get the intrinsics, make board orientation consistent, and estimate each
    view's target pose: the pipeline's steps before solving.

    Parameters
    ----------
    config : CalibrationConfig
        A config with images.
    T_base_ee : ndarray, shape (N, 4, 4)
        The recorded flange poses (they resolve the flips of symmetric boards).
    cache_dir, progress, workers
        As for :func:`run_calibration`.

    Returns
    -------
    camera : CameraModel
    source : {"given", "calibrated"}
    intrinsics_rms_px : float or None
    detections : list of Detection
        One per image, in its final point order.
    poses : list of ViewPose
        One per image (``ok``, ``T_cam_target``, ``rms_px``, ``reason``).
    """
    from .detect import detect_images, resolve_flips
    from .errors import DetectionError
    from .targets import TAG_TYPES
    from .vision import calibrate_intrinsics, estimate_target_poses

    target = config.target
    assert target is not None  # guaranteed by parse_config when images are given
    # given intrinsics are used by the tag detectors (edges straight in the undistorted image)
    detections = detect_images(config.image_paths, target, progress=progress, cache_dir=cache_dir, workers=workers,
                               camera=config.camera)
    if not any(d.ok for d in detections):
        raise DetectionError(_nothing_found(config, detections))
    if config.camera is not None:
        camera, source, intr_rms = _camera_for_images(config.camera, detections), "given", None
    else:
        camera, intr_rms, _ = calibrate_intrinsics(detections, target, model=config.camera_model)
        source = "calibrated"
        if target.type in TAG_TYPES and np.any(camera.dist):
            # tag corners come from edges that are straight in the undistorted image only: locate them again
            # through the distortion just calibrated, and calibrate from those (one pass: the distortion from the
            # first corners is already close)
            detections = detect_images(config.image_paths, target, progress=progress, cache_dir=cache_dir,
                                       workers=workers, camera=camera)
            camera, intr_rms, _ = calibrate_intrinsics(detections, target, model=config.camera_model)
    detections = resolve_flips(detections, target, camera=camera, T_base_ee=T_base_ee)
    poses = estimate_target_poses(detections, target, camera)
    return camera, source, intr_rms, list(detections), poses


def _nothing_found(config: CalibrationConfig, detections: Sequence[Any]) -> str:
    """One line for a target found in no image: for a grid target, the size the images do show (neighbouring
    counts tried on a failed image, :func:`handeyecal.detect.suggest_grid_size`); otherwise each distinct reason
    once, with how many images gave it."""
    from .detect import suggest_grid_size

    target = config.target
    assert target is not None
    n = len(detections)
    if n == 0:
        return f"the {target.type} target: no images"
    base = _config_dir(config)
    head = f"the {target.type} target was found in none of the {n} images"
    if target.type in ("chessboard", "circles"):
        head = (f"the {target.type} {target.cols}x{target.rows} (cols x rows"
                f"{', inner corners' if target.type == 'chessboard' else ''}) was found in none of the {n} images")
    found = suggest_grid_size(config.image_paths, target, camera=config.camera)
    if found is not None:
        cols, rows, path = found
        hint = (f"; check the inner-corner count (a board of {target.cols}x{target.rows} squares has "
                f"{target.cols - 1}x{target.rows - 1} inner corners)"
                if target.type == "chessboard" and (cols, rows) == (target.cols - 1, target.rows - 1) else "")
        return (f"{head}; {_display(Path(path), base)} shows a {cols}x{rows} {target.type}: set target: "
                f"{{cols: {cols}, rows: {rows}}}{hint}")
    tried = (f"; neighbouring counts tried on {_display(config.image_paths[0], base)} found nothing either"
             if target.type in ("chessboard", "circles") else "")
    reasons = _grouped_reasons([(_display(p, base), d.reason)
                                for p, d in zip(config.image_paths, detections, strict=True)])
    return f"{head}{tried}: {reasons}"


def _camera_for_images(camera: CameraModel, detections: Sequence[Any]) -> CameraModel:
    """The given intrinsics, checked against the images' size (or given it when they do not say theirs).

    Raises
    ------
    DataError
        An image whose size differs from the one the intrinsics are for (calibrated at another resolution).
    """
    sized = [d for d in detections if any(d.image_size)]
    if not sized:
        return camera
    if camera.width and camera.height:
        for d in sized:
            if tuple(d.image_size) != (camera.width, camera.height):
                raise DataError(
                    f"{d.image}: image is {d.image_size[0]}x{d.image_size[1]} pixels but the intrinsics are for "
                    f"{camera.width}x{camera.height}; calibrate the camera at the resolution of the images"
                )
        return camera
    w, h = sized[0].image_size
    return replace(camera, width=int(w), height=int(h))


# ----------------------------------------------------------------------------------------------------------------
# outputs
# ----------------------------------------------------------------------------------------------------------------
def inputs_digest(config: CalibrationConfig) -> str:
    """SHA-256 over the config file and every file it names (images, poses, intrinsics), in a fixed order."""
    h = hashlib.sha256()
    files: list[Path] = []
    if config.config_path is not None:
        files.append(Path(config.config_path))
    files.extend(config.image_paths)
    for spec in (config.robot_poses, config.target_poses):
        if spec is not None:
            files.extend(spec.paths)
    if config.streams is not None:
        files.extend(config.streams.paths)
    intr = (config.raw.get("camera") or {}).get("intrinsics") if isinstance(config.raw.get("camera"), dict) else None
    if isinstance(intr, str):
        files.append(_config_dir(config) / intr)
    expanded = [g for f0 in files for g in (sorted(p for p in f0.rglob("*") if p.is_file()) if f0.is_dir() else [f0])]
    for f in expanded:
        h.update(str(f.name).encode())  # a ROS 2 bag is a folder: its files
        with open(f, "rb") as fh:
            for chunk in iter(lambda: fh.read(1 << 20), b""):
                h.update(chunk)
    return h.hexdigest()


def _predicted_sigma_by_n(config: CalibrationConfig, ref: Any, camera: CameraModel,
                          detections: list[Any]) -> list[dict[str, Any]] | None:
    """The predicted one-sigma of X with the first n used views (``handeyecal.diagnose.coverage.sigma_by_n``), from
    the refinement's own information; None when it cannot be computed (a singular information)."""
    from .diagnose.coverage import refinement_information, sigma_by_n

    try:
        info = refinement_information(ref, _observations(config, detections), camera, config.setup)
    except (np.linalg.LinAlgError, DegenerateDataError):
        return None
    used = np.asarray(ref.views.used, bool)
    extra = None
    if config.priors:  # a SCARA's given height: without it the curve is undetermined along the axis
        from .lowdof import prior_rows

        J = prior_rows(config.priors, ref.X, ref.Y)
        extra = J.T @ J
    return sigma_by_n(info[used], ref.X, extra)


def result_dict(run: CalibrationRun, command: Sequence[str] | None = None) -> dict[str, Any]:
    """The content of ``result.json`` (see ``handeyecal config-help``)."""
    res = run.result
    d = res.to_dict()
    frames = run.config.frames
    cam = run.camera
    source = run.intrinsics_source
    if "camera" in res.refinement:  # refined together with the hand-eye transform
        cam = CameraModel.from_dict(res.refinement["camera"])
        source = f"refined (start: {source})"
    return {
        "description": run.config.raw.get("description"),
        "notes": list(run.notes),
        "setup": res.setup,
        "method": res.method,
        "hand_eye": d["hand_eye"],
        "other": d["other"],
        "frames": frames,
        "n_views": len(run.views),
        "n_used": run.n_used,
        "residuals": _rms_residuals([v for v in run.views if v.used]),
        "residuals_all_views": _rms_residuals(run.views),
        "candidates": d["candidates"],
        "uncertainty": _uncertainty_dict(run),
        "refinement": d["refinement"],
        "views": [v.to_dict() for v in run.views],
        "intrinsics": None
        if cam is None
        else {
            "model": cam.model,
            "K": cam.K.tolist(),
            "dist": cam.dist.tolist(),
            "width": cam.width,
            "height": cam.height,
            "source": source,
            "rms_px": run.intrinsics_rms_px,
        },
        "target": run.config.target.to_dict() if run.config.target is not None else None,
        "streams": run.streams,
        **(run.diagnosis or {}),
        "provenance": {
            "version": __version__,
            "command": " ".join(command) if command is not None else " ".join(sys.argv),
            "created": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
            "config": None if run.config.config_path is None
            else os.path.normpath(os.path.abspath(run.config.config_path)),  # absolute, no ".."
            "inputs_sha256": inputs_digest(run.config),
        },
    }


def _rms_residuals(views: Sequence[ViewRecord]) -> dict[str, float | int | None]:
    """RMS of the views' residuals (rotation deg, translation mm) over those that have one, and their count."""
    r = np.array([v.residual_rotation_deg for v in views if v.residual_rotation_deg is not None], dtype=float)
    t = np.array([v.residual_translation_mm for v in views if v.residual_translation_mm is not None], dtype=float)
    return {
        "rms_rotation_deg": float(np.sqrt(np.mean(r**2))) if r.size else None,
        "rms_translation_mm": float(np.sqrt(np.mean(t**2))) if t.size else None,
        "n_views": int(r.size),
    }


def _uncertainty_dict(run: CalibrationRun) -> dict[str, Any] | None:
    """The result's uncertainty (``Uncertainty.to_dict``) plus the predicted position error of the config's
    ``uncertainty_points`` (default: a point on the optical axis at the median working distance)."""
    unc = run.result.uncertainty
    if unc is None:
        return None
    out = unc.to_dict()
    term = ((run.streams or {}).get("offset") or {}).get("x_uncertainty") or {}
    if term.get("included"):  # the clock offset's share (streams.offset.x_uncertainty)
        out["source"] += " + clock offset"
    points = list(run.config.uncertainty_points)
    what = "from the config's uncertainty_points"
    if not points:
        depths = [v.T_cam_target[2, 3] for v in run.views if v.used and v.T_cam_target is not None]
        points = [("cam", (0.0, 0.0, float(np.median(depths))))]
        what = "on the camera's optical axis at the median target distance; uncertainty_points sets others"
    out["points"] = []
    for frame, xyz in points:
        pe = unc.position_error(np.array(xyz), frame=frame)
        out["points"].append({
            "what": what,
            "point_m": list(xyz),
            "given_frame": pe.given_frame,
            "error_frame": pe.error_frame,
            "sigma_mm": pe.sigma_mm.tolist(),
            "sigma_radial_mm": pe.sigma_radial_mm,
            "radius95_mm": pe.radius_mm,
            "cov_mm2": pe.cov_mm2.tolist(),
        })
    return out


#: Sub-folder of ``--out`` that receives a "do not use" run when the folder holds a previous result that was not.
REJECTED_DIR = "rejected"


def previous_result(out_dir: str | os.PathLike[str]) -> dict[str, Any] | None:
    """The ``result.json`` already in ``out_dir``, or None when there is none (or it cannot be read as one)."""
    path = Path(out_dir) / "result.json"
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) and "hand_eye" in data else None


def output_destination(out_dir: str | os.PathLike[str], level: str | None, *, force: bool = False) -> Path:
    """Where a run with verdict ``level`` writes its outputs when asked for ``out_dir``.

    The rule: a run whose verdict is "do_not_use" does not replace a previous result in ``out_dir`` whose verdict
    was not (good, usable, or a result without a verdict); it goes to ``out_dir/rejected/`` instead, and the
    previous result and its exports stay where they were. ``force`` writes to ``out_dir`` regardless. Every
    other run writes to ``out_dir``.
    """
    out = Path(out_dir)
    if force or level != "do_not_use":
        return out
    prev = previous_result(out)
    if prev is None or (prev.get("verdict") or {}).get("level") == "do_not_use":
        return out
    return out / REJECTED_DIR


def write_outputs(
    run: CalibrationRun,
    out_dir: str | os.PathLike[str],
    command: Sequence[str] | None = None,
    *,
    report: bool = True,
    force: bool = False,
) -> dict:
    """Write ``result.json``, the exports, the view thumbnails and ``report.html`` into ``out_dir``.

    Every file is written atomically, and only after the calibration succeeded, so a failed run never replaces a
    previous result; ``result.json`` is written after the exports it describes, and the report last. A run whose
    verdict is "do_not_use" does not replace a previous result that was not either: it is written to
    ``out_dir/rejected/`` (:func:`output_destination`) unless ``force``. ``provenance.output_dir`` says where the
    files went, and ``provenance.previous_result_kept`` names the result left in place, if any. When the verdict
    is not "good", every export file starts with a warning saying so (:func:`handeyecal.export.verdict_warning`).

    Returns the ``result.json`` content.
    """
    from .export import verdict_warning, write_exports
    from .io.atomic import atomic_write_text
    from .report import build_report, write_thumbnails

    data = result_dict(run, command)
    out = output_destination(out_dir, (data.get("verdict") or {}).get("level"), force=force)
    prov = data["provenance"]
    prov["output_dir"] = str(out)
    if out != Path(out_dir):
        prov["previous_result_kept"] = str(Path(out_dir) / "result.json")
    out.mkdir(parents=True, exist_ok=True)
    frames = data["frames"]
    res = run.result
    if res.setup == "eye_in_hand":
        parent, child = frames["ee"], frames["camera"]
        other = (res.Y, frames["base"], frames["target"])
    else:
        parent, child = frames["base"], frames["camera"]
        other = (res.Y, frames["ee"], frames["target"])
    warning = verdict_warning(data.get("verdict"))
    write_exports(out, res.X, parent, child, other=other, provenance=prov, warning=warning)
    if data["intrinsics"] is not None:  # the camera the result was computed with (refined, calibrated or given)
        from .io.intrinsics import camera_info_yaml_text

        intr = data["intrinsics"]
        cam = CameraModel(K=np.asarray(intr["K"]), dist=np.asarray(intr["dist"]), width=intr["width"],
                          height=intr["height"], model=intr["model"])
        atomic_write_text(out / "camera_info.yaml", camera_info_yaml_text(
            cam, frames["camera"], (warning + "\n" if warning else "") + "ROS camera_info of the intrinsics used "
            f"({intr['source']}); handeyecal {prov['version']}, {prov['created']}"))
    if run.detections:
        write_thumbnails(data, run.detections, run.config.image_paths, out)
    atomic_write_text(out / "result.json", json.dumps(data, indent=2) + "\n")
    if report:
        build_report(out)
    return data
