"""Batch runs: calibrate many datasets (robot cells, nightly re-calibrations, parameter sweeps) on Dask workers.

``handeyecal batch CONFIG... --out DIR`` runs each config exactly as ``handeyecal calibrate CONFIG --out
DIR/<name>`` would (:func:`handeyecal.pipeline.run_calibration` then :func:`handeyecal.pipeline.write_outputs`), one
dataset per task on a :mod:`dask.distributed` cluster: local worker processes by default, or the scheduler at
``--scheduler ADDRESS``. A dataset that fails is a row with its error; the others go on. Then it writes:

- ``DIR/summary.csv`` and ``DIR/summary.json``: one row per config (:data:`SUMMARY_COLUMNS`): verdict, the hand-eye
  transform X (translation in metres, quaternion w x y z), its one-sigma per axis (rotation deg, translation mm, in
  the left-perturbation tangent of ``docs/conventions.md``), the median held-out (leave-one-view-out) error, views
  used, seconds, the error message of a failed dataset and, with a previous batch, the drift of X.
  ``summary.json`` also has each X as a 4x4 matrix and its 6x6 covariance, which is what a later ``--previous``
  reads.
- ``DIR/index.html``: one self-contained page (no network) with the table, verdict colours and a link to each
  dataset's ``report.html``.

Drift (``--previous DIR``): for each dataset whose name is in the previous batch's ``summary.json``, the move
``xi = log(X_now @ inv(X_prev))`` (rotation first, radians and metres, the left tangent the covariances use), its
rotation angle (deg) and translation (mm), and its squared Mahalanobis distance ``d2 = xi' (C_prev + C_now)^-1 xi``
with both runs' 6x6 covariances of X. Under no change ``d2`` is chi-square with 6 degrees of freedom; the drift is
reported as the equivalent Gaussian sigma ``z`` (the two-sided normal deviate with the same tail probability, so
``z = 3`` means that chance alone moves X this far with probability 0.27 %, whatever the dimension), and flagged
when ``z`` exceeds the threshold (default 3).

Workers must see the config files, the images and ``DIR`` under the same paths as the client (a shared file
system); paths are made absolute before they are sent.
"""

from __future__ import annotations

import csv
import datetime as _dt
import html
import io
import json
import math
import os
import re
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ._version import __version__
from .errors import UsageError

__all__ = [
    "DEFAULT_DRIFT_SIGMA",
    "EXIT_DRIFT",
    "SUMMARY_COLUMNS",
    "BatchResult",
    "calibrate_one",
    "dataset_names",
    "drift_between",
    "index_html",
    "run_batch",
]

#: Exit code of a batch in which every dataset succeeded with a usable verdict but some X drifted beyond the
#: threshold (``--previous``). A failed dataset or a "do not use" verdict takes precedence (exit code 3).
EXIT_DRIFT = 4

#: Default drift threshold, in equivalent Gaussian sigmas (see the module docstring).
DEFAULT_DRIFT_SIGMA = 3.0

#: Columns of ``summary.csv``, in order (``summary.json`` rows have the same keys plus ``matrix`` and ``cov``).
SUMMARY_COLUMNS: tuple[str, ...] = (
    "name", "config", "status", "verdict", "error", "output_dir", "report", "setup", "hand_eye",
    "tx_m", "ty_m", "tz_m", "qw", "qx", "qy", "qz",
    "sigma_rx_deg", "sigma_ry_deg", "sigma_rz_deg", "sigma_tx_mm", "sigma_ty_mm", "sigma_tz_mm",
    "heldout_median_mm", "heldout_median_deg", "n_used", "n_views", "seconds",
    "drift", "drift_rotation_deg", "drift_translation_mm", "drift_sigma", "drift_mahalanobis2",
)

_SUMMARY_JSON = "summary.json"
_SUMMARY_CSV = "summary.csv"
_INDEX = "index.html"

# config file stems that say nothing about the dataset: the folder names it instead
_GENERIC_STEMS = {"config", "dataset", "handeyecal", "calibration", "calib", "hand_eye", "handeye"}


# ----------------------------------------------------------------------------------------------------------------
# names
# ----------------------------------------------------------------------------------------------------------------
def _clean(name: str) -> str:
    """A name safe as a folder name: letters, digits, ``.-_``; anything else becomes ``_``."""
    s = re.sub(r"[^A-Za-z0-9._-]+", "_", name).strip("._") or "dataset"
    return s


def dataset_names(configs: Sequence[str | os.PathLike[str]]) -> list[str]:
    """A unique folder name for each config, stable for the same list (what ``--previous`` matches on).

    The name is the config file's stem, or its folder's name when the stem is generic (``cells/cell07/config.yaml``
    is ``cell07``, ``sweep/sigma_2.yaml`` is ``sigma_2``). Names that collide get their parent folders prepended
    (``siteA-cell07``, ``siteB-cell07``) until they differ, then a numeric suffix (``-2``, ``-3``) for any left.

    Parameters
    ----------
    configs : sequence of path-like

    Returns
    -------
    list of str
        One name per config, in order.
    """
    paths = [Path(os.path.normpath(os.path.abspath(c))) for c in configs]

    def parts(p: Path) -> list[str]:
        # the name's components from the most specific: stem (unless generic), then the folders upwards
        folders = [f for f in p.parent.parts if f not in ("/", "\\") and not f.endswith(":\\")][::-1]
        return ([] if p.stem.lower() in _GENERIC_STEMS else [p.stem]) + folders

    comps = [parts(p) or ["dataset"] for p in paths]
    depth = [1] * len(paths)
    names = [_clean("-".join(c[: depth[i]][::-1])) for i, c in enumerate(comps)]
    for _ in range(max(len(c) for c in comps) if comps else 0):
        groups: dict[str, list[int]] = {}
        for i, n in enumerate(names):
            groups.setdefault(n.lower(), []).append(i)
        # a clash of different paths takes a parent folder more; the same config twice is left to the suffix
        clash = [i for g in groups.values() if len({tuple(comps[j]) for j in g}) > 1
                 for i in g if depth[i] < len(comps[i])]
        if not clash:
            break
        for i in clash:
            depth[i] += 1
            names[i] = _clean("-".join(comps[i][: depth[i]][::-1]))
    seen: dict[str, int] = {}
    out = []
    for n in names:
        k = seen.get(n.lower(), 0) + 1
        seen[n.lower()] = k
        out.append(n if k == 1 else f"{n}-{k}")
    return out


# ----------------------------------------------------------------------------------------------------------------
# one dataset (runs on a worker)
# ----------------------------------------------------------------------------------------------------------------
def _empty_row(name: str, config: str) -> dict[str, Any]:
    row: dict[str, Any] = dict.fromkeys(SUMMARY_COLUMNS)
    row.update(name=name, config=config, status="error", error="", matrix=None, cov=None)
    return row


def _row_from_result(row: dict[str, Any], data: dict[str, Any], out_root: Path) -> None:
    """Fill a summary row from a ``result.json`` dictionary (in place)."""
    he = data["hand_eye"]
    out_dir = Path(data["provenance"]["output_dir"])
    row.update(status="ok", verdict=(data.get("verdict") or {}).get("level"), setup=data["setup"],
               hand_eye=he["name"], n_used=data["n_used"], n_views=data["n_views"])
    row["output_dir"] = os.path.relpath(out_dir, out_root)
    report = out_dir / "report.html"
    row["report"] = os.path.relpath(report, out_root) if report.is_file() else None
    row["tx_m"], row["ty_m"], row["tz_m"] = he["translation_m"]
    row["qw"], row["qx"], row["qy"], row["qz"] = he["quaternion_wxyz"]
    row["matrix"] = he["matrix"]
    unc = data.get("uncertainty") or {}
    sig = unc.get(he["name"]) or {}
    if sig:
        row["sigma_rx_deg"], row["sigma_ry_deg"], row["sigma_rz_deg"] = sig["sigma_rotation_deg"]
        row["sigma_tx_mm"], row["sigma_ty_mm"], row["sigma_tz_mm"] = sig["sigma_translation_mm"]
    cov = unc.get("cov")
    row["cov"] = None if cov is None else np.asarray(cov, dtype=float)[:6, :6].tolist()
    loo = ((data.get("validation") or {}).get("loo") or {}).get("summary") or {}
    row["heldout_median_mm"] = loo.get("median_center_mm")
    row["heldout_median_deg"] = loo.get("median_rotation_deg")


def calibrate_one(config: str, out_dir: str, name: str, *, out_root: str, report: bool = True,
                  command: Sequence[str] | None = None, force: bool = False) -> dict[str, Any]:
    """Calibrate one dataset as ``handeyecal calibrate CONFIG --out OUT_DIR`` does; never raises for its data.

    Parameters
    ----------
    config : str
        Absolute path of the dataset config YAML.
    out_dir : str
        Absolute path of the dataset's output folder (``DIR/<name>``).
    name : str
        The dataset's name in the batch.
    out_root : str
        The batch's ``DIR``; the row's paths are relative to it.
    report : bool
        Write ``report.html``.
    command : sequence of str, optional
        The command line recorded in ``result.json``'s provenance.
    force : bool
        As ``calibrate --force`` (a "do not use" result replaces a previous usable one).

    Returns
    -------
    dict
        The summary row (:data:`SUMMARY_COLUMNS`, plus ``matrix`` and ``cov`` for ``summary.json``). A failed
        dataset has ``status == "error"`` and its one-line message in ``error`` (``internal error: ...`` for an
        exception that is not one of handeyecal's typed errors).
    """
    from .errors import HandEyeError
    from .io.config import load_config
    from .pipeline import run_calibration, write_outputs

    t0 = time.perf_counter()
    row = _empty_row(name, config)
    out = Path(out_dir)
    try:
        cfg = load_config(config)
        # one process per dataset: detection in this process (a Dask worker cannot start a process pool)
        run = run_calibration(cfg, cache_dir=out / "cache", progress=False, workers=1)
        data = write_outputs(run, out, command=command, report=report, force=force)
        _row_from_result(row, data, Path(out_root))
    except HandEyeError as exc:
        row["error"] = " ".join(str(exc).split())
    except Exception as exc:  # a bug must not stop the other datasets; it is reported as such
        row["error"] = f"internal error: {type(exc).__name__}: {' '.join(str(exc).split())}"
    row["seconds"] = round(time.perf_counter() - t0, 3)
    return row


# ----------------------------------------------------------------------------------------------------------------
# drift
# ----------------------------------------------------------------------------------------------------------------
def _gaussian_sigma(d2: float, dof: int) -> float:
    """The two-sided Gaussian deviate with the tail probability of ``d2`` under chi-square(``dof``)."""
    from scipy.special import chdtrc, ndtri

    p = float(chdtrc(dof, d2))
    if p <= 0.0:  # beyond double precision: the asymptotic deviate of the chi-square tail
        return math.sqrt(max(d2 - (dof - 2) * math.log(max(d2, 1.0)), 0.0))
    return max(0.0, float(-ndtri(p / 2.0)))  # never -0.0


def drift_between(X_prev: Any, cov_prev: Any, X_now: Any, cov_now: Any,
                  threshold: float = DEFAULT_DRIFT_SIGMA) -> dict[str, Any]:
    """How far X moved between two calibrations of the same cell, in millimetres, degrees and sigmas.

    Parameters
    ----------
    X_prev, X_now : array_like, shape (4, 4)
        The hand-eye transform of the previous and the current run (metres).
    cov_prev, cov_now : array_like, shape (6, 6), or None
        Their covariances in the left-perturbation tangent ``(omega [rad], v [m])``, rotation first
        (``result.json``'s ``uncertainty.cov[:6, :6]``). Without both, only the move is given.
    threshold : float
        Flag the move when its equivalent Gaussian sigma exceeds this.

    Returns
    -------
    dict
        ``drift_rotation_deg`` (angle of ``X_now @ inv(X_prev)``), ``drift_translation_mm`` (distance between the
        two translations), ``drift_mahalanobis2`` (``xi' (C_prev + C_now)^-1 xi``), ``drift_sigma`` (its equivalent
        Gaussian sigma under chi-square with 6 dof) and ``drift``: ``"DRIFT"`` beyond the threshold, ``"ok"``
        within it, ``"no covariance"`` when a covariance is missing.
    """
    from .se3 import invert, rotation_distance, se3_log

    A = np.asarray(X_prev, dtype=float)
    B = np.asarray(X_now, dtype=float)
    out: dict[str, Any] = {
        "drift_rotation_deg": float(np.rad2deg(rotation_distance(B, A))),
        "drift_translation_mm": float(np.linalg.norm(B[:3, 3] - A[:3, 3]) * 1e3),
        "drift_mahalanobis2": None,
        "drift_sigma": None,
        "drift": "no covariance",
    }
    if cov_prev is None or cov_now is None:
        return out
    xi = se3_log(B @ invert(A))
    C = np.asarray(cov_prev, dtype=float) + np.asarray(cov_now, dtype=float)
    d2 = float(xi @ np.linalg.lstsq(C, xi, rcond=1e-12)[0])
    z = _gaussian_sigma(d2, 6)
    out.update(drift_mahalanobis2=d2, drift_sigma=z, drift="DRIFT" if z > threshold else "ok")
    return out


def _read_previous(previous: Path) -> dict[str, dict[str, Any]]:
    """The rows of a previous batch's ``summary.json``, by name; a usage error when it is not one."""
    path = previous / _SUMMARY_JSON
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise UsageError(f"--previous {previous}: no {_SUMMARY_JSON} in it (expected the --out folder of an "
                         "earlier 'handeyecal batch')") from None
    except (OSError, ValueError) as exc:
        raise UsageError(f"--previous {path}: cannot be read as a batch summary: {exc}") from None
    rows = data.get("datasets") if isinstance(data, dict) else None
    if not isinstance(rows, list):
        raise UsageError(f"--previous {path}: expected a batch summary with a 'datasets' list, found "
                         f"{type(data).__name__} without one")
    return {r["name"]: r for r in rows if isinstance(r, dict) and "name" in r}


def _apply_drift(row: dict[str, Any], prev: dict[str, Any] | None, threshold: float) -> None:
    if row["status"] != "ok":
        return
    if prev is None:
        row["drift"] = "new"
        return
    if prev.get("status") != "ok" or prev.get("matrix") is None:
        row["drift"] = "previous failed"
        return
    if prev.get("setup") != row["setup"]:
        row["drift"] = f"setup changed ({prev.get('setup')} -> {row['setup']})"
        return
    row.update(drift_between(prev["matrix"], prev.get("cov"), row["matrix"], row.get("cov"), threshold))


# ----------------------------------------------------------------------------------------------------------------
# the batch
# ----------------------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class BatchResult:
    """What a batch produced.

    Attributes
    ----------
    rows : list of dict
        One summary row per config, in the order given.
    exit_code : int
        0 every dataset ok with verdict good or usable and no drift; 3 a dataset failed or has verdict
        "do not use"; :data:`EXIT_DRIFT` (4) otherwise when an X drifted beyond the threshold.
    out_dir : Path
    seconds : float
        Wall time of the batch.
    """

    rows: list[dict[str, Any]]
    exit_code: int
    out_dir: Path
    seconds: float

    def counts(self) -> dict[str, int]:
        """Datasets per outcome: ok, error, good, usable, do_not_use, drift."""
        c = {"datasets": len(self.rows), "ok": 0, "error": 0, "good": 0, "usable": 0, "do_not_use": 0, "drift": 0}
        for r in self.rows:
            c[r["status"]] += 1
            if r.get("verdict") in c:
                c[r["verdict"]] += 1
            c["drift"] += r.get("drift") == "DRIFT"
        return c


def _exit_code(rows: Sequence[dict[str, Any]]) -> int:
    if any(r["status"] != "ok" or r.get("verdict") == "do_not_use" for r in rows):
        return 3
    return EXIT_DRIFT if any(r.get("drift") == "DRIFT" for r in rows) else 0


class _Progress:
    """Progress of the batch on stderr: a rich bar on a terminal, one line per finished dataset when piped."""

    def __init__(self, total: int, enabled: bool) -> None:
        self.total, self.enabled, self.k = total, enabled, 0
        self.bar = None
        if enabled and sys.stderr.isatty():
            from rich.console import Console
            from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

            self.bar = Progress(TextColumn("handeyecal batch"), BarColumn(), MofNCompleteColumn(),
                                TimeElapsedColumn(), TextColumn("{task.description}"),
                                console=Console(file=sys.stderr), transient=False)
            self.task = self.bar.add_task("", total=total)
            self.bar.start()

    def line(self, text: str) -> None:
        if not self.enabled:
            return
        if self.bar is not None:
            self.bar.console.print(f"handeyecal: {text}", highlight=False, markup=False)
        else:
            print(f"handeyecal: {text}", file=sys.stderr, flush=True)

    def done(self, row: dict[str, Any]) -> None:
        self.k += 1
        what = f"{row['verdict'] or 'no verdict'}" if row["status"] == "ok" else "FAILED"
        text = f"{self.k}/{self.total} {row['name']}: {what} ({row['seconds']:.1f} s)"
        if self.bar is not None:
            self.bar.console.print(f"  {text}", highlight=False, markup=False)
            self.bar.update(self.task, advance=1, description=row["name"])
        elif self.enabled:
            print(f"handeyecal: {text}", file=sys.stderr, flush=True)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.stop()


def _client(scheduler: str | None, workers: int, processes: bool) -> tuple[Any, Any]:
    """A dask.distributed client: on the scheduler at ``scheduler``, else on a new local cluster."""
    import logging

    from distributed import Client, LocalCluster

    if scheduler:
        try:
            return Client(scheduler, timeout="15s"), None
        except (OSError, TimeoutError, ValueError) as exc:
            raise UsageError(f"--scheduler {scheduler}: cannot connect to a Dask scheduler there: "
                             f"{' '.join(str(exc).split())}") from None
    cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=processes, dashboard_address=None,
                           silence_logs=logging.ERROR)
    return Client(cluster), cluster


def run_batch(
    configs: Sequence[str | os.PathLike[str]],
    out_dir: str | os.PathLike[str],
    *,
    workers: int | None = None,
    scheduler: str | None = None,
    previous: str | os.PathLike[str] | None = None,
    drift_threshold: float = DEFAULT_DRIFT_SIGMA,
    report: bool = True,
    force: bool = False,
    progress: bool = True,
    command: Sequence[str] | None = None,
    processes: bool = True,
    on_row: Callable[[dict[str, Any]], None] | None = None,
) -> BatchResult:
    """Calibrate every config on Dask workers and write the summary and the index page.

    Parameters
    ----------
    configs : sequence of path-like
        Dataset config YAML files. Each is calibrated into ``out_dir/<name>`` (:func:`dataset_names`).
    out_dir : path-like
        The batch's output folder (created).
    workers : int, optional
        Local worker processes (default: one per core, at most one per dataset). Ignored with ``scheduler``.
    scheduler : str, optional
        Address of a running Dask scheduler (``tcp://host:8786``); its workers run the datasets.
    previous : path-like, optional
        The ``out_dir`` of an earlier batch: each dataset's X is compared with the one of the same name there.
    drift_threshold : float
        Drift alert threshold, equivalent Gaussian sigmas.
    report, force : bool
        As ``calibrate --no-report`` (negated) and ``calibrate --force``.
    progress : bool
        Progress on stderr.
    command : sequence of str, optional
        The command line, for the provenance.
    processes : bool
        Local cluster of processes (default) or of threads.
    on_row : callable, optional
        Called with each row as its dataset finishes.

    Returns
    -------
    BatchResult

    Raises
    ------
    UsageError
        No configs, a bad option, an unreadable ``previous``, an unreachable scheduler, ``out_dir`` a file.

    Notes
    -----
    The local cluster starts its worker processes with ``spawn``: a script that calls this function must do so
    under ``if __name__ == "__main__":``. Each dataset runs with ``workers=1`` (detection in the worker process)
    and without progress output of its own.
    """
    from .io.atomic import atomic_write_text

    t0 = time.perf_counter()
    if not configs:
        raise UsageError("batch: expected at least one CONFIG, found none")
    if workers is not None and workers < 1:
        raise UsageError(f"--workers: expected a positive integer, found {workers}")
    if not (drift_threshold > 0 and math.isfinite(drift_threshold)):
        raise UsageError(f"--drift-sigma: expected a positive number, found {drift_threshold}")
    out = Path(os.path.normpath(os.path.abspath(out_dir)))
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out {out_dir}: expected a folder, found a file")
    try:
        import distributed  # noqa: F401
    except ImportError:
        raise UsageError("batch: needs dask.distributed, which is not installed; install it with "
                         "pip install 'handeyecal[batch]' (or: pip install dask distributed)") from None
    prev_rows = _read_previous(Path(previous)) if previous is not None else None
    paths = [os.path.normpath(os.path.abspath(c)) for c in configs]
    names = dataset_names(paths)
    cmd = list(command) if command is not None else ["handeyecal", "batch", *map(str, configs)]
    n_workers = min(workers or os.cpu_count() or 1, len(paths))

    rows: dict[int, dict[str, Any]] = {}
    client, cluster = _client(scheduler, n_workers, processes)
    prog = _Progress(len(paths), progress)
    try:
        out.mkdir(parents=True, exist_ok=True)
        if scheduler:
            n_remote = len(client.scheduler_info().get("workers", {}))
            where = f"the Dask scheduler at {scheduler} ({n_remote} worker{'s' if n_remote != 1 else ''} now)"
        else:
            kind = (("process", "processes") if processes else ("thread", "threads"))[n_workers != 1]
            where = f"{n_workers} local worker {kind}"
        prog.line(f"calibrating {len(paths)} dataset{'s' if len(paths) != 1 else ''} on {where}")
        from distributed import as_completed

        futures = {
            client.submit(calibrate_one, p, str(out / n), n, out_root=str(out), report=report, command=cmd,
                          force=force, key=f"handeyecal-batch-{i}-{n}-{os.getpid()}-{time.time_ns()}", pure=False,
                          retries=0): i
            for i, (p, n) in enumerate(zip(paths, names, strict=True))
        }
        for fut in as_completed(futures):
            i = futures[fut]
            try:
                row = fut.result()
            except Exception as exc:  # the worker died (killed, out of memory): that dataset failed, not the batch
                row = _empty_row(names[i], paths[i])
                hint = "; is handeyecal installed on the Dask workers?" if isinstance(exc, ImportError) else ""
                row["error"] = f"worker failed: {type(exc).__name__}: {' '.join(str(exc).split())}{hint}"
            if prev_rows is not None:
                _apply_drift(row, prev_rows.get(row["name"]), drift_threshold)
            rows[i] = row
            prog.done(row)
            if on_row is not None:
                on_row(row)
    finally:
        prog.close()
        client.close()
        if cluster is not None:
            cluster.close()
    ordered = [rows[i] for i in range(len(paths))]
    result = BatchResult(ordered, _exit_code(ordered), out, time.perf_counter() - t0)
    meta = {
        "format": "handeyecal batch summary 1",
        "version": __version__,
        "command": " ".join(cmd),
        "created": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "out_dir": str(out),
        "scheduler": scheduler,
        "workers": None if scheduler else n_workers,
        "seconds": round(result.seconds, 3),
        "previous": None if previous is None else os.path.normpath(os.path.abspath(previous)),
        "drift_threshold_sigma": drift_threshold,
        "drift_method": "xi = log(X_now inv(X_prev)) (left tangent, rotation first); d2 = xi' (C_prev + C_now)^-1 "
                        "xi; drift_sigma = two-sided Gaussian deviate of the chi-square(6) tail probability of d2",
        "counts": result.counts(),
        "exit_code": result.exit_code,
        "columns": list(SUMMARY_COLUMNS),
        "datasets": ordered,
    }
    atomic_write_text(out / _SUMMARY_JSON, json.dumps(meta, indent=2) + "\n")
    atomic_write_text(out / _SUMMARY_CSV, summary_csv(ordered))
    atomic_write_text(out / _INDEX, index_html(ordered, meta))
    return result


def summary_csv(rows: Sequence[dict[str, Any]]) -> str:
    """The rows as CSV text (:data:`SUMMARY_COLUMNS`; empty cells for missing values, floats in full)."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(SUMMARY_COLUMNS)
    for r in rows:
        w.writerow(["" if r.get(c) is None else repr(r[c]) if isinstance(r[c], float) else r[c]
                    for c in SUMMARY_COLUMNS])
    return buf.getvalue()


# ----------------------------------------------------------------------------------------------------------------
# the index page
# ----------------------------------------------------------------------------------------------------------------
_INDEX_CSS = """
.grid td.err{color:var(--bad);overflow-wrap:anywhere}
main{max-width:1600px}
.grid td.name{font-weight:600;white-space:nowrap}
.grid td.name div{font-weight:normal}
"""


def _e(x: Any) -> str:
    return html.escape("" if x is None else str(x), quote=True)


def _n(x: Any, digits: int) -> str:
    return "—" if x is None else f"{float(x):.{digits}f}"


def index_html(rows: Sequence[dict[str, Any]], meta: dict[str, Any]) -> str:
    """The batch's ``index.html``: one self-contained page (inline CSS, no script, no network).

    Parameters
    ----------
    rows : sequence of dict
        Summary rows.
    meta : dict
        ``summary.json``'s header (counts, command, created, previous, drift threshold).

    Returns
    -------
    str
    """
    from .report.html import _CSS

    badge = {"good": "ok", "usable": "warn", "do_not_use": "bad"}
    c = meta["counts"]
    chips = [f'<span class="chip">{c["datasets"]} datasets</span>',
             f'<span class="chip ok">{c["good"]} good</span>',
             f'<span class="chip warn">{c["usable"]} usable</span>',
             f'<span class="chip bad">{c["do_not_use"]} do not use</span>',
             f'<span class="chip bad">{c["error"]} failed</span>']
    if meta.get("previous"):
        chips.append(f'<span class="chip {"bad" if c["drift"] else "ok"}">{c["drift"]} drifted</span>')
    drift_cols = bool(meta.get("previous"))
    head = ["dataset", "verdict", "X translation [m]", "X quaternion w x y z", "1σ rotation [deg]",
            "1σ translation [mm]", "held-out median", "views used", "time [s]"]
    if drift_cols:
        head += ["drift", "moved", "σ"]
    body = []
    for r in rows:
        name = _e(r["name"])
        link = f'<a href="{_e(r["report"])}">{name}</a>' if r.get("report") else name
        cfg = f'<div class="muted small">{_e(r["config"])}</div>'
        if r["status"] != "ok":  # the error takes the row's width
            body.append(f'<tr class="failed"><td class="name">{link}{cfg}</td><td><span class="badge bad">failed'
                        f'</span></td><td class="err" colspan="{len(head) - 2}">{_e(r.get("error"))}</td></tr>')
            continue
        lvl = r.get("verdict")
        verdict = f'<span class="badge {badge.get(lvl, "info")}">{_e((lvl or "none").replace("_", " "))}</span>'
        t = [r.get(k) for k in ("tx_m", "ty_m", "tz_m")]
        q = [r.get(k) for k in ("qw", "qx", "qy", "qz")]
        sr = [r.get(k) for k in ("sigma_rx_deg", "sigma_ry_deg", "sigma_rz_deg")]
        st = [r.get(k) for k in ("sigma_tx_mm", "sigma_ty_mm", "sigma_tz_mm")]
        ho = "—" if r.get("heldout_median_mm") is None else \
            f'{_n(r["heldout_median_mm"], 2)} mm, {_n(r.get("heldout_median_deg"), 3)} deg'
        used = "—" if r.get("n_views") is None else f'{r["n_used"]}/{r["n_views"]}'
        cells = [f'<td class="name">{link}{cfg}</td>', f"<td>{verdict}</td>",
                 f'<td class="num">{" ".join(_n(v, 5) for v in t) if t[0] is not None else "—"}</td>',
                 f'<td class="num">{" ".join(_n(v, 6) for v in q) if q[0] is not None else "—"}</td>',
                 f'<td class="num">{" ".join(_n(v, 3) for v in sr) if sr[0] is not None else "—"}</td>',
                 f'<td class="num">{" ".join(_n(v, 2) for v in st) if st[0] is not None else "—"}</td>',
                 f'<td class="num">{ho}</td>', f'<td class="num">{used}</td>',
                 f'<td class="num">{_n(r.get("seconds"), 1)}</td>']
        if drift_cols:
            d = r.get("drift")
            cls = "bad" if d == "DRIFT" else "ok" if d == "ok" else "info"
            moved = "—" if r.get("drift_rotation_deg") is None else \
                f'{_n(r["drift_rotation_deg"], 3)} deg, {_n(r["drift_translation_mm"], 2)} mm'
            mark = "" if d is None else f'<span class="badge {cls}">{_e(d)}</span>'
            cells += [f"<td>{mark}</td>", f'<td class="num">{moved}</td>',
                      f'<td class="num">{_n(r.get("drift_sigma"), 1)}</td>']
        body.append("<tr>" + "".join(cells) + "</tr>")
    drift_note = ""
    if drift_cols:
        drift_note = (f'<p class="small muted">Drift against {_e(meta["previous"])}: the move of X since then '
                      "(rotation angle, translation) and its size in σ from both runs' covariances (the Gaussian "
                      f"σ with the same chance as the 6-dof Mahalanobis distance); flagged beyond "
                      f'{_e(meta["drift_threshold_sigma"])} σ.</p>')
    exit_note = {0: "all datasets ok", 3: "a dataset failed or is 'do not use'", EXIT_DRIFT: "drift beyond the "
                 "threshold"}.get(meta["exit_code"], "")
    title = f"handeyecal batch: {c['datasets']} datasets"
    return (
        "<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
        "<meta http-equiv=\"Content-Security-Policy\" content=\"default-src 'none'; style-src 'unsafe-inline'\">"
        '<meta name="viewport" content="width=device-width, initial-scale=1">'
        f"<title>{_e(title)}</title><style>{_CSS}{_INDEX_CSS}</style></head>\n<body><main>\n"
        f"<h1>{_e(title)}</h1>"
        f'<p class="sub">{_e(meta["created"])} · {_e(meta["seconds"])} s · exit code {meta["exit_code"]} '
        f"({_e(exit_note)}) · <a href=\"summary.csv\">summary.csv</a> · <a href=\"summary.json\">summary.json</a></p>"
        f'<div class="chips">{"".join(chips)}</div>'
        "<h2>Datasets</h2>"
        '<p class="small muted">X is the hand-eye transform of each dataset (T_ee_cam eye-in-hand, T_base_cam '
        "eye-to-hand), translation in metres; 1σ per axis in the left-perturbation tangent; held-out: median "
        "leave-one-view-out prediction error. Each name links to its report.</p>"
        f"{drift_note}"
        '<div class="scroll"><table class="grid small"><thead><tr>'
        + "".join(f"<th>{_e(h)}</th>" for h in head)
        + "</tr></thead><tbody>\n" + "\n".join(body) + "\n</tbody></table></div>"
        f"<footer>Generated by handeyecal {_e(__version__)}: {_e(meta['command'])}. Self-contained page: no "
        "network access, no script.</footer>\n</main></body></html>\n"
    )
