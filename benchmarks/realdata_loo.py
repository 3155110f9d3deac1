"""Benchmark: leave-one-view-out prediction error on the public real datasets, handeyecal against OpenCV.

Usage::

    python benchmarks/realdata_loo.py [--datasets NAME ...]

For every dataset in ``../shared/datasets`` (skipped when absent) the views are detected and posed once by
handeyecal's pipeline (the same corners and PnP poses for every method). Then, for each view k, every method is
fitted on the other views and predicts view k's target pose from its robot pose:
eye-in-hand ``T_cam_target = inv(T_base_ee_k @ T_ee_cam) @ T_base_target``, eye-to-hand
``T_cam_target = inv(T_base_cam) @ T_base_ee_k @ T_ee_target``. The error is the RMS distance (pixels) between the
detected corners of view k and the target points projected with that predicted pose: a prediction of data no method
saw, so no method is judged by its own residuals.

Methods: handeyecal's default (``handeyecal.pipeline.refine_views``: RANSAC + closed form + maximum-likelihood
reprojection refinement, with the target's size estimated when the scale check finds the configured one wrong by
more than 3 %; refitted from scratch on every fold, so the scale decision too; ``--target-scale fixed`` keeps the
configured size; where the dataset records joint angles (the Franka set) the arm's joint offsets are estimated
too, and the held-out view is predicted from its recorded pose corrected by the fold's offsets; ``--no-joint-offsets``
leaves them out, ``--kinematics dh`` estimates every identifiable DH parameter instead) and OpenCV's five
``calibrateHandEye`` and two ``calibrateRobotWorldHandEye`` methods (fed the same PnP poses; Y for the AX=XB methods
averaged over the fold's views).

The criterion (PASS/FAIL) is the leave-one-out estimate of the prediction error, the mean over the held-out views:
handeyecal's mean over the lowest of OpenCV's seven means, with its 95 % paired bootstrap interval and the number of
views handeyecal predicts better than that method. The same ratio by the median over views follows. Until
2026-12-14 the median was the criterion; ``benchmarks/loo_power.py`` measured, on simulated replicas of each
dataset's geometry where handeyecal's model is the truth, that the median ranks handeyecal behind OpenCV's best far
more often than the mean (ViSP eye-to-hand 44 % of seeds against 26 %, pumpkin 63 % against 33 %, Franka 77 %
against 47 %): with 8-20 views either is mostly the held-out views' own noise, and the median uses less of it.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from handeyecal.diagnose import loo_validation
from handeyecal.io.config import load_config, load_joint_table, load_pose_tables
from handeyecal.pipeline import image_views, refine_views, with_intrinsics_default
from handeyecal.problem import absolute_form, chordal_mean
from handeyecal.se3 import invert, make_transform
from realdata import DATASETS, DATASETS_DIR, dataset_config

AXXB = {
    "tsai": cv2.CALIB_HAND_EYE_TSAI,
    "park": cv2.CALIB_HAND_EYE_PARK,
    "horaud": cv2.CALIB_HAND_EYE_HORAUD,
    "andreff": cv2.CALIB_HAND_EYE_ANDREFF,
    "daniilidis": cv2.CALIB_HAND_EYE_DANIILIDIS,
}
AXYB = {"shah": cv2.CALIB_ROBOT_WORLD_HAND_EYE_SHAH, "li": cv2.CALIB_ROBOT_WORLD_HAND_EYE_LI}


def opencv_axxb(E: np.ndarray, C: np.ndarray, setup: str, flag: int) -> tuple[np.ndarray, np.ndarray]:
    """OpenCV's calibrateHandEye as its documentation says (eye-to-hand: base2gripper as gripper2base)."""
    G = E if setup == "eye_in_hand" else invert(E)
    R, t = cv2.calibrateHandEye(list(G[:, :3, :3]), list(G[:, :3, 3:4]), list(C[:, :3, :3]), list(C[:, :3, 3:4]),
                                method=flag)
    X = make_transform(R, t.ravel())
    A, B = absolute_form(setup, E, C)
    return X, chordal_mean(A @ X @ invert(B))


def opencv_axyb(E: np.ndarray, C: np.ndarray, setup: str, flag: int) -> tuple[np.ndarray, np.ndarray]:
    """calibrateRobotWorldHandEye: cTw_i wTb = cTg gTb_i, i.e. our A_i X = Y B_i with gTb_i = inv(A_i),
    cTw_i = inv(B_i), X = inv(cTg), Y = inv(wTb) (derivation in benchmarks/solvers.py)."""
    A, B = absolute_form(setup, E, C)
    gTb, cTw = invert(A), invert(B)
    R_wb, t_wb, R_cg, t_cg = cv2.calibrateRobotWorldHandEye(
        list(cTw[:, :3, :3]), list(cTw[:, :3, 3:4]), list(gTb[:, :3, :3]), list(gTb[:, :3, 3:4]), method=flag
    )
    return invert(make_transform(R_cg, t_cg.ravel())), invert(make_transform(R_wb, t_wb.ravel()))


def load_views(name: str, **refine: object) -> tuple | None:
    """One dataset's posed views through handeyecal's pipeline: ``(cfg, camera, E, C, detections, Q)`` of the views
    with a pose (``Q`` the joint angles or None), ``refine`` overriding keys of the config's ``refine`` block; None
    (with a message) when the dataset is absent."""
    folder = DATASETS[name][0]
    if not (DATASETS_DIR / folder).is_dir():
        print(f"{name}: dataset not found under {DATASETS_DIR}, skipped")
        return None
    with tempfile.TemporaryDirectory() as tmp:
        cfg = load_config(dataset_config(name, Path(tmp)))
        cfg = replace(cfg, refine={**cfg.refine, **refine})
        robot, _ = load_pose_tables(cfg)
        joint_table = load_joint_table(cfg, len(robot))
        camera, source, _, dets, poses = image_views(cfg, robot.T, workers=1)
        cfg, _ = with_intrinsics_default(cfg, source)  # as the pipeline: intrinsics from these images are refined
    idx = [i for i, p in enumerate(poses) if p.ok]
    Q = None if joint_table is None else joint_table.q[idx]
    C = np.stack([poses[i].T_cam_target for i in idx])
    return cfg, camera, robot.T[idx], C, [dets[i] for i in idx], Q


def opencv_fits(E: np.ndarray, C: np.ndarray, setup: str) -> dict:
    """OpenCV's seven methods as fold fits ``keep (N,) bool -> (X, Y)``, labelled ``cv_<method>``."""
    fits = {}
    for m, flag in AXXB.items():
        fits[f"cv_{m}"] = lambda keep, flag=flag: opencv_axxb(E[keep], C[keep], setup, flag)
    for m, flag in AXYB.items():
        fits[f"cv_{m}"] = lambda keep, flag=flag: opencv_axyb(E[keep], C[keep], setup, flag)
    return fits


def run(name: str, target_scale: str = "auto", joint_offsets: bool = True,
        kinematics: str | None = None) -> dict[str, np.ndarray] | None:
    """Per-view leave-one-out pixel errors (N,) of every method on one dataset (None when it is absent);
    ``kinematics`` overrides ``refine.kinematics`` (offsets, dh)."""
    extra = {} if kinematics is None else {"kinematics": {"model": kinematics}}
    views = load_views(name, target_scale=target_scale, joint_offsets=joint_offsets, **extra)
    if views is None:
        return None
    cfg, camera, E, C, kept_dets, Q = views
    obj = cfg.target.object_points()
    corners = [(obj[d.point_ids], d.uv) for d in kept_dets]

    def ours(keep: np.ndarray):
        return refine_views(cfg, E[keep], C[keep], camera, [d for d, k in zip(kept_dets, keep, strict=True) if k],
                            None if Q is None else Q[keep])

    fits = {"handeyecal": ours, **opencv_fits(E, C, cfg.setup)}
    out = {}
    for label, fit in fits.items():
        rep = loo_validation(E, C, cfg.setup, fold_fit=fit, camera=camera, corners=corners, joints=Q)
        out[label] = rep.reprojection_rms_px
    return out


def _bootstrap_ratio(a: np.ndarray, b: np.ndarray, n: int = 4000, stat=np.median) -> tuple[float, float]:
    """95 % paired bootstrap interval (views resampled) of stat(a) / stat(b), ``stat`` the median or the mean."""
    ok = np.isfinite(a) & np.isfinite(b)
    a, b = a[ok], b[ok]
    idx = np.random.default_rng(0).integers(0, a.size, size=(n, a.size))
    r = stat(a[idx], axis=1) / stat(b[idx], axis=1)
    return float(np.percentile(r, 2.5)), float(np.percentile(r, 97.5))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--datasets", nargs="+", choices=sorted(DATASETS), default=sorted(DATASETS), metavar="NAME",
                    help=f"datasets to run (default: all of {', '.join(sorted(DATASETS))})")
    ap.add_argument("--target-scale", choices=["auto", "fixed", "estimate"], default="auto",
                    help="refine.target_scale for handeyecal (default: auto, as the pipeline)")
    ap.add_argument("--no-joint-offsets", action="store_true", help="refine.joint_offsets: false for handeyecal")
    ap.add_argument("--kinematics", choices=["offsets", "dh"], default=None,
                    help="refine.kinematics for handeyecal where the dataset has joint angles (default: the config's)")
    args = ap.parse_args()
    cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_SILENT)  # OpenCV's Tsai logs every folded failure
    cols = ["handeyecal", *(f"cv_{m}" for m in (*AXXB, *AXYB))]
    print("leave-one-view-out prediction error of the held-out view's corners [px], median (mean) over views;")
    print("ratio = ours / OpenCV's lowest, by the mean over views (the criterion), with its 95% paired bootstrap")
    print("interval and the views where ours beats that method; then the same by the median over views")
    print(f"{'dataset':24s}" + "".join(f"{c:>16s}" for c in cols) + f"{'ratio':>8s}")
    for name in args.datasets:
        res = run(name, args.target_scale, not args.no_joint_offsets, args.kinematics)
        if res is None:
            continue
        med = {k: float(np.nanmedian(v)) if np.isfinite(v).any() else float("nan") for k, v in res.items()}
        mean = {k: float(np.mean(v[np.isfinite(v)])) if np.isfinite(v).any() else float("nan") for k, v in res.items()}
        cells = []
        for stat, values in ((np.mean, mean), (np.median, med)):
            best = min((k for k in values if k != "handeyecal" and np.isfinite(values[k])), key=values.get)
            ratio = values["handeyecal"] / values[best]
            wins = int(np.sum(res["handeyecal"] < res[best]))
            lo, hi = _bootstrap_ratio(res["handeyecal"], res[best], stat=stat)
            cells.append((ratio, best, wins, len(res[best]), lo, hi))
        (r, best, wins, nv, lo, hi), (r_med, best_med, _, _, lo_med, hi_med) = cells
        print(f"{name:24s}" + "".join(f"{med[c]:8.3f} ({mean[c]:5.2f})" for c in cols) + f"{r:8.3f}"
              + ("  PASS" if r < 1 else "  FAIL")
              + f"  vs {best}, 95% CI {lo:.2f}-{hi:.2f}, {wins}/{nv} views better; by the median: {r_med:.3f} vs "
              + f"{best_med}, 95% CI {lo_med:.2f}-{hi_med:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
