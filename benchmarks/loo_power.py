"""Benchmark: how well a real dataset's leave-one-view-out comparison can tell estimators apart.

Usage::

    python benchmarks/loo_power.py [--datasets NAME ...] [--seeds 50]

``benchmarks/realdata_loo.py`` ranks handeyecal against OpenCV by the mean held-out corner error over a dataset's
views (and shows the median). With few views either is mostly the held-out views' own robot and corner noise, so
it can rank the methods wrongly. This script measures how often, on each dataset's own geometry, by a parametric
bootstrap:

1. the real views are detected and posed, and handeyecal's default fit gives X, Y, the target scale and the noise
   scales (corners px; robot rotation deg and translation mm, i.i.d. in the flange frame);
2. every seed simulates the dataset again from that fit: the real recorded flange poses are taken as the true
   ones, the target's points (the detected ids of each view) are projected through the true chain and given
   Gaussian corner noise, each view is posed by PnP, and the recorded poses are the true ones moved by robot noise
   of the fitted scales (right perturbation, as the refinement models it);
3. on each simulated dataset, handeyecal and OpenCV's seven methods are scored exactly as in realdata_loo.py
   (leave-one-view-out, median over views, ratio handeyecal / best OpenCV by median; and the same by the mean over
   views), and their X is compared with the truth.

It prints, per dataset: each method's median and mean held-out error and median error of X against the truth over
seeds, and for each statistic (median, mean over views) the distribution of the ratio: its 5/50/95 percentiles and
the fraction of seeds with ratio >= 1 (the real-data criterion fails although the truth is known to be the model
that handeyecal fits), then the fraction of
seeds in which handeyecal's X is closer to the truth than the closest of OpenCV's seven, in rotation and in
translation (a stricter test than any single OpenCV method: the best one is picked per seed, knowing the truth).
Joint offsets are not simulated (the robot noise is i.i.d.), so handeyecal fits without them here.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from handeyecal.diagnose import loo_validation
from handeyecal.pipeline import refine_views
from handeyecal.se3 import invert, rotation_distance, se3_exp, transform_points, translation_distance
from handeyecal.vision.pnp import estimate_target_pose
from realdata import DATASETS
from realdata_loo import load_views, opencv_fits


def _true_chain(setup: str, X: np.ndarray, Y: np.ndarray, E: np.ndarray) -> np.ndarray:
    """T_cam_target (N, 4, 4), metres, of the flange poses ``E = T_base_ee`` (N, 4, 4) through the setup's X
    (``T_ee_cam`` / ``T_base_cam``) and Y (``T_base_target`` / ``T_ee_target``)."""
    if setup == "eye_in_hand":
        return invert(E @ X) @ Y
    return invert(X) @ E @ Y


def power(name: str, seeds: int) -> dict | None:
    """Simulated leave-one-out figures of every method on one dataset's geometry (None when it is absent)."""
    views = load_views(name, joint_offsets=False)
    if views is None:
        return None
    cfg, camera, E, C, dets, _ = views
    fit = refine_views(cfg, E, C, camera, dets)
    X, Y, scale = fit.X, fit.Y, float(getattr(fit, "target_scale", 1.0))
    sig_px, sig_r, sig_t = fit.sigma_px, np.deg2rad(fit.sigma_robot_rotation_deg), fit.sigma_robot_translation_mm * 1e-3
    obj = cfg.target.object_points()
    C_true = _true_chain(cfg.setup, X, Y, E)
    n = len(E)
    loo: dict[str, list[float]] = {}
    loo_mean: dict[str, list[float]] = {}
    x_err: dict[str, list[tuple[float, float]]] = {}
    for seed in range(seeds):
        rng = np.random.default_rng(seed)
        xi = np.concatenate([rng.normal(0.0, sig_r, (n, 3)), rng.normal(0.0, sig_t, (n, 3))], axis=1)
        E_rec = np.stack([e @ se3_exp(x) for e, x in zip(E, xi, strict=True)])
        sim_dets, sim_C = [], []
        for d, Tc in zip(dets, C_true, strict=True):
            uv = camera.project(transform_points(Tc, scale * obj[d.point_ids]))
            sd = replace(d, uv=uv + rng.normal(0.0, sig_px, uv.shape))
            sim_dets.append(sd)
            sim_C.append(estimate_target_pose(sd, cfg.target, camera).T_cam_target)
        Cs = np.stack(sim_C)
        corners = [(obj[d.point_ids], d.uv) for d in sim_dets]

        fits = {
            "handeyecal": lambda keep, Cs=Cs, E_rec=E_rec, ds=sim_dets: refine_views(
                cfg, E_rec[keep], Cs[keep], camera, [d for d, k in zip(ds, keep, strict=True) if k]
            ),
            **opencv_fits(E_rec, Cs, cfg.setup),
        }
        for label, f in fits.items():
            rep = loo_validation(E_rec, Cs, cfg.setup, fold_fit=f, camera=camera, corners=corners)
            e = rep.reprojection_rms_px
            loo.setdefault(label, []).append(float(np.nanmedian(e)))
            loo_mean.setdefault(label, []).append(float(np.mean(e[np.isfinite(e)])) if np.isfinite(e).any()
                                                  else float("nan"))
            full = f(np.ones(n, dtype=bool))
            Xh = full.X if hasattr(full, "X") else full[0]
            x_err.setdefault(label, []).append(
                (float(np.rad2deg(rotation_distance(Xh[:3, :3], X[:3, :3]))), float(1e3 * translation_distance(Xh, X)))
            )
    return {"loo": {k: np.array(v) for k, v in loo.items()},
            "loo_mean": {k: np.array(v) for k, v in loo_mean.items()},
            "x_err": {k: np.array(v) for k, v in x_err.items()},
            "noise": (sig_px, fit.sigma_robot_rotation_deg, fit.sigma_robot_translation_mm), "views": n}


def main() -> int:
    import cv2

    cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_SILENT)  # OpenCV's Tsai logs every folded failure
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--datasets", nargs="+", choices=sorted(DATASETS), default=["visp_eye_to_hand"], metavar="NAME",
                    help=f"datasets to simulate (default: visp_eye_to_hand; any of {', '.join(sorted(DATASETS))})")
    ap.add_argument("--seeds", type=int, default=50)
    args = ap.parse_args()
    for name in args.datasets:
        res = power(name, args.seeds)
        if res is None:
            continue
        s_px, s_r, s_t = res["noise"]
        print(f"\n{name}: {res['views']} views, simulated from handeyecal's fit (corners {s_px:.3g} px, robot "
              f"{s_r:.3g} deg / {s_t:.3g} mm), {args.seeds} seeds")
        print(f"{'method':16s}{'LOO median px':>15s}{'LOO mean px':>13s}{'X err deg':>11s}{'X err mm':>10s}")
        for k, v in res["loo"].items():
            e = res["x_err"][k]
            print(f"{k:16s}{np.median(v):15.3f}{np.median(res['loo_mean'][k]):13.3f}{np.median(e[:, 0]):11.3f}"
                  f"{np.median(e[:, 1]):10.3f}")
        for stat in ("loo", "loo_mean"):
            cv = np.stack([v for k, v in res[stat].items() if k != "handeyecal"])
            ratio = res[stat]["handeyecal"] / np.nanmin(cv, axis=0)
            p5, p50, p95 = np.nanpercentile(ratio, [5, 50, 95])
            what = "median" if stat == "loo" else "mean"
            print(f"ratio handeyecal / best OpenCV (LOO {what} over views): 5/50/95 % {p5:.2f} / {p50:.2f} / "
                  f"{p95:.2f}; ratio >= 1 in {np.mean(ratio >= 1):.0%} of seeds")
        # the same seeds judged by the truth: handeyecal's X against the OpenCV method closest to the truth
        err = {k: v for k, v in res["x_err"].items() if k != "handeyecal"}
        for col, what in enumerate(("rotation", "translation")):
            best = np.nanmin(np.stack([v[:, col] for v in err.values()]), axis=0)
            won = np.mean(res["x_err"]["handeyecal"][:, col] < best)
            print(f"X {what} error below the most accurate OpenCV method's of that seed: {won:.0%} of seeds")
    return 0


if __name__ == "__main__":
    sys.exit(main())
