"""Diagnosis: can the data and the result be trusted, and if not, why not?

Before solving, :func:`run_checks` (module :mod:`~handeyecal.diagnose.checks`) looks for inconsistent view pairs
and the views behind them, inverted or swapped poses, a wrong scale (square size, units), degenerate motions and
time skew; :func:`check_distortion` whether given intrinsics miss the radial distortion the corners show.
After solving, :mod:`~handeyecal.diagnose.validation` measures the leave-one-view-out prediction error
(:func:`loo_validation`), the spread of the fixed transform over the views (:func:`transform_consistency`) and
the agreement of the closed-form solvers (:func:`solver_agreement`), and :func:`verdict` says "good", "usable"
or "do_not_use", with the reasons. :func:`diagnose` runs everything and lays it out for ``result.json``.

Every finding is a :class:`Finding` with a stable ``code``, a ``severity``, a one-sentence ``message`` with the
measured figure, ``advice``, the ``value`` and ``unit``, and the ``views`` implicated. Good data give no findings.

Frames and units: ``docs/conventions.md``. This package is part of the math core and never imports OpenCV.
"""

from __future__ import annotations

from .checks import (
    SEVERITIES,
    CheckReport,
    Finding,
    PairInvariants,
    check_degeneracy,
    check_inversion,
    check_pairs,
    check_scale,
    check_time_skew,
    pair_invariants,
    run_checks,
    worst_severity,
)
from .intrinsics import check_distortion
from .validation import (
    LEVELS,
    Agreement,
    Consistency,
    Diagnosis,
    LooReport,
    Verdict,
    diagnose,
    loo_validation,
    predict_target_poses,
    solver_agreement,
    transform_consistency,
    verdict,
)

__all__ = [
    "LEVELS",
    "SEVERITIES",
    "Agreement",
    "CheckReport",
    "Consistency",
    "Diagnosis",
    "Finding",
    "LooReport",
    "PairInvariants",
    "Verdict",
    "check_degeneracy",
    "check_distortion",
    "check_inversion",
    "check_pairs",
    "check_scale",
    "check_time_skew",
    "diagnose",
    "loo_validation",
    "pair_invariants",
    "predict_target_poses",
    "run_checks",
    "solver_agreement",
    "transform_consistency",
    "verdict",
    "worst_severity",
]
