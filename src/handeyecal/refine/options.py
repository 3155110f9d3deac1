"""The refinements' options in one place: :class:`RefineOptions`, shared by the image and the pose level.

``refine_reprojection`` and ``refine_poses`` keep their keyword arguments (their public signatures); each turns
them into one validated :class:`RefineOptions` and hands that on, so that an option is checked once and a new
error model adds a field here instead of a parameter to every internal function.

This module is part of the math core and never imports OpenCV.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from ..errors import InvalidInputError
from .kinematic_model import KinematicOptions, _Kinematics, _kinematics
from .robust import RobustLoss

__all__ = ["RefineOptions"]

_HUBER = RobustLoss("huber", 2.5)


def _loss(robust_loss: str | RobustLoss | None, threshold: float) -> RobustLoss | None:
    if robust_loss is None or isinstance(robust_loss, RobustLoss):
        return robust_loss
    return RobustLoss(str(robust_loss), threshold)


def _robot_sigma(sigma_robot: Any) -> tuple[float, float] | None:
    if sigma_robot is None:
        return None
    s = np.asarray(sigma_robot, dtype=float).ravel()
    if s.shape != (2,) or not np.isfinite(s).all() or (s < 0).any():
        raise InvalidInputError(
            f"sigma_robot: expected (rotation_rad, translation_m), both >= 0, got {np.array2string(s)}"
        )
    return float(s[0]), float(s[1])


@dataclass(frozen=True)
class RefineOptions:
    """Every option of the refinements, validated (see ``refine_reprojection`` for each one's meaning).

    Attributes
    ----------
    loss : RobustLoss or None
        The robust loss on the residual blocks marked robust (in sigmas).
    sigma_robot : (float, float) or None
        Fixed flange noise per axis ``(rotation_rad, translation_m)``; None: estimated.
    estimate_noise : bool
        Estimate the noise scales that are not given.
    reject_views : bool
        Adjust / test views / re-admit in rounds (``refine.robust.run_rounds``).
    alpha : float
        Significance level of the per-view innovation test (chi-square, 6 dof).
    ransac : bool or "auto"
    max_rounds : int
    rng : numpy.random.Generator or int or None
    view_dof : float or None
        Student-t degrees of freedom of each view's flange prior (None: Gaussian).
    joints, robot, joint_offsets, joint_offset_prior_deg, kinematics
        The kinematic-error model (:meth:`kinematic_model`).
    sigma_px : float or None
        Image level: fixed corner noise, pixels; None: estimated.
    refine_intrinsics : bool or sequence of str
        Image level: which intrinsics to refine.
    target_scale : float
        Image level: the target's length scale (start value or held).
    estimate_target_scale : bool
    corner_scale_limit, corner_alpha : float
        Image level: the per-view corner test and the gross-corner cut.
    priors : tuple of handeyecal.lowdof.ComponentPrior
        The user's values for translation components of X and Y (a residual block,
        :class:`handeyecal.refine.blocks.ComponentPriorBlock`).
    """

    loss: RobustLoss | None = _HUBER
    sigma_robot: tuple[float, float] | None = None
    estimate_noise: bool = True
    reject_views: bool = True
    alpha: float = 1e-3
    ransac: bool | str = "auto"
    max_rounds: int = 6
    rng: np.random.Generator | int | None = 0
    view_dof: float | None = None
    joints: ArrayLike | None = None
    robot: Any = None
    joint_offsets: bool | Sequence[int] = True
    joint_offset_prior_deg: float | None = None
    kinematics: str | KinematicOptions = "offsets"
    sigma_px: float | None = None
    refine_intrinsics: bool | Sequence[str] = False
    target_scale: float = 1.0
    estimate_target_scale: bool = False
    corner_scale_limit: float = 3.0
    corner_alpha: float = 1e-5
    priors: tuple = ()

    @classmethod
    def of(cls, robust_loss: str | RobustLoss | None = "huber", robust_threshold: float = 2.5,
           **kwargs: Any) -> RefineOptions:
        """Options from the public functions' keyword arguments (``robust_loss`` by name and threshold)."""
        return cls(loss=_loss(robust_loss, robust_threshold), **kwargs)

    def __post_init__(self) -> None:
        object.__setattr__(self, "sigma_robot", _robot_sigma(self.sigma_robot))
        if not (np.isfinite(self.target_scale) and self.target_scale > 0):
            raise InvalidInputError(f"target_scale: expected a positive number, got {self.target_scale!r}")
        if self.sigma_px is not None and not (np.isfinite(self.sigma_px) and self.sigma_px > 0):
            raise InvalidInputError(f"sigma_px: expected a positive number of pixels, got {self.sigma_px}")

    def prior_blocks(self) -> list:
        """The residual block of the priors (a list of one), or [] without priors."""
        from .blocks import ComponentPriorBlock

        return [ComponentPriorBlock(self.priors)] if self.priors else []

    def kinematic_model(self, E_rep: np.ndarray) -> _Kinematics | None:
        """The kinematic-error model of the views with recorded flange poses ``E_rep`` (n, 4, 4), or None."""
        return _kinematics(self.joints, self.robot, self.joint_offsets, self.joint_offset_prior_deg, E_rep,
                           self.kinematics)

    def fixed_robot_noise(self) -> list[str]:
        """``["sigma_robot = ... deg / ... mm"]`` when the robot noise is fixed, else [] (for error messages)."""
        s = self.sigma_robot
        return [] if s is None else [f"sigma_robot = {np.rad2deg(s[0]):g} deg / {1e3 * s[1]:g} mm"]
