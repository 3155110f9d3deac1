"""The hand-eye problem: the one place that knows eye-in-hand from eye-to-hand.

It turns a setup's measured poses into the solver-level absolute form ``A_i @ X = Y @ B_i`` (and motions
``A_ij @ X = X @ B_ij``), runs the solvers, and names the result by frames. Conventions: ``docs/conventions.md``.

- eye-in-hand: ``A_i = T_base_ee_i``, ``B_i = T_target_cam_i``, ``X = T_ee_cam``, ``Y = T_base_target``;
- eye-to-hand: ``A_i = T_ee_base_i``, ``B_i = T_target_cam_i``, ``X = T_base_cam``, ``Y = T_ee_target``.

Per-view residuals are the discrepancy ``D_i = inv(Y @ B_i) @ (A_i @ X)`` between the camera pose predicted through
the robot and through the target. In both setups it is a camera-frame transform (``T_cam_cam'``); its rotation
angle (degrees) and translation length (millimetres) are reported.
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
    "SETUPS",
    "HandEyeResult",
    "absolute_form",
    "calibrate_poses",
    "frame_names",
    "motion_form",
    "view_residuals",
]

SETUPS = ("eye_in_hand", "eye_to_hand")

#: Closed forms tried by ``method="auto"``, each a different formulation, so one failing on the data does not
#: decide the answer.
AUTO_CANDIDATES = ("park", "daniilidis", "horaud", "tsai", "shah", "linear")


#: Significance level of the refinement's per-view test (a view whose robot pose disagrees with its image is
#: excluded). The tests assume the model is exact; on the public real datasets, whose robots and intrinsics carry
#: small systematic errors, the refinement's default 1e-3 excluded 3 of 8 good ViSP views and 3 of 12 Franka views
#: (moving the result 0.7 deg away from the published ones); at 1e-9 (chi-square 6 dof > 55) all good views stay
#: in, while a wrongly recorded pose (degrees, centimetres) still scores in the thousands.
VIEW_TEST_ALPHA = 1e-9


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


def calibrate_poses(
    T_base_ee: ArrayLike,
    T_cam_target: ArrayLike,
    setup: str = "eye_in_hand",
    method: str = "auto",
    *,
    pairing: str = "auto",
    rng: np.random.Generator | int | None = 0,
    joints: ArrayLike | None = None,
    robot: Any = None,
    cov_cam: ArrayLike | None = None,
    kinematics: Any = "offsets",
) -> HandEyeResult:
    """Hand-eye calibration from pose pairs.

    Parameters
    ----------
    T_base_ee : array_like, shape (N, 4, 4)
        Flange poses in the robot base, metres (see ``docs/conventions.md``).
    T_cam_target : array_like, shape (N, 4, 4)
        Target poses in the camera frame, metres.
    setup : {"eye_in_hand", "eye_to_hand"}
    method : str
        ``"auto"`` or a solver name: AX=XB ``"tsai"``, ``"park"``, ``"horaud"``, ``"andreff"``, ``"daniilidis"``,
        ``"chou"``; AX=YB ``"shah"``, ``"li"``, ``"dornaika"``, ``"linear"``. ``"closed_form"`` runs several closed
        forms and keeps the one whose per-view residuals are smallest (rotation and translation each normalised by
        the median over all candidates, so neither unit dominates). ``"auto"`` (default) is the maximum-likelihood
        estimate: RANSAC over views and the best closed form on its inliers as the start, then AX=YB on SE(3)
        with the robot and camera noise modelled and estimated from the data, views that do not fit excluded
        (:func:`handeyecal.refine.refine_poses`); the result then carries its ``uncertainty``.
    pairing : {"auto", "all", "informative", "consecutive"}
        How views are paired into motions for the AX=XB solvers (``handeyecal.solvers.pairing.make_pairs``).
        ``"auto"`` (default) takes every pair while there are at most 2000 (up to 63 views), as OpenCV does, and
        about 2000 informative pairs (large rotations about spread axes) beyond, O(N): on 20 simulated views a
        4N-pair subset cost 10-30 % in rotation error against all pairs; at 150 views 2000 informative pairs are
        within a few per cent of all 11175.
    rng : numpy.random.Generator or int or None
        Randomness of the pairing; fixed by default so that results are reproducible.
    joints, robot : optional
        With ``method="auto"``: the views' joint angles (N, J), radians, and the arm (a
        :class:`handeyecal.kinematics.DHRobot` or a built-in name); the refinement then estimates the arm's joint
        zero offsets too (:func:`handeyecal.refine.refine_poses`), and the residuals are those of the corrected
        flange poses.
    cov_cam : array_like, shape (N, 6, 6), optional
        With ``method="auto"``: each target pose's covariance, left tangent of ``T_cam_target``
        (:func:`handeyecal.refine.refine_poses`); one common variance factor of them is estimated, and the robot
        noise with it.
    kinematics : {"offsets", "dh"} or KinematicOptions
        With ``joints``: which kinematic errors the refinement estimates (``refine_poses``).

    Returns
    -------
    HandEyeResult

    Raises
    ------
    InvalidInputError
        Bad shapes, non-finite values, invalid rotations, unequal counts, unknown setup or method.
    DegenerateDataError
        Fewer than 3 poses, no rotation, or rotations about a single axis; the message gives the measured figure.

    Examples
    --------
    >>> import handeyecal
    >>> from handeyecal.simulate import simulate_poses
    >>> ds = simulate_poses("eye_in_hand", 12, rng=0)
    >>> res = handeyecal.calibrate_poses(ds.T_base_ee, ds.T_cam_target, setup="eye_in_hand")
    >>> bool(abs(res.T_ee_cam - ds.scene.X).max() < 1e-9)
    True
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

    if method not in ("auto", "closed_form"):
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
    if method == "closed_form":
        return HandEyeResult(setup, X, Y, best, r, t * 1e3, candidates)

    from .refine import refine_poses

    ref = refine_poses(E, C, setup, ransac=True, rng=rng, alpha=VIEW_TEST_ALPHA, joints=joints, robot=robot,
                       cov_cam=cov_cam, kinematics=kinematics)
    if ref.joint_offsets is not None:
        A, B = absolute_form(setup, ref.kinematic_flange_poses(E, np.asarray(joints, dtype=np.float64)), C)
    r, t = view_residuals(A, B, ref.X, ref.Y)
    return HandEyeResult(setup, ref.X, ref.Y, "ml_poses", r, t * 1e3, candidates, ref.uncertainty,
                         refinement_summary(ref, best))


def _finite_or_none(x: float) -> float | None:
    """A float for JSON, or None where it is not defined (NaN)."""
    return float(x) if np.isfinite(x) else None


def refinement_summary(ref: Any, start: str) -> dict[str, Any]:
    """JSON-ready account of a :class:`handeyecal.refine.RefinementResult`: noise estimates, excluded views, and
    the arm's joint offsets when they were estimated (``kinematics``).

    Noise scales that the model did not determine (for example the robot's, at the pose level without camera
    covariances) are None.
    """
    views = ref.views
    out = {
        "start": start,
        "noise": {
            "sigma_px": _finite_or_none(ref.sigma_px),
            "sigma_robot_rotation_deg": _finite_or_none(ref.sigma_robot_rotation_deg),
            "sigma_robot_translation_mm": _finite_or_none(ref.sigma_robot_translation_mm),
            "estimated": {k: bool(v) for k, v in ref.noise_estimated.items()},
        },
        "reprojection_rms_px": _finite_or_none(ref.reprojection_rms_px),
        "excluded_views": [int(i) for i in views.excluded],
        "excluded_reasons": [views.reason[i] for i in views.excluded],
        "view_weights": [float(w) for w in views.weight],
        "converged": bool(ref.converged),
        "elapsed_s": float(ref.elapsed_s),
    }
    extra = getattr(ref, "extra", None) or {}
    if "cam_variance_factor" in extra:  # pose level with the target poses' covariances given
        out["camera_noise"] = {"model": "given covariances",
                               "variance_factor": float(extra["cam_variance_factor"])}
    elif "sigma_cam_rotation_deg" in extra:  # pose level, camera noise per axis estimated
        out["camera_noise"] = {"model": "estimated per camera axis", "components": extra["camera_components"],
                               "sigma_rotation_deg": np.asarray(extra["sigma_cam_rotation_deg"]).tolist(),
                               "sigma_translation_mm": np.asarray(extra["sigma_cam_translation_mm"]).tolist()}
    if getattr(ref, "joint_offsets", None) is not None:  # the arm and its estimated kinematic errors
        est = np.isfinite(ref.joint_offsets_sigma)
        out["kinematics"] = {
            "robot": ref.robot.name,
            "dh": ref.robot.to_dict(),
            "joints_estimated": [int(j) + 1 for j in np.flatnonzero(est)],
            "joint_offsets_deg": np.rad2deg(ref.joint_offsets).tolist(),
            "joint_offsets_sigma_deg": [float(np.rad2deg(v)) if np.isfinite(v) else None
                                        for v in ref.joint_offsets_sigma],
            "tool": ref.tool.tolist(),
        }
        kcal = getattr(ref, "kinematics", None)
        if kcal is not None:  # every estimated DH parameter, the held ones and why
            out["kinematics"].update(kcal.to_dict())
    return out
