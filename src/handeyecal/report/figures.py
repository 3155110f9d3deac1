"""Figures of the report, drawn with matplotlib (object API, no pyplot state) and embedded as SVG.

- :func:`residuals_figure`: per-view residuals of the calibration, rotation in **degrees** and translation in
  **millimetres** (the discrepancy between the camera pose through the robot and through the target, as in
  ``result.json`` ``views[i].residual_rotation_deg`` / ``residual_translation_mm``);
- :func:`consistency_figure`: each view's fixed transform (``T_base_target`` / ``T_ee_target``) against the used
  views' mean, degrees and millimetres;
- :func:`reprojection_figure`: per-view RMS distance, in pixels, of the detected corners from those of the
  view's PnP pose and from those predicted through the robot and the calibration;
- :func:`corner_residuals_figure`: every detected corner's residual (detected minus predicted through the robot),
  pixels, as a scatter and a histogram against the refinement's pixel sigma;
- :func:`coverage_figure`: the detected corners of all views in the image, pixels (used vs. excluded views);
- :func:`rotation_axes_figure`: the axes and angles (degrees) of the robot's relative rotations between the used
  views;
- :func:`sigma_by_n_figure`: the predicted one-sigma of X (degrees, millimetres) with the first n views.

The 3D scene is not a matplotlib figure: :mod:`handeyecal.report.scene` draws it, rotatable, in the page.

Every function takes the ``result.json`` content and returns a :class:`matplotlib.figure.Figure` (or None when
there is nothing to draw); :func:`svg_data_uri` turns one into an ``<img src>`` value. Frames and units:
``docs/conventions.md``.
"""

from __future__ import annotations

import base64
import io
import math
import re
from collections.abc import Collection, Mapping
from typing import Any

import numpy as np
from matplotlib import rc_context
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch
from matplotlib.ticker import FuncFormatter, LogLocator, MaxNLocator, NullFormatter
from numpy.typing import NDArray

from ..se3 import invert, rotation_distance
from .thumbnails import ViewCorners

Array = NDArray[np.float64]

__all__ = [
    "consistency_deviations",
    "consistency_figure",
    "corner_residual_vectors",
    "corner_residuals_figure",
    "coverage_figure",
    "refinement_sigma_px",
    "relative_rotations",
    "reprojection_figure",
    "residuals_figure",
    "rotation_axes_figure",
    "sigma_by_n_figure",
    "svg_data_uri",
    "svg_text",
    "verdict_limits",
]

_BLUE = "#1f6fb4"
_RED = "#d62728"
_ORANGE = "#e8890c"
_GREY = "#9a9a9a"
_EXCLUDED = "#c4c4c4"
_GOOD = "#2ca02c"
_RC = {
    "svg.fonttype": "none",  # text stays text: small files, searchable
    "svg.hashsalt": "handeyecal",  # deterministic element ids
    "font.family": "DejaVu Sans",  # bundled with matplotlib: same metrics everywhere
    "font.size": 9,
    "axes.spines.top": False,
    "axes.spines.right": False,
    "axes.grid": True,
    "grid.alpha": 0.3,
}


def svg_text(fig: Figure) -> str:
    """The figure as an SVG document (deterministic: fixed ids, no date).

    No ``bbox_inches="tight"``: every figure is laid out to its edges (:func:`_new_figure`), and the tight box
    would cost one more draw of the figure.
    """
    buf = io.BytesIO()
    with rc_context(_RC):
        fig.savefig(buf, format="svg", metadata={"Date": None})
    return buf.getvalue().decode("utf-8")


def svg_data_uri(fig: Figure) -> str:
    """``data:image/svg+xml;base64,...`` of the figure, for an ``<img src>`` (each figure stays isolated)."""
    return "data:image/svg+xml;base64," + base64.b64encode(svg_text(fig).encode("utf-8")).decode("ascii")


def _new_figure(
    w: float,
    h: float,
    *,
    left: float = 0.75,
    right: float = 0.15,
    top: float = 0.45,
    bottom: float = 0.9,
    hspace: float = 0.0,
    wspace: float = 0.0,
    rows: int = 1,
    cols: int = 1,
) -> tuple[Figure, dict[str, float]]:
    """A figure of ``w`` x ``h`` inches and the ``gridspec_kw`` of its panels, margins and gaps in inches.

    A fixed layout, not matplotlib's constrained one: that one measures every text of the figure twice more (a
    dry draw and its solver), about 40 % of the time of writing the figure's SVG.
    """
    with rc_context(_RC):
        fig = Figure(figsize=(w, h))
    panel_h = (h - top - bottom - hspace * (rows - 1)) / rows
    panel_w = (w - left - right - wspace * (cols - 1)) / cols
    grid = {"left": left / w, "right": 1 - right / w, "top": 1 - top / h, "bottom": bottom / h,
            "hspace": hspace / panel_h, "wspace": wspace / panel_w}
    return fig, grid


def _legend(fig: Figure, **kwargs: Any) -> None:
    """The figure's legend, centred along its bottom edge."""
    fig.legend(loc="lower center", bbox_to_anchor=(0.5, 0.0), frameon=False, **kwargs)


def _suptitle(fig: Figure, text: str) -> None:
    """The figure's title, top left."""
    fig.suptitle(text, fontsize=9, x=0.01, y=1 - 0.06 / fig.get_figheight(), ha="left", va="top")


# ----------------------------------------------------------------------------------------------------------------
# residuals
# ----------------------------------------------------------------------------------------------------------------
_LIMITS_TEXT = re.compile(r"good below ([0-9.]+) mm and ([0-9.]+) deg, usable below ([0-9.]+) mm and ([0-9.]+) deg")


def verdict_limits(result: Mapping[str, Any]) -> dict[str, float]:
    """The verdict's good / usable limits, degrees and millimetres.

    Read from the result when it carries them (``verdict.details[i].limit``, the text
    :func:`handeyecal.diagnose.verdict` writes: "good below 2 mm and 0.2 deg, usable below 5 mm and 0.5 deg"), else
    the defaults of :mod:`handeyecal.diagnose.validation` (``GOOD_MM``, ``GOOD_DEG``, ``USABLE_MM``,
    ``USABLE_DEG``), which the pipeline uses.
    """
    from ..diagnose.validation import GOOD_DEG, GOOD_MM, USABLE_DEG, USABLE_MM

    out = {"good_mm": GOOD_MM, "good_deg": GOOD_DEG, "usable_mm": USABLE_MM, "usable_deg": USABLE_DEG}
    verdict = result.get("verdict")
    details = verdict.get("details") if isinstance(verdict, Mapping) else None
    for d in details if isinstance(details, list) else []:
        m = _LIMITS_TEXT.search(str(d.get("limit") or "")) if isinstance(d, Mapping) else None
        if m:
            vals = [float(x) for x in m.groups()]
            if all(math.isfinite(x) and x > 0 for x in vals):
                out = dict(zip(("good_mm", "good_deg", "usable_mm", "usable_deg"), vals, strict=True))
                break
    return out


def _view_bars(
    ax: Any, rows: list[tuple[int, float, bool]], flagged: Collection[int], top: float, name: str, bottom: float = 0.0
) -> None:
    """Bars (view, value, used) clipped at ``top``: used blue (orange when flagged), excluded grey and hatched.

    A cut bar gets its value written above the axis. Gids ``<name>-used-<i>``, ``<name>-excluded-<i>``,
    ``clipped-<i>``.
    """
    # one bar call per colour (a call per bar cost 11 s of the report at 1,000 views); the bars do not overlap, so
    # the drawing order between groups does not show
    groups: dict[tuple[str, bool], list[tuple[int, float]]] = {}
    for i, y, u in rows:
        colour = (_ORANGE if i in flagged else _BLUE) if u else _EXCLUDED
        groups.setdefault((colour, u), []).append((i, max(min(y, top) - bottom, 0.0)))  # from the axis bottom
    for (colour, u), bars_iy in groups.items():
        bars = ax.bar([i for i, _ in bars_iy], [h for _, h in bars_iy], bottom=bottom, color=colour, width=0.7,
                      zorder=2, hatch=None if u else "///", edgecolor="white" if u else "#6f6f6f", linewidth=0.5)
        for (i, _), patch in zip(bars_iy, bars.patches, strict=True):
            patch.set_gid(f"{name}-{'used' if u else 'excluded'}-{i}")
    for i, y, _ in rows:
        if y > top:
            t = ax.annotate(f"↑ {y:.3g}", (i, top), xytext=(0, 1), textcoords="offset points", ha="center",
                            va="bottom", fontsize=7, color="#444444", annotation_clip=False)
            t.set_gid(f"clipped-{i}")


def _rms_line(ax: Any, used_values: list[float], unit: str, top: float) -> None:
    """The dashed RMS line over the used views' values (gid ``rms-used``), labelled with their number."""
    if not used_values:
        return
    rms = float(np.sqrt(np.mean(np.square(used_values))))
    ax.axhline(rms, color="#333333", ls="--", lw=1, zorder=3).set_gid("rms-used")
    # the value above the panel, where no bar or marker can hide it
    ax.set_title(f"-- RMS over the {len(used_values)} used views: {rms:.3g} {unit}", loc="right", fontsize=7.5,
                 color="#333333", pad=2)


def _view_axis(ax: Any, views: list[Mapping[str, Any]]) -> None:
    idx = [int(v["index"]) for v in views]
    ax.set_xlabel("view")
    if len(idx) <= 40:
        ax.set_xticks(idx)
    ax.set_xlim(min(idx) - 0.7, max(idx) + 0.7)


def residuals_figure(
    result: Mapping[str, Any],
    flagged: Collection[int] = (),
    held_out: Mapping[int, Mapping[str, float | None]] | None = None,
) -> Figure | None:
    """Bar charts of the per-view residuals: rotation [deg] and translation [mm].

    Used views are blue (orange when a diagnostic finding names them), views the calibration excluded grey and
    hatched; the dashed line is the RMS over the used views only (computed here from ``views``, so that it never
    includes an excluded view); the dotted lines are the verdict's good and usable limits
    (:func:`verdict_limits`). The axis is clipped: it ends a little above the usable limit and the used views'
    largest value, and a bar beyond it is cut, with its value written at the top.

    Parameters
    ----------
    result : mapping
        ``result.json`` content (``views[i].residual_rotation_deg``, ``residual_translation_mm``, ``used``).
    flagged : collection of int
        View indices named by a finding of the diagnostics (drawn in orange when used).
    held_out : mapping of int to mapping, optional
        Leave-one-out prediction errors by view index (``rotation_deg``, ``center_mm``), drawn as black diamonds.

    Returns
    -------
    Figure or None
        None when no view has a residual.

    Notes
    -----
    Artists carry gids for tests and readers of the SVG: ``residual-used-<i>``, ``residual-excluded-<i>`` on the
    bars, ``rms-used`` on the RMS line, ``limit-good`` and ``limit-usable`` on the limits, ``clipped-<i>`` on the
    value labels of cut bars.
    """
    views = list(result.get("views", []))
    if not any(v.get("residual_rotation_deg") is not None for v in views):
        return None
    limits = verdict_limits(result)
    held_out = held_out or {}
    with rc_context(_RC):
        fig, grid = _new_figure(10.5, 4.8, top=0.5, bottom=0.95, hspace=0.3, rows=2)
        axes = fig.subplots(2, 1, sharex=True, gridspec_kw=grid)
        for ax, unit, quantity, key, loo_key in (
            (axes[0], "deg", "rotation", "residual_rotation_deg", "rotation_deg"),
            (axes[1], "mm", "translation", "residual_translation_mm", "center_mm"),
        ):
            good, usable = limits[f"good_{unit}"], limits[f"usable_{unit}"]
            rows = [(int(v["index"]), float(v[key]), bool(v.get("used"))) for v in views if v.get(key) is not None]
            loo = [(i, float(e[loo_key])) for i, e in sorted(held_out.items())
                   if e.get(loo_key) is not None and math.isfinite(e[loo_key])]
            used_vals = [y for _, y, u in rows if u] + [y for i, y in loo if any(r[0] == i and r[2] for r in rows)]
            top = 1.15 * max([usable, *used_vals])
            # a good result's bars are far below the limits: a log axis shows both
            positive = [y for y in used_vals if y > 0]
            log = bool(positive) and max(positive) < usable / 4
            bottom = 10.0 ** math.floor(math.log10(min([*positive, good]) / 1.5)) if log else 0.0
            if log:
                ax.set_yscale("log")
                ax.yaxis.set_major_formatter(FuncFormatter(lambda y, _: f"{y:g}"))
                ax.yaxis.set_minor_formatter(NullFormatter())
            _view_bars(ax, rows, flagged, top, "residual", bottom)
            _rms_line(ax, [y for _, y, u in rows if u], unit, top)
            ax.axhline(good, color=_GOOD, ls=":", lw=1.3, zorder=3).set_gid("limit-good")
            ax.axhline(usable, color=_RED, ls=":", lw=1.3, zorder=3).set_gid("limit-usable")
            if loo:
                ax.plot([i for i, _ in loo], [min(max(y, bottom), top) for _, y in loo], "D", color="#111111",
                        ms=4.5, zorder=4, clip_on=False)
            for v in views:
                if v.get(key) is None:  # no residual: the view has no pose (its detection failed)
                    (mark,) = ax.plot([int(v["index"])], [0.0], "x", color=_GREY, ms=7, mew=1.5, zorder=3,
                                      clip_on=False, transform=ax.get_xaxis_transform())
                    mark.set_gid(f"residual-missing-{int(v['index'])}")
            ax.set_ylabel(f"{quantity} [{unit}]" + (" (log)" if log else ""))
            ax.set_ylim(bottom if log else 0.0, top)
        idx = [int(v["index"]) for v in views]
        _view_axis(axes[1], views)
        handles = [Patch(color=_BLUE, label="used view")]
        if any(i in flagged for i in idx):
            handles.append(Patch(color=_ORANGE, label="used view named by a finding"))
        if any(not v.get("used") and v.get("residual_rotation_deg") is not None for v in views):
            handles.append(Patch(facecolor=_EXCLUDED, hatch="///", edgecolor="#6f6f6f", label="excluded view"))
        if any(v.get("residual_rotation_deg") is None for v in views):
            handles.append(Line2D([], [], color=_GREY, ls="", marker="x", mew=1.5,
                                  label="excluded view without a pose (no residual)"))
        handles.append(Line2D([], [], color="#333333", ls="--", lw=1, label="RMS over the used views only"))
        handles.append(Line2D([], [], color=_GOOD, ls=":", lw=1.3,
                              label=f"verdict's good limit ({limits['good_deg']:g} deg, {limits['good_mm']:g} mm)"))
        usable = f"{limits['usable_deg']:g} deg, {limits['usable_mm']:g} mm"
        handles.append(Line2D([], [], color=_RED, ls=":", lw=1.3, label=f"verdict's usable limit ({usable})"))
        if held_out:
            handles.append(Line2D([], [], color="#111111", ls="", marker="D", ms=4.5,
                                  label="held-out error (leave-one-out; translation at the target centre)"))
        _legend(fig, handles=handles, fontsize=7.5, ncols=4)
        _suptitle(fig, "Per-view residuals, camera pose through the robot vs. through the target (axis clipped: ↑ "
                  "gives the value of a cut bar)")
    return fig


def consistency_deviations(result: Mapping[str, Any]) -> tuple[str, list[tuple[int, float, float, bool]]] | None:
    """Deviation of every view's fixed transform Y_i from the used views' mean, rotation [deg] and translation [mm].

    ``Y_i = A_i @ X @ inv(B_i)`` (``T_base_target`` eye-in-hand, ``T_ee_target`` eye-to-hand; the evaluation of
    :func:`handeyecal.diagnose.transform_consistency`), with the mean taken over the used views only, so that an
    excluded view neither moves the mean nor enters the spread.

    Returns
    -------
    tuple or None
        ``(name of Y, [(view, rotation_deg, translation_mm, used), ...])`` for the views with a target pose; None
        with fewer than two used views that have one.
    """
    from ..diagnose.validation import transform_consistency
    from ..problem import absolute_form

    views = [v for v in result.get("views", []) if v.get("T_cam_target") is not None]
    used = [v for v in views if v.get("used")]
    if len(used) < 2:
        return None
    setup = str(result.get("setup"))
    X = np.asarray(result["hand_eye"]["matrix"], dtype=float)

    def stack(vs: list[Mapping[str, Any]], key: str) -> Array:
        return np.stack([np.asarray(v[key], dtype=float) for v in vs])

    cons = transform_consistency(stack(used, "T_base_ee"), stack(used, "T_cam_target"), setup, X)
    A, B = absolute_form(setup, stack(views, "T_base_ee"), stack(views, "T_cam_target"))
    Yi = A @ X @ invert(B)
    rot = np.degrees(rotation_distance(cons.Y_mean, Yi))
    tra = 1e3 * np.linalg.norm(Yi[:, :3, 3] - cons.Y_mean[:3, 3], axis=1)
    rows = [(int(v["index"]), float(r), float(t), bool(v.get("used")))
            for v, r, t in zip(views, rot, tra, strict=True)]
    return cons.name, rows


def consistency_figure(result: Mapping[str, Any]) -> Figure | None:
    """Consistency of the fixed transform over the views: each view's deviation from the used views' mean.

    Bars as in :func:`residuals_figure` (excluded views grey and hatched, the axis clipped above the used views'
    largest value), rotation [deg] and translation [mm], with the RMS over the used views (the spread of Y the
    verdict reports, over the used views only). See :func:`consistency_deviations`.

    Returns
    -------
    Figure or None
        None with fewer than two used views that have a target pose.

    Notes
    -----
    Gids: ``consistency-used-<i>``, ``consistency-excluded-<i>``, ``rms-used``, ``clipped-<i>``.
    """
    dev = consistency_deviations(result)
    if dev is None:
        return None
    name, rows = dev
    views = list(result.get("views", []))
    with rc_context(_RC):
        fig, grid = _new_figure(10.5, 3.9, top=0.5, bottom=0.8, hspace=0.3, rows=2)
        axes = fig.subplots(2, 1, sharex=True, gridspec_kw=grid)
        for ax, k, unit, quantity in ((axes[0], 1, "deg", "rotation"), (axes[1], 2, "mm", "translation")):
            vals = [(r[0], r[k], r[3]) for r in rows]
            used_vals = [y for _, y, u in vals if u]
            top = 1.15 * max(used_vals) or 1.0
            _view_bars(ax, vals, (), top, "consistency")
            _rms_line(ax, used_vals, unit, top)
            ax.set_ylabel(f"{quantity} [{unit}]")
            ax.set_ylim(0, top)
        _view_axis(axes[1], views)
        handles = [Patch(color=_BLUE, label="used view")]
        if not all(r[3] for r in rows):
            handles.append(Patch(facecolor=_EXCLUDED, hatch="///", edgecolor="#6f6f6f",
                                 label="excluded view (not in the mean or the RMS)"))
        handles.append(Line2D([], [], color="#333333", ls="--", lw=1, label="RMS over the used views only"))
        _legend(fig, handles=handles, fontsize=7.5, ncols=3)
        _suptitle(fig, f"Consistency of {name}: each view's {name} vs. the used views' mean (↑: value of a cut bar)")
    return fig


def reprojection_figure(
    result: Mapping[str, Any],
    corners: Mapping[int, ViewCorners],
    held_out: Mapping[int, Mapping[str, float | None]] | None = None,
) -> Figure | None:
    """Per-view RMS pixel distance of the detected corners from those of the PnP pose and from the prediction.

    Parameters
    ----------
    result : mapping
        ``result.json`` content.
    corners : mapping of int to ViewCorners
        From :func:`handeyecal.report.thumbnails.view_corners`.
    held_out : mapping of int to mapping, optional
        Leave-one-out figures by view index; ``reprojection_rms_px`` is drawn as black diamonds.

    Returns
    -------
    Figure or None
        None when no view has detected corners.
    """
    rows = [(i, c.rms_pnp_px, c.rms_pred_px) for i, c in sorted(corners.items()) if c.n_points]
    if not rows:
        return None
    with rc_context(_RC):
        fig, grid = _new_figure(10.5, 2.8, top=0.35, bottom=0.8)
        ax = fig.subplots(gridspec_kw=grid)
        x = np.array([r[0] for r in rows], dtype=float)
        pnp = np.array([np.nan if r[1] is None else r[1] for r in rows], dtype=float)
        pred = np.array([np.nan if r[2] is None else r[2] for r in rows], dtype=float)
        loo = [(i, float(e["reprojection_rms_px"])) for i, e in sorted((held_out or {}).items())
               if e.get("reprojection_rms_px") is not None and np.isfinite(e["reprojection_rms_px"])]
        loo_y = np.array([y for _, y in loo], dtype=float)
        finite = np.concatenate([pnp[np.isfinite(pnp)], pred[np.isfinite(pred)], loo_y])
        top = float(finite.max()) if finite.size else 1.0
        pred_plot = np.where(np.isinf(pred), top * 1.5, pred)
        ax.vlines(x, np.minimum(pnp, pred_plot), np.maximum(pnp, pred_plot), color="#cccccc", lw=1, zorder=1)
        ax.plot(x, pnp, "o", color=_BLUE, ms=5, label="view's own PnP pose", zorder=3)
        ax.plot(x, pred_plot, "x", color=_RED, ms=7, mew=1.8, label="predicted through robot + calibration",
                zorder=3)
        if loo:
            ax.plot([i for i, _ in loo], loo_y, "D", color="#111111", ms=4.5, zorder=4,
                    label="held-out prediction (leave-one-out)")
        positive = finite[finite > 0]
        if positive.size and positive.max() / max(positive.min(), 1e-12) > 20:
            ax.set_yscale("log")
            ax.yaxis.set_major_locator(LogLocator(subs=(1.0, 2.0, 5.0)))
            ax.yaxis.set_major_formatter(FuncFormatter(lambda y, _: f"{y:g}"))
            ax.yaxis.set_minor_formatter(NullFormatter())
            ax.set_ylabel("RMS [px] (log scale)")
        else:
            ax.set_ylim(bottom=0)
            ax.set_ylabel("RMS [px]")
        all_views = list(result.get("views", []))
        excluded = [int(v["index"]) for v in all_views if not v.get("used")]
        for k, i in enumerate(excluded):  # a grey band behind each excluded view
            ax.axvspan(i - 0.45, i + 0.45, color=_EXCLUDED, alpha=0.35, lw=0, zorder=0,
                       label="excluded view" if k == 0 else None).set_gid(f"band-excluded-{i}")
        _view_axis(ax, all_views)
        _legend(fig, fontsize=8, ncols=4)
        _suptitle(fig, f"Corner reprojection over all {len(all_views)} views: detected corners vs. projected target "
                  "points")
    return fig


# ----------------------------------------------------------------------------------------------------------------
# per-corner residuals and image coverage
# ----------------------------------------------------------------------------------------------------------------
def refinement_sigma_px(result: Mapping[str, Any]) -> float | None:
    """The pixel noise sigma the refinement fitted (``refinement.noise.sigma_px``), or None."""
    sigma = ((result.get("refinement") or {}).get("noise") or {}).get("sigma_px")
    return float(sigma) if isinstance(sigma, int | float) and math.isfinite(sigma) and sigma > 0 else None


def _used_set(result: Mapping[str, Any]) -> set[int]:
    return {int(v["index"]) for v in result.get("views", []) if v.get("used")}


def corner_residual_vectors(
    result: Mapping[str, Any], corners: Mapping[int, ViewCorners], *, used: bool
) -> tuple[Array, Array]:
    """Per-corner residuals ``detected - predicted`` in pixels, shape (n, 2), of the used (or the other) views.

    Returns the residuals of the prediction through the robot and the calibration, and those of each view's own
    PnP pose (views without one contribute nothing to the latter); corners predicted behind the camera are left
    out.
    """
    keep = _used_set(result)
    pred, pnp = [], []
    for i, c in sorted(corners.items()):
        if (i in keep) != used or not c.n_points:
            continue
        d = c.uv_detected - c.uv_pred[c.point_ids]
        pred.append(d[np.isfinite(d).all(axis=1)])
        if c.uv_pnp is not None:
            pnp.append(c.uv_detected - c.uv_pnp)
    empty = np.zeros((0, 2))
    return (np.concatenate(pred) if pred else empty), (np.concatenate(pnp) if pnp else empty)


def corner_residuals_figure(result: Mapping[str, Any], corners: Mapping[int, ViewCorners]) -> Figure | None:
    """Per-corner reprojection residuals [px]: a scatter of (du, dv) and a histogram against the fitted sigma.

    The residual is detected minus predicted through the robot and the calibration, for every detected corner.
    Left: the used views' residuals (blue) and the excluded views' (grey, said so), with the circles at 1 and 3
    times the refinement's pixel sigma (:func:`refinement_sigma_px`); the axis is clipped at the larger of
    4 sigma and the used residuals' 99.5 % quantile, and the number of points beyond it is written. Right: the
    histogram of the residual components (du and dv pooled) of the used views' own PnP poses, the residuals the
    pixel sigma describes (the robot's error is not in them; through the robot when the views have no PnP pose),
    against the normal density with the fitted sigma.

    Parameters
    ----------
    result : mapping
        ``result.json`` content.
    corners : mapping of int to ViewCorners
        From :func:`handeyecal.report.thumbnails.view_corners`.

    Returns
    -------
    Figure or None
        None when no used view has detected corners.

    Notes
    -----
    Gids: ``corners-used`` and ``corners-excluded`` on the scatters, ``hist-used`` on the histogram bars,
    ``sigma-density`` on the normal curve.
    """
    d_used, d_pnp = corner_residual_vectors(result, corners, used=True)
    if not d_used.size:
        return None
    d_excl, _ = corner_residual_vectors(result, corners, used=False)
    sigma = refinement_sigma_px(result)
    lim = max(4.0 * (sigma or 0.0), float(np.quantile(np.abs(d_used), 0.995))) * 1.1 or 1.0
    with rc_context(_RC):
        fig, grid = _new_figure(10.5, 3.9, top=0.7, bottom=0.5, wspace=0.9, cols=2)
        ax, axh = fig.subplots(1, 2, width_ratios=(1.0, 1.6), gridspec_kw=grid)
        if d_excl.size:
            sc = ax.scatter(d_excl[:, 0], d_excl[:, 1], s=5, color=_GREY, alpha=0.6, lw=0, rasterized=True,
                            label=f"excluded views ({len(d_excl)} corners)")
            sc.set_gid("corners-excluded")
        sc = ax.scatter(d_used[:, 0], d_used[:, 1], s=5, color=_BLUE, alpha=0.6, lw=0, rasterized=True,
                        label=f"used views ({len(d_used)} corners)")
        sc.set_gid("corners-used")
        if sigma is not None:
            t = np.linspace(0, 2 * np.pi, 97)
            for k in (1, 3):
                ax.plot(k * sigma * np.cos(t), k * sigma * np.sin(t), color=_RED, lw=0.9, ls="-" if k == 1 else "--")
        both = np.concatenate([d_used, d_excl])
        outside = int(np.sum(np.abs(both).max(axis=1) > lim))
        ax.set_xlim(-lim, lim)
        ax.set_ylim(lim, -lim)  # image convention: v grows downwards
        ax.set_aspect("equal")
        ax.xaxis.set_major_locator(MaxNLocator(5, symmetric=True))
        ax.yaxis.set_major_locator(MaxNLocator(5, symmetric=True))
        ax.set_xlabel("du [px]")
        ax.set_ylabel("dv [px]")
        title = "detected − predicted"
        if sigma is not None:
            title += f"; circles 1σ, 3σ (σ = {sigma:.3g} px)"
        if outside:
            title += f"\n{outside} corner{'s' if outside != 1 else ''} beyond the axis"
        ax.set_title(title, fontsize=8)
        ax.legend(fontsize=7, loc="upper right", markerscale=2.5, frameon=False)

        # the histogram: the residuals the pixel sigma describes, those of each view's own pose (the robot's error
        # is not in them); without PnP poses, those through the robot
        own = d_pnp.size > 0
        comp = (d_pnp if own else d_used).ravel()
        hist_lim = max(4.5 * (sigma or 0.0), float(np.quantile(np.abs(comp), 0.995))) * 1.1 or 1.0
        bins = np.linspace(-hist_lim, hist_lim, 41)
        what = "each used view's own PnP pose" if own else "used views, through robot + calibration"
        _, _, patches = axh.hist(np.clip(comp, -hist_lim, hist_lim), bins=bins, density=True, color=_BLUE,
                                 alpha=0.75, label=f"residual components du, dv: {what}")
        for p in patches:
            p.set_gid("hist-used")
        if sigma is not None:
            x = np.linspace(-hist_lim, hist_lim, 201)
            (curve,) = axh.plot(x, np.exp(-0.5 * (x / sigma) ** 2) / (sigma * math.sqrt(2 * math.pi)), color=_RED,
                                lw=1.4, label=f"normal, fitted σ = {sigma:.3g} px (refinement)")
            curve.set_gid("sigma-density")
        rms = float(np.sqrt(np.mean(comp**2)))
        rms_pred = float(np.sqrt(np.mean(d_used**2)))
        axh.set_title(f"RMS per component {rms:.3g} px (through the robot: {rms_pred:.3g} px); outer bins hold the "
                      "clipped tails", fontsize=8)
        axh.set_xlabel("residual component [px]")
        axh.set_ylabel("density [1/px]")
        axh.set_xlim(-hist_lim, hist_lim)
        axh.legend(fontsize=7, frameon=False, loc="upper right")
        _suptitle(fig, "Per-corner reprojection residuals (pixels): detected corners vs. those predicted through the "
                  "robot and the calibration")
    return fig


def coverage_figure(result: Mapping[str, Any], corners: Mapping[int, ViewCorners]) -> Figure | None:
    """Image coverage [px]: every detected corner of every view (used and excluded), in the image frame.

    Used views' corners are blue dots, the excluded views' orange crosses; the background counts the used views'
    corners in cells of about 1/12 of the image width (darker: more corners), so that empty regions of the image
    (where the lens model is not constrained) stand out.

    Parameters
    ----------
    result : mapping
        ``result.json`` content.
    corners : mapping of int to ViewCorners
        From :func:`handeyecal.report.thumbnails.view_corners`.

    Returns
    -------
    Figure or None
        None when no view has detected corners.

    Notes
    -----
    Gids: ``coverage-used`` and ``coverage-excluded`` on the scatters, ``coverage-cells`` on the background.
    """
    keep = _used_set(result)
    with_points = [c for c in corners.values() if c.n_points]
    if not with_points:
        return None
    w, h = with_points[0].image_size
    uv_used = [c.uv_detected for c in with_points if c.index in keep]
    uv_excl = [c.uv_detected for c in with_points if c.index not in keep]
    pts_used = np.concatenate(uv_used) if uv_used else np.zeros((0, 2))
    pts_excl = np.concatenate(uv_excl) if uv_excl else np.zeros((0, 2))
    n_views = len(result.get("views", []))
    with rc_context(_RC):
        fig, grid = _new_figure(6.4, 5.5 * h / w + 1.4, left=0.65, top=0.55, bottom=0.85)
        ax = fig.subplots(gridspec_kw=grid)
        nx = 12
        ny = max(1, round(nx * h / w))
        counts, _, _ = np.histogram2d(pts_used[:, 0], pts_used[:, 1], bins=(nx, ny), range=((-0.5, w - 0.5),
                                                                                                (-0.5, h - 0.5)))
        im = ax.imshow(counts.T, extent=(-0.5, w - 0.5, h - 0.5, -0.5), cmap="Greys", alpha=0.35,
                       interpolation="nearest", vmin=0, vmax=max(1.0, float(counts.max()) * 1.6))
        im.set_gid("coverage-cells")
        if len(pts_excl):
            sc = ax.scatter(pts_excl[:, 0], pts_excl[:, 1], s=9, marker="x", color=_ORANGE, lw=0.7,
                            rasterized=True, label=f"excluded views ({len(uv_excl)} views, {len(pts_excl)} corners)")
            sc.set_gid("coverage-excluded")
        sc = ax.scatter(pts_used[:, 0], pts_used[:, 1], s=3, color=_BLUE, lw=0, rasterized=True,
                        label=f"used views ({len(uv_used)} views, {len(pts_used)} corners)")
        sc.set_gid("coverage-used")
        empty = int(np.sum(counts == 0))
        ax.set_xlim(-0.5, w - 0.5)
        ax.set_ylim(h - 0.5, -0.5)
        ax.set_aspect("equal")
        ax.grid(False)
        ax.spines[:].set_visible(True)  # the image's border
        ax.set_xlabel("u [px]")
        ax.set_ylabel("v [px]")
        bare = sum(1 for v in result.get("views", []) if not v.get("used") and not getattr(
            corners.get(int(v["index"])), "n_points", 0))
        note = f"; {bare} excluded view{'s' if bare != 1 else ''} without detected corners" if bare else ""
        ax.set_title(f"{empty} of {nx * ny} cells without a used view's corner{note}", fontsize=8)
        _legend(fig, fontsize=7.5, ncols=2, markerscale=2)
        _suptitle(fig, f"Image coverage of the detected corners over all {n_views} views ({w} × {h} px)")
    return fig


# ----------------------------------------------------------------------------------------------------------------
# rotation-axis diversity
# ----------------------------------------------------------------------------------------------------------------
def relative_rotations(result: Mapping[str, Any]) -> tuple[Array, Array, list[tuple[int, int]], str]:
    """Axes and angles of the robot's relative rotations between every pair of used views.

    Eye-in-hand: ``inv(T_base_ee_i) @ T_base_ee_j``, axes in the flange frame; eye-to-hand:
    ``T_base_ee_i @ inv(T_base_ee_j)``, axes in the base frame (the motions the hand-eye equations see). An axis
    and its opposite are one line: axes are returned with z >= 0.

    Returns
    -------
    axes : ndarray, shape (n, 3)
        Unit rotation axes.
    angles : ndarray, shape (n,)
        Rotation angles, degrees, in [0, 180].
    pairs : list of (int, int)
        The view indices (i, j) of each motion, i < j.
    frame : str
        The frame the axes are expressed in.
    """
    from scipy.spatial.transform import Rotation

    views = [v for v in result.get("views", []) if v.get("used")]
    frames = result.get("frames") or {}
    setup = result.get("setup")
    if setup == "eye_to_hand":
        frame = str(frames.get("base", "base"))
    else:
        frame = str(frames.get("ee", frames.get("flange", "flange")))
    if len(views) < 2:
        return np.zeros((0, 3)), np.zeros(0), [], frame
    R = np.stack([np.asarray(v["T_base_ee"], dtype=float)[:3, :3] for v in views])
    # every pair (a, b), a < b, in row order, at once (N(N-1)/2 of them: 499,500 at 1,000 views)
    ia, ib = np.triu_indices(len(views), k=1)
    index = np.array([int(v["index"]) for v in views])
    pairs = list(zip(index[ia].tolist(), index[ib].tolist(), strict=True))
    if setup != "eye_to_hand":
        rel = np.matmul(np.swapaxes(R[ia], 1, 2), R[ib])  # R_a^T R_b
    else:
        rel = np.matmul(R[ia], np.swapaxes(R[ib], 1, 2))  # R_a R_b^T
    rv = Rotation.from_matrix(rel).as_rotvec()
    angles = np.linalg.norm(rv, axis=1)
    axes = rv / np.maximum(angles, 1e-300)[:, None]
    axes[angles < 1e-12] = (0.0, 0.0, 1.0)
    axes[axes[:, 2] < 0] *= -1
    return axes, np.degrees(angles), pairs, frame


def rotation_axes_figure(result: Mapping[str, Any]) -> Figure | None:
    """Rotation-axis diversity of the robot's motions between the used views.

    Left: the rotation axis of every pair's relative rotation (:func:`relative_rotations`) on the upper
    hemisphere, in a Lambert equal-area projection seen from +z (centre: the z axis; circle: the x-y plane),
    coloured by the rotation angle in degrees. Hand-eye calibration needs rotations about at least two clearly
    different axes: points in one spot (or on one line through the centre, for axes in one plane) mean the
    translation along that axis is poorly determined. Right: the histogram of the angles [deg].

    Parameters
    ----------
    result : mapping
        ``result.json`` content (``views[i].T_base_ee``, ``used``, ``setup``).

    Returns
    -------
    Figure or None
        None with fewer than two used views.

    Notes
    -----
    Gid ``rotation-axes`` on the scatter (its offsets are the projected axes, its array the angles in degrees).
    """
    from matplotlib import colormaps

    axes, angles, pairs, frame = relative_rotations(result)
    if not len(pairs):
        return None
    n_used = len(_used_set(result))
    xy = axes[:, :2] / np.sqrt(1.0 + axes[:, 2:3])  # Lambert azimuthal equal-area, hemisphere -> unit disc
    with rc_context(_RC):
        fig, grid = _new_figure(10.5, 4.1, left=0.2, top=0.6, bottom=0.55, wspace=1.3, cols=2)
        ax, axh = fig.subplots(1, 2, width_ratios=(1.0, 1.3), gridspec_kw=grid)
        t = np.linspace(0, 2 * np.pi, 181)
        for r_deg in (30, 60, 90):  # circles of constant tilt from z
            r = math.sqrt(1.0 - math.cos(math.radians(r_deg)))  # |xy| of a unit vector tilted r_deg from z
            ax.plot(r * np.cos(t), r * np.sin(t), color="#bbbbbb", lw=0.8 if r_deg == 90 else 0.5, zorder=1)
            if r_deg < 90:
                ax.annotate(f"{r_deg}°", (r * math.cos(0.8), r * math.sin(0.8)), fontsize=6.5, color="#888888")
        ax.plot([-1, 1], [0, 0], color="#dddddd", lw=0.5, zorder=1)
        ax.plot([0, 0], [-1, 1], color="#dddddd", lw=0.5, zorder=1)
        ax.annotate("+x", (1.02, 0), fontsize=7.5, va="center")
        ax.annotate("+y", (0, 1.03), fontsize=7.5, ha="center")
        ax.annotate("z", (0.02, 0.02), fontsize=7.5)
        cmap = colormaps["viridis"]
        sc = ax.scatter(xy[:, 0], xy[:, 1], c=angles, cmap=cmap, vmin=0, vmax=max(1.0, float(angles.max())), s=14,
                        edgecolors="none", zorder=3, rasterized=len(pairs) > 400)
        sc.set_gid("rotation-axes")
        fig.colorbar(sc, ax=ax, label="rotation angle [deg]", shrink=0.85)
        ax.set_xlim(-1.12, 1.12)
        ax.set_ylim(-1.12, 1.12)
        ax.set_aspect("equal")
        ax.axis("off")
        ax.set_title(f"rotation axes in '{frame}'\n(upper hemisphere, equal-area; rings: tilt from z)", fontsize=8)
        axh.hist(angles, bins=min(30, max(8, len(pairs) // 3)), color=_BLUE, alpha=0.8)
        axh.set_xlabel("rotation angle between the two views [deg]")
        axh.set_ylabel("pairs of used views")
        axh.set_title(f"median {float(np.median(angles)):.3g} deg, max {float(angles.max()):.3g} deg", fontsize=8)
        _suptitle(fig, f"Rotation-axis diversity of the robot's motions: all {len(pairs)} pairs of the {n_used} "
                  "used views")
    return fig


# ----------------------------------------------------------------------------------------------------------------
# predicted error against the number of views
# ----------------------------------------------------------------------------------------------------------------
def sigma_by_n_figure(result: Mapping[str, Any]) -> Figure | None:
    """Predicted one-sigma of X (rotation deg, translation mm; root-sum-square over the axes) with the first n
    used views, from ``result.json`` ``refinement.predicted_sigma_by_n``.

    A dashed line continues the last value as ``sigma_N sqrt(N / n)`` up to 2N: what further views as informative
    as the average one would give. Gids: ``sigma-n-rotation``, ``sigma-n-translation``.

    Returns
    -------
    Figure or None
        None when the result has no such curve (closed-form or pose-level results).
    """
    curve = [c for c in ((result.get("refinement") or {}).get("predicted_sigma_by_n") or [])
             if c.get("rotation_deg") is not None and c.get("translation_mm") is not None]
    if len(curve) < 2:
        return None
    n = np.array([c["n"] for c in curve], dtype=float)
    x_name = (result.get("hand_eye") or {}).get("name", "X")
    with rc_context(_RC):
        fig, grid = _new_figure(7.2, 3.0, left=0.75, wspace=0.85, cols=2, bottom=0.95, top=0.55)
        axes = fig.subplots(1, 2, gridspec_kw=grid)
        for ax, key, unit, gid in ((axes[0], "rotation_deg", "deg", "sigma-n-rotation"),
                                   (axes[1], "translation_mm", "mm", "sigma-n-translation")):
            s = np.array([c[key] for c in curve], dtype=float)
            first = ax is axes[0]
            (line,) = ax.plot(n, s, "o-", color=_BLUE, ms=3, lw=1.2,
                              label="with the first n views taken" if first else None)
            line.set_gid(gid)
            n_more = np.arange(n[-1], 2 * n[-1] + 1)
            ax.plot(n_more, s[-1] * np.sqrt(n[-1] / n_more), "--", color=_GREY, lw=1.0,
                    label="more views like the average one" if first else None)
            ax.set_xlabel("number of views n")
            ax.set_ylabel(f"one-sigma [{unit}]")
            ax.set_ylim(bottom=0)
            ax.xaxis.set_major_locator(MaxNLocator(integer=True))
        _legend(fig, fontsize=7.5, ncols=2)
        _suptitle(fig, f"Predicted one-sigma of {x_name} against the number of views (noise only)")
    return fig


def clock_offset_figure(result: Mapping[str, Any]) -> Figure | None:
    """The clock offset of a ``streams:`` run: the cross-correlation of the angular speeds against the lag, with
    the coarse peak, the runner-up peak and the refined (maximum-likelihood) value with its two-sigma band.

    Returns
    -------
    Figure or None
        None without ``result["streams"]["offset"]["coarse"]`` (a given offset, or not a streams run).

    Notes
    -----
    Gids: ``offset-curve``, ``offset-coarse``, ``offset-refined``.
    """
    st = result.get("streams") or {}
    off = st.get("offset") or {}
    coarse = off.get("coarse")
    if not coarse or not coarse.get("curve_lags_ms"):
        return None
    lags = np.asarray(coarse["curve_lags_ms"], dtype=float)
    corr = np.asarray([np.nan if c is None else c for c in coarse["curve_correlation"]], dtype=float)
    with rc_context(_RC):
        fig, grid = _new_figure(10.5, 3.0, top=0.5, bottom=0.7)
        ax = fig.subplots(1, 1, gridspec_kw=grid)
        ax.plot(lags, corr, color=_BLUE, lw=1.2, gid="offset-curve", label="correlation of the angular speeds")
        ax.axvline(coarse["offset_ms"], color="#888888", ls="--", lw=1, gid="offset-coarse",
                   label=f"coarse peak {coarse['offset_ms']:.1f} ms (r = {coarse['peak_correlation']:.3f})")
        if coarse.get("runner_up_ms") is not None:
            ax.axvline(coarse["runner_up_ms"], color="#c0c0c0", ls=":", lw=1,
                       label=f"runner-up {coarse['runner_up_ms']:.0f} ms (r = {coarse['runner_up_correlation']:.3f})")
        v, s = off.get("value_ms"), off.get("sigma_ms") or 0.0
        if v is not None:
            ax.axvspan(v - 2 * s, v + 2 * s, color="#d62728", alpha=0.25)
            ax.axvline(v, color="#d62728", lw=1.2, gid="offset-refined",
                       label=f"refined {v:.2f} ± {s:.2f} ms (1 sigma)")
        ax.set_xlabel("offset: robot clock minus camera clock [ms]")
        ax.set_ylabel("correlation")
        _legend(fig, fontsize=7.5, ncols=4)
        _suptitle(fig, "Clock offset: cross-correlation of the flange's and the camera's angular speed")
    return fig
