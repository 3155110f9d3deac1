"""Target detection against ground truth: rendered images of every target type with a known pose.

The images are made here, independently of the detectors: a texture of the printed target is warped with the
homography ``K [r1 r2 t]`` of a known pose into a 4x supersampled image, which is then box-filtered down (an
unbiased pixel footprint), blurred and given noise. The truth is ``CameraModel.project`` of
``TargetSpec.object_points()`` through that pose.
"""

from __future__ import annotations

import time
import zlib

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from handeyecal import ConfigError
from handeyecal.camera import CameraModel
from handeyecal.detect import (
    Detection,
    ambiguous_relabellings,
    canonical_order,
    detect_images,
    detect_target,
    relabel,
    resolve_flips,
)
from handeyecal.detect import batch as batch_module
from handeyecal.detect.detectors import refine_quad_edges, refine_quads_edges
from handeyecal.errors import InvalidInputError
from handeyecal.se3 import invert, make_transform, transform_points
from handeyecal.targets import TargetSpec

CAM = CameraModel(K=np.array([[800.0, 0, 319.5], [0, 800.0, 239.5], [0, 0, 1]]), dist=np.zeros(5), width=640,
                  height=480)
PPM = 4000.0  # texture pixels per metre; every target size below is a whole number of texture pixels


# ----------------------------------------------------------------------------------------------------------------
# test image helper (kept small and independent of handeyecal.detect)
# ----------------------------------------------------------------------------------------------------------------
def _dictionary(name: str) -> cv2.aruco.Dictionary:
    code = {"tag36h11": cv2.aruco.DICT_APRILTAG_36h11, "tag25h9": cv2.aruco.DICT_APRILTAG_25h9}.get(name)
    return cv2.aruco.getPredefinedDictionary(code if code is not None else getattr(cv2.aruco, name))


def _px(length_m: float) -> int:
    n = round(length_m * PPM)
    assert abs(n - length_m * PPM) < 1e-6, "test target sizes must be whole texture pixels"
    return n


def target_texture(t: TargetSpec, margin_m: float, kalibr: bool = False) -> tuple[np.ndarray, float, float]:
    """Printed target as an image, and the target-frame coordinates (x0, y0) of its top-left pixel's outer corner.

    ``kalibr``: an AprilTag grid printed as Kalibr's AprilGrid, with black squares in the gaps at the tag corners.
    """
    m = _px(margin_m)
    if t.type == "chessboard":
        s = _px(t.square)
        img = np.full(((t.rows + 1) * s + 2 * m, (t.cols + 1) * s + 2 * m), 255, np.uint8)
        for i in range(t.rows + 1):
            for j in range(t.cols + 1):
                if (i + j) % 2 == 0:  # black square diagonally outside corner 0, as OpenCV's pattern
                    img[m + i * s : m + (i + 1) * s, m + j * s : m + (j + 1) * s] = 0
        return img, -t.square - margin_m, -t.square - margin_m
    if t.type == "charuco":
        s = _px(t.square)
        board = cv2.aruco.CharucoBoard((t.cols, t.rows), t.square, t.marker, _dictionary(t.dictionary))
        board.setLegacyPattern(t.legacy)
        img = board.generateImage((t.cols * s + 2 * m, t.rows * s + 2 * m), marginSize=m, borderBits=1)
        return img, -margin_m, -margin_m
    if t.type == "apriltag_grid":
        mk, sep = _px(t.marker), _px(t.spacing * t.marker)
        board = cv2.aruco.GridBoard((t.cols, t.rows), t.marker, t.spacing * t.marker, _dictionary(t.dictionary),
                                    t.tag_ids().astype(np.int32))
        size = (t.cols * mk + (t.cols - 1) * sep + 2 * m, t.rows * mk + (t.rows - 1) * sep + 2 * m)
        img = board.generateImage(size, marginSize=m, borderBits=1)
        if kalibr:
            for r in range(t.rows + 1):
                for c in range(t.cols + 1):
                    y, x = m + r * (mk + sep) - sep, m + c * (mk + sep) - sep
                    img[y : y + sep, x : x + sep] = 0
        return img, -margin_m, -margin_m
    if t.type == "apriltag":
        mk = _px(t.marker)
        img = np.full((mk + 2 * m, mk + 2 * m), 255, np.uint8)
        img[m : m + mk, m : m + mk] = cv2.aruco.generateImageMarker(_dictionary(t.dictionary), t.tag_id, mk, 1)
        return img, -t.marker / 2 - margin_m, -t.marker / 2 - margin_m
    assert t.type == "circles"
    pts = t.object_points()
    pad = margin_m + t.marker
    x0, y0 = pts[:, 0].min() - pad, pts[:, 1].min() - pad
    w = int(np.ceil((np.ptp(pts[:, 0]) + 2 * pad) * PPM))
    h = int(np.ceil((np.ptp(pts[:, 1]) + 2 * pad) * PPM))
    img = np.full((h, w), 255, np.uint8)
    sh = 4
    for x, y, _ in pts:
        centre = (round(((x - x0) * PPM - 0.5) * 2**sh), round(((y - y0) * PPM - 0.5) * 2**sh))
        cv2.circle(img, centre, round(t.marker / 2 * PPM * 2**sh), 0, -1, cv2.LINE_AA, sh)
    return img, x0, y0


def render(t: TargetSpec, T_cam_target: np.ndarray, *, blur: float = 0.6, noise: float = 1.5, rng: int = 0,
           camera: CameraModel = CAM, ss: int = 4, background: int = 128, kalibr: bool = False) -> np.ndarray:
    """8-bit grey image of target ``t`` at pose ``T_cam_target`` through the undistorted pinhole ``camera``."""
    tex, x0, y0 = target_texture(t, margin_m=max(t.square, t.marker) * 0.6, kalibr=kalibr)
    # texture pixel centre (i, j) <-> target point (x0 + (i + 0.5) / PPM, y0 + (j + 0.5) / PPM)
    A = np.array([[1 / PPM, 0, x0 + 0.5 / PPM], [0, 1 / PPM, y0 + 0.5 / PPM], [0, 0, 1]])
    K = camera.K
    # supersampled camera: pixel centre u of the final image <-> ss * (u + 0.5) - 0.5 in the big one
    Kb = np.array([[ss * K[0, 0], ss * K[0, 1], ss * (K[0, 2] + 0.5) - 0.5],
                   [0, ss * K[1, 1], ss * (K[1, 2] + 0.5) - 0.5], [0, 0, 1]])
    H = Kb @ np.column_stack([T_cam_target[:3, 0], T_cam_target[:3, 1], T_cam_target[:3, 3]]) @ A
    big = cv2.warpPerspective(tex, H, (camera.width * ss, camera.height * ss), flags=cv2.INTER_LINEAR,
                              borderValue=background)
    img = cv2.resize(big, (camera.width, camera.height), interpolation=cv2.INTER_AREA).astype(np.float64)
    if blur > 0:
        img = cv2.GaussianBlur(img, (0, 0), blur)
    if noise > 0:
        img = img + np.random.default_rng(rng).normal(0.0, noise, img.shape)
    return np.clip(np.round(img), 0, 255).astype(np.uint8)


def pose(t: TargetSpec, distance: float, tilt_x: float = 0.0, tilt_y: float = 0.0, roll: float = 0.0,
         offset: tuple[float, float] = (0.0, 0.0)) -> np.ndarray:
    """T_cam_target with the target centre at (offset, distance) m, rotated by the angles (degrees)."""
    x0, y0, x1, y1 = t.extent()
    centre = np.array([(x0 + x1) / 2, (y0 + y1) / 2, 0.0])
    R = Rotation.from_euler("zyx", [roll, tilt_y, tilt_x], degrees=True).as_matrix()
    return make_transform(R, np.array([offset[0], offset[1], distance]) - R @ centre)


def truth_uv(t: TargetSpec, T: np.ndarray, camera: CameraModel = CAM) -> np.ndarray:
    return camera.project(transform_points(T, t.object_points()))


def errors_px(det: Detection, t: TargetSpec, T: np.ndarray) -> np.ndarray:
    return np.linalg.norm(det.uv - truth_uv(t, T)[det.point_ids], axis=1)


def rms(e: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(e))))


# ----------------------------------------------------------------------------------------------------------------
# targets under test
# ----------------------------------------------------------------------------------------------------------------
CHESS = TargetSpec("chessboard", cols=9, rows=6, square=0.025)
CHESS_EVEN = TargetSpec("chessboard", cols=8, rows=6, square=0.025)
CHARUCO = TargetSpec("charuco", cols=5, rows=7, square=0.03, marker=0.022, dictionary="DICT_6X6_250")
CHARUCO_LEGACY = TargetSpec("charuco", cols=6, rows=6, square=0.03, marker=0.022, dictionary="DICT_5X5_100",
                            legacy=True)
GRID = TargetSpec("apriltag_grid", cols=4, rows=3, marker=0.03, spacing=0.3, dictionary="tag36h11", first_id=4)
TAG = TargetSpec("apriltag", marker=0.06, tag_id=7, dictionary="tag36h11")
ARUCO = TargetSpec("apriltag", marker=0.05, tag_id=3, dictionary="DICT_4X4_50")
CIRCLES = TargetSpec("circles", cols=7, rows=5, square=0.03, marker=0.015)
ACIRCLES = TargetSpec("circles", cols=4, rows=11, square=0.015, marker=0.012, asymmetric=True)

# (target, distance range m, corner RMS bound px). The bounds are about 2x what was measured (see the report).
CASES = {
    "chessboard": (CHESS, (0.4, 0.55), 0.08),
    "chessboard_even": (CHESS_EVEN, (0.4, 0.55), 0.08),
    "charuco": (CHARUCO, (0.4, 0.55), 0.10),
    "charuco_legacy": (CHARUCO_LEGACY, (0.45, 0.6), 0.10),
    "apriltag_grid": (GRID, (0.3, 0.45), 0.12),
    "apriltag": (TAG, (0.3, 0.45), 0.12),
    "aruco": (ARUCO, (0.3, 0.45), 0.12),
    "circles": (CIRCLES, (0.4, 0.55), 0.15),
    "circles_asymmetric": (ACIRCLES, (0.4, 0.55), 0.15),
}


def _random_poses(t: TargetSpec, dist: tuple[float, float], n: int, seed: int) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    return [
        pose(t, rng.uniform(*dist), rng.uniform(-35, 35), rng.uniform(-35, 35), rng.uniform(-180, 180),
             tuple(rng.uniform(-0.02, 0.02, 2)))
        for _ in range(n)
    ]


# ----------------------------------------------------------------------------------------------------------------
# the helper itself
# ----------------------------------------------------------------------------------------------------------------
def test_renderer_puts_a_square_where_the_camera_model_projects_it() -> None:
    """Independent check of the test images: the dark-pixel centroid of one square = projection of its centre."""
    t = CHESS
    T = pose(t, 0.5)  # frontal: the image of a square's centre is the centroid of its image
    img = render(t, T, blur=0.0, noise=0.0).astype(np.float64)
    centre = np.array([[4.5 * t.square, 2.5 * t.square, 0.0]])  # the dark square right of inner corner (4, 2)
    u, v = CAM.project(transform_points(T, centre))[0]
    half = 0.5 * t.square * 800 / 0.5  # half a square in pixels (20)
    # A window 1.5 px wider than the square on each side: whole square, symmetric, touching no other dark square
    # but at its four corners, symmetrically. (Pixel centres at half-integers from the square centre.)
    uu, vv = np.meshgrid(np.arange(img.shape[1]), np.arange(img.shape[0]))
    win = (np.abs(uu - u) < half + 2.0) & (np.abs(vv - v) < half + 2.0)
    dark = np.where(win, 255.0 - img, 0.0)
    cu, cv_ = (dark * uu).sum() / dark.sum(), (dark * vv).sum() / dark.sum()
    assert dark.sum() > 0.9 * 255 * (2 * half) ** 2
    assert abs(cu - u) < 0.02 and abs(cv_ - v) < 0.02


# ----------------------------------------------------------------------------------------------------------------
# accuracy and id mapping, every target type
# ----------------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("case", list(CASES))
def test_detection_matches_ground_truth(case: str) -> None:
    t, dist, rms_bound = CASES[case]
    all_err = []
    group = ambiguous_relabellings(t)
    for k, T in enumerate(_random_poses(t, dist, 3, seed=zlib.crc32(case.encode()) % 1000)):
        img = render(t, T, blur=0.5 + 0.2 * k, noise=1.5, rng=k)
        det = detect_target(img, t, name=f"{case}-{k}")
        assert det.ok, det.reason
        assert det.image_size == (640, 480)
        assert np.all(np.diff(det.point_ids) > 0)
        if t.type in ("chessboard", "circles"):
            assert det.n_points == t.n_points
        if t.type in ("apriltag", "apriltag_grid"):
            assert det.n_points % 4 == 0
        # A symmetric grid may come back rotated by one of its symmetries (resolve_flips settles that across
        # views); never mirrored and never any other order.
        best = min((relabel(det, p) for p in group), key=lambda d: errors_px(d, t, T).max())
        if len(group) == 1:
            assert best is not None and np.array_equal(best.point_ids, det.point_ids)
            best = det
        e = errors_px(best, t, T)
        assert e.max() < 0.3, f"{case} view {k}: max corner error {e.max():.3f} px"
        all_err.append(e)
    e = np.concatenate(all_err)
    assert rms(e) < rms_bound, f"{case}: corner RMS {rms(e):.3f} px"


@pytest.mark.parametrize("roll", [0.0, 45.0, 90.0, 180.0, 270.0])
def test_chessboard_with_one_odd_side_gets_the_same_order_at_every_roll(roll: float) -> None:
    T = pose(CHESS, 0.45, 20.0, -15.0, roll)
    det = detect_target(render(CHESS, T), CHESS)
    assert det.ok, det.reason
    assert errors_px(det, CHESS, T).max() < 0.3  # identity labelling, no flip allowed for a 9x6 board


def test_canonical_order_undoes_both_opencv_conventions_and_mirrors() -> None:
    T = pose(CHESS, 0.45, 15.0, 10.0, 30.0)
    img = render(CHESS, T, noise=0.0)
    uv = truth_uv(CHESS, T)
    grid = uv.reshape(CHESS.rows, CHESS.cols, 2)
    for name, order in {
        "identity": uv,
        "rotated 180 (the SB detector's order)": uv[::-1],
        "mirrored left-right": grid[:, ::-1].reshape(-1, 2),
        "mirrored up-down": grid[::-1].reshape(-1, 2),
    }.items():
        fixed, why = canonical_order(order, CHESS, img)
        assert why == "", name
        np.testing.assert_allclose(fixed, uv, atol=1e-12, err_msg=name)


def test_chessboard_subpixel_refinement_accuracy() -> None:
    """cornerSubPix after the detector: measured 0.13 px RMS for findChessboardCornersSB alone vs 0.035 px."""
    errs, raw = [], []
    for k, T in enumerate(_random_poses(CHESS, (0.45, 0.6), 5, seed=11)):
        img = render(CHESS, T, blur=0.5 + 0.1 * k, noise=2.0, rng=k)
        det = detect_target(img, CHESS)
        assert det.ok, det.reason
        errs.append(errors_px(det, CHESS, T))
        found, c = cv2.findChessboardCornersSB(img, (9, 6), flags=cv2.CALIB_CB_NORMALIZE_IMAGE)
        if found:
            fixed, _ = canonical_order(c.reshape(-1, 2).astype(float), CHESS, img)
            raw.append(np.linalg.norm(fixed - truth_uv(CHESS, T), axis=1))
    ours = rms(np.concatenate(errs))
    print(f"chessboard corner RMS: detect_target {ours:.3f} px, findChessboardCornersSB alone "
          f"{rms(np.concatenate(raw)):.3f} px")
    assert ours < 0.06


def test_tag_edge_refinement_accuracy() -> None:
    """Edge-line refinement of tag corners vs the cv2.aruco refinements (biased on outer tag corners)."""
    ours, theirs = [], {}
    # (CORNER_REFINE_APRILTAG, measured once: 0.65 px RMS, 100 ms per image; left out to keep the test short.)
    methods = {"none": cv2.aruco.CORNER_REFINE_NONE, "subpix": cv2.aruco.CORNER_REFINE_SUBPIX}
    for k, T in enumerate(_random_poses(TAG, (0.3, 0.5), 6, seed=5)):
        img = render(TAG, T, blur=0.4 + 0.1 * k, noise=2.0, rng=k)
        truth = truth_uv(TAG, T)
        det = detect_target(img, TAG)
        assert det.ok, det.reason
        ours.append(errors_px(det, TAG, T))
        for name, method in methods.items():
            params = cv2.aruco.DetectorParameters()
            params.cornerRefinementMethod = method
            corners, _, _ = cv2.aruco.ArucoDetector(_dictionary("tag36h11"), params).detectMarkers(img)
            theirs.setdefault(name, []).append(np.linalg.norm(corners[0].reshape(4, 2) - truth, axis=1))
    ours_rms = rms(np.concatenate(ours))
    print(f"tag corner RMS: edge refinement {ours_rms:.3f} px; "
          + ", ".join(f"cv2 {n} {rms(np.concatenate(v)):.3f} px" for n, v in theirs.items()))
    assert ours_rms < 0.08


def test_refine_quad_edges_recovers_from_a_displaced_estimate() -> None:
    T = pose(TAG, 0.35, 25.0, -10.0, 30.0)
    img = render(TAG, T, noise=1.0)
    truth = truth_uv(TAG, T)
    rng = np.random.default_rng(0)
    start = truth + rng.uniform(-0.8, 0.8, truth.shape)
    refined = refine_quad_edges(img, start, cells=8)
    assert refined is not None
    assert np.linalg.norm(refined - truth, axis=1).max() < 0.15


def test_refine_quads_edges_keeps_the_tags_it_can_refine() -> None:
    """One image's tags are refined together; a tag that cannot be (sides under 4 px) gives None without disturbing
    the others, which come out exactly as refined alone."""
    T = pose(TAG, 0.35, 25.0, -10.0, 30.0)
    img = render(TAG, T, noise=1.0)
    truth = truth_uv(TAG, T)
    start = truth + np.random.default_rng(0).uniform(-0.8, 0.8, truth.shape)
    tiny = start[:1] + np.array([[0, 0], [2, 0], [2, 2], [0, 2]])  # sides under 4 px
    out = refine_quads_edges(img, np.stack([tiny, start, tiny]), cells=8)
    assert out[0] is None and out[2] is None
    np.testing.assert_array_equal(out[1], refine_quad_edges(img, start, cells=8))
    assert refine_quads_edges(img, np.zeros((0, 4, 2)), cells=8) == []


def test_refine_quad_edges_needs_an_edge_under_every_side() -> None:
    """A quad over a plain (noisy) surface has no dark-to-light step to fit and gives None; the same tag at a tenth
    of the contrast (a dim image) is still refined."""
    T = pose(TAG, 0.35, 25.0, -10.0, 30.0)
    truth = truth_uv(TAG, T)
    start = truth + np.random.default_rng(0).uniform(-0.8, 0.8, truth.shape)
    flat = np.clip(np.random.default_rng(1).normal(128.0, 2.0, (480, 640)), 0, 255).astype(np.uint8)
    assert refine_quad_edges(flat, start, cells=8) is None
    img = render(TAG, T, noise=1.0).astype(float)
    dim = np.clip(100.0 + 0.1 * img, 0, 255).astype(np.uint8)  # a step of about 22 grey levels
    refined = refine_quad_edges(dim, start, cells=8)
    assert refined is not None
    assert np.linalg.norm(refined - truth, axis=1).max() < 0.3


def test_large_image_is_searched_reduced_and_refined_at_full_resolution() -> None:
    cam = CameraModel(K=np.array([[3200.0, 0, 1299.5], [0, 3200.0, 974.5], [0, 0, 1]]), width=2600, height=1950)
    T = pose(CHESS, 0.6, 20.0, 15.0, 10.0)
    img = render(CHESS, T, camera=cam, ss=2, blur=1.2)
    det = detect_target(img, CHESS)
    assert det.ok, det.reason
    e = np.linalg.norm(det.uv - truth_uv(CHESS, T, cam), axis=1)
    assert e.max() < 0.3


def _sb_image_sizes(monkeypatch) -> list[tuple[int, int]]:
    """Record the (width, height) of every image ``findChessboardCornersSB`` is called on."""
    sizes: list[tuple[int, int]] = []
    real = cv2.findChessboardCornersSB

    def spy(image, *args, **kwargs):
        sizes.append((image.shape[1], image.shape[0]))
        return real(image, *args, **kwargs)

    monkeypatch.setattr(cv2, "findChessboardCornersSB", spy)
    return sizes


def test_half_resolution_search_is_as_accurate_as_the_full_one(monkeypatch) -> None:
    """640 x 480 boards are searched at 320 x 240 and refined at full resolution: against the true corners, the
    error is the full-resolution search's (cornerSubPix converges to the same saddle point from either start)."""
    from handeyecal.detect.detectors import _detect_chessboard

    sizes = _sb_image_sizes(monkeypatch)
    err = {True: [], False: []}
    diff = []
    for k, T in enumerate(_random_poses(CHESS, (0.45, 0.6), 8, seed=23)):
        img = render(CHESS, T, blur=0.5 + 0.1 * (k % 4), noise=2.0, rng=100 + k)
        sizes.clear()
        fast = _detect_chessboard(img, CHESS, "fast")
        assert sizes[0] == (320, 240)  # the reduced search ran first ...
        assert fast.ok and len(sizes) == 1, fast.reason  # ... and found the board
        full = _detect_chessboard(img, CHESS, "full", reduced=False)
        assert full.ok and sizes[1:] == [(640, 480)], full.reason
        err[True].append(errors_px(fast, CHESS, T))
        err[False].append(errors_px(full, CHESS, T))
        diff.append(np.linalg.norm(fast.uv - full.uv, axis=1))
    e_fast, e_full, d = (np.concatenate(x) for x in (err[True], err[False], diff))
    print(f"corner RMS vs truth: half-resolution search {rms(e_fast):.4f} px, full {rms(e_full):.4f} px; "
          f"|fast - full| median {np.median(d):.2e} max {d.max():.2e} px")
    # the same refinement from a start < 0.3 px away: the two corner sets agree far below the corner noise
    # (0.035 px RMS), so the errors against the truth agree too
    assert d.max() < 0.01
    assert abs(rms(e_fast) - rms(e_full)) < 0.002
    assert rms(e_fast) < 0.06


def test_reduced_search_falls_back_to_full_resolution(monkeypatch) -> None:
    """A board the half-resolution search misses (or places badly) is searched again at full resolution: the views
    found never drop."""
    from handeyecal.detect import detectors as D

    T = pose(CHESS, 0.5, 20.0, -10.0, 5.0)
    img = render(CHESS, T, rng=7)
    real = cv2.findChessboardCornersSB
    full = D._detect_chessboard(img, CHESS, "full", reduced=False)
    assert full.ok
    # 1. the reduced search finds nothing
    monkeypatch.setattr(cv2, "findChessboardCornersSB",
                        lambda im, *a, **k: (False, None) if im.shape[1] < 640 else real(im, *a, **k))
    det = D._detect_chessboard(img, CHESS, "x")
    assert det.ok and det.detector == "findChessboardCornersSB"
    np.testing.assert_allclose(det.uv, full.uv, atol=1e-9)
    # 2. a start up to 1 px (full resolution) off converges to the same corners: the refinement, not the reduced
    # search, sets the accuracy
    rng = np.random.default_rng(3)

    def jittered(im, *a, **k):
        found, c = real(im, *a, **k)
        if im.shape[1] < 640 and found:
            c = c + rng.uniform(-0.5, 0.5, c.shape).astype(np.float32)  # half-resolution px: up to 1 px full
        return found, c

    monkeypatch.setattr(cv2, "findChessboardCornersSB", jittered)
    det = D._detect_chessboard(img, CHESS, "x")
    assert det.ok
    np.testing.assert_allclose(det.uv, full.uv, atol=0.01)
    # 2b. a refinement that slid more than _MAX_REFINE_SHIFT of the spacing (to a neighbouring feature) is not
    # trusted: the full-resolution search decides
    monkeypatch.setattr(cv2, "findChessboardCornersSB", real)
    real_subpix, calls = D._subpix, []

    def sliding(gray, uv, spacing):
        calls.append(len(calls))
        out = real_subpix(gray, uv, spacing)
        return out + [0.3 * spacing, 0.0] if len(calls) == 1 else out

    monkeypatch.setattr(D, "_subpix", sliding)
    det = D._detect_chessboard(img, CHESS, "x")
    assert det.ok and len(calls) == 2
    np.testing.assert_allclose(det.uv, full.uv, atol=1e-9)
    monkeypatch.setattr(D, "_subpix", real_subpix)
    # 3. squares too small for the half-resolution search (about 5 px at full resolution): found at full
    monkeypatch.setattr(cv2, "findChessboardCornersSB", real)
    sizes = _sb_image_sizes(monkeypatch)
    T_far = pose(CHESS, 3.6, 10.0, 5.0, 0.0)
    far = render(CHESS, T_far, blur=0.4, noise=0.5, rng=8)
    det_far = D._detect_chessboard(far, CHESS, "far")
    det_far_full = D._detect_chessboard(far, CHESS, "far", reduced=False)
    assert det_far_full.ok, det_far_full.reason
    assert det_far.ok and sizes[0] == (320, 240) and (640, 480) in sizes
    np.testing.assert_allclose(det_far.uv, det_far_full.uv, atol=1e-9)


def test_colour_and_16_bit_images_are_accepted() -> None:
    T = pose(CHESS, 0.45, 20.0)
    grey = render(CHESS, T)
    for img in (cv2.cvtColor(grey, cv2.COLOR_GRAY2BGR), grey.astype(np.uint16) * 257):
        det = detect_target(img, CHESS)
        assert det.ok and errors_px(det, CHESS, T).max() < 0.3
    with pytest.raises(InvalidInputError, match="shape"):
        detect_target(np.zeros(100, np.uint8), CHESS)


# ----------------------------------------------------------------------------------------------------------------
# failures say why
# ----------------------------------------------------------------------------------------------------------------
def test_chessboard_not_found_names_the_inner_corner_count() -> None:
    det = detect_target(np.full((480, 640), 128, np.uint8), CHESS, name="blank.png")
    assert not det.ok and det.image == "blank.png" and det.n_points == 0
    assert "no chessboard 9x6 found" in det.reason
    assert "a board of 10x7 squares has 9x6 inner corners" in det.reason
    wrong = TargetSpec("chessboard", cols=8, rows=6, square=0.025)
    det = detect_target(render(CHESS, pose(CHESS, 0.45, 20.0)), wrong)
    assert not det.ok and "no chessboard 8x6 found" in det.reason


def test_charuco_with_too_few_corners() -> None:
    T = pose(CHARUCO, 0.45, 15.0)
    img = render(CHARUCO, T, noise=0.0)
    uv = truth_uv(CHARUCO, T)
    # Cover everything but the top-left corner of the board: a couple of markers and few inner corners remain.
    keep = uv[0] + 1.6 * (uv[1] - uv[0]) + 1.6 * (uv[CHARUCO.cols - 1] - uv[0])
    mask = np.full(img.shape, 128, np.uint8)
    x0, y0 = np.floor(np.min([uv[0] - 2.2 * (uv[1] - uv[0]) - 2.2 * (uv[4] - uv[0]), keep], axis=0)).astype(int)
    x1, y1 = np.ceil(keep).astype(int)
    mask[max(y0, 0) : y1, max(x0, 0) : x1] = img[max(y0, 0) : y1, max(x0, 0) : x1]
    det = detect_target(mask, CHARUCO)
    assert not det.ok
    assert "ChArUco corners (need >= 4)" in det.reason and det.reason.startswith("only ")


def test_charuco_legacy_mismatch_is_explained() -> None:
    modern = TargetSpec("charuco", cols=6, rows=6, square=0.03, marker=0.022, dictionary="DICT_5X5_100")
    img = render(CHARUCO_LEGACY, pose(CHARUCO_LEGACY, 0.5, 15.0), noise=0.0)
    det = detect_target(img, modern)
    assert not det.ok
    assert "set target.legacy to true" in det.reason


def test_charuco_wrong_dictionary() -> None:
    img = render(CHARUCO, pose(CHARUCO, 0.45, 15.0))
    wrong = TargetSpec("charuco", cols=5, rows=7, square=0.03, marker=0.022, dictionary="DICT_4X4_50")
    det = detect_target(img, wrong)
    assert not det.ok and "DICT_4X4_50" in det.reason


def test_single_tag_uses_the_configured_id_and_says_what_it_saw() -> None:
    img = render(TAG, pose(TAG, 0.35, 10.0))
    other = TargetSpec("apriltag", marker=0.06, tag_id=3, dictionary="tag36h11")
    det = detect_target(img, other)
    assert not det.ok and "tag 3 (tag36h11) not found" in det.reason and "[7]" in det.reason
    # the configured tag twice: refused rather than guessed
    det = detect_target(np.hstack([img, img]), TAG)
    assert not det.ok and "tag 7 seen 2 times" in det.reason
    # several tags in view: only the configured one is used
    tag3 = cv2.aruco.generateImageMarker(_dictionary("tag36h11"), 3, 120, 1)
    scene = img.copy()
    scene[20:140, 500:620] = tag3
    det = detect_target(scene, TAG)
    assert det.ok and det.n_points == 4
    assert errors_px(det, TAG, pose(TAG, 0.35, 10.0)).max() < 0.3


def test_apriltag_grid_outside_ids_and_partial_view() -> None:
    T = pose(GRID, 0.35, 20.0)
    img = render(GRID, T)
    shifted = TargetSpec("apriltag_grid", cols=4, rows=3, marker=0.03, spacing=0.3, dictionary="tag36h11",
                         first_id=100)
    det = detect_target(img, shifted)
    assert not det.ok and "none of the grid's ids 100..111" in det.reason
    half = img.copy()
    half[:, 330:] = 128  # about half the tags hidden
    det = detect_target(half, GRID)
    assert det.ok and 4 <= det.n_points < GRID.n_points
    assert errors_px(det, GRID, T).max() < 0.3


def test_kalibr_aprilgrid_with_corner_squares() -> None:
    """Kalibr's AprilGrid has black squares touching the tag corners; cv2.aruco then puts those corners ~3 px out,
    and the edge refinement must bring them back."""
    T = pose(GRID, 0.35, 20.0, 10.0, 5.0)
    det = detect_target(render(GRID, T, kalibr=True), GRID)
    assert det.ok and det.n_points == GRID.n_points
    assert errors_px(det, GRID, T).max() < 0.1


def test_asymmetric_circle_grid_with_even_rows_is_refused() -> None:
    # refused when the target is described, before any image is read
    with pytest.raises(ConfigError, match="rows must be odd, got 10"):
        TargetSpec("circles", cols=4, rows=10, square=0.015, marker=0.012, asymmetric=True)


# ----------------------------------------------------------------------------------------------------------------
# many images: parallel, cached, nothing dropped
# ----------------------------------------------------------------------------------------------------------------
def _write_views(tmp_path, n: int) -> tuple[list[str], list[np.ndarray]]:
    paths, poses = [], []
    for k, T in enumerate(_random_poses(CHESS, (0.4, 0.55), n, seed=3)):
        p = tmp_path / f"view_{k}.png"
        cv2.imwrite(str(p), render(CHESS, T, rng=k))
        paths.append(str(p))
        poses.append(T)
    return paths, poses


def test_detect_images_serial_and_cached(tmp_path, monkeypatch) -> None:
    paths, poses = _write_views(tmp_path, 3)
    bad = tmp_path / "corrupt.png"
    bad.write_bytes(b"not an image")
    paths_all = [paths[0], str(bad), paths[1], str(tmp_path / "missing.png"), paths[2]]
    cache = tmp_path / "cache"
    dets = detect_images(paths_all, CHESS, workers=1, progress=False, cache_dir=cache)
    assert [d.image for d in dets] == paths_all
    assert [d.ok for d in dets] == [True, False, True, False, True]
    assert "image unreadable" in dets[1].reason and "image unreadable" in dets[3].reason
    for d, T in zip([dets[0], dets[2], dets[4]], poses, strict=True):
        assert errors_px(d, CHESS, T).max() < 0.3

    # second run: every readable image is a cache hit, nothing is detected again
    calls = []
    monkeypatch.setattr(batch_module, "detect_file", lambda p, t, c=None: calls.append(p)
                        or pytest.fail("detected again"))
    again = detect_images(paths_all, CHESS, workers=1, progress=False, cache_dir=cache)
    assert calls == []
    for a, b in zip(dets, again, strict=True):
        assert a.ok == b.ok and a.reason == b.reason
        np.testing.assert_array_equal(a.uv, b.uv)
        np.testing.assert_array_equal(a.point_ids, b.point_ids)
    # a copy under another name is a hit too, attributed to the new name
    copy = tmp_path / "copy.png"
    copy.write_bytes(open(paths[1], "rb").read())
    (hit,) = detect_images([copy], CHESS, workers=1, progress=False, cache_dir=cache)
    assert hit.image == str(copy) and np.array_equal(hit.uv, dets[2].uv)
    # another target spec is a miss
    monkeypatch.undo()
    other = TargetSpec("chessboard", cols=9, rows=6, square=0.03)
    calls2 = []
    monkeypatch.setattr(batch_module, "detect_file", lambda p, t, c=None: calls2.append(p) or Detection(p, False, "x"))
    detect_images(paths[:1], other, workers=1, progress=False, cache_dir=cache)
    assert calls2 == paths[:1]
    # the chessboard detector does not use the intrinsics: a hit whatever they are
    detect_images(paths[:1], CHESS, workers=1, progress=False, cache_dir=cache, camera=CAM)
    assert calls2 == paths[:1]


def test_tag_detections_are_cached_per_intrinsics(tmp_path, monkeypatch) -> None:
    img = render(TAG, pose(TAG, 0.5, 0.3, -0.2))
    path = tmp_path / "tag.png"
    cv2.imwrite(str(path), img)
    cache = tmp_path / "cache"
    first = detect_images([path], TAG, workers=1, progress=False, cache_dir=cache, camera=CAM)
    assert first[0].ok, first[0].reason
    calls = []
    monkeypatch.setattr(batch_module, "detect_file", lambda p, t, c=None: calls.append(c) or first[0])
    detect_images([path], TAG, workers=1, progress=False, cache_dir=cache, camera=CAM)
    assert calls == []  # same intrinsics: a hit
    detect_images([path], TAG, workers=1, progress=False, cache_dir=cache)
    assert calls == [None]  # without intrinsics the corners differ: detected again


def test_detect_images_parallel_matches_serial(tmp_path) -> None:
    paths, _ = _write_views(tmp_path, 4)
    t0 = time.perf_counter()
    par = detect_images(paths, CHESS, workers=2, progress=False)
    elapsed = time.perf_counter() - t0
    ser = detect_images(paths, CHESS, workers=1, progress=False)
    assert [d.image for d in par] == paths
    for a, b in zip(par, ser, strict=True):
        assert a.ok and b.ok
        np.testing.assert_array_equal(a.uv, b.uv)
    assert elapsed < 60
    with pytest.raises(InvalidInputError, match="workers"):
        detect_images(paths, CHESS, workers=0)


# ----------------------------------------------------------------------------------------------------------------
# symmetric boards: one order across views
# ----------------------------------------------------------------------------------------------------------------
def _eye_in_hand_views(t: TargetSpec, rolls: list[float], seed: int) -> tuple[list[np.ndarray], np.ndarray]:
    """T_cam_target per view and the matching T_base_ee for a fixed T_ee_cam and T_base_target."""
    rng = np.random.default_rng(seed)
    T_ee_cam = make_transform(Rotation.from_rotvec([0.1, -0.2, 1.5]).as_matrix(), [0.05, -0.03, 0.04])
    T_base_target = make_transform(Rotation.from_rotvec([3.1, 0.05, 0.0]).as_matrix(), [0.5, 0.1, 0.0])
    T_ct = [pose(t, rng.uniform(0.35, 0.5), rng.uniform(-25, 25), rng.uniform(-25, 25), r) for r in rolls]
    T_base_ee = np.array([T_base_target @ invert(T) @ invert(T_ee_cam) for T in T_ct])
    return T_ct, T_base_ee


def _synthetic_detection(t: TargetSpec, T: np.ndarray, flipped: bool, noise: float, rng) -> Detection:
    uv = truth_uv(t, T) + rng.normal(0.0, noise, (t.n_points, 2))
    det = Detection("view", True, "", np.arange(t.n_points), uv, (640, 480))
    return relabel(det, ambiguous_relabellings(t)[1]) if flipped else det


def _flip_state(det: Detection, t: TargetSpec, T: np.ndarray) -> int:
    """Which relabelling of the truth the detection is (index into ambiguous_relabellings)."""
    errs = [errors_px(relabel(det, p), t, T).max() for p in ambiguous_relabellings(t)]
    assert min(errs) < 0.5
    return int(np.argmin(errs))


def test_resolve_flips_with_robot_poses_handles_any_camera_roll() -> None:
    t = CHESS_EVEN
    assert len(ambiguous_relabellings(t)) == 2
    rolls = [0, 15, 160, -170, 95, 30, -100, 5]
    flipped = [False, True, False, True, True, False, False, True]
    T_ct, T_base_ee = _eye_in_hand_views(t, rolls, seed=1)
    rng = np.random.default_rng(2)
    dets = [_synthetic_detection(t, T, f, 0.1, rng) for T, f in zip(T_ct, flipped, strict=True)]
    fixed = resolve_flips(dets, t, camera=CAM, T_base_ee=T_base_ee)
    assert all(d.ok for d in fixed)
    states = {_flip_state(d, t, T) for d, T in zip(fixed, T_ct, strict=True)}
    assert len(states) == 1
    # the image-only heuristic cannot do this and says so for the views rolled far from the others
    image_only = resolve_flips(dets, t)
    failed = [i for i, d in enumerate(image_only) if not d.ok]
    assert failed and all("board flipped 180 deg relative to the other views could not be resolved"
                          in image_only[i].reason for i in failed)


def test_resolve_flips_with_robot_poses_eye_to_hand() -> None:
    """Target on the flange, camera fixed: the same rotation-angle test applies (angles are setup-independent)."""
    t = CIRCLES
    rng = np.random.default_rng(8)
    T_base_cam = make_transform(Rotation.from_rotvec([2.0, -0.5, 0.3]).as_matrix(), [0.9, -0.1, 0.5])
    T_ee_target = make_transform(Rotation.from_rotvec([0.0, 0.2, 1.2]).as_matrix(), [0.02, 0.0, 0.06])
    rolls = [0, 120, -150, 40, 170, -60, 90]
    T_ct = [pose(t, rng.uniform(0.4, 0.5), rng.uniform(-25, 25), rng.uniform(-25, 25), r) for r in rolls]
    T_base_ee = np.array([T_base_cam @ T @ invert(T_ee_target) for T in T_ct])
    flipped = [True, False, False, True, True, False, True]
    dets = [_synthetic_detection(t, T, f, 0.1, rng) for T, f in zip(T_ct, flipped, strict=True)]
    fixed = resolve_flips(dets, t, camera=CAM, T_base_ee=T_base_ee)
    assert all(d.ok for d in fixed)
    assert len({_flip_state(d, t, T) for d, T in zip(fixed, T_ct, strict=True)}) == 1


def test_resolve_flips_image_only_for_small_rolls() -> None:
    t = CIRCLES
    rolls = [0, 20, -25, 10, 35, -5]
    flipped = [True, False, True, True, False, False]
    T_ct, _ = _eye_in_hand_views(t, rolls, seed=4)
    rng = np.random.default_rng(5)
    dets = [_synthetic_detection(t, T, f, 0.1, rng) for T, f in zip(T_ct, flipped, strict=True)]
    dets.insert(2, Detection("missing.png", False, "no circle grid found"))
    fixed = resolve_flips(dets, t)
    assert fixed[2] is dets[2]
    kept = [d for i, d in enumerate(fixed) if i != 2]
    assert all(d.ok for d in kept)
    assert len({_flip_state(d, t, T) for d, T in zip(kept, T_ct, strict=True)}) == 1


def test_resolve_flips_on_rendered_symmetric_board() -> None:
    """An 8x6 board rendered at opposite rolls: OpenCV's order follows the image, so half the views are flipped."""
    t = CHESS_EVEN
    rolls = [0, 10, 175, 185, -8, 170]
    T_ct, T_base_ee = _eye_in_hand_views(t, rolls, seed=7)
    dets = [detect_target(render(t, T, rng=k), t) for k, T in enumerate(T_ct)]
    assert all(d.ok for d in dets), [d.reason for d in dets]
    fixed = resolve_flips(dets, t, camera=CAM, T_base_ee=T_base_ee)
    assert all(d.ok for d in fixed)
    assert len({_flip_state(d, t, T) for d, T in zip(fixed, T_ct, strict=True)}) == 1


def test_resolve_flips_leaves_unambiguous_targets_alone() -> None:
    T_ct, T_base_ee = _eye_in_hand_views(CHESS, [0, 90, 180], seed=0)
    rng = np.random.default_rng(0)
    dets = [_synthetic_detection(CHESS, T, False, 0.0, rng) for T in T_ct]
    out = resolve_flips(dets, CHESS, camera=CAM, T_base_ee=T_base_ee)
    assert all(a is b for a, b in zip(out, dets, strict=True))
    with pytest.raises(InvalidInputError, match="both camera and T_base_ee"):
        resolve_flips([_synthetic_detection(CHESS_EVEN, T, False, 0.0, rng) for T in T_ct], CHESS_EVEN,
                      camera=CAM)
