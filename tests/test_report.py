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
    # residuals, consistency, reprojection, corner residuals, coverage, rotation axes; sigma against n (Coverage)
    assert len(svgs) == 7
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
    banner = banner[:banner.index("</section>")]
    assert "DO NOT USE" in banner and "median leave-one-view-out error: 6.26 mm" in banner
    assert 'class="chip bad" id="verdict-chip"' in page
    assert "measure the printed target" in page and "re-take that view or check its robot pose" in page
    checks = page[page.index('id="checks-table"'):]
    checks = checks[:checks.index("</table>")]
    assert "largest difference 0.179 deg" in checks  # agreement figures, in the checks table
    # the leave-one-out arrays run over the used views: each lands in its view's row, the unused row has none
    for k, i in enumerate(used):
        row = page[page.index(f'id="view-{i}"'):]
        row = row[:row.index("</tr>")]
        assert f"{_fmt(1.0 + 0.5 * k, 2)} / {_fmt(0.01 * (k + 1), 3)} / 0.30" in row
        assert ("loo_outlier" in row) == (i == used[1])
    for i in unused:
        row = page[page.index(f'id="view-{i}"'):]
        assert re.search(r"<td class='num' data-label='held-out[^']*'>—</td>", row[:row.index("</tr>")])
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
    assert page.count("data:image/svg+xml") == 7  # the six figures and the predicted sigma against n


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


# ----------------------------------------------------------------------------------------------------------------
# what a user sees first (issue 13): verdict on top, unused views, checks table, paths, one candidate table
# ----------------------------------------------------------------------------------------------------------------
def _with_result(src: Path, tmp_path: Path, edit) -> tuple[dict, str]:
    """A copy of the run with ``edit(result)`` applied to its result.json, and the report rebuilt from it."""
    out = tmp_path / "out"
    shutil.copytree(src, out)
    result = json.loads((out / "result.json").read_text())
    edit(result)
    (out / "result.json").write_text(json.dumps(result))
    return result, build_report(out).read_text(encoding="utf-8")


_DETAILS = [
    {"grade": "do_not_use", "code": "uncertainty", "what": "uncertainty of the hand-eye transform",
     "value": "7.12 mm and 0.912 deg", "limit": "good below 2.0 mm and 0.20 deg, usable below 5.0 mm and 0.50 deg",
     "cause": "too few views with large rotations", "advice": "add 10 views tilted 20-40 deg", "views": []},
    {"grade": "info", "code": "loo", "what": "median leave-one-view-out prediction error",
     "value": "3.40 mm and 0.501 deg", "limit": None, "cause": "view 1's robot pose is off",
     "advice": "check view 1's robot pose", "views": [1]},
]


def test_verdict_on_top_with_value_limit_cause_and_advice(sim_run, tmp_path):
    def edit(r):
        r["verdict"] = {"level": "do_not_use", "reasons": [d["what"] for d in _DETAILS], "details": _DETAILS}

    _, page = _with_result(sim_run, tmp_path, edit)
    banner = page.index('id="verdict-banner"')
    first_export = page.index('<pre class="code"')
    assert banner < first_export < page.index('id="views"')
    reasons = page[banner:page.index("</section>", banner)]
    for d in _DETAILS:
        for k in ("what", "value", "limit", "cause", "advice"):
            if d[k]:
                assert _html_escape(d[k]) in reasons, k
    assert '<a href="#view-1">view 1</a>' in reasons
    # not good: a warning right above the copy-paste blocks, and in the title
    warn = page.rindex("export-warning", 0, first_export)
    assert "DO NOT USE" in page[warn:first_export]
    assert page[page.index("<title>"):].startswith("<title>DO NOT USE:")

    def good(r):
        r["verdict"] = {"level": "good", "reasons": ["uncertainty 0.3 mm"], "details": [
            {**_DETAILS[0], "grade": "good", "value": "0.3 mm and 0.01 deg", "cause": None, "advice": None}]}

    _, page = _with_result(sim_run, tmp_path / "good", good)
    assert "export-warning\" role" not in page and "<title>DO NOT USE" not in page and "<title>USABLE" not in page
    assert "0.3 mm and 0.01 deg" in page[:page.index('<pre class="code"')]


def test_verdict_without_details_falls_back_to_reasons(sim_run, tmp_path):
    def edit(r):
        r["verdict"] = {"level": "usable", "reasons": ["uncertainty 3.1 mm and 0.31 deg (usable below 5.0 mm)"]}

    _, page = _with_result(sim_run, tmp_path, edit)
    assert page.index("uncertainty 3.1 mm and 0.31 deg") < page.index('<pre class="code"')
    assert page[page.index("<title>"):].startswith("<title>USABLE:")


def test_unused_views_summary_toc_and_findings_said_once(sim_run, tmp_path):
    message = "views 0, 1, 2 and 3 are predicted much worse than the others when left out (up to 9.1 mm)"

    def edit(r):
        r["checks"] = {"findings": [{"code": "loo_outlier", "severity": "warning", "message": message,
                                     "advice": "check these views' robot poses", "views": [0, 1, 2, 3]}]}

    result, page = _with_result(sim_run, tmp_path, edit)
    doc = _parse(page)
    ids = {a.get("id") for _, a in doc.tags}
    toc = page[page.index('<nav id="toc"'):page.index("</nav>")]
    hrefs = re.findall(r'href="#([^"]+)"', toc)
    assert {"verdict", "unused", "result", "checks", "views", "figures", "details"} <= set(hrefs) <= ids
    unused = [v for v in result["views"] if not v["used"]]
    summary = page[page.index('id="unused"'):page.index("</section>", page.index('id="unused"'))]
    for v in unused:
        assert f'href="#view-{v["index"]}"' in summary
        assert _html_escape(v["reason"]) in summary and Path(v["image"]).name in summary
    assert page.index('id="unused"') < page.index('<pre class="code"')
    assert page.count(_html_escape(message)) == 1  # in the findings table, not in each of the four rows
    for i in (0, 1, 2, 3):
        row = page[page.index(f'id="view-{i}"'):]
        assert "href='#finding-0'" in row[:row.index("</tr>")]


def _html_escape(s: str) -> str:
    import html

    return html.escape(s, quote=True)


def test_checks_as_a_table_without_raw_dumps(sim_run, tmp_path):
    def edit(r):
        r["checks"]["findings"] = [{"code": "scale_mismatch", "severity": "error", "views": [], "value": 0.9,
                                    "unit": "ratio", "message": "camera motions are 0.900x the robot's",
                                    "advice": "measure the printed target"}]
        r["checks"]["figures"]["scale"] = {"ratio": 0.9, "ratio_se": 0.004, "implied_square_mm": 27.0}

    result, page = _with_result(sim_run, tmp_path, edit)
    assert result["checks"]["figures"]["pairs"]["view_score"]  # the figures the page must not dump
    for raw in ("region95_mahalanobis2", "cov_mm2", "view_score", "view_pairs", "X_by_method", "n_pairs_with_pitch"):
        assert raw not in page, raw
    table = page[page.index('id="checks-table"'):]
    table = table[:table.index("</table>")]
    rows = re.findall(r'<tr class="(\w+)">(.*?)</tr>', table)
    assert len(rows) >= 5  # inversion, scale, pairs, degeneracy, leave-one-out, agreement, stability, ...
    marks = {m for _, body in rows for m in re.findall(r"(✓ pass|! warn|✗ fail|i info)", body)}
    assert marks and len(re.findall(r"(✓ pass|! warn|✗ fail|i info)", table)) == len(rows)
    scale = next(body for _, body in rows if "target size" in body)
    assert "✗ fail" in scale and "ratio 0.9" in scale and "fail beyond 3 %" in scale
    assert "27 mm" in scale and 'href="#finding-' in scale
    pairs = next(body for _, body in rows if "pairs of views" in body)
    assert re.search(r"\d+ of \d+ pairs inconsistent", pairs)
    # a time-skew check (result.json has it when the config gives timestamps): value and limit, warned by its finding
    def skew(r):
        r["checks"]["figures"]["time_skew"] = {"median_offset_s": 0.012, "min_offset_s": -0.004, "max_offset_s": 0.21,
                                               "max_skew_s": 0.05, "offsets_s": [0.0] * 6}
        r["checks"]["findings"] = [{"code": "time_skew", "severity": "warning", "views": [2], "value": 0.21,
                                    "unit": "s", "message": "view 2 is 0.21 s late", "advice": "sync the clocks"}]

    _, skew_page = _with_result(sim_run, tmp_path / "skew", skew)
    at = skew_page.index("time skew (camera minus robot")
    row = skew_page[skew_page.rindex("<tr", 0, at):skew_page.index("</tr>", at)]
    assert "! warn" in row and "from −0.004 to 0.21 s" in row and "within 0.05 s" in row
    assert "offsets_s" not in skew_page
    cons = next(body for _, body in rows if "spread of" in body)
    assert "i info" in cons  # quoted as evidence, no rule of its own: not a pass


def test_description_and_normalised_image_names(sim_run, tmp_path):
    def edit(r):
        cfg = Path(r["provenance"]["config"])
        r["description"] = "UR5e, wrist camera, 2025-03-02 <bench 3>"
        r["provenance"]["config"] = str(cfg.parent / "sub" / ".." / cfg.name)
        for v in r["views"]:
            v["image"] = str(cfg.parent / "sub" / ".." / "images" / "deep" / Path(v["image"]).name)

    result, page = _with_result(sim_run, tmp_path, edit)
    head = page[:page.index('id="verdict"')]
    assert "UR5e, wrist camera, 2025-03-02 &lt;bench 3&gt;" in head
    assert "/../" not in page and "sub/.." not in page
    for v in result["views"]:
        row = page[page.index(f'id="view-{v["index"]}"'):]
        shown = row[row.index("</b>"):row.index("</td>")].replace("<wbr>", "")  # the cell's text, not its title
        assert f"</b> images/deep/{Path(v['image']).name}<div" in shown
    assert "relative to the config's folder" in page


def test_description_reaches_result_json(tmp_path):
    simulate = pytest.importorskip("handeyecal.simulate")
    from handeyecal.io.config import load_config
    from handeyecal.pipeline import result_dict, run_calibration

    ds = tmp_path / "dataset"
    simulate.simulate_dataset(ds, setup="eye_in_hand", n_views=5, camera=simulate.default_camera(320, 240), seed=4,
                              n_failures=0)
    cfg_path = ds / "config.yaml"
    cfg_path.write_text('description: "bench 3, wrist camera"\n' + cfg_path.read_text())
    run = run_calibration(load_config(cfg_path), cache_dir=tmp_path / "cache", progress=False, workers=1)
    assert result_dict(run)["description"] == "bench 3, wrist camera"


def test_one_table_of_closed_forms_and_the_result(sim_run):
    page = build_report(sim_run).read_text(encoding="utf-8")
    result = json.loads((sim_run / "result.json").read_text())
    methods = list(result["validation"]["agreement"]["X_by_method"])
    assert len(methods) == 10 and set(result["candidates"]) < set(methods)
    assert page.count('class="grid small candidates"') == 1 and "Closed-form candidates" not in page
    table = page[page.index('class="grid small candidates"'):]
    table = table[:table.index("</table>")]
    names = re.findall(r"<tr[^>]*><td>([^<]+)</td>", table)
    assert sorted(names) == sorted(methods + [result["method"]])
    assert "the result" in table and "start of the refinement" in table


def test_findings_and_reasons_name_images_as_the_views_table_does(sim_run, tmp_path):
    def edit(r):
        img = r["views"][1]["image"]
        r["verdict"] = {"level": "usable", "reasons": ["x"], "details": [
            {"grade": "usable", "code": "loo_outlier", "what": "loo_outlier", "value": f"{img} is predicted 20 px off",
             "limit": None, "cause": None, "advice": None, "views": [1]}]}
        r["checks"]["findings"] = [{"code": "loo_outlier", "severity": "warning", "views": [1],
                                    "message": f"{img} (1 of 5 used views) is predicted much worse", "advice": ""}]

    result, page = _with_result(sim_run, tmp_path, edit)
    folder = str(Path(result["provenance"]["config"]).parent)  # the images are in images/ beside the config
    assert folder not in page.split('id="views"')[0]  # the folder is said once, in the views table's heading
    assert f"images/{Path(result['views'][1]['image']).name} is predicted 20 px off" in page
    assert f"images/{Path(result['views'][1]['image']).name} (1 of 5 used views)" in page


def test_coverage_section_reads_the_result(sim_run):
    """The Coverage section shows result.json's rotation-axis and image coverage and the predicted one-sigma of X
    against the number of views; the axis spread is the one the used views' flange poses give."""
    from handeyecal.diagnose.coverage import rotation_axis_coverage

    result = json.loads((sim_run / "result.json").read_text())
    cov = result["coverage"]
    used = [v for v in result["views"] if v["used"]]
    again = rotation_axis_coverage(result["setup"], np.array([v["T_base_ee"] for v in used]))
    np.testing.assert_allclose(cov["rotation_axes"]["eigenvalues"], again["eigenvalues"], atol=1e-12)
    assert 0 < cov["image"]["covered_fraction"] <= 1 and 0 < cov["image"]["hull_fraction"] <= 1
    curve = result["refinement"]["predicted_sigma_by_n"]
    assert curve[-1]["n"] == len(used)
    page = build_report(sim_run).read_text(encoding="utf-8")
    section = page[page.index('<section id="coverage"'):page.index("</section>", page.index('id="coverage"'))]
    assert f"{100 * cov['image']['covered_fraction']:.0f} % of the 12 × " in section
    assert f"{cov['rotation_axes']['eigenvalues'][0]:.2f}" in section
    assert f"with all {len(used)} used views" in section and 'id="fig-sigma-n"' in section
    assert 'href="#coverage"' in page
