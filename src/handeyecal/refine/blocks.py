"""Parameter blocks, residual blocks and the problem that assembles them (the refinements' factor graph).

Both refinements (:mod:`handeyecal.refine.reprojection` on corner pixels, :mod:`handeyecal.refine.posegraph` on
target poses) are one weighted least-squares problem built the way Ceres and GTSAM build theirs:

- **parameter blocks** (:class:`SE3Parameter` for X and Y, :class:`VectorParameter` for joint offsets or DH
  changes, :class:`LogScaleParameter` for the target's length scale, ``reprojection.IntrinsicsParameter``): a
  value, a tangent increment and its chain rule; a block of size 0 is held at its value;
- the **flange poses** of the views, ``E_i = E_kin_i(dq) @ exp(d_i)``: the recorded poses corrected by the
  kinematic parameters (if any) and by a per-view right perturbation ``d_i`` (the nuisance parameters, 6 per
  view, which the solver eliminates by the Schur complement);
- **residual blocks** (:class:`RobotPosePrior`, :class:`KinematicPrior`, ``reprojection.CornerBlock``,
  ``posegraph.TrackerPoseBlock``): rows with their Jacobians with respect to the parameter blocks they read, to
  the flange pose of each row's view, or to the view's ``d`` directly, and their noise model: a noise group
  per row (one scale per group, given or estimated by the solver), robust or not, and optionally a Student-t
  model over each view's rows.

:class:`Problem` lays the blocks out in one parameter vector ``x = (globals..., d_0, ..., d_{n-1})`` and one
row vector, and evaluates ``r, Jg, Jl`` (residuals in their natural units, the Jacobian's global columns and its
6 per-view columns) for :mod:`handeyecal.refine.solver`. A new error model is a new residual (or parameter)
block; the solver and the covariance do not change.

Jacobians are written by hand (scipy has no automatic differentiation, and finite differences would cost one
model evaluation per parameter); the test-suite checks each against finite differences.

This module is part of the math core and never imports OpenCV.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..se3 import adjoint, se3_exp, skew, so3_left_jacobian
from .kinematic_model import _Kinematics
from .robust import StudentBlocks

Array = NDArray[np.float64]

__all__ = [
    "ComponentPriorBlock",
    "KinematicPrior",
    "Linearization",
    "LogScaleParameter",
    "NoiseGroup",
    "ParameterBlock",
    "Problem",
    "ResidualBlock",
    "RobotPosePrior",
    "SE3Parameter",
    "State",
    "VectorParameter",
    "se3_left_jacobian",
]


# ----------------------------------------------------------------------------------------------------------------
# Lie-group Jacobians and the kinematic chain (shared by the image and the pose level)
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
    # stacked (1, 3) @ (3, 3) products: numpy's matmul loop, about twice as fast as einsum's on small stacks
    if setup == "eye_in_hand":
        q_x = (q_y - tE)[:, None, :] @ RE  # q_ee = inv(E) q_base: rows (R_E^T v)^T = v^T R_E
    else:
        q_x = q_y[:, None, :] @ np.swapaxes(RE, 1, 2) + tE[:, None, :]  # q_base = E q_ee
    q_x = q_x[:, 0, :]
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
    M, k = Jp.shape[0], Jp.shape[1]
    L = (Jp.reshape(-1, 3) @ c.R_x.T).reshape(M, k, 3)  # one BLAS product for all rows
    Ja = np.empty((M, k, 6))
    _cross_rows(L, c.q_x, Ja[..., :3])
    np.negative(L, out=Ja[..., 3:])
    Jb = np.empty((M, k, 6))
    LR = Jb[..., 3:]
    np.matmul(L, np.swapaxes(c.R_e, 1, 2) if setup == "eye_in_hand" else c.R_e, out=LR)  # L R_E^T or L R_E
    _cross_rows(LR, c.q_y, Jb[..., :3])
    np.negative(Jb[..., :3], out=Jb[..., :3])
    return (Ja, Jb, Ja) if setup == "eye_in_hand" else (Ja, Jb, Jb)


def _cross_rows(L: Array, q: Array, out: Array) -> None:
    """``out[m, j] = L[m, j] x q[m]`` for ``L`` (M, k, 3) and ``q`` (M, 3), written into ``out`` (M, k, 3): the
    components of ``np.cross``, without its broadcasting and temporaries."""
    q0, q1, q2 = q[:, None, 0], q[:, None, 1], q[:, None, 2]
    L0, L1, L2 = L[..., 0], L[..., 1], L[..., 2]
    np.subtract(L1 * q2, L2 * q1, out=out[..., 0])
    np.subtract(L2 * q0, L0 * q2, out=out[..., 1])
    np.subtract(L0 * q1, L1 * q0, out=out[..., 2])


# ----------------------------------------------------------------------------------------------------------------
# parameter blocks
# ----------------------------------------------------------------------------------------------------------------
class ParameterBlock(Protocol):
    """A global parameter: its value at a tangent increment ``dx`` (size,) and the increment's chain rule.

    ``chain(dx)`` is the (size, size) derivative of the perturbation at ``value(dx)`` with respect to ``dx``
    (residual blocks differentiate with respect to the former), or None for the identity; ``recentre(dx)``
    absorbs the increment into the block's reference value, so that the increment is 0 again.
    """

    name: str

    @property
    def size(self) -> int: ...

    @property
    def names(self) -> tuple[str, ...]: ...

    def value(self, dx: Array) -> Any: ...

    def chain(self, dx: Array) -> Array | None: ...

    def recentre(self, dx: Array) -> None: ...


class SE3Parameter:
    """A rigid transform (4, 4) with a left perturbation ``exp(dx) @ T_ref``, ``dx = (omega, v)`` (rad, m)."""

    size = 6

    def __init__(self, name: str, T_ref: Array) -> None:
        self.name = name
        self.ref = T_ref

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(f"{self.name}.{a}" for a in ("rx", "ry", "rz", "tx", "ty", "tz"))

    def value(self, dx: Array) -> Array:
        return _exp_one(dx) @ self.ref if np.any(dx) else self.ref

    def chain(self, dx: Array) -> Array | None:
        return se3_left_jacobian(dx) if np.any(dx) else None

    def recentre(self, dx: Array) -> None:
        self.ref = self.value(dx)


def _exp_one(xi: Array) -> Array:
    """``se3_exp`` of one twist (6,) -> (4, 4), by Rodrigues' formula with series for small angles.

    The solver takes it twice per evaluation (X and Y) and twice per recentring; ``se3_exp`` goes through scipy's
    ``Rotation`` (a quaternion), whose per-call overhead was several times the arithmetic. Equal to it to
    round-off (``tests/test_blocks.py``).
    """
    w, v = xi[:3], xi[3:]
    t2 = float(w @ w)
    t = np.sqrt(t2)
    if t < 1e-4:
        a, b, c = 1.0 - t2 / 6.0, 0.5 - t2 / 24.0, 1.0 / 6.0 - t2 / 120.0
    else:
        s, co = np.sin(t), np.cos(t)
        a, b, c = s / t, (1.0 - co) / t2, (t - s) / (t2 * t)
    W = np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])
    W2 = W @ W
    T = np.eye(4)
    T[:3, :3] += a * W + b * W2
    T[:3, 3] = v + (b * W + c * W2) @ v
    return T


class VectorParameter:
    """A vector ``ref + dx`` (size,), e.g. joint offsets or DH changes (radians, metres or their units)."""

    def __init__(self, name: str, ref: ArrayLike, names: tuple[str, ...] | list[str]) -> None:
        self.name = name
        self.ref = np.asarray(ref, dtype=np.float64).copy()
        self._names = tuple(names)

    @property
    def size(self) -> int:
        return int(self.ref.size)

    @property
    def names(self) -> tuple[str, ...]:
        return self._names

    def value(self, dx: Array) -> Array:
        return self.ref + dx

    def chain(self, dx: Array) -> Array | None:
        return None

    def recentre(self, dx: Array) -> None:
        self.ref = self.value(dx)


class LogScaleParameter:
    """A positive scale ``s_ref exp(dx)``; ``free=False`` holds it at ``s_ref`` (size 0)."""

    def __init__(self, name: str, s_ref: float, free: bool, label: str | None = None) -> None:
        self.name = name
        self.ref = float(s_ref)
        self.free = bool(free)
        self.label = f"{name}.log_scale" if label is None else label

    @property
    def size(self) -> int:
        return int(self.free)

    @property
    def names(self) -> tuple[str, ...]:
        return (self.label,) if self.free else ()

    def value(self, dx: Array) -> float:
        return self.ref * float(np.exp(dx[0])) if self.free else self.ref

    def chain(self, dx: Array) -> Array | None:
        return None

    def recentre(self, dx: Array) -> None:
        self.ref = self.value(dx)


# ----------------------------------------------------------------------------------------------------------------
# residual blocks
# ----------------------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class NoiseGroup:
    """The noise model of one group of rows: a common scale ``sigma`` (in the rows' units: the solver divides the
    rows by it), estimated from the data or held, never below ``floor``."""

    sigma: float
    estimate: bool = True
    floor: float = 0.0


@dataclass
class State:
    """The parameters decoded at one point x: what residual blocks read.

    Attributes
    ----------
    setup : {"eye_in_hand", "eye_to_hand"}
    values : dict of str to object
        Value of each parameter block (``values["X"]`` a (4, 4) transform, ...).
    E : ndarray, shape (n, 4, 4)
        Flange poses ``T_base_ee`` of the views with every correction, metres.
    d : ndarray, shape (n, 6)
        The per-view right perturbations (zero without flange nuisance parameters).
    """

    setup: str
    values: dict[str, Any]
    E: Array
    d: Array

    def __getitem__(self, name: str) -> Any:
        return self.values[name]


@dataclass
class Linearization:
    """Residuals (rows,) in their natural units and their Jacobians.

    ``J`` maps parameter-block names to (rows, size) derivatives; ``J_flange`` (rows, 6) is the derivative with
    respect to a right perturbation of the flange pose of each row's view (the problem maps it to that view's
    ``d`` and to the kinematic parameters); ``J_local`` (rows, 6) the derivative with respect to the view's ``d``
    itself.
    """

    r: Array
    J: dict[str, Array] = field(default_factory=dict)
    J_flange: Array | None = None
    J_local: Array | None = None


class ResidualBlock(Protocol):
    """Rows of the problem with their noise model.

    Attributes: ``row_view`` (rows,) the view of each row (0 for rows of no view), ``group_names`` the noise
    groups and ``group`` (rows,) each row's index into them (one noise scale per group), ``robust`` whether the
    solver's robust loss applies to the rows, ``student_dof`` a Student-t model over each view's rows (None:
    independent rows).
    """

    row_view: NDArray[np.intp]
    group: NDArray[np.intp]
    group_names: tuple[str, ...]
    robust: bool
    student_dof: float | None

    def linearize(self, state: State) -> Linearization: ...


class RobotPosePrior:
    """The flange pose prior ``d_i ~ N(0, diag(s_rot² I3, s_trans² I3))``: 6 rows per view (rad, m).

    With ``student_dof`` each view's 6 whitened rows are one multivariate Student-t block instead
    (:class:`handeyecal.refine.robust.StudentBlocks`).
    """

    group_names = ("robot.rotation", "robot.translation")

    def __init__(self, n_views: int, robust: bool = False, student_dof: float | None = None) -> None:
        self.n = n_views
        self.row_view = np.repeat(np.arange(n_views), 6).astype(np.intp)
        self.group = np.tile(np.array([0, 0, 0, 1, 1, 1], np.intp), n_views)
        self.robust = robust
        self.student_dof = student_dof
        self._J = np.tile(np.eye(6), (n_views, 1))

    def linearize(self, state: State) -> Linearization:
        return Linearization(state.d.ravel(), J_local=self._J)


class KinematicPrior:
    """Zero-mean prior on the kinematic parameters (one row each, in their units; one noise group, its sigma
    given)."""

    group_names = ("kinematics.prior",)
    student_dof = None

    def __init__(self, param: str, size: int, robust: bool = False) -> None:
        self.param = param
        self.row_view = np.zeros(size, np.intp)
        self.group = np.zeros(size, np.intp)
        self.robust = robust
        self._J = np.eye(size)

    def linearize(self, state: State) -> Linearization:
        return Linearization(np.asarray(state[self.param], dtype=np.float64), J={self.param: self._J})


class ComponentPriorBlock:
    """The user's values for translation components of X and Y (low-DOF robots, ``handeyecal.lowdof``).

    One row per prior ``p`` (a :class:`handeyecal.lowdof.ComponentPrior`: ``which`` "X" or "Y", unit ``direction``
    (3,) in the transform's parent frame, ``value_m``, ``sigma``), whitened: ``(a . t - value) / sigma`` with ``t``
    the translation of the transform (metres). Under the left perturbation ``exp((omega, v)) T`` the translation
    moves by ``omega x t + v``, so the row's Jacobian is ``(t x a, a) / sigma``. One noise group, scale 1 (held:
    the rows are whitened by the user's sigmas); not robust.
    """

    group_names = ("prior.components",)
    student_dof = None
    robust = False

    def __init__(self, priors: Any) -> None:
        self.priors = tuple(priors)
        k = len(self.priors)
        self.row_view = np.zeros(k, np.intp)
        self.group = np.zeros(k, np.intp)

    def linearize(self, state: State) -> Linearization:
        k = len(self.priors)
        r = np.empty(k)
        J = {"X": np.zeros((k, 6)), "Y": np.zeros((k, 6))}
        for j, p in enumerate(self.priors):
            T = state[p.which]
            a, t = p.direction, T[:3, 3]
            r[j] = (a @ t - p.value_m) / p.sigma
            J[p.which][j] = np.r_[np.cross(t, a), a] / p.sigma
        return Linearization(r, J)


# ----------------------------------------------------------------------------------------------------------------
# the problem
# ----------------------------------------------------------------------------------------------------------------
def _view_runs(row_view: NDArray[np.intp]) -> int:
    """The largest k in (6, 3, 2) such that the rows come in consecutive runs of k with the same view, else 1."""
    for k in (6, 3, 2):
        if row_view.size % k == 0 and (row_view.reshape(-1, k) == row_view[::k, None]).all():
            return k
    return 1


class Problem:
    """Parameter and residual blocks laid out for the solver (:mod:`handeyecal.refine.solver`).

    ``x = (global blocks in order, d_0 (6), ..., d_{n-1} (6))``, the ``d_i`` only with ``robot_free``. The
    flange poses are ``E_i = E_kin_i @ exp(d_i)`` with ``E_kin`` the recorded poses ``E_rep`` corrected by the
    parameter block named ``"kinematics"`` when there is one (its :class:`_Kinematics` ``kin``). Rows are the
    residual blocks' in order; noise groups are numbered in order of first appearance.

    Attributes used by the solver: ``ng`` (global parameters), ``nv`` (views with nuisance parameters), ``m``
    (rows), ``group`` (m,), ``row_view`` (m,), :meth:`evaluate`, :meth:`recentre`.
    """

    def __init__(self, setup: str, E_rep: Array, params: list[ParameterBlock], residuals: list[ResidualBlock],
                 robot_free: bool, kin: _Kinematics | None = None) -> None:
        self.setup = setup
        self.E_rep = E_rep
        self.n = E_rep.shape[0]
        self.nv = self.n if robot_free else 0
        self.robot_free = robot_free
        self.params = {p.name: p for p in params}
        self.kin = kin if "kinematics" in self.params else None
        self.cols: dict[str, slice] = {}
        k = 0
        for p in params:
            self.cols[p.name] = slice(k, k + p.size)
            k += p.size
        self.ng = k
        self.residuals = list(residuals)
        self.rows: list[slice] = []
        names: list[str] = []
        groups, views = [], []
        m = 0
        for b in self.residuals:
            nb = b.row_view.size
            self.rows.append(slice(m, m + nb))
            m += nb
            ids = []
            for g in b.group_names if nb else ():  # a block without rows brings no noise group
                if g not in names:
                    names.append(g)
                ids.append(names.index(g))
            groups.append(np.asarray(ids, np.intp)[b.group] if nb else np.zeros(0, np.intp))
            views.append(b.row_view)
        self.m = m
        # rows of one point come in runs of k with the same view (a corner's u and v, a pose's 6 components): the
        # flange chain rule is then one stacked (k, 6) @ (6, 6) product per point, not one per row
        self._runs = [_view_runs(b.row_view) for b in self.residuals]
        self.group_names = tuple(names)
        self.group = np.concatenate(groups).astype(np.intp)
        self.row_view = np.concatenate(views).astype(np.intp)

    # layout ----------------------------------------------------------------------------------------------------
    @property
    def n_params(self) -> int:
        return self.ng + 6 * self.nv

    @property
    def param_names(self) -> tuple[str, ...]:
        """Names of the global parameters, in column order."""
        return tuple(n for p in self.params.values() for n in p.names)

    def robust_rows(self) -> NDArray[np.bool_]:
        """Rows (m,) the robust loss applies to."""
        out = np.zeros(self.m, bool)
        for b, sl in zip(self.residuals, self.rows, strict=True):
            out[sl] = b.robust
        return out

    def student_blocks(self) -> StudentBlocks | None:
        """The Student-t view blocks of the residual blocks that have them (at most one such block)."""
        for b, sl in zip(self.residuals, self.rows, strict=True):
            if b.student_dof is not None and sl.stop > sl.start:
                rows = np.zeros(self.m, bool)
                rows[sl] = True
                return StudentBlocks(rows, b.row_view, self.nv, float(b.student_dof))
        return None

    # noise -----------------------------------------------------------------------------------------------------
    def noise_arrays(self, noise: dict[str, NoiseGroup]) -> tuple[Array, NDArray[np.bool_], Array]:
        """``(scales, estimate, floors)`` (K,) of the problem's noise groups, in order, from ``noise`` by name."""
        groups = [noise[g] for g in self.group_names]
        return (np.array([g.sigma for g in groups], dtype=np.float64), np.array([g.estimate for g in groups], bool),
                np.array([g.floor for g in groups], dtype=np.float64))

    def with_scales(self, noise: dict[str, NoiseGroup], scales: Array) -> dict[str, NoiseGroup]:
        """``noise`` with the problem's groups at the solver's ``scales`` (K,)."""
        out = dict(noise)
        for g, s in zip(self.group_names, scales, strict=True):
            out[g] = replace(noise[g], sigma=float(s))
        return out

    def by_group(self, values: ArrayLike) -> dict[str, float]:
        """Per-group values (K,) (redundancies, ...) by group name."""
        return {g: float(v) for g, v in zip(self.group_names, np.asarray(values), strict=True)}

    # values ----------------------------------------------------------------------------------------------------
    def value(self, name: str, x: Array) -> Any:
        """Value of parameter block ``name`` at x."""
        return self.params[name].value(x[self.cols[name]])

    def kinematic_poses(self, x: Array, want_twists: bool = False) -> tuple[Array, Array | None]:
        """Flange poses before the per-view corrections (n, 4, 4), and their kinematic twists (n, 6, j)."""
        if self.kin is None:
            return self.E_rep, None
        return self.kin.poses(self.E_rep, self.value("kinematics", x), want_twists)

    def state(self, x: Array, E_kin: Array | None = None) -> State:
        """The decoded parameters at x."""
        values = {name: self.value(name, x) for name in self.params}
        if E_kin is None:
            E_kin = self.kinematic_poses(x)[0]
        d = x[self.ng :].reshape(-1, 6) if self.nv else np.zeros((self.n, 6))
        return State(self.setup, values, E_kin @ se3_exp(d) if self.nv else E_kin, d)

    # evaluation ------------------------------------------------------------------------------------------------
    def evaluate(self, x: Array, recentred: bool = False) -> tuple[Array, Array, Array | None]:
        """Residuals (m,) and Jacobians ``Jg`` (m, ng), ``Jl`` (m, 6) (None without flange nuisance) at x.

        With ``recentred`` the global columns are derivatives with respect to a fresh perturbation at the point
        x describes (what they become after :meth:`recentre`), not with respect to x itself.
        """
        nq = self.params["kinematics"].size if self.kin is not None else 0
        E_kin, K = self.kinematic_poses(x, want_twists=nq > 0)
        st = self.state(x, E_kin)
        r = np.empty(self.m)
        Jg = np.zeros((self.m, self.ng))
        Jl = np.zeros((self.m, 6)) if self.nv else None
        Jr = se3_left_jacobian(-st.d) if self.nv else None  # right Jacobian of each view's correction
        # E_kin exp(h K) exp(d) = E exp(h Ad(exp(-d)) K): the kinematic twist seen at the corrected pose
        Kd = (adjoint(se3_exp(-st.d)) @ K if self.nv else K) if nq else None
        for b, sl, k in zip(self.residuals, self.rows, self._runs, strict=True):
            lin = b.linearize(st)
            r[sl] = lin.r
            for name, J in lin.J.items():
                Jg[sl, self.cols[name]] = J
            if lin.J_flange is not None:
                Jf = lin.J_flange.reshape(-1, k, 6)
                pv = b.row_view[::k]
                if nq:
                    Jg[sl, self.cols["kinematics"]] = (Jf @ Kd[pv]).reshape(-1, nq)
                if self.nv:
                    Jl[sl] = (Jf @ Jr[pv]).reshape(-1, 6)
            if lin.J_local is not None and self.nv:
                Jl[sl] = lin.J_local
        if not recentred:  # off the reference: chain rule through each block's increment
            for name, p in self.params.items():
                c = p.chain(x[self.cols[name]])
                if c is not None:
                    Jg[:, self.cols[name]] = Jg[:, self.cols[name]] @ c
        return r, Jg, Jl

    def recentre(self, x: Array) -> Array:
        """Absorb the global increments into the blocks' references; return x with them zeroed."""
        for name, p in self.params.items():
            p.recentre(x[self.cols[name]])
        x = x.copy()
        x[: self.ng] = 0.0
        return x
