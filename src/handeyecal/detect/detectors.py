"""Target detection in one image: chessboard, ChArUco, AprilTag grid, single AprilTag/ArUco tag, circle grids.

Every detector returns a :class:`Detection` whose ``point_ids`` index :meth:`TargetSpec.object_points` (the layouts
are in :mod:`handeyecal.targets`) and whose ``uv`` are pixels with the centre of the top-left pixel at (0, 0)
(``docs/conventions.md``). A failure is a Detection too, with ``ok=False`` and a reason a person can act on.

What is written here by hand, and why (OpenCV does the detection itself):

- **Point order.** OpenCV's two chessboard detectors number the corners of the same board from opposite ends
  (``findChessboardCornersSB`` puts a white square diagonally outside corner 0, ``findChessboardCorners`` a black
  one), and ``findCirclesGrid`` can return a symmetric grid mirrored. :func:`canonical_order` fixes this: of the
  relabellings that map the grid onto itself (its rotations and reflections), it keeps those that see the board from
  the front (point order turning the same way in the image as on the board) and, for a chessboard, those with a
  black square diagonally outside corner 0 (the classic detector's and OpenCV's printed pattern's convention; read
  from the image by comparing the grey level of the two square colours). A chessboard with one odd and one even
  inner-corner count is then unambiguous; even x even and odd x odd boards, symmetric circle grids and square grids
  keep a rotation ambiguity that :func:`handeyecal.detect.resolve_flips` settles across views.
- **Tag corners.** Every ``cv2.aruco`` corner refinement is biased on tag (outer, L-shaped) corners: measured on
  rendered tags, no refinement and ``CONTOUR`` put corners 0.5 px inside along both axes, ``APRILTAG`` shifts them by
  (+0.5, +0.5) px, ``SUBPIX`` 0.12-0.19 px inside. :func:`refine_quad_edges` instead locates each of the four
  edges to sub-pixel accuracy (grey-level gradient centroid across the edge, many samples), fits a line to each and
  intersects them: on the same renders the corner RMS drops from 0.20-0.22 px (``SUBPIX``) to 0.010-0.012 px
  (``tests/test_detect.py::test_tag_edge_refinement_accuracy`` prints both). An edge is straight in the
  undistorted image only: given the intrinsics (the pipeline passes them when the config has them), each edge is
  sampled along its curved image and fitted in undistorted coordinates. On a large single tag rendered through a
  k1 = -0.12 lens this took the corner RMS from 0.40 px (straight lines in pixels) to 0.007 px, through a fisheye
  from 4.6 px to 0.006 px (``tests/test_render.py::test_tag_edges_are_fitted_straight_in_the_undistorted_image``).
- **Sub-pixel chessboard corners.** ``findChessboardCornersSB`` alone gave 0.13 px RMS on rendered boards;
  ``cv2.cornerSubPix`` afterwards 0.035 px, so every chessboard corner set is refined with it, with a window scaled
  to the corner spacing. ChArUco corners are left as ``CharucoDetector`` refines them (0.032 px; a further
  ``cornerSubPix`` only made them worse, its window reaching into the markers).
- **Half-resolution chessboard search.** ``findChessboardCornersSB`` runs on the image reduced by 2 first (images
  of 640 px or more), and ``cornerSubPix`` refines the corners on the full image, with the window taken from the
  refined corners' spacing: 1.6-3x less detection time on the real chessboard datasets and on rendered 1280 x 960
  boards, the same views found, corners within 1e-4 px of the full-resolution search where the window is the same
  (up to 0.13 px where the rounded window differs by one pixel), the same error against the true corners on renders
  (``benchmarks/detection_scale.py``). The full-resolution searches follow when the reduced one finds nothing or
  its refinement slides (:func:`_detect_chessboard`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from ..camera import CameraModel
from ..errors import InvalidInputError
from ..targets import TAG_TYPES, TargetSpec

__all__ = [
    "DETECTOR_VERSION",
    "Detection",
    "ambiguous_relabellings",
    "aruco_dictionary",
    "canonical_order",
    "detect_target",
    "failed_detection",
    "grid_symmetries",
    "refine_quad_edges",
    "refine_quads_edges",
    "to_gray",
]

#: Bumped whenever a change can alter detected points; part of the cache key (:mod:`handeyecal.detect.cache`).
#: "4": chessboards are searched at half resolution first (:func:`_search_image`).
DETECTOR_VERSION = "4"

Array = NDArray[np.float64]

_SUBPIX_CRITERIA = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 60, 1e-4)
#: Smallest dark-to-light step across a tag's side (grey levels, median over its profiles) that counts as an edge.
_MIN_EDGE_STEP = 8.0
#: Images larger than this (longest side, px) are searched at a reduced scale, then refined at full resolution.
_MAX_SEARCH_SIDE = 2000
#: Chessboards in images at least this large (longest side, px) are searched at half resolution or less first.
_REDUCED_SEARCH_MIN_SIDE = 640
#: A reduced search is kept only when no refined corner moved farther than this fraction of the corner spacing
#: from where the reduced image put it (else the refinement may have slid to a neighbouring corner).
_MAX_REFINE_SHIFT = 0.25


# ----------------------------------------------------------------------------------------------------------------
# data model
# ----------------------------------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)  # eq=False: array fields; compare the fields explicitly
class Detection:
    """Target points found in one image.

    Parameters
    ----------
    image : str
        Where the image came from (its path, or a name given by the caller).
    ok : bool
        True when the target was found with at least ``target.min_points`` points.
    reason : str
        Empty when ``ok``; otherwise why not, in words a person can act on.
    point_ids : ndarray of int64, shape (M,)
        Indices into ``TargetSpec.object_points()``, strictly increasing.
    uv : ndarray of float64, shape (M, 2)
        Pixel coordinates of those points, centre of the top-left pixel at (0, 0).
    image_size : tuple of int
        ``(width, height)`` in pixels; ``(0, 0)`` when the image could not be read.
    detector : str
        Which OpenCV routine found the points (for reports).
    """

    image: str
    ok: bool
    reason: str = ""
    point_ids: NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    uv: Array = field(default_factory=lambda: np.zeros((0, 2)))
    image_size: tuple[int, int] = (0, 0)
    detector: str = ""

    def __post_init__(self) -> None:
        ids = np.array(self.point_ids, dtype=np.int64).reshape(-1)
        uv = np.array(self.uv, dtype=np.float64).reshape(-1, 2)
        if ids.shape[0] != uv.shape[0]:
            raise InvalidInputError(
                f"Detection {self.image}: {ids.shape[0]} point ids but {uv.shape[0]} pixel coordinates"
            )
        ids.setflags(write=False)
        uv.setflags(write=False)
        object.__setattr__(self, "point_ids", ids)
        object.__setattr__(self, "uv", uv)
        object.__setattr__(self, "image_size", (int(self.image_size[0]), int(self.image_size[1])))

    @property
    def n_points(self) -> int:
        """Number of detected points M."""
        return int(self.point_ids.shape[0])

    def with_image(self, image: str) -> Detection:
        """The same detection attributed to another image name (a cache hit for a copied file)."""
        return Detection(image, self.ok, self.reason, self.point_ids, self.uv, self.image_size, self.detector)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dictionary; floats are written with ``repr`` precision so a round trip is exact."""
        return {
            "image": self.image,
            "ok": bool(self.ok),
            "reason": self.reason,
            "point_ids": self.point_ids.tolist(),
            "uv": self.uv.tolist(),
            "image_size": list(self.image_size),
            "detector": self.detector,
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Detection:
        """Inverse of :meth:`to_dict`."""
        return cls(
            image=str(d["image"]),
            ok=bool(d["ok"]),
            reason=str(d.get("reason", "")),
            point_ids=np.asarray(d.get("point_ids", []), dtype=np.int64),
            uv=np.asarray(d.get("uv", []), dtype=np.float64).reshape(-1, 2),
            image_size=tuple(d.get("image_size", (0, 0))),
            detector=str(d.get("detector", "")),
        )


def failed_detection(image: str, reason: str, image_size: tuple[int, int] = (0, 0), detector: str = "") -> Detection:
    """A Detection with ``ok=False`` and no points."""
    return Detection(image=image, ok=False, reason=reason, image_size=image_size, detector=detector)


# ----------------------------------------------------------------------------------------------------------------
# public entry point
# ----------------------------------------------------------------------------------------------------------------
def detect_target(
    image: NDArray[np.uint8], target: TargetSpec, *, name: str = "<array>", camera: CameraModel | None = None
) -> Detection:
    """Find a calibration target in one image.

    Parameters
    ----------
    image : ndarray, shape (H, W), (H, W, 3) or (H, W, 4)
        8-bit grey or BGR(A) image (16-bit images are scaled to 8 bits).
    target : TargetSpec
        What to look for; the detected ``point_ids`` index ``target.object_points()``.
    name : str
        Recorded as ``Detection.image``.
    camera : CameraModel, optional
        The intrinsics, when known before detection. Tag corners (``apriltag``, ``apriltag_grid``) are then located
        from edges that are straight in the undistorted image (:func:`refine_quad_edges`); the other detectors do
        not use it (their corner refinements are local).

    Returns
    -------
    Detection
        ``ok=False`` with a reason when the target is not found; never raises for an image without a target.

    Raises
    ------
    InvalidInputError
        ``image`` is not a 2-D or 3-D array of a supported type.
    """
    gray = to_gray(image, name)
    h, w = gray.shape
    size = (w, h)
    try:
        if target.type == "chessboard":
            det = _detect_chessboard(gray, target, name)
        elif target.type == "charuco":
            det = _detect_charuco(gray, target, name)
        elif target.type in TAG_TYPES:
            det = _detect_tags(gray, target, name, camera)
        elif target.type == "circles":
            det = _detect_circles(gray, target, name)
        else:  # pragma: no cover - TargetSpec validates the type
            raise InvalidInputError(f"target type {target.type!r} has no detector")
    except cv2.error as exc:
        msg = str(exc).strip().splitlines()[-1] if str(exc).strip() else repr(exc)
        return failed_detection(name, f"OpenCV error during detection: {msg}", size)
    if det.ok and det.n_points < target.min_points:
        return failed_detection(
            name, f"only {det.n_points} target points found (need >= {target.min_points})", size, det.detector
        )
    return det


def to_gray(image: NDArray[Any], name: str = "<array>") -> NDArray[np.uint8]:
    """Convert an 8-/16-bit grey, BGR or BGRA image (H, W[, C]) to an 8-bit grey image (H, W)."""
    img = np.asarray(image)
    if img.ndim not in (2, 3) or img.shape[0] < 8 or img.shape[1] < 8:
        raise InvalidInputError(f"{name}: expected an image of shape (H, W) or (H, W, 3), got {img.shape}")
    if img.dtype == np.uint16:
        img = (img >> 8).astype(np.uint8)
    elif img.dtype != np.uint8:
        if np.issubdtype(img.dtype, np.floating) and np.isfinite(img).all() and img.max(initial=0) <= 1.0:
            img = np.round(img * 255).astype(np.uint8)
        else:
            raise InvalidInputError(f"{name}: expected a uint8 (or uint16) image, got dtype {img.dtype}")
    if img.ndim == 3:
        if img.shape[2] == 1:
            img = img[..., 0]
        elif img.shape[2] == 3:
            img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
        elif img.shape[2] == 4:
            img = cv2.cvtColor(img, cv2.COLOR_BGRA2GRAY)
        else:
            raise InvalidInputError(f"{name}: expected 1, 3 or 4 colour channels, got {img.shape[2]}")
    return np.ascontiguousarray(img)


# ----------------------------------------------------------------------------------------------------------------
# grid symmetries and the canonical point order
# ----------------------------------------------------------------------------------------------------------------
def grid_symmetries(target: TargetSpec) -> list[tuple[NDArray[np.int64], bool]]:
    """Relabellings of a full-grid target (chessboard, circles) that map its point layout onto itself.

    The candidates are the 8 isometries of the square (rotations by multiples of 90 deg about the layout's centre,
    with or without a reflection); those that map every point onto a point are kept.

    Returns
    -------
    list of (perm, proper)
        ``perm`` (M,) int64 with ``object_points[perm[j]] == S(object_points[j])``; ``proper`` is False for the
        reflections. The identity comes first.
    """
    pts = target.object_points()[:, :2]
    centre = 0.5 * (pts.min(axis=0) + pts.max(axis=0))
    q = pts - centre
    scale = max(float(np.abs(q).max()), 1e-12)
    out: list[tuple[NDArray[np.int64], bool]] = []
    for reflect in (False, True):
        for k in range(4):
            c, s = [(1, 0), (0, 1), (-1, 0), (0, -1)][k]
            R = np.array([[c, -s], [s, c]], dtype=np.float64)
            if reflect:
                R = R @ np.diag([-1.0, 1.0])
            mapped = q @ R.T
            d = np.linalg.norm(mapped[:, None, :] - q[None, :, :], axis=2)
            perm = d.argmin(axis=1)
            if np.all(d[np.arange(len(q)), perm] < 1e-6 * scale) and len(np.unique(perm)) == len(q):
                out.append((perm.astype(np.int64), not reflect))
    return out


def _chessboard_parity_preserved(target: TargetSpec, perm: NDArray[np.int64]) -> bool:
    """Whether the grid relabelling ``perm`` maps black squares onto black squares (chessboard)."""
    cols = int(target.cols)
    # The square between corners j, j+1, j+cols, j+cols+1 (j = 0) is mapped to the square whose top-left corner is
    # the smallest of the images of those four corners; its parity is (c + r) of that corner.
    quad = perm[[0, 1, cols, cols + 1]]
    tl = int(quad.min())
    r, c = divmod(tl, cols)
    return (r + c) % 2 == 0


def ambiguous_relabellings(target: TargetSpec) -> list[NDArray[np.int64]]:
    """Relabellings the detector cannot tell apart from the image alone (identity first).

    These are the proper (non-mirroring) grid symmetries, and for a chessboard only those that keep the square
    colours (:func:`canonical_order` reads the colours). Targets identified by marker ids have only the identity.
    """
    if target.type not in ("chessboard", "circles"):
        return [np.arange(target.n_points, dtype=np.int64)]
    out = []
    for perm, proper in grid_symmetries(target):
        if not proper:
            continue
        if target.type == "chessboard" and not _chessboard_parity_preserved(target, perm):
            continue
        out.append(perm)
    return out


def _orientation_sign(obj_xy: Array, uv: Array) -> float:
    """+1 when the points turn the same way in the image as on the target (front view), -1 when mirrored."""
    # Use the triangle of largest area on the target so the sign is robust to noise and distortion.
    centre = obj_xy.mean(axis=0)
    i = int(np.argmax(np.linalg.norm(obj_xy - centre, axis=1)))
    j = int(np.argmax(np.linalg.norm(obj_xy - obj_xy[i], axis=1)))
    a, b = obj_xy[j] - obj_xy[i], obj_xy - obj_xy[i]
    k = int(np.argmax(np.abs(a[0] * b[:, 1] - a[1] * b[:, 0])))
    s_obj = np.sign(a[0] * b[k, 1] - a[1] * b[k, 0])
    ia, ib = uv[j] - uv[i], uv[k] - uv[i]
    s_img = np.sign(ia[0] * ib[1] - ia[1] * ib[0])
    return float(s_obj * s_img)


def _square_contrast(gray: NDArray[np.uint8], target: TargetSpec, uv: Array) -> tuple[float, float]:
    """Grey-level difference ``white - black`` between the odd and even squares of a detected chessboard.

    The inner squares (between four detected corners) are sampled at their centres, mapped through the homography
    fitted to the corners. Squares with ``(c + r)`` even share the colour of the square diagonally outside corner 0.

    Returns
    -------
    contrast : float
        ``median(odd squares) - median(even squares)``: positive when the even squares (and so the square outside
        corner 0) are dark, as in OpenCV's printed pattern.
    separation : float
        Fraction of squares on the right side of the midpoint between the two medians (1.0 when clean).
    """
    cols, rows = int(target.cols), int(target.rows)
    gx, gy = np.meshgrid(np.arange(cols, dtype=np.float64), np.arange(rows, dtype=np.float64))
    grid = np.stack([gx.ravel(), gy.ravel()], axis=1)
    H, _ = cv2.findHomography(grid, uv, 0)
    if H is None:
        return 0.0, 0.0
    sx, sy = np.meshgrid(np.arange(cols - 1) + 0.5, np.arange(rows - 1) + 0.5)
    sq = np.stack([sx.ravel(), sy.ravel()], axis=1)
    p = cv2.perspectiveTransform(sq[None], H)[0].astype(np.float32)
    smooth = cv2.blur(gray, (3, 3))
    vals = cv2.remap(smooth, p[:, 0][None], p[:, 1][None], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    vals = vals.ravel().astype(np.float64)
    even = ((sx.ravel() - 0.5 + sy.ravel() - 0.5) % 2) == 0
    if even.all() or not even.any():
        return 0.0, 0.0
    m_even, m_odd = float(np.median(vals[even])), float(np.median(vals[~even]))
    mid = 0.5 * (m_even + m_odd)
    sign = 1.0 if m_odd > m_even else -1.0
    right = np.concatenate([sign * (mid - vals[even]) > 0, sign * (vals[~even] - mid) > 0])
    return m_odd - m_even, float(right.mean())


def canonical_order(
    uv_detector: Array, target: TargetSpec, gray: NDArray[np.uint8] | None = None
) -> tuple[Array, str]:
    """Reorder a full-grid detection (chessboard, circles) into the target's point order.

    Parameters
    ----------
    uv_detector : ndarray, shape (M, 2)
        All grid points in the order the OpenCV detector returned them (row-major, ``cols`` per row).
    target : TargetSpec
    gray : ndarray, shape (H, W), optional
        The image; needed for a chessboard, whose square colours decide between the two orientations.

    Returns
    -------
    uv : ndarray, shape (M, 2)
        Pixel coordinates of point ``j`` of ``target.object_points()`` in row ``j``.
    reason : str
        Empty on success; otherwise why the order could not be fixed (the caller fails the view).

    Notes
    -----
    Of the grid's symmetries (:func:`grid_symmetries`) those seeing the board from the front are kept; for a
    chessboard, then those putting a black square diagonally outside corner 0. When several remain (a rotation
    the image cannot decide) the detector's own order is kept if it is among them; the remaining ambiguity is
    settled across views by :func:`handeyecal.detect.resolve_flips`.
    """
    obj_xy = target.object_points()[:, :2]
    candidates = []
    for perm, _ in grid_symmetries(target):
        uv = np.empty_like(uv_detector)
        uv[perm] = uv_detector
        if _orientation_sign(obj_xy, uv) > 0:
            candidates.append(uv)
    if not candidates:  # pragma: no cover - a reflection always exists for a rectangular grid
        return uv_detector, "could not find a point order that sees the target from the front"
    if target.type == "chessboard" and gray is not None and len(candidates) > 1:
        scored = [(uv, *_square_contrast(gray, target, uv)) for uv in candidates]
        if len({c > 0 for _, c, _ in scored}) > 1:  # some candidates swap the square colours: the image decides
            best = max(scored, key=lambda t: t[1])
            if best[1] < 8.0 or best[2] < 0.8:
                return uv_detector, (
                    f"square colours too faint to fix the board orientation (contrast {best[1]:.0f} grey levels, "
                    f"{100 * best[2]:.0f}% of squares classified)"
                )
            candidates = [uv for uv, c, _ in scored if c > 0]
    for uv in candidates:
        if np.array_equal(uv, uv_detector):
            return uv, ""
    return candidates[0], ""


# ----------------------------------------------------------------------------------------------------------------
# chessboard
# ----------------------------------------------------------------------------------------------------------------
def _min_spacing_px(uv: Array, cols: int) -> float:
    """Smallest distance between neighbouring grid points along rows or columns, in pixels."""
    g = uv.reshape(-1, cols, 2)
    d = []
    if g.shape[1] > 1:
        d.append(np.linalg.norm(np.diff(g, axis=1), axis=2).ravel())
    if g.shape[0] > 1:
        d.append(np.linalg.norm(np.diff(g, axis=0), axis=2).ravel())
    return float(np.concatenate(d).min()) if d else 10.0


def _subpix_half_window(spacing_px: float) -> int:
    """Half-window of :func:`_subpix`: 40% of the corner spacing, clipped to 2..11 px."""
    return int(np.clip(round(0.4 * spacing_px), 2, 11))


def _subpix(gray: NDArray[np.uint8], uv: Array, spacing_px: float) -> Array:
    """``cv2.cornerSubPix`` with a half-window of 40% of the corner spacing (clipped to 2..11 px)."""
    half = _subpix_half_window(spacing_px)
    pts = np.ascontiguousarray(uv.reshape(-1, 1, 2), dtype=np.float32)
    out = cv2.cornerSubPix(gray, pts, (half, half), (-1, -1), _SUBPIX_CRITERIA)
    return out.reshape(-1, 2).astype(np.float64)


def _search_image(gray: NDArray[np.uint8], reduce: bool = False) -> tuple[NDArray[np.uint8], float]:
    """A reduced copy of the image for the search, and the factor from it back to full resolution.

    Images longer than ``_MAX_SEARCH_SIDE`` are always reduced (to at most 1600 px); with ``reduce``, images of
    ``_REDUCED_SEARCH_MIN_SIDE`` px or more are reduced at least by 2 (``cv2.INTER_AREA``).
    """
    side = max(gray.shape)
    f = math.ceil(side / (_MAX_SEARCH_SIDE / 1.25)) if side > _MAX_SEARCH_SIDE else 1
    if reduce and side >= _REDUCED_SEARCH_MIN_SIDE:
        f = max(f, 2)
    if f == 1:
        return gray, 1.0
    small = cv2.resize(gray, (gray.shape[1] // f, gray.shape[0] // f), interpolation=cv2.INTER_AREA)
    return small, float(gray.shape[1]) / small.shape[1]


def _to_full(uv_small: Array, scale: float) -> Array:
    """Map pixel coordinates of the reduced image to the full image (pixel-centre convention)."""
    return (uv_small + 0.5) * scale - 0.5


def _detect_chessboard(gray: NDArray[np.uint8], target: TargetSpec, name: str, *, reduced: bool = True) -> Detection:
    """Chessboard corners: searched with ``findChessboardCornersSB`` (then ``findChessboardCorners``), refined with
    ``cornerSubPix`` at full resolution.

    With ``reduced`` (the default) an image of ``_REDUCED_SEARCH_MIN_SIDE`` px or more is searched at half
    resolution first (``findChessboardCornersSB`` takes 2-2.5x less time there on the real datasets, and it finds
    boards with 8 px squares), and the corners are refined on the full image with a window from the full-resolution
    corner spacing: the accuracy is the full image's (``cornerSubPix`` converges to the same saddle point from
    either start). The full-resolution searches follow when the reduced one finds nothing, or when a refined corner
    ends more than ``_MAX_REFINE_SHIFT`` of the spacing away from its start, so the views found never drop.
    """
    cols, rows = int(target.cols), int(target.rows)
    size = (gray.shape[1], gray.shape[0])
    work, scale = _search_image(gray)
    pattern = (cols, rows)
    sb = cv2.CALIB_CB_NORMALIZE_IMAGE
    classic = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
    # CALIB_CB_EXHAUSTIVE and CALIB_CB_ACCURACY are not used: on 40 hard renders (blur up to 2.5 px, noise up to
    # 8 grey levels, tilts up to 60 deg) and on every real dataset the exhaustive search never found a board that
    # these two missed, at 3x the time (1-3 s per image when the board size is wrong); the accuracy flag gains
    # nothing once cornerSubPix has run.
    attempts = [
        ("findChessboardCornersSB", work, scale, lambda im: cv2.findChessboardCornersSB(im, pattern, flags=sb)),
        ("findChessboardCorners", work, scale, lambda im: cv2.findChessboardCorners(im, pattern, flags=classic)),
    ]
    if reduced:
        small, f = _search_image(gray, reduce=True)
        if f != scale:
            attempts.insert(0, ("findChessboardCornersSB", small, f, attempts[0][3]))
    for k, (method, image, s, run) in enumerate(attempts):
        found, corners = run(image)
        if not (found and corners is not None and len(corners) == cols * rows):
            continue
        start = _to_full(corners.reshape(-1, 2).astype(np.float64), s)
        spacing = _min_spacing_px(start, cols)
        uv = _subpix(gray, start, spacing)
        if reduced and k == 0 and s != scale:
            shift = float(np.max(np.linalg.norm(uv - start, axis=1)))
            if not shift <= _MAX_REFINE_SHIFT * spacing:
                continue  # the full-resolution searches decide
            # The window comes from the corner spacing, rounded to whole pixels; cornerSubPix ends at the same
            # point from either start only with the same window (measured: 1e-4 px), and a window one pixel
            # wider or narrower moves the corners of a real image by up to 0.13 px. The spacing of the
            # half-resolution corners is up to 1.5 px off that of the full-resolution search, the refined
            # corners' spacing 0.1-0.3 px: the window is taken from the refined corners.
            refined = _min_spacing_px(uv, cols)
            if _subpix_half_window(refined) != _subpix_half_window(spacing):
                uv = _subpix(gray, start, refined)
        uv, why = canonical_order(uv, target, gray)
        if why:
            return failed_detection(name, why, size, method)
        return Detection(name, True, "", np.arange(cols * rows), uv, size, method)
    return failed_detection(
        name,
        f"no chessboard {cols}x{rows} found; check the inner-corner count (a board of {cols + 1}x{rows + 1} "
        f"squares has {cols}x{rows} inner corners), that the whole board is in view, and focus/lighting",
        size,
    )


# ----------------------------------------------------------------------------------------------------------------
# markers
# ----------------------------------------------------------------------------------------------------------------
def aruco_dictionary(name: str) -> cv2.aruco.Dictionary:
    """OpenCV dictionary for an ArUco name (``DICT_6X6_250``) or an AprilTag family (``tag36h11``)."""
    key = name.strip()
    if key.lower().startswith("tag"):
        key = "DICT_APRILTAG_" + key[3:]
    key = key.upper()
    if not key.startswith("DICT_"):
        key = "DICT_" + key
    code = getattr(cv2.aruco, key, None)
    if code is None:
        known = sorted(k for k in dir(cv2.aruco) if k.startswith("DICT_") and k == k.upper())
        raise InvalidInputError(
            f"target.dictionary: unknown dictionary {name!r}; expected an AprilTag family (tag16h5, tag25h9, "
            f"tag36h10, tag36h11) or one of {', '.join(known)}"
        )
    return cv2.aruco.getPredefinedDictionary(code)


def refine_quad_edges(
    gray: NDArray[np.uint8], quad: Array, cells: int, camera: CameraModel | None = None
) -> Array | None:
    """Refine the four corners of a tag (dark square on a light surround) by fitting lines to its edges.

    Parameters
    ----------
    gray : ndarray, shape (H, W)
    quad : ndarray, shape (4, 2)
        Corners in pixels, in order around the square (the detector's estimate, within half a cell).
    cells : int
        Cells across the tag including its black border (``markerSize + 2``); limits how far across an edge is
        sampled, so that the profile stays within the one-cell black border.
    camera : CameraModel, optional
        The intrinsics, when known. A straight edge of the tag is straight in the undistorted image, not in the
        distorted one: with a camera, each edge is sampled along its curved image and the lines are fitted and
        intersected in undistorted normalised coordinates. Without one, straight lines are fitted in pixels
        (exact for a distortion-free camera; on a large tag seen through a distorting lens the corners are then off
        by a few tenths of a pixel).

    Returns
    -------
    ndarray, shape (4, 2) or None
        The refined corners in pixels, or None when an edge could not be located (the caller keeps its estimate):
        a side without a dark-to-light step of at least 8 grey levels under it, too few usable profiles, or
        corners that would move more than 0.6 cell.

    Notes
    -----
    For each edge, intensity profiles across it are sampled at up to 40 positions along its middle 76 %, the edge
    is placed at the centroid of the positive grey-level gradient (dark inside to light outside) within +-0.45 cell,
    a line is fitted (total least squares) to those points, and adjacent lines are intersected. Three passes
    re-centre the profiles, so a start up to half a cell off converges (``cv2.aruco`` puts the corners of a
    Kalibr AprilGrid, whose corner squares touch the tags, about 3 px out). The gradient centroid is unbiased for a
    symmetric blur, which the corner refinements in ``cv2.aruco`` are not.
    """
    return refine_quads_edges(gray, np.asarray(quad, dtype=np.float64)[None], cells, camera)[0]


def refine_quads_edges(
    gray: NDArray[np.uint8], quads: Array, cells: int, camera: CameraModel | None = None
) -> list[Array | None]:
    """:func:`refine_quad_edges` for the K tags ``quads`` (K, 4, 2), pixels, of one image; a list of K results
    (each (4, 2) pixels, or None).

    The camera mappings (pixels to undistorted coordinates and back) of all the tags are made in one vectorised
    call per step, which is what costs time with a distorting camera.
    """
    if camera is None:
        def to_plane(uv: Array) -> Array:
            return uv

        def to_pixels(xy: Array) -> Array:
            return xy
    else:
        def to_plane(uv: Array) -> Array:
            return camera.undistort_normalized(camera.pixels_to_normalized_distorted(uv))

        def to_pixels(xy: Array) -> Array:
            return camera.normalized_to_pixels(camera.distort_normalized(xy))

    def split(a: Array, sizes: list[int]) -> list[Array]:
        return np.split(a, np.cumsum(sizes)[:-1]) if sizes else []

    img = gray.astype(np.float32)
    start = np.asarray(quads, dtype=np.float64).reshape(-1, 4, 2)
    q = start.copy()
    alive = [k for k in range(len(q)) if np.linalg.norm(np.roll(q[k], -1, axis=0) - q[k], axis=1).min() >= 4.0]
    sides: dict[int, float] = {}
    ds = 1e-3
    for _ in range(3):
        # 1. sample points along each edge's image, straight in the plane of undistorted coordinates
        qp = to_plane(q[alive].reshape(-1, 2)).reshape(-1, 4, 2) if alive else np.zeros((0, 4, 2))
        plans, plane_pts = [], []
        for j, k in enumerate(alive):
            lengths = np.linalg.norm(np.roll(q[k], -1, axis=0) - q[k], axis=1)
            counts = np.clip(lengths / 2, 4, 40).astype(int)
            edge = np.repeat(np.arange(4), counts)
            frac = np.concatenate([np.linspace(0.12, 0.88, c) for c in counts])[:, None]
            pa, step = qp[j][edge], qp[j][(edge + 1) % 4] - qp[j][edge]
            plans.append(edge)
            plane_pts.append(np.concatenate([pa + frac * step, pa + (frac + ds) * step, pa + (frac - ds) * step]))
        mapped = split(to_pixels(np.concatenate(plane_pts)), [len(p) for p in plane_pts]) if alive else []
        # 2. locate the edge across each sample point (image profiles), per tag
        edge_px, edge_ids, survivors = [], [], []
        for k, edge, mp in zip(alive, plans, mapped, strict=True):
            m = edge.size
            base, d = mp[:m], mp[m : 2 * m] - mp[2 * m :]
            d /= np.linalg.norm(d, axis=1, keepdims=True)
            n = np.column_stack([-d[:, 1], d[:, 0]])
            centre = q[k].mean(axis=0)
            mid = 0.5 * (q[k] + np.roll(q[k], -1, axis=0))
            for e in range(4):
                sel = edge == e
                if np.dot(n[sel].mean(axis=0), mid[e] - centre) < 0:
                    n[sel] = -n[sel]  # outward
            sides[k] = side = float(np.mean(np.linalg.norm(q[k] - np.roll(q[k], -1, axis=0), axis=1)))
            half = float(np.clip(0.45 * side / cells, 0.75, 6.0))
            tau = np.arange(-half, half + 1e-9, 0.25)
            tmid = 0.5 * (tau[1:] + tau[:-1])
            samp = base[:, None, :] + tau[None, :, None] * n[:, None, :]
            prof = cv2.remap(
                img,
                samp[..., 0].astype(np.float32),
                samp[..., 1].astype(np.float32),
                cv2.INTER_LINEAR,
                borderMode=cv2.BORDER_REPLICATE,
            )
            g = np.clip(np.diff(prof, axis=1), 0.0, None)
            w = g.sum(axis=1)
            good = np.zeros(m, dtype=bool)
            step = prof[:, -2:].mean(axis=1) - prof[:, :2].mean(axis=1)  # outside minus inside, grey levels
            if min(float(np.median(step[edge == e])) for e in range(4)) < _MIN_EDGE_STEP:
                continue  # no dark-to-light step under a side: nothing to fit, the estimate is kept
            for e in range(4):
                sel = edge == e
                good[sel] = w[sel] > 0.25 * max(float(np.median(w[sel])), 1e-6)
            if min(int(good[edge == e].sum()) for e in range(4)) < 3:
                continue
            t_edge = (g[good] * tmid).sum(axis=1) / w[good]
            edge_px.append(base[good] + t_edge[:, None] * n[good])
            edge_ids.append(edge[good])
            survivors.append(k)
        alive = survivors
        # 3. fit a line to each edge in the plane and intersect adjacent ones
        plane = split(to_plane(np.concatenate(edge_px)), [len(p) for p in edge_px]) if alive else []
        new_plane, survivors = [], []
        for k, pts_all, ids in zip(alive, plane, edge_ids, strict=True):
            lines = []
            for e in range(4):
                pts = pts_all[ids == e]
                c = pts.mean(axis=0)
                _, _, vt = np.linalg.svd(pts - c)
                lines.append((c, vt[0]))
            corners = np.empty((4, 2))
            for e in range(4):
                (c1, d1), (c2, d2) = lines[(e - 1) % 4], lines[e]
                A = np.column_stack([d1, -d2])
                if abs(np.linalg.det(A)) < 1e-6:
                    break
                corners[e] = c1 + np.linalg.solve(A, c2 - c1)[0] * d1
            else:
                new_plane.append(corners)
                survivors.append(k)
        alive = survivors
        if alive:
            q[alive] = to_pixels(np.concatenate(new_plane)).reshape(-1, 4, 2)
        alive = [k for k in alive if np.all(np.isfinite(q[k]))
                 and np.linalg.norm(np.roll(q[k], -1, axis=0) - q[k], axis=1).min() >= 4.0]
    out: list[Array | None] = [None] * len(q)
    for k in alive:
        if np.max(np.linalg.norm(q[k] - start[k], axis=1)) <= max(1.5, 0.6 * sides[k] / cells):
            out[k] = q[k]
    return out


def _marker_detector(dictionary: cv2.aruco.Dictionary, refine: int) -> cv2.aruco.ArucoDetector:
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = refine
    return cv2.aruco.ArucoDetector(dictionary, params)


def _detect_tags(gray: NDArray[np.uint8], target: TargetSpec, name: str, camera: CameraModel | None) -> Detection:
    size = (gray.shape[1], gray.shape[0])
    dictionary = aruco_dictionary(target.dictionary)
    detector = _marker_detector(dictionary, cv2.aruco.CORNER_REFINE_SUBPIX)
    corners, ids, _ = detector.detectMarkers(gray)
    method = "ArucoDetector+edge-refine"
    seen = [] if ids is None else [int(i) for i in ids.ravel()]
    if not seen:
        return failed_detection(
            name, f"no {target.dictionary} tags found; check target.dictionary and that the tag is in view", size
        )
    wanted = target.tag_ids()
    index = {int(t): k for k, t in enumerate(wanted)}
    counts: dict[int, int] = {}
    for i in seen:
        counts[i] = counts.get(i, 0) + 1
    if target.type == "apriltag":
        tid = int(target.tag_id)
        if tid not in counts:
            return failed_detection(
                name,
                f"tag {tid} ({target.dictionary}) not found; visible tag ids: {sorted(set(seen))} "
                "(set target.tag_id to the tag on the target)",
                size,
            )
        if counts[tid] > 1:
            return failed_detection(
                name, f"tag {tid} seen {counts[tid]} times (a reflection or a second copy?); cannot tell which", size
            )
    cells = int(dictionary.markerSize) + 2
    ids_out: list[NDArray[np.int64]] = []
    uv_out: list[Array] = []
    kept = [(quad.reshape(4, 2).astype(np.float64), tid) for quad, tid in zip(corners, seen, strict=True)
            if tid in index and counts[tid] == 1]
    refined = refine_quads_edges(gray, np.array([q for q, _ in kept]).reshape(-1, 4, 2), cells, camera)
    for (q, tid), r in zip(kept, refined, strict=True):
        if r is not None:
            q = r
        k = index[tid]
        ids_out.append(4 * k + np.arange(4, dtype=np.int64))
        uv_out.append(q)
    if not ids_out:
        lo, hi = int(wanted.min()), int(wanted.max())
        return failed_detection(
            name,
            f"found {target.dictionary} tags {sorted(set(seen))} but none of the grid's ids {lo}..{hi} "
            "(check target.first_id, cols x rows and the dictionary)",
            size,
        )
    pid = np.concatenate(ids_out)
    uv = np.concatenate(uv_out)
    order = np.argsort(pid, kind="stable")
    return Detection(name, True, "", pid[order], uv[order], size, method)


def _charuco_board(target: TargetSpec) -> cv2.aruco.CharucoBoard:
    board = cv2.aruco.CharucoBoard(
        (int(target.cols), int(target.rows)),
        float(target.square),
        float(target.marker),
        aruco_dictionary(target.dictionary),
    )
    board.setLegacyPattern(bool(target.legacy))
    return board


def _run_charuco(gray: NDArray[np.uint8], board: cv2.aruco.CharucoBoard) -> tuple[Any, Any, Any]:
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    cparams = cv2.aruco.CharucoParameters()
    cparams.tryRefineMarkers = True
    detector = cv2.aruco.CharucoDetector(board, cparams, params)
    ch_corners, ch_ids, _, marker_ids = detector.detectBoard(gray)
    return ch_corners, ch_ids, marker_ids


def _detect_charuco(gray: NDArray[np.uint8], target: TargetSpec, name: str) -> Detection:
    size = (gray.shape[1], gray.shape[0])
    board = _charuco_board(target)
    ch_corners, ch_ids, marker_ids = _run_charuco(gray, board)
    n = 0 if ch_ids is None else len(ch_ids)
    method = "CharucoDetector"
    if n < target.min_points:
        n_markers = 0 if marker_ids is None else len(marker_ids)
        if n_markers == 0:
            return failed_detection(
                name, f"no {target.dictionary} markers found; check target.dictionary and that the board is in view",
                size, method,
            )
        hint = ""
        if int(target.rows) % 2 == 0 or int(target.cols) % 2 == 0:
            board.setLegacyPattern(not target.legacy)
            _, alt_ids, _ = _run_charuco(gray, board)
            if alt_ids is not None and len(alt_ids) >= max(target.min_points, 2 * n):
                hint = (
                    f"; with legacy={not target.legacy} {len(alt_ids)} corners are found: set target.legacy to "
                    f"{str(not target.legacy).lower()} (boards made before OpenCV 4.6 use the legacy pattern)"
                )
        return failed_detection(
            name,
            f"only {n} ChArUco corners (need >= {target.min_points}); {n_markers} markers seen{hint}",
            size,
            method,
        )
    ids = ch_ids.ravel().astype(np.int64)
    uv = ch_corners.reshape(-1, 2).astype(np.float64)
    order = np.argsort(ids)
    ids, uv = ids[order], uv[order]
    # No extra cornerSubPix: CharucoDetector already refines the corners with a window that avoids the markers
    # (measured on rendered boards: 0.032 px RMS as returned; a further cornerSubPix with a window wide enough
    # to help reaches into the markers and made it 0.056-0.25 px).
    return Detection(name, True, "", ids, uv, size, method)


# ----------------------------------------------------------------------------------------------------------------
# circle grids
# ----------------------------------------------------------------------------------------------------------------
def _blob_detector(gray: NDArray[np.uint8], dark: bool) -> cv2.SimpleBlobDetector:
    params = cv2.SimpleBlobDetector_Params()
    params.minArea = 9.0
    params.maxArea = 0.05 * gray.shape[0] * gray.shape[1]
    params.blobColor = 0 if dark else 255
    return cv2.SimpleBlobDetector_create(params)


def _detect_circles(gray: NDArray[np.uint8], target: TargetSpec, name: str) -> Detection:
    cols, rows = int(target.cols), int(target.rows)
    size = (gray.shape[1], gray.shape[0])
    kind = "asymmetric" if target.asymmetric else "symmetric"
    if target.asymmetric and rows % 2 == 0:
        return failed_detection(
            name,
            f"asymmetric circle grid {cols}x{rows}: OpenCV numbers grids with an even number of rows inconsistently "
            "(rows swap in pairs); use an odd number of rows, as in OpenCV's 4x11 pattern",
            size,
        )
    base = cv2.CALIB_CB_ASYMMETRIC_GRID if target.asymmetric else cv2.CALIB_CB_SYMMETRIC_GRID
    for dark in (True, False):
        blobs = _blob_detector(gray, dark)
        for flags in (base, base | cv2.CALIB_CB_CLUSTERING):
            found, centres = cv2.findCirclesGrid(gray, (cols, rows), flags=flags, blobDetector=blobs)
            if found and centres is not None and len(centres) == cols * rows:
                uv, why = canonical_order(centres.reshape(-1, 2).astype(np.float64), target)
                method = "findCirclesGrid" + ("" if dark else "(light circles)")
                if why:
                    return failed_detection(name, why, size, method)
                return Detection(name, True, "", np.arange(cols * rows), uv, size, method)
    return failed_detection(
        name,
        f"no {kind} circle grid {cols}x{rows} found; check cols x rows (circles per row x per column) and that the "
        "whole grid is in view",
        size,
    )
