"""Maximum-likelihood refinement of hand-eye calibrations and their uncertainty.

- :func:`refine_reprojection`: joint adjustment on corner reprojection error, robot pose error modelled, noise
  scales estimated from the data, robust to bad corners and bad views;
- :func:`refine_poses`: the same at the pose level (AX = YB on SE(3)) for users who have target poses, not images
  (:func:`pnp_covariance`: a PnP pose's covariance from its corners, for its ``cov_cam``; :func:`crlb_poses`: its
  Cramér-Rao bound); with ``camera_scale=True`` target poses known only up to scale (monocular SfM), the scale
  (drifting, or per segment) estimated with X and Y (:mod:`.camera_scale`);
- :func:`refine_poses_fast` (:mod:`.posefast`): ``refine_poses``'s model without joints, camera covariances,
  priors or scale, each view's flange nuisance marginalised (vectorised over views, O(N)): ``calibrate_poses``'s
  default in that case;
- :class:`Uncertainty`: covariance of X and Y, per-axis sigmas, predicted position errors;
- :func:`ransac_views`: RANSAC over views on closed forms.

Layout: :mod:`.blocks` (parameter and residual blocks, the :class:`~.blocks.Problem` that assembles them),
:mod:`.solver` (Levenberg-Marquardt with the Schur step, noise-scale estimation, covariance), :mod:`.options`
(:class:`~.options.RefineOptions`), :mod:`.robust` (losses, rounds of view tests, RANSAC); the two levels
(:mod:`.reprojection`, :mod:`.posegraph`) define their measurement blocks and thin entry points; :mod:`.posefast`
imports ``posegraph`` (its block, to share the error model) and writes its own vectorised solver. Imports run one
way: ``posegraph -> reprojection -> solver, blocks, options -> robust, uncertainty, kinematic_model``;
:mod:`.camera_scale` (the scaled target-pose block) imports ``posegraph``, which imports it only inside
``refine_poses``.

The math core: never imports OpenCV. Conventions: ``docs/conventions.md``.
"""

from __future__ import annotations

from .posefast import refine_poses_fast
from .posegraph import crlb_poses, pnp_covariance, refine_poses
from .reprojection import (
    CornerObservations,
    RefinementResult,
    crlb_reprojection,
    refine_reprojection,
    view_information,
)
from .robust import RansacResult, RobustLoss, ViewDiagnostics, ransac_views
from .uncertainty import PositionError, Uncertainty, point_covariance, quadratic_form_quantile, tangent_error

__all__ = [
    "CornerObservations",
    "PositionError",
    "RansacResult",
    "RefinementResult",
    "RobustLoss",
    "Uncertainty",
    "ViewDiagnostics",
    "crlb_poses",
    "crlb_reprojection",
    "pnp_covariance",
    "point_covariance",
    "quadratic_form_quantile",
    "ransac_views",
    "refine_poses",
    "refine_poses_fast",
    "refine_reprojection",
    "tangent_error",
    "view_information",
]
