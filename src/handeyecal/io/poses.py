"""Read robot poses (``T_base_ee``) or tracker poses (``T_cam_target``) from the files controllers and scripts write.

Every pose becomes a 4x4 transform in metres (``docs/conventions.md``). Nothing is guessed: the layout of the
numbers is stated by ``format`` (or a vendor ``preset``), a quaternion's order by ``quaternion_order``, an Euler
convention by ``euler``; anything ambiguous is a :class:`~handeyecal.errors.ConfigError` that lists the choices,
and a pose that cannot be read is a :class:`~handeyecal.errors.DataError` naming its file and line.

Formats (the numbers of one pose, in order, when the file has no header naming the columns):

=====================  ==============================================================================
``matrix``             16 numbers: the 4x4 matrix row by row (``matrix_order: column_major`` for
                       column-major dumps such as libfranka's ``O_T_EE``), or 12: its top three rows
``xyz_quat``           ``x y z`` + a unit quaternion in ``quaternion_order`` (``wxyz`` or ``xyzw``)
``xyz_rotvec``         ``x y z rx ry rz``, a rotation vector (axis * angle; UR, OpenCV Rodrigues)
``xyz_euler``          ``x y z`` + three angles in the order of the letters of ``euler``, a scipy
                       convention string: lowercase = extrinsic (fixed axes), uppercase = intrinsic
``pose_vector_yaml``   ViSP ``vpPoseVector`` YAML: ``data: [tx, ty, tz, tux, tuy, tuz]`` (metres,
                       theta-u rotation vector in radians)
=====================  ==============================================================================

Vendor presets (each field can be overridden, except the layout):

- ``ur``: ``xyz_rotvec`` in m and rad. URScript poses are ``p[x, y, z, rx, ry, rz]`` in metres with an
  axis-angle rotation vector in radians (Gramazio Kohler Research, ETH, "Motion and Rotation": ``p[0.2, 0.3,
  0.5, 0, 0, 3.14]`` for 200/300/500 mm and 180 deg). The teach pendant *displays* mm: set ``length_unit: mm``
  for values copied from it.
- ``kuka``: ``X Y Z A B C`` in mm and deg, ``R = Rz(A) Ry(B) Rx(C)``, i.e. scipy ``"ZYX"`` (intrinsic) with
  angles (A, B, C) (Roboception rc_visard manual, "KUKA XYZ-ABC format": "computed by rz(A) ry(B) rx(C)").
- ``abb``: ``x y z q1 q2 q3 q4`` in mm, ``q1`` the scalar part (ABB RAPID reference, data type ``orient``:
  ``[1, 0, 0, 0]`` is no rotation; rc_visard manual, "ABB pose format": ``(x, y, z, w) = (Q2, Q3, Q4, Q1)``).
- ``fanuc``: ``X Y Z W P R`` in mm and deg, ``R = Rz(R) Ry(P) Rx(W)``, i.e. scipy ``"xyz"`` (extrinsic) with
  angles (W, P, R) (rc_visard manual, "FANUC XYZ-WPR format": "computed by rz(R) ry(P) rx(W)").

File kinds: text (``.txt``, ``.csv``, anything not JSON/YAML; separated by whitespace, commas or semicolons,
``#`` comments, an optional header row naming the columns), JSON and YAML (OpenCV FileStorage YAML included):
a list of poses, a mapping ``pose1: [...], pose2: [...]`` (natural order of the keys), a single pose
(``files:`` mode), or the value(s) under ``json_key``. A pose in a structured file is a list of numbers, a
(nested) matrix, an ``!!opencv-matrix``, a ``{data: [...]}`` mapping or a mapping of named fields (including a
ROS ``{position: {x, y, z}, orientation: {x, y, z, w}}``).
"""

from __future__ import annotations

import difflib
import math
import os
import re
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation

from ..errors import ConfigError, DataError
from ..se3 import project_to_so3
from . import expand_paths, natural_sort_key, parse_yaml, read_text, yaml_line_numbers

__all__ = [
    "POSE_FORMATS",
    "PRESETS",
    "PoseSpec",
    "PoseTable",
    "load_poses",
    "pose_file_suffix",
    "pose_rows",
    "pose_text",
    "write_poses",
]

Array = NDArray[np.float64]

POSE_FORMATS = ("matrix", "xyz_quat", "xyz_rotvec", "xyz_euler", "pose_vector_yaml")
LENGTH_UNITS = {"m": 1.0, "mm": 1e-3}
ANGLE_UNITS = {"rad": 1.0, "deg": math.pi / 180.0}
QUATERNION_ORDERS = ("wxyz", "xyzw")
MATRIX_ORDERS = ("row_major", "column_major")

#: A quaternion whose norm differs from 1 by at most this is renormalised; beyond it the pose is rejected.
QUATERNION_NORM_TOL = 1e-3
#: A matrix whose rotation part has max |R^T R - I| at most this is projected onto SO(3); beyond it, rejected.
MATRIX_ORTHONORMAL_TOL = 1e-3
#: Translations longer than this (metres) are rejected as a probable unit error.
MAX_TRANSLATION_M = 20.0
#: With ``length_unit: mm``, a table whose every translation is shorter than this (metres) is rejected.
MIN_LARGEST_TRANSLATION_MM_UNIT_M = 0.005

_QUAT_CHOICES = (
    "wxyz (scalar first: ABB q1..q4, Eigen's Quaterniond(w, x, y, z), transforms3d) or "
    "xyzw (scalar last: ROS geometry_msgs, scipy's default, Eigen's coeffs())"
)

SPEC_KEYS = (
    "file",
    "files",
    "format",
    "preset",
    "quaternion_order",
    "euler",
    "length_unit",
    "angle_unit",
    "json_key",
    "matrix_order",
    "columns",
    "invert",
)


@dataclass(frozen=True)
class Preset:
    """A robot vendor's pose layout: format, conventions, default units and the names of its columns."""

    format: str
    length_unit: str
    angle_unit: str
    columns: tuple[str, ...]
    euler: str | None = None
    quaternion_order: str | None = None


PRESETS: dict[str, Preset] = {
    "ur": Preset("xyz_rotvec", "m", "rad", ("x", "y", "z", "rx", "ry", "rz")),
    "kuka": Preset("xyz_euler", "mm", "deg", ("X", "Y", "Z", "A", "B", "C"), euler="ZYX"),
    "abb": Preset("xyz_quat", "mm", "rad", ("x", "y", "z", "q1", "q2", "q3", "q4"), quaternion_order="wxyz"),
    "fanuc": Preset("xyz_euler", "mm", "deg", ("X", "Y", "Z", "W", "P", "R"), euler="xyz"),
}


# ----------------------------------------------------------------------------------------------------------------
# the description of a pose source
# ----------------------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class PoseSpec:
    """Where poses are and how their numbers are laid out (the ``robot_poses`` / ``target_poses`` config block).

    Parameters
    ----------
    paths : tuple of Path
        One file holding many poses (``one_per_file=False``) or one file per pose, in view order.
    format : {"matrix", "xyz_quat", "xyz_rotvec", "xyz_euler", "pose_vector_yaml"}
    one_per_file : bool
    quaternion_order : {"wxyz", "xyzw"}, optional
        Required for ``xyz_quat`` unless a header or field names say which number is which.
    euler : str, optional
        scipy convention (``"xyz"`` extrinsic, ``"ZYX"`` intrinsic, ...); required for ``xyz_euler``.
    length_unit : {"m", "mm"}, optional
        Unit of the translations in the file. ``None``: what the file declares (``distance_unit: mm`` in an
        OpenCV YAML), else metres.
    angle_unit : {"rad", "deg"}, optional
        Unit of rotation vectors and Euler angles; ``None``: what the file declares, else radians.
    json_key : str or tuple of str, optional
        Key of the pose in each JSON/YAML file (``"O_T_EE"``); a tuple of keys concatenates their values
        (``("T_cam_target_tvec", "T_cam_target_rvec")`` makes one ``xyz_rotvec`` pose).
    matrix_order : {"row_major", "column_major"}
        Order of the 16 numbers of a ``matrix`` pose.
    columns : tuple of str, optional
        Header / field names of the numbers of a pose, in the order of the format's layout
        (``("X", "Y", "Z", "A", "B", "C")``). Default: the preset's names, or standard names
        (``x, y, z``, ``qw..qz``, ``rx, ry, rz``, ``roll, pitch, yaw``).
    preset : {"ur", "kuka", "abb", "fanuc"}, optional
        The vendor preset the fields came from (informational; :meth:`from_config` applies it).
    invert : bool
        The file holds the inverse of the expected pose (the base in the flange frame, ``T_ee_base``, or the
        camera in the target frame): every pose is inverted after reading.
    what : str
        Name used in messages (``"robot_poses"``).
    """

    paths: tuple[Path, ...]
    format: str
    one_per_file: bool = False
    quaternion_order: str | None = None
    euler: str | None = None
    length_unit: str | None = None
    angle_unit: str | None = None
    json_key: str | tuple[str, ...] | None = None
    matrix_order: str = "row_major"
    columns: tuple[str, ...] | None = None
    preset: str | None = None
    what: str = "poses"
    invert: bool = False
    max_translation_m: float = field(default=MAX_TRANSLATION_M, repr=False)

    def __post_init__(self) -> None:
        w = self.what
        object.__setattr__(self, "paths", tuple(Path(p) for p in self.paths))
        if not self.paths:
            raise ConfigError(f"{w}: no pose file given")
        if not self.one_per_file and len(self.paths) != 1:
            raise ConfigError(f"{w}: 'file' must name exactly one file, got {len(self.paths)}")
        _check_choice(f"{w}.format", self.format, POSE_FORMATS, extra=f"or a preset: {', '.join(PRESETS)}")
        if self.quaternion_order is not None:
            _check_choice(f"{w}.quaternion_order", self.quaternion_order, QUATERNION_ORDERS)
        if self.length_unit is not None:
            _check_choice(f"{w}.length_unit", self.length_unit, tuple(LENGTH_UNITS))
        if self.angle_unit is not None:
            _check_choice(f"{w}.angle_unit", self.angle_unit, tuple(ANGLE_UNITS))
        _check_choice(f"{w}.matrix_order", self.matrix_order, MATRIX_ORDERS)
        if self.format == "xyz_euler":
            if not self.euler:
                raise ConfigError(
                    f"{w}: format xyz_euler needs 'euler', a scipy convention string: lowercase letters are "
                    f"extrinsic (fixed axes, 'xyz' is R = Rz(c) Ry(b) Rx(a)), uppercase intrinsic (moving axes, "
                    f"'ZYX' is R = Rz(a) Ry(b) Rx(c)); presets: kuka = 'ZYX', fanuc = 'xyz'"
                )
            _check_euler(f"{w}.euler", self.euler)
        elif self.euler is not None:
            raise ConfigError(f"{w}: 'euler' applies only to format xyz_euler, not {self.format}")
        if self.quaternion_order is not None and self.format != "xyz_quat":
            raise ConfigError(f"{w}: 'quaternion_order' applies only to format xyz_quat, not {self.format}")
        if self.json_key is not None:
            keys = (self.json_key,) if isinstance(self.json_key, str) else tuple(self.json_key)
            if not keys or not all(isinstance(k, str) and k for k in keys):
                raise ConfigError(f"{w}.json_key: expected a key or a list of keys, got {self.json_key!r}")
            if len(keys) > 1 and not self.one_per_file:
                raise ConfigError(
                    f"{w}.json_key: a list of keys is supported with 'files' (one pose per file), not 'file'"
                )
            object.__setattr__(self, "json_key", keys[0] if len(keys) == 1 else keys)
        if self.columns is not None:
            cols = tuple(str(c) for c in self.columns)
            n_expected = _layout_size(self.format)
            if len(cols) != n_expected:
                raise ConfigError(
                    f"{w}.columns: format {self.format} has {n_expected} numbers per pose "
                    f"({_layout_description(self)}), got {len(cols)} names: {', '.join(cols)}"
                )
            object.__setattr__(self, "columns", cols)

    # ------------------------------------------------------------------------------------------------------------
    @classmethod
    def from_config(
        cls, block: Mapping[str, Any], base_dir: str | os.PathLike[str] = ".", what: str = "robot_poses"
    ) -> PoseSpec:
        """Build a spec from a config block (``handeyecal config-help``), resolving paths relative to ``base_dir``.

        Raises
        ------
        ConfigError
            Unknown key (with the valid ones), both or neither of ``file``/``files``, a glob matching nothing,
            an unknown format or preset, or a preset contradicted by an explicit layout key.
        """
        if not isinstance(block, Mapping):
            raise ConfigError(f"{what}: expected a mapping with 'file' or 'files' and 'format', got {block!r}")
        check_keys(block, SPEC_KEYS, what)
        if ("file" in block) == ("files" in block):
            raise ConfigError(
                f"{what}: give exactly one of 'file' (one file, many poses) or 'files' (a glob, one pose per file)"
            )
        one_per_file = "files" in block
        if one_per_file:
            paths = expand_paths(block["files"], base_dir, f"{what}.files")
        else:
            f = block["file"]
            if not isinstance(f, (str, os.PathLike)):
                raise ConfigError(f"{what}.file: expected one file name, got {f!r}; use 'files' for a list")
            paths = expand_paths(f, base_dir, f"{what}.file")
            if len(paths) != 1:
                raise ConfigError(f"{what}.file: {f!r} matches {len(paths)} files; use 'files' for one pose per file")
        preset_name, fields = _layout_fields(block, what)
        return cls(paths=paths, one_per_file=one_per_file, preset=preset_name, what=what, **fields)

    @classmethod
    def layout_from_config(
        cls, block: Mapping[str, Any], path: str | os.PathLike[str], what: str = "robot_poses"
    ) -> PoseSpec:
        """The layout of a config block (format, preset, units, orders, columns, invert) for a file to be written
        at ``path``; the block's own ``file``/``files`` are not read (they need not exist yet).

        Raises
        ------
        ConfigError
            As :meth:`from_config` for the layout keys.
        """
        if not isinstance(block, Mapping):
            raise ConfigError(f"{what}: expected a mapping with 'format' or 'preset', got {block!r}")
        check_keys(block, SPEC_KEYS, what)
        preset_name, fields = _layout_fields(block, what)
        return cls(paths=(Path(path),), one_per_file="files" in block, preset=preset_name, what=what, **fields)


def _layout_fields(block: Mapping[str, Any], what: str) -> tuple[str | None, dict[str, Any]]:
    """The preset name and the PoseSpec fields of a config block's layout keys."""
    fields: dict[str, Any] = {}
    preset_name = block.get("preset")
    if preset_name is not None:
        _check_choice(f"{what}.preset", preset_name, tuple(PRESETS))
        p = PRESETS[preset_name]
        for key in ("format", "euler", "quaternion_order"):
            given = block.get(key)
            if given is not None and given != getattr(p, key):
                raise ConfigError(
                    f"{what}: preset {preset_name} means {key} {getattr(p, key)!r}, but {key} {given!r} is "
                    f"given; drop one of them"
                )
        fields.update(
            format=p.format,
            euler=p.euler,
            quaternion_order=p.quaternion_order,
            length_unit=p.length_unit,
            angle_unit=p.angle_unit,
        )
        if "columns" not in block:
            fields["columns"] = p.columns
    elif "format" not in block:
        raise ConfigError(
            f"{what}: missing 'format': one of {', '.join(POSE_FORMATS)}, or 'preset': one of {', '.join(PRESETS)}"
        )
    for key in ("format", "euler", "quaternion_order", "length_unit", "angle_unit", "matrix_order"):
        if block.get(key) is not None:
            fields[key] = block[key]
    if "euler" in fields and fields["euler"] is not None and not isinstance(fields["euler"], str):
        raise ConfigError(f"{what}.euler: expected a convention string such as 'xyz' or 'ZYX'")
    if block.get("json_key") is not None:
        jk = block["json_key"]
        fields["json_key"] = jk if isinstance(jk, str) else tuple(jk) if isinstance(jk, Sequence) else jk
    if "invert" in block:
        if not isinstance(block["invert"], bool):
            raise ConfigError(f"{what}.invert: expected true or false, got {block['invert']!r}")
        fields["invert"] = block["invert"]
    if block.get("columns") is not None:
        cols = block["columns"]
        if isinstance(cols, str) or not isinstance(cols, Sequence):
            raise ConfigError(f"{what}.columns: expected a list of column names, got {cols!r}")
        fields["columns"] = tuple(str(c) for c in cols)
    return preset_name, fields


@dataclass(frozen=True)
class PoseTable:
    """Poses read from files, in view order.

    Parameters
    ----------
    T : ndarray, shape (N, 4, 4), float64
        The transforms (``T_base_ee`` or ``T_cam_target``), translations in metres, rotations exactly
        orthonormal. Read-only.
    sources : tuple of str
        Where each pose came from: ``"poses.csv:7"`` (file and line) or ``"pose_03/data.json"``.
    names : tuple of str
        A label per pose: the name column or key if the file has one, else the file stem or
        ``"<stem>[i]"`` (0-based index in the file).
    """

    T: Array
    sources: tuple[str, ...]
    names: tuple[str, ...]

    def __post_init__(self) -> None:
        T = np.array(self.T, dtype=np.float64)
        if T.ndim != 3 or T.shape[1:] != (4, 4):
            raise ValueError(f"PoseTable.T: expected shape (N, 4, 4), got {T.shape}")
        if not (len(self.sources) == len(self.names) == T.shape[0]):
            raise ValueError(
                f"PoseTable: {T.shape[0]} poses but {len(self.sources)} sources and {len(self.names)} names"
            )
        T.setflags(write=False)
        object.__setattr__(self, "T", T)
        object.__setattr__(self, "sources", tuple(self.sources))
        object.__setattr__(self, "names", tuple(self.names))

    def __len__(self) -> int:
        return int(self.T.shape[0])


# ----------------------------------------------------------------------------------------------------------------
# public entry point
# ----------------------------------------------------------------------------------------------------------------
def load_poses(
    spec: PoseSpec | Mapping[str, Any], *, base_dir: str | os.PathLike[str] = ".", what: str = "poses"
) -> PoseTable:
    """Read the poses described by ``spec``.

    Parameters
    ----------
    spec : PoseSpec or mapping
        A :class:`PoseSpec`, or a config block such as ``{"file": "poses.csv", "format": "xyz_quat",
        "quaternion_order": "wxyz", "length_unit": "mm"}`` (see ``handeyecal config-help``).
    base_dir : path
        Directory relative paths in a mapping refer to.
    what : str
        Name of the config block for messages, when ``spec`` is a mapping (``"robot_poses"``).

    Returns
    -------
    PoseTable
        ``T`` (N, 4, 4) in metres, one source and name per pose.

    Raises
    ------
    ConfigError
        The layout is ambiguous or contradicts the file (for example 7 numbers without ``quaternion_order``, or
        ``length_unit: m`` for a file that declares ``distance_unit: mm``), a key is missing from a JSON/YAML file,
        the declared unit does not fit the values (a translation implausibly long in metres, every translation
        below 5 mm with ``length_unit: mm``, a rotation beyond 2 pi with ``angle_unit: rad``).
    DataError
        A pose cannot be used: wrong count of numbers, a non-number, a non-unit quaternion, a matrix that is not a
        rotation. The message names the file and line.
    """
    if not isinstance(spec, PoseSpec):
        spec = PoseSpec.from_config(spec, base_dir, what)
    display = _display_names(spec.paths)
    records: list[_Record] = []
    for path in spec.paths:
        records.extend(_read_file(path, display[path], spec))
    if not records:
        raise DataError(f"{spec.what}: no pose found in {', '.join(display[p] for p in spec.paths)}")
    T = np.stack([_record_to_transform(r, spec) for r in records])
    _check_table_units(T, records, spec)
    if spec.invert:
        from ..se3 import invert

        T = invert(T)
    if spec.one_per_file:
        names = tuple(_per_file_names(spec.paths))
    else:
        names = tuple(r.name for r in records)
    return PoseTable(T=T, sources=tuple(r.source for r in records), names=names)


# ----------------------------------------------------------------------------------------------------------------
# records: the numbers of one pose and where they came from
# ----------------------------------------------------------------------------------------------------------------
@dataclass
class _Record:
    source: str  # "poses.csv:7"
    where: str  # "poses.csv line 7" (for messages)
    name: str
    values: list[Any] | None = None  # positional numbers (possibly strings still to convert)
    named: dict[str, Any] | None = None  # normalised field name -> value
    length_unit: str | None = None  # declared by the file
    angle_unit: str | None = None


def _norm(name: str) -> str:
    """Normalised field name: lowercase letters and digits only (``"Q_W"`` -> ``"qw"``)."""
    return re.sub(r"[^0-9a-z]", "", str(name).lower())


def _display_names(paths: Sequence[Path]) -> dict[Path, str]:
    """Short unambiguous names for files: relative to their common folder (a single file: its name)."""
    if len(paths) == 1:
        return {paths[0]: paths[0].name}
    resolved = [p.resolve() for p in paths]
    common = Path(os.path.commonpath([str(p.parent) for p in resolved]))
    return {p: r.relative_to(common).as_posix() for p, r in zip(paths, resolved, strict=True)}


def _per_file_names(paths: Sequence[Path]) -> list[str]:
    """Pose names for one-pose-per-file: the stems, or relative paths without suffix when stems repeat."""
    stems = [p.stem for p in paths]
    if len(set(stems)) == len(stems):
        return stems
    disp = _display_names(paths)
    return [str(Path(disp[p]).with_suffix("")) for p in paths]


def _read_file(path: Path, display: str, spec: PoseSpec) -> list[_Record]:
    suffix = path.suffix.lower()
    if suffix == ".json":
        import json

        text = read_text(path, spec.what)
        try:
            doc = json.loads(text)
        except json.JSONDecodeError as exc:
            raise ConfigError(f"{display} line {exc.lineno}: invalid JSON: {exc.msg}") from None
        return _structured_records(doc, display, spec, lines={})
    if suffix in (".yaml", ".yml"):
        text = read_text(path, spec.what)
        doc = parse_yaml(text, display)
        return _structured_records(doc, display, spec, lines=yaml_line_numbers(text))
    if spec.format == "pose_vector_yaml":
        raise ConfigError(f"{display}: format pose_vector_yaml expects a .yaml/.yml file (ViSP vpPoseVector)")
    if spec.json_key is not None:
        raise ConfigError(f"{display}: json_key applies to JSON/YAML files, this is read as text")
    return _text_records(read_text(path, spec.what), display, spec)


# ---- text files ------------------------------------------------------------------------------------------------
_BRACKETS = re.compile(r"^\s*p?\[|[\[\]\(\)\{\}]")
_COMMENT = re.compile(r"(#|//|%).*$")


def _split_line(line: str) -> list[str]:
    """Tokens of a data line: comma/semicolon separated (empty fields kept) or whitespace separated."""
    body = _BRACKETS.sub(" ", line).strip()
    if "," in body or ";" in body:
        tokens = [t.strip().strip("\"'") for t in re.split(r"[,;]", body)]
        while tokens and tokens[-1] == "":  # a trailing separator ("1,2,3,") is not an empty column
            tokens.pop()
        return tokens
    return [t.strip("\"'") for t in body.split()]


def _is_number(tok: str) -> bool:
    try:
        float(tok)
    except ValueError:
        return False
    return True


def _text_records(text: str, display: str, spec: PoseSpec) -> list[_Record]:
    header: list[str] | None = None
    header_line = 0
    rows: list[tuple[int, list[str]]] = []
    for lineno, raw in enumerate(text.splitlines(), start=1):
        line = _COMMENT.sub("", raw).strip()
        if not line:
            continue
        tokens = _split_line(line)
        if not tokens:
            continue
        if header is None and not rows and not any(_is_number(t) for t in tokens):
            header, header_line = tokens, lineno
            continue
        rows.append((lineno, tokens))
    stem = Path(display).stem
    if header is not None:
        names = [_norm(h) for h in header]
        records = []
        for i, (lineno, tokens) in enumerate(rows):
            where = f"{display} line {lineno}"
            if len(tokens) != len(header):
                raise DataError(
                    f"{where}: expected {len(header)} columns (as in the header on line {header_line}: "
                    f"{' '.join(header)}), found {len(tokens)}"
                )
            named = dict(zip(names, tokens, strict=True))
            label = _name_field(named) or f"{stem}[{i}]"
            records.append(_Record(f"{display}:{lineno}", where, label, named=named))
        if spec.one_per_file and len(records) != 1:
            raise DataError(
                f"{display}: expected one pose in this file (files: one pose per file), found {len(records)}"
            )
        return records
    if spec.format == "matrix":
        widths = {len(t) for _, t in rows}
        if spec.one_per_file and rows and widths <= {3, 4} and len(rows) in (3, 4):
            # one 4x4 (or 3x4) matrix written as rows
            values = [t for _, ts in rows for t in ts]
            ln = rows[0][0]
            return [_Record(f"{display}:{ln}", f"{display} line {ln}", stem, values=values)]
        if widths == {4}:
            if len(rows) % 4:
                raise DataError(
                    f"{display}: rows of 4 numbers are read as 4x4 matrices (4 rows each), but the file has "
                    f"{len(rows)} such rows, not a multiple of 4"
                )
            blocks = [rows[k : k + 4] for k in range(0, len(rows), 4)]
            recs = [
                _Record(
                    f"{display}:{b[0][0]}",
                    f"{display} lines {b[0][0]}-{b[-1][0]}",
                    f"{stem}[{i}]",
                    values=[t for _, ts in b for t in ts],
                )
                for i, b in enumerate(blocks)
            ]
            if spec.one_per_file and len(recs) != 1:
                raise DataError(f"{display}: expected one 4x4 matrix in this file, found {len(recs)}")
            return recs
    if spec.one_per_file:
        if len(rows) != 1:
            raise DataError(
                f"{display}: expected one pose (one line of numbers) in this file (files: one pose per file), "
                f"found {len(rows)} lines"
            )
        ln, tokens = rows[0]
        return [_Record(f"{display}:{ln}", f"{display} line {ln}", stem, values=tokens)]
    return [
        _Record(f"{display}:{ln}", f"{display} line {ln}", f"{stem}[{i}]", values=tokens)
        for i, (ln, tokens) in enumerate(rows)
    ]


def _name_field(named: Mapping[str, Any]) -> str | None:
    for key in ("name", "image", "imagename", "file", "filename", "frame", "id"):
        if key in named and str(named[key]).strip():
            return str(named[key]).strip()
    return None


# ---- JSON / YAML -----------------------------------------------------------------------------------------------
_UNIT_WORDS = {
    "m": "m",
    "meter": "m",
    "meters": "m",
    "metre": "m",
    "metres": "m",
    "mm": "mm",
    "millimeter": "mm",
    "millimeters": "mm",
    "millimetre": "mm",
    "millimetres": "mm",
    "rad": "rad",
    "radian": "rad",
    "radians": "rad",
    "deg": "deg",
    "degree": "deg",
    "degrees": "deg",
}
_ROT_TYPES = {
    "rotationvector": ("xyz_rotvec", "pose_vector_yaml"),
    "rotvec": ("xyz_rotvec", "pose_vector_yaml"),
    "axisangle": ("xyz_rotvec", "pose_vector_yaml"),
    "rodrigues": ("xyz_rotvec", "pose_vector_yaml"),
    "thetau": ("xyz_rotvec", "pose_vector_yaml"),
    "quaternion": ("xyz_quat",),
    "euler": ("xyz_euler",),
    "eulerangles": ("xyz_euler",),
    "rpy": ("xyz_euler",),
    "matrix": ("matrix",),
    "rotationmatrix": ("matrix",),
}
_META_KEYS = {
    "numofposes",
    "numposes",
    "n",
    "count",
    "rottype",
    "rotationtype",
    "distanceunit",
    "lengthunit",
    "unit",
    "units",
    "angleunit",
}
_NUMBERED_KEY = re.compile(r"^(.*?)(\d+)$")


def _declared_units(doc: Mapping[str, Any], display: str, spec: PoseSpec) -> tuple[str | None, str | None]:
    """Units (and rotation type) a structured file declares about itself; conflicts with the spec raise."""
    normed = {_norm(k): v for k, v in doc.items() if isinstance(k, str)}
    length = angle = None
    for key in ("distanceunit", "lengthunit", "unit"):
        if key in normed and isinstance(normed[key], str):
            length = _UNIT_WORDS.get(_norm(normed[key]))
            if length not in LENGTH_UNITS:
                raise ConfigError(f"{display}: declares {key} {normed[key]!r}; handeyecal reads m or mm")
            break
    if "angleunit" in normed and isinstance(normed["angleunit"], str):
        angle = _UNIT_WORDS.get(_norm(normed["angleunit"]))
        if angle not in ANGLE_UNITS:
            raise ConfigError(f"{display}: declares angle_unit {normed['angleunit']!r}; handeyecal reads rad or deg")
    for key in ("rottype", "rotationtype"):
        if key in normed and isinstance(normed[key], str):
            fmts = _ROT_TYPES.get(_norm(normed[key]))
            if fmts is None:
                raise ConfigError(
                    f"{display}: declares rot_type {normed[key]!r}, which handeyecal does not know; known: "
                    "rotation vector, quaternion, euler, matrix"
                )
            if spec.format not in fmts:
                raise ConfigError(
                    f"{display}: declares rot_type {normed[key]!r} but {spec.what}.format is {spec.format}; "
                    f"use format {fmts[0]}"
                )
    if length is not None and spec.length_unit is not None and length != spec.length_unit:
        raise ConfigError(
            f"{display}: the file declares its lengths in {length} but {spec.what}.length_unit is "
            f"{spec.length_unit}; remove length_unit or correct it"
        )
    if angle is not None and spec.angle_unit is not None and angle != spec.angle_unit:
        raise ConfigError(
            f"{display}: the file declares its angles in {angle} but {spec.what}.angle_unit is {spec.angle_unit}; "
            "remove angle_unit or correct it"
        )
    return length, angle


def _structured_records(doc: Any, display: str, spec: PoseSpec, lines: Mapping[Any, int]) -> list[_Record]:
    stem = Path(display).stem

    def at(key: Any) -> tuple[str, str]:
        if key is None:  # the whole file is the pose
            return display, display
        ln = lines.get(key)
        label = f"{key}" if isinstance(key, str) else f"[{key}]"
        if ln is not None:
            return f"{display}:{ln}", f"{display} line {ln} ({label})"
        return f"{display}:{label}", f"{display} {label}"

    length = angle = None
    if isinstance(doc, Mapping):
        length, angle = _declared_units(doc, display, spec)

    def rec(value: Any, key: Any, name: str) -> _Record:
        source, where = at(key)
        r = _value_record(value, source, where, name, spec)
        r.length_unit, r.angle_unit = length, angle
        return r

    if spec.json_key is not None:
        keys = (spec.json_key,) if isinstance(spec.json_key, str) else spec.json_key
        if not isinstance(doc, Mapping):
            raise ConfigError(f"{display}: json_key {keys[0]!r} given but the file holds a {type(doc).__name__}")
        missing = [k for k in keys if k not in doc]
        if missing:
            raise ConfigError(
                f"{display}: no key {missing[0]!r}; the file has {', '.join(map(str, doc)) or 'no keys'}"
                + _did_you_mean(missing[0], [str(k) for k in doc])
            )
        if spec.one_per_file:
            if len(keys) == 1:
                return [rec(doc[keys[0]], keys[0], stem)]
            flat: list[Any] = []
            for k in keys:
                flat.extend(_flatten_numbers(doc[k], f"{display} ({k})"))
            return [rec(flat, keys[0], stem)]
        inner = doc[keys[0]]
        return _collection_records(inner, display, spec, stem, rec, root_key=keys[0])

    if spec.one_per_file:
        if isinstance(doc, Mapping):
            numbered = _numbered_entries(doc)
            if numbered:
                if len(numbered) != 1:
                    raise DataError(f"{display}: expected one pose in this file, found {len(numbered)}")
                k = numbered[0]
                return [rec(doc[k], k, stem)]
            if "data" in doc or _has_named_fields(doc):
                return [rec(doc, None, stem)]
            raise ConfigError(
                f"{display}: cannot find a pose; top-level keys are {', '.join(map(str, doc))}; set json_key"
            )
        return [rec(doc, None, stem)]
    return _collection_records(doc, display, spec, stem, rec, root_key=None)


def _collection_records(
    doc: Any, display: str, spec: PoseSpec, stem: str, rec: Callable[[Any, Any, str], _Record], root_key: Any
) -> list[_Record]:
    """Records of a file holding many poses: a list, numbered keys, or a ``poses`` list."""
    if isinstance(doc, np.ndarray):
        doc = doc.tolist()
    if isinstance(doc, Sequence) and not isinstance(doc, str):
        if spec.format == "matrix" and len(doc) == 4 and all(_is_number_row(r, 4) for r in doc):
            return [rec(doc, root_key if root_key is not None else 0, stem)]  # one 4x4 given as rows
        return [rec(v, i if root_key is None else f"{root_key}[{i}]", f"{stem}[{i}]") for i, v in enumerate(doc)]
    if isinstance(doc, Mapping):
        numbered = _numbered_entries(doc)
        if numbered:
            declared = next((doc[k] for k in doc if _norm(k) in ("numofposes", "numposes")), None)
            if declared is not None and int(declared) != len(numbered):
                raise DataError(f"{display}: declares {declared} poses but holds {len(numbered)} ({numbered[0]}...)")
            return [rec(doc[k], k, str(k)) for k in numbered]
        if "poses" in doc:
            return _collection_records(doc["poses"], display, spec, stem, rec, root_key="poses")
        if "data" in doc or _has_named_fields(doc):
            return [rec(doc, root_key, stem)]
        raise ConfigError(
            f"{display}: cannot find the poses; expected a list, numbered keys (pose1, pose2, ...) or 'poses'; "
            f"top-level keys are {', '.join(map(str, doc))}; set json_key"
        )
    raise ConfigError(f"{display}: expected a list or mapping of poses, found {type(doc).__name__} {doc!r}")


def _is_number_row(v: Any, n: int) -> bool:
    return (
        isinstance(v, Sequence)
        and not isinstance(v, str)
        and len(v) == n
        and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in v)
    )


def _numbered_entries(doc: Mapping[Any, Any]) -> list[Any]:
    """Keys like ``pose1, pose2, ...`` (one common prefix) whose values are poses, in natural order."""
    groups: dict[str, list[Any]] = {}
    for k, v in doc.items():
        if not isinstance(k, str) or _norm(k) in _META_KEYS:
            continue
        m = _NUMBERED_KEY.match(k)
        if m and isinstance(v, (list, tuple, np.ndarray, Mapping)):
            groups.setdefault(m.group(1), []).append(k)
    if len(groups) != 1:
        return []
    return sorted(next(iter(groups.values())), key=natural_sort_key)


def _flatten_mapping(d: Mapping[Any, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in d.items():
        key = prefix + _norm(k)
        if isinstance(v, Mapping) and "data" not in v:
            out.update(_flatten_mapping(v, key))
        else:
            out[key] = v
    return out


def _has_named_fields(d: Mapping[Any, Any]) -> bool:
    """Whether a mapping is one pose given by named fields (it has a translation x under some alias)."""
    flat = _flatten_mapping(d)
    return any(alias in flat for alias in _TRANSLATION_ALIASES["x"])


def _flatten_numbers(value: Any, where: str) -> list[Any]:
    """Numbers of a list, nested list, ndarray or ``{data: [...]}`` in row-major order."""
    if isinstance(value, Mapping):
        if "data" in value:
            return _flatten_numbers(value["data"], where)
        raise DataError(f"{where}: expected a list of numbers, found a mapping with keys {', '.join(map(str, value))}")
    if isinstance(value, np.ndarray):
        return value.ravel().tolist()
    if isinstance(value, (list, tuple)):
        out: list[Any] = []
        for v in value:
            if isinstance(v, (list, tuple, np.ndarray)):
                out.extend(_flatten_numbers(v, where))
            else:
                out.append(v)
        return out
    return [value]


def _value_record(value: Any, source: str, where: str, name: str, spec: PoseSpec) -> _Record:
    if isinstance(value, Mapping) and "data" not in value:
        named = _flatten_mapping(value)
        label = _name_field(named) or name
        return _Record(source, where, label, named=named)
    return _Record(source, where, name, values=_flatten_numbers(value, where))


# ----------------------------------------------------------------------------------------------------------------
# from a record's numbers to a transform
# ----------------------------------------------------------------------------------------------------------------
_TRANSLATION_ALIASES = {
    a: (a, f"t{a}", f"pos{a}", f"position{a}", f"trans{a}", f"translation{a}", f"p{a}") for a in "xyz"
}
_QUATERNION_ALIASES = {
    a: (f"q{a}", f"quat{a}", f"quaternion{a}", f"orientation{a}", f"rotation{a}", f"rot{a}", f"o{a}") for a in "wxyz"
}
_ROTVEC_ALIASES = {
    a: (f"r{a}", f"rvec{a}", f"rotvec{a}", f"rotationvector{a}", f"tu{a}", f"axisangle{a}") for a in "xyz"
}
_EULER_AXIS_ALIASES = {"x": ("rx", "roll"), "y": ("ry", "pitch"), "z": ("rz", "yaw")}


def _layout_size(fmt: str) -> int:
    return {"matrix": 16, "xyz_quat": 7}.get(fmt, 6)


def _layout_description(spec: PoseSpec) -> str:
    if spec.columns is not None:
        return " ".join(spec.columns)
    if spec.format == "matrix":
        return "a 4x4 matrix, " + spec.matrix_order.replace("_", "-")
    if spec.format == "xyz_quat":
        order = spec.quaternion_order or "wxyz"
        return "x y z " + " ".join(f"q{c}" for c in order)
    if spec.format == "xyz_euler":
        return "x y z " + " ".join(f"r{c.lower()}" for c in (spec.euler or "xyz"))
    if spec.format == "pose_vector_yaml":
        return "tx ty tz tux tuy tuz"
    return "x y z rx ry rz"


def _pick(named: Mapping[str, Any], aliases: Sequence[str]) -> str | None:
    found = [a for a in aliases if a in named]
    return found[0] if found else None


def _named_to_values(rec: _Record, spec: PoseSpec) -> list[Any]:
    """Order a record's named fields into the format's positional layout."""
    named = rec.named or {}
    have = ", ".join(named) or "none"
    if spec.columns is not None:
        wanted = [_norm(c) for c in spec.columns]
        if all(w in named for w in wanted):
            return [named[w] for w in wanted]
        if spec.preset is None or spec.format == "matrix":
            missing = [c for c, w in zip(spec.columns, wanted, strict=True) if w not in named]
            raise ConfigError(f"{rec.where}: no column {missing[0]!r} (columns: {have})")
        # a preset's column names are a default only; fall back to standard names below
    if spec.format == "matrix":
        raise ConfigError(
            f"{rec.where}: a matrix pose with named fields needs {spec.what}.columns listing the 16 names row by "
            f"row (fields: {have})"
        )
    out: list[Any] = []
    for a in "xyz":
        key = _pick(named, _TRANSLATION_ALIASES[a])
        if key is None:
            raise ConfigError(
                f"{rec.where}: no column for translation {a} (expected one of "
                f"{', '.join(_TRANSLATION_ALIASES[a][:3])}; columns: {have}); set {spec.what}.columns"
            )
        out.append(named[key])
    if spec.format == "xyz_quat":
        keys = {a: _pick(named, _QUATERNION_ALIASES[a]) for a in "wxyz"}
        if all(keys.values()):
            q_wxyz = [named[keys[a]] for a in "wxyz"]
        elif all(f"q{i}" in named for i in range(1, 5)):
            if spec.quaternion_order is None:
                raise ConfigError(
                    f"{rec.where}: columns q1..q4 do not say which is the scalar part; set "
                    f"{spec.what}.quaternion_order: {_QUAT_CHOICES}"
                )
            q = dict(zip(spec.quaternion_order, (named[f"q{i}"] for i in range(1, 5)), strict=True))
            q_wxyz = [q[a] for a in "wxyz"]
        else:
            raise ConfigError(f"{rec.where}: no quaternion columns (qw qx qy qz or q1..q4; columns: {have})")
        # positional layout of xyz_quat is in quaternion_order; named input is reordered to match
        order = spec.quaternion_order or "wxyz"
        q_map = dict(zip("wxyz", q_wxyz, strict=True))
        return out + [q_map[c] for c in order]
    if spec.format == "xyz_euler":
        seq = spec.euler or ""
        letters = seq.lower()
        if len(set(letters)) != 3:
            raise ConfigError(
                f"{rec.where}: euler {seq!r} repeats an axis, so the angle columns cannot be matched by axis name; "
                f"set {spec.what}.columns"
            )
        for c in letters:
            key = _pick(named, _EULER_AXIS_ALIASES[c])
            if key is None:
                raise ConfigError(
                    f"{rec.where}: no column for the angle about {c} ({' or '.join(_EULER_AXIS_ALIASES[c])}; "
                    f"columns: {have}); set {spec.what}.columns"
                )
            out.append(named[key])
        return out
    for a in "xyz":
        key = _pick(named, _ROTVEC_ALIASES[a])
        if key is None:
            raise ConfigError(
                f"{rec.where}: no column for rotation vector {a} (r{a}; columns: {have}); set {spec.what}.columns"
            )
        out.append(named[key])
    return out


def _numbers(values: Sequence[Any], where: str) -> Array:
    out = np.empty(len(values))
    for i, v in enumerate(values):
        if isinstance(v, bool):
            raise DataError(f"{where}: value {i + 1} is {v!r}, not a number")
        try:
            out[i] = float(v)
        except (TypeError, ValueError):
            raise DataError(f"{where}: value {i + 1} is {str(v)!r}, not a number") from None
    if not np.isfinite(out).all():
        i = int(np.flatnonzero(~np.isfinite(out))[0])
        raise DataError(f"{where}: value {i + 1} is {values[i]!r}, not a finite number")
    return out


def _record_to_transform(rec: _Record, spec: PoseSpec) -> Array:
    length_unit = spec.length_unit or rec.length_unit or "m"
    angle_unit = spec.angle_unit or rec.angle_unit or "rad"
    values = rec.values if rec.named is None else _named_to_values(rec, spec)
    n = len(values)
    fmt = spec.format
    if fmt == "matrix":
        if n not in (16, 12):
            raise DataError(
                f"{rec.where}: expected 16 numbers ({_layout_description(spec)}) or 12 (its top 3 rows), found {n}"
            )
    else:
        expected = 7 if fmt == "xyz_quat" else 6
        if fmt == "xyz_quat" and spec.quaternion_order is None and rec.named is None:
            raise ConfigError(
                f"{rec.where}: format xyz_quat (7 numbers per pose) needs {spec.what}.quaternion_order, "
                f"{_QUAT_CHOICES}; handeyecal does not guess"
            )
        if n != expected:
            raise DataError(f"{rec.where}: expected {expected} numbers ({_layout_description(spec)}), found {n}")
    v = _numbers(values, rec.where)
    if fmt == "matrix":
        if spec.matrix_order == "column_major":
            M = v.reshape(4, n // 4).T
        else:
            M = v.reshape(n // 4, 4)
        if n == 12:
            M = np.vstack([M, [0.0, 0.0, 0.0, 1.0]])
        T = _checked_matrix(M, rec, spec)
        T[:3, 3] *= LENGTH_UNITS[length_unit]
    else:
        t = v[:3] * LENGTH_UNITS[length_unit]
        r = v[3:]
        if fmt == "xyz_quat":
            R = _quaternion_matrix(r, spec.quaternion_order or "wxyz", rec)
        else:
            if angle_unit == "rad":
                _check_radians(r, fmt, rec, spec)
            r = r * ANGLE_UNITS[angle_unit]
            if fmt == "xyz_euler":
                R = Rotation.from_euler(spec.euler, r).as_matrix()
            else:
                R = Rotation.from_rotvec(r).as_matrix()
        T = np.eye(4)
        T[:3, :3] = R
        T[:3, 3] = t
    _check_translation(T, rec, spec, length_unit)
    return T


def _checked_matrix(M: Array, rec: _Record, spec: PoseSpec) -> Array:
    bottom = M[3]
    if np.abs(bottom - [0.0, 0.0, 0.0, 1.0]).max() > 1e-6:
        hint = ""
        if spec.matrix_order == "row_major" and np.abs(M[:3, 3]).max() < 1e-9 and np.abs(bottom[:3]).max() > 0:
            hint = (
                "; the translation sits in the bottom row, so this looks like a column-major matrix "
                f"(libfranka's O_T_EE is column-major): set {spec.what}.matrix_order: column_major"
            )
        raise DataError(
            f"{rec.where}: bottom row of the 4x4 matrix is ({', '.join(f'{x:.6g}' for x in bottom)}), expected "
            f"(0, 0, 0, 1){hint}"
        )
    R = M[:3, :3]
    err = float(np.abs(R.T @ R - np.eye(3)).max())
    if err > MATRIX_ORTHONORMAL_TOL:
        raise DataError(
            f"{rec.where}: the rotation part is not a rotation matrix (max |R^T R - I| = {err:.3g}, tolerance "
            f"{MATRIX_ORTHONORMAL_TOL:g}); is this {spec.matrix_order.replace('_', '-')} 4x4 really a pose?"
        )
    det = float(np.linalg.det(R))
    if det < 0:
        raise DataError(
            f"{rec.where}: the rotation part has determinant {det:.4f}, a reflection, not a rotation "
            "(a left-handed frame or a sign error)"
        )
    T = M.copy()
    T[:3, :3] = project_to_so3(R)  # exact rotation; changes entries by at most ~the printed precision
    return T


def _quaternion_matrix(q_in: Array, order: str, rec: _Record) -> Array:
    q = q_in if order == "wxyz" else q_in[[3, 0, 1, 2]]
    norm = float(np.linalg.norm(q))
    if abs(norm - 1.0) > QUATERNION_NORM_TOL:
        raise DataError(
            f"{rec.where}: quaternion ({', '.join(order)}) = ({', '.join(f'{x:.6g}' for x in q_in)}) has norm "
            f"{norm:.6g}; expected a unit quaternion (renormalised within {QUATERNION_NORM_TOL:g})"
        )
    return Rotation.from_quat(q / norm, scalar_first=True).as_matrix()


def _check_radians(r: Array, fmt: str, rec: _Record, spec: PoseSpec) -> None:
    limit = 2.0 * math.pi + 1e-6
    size = float(np.linalg.norm(r)) if fmt != "xyz_euler" else float(np.abs(r).max())
    if size > limit:
        what = "rotation vector length" if fmt != "xyz_euler" else "angle"
        raise ConfigError(
            f"{rec.where}: {what} {size:.4g} exceeds 2 pi with angle_unit rad; is {spec.what}.angle_unit deg?"
        )


def _check_translation(T: Array, rec: _Record, spec: PoseSpec, length_unit: str) -> None:
    """A translation too long for the declared unit: the config's unit is wrong (a :class:`ConfigError`, exit 2:
    the data are fine, the config misreads them)."""
    t_m = float(np.linalg.norm(T[:3, 3]))
    if t_m > spec.max_translation_m:
        noun = "a camera-to-target pose" if "target" in spec.what else "a robot"
        if length_unit == "m":
            raise ConfigError(
                f"{rec.where}: translation {t_m:.1f} m is implausible for {noun}; is {spec.what}.length_unit mm?"
            )
        raise ConfigError(
            f"{rec.where}: translation {t_m / LENGTH_UNITS[length_unit]:.1f} {length_unit} ({t_m:.1f} m) is "
            f"implausible for {noun}; check {spec.what}.length_unit"
        )


def _check_table_units(T: Array, records: Sequence[_Record], spec: PoseSpec) -> None:
    """Every translation tiny under ``length_unit: mm``: the values are metres (a :class:`ConfigError`)."""
    units = {spec.length_unit or r.length_unit or "m" for r in records}
    if units != {"mm"}:
        return
    t = np.linalg.norm(T[:, :3, 3], axis=1)
    if t.max() < MIN_LARGEST_TRANSLATION_MM_UNIT_M:
        raise ConfigError(
            f"{spec.what}: every translation is below {MIN_LARGEST_TRANSLATION_MM_UNIT_M * 1e3:g} mm (largest "
            f"{t.max() * 1e3:.3g} mm, in {records[int(np.argmax(t))].where}) with length_unit mm; are the values "
            "in metres (length_unit m)?"
        )


# ----------------------------------------------------------------------------------------------------------------
# config helpers (shared with handeyecal.io.config)
# ----------------------------------------------------------------------------------------------------------------
def _did_you_mean(word: str, choices: Sequence[str]) -> str:
    close = difflib.get_close_matches(str(word), [str(c) for c in choices], n=1, cutoff=0.6)
    return f" (did you mean {close[0]!r}?)" if close else ""


def check_keys(block: Mapping[str, Any], valid: Sequence[str], what: str) -> None:
    """Raise :class:`ConfigError` for the first key of ``block`` not in ``valid``, naming it and the valid ones."""
    for key in block:
        if key not in valid:
            raise ConfigError(f"{what}: unknown key {key!r}{_did_you_mean(key, valid)}; valid keys: {', '.join(valid)}")


def _check_choice(what: str, value: Any, choices: Sequence[str], extra: str = "") -> None:
    if value not in choices:
        tail = f" ({extra})" if extra else ""
        raise ConfigError(
            f"{what}: expected one of {', '.join(choices)}{tail}, got {value!r}"
            + (_did_you_mean(value, choices) if isinstance(value, str) else "")
        )


def _check_euler(what: str, seq: Any) -> None:
    ok = isinstance(seq, str) and len(seq) == 3 and (seq.islower() or seq.isupper())
    ok = ok and set(seq.lower()) <= set("xyz") and seq[0].lower() != seq[1].lower() != seq[2].lower()
    if not ok:
        raise ConfigError(
            f"{what}: expected a scipy Euler convention, 3 letters from x, y, z, all lowercase (extrinsic) or all "
            f"uppercase (intrinsic), no axis twice in a row (for example xyz, ZYX, zyz), got {seq!r}"
        )


# ----------------------------------------------------------------------------------------------------------------
# writing: the inverse of load_poses for one-file text layouts
# ----------------------------------------------------------------------------------------------------------------
def pose_rows(T: ArrayLike, spec: PoseSpec) -> tuple[list[str], Array]:
    """The numbers of each pose in ``spec``'s layout and units, and the names of the columns.

    Parameters
    ----------
    T : array_like, shape (N, 4, 4)
        The poses, metres.
    spec : PoseSpec
        ``format`` (``matrix`` with ``matrix_order``, ``xyz_quat`` with ``quaternion_order``, ``xyz_rotvec``,
        ``xyz_euler`` with ``euler``, ``pose_vector_yaml``), ``length_unit`` (default m), ``angle_unit`` (default
        rad), ``columns``, ``invert`` (the file holds the inverses).

    Returns
    -------
    columns : list of str
        The header names (``columns`` when given; empty for ``matrix``).
    rows : ndarray, shape (N, 16), (N, 7) or (N, 6)
    """
    T = np.asarray(T, dtype=np.float64).reshape(-1, 4, 4)
    if spec.invert:
        from ..se3 import invert

        T = invert(T)
    length = 1.0 / LENGTH_UNITS[spec.length_unit or "m"]
    angle = 1.0 / ANGLE_UNITS[spec.angle_unit or "rad"]
    t = T[:, :3, 3] * length
    rot = Rotation.from_matrix(T[:, :3, :3])
    header: list[str] = []
    if spec.format == "matrix":
        M = T.copy()
        M[:, :3, 3] = t
        rows = (np.swapaxes(M, 1, 2) if spec.matrix_order == "column_major" else M).reshape(-1, 16)
    elif spec.format == "xyz_quat":
        q = rot.as_quat(canonical=True, scalar_first=True)  # w x y z
        order = spec.quaternion_order or "wxyz"
        rows = np.column_stack([t, q[:, ["wxyz".index(c) for c in order]]])
        header = ["x", "y", "z", *[f"q{c}" for c in order]]
    elif spec.format in ("xyz_rotvec", "pose_vector_yaml"):
        rows = np.column_stack([t, rot.as_rotvec() * angle])
        header = ["x", "y", "z", "rx", "ry", "rz"]
    else:
        rows = np.column_stack([t, rot.as_euler(spec.euler) * angle])
        header = ["x", "y", "z", *[f"r{c.lower()}" for c in spec.euler]]
    if spec.columns is not None and header:
        header = list(spec.columns)
    return header, rows


def pose_text(T: ArrayLike, spec: PoseSpec, comments: Sequence[str] = (), *, suffix: str = ".txt") -> str:
    """Poses as the text of a pose file that :func:`load_poses` with ``spec`` reads back to the same poses.

    Parameters
    ----------
    T : array_like, shape (N, 4, 4)
        The poses (``T_base_ee``), metres; N = 1 for a one-pose-per-file layout (``files:``).
    spec : PoseSpec
        The layout (:func:`pose_rows`), and ``json_key`` for JSON/YAML files.
    comments : sequence of str
        Lines written first, each after ``# `` (not in JSON, which has no comments).
    suffix : str
        The file kind: ``.json``, ``.yaml``/``.yml`` or text (anything else).

    Returns
    -------
    str
        Text files: ``#`` comment lines, a header row naming the columns (not for ``matrix``), one line per pose,
        numbers separated by commas. JSON/YAML: a list of poses (a single pose for ``files:``), each a list of
        numbers, under ``json_key`` when given (a list of keys splits a 6-number pose into translation and
        rotation); ``pose_vector_yaml``: ViSP's ``data: [tx, ty, tz, tux, tuy, tuz]``. Numbers are written with
        17 significant digits (the round trip is exact to the last bit of the unit conversion).

    Raises
    ------
    ConfigError
        A layout this kind of file cannot hold (``pose_vector_yaml`` in a text or JSON file, several poses in a
        one-pose-per-file layout).
    """
    import json

    header, rows = pose_rows(T, spec)
    suffix = suffix.lower()
    if spec.one_per_file and rows.shape[0] != 1:
        raise ConfigError(f"{spec.what}: one pose per file ('files:'), but {rows.shape[0]} poses to write in one")
    if spec.format == "pose_vector_yaml" and suffix not in (".yaml", ".yml"):
        raise ConfigError(f"{spec.what}: format pose_vector_yaml is a .yaml/.yml file, not {suffix or 'text'}")
    if suffix in (".json", ".yaml", ".yml"):
        poses: list[Any] = [[float(v) for v in row] for row in rows]  # JSON and YAML write repr: exact
        if spec.format == "pose_vector_yaml":
            doc: Any = {"rows": 6, "cols": 1, "data": poses[0]} if spec.one_per_file else [
                {"data": p} for p in poses]
        else:
            doc = poses[0] if spec.one_per_file else poses
        if spec.json_key is not None:
            keys = (spec.json_key,) if isinstance(spec.json_key, str) else tuple(spec.json_key)
            if len(keys) == 1:
                doc = {keys[0]: doc}
            elif len(keys) == 2 and rows.shape[1] == 6:  # ("tvec", "rvec")
                doc = {keys[0]: poses[0][:3], keys[1]: poses[0][3:]}
            else:
                raise ConfigError(f"{spec.what}.json_key: cannot split a pose of {rows.shape[1]} numbers over "
                                  f"{len(keys)} keys")
        if suffix == ".json":
            return json.dumps(doc, indent=1) + "\n"
        import yaml

        return "".join(f"# {c}\n" for c in comments) + yaml.safe_dump(doc, default_flow_style=None, width=4096,
                                                                      sort_keys=False)
    if spec.json_key is not None:
        raise ConfigError(f"{spec.what}: json_key applies to JSON/YAML files; write a .json or .yaml file")
    lines = [f"# {c}" for c in comments]
    if header:
        lines.append(",".join(header))
    lines += [",".join(f"{float(v):.17g}" for v in row) for row in rows]
    return "\n".join(lines) + "\n"


def pose_file_suffix(out: str | os.PathLike[str], spec: PoseSpec, suffix: str | None = None) -> str:
    """The kind of file :func:`write_poses` writes: ``suffix`` if given; for one file, ``out``'s suffix; for one
    file per pose, ``.yaml`` for ``pose_vector_yaml``, ``.json`` with a ``json_key``, else ``.txt``."""
    if suffix is not None:
        return suffix
    if not spec.one_per_file:
        return Path(out).suffix
    return ".yaml" if spec.format == "pose_vector_yaml" else ".json" if spec.json_key is not None else ".txt"


def write_poses(out: str | os.PathLike[str], T: ArrayLike, spec: PoseSpec, comments: Sequence[str] = (),
                suffix: str | None = None) -> list[Path]:
    """Write poses in ``spec``'s layout, atomically: one file, or one file per pose in the folder ``out``.

    Parameters
    ----------
    out : path
        The file (one-file layouts), or the folder (``files:`` layouts: ``pose_00<suffix>``, ``pose_01<suffix>``,
        ..., natural order = pose order). The folder is created.
    T : array_like, shape (N, 4, 4)
    spec : PoseSpec
    comments : sequence of str
    suffix : str, optional
        Kind of the per-pose files (default: ``out``'s own suffix for a file; ``.yaml`` for
        ``pose_vector_yaml``, ``.json`` with a ``json_key``, else ``.txt``, for a folder).

    Returns
    -------
    list of Path
        The files written.
    """
    from .atomic import atomic_write_text

    out = Path(out)
    T = np.asarray(T, dtype=np.float64).reshape(-1, 4, 4)
    suffix = pose_file_suffix(out, spec, suffix)
    if not spec.one_per_file:
        return [atomic_write_text(out, pose_text(T, spec, comments, suffix=suffix))]
    out.mkdir(parents=True, exist_ok=True)
    width = max(2, len(str(T.shape[0] - 1)))
    return [atomic_write_text(out / f"pose_{i:0{width}d}{suffix}", pose_text(T[i : i + 1], spec, comments,
                                                                             suffix=suffix))
            for i in range(T.shape[0])]
