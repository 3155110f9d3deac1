"""Pose planning: flange poses that minimise the predicted error of the hand-eye transform X.

``handeyecal plan CONFIG --views N --out poses.csv`` and its ``--next`` mode (``docs/conventions.md`` for frames):

1. **Candidates.** Look-at views around the target (the simulator's sampling,
   :func:`handeyecal.simulate.poses.look_at`): the camera centre at a distance within the focus range
   (``distance_m``) from the target's centre, on the cap of directions within ``max_tilt_deg`` of the target's
   normal, aimed at a point of the target, rolled about the optical axis. A candidate is kept when the whole
   target (every point and the corners of its printed extent) projects inside the image with ``margin_px``, its
   line of sight to the target centre is within ``max_tilt_deg`` of the target normal (not too oblique), its
   distance is within the focus range, its smallest feature spans ``min_feature_px`` and the flange pose is in the
   workspace (a box of flange positions and a cone of flange z axes) when one is given. An arm with fewer than 6
   joints (the SCARA, :data:`handeyecal.kinematics.SCARA`) reaches almost none of the look-at views: its
   candidates are drawn in joint space instead (uniform within the limits, kept when they meet the same checks).
2. **Information.** Each candidate's Fisher information on (X, Y) in the maximum-likelihood model the refinement
   fits (:func:`handeyecal.refine.view_information`: corner pixels with noise ``sigma_px``, the flange pose's
   error a per-view nuisance with the robot noise, marginalised). Information adds over views.
3. **Selection.** Greedy: add the candidate that most improves the criterion on X alone (Y marginalised: the
   Schur complement of its block), ``D`` (maximise ``log det`` of X's information: the volume of its error
   ellipsoid) or ``A`` (minimise the summed variances of X's rotation and origin, deg² and mm²), among candidates at
   least ``min_separation_deg`` *or* ``min_separation_mm`` from every pose already chosen, then swap passes that
   replace a chosen pose by a candidate while the criterion improves. Reachability is checked when a candidate
   is about to be chosen: with an arm (``robot``), inverse kinematics within its joint limits and away from the
   wrist singularity (:func:`handeyecal.simulate.robot.solve_configurations`). The chosen poses are ordered
   for a short tour (nearest neighbour, in joint space with an arm).
4. **Prediction.** The one-sigma of X per axis is the square root of the diagonal of the Cramér-Rao bound
   ``inv(sum_i I_i)`` (X's 6x6 block): of its rotation (deg, left tangent, ``docs/conventions.md``) and of its
   origin (mm, :func:`origin_jacobian`), as ``result.json`` quotes X's uncertainty.

Values the user gives (``prior:``, :class:`handeyecal.lowdof.ComponentPrior`) add their information to the
views'. When every rotation is about one axis (a SCARA), no pose determines X's translation along it: the
selection still ranks poses (with the weak selection prior), the prediction gives the other components (the
missing direction removed) and NaN for that one, and :attr:`Plan.undetermined` says which component it is and
which ``prior:`` key supplies it.

Next best pose (``--next``; the information-gain choice of the next view, as in Yang, Rebello and Waslander,
2023): the information of the views already taken is computed the same way from their detected corners (gross
outliers left out) at the refinement's estimates of X, Y, the flange poses and the noise, and the one candidate
that lowers the criterion most is proposed, with the predicted one-sigma now and after it. When it
would improve neither the rotation nor the translation one-sigma (root-sum-square over the axes) by more than
:data:`STOP_FRACTION`, more poses stop helping: the error left is then dominated by what no number of views
averages out (the robot's kinematic errors, the intrinsics, the target's flatness and size), not by noise.

The math here never imports OpenCV.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from .camera import CameraModel
from .errors import DegenerateDataError, InvalidInputError
from .kinematics import DHRobot
from .lowdof import SIGMA_LIMIT_M, ComponentPrior, prior_rows
from .problem import SETUPS, frame_names
from .se3 import invert, rotation_distance, transform_points
from .targets import TAG_TYPES, TargetSpec

if TYPE_CHECKING:
    import argparse

    from .io.config import CalibrationConfig, PlanConfig
    from .io.poses import PoseSpec

Array = NDArray[np.float64]

__all__ = [
    "CRITERIA",
    "STOP_FRACTION",
    "NextPose",
    "Plan",
    "PlanSetup",
    "Workspace",
    "candidate_views",
    "next_best_pose",
    "origin_jacobian",
    "plan_poses",
    "predicted_covariance",
    "predicted_sigma",
    "prior_information",
    "sigma_curve",
    "view_checks",
    "views_information",
]

#: Selection criteria: D-optimal (log det of X's information) or A-optimal (summed variances, deg² and mm²).
CRITERIA = ("D", "A")
#: ``--next`` says more poses stop helping when the best pose improves the predicted one-sigma of X (rotation and
#: translation, each the root-sum-square over the axes) by less than this fraction.
STOP_FRACTION = 0.05
#: Weak prior on (X, Y) used only to rank the first few views of a plan, before the information has full rank:
#: one-sigma 0.5 rad and 0.5 m per axis.
_SELECTION_PRIOR = np.eye(12) / 0.5**2
_DEG = 180.0 / np.pi


@dataclass(frozen=True)
class Workspace:
    """Where the flange may go when no arm model is given.

    Parameters
    ----------
    lo, hi : ndarray, shape (3,)
        Corners of the box of flange positions in the robot base, metres.
    cone_axis : ndarray, shape (3,)
        Unit direction (base frame) the flange z axis may deviate from.
    cone_deg : float
        Largest angle between the flange z axis and ``cone_axis``, degrees.
    """

    lo: Array
    hi: Array
    cone_axis: Array
    cone_deg: float

    def __post_init__(self) -> None:
        lo, hi = np.asarray(self.lo, float).reshape(3), np.asarray(self.hi, float).reshape(3)
        if not np.all(hi > lo):
            raise InvalidInputError(f"workspace: expected max > min on every axis, got min {lo} and max {hi}")
        axis = np.asarray(self.cone_axis, float).reshape(3)
        if not np.linalg.norm(axis) > 0:
            raise InvalidInputError("workspace: the orientation cone's axis is zero")
        object.__setattr__(self, "lo", lo)
        object.__setattr__(self, "hi", hi)
        object.__setattr__(self, "cone_axis", axis / np.linalg.norm(axis))

    def contains(self, T_base_ee: Array) -> NDArray[np.bool_]:
        """Which flange poses (N, 4, 4) are in the box and the cone, shape (N,)."""
        p = T_base_ee[:, :3, 3]
        in_box = np.all((p >= self.lo) & (p <= self.hi), axis=1)
        cos = T_base_ee[:, :3, 2] @ self.cone_axis
        return in_box & (cos >= np.cos(np.deg2rad(self.cone_deg)))


@dataclass(frozen=True)
class PlanSetup:
    """Everything the planner needs: the rough setup, its constraints and noise.

    Parameters
    ----------
    setup : {"eye_in_hand", "eye_to_hand"}
    camera : CameraModel
        Intrinsics (known or a guess).
    target : TargetSpec
    X, Y : ndarray, shape (4, 4)
        Approximate hand-eye transform and the other unknown (``T_ee_cam``, ``T_base_target`` eye-in-hand;
        ``T_base_cam``, ``T_ee_target`` eye-to-hand), metres.
    robot : DHRobot, optional
        The arm: candidates must be reachable by inverse kinematics within its joint limits.
    workspace : Workspace, optional
        Without an arm: the box of flange positions and the cone of flange orientations.
    distance_m : (float, float)
        Focus range: camera-to-target-centre distance, metres.
    max_tilt_deg : float
        Largest angle between the target normal and the line of sight to its centre, degrees.
    min_separation_deg, min_separation_mm : float
        Two poses closer than both (flange rotation, degrees; flange position, mm) are nearly equal.
    sigma_px : float
        Corner noise per image axis, pixels.
    sigma_robot : (float, float)
        Flange pose noise per axis (rotation rad, translation m).
    criterion : {"D", "A"}
    margin_px : float
        Distance the target must keep from the image border, pixels.
    min_feature_px : float
        Smallest projected feature (square side, tag half-side), pixels.
    n_candidates : int
        Look-at views sampled.
    q_start : ndarray, shape (J,), optional
        A joint configuration near which the arm's solutions are sought (its elbow and wrist signs are kept).
    priors : tuple of ComponentPrior
        The user's values for translation components of X or Y (the config's ``prior:`` block,
        :class:`handeyecal.lowdof.ComponentPrior`): their information is added to the views'. A robot whose every
        rotation is about one axis (a SCARA) cannot determine the translation along it; a prior on it makes the
        prediction complete.
    view_filter : callable, optional
        An extra view constraint: takes target poses ``T_cam_target`` (N, 4, 4) and returns which are acceptable
        (N,) bool (the simulator passes its renderer's own checks, so that every planned view renders and detects).
    """

    setup: str
    camera: CameraModel
    target: TargetSpec
    X: Array
    Y: Array
    robot: DHRobot | None = None
    workspace: Workspace | None = None
    distance_m: tuple[float, float] = (0.3, 0.7)
    max_tilt_deg: float = 40.0
    min_separation_deg: float = 5.0
    min_separation_mm: float = 20.0
    sigma_px: float = 0.3
    sigma_robot: tuple[float, float] = (float(np.deg2rad(0.02)), 0.15e-3)
    criterion: str = "D"
    margin_px: float = 10.0
    min_feature_px: float = 8.0
    n_candidates: int = 600
    q_start: Array | None = None
    priors: tuple[ComponentPrior, ...] = ()
    view_filter: Callable[[Array], NDArray[np.bool_]] | None = None

    def __post_init__(self) -> None:
        if self.setup not in SETUPS:
            raise InvalidInputError(f"setup: expected one of {', '.join(SETUPS)}, got {self.setup!r}")
        if self.criterion not in CRITERIA:
            raise InvalidInputError(f"criterion: expected D or A, got {self.criterion!r}")
        lo, hi = self.distance_m
        if not 0 < lo < hi:
            raise InvalidInputError(f"distance_m: expected 0 < near < far, got {self.distance_m}")
        if not 0 < self.max_tilt_deg < 90:
            raise InvalidInputError(f"max_tilt_deg: expected between 0 and 90 degrees, got {self.max_tilt_deg}")
        if not (self.sigma_px > 0 and min(self.sigma_robot) >= 0):
            raise InvalidInputError("sigma_px must be positive and the robot noise non-negative")

    @property
    def X_name(self) -> str:
        """Frame name of X (``T_ee_cam`` or ``T_base_cam``)."""
        return frame_names(self.setup)[0]


@dataclass(frozen=True)
class Plan:
    """Planned flange poses and their predicted error.

    Attributes
    ----------
    T_base_ee : ndarray, shape (N, 4, 4)
        The flange poses, metres, in the order to visit them.
    T_cam_target : ndarray, shape (N, 4, 4)
        The target pose each gives (from the approximate X and Y).
    q : ndarray, shape (N, J) or None
        Joint angles reaching them (radians), with an arm model.
    info : ndarray, shape (N, 12, 12)
        Each pose's Fisher information on (X, Y).
    sigma_rotation_deg, sigma_translation_mm : ndarray, shape (3,)
        Predicted one-sigma of X's rotation and origin per axis of its parent frame.
    curve : list of (int, float, float)
        ``(n, rotation_deg, translation_mm)``: the predicted one-sigma (root-sum-square over the axes) with the
        first n poses, for n from 3 on (NaN while X is not determined).
    n_candidates : int
        Candidates that passed the view constraints.
    undetermined : str
        Empty when the poses determine every component of X (with the priors); else which translation no pose of
        this robot determines and the config key that supplies it (its one-sigma is NaN).
    """

    T_base_ee: Array
    T_cam_target: Array
    q: Array | None
    info: Array
    sigma_rotation_deg: Array
    sigma_translation_mm: Array
    curve: list[tuple[int, float, float]] = field(default_factory=list)
    n_candidates: int = 0
    undetermined: str = ""

    @property
    def n_views(self) -> int:
        """Number of poses N."""
        return int(self.T_base_ee.shape[0])


@dataclass(frozen=True)
class NextPose:
    """The next best pose for a partial dataset.

    Attributes
    ----------
    T_base_ee : ndarray, shape (4, 4)
        The proposed flange pose, metres.
    q : ndarray, shape (J,) or None
        Joint angles reaching it, radians.
    sigma_now, sigma_after : (ndarray (3,), ndarray (3,))
        Predicted one-sigma of X per axis (rotation deg, translation mm) with the views taken, and with the
        proposed one added.
    improvement : (float, float)
        ``1 - after / now`` of the rotation and translation one-sigma (root-sum-square over the axes).
    stop : bool
        Both improvements are below :data:`STOP_FRACTION`.
    message : str
        What to tell the user.
    """

    T_base_ee: Array
    q: Array | None
    sigma_now: tuple[Array, Array]
    sigma_after: tuple[Array, Array]
    improvement: tuple[float, float]
    stop: bool
    message: str


# ----------------------------------------------------------------------------------------------------------------
# view constraints
# ----------------------------------------------------------------------------------------------------------------
def _target_center(target: TargetSpec) -> Array:
    x0, y0, x1, y1 = target.extent()
    return np.array([(x0 + x1) / 2, (y0 + y1) / 2, 0.0])


def _outline(target: TargetSpec) -> Array:
    """The target's points and the corners of its printed extent, (P + 4, 3), target frame, metres."""
    x0, y0, x1, y1 = target.extent()
    corners = np.array([[x0, y0, 0.0], [x1, y0, 0.0], [x1, y1, 0.0], [x0, y1, 0.0]])
    return np.vstack([target.object_points(), corners])


def _feature_px(target: TargetSpec, uv: Array) -> float:
    """Smallest projected feature: the distance between neighbouring grid points, or half a tag's side."""
    if target.type in TAG_TYPES:
        quads = uv.reshape(-1, 4, 2)
        return float(np.linalg.norm(quads - np.roll(quads, 1, axis=1), axis=-1).min() / 2.0)
    cols = int(target.cols) - (1 if target.type == "charuco" else 0)
    if target.type == "circles" and target.asymmetric:
        d = np.linalg.norm(uv[:, None] - uv[None], axis=-1)
        return float(np.min(d + np.eye(len(uv)) * 1e9))
    grid = uv.reshape(-1, cols, 2)
    dx = np.linalg.norm(np.diff(grid, axis=1), axis=-1).min() if cols > 1 else np.inf
    dy = np.linalg.norm(np.diff(grid, axis=0), axis=-1).min() if grid.shape[0] > 1 else np.inf
    return float(min(dx, dy))


def view_checks(ps: PlanSetup, T_cam_target: Array) -> dict[str, Array]:
    """The view constraints of target poses.

    Parameters
    ----------
    ps : PlanSetup
    T_cam_target : ndarray, shape (N, 4, 4)
        Target poses in the camera frame, metres.

    Returns
    -------
    dict
        ``in_view`` (N,) bool: every target point and the corners of its printed extent in front of the camera and
        inside the image by ``margin_px``; ``tilt_deg`` (N,): the angle between the target normal and the line of
        sight to the target's centre; ``distance_m`` (N,): camera to target centre; ``feature_px`` (N,); and
        ``ok`` (N,) bool: all constraints met.
    """
    T = np.asarray(T_cam_target, float).reshape(-1, 4, 4)
    cam = ps.camera
    pts = _outline(ps.target)
    p = np.einsum("nij,pj->npi", T[:, :3, :3], pts) + T[:, None, :3, 3]
    uv = cam.project(p)
    m = ps.margin_px
    in_view = (np.all(p[..., 2] > 0, axis=1) & np.all(np.isfinite(uv), axis=(1, 2))
               & np.all((uv[..., 0] >= m) & (uv[..., 0] <= cam.width - 1 - m), axis=1)
               & np.all((uv[..., 1] >= m) & (uv[..., 1] <= cam.height - 1 - m), axis=1))
    c = transform_points(T, _target_center(ps.target)[None])[:, 0]
    dist = np.linalg.norm(c, axis=1)
    normal = T[:, :3, 2]
    tilt = np.degrees(np.arccos(np.clip(np.abs(np.einsum("ni,ni->n", normal, c)) / dist, 0.0, 1.0)))
    facing = np.einsum("ni,ni->n", normal, T[:, :3, 3]) > 0  # the printed face (z into the board) towards us
    n_pts = ps.target.object_points().shape[0]
    feat = np.array([_feature_px(ps.target, uv[k, :n_pts]) if in_view[k] else 0.0 for k in range(T.shape[0])])
    ok = (in_view & facing & (tilt <= ps.max_tilt_deg) & (dist >= ps.distance_m[0]) & (dist <= ps.distance_m[1])
          & (feat >= ps.min_feature_px))
    return {"in_view": in_view, "tilt_deg": tilt, "distance_m": dist, "feature_px": feat, "ok": ok}


# ----------------------------------------------------------------------------------------------------------------
# candidates
# ----------------------------------------------------------------------------------------------------------------
def _flange_poses(ps: PlanSetup, T_cam_target: Array) -> Array:
    """``T_base_ee`` that gives each target pose, from the approximate X and Y."""
    if ps.setup == "eye_in_hand":  # T_base_ee X T_cam_target = Y
        return ps.Y @ invert(T_cam_target) @ invert(ps.X)
    return ps.X @ T_cam_target @ invert(ps.Y)  # T_base_ee Y = X T_cam_target


def _sample_views(ps: PlanSetup, rng: np.random.Generator, n: int) -> Array:
    """``n`` look-at target poses ``T_cam_target`` within the distance and tilt limits (before the checks)."""
    from .simulate.poses import look_at

    c = _target_center(ps.target)
    x0, y0, x1, y1 = ps.target.extent()
    tilts = np.deg2rad(ps.max_tilt_deg) * np.sqrt(rng.uniform(0.0, 1.0, n))
    az = rng.uniform(0.0, 2 * np.pi, n)
    dists = rng.uniform(*ps.distance_m, n)
    rolls = rng.uniform(-np.pi, np.pi, n)
    aims = c + np.column_stack([rng.uniform(-0.25, 0.25, n) * (x1 - x0), rng.uniform(-0.25, 0.25, n) * (y1 - y0),
                                np.zeros(n)])
    out = np.empty((n, 4, 4))
    for i in range(n):
        d = np.array([np.sin(tilts[i]) * np.cos(az[i]), np.sin(tilts[i]) * np.sin(az[i]), np.cos(tilts[i])])
        eye = c - dists[i] * d  # the camera on the side the printed face looks to (-z)
        out[i] = invert(look_at(eye, aims[i], np.array([0.0, -1.0, 0.0]), roll=float(rolls[i])))
    return out


@dataclass
class _Candidates:
    T_base_ee: Array
    T_cam_target: Array
    info: Array
    reach: NDArray[np.int8]  # 1 reachable, 0 unknown, -1 not
    q: Array | None


def candidate_views(ps: PlanSetup, rng: np.random.Generator | int | None = 0) -> tuple[Array, Array, Array]:
    """Candidate views that meet the view and workspace constraints (reachability by an arm is checked later).

    Returns
    -------
    T_base_ee : ndarray, shape (C, 4, 4)
    T_cam_target : ndarray, shape (C, 4, 4)
    info : ndarray, shape (C, 12, 12)
        Each candidate's information on (X, Y) (:func:`views_information`).
    """
    E, C, info, _ = _candidate_views(ps, np.random.default_rng(rng))
    return E, C, info


def _target_poses(ps: PlanSetup, T_base_ee: Array) -> Array:
    """``T_cam_target`` each flange pose gives, from the approximate X and Y."""
    if ps.setup == "eye_in_hand":
        return invert(ps.X) @ invert(T_base_ee) @ ps.Y
    return invert(ps.X) @ T_base_ee @ ps.Y


def _joint_space_views(ps: PlanSetup, rng: np.random.Generator) -> tuple[Array, Array, Array]:
    """Candidates of an arm with fewer than 6 joints (a SCARA reaches only flange rotations about the vertical, so
    look-at views are almost never reachable): joint values uniform within the limits, kept when the view meets
    the constraints, until ``n_candidates`` are found or 50 batches of 20 ``n_candidates`` are drawn."""
    arm = ps.robot
    assert arm is not None
    lo = np.array([lim[0] for lim in arm.joint_limits])
    hi = np.array([lim[1] for lim in arm.joint_limits])
    Es, Cs, qs, n = [], [], [], 0
    for _ in range(50):
        q = rng.uniform(lo, hi, (20 * ps.n_candidates, lo.size))
        E = arm.fk(q)
        C = _target_poses(ps, E)
        keep = _acceptable(ps, C)
        Es.append(E[keep])
        Cs.append(C[keep])
        qs.append(q[keep])
        n += int(keep.sum())
        if n >= ps.n_candidates:
            break
    return (np.concatenate(Es)[: ps.n_candidates], np.concatenate(Cs)[: ps.n_candidates],
            np.concatenate(qs)[: ps.n_candidates])


def _acceptable(ps: PlanSetup, C: Array) -> NDArray[np.bool_]:
    keep = view_checks(ps, C)["ok"]
    if ps.view_filter is not None and keep.any():
        keep[keep] &= np.asarray(ps.view_filter(C[keep]), bool)
    return keep


def _candidate_views(ps: PlanSetup, rng: np.random.Generator) -> tuple[Array, Array, Array, Array | None]:
    """:func:`candidate_views`, plus the joint values of candidates sampled in joint space (else None)."""
    q = None
    if ps.robot is not None and ps.robot.n_joints < 6:
        E, C, q = _joint_space_views(ps, rng)
    else:
        C = _sample_views(ps, rng, ps.n_candidates)
        keep = _acceptable(ps, C)
        E = _flange_poses(ps, C)
        if ps.workspace is not None:
            keep &= ps.workspace.contains(E)
        C, E = C[keep], E[keep]
    if C.shape[0] == 0:
        raise DegenerateDataError(
            f"plan: none of {ps.n_candidates} sampled views meets the constraints (whole target in the image with "
            f"{ps.margin_px:g} px margin, tilt <= {ps.max_tilt_deg:g} deg, distance {ps.distance_m[0]:g}-"
            f"{ps.distance_m[1]:g} m, features >= {ps.min_feature_px:g} px"
            + (", flange in the workspace box and cone" if ps.workspace is not None else "")
            + (f", reachable by the {ps.robot.name} (sampled in joint space)" if q is not None else "")
            + "); widen the distance range or the tilt, or check the approximate X and Y"
        )
    return E, C, views_information(ps, E, C), q


def views_information(ps: PlanSetup, T_base_ee: Array, T_cam_target: Array) -> Array:
    """Fisher information on (X, Y) of views that see every target point, shape (N, 12, 12).

    The corners are the projections of the target's points at ``T_cam_target``; the model is
    :func:`handeyecal.refine.view_information` with ``ps.sigma_px`` and ``ps.sigma_robot``.
    """
    from .refine import CornerObservations, view_information

    P = ps.target.object_points()
    n = T_cam_target.shape[0]
    uv = ps.camera.project(np.einsum("nij,pj->npi", T_cam_target[:, :3, :3], P) + T_cam_target[:, None, :3, 3])
    obs = CornerObservations(np.repeat(np.arange(n), P.shape[0]), np.tile(P, (n, 1)), uv.reshape(-1, 2))
    robot = ps.sigma_robot if min(ps.sigma_robot) > 0 else None
    return view_information(obs, T_base_ee, ps.camera, ps.setup, ps.X, ps.Y, ps.sigma_px, robot)


# ----------------------------------------------------------------------------------------------------------------
# criteria
# ----------------------------------------------------------------------------------------------------------------
def _x_information(info: Array) -> Array:
    """Information on X alone, Y marginalised (Schur complement), (..., 6, 6)."""
    A, B, D = info[..., :6, :6], info[..., :6, 6:], info[..., 6:, 6:]
    S = A - B @ np.linalg.solve(D, np.swapaxes(B, -1, -2))
    return 0.5 * (S + np.swapaxes(S, -1, -2))


def origin_jacobian(X: Array) -> Array:
    """``J`` (6, 6) taking X's left-tangent error ``(omega, v)`` to ``(omega, dt)``, ``dt`` the error of X's origin
    ``t`` (metres): ``dt = v + omega x t`` to first order, so ``J = [[I, 0], [-skew(t), I]]``. The one-sigma of
    X's translation the library quotes is that of ``dt`` (``Uncertainty.sigma_X_translation_mm``)."""
    t = np.asarray(X, float)[:3, 3]
    J = np.eye(6)
    J[3:, :3] = -np.array([[0.0, -t[2], t[1]], [t[2], 0.0, -t[0]], [-t[1], t[0], 0.0]])
    return J


def _score(info: Array, criterion: str, X: Array) -> Array:
    """Criterion of total informations (..., 12, 12): larger is better."""
    S = _x_information(info)
    if criterion == "D":  # det J = 1: the same for the tangent and the origin error
        sign, logdet = np.linalg.slogdet(S)
        return np.where(sign > 0, logdet, -np.inf)
    w = np.r_[[_DEG] * 3, [1e3] * 3]  # variances in deg² and mm²
    J = origin_jacobian(X)
    cov = J @ np.linalg.inv(S) @ J.T
    return -np.einsum("...ii->...", cov * np.outer(w, w))


def prior_information(ps: PlanSetup) -> Array:
    """Information (12, 12) on (X, Y) of the user's component priors (``ps.priors``; zero without)."""
    if not ps.priors:
        return np.zeros((12, 12))
    J = prior_rows(ps.priors, ps.X, ps.Y)
    return J.T @ J


def _scales(S: Array) -> Array:
    """Square roots of the diagonal, floored at 1e-6 of the largest (a direction without information has 0)."""
    g = np.diag(S)
    return np.sqrt(np.maximum(g, 1e-12 * max(float(g.max()), 1e-300)))


def _axis_gauge(S: Array) -> Array | None:
    """The one direction (6,) of X's left tangent that ``S`` (X's information; rad, m) does not determine, when it
    is a pure translation (one-axis motion: a SCARA); None when every direction is determined. Not determined, as
    in :mod:`handeyecal.lowdof`: a one-sigma above :data:`handeyecal.lowdof.SIGMA_LIMIT_M` (1 m, or 1 rad) along
    it. Raises when the deficiency is anything else."""
    ev, V = np.linalg.eigh(0.5 * (S + S.T))
    null = ev < 1.0 / SIGMA_LIMIT_M**2
    if not null.any():
        return None
    if null.sum() == 1:
        v = V[:, 0]
        if np.linalg.norm(v[:3]) < 1e-3:
            v = np.r_[0.0, 0.0, 0.0, v[3:]]
            return v / np.linalg.norm(v)
    raise DegenerateDataError("the views do not determine X (their information is singular)")


def undetermined_note(ps: PlanSetup, info_total: Array) -> str:
    """What the poses leave undetermined (empty when nothing): for one-axis motion the translation of X along
    the axis, with the config key that supplies it (``handeyecal.lowdof``)."""
    S = _x_information(np.asarray(info_total, float) + prior_information(ps))
    v = _axis_gauge(S)
    if v is None:
        return ""
    k = v[3:] / np.linalg.norm(v[3:])
    names = frame_names(ps.setup)
    axis = int(np.argmax(np.abs(k)))
    comp = ("tx", "ty", "tz")[axis]
    robot = ps.robot.name if ps.robot is not None else "the robot"
    return (f"the translation of {names[0]} along the rotation axis (direction {_fmt3(k, 3)} of its parent frame, "
            f"about {names[0]}.{comp}) is not determined by any poses of {robot} (every rotation is about one "
            f"axis); its one-sigma is NaN: give it in the config, prior: {{{names[0]}: {{{comp}_mm: <value>}}}} "
            f"(or Y's, {names[1]}, along the axis), measured or from CAD")


def predicted_covariance(info_total: Array, X: Array) -> Array:
    """Cramér-Rao covariance (6, 6) of X's error ``(omega, dt)``: its rotation (left tangent, rad) and its origin
    (m, :func:`origin_jacobian`), from a total information on (X, Y) (12, 12) of full rank."""
    J = origin_jacobian(X)
    return J @ np.linalg.inv(_x_information(np.asarray(info_total, float))) @ J.T


def predicted_sigma(info_total: Array, X: Array, *, allow_axis: bool = False) -> tuple[Array, Array]:
    """One-sigma of X per axis from a total information on (X, Y) (12, 12).

    Parameters
    ----------
    info_total : ndarray, shape (12, 12)
        Information on (X, Y), left tangent (rotation first).
    X : ndarray, shape (4, 4)
        The hand-eye transform (its origin enters the translation error, :func:`origin_jacobian`).
    allow_axis : bool
        When the information misses only X's translation along one direction (every rotation about one axis, a
        SCARA without a prior on it): the other components' one-sigma (the missing direction removed), NaN for
        the components along it, instead of raising.

    Returns
    -------
    rotation_deg : ndarray, shape (3,)
        One-sigma of X's rotation about each axis of its parent frame, degrees.
    translation_mm : ndarray, shape (3,)
        One-sigma of X's origin along each axis of its parent frame, millimetres.

    Raises
    ------
    DegenerateDataError
        The information does not determine X (fewer than 3 well-spread views).
    """
    S = _x_information(np.asarray(info_total, float))
    v = _axis_gauge(S) if allow_axis else None
    if v is None:
        d = _scales(S)
        ev = np.linalg.eigvalsh(S / np.outer(d, d))
        if not ev[0] > 1e-12 * ev[-1]:
            raise DegenerateDataError("the views do not determine X (their information is singular)")
        var = np.diag(predicted_covariance(info_total, X))
        return np.sqrt(var[:3]) * _DEG, np.sqrt(var[3:]) * 1e3
    # the covariance with the missing direction (a pure translation, which the origin Jacobian leaves alone)
    # taken out: the pseudo-inverse on its complement
    Q = np.eye(6) - np.outer(v, v)
    cov = Q @ np.linalg.pinv(Q @ S @ Q, rcond=1e-12, hermitian=True) @ Q
    J = origin_jacobian(X)
    var = np.diag(J @ cov @ J.T)
    t = np.sqrt(var[3:]) * 1e3
    t[np.abs(v[3:]) > 1e-3] = np.nan
    return np.sqrt(var[:3]) * _DEG, t


def _rss(s: tuple[Array, Array]) -> tuple[float, float]:
    """Root-sum-square over the axes (NaN components, undetermined ones, left out; NaN when all are)."""
    def one(v: Array) -> float:
        return float(np.sqrt(np.nansum(v**2))) if np.isfinite(v).any() else float("nan")

    return one(s[0]), one(s[1])


def sigma_curve(info: Array, X: Array, start: int = 3, *, extra: Array | None = None,
                allow_axis: bool = False) -> list[tuple[int, float, float]]:
    """Predicted one-sigma of X (root-sum-square over the axes: deg, mm) with the first n views, n = start..N.

    Parameters
    ----------
    info : ndarray, shape (N, 12, 12)
        Each view's information, in order.
    X : ndarray, shape (4, 4)
        The hand-eye transform (:func:`predicted_sigma`).
    extra : ndarray, shape (12, 12), optional
        Information added to every partial sum (the priors').
    allow_axis : bool
        As :func:`predicted_sigma` (the root-sum-square then over the determined components).
    """
    out = []
    cum = np.cumsum(info, axis=0) + (0.0 if extra is None else extra)
    for n in range(start, info.shape[0] + 1):
        try:
            r, t = _rss(predicted_sigma(cum[n - 1], X, allow_axis=allow_axis))
        except DegenerateDataError:
            r, t = float("nan"), float("nan")
        out.append((n, r, t))
    return out


# ----------------------------------------------------------------------------------------------------------------
# selection
# ----------------------------------------------------------------------------------------------------------------
def _far_enough(ps: PlanSetup, E_cand: Array, E_sel: Array) -> NDArray[np.bool_]:
    """Candidates (C, 4, 4) that differ from every pose of ``E_sel`` (K, 4, 4) by the separation, shape (C,)."""
    if E_sel.shape[0] == 0:
        return np.ones(E_cand.shape[0], bool)
    rot = np.degrees(rotation_distance(E_cand[:, None, :3, :3], E_sel[None, :, :3, :3]))
    trans = np.linalg.norm(E_cand[:, None, :3, 3] - E_sel[None, :, :3, 3], axis=-1) * 1e3
    near = (rot < ps.min_separation_deg) & (trans < ps.min_separation_mm)
    return ~near.any(axis=1)


def _reachable(ps: PlanSetup, cand: _Candidates, k: int, rng: np.random.Generator) -> bool:
    if ps.robot is None:
        return True
    if cand.reach[k] == 0:
        from .simulate.robot import solve_configurations

        views = solve_configurations(ps.robot, cand.T_base_ee[k][None], ps.q_start, rng=rng)
        cand.reach[k] = 1 if views.ok[0] else -1
        assert cand.q is not None
        cand.q[k] = views.q[0]
    return bool(cand.reach[k] == 1)


def _best(ps: PlanSetup, cand: _Candidates, base: Array, eligible: NDArray[np.bool_], rng: np.random.Generator,
          floor: float = -np.inf) -> int | None:
    """The eligible reachable candidate whose information added to ``base`` scores best (above ``floor``)."""
    idx = np.flatnonzero(eligible & (cand.reach >= 0))
    if idx.size == 0:
        return None
    scores = _score(base + cand.info[idx], ps.criterion, ps.X)
    for j in np.argsort(-scores):
        if not scores[j] > floor:
            return None
        if _reachable(ps, cand, int(idx[j]), rng):
            return int(idx[j])
    return None


def _select(ps: PlanSetup, cand: _Candidates, n: int, rng: np.random.Generator, info_fixed: Array,
            E_fixed: Array, swap_passes: int = 2) -> list[int]:
    """Greedy selection of ``n`` candidates (on top of fixed views), then swap passes."""
    C = cand.T_base_ee.shape[0]
    chosen: list[int] = []
    total = info_fixed + _SELECTION_PRIOR + prior_information(ps)
    for _ in range(n):
        eligible = np.ones(C, bool)
        eligible[chosen] = False
        eligible &= _far_enough(ps, cand.T_base_ee, np.concatenate([E_fixed, cand.T_base_ee[chosen]]))
        k = _best(ps, cand, total, eligible, rng)
        if k is None:
            break
        chosen.append(k)
        total = total + cand.info[k]
    for _ in range(swap_passes):
        improved = False
        for pos in range(len(chosen)):
            others = chosen[:pos] + chosen[pos + 1:]
            base = total - cand.info[chosen[pos]]
            current = float(_score(total, ps.criterion, ps.X))
            eligible = np.ones(C, bool)
            eligible[chosen] = False
            eligible &= _far_enough(ps, cand.T_base_ee, np.concatenate([E_fixed, cand.T_base_ee[others]]))
            k = _best(ps, cand, base, eligible, rng, floor=current + 1e-9 * max(1.0, abs(current)))
            if k is not None:
                chosen[pos] = k
                total = base + cand.info[k]
                improved = True
        if not improved:
            break
    return chosen


def _visit_order(E: Array, q: Array | None) -> list[int]:
    """Nearest-neighbour tour from the first pose (joint distance with an arm, else flange rotation + position)."""
    n = E.shape[0]
    if q is not None:
        D = np.abs(q[:, None, :] - q[None, :, :]).max(axis=-1)
    else:
        D = rotation_distance(E[:, None, :3, :3], E[None, :, :3, :3]) + np.linalg.norm(
            E[:, None, :3, 3] - E[None, :, :3, 3], axis=-1) / 0.3
    order, left = [0], set(range(1, n))
    while left:
        nxt = min(left, key=lambda j: D[order[-1], j])
        order.append(nxt)
        left.remove(nxt)
    return order


def _candidates(ps: PlanSetup, rng: np.random.Generator) -> tuple[PlanSetup, _Candidates, int]:
    """The candidates, and the setup with a nominal arm configuration when none was given."""
    E, C, info, q_joint = _candidate_views(ps, rng)
    if q_joint is not None:  # sampled in joint space: every candidate is reachable
        return ps, _Candidates(E, C, info, np.ones(E.shape[0], np.int8), q_joint), int(E.shape[0])
    q = None if ps.robot is None else np.zeros((E.shape[0], ps.robot.n_joints))
    if ps.robot is not None and ps.q_start is None:
        from .simulate.dataset import _nominal_configuration

        ps = replace(ps, q_start=_nominal_configuration(ps.robot, E[0], rng))
    return ps, _Candidates(E, C, info, np.zeros(E.shape[0], np.int8), q), int(E.shape[0])


def plan_poses(ps: PlanSetup, n_views: int, *, rng: np.random.Generator | int | None = 0) -> Plan:
    """Propose ``n_views`` flange poses that minimise the predicted error of X (module docstring).

    Parameters
    ----------
    ps : PlanSetup
    n_views : int
        Number of poses, at least 3.
    rng : numpy.random.Generator or int or None
        Seed of the candidate sampling and of the inverse kinematics' restarts.

    Returns
    -------
    Plan

    Raises
    ------
    DegenerateDataError
        Fewer than ``n_views`` candidates meet every constraint and the separation (the message says how many).
    """
    if n_views < 3:
        raise InvalidInputError(f"plan: expected at least 3 views, got {n_views}")
    rng = np.random.default_rng(rng)
    ps, cand, n_cand = _candidates(ps, rng)
    chosen = _select(ps, cand, n_views, rng, np.zeros((12, 12)), np.zeros((0, 4, 4)))
    if len(chosen) < n_views:
        raise DegenerateDataError(
            f"plan: only {len(chosen)} of {n_views} poses meet every constraint"
            + (" and are reachable by the arm" if ps.robot is not None else "")
            + f" at least {ps.min_separation_deg:g} deg or {ps.min_separation_mm:g} mm apart ({n_cand} candidate "
            "views in the image); widen the distance range or the tilt, lower the separation or plan fewer poses"
        )
    q = None if cand.q is None else cand.q[chosen]
    order = _visit_order(cand.T_base_ee[chosen], q)
    chosen = [chosen[k] for k in order]
    info = cand.info[chosen]
    extra = prior_information(ps)
    sig = predicted_sigma(info.sum(axis=0) + extra, ps.X, allow_axis=True)
    return Plan(T_base_ee=cand.T_base_ee[chosen], T_cam_target=cand.T_cam_target[chosen],
                q=None if cand.q is None else cand.q[chosen], info=info, sigma_rotation_deg=sig[0],
                sigma_translation_mm=sig[1], curve=sigma_curve(info, ps.X, extra=extra, allow_axis=True),
                n_candidates=n_cand, undetermined=undetermined_note(ps, info.sum(axis=0)))


def next_best_pose(ps: PlanSetup, info_taken: Array, T_base_ee_taken: Array, *,
                   rng: np.random.Generator | int | None = 0) -> NextPose:
    """The one pose that lowers the predicted error of X most, given the views taken so far.

    Parameters
    ----------
    ps : PlanSetup
        With X and Y the current estimates and the noise the data showed.
    info_taken : ndarray, shape (12, 12)
        Total information on (X, Y) of the views taken (:func:`handeyecal.refine.view_information` summed).
    T_base_ee_taken : ndarray, shape (K, 4, 4)
        Their flange poses (the new pose keeps the separation from them).
    rng : numpy.random.Generator or int or None

    Returns
    -------
    NextPose
    """
    rng = np.random.default_rng(rng)
    ps, cand, n_cand = _candidates(ps, rng)
    E_taken = np.asarray(T_base_ee_taken, float).reshape(-1, 4, 4)
    chosen = _select(ps, cand, 1, rng, np.asarray(info_taken, float), E_taken, swap_passes=0)
    if not chosen:
        raise DegenerateDataError(
            f"plan --next: no candidate view ({n_cand} in the image) meets every constraint"
            + (", is reachable" if ps.robot is not None else "")
            + f" and is at least {ps.min_separation_deg:g} deg or {ps.min_separation_mm:g} mm from the poses taken"
        )
    k = chosen[0]
    extra = prior_information(ps)
    now = predicted_sigma(np.asarray(info_taken, float) + extra, ps.X, allow_axis=True)
    after = predicted_sigma(np.asarray(info_taken, float) + cand.info[k] + extra, ps.X, allow_axis=True)
    (r0, t0), (r1, t1) = _rss(now), _rss(after)
    imp = (1.0 - r1 / r0, 1.0 - t1 / t0)
    stop = max(imp) < STOP_FRACTION
    text = (f"predicted one-sigma of {ps.X_name} (root-sum-square over the axes): now {r0:.4f} deg, {t0:.3f} mm; "
            f"with the proposed pose {r1:.4f} deg, {t1:.3f} mm ({100 * imp[0]:.1f} % and {100 * imp[1]:.1f} % "
            "better)")
    if stop:
        text += (f". More poses stop helping: the best one improves neither by {100 * STOP_FRACTION:.0f} %; the "
                 "error left is dominated by systematic errors (robot kinematics, intrinsics, the target's size and "
                 "flatness), which more views do not average out")
    return NextPose(T_base_ee=cand.T_base_ee[k], q=None if cand.q is None else cand.q[k].copy(), sigma_now=now,
                    sigma_after=after, improvement=imp, stop=stop, message=text)


# ----------------------------------------------------------------------------------------------------------------
# from a config, from data, to files
# ----------------------------------------------------------------------------------------------------------------
def plan_setup(pc: PlanConfig, X: Array | None = None, Y: Array | None = None, **overrides: object) -> PlanSetup:
    """A :class:`PlanSetup` from a :class:`handeyecal.io.config.PlanConfig` (X and Y from it unless given)."""
    opts: dict[str, object] = {"setup": pc.setup, "camera": pc.camera, "target": pc.target,
                  "X": pc.X if X is None else X, "Y": pc.Y if Y is None else Y, "priors": tuple(pc.priors),
                  **pc.options}
    if opts.get("workspace") is not None:
        opts["workspace"] = Workspace(*opts["workspace"])
    opts.update(overrides)
    return PlanSetup(**opts)  # type: ignore[arg-type]


@dataclass(frozen=True)
class TakenViews:
    """What the views taken so far say, for the next best pose (``plan --next``).

    Attributes
    ----------
    X, Y : ndarray, shape (4, 4)
        The maximum-likelihood estimates, metres.
    T_base_ee : ndarray, shape (K, 4, 4)
        The recorded flange poses of the K views used.
    info : ndarray, shape (K, 12, 12)
        Each used view's Fisher information on (X, Y) from its detected corners, at the estimates.
    sigma_px : float
    sigma_robot : (float, float)
        The noise the refinement estimated (rad, m).
    camera : CameraModel
    n_views : int
        Views in the dataset (used or not).
    """

    X: Array
    Y: Array
    T_base_ee: Array
    info: Array
    sigma_px: float
    sigma_robot: tuple[float, float]
    camera: CameraModel
    n_views: int


def taken_views(config: CalibrationConfig, *, cache_dir: str | None = None, progress: bool = False,
                workers: int | None = None) -> TakenViews:
    """Detect, pose and refine the views of a (partial) dataset config: the pipeline's load, detect, target pose,
    solve and refine steps (:func:`handeyecal.pipeline.image_views`, :func:`handeyecal.pipeline.refine_views`);
    ``cache_dir`` keeps the detections.

    Raises
    ------
    DataError
        Fewer than 3 usable views (the estimate and its information need them).
    """
    from .diagnose.coverage import refinement_information
    from .errors import DataError
    from .io.config import load_pose_tables
    from .pipeline import _observations, image_views, refine_views

    if config.target_poses is not None:
        from .errors import ConfigError

        raise ConfigError("plan --next: needs the images of the views taken (the corners give their information); "
                          "this config has target_poses instead")
    robot, _ = load_pose_tables(config)
    camera, _, _, detections, poses = image_views(config, robot.T, cache_dir, progress, workers)
    idx = [i for i, p in enumerate(poses) if p.ok]
    if len(idx) < 3:
        raise DataError(f"plan --next: only {len(idx)} of {len(poses)} views are usable; take at least 3 first "
                        "(plan them with 'handeyecal plan CONFIG --views N')")
    E = robot.T[idx]
    C = np.stack([poses[i].T_cam_target for i in idx])
    dets = [detections[i] for i in idx]
    res = refine_views(config, E, C, camera, dets)
    info = refinement_information(res, _observations(config, dets), camera, config.setup)
    return TakenViews(X=res.X, Y=res.Y, T_base_ee=E, info=info, sigma_px=float(res.sigma_px),
                      sigma_robot=(float(res.sigma_robot_rotation_rad), float(res.sigma_robot_translation_m)),
                      camera=res.camera if res.camera is not None else camera, n_views=len(poses))


def _fmt3(v: Array, digits: int) -> str:
    return " ".join(f"{x:.{digits}f}" for x in v)


def _nulls(v: Array) -> list[float | None]:
    """JSON-ready: NaN (undetermined) as null."""
    return [float(x) if np.isfinite(x) else None for x in v]


def plan_header(ps: PlanSetup, n: int, sigma: tuple[Array, Array], layout: PoseSpec, when: str = "",
                undetermined: str = "") -> list[str]:
    """The comment lines that open a planned pose file: what the poses are and their predicted error (and,
    ``undetermined``, what no pose of the robot determines, :func:`undetermined_note`)."""
    spec = layout
    units = f"{spec.length_unit or 'm'}, {spec.angle_unit or 'rad'}"
    r, t = _rss(sigma)
    robot = (f"{ps.robot.name} within its joint limits" if ps.robot is not None
             else "the workspace box and orientation cone")
    given = "".join(f"; {p.key} = {p.value_m * 1e3:.3f} mm {p.source} (prior: block)" for p in ps.priors)
    lines = [
        f"handeyecal plan: {n} flange pose{'s' if n != 1 else ''} T_base_ee (the flange in the robot base), "
        f"{ps.setup}, format {spec.preset or spec.format}, {units}",
        f"predicted one-sigma of X = {ps.X_name}{when}: rotation {_fmt3(sigma[0], 4)} deg (rss {r:.4f}), translation "
        f"{_fmt3(sigma[1], 3)} mm (rss {t:.3f}) per axis (rotation and origin, in the frame of its parent)",
        f"model: corners {ps.sigma_px:.3g} px, robot {np.rad2deg(ps.sigma_robot[0]):.3g} deg / "
        f"{ps.sigma_robot[1] * 1e3:.3g} mm per axis; {ps.criterion}-optimal; target in view with {ps.margin_px:g} px "
        f"margin, tilt <= {ps.max_tilt_deg:g} deg, distance {ps.distance_m[0]:g}-{ps.distance_m[1]:g} m, "
        f"poses >= {ps.min_separation_deg:g} deg or {ps.min_separation_mm:g} mm apart, reachable by {robot}"
        + given,
    ]
    if undetermined:
        lines.append(f"not determined: {undetermined}")
    return lines


_FORMAT_LAYOUTS = {
    "matrix": {"format": "matrix"},
    "xyz_quat": {"format": "xyz_quat", "quaternion_order": "wxyz"},
    "xyz_rotvec": {"format": "xyz_rotvec"},
    "xyz_euler": {"format": "xyz_euler", "euler": "xyz", "angle_unit": "deg"},
}


def _layout(pc: PlanConfig, out: str, fmt: str | None) -> PoseSpec:
    from .errors import UsageError
    from .io.poses import PRESETS, PoseSpec

    if fmt is None:
        block = pc.layout
    elif fmt in PRESETS:
        block = {"preset": fmt}
    elif fmt in _FORMAT_LAYOUTS:
        block = _FORMAT_LAYOUTS[fmt]
    else:
        raise UsageError(f"--format: expected a preset ({', '.join(PRESETS)}) or a format "
                         f"({', '.join(_FORMAT_LAYOUTS)}), got {fmt!r}")
    spec = PoseSpec.layout_from_config(block, out, "robot_poses")
    from .io.poses import pose_file_suffix, pose_text

    pose_text(np.eye(4)[None], spec, suffix=pose_file_suffix(out, spec))  # an unwritable layout fails before planning
    return spec


def run_plan(args: argparse.Namespace) -> int:
    """``handeyecal plan``: plan N poses, or the next best one (``--next``); returns the exit code."""
    import json
    from pathlib import Path

    from .errors import UsageError
    from .io.atomic import atomic_write_text
    from .io.config import load_plan_config
    from .io.poses import write_poses

    a = args
    if a.next == (a.views is not None):
        raise UsageError("plan: give exactly one of --views N (plan N poses) or --next (the next best pose)")
    if a.views is not None and a.views < 3:
        raise UsageError(f"--views: expected at least 3 poses (X and Y need three views), got {a.views}")
    out = Path(a.out)
    if not out.parent.is_dir():
        raise UsageError(f"--out: folder {out.parent} does not exist")
    pc = load_plan_config(a.config, with_data=a.next)
    spec = _layout(pc, str(out), a.format)
    if out.is_dir() and not spec.one_per_file:
        raise UsageError(f"--out: {out} is a folder; the robot_poses layout is one file ('file:'), give its name")
    say = (lambda text: None) if a.quiet else print
    sidecar = out.with_name(out.name + ".plan.json")
    if not a.next:
        ps = plan_setup(pc)
        plan = plan_poses(ps, int(a.views), rng=a.seed)
        sigma = (plan.sigma_rotation_deg, plan.sigma_translation_mm)
        header = plan_header(ps, plan.n_views, sigma, spec, undetermined=plan.undetermined)
        detail = {"what": "handeyecal plan", "setup": ps.setup, "X_name": ps.X_name, "n_views": plan.n_views,
                  "criterion": ps.criterion, "n_candidates": plan.n_candidates,
                  "predicted_sigma": {"rotation_deg": _nulls(sigma[0]), "translation_mm": _nulls(sigma[1])},
                  "undetermined": plan.undetermined or None,
                  "priors": [{"component": p.key, "value_mm": p.value_m * 1e3, "source": p.source,
                              "sigma_mm": None if p.sigma_m is None else p.sigma_m * 1e3} for p in ps.priors],
                  "predicted_sigma_by_n": [{"n": n, "rotation_deg": r, "translation_mm": t} for n, r, t in plan.curve],
                  "T_base_ee": plan.T_base_ee.tolist(), "joints_rad": None if plan.q is None else plan.q.tolist()}
        written = write_poses(out, plan.T_base_ee, spec, header)
        atomic_write_text(sidecar, json.dumps(detail, indent=1) + "\n")
        for line in header:
            say(line)
        say(f"wrote {out}{'' if len(written) == 1 else f'/ ({len(written)} files)'} ({plan.n_views} poses) and "
            f"{sidecar.name}")
        return 0
    taken = taken_views(pc.data, cache_dir=a.cache, progress=not a.quiet)
    ps = plan_setup(pc, taken.X, taken.Y, sigma_px=taken.sigma_px, sigma_robot=taken.sigma_robot,
                    camera=taken.camera)
    nxt = next_best_pose(ps, taken.info.sum(axis=0), taken.T_base_ee, rng=a.seed)
    header = plan_header(ps, 1, nxt.sigma_after, spec, " with the views taken and this pose")
    header.append(f"next best pose after {taken.info.shape[0]} usable views: {nxt.message}")
    detail = {"what": "handeyecal plan --next", "setup": ps.setup, "X_name": ps.X_name,
              "n_views_taken": int(taken.info.shape[0]), "stop": nxt.stop, "stop_fraction": STOP_FRACTION,
              "improvement": {"rotation": nxt.improvement[0], "translation": nxt.improvement[1]},
              "predicted_sigma_now": {"rotation_deg": _nulls(nxt.sigma_now[0]),
                                      "translation_mm": _nulls(nxt.sigma_now[1])},
              "predicted_sigma_after": {"rotation_deg": _nulls(nxt.sigma_after[0]),
                                        "translation_mm": _nulls(nxt.sigma_after[1])},
              "message": nxt.message, "T_base_ee": nxt.T_base_ee.tolist(),
              "joints_rad": None if nxt.q is None else nxt.q.tolist()}
    write_poses(out, nxt.T_base_ee[None], spec, header)
    atomic_write_text(sidecar, json.dumps(detail, indent=1) + "\n")
    say(nxt.message)
    say(f"wrote {out} (1 pose) and {sidecar.name}")
    return 0
