"""The hand-eye problem from pose pairs: :func:`calibrate_poses` and its result.

The setups, their absolute and motion forms, per-view residuals and the closed forms live in
:mod:`handeyecal.formulation` (re-exported here); ``calibrate_poses``'s default is the maximum-likelihood
refinement of :mod:`handeyecal.refine`, which builds on that module, so the dependency runs one way:
``problem -> refine -> formulation``. Conventions: ``docs/conventions.md``.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from .formulation import (
    AUTO_CANDIDATES,
    SETUPS,
    HandEyeResult,
    absolute_form,
    calibrate_closed_form,
    chordal_mean,
    frame_names,
    motion_form,
    view_residuals,
)
from .refine import refine_poses
from .se3 import as_transforms

__all__ = [
    "AUTO_CANDIDATES",
    "SETUPS",
    "HandEyeResult",
    "absolute_form",
    "calibrate_poses",
    "chordal_mean",
    "frame_names",
    "motion_form",
    "view_residuals",
]

#: Significance level of the refinement's per-view test (a view whose robot pose disagrees with its image is
#: excluded). The tests assume the model is exact; on the public real datasets, whose robots and intrinsics carry
#: small systematic errors, the refinement's default 1e-3 excluded 3 of 8 good ViSP views and 3 of 12 Franka views
#: (moving the result 0.7 deg away from the published ones); at 1e-9 (chi-square 6 dof > 55) all good views stay
#: in, while a wrongly recorded pose (degrees, centimetres) still scores in the thousands.
VIEW_TEST_ALPHA = 1e-9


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
    cf = calibrate_closed_form(T_base_ee, T_cam_target, setup, "closed_form" if method == "auto" else method,
                               pairing=pairing, rng=rng)
    if method != "auto":
        return cf
    E = as_transforms(T_base_ee, "T_base_ee")
    C = as_transforms(T_cam_target, "T_cam_target")
    A, B = absolute_form(setup, E, C)
    # RANSAC's solve on its inliers is this closed form when they are all the views (same pairing and rng)
    same = pairing == "auto" and isinstance(rng, int) and rng == 0
    ref = refine_poses(E, C, setup, ransac=True, rng=rng, alpha=VIEW_TEST_ALPHA, joints=joints, robot=robot,
                       cov_cam=cov_cam, kinematics=kinematics, closed_form=cf if same else None)
    if ref.joint_offsets is not None:
        A, B = absolute_form(setup, ref.kinematic_flange_poses(E, np.asarray(joints, dtype=np.float64)), C)
    r, t = view_residuals(A, B, ref.X, ref.Y)
    return HandEyeResult(setup, ref.X, ref.Y, "ml_poses", r, t * 1e3, cf.candidates, ref.uncertainty,
                         refinement_summary(ref, cf.method))


def _finite_or_none(x: float) -> float | None:
    """A float for JSON, or None where it is not defined (NaN)."""
    return float(x) if np.isfinite(x) else None


def refinement_summary(ref: Any, start: str) -> dict[str, Any]:
    """JSON-ready account of a :class:`handeyecal.refine.RefinementResult`: noise estimates, excluded views, and
    the arm's joint offsets when they were estimated (``kinematics``).

    Noise scales that the model did not determine (the robot's translation at the pose level without camera
    covariances, which the camera's translation components absorb: ``camera_noise.robot_translation_absorbed``)
    are None.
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
                               "robot_translation_absorbed": bool(extra.get("robot_translation_absorbed", False)),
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
