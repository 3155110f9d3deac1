"""Random combinations of the refinements' options, at both levels: every one either succeeds with X near the
truth or raises a HandEyeError with a message; none crashes. (The combination of tracker covariances and joint
offsets once crashed in the view test; this sweep is how such a case is found.)"""

from __future__ import annotations

import numpy as np
import pytest

from handeyecal.detect import Detection
from handeyecal.errors import HandEyeError
from handeyecal.refine import CornerObservations, pnp_covariance, refine_poses, refine_reprojection, tangent_error
from handeyecal.se3 import se3_exp
from handeyecal.simulate import KinematicErrors, NoiseModel
from handeyecal.simulate.dataset import render_dataset
from handeyecal.vision.pnp import estimate_target_pose

N_COMBINATIONS = 40


@pytest.fixture(scope="module")
def views():
    out = {}
    for setup in ("eye_in_hand", "eye_to_hand"):
        d = render_dataset(setup=setup, n_views=10, seed=3, robot="ur5e",
                           kinematics=KinematicErrors(delta_theta_deg=(0, 0.1, -0.1, 0.05, 0.1, 0)),
                           noise=NoiseModel(robot_rot_deg=0.02, robot_trans_mm=0.1))
        obj = d.target.object_points()
        rng = np.random.default_rng(1)
        uv = [u + rng.normal(scale=0.2, size=u.shape) for u in d.point_uv]
        keep = np.flatnonzero([len(ids) == len(obj) for ids in d.point_ids])
        obs = CornerObservations.from_views(d.point_ids, uv, obj)
        C = np.stack([_pnp(d, obj, uv[i]) for i in keep])
        cov = np.stack([pnp_covariance(c, obj, d.camera, 0.2) for c in C])
        out[setup] = (d, obs, keep, C, cov)
    return out


def _pnp(d, obj, uv):
    """The target pose of one view's noisy corners, as the pipeline would estimate it."""
    det = Detection(image="sim", ok=True, point_ids=np.arange(len(obj)), uv=uv,
                    image_size=(int(d.camera.width), int(d.camera.height)))
    return estimate_target_pose(det, d.target, d.camera).T_cam_target


def test_random_option_combinations_succeed_or_fail_cleanly(views):
    rng = np.random.default_rng(0)
    outcomes = {"ok": 0, "refused": 0}
    for _ in range(N_COMBINATIONS):
        setup = ("eye_in_hand", "eye_to_hand")[rng.integers(2)]
        d, obs, keep, C, cov = views[setup]
        E = d.T_base_ee_reported.copy()
        level = ("reprojection", "poses")[rng.integers(2)]
        kw: dict = {}
        if rng.random() < 0.5:
            kw.update(joints=d.q_reported if level == "reprojection" else d.q_reported[keep], robot="ur5e")
            if rng.random() < 0.3:
                kw["joint_offsets"] = [1, 2]
        bad = "joints" not in kw and rng.random() < 0.3  # a wrong robot pose (joints would refuse it outright)
        if bad:
            E[keep[2]] = E[keep[2]] @ se3_exp(np.r_[0.1, 0, 0, 0.02, 0, 0])
        kw["robust_loss"] = ("huber", "cauchy", None)[rng.integers(3)]
        kw["sigma_robot"] = (None, (np.deg2rad(0.02), 1e-4), (0.0, 0.0))[rng.integers(3)]
        kw["reject_views"] = bool(rng.random() < 0.7)
        kw["ransac"] = ("auto", True, False)[rng.integers(3)]
        if level == "reprojection":
            kw["T_cam_target"] = d.scene.T_cam_target
            if rng.random() < 0.3:
                kw["sigma_px"] = 0.2
            if rng.random() < 0.3:
                kw["refine_intrinsics"] = (True, ["k1"], ["fx", "fy", "k1"])[rng.integers(3)]
            if rng.random() < 0.3:
                kw.update(estimate_target_scale=True, target_scale=1.02)
            if rng.random() < 0.2 and "sigma_px" in kw and kw["sigma_robot"] is not None:
                kw["estimate_noise"] = False
            fn, args = refine_reprojection, (obs, E, d.camera, setup)
        else:
            if kw["sigma_robot"] == (0.0, 0.0):
                kw["sigma_robot"] = None  # refused at the pose level by design (tested elsewhere)
            if rng.random() < 0.5:
                kw["cov_cam"] = cov
                if rng.random() < 0.2 and kw["sigma_robot"] is not None:
                    kw["estimate_noise"] = False
            fn, args = refine_poses, (E[keep], C, setup)
        shown = {k: v for k, v in kw.items() if k not in ("joints", "cov_cam", "T_cam_target")}
        try:
            res = fn(*args, **kw)
        except HandEyeError as exc:
            assert str(exc) and "\n" not in str(exc), (level, shown)
            outcomes["refused"] += 1
            continue
        outcomes["ok"] += 1
        assert np.isfinite(res.uncertainty.cov_X).all(), (level, shown)
        if not bad or kw["reject_views"] or kw["robust_loss"] is not None:
            e = tangent_error(res.X, d.scene.X)
            assert np.rad2deg(np.linalg.norm(e[:3])) < 1.0 and np.linalg.norm(e[3:]) < 0.01, (level, bad, shown, e)
    assert outcomes["ok"] >= N_COMBINATIONS // 2, outcomes
