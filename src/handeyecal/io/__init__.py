"""Input and output: dataset configs, robot and target poses, camera intrinsics, atomic writes.

This is the image/file side of handeyecal: it may import OpenCV (for FileStorage), the math core never does.
Every reader converts to the library's conventions once, here (``docs/conventions.md``): transforms ``T_a_b``
(N,4,4) float64 in metres, quaternions (w, x, y, z), angles in radians. Errors name the file and line.

- :mod:`handeyecal.io.poses`: :func:`load_poses` reads pose files in every common layout into a :class:`PoseTable`.
- :mod:`handeyecal.io.intrinsics`: :func:`load_intrinsics` / :func:`save_intrinsics_yaml`.
- :mod:`handeyecal.io.config`: :func:`load_config` parses the dataset config (``handeyecal config-help``).
- :mod:`handeyecal.io.atomic`: atomic file and directory writes.
"""

from __future__ import annotations

import glob
import json
import os
import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from ..errors import ConfigError

_DIGITS = re.compile(r"(\d+)")


def natural_sort_key(name: str | os.PathLike[str]) -> tuple:
    """Sort key that orders embedded numbers by value: ``img2`` before ``img10``.

    Parameters
    ----------
    name : str or path
        Compared as its POSIX string, case-insensitively; the exact string breaks ties, so the order is total.

    Returns
    -------
    tuple
        ``(chunks, name)`` where chunks alternate text and integers.

    Examples
    --------
    >>> sorted(["img10.png", "img2.png", "img1.png"], key=natural_sort_key)
    ['img1.png', 'img2.png', 'img10.png']
    """
    s = Path(name).as_posix() if isinstance(name, os.PathLike) else str(name)
    # re.split with a capturing group alternates text, digits, text, ... so the types at each position agree.
    chunks = tuple(int(c) if i % 2 else c.lower() for i, c in enumerate(_DIGITS.split(s)))
    return (chunks, s)


def expand_paths(
    patterns: str | os.PathLike[str] | Sequence[str | os.PathLike[str]], base_dir: str | os.PathLike[str], what: str
) -> tuple[Path, ...]:
    """Resolve file names and glob patterns relative to ``base_dir``, each pattern's matches in natural order.

    Parameters
    ----------
    patterns : str, path or sequence of them
        File names or glob patterns (``*``, ``?``, ``[...]``, ``**``). Relative ones are taken relative to
        ``base_dir``; ``~`` is expanded.
    base_dir : path
        Directory relative patterns refer to (the config file's folder).
    what : str
        Name of the config key, used in error messages (``"images"``).

    Returns
    -------
    tuple of Path
        Existing files, in the order of the patterns and, within a pattern, in natural order.

    Raises
    ------
    ConfigError
        A pattern matches no file, a named file does not exist, or a file is listed twice.
    """
    if isinstance(patterns, (str, os.PathLike)):
        patterns = [patterns]
    if not isinstance(patterns, Sequence) or not patterns:
        raise ConfigError(f"{what}: expected a file name, a glob pattern or a list of them, got {patterns!r}")
    base = Path(base_dir)
    out: list[Path] = []
    seen: set[Path] = set()
    for pat in patterns:
        if not isinstance(pat, (str, os.PathLike)) or not str(pat).strip():
            raise ConfigError(f"{what}: expected a file name or glob pattern, got {pat!r}")
        p = Path(os.path.expanduser(str(pat)))
        full = p if p.is_absolute() else base / p
        if glob.has_magic(str(full)):
            matches = [Path(m) for m in glob.glob(str(full), recursive=True) if Path(m).is_file()]
            if not matches:
                raise ConfigError(f"{what}: the pattern {str(pat)!r} matches no file (looked in {base})")
            matches.sort(key=natural_sort_key)
        else:
            if not full.is_file():
                state = "is a directory, not a file" if full.is_dir() else "does not exist"
                raise ConfigError(f"{what}: {full} {state}")
            matches = [full]
        for m in matches:
            key = m.resolve()
            if key in seen:
                raise ConfigError(f"{what}: {m} is listed twice")
            seen.add(key)
            out.append(m)
    return tuple(out)


# ----------------------------------------------------------------------------------------------------------------
# YAML (including OpenCV FileStorage YAML) and JSON
# ----------------------------------------------------------------------------------------------------------------
class _OpenCVYamlLoader(yaml.SafeLoader):
    """Safe YAML loader that also reads OpenCV FileStorage files.

    OpenCV writes a ``%YAML:1.0`` (or ``%YAML 1.2``) directive that PyYAML rejects or warns about, and tags
    matrices ``!!opencv-matrix`` (a mapping of rows, cols, dt, data). The directive is dropped before parsing
    (:func:`read_yaml`) and the tag becomes a float64 ndarray of shape (rows, cols).
    """


def _construct_opencv_matrix(loader: yaml.SafeLoader, node: yaml.Node) -> np.ndarray:
    d = loader.construct_mapping(node, deep=True)
    try:
        data = np.array([float(v) for v in d["data"]], dtype=np.float64)
        if "sizes" in d:  # opencv-nd-matrix
            return data.reshape([int(n) for n in d["sizes"]])
        return data.reshape(int(d["rows"]), int(d["cols"]))
    except (KeyError, TypeError, ValueError) as exc:
        mark = node.start_mark
        raise ConfigError(
            f"line {mark.line + 1}: malformed !!opencv-matrix (expected rows, cols and rows*cols numbers in data): "
            f"{exc}"
        ) from None


for _tag in ("tag:yaml.org,2002:opencv-matrix", "tag:yaml.org,2002:opencv-nd-matrix"):
    _OpenCVYamlLoader.add_constructor(_tag, _construct_opencv_matrix)


def _strip_yaml_directive(text: str) -> str:
    # Blank out (not remove) a leading %YAML directive so that line numbers stay right.
    lines = text.splitlines(keepends=True)
    for i, line in enumerate(lines):
        if line.strip() == "":
            continue
        if line.lstrip().startswith("%YAML"):
            lines[i] = "\n"
        break
    return "".join(lines)


def read_text(path: str | os.PathLike[str], what: str = "file") -> str:
    """Read a UTF-8 text file (BOM tolerated), raising :class:`ConfigError` naming ``what`` if it cannot be read."""
    p = Path(path)
    try:
        return p.read_text(encoding="utf-8-sig")
    except FileNotFoundError:
        raise ConfigError(f"{what}: {p} does not exist") from None
    except IsADirectoryError:
        raise ConfigError(f"{what}: {p} is a directory, not a file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{what}: cannot read {p}: {exc}") from None


def parse_yaml(text: str, source: str) -> Any:
    """Parse YAML text (plain YAML or OpenCV FileStorage YAML); ``source`` names the file in error messages."""
    try:
        return yaml.load(_strip_yaml_directive(text), Loader=_OpenCVYamlLoader)
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark
        where = f"{source} line {mark.line + 1}" if mark is not None else source
        raise ConfigError(f"{where}: invalid YAML: {exc.problem}") from None
    except yaml.YAMLError as exc:
        raise ConfigError(f"{source}: invalid YAML: {exc}") from None
    except ConfigError as exc:
        raise ConfigError(f"{source} {exc}") from None


def yaml_line_numbers(text: str) -> dict[Any, int]:
    """1-based line numbers of the top-level keys (mapping) or items (sequence, by index) of a YAML document."""
    try:
        node = yaml.compose(_strip_yaml_directive(text), Loader=_OpenCVYamlLoader)
    except yaml.YAMLError:
        return {}
    if isinstance(node, yaml.MappingNode):
        return {k.value: k.start_mark.line + 1 for k, _ in node.value if isinstance(k, yaml.ScalarNode)}
    if isinstance(node, yaml.SequenceNode):
        return {i: item.start_mark.line + 1 for i, item in enumerate(node.value)}
    return {}


def read_structured(path: str | os.PathLike[str], what: str = "file") -> Any:
    """Load a JSON (``.json``) or YAML (anything else) file, OpenCV FileStorage YAML included."""
    p = Path(path)
    text = read_text(p, what)
    if p.suffix.lower() == ".json":
        try:
            return json.loads(text)
        except json.JSONDecodeError as exc:
            raise ConfigError(f"{p.name} line {exc.lineno}: invalid JSON: {exc.msg}") from None
    return parse_yaml(text, p.name)


def to_float(value: Any, what: str) -> float:
    """A finite float from a number or a numeric string (PyYAML reads ``1e-5`` without a dot as a string)."""
    if isinstance(value, bool):
        raise ConfigError(f"{what}: expected a number, got {value!r}")
    try:
        out = float(value)
    except (TypeError, ValueError):
        raise ConfigError(f"{what}: expected a number, got {value!r}") from None
    if not np.isfinite(out):
        raise ConfigError(f"{what}: expected a finite number, got {value!r}")
    return out


# Submodules import the helpers above, so they are imported after them.
from .atomic import atomic_output_dir, atomic_write_bytes, atomic_write_text  # noqa: E402
from .config import CalibrationConfig, load_config, load_pose_tables  # noqa: E402
from .intrinsics import load_intrinsics, save_intrinsics_yaml  # noqa: E402
from .poses import POSE_FORMATS, PRESETS, PoseSpec, PoseTable, load_poses  # noqa: E402

__all__ = [
    "POSE_FORMATS",
    "PRESETS",
    "CalibrationConfig",
    "PoseSpec",
    "PoseTable",
    "atomic_output_dir",
    "atomic_write_bytes",
    "atomic_write_text",
    "expand_paths",
    "load_config",
    "load_intrinsics",
    "load_pose_tables",
    "load_poses",
    "natural_sort_key",
    "parse_yaml",
    "read_structured",
    "read_text",
    "save_intrinsics_yaml",
    "to_float",
    "yaml_line_numbers",
]
