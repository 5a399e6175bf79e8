"""Properties of the paper's port-Hamiltonian head (``structure="paper"``, method §3), for every
registered backbone and task (the matched structure of method §3.1: ``tests/test_matched.py``).

A backbone or task registered later is picked up here automatically (method §3: J skew, R PSD,
H ≥ 0, passivity, locality, permutation equivariance, any team size, finite gradients).
The structural guarantees run for every backbone at its own team size; the properties that
need one set of weights across team sizes (equivariance, any team size) run for the backbones
that support it. References are built here, independently of the head's pairwise operators:
dense J and R assembled block by block from the encodings as method §3 writes them, and ∇H from
central differences of ``policy.energy``.
"""

from __future__ import annotations

import pytest
import torch

import lemurs
from lemurs.backbones import backbone_class, list_backbones
from lemurs.head import PortHamiltonianPolicy
from lemurs.neighbourhood import expand_hops
from lemurs.tasks.graphs import padded_neighbourhoods
from lemurs.tasks import list_tasks

ALL = list_backbones()
ANY_SIZE = [name for name in ALL if backbone_class(name).any_team_size]
TASKS = list_tasks()
TIME_VARYING = [name for name in TASKS if lemurs.create_task(name).time_varying]


def paper_policy(*args, **options) -> PortHamiltonianPolicy:
    """``lemurs.create_policy`` with the paper's head."""
    return lemurs.create_policy(*args, structure="paper", **options)


def randomise(policy: PortHamiltonianPolicy, seed: int) -> PortHamiltonianPolicy:
    """Random weights, well away from the initialisation (the guarantees hold for any weights)."""
    generator = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for parameter in policy.parameters():
            parameter.copy_(torch.rand(parameter.shape, generator=generator) * 2.0 - 1.0)
    return policy


def random_state(task, batch: int, seed: int, spread: float = 1.0):
    generator = torch.Generator().manual_seed(seed)
    state, goal = task.sample_initial(batch, generator)
    state = state + spread * torch.randn(state.shape, generator=generator)
    return state, goal


def test_self_attention_parameter_counts():
    policy = paper_policy("self_attention", "fixed_swapping", robots=4)
    counts = [sum(p.numel() for p in m.parameters()) for m in (policy.r_encoder, policy.j_encoder, policy.h_encoder)]
    assert counts == [736, 616, 856]
    assert policy.num_parameters() == 2208
    assert paper_policy("lemurs", "flocking").num_parameters() == 2208  # alias


GYRATOR = torch.tensor([[0.0, 0, 1, 0], [0, 0, 0, 1], [-1, 0, 0, 0], [0, -1, 0, 0]], dtype=torch.float64)
def reference_operators(policy: PortHamiltonianPolicy, state, goal):
    """Dense J and R, ``[B, 4n, 4n]`` in float64, assembled block by block from the encodings as method §3 writes them.

    R: each (ego e, member m) token gives Z = B Bᵀ (B its 16 R encodings as a 4×4 matrix); the self token adds
    Z to [R]_ee, a neighbour token adds the edge Laplacian [[Z, −Z], [−Z, Z]] on robots (e, m).
    J: gyrator [J]_ee = z_e [[0, I], [−I, 0]] (z_e the self token's scalar); general [J]_em += Z^J_em and
    [J]_me −= (Z^J_em)ᵀ. Independent of the head's pairwise operators, which never form the matrices.
    """
    with torch.no_grad():
        tokens, _ = policy.tokens(state, goal)
        r_encoding = policy.r_encoder(tokens).double()
        j_encoding = policy.j_encoder(tokens).double()
    egos = tokens.num_egos
    interconnection = torch.zeros(4 * egos, 4 * egos, dtype=torch.float64)
    dissipation = torch.zeros(4 * egos, 4 * egos, dtype=torch.float64)

    def block(a: int, b: int):
        return slice(4 * a, 4 * a + 4), slice(4 * b, 4 * b + 4)

    for ego in range(egos):
        for slot in range(tokens.num_slots):
            if not tokens.mask[ego, slot]:
                continue
            member = int(tokens.member[ego, slot])
            factor = r_encoding[ego, slot].view(4, 4)
            weight = factor @ factor.T
            dissipation[block(ego, ego)] += weight
            if slot > 0:
                dissipation[block(member, member)] += weight
                dissipation[block(ego, member)] -= weight
                dissipation[block(member, ego)] -= weight
            if policy.j_form == "general":
                pair = j_encoding[ego, slot].view(4, 4)
                interconnection[block(ego, member)] += pair
                interconnection[block(member, ego)] -= pair.T
        if policy.j_form == "gyrator":
            interconnection[block(ego, ego)] = j_encoding[ego, 0, 0] * GYRATOR
    batch, size = state.shape[0], 4 * state.shape[1]
    teams = range(batch)
    return (
        torch.stack([interconnection[b * size:(b + 1) * size, b * size:(b + 1) * size] for b in teams]),
        torch.stack([dissipation[b * size:(b + 1) * size, b * size:(b + 1) * size] for b in teams]),
    )


def finite_difference_gradient(policy: PortHamiltonianPolicy, state, goal, epsilon: float = 1e-6):
    """∇H by central differences of ``policy.energy`` (one batched call), ``[B, n, 4]``; use float64."""
    batch, robots, _ = state.shape
    shifts = torch.eye(4 * robots, dtype=state.dtype).view(4 * robots, 1, robots, 4) * epsilon
    plus = (state.unsqueeze(0) + shifts).reshape(-1, robots, 4)
    minus = (state.unsqueeze(0) - shifts).reshape(-1, robots, 4)
    goals = goal.unsqueeze(0).expand(4 * robots, -1, -1, -1).reshape(-1, robots, 4)
    with torch.no_grad():
        difference = (policy.energy(plus, goals) - policy.energy(minus, goals)) / (2 * epsilon)
    return difference.view(4 * robots, batch).T.reshape(batch, robots, 4)


@pytest.mark.parametrize("backbone", ALL)
@pytest.mark.parametrize("task_name", TASKS)
@pytest.mark.parametrize("j_form", ["gyrator", "general"])
def test_structure_skew_psd_energy_passivity(backbone, task_name, j_form):
    """Every backbone, at its own team size: fixed-size backbones are built for each n checked."""
    for robots in (4, 12):
        policy = randomise(paper_policy(backbone, task_name, robots=robots, j_form=j_form), seed=robots)
        state, goal = random_state(policy.task, batch=3, seed=robots)
        interconnection, dissipation = policy.dense_operators(state, goal)
        reference_j, reference_r = reference_operators(policy, state, goal)
        scale = reference_r.abs().amax(dim=(1, 2)).clamp(min=1.0)
        # the head's operators are the matrices method §3 defines
        assert torch.allclose(interconnection.double(), reference_j, atol=1e-5 * float(scale.max()))
        assert torch.allclose(dissipation.double(), reference_r, atol=1e-5 * float(scale.max()))
        # J skew, R symmetric PSD (eigenvalues of the dense matrix), for these arbitrary weights
        assert torch.allclose(interconnection, -interconnection.transpose(1, 2), atol=1e-6)
        assert torch.allclose(dissipation, dissipation.transpose(1, 2), atol=1e-5 * float(scale.max()))
        eigenvalues = torch.linalg.eigvalsh(dissipation.double())
        assert (eigenvalues.min(dim=1).values / scale >= -1e-6).all()
        assert (eigenvalues.max(dim=1).values > 0).all()  # R is not trivially zero
        with torch.no_grad():
            evaluation = policy.evaluate(state, goal)
        assert (evaluation.energy >= 0).all() and (evaluation.energy > 0).any()
        # the flow is (J − R)∇H with the dense reference matrices
        gradient = evaluation.gradient.double().reshape(3, -1, 1)
        dense_flow = ((reference_j - reference_r) @ gradient).view_as(evaluation.flow)
        flow_scale = float(dense_flow.abs().max().clamp(min=1.0))
        assert torch.allclose(evaluation.flow.double(), dense_flow, atol=1e-5 * flow_scale)
        # passivity: ∇Hᵀ (J − R) ∇H = −∇Hᵀ R ∇H ≤ 0 along the desired flow
        power = (evaluation.gradient * evaluation.flow).flatten(1).sum(1)
        assert (power <= 1e-6 * evaluation.gradient.flatten(1).pow(2).sum(1).clamp(min=1)).all()
        dissipated = (gradient.transpose(1, 2) @ reference_r @ gradient).flatten()
        assert torch.allclose(power.double(), -dissipated, rtol=1e-4, atol=1e-6 * float(dissipated.abs().max().clamp(min=1)))


@pytest.mark.parametrize(
    "backbone, task_name", [(backbone, task_name) for backbone in ALL for task_name in TASKS]
)
def test_gradient_is_the_derivative_of_the_energy(backbone, task_name):
    """The ∇H the head uses equals central differences of H (float64), every backbone at its own size."""
    robots = 6
    policy = randomise(paper_policy(backbone, task_name, robots=robots), seed=21).double()
    state, goal = random_state(policy.task, batch=2, seed=21)
    state, goal = state.double(), goal.double()
    with torch.no_grad():
        gradient = policy.evaluate(state, goal).gradient
    reference = finite_difference_gradient(policy, state, goal)
    assert torch.allclose(gradient, reference, rtol=1e-5, atol=1e-6 * float(reference.abs().max()))


def test_block_sparsity_follows_the_graph():
    policy = randomise(paper_policy("self_attention", "fixed_swapping", robots=8, j_form="general"), 3)
    state, goal = random_state(policy.task, 1, 0)
    interconnection, dissipation = policy.dense_operators(state, goal)
    blocks_r = dissipation[0].view(8, 4, 8, 4).abs().sum((1, 3))
    blocks_j = interconnection[0].view(8, 4, 8, 4).abs().sum((1, 3))
    ring = torch.zeros(8, 8, dtype=torch.bool)
    for i in range(8):
        ring[i, [i, (i + 1) % 8, (i - 1) % 8]] = True
    assert (blocks_r[~ring] == 0).all() and (blocks_j[~ring] == 0).all()
    assert (blocks_r[ring] > 0).all()


@pytest.mark.parametrize("backbone", ALL)
@pytest.mark.parametrize("hops", [1, 2])
def test_locality_fixed_ring(backbone, hops):
    """u_0 depends only on robots within 3k hops of robot 0 on the ring (fixed-size backbones built for 16)."""
    robots = 16
    policy = randomise(paper_policy(backbone, "fixed_swapping", robots=robots, hops=hops), seed=hops)
    state, goal = random_state(policy.task, 1, 1)
    with torch.no_grad():
        base = policy.control(state, goal)[0, 0]
        reach = 3 * hops
        ring_distance = lambda j: min(j, robots - j)  # noqa: E731
        far = [j for j in range(robots) if ring_distance(j) > reach]
        near = [j for j in range(1, robots) if ring_distance(j) == reach]
        moved = state.clone()
        moved[0, far] += torch.randn(len(far), 4) * 5.0
        assert (policy.control(moved, goal)[0, 0] - base).abs().max() <= 1e-7
        # and it does depend on the robots exactly 3k hops away (the test can fail)
        moved = state.clone()
        moved[0, near] += torch.randn(len(near), 4)
        assert (policy.control(moved, goal)[0, 0] - base).abs().max() > 1e-6


@pytest.mark.parametrize("backbone", ALL)
@pytest.mark.parametrize("task_name", TIME_VARYING)
def test_locality_time_varying(backbone, task_name):
    """A robot far from robot 0's neighbourhood can move anywhere far without changing u_0."""
    policy = randomise(paper_policy(backbone, task_name, robots=12), seed=5)
    generator = torch.Generator().manual_seed(0)
    positions = torch.rand(1, 12, 2, generator=generator) * 40.0  # sparse: mostly isolated robots
    positions[0, 0] = torch.tensor([0.0, 0.0])
    positions[0, 1] = torch.tensor([0.5, 0.0])  # one neighbour of robot 0
    positions[0, 2:, 0] += 10.0
    state = torch.cat([positions, torch.randn(1, 12, 2, generator=generator)], dim=-1)
    goal = torch.zeros_like(state)
    with torch.no_grad():
        base = policy.control(state, goal)[0, 0]
        moved = state.clone()
        moved[0, 5, :2] += torch.tensor([30.0, -7.0])
        moved[0, 5, 2:] += 3.0
        assert (policy.control(moved, goal)[0, 0] - base).abs().max() <= 1e-7
        moved = state.clone()
        moved[0, 1, 2:] += 1.0  # the neighbour's velocity matters
        assert (policy.control(moved, goal)[0, 0] - base).abs().max() > 1e-6


@pytest.mark.parametrize("backbone", ANY_SIZE)
@pytest.mark.parametrize("task_name", TASKS)
def test_permutation_equivariance(backbone, task_name):
    robots = 8
    policy = randomise(paper_policy(backbone, task_name, robots=robots), seed=11)
    state, goal = random_state(policy.task, 2, 3)
    if task_name == "fixed_swapping":  # relabellings that keep the ring: rotation and reflection
        permutations = [torch.roll(torch.arange(robots), 3), torch.flip(torch.arange(robots), [0])]
    else:
        permutations = [torch.randperm(robots, generator=torch.Generator().manual_seed(0))]
    with torch.no_grad():
        control = policy.control(state, goal)
        for permutation in permutations:
            permuted = policy.control(state[:, permutation], goal[:, permutation])
            assert torch.allclose(permuted, control[:, permutation], rtol=1e-4, atol=1e-5)


@pytest.mark.parametrize("backbone", ANY_SIZE)
def test_same_weights_any_team_size_and_finite_gradients(backbone):
    policy = paper_policy(backbone, "time_varying_swapping", robots=4)
    for robots in (4, 12, 64):
        task = policy.task_for(robots)
        state, goal = task.sample_initial(2, torch.Generator().manual_seed(robots))
        trajectory = policy.rollout(state, goal, steps=3)
        assert trajectory.shape == (4, 2, robots, 4)
        loss = trajectory.pow(2).mean()
        policy.zero_grad()
        loss.backward()
        for name, parameter in policy.named_parameters():
            assert parameter.grad is not None, f"{name} gets no gradient"
            assert torch.isfinite(parameter.grad).all() and parameter.grad.abs().sum() > 0, name


def test_two_hop_neighbourhoods_match_graph_powers():
    task = lemurs.create_task("time_varying_swapping", robots=12)
    state, _ = random_state(task, 2, 7, spread=2.0)
    graph = task.graph(state)
    member, mask, weight = padded_neighbourhoods(graph)
    member2, mask2, _ = expand_hops(member, mask, weight, 2)
    nodes = graph.num_nodes
    adjacency = torch.zeros(nodes, nodes)
    adjacency[graph.edge_index[1], graph.edge_index[0]] = 1.0
    reach = (adjacency @ adjacency) > 0
    found = torch.zeros(nodes, nodes, dtype=torch.bool)
    rows = torch.arange(nodes)[:, None].expand_as(member2)
    found[rows[mask2], member2[mask2]] = True
    assert torch.equal(found, reach)
    assert torch.equal(member2[:, 0], torch.arange(nodes))  # self first
    assert mask2.sum() == reach.sum()  # no duplicates


def test_rollout_is_euler_of_the_robot_dynamics_and_policy():
    policy = randomise(paper_policy("self_attention", "fixed_swapping", robots=4), 2)
    state, goal = random_state(policy.task, 2, 0)
    with torch.no_grad():
        trajectory = policy.rollout(state, goal, steps=5)
        x = state
        for step in range(5):
            u = policy.control(x, goal)
            x = x + policy.task.step * torch.cat([x[..., 2:], u], dim=-1)
            assert torch.allclose(trajectory[step + 1], x, atol=1e-5)


@pytest.mark.parametrize("task_name", list_tasks())
def test_euler_rollout_is_torchdiffeqs_euler(task_name):
    """The head's Euler loop gives torchdiffeq's ``euler`` on the same grid: the same states
    bit for bit, and the same parameter and start-state gradients."""
    from torchdiffeq import odeint

    from lemurs.vector_field import ClosedLoop

    policy = randomise(paper_policy("self_attention", task_name, robots=6), 3).double()
    state, goal = random_state(policy.task, 2, 1)
    state, goal = state.double().requires_grad_(True), goal.double()
    times = torch.arange(7, dtype=state.dtype) * policy.task.step
    ours = policy.rollout(state, goal, steps=6)
    theirs = odeint(ClosedLoop(policy, goal), state, times, method="euler")
    assert torch.equal(ours, theirs)
    inputs = [state, *policy.parameters()]
    probe = torch.randn_like(ours)
    mine = torch.autograd.grad((ours * probe).sum(), inputs, allow_unused=True)
    expected = torch.autograd.grad((theirs * probe).sum(), inputs, allow_unused=True)
    for a, b in zip(mine, expected):
        assert (a is None) == (b is None)
        if b is not None:
            torch.testing.assert_close(a, b, rtol=1e-10, atol=1e-13)


@pytest.mark.parametrize("backbone", ALL)
def test_desired_flow_dynamics_and_matching_error(backbone):
    """Executed and desired fields, and the matching residual ‖[(J − R)∇H]_p − v‖ from dense J, R and a finite-difference ∇H."""
    robots_policy = randomise(paper_policy(backbone, "fixed_swapping", robots=4), 4).double()
    desired_policy = paper_policy(backbone, "fixed_swapping", robots=4, dynamics="desired").double()
    desired_policy.load_state_dict(robots_policy.state_dict())
    state, goal = random_state(robots_policy.task, 2, 1)
    state, goal = state.double(), goal.double()
    interconnection, dissipation = reference_operators(robots_policy, state, goal)
    gradient = finite_difference_gradient(robots_policy, state, goal).reshape(2, -1, 1)
    reference_flow = ((interconnection - dissipation) @ gradient).view(2, 4, 4)
    tolerance = 1e-6 * float(reference_flow.abs().max().clamp(min=1.0))
    with torch.no_grad():
        desired = desired_policy.vector_field(state, goal)
        executed = robots_policy.vector_field(state, goal)
        mismatch = robots_policy.matching_error(state, goal)
    assert torch.allclose(desired, reference_flow, atol=tolerance)
    assert torch.allclose(executed[..., 2:], reference_flow[..., 2:], atol=tolerance)  # v̇ = u
    assert torch.equal(executed[..., :2], state[..., 2:])  # ṗ = v
    residual = torch.stack([
        torch.stack([torch.dist(reference_flow[b, i, :2], state[b, i, 2:]) for i in range(4)]) for b in range(2)
    ])
    assert mismatch.shape == (2, 4)
    assert torch.allclose(mismatch, residual, atol=tolerance)
    assert (residual > 1e-3).all()  # random weights do not satisfy the matching condition


def test_matching_error_hand_example():
    """A policy with zero weights has H = 0, so (J − R)∇H = 0 and the residual is ‖v‖: (3, 4) → 5, (0, 0) → 0."""
    policy = paper_policy("self_attention", "fixed_swapping", robots=2)
    with torch.no_grad():
        for parameter in policy.parameters():
            parameter.zero_()
    state = torch.tensor([[[3.0, -1.5, 3.0, 4.0], [-3.0, 1.5, 0.0, 0.0]]])
    goal = torch.tensor([[[-3.0, 1.5, 0.0, 0.0], [3.0, -1.5, 0.0, 0.0]]])
    with torch.no_grad():
        assert policy.matching_error(state, goal).tolist() == [[5.0, 0.0]]
        assert policy.energy(state, goal).tolist() == [0.0]


def test_energy_decreases_along_the_desired_flow():
    policy = randomise(paper_policy("self_attention", "flocking", robots=6, dynamics="desired"), 9)
    state, goal = random_state(policy.task, 2, 2)
    with torch.no_grad():
        trajectory = policy.rollout(state, goal, steps=40, step=1e-3, solver="rk4")
        energy = torch.stack([policy.energy(x, goal) for x in trajectory])
    assert (energy[1:] <= energy[:-1] + 1e-4 * energy[:-1].abs()).all()
    assert (energy[-1] < energy[0]).all()  # and it does dissipate


@pytest.mark.parametrize(
    "backbone, task_name", [(backbone, task_name) for backbone in ALL for task_name in TASKS]
)
def test_energy_rate_along_the_desired_flow_is_minus_the_dissipation(backbone, task_name):
    """dH/dt along f = (J − R)∇H, as a central difference of H in time, equals −∇Hᵀ R ∇H ≤ 0 (float64).

    No integration: random weights make the flow too stiff for a fixed-step rollout, and the
    difference (H(x + h f) − H(x − h f)) / 2h is the time derivative of H itself.
    """
    robots = 6
    policy = randomise(paper_policy(backbone, task_name, robots=robots), seed=33).double()
    state, goal = random_state(policy.task, batch=3, seed=33)
    state, goal = state.double(), goal.double()
    with torch.no_grad():
        evaluation = policy.evaluate(state, goal)
    flow = evaluation.flow
    step = 1e-6 / float(flow.abs().max().clamp(min=1.0))
    with torch.no_grad():
        rate = (policy.energy(state + step * flow, goal) - policy.energy(state - step * flow, goal)) / (2 * step)
    _, dissipation = reference_operators(policy, state, goal)
    gradient = evaluation.gradient.reshape(3, -1, 1)
    dissipated = (gradient.transpose(1, 2) @ dissipation @ gradient).flatten()
    assert (dissipated > 0).all()
    assert torch.allclose(rate, -dissipated, rtol=1e-4, atol=1e-8 * float(dissipated.max()))


@pytest.mark.parametrize("solver", ["midpoint", "rk4", "dopri5"])
def test_other_solvers_run(solver):
    policy = paper_policy("self_attention", "fixed_swapping", robots=4, solver=solver)
    state, goal = policy.task.sample_initial(2, torch.Generator().manual_seed(0))
    trajectory = policy.rollout(state, goal, steps=3)
    assert trajectory.shape == (4, 2, 4, 4) and torch.isfinite(trajectory).all()
    trajectory.pow(2).mean().backward()


def test_adjoint_gradients_match_backpropagation():
    torch.manual_seed(0)
    direct = paper_policy("self_attention", "fixed_swapping", robots=4, solver="rk4")
    adjoint = paper_policy("self_attention", "fixed_swapping", robots=4, solver="rk4", adjoint=True)
    adjoint.load_state_dict(direct.state_dict())
    state, goal = direct.task.sample_initial(3, torch.Generator().manual_seed(1))
    gradients = []
    for policy in (direct, adjoint):
        loss = policy.rollout(state, goal, steps=4).pow(2).mean()
        grads = torch.autograd.grad(loss, list(policy.parameters()))
        gradients.append(torch.cat([g.flatten() for g in grads]))
    cosine = torch.nn.functional.cosine_similarity(gradients[0], gradients[1], dim=0)
    assert cosine > 0.999
    assert torch.allclose(gradients[0], gradients[1], rtol=0.05, atol=1e-4 * float(gradients[0].abs().max()))


def test_no_grad_and_inference_mode():
    policy = paper_policy("self_attention", "time_varying_swapping", robots=4)
    state, goal = policy.task.sample_initial(2)
    with torch.no_grad():
        trajectory = policy.rollout(state, goal, steps=3)
    assert not trajectory.requires_grad
    with torch.inference_mode(), pytest.raises(RuntimeError, match="inference_mode"):
        policy.control(state, goal)


def test_bad_options_are_clear_errors():
    with pytest.raises(KeyError, match="valid backbones: .*self_attention"):
        paper_policy("transformerz", "fixed_swapping")
    with pytest.raises(KeyError, match="valid tasks: .*flocking"):
        paper_policy("self_attention", "swap")
    with pytest.raises(ValueError, match="valid choices: gyrator, general"):
        paper_policy("self_attention", "fixed_swapping", j_form="full")
    with pytest.raises(ValueError, match="valid choices: euler"):
        paper_policy("self_attention", "fixed_swapping", solver="heun3")
    with pytest.raises(ValueError, match="valid choices: robots, desired"):
        paper_policy("self_attention", "fixed_swapping", dynamics="open")
    policy = paper_policy("self_attention", "fixed_swapping")
    with pytest.raises(ValueError, match=r"\[batch, robots, 4\]"):
        policy.control(torch.zeros(2, 4, 3), torch.zeros(2, 4, 3))


def test_config_rebuilds_the_policy():
    policy = paper_policy("self_attention", "flocking", robots=6, j_form="general", hops=2)
    rebuilt = lemurs.create_policy(**policy.config)
    rebuilt.load_state_dict(policy.state_dict())
    state, goal = policy.task.sample_initial(2, torch.Generator().manual_seed(0))
    with torch.no_grad():
        assert torch.equal(rebuilt.control(state, goal), policy.control(state, goal))
