"""Benchmark: handeyecal's whole pipeline against a plain OpenCV script, on the public datasets, in the same run.

Usage::

    python benchmarks/pipeline.py                          # every dataset found in ../shared/datasets
    python benchmarks/pipeline.py --datasets leo038 pumpkin --repeat 3

For each dataset of ``tests/realdata.py`` (skipped with a message when its folder is absent) it measures:

- detection, ms per image: ``handeyecal.detect.detect_images`` with one worker and with the default worker count
  (one per core; includes starting the spawn process pool), and the plain script's ``cv2.imread`` + detector;
- the whole run, s: handeyecal's ``load_config`` + ``run_calibration`` + ``write_outputs`` (without and with
  ``report.html``), and the plain script: ``load_config`` + ``load_pose_tables`` (the same parsing, so that the
  comparison is of the pipeline), ``cv2.imread``, ``findChessboardCorners`` + ``cornerSubPix`` /
  ``CharucoDetector`` / ``ArucoDetector`` (single tag, ``solvePnP`` with ``SOLVEPNP_IPPE_SQUARE``),
  ``calibrateCamera`` when the dataset gives no intrinsics, ``solvePnP`` per view, ``calibrateHandEye`` (Park).

handeyecal's whole run does more than the plain script: the maximum-likelihood refinement on the corner
reprojection error, the leave-one-out validation, the checks and the verdict (and the exports and thumbnails).
The last two columns give how far the plain script's X is from handeyecal's (rotation deg, translation mm), to show
that the plain script produced a comparable answer; neither is ground truth.

Times are medians over ``--repeat`` runs; nothing is cached between runs (``cache_dir=None``).

The whole-run table (``--tables whole``; the chessboard datasets) times each as a fresh process, the way a user
runs it, interleaved in each repeat (the machine's load varies): the plain script (``python benchmarks/pipeline.py
--plain CONFIG``), ``handeyecal calibrate CONFIG --out DIR`` without a detection cache, and the re-run with the
cache the first run wrote. It prints wall and CPU seconds (the children's user + system time) and the goals'
ratios: calibrate / plain script (goal <= 1) and the cached re-run / half the plain script (goal <= 1).
"""

from __future__ import annotations

import argparse
import os
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests"))

from realdata import DATASETS, DATASETS_DIR, dataset_config  # noqa: E402


def _median_time(fn, repeat: int) -> tuple[float, object]:
    """Median wall time of ``fn()`` over ``repeat`` calls, seconds, and the last return value."""
    times, out = [], None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), out


# ----------------------------------------------------------------------------------------------------------------
# the plain OpenCV script, written the way a user would
# ----------------------------------------------------------------------------------------------------------------
def _opencv_detector(target):
    """A function ``gray (H, W) uint8 -> (object points (N, 3) m, image points (N, 2) px, pnp flag) or None``."""
    if target.type == "chessboard":
        pattern = (int(target.cols), int(target.rows))
        objp = np.zeros((pattern[0] * pattern[1], 3), np.float32)
        objp[:, :2] = np.mgrid[0 : pattern[0], 0 : pattern[1]].T.reshape(-1, 2) * target.square
        criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 30, 0.001)

        def detect(gray):
            found, corners = cv2.findChessboardCorners(
                gray, pattern, flags=cv2.CALIB_CB_ADAPTIVE_THRESH + cv2.CALIB_CB_NORMALIZE_IMAGE
            )
            if not found:
                return None
            corners = cv2.cornerSubPix(gray, corners, (11, 11), (-1, -1), criteria)
            return objp, corners.reshape(-1, 2), cv2.SOLVEPNP_ITERATIVE

        return detect
    if target.type == "charuco":
        dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, target.dictionary))
        board = cv2.aruco.CharucoBoard((int(target.cols), int(target.rows)), target.square, target.marker, dictionary)
        detector = cv2.aruco.CharucoDetector(board)
        board_corners = np.asarray(board.getChessboardCorners(), np.float32)

        def detect(gray):
            corners, ids, _, _ = detector.detectBoard(gray)
            if ids is None or len(ids) < 6:
                return None
            return board_corners[ids.ravel()], corners.reshape(-1, 2), cv2.SOLVEPNP_ITERATIVE

        return detect
    if target.type == "apriltag":
        dictionary = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11)
        detector = cv2.aruco.ArucoDetector(dictionary, cv2.aruco.DetectorParameters())
        s = target.marker / 2
        tag = np.array([[-s, s, 0], [s, s, 0], [s, -s, 0], [-s, -s, 0]], np.float32)  # IPPE_SQUARE's order

        def detect(gray):
            corners, ids, _ = detector.detectMarkers(gray)
            if ids is None or target.tag_id not in ids.ravel():
                return None
            k = int(np.flatnonzero(ids.ravel() == target.tag_id)[0])
            return tag, corners[k].reshape(-1, 2), cv2.SOLVEPNP_IPPE_SQUARE

        return detect
    raise ValueError(f"no plain OpenCV script for target type {target.type!r}")


def _opencv_detect_all(paths, target) -> list:
    detect = _opencv_detector(target)
    out = []
    for p in paths:
        gray = cv2.imread(str(p), cv2.IMREAD_GRAYSCALE)
        out.append(detect(gray))
    return out


def _opencv_run(config_path: Path) -> tuple[np.ndarray, int]:
    """The plain script: X (4, 4) (``T_ee_cam`` eye-in-hand, ``T_base_cam`` eye-to-hand) and the views used."""
    from handeyecal.io.config import load_config, load_pose_tables

    cfg = load_config(config_path)
    robot, _ = load_pose_tables(cfg)
    paths = cfg.image_paths
    dets = _opencv_detect_all(paths, cfg.target)
    if cfg.camera is not None:
        K, dist = cfg.camera.K, cfg.camera.dist
    else:
        h, w = cv2.imread(str(paths[0]), cv2.IMREAD_GRAYSCALE).shape
        ok = [d for d in dets if d is not None]
        _, K, dist, _, _ = cv2.calibrateCamera(
            [d[0] for d in ok], [d[1].astype(np.float32) for d in ok], (w, h), None, None
        )
    R_g2b, t_g2b, R_t2c, t_t2c = [], [], [], []
    for d, T_base_ee in zip(dets, robot.T, strict=True):
        if d is None:
            continue
        obj, img, flag = d
        ok, rvec, tvec = cv2.solvePnP(obj, img.astype(np.float64), K, dist, flags=flag)
        if not ok:
            continue
        # eye-to-hand (OpenCV's documentation): pass base2gripper = inv(T_base_ee); it returns cam2base
        E = T_base_ee if cfg.setup == "eye_in_hand" else np.linalg.inv(T_base_ee)
        R_g2b.append(E[:3, :3])
        t_g2b.append(E[:3, 3])
        R_t2c.append(cv2.Rodrigues(rvec)[0])
        t_t2c.append(tvec)
    R, t = cv2.calibrateHandEye(R_g2b, t_g2b, R_t2c, t_t2c, method=cv2.CALIB_HAND_EYE_PARK)
    X = np.eye(4)
    X[:3, :3], X[:3, 3] = R, t.ravel()
    return X, len(R_g2b)


# ----------------------------------------------------------------------------------------------------------------
# handeyecal
# ----------------------------------------------------------------------------------------------------------------
def _ours_run(config_path: Path, out_dir: Path, report: bool):
    from handeyecal.io.config import load_config
    from handeyecal.pipeline import run_calibration, write_outputs

    run = run_calibration(load_config(config_path), cache_dir=None, progress=False)
    write_outputs(run, out_dir, report=report)
    return run


def bench_dataset(name: str, tmp: Path, repeat: int) -> dict:
    from handeyecal.detect import detect_images
    from handeyecal.io.config import load_config

    cfg_path = dataset_config(name, tmp / name)
    cfg = load_config(cfg_path)
    paths, target = list(cfg.image_paths), cfg.target
    n = len(paths)
    t_det1, _ = _median_time(lambda: detect_images(paths, target, workers=1, progress=False, cache_dir=None), repeat)
    t_detn, _ = _median_time(lambda: detect_images(paths, target, progress=False, cache_dir=None), repeat)
    t_detcv, _ = _median_time(lambda: _opencv_detect_all(paths, target), repeat)
    t_run, run = _median_time(lambda: _ours_run(cfg_path, tmp / name / "out", False), repeat)
    t_run_rep, _ = _median_time(lambda: _ours_run(cfg_path, tmp / name / "out_report", True), repeat)
    t_cv, (X_cv, n_cv) = _median_time(lambda: _opencv_run(cfg_path), repeat)
    X = run.result.X
    dR = np.rad2deg(np.arccos(np.clip((np.trace(X[:3, :3].T @ X_cv[:3, :3]) - 1) / 2, -1.0, 1.0)))
    dt = np.linalg.norm(X[:3, 3] - X_cv[:3, 3]) * 1e3
    return {
        "name": name, "images": n, "used": run.n_used, "used_cv": n_cv,
        "det1": t_det1 / n * 1e3, "detn": t_detn / n * 1e3, "detcv": t_detcv / n * 1e3,
        "run": t_run, "run_rep": t_run_rep, "cv": t_cv, "dR": dR, "dt": dt,
    }


# ----------------------------------------------------------------------------------------------------------------
# the whole run as fresh processes
# ----------------------------------------------------------------------------------------------------------------
def _timed_process(cmd: list[str], env: dict[str, str]) -> tuple[float, float]:
    """Wall and CPU seconds (user + system, the process and its children) of running ``cmd`` to completion."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, env=env)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if proc.returncode not in (0, 3):  # 3: the result's verdict is "do not use", still a complete run
        raise RuntimeError(f"{' '.join(cmd)} failed ({proc.returncode}): {proc.stderr[-2000:]}")
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu


def bench_whole_run(name: str, tmp: Path, repeat: int) -> dict:
    """Medians of the plain script, ``handeyecal calibrate`` (no cache) and its cached re-run, as fresh processes,
    interleaved in each repeat."""
    cfg_path = dataset_config(name, tmp / name)
    out = tmp / name / "whole"
    # the children import the repository's sources
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(REPO / "src"), os.environ.get("PYTHONPATH", "")])}
    py = sys.executable
    plain = [py, str(Path(__file__).resolve()), "--plain", str(cfg_path)]
    ours = [py, "-m", "handeyecal", "calibrate", str(cfg_path), "--out", str(out), "--quiet", "--force"]
    times: dict[str, list[tuple[float, float]]] = {"plain": [], "ours": [], "cached": []}
    for _ in range(repeat):
        times["plain"].append(_timed_process(plain, env))
        shutil.rmtree(out, ignore_errors=True)
        times["ours"].append(_timed_process(ours, env))
        times["cached"].append(_timed_process(ours, env))
    med = {k: (statistics.median(w for w, _ in v), statistics.median(c for _, c in v)) for k, v in times.items()}
    return {"name": name, **med}


def _print_whole(rows: list[dict], repeat: int) -> None:
    print()
    print(f"Whole run as fresh processes (imports included), wall / CPU s, median of {repeat} interleaved repeat(s).")
    print("ratio = handeyecal calibrate / plain script (goal <= 1); cached = the re-run with the detection cache / "
          "half the plain script (goal <= 1).")
    head = (f"{'dataset':<22} | {'plain s':>12} | {'calibrate s':>12} {'ratio':>6} | {'cached s':>12} "
            f"{'ratio':>6} | {'CPU ratios':>11}")
    print(head)
    print("-" * len(head))
    for r in rows:
        (pw, pc), (ow, oc), (cw, cc) = r["plain"], r["ours"], r["cached"]
        print(f"{r['name']:<22} | {pw:>5.2f} / {pc:<4.2f} | {ow:>5.2f} / {oc:<4.2f} {ow / pw:>6.2f} | "
              f"{cw:>5.2f} / {cc:<4.2f} {cw / (pw / 2):>6.2f} | {oc / pc:>5.2f} {cc / (pc / 2):>5.2f}")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--datasets", nargs="+", choices=sorted(DATASETS), default=list(DATASETS), metavar="NAME",
                   help=f"datasets to run (default: all of {', '.join(DATASETS)})")
    p.add_argument("--repeat", type=int, default=1, help="runs per measurement; the median is reported")
    p.add_argument("--tables", nargs="+", choices=("inprocess", "whole"), default=["inprocess", "whole"],
                   help="the in-process table (stages, accuracy) and/or the whole-run table (fresh processes)")
    p.add_argument("--plain", metavar="CONFIG", help=argparse.SUPPRESS)  # one run of the plain script
    args = p.parse_args(argv)
    if args.plain:
        X, n = _opencv_run(Path(args.plain))
        print(np.array2string(X, precision=6), n)
        return 0

    rows, whole = [], []
    with tempfile.TemporaryDirectory(prefix="handeyecal-bench-") as tmpdir:
        for name in args.datasets:
            root = (DATASETS_DIR / DATASETS[name][0]).resolve()
            if not root.is_dir():
                print(f"skipping {name}: dataset not available at {root}")
                continue
            print(f"{name} ...", flush=True)
            if "inprocess" in args.tables:
                rows.append(bench_dataset(name, Path(tmpdir), args.repeat))
            if "whole" in args.tables and DATASETS[name][1]["target"]["type"] == "chessboard":
                whole.append(bench_whole_run(name, Path(tmpdir), args.repeat))
    if rows:
        _print_inprocess(rows, args.repeat)
    if whole:
        _print_whole(whole, args.repeat)
    return 0


def _print_inprocess(rows: list[dict], repeat: int) -> None:
    from handeyecal.detect.batch import _default_workers

    nw = _default_workers()
    print()
    print(f"handeyecal vs a plain OpenCV {cv2.__version__} script; median of {repeat} run(s); "
          f"N = {nw} detection workers (default).")
    print("handeyecal's whole run includes the maximum-likelihood refinement, leave-one-out validation, checks, "
          "verdict, exports and thumbnails,")
    print("which the plain script (detect, [calibrateCamera], solvePnP, calibrateHandEye Park) does not do. "
          "ratio = ours (no report) / OpenCV whole run.")
    print("dX = plain script's X against handeyecal's (rotation deg / translation mm); views = used by ours / by "
          "the plain script.")
    head = (f"{'dataset':<22} {'images':>6} {'views':>7} | {'det ms/img 1w':>13} {f'{nw}w':>7} {'OpenCV':>7} | "
            f"{'run s':>6} {'+report':>7} {'OpenCV':>7} {'ratio':>6} | {'dX deg':>6} {'dX mm':>6}")
    print(head)
    print("-" * len(head))
    for r in rows:
        print(f"{r['name']:<22} {r['images']:>6} {r['used']:>3}/{r['used_cv']:<3} | {r['det1']:>13.1f} "
              f"{r['detn']:>7.1f} {r['detcv']:>7.1f} | {r['run']:>6.2f} {r['run_rep']:>7.2f} {r['cv']:>7.3f} "
              f"{r['run'] / r['cv']:>6.1f} | {r['dR']:>6.2f} {r['dt']:>6.1f}")


if __name__ == "__main__":
    sys.exit(main())
