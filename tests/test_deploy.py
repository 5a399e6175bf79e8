"""The three-round distributed controller equals the centralised policy (method §3)."""

from __future__ import annotations

import pytest
import torch

import lemurs
from lemurs.deploy import DistributedTeam


def randomise(policy, seed):
    generator = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for parameter in policy.parameters():
            parameter.copy_(torch.rand(parameter.shape, generator=generator) - 0.5)
    return policy


TASKS = lemurs.list_tasks()  # a task registered later is deployed here too
ANY_SIZE = [name for name in lemurs.list_backbones() if lemurs.backbones.backbone_class(name).any_team_size]
FIXED_SIZE = [name for name in lemurs.list_backbones() if not lemurs.backbones.backbone_class(name).any_team_size]

CASES = [
    (task_name, robots, j_form)
    for task_name in TASKS
    for robots in (4, 12, 64)
    for j_form in ("gyrator", "general")
    if robots < 64 or j_form == "gyrator" or task_name == "time_varying_swapping"
]


@pytest.mark.parametrize("structure", ["matched", "paper"])
@pytest.mark.parametrize("task_name, robots, j_form", CASES)
def test_distributed_equals_centralised(task_name, robots, j_form, structure):
    policy = lemurs.create_policy("self_attention", task_name, robots=robots, j_form=j_form, structure=structure)
    policy = randomise(policy, robots)
    task = policy.task
    state, goal = task.sample_initial(1, torch.Generator().manual_seed(robots))
    if task_name == "flocking":  # a tighter team, so that robots have neighbours
        state[..., :2] *= 0.5 * (robots / 4) ** -0.5
    with torch.no_grad():
        centralised = policy.control(state, goal)
    team = DistributedTeam(policy)
    distributed = team.control(state, goal)
    assert torch.allclose(distributed, centralised, atol=1e-5)
    summary = team.traffic_summary()
    graph = task.graph(state)
    degree = torch.bincount(graph.edge_index[1], minlength=robots).float() - 1  # without the self loop
    assert summary["messages_per_robot"] == pytest.approx(3 * degree.mean().item())
    if structure == "paper":  # per neighbour: x_j; ∂H^(i)/∂x_j, Z^R_ij (4×4), Z^J_ij (4×4); ∂H/∂x_i
        per_neighbour = 4 + 4 + 16 + (16 if j_form == "general" else 0) + 4
    else:  # x_j and its goal x̄_j; ∂H^(i)/∂x_j, Z^R_ij and Z^J_ij on the velocity block (2×2); ∂H/∂x_i
        per_neighbour = 4 + 4 + 4 + 4 + (4 if j_form == "general" else 0) + 4
    assert summary["floats_per_robot"] == pytest.approx(degree.mean().item() * per_neighbour)


def test_deployment_refuses_two_hop_policies():
    policy = lemurs.create_policy("self_attention", "fixed_swapping", robots=4, hops=2)
    state, goal = policy.task.sample_initial(1)
    with pytest.raises(ValueError, match="one-hop"):
        DistributedTeam(policy).control(state, goal)


@pytest.mark.parametrize("backbone", ANY_SIZE)
@pytest.mark.parametrize("task_name", TASKS)
def test_every_any_size_backbone_deploys(backbone, task_name):
    policy = randomise(lemurs.create_policy(backbone, task_name, robots=12), 0)
    state, goal = policy.task.sample_initial(1, torch.Generator().manual_seed(3))
    with torch.no_grad():
        centralised = policy.control(state, goal)
    distributed = DistributedTeam(policy).control(state, goal)
    scale = centralised.abs().max().clamp(min=1.0)
    assert torch.allclose(distributed / scale, centralised / scale, atol=1e-5)


#: Backbones whose encoding of an ego reads its neighbours' adjacency rows (the graph shift), which the
#: three rounds do not carry: they refuse a one-robot token set (documented in lemurs.deploy).
NEEDS_WHOLE_TEAMS = {"gnn", "gnnsa"}


@pytest.mark.parametrize("backbone", FIXED_SIZE)
@pytest.mark.parametrize("task_name", TASKS)
def test_mlp_deploys_at_its_own_team_size(backbone, task_name):
    """Every fixed-size backbone deploys at the team size it was built for, or refuses clearly (graph shift)."""
    policy = randomise(lemurs.create_policy(backbone, task_name, robots=4), 1)
    state, goal = policy.task.sample_initial(2, torch.Generator().manual_seed(0))
    if task_name == "flocking":  # a tighter team, so that robots have neighbours
        state[..., :2] *= 0.5
    with torch.no_grad():
        centralised = policy.control(state, goal)
    if backbone in NEEDS_WHOLE_TEAMS:
        with pytest.raises(ValueError, match="needs the token sets of whole teams"):
            DistributedTeam(policy).control(state, goal)
        return
    scale = centralised.abs().max().clamp(min=1.0)
    assert torch.allclose(DistributedTeam(policy).control(state, goal) / scale, centralised / scale, atol=1e-5)
