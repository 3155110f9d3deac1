"""Benchmark: every handeyecal closed-form solver against OpenCV's same method, in the same run.

Usage::

    python benchmarks/solvers.py            # 50 seeds, speed up to N = 10000 (OpenCV AX=XB up to 2000)
    python benchmarks/solvers.py --quick    # 10 seeds, smaller speed sweep (under about a minute on 2 cores)
    python benchmarks/solvers.py --poses    # only calibrate_poses (default, ML) against OpenCV PARK, and memory
    python benchmarks/solvers.py --poses --sizes 1000                  # the same at 1000 poses only
    python benchmarks/solvers.py --poses --no-block   # without the previous default's (block path) timing

On a machine shared with other jobs set ``OPENBLAS_NUM_THREADS=1``: the refinement's products are 12 columns
wide and gain nothing from BLAS threads, which spin against the other processes (measured on 2 busy cores:
calibrate_poses at 1000 poses 2.1 s with the default threads, 0.8 s with one).

What is compared (all on the pose-level simulator, ``handeyecal.simulate``, whose ground truth is exact):

- accuracy: median rotation error (deg) and translation error (mm) of the hand-eye transform X over many seeds, at
  several noise levels, in both setups, 20 views; each handeyecal AX=XB method against ``cv2.calibrateHandEye``
  with the same method, each AX=YB method against ``cv2.calibrateRobotWorldHandEye`` (Shah, Li). The ratio
  ours / OpenCV is printed per row (below 1: handeyecal is more accurate).
- unit invariance: how far X moves when the same noisy data is given in millimetres instead of metres.
- speed: median wall time against the number of poses; ratio OpenCV / ours (above 1: handeyecal is faster).
  handeyecal's AX=XB time includes pairing the views (``make_pairs``) and building the motions.

How OpenCV is fed (its documentation's conventions, checked below by exact recovery on noise-free data):

``calibrateHandEye(R_gripper2base, t_gripper2base, R_target2cam, t_target2cam) -> (R_cam2gripper, t_cam2gripper)``

- eye-in-hand: gripper2base = ``T_base_ee``, target2cam = ``T_cam_target``; returns cam2gripper = ``T_ee_cam``.
- eye-to-hand (OpenCV docs): pass base2gripper = ``T_ee_base = inv(T_base_ee)`` as the "gripper2base" arguments;
  it returns cam2base = ``T_base_cam``.

``calibrateRobotWorldHandEye(R_world2cam, t_world2cam, R_base2gripper, t_base2gripper)
-> (R_base2world, t_base2world, R_gripper2cam, t_gripper2cam)`` solves ``cTw_i wTb = cTg gTb_i`` ("aTb" maps b to
a, i.e. is our ``T_a_b``). Inverting both sides gives ``inv(gTb_i) inv(cTg) = inv(wTb) inv(cTw_i)``, which is our
``A_i X = Y B_i`` with ``gTb_i = inv(A_i)``, ``cTw_i = inv(B_i)``, ``cTg = inv(X)``, ``wTb = inv(Y)``:

- eye-in-hand (world = target): world2cam = ``T_cam_target``; base2gripper = ``T_ee_base = inv(T_base_ee)``;
  gripper2cam = ``T_cam_ee``, so ``T_ee_cam`` = its inverse; base2world = ``T_target_base``, so ``T_base_target``
  = its inverse.
- eye-to-hand (OpenCV's "base" is our flange, its "gripper" our base, world = target): world2cam = ``T_cam_target``;
  base2gripper = ``inv(A_i)`` = ``T_base_ee``; gripper2cam = ``T_cam_base``, so ``T_base_cam`` = its inverse;
  base2world = ``T_target_ee``, so ``T_ee_target`` = its inverse.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
import tracemalloc
from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np

from handeyecal import calibrate_poses
from handeyecal.se3 import invert, make_transform, relative_motions, rotation_distance, translation_distance
from handeyecal.simulate import NoiseModel, simulate_poses
from handeyecal.solvers.axxb import solve_axxb
from handeyecal.solvers.axyb import AXYB_METHODS, solve_axyb
from handeyecal.solvers.pairing import make_pairs

Array = np.ndarray
SETUPS = ("eye_in_hand", "eye_to_hand")

AXXB_PAIRS = {  # handeyecal method -> OpenCV flag
    "tsai": cv2.CALIB_HAND_EYE_TSAI,
    "park": cv2.CALIB_HAND_EYE_PARK,
    "horaud": cv2.CALIB_HAND_EYE_HORAUD,
    "andreff": cv2.CALIB_HAND_EYE_ANDREFF,
    "daniilidis": cv2.CALIB_HAND_EYE_DANIILIDIS,
}
AXYB_PAIRS = {  # handeyecal method -> OpenCV flag (None: OpenCV has no such method)
    "shah": cv2.CALIB_ROBOT_WORLD_HAND_EYE_SHAH,
    "li": cv2.CALIB_ROBOT_WORLD_HAND_EYE_LI,
    "linear": None,
    "dornaika": None,
}
assert set(AXYB_PAIRS) == set(AXYB_METHODS)

NOISE_LEVELS = {
    "none": NoiseModel(),
    "robot 0.02deg/0.1mm": NoiseModel(robot_rot_deg=0.02, robot_trans_mm=0.1),
    "robot 0.1deg/0.5mm": NoiseModel(robot_rot_deg=0.1, robot_trans_mm=0.5),
    "camera 0.05deg/0.3mm": NoiseModel(cam_rot_deg=0.05, cam_trans_mm=0.3, cam_depth_factor=4.0),
    "combined": NoiseModel(
        robot_rot_deg=0.02, robot_trans_mm=0.1, cam_rot_deg=0.05, cam_trans_mm=0.3, cam_depth_factor=4.0
    ),
}


# ----------------------------------------------------------------------------------------------------------------
# the two libraries, each fed in its own convention
# ----------------------------------------------------------------------------------------------------------------
def absolute_form(setup: str, T_base_ee: Array, T_cam_target: Array) -> tuple[Array, Array]:
    """``A_i X = Y B_i`` (docs/conventions.md)."""
    return (T_base_ee if setup == "eye_in_hand" else invert(T_base_ee)), invert(T_cam_target)


def ours_axxb(method: str, A: Array, B: Array) -> Array:
    """handeyecal AX=XB from absolute poses, the same input OpenCV gets: pair the views (``make_pairs``, default
    strategy), build the motions ``inv(A_i) A_j``, solve. Returns X."""
    pairs = make_pairs(A)
    return solve_axxb(relative_motions(A, pairs), relative_motions(B, pairs), method=method)


def ours_axyb(method: str, A: Array, B: Array) -> Array:
    return solve_axyb(A, B, method=method)[0]


def _split(T: Array) -> tuple[list[Array], list[Array]]:
    return list(T[:, :3, :3]), list(T[:, :3, 3:4])


def cv_inputs_hand_eye(setup: str, T_base_ee: Array, T_cam_target: Array):
    g2b = T_base_ee if setup == "eye_in_hand" else invert(T_base_ee)
    return (*_split(g2b), *_split(T_cam_target))


def cv_hand_eye(flag: int, inputs) -> Array:
    """OpenCV calibrateHandEye; returns X (``T_ee_cam`` or ``T_base_cam``)."""
    R, t = cv2.calibrateHandEye(*inputs, method=flag)
    return make_transform(R, t.ravel())


def cv_inputs_robot_world(setup: str, T_base_ee: Array, T_cam_target: Array):
    b2g = invert(T_base_ee) if setup == "eye_in_hand" else T_base_ee
    return (*_split(T_cam_target), *_split(b2g))


def cv_robot_world(flag: int, inputs) -> tuple[Array, Array]:
    """OpenCV calibrateRobotWorldHandEye; returns (X, Y) in our convention (see the module doc)."""
    R_b2w, t_b2w, R_g2c, t_g2c = cv2.calibrateRobotWorldHandEye(*inputs, method=flag)
    return invert(make_transform(R_g2c, t_g2c.ravel())), invert(make_transform(R_b2w, t_b2w.ravel()))


# ----------------------------------------------------------------------------------------------------------------
# accuracy
# ----------------------------------------------------------------------------------------------------------------
@dataclass
class Row:
    setup: str
    noise: str
    kind: str  # "AX=XB" or "AX=YB"
    method: str
    ours_deg: float
    ours_mm: float
    cv_deg: float | None
    cv_mm: float | None
    ours_errors: Array | None = None  # (n_seeds, 2): deg, mm, per seed
    cv_errors: Array | None = None


def _err(X: Array, X_true: Array) -> tuple[float, float]:
    return float(np.rad2deg(rotation_distance(X, X_true))), float(translation_distance(X, X_true) * 1e3)


def accuracy(n_seeds: int, n_views: int) -> list[Row]:
    rows: list[Row] = []
    for setup in SETUPS:
        for noise_name, noise in NOISE_LEVELS.items():
            errs: dict[tuple[str, str, str], list[tuple[float, float]]] = {}
            for seed in range(n_seeds):
                ds = simulate_poses(setup, n_views, noise, rng=1000 + seed)
                X_true = ds.scene.X
                A, B = absolute_form(setup, ds.T_base_ee, ds.T_cam_target)
                cin = cv_inputs_hand_eye(setup, ds.T_base_ee, ds.T_cam_target)
                for m, flag in AXXB_PAIRS.items():
                    errs.setdefault(("AX=XB", m, "ours"), []).append(_err(ours_axxb(m, A, B), X_true))
                    errs.setdefault(("AX=XB", m, "cv"), []).append(_err(cv_hand_eye(flag, cin), X_true))
                cin = cv_inputs_robot_world(setup, ds.T_base_ee, ds.T_cam_target)
                for m, flag in AXYB_PAIRS.items():
                    errs.setdefault(("AX=YB", m, "ours"), []).append(_err(ours_axyb(m, A, B), X_true))
                    if flag is not None:
                        errs.setdefault(("AX=YB", m, "cv"), []).append(_err(cv_robot_world(flag, cin)[0], X_true))
            for kind, m, who in errs:
                if who != "ours":
                    continue
                eo = np.array(errs[(kind, m, "ours")])
                o = np.median(eo, axis=0)
                ec = np.array(errs[(kind, m, "cv")]) if (kind, m, "cv") in errs else None
                c = np.median(ec, axis=0) if ec is not None else (None, None)
                rows.append(Row(setup, noise_name, kind, m, o[0], o[1], c[0], c[1], eo, ec))
    return rows


def _ratio(a: float, b: float | None, noise: str) -> str:
    if b is None:
        return "-"
    if noise == "none":  # both at rounding level: a ratio of rounding errors means nothing
        return "exact" if a < 1e-9 and b < 1e-9 else "NOT EXACT"
    return f"{a / b:.3f}"


def print_accuracy(rows: list[Row], n_seeds: int, n_views: int) -> None:
    print(f"\n## Accuracy of X: median over {n_seeds} seeds, {n_views} views (ratio = ours / OpenCV, < 1 is better)\n")
    hdr = f"{'setup':<12} {'noise':<21} {'kind':<6} {'method':<10} {'ours deg':>10} {'cv deg':>10} {'ratio':>7}"
    hdr += f" {'ours mm':>9} {'cv mm':>9} {'ratio':>7}"
    print(hdr)
    print("-" * len(hdr))
    for r in rows:
        cvd = "-" if r.cv_deg is None else f"{r.cv_deg:10.4g}"
        cvm = "-" if r.cv_mm is None else f"{r.cv_mm:9.4g}"
        print(
            f"{r.setup:<12} {r.noise:<21} {r.kind:<6} {r.method:<10} {r.ours_deg:10.4g} {cvd:>10} "
            f"{_ratio(r.ours_deg, r.cv_deg, r.noise):>7} {r.ours_mm:9.4g} {cvm:>9} "
            f"{_ratio(r.ours_mm, r.cv_mm, r.noise):>7}"
        )


# ----------------------------------------------------------------------------------------------------------------
# unit invariance
# ----------------------------------------------------------------------------------------------------------------
def unit_invariance(n_seeds: int) -> list[tuple[str, str, float, float]]:
    """Largest change of X (deg, and mm after converting back) between metres and millimetres input."""
    out = []
    noise = NOISE_LEVELS["combined"]
    for setup in SETUPS:
        worst: dict[str, list[float]] = {}
        for seed in range(n_seeds):
            ds = simulate_poses(setup, 20, noise, rng=2000 + seed)
            E_mm, C_mm = ds.T_base_ee.copy(), ds.T_cam_target.copy()
            E_mm[:, :3, 3] *= 1e3
            C_mm[:, :3, 3] *= 1e3
            for m, flag in AXXB_PAIRS.items():
                X_m = ours_axxb(m, *absolute_form(setup, ds.T_base_ee, ds.T_cam_target))
                X_mm = ours_axxb(m, *absolute_form(setup, E_mm, C_mm))
                X_mm[:3, 3] *= 1e-3
                w = worst.setdefault(f"handeyecal {m}", [0.0, 0.0])
                d = _err(X_mm, X_m)
                w[0], w[1] = max(w[0], d[0]), max(w[1], d[1])
                X_m = cv_hand_eye(flag, cv_inputs_hand_eye(setup, ds.T_base_ee, ds.T_cam_target))
                X_mm = cv_hand_eye(flag, cv_inputs_hand_eye(setup, E_mm, C_mm))
                X_mm[:3, 3] *= 1e-3
                w = worst.setdefault(f"OpenCV {m.upper()}", [0.0, 0.0])
                d = _err(X_mm, X_m)
                w[0], w[1] = max(w[0], d[0]), max(w[1], d[1])
            for m, flag in AXYB_PAIRS.items():
                X_m = ours_axyb(m, *absolute_form(setup, ds.T_base_ee, ds.T_cam_target))
                X_mm = ours_axyb(m, *absolute_form(setup, E_mm, C_mm))
                X_mm[:3, 3] *= 1e-3
                w = worst.setdefault(f"handeyecal {m}", [0.0, 0.0])
                d = _err(X_mm, X_m)
                w[0], w[1] = max(w[0], d[0]), max(w[1], d[1])
                if flag is None:
                    continue
                X_m = cv_robot_world(flag, cv_inputs_robot_world(setup, ds.T_base_ee, ds.T_cam_target))[0]
                X_mm = cv_robot_world(flag, cv_inputs_robot_world(setup, E_mm, C_mm))[0]
                X_mm[:3, 3] *= 1e-3
                w = worst.setdefault(f"OpenCV {m.upper()}", [0.0, 0.0])
                d = _err(X_mm, X_m)
                w[0], w[1] = max(w[0], d[0]), max(w[1], d[1])
        out += [(setup, k, v[0], v[1]) for k, v in worst.items()]
    return out


def print_unit_invariance(rows, n_seeds: int) -> None:
    print(f"\n## Unit invariance: largest change of X, data in mm vs m ('combined' noise, {n_seeds} seeds)\n")
    print(f"{'setup':<12} {'solver':<22} {'max change deg':>15} {'max change mm':>14}")
    for setup, name, d, t in rows:
        print(f"{setup:<12} {name:<22} {d:15.3g} {t:14.3g}")


# ----------------------------------------------------------------------------------------------------------------
# speed
# ----------------------------------------------------------------------------------------------------------------
def _median_time(fn: Callable[[], object], runs: int) -> float:
    """Median over ``runs`` runs of the wall time of one call, seconds.

    Calls faster than 20 ms are repeated within a run (as ``timeit`` does) so that one run lasts at least 20 ms,
    which keeps scheduler noise on a shared machine out of millisecond figures.
    """
    t0 = time.perf_counter()
    fn()
    first = time.perf_counter() - t0
    reps = max(1, int(0.02 / max(first, 1e-6)))
    times = [first] if reps == 1 else []
    while len(times) < runs:
        t0 = time.perf_counter()
        for _ in range(reps):
            fn()
        times.append((time.perf_counter() - t0) / reps)
    return statistics.median(times)


def speed(quick: bool) -> list[tuple[int, str, str, float, float | None, int]]:
    """(N, kind, method, ours s, OpenCV s or None, runs)."""
    sizes = (20, 200, 2000) if quick else (20, 200, 2000, 10000)
    # OpenCV's AX=XB uses every pair of views, O(N^2): about 10 s per call at N = 1000 here, 4x that at 2000.
    cv_axxb_sizes = {20: 5, 200: 1, 1000: 1} if quick else {20: 7, 200: 3, 1000: 1, 2000: 1}
    cv_axxb_methods_at = {1000: ("tsai",)} if quick else {}
    out = []
    for n in sorted(set(sizes) | set(cv_axxb_sizes)):
        ds = simulate_poses("eye_in_hand", n, NOISE_LEVELS["combined"], rng=3)
        A, B = absolute_form("eye_in_hand", ds.T_base_ee, ds.T_cam_target)
        runs = 7 if n <= 200 else 3
        cin = cv_inputs_hand_eye("eye_in_hand", ds.T_base_ee, ds.T_cam_target)
        for m, flag in AXXB_PAIRS.items():
            t_cv = None
            if n in cv_axxb_sizes and m in cv_axxb_methods_at.get(n, AXXB_PAIRS):
                t_cv = _median_time(lambda flag=flag, cin=cin: cv_hand_eye(flag, cin), cv_axxb_sizes[n])
            t_ours = _median_time(lambda m=m, A=A, B=B: ours_axxb(m, A, B), runs) if n in sizes or t_cv else None
            if t_ours is not None:
                out.append((n, "AX=XB", m, t_ours, t_cv, runs))
        if n not in sizes:
            continue
        cin = cv_inputs_robot_world("eye_in_hand", ds.T_base_ee, ds.T_cam_target)
        for m, flag in AXYB_PAIRS.items():
            t_ours = _median_time(lambda m=m, A=A, B=B: ours_axyb(m, A, B), runs)
            t_cv = None if flag is None else _median_time(lambda flag=flag, cin=cin: cv_robot_world(flag, cin), runs)
            out.append((n, "AX=YB", m, t_ours, t_cv, runs))
    return out


def print_speed(rows) -> None:
    print("\n## Speed: median wall time (ratio = OpenCV / ours, > 1 means handeyecal is faster)\n")
    print(f"{'N':>6} {'kind':<6} {'method':<10} {'ours ms':>10} {'OpenCV ms':>11} {'ratio':>9} {'runs':>5}")
    for n, kind, m, t_o, t_c, runs in rows:
        tc = "not timed" if t_c is None else f"{t_c * 1e3:11.2f}"
        ratio = "-" if t_c is None else f"{t_c / t_o:9.1f}"
        print(f"{n:6d} {kind:<6} {m:<10} {t_o * 1e3:10.2f} {tc:>11} {ratio:>9} {runs:5d}")


# ----------------------------------------------------------------------------------------------------------------
# noise-free check of the mappings
# ----------------------------------------------------------------------------------------------------------------
def mapping_check() -> list[str]:
    """Exact recovery of X and Y on noise-free data by OpenCV as fed here, and by handeyecal."""
    lines = []
    for setup in SETUPS:
        sc = simulate_poses(setup, 20, rng=5).scene
        worst = 0.0
        cin = cv_inputs_robot_world(setup, sc.T_base_ee, sc.T_cam_target)
        for flag in (cv2.CALIB_ROBOT_WORLD_HAND_EYE_SHAH, cv2.CALIB_ROBOT_WORLD_HAND_EYE_LI):
            X, Y = cv_robot_world(flag, cin)
            worst = max(worst, *(abs(X - sc.X).max(), abs(Y - sc.Y).max()))
        cin = cv_inputs_hand_eye(setup, sc.T_base_ee, sc.T_cam_target)
        for flag in AXXB_PAIRS.values():
            worst = max(worst, abs(cv_hand_eye(flag, cin) - sc.X).max())
        lines.append(f"{setup}: OpenCV (all 7 methods, fed as documented) max |X - X_true|, |Y - Y_true| = {worst:.2g}")
    return lines


# ----------------------------------------------------------------------------------------------------------------
# summary
# ----------------------------------------------------------------------------------------------------------------
def _ratio_ci(ours: Array, cv: Array, rng: np.random.Generator, n_boot: int = 2000) -> tuple[float, float, float]:
    """Ratio of medians ours / OpenCV over the seeds and its 95 % paired-bootstrap interval (seeds resampled)."""
    r = float(np.median(ours) / np.median(cv))
    idx = rng.integers(0, len(ours), size=(n_boot, len(ours)))
    boot = np.median(ours[idx], axis=1) / np.median(cv[idx], axis=1)
    lo, hi = np.percentile(boot, [2.5, 97.5])
    return r, float(lo), float(hi)


def _status(r: float, lo: float) -> str:
    """PASS: ratio <= 1 (1e-9 for rounding of identical arithmetic); EQUAL: above 1 but the 95 % interval
    contains 1 (not distinguishable from equal with these seeds); FAIL: significantly worse."""
    return "PASS" if r <= 1.0 + 1e-9 else ("EQUAL" if lo <= 1.0 else "FAIL")


def accuracy_goal(acc: list[Row]) -> dict[str, list[tuple[str, str, str, float, float, float, str]]]:
    """Per AX=XB method: (setup, noise, quantity, ratio, lo, hi, status) for every noisy cell, both quantities."""
    rng = np.random.default_rng(0)
    out: dict[str, list] = {}
    for r in acc:
        if r.kind != "AX=XB" or r.noise == "none" or r.cv_errors is None:
            continue
        for q, name in ((0, "rot"), (1, "trans")):
            ratio, lo, hi = _ratio_ci(r.ours_errors[:, q], r.cv_errors[:, q], rng)
            out.setdefault(r.method, []).append((r.setup, r.noise, name, ratio, lo, hi, _status(ratio, lo)))
    return out


def print_summary(acc: list[Row], spd, unit_rows) -> None:
    print("\n## Summary\n")
    print("Accuracy, ours / OpenCV (median error of X; worst and median over the noisy levels and both setups):")
    print(f"{'kind':<6} {'method':<10} {'rot worst':>10} {'rot median':>11} {'trans worst':>12} {'trans median':>13}")
    keys = []
    for r in acc:
        if (r.kind, r.method) not in keys and r.cv_deg is not None:
            keys.append((r.kind, r.method))
    for kind, m in keys:
        rs = [r for r in acc if (r.kind, r.method) == (kind, m) and r.noise != "none"]
        rot = [r.ours_deg / r.cv_deg for r in rs]
        tr = [r.ours_mm / r.cv_mm for r in rs]
        print(
            f"{kind:<6} {m:<10} {max(rot):10.3f} {np.median(rot):11.3f} {max(tr):12.3f} {np.median(tr):13.3f}"
        )
    # the methods OpenCV lacks, against the best OpenCV AX=YB method at the same level
    extra = [r for r in acc if r.cv_deg is None and r.noise != "none"]
    if extra:
        print("\nAX=YB methods OpenCV lacks, ours / OpenCV SHAH at the same level (worst, median):")
        for m in dict.fromkeys(r.method for r in extra):
            rot, tr = [], []
            for r in (r for r in extra if r.method == m):
                ref = next(x for x in acc if (x.setup, x.noise, x.method) == (r.setup, r.noise, "shah"))
                rot.append(r.ours_deg / ref.cv_deg)
                tr.append(r.ours_mm / ref.cv_mm)
            print(f"AX=YB  {m:<10} rot {max(rot):.3f}, {np.median(rot):.3f}   trans {max(tr):.3f}, {np.median(tr):.3f}")
    print("\nSpeed, OpenCV / ours:")
    by_n: dict[int, list[str]] = {}
    for n, _kind, m, t_o, t_c, _ in spd:
        if t_c is not None:
            by_n.setdefault(n, []).append(f"{m} {t_c / t_o:.0f}x" if t_c / t_o >= 10 else f"{m} {t_c / t_o:.1f}x")
    for n, items in by_n.items():
        print(f"  N={n:<5} " + ", ".join(items))
    ours_max = {}
    for n, _, _m, t_o, _, _ in spd:
        ours_max[n] = max(ours_max.get(n, 0.0), t_o)
    print("  slowest handeyecal solver per N: " + ", ".join(f"N={n}: {t * 1e3:.1f} ms" for n, t in ours_max.items()))
    print("\nUnit invariance (data in mm vs m), largest change of X:")
    for setup, name, d, t in unit_rows:
        print(f"  {setup:<12} {name:<22} {d:.2g} deg, {t:.2g} mm")
    print_goals(acc, spd)


def print_goals(acc: list[Row], spd) -> None:
    """PASS/FAIL of the AX=XB goals (issue "Core", item 9)."""
    print('\n## Goals (issue "Core", item 9): AX=XB methods against OpenCV\'s same method\n')
    goal = accuracy_goal(acc)
    n_seeds = next((len(r.ours_errors) for r in acc if r.ours_errors is not None), 0)
    print(f"1. Accuracy >= OpenCV at every noise level, both setups, 20 views, median over {n_seeds} seeds.")
    print("   Per cell: PASS ratio <= 1; EQUAL ratio > 1 but the 95 % paired-bootstrap interval over the seeds")
    print("   contains 1 (not distinguishable from equal); FAIL significantly worse. Worst cell per quantity:")
    print(f"   {'method':<11} {'rotation ratio [95% CI]':<28} {'translation ratio [95% CI]':<28} cells P/E/F  status")
    all_status = []
    for m, cells in goal.items():
        line = f"   {m:<11}"
        for q in ("rot", "trans"):
            worst = max((c for c in cells if c[2] == q), key=lambda c: c[3])
            line += f" {worst[3]:6.3f} [{worst[4]:.3f}, {worst[5]:.3f}] {worst[6]:<6}  "
        st = [c[6] for c in cells]
        all_status += st
        verdict = "FAIL" if "FAIL" in st else ("PASS" if set(st) == {"PASS"} else "PASS (ties within noise)")
        line += f" {st.count('PASS')}/{st.count('EQUAL')}/{st.count('FAIL')}  {verdict}"
        print(line)
    for m, cells in goal.items():
        for c in cells:
            if c[6] != "PASS":
                print(f"   {c[6]:<6} {m:<11} {c[0]:<12} {c[1]:<21} {c[2]:<6} {c[3]:.3f} [{c[4]:.3f}, {c[5]:.3f}]")
    if "FAIL" in all_status:
        verdict = "FAIL"
    elif set(all_status) == {"PASS"}:
        verdict = "PASS"
    else:
        verdict = f"PASS within seed noise ({all_status.count('EQUAL')} of {len(all_status)} cells tie)"
    print(f"   => accuracy: {verdict}")

    for n, need, label in ((20, 1.0, "faster than OpenCV"), (1000, 100.0, "at least 100x faster than OpenCV")):
        rows = [(m, t_c / t_o) for nn, kind, m, t_o, t_c, _ in spd if nn == n and kind == "AX=XB" and t_c]
        timed = {m for m, _ in rows}
        missing = [m for m in AXXB_PAIRS if m not in timed]
        items = ", ".join(f"{m} {r:.1f}x {'PASS' if r > need else 'FAIL'}" for m, r in rows)
        if missing:
            items += f"; OpenCV not timed for {', '.join(missing)} (run without --quick)"
        ok = all(r > need for _, r in rows) and rows
        verdict = ("PASS" if ok and not missing else "PASS for the methods timed") if ok else "FAIL"
        print(f"{2 if n == 20 else 3}. N = {n}: {label}: {items}\n   => speed at N = {n}: {verdict}")


# ----------------------------------------------------------------------------------------------------------------
# calibrate_poses (the default maximum-likelihood estimate) against OpenCV PARK, and its memory
# ----------------------------------------------------------------------------------------------------------------
def _peak_mib(fn: Callable[[], object]) -> float:
    """Peak of the memory traced by ``tracemalloc`` (numpy's arrays included) during one call, MiB."""
    tracemalloc.start()
    tracemalloc.reset_peak()
    fn()
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    return peak / 2**20


def _cpu_time(fn: Callable[[], object], runs: int) -> float:
    """Median over ``runs`` calls of the CPU time (user + sys of this process) of one call, seconds."""
    times = []
    for _ in range(runs):
        t0 = time.process_time()
        fn()
        times.append(time.process_time() - t0)
    return float(np.median(times))


def pose_level(sizes: tuple[int, ...] = (1000, 10000), block: bool = True) -> list[tuple]:
    """(setup, N, ours s, ours CPU s, block s, block CPU s, OpenCV PARK s, PARK CPU s, peak MiB) per setup and N
    ('combined' noise; None where not timed).

    "ours" is ``calibrate_poses``'s default (``method="auto"``: in this plain case the marginalised solver,
    ``handeyecal.refine.posefast``); "block" the same call with ``handeyecal.problem.PLAIN_SOLVER = "block"`` (the
    block framework's ``refine_poses``, the default before it; one run at 10000 poses, 10-20 s), timed in the
    same process, interleaved with ours, for the before/after figures. PARK (``cv2.calibrateHandEye``, every pair
    of views, O(N^2)) is timed at 1000 poses only (about 6 s a call there, 100x that at 10000).
    """
    import handeyecal.problem as problem

    out = []
    for setup in SETUPS:
        for n in sizes:
            ds = simulate_poses(setup, n, NOISE_LEVELS["combined"], rng=3)

            def ours(ds=ds, setup=setup):
                return calibrate_poses(ds.T_base_ee, ds.T_cam_target, setup=setup)

            t_ours = _median_time(ours, 3)
            c_ours = _cpu_time(ours, 3)
            t_blk = c_blk = None
            if block:
                problem.PLAIN_SOLVER = "block"
                try:
                    runs = 1 if n > 2000 else 3
                    t_blk = _median_time(ours, runs)
                    c_blk = _cpu_time(ours, runs)
                finally:
                    problem.PLAIN_SOLVER = "posefast"
            t_cv = c_cv = None
            if n <= 1000:
                cin = cv_inputs_hand_eye(setup, ds.T_base_ee, ds.T_cam_target)
                t_cv = _median_time(lambda cin=cin: cv_hand_eye(cv2.CALIB_HAND_EYE_PARK, cin), 1)
                c_cv = _cpu_time(lambda cin=cin: cv_hand_eye(cv2.CALIB_HAND_EYE_PARK, cin), 1)
            out.append((setup, n, t_ours, c_ours, t_blk, c_blk, t_cv, c_cv, _peak_mib(ours)))
    return out


def print_pose_level(rows) -> None:
    print("\n## calibrate_poses (method='auto': RANSAC, closed-form start, ML with robot and camera noise estimated,")
    print("## view tests, uncertainty) against OpenCV PARK in the same process ('combined' noise)")
    print("## ours = the default (refine.posefast); block = PLAIN_SOLVER='block' (refine_poses, previous default)\n")
    print(f"{'setup':<12} {'N':>6} {'ours ms':>9} {'ours CPU':>9} {'block ms':>9} {'blk CPU':>9} {'blk/ours':>9} "
          f"{'PARK ms':>9} {'PARK CPU':>9} {'PARK/ours':>10} {'(CPU)':>6} {'peak MiB':>9} {'MiB/1k':>7}")
    for setup, n, t_o, c_o, t_b, c_b, t_c, c_c, mib in rows:
        tb = "-" if t_b is None else f"{t_b * 1e3:9.0f}"
        cb = "-" if c_b is None else f"{c_b * 1e3:9.0f}"
        rb = "-" if c_b is None else f"{c_b / c_o:9.1f}"
        tc = "-" if t_c is None else f"{t_c * 1e3:9.0f}"
        cc = "-" if c_c is None else f"{c_c * 1e3:9.0f}"
        ratio = "-" if t_c is None else f"{t_c / t_o:10.1f}"
        rc = "-" if c_c is None else f"{c_c / c_o:6.0f}"
        print(f"{setup:<12} {n:6d} {t_o * 1e3:9.1f} {c_o * 1e3:9.1f} {tb:>9} {cb:>9} {rb:>9} {tc:>9} {cc:>9} "
              f"{ratio:>10} {rc:>6} {mib:9.1f} {mib / n * 1e3:7.2f}")
    print("\nGoals (issue 14, goal 2; wall time, and CPU time, which the other jobs on a shared machine disturb less):")
    for setup in SETUPS:
        rs = {n: (t_o, t_c, mib, c_o, c_c) for s_, n, t_o, c_o, _, _, t_c, c_c, mib in rows if s_ == setup}
        if 1000 in rs and rs[1000][1]:
            r = rs[1000][1] / rs[1000][0]
            rc = rs[1000][4] / rs[1000][3]
            print(f"  {setup}: N = 1000, >= 100x OpenCV PARK: {r:.1f}x {'PASS' if r >= 100 else 'FAIL'} "
                  f"(CPU {rc:.0f}x {'PASS' if rc >= 100 else 'FAIL'})")
        if 10000 in rs:
            t = rs[10000][0]
            print(f"  {setup}: N = 10000 under 1 s: {t:.2f} s {'PASS' if t < 1.0 else 'FAIL'}")
        if 1000 in rs and 10000 in rs:
            g = rs[10000][2] / rs[1000][2]
            print(f"  {setup}: memory 10000 / 1000 poses: {g:.1f} (linear: 10)")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="10 seeds and a smaller speed sweep (about a minute)")
    p.add_argument("--seeds", type=int, default=None, help="number of seeds for the accuracy tables")
    p.add_argument("--poses", action="store_true", help="only calibrate_poses against OpenCV PARK, and memory")
    p.add_argument("--sizes", type=int, nargs="+", default=[1000, 10000], help="poses for --poses (1000 10000)")
    p.add_argument("--no-block", action="store_true",
                   help="--poses without the block path's before/after timing (10-20 s a call at 10000 poses)")
    args = p.parse_args(argv)
    if args.poses:
        print(f"handeyecal calibrate_poses benchmark, OpenCV {cv2.__version__}, numpy {np.__version__}")
        print_pose_level(pose_level(tuple(args.sizes), block=not args.no_block))
        return 0
    n_seeds = args.seeds or (10 if args.quick else 50)
    t0 = time.perf_counter()
    print(f"handeyecal solver benchmark, OpenCV {cv2.__version__}, numpy {np.__version__}")
    print("handeyecal AX=XB motions: handeyecal.solvers.pairing.make_pairs, default strategy ('auto': all pairs")
    print("up to 2000 of them, as OpenCV; about 2000 informative pairs beyond, O(N))")
    print("\n## Noise-free check of how OpenCV is fed (should be at rounding level)\n")
    for line in mapping_check():
        print(line)
    acc = accuracy(n_seeds, 20)
    print_accuracy(acc, n_seeds, 20)
    unit_rows = unit_invariance(n_seeds)
    print_unit_invariance(unit_rows, n_seeds)
    spd = speed(args.quick)
    print_speed(spd)
    print_summary(acc, spd, unit_rows)
    print_pose_level(pose_level())
    print(f"\ntotal time {time.perf_counter() - t0:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
