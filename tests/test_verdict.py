"""What the verdict and the headline figures say: computed over the views the result used, every reason that lowers
the verdict with its figure, limit, likely cause and advice, and a leave-one-out outlier rule that names real
outliers and not the tail of a smooth distribution."""

from __future__ import annotations

import json
import shutil
from types import SimpleNamespace

import numpy as np
import pytest

from demo_edits import shift_robot_pose
from handeyecal.cli import main
from handeyecal.diagnose.validation import (
    LOO_GAP,
    _outlier_views,
    loo_validation,
    verdict,
)
from handeyecal.simulate import NoiseModel, simulate_poses
from handeyecal.simulate.dataset import ensure_demo_dataset

NOISE = NoiseModel(robot_rot_deg=0.02, robot_trans_mm=0.1, cam_rot_deg=0.05, cam_trans_mm=0.3)
OUTLIERS = NoiseModel(robot_rot_deg=0.02, robot_trans_mm=0.1, cam_rot_deg=0.05, cam_trans_mm=0.3,
                      outlier_fraction=0.15)


def _closed_form(E, C, setup):
    import handeyecal

    r = handeyecal.calibrate_poses(E, C, setup, method="closed_form")
    return r.X, r.Y


# ------------------------------------------------------------------------------------------------------------
# one run of the CLI on the demo with one robot pose 36 mm off: the refinement excludes it
# ------------------------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def bad_pose_run(tmp_path_factory) -> dict:
    tmp = tmp_path_factory.mktemp("verdict")
    data = tmp / "data"
    shutil.copytree(ensure_demo_dataset(), data)
    shift_robot_pose(data)  # view 5, 36 mm off
    out = tmp / "out"
    assert main(["calibrate", str(data / "config.yaml"), "--out", str(out), "--quiet", "--no-report"]) == 0
    return json.loads((out / "result.json").read_text())


def _rms(a):
    a = np.asarray(a, dtype=float)
    return float(np.sqrt(np.mean(a**2)))


def test_headline_residuals_are_over_the_used_views(bad_pose_run):
    d = bad_pose_run
    used = [v for v in d["views"] if v["used"]]
    posed = [v for v in d["views"] if v["residual_rotation_deg"] is not None]
    assert not d["views"][5]["used"] and d["views"][5]["residual_translation_mm"] > 20  # the bad pose
    assert d["residuals"]["n_views"] == len(used) == d["n_used"]
    assert d["residuals"]["rms_translation_mm"] == pytest.approx(_rms([v["residual_translation_mm"] for v in used]))
    assert d["residuals"]["rms_rotation_deg"] == pytest.approx(_rms([v["residual_rotation_deg"] for v in used]))
    assert d["residuals_all_views"]["n_views"] == len(posed) > len(used)
    assert d["residuals_all_views"]["rms_translation_mm"] == pytest.approx(
        _rms([v["residual_translation_mm"] for v in posed]))
    # over the used views the residual is the noise's (sub-millimetre in the demo); over all views the bad pose
    # dominates it
    assert d["residuals"]["rms_translation_mm"] < 1.0 < 5 * d["residuals"]["rms_translation_mm"] < \
        d["residuals_all_views"]["rms_translation_mm"]


def test_consistency_and_held_out_medians_are_over_the_used_views(bad_pose_run):
    d = bad_pose_run
    cons = d["validation"]["consistency"]
    posed = [v for v in d["views"] if v["residual_rotation_deg"] is not None]
    used = np.array([v["used"] for v in posed])
    assert cons["used"] == used.tolist()
    dev = np.array(cons["translation_deviation_mm"])
    assert cons["std_translation_mm"] == pytest.approx(_rms(dev[used]))
    assert dev[~used].min() > 10 * cons["std_translation_mm"]  # the excluded view is far off, and left out
    loo = d["validation"]["loo"]
    assert loo["used"] == used.tolist()
    assert loo["summary"]["median_center_mm"] == pytest.approx(float(np.median(np.array(loo["center_mm"])[used])))
    assert loo["summary"]["max_center_mm"] < np.array(loo["center_mm"])[~used].min()
    spread = next(r for r in d["verdict"]["details"] if r["code"] == "consistency")
    assert "over the used views" in spread["what"]


def test_every_reason_that_lowers_the_verdict_says_why_and_what_to_do(bad_pose_run):
    v = bad_pose_run["verdict"]
    assert len(v["details"]) == len(v["reasons"])
    order = {"good": 0, "usable": 1, "do_not_use": 2}
    grades = [order[r["grade"]] for r in v["details"] if r["grade"] != "info"]
    assert v["level"] == ["good", "usable", "do_not_use"][max(grades)]
    assert v["details"][0]["grade"] == v["level"]  # the deciding reason comes first
    lowering = [r for r in v["details"] if r["grade"] not in ("good", "info")]
    assert lowering, v
    for r in lowering:
        assert r["cause"] and r["advice"], r
    for text, r in zip(v["reasons"], v["details"], strict=True):
        assert text.startswith(r["what"]) and (r["value"] is None or r["value"] in text)


# ------------------------------------------------------------------------------------------------------------
# the verdict's cause for a large uncertainty
# ------------------------------------------------------------------------------------------------------------
def _stability(factor: float, ratio: float) -> SimpleNamespace:
    return SimpleNamespace(stability=SimpleNamespace(factor=factor, ratio_translation=ratio, ratio_rotation=ratio))


def test_a_large_uncertainty_names_the_least_determined_axis_or_the_model_error():
    sig = np.r_[np.deg2rad([0.05, 0.6, 0.05]), 1e-3 * np.array([0.5, 0.5, 0.5])]
    noise = verdict(None, None, uncertainty=sig, frame="ee")
    r = next(r for r in noise.details if r.code == "uncertainty")
    assert noise.level == "do_not_use" and r.grade == "do_not_use"
    assert "rotation about the y axis of ee" in r.cause and "measurement noise" in r.cause
    assert "larger rotations" in r.advice
    assert r.limit.startswith("good below 2.0 mm and 0.20 deg")
    model = verdict(None, None, uncertainty=sig, frame="ee", stability=_stability(9.0, 3.0))
    r = next(r for r in model.details if r.code == "uncertainty")
    assert "disagree" in r.cause and "scaled by 3.0" in r.cause and "joint angles" in r.advice
    shared = verdict(None, None, uncertainty=sig, frame="ee", uncertainty_source="noise model + correlated robot error")
    r = next(r for r in shared.details if r.code == "uncertainty")
    assert "share an error" in r.cause and "joint angles" in r.advice
    good = verdict(None, None, uncertainty=sig / 20, frame="ee")
    r = next(r for r in good.details if r.code == "uncertainty")
    # without a leave-one-out report nothing was predicted: at best usable, and that reason says why
    assert good.level == "usable" and r.grade == "good" and r.cause is None
    assert next(r for r in good.details if r.code == "no_validation").advice


def test_held_out_pixels_far_above_the_images_own_fit_blame_the_robot_poses():
    sig = np.r_[np.deg2rad([0.05, 0.6, 0.05]), 1e-3 * np.array([0.5, 0.5, 0.5])]
    loo = SimpleNamespace(findings=(), summary=lambda: {"median_center_mm": 2.0, "median_rotation_deg": 0.8,
                                                        "median_reprojection_rms_px": 6.9})
    v = verdict(None, loo, uncertainty=sig, stability=_stability(4.0, 2.0), pnp_rms_px=0.26)
    r = next(r for r in v.details if r.code == "uncertainty")
    assert "6.9 px" in r.cause and "0.26 px" in r.cause and "robot poses" in r.cause
    v = verdict(None, loo, uncertainty=sig, stability=_stability(4.0, 2.0), pnp_rms_px=3.0)
    assert "px" not in next(r for r in v.details if r.code == "uncertainty").cause


# ------------------------------------------------------------------------------------------------------------
# the leave-one-out outlier rule
# ------------------------------------------------------------------------------------------------------------
def test_the_tail_of_a_smooth_distribution_is_not_an_outlier():
    # Franka with joints: 0.944 deg was called "much worse" than 0.87 deg
    err = np.array([0.31, 0.42, 0.44, 0.47, 0.52, 0.55, 0.61, 0.66, 0.72, 0.80, 0.87, 0.944])
    out, limit, rest = _outlier_views(err, 0.1)
    assert out.size == 0 and limit >= LOO_GAP * 0.87 and rest == pytest.approx(0.944)


def test_clustered_outliers_are_found_together_and_excluded_views_ignored():
    err = np.array([1.2, 0.9, 47.1, 1.1, 0.8, 48.7, 1.3, 0.7, 1.0, 48.9, 1.4, 0.95])
    out, limit, rest = _outlier_views(err, 1.0)
    assert out.tolist() == [2, 5, 9] and rest == pytest.approx(1.4) and 2.8 <= limit < 47.1
    used = np.ones(12, bool)
    used[[2, 5, 9]] = False  # excluded by the refinement: not outliers of the result
    assert _outlier_views(err, 1.0, used)[0].size == 0


def test_the_rule_finds_gross_errors_and_rarely_fires_on_clean_data():
    """Over 40 clean 12-view sets, the old rule (median + 5 MAD over all views, twice the median) fired in about 15 %
    of the runs; this one in about 5 % (binomial bound below). Every gross robot-pose error (15 % of 20 views) is
    found, none else."""
    false_alarms = 0
    for seed in range(40):
        ds = simulate_poses("eye_in_hand", 12, NOISE, rng=seed)
        r = loo_validation(ds.T_base_ee, ds.T_cam_target, "eye_in_hand", fit=_closed_form)
        false_alarms += any(f.code == "loo_outlier" for f in r.findings)
    assert false_alarms <= 6  # P(X >= 7 | n = 40, p = 0.05) = 0.4 %
    for seed in range(5):
        ds = simulate_poses("eye_in_hand", 20, OUTLIERS, rng=seed)
        r = loo_validation(ds.T_base_ee, ds.T_cam_target, "eye_in_hand", fit=_closed_form)
        f = [f for f in r.findings if f.code == "loo_outlier"]
        truth = tuple(np.flatnonzero(ds.outliers).tolist())
        assert (f[0].views if f else ()) == truth


def test_a_view_predicted_far_off_in_pixels_is_named_with_the_figures():
    px = np.array([2.0, 6.8, 8.5, 7.9, 7.0, 4.5, 2.6, 19.6])
    out, limit, rest = _outlier_views(px, 1.0)
    assert out.tolist() == [7] and rest == pytest.approx(8.5) and limit == pytest.approx(LOO_GAP * 8.5)


def test_a_pair_check_error_on_views_the_refinement_weighs_is_a_warning():
    """Views the Student-t view model kept (and weighs by their fit) make a pair-consistency warning that gives
    their weights, not a "do not use" error: the check's threshold on kept views no longer flips the verdict. With
    the Gaussian model (no weights) the error stays."""
    from handeyecal.diagnose import diagnose

    ds = simulate_poses("eye_in_hand", 20, OUTLIERS, rng=0)
    plain = diagnose(ds.T_base_ee, ds.T_cam_target, "eye_in_hand")
    err = next(f for f in plain.checks.findings if f.code == "pair_inconsistency")
    assert err.severity == "error" and plain.verdict.level == "do_not_use"
    weights = np.linspace(0.3, 1.0, 20)
    weighed = diagnose(ds.T_base_ee, ds.T_cam_target, "eye_in_hand", view_weights=weights)
    f = next(f for f in weighed.checks.findings if f.code == "pair_inconsistency")
    assert f.severity == "warning" and f.views == err.views
    assert f"weights {weights[err.views[0]]:.2f}" in f.message
    assert any(r.code == "pair_inconsistency" and r.grade == "usable" for r in weighed.verdict.details)
    assert not any(r.code == "pair_inconsistency" and r.grade == "do_not_use" for r in weighed.verdict.details)
    # some of the named views excluded, the others weighed: a warning that says which is which
    mixed = diagnose(ds.T_base_ee, ds.T_cam_target, "eye_in_hand", view_weights=weights,
                     excluded_views=err.views[:1])
    f = next(f for f in mixed.checks.findings if f.code == "pair_inconsistency")
    assert f.severity == "warning" and "weights excluded, " in f.message
