"""``report.html``: one self-contained page a robotics engineer can read and act on.

Built from the results alone (``result.json``, ``thumbs/`` and, if the thumbnail index is missing, the detection
cache): no detection, no solving, no network. The page has inline CSS, images as ``data:`` URIs (thumbnails as
JPEG, figures as SVG) and one inline script, the 3D scene's (``report/scene.py``), which the Content-Security-Policy
allows by its hash; the policy forbids the browser to load or run anything else.

Order: the result in every export form (with its uncertainty when ``result.json`` has one), the verdict and the
warnings with their advice (when the diagnostics wrote them), the per-view table with thumbnails, the figures,
then the details (intrinsics, closed-form candidates, provenance). Rotation residuals are in degrees and
translation residuals in millimetres, labelled so everywhere. Frames and units: ``docs/conventions.md``.
"""

from __future__ import annotations

import base64
import html
import json
import math
import os
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .._version import __version__
from ..errors import DataError
from .scene import SCENE_SCRIPT_CSP
from .thumbnails import (
    THUMBS_DIR,
    ViewCorners,
    detections_from_cache,
    read_thumbnail_index,
    view_corners,
)

__all__ = ["REPORT_NAME", "build_report", "collect_findings", "render_report"]

#: File name of the report inside the output folder.
REPORT_NAME = "report.html"

# the one script allowed is the 3D scene's (report/scene.py), by its hash
_CSP = f"default-src 'none'; img-src data:; style-src 'unsafe-inline'; script-src {SCENE_SCRIPT_CSP}"


# ----------------------------------------------------------------------------------------------------------------
# small formatting helpers
# ----------------------------------------------------------------------------------------------------------------
def _e(x: Any) -> str:
    """HTML-escaped text of any value."""
    return html.escape("" if x is None else str(x), quote=True)


def _num(x: Any, digits: int = 4, *, fixed: bool = True) -> str:
    """A number for display: fixed decimals (or 4 significant digits), an em dash for None/NaN."""
    if x is None:
        return "—"
    try:
        v = float(x)
    except (TypeError, ValueError):
        return _e(x)
    if math.isnan(v):
        return "—"
    if math.isinf(v):
        return "∞" if v > 0 else "−∞"
    s = f"{v:.{digits}f}" if fixed else f"{v:.{digits}g}"
    if s.startswith("-") and float(s) == 0.0:
        s = s[1:]
    return s.replace("-", "−")


def _vec(xs: Iterable[Any], digits: int = 6) -> str:
    return " ".join(f"<span>{_num(x, digits)}</span>" for x in xs)


def _generic_value(x: Any) -> str:
    """Any JSON value as compact HTML (numbers to 4 significant digits, long lists shortened)."""
    if isinstance(x, bool):
        return "yes" if x else "no"
    if isinstance(x, (int, np.integer)):
        return _e(int(x))
    if isinstance(x, (float, np.floating)):
        return _num(x, 4, fixed=False)
    if x is None:
        return "—"
    if isinstance(x, str):
        return _e(x)
    if isinstance(x, Mapping):
        return _generic_table(x) or "—"
    if isinstance(x, Sequence):
        items = list(x)
        if items and all(isinstance(i, Mapping) for i in items):
            return _records_table(items)
        shown = ", ".join(_generic_value(i) for i in items[:12])
        more = f", … ({len(items)} values)" if len(items) > 12 else ""
        return f"[{shown}{more}]"
    return _e(x)


def _generic_table(d: Mapping[str, Any], skip: Iterable[str] = (), *, flat: bool = False) -> str:
    """A key-value table; with ``flat``, the entries of nested mappings become rows of their own."""
    skip = set(skip)
    items: list[tuple[str, Any]] = []
    for k, v in d.items():
        if k in skip:
            continue
        if flat and isinstance(v, Mapping) and v:
            items += [(str(sk) if k == "summary" else f"{k}: {sk}", sv) for sk, sv in v.items()]
        else:
            items.append((str(k), v))
    rows = "".join(f"<tr><th>{_e(k)}</th><td>{_generic_value(v)}</td></tr>" for k, v in items)
    return f'<table class="kv">{rows}</table>' if rows else ""


def _records_table(items: Sequence[Mapping[str, Any]]) -> str:
    keys: list[str] = []
    for it in items:
        keys.extend(k for k in it if k not in keys)
    head = "".join(f"<th>{_e(k)}</th>" for k in keys)
    body = "".join("<tr>" + "".join(f"<td>{_generic_value(it.get(k))}</td>" for k in keys) + "</tr>" for it in items)
    return f'<table class="grid small"><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>'


# ----------------------------------------------------------------------------------------------------------------
# diagnostics (written by handeyecal.diagnose; rendered only when present)
# ----------------------------------------------------------------------------------------------------------------
_SEVERITY_CLASS = {
    "error": "bad", "fail": "bad", "failed": "bad", "critical": "bad", "bad": "bad", "reject": "bad",
    "rejected": "bad", "unusable": "bad", "do_not_use": "bad", "do not use": "bad",
    "warning": "warn", "warn": "warn", "caution": "warn", "marginal": "warn", "questionable": "warn",
    "suspect": "warn", "usable": "warn",
    "ok": "ok", "pass": "ok", "passed": "ok", "good": "ok", "accept": "ok", "accepted": "ok", "trusted": "ok",
    "info": "info", "note": "info",
}  # fmt: skip
_SEVERITY_ORDER = {"bad": 0, "warn": 1, "info": 2, "ok": 3}


def _severity_class(s: Any) -> str:
    return _SEVERITY_CLASS.get(str(s).strip().lower(), "info")


def _finding(d: Mapping[str, Any], code: str | None = None) -> dict[str, Any]:
    views = d.get("views")
    if isinstance(views, (int, np.integer)):
        views = [views]
    try:
        views = [int(v) for v in views] if views else []
    except (TypeError, ValueError):
        views = []
    return {
        "code": d.get("code", code),
        "severity": d.get("severity", d.get("level", "info")),
        "message": d.get("message", d.get("text", "")),
        "advice": d.get("advice", ""),
        "value": d.get("value"),
        "unit": d.get("unit", ""),
        "views": views,
    }


def _findings_in(obj: Any) -> list[dict[str, Any]]:
    """Findings in a list of findings, a dict with ``findings``/``warnings``, or a dict of code -> finding."""
    if isinstance(obj, Sequence) and not isinstance(obj, str):
        return [_finding(f) for f in obj if isinstance(f, Mapping) and ("message" in f or "code" in f)]
    if isinstance(obj, Mapping):
        for key in ("findings", "warnings", "issues"):
            if isinstance(obj.get(key), Sequence) and not isinstance(obj.get(key), str):
                return _findings_in(obj[key])
        if obj and all(isinstance(v, Mapping) and "message" in v for v in obj.values()):
            return [_finding(v, code=k) for k, v in obj.items()]
    return []


def collect_findings(result: Mapping[str, Any]) -> list[dict[str, Any]]:
    """Every diagnostic finding in ``result`` (``verdict``, ``checks``, ``validation``), worst first, deduplicated.

    Reads the layout of :meth:`handeyecal.diagnose.Diagnosis.to_dict` (``checks.findings``,
    ``validation.loo.findings``, ``validation.agreement.findings``) and plain lists of findings. Each finding is a
    dict with ``code``, ``severity``, ``message``, ``advice``, ``value``, ``unit``, ``views`` (view indices as in
    ``result["views"][k]["index"]``). Empty when the result has no diagnostics.
    """
    seen: set[tuple[Any, ...]] = set()
    out: list[dict[str, Any]] = []
    sources = [result.get(k) for k in ("verdict", "checks", "validation")]
    val = result.get("validation")
    if isinstance(val, Mapping):  # handeyecal.diagnose: {"loo": {...}, "consistency": {...}, "agreement": {...}}
        sources += [v for v in val.values() if isinstance(v, Mapping)]
    for src in sources:
        for f in _findings_in(src):
            k = (f["code"], f["message"], tuple(f["views"]))
            if k not in seen:
                seen.add(k)
                out.append(f)
    out.sort(key=lambda f: _SEVERITY_ORDER[_severity_class(f["severity"])])
    return out


def _verdict_head(verdict: Any) -> tuple[str, list[str], str] | None:
    """(level, reasons, advice) of ``result["verdict"]``, or None when absent.

    ``handeyecal.diagnose`` writes ``{"level": "good" | "usable" | "do_not_use", "reasons": [...]}``, the deciding
    reasons first; a plain string or ``{"status", "summary", "advice"}`` is read too.
    """
    if verdict is None:
        return None
    if not isinstance(verdict, Mapping):
        return str(verdict), [], ""
    status = next((verdict[k] for k in ("level", "status", "verdict", "grade", "result", "overall") if k in verdict),
                  "")
    reasons = verdict.get("reasons")
    if isinstance(reasons, str):
        reasons = [reasons]
    elif not isinstance(reasons, Sequence):
        reasons = []
    summary = next((verdict[k] for k in ("summary", "message", "headline", "text") if k in verdict), None)
    texts = ([str(summary)] if summary else []) + [str(r) for r in reasons]
    advice = verdict.get("advice", "")
    if isinstance(advice, Sequence) and not isinstance(advice, str):
        advice = " ".join(str(a) for a in advice)
    return str(status), texts, str(advice)


def _level_text(status: str) -> str:
    return status.replace("_", " ").upper()


def _loo_per_view(result: Mapping[str, Any]) -> dict[int, dict[str, float | None]]:
    """Leave-one-out figures by view index from ``validation.loo`` (arrays over the used views, or over all)."""
    val = result.get("validation")
    loo = val.get("loo") if isinstance(val, Mapping) else None
    if not isinstance(loo, Mapping):
        return {}
    views = list(result.get("views", []))
    used = [int(v["index"]) for v in views if v.get("used")]
    everyone = [int(v["index"]) for v in views]
    out: dict[int, dict[str, float | None]] = {}
    for key in ("center_mm", "translation_mm", "rotation_deg", "reprojection_rms_px"):
        arr = loo.get(key)
        if not isinstance(arr, Sequence) or isinstance(arr, str):
            continue
        # diagnose() runs on the used views: its arrays have one entry per used view, in order
        order = everyone if len(arr) == len(everyone) else used if len(arr) == len(used) else None
        if order is None:
            continue
        for i, x in zip(order, arr, strict=True):
            out.setdefault(i, {})[key] = None if x is None else float(x)
    return out


# ----------------------------------------------------------------------------------------------------------------
# sections
# ----------------------------------------------------------------------------------------------------------------
def _frames_of(result: Mapping[str, Any]) -> tuple[str, str, str, str]:
    """(parent, child) of the hand-eye transform and of the other one, as frame ids."""
    fr = result.get("frames") or {}
    base, ee = fr.get("base", "base"), fr.get("ee", "ee")
    cam, tgt = fr.get("camera", "camera"), fr.get("target", "target")
    if result.get("setup") == "eye_to_hand":
        return base, cam, ee, tgt
    return ee, cam, base, tgt


def _matrix_table(T: np.ndarray) -> str:
    rows = []
    for r in range(4):
        cells = "".join(f"<td>{_num(T[r, c], 6)}</td>" for c in range(4))
        rows.append(f"<tr>{cells}</tr>")
    return f'<table class="matrix">{"".join(rows)}</table>'


def _sigma_block(unc: Mapping[str, Any] | None, name: str) -> tuple[list[float] | None, list[float] | None]:
    if not isinstance(unc, Mapping) or not isinstance(unc.get(name), Mapping):
        return None, None
    b = unc[name]
    r, t = b.get("sigma_rotation_deg"), b.get("sigma_translation_mm")
    return (list(r) if r is not None else None), (list(t) if t is not None else None)


def _transform_rows(T: np.ndarray, sig_r: list[float] | None, sig_t: list[float] | None) -> str:
    """The representation table of a transform (every export form, labelled with convention and unit)."""
    from ..export import urdf_rpy
    from ..se3 import quaternion_wxyz, so3_log

    q = quaternion_wxyz(T)
    rv = so3_log(T[:3, :3])
    angle = float(np.linalg.norm(rv))
    axis = rv / angle if angle > 1e-12 else np.array([0.0, 0.0, 1.0])
    rpy = urdf_rpy(T)
    t = T[:3, 3]
    rows = [
        ("translation [m]", "x y z", _vec(t, 6)),
        ("translation [mm]", "x y z", _vec(1e3 * t, 3)),
    ]
    if sig_t is not None:
        rows.append(("± 1σ translation [mm]", "along parent x y z", _vec(sig_t, 3)))
    rows += [
        ("quaternion", "w x y z (scalar first)", _vec(q, 8)),
        ("quaternion", "x y z w (ROS, Eigen, scipy)", _vec(q[[1, 2, 3, 0]], 8)),
        ("rotation vector [rad]", "axis × angle (Rodrigues)", _vec(rv, 8)),
        ("rotation angle [deg]", "about the unit axis",
         f"{_num(np.rad2deg(angle), 4)} about ({', '.join(_num(a, 5) for a in axis)})"),
    ]
    if sig_r is not None:
        rows.append(("± 1σ rotation [deg]", "about parent x y z", _vec(sig_r, 4)))
    rows += [
        ("URDF origin xyz [m]", '<code>&lt;origin xyz="…"&gt;</code>', _vec(t, 6)),
        ("URDF origin rpy [rad]", "R = Rz(yaw) Ry(pitch) Rx(roll)", _vec(rpy, 8)),
        ("rpy [deg]", "roll pitch yaw, same convention", _vec(np.rad2deg(rpy), 4)),
    ]
    body = "".join(f"<tr><th>{a}</th><td class='conv'>{b}</td><td class='num'>{c}</td></tr>" for a, b, c in rows)
    return f'<table class="repr">{body}</table>'


def _result_section(result: Mapping[str, Any]) -> str:
    from ..export import ros2_static_tf_command, urdf_joint

    he, other = result.get("hand_eye") or {}, result.get("other") or {}
    T = np.asarray(he["matrix"], dtype=float)
    parent, child, o_parent, o_child = _frames_of(result)
    unc = result.get("uncertainty")
    sig_r, sig_t = _sigma_block(unc, he.get("name", ""))
    name = he.get("name", "T")
    meaning = (
        f"Pose of <b>{_e(child)}</b> in <b>{_e(parent)}</b>: maps points from {_e(child)} to {_e(parent)}, "
        f"<code>p_{_e(parent)} = {_e(name)} · p_{_e(child)}</code>."
    )
    cmd = urdf = ""
    try:
        script = ros2_static_tf_command(T, parent, child)
        line = next(ln for ln in script.splitlines() if ln.startswith("exec "))
        cmd = line[len("exec "):].removesuffix(' "$@"')
        xml = urdf_joint(T, parent, child)
        urdf = xml[xml.index("<joint"):]
    except (ValueError, StopIteration, DataError) as exc:  # a frame name ROS does not accept
        cmd = urdf = f"(not available: {exc})"
    full = "\n".join(" ".join(f"{v: .17g}" for v in row) for row in T)
    parts = [
        f'<section id="result"><h2>Result: {_e(name)} <span class="frames">{_e(parent)} → {_e(child)}</span></h2>',
        f"<p>{meaning}</p>",
        '<div class="two">',
        f'<div><h3>4×4 matrix (translation in metres)</h3>{_matrix_table(T)}</div>',
        f"<div><h3>Every export form</h3>{_transform_rows(T, sig_r, sig_t)}</div>",
        "</div>",
        '<h3>ROS 2 static transform</h3>',
        f'<pre class="code" id="ros2-cmd">{_e(cmd)}</pre>',
        "<h3>URDF joint</h3>",
        f'<pre class="code">{_e(urdf)}</pre>',
        "<details><summary>Matrix at full precision (<code>numpy.loadtxt</code> reads it)</summary>",
        f'<pre class="code">{_e(full)}</pre></details>',
    ]
    parts.append(_uncertainty_block(unc, name, other.get("name", "")))
    if other.get("matrix") is not None:
        To = np.asarray(other["matrix"], dtype=float)
        so_r, so_t = _sigma_block(unc, other.get("name", ""))
        parts += [
            f"<details><summary>The other unknown: {_e(other.get('name', ''))} "
            f"({_e(o_parent)} → {_e(o_child)})</summary>",
            f"<p>Pose of <b>{_e(o_child)}</b> in <b>{_e(o_parent)}</b>, estimated together with {_e(name)}.</p>",
            f'<div class="two"><div>{_matrix_table(To)}</div><div>{_transform_rows(To, so_r, so_t)}</div></div>',
            "</details>",
        ]
    parts.append("</section>")
    return "\n".join(parts)


def _uncertainty_block(unc: Any, x_name: str, y_name: str) -> str:
    if not isinstance(unc, Mapping):
        return (
            '<p class="muted">No uncertainty in result.json: the per-axis one-sigma errors are computed by the '
            "refinement step, which did not run for this result.</p>"
        )
    rows = []
    for n in (x_name, y_name):
        r, t = _sigma_block(unc, n)
        if r is not None or t is not None:
            rows.append(
                f"<tr><th>{_e(n)}</th><td class='num'>{_vec(r or [], 4)}</td><td class='num'>{_vec(t or [], 3)}</td>"
                "</tr>"
            )
    parts = ['<h3>Uncertainty (one sigma)</h3>']
    if rows:
        parts.append(
            '<table class="grid compact"><thead><tr><th>transform</th><th>rotation about parent x y z [deg]</th>'
            "<th>child origin along parent x y z [mm]</th></tr></thead><tbody>" + "".join(rows) + "</tbody></table>"
        )
    cov = unc.get("cov")
    rest = {k: v for k, v in unc.items() if k not in (x_name, y_name, "cov", "setup")}
    if rest:
        parts.append(_generic_table(rest))
    if cov is not None:
        C = np.asarray(cov, dtype=float)
        if C.ndim == 2 and C.shape[0] >= 6 and C.shape[0] == C.shape[1]:
            C6 = C[:6, :6]
            labels = ["ωx", "ωy", "ωz", "vx", "vy", "vz"]
            head = "".join(f"<th>{lab}</th>" for lab in labels)
            body = "".join(
                f"<tr><th>{labels[i]}</th>" + "".join(f"<td>{_num(C6[i, j], 3, fixed=False)}</td>" for j in range(6))
                + "</tr>"
                for i in range(6)
            )
            parts.append(
                f"<details><summary>6×6 covariance of {_e(x_name)} (tangent xi = (ω [rad], v [m]), left "
                "perturbation; rad², rad·m, m²)</summary>"
                f'<table class="grid small"><thead><tr><th></th>{head}</tr></thead><tbody>{body}</tbody></table>'
                "</details>"
            )
    return "\n".join(parts)


_LOO_PER_VIEW = ("translation_mm", "center_mm", "rotation_deg", "reprojection_rms_px", "findings")
_SKIP = {
    "loo": _LOO_PER_VIEW,
    "consistency": ("rotation_deviation_deg", "translation_deviation_mm"),
    "agreement": ("X_by_method", "findings"),
    "stability": ("move_sigma", "views", "findings"),
}


def _verdict_section(result: Mapping[str, Any], findings: list[dict[str, Any]]) -> str:
    head = _verdict_head(result.get("verdict"))
    parts = ['<section id="verdict"><h2>Verdict and warnings</h2>']
    has_diag = head is not None or any(result.get(k) is not None for k in ("checks", "validation"))
    if not has_diag:
        parts.append(
            '<p class="muted">No diagnostics in result.json (no verdict, checks or validation): judge the result '
            "from the residuals, the reprojection of the predicted corners and the views below.</p></section>"
        )
        return "\n".join(parts)
    if head is not None:
        status, texts, advice = head
        cls = _severity_class(status)
        first = _e(texts[0]) if texts else ""
        more = "".join(f"<li>{_e(t)}</li>" for t in texts[1:])
        parts.append(
            f'<div class="banner {cls}" id="verdict-banner"><span class="status">{_e(_level_text(status))}</span> '
            f"{first}{'<ul class=reasons>' + more + '</ul>' if more else ''}"
            f"{'<div class=advice>' + _e(advice) + '</div>' if advice else ''}</div>"
        )
    if findings:
        rows = []
        for f in findings:
            cls = _severity_class(f["severity"])
            value = "" if f["value"] is None else f"{_generic_value(f['value'])} {_e(f['unit'])}"
            views = ", ".join(str(v) for v in f["views"])
            rows.append(
                f'<tr class="{cls}"><td><span class="badge {cls}">{_e(f["severity"])}</span></td>'
                f"<td><code>{_e(f['code'])}</code></td><td>{_e(f['message'])}"
                f"{'<div class=advice>→ ' + _e(f['advice']) + '</div>' if f['advice'] else ''}</td>"
                f"<td class='num'>{value}</td><td>{_e(views)}</td></tr>"
            )
        parts.append(
            '<table class="grid findings"><thead><tr><th>severity</th><th>code</th><th>finding and advice</th>'
            "<th>value</th><th>views</th></tr></thead><tbody>" + "".join(rows) + "</tbody></table>"
        )
    elif head is not None:
        parts.append('<p class="muted">No warnings.</p>')
    val = result.get("validation")
    if isinstance(val, Mapping):
        blocks = []
        for key, block in val.items():
            if isinstance(block, Mapping):
                body = _generic_table(block, skip=_SKIP.get(key, ("findings",)), flat=True)
                if body:
                    blocks.append(f"<div><h3>{_e(_VALIDATION_TITLES.get(key, key))}</h3>{body}</div>")
            elif block is not None and key not in ("findings", "warnings", "issues"):
                blocks.append(_generic_table({key: block}))
        if blocks:
            parts.append('<details open><summary>Validation</summary><div class="cols3">' + "".join(blocks)
                         + "</div></details>")
    elif val is not None and not _findings_in(val):
        parts.append(f"<details open><summary>Validation</summary>{_generic_value(val)}</details>")
    checks = result.get("checks")
    if isinstance(checks, Mapping):
        body = _generic_table(checks.get("figures") if isinstance(checks.get("figures"), Mapping) else
                              {k: v for k, v in checks.items() if k not in ("findings", "warnings", "issues")})
        if body:
            parts.append(f"<details><summary>Checks before solving: measured figures</summary>{body}</details>")
    parts.append("</section>")
    return "\n".join(parts)


_VALIDATION_TITLES = {
    "loo": "Leave-one-view-out prediction (per view: see the views)",
    "consistency": "Consistency of the fixed transform over the views",
    "agreement": "Agreement of the closed-form solvers",
    "stability": "Stability over the views (jackknife: each view left out in turn)",
}


def _common_folder(images: list[str]) -> tuple[str, list[str]]:
    """The folder shared by every image path (or "") and each path relative to it."""
    parents = [os.path.dirname(p) for p in images]
    if len(images) < 2 or not all(parents):
        return "", images
    try:
        folder = os.path.commonpath(parents)
    except ValueError:  # absolute and relative paths mixed
        return "", images
    if not folder or folder in (".", os.sep):
        return "", images
    return folder, [os.path.relpath(p, folder) for p in images]


def _views_section(
    result: Mapping[str, Any],
    corners: Mapping[int, ViewCorners],
    thumbnails: Mapping[int, str],
    findings: list[dict[str, Any]],
    overlays: Mapping[int, str] | None = None,
    magnification: float | None = None,
) -> str:
    overlays = overlays or {}
    views = list(result.get("views", []))
    by_view: dict[int, list[dict[str, Any]]] = {}
    for f in findings:
        for v in f["views"]:
            by_view.setdefault(v, []).append(f)
    n_used = sum(bool(v.get("used")) for v in views)
    parts = [
        f'<section id="views"><h2>Views <span class="frames">{n_used} of {len(views)} used</span></h2>',
    ]
    if thumbnails:
        parts.append(
            '<p class="legend"><span class="sw green">○</span> detected corners '
            '<span class="sw blue">+</span> projected with the view\'s own PnP pose '
            '<span class="sw red">×</span> projected with the pose predicted through the robot and the calibration'
            + (f' <span style="color:#ff8c00">→</span> residual from the detected corner to its prediction, '
               f"magnified {magnification:g}×" if magnification else "")
            + (" · click a thumbnail for the full-size overlay (a file in thumbs/ beside this report)"
               if overlays else "")
            + "</p>"
        )
    elif corners:
        parts.append('<p class="muted">No thumbnails were written for this result (the images were not available '
                     "when it was written); the pixel figures come from the detection cache.</p>")
    folder, names = _common_folder([str(v.get("image", "")) for v in views])
    if folder:
        parts.append(f'<p class="small">Images in <code>{_e(folder)}</code></p>')
    loo = _loo_per_view(result)
    head = (
        "<th>view: image / robot pose</th>" + ("<th>thumbnail</th>" if thumbnails else "")
        + "<th>points</th><th>PnP RMS [px]</th><th>predicted RMS / max [px]</th>"
        "<th>residual rotation [deg] / translation [mm]</th>"
        + ("<th>held-out (leave-one-out) error centre [mm] / rotation [deg] / RMS [px]</th>" if loo else "")
        + "<th>notes</th>"
    )
    rows = []
    for k, v in enumerate(views):
        i = int(v["index"])
        c = corners.get(i)
        used = bool(v.get("used"))
        cls = "used" if used else "unused"
        notes = []
        if v.get("reason"):
            notes.append(f"<div class='{'warn' if used else 'bad'}-text'>{_e(v['reason'])}</div>")
        for f in by_view.get(i, []):
            sc = _severity_class(f["severity"])
            notes.append(f"<div><span class='badge {sc}'>{_e(f['code'] or f['severity'])}</span> "
                         f"{_e(f['message'])}</div>")
        pred = "—"
        if c is not None and c.n_points:
            pred = f"{_num(c.rms_pred_px, 2)} / {_num(c.max_pred_px, 2)}"
        badge = '<span class="badge ok">used</span>' if used else '<span class="badge bad">not used</span>'
        thumb = ""
        if thumbnails:
            src = thumbnails.get(i)
            img = f'<img src="{src}" alt="view {i}">'
            if overlays.get(i):
                img = f'<a href="{_e(overlays[i])}" title="full-size overlay of view {i}">{img}</a>'
            thumb = f'<td class="thumb">{img}</td>' if src else '<td class="thumb muted">no image</td>'
        residual = "—"
        if v.get("residual_rotation_deg") is not None:
            residual = f"{_num(v.get('residual_rotation_deg'), 3)} / {_num(v.get('residual_translation_mm'), 2)}"
        held = ""
        if loo:
            e = loo.get(i)
            held = "<td class='num'>—</td>" if not e else (
                f"<td class='num'>{_num(e.get('center_mm', e.get('translation_mm')), 2)} / "
                f"{_num(e.get('rotation_deg'), 3)} / {_num(e.get('reprojection_rms_px'), 2)}</td>"
            )
        rows.append(
            f'<tr class="{cls}" id="view-{i}">'
            f"<td class='file' title='{_e(v.get('image', ''))}'><b class='vi'>{i}</b> {_e(names[k])}"
            f"<div class='muted'>{_e(v.get('pose_source', ''))}</div><div>{badge}</div></td>{thumb}"
            f"<td class='num'>{_e(v.get('n_points', ''))}</td>"
            f"<td class='num'>{_num(v.get('reprojection_rms_px'), 3)}</td>"
            f"<td class='num'>{pred}</td>"
            f"<td class='num'>{residual}</td>{held}"
            f"<td class='notes'>{''.join(notes)}</td></tr>"
        )
    parts.append(f'<table class="grid views"><thead><tr>{head}</tr></thead><tbody>{"".join(rows)}</tbody></table>')
    parts.append(
        '<p class="muted small">Residuals: discrepancy between the camera pose through the robot and through the '
        "target, rotation in degrees, translation in millimetres. PnP RMS: detected corners vs. the view's own target "
        "pose. Predicted: detected corners vs. the target points projected with the pose the robot and the "
        "calibrated transforms predict; this is the calibration's error as seen in the image. Held-out: the view's "
        "target pose predicted by a calibration fitted without it.</p></section>"
    )
    return "\n".join(parts)


#: Narrowest width a figure is shown at (CSS px): below it, it scrolls sideways inside its box.
_FIGURE_MIN_PX = 760


def _figures_section(result: Mapping[str, Any], corners: Mapping[int, ViewCorners],
                     findings: list[dict[str, Any]]) -> str:
    from .figures import (
        consistency_figure,
        corner_residuals_figure,
        coverage_figure,
        reprojection_figure,
        residuals_figure,
        rotation_axes_figure,
        svg_data_uri,
    )
    from .scene import scene_html

    flagged = {v for f in findings if _severity_class(f["severity"]) in ("bad", "warn") for v in f["views"]}
    loo = _loo_per_view(result)
    figs = [
        ("fig-residuals", "Residuals per view (rotation in degrees, translation in millimetres); excluded views "
         "grey, the RMS line over the used views only", residuals_figure(result, flagged, loo)),
        ("fig-consistency", "Consistency of the fixed transform: each view against the used views' mean "
         "(degrees, millimetres); the RMS over the used views only", consistency_figure(result)),
        ("fig-reprojection", "Corner reprojection error per view (pixels), all views",
         reprojection_figure(result, corners, loo)),
        ("fig-corner-residuals", "Per-corner reprojection residuals (pixels) against the refinement's pixel sigma",
         corner_residuals_figure(result, corners)),
        ("fig-coverage", "Image coverage of the detected corners (pixels), all views",
         coverage_figure(result, corners)),
        ("fig-rotation-axes", "Rotation-axis diversity of the robot's motions between the used views",
         rotation_axes_figure(result)),
    ]
    parts = ['<section id="figures"><h2>Figures</h2>']
    for fid, caption, fig in figs:
        if fig is None:
            continue
        # on a phone the figure keeps a readable width and scrolls inside its box; the page does not overflow
        parts.append(f'<figure id="{fid}"><div style="overflow-x:auto"><img src="{svg_data_uri(fig)}" '
                     f'alt="{_e(caption)}" style="min-width:{min(_FIGURE_MIN_PX, round(96 * fig.get_figwidth()))}px">'
                     "</div>"
                     f"<figcaption>{_e(caption)}</figcaption></figure>")
    parts.append(scene_html(result))
    parts.append("</section>")
    return "\n".join(parts)


def _refinement_block(ref: Mapping[str, Any]) -> str:
    """The maximum-likelihood adjustment's model figures: noise estimates, the target's measured size, joint offsets."""
    noise = ref.get("noise") or {}
    if not noise:
        return ""
    est = noise.get("estimated") or {}
    rows = []
    if noise.get("sigma_px") is not None:  # the reprojection adjustment (images)
        rows.append(f"<tr><th>corner noise [px]</th><td class='num'>{_num(noise.get('sigma_px'), 3)}</td>"
                    f"<td>{'estimated' if est.get('px') else 'given'}</td></tr>")
    cam = ref.get("camera_noise") or {}  # the pose-level adjustment (tracker poses)
    if "variance_factor" in cam:
        rows.append(f"<tr><th>target pose noise</th><td class='num'>{_num(cam['variance_factor'], 3)}</td>"
                    "<td>variance factor of the given covariances (about 1 when they are right)</td></tr>")
    elif "sigma_rotation_deg" in cam:
        rows.append(f"<tr><th>target pose noise [deg / mm]</th><td class='num'>{_vec(cam['sigma_rotation_deg'], 3)}"
                    f" / {_vec(cam['sigma_translation_mm'], 3)}</td><td>estimated per camera axis (x y z), the same "
                    "for every view</td></tr>")
    if noise.get("sigma_robot_rotation_deg") is None and noise.get("sigma_robot_translation_mm") is None:
        rows.append("<tr><th>robot noise</th><td class='num'>—</td><td>absorbed into the target pose noise (the two "
                    "are not separable without the target poses' covariances)</td></tr>")
    else:
        rows.append(
            f"<tr><th>robot noise [deg / mm]</th><td class='num'>{_num(noise.get('sigma_robot_rotation_deg'), 3)} / "
            f"{_num(noise.get('sigma_robot_translation_mm'), 3)}</td><td>{'estimated' if est.get('robot') else 'given'}"
            "</td></tr>"
        )
    tgt = ref.get("target") or {}
    if tgt.get("estimated") and tgt.get("measured_size_mm") is not None:
        rows.append(
            f"<tr><th>target size [mm]</th><td class='num'>{_num(tgt['measured_size_mm'], 3)} ± "
            f"{_num(tgt.get('measured_size_sigma_mm'), 3)}</td><td>measured from the robot's motion (configured "
            f"{_num(tgt.get('configured_size_mm'), 3)})</td></tr>"
        )
    kin = ref.get("kinematics") or {}
    for j in kin.get("joints_estimated", []):
        rows.append(
            f"<tr><th>joint {j} offset [deg]</th><td class='num'>{_num(kin['joint_offsets_deg'][j - 1], 3)} ± "
            f"{_num(kin['joint_offsets_sigma_deg'][j - 1], 3)}</td><td>{_e(kin.get('robot'))}, from the joint "
            "angles</td></tr>"
        )
    if kin.get("kinematic_model") == "dh":
        for p in kin.get("parameters", []):
            if p["name"].endswith(".offset"):
                continue
            rows.append(
                f"<tr><th>{_e(p['name'])} [{_e(p['unit'])}]</th><td class='num'>{_num(p['estimate'], 3)} ± "
                f"{_num(p['sigma'], 3)}</td><td>DH parameter, prior ± {_num(p['prior_sigma'], 3)}, "
                f"{_num(100 * p['data_share'], 0)} % from the data</td></tr>"
            )
        held = ", ".join(f"{h['name']}" for h in kin.get("held", []))
        if held:
            rows.append(f"<tr><th>DH parameters held</th><td></td><td>{_e(held)}: absorbed by X and Y or an exact "
                        "combination of the others</td></tr>")
    return ("<h3>Refinement model</h3><table class='grid small'><thead><tr><th></th><th>value</th><th>how</th>"
            f"</tr></thead><tbody>{''.join(rows)}</tbody></table>")


def _details_section(result: Mapping[str, Any]) -> str:
    parts = ['<section id="details"><h2>Details</h2><div class="two">']
    res = result.get("residuals") or {}
    cand = result.get("candidates") or {}
    left = [
        "<div><h3>Residuals (RMS over the used views)</h3>",
        '<table class="kv">'
        f"<tr><th>rotation [deg]</th><td class='num'>{_num(res.get('rms_rotation_deg'), 4)}</td></tr>"
        f"<tr><th>translation [mm]</th><td class='num'>{_num(res.get('rms_translation_mm'), 3)}</td></tr></table>",
    ]
    if cand:
        rows = "".join(
            f"<tr{' class=chosen' if k == result.get('method') else ''}><td>{_e(k)}"
            f"{' (chosen)' if k == result.get('method') else ''}</td>"
            f"<td class='num'>{_num((v or {}).get('rms_rotation_deg'), 4)}</td>"
            f"<td class='num'>{_num((v or {}).get('rms_translation_mm'), 3)}</td></tr>"
            for k, v in cand.items()
        )
        left.append(
            "<h3>Closed-form candidates</h3><table class='grid small'><thead><tr><th>method</th>"
            f"<th>RMS rotation [deg]</th><th>RMS translation [mm]</th></tr></thead><tbody>{rows}</tbody></table>"
        )
    left.append(_refinement_block(result.get("refinement") or {}))
    left.append("</div>")
    parts += left
    right = ["<div>"]
    intr = result.get("intrinsics")
    if intr:
        K = np.asarray(intr.get("K"), dtype=float)
        right.append(
            "<h3>Camera intrinsics</h3><table class='kv'>"
            f"<tr><th>source</th><td>{_e(intr.get('source'))}</td></tr>"
            f"<tr><th>model</th><td>{_e(intr.get('model'))}</td></tr>"
            f"<tr><th>image size [px]</th><td>{_e(intr.get('width'))} × {_e(intr.get('height'))}</td></tr>"
            f"<tr><th>fx fy [px]</th><td class='num'>{_vec([K[0, 0], K[1, 1]], 3)}</td></tr>"
            f"<tr><th>cx cy [px]</th><td class='num'>{_vec([K[0, 2], K[1, 2]], 3)}</td></tr>"
            f"<tr><th>distortion</th><td class='num'>{_vec(intr.get('dist') or [], 5)}</td></tr>"
            + (f"<tr><th>calibration RMS [px]</th><td class='num'>{_num(intr.get('rms_px'), 3)}</td></tr>"
               if intr.get("rms_px") is not None else "")
            + "</table>"
        )
    tgt = result.get("target")
    if tgt:
        units = {"square": "square [m]", "marker": "marker [m]", "spacing": "spacing [marker sides]"}
        right.append(f"<h3>Target</h3>{_generic_table({units.get(k, k): v for k, v in tgt.items()})}")
    prov = result.get("provenance") or {}
    if prov:
        right.append(f"<h3>Provenance</h3>{_generic_table(prov)}")
    right.append("</div>")
    parts += right
    parts.append("</div></section>")
    return "\n".join(parts)


_CSS = """
:root{--fg:#1d2125;--muted:#6b7280;--line:#e3e6ea;--bg:#fff;--alt:#f7f8fa;--ok:#137333;--okbg:#e6f4ea;
--warn:#8a5a00;--warnbg:#fff4d6;--bad:#b3261e;--badbg:#fce8e6;--info:#1f4e8c;--infobg:#e8f0fe}
*{box-sizing:border-box}
body{margin:0;background:var(--bg);color:var(--fg);font:14px/1.45 -apple-system,"Segoe UI",Roboto,"DejaVu Sans",
"Liberation Sans",Arial,sans-serif}
main{max-width:1180px;margin:0 auto;padding:24px 28px 60px}
h1{font-size:22px;margin:0 0 4px}h2{font-size:18px;margin:34px 0 10px;padding-bottom:4px;
border-bottom:2px solid var(--line)}h3{font-size:14px;margin:18px 0 6px;color:#374151}
.frames{font-weight:normal;color:var(--muted);font-size:14px;margin-left:8px}
.sub{color:var(--muted);margin:0 0 12px}
.chips{display:flex;flex-wrap:wrap;gap:8px;margin:10px 0 0}
.chip{border:1px solid var(--line);border-radius:14px;padding:3px 11px;background:var(--alt);font-size:13px}
.chip.ok{background:var(--okbg);border-color:#b7dfc3;color:var(--ok)}
.chip.warn{background:var(--warnbg);border-color:#f1d48a;color:var(--warn)}
.chip.bad{background:var(--badbg);border-color:#f2b8b5;color:var(--bad)}
.chip.info{background:var(--infobg);border-color:#c6d7f7;color:var(--info)}
code,pre,.num,.matrix td{font-family:"DejaVu Sans Mono",Menlo,Consolas,"Liberation Mono",monospace;font-size:12.5px}
pre.code{background:#f3f4f6;border:1px solid var(--line);border-radius:6px;padding:10px 12px;
white-space:pre-wrap;overflow-wrap:anywhere;margin:4px 0 10px}
table{border-collapse:collapse}
.two{display:grid;grid-template-columns:minmax(0,auto) minmax(0,1fr);gap:28px;align-items:start}
.matrix td{padding:3px 10px;text-align:right;border-left:1px solid var(--line)}
.matrix td:first-child{border-left:2px solid #9ca3af}.matrix td:last-child{border-right:2px solid #9ca3af;
background:#f7f8fa}
.repr th,.kv th{text-align:left;font-weight:600;padding:3px 14px 3px 0;white-space:nowrap;vertical-align:top}
.repr td,.kv td{padding:3px 10px 3px 0;vertical-align:top}
.repr td.conv{color:var(--muted);font-size:12.5px;max-width:210px}
.num span{display:inline-block;min-width:6.2em;text-align:right}
.repr td.num{white-space:nowrap}
.grid{width:100%;margin:6px 0}.grid.compact{width:auto}
.grid th{background:var(--alt);text-align:left;font-weight:600;padding:6px 8px;border-bottom:1px solid var(--line);
font-size:12.5px;vertical-align:bottom}
.grid td{padding:6px 8px;border-bottom:1px solid var(--line);vertical-align:top}
.grid.small td,.grid.small th{padding:3px 7px;font-size:12.5px}
.grid td.num{text-align:right;white-space:nowrap}
.views td.num span{min-width:0}
.views tr.unused td{background:#fdf6f5}
.views td.thumb img{width:340px;max-width:32vw;height:auto;display:block;border:1px solid var(--line);border-radius:3px}
.views td.file{overflow-wrap:anywhere;min-width:120px;max-width:200px;font-size:12.5px}
.views td.notes{font-size:12.5px;min-width:150px;max-width:280px}
.views b.vi{font-size:15px;margin-right:4px}
.badge{display:inline-block;border-radius:10px;padding:0 8px;font-size:12px;font-weight:600;white-space:nowrap}
.badge.ok{background:var(--okbg);color:var(--ok)}.badge.warn{background:var(--warnbg);color:var(--warn)}
.badge.bad{background:var(--badbg);color:var(--bad)}.badge.info{background:var(--infobg);color:var(--info)}
.warn-text{color:var(--warn)}.bad-text{color:var(--bad)}
.banner{border-radius:8px;padding:12px 16px;margin:8px 0 12px;font-size:15px;border:1px solid}
.banner .status{font-weight:700;margin-right:8px}.banner .advice{font-size:13.5px;margin-top:4px}
.banner ul.reasons{margin:6px 0 0 0;padding-left:20px;font-size:13.5px}
.banner.ok{background:var(--okbg);border-color:#b7dfc3}.banner.warn{background:var(--warnbg);border-color:#f1d48a}
.banner.bad{background:var(--badbg);border-color:#f2b8b5}.banner.info{background:var(--infobg);border-color:#c6d7f7}
.findings .advice{color:#374151;margin-top:3px}
.muted{color:var(--muted)}.small{font-size:12.5px}
.legend .sw{font-weight:700;margin:0 2px 0 12px;font-size:15px}.legend .sw:first-child{margin-left:0}
.sw.green{color:#28c828}.sw.blue{color:#1478e6}.sw.red{color:#e61e1e}
figure{margin:18px 0}figure img{max-width:100%;height:auto;display:block}
figcaption{color:var(--muted);font-size:12.5px;margin-top:4px}
details{margin:8px 0}summary{cursor:pointer;color:#374151;font-weight:600}
footer{margin-top:40px;color:var(--muted);font-size:12px;border-top:1px solid var(--line);padding-top:10px}
.cols3{display:grid;grid-template-columns:repeat(3,minmax(0,1fr));gap:24px;align-items:start}
.cols3 .kv th{white-space:normal;overflow-wrap:anywhere}.cols3 .kv td{overflow-wrap:anywhere}
@media (max-width:900px){.two,.cols3{grid-template-columns:1fr}}
@media print{.views td.thumb img{width:220px}}
"""


def render_report(
    result: Mapping[str, Any],
    *,
    corners: Mapping[int, ViewCorners] | None = None,
    thumbnails: Mapping[int, str] | None = None,
    overlays: Mapping[int, str] | None = None,
    residual_magnification: float | None = None,
) -> str:
    """The report page for a ``result.json`` dictionary.

    Parameters
    ----------
    result : mapping
        ``result.json`` content.
    corners : mapping of int to ViewCorners, optional
        Per-view detected and reprojected corners (:func:`handeyecal.report.thumbnails.view_corners`).
    thumbnails : mapping of int to str, optional
        View index -> ``data:`` URI of its thumbnail.
    overlays : mapping of int to str, optional
        View index -> relative link to its full-size overlay (``thumbs/view_000_full.jpg``).
    residual_magnification : float, optional
        The magnification of the residual arrows drawn in the thumbnails (``thumbs/views.json``).

    Returns
    -------
    str
        A complete HTML document that needs nothing else (no network; one inline script, allowed by its hash).
    """
    corners = corners or {}
    thumbnails = thumbnails or {}
    he = result.get("hand_eye") or {}
    if he.get("matrix") is None:
        raise DataError("result.json: no hand_eye.matrix; this is not a handeyecal result")
    findings = collect_findings(result)
    parent, child, _, _ = _frames_of(result)
    res = result.get("residuals") or {}
    prov = result.get("provenance") or {}
    setup = str(result.get("setup", "")).replace("_", "-")
    chips = []
    head = _verdict_head(result.get("verdict"))
    if head is not None:
        chips.append(f'<span class="chip {_severity_class(head[0])}" id="verdict-chip">verdict: '
                     f"<b>{_e(_level_text(head[0]).lower())}</b></span>")
    n_bad = sum(_severity_class(f["severity"]) == "bad" for f in findings)
    n_warn = sum(_severity_class(f["severity"]) == "warn" for f in findings)
    if n_bad:
        chips.append(f'<span class="chip bad">{n_bad} error{"s" if n_bad != 1 else ""}</span>')
    if n_warn:
        chips.append(f'<span class="chip warn">{n_warn} warning{"s" if n_warn != 1 else ""}</span>')
    chips += [
        f'<span class="chip">{_e(result.get("n_used"))} of {_e(result.get("n_views"))} views used</span>',
        f'<span class="chip">residuals RMS {_num(res.get("rms_rotation_deg"), 3)} deg, '
        f'{_num(res.get("rms_translation_mm"), 2)} mm</span>',
        f'<span class="chip">method {_e(result.get("method"))}</span>',
    ]
    intr = result.get("intrinsics")
    if intr:
        chips.append(f'<span class="chip">intrinsics {_e(intr.get("source"))} ({_e(intr.get("model"))})</span>')
    title = f"{he.get('name', 'hand-eye')} {parent} → {child}"
    body = [
        f"<header><h1>Hand-eye calibration: {_e(he.get('name', ''))}</h1>",
        f'<p class="sub">{_e(setup)} · camera <b>{_e(child)}</b> in <b>{_e(parent)}</b> · created '
        f"{_e(prov.get('created', '?'))} · handeyecal {_e(prov.get('version', __version__))}</p>",
        f'<div class="chips">{"".join(chips)}</div></header>',
        _result_section(result),
        _verdict_section(result, findings),
        _views_section(result, corners, thumbnails, findings, overlays, residual_magnification),
        _figures_section(result, corners, findings),
        _details_section(result),
        f"<footer>Generated by handeyecal {_e(__version__)} from result.json. Self-contained page: no network "
        "access; one inline script (the 3D scene). Frames and units: docs/conventions.md (T_a_b is the pose of b "
        "in a and maps points b → a; metres and radians, residuals in degrees and millimetres).</footer>",
    ]
    return (
        "<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
        f'<meta http-equiv="Content-Security-Policy" content="{_CSP}">'
        '<meta name="viewport" content="width=device-width, initial-scale=1">'
        f"<title>{_e(title)}</title><style>{_CSS}</style></head>\n<body><main>\n"
        + "\n".join(body)
        + "\n</main></body></html>\n"
    )


# ----------------------------------------------------------------------------------------------------------------
# from a folder
# ----------------------------------------------------------------------------------------------------------------
def _read_result(out_dir: Path) -> dict[str, Any]:
    path = out_dir / "result.json"
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise DataError(f"{path}: not found; run 'handeyecal calibrate CONFIG --out {out_dir}' first") from None
    except OSError as exc:
        raise DataError(f"{path}: unreadable: {exc.strerror or exc}") from exc
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise DataError(f"{path}: line {exc.lineno}: not valid JSON ({exc.msg})") from exc
    if not isinstance(data, dict) or not isinstance(data.get("hand_eye"), dict) or "views" not in data:
        raise DataError(f"{path}: expected a handeyecal result (with 'hand_eye' and 'views'), found something else")
    return data


def _data_uri(path: Path) -> str | None:
    mime = {".jpg": "image/jpeg", ".jpeg": "image/jpeg", ".png": "image/png"}.get(path.suffix.lower())
    if mime is None:
        return None
    try:
        data = path.read_bytes()
    except OSError:
        return None
    return f"data:{mime};base64,{base64.b64encode(data).decode('ascii')}"


def build_report(out_dir: str | os.PathLike[str]) -> Path:
    """Write ``out_dir/report.html`` from ``out_dir/result.json``, ``out_dir/thumbs/`` and the detection cache.

    Nothing is detected or solved again: the report reads results only. Detections come from
    ``thumbs/views.json`` (written with the thumbnails by :func:`handeyecal.report.write_thumbnails`) or, when it is
    missing, from ``out_dir/cache``. The file is written atomically.

    Parameters
    ----------
    out_dir : path-like
        An output folder of ``handeyecal calibrate``.

    Returns
    -------
    Path
        The report's path.

    Raises
    ------
    DataError
        ``result.json`` is missing, unreadable or not a handeyecal result.
    """
    from ..io.atomic import atomic_write_text

    out = Path(out_dir)
    result = _read_result(out)
    index = read_thumbnail_index(out)
    thumbs: dict[int, str] = {}
    overlays: dict[int, str] = {}
    magnification = None
    if index is not None:
        dets: Mapping[int, Any] = index
        for i, entry in index.items():
            name = entry.get("thumbnail")
            if name and "/" not in name and "\\" not in name:
                uri = _data_uri(out / THUMBS_DIR / name)
                if uri is not None:
                    thumbs[i] = uri
            full = entry.get("overlay")
            if full and "/" not in full and "\\" not in full and (out / THUMBS_DIR / full).is_file():
                overlays[i] = f"{THUMBS_DIR}/{full}"
            if isinstance(entry.get("residual_magnification"), int | float):
                magnification = float(entry["residual_magnification"])
    else:
        dets = detections_from_cache(out, result)
    try:
        corners = view_corners(result, dets)
    except DataError as exc:
        raise DataError(f"{out / 'result.json'}: {exc}") from exc
    page = render_report(result, corners=corners, thumbnails=thumbs, overlays=overlays,
                         residual_magnification=magnification)
    return atomic_write_text(out / REPORT_NAME, page)
