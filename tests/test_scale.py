"""Camera motion known only up to scale (issue 15 part 4): ``calibrate_poses(camera_scale="unknown" | "drift")``,
the scaled target-pose block (:mod:`handeyecal.refine.camera_scale`), the simulator's ``scale`` / ``scale_drift``
and the ``camera_motion_scale`` config key, all against the simulator's ground truth.

Coverage checks are two-sided with binomial bounds from the seed count (``tests/honesty.py``)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy import stats

from handeyecal import calibrate_poses
from handeyecal.cli import main
from handeyecal.errors import ConfigError, DegenerateDataError, InvalidInputError
from handeyecal.io.config import parse_config
from handeyecal.refine import camera_scale as cs_mod
from handeyecal.refine.camera_scale import CameraScale, closed_form_scale
from handeyecal.refine.posegraph import _PoseModel
from handeyecal.refine.uncertainty import tangent_error
from handeyecal.simulate import NoiseModel, simulate_poses, write_pose_dataset
from honesty import assert_coverage
from test_refine_reprojection import dense_jacobian, fd_jacobian

SETUPS = ("eye_in_hand", "eye_to_hand")
NOISE = NoiseModel(robot_rot_deg=0.02, robot_trans_mm=0.1, cam_rot_deg=0.05, cam_trans_mm=0.3)
N_SEEDS = 30
CHI2_6_95 = float(stats.chi2.ppf(0.95, 6))


def metric(ds):
    """The dataset's target poses with the true scale divided out (what a known-scale solve gets)."""
    C = ds.T_cam_target.copy()
    C[:, :3, 3] /= ds.camera_scale[:, None]
    return C


def mahalanobis_X(res, X_true) -> float:
    """Squared Mahalanobis distance of X's error under its reported (marginal) 6x6 covariance."""
    e = tangent_error(res.X, X_true)
    return float(e @ np.linalg.solve(res.uncertainty.cov[:6, :6], e))


def scale_z(res, s_true: float) -> float:
    """``log(s_est / s_true) / sigma_log``: standard normal for an honest sigma."""
    c = res.refinement["camera_scale"]
    return float(np.log(c["scale"] / s_true) / c["log_scale_sigma"])


# ------------------------------------------------------------------------------------------------------------
# simulator
# ------------------------------------------------------------------------------------------------------------
def test_simulator_scales_the_camera_translations_only():
    base = simulate_poses("eye_in_hand", 8, NOISE, rng=4)
    ds = simulate_poses("eye_in_hand", 8, NOISE, rng=4, scale=7.3, scale_drift=0.2)
    s = 7.3 * np.exp(0.2 * np.arange(8) / 7)
    np.testing.assert_allclose(ds.camera_scale, s)
    np.testing.assert_allclose(ds.T_cam_target[:, :3, 3], s[:, None] * base.T_cam_target[:, :3, 3])
    np.testing.assert_array_equal(ds.T_cam_target[:, :3, :3], base.T_cam_target[:, :3, :3])
    np.testing.assert_array_equal(ds.T_base_ee, base.T_base_ee)  # the robot stays metric
    np.testing.assert_array_equal(ds.scene.X, base.scene.X)
    np.testing.assert_allclose(base.camera_scale, 1.0)
    with pytest.raises(ValueError, match="scale"):
        simulate_poses("eye_in_hand", 8, rng=0, scale=-1.0)


# ------------------------------------------------------------------------------------------------------------
# the block
# ------------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("setup", SETUPS)
@pytest.mark.parametrize("drift", [False, True])
def test_scaled_block_jacobians_match_finite_differences(setup, drift):
    ds = simulate_poses(setup, 5, NOISE, rng=1, scale=1.3, scale_drift=0.1)
    n = ds.scene.n_views
    scale = CameraScale(1.0, np.linspace(0, 1, n), drift)
    for L_inv in (None, np.tile(np.diag([50.0, 60.0, 70.0, 800.0, 900.0, 300.0]), (n, 1, 1))):
        model = _PoseModel(setup, ds.T_base_ee, ds.T_cam_target, ds.scene.X, ds.scene.Y, L_inv, scale=scale,
                           scale_ref=np.array([0.2, -0.1])[: scale.size])
        x = np.random.default_rng(0).normal(size=model.n_params) * 1e-2
        J, J_fd = dense_jacobian(model, x), fd_jacobian(model, x)
        assert np.max(np.abs(J - J_fd).max(axis=0) / (np.abs(J_fd).max(axis=0) + 1e-12)) < 5e-6


@pytest.mark.parametrize("setup", SETUPS)
def test_exact_data_give_the_truth(setup):
    ds = simulate_poses(setup, 10, rng=2, scale=0.1)
    res = calibrate_poses(ds.T_base_ee, ds.T_cam_target, setup, camera_scale="unknown")
    assert abs(res.refinement["camera_scale"]["scale"] / 0.1 - 1) < 1e-7
    assert np.abs(tangent_error(res.X, ds.scene.X)).max() < 1e-7
    X_cf, s_cf = closed_form_scale(ds.T_base_ee, ds.T_cam_target, setup)
    assert abs(s_cf / 0.1 - 1) < 1e-7  # the closed form in the same sense: measured units per metre
    assert np.abs(tangent_error(X_cf, ds.scene.X)).max() < 1e-7


# ------------------------------------------------------------------------------------------------------------
# statistics over seeds, both setups
# ------------------------------------------------------------------------------------------------------------
def _runs(setup, scale, drift=0.0, mode="unknown", seeds=range(N_SEEDS), n_views=20):
    out = []
    for seed in seeds:
        ds = simulate_poses(setup, n_views, NOISE, rng=seed, scale=scale, scale_drift=drift)
        est = calibrate_poses(ds.T_base_ee, ds.T_cam_target, setup, camera_scale=mode)
        out.append((ds, est))
    return out


@pytest.mark.slow
@pytest.mark.parametrize("setup", SETUPS)
def test_scale_and_X_inside_their_regions_and_X_error_as_the_information_predicts(setup):
    """Over 30 seeds at scale 7.3: the scale inside its 95 % interval and X inside its 95 % region at binomial
    rates (two-sided), and X's translation error with the scale estimated over the error of the same problems
    solved with the true scale equal to what the two reported covariances predict (medians over the seeds, the
    tolerance three bootstrap standard errors of the log ratio)."""
    runs = _runs(setup, 7.3)
    z = np.array([scale_z(est, 7.3) for _, est in runs])
    assert_coverage(np.abs(z) < 1.96, what=f"{setup} scale")
    assert_coverage([mahalanobis_X(est, ds.scene.X) < CHI2_6_95 for ds, est in runs], what=f"{setup} X")
    e_est, e_true, s_est, s_true = [], [], [], []
    for ds, est in runs:
        true = calibrate_poses(ds.T_base_ee, metric(ds), setup)
        e_est.append(np.linalg.norm(tangent_error(est.X, ds.scene.X)[3:]))
        e_true.append(np.linalg.norm(tangent_error(true.X, ds.scene.X)[3:]))
        s_est.append(np.sqrt(np.trace(est.uncertainty.cov[3:6, 3:6])))
        s_true.append(np.sqrt(np.trace(true.uncertainty.cov[3:6, 3:6])))
    e_est, e_true, s_est, s_true = map(np.asarray, (e_est, e_true, s_est, s_true))

    def log_ratio(i):
        return np.log(np.median(e_est[i]) / np.median(e_true[i]) / (np.median(s_est[i]) / np.median(s_true[i])))

    rng = np.random.default_rng(0)
    boot = np.array([log_ratio(rng.integers(0, N_SEEDS, N_SEEDS)) for _ in range(400)])
    lr = log_ratio(np.arange(N_SEEDS))
    assert abs(lr) < 3 * boot.std(), (lr, boot.std(), np.median(e_est) / np.median(e_true))
    # the price of the unknown scale is real but bounded: at most 3x the true-scale error here
    assert 1.0 <= np.median(s_est) / np.median(s_true) < 3.0


@pytest.mark.parametrize("setup", SETUPS)
def test_known_scale_data_give_one_within_sigma(setup):
    runs = _runs(setup, 1.0, seeds=range(20))
    z = np.array([scale_z(est, 1.0) for _, est in runs])
    assert_coverage(np.abs(z) < 1.96, what=f"{setup} scale 1")
    assert np.abs(z).max() < 4.0


@pytest.mark.parametrize("setup", SETUPS)
def test_drift_recovered(setup):
    """A 10 % drift over the views: the drift and the first view's scale inside their 95 % intervals at
    binomial rates; the drift is far from zero in every seed (it is detected)."""
    runs = _runs(setup, 0.1, drift=0.1, mode="drift", seeds=range(20))
    zk, zs = [], []
    for _, est in runs:
        c = est.refinement["camera_scale"]
        assert c["model"] == "drift" and len(c["per_view"]) == 20
        zk.append((c["log_drift"] - 0.1) / c["log_drift_sigma"])
        zs.append(np.log(c["scale"] / 0.1) / c["log_scale_sigma"])
        assert c["log_drift"] / c["log_drift_sigma"] > 10
    assert_coverage(np.abs(zk) < 1.96, what=f"{setup} drift")
    assert_coverage(np.abs(zs) < 1.96, what=f"{setup} scale at the first view")


def test_constant_scale_model_on_drifting_data_is_caught_by_its_residuals():
    """Without the drift model a 10 % drift biases the scale far beyond its sigma: the model matters."""
    ds = simulate_poses("eye_in_hand", 20, NOISE, rng=0, scale=1.0, scale_drift=0.1)
    const = calibrate_poses(ds.T_base_ee, ds.T_cam_target, "eye_in_hand", camera_scale="unknown")
    drift = calibrate_poses(ds.T_base_ee, ds.T_cam_target, "eye_in_hand", camera_scale="drift")
    err_c = np.linalg.norm(tangent_error(const.X, ds.scene.X)[3:])
    err_d = np.linalg.norm(tangent_error(drift.X, ds.scene.X)[3:])
    assert err_d < err_c
    assert np.sqrt(np.mean(drift.residual_translation_mm**2)) < np.sqrt(np.mean(const.residual_translation_mm**2))


# ------------------------------------------------------------------------------------------------------------
# a plausible bug fails
# ------------------------------------------------------------------------------------------------------------
def _check_seed(ds, est):
    """The per-seed checks of this file: the scale within 5 sigma of the truth, X inside its 99.9 % region."""
    assert abs(scale_z(est, float(ds.camera_scale[0]))) < 5.0
    assert mahalanobis_X(est, ds.scene.X) < stats.chi2.ppf(0.999, 6)


def test_scale_applied_to_the_robot_instead_of_the_camera_fails(monkeypatch):
    ds = simulate_poses("eye_in_hand", 20, NOISE, rng=0, scale=7.3)
    _check_seed(ds, calibrate_poses(ds.T_base_ee, ds.T_cam_target, "eye_in_hand", camera_scale="unknown"))
    real = cs_mod.scaled_start

    def bugged(T_base_ee, T_cam_target, *args):  # the closed-form scale multiplies the robot's translations
        scale, E, C, cov = real(T_base_ee, T_cam_target, *args)
        E, C = E.copy(), np.asarray(T_cam_target, dtype=float).copy()
        E[:, :3, 3] *= scale.s0[:, None]
        return scale, E, C, cov

    monkeypatch.setattr(cs_mod, "scaled_start", bugged)
    with pytest.raises(AssertionError):
        _check_seed(ds, calibrate_poses(ds.T_base_ee, ds.T_cam_target, "eye_in_hand", camera_scale="unknown"))


def test_closed_form_scale_not_inverted():
    """The solver's factor converts camera units to metres; the reported scale is its inverse (7.3, not 0.137)."""
    ds = simulate_poses("eye_to_hand", 15, NOISE, rng=5, scale=7.3)
    _, s = closed_form_scale(ds.T_base_ee, ds.T_cam_target, "eye_to_hand")
    assert abs(s / 7.3 - 1) < 0.02
    res = calibrate_poses(ds.T_base_ee, ds.T_cam_target, "eye_to_hand", camera_scale="unknown")
    assert abs(res.refinement["camera_scale"]["closed_form_scale"] / 7.3 - 1) < 0.02


# ------------------------------------------------------------------------------------------------------------
# degenerate and bad input
# ------------------------------------------------------------------------------------------------------------
def test_translation_only_motion_is_refused_clearly():
    ds = simulate_poses("eye_in_hand", 10, rng=0, scale=2.0)
    E = ds.scene.T_base_ee.copy()
    E[:, :3, :3] = E[0, :3, :3]  # the robot only translates: the hand-eye rotation, and so the scale, undetermined
    C = np.linalg.inv(E @ ds.scene.X) @ ds.scene.Y
    C[:, :3, 3] *= 2.0
    with pytest.raises(DegenerateDataError) as exc:
        calibrate_poses(E, C, "eye_in_hand", camera_scale="unknown")
    assert "\n" not in str(exc.value) and "rotat" in str(exc.value)


def test_bad_arguments_are_one_line_errors():
    ds = simulate_poses("eye_in_hand", 8, rng=0, scale=2.0)
    with pytest.raises(InvalidInputError, match="camera_scale: expected one of known, unknown, drift"):
        calibrate_poses(ds.T_base_ee, ds.T_cam_target, camera_scale="maybe")
    with pytest.raises(InvalidInputError, match="needs method='auto'"):
        calibrate_poses(ds.T_base_ee, ds.T_cam_target, method="tsai", camera_scale="unknown")
    with pytest.raises(InvalidInputError, match="view_times"):
        calibrate_poses(ds.T_base_ee, ds.T_cam_target, camera_scale="drift", view_times=np.zeros(8))


# ------------------------------------------------------------------------------------------------------------
# config and the command line, end to end
# ------------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize(("setup", "drift"), [("eye_in_hand", 0.0), ("eye_to_hand", 0.08)])
def test_calibrate_command_on_a_simulated_pose_dataset_up_to_scale(tmp_path, setup, drift):
    ds = simulate_poses(setup, 20, NOISE, rng=7, scale=7.3, scale_drift=drift)
    config = write_pose_dataset(tmp_path / "data", ds)
    assert ("camera_motion_scale: drift" if drift else "camera_motion_scale: unknown") in config.read_text()
    out = tmp_path / "out"
    assert main(["calibrate", str(config), "--out", str(out), "--quiet"]) in (0, 3)
    result = json.loads((out / "result.json").read_text())
    c = result["refinement"]["camera_scale"]
    truth = json.loads((tmp_path / "data" / "ground_truth.json").read_text())
    assert abs(np.log(c["scale"] / truth["camera_scale"][0])) < 4 * c["log_scale_sigma"]
    assert c["model"] == ("drift" if drift else "constant")
    X = np.array(result["hand_eye"]["matrix"])
    err = np.linalg.norm(tangent_error(X, np.array(truth["X"]))[3:])
    assert err < 4e-3  # metres: X's translation is metric, not in the camera's units (7.3x)
    html = (out / "report.html").read_text()
    assert "camera motion scale" in html


def test_config_key_is_checked(tmp_path):
    ds = simulate_poses("eye_in_hand", 6, rng=0, scale=2.0)
    config = write_pose_dataset(tmp_path, ds)
    import yaml

    raw = yaml.safe_load(config.read_text())
    assert parse_config(raw, tmp_path).camera_motion_scale == "unknown"
    with pytest.raises(ConfigError, match="camera_motion_scale: expected one of known, unknown, drift"):
        parse_config({**raw, "camera_motion_scale": "perhaps"}, tmp_path)
    with pytest.raises(ConfigError, match="needs target_poses"):
        parse_config({**raw, "method": "tsai"}, tmp_path)


def test_with_the_target_pose_covariances_in_measured_units():
    """``cov_cam`` in the tracker's (scaled) units: the scale and X inside their 99.9 % regions, the variance
    factor about 1 (the covariances are the true ones)."""
    from handeyecal.refine.posegraph import left_covariance

    s = 7.3
    ds = simulate_poses("eye_in_hand", 20, NOISE, rng=3, scale=s)
    sig = np.r_[np.deg2rad(0.05) * np.array([1.0, 1.0, 0.3]), s * 0.3e-3 * np.array([1.0, 1.0, 4.0])]
    cov = left_covariance(np.tile(np.diag(sig**2), (20, 1, 1)), ds.T_cam_target)
    res = calibrate_poses(ds.T_base_ee, ds.T_cam_target, "eye_in_hand", camera_scale="unknown", cov_cam=cov)
    _check_seed(ds, res)
    assert 0.4 < res.refinement["camera_noise"]["variance_factor"] < 2.0


def test_the_scale_model_imports_no_opencv():
    import subprocess
    import sys
    from pathlib import Path

    src = str(Path(__file__).resolve().parents[1] / "src")
    code = "import handeyecal.refine.camera_scale, sys; print('cv2' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         env={"PYTHONPATH": src}).stdout
    assert out.strip() == "False"


@pytest.mark.parametrize("setup", SETUPS)
def test_segments_each_get_their_own_scale(setup):
    """A visual odometry re-initialised twice (scales 7.3, 2.1 and 4.0 in three runs of 12 views): each segment's
    scale inside its 95 % interval at binomial rates over the seeds and within 5 sigma in every seed, X inside
    its 99.9 % region; a segment too short for its own scale is a one-line error."""
    z, n = [], 12
    for seed in range(10):
        ds = simulate_poses(setup, 3 * n, NOISE, rng=seed, scale=1.0, segment_scales=(7.3, 2.1, 4.0))
        res = calibrate_poses(ds.T_base_ee, ds.T_cam_target, setup, camera_scale="unknown",
                              scale_segments=ds.camera_segment)
        seg = res.refinement["camera_scale"]["segments"]
        assert [g["first_view"] for g in seg] == [0, n, 2 * n]
        z += [np.log(g["scale"] / t) / g["log_scale_sigma"] for g, t in zip(seg, (7.3, 2.1, 4.0), strict=True)]
        assert mahalanobis_X(res, ds.scene.X) < stats.chi2.ppf(0.999, 6)
    assert np.abs(z).max() < 5.0
    assert_coverage(np.abs(z) < 1.96, what=f"{setup} segment scales")
    with pytest.raises(InvalidInputError, match="scale_segments: segment 'b' has 2 views"):
        calibrate_poses(ds.T_base_ee, ds.T_cam_target, setup, camera_scale="unknown",
                        scale_segments=["a"] * (3 * n - 2) + ["b"] * 2)


def test_simulate_command_writes_a_pose_dataset_up_to_scale(tmp_path, capsys):
    out = tmp_path / "sim"
    assert main(["simulate", "--out", str(out), "--poses-only", "--camera-scale", "0.1", "--camera-scale-drift",
                 "0.05", "--views", "16", "--seed", "2", "--setup", "eye_to_hand"]) == 0
    truth = json.loads((out / "ground_truth.json").read_text())
    np.testing.assert_allclose(truth["camera_scale"], 0.1 * np.exp(0.05 * np.arange(16) / 15))
    assert "camera_motion_scale: drift" in (out / "config.yaml").read_text()
    assert main(["simulate", "--out", str(tmp_path / "x"), "--camera-scale", "2"]) != 0
    assert "--poses-only" in capsys.readouterr().err
