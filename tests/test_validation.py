"""Validation after solving (handeyecal.diagnose.validation), against the simulator's ground truth.

The leave-one-out error is compared with what it estimates: the prediction error of the calibration on views it
has not seen, measured with the true poses the simulator made (the held-out view's true target pose, and fresh
views of the same scene).
"""

from __future__ import annotations

import json

import numpy as np
import pytest

import handeyecal
from handeyecal.camera import CameraModel
from handeyecal.diagnose import (
    CheckReport,
    Finding,
    diagnose,
    loo_validation,
    predict_target_poses,
    run_checks,
    solver_agreement,
    transform_consistency,
    verdict,
)
from handeyecal.errors import DataError, DegenerateDataError, InvalidInputError
from handeyecal.problem import absolute_form
from handeyecal.se3 import invert, make_transform, rotation_distance, transform_points
from handeyecal.simulate.poses import NoiseModel, simulate_poses

SETUPS = ("eye_in_hand", "eye_to_hand")
NOISE = NoiseModel(robot_rot_deg=0.02, robot_trans_mm=0.1, cam_rot_deg=0.05, cam_trans_mm=0.3)
OUTLIERS = NoiseModel(robot_rot_deg=0.02, robot_trans_mm=0.1, cam_rot_deg=0.05, cam_trans_mm=0.3, outlier_fraction=0.15)
CENTER = np.array([0.1, 0.07, 0.0])  # the point the simulated camera aims at, target frame


def linear_fit(E, C, setup):
    """A cheap closed form for the folds (the default, method="closed_form", runs six): AX=YB on the absolute form."""
    return handeyecal.solve_axyb(*absolute_form(setup, E, C), method="linear")


def _grid(cols: int = 9, rows: int = 6, square: float = 0.025) -> np.ndarray:
    c, r = np.meshgrid(np.arange(cols), np.arange(rows))
    return np.c_[c.ravel() * square, r.ravel() * square, np.zeros(c.size)]


CAMERA = CameraModel(K=np.array([[900.0, 0, 640], [0, 900.0, 480], [0, 0, 1]]), dist=np.zeros(5), width=1280,
                     height=960)


# ----------------------------------------------------------------------------------------------------------------
# prediction
# ----------------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("setup", SETUPS)
def test_predict_target_poses_is_exact_on_true_poses(setup):
    sc = simulate_poses(setup, 8, rng=1).scene
    np.testing.assert_allclose(predict_target_poses(sc.T_base_ee, sc.X, sc.Y, setup), sc.T_cam_target, atol=1e-12)


@pytest.mark.parametrize("setup", SETUPS)
def test_loo_is_zero_on_exact_data(setup):
    ds = simulate_poses(setup, 10, rng=2)
    corners = [(_grid(), CAMERA.project(transform_points(T, _grid()))) for T in ds.T_cam_target]
    r = loo_validation(ds.T_base_ee, ds.T_cam_target, setup, camera=CAMERA, corners=corners)
    s = r.summary()
    assert s["max_translation_mm"] < 1e-6 and s["max_rotation_deg"] < 1e-7 and s["max_center_mm"] < 1e-6
    assert s["max_reprojection_rms_px"] < 1e-5
    np.testing.assert_allclose(r.center_point_m, [0.1, 0.0625, 0.0])  # the centre of the 9 x 6 grid
    assert r.findings == () and r.failed == {}


@pytest.mark.parametrize("setup", SETUPS)
def test_loo_error_decomposes_into_prediction_and_measurement_error(setup):
    # The LOO error is predicted-minus-measured = (predicted - true) - (measured - true), the two independent
    # (view k is not in its fold): its mean square is the sum of theirs, both known from the simulator.
    ratios = []
    for seed in range(4):
        ds = simulate_poses(setup, 20, NOISE, rng=seed)
        r = loo_validation(ds.T_base_ee, ds.T_cam_target, setup, fit=linear_fit, target_center_m=CENTER)
        P, T, M = r.T_cam_target_predicted, ds.scene.T_cam_target, ds.T_cam_target
        c = CENTER[None]
        pred_true = 1e3 * np.linalg.norm(transform_points(P, c) - transform_points(T, c), axis=(1, 2))
        meas_true = 1e3 * np.linalg.norm(transform_points(M, c) - transform_points(T, c), axis=(1, 2))
        ratios.append(np.mean(r.center_mm**2) / (np.mean(pred_true**2) + np.mean(meas_true**2)))
        rot = np.mean(r.rotation_deg**2) / (
            np.mean(np.rad2deg(rotation_distance(P, T)) ** 2) + np.mean(np.rad2deg(rotation_distance(M, T)) ** 2)
        )
        assert 0.6 < rot < 1.6
        assert 0.1 < np.sqrt(np.mean(pred_true**2)) < 1.0  # the calibration's own error is real and sub-mm
    assert all(0.8 < q < 1.25 for q in ratios), ratios
    assert 0.9 < np.mean(ratios) < 1.1


@pytest.mark.parametrize("setup", SETUPS)
def test_loo_median_matches_the_error_on_fresh_views(setup):
    # fresh views of the same scene (same true X and Y), predicted by the calibration on all 20 views
    for seed in range(3):
        ds = simulate_poses(setup, 20, NOISE, rng=seed)
        r = loo_validation(ds.T_base_ee, ds.T_cam_target, setup, fit=linear_fit, target_center_m=CENTER)
        X, Y = linear_fit(ds.T_base_ee, ds.T_cam_target, setup)
        fresh = simulate_poses(setup, 300, NOISE, rng=1000 + seed, X=ds.scene.X, Y=ds.scene.Y)
        P = predict_target_poses(fresh.T_base_ee, X, Y, setup)
        c = CENTER[None]
        err = 1e3 * np.linalg.norm(transform_points(P, c) - transform_points(fresh.T_cam_target, c), axis=(1, 2))
        err_rot = np.rad2deg(rotation_distance(P, fresh.T_cam_target))
        s = r.summary()
        assert 0.7 < s["median_center_mm"] / np.median(err) < 1.4
        assert 0.6 < s["median_rotation_deg"] / np.median(err_rot) < 1.5


def test_loo_pixels_measure_the_detected_corners():
    ds = simulate_poses("eye_in_hand", 10, rng=4)
    corners = [(_grid(), CAMERA.project(transform_points(T, _grid()))) for T in ds.T_cam_target]
    corners[6] = (corners[6][0], corners[6][1] + [3.0, 4.0])  # detections of view 6 off by 5 px
    corners[2] = None  # no corners for view 2
    r = loo_validation(ds.T_base_ee, ds.T_cam_target, "eye_in_hand", camera=CAMERA, corners=corners)
    px = r.reprojection_rms_px
    assert px[6] == pytest.approx(5.0, abs=1e-6)
    assert np.isnan(px[2])
    assert np.nanmax(np.delete(px, 6)) < 1e-5
    json.dumps(r.to_dict())


def test_loo_flags_the_wrong_views():
    ds = simulate_poses("eye_in_hand", 20, OUTLIERS, rng=0)
    r = loo_validation(ds.T_base_ee, ds.T_cam_target, "eye_in_hand", fit=linear_fit)
    f = [f for f in r.findings if f.code == "loo_outlier"]
    assert len(f) == 1 and f[0].views == tuple(np.flatnonzero(ds.outliers).tolist())


def test_loo_with_a_pluggable_fit_and_a_failing_fold():
    ds = simulate_poses("eye_to_hand", 12, NOISE, rng=5)
    E = ds.T_base_ee

    def fit(E_sub, C_sub, setup):
        if not any(np.array_equal(T, E[3]) for T in E_sub):
            raise DegenerateDataError("view 3 carries the only tilt")
        return handeyecal.solve_axyb(invert(E_sub), invert(C_sub))  # eye-to-hand absolute form, returns (X, Y)

    r = loo_validation(E, ds.T_cam_target, "eye_to_hand", fit=fit)
    assert r.fit_name == "fit"
    assert list(r.failed) == [3] and "only tilt" in r.failed[3]
    assert np.isnan(r.center_mm[3]) and np.isfinite(np.delete(r.center_mm, 3)).all()
    assert [f.code for f in r.findings] == ["loo_fold_failed"]
    assert r.summary()["median_center_mm"] < 2.0


def test_loo_bad_inputs():
    ds = simulate_poses("eye_in_hand", 6, rng=0)
    with pytest.raises(DataError, match="at least 4 views"):
        loo_validation(ds.T_base_ee[:3], ds.T_cam_target[:3], "eye_in_hand")
    with pytest.raises(InvalidInputError, match="corners: expected 6 entries"):
        loo_validation(ds.T_base_ee, ds.T_cam_target, "eye_in_hand", corners=[None])
    with pytest.raises(InvalidInputError, match=r"corners\[1\]"):
        loo_validation(ds.T_base_ee, ds.T_cam_target, "eye_in_hand",
                       corners=[None, (np.zeros((4, 3)), np.zeros((3, 2)))] + [None] * 4)


# ----------------------------------------------------------------------------------------------------------------
# consistency, agreement
# ----------------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("setup", SETUPS)
def test_consistency_measures_a_known_displacement(setup):
    ds = simulate_poses(setup, 10, rng=6)
    C = ds.T_cam_target.copy()
    C[4] = make_transform(np.eye(3), [0.0, 0.010, 0.0]) @ C[4]  # target of view 4 moved by 10 mm in the camera
    cons = transform_consistency(ds.T_base_ee, C, setup, ds.scene.X)
    assert cons.name == ("T_base_target" if setup == "eye_in_hand" else "T_ee_target")
    # Y_i = A_i X inv(B_i) moves by 10 mm (a rotation maps the displacement); the mean by a tenth of it
    assert cons.translation_deviation_mm[4] == pytest.approx(9.0, abs=1e-6)
    np.testing.assert_allclose(np.delete(cons.translation_deviation_mm, 4), 1.0, atol=1e-6)
    assert cons.max_rotation_deg < 1e-6 and cons.to_dict()["worst_view_translation"] == 4


@pytest.mark.parametrize("setup", SETUPS)
def test_solver_agreement(setup):
    good = simulate_poses(setup, 20, NOISE, rng=7)
    a = solver_agreement(good.T_base_ee, good.T_cam_target, setup)
    assert a.findings == () and a.failed == {}
    assert len(a.X_by_method) == len(handeyecal.AXXB_METHODS) + len(handeyecal.AXYB_METHODS)
    assert 0 < a.spread_translation_mm < 5.0 and 0 < a.spread_rotation_deg < 0.5
    exact = simulate_poses(setup, 20, rng=7)
    a = solver_agreement(exact.T_base_ee, exact.T_cam_target, setup)
    assert a.spread_translation_mm < 1e-6 and a.spread_rotation_deg < 1e-6
    bad = simulate_poses(setup, 20, OUTLIERS, rng=0)
    a = solver_agreement(bad.T_base_ee, bad.T_cam_target, setup)
    assert [f.code for f in a.findings] == ["solver_disagreement"]
    # an uncertainty that explains the spread silences it; a tight one lowers the bar to the floors
    assert solver_agreement(bad.T_base_ee, bad.T_cam_target, setup, uncertainty=[0.1] * 3 + [0.1] * 3).findings == ()
    tight = solver_agreement(good.T_base_ee, good.T_cam_target, setup, uncertainty=np.diag([1e-12] * 6))
    assert tight.allowed_rotation_deg == 0.05 and tight.allowed_translation_mm == 0.5
    with pytest.raises(InvalidInputError, match="uncertainty"):
        solver_agreement(good.T_base_ee, good.T_cam_target, setup, uncertainty=np.zeros(3))


# ----------------------------------------------------------------------------------------------------------------
# verdict
# ----------------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("setup", SETUPS)
def test_verdict_good_on_good_data(setup):
    for seed in range(3):
        ds = simulate_poses(setup, 20, NOISE, rng=seed)
        d = diagnose(ds.T_base_ee, ds.T_cam_target, setup, fit=linear_fit)
        assert d.verdict.level == "good", d.verdict.reasons
        assert d.worst == "ok"
        assert d.verdict.reasons[0].startswith("median leave-one-view-out prediction error")
        out = d.to_dict()
        json.dumps(out)
        assert set(out) == {"checks", "validation", "verdict"}
        assert set(out["validation"]) == {"loo", "consistency", "agreement", "stability"}
        assert out["verdict"]["level"] == "good"


@pytest.mark.parametrize("setup", SETUPS)
def test_verdict_do_not_use_on_wrong_views(setup):
    ds = simulate_poses(setup, 20, OUTLIERS, rng=1)
    d = diagnose(ds.T_base_ee, ds.T_cam_target, setup, fit=linear_fit)
    assert d.verdict.level == "do_not_use"
    assert d.verdict.reasons[0].startswith("pair_inconsistency")
    # the checks alone decide it (an error finding), and so does the leave-one-out error alone
    assert verdict(d.checks, None).level == "do_not_use"
    assert verdict(None, d.loo).level == "do_not_use"


def test_error_findings_on_excluded_views_become_warnings():
    """A pair-check error naming views the calibration excluded is demoted to a warning that says so; one that also
    names a view still in use stays an error."""
    ds = simulate_poses("eye_in_hand", 20, OUTLIERS, rng=1)
    d = diagnose(ds.T_base_ee, ds.T_cam_target, "eye_in_hand", fit=linear_fit)
    (pair,) = d.checks.by_code("pair_inconsistency")
    assert pair.severity == "error" and len(pair.views) >= 2
    out = diagnose(ds.T_base_ee, ds.T_cam_target, "eye_in_hand", fit=linear_fit, excluded_views=pair.views)
    (demoted,) = out.checks.by_code("pair_inconsistency")
    assert demoted.severity == "warning" and demoted.message.endswith("the refinement excluded these views from the "
                                                                      "result")
    part = diagnose(ds.T_base_ee, ds.T_cam_target, "eye_in_hand", fit=linear_fit, excluded_views=pair.views[:1])
    assert part.checks.by_code("pair_inconsistency")[0].severity == "error"


@pytest.mark.parametrize("setup", SETUPS)
def test_verdict_do_not_use_on_inverted_poses(setup):
    ds = simulate_poses(setup, 20, NOISE, rng=2)
    d = diagnose(invert(ds.T_base_ee), ds.T_cam_target, setup, fit=linear_fit)
    assert d.verdict.level == "do_not_use"
    assert d.verdict.reasons[0].startswith("inverted_robot_poses")
    assert d.loo.summary()["median_center_mm"] > 20.0


def test_verdict_levels_and_thresholds():
    ds = simulate_poses("eye_in_hand", 20, NOISE, rng=3)
    E, C = ds.T_base_ee, ds.T_cam_target
    checks = run_checks(E, C, "eye_in_hand")
    loo = loo_validation(E, C, "eye_in_hand", fit=linear_fit)
    assert verdict(checks, loo).level == "good"
    assert verdict(checks, loo, tolerance_mm=0.2, usable_mm=0.3).level == "do_not_use"
    v = verdict(checks, loo, tolerance_mm=0.2)
    assert v.level == "usable" and "good below 0.20 mm" in v.reasons[0]
    assert verdict(checks, None).level == "usable"  # nothing predicted: at best usable
    assert verdict(checks, loo, uncertainty=[0.0] * 3 + [0.002] * 3).level == "usable"  # 3.5 mm sigma norm
    warned = CheckReport((Finding("time_offset", "warning", "clocks offset by 0.3 s", "fix the clock"),))
    v = verdict(warned, loo)
    assert v.level == "usable" and v.reasons[0] == "time_offset: clocks offset by 0.3 s"
    with pytest.raises(InvalidInputError, match="thresholds"):
        verdict(checks, loo, tolerance_mm=6.0)


def test_verdict_usable_on_a_noisy_camera():
    noisy = NoiseModel(robot_rot_deg=0.02, robot_trans_mm=0.1, cam_rot_deg=0.1, cam_trans_mm=1.0)
    ds = simulate_poses("eye_to_hand", 20, noisy, rng=0)
    d = diagnose(ds.T_base_ee, ds.T_cam_target, "eye_to_hand", fit=linear_fit)
    assert d.checks.findings == ()
    assert d.verdict.level == "usable" and 2.0 < d.loo.summary()["median_center_mm"] < 5.0


def test_max_folds_fits_an_evenly_spread_subset_and_the_jackknife_is_scaled_to_all_views():
    """60 views, pose level: with ``max_folds=20`` only 20 evenly spread folds are fitted (the others NaN, a
    ``loo_subset`` note), and the jackknife scaled to all 60 views (``n_views``) matches the full jackknife's trace
    within its sampling (0.6-1.6x: 20 folds, about 6 x 19 degrees of freedom); scaled as if 20 views were all
    (the plausible bug) it reads about a third."""
    from handeyecal.refine.uncertainty import jackknife_stability

    d = simulate_poses("eye_in_hand", 60, NoiseModel(robot_rot_deg=0.05, robot_trans_mm=0.3, cam_rot_deg=0.05,
                                                     cam_trans_mm=0.3), rng=4)
    E, C = d.T_base_ee, d.T_cam_target
    full = handeyecal.calibrate_poses(E, C, "eye_in_hand")

    def fold_fit(keep):
        return handeyecal.calibrate_poses(E[keep], C[keep], "eye_in_hand")

    sub = loo_validation(E, C, "eye_in_hand", fold_fit=fold_fit, max_folds=20)
    fitted = np.isfinite(sub.X_folds).all(axis=(1, 2))
    assert fitted.sum() == 20 and fitted[0] and fitted[-1]
    assert any(f.code == "loo_subset" for f in sub.findings)
    every = loo_validation(E, C, "eye_in_hand", fold_fit=fold_fit)
    assert np.isfinite(every.X_folds).all() and not any(f.code == "loo_subset" for f in every.findings)
    _, s_all = jackknife_stability(full.uncertainty, every.X_folds, every.Y_folds)
    _, s_sub = jackknife_stability(full.uncertainty, sub.X_folds[fitted], sub.Y_folds[fitted],
                                   np.flatnonzero(fitted), n_views=60)
    _, s_bug = jackknife_stability(full.uncertainty, sub.X_folds[fitted], sub.Y_folds[fitted],
                                   np.flatnonzero(fitted))
    ratio = np.trace(s_sub.cov_jackknife) / np.trace(s_all.cov_jackknife)
    assert 0.6 < ratio < 1.6, ratio
    assert np.trace(s_bug.cov_jackknife) / np.trace(s_all.cov_jackknife) < 0.5
