"""The clock offset's uncertainty in X's (``handeyecal.streams.uncertainty``), against the simulator's truth.

The setup where the offset matters: an arm's joints moving at twice the default speed (long lever arms: the flange
translates fast, so an offset error moves every keyframe's flange pose along its velocity), every pairable image a
keyframe (the keyframe refinement's own covariance is then smallest against the offset's term). The camera stream
known only up to scale makes the offset noisier still (fitted from the rotations alone); the metric stream is
checked for honesty too.

The statistic that sees the term: per seed, the component of X's error along the direction where the offset adds
most variance relative to the refinement's own covariance ``S`` (the top generalised eigenvector ``u`` of the
term against ``S``, a property of the design and the estimates, not of the error): ``(u.e)^2 / u^T C u`` is
chi-square(1) under the right covariance ``C``, so the sum over ``n`` seeds is chi-square(n); the band is its
two-sided 99 % interval. The 6-dof Mahalanobis sum of X's error (chi-square(6 n)) is checked with the term too.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.linalg import eigh
from scipy.stats import chi2

from handeyecal import calibrate_poses
from handeyecal.refine.uncertainty import tangent_error
from handeyecal.simulate.streams import simulate_streams
from handeyecal.streams import PoseInterpolator, pair_streams
from handeyecal.streams.uncertainty import offset_uncertainty

N_SEEDS = 20
#: Two-sided 99 % bands of a sum of n chi-square(k) terms.
LO, HI = chi2.ppf(0.005, N_SEEDS), chi2.ppf(0.995, N_SEEDS)
LO6, HI6 = chi2.ppf(0.005, 6 * N_SEEDS), chi2.ppf(0.995, 6 * N_SEEDS)


def _fast_arm(seed: int, scaled: bool):
    return simulate_streams(duration_s=8, offset_s=0.1, motion="joints", speed=2.0, exposure_s=0.002,
                            outlier_fraction=0.0, camera_scale=0.5 if scaled else 1.0, rng=100 + seed)


def _run(seed: int, mode: str):
    s = _fast_arm(seed, mode != "known")
    p = pair_streams(s.robot, s.camera, s.setup, n_keyframes=None, camera_scale=mode)
    r = calibrate_poses(p.T_base_ee, p.T_cam_target, setup=s.setup,
                        **({} if mode == "known" else {"camera_scale": mode}))
    r2, info = offset_uncertainty(r, p, s.robot, camera_scale=mode)
    return s, p, r, r2, info


def _statistics(mode: str) -> dict[str, float]:
    z_without = z_with = m_without = m_with = 0.0
    for seed in range(N_SEEDS):
        s, _, r, r2, info = _run(seed, mode)
        assert info["included"]
        e = tangent_error(r.X, s.X)
        S = r.uncertainty.cov[:6, :6]
        C = r2.uncertainty.cov[:6, :6]
        _, U = eigh(C - S, S)
        u = U[:, -1]
        z_without += float((u @ e) ** 2 / (u @ S @ u))
        z_with += float((u @ e) ** 2 / (u @ C @ u))
        m_without += float(e @ np.linalg.solve(S, e))
        m_with += float(e @ np.linalg.solve(C, e))
    return {"z_without": z_without, "z_with": z_with, "m_without": m_without, "m_with": m_with}


@pytest.mark.slow
def test_offset_term_makes_x_coverage_honest_where_a_scaled_streams_offset_matters():
    """Measured (20 seeds): along the term's direction 60.0 without the term (band 7.4-40.0), 24.6 with it; the
    6-dof sums 159.4 without, 124.0 with (band 83.9-163.6)."""
    st = _statistics("unknown")
    assert LO < st["z_with"] < HI, st
    assert st["z_without"] > HI, st  # without the offset's term the refinement's covariance is optimistic
    assert LO6 < st["m_with"] < HI6, st


@pytest.mark.slow
def test_offset_term_keeps_x_coverage_honest_for_a_metric_stream():
    """Measured (20 seeds): along the term's direction 46.2 without the term, 26.3 with it (band 7.4-40.0); the
    6-dof sums 141.2 without, 121.3 with (band 83.9-163.6)."""
    st = _statistics("known")
    assert LO < st["z_with"] < HI, st
    assert LO6 < st["m_with"] < HI6, st
    assert st["z_without"] > st["z_with"], st


def test_dx_ddt_predicts_the_shift_of_x_against_the_true_offset_run():
    """G = dX/ddt from the re-run refinement predicts how X moves between the estimated offset and the true one:
    the keyframes re-interpolated at the true offset and calibrated again, X's change against ``G (dt_hat -
    dt)``."""
    for seed in (2, 5):
        s, p, r, _, info = _run(seed, "known")
        E_true = PoseInterpolator(s.robot).poses(p.t_camera + s.offset_s)
        r_true = calibrate_poses(E_true, p.T_cam_target, setup=s.setup)
        shift = tangent_error(r.X, r_true.X)
        # G's translation norm and the shift's, per ms of the offset error
        d_ms = 1e3 * (p.offset_s - s.offset_s)
        got = 1e3 * np.linalg.norm(shift[3:]) / abs(d_ms)
        assert got == pytest.approx(info["dX_ddt_translation_mm_per_ms"], rel=0.2), (seed, got, info, d_ms)


def test_a_given_offset_adds_no_term_and_the_run_reports_the_term(tmp_path, capsys):
    from handeyecal.cli import main
    from handeyecal.simulate.streams import write_bag

    s = _fast_arm(3, False)
    p = pair_streams(s.robot, s.camera, s.setup, offset=s.offset_s, n_keyframes=40)
    r = calibrate_poses(p.T_base_ee, p.T_cam_target, setup=s.setup)
    r2, info = offset_uncertainty(r, p, s.robot)
    assert r2 is r and not info["included"] and "given" in info["reason"]
    write_bag(tmp_path / "rec", s.robot, s.camera)
    (tmp_path / "config.yaml").write_text(
        "setup: eye_in_hand\n"
        "streams:\n"
        "  robot: {file: rec, format: bag, topic: /tf, parent_frame: base, child_frame: tool0}\n"
        "  camera: {file: rec, format: bag, topic: /target_pose}\n"
        "  keyframes: 60\n")
    out = tmp_path / "out"
    assert main(["calibrate", str(tmp_path / "config.yaml"), "--out", str(out), "--quiet", "--no-report"]) == 0, \
        capsys.readouterr().err
    d = json.loads((out / "result.json").read_text())
    term = d["streams"]["offset"]["x_uncertainty"]
    assert term["included"] and term["sigma_dt_ms"] == pytest.approx(d["streams"]["offset"]["sigma_ms"])
    assert d["uncertainty"]["source"].endswith(" + clock offset")
    assert term["x_sigma_with"]["translation_mm"] >= term["x_sigma_without"]["translation_mm"]


def test_a_rotation_only_offset_is_said_in_the_terminal_and_the_report(tmp_path, capsys):
    """A camera stream up to scale: the fine offset from the rotations alone, said on the terminal and in the
    report's Streams section, with the offset's share of X's variance."""
    from handeyecal.cli import main
    from handeyecal.simulate.streams import write_stream_csv, write_tum

    s = simulate_streams(duration_s=10, offset_s=0.1, camera_scale=0.37, rng=4)
    write_stream_csv(tmp_path / "robot.csv", s.robot)
    write_tum(tmp_path / "cam.tum", s.camera)
    (tmp_path / "config.yaml").write_text(
        "setup: eye_in_hand\n"
        "camera_motion_scale: unknown\n"
        "streams:\n"
        "  robot: {file: robot.csv, format: xyz_quat}\n"
        "  camera: {file: cam.tum, format: tum}\n"
        "  keyframes: 30\n")
    out = tmp_path / "out"
    assert main(["calibrate", str(tmp_path / "config.yaml"), "--out", str(out)]) == 0
    text = capsys.readouterr().out
    line = next(ln for ln in text.splitlines() if "clock offset" in ln)
    assert "from the rotations only" in line and "up to scale" in line, line
    assert any(ln.strip().startswith("offset in X") for ln in text.splitlines()), text
    html = (out / "report.html").read_text()
    assert "the maximum-likelihood value with the rotations alone" in html
    assert "Offset in X&#x27;s uncertainty" in html or "Offset in X's uncertainty" in html
    d = json.loads((out / "result.json").read_text())
    assert d["streams"]["offset"]["fine"]["rotation_only"] is True
    # a metric stream says neither
    s2 = simulate_streams(duration_s=8, offset_s=0.1, rng=4)
    write_stream_csv(tmp_path / "robot.csv", s2.robot)
    write_tum(tmp_path / "cam.tum", s2.camera)
    (tmp_path / "config.yaml").write_text((tmp_path / "config.yaml").read_text().replace(
        "camera_motion_scale: unknown\n", ""))
    assert main(["calibrate", str(tmp_path / "config.yaml"), "--out", str(tmp_path / "o2"), "--no-report"]) == 0
    line = next(ln for ln in capsys.readouterr().out.splitlines() if "clock offset" in ln)
    assert "rotations" not in line and "(estimated; robot clock minus camera clock)" in line, line
