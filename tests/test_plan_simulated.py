"""Planned-pose datasets and low-DOF robots with kinematics: the SCARA arm (prismatic joints), ``plan`` with a
SCARA, ``simulate --planned`` closed through ``calibrate`` against the ground truth, Cartesian-plus-wrist motion."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
from scipy.stats import chi2

from handeyecal import calibrate_poses
from handeyecal.cli import main
from handeyecal.errors import InvalidInputError
from handeyecal.kinematics import SCARA, DHRobot, get_robot
from handeyecal.lowdof import make_priors
from handeyecal.plan import PlanSetup, plan_poses, view_checks
from handeyecal.refine import tangent_error
from handeyecal.refine.kinematic_model import _kinematics
from handeyecal.se3 import invert, se3_log, so3_log
from handeyecal.simulate import NoiseModel, simulate_poses
from handeyecal.simulate.dataset import (
    PLANNED_SIGMA_PX,
    _robot_placement,
    default_camera,
    default_target,
    read_ground_truth,
    render_dataset,
    simulate_dataset,
)


# ----------------------------------------------------------------------------------------------------------------
# prismatic joints and the SCARA
# ----------------------------------------------------------------------------------------------------------------
def test_scara_forward_kinematics_twists_and_ik():
    r = get_robot("scara")
    assert r is SCARA and r.joint_types == "RRPR" and r.joint_units() == ["rad", "rad", "m", "rad"]
    q = np.array([[0.3, 0.9, 0.05, 0.4], [-0.5, 1.2, 0.15, -2.0]])
    T = r.fk(q)
    # the flange z points down and the quill moves it straight down by its joint value (metres)
    np.testing.assert_allclose(T[:, :3, 2], [[0, 0, -1]] * 2, atol=1e-12)
    dq = q.copy()
    dq[:, 2] += 0.01
    np.testing.assert_allclose(r.fk(dq)[:, :3, 3] - T[:, :3, 3], [[0, 0, -0.01]] * 2, atol=1e-12)
    # planar reach: a1 + a2 at q2 = 0
    np.testing.assert_allclose(np.hypot(*r.fk([0, 0, 0, 0])[:2, 3]), 0.55, atol=1e-12)
    # twists against finite differences (per radian, per metre)
    _, K = r.joint_twists(q)
    for j in range(4):
        h = 1e-6
        dq = q.copy()
        dq[:, j] += h
        np.testing.assert_allclose(se3_log(invert(T) @ r.fk(dq)) / h, K[:, :, j], atol=1e-6)
    assert np.allclose(K[:, :3, 2], 0.0)  # the prismatic joint does not rotate the flange
    # the d column of dh_twists is the prismatic joint's zero offset
    _, KD = r.dh_twists(q)
    np.testing.assert_allclose(KD[:, :, r.n_joints + 2], K[:, :, 2], atol=1e-12)
    q_ik, ok = r.ik(T[1], r.q_home, rng=0)
    assert ok
    np.testing.assert_allclose(r.fk(q_ik), T[1], atol=1e-8)
    # a pose with a tilted flange is out of a SCARA's reach
    tilted = T[1].copy()
    tilted[:3, :3] = T[1][:3, :3] @ np.array([[1, 0, 0], [0, np.cos(0.2), -np.sin(0.2)], [0, np.sin(0.2), np.cos(0.2)]])
    assert not r.ik(tilted, r.q_home, rng=0)[1]
    d = r.to_dict()
    assert d["joint_types"] == "RRPR" and d["joint_units"][2] == "m" and d["joint_limits"][2] == [0.0, 0.18]


def test_joint_types_are_checked_and_prismatic_calibration_is_refused():
    with pytest.raises(InvalidInputError, match="joint_types must be 2 letters R"):
        DHRobot("x", a=(0, 0), d=(0, 0), alpha=(0, 0), joint_types="RX")
    E = SCARA.fk(np.array([[0.1, 0.5, 0.05, 0.0]] * 3))
    with pytest.raises(InvalidInputError, match=r"joint 3 is prismatic.*revolute arms only"):
        _kinematics(np.array([[0.1, 0.5, 0.05, 0.0]] * 3), "scara", True, None, E)


# ----------------------------------------------------------------------------------------------------------------
# planning with a SCARA
# ----------------------------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def scara_setup() -> PlanSetup:
    target = default_target("chessboard")
    X, Y = _robot_placement("eye_in_hand", target, SCARA, np.random.default_rng(0), (0.35, 0.6))
    return PlanSetup("eye_in_hand", default_camera(), target, X, Y, robot=SCARA, distance_m=(0.35, 0.6),
                     n_candidates=300)


def test_plan_with_a_scara_names_the_undetermined_height(scara_setup):
    ps = scara_setup
    plan = plan_poses(ps, 10, rng=1)
    lo = np.array([lim[0] for lim in SCARA.joint_limits])
    hi = np.array([lim[1] for lim in SCARA.joint_limits])
    assert np.all((plan.q >= lo) & (plan.q <= hi))
    np.testing.assert_allclose(SCARA.fk(plan.q), plan.T_base_ee, atol=1e-12)
    assert view_checks(ps, plan.T_cam_target)["ok"].all()
    # every rotation about the base z: X's translation along the flange z (the axis) is not determined
    assert np.isnan(plan.sigma_translation_mm[2]) and np.isfinite(plan.sigma_translation_mm[:2]).all()
    assert np.isfinite(plan.sigma_rotation_deg).all() and plan.sigma_rotation_deg.max() < 0.1
    assert "T_ee_cam.tz" in plan.undetermined and "prior: {T_ee_cam: {tz_mm:" in plan.undetermined
    # the curve with the first n poses: the determined components only, no round-off figures for the axis
    assert all(np.isfinite(t) and t < 5.0 for _, _, t in plan.curve), plan.curve
    # with the height given in the prior: block, every component is predicted, the others unchanged
    given = plan_poses(replace(ps, priors=make_priors("eye_in_hand", {"T_ee_cam": {"tz": float(ps.X[2, 3])}})),
                       10, rng=1)
    assert given.undetermined == "" and np.isfinite(given.sigma_translation_mm).all()
    assert given.sigma_translation_mm[2] < 1e-3  # the given value's 1e-7 m
    np.testing.assert_allclose(given.sigma_translation_mm[:2], plan.sigma_translation_mm[:2], rtol=1e-6)


def test_plan_cli_with_robot_scara_and_a_prior(scara_setup, tmp_path, capsys):
    import yaml

    ps = scara_setup
    K = ps.camera.K
    rv = np.rad2deg(so3_log(ps.X[:3, :3])).tolist()
    rvy = np.rad2deg(so3_log(ps.Y[:3, :3])).tolist()
    raw = {"setup": "eye_in_hand",
           "target": {"type": "chessboard", "cols": ps.target.cols, "rows": ps.target.rows,
                      "square": ps.target.square},
           "camera": {"K": K.tolist(), "dist": ps.camera.dist.tolist(), "width": ps.camera.width,
                      "height": ps.camera.height},
           "robot_poses": {"file": "poses.csv", "format": "xyz_quat"},
           "plan": {"robot": "scara", "X": {"xyz": ps.X[:3, 3].tolist(), "rotvec_deg": rv},
                    "Y": {"xyz": ps.Y[:3, 3].tolist(), "rotvec_deg": rvy}, "distance_m": [0.35, 0.6],
                    "candidates": 200}}
    cfg = tmp_path / "plan.yaml"
    cfg.write_text(yaml.safe_dump(raw))
    out = tmp_path / "poses.csv"
    assert main(["plan", str(cfg), "--views", "8", "--out", str(out)]) == 0
    said = capsys.readouterr().out
    assert "not determined: the translation of T_ee_cam" in said and "prior: {T_ee_cam: {tz_mm:" in said
    side = json.loads((tmp_path / "poses.csv.plan.json").read_text())
    assert side["predicted_sigma"]["translation_mm"][2] is None and len(side["joints_rad"]) == 8
    raw["prior"] = {"T_ee_cam": {"tz_mm": 80.0}}
    cfg.write_text(yaml.safe_dump(raw))
    assert main(["plan", str(cfg), "--views", "8", "--out", str(out)]) == 0
    said = capsys.readouterr().out
    assert "not determined" not in said and "T_ee_cam.tz = 80.000 mm given" in said


# ----------------------------------------------------------------------------------------------------------------
# simulated datasets: SCARA kinematics, planned poses
# ----------------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("setup", ["eye_in_hand", "eye_to_hand"])
def test_scara_dataset_through_its_kinematics(setup):
    d = render_dataset(setup=setup, n_views=6, camera=default_camera(320, 240), seed=3, robot="scara",
                       n_failures=0, min_feature_px=6.0)
    q = d.q_true
    assert q.shape == (6, 4) and d.settings["motion"] == "scara"
    lo = np.array([lim[0] for lim in SCARA.joint_limits])
    hi = np.array([lim[1] for lim in SCARA.joint_limits])
    assert np.all((q >= lo) & (q <= hi))
    np.testing.assert_allclose(SCARA.fk(q), d.scene.T_base_ee, atol=1e-12)  # the truth is what the joints give
    # every flange rotation is about the base z (flange z straight down)
    np.testing.assert_allclose(d.scene.T_base_ee[:, :3, 2], [[0, 0, -1]] * 6, atol=1e-12)
    assert all(len(ids) == d.target.object_points().shape[0] for ids in d.point_ids)
    # the dataset gives the height no SCARA pose determines (the true value, as a user measures it once)
    name = d.scene.X_name
    assert d.settings["prior"] == {name: {"tz_mm": pytest.approx(d.scene.X[2, 3] * 1e3, abs=1e-6)}}


def _closed_loop(tmp_path, seed, **kw):
    """Simulate planned poses, calibrate, return (plan info, result, squared Mahalanobis error of X)."""
    ds = tmp_path / f"ds{seed}"
    data = simulate_dataset(ds, n_views=8, camera=default_camera(640, 480), seed=seed, planned=True, n_failures=0,
                            **kw)
    plan = data.settings["plan"]
    n_pts = data.target.object_points().shape[0]
    assert all(len(ids) == n_pts for ids in data.point_ids)  # every planned view shows the whole target
    out = tmp_path / f"out{seed}"
    assert main(["calibrate", str(ds / "config.yaml"), "--out", str(out), "--quiet", "--no-report",
                 "--workers", "1"]) == 0
    r = json.loads((out / "result.json").read_text())
    truth = read_ground_truth(ds)
    X = np.array(r["hand_eye"]["matrix"])
    e = np.r_[so3_log(X[:3, :3] @ truth.X[:3, :3].T), X[:3, 3] - truth.X[:3, 3]]
    scale = r["refinement"]["noise"]["sigma_px"] / PLANNED_SIGMA_PX
    cov = np.array(plan["covariance_X"]) * scale**2
    return plan, r, float(e @ np.linalg.solve(cov, e))


def test_planned_scara_dataset_with_its_height_given(tmp_path):
    # one seed, SCARA kinematics: the dataset's prior: block gives the height, the plan used it too
    plan, r, d2 = _closed_loop(tmp_path, 2, robot="scara")
    assert plan["undetermined"] is None and r["n_used"] == 8
    assert (tmp_path / "ds2" / "config.yaml").read_text().count("prior:") == 1
    # the report's predicted one-sigma against n counts the given height too (not null along the axis)
    assert r["refinement"]["predicted_sigma_by_n"][-1]["translation_mm"] is not None
    assert chi2.ppf(0.0005, 6) < d2 < chi2.ppf(0.9995, 6), d2


def test_planned_dataset_calibrates_to_the_predicted_error(tmp_path):
    """plan -> render the planned poses -> ``handeyecal calibrate`` -> the error of X against the ground truth.

    The plan's covariance of X (rotation, origin) assumes corners of ``PLANNED_SIGMA_PX`` and no robot noise; it
    scales with the corner noise, so it is rescaled by the noise the refinement measured. Then the squared
    Mahalanobis errors of S seeds sum to chi-square(6 S); two-sided at 1 %. The many-seed version:
    ``benchmarks/planning.py --closed-loop``."""
    seeds = (1, 2)
    d2 = []
    for seed in seeds:
        plan, r, d = _closed_loop(tmp_path, seed)
        assert plan["n_views"] == 8 and plan["undetermined"] is None
        assert r["n_used"] == 8  # every rendered view detected and used
        d2.append(d)
    total, dof = sum(d2), 6 * len(seeds)
    assert chi2.ppf(0.005, dof) < total < chi2.ppf(0.995, dof), (d2, dof)


# ----------------------------------------------------------------------------------------------------------------
# Cartesian robot with a wrist
# ----------------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("setup", ["eye_in_hand", "eye_to_hand"])
def test_gantry_with_a_two_axis_wrist_is_determined(setup):
    noise = NoiseModel(robot_rot_deg=0.02, robot_trans_mm=0.1, cam_rot_deg=0.05, cam_trans_mm=0.1)
    ds = simulate_poses(setup, 20, noise, rng=4, robot="gantry")
    R = ds.scene.T_base_ee[:, :3, :3]
    # the flange z axis tilts (the B axis), so the rotation axes span two directions
    assert np.degrees(np.arccos(np.clip(-R[:, 2, 2], -1, 1))).max() > 5.0
    res = calibrate_poses(ds.T_base_ee, ds.T_cam_target, setup)
    assert "low_dof" not in res.refinement and res.refinement["start"] != "one_axis"
    e = tangent_error(res.X, ds.scene.X)
    assert e @ np.linalg.solve(res.uncertainty.cov_X, e) < chi2.ppf(1 - 1e-4, 6)


def test_gantry_with_one_wrist_axis_is_the_scara_case():
    # a Cartesian robot whose wrist turns about the vertical only: the pose set "scara", the height not determined
    noise = NoiseModel(robot_rot_deg=0.02, robot_trans_mm=0.1, cam_rot_deg=0.05, cam_trans_mm=0.1)
    ds = simulate_poses("eye_in_hand", 15, noise, rng=4, robot="scara")
    from handeyecal.errors import DegenerateDataError

    with pytest.raises(DegenerateDataError, match="T_ee_cam"):
        calibrate_poses(ds.T_base_ee, ds.T_cam_target, "eye_in_hand")


def test_joints_block_refuses_a_prismatic_arm(tmp_path):
    from handeyecal.errors import ConfigError
    from handeyecal.io.joints import JointSpec

    (tmp_path / "j.csv").write_text("0 0 0 0\n")
    with pytest.raises(ConfigError, match=r"joints\.model: scara has a prismatic joint.*revolute arms only"):
        JointSpec.from_config({"model": "scara", "file": "j.csv"}, tmp_path)
