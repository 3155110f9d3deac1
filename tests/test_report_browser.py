"""The report in a real browser (headless Chromium, driven over the DevTools pipe by ``tests/browser.py``): at a
desktop 1400x900 and a phone 390x844 viewport it renders with no console error and nothing blocked, every inline
image decodes, the verdict and its reasons come before the first copy-paste export block, the sections come in
order, nothing scrolls sideways (wide tables scroll inside their own box), no column header is broken mid-word
and no table cell's content runs past its edge. Full-page screenshots are kept in
``test-artifacts/report_<width>.png``.

Skipped when Chromium is not installed (``.ci/chromium.sh`` installs it in CI).
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from browser import Browser, find_chromium
from handeyecal.report import build_report, write_thumbnails

ROOT = Path(__file__).resolve().parents[1]
ARTIFACTS = ROOT / "test-artifacts"
CHROMIUM = find_chromium()
pytestmark = pytest.mark.skipif(CHROMIUM is None, reason="chromium not installed (run .ci/chromium.sh)")

SECTIONS = ["verdict", "unused", "result", "checks", "views", "figures", "details"]


@pytest.fixture(scope="module")
def report(tmp_path_factory) -> Path:
    simulate = pytest.importorskip("handeyecal.simulate")
    from handeyecal.io.config import load_config
    from handeyecal.pipeline import run_calibration, write_outputs

    root = tmp_path_factory.mktemp("report_browser")
    ds = root / "dataset"
    simulate.simulate_dataset(ds, setup="eye_in_hand", n_views=6, camera=simulate.default_camera(480, 360), seed=11,
                              n_failures=1, failure_kinds=("motion_blur",))
    cfg = load_config(ds / "config.yaml")
    out = root / "out"
    run = run_calibration(cfg, cache_dir=out / "cache", progress=False, workers=1)
    data = write_outputs(run, out, command=["handeyecal", "calibrate", str(ds / "config.yaml"), "--out", str(out)])
    write_thumbnails(data, run.detections, cfg.image_paths, out)
    return build_report(out)


#: Measures the rendered page (evaluated over DevTools, outside the page's CSP; the page runs only the scene's script).
_PROBE = """(() => {
  const imgs = Array.from(document.images);
  const top = s => { const e = document.querySelector(s); return e ? e.getBoundingClientRect().top + scrollY : -1; };
  const broken = [];  // words (hyphen-free runs) of column headers laid out on two lines
  for (const th of document.querySelectorAll("th")) {
    const walk = document.createTreeWalker(th, NodeFilter.SHOW_TEXT);
    for (let n = walk.nextNode(); n; n = walk.nextNode()) {
      for (const m of n.data.matchAll(/[^\\s-]+/g)) {  // a break after a hyphen is not mid-word
        const r = document.createRange();
        r.setStart(n, m.index); r.setEnd(n, m.index + m[0].length);
        const lines = new Set(Array.from(r.getClientRects()).filter(x => x.width > 0).map(x => Math.round(x.top)));
        if (lines.size > 1) broken.push(m[0]);
      }
    }
  }
  return {
    images: imgs.length, undecoded: imgs.filter(i => !(i.complete && i.naturalWidth > 0)).map(i => i.alt),
    order: SECTIONS.map(id => top("#" + id)),
    reasons: top("#verdict-banner"), firstExport: top("pre.code"),
    scrollWidth: document.scrollingElement.scrollWidth, innerWidth: innerWidth,
    rows: document.querySelectorAll("table.views tbody tr").length, brokenHeaders: broken,
    // table cells whose content runs past their own edge (cut off, or under the next cell)
    clipped: Array.from(document.querySelectorAll("td, th")).filter(c => c.getClientRects().length
      && c.scrollWidth > c.clientWidth + 1).map(c => c.textContent.slice(0, 40)),
    // the warnings, checks and views tables fit the screen (on a phone: one card per row), never scroll
    wideTables: Array.from(document.querySelectorAll("table.stack")).filter(t =>
      t.getBoundingClientRect().right > innerWidth + 1).map(t => t.className),
    ids: Array.from(document.querySelectorAll("[id]")).map(e => e.id), title: document.title,
  };
})()""".replace("SECTIONS", json.dumps(SECTIONS))


@pytest.mark.parametrize("width,height,mobile", [(1400, 900, False), (390, 844, True)], ids=["desktop", "phone"])
def test_layout_in_chromium(report, tmp_path, width, height, mobile):
    result = json.loads((report.parent / "result.json").read_text())
    ARTIFACTS.mkdir(exist_ok=True)
    shot = ARTIFACTS / f"report_{width}.png"
    shot.unlink(missing_ok=True)
    with Browser(CHROMIUM, tmp_path / "profile") as b:
        b.open(report.as_uri(), width, height, mobile=mobile)
        p = b.evaluate(_PROBE)
        size = b.screenshot(shot)
        console = b.console()
    assert console == [], console  # no CSP violation, no error, nothing logged
    n_views = len(result["views"])
    assert p["undecoded"] == [] and p["images"] >= n_views + 3  # a thumbnail per view and the figures
    assert p["rows"] == n_views
    assert {"ros2-cmd", "verdict-banner", "toc", "checks-table"} <= set(p["ids"])
    assert [i for i in p["ids"] if i.startswith("view-")] == [f"view-{v['index']}" for v in result["views"]]
    order = p["order"]
    assert all(t >= 0 for t in order) and order == sorted(order), dict(zip(SECTIONS, order, strict=True))
    assert 0 <= p["reasons"] < p["firstExport"], p  # the verdict's reasons before the first copy-paste block
    # no sideways scroll (a phone widens innerWidth to overflowing content: compare with the screen's width)
    assert p["scrollWidth"] <= width and p["innerWidth"] == width, p
    assert p["brokenHeaders"] == [], p["brokenHeaders"]
    assert p["clipped"] == [] and p["wideTables"] == [], (p["clipped"], p["wideTables"])
    level = (result.get("verdict") or {}).get("level")
    assert p["title"].startswith("DO NOT USE") == (level == "do_not_use")

    import cv2

    img = cv2.imread(str(shot))
    assert img is not None and (img.shape[1], img.shape[0]) == size and img.shape[1] == width
    top = img[:400]
    assert (top < 100).any() and (top > 230).mean() > 0.5  # dark text on a light page
    # the thumbnails' red crosses and green circles reached the screen
    b_, g, r = (img[..., k].astype(int) for k in range(3))
    assert ((r > 180) & (g < 90) & (b_ < 90)).sum() > 100
    assert ((g > 150) & (r < 120) & (b_ < 120)).sum() > 100


_SCENE_PROBE = """(() => {
  const cv = document.querySelector("canvas.scene3d");
  if (!cv) return null;
  const out = {segments: cv.getAttribute("data-segments"), drawn: cv.getAttribute("data-drawn"), after: {}};
  if (out.drawn === null) return out;
  for (const b of document.querySelectorAll("#fig-scene button[data-view]")) {
    cv.removeAttribute("data-drawn"); b.click(); out.after[b.dataset.view] = cv.getAttribute("data-drawn");
  }
  const r = cv.getBoundingClientRect();
  cv.dispatchEvent(new PointerEvent("pointerdown", {clientX: r.left + 50, clientY: r.top + 50, pointerId: 1}));
  cv.removeAttribute("data-drawn");
  cv.dispatchEvent(new PointerEvent("pointermove", {clientX: r.left + 90, clientY: r.top + 80, pointerId: 1}));
  cv.dispatchEvent(new PointerEvent("pointerup", {pointerId: 1}));
  out.after.drag = cv.getAttribute("data-drawn");
  cv.removeAttribute("data-drawn");
  cv.dispatchEvent(new WheelEvent("wheel", {deltaY: -200, cancelable: true}));
  out.after.wheel = cv.getAttribute("data-drawn");
  return out;
})()"""


def _purple_pixels(shot: Path) -> int:
    import cv2

    img = cv2.imread(str(shot)).astype(int)
    b, g, r = img[..., 0], img[..., 1], img[..., 2]
    return int(((abs(r - 0x7B) < 40) & (abs(g - 0x3F) < 40) & (abs(b - 0xB5) < 40)).sum())


def test_scene_script_runs_under_the_csp_and_draws(report, tmp_path):
    """The rotatable scene's one inline script runs (its hash is in the CSP): no console message, every segment
    drawn, redrawn by the view buttons, a drag and the wheel, the frusta on screen; a script that is not the hashed
    one is refused (the CSP is enforced, not decorative)."""
    with Browser(CHROMIUM, tmp_path / "profile") as b:
        b.open(report.as_uri(), 1400, 900)
        p = b.evaluate(_SCENE_PROBE)
        b.open(report.as_uri(), 1400, 900)  # fresh, for the screenshot
        b.screenshot(tmp_path / "drawn.png")
        console = b.console()
    assert console == [], console
    assert p is not None and int(p["segments"]) > 50 and p["drawn"] == p["segments"], p
    assert p["after"] == dict.fromkeys(("persp", "top", "front", "side", "drag", "wheel"), p["segments"]), p
    # one character changed in the script: the browser refuses it
    page = report.read_text(encoding="utf-8")
    tampered = report.parent / "report_tampered.html"
    tampered.write_text(page.replace('"use strict";', '"use strict"; ', 1), encoding="utf-8")
    with Browser(CHROMIUM, tmp_path / "profile2") as b:
        b.open(tampered.as_uri(), 1400, 900)
        q = b.evaluate(_SCENE_PROBE)
        b.screenshot(tmp_path / "refused.png")
        console = b.console()
    assert q is not None and q["drawn"] is None, q
    assert any("Content Security Policy" in m for m in console), console
    # the frusta's purple reached the screen: many more purple pixels than on the page whose script was refused
    drawn, refused = _purple_pixels(tmp_path / "drawn.png"), _purple_pixels(tmp_path / "refused.png")
    assert drawn > refused + 800, (drawn, refused)


def test_figures_stay_readable_on_a_phone(report, tmp_path):
    """At phone width each figure keeps a readable width (760 CSS px, or its own if smaller) and scrolls inside its
    box instead of shrinking its text to a few pixels; the figures section does not scroll sideways."""
    with Browser(CHROMIUM, tmp_path / "profile") as b:
        b.open(report.as_uri(), 390, 844, mobile=True)
        p = b.evaluate("""(() => {
          const sec = document.getElementById("figures");
          return {figs: Array.from(sec.querySelectorAll("figure img")).map(i => i.getBoundingClientRect().width),
                  section: sec.scrollWidth, box: sec.clientWidth, canvas: sec.querySelector("canvas").clientWidth};
        })()""")
    assert len(p["figs"]) >= 5 and all(w >= 600 for w in p["figs"]), p
    assert p["section"] <= p["box"] and 0 < p["canvas"] <= p["box"], p  # wide figures scroll in their own boxes
