"""Load camera intrinsics into :class:`handeyecal.camera.CameraModel`; save them as OpenCV FileStorage YAML and as
ROS ``camera_info`` YAML.

Readable sources (the key names are matched as listed; a file holding two different values under two aliases is
rejected rather than one picked):

- OpenCV FileStorage YAML or XML: ``camera_matrix`` / ``K`` / ``cameraMatrix`` / ``Intrinsic`` and
  ``distortion_coefficients`` / ``D`` / ``distCoeffs`` / ``Distortion``, image size from ``image_width`` and
  ``image_height`` or ``ImageSize: [w, h]``. Both ``%YAML:1.0`` (OpenCV 3/4) and ``%YAML 1.2`` (OpenCV 5) files.
- ROS ``camera_info`` YAML (camera_calibration_parsers): ``camera_matrix: {rows, cols, data}``,
  ``distortion_coefficients: {data}``, ``distortion_model``: ``plumb_bob`` (k1 k2 p1 p2 k3),
  ``rational_polynomial`` (k1 k2 p1 p2 k3 k4 k5 k6) or ``equidistant`` (OpenCV fisheye k1..k4).
- Kalibr camchain YAML (``intrinsics: [fu, fv, pu, pv]``, ``distortion_model: radtan | equidistant``,
  ``distortion_coeffs``, ``resolution``), top level or under a single ``camN`` key.
- ViSP XML (``vpXmlParserCamera``): ``px, py, u0, v0`` and, for ``perspectiveProjWithDistortion``, ``kud``.
  ViSP's model is ``x' = x (1 + kud r^2)`` on normalised coordinates (``vpCameraParameters.h``), which is
  exactly OpenCV's radial model with ``k1 = kud`` and every other coefficient 0, so it converts without loss.
  (``kdu`` is ViSP's approximate inverse and is not needed.) The Kannala-Brandt model is not converted.
- JSON: the same keys, for example the Franka capture ``data.json`` (``camera_intrinsics``, ``dist_coeffs``),
  or ``fx, fy, cx, cy``.
- An inline mapping from the config: ``{K: [[fx, 0, cx], [0, fy, cy], [0, 0, 1]], dist: [...], model: pinhole}``.

Four coefficients are either pinhole ``(k1, k2, p1, p2)`` or fisheye ``(k1, k2, k3, k4)``: when neither the file
nor the caller says which, loading fails instead of guessing.
"""

from __future__ import annotations

import json
import os
import xml.etree.ElementTree as ET
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..camera import CameraModel
from ..errors import ConfigError, DataError, InvalidInputError
from . import parse_yaml, read_text, to_float
from .atomic import atomic_write_text

__all__ = ["camera_info_yaml_text", "load_intrinsics", "save_intrinsics_yaml"]

_K_KEYS = (
    "camera_matrix",
    "K",
    "cameraMatrix",
    "CameraMatrix",
    "Intrinsic",
    "intrinsic",
    "intrinsic_matrix",
    "camera_intrinsics",
    "mtx",
)
_DIST_KEYS = (
    "distortion_coefficients",
    "D",
    "dist",
    "distCoeffs",
    "dist_coeffs",
    "Distortion",
    "distortion",
    "distortion_coeffs",
)
_WIDTH_KEYS = ("image_width", "width", "imageWidth")
_HEIGHT_KEYS = ("image_height", "height", "imageHeight")
_SIZE_KEYS = ("ImageSize", "image_size", "imageSize", "resolution")
# distortion-model names -> our camera model
_DIST_MODELS = {
    "plumb_bob": "pinhole",
    "rational_polynomial": "pinhole",
    "radtan": "pinhole",
    "pinhole": "pinhole",
    "none": "pinhole",
    "equidistant": "fisheye",
    "fisheye": "fisheye",
    "kannala_brandt": "fisheye",
}


def load_intrinsics(
    source: str | os.PathLike[str] | Mapping[str, Any],
    *,
    model: str | None = None,
    base_dir: str | os.PathLike[str] = ".",
    what: str = "camera.intrinsics",
) -> CameraModel:
    """Read intrinsics from a file or an inline mapping.

    Parameters
    ----------
    source : path or mapping
        A file (``.yaml``/``.yml``, ``.xml``, ``.json``; see the module docstring) or an inline mapping.
    model : {"pinhole", "fisheye"}, optional
        The camera model the caller expects. It settles the 4-coefficient ambiguity; if the file states a
        different model, loading fails.
    base_dir : path
        Directory a relative ``source`` refers to.
    what : str
        Name of the config key, for messages.

    Returns
    -------
    CameraModel
        ``K`` (3, 3) in pixels, ``dist`` in OpenCV order, image size (0 when the file has none).

    Raises
    ------
    ConfigError
        Missing file, missing or ambiguous keys, an unsupported distortion model.
    DataError
        Values that are not a valid camera (for example a K that is not upper triangular).
    """
    if model is not None and model not in ("pinhole", "fisheye"):
        raise ConfigError(f"{what}: model must be 'pinhole' or 'fisheye', got {model!r}")
    if isinstance(source, Mapping):
        return _from_mapping(source, what, model)
    if not isinstance(source, (str, os.PathLike)):
        raise ConfigError(f"{what}: expected a file name or a mapping with K and dist, got {source!r}")
    p = Path(os.path.expanduser(str(source)))
    path = p if p.is_absolute() else Path(base_dir) / p
    text = read_text(path, what)
    suffix = path.suffix.lower()
    display = path.name
    if suffix == ".xml":
        try:
            root = ET.fromstring(text)
        except ET.ParseError as exc:
            raise ConfigError(f"{display}: invalid XML: {exc}") from None
        if root.tag == "opencv_storage":
            return _from_mapping(_opencv_xml_to_dict(root, display), display, model)
        if root.find("camera") is not None:
            return _from_visp_xml(root, display, model)
        raise ConfigError(
            f"{display}: XML root <{root.tag}> is neither OpenCV FileStorage (<opencv_storage>) nor ViSP (<camera>)"
        )
    if suffix == ".json":
        try:
            doc = json.loads(text)
        except json.JSONDecodeError as exc:
            raise ConfigError(f"{display} line {exc.lineno}: invalid JSON: {exc.msg}") from None
    else:
        doc = parse_yaml(text, display)
    if not isinstance(doc, Mapping):
        raise ConfigError(f"{display}: expected a mapping of intrinsics keys, found {type(doc).__name__}")
    return _from_mapping(doc, display, model)


def save_intrinsics_yaml(camera: CameraModel, path: str | os.PathLike[str]) -> Path:
    """Write ``camera`` as an OpenCV FileStorage YAML file, atomically.

    Keys: ``image_width``, ``image_height``, ``camera_matrix`` (3x3), ``distortion_coefficients`` (1xD),
    ``distortion_model`` (ROS names: ``plumb_bob`` for 0/4/5 pinhole coefficients, padded to 5 with zeros, which
    is the same model; ``rational_polynomial`` for 8; ``equidistant`` for fisheye) and ``camera_model``
    (``pinhole`` or ``fisheye``). Readable by ``cv2.FileStorage`` and by :func:`load_intrinsics`.

    Returns
    -------
    Path
        The file written.
    """
    return atomic_write_text(path, intrinsics_yaml_text(camera))


def _ros_distortion(camera: CameraModel) -> tuple[str, np.ndarray]:
    """ROS ``distortion_model`` name and coefficients (D,): ``equidistant`` (fisheye k1..k4),
    ``rational_polynomial`` (8) or ``plumb_bob`` (k1 k2 p1 p2 k3, fewer padded with zeros)."""
    dist = np.asarray(camera.dist, dtype=np.float64).ravel()
    if camera.model == "fisheye":
        return "equidistant", dist
    if dist.size == 8:
        return "rational_polynomial", dist
    return "plumb_bob", np.concatenate([dist, np.zeros(5 - dist.size)])


def intrinsics_yaml_text(
    camera: CameraModel,
    comment: str = "Camera intrinsics written by handeyecal. K in pixels; distortion in OpenCV order.",
) -> str:
    """The OpenCV FileStorage YAML text of :func:`save_intrinsics_yaml`, with ``comment`` as its first comment."""
    import cv2  # IO side only; the math core never imports OpenCV

    dist_model, dist = _ros_distortion(camera)
    fs = cv2.FileStorage("intrinsics.yaml", cv2.FILE_STORAGE_WRITE | cv2.FILE_STORAGE_MEMORY
                         | cv2.FILE_STORAGE_FORMAT_YAML)
    fs.writeComment(comment)
    fs.write("image_width", int(camera.width))
    fs.write("image_height", int(camera.height))
    fs.write("camera_model", camera.model)
    fs.write("camera_matrix", np.asarray(camera.K, dtype=np.float64))
    fs.write("distortion_model", dist_model)
    fs.write("distortion_coefficients", dist.reshape(1, -1))
    return fs.releaseAndGetString()


def camera_info_yaml_text(camera: CameraModel, camera_name: str = "camera", comment: str = "") -> str:
    """ROS ``camera_info`` YAML (the ``camera_calibration_parsers`` layout ``camera_info_manager`` loads).

    ``distortion_model``: ``plumb_bob`` (k1 k2 p1 p2 k3; fewer coefficients padded with zeros),
    ``rational_polynomial`` (8) or ``equidistant`` (fisheye k1..k4). Unrectified monocular camera: identity
    ``rectification_matrix``, ``projection_matrix = [K | 0]``. :func:`load_intrinsics` reads it back exactly.

    Parameters
    ----------
    camera : CameraModel
    camera_name : str
        ``camera_name`` field (the camera's ROS name, usually its frame or driver name).
    comment : str
        Comment lines at the top.
    """
    model, dist = _ros_distortion(camera)
    K = np.asarray(camera.K, dtype=np.float64)
    P = np.concatenate([K, np.zeros((3, 1))], axis=1)

    def mat(name: str, a: np.ndarray) -> str:
        data = ", ".join(repr(float(v)) for v in a.ravel())
        return f"{name}:\n  rows: {a.shape[0]}\n  cols: {a.shape[1]}\n  data: [{data}]\n"

    head = "".join(f"# {line}\n" for line in comment.splitlines() if comment)
    return (
        head
        + f"image_width: {int(camera.width)}\nimage_height: {int(camera.height)}\ncamera_name: {camera_name}\n"
        + mat("camera_matrix", K)
        + f"distortion_model: {model}\n"
        + mat("distortion_coefficients", dist.reshape(1, -1))
        + mat("rectification_matrix", np.eye(3))
        + mat("projection_matrix", P)
    )


# ----------------------------------------------------------------------------------------------------------------
# helpers
# ----------------------------------------------------------------------------------------------------------------
def _lookup(d: Mapping[str, Any], keys: Sequence[str], display: str, what: str) -> tuple[str | None, Any]:
    """The value under the first present alias; two aliases with different values is an error."""
    found = [(k, d[k]) for k in keys if k in d and d[k] is not None]
    if not found:
        return None, None
    k0, v0 = found[0]
    for k, v in found[1:]:
        try:
            same = np.array_equal(np.asarray(_plain(v), dtype=object), np.asarray(_plain(v0), dtype=object))
        except ValueError:
            same = False
        if not same:
            raise ConfigError(f"{display}: both {k0!r} and {k!r} give the {what}, with different values; keep one")
    return k0, v0


def _plain(v: Any) -> Any:
    if isinstance(v, Mapping) and "data" in v:
        return _plain(v["data"])
    if isinstance(v, np.ndarray):
        return v.tolist()
    return v


def _numbers(value: Any, where: str) -> np.ndarray:
    v = _plain(value)
    if isinstance(v, (int, float, str)) and not isinstance(v, bool):
        v = [v]
    try:
        arr = np.array(v, dtype=object).ravel()
    except ValueError:
        raise ConfigError(f"{where}: expected a list or matrix of numbers, got {value!r}") from None
    return np.array([to_float(x, where) for x in arr], dtype=np.float64)


def _camera_matrix(value: Any, where: str) -> np.ndarray:
    k = _numbers(value, where)
    if k.size != 9:
        raise ConfigError(f"{where}: expected a 3x3 camera matrix (9 numbers), got {k.size}")
    return k.reshape(3, 3)


def _int(value: Any, where: str) -> int:
    x = to_float(value, where)
    if x != int(x) or x < 0:
        raise ConfigError(f"{where}: expected a non-negative whole number of pixels, got {value!r}")
    return int(x)


def _from_mapping(d: Mapping[str, Any], display: str, model: str | None) -> CameraModel:
    # Kalibr camchain: a single camN entry, or its fields at the top level
    cams = [k for k in d if isinstance(k, str) and k.startswith("cam") and k[3:].isdigit()]
    if cams and not any(k in d for k in _K_KEYS):
        if len(cams) != 1:
            raise ConfigError(f"{display}: holds {len(cams)} cameras ({', '.join(cams)}); give a file with one camera")
        return _from_mapping(d[cams[0]], f"{display} ({cams[0]})", model)

    # camera matrix
    k_key, k_val = _lookup(d, _K_KEYS, display, "camera matrix")
    if k_key is not None:
        K = _camera_matrix(k_val, f"{display}: {k_key}")
    elif "intrinsics" in d and not isinstance(d["intrinsics"], (str, Mapping)):
        fu, fv, pu, pv = _four(d["intrinsics"], f"{display}: intrinsics (Kalibr fu, fv, pu, pv)")
        K = np.array([[fu, 0.0, pu], [0.0, fv, pv], [0.0, 0.0, 1.0]])
    elif all(k in d for k in ("fx", "fy", "cx", "cy")):
        K = np.array(
            [
                [
                    to_float(d["fx"], f"{display}: fx"),
                    to_float(d.get("skew", 0.0), f"{display}: skew"),
                    to_float(d["cx"], f"{display}: cx"),
                ],
                [0.0, to_float(d["fy"], f"{display}: fy"), to_float(d["cy"], f"{display}: cy")],
                [0.0, 0.0, 1.0],
            ]
        )
    else:
        keys = ", ".join(map(str, d)) or "none"
        raise ConfigError(
            f"{display}: no camera matrix; expected one of {', '.join(_K_KEYS)} (or fx, fy, cx, cy); keys: {keys}"
        )

    # distortion
    d_key, d_val = _lookup(d, _DIST_KEYS, display, "distortion coefficients")
    if d_key is None:
        raise ConfigError(
            f"{display}: no distortion coefficients; expected one of {', '.join(_DIST_KEYS)} "
            "(write dist: [] for a camera without distortion)"
        )
    plain = _plain(d_val)
    empty = isinstance(plain, (list, tuple)) and len(plain) == 0
    dist = np.zeros(0) if empty else _numbers(d_val, f"{display}: {d_key}")

    # model: distortion_model (ROS, Kalibr) decides; model / camera_model name the projection, where "pinhole" is
    # also Kalibr's name for the projection of an equidistant (fisheye) camera
    file_model = None
    if "distortion_model" in d and isinstance(d["distortion_model"], str):
        name = d["distortion_model"].strip().lower()
        if name not in _DIST_MODELS:
            raise ConfigError(
                f"{display}: distortion_model {d['distortion_model']!r} is not supported; known: "
                f"{', '.join(_DIST_MODELS)}"
            )
        file_model = _DIST_MODELS[name]
    for key in ("model", "camera_model"):
        if key in d and isinstance(d[key], str):
            name = d[key].strip().lower()
            if name not in ("pinhole", "fisheye"):
                raise ConfigError(f"{display}: {key} {d[key]!r} is not supported; known: pinhole, fisheye")
            if file_model is None:
                file_model = name
            elif name == "fisheye" and file_model != "fisheye":
                raise ConfigError(
                    f"{display}: {key} 'fisheye' contradicts distortion_model {d.get('distortion_model')!r}"
                )
    if model is not None and file_model is not None and model != file_model:
        raise ConfigError(f"{display}: the file describes a {file_model} camera but camera.model is {model}")
    cam_model = file_model or model
    if cam_model is None:
        if dist.size == 4:
            raise ConfigError(
                f"{display}: 4 distortion coefficients are pinhole (k1 k2 p1 p2) or fisheye (k1 k2 k3 k4) and the "
                "file does not say which; set camera.model: pinhole or fisheye"
            )
        cam_model = "pinhole"
    if cam_model == "pinhole" and dist.size in (12, 14):
        if np.any(dist[8:]):
            raise ConfigError(
                f"{display}: {dist.size} distortion coefficients with non-zero thin-prism/tilt terms "
                f"({', '.join(f'{x:.4g}' for x in dist[8:])}); handeyecal models at most 8 (k1..k6, p1, p2)"
            )
        dist = dist[:8]

    # image size
    width = height = 0
    w_key, w_val = _lookup(d, _WIDTH_KEYS, display, "image width")
    h_key, h_val = _lookup(d, _HEIGHT_KEYS, display, "image height")
    if w_key is not None and h_key is not None:
        width, height = _int(w_val, f"{display}: {w_key}"), _int(h_val, f"{display}: {h_key}")
    else:
        s_key, s_val = _lookup(d, _SIZE_KEYS, display, "image size")
        if s_key is not None:
            size = _numbers(s_val, f"{display}: {s_key}")
            if size.size != 2:
                raise ConfigError(f"{display}: {s_key} must be [width, height], got {s_val!r}")
            width, height = _int(size[0], f"{display}: {s_key}"), _int(size[1], f"{display}: {s_key}")
    try:
        return CameraModel(K=K, dist=dist, width=width, height=height, model=cam_model)
    except InvalidInputError as exc:
        raise DataError(f"{display}: {exc}") from None


def _four(value: Any, where: str) -> tuple[float, float, float, float]:
    v = _numbers(value, where)
    if v.size != 4:
        raise ConfigError(f"{where}: expected 4 numbers, got {v.size}")
    return float(v[0]), float(v[1]), float(v[2]), float(v[3])


def _opencv_xml_to_dict(root: ET.Element, display: str) -> dict[str, Any]:
    """Top-level entries of an OpenCV FileStorage XML file: matrices as ndarrays, scalars as numbers/strings."""
    out: dict[str, Any] = {}
    for el in root:
        if el.get("type_id") == "opencv-matrix":
            try:
                rows, cols = int(el.findtext("rows", "")), int(el.findtext("cols", ""))
                data = [float(x) for x in (el.findtext("data") or "").split()]
                out[el.tag] = np.array(data, dtype=np.float64).reshape(rows, cols)
            except ValueError as exc:
                raise ConfigError(f"{display}: malformed opencv-matrix <{el.tag}>: {exc}") from None
        else:
            text = (el.text or "").strip().strip('"')
            parts = text.split()
            try:
                nums = [float(x) for x in parts]
                out[el.tag] = nums[0] if len(nums) == 1 else nums
            except ValueError:
                out[el.tag] = text
    return out


def _from_visp_xml(root: ET.Element, display: str, model: str | None) -> CameraModel:
    cameras = root.findall("camera")
    if len(cameras) != 1:
        names = [
            f"{c.findtext('name', '?')} {c.findtext('image_width', '?')}x{c.findtext('image_height', '?')}"
            for c in cameras
        ]
        raise ConfigError(f"{display}: holds {len(cameras)} cameras ({'; '.join(names)}); give a file with one")
    cam = cameras[0]
    models = {(m.findtext("type") or "").strip(): m for m in cam.findall("model")}
    if not models:
        raise ConfigError(f"{display}: ViSP camera without a <model>")
    unsupported = [t for t in models if t not in ("perspectiveProjWithoutDistortion", "perspectiveProjWithDistortion")]
    if unsupported and len(models) == len(unsupported):
        raise ConfigError(
            f"{display}: ViSP model {unsupported[0]!r} is not supported (only perspectiveProjWithoutDistortion and "
            "perspectiveProjWithDistortion, whose kud is OpenCV's k1); convert the calibration to OpenCV format"
        )
    # The model with distortion is the complete one; ViSP files often store both for the same camera.
    m = models.get("perspectiveProjWithDistortion", models.get("perspectiveProjWithoutDistortion"))

    def num(tag: str) -> float:
        txt = m.findtext(tag)
        if txt is None:
            raise ConfigError(f"{display}: ViSP model {m.findtext('type')} has no <{tag}>")
        return to_float(txt.strip(), f"{display}: <{tag}>")

    px, py, u0, v0 = num("px"), num("py"), num("u0"), num("v0")
    kud = num("kud") if (m.findtext("type") or "").strip() == "perspectiveProjWithDistortion" else 0.0
    if model == "fisheye":
        raise ConfigError(f"{display}: a ViSP perspective camera cannot be loaded as camera.model fisheye")
    K = np.array([[px, 0.0, u0], [0.0, py, v0], [0.0, 0.0, 1.0]])
    dist = np.array([kud + 0.0, 0.0, 0.0, 0.0, 0.0])  # x' = x (1 + kud r^2) is OpenCV's k1 = kud exactly
    w = cam.findtext("image_width")
    h = cam.findtext("image_height")
    width = _int(w.strip(), f"{display}: <image_width>") if w else 0
    height = _int(h.strip(), f"{display}: <image_height>") if h else 0
    try:
        return CameraModel(K=K, dist=dist, width=width, height=height, model="pinhole")
    except InvalidInputError as exc:
        raise DataError(f"{display}: {exc}") from None
