"""Degeneracy checks of hand-eye motions: does a set of motions determine X in ``A_k @ X = X @ B_k``?

A motion ``A_k`` is a relative pose ``inv(A_i) @ A_j`` (``docs/conventions.md``). ``A_k X = X B_k`` determines the
rotation of X only through the rotation axes: ``k_A = R_X k_B`` for every motion. So X is determined by the
closed-form solvers if, and only if, at least two motions rotate by a clear angle about non-parallel axes.

Measured quantities (every one a function of the set of motions, not of their order):

- rotation angle of each motion, degrees; motions rotating by less than ``min_rotation_deg`` are *uninformative*:
  their axis is swamped by measurement noise (a motion by 1 deg with 0.05 deg of pose noise has an axis that is
  uncertain by about 4 deg), and closed-form solvers drop them;
- axis spread of the informative motions, degrees: with the quaternion vector parts ``v_k = sin(theta_k/2) k_k``
  and the eigenvalues ``l1 >= l2 >= l3`` of their scatter ``S = sum_k w_k v_k v_k^T`` (sign-free: an axis is a
  line), ``axis_spread = 2 atan(sqrt(l2 / l1))``. For two equal rotations about axes at an angle phi (as lines,
  phi <= 90 deg) it is exactly phi; for rotations about one axis it is 0. Larger rotations count more, as they do
  in every solver;
- condition number of the rotation system: the linearised alignment residual ``k_A - exp(omega) R_X k_B`` of
  motion k has the Jacobian ``skew(k_A)`` in omega (left perturbation), so the Gauss-Newton matrix weighted like
  the scatter is ``H = sum_k w_k sin^2(theta_k/2) (I - k_k k_k^T) = tr(S) I - S``; the reported figure is
  ``sqrt(cond(H)) = sqrt((l1 + l2) / (l2 + l3))``: 1.41 for two orthogonal equal rotations, infinite for one axis.

What cannot be determined when all axes are parallel (a SCARA robot, a turntable, a pan-only head): the translation
of X along the common axis, whatever the solver, and, for the closed-form solvers that solve the rotation first
(every AX=XB method here), the rotation of X about that axis. :mod:`handeyecal.lowdof` solves such motion jointly
(rotation and translation), tests whether the axes' small spread is more than pose noise, and takes the translation
along the axis from the user's value when it is not.

This module is part of the math core and never imports OpenCV.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation

from ..errors import DegenerateDataError, InvalidInputError
from ..se3 import as_transforms

Array = NDArray[np.float64]

__all__ = [
    "MIN_AXIS_SPREAD_DEG",
    "MIN_ROTATION_DEG",
    "DegeneracyIssue",
    "MotionDiagnostics",
    "check_motions",
    "require_solvable",
]

#: Motions rotating by less than this (degrees) are uninformative and dropped by the closed-form solvers.
MIN_ROTATION_DEG = 1.0
#: Axis spread (degrees, see the module documentation) below which the rotation axes count as parallel.
MIN_AXIS_SPREAD_DEG = 3.0


@dataclass(frozen=True)
class DegeneracyIssue:
    """One reason why the motions do not determine X.

    Attributes
    ----------
    quantity : str
        Machine-readable name of the measured quantity (``"n_motions"``, ``"max_rotation_deg"``,
        ``"n_informative"``, ``"axis_spread_deg"``).
    value : float
        The measured value.
    message : str
        One line: the measured quantity and what would fix it.
    """

    quantity: str
    value: float
    message: str


@dataclass(frozen=True, eq=False)
class MotionDiagnostics:
    """What a set of hand-eye motions can determine.

    Attributes
    ----------
    n_motions : int
        Number of motions given (with positive weight).
    n_informative : int
        Motions whose rotation angle (of A, and of B when given) is at least ``min_rotation_deg``.
    max_rotation_deg, median_rotation_deg : float
        Largest and median rotation angle of the A motions, degrees (0 when there are none).
    axis_spread_deg : float
        Angle spanned by the rotation axes of the informative motions, degrees (module documentation); the smaller
        of the A and B figures when B is given; 0 with fewer than 2 informative motions.
    rotation_condition : float
        Condition number of the linearised rotation system (module documentation); ``inf`` when degenerate.
    common_axis : ndarray, shape (3,), or None
        Unit direction of the (nearly) common rotation axis, in the frame of the A motions (the flange for
        eye-in-hand, see ``docs/conventions.md``), when the axis spread is below ``min_axis_spread_deg``.
    angle_mismatch_median_deg, angle_mismatch_max_deg : float or None
        Median and largest ``|theta_A - theta_B|`` over the motions, degrees (None without B). ``A X = X B`` makes
        the two angles equal, so large values mean wrongly paired, swapped or corrupted poses.
    undetermined : tuple of str
        What the data cannot determine (empty when X is determined).
    issues : tuple of DegeneracyIssue
        Why X is not determined, most fundamental first (empty when solvable).
    min_rotation_deg, min_axis_spread_deg : float
        Thresholds used.
    informative : ndarray of bool, shape (N,)
        Which of the given motions are informative (False for zero-weight motions too).
    """

    n_motions: int
    n_informative: int
    max_rotation_deg: float
    median_rotation_deg: float
    axis_spread_deg: float
    rotation_condition: float
    common_axis: Array | None
    angle_mismatch_median_deg: float | None
    angle_mismatch_max_deg: float | None
    undetermined: tuple[str, ...]
    issues: tuple[DegeneracyIssue, ...]
    min_rotation_deg: float
    min_axis_spread_deg: float
    informative: NDArray[np.bool_] = field(repr=False)

    @property
    def solvable(self) -> bool:
        """True when the closed-form AX=XB solvers can determine X from these motions."""
        return not self.issues


def _axis_scatter(q: Array, w: Array) -> tuple[Array, Array]:
    """Eigenvalues (descending) and eigenvectors of ``sum_k w_k v_k v_k^T`` for quaternions (w, v) (n, 4)."""
    v = q[:, 1:]
    lam, U = np.linalg.eigh((w[:, None] * v).T @ v)
    return np.clip(lam[::-1], 0.0, None), U[:, ::-1]


def _spread_deg(lam: Array) -> float:
    if lam[0] <= 0.0:
        return 0.0
    return float(np.rad2deg(2.0 * np.arctan(np.sqrt(lam[1] / lam[0]))))


def _condition(lam: Array) -> float:
    den = lam[1] + lam[2]
    num = lam[0] + lam[1]
    if num <= 0.0 or den <= 1e-15 * num:
        return float("inf")
    return float(np.sqrt(num / den))


def check_motions(
    A: ArrayLike,
    B: ArrayLike | None = None,
    *,
    min_rotation_deg: float = MIN_ROTATION_DEG,
    min_axis_spread_deg: float = MIN_AXIS_SPREAD_DEG,
    weights: ArrayLike | None = None,
) -> MotionDiagnostics:
    """Measure whether the motions ``A_k`` (and ``B_k``) determine X in ``A_k @ X = X @ B_k``.

    Parameters
    ----------
    A : array_like, shape (N, 4, 4)
        Motions ``inv(A_i) @ A_j`` (robot side; see ``docs/conventions.md``). Any length unit.
    B : array_like, shape (N, 4, 4), optional
        The matching camera-side motions. When given, a motion is informative only if both rotate enough, the
        axis spread is the smaller of the two, and the angle mismatch is reported.
    min_rotation_deg : float
        Motions rotating by less than this are uninformative (default :data:`MIN_ROTATION_DEG`).
    min_axis_spread_deg : float
        Axis spread below which the axes count as parallel (default :data:`MIN_AXIS_SPREAD_DEG`).
    weights : array_like, shape (N,), optional
        Non-negative motion weights (as given to the solver); zero-weight motions are ignored.

    Returns
    -------
    MotionDiagnostics
        Never raises for degenerate data; see :func:`require_solvable`.

    Raises
    ------
    InvalidInputError
        Invalid transforms, unequal counts or bad weights.

    Examples
    --------
    >>> import numpy as np
    >>> from handeyecal.se3 import transform_from_rotvec
    >>> A = transform_from_rotvec(np.deg2rad([[30.0, 0, 0], [0, 30.0, 0]]), np.zeros((2, 3)))
    >>> d = check_motions(A)
    >>> d.solvable, round(d.axis_spread_deg, 6)
    (True, 90.0)
    """
    A = as_transforms(A, "A")
    n_all = A.shape[0]
    qB = None
    if B is not None:
        Bt = as_transforms(B, "B")
        if Bt.shape[0] != n_all:
            raise InvalidInputError(
                f"A and B must hold the same number of motions: A has {n_all}, B has {Bt.shape[0]}"
            )
        qB = _quaternions_wxyz(Bt)
    w = _check_weights(weights, n_all)
    return _diagnose(_quaternions_wxyz(A), qB, w, min_rotation_deg, min_axis_spread_deg)


def _quaternions_wxyz(T: Array) -> Array:
    """Unit quaternions (w, x, y, z), w >= 0, of *validated* transforms or rotations (n, 4, 4) / (n, 3, 3).

    Same as :func:`handeyecal.se3.quaternion_wxyz`, without scipy's second orthonormality check (the input went
    through :func:`handeyecal.se3.as_transforms` already), which is most of the cost for large stacks.
    """
    R = np.asarray(T, dtype=np.float64)[..., :3, :3].reshape(-1, 3, 3)
    if R.shape[0] == 0:
        return np.zeros((0, 4))
    # scalar last, then reordered (scipy's scalar_first goes through numpy.roll, a third of the cost here)
    return Rotation.from_matrix(R, assume_valid=True).as_quat(canonical=True)[:, [3, 0, 1, 2]]


def _check_weights(weights: ArrayLike | None, n: int) -> Array:
    """Validated motion weights (n,): finite, >= 0; ones when None."""
    if weights is None:
        return np.ones(n)
    w = np.asarray(weights, dtype=np.float64)
    if w.shape != (n,):
        raise InvalidInputError(f"weights: expected shape ({n},), one per motion, got {w.shape}")
    bad = ~np.isfinite(w) | (w < 0)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise InvalidInputError(f"weights[{i}]: expected a finite value >= 0, got {w[i]:g}", index=i)
    return w


def _rotation_angles_deg(q: Array) -> Array:
    """Rotation angles in degrees (n,) of quaternions (n, 4) with w >= 0, accurate over [0, 180]."""
    v = q[:, 1:]
    return np.rad2deg(2.0 * np.arctan2(np.sqrt(np.einsum("ni,ni->n", v, v)), q[:, 0]))


def _diagnose(
    qA: Array,
    qB: Array | None,
    w_all: Array,
    min_rotation_deg: float,
    min_axis_spread_deg: float,
    thA: Array | None = None,
    thB: Array | None = None,
) -> MotionDiagnostics:
    """:func:`check_motions` on quaternions (n, 4) of validated motions and validated weights (n,).

    ``thA``, ``thB``: the rotation angles (degrees) of the quaternions, when already computed.
    """
    used = w_all > 0
    n = int(used.sum())
    every = n == used.shape[0]  # the common case: no zero weight, no indexing needed
    thA = _rotation_angles_deg(qA) if thA is None else thA
    informative = used & (thA >= min_rotation_deg)
    thA_used = thA if every else thA[used]
    mismatch_med = mismatch_max = None
    med_rot = 0.0
    if qB is not None:
        thB = _rotation_angles_deg(qB) if thB is None else thB
        informative &= thB >= min_rotation_deg
        if n:
            mm = np.abs(thA_used - (thB if every else thB[used]))
            med_rot, mismatch_med = (float(x) for x in np.median(np.stack([thA_used, mm]), axis=1))
            mismatch_max = float(mm.max())
    elif n:
        med_rot = float(np.median(thA_used))
    n_inf = int(informative.sum())
    max_rot = float(thA_used.max()) if n else 0.0

    spread = 0.0
    cond = float("inf")
    axis: Array | None = None
    if n_inf >= 1:
        all_inf = n_inf == informative.shape[0]
        w_inf = w_all if all_inf else w_all[informative]
        lamA, UA = _axis_scatter(qA if all_inf else qA[informative], w_inf)
        spread = _spread_deg(lamA) if n_inf >= 2 else 0.0
        cond = _condition(lamA)
        if qB is not None:
            lamB, _ = _axis_scatter(qB if all_inf else qB[informative], w_inf)
            if n_inf >= 2:
                spread = min(spread, _spread_deg(lamB))
            cond = max(cond, _condition(lamB))
        axis = UA[:, 0].copy()
        axis *= 1.0 if axis[np.argmax(np.abs(axis))] > 0 else -1.0  # deterministic sign

    issues: list[DegeneracyIssue] = []
    undetermined: tuple[str, ...] = ()
    if n < 2:
        issues.append(
            DegeneracyIssue(
                "n_motions",
                float(n),
                f"only {n} motion{'' if n == 1 else 's'} between poses; need at least 2 motions with non-parallel "
                "rotation axes, i.e. at least 3 poses",
            )
        )
        undetermined = ("rotation of X", "translation of X")
    elif n_inf == 0:
        issues.append(
            DegeneracyIssue(
                "max_rotation_deg",
                max_rot,
                f"largest rotation between poses is {max_rot:.2g} deg; rotate the flange by at least 10-30 deg "
                "between poses, about different axes",
            )
        )
        undetermined = ("rotation of X", "translation of X")
    elif n_inf == 1:
        issues.append(
            DegeneracyIssue(
                "n_informative",
                1.0,
                f"only 1 of {n} motions rotates by at least {min_rotation_deg:g} deg (largest {max_rot:.1f} deg); "
                "need at least 2 such motions about non-parallel axes: rotate the flange by 10-30 deg about "
                "different axes between poses",
            )
        )
        undetermined = ("rotation of X about the rotation axis", "translation of X along the rotation axis")
    elif spread < min_axis_spread_deg:
        ax = np.array2string(axis, precision=3, separator=", ") if axis is not None else "?"
        issues.append(
            DegeneracyIssue(
                "axis_spread_deg",
                spread,
                f"rotation axes of {n_inf} motions span {spread:.2g} deg (need {min_axis_spread_deg:g}); need "
                "rotations about at least two non-parallel axes (tilt the camera about a different axis between "
                f"poses); with one axis {ax} the translation of X along it cannot be determined (method: auto "
                "answers motion about one axis, a SCARA's, with that translation from the config's `prior:` "
                "block)",
            )
        )
        undetermined = (
            f"translation of X along the common rotation axis {ax} (frame of the A motions)",
            "rotation of X about the common rotation axis (closed-form solvers; a joint solver can recover it "
            "from the translations)",
        )
    return MotionDiagnostics(
        n_motions=n,
        n_informative=n_inf,
        max_rotation_deg=max_rot,
        median_rotation_deg=med_rot,
        axis_spread_deg=spread,
        rotation_condition=cond,
        common_axis=axis if issues and issues[0].quantity == "axis_spread_deg" else None,
        angle_mismatch_median_deg=mismatch_med,
        angle_mismatch_max_deg=mismatch_max,
        undetermined=undetermined,
        issues=tuple(issues),
        min_rotation_deg=float(min_rotation_deg),
        min_axis_spread_deg=float(min_axis_spread_deg),
        informative=informative,
    )


def require_solvable(diag: MotionDiagnostics) -> MotionDiagnostics:
    """Raise :class:`~handeyecal.errors.DegenerateDataError` for the first issue of ``diag``; return it otherwise.

    The error's ``quantity`` and ``value`` carry the measured figure; the message says what would fix it.
    """
    if diag.issues:
        issue = diag.issues[0]
        raise DegenerateDataError(issue.message, quantity=issue.quantity, value=issue.value)
    return diag
