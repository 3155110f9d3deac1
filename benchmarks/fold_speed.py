"""Benchmark: the image-level refinement and its leave-one-view-out folds, this code against a baseline copy.

Usage::

    git worktree add --detach /tmp/base main      # the code to compare with (a worktree of your own)
    python benchmarks/fold_speed.py --base /tmp/base [--datasets NAME ...] [--repeat 3]
    python benchmarks/fold_speed.py                 # this code alone: the times and iteration counts
    python benchmarks/fold_speed.py --base /tmp/base --reference   # and the folds against their fixed points

The base runs this file with ``PYTHONPATH`` at its ``src`` (the file itself needs only what both have: the
pipeline's ``_reprojection_fold_fit``, wrapped to time the folds, and ``refine_views``, wrapped to count the full
fit's iterations).

For each dataset of ``tests/realdata.py`` (skipped with a message when its folder is absent) a fresh process per
code base and repeat (interleaved: base, this, base, this, ...; the machine's load varies) loads the config and runs
``handeyecal.pipeline.run_calibration`` on cached detections (a first, untimed run fills the cache in a temporary
folder shared by both; detection is the same code in both). It measures, in CPU seconds (user + system of the
process; the machine is shared, wall time is not comparable):

- ``run``: the whole ``run_calibration`` (cached detections: intrinsics, PnP, solve, refinement, checks, folds);
- ``folds``: the leave-one-view-out folds alone (the time inside the pipeline's fold function, all folds);
- ``iters``: the Levenberg-Marquardt / noise-scale iterations per fold (mean, max) and the full fit's.

Then it compares the two ``result.json`` dictionaries (``handeyecal.pipeline.result_dict``; provenance, timings and
iteration counts left out): the largest relative difference over every number, the key where it occurs (an entry
near zero, a covariance's off-diagonal, makes the largest relative figure look large), X's difference in units of
its reported sigma (tangent of ``X_this`` relative to ``X_base``, divided per component by the reported one-sigma),
and the figures a user reads (X's sigmas, noise scales, jackknife factor, held-out errors, verdict) with their
relative change. "Same results" is a relative difference below 1e-6, or below 1e-3 sigma where the iteration
order changed.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests"))

from realdata import DATASETS, DATASETS_DIR, dataset_config  # noqa: E402

#: result.json keys whose values are timings, iteration counts or provenance: not compared.
SKIP_KEYS = ("provenance", "elapsed_s", "n_vce_iterations", "n_evaluations", "n_iterations", "nfev", "n_iter")


def _cpu() -> float:
    t = os.times()
    return t.user + t.system


def worker(name: str, cache: Path, out: Path, tight: bool = False) -> None:
    """One timed run of ``run_calibration`` on ``name`` with the code on ``sys.path``; writes JSON to ``out``.

    ``tight``: the solver's tolerances 1e-3 times the default's (``VCE_STEP_SE`` 1e-6, ``vce_tol`` 1e-9, up to 3000
    iterations): the folds' fixed points, the reference the folds' results are judged against."""
    import handeyecal.pipeline as pl
    from handeyecal.io.config import load_config

    if tight:
        from handeyecal.refine import solver

        solver.VCE_STEP_SE = 1e-6
        solver.adjust.__kwdefaults__.update(vce_tol=1e-9, max_iter=3000)
    fold_cpu = [0.0]
    fold_iters: list[int] = []
    folds: list[dict] = []
    inner_make = pl._reprojection_fold_fit

    def timed_make(*args, **kwargs):
        fn = inner_make(*args, **kwargs)

        def timed(keep):
            t0 = _cpu()
            try:
                res = fn(keep)
            finally:
                fold_cpu[0] += _cpu() - t0
            fold_iters.append(int(res.n_vce_iterations))
            folds.append({"X": res.X.tolist(), "Y": res.Y.tolist(), "converged": bool(res.converged),
                          "sd": np.sqrt(np.diag(res.uncertainty.cov)).tolist(),
                          "scales": [res.sigma_px, res.sigma_robot_rotation_rad, res.sigma_robot_translation_m]})
            return res

        timed.__name__ = getattr(fn, "__name__", "fold_fit")
        return timed

    full_iters: list[int] = []
    inner_refine = pl.refine_views

    def counted_refine(*args, **kwargs):
        ref = inner_refine(*args, **kwargs)
        full_iters.append(int(ref.n_vce_iterations))
        return ref

    pl._reprojection_fold_fit = timed_make
    pl.refine_views = counted_refine
    with tempfile.TemporaryDirectory() as tmp:
        config = load_config(dataset_config(name, Path(tmp)))
        t0, w0 = _cpu(), time.perf_counter()
        run = pl.run_calibration(config, cache_dir=cache, progress=False, workers=1)
        t_run, w_run = _cpu() - t0, time.perf_counter() - w0
        d = pl.result_dict(run, command=["fold_speed"])
    json.dump({"run": t_run, "wall": w_run, "folds": fold_cpu[0], "fold_iters": fold_iters,
               "full_iters": full_iters, "result": d, "fold_results": folds}, out.open("w"), default=float)


def fold_distance(folds: list[dict], ref: list[dict]) -> tuple[float, float, float, int]:
    """How far each fold's result is from the reference's (the fixed point): the largest and the median over folds
    of the largest tangent component of (X, Y) in the reference's sigmas, the largest relative difference of a
    noise scale, and the folds that did not converge."""
    from handeyecal.se3 import invert, se3_log

    z, ds = [], []
    for a, b in zip(folds, ref, strict=True):
        e = np.concatenate([se3_log(np.array(a[k]) @ invert(np.array(b[k]))) for k in ("X", "Y")])
        z.append(float(np.max(np.abs(e) / np.array(b["sd"]))))
        ds.append(float(np.max(np.abs(np.array(a["scales"]) / np.array(b["scales"]) - 1.0))))
    return max(z, default=np.nan), float(np.median(z)) if z else np.nan, max(ds, default=np.nan), sum(
        not a["converged"] for a in folds)


def _leaves(node, path=""):
    if isinstance(node, dict):
        for k, v in node.items():
            if k in SKIP_KEYS:
                continue
            yield from _leaves(v, f"{path}.{k}" if path else str(k))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            yield from _leaves(v, f"{path}[{i}]")
    else:
        yield path, node


def compare(a: dict, b: dict) -> tuple[float, str, list[str]]:
    """Largest relative difference of the numbers of two result dictionaries, its key, and keys that differ in
    kind (a string, a bool, a missing entry)."""
    la, lb = dict(_leaves(a)), dict(_leaves(b))
    worst, where, other = 0.0, "", []
    for k in sorted(set(la) | set(lb)):
        x, y = la.get(k, "<missing>"), lb.get(k, "<missing>")
        if isinstance(x, bool) or isinstance(y, bool) or not isinstance(x, int | float) or not isinstance(
                y, int | float):
            if x != y:
                other.append(f"{k}: {x!r} -> {y!r}")
            continue
        if x == y or (np.isnan(x) and np.isnan(y)):
            continue
        rel = abs(x - y) / max(abs(x), abs(y))
        if rel > worst:
            worst, where = rel, k
    return worst, where, other


def key_figures(d: dict) -> dict[str, float | str]:
    """The figures a user reads: X's sigmas, the noise scales, the jackknife factor, the held-out errors, the
    verdict (``result.json`` paths)."""
    out: dict[str, float | str] = {}
    unc = d.get("uncertainty") or {}
    name = d["frames"]["X"] if isinstance(d.get("frames"), dict) and "X" in d["frames"] else None
    xs = unc.get(name) if name else next((v for k, v in unc.items() if k.startswith("T_") and isinstance(v, dict)),
                                         None)
    if xs:
        out["sigma_rot_deg"] = float(np.linalg.norm(xs["sigma_rotation_deg"]))
        out["sigma_trans_mm"] = float(np.linalg.norm(xs["sigma_translation_mm"]))
    noise = d.get("refinement", {}).get("noise", {})
    for k in ("sigma_px", "sigma_robot_rotation_deg", "sigma_robot_translation_mm"):
        if noise.get(k) is not None:
            out[k] = float(noise[k])
    if unc.get("model_error_factor") is not None:
        out["jackknife_factor"] = float(unc["model_error_factor"])
    loo = d.get("validation", {}).get("loo", {})
    px = [v for v in loo.get("reprojection_rms_px") or [] if v is not None]
    if px:
        out["loo_mean_px"] = float(np.mean(px))
    for k in ("median_translation_mm", "median_rotation_deg"):
        if loo.get("summary", {}).get(k) is not None:
            out["loo_" + k] = float(loo["summary"][k])
    out["verdict"] = str(d.get("verdict", {}).get("level"))
    out["converged"] = str(d.get("refinement", {}).get("converged"))
    return out


def x_sigma(a: dict, b: dict) -> float:
    """Largest component of X's tangent difference (b relative to a) over the reported sigma of a."""
    from handeyecal.se3 import invert, se3_log

    Xa = np.array(a["hand_eye"]["matrix"]) if "matrix" in a["hand_eye"] else None
    Xb = np.array(b["hand_eye"]["matrix"]) if "matrix" in b["hand_eye"] else None
    if Xa is None or Xb is None:
        return float("nan")
    e = se3_log(Xb @ invert(Xa))
    s = np.sqrt(np.diag(np.array(a["uncertainty"]["cov"]))[:6])
    return float(np.max(np.abs(e) / s))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--base", type=Path, required=False, help="a checkout of the code to compare with")
    p.add_argument("--datasets", nargs="+", default=list(DATASETS))
    p.add_argument("--repeat", type=int, default=2)
    p.add_argument("--reference", action="store_true",
                   help="also run this code's folds to a tolerance 1e-3 times the default's and print how far each "
                        "code's folds stop from those fixed points")
    p.add_argument("--worker", nargs=3, metavar=("NAME", "CACHE", "OUT"), help=argparse.SUPPRESS)
    p.add_argument("--tight", action="store_true", help=argparse.SUPPRESS)
    a = p.parse_args(argv)
    if a.worker:
        worker(a.worker[0], Path(a.worker[1]), Path(a.worker[2]), a.tight)
        return 0
    codes = {"this": REPO / "src"}
    if a.base is not None:
        codes = {"base": a.base.resolve() / "src", **codes}
    env0 = dict(os.environ, OPENBLAS_NUM_THREADS="1")
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for name in a.datasets:
            root = DATASETS_DIR / DATASETS[name][0]
            if not root.is_dir():
                print(f"{name}: dataset not found at {root}, skipped")
                continue
            cache = Path(tmp) / f"cache_{name}"
            out: dict[str, list[dict]] = {c: [] for c in codes}
            for r in range(a.repeat + 1):  # the first round fills the detection cache and is not counted
                for code, src in codes.items():
                    f = Path(tmp) / f"{name}_{code}.json"
                    subprocess.run([sys.executable, __file__, "--worker", name, str(cache), str(f)], check=True,
                                   env=dict(env0, PYTHONPATH=str(src)), cwd=tmp)
                    if r > 0:
                        out[code].append(json.loads(f.read_text()))
            if a.reference:
                f = Path(tmp) / f"{name}_reference.json"
                subprocess.run([sys.executable, __file__, "--worker", name, str(cache), str(f), "--tight"],
                               check=True, env=dict(env0, PYTHONPATH=str(REPO / "src")), cwd=tmp)
                ref = json.loads(f.read_text())["fold_results"]
            med = {c: {k: float(np.median([o[k] for o in v])) for k in ("run", "folds", "wall")}
                   for c, v in out.items()}
            it = {c: (float(np.mean(v[-1]["fold_iters"])) if v[-1]["fold_iters"] else float("nan"),
                      max(v[-1]["fold_iters"], default=0), v[-1]["full_iters"]) for c, v in out.items()}
            row = {"name": name, "med": med, "it": it}
            if a.reference:
                row["ref"] = {c: fold_distance(v[-1]["fold_results"], ref) for c, v in out.items()}
            if "base" in out:
                row["cmp"] = compare(out["base"][-1]["result"], out["this"][-1]["result"])
                row["xsig"] = x_sigma(out["base"][-1]["result"], out["this"][-1]["result"])
                row["keys"] = (key_figures(out["base"][-1]["result"]), key_figures(out["this"][-1]["result"]))
            rows.append(row)
            _print_row(row)
    return 0


def _print_row(row: dict) -> None:
    name, med, it = row["name"], row["med"], row["it"]
    line = [f"{name:22s}"]
    for c in med:
        line.append(f"{c}: run {med[c]['run']:6.2f} s cpu (wall {med[c]['wall']:5.2f}), folds {med[c]['folds']:5.2f} "
                    f"s cpu; iterations per fold mean {it[c][0]:4.1f} max {it[c][1]:3d}, full fit {it[c][2]}")
    if "base" in med:
        line.append(f"ratio base/this: run {med['base']['run'] / med['this']['run']:.2f}x, folds "
                    f"{med['base']['folds'] / max(med['this']['folds'], 1e-9):.2f}x")
        worst, where, other = row["cmp"]
        line.append(f"result.json: max rel diff {worst:.2e} at {where or '-'}; X diff {row['xsig']:.2e} sigma"
                    + (f"; {len(other)} non-numeric differences: " + "; ".join(other[:5]) if other else ""))
    if "ref" in row:
        line.append("folds from their fixed points (X, Y in sigmas: max, median; noise scales: max relative; not "
                    "converged): " + "; ".join(f"{c} {z:.1e}, {zm:.1e}; {ds:.1e}; {nc}"
                                                for c, (z, zm, ds, nc) in row["ref"].items()))
    if "keys" in row:
        ka, kb = row["keys"]
        parts = []
        for k in ka:
            a, b = ka[k], kb.get(k)
            if isinstance(a, str) or isinstance(b, str):
                parts.append(f"{k} {a}" + ("" if a == b else f" -> {b}"))
            else:
                parts.append(f"{k} {a:.6g} ({(b - a) / abs(a) if a else b - a:+.1e})")
        line.append("key figures (base, relative change): " + ", ".join(parts))
    print("\n    ".join(line), flush=True)


if __name__ == "__main__":
    raise SystemExit(main())
