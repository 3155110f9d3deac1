"""Maximum-likelihood hand-eye refinement on corner reprojection error, with the robot poses' error modelled.

Model (frames and tangent conventions in ``docs/conventions.md``). For a corner with target-frame coordinates
``p_target`` seen in view i, the predicted camera-frame point is

- eye-in-hand: ``p_cam = inv(T_base_ee_i @ X) @ Y @ p_target`` with ``X = T_ee_cam``, ``Y = T_base_target``;
- eye-to-hand: ``p_cam = inv(X) @ T_base_ee_i @ Y @ p_target`` with ``X = T_base_cam``, ``Y = T_ee_target``;

and the predicted pixel is its projection by the :class:`~handeyecal.camera.CameraModel` (pinhole with OpenCV's
radial-tangential distortion, or fisheye). The flange pose of every view is a nuisance parameter: the true pose is
``T_base_ee_i = T_base_ee_reported_i @ exp(d_i)`` (a right perturbation: rotation about the flange origin, both
parts in flange axes, which is how a robot's pose error behaves), with the Gaussian prior
``d_i ~ N(0, diag(s_rot² I3, s_trans² I3))``. Taking the reported poses as exact is measurably worse than even the
closed forms once the robot has realistic noise, so the prior is on by default.

Unknowns: X and Y (6 each, left perturbation ``exp(xi) @ T``, ``xi = (omega, v)``), the 6N flange corrections,
and optionally intrinsics and distortion. The noise scales (corner pixels, robot rotation, robot translation) are
estimated from the data by variance-component estimation (Förstner's iteration: ``s_k² <- sum_k w r² / r_k``
with the redundancy ``r_k = n_k - tr(N^-1 N_k)`` of each group), unless the user fixes them.

The problem is built from blocks (:mod:`handeyecal.refine.blocks`): :class:`CornerBlock` (the corner rows, here)
and :class:`IntrinsicsParameter` (here), the flange prior, the kinematic prior and the X, Y, kinematic and target
scale parameters (shared with the pose level); :mod:`handeyecal.refine.solver` solves it (Levenberg-Marquardt with
the Schur complement on the per-view blocks) and gives the covariance of X and Y. Jacobians are written by hand
(scipy has no automatic differentiation, and finite differences would cost 6N + 12 model evaluations per
iteration); the test-suite checks each against finite differences. :func:`refine_reprojection` is the entry
point: its options become one :class:`handeyecal.refine.options.RefineOptions`, and
:func:`handeyecal.refine.robust.run_rounds` alternates the adjustment with the per-view tests.

This module is part of the math core and never imports OpenCV.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._stats import chi2_ppf
from ..camera import FISHEYE_NAMES, PINHOLE_NAMES, CameraModel
from ..errors import DegenerateDataError, InvalidInputError
from ..formulation import SETUPS, frame_names
from ..se3 import adjoint, as_transforms, invert, se3_exp, se3_log
from .blocks import (
    KinematicPrior,
    Linearization,
    LogScaleParameter,
    NoiseGroup,
    Problem,
    RobotPosePrior,
    SE3Parameter,
    State,
    VectorParameter,
    _chain,
    _chain_jacobians,
    se3_left_jacobian,
)
from .kinematic_model import KinematicCalibration, KinematicOptions, _Kinematics
from .options import RefineOptions
from .robust import (
    RansacResult,
    RobustLoss,
    RoundsResult,
    ViewDiagnostics,
    batched_lm,
    chi2_sf,
    row_weights,
    run_rounds,
    start_values,
    view_indicator,
)
from .solver import adjust as _adjust  # noqa: F401 (the solver cross-check in the tests)
from .solver import solve
from .uncertainty import NormalBlocks, Uncertainty, marginal_covariance, normal_blocks

Array = NDArray[np.float64]

__all__ = [
    "CornerObservations",
    "RefinementResult",
    "crlb_reprojection",
    "refine_reprojection",
    "se3_left_jacobian",
]

#: A robot pose whose image asks for a flange correction of at least this much (degrees, millimetres) is a gross
#: error (a wrong pose, a swapped file row) and is left out of the fit when its innovation test fails too; smaller
#: disagreements are weighed by the Student-t view model (``view_dof``), not cut.
GROSS_ROBOT_ERROR = (1.0, 10.0)

#: Default degrees of freedom of the Student-t model of each view's robot pose error (``view_dof``).
VIEW_DOF = 4.0

#: Smallest noise scales variance-component estimation may reach (no robot or detector is better; below these the
#: weights only make the problem stiff).
SIGMA_FLOORS = {"px": 1e-6, "rot": 1e-7, "trans": 1e-8}


# ----------------------------------------------------------------------------------------------------------------
# data model
# ----------------------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class CornerObservations:
    """Detected target points of all views, stacked.

    Attributes
    ----------
    view : ndarray of int, shape (M,)
        View index (into the robot pose stack) of each detection.
    xyz_target : ndarray, shape (M, 3)
        Coordinates of the detected point in the target frame, metres (``TargetSpec.object_points()[point_id]``).
    uv : ndarray, shape (M, 2)
        Detected pixel positions (OpenCV convention: centre of the top-left pixel at (0, 0)).
    """

    view: NDArray[np.intp]
    xyz_target: Array
    uv: Array

    def __post_init__(self) -> None:
        view = np.asarray(self.view)
        xyz = np.array(self.xyz_target, dtype=np.float64)
        uv = np.array(self.uv, dtype=np.float64)
        if view.ndim != 1:
            raise InvalidInputError(f"CornerObservations.view: expected shape (M,), got {view.shape}")
        if view.size and not np.issubdtype(view.dtype, np.integer):
            if not np.all(np.equal(np.mod(view, 1), 0)):
                raise InvalidInputError("CornerObservations.view: expected integer view indices")
        view = view.astype(np.intp)
        m = view.shape[0]
        if xyz.shape != (m, 3):
            raise InvalidInputError(f"CornerObservations.xyz_target: expected shape ({m}, 3), got {xyz.shape}")
        if uv.shape != (m, 2):
            raise InvalidInputError(f"CornerObservations.uv: expected shape ({m}, 2), got {uv.shape}")
        for name, a in (("xyz_target", xyz), ("uv", uv)):
            bad = ~np.isfinite(a).all(axis=1)
            if bad.any():
                k = int(np.flatnonzero(bad)[0])
                raise InvalidInputError(
                    f"CornerObservations.{name}[{k}] (view {int(view[k])}): contains NaN or infinity", index=k
                )
        if m and view.min() < 0:
            raise InvalidInputError(f"CornerObservations.view: negative view index {int(view.min())}")
        for a in (view, xyz, uv):
            a.setflags(write=False)
        object.__setattr__(self, "view", view)
        object.__setattr__(self, "xyz_target", xyz)
        object.__setattr__(self, "uv", uv)

    @classmethod
    def from_views(
        cls, point_ids: Sequence[ArrayLike], uv: Sequence[ArrayLike], object_points: ArrayLike
    ) -> CornerObservations:
        """Stack per-view detections.

        Parameters
        ----------
        point_ids : sequence of array_like of int, each (m_i,)
            Point ids of the detections of view i (indices into ``object_points``); empty for a failed view.
        uv : sequence of array_like, each (m_i, 2)
            Their pixels.
        object_points : array_like, shape (P, 3)
            ``TargetSpec.object_points()``, metres, target frame.
        """
        P = np.asarray(object_points, dtype=np.float64)
        if len(point_ids) != len(uv):
            raise InvalidInputError(f"point_ids has {len(point_ids)} views but uv has {len(uv)}")
        views, xyz, pix = [], [], []
        for i, (ids, px) in enumerate(zip(point_ids, uv, strict=True)):
            ids = np.asarray(ids, dtype=np.intp).ravel()
            px = np.asarray(px, dtype=np.float64).reshape(-1, 2)
            if ids.size != px.shape[0]:
                raise InvalidInputError(f"view {i}: {ids.size} point ids but {px.shape[0]} pixels", index=i)
            if ids.size and (ids.min() < 0 or ids.max() >= P.shape[0]):
                raise InvalidInputError(
                    f"view {i}: point id {int(ids.max())} outside the target's {P.shape[0]} points", index=i
                )
            views.append(np.full(ids.size, i, dtype=np.intp))
            xyz.append(P[ids])
            pix.append(px)
        return cls(np.concatenate(views), np.concatenate(xyz), np.concatenate(pix))

    @property
    def n_points(self) -> int:
        """Number of detections M."""
        return int(self.view.shape[0])

    def counts(self, n_views: int) -> NDArray[np.intp]:
        """Detections per view, shape (n_views,)."""
        return np.bincount(self.view, minlength=n_views)[:n_views]


# ----------------------------------------------------------------------------------------------------------------
# camera projection with derivatives
# ----------------------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Intrinsics:
    """Intrinsics as a flat vector ``theta = (fx, fy, cx, cy, distortion...)`` (pinhole: all 8 OpenCV
    coefficients), the skew held fixed."""

    model: str
    theta: Array
    skew: float
    n_dist_out: int
    width: int
    height: int

    @classmethod
    def from_camera(cls, cam: CameraModel, n_dist_out: int | None = None) -> _Intrinsics:
        K = cam.K
        dist = cam.dist8 if cam.model == "pinhole" else cam.dist
        theta = np.concatenate([[K[0, 0], K[1, 1], K[0, 2], K[1, 2]], dist])
        n_out = cam.dist.size if n_dist_out is None else n_dist_out
        return cls(cam.model, theta, float(K[0, 1]), n_out, cam.width, cam.height)

    @property
    def names(self) -> tuple[str, ...]:
        return PINHOLE_NAMES if self.model == "pinhole" else FISHEYE_NAMES

    def with_theta(self, theta: Array) -> _Intrinsics:
        return _Intrinsics(self.model, theta, self.skew, self.n_dist_out, self.width, self.height)

    def camera(self) -> CameraModel:
        fx, fy, cx, cy = self.theta[:4]
        K = np.array([[fx, self.skew, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
        return CameraModel(K=K, dist=self.theta[4 : 4 + self.n_dist_out].copy(), width=self.width,
                           height=self.height, model=self.model)

    def project(self, p: Array, want_theta: bool = False) -> tuple[Array, Array, Array | None]:
        """Pixels (M, 2), their Jacobian (M, 2, 3) with respect to ``p`` (M, 3) in the camera frame, and (if asked)
        with respect to ``theta`` (M, 2, len(theta)). Matches ``CameraModel.project`` (points at Z <= 0 are
        clamped to Z = 1e-9 to keep the optimiser finite)."""
        z = np.maximum(p[:, 2], 1e-9)
        x, y = p[:, 0] / z, p[:, 1] / z
        fx, fy = self.theta[0], self.theta[1]
        s = self.skew
        M = p.shape[0]
        Jd = np.empty((M, 2, 2))
        if self.model == "pinhole":
            k1, k2, p1, p2, k3, k4, k5, k6 = self.theta[4:12]
            r2 = x * x + y * y
            a = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
            b = 1 + r2 * (k4 + r2 * (k5 + r2 * k6))
            rad = a / b
            da = k1 + r2 * (2 * k2 + 3 * k3 * r2)
            db = k4 + r2 * (2 * k5 + 3 * k6 * r2)
            drad = (da * b - a * db) / (b * b)
            xd = x * rad + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
            yd = y * rad + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
            Jd[:, 0, 0] = rad + 2 * x * x * drad + 2 * p1 * y + 6 * p2 * x
            Jd[:, 0, 1] = 2 * x * y * drad + 2 * p1 * x + 2 * p2 * y
            Jd[:, 1, 0] = 2 * x * y * drad + 2 * p1 * x + 2 * p2 * y
            Jd[:, 1, 1] = rad + 2 * y * y * drad + 6 * p1 * y + 2 * p2 * x
        else:
            k1, k2, k3, k4 = self.theta[4:8]
            r = np.hypot(x, y)
            th = np.arctan(r)
            t2 = th * th
            thd = th * (1 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4))))
            dthd = 1 + t2 * (3 * k1 + t2 * (5 * k2 + t2 * (7 * k3 + t2 * 9 * k4)))
            tiny = r < 1e-5
            rs = np.where(tiny, 1.0, r)
            scale = np.where(tiny, 1.0 + (k1 - 1.0 / 3.0) * r * r, thd / rs)
            g = np.where(tiny, 2.0 * (k1 - 1.0 / 3.0), (dthd / (1 + rs * rs) - thd / rs) / rs**2)  # dscale/dr / r
            xd, yd = x * scale, y * scale
            Jd[:, 0, 0] = scale + g * x * x
            Jd[:, 0, 1] = g * x * y
            Jd[:, 1, 0] = g * x * y
            Jd[:, 1, 1] = scale + g * y * y
        uv = np.empty((M, 2))
        uv[:, 0] = fx * xd + s * yd + self.theta[2]
        uv[:, 1] = fy * yd + self.theta[3]
        Kd = np.array([[fx, s], [0.0, fy]])
        # Jp = Kd Jd Jxy with Jxy = [[1/z, 0, -x/z], [0, 1/z, -y/z]], written out per entry (the stacked 2x2 and
        # 2x3 products cost more in numpy's per-matrix overhead than in arithmetic)
        KJd = (Kd @ Jd) if s != 0.0 else Jd * np.array([[fx], [fy]])
        iz, xz, yz = 1.0 / z, -x / z, -y / z
        Jp = np.empty((M, 2, 3))
        for i in (0, 1):
            k0, k1 = KJd[:, i, 0], KJd[:, i, 1]
            Jp[:, i, 0] = k0 * iz
            Jp[:, i, 1] = k1 * iz
            Jp[:, i, 2] = k0 * xz + k1 * yz
        if not want_theta:
            return uv, Jp, None
        Jt = np.zeros((M, 2, self.theta.size))
        Jt[:, 0, 0] = xd
        Jt[:, 1, 1] = yd
        Jt[:, 0, 2] = 1.0
        Jt[:, 1, 3] = 1.0
        dd = np.zeros((M, 2, self.theta.size - 4))  # d(xd, yd) / d(distortion coefficients)
        if self.model == "pinhole":
            r4, r6 = r2 * r2, r2 * r2 * r2
            for j, rp in ((0, r2), (1, r4), (4, r6)):  # k1, k2, k3
                dd[:, 0, j] = x * rp / b
                dd[:, 1, j] = y * rp / b
            for j, rp in ((5, r2), (6, r4), (7, r6)):  # k4, k5, k6
                dd[:, 0, j] = -x * a * rp / (b * b)
                dd[:, 1, j] = -y * a * rp / (b * b)
            dd[:, 0, 2] = 2 * x * y
            dd[:, 1, 2] = r2 + 2 * y * y
            dd[:, 0, 3] = r2 + 2 * x * x
            dd[:, 1, 3] = 2 * x * y
        else:
            th_over_r = np.where(tiny, 1.0, th / rs)
            for j in range(4):
                f = th_over_r * t2 ** (j + 1)
                dd[:, 0, j] = x * f
                dd[:, 1, j] = y * f
        Jt[:, :, 4:] = np.einsum("ij,mjk->mik", Kd, dd)
        return uv, Jp, Jt


# ----------------------------------------------------------------------------------------------------------------
# the image level's blocks
# ----------------------------------------------------------------------------------------------------------------
class IntrinsicsParameter:
    """The free intrinsics ``theta[free] = theta_ref[free] + dx`` (pixels and distortion units); the others
    held. Its value is the whole :class:`_Intrinsics`."""

    name = "intrinsics"

    def __init__(self, intr: _Intrinsics, free: NDArray[np.intp]) -> None:
        self.ref = intr
        self.free = free

    @property
    def size(self) -> int:
        return int(self.free.size)

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(self.ref.names[i] for i in self.free)

    def value(self, dx: Array) -> _Intrinsics:
        theta = self.ref.theta.copy()
        theta[self.free] += dx
        return self.ref.with_theta(theta)

    def chain(self, dx: Array) -> None:
        return None

    def recentre(self, dx: Array) -> None:
        self.ref = self.value(dx)


class CornerBlock:
    """Corner reprojection rows: 2 per detection (u, v, pixels), one noise group, robust or not.

    Reads X, Y, the intrinsics (``free``: the refined ones, indices into theta), the target scale (target points
    ``s xyz``; ``scale_free``: estimated) and the flange pose of each detection's view.
    """

    group_names = ("corners",)
    student_dof = None

    def __init__(self, xyz: Array, uv: Array, view: NDArray[np.intp], free: NDArray[np.intp],
                 scale_free: bool, robust: bool = True) -> None:
        self.xyz, self.uv_obs, self.view = xyz, uv, view
        self.free, self.scale_free = free, scale_free
        self.row_view = np.repeat(view, 2).astype(np.intp)
        self.group = np.zeros(self.row_view.size, np.intp)
        self.robust = robust

    def linearize(self, st: State) -> Linearization:
        X, Y, intr, s = st["X"], st["Y"], st["intrinsics"], st["target_scale"]
        free = self.free
        c = _chain(st.setup, X, Y, st.E, s * self.xyz if s != 1.0 else self.xyz, self.view)
        uv, Jp, Jt = intr.project(c.p_cam, want_theta=free.size > 0)
        Ja, Jb, Jd = _chain_jacobians(st.setup, c, Jp)
        J = {"X": Ja.reshape(-1, 6), "Y": Jb.reshape(-1, 6)}
        if free.size:
            J["intrinsics"] = Jt[:, :, free].reshape(-1, free.size)
        if self.scale_free:  # d p / d l = s xyz: in Y's parent frame R_Y s xyz, a move like Y's translation
            J["target_scale"] = np.einsum("mkj,mj->mk", Jb[:, :, 3:], c.q_y - Y[:3, 3]).reshape(-1, 1)
        return Linearization((uv - self.uv_obs).ravel(), J, J_flange=Jd.reshape(-1, 6))


class _ReprojectionModel(Problem):
    """The joint reprojection adjustment over a subset of views, as a :class:`~handeyecal.refine.blocks.Problem`.

    Parameter vector ``x = (a (6), b (6), dtheta (k), [dq (j)], [l (1)], d_0 (6), ..., d_{n-1} (6))``:
    X = exp(a) X_ref, Y = exp(b) Y_ref, theta = theta_ref + dtheta on the free intrinsics, with ``kin`` the joint
    zero offsets dq_ref + dq (:class:`_Kinematics`), with ``scale_free`` the target's length scale
    s = s_ref exp(l) (target points ``s xyz``), flange poses E_i = E_kin_i exp(d_i) (E_kin_i = E_rep_i without
    ``kin``). Residual blocks: the corners (2 rows each, pixels), the flange prior (6 per view, with
    ``robot_free``), the kinematic prior (j rows). Noise groups: 0 corners, 1 robot rotation, 2 robot
    translation (without robot nuisance: none), then the kinematic prior. ``robust`` marks every block's rows
    for the robust loss, ``view_dof`` makes the flange prior a Student-t block per view.
    """

    def __init__(
        self,
        setup: str,
        xyz: Array,
        uv: Array,
        view: NDArray[np.intp],
        E_rep: Array,
        intr: _Intrinsics,
        free: NDArray[np.intp],
        X_ref: Array,
        Y_ref: Array,
        robot_free: bool,
        scale_free: bool = False,
        s_ref: float = 1.0,
        kin: _Kinematics | None = None,
        dq_ref: Array | None = None,
        robust: bool = True,
        view_dof: float | None = None,
        extra: Sequence[Any] = (),
    ) -> None:
        order = np.argsort(view, kind="stable")
        self.M = int(view.size)
        self.nq = 0 if kin is None else kin.free.size
        params = [SE3Parameter("X", X_ref), SE3Parameter("Y", Y_ref), IntrinsicsParameter(intr, free)]
        blocks: list = [CornerBlock(xyz[order], uv[order], view[order], free, scale_free, robust)]
        if robot_free:
            blocks.append(RobotPosePrior(E_rep.shape[0], robust, view_dof))
        if kin is not None:
            params.append(VectorParameter("kinematics", np.zeros(self.nq) if dq_ref is None else dq_ref, kin.names))
            blocks.append(KinematicPrior("kinematics", self.nq, robust))
        params.append(LogScaleParameter("target_scale", s_ref, scale_free, "target.log_scale"))
        blocks.extend(extra)  # more residual blocks on the globals (the user's component priors)
        super().__init__(setup, E_rep, params, blocks, robot_free, kin)

    def joint_offsets(self, x: Array) -> Array:
        """The estimated kinematic parameters (free ones, their units) at x."""
        return self.value("kinematics", x) if self.kin is not None else np.zeros(0)

    def unpack(self, x: Array, E_kin: Array | None = None) -> tuple[Array, Array, _Intrinsics, Array, Array]:
        """``(X, Y, intrinsics, d (n, 6), E (n, 4, 4))`` at x."""
        st = self.state(x, E_kin)
        return st["X"], st["Y"], st["intrinsics"], st.d, st.E

    def scale(self, x: Array) -> float:
        """The target's length scale at x (1: the configured size)."""
        return self.value("target_scale", x)


# ----------------------------------------------------------------------------------------------------------------
# per-view tests
# ----------------------------------------------------------------------------------------------------------------
def _predicted_T_cam_target(setup: str, X: Array, Y: Array, E: Array) -> Array:
    return invert(E @ X) @ Y if setup == "eye_in_hand" else invert(X) @ E @ Y


def _implied_T_base_ee(setup: str, X: Array, Y: Array, C: Array) -> Array:
    """Flange pose that makes the chain predict camera pose C exactly."""
    return Y @ invert(C) @ invert(X) if setup == "eye_in_hand" else X @ C @ invert(Y)


def _pose_sensitivities(setup: str, X: Array, E: Array) -> tuple[Array, Array, Array]:
    """Left perturbations of the chain-predicted ``T_cam_target`` (nv, 6, 6) caused by ``X <- exp(a) X``,
    ``Y <- exp(b) Y`` and ``E <- E exp(d)``.

    Eye-in-hand ``C = inv(X) inv(E) Y``: ``-Ad(inv X)``, ``Ad(inv(X) inv(E))``, ``-Ad(inv X)``; eye-to-hand
    ``C = inv(X) E Y``: ``-Ad(inv X)``, ``Ad(inv(X) E)``, ``Ad(inv(X) E)``.
    """
    Xi = invert(X)
    Ja = np.broadcast_to(-adjoint(Xi), (E.shape[0], 6, 6))
    if setup == "eye_in_hand":
        Jb = adjoint(Xi @ invert(E))
        Jd = Ja
    else:
        Jb = adjoint(Xi @ E)
        Jd = Jb
    return Ja, Jb, Jd


def _view_tests(
    setup: str,
    obs: CornerObservations,
    E_rep: Array,
    candidates: NDArray[np.intp],
    X: Array,
    Y: Array,
    intr: _Intrinsics,
    sigma_px: float,
    sigma_robot: tuple[float, float] | None,
    loss: RobustLoss | None,
    C_init: Array | None,
    alpha: float,
    corner_scale_limit: float,
    cov_xy: Array | None = None,
    in_fit: NDArray[np.bool_] | None = None,
) -> dict[str, Array]:
    """Per-view statistics with X, Y and the intrinsics fixed, for the views in ``candidates``.

    For each view its own best camera pose ``C_img`` is fitted to its corners alone (robust loss; the corner test
    and the RMS come from this fit). The innovation compares it with the pose the robot chain predicts from the
    recorded flange pose, ``C_img = exp(delta) C_pred``: ``delta^T S^-1 delta``, chi-square with 6 dof for a
    consistent view, with ``S = H^-1 + J_d S_robot J_d^T (+ J_xy C_xy J_xy^T)``: the image pose's covariance (H its
    information from the corners), the robot noise seen in the camera and, for a view left out of the fit, the
    uncertainty of X and Y (its pose is a prediction). Without that term, views tested against a fit on few views
    are rejected far too often. For views in the fit it is not subtracted (their leverage): with intrinsics
    refined the view's pose shares their uncertainty, and leaving it in only makes the test a little
    conservative.
    """
    n_all = E_rep.shape[0]
    sel = np.isin(obs.view, candidates)
    local = np.full(n_all, -1, np.intp)
    local[candidates] = np.arange(candidates.size)
    vv = local[obs.view[sel]]
    p, uv_obs = obs.xyz_target[sel], obs.uv[sel]
    nv = candidates.size
    E = E_rep[candidates]
    row_view = np.repeat(vv, 2)
    robust_c = np.ones(row_view.size, bool)
    Sv = view_indicator(row_view, nv)

    def sel_state(a, b, mask):
        return np.where(mask[:, None, None], a, b) if a.ndim == 3 else np.where(mask[:, None], a, b)

    # the view's own camera pose, left perturbation in the camera frame
    def ev_free(C):
        pc = np.einsum("mij,mj->mi", C[vv, :3, :3], p) + C[vv, :3, 3]
        uv, Jp, _ = intr.project(pc)
        r = ((uv - uv_obs) / sigma_px).ravel()
        J = np.concatenate([-np.cross(Jp, pc[:, None, :]), Jp], axis=-1).reshape(-1, 6) / sigma_px
        return r, J

    C_pred = _predicted_T_cam_target(setup, X, Y, E)
    C0 = C_pred if C_init is None else C_init[candidates].copy()
    C_fit, c0 = batched_lm(ev_free, lambda C, dl: se3_exp(dl) @ C, sel_state, C0, row_view, nv,
                           loss=loss, robust_rows=robust_c)
    if C_init is not None:  # a wrong PnP start (a flip) may end in the worse minimum: try the robot's prediction
        C_alt, c_alt = batched_lm(ev_free, lambda C, dl: se3_exp(dl) @ C, sel_state, C_pred, row_view, nv,
                                  loss=loss, robust_rows=robust_c)
        better = c_alt < c0
        C_fit = sel_state(C_alt, C_fit, better)
    r_free, J_free = ev_free(C_fit)
    w = row_weights(loss, robust_c, r_free)
    H = (Sv @ (w[:, None, None] * J_free[:, :, None] * J_free[:, None, :]).reshape(-1, 36)).reshape(nv, 6, 6)
    delta = se3_log(C_fit @ invert(C_pred))
    Ja, Jb, Jd = _pose_sensitivities(setup, X, E)
    Scov = np.linalg.inv(H + 1e-18 * np.eye(6))
    if sigma_robot is not None:
        Sr = np.diag([sigma_robot[0] ** 2] * 3 + [sigma_robot[1] ** 2] * 3)
        Scov = Scov + Jd @ Sr @ np.swapaxes(Jd, 1, 2)
    if cov_xy is not None:
        Jxy = np.concatenate([Ja, Jb], axis=2)
        P = Jxy @ cov_xy @ np.swapaxes(Jxy, 1, 2)
        out_of_fit = ~in_fit if in_fit is not None else np.ones(nv, bool)
        Scov = Scov + out_of_fit[:, None, None] * P
    # guard against a numerically indefinite S
    ev, V = np.linalg.eigh(0.5 * (Scov + np.swapaxes(Scov, 1, 2)))
    ev = np.maximum(ev, 1e-3 * ev.max(axis=1, keepdims=True))
    innovation = np.einsum("vi,vij,vj->v", delta, (V / ev[:, None, :]) @ np.swapaxes(V, 1, 2), delta)
    cnt = np.asarray(Sv.sum(axis=1)).ravel()
    corner_rms = np.sqrt(2.0 * np.asarray(Sv @ (r_free**2)).ravel() / np.maximum(cnt, 1)) * sigma_px
    order = np.argsort(row_view, kind="stable")
    splits = np.split(np.abs(r_free)[order], np.cumsum(cnt.astype(int))[:-1])
    corner_scale = np.array([1.4826 * np.median(a) if a.size else np.nan for a in splits])
    corr = invert(E) @ _implied_T_base_ee(setup, X, Y, C_fit)
    corr_deg = np.rad2deg(np.linalg.norm(se3_log(corr)[:, :3], axis=1))
    corr_mm = 1e3 * np.linalg.norm(corr[:, :3, 3], axis=1)
    z2 = np.sum(r_free.reshape(-1, 2) ** 2, axis=1)
    return {
        "rows": np.flatnonzero(sel),
        "z2": z2,
        "innovation": innovation,
        "p": chi2_sf(innovation, 6),
        "corr_deg": corr_deg,
        "corr_mm": corr_mm,
        "corner_rms": corner_rms,
        "corner_scale": corner_scale,
        "C_fit": C_fit,
        "fail_innov": innovation > chi2_ppf(1.0 - alpha, 6),
        "fail_corner": corner_scale > corner_scale_limit,
        "gross": (corr_deg >= GROSS_ROBOT_ERROR[0]) | (corr_mm >= GROSS_ROBOT_ERROR[1]),
    }


# ----------------------------------------------------------------------------------------------------------------
# result
# ----------------------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class RefinementResult:
    """Result of :func:`refine_reprojection` (and, with NaN for the image-only fields, of ``refine_poses``).

    Attributes
    ----------
    setup : {"eye_in_hand", "eye_to_hand"}
    X : ndarray, shape (4, 4)
        ``T_ee_cam`` (eye-in-hand) or ``T_base_cam`` (eye-to-hand), metres.
    Y : ndarray, shape (4, 4)
        ``T_base_target`` (eye-in-hand) or ``T_ee_target`` (eye-to-hand), metres.
    camera : CameraModel or None
        The camera (refined when intrinsics were refined).
    T_base_ee : ndarray, shape (N, 4, 4)
        Estimated true flange poses of the used views (the recorded ones for excluded views).
    uncertainty : Uncertainty
        Covariance of X and Y and the errors it predicts.
    views : ViewDiagnostics
        Which views were used and the evidence against the others.
    sigma_px : float
        Corner noise (one sigma per image axis, pixels), estimated or given; NaN for pose-level input.
    sigma_robot_rotation_rad, sigma_robot_translation_m : float
        Flange pose noise per axis (radians, metres), estimated or given; 0 when the robot was taken as exact.
    noise_estimated : dict of str to bool
        Which noise scales were estimated from the data.
    redundancy : dict of str to float
        Redundancy (degrees of freedom) of each observation group at the optimum.
    reprojection_rms_px : float
        RMS corner residual length over the used views, pixels (NaN for pose-level input).
    converged : bool
        The variance-component iteration converged.
    n_rounds : int
        Adjust / test-views rounds.
    n_vce_iterations, n_evaluations : int
        Totals over rounds.
    elapsed_s : float
        Wall time.
    ransac : RansacResult or None
    extra : dict
        Model-specific extras (pose-level: the per-axis camera noise estimates).
    corner_inliers : ndarray of bool, shape (M,) or None
        Detections (rows of the ``CornerObservations``) used in the final adjustment: False for gross corner
        outliers (radial residual beyond the chi-square 2-dof ``1 - corner_alpha`` quantile) and for the corners
        of excluded views. None for pose-level input.
    target_scale : float
        Length scale of the target (true points = ``target_scale`` x configured ones): estimated with
        ``estimate_target_scale``, else the value given (1).
    target_scale_sigma : float or None
        Its one-sigma uncertainty when estimated.
    joint_offsets, joint_offsets_sigma : ndarray, shape (J,) or None
        Estimated joint zero-offset errors and their one-sigma (radians; 0 and NaN for joints not estimated);
        None without ``joints``.
    robot : DHRobot or None
        The kinematic model the offsets refer to.
    tool : ndarray, shape (4, 4) or None
        The controller's flange-to-recorded-frame transform ``mean(inv(fk(q_i)) @ T_base_ee_i)``, metres.
    kinematics : KinematicCalibration or None
        Every estimated kinematic error (the offsets, and with ``kinematics="dh"`` the link offsets, lengths and
        twists), their sigmas, the parameters held and why (``handeyecal.refine.kinematic_model``).
    """

    setup: str
    X: Array
    Y: Array
    camera: CameraModel | None
    T_base_ee: Array
    uncertainty: Uncertainty
    views: ViewDiagnostics
    sigma_px: float
    sigma_robot_rotation_rad: float
    sigma_robot_translation_m: float
    noise_estimated: dict[str, bool]
    redundancy: dict[str, float]
    reprojection_rms_px: float
    converged: bool
    n_rounds: int
    n_vce_iterations: int
    n_evaluations: int
    elapsed_s: float
    ransac: RansacResult | None = None
    extra: dict = field(default_factory=dict)
    corner_inliers: NDArray[np.bool_] | None = None
    target_scale: float = 1.0
    target_scale_sigma: float | None = None
    joint_offsets: Array | None = None
    joint_offsets_sigma: Array | None = None
    robot: Any = None
    tool: Array | None = None
    kinematics: KinematicCalibration | None = None

    def kinematic_flange_poses(self, T_base_ee: ArrayLike, joints: ArrayLike) -> Array:
        """Recorded flange poses corrected by the estimated kinematic errors (joint offsets, DH parameters;
        :func:`handeyecal.kinematics.offset_flange_poses`; unchanged without them), for predicting views the fit
        did not see.

        Parameters
        ----------
        T_base_ee : array_like, shape (N, 4, 4)
            Recorded flange poses in the robot base, metres.
        joints : array_like, shape (N, J)
            Their joint angles, radians.

        Returns
        -------
        ndarray, shape (N, 4, 4)
            Corrected ``T_base_ee``, metres.
        """
        from ..kinematics import offset_flange_poses

        E = as_transforms(T_base_ee, "T_base_ee")
        if self.kinematics is not None:
            return self.kinematics.flange_poses(E, joints)
        if self.joint_offsets is None or self.robot is None or self.tool is None:
            return E
        q = np.atleast_2d(np.asarray(joints, dtype=np.float64))
        return offset_flange_poses(E, self.tool, self.robot.fk(q), self.robot.fk(q + self.joint_offsets))

    @property
    def X_name(self) -> str:
        """``"T_ee_cam"`` or ``"T_base_cam"``."""
        return frame_names(self.setup)[0]

    @property
    def Y_name(self) -> str:
        """``"T_base_target"`` or ``"T_ee_target"``."""
        return frame_names(self.setup)[1]

    @property
    def sigma_robot_rotation_deg(self) -> float:
        """Flange rotation noise per axis, degrees."""
        return float(np.rad2deg(self.sigma_robot_rotation_rad))

    @property
    def sigma_robot_translation_mm(self) -> float:
        """Flange translation noise per axis, millimetres."""
        return 1e3 * self.sigma_robot_translation_m

    def summary(self) -> str:
        """A few lines for a person: noise estimates, one-sigma errors of X, excluded views."""
        u = self.uncertainty
        lines = [
            f"{self.X_name}: 1-sigma rotation {np.array2string(u.sigma_X_rotation_deg, precision=4)} deg, "
            f"translation {np.array2string(u.sigma_X_translation_mm, precision=3)} mm",
            f"noise: corners {self.sigma_px:.3g} px, robot {self.sigma_robot_rotation_deg:.3g} deg / "
            f"{self.sigma_robot_translation_mm:.3g} mm "
            f"({'estimated' if any(self.noise_estimated.values()) else 'given'})",
        ]
        lines += self.views.summary()
        return "\n".join(lines)


# ----------------------------------------------------------------------------------------------------------------
# input handling shared with the pose-level refinement
# ----------------------------------------------------------------------------------------------------------------
def _check_setup(setup: str) -> None:
    if setup not in SETUPS:
        raise InvalidInputError(f"setup: expected 'eye_in_hand' or 'eye_to_hand', got {setup!r}")


def _intrinsics_mask(camera: CameraModel, refine_intrinsics) -> tuple[NDArray[np.intp], int]:
    """Indices into theta of the refined intrinsics, and the number of distortion coefficients to output."""
    names = PINHOLE_NAMES if camera.model == "pinhole" else FISHEYE_NAMES
    D = camera.dist.size
    if refine_intrinsics is False or refine_intrinsics is None:
        return np.zeros(0, np.intp), D
    if refine_intrinsics is True:
        n_dist = (D if D else 5) if camera.model == "pinhole" else 4
        return np.arange(4 + n_dist, dtype=np.intp), max(D, n_dist)
    wanted = [str(s) for s in refine_intrinsics]
    bad = [s for s in wanted if s not in names]
    if bad:
        raise InvalidInputError(f"refine_intrinsics: unknown parameter(s) {bad}; expected names from {names}")
    idx = np.array(sorted(names.index(s) for s in wanted), dtype=np.intp)
    n_out = D
    if camera.model == "pinhole" and idx.size and idx.max() >= 4 + D:
        n_out = 5 if idx.max() < 9 else 8
        if D == 4 and idx.max() < 8:
            n_out = 4
    return idx, n_out


# ----------------------------------------------------------------------------------------------------------------
# public API
# ----------------------------------------------------------------------------------------------------------------
def _too_few_views(active: NDArray[np.bool_], reasons: Sequence[str], fixed: Sequence[str],
                   shown: int = 3) -> DegenerateDataError:
    """The error when fewer than 3 views pass their tests (both levels): how many did, the noise scales the caller
    fixed (``fixed``, already formatted with units), and why the first ``shown`` excluded views are out."""
    n = active.size
    msg = f"only {int(active.sum())} of {n} views are consistent with each other; need at least 3"
    if fixed:
        msg += f" (the noise was fixed at {', '.join(fixed)}: the views disagree by more than that)"
    items = [f"view {i}: {reasons[i]}" for i in np.flatnonzero(~active) if reasons[i]]
    if items:
        msg += "; excluded: " + "; ".join(items[:shown]) + (f"; and {len(items) - shown} more" if len(items) > shown
                                                            else "")
    return DegenerateDataError(msg, quantity="n_views", value=float(active.sum()))


def _view_report(
    tests: dict[str, Array] | None,
    cand: NDArray[np.intp],
    active: NDArray[np.bool_],
    corner_ok: NDArray[np.bool_],
    view_of_point: NDArray[np.intp],
    reasons: Sequence[str],
    alpha: float,
    corner_scale_limit: float,
) -> tuple[Array, Array, Array, Array, Array, Array, list[str]]:
    """Per-view figures of the last view tests (NaN for views not tested) and why each excluded view is out:
    ``(innovation, p, correction_deg, correction_mm, corner_rms_px, corner_scale, reasons)``; ``reasons`` starts
    from the given ones (views without enough corners) and is empty for views in the fit."""
    n = active.size
    innov, pval, corr_deg, corr_mm, crms, cscale = (np.full(n, np.nan) for _ in range(6))
    reasons = list(reasons)
    if tests is not None:
        innov[cand], pval[cand] = tests["innovation"], tests["p"]
        corr_deg[cand], corr_mm[cand] = tests["corr_deg"], tests["corr_mm"]
        crms[cand], cscale[cand] = tests["corner_rms"], tests["corner_scale"]
        for k, i in enumerate(cand):
            if active[i]:
                continue
            if tests["fail_innov"][k]:
                reasons[i] = (
                    f"robot pose disagrees with the image: innovation chi2 = {innov[i]:.3g} (6 dof, "
                    f"p = {pval[i]:.2g} < {alpha:g}); the image implies a flange pose {corr_deg[i]:.3f} deg / "
                    f"{corr_mm[i]:.2f} mm from the recorded one"
                )
            elif tests["fail_corner"][k]:
                reasons[i] = (
                    f"corners do not fit one target pose: residual scale {cscale[i]:.2f} x the pixel sigma "
                    f"(limit {corner_scale_limit:g}), RMS {crms[i]:.2f} px"
                )
            elif np.sum(corner_ok[view_of_point == i]) < 4:
                n_bad = int(np.sum(~corner_ok[view_of_point == i]))
                reasons[i] = f"fewer than 4 corners left after removing {n_bad} outliers"
            else:
                reasons[i] = "left out by RANSAC and not re-tested"
    for i in np.flatnonzero(active):
        reasons[i] = ""
    return innov, pval, corr_deg, corr_mm, crms, cscale, reasons


def refine_reprojection(
    obs: CornerObservations,
    T_base_ee: ArrayLike,
    camera: CameraModel,
    setup: str = "eye_in_hand",
    X0: ArrayLike | None = None,
    Y0: ArrayLike | None = None,
    *,
    T_cam_target: ArrayLike | None = None,
    refine_intrinsics: bool | Sequence[str] = False,
    target_scale: float = 1.0,
    estimate_target_scale: bool = False,
    joints: ArrayLike | None = None,
    robot: Any = None,
    joint_offsets: bool | Sequence[int] = True,
    joint_offset_prior_deg: float | None = None,
    kinematics: str | KinematicOptions = "offsets",
    robust_loss: str | RobustLoss | None = "huber",
    robust_threshold: float = 2.5,
    sigma_px: float | None = None,
    sigma_robot: tuple[float, float] | None = None,
    estimate_noise: bool = True,
    reject_views: bool = True,
    alpha: float = 1e-3,
    corner_scale_limit: float = 3.0,
    corner_alpha: float = 1e-5,
    ransac: bool | str = "auto",
    max_rounds: int = 6,
    rng: np.random.Generator | int | None = 0,
    view_dof: float | None = None,
    noise_start: tuple[float, float, float] | None = None,
    T_base_ee_start: ArrayLike | None = None,
    priors: Sequence[Any] = (),
) -> RefinementResult:
    """Joint maximum-likelihood refinement of X and Y on corner reprojection error, with robot pose error modelled.

    Parameters
    ----------
    obs : CornerObservations
        Detected corners of every view (``obs.view`` indexes ``T_base_ee``).
    T_base_ee : array_like, shape (N, 4, 4)
        Recorded flange poses in the robot base, metres (``docs/conventions.md``).
    camera : CameraModel
        Intrinsics (refined too with ``refine_intrinsics``).
    setup : {"eye_in_hand", "eye_to_hand"}
    X0, Y0 : array_like, shape (4, 4), optional
        Start values (``T_ee_cam`` / ``T_base_target`` or ``T_base_cam`` / ``T_ee_target``), usually a closed
        form's. When omitted, ``T_cam_target`` must be given and a closed form (after RANSAC) provides them.
    T_cam_target : array_like, shape (N, 4, 4), optional
        Per-view target poses in the camera frame from PnP, for RANSAC and the closed-form start.
    refine_intrinsics : bool or sequence of str
        ``True``: refine fx, fy, cx, cy and the distortion coefficients (pinhole: those present, 5 when there
        are none; fisheye: k1..k4). Or a list of names from ``fx, fy, cx, cy, k1, k2, p1, p2, k3, k4, k5, k6``.
    target_scale : float
        Length scale of the target: the true target points are ``target_scale * obs.xyz_target`` (a board
        printed at 98 % of its nominal size has 0.98). The start value with ``estimate_target_scale``, else held.
        ``T_cam_target`` is taken to be estimated with the nominal size (its translations are scaled with it).
    estimate_target_scale : bool
        Estimate the scale in the adjustment. The robot's translations are metric, so the data determine the
        target's true size (from motions with rotation about differing axes): for a board whose printed size
        is unknown or wrong. Costs some translation precision when the size is right; reported as
        ``target_scale`` with its one-sigma ``target_scale_sigma``.
    joints : array_like, shape (N, J), optional
        The joint angles (radians) the controller recorded with each flange pose. With ``robot``, the joints'
        zero-offset errors are estimated in the adjustment: a view's flange pose becomes
        ``T_base_ee @ inv(fk(q)) @ fk(q + dq)``. Real arms' recorded poses carry such configuration-dependent
        errors (joint zero offsets, joint elasticity under load), which per-view noise cannot model.
    robot : DHRobot or str, optional
        The arm's nominal kinematics (:func:`handeyecal.kinematics.get_robot`: ``"ur5e"``, ``"ur10e"``,
        ``"panda"``, ``"fr3"``), needed with ``joints``.
    joint_offsets : bool or sequence of int
        Which joints' offsets to estimate (0-based). ``True``: all that X and Y do not absorb (all but the first
        and the last, whose offsets are rotations about the base's and the flange's axis); ``False``: none.
    joint_offset_prior_deg : float, optional
        One-sigma zero-mean prior on each estimated offset, degrees (default: the ``kinematics`` options', 2):
        keeps combinations the views do not determine bounded (a calibrated arm's offsets are a fraction of a
        degree).
    kinematics : {"offsets", "dh"} or KinematicOptions
        With ``joints``: ``"offsets"`` estimates the joint zero offsets; ``"dh"`` every DH parameter (offsets,
        link offsets d, lengths a, twists alpha) the views determine beyond what X and Y absorb, each with a
        zero-mean prior (:class:`handeyecal.refine.kinematic_model.KinematicOptions`: 0.5 mm, 0.05 deg by
        default). Reported in ``RefinementResult.kinematics``.
    robust_loss : {"huber", "cauchy"} or RobustLoss or None
        Loss on the corner residuals and the robot prior components (in sigmas).
    robust_threshold : float
        Where the loss leaves the quadratic, in sigmas.
    sigma_px : float, optional
        Corner noise (pixels per image axis). Given: held fixed. Omitted: estimated (``estimate_noise``).
    sigma_robot : (float, float), optional
        Flange pose noise per axis ``(rotation_rad, translation_m)``. Given: held fixed; ``(0, 0)`` takes the
        recorded poses as exact (not recommended: measurably less accurate with real robots). Omitted: estimated.
    estimate_noise : bool
        Estimate the omitted noise scales from the data (variance-component estimation). With ``False`` both
        must be given.
    reject_views : bool
        Test every view against the fit and exclude those that do not fit (see ``refine.robust``).
    alpha : float
        Significance level of the per-view innovation test (chi-square, 6 dof).
    corner_scale_limit : float
        A view whose corners' robust residual scale exceeds this many pixel sigmas is excluded.
    corner_alpha : float
        A corner whose radial residual (with its view's best camera pose) is beyond the chi-square (2 dof)
        ``1 - corner_alpha`` quantile is a gross outlier and left out (4.8 sigma by default; re-tested each round).
    ransac : bool or "auto"
        RANSAC over views on the PnP poses before the refinement; ``"auto"``: when ``T_cam_target`` is given and
        no start (X0, Y0) is.
    max_rounds : int
        Adjust / test rounds (views excluded or re-admitted between rounds).
    rng : numpy.random.Generator or int or None
        Randomness of RANSAC.
    view_dof : float or None
        Degrees of freedom of a Student-t model of each view's robot pose error (its 6 prior components as one
        block, :class:`~handeyecal.refine.robust.StudentBlocks`; the pipeline uses ``VIEW_DOF`` = 4, for real
        arms): a view whose image disagrees with its robot pose is down-weighted smoothly (``views.weight``), and
        the view test only excludes gross errors (a flange correction of ``GROSS_ROBOT_ERROR`` or more, 1 deg /
        10 mm, with a failed innovation test); needs ``robust_loss``. Its covariance errs on the safe side when the
        noise is Gaussian (about 1.2x in variance). ``None`` (default): the Gaussian prior (with ``robust_loss``
        on its components), at the Cramer-Rao bound when the noise is Gaussian, and views excluded by the test at
        ``alpha``.
    noise_start : (float, float, float), optional
        Start values of the estimated noise scales: ``(sigma_px, sigma_robot_rotation_rad,
        sigma_robot_translation_m)`` (default 0.5 px, 0.05 deg, 0.2 mm). With ``X0``, ``Y0`` and
        ``T_base_ee_start`` from a fit of more views (the leave-one-out folds, from the full fit), the adjustment
        starts near its optimum and needs a fraction of the iterations; the optimum is the same.
    T_base_ee_start : array_like, shape (N, 4, 4), optional
        Flange poses the flange corrections start from (a fit's ``RefinementResult.T_base_ee`` of these views);
        default: the recorded poses (no correction).
    priors : sequence of handeyecal.lowdof.ComponentPrior
        The user's values for translation components of X and Y, one residual row each
        (:class:`handeyecal.refine.blocks.ComponentPriorBlock`; low-DOF robots, ``handeyecal.lowdof``).

    Returns
    -------
    RefinementResult

    Raises
    ------
    InvalidInputError
        Bad shapes, a view index outside the pose stack, neither a start nor PnP poses.
    DegenerateDataError
        Fewer than 3 usable views, or data that do not determine X and Y.

    Examples
    --------
    See ``tests/test_refine_reprojection.py`` and ``benchmarks/accuracy.py`` for complete simulated runs.
    """
    t_start = time.perf_counter()
    opts = RefineOptions.of(
        robust_loss, robust_threshold, sigma_robot=sigma_robot, estimate_noise=estimate_noise,
        reject_views=reject_views, alpha=alpha, ransac=ransac, max_rounds=max_rounds, rng=rng, view_dof=view_dof,
        joints=joints, robot=robot, joint_offsets=joint_offsets, joint_offset_prior_deg=joint_offset_prior_deg,
        kinematics=kinematics, sigma_px=sigma_px, refine_intrinsics=refine_intrinsics, target_scale=target_scale,
        estimate_target_scale=estimate_target_scale, corner_scale_limit=corner_scale_limit,
        corner_alpha=corner_alpha, priors=tuple(priors),
    )
    level = _ImageRefinement(obs, T_base_ee, camera, setup, X0, Y0, T_cam_target, opts, noise_start,
                             T_base_ee_start)
    rounds = run_rounds(level, level.selection, opts.reject_views, opts.max_rounds)
    return level.result(rounds, time.perf_counter() - t_start)


class _ImageRefinement:
    """The image level's rounds (:func:`handeyecal.refine.robust.run_rounds`): the inputs checked, the start,
    the noise groups, and what carries over between rounds (X, Y, intrinsics, target scale, kinematic
    parameters, flange corrections, noise scales); selections are ``(views, corners)``."""

    def __init__(self, obs: CornerObservations, T_base_ee: ArrayLike, camera: CameraModel, setup: str,
                 X0: ArrayLike | None, Y0: ArrayLike | None, T_cam_target: ArrayLike | None,
                 opts: RefineOptions, noise_start: tuple[float, float, float] | None = None,
                 T_base_ee_start: ArrayLike | None = None) -> None:
        _check_setup(setup)
        if not isinstance(obs, CornerObservations):
            raise InvalidInputError(f"obs: expected CornerObservations, got {type(obs).__name__}")
        if not isinstance(camera, CameraModel):
            raise InvalidInputError(f"camera: expected a CameraModel, got {type(camera).__name__}")
        self.obs, self.setup, self.opts = obs, setup, opts
        self.E_rep = E_rep = as_transforms(T_base_ee, "T_base_ee")
        self.n = n = E_rep.shape[0]
        if obs.n_points and obs.view.max() >= n:
            k = int(np.argmax(obs.view))
            raise InvalidInputError(
                f"CornerObservations.view[{k}] = {int(obs.view[k])} but T_base_ee has only {n} poses", index=k
            )
        C_pnp = None
        if T_cam_target is not None:
            C_pnp = as_transforms(T_cam_target, "T_cam_target")
            if C_pnp.shape[0] != n:
                raise InvalidInputError(f"T_cam_target has {C_pnp.shape[0]} poses but T_base_ee has {n}")
        self.kin = opts.kinematic_model(E_rep)
        if C_pnp is not None and opts.target_scale != 1.0:  # PnP with the nominal size: lengths scale with it
            C_pnp = C_pnp.copy()
            C_pnp[:, :3, 3] *= opts.target_scale
        self.C_pnp = C_pnp
        s_rob = opts.sigma_robot
        if not opts.estimate_noise and (opts.sigma_px is None or s_rob is None):
            raise InvalidInputError("estimate_noise=False needs both sigma_px and sigma_robot")
        self.robot_free = robot_free = not (s_rob is not None and s_rob[0] == 0.0 and s_rob[1] == 0.0)
        if s_rob is not None and robot_free and min(s_rob) <= 0:
            raise InvalidInputError(
                f"sigma_robot: both components must be positive (or both 0 for exact robot poses), got {s_rob}"
            )
        counts = obs.counts(n)
        self.usable = counts >= 4
        self.reasons = ["" if c >= 4 else ("no corners detected" if c == 0 else f"only {c} corners (need 4)")
                        for c in counts]
        if self.usable.sum() < 3:
            raise DegenerateDataError(
                f"only {int(self.usable.sum())} views have 4 or more corners; need at least 3",
                quantity="n_views", value=float(self.usable.sum()),
            )
        if opts.ransac is True and C_pnp is None:
            raise InvalidInputError("ransac=True needs the per-view PnP poses T_cam_target")
        if X0 is None and C_pnp is None:
            raise InvalidInputError("refine_reprojection needs a start (X0, Y0) or the PnP poses T_cam_target")
        self.X, self.Y, active, self.ransac = start_values(E_rep, C_pnp, setup, self.usable, X0, Y0, opts.ransac,
                                                           opts.rng)
        self.selection = (active, np.ones(obs.n_points, bool))
        self.free, n_dist_out = _intrinsics_mask(camera, opts.refine_intrinsics)
        self.intr = _Intrinsics.from_camera(camera, n_dist_out)
        self.s_target = float(opts.target_scale)
        self.dq = np.zeros(0 if self.kin is None else self.kin.free.size)
        self.d_all = np.zeros((n, 6))
        if T_base_ee_start is not None:
            E0 = as_transforms(T_base_ee_start, "T_base_ee_start")
            if E0.shape[0] != n:
                raise InvalidInputError(f"T_base_ee_start has {E0.shape[0]} poses but T_base_ee has {n}")
            self.d_all = se3_log(invert(E_rep) @ E0)
        # noise groups: the corners, the robot's rotation and translation (given or estimated), the kinematic
        # prior (its sigma given); the problem uses those its blocks have
        sp, est, fixed = opts.sigma_px, opts.estimate_noise, s_rob is not None and robot_free
        px0, rot0, trans0 = noise_start if noise_start is not None else (0.5, np.deg2rad(0.05), 2e-4)
        if not all(np.isfinite(v) and v > 0 for v in (px0, rot0, trans0)):
            raise InvalidInputError(f"noise_start: expected three positive scales, got {noise_start}")
        self.noise = {
            "corners": NoiseGroup(sp if sp is not None else px0, sp is None and est, SIGMA_FLOORS["px"]),
            "robot.rotation": NoiseGroup(s_rob[0] if fixed else rot0, s_rob is None and est, SIGMA_FLOORS["rot"]),
            "robot.translation": NoiseGroup(s_rob[1] if fixed else trans0, s_rob is None and est,
                                            SIGMA_FLOORS["trans"]),
        }
        if self.kin is not None:
            self.noise["kinematics.prior"] = NoiseGroup(self.kin.prior_sigma, False, 0.0)
        if opts.priors:  # the user's component priors, whitened by their sigmas
            self.noise["prior.components"] = NoiseGroup(1.0, False, 0.0)
        self.corner_cut = float(chi2_ppf(1.0 - opts.corner_alpha, 2))
        self.tests: dict[str, Array] | None = None
        self.model: _ReprojectionModel | None = None
        self.idx = np.zeros(0, np.intp)

    def fit(self, selection: tuple[NDArray[np.bool_], NDArray[np.bool_]]) -> Any:
        active, corner_ok = selection
        obs, kin = self.obs, self.kin
        self.idx = idx = np.flatnonzero(active)
        local = np.full(self.n, -1, np.intp)
        local[idx] = np.arange(idx.size)
        sel = active[obs.view] & corner_ok
        self.model = model = _ReprojectionModel(
            self.setup, obs.xyz_target[sel], obs.uv[sel], local[obs.view[sel]], self.E_rep[idx], self.intr,
            self.free, self.X, self.Y, self.robot_free, self.opts.estimate_target_scale, self.s_target,
            kin.subset(idx) if kin is not None else None, self.dq, view_dof=self.opts.view_dof,
            extra=self.opts.prior_blocks(),
        )
        x0 = np.zeros(model.n_params)
        if self.robot_free:
            x0[model.ng :] = self.d_all[idx].ravel()
        state = solve(model, x0, *model.noise_arrays(self.noise), self.opts.loss, extrapolate=True)
        self.noise = model.with_scales(self.noise, state.scales)
        self.X, self.Y, self.intr, d, _ = model.unpack(state.x)
        s_prev, self.s_target = self.s_target, model.scale(state.x)
        if self.C_pnp is not None and self.s_target != s_prev:
            self.C_pnp = self.C_pnp.copy()
            self.C_pnp[:, :3, 3] *= self.s_target / s_prev
        self.dq = model.joint_offsets(state.x)
        if self.robot_free:
            self.d_all[idx] = d
        return state

    def kinematic_poses(self) -> Array:
        return self.kin.poses(self.E_rep, self.dq)[0] if self.kin is not None else self.E_rep

    def test(self, state: Any, selection: tuple[NDArray[np.bool_], NDArray[np.bool_]]
             ) -> tuple[NDArray[np.bool_], NDArray[np.bool_]]:
        active, _ = selection
        obs, n, opts = self.obs, self.n, self.opts
        cand = np.flatnonzero(self.usable)
        obs_s = obs if self.s_target == 1.0 else CornerObservations(obs.view, self.s_target * obs.xyz_target, obs.uv)
        tests = _view_tests(self.setup, obs_s, self.kinematic_poses(), cand, self.X, self.Y, self.intr,
                            self.sigma("corners"), self.sigma_robot() if self.robot_free else None,
                            opts.loss, self.C_pnp, opts.alpha, opts.corner_scale_limit,
                            cov_xy=state.cov.gg[:12, :12], in_fit=active[cand])
        if state.view_weight is not None:  # the t model weighs views that are off; only gross errors leave the fit
            tests["fail_innov"] = tests["fail_innov"] & tests["gross"]
        self.tests = tests
        passed = np.zeros(n, bool)
        passed[cand] = ~(tests["fail_innov"] | tests["fail_corner"])
        new_ok = np.ones(obs.n_points, bool)
        new_ok[tests["rows"]] = tests["z2"] <= self.corner_cut  # gross corner outliers, re-tested every round
        passed &= ~(np.bincount(obs.view[new_ok], minlength=n)[:n] < 4)
        return passed, new_ok

    def sigma(self, group: str) -> float:
        return self.noise[group].sigma

    def sigma_robot(self) -> tuple[float, float]:
        return self.sigma("robot.rotation"), self.sigma("robot.translation")

    def report(self, selection: tuple[NDArray[np.bool_], NDArray[np.bool_]]) -> tuple:
        active, corner_ok = selection
        return _view_report(self.tests, np.flatnonzero(self.usable), active, corner_ok, self.obs.view,
                            self.reasons, self.opts.alpha, self.opts.corner_scale_limit)

    def too_few(self, selection: tuple[NDArray[np.bool_], NDArray[np.bool_]]) -> DegenerateDataError:
        sp = self.opts.sigma_px
        fixed = ([f"sigma_px = {sp:g} px"] if sp is not None else []) + self.opts.fixed_robot_noise()
        return _too_few_views(selection[0], self.report(selection)[-1], fixed)

    def result(self, rounds: RoundsResult, elapsed: float) -> RefinementResult:
        """The result of the last fit on the final selection."""
        state, model, kin, n, obs = rounds.state, self.model, self.kin, self.n, self.obs
        active, corner_ok = rounds.selection
        robot_free, free, noise = self.robot_free, self.free, self.noise
        innov, pval, corr_deg, corr_mm, crms, cscale, reasons = self.report(rounds.selection)
        n_out = np.bincount(obs.view[~corner_ok], minlength=n)[:n].astype(np.intp)
        weight = active.astype(float)
        if state.view_weight is not None:  # relative to a view that fits as the noise says; 0 for views left out
            weight[self.idx] = np.minimum(state.view_weight, 1.0)
            weight[~active] = 0.0
        views = ViewDiagnostics(active, innov, pval, corr_deg, corr_mm, crms, cscale, tuple(reasons),
                                self.opts.alpha, n_out, weight)
        Cg, cols = state.cov.gg, model.cols
        shares, log_scale_cov = state.shares(np.bincount(model.group, minlength=len(model.group_names)), 12)
        s_rot, s_trans = self.sigma_robot() if robot_free else (0.0, 0.0)
        unc = Uncertainty(
            setup=self.setup, X=self.X, Y=self.Y, cov=Cg[:12, :12],
            intrinsics_names=tuple(self.intr.names[i] for i in free),
            cov_intrinsics=Cg[cols["intrinsics"], cols["intrinsics"]], sigma_px=self.sigma("corners"),
            sigma_robot_rotation_rad=s_rot, sigma_robot_translation_m=s_trans,
            cov_shares=shares, log_scale_cov=log_scale_cov,
        )
        E_kin = self.kinematic_poses()
        E_est = E_kin.copy()
        if robot_free:
            E_est[active] = E_kin[active] @ se3_exp(self.d_all[active])
        kcal = None if kin is None else kin.calibration(self.dq, Cg[cols["kinematics"], cols["kinematics"]])
        r_px = state.residuals[: 2 * model.M] * self.sigma("corners")
        by_group = model.by_group(state.redundancy)
        red = {"corners": by_group["corners"]}
        if robot_free:
            red.update(robot_rotation=by_group["robot.rotation"], robot_translation=by_group["robot.translation"])
        return RefinementResult(
            setup=self.setup, X=self.X, Y=self.Y, camera=self.intr.camera(), T_base_ee=E_est, uncertainty=unc,
            views=views, sigma_px=self.sigma("corners"), sigma_robot_rotation_rad=s_rot,
            sigma_robot_translation_m=s_trans,
            noise_estimated={"px": noise["corners"].estimate,
                             "robot": bool(robot_free and noise["robot.rotation"].estimate)},
            redundancy=red, reprojection_rms_px=float(np.sqrt(np.sum(r_px**2) / max(model.M, 1))),
            converged=state.converged, n_rounds=rounds.rounds, n_vce_iterations=rounds.n_iter,
            n_evaluations=rounds.nfev, elapsed_s=elapsed, ransac=self.ransac,
            corner_inliers=corner_ok & active[obs.view], target_scale=self.s_target,
            target_scale_sigma=(self.s_target * float(np.sqrt(np.diag(Cg)[cols["target_scale"]][0]))
                                if self.opts.estimate_target_scale else None),
            joint_offsets=None if kcal is None else kcal.joint_offsets,
            joint_offsets_sigma=None if kcal is None else kcal.joint_offsets_sigma,
            robot=None if kin is None else kin.robot, tool=None if kin is None else kin.tool, kinematics=kcal,
        )


def crlb_reprojection(
    obs: CornerObservations,
    T_base_ee_true: ArrayLike,
    camera: CameraModel,
    setup: str,
    X_true: ArrayLike,
    Y_true: ArrayLike,
    sigma_px: float,
    sigma_robot: tuple[float, float] | None,
    *,
    refine_intrinsics: bool | Sequence[str] = False,
) -> Array:
    """Cramér-Rao lower bound of (X, Y) for the reprojection model with robot pose noise.

    The inverse of the Fisher information ``J^T Sigma^-1 J`` of the same model the refinement fits (corner pixels
    with noise ``sigma_px``, flange poses with noise ``sigma_robot`` as nuisance parameters, optionally
    intrinsics), at the true parameters, with every nuisance parameter marginalised (Schur complement).

    Parameters
    ----------
    obs : CornerObservations
    T_base_ee_true : array_like, shape (N, 4, 4)
        True flange poses.
    camera : CameraModel
    setup : {"eye_in_hand", "eye_to_hand"}
    X_true, Y_true : array_like, shape (4, 4)
    sigma_px : float
        Corner noise per image axis, pixels.
    sigma_robot : (float, float) or None
        Flange noise per axis (rotation_rad, translation_m); None for exact robot poses.
    refine_intrinsics : bool or sequence of str
        Intrinsics that are unknown too.

    Returns
    -------
    ndarray, shape (12, 12)
        Lower bound on the covariance of ``(xi_X, xi_Y)`` (left tangent, rotation first).
    """
    N, _ = _crlb_normal_blocks(obs, T_base_ee_true, camera, setup, X_true, Y_true, sigma_px, sigma_robot,
                               refine_intrinsics)
    return marginal_covariance(N).gg[:12, :12]


def _crlb_normal_blocks(obs: CornerObservations, T_base_ee_true: ArrayLike, camera: CameraModel, setup: str,
                        X_true: ArrayLike, Y_true: ArrayLike, sigma_px: float,
                        sigma_robot: tuple[float, float] | None,
                        refine_intrinsics: bool | Sequence[str] = False) -> tuple[NormalBlocks, Array]:
    """The whitened normal blocks of the reprojection model at the truth (:func:`crlb_reprojection`), and each
    view's own global-global block (nv, ng, ng) (for :func:`view_information`)."""
    _check_setup(setup)
    E = as_transforms(T_base_ee_true, "T_base_ee_true")
    X = as_transforms(X_true, "X_true", single=True)
    Y = as_transforms(Y_true, "Y_true", single=True)
    free, n_out = _intrinsics_mask(camera, refine_intrinsics)
    intr = _Intrinsics.from_camera(camera, n_out)
    robot_free = sigma_robot is not None and min(sigma_robot) > 0
    model = _ReprojectionModel(setup, obs.xyz_target, obs.uv, obs.view, E, intr, free, X, Y, robot_free)
    _, Jg, Jl = model.evaluate(np.zeros(model.n_params))
    s = np.array([sigma_px, *(sigma_robot if robot_free else ())])[model.group]
    Jg = Jg / s[:, None]
    Jl = Jl / s[:, None] if robot_free else None
    S = view_indicator(model.row_view, model.nv) if robot_free else None
    N = normal_blocks(Jg, Jl, S, np.ones(model.m), model.nv)
    ng = Jg.shape[1]
    Sv = view_indicator(model.row_view, E.shape[0])  # (no kinematic prior rows here: every row is a view's)
    gg_views = np.asarray(Sv @ (Jg[:, :, None] * Jg[:, None, :]).reshape(-1, ng * ng)).reshape(-1, ng, ng)
    return N, gg_views


def view_information(
    obs: CornerObservations,
    T_base_ee_true: ArrayLike,
    camera: CameraModel,
    setup: str,
    X_true: ArrayLike,
    Y_true: ArrayLike,
    sigma_px: float,
    sigma_robot: tuple[float, float] | None,
) -> Array:
    """Each view's Fisher information on (X, Y) in the reprojection model with robot pose noise.

    The model of :func:`crlb_reprojection` (corners with noise ``sigma_px``, each view's flange pose error a
    nuisance with prior ``sigma_robot``) at the given poses. The nuisance of view i is its own, so marginalising it
    (Schur complement on the view's 6x6 block) leaves an information ``I_i`` of view i alone, and the information
    of any set of views is the sum of theirs: ``crlb_reprojection`` of a set is ``inv(sum_i I_i)``. This is what
    the pose planner (:mod:`handeyecal.plan`) adds up.

    Parameters
    ----------
    obs : CornerObservations
        The corners each view sees (``obs.view`` indexes ``T_base_ee_true``).
    T_base_ee_true : array_like, shape (N, 4, 4)
        Flange poses, metres.
    camera : CameraModel
        Intrinsics (held fixed).
    setup : {"eye_in_hand", "eye_to_hand"}
    X_true, Y_true : array_like, shape (4, 4)
        The two unknown transforms (``docs/conventions.md``), metres.
    sigma_px : float
        Corner noise per image axis, pixels.
    sigma_robot : (float, float) or None
        Flange noise per axis (rotation_rad, translation_m); None for exact robot poses.

    Returns
    -------
    ndarray, shape (N, 12, 12)
        ``I_i`` in the left tangent of ``(X, Y)``, rotation first (1/rad², 1/(rad m), 1/m²); zero for a view
        without corners.
    """
    N, gg_views = _crlb_normal_blocks(obs, T_base_ee_true, camera, setup, X_true, Y_true, sigma_px, sigma_robot)
    info = gg_views[:, :12, :12].copy()
    if N.ll.shape[0]:
        gl = N.gl[:, :12, :]
        info -= gl @ np.linalg.solve(N.ll, np.swapaxes(gl, 1, 2))
    return 0.5 * (info + np.swapaxes(info, 1, 2))
