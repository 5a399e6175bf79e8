"""The matched port-Hamiltonian structure (method §3.1), for every registered backbone and task.

Backbones and tasks are read from the registries, so a new one is tested here without editing
a list. Fixed-size backbones (the paper's MLP, GNN, GNNSA) are built for each team size.
References are independent of the head's code: the robots' velocity (matching), central
finite differences of ``policy.energy`` along the executed vector field (passivity), dense
eigenvalues of ``R``, and the goal layout itself (rest point).
"""

from __future__ import annotations

import pytest
import torch

import lemurs
from lemurs.backbones import backbone_class, list_backbones
from lemurs.deploy import DistributedTeam
from lemurs.tasks import create_task, list_tasks

SIZES = (4, 12, 64)
CASES = [(backbone, task, robots) for backbone in list_backbones() for task in list_tasks() for robots in SIZES]
#: tasks whose goals form a layout the team rests in (swapping; not flocking's shared origin)
GOAL_LAYOUT_CASES = [case for case in CASES if create_task(case[1]).goal_layout]


def matched_policy(backbone: str, task: str, robots: int, seed: int, **options) -> lemurs.PortHamiltonianPolicy:
    """A matched policy with random weights: the seeded initialisation, each weight multiplied by
    a random factor in [−3, 3) (away from the initialisation; the guarantees hold for any weights)."""
    torch.manual_seed(seed)
    policy = lemurs.create_policy(backbone, task, robots=robots, structure="matched", **options).double()
    generator = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for parameter in policy.parameters():
            parameter.mul_(6.0 * torch.rand(parameter.shape, generator=generator, dtype=parameter.dtype) - 3.0)
    return policy


def random_states(policy, batch: int, seed: int):
    generator = torch.Generator().manual_seed(seed)
    state, goal = policy.task.sample_initial(batch, generator)
    state = state.double() + 0.5 * torch.randn(state.shape, generator=generator, dtype=torch.float64)
    return state, goal.double()


def executed_field(policy, state, goal):
    """What the robots execute: ``[v, u]`` with the policy's ``u``."""
    return torch.cat([state[..., 2:], policy.control(state, goal)], dim=-1)


@pytest.mark.parametrize("backbone, task, robots", CASES)
def test_matched_guarantees_along_executed_rollouts(backbone, task, robots):
    """Matching residual 0, dH/dt ≤ 0 and H ≥ 0 along executed rollouts from random states."""
    policy = matched_policy(backbone, task, robots, seed=robots)
    state, goal = random_states(policy, batch=2, seed=robots)
    with torch.no_grad():  # a step short enough for random weights' large controls
        step = min(policy.task.step / 10, 1e-3 / (1.0 + float(policy.control(state, goal).abs().max())))
        trajectory = policy.rollout(state, goal, steps=6, step=step, dynamics="robots")
    assert torch.isfinite(trajectory).all()
    epsilon = 1e-6
    for sample in trajectory:
        # the desired flow's position rows are the velocity itself (matching condition)
        assert policy.matching_error(sample, goal).max() <= 1e-6
        velocity = executed_field(policy, sample, goal)
        with torch.no_grad():
            ahead = policy.energy(sample + epsilon * velocity, goal)
            behind = policy.energy(sample - epsilon * velocity, goal)
            energy = policy.energy(sample, goal)
        rate = (ahead - behind) / (2 * epsilon)
        assert (rate <= 1e-6 * (1.0 + energy.abs())).all(), rate
        assert (energy >= 0).all()


@pytest.mark.parametrize("backbone, task, robots", GOAL_LAYOUT_CASES)
def test_rest_at_the_goal_layout(backbone, task, robots):
    """With every robot on its goal at zero velocity: U = 0, H = 0 and u = 0 (tasks with a goal layout)."""
    policy = matched_policy(backbone, task, robots, seed=robots + 1)
    _, goal = random_states(policy, batch=2, seed=robots + 1)
    with torch.no_grad():
        assert policy.energy(goal, goal).abs().max() <= 1e-12
        assert policy.control(goal, goal).abs().max() <= 1e-9


@pytest.mark.parametrize("task", list_tasks())
@pytest.mark.parametrize("backbone", list_backbones())
def test_dense_structure_and_dissipation_rate(backbone, task):
    """Dense J, R at n = 4: J = [[0, I], [−I, J_vv]] skew, R = [[0, 0], [0, R_vv]] PSD, and the
    energy's rate along the executed loop equals −vᵀ R v (finite differences)."""
    policy = matched_policy(backbone, task, 4, seed=3, j_form="general")
    state, goal = random_states(policy, batch=2, seed=3)
    interconnection, dissipation = policy.dense_operators(state, goal)
    assert torch.allclose(interconnection, -interconnection.transpose(1, 2), atol=1e-12)
    assert torch.allclose(dissipation, dissipation.transpose(1, 2), atol=1e-12)
    assert torch.linalg.eigvalsh(dissipation).min() >= -1e-10
    position = torch.arange(16).view(4, 4)[:, :2].reshape(-1)  # p rows/columns of the 16-dim state
    velocity = torch.arange(16).view(4, 4)[:, 2:].reshape(-1)
    assert dissipation[:, position].abs().max() == 0 and dissipation[:, :, position].abs().max() == 0
    coupling = interconnection[:, position][:, :, velocity]
    assert torch.equal(coupling, torch.eye(8, dtype=coupling.dtype).expand_as(coupling))
    assert interconnection[:, position][:, :, position].abs().max() == 0
    flat_velocity = state.reshape(2, -1)[:, velocity]
    expected = -torch.einsum("bi,bij,bj->b", flat_velocity, dissipation[:, velocity][:, :, velocity], flat_velocity)
    epsilon = 1e-6
    field = executed_field(policy, state, goal)
    with torch.no_grad():
        rate = (policy.energy(state + epsilon * field, goal) - policy.energy(state - epsilon * field, goal)) / (2 * epsilon)
    assert torch.allclose(rate, expected, rtol=1e-5, atol=1e-7)


@pytest.mark.parametrize("backbone", [name for name in list_backbones() if backbone_class(name).any_team_size])
def test_locality_on_the_ring(backbone):
    """u_0 depends on nothing beyond 3 hops; under the matched head not even beyond 2
    (R acts on velocities only, ∇_p U needs the neighbours' H terms)."""
    robots = 16
    policy = matched_policy(backbone, "fixed_swapping", robots, seed=7)
    state, goal = random_states(policy, batch=1, seed=7)
    ring_distance = [min(j, robots - j) for j in range(robots)]
    with torch.no_grad():
        base = policy.control(state, goal)[0, 0]
        far = [j for j in range(robots) if ring_distance[j] > 2]
        moved = state.clone()
        moved[0, far] += 5.0 * torch.randn(len(far), 4, dtype=torch.float64)
        assert (policy.control(moved, goal)[0, 0] - base).abs().max() <= 1e-12
        near = [j for j in range(robots) if ring_distance[j] == 2]
        moved = state.clone()
        moved[0, near, :2] += 1.0
        assert (policy.control(moved, goal)[0, 0] - base).abs().max() > 1e-6


@pytest.mark.parametrize("task", list_tasks())
@pytest.mark.parametrize("robots", SIZES)
@pytest.mark.parametrize("j_form", ["gyrator", "general"])
def test_three_round_deployment_equals_centralised(task, robots, j_form):
    policy = matched_policy("self_attention", task, robots, seed=robots, j_form=j_form)
    state, goal = random_states(policy, batch=1, seed=robots)
    if not create_task(task).goal_layout:  # a tighter team, so that robots have neighbours
        state[..., :2] *= 0.5 * (robots / 4) ** -0.5
    with torch.no_grad():
        centralised = policy.control(state, goal)
    distributed = DistributedTeam(policy).control(state, goal)
    assert torch.allclose(distributed, centralised, atol=1e-10)


@pytest.mark.parametrize("anchor", ["deviation", "goal_offset", "none"])
def test_anchors_hand_worked(anchor):
    """Two robots on the fixed ring with an H backbone whose encodings are all 1: H is the
    kinetic energy plus the sum of the squared quadratic features (hand-worked per anchor)."""
    task = create_task("fixed_swapping", robots=2)
    policy = lemurs.create_policy("self_attention", task, structure="matched", anchor=anchor).double()
    ones = torch.ones(25, dtype=torch.float64)

    class Constant(torch.nn.Module):
        def forward(self, tokens):
            return ones.expand(*tokens.features.shape[:2], 25)

    policy.h_encoder = Constant()
    goal = torch.tensor([[[1.0, 0.0, 0.0, 0.0], [-1.0, 0.0, 0.0, 0.0]]], dtype=torch.float64)
    state = torch.tensor([[[1.5, 0.0, 0.3, 0.4], [-1.0, 1.0, 0.0, 0.0]]], dtype=torch.float64)
    delta = 1e-3
    kinetic = 0.5 * (0.3**2 + 0.4**2)
    offset_0, offset_1 = (0.5, 0.0), (0.0, 1.0)  # p_i − p̄_i
    pair = (2.5, -1.0)  # p_0 − p_1; at the goals (2, 0)
    distance2, goal_distance2 = pair[0] ** 2 + pair[1] ** 2, 4.0
    norms = ((distance2 + delta) ** 0.125, (distance2 + delta) ** 0.5)
    goal_norms = ((goal_distance2 + delta) ** 0.125, (goal_distance2 + delta) ** 0.5)
    self_terms = sum(c**2 for c in offset_0) + sum(c**2 for c in offset_1)
    if anchor == "deviation":  # each ego: self offset², (Δp − Δp̄)², (norm − goal norm)²
        pair_term = (pair[0] - 2.0) ** 2 + (pair[1] - 0.0) ** 2 + sum((a - b) ** 2 for a, b in zip(norms, goal_norms))
        expected = kinetic + self_terms + 2 * pair_term
    elif anchor == "goal_offset":  # each ego: self offset² + the neighbour's offset²
        expected = kinetic + 2 * self_terms
    else:  # the printed tokens, and 19 potential encodings (= 1 each) on every one of the 4 tokens
        pair_term = distance2 + sum(n**2 for n in norms)
        expected = kinetic + self_terms + 2 * pair_term + 4 * 19.0
    with torch.no_grad():
        energy = policy.energy(state, goal)
    assert energy.item() == pytest.approx(expected, rel=1e-12)


def test_structure_options_are_clear_errors():
    with pytest.raises(ValueError, match="unknown head structure 'matchd'; valid choices: matched, paper"):
        lemurs.create_policy("self_attention", "fixed_swapping", structure="matchd")
    with pytest.raises(ValueError, match="unknown anchor 'goal'; valid choices: deviation, goal_offset, none"):
        lemurs.create_policy("self_attention", "fixed_swapping", anchor="goal")
    with pytest.raises(ValueError, match="needs structure 'matched'"):
        lemurs.create_policy("self_attention", "fixed_swapping", structure="paper", anchor="deviation")


TIME_VARYING = [name for name in list_tasks() if create_task(name).time_varying]
ANY_SIZE = [name for name in list_backbones() if backbone_class(name).any_team_size]


@pytest.mark.parametrize("task", TIME_VARYING)
@pytest.mark.parametrize("backbone", ANY_SIZE)
def test_pairwise_energy_is_continuous_as_an_edge_appears(backbone, task):
    """Robot 1 moved across robot 0's communication range (by 2e-7 m): with the pairwise energy
    context H changes by no more than its slope allows; the edge's own term has faded out."""
    policy = matched_policy(backbone, task, 4, seed=11, energy_context="pairwise")
    radius = policy.task.communication_range
    state, goal = random_states(policy, batch=1, seed=11)
    state[0, :, :2] = torch.tensor([[0.0, 0.0], [radius - 1e-7, 0.0], [40.0, 0.0], [80.0, 0.0]], dtype=torch.float64)
    outside = state.clone()
    outside[0, 1, 0] = radius + 1e-7
    with torch.no_grad():
        assert policy.neighbourhoods(state)[1].sum() > policy.neighbourhoods(outside)[1].sum()  # the edge is gone
        jump = (policy.energy(outside, goal) - policy.energy(state, goal)).abs().item()
    assert jump <= 1e-6


@pytest.mark.parametrize("task", TIME_VARYING)
def test_cutoff_plateau_sets_where_the_pair_terms_start_to_fade(task):
    """Slot weights of a neighbour at 0.625 and 0.9 of the range, by hand:
    c = ½(1 + cos(π (s − h)/(1 − h))) past the plateau h, 1 before it, with s the distance
    smoothed by the head's norm offset δ = 1e-3 (sqrt(d² + δ)) over the range."""
    import math

    radius = create_task(task).communication_range

    def cutoff(fraction: float, plateau: float) -> float:
        scaled = math.sqrt((fraction * radius) ** 2 + 1e-3) / radius
        return 1.0 if scaled < plateau else 0.5 * (1 + math.cos(math.pi * (scaled - plateau) / (1 - plateau)))

    expected = {plateau: [cutoff(0.625, plateau), cutoff(0.9, plateau)] for plateau in (0.5, 0.8)}
    assert expected[0.8][0] == 1.0 and expected[0.5][0] < 0.9  # inside the wider plateau only
    for plateau, weights in expected.items():
        policy = matched_policy("self_attention", task, 4, seed=3, cutoff_plateau=plateau)
        assert policy.config["cutoff_plateau"] == plateau
        state, goal = random_states(policy, batch=2, seed=3)
        for trial, fraction in enumerate((0.625, 0.9)):
            state[trial, :, :2] = torch.tensor([[0.0, 0.0], [fraction * radius, 0.0], [40.0, 0.0], [80.0, 0.0]], dtype=torch.float64)
        with torch.no_grad():
            _, energy = policy.token_sets(state, goal)
        got = energy.weight.view(2, 4, -1)[:, 0, 1]  # ego 0 of each team, slot 1: robot 1
        assert torch.allclose(got, torch.tensor(weights, dtype=got.dtype), atol=1e-9), (plateau, got)
    with pytest.raises(ValueError, match="cutoff_plateau must be a fraction of the range"):
        lemurs.create_policy("self_attention", task, cutoff_plateau=1.0)


@pytest.mark.parametrize("task", TIME_VARYING)
def test_pairwise_energy_keeps_the_guarantees_and_deploys(task):
    policy = matched_policy("self_attention", task, 12, seed=5, energy_context="pairwise")
    state, goal = random_states(policy, batch=2, seed=5)
    epsilon = 1e-6
    field = executed_field(policy, state, goal)
    with torch.no_grad():
        rate = (policy.energy(state + epsilon * field, goal) - policy.energy(state - epsilon * field, goal)) / (2 * epsilon)
    assert (rate <= 1e-6).all() and policy.matching_error(state, goal).max() <= 1e-6
    single = state[:1].clone()
    single[..., :2] *= 0.5 * (12 / 4) ** -0.5
    with torch.no_grad():
        assert torch.allclose(DistributedTeam(policy).control(single, goal[:1]), policy.control(single, goal[:1]), atol=1e-10)
    with pytest.raises(ValueError, match="energy_context 'pairwise' needs a backbone that works at any team size"):
        lemurs.create_policy("mlp", task, energy_context="pairwise")


@pytest.mark.parametrize("j_form", ["gyrator", "general"])
def test_damping_floor_adds_to_the_velocity_damping(j_form):
    """R with a floor c equals R without it plus c on the velocity diagonal (dense), stays PSD,
    and the three-round deployment still equals the centralised u."""
    plain = matched_policy("self_attention", "time_varying_swapping", 4, seed=9, j_form=j_form)
    floored = matched_policy("self_attention", "time_varying_swapping", 4, seed=9, j_form=j_form, damping_floor=0.7)
    state, goal = random_states(plain, batch=1, seed=9)
    _, without = plain.dense_operators(state, goal)
    _, with_floor = floored.dense_operators(state, goal)
    velocity = torch.arange(16).view(4, 4)[:, 2:].reshape(-1)
    expected = without.clone()
    expected[:, velocity, velocity] += 0.7
    assert torch.allclose(with_floor, expected, atol=1e-12)
    assert torch.linalg.eigvalsh(with_floor).min() >= -1e-10
    with torch.no_grad():
        assert torch.allclose(DistributedTeam(floored).control(state, goal), floored.control(state, goal), atol=1e-10)
    with pytest.raises(ValueError, match="damping_floor must be ≥ 0 and needs structure 'matched'"):
        lemurs.create_policy("self_attention", "fixed_swapping", structure="paper", damping_floor=0.5)


@pytest.mark.parametrize("task", list_tasks())
def test_own_gains_add_the_experts_own_terms(task):
    """With ``own_gains`` and the same backbone weights, u gains exactly ``−k (p − p̄) − c v``
    and H gains ``½ k Σ‖p − p̄‖²`` (k, c set by hand); R stays PSD, the deployment still equals
    the centralised u, and the executed dH/dt (finite differences) stays ≤ 0."""
    plain = matched_policy("self_attention", task, 4, seed=5)
    gained = lemurs.create_policy("self_attention", task, robots=4, structure="matched", own_gains=True).double()
    missing, unexpected = gained.load_state_dict(plain.state_dict(), strict=False)
    assert sorted(missing) == ["own_damping_raw", "own_stiffness_raw"] and not unexpected
    stiffness, damping = 0.8, 1.3
    with torch.no_grad():  # softplus⁻¹
        gained.own_stiffness_raw.fill_(torch.tensor(stiffness).expm1().log().item())
        gained.own_damping_raw.fill_(torch.tensor(damping).expm1().log().item())
    state, goal = random_states(plain, batch=2, seed=5)
    offset, velocity = state[..., :2] - goal[..., :2], state[..., 2:]
    with torch.no_grad():
        difference = gained.control(state, goal) - plain.control(state, goal)
        assert torch.allclose(difference, -stiffness * offset - damping * velocity, atol=1e-9)
        energy_gain = gained.energy(state, goal) - plain.energy(state, goal)
        assert torch.allclose(energy_gain, 0.5 * stiffness * offset.pow(2).sum((1, 2)), atol=1e-9)
        single = state[:1]
        assert torch.allclose(DistributedTeam(gained).control(single, goal[:1]), gained.control(single, goal[:1]), atol=1e-10)
        field = executed_field(gained, state, goal)
        epsilon = 1e-6
        rate = (gained.energy(state + epsilon * field, goal) - gained.energy(state - epsilon * field, goal)) / (2 * epsilon)
    assert (rate <= 1e-5).all()
    _, dissipation = gained.dense_operators(state[:1], goal[:1])
    assert torch.linalg.eigvalsh(dissipation).min() >= -1e-10
    with pytest.raises(ValueError, match="own_gains needs structure 'matched'"):
        lemurs.create_policy("self_attention", task, structure="paper", own_gains=True)
