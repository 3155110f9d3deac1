"""The report's 3D scene: the calibrated cameras, targets and flange poses in the robot base frame, rotatable.

:func:`scene_geometry` lays the scene out from ``result.json`` alone (no solving): eye-in-hand, one camera frustum
per view (``T_base_ee_i @ T_ee_cam``) and the fixed target ``T_base_target``; eye-to-hand, the fixed camera
``T_base_cam`` and one target outline per view (``T_base_ee_i @ T_ee_target``). Every view is numbered (at its
camera, eye-in-hand, or at its target, eye-to-hand); excluded views are drawn orange and dashed. The drawing is
cropped to the working volume: the box around the used views' cameras, targets and flanges (and the excluded
views' ones that are near it), so that a far-away frame (the robot base, a view with a grossly wrong pose) does not
shrink the scene to a dot; what is left out is named and, for the base, pointed at.

:func:`scene_html` returns the ``<figure>``: a ``<canvas>`` carrying the geometry as JSON in a ``data-`` attribute
and one inline script (:data:`SCENE_SCRIPT`, the same text for every report, allowed by the page's
Content-Security-Policy through its hash :data:`SCENE_SCRIPT_CSP`) that draws it in an orthographic projection:
drag to rotate, wheel to zoom, buttons for the top (x-y), front (x-z) and side (y-z) views. Nothing is fetched.
Coordinates in the data are millimetres in the base frame. Frames and units: ``docs/conventions.md``.
"""

from __future__ import annotations

import base64
import hashlib
import html
import json
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .thumbnails import camera_from_result, target_from_result

Array = NDArray[np.float64]

__all__ = ["SCENE_SCRIPT", "SCENE_SCRIPT_CSP", "SceneGeometry", "scene_geometry", "scene_html"]

_CAMERA = "#7b3fb5"
_EXCLUDED = "#e8590c"
_TARGET = "#222222"
_AXIS_COLOURS = ("#d62728", "#2ca02c", "#1f77b4")
#: An excluded view's frame is drawn when it lies within this many working-volume sizes of the used views' box.
NEAR = 1.0


@dataclass
class SceneGeometry:
    """The scene in the base frame, millimetres.

    Attributes
    ----------
    groups : list of dict
        Line groups: ``name``, ``colour``, ``width`` (CSS px), ``alpha``, ``dash`` (list of px), ``seg`` (flat list,
        6 numbers per segment: x1, y1, z1, x2, y2, z2 in mm).
    labels : list of dict
        ``p`` (mm), ``text``, ``colour``, ``bold``: the view numbers and frame names.
    lo, hi : ndarray, shape (3,)
        The working volume's box (mm): every drawn point lies inside.
    base : dict
        ``name``, ``inside`` (the base origin is in the box), ``distance_mm`` from the box centre, ``direction``
        (unit vector from the box centre).
    left_out : list of int
        Excluded views whose frames are far from the working volume and not drawn.
    cameras, targets : ndarray, shape (n, 3)
        Camera centres and target centres of the drawn views (mm), for tests and readers.
    """

    groups: list[dict[str, Any]] = field(default_factory=list)
    labels: list[dict[str, Any]] = field(default_factory=list)
    lo: Array = field(default_factory=lambda: np.zeros(3))
    hi: Array = field(default_factory=lambda: np.zeros(3))
    base: dict[str, Any] = field(default_factory=dict)
    left_out: list[int] = field(default_factory=list)
    cameras: Array = field(default_factory=lambda: np.zeros((0, 3)))
    targets: Array = field(default_factory=lambda: np.zeros((0, 3)))

    def to_json(self) -> str:
        """The data the script draws (compact JSON, 0.01 mm resolution)."""
        doc = {
            "groups": [{**g, "seg": [round(float(x), 2) for x in g["seg"]]} for g in self.groups],
            "labels": [{**lab, "p": [round(float(x), 2) for x in lab["p"]]} for lab in self.labels],
            "lo": [round(float(x), 2) for x in self.lo],
            "hi": [round(float(x), 2) for x in self.hi],
            "base": self.base,
        }
        return json.dumps(doc, separators=(",", ":"))

    @property
    def n_segments(self) -> int:
        """Number of line segments drawn."""
        return sum(len(g["seg"]) // 6 for g in self.groups)


def _frustum(T_base_cam: Array, K: Array, size: tuple[int, int], depth: float) -> Array:
    """Camera pyramid in the base frame, (5, 3): the optical centre, then the image corners at ``depth``."""
    w, h = size
    corners_px = np.array([[-0.5, -0.5], [w - 0.5, -0.5], [w - 0.5, h - 0.5], [-0.5, h - 0.5]])
    x = (corners_px[:, 0] - K[0, 2]) / K[0, 0]
    y = (corners_px[:, 1] - K[1, 2]) / K[1, 1]
    p_cam = np.column_stack([x, y, np.ones(4)]) * depth
    p = p_cam @ T_base_cam[:3, :3].T + T_base_cam[:3, 3]
    return np.concatenate([T_base_cam[None, :3, 3], p])


def _outline(T_base_target: Array, extent: tuple[float, float, float, float]) -> Array:
    x0, y0, x1, y1 = extent
    p = np.array([[x0, y0, 0], [x1, y0, 0], [x1, y1, 0], [x0, y1, 0]], dtype=float)
    return p @ T_base_target[:3, :3].T + T_base_target[:3, 3]


def _loop(p: Array) -> Array:
    """Segments (n, 2, 3) of the closed polygon p (n, 3)."""
    return np.stack([p, np.roll(p, -1, axis=0)], axis=1)


def scene_geometry(result: Mapping[str, Any]) -> SceneGeometry | None:
    """Lay out the calibrated scene of ``result.json``, cropped to the working volume; see the module docstring.

    Parameters
    ----------
    result : mapping
        ``result.json`` content (``setup``, ``hand_eye.matrix``, ``other.matrix``, ``views[i].T_base_ee``,
        ``used``; ``intrinsics`` and ``target`` for the frusta and outlines, nominal shapes without them).

    Returns
    -------
    SceneGeometry or None
        None when the result has no views.
    """
    views = list(result.get("views", []))
    if not views:
        return None
    setup = result.get("setup")
    frames = result.get("frames") or {}
    X = np.asarray(result["hand_eye"]["matrix"], dtype=float).copy()
    Y = np.asarray(result["other"]["matrix"], dtype=float).copy()
    X[:3, 3] *= 1000.0
    Y[:3, 3] *= 1000.0
    T_base_ee = np.stack([np.asarray(v["T_base_ee"], dtype=float) for v in views])
    T_base_ee[:, :3, 3] *= 1000.0
    index = np.array([int(v["index"]) for v in views])
    used = np.array([bool(v.get("used")) for v in views])
    eye_in_hand = setup != "eye_to_hand"
    if eye_in_hand:
        T_cam = T_base_ee @ X
        T_tgt = np.broadcast_to(Y, T_cam.shape)
    else:
        T_cam = np.broadcast_to(X, T_base_ee.shape)
        T_tgt = T_base_ee @ Y
    camera, target = camera_from_result(result), target_from_result(result)
    dist = np.linalg.norm(T_cam[:, :3, 3] - T_tgt[:, :3, 3], axis=1)
    depth = 0.22 * float(np.median(dist)) if dist.size else 100.0
    if camera is not None and camera.width and camera.height:
        K, size = camera.K, (int(camera.width), int(camera.height))
    else:  # no intrinsics (target_poses run): a nominal pyramid, 60 deg x 47 deg field of view
        K, size = np.array([[866.0, 0.0, 499.5], [0.0, 866.0, 374.5], [0.0, 0.0, 1.0]]), (1000, 750)
    if target is not None:
        extent = tuple(1000.0 * float(e) for e in target.extent())
    else:
        extent = (-0.5 * depth, -0.5 * depth, 0.5 * depth, 0.5 * depth)
    centre_t = np.array([(extent[0] + extent[2]) / 2, (extent[1] + extent[3]) / 2, 0.0, 1.0])
    tgt_centres = (T_tgt @ centre_t)[:, :3]

    # the working volume: the used views' cameras, flanges and target corners; excluded views near it join it
    def view_points(k: int) -> Array:
        return np.concatenate([_frustum(T_cam[k], K, size, depth), _outline(T_tgt[k], extent),
                               T_base_ee[None, k, :3, 3]])

    core = [k for k in range(len(views)) if used[k]] or list(range(len(views)))
    pts = np.concatenate([view_points(k) for k in core])
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    reach = NEAR * float((hi - lo).max())
    drawn = list(core)
    left_out = []
    for k in range(len(views)):
        if k in core:
            continue
        p = view_points(k)
        if np.all(p >= lo - reach) and np.all(p <= hi + reach):
            drawn.append(k)
        else:
            left_out.append(int(index[k]))
    drawn.sort()
    pts = np.concatenate([view_points(k) for k in drawn])
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    span = float((hi - lo).max()) or 1.0
    lo, hi = lo - 0.06 * span, hi + 0.06 * span
    base_in = bool(np.all(lo <= 0.0) and np.all(hi >= 0.0))  # the base origin is drawn only inside the volume

    groups: dict[str, dict[str, Any]] = {}

    def add(name: str, segs: Array, colour: str, width: float, alpha: float = 1.0, dash: tuple = ()) -> None:
        g = groups.setdefault(name, {"name": name, "colour": colour, "width": width, "alpha": alpha,
                                     "dash": list(dash), "seg": []})
        g["seg"].extend(np.asarray(segs, dtype=float).reshape(-1).tolist())

    def axes_of(name: str, T: Array, length: float, width: float, alpha: float = 1.0) -> None:
        for a, colour in enumerate(_AXIS_COLOURS):
            add(f"{name}-{'xyz'[a]}", [[T[:3, 3], T[:3, 3] + length * T[:3, a]]], colour, width, alpha)

    def frustum(name: str, T: Array, colour: str, width: float, dash: tuple = ()) -> None:
        f = _frustum(T, K, size, depth)
        add(name, [[f[0], f[j]] for j in range(1, 5)], colour, width, dash=dash)
        add(name, _loop(f[1:]), colour, width, dash=dash)
        add(f"{name}-top", [[f[1], f[2]]], colour, width * 2.5)  # the image's top edge: the camera's roll

    labels: list[dict[str, Any]] = []
    base_name = str(frames.get("base", "base"))
    if base_in:
        axes_of("base", np.eye(4), 0.12 * span, 2.2)
        labels.append({"p": [0.0, 0.0, 0.0], "text": base_name, "colour": "#444444", "bold": False})
    path = T_base_ee[drawn, :3, 3]
    if len(path) > 1:
        add("flange-path", np.stack([path[:-1], path[1:]], axis=1), "#777777", 0.8, dash=(2, 3))
    for k in drawn:
        axes_of("flange-used" if used[k] else "flange-excluded", T_base_ee[k], 0.3 * depth, 1.0,
                0.85 if used[k] else 0.45)
    label_at = []
    if eye_in_hand:
        for k in drawn:
            if used[k]:
                frustum("camera-used", T_cam[k], _CAMERA, 1.0)
            else:
                frustum("camera-excluded", T_cam[k], _EXCLUDED, 1.6, dash=(5, 3))
            label_at.append((k, T_cam[k, :3, 3]))
        add("target", _loop(_outline(Y, extent)), _TARGET, 1.6)
        axes_of("target-axes", Y, 0.4 * depth, 1.4)
        labels.append({"p": tgt_centres[0].tolist(), "text": str(frames.get("target", "target")), "colour": _TARGET,
                       "bold": False})
    else:
        frustum("camera", X, _CAMERA, 1.6)
        axes_of("camera-axes", X, 0.5 * depth, 1.4)
        labels.append({"p": X[:3, 3].tolist(), "text": str(frames.get("camera", "camera")), "colour": _CAMERA,
                       "bold": False})
        for k in drawn:
            if used[k]:
                add("target-used", _loop(_outline(T_tgt[k], extent)), _TARGET, 0.9, 0.8)
            else:
                add("target-excluded", _loop(_outline(T_tgt[k], extent)), _EXCLUDED, 1.6, dash=(5, 3))
            label_at.append((k, tgt_centres[k]))
    for k, p in label_at:
        labels.append({"p": p.tolist(), "text": str(int(index[k])) + ("" if used[k] else " excluded"),
                       "colour": "#222222" if used[k] else _EXCLUDED, "bold": not used[k]})
    centre = (lo + hi) / 2
    d = -centre
    dist_base = float(np.linalg.norm(d))
    base = {"name": base_name, "inside": base_in, "distance_mm": round(dist_base, 1),
            "direction": (d / dist_base).round(4).tolist() if dist_base > 0 else [0.0, 0.0, 1.0]}
    return SceneGeometry(
        groups=list(groups.values()), labels=labels, lo=lo, hi=hi, base=base, left_out=left_out,
        cameras=T_cam[drawn, :3, 3].copy(), targets=tgt_centres[drawn].copy(),
    )


#: The script that draws every ``canvas.scene3d`` of the page (the same text in every report: its hash is in the
#: page's Content-Security-Policy). It reads the canvas's ``data-scene`` JSON and sets ``data-drawn`` to the number
#: of segments drawn.
SCENE_SCRIPT = r"""
(function () {
  "use strict";
  var VIEWS = {persp: [-0.65, 0.5], top: [0, Math.PI / 2], front: [0, 0], side: [-Math.PI / 2, 0]};
  function fmt(mm) { return Math.abs(mm) >= 1000 ? (mm / 1000).toFixed(2) + " m" : Math.round(mm) + " mm"; }
  function setup(cv) {
    var D = JSON.parse(cv.getAttribute("data-scene"));
    var fig = cv.closest("figure");
    var lo = D.lo, hi = D.hi, c = [0, 1, 2].map(function (i) { return (lo[i] + hi[i]) / 2; });
    var R = 0.5 * Math.hypot(hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2]) || 1;  // arrow length
    var az = VIEWS.persp[0], el = VIEWS.persp[1], zoom = 1, W = 0, H = 0, ctx = cv.getContext("2d");
    function proj(p, s) {
      var x = p[0] - c[0], y = p[1] - c[1], z = p[2] - c[2];
      var ca = Math.cos(az), sa = Math.sin(az), ce = Math.cos(el), se = Math.sin(el);
      var xr = ca * x - sa * y, yr = sa * x + ca * y;
      return [W / 2 + s * xr, H / 2 - s * (ce * z + se * yr)];
    }
    function line(a, b) { ctx.moveTo(a[0], a[1]); ctx.lineTo(b[0], b[1]); }
    function draw() {
      var dpr = window.devicePixelRatio || 1;
      W = cv.clientWidth; H = cv.clientHeight;
      if (cv.width !== Math.round(W * dpr)) { cv.width = Math.round(W * dpr); cv.height = Math.round(H * dpr); }
      ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
      ctx.clearRect(0, 0, W, H);
      var n = 0, i, k, g, mx = 1e-9, my = 1e-9;
      // the working volume's box, its size written on three edges; the scale fits the box seen from here
      var corner = function (m) { return [m & 1 ? hi[0] : lo[0], m & 2 ? hi[1] : lo[1], m & 4 ? hi[2] : lo[2]]; };
      for (i = 0; i < 8; i++) {
        var u = proj(corner(i), 1);
        mx = Math.max(mx, Math.abs(u[0] - W / 2)); my = Math.max(my, Math.abs(u[1] - H / 2));
      }
      var s = zoom * Math.min((W / 2 - 16) / mx, (H / 2 - 16) / my);
      ctx.strokeStyle = "#c8c8c8"; ctx.lineWidth = 0.8; ctx.setLineDash([]); ctx.globalAlpha = 1;
      ctx.beginPath();
      for (i = 0; i < 8; i++) {
        for (k = 1; k < 8; k <<= 1) if (!(i & k)) line(proj(corner(i), s), proj(corner(i | k), s));
      }
      ctx.stroke();
      ctx.fillStyle = "#8a8a8a"; ctx.font = "11px DejaVu Sans, sans-serif";
      ["x", "y", "z"].forEach(function (name, a) {
        var p = proj(corner(0).map(function (v, j) { return j === a ? c[j] : v; }), s);
        ctx.fillText(name + " " + fmt(hi[a] - lo[a]), p[0] + 3, p[1] - 3);
      });
      for (i = 0; i < D.groups.length; i++) {
        g = D.groups[i];
        ctx.strokeStyle = g.colour; ctx.lineWidth = g.width; ctx.globalAlpha = g.alpha; ctx.setLineDash(g.dash);
        ctx.beginPath();
        for (k = 0; k + 5 < g.seg.length; k += 6) {
          line(proj([g.seg[k], g.seg[k + 1], g.seg[k + 2]], s), proj([g.seg[k + 3], g.seg[k + 4], g.seg[k + 5]], s));
          n++;
        }
        ctx.stroke();
      }
      ctx.globalAlpha = 1; ctx.setLineDash([]);
      for (i = 0; i < D.labels.length; i++) {
        var L = D.labels[i], p = proj(L.p, s);
        ctx.font = (L.bold ? "bold " : "") + "12px DejaVu Sans, sans-serif";
        ctx.fillStyle = L.colour; ctx.fillText(L.text, p[0] + 4, p[1] - 4);
      }
      if (!D.base.inside) {  // an arrow from the box centre towards the far base origin
        var d = D.base.direction, a0 = proj(c, s), a1 = proj([c[0] + d[0] * R, c[1] + d[1] * R, c[2] + d[2] * R], s);
        ctx.strokeStyle = "#555555"; ctx.fillStyle = "#555555"; ctx.lineWidth = 1; ctx.setLineDash([4, 3]);
        ctx.beginPath(); line(a0, a1); ctx.stroke(); ctx.setLineDash([]);
        ctx.font = "11px DejaVu Sans, sans-serif";
        ctx.fillText("to " + D.base.name + " (" + fmt(D.base.distance_mm) + " from the centre)", a1[0] + 4, a1[1]);
      }
      // orientation triad, lower left
      var o = [34, H - 30], cols = ["#d62728", "#2ca02c", "#1f77b4"];
      for (k = 0; k < 3; k++) {
        var e = [c[0], c[1], c[2]]; e[k] += 22 / s;
        var q = proj(e, s), q0 = proj(c, s), t = [o[0] + q[0] - q0[0], o[1] + q[1] - q0[1]];
        ctx.strokeStyle = cols[k]; ctx.lineWidth = 2; ctx.beginPath(); line(o, t); ctx.stroke();
        ctx.fillStyle = cols[k]; ctx.font = "11px DejaVu Sans, sans-serif"; ctx.fillText("xyz"[k], t[0] + 2, t[1] + 4);
      }
      cv.setAttribute("data-drawn", String(n));
    }
    var drag = null;
    cv.addEventListener("pointerdown", function (ev) {
      drag = [ev.clientX, ev.clientY]; cv.setPointerCapture(ev.pointerId);
    });
    cv.addEventListener("pointermove", function (ev) {
      if (!drag) return;
      az -= (ev.clientX - drag[0]) * 0.01;
      el = Math.max(-Math.PI / 2, Math.min(Math.PI / 2, el + (ev.clientY - drag[1]) * 0.01));
      drag = [ev.clientX, ev.clientY]; draw();
    });
    cv.addEventListener("pointerup", function () { drag = null; });
    cv.addEventListener("wheel", function (ev) {
      ev.preventDefault(); zoom = Math.max(0.3, Math.min(20, zoom * Math.exp(-ev.deltaY * 0.001))); draw();
    }, {passive: false});
    if (fig) fig.querySelectorAll("button[data-view]").forEach(function (b) {
      b.addEventListener("click", function () {
        var v = VIEWS[b.getAttribute("data-view")]; az = v[0]; el = v[1]; zoom = 1; draw();
      });
    });
    window.addEventListener("resize", draw);
    draw();
  }
  document.querySelectorAll("canvas.scene3d").forEach(setup);
})();
"""

#: The CSP source expression that allows :data:`SCENE_SCRIPT` (and no other script).
SCENE_SCRIPT_CSP = "'sha256-" + base64.b64encode(hashlib.sha256(SCENE_SCRIPT.encode("utf-8")).digest()).decode() + "'"


def scene_html(result: Mapping[str, Any], fid: str = "fig-scene") -> str:
    """The rotatable 3D scene as a ``<figure>`` (canvas, view buttons, legend, caption and the drawing script).

    Parameters
    ----------
    result : mapping
        ``result.json`` content.
    fid : str
        The figure's ``id``.

    Returns
    -------
    str
        HTML; empty when the result has no views.
    """
    geo = scene_geometry(result)
    if geo is None:
        return ""
    e = html.escape
    base = geo.base
    n_excl = sum(not v.get("used") for v in result.get("views", []))
    legend = [
        f'<span style="color:{_CAMERA}">&#9632;</span> camera (image top edge thick)',
        f'<span style="color:{_TARGET}">&#9632;</span> target outline',
        '<span style="color:#777">&#8943;</span> flange path (capture order), small axes: flange poses',
        f'<span style="color:{_AXIS_COLOURS[0]}">x</span> <span style="color:{_AXIS_COLOURS[1]}">y</span> '
        f'<span style="color:{_AXIS_COLOURS[2]}">z</span> axes',
    ]
    if n_excl:
        legend.append(f'<span style="color:{_EXCLUDED}">&#9632;</span> excluded view (dashed, labelled)')
    notes = []
    if not base["inside"]:
        notes.append(f"The base frame '{e(base['name'])}' is {base['distance_mm'] / 1000:.2f} m from the centre of "
                     "the working volume and not drawn (the dashed arrow points to it).")
    if geo.left_out:
        notes.append("Excluded view" + ("s " if len(geo.left_out) > 1 else " ")
                     + ", ".join(str(i) for i in geo.left_out) + " lie far outside the working volume and are not "
                     "drawn (their poses are grossly off).")
    buttons = "".join(f'<button type="button" data-view="{k}">{e(t)}</button>'
                      for k, t in (("persp", "3D"), ("top", "top (x-y)"), ("front", "front (x-z)"),
                                   ("side", "side (y-z)")))
    caption = (f"The calibrated scene in the base frame '{e(base['name'])}' (millimetres), cropped to the working "
               "volume (grey box, its size on the edges), views numbered. Drag to rotate, wheel to zoom; the buttons "
               "give the orthogonal views. Frusta ignore lens distortion (a drawing, not a measurement).")
    return (
        f'<figure id="{e(fid)}" class="scene"><div class="scene-buttons">{buttons}</div>'
        f'<canvas class="scene3d" style="width:100%;height:min(72vw,620px);touch-action:none;'
        f'border:1px solid #e5e7eb;border-radius:6px;display:block" '
        f'data-segments="{geo.n_segments}" data-scene="{e(geo.to_json(), quote=True)}"></canvas>'
        f'<noscript><p>The 3D scene needs JavaScript (one inline script, allowed by this page\'s '
        "Content-Security-Policy).</p></noscript>"
        f'<p class="legend small">{" &nbsp; ".join(legend)}</p>'
        + "".join(f'<p class="small muted">{n}</p>' for n in notes)
        + f"<figcaption>{caption}</figcaption><script>{SCENE_SCRIPT}</script></figure>"
    )
