"""Pose-level maximum-likelihood hand-eye refinement: ``A_i X = Y B_i`` on SE(3), weighted by the noise of both
measurements, for users who have per-view target poses rather than images.

Model (``docs/conventions.md``): each view has a recorded flange pose ``T_base_ee_i`` and a measured target pose
``T_cam_target_i``. The true flange pose is ``T_base_ee_i @ exp(d_i)`` (a right perturbation in the flange frame,
prior ``d_i ~ N(0, diag(s_rot² I3, s_trans² I3))``, a nuisance parameter), and the target pose predicted through
the chain is

- eye-in-hand: ``inv(T_base_ee_i exp(d_i) X) @ Y`` with ``X = T_ee_cam``, ``Y = T_base_target``;
- eye-to-hand: ``inv(X) @ T_base_ee_i exp(d_i) @ Y`` with ``X = T_base_cam``, ``Y = T_ee_target``.

The camera measurement error is taken where PnP errors are close to independent: the rotation error
``log(R_meas R_pred^T)`` about the target origin in camera axes (tilt about x and y, roll about the optical axis)
and the translation error ``t_meas - t_pred`` in camera axes (lateral x, y and depth z, the worst determined).
Noise models, by what the user gives:

- ``cov_cam`` (N, 6, 6), per-view covariances in the left-perturbation tangent of ``T_cam_target``
  (``docs/conventions.md``; :func:`pnp_covariance` computes them from the corner geometry): one common variance
  factor of them is estimated, and the robot's rotation and translation variances (or they are given);
- ``sigma_robot`` only: the robot noise is held at it, and six per-axis camera variances are estimated;
- neither (the default): errors in variables, both noise sources estimated. Six per-axis camera components (four
  below 10 views: tilt about x and y, roll, lateral x and y, depth; PnP's noise is symmetric in x and y) and the
  robot's rotation noise, the flange poses nuisance parameters with their prior, so that the robot noise enters
  each view through its own adjoint (the lever arm of a flange rotation turns with the views) instead of being
  taken for camera noise. The flange translation noise is not separable from the camera's: it moves the target
  origin by ``R v`` (R a rotation) and leaves its orientation, so isotropic noise stays isotropic in every view,
  exactly a part of the per-axis camera translation noise; it is absorbed there (X and its covariance do not
  change), and ``sigma_robot_translation_m`` is NaN. The split of the rotation noise rests on the lever arm:
  well determined eye-in-hand (camera to target), weakly eye-to-hand (flange to target, centimetres), not at all
  for roll about the optical axis; where the data starve a component the engine freezes it and the others absorb
  its share, which leaves X and the covariance of X as they are (measured, ``benchmarks/accuracy.py``: within
  the pose-level Cramér-Rao bound, :func:`crlb_poses`, and covering 95 % regions). The model it replaces absorbed
  all robot noise into per-view-constant camera components, which ignores how the robot noise turns with the
  views (worse than the closed forms with equal robot and camera noise, issue 12).

The target poses are one residual block (:class:`TrackerPoseBlock`); the flange and kinematic priors, the
parameter blocks (:mod:`handeyecal.refine.blocks`), the solver with its Schur step, variance-component estimation
and covariance (:mod:`handeyecal.refine.solver`), the options (:class:`handeyecal.refine.options.RefineOptions`),
the rounds of adjustment and view tests, RANSAC and the robust losses (:mod:`handeyecal.refine.robust`) are
shared with :mod:`handeyecal.refine.reprojection`.

This module is part of the math core and never imports OpenCV.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._stats import chi2_ppf
from ..camera import CameraModel
from ..errors import DegenerateDataError, InvalidInputError
from ..se3 import as_transforms, invert, se3_exp, se3_log, skew, so3_left_jacobian, so3_log
from .blocks import (
    KinematicPrior,
    Linearization,
    NoiseGroup,
    Problem,
    RobotPosePrior,
    SE3Parameter,
    State,
    VectorParameter,
    _chain,
    _chain_jacobians,
)
from .kinematic_model import KinematicOptions, _Kinematics
from .options import RefineOptions
from .reprojection import (
    SIGMA_FLOORS,
    RefinementResult,
    _check_setup,
    _implied_T_base_ee,
    _Intrinsics,
    _predicted_T_cam_target,
    _too_few_views,
)
from .robust import RobustLoss, RoundsResult, ViewDiagnostics, chi2_sf, run_rounds, start_values
from .solver import solve
from .uncertainty import Uncertainty

Array = NDArray[np.float64]

__all__ = ["crlb_poses", "decoupled_covariance", "left_covariance", "pnp_covariance", "refine_poses"]


def decoupled_covariance(cov_left: ArrayLike, T_cam_target: ArrayLike) -> Array:
    """Convert target pose covariances from the left tangent to the camera-axes, target-origin error.

    A left perturbation ``exp((w, v)) @ T_cam_target`` moves the target origin by ``w x t + v``; the decoupled
    error is ``(w, v + w x t) = (w, v - skew(t) w)``.

    Parameters
    ----------
    cov_left : array_like, shape (N, 6, 6)
        Left-tangent covariances (rad², rad·m, m²).
    T_cam_target : array_like, shape (N, 4, 4)

    Returns
    -------
    ndarray, shape (N, 6, 6)
    """
    cov_left = np.asarray(cov_left, dtype=float)
    t = np.asarray(T_cam_target, dtype=float)[:, :3, 3]
    M = np.zeros((t.shape[0], 6, 6))
    M[:, :3, :3] = np.eye(3)
    M[:, 3:, 3:] = np.eye(3)
    M[:, 3:, :3] = -skew(t)
    return M @ cov_left @ np.swapaxes(M, 1, 2)


def left_covariance(cov_decoupled: ArrayLike, T_cam_target: ArrayLike) -> Array:
    """The inverse of :func:`decoupled_covariance`: camera-axes, target-origin error to the left tangent.

    The decoupled error ``(w, d)`` (rotation about the camera axes at the target origin, translation of the origin)
    is the left perturbation ``(w, v)`` with ``v = d - w x t = d + skew(t) w``.

    Parameters
    ----------
    cov_decoupled : array_like, shape (N, 6, 6)
        Rotation first: rad², rad·m, m² (e.g. a tracker's ROS covariance reordered,
        :func:`handeyecal.io.covariance.load_pose_covariances`).
    T_cam_target : array_like, shape (N, 4, 4)
        The target poses in the camera frame, metres.

    Returns
    -------
    ndarray, shape (N, 6, 6)
        Left-tangent covariances (rad², rad·m, m²), for ``refine_poses(cov_cam=...)``.
    """
    cov = np.asarray(cov_decoupled, dtype=float)
    t = np.asarray(T_cam_target, dtype=float)[:, :3, 3]
    M = np.tile(np.eye(6), (t.shape[0], 1, 1))
    M[:, 3:, :3] = skew(t)
    return M @ cov @ np.swapaxes(M, 1, 2)


def pnp_covariance(
    T_cam_target: ArrayLike, xyz_target: ArrayLike, camera: CameraModel, sigma_px: float
) -> Array:
    """Covariance of a PnP target pose from the geometry of its corners (Gauss-Newton, first order).

    Parameters
    ----------
    T_cam_target : array_like, shape (4, 4)
        The target pose in the camera frame, metres.
    xyz_target : array_like, shape (m, 3)
        The detected target points, target frame, metres.
    camera : CameraModel
    sigma_px : float
        Corner noise per image axis, pixels.

    Returns
    -------
    ndarray, shape (6, 6)
        In the left-perturbation tangent of ``T_cam_target`` (``docs/conventions.md``): rad², rad·m, m².
    """
    C = as_transforms(T_cam_target, "T_cam_target", single=True)
    p = np.asarray(xyz_target, dtype=float).reshape(-1, 3)
    if p.shape[0] < 4:
        raise DegenerateDataError(f"a pose covariance needs at least 4 points, got {p.shape[0]}")
    pc = p @ C[:3, :3].T + C[:3, 3]
    _, Jp, _ = _Intrinsics.from_camera(camera).project(pc)
    J = np.concatenate([-np.cross(Jp, pc[:, None, :]), Jp], axis=-1).reshape(-1, 6)
    return sigma_px**2 * np.linalg.inv(J.T @ J)


#: Camera components below 10 views: tilt about x and y, roll about z, lateral x and y, depth z.
POOLED_GROUPS = np.array([0, 0, 1, 2, 2, 3])


class TrackerPoseBlock:
    """Measured target poses: 6 rows per view, the decoupled error of ``T_cam_target`` (rotation about the target
    origin, then the origin's translation, camera axes; rad, m), whitened by ``L_inv`` (n, 6, 6) when their
    covariances are given.

    Noise groups: one (``L_inv``: its common variance factor), or one per camera axis (``pooled``: PnP's
    symmetry, tilt about x and y, roll about z, lateral x and y, depth z). Reads X, Y and the flange pose of
    each view.
    """

    student_dof = None

    def __init__(self, C_meas: Array, L_inv: Array | None, pooled: bool = False, robust: bool = True) -> None:
        n = C_meas.shape[0]
        self.C_meas, self.L_inv = C_meas, L_inv
        if L_inv is not None:
            self.group, k = np.zeros(6 * n, np.intp), 1
        elif pooled:
            self.group, k = np.tile(POOLED_GROUPS, n), 4
        else:
            self.group, k = np.tile(np.arange(6), n), 6
        self.group = self.group.astype(np.intp)
        self.group_names = tuple(f"camera.{i}" for i in range(k))
        self.row_view = np.repeat(np.arange(n), 6).astype(np.intp)
        self.robust = robust
        self._zeros = np.zeros((n, 3))
        self._eye = np.broadcast_to(np.eye(3), (n, 3, 3))

    def error(self, setup: str, X: Array, Y: Array, E: Array) -> Array:
        """Decoupled errors (n, 6) of the measured target poses against the ones the chain predicts."""
        C_pred = _predicted_T_cam_target(setup, X, Y, E)
        e_rot = so3_log(self.C_meas[:, :3, :3] @ np.swapaxes(C_pred[:, :3, :3], 1, 2))
        return np.concatenate([e_rot, self.C_meas[:, :3, 3] - C_pred[:, :3, 3]], axis=1)

    def linearize(self, st: State) -> Linearization:
        X, Y, E = st["X"], st["Y"], st.E
        n = E.shape[0]
        e = self.error(st.setup, X, Y, E)
        # translation rows: the chain applied to the target origin, with df/dp = I
        c = _chain(st.setup, X, Y, E, self._zeros, np.arange(n))
        Ja_t, Jb_t, Jd_t = _chain_jacobians(st.setup, c, self._eye)
        # rotation rows: R_pred <- exp(phi) R_pred with phi linear in the perturbations
        RXt = X[:3, :3].T
        RE = E[:, :3, :3]
        Ja_r = np.zeros((n, 3, 6))
        Ja_r[:, :, :3] = -RXt
        Jb_r = np.zeros((n, 3, 6))
        if st.setup == "eye_in_hand":
            Jb_r[:, :, :3] = np.einsum("ij,vkj->vik", RXt, RE)  # R_X^T R_E^T
            Jd_r = Ja_r
        else:
            Jb_r[:, :, :3] = np.einsum("ij,vjk->vik", RXt, RE)  # R_X^T R_E
            Jd_r = Jb_r
        # e_rot = log(exp(e0) exp(-phi)): de = -Jr^-1(e0) dphi, with Jr(e) = Jl(-e)
        Jr_inv = np.linalg.inv(so3_left_jacobian(-e[:, :3]))
        Ja = np.concatenate([-Jr_inv @ Ja_r, -Ja_t], axis=1)
        Jb = np.concatenate([-Jr_inv @ Jb_r, -Jb_t], axis=1)
        Jd = np.concatenate([-Jr_inv @ Jd_r, -Jd_t], axis=1)
        if self.L_inv is not None:
            e = np.einsum("vij,vj->vi", self.L_inv, e)
            Ja, Jb, Jd = self.L_inv @ Ja, self.L_inv @ Jb, self.L_inv @ Jd
        return Linearization(e.ravel(), {"X": Ja.reshape(-1, 6), "Y": Jb.reshape(-1, 6)},
                             J_flange=Jd.reshape(-1, 6))


class _PoseModel(Problem):
    """The pose-level adjustment as a :class:`~handeyecal.refine.blocks.Problem`.

    ``x = (a (6), b (6), [dq (j)], d_0 (6), ...)``, with ``kin`` the joint zero offsets ``dq_ref + dq`` of the
    free joints (flange poses ``E_i = E_kin_i exp(d_i)``, ``E_kin`` the recorded poses corrected by them,
    :class:`handeyecal.refine.kinematic_model._Kinematics`). Residual blocks: the target poses
    (:class:`TrackerPoseBlock`, 6 per view), the flange prior (6 per view), the kinematic prior (j rows, not
    robust). Groups: per-axis mode 0..5 the camera axes, 6 robot rotation, 7 robot translation; covariance mode 0
    the camera, 1, 2 the robot; the joint-offset prior last.
    """

    def __init__(self, setup, E_rep, C_meas, X_ref, Y_ref, L_inv: Array | None, robot_free: bool = True,
                 pooled: bool = False, kin: _Kinematics | None = None, dq_ref: Array | None = None,
                 robust: bool = True, extra: Sequence[Any] = (), scale: Any = None,
                 scale_ref: Array | None = None) -> None:
        self.C_meas = C_meas
        self.nq = 0 if kin is None else kin.free.size
        # camera motion up to scale: the scaled block and its parameter (handeyecal.refine.camera_scale)
        self.camera = (TrackerPoseBlock(C_meas, L_inv, pooled, robust) if scale is None
                       else scale.block(C_meas, L_inv, pooled, robust))
        params: list = [SE3Parameter("X", X_ref), SE3Parameter("Y", Y_ref)]
        blocks: list = [self.camera]
        if robot_free:
            blocks.append(RobotPosePrior(E_rep.shape[0], robust))
        if kin is not None:
            params.append(VectorParameter("kinematics", np.zeros(self.nq) if dq_ref is None else dq_ref, kin.names))
            blocks.append(KinematicPrior("kinematics", self.nq))
        if scale is not None:
            params.append(scale.parameter(np.zeros(scale.size) if scale_ref is None else scale_ref))
        blocks.extend(extra)  # more residual blocks on the globals (the user's component priors)
        super().__init__(setup, E_rep, params, blocks, robot_free, kin)

    @property
    def X_ref(self) -> Array:
        return self.params["X"].ref

    @property
    def Y_ref(self) -> Array:
        return self.params["Y"].ref

    def joint_offsets(self, x: Array) -> Array:
        """The estimated joint offsets (free joints, radians) at x."""
        return self.value("kinematics", x) if self.kin is not None else np.zeros(0)

    def unpack(self, x: Array, E_kin: Array | None = None) -> tuple[Array, Array, Array, Array]:
        """``(X, Y, d (n, 6), E (n, 4, 4))`` at x."""
        st = self.state(x, E_kin)
        return st["X"], st["Y"], st.d, st.E

    def camera_error(self, X, Y, E) -> tuple[Array, None]:
        """Decoupled errors (N, 6) of the measured target poses against the predicted ones."""
        return self.camera.error(self.setup, X, Y, E), None


def _psd(V: Array) -> Array:
    """The nearest symmetric positive semi-definite matrix (eigenvalues clipped at 0).

    The covariance of the log variance components is the inverse of their Fisher information; where two
    components explain nearly the same residuals (robot and camera noise at the pose level, whose split rests
    on how the adjoints vary over the views) that information is near-singular and its inverse can come out
    indefinite by round-off, which the predictive regions cannot use.
    """
    V = 0.5 * (V + V.T)
    if not V.size:
        return V
    ev, Q = np.linalg.eigh(V)
    return (Q * np.clip(ev, 0.0, None)) @ Q.T


def _pose_view_tests(model: _PoseModel, scales: Array, alpha: float, cov_xy: Array,
                     in_fit: NDArray[np.bool_]) -> dict[str, Array]:
    """Per-view innovation: the view's camera error (flange poses as recorded) under its predicted covariance,
    ``S = S_cam + J_d S_robot J_d^T (+ J_xy C_xy J_xy^T for views left out of the fit, whose error is a
    prediction)``; chi-square with 6 dof for a consistent view."""
    n = model.n
    X, Y = model.X_ref, model.Y_ref
    x = np.zeros(model.n_params)
    r, Jg, Jl = model.evaluate(x)
    e = r[: 6 * n].reshape(n, 6)
    S = np.zeros((n, 6, 6))
    S[:, np.arange(6), np.arange(6)] = (scales[model.group[: 6 * n]] ** 2).reshape(n, 6)
    if model.nv:
        s_d = scales[model.group[6 * n : 12 * n]].reshape(n, 6)  # the flange rows (not the joint-offset prior)
        Jd = Jl[: 6 * n].reshape(n, 6, 6)
        S = S + Jd @ (s_d[:, :, None] ** 2 * np.swapaxes(Jd, 1, 2))
    Jxy = Jg[: 6 * n, :12].reshape(n, 6, 12)
    S = S + (~in_fit)[:, None, None] * (Jxy @ cov_xy @ np.swapaxes(Jxy, 1, 2))
    ev, V = np.linalg.eigh(0.5 * (S + np.swapaxes(S, 1, 2)))
    ev = np.maximum(ev, 1e-3 * ev.max(axis=1, keepdims=True))
    c1 = np.einsum("vi,vij,vj->v", e, (V / ev[:, None, :]) @ np.swapaxes(V, 1, 2), e)
    corr = invert(model.kinematic_poses(x)[0]) @ _implied_T_base_ee(model.setup, X, Y, model.C_meas)
    return {
        "innovation": c1,
        "p": chi2_sf(c1, 6),
        "corr_deg": np.rad2deg(np.linalg.norm(se3_log(corr)[:, :3], axis=1)),
        "corr_mm": 1e3 * np.linalg.norm(corr[:, :3, 3], axis=1),
        "fail": c1 > chi2_ppf(1.0 - alpha, 6),
    }


def _pose_reasons(tests: dict[str, Array] | None, active: NDArray[np.bool_], alpha: float) -> list[str]:
    """Why each view not in ``active`` is out, from the last view tests (empty string for views in the fit)."""
    reasons = [""] * active.size
    for i in np.flatnonzero(~active):
        if tests is not None and tests["fail"][i]:
            reasons[i] = (
                f"robot pose disagrees with the target pose: innovation chi2 = {tests['innovation'][i]:.3g} (6 dof, "
                f"p = {tests['p'][i]:.2g} < {alpha:g}); the target pose implies a flange pose "
                f"{tests['corr_deg'][i]:.3f} deg / {tests['corr_mm'][i]:.2f} mm from the recorded one"
            )
        else:
            reasons[i] = "left out by RANSAC and not re-tested"
    return reasons


def refine_poses(
    T_base_ee: ArrayLike,
    T_cam_target: ArrayLike,
    setup: str = "eye_in_hand",
    X0: ArrayLike | None = None,
    Y0: ArrayLike | None = None,
    *,
    cov_cam: ArrayLike | None = None,
    sigma_robot: tuple[float, float] | None = None,
    estimate_noise: bool = True,
    robust_loss: str | RobustLoss | None = "huber",
    robust_threshold: float = 2.5,
    reject_views: bool = True,
    alpha: float = 1e-3,
    ransac: bool | str = "auto",
    max_rounds: int = 6,
    rng: np.random.Generator | int | None = 0,
    joints: ArrayLike | None = None,
    robot: Any = None,
    joint_offsets: bool | Sequence[int] = True,
    joint_offset_prior_deg: float | None = None,
    kinematics: str | KinematicOptions = "offsets",
    priors: Sequence[Any] = (),
    closed_form: Any = None,
    camera_scale: bool = False,
    scale_drift: bool = False,
    view_times: ArrayLike | None = None,
    scale_segments: ArrayLike | None = None,
) -> RefinementResult:
    """Maximum-likelihood ``A_i X = Y B_i`` on SE(3), with the noise of the robot and of the camera modelled.

    Parameters
    ----------
    T_base_ee : array_like, shape (N, 4, 4)
        Recorded flange poses in the robot base, metres (``docs/conventions.md``).
    T_cam_target : array_like, shape (N, 4, 4)
        Measured target poses in the camera frame, metres.
    setup : {"eye_in_hand", "eye_to_hand"}
    X0, Y0 : array_like, shape (4, 4), optional
        Start values (``T_ee_cam`` / ``T_base_target`` or ``T_base_cam`` / ``T_ee_target``); by default RANSAC over
        views and the best closed form on its inliers.
    cov_cam : array_like, shape (N, 6, 6), optional
        Covariance of each target pose in the left-perturbation tangent of ``T_cam_target`` (see
        :func:`pnp_covariance`); one common variance factor of them is estimated (``estimate_noise``). Without it,
        six per-axis variances of the camera error (rotation about the target origin and translation, camera axes)
        are estimated (see the module notes for what happens to the robot noise then).
    sigma_robot : (float, float), optional
        Flange noise per axis ``(rotation_rad, translation_m)``: held fixed when given; estimated when not (with
        ``cov_cam`` both parts; without it the rotation, the translation being absorbed into the camera's
        translation components, see the module notes).
    estimate_noise : bool
        Estimate the noise scales (with ``False``: ``cov_cam`` taken as it is, ``sigma_robot`` required).
    robust_loss : {"huber", "cauchy"} or RobustLoss or None
        Loss on the camera and prior residual components, in sigmas.
    robust_threshold : float
    reject_views : bool
        Exclude views whose innovation fails the chi-square (6 dof) test at ``alpha``; re-test after each round.
    alpha : float
    ransac : bool or "auto"
        RANSAC over views for the start; ``"auto"``: when no start is given.
    max_rounds : int
    rng : numpy.random.Generator or int or None
        Randomness of RANSAC.
    joints, robot, joint_offsets, joint_offset_prior_deg, kinematics
        The views' joint angles (N, J), radians, and the arm (a :class:`handeyecal.kinematics.DHRobot` or a
        built-in name): the arm's joint zero offsets (``kinematics="dh"``: every identifiable DH parameter) are
        estimated with X and Y, as in :func:`handeyecal.refine.refine_reprojection` (same model, prior and
        checks).
    priors : sequence of handeyecal.lowdof.ComponentPrior
        The user's values for translation components of X and Y, one residual row each
        (:class:`handeyecal.refine.blocks.ComponentPriorBlock`; low-DOF robots, ``handeyecal.lowdof``).
    closed_form : HandEyeResult, optional
        The best closed form of all the views (``calibrate_closed_form(..., method="closed_form")`` with its
        default pairing), when the caller has it: the start uses it where it would solve all the views again.
    camera_scale : bool
        The target poses' translations are known only up to a scale (monocular SfM / visual odometry): measured
        ``s_i t`` for the true ``t``, ``s_i`` estimated with X and Y (:mod:`handeyecal.refine.camera_scale`; the
        closed form's scale is the start, X and Y in the robot's metres). ``cov_cam`` is then in the measured
        units.
    scale_drift : bool
        With ``camera_scale``: the scale drifts, ``s_i = s exp(k tau_i)``, k estimated.
    view_times : array_like, shape (N,), optional
        With ``scale_drift``: the views' times (seconds, any origin) for ``tau_i``; the view order by default.
    scale_segments : array_like, shape (N,), optional
        With ``camera_scale``: a label per view; each segment (at least 3 views, rotating about two axes) has its
        own scale (a visual odometry re-initialised between runs).

    Returns
    -------
    RefinementResult
        ``camera`` is None and the image fields are NaN; ``extra`` holds the camera noise estimates
        (``sigma_cam_rotation_deg``, ``sigma_cam_translation_mm`` per camera axis, or ``cam_variance_factor``),
        ``robot_noise_absorbed`` (False: the robot noise is always modelled) and ``robot_translation_absorbed``
        (True when the flange translation noise is in the camera translation components, and
        ``sigma_robot_translation_m`` NaN). With ``camera_scale``, ``extra["camera_scale"]`` is the estimated scale
        (:func:`handeyecal.refine.camera_scale.scale_summary`) and the camera noise is in metres; the uncertainty
        of X and Y is marginal over the scale (its correlation with them included).

    Raises
    ------
    InvalidInputError
        Bad shapes or covariances that are not symmetric positive definite.
    DegenerateDataError
        Fewer than 3 consistent views, or data that do not determine X and Y.
    """
    t_start = time.perf_counter()
    opts = RefineOptions.of(
        robust_loss, robust_threshold, sigma_robot=sigma_robot, estimate_noise=estimate_noise,
        reject_views=reject_views, alpha=alpha, ransac=ransac, max_rounds=max_rounds, rng=rng, joints=joints,
        robot=robot, joint_offsets=joint_offsets, joint_offset_prior_deg=joint_offset_prior_deg,
        kinematics=kinematics, priors=tuple(priors),
    )
    scale = None
    if camera_scale or scale_drift:
        from .camera_scale import scaled_start

        scale, T_base_ee, T_cam_target, cov_cam = scaled_start(T_base_ee, T_cam_target, setup, cov_cam,
                                                               scale_drift, view_times, rng, scale_segments)
    # the closed form of the caller's (unscaled) poses is no start for the scaled ones
    level = _PoseRefinement(T_base_ee, T_cam_target, setup, X0, Y0, cov_cam, opts,
                            closed_form if scale is None else None, scale)
    rounds = run_rounds(level, (level.active,), opts.reject_views, opts.max_rounds)
    return level.result(rounds, time.perf_counter() - t_start)


class _PoseRefinement:
    """The pose level's rounds (:func:`handeyecal.refine.robust.run_rounds`): the inputs checked, the start, the
    noise groups, and what carries over between rounds; selections are ``(views,)``."""

    def __init__(self, T_base_ee: ArrayLike, T_cam_target: ArrayLike, setup: str, X0: ArrayLike | None,
                 Y0: ArrayLike | None, cov_cam: ArrayLike | None, opts: RefineOptions, closed_form: Any = None,
                 scale: Any = None) -> None:
        _check_setup(setup)
        self.setup, self.opts = setup, opts
        self.scale = scale  # camera motion up to scale (handeyecal.refine.camera_scale.CameraScale) or None
        self.scale_x = None if scale is None else np.zeros(scale.size)
        self.E_rep = E_rep = as_transforms(T_base_ee, "T_base_ee")
        self.C_meas = C_meas = as_transforms(T_cam_target, "T_cam_target")
        self.n = n = E_rep.shape[0]
        if C_meas.shape[0] != n:
            raise InvalidInputError(f"T_base_ee has {n} poses but T_cam_target has {C_meas.shape[0]}")
        if n < 3:
            raise DegenerateDataError(f"only {n} views; need at least 3", quantity="n_views", value=float(n))
        kin = opts.kinematic_model(E_rep)
        self.kin = kin = None if kin is not None and not kin.free.size else kin
        s_rob = opts.sigma_robot
        if s_rob is not None and min(s_rob) <= 0:
            raise InvalidInputError(f"sigma_robot: both components must be positive for pose-level input, got {s_rob}")
        if not opts.estimate_noise and (s_rob is None or cov_cam is None):
            raise InvalidInputError("estimate_noise=False needs both cov_cam and sigma_robot")
        self.cov_given = cov_cam is not None
        self.L_inv = None if cov_cam is None else _whitening(cov_cam, C_meas)
        self.X, self.Y, self.active, self.ransac = start_values(E_rep, C_meas, setup, np.ones(n, bool), X0, Y0,
                                                                opts.ransac, opts.rng, min_ransac_views=4,
                                                                closed_form=closed_form)
        self._noise(s_rob)
        self.dq = np.zeros(0 if kin is None else kin.free.size)
        self.d_all = np.zeros((n, 6))
        self.tests: dict[str, Array] | None = None
        self.model: _PoseModel | None = None

    def _noise(self, s_rob: tuple[float, float] | None) -> None:
        """Noise groups and their start values: the camera's (per axis, pooled or one factor), the robot's.

        Errors in variables, the flange poses always nuisance parameters with their prior. Without cov_cam the
        camera noise is six per-axis components (four below 10 views), and with it one variance factor; the
        robot's rotation and translation are estimated with them unless sigma_robot gives them. A flange
        translation error v moves the target origin by R v (R = R_X^T eye-in-hand, R_X^T R_E eye-to-hand) and
        does not turn it: isotropic noise stays isotropic under any rotation, so it is exactly an isotropic part
        of the per-axis camera translation noise, in every view, whatever the adjoints. The two are not
        separable without cov_cam (measured: their log variances correlate -1), and the camera components
        absorb it, which changes neither X nor its covariance; it is held at its floor and reported NaN. The
        flange rotation noise is separable through its lever arm (it moves the target origin by w x (lever),
        which turns with the views), well eye-in-hand (the camera-to-target distance), weakly eye-to-hand
        (flange to target, centimetres); where the data starve it the engine freezes it, and the camera
        rotation components absorb the rest.
        """
        active, estimate_noise, kin = self.active, self.opts.estimate_noise, self.kin
        self.pooled = pooled = self.L_inv is None and int(active.sum()) < 10
        probe = TrackerPoseBlock(self.C_meas[active], None)
        e0 = probe.error(self.setup, self.X, self.Y, self.E_rep[active])
        rms = np.sqrt(np.median(e0**2, axis=0) / 0.455) + 1e-12  # median of chi2(1) = 0.455
        floors_cam = np.array([SIGMA_FLOORS["rot"]] * 3 + [SIGMA_FLOORS["trans"]] * 3)
        rob0 = np.array([np.deg2rad(0.05), 2e-4])
        if pooled:
            rms = np.sqrt(np.bincount(POOLED_GROUPS, weights=rms**2) / np.bincount(POOLED_GROUPS))
            floors_cam = floors_cam[[0, 2, 3, 5]]
        if self.L_inv is None:
            # start: half of each axis's spread to the camera, the other half to the robot
            scales, floors, estimate = rms / np.sqrt(2.0), floors_cam, np.full(rms.size, estimate_noise)
            half = rms.size // 2
            rob0 = np.array([np.mean(rms[:half]), np.mean(rms[half:])]) / np.sqrt(2.0)
        else:
            scales, floors, estimate = np.array([1.0]), np.array([1e-6]), np.array([estimate_noise])
        est_rob = np.array([s_rob is None and estimate_noise] * 2)
        self.trans_absorbed = s_rob is None and self.L_inv is None
        if s_rob is not None:
            rob0 = np.array(s_rob)
        elif self.trans_absorbed:
            rob0[1], est_rob[1] = SIGMA_FLOORS["trans"], False
        scales = np.concatenate([scales, rob0])
        floors = np.concatenate([floors, [SIGMA_FLOORS["rot"], SIGMA_FLOORS["trans"]]])
        estimate = np.concatenate([estimate, est_rob])
        # no start below the floors: on exact data the spreads are round-off (1e-12), and the flange prior held at
        # its floor against camera rows weighted 1e8 times more made the Schur complement singular
        scales = np.maximum(scales, floors)
        self.n_cam = (4 if pooled else 6) if self.L_inv is None else 1
        names = [f"camera.{i}" for i in range(self.n_cam)] + ["robot.rotation", "robot.translation"]
        self.noise = {g: NoiseGroup(float(a), bool(e), float(f))
                      for g, a, e, f in zip(names, scales, estimate, floors, strict=True)}
        if kin is not None:  # the joint-offset prior: a group of its own, with its sigma given
            self.noise["kinematics.prior"] = NoiseGroup(kin.prior_sigma, False, 0.0)
        if self.opts.priors:  # the user's component priors, whitened by their sigmas
            self.noise["prior.components"] = NoiseGroup(1.0, False, 0.0)

    def _model(self, idx: NDArray[np.intp] | slice) -> _PoseModel:
        kin = self.kin
        return _PoseModel(self.setup, self.E_rep[idx], self.C_meas[idx], self.X, self.Y,
                          None if self.L_inv is None else self.L_inv[idx], True, self.pooled,
                          None if kin is None else (kin.subset(idx) if isinstance(idx, np.ndarray) else kin), self.dq,
                          extra=self.opts.prior_blocks(), scale=None if self.scale is None else self.scale.subset(idx),
                          scale_ref=self.scale_x)

    def fit(self, selection: tuple[NDArray[np.bool_]]) -> Any:
        idx = np.flatnonzero(selection[0])
        self.model = model = self._model(idx)
        x0 = np.concatenate([np.zeros(model.ng), self.d_all[idx].ravel()])
        state = solve(model, x0, *model.noise_arrays(self.noise), self.opts.loss)
        self.noise = model.with_scales(self.noise, state.scales)
        self.X, self.Y, d, _ = model.unpack(state.x)
        self.dq = model.joint_offsets(state.x)
        if self.scale is not None:
            self.scale_x = model.value("camera_scale", state.x).copy()
        self.d_all[idx] = d
        return state

    def test(self, state: Any, selection: tuple[NDArray[np.bool_]]) -> tuple[NDArray[np.bool_]]:
        full = self._model(slice(None))
        self.tests = _pose_view_tests(full, full.noise_arrays(self.noise)[0], self.opts.alpha,
                                      state.cov.gg[:12, :12], selection[0])
        return (~self.tests["fail"],)

    def too_few(self, selection: tuple[NDArray[np.bool_]]) -> DegenerateDataError:
        fixed = self.opts.fixed_robot_noise() + (["cov_cam as given"] if self.cov_given and
                                                 not self.opts.estimate_noise else [])
        return _too_few_views(selection[0], _pose_reasons(self.tests, selection[0], self.opts.alpha), fixed)

    def result(self, rounds: RoundsResult, elapsed: float) -> RefinementResult:
        """The result of the last fit on the final selection."""
        state, model, kin, n, n_cam = rounds.state, self.model, self.kin, self.n, self.n_cam
        active, noise, alpha, tests = rounds.selection[0], self.noise, self.opts.alpha, self.tests
        nan = np.full(n, np.nan)
        innov, pval, cdeg, cmm = (nan.copy() for _ in range(4)) if tests is None else (
            tests["innovation"], tests["p"], tests["corr_deg"], tests["corr_mm"])
        reasons = _pose_reasons(tests, active, alpha)
        views = ViewDiagnostics(active, innov, pval, cdeg, cmm, nan, nan, tuple(reasons), alpha)
        rob_rot = noise["robot.rotation"].sigma
        rob_trans = np.nan if self.trans_absorbed else noise["robot.translation"].sigma
        shares, log_scale_cov = state.shares(np.bincount(model.group, minlength=len(model.group_names)), 12)
        unc = Uncertainty(setup=self.setup, X=self.X, Y=self.Y, cov=state.cov.gg[:12, :12],
                          sigma_robot_rotation_rad=rob_rot, sigma_robot_translation_m=rob_trans, cov_shares=shares,
                          log_scale_cov=_psd(log_scale_cov))
        E_kin = kin.poses(self.E_rep, self.dq)[0] if kin is not None else self.E_rep
        E_est = E_kin.copy()
        E_est[active] = E_kin[active] @ se3_exp(self.d_all[active])
        kq = model.cols.get("kinematics")
        kcal = None if kin is None else kin.calibration(self.dq, state.cov.gg[kq, kq])
        by_group = model.by_group(state.redundancy)
        red = {"camera": float(sum(by_group[f"camera.{i}"] for i in range(n_cam))),
               "robot_rotation": by_group["robot.rotation"], "robot_translation": by_group["robot.translation"]}
        cam = np.array([noise[f"camera.{i}"].sigma for i in range(n_cam)])
        if self.L_inv is None:
            cam = cam[POOLED_GROUPS] if self.pooled else cam
            extra = {"sigma_cam_rotation_deg": np.rad2deg(cam[:3]), "sigma_cam_translation_mm": 1e3 * cam[3:6],
                     "robot_noise_absorbed": False, "robot_translation_absorbed": self.trans_absorbed,
                     "camera_components": "pooled" if self.pooled else "per_axis"}
        else:
            extra = {"cam_variance_factor": float(cam[0] ** 2), "robot_noise_absorbed": False,
                     "robot_translation_absorbed": False}
        if self.scale is not None:  # camera motion up to scale: the estimate, its covariance, the check
            from .camera_scale import check_determined, scale_summary

            cs = model.cols["camera_scale"]
            cov_s = state.cov.gg[cs, cs]
            check_determined(np.sqrt(np.diag(cov_s)))
            extra["camera_scale"] = scale_summary(self.scale, self.scale_x, cov_s)
        return RefinementResult(
            setup=self.setup, X=self.X, Y=self.Y, camera=None, T_base_ee=E_est, uncertainty=unc, views=views,
            sigma_px=float("nan"), sigma_robot_rotation_rad=rob_rot, sigma_robot_translation_m=rob_trans,
            noise_estimated={"camera": noise["camera.0"].estimate,
                             "robot": bool(self.opts.sigma_robot is None and self.opts.estimate_noise)},
            redundancy=red, reprojection_rms_px=float("nan"), converged=state.converged, n_rounds=rounds.rounds,
            n_vce_iterations=rounds.n_iter, n_evaluations=rounds.nfev, elapsed_s=elapsed, ransac=self.ransac,
            extra=extra, joint_offsets=None if kcal is None else kcal.joint_offsets,
            joint_offsets_sigma=None if kcal is None else kcal.joint_offsets_sigma,
            robot=None if kin is None else kin.robot, tool=None if kin is None else kin.tool, kinematics=kcal,
        )


def _whitening(cov_cam: ArrayLike, C_meas: Array) -> Array:
    """``L^-1`` (n, 6, 6) of the decoupled covariances of the measured target poses (``cov_cam`` (n, 6, 6),
    left tangent), checked symmetric positive definite."""
    n = C_meas.shape[0]
    cc = np.asarray(cov_cam, dtype=float)
    if cc.shape != (n, 6, 6) or not np.isfinite(cc).all():
        raise InvalidInputError(f"cov_cam: expected a finite ({n}, 6, 6) array, got shape {cc.shape}")
    asym = np.abs(cc - np.swapaxes(cc, 1, 2)).max(axis=(1, 2)) / (np.abs(cc).max(axis=(1, 2)) + 1e-300)
    if (asym > 1e-6).any():
        i = int(np.argmax(asym))
        raise InvalidInputError(f"cov_cam[{i}]: not symmetric (relative asymmetry {asym[i]:.2g})", index=i)
    dec = decoupled_covariance(cc, C_meas)
    try:
        L = np.linalg.cholesky(dec)
    except np.linalg.LinAlgError as exc:
        ev = np.linalg.eigvalsh(dec)[:, 0]
        i = int(np.argmin(ev))
        raise InvalidInputError(
            f"cov_cam[{i}]: not positive definite (smallest eigenvalue {ev[i]:.3g})", index=i
        ) from exc
    return np.linalg.inv(L)


def crlb_poses(
    T_base_ee_true: ArrayLike,
    T_cam_target_true: ArrayLike,
    setup: str,
    X_true: ArrayLike,
    Y_true: ArrayLike,
    sigma_robot: tuple[float, float] | None,
    *,
    sigma_cam: ArrayLike | None = None,
    cov_cam: ArrayLike | None = None,
) -> Array:
    """Cramér-Rao lower bound of (X, Y) for the pose-level errors-in-variables model.

    Each view measures its target pose with error ``eps_i ~ N(0, S_cam_i)`` (the decoupled error of the module
    notes: rotation about the target origin and origin translation, camera axes), and its flange pose with error
    ``d_i ~ N(0, diag(s_rot² I3, s_trans² I3))`` (right perturbation, flange frame), a nuisance. Linearised at the
    truth, the camera error is ``e_i = J_i xi + J_d,i d_i + eps_i``; marginalising ``d_i`` gives
    ``e_i ~ N(J_i xi, S_i)``, ``S_i = S_cam_i + J_d,i S_robot J_d,i^T``, and the bound is
    ``(sum_i J_i^T S_i^-1 J_i)^-1`` (the same as keeping ``d_i`` as parameters with their prior and taking the
    Schur complement, as :func:`handeyecal.refine.crlb_reprojection` does).

    Parameters
    ----------
    T_base_ee_true : array_like, shape (N, 4, 4)
        True flange poses, metres.
    T_cam_target_true : array_like, shape (N, 4, 4)
        True target poses in the camera frame, metres.
    setup : {"eye_in_hand", "eye_to_hand"}
    X_true, Y_true : array_like, shape (4, 4)
    sigma_robot : (float, float) or None
        Flange noise per axis ``(rotation_rad, translation_m)``; None for exact flange poses.
    sigma_cam : array_like, shape (6,), optional
        Per-axis sigmas of the decoupled camera error (rotation about camera x, y, z in rad, then translation
        along camera x, y, z in m), the same for every view.
    cov_cam : array_like, shape (N, 6, 6), optional
        Instead of ``sigma_cam``: each target pose's covariance in the left tangent of ``T_cam_target``.

    Returns
    -------
    ndarray, shape (12, 12)
        Lower bound on the covariance of ``(xi_X, xi_Y)`` (left tangent, rotation first).
    """
    _check_setup(setup)
    E = as_transforms(T_base_ee_true, "T_base_ee_true")
    C = as_transforms(T_cam_target_true, "T_cam_target_true")
    X = as_transforms(X_true, "X_true", single=True)
    Y = as_transforms(Y_true, "Y_true", single=True)
    n = E.shape[0]
    if (sigma_cam is None) == (cov_cam is None):
        raise InvalidInputError("crlb_poses: give exactly one of sigma_cam and cov_cam")
    if cov_cam is not None:
        S = decoupled_covariance(cov_cam, C)
    else:
        S = np.broadcast_to(np.diag(np.asarray(sigma_cam, dtype=float) ** 2), (n, 6, 6)).copy()
    model = _PoseModel(setup, E, C, X, Y, None, robot_free=True)
    _, Jg, Jl = model.evaluate(np.zeros(model.n_params))
    Jg = Jg[: 6 * n].reshape(n, 6, model.ng)[:, :, :12]
    if sigma_robot is not None:
        Jd = Jl[: 6 * n].reshape(n, 6, 6)
        s2 = np.r_[[sigma_robot[0] ** 2] * 3, [sigma_robot[1] ** 2] * 3]
        S = S + Jd @ (s2[:, None] * np.swapaxes(Jd, 1, 2))
    info = np.einsum("vai,vab,vbj->ij", Jg, np.linalg.inv(S), Jg)
    return np.linalg.inv(info)
