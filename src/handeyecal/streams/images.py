"""An image stream made a target pose stream: the target detected in each image (:mod:`handeyecal.detect`) and
its pose estimated (:mod:`handeyecal.vision`), one image in memory at a time. Images where the target is not
found, or whose pose fails, are listed with the reason. Imported only for image streams (it needs OpenCV)."""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

import numpy as np

from ..errors import DataError
from .interpolate import TimedPoses

__all__ = ["detect_image_stream"]


def detect_image_stream(frames: Iterable[tuple[float, Any, str]], target: Any, camera: Any, name: str
                        ) -> tuple[TimedPoses, list[dict[str, Any]]]:
    """Target poses of an image stream.

    Parameters
    ----------
    frames : iterable of (t, image, source)
        Seconds on the camera's clock, a grey or BGR image, where it came from (:func:`~handeyecal.streams.reader.
        iter_image_stream`).
    target : TargetSpec
    camera : CameraModel
        The intrinsics (the config's ``camera``, or the bag's ``camera_info``).
    name : str
        The stream's name for messages.

    Returns
    -------
    poses : TimedPoses
        ``T_cam_target`` of the images with a pose, metres; sources as given.
    failed : list of dict
        ``{"index", "t_camera_s", "source", "reason"}`` per image without one (index in the image stream).

    Raises
    ------
    DataError
        The target was found in fewer than 3 images (the most common reasons given).
    """
    from ..detect.detectors import detect_target
    from ..vision import estimate_target_poses

    dets, times, srcs = [], [], []
    for t, img, src in frames:
        dets.append(detect_target(img, target, name=src, camera=camera))
        times.append(t)
        srcs.append(src)
    poses = estimate_target_poses(dets, target, camera)
    ok = [i for i, p in enumerate(poses) if p.ok]
    failed = [{"index": i, "t_camera_s": float(times[i]), "source": srcs[i],
               "reason": "target not found or pose failed: " + (poses[i].reason or dets[i].reason or "unknown")}
              for i in range(len(poses)) if not poses[i].ok]
    if len(ok) < 3:
        common: dict[str, int] = {}
        for f in failed:
            common[f["reason"]] = common.get(f["reason"], 0) + 1
        top = "; ".join(f"{n} x {r}" for r, n in sorted(common.items(), key=lambda kv: -kv[1])[:3])
        raise DataError(f"{name}: the target was found in {len(ok)} of {len(poses)} images (need at least 3): {top}")
    T = np.stack([poses[i].T_cam_target for i in ok])
    return TimedPoses(np.asarray(times)[ok], T, name, tuple(srcs[i] for i in ok)), failed
