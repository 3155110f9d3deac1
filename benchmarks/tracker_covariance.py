"""Benchmark: tracker poses with per-view covariances, the pose-level adjustment with and without them.

Simulated pose streams with exact ground truth (``handeyecal.simulate.simulate_poses``, 20 views, robot noise
0.01 deg / 0.05 mm): every target pose is measured with its own anisotropic noise (rotation 0.05 deg about axes
turned at random per view, translation 0.1 mm lateral and 0.6 mm in depth, correlated), as
``tests/test_tracker_covariance.py`` makes it; in a second run each view's noise is also scaled by a factor drawn
uniformly from 0.5-3 (near and far views of one tracker). For every seed ``refine_poses`` runs with the true
covariances (``cov_cam``, what a ``target_pose_covariance`` block gives) and without them (camera noise estimated
per camera axis, the same for every view). Prints the median translation and rotation error of X over the seeds, in
how many seeds the covariances gave the closer X, the RMS over seeds of each axis's error in units of the reported
sigma (1 for an honest uncertainty), and how often the truth lies in the reported 95 % region.

Usage::

    python benchmarks/tracker_covariance.py [--seeds 30] [--views 20]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from handeyecal.refine import refine_poses, tangent_error
from handeyecal.refine.posegraph import left_covariance
from handeyecal.simulate import NoiseModel, simulate_poses
from test_tracker_covariance import _measure, _random_decoupled


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=30)
    ap.add_argument("--views", type=int, default=20)
    args = ap.parse_args()
    print(f"{args.views} views, {args.seeds} seeds; median error of X, rotation [deg] / translation [mm]")
    for spread in (False, True):
        for setup in ("eye_in_hand", "eye_to_hand"):
            err: dict[str, list[np.ndarray]] = {"with covariances": [], "per-axis estimate": []}
            z: dict[str, list[np.ndarray]] = {k: [] for k in err}
            inside: dict[str, list[bool]] = {k: [] for k in err}
            for seed in range(args.seeds):
                rng = np.random.default_rng(100 + seed)
                ds = simulate_poses(setup, args.views, NoiseModel(robot_rot_deg=0.01, robot_trans_mm=0.05), rng=seed)
                dec = _random_decoupled(rng, args.views)
                if spread:
                    dec = dec * (rng.uniform(0.5, 3.0, args.views) ** 2)[:, None, None]
                C = _measure(ds.T_cam_target, dec, rng)
                for name, kw in (("with covariances", {"cov_cam": left_covariance(dec, C)}),
                                 ("per-axis estimate", {})):
                    r = refine_poses(ds.T_base_ee, C, setup, reject_views=False, **kw)
                    e = tangent_error(r.X, ds.scene.X)
                    err[name].append(np.array([np.rad2deg(np.linalg.norm(e[:3])), 1e3 * np.linalg.norm(e[3:])]))
                    z[name].append(e / np.sqrt(np.diag(r.uncertainty.cov_X)))
                    inside[name].append(bool(r.uncertainty.contains(ds.scene.X)))
            print(f"\n{setup}, {'noise size 0.5-3x from view to view' if spread else 'noise of one size'}")
            for name in err:
                m = np.median(err[name], axis=0)
                zr = np.sqrt(np.mean(np.square(z[name]), axis=0))
                print(f"  {name:18s} {m[0]:.4f} deg {m[1]:.4f} mm; error / reported sigma, RMS per axis "
                      f"{np.array2string(zr, precision=2)}; in the 95 % region {np.mean(inside[name]):.0%}")
            a, b = (np.array(err[k])[:, 1] for k in err)
            print(f"  translation closer with the covariances in {int(np.sum(a < b))} of {args.seeds} seeds")
    return 0


if __name__ == "__main__":
    sys.exit(main())
