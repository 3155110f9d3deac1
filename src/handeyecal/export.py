"""Export a hand-eye transform for the tools that consume it: ROS 2 tf, URDF, YAML, a plain 4x4 matrix.

Every file names both frames and the direction: the exported transform ``T_parent_child`` is the pose of
``child`` in ``parent`` and maps points from child to parent (``docs/conventions.md``); for ROS it is the
transform from ``frame_id`` (parent) to ``child_frame_id`` (child), which is what tf2 means by a transform with
that header. Translations are in metres and angles in radians. Numbers are written with ``repr`` precision
(17 significant digits where needed), so every file reproduces the matrix to machine precision.

- ``<stem>_static_tf.sh``: ``ros2 run tf2_ros static_transform_publisher`` with the new-style flags
  ``--x --y --z --qx --qy --qz --qw --frame-id --child-frame-id`` (tf2_ros
  ``static_transform_broadcaster_program.cpp``; the positional form is deprecated);
- ``<stem>.launch.py``: a ROS 2 Python launch file running the same node (``launch_ros.actions.Node``);
- ``<stem>.urdf``: a fixed ``<joint>`` with ``<origin xyz rpy>``; URDF's ``rpy`` is roll about the fixed x
  axis, then pitch about fixed y, then yaw about fixed z, i.e. ``R = Rz(yaw) Ry(pitch) Rx(roll)``, scipy's
  extrinsic ``"xyz"`` (URDF XML spec, ``<joint>/<origin>``);
- ``<stem>.yaml``: matrix, translation, both quaternion orders (labelled), rotation vector, rpy, frames;
- ``<stem>_matrix.txt``: the 4x4 matrix (``numpy.loadtxt`` reads it) under a comment header.

When the run's verdict is not "good", every file starts (after the shell script's ``#!`` line) with comment lines
saying so, with the level and its main reasons (:func:`verdict_warning`); the shell script also prints the first
of them to stderr when it runs.
"""

from __future__ import annotations

import datetime as _dt
import json
import os
import re
import shlex
import warnings
from collections.abc import Collection, Mapping, Sequence
from pathlib import Path
from typing import Any
from xml.sax.saxutils import quoteattr

import numpy as np
import yaml
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation

from ._version import __version__
from .errors import InvalidInputError
from .io.atomic import atomic_write_text
from .se3 import as_transforms, quaternion_wxyz, so3_log, transform_fields

__all__ = [
    "EXPORT_FORMATS",
    "matrix_text",
    "ros2_launch_file",
    "ros2_static_tf_command",
    "transform_fields",
    "transform_yaml",
    "urdf_joint",
    "urdf_rpy",
    "verdict_details",
    "verdict_reasons",
    "verdict_warning",
    "write_exports",
]

Array = NDArray[np.float64]

EXPORT_FORMATS = ("sh", "launch", "urdf", "yaml", "txt")

_FRAME_RE = re.compile(r"^[A-Za-z0-9_/][A-Za-z0-9_./-]*$")


# ----------------------------------------------------------------------------------------------------------------
# numbers
# ----------------------------------------------------------------------------------------------------------------
def _f(x: float) -> str:
    """Shortest decimal that reads back as the same double; ``-0.0`` written as ``0.0``."""
    x = float(x)
    return repr(x + 0.0) if x != 0.0 else "0.0"


def _validated(T: ArrayLike, name: str) -> Array:
    return as_transforms(T, name, single=True)


def _check_frame(name: Any, role: str) -> str:
    if not isinstance(name, str) or not _FRAME_RE.match(name):
        raise InvalidInputError(
            f"{role} frame name: expected a ROS frame id (letters, digits, _ . / -, not starting with . or -), "
            f"got {name!r}"
        )
    return name


def urdf_rpy(T: ArrayLike) -> Array:
    """URDF ``rpy`` (roll, pitch, yaw) in radians of a transform's rotation: ``R = Rz(yaw) Ry(pitch) Rx(roll)``.

    Pitch is in [-pi/2, pi/2]. At pitch = +-pi/2 (gimbal lock) the split between roll and yaw is not unique;
    scipy picks one and the recomposed rotation is still exact.
    """
    R = np.asarray(T, dtype=np.float64)[:3, :3]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # scipy's gimbal-lock notice; the angles stay valid
        return Rotation.from_matrix(R).as_euler("xyz")


def _provenance(provenance: Mapping[str, Any] | None) -> dict[str, Any]:
    """Provenance entries, with the generator first; values that YAML cannot hold become strings."""
    out: dict[str, Any] = {"generator": f"handeyecal {__version__}"}
    for k, v in (provenance or {}).items():
        out[str(k)] = v if isinstance(v, (str, int, float, bool, type(None))) else str(v)
    return out


_LEVEL_TEXT = {"good": "GOOD", "usable": "USABLE (not good)", "do_not_use": "DO NOT USE"}


def verdict_reasons(
    verdict: Mapping[str, Any] | None, limit: int | None = None, *, skip_codes: Collection[str] = ()
) -> list[str]:
    """The verdict's reasons as one line of text each, those that decided the level first.

    Reads ``verdict["details"]`` (a list of ``{grade, code, what, value, limit, cause, advice, views}``) where
    present: each detail becomes ``what: value (limit); likely cause: ...; advice`` with the details of the
    verdict's own grade first; else ``verdict["reasons"]`` (strings) as they are.

    Parameters
    ----------
    verdict : mapping or None
        ``result.json``'s ``verdict``.
    limit : int, optional
        At most this many reasons.
    skip_codes : collection of str
        Leave out the reasons that restate these findings (a detail with that ``code``, a reason text starting
        ``code:``), for a caller that prints the findings themselves.

    Returns
    -------
    list of str
    """
    lines = []
    for text, cause, advice in verdict_details(verdict, skip_codes=skip_codes):
        if cause:
            text += f"; likely cause: {cause}"
        if advice:
            text += f"; {advice}"
        lines.append(text)
    return lines[:limit] if limit is not None else lines


def verdict_details(
    verdict: Mapping[str, Any] | None, *, skip_codes: Collection[str] = ()
) -> list[tuple[str, str | None, str | None]]:
    """The verdict's reasons as ``(text, likely cause, advice)``, those of the verdict's own grade first.

    ``text`` is ``what: value (limit) (views ...)`` of a ``verdict["details"]`` entry; without details (an older
    ``result.json``), each of ``verdict["reasons"]`` with no cause or advice. ``skip_codes``: as for
    :func:`verdict_reasons`.
    """
    if not verdict:
        return []
    details = verdict.get("details")
    if not details:
        return [(" ".join(str(r).split()), None, None) for r in verdict.get("reasons") or []
                if str(r).split(":", 1)[0] not in skip_codes]
    level = verdict.get("level")
    ordered = [d for d in details if d.get("grade") == level] + [d for d in details if d.get("grade") != level]
    out = []
    for d in ordered:
        if d.get("code") in skip_codes:
            continue
        text = str(d.get("what") or d.get("code") or "")
        if d.get("title"):  # a finding: its plain headline, then its code
            text = f"{d['title']} ({text})"
        if d.get("value") not in (None, ""):
            text += f": {d['value']}"
        if d.get("limit") not in (None, ""):
            text += f" ({d['limit']})"
        if d.get("views"):
            text += f" (views {', '.join(map(str, d['views']))})"
        clean = [" ".join(str(v).split()) if v else None for v in (d.get("cause"), d.get("advice"))]
        out.append((" ".join(text.split()), clean[0], clean[1]))
    return out


def verdict_warning(verdict: Mapping[str, Any] | None, *, n_reasons: int = 3) -> str:
    """Warning text for the head of an export file when the verdict is not "good" (empty when it is, or absent).

    One line naming the level and what it means for the transform, then the main reasons (``n_reasons`` at most,
    :func:`verdict_reasons`), one per line, without comment markers: each format adds its own.
    """
    if not verdict or verdict.get("level") in (None, "good"):
        return ""
    level = verdict["level"]
    what = ("do not put this transform on a robot" if level == "do_not_use"
            else "check the reasons before relying on this transform")
    lines = [f"WARNING: handeyecal verdict {_LEVEL_TEXT.get(level, level.upper())}: {what}. "
             "Main reasons (result.json and report.html say more):"]
    lines += [f"- {r}" for r in verdict_reasons(verdict, n_reasons)]
    return "\n".join(lines)


def _header(
    parent: str,
    child: str,
    comment: str,
    provenance: Mapping[str, Any] | None,
    *,
    with_provenance: bool = True,
    warning: str = "",
) -> list[str]:
    """Comment lines (``# ...``): the verdict's ``warning`` if any, then the transform, its frames and units,
    then the provenance."""
    lines = [
        *(warning.splitlines() if warning else []),
        f"T_{parent}_{child}: the pose of frame '{child}' in frame '{parent}' (maps points {child} -> {parent}).",
        "Translation in metres, angles in radians.",
    ]
    if comment:
        lines.extend(comment.splitlines())
    if with_provenance:
        lines.extend(f"{k}: {v}" for k, v in _provenance(provenance).items())
    return [f"# {' '.join(line.split())}".rstrip() for line in lines]


# ----------------------------------------------------------------------------------------------------------------
# one string per format
# ----------------------------------------------------------------------------------------------------------------
def _static_tf_args(T: Array, parent: str, child: str) -> list[str]:
    q = quaternion_wxyz(T)
    t = T[:3, 3]
    return [
        "--x", _f(t[0]), "--y", _f(t[1]), "--z", _f(t[2]),
        "--qx", _f(q[1]), "--qy", _f(q[2]), "--qz", _f(q[3]), "--qw", _f(q[0]),
        "--frame-id", parent, "--child-frame-id", child,
    ]  # fmt: skip


def ros2_static_tf_command(
    T_parent_child: ArrayLike,
    parent: str,
    child: str,
    *,
    comment: str = "",
    provenance: Mapping[str, Any] | None = None,
    warning: str = "",
) -> str:
    """A POSIX shell script running ``ros2 run tf2_ros static_transform_publisher`` for the transform.

    Parameters
    ----------
    T_parent_child : array_like, shape (4, 4)
        Pose of ``child`` in ``parent`` (metres).
    parent, child : str
        ROS frame ids (``frame_id`` and ``child_frame_id``), for example ``"tool0"`` and
        ``"camera_color_optical_frame"``.
    comment : str
        Extra comment lines for the header.
    provenance : mapping, optional
        Key-value pairs written into the header (command line, time, input hash, ...).
    warning : str
        Lines written first, as comments (:func:`verdict_warning`); the script also prints the verdict to stderr
        when it runs.
    """
    T = _validated(T_parent_child, f"T_{parent}_{child}")
    parent, child = _check_frame(parent, "parent"), _check_frame(child, "child")
    args = ["ros2", "run", "tf2_ros", "static_transform_publisher", *_static_tf_args(T, parent, child)]
    lines = ["#!/bin/sh", *_header(parent, child, comment, provenance, warning=warning)]
    if warning:
        first = warning.splitlines()[0].split(". ")[0]
        lines.append("echo " + shlex.quote(f"handeyecal: {first} (the reasons are at the top of this script)") + " >&2")
    lines.append("exec " + " ".join(map(shlex.quote, args)))
    return "\n".join(lines) + ' "$@"\n'


def ros2_launch_file(
    T_parent_child: ArrayLike,
    parent: str,
    child: str,
    *,
    node_name: str | None = None,
    comment: str = "",
    provenance: Mapping[str, Any] | None = None,
    warning: str = "",
) -> str:
    """A ROS 2 Python launch file publishing the transform with ``tf2_ros static_transform_publisher``.

    Parameters are as in :func:`ros2_static_tf_command` (the ``warning`` comes first, above the docstring);
    ``node_name`` defaults to
    ``<parent>_to_<child>_static_tf`` with characters that ROS names do not allow replaced by ``_``.
    """
    T = _validated(T_parent_child, f"T_{parent}_{child}")
    parent, child = _check_frame(parent, "parent"), _check_frame(child, "child")
    if node_name is None:
        node_name = re.sub(r"[^A-Za-z0-9_]", "_", f"{parent}_to_{child}_static_tf").strip("_")
        if not node_name or node_name[0].isdigit():
            node_name = "n_" + node_name
    if not re.match(r"^[A-Za-z_][A-Za-z0-9_]*$", node_name):
        raise InvalidInputError(f"node_name: expected a ROS node name ([A-Za-z_][A-Za-z0-9_]*), got {node_name!r}")
    args = _static_tf_args(T, parent, child)
    # one flag and its value per line; json.dumps gives a valid (double-quoted) Python literal for ASCII text
    arg_lines = "".join(
        f"                    {json.dumps(args[k])}, {json.dumps(args[k + 1])},\n" for k in range(0, len(args), 2)
    )
    header = "\n".join(_header(parent, child, comment, provenance))
    first = "".join(f"# {line}\n" for line in warning.splitlines()) if warning else ""
    return (
        f"{first}"
        f'"""Static transform from handeyecal: {parent} -> {child}."""\n'
        f"{header}\n"
        "from launch import LaunchDescription\n"
        "from launch_ros.actions import Node\n"
        "\n"
        "\n"
        "def generate_launch_description():\n"
        "    return LaunchDescription(\n"
        "        [\n"
        "            Node(\n"
        '                package="tf2_ros",\n'
        '                executable="static_transform_publisher",\n'
        f"                name={json.dumps(node_name)},\n"
        "                arguments=[\n"
        f"{arg_lines}"
        "                ],\n"
        "            ),\n"
        "        ]\n"
        "    )\n"
    )


def urdf_joint(
    T_parent_child: ArrayLike,
    parent: str,
    child: str,
    *,
    joint_name: str | None = None,
    comment: str = "",
    provenance: Mapping[str, Any] | None = None,
    warning: str = "",
) -> str:
    """A URDF fixed ``<joint>`` placing link ``child`` in link ``parent`` (paste into the robot description).

    ``<origin xyz="x y z" rpy="roll pitch yaw"/>`` with ``R = Rz(yaw) Ry(pitch) Rx(roll)`` (see :func:`urdf_rpy`).
    ``joint_name`` defaults to ``<parent>_to_<child>``. The returned text is a well-formed XML fragment: a comment
    followed by one ``<joint>`` element.
    """
    T = _validated(T_parent_child, f"T_{parent}_{child}")
    parent, child = _check_frame(parent, "parent"), _check_frame(child, "child")
    joint_name = joint_name or f"{parent}_to_{child}".replace("/", "_")
    xyz = " ".join(_f(v) for v in T[:3, 3])
    rpy = " ".join(_f(v) for v in urdf_rpy(T))
    header = "\n".join(f"  {line[2:]}" for line in _header(parent, child, comment, provenance, warning=warning))
    header = header.replace("--", "- -")  # "--" is not allowed inside an XML comment
    return (
        f"<!--\n{header}\n  rpy: roll, pitch, yaw about the fixed x, y, z axes: R = Rz(yaw) Ry(pitch) Rx(roll)\n-->\n"
        f'<joint name={quoteattr(joint_name)} type="fixed">\n'
        f"  <parent link={quoteattr(parent)}/>\n"
        f"  <child link={quoteattr(child)}/>\n"
        f'  <origin xyz="{xyz}" rpy="{rpy}"/>\n'
        "</joint>\n"
    )


def _transform_block(T: Array, parent: str, child: str) -> dict[str, Any]:
    q = quaternion_wxyz(T)
    return {
        "transform": f"T_{parent}_{child}",
        "parent_frame": parent,
        "child_frame": child,
        "meaning": f"pose of '{child}' in '{parent}'; maps points {child} -> {parent}",
        "matrix": [[float(v) for v in row] for row in T],
        "translation_m": [float(v) for v in T[:3, 3]],
        "quaternion_wxyz": [float(v) for v in q],
        "quaternion_xyzw": [float(v) for v in q[[1, 2, 3, 0]]],
        "rotation_vector_rad": [float(v) for v in so3_log(T[:3, :3])],
        "rpy_rad": [float(v) for v in urdf_rpy(T)],
    }


def transform_yaml(
    T_parent_child: ArrayLike,
    parent: str,
    child: str,
    *,
    other: tuple[ArrayLike, str, str] | None = None,
    comment: str = "",
    provenance: Mapping[str, Any] | None = None,
    warning: str = "",
) -> str:
    """YAML with the transform in every common form, each labelled with its convention and unit.

    Keys: ``transform`` (``T_parent_child``), ``parent_frame``, ``child_frame``, ``meaning``, ``matrix`` (4x4,
    row-major), ``translation_m``, ``quaternion_wxyz``, ``quaternion_xyzw``, ``rotation_vector_rad``, ``rpy_rad``
    (URDF roll, pitch, yaw). ``other`` = ``(T, parent, child)`` adds the second unknown of the calibration (for
    example ``T_base_target``) under ``other``. ``provenance`` is written under ``provenance``.
    """
    T = _validated(T_parent_child, f"T_{parent}_{child}")
    parent, child = _check_frame(parent, "parent"), _check_frame(child, "child")
    doc = _transform_block(T, parent, child)
    if other is not None:
        T_o, p_o, c_o = other
        doc["other"] = _transform_block(
            _validated(T_o, f"T_{p_o}_{c_o}"), _check_frame(p_o, "other parent"), _check_frame(c_o, "other child")
        )
    doc["provenance"] = _provenance(provenance)
    header = "\n".join(_header(parent, child, comment, None, with_provenance=False, warning=warning))
    body = yaml.safe_dump(doc, sort_keys=False, default_flow_style=None, width=120, allow_unicode=True)
    return f"{header}\n# rpy_rad: URDF roll, pitch, yaw about fixed x, y, z: R = Rz(yaw) Ry(pitch) Rx(roll)\n{body}"


def matrix_text(
    T_parent_child: ArrayLike,
    parent: str,
    child: str,
    *,
    other: tuple[ArrayLike, str, str] | None = None,
    comment: str = "",
    provenance: Mapping[str, Any] | None = None,
    warning: str = "",
) -> str:
    """The 4x4 matrix as text, one row per line, under ``#`` comments naming the frames and units.

    ``numpy.loadtxt`` reads the 4x4 back (``other``, if given, follows as a second commented block, so loadtxt
    then returns an (8, 4) array: the first 4 rows are ``T_parent_child``).
    """
    T = _validated(T_parent_child, f"T_{parent}_{child}")
    parent, child = _check_frame(parent, "parent"), _check_frame(child, "child")
    lines = _header(parent, child, comment, provenance, warning=warning)
    lines += ["# 4x4 homogeneous matrix, row-major: [R t; 0 0 0 1]"]
    lines += [" ".join(f"{v: .17g}" for v in row) for row in T]
    if other is not None:
        T_o, p_o, c_o = other
        T_o = _validated(T_o, f"T_{p_o}_{c_o}")
        lines += [f"# T_{p_o}_{c_o}: the pose of frame '{c_o}' in frame '{p_o}' (maps points {c_o} -> {p_o})"]
        lines += [" ".join(f"{v: .17g}" for v in row) for row in T_o]
    return "\n".join(lines) + "\n"


# ----------------------------------------------------------------------------------------------------------------
# all at once
# ----------------------------------------------------------------------------------------------------------------
def write_exports(
    out_dir: str | os.PathLike[str],
    T_parent_child: ArrayLike,
    parent: str,
    child: str,
    *,
    other: tuple[ArrayLike, str, str] | None = None,
    stem: str = "hand_eye",
    formats: Sequence[str] = EXPORT_FORMATS,
    comment: str = "",
    provenance: Mapping[str, Any] | None = None,
    warning: str = "",
) -> list[Path]:
    """Write the transform in every export format, each file atomically.

    Parameters
    ----------
    out_dir : path
        Directory (created if missing).
    T_parent_child : array_like, shape (4, 4)
        The hand-eye transform, pose of ``child`` in ``parent``: ``T_ee_cam`` (eye-in-hand, parent the flange or
        TCP frame such as ``"tool0"``) or ``T_base_cam`` (eye-to-hand), metres.
    parent, child : str
        Frame names as the consumer knows them (ROS frame ids / URDF link names).
    other : (T, parent, child), optional
        The calibration's second unknown (``T_base_target`` or ``T_ee_target``), added to the YAML and text files.
    stem : str
        File name stem.
    formats : sequence of {"sh", "launch", "urdf", "yaml", "txt"}
    comment : str
        Extra comment lines for every file.
    provenance : mapping, optional
        Written into every file (defaults add the handeyecal version and the UTC time).
    warning : str
        The verdict's warning (:func:`verdict_warning`), written as the first comment lines of every file.

    Returns
    -------
    list of Path
        The files written, in the order of ``formats``.
    """
    bad = [f for f in formats if f not in EXPORT_FORMATS]
    if bad:
        raise InvalidInputError(f"formats: unknown {bad[0]!r}; expected some of {', '.join(EXPORT_FORMATS)}")
    if not re.match(r"^[A-Za-z0-9_.-]+$", stem):
        raise InvalidInputError(f"stem: expected a plain file name stem, got {stem!r}")
    prov = {"written_utc": _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")}
    prov.update(provenance or {})
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    writers = {
        "sh": (
            f"{stem}_static_tf.sh",
            lambda: ros2_static_tf_command(T_parent_child, parent, child, comment=comment, provenance=prov,
                                           warning=warning),
            0o755,
        ),
        "launch": (
            f"{stem}.launch.py",
            lambda: ros2_launch_file(T_parent_child, parent, child, comment=comment, provenance=prov,
                                     warning=warning),
            None,
        ),
        "urdf": (
            f"{stem}.urdf",
            lambda: urdf_joint(T_parent_child, parent, child, comment=comment, provenance=prov,
                               warning=warning),
            None,
        ),
        "yaml": (
            f"{stem}.yaml",
            lambda: transform_yaml(T_parent_child, parent, child, other=other, comment=comment,
                                   provenance=prov, warning=warning),
            None,
        ),
        "txt": (
            f"{stem}_matrix.txt",
            lambda: matrix_text(T_parent_child, parent, child, other=other, comment=comment,
                                provenance=prov, warning=warning),
            None,
        ),
    }
    # build every text first: a bad input fails before any file is touched
    texts = [(writers[f][0], writers[f][1](), writers[f][2]) for f in formats]
    return [atomic_write_text(out / name, text, mode=mode) for name, text, mode in texts]
