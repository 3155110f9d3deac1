"""The HTML report: ``report.html``, one self-contained page built from ``result.json`` alone.

- :func:`write_thumbnails` (called at calibration time, while the images exist): per-view JPEG thumbnails and
  full-size overlays with the detected corners, the corners predicted by the calibration and the magnified residual
  arrows drawn in, and ``thumbs/views.json``;
- :func:`build_report`: ``DIR/report.html`` from ``DIR/result.json``, ``DIR/thumbs/`` and the detection cache, with
  no detection and no solving (``handeyecal report DIR``);
- :func:`render_report`: the page as a string, from a ``result.json`` dictionary; its figures come from
  :mod:`handeyecal.report.figures` (SVG) and :mod:`handeyecal.report.scene` (the rotatable 3D view).

The report reads results only; it never imports the solvers or the pipeline.
"""

from __future__ import annotations

from .html import REPORT_NAME, build_report, collect_findings, render_report
from .thumbnails import (
    THUMBS_DIR,
    ViewCorners,
    detections_from_cache,
    predicted_T_cam_target,
    view_corners,
    write_thumbnails,
)

__all__ = [
    "REPORT_NAME",
    "THUMBS_DIR",
    "ViewCorners",
    "build_report",
    "collect_findings",
    "detections_from_cache",
    "predicted_T_cam_target",
    "render_report",
    "view_corners",
    "write_thumbnails",
]
