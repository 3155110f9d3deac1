"""Detect a target in many image files, on all cores, with a progress bar and an on-disk cache."""

from __future__ import annotations

import dataclasses
import multiprocessing
import os
import time
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from contextlib import contextmanager

import cv2
import numpy as np

from ..camera import CameraModel
from ..errors import InvalidInputError
from ..targets import TAG_TYPES, TargetSpec
from .cache import DetectionCache, file_digest
from .detectors import Detection, aruco_dictionary, detect_target, failed_detection

__all__ = ["detect_file", "detect_images", "suggest_grid_size", "tag_ids_seen"]


def detect_file(path: str, target: TargetSpec, camera: CameraModel | None = None) -> Detection:
    """Read one image file and detect ``target`` in it (``camera``: as for :func:`detect_target`); an unreadable
    file gives a failed Detection."""
    try:
        data = np.fromfile(path, dtype=np.uint8)
    except OSError as exc:
        return failed_detection(path, f"image unreadable: {exc.strerror or exc}")
    gray = cv2.imdecode(data, cv2.IMREAD_GRAYSCALE) if data.size else None
    if gray is None:
        return failed_detection(path, "image unreadable: not an image format OpenCV can decode (or a truncated file)")
    return detect_target(gray, target, name=path, camera=camera)


def _init_worker() -> None:
    """One OpenCV thread per worker process: the pool already uses every core."""
    cv2.setNumThreads(1)


#: With the default worker count, fewer images than this are detected in this process: starting spawned workers
#: (each imports numpy, scipy and OpenCV) took 4-5 s on the 2-core CI machine, more than 8-20 images take to detect
#: (benchmarks/pipeline.py).
MIN_IMAGES_FOR_POOL = 24


def _default_workers() -> int:
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


@contextmanager
def _progress_bar(enabled: bool, total: int, label: str) -> Iterator[Callable[[], None]]:
    """A rich progress bar on stderr when ``enabled`` and stderr is a terminal; otherwise a no-op."""
    if not enabled or total == 0:
        yield lambda: None
        return
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    console = Console(stderr=True)
    if not console.is_terminal:
        yield lambda: None
        return
    with Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeRemainingColumn(),
        console=console,
        transient=False,
    ) as bar:
        task = bar.add_task(label, total=total)
        yield lambda: bar.advance(task)


def detect_images(
    paths: Sequence[str | os.PathLike[str]],
    target: TargetSpec,
    *,
    workers: int | None = None,
    progress: bool = True,
    cache_dir: str | os.PathLike[str] | None = None,
    camera: CameraModel | None = None,
) -> list[Detection]:
    """Detect ``target`` in every image file, in parallel.

    Parameters
    ----------
    paths : sequence of path-like
        Image files (anything ``cv2.imdecode`` reads; colour images are converted to grey).
    target : TargetSpec
    workers : int, optional
        Worker processes; default one per available core (for fewer than ``MIN_IMAGES_FOR_POOL`` images: 1).
        ``1`` runs in this process.
    progress : bool
        Show a progress bar on stderr (only when stderr is a terminal).
    cache_dir : path-like, optional
        Folder of cached detections (:mod:`handeyecal.detect.cache`); hits are not detected again.
    camera : CameraModel, optional
        The intrinsics, when given before detection (tag corners use them; :func:`detect_target`).

    Returns
    -------
    list of Detection
        One per path, in the order given. Failed views are kept, with ``ok=False`` and the reason.

    Notes
    -----
    Workers are started with the ``spawn`` method (safe with OpenCV's and rich's threads, and the same on every
    platform); a script that calls this function must therefore guard its entry point with
    ``if __name__ == "__main__":``, as usual for :mod:`concurrent.futures`. Each worker runs OpenCV single-threaded.
    """
    names = [os.fspath(p) for p in paths]
    if target.type not in TAG_TYPES:
        camera = None  # only the tag detectors use it: other targets' cached detections stay valid for any camera
    if workers is not None and (not isinstance(workers, int) or workers < 1):
        raise InvalidInputError(f"workers: expected a positive integer or None, got {workers!r}")
    cache = DetectionCache(cache_dir) if cache_dir is not None else None
    results: list[Detection | None] = [None] * len(names)
    todo: list[tuple[int, str, str | None]] = []
    for i, path in enumerate(names):
        digest = None
        if cache is not None:
            try:
                digest = file_digest(path)
            except OSError as exc:
                results[i] = failed_detection(path, f"image unreadable: {exc.strerror or exc}")
                continue
            hit = cache.load(cache.key(digest, target, camera), path)
            if hit is not None:
                results[i] = hit
                continue
        todo.append((i, path, digest))

    if workers is None and len(todo) < MIN_IMAGES_FOR_POOL:
        workers = 1
    n_workers = min(workers or _default_workers(), len(todo))
    with _progress_bar(progress, len(todo), f"detecting {target.type}") as advance:
        if n_workers <= 1:
            for i, path, _ in todo:
                results[i] = detect_file(path, target, camera)
                advance()
        else:
            ctx = multiprocessing.get_context("spawn")
            with ProcessPoolExecutor(max_workers=n_workers, mp_context=ctx, initializer=_init_worker) as pool:
                try:
                    futures = {pool.submit(detect_file, path, target, camera): i for i, path, _ in todo}
                    for fut in as_completed(futures):
                        results[futures[fut]] = fut.result()
                        advance()
                except BaseException:
                    pool.shutdown(wait=False, cancel_futures=True)
                    raise

    if cache is not None:
        for i, _, digest in todo:
            det = results[i]
            if digest is not None and det is not None:
                cache.store(cache.key(digest, target, camera), det, target, digest)
    return [r for r in results if r is not None]


#: Grid targets whose detectors need the exact point count: a wrong ``cols`` x ``rows`` finds nothing.
EXACT_COUNT_TYPES = ("chessboard", "circles")


def _neighbour_sizes(cols: int, rows: int, reach: int = 2) -> list[tuple[int, int]]:
    """Grid sizes near ``cols`` x ``rows``, the likeliest mistakes first: squares counted instead of inner corners
    (one fewer each way), one more each way, one off in one direction, then the rest within ``reach``."""
    first = [(-1, -1), (1, 1), (-1, 0), (0, -1), (1, 0), (0, 1), (-1, 1), (1, -1)]
    rest = sorted(((dc, dr) for dc in range(-reach, reach + 1) for dr in range(-reach, reach + 1)
                   if (dc, dr) != (0, 0) and (dc, dr) not in first), key=lambda d: (abs(d[0]) + abs(d[1]), d))
    return [(cols + dc, rows + dr) for dc, dr in first + rest if cols + dc >= 3 and rows + dr >= 3]


def suggest_grid_size(
    paths: Sequence[str | os.PathLike[str]],
    target: TargetSpec,
    *,
    camera: CameraModel | None = None,
    max_images: int = 2,
    budget_s: float = 10.0,
) -> tuple[int, int, str] | None:
    """The ``cols`` x ``rows`` a grid target (chessboard, circles) shows in images where the configured size was
    found nowhere: the neighbouring counts (:func:`_neighbour_sizes`) are tried on up to ``max_images`` images
    (the first and the middle one) until one is found or ``budget_s`` seconds have passed.

    Parameters
    ----------
    paths : sequence of path-like
        The images (in which the configured size was found in none).
    target : TargetSpec
        The configured target.
    camera : CameraModel, optional
        As for :func:`detect_file`.
    max_images : int
        Images to try.
    budget_s : float
        Time limit, seconds (a failed search of a wrong size can take a second or more per image).

    Returns
    -------
    (cols, rows, path) or None
        The size found and the image it was found in; None for targets of other types, or when no neighbouring
        size is found.
    """
    if target.type not in EXACT_COUNT_TYPES or not paths:
        return None
    names = [os.fspath(p) for p in paths]
    picks = list(dict.fromkeys([names[0], names[len(names) // 2]]))[:max_images]
    start = time.monotonic()
    for path in picks:
        for cols, rows in _neighbour_sizes(int(target.cols), int(target.rows)):
            if time.monotonic() - start > budget_s:
                return None
            try:
                trial = dataclasses.replace(target, cols=cols, rows=rows)
            except ValueError:  # a size the target type does not allow (an even row count of asymmetric circles)
                continue
            if detect_file(path, trial, camera).ok:
                return cols, rows, path
    return None


def tag_ids_seen(paths: Sequence[str | os.PathLike[str]], dictionary: str) -> dict[int, int]:
    """In how many of the images each tag id of ``dictionary`` (an AprilTag family such as ``tag36h11`` or an
    ArUco dictionary) is seen: ``{id: number of images}``, for a single-tag target configured without
    ``tag_id``. Unreadable images are skipped (detection reports them)."""
    detector = cv2.aruco.ArucoDetector(aruco_dictionary(dictionary), cv2.aruco.DetectorParameters())
    seen: dict[int, int] = {}
    for path in paths:
        data = np.fromfile(os.fspath(path), dtype=np.uint8)
        gray = cv2.imdecode(data, cv2.IMREAD_GRAYSCALE) if data.size else None
        if gray is None:
            continue
        _, ids, _ = detector.detectMarkers(gray)
        for i in set() if ids is None else {int(v) for v in ids.ravel()}:
            seen[i] = seen.get(i, 0) + 1
    return dict(sorted(seen.items()))
