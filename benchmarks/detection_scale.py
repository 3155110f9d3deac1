"""Benchmark: chessboard detection searched at half resolution first vs. at full resolution, in the same run.

Usage::

    python benchmarks/detection_scale.py                         # the real chessboard datasets + a rendered one
    python benchmarks/detection_scale.py --sim-views 40 --sim-dir DIR

For every chessboard dataset of ``tests/realdata.py`` (skipped when absent) and a dataset rendered by the simulator
(``handeyecal simulate``, 1280 x 960, whose ``ground_truth.json`` has the true corner pixels), every image is
detected both ways (``handeyecal.detect.detectors._detect_chessboard`` with ``reduced=True``, the default, and
``reduced=False``, the detector before it searched at half resolution), interleaved image by image. It prints:

- CPU ms per image of each (``time.process_time``, one process, the image already decoded) and their ratio;
- the views found by each (the reduced search falls back to full resolution, so it never finds fewer);
- the difference between the two corner sets of the views both found (median and max over the corners, px);
- on the rendered dataset, each one's corner error against the true corners (RMS and max, px).
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests"))

from realdata import DATASETS, DATASETS_DIR  # noqa: E402


def _compare(name: str, paths: list[Path], target, truth: list[np.ndarray] | None = None,
             spoiled: set[int] = frozenset()) -> dict:
    """Both detections of every image; ``truth``: the true corners per image (NaN where absent), ``spoiled``: the
    images the simulator spoiled on purpose (motion blur, ...), left out of the truth statistics."""
    from handeyecal.detect.detectors import _detect_chessboard, to_gray

    t = {True: 0.0, False: 0.0}
    dets: dict[bool, list] = {True: [], False: []}
    for p in paths:
        gray = to_gray(cv2.imread(str(p), cv2.IMREAD_UNCHANGED))
        for reduced in (True, False):
            t0 = time.process_time()
            dets[reduced].append(_detect_chessboard(gray, target, str(p), reduced=reduced))
            t[reduced] += time.process_time() - t0
    diffs, err, differing = [], {True: [], False: []}, []
    for k, (a, b) in enumerate(zip(dets[True], dets[False], strict=True)):
        if a.ok and b.ok:
            diffs.append(np.linalg.norm(a.uv - b.uv, axis=1))
            if diffs[-1].max() > 0.01:
                how = a.detector if a.detector == b.detector else f"{a.detector} vs {b.detector}"
                differing.append(f"{Path(paths[k]).name}{' (spoiled)' if k in spoiled else ''}: "
                                 f"{diffs[-1].max():.3f} px, {how}")
        if truth is not None and k not in spoiled:
            for reduced, d in ((True, a), (False, b)):
                if d.ok:
                    err[reduced].append(np.linalg.norm(d.uv - truth[k][d.point_ids], axis=1))
    d = np.concatenate(diffs) if diffs else np.zeros(0)
    row = {"name": name, "n": len(paths), "ms_reduced": 1e3 * t[True] / len(paths),
           "ms_full": 1e3 * t[False] / len(paths), "found_reduced": sum(x.ok for x in dets[True]),
           "found_full": sum(x.ok for x in dets[False]), "d_med": float(np.median(d)) if d.size else float("nan"),
           "d_max": float(np.max(d)) if d.size else float("nan"), "differing": differing}
    for reduced in (True, False):
        e = np.concatenate(err[reduced]) if err[reduced] else np.zeros(0)
        key = "reduced" if reduced else "full"
        row[f"rms_{key}"] = float(np.sqrt(np.mean(e**2))) if e.size else float("nan")
        row[f"max_{key}"] = float(np.max(e)) if e.size else float("nan")
    return row


def main(argv: list[str] | None = None) -> int:
    from handeyecal.io.config import load_config
    from handeyecal.simulate.dataset import read_ground_truth

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--sim-views", type=int, default=30, help="views of the rendered dataset (default: %(default)s)")
    p.add_argument("--sim-dir", type=Path, default=None, help="render into (or reuse) this folder")
    args = p.parse_args(argv)

    rows = []
    with tempfile.TemporaryDirectory(prefix="handeyecal-detscale-") as tmp:
        from realdata import dataset_config

        for name, (folder, cfg, _, _) in DATASETS.items():
            if cfg["target"]["type"] != "chessboard":
                continue
            if not (DATASETS_DIR / folder).resolve().is_dir():
                print(f"skipping {name}: dataset not available")
                continue
            c = load_config(dataset_config(name, Path(tmp)))
            rows.append(_compare(name, list(c.image_paths), c.target))
        sim = args.sim_dir or Path(tmp) / "sim"
        if not (sim / "config.yaml").is_file():
            subprocess.run([sys.executable, "-m", "handeyecal", "simulate", "--out", str(sim), "--views",
                            str(args.sim_views), "--overwrite"], check=True, stdout=subprocess.DEVNULL)
        gt = read_ground_truth(sim)
        truth = []
        for ids, uv in zip(gt.point_ids, gt.point_uv, strict=True):
            full = np.full((len(gt.target.object_points()), 2), np.nan)
            full[ids] = uv
            truth.append(full)
        rows.append(_compare(f"simulated ({len(gt.images)} views)", [sim / i for i in gt.images], gt.target, truth,
                             set(gt.failures)))

    print()
    print("Chessboard detection: half-resolution search first (then full) vs. full-resolution search; CPU ms per "
          "image (decoded); corners both found: |reduced - full| px; rendered: error against the true corners px "
          "(views the simulator spoiled on purpose left out).")
    head = (f"{'dataset':<24} | {'ms reduced':>10} {'ms full':>8} {'ratio':>6} | {'found':>11} | {'diff med':>8} "
            f"{'max':>7} | {'true RMS red/full':>17} {'max red/full':>13}")
    print(head)
    print("-" * len(head))
    for r in rows:
        found = f"{r['found_reduced']}/{r['found_full']} of {r['n']}"
        truth = (f"{r['rms_reduced']:>8.4f}/{r['rms_full']:<8.4f} {r['max_reduced']:>6.3f}/{r['max_full']:<6.3f}"
                 if np.isfinite(r["rms_full"]) else "")
        print(f"{r['name']:<24} | {r['ms_reduced']:>10.1f} {r['ms_full']:>8.1f} {r['ms_reduced'] / r['ms_full']:>6.2f} "
              f"| {found:>11} | {r['d_med']:>8.4f} {r['d_max']:>7.4f} | {truth}")
    for r in rows:
        for line in r["differing"]:
            print(f"  {r['name']}: corners differ by more than 0.01 px in {line}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
