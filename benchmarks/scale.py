"""Benchmark: camera motion known only up to scale (monocular SfM / visual odometry), issue 15 part 4.

Simulated pose-level data with exact ground truth (``handeyecal.simulate.simulate_poses(scale=..., scale_drift=...)``:
the measured target translations are the noisy metric ones times the true scale; robot noise 0.02 deg / 0.1 mm,
camera noise ``noise`` x (0.05 deg, 0.3 mm lateral, 1.2 mm depth)). For every setup, scale, noise level and seed
the same problem is solved by:

- **est**: ``calibrate_poses(camera_scale="unknown")`` (``"drift"`` with ``--drift``): Andreff with scale, then
  the refinement with the scale as a parameter;
- **true**: ``calibrate_poses`` on the poses with the true scale divided out (the best one can do: the reference);
- **cf_scale**: ``solve_axxb_andreff_scale``, the closed form alone (X and one scale over all views);
- **OpenCV**: the five ``cv2.calibrateHandEye`` and two ``cv2.calibrateRobotWorldHandEye`` methods fed the scaled
  poses as they are (they assume metric poses, so X's translation comes out in the camera's units: wrong by
  construction when the scale is not 1; shown so).

Printed per setup, scale and noise: the scale's median relative error and the fraction of seeds inside the 95 %
interval (with its two-sided 99.9 % binomial bounds for that seed count), X's median translation and rotation
errors, and the ratio of est's median translation error to true's (the price of not knowing the scale: it is the
information the scale takes from X's translation along the camera's mean viewing direction, and the reported
covariances predict it, ``predicted``).

:func:`scale_benchmark` returns the figures (``benchmarks/streams.py`` can call it); run alone it prints them.

Usage::

    python benchmarks/scale.py [--seeds 20] [--views 20] [--scales 0.1 1 7.3] [--noise 1 3] [--drift 0.0]
                               [--segments 1 0.3 0.55]   # per-segment scales (scale_segments)
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
from scipy import stats

from handeyecal import calibrate_poses
from handeyecal.errors import DegenerateDataError
from handeyecal.problem import SETUPS
from handeyecal.refine import tangent_error
from handeyecal.refine.camera_scale import closed_form_scale
from handeyecal.simulate import NoiseModel, simulate_poses

sys.path.insert(0, str(Path(__file__).resolve().parent))
from accuracy import opencv_methods

OPENCV = ("cv_tsai", "cv_park", "cv_horaud", "cv_andreff", "cv_daniilidis", "cv_rwhe_shah", "cv_rwhe_li")


def noise_model(level: float) -> NoiseModel:
    """Robot 0.02 deg / 0.1 mm; camera ``level`` x (0.05 deg, 0.3 mm lateral, 4x in depth)."""
    return NoiseModel(robot_rot_deg=0.02, robot_trans_mm=0.1, cam_rot_deg=0.05 * level, cam_trans_mm=0.3 * level)


def _errors(X: np.ndarray, X_true: np.ndarray) -> tuple[float, float]:
    """(translation mm, rotation deg) of X against the truth; NaN for a failed solver."""
    if not np.isfinite(X).all():
        return float("nan"), float("nan")
    e = tangent_error(X, X_true)
    return 1e3 * float(np.linalg.norm(e[3:])), float(np.rad2deg(np.linalg.norm(e[:3])))


def scale_benchmark(setups: tuple[str, ...] = SETUPS, scales: tuple[float, ...] = (0.1, 1.0, 7.3),
                    noise_levels: tuple[float, ...] = (1.0, 3.0), n_seeds: int = 20, n_views: int = 20,
                    drift: float = 0.0, opencv: bool = True,
                    segment_scales: tuple[float, ...] | None = None) -> list[dict[str, Any]]:
    """The figures, one row per (setup, scale, noise level) (module notes).

    Returns
    -------
    list of dict
        Keys: ``setup``, ``scale``, ``noise``, ``scale_rel_err`` (median |s_est / s - 1| of est, and
        ``cf_scale_rel_err`` of the closed form), ``scale_coverage`` (fraction of seeds whose true scale is in
        est's 95 % interval) with ``coverage_bounds`` (two-sided 99.9 % binomial bounds), ``trans_mm`` and
        ``rot_deg`` (median X errors per method: ``est``, ``true``, ``cf_scale``, the OpenCV ones),
        ``ratio_est_true`` (median translation error of est over true's), ``ratio_predicted`` (the same ratio
        of the reported sigmas), ``seconds`` (median per est calibration); with ``drift``
        ``drift_abs_err`` (median |k_est - k|) and ``drift_coverage`` (fraction inside the 95 % interval), else
        None.
    """
    rows = []
    for setup in setups:
        for s in scales:
            for level in noise_levels:
                noise = noise_model(level)
                err: dict[str, list[tuple[float, float]]] = {}
                rel, rel_cf, inside, sig_est, sig_true, secs, dk, k_in = [], [], [], [], [], [], [], []
                for seed in range(n_seeds):
                    ds = simulate_poses(setup, n_views, noise, rng=seed, scale=s, scale_drift=drift,
                                        segment_scales=segment_scales)
                    C_true = ds.T_cam_target.copy()
                    C_true[:, :3, 3] /= ds.camera_scale[:, None]
                    t0 = time.perf_counter()
                    est = calibrate_poses(ds.T_base_ee, ds.T_cam_target, setup,
                                          camera_scale="drift" if drift else "unknown",
                                          scale_segments=None if segment_scales is None else ds.camera_segment)
                    secs.append(time.perf_counter() - t0)
                    true = calibrate_poses(ds.T_base_ee, C_true, setup)
                    try:  # one scale over all views (with segments: wrong by construction)
                        X_cf, s_cf = closed_form_scale(ds.T_base_ee, ds.T_cam_target, setup)
                    except DegenerateDataError:
                        X_cf, s_cf = np.full((4, 4), np.nan), float("nan")
                    c = est.refinement["camera_scale"]
                    seg = c.get("segments") or [{"first_view": 0, "scale": c["scale"]}]
                    rel.append(max(abs(g["scale"] / ds.camera_scale[g["first_view"]] - 1) for g in seg))
                    rel_cf.append(abs(s_cf / np.exp(np.mean(np.log(ds.camera_scale))) - 1))
                    inside.append(abs(np.log(c["scale"] / ds.camera_scale[0])) < 1.96 * c["log_scale_sigma"])
                    if drift:
                        dk.append(abs(c["log_drift"] - drift))
                        k_in.append(abs(c["log_drift"] - drift) < 1.96 * c["log_drift_sigma"])
                    sig_est.append(np.sqrt(np.trace(est.uncertainty.cov[3:6, 3:6])))
                    sig_true.append(np.sqrt(np.trace(true.uncertainty.cov[3:6, 3:6])))
                    sols = {"est": est.X, "true": true.X, "cf_scale": X_cf}
                    if opencv:
                        sols.update(opencv_methods(setup, ds.T_base_ee, ds.T_cam_target))
                    for k, X in sols.items():
                        err.setdefault(k, []).append(_errors(X, ds.scene.X))
                med = {k: np.nanmedian(np.array(v), axis=0) for k, v in err.items()}
                lo = stats.binom.ppf(5e-4, n_seeds, 0.95) / n_seeds
                hi = stats.binom.isf(5e-4, n_seeds, 0.95) / n_seeds
                rows.append({
                    "setup": setup, "scale": s, "noise": level,
                    "scale_rel_err": float(np.median(rel)), "cf_scale_rel_err": float(np.nanmedian(rel_cf)),
                    "scale_coverage": float(np.mean(inside)), "coverage_bounds": (float(lo), float(hi)),
                    "trans_mm": {k: float(v[0]) for k, v in med.items()},
                    "rot_deg": {k: float(v[1]) for k, v in med.items()},
                    "ratio_est_true": float(med["est"][0] / med["true"][0]),
                    "ratio_predicted": float(np.median(sig_est) / np.median(sig_true)),
                    "seconds": float(np.median(secs)),
                    "drift_abs_err": float(np.median(dk)) if drift else None,
                    "drift_coverage": float(np.mean(k_in)) if drift else None,
                })
    return rows


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seeds", type=int, default=20)
    p.add_argument("--views", type=int, default=20)
    p.add_argument("--scales", type=float, nargs="+", default=[0.1, 1.0, 7.3])
    p.add_argument("--noise", type=float, nargs="+", default=[1.0, 3.0], help="camera noise multipliers")
    p.add_argument("--drift", type=float, default=0.0, help="simulated log-scale drift over the views")
    p.add_argument("--segments", type=float, nargs="+", default=None,
                   help="scale factors of consecutive view segments (a VO re-initialised), e.g. 1 0.3 0.55")
    p.add_argument("--no-opencv", action="store_true")
    a = p.parse_args(argv)
    t0 = time.perf_counter()
    rows = scale_benchmark(scales=tuple(a.scales), noise_levels=tuple(a.noise), n_seeds=a.seeds, n_views=a.views,
                           drift=a.drift, opencv=not a.no_opencv,
                           segment_scales=None if a.segments is None else tuple(a.segments))
    print(f"camera motion up to scale: {a.views} views, {a.seeds} seeds, drift {a.drift:g}, segments "
          f"{a.segments or 'none'} (scale error: the worst segment's); robot 0.02 deg / "
          "0.1 mm, camera noise x (0.05 deg, 0.3 mm lateral, 1.2 mm depth)")
    print("X translation error [mm] (median over seeds): est = scale estimated (refinement), true = true scale "
          "given, cf = Andreff with scale (closed form); OpenCV fed the scaled poses")
    for r in rows:
        t = r["trans_mm"]
        cv = "  ".join(f"{k[3:]} {t[k]:.3g}" for k in OPENCV if k in t)
        lo, hi = r["coverage_bounds"]
        print(f"\n{r['setup']}  scale {r['scale']:g}  noise x{r['noise']:g}  ({r['seconds']:.2f} s per calibration)")
        print(f"  scale: median rel. error est {100 * r['scale_rel_err']:.3f} %, closed form "
              f"{100 * r['cf_scale_rel_err']:.3f} %; first scale inside its 95 % interval {r['scale_coverage']:.2f} "
              f"(bounds {lo:.2f}-{hi:.2f})")
        print(f"  X trans: est {t['est']:.3f}  true {t['true']:.3f}  cf {t['cf_scale']:.3f}  ratio est/true "
              f"{r['ratio_est_true']:.2f} (predicted by the sigmas {r['ratio_predicted']:.2f})")
        print(f"  X rot [deg]: est {r['rot_deg']['est']:.4f}  true {r['rot_deg']['true']:.4f}  cf "
              f"{r['rot_deg']['cf_scale']:.4f}")
        if r["drift_abs_err"] is not None:
            print(f"  drift (log scale over the views, true {a.drift:g}): median |error| {r['drift_abs_err']:.4f}, "
                  f"inside 95 % interval {r['drift_coverage']:.2f}")
        if cv:
            print(f"  OpenCV X trans: {cv}")
    print(f"\n{time.perf_counter() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
