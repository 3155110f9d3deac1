"""Low-DOF robots (issue 16, part 3): SCARA / 4-axis motion about one axis, nearly one-axis motion, 5-axis sets.

Ground truth from the pose-level simulator (``make_lowdof_scene``); every tolerance comes from the noise (the
reported sigmas, checked themselves over seeds with two-sided bounds).
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.stats import binom, chi2

from handeyecal import calibrate_poses
from handeyecal.cli import main
from handeyecal.errors import ConfigError, DegenerateDataError, InvalidInputError
from handeyecal.io.config import parse_config
from handeyecal.lowdof import GIVEN_SIGMA_M, make_priors
from handeyecal.problem import SETUPS, frame_names
from handeyecal.refine import tangent_error
from handeyecal.refine.blocks import ComponentPriorBlock, SE3Parameter, State
from handeyecal.se3 import se3_exp
from handeyecal.simulate import NoiseModel, simulate_poses

NOISE = NoiseModel(robot_rot_deg=0.02, robot_trans_mm=0.1, cam_rot_deg=0.05, cam_trans_mm=0.1)


def scara(setup: str, seed: int, wobble: float = 0.0, n: int = 20):
    return simulate_poses(setup, n, NOISE, rng=seed, robot="scara", wobble_deg=wobble)


def components(res) -> dict:
    return {c["name"]: c for c in res.refinement["components"]}


# ----------------------------------------------------------------------------------------------------------------
# exact one-axis motion
# ----------------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("setup", SETUPS)
def test_scara_without_a_value_names_the_component_and_the_config_key(setup):
    ds = scara(setup, 0)
    xn, yn = frame_names(setup)
    with pytest.raises(DegenerateDataError) as exc:
        calibrate_poses(ds.T_base_ee, ds.T_cam_target, setup)
    msg = str(exc.value)
    frame = "ee" if setup == "eye_in_hand" else "base"
    assert f"the translation of {xn} along the rotation axis (0.000, 0.000, 1.000) in the {frame} frame" in msg
    assert f"`prior: {{{xn}: {{tz_mm: <value>}}}}`" in msg and yn in msg and "\n" not in msg
    assert exc.value.quantity == "tilt_F" and exc.value.value < 2.8  # the figure, and how close it was
    # a closed-form method still refuses, and says that method: auto with a prior answers
    with pytest.raises(DegenerateDataError, match="method: auto answers motion about one axis, a SCARA's"):
        calibrate_poses(ds.T_base_ee, ds.T_cam_target, setup, method="park")
    # a prior on a component the motion determines does not help: still refused
    with pytest.raises(DegenerateDataError, match="tz_mm"):
        calibrate_poses(ds.T_base_ee, ds.T_cam_target, setup, prior={xn: {"tx": float(ds.scene.X[0, 3])}})


def test_wrong_robot_poses_do_not_pass_for_a_tilt_and_are_excluded_with_the_value():
    """10 % of the views with a robot pose off by 10 deg / 50 mm: their tilt is the robot's alone, the camera does
    not see it, so the motion still counts as one-axis (refused without the value); with it, the wrong views are
    excluded and the rest is within its noise of the truth."""
    noise = NoiseModel(robot_rot_deg=0.02, robot_trans_mm=0.1, cam_rot_deg=0.05, cam_trans_mm=0.1,
                       outlier_fraction=0.1)
    ds = simulate_poses("eye_in_hand", 20, noise, rng=0, robot="scara")
    with pytest.raises(DegenerateDataError, match="pose noise or wrong poses"):
        calibrate_poses(ds.T_base_ee, ds.T_cam_target, "eye_in_hand")
    res = calibrate_poses(ds.T_base_ee, ds.T_cam_target, "eye_in_hand", prior={"T_ee_cam": {"tz": ds.scene.X[2, 3]}})
    assert sorted(res.refinement["excluded_views"]) == list(np.flatnonzero(ds.outliers))
    err = 1e3 * (res.X[:2, 3] - ds.scene.X[:2, 3])
    assert np.all(np.abs(err) < 4.5 * res.uncertainty.sigma_X_translation_mm[:2])


@pytest.mark.parametrize("setup", SETUPS)
def test_scara_with_the_given_value_determines_the_rest_and_says_which_is_which(setup):
    ds = scara(setup, 1)
    xn, yn = frame_names(setup)
    given = float(ds.scene.X[2, 3]) + 0.003  # the user's value, 3 mm off the truth: the result must take it as is
    res = calibrate_poses(ds.T_base_ee, ds.T_cam_target, setup, prior={xn: {"tz": given}})
    comp = components(res)
    # the given component equals the input (to far below a micrometre) and says so
    assert abs(res.X[2, 3] - given) < 1e-8
    assert comp[f"{xn}.tz"]["source"] == "given" and comp[f"{xn}.tz"]["user_value_mm"] == pytest.approx(1e3 * given)
    assert comp[f"{xn}.tz"]["sigma_mm"] == pytest.approx(1e3 * GIVEN_SIGMA_M, rel=0.01)
    # the other translation components come from the data, within 4.5 reported sigmas of the truth
    truth = {xn: ds.scene.X, yn: ds.scene.Y}
    for name, c in comp.items():
        if name == f"{xn}.tz":
            continue
        assert c["source"] == "data"
        T = truth[name.split(".")[0]]
        err = c["value_mm"] - 1e3 * T["xyz".index(name[-1]), 3]
        if name == f"{yn}.tz":  # determined only together with the given value: it follows it, one to one
            assert abs(abs(c["follows"][f"{xn}.tz"]) - 1.0) < 1e-3
            err -= c["follows"][f"{xn}.tz"] * 3.0
        assert abs(err) < 4.5 * c["sigma_mm"], (name, err, c["sigma_mm"])
        assert c["sigma_mm"] < 1.0  # sub-millimetre: the data determine them
    # the rotations too: X's rotation error within its covariance (chi-square 3 dof, 1e-4 level)
    e = tangent_error(res.X, ds.scene.X)[:3]
    assert e @ np.linalg.solve(res.uncertainty.cov_X[:3, :3], e) < chi2.ppf(1 - 1e-4, 3)
    lo = res.refinement["low_dof"]
    assert lo["covered_by"] == f"{xn}.tz" and not lo["tilt_determines"]
    assert abs(abs(lo["axis_X"][2]) - 1.0) < 1e-4


@pytest.mark.parametrize("setup", SETUPS)
def test_a_prior_on_Y_fixes_X_along_the_axis(setup):
    """The prior may name the other transform (the target's height on the table, eye-in-hand): X's translation
    along the axis then follows from the data."""
    ds = scara(setup, 2)
    xn, yn = frame_names(setup)
    res = calibrate_poses(ds.T_base_ee, ds.T_cam_target, setup, prior={yn: {"tz": float(ds.scene.Y[2, 3])}})
    c = components(res)[f"{xn}.tz"]
    assert c["source"] == "data" and abs(c["value_mm"] - 1e3 * ds.scene.X[2, 3]) < 4.5 * c["sigma_mm"]
    assert c["data_sigma_mm"] is None or c["data_sigma_mm"] > 50 * c["sigma_mm"]  # the data alone: far weaker


@pytest.mark.parametrize("setup", SETUPS)
def test_a_prior_with_a_sigma_is_reported_with_that_sigma(setup):
    ds = scara(setup, 3)
    xn = frame_names(setup)[0]
    s = 0.002
    value = float(ds.scene.X[2, 3]) + 0.001
    res = calibrate_poses(ds.T_base_ee, ds.T_cam_target, setup, prior={xn: {"tz": (value, s)}})
    c = components(res)[f"{xn}.tz"]
    assert c["source"] == "prior" and c["user_sigma_mm"] == pytest.approx(2.0)
    # the data hardly inform this component (their spurious information from pose noise is small): sigma ~ s
    assert 0.9 * 2.0 < c["sigma_mm"] <= 2.0 + 1e-9
    assert abs(c["value_mm"] - 1e3 * value) < 0.3 * 2.0
    # the covariance says the same: X's translation sigma along the flange/base z
    assert res.uncertainty.sigma_X_translation_mm[2] == pytest.approx(c["sigma_mm"], rel=0.05)


def test_a_prior_in_the_wrong_frame_is_caught(monkeypatch):
    """A plausible bug: the prior applied to the translation of inv(X) (``T_cam_ee``, camera frame) instead of X's
    in the flange frame. With it the check of the tests above (the given component of X equals the input) fails."""
    import handeyecal.refine.blocks as blocks

    ds = scara("eye_in_hand", 1)
    X = ds.scene.X
    prior = {"T_ee_cam": {"tz": float(X[2, 3])}}
    res = calibrate_poses(ds.T_base_ee, ds.T_cam_target, "eye_in_hand", prior=prior)
    assert abs(res.X[2, 3] - X[2, 3]) < 1e-8

    class WrongFrame(blocks.ComponentPriorBlock):
        def linearize(self, state):
            from handeyecal.se3 import invert

            st = State(state.setup, {**state.values, "X": invert(state["X"])}, state.E, state.d)
            lin = super().linearize(st)
            # chain rule of inv: a left perturbation of X is a right one of inv(X): -Ad(inv(X))^... (here: the
            # numerical derivative, so that only the frame is wrong, not the solver's steps)
            h, J = 1e-7, np.zeros((lin.r.size, 6))
            for k in range(6):
                d = np.zeros(6)
                d[k] = h
                Xp = se3_exp(d) @ state["X"]
                J[:, k] = (super().linearize(State(state.setup, {**state.values, "X": invert(Xp)}, state.E,
                                                   state.d)).r - lin.r) / h
            lin.J["X"] = J
            return lin

    monkeypatch.setattr(blocks, "ComponentPriorBlock", WrongFrame)
    try:  # the prior in the wrong frame contradicts the views (it pulls X's rotation too): refused, or X is off
        bad = calibrate_poses(ds.T_base_ee, ds.T_cam_target, "eye_in_hand", prior=prior)
    except DegenerateDataError:
        return
    assert abs(bad.X[2, 3] - X[2, 3]) > 1e-3  # the check above would fail


def test_component_prior_block_jacobian_matches_finite_differences():
    rng = np.random.default_rng(0)
    X = se3_exp(rng.normal(size=6))
    Y = se3_exp(rng.normal(size=6))
    pri = make_priors("eye_in_hand", {"T_ee_cam": {"tz": (0.1, 0.01), "tx": 0.02}, "T_base_target": {"ty": 0.3}})
    blk = ComponentPriorBlock(pri)

    def rows(dx, dy):
        st = State("eye_in_hand", {"X": SE3Parameter("X", X).value(dx), "Y": SE3Parameter("Y", Y).value(dy)},
                   np.zeros((0, 4, 4)), np.zeros((0, 6)))
        return blk.linearize(st)

    lin = rows(np.zeros(6), np.zeros(6))
    h = 1e-6
    for name in ("X", "Y"):
        num = np.zeros((3, 6))
        for k in range(6):
            d = np.zeros(6)
            d[k] = h
            plus = rows(d, np.zeros(6)) if name == "X" else rows(np.zeros(6), d)
            minus = rows(-d, np.zeros(6)) if name == "X" else rows(np.zeros(6), -d)
            num[:, k] = (plus.r - minus.r) / (2 * h)
        assert np.allclose(lin.J[name], num, rtol=1e-6, atol=1e-4 * np.abs(num).max())


def test_priors_are_checked():
    with pytest.raises(InvalidInputError, match="T_base_cam"):
        make_priors("eye_to_hand", {"T_ee_cam": {"tz": 0.1}})
    with pytest.raises(InvalidInputError, match="component"):
        make_priors("eye_in_hand", {"T_ee_cam": {"rz": 0.1}})
    with pytest.raises(InvalidInputError, match="positive sigma"):
        make_priors("eye_in_hand", {"T_ee_cam": {"tz": (0.1, 0.0)}})


# ----------------------------------------------------------------------------------------------------------------
# nearly one-axis motion: answered, with its large sigma, covering the truth
# ----------------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("setup", SETUPS)
def test_nearly_one_axis_motion_is_answered_and_its_sigma_covers_the_error(setup):
    """Axis spread 1-3 deg (refused before: "span 1 deg (need 3)"): answered without a prior; X's translation
    along the axis has a large sigma (centimetres against sub-millimetre for the others), and its error over 24
    seeds is as large as the sigma says: the sum of squared normalised errors is chi-square(24), bounds at the
    0.1 % level on both sides, and the 95 % interval covers a binomial(24, 0.95) number of seeds."""
    n_seeds = 24
    z, spreads = [], []
    for seed in range(n_seeds):
        ds = scara(setup, 100 + seed, wobble=0.4 + 0.5 * seed / (n_seeds - 1))
        res = calibrate_poses(ds.T_base_ee, ds.T_cam_target, setup)
        lo = res.refinement["low_dof"]
        spreads.append(lo["axis_spread_deg"])
        assert lo["tilt_determines"] and lo["covered_by"] is None
        axis = np.asarray(lo["axis_X"])
        err = axis @ (res.X[:3, 3] - ds.scene.X[:3, 3])
        s_axis = 1e-3 * lo["sigma_along_axis_mm"]
        comp = components(res)
        others = max(comp[f"{frame_names(setup)[0]}.{k}"]["sigma_mm"] for k in ("tx", "ty"))
        assert 1e3 * s_axis > 5 * others  # the weak direction's large sigma is stated
        z.append(err / s_axis)
    z = np.asarray(z)
    assert 0.9 <= min(spreads) and max(spreads) <= 3.0, spreads
    ss = float(np.sum(z**2))
    assert chi2.ppf(5e-4, n_seeds) < ss < chi2.ppf(1 - 5e-4, n_seeds), z
    inside = int(np.sum(np.abs(z) < 1.96))
    assert binom.ppf(5e-4, n_seeds, 0.95) <= inside, z


def test_the_estimate_and_its_sigma_vary_smoothly_through_the_old_3_deg_refusal():
    """The same views and noise with the tilt scaled from 0.3 to 1.3 (axis spread about 0.9 to 3.8 deg, across
    the closed forms' 3 deg where the start switches): the sigma along the axis falls smoothly (no jump beyond
    what the tilt's change explains) and the estimate moves by less than its sigma between neighbours."""
    wobbles = np.linspace(0.3, 1.3, 11)
    est, sig, spread = [], [], []
    for w in wobbles:
        ds = scara("eye_in_hand", 7, wobble=float(w))
        res = calibrate_poses(ds.T_base_ee, ds.T_cam_target, "eye_in_hand")
        est.append(res.X[2, 3])
        sig.append(res.uncertainty.sigma_X_translation_mm[2])
        lo = res.refinement.get("low_dof")
        spread.append(lo["axis_spread_deg"] if lo else None)
    assert spread[0] is not None and spread[-1] is None  # both paths taken: one-axis start, then the closed forms
    sig = np.asarray(sig)
    ratio = sig[1:] / sig[:-1]
    expected = wobbles[:-1] / wobbles[1:]  # sigma ~ 1 / tilt
    assert np.all(np.abs(np.log(ratio / expected)) < 0.15), (ratio, expected)
    assert np.all(np.abs(np.diff(est)) * 1e3 < sig[1:]), (np.diff(est) * 1e3, sig)


# ----------------------------------------------------------------------------------------------------------------
# 5-axis: rotations about several axes, every component determined
# ----------------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("setup", SETUPS)
def test_five_axis_set_is_solved_from_the_data(setup):
    ds = simulate_poses(setup, 20, NOISE, rng=5, robot="five_axis")
    res = calibrate_poses(ds.T_base_ee, ds.T_cam_target, setup)
    assert "low_dof" not in res.refinement and res.refinement["start"] != "one_axis"
    e = tangent_error(res.X, ds.scene.X)
    assert e @ np.linalg.solve(res.uncertainty.cov_X, e) < chi2.ppf(1 - 1e-4, 6)


# ----------------------------------------------------------------------------------------------------------------
# the config and the command line
# ----------------------------------------------------------------------------------------------------------------
def _config(tmp_path, **extra):
    for f in ("r.txt", "t.txt"):
        (tmp_path / f).write_text("")
    raw = {"setup": "eye_in_hand", "robot_poses": {"file": "r.txt", "format": "matrix"},
           "target_poses": {"file": "t.txt", "format": "matrix"}}
    raw.update(extra)
    return parse_config(raw, tmp_path)


def test_config_prior_block_in_millimetres(tmp_path):
    cfg = _config(tmp_path, prior={"T_ee_cam": {"tz_mm": 85, "tx_mm": {"value": 30, "sigma": 2}}})
    by = {p.key: p for p in cfg.priors}
    assert by["T_ee_cam.tz"].value_m == pytest.approx(0.085) and by["T_ee_cam.tz"].sigma_m is None
    assert by["T_ee_cam.tx"].value_m == pytest.approx(0.030) and by["T_ee_cam.tx"].sigma_m == pytest.approx(0.002)
    with pytest.raises(ConfigError, match="tz_mm"):
        _config(tmp_path, prior={"T_ee_cam": {"tz": 85}})
    with pytest.raises(ConfigError, match="T_base_target"):
        _config(tmp_path, prior={"T_base_cam": {"tz_mm": 85}})
    with pytest.raises(ConfigError, match="sigma"):
        _config(tmp_path, prior={"T_ee_cam": {"tz_mm": {"value": 85, "sigma": -1}}})


def _write(path, T):
    path.write_text("\n".join(" ".join(f"{v:.15g}" for v in M.ravel()) for M in T) + "\n")


@pytest.mark.parametrize("setup", SETUPS)
def test_cli_scara_names_the_key_then_uses_it(setup, tmp_path, capsys):
    ds = scara(setup, 4)
    xn = frame_names(setup)[0]
    _write(tmp_path / "r.txt", ds.T_base_ee)
    _write(tmp_path / "t.txt", ds.T_cam_target)
    cfg = tmp_path / "config.yaml"
    base = (f"setup: {setup}\nrobot_poses: {{file: r.txt, format: matrix}}\n"
            "target_poses: {file: t.txt, format: matrix}\n")
    cfg.write_text(base)
    code = main(["calibrate", str(cfg), "--out", str(tmp_path / "a"), "--no-report", "--quiet"])
    err = capsys.readouterr().err
    assert code == 3 and f"prior: {{{xn}: {{tz_mm: <value>}}}}" in err and "Traceback" not in err
    tz = 1e3 * ds.scene.X[2, 3]
    cfg.write_text(base + f"prior: {{{xn}: {{tz_mm: {tz:.6f}}}}}\n")
    code = main(["calibrate", str(cfg), "--out", str(tmp_path / "b")])
    out, err = capsys.readouterr()
    assert code == 0, err
    html = (tmp_path / "b" / "report.html").read_text()
    assert "Where each translation component comes from" in html
    assert f"<code>{xn}.tz</code>" in html and "given by you (config prior:)" in html
    assert f"from you          {xn}.tz = {tz:.3f} mm (given)" in out
    data = json.loads((tmp_path / "b" / "result.json").read_text())
    comp = {c["name"]: c for c in data["refinement"]["components"]}
    assert comp[f"{xn}.tz"]["source"] == "given" and comp[f"{xn}.tz"]["source"] == "given"
    assert comp[f"{xn}.tx"]["source"] == "data"
    X = np.array(data["hand_eye"]["matrix"])
    assert abs(X[2, 3] * 1e3 - tz) < 1e-5
    assert np.linalg.norm(X[:3, 3] - ds.scene.X[:3, 3]) * 1e3 < 1.0
    # the final uncertainty (noise model, correlated robot error, jackknife) keeps the given component given
    assert data["uncertainty"][xn]["sigma_translation_mm"][2] < 0.01
    codes = [f["code"] for f in data["checks"]["findings"]]
    assert "low_dof_motion" in codes and "degenerate_axis" not in codes


def test_the_degeneracy_check_warns_where_the_calibration_answers_and_errs_where_it_refuses():
    from handeyecal.diagnose.checks import check_degeneracy

    ds = scara("eye_in_hand", 6)
    rep = check_degeneracy(ds.T_base_ee, ds.T_cam_target, "eye_in_hand")
    f = rep.findings[0]
    assert f.code == "degenerate_axis" and f.severity == "error" and "prior: {T_ee_cam: {tz_mm:" in f.message
    pri = make_priors("eye_in_hand", {"T_ee_cam": {"tz": 0.08}})
    rep = check_degeneracy(ds.T_base_ee, ds.T_cam_target, "eye_in_hand", priors=pri)
    assert [(f.code, f.severity) for f in rep.findings] == [("low_dof_motion", "info")]
    assert rep.figures["low_dof"]["covered_by"] == "T_ee_cam.tz"
    near = scara("eye_in_hand", 6, wobble=0.6)
    rep = check_degeneracy(near.T_base_ee, near.T_cam_target, "eye_in_hand")
    assert [(f.code, f.severity) for f in rep.findings] == [("low_dof_motion", "warning")]
    lo = rep.figures["low_dof"]
    assert lo["tilt_determines"] and lo["tilt_F"] > 10 * lo["tilt_F_crit"]  # how far from the refusal it was


def test_scaling_one_functional_of_the_covariance():
    from handeyecal.refine.uncertainty import Uncertainty

    rng = np.random.default_rng(3)
    L = rng.normal(size=(12, 12))
    shares = np.stack([L[:, :6] @ L[:, :6].T, L[:, 6:] @ L[:, 6:].T])
    unc = Uncertainty("eye_in_hand", np.eye(4), np.eye(4), shares.sum(axis=0), cov_shares=shares,
                      log_scale_cov=np.zeros((2, 2)))
    r = rng.normal(size=12)
    q = rng.normal(size=12)
    q -= (q @ unc.cov @ r) / (r @ unc.cov @ r) * r  # uncorrelated with r
    out = unc.with_scaled_functional(r, 1.7)
    assert r @ out.cov @ r == pytest.approx(1.7 * (r @ unc.cov @ r), rel=1e-12)
    assert q @ out.cov @ q == pytest.approx(q @ unc.cov @ q, rel=1e-10)
    assert np.allclose(out.cov_shares.sum(axis=0), out.cov)


@pytest.mark.parametrize("setup", SETUPS)
def test_rendered_scara_images_through_the_pipeline(setup, tmp_path, capsys):
    """``handeyecal simulate --motion scara`` then ``calibrate``: refused naming the key, then answered at the image
    level (the pose-level one-axis estimate as the start, the reprojection adjustment with the prior block)."""
    from handeyecal.simulate import simulate_dataset
    from handeyecal.simulate.dataset import read_ground_truth

    simulate_dataset(tmp_path / "d", setup=setup, n_views=10, seed=3, motion="scara")
    truth = read_ground_truth(tmp_path / "d")
    xn = frame_names(setup)[0]
    cfg = tmp_path / "d" / "config.yaml"
    code = main(["calibrate", str(cfg), "--out", str(tmp_path / "a"), "--no-report", "--quiet"])
    assert code == 3 and f"prior: {{{xn}: {{tz_mm: <value>}}}}" in capsys.readouterr().err
    tz = 1e3 * truth.X[2, 3] + 0.5  # the user's measurement, half a millimetre off
    cfg.write_text(cfg.read_text() + f"prior: {{{xn}: {{tz_mm: {tz:.6f}}}}}\n")
    code = main(["calibrate", str(cfg), "--out", str(tmp_path / "b"), "--no-report", "--quiet"])
    assert code == 0, capsys.readouterr().err
    data = json.loads((tmp_path / "b" / "result.json").read_text())
    assert data["method"] == "ml_reprojection" and data["refinement"]["start"] == "one_axis"
    X = np.array(data["hand_eye"]["matrix"])
    assert abs(1e3 * X[2, 3] - tz) < 1e-4
    sig = data["uncertainty"][xn]["sigma_translation_mm"]
    err = 1e3 * (X[:2, 3] - truth.X[:2, 3])
    assert np.all(np.abs(err) < 4.5 * np.asarray(sig[:2])), (err, sig)
    assert sig[2] < 0.01
