"""Low-DOF robots: motion about one rotation axis (SCARA, 4-axis palletisers, Cartesian robots with one wrist axis).

When every motion rotates about one axis (the base z of a SCARA), ``A_i X = Y B_i`` (absolute form,
``docs/conventions.md``) determines the rotations of X and Y (the closed forms that solve the rotation first lose
the rotation about the axis; the translations recover it) and every translation component but one combination:
moving X by ``delta`` along the axis ``k_X`` (X's parent frame: the flange eye-in-hand, the base eye-to-hand) and Y by
``delta`` along ``k_Y = R_A_i k_X`` (Y's parent frame, the same for every view) changes no view. That direction
has no information; a value for one of the two translations along the axis (the camera's height above the flange
measured once, a CAD value), given by the user as a :class:`ComponentPrior`, fixes it.

This module

- makes the priors (:func:`make_priors`; the config's ``prior:`` block, ``handeyecal.io.config``);
- finds the common axis and measures whether the rotation axes really spread or only by noise
  (:func:`analyse_one_axis`): the axis tilt of each view is measured twice, through the robot (``R_A_i k_X``) and
  through the camera (``R_Y R_B_i R_X^T k_X``); a real tilt is in both, noise in one. ``F = sum |a_i + b_i|^2 /
  sum |a_i - b_i|^2`` (a, b the two tilts, their means removed) is about 1 when the spread is noise and large
  when it is real; the data determine the direction when F exceeds its 99.9 % quantile (F distribution with
  2(N-1), 2(N-1) degrees of freedom; conservative when the two noises differ). A wrong robot pose tilts one side
  only, so it does not pass for a tilt either. The figure and the quantile are reported, so the user sees how close
  the refusal was; above it the variance along the axis is scaled by ``F / (F - 1)``, smoothly
  (``handeyecal.problem.one_axis_uncertainty``: the linearised information counts the tilt's noise as tilt);
- solves one-axis data in closed form (:func:`one_axis_closed_form`: the joint linear system of rotations and
  translations, the unobservable direction removed, or set by a prior), the start of the maximum-likelihood
  refinement (``handeyecal.problem.calibrate_poses``), which carries the priors as a residual block
  (``handeyecal.refine.blocks.ComponentPriorBlock``);
- says which components came from the data and which from the user (:func:`component_sources`).

This module is part of the math core and never imports OpenCV.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ._stats import f_ppf
from .errors import DegenerateDataError, InvalidInputError
from .formulation import frame_names, motion_form
from .se3 import make_transform, project_to_so3

Array = NDArray[np.float64]

__all__ = [
    "COMPONENTS",
    "GIVEN_SIGMA_M",
    "SIGMA_LIMIT_M",
    "TILT_ALPHA",
    "ComponentPrior",
    "OneAxisMotion",
    "analyse_one_axis",
    "component_sources",
    "covering_prior",
    "data_sigma",
    "gauge_direction",
    "gauge_row",
    "make_priors",
    "one_axis_closed_form",
    "parent_frame",
    "prior_rows",
    "require_determined",
    "tilt_reason",
    "undetermined_message",
]

#: Translation components a prior can name: along the x, y, z axes of the transform's parent frame.
COMPONENTS = ("tx", "ty", "tz")
#: Sigma (metres) of a *given* component (a value without a sigma): a prior so tight that the result equals the
#: value to well below a micrometre, while the solver and the covariance stay those of a prior (see
#: :class:`ComponentPrior`).
GIVEN_SIGMA_M = 1e-7
#: Significance level of the axis-tilt test (:func:`analyse_one_axis`).
TILT_ALPHA = 1e-3
#: A translation whose sigma from the data alone exceeds this (metres) counts as not determined.
SIGMA_LIMIT_M = 1.0
#: Tilts below this (radians, RMS) are round-off: the motion is about one axis exactly.
TILT_FLOOR_RAD = 1e-9
#: A prior covers the undetermined direction when its axis is within 60 degrees of the rotation axis.
MIN_COVER = 0.5


def parent_frame(name: str) -> str:
    """The parent frame of a transform name: ``"T_ee_cam"`` -> ``"ee"``."""
    return name.split("_")[1]


@dataclass(frozen=True)
class ComponentPrior:
    """A value for one translation component of X or Y, given by the user, exact or with a sigma.

    The component is ``t[axis]`` of the transform named ``transform`` (``"T_ee_cam"``, ...), the translation in
    its parent frame (``T_ee_cam``: the camera origin in the flange frame; ``tz`` its height along the flange z).
    Metres.

    A *given* value (``sigma_m`` None) is a prior with sigma :data:`GIVEN_SIGMA_M` rather than a parameter held
    fixed: one residual row added to the adjustment, no change to the SE(3) parameter blocks, and the covariance
    of the other components is then exactly the one conditioned on the given value (their correlation with it is
    what moves them along with it, see :func:`component_sources`).

    Attributes
    ----------
    transform : str
        Frame name of X or Y for the setup.
    which : {"X", "Y"}
    axis : int
        0, 1, 2 for ``tx``, ``ty``, ``tz``.
    value_m : float
    sigma_m : float or None
        One sigma, metres; None: given.
    """

    transform: str
    which: str
    axis: int
    value_m: float
    sigma_m: float | None = None

    @property
    def key(self) -> str:
        """``"T_ee_cam.tz"``."""
        return f"{self.transform}.{COMPONENTS[self.axis]}"

    @property
    def source(self) -> str:
        """``"given"`` or ``"prior"``."""
        return "given" if self.sigma_m is None else "prior"

    @property
    def sigma(self) -> float:
        """The sigma the adjustment uses, metres."""
        return GIVEN_SIGMA_M if self.sigma_m is None else float(self.sigma_m)

    @property
    def direction(self) -> Array:
        """Unit axis (3,) of the component in the parent frame."""
        return np.eye(3)[self.axis]


def make_priors(setup: str, spec: Mapping[str, Any] | Sequence[ComponentPrior] | None) -> tuple[ComponentPrior, ...]:
    """Component priors from a mapping ``{frame name: {component: value or (value, sigma)}}`` (metres).

    Parameters
    ----------
    setup : {"eye_in_hand", "eye_to_hand"}
    spec : mapping or sequence of ComponentPrior or None
        For example ``{"T_ee_cam": {"tz": 0.085}}`` (given) or ``{"T_ee_cam": {"tz": (0.085, 0.002)}}`` (a prior
        with its sigma); ``{"value": v, "sigma": s}`` works as the pair. Frame names: those of the setup.

    Returns
    -------
    tuple of ComponentPrior

    Raises
    ------
    InvalidInputError
        Unknown frame name or component, non-finite value, sigma not positive.
    """
    if spec is None:
        return ()
    if not isinstance(spec, Mapping):
        out = tuple(spec)
        if not all(isinstance(p, ComponentPrior) for p in out):
            raise InvalidInputError("prior: expected a mapping {frame name: {component: value}} or ComponentPriors")
        return out
    names = frame_names(setup)
    out_l: list[ComponentPrior] = []
    for name, comps in spec.items():
        if name not in names:
            raise InvalidInputError(f"prior: expected {names[0]} or {names[1]} for {setup}, got {name!r}")
        if not isinstance(comps, Mapping):
            raise InvalidInputError(f"prior.{name}: expected a mapping of {', '.join(COMPONENTS)}, got {comps!r}")
        for comp, v in comps.items():
            if comp not in COMPONENTS:
                raise InvalidInputError(f"prior.{name}: expected a component {', '.join(COMPONENTS)}, got {comp!r}")
            if isinstance(v, Mapping):
                value, sigma = v.get("value"), v.get("sigma")
            elif isinstance(v, (tuple, list)):
                if len(v) != 2:
                    raise InvalidInputError(f"prior.{name}.{comp}: expected (value, sigma), got {v!r}")
                value, sigma = v
            else:
                value, sigma = v, None
            try:
                value = float(value)
                sigma = None if sigma is None else float(sigma)
            except (TypeError, ValueError):
                raise InvalidInputError(f"prior.{name}.{comp}: expected numbers, got {v!r}") from None
            if not np.isfinite(value) or (sigma is not None and not (np.isfinite(sigma) and sigma > 0)):
                raise InvalidInputError(
                    f"prior.{name}.{comp}: expected a finite value and a positive sigma, got {v!r}")
            out_l.append(ComponentPrior(name, "X" if name == names[0] else "Y", COMPONENTS.index(comp), value,
                                        sigma))
    keys = [p.key for p in out_l]
    dup = {k for k in keys if keys.count(k) > 1}
    if dup:
        raise InvalidInputError(f"prior: {sorted(dup)[0]} given twice")
    return tuple(out_l)


@dataclass(frozen=True)
class OneAxisMotion:
    """The common rotation axis of nearly one-axis motion and whether its tilt is more than noise.

    Attributes
    ----------
    axis_X : ndarray, shape (3,)
        Unit rotation axis in X's parent frame (the flange eye-in-hand, the base eye-to-hand).
    axis_Y : ndarray, shape (3,)
        The same axis in Y's parent frame (base / flange): ``R_A_i axis_X``, averaged.
    tilt_rms_deg : float
        RMS tilt of the axis over the views, through the robot, degrees (means removed).
    tilt_F : float
        The tilt statistic (module notes); ``inf`` without noise, 0 when the tilt is round-off.
    tilt_F_crit : float
        Its ``1 - TILT_ALPHA`` quantile.
    axis_spread_deg : float
        The motions' axis spread (``handeyecal.solvers.degeneracy``), degrees.
    """

    axis_X: Array
    axis_Y: Array
    tilt_rms_deg: float
    tilt_F: float
    tilt_F_crit: float
    axis_spread_deg: float

    @property
    def tilt_determines(self) -> bool:
        """True when the axes' tilt is real (not noise): the data determine the direction along the axis."""
        return bool(self.tilt_F > self.tilt_F_crit)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready fields."""
        return {"axis_X": self.axis_X.tolist(), "axis_Y": self.axis_Y.tolist(),
                "tilt_rms_deg": self.tilt_rms_deg, "tilt_F": None if not np.isfinite(self.tilt_F) else self.tilt_F,
                "tilt_F_crit": self.tilt_F_crit, "tilt_alpha": TILT_ALPHA, "axis_spread_deg": self.axis_spread_deg,
                "tilt_determines": self.tilt_determines}


def _common_axis(A: Array, pairs: Array) -> Array:
    """Unit axis (3,) in A's child frame about which the motions ``inv(A_i) A_j`` rotate (largest weight)."""
    Am = motion_form(A, A, pairs)[0]
    # quaternion vector parts v = sin(theta/2) k, sign-free scatter (as handeyecal.solvers.degeneracy)
    from .solvers.degeneracy import _axis_scatter, _quaternions_wxyz

    _, U = _axis_scatter(_quaternions_wxyz(Am), np.ones(Am.shape[0]))
    k = U[:, 0]
    return k * (1.0 if k[np.argmax(np.abs(k))] > 0 else -1.0)


def _axes(A: Array, pairs: Array) -> tuple[Array, Array]:
    kx = _common_axis(A, pairs)
    ky = (A[:, :3, :3] @ kx).mean(axis=0)
    return kx, ky / np.linalg.norm(ky)


def one_axis_closed_form(A: ArrayLike, B: ArrayLike, pairs: ArrayLike,
                         priors: Sequence[ComponentPrior] = ()) -> tuple[Array, Array]:
    """Closed form of ``A_i X = Y B_i`` for motion about (nearly) one axis.

    One linear least-squares system in ``(vec R_X, vec R_Y, t_X / s, t_Y / s)`` (Li, Wang, Wu 2010: the rotation
    rows ``R_A R_X - R_Y R_B = 0`` and the translation rows ``R_A t_X - t_Y - R_Y t_B = -t_A``, lengths divided by
    their RMS ``s``), in which the translations determine the rotation about the axis that the rotation rows
    leave free, plus one row that sets the unobservable combination (``t_X`` along ``k_X`` with ``t_Y`` along
    ``k_Y``) to zero. The rotations are projected onto SO(3) and the translations solved again with them; the
    unobservable combination is then set by the prior that covers it best, if any.

    Parameters
    ----------
    A, B : array_like, shape (N, 4, 4)
        Absolute poses (``handeyecal.formulation.absolute_form``), metres.
    pairs : array_like, shape (P, 2)
        View pairs for the common axis.
    priors : sequence of ComponentPrior

    Returns
    -------
    X, Y : ndarray, shape (4, 4)
    """
    A = np.asarray(A, dtype=np.float64)
    B = np.asarray(B, dtype=np.float64)
    n = A.shape[0]
    kx, ky = _axes(A, np.asarray(pairs))
    RA, tA, RB, tB = A[:, :3, :3], A[:, :3, 3], B[:, :3, :3], B[:, :3, 3]
    s = float(np.sqrt(np.mean(np.sum(np.concatenate([tA, tB]) ** 2, axis=1)))) or 1.0
    I3 = np.eye(3)
    rows = np.zeros((n, 12, 24))
    rhs = np.zeros((n, 12))
    rows[:, :9, :9] = np.einsum("nij,kl->nikjl", RA, I3).reshape(n, 9, 9)  # (R_A (x) I) vec R_X
    rows[:, :9, 9:18] = -np.einsum("ij,nlk->nikjl", I3, RB).reshape(n, 9, 9)  # (I (x) R_B^T) vec R_Y
    rows[:, 9:, 9:18] = -np.einsum("ij,nk->nijk", I3, tB / s).reshape(n, 3, 9)
    rows[:, 9:, 18:21] = RA
    rows[:, 9:, 21:24] = -I3
    rhs[:, 9:] = -tA / s
    gauge = np.zeros(24)
    gauge[18:21], gauge[21:24] = kx, ky
    M = np.concatenate([rows.reshape(-1, 24), np.sqrt(n) * gauge[None]])
    z = np.linalg.lstsq(M, np.concatenate([rhs.ravel(), [0.0]]), rcond=None)[0]
    RX, RY = project_to_so3(np.stack([z[:9].reshape(3, 3), z[9:18].reshape(3, 3)]))
    # translations with the rotations fixed: R_A t_X - t_Y = R_Y t_B - t_A, the gauge row again
    Mt = np.zeros((n, 3, 6))
    Mt[:, :, :3], Mt[:, :, 3:] = RA, -I3
    g6 = np.r_[kx, ky]
    Mt2 = np.concatenate([Mt.reshape(-1, 6), np.sqrt(n) * g6[None]])
    t = np.linalg.lstsq(Mt2, np.concatenate([(tB @ RY.T - tA).ravel(), [0.0]]), rcond=None)[0]
    best = max(priors, key=lambda p: abs(p.direction @ (kx if p.which == "X" else ky)), default=None)
    if best is not None:
        a = best.direction @ (kx if best.which == "X" else ky)
        if abs(a) >= MIN_COVER:
            cur = best.direction @ (t[:3] if best.which == "X" else t[3:])
            t = t + (best.value_m - cur) / a * g6
    return make_transform(RX, t[:3]), make_transform(RY, t[3:])


def analyse_one_axis(A: ArrayLike, B: ArrayLike, X: ArrayLike, Y: ArrayLike, pairs: ArrayLike,
                     axis_spread_deg: float) -> OneAxisMotion:
    """The common axis of nearly one-axis motion and the test of its tilt (module notes).

    Parameters
    ----------
    A, B : array_like, shape (N, 4, 4)
        Absolute poses, ``A_i X = Y B_i``.
    X, Y : array_like, shape (4, 4)
        An estimate (its rotations are used: :func:`one_axis_closed_form`).
    pairs : array_like, shape (P, 2)
    axis_spread_deg : float
        For the record.

    Returns
    -------
    OneAxisMotion
    """
    A = np.asarray(A, dtype=np.float64)
    B = np.asarray(B, dtype=np.float64)
    RX, RY = np.asarray(X)[:3, :3], np.asarray(Y)[:3, :3]
    n = A.shape[0]
    kx, ky = _axes(A, np.asarray(pairs))
    P = np.eye(3) - np.outer(ky, ky)
    a = (A[:, :3, :3] @ kx) @ P  # robot side, Y's parent frame
    b = (RY @ B[:, :3, :3] @ (RX.T @ kx)) @ P.T  # camera side, same frame
    a = a - a.mean(axis=0)
    b = b - b.mean(axis=0)
    tilt = float(np.sqrt(np.mean(np.sum(a**2, axis=1))))
    num = float(np.sum((a + b) ** 2))
    den = float(np.sum((a - b) ** 2))
    if tilt < TILT_FLOOR_RAD:
        F = 0.0
    else:
        F = float("inf") if den <= 1e-30 * max(num, 1e-300) else num / den
    dof = max(2 * (n - 1), 1)
    return OneAxisMotion(kx, ky, float(np.rad2deg(tilt)), F, float(f_ppf(1.0 - TILT_ALPHA, dof, dof)),
                         float(axis_spread_deg))


def covering_prior(priors: Sequence[ComponentPrior], motion: OneAxisMotion) -> ComponentPrior | None:
    """The prior whose axis is closest to the rotation axis (within 60 degrees), or None."""
    best, score = None, MIN_COVER
    for p in priors:
        c = abs(p.direction @ (motion.axis_X if p.which == "X" else motion.axis_Y))
        if c >= score:
            best, score = p, c
    return best


def _fmt(v: Array) -> str:
    return "(" + ", ".join(f"{x + 0.0:.3f}" for x in np.round(v, 3)) + ")"


def undetermined_message(setup: str, motion: OneAxisMotion, why: str) -> str:
    """One line: which component the data do not determine, why, and the config key that supplies it."""
    xn, yn = frame_names(setup)
    comp = COMPONENTS[int(np.argmax(np.abs(motion.axis_X)))]
    return (
        f"the translation of {xn} along the rotation axis {_fmt(motion.axis_X)} in the {parent_frame(xn)} frame "
        f"(together with that of {yn} along {_fmt(motion.axis_Y)} in the {parent_frame(yn)} frame) is not "
        f"determined by motion about one axis (SCARA / 4-axis: {why}); give it with `prior: {{{xn}: {{{comp}_mm: "
        f"<value>}}}}` in the config (or {{value: <mm>, sigma: <mm>}}; calibrate_poses(prior=...) in Python), "
        "e.g. the camera's offset along the flange axis measured once or from CAD, or rotate about a second axis"
    )


def tilt_reason(motion: OneAxisMotion) -> str:
    """Why the tilt does not determine the axis direction, with the figures (how close it was)."""
    if motion.tilt_F == 0.0:
        return f"the rotation axes are parallel to round-off (axis spread {motion.axis_spread_deg:.2g} deg)"
    return (f"the axes' tilt, {motion.tilt_rms_deg:.3g} deg RMS, is not the same through the robot and the camera, "
            f"so pose noise or wrong poses: tilt statistic F = {motion.tilt_F:.2f}, needs > {motion.tilt_F_crit:.2f}")


def require_determined(setup: str, motion: OneAxisMotion, priors: Sequence[ComponentPrior]) -> None:
    """Raise :class:`DegenerateDataError` when the axis direction is neither determined by the data nor covered
    by a prior."""
    if motion.tilt_determines or covering_prior(priors, motion) is not None:
        return
    raise DegenerateDataError(undetermined_message(setup, motion, tilt_reason(motion)),
                              quantity="tilt_F", value=float(motion.tilt_F))


def _component_jacobian(T: Array, axis: Array) -> Array:
    """Derivative (6,) of ``axis . t`` under a left perturbation ``exp((omega, v)) T``: ``(t x axis, axis)``."""
    return np.r_[np.cross(T[:3, 3], axis), axis]


def prior_rows(priors: Sequence[ComponentPrior], X: Array, Y: Array) -> Array:
    """Whitened prior rows (k, 12) over (xi_X, xi_Y)."""
    J = np.zeros((len(priors), 12))
    for j, p in enumerate(priors):
        off = 0 if p.which == "X" else 6
        J[j, off : off + 6] = _component_jacobian(X if p.which == "X" else Y, p.direction) / p.sigma
    return J


def data_sigma(cov: Array, J_prior: Array, row: Array, null: Array | None = None) -> float:
    """Sigma of a linear function ``row`` (12,) of (xi_X, xi_Y) from the data alone (the prior's information
    ``J_prior^T J_prior`` taken out of the inverse covariance); ``inf`` where the data do not determine it.

    ``null`` (12,): a direction of (xi_X, xi_Y) whose information is taken as zero (the translation along the
    axis when the axes' tilt is pose noise: what the linearisation finds there is the noise's, not the data's).
    """
    info = np.linalg.inv(cov) - J_prior.T @ J_prior
    if null is not None:
        Q = np.eye(12) - np.outer(null, null) / (null @ null)
        info = Q @ info @ Q
    info = 0.5 * (info + info.T)
    d = np.sqrt(np.clip(np.diag(info), 1e-300, None))
    ev, V = np.linalg.eigh(info / np.outer(d, d))
    r = row / d
    keep = ev > 1e-9 * ev.max()
    proj = V.T @ r
    if np.any(np.abs(proj[~keep]) > 1e-3 * np.linalg.norm(r)):
        return float("inf")
    return float(np.sqrt(np.sum(proj[keep] ** 2 / ev[keep])))


def component_sources(setup: str, X: Array, Y: Array, cov: Array, priors: Sequence[ComponentPrior] = (),
                      motion: OneAxisMotion | None = None) -> list[dict[str, Any]]:
    """Which translation components of X and Y came from the data and which from the user.

    Parameters
    ----------
    setup : {"eye_in_hand", "eye_to_hand"}
    X, Y : ndarray, shape (4, 4)
        The estimate, metres.
    cov : ndarray, shape (12, 12)
        Its covariance (left tangent of X then Y, rotation first; ``handeyecal.refine.Uncertainty.cov``), with the
        priors' information in it.
    priors : sequence of ComponentPrior
    motion : OneAxisMotion, optional
        For motion about one axis whose tilt is pose noise: the data's sigmas are then computed with no
        information along the axis (:func:`data_sigma`'s ``null``).

    Returns
    -------
    list of dict
        One per component ``tx, ty, tz`` of X then Y (in the parent frame): ``name`` (``"T_ee_cam.tz"``),
        ``frame``, ``value_mm``, ``sigma_mm`` (reported), ``data_sigma_mm`` (from the data alone; None where the
        data do not determine it), ``source`` (``"given"``, ``"prior"`` for a component the user gave, ``"data"``
        otherwise), ``follows`` (``{prior name: d estimate / d prior value}`` for the priors that move the
        component by more than 0.001 mm per mm: a component determined by the data only together with a given
        one follows it with 1).
    """
    J_p = prior_rows(priors, X, Y)
    null = gauge_direction(motion) if motion is not None and not motion.tilt_determines else None
    out = []
    for which, name in zip(("X", "Y"), frame_names(setup), strict=True):
        T = X if which == "X" else Y
        off = 0 if which == "X" else 6
        for ax in range(3):
            row = np.zeros(12)
            row[off : off + 6] = _component_jacobian(T, np.eye(3)[ax])
            key = f"{name}.{COMPONENTS[ax]}"
            mine = [p for p in priors if p.key == key]
            sd = data_sigma(cov, J_p, row, null) if priors else float(np.sqrt(row @ cov @ row))
            follows = {}
            for j, p in enumerate(priors):
                g = float(row @ cov @ J_p[j] / p.sigma)
                if abs(g) > 1e-3:
                    follows[p.key] = g
            out.append({
                "name": key, "frame": parent_frame(name), "value_mm": 1e3 * float(T[ax, 3]),
                "sigma_mm": 1e3 * float(np.sqrt(max(row @ cov @ row, 0.0))),
                "data_sigma_mm": None if not np.isfinite(sd) else 1e3 * sd,
                "source": mine[0].source if mine else "data", "follows": follows,
                "user_value_mm": 1e3 * mine[0].value_m if mine else None,
                "user_sigma_mm": (None if mine[0].sigma_m is None else 1e3 * mine[0].sigma_m) if mine else None,
            })
    return out


def gauge_direction(motion: OneAxisMotion) -> Array:
    """The direction (12,) of (xi_X, xi_Y) that motion about one axis leaves undetermined: X moved along
    ``axis_X`` and Y along ``axis_Y`` (left perturbations, pure translations)."""
    g = np.zeros(12)
    g[3:6], g[9:12] = motion.axis_X, motion.axis_Y
    return g


def gauge_row(motion: OneAxisMotion, X: Array) -> Array:
    """The linear function (12,) of (xi_X, xi_Y): X's translation along the common axis."""
    row = np.zeros(12)
    row[:6] = _component_jacobian(X, motion.axis_X)
    return row

