"""Target detection: images -> :class:`Detection` (target point ids + pixel coordinates) per view.

- :func:`detect_target` finds a :class:`~handeyecal.targets.TargetSpec` in one image array;
- :func:`detect_images` does it for many files on all cores, with a progress bar and an on-disk cache;
- :func:`resolve_flips` gives symmetric grid targets the same point order in every view.

Every image gets a Detection; a failed one has ``ok=False`` and a reason. OpenCV is imported only in this package
and in :mod:`handeyecal.vision`.
"""

from __future__ import annotations

from .batch import detect_file, detect_images, suggest_grid_size, tag_ids_seen
from .cache import DetectionCache, file_digest
from .detectors import (
    DETECTOR_VERSION,
    Detection,
    ambiguous_relabellings,
    canonical_order,
    detect_target,
    failed_detection,
    grid_symmetries,
)
from .flips import relabel, resolve_flips

__all__ = [
    "DETECTOR_VERSION",
    "Detection",
    "DetectionCache",
    "ambiguous_relabellings",
    "canonical_order",
    "detect_file",
    "detect_images",
    "detect_target",
    "failed_detection",
    "file_digest",
    "grid_symmetries",
    "relabel",
    "resolve_flips",
    "suggest_grid_size",
    "tag_ids_seen",
]
