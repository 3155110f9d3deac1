"""The hand-eye problem from pose pairs: :func:`calibrate_poses` and its result.

The setups, their absolute and motion forms, per-view residuals and the closed forms live in
:mod:`handeyecal.formulation` (re-exported here); ``calibrate_poses``'s default is the maximum-likelihood
refinement of :mod:`handeyecal.refine`, which builds on that module, so the dependency runs one way:
``problem -> refine -> formulation``. Conventions: ``docs/conventions.md``.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from .errors import DegenerateDataError, InvalidInputError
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
from .lowdof import (
    SIGMA_LIMIT_M,
    analyse_one_axis,
    component_sources,
    covering_prior,
    data_sigma,
    gauge_direction,
    gauge_row,
    make_priors,
    one_axis_closed_form,
    prior_rows,
    require_determined,
    undetermined_message,
)
from .refine import refine_poses
from .refine.posefast import refine_poses_fast, start_subsample
from .se3 import as_transforms
from .solvers.degeneracy import check_motions
from .solvers.pairing import make_pairs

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

#: The solver of ``method="auto"`` in the plain case (no joints, ``cov_cam`` or priors, metric camera poses):
#: ``"posefast"`` (default), :func:`handeyecal.refine.posefast.refine_poses_fast`, each view's flange nuisance
#: marginalised, O(N); ``"block"``: :func:`handeyecal.refine.refine_poses` as for the other cases (the same
#: model; kept for cross-checks and ``benchmarks/solvers.py --poses``, which times both).
PLAIN_SOLVER = "posefast"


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
    prior: Any = None,
    camera_scale: str = "known",
    view_times: ArrayLike | None = None,
    scale_segments: ArrayLike | None = None,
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
        (:func:`handeyecal.refine.refine_poses`); the result then carries its ``uncertainty``. Without
        ``joints``, ``cov_cam`` and ``prior`` (metric camera poses) the same model is solved with each view's
        flange nuisance marginalised (:func:`handeyecal.refine.posefast.refine_poses_fast`, O(N) time and memory:
        about 50 ms at 1000 poses, 0.3 s at 10000, one thread), its start above 200 views computed on 200 evenly spaced
        ones (``refinement["start"]`` and ``candidates`` are then those of that subsample).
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
    prior : mapping or sequence of handeyecal.lowdof.ComponentPrior, optional
        With ``method="auto"``: the user's values for translation components of X and Y, metres, e.g.
        ``{"T_ee_cam": {"tz": 0.085}}`` (given) or ``{"T_ee_cam": {"tz": (0.085, 0.002)}}`` (with a sigma)
        (:func:`handeyecal.lowdof.make_priors`). Low-DOF robots (every rotation about one axis: a SCARA) do not
        determine the translation of X along the axis; one such value answers them.
    camera_scale : {"known", "unknown", "drift"}
        ``"known"`` (default): metric target poses. ``"unknown"``: their translations are known only up to one
        scale (monocular structure from motion, visual odometry): measured ``s t`` for the true ``t`` (metres),
        ``s`` estimated with X and Y (closed form: Andreff with scale, then the refinement with the scale as a
        parameter, :mod:`handeyecal.refine.camera_scale`); ``"drift"``: a slowly drifting scale
        ``s_i = s exp(k tau_i)`` (``tau`` the view times or order mapped to [0, 1]). Needs ``method="auto"``.
        X's and Y's translations are in the robot's metres either way; ``refinement["camera_scale"]`` gives the
        scale with its sigma (and the drift), the residuals are those of the metric poses (measured translations
        divided by the estimated scale), and the uncertainty of X is marginal over the scale.
    view_times : array_like, shape (N,), optional
        With ``camera_scale="drift"``: the views' times, seconds; the view order by default.
    scale_segments : array_like, shape (N,), optional
        With ``camera_scale`` unknown or drift: a label per view; each segment (at least 3 views with rotations
        about two axes) gets its own scale, ``refinement["camera_scale"]["segments"]`` (a visual odometry
        re-initialised between runs).

    Returns
    -------
    HandEyeResult
        With priors or for motion about one axis, ``refinement["components"]`` says which translation
        components came from the data and which from the user (:func:`handeyecal.lowdof.component_sources`),
        and for one-axis motion ``refinement["low_dof"]`` gives the axis, the tilt test and the sigma of the
        translation along the axis from the data alone.

    Raises
    ------
    InvalidInputError
        Bad shapes, non-finite values, invalid rotations, unequal counts, unknown setup or method.
    DegenerateDataError
        Fewer than 3 poses, no rotation; with a closed-form method, rotations about a single axis; with
        ``method="auto"``, motion about one axis whose translation along it no prior gives (the message names the
        component and the config key). The message gives the measured figure.

    Examples
    --------
    >>> import handeyecal
    >>> from handeyecal.simulate import simulate_poses
    >>> ds = simulate_poses("eye_in_hand", 12, rng=0)
    >>> res = handeyecal.calibrate_poses(ds.T_base_ee, ds.T_cam_target, setup="eye_in_hand")
    >>> bool(abs(res.T_ee_cam - ds.scene.X).max() < 1e-9)
    True
    """
    priors = make_priors(setup, prior)
    if camera_scale != "known":
        return _calibrate_up_to_scale(T_base_ee, T_cam_target, setup, method, camera_scale, view_times, rng,
                                      dict(alpha=VIEW_TEST_ALPHA, joints=joints, robot=robot, cov_cam=cov_cam,
                                           kinematics=kinematics, priors=priors, scale_segments=scale_segments))
    # the plain case (no joints, camera covariances or priors): the marginalised solver (refine.posefast), whose
    # start above SUBSAMPLE_VIEWS views is RANSAC and the closed forms on an evenly spaced subsample of them
    plain = method == "auto" and joints is None and cov_cam is None and not priors and PLAIN_SOLVER == "posefast"
    sub = start_subsample(np.shape(T_base_ee)[0]) if plain and np.ndim(T_base_ee) == 3 else None
    try:
        E_cf, C_cf = (T_base_ee, T_cam_target) if sub is None else _subsample(T_base_ee, T_cam_target, sub)
        cf = calibrate_closed_form(E_cf, C_cf, setup, "closed_form" if method == "auto" else method,
                                   pairing=pairing, rng=rng)
    except DegenerateDataError as exc:
        if exc.quantity != "axis_spread_deg":
            raise
        if method != "auto":
            raise
        cf = None
    if cf is not None and method != "auto":
        return cf
    E = as_transforms(T_base_ee, "T_base_ee")
    C = as_transforms(T_cam_target, "T_cam_target")
    A, B = absolute_form(setup, E, C)
    kw = dict(alpha=VIEW_TEST_ALPHA, joints=joints, robot=robot, cov_cam=cov_cam, kinematics=kinematics,
              priors=priors)
    if cf is None:  # motion about one axis (nearly): its own start, the tilt test, the priors
        pairs = make_pairs(A, strategy=pairing, rng=rng)
        X0, Y0 = one_axis_closed_form(A, B, pairs, priors)
        motion = analyse_one_axis(A, B, X0, Y0, pairs, check_motions(*motion_form(A, B, pairs)).axis_spread_deg)
        require_determined(setup, motion, priors)
        ref = refine_poses(E, C, setup, X0, Y0, ransac=False, rng=rng, **kw)
        ref = replace(ref, uncertainty=one_axis_uncertainty(ref.uncertainty, motion, ref.X, priors))
        start, candidates = "one_axis", {}
    else:
        motion = None
        # RANSAC's solve on its inliers is this closed form when they are all the views (same pairing and rng)
        same = pairing == "auto" and isinstance(rng, int) and rng == 0
        if plain:
            ref = refine_poses_fast(E, C, setup, alpha=VIEW_TEST_ALPHA, rng=rng, closed_form=cf if same else None)
        else:
            ref = refine_poses(E, C, setup, ransac=True, rng=rng, closed_form=cf if same else None, **kw)
        start, candidates = cf.method, cf.candidates
    summary = refinement_summary(ref, start)
    summary.update(low_dof_summary(setup, ref.X, ref.Y, ref.uncertainty.cov, priors, motion))
    if ref.joint_offsets is not None:
        A, B = absolute_form(setup, ref.kinematic_flange_poses(E, np.asarray(joints, dtype=np.float64)), C)
    r, t = view_residuals(A, B, ref.X, ref.Y)
    return HandEyeResult(setup, ref.X, ref.Y, "ml_poses", r, t * 1e3, candidates, ref.uncertainty, summary)


def _subsample(T_base_ee: ArrayLike, T_cam_target: ArrayLike, sub: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The views ``sub`` of both stacks (unequal counts are left to the full stacks' check)."""
    E, C = np.asarray(T_base_ee), np.asarray(T_cam_target)
    if E.shape[0] != C.shape[0]:
        return E, C
    return E[sub], C[sub]


#: Values of ``calibrate_poses(camera_scale=...)``.
CAMERA_SCALE_MODES = ("known", "unknown", "drift")


def _calibrate_up_to_scale(T_base_ee: ArrayLike, T_cam_target: ArrayLike, setup: str, method: str, mode: str,
                           view_times: ArrayLike | None, rng: Any, kw: dict[str, Any]) -> HandEyeResult:
    """``calibrate_poses`` for target poses whose translations are known only up to scale (``camera_scale``):
    the refinement with the scale as a parameter, started from Andreff with scale; residuals of the metric poses.
    """
    if mode not in CAMERA_SCALE_MODES:
        raise InvalidInputError(f"camera_scale: expected one of {', '.join(CAMERA_SCALE_MODES)}, got {mode!r}")
    if method != "auto":
        raise InvalidInputError(f"camera_scale={mode!r} needs method='auto' (the closed forms other than "
                                f"solve_axxb_andreff_scale take metric poses), got method={method!r}")
    E = as_transforms(T_base_ee, "T_base_ee")
    C = as_transforms(T_cam_target, "T_cam_target")
    ref = refine_poses(E, C, setup, ransac=True, rng=rng, camera_scale=True, scale_drift=mode == "drift",
                       view_times=view_times, **kw)
    summary = refinement_summary(ref, "andreff_scale")
    summary["camera_scale"] = ref.extra["camera_scale"]
    summary.update(low_dof_summary(setup, ref.X, ref.Y, ref.uncertainty.cov, kw["priors"], None))
    C_m = C.copy()
    C_m[:, :3, 3] /= np.asarray(summary["camera_scale"]["per_view"])[:, None]
    if ref.joint_offsets is not None:
        E = ref.kinematic_flange_poses(E, np.asarray(kw["joints"], dtype=np.float64))
    r, t = view_residuals(*absolute_form(setup, E, C_m), ref.X, ref.Y)
    return HandEyeResult(setup, ref.X, ref.Y, "ml_poses", r, t * 1e3, {}, ref.uncertainty, summary)


def one_axis_uncertainty(unc: Any, motion: Any, X: Any, priors: Any) -> Any:
    """The refinement's uncertainty with the variance of X's translation along the axis scaled by
    ``F / (F - 1)`` (F the tilt statistic, :class:`handeyecal.lowdof.OneAxisMotion`) when no prior covers it.

    The linearised information along the axis is proportional to the tilt of the estimated flange poses, whose
    squared size is the true tilt's plus its noise's: ``F - 1`` estimates ``4 |tilt|^2 / noise^2`` (the robot's
    and the camera's tilt noise summed), and the estimate's tilt noise, about the average of the two, adds a
    quarter of that noise, so the information is ``F / (F - 1)`` times the true one. Smooth in F: about 1.5 at
    the refusal, 1.05 at F = 20. Measured on nearly-SCARA sets (``tests/test_lowdof.py``).
    """
    if unc is None or covering_prior(priors, motion) is not None or not np.isfinite(motion.tilt_F):
        return unc
    return unc.with_scaled_functional(gauge_row(motion, X), motion.tilt_F / (motion.tilt_F - 1.0))


def low_dof_summary(setup: str, X: Any, Y: Any, cov: Any, priors: Any, motion: Any) -> dict[str, Any]:
    """``{"components": ..., "low_dof": ...}`` for ``HandEyeResult.refinement`` (empty without priors and for
    motion about several axes): which components came from the data and which from the user
    (:func:`handeyecal.lowdof.component_sources`), and for one-axis motion the axis, the tilt test and the sigma
    of X's translation along the axis from the data alone, against the limit beyond which it counts as not
    determined.

    Raises
    ------
    DegenerateDataError
        One-axis motion without a covering prior whose translation along the axis the data determine only to
        more than :data:`handeyecal.lowdof.SIGMA_LIMIT_M`.
    """
    out: dict[str, Any] = {}
    if priors or motion is not None:
        out["components"] = component_sources(setup, X, Y, cov, priors, motion)
    if motion is not None:
        row = gauge_row(motion, X)
        null = None if motion.tilt_determines else gauge_direction(motion)
        sd = data_sigma(cov, prior_rows(priors, X, Y), row, null) if priors else float(np.sqrt(row @ cov @ row))
        cover = covering_prior(priors, motion)
        if cover is None and not sd <= SIGMA_LIMIT_M:
            raise DegenerateDataError(
                undetermined_message(setup, motion, f"its sigma from the data is {sd:.3g} m, above "
                                                    f"{SIGMA_LIMIT_M:g} m"), quantity="sigma_along_axis_m",
                value=sd)
        out["low_dof"] = {**motion.to_dict(), "data_sigma_along_axis_mm": 1e3 * sd if np.isfinite(sd) else None,
                          "sigma_limit_mm": 1e3 * SIGMA_LIMIT_M,
                          "sigma_along_axis_mm": 1e3 * float(np.sqrt(row @ cov @ row)),
                          "covered_by": None if cover is None else cover.key,
                          "tilt_noise_factor": (None if cover is not None or not np.isfinite(motion.tilt_F)
                                                else motion.tilt_F / (motion.tilt_F - 1.0))}
    return out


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
