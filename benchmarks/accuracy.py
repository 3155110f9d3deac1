"""Accuracy benchmark: handeyecal's maximum-likelihood refinement against OpenCV and the Cramér-Rao lower bound.

Simulated data with exact ground truth (``handeyecal.simulate.make_scene``): a 9 x 6 chessboard (25 mm squares)
projected by ``CameraModel.project`` with Gaussian pixel noise, flange poses perturbed by
``handeyecal.simulate.poses.perturb_robot``. For every regime and seed:

- per-view target poses by ``cv2.solvePnP`` (iterative) on the noisy corners;
- OpenCV: the five ``cv2.calibrateHandEye`` methods and the two ``cv2.calibrateRobotWorldHandEye`` methods, fed the
  PnP poses (mappings verified on noise-free data at start-up);
- ours: the best closed form (``calibrate_poses(method="closed_form")``) then ``refine_reprojection``
  with every noise scale estimated from the data;
- the Cramér-Rao lower bound: the inverse Fisher information of the same model (corner pixels and flange poses)
  at the true parameters, marginalised to X (``handeyecal.refine.crlb_reprojection``).

Pose-level regimes (``--levels pose``): target poses measured directly (a tracker, or PnP treated as a black box),
simulated by ``handeyecal.simulate.simulate_poses`` with the robot noise only, the camera noise only, or both
(0.02-0.1 deg / 0.1-1 mm; the camera's anisotropic as PnP's, roll 0.3x and depth 4x, and once isotropic). Ours is
``calibrate_poses(method="auto")`` (the errors-in-variables refinement, every noise scale estimated), against our
best closed form, OpenCV's seven methods and the pose-level Cramér-Rao bound (``handeyecal.refine.crlb_poses``:
flange poses as nuisance, marginalised). Also measured: the coverage of the reported 95 % region of X, two-sided
against a binomial interval for the number of runs.

Errors are those of X (``T_ee_cam`` eye-in-hand, ``T_base_cam`` eye-to-hand): the rotation angle (degrees) and the
error of the translation part (millimetres; the CRLB is mapped to the same quantity). Sweeps: pixel noise, number of
views, rotation spread (``tilt_max_deg``) and robot noise, both setups. Prints a table (RMS error over seeds / RMS
of the bound; median error / best OpenCV method's median), checks the goals, and writes figures and a JSON file to
``--out``.

Usage::

    python benchmarks/accuracy.py --out bench_out            # full run (40 seeds per regime)
    python benchmarks/accuracy.py --out bench_out --quick    # 8 seeds, fewer sweep values (about 1-2 minutes)
    python benchmarks/accuracy.py --out bench_out --levels pose --seeds 40   # the pose-level regimes only
    python benchmarks/accuracy.py --out bench_blk --levels pose --pose-solver block   # the previous default
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

GOAL_CRLB = 1.10  # RMS error within 10% of the bound
GOAL_CORNER = 0.5  # median translation error vs the best OpenCV method, corner noise dominating
GOAL_ROBOT = 1.0  # same, robot noise dominating
GOAL_ROT = 1.0  # median rotation error vs the best OpenCV method, everywhere


@dataclass(frozen=True)
class Regime:
    """One simulated condition."""

    sweep: str
    n_views: int = 15
    sigma_px: float = 0.3
    tilt_max_deg: float = 35.0
    robot_rot_deg: float = 0.01
    robot_trans_mm: float = 0.05

    @property
    def kind(self) -> str:
        """Which noise dominates: "corner", "robot" or "mixed" (selects the goal that applies)."""
        if self.robot_rot_deg <= 0.005 and self.robot_trans_mm <= 0.02:
            return "corner"
        if self.sigma_px <= 0.1 and self.robot_rot_deg >= 0.02:
            return "robot"
        return "mixed"

    @property
    def label(self) -> str:
        return (f"{self.sweep}: N={self.n_views} px={self.sigma_px:g} tilt={self.tilt_max_deg:g} "
                f"robot={self.robot_rot_deg:g}deg/{self.robot_trans_mm:g}mm")


def regimes(quick: bool) -> list[Regime]:
    """The sweeps. Corner-dominated: robot 0.005 deg / 0.02 mm; robot-dominated: 0.1 px."""
    corner = {"robot_rot_deg": 0.005, "robot_trans_mm": 0.02}
    px = (0.3, 1.0) if quick else (0.1, 0.3, 1.0)
    views = (8, 30) if quick else (8, 15, 30)
    tilts = (15.0, 50.0) if quick else (15.0, 35.0, 50.0)
    robots = ((0.02, 0.1), (0.05, 0.25)) if quick else ((0.01, 0.05), (0.02, 0.1), (0.05, 0.25))
    out = [Regime("pixel_noise", sigma_px=p, **corner) for p in px]
    out += [Regime("n_views", n_views=n) for n in views]
    out += [Regime("tilt", tilt_max_deg=t) for t in tilts]
    out += [Regime("robot_noise", sigma_px=0.1, robot_rot_deg=r, robot_trans_mm=t) for r, t in robots]
    return out


# ----------------------------------------------------------------------------------------------------------------
# simulation
# ----------------------------------------------------------------------------------------------------------------
def camera():
    from handeyecal.camera import CameraModel

    return CameraModel(K=np.array([[1100.0, 0.0, 960.0], [0.0, 1100.0, 600.0], [0.0, 0.0, 1.0]]),
                       dist=np.array([-0.12, 0.08, 4e-4, -3e-4, -0.01]), width=1920, height=1200)


def simulate(setup: str, reg: Regime, seed: int, cam, board: np.ndarray):
    """Scene, corner observations, recorded flange poses; views with a corner outside the image are dropped
    (a chessboard detector needs the whole board)."""
    from handeyecal.refine import CornerObservations
    from handeyecal.se3 import transform_points
    from handeyecal.simulate import make_scene
    from handeyecal.simulate.poses import perturb_robot

    rng = np.random.default_rng(seed)
    scene = make_scene(setup, reg.n_views, rng=rng, tilt_max_deg=reg.tilt_max_deg)
    uv = cam.project(transform_points(scene.T_cam_target, board[None]))
    uv = uv + rng.normal(scale=reg.sigma_px, size=uv.shape)
    E = perturb_robot(scene.T_base_ee, reg.robot_rot_deg, reg.robot_trans_mm, rng)
    inside = np.all((uv[..., 0] >= 0) & (uv[..., 0] < cam.width) & (uv[..., 1] >= 0) & (uv[..., 1] < cam.height),
                    axis=1)
    keep = np.flatnonzero(inside)
    n = keep.size
    obs = CornerObservations(np.repeat(np.arange(n), len(board)), np.tile(board, (n, 1)), uv[keep].reshape(-1, 2))
    return scene, obs, E[keep], scene.T_base_ee[keep], uv[keep]


def pnp_poses(uv: np.ndarray, board: np.ndarray, cam) -> np.ndarray:
    import cv2

    from handeyecal.se3 import so3_exp

    out = np.tile(np.eye(4), (uv.shape[0], 1, 1))
    for i in range(uv.shape[0]):
        ok, rvec, tvec = cv2.solvePnP(board, uv[i], cam.K, cam.dist, flags=cv2.SOLVEPNP_ITERATIVE)
        if not ok:
            raise RuntimeError(f"solvePnP failed on view {i}")
        out[i, :3, :3] = so3_exp(rvec.ravel())
        out[i, :3, 3] = tvec.ravel()
    return out


# ----------------------------------------------------------------------------------------------------------------
# OpenCV
# ----------------------------------------------------------------------------------------------------------------
def opencv_methods(setup: str, T_base_ee: np.ndarray, T_cam_target: np.ndarray) -> dict[str, np.ndarray]:
    """X from OpenCV's seven methods.

    calibrateHandEye(gripper2base, target2cam) returns cam2gripper. Eye-in-hand: gripper2base = T_base_ee,
    target2cam = T_cam_target, X = T_ee_cam. Eye-to-hand: pass base2gripper = inv(T_base_ee) as "gripper2base";
    the result is cam2base = T_base_cam.

    calibrateRobotWorldHandEye(world2cam, base2gripper) returns (base2world, gripper2cam) for
    ``world2cam_i @ base2world = gripper2cam @ base2gripper_i``. Eye-in-hand (world = target): world2cam =
    T_cam_target, base2gripper = inv(T_base_ee), X = inv(gripper2cam). Eye-to-hand (world = target, OpenCV's
    "gripper" = our base, "base" = our flange): T_cam_target @ T_target_ee = T_cam_base @ T_base_ee, so
    base2gripper = T_base_ee and X = inv(gripper2cam) = T_base_cam.
    """
    import cv2

    from handeyecal.se3 import invert, make_transform

    out: dict[str, np.ndarray] = {}
    G = T_base_ee if setup == "eye_in_hand" else invert(T_base_ee)
    for name, flag in (("tsai", cv2.CALIB_HAND_EYE_TSAI), ("park", cv2.CALIB_HAND_EYE_PARK),
                       ("horaud", cv2.CALIB_HAND_EYE_HORAUD), ("andreff", cv2.CALIB_HAND_EYE_ANDREFF),
                       ("daniilidis", cv2.CALIB_HAND_EYE_DANIILIDIS)):
        try:
            R, t = cv2.calibrateHandEye(list(G[:, :3, :3]), list(G[:, :3, 3:]), list(T_cam_target[:, :3, :3]),
                                        list(T_cam_target[:, :3, 3:]), method=flag)
            out[f"cv_{name}"] = make_transform(np.asarray(R), np.asarray(t).ravel())
        except cv2.error:
            out[f"cv_{name}"] = np.full((4, 4), np.nan)
    Bg = invert(T_base_ee) if setup == "eye_in_hand" else T_base_ee
    for name, flag in (("shah", cv2.CALIB_ROBOT_WORLD_HAND_EYE_SHAH), ("li", cv2.CALIB_ROBOT_WORLD_HAND_EYE_LI)):
        try:
            _, _, Rg, tg = cv2.calibrateRobotWorldHandEye(
                list(T_cam_target[:, :3, :3]), list(T_cam_target[:, :3, 3:]), list(Bg[:, :3, :3]),
                list(Bg[:, :3, 3:]), method=flag)
            out[f"cv_rwhe_{name}"] = invert(make_transform(np.asarray(Rg), np.asarray(tg).ravel()))
        except cv2.error:
            out[f"cv_rwhe_{name}"] = np.full((4, 4), np.nan)
    return out


def verify_opencv_mappings() -> None:
    """Every OpenCV method recovers X exactly from noise-free poses, in both setups (or the mapping is wrong)."""
    from handeyecal.se3 import rotation_distance, translation_distance
    from handeyecal.simulate import simulate_poses

    for setup in ("eye_in_hand", "eye_to_hand"):
        ds = simulate_poses(setup, 12, rng=1)
        for name, X in opencv_methods(setup, ds.T_base_ee, ds.T_cam_target).items():
            err_t = float(translation_distance(X, ds.scene.X))
            err_r = float(np.rad2deg(rotation_distance(X, ds.scene.X)))
            if not (err_t < 1e-6 and err_r < 1e-5):
                raise AssertionError(f"OpenCV {name} ({setup}) mapping check failed: {err_r:.2e} deg, {err_t:.2e} m")


# ----------------------------------------------------------------------------------------------------------------
# one regime
# ----------------------------------------------------------------------------------------------------------------
def x_errors(X: np.ndarray, X_true: np.ndarray) -> tuple[float, float]:
    from handeyecal.se3 import rotation_distance, translation_distance

    if not np.isfinite(X).all():
        return float("nan"), float("nan")
    return float(np.rad2deg(rotation_distance(X, X_true))), float(1e3 * translation_distance(X, X_true))


def run_regime(setup: str, reg: Regime, seeds: range, cam, board) -> dict:
    from handeyecal.refine import crlb_reprojection, point_covariance, refine_reprojection
    from handeyecal.refine.robust import best_closed_form

    rows: dict[str, list] = {"ours": [], "closed_form": [], "crlb_rot_deg2": [], "crlb_trans_mm2": [],
                             "time_s": [], "sigma_px": [], "sigma_rot_deg": [], "sigma_trans_mm": [],
                             "excluded": []}
    cv_rows: dict[str, list] = {}
    s_rob = (np.deg2rad(reg.robot_rot_deg), 1e-3 * reg.robot_trans_mm)
    for seed in seeds:
        scene, obs, E, E_true, uv = simulate(setup, reg, seed, cam, board)
        C = pnp_poses(uv, board, cam)
        for name, X in opencv_methods(setup, E, C).items():
            cv_rows.setdefault(name, []).append(x_errors(X, scene.X))
        cf = best_closed_form(E, C, setup)
        rows["closed_form"].append(x_errors(cf.X, scene.X))
        t0 = time.perf_counter()
        res = refine_reprojection(obs, E, cam, setup, cf.X, cf.Y, T_cam_target=C)
        rows["time_s"].append(time.perf_counter() - t0)
        rows["ours"].append(x_errors(res.X, scene.X))
        rows["sigma_px"].append(res.sigma_px)
        rows["sigma_rot_deg"].append(res.sigma_robot_rotation_deg)
        rows["sigma_trans_mm"].append(res.sigma_robot_translation_mm)
        rows["excluded"].append(len(res.views.excluded))
        crlb = crlb_reprojection(obs, E_true, cam, setup, scene.X, scene.Y, reg.sigma_px, s_rob)[:6, :6]
        rows["crlb_rot_deg2"].append(float(np.rad2deg(1.0) ** 2 * np.trace(crlb[:3, :3])))
        c_t, _ = point_covariance(crlb, scene.X, np.zeros(3), "b")  # the error of X's translation part
        rows["crlb_trans_mm2"].append(float(1e6 * np.trace(c_t)))
    ours = np.array(rows["ours"])
    rms = lambda a: float(np.sqrt(np.nanmean(np.asarray(a) ** 2)))  # noqa: E731
    out = {
        "setup": setup, "regime": asdict(reg), "kind": reg.kind, "label": reg.label, "n_seeds": len(seeds),
        "ours_rms_rot_deg": rms(ours[:, 0]), "ours_rms_trans_mm": rms(ours[:, 1]),
        "crlb_rms_rot_deg": float(np.sqrt(np.mean(rows["crlb_rot_deg2"]))),
        "crlb_rms_trans_mm": float(np.sqrt(np.mean(rows["crlb_trans_mm2"]))),
        "ours_median_rot_deg": float(np.median(ours[:, 0])), "ours_median_trans_mm": float(np.median(ours[:, 1])),
        "closed_form_median_rot_deg": float(np.median(np.array(rows["closed_form"])[:, 0])),
        "closed_form_median_trans_mm": float(np.median(np.array(rows["closed_form"])[:, 1])),
        "time_median_s": float(np.median(rows["time_s"])),
        "sigma_px_mean": float(np.mean(rows["sigma_px"])),
        "sigma_rot_deg_mean": float(np.mean(rows["sigma_rot_deg"])),
        "sigma_trans_mm_mean": float(np.mean(rows["sigma_trans_mm"])),
        "views_excluded_total": int(np.sum(rows["excluded"])),
        "opencv": {k: {"median_rot_deg": float(np.nanmedian(np.array(v)[:, 0])),
                       "median_trans_mm": float(np.nanmedian(np.array(v)[:, 1])),
                       "rms_rot_deg": rms(np.array(v)[:, 0]), "rms_trans_mm": rms(np.array(v)[:, 1])}
                   for k, v in cv_rows.items()},
    }
    cv = out["opencv"]
    out["best_cv_trans"] = min(cv, key=lambda k: cv[k]["median_trans_mm"])
    out["best_cv_rot"] = min(cv, key=lambda k: cv[k]["median_rot_deg"])
    out["ratio_crlb_rot"] = out["ours_rms_rot_deg"] / out["crlb_rms_rot_deg"]
    out["ratio_crlb_trans"] = out["ours_rms_trans_mm"] / out["crlb_rms_trans_mm"]
    # sampling sd of each RMS ratio, measured: the relative sd of a mean of squared errors is
    # sd(e^2) / (mean(e^2) sqrt(n)), and the square root halves it. (An isotropic 3-dof error would give
    # 1/sqrt(6 n), 6 % at 40 seeds; X's error is usually dominated by one axis, which makes it up to twice that.)
    for q, col in (("rot", 0), ("trans", 1)):
        e2 = ours[:, col] ** 2
        e2 = e2[np.isfinite(e2)]
        out[f"ratio_crlb_{q}_sd"] = float(out[f"ratio_crlb_{q}"] * 0.5 * np.std(e2) / (np.mean(e2) * np.sqrt(e2.size)))
    # within sampling noise of the goal: the ratio minus two of its sds at most GOAL_CRLB
    out["crlb_within_noise"] = all(out[f"ratio_crlb_{q}"] - 2 * out[f"ratio_crlb_{q}_sd"] <= GOAL_CRLB
                                   for q in ("rot", "trans"))
    out["ratio_cv_trans"] = out["ours_median_trans_mm"] / cv[out["best_cv_trans"]]["median_trans_mm"]
    out["ratio_cv_rot"] = out["ours_median_rot_deg"] / cv[out["best_cv_rot"]]["median_rot_deg"]
    goal_t = {"corner": GOAL_CORNER, "robot": GOAL_ROBOT}.get(reg.kind)
    out["goals"] = {
        "crlb": max(out["ratio_crlb_rot"], out["ratio_crlb_trans"]) <= GOAL_CRLB,
        "rotation_vs_opencv": out["ratio_cv_rot"] <= GOAL_ROT,
        "translation_vs_opencv": None if goal_t is None else out["ratio_cv_trans"] <= goal_t,
    }
    return out


# ----------------------------------------------------------------------------------------------------------------
# pose level: target poses given (tracker), robot and camera noise in every combination
# ----------------------------------------------------------------------------------------------------------------
GOAL_COVERAGE = (0.93, 0.97)  # the reported 95 % region of X, pooled over the pose-level runs


@dataclass(frozen=True)
class PoseRegime:
    """One pose-level condition: robot noise (flange frame, isotropic) and camera noise (camera axes)."""

    sweep: str
    robot_rot_deg: float
    robot_trans_mm: float
    cam_rot_deg: float
    cam_trans_mm: float
    cam_roll_factor: float = 0.3
    cam_depth_factor: float = 4.0
    n_views: int = 15

    def noise(self):
        from handeyecal.simulate import NoiseModel

        return NoiseModel(robot_rot_deg=self.robot_rot_deg, robot_trans_mm=self.robot_trans_mm,
                          cam_rot_deg=self.cam_rot_deg, cam_trans_mm=self.cam_trans_mm,
                          cam_roll_factor=self.cam_roll_factor, cam_depth_factor=self.cam_depth_factor)

    @property
    def label(self) -> str:
        cam = f"cam={self.cam_rot_deg:g}deg/{self.cam_trans_mm:g}mm"
        if self.cam_roll_factor == 1.0 and self.cam_depth_factor == 1.0:
            cam += " iso"
        return f"{self.sweep}: N={self.n_views} robot={self.robot_rot_deg:g}deg/{self.robot_trans_mm:g}mm {cam}"


def pose_regimes(quick: bool) -> list[PoseRegime]:
    """Robot noise only, camera noise only, both (0.02-0.1 deg / 0.1-1 mm); 'both' also with isotropic camera
    noise (the issue's regime: 0.05 deg / 0.5 mm on both)."""
    levels = ((0.05, 0.5),) if quick else ((0.02, 0.1), (0.05, 0.5), (0.1, 1.0))
    out = [PoseRegime("robot_only", r, t, 0.0, 0.0) for r, t in levels]
    out += [PoseRegime("camera_only", 0.0, 0.0, r, t) for r, t in levels]
    out += [PoseRegime("both", r, t, r, t) for r, t in levels]
    out += [PoseRegime("both_iso", 0.05, 0.5, 0.05, 0.5, 1.0, 1.0)]
    return out


def _binomial_interval(k: int, n: int, level: float = 0.95) -> tuple[float, float]:
    """Clopper-Pearson interval of a binomial proportion."""
    from scipy import stats

    lo = 0.0 if k == 0 else float(stats.beta.ppf(0.5 - level / 2, k, n - k + 1))
    hi = 1.0 if k == n else float(stats.beta.ppf(0.5 + level / 2, k + 1, n - k))
    return lo, hi


def _median_ratio_sd(a: np.ndarray, b: np.ndarray, n_boot: int = 400) -> float:
    """Bootstrap sd (over seeds, paired) of median(a) / median(b)."""
    rng = np.random.default_rng(0)
    idx = rng.integers(0, a.size, (n_boot, a.size))
    return float(np.std(np.nanmedian(a[idx], axis=1) / np.nanmedian(b[idx], axis=1)))


def run_pose_regime(setup: str, reg: PoseRegime, seeds: range) -> dict:
    import handeyecal
    from handeyecal.refine import crlb_poses, point_covariance
    from handeyecal.simulate import simulate_poses

    noise = reg.noise()
    s_cam = np.r_[np.deg2rad(reg.cam_rot_deg) * np.array([1.0, 1.0, reg.cam_roll_factor]),
                  1e-3 * reg.cam_trans_mm * np.array([1.0, 1.0, reg.cam_depth_factor])]
    s_rob = (np.deg2rad(reg.robot_rot_deg), 1e-3 * reg.robot_trans_mm) if reg.robot_rot_deg + reg.robot_trans_mm \
        else None
    rows: dict[str, list] = {"ours": [], "closed_form": [], "crlb_rot_deg2": [], "crlb_trans_mm2": [], "time_s": [],
                             "inside": [], "excluded": []}
    cv_rows: dict[str, list] = {}
    for seed in seeds:
        ds = simulate_poses(setup, reg.n_views, noise, rng=seed)
        E, C, X_true = ds.T_base_ee, ds.T_cam_target, ds.scene.X
        for name, X in opencv_methods(setup, E, C).items():
            cv_rows.setdefault(name, []).append(x_errors(X, X_true))
        cf = handeyecal.calibrate_poses(E, C, setup, method="closed_form")
        rows["closed_form"].append(x_errors(cf.X, X_true))
        t0 = time.perf_counter()
        res = handeyecal.calibrate_poses(E, C, setup)
        rows["time_s"].append(time.perf_counter() - t0)
        rows["ours"].append(x_errors(res.X, X_true))
        rows["inside"].append(bool(res.uncertainty.contains(X_true)))
        rows["excluded"].append(len(res.refinement["excluded_views"]))
        # the bound; a noise source that is off gets 1e-6 of the other's size (the bound is continuous there)
        sc = np.maximum(s_cam, 1e-6 * np.r_[[s_rob[0]] * 3, [s_rob[1]] * 3]) if s_rob is not None else s_cam
        crlb = crlb_poses(ds.scene.T_base_ee, ds.scene.T_cam_target, setup, X_true, ds.scene.Y, s_rob,
                          sigma_cam=sc)[:6, :6]
        rows["crlb_rot_deg2"].append(float(np.rad2deg(1.0) ** 2 * np.trace(crlb[:3, :3])))
        c_t, _ = point_covariance(crlb, X_true, np.zeros(3), "b")
        rows["crlb_trans_mm2"].append(float(1e6 * np.trace(c_t)))
    ours, cfe = np.array(rows["ours"]), np.array(rows["closed_form"])
    rms = lambda a: float(np.sqrt(np.nanmean(np.asarray(a) ** 2)))  # noqa: E731
    cv = {k: np.array(v) for k, v in cv_rows.items()}
    out = {"setup": setup, "regime": asdict(reg), "label": reg.label, "n_seeds": len(seeds),
           "ours_rms_rot_deg": rms(ours[:, 0]), "ours_rms_trans_mm": rms(ours[:, 1]),
           "crlb_rms_rot_deg": float(np.sqrt(np.mean(rows["crlb_rot_deg2"]))),
           "crlb_rms_trans_mm": float(np.sqrt(np.mean(rows["crlb_trans_mm2"]))),
           "ours_median_rot_deg": float(np.median(ours[:, 0])), "ours_median_trans_mm": float(np.median(ours[:, 1])),
           "closed_form_median_rot_deg": float(np.median(cfe[:, 0])),
           "closed_form_median_trans_mm": float(np.median(cfe[:, 1])),
           "time_median_s": float(np.median(rows["time_s"])), "n_inside": int(np.sum(rows["inside"])),
           "views_excluded_total": int(np.sum(rows["excluded"])),
           "opencv": {k: {"median_rot_deg": float(np.nanmedian(v[:, 0])),
                          "median_trans_mm": float(np.nanmedian(v[:, 1])), "rms_rot_deg": rms(v[:, 0]),
                          "rms_trans_mm": rms(v[:, 1])} for k, v in cv.items()}}
    # the best closed form, per column: ours or any of OpenCV's
    every = {"closed_form": cfe, **cv}
    for q, col in (("rot", 0), ("trans", 1)):
        best = min(every, key=lambda k: float(np.nanmedian(every[k][:, col])))
        out[f"best_cf_{q}"] = best
        out[f"ratio_cf_{q}"] = out[f"ours_median_{q}_{'deg' if q == 'rot' else 'mm'}"] / float(
            np.nanmedian(every[best][:, col]))
        out[f"ratio_cf_{q}_sd"] = _median_ratio_sd(ours[:, col], every[best][:, col])
        out[f"ratio_crlb_{q}"] = out[f"ours_rms_{q}_{'deg' if q == 'rot' else 'mm'}"] / out[
            f"crlb_rms_{q}_{'deg' if q == 'rot' else 'mm'}"]
        e2 = ours[:, col] ** 2
        out[f"ratio_crlb_{q}_sd"] = float(out[f"ratio_crlb_{q}"] * 0.5 * np.std(e2) / (np.mean(e2) * np.sqrt(e2.size)))
    out["coverage"] = out["n_inside"] / len(seeds)
    out["goals"] = {
        "never_worse_than_closed_forms": max(out["ratio_cf_rot"], out["ratio_cf_trans"]) <= 1.0,
        "crlb": max(out["ratio_crlb_rot"], out["ratio_crlb_trans"]) <= GOAL_CRLB,
    }
    out["within_noise"] = {
        "never_worse_than_closed_forms": all(out[f"ratio_cf_{q}"] - 2 * out[f"ratio_cf_{q}_sd"] <= 1.0
                                             for q in ("rot", "trans")),
        "crlb": all(out[f"ratio_crlb_{q}"] - 2 * out[f"ratio_crlb_{q}_sd"] <= GOAL_CRLB for q in ("rot", "trans")),
    }
    return out


def print_pose_table(results: list[dict]) -> dict:
    """The pose-level table; returns the pooled coverage figures."""
    head = (f"{'setup':<11} {'regime':<60} | {'rot RMS/CRLB':>13} {'trans RMS/CRLB':>14} | "
            f"{'med rot ours/bestCF':>24} {'med trans ours/bestCF':>24} | {'cover':>5} | {'ms':>4}")
    print(head)
    print("-" * len(head))
    for r in results:
        def fl(k, g=r["goals"], wn=r["within_noise"]):
            return " ok" if g[k] else (" ~ " if wn[k] else " !!")

        print(f"{r['setup']:<11} {r['label']:<60} | "
              f"{r['ratio_crlb_rot']:>6.3f}+-{r['ratio_crlb_rot_sd']:.2f}{fl('crlb')} "
              f"{r['ratio_crlb_trans']:>6.3f}+-{r['ratio_crlb_trans_sd']:.2f}{fl('crlb')} | "
              f"{r['ours_median_rot_deg']:.4f}/{r['ours_median_rot_deg'] / r['ratio_cf_rot']:.4f}"
              f"={r['ratio_cf_rot']:.2f}+-{r['ratio_cf_rot_sd']:.2f}{fl('never_worse_than_closed_forms')} "
              f"{r['ours_median_trans_mm']:.3f}/{r['ours_median_trans_mm'] / r['ratio_cf_trans']:.3f}"
              f"={r['ratio_cf_trans']:.2f}+-{r['ratio_cf_trans_sd']:.2f}{fl('never_worse_than_closed_forms')} | "
              f"{r['coverage']:>5.2f} | {1e3 * r['time_median_s']:>4.0f}")
    k = sum(r["n_inside"] for r in results)
    n = sum(r["n_seeds"] for r in results)
    lo, hi = _binomial_interval(k, n)
    pooled = {"inside": k, "runs": n, "coverage": k / max(n, 1), "interval95": (lo, hi),
              "goal": GOAL_COVERAGE, "ok": GOAL_COVERAGE[0] <= k / max(n, 1) <= GOAL_COVERAGE[1],
              "consistent": lo <= GOAL_COVERAGE[1] and hi >= GOAL_COVERAGE[0]}
    print()
    print(f"bestCF: the best of our closed form and OpenCV's 7 methods for that column (median over seeds; goal: ours "
          f"<= 1, '~': above by less than two bootstrap sds). RMS/CRLB: the pose-level bound (crlb_poses), goal <= "
          f"{GOAL_CRLB}. cover: truth inside the reported 95 % region of X.")
    print(f"pooled coverage of the 95 % region: {k}/{n} = {k / max(n, 1):.3f} (95 % binomial interval "
          f"{lo:.3f}-{hi:.3f}; goal {GOAL_COVERAGE[0]}-{GOAL_COVERAGE[1]}: "
          f"{'ok' if pooled['ok'] else ('consistent' if pooled['consistent'] else 'MISSED')})")
    return pooled


# ----------------------------------------------------------------------------------------------------------------
# report
# ----------------------------------------------------------------------------------------------------------------
def print_table(results: list[dict]) -> None:
    head = (f"{'setup':<11} {'regime':<52} {'kind':<6} | {'rot RMS/CRLB':>12} {'trans RMS/CRLB':>14} | "
            f"{'med rot ours/bestCV':>20} {'med trans ours/bestCV':>22} | {'ms':>5}")
    print(head)
    print("-" * len(head))
    for r in results:
        g = r["goals"]
        flag = lambda ok: "" if ok is None else (" ok" if ok else " !!")  # noqa: E731
        crlb_flag = " ok" if g["crlb"] else (" ~ " if r["crlb_within_noise"] else " !!")
        print(
            f"{r['setup']:<11} {r['label']:<52} {r['kind']:<6} | "
            f"{r['ratio_crlb_rot']:>6.3f}+-{r['ratio_crlb_rot_sd']:.2f}{crlb_flag} "
            f"{r['ratio_crlb_trans']:>8.3f}+-{r['ratio_crlb_trans_sd']:.2f}{crlb_flag} | "
            f"{r['ours_median_rot_deg']:.4f}/{r['opencv'][r['best_cv_rot']]['median_rot_deg']:.4f}"
            f"={r['ratio_cv_rot']:.2f}{flag(g['rotation_vs_opencv'])} "
            f"{r['ours_median_trans_mm']:.3f}/{r['opencv'][r['best_cv_trans']]['median_trans_mm']:.3f}"
            f"={r['ratio_cv_trans']:.2f}{flag(g['translation_vs_opencv'])} | {1e3 * r['time_median_s']:>5.0f}"
        )
    print()
    print("RMS/CRLB: RMS error of X over the seeds divided by the RMS of the Cramér-Rao bound, +- its sampling sd "
          f"measured from the seeds (goal <= {GOAL_CRLB}; '~': above it by less than two sds, i.e. consistent with "
          "the goal at this number of seeds).")
    print(f"ours/bestCV: median error divided by the best of OpenCV's 7 methods for that column (goals: rotation "
          f"<= {GOAL_ROT} everywhere, translation <= {GOAL_CORNER} corner-dominated, <= {GOAL_ROBOT} "
          "robot-dominated). ms: median refinement time.")


def figures(results: list[dict], out: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    xkey = {"pixel_noise": ("sigma_px", "corner noise (px)"), "n_views": ("n_views", "number of views"),
            "tilt": ("tilt_max_deg", "tilt_max_deg (rotation spread)"),
            "robot_noise": ("robot_rot_deg", "robot noise (deg; mm = 5x)")}
    for sweep, (key, xlabel) in xkey.items():
        fig, axes = plt.subplots(2, 2, figsize=(11, 8), constrained_layout=True)
        for col, setup in enumerate(("eye_in_hand", "eye_to_hand")):
            rs = sorted([r for r in results if r["setup"] == setup and r["regime"]["sweep"] == sweep],
                        key=lambda r: r["regime"][key])
            if not rs:
                continue
            x = [r["regime"][key] for r in rs]
            for row, (q, unit) in enumerate((("rot", "deg"), ("trans", "mm"))):
                ax = axes[row, col]
                for name in rs[0]["opencv"]:
                    ax.plot(x, [r["opencv"][name][f"median_{q}_{unit}"] for r in rs], color="0.6", lw=1, marker=".",
                            label="OpenCV (7 methods)" if name == "cv_tsai" else None)
                ax.plot(x, [r[f"closed_form_median_{q}_{unit}"] for r in rs], "C1--", marker="s",
                        label="best closed form (ours)")
                ax.plot(x, [r[f"ours_median_{q}_{unit}"] for r in rs], "C0-", marker="o", lw=2,
                        label="ML refinement, median")
                ax.plot(x, [r[f"ours_rms_{q}_{unit}"] for r in rs], "C0:", marker="o", label="ML refinement, RMS")
                ax.plot(x, [r[f"crlb_rms_{q}_{unit}"] for r in rs], "k-", lw=1, label="Cramér-Rao bound (RMS)")
                ax.set_yscale("log")
                ax.set_xlabel(xlabel)
                ax.set_ylabel(f"error of X ({unit})")
                ax.set_title(f"{setup}: {'rotation' if q == 'rot' else 'translation'}")
                ax.grid(True, which="both", alpha=0.3)
        axes[0, 0].legend(fontsize=8)
        fig.suptitle(f"Accuracy of X vs {xlabel}")
        p = out / f"accuracy_{sweep}.png"
        fig.savefig(p, dpi=110)
        plt.close(fig)
        paths.append(p)
    return paths


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", required=True, type=Path, help="folder for the figures and results.json")
    ap.add_argument("--quick", action="store_true", help="8 seeds and fewer sweep values (about 1-2 minutes)")
    ap.add_argument("--seeds", type=int, default=None, help="seeds per regime (default 40, quick 8)")
    ap.add_argument("--setups", nargs="+", default=["eye_in_hand", "eye_to_hand"],
                    choices=["eye_in_hand", "eye_to_hand"])
    ap.add_argument("--levels", nargs="+", default=["image", "pose"], choices=["image", "pose"],
                    help="image-level regimes (corners, refine_reprojection), pose-level ones (calibrate_poses)")
    ap.add_argument("--pose-solver", default="posefast", choices=["posefast", "block"],
                    help="calibrate_poses's plain-case solver (handeyecal.problem.PLAIN_SOLVER): the default "
                         "(refine.posefast) or the block framework's refine_poses (the previous default)")
    args = ap.parse_args(argv)

    import handeyecal.problem
    from handeyecal.targets import TargetSpec

    handeyecal.problem.PLAIN_SOLVER = args.pose_solver

    args.out.mkdir(parents=True, exist_ok=True)
    n_seeds = args.seeds or (8 if args.quick else 40)
    t_start = time.perf_counter()
    verify_opencv_mappings()
    cam = camera()
    board = TargetSpec("chessboard", 9, 6, 0.025).object_points()
    results, pose_results = [], []
    for setup in args.setups:
        if "image" in args.levels:
            for k, reg in enumerate(regimes(args.quick)):
                seeds = range(10000 * (k + 1), 10000 * (k + 1) + n_seeds)
                results.append(run_regime(setup, reg, seeds, cam, board))
                print(f"  {setup} {reg.label}: done ({time.perf_counter() - t_start:.0f} s)", file=sys.stderr)
        if "pose" in args.levels:
            for k, preg in enumerate(pose_regimes(args.quick)):
                seeds = range(500000 + 1000 * k, 500000 + 1000 * k + n_seeds)
                pose_results.append(run_pose_regime(setup, preg, seeds))
                print(f"  {setup} {preg.label}: done ({time.perf_counter() - t_start:.0f} s)", file=sys.stderr)
    goals, noise, paths, pooled = [], 0, [], None
    if results:
        print()
        print_table(results)
        paths = figures(results, args.out)
        goals = [v for r in results for v in r["goals"].values() if v is not None]
        noise = sum(1 for r in results if not r["goals"]["crlb"] and r["crlb_within_noise"])
    if pose_results:
        print()
        pooled = print_pose_table(pose_results)
        goals += [v for r in pose_results for v in r["goals"].values()] + [pooled["ok"]]
        noise += sum(1 for r in pose_results for k, v in r["goals"].items() if not v and r["within_noise"][k])
    meta = {"command": " ".join([Path(sys.argv[0]).name, *(argv if argv is not None else sys.argv[1:])]),
            "seeds_per_regime": n_seeds, "elapsed_s": time.perf_counter() - t_start,
            "goals_met": int(sum(goals)), "goals_total": len(goals), "within_sampling_noise": noise,
            "pose_coverage": pooled}
    (args.out / "results.json").write_text(json.dumps({"meta": meta, "results": results,
                                                       "pose_results": pose_results}, indent=1))
    print(f"\ngoals met: {sum(goals)}/{len(goals)} ({noise} of the misses within two sampling sds); figures: "
          f"{', '.join(str(p) for p in paths) or '-'}; {meta['elapsed_s']:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
