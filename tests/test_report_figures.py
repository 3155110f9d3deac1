"""The report's figures, each drawn from a simulated result whose truth is known: the greyed views are exactly the
excluded ones, the RMS line is the used views' RMS, the limits are the verdict's, the per-corner residuals and the
coverage are the detected corners, the rotation axes are the robot's relative rotations."""

from __future__ import annotations

import numpy as np
import pytest
from matplotlib.colors import to_hex
from scipy.spatial.transform import Rotation

from handeyecal.camera import CameraModel
from handeyecal.diagnose.validation import GOOD_DEG, GOOD_MM, USABLE_DEG, USABLE_MM
from handeyecal.report import figures as F
from handeyecal.report import view_corners
from handeyecal.se3 import transform_points
from handeyecal.targets import TargetSpec

CAMERA = CameraModel(
    K=np.array([[600.0, 0.0, 319.5], [0.0, 600.0, 239.5], [0.0, 0.0, 1.0]]),
    dist=np.zeros(5),
    width=640,
    height=480,
)
TARGET = TargetSpec("chessboard", cols=9, rows=6, square=0.03)
SIGMA_PX = 0.3
EXCLUDED = (2, 5)


def _sim(setup: str = "eye_in_hand", n: int = 9, seed: int = 4) -> tuple[dict, dict, object]:
    """A result.json-shaped dict of a simulated scene, views 2 and 5 excluded with large residuals, and detections
    (true corners + Gaussian noise of SIGMA_PX; view 5's corners moved by 8 px: the reason it was excluded)."""
    from handeyecal.simulate import NoiseModel, simulate_poses

    rng = np.random.default_rng(seed)
    sc = simulate_poses(setup, n, NoiseModel(), rng=seed).scene
    obj = TARGET.object_points()
    views, dets = [], {}
    for i in range(n):
        used = i not in EXCLUDED
        rot, tra = (0.05 + 0.01 * i, 0.4 + 0.1 * i) if used else (3.0 + i, 25.0 + i)
        views.append({
            "index": i, "image": f"img_{i}.png", "used": used, "reason": "" if used else "excluded (test)",
            "n_points": TARGET.n_points, "reprojection_rms_px": SIGMA_PX, "pose_source": f"poses.csv:{i + 2}",
            "T_base_ee": sc.T_base_ee[i].tolist(), "T_cam_target": sc.T_cam_target[i].tolist(),
            "residual_rotation_deg": rot, "residual_translation_mm": tra,
        })
        ids = np.arange(TARGET.n_points) if i % 3 else np.arange(0, TARGET.n_points, 2)  # some partial
        uv = CAMERA.project(transform_points(sc.T_cam_target[i], obj[ids])) + rng.normal(0, SIGMA_PX, (ids.size, 2))
        if i == 5:
            uv += 8.0
        dets[i] = {"point_ids": ids, "uv": uv, "ok": True, "image_size": [640, 480]}
    result = {
        "setup": setup,
        "hand_eye": {"name": sc.X_name, "matrix": sc.X.tolist()},
        "other": {"name": "T_base_target" if setup == "eye_in_hand" else "T_ee_target", "matrix": sc.Y.tolist()},
        "frames": {"base": "base_link", "ee": "tool0", "camera": "cam", "target": "board"},
        "views": views,
        "intrinsics": CAMERA.to_dict(),
        "target": TARGET.to_dict(),
        # today's result.json: residuals over all views (the figure must not draw these)
        "residuals": {"rms_rotation_deg": 99.0, "rms_translation_mm": 99.0},
        "refinement": {"noise": {"sigma_px": SIGMA_PX}},
    }
    return result, dets, sc


def _by_gid(fig, prefix: str) -> dict[str, object]:
    out = {}
    for ax in fig.axes:
        for a in ax.get_children():
            gid = a.get_gid()
            if gid and gid.startswith(prefix):
                out.setdefault(gid, []).append(a)
    return out


# ----------------------------------------------------------------------------------------------------------------
def test_residuals_figure_greys_the_excluded_views_and_draws_used_rms_and_limits():
    result, _, _ = _sim()
    fig = F.residuals_figure(result, flagged={1})
    rot_ax, tra_ax = fig.axes[:2]
    for ax, key, unit in ((rot_ax, "residual_rotation_deg", "deg"), (tra_ax, "residual_translation_mm", "mm")):
        gids = {a.get_gid(): a for a in ax.get_children() if a.get_gid()}
        excluded = sorted(int(g.rsplit("-", 1)[1]) for g in gids if g.startswith("residual-excluded-"))
        used = sorted(int(g.rsplit("-", 1)[1]) for g in gids if g.startswith("residual-used-"))
        assert excluded == list(EXCLUDED)
        assert used == [i for i in range(9) if i not in EXCLUDED]
        for i in excluded:
            assert to_hex(gids[f"residual-excluded-{i}"].get_facecolor()) == F._EXCLUDED
        assert to_hex(gids["residual-used-1"].get_facecolor()) == F._ORANGE  # flagged
        # the RMS line is over the used views only (not result["residuals"], not all views)
        vals = [v[key] for v in result["views"] if v["used"]]
        rms = np.sqrt(np.mean(np.square(vals)))
        assert gids["rms-used"].get_ydata()[0] == pytest.approx(rms)
        assert rms < np.sqrt(np.mean(np.square([v[key] for v in result["views"]]))) / 3
        good, usable = (GOOD_DEG, USABLE_DEG) if unit == "deg" else (GOOD_MM, USABLE_MM)
        assert gids["limit-good"].get_ydata()[0] == good
        assert gids["limit-usable"].get_ydata()[0] == usable
        # clipped axis: the excluded views' large residuals are cut and their values written
        top = ax.get_ylim()[1]
        assert top < min(v[key] for v in result["views"] if not v["used"])
        assert top >= usable and top >= max(vals)
        for i in EXCLUDED:
            bar = gids[f"residual-excluded-{i}"]
            assert bar.get_y() + bar.get_height() == pytest.approx(top)
            assert f"{result['views'][i][key]:.3g}" in gids[f"clipped-{i}"].get_text()
    # used translations (<= 1.2 mm) far below the 5 mm usable limit: a log axis; rotations (0.13 deg) near 0.5: linear
    assert tra_ax.get_yscale() == "log" and rot_ax.get_yscale() == "linear"
    assert tra_ax.get_ylim()[0] <= min(v["residual_translation_mm"] for v in result["views"])
    svg = F.svg_text(fig)
    assert "RMS over the 7 used views" in svg and "rotation [deg]" in svg and "translation [mm] (log)" in svg
    # a view without a pose (failed detection) is marked, not silently missing
    result["views"][2].update(residual_rotation_deg=None, residual_translation_mm=None)
    gids = {a.get_gid() for a in F.residuals_figure(result).axes[0].get_children() if a.get_gid()}
    assert "residual-missing-2" in gids and "residual-excluded-2" not in gids


def test_residuals_figure_reads_the_limits_result_json_carries():
    result, _, _ = _sim()
    # the text handeyecal.diagnose.verdict writes into verdict.details[i].limit, with other thresholds
    from handeyecal.diagnose.validation import verdict

    v = verdict(None, None, uncertainty=np.radians([0.01] * 3).tolist() + [0.001] * 3, tolerance_mm=1.0,
                tolerance_deg=0.1, usable_mm=3.0, usable_deg=0.3)
    result["verdict"] = v.to_dict()
    assert any(d.get("limit") for d in result["verdict"]["details"])
    fig = F.residuals_figure(result)
    gids = {a.get_gid(): a for a in fig.axes[1].get_children() if a.get_gid()}
    assert gids["limit-good"].get_ydata()[0] == 1.0 and gids["limit-usable"].get_ydata()[0] == 3.0


def test_corner_residuals_figure_is_the_detected_corners_against_the_fitted_sigma():
    result, dets, _ = _sim()
    corners = view_corners(result, dets)
    fig = F.corner_residuals_figure(result, corners)
    g = _by_gid(fig, "")
    used_pts = g["corners-used"][0].get_offsets()
    excl_pts = g["corners-excluded"][0].get_offsets()
    n_used = sum(dets[i]["point_ids"].size for i in range(9) if i not in EXCLUDED)
    n_excl = sum(dets[i]["point_ids"].size for i in EXCLUDED)
    assert len(used_pts) == n_used and len(excl_pts) == n_excl
    # exact: the true poses predict the noise-free corners, so the residuals are the added noise
    expected = np.concatenate([dets[i]["uv"] - corners[i].uv_pred[dets[i]["point_ids"]]
                               for i in range(9) if i not in EXCLUDED])
    np.testing.assert_allclose(used_pts, expected)
    assert np.std(used_pts) == pytest.approx(SIGMA_PX, rel=0.1)
    assert np.abs(np.mean(excl_pts[-dets[5]["point_ids"].size:], axis=0) - 8.0).max() < 0.2  # view 5's 8 px shift
    # histogram of the used views' PnP residual components (du and dv), and the normal density of the fitted sigma
    bars = g["hist-used"]
    widths = np.array([b.get_width() for b in bars])
    heights = np.array([b.get_height() for b in bars])
    assert np.sum(widths * heights) == pytest.approx(1.0)  # a density over all 2 n_used components
    pnp = np.concatenate([dets[i]["uv"] - corners[i].uv_pnp for i in range(9) if i not in EXCLUDED]).ravel()
    edges = np.r_[[b.get_x() for b in bars], bars[-1].get_x() + widths[-1]]
    expected_h, _ = np.histogram(np.clip(pnp, edges[0], edges[-1]), bins=edges, density=True)
    np.testing.assert_allclose(heights, expected_h)
    curve = g["sigma-density"][0]
    x, y = curve.get_xdata(), curve.get_ydata()
    np.testing.assert_allclose(y, np.exp(-0.5 * (x / SIGMA_PX) ** 2) / (SIGMA_PX * np.sqrt(2 * np.pi)))
    svg = F.svg_text(fig)
    assert "du [px]" in svg and "dv [px]" in svg and "residual component [px]" in svg
    assert "<image" in svg  # the dense scatter is rasterised


def test_coverage_figure_counts_every_detected_corner():
    result, dets, _ = _sim()
    corners = view_corners(result, dets)
    fig = F.coverage_figure(result, corners)
    g = _by_gid(fig, "coverage-")
    used = np.concatenate([dets[i]["uv"] for i in range(9) if i not in EXCLUDED])
    excl = np.concatenate([dets[i]["uv"] for i in EXCLUDED])
    np.testing.assert_allclose(g["coverage-used"][0].get_offsets(), used)
    np.testing.assert_allclose(g["coverage-excluded"][0].get_offsets(), excl)
    cells = np.asarray(g["coverage-cells"][0].get_array())
    assert cells.sum() == len(used)  # the background counts the used views' corners
    ax = fig.axes[0]
    assert ax.get_xlim() == (-0.5, 639.5) and ax.get_ylim() == (479.5, -0.5)  # the whole image, v down
    svg = F.svg_text(fig)
    assert "u [px]" in svg and "v [px]" in svg and "over all 9 views" in svg
    assert f"used views (7 views, {len(used)} corners)" in svg


@pytest.mark.parametrize("setup", ["eye_in_hand", "eye_to_hand"])
def test_rotation_axes_are_the_relative_rotations_of_the_used_views(setup):
    result, _, sc = _sim(setup)
    axes, angles, pairs, frame = F.relative_rotations(result)
    used = [i for i in range(9) if i not in EXCLUDED]
    assert pairs == [(a, b) for k, a in enumerate(used) for b in used[k + 1:]]
    assert frame == ("tool0" if setup == "eye_in_hand" else "base_link")
    for (a, b), k, ang in zip(pairs, axes, angles, strict=True):
        Ra, Rb = sc.T_base_ee[a][:3, :3], sc.T_base_ee[b][:3, :3]
        R = Ra.T @ Rb if setup == "eye_in_hand" else Ra @ Rb.T
        assert k[2] >= 0 and np.linalg.norm(k) == pytest.approx(1.0)
        rv = Rotation.from_rotvec(np.radians(ang) * k).as_matrix()
        assert np.allclose(rv, R, atol=1e-9) or np.allclose(Rotation.from_rotvec(-np.radians(ang) * k).as_matrix(),
                                                            R, atol=1e-9)
    fig = F.rotation_axes_figure(result)
    sc_art = _by_gid(fig, "rotation-axes")["rotation-axes"][0]
    np.testing.assert_allclose(sc_art.get_array(), angles)
    xy = sc_art.get_offsets()
    assert np.all(np.hypot(xy[:, 0], xy[:, 1]) <= 1.0 + 1e-12)  # the hemisphere fills the unit disc
    np.testing.assert_allclose(np.hypot(xy[:, 0], xy[:, 1]), np.sqrt(1 - axes[:, 2]))  # equal-area radius
    assert "rotation angle [deg]" in F.svg_text(fig)


# ----------------------------------------------------------------------------------------------------------------
# the 3D scene
# ----------------------------------------------------------------------------------------------------------------
def _inside(p, lo, hi) -> bool:
    return bool(np.all(p >= lo) and np.all(p <= hi))


@pytest.mark.parametrize("setup", ["eye_in_hand", "eye_to_hand"])
def test_scene_is_cropped_to_the_working_volume(setup):
    from handeyecal.report.scene import scene_geometry

    result, _, _ = _sim(setup)
    # the robot base 5 m away (every flange pose shifted): a far frame the drawing must not zoom out to
    shift = np.array([5.0, -1.0, 0.5])
    for v in result["views"]:
        T = np.asarray(v["T_base_ee"])
        T[:3, 3] += shift
        v["T_base_ee"] = T.tolist()
    key = "other" if setup == "eye_in_hand" else "hand_eye"
    T = np.asarray(result[key]["matrix"])
    T[:3, 3] += shift  # T_base_target or T_base_cam moves with the robot's work
    result[key]["matrix"] = T.tolist()
    # an excluded view whose flange pose is 3 m off
    T = np.asarray(result["views"][5]["T_base_ee"])
    T[:3, 3] += [0.0, 3.0, 0.0]
    result["views"][5]["T_base_ee"] = T.tolist()

    geo = scene_geometry(result)
    lo, hi = geo.lo / 1000.0, geo.hi / 1000.0
    X, Y = np.asarray(result["hand_eye"]["matrix"]), np.asarray(result["other"]["matrix"])
    for i in range(9):
        if i == 5:
            continue
        T_be = np.asarray(result["views"][i]["T_base_ee"])
        cam = (T_be @ X if setup == "eye_in_hand" else X)[:3, 3]
        tgt = Y if setup == "eye_in_hand" else T_be @ Y
        corners = transform_points(tgt, TARGET.object_points())
        assert _inside(cam, lo, hi) and all(_inside(p, lo, hi) for p in corners)
        assert _inside(T_be[:3, 3], lo, hi)
    assert not _inside(np.zeros(3), lo, hi) and not geo.base["inside"]  # the far base is pointed at, not drawn
    np.testing.assert_allclose(geo.base["distance_mm"] / 1000.0, np.linalg.norm((lo + hi) / 2), rtol=1e-3)
    assert geo.left_out == [5]  # the 3 m outlier is named, not drawn
    far = np.asarray(result["views"][5]["T_base_ee"])[:3, 3]
    assert not _inside(far, lo, hi)
    assert float((hi - lo).max()) < 2.0  # the working volume, not the 5 m to the base
    # views numbered; the excluded view near the volume (2) drawn and labelled as excluded
    texts = [lab["text"] for lab in geo.labels]
    assert [t for t in texts if t[0].isdigit()] == [str(i) if i != 2 else "2 excluded" for i in range(9) if i != 5]
    names = {g["name"] for g in geo.groups}
    assert ("camera-excluded" if setup == "eye_in_hand" else "target-excluded") in names
    assert "base-x" not in names


def test_scene_html_carries_the_geometry_and_the_hashed_script():
    import base64
    import hashlib
    import html
    import json
    import re

    from handeyecal.report.scene import SCENE_SCRIPT, SCENE_SCRIPT_CSP, scene_geometry, scene_html

    result, _, _ = _sim()
    page = scene_html(result)
    scripts = re.findall(r"<script>(.*?)</script>", page, flags=re.S)
    assert scripts == [SCENE_SCRIPT]
    digest = base64.b64encode(hashlib.sha256(scripts[0].encode()).digest()).decode()
    assert SCENE_SCRIPT_CSP == f"'sha256-{digest}'"
    data = json.loads(html.unescape(re.search(r'data-scene="([^"]*)"', page).group(1)))
    geo = scene_geometry(result)
    assert sum(len(g["seg"]) // 6 for g in data["groups"]) == geo.n_segments
    assert f'data-segments="{geo.n_segments}"' in page
    np.testing.assert_allclose(data["lo"], geo.lo, atol=0.01)
    assert "http" not in page.replace("https://", "X")  # nothing fetched


# ----------------------------------------------------------------------------------------------------------------
# thumbnails: magnified residual vectors
# ----------------------------------------------------------------------------------------------------------------
def test_residual_arrows_are_magnified_by_the_stated_factor():
    from handeyecal.report.thumbnails import _ARROW, _draw, residual_magnification

    result, dets, _ = _sim()
    corners = view_corners(result, dets)
    used = [i for i in range(9) if i not in EXCLUDED]
    # the used views' residuals are the 0.3 px noise (90 % below ~0.65 px): 4 % of 640 px is ~25 px -> 20x
    m = residual_magnification(corners, used, 640)
    p90 = np.quantile(np.concatenate([corners[i].error_pred_px for i in used]), 0.9)
    assert m == 20 and m * p90 <= 0.04 * 640 < 50 * p90
    assert residual_magnification(corners, [], 640) == 1
    # one corner, residual (1, 0) px: the arrow reaches m px to the right of the detected corner, no further
    c = corners[1]
    one = type(c)(c.index, c.point_ids[:1], c.uv_pred[c.point_ids[:1]] - [1.0, 0.0], None,
                  np.full_like(c.uv_pred, np.nan), c.image_size)
    one.uv_pred[one.point_ids[0]] = one.uv_detected[0] + [1.0, 0.0]
    for mag in (10, 40):
        img = np.zeros((480, 640, 3), np.uint8)
        _draw(img, one, 1.0, mag)
        u, v = np.round(one.uv_detected[0]).astype(int)
        orange = np.all(np.abs(img.astype(int) - _ARROW) < 60, axis=2)
        row = orange[v - 1:v + 2].any(axis=0)
        cols = np.flatnonzero(row)
        assert cols.size and abs(cols.max() - (u + mag)) <= 1
    # a thumbnail (scale 0.5) draws the same arrow at half the length
    img = np.zeros((240, 320, 3), np.uint8)
    _draw(img, one, 0.5, 40)
    orange = np.all(np.abs(img.astype(int) - _ARROW) < 60, axis=2)
    u, v = np.round(0.5 * (one.uv_detected[0] + 0.5) - 0.5).astype(int)
    assert abs(np.flatnonzero(orange[v - 1:v + 2].any(axis=0)).max() - (u + 20)) <= 1


# ----------------------------------------------------------------------------------------------------------------
# consistency of the fixed transform, over the used views
# ----------------------------------------------------------------------------------------------------------------
def test_consistency_figure_is_over_the_used_views():
    from handeyecal.diagnose.validation import transform_consistency
    from handeyecal.se3 import transform_from_rotvec

    result, _, _ = _sim()
    # the excluded views' target poses are 2 deg / 30 mm off: over all views they would move the mean and the RMS
    for i in EXCLUDED:
        T = np.asarray(result["views"][i]["T_cam_target"])
        result["views"][i]["T_cam_target"] = (transform_from_rotvec(np.radians([2.0, 0, 0]), [0.03, 0, 0]) @ T).tolist()
    used = [v for v in result["views"] if v["used"]]
    X = np.asarray(result["hand_eye"]["matrix"])
    ref = transform_consistency(np.stack([v["T_base_ee"] for v in used]), np.stack([v["T_cam_target"] for v in used]),
                                "eye_in_hand", X)
    name, rows = F.consistency_deviations(result)
    assert name == "T_base_target" and [r[0] for r in rows] == list(range(9))
    rot_used = [r[1] for r in rows if r[3]]
    np.testing.assert_allclose(rot_used, ref.rotation_deviation_deg, atol=1e-9)
    np.testing.assert_allclose([r[2] for r in rows if r[3]], ref.translation_deviation_mm, atol=1e-9)
    assert max(rot_used) < 1e-6  # noise-free used views: one T_base_target
    assert all(r[2] > 25 for r in rows if not r[3])  # the excluded views stand out against the used mean
    fig = F.consistency_figure(result)
    for ax, k in ((fig.axes[0], 1), (fig.axes[1], 2)):
        gids = {a.get_gid(): a for a in ax.get_children() if a.get_gid()}
        assert sorted(int(g.rsplit("-", 1)[1]) for g in gids if g.startswith("consistency-excluded-")) == list(EXCLUDED)
        rms = np.sqrt(np.mean(np.square([r[k] for r in rows if r[3]])))
        assert gids["rms-used"].get_ydata()[0] == pytest.approx(rms, abs=1e-12)
    assert "T_base_target" in F.svg_text(fig)


def test_reprojection_figure_says_it_is_over_all_views_and_bands_the_excluded():
    result, dets, _ = _sim()
    corners = view_corners(result, dets)
    fig = F.reprojection_figure(result, corners)
    gids = {a.get_gid() for a in fig.axes[0].get_children() if a.get_gid()}
    assert sorted(int(g.rsplit("-", 1)[1]) for g in gids if g.startswith("band-excluded-")) == list(EXCLUDED)
    assert "over all 9 views" in F.svg_text(fig)
