"""Screenshots of the HTML report as a user first sees it, on a desktop (1400x900) and a phone (390x844).

Usage::

    python benchmarks/report_screenshots.py SHOTS_DIR [--work DIR] [--cases NAME ...] [--reuse]

Renders the reports of (a) the demo (``handeyecal demo``), (b) ViSP eye-to-hand and ViSP 2023 eye-in-hand from
``../shared/datasets`` (skipped when absent; configs of ``tests/realdata.py``), (c) a 40-view simulated set with
bad robot poses (``handeyecal simulate --views 40 --noise high``: 1 deg / 1 mm pose noise and 10 % outliers), each
through the command line as a user would run it. ``--reuse`` keeps the results already in ``--work`` and only
rebuilds their reports (``handeyecal report``) with the current code. For each report and size a full-page PNG
``SHOTS_DIR/<case>_<width>.png`` is written (pages taller than 16000 px are cut there), and a line says whether
the page scrolls sideways, where the verdict's reasons sit against the first export block, and any console message.
Needs Chromium (``tests/browser.py`` drives it over the DevTools pipe).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))
from browser import Browser, find_chromium  # noqa: E402
from realdata import DATASETS, DATASETS_DIR, dataset_config  # noqa: E402

SIZES = ((1400, 900, False), (390, 844, True))
CASES = ("demo", "visp_eye_to_hand", "visp_2023_eye_in_hand", "sim40_bad_poses")
DESCRIPTIONS = {
    "visp_eye_to_hand": "ViSP eye-to-hand sample: Franka arm holding an AprilTag, fixed camera (SOURCE.md)",
    "visp_2023_eye_in_hand": "ViSP 2023 tutorial snapshot: camera on a Franka arm, 9x6 chessboard (SOURCE.md)",
}

#: the probe: sideways scroll, the verdict's reasons against the first export block
PROBE = """(() => {
  const top = s => { const e = document.querySelector(s); return e ? e.getBoundingClientRect().top + scrollY : null; };
  return {scrollWidth: document.scrollingElement.scrollWidth, innerWidth: innerWidth,
          height: document.scrollingElement.scrollHeight,
          reasons: top("#verdict-banner"), firstExport: top("pre.code"), title: document.title};
})()"""


def _cli(*args: str) -> int:
    cmd = [sys.executable, "-m", "handeyecal.cli", *args]
    print("  $", "handeyecal", " ".join(args), flush=True)
    return subprocess.run(cmd, stdout=subprocess.DEVNULL).returncode


def run_case(name: str, work: Path, reuse: bool) -> Path | None:
    """The output folder of one case, calibrated now (or kept, with ``reuse``) and its report rebuilt."""
    out = work / name / "out"
    if reuse and (out / "result.json").is_file():
        _cli("report", str(out))
        return out
    if name == "demo":
        _cli("demo", "--out", str(out), "--quiet")
        return out
    if name == "sim40_bad_poses":
        data = work / name / "dataset"
        _cli("simulate", "--out", str(data), "--views", "40", "--noise", "high", "--seed", "3", "--overwrite")
        cfg = data / "config.yaml"
    else:
        if not (DATASETS_DIR / DATASETS[name][0]).is_dir():
            print(f"  {name}: dataset not found under {DATASETS_DIR}, skipped")
            return None
        cfg = dataset_config(name, work / name, top={"description": DESCRIPTIONS[name]})
    _cli("calibrate", str(cfg), "--out", str(out), "--quiet")
    return out if (out / "result.json").is_file() else None


def shoot(report: Path, shots: Path, name: str, chromium: str) -> None:
    """Full-page screenshots of ``report`` at each size, with the probe's findings printed."""
    for width, height, mobile in SIZES:
        with tempfile.TemporaryDirectory() as profile, Browser(chromium, profile) as b:
            b.open(report.as_uri(), width, height, mobile=mobile)
            p = b.evaluate(PROBE)
            png = shots / f"{name}_{width}.png"
            b.screenshot(png)
            console = b.console()
        # a phone widens its layout viewport (innerWidth) to overflowing content: compare with the screen's width
        wide = p["scrollWidth"] > width
        sideways = f"scrolls sideways ({p['scrollWidth']} px wide)" if wide else "no sideways scroll"
        order = ("verdict reasons above the first export block"
                 if p["reasons"] is not None and p["firstExport"] is not None and p["reasons"] < p["firstExport"]
                 else f"verdict at y={p['reasons']}, first export block at y={p['firstExport']}")
        print(f"  {png.name}: {width}x{p['height']}, {sideways}")
        print(f"    {order}; title {json.dumps(p['title'])}; console: {console or 'nothing'}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("shots", type=Path, help="folder for the PNG files")
    ap.add_argument("--work", type=Path, default=Path(tempfile.gettempdir()) / "handeyecal-report-shots",
                    help="folder for the datasets and results (default: a folder in the temp dir)")
    ap.add_argument("--cases", nargs="+", choices=CASES, default=list(CASES))
    ap.add_argument("--reuse", action="store_true", help="keep results in --work, rebuild the reports only")
    args = ap.parse_args(argv)
    chromium = find_chromium()
    if chromium is None:
        print("chromium not found", file=sys.stderr)
        return 2
    args.shots.mkdir(parents=True, exist_ok=True)
    for name in args.cases:
        print(name, flush=True)
        out = run_case(name, args.work, args.reuse)
        if out is not None and (out / "report.html").is_file():
            shoot(out / "report.html", args.shots, name, chromium)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
