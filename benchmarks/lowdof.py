"""Benchmark: low-DOF robots (SCARA / 4-axis), with the translation along the axis given by the user or not.

Simulated pose-level data with exact ground truth (``handeyecal.simulate.simulate_poses(robot="scara")``: every
flange rotation about the base z; 0.02 deg / 0.1 mm robot noise, 0.05 deg / 0.1 mm (0.4 mm depth) camera noise).
For every seed and setup:

- **SCARA, value given**: the user gives X's translation along the axis (``prior: {T_ee_cam: {tz_mm: ...}}``),
  off the truth by ``--given-offset-mm`` (a measurement error of the user's); ``calibrate_poses(prior=...)``. The
  *determined* components (X's rotation, X's translation across the axis, and, once X's is given, Y's along the
  axis minus what the given value's offset moves it by) are compared with the truth, and the given component with
  the user's input (it must equal it);
- **SCARA, no value**: must be refused (``DegenerateDataError`` naming ``prior:``), counted;
- **nearly SCARA** (``--wobble-deg``: each flange tilted by N(0, wobble) about the base x and y, axis spread 1-3
  deg): answered without a value; the error of X's translation along the axis against its reported sigma
  (the mean of the squared normalised errors is about 1 for an honest sigma; the two-sided 99.9 % chi-square
  bounds for that many seeds are printed with it).

:func:`scara_benchmark` returns the figures (``benchmarks/planning.py`` calls it); run alone it prints them.

Usage::

    python benchmarks/lowdof.py [--seeds 20] [--views 20] [--given-offset-mm 1.0] [--wobble-deg 0.6]
"""

from __future__ import annotations

import argparse
import sys
import time
from typing import Any

import numpy as np
from scipy.stats import chi2

from handeyecal import calibrate_poses
from handeyecal.errors import DegenerateDataError
from handeyecal.problem import SETUPS, frame_names
from handeyecal.refine import tangent_error
from handeyecal.simulate import NoiseModel, simulate_poses

NOISE = NoiseModel(robot_rot_deg=0.02, robot_trans_mm=0.1, cam_rot_deg=0.05, cam_trans_mm=0.1)


def scara_benchmark(setups: tuple[str, ...] = SETUPS, n_seeds: int = 20, n_views: int = 20,
                    given_offset_mm: float = 1.0, wobble_deg: float = 0.6,
                    noise: NoiseModel = NOISE) -> dict[str, dict[str, Any]]:
    """The SCARA figures per setup (module notes).

    Returns
    -------
    dict
        Per setup: ``rotation_err_deg`` (median, max of X's rotation error), ``across_err_mm`` (median, max of
        X's translation error across the axis), ``Y_along_err_mm`` (median, max of Y's translation error along
        the axis, net of the given value's offset), ``given_minus_input_mm`` (max |result - input| of the given
        component), ``refused_without_value`` (count of ``n_seeds``), ``near_spread_deg`` (min, max axis spread
        of the nearly-SCARA sets), ``near_sigma_along_mm`` (median reported sigma of X's translation along the
        axis), ``near_err_along_mm`` (median |error|), ``near_mean_z2`` (mean squared normalised error) with
        ``near_z2_bounds`` (two-sided 99.9 % bounds of that mean for ``n_seeds``), ``seconds`` (median per
        calibration).
    """
    out: dict[str, dict[str, Any]] = {}
    for setup in setups:
        xn, yn = frame_names(setup)
        rot, across, y_along, given_err, times = [], [], [], [], []
        refused = 0
        spread, sig_n, err_n, z = [], [], [], []
        for seed in range(n_seeds):
            ds = simulate_poses(setup, n_views, noise, rng=seed, robot="scara")
            value = float(ds.scene.X[2, 3]) + 1e-3 * given_offset_mm
            t0 = time.perf_counter()
            res = calibrate_poses(ds.T_base_ee, ds.T_cam_target, setup, prior={xn: {"tz": value}})
            times.append(time.perf_counter() - t0)
            rot.append(np.rad2deg(np.linalg.norm(tangent_error(res.X, ds.scene.X)[:3])))
            across.append(1e3 * np.linalg.norm((res.X[:3, 3] - ds.scene.X[:3, 3])[:2]))
            comp = {c["name"]: c for c in res.refinement["components"]}
            f = comp[f"{yn}.tz"]["follows"][f"{xn}.tz"]
            y_along.append(abs(1e3 * (res.Y[2, 3] - ds.scene.Y[2, 3]) - f * given_offset_mm))
            given_err.append(abs(1e3 * (res.X[2, 3] - value)))
            try:
                calibrate_poses(ds.T_base_ee, ds.T_cam_target, setup)
            except DegenerateDataError as exc:
                refused += "prior:" in str(exc)
            near = simulate_poses(setup, n_views, noise, rng=1000 + seed, robot="scara", wobble_deg=wobble_deg)
            rn = calibrate_poses(near.T_base_ee, near.T_cam_target, setup)
            lo = rn.refinement.get("low_dof")
            axis = np.asarray(lo["axis_X"]) if lo else np.eye(3)[2]
            s = 1e-3 * lo["sigma_along_axis_mm"] if lo else float(np.sqrt(rn.uncertainty.cov_X[5, 5]))
            e = float(axis @ (rn.X[:3, 3] - near.scene.X[:3, 3]))
            spread.append(lo["axis_spread_deg"] if lo else np.nan)
            sig_n.append(1e3 * s)
            err_n.append(1e3 * abs(e))
            z.append(e / s)
        z2 = np.asarray(z) ** 2
        out[setup] = {
            "rotation_err_deg": (float(np.median(rot)), float(np.max(rot))),
            "across_err_mm": (float(np.median(across)), float(np.max(across))),
            "Y_along_err_mm": (float(np.median(y_along)), float(np.max(y_along))),
            "given_minus_input_mm": float(np.max(given_err)),
            "refused_without_value": refused,
            "n_seeds": n_seeds,
            "near_spread_deg": (float(np.nanmin(spread)), float(np.nanmax(spread))),
            "near_sigma_along_mm": float(np.median(sig_n)),
            "near_err_along_mm": float(np.median(err_n)),
            "near_mean_z2": float(np.mean(z2)),
            "near_z2_bounds": (float(chi2.ppf(5e-4, n_seeds) / n_seeds), float(chi2.ppf(1 - 5e-4, n_seeds) / n_seeds)),
            "seconds": float(np.median(times)),
        }
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seeds", type=int, default=20, help="seeds per setup (default 20)")
    p.add_argument("--views", type=int, default=20, help="views per set (default 20)")
    p.add_argument("--given-offset-mm", type=float, default=1.0,
                   help="the user's value along the axis is off the truth by this (default 1.0 mm)")
    p.add_argument("--wobble-deg", type=float, default=0.6,
                   help="nearly-SCARA sets: flange tilt sigma about base x, y (default 0.6 deg)")
    a = p.parse_args(argv)
    res = scara_benchmark(n_seeds=a.seeds, n_views=a.views, given_offset_mm=a.given_offset_mm,
                          wobble_deg=a.wobble_deg)
    print(f"SCARA, {a.views} views, {a.seeds} seeds; noise robot 0.02 deg / 0.1 mm, camera 0.05 deg / 0.1 mm "
          f"(depth 0.4 mm); the given value {a.given_offset_mm:g} mm off the truth")
    for setup, r in res.items():
        print(f"\n{setup}")
        print(f"  determined: X rotation error      median {r['rotation_err_deg'][0]:.4f} deg, "
              f"max {r['rotation_err_deg'][1]:.4f} deg")
        print(f"              X translation across  median {r['across_err_mm'][0]:.3f} mm, "
              f"max {r['across_err_mm'][1]:.3f} mm")
        print(f"              Y translation along   median {r['Y_along_err_mm'][0]:.3f} mm, "
              f"max {r['Y_along_err_mm'][1]:.3f} mm (net of the given value's offset)")
        print(f"  given:      |result - input|      max {r['given_minus_input_mm']:.2e} mm")
        print(f"  no value:   refused naming prior:  {r['refused_without_value']} of {r['n_seeds']}")
        print(f"  nearly SCARA (axis spread {r['near_spread_deg'][0]:.2f}-{r['near_spread_deg'][1]:.2f} deg), no "
              f"value: sigma along the axis median {r['near_sigma_along_mm']:.2f} mm, |error| median "
              f"{r['near_err_along_mm']:.2f} mm, mean z^2 {r['near_mean_z2']:.2f} (99.9 % bounds "
              f"{r['near_z2_bounds'][0]:.2f}-{r['near_z2_bounds'][1]:.2f})")
        print(f"  time per calibration: median {r['seconds']:.2f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
