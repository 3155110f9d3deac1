"""Pose pairs from unsynchronised streams: clock offset, interpolation at the image times, keyframes.

Data flow: robot stream (``T_base_ee`` on the robot's clock) and camera stream (``T_cam_target`` on the camera's
clock) -> coarse offset (cross-correlation, :func:`~handeyecal.streams.offset.coarse_offset`) -> start X, Y on
coarsely paired keyframes -> fine offset (maximum likelihood with X and Y,
:func:`~handeyecal.streams.offset.refine_offset`) -> the robot stream interpolated at ``t + dt`` for every image,
the images it cannot be interpolated for dropped with the reason -> blur weights and keyframes -> pose pairs
with per-pair timestamps, the input of :func:`handeyecal.calibrate_poses` (the pipeline's pose-level path).

A camera stream known only up to scale (``camera_scale="unknown"`` or ``"drift"``: monocular SfM, visual
odometry) needs no scale for the coarse offset (angular speeds); the start X, Y are the scale-aware
:func:`handeyecal.calibrate_poses` on the start keyframes, and the fine offset fits the rotations alone
(``refine_offset(rotation_only=True)``, invariant to any scale of the translations, drifting or not). The blur
weights' camera-target distance is the measured one divided by the closed-form scale
(:func:`handeyecal.refine.camera_scale.closed_form_scale`). The scale itself is estimated on the pairs afterwards,
with ``t_camera`` as the views' times (``calibrate_poses(camera_scale=..., view_times=t_camera)``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..errors import DataError
from .interpolate import PoseInterpolator, TimedPoses
from .keyframes import BLUR_REF_DEG, EXPOSURE_S, blur_angle, blur_weights, select_keyframes
from .offset import MAX_OFFSET_S, CoarseOffset, FineOffset, coarse_offset, refine_offset

Array = NDArray[np.float64]

__all__ = ["StreamPairing", "pair_streams"]

#: Keyframes kept for the calibration by default.
N_KEYFRAMES = 100
#: Keyframes for the start values of the fine offset.
N_START = 40


@dataclass(frozen=True)
class StreamPairing:
    """Pose pairs made from two streams.

    Attributes
    ----------
    T_base_ee, T_cam_target : ndarray, shape (K, 4, 4)
        The keyframes' flange poses (robot stream interpolated at ``t_robot``) and target poses, metres.
    t_camera, t_robot : ndarray, shape (K,)
        Each pair's camera-clock time and the robot-clock time its flange pose is interpolated at
        (``t_camera + offset_s``), seconds.
    camera_index : ndarray of int, shape (K,)
        Each pair's sample index in the camera stream.
    weights : ndarray, shape (K,)
        Each keyframe's blur weight.
    offset_s, offset_sigma_s : float
        The clock offset used (robot minus camera clock) and its standard deviation (0 for a given one), seconds.
    offset_source : {"estimated", "given"}
    coarse, fine : CoarseOffset or None, FineOffset or None
        The two stages of the estimate (None for a given offset).
    status : list of str
        Per camera sample: ``"keyframe"``, ``"not selected (blur weight 0.93, score ...)"`` or ``"dropped: <reason>"``.
    robot_name, camera_name : str
    robot_rate_hz, camera_rate_hz : float
    gaps : list of (float, float)
        The robot stream's gaps, seconds.
    """

    T_base_ee: Array = field(repr=False)
    T_cam_target: Array = field(repr=False)
    t_camera: Array = field(repr=False)
    t_robot: Array = field(repr=False)
    camera_index: NDArray[np.intp] = field(repr=False)
    weights: Array = field(repr=False)
    offset_s: float
    offset_sigma_s: float
    offset_source: str
    coarse: CoarseOffset | None = field(repr=False)
    fine: FineOffset | None = field(repr=False)
    status: list[str] = field(repr=False)
    robot_name: str = "robot"
    camera_name: str = "camera"
    robot_rate_hz: float = float("nan")
    camera_rate_hz: float = float("nan")
    gaps: list[tuple[float, float]] = field(default_factory=list)

    @property
    def dropped(self) -> list[tuple[int, str]]:
        """The camera samples that were dropped: (index, reason)."""
        return [(i, s[len("dropped: "):]) for i, s in enumerate(self.status) if s.startswith("dropped: ")]

    def to_dict(self, t_camera_all: Array | None = None) -> dict[str, Any]:
        """JSON-ready account for ``result.json``'s ``streams`` key (milliseconds, seconds)."""
        dropped = self.dropped
        reasons: dict[str, int] = {}
        for _, r in dropped:
            key = r.split(":")[0]
            reasons[key] = reasons.get(key, 0) + 1
        return {
            "robot": {"name": self.robot_name, "rate_hz": self.robot_rate_hz,
                      "gaps_s": [list(g) for g in self.gaps]},
            "camera": {"name": self.camera_name, "rate_hz": self.camera_rate_hz, "n_samples": len(self.status)},
            "offset": {"value_ms": 1e3 * self.offset_s, "sigma_ms": 1e3 * self.offset_sigma_s,
                       "source": self.offset_source, "convention": "robot clock minus camera clock",
                       "coarse": None if self.coarse is None else self.coarse.to_dict(),
                       "fine": None if self.fine is None else self.fine.to_dict()},
            "n_keyframes": int(self.camera_index.size),
            "n_dropped": len(dropped),
            "dropped_by_reason": reasons,
            "dropped": [{"index": i, "t_camera_s": None if t_camera_all is None else float(t_camera_all[i]),
                         "reason": r} for i, r in dropped],
            "keyframes": [{"index": int(i), "t_camera_s": float(tc), "t_robot_s": float(tr), "blur_weight": float(w)}
                          for i, tc, tr, w in zip(self.camera_index, self.t_camera, self.t_robot, self.weights,
                                                  strict=True)],
        }


def _weights(interp: PoseInterpolator, t_robot: Array, C: Array, exposure_s: float, blur_ref_deg: float) -> Array:
    if exposure_s <= 0 or t_robot.size == 0:
        return np.ones(t_robot.size)
    w, v = interp.velocity(t_robot)
    return blur_weights(blur_angle(w, v, np.linalg.norm(C[:, :3, 3], axis=1), exposure_s), blur_ref_deg)


def pair_streams(
    robot: TimedPoses,
    camera: TimedPoses,
    setup: str,
    *,
    offset: str | float = "estimate",
    max_offset_s: float = MAX_OFFSET_S,
    interpolation: str = "cubic",
    max_gap_s: float | None = None,
    exposure_s: float = EXPOSURE_S,
    blur_ref_deg: float = BLUR_REF_DEG,
    n_keyframes: int | None = N_KEYFRAMES,
    camera_scale: str = "known",
    rng: int = 0,
) -> StreamPairing:
    """Pair a camera stream with a robot stream.

    Parameters
    ----------
    robot : TimedPoses
        ``T_base_ee`` on the robot's clock, metres, seconds.
    camera : TimedPoses
        ``T_cam_target`` on the camera's clock (a tracker's or PnP poses per image).
    setup : {"eye_in_hand", "eye_to_hand"}
    offset : "estimate" or float
        Estimate the clock offset (coarse, then maximum likelihood), or the known offset in seconds (robot clock
        minus camera clock).
    max_offset_s : float
        Search range of the estimate, seconds.
    interpolation : {"cubic", "linear"}
        Translation interpolation of the robot stream (rotation: SLERP).
    max_gap_s : float, optional
        Largest robot sample spacing interpolated across (default 5 median spacings).
    exposure_s, blur_ref_deg : float
        The camera's exposure (0: no blur weighting) and the blur angle that halves an image's weight
        (:mod:`handeyecal.streams.keyframes`).
    n_keyframes : int or None
        Keyframes kept (None: every pairable image).
    camera_scale : {"known", "unknown", "drift"}
        The camera stream's translations: metric, or up to an unknown (``"unknown"``) or slowly drifting
        (``"drift"``) scale (the module docstring: the offset then from the rotations alone).
    rng : int
        Seed of the start values' RANSAC.

    Returns
    -------
    StreamPairing

    Raises
    ------
    DataError
        Fewer than 3 images can be paired (the message gives the most common reasons).
    DegenerateDataError
        The robot does not rotate (no offset can be estimated), too few images overlap.
    """
    from ..problem import CAMERA_SCALE_MODES, calibrate_poses

    if camera_scale not in CAMERA_SCALE_MODES:
        raise DataError(f"camera_scale: expected one of {', '.join(CAMERA_SCALE_MODES)}, got {camera_scale!r}")
    scaled = camera_scale != "known"
    interp = PoseInterpolator(robot, interpolation, max_gap_s)
    t, C = camera.t, camera.T
    Cw = C  # the target poses the blur weights see (metric translations, approximately, for a scaled stream)
    coarse = fine = None
    if isinstance(offset, str):
        if offset != "estimate":
            raise DataError(f"offset: expected 'estimate' or a number of seconds, got {offset!r}")
        coarse = coarse_offset(interp, camera, max_offset_s)
        dt = coarse.offset_s
        margin = max(0.02, 0.5 * coarse.separation_s)  # the fine value stays this close to the coarse one
        ok = interp.ok(t + dt - margin) & interp.ok(t + dt + margin)
        idx = np.flatnonzero(ok)
        if idx.size < 4:
            raise DataError(_too_few(interp, t + dt, camera))
        E = interp.poses(t[idx] + dt)
        if scaled:
            Cw = _metric_guess(E, C, idx, setup, rng)
        w = _weights(interp, t[idx] + dt, Cw[idx], exposure_s, blur_ref_deg)
        k0, _ = select_keyframes(E, w, N_START)
        kw: dict[str, Any] = {"camera_scale": camera_scale} if scaled else {}
        if camera_scale == "drift":
            kw["view_times"] = t[idx[k0]]
        start = calibrate_poses(E[k0], C[idx[k0]], setup=setup, method="auto", rng=rng, **kw)
        fine = refine_offset(interp, t[idx], C[idx], setup, start.X, start.Y, dt, w, rotation_only=scaled)
        if abs(fine.offset_s - dt) > margin:  # moved further than the images' margin: again from there
            idx = np.flatnonzero(interp.ok(t + fine.offset_s - 0.02) & interp.ok(t + fine.offset_s + 0.02))
            w = _weights(interp, t[idx] + fine.offset_s, Cw[idx], exposure_s, blur_ref_deg)
            fine = refine_offset(interp, t[idx], C[idx], setup, fine.X, fine.Y, fine.offset_s, w,
                                 rotation_only=scaled)
        dt, sig, source = fine.offset_s, fine.sigma_s, "estimated"
    else:
        dt, sig, source = float(offset), 0.0, "given"
    tr = t + dt
    reasons = interp.check(tr)
    ok = np.array([not r for r in reasons])
    idx = np.flatnonzero(ok)
    if idx.size < 3:
        raise DataError(_too_few(interp, tr, camera))
    E = interp.poses(tr[idx])
    if scaled and Cw is C:
        Cw = _metric_guess(E, C, idx, setup, rng)
    w = _weights(interp, tr[idx], Cw[idx], exposure_s, blur_ref_deg)
    k, _ = select_keyframes(E, w, idx.size if n_keyframes is None else n_keyframes)
    status = [f"dropped: {r}" if r else "" for r in reasons]
    kept = set(idx[k].tolist())
    for j, i in enumerate(idx):
        status[i] = "keyframe" if i in kept else f"not selected (blur weight {w[j]:.2f})"
    sel = idx[k]
    return StreamPairing(E[k], C[sel], t[sel], tr[sel], sel, w[k], float(dt), float(sig), source, coarse, fine,
                         status, robot.name, camera.name, robot.rate_hz, camera.rate_hz, interp.gaps)


def _metric_guess(E: Array, C: Array, idx: Array, setup: str, rng: int) -> Array:
    """The target poses ``C`` with their translations divided by the closed-form camera scale
    (:func:`handeyecal.refine.camera_scale.closed_form_scale` on the pairs ``E``, ``C[idx]``, at most
    ``N_START`` of them evenly spread): for the blur weights' camera-target distance only."""
    from ..refine.camera_scale import closed_form_scale

    sel = np.unique(np.linspace(0, idx.size - 1, min(N_START, idx.size)).round().astype(np.intp))
    _, unit = closed_form_scale(E[sel], C[idx[sel]], setup, rng=rng)
    out = C.copy()
    out[:, :3, 3] /= unit
    return out


def _too_few(interp: PoseInterpolator, tr: Array, camera: TimedPoses) -> str:
    reasons = [r for r in interp.check(tr) if r]
    common: dict[str, int] = {}
    for r in reasons:
        common[r] = common.get(r, 0) + 1
    top = sorted(common.items(), key=lambda kv: -kv[1])[:3]
    return (f"{camera.name}: only {tr.size - len(reasons)} of {tr.size} images fall inside {interp.stream.name} "
            f"(need at least 3): " + "; ".join(f"{n} x {r}" for r, n in top))
