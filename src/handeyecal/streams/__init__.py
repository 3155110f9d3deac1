"""Continuous capture: robot and camera streams on unsynchronised clocks, paired into pose pairs.

- :mod:`~handeyecal.streams.interpolate`: :class:`TimedPoses` and :class:`PoseInterpolator` (SLERP rotation,
  cubic or linear translation, gaps refused and named);
- :mod:`~handeyecal.streams.offset`: the clock offset, coarse (cross-correlation of angular speeds) and fine
  (maximum likelihood with X and Y);
- :mod:`~handeyecal.streams.keyframes`: smooth motion-blur weights and informative keyframes;
- :mod:`~handeyecal.streams.pairing`: :func:`pair_streams`, whose pose pairs and per-pair timestamps feed
  :func:`handeyecal.calibrate_poses`;
- :mod:`~handeyecal.streams.uncertainty`: :func:`offset_uncertainty`, X's and Y's covariance marginal over the
  estimated offset;
- :mod:`~handeyecal.streams.reader`: CSV, TUM and ROS 1 / ROS 2 bags (``rosbags``, imported only to read a bag;
  TF chains composed between two frames), image folders with their times.

Conventions: ``docs/conventions.md``; the offset ``dt`` is robot clock minus camera clock.
"""

from __future__ import annotations

from .interpolate import PoseInterpolator, TimedPoses, angular_speed
from .keyframes import blur_angle, blur_weights, select_keyframes
from .offset import CoarseOffset, FineOffset, coarse_offset, refine_offset
from .pairing import StreamPairing, pair_streams
from .uncertainty import offset_uncertainty

__all__ = [
    "CoarseOffset",
    "FineOffset",
    "PoseInterpolator",
    "StreamPairing",
    "TimedPoses",
    "angular_speed",
    "blur_angle",
    "blur_weights",
    "coarse_offset",
    "offset_uncertainty",
    "pair_streams",
    "refine_offset",
    "select_keyframes",
]
