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

``--links`` runs the second benchmark, the full DH model (``refine_reprojection(kinematics="dh")``): the true arm's
link lengths and offsets (``a``, ``d`` of every joint) are off by N(0, ``--link-mm``) (0.3 mm: sub-millimetre
manufacturing tolerance) and its joint zeros by N(0, ``--offset-deg``); the same seeds are rendered from a perfect
arm (nominal kinematics, the same planned views) and fitted by both models. The true arm's base and tool errors
(its first joint's offset and d, its last joint's four parameters) are indistinguishable from a different X and Y;
X is compared with the X they make (:func:`equivalent_truth`). For each model (joint offsets only, full DH) it
prints the median error of X against the perfect arm's with the joint-offset model and with the same model, and how
often the truth lies in X's reported 95 % region (6-dof chi-square on the tangent error), with the counts a
two-sided 95 % binomial test of a calibrated region (p = 0.95) accepts for that many seeds: an honest coverage lies
inside them.

Usage::

    python benchmarks/kinematics.py [--seeds 20] [--offset-deg 0.2] [--views 15]
    python benchmarks/kinematics.py --links [--seeds 20] [--link-mm 0.3] [--offset-deg 0.05]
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


def coverage_interval(n: int, level: float = 0.95, conf: float = 0.95) -> tuple[int, int]:
    """Counts k of n seeds inside a calibrated ``level`` region that a two-sided ``conf`` binomial test accepts."""
    from scipy import stats

    lo = int(stats.binom.ppf((1 - conf) / 2, n, level))
    hi = int(stats.binom.isf((1 - conf) / 2, n, level))
    return lo, min(hi + 1, n)


def equivalent_truth(kin_err, q: np.ndarray, X: np.ndarray, setup: str) -> np.ndarray:
    """The X that the nominal kinematics can reach: the true arm's base and tool errors moved into it.

    The true UR5e's first-joint offset and d are a base error ``B = Rz(dtheta_1) Tz(dd_1)`` and its last joint's
    four parameters a tool error T (``fk_true(q) = B fk_eq(q) T``, fk_eq the nominal arm with the other errors):
    no calibration can tell them from a different X and Y, so the X to compare with is ``T X`` eye-in-hand
    (``X = T_ee_cam``) and ``inv(B) X`` eye-to-hand (``X = T_base_cam``). Checked: T is the same in every view.
    """
    from handeyecal.kinematics import UR5E
    from handeyecal.se3 import invert

    J = UR5E.n_joints
    delta = np.r_[np.deg2rad(kin_err.delta_theta_deg), 1e-3 * np.asarray(kin_err.delta_d_mm),
                  1e-3 * np.asarray(kin_err.delta_a_mm), np.zeros(J)]
    eq = delta.copy()
    eq[[0, J, J - 1, 2 * J - 1, 3 * J - 1, 4 * J - 1]] = 0.0  # joint 1: offset, d; joint 6: offset, d, a, alpha
    B = np.eye(4)
    c, s = np.cos(delta[0]), np.sin(delta[0])
    B[:2, :2] = [[c, -s], [s, c]]
    B[2, 3] = delta[J]
    T = invert(UR5E.with_dh_delta(eq).fk(q)) @ invert(B) @ UR5E.with_dh_delta(delta).fk(q)
    if np.abs(T - T[0]).max() > 1e-9:
        raise RuntimeError("the base/tool split of the true arm's errors is not exact")
    return T[0] @ X if setup == "eye_in_hand" else invert(B) @ X


def run_links(setup: str, seeds: range, link_mm: float, offset_deg: float, n_views: int, sigma_px: float,
              modes: tuple[str, ...]) -> dict[str, dict[str, np.ndarray]]:
    """Per arm ("true", "perfect") and method: X errors (rotation deg, translation mm) and the 6-dof chi-square
    statistic of X's tangent error under its reported covariance, over the seeds."""
    import inspect

    from handeyecal.refine import CornerObservations, refine_reprojection, tangent_error
    from handeyecal.simulate import KinematicErrors, NoiseModel
    from handeyecal.simulate.dataset import render_dataset

    has_dh = "kinematics" in inspect.signature(refine_reprojection).parameters
    out: dict[str, dict[str, list]] = {}
    for seed in seeds:
        rng = np.random.default_rng(20_000 + seed)
        kin_err = KinematicErrors(delta_a_mm=tuple(rng.normal(scale=link_mm, size=6)),
                                  delta_d_mm=tuple(rng.normal(scale=link_mm, size=6)),
                                  delta_theta_deg=tuple(rng.normal(scale=offset_deg, size=6)))
        for arm, kinematics in (("true", kin_err), ("perfect", KinematicErrors())):
            data = render_dataset(setup=setup, n_views=n_views, seed=seed, robot="ur5e", kinematics=kinematics,
                                  noise=NoiseModel(robot_rot_deg=0.005, robot_trans_mm=0.02))
            noise_rng = np.random.default_rng(seed)
            uv = [u + noise_rng.normal(scale=sigma_px, size=u.shape) for u in data.point_uv]
            obs = CornerObservations.from_views(data.point_ids, uv, data.target.object_points())
            E, q = data.T_base_ee_reported, data.q_reported
            X_true = equivalent_truth(kinematics, data.q_true, data.scene.X, setup) if arm == "true" else data.scene.X
            for mode in modes:
                if mode == "dh" and not has_dh:
                    continue
                extra = {"kinematics": mode} if has_dh else {}
                res = refine_reprojection(obs, E, data.camera, setup, T_cam_target=data.scene.T_cam_target,
                                          joints=q, robot="ur5e", **extra)
                e = tangent_error(res.X, X_true)
                chi2 = float(e @ np.linalg.solve(res.uncertainty.cov_X, e))
                row = out.setdefault(f"{arm}/{mode}", {"err": [], "chi2": []})
                row["err"].append(x_errors(res.X, X_true))
                row["chi2"].append(chi2)
    return {k: {kk: np.array(vv) for kk, vv in v.items()} for k, v in out.items()}


def main_links(args: argparse.Namespace) -> int:
    from scipy import stats

    modes = ("offsets", "dh")
    cut = float(stats.chi2.ppf(0.95, 6))
    print(f"UR5e, link a and d off by N(0, {args.link_mm} mm), joint zeros by N(0, {args.offset_deg} deg), "
          f"{args.views} views, {args.sigma_px} px, robot noise 0.005 deg / 0.02 mm, {args.seeds} seeds, joints "
          "given; median error of X: rotation [deg] / translation [mm]; coverage of X's 95 % region")
    lo, hi = coverage_interval(args.seeds)
    print(f"honest coverage for {args.seeds} seeds (two-sided 95 % binomial): {lo}-{hi} of {args.seeds}")
    for setup in ("eye_in_hand", "eye_to_hand"):
        t0 = time.perf_counter()
        res = run_links(setup, range(args.seeds), args.link_mm, args.offset_deg, args.views, args.sigma_px, modes)
        print(f"\n{setup} ({time.perf_counter() - t0:.0f} s)")
        ref = np.median(res["perfect/offsets"]["err"], axis=0)
        for key, r in res.items():
            med = np.median(r["err"], axis=0)
            inside = int(np.sum(r["chi2"] <= cut))
            ok = "honest" if lo <= inside <= hi else "NOT honest"
            same = np.median(res[f"perfect/{key.split('/')[1]}"]["err"], axis=0)
            print(f"  {key:16s} {med[0]:8.4f} deg {med[1]:8.3f} mm   / perfect arm (offsets): rotation "
                  f"{med[0] / ref[0]:5.2f}, translation {med[1] / ref[1]:5.2f}   / perfect arm (same model): "
                  f"{med[0] / same[0]:5.2f}, {med[1] / same[1]:5.2f}   in 95 % region {inside:2d}/{r['chi2'].size} "
                  f"({ok})")
    return 0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--offset-deg", type=float, default=0.2)
    ap.add_argument("--views", type=int, default=15)
    ap.add_argument("--sigma-px", type=float, default=0.2)
    ap.add_argument("--links", action="store_true", help="the full DH benchmark (link length and offset errors)")
    ap.add_argument("--link-mm", type=float, default=0.3)
    args = ap.parse_args()
    if args.links:
        if "--offset-deg" not in sys.argv:
            args.offset_deg = 0.05
        return main_links(args)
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
