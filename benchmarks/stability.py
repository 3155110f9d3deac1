"""Benchmark: is the result stable over views, and does its reported uncertainty match its real spread?

Usage::

    python benchmarks/stability.py                               # real datasets, then simulated (both setups)
    python benchmarks/stability.py --quick                       # 4 seeds, one of them jackknifed
    python benchmarks/stability.py --no-sim --datasets pumpkin   # one real dataset
    python benchmarks/stability.py --no-real --setup eye_in_hand --seeds 20 --level images

**Real datasets** (every entry of ``tests/realdata.py``'s ``DATASETS`` whose folder exists under
``../shared/datasets`` relative to the repository root, or under ``--datasets-dir``; absent ones are skipped with a
line saying so). Each is calibrated as ``handeyecal calibrate`` does (``load_config`` + ``run_calibration``: RANSAC,
exclusions, the scale decision, the joint offsets where the config has a ``joints`` block, the validation and the
verdict), on all images, then once per view with that view removed: the jackknife over views, the WHOLE estimator
re-run on each fold. A view is an image in which the target was detected and posed (an image that failed detection
contributes nothing and is not a fold; a view the refinement excluded is one). Dropping a view means writing a
config of the same dataset without it: ``images`` the explicit list of the other images, and the same row removed
from the robot poses, joint angles and timestamps (one-file-per-view blocks get the list of the other files; a
single-file block is rewritten as a 4x4 ``matrix`` CSV in metres, or a CSV of joint angles in radians, from the
table the full config reads; the fold's tables are checked against the full one's). Detections are cached in a
temporary folder, so folds do not detect again.

Figures (frames and units: ``docs/conventions.md``; X is ``T_ee_cam`` eye-in-hand, ``T_base_cam`` eye-to-hand):

- the deviation of an estimate X_i from a reference X is ``e = (omega, dt)``: ``omega = log(R_i R^T)`` (rad, the
  left tangent's rotation, in X's parent frame) and ``dt = t_i - t`` (m, the error of X's origin; what
  ``Uncertainty.sigma_X_translation_mm`` quotes and the verdict compares, ``handeyecal.diagnose.validation.sigmas_X``);
- the reported covariance of the same quantities, from the full run's ``result.uncertainty.cov_X`` (6x6 left
  tangent ``(omega, v)``): rotation block ``cov_X[:3, :3]``, origin block ``J cov_X J^T`` with
  ``J = [-skew(t), I]`` (``handeyecal.refine.point_covariance`` of the origin);
- the jackknife covariance ``C_jack = (n-1)/n sum_i (e_i - ebar)(e_i - ebar)^T`` over the n folds, e_i the
  deviation of fold i from the full X;
- **ratio** = ``sqrt(trace C_jack) / sqrt(trace C_reported)`` of the 3x3 blocks, for translation (origin, mm) and
  rotation (deg): 1 when the reported uncertainty is the real spread over views;
- **largest one-view move** = ``max_i |dt_i| / sqrt(trace C_reported,t)`` (translation) and the same with
  ``|omega_i|`` (rotation), with the view whose removal moves X most.

Goals (PASS/FAIL, per dataset): both ratios in [0.67, 1.5]; largest move (translation and rotation) <= 1.5 sigma.
The verdict of the full run is printed, and every fold whose verdict or whose set of excluded views differs from
the full run's. ``--no-joint-offsets`` runs the datasets that record joint angles (the Franka set) with
``refine.joint_offsets: false``, as before the joint-offset model existed.

**Simulated datasets** where the truth is known: ``handeyecal.simulate.render_dataset`` on a UR5e
(``robot="ur5e"``) whose true arm differs from the nominal model the controller reports with by systematic DH
errors drawn per seed (``KinematicErrors``: the link lengths ``a`` of joints 1-5 and the offsets ``d`` of joints
2-5 off by N(0, ``--dh-mm``), 0.3 mm by default, the zeros of joints 2-5 by N(0, ``--theta-deg``), 0.03 deg), plus
the usual small i.i.d. pose noise (0.01 deg / 0.05 mm, ``noise_preset("low")``). The calibration is given NO joint
angles: the systematic error is unmodelled. The other DH parameters stay exact because their error is a constant
transform: every parameter of joint 6 moves the flange by a fixed ``T_ee_true = T_ee_nominal @ D`` (checked
numerically to 1e-16), d and theta of joint 1 the base by a fixed ``D @ T_base``; data cannot tell them from X or
Y, and the X the nominal model needs is then not the true one (eye-in-hand ``D @ X`` with joint 6's D;
eye-to-hand, X = ``T_base_cam``, joint 1's), so drawing them would score an estimator against a truth no data
determines. ``--dh-mm 0 --theta-deg 0`` is the control: a perfect arm, where the model holds. Two levels
(``--level``):

- ``images`` (what the issue asks for): ``write_dataset`` writes the folder and its ``config.yaml`` (checked to
  have no ``joints`` block); the pipeline runs on it as above (detection, PnP, the whole estimator, verdict).
  Costs about 6 s of rendering, 6 s of detection and 2 s of calibration per 15-view seed, and n more runs per
  jackknifed seed;
- ``corners``: the same rendered geometry, but the corners are the exact projections plus Gaussian noise
  (``--sigma-px``; 0.02 px by default, about what the pipeline estimates on the rendered images) and the estimator
  is ``refine_reprojection`` on them (RANSAC, exclusions and noise estimation; started from ``cv2.solvePnP`` poses,
  as ``benchmarks/kinematics.py``): no detection and no pipeline, so more seeds for the time (rendering still
  costs its 6 s). The same answer as ``images`` means the detection is not what decides the coverage.

Per setup and level: median error of X against the truth (rotation deg, origin mm), the reported one-sigma
(``sqrt(trace)`` as above), the RMS over seeds of error / reported sigma (1 when honest), the fraction of seeds
whose truth lies in the reported 95 % region (``Uncertainty.contains``: the 6-dof Mahalanobis distance under
``cov_X`` against ``region_threshold(0.95)``, which accounts for estimated noise scales) with its Clopper-Pearson
95 % interval, and, on the first ``--jack-seeds`` seeds, the jackknife ratio as for real data and the RMS of
error / jackknife sigma. Goal: coverage 90-99 %: PASS when the interval meets [90 %, 99 %] (FAIL when the seed
count rules the band out); the median jackknife ratios against [0.67, 1.5].

Tables are Markdown. The exit code is 0 (a benchmark); the PASS/FAIL lines say whether each goal is met.

Baseline (2026-12-18, the code of be084fb): jackknife / reported sigma, translation / rotation, and the largest
one-view move: pumpkin 5.83 / 4.76, 3.64 sigma (8 of 16 folds turn "usable" into "do not use", each by undoing the
exclusion of views 5-8); ViSP 2023 1.83 / 1.47, 1.23 sigma; Franka 1.57 / 2.50, 1.66 sigma (1.14 / 1.37, 0.99 sigma
with ``--no-joint-offsets``, the issue's figures); leo038 10.2 / 8.1, 10.2 sigma (without images16.jpg); ViSP
eye-in-hand 1.90 / 1.47, 1.33 sigma; ViSP eye-to-hand 2.48 / 1.42, 1.87 sigma. Simulated, 0.3 mm / 0.03 deg DH
errors: coverage eye-in-hand 3/12 (images), 7/16 (corners), eye-to-hand 0/12, 0/16, the truth 3.6-9x the reported
origin sigma (RMS), verdict "good" in 20 of 24 image-level seeds; the jackknife ratio stays 0.8-1.4 there (the
systematic error moves X the same way whatever view is left out). Control (perfect arm, corners): 15/16 in both
setups, jackknife ratio 1.0-1.2.

With the correlated robot pose error in the uncertainty (``refine.systematic``, the pipeline's default without
joints; ``handeyecal.refine.systematic``), 2026-12-18, ``--level corners --seeds 10 --jack-seeds 0``: coverage
eye-in-hand 7/10 (4/10 with ``--no-systematic``, same seeds), RMS error / reported origin sigma 2.54 (3.90);
eye-to-hand 2/10 (0/10), 2.96 (8.50); eye-in-hand over 20 seeds 16/20 (56-94 %), RMS 2.15. Pose level
(``tests/test_systematic.py``'s sessions, 16 seeds): eye-in-hand 15/16 (8/16). Real data: the jackknife ratio
falls where the views share an error the jackknife cannot see (pumpkin
0.59 / 0.43, ViSP 2023 0.39 / 0.54; ViSP eye-in-hand 1.37 / 0.76).

2026-12-24: the jackknife judged against what the model expects of it (``Uncertainty.cov_jackknife_expected``: the
part of the correlated error the views share moves every fold alike, and each fold's leverage makes a jackknife
over-state a linear estimate's variance; both from ``handeyecal.refine.systematic.expected_jackknife``), printed
beside the ratio to the reported sigma, and the correlated error's lengths 1 m / 2 rad. Real data (``--no-sim``),
jackknife / expected, translation / rotation (jackknife / reported in brackets): Franka 0.93 / 1.11 (the same: joints
given, no correlated model), pumpkin 0.97 / 0.83 (0.64 / 0.31), ViSP eye-in-hand 1.17 / 1.04 (1.18 / 1.12), ViSP
eye-to-hand 1.27 / 0.95 (1.61 / 1.32), ViSP 2023 0.45 / 0.62 (0.45 / 0.60), leo038 3.67 / 5.59 (1.91 / 3.54, the
largest one-view move 3.49 sigma: its intrinsics are calibrated from the same images, each fold here calibrates them
again, and the pipeline held them fixed); with such intrinsics refined with X by default
(``pipeline.with_intrinsics_default``) leo038 reads 0.46 / 1.03 (0.24 / 0.64), its largest move 0.28 sigma, its
jackknife 5.5 mm instead of 45.7 mm. Simulated (``--no-real --level both --seeds 10
--jack-seeds 0``), coverage before -> after: eye-in-hand images 7/10 -> 9/10, corners 7/10 -> 8/10; eye-to-hand
images 2/10 -> 6/10, corners 2/10 -> 7/10.
"""

from __future__ import annotations

import argparse
import copy
import os
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
sys.path.insert(0, str(Path(__file__).resolve().parent))
import realdata

RATIO_BAND = (0.67, 1.5)
MAX_MOVE_SIGMA = 1.5
COVERAGE_BAND = (0.90, 0.99)
LEVEL = 0.95


# ----------------------------------------------------------------------------------------------------------------
# deviations, reported and jackknife covariances
# ----------------------------------------------------------------------------------------------------------------
def deviation(X: np.ndarray, X_ref: np.ndarray) -> np.ndarray:
    """Deviation (6,) of X from X_ref: ``omega = log(R R_ref^T)`` (rad) and ``dt = t - t_ref`` (m)."""
    from handeyecal.se3 import so3_log

    return np.r_[so3_log(X[:3, :3] @ X_ref[:3, :3].T), X[:3, 3] - X_ref[:3, 3]]


def reported_blocks(unc, expected: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """The reported 3x3 covariances of X's rotation (rad^2) and of its origin (m^2), from ``cov_X``; with
    ``expected``, those of the covariance the model expects a jackknife over views to show
    (``Uncertainty.cov_jackknife_expected``: without the part of a correlated robot error the views share, with
    the folds' leverage)."""
    from handeyecal.refine import point_covariance

    C = np.asarray(unc.cov_jackknife_expected if expected else unc.cov)[:6, :6]
    c_origin, _ = point_covariance(C, unc.X, np.zeros(3), "b")
    return C[:3, :3], c_origin


@dataclass
class Jackknife:
    """Jackknife of X over views against the reported uncertainty (module docstring for the definitions)."""

    sigma_rep_t_mm: float
    sigma_rep_r_deg: float
    sigma_jack_t_mm: float
    sigma_jack_r_deg: float
    move_t: np.ndarray  # (n,) |dt_i| / reported sigma
    move_r: np.ndarray  # (n,) |omega_i| / reported sigma
    names: list[str]
    cov: np.ndarray  # (6, 6) C_jack of (omega, dt), rad and m
    sigma_exp_t_mm: float = float("nan")  # the sigma the model expects the jackknife to show
    sigma_exp_r_deg: float = float("nan")

    @property
    def expected_t(self) -> float:
        return self.sigma_jack_t_mm / self.sigma_exp_t_mm

    @property
    def expected_r(self) -> float:
        return self.sigma_jack_r_deg / self.sigma_exp_r_deg

    @property
    def ratio_t(self) -> float:
        return self.sigma_jack_t_mm / self.sigma_rep_t_mm

    @property
    def ratio_r(self) -> float:
        return self.sigma_jack_r_deg / self.sigma_rep_r_deg

    def largest(self) -> tuple[float, str, str]:
        """(largest move in sigmas, "translation" or "rotation", the view left out)."""
        kt, kr = int(np.argmax(self.move_t)), int(np.argmax(self.move_r))
        if self.move_t[kt] >= self.move_r[kr]:
            return float(self.move_t[kt]), "translation", self.names[kt]
        return float(self.move_r[kr]), "rotation", self.names[kr]


def jackknife(X_full: np.ndarray, unc, X_folds: list[np.ndarray], names: list[str]) -> Jackknife:
    """Jackknife covariance of the folds' X (each without one view) about the full X, and the one-view moves."""
    e = np.stack([deviation(X, X_full) for X in X_folds])
    n = e.shape[0]
    d = e - e.mean(axis=0)
    cov = (n - 1) / n * d.T @ d
    c_rot, c_t = reported_blocks(unc)
    s_r, s_t = np.sqrt(np.trace(c_rot)), np.sqrt(np.trace(c_t))
    e_rot, e_t = reported_blocks(unc, expected=True)
    return Jackknife(
        sigma_exp_t_mm=1e3 * float(np.sqrt(np.trace(e_t))), sigma_exp_r_deg=float(np.rad2deg(np.sqrt(np.trace(e_rot)))),
        sigma_rep_t_mm=1e3 * s_t, sigma_rep_r_deg=float(np.rad2deg(s_r)),
        sigma_jack_t_mm=1e3 * float(np.sqrt(np.trace(cov[3:, 3:]))),
        sigma_jack_r_deg=float(np.rad2deg(np.sqrt(np.trace(cov[:3, :3])))),
        move_t=np.linalg.norm(e[:, 3:], axis=1) / s_t, move_r=np.linalg.norm(e[:, :3], axis=1) / s_r,
        names=list(names), cov=cov)


def truth_errors(X: np.ndarray, X_true: np.ndarray, unc) -> dict[str, float]:
    """Error of X against the truth: rotation (deg), origin (mm), each over its reported sigma, and coverage."""
    e = deviation(X, X_true)
    c_rot, c_t = reported_blocks(unc)
    return {
        "err_r_deg": float(np.rad2deg(np.linalg.norm(e[:3]))),
        "err_t_mm": float(1e3 * np.linalg.norm(e[3:])),
        "sig_r_deg": float(np.rad2deg(np.sqrt(np.trace(c_rot)))),
        "sig_t_mm": float(1e3 * np.sqrt(np.trace(c_t))),
        "z_r": float(np.linalg.norm(e[:3]) / np.sqrt(np.trace(c_rot))),
        "z_t": float(np.linalg.norm(e[3:]) / np.sqrt(np.trace(c_t))),
        "d2": float(unc.mahalanobis2(X_true)),
        "d2_95": float(unc.region_threshold(LEVEL, "X")),
        "inside": bool(unc.contains(X_true, LEVEL)),
    }


def clopper_pearson(k: int, n: int, level: float = 0.95) -> tuple[float, float]:
    """Exact binomial interval of a proportion k / n."""
    from scipy import stats

    a = 1 - level
    lo = 0.0 if k == 0 else float(stats.beta.ppf(a / 2, k, n - k + 1))
    hi = 1.0 if k == n else float(stats.beta.ppf(1 - a / 2, k + 1, n - k))
    return lo, hi


def verdict_str(ok: bool) -> str:
    return "PASS" if ok else "FAIL"


# ----------------------------------------------------------------------------------------------------------------
# the jackknife over views through the pipeline
# ----------------------------------------------------------------------------------------------------------------
def _csv(path: Path, header: str, rows: np.ndarray) -> None:
    path.write_text(header + "\n" + "\n".join(",".join(repr(float(v)) for v in r) for r in rows) + "\n")


def drop_view_config(config_path: Path, k: int) -> Path:
    """Write a config of the same dataset without its k-th image (natural order) and the k-th row of its robot
    poses, joint angles and timestamps, next to ``config_path`` (so relative paths keep their meaning); the fold's
    tables are checked against the full config's."""
    from handeyecal.io.config import load_config, load_joint_table, load_pose_tables, load_timestamps

    cfg = load_config(config_path)
    if cfg.target_poses is not None or not cfg.image_paths:
        raise ValueError(f"{config_path}: the jackknife over views needs an images config")
    raw = copy.deepcopy(yaml.safe_load(config_path.read_text()))
    n = len(cfg.image_paths)
    keep = [j for j in range(n) if j != k]
    stem = config_path.parent / f"{config_path.stem}.without_{k:03d}"
    raw["images"] = [str(cfg.image_paths[j]) for j in keep]
    robot, _ = load_pose_tables(cfg)
    if cfg.robot_poses.one_per_file:
        raw["robot_poses"] = {**raw["robot_poses"], "files": [str(cfg.robot_poses.paths[j]) for j in keep]}
    else:  # one file of rows: the poses as read (T_base_ee, metres), without row k
        path = Path(f"{stem}.robot_poses.csv")
        rows = robot.T[keep].reshape(len(keep), 16)
        path.write_text("# T_base_ee row-major, metres\n"
                        + "\n".join(",".join(repr(float(v)) for v in r) for r in rows) + "\n")
        raw["robot_poses"] = {"file": str(path), "format": "matrix", "length_unit": "m"}
    joints = load_joint_table(cfg, n)
    if joints is not None:
        block = dict(raw["joints"])
        if cfg.joints.one_per_file:
            block["files"] = [str(cfg.joints.paths[j]) for j in keep]
        else:
            path = Path(f"{stem}.joints.csv")
            _csv(path, ",".join(f"q{j + 1}" for j in range(joints.q.shape[1])), joints.q[keep])
            block.pop("json_key", None)
            block.update(file=str(path), angle_unit="rad")
        raw["joints"] = block
    times = load_timestamps(cfg, n)
    if times is not None:
        path = Path(f"{stem}.timestamps.csv")
        _csv(path, "robot_s,camera_s", np.c_[times[0][keep], times[1][keep]])
        raw["timestamps"] = {"file": str(path)}
    cam = raw.get("camera")
    if isinstance(cam, dict) and isinstance(cam.get("intrinsics"), str):
        cam["intrinsics"] = str((config_path.resolve().parent / cam["intrinsics"]).resolve())
    out = Path(f"{stem}.yaml")
    out.write_text(yaml.safe_dump(raw, sort_keys=False))
    fold = load_config(out)
    fold_robot, _ = load_pose_tables(fold)
    if fold.image_paths != tuple(cfg.image_paths[j] for j in keep) or not np.allclose(
            fold_robot.T, robot.T[keep], rtol=0, atol=1e-12):
        raise AssertionError(f"{out}: the fold's images or robot poses are not the full config's without view {k}")
    if joints is not None and not np.allclose(load_joint_table(fold, n - 1).q, joints.q[keep], rtol=0, atol=1e-12):
        raise AssertionError(f"{out}: the fold's joint angles are not the full config's without view {k}")
    return out


def image_names(paths) -> list[str]:
    """Image paths relative to their common folder (``pose_03/image.png``, ``10_Color.png``)."""
    paths = [Path(p).resolve() for p in paths]
    common = Path(os.path.commonpath([str(p.parent) for p in paths]))
    return [str(p.relative_to(common)) for p in paths]


@dataclass
class Fold:
    """One fold of the jackknife: the view left out and what the pipeline made of the others."""

    index: int
    name: str
    X: np.ndarray | None = None
    verdict: str = ""
    n_used: int = 0
    excluded: tuple[str, ...] = ()
    error: str = ""


@dataclass
class PipelineJackknife:
    """The full run and its folds."""

    names: list[str]
    n_images: int
    run: object
    verdict: str
    excluded: tuple[str, ...]
    folds: list[Fold] = field(default_factory=list)
    jack: Jackknife | None = None
    seconds: float = 0.0


def _run(config_path: Path, cache_dir: Path):
    from handeyecal.io.config import load_config
    from handeyecal.pipeline import run_calibration

    return run_calibration(load_config(config_path), cache_dir=cache_dir, progress=False, workers=1)


def _excluded(run, names: list[str], index_map: list[int]) -> tuple[str, ...]:
    """Names (of the full dataset) of the views the refinement excluded."""
    return tuple(names[index_map[v.index]] for v in run.views if v.T_cam_target is not None and not v.used)


def pipeline_jackknife(config_path: Path, cache_dir: Path, folds: bool = True) -> PipelineJackknife:
    """The pipeline on the config, then (``folds``) once per view without it."""
    from handeyecal.errors import HandEyeError

    t0 = time.perf_counter()
    run = _run(config_path, cache_dir)
    names = image_names(run.config.image_paths)
    n = len(names)
    out = PipelineJackknife(names, n, run, (run.diagnosis or {}).get("verdict", {}).get("level", "-"),
                            _excluded(run, names, list(range(n))))
    if folds:
        posed = [v.index for v in run.views if v.T_cam_target is not None]
        for k in posed:
            f = Fold(k, names[k])
            keep = [j for j in range(n) if j != k]
            try:
                rk = _run(drop_view_config(config_path, k), cache_dir)
            except HandEyeError as exc:
                f.error = str(exc).splitlines()[0]
            else:
                f.X = rk.result.X
                f.verdict = (rk.diagnosis or {}).get("verdict", {}).get("level", "-")
                f.n_used = rk.n_used
                f.excluded = _excluded(rk, names, keep)
            out.folds.append(f)
        good = [f for f in out.folds if f.X is not None]
        if run.result.uncertainty is not None and len(good) >= 2:
            out.jack = jackknife(run.result.X, run.result.uncertainty, [f.X for f in good], [f.name for f in good])
    out.seconds = time.perf_counter() - t0
    return out


# ----------------------------------------------------------------------------------------------------------------
# real datasets
# ----------------------------------------------------------------------------------------------------------------
def real_datasets(names: list[str], folds_table: bool, joint_offsets: bool = True) -> None:
    print("## Real datasets: jackknife over views through the pipeline (handeyecal calibrate)\n")
    print(f"Datasets under {realdata.DATASETS_DIR.resolve()}. Ratio = jackknife / reported one-sigma "
          "(sqrt(trace) of the 3x3 blocks; translation = X's origin); move = largest |X_i - X_full| over the "
          "reported sigma.\n")
    rows, goals, details = [], [], []
    for name in names:
        folder = realdata.DATASETS[name][0]
        if not (realdata.DATASETS_DIR / folder).is_dir():
            print(f"- {name}: dataset not found under {realdata.DATASETS_DIR.resolve()}, skipped")
            continue
        with tempfile.TemporaryDirectory() as tmp:
            top = None if joint_offsets or "joints" not in realdata.DATASETS[name][1] else {
                "refine": {"joint_offsets": False}}
            cfg = realdata.dataset_config(name, Path(tmp), top=top)
            res = pipeline_jackknife(cfg, Path(tmp) / "cache")
        print(f"- {name}: the full run and {len(res.folds)} folds in {res.seconds:.0f} s", flush=True)
        rows.append((name, res))
        details.append((name, res))
    print()
    print("| dataset | views (used) | jackknife / reported sigma, translation | rotation | jackknife / expected, "
          "translation, rotation | largest one-view move | verdict | folds with another verdict "
          "| folds with other exclusions | time |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for name, res in rows:
        posed = len(res.folds)
        used = res.run.n_used
        flips = [f for f in res.folds if f.X is not None and f.verdict != res.verdict]
        moved = [f for f in res.folds if f.X is not None and set(f.excluded) != set(res.excluded) - {f.name}]
        failed = [f for f in res.folds if f.X is None]
        j = res.jack
        if j is None:
            cells = ["-", "-", "-",
                     "no reported uncertainty" if res.run.result.uncertainty is None else "too few folds"]
        else:
            mv, what, view = j.largest()
            cells = [f"{j.ratio_t:.2f} ({j.sigma_jack_t_mm:.2f} vs {j.sigma_rep_t_mm:.2f} mm)",
                     f"{j.ratio_r:.2f} ({j.sigma_jack_r_deg:.3f} vs {j.sigma_rep_r_deg:.3f} deg)",
                     f"{j.expected_t:.2f}, {j.expected_r:.2f}",
                     f"{mv:.2f} sigma ({what}, without {view})"]
            ok_ratio = all(RATIO_BAND[0] <= r <= RATIO_BAND[1] for r in (j.ratio_t, j.ratio_r))
            goals.append(f"- {name}: jackknife / reported sigma in [{RATIO_BAND[0]}, {RATIO_BAND[1]}]: translation "
                         f"{j.ratio_t:.2f}, rotation {j.ratio_r:.2f}: {verdict_str(ok_ratio)}; largest one-view move "
                         f"<= {MAX_MOVE_SIGMA} sigma: translation {j.move_t.max():.2f} (without "
                         f"{j.names[int(np.argmax(j.move_t))]}), rotation {j.move_r.max():.2f} (without "
                         f"{j.names[int(np.argmax(j.move_r))]}): "
                         f"{verdict_str(max(j.move_t.max(), j.move_r.max()) <= MAX_MOVE_SIGMA)}")
            ok_exp = all(RATIO_BAND[0] <= r <= RATIO_BAND[1] for r in (j.expected_t, j.expected_r))
            goals.append(f"- {name}: jackknife / the spread the model expects of it in [{RATIO_BAND[0]}, "
                         f"{RATIO_BAND[1]}]: translation {j.expected_t:.2f}, rotation {j.expected_r:.2f}: "
                         f"{verdict_str(ok_exp)}")
        extra = f"; {len(failed)} folds failed" if failed else ""
        print(f"| {name} | {posed} ({used}) | " + " | ".join(cells)
              + f" | {res.verdict} | {len(flips)} of {posed} | {len(moved)} of {posed}{extra} | {res.seconds:.0f} s |")
    print("\n### Goals\n")
    print("\n".join(goals) if goals else "- no dataset measured")
    for name, res in details:
        print(f"\n### {name}: full run {res.verdict}, {res.run.n_used} of {res.n_images} images used"
              + (f", excluded: {', '.join(res.excluded)}" if res.excluded else ""))
        for f in res.folds:
            if f.X is None:
                print(f"- without {f.name}: the run failed: {f.error}")
            else:
                what = []
                if f.verdict != res.verdict:
                    what.append(f"verdict {res.verdict} -> {f.verdict}")
                if set(f.excluded) != set(res.excluded) - {f.name}:
                    what.append(f"excluded {', '.join(f.excluded) or 'none'}")
                if what:
                    print(f"- without {f.name}: {'; '.join(what)}")
        if folds_table and res.jack is not None:
            print("\n| view left out | used | move, translation [sigma] | rotation [sigma] | verdict |")
            print("|---|---|---|---|---|")
            moves = dict(zip(res.jack.names, zip(res.jack.move_t, res.jack.move_r, strict=True), strict=True))
            for f in res.folds:
                if f.X is not None:
                    mt, mr = moves[f.name]
                    print(f"| {f.name} | {f.n_used} | {mt:.2f} | {mr:.2f} | {f.verdict} |")
    print()


# ----------------------------------------------------------------------------------------------------------------
# simulated datasets with unmodelled systematic robot error
# ----------------------------------------------------------------------------------------------------------------
def systematic_errors(seed: int, dh_mm: float, theta_deg: float):
    """The true arm's DH errors of one seed: a of joints 1-5, d and the joint zeros of joints 2-5 off by
    N(0, dh_mm) and N(0, theta_deg); the parameters whose error is a constant transform of the flange (all of
    joint 6's) or of the base (d and theta of joint 1) are left exact (module docstring)."""
    from handeyecal.kinematics import get_robot
    from handeyecal.simulate import KinematicErrors

    J = get_robot("ur5e").n_joints
    rng = np.random.default_rng(70_000 + seed)
    a, d, th = (rng.normal(scale=s, size=J) for s in (dh_mm, dh_mm, theta_deg))
    a[-1] = d[0] = d[-1] = th[0] = th[-1] = 0.0
    return KinematicErrors(delta_a_mm=tuple(a), delta_d_mm=tuple(d), delta_theta_deg=tuple(th))


def _render(setup: str, seed: int, args):
    from handeyecal.simulate.dataset import noise_preset, render_dataset

    return render_dataset(setup=setup, n_views=args.views, seed=seed, robot="ur5e",
                          kinematics=systematic_errors(seed, args.dh_mm, args.theta_deg), noise=noise_preset("low"))


def sim_images(setup: str, seed: int, jack: bool, args) -> dict:
    """One seed through the pipeline on the written dataset (no joints block), with the jackknife if ``jack``."""
    from handeyecal.simulate.dataset import write_dataset

    data = _render(setup, seed, args)
    with tempfile.TemporaryDirectory() as tmp:
        ds = write_dataset(Path(tmp) / "dataset", data)
        config = ds.path / "config.yaml"
        if "joints" in (yaml.safe_load(config.read_text()) or {}):
            raise AssertionError(f"{config}: the simulator wrote a joints block; the robot error must be unmodelled")
        res = pipeline_jackknife(config, Path(tmp) / "cache", folds=jack)
    r = res.run.result
    out = truth_errors(r.X, data.scene.X, r.uncertainty)
    out["verdict"] = res.verdict
    out["sigma_px"] = float(r.refinement.get("noise", {}).get("sigma_px") or np.nan)
    out["n_used"] = res.run.n_used
    if res.jack is not None:
        out["jack"] = res.jack
        out["jz"] = jack_z(r.X, data.scene.X, res.jack)
    return out


def sim_corners(setup: str, seed: int, jack: bool, args) -> dict:
    """One seed at the corner level: exact projections + noise, ``refine_reprojection`` on them (no pipeline)."""
    from accuracy import pnp_poses
    from handeyecal.errors import HandEyeError
    from handeyecal.refine import CornerObservations, refine_reprojection

    data = _render(setup, seed, args)
    rng = np.random.default_rng(90_000 + seed)
    obj = data.target.object_points()
    keep = np.flatnonzero([len(ids) == len(obj) for ids in data.point_ids])  # PnP below needs the whole board
    uv = np.stack([data.point_uv[i] for i in keep]) + rng.normal(scale=args.sigma_px, size=(keep.size, len(obj), 2))
    E = data.T_base_ee_reported[keep]
    C = pnp_poses(uv, obj, data.camera)

    def fit(m: np.ndarray):
        obs = CornerObservations.from_views([np.arange(len(obj))] * int(m.sum()), list(uv[m]), obj)
        return refine_reprojection(obs, E[m], data.camera, setup, T_cam_target=C[m])

    full = fit(np.ones(keep.size, bool))
    unc = full.uncertainty
    if not args.no_systematic:  # as the pipeline does without joints (refine.systematic)
        from handeyecal.refine.systematic import systematic_robot_error

        used = np.asarray(full.views.used, bool)
        unc = unc.with_systematic(systematic_robot_error(setup, full.X, full.Y, E[used], C[used]))
    out = truth_errors(full.X, data.scene.X, unc)
    out["verdict"] = "-"
    out["sigma_px"] = float(full.uncertainty.sigma_px)
    out["n_used"] = int(np.sum(full.views.used))
    if jack:
        Xs, names = [], []
        for k in range(keep.size):
            m = np.ones(keep.size, bool)
            m[k] = False
            try:
                Xs.append(fit(m).X)
                names.append(f"view {int(keep[k])}")
            except HandEyeError:
                continue
        out["jack"] = jackknife(full.X, unc, Xs, names)
        out["jz"] = jack_z(full.X, data.scene.X, out["jack"])
    return out


def jack_z(X: np.ndarray, X_true: np.ndarray, j: Jackknife) -> tuple[float, float]:
    """Error of X against the truth over the jackknife sigma: (rotation, translation)."""
    e = deviation(X, X_true)
    return (float(np.rad2deg(np.linalg.norm(e[:3])) / j.sigma_jack_r_deg),
            float(1e3 * np.linalg.norm(e[3:]) / j.sigma_jack_t_mm))


def simulated(setups: list[str], levels: list[str], args) -> None:
    print("## Simulated: UR5e with unmodelled systematic DH errors, no joint angles given\n")
    print(f"{args.views} views per seed; true arm: a (joints 1-5), d (2-5) off by N(0, {args.dh_mm} mm), zeros "
          f"of joints 2-5 by N(0, {args.theta_deg} deg); reported poses + 0.01 deg / 0.05 mm i.i.d. noise; "
          f"corners level: {args.sigma_px} px. Errors of X against the truth; sigma = sqrt(trace) of the reported "
          "3x3 block; coverage = truth inside the reported 95 % region (Uncertainty.contains), Clopper-Pearson 95 % "
          f"interval; jackknife on the first {args.jack_seeds} seeds.\n")
    table, goals = [], []
    for setup in setups:
        for level in levels:
            t0 = time.perf_counter()
            rows = []
            for s in range(args.seeds):
                fn = sim_images if level == "images" else sim_corners
                rows.append(fn(setup, s, s < args.jack_seeds, args))
                r = rows[-1]
                print(f"  {setup} {level} seed {s}: {r['err_r_deg']:.4f} deg {r['err_t_mm']:.3f} mm, "
                      f"{r['z_t']:.1f} sigma, inside {r['inside']}", file=sys.stderr, flush=True)
            secs = time.perf_counter() - t0
            inside = [r["inside"] for r in rows]
            k, n = int(np.sum(inside)), len(inside)
            lo, hi = clopper_pearson(k, n)
            med = {key: float(np.median([r[key] for r in rows])) for key in ("err_r_deg", "err_t_mm", "sig_r_deg",
                                                                             "sig_t_mm", "sigma_px")}
            rms_z = [float(np.sqrt(np.mean([r[key] ** 2 for r in rows]))) for key in ("z_r", "z_t")]
            js = [r["jack"] for r in rows if "jack" in r]
            jr_t = float(np.median([j.ratio_t for j in js])) if js else float("nan")
            jr_r = float(np.median([j.ratio_r for j in js])) if js else float("nan")
            jz = [r["jz"] for r in rows if "jz" in r]
            jz_r = float(np.sqrt(np.mean([z[0] ** 2 for z in jz]))) if jz else float("nan")
            jz_t = float(np.sqrt(np.mean([z[1] ** 2 for z in jz]))) if jz else float("nan")
            verdicts = {v: sum(r["verdict"] == v for r in rows) for v in ("good", "usable", "do_not_use")}
            vtxt = "-" if level == "corners" else "/".join(str(verdicts[v]) for v in verdicts)
            table.append(f"| {setup} | {level} | {n} | {med['err_r_deg']:.4f} / {med['err_t_mm']:.3f} | "
                         f"{med['sig_r_deg']:.4f} / {med['sig_t_mm']:.3f} | {rms_z[0]:.2f} / {rms_z[1]:.2f} | "
                         f"{100 * k / n:.0f} % ({k}/{n}; {100 * lo:.0f}-{100 * hi:.0f} %) | "
                         f"{jr_t:.2f} / {jr_r:.2f} ({len(js)}) | {jz_r:.2f} / {jz_t:.2f} | {med['sigma_px']:.3f} | "
                         f"{vtxt} | {secs:.0f} s |")
            ok = hi >= COVERAGE_BAND[0] and lo <= COVERAGE_BAND[1]
            goals.append(f"- {setup}, {level}: coverage of the reported 95 % region in {COVERAGE_BAND[0]:.0%}-"
                         f"{COVERAGE_BAND[1]:.0%}: {k}/{n} = {k / n:.0%} (95 % interval {lo:.0%}-{hi:.0%}): "
                         f"{verdict_str(ok)}")
            if js:
                ok = all(RATIO_BAND[0] <= r <= RATIO_BAND[1] for r in (jr_t, jr_r))
                goals.append(f"- {setup}, {level}: median jackknife / reported sigma in [{RATIO_BAND[0]}, "
                             f"{RATIO_BAND[1]}] over {len(js)} seeds: translation {jr_t:.2f}, rotation {jr_r:.2f}: "
                             f"{verdict_str(ok)}")
            print(f"- {setup}, {level}: {n} seeds in {secs:.0f} s; Mahalanobis^2 of the truth: median "
                  f"{np.median([r['d2'] for r in rows]):.1f} against the 95 % bound "
                  f"{np.median([r['d2_95'] for r in rows]):.1f}", flush=True)
    print("\n| setup | level | seeds | median error rot [deg] / origin [mm] | median reported sigma rot / origin "
          "| RMS error / reported sigma, rot / origin | coverage 95 % | median jackknife / reported sigma, "
          "origin / rot (seeds) | RMS error / jackknife sigma, rot / origin | median sigma_px est. "
          "| verdicts good/usable/do not use | time |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    print("\n".join(table))
    print("\n### Goals\n")
    print("\n".join(goals))
    print()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    names = sorted(realdata.DATASETS)
    ap.add_argument("--datasets", nargs="+", choices=names, default=names, metavar="NAME",
                    help=f"real datasets to run (default: all of {', '.join(names)})")
    ap.add_argument("--datasets-dir", type=Path, default=realdata.DATASETS_DIR,
                    help="folder of the shared datasets (default: ../shared/datasets relative to the repository)")
    ap.add_argument("--seeds", type=int, default=None, help="simulated seeds per setup and level (default 20)")
    ap.add_argument("--jack-seeds", type=int, default=None,
                    help="of them, how many get the jackknife (default 4; each costs one run per view)")
    ap.add_argument("--setup", choices=["eye_in_hand", "eye_to_hand", "both"], default="both")
    ap.add_argument("--level", choices=["images", "corners", "both"], default="images",
                    help="simulated level: rendered images through the pipeline, or exact corners + noise")
    ap.add_argument("--views", type=int, default=15)
    ap.add_argument("--dh-mm", type=float, default=0.3, help="one-sigma error of the DH a and d, mm")
    ap.add_argument("--theta-deg", type=float, default=0.03, help="one-sigma joint zero-offset error, deg")
    ap.add_argument("--sigma-px", type=float, default=0.02, help="corner noise of the corners level, px")
    ap.add_argument("--no-joint-offsets", action="store_true",
                    help="refine.joint_offsets: false for the datasets with a joints block (the Franka set)")
    ap.add_argument("--folds-table", action="store_true", help="print every fold of every real dataset")
    ap.add_argument("--quick", action="store_true", help="4 seeds, 1 jackknifed (a smoke run)")
    ap.add_argument("--no-systematic", action="store_true",
                    help="corners level: without the correlated robot error model (refine.systematic: false); the "
                         "images level reads the config, so set it there")
    ap.add_argument("--no-real", action="store_true")
    ap.add_argument("--no-sim", action="store_true")
    args = ap.parse_args()
    args.seeds = args.seeds if args.seeds is not None else (4 if args.quick else 20)
    args.jack_seeds = args.jack_seeds if args.jack_seeds is not None else (1 if args.quick else 4)
    realdata.DATASETS_DIR = args.datasets_dir  # dataset_config reads it
    import cv2

    cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_SILENT)
    t0 = time.perf_counter()
    if not args.no_real:
        real_datasets(args.datasets, args.folds_table, not args.no_joint_offsets)
    if not args.no_sim:
        setups = ["eye_in_hand", "eye_to_hand"] if args.setup == "both" else [args.setup]
        levels = ["images", "corners"] if args.level == "both" else [args.level]
        simulated(setups, levels, args)
    print(f"total {time.perf_counter() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
