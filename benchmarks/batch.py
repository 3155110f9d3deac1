"""Benchmark: ``handeyecal batch`` of N datasets against N serial ``handeyecal calibrate`` runs, same machine, same run.

Usage::

    python benchmarks/batch.py                       # 4 simulated datasets of 10 views, 640 x 480, 2 workers
    python benchmarks/batch.py --datasets 8 --views 14 --workers 4

It simulates the datasets (``handeyecal simulate``, seeds 1..N, no failures) into a temporary folder, then times,
each as fresh processes as a user would run them:

- serial: ``handeyecal calibrate CONFIG --out ... --workers 1`` once per dataset, one after the other;
- batch: ``handeyecal batch CONFIG... --out ... --workers W`` (a local Dask cluster of W worker processes).

It prints the wall time and the CPU time (user + system, children included) of each, and checks that every
dataset's X is the same in both (largest element difference). On a machine whose cores are busy with other work the
batch cannot be faster than the cores it gets; the CPU time shows its own overhead (the Dask scheduler and worker
processes).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def _timed(cmd: list[str]) -> tuple[float, float]:
    """Run a command; its wall time and the CPU time of the children it started (s)."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    subprocess.run(cmd, check=False, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def main() -> int:
    """Run the benchmark; returns the exit code."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--datasets", type=int, default=4, help="number of datasets (default: %(default)s)")
    ap.add_argument("--views", type=int, default=10, help="views per dataset (default: %(default)s)")
    ap.add_argument("--workers", type=int, default=2, help="batch worker processes (default: %(default)s)")
    args = ap.parse_args()
    hec = [sys.executable, "-m", "handeyecal"]
    with tempfile.TemporaryDirectory(prefix="handeyecal-batch-bench-") as tmp:
        root = Path(tmp)
        configs = []
        for i in range(1, args.datasets + 1):
            subprocess.run([*hec, "simulate", "--out", str(root / f"cell{i}"), "--views", str(args.views),
                            "--width", "640", "--height", "480", "--seed", str(i), "--failures", "0"],
                           check=True, stdout=subprocess.DEVNULL)
            configs.append(str(root / f"cell{i}" / "config.yaml"))
        wall_s = cpu_s = 0.0
        for c in configs:
            w, u = _timed([*hec, "calibrate", c, "--out", str(root / "serial" / Path(c).parent.name), "--quiet",
                           "--workers", "1"])
            wall_s, cpu_s = wall_s + w, cpu_s + u
        wall_b, cpu_b = _timed([*hec, "batch", *configs, "--out", str(root / "batch"), "--workers",
                                str(args.workers), "--quiet"])
        diff = 0.0
        for c in configs:
            name = Path(c).parent.name
            a = json.loads((root / "serial" / name / "result.json").read_text())["hand_eye"]["matrix"]
            b = json.loads((root / "batch" / name / "result.json").read_text())["hand_eye"]["matrix"]
            diff = max(diff, float(np.abs(np.array(a) - np.array(b)).max()))
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"{args.datasets} datasets of {args.views} views (640 x 480), {os.cpu_count()} cores, load {load:.1f}")
    print(f"  serial calibrate x{args.datasets}: wall {wall_s:6.1f} s, CPU {cpu_s:6.1f} s")
    print(f"  batch --workers {args.workers}:     wall {wall_b:6.1f} s, CPU {cpu_b:6.1f} s  "
          f"(speed-up {wall_s / wall_b:.2f}x)")
    print(f"  X, batch vs serial: largest element difference {diff:.1e}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
