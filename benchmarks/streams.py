"""Benchmark: continuous capture (issue 15) against the truth and against OpenCV fed naively paired streams.

Usage::

    python benchmarks/streams.py            # 5 seeds x offsets 0, 20, 100, 500 ms x camera rates 10, 30, 60 Hz
    python benchmarks/streams.py --quick    # 2 seeds, offsets 0 and 100 ms, 30 Hz; a 5k-sample timing

Each problem is one simulated continuous capture (``handeyecal.simulate.streams.simulate_streams``: 30 s, robot at
250 Hz with flange noise 0.01 deg / 0.05 mm, camera PnP-like noise 0.05 deg / 0.2 mm lateral, inflated by motion
blur; 0.5 ms timestamp jitter, 3 % random drops and a 0.5 s burst, 1 % outlier target poses) solved three ways in
the same run:

- **estimated**: ``pair_streams`` (coarse cross-correlation, then the maximum-likelihood offset with X and Y,
  100 blur-weighted keyframes) and ``calibrate_poses`` on the pairs;
- **true offset**: the same keyframes with their flange poses interpolated at the true offset, and the same
  calibration (so that only the offset differs);
- **OpenCV, nearest**: ``cv2.calibrateHandEye`` (PARK, TSAI) on the same images paired with the robot sample
  nearest to the camera's own timestamp (what a script does without a clock model).

Printed per camera rate and offset (medians over seeds): the offset error (ms), X's rotation (deg) and translation
(mm) error with the estimated and the true offset and their ratio (goal <= 1.1), and OpenCV's. Then the scaled
camera streams (:func:`scaled`: unknown scale and drift; the scale's error, the spread of its z and its 95 %
coverage over seeds, X against the true-scale run, X's coverage with and without the offset's term; ``--scaled-only``
runs this table alone). Then the large-N timing: pairing + keyframes, solve + refine, the offset's term, for 2.5k,
5k and 10k camera samples, CPU seconds and peak traced memory (MB; linear in N is the goal).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
import tracemalloc
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))

from handeyecal import calibrate_poses
from handeyecal.se3 import invert, rotation_distance
from handeyecal.simulate.streams import simulate_streams
from handeyecal.streams import PoseInterpolator, pair_streams


def x_error(X: np.ndarray, X_true: np.ndarray) -> tuple[float, float]:
    """Rotation (deg) and translation (mm) error of X."""
    return (float(np.rad2deg(rotation_distance(X[:3, :3], X_true[:3, :3]))),
            float(1e3 * np.linalg.norm(X[:3, 3] - X_true[:3, 3])))


def opencv_nearest(s, t_camera: np.ndarray, C: np.ndarray, method: int) -> np.ndarray:
    """cv2.calibrateHandEye on the images paired with the robot sample nearest to the camera timestamp."""
    k = np.searchsorted(s.robot.t, t_camera)
    k = np.clip(k, 1, len(s.robot) - 1)
    k = np.where(np.abs(s.robot.t[k - 1] - t_camera) < np.abs(s.robot.t[k] - t_camera), k - 1, k)
    E = s.robot.T[k]
    if s.setup == "eye_to_hand":
        E = invert(E)
    R, t = cv2.calibrateHandEye(list(E[:, :3, :3]), list(E[:, :3, 3]), list(C[:, :3, :3]), list(C[:, :3, 3]),
                                method=method)
    X = np.eye(4)
    X[:3, :3], X[:3, 3] = R, t.ravel()
    return X


def one(seed: int, offset_s: float, rate: float) -> dict[str, float]:
    s = simulate_streams(duration_s=30, robot_rate_hz=250, camera_rate_hz=rate, offset_s=offset_s,
                         rng=1000 * seed + int(rate))
    est = pair_streams(s.robot, s.camera, s.setup)
    r_est = calibrate_poses(est.T_base_ee, est.T_cam_target, setup=s.setup)
    # the same images, their flange poses interpolated at the true offset: only the offset differs
    E_tru = PoseInterpolator(s.robot).poses(est.t_camera + offset_s)
    r_tru = calibrate_poses(E_tru, est.T_cam_target, setup=s.setup)
    out = {"offset_ms": 1e3 * abs(est.offset_s - offset_s), "sigma_ms": 1e3 * est.offset_sigma_s,
           "coarse_ms": 1e3 * abs(est.coarse.offset_s - offset_s)}
    out["est_r"], out["est_t"] = x_error(r_est.X, s.X)
    out["tru_r"], out["tru_t"] = x_error(r_tru.X, s.X)
    for name, m in (("park", cv2.CALIB_HAND_EYE_PARK), ("tsai", cv2.CALIB_HAND_EYE_TSAI)):
        out[f"{name}_r"], out[f"{name}_t"] = x_error(opencv_nearest(s, est.t_camera, est.T_cam_target, m), s.X)
    return out


def scaled(seed: int, mode: str) -> dict[str, float]:
    """A camera stream known only up to scale (visual odometry): 20 s at 30 Hz, 100 ms offset, the translations
    times 0.37 (``mode="unknown"``) or times ``0.5 exp(0.1 tau / 20 s)`` (``"drift"``). Solved in the same run:

    - **est**: ``pair_streams(camera_scale=mode)`` (the offset from the rotations alone) and
      ``calibrate_poses(camera_scale=mode)`` on the keyframes (the drift against their camera times), X's
      covariance marginal over the offset (``offset_uncertainty``);
    - **true scale**: the same keyframes with the true per-sample scale divided out, calibrated as metric poses
      (only the scale differs).

    Returns the scale's relative error and its z (error over sigma; for a drift the scale at the first keyframe
    and the log drift over the keyframes' span), the offset error, X's errors of both runs, and X's squared
    Mahalanobis distance (chi-square 6) with and without the offset's term."""
    from handeyecal.refine.uncertainty import tangent_error
    from handeyecal.streams.uncertainty import offset_uncertainty

    drift = 0.1 if mode == "drift" else 0.0
    scale0 = 0.5 if mode == "drift" else 0.37
    s = simulate_streams(duration_s=20, robot_rate_hz=250, camera_rate_hz=30, offset_s=0.1, camera_scale=scale0,
                         camera_scale_drift=drift, rng=7000 + seed)
    p = pair_streams(s.robot, s.camera, s.setup, camera_scale=mode)
    kw = {"view_times": p.t_camera} if mode == "drift" else {}
    r = calibrate_poses(p.T_base_ee, p.T_cam_target, setup=s.setup, camera_scale=mode, **kw)
    r2, _ = offset_uncertainty(r, p, s.robot, camera_scale=mode)
    cs = r.refinement["camera_scale"]
    truth = s.camera_scale[p.camera_index]
    first, last = int(np.argmin(p.t_camera)), int(np.argmax(p.t_camera))
    out = {"offset_ms": 1e3 * abs(p.offset_s - 0.1), "scale_rel": abs(cs["scale"] / truth[first] - 1.0),
           "scale_z": (cs["scale"] - truth[first]) / cs["scale_sigma"]}
    if mode == "drift":
        out["drift_z"] = (cs["log_drift"] - float(np.log(truth[last] / truth[first]))) / cs["log_drift_sigma"]
    C = p.T_cam_target.copy()
    C[:, :3, 3] /= truth[:, None]
    r_true = calibrate_poses(p.T_base_ee, C, setup=s.setup)
    out["est_r"], out["est_t"] = x_error(r.X, s.X)
    out["tru_r"], out["tru_t"] = x_error(r_true.X, s.X)
    e = tangent_error(r.X, s.X)
    out["m2_without"] = float(e @ np.linalg.solve(r.uncertainty.cov[:6, :6], e))
    out["m2_with"] = float(e @ np.linalg.solve(r2.uncertainty.cov[:6, :6], e))
    return out


def scaled_table(n_seeds: int) -> None:
    """Print :func:`scaled` over seeds: medians, the scale's z spread and 95 % coverage with its two-sided 99 %
    binomial band, X's coverage with and without the offset's term."""
    from scipy.stats import binom, chi2

    lo, hi = binom.ppf(0.005, n_seeds, 0.95) / n_seeds, binom.ppf(0.995, n_seeds, 0.95) / n_seeds
    sd_lo, sd_hi = (float(np.sqrt(chi2.ppf(q, n_seeds - 1) / (n_seeds - 1))) for q in (0.005, 0.995))
    q95 = chi2.ppf(0.95, 6)
    print(f"\nscaled camera streams (visual odometry), {n_seeds} seeds: two-sided 99 % bands for {n_seeds} seeds: "
          f"95 % coverage [{lo:.2f}, {hi:.2f}], sd of z [{sd_lo:.2f}, {sd_hi:.2f}]")
    print("mode    | offset err ms | scale rel err | scale z: sd  cov95 | drift z: sd  cov95 | X err est deg mm "
          "| true scale deg mm | ratio t | X cov95 with / without offset term")
    for mode in ("unknown", "drift"):
        rows = [scaled(seed, mode) for seed in range(n_seeds)]

        def med(k: str, rows: list = rows) -> float:
            return statistics.median(r[k] for r in rows)

        z = np.array([r["scale_z"] for r in rows])
        dz = np.array([r.get("drift_z", np.nan) for r in rows])
        cov_with = np.mean([r["m2_with"] <= q95 for r in rows])
        cov_without = np.mean([r["m2_without"] <= q95 for r in rows])
        drift = (f"{np.std(dz, ddof=1):5.2f} {np.mean(np.abs(dz) <= 1.96):5.2f}" if mode == "drift"
                 else "    -     -")
        print(f"{mode:7s} | {med('offset_ms'):13.3f} | {med('scale_rel'):13.5f} | {np.std(z, ddof=1):9.2f} "
              f"{np.mean(np.abs(z) <= 1.96):5.2f} | {drift:>18s} | {med('est_r'):6.4f} {med('est_t'):6.3f}  "
              f"| {med('tru_r'):6.4f} {med('tru_t'):7.3f}  | {med('est_t') / med('tru_t'):7.2f} "
              f"| {cov_with:.2f} / {cov_without:.2f}")
        print(f"          6-dof Mahalanobis sum {sum(r['m2_with'] for r in rows):.1f} with the offset's term, "
              f"{sum(r['m2_without'] for r in rows):.1f} without (two-sided 99 % band for {n_seeds} seeds: "
              f"[{chi2.ppf(0.005, 6 * n_seeds):.1f}, {chi2.ppf(0.995, 6 * n_seeds):.1f}]); scale z mean "
              f"{np.mean(z):+.2f}")


def timing(n_camera: int) -> tuple[float, float, float, float]:
    """CPU seconds (user + sys of this process) of pairing + keyframes, of solve + refine and of the offset's term
    in X's covariance (``offset_uncertainty``), and the peak traced memory of the pairing (MB, a second run under
    ``tracemalloc``), for ``n_camera`` camera samples at 60 Hz (the robot at 250 Hz)."""
    from handeyecal.streams.uncertainty import offset_uncertainty

    s = simulate_streams(duration_s=n_camera / 60.0, robot_rate_hz=250, camera_rate_hz=60, offset_s=0.1, rng=5)
    t0 = time.process_time()
    p = pair_streams(s.robot, s.camera, s.setup)
    t1 = time.process_time()
    r = calibrate_poses(p.T_base_ee, p.T_cam_target, setup=s.setup)
    t2 = time.process_time()
    offset_uncertainty(r, p, s.robot)
    t3 = time.process_time()
    tracemalloc.start()
    pair_streams(s.robot, s.camera, s.setup)
    peak = tracemalloc.get_traced_memory()[1] / 1e6
    tracemalloc.stop()
    return t1 - t0, t2 - t1, t3 - t2, peak


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="2 seeds, offsets 0 and 100 ms, 30 Hz")
    ap.add_argument("--seeds", type=int, default=None)
    ap.add_argument("--scaled-seeds", type=int, default=None, help="seeds of the scaled-stream table (40; quick 4)")
    ap.add_argument("--scaled-only", action="store_true", help="only the scaled-stream table")
    args = ap.parse_args()
    if args.scaled_only:
        scaled_table(args.scaled_seeds or (4 if args.quick else 40))
        return
    seeds = range(args.seeds or (2 if args.quick else 5))
    offsets = (0.0, 0.1) if args.quick else (0.0, 0.02, 0.1, 0.5)
    rates = (30.0,) if args.quick else (10.0, 30.0, 60.0)
    print("rate  offset | offset err ms (coarse) sigma | X err estimated offset | true offset    | ratio r / t "
          "| OpenCV PARK nearest | TSAI nearest")
    print("  Hz      ms |  median                ms   |  deg      mm          |  deg      mm   |             "
          "|  deg      mm        |  deg      mm")
    all_rows = []
    for rate in rates:
        for off in offsets:
            rows = [one(seed, off, rate) for seed in seeds]
            all_rows += rows

            def med(k: str, rows: list = rows) -> float:
                return statistics.median(r[k] for r in rows)

            print(f"{rate:4.0f} {1e3 * off:7.0f} | {med('offset_ms'):7.3f} ({med('coarse_ms'):6.2f}) "
                  f"{med('sigma_ms'):11.3f}   | {med('est_r'):6.4f} {med('est_t'):7.3f}        "
                  f"| {med('tru_r'):6.4f} {med('tru_t'):7.3f}  | {med('est_r') / med('tru_r'):5.2f} "
                  f"{med('est_t') / med('tru_t'):5.2f} | {med('park_r'):6.3f} {med('park_t'):8.2f}   "
                  f"| {med('tsai_r'):6.3f} {med('tsai_t'):8.2f}")

    def overall(k: str) -> float:
        return statistics.median(r[k] for r in all_rows)

    print(f"\nall {len(all_rows)} problems: median offset error {overall('offset_ms'):.3f} ms (goal < 1 ms); X error "
          f"ratio estimated / true offset: rotation {overall('est_r') / overall('tru_r'):.3f}, translation "
          f"{overall('est_t') / overall('tru_t'):.3f} (goal <= 1.1); OpenCV PARK nearest / estimated: rotation "
          f"{overall('park_r') / overall('est_r'):.1f}x, translation {overall('park_t') / overall('est_t'):.1f}x")
    scaled_table(args.scaled_seeds or (4 if args.quick else 40))
    print("\nlarge N (60 Hz camera, 250 Hz robot), CPU seconds: camera samples | pairing + keyframes | solve + "
          "refine | offset term in X's covariance | pairing peak memory MB")
    for n in ((2500, 5000) if args.quick else (2500, 5000, 10000)):
        a, b, c, m = timing(n)
        print(f"  {n:6d} | {a:6.2f} | {b:6.2f} | {c:6.2f} | {m:7.1f}")


if __name__ == "__main__":
    main()
