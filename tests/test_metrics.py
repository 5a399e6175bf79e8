"""Metric functions of :mod:`lemurs.studies.metrics` against hand-computed cases."""

from __future__ import annotations

import math

import pytest
import torch

from lemurs.studies.metrics import (
    along_trajectory,
    energy_nonincreasing_fraction,
    energy_rate_nonpositive_fraction,
    executed_energy_rate,
    goal_reached,
    policy_energy,
    policy_energy_rate,
    policy_matching_error,
    proximity,
    resolve_goal_reference,
    summarise,
    trajectory_loss,
)
from lemurs.tasks.distances import closest_approach, final_goal_distance, min_inter_robot_distance


def team(positions: list[list[list[float]]]) -> torch.Tensor:
    """A one-trial trajectory ``[samples, 1, robots, 4]`` from positions ``[samples][robots][x, y]``."""
    position = torch.tensor(positions, dtype=torch.float32)
    return torch.cat([position, torch.zeros_like(position)], dim=-1).unsqueeze(1)


# -- test loss -----------------------------------------------------------------------------


def test_trajectory_loss_normalised_by_team_size() -> None:
    expert = torch.zeros(3, 1, 2, 4)
    learned = expert.clone()
    learned[1, 0, 0, 0] = 1.0  # sample 1: robot 0, x off by 1 -> squared error 1
    learned[2, 0, 1, 2] = 2.0  # sample 2: robot 1, vx off by 2 -> squared error 4
    # (1/K) Σ_{r=1..K} Σ_i ‖·‖² = (1 + 4) / 2 = 2.5; / n = 1.25
    assert trajectory_loss(learned, expert).item() == pytest.approx(1.25)
    assert trajectory_loss(learned, expert, per_robot=False).item() == pytest.approx(2.5)
    assert trajectory_loss(learned, expert, include_start=True).item() == pytest.approx(5 / 3 / 2)


def test_trajectory_loss_is_per_trial_and_checks_shapes() -> None:
    expert = torch.zeros(2, 3, 4, 4)
    learned = expert.clone()
    learned[1, 2] = 1.0  # trial 2: every coordinate of every robot off by 1 -> 16 / 4 = 4
    assert trajectory_loss(learned, expert).tolist() == pytest.approx([0.0, 0.0, 4.0])
    with pytest.raises(ValueError, match="shape"):
        trajectory_loss(learned, expert[:, :2])
    with pytest.raises(ValueError, match="samples, trials, robots, 4"):
        trajectory_loss(learned[0], expert[0])


# -- goals ---------------------------------------------------------------------------------


def test_final_goal_distance_mean_and_max_over_robots() -> None:
    trajectory = team([[[9.0, 9.0], [1.0, 1.0]], [[3.0, 4.0], [1.0, 1.0]]])
    goal = torch.zeros(1, 2, 4)
    goal[0, 1, :2] = 1.0
    mean, largest = final_goal_distance(trajectory, goal)
    assert mean.item() == pytest.approx(2.5)  # robot 0 is 5 m from the origin, robot 1 on its goal
    assert largest.item() == pytest.approx(5.0)


def test_goal_reached_every_robot_within_tolerance() -> None:
    trajectory = team([[[0.1, 0.0], [0.0, 0.25]]])
    goal = torch.zeros(1, 2, 4)
    assert not goal_reached(trajectory, goal, tolerance=0.2).item()  # robot 1 is 0.25 m away
    assert goal_reached(trajectory, goal, tolerance=0.3).item()
    assert goal_reached(trajectory, goal, tolerance=0.25).item()  # within means <=
    diverged = trajectory.clone()
    diverged[-1, 0, 0, 0] = float("nan")
    assert not goal_reached(diverged, goal, tolerance=100.0).item()
    with pytest.raises(ValueError, match="tolerance"):
        goal_reached(trajectory, goal, tolerance=-1.0)


def test_goal_reached_by_the_centroid_for_a_shared_goal() -> None:
    trajectory = team([[[1.0, 0.0], [-1.0, 0.0]]])  # a flock of two around the origin
    goal = torch.zeros(1, 2, 4)
    assert resolve_goal_reference("auto", goal) == "centroid"
    assert goal_reached(trajectory, goal, tolerance=0.1, reference="centroid").item()
    assert not goal_reached(trajectory, goal, tolerance=0.1, reference="robot").item()
    own_goals = goal.clone()
    own_goals[0, 0, 0] = 3.0
    assert resolve_goal_reference("auto", own_goals) == "robot"
    with pytest.raises(ValueError, match="valid choices: auto, robot, centroid"):
        resolve_goal_reference("nearest", goal)


# -- proximity -----------------------------------------------------------------------------


def test_minimum_distance_and_close_pairs_by_hand() -> None:
    trajectory = team(
        [
            [[0.0, 0.0], [1.0, 0.0], [0.0, 5.0]],
            [[0.0, 0.0], [0.05, 0.0], [0.0, 5.0]],  # pair {0, 1} at 0.05 m
            [[0.0, 0.0], [0.08, 0.0], [0.0, 5.0]],  # ... still close: counts once
            [[0.0, 0.0], [3.0, 4.0], [3.0, 4.09]],  # pair {1, 2} at 0.09 m
        ]
    )
    minimum, pairs = proximity(trajectory, collision_distance=0.1)
    assert minimum.item() == pytest.approx(0.05, abs=1e-6)
    assert pairs.item() == 2
    assert proximity(trajectory, collision_distance=0.06)[1].item() == 1
    assert proximity(trajectory, collision_distance=0.05)[1].item() == 0  # strictly closer


def test_proximity_in_chunks_matches_the_dense_computation() -> None:
    generator = torch.Generator().manual_seed(0)
    trajectory = torch.randn(17, 3, 9, 4, generator=generator) * 2.0
    minimum, pairs = proximity(trajectory, collision_distance=0.5)
    small_minimum, small_pairs = proximity(trajectory, collision_distance=0.5, max_elements=50)
    assert torch.allclose(minimum, small_minimum)
    assert torch.equal(pairs, small_pairs)
    assert torch.allclose(minimum, min_inter_robot_distance(trajectory), atol=1e-6)
    # brute force over every pair and sample
    positions = trajectory[..., :2]
    distance = torch.cdist(positions, positions)  # [t, b, n, n]
    upper = torch.ones(9, 9, dtype=torch.bool).triu(1)
    close = ((distance < 0.5) & upper).any(0).sum((1, 2))
    assert torch.equal(pairs, close)
    assert int(pairs.sum()) > 0


def test_one_minimum_distance_by_hand_for_three_robots_over_two_samples() -> None:
    positions = torch.tensor(
        [
            # sample 0: team 0 pairs at 5, 6, 5 m; team 1 pair {0, 1} at 0.5 m
            [[[0.0, 0.0], [3.0, 4.0], [6.0, 0.0]], [[0.0, 0.0], [0.0, 0.5], [10.0, 0.0]]],
            # sample 1: team 0 pairs at 1, 2, √5 m; team 1 pair {1, 2} at 0.25 m
            [[[0.0, 0.0], [1.0, 0.0], [0.0, 2.0]], [[0.0, 0.0], [2.0, 0.0], [2.0, 0.25]]],
        ]
    )
    trajectory = torch.cat([positions, torch.zeros_like(positions)], dim=-1)  # [2, 2, 3, 4]
    expected = torch.tensor([1.0, 0.25])
    minimum, close = closest_approach(trajectory, 0.6)
    assert torch.allclose(minimum, expected) and close.tolist() == [0, 2]
    assert closest_approach(trajectory, 0.5)[1].tolist() == [0, 1]  # 0.5 m is not closer than 0.5 m
    assert torch.allclose(min_inter_robot_distance(trajectory), expected)
    learned_minimum, learned_close = proximity(trajectory, collision_distance=0.6, max_elements=3)  # one pair at a time
    assert torch.allclose(learned_minimum, expected) and learned_close.tolist() == [0, 2]


def test_the_evaluation_proximity_is_the_tasks_closest_approach(monkeypatch) -> None:
    import lemurs.studies.metrics

    calls = []
    monkeypatch.setattr(lemurs.studies.metrics, "closest_approach", lambda *args: calls.append(args) or ("min", "pairs"))
    trajectory = torch.zeros(2, 1, 3, 4)
    assert proximity(trajectory, collision_distance=0.3, max_elements=7) == ("min", "pairs")
    assert calls[0][0] is trajectory and calls[0][1:] == (0.3, 7)


def test_proximity_of_a_diverged_trial_is_nan() -> None:
    trajectory = torch.zeros(3, 2, 3, 4)
    trajectory[..., 0] = torch.arange(3.0)
    trajectory[1, 1, 2, 0] = float("nan")
    minimum, _ = proximity(trajectory)
    assert minimum[0].item() == pytest.approx(1.0)
    assert math.isnan(minimum[1].item())


# -- energy --------------------------------------------------------------------------------


def test_energy_nonincreasing_fraction_by_hand() -> None:
    energy = torch.tensor([[4.0, 1.0], [3.0, 2.0], [3.0, 1.0], [2.0, 1.0], [1.0, 3.0]])
    # trial 0: -1, 0, -1, -1 -> 4/4; trial 1: +1, -1, 0, +2 -> 2/4
    assert energy_nonincreasing_fraction(energy, tolerance=0.0).tolist() == pytest.approx([1.0, 0.5])


def test_energy_nonincreasing_fraction_tolerance_and_nan() -> None:
    energy = torch.tensor([[1.0], [1.0 + 1e-7]], dtype=torch.float64)
    assert energy_nonincreasing_fraction(energy, tolerance=1e-6).item() == 1.0
    assert energy_nonincreasing_fraction(energy, tolerance=0.0).item() == 0.0
    broken = torch.tensor([[2.0], [float("nan")], [1.0]])
    assert energy_nonincreasing_fraction(broken).item() == 0.0
    with pytest.raises(ValueError, match="samples, trials"):
        energy_nonincreasing_fraction(torch.ones(3))


def short_rollout(task: str):
    """An untrained 4-robot self-attention policy, 2 evaluation starts and 6 executed steps."""
    import lemurs

    torch.manual_seed(0)
    policy = lemurs.create_policy("self_attention", task, robots=4).eval()
    state, goal = policy.task.sample_evaluation_initial(2, torch.Generator().manual_seed(1))
    with torch.no_grad():
        trajectory = policy.rollout(state, goal, 6)
    return policy, trajectory, goal


def test_policy_energy_and_matching_along_a_rollout() -> None:
    policy, trajectory, goal = short_rollout("time_varying_swapping")
    energy = policy_energy(policy, trajectory, goal, max_states=8)  # several chunks
    expected = torch.stack([policy.energy(trajectory[t], goal) for t in range(7)]).detach()
    assert torch.allclose(energy, expected, rtol=1e-5)
    index, matching = policy_matching_error(policy, trajectory, goal, stride=4)
    assert index.tolist() == [0, 4, 6]  # every 4th sample and the last
    with torch.no_grad():
        direct = torch.stack([policy.matching_error(trajectory[t], goal) for t in (0, 4, 6)])
    assert torch.allclose(matching, direct, rtol=1e-5, atol=1e-7)
    broken = trajectory.clone()
    broken[3, 1] = float("nan")
    energy = policy_energy(policy, broken, goal)
    assert math.isnan(energy[3, 1].item()) and math.isfinite(energy[3, 0].item())
    with pytest.raises(ValueError, match="stride"):
        policy_matching_error(policy, trajectory, goal, stride=0)


@pytest.mark.parametrize("structure", ["matched", "paper"])
def test_executed_energy_rate_is_the_derivative_of_h_along_v_u(structure: str) -> None:
    """Against a central finite difference of H along ẋ = [v, u] (float64)."""
    import lemurs

    torch.manual_seed(0)
    policy = lemurs.create_policy("self_attention", "time_varying_swapping", robots=6, structure=structure).double().eval()
    state, goal = policy.task.sample_evaluation_initial(3, torch.Generator().manual_seed(2))
    state, goal = state.double(), goal.double()
    state[..., 2:] = torch.randn(state[..., 2:].shape, generator=torch.Generator().manual_seed(3), dtype=torch.float64)
    with torch.no_grad():
        executed = torch.cat([state[..., 2:], policy.control(state, goal)], dim=-1)
        h = 1e-6
        difference = (policy.energy(state + h * executed, goal) - policy.energy(state - h * executed, goal)) / (2 * h)
        rate = executed_energy_rate(policy, state, goal)
    assert torch.allclose(rate[:, 0], difference, rtol=1e-5, atol=1e-8)
    assert (rate[:, 1] >= rate[:, 0].abs()).all()
    if structure == "matched":  # −vᵀ R_vv v ≤ 0 (method §3.1)
        assert (rate[:, 0] <= 1e-10 * rate[:, 1]).all()


def test_energy_rate_nonpositive_fraction_by_hand() -> None:
    # trial 0: rates -1, 0, +1e-7 (scale 1, allowed by 1e-6), +1 -> 3/4; trial 1: -2, nan, -1, -1 -> 3/4
    rate = torch.tensor(
        [[[-1.0, 1.0], [-2.0, 2.0]], [[0.0, 1.0], [float("nan"), 1.0]], [[1e-7, 1.0], [-1.0, 1.0]], [[1.0, 1.0], [-1.0, 3.0]]],
        dtype=torch.float64,
    )
    assert energy_rate_nonpositive_fraction(rate, tolerance=1e-6).tolist() == pytest.approx([0.75, 0.75])
    assert energy_rate_nonpositive_fraction(rate, tolerance=0.0).tolist() == pytest.approx([0.5, 0.75])
    with pytest.raises(ValueError, match="samples, trials, 2"):
        energy_rate_nonpositive_fraction(torch.ones(3, 2))


def test_policy_energy_rate_along_a_rollout_at_the_matching_samples() -> None:
    policy, trajectory, goal = short_rollout("fixed_swapping")
    rate = policy_energy_rate(policy, trajectory, goal, stride=4)
    direct = torch.stack([executed_energy_rate(policy, trajectory[t], goal) for t in (0, 4, 6)]).detach()
    assert rate.shape == (3, 2, 2) and torch.allclose(rate, direct, rtol=1e-5, atol=1e-7)


def test_the_first_euler_step_from_rest_raises_h_by_half_t_squared_u_squared() -> None:
    """Why H rises on the first executed steps although dH/dt ≤ 0: from v = 0 the Euler step keeps
    p and sets v = T u, so with H = ½‖v‖² + U(p) it adds exactly ½ T² ‖u‖² (method §3.1), a rise
    that shrinks as T² while dH/dt = −vᵀ R_vv v = 0 there."""
    import lemurs

    torch.manual_seed(0)
    policy = lemurs.create_policy("self_attention", "fixed_swapping", robots=4, own_gains=True, damping_floor=0.5)
    policy = policy.double().eval()
    state, goal = policy.task.sample_evaluation_initial(3, torch.Generator().manual_seed(1))
    state, goal = state.double(), goal.double()
    rises = []
    for step in (0.04, 0.02):
        with torch.no_grad():
            trajectory = policy.rollout(state, goal, 1, step=step, dynamics="robots")
            energy = policy_energy(policy, trajectory, goal)
            control = policy.control(state, goal)
        expected = 0.5 * step**2 * control.pow(2).sum(dim=(1, 2))
        assert torch.allclose(energy[1] - energy[0], expected, rtol=1e-9)
        assert (expected > 0).all()
        rises.append(energy[1] - energy[0])
    assert torch.allclose(rises[0] / rises[1], torch.full((3,), 4.0, dtype=torch.float64))


def test_along_trajectory_chunks_the_samples() -> None:
    trajectory = torch.randn(11, 3, 2, 4)
    goal = torch.randn(3, 2, 4)
    result = along_trajectory(lambda state, goals: (state - goals).sum(dim=(1, 2)), trajectory, goal, max_states=5)
    assert torch.allclose(result, (trajectory - goal).sum(dim=(2, 3)), atol=1e-5)


def test_summarise_over_finite_values() -> None:
    summary = summarise([1.0, 2.0, 3.0, float("nan")])
    assert summary == {"mean": 2.0, "std": 1.0, "min": 1.0, "max": 3.0, "count": 3, "total": 4}
    assert summarise([5.0])["std"] == 0.0
    assert summarise([float("inf")])["mean"] is None


def test_final_goal_distance_has_one_home() -> None:
    from lemurs.studies import evaluate, metric_table, metrics
    from lemurs.tasks import distances
    from lemurs.training import closed_loop

    assert closed_loop.final_goal_distance is distances.final_goal_distance
    assert evaluate.final_goal_distance is distances.final_goal_distance
    assert metric_table.final_goal_distance is distances.final_goal_distance
    assert not hasattr(metrics, "final_goal_distance")
