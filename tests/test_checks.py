"""Checks before solving (handeyecal.diagnose.checks): quiet on good data, and each one fires on data built to
trigger it, naming the right views and the right fix.

Simulated data: ``handeyecal.simulate.simulate_poses`` with realistic noise (robot 0.02 deg / 0.1 mm, camera
0.05 deg / 0.3 mm lateral, 1.2 mm in depth). Ground truth comes from the simulator: the outlier views it corrupted,
the inversion or scale applied here.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from handeyecal.diagnose import (
    CheckReport,
    Finding,
    check_degeneracy,
    check_inversion,
    check_pairs,
    check_scale,
    check_time_skew,
    pair_invariants,
    run_checks,
)
from handeyecal.errors import InvalidInputError
from handeyecal.se3 import invert, make_transform, so3_exp
from handeyecal.simulate.poses import NoiseModel, perturb_camera, perturb_robot, simulate_poses

SETUPS = ("eye_in_hand", "eye_to_hand")
NOISE = NoiseModel(robot_rot_deg=0.02, robot_trans_mm=0.1, cam_rot_deg=0.05, cam_trans_mm=0.3)
OUTLIERS = NoiseModel(robot_rot_deg=0.02, robot_trans_mm=0.1, cam_rot_deg=0.05, cam_trans_mm=0.3, outlier_fraction=0.15)


def _other(setup: str) -> str:
    return "eye_to_hand" if setup == "eye_in_hand" else "eye_in_hand"


def _scaled(T_cam_target: np.ndarray, factor: float) -> np.ndarray:
    """Target poses with every camera-side length multiplied by ``factor`` (wrong square size, unit mix-up)."""
    C = T_cam_target.copy()
    C[:, :3, 3] *= factor
    return C


def _single_axis_scene(setup: str, n: int = 20, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A SCARA-like robot: the flange points down and rotates only about the base's vertical axis."""
    rng = np.random.default_rng(seed)
    th = rng.uniform(-np.pi / 2, np.pi / 2, n)
    E = make_transform(
        so3_exp(np.c_[np.zeros(n), np.zeros(n), th]) @ so3_exp([np.pi, 0.0, 0.0]),
        np.c_[rng.uniform(0.35, 0.65, n), rng.uniform(-0.15, 0.15, n), rng.uniform(0.45, 0.6, n)],
    )
    if setup == "eye_in_hand":  # camera on the flange looking down, target on the table
        X = make_transform(so3_exp([0.02, -0.03, 0.4]), [0.05, -0.02, 0.06])
        Y = make_transform(so3_exp([np.pi, 0.0, 0.0]) @ so3_exp([0.0, 0.0, 0.3]), [0.45, -0.05, 0.0])
        C = invert(X) @ invert(E) @ Y
    else:  # camera above the workspace looking down, target under the flange
        X = make_transform(so3_exp([np.pi, 0.0, 0.0]) @ so3_exp([0.0, 0.0, 0.2]), [0.5, 0.0, 1.1])
        Y = make_transform(so3_exp([0.0, 0.0, 0.5]), [0.01, -0.02, 0.05])
        C = invert(X) @ E @ Y
    assert (C[:, 2, 3] > 0).all()  # the target is in front of the camera in every view
    return perturb_robot(E, 0.02, 0.1, rng), perturb_camera(C, NOISE, rng)


# ----------------------------------------------------------------------------------------------------------------
# quiet on good data
# ----------------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("setup", SETUPS)
def test_quiet_on_good_data(setup):
    rng = np.random.default_rng(5)
    for seed in range(10):
        ds = simulate_poses(setup, 20, NOISE, rng=seed)
        t_robot = 100.0 + 4.0 * np.arange(20)
        t_camera = t_robot + rng.normal(0.0, 0.003, 20)  # 3 ms of jitter, no skew
        rep = run_checks(
            ds.T_base_ee, ds.T_cam_target, setup, timestamps_robot=t_robot, timestamps_camera=t_camera,
            square_m=0.025,
        )
        assert rep.findings == (), f"seed {seed}: {[f.message for f in rep.findings]}"
        assert rep.worst == "ok"
        # the figures are there, and measure what they say
        assert rep.figures["pairs"]["n_pairs"] == 190
        assert rep.figures["pairs"]["implicated_views"] == []
        assert abs(rep.figures["scale"]["ratio"] - 1.0) < 0.02
        assert rep.figures["scale"]["implied_square_mm"] == pytest.approx(25.0 / rep.figures["scale"]["ratio"])
        assert rep.figures["degeneracy"]["axis_spread_deg"] > 30.0
        assert rep.figures["inversion"]["corrected"] == {"invert_robot": False, "invert_target": False, "setup": setup}
        json.dumps(rep.to_dict())  # JSON-ready


@pytest.mark.parametrize("setup", SETUPS)
def test_quiet_on_exact_data(setup):
    ds = simulate_poses(setup, 12, rng=3)
    rep = run_checks(ds.T_base_ee, ds.T_cam_target, setup)
    assert rep.findings == ()
    assert rep.figures["inversion"]["given"]["rms_rotation_deg"] < 1e-6
    assert rep.figures["scale"]["ratio"] == pytest.approx(1.0, abs=1e-9)


def test_invariants_are_equal_on_exact_data():
    ds = simulate_poses("eye_to_hand", 10, rng=2)
    inv = pair_invariants(ds.T_base_ee, ds.T_cam_target, "eye_to_hand")
    assert inv.pairs.shape == (45, 2)
    np.testing.assert_allclose(inv.angle_A_rad, inv.angle_B_rad, atol=1e-9)
    np.testing.assert_allclose(inv.pitch_A_m, inv.pitch_B_m, atol=1e-9)
    # the invariants do not see inverted poses (which is why check_inversion exists)
    flipped = pair_invariants(invert(ds.T_base_ee), invert(ds.T_cam_target), "eye_to_hand")
    np.testing.assert_allclose(flipped.angle_A_rad, inv.angle_A_rad, atol=1e-9)
    np.testing.assert_allclose(flipped.pitch_A_m, inv.pitch_A_m, atol=1e-9)


# ----------------------------------------------------------------------------------------------------------------
# wrong views
# ----------------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("setup", SETUPS)
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_pair_check_implicates_the_wrong_views(setup, seed):
    ds = simulate_poses(setup, 20, OUTLIERS, rng=seed)
    wrong = np.flatnonzero(ds.outliers)
    assert wrong.size == 3
    rep = run_checks(ds.T_base_ee, ds.T_cam_target, setup)
    assert rep.codes() == ("pair_inconsistency",)
    f = rep.findings[0]
    assert f.severity == "error"
    assert f.views == tuple(wrong.tolist())
    assert f"view {wrong[0]}" in f.message and "3 of 20 views" in f.message
    assert f.unit in ("deg", "mm") and f.value > 0


def test_pair_check_survives_30_percent_wrong_views():
    ds = simulate_poses("eye_in_hand", 20, NoiseModel(0.02, 0.1, 0.05, cam_trans_mm=0.3, outlier_fraction=0.3),
                        rng=4)
    rep = check_pairs(ds.T_base_ee, ds.T_cam_target, "eye_in_hand")
    assert rep.findings[0].views == tuple(np.flatnonzero(ds.outliers).tolist())


def test_pair_check_names_views_by_name():
    ds = simulate_poses("eye_in_hand", 20, OUTLIERS, rng=0)
    names = [f"img_{i:02d}.png" for i in range(20)]
    rep = check_pairs(ds.T_base_ee, ds.T_cam_target, "eye_in_hand", view_names=names)
    wrong = np.flatnonzero(ds.outliers)
    assert all(names[i] in rep.findings[0].message for i in wrong)


# ----------------------------------------------------------------------------------------------------------------
# inverted poses, swapped setup
# ----------------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("setup", SETUPS)
def test_inverted_robot_poses(setup):
    ds = simulate_poses(setup, 20, NOISE, rng=1)
    rep = run_checks(invert(ds.T_base_ee), ds.T_cam_target, setup)
    assert rep.codes() == ("inverted_robot_poses",)  # the other checks ran on the corrected poses
    f = rep.findings[0]
    assert f.severity == "error" and "robot_poses: {invert: true}" in f.advice
    assert f.value < 0.2 and f.unit == "deg"  # the corrected fit is at the noise level
    inv = rep.figures["inversion"]
    assert inv["given"]["rms_rotation_deg"] > 5.0
    assert inv["corrected"] == {"invert_robot": True, "invert_target": False, "setup": setup}


@pytest.mark.parametrize("setup", SETUPS)
def test_inverted_target_poses(setup):
    ds = simulate_poses(setup, 20, NOISE, rng=2)
    rep = run_checks(ds.T_base_ee, invert(ds.T_cam_target), setup)
    assert rep.codes() == ("inverted_target_poses",)
    f = rep.findings[0]
    assert "target_poses: {invert: true}" in f.advice and "behind the camera in 20 of 20 views" in f.message
    assert rep.figures["inversion"]["corrected"]["invert_target"] is True


@pytest.mark.parametrize("setup", SETUPS)
def test_both_inverted(setup):
    ds = simulate_poses(setup, 20, NOISE, rng=3)
    rep = check_inversion(invert(ds.T_base_ee), invert(ds.T_cam_target), setup)
    assert rep.codes() == ("inverted_robot_and_target_poses",)


@pytest.mark.parametrize("setup", SETUPS)
def test_swapped_setup(setup):
    ds = simulate_poses(setup, 20, NOISE, rng=4)
    rep = run_checks(ds.T_base_ee, ds.T_cam_target, _other(setup))
    assert rep.codes() == ("swapped_setup",)
    f = rep.findings[0]
    assert f"setup: {setup}" in f.advice
    assert rep.figures["inversion"]["corrected"] == {"invert_robot": False, "invert_target": False, "setup": setup}


def test_inversion_check_quiet_with_wrong_views():
    ds = simulate_poses("eye_to_hand", 20, OUTLIERS, rng=1)
    assert check_inversion(ds.T_base_ee, ds.T_cam_target, "eye_to_hand").findings == ()


# ----------------------------------------------------------------------------------------------------------------
# scale
# ----------------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("setup", SETUPS)
@pytest.mark.parametrize(
    ("factor", "needle"), [(1000.0, "millimetres and the robot poses in metres"), (1e-3, "robot poses are in millim")]
)
def test_scale_unit_mixup(setup, factor, needle):
    ds = simulate_poses(setup, 20, NOISE, rng=5)
    rep = run_checks(ds.T_base_ee, _scaled(ds.T_cam_target, factor), setup)
    assert rep.codes() == ("scale_mismatch",)  # the pair check ran with the scale divided out
    f = rep.findings[0]
    assert f.severity == "error" and needle in f.message and "length_unit" in f.advice
    assert f.value == pytest.approx(factor, rel=0.02)


@pytest.mark.parametrize("setup", SETUPS)
def test_scale_wrong_square_size(setup):
    # printed squares are 18 mm, 25 mm configured: PnP lengths are 25/18 too long
    ds = simulate_poses(setup, 20, NOISE, rng=6)
    rep = check_scale(ds.T_base_ee, _scaled(ds.T_cam_target, 25.0 / 18.0), setup, square_m=0.025)
    assert rep.codes() == ("scale_mismatch",)
    f = rep.findings[0]
    assert f.severity == "error" and "1.39x" in f.message
    assert "18.0 mm rather than the 25.0 mm configured" in f.message
    assert rep.figures["implied_square_mm"] == pytest.approx(18.0, abs=0.2)
    # and the other way round: 25 mm squares configured as 18 mm
    rep = check_scale(ds.T_base_ee, _scaled(ds.T_cam_target, 18.0 / 25.0), setup, square_m=0.018)
    assert rep.figures["implied_square_mm"] == pytest.approx(25.0, abs=0.3)
    assert "25.0 mm rather than the 18.0 mm configured" in rep.findings[0].message


def test_scale_is_checked_on_inverted_poses_too():
    ds = simulate_poses("eye_in_hand", 20, NOISE, rng=7)
    rep = run_checks(invert(ds.T_base_ee), _scaled(ds.T_cam_target, 1000.0), "eye_in_hand")
    assert set(rep.codes()) == {"inverted_robot_poses", "scale_mismatch"}


def test_scale_small_error_is_a_warning_and_tolerance_is_respected():
    ds = simulate_poses("eye_in_hand", 30, NOISE, rng=8)
    C = _scaled(ds.T_cam_target, 1.025)
    rep = check_scale(ds.T_base_ee, C, "eye_in_hand")
    assert rep.codes() == ("scale_mismatch",) and rep.findings[0].severity == "warning"
    assert check_scale(ds.T_base_ee, C, "eye_in_hand", tolerance=0.05).findings == ()


# ----------------------------------------------------------------------------------------------------------------
# degeneracy
# ----------------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("setup", SETUPS)
def test_single_rotation_axis_names_the_undetermined_translation(setup):
    E, C = _single_axis_scene(setup)
    rep = run_checks(E, C, setup)
    assert "degenerate_axis" in rep.codes()
    f = rep.by_code("degenerate_axis")[0]
    X_name = "T_ee_cam" if setup == "eye_in_hand" else "T_base_cam"
    frame = "ee" if setup == "eye_in_hand" else "base"
    assert f.severity == "error"
    assert f"the translation of {X_name} along the rotation axis (0.000, 0.000, 1.000) in the {frame} frame" in (
        f.message
    )
    assert "is not determined" in f.message and f"`prior: {{{X_name}: {{tz_mm: <value>}}}}`" in f.message
    axis = np.array(rep.figures["degeneracy"]["common_axis"])
    assert abs(abs(axis[2]) - 1.0) < 1e-3  # the vertical axis of the flange (eye-in-hand) or base (eye-to-hand)
    assert rep.figures["inversion"].get("skipped")  # nothing to solve: no inversion claimed
    assert rep.by_code("pair_inconsistency") == ()


def test_small_rotations_warn():
    ds = simulate_poses("eye_in_hand", 20, NOISE, rng=0, tilt_max_deg=5.0, roll_max_deg=5.0)
    rep = check_degeneracy(ds.T_base_ee, ds.T_cam_target, "eye_in_hand")
    assert rep.codes() == ("small_rotations",)
    assert rep.findings[0].severity == "warning" and rep.findings[0].value < 10.0


def test_too_few_views():
    ds = simulate_poses("eye_in_hand", 2, NOISE, rng=0)
    rep = check_degeneracy(ds.T_base_ee, ds.T_cam_target, "eye_in_hand")
    assert rep.codes() == ("too_few_views",) and rep.findings[0].value == 2.0


# ----------------------------------------------------------------------------------------------------------------
# time skew
# ----------------------------------------------------------------------------------------------------------------
def _times(n: int = 20, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    t_robot = 1.7e9 + 5.0 * np.arange(n) + rng.uniform(0, 1, n)
    return t_robot, t_robot + rng.normal(0.0, 0.002, n)


def test_time_skew_quiet():
    t_robot, t_camera = _times()
    rep = check_time_skew(t_robot, t_camera)
    assert rep.findings == ()
    assert abs(rep.figures["median_offset_s"]) < 0.005


def test_constant_time_skew():
    t_robot, t_camera = _times()
    rep = check_time_skew(t_robot, t_camera + 0.25)
    assert rep.codes() == ("time_offset",)
    f = rep.findings[0]
    assert f.value == pytest.approx(0.25, abs=0.005) and f.unit == "s"
    assert "0.250 s after the robot's in 20 of 20 views" in f.message


def test_skewed_views():
    t_robot, t_camera = _times()
    t_camera[[3, 11, 17]] += [0.4, -1.5, 0.2]
    rep = check_time_skew(t_robot, t_camera)
    assert rep.codes() == ("time_skew",)
    assert rep.findings[0].views == (3, 11, 17)
    assert rep.findings[0].value == pytest.approx(1.5, abs=0.01)


def test_skewed_views_on_top_of_a_constant_skew():
    t_robot, t_camera = _times()
    t_camera += 0.3
    t_camera[[5, 6]] -= 0.5
    E, C = _poses()
    rep = run_checks(E, C, "eye_in_hand", timestamps_robot=t_robot, timestamps_camera=t_camera)
    assert set(rep.codes()) == {"time_offset", "time_skew"}
    assert rep.by_code("time_skew")[0].views == (5, 6)
    assert rep.figures["time_skew"]["constant_offset"] is True


def _poses():
    ds = simulate_poses("eye_in_hand", 20, NOISE, rng=0)
    return ds.T_base_ee, ds.T_cam_target


# ----------------------------------------------------------------------------------------------------------------
# inputs and the data model
# ----------------------------------------------------------------------------------------------------------------
def test_bad_inputs():
    E, C = _poses()
    with pytest.raises(InvalidInputError, match="timestamps_camera"):
        run_checks(E, C, "eye_in_hand", timestamps_robot=np.zeros(20))
    with pytest.raises(InvalidInputError, match="expected 20 timestamps"):
        run_checks(E, C, "eye_in_hand", timestamps_robot=np.zeros(20), timestamps_camera=np.zeros(19))
    with pytest.raises(InvalidInputError, match="view_names: expected 20 names"):
        run_checks(E, C, "eye_in_hand", view_names=["a"])
    with pytest.raises(InvalidInputError, match="19"):
        run_checks(E, C[:19], "eye_in_hand")
    with pytest.raises(InvalidInputError, match="setup"):
        run_checks(E, C, "eye_on_hand")
    with pytest.raises(InvalidInputError, match="camera_scale"):
        check_pairs(E, C, "eye_in_hand", camera_scale=0.0)
    t = np.zeros(20)
    t[4] = np.nan
    with pytest.raises(InvalidInputError, match=r"timestamps_camera\[4\]"):
        check_time_skew(np.zeros(20), t)


def test_finding_data_model():
    f = Finding("scale_mismatch", "warning", "m", "a", value=1.5, unit="ratio", views=(np.int64(3),))
    assert f.to_dict() == {
        "code": "scale_mismatch", "severity": "warning", "message": "m", "advice": "a", "value": 1.5,
        "unit": "ratio", "views": [3],
    }
    assert Finding("x", "info", "m", "a").to_dict()["value"] is None  # no figure: NaN -> null
    with pytest.raises(InvalidInputError, match="severity"):
        Finding("x", "fatal", "m", "a")
    rep = CheckReport((f, Finding("y", "error", "m", "a")))
    assert rep.worst == "error" and rep.codes() == ("scale_mismatch", "y")
    assert CheckReport().worst == "ok"
