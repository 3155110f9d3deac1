"""The arm's kinematic errors as parameters of the refinement: joint zero offsets, or every identifiable DH parameter.

Given the joint angles ``q_i`` the controller recorded with each flange pose, a view's flange pose becomes

    ``E_i(delta) = E_rep_i @ inv(tool) @ inv(fk(q_i)) @ fk_delta(q_i) @ tool``

with ``fk`` the nominal arm, ``fk_delta`` the arm with its DH parameters changed by ``delta`` (joint zero offsets,
link offsets d, lengths a, twists alpha; :meth:`handeyecal.kinematics.DHRobot.with_dh_delta`) and ``tool`` the
controller's flange-to-recorded-frame transform, measured from the data. Two models (:class:`KinematicOptions`):

- ``offsets``: the joint zero offsets only (the configuration-dependent error of a calibrated arm whose joints
  deflect, or of one never calibrated);
- ``dh``: every DH parameter the data can determine. The hand-eye unknowns X and Y absorb an error of the arm's
  base and of its tool exactly (6 + 6 degrees of freedom), and with them some DH parameters (standard DH: the first
  joint's offset and d, all four of the last joint's; modified DH: all four of the first joint's, the last one's
  offset and d); parallel axes make others exact combinations of each other (the UR arms' d2, d3, d4 move the
  flange alike). These are found per dataset, from the stacked Jacobian of the flange poses over the views with the
  directions X and Y produce projected out, and held at nominal (:func:`identifiability`); every other parameter is
  estimated with a zero-mean prior (sub-millimetre for lengths, hundredths of a degree for twists, configurable),
  which keeps the combinations the views determine only weakly bounded, smoothly: no threshold decides them. How
  well each was determined is reported after the fit (:class:`KinematicCalibration`: its one-sigma against the
  prior's, its correlations, the number of combinations the data determine better than the prior).

The refinement's parameters are the deltas in units of their prior sigmas (``p = delta / prior``), so that the
models' prior rows are ``p`` with unit sigma.

This module is part of the math core and never imports OpenCV.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..errors import InvalidInputError
from ..kinematics import DHRobot, offset_flange_poses
from ..se3 import adjoint, invert, se3_log

Array = NDArray[np.float64]

__all__ = ["KINEMATIC_MODELS", "KinematicCalibration", "KinematicOptions", "identifiability"]

#: Recorded flange poses whose implied tool transform ``inv(fk(q)) @ T_base_ee`` spreads by more than this
#: (metres, radians) do not belong to the joint angles under the given model (wrong robot, joint order or unit).
TOOL_SPREAD_LIMIT = (0.02, np.deg2rad(5.0))
#: The kinematic models: joint zero offsets only, or every identifiable DH parameter.
KINEMATIC_MODELS = ("offsets", "dh")
#: A parameter whose effect on the flange poses keeps less than this fraction of its norm once the directions of
#: X, Y and the parameters before it are projected out is exactly absorbed or redundant (structural: exact
#: dependencies leave ~1e-15; the data's weakly determined combinations are left to the prior).
EXACT_TOL = 1e-6


@dataclass(frozen=True)
class KinematicOptions:
    """Which kinematic errors the refinement estimates, and their zero-mean priors (one sigma).

    Parameters
    ----------
    model : {"offsets", "dh"}
        ``offsets``: the joint zero offsets; ``dh``: every identifiable DH parameter (offsets, d, a, alpha).
    offset_prior_deg : float
        Prior of each joint zero offset, degrees (a calibrated arm's are a fraction of a degree).
    length_prior_mm : float
        Prior of each link offset d and length a, millimetres (``dh``).
    twist_prior_deg : float
        Prior of each link twist alpha, degrees (``dh``).
    """

    model: str = "offsets"
    offset_prior_deg: float = 2.0
    length_prior_mm: float = 0.5
    twist_prior_deg: float = 0.05

    def __post_init__(self) -> None:
        if self.model not in KINEMATIC_MODELS:
            raise InvalidInputError(f"kinematics: expected one of {', '.join(KINEMATIC_MODELS)}, got {self.model!r}")
        for name in ("offset_prior_deg", "length_prior_mm", "twist_prior_deg"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and np.isfinite(v) and v > 0):
                raise InvalidInputError(f"kinematics.{name}: expected a positive number, got {v!r}")

    @classmethod
    def of(cls, value: str | Mapping | KinematicOptions | None,
           offset_prior_deg: float | None = None) -> KinematicOptions:
        """Options from a model name, a mapping of the fields or options (``offset_prior_deg`` overrides theirs
        when given)."""
        if value is None:
            value = "offsets"
        if isinstance(value, Mapping):
            bad = sorted(set(value) - {"model", "offset_prior_deg", "length_prior_mm", "twist_prior_deg"})
            if bad:
                raise InvalidInputError(f"kinematics: unknown option {bad[0]!r}")
            value = cls(**value)
        out = value if isinstance(value, KinematicOptions) else cls(model=str(value))
        return out if offset_prior_deg is None else replace(out, offset_prior_deg=float(offset_prior_deg))

    def prior(self, J: int) -> Array:
        """Prior sigmas (4 J,) in :meth:`DHRobot.dh_parameter_names` order: radians and metres."""
        return np.repeat([np.deg2rad(self.offset_prior_deg), 1e-3 * self.length_prior_mm, 1e-3 * self.length_prior_mm,
                          np.deg2rad(self.twist_prior_deg)], J)


@dataclass(frozen=True)
class _Kinematics:
    """Joint angles of the views and the nominal arm, for the kinematic-error parameters.

    The recorded pose is the controller's ``fk(q) @ T_flange_ee`` (its tool frame, e.g. the Franka Hand's TCP).
    With DH changes delta it becomes ``E_rep @ inv(tool) @ inv(fk(q)) @ fk_delta(q) @ tool``: the recorded pose
    moved by the change delta makes in the nominal kinematics, so the controller's own (possibly calibrated)
    model need not equal the nominal one. ``tool`` is measured from the data (the mean of
    ``inv(fk(q_i)) @ E_rep_i``). ``free`` are the estimated parameters, indices into the 4 J DH parameters
    (:meth:`DHRobot.dh_parameter_names`: the first J are the joint offsets, so joint indices name offsets),
    ``scale`` their units (the parameter is ``delta / scale``; None: 1, radians and metres), ``prior_sigma`` the
    zero-mean prior on the parameters (in those units) that keeps weakly determined combinations bounded.
    """

    robot: Any  # handeyecal.kinematics.DHRobot
    q: Array  # (n, J) joint angles, radians
    F0: Array  # (n, 4, 4) fk(q), T_base_flange of the nominal arm, metres
    tool: Array  # (4, 4) T_flange_ee of the controller, metres
    free: NDArray[np.intp]
    prior_sigma: float
    scale: Array | None = None  # (k,) metres or radians per unit of each free parameter
    model: str = "offsets"
    held: tuple[tuple[int, str], ...] = ()  # parameters held at nominal: (index, why)
    exact: Array | None = None  # (4 J,) fraction of each parameter's effect that X, Y and the others leave

    def subset(self, idx: NDArray[np.intp]) -> _Kinematics:
        return replace(self, q=self.q[idx], F0=self.F0[idx])

    @property
    def units(self) -> Array:
        return np.ones(self.free.size) if self.scale is None else self.scale

    @property
    def names(self) -> list[str]:
        """Names of the free parameters (``joint3.offset``, ``joint2.a``, ...)."""
        all_names = self.robot.dh_parameter_names()
        return [all_names[i] for i in self.free]

    def delta(self, p: Array) -> Array:
        """All 4 J DH changes (radians, metres) for the free parameters p."""
        out = np.zeros(4 * self.q.shape[1])
        out[self.free] = self.units * np.asarray(p, dtype=np.float64)
        return out

    def poses(self, E_rep: Array, p: Array, want_twists: bool = False) -> tuple[Array, Array | None]:
        """Corrected flange poses (n, 4, 4) and, optionally, their twists in the recorded (tool) frame
        (n, 6, n_free): ``E(p + h e_j) = E(p) @ exp(h K[:, :, j])``."""
        arm = self.robot.with_dh_delta(self.delta(p)) if self.free.size else self.robot
        if want_twists:
            F, K = arm.dh_twists(self.q)
            Kr = adjoint(invert(self.tool)) @ (K[:, :, self.free] * self.units)
            return offset_flange_poses(E_rep, self.tool, self.F0, F), Kr
        return offset_flange_poses(E_rep, self.tool, self.F0, arm.fk(self.q)), None

    def calibration(self, p: Array, cov: Array) -> KinematicCalibration:
        """The estimate at p with the covariance ``cov`` (k, k) of p, as a :class:`KinematicCalibration`."""
        J = self.q.shape[1]
        u = self.units
        sigma = np.full(4 * J, np.nan)
        prior = np.full(4 * J, np.nan)
        share = np.full(4 * J, np.nan)
        k = self.free.size
        cov = np.asarray(cov, dtype=np.float64).reshape(k, k)
        var = np.clip(np.diag(cov), 0.0, None)
        sigma[self.free] = u * np.sqrt(var)
        prior[self.free] = u * self.prior_sigma
        share[self.free] = np.clip(1.0 - var / self.prior_sigma**2, 0.0, 1.0)
        d = np.sqrt(np.maximum(var, 1e-300))
        corr = cov / np.outer(d, d) if k else np.zeros((0, 0))
        n_det, cond = 0, float("nan")
        if k:  # the data's information in prior units: the posterior's minus the prior's
            try:
                info = np.linalg.inv(cov) * self.prior_sigma**2 - np.eye(k)
                ev = np.linalg.eigvalsh(0.5 * (info + info.T))
                n_det = int(np.sum(ev > 1.0))
                cond = float(ev.max() / max(ev.min(), 1e-300 * ev.max())) if ev.max() > 0 else float("inf")
            except np.linalg.LinAlgError:
                pass
        return KinematicCalibration(
            robot=self.robot, tool=self.tool, model=self.model, delta=self.delta(p), sigma=sigma,
            prior_sigma=prior, free=self.free.copy(), held=dict(self.held), data_share=share, correlation=corr,
            n_determined=n_det, condition=cond,
            exact=np.full(4 * J, np.nan) if self.exact is None else self.exact.copy(),
        )


@dataclass(frozen=True)
class KinematicCalibration:
    """The arm's estimated kinematic errors (``RefinementResult.kinematics``).

    Attributes
    ----------
    robot : DHRobot
        The nominal arm the errors refer to.
    tool : ndarray, shape (4, 4)
        The controller's flange-to-recorded-frame transform ``mean(inv(fk(q_i)) @ T_base_ee_i)``, metres.
    model : {"offsets", "dh"}
    delta : ndarray, shape (4 J,)
        Estimated change of every DH parameter (:meth:`DHRobot.dh_parameter_names` order: offsets, d, a, alpha;
        radians and metres); 0 for those held at nominal.
    sigma, prior_sigma : ndarray, shape (4 J,)
        Their one-sigma and the prior's (NaN for those held).
    free : ndarray of int
        Indices of the estimated parameters.
    held : dict
        ``{index: why}`` for parameters the data cannot determine: absorbed by X and Y (a base or tool error), or
        an exact combination of parameters before them; not listed: not part of the model (``offsets``).
    data_share : ndarray, shape (4 J,)
        ``1 - sigma² / prior²``: how much of each estimated parameter's uncertainty the data removed (0: the prior
        alone, 1: the data alone).
    correlation : ndarray, shape (k, k)
        Correlations of the estimated parameters.
    n_determined : int
        Combinations of the estimated parameters the data determine better than the prior (eigenvalues of the
        data's information, in prior units, above 1).
    condition : float
        Condition number of that information.
    exact : ndarray, shape (4 J,)
        Fraction of each candidate parameter's effect on the flange poses that X, Y and the parameters before it
        leave (0: exactly absorbed; NaN: not a candidate).
    """

    robot: Any
    tool: Array
    model: str
    delta: Array
    sigma: Array
    prior_sigma: Array
    free: NDArray[np.intp]
    held: dict
    data_share: Array
    correlation: Array
    n_determined: int
    condition: float
    exact: Array

    @property
    def names(self) -> list[str]:
        return self.robot.dh_parameter_names()

    @property
    def joint_offsets(self) -> Array:
        """Joint zero offsets (J,), radians."""
        return self.delta[: self.robot.n_joints].copy()

    @property
    def joint_offsets_sigma(self) -> Array:
        """Their one-sigma (J,), radians; NaN where not estimated."""
        return self.sigma[: self.robot.n_joints].copy()

    def corrected_robot(self) -> DHRobot:
        """The nominal arm with the estimated errors applied."""
        return self.robot.with_dh_delta(self.delta, name=f"{self.robot.name} (calibrated)")

    def flange_poses(self, T_base_ee: Array, joints: ArrayLike) -> Array:
        """Recorded flange poses (N, 4, 4) corrected by the estimate, for their joint angles (N, J), metres."""
        q = np.atleast_2d(np.asarray(joints, dtype=np.float64))
        return offset_flange_poses(T_base_ee, self.tool, self.robot.fk(q), self.corrected_robot().fk(q))

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready: the estimated parameters (mm, deg) with their sigmas, priors, data shares and largest
        correlation, the held ones and why, and every parameter's change ``dh_delta`` (4 J, radians and metres,
        :meth:`DHRobot.dh_parameter_names` order)."""
        names = self.names
        J = self.robot.n_joints

        def unit(i: int) -> tuple[float, str]:
            return (1e3, "mm") if J <= i < 3 * J else (float(np.rad2deg(1.0)), "deg")

        est = []
        for r, i in enumerate(self.free):
            f, u = unit(int(i))
            row = {"name": names[i], "unit": u, "estimate": float(f * self.delta[i]),
                   "sigma": float(f * self.sigma[i]), "prior_sigma": float(f * self.prior_sigma[i]),
                   "data_share": float(self.data_share[i])}
            if self.correlation.shape[0] > 1:
                c = np.abs(self.correlation[r]).copy()
                c[r] = 0.0
                m = int(np.argmax(c))
                row["most_correlated_with"] = names[self.free[m]]
                row["correlation"] = float(self.correlation[r, m])
            est.append(row)
        held = [{"name": names[i], "reason": why,
                 **({"unabsorbed_fraction": float(self.exact[i])} if np.isfinite(self.exact[i]) else {})}
                for i, why in sorted(self.held.items())]
        return {"kinematic_model": self.model, "parameters": est, "held": held,
                "n_determined": int(self.n_determined),
                "condition": None if not np.isfinite(self.condition) else float(self.condition),
                "dh_delta": [float(v) for v in self.delta]}


def identifiability(arm: DHRobot, q: Array, tool: Array, candidates: NDArray[np.intp],
                    scale: Array) -> tuple[NDArray[np.bool_], dict[int, str], Array]:
    """Which candidate DH parameters the views' configurations determine beyond what X and Y absorb.

    The stacked twists (6 n, k) of the flange poses with respect to the candidates (scaled by their priors;
    rotation rows in metres at the arm's reach) have the directions of a base error (``Ad(inv(E_i))``, which Y
    absorbs eye-in-hand and X eye-to-hand) and of a tool error (constant, the other one) projected out; then, in
    the fixed order of ``candidates``, a parameter whose remaining column keeps less than :data:`EXACT_TOL` of its
    norm after the kept ones before it are projected out too is held: absorbed by X and Y, or an exact combination
    of those before it (e.g. the UR arms' d2, d3, d4 along parallel axes).

    Parameters
    ----------
    arm : DHRobot
    q : ndarray, shape (n, J)
        The views' joint angles, radians.
    tool : ndarray, shape (4, 4)
        Flange-to-recorded-frame transform, metres.
    candidates : ndarray of int, shape (k,)
        Indices into the 4 J DH parameters.
    scale : ndarray, shape (k,)
        Their prior sigmas (radians, metres).

    Returns
    -------
    keep : ndarray of bool, shape (k,)
    held : dict
        ``{index: why}`` for the candidates not kept.
    exact : ndarray, shape (4 J,)
        Fraction of each candidate's scaled column left after the projections (NaN for non-candidates).
    """
    n, J = q.shape
    F, K = arm.dh_twists(q)
    Ad_tool_inv = adjoint(invert(tool))
    A = (Ad_tool_inv @ K[:, :, candidates]) * scale  # (n, 6, k) recorded frame
    base = adjoint(invert(F @ tool))  # left perturbation of E_i seen at E_i
    nuis = np.concatenate([base, np.broadcast_to(np.eye(6), (n, 6, 6))], axis=2)  # (n, 6, 12)
    reach = float(np.sum(np.abs(arm.a)) + np.sum(np.abs(arm.d)) + abs(arm.flange_d)) or 1.0
    w = np.r_[[reach] * 3, [1.0] * 3][None, :, None]
    A = (A * w).reshape(6 * n, -1)
    N = (nuis * w).reshape(6 * n, -1)
    U, s, _ = np.linalg.svd(N, full_matrices=False)
    Q = U[:, s > 1e-10 * s.max()]
    names = arm.dh_parameter_names()
    norms = np.linalg.norm(A, axis=0)
    R = A - Q @ (Q.T @ A)
    keep = np.zeros(candidates.size, bool)
    held: dict[int, str] = {}
    exact = np.full(4 * J, np.nan)
    basis = np.zeros((6 * n, 0))
    kept_cols: list[int] = []
    for c, i in enumerate(candidates):
        if norms[c] == 0.0:
            held[int(i)] = "no effect on the flange pose"
            exact[i] = 0.0
            continue
        r_xy = R[:, c]
        frac_xy = float(np.linalg.norm(r_xy) / norms[c])
        r = r_xy - basis @ (basis.T @ r_xy)
        frac = float(np.linalg.norm(r) / norms[c])
        exact[i] = frac
        if frac_xy < EXACT_TOL:
            held[int(i)] = "absorbed by X and Y (a base or tool error)"
        elif frac < EXACT_TOL:
            coef, *_ = np.linalg.lstsq(R[:, kept_cols], r_xy, rcond=None)
            big = [names[candidates[kept_cols[m]]] for m in np.flatnonzero(np.abs(coef) > 1e-3 * np.abs(coef).max())]
            held[int(i)] = "an exact combination of " + ", ".join(big) + " (with X and Y)"
        else:
            keep[c] = True
            kept_cols.append(c)
            basis = np.column_stack([basis, r / np.linalg.norm(r)])
    return keep, held, exact


def _kinematics(joints: ArrayLike | None, robot: Any, which: bool | Sequence[int], prior_deg: float | None,
                E_rep: Array, options: str | KinematicOptions | None = None) -> _Kinematics | None:
    """Validate the kinematic inputs of the refinements; measure the controller's tool frame; choose the
    parameters (:func:`identifiability`).

    ``which``: the joints whose offsets are candidates (True: all, those X and Y absorb are held; False: none; a
    sequence of 0-based joint indices: exactly those); ``prior_deg``: the offsets' prior (None: the options').
    """
    n = E_rep.shape[0]
    if joints is None:
        if robot is not None:
            raise InvalidInputError("robot: given without joints (the joint angles of every view)")
        return None
    from ..kinematics import get_robot

    if robot is None:
        raise InvalidInputError("joints: given without robot (the arm's kinematic model, e.g. 'panda' or 'ur5e')")
    opts = KinematicOptions.of(options, prior_deg)
    arm = get_robot(robot)
    if arm.has_prismatic:
        k = arm.joint_types.index("P")
        raise InvalidInputError(
            f"robot {arm.name}: joint {k + 1} is prismatic (joint_types {arm.joint_types}); joint-offset and DH "
            "calibration (the joints block, refine.kinematics) support revolute arms only: leave the joints block "
            "out (the flange poses alone calibrate a SCARA, with a prior: value for the height)"
        )
    q = np.asarray(joints, dtype=np.float64)
    J = arm.n_joints
    if q.shape != (n, J):
        raise InvalidInputError(f"joints: expected shape ({n}, {J}) for {n} views of the {arm.name}, got {q.shape}")
    bad = ~np.isfinite(q).all(axis=1)
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        raise InvalidInputError(f"joints[{k}]: contains NaN or infinity", index=k)
    explicit = not isinstance(which, bool)
    if which is True:
        offsets = np.arange(J)
    elif which is False:
        offsets = np.zeros(0, np.intp)
    else:
        offsets = np.unique(np.asarray(list(which), dtype=np.intp))
        if offsets.size and (offsets.min() < 0 or offsets.max() >= J):
            raise InvalidInputError(f"joint_offsets: joint indices must be 0..{J - 1}, got {list(which)}")
    from ..formulation import chordal_mean

    F0 = arm.fk(q)
    tools = invert(F0) @ E_rep
    tool = chordal_mean(tools)
    dev = invert(tool)[None] @ tools
    dt = np.linalg.norm(dev[:, :3, 3], axis=1)
    dr = np.linalg.norm(se3_log(dev)[:, :3], axis=1)
    k = int(np.argmax(dt / TOOL_SPREAD_LIMIT[0] + dr / TOOL_SPREAD_LIMIT[1]))
    if dt[k] > TOOL_SPREAD_LIMIT[0] or dr[k] > TOOL_SPREAD_LIMIT[1]:
        raise InvalidInputError(
            f"joints[{k}]: the recorded flange pose is {1e3 * dt[k]:.1f} mm / {np.rad2deg(dr[k]):.2f} deg from the "
            f"{arm.name} model's fk(joints) @ tool (the other views' mean tool frame); expected the same tool frame "
            "in every view: is it the right robot, are the joints in order and in radians?", index=k)
    prior = opts.prior(J)
    candidates = offsets if opts.model == "offsets" else np.r_[offsets, np.arange(J, 4 * J)].astype(np.intp)
    keep, held, exact = identifiability(arm, q, tool, candidates, prior[candidates])
    if explicit:  # the offsets asked for are estimated (the prior bounds them if the data do not)
        for j in offsets:
            keep[np.flatnonzero(candidates == j)] = True
            held.pop(int(j), None)
    free = candidates[keep].astype(np.intp)
    return _Kinematics(arm, q, F0, tool, free, 1.0, prior[free], opts.model, tuple(sorted(held.items())), exact)

