"""Benchmark: planned poses (``handeyecal plan``) against easy_handeye's star pattern and random look-at poses.

Usage::

    python benchmarks/planning.py                  # eye-in-hand on a UR5e, N = 6 ... 30, 5 random sets, 40 trials
    python benchmarks/planning.py --quick          # N = 6, 10, 20; 2 random sets, 15 trials
    python benchmarks/planning.py --setup eye_to_hand
    python benchmarks/planning.py --no-scara       # without the SCARA part (``benchmarks/lowdof.py``)
    python benchmarks/planning.py --closed-loop 10 # only the closed loop through rendered images (below)

Setup (``docs/conventions.md`` for frames): a UR5e (``handeyecal.kinematics.UR5E``, its joint limits), the
simulator's default camera (1280 x 960, 65 deg, modest distortion) and 9 x 6 chessboard of 25 mm, X and Y placed
where the arm reaches the views (``simulate.dataset._robot_placement``, seed 0). Every strategy obeys the same
constraints (``handeyecal.plan.view_checks``: whole target in the image with a 10 px margin, line of sight within
40 deg of the target normal, distance 0.35-0.65 m, features >= 8 px) and every pose is reached by inverse
kinematics within the joint limits. Noise: corners 0.3 px per axis, robot 0.02 deg and 0.15 mm per axis (flange
frame).

Strategies, same N:

- **planned**: :func:`handeyecal.plan.plan_poses`, D-optimal (seed 1);
- **random**: the simulator's look-at sampling with the arm (``simulate.dataset._plan_views``: camera on a cap of
  directions within the tilt limit, distance in the range, roll +-90 deg, aim jittered), the views failing the
  constraints above dropped; ``--random-sets`` independent sets, the figure is their mean;
- **star**: easy_handeye's automatic movements (``easy_handeye/calibrator/handeye_robot.py``,
  ``CalibrationMovements._compute_poses_around_state``): around a start pose, the start orientation turned by
  +-delta about the flange x, y and z axes, then by +-delta/2 (12 poses, interleaved +, -), then the start
  orientation moved by +-t/2 along base x, +-t along base y and +t/3 along base z (5 poses): 17 poses; the start
  pose is the camera looking straight at the target centre at mid-range. easy_handeye's defaults are delta = 25
  deg and t = 0.1 m; delta is the largest of 25, 20, 15, 10, 5 deg for which all 17 poses keep the whole target in
  view (what a user tunes the GUI to). For N < 17 the first N poses are used; for N > 17 the pattern is repeated
  (poses visited again: their information adds).

Figures per N: the predicted one-sigma of X (Cramér-Rao bound of the refinement's model,
``handeyecal.refine.view_information``; root-sum-square over the three axes, rotation deg and the translation of
X's origin mm, as ``result.json`` quotes them), and the simulated error: the RMS (root-sum-square over the axes)
of the maximum-likelihood X (``handeyecal.simulate.poses.monte_carlo_x_errors``: exact corner projections plus
the pixel noise, recorded poses with the robot noise, ``refine_reprojection``) over ``--trials`` trials. Ratios
planned/random and planned/star, of the simulated errors (rotation, translation). Then, for each random N, the
smallest planned N whose predicted rotation *and* translation one-sigma are both at or below the random set's
(goal: at most half).

Then the SCARA part (``benchmarks/lowdof.py``, both setups): the error of the components the data determine
against the truth, the given component against the user's input, and the refusal without a value.

Closed loop (``--closed-loop SEEDS``): for each seed, ``handeyecal.simulate.simulate_dataset(planned=True)``
renders the poses the planner chooses for the simulated setup (free poses, or ``--robot ur5e``; 640 x 480, 8
views, no robot noise, realistic images), ``handeyecal calibrate`` runs on it, and the error of X against the
ground truth is compared with the plan's predicted covariance (rescaled by the corner noise the refinement
measured over the planner's assumed ``PLANNED_SIGMA_PX``: with no robot noise the prediction is proportional to
it): the squared Mahalanobis errors sum to chi-square(6 S) over S seeds, two-sided 1 % bounds; and every rendered
view is detected and used.

Goals: the planned set reaches the random set's error with half the poses; it beats the star pattern (simulated
error, rotation and translation) at every N from 6 to 30.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from handeyecal.kinematics import get_robot
from handeyecal.plan import (
    PlanSetup,
    origin_jacobian,
    plan_poses,
    predicted_sigma,
    view_checks,
    views_information,
)
from handeyecal.se3 import invert, make_transform, so3_exp
from handeyecal.simulate.dataset import _plan_views, _robot_placement, default_camera, default_target
from handeyecal.simulate.poses import look_at, monte_carlo_x_errors
from handeyecal.simulate.robot import solve_configurations

NS = (6, 8, 10, 15, 20, 30)
DEG = 180.0 / np.pi


def _rss(s: tuple[np.ndarray, np.ndarray]) -> tuple[float, float]:
    return float(np.sqrt(np.sum(s[0] ** 2))), float(np.sqrt(np.sum(s[1] ** 2)))


def _simulated(ps: PlanSetup, E: np.ndarray, C: np.ndarray, trials: int, seed: int) -> tuple[float, float]:
    e = monte_carlo_x_errors(ps.setup, E, C, ps.X, ps.Y, ps.camera, ps.target.object_points(), ps.sigma_px,
                             ps.sigma_robot, trials, rng=seed) @ origin_jacobian(ps.X).T  # (omega, origin error)
    return float(np.sqrt(np.mean(np.sum(e[:, :3] ** 2, axis=1))) * DEG), float(
        np.sqrt(np.mean(np.sum(e[:, 3:] ** 2, axis=1))) * 1e3)


def _target_poses(ps: PlanSetup, E: np.ndarray) -> np.ndarray:
    if ps.setup == "eye_in_hand":
        return invert(ps.X) @ invert(E) @ ps.Y
    return invert(ps.X) @ E @ ps.Y


def random_views(ps: PlanSetup, n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """n random look-at views from the simulator's sampling with the arm, meeting the planner's constraints."""
    E_all, C_all = [], []
    while len(E_all) < n:
        scene, _ = _plan_views(ps.setup, max(n, 10), ps.camera, ps.target, rng, robot=ps.robot,
                               distance_m=ps.distance_m, tilt_max_deg=ps.max_tilt_deg, roll_max_deg=90.0,
                               min_feature_px=ps.min_feature_px, X=ps.X, Y=ps.Y)
        ok = view_checks(ps, scene.T_cam_target)["ok"]
        E_all += list(scene.T_base_ee[ok])
        C_all += list(scene.T_cam_target[ok])
    return np.stack(E_all[:n]), np.stack(C_all[:n])


def star_views(ps: PlanSetup, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, float]:
    """easy_handeye's 17 poses around a start pose (module docstring), and the angle delta used (deg)."""
    c = np.array([(ps.target.extent()[0] + ps.target.extent()[2]) / 2, (ps.target.extent()[1] + ps.target.extent()[3])
                  / 2, 0.0])
    d = 0.5 * (ps.distance_m[0] + ps.distance_m[1])
    T_target_cam = look_at(c - np.array([0.0, 0.0, d]), c, np.array([0.0, -1.0, 0.0]))
    C0 = invert(T_target_cam)
    E0 = ps.Y @ T_target_cam @ invert(ps.X) if ps.setup == "eye_in_hand" else ps.X @ C0 @ invert(ps.Y)
    t = 0.1
    for delta_deg in (25.0, 20.0, 15.0, 10.0, 5.0):
        a = np.deg2rad(delta_deg)
        rots = []
        for scale in (1.0, 0.5):
            for axis in np.eye(3):
                rots += [so3_exp(axis * a * scale), so3_exp(-axis * a * scale)]
        E = [E0 @ make_transform(R, np.zeros(3)) for R in rots]  # turned about the flange axes
        for dp in ([t / 2, 0, 0], [-t / 2, 0, 0], [0, t, 0], [0, -t, 0], [0, 0, t / 3]):
            Et = E0.copy()
            Et[:3, 3] += dp  # moved along the base axes
            E.append(Et)
        E = np.stack(E)
        C = _target_poses(ps, E)
        if view_checks(ps, C)["in_view"].all():
            views = solve_configurations(ps.robot, E, ps.q_start, rng=rng) if ps.robot is not None else None
            if views is None or views.ok.all():
                return E, C, delta_deg
    raise RuntimeError("star pattern: no angle delta keeps the target in view and the poses reachable")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--setup", default="eye_in_hand", choices=("eye_in_hand", "eye_to_hand"))
    ap.add_argument("--random-sets", type=int, default=5)
    ap.add_argument("--trials", type=int, default=40)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--criterion", default="D", choices=("D", "A"), help="the planner's criterion (default D)")
    ap.add_argument("--candidates", type=int, default=600, help="look-at views the planner samples (default 600)")
    ap.add_argument("--ns", type=int, nargs="+", default=None, help="the N to compare (default 6 8 10 15 20 30)")
    ap.add_argument("--no-scara", action="store_true", help="skip the SCARA part (benchmarks/lowdof.py)")
    ap.add_argument("--closed-loop", type=int, default=0, metavar="SEEDS",
                    help="only the closed loop plan -> render -> calibrate over this many seeds (default: off)")
    ap.add_argument("--robot", default=None, help="with --closed-loop: the arm (ur5e, ur10e, scara; default free)")
    args = ap.parse_args(argv)
    if args.closed_loop:
        return closed_loop(args.closed_loop, args.setup, args.robot)
    ns = tuple(args.ns) if args.ns else (6, 10, 20) if args.quick else NS
    n_sets = 2 if args.quick else args.random_sets
    trials = 15 if args.quick else args.trials
    t0 = time.time()

    robot = get_robot("ur5e")
    target = default_target("chessboard")
    X, Y = _robot_placement(args.setup, target, robot, np.random.default_rng(0))
    ps = PlanSetup(args.setup, default_camera(), target, X, Y, robot=robot, distance_m=(0.35, 0.65),
                   max_tilt_deg=40.0, sigma_px=0.3, sigma_robot=(float(np.deg2rad(0.02)), 0.15e-3),
                   criterion=args.criterion, n_candidates=args.candidates)
    rng = np.random.default_rng(7)
    E_star, C_star, delta = star_views(ps, rng)
    print(f"handeyecal planning benchmark: {args.setup}, {args.criterion}-optimal, UR5e, chessboard 9x6 25 mm, "
          f"0.3 px, robot 0.02 deg / 0.15 mm; star pattern delta {delta:g} deg, t 0.1 m; {n_sets} random sets; "
          f"{trials} Monte Carlo trials")
    print(f"{'N':>3} | {'predicted rot deg / trans mm':^38} | {'simulated rot deg / trans mm':^38} | "
          f"{'planned/random':^13} | {'planned/star':^13}")
    print(f"{'':>3} | {'planned':>12} {'random':>12} {'star':>12} | {'planned':>12} {'random':>12} {'star':>12} | "
          f"{'rot':>6} {'trans':>6} | {'rot':>6} {'trans':>6}")
    plans = {}
    pred_rand: dict[int, tuple[float, float]] = {}
    beats_star = True
    for n in ns:
        plan = plan_poses(ps, n, rng=1)
        plans[n] = plan
        p_plan = _rss((plan.sigma_rotation_deg, plan.sigma_translation_mm))
        s_plan = _simulated(ps, plan.T_base_ee, plan.T_cam_target, trials, 100 + n)
        pr, sr = [], []
        for k in range(n_sets):
            E, C = random_views(ps, n, np.random.default_rng(1000 * n + k))
            pr.append(_rss(predicted_sigma(views_information(ps, E, C).sum(0), ps.X)))
            sr.append(_simulated(ps, E, C, trials, 200 + 10 * n + k))
        p_rand = tuple(np.mean(pr, axis=0))
        s_rand = tuple(np.mean(sr, axis=0))
        pred_rand[n] = p_rand
        idx = np.arange(n) % E_star.shape[0]
        Es, Cs = E_star[idx], C_star[idx]
        p_star = _rss(predicted_sigma(views_information(ps, Es, Cs).sum(0), ps.X))
        s_star = _simulated(ps, Es, Cs, trials, 300 + n)
        beats_star &= s_plan[0] < s_star[0] and s_plan[1] < s_star[1]

        def f(v: tuple[float, float]) -> str:
            return f"{v[0]:.4f}/{v[1]:.3f}"

        print(f"{n:>3} | {f(p_plan):>12} {f(p_rand):>12} {f(p_star):>12} | {f(s_plan):>12} {f(s_rand):>12} "
              f"{f(s_star):>12} | {s_plan[0] / s_rand[0]:6.2f} {s_plan[1] / s_rand[1]:6.2f} | "
              f"{s_plan[0] / s_star[0]:6.2f} {s_plan[1] / s_star[1]:6.2f}", flush=True)

    # the planned N that reaches each random N's predicted error
    print("planned N reaching the random set's predicted error (rotation and translation both at or below):")
    half = True
    for n in ns:
        r_rot, r_tr = pred_rand[n]
        reach = None
        for m in range(3, max(ns) + 1):
            p = plans[m] if m in plans else plan_poses(ps, m, rng=1)
            plans[m] = p
            if _rss((p.sigma_rotation_deg, p.sigma_translation_mm))[0] <= r_rot and \
                    _rss((p.sigma_rotation_deg, p.sigma_translation_mm))[1] <= r_tr:
                reach = m
                break
        ok = reach is not None and reach <= n / 2
        half &= ok
        print(f"  random N = {n:>2}: planned N = {reach} ({'<= half' if ok else '> half'}; ratio "
              f"{(reach or np.nan) / n:.2f})")
    print(f"goal 'planned reaches random with half the poses': {'PASS' if half else 'FAIL'}")
    print(f"goal 'planned beats star at every N (simulated rotation and translation)': "
          f"{'PASS' if beats_star else 'FAIL'}")
    if not args.no_scara:
        sys.path.insert(0, str(Path(__file__).resolve().parent))
        import lowdof  # benchmarks/lowdof.py: a script beside this one, not a package

        print()
        lowdof.main(["--seeds", "6" if args.quick else "20"])
    print(f"elapsed {time.time() - t0:.0f} s")
    return 0


def closed_loop(n_seeds: int, setup: str = "eye_in_hand", robot: str | None = None) -> int:
    """Plan, render, calibrate (``handeyecal calibrate``) and compare X's error with the predicted covariance."""
    import json
    import tempfile

    from scipy.stats import chi2

    from handeyecal.cli import main as cli
    from handeyecal.se3 import so3_log
    from handeyecal.simulate.dataset import PLANNED_SIGMA_PX, read_ground_truth, simulate_dataset

    t0 = time.time()
    print(f"closed loop: plan -> render -> calibrate, {setup}, {robot or 'free poses'}, 8 views, 640 x 480, "
          f"{n_seeds} seeds")
    print(f"{'seed':>4} {'used':>4} {'sigma_px':>8} {'pred rot deg':>12} {'err rot deg':>11} {'pred mm':>8} "
          f"{'err mm':>8} {'d2':>7}")
    d2, all_used = [], True
    with tempfile.TemporaryDirectory() as tmp:
        for seed in range(1, n_seeds + 1):
            ds, out = Path(tmp) / f"ds{seed}", Path(tmp) / f"out{seed}"
            data = simulate_dataset(ds, setup=setup, n_views=8, camera=default_camera(640, 480), seed=seed,
                                    planned=True, n_failures=0, robot=robot)
            plan = data.settings["plan"]
            code = cli(["calibrate", str(ds / "config.yaml"), "--out", str(out), "--quiet", "--no-report",
                        "--workers", "1"])
            r = json.loads((out / "result.json").read_text())
            truth = read_ground_truth(ds)
            X = np.array(r["hand_eye"]["matrix"])
            e = np.r_[so3_log(X[:3, :3] @ truth.X[:3, :3].T), X[:3, 3] - truth.X[:3, 3]]
            scale = r["refinement"]["noise"]["sigma_px"] / PLANNED_SIGMA_PX
            if "covariance_X" not in plan:  # a SCARA without a prior: the height is not predicted
                print(f"{seed:>4}: {plan['undetermined']}")
                continue
            cov = np.array(plan["covariance_X"]) * scale**2
            d2.append(float(e @ np.linalg.solve(cov, e)))
            used = r.get("n_used") == 8 and code == 0
            all_used &= used
            sd = np.sqrt(np.diag(cov))
            print(f"{seed:>4} {r.get('n_used'):>4} {r['refinement']['noise']['sigma_px']:8.4f} "
                  f"{np.degrees(np.linalg.norm(sd[:3])):12.5f} {np.degrees(np.linalg.norm(e[:3])):11.5f} "
                  f"{1e3 * np.linalg.norm(sd[3:]):8.4f} {1e3 * np.linalg.norm(e[3:]):8.4f} {d2[-1]:7.2f}",
                  flush=True)
    dof = 6 * len(d2)
    lo, hi = chi2.ppf(0.005, dof), chi2.ppf(0.995, dof)
    total = sum(d2)
    ok = lo < total < hi
    print(f"sum of d2 {total:.1f} over {dof} degrees of freedom (mean per component {total / max(dof, 1):.2f}); "
          f"two-sided 1 % bounds {lo:.1f}-{hi:.1f}: {'PASS' if ok else 'FAIL'}; every view detected and used: "
          f"{'PASS' if all_used else 'FAIL'}; elapsed {time.time() - t0:.0f} s")
    return 0 if ok and all_used else 1


if __name__ == "__main__":
    sys.exit(main())
