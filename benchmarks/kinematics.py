"""Benchmark: an arm with joint zero-offset errors; handeyecal with and without the joint angles, against OpenCV.

Simulated data with exact ground truth (``handeyecal.simulate.render_dataset``, UR5e kinematics, reachable views):
the true arm's joints 2-5 are off by random offsets (one sigma ``--offset-deg``, 0.2 deg by default: an arm that was
never calibrated, or one whose joints deflect under load), the controller reports the nominal model's pose of its
joint readings plus a small i.i.d. pose noise (0.005 deg / 0.02 mm); corners are the exact projections plus
Gaussian pixel noise (0.2 px). For every seed:

- per-view target poses by ``cv2.solvePnP`` on the noisy corners; OpenCV's five ``calibrateHandEye`` and two
  ``calibrateRobotWorldHandEye`` methods on them (``benchmarks/accuracy.py``'s verified mappings);
- handeyecal's ``refine_reprojection`` (RANSAC + closed form + maximum likelihood, noise scales estimated) without
  the joint angles, and with them (``joints=q_reported, robot="ur5e"``: the offsets of joints 2-5 estimated);
- the pose level (``refine_poses``, what a ``target_poses`` config runs) on the same PnP poses as OpenCV, without
  and with the joint angles; and with the joint angles and each PnP pose's covariance (``cov_cam`` from
  ``pnp_covariance``: what a caller with per-view covariances gets, through the API or a config's
  ``target_pose_covariance`` block).

Prints the median error of X (rotation deg, translation mm) per method, the ratios of handeyecal with joints to the
best OpenCV method and to handeyecal without joints, and how well the offsets are recovered (median absolute error
and the fraction within the reported 2-sigma).

Usage::

    python benchmarks/kinematics.py [--seeds 20] [--offset-deg 0.2] [--views 15]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from accuracy import opencv_methods, pnp_poses, verify_opencv_mappings, x_errors


def run(setup: str, seeds: range, offset_deg: float, n_views: int, sigma_px: float) -> dict[str, np.ndarray]:
    from handeyecal.refine import CornerObservations, pnp_covariance, refine_poses, refine_reprojection
    from handeyecal.simulate import KinematicErrors, NoiseModel
    from handeyecal.simulate.dataset import render_dataset

    errs: dict[str, list[tuple[float, float]]] = {}
    off_err, off_in, pose_err, pose_in, cov_err, cov_in = [], [], [], [], [], []
    for seed in seeds:
        rng = np.random.default_rng(10_000 + seed)
        delta = np.zeros(6)
        delta[1:5] = rng.normal(scale=offset_deg, size=4)
        data = render_dataset(setup=setup, n_views=n_views, seed=seed, robot="ur5e",
                              kinematics=KinematicErrors(delta_theta_deg=tuple(delta)),
                              noise=NoiseModel(robot_rot_deg=0.005, robot_trans_mm=0.02))
        obj = data.target.object_points()
        full = [len(ids) == len(obj) for ids in data.point_ids]
        keep = np.flatnonzero(full)  # views with the whole board (solvePnP below needs the same points)
        uv = np.stack([data.point_uv[i] for i in keep]) + rng.normal(scale=sigma_px, size=(keep.size, len(obj), 2))
        E, q, X_true = data.T_base_ee_reported[keep], data.q_reported[keep], data.scene.X
        C = pnp_poses(uv, obj, data.camera)
        for name, X in opencv_methods(setup, E, C).items():
            errs.setdefault(name, []).append(x_errors(X, X_true))
        obs = CornerObservations.from_views([np.arange(len(obj))] * keep.size, list(uv), obj)
        plain = refine_reprojection(obs, E, data.camera, setup, T_cam_target=C)
        errs.setdefault("ours_no_joints", []).append(x_errors(plain.X, X_true))
        kin = refine_reprojection(obs, E, data.camera, setup, T_cam_target=C, joints=q, robot="ur5e")
        errs.setdefault("ours_joints", []).append(x_errors(kin.X, X_true))
        est, sig = np.rad2deg(kin.joint_offsets[1:5]), np.rad2deg(kin.joint_offsets_sigma[1:5])
        off_err.extend(np.abs(est - delta[1:5]))
        off_in.extend(np.abs(est - delta[1:5]) <= 2 * sig)
        # the pose level (what a target_poses config runs): the same PnP poses OpenCV gets
        errs.setdefault("ours_poses_no_joints", []).append(x_errors(refine_poses(E, C, setup).X, X_true))
        pk = refine_poses(E, C, setup, joints=q, robot="ur5e")
        errs.setdefault("ours_poses_joints", []).append(x_errors(pk.X, X_true))
        est, sig = np.rad2deg(pk.joint_offsets[1:5]), np.rad2deg(pk.joint_offsets_sigma[1:5])
        pose_err.extend(np.abs(est - delta[1:5]))
        pose_in.extend(np.abs(est - delta[1:5]) <= 2 * sig)
        cov = np.stack([pnp_covariance(c, obj, data.camera, sigma_px) for c in C])
        pc = refine_poses(E, C, setup, joints=q, robot="ur5e", cov_cam=cov)
        errs.setdefault("ours_poses_joints_cov", []).append(x_errors(pc.X, X_true))
        est, sig = np.rad2deg(pc.joint_offsets[1:5]), np.rad2deg(pc.joint_offsets_sigma[1:5])
        cov_err.extend(np.abs(est - delta[1:5]))
        cov_in.extend(np.abs(est - delta[1:5]) <= 2 * sig)
    out = {k: np.array(v) for k, v in errs.items()}
    out["_offset_abs_err_deg"] = np.array(off_err)
    out["_offset_within_2sigma"] = np.array(off_in)
    out["_pose_offset_abs_err_deg"] = np.array(pose_err)
    out["_pose_offset_within_2sigma"] = np.array(pose_in)
    out["_cov_offset_abs_err_deg"] = np.array(cov_err)
    out["_cov_offset_within_2sigma"] = np.array(cov_in)
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--offset-deg", type=float, default=0.2)
    ap.add_argument("--views", type=int, default=15)
    ap.add_argument("--sigma-px", type=float, default=0.2)
    args = ap.parse_args()
    verify_opencv_mappings()
    print(f"UR5e, joints 2-5 offset by N(0, {args.offset_deg} deg), {args.views} views, {args.sigma_px} px, "
          f"{args.seeds} seeds; median error of X: rotation [deg] / translation [mm]")
    for setup in ("eye_in_hand", "eye_to_hand"):
        t0 = time.perf_counter()
        res = run(setup, range(args.seeds), args.offset_deg, args.views, args.sigma_px)
        med = {k: np.nanmedian(v, axis=0) for k, v in res.items() if not k.startswith("_")}
        cv = {k: v for k, v in med.items() if k.startswith("cv_")}
        best_r = min(v[0] for v in cv.values())
        best_t = min(v[1] for v in cv.values())
        print(f"\n{setup} ({time.perf_counter() - t0:.0f} s)")
        for k, v in sorted(med.items(), key=lambda kv: kv[1][1]):
            print(f"  {k:16s} {v[0]:8.4f} deg {v[1]:8.3f} mm")
        j, p = med["ours_joints"], med["ours_no_joints"]
        print(f"  ours with joints / best OpenCV: rotation {j[0] / best_r:.3f}, translation {j[1] / best_t:.3f}")
        print(f"  ours with joints / ours without: rotation {j[0] / p[0]:.3f}, translation {j[1] / p[1]:.3f}")
        print(f"  joint offsets: median |error| {np.median(res['_offset_abs_err_deg']):.4f} deg, "
              f"{100 * np.mean(res['_offset_within_2sigma']):.0f} % within the reported 2 sigma")
        j, p = med["ours_poses_joints"], med["ours_poses_no_joints"]
        print(f"  pose level with joints / best OpenCV: rotation {j[0] / best_r:.3f}, translation {j[1] / best_t:.3f};"
              f" / pose level without: rotation {j[0] / p[0]:.3f}, translation {j[1] / p[1]:.3f}")
        print(f"  pose-level joint offsets: median |error| {np.median(res['_pose_offset_abs_err_deg']):.4f} deg, "
              f"{100 * np.mean(res['_pose_offset_within_2sigma']):.0f} % within the reported 2 sigma")
        j = med["ours_poses_joints_cov"]
        print(f"  pose level with joints and PnP covariances / best OpenCV: rotation {j[0] / best_r:.3f}, "
              f"translation {j[1] / best_t:.3f}; offsets: median |error| "
              f"{np.median(res['_cov_offset_abs_err_deg']):.4f} deg, "
              f"{100 * np.mean(res['_cov_offset_within_2sigma']):.0f} % within the reported 2 sigma")
    return 0


if __name__ == "__main__":
    sys.exit(main())
