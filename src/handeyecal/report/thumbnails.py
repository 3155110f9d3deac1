"""Per-view corner overlays: detected corners against the corners predicted by the calibration.

For every view the target's points (``TargetSpec.object_points()``, target frame, metres) are projected through the
camera model (``result["intrinsics"]``) with two poses of the target in the camera frame
(``docs/conventions.md``):

- the view's own PnP pose ``T_cam_target`` (``result["views"][i]["T_cam_target"]``): how well the camera model and
  the detector agree in that image (sub-pixel for a good view);
- the pose predicted through the robot and the calibrated transforms, which is what the calibration claims:

  - eye-in-hand: ``T_cam_target_pred = inv(T_base_ee_i @ T_ee_cam) @ T_base_target``;
  - eye-to-hand: ``T_cam_target_pred = inv(T_base_cam) @ T_base_ee_i @ T_ee_target``.

The gap between the detected corners and the predicted ones is the calibration's error seen in the image, in
pixels; a view whose robot pose is wrong shows it at once.

:func:`write_thumbnails` runs at calibration time (the images may be gone when the report is rebuilt): it writes
small JPEG thumbnails and full-size overlays with the corners drawn in (detected: green circles; PnP pose: blue
plus signs; predicted through the robot: red crosses; the residual from each detected corner to its prediction
through the robot: an orange arrow, magnified by one factor for the whole run, as mrcal draws residuals, see
:func:`residual_magnification`) and ``thumbs/views.json`` with the detections in the final point order (after
:func:`handeyecal.detect.resolve_flips`) and the magnification, from which :func:`handeyecal.report.build_report`
recomputes the per-view figures without the images.

OpenCV is used here only to read, resize and draw on images; the geometry is :class:`handeyecal.camera.CameraModel`.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..camera import CameraModel
from ..errors import InvalidInputError
from ..se3 import invert, transform_points
from ..targets import TargetSpec

Array = NDArray[np.float64]

__all__ = [
    "THUMBS_DIR",
    "THUMBS_INDEX",
    "ViewCorners",
    "camera_from_result",
    "detections_from_cache",
    "predicted_T_cam_target",
    "read_thumbnail_index",
    "residual_magnification",
    "target_from_result",
    "view_corners",
    "write_thumbnails",
]

#: Folder (inside the output folder) of the thumbnails and their index.
THUMBS_DIR = "thumbs"
#: Index file of the thumbnails, with the detections in their final point order.
THUMBS_INDEX = "views.json"
_INDEX_FORMAT = "handeyecal-thumbnails/1"

# BGR colours of the overlay (the report's legend names the same colours)
_GREEN = (40, 200, 40)
_BLUE = (230, 120, 20)
_RED = (30, 30, 230)
_ARROW = (0, 140, 255)  # orange
#: Magnifications :func:`residual_magnification` chooses from (a 1-2-5 series).
MAGNIFICATIONS = (1, 2, 5, 10, 20, 50, 100, 200, 500, 1000)


# ----------------------------------------------------------------------------------------------------------------
# geometry from result.json
# ----------------------------------------------------------------------------------------------------------------
def camera_from_result(result: Mapping[str, Any]) -> CameraModel | None:
    """The camera model of ``result["intrinsics"]``, or None when the run had no images (``target_poses``)."""
    intr = result.get("intrinsics")
    if not intr:
        return None
    return CameraModel.from_dict(intr)


def target_from_result(result: Mapping[str, Any]) -> TargetSpec | None:
    """The target of ``result["target"]``, or None when the run had no images."""
    spec = result.get("target")
    if not spec:
        return None
    return TargetSpec(**spec)


def target_scale_from_result(result: Mapping[str, Any]) -> float:
    """The target's length scale the refinement used (true size / configured; 1 unless it was estimated)."""
    return float(((result.get("refinement") or {}).get("target") or {}).get("scale", 1.0))


def _matrix(d: Mapping[str, Any], key: str, where: str) -> Array:
    try:
        T = np.asarray(d[key], dtype=np.float64)
    except (KeyError, TypeError, ValueError) as exc:
        raise InvalidInputError(f"result.json {where}: expected a 4x4 matrix under {key!r}") from exc
    if T.shape != (4, 4) or not np.isfinite(T).all():
        raise InvalidInputError(f"result.json {where}.{key}: expected a finite 4x4 matrix, got shape {T.shape}")
    return T


def predicted_T_cam_target(result: Mapping[str, Any]) -> dict[int, Array]:
    """Target pose in the camera frame predicted through the robot and the calibration, for every view.

    Parameters
    ----------
    result : mapping
        ``result.json`` content: ``setup``, ``hand_eye.matrix`` (``T_ee_cam`` or ``T_base_cam``), ``other.matrix``
        (``T_base_target`` or ``T_ee_target``) and ``views[i].T_base_ee`` (metres), or ``views[i].T_base_ee_model``
        when the calibration corrected the recorded poses (estimated joint offsets).

    Returns
    -------
    dict of int to ndarray, shape (4, 4)
        ``T_cam_target_pred`` per view index (used or not: the flange pose is known for every view):
        eye-in-hand ``inv(T_base_ee_i @ T_ee_cam) @ T_base_target``, eye-to-hand
        ``inv(T_base_cam) @ T_base_ee_i @ T_ee_target``.
    """
    setup = result.get("setup")
    X = _matrix(result.get("hand_eye") or {}, "matrix", "hand_eye")
    Y = _matrix(result.get("other") or {}, "matrix", "other")
    out: dict[int, Array] = {}
    for v in result.get("views", []):
        key = "T_base_ee_model" if v.get("T_base_ee_model") is not None else "T_base_ee"
        T_base_ee = _matrix(v, key, f"views[{v.get('index')}]")
        if setup == "eye_in_hand":
            out[int(v["index"])] = invert(T_base_ee @ X) @ Y
        elif setup == "eye_to_hand":
            out[int(v["index"])] = invert(X) @ T_base_ee @ Y
        else:
            raise InvalidInputError(f"result.json setup: expected 'eye_in_hand' or 'eye_to_hand', got {setup!r}")
    return out


@dataclass(frozen=True)
class ViewCorners:
    """Detected and reprojected target points of one view.

    Attributes
    ----------
    index : int
        View index (``result["views"][i]["index"]``).
    point_ids : ndarray of int64, shape (M,)
        Detected points (indices into ``TargetSpec.object_points()``).
    uv_detected : ndarray, shape (M, 2)
        Detected pixels.
    uv_pnp : ndarray, shape (M, 2) or None
        The same points projected with the view's PnP pose ``T_cam_target`` (None when the view has none).
    uv_pred : ndarray, shape (K, 2)
        Every target point projected with the pose predicted through the robot and the calibration (NaN behind
        the camera); K = number of target points.
    image_size : tuple of int
        ``(width, height)`` in pixels.
    """

    index: int
    point_ids: NDArray[np.int64]
    uv_detected: Array
    uv_pnp: Array | None
    uv_pred: Array
    image_size: tuple[int, int]

    @property
    def n_points(self) -> int:
        """Number of detected points M."""
        return int(self.point_ids.shape[0])

    @property
    def error_pnp_px(self) -> Array | None:
        """Distance (M,) between detected pixels and those of the PnP pose, pixels."""
        if self.uv_pnp is None:
            return None
        return np.linalg.norm(self.uv_detected - self.uv_pnp, axis=1)

    @property
    def error_pred_px(self) -> Array:
        """Distance (M,) between detected pixels and those predicted through the robot, pixels (NaN: behind)."""
        return np.linalg.norm(self.uv_detected - self.uv_pred[self.point_ids], axis=1)

    @property
    def rms_pnp_px(self) -> float | None:
        """RMS reprojection error of the view's PnP pose, pixels (None without a pose or points)."""
        e = self.error_pnp_px
        return None if e is None or e.size == 0 else float(np.sqrt(np.mean(e**2)))

    @property
    def rms_pred_px(self) -> float | None:
        """RMS distance of the detected corners from those predicted through the robot, pixels.

        None without detected points; infinite when a detected point is predicted behind the camera.
        """
        e = self.error_pred_px
        if e.size == 0:
            return None
        return float(np.sqrt(np.mean(e**2))) if np.isfinite(e).all() else float("inf")

    @property
    def max_pred_px(self) -> float | None:
        """Largest distance of a detected corner from its predicted position, pixels."""
        e = self.error_pred_px
        if e.size == 0:
            return None
        return float(np.max(e)) if np.isfinite(e).all() else float("inf")


def _detection_fields(det: Any) -> tuple[NDArray[np.int64], Array, tuple[int, int], bool]:
    """(point_ids, uv, image_size, ok) of a Detection or of its ``to_dict()`` form."""
    if isinstance(det, Mapping):
        ids, uv = det.get("point_ids", []), det.get("uv", [])
        size, ok = det.get("image_size", (0, 0)), det.get("ok", True)
    else:
        ids, uv, size, ok = det.point_ids, det.uv, det.image_size, det.ok
    ids = np.asarray(ids, dtype=np.int64).reshape(-1)
    uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
    if ids.shape[0] != uv.shape[0]:
        raise InvalidInputError(f"detection: {ids.shape[0]} point ids but {uv.shape[0]} pixel coordinates")
    return ids, uv, (int(size[0]), int(size[1])), bool(ok)


def view_corners(
    result: Mapping[str, Any], detections: Mapping[int, Any] | Sequence[Any]
) -> dict[int, ViewCorners]:
    """Detected corners and their reprojections through the PnP pose and through the robot, per view.

    Parameters
    ----------
    result : mapping
        ``result.json`` content (needs ``intrinsics``, ``target``, ``hand_eye``, ``other``, ``views``).
    detections : mapping of int to Detection, or sequence of Detection
        Detections in their final point order (after flip resolution), by view index or one per view in view
        order; ``handeyecal.detect.Detection`` objects or their ``to_dict()`` form. Views without one are left out.

    Returns
    -------
    dict of int to ViewCorners
        Empty when the run had no images (no intrinsics or target in ``result``).

    Raises
    ------
    InvalidInputError
        A detection names a point the target does not have, or the result's matrices are malformed.
    """
    camera, target = camera_from_result(result), target_from_result(result)
    if camera is None or target is None:
        return {}
    if not isinstance(detections, Mapping):
        views = result.get("views", [])
        if len(detections) != len(views):
            raise InvalidInputError(f"detections: expected one per view ({len(views)}), got {len(detections)}")
        detections = {int(v["index"]): d for v, d in zip(views, detections, strict=True)}
    obj = target.object_points()
    target_scale = target_scale_from_result(result)
    T_pred = predicted_T_cam_target(result)
    out: dict[int, ViewCorners] = {}
    for v in result.get("views", []):
        i = int(v["index"])
        det = detections.get(i)
        if det is None:
            continue
        ids, uv, size, ok = _detection_fields(det)
        if not ok:
            ids, uv = ids[:0], uv[:0]
        if ids.size and (ids.min() < 0 or ids.max() >= len(obj)):
            raise InvalidInputError(
                f"view {i}: detection names point {int(ids.max())}, but the {target.type} target has {len(obj)} points"
            )
        if not any(size):
            size = (int(camera.width), int(camera.height))
        uv_pnp = None
        if v.get("T_cam_target") is not None:
            uv_pnp = camera.project(transform_points(_matrix(v, "T_cam_target", f"views[{i}]"), obj[ids]))
        # the PnP pose is the nominal-size target's (pixels do not depend on the size); the prediction is in
        # metres through the robot, so its target has the size the refinement measured
        uv_pred = camera.project(transform_points(T_pred[i], target_scale * obj))
        out[i] = ViewCorners(i, ids, uv, uv_pnp, uv_pred, size)
    return out


# ----------------------------------------------------------------------------------------------------------------
# thumbnails
# ----------------------------------------------------------------------------------------------------------------
def _read_image(path: str | os.PathLike[str]) -> NDArray[np.uint8]:
    """A BGR 8-bit image (np.fromfile + imdecode, so that any file name works)."""
    import cv2

    data = np.fromfile(os.fspath(path), dtype=np.uint8)
    img = cv2.imdecode(data, cv2.IMREAD_UNCHANGED)
    if img is None:
        raise ValueError("not an image OpenCV can decode")
    if img.dtype == np.uint16:
        img = (img >> 8).astype(np.uint8)
    elif img.dtype != np.uint8:
        img = cv2.normalize(img, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
    if img.ndim == 2:
        img = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
    elif img.shape[2] == 4:
        img = cv2.cvtColor(img, cv2.COLOR_BGRA2BGR)
    return img


def residual_magnification(corners: Mapping[int, ViewCorners], used: Sequence[int], width: int) -> int:
    """One magnification of the residual vectors for every view of a run: a 1-2-5 number (:data:`MAGNIFICATIONS`).

    The largest one at which the used views' 90th-percentile residual (detected to predicted through the robot)
    is drawn no longer than 4 % of the image width, so that a typical vector is visible and an outlier's stands
    out; 1 when there is nothing to measure.

    Parameters
    ----------
    corners : mapping of int to ViewCorners
        From :func:`view_corners`.
    used : sequence of int
        The used views' indices.
    width : int
        Image width, pixels.
    """
    keep = set(used)
    lengths = [c.error_pred_px for i, c in corners.items() if i in keep and c.n_points]
    e = np.concatenate(lengths) if lengths else np.zeros(0)
    e = e[np.isfinite(e)]
    if not e.size or float(np.quantile(e, 0.9)) <= 0:
        return 1
    limit = 0.04 * width / float(np.quantile(e, 0.9))
    return max([m for m in MAGNIFICATIONS if m <= limit] or [1])


def _draw(img: NDArray[np.uint8], corners: ViewCorners | None, scale: float, magnification: float = 1.0) -> None:
    """Draw the corners into ``img`` (an image scaled by ``scale`` from the original), in place.

    Detected corners green circles, PnP pose blue plus signs, predicted through the robot red crosses, and the
    residual from each detected corner to its prediction an orange arrow magnified ``magnification`` times.
    """
    import cv2

    if corners is None:
        return
    shift = 4  # sub-pixel drawing: coordinates in 1/16 px
    f = float(1 << shift)
    h, w = img.shape[:2]
    r = max(2.0, 0.012 * w)
    thick = max(1, round(w / 900))

    # The coordinates are converted to fixed point for all points at once and the crosses and plus signs drawn
    # with one cv2.polylines call per colour: the same segments (cv2.polylines draws each 2-point open polyline
    # as cv2.line does), without a Python call per line.
    def fix(p: Array) -> NDArray[np.int32]:
        return np.round(p * f).astype(np.int32)

    def inside(p: Array) -> NDArray[np.bool_]:
        with np.errstate(invalid="ignore"):
            return np.isfinite(p).all(axis=1) & (-w < p[:, 0]) & (p[:, 0] < 2 * w) & (-h < p[:, 1]) & (p[:, 1] < 2 * h)

    def segments(a: Array, b: Array) -> list[NDArray[np.int32]]:
        return list(np.stack([fix(a), fix(b)], axis=1))

    # drawn-image pixel centres: u_img + 0.5 = scale * (u + 0.5)
    def to_img(uv: Array) -> Array:
        return scale * (np.asarray(uv, dtype=np.float64).reshape(-1, 2) + 0.5) - 0.5

    # detected first, predicted last: the red crosses (what the calibration claims) stay on top
    radius = int(round(r * f))
    for x, y in fix(to_img(corners.uv_detected)).tolist():
        cv2.circle(img, (x, y), radius, _GREEN, thick, cv2.LINE_AA, shift)
    if corners.uv_pnp is not None:
        p = to_img(corners.uv_pnp)
        p = p[inside(p)]
        a = r * 0.45
        lines: list[NDArray[np.int32]] = []
        for d in ([a, 0.0], [0.0, a]):  # per point: its horizontal, then its vertical stroke
            lines.extend(segments(p - d, p + d))
        order = np.arange(2 * len(p)).reshape(2, -1).T.ravel()
        if lines:
            cv2.polylines(img, [lines[k] for k in order], False, _BLUE, thick, cv2.LINE_AA, shift)
    p = to_img(corners.uv_pred)
    p = p[inside(p)]
    a = r * 0.8
    lines = segments(p - a, p + a) + segments(p + [a, -a], p + [-a, a])
    order = np.arange(2 * len(p)).reshape(2, -1).T.ravel()
    if lines:
        cv2.polylines(img, [lines[k] for k in order], False, _RED, thick, cv2.LINE_AA, shift)
    det = to_img(corners.uv_detected)
    tips = det + magnification * scale * (corners.uv_pred[corners.point_ids] - corners.uv_detected)
    keep = inside(tips)
    with np.errstate(invalid="ignore"):
        keep &= np.hypot(*(tips - det).T) >= 0.5
    for (x0, y0), (x1, y1) in zip(fix(det[keep]).tolist(), fix(tips[keep]).tolist(), strict=True):
        cv2.arrowedLine(img, (x0, y0), (x1, y1), _ARROW, thick, cv2.LINE_AA, shift, tipLength=0.25)


def _replace_file(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file in the same folder and :func:`os.replace`: readers see the
    old file or the new one, never a part of it (as :func:`handeyecal.io.atomic.atomic_write_bytes`), but without its
    two fsyncs per file, which took 0.2 s wall of the 32 thumbnail files of a 16-view run and 14 s at 1,000 views.
    A thumbnail is redrawn by the next run; ``thumbs/views.json``, which names them, is written with the fsyncs."""
    import tempfile

    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
        os.chmod(tmp, 0o666 & ~_umask())  # as open() would create it
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _umask() -> int:
    mask = os.umask(0)  # os.umask can only be read by setting it; restored at once
    os.umask(mask)
    return mask



def write_thumbnails(
    result: Mapping[str, Any],
    detections: Sequence[Any],
    image_paths: Sequence[str | os.PathLike[str]],
    out_dir: str | os.PathLike[str],
    *,
    width: int = 400,
    quality: int = 90,
) -> dict[int, str]:
    """Write a small JPEG per view and a full-size overlay with its corners drawn in, and ``thumbs/views.json``.

    Call at calibration time (the images may be gone when the report is rebuilt).

    Parameters
    ----------
    result : mapping
        ``result.json`` content (:func:`handeyecal.pipeline.result_dict`).
    detections : sequence of Detection
        One per view, in view order, in their final point order (``CalibrationRun.detections``, after flip
        resolution); a failed detection gives a thumbnail without detected corners.
    image_paths : sequence of path-like
        One image file per view, in view order (``config.image_paths``).
    out_dir : path-like
        The output folder; files go to ``out_dir/thumbs/`` (created), each written atomically (the images
        without fsync: :func:`_replace_file`).
    width : int
        Thumbnail width in pixels (the height keeps the aspect ratio); images narrower than this are not enlarged.
    quality : int
        JPEG quality (0-100).

    Returns
    -------
    dict of int to str
        View index -> thumbnail path relative to ``out_dir`` (``"thumbs/view_000.jpg"``), for the views whose image
        could be read; the full-size overlay is beside it (``"thumbs/view_000_full.jpg"``, ``overlay`` in the
        index). Empty (and nothing written) when the run had no images (``target_poses`` configs).

    Raises
    ------
    InvalidInputError
        ``detections`` or ``image_paths`` are not one per view.

    Notes
    -----
    Colours: detected corners green circles; the same points projected with the view's PnP pose blue plus signs;
    every target point projected with the pose predicted through the robot and the calibration red crosses; from
    each detected corner an orange arrow to its prediction through the robot, magnified by
    :func:`residual_magnification` (one factor for the run, in the index as ``residual_magnification``).
    """
    import cv2

    from ..io.atomic import atomic_write_text

    views = list(result.get("views", []))
    if camera_from_result(result) is None or target_from_result(result) is None or not views:
        return {}
    if len(detections) != len(views) or len(image_paths) != len(views):
        raise InvalidInputError(
            f"write_thumbnails: expected one detection and one image path per view ({len(views)}), got "
            f"{len(detections)} detections and {len(image_paths)} image paths"
        )
    if not (isinstance(width, int) and 16 <= width <= 4096):
        raise InvalidInputError(f"width: expected an integer number of pixels in [16, 4096], got {width!r}")
    corners = view_corners(result, list(detections))
    camera = camera_from_result(result)
    image_width = int(camera.width) if camera is not None and camera.width else 640
    magnification = residual_magnification(corners, [int(v["index"]) for v in views if v.get("used")], image_width)
    folder = Path(out_dir) / THUMBS_DIR
    folder.mkdir(parents=True, exist_ok=True)
    written: dict[int, str] = {}
    entries = []
    for v, det, path in zip(views, detections, image_paths, strict=True):
        i = int(v["index"])
        ids, uv, size, ok = _detection_fields(det)
        entry: dict[str, Any] = {
            "index": i,
            "image": str(v.get("image", "")),
            "ok": ok,
            "point_ids": ids.tolist(),
            "uv": np.round(uv, 4).tolist(),
            "image_size": list(size),
            "thumbnail": None,
            "overlay": None,
            "residual_magnification": magnification,
        }
        try:
            img = _read_image(path)
        except (OSError, ValueError) as exc:
            entry["thumbnail_error"] = f"{path}: {getattr(exc, 'strerror', None) or exc}"
            entries.append(entry)
            continue
        h, w = img.shape[:2]
        scale = min(1.0, width / w)
        tw, th = max(1, round(w * scale)), max(1, round(h * scale))
        scale = tw / w
        thumb = cv2.resize(img, (tw, th), interpolation=cv2.INTER_AREA) if scale < 1.0 else img.copy()
        _draw(thumb, corners.get(i), scale, magnification)
        _draw(img, corners.get(i), 1.0, magnification)
        params = [cv2.IMWRITE_JPEG_QUALITY, int(quality)]
        if hasattr(cv2, "IMWRITE_JPEG_SAMPLING_FACTOR"):  # full-resolution colour, or thin red lines smear
            params += [cv2.IMWRITE_JPEG_SAMPLING_FACTOR, cv2.IMWRITE_JPEG_SAMPLING_FACTOR_444]
        name, full = f"view_{i:03d}.jpg", f"view_{i:03d}_full.jpg"
        for file_name, pixels in ((name, thumb), (full, img)):
            ok_enc, buf = cv2.imencode(".jpg", pixels, params)
            if not ok_enc:  # pragma: no cover - OpenCV always encodes an 8-bit BGR image
                raise RuntimeError(f"view {i}: JPEG encoding failed")
            _replace_file(folder / file_name, buf.tobytes())
        entry.update(thumbnail=name, thumbnail_size=[tw, th], image_size=[w, h], overlay=full)
        written[i] = f"{THUMBS_DIR}/{name}"
        entries.append(entry)
    index = {
        "format": _INDEX_FORMAT,
        "note": "detections in their final point order (after flip resolution); pixels, top-left pixel centre (0, 0)",
        "legend": {
            "green circles": "detected corners",
            "blue plus": "projected with the view's PnP pose T_cam_target",
            "red crosses": "projected with the pose predicted through the robot and the calibration",
            "orange arrows": f"detected corner to its prediction through the robot, magnified {magnification}x",
        },
        "residual_magnification": magnification,
        "views": entries,
    }
    atomic_write_text(folder / THUMBS_INDEX, json.dumps(index) + "\n")
    return written


def read_thumbnail_index(out_dir: str | os.PathLike[str]) -> dict[int, dict[str, Any]] | None:
    """``thumbs/views.json`` by view index, or None when absent or unreadable."""
    path = Path(out_dir) / THUMBS_DIR / THUMBS_INDEX
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
        if doc.get("format") != _INDEX_FORMAT:
            return None
        return {int(e["index"]): e for e in doc["views"]}
    except (OSError, ValueError, KeyError, TypeError):
        return None


def detections_from_cache(out_dir: str | os.PathLike[str], result: Mapping[str, Any]) -> dict[int, dict[str, Any]]:
    """Detections of the views from the detection cache ``out_dir/cache`` (when ``thumbs/views.json`` is missing).

    The cache holds the detector's output before flip resolution, keyed by image content; entries are matched to
    views by image path (resolved against the config's folder, as ``result.json`` shows it relative to it), then by
    a unique file name. For a symmetric board the point order the calibration used is recovered by choosing,
    among the target's ambiguous relabellings (:func:`handeyecal.detect.ambiguous_relabellings`), the one whose
    points the view's PnP pose reprojects best; views without a PnP pose keep the detector's order only when the
    target has no such ambiguity.

    Returns
    -------
    dict of int to dict
        View index -> ``{"point_ids", "uv", "image_size", "ok"}``; views not found are left out.
    """
    from ..detect import Detection, ambiguous_relabellings, relabel

    camera, target = camera_from_result(result), target_from_result(result)
    cache = Path(out_dir) / "cache"
    if camera is None or target is None or not cache.is_dir():
        return {}
    spec = target.to_dict()
    by_path: dict[str, Detection] = {}
    by_name: dict[str, list[Detection]] = {}
    for f in sorted(cache.glob("*.json")):
        try:
            payload = json.loads(f.read_text(encoding="utf-8"))
            if payload.get("target") != spec:
                continue
            det = Detection.from_dict(payload["detection"])
        except (OSError, ValueError, KeyError, TypeError):
            continue
        by_path[os.path.normpath(det.image)] = det
        by_name.setdefault(Path(det.image).name, []).append(det)
    config = (result.get("provenance") or {}).get("config")
    base = Path(config).parent if config else Path.cwd()
    perms = ambiguous_relabellings(target)
    obj = target.object_points()
    out: dict[int, dict[str, Any]] = {}
    for v in result.get("views", []):
        image = str(v.get("image", ""))
        p = Path(image)
        det = by_path.get(os.path.normpath(p if p.is_absolute() else base / p)) or by_path.get(os.path.normpath(p))
        if det is None and len(by_name.get(p.name, [])) == 1:
            det = by_name[p.name][0]
        if det is None:
            continue
        if det.ok and len(perms) > 1:
            if v.get("T_cam_target") is None:
                continue  # the order the calibration would have used cannot be told
            T = _matrix(v, "T_cam_target", f"views[{v.get('index')}]")
            best = min(
                (relabel(det, perm) for perm in perms),
                key=lambda d: float(np.nanmean(np.sum((camera.project(transform_points(T, obj[d.point_ids]))
                                                       - d.uv) ** 2, axis=1))),
            )
            det = best
        out[int(v["index"])] = {
            "point_ids": det.point_ids.tolist(),
            "uv": det.uv.tolist(),
            "image_size": list(det.image_size),
            "ok": det.ok,
        }
    return out
