"""The image simulator against its ground truth.

Textures are checked against OpenCV's own board images and against the point layouts of ``handeyecal.targets``;
the box filter against exact area integrals; the ray grid against ``CameraModel.rays``; rendered images against
the projections of the target points, through the pipeline's detector (``handeyecal.detect.detect_target``) for
every target type. Where the detector is the limit, a second test shows the renderer itself is exact.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from handeyecal import InvalidInputError
from handeyecal.camera import CameraModel
from handeyecal.detect import detect_target
from handeyecal.se3 import make_transform, so3_exp, transform_points
from handeyecal.simulate.dataset import (
    _default_distances,
    _target_center,
    _view_is_good,
    default_camera,
    default_target,
)
from handeyecal.simulate.poses import make_scene
from handeyecal.simulate.render import ImageModel, Renderer, make_background, ray_grid, render_reflectance
from handeyecal.simulate.texture import aruco_dictionary, make_texture
from handeyecal.targets import TargetSpec

K = np.array([[1000.0, 0.0, 652.3], [0.0, 1000.8, 471.6], [0.0, 0.0, 1.0]])
CAM = CameraModel(K, np.array([-0.2, 0.08, 0.001, -0.0005, 0.0]), 1280, 960)
CAM_UNDISTORTED = CameraModel(K, np.zeros(5), 1280, 960)
#: What simulated datasets use: 1280 x 960, a 6-8 mm lens's modest distortion (k1 = -0.12).
CAM_DATASET = default_camera()
FISHEYE = CameraModel(np.array([[611.0, 0.0, 641.2], [0.0, 611.0, 477.2], [0.0, 0.0, 1.0]]),
                      np.array([0.02, -0.01, 0.003, -0.001]), 1280, 960, model="fisheye")


def rms(e: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum(np.asarray(e) ** 2, axis=-1))))


def good_views(camera: CameraModel, target: TargetSpec, n: int, seed: int = 5) -> np.ndarray:
    """n views (T_cam_target) with the whole target in the image, as the dataset planner keeps them."""
    sc = make_scene("eye_in_hand", 8 * n, rng=seed, distance_m=_default_distances(camera, target),
                    target_center=tuple(_target_center(target)))
    keep = [T for T in sc.T_cam_target
            if _view_is_good(camera, target, T, min_feature_px=12.0, max_view_angle_deg=60.0)]
    assert len(keep) >= n
    return np.stack(keep[:n])


def detection_errors(
    camera: CameraModel, target: TargetSpec, model: ImageModel, n_views: int, use_camera: bool = True
) -> np.ndarray:
    """Detected minus true pixel positions (M, 2) over n_views rendered views, pipeline detector (given the
    intrinsics, as the pipeline does when they are known, unless ``use_camera`` is false)."""
    renderer = Renderer(camera, make_texture(target), model)
    bg = make_background(camera.width, camera.height, "clutter", 1)
    errs = []
    for i, T in enumerate(good_views(camera, target, n_views)):
        det = detect_target(renderer.render(T, rng=i, background=bg), target, camera=camera if use_camera else None)
        assert det.ok, f"view {i}: {det.reason}"
        uv_true = camera.project(transform_points(T, target.object_points()))
        errs.append(np.asarray(det.uv) - uv_true[np.asarray(det.point_ids)])
    return np.concatenate(errs)


# ----------------------------------------------------------------------------------------------------------------
# textures
# ----------------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("legacy", [False, True])
def test_charuco_texture_equals_opencv_generate_image(legacy):
    t = TargetSpec("charuco", cols=5, rows=6, square=0.04, marker=0.03, legacy=legacy)
    img, origin = make_texture(t, margin=0.0).rasterize(800.0)  # 32 px per square, markers 24 px = 8 cells x 3
    board = cv2.aruco.CharucoBoard((5, 6), 0.04, 0.03, aruco_dictionary("DICT_6X6_250"))
    board.setLegacyPattern(legacy)
    ref = board.generateImage((160, 192), marginSize=0, borderBits=1)
    assert origin == (0.0, 0.0)
    np.testing.assert_array_equal(img, ref)


def test_apriltag_grid_texture_equals_opencv_gridboard():
    t = TargetSpec("apriltag_grid", cols=3, rows=2, marker=0.04, spacing=0.25, first_id=0)
    img, _ = make_texture(t, margin=0.0).rasterize(1000.0)  # tags 40 px (5 per cell), gaps 10 px
    board = cv2.aruco.GridBoard((3, 2), 0.04, 0.01, aruco_dictionary("tag36h11"))
    np.testing.assert_array_equal(img, board.generateImage((img.shape[1], img.shape[0]), marginSize=0, borderBits=1))


def test_single_tag_texture_equals_opencv_marker():
    t = TargetSpec("apriltag", marker=0.08, tag_id=7)
    img, origin = make_texture(t, margin=0.0).rasterize(1000.0)
    np.testing.assert_allclose(origin, (-0.04, -0.04))
    ref = cv2.aruco.generateImageMarker(aruco_dictionary("tag36h11"), 7, 80, borderBits=1)
    np.testing.assert_array_equal(img, ref)


@pytest.mark.parametrize("kind", ["chessboard", "charuco"])
def test_checker_corners_lie_exactly_on_object_points(kind):
    t = default_target(kind)
    tex = make_texture(t)
    p = t.object_points()[:, :2]
    eps = 1e-9  # metres: any offset of the texture's edges from the points larger than this shows up
    v = {s: tex.sample(p[:, 0] + s[0] * eps, p[:, 1] + s[1] * eps)[0] for s in [(1, 1), (-1, -1), (1, -1), (-1, 1)]}
    np.testing.assert_array_equal(v[(1, 1)], v[(-1, -1)])
    np.testing.assert_array_equal(v[(1, -1)], v[(-1, 1)])
    np.testing.assert_array_equal(v[(1, 1)], 1.0 - v[(1, -1)])
    if kind == "chessboard":  # OpenCV's printed pattern: the square diagonally outside corner 0 is black
        assert tex.sample(-0.5 * t.square, -0.5 * t.square)[0] == 0.0


@pytest.mark.parametrize("kind", ["apriltag_grid", "apriltag"])
def test_tag_corners_lie_exactly_on_object_points(kind):
    t = default_target(kind)
    tex = make_texture(t)
    quads = t.object_points()[:, :2].reshape(-1, 4, 2)
    inward = np.sign(quads.mean(axis=1, keepdims=True) - quads)  # towards the tag's centre, per corner
    eps = 1e-9
    inside = tex.sample(*(quads + eps * inward).reshape(-1, 2).T)[0]
    outside = tex.sample(*(quads - eps * inward).reshape(-1, 2).T)[0]
    along_x = tex.sample(*(quads + eps * inward * [1, -1]).reshape(-1, 2).T)[0]
    along_y = tex.sample(*(quads + eps * inward * [-1, 1]).reshape(-1, 2).T)[0]
    assert np.all(inside == 0.0)  # the black border starts exactly at the corner
    assert np.all(outside == 1.0) and np.all(along_x == 1.0) and np.all(along_y == 1.0)


@pytest.mark.parametrize("kind", ["circles", "circles_asymmetric"])
def test_circle_centres_and_radii_are_exact(kind):
    t = default_target(kind)
    tex = make_texture(t)
    c = t.object_points()[:, :2]
    r = 0.5 * t.marker
    ang = np.random.default_rng(0).uniform(0, 2 * np.pi, len(c))
    d = np.stack([np.cos(ang), np.sin(ang)], axis=-1)
    assert np.all(tex.sample(*c.T)[0] == 0.0)
    assert np.all(tex.sample(*(c + (r - 1e-9) * d).T)[0] == 0.0)
    assert np.all(tex.sample(*(c + (r + 1e-9) * d).T)[0] == 1.0)


def test_texture_rejects_bad_targets():
    from handeyecal import ConfigError

    with pytest.raises(ConfigError, match="marker id 600 is outside"):
        make_texture(TargetSpec("apriltag", marker=0.05, tag_id=600))
    with pytest.raises(ConfigError, match="must be smaller than the distance"):
        make_texture(TargetSpec("circles", cols=4, rows=3, square=0.02, marker=0.025))
    with pytest.raises(ConfigError, match="dictionary"):
        make_texture(TargetSpec("apriltag", marker=0.05, dictionary="tag99h1"))


# ----------------------------------------------------------------------------------------------------------------
# geometry and filtering
# ----------------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("camera", [CAM, FISHEYE], ids=["radtan", "fisheye"])
def test_ray_grid_equals_camera_rays(camera):
    g = ray_grid(camera)
    assert g.valid.all()
    rng = np.random.default_rng(1)
    u = rng.integers(0, camera.width, 300)
    v = rng.integers(0, camera.height, 300)
    uv = np.stack([u, v], axis=-1).astype(float)
    ref = camera.rays(uv)
    np.testing.assert_allclose(g.x[v, u], ref[:, 0], atol=1e-13)
    np.testing.assert_allclose(g.y[v, u], ref[:, 1], atol=1e-13)
    reproj = camera.project(np.stack([g.x[v, u], g.y[v, u], np.ones(300)], axis=-1))
    np.testing.assert_allclose(reproj, uv, atol=1e-9)
    # derivatives (they only size the pixel footprints): differences of the exact grid, to 0.2 %
    w = v[:50]
    np.testing.assert_allclose(g.x[w, 1] - g.x[w, 0], 0.5 * (g.x_u[w, 0] + g.x_u[w, 1]), rtol=2e-3)
    np.testing.assert_allclose(g.y[1:, 7] - g.y[:-1, 7], 0.5 * (g.y_v[1:, 7] + g.y_v[:-1, 7]), rtol=2e-3)


def test_box_filter_equals_the_exact_pixel_integral_for_a_fronto_parallel_board():
    # An undistorted camera looking straight at the board: a pixel's footprint is an axis-aligned square of side
    # Z / f on the board, and its value must be the exact area integral of the texture over that square.
    f, Z = 800.0, 0.5
    cam = CameraModel(np.array([[f, 0, 99.5], [0, f, 79.5], [0, 0, 1]]), np.zeros(5), 200, 160)
    t = TargetSpec("chessboard", cols=4, rows=3, square=0.0123)
    tex = make_texture(t)
    T = make_transform(np.eye(3), [-0.0217, -0.0141, Z])  # edges at arbitrary sub-pixel positions
    value, cov = render_reflectance(cam, tex, T)
    u, v = np.meshgrid(np.arange(200.0), np.arange(160.0))
    x0 = (u - 0.5 - 99.5) * Z / f + 0.0217
    y0 = (v - 0.5 - 79.5) * Z / f + 0.0141
    side = Z / f
    xe, ye = tex.x_edges, tex.y_edges
    ox = np.clip(np.minimum(x0[..., None] + side, xe[1:]) - np.maximum(x0[..., None], xe[:-1]), 0, None)
    oy = np.clip(np.minimum(y0[..., None] + side, ye[1:]) - np.maximum(y0[..., None], ye[:-1]), 0, None)
    exact = np.einsum("hwi,hwj,ji->hw", ox, oy, tex.cells) / side**2
    exact_cov = ox.sum(-1) * oy.sum(-1) / side**2
    np.testing.assert_allclose(value, exact, atol=2e-6)
    np.testing.assert_allclose(cov, exact_cov, atol=2e-6)
    assert 0.0 < exact.mean() < 1.0


def test_analytic_filter_matches_brute_force_supersampling_under_perspective_and_distortion():
    # Reference: 16 x 16 point samples per pixel, each ray from CameraModel.rays, on a patch around a corner seen
    # obliquely through a distorted lens. The analytic filter integrates each straight edge exactly; only the
    # pixels at the corner itself (where two edges meet inside one pixel) are approximated.
    t = default_target("chessboard")
    tex = make_texture(t)
    T = make_transform(so3_exp([0.5, -0.35, 0.6]), [-0.08, -0.05, 0.45])
    corner = CAM.project(transform_points(T, t.object_points()[20:21]))[0]
    n, k = 12, 16
    u = int(round(corner[0])) - n // 2 + np.arange(n)
    v = int(round(corner[1])) - n // 2 + np.arange(n)
    off = (np.arange(k) + 0.5) / k - 0.5
    uu = u[None, :, None, None] + off[None, None, None, :] + 0 * off[None, None, :, None]
    vv = v[:, None, None, None] + off[None, None, :, None] + 0 * off[None, None, None, :]
    rays = CAM.rays(np.stack(np.broadcast_arrays(uu, vv), axis=-1))
    R, tt = T[:3, :3], T[:3, 3]
    lam = (R[:, 2] @ tt) / (rays @ R[:, 2])
    q = np.einsum("ji,...j->...i", R, lam[..., None] * rays - tt)
    ref = tex.sample(q[..., 0], q[..., 1])[0].mean(axis=(2, 3))
    U, V = np.meshgrid(u, v)
    away = np.hypot(U - corner[0], V - corner[1]) > 1.5
    window = (slice(v[0], v[-1] + 1), slice(u[0], u[-1] + 1))
    diff1 = render_reflectance(CAM, tex, T)[0][window] - ref
    diff2 = render_reflectance(CAM, tex, T, supersample=2)[0][window] - ref
    assert ref.min() < 0.05 and ref.max() > 0.95  # the patch does contain the corner
    assert np.abs(diff1[away]).max() < 0.01  # the reference's own 1/16 sampling dominates
    assert np.abs(diff1).max() < 0.1 and abs(float(diff1.mean())) < 2e-3
    assert np.abs(diff2).max() < 0.02


# ----------------------------------------------------------------------------------------------------------------
# rendered images against their truth, through the pipeline's detector
# ----------------------------------------------------------------------------------------------------------------
CLEAN = ImageModel.clean()


@pytest.mark.parametrize("kind", ["chessboard", "charuco", "apriltag_grid", "apriltag"])
def test_clean_renders_detect_within_a_tenth_of_a_pixel(kind):
    err = detection_errors(CAM_DATASET, default_target(kind), CLEAN, 3)
    assert rms(err) < 0.1


@pytest.mark.parametrize("lens", ["pinhole", "fisheye"])
@pytest.mark.parametrize("kind", ["apriltag", "apriltag_grid"])
def test_tag_edges_are_fitted_straight_in_the_undistorted_image(kind, lens):
    """A tag's edges are straight lines on the target, so straight in the undistorted image only: with the
    intrinsics the corners are exact; fitting straight lines in the distorted pixels misplaces a large tag's corners
    (0.4 px through the pinhole lens, k1 = -0.12; 4.6 px through the fisheye) and a grid's smaller tags' less
    (0.04 and 0.24 px)."""
    camera = CAM_DATASET if lens == "pinhole" else FISHEYE
    target = default_target(kind)
    n = 3 if lens == "pinhole" else 2
    with_camera = rms(detection_errors(camera, target, CLEAN, n))
    without = rms(detection_errors(camera, target, CLEAN, n, use_camera=False))
    assert with_camera < 0.03
    assert without > 2 * with_camera


def test_single_tag_is_exact_without_distortion():
    assert rms(detection_errors(CAM_UNDISTORTED, default_target("apriltag"), CLEAN, 3)) < 0.05


def projected_circle_centroids(camera: CameraModel, target: TargetSpec, T: np.ndarray) -> np.ndarray:
    """Area centroids (M, 2) of the projected outlines of a circle grid's discs, pixels (exact polygon moments)."""
    th = np.linspace(0, 2 * np.pi, 4000, endpoint=False)
    out = []
    for c in target.object_points():
        q = camera.project(transform_points(T, c + 0.5 * target.marker * np.stack([np.cos(th), np.sin(th),
                                                                                      0 * th], axis=-1)))
        x, y = q[:, 0], q[:, 1]
        cr = x * np.roll(y, -1) - np.roll(x, -1) * y
        out.append([((x + np.roll(x, -1)) * cr).sum(), ((y + np.roll(y, -1)) * cr).sum()] / (3 * cr.sum()))
    return np.array(out)


def test_circle_blobs_render_at_the_projected_ellipse_centroid():
    # A circle's image is (nearly) an ellipse whose centroid is not the projection of the circle's centre: that
    # perspective (and distortion) bias is physics. The renderer puts each blob's grey-level centroid on the exact
    # area centroid of the projected outline.
    t = default_target("circles")
    T = good_views(CAM, t, 1)[0]
    value, cov = render_reflectance(CAM, make_texture(t), T)
    darkness = (cov - value).astype(np.float64)  # 1 inside a disc, 0 on paper and off the sheet
    errs = []
    for c, centroid in zip(t.object_points(), projected_circle_centroids(CAM, t, T), strict=True):
        uv = CAM.project(transform_points(T, c[None]))[0]
        x0, y0 = np.floor(uv).astype(int) - 25
        w = darkness[y0 : y0 + 51, x0 : x0 + 51]
        yy, xx = np.mgrid[y0 : y0 + 51, x0 : x0 + 51]
        errs.append([(w * xx).sum() / w.sum() - centroid[0], (w * yy).sum() / w.sum() - centroid[1]])
    assert rms(np.array(errs)) < 0.01


@pytest.mark.parametrize("kind", ["circles", "circles_asymmetric"])
def test_circle_grids_detect_at_the_blob_centroid(kind):
    # The pipeline's circle detector finds the blob centroids to 0.01 px on clean renders. Their distance to the
    # true centre projections (the ground truth) is the perspective bias of the views: 0.05-0.25 px here, more than
    # the 0.1 px the other targets reach; a detector would have to correct it from the pose to do better.
    t = default_target(kind)
    renderer = Renderer(CAM_DATASET, make_texture(t), CLEAN)
    to_centroid, to_truth = [], []
    for i, T in enumerate(good_views(CAM_DATASET, t, 3)):
        det = detect_target(renderer.render(T, rng=i), t)
        assert det.ok, det.reason
        ids = np.asarray(det.point_ids)
        to_centroid.append(np.asarray(det.uv) - projected_circle_centroids(CAM_DATASET, t, T)[ids])
        to_truth.append(np.asarray(det.uv) - CAM_DATASET.project(transform_points(T, t.object_points()))[ids])
    assert rms(np.concatenate(to_centroid)) < 0.02
    assert rms(np.concatenate(to_truth)) < 0.3


def test_noisy_renders_stay_sub_pixel():
    for kind in ("chessboard", "charuco"):
        assert rms(detection_errors(CAM_DATASET, default_target(kind), ImageModel(), 2)) < 0.06


def test_fisheye_renders_detect_within_a_tenth_of_a_pixel():
    assert rms(detection_errors(FISHEYE, default_target("chessboard"), CLEAN, 2)) < 0.1


# ----------------------------------------------------------------------------------------------------------------
# photometry
# ----------------------------------------------------------------------------------------------------------------
def test_clean_images_show_paper_ink_and_background_levels():
    t = default_target("chessboard")
    T = make_transform(np.eye(3), [-0.1, -0.06, 0.5])
    img = Renderer(CAM_UNDISTORTED, make_texture(t), CLEAN).render(T, rng=0)
    p = CAM_UNDISTORTED.project(transform_points(T, np.array([[-0.5, -0.5, 0], [0.5, -0.5, 0]]) * t.square))
    assert img[int(round(p[0, 1])), int(round(p[0, 0]))] == round(0.06 * 255)  # black square outside corner 0
    assert img[int(round(p[1, 1])), int(round(p[1, 0]))] == round(0.85 * 255)  # the white one beside it
    assert img[5, 5] == round(0.35 * 255)  # default uniform background


def test_sensor_noise_matches_the_model_and_renders_are_seeded():
    m = ImageModel(exposure=(1.0, 1.0), illumination_gradient=0.0, vignetting=0.0, blur_sigma_px=0.0,
                   full_well=5000.0, read_noise_dn=2.0)
    r = Renderer(CAM, make_texture(default_target("chessboard")), m)
    behind = make_transform(np.eye(3), [0.0, 0.0, -1.0])  # target behind the camera: only background
    a = r.render(behind, rng=3).astype(float)
    I = 0.35
    expected = 255 * np.sqrt(I / 5000.0 + (2.0 / 255) ** 2)
    assert abs(a.mean() - 255 * I) < 0.1
    assert abs(a.std() - np.sqrt(expected**2 + 1 / 12)) < 0.05 * expected  # + 8-bit quantisation
    np.testing.assert_array_equal(r.render(behind, rng=3), a.astype(np.uint8))
    assert not np.array_equal(r.render(behind, rng=4), a.astype(np.uint8))


def test_vignetting_gamma_and_clutter():
    t = default_target("chessboard")
    behind = make_transform(np.eye(3), [0.0, 0.0, -1.0])
    flat = np.full((960, 1280), 0.5, np.float32)
    img = Renderer(CAM, make_texture(t), ImageModel.clean(vignetting=0.3)).render(behind, rng=0, background=flat)
    assert abs(int(img[480, 640]) - 0.5 * 255) <= 1 and abs(int(img[0, 0]) - 0.5 * 0.7 * 255) <= 1
    g = Renderer(CAM, make_texture(t), ImageModel.clean(gamma=2.2)).render(behind, rng=0, background=flat)
    assert abs(int(g[400, 600]) - 255 * 0.5 ** (1 / 2.2)) <= 1
    bg = make_background(640, 480, "clutter", 0)
    assert bg.std() > 0.05 and bg.max() < 0.85  # uneven, never brighter than the paper
    np.testing.assert_array_equal(bg, make_background(640, 480, "clutter", 0))


def test_image_model_validation():
    with pytest.raises(InvalidInputError, match="ink < paper"):
        ImageModel(ink=0.9, paper=0.5)
    with pytest.raises(InvalidInputError, match="background"):
        ImageModel(background="forest")
    with pytest.raises(InvalidInputError, match="image size"):
        ray_grid(CameraModel(K))
