"""``report.html``: one self-contained page a robotics engineer can read and act on.

Built from the results alone (``result.json``, ``thumbs/`` and, if the thumbnail index is missing, the detection
cache): no detection, no solving, no network. The page has inline CSS, images as ``data:`` URIs (thumbnails as
JPEG, figures as SVG) and one inline script, the 3D scene's (``report/scene.py``), which the Content-Security-Policy
allows by its hash; the policy forbids the browser to load or run anything else.

Order: the title (with the config's ``description``) and a table of contents; the verdict, each reason with its
value, limit, likely cause and advice (``verdict.details``; plain ``reasons`` for an older result.json); the views
not used; the result in every export form (with a warning above the copy-paste blocks when the verdict is not
"good", and its uncertainty when ``result.json`` has one); the warnings and every check as a table (value, limit,
pass / warn / fail); the per-view table with thumbnails; the figures; the details (intrinsics, every closed-form
solution beside the result, provenance). Wide tables scroll inside their own box, so the page does not scroll
sideways on a phone. Image names are relative to the config's folder (or the images' common folder), paths
normalised. Rotation residuals are in degrees and translation residuals in millimetres, labelled so everywhere.
Frames and units: ``docs/conventions.md``.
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


#: What each verdict level tells the reader to do, shown next to it at the top of the page.
_LEVEL_MEANING = {
    "good": "within the good limits below: fit to put on the robot",
    "usable": "usable with care: read the reasons below before you put it on the robot",
    "do_not_use": "do not put this transform on a robot: read the reasons below",
}


def _verdict_level(result: Mapping[str, Any]) -> str | None:
    """The verdict's level (``good``, ``usable``, ``do_not_use`` or another string), or None without a verdict."""
    head = _verdict_head(result.get("verdict"))
    return None if head is None else head[0]


def _verdict_reasons(verdict: Any) -> list[dict[str, Any]]:
    """The verdict's reasons as dicts with ``grade, code, what, value, limit, cause, advice, views``.

    ``verdict["details"]`` (one dict per reason, same order as ``reasons``) when present; a result.json written
    before ``details`` existed gives each reason as ``what`` only, ungraded (``grade`` ""): which of them decided
    the level is not recorded there.
    """
    head = _verdict_head(verdict)
    if head is None:
        return []
    _, texts, advice = head
    details = verdict.get("details") if isinstance(verdict, Mapping) else None
    if isinstance(details, Sequence) and not isinstance(details, str) and details:
        out = []
        for d in details:
            if not isinstance(d, Mapping):
                continue
            views = d.get("views") or []
            what = str(d.get("what") or "")
            if d.get("title"):  # a finding: its plain headline, then its code
                what = f"{d['title']} ({what})"
            out.append({
                "grade": str(d.get("grade") or "info"), "code": d.get("code"), "what": what,
                "value": d.get("value"), "limit": d.get("limit"), "cause": d.get("cause"),
                "advice": d.get("advice"), "views": [int(v) for v in views if isinstance(v, (int, np.integer))],
            })
        return out
    out = [{"grade": "", "code": None, "what": t, "value": None, "limit": None, "cause": None, "advice": None,
            "views": []} for t in texts]
    if advice and out:
        out[-1]["advice"] = advice
    return out


def _view_links(views: Iterable[int]) -> str:
    return ", ".join(f'<a href="#view-{int(v)}">view {int(v)}</a>' for v in views)


def _shorten_paths(text: Any, folder: str) -> Any:
    """``text`` with ``folder/`` dropped from the image paths it quotes (names as the views table shows them)."""
    if not folder or not isinstance(text, str):
        return text
    return text.replace(folder.rstrip(os.sep) + os.sep, "")


def _verdict_top(result: Mapping[str, Any], folder: str = "") -> str:
    """The verdict banner: level, what it means, and each reason with its value, limit, likely cause and advice.

    Image paths in the reasons are shortened to names relative to ``folder`` (as in the views table).
    """
    verdict = result.get("verdict")
    head = _verdict_head(verdict)
    parts = ['<section id="verdict"><h2>Verdict</h2>']
    if head is None:
        has_diag = any(result.get(k) is not None for k in ("checks", "validation"))
        parts.append(
            '<p class="muted" id="no-verdict">No verdict in result.json'
            + ("" if has_diag else " (no verdict, checks or validation: no diagnostics in result.json)")
            + ": judge the result from the residuals, the reprojection of the predicted corners and the views below."
            "</p></section>"
        )
        return "\n".join(parts)
    status = head[0]
    cls = _severity_class(status)
    items = []
    for r in _verdict_reasons(verdict):
        r = {k: _shorten_paths(v, folder) for k, v in r.items()}
        g = _severity_class(r["grade"])
        rows = []
        if r["value"] is not None:
            rows.append(f"<div><span class='k'>value</span> {_e(r['value'])}</div>")
        if r["limit"] is not None:
            rows.append(f"<div><span class='k'>limit</span> {_e(r['limit'])}</div>")
        if r["cause"]:
            rows.append(f"<div><span class='k'>likely cause</span> {_e(r['cause'])}</div>")
        if r["advice"]:
            rows.append(f"<div class='advice'><span class='k'>what to do</span> {_e(r['advice'])}</div>")
        if r["views"]:
            rows.append(f"<div><span class='k'>views</span> {_view_links(r['views'])}</div>")
        grade = str(r["grade"]).replace("_", " ")
        badge = f'<span class="badge {g}">{_e(grade)}</span> ' if grade else ""
        items.append(
            f'<li class="reason {g}">{badge}<b>{_e(r["what"])}</b>'
            f"{''.join(rows)}</li>"
        )
    meaning = _LEVEL_MEANING.get(status, "")
    parts.append(
        f'<div class="banner {cls}" id="verdict-banner"><span class="status">{_e(_level_text(status))}</span> '
        f"{_e(meaning)}" + (f'<ul class="reasons">{"".join(items)}</ul>' if items else "") + "</div>"
    )
    parts.append("</section>")
    return "\n".join(parts)


def _not_good_warning(result: Mapping[str, Any]) -> str:
    """A warning to show above the copy-paste blocks when the verdict is not ``good`` ("" when it is)."""
    level = _verdict_level(result)
    if level is None or level == "good":
        return ""
    cls = _severity_class(level)
    return (
        f'<div class="banner {cls} export-warning" role="alert"><span class="status">Verdict: '
        f"{_e(_level_text(level))}</span> {_e(_LEVEL_MEANING.get(level, ''))} "
        '(<a href="#verdict">the reasons</a>). The blocks below are the transform as estimated, not a '
        "recommendation to use it.</div>"
    )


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
    return f'<div class="scroll"><table class="repr">{body}</table></div>'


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
        _not_good_warning(result),
        '<h3>ROS 2 static transform</h3>',
        f'<pre class="code" id="ros2-cmd">{_e(cmd)}</pre>',
        "<h3>URDF joint</h3>",
        f'<pre class="code">{_e(urdf)}</pre>',
        "<details><summary>Matrix at full precision (<code>numpy.loadtxt</code> reads it)</summary>",
        f'<pre class="code">{_e(full)}</pre></details>',
    ]
    parts.append(_uncertainty_block(unc, name, other.get("name", "")))
    parts.append(_components_block(result.get("refinement") or {}))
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


_SOURCE_TEXT = {"data": "from the data", "given": "given by you (config prior:)",
                "prior": "your prior, combined with the data"}


def _components_block(ref: Mapping[str, Any]) -> str:
    """Which translation components came from the data and which from the user (``refinement.components``,
    ``refinement.low_dof``; written for priors and for motion about one axis), or nothing."""
    comps = ref.get("components")
    if not comps:
        return ""
    rows = []
    for c in comps:
        src = c.get("source", "data")
        text = _SOURCE_TEXT.get(src, src)
        follows = {k: v for k, v in (c.get("follows") or {}).items() if k != c.get("name")}
        if src == "data" and follows:
            k, v = max(follows.items(), key=lambda kv: abs(kv[1]))
            if abs(v) > 0.5:
                text = f"from the data, together with {k} (moves {v:+.3g} mm per mm of it)"
        cls = "warn" if src != "data" else ""
        data_sigma = c.get("data_sigma_mm")
        rows.append(
            f'<tr class="{cls}"><td><code>{_e(c.get("name"))}</code> ({_e(c.get("frame"))} frame)</td>'
            f'<td class="num">{_num(c.get("value_mm"), 3)}</td><td class="num">{_num(c.get("sigma_mm"), 3)}</td>'
            f'<td class="num">{"not determined" if data_sigma is None else _num(data_sigma, 3)}</td>'
            f"<td>{_e(text)}</td></tr>"
        )
    head = ("<tr><th>component</th><th>value, mm</th><th>1-sigma (refinement), mm</th>"
            "<th>1-sigma from the data alone, mm</th>"
            "<th>source</th></tr>")
    parts = ['<h3 id="components">Where each translation component comes from</h3>']
    lo = ref.get("low_dof")
    if lo:
        ax = ", ".join(f"{v + 0.0:.3f}" for v in lo.get("axis_X", []))
        F, crit, sd = lo.get("tilt_F"), lo.get("tilt_F_crit"), lo.get("data_sigma_along_axis_mm")
        parts.append(
            f"<p>Every motion rotates about nearly one axis ({_e(ax)}; axis spread {_num(lo.get('axis_spread_deg'), 2)}"
            f" deg): the translation along it is determined only by the axes' tilt ({_num(lo.get('tilt_rms_deg'), 3)}"
            f" deg RMS; tilt statistic F = {'inf' if F is None else _num(F, 3)}, the data count as determining it "
            f"above {_num(crit, 3)}) or by your value. Its sigma from the data alone: "
            f"{'not determined' if sd is None else _num(sd, 3) + ' mm'}"
            f" (refused above {_num(lo.get('sigma_limit_mm'), 4)} mm without a value).</p>")
    parts.append(f'<table class="grid small"><thead>{head}</thead><tbody>{"".join(rows)}</tbody></table>')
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
        own = (unc.get(n) or {}).get("without_correlated_robot_error") if isinstance(unc.get(n), Mapping) else None
        if isinstance(own, Mapping):
            rows.append(
                f"<tr><td class='small'>{_e(n)} without the error the robot poses share</td>"
                f"<td class='num'>{_vec(own.get('sigma_rotation_deg') or [], 4)}</td>"
                f"<td class='num'>{_vec(own.get('sigma_translation_mm') or [], 3)}</td></tr>"
            )
    parts = ['<h3>Uncertainty (one sigma)</h3>']
    if rows:
        parts.append(
            '<div class="scroll"><table class="grid compact"><thead><tr><th>transform</th><th>rotation about parent '
            "x y z [deg]</th><th>child origin along parent x y z [mm]</th></tr></thead><tbody>" + "".join(rows)
            + "</tbody></table></div>"
        )
    how = []
    if unc.get("source"):
        how.append(f"from the {_e(unc['source'])}")
    if unc.get("model_error_factor") is not None:
        dof = (f" ({_num(unc['model_error_dof'], 0)} degrees of freedom)" if unc.get("model_error_dof") is not None
               else "")
        how.append(f"variance scaled by {_num(unc['model_error_factor'], 3, fixed=False)} for the model error the "
                   f"views show{dof}")
    if how:
        parts.append(f'<p class="small">{"; ".join(how)}.</p>')
    points = [p for p in unc.get("points") or [] if isinstance(p, Mapping)]
    if points:
        prow = "".join(
            f"<tr><td class='num'>{_vec(p.get('point_m') or [], 4)}</td><td>{_e(p.get('given_frame'))}</td>"
            f"<td>{_e(p.get('error_frame'))}</td><td class='num'>{_vec(p.get('sigma_mm') or [], 3)}</td>"
            f"<td class='num'>{_num(p.get('sigma_radial_mm'), 3)}</td><td class='num'>{_num(p.get('radius95_mm'), 3)}"
            "</td></tr>"
            for p in points
        )
        parts.append(
            "<h3>Predicted position error of a point</h3>"
            '<div class="scroll"><table class="grid compact"><thead><tr><th>point [m]</th><th>given in</th>'
            "<th>error in</th><th>one sigma x y z [mm]</th><th>radial one sigma [mm]</th><th>95 % radius [mm]</th>"
            f"</tr></thead><tbody>{prow}</tbody></table></div>"
        )
    cov = unc.get("cov")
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
                f'<div class="scroll"><table class="grid small"><thead><tr><th></th>{head}</tr></thead><tbody>{body}'
                "</tbody></table></div></details>"
            )
    return "\n".join(parts)


#: Finding codes of each check (``checks.figures`` or ``validation`` block): they decide its pass / warn / fail mark.
_CHECK_CODES = {
    "inversion": ("inverted_robot_poses", "inverted_target_poses", "inverted_robot_and_target_poses",
                  "swapped_setup", "negative_target_depth"),
    "scale": ("scale_mismatch",),
    "pairs": ("pair_inconsistency",),
    "degeneracy": ("too_few_views", "insufficient_rotation", "degenerate_axis", "low_dof_motion",
                   "weak_axis_spread", "small_rotations"),
    "distortion": ("distortion_mismatch",),
    "time_skew": ("time_skew", "time_offset"),
    "loo": ("loo_outlier", "loo_fold_failed", "loo_subset"),
    "consistency": (),
    "agreement": ("solver_disagreement",),
    "stability": ("rests_on_one_view", "model_error"),
}  # fmt: skip
_MARK = {"ok": "✓ pass", "warn": "! warn", "bad": "✗ fail", "info": "i info"}


def _f(x: Any, digits: int = 3) -> str:
    """A number to ``digits`` significant digits (plain text, escaped later), "?" when absent."""
    return "?" if x is None else _num(x, digits, fixed=False)


def _check_rows(result: Mapping[str, Any]) -> list[tuple[str, str, str, str, tuple[str, ...]]]:
    """(key, check, value, limit, codes) of every check result.json holds, in the order they ran.

    The limits are the rules of :mod:`handeyecal.diagnose` (its constants, or the thresholds the check wrote).
    """
    from ..diagnose import checks as ck
    from ..diagnose import validation as va

    checks = result.get("checks")
    fig = checks.get("figures") if isinstance(checks, Mapping) else None
    fig = fig if isinstance(fig, Mapping) else {}
    val = result.get("validation")
    val = val if isinstance(val, Mapping) else {}
    rows: list[tuple[str, str, str, str, tuple[str, ...]]] = []
    inv = fig.get("inversion")
    if isinstance(inv, Mapping) and isinstance(inv.get("given"), Mapping):
        alt = [(k, b) for k, b in inv.items() if k.endswith("inverted") and isinstance(b, Mapping)]
        value = f"rotation RMS {_f(inv['given'].get('rms_rotation_deg'))} deg as given" + "".join(
            f"; {_f(b.get('rms_rotation_deg'))} deg with the {k.replace('_', ' ')}" for k, b in alt)
        rows.append(("inversion", "pose conventions (inverted or swapped poses)", value,
                     f"fail when an alternative fits {_f(ck.INVERSION_RATIO, 2)}x better and below "
                     f"{_f(ck.INVERSION_PLAUSIBLE_DEG, 2)} deg (the poses are given the other way)",
                     _CHECK_CODES["inversion"]))
    sc = fig.get("scale")
    if isinstance(sc, Mapping) and sc.get("ratio") is not None:
        se = f" ± {_f(sc.get('ratio_se'), 2)}" if sc.get("ratio_se") is not None else ""
        implied = (f" (implied target size {_f(sc['implied_square_mm'], 4)} mm)"
                   if sc.get("implied_square_mm") is not None else "")
        rows.append(("scale", "target size (camera motion / robot motion)",
                     f"ratio {_f(sc['ratio'], 4)}{se}{implied}",
                     f"pass within {_f(100 * ck.SCALE_TOLERANCE, 2)} % of 1, warn up to and fail beyond "
                     f"{_f(100 * ck.SCALE_ERROR, 2)} %",
                     _CHECK_CODES["scale"]))
    pr = fig.get("pairs")
    if isinstance(pr, Mapping) and pr.get("n_pairs") is not None:
        rows.append(("pairs", "pairs of views consistent (rotation angle, screw pitch)",
                     f"{_e(pr.get('n_inconsistent_pairs', 0))} of {_e(pr['n_pairs'])} pairs inconsistent",
                     f"a pair is inconsistent beyond {_f(pr.get('k_sigma', ck.K_SIGMA), 2)} robust sigmas "
                     f"({_f(pr.get('threshold_angle_deg'))} deg, {_f(pr.get('threshold_pitch_mm_median'))} mm); fail "
                     "when views disagree in most of their pairs, warn when over 10 % of the pairs (and over 3) do",
                     _CHECK_CODES["pairs"]))
    dg = fig.get("degeneracy")
    if isinstance(dg, Mapping) and dg.get("axis_spread_deg") is not None:
        rows.append(("degeneracy", "motion diversity (rotation axes and angles)",
                     f"axis spread {_f(dg['axis_spread_deg'])} deg, median rotation "
                     f"{_f(dg.get('median_informative_rotation_deg', dg.get('median_rotation_deg')))} deg over "
                     f"{_e(dg.get('n_informative', '?'))} of {_e(dg.get('n_motions', '?'))} motions",
                     f"axis spread and median rotation at least {_f(ck.WEAK_AXIS_SPREAD_DEG, 2)} deg and "
                     f"{_f(ck.WEAK_ROTATION_DEG, 2)} deg", _CHECK_CODES["degeneracy"]))
    ds = fig.get("distortion")
    if isinstance(ds, Mapping) and ds.get("shift_rms_px") is not None:
        from ..diagnose.intrinsics import DISTORTION_ALPHA, DISTORTION_MIN_SHIFT_PX

        rows.append(("distortion", "lens distortion the intrinsics lack",
                     f"a fitted k1 moves the corners {_f(ds['shift_rms_px'])} px RMS (p = {_f(ds.get('p_value'), 2)})",
                     f"flagged when p < {_f(DISTORTION_ALPHA, 2)} and the shift is at least "
                     f"{_f(DISTORTION_MIN_SHIFT_PX, 2)} px", _CHECK_CODES["distortion"]))
    ts = fig.get("time_skew")
    if isinstance(ts, Mapping) and ts.get("median_offset_s") is not None:
        rows.append(("time_skew", "time skew (camera minus robot timestamp)",
                     f"median {_f(ts['median_offset_s'])} s, from {_f(ts.get('min_offset_s'))} to "
                     f"{_f(ts.get('max_offset_s'))} s",
                     f"every view within {_f(ts.get('max_skew_s', ck.MAX_SKEW_S), 2)} s", _CHECK_CODES["time_skew"]))
    loo = val.get("loo")
    summ = loo.get("summary") if isinstance(loo, Mapping) else None
    if isinstance(summ, Mapping):
        rows.append(("loo", "leave-one-view-out prediction (each view predicted by a fit without it)",
                     f"median {_f(summ.get('median_center_mm'))} mm and {_f(summ.get('median_rotation_deg'))} deg, "
                     f"worst {_f(summ.get('max_center_mm'))} mm and {_f(summ.get('max_rotation_deg'))} deg",
                     f"no view above the other used views' median + {_f(va.LOO_K_SIGMA, 2)} robust sigmas, twice "
                     f"their median and {_f(va.LOO_GAP, 2)}x their largest (floors {_f(va.LOO_FLOOR_MM, 2)} mm, "
                     f"{_f(va.LOO_FLOOR_DEG, 2)} deg, {_f(va.LOO_FLOOR_PX, 2)} px); the median is quoted in the "
                     "verdict", _CHECK_CODES["loo"]))
    cons = val.get("consistency")
    if isinstance(cons, Mapping) and cons.get("std_rotation_deg") is not None:
        rows.append(("consistency", f"spread of {_e(cons.get('name', 'the fixed transform'))} over the views",
                     f"RMS {_f(cons.get('std_translation_mm'))} mm and {_f(cons.get('std_rotation_deg'))} deg, "
                     f"worst {_f(cons.get('max_translation_mm'))} mm and {_f(cons.get('max_rotation_deg'))} deg",
                     "none: evidence quoted in the verdict", ()))
    ag = val.get("agreement")
    if isinstance(ag, Mapping) and ag.get("spread_rotation_deg") is not None:
        rows.append(("agreement", f"closed-form solvers agree ({len(ag.get('methods') or [])} solvers)",
                     f"largest difference {_f(ag['spread_rotation_deg'])} deg and "
                     f"{_f(ag.get('spread_translation_mm'))} mm",
                     f"below {_f(ag.get('allowed_rotation_deg'))} deg and {_f(ag.get('allowed_translation_mm'))} mm "
                     "(from the uncertainty)", _CHECK_CODES["agreement"]))
    st = val.get("stability")
    if isinstance(st, Mapping) and isinstance(st.get("largest_share"), Mapping):
        ls = st["largest_share"]
        jk = st.get("jackknife_over_model_sigma") or {}
        rows.append(("stability", "no single view carries the result (jackknife)",
                     f"view {_e(ls.get('view'))} carries {_num(100 * float(ls.get('share', 0)), 0)} % of the "
                     f"variance; the views move the result {_f(jk.get('translation'))}x (translation) and "
                     f"{_f(jk.get('rotation'))}x (rotation) the spread the model expects",
                     f"no view above {_num(100 * va.REST_SHARE, 0)} % while the spread is over "
                     f"{_f(va.REST_FACTOR, 2)}x what the model expects", _CHECK_CODES["stability"]))
    return rows


def _checks_table(result: Mapping[str, Any], findings: list[dict[str, Any]]) -> str:
    """Each check with its value, its limit and a pass / warn / fail mark (the worst of its findings)."""
    rows = []
    for _key, name, value, limit, codes in _check_rows(result):
        mine = [f for f in findings if f["code"] in codes]
        # a check without a rule of its own (quoted as evidence) is marked info, not pass
        cls = min((_severity_class(f["severity"]) for f in mine), key=_SEVERITY_ORDER.__getitem__,
                  default="ok" if codes else "info")
        link = "".join(f' <a href="#finding-{findings.index(f)}">{_e(f["code"])}</a>' for f in mine)
        rows.append(
            f'<tr class="{cls}"><td class="mark"><span class="badge {cls}">{_MARK[cls]}</span>{link}</td>'
            f'<td>{_e(name)}</td><td data-label="value">{value}</td><td data-label="limit">{_e(limit)}</td></tr>'
        )
    if not rows:
        return ""
    return (
        '<div class="scroll"><table class="grid checks stack" id="checks-table"><thead><tr><th>result</th>'
        "<th>check</th><th>value</th><th>limit</th></tr></thead><tbody>" + "".join(rows) + "</tbody></table></div>"
    )


def _checks_section(result: Mapping[str, Any], findings: list[dict[str, Any]]) -> str:
    """The warnings with their advice, then every check as a table."""
    parts = ['<section id="checks"><h2>Checks and warnings</h2>']
    has_diag = any(result.get(k) is not None for k in ("verdict", "checks", "validation"))
    if not has_diag:
        parts.append('<p class="muted">No diagnostics in result.json (no verdict, checks or validation).</p>'
                     "</section>")
        return "\n".join(parts)
    if findings:
        parts.append("<h3>Warnings</h3>")
        rows = []
        for k, f in enumerate(findings):
            cls = _severity_class(f["severity"])
            value = "" if f["value"] is None else f"{_generic_value(f['value'])} {_e(f['unit'])}"
            rows.append(
                f'<tr class="{cls}" id="finding-{k}"><td><span class="badge {cls}">{_e(f["severity"])}</span></td>'
                f"<td><code>{_e(f['code'])}</code></td><td>{_e(f['message'])}"
                f"{'<div class=advice>→ ' + _e(f['advice']) + '</div>' if f['advice'] else ''}</td>"
                f"<td class='num' data-label='value'>{value}</td>"
                f"<td data-label='views'>{_view_links(f['views'])}</td></tr>"
            )
        parts.append(
            '<div class="scroll"><table class="grid findings stack"><thead><tr><th>severity</th><th>code</th>'
            "<th>finding and advice</th><th>value</th><th>views</th></tr></thead><tbody>" + "".join(rows)
            + "</tbody></table></div>"
        )
    else:
        parts.append('<p class="muted">The checks found nothing to warn about.</p>')
    table = _checks_table(result, findings)
    if table:
        parts += ["<h3>Checks</h3>", table]
    parts.append("</section>")
    return "\n".join(parts)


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


def _config_folder(result: Mapping[str, Any]) -> str:
    """The config file's folder (normalised), "" when result.json does not name the config."""
    cfg = (result.get("provenance") or {}).get("config")
    return os.path.dirname(os.path.normpath(str(cfg))) if cfg else ""


def _image_names(result: Mapping[str, Any]) -> tuple[str, str, list[str]]:
    """(how the names are relative, folder, each view's image name), paths normalised (no ``..``).

    Names are relative to the config's folder when every image lies in it, else to the images' common folder.
    """
    images = [os.path.normpath(str(v.get("image"))) if v.get("image") else "" for v in result.get("views", [])]
    base = _config_folder(result)
    if base and images and all(images):
        rel = [os.path.relpath(p, base) if os.path.isabs(p) == os.path.isabs(base) else p for p in images]
        if not any(r == ".." or r.startswith(".." + os.sep) for r in rel):
            return "config", base, rel
    folder, names = _common_folder(images)
    return ("common" if folder else ""), folder, names


def _path_html(path: str) -> str:
    """A path as HTML that a narrow column breaks after a folder separator rather than inside the file name."""
    return "/<wbr>".join(_e(part) for part in path.split("/"))


def _unused_section(result: Mapping[str, Any], names: list[str]) -> str:
    """The views not used, each with its image name and why, linked to its row."""
    views = list(result.get("views", []))
    unused = [(k, v) for k, v in enumerate(views) if not v.get("used")]
    parts = ['<section id="unused"><h2>Views not used <span class="frames">'
             f"{len(unused)} of {len(views)}</span></h2>"]
    if not unused:
        parts.append(f"<p>All {len(views)} views were used.</p></section>")
        return "\n".join(parts)
    rows = "".join(
        f'<tr><td><a href="#view-{int(v["index"])}">view {int(v["index"])}</a></td>'
        f"<td class='file'>{_path_html(names[k])}</td><td>{_e(v.get('reason') or 'no reason given')}</td></tr>"
        for k, v in unused
    )
    parts.append('<div class="scroll"><table class="grid compact unused-views"><thead><tr><th>view</th>'
                 f"<th>image</th><th>why not used</th></tr></thead><tbody>{rows}</tbody></table></div></section>")
    return "\n".join(parts)


#: (anchor, title) of the page's sections, in order.
_SECTIONS = (
    ("verdict", "Verdict"), ("unused", "Views not used"), ("result", "Result"), ("checks", "Checks and warnings"),
    ("views", "Views"), ("figures", "Figures"), ("coverage", "Coverage"), ("streams", "Streams"),
    ("details", "Details"),
)


def _toc(result: Mapping[str, Any] | None = None) -> str:
    """The contents; the Streams section only for a run that has one."""
    has_streams = bool((result or {}).get("streams"))
    links = "".join(f'<li><a href="#{a}">{_e(t)}</a></li>' for a, t in _SECTIONS if a != "streams" or has_streams)
    return f'<nav id="toc" aria-label="contents"><ol>{links}</ol></nav>'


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
    how, folder, names = _image_names(result)
    if how == "config":
        parts.append(f'<p class="small">Image names relative to the config\'s folder <code>{_e(folder)}</code></p>')
    elif folder:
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
        for f in by_view.get(i, []):  # said once, in the findings table: the row links to it
            sc = _severity_class(f["severity"])
            notes.append(f"<div><a class='badge {sc}' href='#finding-{findings.index(f)}'>"
                         f"{_e(f['code'] or f['severity'])}</a></div>")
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
            lab = "data-label='held-out centre [mm] / rotation [deg] / RMS [px]'"
            held = f"<td class='num' {lab}>—</td>" if not e else (
                f"<td class='num' {lab}>{_num(e.get('center_mm', e.get('translation_mm')), 2)} / "
                f"{_num(e.get('rotation_deg'), 3)} / {_num(e.get('reprojection_rms_px'), 2)}</td>"
            )
        full = os.path.normpath(str(v["image"])) if v.get("image") else ""
        rows.append(
            f'<tr class="{cls}" id="view-{i}">'
            f"<td class='file' title='{_e(full)}'><b class='vi'>{i}</b> {_path_html(names[k])}"
            f"<div class='muted'>{_e(v.get('pose_source', ''))}</div><div>{badge}</div></td>{thumb}"
            f"<td class='num' data-label='points'>{_e(v.get('n_points', ''))}</td>"
            f"<td class='num' data-label='PnP RMS [px]'>{_num(v.get('reprojection_rms_px'), 3)}</td>"
            f"<td class='num' data-label='predicted RMS / max [px]'>{pred}</td>"
            f"<td class='num' data-label='residual [deg / mm]'>{residual}</td>{held}"
            f"<td class='notes'>{''.join(notes)}</td></tr>"
        )
    parts.append(f'<div class="scroll"><table class="grid views stack"><thead><tr>{head}</tr></thead>'
                 f'<tbody>{"".join(rows)}</tbody></table></div>')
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


def _figure_html(fid: str, caption: str, fig: Any) -> str:
    """One figure as an inline SVG ``<figure>``; on a phone it keeps a readable width and scrolls inside its box,
    so the page does not overflow."""
    from .figures import svg_data_uri

    min_px = min(_FIGURE_MIN_PX, round(96 * fig.get_figwidth()))
    return (f'<figure id="{fid}"><div class="scroll"><img src="{svg_data_uri(fig)}" alt="{_e(caption)}" '
            f'style="min-width:{min_px}px"></div><figcaption>{_e(caption)}</figcaption></figure>')


def _coverage_section(result: Mapping[str, Any]) -> str:
    """Coverage of the rotation axes and of the image, and the predicted error against the number of views
    (``result.json`` ``coverage`` and ``refinement.predicted_sigma_by_n``; ``handeyecal.diagnose.coverage``)."""
    from ..plan import STOP_FRACTION
    from .figures import sigma_by_n_figure

    cov = result.get("coverage") or {}
    rows = []
    ax = cov.get("rotation_axes") or {}
    if ax.get("eigenvalues"):
        ev = ax["eigenvalues"]
        least = ", ".join(f"{v:.2f}" for v in ax["least_covered_axis"])
        rows.append(("Rotation axes", f"{ax['n_motions']} motions between the used views, median "
                     f"{_num(ax.get('median_angle_deg'), 1)} deg; axis spread (eigenvalues of the angle-weighted "
                     f"axis scatter, 1/3 each when every direction is covered, 1, 0, 0 for one axis): "
                     f"{', '.join(f'{v:.2f}' for v in ev)}; least covered axis ({_e(ax['frame'])} frame): "
                     f"({least})"))
    elif ax:
        rows.append(("Rotation axes", f"{ax.get('n_motions', 0)} motions rotate 1 deg or more: too few for an "
                     "axis spread"))
    img = cov.get("image")
    if img:
        rows.append(("Image", f"{100 * img['covered_fraction']:.0f} % of the {img['grid'][0]} × {img['grid'][1]} "
                     f"cells hold a used view's corner; their convex hull covers {100 * img['hull_fraction']:.0f} % "
                     f"of the image ({img['n_points']} corners; <a href=\"#fig-coverage\">figure</a>)"))
    curve = [c for c in ((result.get("refinement") or {}).get("predicted_sigma_by_n") or [])
             if c.get("rotation_deg") is not None]
    if len(curve) >= 2:
        a, b = curve[-2], curve[-1]
        imp_r = 1 - b["rotation_deg"] / a["rotation_deg"]
        imp_t = 1 - b["translation_mm"] / a["translation_mm"]
        avg = 1 - math.sqrt(b["n"] / (b["n"] + 1))
        rows.append(("Predicted error", f"with all {b['n']} used views {_num(b['rotation_deg'], 4)} deg and "
                     f"{_num(b['translation_mm'], 3)} mm one-sigma (root-sum-square over the axes; noise only, "
                     f"the Cramér-Rao bound of the refinement's model); the last view lowered it by "
                     f"{100 * imp_r:.1f} % and {100 * imp_t:.1f} %, one more view like the average one would lower "
                     f"it by about {100 * avg:.1f} %. "
                     "<code>handeyecal plan CONFIG --next</code> finds the pose that lowers it most and says when "
                     f"more poses stop helping (the best one gains less than {100 * STOP_FRACTION:.0f} %)"))
    if not rows:
        return ""
    body = "".join(f"<tr><th>{_e(k)}</th><td>{v}</td></tr>" for k, v in rows)
    parts = ['<section id="coverage"><h2>Coverage</h2>', f'<table class="kv">{body}</table>']
    fig = sigma_by_n_figure(result)
    if fig is not None:
        caption = ("Predicted one-sigma of the hand-eye transform with the first n used views (dataset order), and "
                   "its continuation for more views like the average one")
        parts.append(_figure_html("fig-sigma-n", caption, fig))
    parts.append("</section>")
    return "\n".join(parts)


def _figures_section(result: Mapping[str, Any], corners: Mapping[int, ViewCorners],
                     findings: list[dict[str, Any]]) -> str:
    from .figures import (
        consistency_figure,
        corner_residuals_figure,
        coverage_figure,
        reprojection_figure,
        residuals_figure,
        rotation_axes_figure,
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
        parts.append(_figure_html(fid, caption, fig))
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
    cs = ref.get("camera_scale") or {}
    if cs.get("scale") is not None:  # target poses up to scale (camera_motion_scale), estimated with X
        rows.append(
            f"<tr><th>camera motion scale [units / m]</th><td class='num'>{_num(cs['scale'], 5, fixed=False)} ± "
            f"{_num(cs.get('scale_sigma'), 2, fixed=False)}</td><td>estimated with the hand-eye transform (target "
            f"translations known up to scale; closed form {_num(cs.get('closed_form_scale'), 5, fixed=False)})"
            "</td></tr>")
        if cs.get("model") == "drift":
            rows.append(
                f"<tr><th>scale drift [log, over the views]</th><td class='num'>{_num(cs.get('log_drift'), 4)} ± "
                f"{_num(cs.get('log_drift_sigma'), 4)}</td><td>scale at the last view "
                f"{_num(cs.get('scale_last'), 5, fixed=False)}</td></tr>")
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


def _candidates_table(result: Mapping[str, Any]) -> str:
    """Every closed-form solution and the refined result side by side: each one's own residuals (where the
    closed-form step compared it) and how far its hand-eye transform lies from the result's."""
    from ..se3 import rotation_distance

    cand = result.get("candidates") or {}
    val = result.get("validation")
    agree = val.get("agreement") if isinstance(val, Mapping) else None
    by_method = (agree or {}).get("X_by_method") if isinstance(agree, Mapping) else None
    by_method = by_method if isinstance(by_method, Mapping) else {}
    methods = list(by_method) + [k for k in cand if k not in by_method]
    if not methods:
        return ""
    X = np.asarray(result["hand_eye"]["matrix"], dtype=float)
    start = (result.get("refinement") or {}).get("start")
    chosen = result.get("method")
    body = []
    for k in methods:
        c = cand.get(k) or {}
        d_r = d_t = None
        if by_method.get(k) is not None:
            Xk = np.asarray(by_method[k], dtype=float)
            d_r = float(np.rad2deg(rotation_distance(Xk[:3, :3], X[:3, :3])))
            d_t = 1e3 * float(np.linalg.norm(Xk[:3, 3] - X[:3, 3]))
        role = "the result" if k == chosen else "start of the refinement" if k == start else ""
        body.append(
            f"<tr{' class=chosen' if role else ''}><td>{_e(k)}</td><td>{_e(role)}</td>"
            f"<td class='num'>{_num(c.get('rms_rotation_deg'), 4)} / {_num(c.get('rms_translation_mm'), 3)}</td>"
            f"<td class='num'>{_num(d_r, 4)} / {_num(d_t, 3)}</td></tr>"
        )
    if chosen not in methods:
        res = result.get("residuals") or {}
        body.insert(0, f"<tr class=chosen><td>{_e(chosen)}</td><td>the result (refined)</td>"
                    f"<td class='num'>{_num(res.get('rms_rotation_deg'), 4)} / "
                    f"{_num(res.get('rms_translation_mm'), 3)}</td><td class='num'>0 / 0</td></tr>")
    return (
        "<h3>Closed-form solutions and the result</h3>"
        '<div class="scroll"><table class="grid small candidates"><thead><tr><th>method</th><th>role</th>'
        "<th>own RMS residual rotation [deg] / translation [mm]</th>"
        "<th>differs from the result: rotation [deg] / translation [mm]</th></tr></thead>"
        f"<tbody>{''.join(body)}</tbody></table></div>"
        '<p class="muted small">Own residual: each solver\'s fit to the views it was given, for the solvers the '
        "closed-form step compares to pick the refinement's start (— for the others). Difference: the hand-eye "
        "transform's rotation angle and translation distance from the result's.</p>"
    )


def _streams_section(result: Mapping[str, Any]) -> str:
    """Continuous capture (``result.json`` ``streams``): the clock offset (the cross-correlation curve, the coarse
    and the refined value with its sigma), the streams' rates and gaps, the keyframes, and every dropped image with
    the reason. Empty for runs without streams."""
    from .figures import clock_offset_figure

    st = result.get("streams")
    if not st:
        return ""
    off = st.get("offset") or {}
    rows = []
    if off.get("source") == "estimated":
        c, f = off.get("coarse") or {}, off.get("fine") or {}
        ru = ("" if c.get("runner_up_ms") is None else
              f"; the next peak, at {_num(c['runner_up_ms'], 1)} ms, reaches r = {_num(c['runner_up_correlation'], 3)}")
        fitted = ("the rotations alone (R_X, R_Y and the offset: the camera stream's translations are known only "
                  "up to scale)" if f.get("rotation_only") else "X and Y")
        rows.append(("Clock offset", f"<b>{_num(off['value_ms'], 3)} ms ± {_num(off['sigma_ms'], 3)} ms</b> "
                     f"(robot clock minus camera clock, one sigma): the maximum-likelihood value with {fitted} "
                     f"over {f.get('n_used', '?')} images, started from the cross-correlation peak at "
                     f"{_num(c.get('offset_ms'), 2)} ms (r = {_num(c.get('peak_correlation'), 3)}{ru})"))
        term = off.get("x_uncertainty") or {}
        if term.get("included"):
            w0, w1 = term["x_sigma_without"], term["x_sigma_with"]
            rows.append(("Offset in X's uncertainty",
                         f"{_num(100 * term['x_variance_share'], 0)} % of X's variance: X's one sigma (norm over "
                         f"the axes) {_num(w0['rotation_deg'], 3)} deg, {_num(w0['translation_mm'], 3)} mm at the "
                         f"estimated offset, {_num(w1['rotation_deg'], 3)} deg, {_num(w1['translation_mm'], 3)} mm "
                         f"with its uncertainty (the reported one; X moves by "
                         f"{_num(term['dX_ddt_translation_mm_per_ms'], 3)} mm per ms of offset)"))
    else:
        rows.append(("Clock offset", f"{_num(off.get('value_ms'), 3)} ms, given in the config"))
    rob, cam = st.get("robot") or {}, st.get("camera") or {}
    gaps = rob.get("gaps_s") or []
    rows.append(("Streams", f"robot {_e(rob.get('name'))} at {_num(rob.get('rate_hz'), 1)} Hz"
                 + (f", {len(gaps)} gap(s): " + ", ".join(f"{a:.3f}-{b:.3f} s" for a, b in gaps[:5]) if gaps else "")
                 + f"; camera {_e(cam.get('name'))} at {_num(cam.get('rate_hz'), 1)} Hz, {cam.get('n_samples')} "
                 "samples"))
    by = st.get("dropped_by_reason") or {}
    rows.append(("Pairing", f"{st.get('n_keyframes')} keyframes (sharp, spread over the motion) of "
                 f"{cam.get('n_samples')} images; {st.get('n_dropped')} dropped"
                 + (": " + "; ".join(f"{n} {_e(r)}" for r, n in by.items()) if by else "")))
    body = "".join(f"<tr><th>{_e(k)}</th><td>{v}</td></tr>" for k, v in rows)
    parts = ['<section id="streams"><h2>Streams</h2>', f'<table class="kv">{body}</table>']
    fig = clock_offset_figure(result)
    if fig is not None:
        caption = ("Cross-correlation of the flange's and the camera's angular speed magnitude against the clock "
                   "offset; the refined value (red, two-sigma band) is the maximum-likelihood estimate")
        parts.append(_figure_html("fig-offset", caption, fig))
    dropped = st.get("dropped") or []
    if dropped:
        shown = dropped[:200]
        trs = "".join(f"<tr><td>{d['index']}</td><td>{_num(d.get('t_camera_s'), 4)}</td><td>{_e(d['reason'])}</td>"
                      "</tr>" for d in shown)
        more = f"<p>and {len(dropped) - len(shown)} more (result.json)</p>" if len(dropped) > len(shown) else ""
        parts.append(f'<h3>Dropped images</h3><table class="data" id="streams-dropped"><thead><tr><th>camera '
                     f'sample</th><th>camera time [s]</th><th>reason</th></tr></thead><tbody>{trs}</tbody></table>'
                     f"{more}")
    parts.append("</section>")
    return "".join(parts)


def _details_section(result: Mapping[str, Any]) -> str:
    parts = ['<section id="details"><h2>Details</h2><div class="two even">']
    res = result.get("residuals") or {}
    over = "used views" if "residuals_all_views" in result else "all views"
    rows = [
        f"<tr><th>rotation [deg]</th><td class='num'>{_num(res.get('rms_rotation_deg'), 4)}</td></tr>"
        f"<tr><th>translation [mm]</th><td class='num'>{_num(res.get('rms_translation_mm'), 3)}</td></tr>"
    ]
    res_all = result.get("residuals_all_views")
    if isinstance(res_all, Mapping):
        rows.append(f"<tr><th>over all views [deg / mm]</th><td class='num'>{_num(res_all.get('rms_rotation_deg'), 4)}"
                    f" / {_num(res_all.get('rms_translation_mm'), 3)}</td></tr>")
    left = [f"<div><h3>Residuals (RMS over the {over})</h3>", f'<table class="kv">{"".join(rows)}</table>',
            _candidates_table(result)]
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
    prov = dict(result.get("provenance") or {})
    if prov:
        if prov.get("config"):
            prov["config"] = os.path.normpath(str(prov["config"]))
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
.scroll{overflow-x:auto;max-width:100%}
nav#toc ol{display:flex;flex-wrap:wrap;gap:4px 16px;list-style:none;padding:0;margin:10px 0 0;font-size:13px}
nav#toc a,.reasons a,.findings a{color:var(--info)}
.description{font-size:15px;margin:2px 0 6px}
.banner ul.reasons{list-style:none;padding-left:0}
.banner li.reason{margin:8px 0 0;padding:6px 0 0;border-top:1px solid rgba(0,0,0,.08)}
.banner li.reason div{margin:2px 0 0 4px}.banner li.reason .k{color:var(--muted);display:inline-block;min-width:6.5em}
.export-warning{font-size:14px}
.checks td.mark{white-space:nowrap}
th{overflow-wrap:normal;word-break:normal;hyphens:none}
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
.views td.file{overflow-wrap:anywhere;min-width:160px;max-width:220px;font-size:12.5px}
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
.kv td{overflow-wrap:anywhere}
.two.even{grid-template-columns:minmax(0,1.3fr) minmax(0,1fr)}
@media (max-width:900px){.two,.two.even{grid-template-columns:minmax(0,1fr)}}
@media (max-width:600px){main{padding:14px 12px 40px}
.repr tr{display:grid;grid-template-columns:auto minmax(0,1fr);column-gap:8px;margin-bottom:4px}
.repr td.num{grid-column:1/-1;padding-left:8px}.repr td.conv{max-width:none}
.views td.thumb img{width:200px;max-width:none}
figure .scroll img{width:640px;max-width:none}h1{font-size:19px}
table.stack thead{display:none}table.stack tr{display:block;border-bottom:1px solid var(--line);padding:4px 0}
table.stack td{display:block;border:0;padding:2px 6px;text-align:left;white-space:normal}
table.stack td[data-label]:not(:empty)::before{content:attr(data-label) ": ";color:var(--muted)}
table.stack td.file{max-width:none}.grid.stack td.num{text-align:left;white-space:normal}
table.stack td.thumb img{width:100%;max-width:360px}}
.unused-views td:first-child{white-space:nowrap}.unused-views td.file{min-width:160px;overflow-wrap:anywhere}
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
    _, folder, names = _image_names(result)
    findings = [{**f, "message": _shorten_paths(f["message"], folder), "advice": _shorten_paths(f["advice"], folder)}
                for f in collect_findings(result)]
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
        f'{_num(res.get("rms_translation_mm"), 2)} mm '
        f'({"used views" if "residuals_all_views" in result else "all views"})</span>',
        f'<span class="chip">method {_e(result.get("method"))}</span>',
    ]
    intr = result.get("intrinsics")
    if intr:
        chips.append(f'<span class="chip">intrinsics {_e(intr.get("source"))} ({_e(intr.get("model"))})</span>')
    title = f"{he.get('name', 'hand-eye')} {parent} → {child}"
    level = head[0] if head is not None else None
    if level is not None and level != "good":
        title = f"{_level_text(level)}: {title}"
    desc = result.get("description")
    body = [
        f"<header><h1>Hand-eye calibration: {_e(he.get('name', ''))}</h1>",
        (f'<p class="description" id="description">{_e(desc)}</p>' if desc else ""),
        f'<p class="sub">{_e(setup)} · camera <b>{_e(child)}</b> in <b>{_e(parent)}</b> · created '
        f"{_e(prov.get('created', '?'))} · handeyecal {_e(prov.get('version', __version__))}</p>",
        f'<div class="chips">{"".join(chips)}</div>{_toc(result)}</header>',
        _verdict_top(result, folder),
        _unused_section(result, names),
        _result_section(result),
        _checks_section(result, findings),
        _views_section(result, corners, thumbnails, findings, overlays, residual_magnification),
        _figures_section(result, corners, findings),
        _coverage_section(result),
        _streams_section(result),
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
