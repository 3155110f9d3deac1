"""Robot-side errors for the simulator: joint encoder noise and systematic kinematic errors, and inverse kinematics
of a stack of flange poses.

The kinematics themselves (:class:`~handeyecal.kinematics.DHRobot`, the built-in arms) live in
:mod:`handeyecal.kinematics`; they are re-exported here. The simulator models the robot's side of the error budget
the way it arises on a real arm:

- joint encoder noise, propagated through the kinematics (pose noise that grows with the reach);
- systematic kinematic error: the true arm's link lengths or joint offsets differ from the nominal model the
  controller uses (:meth:`DHRobot.with_errors`), so the reported flange pose is ``fk_nominal(q)`` while the
  true one is ``fk_true(q)``.

This module is part of the math core and never imports OpenCV.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..errors import InvalidInputError
from ..kinematics import PANDA, ROBOTS, UR5E, UR10E, DHRobot, get_robot
from ..se3 import as_transforms

Array = NDArray[np.float64]

__all__ = ["PANDA", "ROBOTS", "UR5E", "UR10E", "DHRobot", "KinematicErrors", "RobotViews", "get_robot",
           "solve_configurations"]


@dataclass(frozen=True)
class KinematicErrors:
    """Robot-side errors that arise in the kinematics (on top of the pose noise of a ``NoiseModel``).

    Parameters
    ----------
    joint_noise_deg : float
        One-sigma joint encoder noise, degrees, per joint and view; the controller reports ``fk(q + dq)``.
    delta_a_mm, delta_d_mm : tuple of float, length J, optional
        Systematic error of the true arm's link lengths / offsets relative to the nominal model, millimetres
        (the controller computes poses with the nominal model; images come from the true arm).
    delta_theta_deg : tuple of float, length J, optional
        Systematic joint zero-offset error of the true arm, degrees.
    """

    joint_noise_deg: float = 0.0
    delta_a_mm: tuple[float, ...] = ()
    delta_d_mm: tuple[float, ...] = ()
    delta_theta_deg: tuple[float, ...] = ()

    @property
    def has_systematic(self) -> bool:
        """True when the true arm differs from the nominal model."""
        return any(np.any(np.asarray(v, float)) for v in (self.delta_a_mm, self.delta_d_mm, self.delta_theta_deg))

    def true_robot(self, nominal: DHRobot) -> DHRobot:
        """The arm that actually moves: ``nominal`` with the systematic errors applied."""
        if not self.has_systematic:
            return nominal
        n = nominal.n_joints

        def vec(v: tuple[float, ...], scale: float) -> Array | None:
            if not v:
                return None
            arr = np.asarray(v, dtype=np.float64).ravel()
            if arr.size != n:
                raise InvalidInputError(f"kinematic errors: expected {n} values per DH delta, got {arr.size}")
            return arr * scale

        return nominal.with_errors(
            delta_a=vec(self.delta_a_mm, 1e-3),
            delta_d=vec(self.delta_d_mm, 1e-3),
            delta_theta=vec(self.delta_theta_deg, np.pi / 180.0),
            name=f"{nominal.name} (true arm)",
        )

    def to_dict(self) -> dict:
        """JSON-ready dictionary."""
        return {
            "joint_noise_deg": float(self.joint_noise_deg),
            "delta_a_mm": [float(v) for v in self.delta_a_mm],
            "delta_d_mm": [float(v) for v in self.delta_d_mm],
            "delta_theta_deg": [float(v) for v in self.delta_theta_deg],
        }



@dataclass(frozen=True)
class RobotViews:
    """Joint configurations realising a set of flange poses.

    Attributes
    ----------
    q : ndarray, shape (N, J)
        Joint angles, radians.
    ok : ndarray of bool, shape (N,)
        Whether each pose was reached within tolerance and the joint limits.
    """

    q: Array
    ok: NDArray[np.bool_] = field(default_factory=lambda: np.zeros(0, bool))


def solve_configurations(
    robot: DHRobot,
    T_base_ee: ArrayLike,
    q0: ArrayLike | None = None,
    *,
    rng: np.random.Generator | int | None = None,
    min_wrist_sin: float = 0.15,
) -> RobotViews:
    """Inverse kinematics for a stack of flange poses, rejecting wrist-singular and elbow-flipped solutions.

    Parameters
    ----------
    robot : DHRobot
    T_base_ee : array_like, shape (N, 4, 4)
        Desired flange poses, metres.
    q0 : array_like, shape (J,), optional
        Nominal configuration (default ``robot.q_home``); solutions keep its elbow sign.
    rng : numpy.random.Generator or int or None
    min_wrist_sin : float
        Smallest accepted ``|sin(q5)|`` of a 6-axis arm (the wrist is singular at ``q5 = 0``).

    Returns
    -------
    RobotViews
    """
    T = as_transforms(T_base_ee, "T_base_ee")
    q0 = np.asarray(robot.q_home if q0 is None else q0, dtype=np.float64)
    rng = np.random.default_rng(rng)
    qs = np.empty((T.shape[0], robot.n_joints))
    ok = np.zeros(T.shape[0], bool)
    for i in range(T.shape[0]):
        q, good = robot.ik(T[i], q0, rng=rng)
        if good and robot.n_joints == 6:
            good = bool(np.sign(q[2]) == np.sign(q0[2]) and abs(np.sin(q[4])) >= min_wrist_sin)
        qs[i], ok[i] = q, good
    return RobotViews(q=qs, ok=ok)
