"""Benchmark: peak memory and time of ``handeyecal calibrate`` on a large simulated dataset (issue 14, goal 3).

Goal: "1,000 images of 1280x960 in one run within 2 GB (the images are not all held at once)".

Usage::

    python benchmarks/memory.py                           # 1,000 views, rendered once into /tmp
    python benchmarks/memory.py --views 200 500 1000      # the scaling
    python benchmarks/memory.py --views 200 --data DIR    # reuse (or render into) DIR/views_200

For each view count it renders the dataset with the simulator (``handeyecal simulate --views N``, 1280 x 960, the
default chessboard, realistic noise; once: a folder that already holds ``config.yaml`` is reused) and runs, as
fresh processes, ``handeyecal calibrate CONFIG --out DIR`` without a detection cache (``--no-cache``: detection,
refinement, leave-one-out validation, checks, exports, thumbnails and the report) and then the re-run with the
cache the first run wrote. It prints for each run:

- wall and CPU seconds (user + system of the process and its children, from ``os.wait4``);
- peak RSS of the main process (``ru_maxrss`` of ``os.wait4``: the largest of the process and the children it
  waited for, which is what ``resource.getrusage(RUSAGE_CHILDREN)`` reports for one child);
- peak RSS of the whole process tree (the main process plus its detection workers, summed), sampled from ``/proc``
  every 50 ms with psutil: the memory the run needs at once.

and the goal's ratio: peak tree RSS / 2 GB (goal <= 1).

``--max-folds K`` bounds the time at large N: the leave-one-out validation refits the whole refinement once per
view (N folds of N views each, so its time grows as N^2), and with it only the first K folds are fitted, the others
recorded as failed folds (the run's verdict then says so; the memory is the same, as each fold is a refinement of
the same size, run one after the other and released). Without it every fold is fitted, as ``handeyecal calibrate``
does.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
GOAL_BYTES = 2 * 1024**3


def _env() -> dict[str, str]:
    return {**os.environ, "PYTHONPATH": os.pathsep.join([str(REPO / "src"), os.environ.get("PYTHONPATH", "")])}


def _tree_rss(pid: int) -> int:
    """Summed RSS of ``pid`` and its descendants, bytes (0 when it is gone)."""
    import psutil

    try:
        proc = psutil.Process(pid)
        procs = [proc, *proc.children(recursive=True)]
    except psutil.Error:
        return 0
    total = 0
    for p in procs:
        try:
            total += p.memory_info().rss
        except psutil.Error:
            pass
    return total


def run_measured(cmd: list[str]) -> dict[str, float]:
    """Run ``cmd`` to completion: wall s, CPU s (user + system, with children), peak RSS of the main process and
    of the process tree, bytes. Raises when it fails (exit 3, a "do not use" verdict, is a complete run)."""
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=_env())
    peak = [0]
    stop = threading.Event()

    def sample() -> None:
        while not stop.is_set():
            peak[0] = max(peak[0], _tree_rss(proc.pid))
            stop.wait(0.05)

    sampler = threading.Thread(target=sample, daemon=True)
    sampler.start()
    stderr = proc.stderr.read().decode(errors="replace") if proc.stderr else ""
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t0
    stop.set()
    sampler.join()
    proc.returncode = os.waitstatus_to_exitcode(status)
    if proc.returncode not in (0, 3):
        raise RuntimeError(f"{' '.join(cmd)} failed ({proc.returncode}): {stderr[-2000:]}")
    return {"wall": wall, "cpu": usage.ru_utime + usage.ru_stime, "maxrss": usage.ru_maxrss * 1024.0,
            "tree": float(peak[0])}


def render(folder: Path, views: int, seed: int) -> dict[str, float] | None:
    """Render the dataset into ``folder`` unless it is there already (then None)."""
    if (folder / "config.yaml").is_file():
        return None
    cmd = [sys.executable, "-m", "handeyecal", "simulate", "--out", str(folder), "--views", str(views),
           "--seed", str(seed), "--width", "1280", "--height", "960", "--overwrite"]
    return run_measured(cmd)


def _child_calibrate(argv: list[str], max_folds: int) -> int:
    """``handeyecal calibrate ARGV`` with only the first ``max_folds`` leave-one-out folds fitted."""
    from handeyecal import cli, pipeline
    from handeyecal.errors import DataError

    inner = pipeline._reprojection_fold_fit

    def capped(*args, **kwargs):
        fit = inner(*args, **kwargs)
        calls = [0]

        def fold_fit(keep):
            calls[0] += 1
            if calls[0] > max_folds:
                raise DataError(f"fold not fitted (benchmarks/memory.py --max-folds {max_folds})")
            return fit(keep)

        fold_fit.__name__ = getattr(fit, "__name__", "fold_fit")
        return fold_fit

    pipeline._reprojection_fold_fit = capped
    return cli.main(argv)


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["--child-calibrate"]:  # one capped run, in the measured child process
        return _child_calibrate(argv[2:], int(argv[1]))
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--views", type=int, nargs="+", default=[1000], help="view counts (default: %(default)s)")
    p.add_argument("--data", type=Path, default=Path(tempfile.gettempdir()) / "handeyecal-memory",
                   help="folder of the rendered datasets, reused between runs (default: %(default)s)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--workers", type=int, default=None, help="calibrate --workers (default: one per core)")
    p.add_argument("--max-folds", type=int, default=None, metavar="K",
                   help="fit only the first K leave-one-out folds (default: all, as handeyecal calibrate)")
    args = p.parse_args(argv)

    rows = []
    for n in args.views:
        folder = args.data / f"views_{n}"
        print(f"{n} views: {folder}", flush=True)
        r = render(folder, n, args.seed)
        if r is not None:
            print(f"  rendered in {r['wall']:.1f} s wall, {r['cpu']:.1f} s CPU, peak RSS {r['maxrss'] / 2**20:.0f} MB",
                  flush=True)
        out = args.data / f"out_{n}"
        head = ([sys.executable, "-m", "handeyecal"] if args.max_folds is None
                else [sys.executable, str(Path(__file__).resolve()), "--child-calibrate", str(args.max_folds)])
        cmd = [*head, "calibrate", str(folder / "config.yaml"), "--out", str(out), "--quiet", "--force"]
        if args.workers is not None:
            cmd += ["--workers", str(args.workers)]
        fresh = run_measured([*cmd, "--no-cache"])
        print(f"  calibrate: {fresh['wall']:.1f} s wall", flush=True)
        cached = run_measured(cmd)
        print(f"  cached re-run: {cached['wall']:.1f} s wall", flush=True)
        rows.append((n, fresh, cached))

    print()
    folds = "all leave-one-out folds" if args.max_folds is None else f"only {args.max_folds} leave-one-out folds"
    print(f"handeyecal calibrate on simulated 1280 x 960 chessboard datasets, fresh processes, {folds}; RSS in MB "
          "(main: ru_maxrss; tree: main + detection workers, sampled); goal: tree peak <= 2048 MB.")
    head = f"{'views':>6} | {'run':<9} | {'wall s':>7} {'CPU s':>7} | {'main MB':>8} {'tree MB':>8} {'/ 2 GB':>6}"
    print(head)
    print("-" * len(head))
    for n, fresh, cached in rows:
        for name, r in (("no cache", fresh), ("cached", cached)):
            print(f"{n:>6} | {name:<9} | {r['wall']:>7.1f} {r['cpu']:>7.1f} | {r['maxrss'] / 2**20:>8.0f} "
                  f"{r['tree'] / 2**20:>8.0f} {r['tree'] / GOAL_BYTES:>6.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
