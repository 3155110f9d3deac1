"""Serial-arm kinematics (Denavit-Hartenberg, standard or modified) from joint values to flange poses.

A :class:`DHRobot` maps joint values ``q`` (N, J) (radians for a revolute joint, metres for a prismatic one) to
flange poses ``T_base_ee`` (N, 4, 4) in metres (``docs/conventions.md``) by forward kinematics, back by numeric
inverse kinematics (:func:`scipy.optimize.least_squares` from a nominal configuration), and gives the derivative
of the flange pose with respect to the joint values (:meth:`DHRobot.joint_twists`). The refinement uses it to
estimate a robot's joint zero-offset errors from the calibration data (``refine_reprojection(joints=...)``; revolute
arms only); the simulator uses it to reach views with an arm and to model encoder noise and systematic kinematic
errors (``handeyecal.simulate.robot``).

Standard DH (Universal Robots' tables), link i: ``A_i = Rz(theta_i + offset_i) @ Tz(d_i) @ Tx(a_i) @ Rx(alpha_i)``.
Modified DH (Craig; Franka's tables): ``A_i = Rx(alpha_i) @ Tx(a_i) @ Rz(theta_i + offset_i) @ Tz(d_i)``, with
``alpha_i, a_i`` the twist and length of the link before joint i. ``T_base_ee = A_1 @ ... @ A_J @ flange``.
A revolute joint (``"R"``) adds its value to ``theta_i``; a prismatic joint (``"P"``, a SCARA's vertical axis) adds
its value to ``d_i`` (metres) and its ``theta_i`` is the constant ``offset_i``.

This module is part of the math core and never imports OpenCV.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .errors import InvalidInputError
from .se3 import as_transforms, invert, so3_log

Array = NDArray[np.float64]

__all__ = ["DH_PARAMETERS", "JOINT_TYPES", "PANDA", "ROBOTS", "SCARA", "UR5E", "UR10E", "DHRobot", "get_robot",
           "offset_flange_poses"]

#: Joint types: revolute (the joint value, radians, is added to theta) and prismatic (metres, added to d).
JOINT_TYPES = ("R", "P")

#: The DH parameters of a joint, in the order of :meth:`DHRobot.dh_twists` and :meth:`DHRobot.with_dh_delta`
#: (type-major: the J joint offsets first, then the J link offsets d, the J lengths a, the J twists alpha).
DH_PARAMETERS = ("offset", "d", "a", "alpha")
#: Unit twists ``(omega, v)`` of the elementary transform each parameter enters: Rz, Tz, Tx, Rx.
_UNIT_TWIST = {"offset": (2, 0), "d": (2, 1), "a": (0, 1), "alpha": (0, 0)}  # (axis, 0 rotation / 1 translation)


@dataclass(frozen=True)
class DHRobot:
    """A serial arm in Denavit-Hartenberg parameters (standard or modified, see the module docstring).

    Parameters
    ----------
    name : str
    a, d : tuple of float, length J
        Link lengths and offsets, metres.
    alpha : tuple of float, length J
        Link twists, radians.
    theta_offset : tuple of float, length J
        Joint zero offsets added to the joint angles, radians.
    joint_limits : tuple of (float, float), length J
        Lower and upper joint limits: radians for a revolute joint, metres for a prismatic one.
    q_home : tuple of float, length J
        A comfortable configuration (tool pointing down, elbow up) used as the starting point of inverse kinematics.
    convention : {"standard", "modified"}
        Which DH link transform the tables mean.
    flange_d : float
        A fixed offset along the last joint's z axis to the flange, metres (Franka's 0.107 m; 0 when the tables
        end at the flange).
    joint_types : str, length J
        ``"R"`` (revolute) or ``"P"`` (prismatic) per joint (default: all revolute), e.g. ``"RRPR"`` for a SCARA.
    """

    name: str
    a: tuple[float, ...]
    d: tuple[float, ...]
    alpha: tuple[float, ...]
    theta_offset: tuple[float, ...] = ()
    joint_limits: tuple[tuple[float, float], ...] = ()
    q_home: tuple[float, ...] = ()
    convention: str = "standard"
    flange_d: float = 0.0
    joint_types: str = ""

    def __post_init__(self) -> None:
        n = len(self.a)
        if not (len(self.d) == len(self.alpha) == n) or n == 0:
            raise InvalidInputError(
                f"robot {self.name!r}: a, d and alpha must have one entry per joint, got {len(self.a)}, "
                f"{len(self.d)}, {len(self.alpha)}"
            )
        for name in ("a", "d", "alpha"):
            object.__setattr__(self, name, tuple(float(v) for v in getattr(self, name)))
        types = self.joint_types or "R" * n
        if len(types) != n or any(t not in JOINT_TYPES for t in types):
            raise InvalidInputError(
                f"robot {self.name!r}: joint_types must be {n} letters R (revolute) or P (prismatic), got {types!r}"
            )
        object.__setattr__(self, "joint_types", types)
        defaults = {
            "theta_offset": (0.0,) * n,
            "joint_limits": tuple((-2 * np.pi, 2 * np.pi) if t == "R" else (-1.0, 1.0) for t in types),
            "q_home": (0.0,) * n,
        }
        for name, default in defaults.items():
            value = getattr(self, name) or default
            if len(value) != n:
                raise InvalidInputError(f"robot {self.name!r}: {name} must have {n} entries, got {len(value)}")
            object.__setattr__(self, name, tuple(value))
        if self.convention not in ("standard", "modified"):
            raise InvalidInputError(
                f"robot {self.name!r}: convention must be 'standard' or 'modified', got {self.convention!r}"
            )

    @property
    def n_joints(self) -> int:
        """Number of joints J."""
        return len(self.a)

    @property
    def prismatic(self) -> NDArray[np.bool_]:
        """Which joints are prismatic, shape (J,)."""
        return np.array([t == "P" for t in self.joint_types])

    @property
    def has_prismatic(self) -> bool:
        """True when any joint is prismatic."""
        return "P" in self.joint_types

    def joint_units(self) -> list[str]:
        """Unit of each joint value: ``"rad"`` or ``"m"``."""
        return ["m" if t == "P" else "rad" for t in self.joint_types]

    # ------------------------------------------------------------------------------------------------------------
    def fk(self, q: ArrayLike) -> Array:
        """Forward kinematics: flange poses ``T_base_ee`` for joint angles.

        Parameters
        ----------
        q : array_like, shape (J,) or (N, J)
            Joint values: radians (revolute joints), metres (prismatic joints).

        Returns
        -------
        ndarray, shape (4, 4) or (N, 4, 4)
            ``T_base_ee`` (metres), one per configuration.
        """
        q = np.asarray(q, dtype=np.float64)
        single = q.ndim == 1
        q = np.atleast_2d(q)
        if q.shape[1] != self.n_joints:
            raise InvalidInputError(f"robot {self.name}: expected {self.n_joints} joint angles per row, got {q.shape}")
        if not np.isfinite(q).all():
            raise InvalidInputError(f"robot {self.name}: joint angles contain NaN or infinity")
        T = self._chain(q)[0]
        return T[0] if single else T

    def _chain(self, q: Array, all_frames: bool = False) -> tuple[Array, list]:
        """Flange poses (N, 4, 4) and, per joint j, the frame ``F_j`` (N, 4, 4) whose z axis is joint j's axis
        (after its rotation), so that ``T_base_ee = F_j @ S_j`` with S_j not depending on joint j.

        With ``all_frames``, per joint a dict from each DH parameter's name to the chain up to and including the
        elementary transform it enters (N, 4, 4) instead."""
        T = np.broadcast_to(np.eye(4), (q.shape[0], 4, 4)).copy()
        frames: list = []
        for i in range(self.n_joints):
            if self.joint_types[i] == "P":
                th = np.full(q.shape[0], self.theta_offset[i])
                dz = _trans_z_batch(self.d[i] + q[:, i])
            else:
                th = q[:, i] + self.theta_offset[i]
                dz = _trans_z(self.d[i])
            if self.convention == "standard":  # Rz(theta) Tz(d) Tx(a) Rx(alpha)
                steps = (("offset", _rot_z(th)), ("d", dz), ("a", _trans_x(self.a[i])),
                         ("alpha", _rot_x(self.alpha[i])))
            else:  # Rx(alpha) Tx(a) Rz(theta) Tz(d)
                steps = (("alpha", _rot_x(self.alpha[i])), ("a", _trans_x(self.a[i])), ("offset", _rot_z(th)),
                         ("d", dz))
            seen = {}
            for name, G in steps:
                T = T @ G
                seen[name] = T
            frames.append(seen if all_frames else seen["offset"])
        if self.flange_d:
            T = T @ _trans_z(self.flange_d)
        return T, frames

    def joint_twists(self, q: ArrayLike) -> tuple[Array, Array]:
        """Flange poses and their derivatives with respect to the joint values, as flange-frame twists.

        ``fk(q + h e_j) = fk(q) @ exp(h K[:, :, j])`` to first order in h (the right perturbation that
        ``handeyecal.refine`` uses for flange poses): for revolute joint j, ``K_j = Ad(inv(S_j)) (z, 0)`` with
        ``T_base_ee = F_j @ S_j`` and F_j the joint's frame; for a prismatic joint ``K_j = Ad(inv(S_j)) (0, z)``
        (Rz and Tz commute, so F_j's z axis is the direction of the slide).

        Parameters
        ----------
        q : array_like, shape (N, J)
            Joint values: radians (revolute), metres (prismatic).

        Returns
        -------
        T_base_ee : ndarray, shape (N, 4, 4)
            Flange poses, metres.
        K : ndarray, shape (N, 6, J)
            Twists ``(omega, v)`` in the flange frame, per radian of each revolute joint and per metre of each
            prismatic one.
        """
        q = np.atleast_2d(np.asarray(q, dtype=np.float64))
        if q.shape[1] != self.n_joints:
            raise InvalidInputError(f"robot {self.name}: expected {self.n_joints} joint angles per row, got {q.shape}")
        T, frames = self._chain(q)
        K = np.empty((q.shape[0], 6, self.n_joints))
        T_inv = invert(T)
        for j, F in enumerate(frames):
            S_inv = T_inv @ F
            w = S_inv[:, :3, 2]  # R(inv S_j) z
            if self.joint_types[j] == "P":  # Ad (0, z) = (0, R z)
                K[:, :3, j] = 0.0
                K[:, 3:, j] = w
                continue
            K[:, :3, j] = w
            K[:, 3:, j] = np.cross(S_inv[:, :3, 3], w)  # skew(t) R z
        return T, K

    def dh_parameter_names(self) -> list[str]:
        """Names of the 4 J DH parameters in :meth:`dh_twists` order: ``joint{j}.offset`` (J of them), then
        ``joint{j}.d``, ``joint{j}.a``, ``joint{j}.alpha`` (joints numbered from 1)."""
        return [f"joint{j + 1}.{p}" for p in DH_PARAMETERS for j in range(self.n_joints)]

    def dh_twists(self, q: ArrayLike) -> tuple[Array, Array]:
        """Flange poses and their derivatives with respect to every DH parameter, as flange-frame twists.

        For a parameter p entering the chain as the elementary transform ``G(p)`` (``Rz`` for the joint offset,
        ``Tz`` for d, ``Tx`` for a, ``Rx`` for alpha), ``G(p + h) = G(p) exp(h xi)`` with xi the unit twist of that
        transform, so ``T(p + h) = T exp(h Ad(inv(T) W) xi)`` with W the chain up to and including ``G(p)``.
        Parameter order as :meth:`dh_parameter_names` (type-major). The joint-offset columns equal
        :meth:`joint_twists` for revolute joints; for a prismatic joint the joint's zero offset is its d column
        (its "offset" column is the constant theta's).

        Parameters
        ----------
        q : array_like, shape (N, J)
            Joint angles, radians.

        Returns
        -------
        T_base_ee : ndarray, shape (N, 4, 4)
            Flange poses, metres.
        K : ndarray, shape (N, 6, 4 J)
            Twists ``(omega, v)`` in the flange frame, per radian (offset, alpha) or metre (d, a).
        """
        q = np.atleast_2d(np.asarray(q, dtype=np.float64))
        if q.shape[1] != self.n_joints:
            raise InvalidInputError(f"robot {self.name}: expected {self.n_joints} joint angles per row, got {q.shape}")
        T, frames = self._chain(q, all_frames=True)
        T_inv = invert(T)
        J = self.n_joints
        K = np.zeros((q.shape[0], 6, 4 * J))
        for k, name in enumerate(DH_PARAMETERS):
            axis, kind = _UNIT_TWIST[name]
            for j in range(J):
                B = T_inv @ frames[j][name]  # inv of the chain after G(p)
                u = B[:, :3, axis]  # R e
                col = k * J + j
                if kind == 0:  # rotation: Ad (e, 0) = (R e, t x R e)
                    K[:, :3, col] = u
                    K[:, 3:, col] = np.cross(B[:, :3, 3], u)
                else:  # translation: Ad (0, e) = (0, R e)
                    K[:, 3:, col] = u
        return T, K

    def with_dh_delta(self, delta: ArrayLike, name: str | None = None) -> DHRobot:
        """The arm with all 4 J DH parameters changed by ``delta`` (:meth:`dh_parameter_names` order; radians
        for the offsets and twists, metres for d and a)."""
        delta = np.asarray(delta, dtype=np.float64).ravel()
        J = self.n_joints
        if delta.size != 4 * J:
            raise InvalidInputError(f"robot {self.name}: expected {4 * J} DH deltas, got {delta.size}")
        return self.with_errors(delta_theta=delta[:J], delta_d=delta[J : 2 * J], delta_a=delta[2 * J : 3 * J],
                                delta_alpha=delta[3 * J :], name=name or self.name)

    def _fk_one(self, q: Array) -> Array:
        """Forward kinematics of one configuration (J,) -> (4, 4), without validation (the IK's inner loop)."""
        if self.convention != "standard" or self.flange_d or self.has_prismatic:
            return self._chain(q[None])[0][0]
        T = np.eye(4)
        for i in range(self.n_joints):
            th = q[i] + self.theta_offset[i]
            ct, st = np.cos(th), np.sin(th)
            ca, sa = np.cos(self.alpha[i]), np.sin(self.alpha[i])
            a, d = self.a[i], self.d[i]
            T = T @ np.array([[ct, -st * ca, st * sa, a * ct], [st, ct * ca, -ct * sa, a * st],
                              [0.0, sa, ca, d], [0.0, 0.0, 0.0, 1.0]])
        return T

    def ik(
        self,
        T_base_ee: ArrayLike,
        q0: ArrayLike | None = None,
        *,
        tol_m: float = 1e-9,
        tol_rad: float = 1e-9,
        restarts: int = 4,
        rng: np.random.Generator | int | None = None,
    ) -> tuple[Array, bool]:
        """Numeric inverse kinematics for one flange pose.

        Solves ``fk(q) = T_base_ee`` by Levenberg-Marquardt (scipy ``least_squares``) from ``q0``; if that does not
        reach the tolerance within the joint limits, retries from ``q0`` plus random offsets of up to 0.5 rad
        (0.05 m for a prismatic joint). Revolute joints are wrapped to within pi of ``q0`` joint by joint. An arm
        with fewer than 6 joints (a SCARA) reaches only its own pose set: the least-squares fit then stops at the
        nearest pose it can reach, which fails the tolerances.

        Parameters
        ----------
        T_base_ee : array_like, shape (4, 4)
            The flange pose to reach, metres.
        q0 : array_like, shape (J,), optional
            Starting configuration (default :attr:`q_home`); the solution found is the one nearest to it.
        tol_m, tol_rad : float
            Largest accepted translation (metres) and rotation (radians) error.
        restarts : int
            Extra starts from randomly offset configurations.
        rng : numpy.random.Generator or int or None
            Randomness of the restarts.

        Returns
        -------
        q : ndarray, shape (J,)
            Joint values, radians and metres (the best found, even when not converged).
        ok : bool
            True when the pose is reached within the tolerances and the joint limits.
        """
        from scipy.optimize import least_squares  # on first use: keeps ``handeyecal simulate --help`` fast

        T_goal = as_transforms(T_base_ee, "T_base_ee", single=True)
        q0 = np.asarray(self.q_home if q0 is None else q0, dtype=np.float64)
        T_goal_inv = invert(T_goal)
        lo = np.array([lim[0] for lim in self.joint_limits])
        hi = np.array([lim[1] for lim in self.joint_limits])
        rot_scale = 0.3  # metres per radian: balances the two residual blocks for an arm of about 1 m reach

        def residual(q: Array) -> Array:
            E = T_goal_inv @ self._fk_one(q)
            return np.concatenate([rot_scale * _rotvec(E[:3, :3]), E[:3, 3]])

        rng = np.random.default_rng(rng)
        best_q, best_cost = q0.copy(), np.inf
        revolute = ~self.prismatic
        step = np.where(revolute, 0.5, 0.05)
        starts = [q0] + [q0 + rng.uniform(-1.0, 1.0, q0.size) * step for _ in range(int(restarts))]
        for start in starts:
            # Levenberg-Marquardt needs at least as many residuals (6) as joints; a redundant arm (Panda: 7) the
            # trust-region method
            sol = least_squares(residual, start, method="lm" if start.size <= 6 else "trf", xtol=1e-15, ftol=1e-15,
                                gtol=1e-15, max_nfev=400)
            q = np.where(revolute, q0 + (sol.x - q0 + np.pi) % (2 * np.pi) - np.pi, sol.x)
            E = T_goal_inv @ self.fk(q)
            rot_err = float(np.linalg.norm(so3_log(E[:3, :3])))
            trans_err = float(np.linalg.norm(E[:3, 3]))
            within = bool(np.all(q >= lo) and np.all(q <= hi))
            cost = rot_err / tol_rad + trans_err / tol_m
            if within and cost < best_cost:
                best_q, best_cost = q, cost
            if within and rot_err <= tol_rad and trans_err <= tol_m:
                return q, True
        return best_q, False

    def with_errors(
        self,
        *,
        delta_a: ArrayLike | None = None,
        delta_d: ArrayLike | None = None,
        delta_alpha: ArrayLike | None = None,
        delta_theta: ArrayLike | None = None,
        name: str | None = None,
    ) -> DHRobot:
        """The same arm with changed DH parameters (a systematic kinematic error).

        Parameters
        ----------
        delta_a, delta_d : array_like, shape (J,), optional
            Added to the link lengths and offsets, metres.
        delta_alpha, delta_theta : array_like, shape (J,), optional
            Added to the link twists and joint zero offsets, radians.
        name : str, optional
            Name of the new model (default: ``"<name> (perturbed)"``).
        """
        def add(base: tuple[float, ...], delta: ArrayLike | None) -> tuple[float, ...]:
            if delta is None:
                return base
            delta = np.asarray(delta, dtype=np.float64).ravel()
            if delta.size != self.n_joints:
                raise InvalidInputError(f"robot {self.name}: expected {self.n_joints} DH deltas, got {delta.size}")
            return tuple(float(b + x) for b, x in zip(base, delta, strict=True))

        return replace(
            self,
            name=name or f"{self.name} (perturbed)",
            a=add(self.a, delta_a),
            d=add(self.d, delta_d),
            alpha=add(self.alpha, delta_alpha),
            theta_offset=add(self.theta_offset, delta_theta),
        )

    def to_dict(self) -> dict:
        """JSON-ready description (DH tables in metres and radians; with a prismatic joint also the joint types,
        limits and units)."""
        out: dict = {
            "name": self.name,
            "convention": "standard DH: Rz(theta + offset) Tz(d) Tx(a) Rx(alpha)" if self.convention == "standard"
            else "modified DH: Rx(alpha) Tx(a) Rz(theta + offset) Tz(d)",
            "a_m": list(self.a),
            "d_m": list(self.d),
            "alpha_rad": list(self.alpha),
            "theta_offset_rad": list(self.theta_offset),
        }
        if self.flange_d:
            out["flange_d_m"] = self.flange_d
        if self.has_prismatic:
            out["joint_types"] = self.joint_types
            out["joint_note"] = ("R: revolute, the joint value (rad) added to theta; P: prismatic, the value (m) "
                                 "added to d")
            out["joint_limits"] = [list(lim) for lim in self.joint_limits]
            out["joint_units"] = self.joint_units()
        return out


def offset_flange_poses(T_base_ee: Array, tool: Array, fk_q: Array, fk_q_dq: Array) -> Array:
    """Recorded flange poses moved by the change joint offsets make in the kinematics.

    ``T_base_ee @ inv(tool) @ inv(fk(q)) @ fk(q + dq) @ tool``: the controller recorded ``T_base_ee = fk_c(q) @
    tool`` with its own model ``fk_c``; to first order the offsets move it as they move the nominal ``fk``.

    Parameters
    ----------
    T_base_ee : ndarray, shape (N, 4, 4)
        Recorded flange (or TCP) poses in the robot base, metres.
    tool : ndarray, shape (4, 4)
        The controller's flange-to-recorded-frame transform ``T_flange_ee``, metres.
    fk_q, fk_q_dq : ndarray, shape (N, 4, 4)
        The nominal kinematics at the recorded joint angles and at the angles plus the offsets
        (``T_base_flange``, metres).

    Returns
    -------
    ndarray, shape (N, 4, 4)
        The corrected ``T_base_ee``, metres.
    """
    return T_base_ee @ invert(tool) @ invert(fk_q) @ fk_q_dq @ tool


def _rotvec(R: Array) -> Array:
    """Rotation vector of one rotation matrix, for the IK residual (scipy's general converter is 50x slower).

    Uses ``atan2(|vee|, cos)`` for the angle, which is accurate except within about 1e-4 rad of pi; the IK only
    meets such errors far from a solution, where the direction matters less than the size.
    """
    w = 0.5 * np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    s = float(np.sqrt(w @ w))
    c = 0.5 * (R[0, 0] + R[1, 1] + R[2, 2] - 1.0)
    angle = np.arctan2(s, c)
    if s < 1e-12:
        return w if c > 0 else np.array([np.pi, 0.0, 0.0])
    return w * (angle / s)


def _rot_z(theta: Array) -> Array:
    """Rotations about z (N, 4, 4) by angles theta (N,)."""
    ct, st = np.cos(theta), np.sin(theta)
    A = np.zeros((theta.size, 4, 4))
    A[:, 0, 0] = ct
    A[:, 0, 1] = -st
    A[:, 1, 0] = st
    A[:, 1, 1] = ct
    A[:, 2, 2] = 1.0
    A[:, 3, 3] = 1.0
    return A


def _rot_x(alpha: float) -> Array:
    ca, sa = np.cos(alpha), np.sin(alpha)
    return np.array([[1.0, 0.0, 0.0, 0.0], [0.0, ca, -sa, 0.0], [0.0, sa, ca, 0.0], [0.0, 0.0, 0.0, 1.0]])


def _trans_x(a: float) -> Array:
    T = np.eye(4)
    T[0, 3] = a
    return T


def _trans_z(d: float) -> Array:
    T = np.eye(4)
    T[2, 3] = d
    return T


def _trans_z_batch(d: Array) -> Array:
    """Translations along z (N, 4, 4) by d (N,)."""
    T = np.broadcast_to(np.eye(4), (d.size, 4, 4)).copy()
    T[:, 2, 3] = d
    return T


_HALF_PI = np.pi / 2

#: Universal Robots UR5e, DH parameters published by Universal Robots ("DH parameters for calculations of
#: kinematics and dynamics"), metres and radians.
UR5E = DHRobot(
    name="UR5e",
    a=(0.0, -0.425, -0.3922, 0.0, 0.0, 0.0),
    d=(0.1625, 0.0, 0.0, 0.1333, 0.0997, 0.0996),
    alpha=(_HALF_PI, 0.0, 0.0, _HALF_PI, -_HALF_PI, 0.0),
    q_home=(0.0, -1.9, 1.9, -1.57, -1.57, 0.0),
)

#: Universal Robots UR10e, published DH parameters, metres and radians.
UR10E = DHRobot(
    name="UR10e",
    a=(0.0, -0.6127, -0.57155, 0.0, 0.0, 0.0),
    d=(0.1807, 0.0, 0.0, 0.17415, 0.11985, 0.11655),
    alpha=(_HALF_PI, 0.0, 0.0, _HALF_PI, -_HALF_PI, 0.0),
    q_home=(0.0, -1.9, 1.9, -1.57, -1.57, 0.0),
)

#: Franka Emika Panda (and FR3, which has the same kinematics): modified DH parameters published by Franka
#: ("Robot and interface specifications", Denavit-Hartenberg parameters), flange 0.107 m after joint 7. The pose
#: the controller reports (``O_T_EE``) adds the end-effector frame configured in Desk (for the Franka Hand: -45 deg
#: about z and 0.1034 m along it), a constant the refinement measures from the data.
PANDA = DHRobot(
    name="Franka Panda / FR3",
    a=(0.0, 0.0, 0.0, 0.0825, -0.0825, 0.0, 0.088),
    d=(0.333, 0.0, 0.316, 0.0, 0.384, 0.0, 0.0),
    alpha=(0.0, -_HALF_PI, _HALF_PI, _HALF_PI, -_HALF_PI, _HALF_PI, _HALF_PI),
    joint_limits=((-2.8973, 2.8973), (-1.7628, 1.7628), (-2.8973, 2.8973), (-3.0718, -0.0698), (-2.8973, 2.8973),
                  (-0.0175, 3.7525), (-2.8973, 2.8973)),
    q_home=(0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785),
    convention="modified",
    flange_d=0.107,
)

#: A 4-axis SCARA with the dimensions of the common 500-600 mm class (ABB IRB 910SC-3/0.55, Epson T6/LS6: first
#: arm 0.325 m, second arm 0.225 m, 0.18 m stroke; standard DH, our nominal model rather than a vendor's table):
#: two revolute joints about the vertical, a prismatic quill (joint 3, metres, positive down: alpha_2 = pi turns
#: the z axis down) and a revolute wrist about the vertical. The flange z axis points down; every flange rotation
#: is about the base z, so the hand-eye translation along it is not determined by the motion
#: (``handeyecal.lowdof``). Base frame at the mounting flange, z up.
SCARA = DHRobot(
    name="SCARA (IRB 910SC-like)",
    a=(0.325, 0.225, 0.0, 0.0),
    d=(0.25, 0.0, 0.0, 0.05),
    alpha=(0.0, np.pi, 0.0, 0.0),
    joint_limits=((-2.44, 2.44), (-2.44, 2.44), (0.0, 0.18), (-2 * np.pi, 2 * np.pi)),
    q_home=(0.0, 0.8, 0.09, 0.0),
    joint_types="RRPR",
)

#: Built-in arms by name (:func:`get_robot`).
ROBOTS: dict[str, DHRobot] = {"ur5e": UR5E, "ur10e": UR10E, "panda": PANDA, "fr3": PANDA, "scara": SCARA}


def get_robot(name: str | DHRobot) -> DHRobot:
    """A built-in robot by name (``"ur5e"``, ``"ur10e"``, ``"panda"``, ``"fr3"``, ``"scara"``, case-insensitive),
    or the robot given."""
    if isinstance(name, DHRobot):
        return name
    key = str(name).strip().lower()
    if key not in ROBOTS:
        raise InvalidInputError(f"robot: expected one of {', '.join(sorted(ROBOTS))}, got {name!r}")
    return ROBOTS[key]


