"""``handeyecal batch``: many datasets on dask.distributed workers, results equal to serial runs, one failure does not
stop the others, the summary and index, and drift alerts against a previous batch."""

from __future__ import annotations

import csv
import json
import logging
import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("distributed")

from handeyecal.batch import EXIT_DRIFT, dataset_names, drift_between, run_batch
from handeyecal.cli import main
from handeyecal.se3 import make_transform, so3_exp
from handeyecal.simulate.dataset import (
    default_camera,
    noise_preset,
    render_dataset,
    write_dataset,
)

CELLS = {"cellA": 1, "cellB": 2, "cellC": 3}


def _simulate(folder: Path, seed: int, *, X=None, Y=None, flange_offset=None):
    """A tiny dataset (6 views, 640 x 480, realistic robot noise); ``flange_offset`` right-multiplies every
    reported flange pose (a tool flange that moved: the calibrated X moves by its inverse)."""
    plan = {} if X is None else {"X": X, "Y": Y}
    data = render_dataset(n_views=6, camera=default_camera(640, 480), noise=noise_preset("realistic"), seed=seed,
                          **plan)
    if flange_offset is not None:
        data = replace(data, T_base_ee_reported=data.T_base_ee_reported @ flange_offset)
    return write_dataset(folder, data)


@pytest.fixture(scope="module")
def cells(tmp_path_factory) -> dict:
    root = tmp_path_factory.mktemp("cells")
    truth = {}
    for name, seed in CELLS.items():
        d = _simulate(root / name, seed)
        truth[name] = (d.scene.X, d.scene.Y)
    broken = root / "broken"
    broken.mkdir()
    for f in ("config.yaml", "robot_poses.csv", "intrinsics.yaml"):  # no images
        shutil.copy(root / "cellA" / f, broken / f)
    return {"root": root, "truth": truth, "configs": [str(root / n / "config.yaml") for n in CELLS],
            "broken": str(broken / "config.yaml")}


@pytest.fixture(scope="module")
def local_batch(cells, tmp_path_factory):
    """The default: a local cluster of worker processes, with the broken config in the middle."""
    out = tmp_path_factory.mktemp("batch") / "out"
    configs = [*cells["configs"][:1], cells["broken"], *cells["configs"][1:]]
    res = run_batch(configs, out, workers=2, progress=False)
    return res


def test_a_broken_dataset_fails_alone_and_the_summary_says_why(local_batch, cells):
    res = local_batch
    assert [r["name"] for r in res.rows] == ["cellA", "broken", "cellB", "cellC"]
    by = {r["name"]: r for r in res.rows}
    bad = by["broken"]
    assert bad["status"] == "error" and bad["verdict"] is None and bad["report"] is None
    assert bad["error"].startswith(cells["broken"]) and "matches no file" in bad["error"]
    assert "\n" not in bad["error"]
    for n in CELLS:
        r = by[n]
        assert r["status"] == "ok" and r["verdict"] in ("good", "usable") and r["error"] == ""
        assert r["n_used"] == r["n_views"] == 6 and r["seconds"] > 0
        assert (res.out_dir / r["report"]).is_file() and r["report"] == f"{n}/report.html"
        # every output of 'calibrate --out' is there
        for f in ("result.json", "hand_eye.urdf", "hand_eye_static_tf.sh", "camera_info.yaml", "cache"):
            assert (res.out_dir / n / f).exists(), f
        data = json.loads((res.out_dir / n / "result.json").read_text())
        assert r["verdict"] == data["verdict"]["level"]
        np.testing.assert_array_equal([r["tx_m"], r["ty_m"], r["tz_m"]], data["hand_eye"]["translation_m"])
        np.testing.assert_array_equal(r["sigma_tx_mm"], data["uncertainty"]["T_ee_cam"]["sigma_translation_mm"][0])
        assert r["heldout_median_mm"] == data["validation"]["loo"]["summary"]["median_center_mm"]
        # the calibration is right: within 1 mm / 0.1 deg of the simulator's truth
        X = np.array(data["hand_eye"]["matrix"])
        assert np.linalg.norm(X[:3, 3] - cells["truth"][n][0][:3, 3]) < 1e-3
    assert res.exit_code == 3  # one dataset failed

    # the summary: CSV and JSON agree with the rows, the index links every report, no network
    with open(res.out_dir / "summary.csv", newline="") as fh:
        table = list(csv.DictReader(fh))
    assert [t["name"] for t in table] == ["cellA", "broken", "cellB", "cellC"]
    assert table[1]["status"] == "error" and table[1]["error"] == bad["error"] and table[1]["tx_m"] == ""
    assert float(table[0]["tx_m"]) == by["cellA"]["tx_m"]  # floats in full
    summary = json.loads((res.out_dir / "summary.json").read_text())
    assert summary["exit_code"] == 3 and summary["counts"]["error"] == 1 and summary["counts"]["ok"] == 3
    assert [r["name"] for r in summary["datasets"]] == [t["name"] for t in table]
    assert np.array(summary["datasets"][0]["cov"]).shape == (6, 6)
    page = (res.out_dir / "index.html").read_text()
    for n in CELLS:
        assert f'href="{n}/report.html"' in page
    assert "matches no file" in page and "<script" not in page and "http://" not in page.replace(
        "http-equiv", "")


def test_batch_results_equal_serial_runs(local_batch, cells, tmp_path):
    from handeyecal.io.config import load_config
    from handeyecal.pipeline import run_calibration

    by = {r["name"]: r for r in local_batch.rows}
    for n, cfg in zip(CELLS, cells["configs"], strict=True):
        run = run_calibration(load_config(cfg), cache_dir=tmp_path / n, progress=False, workers=1)
        X_batch = np.array(json.loads((local_batch.out_dir / n / "result.json").read_text())["hand_eye"]["matrix"])
        np.testing.assert_allclose(X_batch, run.result.X, rtol=0, atol=1e-12)
        np.testing.assert_allclose(by[n]["cov"], run.result.uncertainty.cov[:6, :6], rtol=1e-9, atol=1e-18)


def test_a_dask_cluster_by_scheduler_address_gives_the_local_results(local_batch, cells, tmp_path, capsys):
    from distributed import LocalCluster

    out = tmp_path / "remote"
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=False, protocol="tcp", dashboard_address=None,
                      silence_logs=logging.ERROR) as cluster:
        code = main(["batch", *cells["configs"], "--out", str(out), "--scheduler", cluster.scheduler_address,
                     "--no-report"])
    cap = capsys.readouterr()
    assert code == 0, cap.err
    assert "3 datasets" in cap.out and "cellB" in cap.out and "summary.csv" in cap.out
    assert "the Dask scheduler at tcp://" in cap.err  # progress on stderr
    remote = {r["name"]: r for r in json.loads((out / "summary.json").read_text())["datasets"]}
    for r in local_batch.rows:
        if r["status"] != "ok":
            continue
        np.testing.assert_allclose(remote[r["name"]]["matrix"], r["matrix"], rtol=0, atol=1e-12)
        assert remote[r["name"]]["verdict"] == r["verdict"]
        assert remote[r["name"]]["report"] is None and not (out / r["name"] / "report.html").exists()


def test_drift_since_a_previous_batch_is_flagged_for_the_moved_cell_only(local_batch, cells, tmp_path, capsys):
    # the same cells re-imaged (new views, new noise, same truth); cellB's flange moved by 2 mm and 0.2 deg
    D = make_transform(so3_exp(np.deg2rad(0.2) * np.array([0.0, 0.6, 0.8])), [0.002, 0.0, 0.0])
    now = tmp_path / "now"
    for name, seed in CELLS.items():
        X, Y = cells["truth"][name]
        _simulate(now / name, seed + 10, X=X, Y=Y, flange_offset=D if name == "cellB" else None)
    out = tmp_path / "nightly"
    code = main(["batch", *(str(now / n / "config.yaml") for n in CELLS), "--out", str(out), "--previous",
                 str(local_batch.out_dir), "--no-report", "--workers", "2"])
    cap = capsys.readouterr()
    assert code == EXIT_DRIFT, cap.err
    rows = {r["name"]: r for r in json.loads((out / "summary.json").read_text())["datasets"]}
    b = rows["cellB"]
    assert b["drift"] == "DRIFT" and b["drift_sigma"] > 3
    assert b["drift_translation_mm"] == pytest.approx(2.0, abs=0.6)
    assert b["drift_rotation_deg"] == pytest.approx(0.2, abs=0.06)
    for n in ("cellA", "cellC"):  # re-calibrated with fresh noise: moved within their sigma
        assert rows[n]["drift"] == "ok" and rows[n]["drift_sigma"] < 3, rows[n]
        assert rows[n]["drift_translation_mm"] < 1.0
    assert "DRIFT" in cap.out and "1 drifted" in cap.out
    with open(out / "summary.csv", newline="") as fh:
        assert {t["name"]: t["drift"] for t in csv.DictReader(fh)} == {"cellA": "ok", "cellB": "DRIFT",
                                                                       "cellC": "ok"}
    assert "DRIFT" in (out / "index.html").read_text()


def test_drift_in_sigmas_uses_both_covariances():
    C = np.diag([np.deg2rad(0.01)] * 3 + [1e-4] * 3) ** 2  # 0.01 deg, 0.1 mm per axis
    X = make_transform(so3_exp([0.1, 0.2, 0.3]), [0.1, 0.0, 0.05])
    assert drift_between(X, C, X, C)["drift_sigma"] == 0.0
    # 0.1 mm along x with each run 0.1 mm sigma: d2 = 0.5 (sum of the covariances), a small move
    Y = make_transform(np.eye(3), [1e-4, 0, 0]) @ X
    d = drift_between(X, C, Y, C)
    assert d["drift_translation_mm"] == pytest.approx(0.1) and d["drift_rotation_deg"] == pytest.approx(0.0, abs=1e-9)
    assert d["drift_mahalanobis2"] == pytest.approx(0.5, rel=1e-6) and d["drift"] == "ok"
    # d2 at the chi-square(6) quantile of the 3-sigma tail probability (0.0027) is 3 sigma
    from scipy.stats import chi2, norm

    d2 = chi2.isf(2 * norm.sf(3.0), 6)
    Z = make_transform(np.eye(3), [np.sqrt(d2 * 2) * 1e-4, 0, 0]) @ X
    d = drift_between(X, C, Z, C)
    assert d["drift_sigma"] == pytest.approx(3.0, abs=1e-6)
    far = drift_between(X, C, make_transform(np.eye(3), [0.05, 0, 0]) @ X, C)  # 500 sigma: no overflow
    assert far["drift"] == "DRIFT" and far["drift_sigma"] > 100
    assert drift_between(X, None, Y, C)["drift"] == "no covariance"


def test_dataset_names_are_unique_and_stable():
    assert dataset_names(["/f/cells/cell07/config.yaml", "/f/sweep/sigma_2.yaml"]) == ["cell07", "sigma_2"]
    assert dataset_names(["/a/siteA/cell1/config.yaml", "/a/siteB/cell1/config.yaml"]) == ["siteA-cell1",
                                                                                             "siteB-cell1"]
    assert dataset_names(["/x/c 1/config.yaml", "/x/c 1/config.yaml"]) == ["c_1", "c_1-2"]


def test_usage_errors_are_one_line_with_exit_code_2(cells, tmp_path, capsys):
    code = main(["batch", cells["configs"][0], "--out", str(tmp_path / "o"), "--previous", str(tmp_path)])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1 and "no summary.json" in err and str(tmp_path) in err
    code = main(["batch", cells["configs"][0], "--out", str(tmp_path / "o"), "--workers", "0"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and err == "handeyecal: error: --workers: expected a positive integer, found 0"
    (tmp_path / "file").write_text("x")
    code = main(["batch", cells["configs"][0], "--out", str(tmp_path / "file")])
    assert code == 2 and "expected a folder, found a file" in capsys.readouterr().err


def test_exit_code_and_counts_follow_calibrate_semantics():
    from handeyecal.batch import BatchResult, _exit_code

    def row(status="ok", verdict="good", drift=None):
        return {"status": status, "verdict": verdict, "drift": drift}

    assert _exit_code([row(), row(verdict="usable")]) == 0
    assert _exit_code([row(), row(verdict="do_not_use")]) == 3
    assert _exit_code([row(), row(status="error", verdict=None)]) == 3
    assert _exit_code([row(drift="DRIFT"), row(drift="ok")]) == EXIT_DRIFT
    assert _exit_code([row(drift="DRIFT"), row(verdict="do_not_use")]) == 3  # unusable takes precedence
    res = BatchResult([row(), row(verdict="do_not_use", drift="DRIFT"), row(status="error", verdict=None)], 3,
                      Path("."), 1.0)
    assert res.counts() == {"datasets": 3, "ok": 2, "error": 1, "good": 1, "usable": 0, "do_not_use": 1,
                            "drift": 1}


def test_an_unexpected_exception_is_that_dataset_s_error(cells, tmp_path, monkeypatch):
    import handeyecal.pipeline
    from handeyecal.batch import calibrate_one

    def boom(*args, **kwargs):
        raise RuntimeError("something\nbroke")

    monkeypatch.setattr(handeyecal.pipeline, "run_calibration", boom)
    row = calibrate_one(cells["configs"][0], str(tmp_path / "x"), "x", out_root=str(tmp_path))
    assert row["status"] == "error" and row["error"] == "internal error: RuntimeError: something broke"
    assert row["seconds"] >= 0 and not (tmp_path / "x" / "result.json").exists()
