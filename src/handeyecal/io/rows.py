"""Per-view rows of numbers: one text/CSV file with a row per view, or one JSON/YAML/text file per view.

Shared by the ``joints`` block (joint angles) and the ``target_pose_covariance`` block (6x6 covariances). A text
file's rows are split on whitespace, commas or semicolons; ``#`` starts a comment; a first line that is not
numbers is a header. In a JSON/YAML file ``json_key`` picks the entry (a list, nested lists, or an OpenCV
``{data: [...]}`` matrix); a dotted key such as ``pose.covariance`` reaches into nested mappings. Every value that
cannot be read is a :class:`~handeyecal.errors.DataError` naming the file and line.
"""

from __future__ import annotations

import json
import os
import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..errors import ConfigError, DataError
from . import expand_paths, parse_yaml, read_text

__all__ = ["read_rows", "row_files"]


def row_files(
    block: Mapping[str, Any], base_dir: str | os.PathLike[str], name: str
) -> tuple[tuple[Path, ...], bool, str | None]:
    """The ``file`` / ``files`` and ``json_key`` entries of a per-view block: ``(paths, one_per_file, json_key)``.

    Raises
    ------
    ConfigError
        Both or neither of ``file``/``files``, a ``file`` pattern matching several files, a glob matching nothing,
        a ``json_key`` that is not a string.
    """
    if ("file" in block) == ("files" in block):
        raise ConfigError(f"{name}: give exactly one of 'file' (one row per view) or 'files' (one file per view)")
    one = "files" in block
    paths = expand_paths(block["files"] if one else block["file"], base_dir, f"{name}.{'files' if one else 'file'}")
    if not one and len(paths) != 1:
        raise ConfigError(f"{name}.file: expected one file, the pattern matches {len(paths)}; use 'files'")
    key = block.get("json_key")
    if key is not None and not isinstance(key, str):
        raise ConfigError(f"{name}.json_key: expected a key name, got {key!r}")
    return paths, one, key


def _numbers(text: str) -> list[str]:
    return [p for p in re.split(r"[,;\s]+", text.strip()) if p]


def _row(values: Any, where: str, n_values: int, what: str) -> list[float]:
    if isinstance(values, Mapping) and "data" in values:
        values = values["data"]
    try:
        row = [float(v) for v in np.asarray(values, dtype=object).ravel()]
    except (TypeError, ValueError):
        raise DataError(f"{where}: expected {n_values} {what}, found {values!r}") from None
    if len(row) != n_values:
        raise DataError(f"{where}: expected {n_values} {what}, found {len(row)}")
    if not np.all(np.isfinite(row)):
        raise DataError(f"{where}: {what} contain NaN or infinity")
    return row


def _lookup(doc: Any, key: str, path: Path, block: str) -> Any:
    """``doc[key]``, or for a dotted key such as ``pose.covariance`` (a ``ros2 topic echo`` dump of a
    PoseWithCovarianceStamped) the nested entry; a key that exists as written is taken as it is."""
    if isinstance(doc, Mapping) and key in doc:
        return doc[key]
    node = doc
    for part in key.split("."):
        if not isinstance(node, Mapping) or part not in node:
            raise DataError(f"{path}: no key {key!r} ({block}.json_key)")
        node = node[part]
    return node


def read_rows(
    paths: Sequence[Path],
    one_per_file: bool,
    json_key: str | None,
    n_values: int,
    n_views: int,
    what: str,
    block: str,
) -> tuple[NDArray[np.float64], tuple[str, ...]]:
    """Read ``n_views`` rows of ``n_values`` numbers.

    Parameters
    ----------
    paths : sequence of Path
        One file with a row per view (``one_per_file=False``), or one file per view in view order.
    one_per_file : bool
    json_key : str or None
        Key of the row in each JSON/YAML file; a dotted key (``pose.covariance``) reaches into nested mappings.
    n_values, n_views : int
        Numbers per row; rows expected.
    what : str
        What the numbers are, plural, for messages ("joint angles").
    block : str
        The config block, for messages ("joints").

    Returns
    -------
    rows : ndarray, shape (n_views, n_values)
    sources : tuple of str
        ``file:line`` (or the file name) of each row.

    Raises
    ------
    DataError
        A row that is not ``n_values`` finite numbers (file and line named), a missing key, a row count other than
        ``n_views``.
    """
    rows: list[list[float]] = []
    sources: list[str] = []
    if not one_per_file:
        path = paths[0]
        for k, line in enumerate(read_text(path, block).splitlines(), start=1):
            text = line.split("#", 1)[0].strip()
            if not text:
                continue
            parts = _numbers(text)
            try:
                [float(p) for p in parts]
            except ValueError:
                if not rows:  # a header line
                    continue
                raise DataError(f"{path.name} line {k}: expected {n_values} {what}, found {text!r}") from None
            rows.append(_row(parts, f"{path.name} line {k}", n_values, what))
            sources.append(f"{path.name}:{k}")
    else:
        for path in paths:
            text = read_text(path, block)
            if path.suffix.lower() == ".json":
                try:
                    doc = json.loads(text)
                except json.JSONDecodeError as exc:
                    raise DataError(f"{path}: not valid JSON ({exc.msg}, line {exc.lineno})") from None
            elif path.suffix.lower() in (".yaml", ".yml"):
                doc = parse_yaml(text, str(path))
            else:
                doc = _numbers(text.split("#", 1)[0])
            if json_key is not None:
                doc = _lookup(doc, json_key, path, block)
            rows.append(_row(doc, str(path.name), n_values, what))
            sources.append(str(path))
    if len(rows) != n_views:
        where = paths[0].name if not one_per_file else f"{len(paths)} {block} files"
        raise DataError(f"{where}: {len(rows)} rows of {what} but {n_views} views")
    return np.asarray(rows, dtype=np.float64).reshape(n_views, n_values), tuple(sources)
