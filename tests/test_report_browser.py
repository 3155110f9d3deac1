"""The report in a real browser (headless Chromium): it renders with no console error and nothing blocked, every
inline image decodes, the sections come in order without horizontal overflow, and a full-page screenshot is kept in
``test-artifacts/report.png``.

Skipped when Chromium is not installed (``.ci/chromium.sh`` installs it in CI).
"""

from __future__ import annotations

import json
import re
import shutil
import subprocess
from html.parser import HTMLParser
from pathlib import Path

import pytest

from handeyecal.report import build_report, write_thumbnails

ROOT = Path(__file__).resolve().parents[1]
ARTIFACTS = ROOT / "test-artifacts"


def _chromium() -> str | None:
    for name in ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable"):
        path = shutil.which(name)
        if path:
            return path
    return "/usr/bin/chromium" if Path("/usr/bin/chromium").exists() else None


CHROMIUM = _chromium()
pytestmark = pytest.mark.skipif(CHROMIUM is None, reason="chromium not installed (run .ci/chromium.sh)")


def _run_chromium(url: str, profile: Path, *args: str, width: int = 1280, height: int = 4000) -> tuple[str, str]:
    cmd = [
        str(CHROMIUM), "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
        "--disable-background-networking", "--disable-component-update", "--disable-sync", "--hide-scrollbars",
        f"--user-data-dir={profile}", f"--window-size={width},{height}", "--enable-logging=stderr", "--v=0",
        "--virtual-time-budget=10000", *args, url,
    ]  # fmt: skip
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=90)
    except subprocess.TimeoutExpired:
        pytest.fail(f"chromium did not finish within 90 s: {' '.join(cmd)}")
    assert proc.returncode == 0, f"chromium exit {proc.returncode}: {proc.stderr[-2000:]}"
    return proc.stdout, proc.stderr


def _console(stderr: str) -> list[str]:
    """Messages the page wrote to the browser console (``INFO:CONSOLE`` lines)."""
    return [line for line in stderr.splitlines() if ":CONSOLE" in line]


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


class _Dom(HTMLParser):
    def __init__(self) -> None:
        super().__init__()
        self.tags: list[tuple[str, dict[str, str | None]]] = []

    def handle_starttag(self, tag, attrs):
        self.tags.append((tag, dict(attrs)))


_PROBE = """<script>
window.addEventListener("load", () => {
  const imgs = Array.from(document.images);
  const broken = imgs.filter(i => !(i.complete && i.naturalWidth > 0)).map(i => i.alt);
  const top = id => { const e = document.getElementById(id); return e ? e.getBoundingClientRect().top : -1; };
  const probe = {
    images: imgs.length, broken: broken,
    order: ["result", "verdict", "views", "figures", "details"].map(top),
    scrollWidth: document.documentElement.scrollWidth, innerWidth: window.innerWidth,
    height: document.documentElement.scrollHeight,
    rows: document.querySelectorAll("table.views tbody tr").length,
  };
  document.body.setAttribute("data-probe", JSON.stringify(probe));
});
</script>"""


def test_renders_without_console_errors(report, tmp_path):
    dom, stderr = _run_chromium(report.as_uri(), tmp_path / "profile", "--dump-dom")
    console = _console(stderr)
    assert not [m for m in console if "Content Security Policy" in m or "Uncaught" in m or "ERROR" in m], console
    doc = _Dom()
    doc.feed(dom)
    ids = {a.get("id") for _, a in doc.tags}
    assert {"result", "verdict", "views", "figures", "details", "ros2-cmd"} <= ids
    result = json.loads((report.parent / "result.json").read_text())
    rows = [a["id"] for t, a in doc.tags if t == "tr" and (a.get("id") or "").startswith("view-")]
    assert rows == [f"view-{v['index']}" for v in result["views"]]
    assert "static_transform_publisher" in dom and result["hand_eye"]["name"] in dom


def test_images_decode_layout_and_screenshot(report, tmp_path):
    # a copy with a probe script (the report itself forbids scripts) that measures the rendered page
    page = report.read_text(encoding="utf-8")
    probe_page = page.replace("default-src 'none';", "default-src 'none'; script-src 'unsafe-inline';", 1)
    probe_page = probe_page.replace("</body>", _PROBE + "</body>", 1)
    probe_file = report.parent / "report_probe.html"
    probe_file.write_text(probe_page, encoding="utf-8")
    dom, stderr = _run_chromium(probe_file.as_uri(), tmp_path / "profile", "--dump-dom")
    m = re.search(r'data-probe="([^"]*)"', dom)
    assert m, f"the probe did not run: {_console(stderr)}"
    import html

    probe = json.loads(html.unescape(m.group(1)))
    result = json.loads((report.parent / "result.json").read_text())
    n_views = len(result["views"])
    assert probe["broken"] == [], probe["broken"]
    assert probe["images"] == n_views + 6  # a thumbnail per view and six SVG figures (the scene is a canvas)
    assert probe["rows"] == n_views
    order = probe["order"]
    assert all(t >= 0 for t in order) and order == sorted(order), order  # result, verdict, views, figures, details
    assert probe["scrollWidth"] <= probe["innerWidth"], probe  # nothing wider than a 1280 px window

    # full-page screenshot of the report itself, kept as a test artefact
    ARTIFACTS.mkdir(exist_ok=True)
    shot = ARTIFACTS / "report.png"
    shot.unlink(missing_ok=True)
    height = min(int(probe["height"]) + 40, 16000)
    _run_chromium(report.as_uri(), tmp_path / "profile2", f"--screenshot={shot}", height=height)
    import cv2

    img = cv2.imread(str(shot))
    assert img is not None and img.shape[1] == 1280 and img.shape[0] == height
    top = img[:400]
    assert (top < 100).any() and (top > 230).mean() > 0.5  # dark text on a light page
    # the thumbnails' red crosses and green circles reached the screen
    b, g, r = (img[..., k].astype(int) for k in range(3))
    assert ((r > 180) & (g < 90) & (b < 90)).sum() > 100
    assert ((g > 150) & (r < 120) & (b < 120)).sum() > 100


def _scene_canvas(dom: str) -> dict[str, str | None]:
    doc = _Dom()
    doc.feed(dom)
    canvases = [a for t, a in doc.tags if t == "canvas" and "scene3d" in (a.get("class") or "")]
    assert len(canvases) == 1
    return canvases[0]


def test_scene_script_runs_under_the_csp_and_draws(report, tmp_path):
    """The rotatable scene's one inline script runs (its hash is in the CSP): no console error, every segment drawn,
    the frusta on screen; a script that is not the hashed one is refused (the CSP is enforced, not decorative)."""
    dom, stderr = _run_chromium(report.as_uri(), tmp_path / "profile", "--dump-dom")
    console = _console(stderr)
    assert not [m for m in console if "Content Security Policy" in m or "Uncaught" in m or "ERROR" in m], console
    canvas = _scene_canvas(dom)
    assert int(canvas["data-segments"]) > 50
    assert canvas.get("data-drawn") == canvas["data-segments"]
    # one character changed in the script: the browser refuses it
    page = report.read_text(encoding="utf-8")
    tampered = report.parent / "report_tampered.html"
    tampered.write_text(page.replace('"use strict";', '"use strict"; ', 1), encoding="utf-8")
    dom, stderr = _run_chromium(tampered.as_uri(), tmp_path / "profile3", "--dump-dom")
    assert _scene_canvas(dom).get("data-drawn") is None
    assert any("Content Security Policy" in m for m in _console(stderr))
    # the frusta's purple reached the screen: many more purple pixels than on the page whose script was refused
    import cv2

    def purple(page_file: Path, profile: str) -> int:
        shot = tmp_path / f"{profile}.png"
        _run_chromium(page_file.as_uri(), tmp_path / profile, f"--screenshot={shot}", height=12000)
        img = cv2.imread(str(shot)).astype(int)
        b, g, r = img[..., 0], img[..., 1], img[..., 2]
        return int(((abs(r - 0x7B) < 40) & (abs(g - 0x3F) < 40) & (abs(b - 0xB5) < 40)).sum())

    drawn, refused = purple(report, "shot1"), purple(tampered, "shot2")
    assert drawn > refused + 800, (drawn, refused)


def test_figures_stay_readable_on_a_phone_without_overflowing_the_page(report, tmp_path):
    """At phone width each figure keeps a readable width (760 CSS px, or its own if smaller) and scrolls inside its
    box; the figures section does not make the page scroll sideways."""
    page = report.read_text(encoding="utf-8")
    probe_page = re.sub(r"script-src [^\"]*", "script-src 'unsafe-inline'", page, count=1)
    probe_page = probe_page.replace("</body>", """<script>
window.addEventListener("load", () => {
  const figs = Array.from(document.querySelectorAll("#figures figure img")).map(i => i.getBoundingClientRect().width);
  const sec = document.getElementById("figures");
  document.body.setAttribute("data-probe", JSON.stringify({figs: figs, inner: window.innerWidth,
    section: sec.scrollWidth, sectionBox: sec.clientWidth}));
});
</script></body>""", 1)
    probe_file = report.parent / "report_phone_probe.html"
    probe_file.write_text(probe_page, encoding="utf-8")
    dom, stderr = _run_chromium(probe_file.as_uri(), tmp_path / "profile", "--dump-dom", width=390, height=844)
    m = re.search(r'data-probe="([^"]*)"', dom)
    assert m, f"the probe did not run: {_console(stderr)}"
    import html

    probe = json.loads(html.unescape(m.group(1)))
    assert probe["inner"] < 760  # a narrow window
    assert len(probe["figs"]) >= 5 and all(w >= 600 for w in probe["figs"]), probe
    assert probe["section"] <= probe["sectionBox"], probe  # the wide figures scroll inside their own boxes
