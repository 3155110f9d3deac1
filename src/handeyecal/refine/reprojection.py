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

Jacobians are written by hand (scipy has no automatic differentiation, and finite differences would cost one
model evaluation per parameter, i.e. 6N + 12 of them per iteration); the test-suite checks each against finite
differences. The problem is solved by ``scipy.optimize.least_squares`` with a sparse Jacobian, and the covariance
of X and Y by a Schur complement over the per-view blocks (``refine.uncertainty``).

This module is part of the math core and never imports OpenCV.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import sparse, stats
from scipy.optimize import least_squares

from ..camera import FISHEYE_NAMES, PINHOLE_NAMES, CameraModel
from ..errors import DegenerateDataError, InvalidInputError
from ..formulation import SETUPS, frame_names
from ..se3 import adjoint, as_transforms, invert, se3_exp, se3_log, skew, so3_left_jacobian
from .kinematic_model import KinematicCalibration, KinematicOptions, _Kinematics, _kinematics
from .robust import (
    RansacResult,
    RobustLoss,
    StudentBlocks,
    ViewDiagnostics,
    batched_lm,
    best_closed_form,
    chi2_sf,
    masked_rho,
    ransac_views,
    row_rho,
    row_weights,
    view_indicator,
)
from .uncertainty import (
    MarginalCovariance,
    NormalBlocks,
    Uncertainty,
    marginal_covariance,
    normal_blocks,
    variance_component_information,
)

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
# Lie-group Jacobians
# ----------------------------------------------------------------------------------------------------------------
def se3_left_jacobian(xi: ArrayLike) -> Array:
    """Left Jacobian of SE(3) for twists ``xi = (omega, v)`` (..., 6), rotation first -> (..., 6, 6).

    ``exp(xi + delta) ~ exp(J_l(xi) @ delta) @ exp(xi)`` to first order in delta. Block form
    ``[[J, 0], [Q, J]]`` with J the SO(3) left Jacobian and Q Barfoot's (2017, eq. 7.86) coupling block, with
    series for small angles. The right Jacobian is ``J_l(-xi)``.
    """
    xi = np.asarray(xi, dtype=np.float64)
    w, v = xi[..., :3], xi[..., 3:]
    th = np.linalg.norm(w, axis=-1)[..., None, None]
    W, V = skew(w), skew(v)
    WV, VW = W @ V, V @ W
    WVW = WV @ W
    small = th < 1e-3
    t = np.where(small, 1.0, th)
    t2 = th * th
    c1 = np.where(small, 1 / 6 - t2 / 120, (t - np.sin(t)) / t**3)
    c2 = np.where(small, 1 / 24 - t2 / 720, (t * t + 2 * np.cos(t) - 2) / (2 * t**4))
    c3 = np.where(small, 1 / 120 - t2 / 2520, (2 * t - 3 * np.sin(t) + t * np.cos(t)) / (2 * t**5))
    Q = 0.5 * V + c1 * (WV + VW + WVW) + c2 * (W @ WV + VW @ W - 3 * WVW) + c3 * (WVW @ W + W @ WVW)
    J = so3_left_jacobian(w)
    out = np.zeros((*xi.shape[:-1], 6, 6))
    out[..., :3, :3] = J
    out[..., 3:, 3:] = J
    out[..., 3:, :3] = Q
    return out


def _act(q: Array) -> Array:
    """Derivative (..., 3, 6) of ``exp(eps) @ q`` at eps = 0 for points q (..., 3): ``[-skew(q), I]``."""
    out = np.zeros((*q.shape[:-1], 3, 6))
    out[..., :3] = -skew(q)
    out[..., 3:] = np.eye(3)
    return out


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
        uv = np.stack([fx * xd + s * yd + self.theta[2], fy * yd + self.theta[3]], axis=-1)
        Kd = np.array([[fx, s], [0.0, fy]])
        Jxy = np.zeros((M, 2, 3))
        Jxy[:, 0, 0] = 1.0 / z
        Jxy[:, 1, 1] = 1.0 / z
        Jxy[:, 0, 2] = -x / z
        Jxy[:, 1, 2] = -y / z
        KJd = np.einsum("ij,mjk->mik", Kd, Jd)
        Jp = KJd @ Jxy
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
# the kinematic chain
# ----------------------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class _ChainPoints:
    """Camera-frame points of the chain and the intermediate points their derivatives need."""

    p_cam: Array  # (M, 3)
    q_x: Array  # (M, 3) the point in X's parent frame (ee for eye-in-hand, base for eye-to-hand)
    q_y: Array  # (M, 3) the point in Y's parent frame (base / ee)
    R_x: Array  # (3, 3)
    R_e: Array  # (M, 3, 3) flange rotation of each point's view


def _chain(setup: str, X: Array, Y: Array, E: Array, p: Array, view: NDArray[np.intp]) -> _ChainPoints:
    """Camera-frame points ``p_cam`` (M, 3) of target points ``p`` (M, 3) through the chain of each point's view.

    ``E`` (nv, 4, 4) are the flange poses ``T_base_ee``; ``view`` (M,) indexes them.
    """
    RX, tX = X[:3, :3], X[:3, 3]
    RE, tE = E[view, :3, :3], E[view, :3, 3]
    q_y = p @ Y[:3, :3].T + Y[:3, 3]
    if setup == "eye_in_hand":
        q_x = np.einsum("mji,mj->mi", RE, q_y - tE)  # q_ee = inv(E) q_base
    else:
        q_x = np.einsum("mij,mj->mi", RE, q_y) + tE  # q_base = E q_ee
    return _ChainPoints((q_x - tX) @ RX, q_x, q_y, RX, RE)


def _chain_jacobians(setup: str, c: _ChainPoints, Jp: Array) -> tuple[Array, Array, Array]:
    """Derivatives (M, k, 6) of ``f(p_cam)`` for ``X <- exp(da) X``, ``Y <- exp(db) Y`` and ``E <- E exp(dd)``.

    ``Jp`` (M, k, 3) is ``df/dp_cam`` (the projection's Jacobian for pixels, the identity for points). With
    ``L = Jp R_X^T`` and the action derivative ``d(exp(e) q)/de = [-skew(q), I]`` (and ``a^T skew(q) = (a x q)^T``
    row-wise):

    - eye-in-hand, ``p_cam = R_X^T (inv(E) Y p - t_X)``: ``dX = [L x q_ee, -L]``,
      ``dY = [-(L R_E^T) x q_base, L R_E^T]``, ``dE = dX`` (``inv(E exp(d)) = exp(-d) inv(E)``);
    - eye-to-hand, ``p_cam = R_X^T (E Y p - t_X)``: ``dX = [L x q_base, -L]``, ``dY = [-(L R_E) x q_ee, L R_E]``,
      ``dE = dY``.
    """
    L = Jp @ c.R_x.T
    Ja = np.concatenate([np.cross(L, c.q_x[:, None, :]), -L], axis=-1)
    if setup == "eye_in_hand":
        LR = np.einsum("mki,mji->mkj", L, c.R_e)  # L @ R_E^T
    else:
        LR = L @ c.R_e
    Jb = np.concatenate([-np.cross(LR, c.q_y[:, None, :]), LR], axis=-1)
    return (Ja, Jb, Ja) if setup == "eye_in_hand" else (Ja, Jb, Jb)


# ----------------------------------------------------------------------------------------------------------------
# the adjustment model
# ----------------------------------------------------------------------------------------------------------------
class _ReprojectionModel:
    """Residuals and Jacobians of the joint reprojection adjustment over a subset of views.

    Parameter vector ``x = (a (6), b (6), dtheta (k), [dq (j)], [l (1)], d_0 (6), ..., d_{n-1} (6))``:
    X = exp(a) X_ref, Y = exp(b) Y_ref, theta = theta_ref + dtheta on the free intrinsics, with ``kin`` the joint
    zero offsets dq_ref + dq (:class:`_Kinematics`), with ``scale_free`` the target's length scale
    s = s_ref exp(l) (target points ``s xyz``), flange poses E_i = E_kin_i exp(d_i) (E_kin_i = E_rep_i without
    ``kin``). Rows: 2 per corner (u, v in pixels), 6 per view (the prior components d_i), then j joint-offset
    prior rows (radians). Residuals are returned in their natural units; the engine divides each group by its
    sigma. Groups: 0 corners, 1 robot rotation, 2 robot translation (without robot nuisance: none), then the
    joint-offset prior.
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
    ) -> None:
        self.setup = setup
        order = np.argsort(view, kind="stable")
        self.xyz, self.uv_obs, self.view = xyz[order], uv[order], view[order]
        self.E_rep = E_rep
        self.intr = intr
        self.free = free
        self.X_ref, self.Y_ref = X_ref, Y_ref
        self.robot_free = robot_free
        self.scale_free, self.s_ref = scale_free, float(s_ref)
        self.kin = kin
        self.nq = 0 if kin is None else kin.free.size
        self.dq_ref = np.zeros(self.nq) if dq_ref is None else np.asarray(dq_ref, dtype=np.float64).copy()
        self.M = self.xyz.shape[0]
        self.n = E_rep.shape[0]
        self.nv = self.n if robot_free else 0
        self.iq = 12 + free.size  # first joint-offset column
        self.ng = self.iq + self.nq + int(scale_free)
        m_c = 2 * self.M
        self.m = m_c + 6 * self.nv + self.nq
        prior_group = 3 if robot_free else 1
        self.group = np.concatenate([np.zeros(m_c, np.intp), np.tile([1, 1, 1, 2, 2, 2], self.nv),
                                     np.full(self.nq, prior_group, np.intp)])
        self.row_view = np.concatenate([np.repeat(self.view, 2), np.repeat(np.arange(self.nv), 6),
                                        np.zeros(self.nq if self.nv else 0, np.intp)]).astype(np.intp)
        self.corner_rows = np.zeros(self.m, bool)
        self.corner_rows[:m_c] = True
        self._prior_J = np.tile(np.eye(6), (self.nv, 1))

    @property
    def n_params(self) -> int:
        return self.ng + 6 * self.nv

    def joint_offsets(self, x: Array) -> Array:
        """The estimated joint offsets (free joints, radians) at x."""
        return self.dq_ref + x[self.iq : self.iq + self.nq]

    def kinematic_poses(self, x: Array, want_twists: bool = False) -> tuple[Array, Array | None]:
        """Flange poses before the per-view corrections (n, 4, 4), and their joint twists (n, 6, j)."""
        if self.kin is None:
            return self.E_rep, None
        return self.kin.poses(self.E_rep, self.joint_offsets(x), want_twists)

    def unpack(self, x: Array, E_kin: Array | None = None) -> tuple[Array, Array, _Intrinsics, Array, Array]:
        a, b = x[:6], x[6:12]
        theta = self.intr.theta.copy()
        theta[self.free] += x[12 : 12 + self.free.size]
        d = x[self.ng :].reshape(-1, 6) if self.nv else np.zeros((self.n, 6))
        if E_kin is None:
            E_kin = self.kinematic_poses(x)[0]
        E = E_kin @ se3_exp(d) if self.nv else E_kin
        X = se3_exp(a) @ self.X_ref if np.any(a) else self.X_ref
        Y = se3_exp(b) @ self.Y_ref if np.any(b) else self.Y_ref
        return X, Y, self.intr.with_theta(theta), d, E

    def scale(self, x: Array) -> float:
        """The target's length scale at x (1: the configured size)."""
        return self.s_ref * float(np.exp(x[self.ng - 1])) if self.scale_free else self.s_ref

    def evaluate(self, x: Array, recentred: bool = False) -> tuple[Array, Array, Array | None]:
        """Residuals (m,) and Jacobians ``Jg`` (m, ng), ``Jl`` (m, 6) (None without flange nuisance) at x.

        With ``recentred`` the global columns are derivatives with respect to a fresh left perturbation at the
        point x describes (what they become after :meth:`recentre`), not with respect to x itself.
        """
        E_kin, K = self.kinematic_poses(x, want_twists=self.nq > 0)
        X, Y, intr, d, E = self.unpack(x, E_kin)
        s = self.scale(x)
        c = _chain(self.setup, X, Y, E, s * self.xyz if s != 1.0 else self.xyz, self.view)
        uv, Jp, Jt = intr.project(c.p_cam, want_theta=self.free.size > 0)
        Ja, Jb, Jd = _chain_jacobians(self.setup, c, Jp)
        m_c = 2 * self.M
        Jg = np.empty((m_c, self.ng))
        Jg[:, :6] = Ja.reshape(-1, 6)
        Jg[:, 6:12] = Jb.reshape(-1, 6)
        if self.scale_free:  # d p / d l = s xyz: in Y's parent frame R_Y s xyz, a move like Y's translation
            Jg[:, -1] = np.einsum("mkj,mj->mk", Jb[:, :, 3:], c.q_y - Y[:3, 3]).ravel()
        if self.nq:
            # E_kin exp(h K) exp(d) = E exp(h Ad(exp(-d)) K): the joint twist seen at the corrected pose
            Kd = adjoint(se3_exp(-d)) @ K if self.nv else K
            Jg[:, self.iq : self.iq + self.nq] = np.einsum("mki,mij->mkj", Jd, Kd[self.view]).reshape(-1, self.nq)
        if np.any(x[:6]) and not recentred:  # off the reference: chain rule through exp
            Jg[:, :6] = Jg[:, :6] @ se3_left_jacobian(x[:6])
        if np.any(x[6:12]) and not recentred:
            Jg[:, 6:12] = Jg[:, 6:12] @ se3_left_jacobian(x[6:12])
        if self.free.size:
            Jg[:, 12 : 12 + self.free.size] = Jt[:, :, self.free].reshape(-1, self.free.size)
        rows_r, rows_g, rows_l = [(uv - self.uv_obs).ravel()], [Jg], []
        if self.nv:
            Jr = se3_left_jacobian(-d)  # right Jacobian of each view's correction
            rows_l += [np.einsum("mki,mij->mkj", Jd, Jr[self.view]).reshape(-1, 6), self._prior_J]
            rows_r.append(d.ravel())
            rows_g.append(np.zeros((6 * self.nv, self.ng)))
        if self.nq:  # the zero-mean prior on the joint offsets
            Jq = np.zeros((self.nq, self.ng))
            Jq[:, self.iq : self.iq + self.nq] = np.eye(self.nq)
            rows_r.append(self.joint_offsets(x))
            rows_g.append(Jq)
            if self.nv:
                rows_l.append(np.zeros((self.nq, 6)))
        return np.concatenate(rows_r), np.concatenate(rows_g), (np.concatenate(rows_l) if self.nv else None)

    def recentre(self, x: Array) -> Array:
        """Absorb the global increments into the references; return x with them zeroed."""
        X, Y, intr, _, _ = self.unpack(x)
        self.s_ref = self.scale(x)
        self.dq_ref = self.joint_offsets(x)
        self.X_ref, self.Y_ref, self.intr = X, Y, intr
        x = x.copy()
        x[: self.ng] = 0.0
        return x


# ----------------------------------------------------------------------------------------------------------------
# the engine: least squares + variance-component estimation + covariance
# ----------------------------------------------------------------------------------------------------------------
@dataclass
class _AdjustState:
    x: Array
    scales: Array
    cov: MarginalCovariance
    redundancy: Array
    weights: Array
    residuals: Array  # whitened
    n_iter: int
    nfev: int
    converged: bool
    blocks: list = field(default_factory=list)
    estimated: NDArray[np.bool_] | None = None
    view_weight: Array | None = None  # (nv,) Student-t weights of the views' robot pose blocks

    def shares(self, n_rows: Array, n: int = 12) -> tuple[Array, Array]:
        """Per-group shares (K, n, n) of the covariance of the first n global parameters, and the covariance
        (K, K) of the estimated log variance components (zero for given scales)."""
        T = np.array([self.cov.sandwich_gg(b)[:n, :n] for b in self.blocks])
        K = len(self.blocks)
        est = self.estimated if self.estimated is not None else np.zeros(K, bool)
        V = np.zeros((K, K))
        idx = np.flatnonzero(est)
        if idx.size:
            info = variance_component_information(self.cov, self.blocks, n_rows)
            sub = info[np.ix_(idx, idx)]
            try:
                V[np.ix_(idx, idx)] = np.linalg.inv(sub)
            except np.linalg.LinAlgError:
                V[np.ix_(idx, idx)] = np.linalg.pinv(sub)
        return T, V


class _Whitened:
    """Residuals, weights, gradient and per-group normal blocks at one point, for given noise scales."""

    def __init__(self, eng: _Engine, r: Array, Jg: Array, Jl: Array | None, scales: Array,
                 cap_t: bool = False) -> None:
        inv_s = 1.0 / scales[eng.group]
        self.rs = r * inv_s
        Jgs = Jg * inv_s[:, None]
        Jls = Jl * inv_s[:, None] if Jl is not None else None
        self.w = row_weights(eng.loss, eng.robust_rows, self.rs)
        rho = row_rho(eng.loss, eng.robust_rows, self.rs)
        self.view_weight = None
        if eng.t_blocks is not None:
            tb = eng.t_blocks
            q = tb.mahalanobis2(self.rs)
            self.view_weight = tb.weights(q)
            self.w[tb.rows] = (tb.relative_weights(q) if cap_t else self.view_weight)[tb.view]
            rho[tb.rows] = 0.0
            self.cost = float(np.sum(rho) + np.sum(tb.rho(q)))
        else:
            self.cost = float(np.sum(rho))
        wr = self.w * self.rs
        self.grad_g = Jgs.T @ wr
        self.grad_l = np.asarray(eng.S @ (wr[:, None] * Jls)) if eng.nv else np.zeros((0, 6))
        self.blocks = [
            normal_blocks(Jgs[sel], Jls[sel] if eng.nv else None, Sg, self.w[sel], eng.nv)
            for sel, Sg in zip(eng.sel, eng.S_groups, strict=True)
        ]
        N = self.blocks[0]
        for b in self.blocks[1:]:
            N = N + b
        self.N = N

class _Engine:
    def __init__(self, model, loss: RobustLoss | None, robust_rows: NDArray[np.bool_], n_groups: int,
                 t_blocks: StudentBlocks | None = None) -> None:
        self.model = model
        self.loss = loss
        self.t_blocks = t_blocks
        if t_blocks is not None:
            robust_rows = robust_rows & ~t_blocks.rows
        self.robust_rows = robust_rows
        self.group = model.group
        self.nv = model.nv
        self.G = n_groups
        self.sel = [model.group == g for g in range(n_groups)]
        self.S = view_indicator(model.row_view, model.nv) if model.nv else None
        self.S_groups = [self.S[:, s] if model.nv else None for s in self.sel]
        self.n_per_group = np.array([s.sum() for s in self.sel])
        self.robust_group = np.array([loss is not None and bool(robust_rows[s].any()) for s in self.sel])
        self.t_group = np.array([t_blocks is not None and bool(t_blocks.rows[s].any()) for s in self.sel])

    def vce(self, wh: _Whitened, scales: Array, estimate, floors, cov: MarginalCovariance) -> tuple[Array, Array]:
        """Förstner's variance-component update; returns (new scales, redundancies).

        Groups on a robust loss use the trimmed, weighted sum of squares (``RobustLoss.scale_terms``) with its
        Gaussian consistency factor at the group's residual spread ``sqrt(red / n)``.
        """
        red = np.array([self.n_per_group[g] - cov.trace_with(wh.blocks[g]) for g in range(self.G)])
        new = scales.copy()
        num = np.zeros(self.G)
        for g in range(self.G):
            s = self.sel[g]
            if self.t_group[g]:  # EM for the Student-t scale: the weighted sum of squares
                num[g] = float(np.sum(wh.w[s] * wh.rs[s] ** 2))
            elif self.robust_group[g]:
                num[g] = float(np.sum(self.loss.scale_terms(wh.rs[s]))) / self.loss.kappa(
                    np.sqrt(max(red[g], 1e-9) / self.n_per_group[g]))
            else:
                num[g] = float(np.sum(wh.rs[s] ** 2))
        idx = np.flatnonzero(estimate & (red > 0.5))
        if idx.size == 0:
            return new, red
        # Fisher scoring on the restricted likelihood of theta = log s²: score_k = (num_k - red_k) / 2, step
        # I^-1 score with the full information (Förstner's iteration is its diagonal approximation, which crawls
        # along the ridge where two groups explain the same residuals), each step capped at a factor e in s².
        # Where the scoring step disagrees in sign with Förstner's (robust weights and trimming make the score
        # jump when an outlier crosses the trim), Förstner's own step is taken: it is the safe fixed-point update.
        # A group already at its fixed point (Förstner's step below 2 % in s²) has a sign that is round-off: it
        # does not veto the scoring step (measured at the pose level, where robot and camera rotation noise share
        # a ridge: vetoed, Förstner crawled along it for 100 iterations; with this, 13-16).
        forstner = np.log(np.maximum(num[idx], 1e-30) / red[idx])
        score = 0.5 * (num[idx] - red[idx])
        info = variance_component_information(cov, wh.blocks, self.n_per_group)[np.ix_(idx, idx)]
        try:
            step = np.linalg.solve(info, score)
        except np.linalg.LinAlgError:
            step = forstner
        if not (np.all(np.isfinite(step)) and np.all((np.sign(step) == np.sign(forstner)) | (abs(forstner) < 0.02))):
            step = forstner
        # Student-t groups: their weights move with the scale, which the score above ignores (it cycles between
        # two values where the group is weakly determined); the EM step is the monotone fixed-point update
        t = self.t_group[idx]
        step[t] = forstner[t]
        step = np.clip(step, -1.0, 1.0)
        new[idx] = np.maximum(scales[idx] * np.exp(0.5 * step), floors[idx])
        return new, red


def _schur_step(N: NormalBlocks, grad_g: Array, grad_l: Array, lam: float) -> tuple[Array, Array]:
    """Levenberg-Marquardt step of a block-arrow system, solved by the Schur complement on the view blocks."""
    A = N.gg + lam * np.diag(np.diag(N.gg) + 1e-12)
    if N.ll.shape[0] == 0:
        return np.linalg.solve(A, -grad_g), np.zeros((0, 6))
    diag_l = np.einsum("vii->vi", N.ll) + 1e-12
    D = N.ll + lam * diag_l[:, :, None] * np.eye(6)
    Dinv = np.linalg.inv(D)
    G = N.gl @ Dinv
    Sc = A - np.tensordot(G, N.gl, axes=([0, 2], [0, 2]))
    rhs = -grad_g + np.tensordot(G, grad_l, axes=([0, 2], [0, 1]))
    d = np.sqrt(np.clip(np.diag(Sc), 1e-300, None))
    dg = np.linalg.solve(Sc / np.outer(d, d), rhs / d) / d
    dl = -(Dinv @ (grad_l + np.swapaxes(N.gl, 1, 2) @ dg)[:, :, None])[:, :, 0]
    return dg, dl


def _adjust(
    model,
    x0: Array,
    scales0: Array,
    estimate: NDArray[np.bool_],
    floors: Array,
    loss: RobustLoss | None,
    robust_rows: NDArray[np.bool_],
    *,
    solver: str = "schur",
    max_iter: int = 100,
    vce_tol: float = 1e-3,
    param_names: tuple[str, ...] | None = None,
    t_blocks: StudentBlocks | None = None,
) -> _AdjustState:
    """Robust weighted least squares with the noise scales estimated by variance-component estimation.

    ``model`` provides ``ng, nv, m, group, row_view, evaluate(x) -> (r, Jg, Jl), recentre(x) -> x``. The scales
    are updated with Förstner's formula ``s_k² <- s_k² * sum_{j in k} w_j r~_j² / (kappa_k * red_k)`` (r~ the
    whitened residuals, w their robust weights, kappa the loss's Gaussian consistency factor,
    ``red_k = n_k - tr(N^-1 N_k)`` the group's redundancy) until they change by less than ``vce_tol`` (relative).

    ``solver="schur"`` (default) interleaves the scale updates with Levenberg-Marquardt steps solved by a Schur
    complement on the per-view blocks: exact steps in O(N), about 10-30 evaluations in all. It is written here
    because scipy has no block-sparse solver: ``least_squares`` on the same sparse Jacobian (``solver="scipy"``,
    trust-region with LSMR, kept for cross-checks) needs roughly 80 evaluations per solve and one solve per scale
    update, about 50x slower at 20 views (measured); its dense exact mode does an SVD of the whole Jacobian per
    step.
    """
    if solver == "scipy":
        if t_blocks is not None:
            raise InvalidInputError("solver='scipy' has no Student-t view blocks: use solver='schur'")
        return _adjust_scipy(model, x0, scales0, estimate, floors, loss, robust_rows, max_vce=max_iter,
                             vce_tol=vce_tol, param_names=param_names)
    if solver != "schur":
        raise InvalidInputError(f"solver: expected 'schur' or 'scipy', got {solver!r}")
    eng = _Engine(model, loss, robust_rows, scales0.size, t_blocks)
    ng = model.ng
    scales = scales0.astype(float).copy()
    x = model.recentre(x0)
    r, Jg, Jl = model.evaluate(x)
    nfev = 1
    wh = _Whitened(eng, r, Jg, Jl, scales)
    lam = 1e-4
    converged = False
    cov = marginal_covariance(wh.N, param_names)
    red = np.zeros(scales.size)
    gn_done = False
    # A scale whose group keeps less than one degree of freedom (redundancy < 1) for 3 iterations is not
    # determined by the data (its likelihood is flat, often drifting to the boundary 0 when two groups explain
    # the same residuals): it is frozen there. It still counts as estimated for the predictive regions.
    active_est = estimate.copy()
    starved = np.zeros(scales.size, int)
    for it in range(max_iter):
        # scale update at the current point
        vce_ok = True
        if active_est.any() and it > 0:
            new, red = eng.vce(wh, scales, active_est, floors, cov)
            starved = np.where(active_est & (red < 1.0), starved + 1, 0)
            freeze = starved >= 3
            if freeze.any():
                active_est &= ~freeze
                new[freeze] = scales[freeze]
            at_floor = (new <= floors * (1 + 1e-12)) & (scales <= floors * (1 + 1e-12))
            vce_ok = bool(np.all((np.abs(np.log(new / scales)) < vce_tol) | ~active_est | at_floor))
            if not np.array_equal(new, scales):
                scales = new
                wh = _Whitened(eng, r, Jg, Jl, scales)
        if gn_done and vce_ok:
            converged = True
            break
        if not active_est.any() and gn_done:
            converged = True
            break
        # Levenberg-Marquardt step with the current scales
        accepted = False
        for _ in range(12):
            dg, dl = _schur_step(wh.N, wh.grad_g, wh.grad_l, lam)
            xt = x.copy()
            xt[:ng] += dg
            if model.nv:
                xt[ng:] += dl.ravel()
            rt, Jgt, Jlt = model.evaluate(xt, recentred=True)
            nfev += 1
            wt = _Whitened(eng, rt, Jgt, Jlt, scales)
            if np.isfinite(wt.cost) and wt.cost <= wh.cost:
                accepted = True
                break
            lam *= 10.0
        if not accepted:
            gn_done = True  # no descent possible: at the optimum to machine precision
            if not active_est.any():
                converged = True
                break
            continue
        decrease = wh.cost - wt.cost
        x = model.recentre(xt)
        r, Jg, Jl = rt, Jgt, Jlt
        wh = wt
        lam = max(lam * 0.3, 1e-10)
        cov = marginal_covariance(wh.N, param_names)
        step = max(float(np.max(np.abs(dg))), float(np.max(np.abs(dl))) if dl.size else 0.0)
        gn_done = decrease <= 1e-10 * max(wh.cost, 1e-30) or step < 1e-13
        if gn_done and not active_est.any():
            converged = True
            break
    cov = marginal_covariance(wh.N, param_names)
    if estimate.any():
        _, red = eng.vce(wh, scales, estimate, floors, cov)
    else:
        red = np.array([eng.n_per_group[g] - cov.trace_with(wh.blocks[g]) for g in range(eng.G)])
    blocks = wh.blocks
    if t_blocks is not None:
        # The reported covariance counts a view's robot pose for at most what the Gaussian model with the same
        # scale would: the t's IRLS weights exceed 1 for views that fit better than typical ((nu + p) / nu at a
        # perfect fit), which is not information (with Gaussian noise the 95 % region covered 87 % of 60 seeds
        # with them). With the cap the t model errs on the safe side on Gaussian data: mean Mahalanobis^2 / dof
        # 0.84 over 200 seeds (covariance about 1.2x the true one; tests/test_stability.py). A sandwich (the t's
        # expected Fisher information as bread, the blocks' observed scores as meat) gave the same figure.
        wc = _Whitened(eng, r, Jg, Jl, scales, cap_t=True)
        cov, blocks = marginal_covariance(wc.N, param_names), wc.blocks
    return _AdjustState(x, scales, cov, red, wh.w, wh.rs, it + 1, nfev, converged, blocks, estimate.copy(),
                        wh.view_weight)


def _adjust_scipy(model, x0, scales0, estimate, floors, loss, robust_rows, *, max_vce, vce_tol, param_names):
    """``scipy.optimize.least_squares`` (trust region, sparse Jacobian, LSMR) nested in the scale iteration."""
    eng = _Engine(model, loss, robust_rows, scales0.size)
    ng, nv, m = model.ng, model.nv, model.m
    if nv:
        width = ng + 6
        indptr = np.arange(m + 1) * width
        cols = np.empty((m, width), np.intp)
        cols[:, :ng] = np.arange(ng)
        cols[:, ng:] = ng + 6 * model.row_view[:, None] + np.arange(6)
        indices = cols.ravel()
    n_par = ng + 6 * nv
    rho = masked_rho(loss, robust_rows)
    scales = scales0.astype(float).copy()
    x = model.recentre(x0)
    nfev = 0
    converged = False
    for it in range(max_vce):
        inv_s = 1.0 / scales[model.group]
        cache: dict = {}

        def ev(xx, cache=cache):
            key = xx.tobytes()
            if cache.get("key") != key:
                cache["key"] = key
                cache["val"] = model.evaluate(xx)
            return cache["val"]

        def fun(xx, inv_s=inv_s):
            return ev(xx)[0] * inv_s

        def jac(xx, inv_s=inv_s):
            _, Jg, Jl = ev(xx)
            if not nv:
                return Jg * inv_s[:, None]
            data = np.concatenate([Jg, Jl], axis=1) * inv_s[:, None]
            return sparse.csr_matrix((data.ravel(), indices, indptr), shape=(m, n_par))

        dense = n_par <= 300  # small problems: the exact (SVD) trust-region step; large: LSMR on the sparse J
        sol = least_squares(
            fun, x, jac=(lambda xx, j=jac: j(xx).toarray()) if (nv and dense) else jac, method="trf", loss=rho,
            x_scale="jac", tr_solver="exact" if (dense or not nv) else "lsmr",
            ftol=1e-14, xtol=1e-14, gtol=1e-14, max_nfev=500,
        )
        nfev += sol.nfev
        x = model.recentre(sol.x)
        r, Jg, Jl = model.evaluate(x)
        wh = _Whitened(eng, r, Jg, Jl, scales)
        cov = marginal_covariance(wh.N, param_names)
        new, red = eng.vce(wh, scales, estimate, floors, cov)
        at_floor = (new <= floors * (1 + 1e-12)) & (scales <= floors * (1 + 1e-12))
        done = bool(np.all((np.abs(np.log(new / scales)) < vce_tol) | ~estimate | at_floor))
        state = _AdjustState(x, scales.copy(), cov, red, wh.w, wh.rs, it + 1, nfev, done, wh.blocks,
                             estimate.copy())
        if done:
            converged = True
            break
        scales = new
    state.converged = converged
    return state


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
        "fail_innov": innovation > stats.chi2.ppf(1.0 - alpha, 6),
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


def _loss(robust_loss: str | RobustLoss | None, threshold: float) -> RobustLoss | None:
    if robust_loss is None or isinstance(robust_loss, RobustLoss):
        return robust_loss
    return RobustLoss(str(robust_loss), threshold)


def _robot_sigma(sigma_robot) -> tuple[float, float] | None:
    if sigma_robot is None:
        return None
    s = np.asarray(sigma_robot, dtype=float).ravel()
    if s.shape != (2,) or not np.isfinite(s).all() or (s < 0).any():
        raise InvalidInputError(
            f"sigma_robot: expected (rotation_rad, translation_m), both >= 0, got {np.array2string(s)}"
        )
    return float(s[0]), float(s[1])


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


def _fixed_robot_noise(s_rob: tuple[float, float] | None) -> list[str]:
    """``["sigma_robot = ... deg / ... mm"]`` when the caller fixed the robot noise (radians, metres), else []."""
    return [] if s_rob is None else [f"sigma_robot = {np.rad2deg(s_rob[0]):g} deg / {1e3 * s_rob[1]:g} mm"]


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
    _check_setup(setup)
    if not isinstance(obs, CornerObservations):
        raise InvalidInputError(f"obs: expected CornerObservations, got {type(obs).__name__}")
    if not isinstance(camera, CameraModel):
        raise InvalidInputError(f"camera: expected a CameraModel, got {type(camera).__name__}")
    E_rep = as_transforms(T_base_ee, "T_base_ee")
    n = E_rep.shape[0]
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
    loss = _loss(robust_loss, robust_threshold)
    s_rob = _robot_sigma(sigma_robot)
    kin = _kinematics(joints, robot, joint_offsets, joint_offset_prior_deg, E_rep, kinematics)
    if not (np.isfinite(target_scale) and target_scale > 0):
        raise InvalidInputError(f"target_scale: expected a positive number, got {target_scale!r}")
    if C_pnp is not None and target_scale != 1.0:  # PnP with the nominal size: lengths scale with the target
        C_pnp = C_pnp.copy()
        C_pnp[:, :3, 3] *= target_scale
    if sigma_px is not None and not (np.isfinite(sigma_px) and sigma_px > 0):
        raise InvalidInputError(f"sigma_px: expected a positive number of pixels, got {sigma_px}")
    if not estimate_noise and (sigma_px is None or s_rob is None):
        raise InvalidInputError("estimate_noise=False needs both sigma_px and sigma_robot")
    robot_free = not (s_rob is not None and s_rob[0] == 0.0 and s_rob[1] == 0.0)
    if s_rob is not None and robot_free and min(s_rob) <= 0:
        raise InvalidInputError(
            f"sigma_robot: both components must be positive (or both 0 for exact robot poses), got {s_rob}"
        )

    counts = obs.counts(n)
    usable = counts >= 4
    reasons = ["" if c >= 4 else ("no corners detected" if c == 0 else f"only {c} corners (need 4)")
               for c in counts]
    if usable.sum() < 3:
        raise DegenerateDataError(
            f"only {int(usable.sum())} views have 4 or more corners; need at least 3",
            quantity="n_views", value=float(usable.sum()),
        )

    # start values and initial view set -----------------------------------------------------------------------
    ransac_res = None
    do_ransac = (ransac is True) or (ransac == "auto" and C_pnp is not None and X0 is None)
    if ransac is True and C_pnp is None:
        raise InvalidInputError("ransac=True needs the per-view PnP poses T_cam_target")
    active = usable.copy()
    if do_ransac:
        idx = np.flatnonzero(usable)
        ransac_res = ransac_views(E_rep[idx], C_pnp[idx], setup, rng=rng)
        active = np.zeros(n, bool)
        active[idx[ransac_res.inliers]] = True
        if X0 is None:
            X0, Y0 = ransac_res.X, ransac_res.Y
    elif X0 is None:
        if C_pnp is None:
            raise InvalidInputError("refine_reprojection needs a start (X0, Y0) or the PnP poses T_cam_target")
        res0 = best_closed_form(E_rep[usable], C_pnp[usable], setup)
        X0, Y0 = res0.X, res0.Y
    if X0 is None or Y0 is None:
        raise InvalidInputError("X0 and Y0 must be given together")
    X = as_transforms(X0, "X0", single=True)
    Y = as_transforms(Y0, "Y0", single=True)

    free, n_dist_out = _intrinsics_mask(camera, refine_intrinsics)
    intr = _Intrinsics.from_camera(camera, n_dist_out)
    names = ("X.rx", "X.ry", "X.rz", "X.tx", "X.ty", "X.tz", "Y.rx", "Y.ry", "Y.rz", "Y.tx", "Y.ty", "Y.tz",
             *(intr.names[i] for i in free),
             *(kin.names if kin is not None else ()),
             *(("target.log_scale",) if estimate_target_scale else ()))
    s_target = float(target_scale)
    dq_est = np.zeros(0 if kin is None else kin.free.size)

    # noise scales: corners, robot rotation, robot translation
    scales = np.array([
        sigma_px if sigma_px is not None else 0.5,
        s_rob[0] if s_rob is not None and robot_free else np.deg2rad(0.05),
        s_rob[1] if s_rob is not None and robot_free else 2e-4,
    ])
    estimate = np.array([sigma_px is None, s_rob is None, s_rob is None]) & estimate_noise
    floors = np.array([SIGMA_FLOORS["px"], SIGMA_FLOORS["rot"], SIGMA_FLOORS["trans"]])
    if not robot_free:
        scales, estimate, floors = scales[:1], estimate[:1], floors[:1]
    if kin is not None and kin.free.size:  # the joint-offset prior: a group of its own, with its sigma given
        scales, estimate, floors = np.r_[scales, kin.prior_sigma], np.r_[estimate, False], np.r_[floors, 0.0]

    d_all = np.zeros((n, 6))
    corner_ok = np.ones(obs.n_points, bool)
    corner_cut = float(stats.chi2.ppf(1.0 - corner_alpha, 2))
    seen: list[bytes] = []
    total_vce = total_eval = 0
    tests = None
    converged = False
    state = model = None
    rounds = 0
    for _ in range(max_rounds):
        rounds += 1
        if active.sum() < 3:
            why = _view_report(tests, np.flatnonzero(usable), active, corner_ok, obs.view, reasons, alpha,
                               corner_scale_limit)[-1]
            fixed = ([f"sigma_px = {sigma_px:g} px"] if sigma_px is not None else []) + _fixed_robot_noise(s_rob)
            raise _too_few_views(active, why, fixed)
        idx = np.flatnonzero(active)
        local = np.full(n, -1, np.intp)
        local[idx] = np.arange(idx.size)
        sel = active[obs.view] & corner_ok
        model = _ReprojectionModel(setup, obs.xyz_target[sel], obs.uv[sel], local[obs.view[sel]], E_rep[idx],
                                   intr, free, X, Y, robot_free, estimate_target_scale, s_target,
                                   kin.subset(idx) if kin is not None else None, dq_est)
        robust_rows = model.corner_rows | (loss is not None)  # the prior rows are robust too
        t_blocks = None
        if view_dof is not None and robot_free and loss is not None:  # each view's flange prior: one t block
            t_rows = np.zeros(model.m, bool)
            t_rows[2 * model.M : 2 * model.M + 6 * model.nv] = True
            t_blocks = StudentBlocks(t_rows, np.repeat(np.arange(model.nv), 6), model.nv, float(view_dof))
        x0 = np.zeros(model.n_params)
        if robot_free:
            x0[model.ng:] = d_all[idx].ravel()
        state = _adjust(model, x0, scales, estimate, floors, loss, robust_rows, param_names=names,
                        t_blocks=t_blocks)
        total_vce += state.n_iter
        total_eval += state.nfev
        converged = state.converged
        X, Y, intr_fit, d, _ = model.unpack(state.x)
        intr = intr_fit
        s_prev, s_target = s_target, model.scale(state.x)
        dq_est = model.joint_offsets(state.x)
        E_kin = kin.poses(E_rep, dq_est)[0] if kin is not None else E_rep
        if robot_free:
            d_all[idx] = d
        scales = state.scales
        if not reject_views:
            break
        cand = np.flatnonzero(usable)
        obs_s = obs if s_target == 1.0 else CornerObservations(obs.view, s_target * obs.xyz_target, obs.uv)
        if C_pnp is not None and s_target != s_prev:
            C_pnp = C_pnp.copy()
            C_pnp[:, :3, 3] *= s_target / s_prev
        tests = _view_tests(setup, obs_s, E_kin, cand, X, Y, intr, float(scales[0]),
                            (float(scales[1]), float(scales[2])) if robot_free else None,
                            loss, C_pnp, alpha, corner_scale_limit, cov_xy=state.cov.gg[:12, :12],
                            in_fit=active[cand])
        if t_blocks is not None:  # the t model weighs views that are off; only gross errors leave the fit
            tests["fail_innov"] = tests["fail_innov"] & tests["gross"]
        passed = np.zeros(n, bool)
        passed[cand] = ~(tests["fail_innov"] | tests["fail_corner"])
        new_ok = np.ones(obs.n_points, bool)
        new_ok[tests["rows"]] = tests["z2"] <= corner_cut  # gross corner outliers, re-tested every round
        few = np.bincount(obs.view[new_ok], minlength=n)[:n] < 4
        passed &= ~few
        if (passed == active).all() and (new_ok == corner_ok).all():
            break
        key = passed.tobytes() + new_ok.tobytes()
        if key in seen:
            break
        seen.append(active.tobytes() + corner_ok.tobytes())
        active, corner_ok = passed, new_ok

    # diagnostics ------------------------------------------------------------------------------------------------
    innov, pval, corr_deg, corr_mm, crms, cscale, reasons = _view_report(
        tests, np.flatnonzero(usable), active, corner_ok, obs.view, reasons, alpha, corner_scale_limit
    )
    n_out = np.bincount(obs.view[~corner_ok], minlength=n)[:n].astype(np.intp)
    weight = active.astype(float)
    if state.view_weight is not None:  # relative to a view that fits as the noise says; 0 for views left out
        weight[idx] = np.minimum(state.view_weight, 1.0)
        weight[~active] = 0.0
    views = ViewDiagnostics(active, innov, pval, corr_deg, corr_mm, crms, cscale, tuple(reasons), alpha, n_out,
                            weight)

    # uncertainty ------------------------------------------------------------------------------------------------
    cov = state.cov
    Cg = cov.gg
    shares, log_scale_cov = state.shares(np.bincount(model.group, minlength=scales.size), 12)
    unc = Uncertainty(
        setup=setup, X=X, Y=Y, cov=Cg[:12, :12],
        intrinsics_names=tuple(intr.names[i] for i in free),
        cov_intrinsics=Cg[12 : 12 + free.size, 12 : 12 + free.size],
        sigma_px=float(scales[0]),
        sigma_robot_rotation_rad=float(scales[1]) if robot_free else 0.0,
        sigma_robot_translation_m=float(scales[2]) if robot_free else 0.0,
        cov_shares=shares, log_scale_cov=log_scale_cov,
    )
    E_kin = kin.poses(E_rep, dq_est)[0] if kin is not None else E_rep
    E_est = E_kin.copy()
    if robot_free:
        E_est[active] = E_kin[active] @ se3_exp(d_all[active])
    offsets = offsets_sigma = kcal = None
    if kin is not None:
        kcal = kin.calibration(dq_est, Cg[model.iq : model.iq + model.nq, model.iq : model.iq + model.nq])
        offsets, offsets_sigma = kcal.joint_offsets, kcal.joint_offsets_sigma
    r_px = state.residuals[: 2 * model.M] * scales[0]
    rms = float(np.sqrt(np.sum(r_px**2) / max(model.M, 1)))
    red = {"corners": float(state.redundancy[0])}
    if robot_free:
        red.update(robot_rotation=float(state.redundancy[1]), robot_translation=float(state.redundancy[2]))
    return RefinementResult(
        setup=setup, X=X, Y=Y, camera=intr.camera(), T_base_ee=E_est, uncertainty=unc, views=views,
        sigma_px=float(scales[0]),
        sigma_robot_rotation_rad=float(scales[1]) if robot_free else 0.0,
        sigma_robot_translation_m=float(scales[2]) if robot_free else 0.0,
        noise_estimated={"px": bool(estimate[0]), "robot": bool(robot_free and estimate[1])},
        redundancy=red, reprojection_rms_px=rms, converged=converged, n_rounds=rounds,
        n_vce_iterations=total_vce, n_evaluations=total_eval, elapsed_s=time.perf_counter() - t_start,
        ransac=ransac_res, corner_inliers=corner_ok & active[obs.view],
        target_scale=s_target,
        target_scale_sigma=s_target * float(np.sqrt(Cg[-1, -1])) if estimate_target_scale else None,
        joint_offsets=offsets, joint_offsets_sigma=offsets_sigma, robot=None if kin is None else kin.robot,
        tool=None if kin is None else kin.tool, kinematics=kcal,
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
    N: NormalBlocks = normal_blocks(Jg, Jl, S, np.ones(model.m), model.nv)
    return marginal_covariance(N).gg[:12, :12]

