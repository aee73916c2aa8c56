"""reference_gen.kinematics and reference_gen.planner: exact forward kinematics of per-segment
constant strains, their analytic Jacobians, and the IK (docs/planner.md)."""
from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from arm_interface.config import load_arm
from reference_gen import kinematics as kin
from reference_gen.planner import PlannerSettings, PlanStatus, StrainPlanner, strain_bounds
from soft_arm.reach import random_strains
from soft_arm.shape import reference_backbone

ARM = load_arm("hydrogel")
L = ARM.length


def uniform(strain) -> np.ndarray:
    return np.tile(np.asarray(strain, dtype=float), (ARM.n_segments, 1))


def random_field(seed: int, free: str = "bending_twist_extension") -> np.ndarray:
    return random_strains(ARM, np.random.default_rng(seed), free)


def test_a_constant_curvature_arc_is_the_exact_circle():
    kappa = 30.0  # 1/m about local x: the arm bends in the y-z plane, towards -y
    s = np.linspace(0.0, L, 17)
    points, frames = kin.backbone(ARM, uniform([0, 0, 1, kappa, 0, 0]), s)
    exact = np.stack([0 * s, (np.cos(kappa * s) - 1) / kappa, np.sin(kappa * s) / kappa], 1)
    assert np.abs(points - exact).max() < 1e-14 * L / L * L + 1e-15
    angle = np.arctan2(frames[:, 2, 1], frames[:, 1, 1])
    assert np.allclose(angle, kappa * s, atol=1e-13)


def test_constant_strains_give_the_helix_of_the_strain_ode():
    strain = [0.05, -0.02, 1.1, 12.0, -7.0, 25.0]  # shear, stretch, bending and twist
    x = uniform(strain)

    def ode(_, y):
        r = y[3:].reshape(3, 3)
        return np.concatenate([r @ strain[:3], (r @ kin.hat(np.array(strain[3:]))).ravel()])

    sol = solve_ivp(ode, (0, L), np.concatenate([np.zeros(3), np.eye(3).ravel()]),
                    rtol=1e-12, atol=1e-15, dense_output=True)
    s = np.linspace(0, L, 9)
    points, frames = kin.backbone(ARM, x, s)
    y = sol.sol(s).T
    assert np.abs(points - y[:, :3]).max() < 1e-10 * L
    assert np.abs(frames - y[:, 3:].reshape(-1, 3, 3)).max() < 1e-10


def test_forward_kinematics_equals_the_shape_modules_reference_backbone():
    x = random_field(1)
    bounds = kin.segment_bounds(ARM)

    class Field:
        arm = ARM

        def strain_field(self, t, s):
            k, _ = kin._locate(bounds, np.asarray(s))
            return np.broadcast_to(x[k], (np.size(t), len(s), 6))

    ref_p, ref_r = reference_backbone(Field(), [0.0])
    nodes = ARM.arc_length(np.arange(ARM.n_nodes + 1))
    p, r = kin.backbone(ARM, x, nodes)
    assert np.abs(p - ref_p[0]).max() < 1e-9 * L
    assert np.abs(r - ref_r[0]).max() < 1e-9
    tip_p, tip_r = kin.forward(ARM, x)
    assert np.abs(tip_p[-1] - p[-1]).max() < 1e-15 and np.abs(tip_r[-1] - r[-1]).max() < 1e-14


@pytest.mark.parametrize("seed", [2, 3])
def test_the_tip_jacobian_matches_finite_differences(seed):
    x = random_field(seed)
    x[:, :2] = np.random.default_rng(seed).uniform(-0.1, 0.1, (ARM.n_segments, 2))  # shear too
    jac, _, _ = kin.tip_jacobian(ARM, x)
    fd = np.zeros_like(jac)
    for c in range(jac.shape[1]):
        h = 1e-6 if c % 6 < 3 else 1e-4
        xp, xm = x.copy(), x.copy()
        xp[c // 6, c % 6] += h
        xm[c // 6, c % 6] -= h
        (pp, rp), (pm, rm) = kin.forward(ARM, xp), kin.forward(ARM, xm)
        fd[:3, c] = (pp[-1] - pm[-1]) / (2 * h)
        fd[3:, c] = kin.rotation_log(rp[-1] @ rm[-1].T) / (2 * h)
    scale = np.abs(jac).max(axis=1, keepdims=True)
    assert np.abs(jac - fd).max() / scale.max() < 1e-7


def test_the_backbone_points_jacobian_matches_finite_differences():
    x = random_field(4)
    s = np.linspace(0.0, L, 11)
    jac, points = kin.points_jacobian(ARM, x, s)
    assert np.allclose(points, kin.backbone(ARM, x, s)[0], atol=1e-16)
    fd = np.zeros_like(jac)
    for c in range(jac.shape[2]):
        h = 1e-6 if c % 6 < 3 else 1e-4
        xp, xm = x.copy(), x.copy()
        xp[c // 6, c % 6] += h
        xm[c // 6, c % 6] -= h
        fd[:, :, c] = (kin.backbone(ARM, xp, s)[0] - kin.backbone(ARM, xm, s)[0]) / (2 * h)
    assert np.abs(jac - fd).max() / np.abs(jac).max() < 1e-7


@pytest.mark.parametrize("free", ["bending", "bending_twist", "bending_twist_extension"])
def test_ik_round_trips_random_poses_to_1e_9_L(free):
    planner = StrainPlanner(ARM, PlannerSettings(free=free))
    previous = None
    for seed in range(12):
        positions, rotations = kin.forward(ARM, random_field(100 + seed, free))
        q = kin.rotation_to_quaternion_xyzw(rotations[-1])
        plan = planner.solve_pose(positions[-1], None if free == "bending" else q, previous)
        assert plan.status is PlanStatus.REACHED, plan.reason
        tip, frames = kin.forward(ARM, plan.segment_strains)
        assert np.linalg.norm(tip[-1] - positions[-1]) <= 1e-9 * L
        if free != "bending":
            assert kin.rotation_log(frames[-1] @ rotations[-1].T) @ np.ones(3) < 1e-9 * 3
        lower, upper = strain_bounds(ARM)
        assert np.all(plan.segment_strains >= lower) and np.all(plan.segment_strains <= upper)
        assert plan.iterations <= planner.settings.max_iterations
        previous = plan.segment_strains


def test_ik_holds_the_components_that_are_not_free_undeformed():
    plan = StrainPlanner(ARM, PlannerSettings(free="bending")).solve_pose([0.01, 0.0, 0.042])
    assert plan.reached
    assert np.all(plan.segment_strains[:, :3] == [0, 0, 1]) and np.all(
        plan.segment_strains[:, 5] == 0)


def test_a_shape_goal_round_trips():
    x = random_field(7, "bending_twist")
    s = np.linspace(L / 8, L, 8)
    points, _ = kin.backbone(ARM, x, s)
    plan = StrainPlanner(ARM).solve_shape(points, s)
    assert plan.reached, plan.reason
    assert np.abs(kin.backbone(ARM, plan.segment_strains, s)[0] - points).max() < 1e-9 * L


@pytest.mark.parametrize("goal", [[0.0, 0.0, 1.2 * 0.045], [0.03, 0.04, 0.02], [0, -0.06, 0]])
def test_an_unreachable_goal_gives_the_nearest_reachable_pose_and_its_distance(goal):
    plan = StrainPlanner(ARM).solve_pose(goal)
    assert plan.status is PlanStatus.UNREACHABLE
    tip, _ = kin.forward(ARM, plan.segment_strains)
    assert np.allclose(tip[-1], plan.tip_position, atol=1e-15)
    distance = np.linalg.norm(np.asarray(goal) - plan.tip_position)
    assert plan.position_error_m == pytest.approx(distance, rel=1e-12)
    # no reachable point is nearer than |goal| - L (the arm does not stretch)
    assert distance >= np.linalg.norm(goal) - L - 1e-12
    # nearest: no small change of the free strains brings the tip closer
    rng = np.random.default_rng(0)
    for _ in range(20):
        x = plan.segment_strains.copy()
        x[:, 3:] += rng.normal(scale=1e-3, size=(ARM.n_segments, 3))
        tip, _ = kin.forward(ARM, x)
        assert np.linalg.norm(np.asarray(goal) - tip[-1]) >= distance - 1e-6 * L
    assert "nearest reachable pose" in plan.reason and "mm" in plan.reason


@pytest.mark.parametrize("position, orientation, why", [
    ([0.0, math.nan, 0.04], None, "finite"),
    ([0.0, 0.04], None, "3 numbers"),
    ([0.0, 0.0, 0.04], [0.0, 0.0, 0.0, 2.0], "unit norm"),
    ([0.0, 0.0, 0.04], [0.0, math.inf, 0.0, 1.0], "finite"),
])
def test_an_invalid_goal_is_refused_with_its_reason(position, orientation, why):
    plan = StrainPlanner(ARM).solve_pose(position, orientation)
    assert plan.status is PlanStatus.INVALID and why in plan.reason


def test_an_all_zero_quaternion_means_position_only():
    planner = StrainPlanner(ARM)
    a = planner.solve_pose([0.01, 0.0, 0.042], [0.0, 0.0, 0.0, 0.0])
    b = planner.solve_pose([0.01, 0.0, 0.042])
    assert a.reached and np.array_equal(a.segment_strains, b.segment_strains)


def test_planning_takes_few_iterations():
    planner = StrainPlanner(ARM)
    iterations, previous = [], None
    for seed in range(20):
        positions, rotations = kin.forward(ARM, random_field(200 + seed, "bending_twist"))
        plan = planner.solve_pose(positions[-1], kin.rotation_to_quaternion_xyzw(rotations[-1]),
                                  previous)
        assert plan.reached
        iterations.append(plan.iterations)
        previous = plan.segment_strains
    assert np.median(iterations) <= 20 and max(iterations) <= 60
