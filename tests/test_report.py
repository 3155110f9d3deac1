"""The HTML report: geometry of the predicted corners against ground truth, and the page built from a real pipeline
run on rendered images (self-contained, complete, escaped, rebuilt from results alone)."""

from __future__ import annotations

import base64
import json
import re
import shutil
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest

from handeyecal.camera import CameraModel
from handeyecal.errors import DataError
from handeyecal.report import (
    build_report,
    collect_findings,
    detections_from_cache,
    predicted_T_cam_target,
    view_corners,
    write_thumbnails,
)
from handeyecal.report.thumbnails import read_thumbnail_index
from handeyecal.se3 import transform_points
from handeyecal.targets import TargetSpec

DATASETS = Path(__file__).resolve().parents[1] / ".." / "shared" / "datasets"

CAMERA = CameraModel(
    K=np.array([[600.0, 0.0, 319.5], [0.0, 600.0, 239.5], [0.0, 0.0, 1.0]]),
    dist=np.array([-0.1, 0.05, 0.001, -0.0005, 0.0]),
    width=640,
    height=480,
)


# ----------------------------------------------------------------------------------------------------------------
# helpers
# ----------------------------------------------------------------------------------------------------------------
def _pose_level_result(setup: str, target: TargetSpec, seed: int = 7) -> tuple[dict, object]:
    """A result.json-shaped dict from a noise-free simulated scene (true X, Y, flange and target poses)."""
    from handeyecal.simulate import NoiseModel, simulate_poses

    ds = simulate_poses(setup, 6, NoiseModel(), rng=seed)
    sc = ds.scene
    views = [
        {
            "index": i,
            "image": f"img_{i}.png",
            "used": True,
            "reason": "",
            "n_points": target.n_points,
            "reprojection_rms_px": 0.0,
            "pose_source": f"poses.csv:{i + 2}",
            "T_base_ee": sc.T_base_ee[i].tolist(),
            "T_cam_target": sc.T_cam_target[i].tolist(),
            "residual_rotation_deg": 0.0,
            "residual_translation_mm": 0.0,
        }
        for i in range(sc.n_views)
    ]
    result = {
        "setup": setup,
        "hand_eye": {"name": sc.X_name, "matrix": sc.X.tolist()},
        "other": {"name": "T_base_target" if setup == "eye_in_hand" else "T_ee_target", "matrix": sc.Y.tolist()},
        "views": views,
        "intrinsics": CAMERA.to_dict(),
        "target": target.to_dict(),
    }
    return result, sc


class _Collector(HTMLParser):
    """Every tag with its attributes, and the text."""

    def __init__(self) -> None:
        super().__init__()
        self.tags: list[tuple[str, dict[str, str | None]]] = []
        self.text: list[str] = []

    def handle_starttag(self, tag, attrs):
        self.tags.append((tag, dict(attrs)))

    def handle_data(self, data):
        self.text.append(data)


def _parse(page: str) -> _Collector:
    p = _Collector()
    p.feed(page)
    return p


def _fmt(x: float, digits: int) -> str:
    """The report's number format (fixed decimals, Unicode minus)."""
    s = f"{x:.{digits}f}"
    if s.startswith("-") and float(s) == 0.0:
        s = s[1:]
    return s.replace("-", "\u2212")


# ----------------------------------------------------------------------------------------------------------------
# geometry against ground truth (pose-level simulator)
# ----------------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("setup", ["eye_in_hand", "eye_to_hand"])
def test_predicted_target_pose_is_the_true_one(setup):
    target = TargetSpec("chessboard", cols=9, rows=6, square=0.03)
    result, sc = _pose_level_result(setup, target)
    pred = predicted_T_cam_target(result)
    assert sorted(pred) == list(range(sc.n_views))
    for i in range(sc.n_views):
        np.testing.assert_allclose(pred[i], sc.T_cam_target[i], atol=1e-12)


@pytest.mark.parametrize("setup", ["eye_in_hand", "eye_to_hand"])
def test_view_corners_exact_and_sensitive(setup):
    target = TargetSpec("chessboard", cols=9, rows=6, square=0.03)
    result, sc = _pose_level_result(setup, target)
    obj = target.object_points()
    ids = np.arange(0, target.n_points, 2)  # a partial detection
    dets = [{"point_ids": ids, "uv": CAMERA.project(transform_points(T, obj[ids])), "ok": True}
            for T in sc.T_cam_target]
    corners = view_corners(result, dets)
    for c in corners.values():
        assert c.n_points == ids.size
        assert c.rms_pnp_px < 1e-9 and c.rms_pred_px < 1e-9
        assert c.uv_pred.shape == (target.n_points, 2)
    # a 2 mm error of the hand-eye translation shows up in the predicted corners only
    X = np.asarray(result["hand_eye"]["matrix"])
    X[:3, 3] += [0.002, 0.0, 0.0]
    result["hand_eye"]["matrix"] = X.tolist()
    corners = view_corners(result, dets)
    for c in corners.values():
        assert c.rms_pnp_px < 1e-9
        assert c.rms_pred_px > 0.5  # ~600 px focal length, < 1 m away: >= 1 px per 2 mm


def test_view_corners_rejects_unknown_point():
    target = TargetSpec("chessboard", cols=4, rows=3, square=0.03)
    result, _ = _pose_level_result("eye_in_hand", target)
    dets = [{"point_ids": [0, 99], "uv": [[1.0, 2.0], [3.0, 4.0]], "ok": True}] * len(result["views"])
    with pytest.raises(DataError, match="view 0: detection names point 99"):
        view_corners(result, dets)


def test_cache_fallback_recovers_the_flip_resolved_order(tmp_path):
    """An 8x6 board (even x even) is symmetric under 180 deg: the detector's order in the cache may be the other
    one; the fallback must pick the order the view's pose was estimated with."""
    from handeyecal.detect import Detection, DetectionCache, ambiguous_relabellings, relabel

    target = TargetSpec("chessboard", cols=8, rows=6, square=0.03)
    perms = ambiguous_relabellings(target)
    assert len(perms) == 2
    result, sc = _pose_level_result("eye_in_hand", target)
    result["provenance"] = {"config": str(tmp_path / "config.yaml")}
    obj = target.object_points()
    cache = DetectionCache(tmp_path / "out" / "cache")
    truth = {}
    for i, T in enumerate(sc.T_cam_target):
        ids = np.arange(target.n_points)
        det = Detection(str(tmp_path / f"img_{i}.png"), True, "", ids, CAMERA.project(transform_points(T, obj)),
                        (640, 480), "test")
        truth[i] = det
        stored = relabel(det, perms[1]) if i % 2 else det  # odd views cached in the other order
        cache.store(f"{i:064x}", stored, target, f"{i:064x}")
    dets = detections_from_cache(tmp_path / "out", result)
    assert sorted(dets) == list(range(sc.n_views))
    for i, d in dets.items():
        np.testing.assert_array_equal(d["point_ids"], truth[i].point_ids)
        np.testing.assert_allclose(d["uv"], truth[i].uv, atol=1e-9)
    corners = view_corners(result, dets)
    assert max(c.rms_pred_px for c in corners.values()) < 1e-9


# ----------------------------------------------------------------------------------------------------------------
# the page, from a pipeline run on rendered images
# ----------------------------------------------------------------------------------------------------------------
def _simulated_run(root: Path, setup: str, seed: int, failure: str) -> Path:
    simulate = pytest.importorskip("handeyecal.simulate")
    from handeyecal.io.config import load_config
    from handeyecal.pipeline import run_calibration, write_outputs

    ds = root / "dataset"
    simulate.simulate_dataset(ds, setup=setup, n_views=6, camera=simulate.default_camera(480, 360), seed=seed,
                              n_failures=1, failure_kinds=(failure,))
    cfg = load_config(ds / "config.yaml")
    out = root / "out"
    run = run_calibration(cfg, cache_dir=out / "cache", progress=False, workers=1)
    data = write_outputs(run, out, command=["handeyecal", "calibrate", str(ds / "config.yaml"), "--out", str(out)])
    thumbs = write_thumbnails(data, run.detections, cfg.image_paths, out)
    assert set(thumbs) == {v["index"] for v in data["views"]}  # every image readable, failed views too
    return out


@pytest.fixture(scope="module")
def sim_run(tmp_path_factory) -> Path:
    return _simulated_run(tmp_path_factory.mktemp("report_eih"), "eye_in_hand", 3, "motion_blur")


def test_thumbnails_and_index(sim_run):
    result = json.loads((sim_run / "result.json").read_text())
    index = read_thumbnail_index(sim_run)
    assert index is not None and sorted(index) == [v["index"] for v in result["views"]]
    import cv2

    for e in index.values():
        img = cv2.imread(str(sim_run / "thumbs" / e["thumbnail"]))
        assert img is not None and img.shape[1] == 400 and img.shape[0] == 300
        assert e["thumbnail_size"] == [400, 300]
        full = cv2.imread(str(sim_run / "thumbs" / e["overlay"]))  # the full-size overlay
        assert e["overlay"] == e["thumbnail"].replace(".jpg", "_full.jpg")
        assert full is not None and [full.shape[1], full.shape[0]] == e["image_size"] == [480, 360]
    # the index holds the detections the poses were estimated with: PnP pixels agree with result.json
    corners = view_corners(result, index)
    for v in result["views"]:
        if v["used"]:
            c = corners[v["index"]]
            assert c.rms_pnp_px == pytest.approx(v["reprojection_rms_px"], abs=1e-3)
            # noise-free robot poses: the prediction through robot + calibration is sub-pixel
            assert c.rms_pred_px < 0.5


def test_report_is_self_contained_and_complete(sim_run):
    path = build_report(sim_run)
    assert path == sim_run / "report.html"
    page = path.read_text(encoding="utf-8")
    result = json.loads((sim_run / "result.json").read_text())
    doc = _parse(page)

    # self-contained: nothing to fetch, one script (the 3D scene's, allowed by its hash), a CSP that forbids
    # fetching anything else
    assert not re.search(r"https?://", page)
    for tag, attrs in doc.tags:
        assert tag not in ("link", "iframe", "object", "embed"), tag
        for key in ("src", "href", "srcset", "poster"):
            if attrs.get(key) is None:
                continue
            if tag == "a" and key == "href" and attrs[key].startswith("thumbs/"):
                # a link (not a resource the page loads) to a full-size overlay beside the report
                assert re.fullmatch(r"thumbs/view_\d{3}_full\.jpg", attrs[key]) and (sim_run / attrs[key]).is_file()
                continue
            assert attrs[key].startswith(("data:", "#")), (tag, key, attrs[key][:60])
    assert "url(" not in page.split("</style>")[0]
    csp = [a["content"] for t, a in doc.tags if t == "meta" and a.get("http-equiv") == "Content-Security-Policy"]
    assert csp and "default-src 'none'" in csp[0]
    from handeyecal.report.scene import SCENE_SCRIPT, SCENE_SCRIPT_CSP

    assert re.findall(r"<script>(.*?)</script>", page, flags=re.S) == [SCENE_SCRIPT]
    assert csp[0].split("script-src")[1].strip() == SCENE_SCRIPT_CSP  # no 'unsafe-inline' for scripts

    # the hand-eye matrix, its export forms, the ROS 2 command at full precision
    T = np.asarray(result["hand_eye"]["matrix"])
    for r in range(4):
        for c in range(4):
            assert f"<td>{_fmt(T[r, c], 6)}</td>" in page
    t = result["hand_eye"]["translation_m"]
    q = result["hand_eye"]["quaternion_wxyz"]
    assert f"--x {float(t[0])!r} --y {float(t[1])!r} --z {float(t[2])!r}" in page
    assert f"--qw {float(q[0])!r}" in page
    assert "x y z w" in page and "w x y z" in page and "URDF origin rpy [rad]" in page

    # every thumbnail links to its full-size overlay; the legend states the residual arrows' magnification
    index = read_thumbnail_index(sim_run)
    links = [a["href"] for t, a in doc.tags if t == "a" and (a.get("href") or "").startswith("thumbs/")]
    assert links == [f"thumbs/{index[v['index']]['overlay']}" for v in result["views"]]
    m = index[0]["residual_magnification"]
    assert m >= 1 and f"magnified {m:g}×" in page

    # one row per view, the failed one with its reason; thumbnails and figures inline
    views = result["views"]
    rows = [a for t, a in doc.tags if t == "tr" and (a.get("id") or "").startswith("view-")]
    assert [r["id"] for r in rows] == [f"view-{v['index']}" for v in views]
    assert [r["class"] for r in rows] == ["used" if v["used"] else "unused" for v in views]
    failed = [v for v in views if not v["used"]]
    assert failed, "the simulated dataset has one realistic failure"
    import html as _html

    for v in failed:
        assert _html.escape(v["reason"], quote=True) in page
    imgs = [a["src"] for t, a in doc.tags if t == "img"]
    assert sum(s.startswith("data:image/jpeg;base64,") for s in imgs) == len(views)
    svgs = [base64.b64decode(s.split(",", 1)[1]).decode() for s in imgs if s.startswith("data:image/svg+xml")]
    assert len(svgs) == 6  # residuals, consistency, reprojection, corner residuals, coverage, rotation axes
    residual_svg = svgs[0]
    assert "rotation [deg]" in residual_svg and "translation [mm]" in residual_svg
    assert "rotation [m]" not in residual_svg and "translation [rad]" not in residual_svg
    assert 'id="fig-scene"' in page and 'class="scene3d"' in page  # the 3D scene, a canvas

    # diagnostics and uncertainty are shown when the pipeline wrote them, and said to be absent, not invented,
    # when it did not
    if result.get("verdict"):
        assert 'id="verdict-banner"' in page and "No diagnostics in result.json" not in page
    else:
        assert "No diagnostics in result.json" in page and 'id="verdict-banner"' not in page
    assert ("No uncertainty in result.json" in page) == (not result.get("uncertainty"))


def test_report_shows_diagnostics_and_uncertainty_and_escapes(sim_run, tmp_path):
    """The layout of handeyecal.diagnose (Diagnosis.to_dict) and of the refinement's Uncertainty.to_dict."""
    out = tmp_path / "out"
    shutil.copytree(sim_run, out)
    result = json.loads((out / "result.json").read_text())
    evil = '<script>alert("x")</script>&'
    result["views"][0]["image"] = evil + ".png"
    result["views"][1]["reason"] = evil
    result["provenance"]["command"] = f"handeyecal calibrate {evil}"
    used = [v["index"] for v in result["views"] if v["used"]]
    unused = [v["index"] for v in result["views"] if not v["used"]]
    outlier = {"code": "loo_outlier", "severity": "warning", "message": f"view {used[1]} is predicted 4.1x worse",
               "advice": "re-take that view or check its robot pose", "value": 4.1, "unit": "ratio",
               "views": [used[1]]}
    result["checks"] = {"worst": "error", "findings": [
        {"code": "scale_mismatch", "severity": "error", "message": f"camera motions are 0.891x the robot's {evil}",
         "advice": "measure the printed target", "value": 0.891, "unit": "ratio", "views": []}],
        "figures": {"n_views": len(used), "scale": {"ratio": 0.891}}}
    n = len(used)
    result["validation"] = {
        "loo": {"fit": "closed form", "summary": {"median_center_mm": 6.25},
                "center_mm": [1.0 + 0.5 * k for k in range(n)], "translation_mm": [2.0] * n,
                "rotation_deg": [0.01 * (k + 1) for k in range(n)], "reprojection_rms_px": [0.3] * n,
                "failed": {}, "findings": [outlier]},
        "consistency": None,
        "agreement": {"methods": ["park", "tsai"], "spread_rotation_deg": 0.1787, "X_by_method": {}, "findings": []},
    }
    result["verdict"] = {"level": "do_not_use", "reasons": [
        "scale_mismatch: camera motions are 0.891x the robot's", "median leave-one-view-out error: 6.26 mm"]}
    name = result["hand_eye"]["name"]
    result["uncertainty"] = {
        "setup": result["setup"],
        name: {"sigma_rotation_deg": [0.0123, 0.0234, 0.0345], "sigma_translation_mm": [0.456, 0.567, 0.678]},
        "cov": (np.eye(12) * 1e-8).tolist(),
    }
    (out / "result.json").write_text(json.dumps(result))
    page = build_report(out).read_text(encoding="utf-8")
    assert 'alert("x")' not in page and "&lt;script&gt;alert(&quot;x&quot;)&lt;/script&gt;&amp;" in page
    banner = page[page.index('id="verdict-banner"'):]
    banner = banner[:banner.index("</div>")]
    assert "DO NOT USE" in banner and "median leave-one-view-out error: 6.26 mm" in banner
    assert 'class="chip bad" id="verdict-chip"' in page
    assert "measure the printed target" in page and "re-take that view or check its robot pose" in page
    assert "0.1787" in page  # agreement figures
    # the leave-one-out arrays run over the used views: each lands in its view's row, the unused row has none
    for k, i in enumerate(used):
        row = page[page.index(f'id="view-{i}"'):]
        row = row[:row.index("</tr>")]
        assert f"{_fmt(1.0 + 0.5 * k, 2)} / {_fmt(0.01 * (k + 1), 3)} / 0.30" in row
        assert ("loo_outlier" in row) == (i == used[1])
    for i in unused:
        row = page[page.index(f'id="view-{i}"'):]
        assert "<td class='num'>—</td>" in row[:row.index("</tr>")]
    for s in ("0.0123", "0.0345", "0.456", "0.678"):
        assert s in page
    assert "No uncertainty in result.json" not in page and "No diagnostics in result.json" not in page
    findings = collect_findings(result)
    assert [f["code"] for f in findings] == ["scale_mismatch", "loo_outlier"]  # worst first


def test_report_renders_a_real_diagnosis(sim_run, tmp_path):
    """handeyecal.diagnose on the run's used views, its output written as the lead wires it (finding views mapped
    to dataset view indices)."""
    diagnose = pytest.importorskip("handeyecal.diagnose").diagnose
    out = tmp_path / "out"
    shutil.copytree(sim_run, out)
    result = json.loads((out / "result.json").read_text())
    idx = [v["index"] for v in result["views"] if v["used"]]
    E = np.array([result["views"][i]["T_base_ee"] for i in idx])
    C = np.array([result["views"][i]["T_cam_target"] for i in idx])
    d = diagnose(E, C, result["setup"], X=np.array(result["hand_eye"]["matrix"])).to_dict()
    for block in (d["checks"], *(b for b in d["validation"].values() if b)):
        for f in block.get("findings", []):
            f["views"] = [idx[k] for k in f["views"]]
    result.update(d)
    (out / "result.json").write_text(json.dumps(result))
    page = build_report(out).read_text(encoding="utf-8")
    level = d["verdict"]["level"]
    assert level.replace("_", " ").upper() in page
    for f in collect_findings(result):
        assert f["code"] in page
    if d["validation"].get("loo"):
        assert "held-out (leave-one-out) error" in page


def test_report_rebuilds_from_results_alone(sim_run, tmp_path):
    """Without thumbs/views.json the detections come from the cache; without images there are no thumbnails."""
    out = tmp_path / "out"
    shutil.copytree(sim_run, out)
    result = json.loads((out / "result.json").read_text())
    from_index = view_corners(result, read_thumbnail_index(out))
    shutil.rmtree(out / "thumbs")
    from_cache = view_corners(result, detections_from_cache(out, result))
    assert sorted(from_cache) == sorted(from_index)
    for i, c in from_index.items():
        if c.n_points:
            assert from_cache[i].rms_pred_px == pytest.approx(c.rms_pred_px, abs=1e-3)
    page = build_report(out).read_text(encoding="utf-8")
    assert "data:image/jpeg" not in page and "No thumbnails were written" in page
    assert page.count("data:image/svg+xml") == 6


def test_build_report_errors(tmp_path):
    with pytest.raises(DataError, match=r"result\.json: not found"):
        build_report(tmp_path)
    (tmp_path / "result.json").write_text('{"hand_eye": {"matrix": [[1, 0]]},\n "views": [}')
    with pytest.raises(DataError, match="line 2: not valid JSON"):
        build_report(tmp_path)
    (tmp_path / "result.json").write_text('{"hello": 1}')
    with pytest.raises(DataError, match="expected a handeyecal result"):
        build_report(tmp_path)


def test_eye_to_hand_run(tmp_path):
    out = _simulated_run(tmp_path, "eye_to_hand", 5, "out_of_frame")
    result = json.loads((out / "result.json").read_text())
    corners = view_corners(result, read_thumbnail_index(out))
    used = [v for v in result["views"] if v["used"]]
    assert len(used) >= 4
    assert max(corners[v["index"]].rms_pred_px for v in used) < 0.5
    page = build_report(out).read_text(encoding="utf-8")
    assert "T_base_cam" in page and page.count('<tr class="used" id="view-') == len(used)


@pytest.mark.realdata
def test_report_on_visp_dataset(tmp_path):
    data = DATASETS / "visp-franka" / "apps" / "calibration" / "hand-eye" / "data-eye-in-hand"
    if not data.is_dir():
        pytest.skip(f"public dataset not found: {data}")
    from handeyecal.io.config import load_config
    from handeyecal.pipeline import run_calibration, write_outputs

    cfg_path = tmp_path / "visp.yaml"
    cfg_path.write_text(
        f"setup: eye_in_hand\nimages: {data}/franka_image-*.png\n"
        "target: {type: chessboard, cols: 9, rows: 6, square: 0.0236}\n"
        f"camera: {{intrinsics: {data}/franka_camera.xml}}\n"
        f"robot_poses: {{files: {data}/franka_pose_rPe_*.yaml, format: pose_vector_yaml}}\n"
    )
    cfg = load_config(cfg_path)
    out = tmp_path / "out"
    run = run_calibration(cfg, cache_dir=out / "cache", progress=False, workers=1)
    result = write_outputs(run, out)
    write_thumbnails(result, run.detections, cfg.image_paths, out)
    page = build_report(out).read_text(encoding="utf-8")
    assert page.count('<tr class="used" id="view-') == 8
    corners = view_corners(result, read_thumbnail_index(out))
    # ViSP's own result has residuals of a few mm: the predicted corners are pixels, not tens of pixels, off
    rms = [c.rms_pred_px for c in corners.values()]
    assert 0.5 < float(np.median(rms)) < 15.0


def test_report_without_images(tmp_path):
    """A target_poses run (an external tracker, no images): no intrinsics, no target, no thumbnails."""
    result, _ = _pose_level_result("eye_to_hand", TargetSpec("chessboard", cols=4, rows=3, square=0.03))
    result.update(intrinsics=None, target=None, method="park", n_views=6, n_used=6,
                  residuals={"rms_rotation_deg": 0.0, "rms_translation_mm": 0.0}, frames={"base": "world"})
    result["views"][2]["used"] = False
    result["views"][2]["reason"] = "tracker lost the target"
    result["views"][2]["T_cam_target"] = None
    (tmp_path / "result.json").write_text(json.dumps(result))
    assert write_thumbnails(result, [None] * 6, ["x.png"] * 6, tmp_path) == {}
    assert view_corners(result, {}) == {}
    page = build_report(tmp_path).read_text(encoding="utf-8")
    assert page.count('id="view-') == 6 and "tracker lost the target" in page
    assert "data:image/jpeg" not in page and page.count("data:image/svg+xml") == 3  # residuals, consistency, axes
    assert 'class="scene3d"' in page
    assert "Camera intrinsics" not in page
