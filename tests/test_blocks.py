"""The refinement's block framework (``handeyecal.refine.blocks``): a problem assembled from residual blocks of both
levels, and a new error model as one new block, each checked against finite differences and solved by the one
solver (``handeyecal.refine.solver``)."""

from __future__ import annotations

import numpy as np
import pytest

from handeyecal.refine import tangent_error
from handeyecal.refine.blocks import (
    Linearization,
    LogScaleParameter,
    NoiseGroup,
    Problem,
    RobotPosePrior,
    SE3Parameter,
)
from handeyecal.refine.posegraph import TrackerPoseBlock
from handeyecal.refine.reprojection import CornerBlock, IntrinsicsParameter, _Intrinsics
from handeyecal.refine.solver import solve
from handeyecal.se3 import skew
from test_refine_reprojection import CAM, SETUPS, dense_jacobian, fd_jacobian, simulate


class TargetOriginPrior:
    """A new error model as one block: a prior on Y's translation (3 rows, metres), e.g. a surveyed target."""

    group_names = ("target.survey",)
    row_view = np.zeros(3, np.intp)
    group = np.zeros(3, np.intp)
    robust = False
    student_dof = None

    def __init__(self, t_surveyed: np.ndarray) -> None:
        self.t = t_surveyed

    def linearize(self, st) -> Linearization:
        Y = st["Y"]
        J = np.zeros((3, 6))  # exp(b) Y moves Y's origin by w x t + v
        J[:, :3] = -skew(Y[:3, 3])
        J[:, 3:] = np.eye(3)
        return Linearization(Y[:3, 3] - self.t, {"Y": J})


def fused_problem(setup, scene, obs, E, X, Y, extra=()):
    """Corners and tracker poses of the same views in one problem, with the flange prior."""
    n = E.shape[0]
    params = [SE3Parameter("X", X), SE3Parameter("Y", Y), IntrinsicsParameter(_Intrinsics.from_camera(CAM),
                                                                              np.zeros(0, np.intp)),
              LogScaleParameter("target_scale", 1.0, False)]
    blocks = [CornerBlock(obs.xyz_target, obs.uv, obs.view, np.zeros(0, np.intp), False),
              TrackerPoseBlock(scene.T_cam_target, None), RobotPosePrior(n), *extra]
    return Problem(setup, E, params, blocks, robot_free=True)


@pytest.mark.parametrize("setup", SETUPS)
def test_blocks_of_both_levels_in_one_problem_have_exact_jacobians(setup):
    scene, obs, E = simulate(setup, n_views=4, seed=2)
    prob = fused_problem(setup, scene, obs, E, scene.X, scene.Y, [TargetOriginPrior(scene.Y[:3, 3] + 0.01)])
    assert prob.group_names == ("corners", *(f"camera.{i}" for i in range(6)), "robot.rotation",
                                "robot.translation", "target.survey")
    x = np.random.default_rng(0).normal(size=prob.n_params) * 1e-2
    J, J_fd = dense_jacobian(prob, x), fd_jacobian(prob, x)
    assert np.max(np.abs(J - J_fd).max(axis=0) / (np.abs(J_fd).max(axis=0) + 1e-12)) < 5e-6


@pytest.mark.parametrize("setup", SETUPS)
def test_a_new_block_is_solved_by_the_same_solver(setup):
    # noisy corners and flange poses; a surveyed target origin (0.1 mm) added as one block pulls Y's translation
    # to it and leaves X determined by the images
    scene, obs, E = simulate(setup, n_views=8, seed=5)
    rng = np.random.default_rng(1)
    X0 = scene.X.copy()
    X0[:3, 3] += rng.normal(scale=2e-3, size=3)
    survey = TargetOriginPrior(scene.Y[:3, 3] + rng.normal(scale=1e-4, size=3))
    noise = {"corners": NoiseGroup(0.3, True, 1e-6), "robot.rotation": NoiseGroup(np.deg2rad(0.02), False),
             "robot.translation": NoiseGroup(1e-4, False), "target.survey": NoiseGroup(1e-4, False)}
    params = [SE3Parameter("X", X0), SE3Parameter("Y", scene.Y),
              IntrinsicsParameter(_Intrinsics.from_camera(CAM), np.zeros(0, np.intp)),
              LogScaleParameter("target_scale", 1.0, False)]
    prob = Problem(setup, E, params, [CornerBlock(obs.xyz_target, obs.uv, obs.view, np.zeros(0, np.intp), False),
                                      RobotPosePrior(E.shape[0]), survey], robot_free=True)
    state = solve(prob, np.zeros(prob.n_params), *prob.noise_arrays(noise), None)
    assert state.converged
    X, Y = prob.value("X", state.x), prob.value("Y", state.x)
    sigma = np.sqrt(np.diag(state.cov.gg))
    assert np.all(np.abs(tangent_error(X, scene.X)) < 5 * sigma[:6])
    assert np.linalg.norm(Y[:3, 3] - survey.t) < 5e-4
    assert 0.2 < prob.with_scales(noise, state.scales)["corners"].sigma < 0.4


def test_one_twist_exponential_is_the_stacked_one():
    # the solver's exponential of one twist (Rodrigues, blocks._exp_one) against se3.se3_exp (scipy's rotation),
    # from the small-angle series branch (below 1e-4 rad) to near pi, to round-off
    from handeyecal.refine.blocks import _exp_one
    from handeyecal.se3 import se3_exp

    rng = np.random.default_rng(5)
    for angle in (0.0, 1e-9, 5e-5, 1e-4, 2e-4, 0.3, 2.0, 3.1):
        for _ in range(5):
            axis = rng.normal(size=3)
            xi = np.r_[angle * axis / np.linalg.norm(axis), rng.normal(scale=0.5, size=3)]
            np.testing.assert_allclose(_exp_one(xi), se3_exp(xi), rtol=0, atol=4e-16 * (1 + np.abs(xi).max()))


def test_padded_normal_blocks_are_the_sparse_ones():
    # normal_blocks with each view's rows gathered and zero-padded (views with unequal numbers of rows, a ChArUco
    # board) against the products with the sparse view indicator; a view without rows gives zero blocks
    from handeyecal.refine.robust import view_indicator
    from handeyecal.refine.uncertainty import normal_blocks, view_padding

    rng = np.random.default_rng(2)
    counts = np.array([7, 0, 12, 3, 9])
    row_view = np.repeat(np.arange(5), counts)[rng.permutation(counts.sum())]
    m = row_view.size
    Jg, Jl, w = rng.normal(size=(m, 14)), rng.normal(size=(m, 6)), rng.uniform(0.2, 1.0, m)
    S = view_indicator(row_view, 5)
    pad = view_padding(S)
    assert pad is not None and pad.shape == (5, 12)
    a, b = normal_blocks(Jg, Jl, S, w, 5), normal_blocks(Jg, Jl, S, w, 5, pad=pad)
    for x, y in ((a.gg, b.gg), (a.gl, b.gl), (a.ll, b.ll)):
        np.testing.assert_allclose(y, x, rtol=1e-12, atol=1e-12)
    assert not b.ll[1].any() and not b.gl[1].any()
