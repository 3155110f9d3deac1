"""Checks of hand-eye data before solving: can these poses give a trustworthy calibration, and if not, why not?

Every check is a pure function of the measured poses (``T_base_ee`` (N, 4, 4) flange poses in the robot base,
``T_cam_target`` (N, 4, 4) target poses in the camera frame, metres; ``docs/conventions.md``) and returns a
:class:`CheckReport`: a tuple of :class:`Finding` (empty on good data: a check that has nothing to say says
nothing) and a dictionary of the measured figures (JSON-ready). :func:`run_checks` runs them all.

The checks and what they measure:

:func:`check_pairs`
    Two invariants of a pair of views (i, j) that hold whatever the unknowns are. ``A_ij X = X B_ij`` makes the
    robot motion ``A_ij`` and the camera motion ``B_ij`` conjugate, so they rotate by the same angle and translate
    by the same distance along their screw axis (the pitch ``d = t . k``, ``k`` the unit rotation axis). A pair
    whose angles or pitches differ by more than the noise explains is inconsistent; a view most of whose pairs are
    inconsistent has a wrong robot pose or a wrong target pose.
:func:`check_inversion`
    The invariants cannot see an inverted pose (the angle and pitch of ``inv(A_i) A_j`` and of ``A_i inv(A_j)``
    are equal), so the poses are solved as given and with the robot poses inverted, and the rotation residuals
    compared. Algebra limits what can be told apart: ``A X = Y B`` holds exactly when ``inv(A) Y = X inv(B)``
    does, so inverting both pose sets fits exactly as well as the data given (X and Y trade places), and inverting
    the robot poses fits exactly as well as inverting the target poses, or as the other setup. Which of these it is
    is decided by two physical facts: a visible target is in front of the camera (the target origin's depth, the z
    of ``t_cam_target``, is positive) and the flange-side transform (``T_ee_cam`` or ``T_ee_target``) is shorter
    than the base-side one (``T_base_target`` or ``T_base_cam``).
:func:`check_scale`
    The ratio of camera-measured to robot-measured motion length: a robust regression of the camera motions'
    screw pitches on the robot motions' (the pitch is a length the unknown rotation cannot change), and Andreff's
    AX=XB with an unknown translation scale (:func:`handeyecal.solvers.solve_axxb_andreff_scale`). A ratio far
    from 1 is a wrong square size or a unit mix-up; the factor that fits is named.
:func:`check_degeneracy`
    Axis spread, rotation sizes and the condition number of the rotation system
    (:func:`handeyecal.solvers.degeneracy.check_motions`); names what the data cannot determine.
:func:`check_time_skew`
    Robot and camera timestamps of every view: a constant clock offset, and the views whose offset differs.

This module is part of the math core and never imports OpenCV.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..errors import DegenerateDataError, InvalidInputError
from ..problem import SETUPS, absolute_form, calibrate_poses, frame_names, motion_form
from ..se3 import as_transforms, invert, so3_log

Array = NDArray[np.float64]

__all__ = [
    "SEVERITIES",
    "CheckReport",
    "Finding",
    "PairInvariants",
    "check_degeneracy",
    "check_inversion",
    "check_pairs",
    "check_scale",
    "check_time_skew",
    "pair_invariants",
    "run_checks",
    "worst_severity",
]

#: Severities of a finding, in increasing order.
SEVERITIES = ("info", "warning", "error")

#: A pair is inconsistent when an invariant differs by more than this many robust standard deviations.
K_SIGMA = 5.0
#: Thresholds of the pair check never go below these (so that exact data do not flag round-off).
FLOOR_ANGLE_DEG = 0.05
FLOOR_PITCH_MM = 0.5
#: The screw axis, hence the pitch, is used only for motions rotating by at least this much (degrees).
MIN_PITCH_ANGLE_DEG = 5.0
#: Above this angle (degrees) the sign of a rotation axis is ambiguous, so pitches are compared in magnitude.
_AMBIGUOUS_AXIS_DEG = 170.0
#: All pairs up to this many views; beyond, ``make_pairs("informative")`` with many partners per view.
_MAX_VIEWS_ALL_PAIRS = 90

#: The inversion check names an alternative when its rotation RMS is at least this many times lower ...
INVERSION_RATIO = 5.0
#: ... and at most this (degrees): a fit that is better but still bad is no explanation.
INVERSION_PLAUSIBLE_DEG = 2.0

#: Scale ratios within this relative distance of 1 are never reported (printing and PnP easily differ by 0.5 %).
SCALE_TOLERANCE = 0.01
#: Above this relative error the scale finding is an error rather than a warning.
SCALE_ERROR = 0.03
#: Unit factors recognised in a scale ratio (camera / robot), within 2 %.
_UNIT_FACTORS: tuple[tuple[float, str], ...] = (
    (1000.0, "the camera-side lengths are in millimetres and the robot poses in metres"),
    (1e-3, "the robot poses are in millimetres and the camera-side lengths in metres"),
    (100.0, "the camera-side lengths are in centimetres and the robot poses in metres"),
    (1e-2, "the robot poses are in centimetres and the camera-side lengths in metres"),
    (10.0, "the camera-side lengths are in millimetres and the robot poses in centimetres"),
    (0.1, "the robot poses are in millimetres and the camera-side lengths in centimetres"),
    (25.4, "the camera-side lengths are in millimetres and the robot poses in inches"),
    (1.0 / 25.4, "the robot poses are in millimetres and the camera-side lengths in inches"),
    (39.37007874015748, "the camera-side lengths are in inches and the robot poses in metres"),
    (0.0254, "the robot poses are in inches and the camera-side lengths in metres"),
)

#: Degeneracy warnings (the data determine X, but poorly): axis spread and median rotation below these (degrees).
WEAK_AXIS_SPREAD_DEG = 10.0
WEAK_ROTATION_DEG = 10.0

#: Time skew: views whose camera-minus-robot time offset exceeds this (seconds) are flagged.
MAX_SKEW_S = 0.05


# ----------------------------------------------------------------------------------------------------------------
# data model
# ----------------------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Finding:
    """One thing the checks or the validation found, with the measured figure and what to do about it.

    Attributes
    ----------
    code : str
        Stable machine-readable id (``"pair_inconsistency"``, ``"inverted_robot_poses"``, ``"scale_mismatch"``,
        ``"degenerate_axis"``, ``"time_skew"``, ``"loo_outlier"``, ``"solver_disagreement"``, ...).
    severity : {"info", "warning", "error"}
        ``"error"``: the result cannot be trusted as it is; ``"warning"``: it may be degraded; ``"info"``: worth
        knowing.
    message : str
        One sentence with the measured figure and its unit.
    advice : str
        What the user should do.
    value : float
        The measured figure (NaN when there is none).
    unit : str
        Its unit (``"deg"``, ``"mm"``, ``"s"``, ``"ratio"``, ``"views"``, ...).
    views : tuple of int
        The views implicated, as indices into the arrays the caller passed.
    """

    code: str
    severity: str
    message: str
    advice: str
    value: float = math.nan
    unit: str = ""
    views: tuple[int, ...] = ()

    def __post_init__(self) -> None:
        if self.severity not in SEVERITIES:
            raise InvalidInputError(f"severity: expected one of {', '.join(SEVERITIES)}, got {self.severity!r}")
        object.__setattr__(self, "value", float(self.value))
        object.__setattr__(self, "views", tuple(int(v) for v in self.views))

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dictionary (a NaN value becomes ``None``)."""
        return {
            "code": self.code,
            "severity": self.severity,
            "message": self.message,
            "advice": self.advice,
            "value": self.value if math.isfinite(self.value) else None,
            "unit": self.unit,
            "views": list(self.views),
        }


def worst_severity(findings: Sequence[Finding]) -> str:
    """``"ok"`` when there are no findings, else the highest severity among them."""
    if not findings:
        return "ok"
    return max((f.severity for f in findings), key=SEVERITIES.index)


@dataclass(frozen=True)
class CheckReport:
    """Findings and measured figures of one check or of all of them.

    Attributes
    ----------
    findings : tuple of Finding
        Empty when the check found nothing wrong.
    figures : dict
        What was measured (JSON-ready: numbers, strings, lists and dicts), also when nothing was found.
    """

    findings: tuple[Finding, ...] = ()
    figures: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        object.__setattr__(self, "findings", tuple(self.findings))

    @property
    def worst(self) -> str:
        """``"ok"``, ``"info"``, ``"warning"`` or ``"error"``."""
        return worst_severity(self.findings)

    def codes(self) -> tuple[str, ...]:
        """The codes of the findings, in order."""
        return tuple(f.code for f in self.findings)

    def by_code(self, code: str) -> tuple[Finding, ...]:
        """The findings with this code."""
        return tuple(f for f in self.findings if f.code == code)

    def to_dict(self) -> dict[str, Any]:
        """``{"worst": ..., "findings": [...], "figures": {...}}``, JSON-ready."""
        return {"worst": self.worst, "findings": [f.to_dict() for f in self.findings], "figures": self.figures}


# ----------------------------------------------------------------------------------------------------------------
# helpers
# ----------------------------------------------------------------------------------------------------------------
def _inputs(T_base_ee: ArrayLike, T_cam_target: ArrayLike, setup: str) -> tuple[Array, Array]:
    if setup not in SETUPS:
        raise InvalidInputError(f"setup: expected 'eye_in_hand' or 'eye_to_hand', got {setup!r}")
    E = as_transforms(T_base_ee, "T_base_ee")
    C = as_transforms(T_cam_target, "T_cam_target")
    if E.shape[0] != C.shape[0]:
        raise InvalidInputError(
            f"T_base_ee has {E.shape[0]} poses but T_cam_target has {C.shape[0]}; expected one of each per view"
        )
    return E, C


def _names(view_names: Sequence[str] | None, n: int) -> list[str]:
    if view_names is None:
        return [f"view {i}" for i in range(n)]
    names = [str(v) for v in view_names]
    if len(names) != n:
        raise InvalidInputError(f"view_names: expected {n} names, one per view, got {len(names)}")
    return names


def _list_views(idx: Sequence[int], names: Sequence[str], limit: int = 8) -> str:
    shown = [names[i] for i in idx[:limit]]
    more = f" and {len(idx) - limit} more" if len(idx) > limit else ""
    return ", ".join(shown) + more


def _fmt(x: float, digits: int = 3) -> str:
    """A number with ``digits`` significant digits, without scientific notation for ordinary sizes."""
    if not math.isfinite(x):
        return str(x)
    if x == 0:
        return "0"
    mag = math.floor(math.log10(abs(x)))
    if -4 <= mag < 6:
        return f"{x:.{max(digits - 1 - mag, 0)}f}"
    return f"{x:.{digits - 1}e}"


def _check_pairs_indices(N: int, A: Array) -> NDArray[np.intp]:
    """Pairs for the checks: every pair for up to ``_MAX_VIEWS_ALL_PAIRS`` views, else 16 informative partners."""
    if N <= _MAX_VIEWS_ALL_PAIRS:
        i, j = np.triu_indices(N, 1)
        return np.stack([i, j], axis=1).astype(np.intp)
    from ..solvers.pairing import make_pairs

    return make_pairs(A, "informative", n_partners=16, rng=0)


def _screw(T: Array) -> tuple[Array, Array, Array]:
    """Rotation angle (rad), pitch ``t . k`` and translation length across the axis, each (P,), of motions."""
    rv = so3_log(T[:, :3, :3])
    th = np.linalg.norm(rv, axis=1)
    k = np.where(th[:, None] > 1e-12, rv / np.where(th > 1e-12, th, 1.0)[:, None], 0.0)
    t = T[:, :3, 3]
    d = np.einsum("ni,ni->n", t, k)
    t_perp = np.linalg.norm(t - d[:, None] * k, axis=1)
    return th, d, t_perp


@dataclass(frozen=True, eq=False)
class PairInvariants:
    """Screw invariants of the robot and camera motions of view pairs.

    Attributes
    ----------
    pairs : ndarray of intp, shape (P, 2)
        View indices (i, j); the motions are ``A_ij = inv(A_i) @ A_j``, ``B_ij = inv(B_i) @ B_j``
        (``docs/conventions.md``).
    angle_A_rad, angle_B_rad : ndarray, shape (P,)
        Rotation angles of the robot and the camera motion, radians in [0, pi].
    pitch_A_m, pitch_B_m : ndarray, shape (P,)
        Translation along the rotation axis (``t . k``), in the input length units (metres for the robot; the
        camera's unit may differ, which is what :func:`check_scale` measures).
    lever_A_m, lever_B_m : ndarray, shape (P,)
        Translation across the axis divided by ``2 sin(theta / 2)``: how much an axis error (radians) moves the
        pitch. A rotation error ``delta`` tilts the axis by about ``delta / (2 sin(theta/2))``.
    """

    pairs: NDArray[np.intp]
    angle_A_rad: Array
    angle_B_rad: Array
    pitch_A_m: Array
    pitch_B_m: Array
    lever_A_m: Array
    lever_B_m: Array


def pair_invariants(
    T_base_ee: ArrayLike, T_cam_target: ArrayLike, setup: str, pairs: ArrayLike | None = None
) -> PairInvariants:
    """Rotation angles and screw pitches of the robot and camera motions of view pairs.

    Parameters
    ----------
    T_base_ee : array_like, shape (N, 4, 4)
        Flange poses in the robot base, metres (``docs/conventions.md``).
    T_cam_target : array_like, shape (N, 4, 4)
        Target poses in the camera frame (``T_cam_target``), metres.
    setup : {"eye_in_hand", "eye_to_hand"}
    pairs : array_like of int, shape (P, 2), optional
        View pairs; by default every pair (N <= 90) or 16 informative partners per view.

    Returns
    -------
    PairInvariants
    """
    E, C = _inputs(T_base_ee, T_cam_target, setup)
    A, B = absolute_form(setup, E, C)
    P = _check_pairs_indices(E.shape[0], A) if pairs is None else np.asarray(pairs, dtype=np.intp).reshape(-1, 2)
    Am, Bm = motion_form(A, B, P)
    thA, dA, pA = _screw(Am)
    thB, dB, pB = _screw(Bm)
    s = lambda th: 2.0 * np.maximum(np.sin(0.5 * th), 1e-6)  # noqa: E731
    return PairInvariants(P, thA, thB, dA, dB, pA / s(thA), pB / s(thB))


# ----------------------------------------------------------------------------------------------------------------
# 1. pair consistency
# ----------------------------------------------------------------------------------------------------------------
def _pair_residuals(inv: PairInvariants, camera_scale: float) -> tuple[Array, Array, NDArray[np.bool_], Array]:
    """Angle difference (rad), pitch difference (m, NaN where the pitch is not used), pitch mask, lever (m)."""
    thA, thB = inv.angle_A_rad, inv.angle_B_rad
    e_rot = np.abs(thA - thB)
    dA, dB = inv.pitch_A_m, inv.pitch_B_m / camera_scale
    amb = np.maximum(thA, thB) > np.deg2rad(_AMBIGUOUS_AXIS_DEG)
    e_pitch = np.where(amb, np.abs(np.abs(dA) - np.abs(dB)), np.abs(dA - dB))
    use = np.minimum(thA, thB) >= np.deg2rad(MIN_PITCH_ANGLE_DEG)
    lever = np.maximum(inv.lever_A_m, inv.lever_B_m / camera_scale)
    return e_rot, np.where(use, e_pitch, np.nan), use, lever


def _noise_scales(
    e_rot: Array, e_pitch: Array, use: NDArray[np.bool_], lever: Array, mask: NDArray[np.bool_]
) -> tuple[float, float, float]:
    """Robust noise scales from the pairs in ``mask``.

    Returns ``(sigma_rot, sigma_t, sigma_k)``: the standard deviation of the angle difference (rad), and the two
    parameters of the pitch difference's, ``sigma_ij^2 = sigma_t^2 + (lever_ij sigma_k)^2`` (m, rad). A difference
    of two noisy quantities is zero-mean, so ``sigma_rot = 1.4826 median |e|``. The pitch model is fitted by a
    robust (soft-L1) regression of ``log e_ij^2`` on ``log(0.455 sigma_ij^2)`` (0.455 is the median of a
    chi-square with one degree of freedom): the median of ``e^2`` follows the model, whatever the tails. Written
    here because no library fits a variance model; the minimisation is scipy's.
    """
    from scipy.optimize import least_squares

    er = e_rot[mask]
    s_rot = 1.4826 * float(np.median(er)) if er.size else 0.0
    m = mask & use
    if m.sum() < 3:
        return s_rot, 0.0, 0.0
    e2 = e_pitch[m] ** 2
    lam2 = lever[m] ** 2
    tiny = 1e-14  # (0.1 um)^2: keeps log finite for exact data
    y = np.log(e2 + tiny) - math.log(0.455)
    a0 = max(float(np.median(e2)) / 0.455, tiny)
    x0 = np.array([math.log(a0), math.log(a0 / max(float(np.median(lam2)), 1e-6))])

    def residual(p: Array) -> Array:
        return y - np.logaddexp(p[0], p[1] + np.log(lam2 + 1e-300))

    lo, hi = math.log(tiny), math.log(1e6)
    sol = least_squares(residual, np.clip(x0, lo, hi), loss="soft_l1", f_scale=1.0, bounds=([lo, lo], [hi, hi]))
    return s_rot, math.sqrt(math.exp(sol.x[0])), math.sqrt(math.exp(sol.x[1]))


def _pair_excess(
    e_rot: Array, e_pitch: Array, use: NDArray[np.bool_], lever: Array, scales: tuple[float, float, float], k: float
) -> tuple[Array, Array, Array, Array]:
    """Per pair: angle and pitch differences as multiples of their thresholds, and the thresholds (rad, m)."""
    s_rot, s_t, s_k = scales
    thr_rot = max(k * s_rot, np.deg2rad(FLOOR_ANGLE_DEG))
    thr_pitch = np.maximum(k * np.sqrt(s_t**2 + (lever * s_k) ** 2), FLOOR_PITCH_MM * 1e-3)
    x_rot = e_rot / thr_rot
    x_pitch = np.where(use, np.nan_to_num(e_pitch) / thr_pitch, 0.0)
    return x_rot, x_pitch, np.full_like(e_rot, thr_rot), thr_pitch


def _per_view_median(values: Array, pairs: NDArray[np.intp], n: int) -> Array:
    """Median over each view's pairs of a per-pair value (P,) -> (n,); NaN for a view without pairs."""
    out = np.full(n, np.nan)
    for v in range(n):
        sel = (pairs[:, 0] == v) | (pairs[:, 1] == v)
        if sel.any():
            out[v] = float(np.median(values[sel]))
    return out


def check_pairs(
    T_base_ee: ArrayLike,
    T_cam_target: ArrayLike,
    setup: str,
    *,
    camera_scale: float = 1.0,
    k_sigma: float = K_SIGMA,
    view_names: Sequence[str] | None = None,
) -> CheckReport:
    """Pairs of views whose robot and camera motions disagree, and the views that explain them.

    For every pair (i, j) the robot motion ``A_ij`` and the camera motion ``B_ij`` must rotate by the same angle
    and have the same screw pitch, whatever X is (module documentation). The noise of each invariant is measured
    robustly on the data: first on the pairs among the better half of the views (by their median difference), then
    on the pairs among all views that this first pass does not implicate, so up to half of the views may be wrong.
    The pitch noise grows with the lever ``|t_perp| / (2 sin(theta/2))`` (an axis error moves the pitch by the
    translation across the axis), modelled as ``sigma^2 = sigma_t^2 + (lever sigma_k)^2`` and fitted robustly. A pair is
    inconsistent when either difference exceeds ``k_sigma`` sigmas (never less than 0.05 deg and 0.5 mm). A view
    is implicated when most of its pairs are inconsistent (the median over its pairs of the larger of the two
    differences, as a multiple of its threshold, exceeds 1): a wrong pose spoils every pair it is in, while a good
    view is spoilt only in its pairs with the wrong ones.

    Parameters
    ----------
    T_base_ee : array_like, shape (N, 4, 4)
        Flange poses in the robot base, metres (``docs/conventions.md``).
    T_cam_target : array_like, shape (N, 4, 4)
        Target poses in the camera frame (``T_cam_target``), metres.
    setup : {"eye_in_hand", "eye_to_hand"}
    camera_scale : float
        Ratio of camera-measured to robot-measured lengths (from :func:`check_scale`); camera pitches are divided
        by it, so that a scale error does not make every pair inconsistent.
    k_sigma : float
        Threshold in robust standard deviations.
    view_names : sequence of str, optional
        Names of the views for the messages (image file names); ``"view i"`` by default.

    Returns
    -------
    CheckReport
        Finding ``"pair_inconsistency"`` (error) naming the implicated views; or (warning) when many pairs are
        inconsistent but no view explains them. Figures: the noise scales and thresholds, per-view scores and
        counts of inconsistent pairs.
    """
    E, C = _inputs(T_base_ee, T_cam_target, setup)
    N = E.shape[0]
    names = _names(view_names, N)
    if not (math.isfinite(camera_scale) and camera_scale > 0):
        raise InvalidInputError(f"camera_scale: expected a positive number, got {camera_scale!r}")
    if N < 3:
        return CheckReport((), {"n_views": N, "n_pairs": 0, "skipped": "fewer than 3 views"})
    inv = pair_invariants(E, C, setup)
    P = inv.pairs
    e_rot, e_pitch, use, lever = _pair_residuals(inv, camera_scale)

    # pass 1: noise from the pairs among the better half of the views
    scales = _noise_scales(e_rot, e_pitch, use, lever, np.ones(len(P), dtype=bool))
    x_rot, x_pitch, _, _ = _pair_excess(e_rot, e_pitch, use, lever, scales, k_sigma)
    score = _per_view_median(np.maximum(x_rot, x_pitch), P, N)
    core = np.nan_to_num(score, nan=np.inf) <= np.nanmedian(score)
    in_core = core[P[:, 0]] & core[P[:, 1]]
    if in_core.sum() >= 3:
        scales = _noise_scales(e_rot, e_pitch, use, lever, in_core)
    # pass 2: noise from the pairs among the views pass 1 does not implicate
    x_rot, x_pitch, _, _ = _pair_excess(e_rot, e_pitch, use, lever, scales, k_sigma)
    score = _per_view_median(np.maximum(x_rot, x_pitch), P, N)
    good = ~(np.nan_to_num(score, nan=0.0) > 1.0)
    in_good = good[P[:, 0]] & good[P[:, 1]]
    if in_good.sum() >= 3:
        scales = _noise_scales(e_rot, e_pitch, use, lever, in_good)
    x_rot, x_pitch, thr_rot, thr_pitch = _pair_excess(e_rot, e_pitch, use, lever, scales, k_sigma)
    s_rot, s_t, s_k = scales
    x = np.maximum(x_rot, x_pitch)
    bad_pair = x > 1.0
    score = _per_view_median(x, P, N)
    n_bad_per_view = np.bincount(P[bad_pair].ravel(), minlength=N)
    n_per_view = np.bincount(P.ravel(), minlength=N)
    implicated = np.flatnonzero(np.nan_to_num(score, nan=0.0) > 1.0) if N >= 5 else np.zeros(0, dtype=np.intp)

    med_rot_view = np.rad2deg(_per_view_median(e_rot, P, N))
    med_pitch_view = 1e3 * _per_view_median(np.nan_to_num(e_pitch), P, N)
    figures: dict[str, Any] = {
        "n_views": N,
        "n_pairs": int(len(P)),
        "n_pairs_with_pitch": int(use.sum()),
        "sigma_angle_deg": float(np.rad2deg(s_rot)),
        "sigma_pitch_mm": float(s_t * 1e3),
        "sigma_axis_deg": float(np.rad2deg(s_k)),
        "threshold_angle_deg": float(np.rad2deg(thr_rot[0])) if len(P) else None,
        "threshold_pitch_mm_median": float(np.median(thr_pitch) * 1e3) if len(P) else None,
        "k_sigma": float(k_sigma),
        "camera_scale": float(camera_scale),
        "n_inconsistent_pairs": int(bad_pair.sum()),
        "view_score": [None if not math.isfinite(v) else float(v) for v in score],
        "view_inconsistent_pairs": n_bad_per_view.tolist(),
        "view_pairs": n_per_view.tolist(),
        "view_median_angle_diff_deg": [float(v) for v in np.nan_to_num(med_rot_view)],
        "view_median_pitch_diff_mm": [float(v) for v in np.nan_to_num(med_pitch_view)],
        "implicated_views": implicated.tolist(),
    }
    findings: list[Finding] = []
    if implicated.size:
        sel = np.isin(P, implicated).any(axis=1)
        xr, xp = float(np.median(x_rot[sel])), float(np.median(x_pitch[sel]))
        med_rot = float(np.rad2deg(np.median(e_rot[sel])))
        med_pitch = float(1e3 * np.median(np.nan_to_num(e_pitch[sel & use]))) if (sel & use).any() else 0.0
        value, unit = (med_rot, "deg") if xr >= xp else (med_pitch, "mm")
        listed = _list_views(implicated.tolist(), names)
        findings.append(
            Finding(
                code="pair_inconsistency",
                severity="error",
                message=(
                    f"{listed} ({implicated.size} of {N} views): the robot and camera motions disagree in most of "
                    f"their pairs (median over their pairs: rotation angles differ by {_fmt(med_rot, 2)} deg, screw "
                    f"pitches by {_fmt(med_pitch, 2)} mm; noise allows {_fmt(float(np.rad2deg(thr_rot[0])), 2)} deg "
                    f"and about {_fmt(float(np.median(thr_pitch)) * 1e3, 2)} mm)"
                ),
                advice=(
                    "these views have a wrong robot pose or a wrong target pose (a pose recorded before the robot "
                    "settled, a pose table out of step with the images, a misdetected target): check them, then "
                    "remove or re-record them"
                ),
                value=value,
                unit=unit,
                views=tuple(implicated.tolist()),
            )
        )
    elif len(P) >= 10 and bad_pair.sum() > max(3, 0.1 * len(P)):
        worst = np.flatnonzero(n_bad_per_view > n_per_view / 3.0)
        findings.append(
            Finding(
                code="pair_inconsistency",
                severity="warning",
                message=(
                    f"{int(bad_pair.sum())} of {len(P)} view pairs have robot and camera motions that disagree "
                    f"beyond the noise ({_fmt(float(np.rad2deg(thr_rot[0])), 2)} deg, about "
                    f"{_fmt(float(np.median(thr_pitch)) * 1e3, 2)} mm), and no single view explains them"
                ),
                advice=(
                    "the pose errors are larger or more irregular than the noise of the rest suggests (robot not "
                    "settled, motion blur, time skew): re-record the views with the most inconsistent pairs"
                    + (f" ({_list_views(worst.tolist(), names)})" if worst.size else "")
                ),
                value=float(bad_pair.sum()),
                unit="pairs",
                views=tuple(worst.tolist()),
            )
        )
    return CheckReport(tuple(findings), figures)


# ----------------------------------------------------------------------------------------------------------------
# 2. inverted poses, swapped setup
# ----------------------------------------------------------------------------------------------------------------
def _fit_rms(E: Array, C: Array, setup: str) -> dict[str, Any] | None:
    """Park's closed form on the poses; RMS residuals (deg, mm) and lengths of X and Y (m), or None if it fails."""
    try:
        res = calibrate_poses(E, C, setup, method="park")
    except DegenerateDataError:
        return None
    return {
        "rms_rotation_deg": float(np.sqrt(np.mean(res.residual_rotation_deg**2))),
        "rms_translation_mm": float(np.sqrt(np.mean(res.residual_translation_mm**2))),
        "X_translation_m": float(np.linalg.norm(res.X[:3, 3])),
        "Y_translation_m": float(np.linalg.norm(res.Y[:3, 3])),
    }


def check_inversion(
    T_base_ee: ArrayLike,
    T_cam_target: ArrayLike,
    setup: str,
    *,
    ratio: float = INVERSION_RATIO,
    plausible_deg: float = INVERSION_PLAUSIBLE_DEG,
    camera_scale: float = 1.0,
) -> CheckReport:
    """Robot poses given inverted (base in flange), target poses inverted (camera in target), or the wrong setup.

    The poses are solved (Park's closed form) as given and with the robot poses inverted; when the second fits
    with a rotation RMS at least ``ratio`` times lower and at most ``plausible_deg``, the given poses are not what
    the setup says. Inverting the robot poses, inverting the target poses and switching the setup all fit exactly
    alike (module documentation), so the explanation is chosen by two physical facts:

    - a visible target is in front of the camera: the z of ``t_cam_target`` (the target origin's depth) is positive
      in at least 90 % of the views for target poses as given, negative when they are camera-in-target poses with
      the target's z axis pointing into the board (``docs/conventions.md``);
    - the flange-side transform (``T_ee_cam`` eye-in-hand, ``T_ee_target`` eye-to-hand) is shorter than the
      base-side one (``T_base_target``, ``T_base_cam``).

    With the data as given fitting, negative depths in most views mean that both pose sets are inverted (which
    fits exactly as well, X and Y trading places) or that the camera frame looks along -z.

    Parameters
    ----------
    T_base_ee, T_cam_target : array_like, shape (N, 4, 4)
        As for :func:`run_checks`.
    setup : {"eye_in_hand", "eye_to_hand"}
    ratio : float
        How many times lower the alternative's rotation RMS must be.
    plausible_deg : float
        Largest rotation RMS (degrees) an alternative may have to be named.
    camera_scale : float
        Ratio of camera-measured to robot-measured lengths (:func:`check_scale`); the camera translations are
        divided by it before solving, so that a unit mix-up does not hide which transform is the short one.

    Returns
    -------
    CheckReport
        Findings (error): ``"inverted_robot_poses"``, ``"inverted_target_poses"``, ``"swapped_setup"``,
        ``"inverted_robot_and_target_poses"``; (warning) ``"negative_target_depth"``. Figures: each fit's RMS
        residuals, the depth fractions, and ``"corrected"``: which correction the other checks were run with
        (``{"invert_robot": bool, "invert_target": bool, "setup": str}``).
    """
    E, C = _inputs(T_base_ee, T_cam_target, setup)
    if not (math.isfinite(camera_scale) and camera_scale > 0):
        raise InvalidInputError(f"camera_scale: expected a positive number, got {camera_scale!r}")
    C = C.copy()
    C[:, :3, 3] /= camera_scale
    N = E.shape[0]
    other = "eye_to_hand" if setup == "eye_in_hand" else "eye_in_hand"
    X_name, Y_name = frame_names(setup)
    given = _fit_rms(E, C, setup) if N >= 3 else None
    flipped = _fit_rms(invert(E), C, setup) if N >= 3 else None
    front_given = float(np.mean(C[:, 2, 3] > 0))
    front_inverted = float(np.mean(invert(C)[:, 2, 3] > 0))
    figures: dict[str, Any] = {
        "given": given,
        "robot_inverted": flipped,
        "target_depth_positive_fraction": front_given,
        "inverted_target_depth_positive_fraction": front_inverted,
        "camera_scale": float(camera_scale),
        "corrected": {"invert_robot": False, "invert_target": False, "setup": setup},
    }
    if given is None and flipped is None:
        figures["skipped"] = "the closed form cannot solve the poses either way (too few views or degenerate)"
        return CheckReport((), figures)

    findings: list[Finding] = []
    g_rot = given["rms_rotation_deg"] if given is not None else math.inf
    f_rot = flipped["rms_rotation_deg"] if flipped is not None else math.inf
    hand_is_X = setup == "eye_in_hand"  # flange-side transform: X eye-in-hand, Y eye-to-hand
    if flipped is not None and f_rot <= plausible_deg and g_rot >= ratio * max(f_rot, 1e-3):
        # the robot-inverted fit (X1, Y1) read as the configured setup's (X, Y)
        x1, y1 = flipped["X_translation_m"], flipped["Y_translation_m"]
        robot_reading_plausible = (x1 < y1) == hand_is_X
        given_front = front_given >= 0.9
        inverted_front = front_inverted >= 0.9
        g_tr = given["rms_translation_mm"] if given is not None else math.nan

        def figs(label: str, alt: dict[str, Any]) -> str:
            return (
                f"rotation RMS {_fmt(g_rot, 3)} deg as given, {_fmt(alt['rms_rotation_deg'], 3)} deg {label} "
                f"(translation RMS {_fmt(g_tr, 3)} mm vs {_fmt(alt['rms_translation_mm'], 3)} mm)"
            )

        if not given_front and inverted_front:
            code, corr = "inverted_target_poses", {"invert_robot": False, "invert_target": True, "setup": setup}
            alt = _fit_rms(E, invert(C), setup) or flipped  # fits exactly as well as the robot-inverted poses
            figures["target_inverted"] = alt
            message = (
                f"the target poses look inverted (camera in target rather than target in camera): the target is "
                f"behind the camera in {round((1 - front_given) * N)} of {N} views, and inverted they fit: "
                + figs("with the target poses inverted", alt)
            )
            advice = (
                "give the target pose in the camera frame (T_cam_target), or set target_poses: {invert: true}"
            )
        elif robot_reading_plausible or not given_front:
            code, corr = "inverted_robot_poses", {"invert_robot": True, "invert_target": False, "setup": setup}
            message = "the robot poses look inverted (base in flange rather than flange in base): " + figs(
                "with the robot poses inverted", flipped
            )
            advice = (
                "export the flange pose in the robot base (T_base_ee), or set robot_poses: {invert: true}; if "
                f"the setup is really {other}, set setup: {other} and invert the target poses instead"
            )
        else:
            code, corr = "swapped_setup", {"invert_robot": False, "invert_target": False, "setup": other}
            where = "on the flange" if other == "eye_in_hand" else "fixed, the target on the flange"
            message = (
                f"the poses fit {other.replace('_', '-')} and not {setup.replace('_', '-')}: rotation RMS "
                f"{_fmt(g_rot, 3)} deg as {setup}, {_fmt(f_rot, 3)} deg as {other}"
            )
            advice = (
                f"if the camera is {where}, set setup: {other}; otherwise the robot poses are inverted (base in "
                "flange, which fits exactly as well): set robot_poses: {invert: true}"
                + (
                    ", or the target poses are (camera in target): set target_poses: {invert: true}"
                    if inverted_front
                    else ""
                )
            )
        figures["corrected"] = corr
        findings.append(Finding(code, "error", message, advice, value=f_rot, unit="deg"))
    elif given is not None and front_given < 0.5:
        x0, y0 = given["X_translation_m"], given["Y_translation_m"]
        n_behind = round((1 - front_given) * N)
        if (x0 < y0) != hand_is_X and front_inverted >= 0.9:
            findings.append(
                Finding(
                    "inverted_robot_and_target_poses",
                    "error",
                    f"the robot and the target poses both look inverted: the target is behind the camera in "
                    f"{n_behind} of {N} views, and the fit makes {X_name} {_fmt(x0, 3)} m long and {Y_name} "
                    f"{_fmt(y0, 3)} m (the two swap places when both pose sets are inverted)",
                    "give the flange pose in the base (T_base_ee) and the target pose in the camera (T_cam_target), "
                    "or set robot_poses: {invert: true} and target_poses: {invert: true}",
                    value=float(n_behind),
                    unit="views",
                )
            )
            figures["corrected"] = {"invert_robot": True, "invert_target": True, "setup": setup}
        else:
            findings.append(
                Finding(
                    "negative_target_depth",
                    "warning",
                    f"the target origin is behind the camera (negative z of t_cam_target) in {n_behind} of {N} "
                    "views, although the poses fit",
                    "check the camera frame convention: handeyecal expects OpenCV's optical frame (z forward); "
                    "a camera frame looking along -z (OpenGL) gives a hand-eye transform to that frame",
                    value=float(n_behind),
                    unit="views",
                )
            )
    return CheckReport(tuple(findings), figures)


def _apply_correction(E: Array, C: Array, setup: str, corr: dict[str, Any]) -> tuple[Array, Array, str]:
    return (
        invert(E) if corr["invert_robot"] else E,
        invert(C) if corr["invert_target"] else C,
        corr["setup"],
    )


# ----------------------------------------------------------------------------------------------------------------
# 3. scale
# ----------------------------------------------------------------------------------------------------------------
def _weighted_median(x: Array, w: Array) -> float:
    order = np.argsort(x)
    cw = np.cumsum(w[order])
    return float(x[order][np.searchsorted(cw, 0.5 * cw[-1])])


def _pitch_ratio(inv: PairInvariants, n_views: int) -> tuple[float, float, int]:
    """Robust ratio of camera to robot pitch over informative pairs, its standard error and the pairs used.

    The ratio is the weighted median of ``d_B / d_A`` with weights ``d_A^2`` (the least-squares weights of the
    regression ``d_B = r d_A``, in median form so that a quarter of wrong pairs does not move it). Its standard
    error is that of the regression with the residual scale measured robustly (MAD), inflated by
    ``sqrt(P / (N - 1))`` because P pairs of N views share their noise (each view is in about 2P/N pairs).
    """
    lo, hi = np.deg2rad(MIN_PITCH_ANGLE_DEG), np.deg2rad(_AMBIGUOUS_AXIS_DEG)
    th = np.minimum(inv.angle_A_rad, inv.angle_B_rad)
    ok = (th >= lo) & (np.maximum(inv.angle_A_rad, inv.angle_B_rad) <= hi) & (np.abs(inv.pitch_A_m) > 1e-9)
    dA, dB = inv.pitch_A_m[ok], inv.pitch_B_m[ok]
    if dA.size < 3:
        return math.nan, math.inf, int(dA.size)
    r = _weighted_median(dB / dA, dA**2)
    e = dB - r * dA
    s_e = 1.4826 * float(np.median(np.abs(e - np.median(e))))
    se = s_e / math.sqrt(float(np.sum(dA**2))) * math.sqrt(max(dA.size / max(n_views - 1, 1), 1.0)) * 1.25
    return r, se if se > 0 else abs(r) * 1e-12, int(dA.size)


def _andreff_ratio(E: Array, C: Array, setup: str) -> float:
    """Camera-to-robot length ratio from Andreff's AX=XB with unknown scale (NaN when it cannot be solved)."""
    from ..solvers import solve_axxb_andreff_scale
    from ..solvers.pairing import make_pairs

    A, B = absolute_form(setup, E, C)
    try:
        Am, Bm = motion_form(A, B, make_pairs(A, "informative", rng=0))
        _, scale = solve_axxb_andreff_scale(Am, Bm)
    except DegenerateDataError:
        return math.nan
    return 1.0 / scale


def _match_factor(ratio: float) -> tuple[float, str] | None:
    for f, why in _UNIT_FACTORS:
        if abs(math.log(ratio / f)) < math.log(1.02):
            return f, why
    return None


def check_scale(
    T_base_ee: ArrayLike,
    T_cam_target: ArrayLike,
    setup: str,
    *,
    square_m: float | None = None,
    tolerance: float = SCALE_TOLERANCE,
    k_sigma: float = 4.0,
    measured_scale: tuple[float, float | None] | None = None,
) -> CheckReport:
    """Ratio of camera-measured to robot-measured motion lengths: a wrong square size or a unit mix-up.

    A target pose estimated with a square size ``s_conf`` when the printed squares are ``s_true`` has every length
    multiplied by ``s_conf / s_true``; so the camera motions are that ratio times the robot's, and the true square
    size is ``s_conf / ratio``. The ratio is measured on the screw pitches of the motions (robust, does not depend
    on X, nor on inverted poses: :func:`_pitch_ratio`) and, as a second figure, by Andreff's AX=XB with an unknown
    translation scale. It is reported when it differs from 1 by more than ``tolerance`` and by more than
    ``k_sigma`` standard errors.

    Parameters
    ----------
    T_base_ee, T_cam_target : array_like, shape (N, 4, 4)
        As for :func:`run_checks`.
    setup : {"eye_in_hand", "eye_to_hand"}
    square_m : float, optional
        The configured square size (or circle spacing), metres; the message then gives the implied true size.
    tolerance : float
        Relative deviation from 1 that is never reported.
    k_sigma : float
        Required significance, in standard errors of the ratio.
    measured_scale : (float, float or None), optional
        The target's length scale (true size / configured) and its one-sigma, as the refinement estimated it
        (``refine.target_scale``). A size mismatch (no unit factor) is then a warning that gives the measured
        size: the result does not carry the wrong size.

    Returns
    -------
    CheckReport
        Finding ``"scale_mismatch"`` (error above 3 % or for a unit factor, warning below or when compensated by
        ``measured_scale``). Figures: ``ratio`` (the one used), ``pitch_ratio`` with ``pitch_ratio_se`` and
        ``n_pairs``, ``andreff_ratio``, ``implied_square_mm``, ``unit_factor`` (the unit factor the ratio matches,
        or None).
    """
    E, C = _inputs(T_base_ee, T_cam_target, setup)
    N = E.shape[0]
    if N < 3:
        return CheckReport((), {"ratio": None, "skipped": "fewer than 3 views"})
    inv = pair_invariants(E, C, setup)
    r_p, se_p, n_p = _pitch_ratio(inv, N)
    r_a = _andreff_ratio(E, C, setup)
    # the pitch ratio when it is informative (relative error below 2 %), else Andreff's
    if math.isfinite(r_p) and se_p < 0.02 * abs(r_p) and r_p > 0:
        ratio, se, source = r_p, se_p, "pitch"
    elif math.isfinite(r_a) and r_a > 0:
        ratio, se, source = r_a, (se_p if math.isfinite(se_p) else math.inf), "andreff"
        if math.isfinite(r_p) and r_p > 0 and math.isfinite(se_p):  # Andreff's figure is as good as the pitches'
            se = max(se, abs(r_a - r_p))
        else:
            se = 0.02 * r_a  # no independent error estimate: a 2 % allowance
    else:
        return CheckReport(
            (),
            {
                "ratio": None,
                "pitch_ratio": None if not math.isfinite(r_p) else r_p,
                "andreff_ratio": None,
                "n_pairs": n_p,
                "skipped": "the motions do not determine the scale (no screw pitch, and Andreff's system singular)",
            },
        )
    figures: dict[str, Any] = {
        "ratio": float(ratio),
        "source": source,
        "ratio_se": float(se) if math.isfinite(se) else None,
        "pitch_ratio": float(r_p) if math.isfinite(r_p) else None,
        "pitch_ratio_se": float(se_p) if math.isfinite(se_p) else None,
        "n_pairs": n_p,
        "andreff_ratio": float(r_a) if math.isfinite(r_a) else None,
        "implied_square_mm": float(square_m / ratio * 1e3) if square_m else None,
    }
    factor = _match_factor(ratio)
    figures["unit_factor"] = None if factor is None else factor[0]
    dev = abs(ratio - 1.0)
    if dev <= tolerance or dev <= k_sigma * se:
        return CheckReport((), figures)
    head = f"camera motions are {_fmt(ratio, 3)}x the robot's ({source} estimate, +-{_fmt(se, 2)})"
    if factor is not None:
        why = factor[1]
        message = f"{head}: {why}?"
        advice = (
            "give every length in one unit: set target.length_unit (and target_poses.length_unit) or "
            "robot_poses.length_unit to the unit the values are in"
        )
        severity = "error"
    else:
        implied = f"{_fmt(square_m / ratio * 1e3, 3)} mm" if square_m else None
        if square_m:
            message = (
                f"{head}: is the square size {implied} rather than the {_fmt(square_m * 1e3, 3)} mm configured?"
            )
            advice = (
                f"measure the printed target with a ruler and set target.square (the figures suggest {implied}); "
                "printers often scale a pattern to fit the page"
            )
        else:
            message = f"{head}: the target's square size is probably wrong by this factor"
            advice = (
                "measure the printed target with a ruler and set target.square (divide the configured size by "
                f"{_fmt(ratio, 3)}); printers often scale a pattern to fit the page"
            )
        severity = "error" if dev > SCALE_ERROR else "warning"
        if measured_scale is not None:
            m, m_se = measured_scale
            size = (f"{_fmt(square_m * m * 1e3, 4)} mm" + (f" +- {_fmt(square_m * m_se * 1e3, 2)}" if m_se else "")
                    if square_m else f"{_fmt(m, 4)} x the configured size")
            conf = f" rather than the {_fmt(square_m * 1e3, 3)} mm configured" if square_m else ""
            message = (f"{head}: the target measures {size}{conf}, from the robot's motion; the result uses the "
                       "measured size")
            advice = ("measure the printed target and set target.square (refine.target_scale: fixed keeps the "
                      "configured size); printers often scale a pattern to fit the page")
            severity = "warning"
    return CheckReport((Finding("scale_mismatch", severity, message, advice, value=ratio, unit="ratio"),), figures)


# ----------------------------------------------------------------------------------------------------------------
# 4. degeneracy
# ----------------------------------------------------------------------------------------------------------------
_DEGENERACY_CODES = {
    "n_motions": "too_few_views",
    "max_rotation_deg": "insufficient_rotation",
    "n_informative": "insufficient_rotation",
    "axis_spread_deg": "degenerate_axis",
}


def check_degeneracy(
    T_base_ee: ArrayLike,
    T_cam_target: ArrayLike,
    setup: str,
    *,
    weak_axis_spread_deg: float = WEAK_AXIS_SPREAD_DEG,
    weak_rotation_deg: float = WEAK_ROTATION_DEG,
    priors: Sequence[Any] = (),
) -> CheckReport:
    """Whether the motions determine the hand-eye transform, and what they cannot determine.

    Motion about one axis (axis spread below the closed forms' 3 deg, a SCARA) is answered by the joint
    estimate (``handeyecal.lowdof``) when the axes' tilt is more than pose noise or a prior (``priors``, the
    config's ``prior:`` block) gives the translation along the axis: a ``low_dof_motion`` finding that gives the
    tilt test's figures and where the translation along the axis comes from. Otherwise a ``degenerate_axis``
    error that names the component and the config key.

    Uses :func:`handeyecal.solvers.degeneracy.check_motions` on the motions of every view pair: errors for data
    that do not determine X (too few views, no rotation, all rotation axes parallel, as for SCARA or planar robots
    and pan-only heads: the translation of X along the common axis is then unknown, whatever the solver), warnings
    for data that determine it poorly (axis spread below ``weak_axis_spread_deg``, median rotation below
    ``weak_rotation_deg``: noise is then amplified).

    Returns
    -------
    CheckReport
        Findings ``"too_few_views"``, ``"insufficient_rotation"``, ``"degenerate_axis"`` (errors),
        ``"low_dof_motion"`` (a warning when the axes' tilt determines the translation along the axis, info when
        the user's value does), ``"weak_axis_spread"``, ``"small_rotations"`` (warnings). Figures: ``axis_spread_deg``,
        ``max_rotation_deg``, ``median_rotation_deg``, ``smallest_informative_rotation_deg``,
        ``rotation_condition``, ``n_informative``, ``common_axis``, ``undetermined``.
    """
    from ..solvers.degeneracy import check_motions

    E, C = _inputs(T_base_ee, T_cam_target, setup)
    N = E.shape[0]
    X_name = frame_names(setup)[0]
    if N < 3:
        return CheckReport(
            (
                Finding(
                    "too_few_views",
                    "error",
                    f"only {N} views; a hand-eye calibration needs at least 3, and 10-20 for a trustworthy one",
                    "record 10-20 views, rotating the flange by 10-30 deg about different axes between them",
                    value=float(N),
                    unit="views",
                ),
            ),
            {"n_views": N},
        )
    A, B = absolute_form(setup, E, C)
    P = _check_pairs_indices(N, A)
    Am, Bm = motion_form(A, B, P)
    diag = check_motions(Am, Bm)
    thA = np.rad2deg(np.linalg.norm(so3_log(Am[:, :3, :3]), axis=1))
    inf_rot = thA[diag.informative]
    frame = "flange" if setup == "eye_in_hand" else "robot base"
    figures: dict[str, Any] = {
        "n_views": N,
        "n_motions": diag.n_motions,
        "n_informative": diag.n_informative,
        "axis_spread_deg": float(diag.axis_spread_deg),
        "max_rotation_deg": float(diag.max_rotation_deg),
        "median_rotation_deg": float(diag.median_rotation_deg),
        "smallest_informative_rotation_deg": float(inf_rot.min()) if inf_rot.size else None,
        "median_informative_rotation_deg": float(np.median(inf_rot)) if inf_rot.size else None,
        "rotation_condition": float(diag.rotation_condition) if math.isfinite(diag.rotation_condition) else None,
        "common_axis": None if diag.common_axis is None else diag.common_axis.tolist(),
        "common_axis_frame": frame,
        "undetermined": list(diag.undetermined),
    }
    findings: list[Finding] = []
    for issue in diag.issues:
        code = _DEGENERACY_CODES.get(issue.quantity, "degenerate_motions")
        if code == "degenerate_axis":
            findings.append(_one_axis_finding(A, B, P, setup, diag.axis_spread_deg, priors, figures))
            break
        message = issue.message
        advice = "rotate the flange by 10-30 deg about different axes between views"
        unit = {"n_motions": "motions", "n_informative": "motions"}.get(issue.quantity, "deg")
        if diag.undetermined:
            message += "; undetermined: " + ", ".join(diag.undetermined)
        findings.append(Finding(code, "error", message, advice, value=issue.value, unit=unit))
        break  # the first issue is the most fundamental; the others follow from it
    if not findings:
        if diag.axis_spread_deg < weak_axis_spread_deg:
            findings.append(
                Finding(
                    "weak_axis_spread",
                    "warning",
                    f"rotation axes of the motions span only {_fmt(diag.axis_spread_deg, 2)} deg (rotation "
                    f"condition number {_fmt(diag.rotation_condition, 3)}): the translation of {X_name} along the "
                    "dominant axis is poorly determined",
                    "add views tilted about a second axis (10-30 deg) to the ones you have",
                    value=float(diag.axis_spread_deg),
                    unit="deg",
                )
            )
        med = float(np.median(inf_rot)) if inf_rot.size else 0.0
        if med < weak_rotation_deg:
            findings.append(
                Finding(
                    "small_rotations",
                    "warning",
                    f"the median rotation between views is {_fmt(med, 2)} deg: pose noise is amplified by about "
                    f"{_fmt(30.0 / max(med, 1e-3), 2)}x compared to 30 deg rotations",
                    "rotate the flange by 20-40 deg between views (as far as the target stays visible)",
                    value=med,
                    unit="deg",
                )
            )
    return CheckReport(tuple(findings), figures)


def _one_axis_finding(A: Array, B: Array, pairs: Array, setup: str, spread_deg: float, priors: Sequence[Any],
                      figures: dict[str, Any]) -> Finding:
    """The finding for motion about one axis (:func:`check_degeneracy`); adds ``figures["low_dof"]``."""
    from ..lowdof import (
        analyse_one_axis,
        covering_prior,
        one_axis_closed_form,
        parent_frame,
        tilt_reason,
        undetermined_message,
    )

    X0, Y0 = one_axis_closed_form(A, B, pairs, priors)
    motion = analyse_one_axis(A, B, X0, Y0, pairs, spread_deg)
    cover = covering_prior(priors, motion)
    figures["low_dof"] = {**motion.to_dict(), "covered_by": None if cover is None else cover.key}
    X_name = frame_names(setup)[0]
    ax = "(" + ", ".join(f"{v + 0.0:.3f}" for v in motion.axis_X) + ")"
    if cover is None and not motion.tilt_determines:
        return Finding("degenerate_axis", "error", undetermined_message(setup, motion, tilt_reason(motion)),
                       "give the translation along the axis in the config's `prior:` block, or tilt the flange "
                       "about a second axis between views (by 10-30 deg)", value=float(spread_deg), unit="deg")
    if cover is not None:
        src = f"taken from the config's prior {cover.key} ({cover.source})"
    else:
        src = (f"determined by the axes' tilt of {motion.tilt_rms_deg:.2g} deg RMS (tilt statistic F = "
               f"{motion.tilt_F:.3g}, refused below {motion.tilt_F_crit:.3g}), with a large sigma (result.json "
               "refinement.low_dof)")
    # the user's value: worth knowing, not a fault (the verdict rests on the uncertainty, which carries its sigma);
    # a weak tilt: a warning (the direction along the axis is weakly determined by the data)
    return Finding(
        "low_dof_motion", "info" if cover is not None else "warning",
        f"the motions rotate about one axis {ax} ({parent_frame(X_name)} frame; axis spread "
        f"{_fmt(spread_deg, 2)} deg): the translation of {X_name} along it is {src}",
        "check the value along the axis (result.json refinement.components); tilting the flange about a second "
        "axis determines it from the data", value=float(spread_deg), unit="deg")


# ----------------------------------------------------------------------------------------------------------------
# 5. time skew
# ----------------------------------------------------------------------------------------------------------------
def _timestamps(t: ArrayLike, name: str, n: int) -> Array:
    a = np.asarray(t, dtype=np.float64).ravel()
    if a.shape != (n,):
        raise InvalidInputError(f"{name}: expected {n} timestamps (seconds), one per view, got {a.size}")
    bad = ~np.isfinite(a)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise InvalidInputError(f"{name}[{i}]: timestamp is not a finite number", index=i)
    return a


def check_time_skew(
    timestamps_robot: ArrayLike,
    timestamps_camera: ArrayLike,
    *,
    max_skew_s: float = MAX_SKEW_S,
    view_names: Sequence[str] | None = None,
) -> CheckReport:
    """Offsets between the camera's and the robot's timestamp of every view.

    The offset of view i is ``dt_i = t_camera_i - t_robot_i`` (seconds). When most views (80 %) share one offset
    (within ``max_skew_s`` of the median) and that offset exceeds ``max_skew_s``, the clocks are offset by a
    constant: harmless if the robot stood still at every capture, a wrong pairing of poses and images if they were
    matched by time. Views whose offset differs from the common one (or from 0 when there is none) by more than
    ``max_skew_s`` are flagged: their robot pose may belong to another moment.

    Parameters
    ----------
    timestamps_robot, timestamps_camera : array_like, shape (N,)
        Seconds, on any clock (only differences matter), one per view.
    max_skew_s : float
        Largest tolerated offset, seconds.
    view_names : sequence of str, optional
        Names of the views for the messages.

    Returns
    -------
    CheckReport
        Findings ``"time_offset"`` (warning: constant skew) and ``"time_skew"`` (warning: views with their own
        offset; whether their poses suffer is for :func:`check_pairs` to say). Figures: median, robust spread,
        min and max of the offsets, and the offsets.
    """
    tr = np.asarray(timestamps_robot, dtype=np.float64).ravel()
    n = tr.size
    tr = _timestamps(tr, "timestamps_robot", n)
    tc = _timestamps(timestamps_camera, "timestamps_camera", n)
    names = _names(view_names, n)
    if not (math.isfinite(max_skew_s) and max_skew_s > 0):
        raise InvalidInputError(f"max_skew_s: expected a positive number of seconds, got {max_skew_s!r}")
    if n == 0:
        return CheckReport((), {"n_views": 0})
    dt = tc - tr
    med = float(np.median(dt))
    spread = 1.4826 * float(np.median(np.abs(dt - med)))
    near = np.abs(dt - med) <= max_skew_s
    constant = abs(med) > max_skew_s and near.mean() >= 0.8
    ref = med if constant else 0.0
    off = np.flatnonzero(np.abs(dt - ref) > max_skew_s)
    figures: dict[str, Any] = {
        "n_views": n,
        "median_offset_s": med,
        "offset_spread_s": spread,
        "min_offset_s": float(dt.min()),
        "max_offset_s": float(dt.max()),
        "constant_offset": bool(constant),
        "offsets_s": dt.tolist(),
        "max_skew_s": float(max_skew_s),
        "skewed_views": off.tolist(),
    }
    findings: list[Finding] = []
    if constant:
        findings.append(
            Finding(
                "time_offset",
                "warning",
                f"camera timestamps are {_fmt(med, 3)} s {'after' if med > 0 else 'before'} the robot's in "
                f"{int(near.sum())} of {n} views (spread {_fmt(spread * 1e3, 2)} ms): the clocks are offset by a "
                "constant",
                "harmless if the robot stood still at every capture; if poses and images were matched by time, "
                f"correct the clock offset ({_fmt(med, 3)} s) and match them again",
                value=med,
                unit="s",
            )
        )
    if off.size:
        worst = float(np.max(np.abs(dt[off] - ref)))
        findings.append(
            Finding(
                "time_skew",
                "warning",
                f"{_list_views(off.tolist(), names)} ({off.size} of {n} views): camera and robot timestamps differ "
                f"by up to {_fmt(worst, 3)} s {'beyond the common offset' if constant else ''}".rstrip()
                + f" (tolerance {_fmt(max_skew_s, 2)} s)",
                "these robot poses may have been read while the robot moved, or belong to another image (the pair "
                "check shows whether their poses disagree): re-record them with the robot standing still, or remove "
                "them",
                value=worst,
                unit="s",
                views=tuple(off.tolist()),
            )
        )
    return CheckReport(tuple(findings), figures)


# ----------------------------------------------------------------------------------------------------------------
# all checks
# ----------------------------------------------------------------------------------------------------------------
def run_checks(
    T_base_ee: ArrayLike,
    T_cam_target: ArrayLike,
    setup: str,
    *,
    timestamps_robot: ArrayLike | None = None,
    timestamps_camera: ArrayLike | None = None,
    view_names: Sequence[str] | None = None,
    square_m: float | None = None,
    measured_scale: tuple[float, float | None] | None = None,
    priors: Sequence[Any] = (),
) -> CheckReport:
    """Every check of the data before solving (``priors``: the config's ``prior:`` block, for the degeneracy).

    Order: inversion first (:func:`check_inversion`, with the camera lengths divided by the screw-pitch scale
    ratio when that is significant); the other checks then run on the poses corrected as it says, so that one
    mistake is reported once. Then the scale (:func:`check_scale`), the pair consistency with
    the camera lengths divided by a significant scale ratio (:func:`check_pairs`), the degeneracy
    (:func:`check_degeneracy`) and, when both timestamp arrays are given, the time skew
    (:func:`check_time_skew`).

    Parameters
    ----------
    T_base_ee : array_like, shape (N, 4, 4)
        Flange poses in the robot base, metres (``docs/conventions.md``).
    T_cam_target : array_like, shape (N, 4, 4)
        Target poses in the camera frame, metres.
    setup : {"eye_in_hand", "eye_to_hand"}
    timestamps_robot, timestamps_camera : array_like, shape (N,), optional
        Seconds; give both or neither.
    view_names : sequence of str, optional
        Names of the views (image file names) for the messages; ``views`` in the findings are indices.
    square_m : float, optional
        Configured square size of the target, metres (for the scale message).
    measured_scale : (float, float or None), optional
        The target scale the refinement estimated, and its sigma (:func:`check_scale`).

    Returns
    -------
    CheckReport
        All findings, most severe first (stable within a severity), and ``figures`` with one entry per check:
        ``{"inversion": ..., "scale": ..., "pairs": ..., "degeneracy": ..., "time_skew": ...}``.

    Raises
    ------
    InvalidInputError
        Invalid poses, unequal counts, unknown setup, one timestamp array without the other, bad view names.

    Examples
    --------
    >>> from handeyecal.simulate.poses import NoiseModel, simulate_poses
    >>> ds = simulate_poses("eye_in_hand", 20, NoiseModel(0.02, 0.1, 0.05, cam_trans_mm=0.3), rng=0)
    >>> run_checks(ds.T_base_ee, ds.T_cam_target, "eye_in_hand").findings
    ()
    """
    E, C = _inputs(T_base_ee, T_cam_target, setup)
    N = E.shape[0]
    _names(view_names, N)  # validate once
    if (timestamps_robot is None) != (timestamps_camera is None):
        raise InvalidInputError(
            "timestamps: got " + ("robot" if timestamps_robot is not None else "camera") + " timestamps only; "
            "give both timestamps_robot and timestamps_camera, or neither"
        )
    findings: list[Finding] = []
    figures: dict[str, Any] = {"n_views": N, "setup": setup}

    # the pitch ratio does not depend on inverted poses: a unit mix-up is divided out before the inversion check
    r_p, se_p, _ = _pitch_ratio(pair_invariants(E, C, setup), N) if N >= 3 else (math.nan, math.inf, 0)
    significant = math.isfinite(r_p) and r_p > 0 and se_p < 0.02 * r_p and abs(r_p - 1) > max(SCALE_TOLERANCE, 4 * se_p)
    inversion = check_inversion(E, C, setup, camera_scale=r_p if significant else 1.0)
    findings += inversion.findings
    figures["inversion"] = inversion.figures
    E2, C2, setup2 = _apply_correction(E, C, setup, inversion.figures["corrected"])

    scale = check_scale(E2, C2, setup2, square_m=square_m, measured_scale=measured_scale)
    findings += scale.findings
    figures["scale"] = scale.figures
    camera_scale = float(scale.figures["ratio"]) if scale.findings else 1.0

    pairs = check_pairs(E2, C2, setup2, camera_scale=camera_scale, view_names=view_names)
    findings += pairs.findings
    figures["pairs"] = pairs.figures

    degeneracy = check_degeneracy(E2, C2, setup2, priors=priors if setup2 == setup else ())
    findings += degeneracy.findings
    figures["degeneracy"] = degeneracy.figures

    if timestamps_robot is not None and timestamps_camera is not None:
        tr = _timestamps(timestamps_robot, "timestamps_robot", N)
        tc = _timestamps(timestamps_camera, "timestamps_camera", N)
        skew = check_time_skew(tr, tc, view_names=view_names)
        findings += skew.findings
        figures["time_skew"] = skew.figures
    findings.sort(key=lambda f: -SEVERITIES.index(f.severity))
    return CheckReport(tuple(findings), figures)
