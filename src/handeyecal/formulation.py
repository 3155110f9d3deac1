"""The hand-eye problem's formulation: setups, their absolute and motion forms, residuals, and the closed forms.

The one place that knows eye-in-hand from eye-to-hand. It turns a setup's measured poses into the solver-level
absolute form ``A_i @ X = Y @ B_i`` (and motions ``A_ij @ X = X @ B_ij``), runs the closed-form solvers, and names
the result by frames. Conventions: ``docs/conventions.md``.

- eye-in-hand: ``A_i = T_base_ee_i``, ``B_i = T_target_cam_i``, ``X = T_ee_cam``, ``Y = T_base_target``;
- eye-to-hand: ``A_i = T_ee_base_i``, ``B_i = T_target_cam_i``, ``X = T_base_cam``, ``Y = T_ee_target``.

Per-view residuals are the discrepancy ``D_i = inv(Y @ B_i) @ (A_i @ X)`` between the camera pose predicted through
the robot and through the target. In both setups it is a camera-frame transform (``T_cam_cam'``); its rotation
angle (degrees) and translation length (millimetres) are reported.

Layering: this module depends on :mod:`handeyecal.se3` and :mod:`handeyecal.solvers` only. The refinement
(:mod:`handeyecal.refine`) builds on it, and :mod:`handeyecal.problem` (``calibrate_poses``, whose default is the
refinement) on both, so the dependency runs one way: ``problem -> refine -> formulation``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .errors import DegenerateDataError, InvalidInputError
from .se3 import (
    as_transforms,
    invert,
    make_transform,
    project_to_so3,
    relative_motions,
    rotation_angle,
    transform_fields,
)

Array = NDArray[np.float64]

__all__ = [
    "AUTO_CANDIDATES",
    "SETUPS",
    "HandEyeResult",
    "absolute_form",
    "calibrate_closed_form",
    "chordal_mean",
    "frame_names",
    "motion_form",
    "view_residuals",
]

SETUPS = ("eye_in_hand", "eye_to_hand")

#: Closed forms tried by ``method="auto"``, each a different formulation, so one failing on the data does not
#: decide the answer.
AUTO_CANDIDATES = ("park", "daniilidis", "horaud", "tsai", "shah", "linear")


def _check_setup(setup: str) -> str:
    if setup not in SETUPS:
        raise InvalidInputError(f"setup: expected 'eye_in_hand' or 'eye_to_hand', got {setup!r}")
    return setup


def frame_names(setup: str) -> tuple[str, str]:
    """Frame names ``(X_name, Y_name)`` of a setup: ``("T_ee_cam", "T_base_target")`` or
    ``("T_base_cam", "T_ee_target")``."""
    return ("T_ee_cam", "T_base_target") if _check_setup(setup) == "eye_in_hand" else ("T_base_cam", "T_ee_target")


def absolute_form(setup: str, T_base_ee: Array, T_cam_target: Array) -> tuple[Array, Array]:
    """Absolute poses ``(A, B)``, each (N, 4, 4), with ``A_i @ X = Y @ B_i`` for the setup (see module doc)."""
    _check_setup(setup)
    A = T_base_ee if setup == "eye_in_hand" else invert(T_base_ee)
    return A, invert(T_cam_target)


def motion_form(A: Array, B: Array, pairs: ArrayLike) -> tuple[Array, Array]:
    """Motions ``A_ij = inv(A_i) @ A_j`` and ``B_ij = inv(B_i) @ B_j`` (P, 4, 4) for pairs (P, 2)."""
    return relative_motions(A, pairs), relative_motions(B, pairs)


def view_residuals(A: Array, B: Array, X: Array, Y: Array) -> tuple[Array, Array]:
    """Per-view discrepancy of ``A_i X = Y B_i``: rotation (deg) and translation (input length unit), each (N,).

    The discrepancy ``D_i = inv(Y @ B_i) @ (A_i @ X)`` is the camera pose through the robot seen from the camera
    pose through the target (a camera-frame transform in both setups).
    """
    D = invert(Y @ B) @ (A @ X)
    return np.rad2deg(rotation_angle(D[:, :3, :3])), np.linalg.norm(D[:, :3, 3], axis=1)


def chordal_mean(T: Array) -> Array:
    """Chordal L2 mean of transforms (N, 4, 4): the mean rotation matrix projected onto SO(3), the mean translation."""
    return make_transform(project_to_so3(T[:, :3, :3].mean(axis=0)), T[:, :3, 3].mean(axis=0))


@dataclass(frozen=True)
class HandEyeResult:
    """Result of a hand-eye calibration, with fields named by frames (``docs/conventions.md``).

    Attributes
    ----------
    setup : {"eye_in_hand", "eye_to_hand"}
    X : ndarray, shape (4, 4)
        The hand-eye transform: ``T_ee_cam`` (eye-in-hand) or ``T_base_cam`` (eye-to-hand). Metres.
    Y : ndarray, shape (4, 4)
        The other fixed transform: ``T_base_target`` (eye-in-hand) or ``T_ee_target`` (eye-to-hand). Metres.
    method : str
        The solver that produced X and Y.
    residual_rotation_deg, residual_translation_mm : ndarray, shape (N,)
        Per-view discrepancy of the camera pose predicted through the robot and through the target.
    candidates : dict
        For ``method="auto"`` and ``"closed_form"``: each closed form tried and its RMS residuals,
        ``{name: (rot_deg, trans_mm)}``.
    uncertainty : handeyecal.refine.Uncertainty or None
        Covariance of X and Y from the maximum-likelihood refinement (``method="auto"``); None for a closed form.
    refinement : dict
        What the refinement found: estimated noise scales, the closed form it started from, excluded views with
        the evidence (empty for a closed form).
    """

    setup: str
    X: Array
    Y: Array
    method: str
    residual_rotation_deg: Array
    residual_translation_mm: Array
    candidates: dict[str, tuple[float, float]] = field(default_factory=dict)
    uncertainty: Any = None
    refinement: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for name in ("X", "Y", "residual_rotation_deg", "residual_translation_mm"):
            a = np.array(getattr(self, name), dtype=np.float64)
            a.setflags(write=False)
            object.__setattr__(self, name, a)

    # frame-named views of X and Y ------------------------------------------------------------------------------
    @property
    def X_name(self) -> str:
        """``"T_ee_cam"`` or ``"T_base_cam"``."""
        return frame_names(self.setup)[0]

    @property
    def Y_name(self) -> str:
        """``"T_base_target"`` or ``"T_ee_target"``."""
        return frame_names(self.setup)[1]

    def _named(self, name: str) -> Array:
        if name == self.X_name:
            return self.X
        if name == self.Y_name:
            return self.Y
        raise AttributeError(
            f"{name} is not a result of an {self.setup} calibration; it has {self.X_name} and {self.Y_name}"
        )

    @property
    def T_ee_cam(self) -> Array:
        """Camera pose in the flange frame (eye-in-hand only)."""
        return self._named("T_ee_cam")

    @property
    def T_base_target(self) -> Array:
        """Target pose in the robot base (eye-in-hand only)."""
        return self._named("T_base_target")

    @property
    def T_base_cam(self) -> Array:
        """Camera pose in the robot base (eye-to-hand only)."""
        return self._named("T_base_cam")

    @property
    def T_ee_target(self) -> Array:
        """Target pose in the flange frame (eye-to-hand only)."""
        return self._named("T_ee_target")

    @property
    def n_views(self) -> int:
        """Number of views used."""
        return int(self.residual_rotation_deg.shape[0])

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dictionary (``hand_eye`` and ``other`` with matrix, quaternion_wxyz, translation_m,
        rotation_vector_rad; residuals in deg and mm)."""
        return {
            "setup": self.setup,
            "method": self.method,
            "hand_eye": {"name": self.X_name, **transform_fields(self.X)},
            "other": {"name": self.Y_name, **transform_fields(self.Y)},
            "residual_rotation_deg": self.residual_rotation_deg.tolist(),
            "residual_translation_mm": self.residual_translation_mm.tolist(),
            "candidates": {
                k: {"rms_rotation_deg": v[0], "rms_translation_mm": v[1]} for k, v in self.candidates.items()
            },
            "uncertainty": None if self.uncertainty is None else self.uncertainty.to_dict(),
            "refinement": self.refinement,
        }


def _solve_closed_form(method: str, A: Array, B: Array, pairs: Array) -> tuple[Array, Array]:
    from .solvers import AXXB_METHODS, AXYB_METHODS, solve_axxb, solve_axyb

    if method in AXYB_METHODS:
        return solve_axyb(A, B, method=method)
    if method in AXXB_METHODS:
        Am, Bm = motion_form(A, B, pairs)
        X = solve_axxb(Am, Bm, method=method)
        # Y from every view: Y_i = A_i X inv(B_i), averaged on SE(3).
        return X, chordal_mean(A @ X @ invert(B))
    raise InvalidInputError(
        f"method: expected 'auto' or one of {', '.join((*AXXB_METHODS, *AXYB_METHODS))}, got {method!r}"
    )


def calibrate_closed_form(
    T_base_ee: ArrayLike,
    T_cam_target: ArrayLike,
    setup: str = "eye_in_hand",
    method: str = "closed_form",
    *,
    pairing: str = "auto",
    rng: np.random.Generator | int | None = 0,
) -> HandEyeResult:
    """Hand-eye calibration from pose pairs by a closed form (``calibrate_poses`` for every method but "auto").

    Parameters
    ----------
    T_base_ee : array_like, shape (N, 4, 4)
        Flange poses in the robot base, metres (see ``docs/conventions.md``).
    T_cam_target : array_like, shape (N, 4, 4)
        Target poses in the camera frame, metres.
    setup : {"eye_in_hand", "eye_to_hand"}
    method : str
        ``"closed_form"`` (default; the best of :data:`AUTO_CANDIDATES` by their per-view residuals, rotation and
        translation each normalised by the median over all candidates, so neither unit dominates) or a solver
        name (see :func:`handeyecal.problem.calibrate_poses`).
    pairing : {"auto", "all", "informative", "consecutive"}
    rng : numpy.random.Generator or int or None

    Returns
    -------
    HandEyeResult
        With ``candidates`` for ``"closed_form"``.

    Raises
    ------
    InvalidInputError, DegenerateDataError
        As :func:`handeyecal.problem.calibrate_poses`.
    """
    from .solvers.degeneracy import check_motions, require_solvable
    from .solvers.pairing import make_pairs

    _check_setup(setup)
    E = as_transforms(T_base_ee, "T_base_ee")
    C = as_transforms(T_cam_target, "T_cam_target")
    if E.shape[0] != C.shape[0]:
        raise InvalidInputError(
            f"T_base_ee has {E.shape[0]} poses but T_cam_target has {C.shape[0]}; expected one of each per view"
        )
    if E.shape[0] < 3:
        raise DegenerateDataError(
            f"only {E.shape[0]} views; need at least 3 views with rotations about two different axes",
            quantity="n_views",
            value=float(E.shape[0]),
        )
    A, B = absolute_form(setup, E, C)
    pairs = make_pairs(A, strategy=pairing, rng=rng)
    Am, Bm = motion_form(A, B, pairs)
    require_solvable(check_motions(Am, Bm))

    if method != "closed_form":
        X, Y = _solve_closed_form(method, A, B, pairs)
        r, t = view_residuals(A, B, X, Y)
        return HandEyeResult(setup, X, Y, method, r, t * 1e3)

    solutions: dict[str, tuple[Array, Array, Array, Array]] = {}
    for name in AUTO_CANDIDATES:
        try:
            X, Y = _solve_closed_form(name, A, B, pairs)
        except DegenerateDataError:
            continue
        if not (np.isfinite(X).all() and np.isfinite(Y).all()):
            continue
        r, t = view_residuals(A, B, X, Y)
        solutions[name] = (X, Y, r, t)
    if not solutions:
        raise DegenerateDataError("no closed-form solver could solve these poses; see the solver errors above")
    rot_scale = np.median(np.concatenate([s[2] for s in solutions.values()])) + 1e-12
    trans_scale = np.median(np.concatenate([s[3] for s in solutions.values()])) + 1e-15
    costs = {k: float(np.mean((s[2] / rot_scale) ** 2 + (s[3] / trans_scale) ** 2)) for k, s in solutions.items()}
    best = min(costs, key=lambda k: (costs[k], AUTO_CANDIDATES.index(k)))
    X, Y, r, t = solutions[best]
    candidates = {
        k: (float(np.sqrt(np.mean(s[2] ** 2))), float(np.sqrt(np.mean(s[3] ** 2)) * 1e3)) for k, s in solutions.items()
    }
    return HandEyeResult(setup, X, Y, best, r, t * 1e3, candidates)
