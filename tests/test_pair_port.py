"""The pair port (lemurs.pair_port, method §3.1): learned bounded neighbour forces.

References are independent of the port's gather: loops over the task graph's neighbour lists,
hand-worked saturation values, the same policy without the port, central finite differences of
the energy along what the robots execute, and the three-round deployment.
"""

from __future__ import annotations

import math

import pytest
import torch

import lemurs
from lemurs.deploy import DistributedTeam
from lemurs.pair_port import INPUT_SCALE, saturate
from lemurs.tasks import create_task, list_tasks


class FirstTwoInputs(torch.nn.Module):
    """g(inputs) = the saturated position offset, so f_i = F Σ_j w_ij tanh(s(p_i − p_j))."""

    def forward(self, inputs: torch.Tensor) -> torch.Tensor:
        return inputs[..., :2]


def ported(task: str, robots: int, bound: float = 0.7, seed: int = 0) -> lemurs.PortHamiltonianPolicy:
    torch.manual_seed(seed)
    return lemurs.create_policy("self_attention", task, robots=robots, pair_force=bound, own_gains=True).double()


def states(policy, seed: int = 0):
    generator = torch.Generator().manual_seed(seed)
    state, goal = policy.task.sample_initial(2, generator)
    state = state.double() + 0.5 * torch.randn(state.shape, generator=generator, dtype=torch.float64)
    return state, goal.double()


def test_saturation_hand_worked() -> None:
    y = torch.tensor([3.0, 4.0], dtype=torch.float64)  # ‖y‖ = 5, ℓ = 2: y / sqrt(1 + 25/4)
    assert INPUT_SCALE == 2.0
    torch.testing.assert_close(saturate(y), y / math.sqrt(7.25))
    small = torch.tensor([1e-4, 0.0], dtype=torch.float64)
    torch.testing.assert_close(saturate(small), small)


@pytest.mark.parametrize("task", list_tasks())
def test_the_port_adds_the_bounded_sum_over_each_robots_neighbours(task: str) -> None:
    """u with the port minus u without it (same weights) is F Σ_j w_ij tanh(s(p_i − p_j)),
    summed here by a loop over each robot's neighbours in the task's graph."""
    policy = ported(task, 6, bound=0.7)
    policy.pair_port.net = FirstTwoInputs()
    plain = lemurs.create_policy("self_attention", task, robots=6, own_gains=True).double()
    missing, unexpected = plain.load_state_dict(policy.state_dict(), strict=False)
    assert not missing and all(key.startswith("pair_port.") for key in unexpected)
    state, goal = states(policy)
    with torch.no_grad():
        difference = policy.control(state, goal) - plain.control(state, goal)
    graph = policy.task.graph(state)
    source, target = graph.edge_index
    weight = graph.edge_weight if getattr(graph, "edge_weight", None) is not None else torch.ones(source.shape[0])
    expected = torch.zeros(2 * 6, 2, dtype=torch.float64)
    flat = state.reshape(-1, 4)
    for e in range(source.shape[0]):
        i, j = int(target[e]), int(source[e])
        if i == j:
            continue
        offset = flat[i, :2] - flat[j, :2]
        expected[i] += float(weight[e]) * 0.7 * torch.tanh(saturate(offset))
    torch.testing.assert_close(difference.reshape(-1, 2), expected, atol=1e-10, rtol=1e-9)


def test_each_pair_force_is_bounded() -> None:
    policy = ported("fixed_swapping", 4, bound=0.5)
    with torch.no_grad():
        for parameter in policy.pair_port.parameters():
            parameter.copy_(50.0 * torch.randn_like(parameter))
    state, goal = states(policy)
    rj, _ = policy.tokens(state * 100.0, goal)
    force = policy.pair_port(rj)
    neighbours = (rj.mask[:, 1:]).sum(1, keepdim=True).to(force.dtype)  # each component ≤ F per neighbour
    assert (force.abs() <= 0.5 * neighbours + 1e-12).all()


@pytest.mark.parametrize("task", list_tasks())
def test_energy_rate_is_dissipation_plus_the_ports_supply(task: str) -> None:
    """Along what the robots execute, dH/dt (finite differences) = −vᵀ R_vv v + Σ_i v_i · f_i ≤ Σ_i v_i · f_i;
    the three-round deployment still gives the centralised u."""
    policy = ported(task, 12, bound=1.0, seed=3)
    with torch.no_grad():
        for parameter in policy.pair_port.parameters():
            parameter.copy_(torch.randn_like(parameter))
    state, goal = states(policy, seed=3)
    with torch.no_grad():
        control = policy.control(state, goal)
        field = torch.cat([state[..., 2:], control], dim=-1)
        epsilon = 1e-6
        rate = (policy.energy(state + epsilon * field, goal) - policy.energy(state - epsilon * field, goal)) / (2 * epsilon)
        rj, _ = policy.tokens(state, goal)
        supply = (state[..., 2:] * policy.pair_port(rj).view_as(control)).sum((1, 2))
        assert supply.abs().max() > 1e-3  # the port acts
        assert (rate - supply <= 1e-5).all(), (rate, supply)
        single = state[:1]
        torch.testing.assert_close(DistributedTeam(policy).control(single, goal[:1]), policy.control(single, goal[:1]))


def test_pair_port_options_are_clear_errors() -> None:
    with pytest.raises(ValueError, match="pair_force needs structure 'matched'"):
        lemurs.create_policy("self_attention", "fixed_swapping", structure="paper", pair_force=1.0)
    with pytest.raises(ValueError, match="pair_force must be a positive bound"):
        lemurs.create_policy("self_attention", "fixed_swapping", pair_force=-1.0)
