"""Tasks (method §1, §2): layouts, graphs, experts against hand-computed values, metrics, errors.

Hand numbers were worked out independently with ``math`` from the spec's formulas (the
derivation is in the comments); none comes from the code under test.
"""

from __future__ import annotations

import math
import re

import pytest
import torch

from lemurs.registry import UnknownNameError
from lemurs.tasks import Task, create_task, list_tasks
from lemurs.tasks import distances, graphs
from lemurs.tasks.base import robot_dynamics
from lemurs.tasks.graphs import (
    Graph,
    disk_graph,
    disk_neighbourhoods,
    disk_neighbourhoods_in_slots,
    disk_pairs,
    padded_neighbourhoods,
    ring_graph,
)
from lemurs.tasks.distances import demonstration_metrics, min_inter_robot_distance

TASKS = list_tasks()  # a task registered later is picked up by every task-parametrised test
PAPER_TASKS = {"fixed_swapping", "time_varying_swapping", "flocking"}
SWAPPING = ["fixed_swapping", "time_varying_swapping"]
TIME_VARYING = [name for name in TASKS if create_task(name).time_varying]


def team(positions, velocities=None):
    """One team ``[1, n, 4]`` from lists of (x, y)."""
    position = torch.tensor(positions, dtype=torch.float32)
    velocity = torch.zeros_like(position) if velocities is None else torch.tensor(velocities, dtype=torch.float32)
    return torch.cat([position, velocity], -1)[None]


def goals(positions):
    position = torch.tensor(positions, dtype=torch.float32)
    return torch.cat([position, torch.zeros_like(position)], -1)[None]


def edges(graph: Graph) -> list[tuple[int, int]]:
    return [tuple(pair) for pair in graph.edge_index.t().tolist()]


# ---------------------------------------------------------------------------------------
# Registry, options, errors
# ---------------------------------------------------------------------------------------


def test_registered_tasks_and_attributes():
    assert PAPER_TASKS <= set(list_tasks())
    assert list_tasks() == sorted(set(list_tasks()))
    for name in TASKS:
        task = create_task(name)
        assert isinstance(task, Task)
        assert task.name == name
        assert (task.num_robots, task.step, task.samples, task.variant) == (4, 0.04, 250, "release")
        assert (task.state_dim, task.control_dim) == (4, 2)
    assert create_task("fixed_swapping").time_varying is False
    assert create_task("time_varying_swapping").time_varying is True
    assert create_task("flocking").time_varying is True


@pytest.mark.parametrize("name", TASKS)
def test_config_round_trip_and_with_robots(name):
    task = create_task(name, robots=6, variant="paper", step=0.02, samples=100)
    config = task.config
    given = {"name": name, "robots": 6, "variant": "paper", "step": 0.02, "samples": 100}
    assert {key: config[key] for key in given} == given  # a task may add options of its own
    rebuilt = create_task(**config)
    assert type(rebuilt) is type(task) and rebuilt.config == config
    bigger = task.with_robots(12)
    assert bigger.config == {**config, "robots": 12}
    assert task.num_robots == 6  # unchanged


@pytest.mark.parametrize("name", SWAPPING)
def test_odd_team_rejected_for_swapping(name):
    with pytest.raises(ValueError, match="even"):
        create_task(name, robots=5)


@pytest.mark.parametrize("name", TASKS)
@pytest.mark.parametrize(
    "options, message",
    [
        ({"robots": 1}, "at least 2"),
        ({"robots": 0}, "at least 2"),
        ({"step": 0.0}, "step must be a positive"),
        ({"step": -0.04}, "step must be a positive"),
        ({"samples": 0}, "samples must be a positive"),
        ({"variant": "fancy"}, "unknown variant 'fancy'; valid variants: release, paper"),
    ],
)
def test_bad_options_raise_clear_errors(name, options, message):
    with pytest.raises(ValueError, match=message):
        create_task(name, **options)


def test_flocking_accepts_odd_teams_and_both_variants_agree():
    state = team([(0, 0), (0.9, 0), (0.2, 0.7)], [(0.1, 0), (-0.1, 0.2), (0, 0)])
    goal = torch.zeros_like(state)
    release = create_task("flocking", robots=3, variant="release").expert_control(state, goal)
    paper = create_task("flocking", robots=3, variant="paper").expert_control(state, goal)
    assert torch.equal(release, paper)


def test_unknown_task_lists_valid_names():
    with pytest.raises(UnknownNameError, match="valid tasks: " + re.escape(", ".join(list_tasks())) + "$"):
        create_task("swap")


# ---------------------------------------------------------------------------------------
# Robot model (method §1)
# ---------------------------------------------------------------------------------------


def test_double_integrator_and_port_hamiltonian_matrices():
    task = create_task("fixed_swapping")
    state = torch.tensor([[[1.0, 2.0, 3.0, 4.0], [0.0, -1.0, 0.5, -0.5]]])
    control = torch.tensor([[[7.0, 8.0], [-2.0, 1.0]]])
    assert torch.equal(robot_dynamics(state, control), torch.tensor([[[3.0, 4.0, 7.0, 8.0], [0.5, -0.5, -2.0, 1.0]]]))
    assert torch.equal(task.robot_dynamics(state, control), robot_dynamics(state, control))
    # H_s = ½‖v‖² summed over robots: ½(9 + 16) + ½(0.25 + 0.25) = 12.75
    assert task.H_s(state).tolist() == [12.75]
    J = torch.tensor([[0, 0, 1, 0], [0, 0, 0, 1], [-1, 0, 0, 0], [0, -1, 0, 0]], dtype=torch.float32)
    assert torch.equal(task.J_s, J)
    assert torch.equal(task.R_s, torch.zeros(4, 4))
    assert torch.equal(task.F_s, torch.tensor([[0, 0], [0, 0], [1, 0], [0, 1]], dtype=torch.float32))
    # ẋ = (J_s − R_s)∇H_s + F_s u is the double integrator, ∇H_s = [0, 0, v]
    gradient = torch.tensor([0.0, 0.0, 3.0, 4.0])
    assert torch.equal((task.J_s - task.R_s) @ gradient + task.F_s @ torch.tensor([7.0, 8.0]), torch.tensor([3.0, 4.0, 7.0, 8.0]))


# ---------------------------------------------------------------------------------------
# Start / goal layout (method §2.1)
# ---------------------------------------------------------------------------------------


def expected_slots(n):
    """Right column bottom → top (robots 0 … n/2 − 1), left column top → bottom, 3 m apart."""
    half = n // 2
    heights = [-1.5 * (half - 1) + 3.0 * k for k in range(half)]
    return [(3.0, y) for y in heights] + [(-3.0, y) for y in reversed(heights)]


@pytest.mark.parametrize("name", SWAPPING)
@pytest.mark.parametrize("n", [4, 8, 12, 64])
def test_swapping_layout(name, n):
    task = create_task(name, robots=n)
    state, goal = task.sample_initial(300, torch.Generator().manual_seed(n))
    assert state.shape == goal.shape == (300, n, 4) and state.dtype == goal.dtype == torch.float32
    slots = torch.tensor(expected_slots(n))
    start_noise = state[..., :2] - slots
    # the goal is the diagonally opposite slot: (±3, y) → (∓3, −y)
    goal_noise = goal[..., :2] - (-slots)
    for noise in (start_noise, goal_noise):
        assert noise.min() >= 0.0 and noise.max() < 1.0  # U[0, 1) on every coordinate
        assert abs(noise.mean().item() - 0.5) < 0.05
    assert torch.all(state[..., 2:] == 0) and torch.all(goal[..., 2:] == 0)
    # noise independent between start and goal and between coordinates
    assert abs(torch.corrcoef(torch.stack([start_noise.flatten(), goal_noise.flatten()]))[0, 1]) < 0.05
    # the goal of robot i is the start slot of robot (i + n/2) mod n
    assert torch.equal(-slots, slots.roll(-(n // 2), 0))
    # ring order runs around the columns: neighbours 3 m apart, two 6 m jumps between columns
    gaps = (slots - slots.roll(-1, 0)).norm(dim=-1)
    assert sorted(gaps.tolist()) == [3.0] * (n - 2) + [6.0, 6.0]
    if n == 4:
        assert slots.tolist() == [[3.0, -1.5], [3.0, 1.5], [-3.0, 1.5], [-3.0, -1.5]]


def test_flocking_starts():
    task = create_task("flocking", robots=16)
    state, goal = task.sample_initial(500, torch.Generator().manual_seed(0))
    assert state.shape == (500, 16, 4)
    assert state[..., :2].min() >= 0.0 and state[..., :2].max() < 4.0
    assert abs(state[..., :2].mean().item() - 2.0) < 0.05
    assert torch.all(state[..., 2:] == 0) and torch.all(goal == 0)
    evaluation, evaluation_goal = task.sample_evaluation_initial(500, torch.Generator().manual_seed(0))
    assert abs(evaluation[..., :2].mean().item()) < 0.02
    assert abs(evaluation[..., :2].std().item() - 0.5) < 0.02
    assert evaluation[..., :2].min() < 0.0  # Gaussian, not the training square
    assert torch.all(evaluation[..., 2:] == 0) and torch.all(evaluation_goal == 0)


def test_flocking_density_spread_keeps_the_four_robot_density():
    generator = torch.Generator().manual_seed(0)
    release = create_task("flocking", robots=64)
    assert release.config["evaluation_spread"] == "release"
    state, _ = release.sample_evaluation_initial(100, generator)
    assert abs(state[..., :2].std().item() - 0.5) < 0.02  # the release's starts do not grow with n
    density = create_task("flocking", robots=64, evaluation_spread="density")
    state, goal = density.sample_evaluation_initial(100, generator)
    assert abs(state[..., :2].std().item() - 2.0) < 0.05  # 0.5 * sqrt(64 / 4)
    assert torch.all(state[..., 2:] == 0) and torch.all(goal == 0)
    # about 4 / (2π σ²) robots per m² at the centre for every n: σ² = n / 16
    assert density.with_robots(1024).evaluation_start_std == pytest.approx(8.0)
    assert density.with_robots(4).evaluation_start_std == pytest.approx(0.5)
    assert create_task(**density.config).evaluation_spread == "density"
    training, _ = density.sample_initial(10, torch.Generator().manual_seed(1))
    reference, _ = release.sample_initial(10, torch.Generator().manual_seed(1))
    assert torch.equal(training, reference)  # training starts are not affected
    with pytest.raises(ValueError, match="unknown evaluation_spread 'wide'; valid choices: release, density"):
        create_task("flocking", evaluation_spread="wide")


@pytest.mark.parametrize("name", TASKS)
def test_sampling_is_deterministic(name):
    task = create_task(name, robots=4)
    first = task.sample_initial(10, torch.Generator().manual_seed(3))
    again = task.sample_initial(10, torch.Generator().manual_seed(3))
    other = task.sample_initial(10, torch.Generator().manual_seed(4))
    assert all(torch.equal(a, b) for a, b in zip(first, again))
    assert not torch.equal(first[0], other[0])


# ---------------------------------------------------------------------------------------
# Graphs
# ---------------------------------------------------------------------------------------


def test_ring_graph_edges_weights_and_cache():
    task = create_task("fixed_swapping", robots=4)
    state = torch.zeros(2, 4, 4)
    graph = task.graph(state)
    assert (graph.batch_size, graph.num_robots, graph.num_nodes) == (2, 4, 8)
    # (source j, target i), sorted by target then source; team 1 is offset by 4
    team0 = [(0, 0), (1, 0), (3, 0), (0, 1), (1, 1), (2, 1), (1, 2), (2, 2), (3, 2), (0, 3), (2, 3), (3, 3)]
    assert edges(graph) == team0 + [(j + 4, i + 4) for j, i in team0]
    assert torch.equal(graph.edge_weight, torch.ones(24))
    # state independent and cached
    assert task.graph(torch.randn(2, 4, 4)) is graph
    two = ring_graph(1, 2)
    assert edges(two) == [(0, 0), (1, 0), (0, 1), (1, 1)]


def test_time_varying_disk_graph_weights_at_known_distances():
    task = create_task("time_varying_swapping", robots=6)
    # robot 0 at the origin; others at distances 0.5, 2.0, 2.39 (neighbours) and 2.41, 5 (not)
    state = team([(0, 0), (0.5, 0), (0, 2.0), (-2.39, 0), (0, -2.41), (5, 5)])
    graph = task.graph(state)
    weights = {pair: w for pair, w in zip(edges(graph), graph.edge_weight.tolist())}
    neighbours_of_0 = sorted(j for j, i in weights if i == 0)
    assert neighbours_of_0 == [0, 1, 2, 3]
    # A_ij = sigmoid(2 (d − 1.2)): d = 0 (self) → sigmoid(−2.4) = 0.0831727,
    # d = 0.5 → sigmoid(−1.4) = 0.1978161, d = 2.0 → sigmoid(1.6) = 0.8320184, d = 2.39 → 0.9152894
    assert weights[(0, 0)] == pytest.approx(0.08317269649, abs=1e-6)
    assert weights[(1, 0)] == pytest.approx(0.19781611144, abs=1e-6)
    assert weights[(2, 0)] == pytest.approx(0.83201838513, abs=1e-6)
    assert weights[(3, 0)] == pytest.approx(0.91528943427, abs=1e-6)
    # undirected: both directions with the same weight; self loops everywhere
    for (j, i), w in weights.items():
        assert weights[(i, j)] == w
    assert all((k, k) in weights for k in range(6))
    assert edges(graph) == sorted(edges(graph), key=lambda e: (e[1], e[0]))


def test_time_varying_graph_follows_the_robots():
    task = create_task("time_varying_swapping", robots=2)
    far = task.graph(team([(0, 0), (3, 0)]))
    near = task.graph(team([(0, 0), (2, 0)]))
    assert edges(far) == [(0, 0), (1, 1)]
    assert edges(near) == [(0, 0), (1, 0), (0, 1), (1, 1)]
    # along an expert rollout the graph changes as the columns cross (and the ring does not)
    tv = create_task("time_varying_swapping", robots=8)
    state, goal = tv.sample_initial(1, torch.Generator().manual_seed(0))
    trajectory = tv.simulate_expert(state, goal, 100)
    counts = [tv.graph(trajectory[k]).edge_index.shape[1] for k in (0, 40, 100)]
    assert len(set(counts)) > 1
    fixed = create_task("fixed_swapping", robots=8)
    assert edges(fixed.graph(trajectory[0])) == edges(fixed.graph(trajectory[40]))


def test_flocking_bump_weights_at_known_distances():
    task = create_task("flocking", robots=5)
    state = team([(0, 0), (0.3, 0), (0, 0.9), (-1.19, 0), (0, -1.21)])
    graph = task.graph(state)
    weights = {pair: w for pair, w in zip(edges(graph), graph.edge_weight.tolist())}
    # a_ij = ρ_h(‖d‖_σ / r_σ), r_σ = (sqrt(1.144) − 1)/0.1 = 0.6957936, h = 0.2
    # d = 0.3: ‖d‖_σ = 0.044900, ratio 0.0645 < h → 1; self loop: ρ_h(0) = 1
    # d = 0.9: ‖d‖_σ = 0.397113, ratio 0.5707368 → ½(1 + cos(π 0.3707368/0.8)) = 0.5573318
    # d = 1.19: ratio 0.98... → 0.00099476; d = 1.21 ≥ r: no edge
    assert weights[(0, 0)] == 1.0 and weights[(1, 0)] == 1.0
    assert weights[(2, 0)] == pytest.approx(0.55733180357, abs=1e-5)
    assert weights[(3, 0)] == pytest.approx(0.00099476089, abs=1e-5)
    assert (4, 0) not in weights


@pytest.mark.parametrize("robots, batch", [(5, 7), (65, 3), (200, 4)])
@pytest.mark.parametrize("radius", [1.2, 2.4])
@pytest.mark.parametrize("cells_per_robot", [0, 10**6], ids=["sorted-keys", "cell-table"])
def test_cell_list_equals_brute_force(robots, batch, radius, cells_per_robot, monkeypatch):
    monkeypatch.setattr(graphs, "DENSE_CELLS_PER_ROBOT", cells_per_robot)
    generator = torch.Generator().manual_seed(robots)
    spread = math.sqrt(robots) * 0.8
    positions = (torch.rand(batch, robots, 2, generator=generator) - 0.3) * spread
    positions[0, 1] = positions[0, 0]  # coincident robots
    positions[-1, 2] = float("nan")  # a broken robot gets only its self loop
    for options in ({}, {"both_directions": False, "self_loops": False}):
        brute = disk_pairs(positions, radius, "brute", **options)
        cells = disk_pairs(positions, radius, "cells", **options)
        assert brute[0].numel() > batch * robots * (1 if options else 2)
        for a, b in zip(brute, cells):
            assert torch.equal(a, b)
    graph_brute = disk_graph(positions, radius, lambda d: torch.sigmoid(d), "brute")
    graph_cells = disk_graph(positions, radius, lambda d: torch.sigmoid(d), "cells")
    assert torch.equal(graph_brute.edge_index, graph_cells.edge_index)
    assert torch.equal(graph_brute.edge_weight, graph_cells.edge_weight)
    # the NaN robot has exactly its self loop
    nan_node = (batch - 1) * robots + 2
    source, target = graph_cells.edge_index
    assert source[target == nan_node].tolist() == [nan_node]


def test_disk_neighbourhoods_hand_example():
    """Robots at x = 0, 1, 3 with range 1.5: 0 and 1 hear each other, 2 is alone (one padding
    slot: mask False, weight 0, member itself); weight(d) = d + 10 marks each slot's distance."""
    positions = torch.tensor([[[0.0, 0.0], [1.0, 0.0], [3.0, 0.0]]])
    member, mask, weight = disk_neighbourhoods(positions, 1.5, lambda d: d + 10)
    assert member.tolist() == [[0, 1], [1, 0], [2, 2]]
    assert mask.tolist() == [[True, True], [True, True], [True, False]]
    assert weight.tolist() == [[10.0, 11.0], [10.0, 11.0], [10.0, 0.0]]


@pytest.mark.parametrize("name", TASKS)
@pytest.mark.parametrize("robots", [4, 12, 64, 66])
def test_neighbourhoods_are_the_padded_graph(name, robots):
    """``task.neighbourhoods`` (padded straight from the distances for small disk-graph teams)
    equals the padded edge list of ``task.graph``, bit for bit: sampled starts, a spread team,
    coincident robots and a robot whose position is NaN (only its self slot)."""
    task = create_task(name, robots=robots)
    state, _ = task.sample_initial(3, torch.Generator().manual_seed(robots))
    spread = state.clone()
    spread[..., :2] = (torch.rand(3, robots, 2, generator=torch.Generator().manual_seed(1)) - 0.5) * math.sqrt(robots) * 1.5
    spread[0, 1, :2] = spread[0, 0, :2]
    spread[2, 3, :2] = float("nan")
    for case in (state, spread):
        ours = task.neighbourhoods(case)
        reference = padded_neighbourhoods(task.graph(case))
        for mine, expected in zip(ours, reference):
            assert mine.dtype == expected.dtype and torch.equal(mine, expected)


def test_disk_neighbourhoods_in_slots_hand_example():
    """The hand example above in 3, 5 (more slots than robots) and 1 slot: the same first slots,
    then padding (member the ego, mask False, weight 0); ``needed`` is 2 however many slots."""
    positions = torch.tensor([[[0.0, 0.0], [1.0, 0.0], [3.0, 0.0]]])
    member, mask, weight, needed = disk_neighbourhoods_in_slots(positions, 1.5, lambda d: d + 10, 3)
    assert member.tolist() == [[0, 1, 0], [1, 0, 1], [2, 2, 2]]
    assert mask.tolist() == [[True, True, False], [True, True, False], [True, False, False]]
    assert weight.tolist() == [[10.0, 11.0, 0.0], [10.0, 11.0, 0.0], [10.0, 0.0, 0.0]]
    assert int(needed) == 2
    member, mask, weight, needed = disk_neighbourhoods_in_slots(positions, 1.5, lambda d: d + 10, 5)
    assert member.tolist() == [[0, 1, 0, 0, 0], [1, 0, 1, 1, 1], [2, 2, 2, 2, 2]]
    assert mask.sum().item() == 5 and weight[:, 2:].abs().sum().item() == 0 and int(needed) == 2
    member, mask, weight, needed = disk_neighbourhoods_in_slots(positions, 1.5, lambda d: d + 10, 1)
    assert member.tolist() == [[0], [1], [2]] and mask.all() and int(needed) == 2
    with pytest.raises(ValueError, match="at most 256 robots"):
        disk_neighbourhoods_in_slots(torch.zeros(1, 257, 2), 1.5, lambda d: d, 4)


def test_neighbourhoods_in_slots_are_the_padded_neighbourhoods():
    """Every registered task and team size whose ``neighbourhoods_in_slots`` is not ``None``:
    in as many slots as needed, or more, the first slots are ``task.neighbourhoods`` (members and
    mask bit for bit, weights to one rounding) and the rest padding; in fewer, ``needed`` still says how many (sampled starts, a crowded
    team where every robot hears every other, coincident robots, a NaN robot)."""
    supported = []
    for name in TASKS:
        for robots in (4, 12, 64, 66, 256, 258):
            task = create_task(name, robots=robots)
            state, _ = task.sample_initial(3, torch.Generator().manual_seed(robots))
            crowded = state.clone()
            crowded[..., :2] = torch.rand(3, robots, 2, generator=torch.Generator().manual_seed(2)) * 0.01
            crowded[0, 1, :2] = crowded[0, 0, :2]
            crowded[2, 3, :2] = float("nan")
            if task.neighbourhoods_in_slots(state, 2) is None:
                continue
            supported.append((name, robots))
            for case in (state, crowded):
                reference = task.neighbourhoods(case)
                width = reference[0].shape[1]
                for slots in (width, width + 3, max(1, width - 1)):
                    *ours, needed = task.neighbourhoods_in_slots(case, slots)
                    assert int(needed) == width
                    kept = min(width, slots)
                    for mine, expected in zip(ours, reference):
                        assert mine.shape == (expected.shape[0], slots) and mine.dtype == expected.dtype
                    member, mask, weight = ours
                    assert torch.equal(member[:, :kept], reference[0][:, :kept])
                    assert torch.equal(mask[:, :kept], reference[1][:, :kept])
                    # the weight function runs vectorised over another width: equal to one rounding
                    torch.testing.assert_close(weight[:, :kept], reference[2][:, :kept], rtol=2e-7, atol=0)
                    ego = torch.arange(member.shape[0]).unsqueeze(1)
                    assert not mask[:, kept:].any() and not weight[:, kept:].any()
                    assert torch.equal(member[:, kept:], ego.expand(-1, slots - kept))
    assert supported, "no registered task builds its neighbourhoods in given slots"
    assert all(robots <= graphs.DENSE_SLOTS_THRESHOLD for _, robots in supported)
    assert {robots for _, robots in supported} >= {4, 256}


@pytest.mark.parametrize("name", TIME_VARYING)
def test_large_teams_use_the_cell_list(monkeypatch, name):
    """A time-varying graph of 1024 robots is built without the all-pairs search, and is sparse.

    (Speed is measured by ``lemurs bench``, not asserted here.)
    """

    def no_brute_force(*args, **kwargs):
        raise AssertionError("brute force used for a large team")

    monkeypatch.setattr(graphs, "_disk_pairs_bruteforce", no_brute_force)
    task = create_task(name, robots=1024)
    state, goal = task.sample_initial(1, torch.Generator().manual_seed(0))
    state[..., :2] = torch.rand(1, 1024, 2, generator=torch.Generator().manual_seed(1)) * 40
    graph = task.graph(state)
    control = task.expert_control(state, goal)
    assert control.shape == (1, 1024, 2) and torch.isfinite(control).all()
    assert 1024 < graph.edge_index.shape[1] < 1024 * 40  # self loops plus some neighbours, not n²


# ---------------------------------------------------------------------------------------
# Experts against hand-computed values
# ---------------------------------------------------------------------------------------
#
# Configuration A (n = 4): p = (0, 0), (1, 0), (1, 3), (0, 1.5); v0 = (0.5, −0.2), v2 = (0, 1);
# goals (2, 1), (1, 0), (1, 3), (−1, 1.5). Navigation −0.8 (p − p̄) − v:
# (1.1, 1.0), (0, 0), (0, −1), (−0.8, 0). Ring pairs and distances: 0-1 1, 1-2 3, 2-3 1.803, 3-0 1.5.
# Release term for z = p_j − p_i with ‖z‖ < 2: w_k = (z_k / ‖z‖_σ)(z_k / sqrt(1 + 0.1‖z‖²)):
#   z = (±1, 0):      w = (1.9534626, 0)       (‖z‖_σ = 0.4880885, sqrt(1.1) = 1.0488088)
#   z = (0, ±1.5):    w = (0, 1.9035079)
#   z = (±1, ±1.5):   w = (0.5749983, 1.2937462)
# Paper term −(p_i − p_j)/sqrt(1 + 0.1‖p_i − p_j‖²) = z / sqrt(1 + 0.1‖z‖²), every neighbour.
STATE_A = team([(0, 0), (1, 0), (1, 3), (0, 1.5)], [(0.5, -0.2), (0, 0), (0, 1), (0, 0)])
GOAL_A = goals([(2, 1), (1, 0), (1, 3), (-1, 1.5)])

HAND = {
    ("fixed_swapping", "release"): [
        (3.0534625892, 2.9035079029),  # (1.1, 1.0) + w(1, 0) + w(0, 1.5)
        (1.9534625892, 0.0),  # w(−1, 0); robot 2 is 3 m away
        (0.5749983032, 0.2937461823),  # (0, −1) + w(−1, −1.5)
        (-0.2250016968, 3.1972540852),  # (−0.8, 0) + w(1, 1.5) + w(0, −1.5)
    ],
    ("fixed_swapping", "paper"): [
        (2.0534625892, 2.3552618544),  # (1.1, 1) + (1, 0)/√1.1 + (0, 1.5)/√1.225
        (-0.9534625892, 2.1764287503),  # (−1, 0)/√1.1 + (0, 3)/√1.9
        (-0.8687444855, -4.4795454786),  # (0, −1) + (0, −3)/√1.9 + (−1, −1.5)/√1.325
        (0.0687444855, -0.0521451261),  # (−0.8, 0) + (1, 1.5)/√1.325 + (0, −1.5)/√1.225
    ],
    # disk graph (l = 2.4): pairs 0-1, 0-3, 1-3 (1.803), 2-3; not 1-2 (3 m) nor 0-2 (3.16 m)
    ("time_varying_swapping", "release"): [
        (3.0534625892, 2.9035079029),
        (2.5284608925, 1.2937461823),  # w(−1, 0) + w(−1, 1.5)
        (0.5749983032, 0.2937461823),
        (0.3499966065, 4.4910002675),  # (−0.8, 0) + w(1, 1.5) + w(0, −1.5) + w(1, −1.5)
    ],
    ("time_varying_swapping", "paper"): [
        (2.0534625892, 2.3552618544),
        (-1.8222070748, 1.3031167283),  # (−1, 0)/√1.1 + (−1, 1.5)/√1.325
        (-0.8687444855, -2.3031167283),  # (0, −1) + (−1, −1.5)/√1.325
        (0.9374889711, -1.3552618544),  # (−0.8, 0) + (1, 1.5)/√1.325 + (0, −1.5)/√1.225 + (1, −1.5)/√1.325
    ],
}


@pytest.mark.parametrize("name, variant", sorted(HAND))
def test_swapping_experts_match_hand_values(name, variant):
    control = create_task(name, robots=4, variant=variant).expert_control(STATE_A, GOAL_A)
    assert control.shape == (1, 4, 2)
    expected = torch.tensor(HAND[(name, variant)])
    assert torch.allclose(control[0], expected, atol=1e-5), (control[0], expected)


def test_swapping_interaction_ranges():
    # two robots at their goals, 2.2 m apart: inside l = 2.4 but outside the release's 2 m
    state = team([(0, 0), (2.2, 0)])
    goal = goals([(0, 0), (2.2, 0)])
    for name in SWAPPING:
        release = create_task(name, robots=2).expert_control(state, goal)
        assert torch.equal(release, torch.zeros(1, 2, 2))
    # paper: z/sqrt(1 + 0.1 · 4.84) = (2.2, 0)/√1.484 = (1.8059500, 0) — attraction
    paper = create_task("time_varying_swapping", robots=2, variant="paper").expert_control(state, goal)
    assert torch.allclose(paper[0], torch.tensor([[1.80595003, 0.0], [-1.80595003, 0.0]]), atol=1e-6)
    # 2.5 m apart: no longer neighbours on the disk graph (still on the ring)
    state = team([(0, 0), (2.5, 0)])
    goal = goals([(0, 0), (2.5, 0)])
    tv = create_task("time_varying_swapping", robots=2, variant="paper").expert_control(state, goal)
    ring = create_task("fixed_swapping", robots=2, variant="paper").expert_control(state, goal)
    assert torch.equal(tv, torch.zeros(1, 2, 2))
    # (2.5, 0)/sqrt(1 + 0.625) = (1.9611614, 0)
    assert torch.allclose(ring[0], torch.tensor([[1.96116135, 0.0], [-1.96116135, 0.0]]), atol=1e-6)
    # release repulsion is elementwise: w ≥ 0 in every component, for both robots
    state = team([(0, 0), (1.0, -0.5)])
    control = create_task("fixed_swapping", robots=2).expert_control(state, goals([(0, 0), (1.0, -0.5)]))
    assert torch.all(control >= 0)


@pytest.mark.parametrize("name", SWAPPING)
def test_swapping_expert_is_goal_control_plus_pair_control(name):
    """The split the matched head is measured against (``lemurs bench expert-terms``): the spring
    and damper by hand, the paper pair term the gradient of Σ 10 sqrt(1 + 0.1‖z‖²) (autograd of
    that potential, written here), the release pair term the same on both robots of a pair."""
    state = team([(0, 0), (1.0, -0.5), (4.0, 4.0), (4.5, 4.5)], [(0.2, 0), (0, -0.4), (0, 0), (1, 1)])
    goal = goals([(1, 1), (0, 0), (3, 3), (5, 5)])
    for variant in ("release", "paper"):
        task = create_task(name, robots=4, variant=variant)
        spring = task.goal_control(state, goal)
        # −0.8 (p − p̄) − v, robot 0: −0.8 (−1, −1) − (0.2, 0) = (0.6, 0.8)
        assert torch.allclose(spring[0, 0], torch.tensor([0.6, 0.8]), atol=1e-6)
        assert torch.equal(spring + task.pair_control(state), task.expert_control(state, goal))
    paper = create_task(name, robots=4, variant="paper")
    position = state[0, :, :2].clone().requires_grad_(True)
    source, target = paper._neighbour_pairs(state)
    offset = position[target] - position[source]
    potential = (10.0 * torch.sqrt(1.0 + 0.1 * offset.pow(2).sum(-1))).sum()
    (gradient,) = torch.autograd.grad(potential, position)
    assert torch.allclose(paper.pair_control(state)[0], -gradient, atol=1e-5)  # −∇ of a potential: attraction
    release = create_task(name, robots=4).pair_control(team([(0, 0), (1.0, -0.5)]))
    # w = z ⊙ z / (‖z‖_σ sqrt(1 + 0.1‖z‖²)), z = (1, −0.5): ‖z‖² = 1.25, root = √1.125,
    # ‖z‖_σ = 1.25 / (√1.125 + 1) = 0.6066017; w = (1, 0.25) / (0.6066017 · 1.0606602)
    expected = torch.tensor([1.0, 0.25]) / (0.6066017178 * 1.0606601718)
    assert torch.allclose(release[0, 0], expected, atol=1e-5) and torch.equal(release[0, 0], release[0, 1])


@pytest.mark.parametrize("name", TASKS)
def test_every_task_declares_a_no_interaction_reference(name):
    """The reference of the interaction ratio ignores the other robots: moving robots 1 … n − 1
    changes nothing of robot 0's reference control (the expert's does, for a close team)."""
    task = create_task(name, robots=4)
    state, goal = task.sample_initial(3, torch.Generator().manual_seed(0))
    control = task.reference_control(state, goal)
    assert control.shape == (3, 4, 2) and torch.isfinite(control).all()
    moved = state.clone()
    moved[:, 1:, :2] += torch.tensor([0.37, -0.21])
    moved[:, 1:, 2:] += 0.5
    assert torch.equal(task.reference_control(moved, goal)[:, 0], control[:, 0])
    assert not torch.equal(task.reference_control(moved, goal)[:, 1:], control[:, 1:])


@pytest.mark.parametrize("name", SWAPPING)
def test_swapping_expert_is_its_reference_plus_the_pair_term_by_hand(name):
    """Two robots 1 m apart on x: reference −0.8 (p − p̄) − v, robot 0: −0.8 (−2, −1) − (0.5, −0.2)
    = (1.1, 1.0), robot 1 (on its goal, at rest): 0. The release pair term w(z), z = (1, 0):
    ‖z‖_σ = (√1.1 − 1)/0.1 = 0.4880885, w_x = 1 / (0.4880885 · √1.1) = 1.9534626, w_y = 0, on both."""
    state = team([(0, 0), (1, 0)], [(0.5, -0.2), (0, 0)])
    goal = goals([(2, 1), (1, 0)])
    task = create_task(name, robots=2)
    reference = task.reference_control(state, goal)
    assert torch.allclose(reference[0], torch.tensor([[1.1, 1.0], [0.0, 0.0]]), atol=1e-6)
    assert torch.allclose(task.expert_control(state, goal)[0], torch.tensor([[3.0534626, 1.0], [1.9534626, 0.0]]), atol=1e-5)


def test_flocking_reference_is_the_navigational_term_by_hand():
    """−0.4 (p − 0) − 0.8 (v − 0): robot 0 at (1, 2) with v = (0.5, −1): (−0.8, 0.0); robot 1 at
    (6, 6) at rest: (−2.4, −2.4). They are 6.4 m apart (range 1.2 m), so the expert equals it."""
    state = team([(1, 2), (6, 6)], [(0.5, -1), (0, 0)])
    goal = goals([(0, 0), (0, 0)])
    task = create_task("flocking", robots=2)
    reference = task.reference_control(state, goal)
    assert torch.allclose(reference[0], torch.tensor([[-0.8, 0.0], [-2.4, -2.4]]), atol=1e-6)
    assert torch.equal(task.expert_control(state, goal), reference)


def test_tracking_error_in_closed_form():
    """Robot 0 at rest on its goal in all three rollouts: error 0. Robot 1 moves at 2 m/s along x
    while the expert's stays: ‖p(rT) − pᵉ(rT)‖ = 2 rT, whose mean over r = 1 … K is T (K + 1);
    with K = 4, T = 0.04: 0.2 m, and 0.1 m over the two robots."""
    steps, dt = 4, 0.04
    time = torch.arange(steps + 1, dtype=torch.float32) * dt
    expert = torch.zeros(steps + 1, 1, 2, 4)
    expert[:, 0, 1, 0] = 5.0
    moving = expert.clone()
    moving[:, 0, 1, 0] = 5.0 + 2.0 * time
    moving[:, 0, 1, 2] = 2.0
    assert distances.tracking_error(expert, expert).tolist() == [0.0]
    assert distances.tracking_error(moving, expert).item() == pytest.approx(0.1, rel=1e-6)
    with pytest.raises(ValueError, match="shape"):
        distances.tracking_error(moving, expert[:-1])
    # the interaction ratio: robot 1 at half the speed in the reference, 0.05 m; undefined (NaN)
    # where the reference follows the expert exactly
    half = expert.clone()
    half[:, 0, 1, 0] = 5.0 + 1.0 * time
    assert distances.interaction_ratio(moving, half, expert).item() == pytest.approx(2.0, rel=1e-6)
    assert distances.interaction_ratio(expert, half, expert).tolist() == [0.0]
    assert math.isnan(distances.interaction_ratio(moving, expert, expert).item())


def test_simulate_expert_with_another_control():
    """``control=`` closes the loop with it: a lone robot under u = −p − v, Euler by hand."""
    task = create_task("time_varying_swapping", robots=2)
    state = team([(1.0, 0.0), (10.0, 10.0)])
    goal = goals([(0.0, 0.0), (10.0, 10.0)])
    trajectory = task.simulate_expert(state, goal, 2, control=lambda x, g: -(x[..., :2] - g[..., :2]) - x[..., 2:])
    # x1 = (1 + 0.04·0, v = 0 + 0.04·(−1)) = (1, −0.04); x2 = (1 − 0.0016, −0.04 + 0.04·(−1 + 0.04))
    assert torch.allclose(trajectory[1, 0, 0], torch.tensor([1.0, 0.0, -0.04, 0.0]))
    assert torch.allclose(trajectory[2, 0, 0], torch.tensor([0.9984, 0.0, -0.0784, 0.0]))
    assert torch.equal(trajectory[:, 0, 1], state[0, 1].expand(3, 4))


# Flocking, configuration D: p = (0, 0), (0.9, 0), (5, 5); v = (0.1, 0), (−0.1, 0.2), (0, 0.5).
# Pair 0-1: ‖z‖_σ = (√1.081 − 1)/0.1 = 0.3971126; r_σ = 0.6957936, d_σ = 0.4880885;
# a = ρ_h(0.5707368) = 0.5573318; φ(s − d_σ) = 5σ₁(−0.0909759) = −0.4529862;
# n_01 = (0.9/√1.081, 0). u_0 = a φ n_01 + a (v_1 − v_0) − 0.4 p_0 − 0.8 v_0
# = (−0.4100102, 0.1114664); u_1 = (0.0500102, −0.2714664); robot 2 alone: −0.4 p − 0.8 v = (−2, −2.4).
# Configuration D2 (bump = 1): p = (1, 1), (1, 1.3), at rest: u = (−0.4, −1.0050534), (−0.4, 0.0850534).
FLOCKING_HAND = [
    (
        team([(0, 0), (0.9, 0), (5, 5)], [(0.1, 0), (-0.1, 0.2), (0, 0.5)]),
        [(-0.4100102313, 0.1114663607), (0.0500102313, -0.2714663607), (-2.0, -2.4)],
    ),
    (team([(1, 1), (1, 1.3)]), [(-0.4, -1.0050533665), (-0.4, 0.0850533665)]),
]


@pytest.mark.parametrize("case", range(len(FLOCKING_HAND)))
def test_flocking_expert_matches_hand_values(case):
    state, expected = FLOCKING_HAND[case]
    task = create_task("flocking", robots=state.shape[1])
    control = task.expert_control(state, torch.zeros_like(state))
    assert torch.allclose(control[0], torch.tensor(expected), atol=1e-5), control


# An independent, loop-based reference of every expert (method §2), for rollouts.
def reference_control(name, variant, state, goal):
    batch, n, _ = state.shape
    out = torch.zeros(batch, n, 2, dtype=torch.float64)
    s = state.double().tolist()
    g = goal.double().tolist()
    for b in range(batch):
        for i in range(n):
            p, v = s[b][i][:2], s[b][i][2:]
            if name not in PAPER_TASKS:
                raise NotImplementedError(f"no independent expert reference for task {name!r}: add one here")
            if name == "flocking":
                u = [-0.4 * p[k] - 0.8 * v[k] for k in range(2)]
            else:
                u = [-0.8 * (p[k] - g[b][i][k]) - 1.0 * v[k] for k in range(2)]
            for j in range(n):
                if j == i:
                    continue
                z = [s[b][j][k] - p[k] for k in range(2)]
                d = math.hypot(*z)
                root = math.sqrt(1 + 0.1 * d * d)
                if name == "fixed_swapping":
                    neighbour = j in ((i + 1) % n, (i - 1) % n)
                elif name == "time_varying_swapping":
                    neighbour = d < 2.4
                else:
                    neighbour = d < 1.2
                if not neighbour:
                    continue
                if name == "flocking":
                    sigma = (root - 1) / 0.1
                    r_sigma = (math.sqrt(1 + 0.1 * 1.44) - 1) / 0.1
                    d_sigma = (math.sqrt(1.1) - 1) / 0.1
                    x = sigma / r_sigma
                    bump = 1.0 if x < 0.2 else (0.5 * (1 + math.cos(math.pi * (x - 0.2) / 0.8)) if x <= 1 else 0.0)
                    shifted = sigma - d_sigma
                    phi = 5 * shifted / math.sqrt(1 + shifted * shifted)
                    for k in range(2):
                        u[k] += bump * phi * z[k] / root + bump * (s[b][j][2 + k] - v[k])
                elif variant == "release":
                    if d < 2.0:
                        sigma = (root - 1) / 0.1
                        for k in range(2):
                            u[k] += (z[k] / sigma) * (z[k] / root)
                else:
                    for k in range(2):
                        u[k] += z[k] / root
            out[b, i] = torch.tensor(u)
    return out


@pytest.mark.parametrize("name", TASKS)
@pytest.mark.parametrize("variant", ["release", "paper"])
def test_rollout_matches_loop_reference(name, variant):
    n = 6
    task = create_task(name, robots=n, variant=variant)
    state, goal = task.sample_initial(2, torch.Generator().manual_seed(11))
    steps = 40
    trajectory = task.simulate_expert(state, goal, steps)
    assert trajectory.shape == (steps + 1, 2, n, 4)
    assert torch.equal(trajectory[0], state)
    reference = state.double()
    for k in range(steps):
        control = reference_control(name, variant, reference, goal)
        reference = reference + 0.04 * torch.cat([reference[..., 2:], control], -1)
        if k in (0, steps - 1):
            assert torch.allclose(trajectory[k + 1].double(), reference, atol=2e-4), (k, name, variant)


def test_release_expert_reaches_the_goals():
    # method §2.1: mean final error about 0.05 m over 10 s (250 Euler steps) for n = 4 and 8
    for name in SWAPPING:
        for n, upper in ((4, 0.07), (8, 0.12)):
            task = create_task(name, robots=n)
            state, goal = task.sample_initial(100, torch.Generator().manual_seed(5))
            trajectory = task.simulate_expert(state, goal, 250)
            metrics = demonstration_metrics(trajectory, goal)
            assert 0.03 < metrics["final_distance_mean"] < upper, (name, n, metrics)
            assert metrics["nonfinite_trajectories"] == 0


def test_paper_expert_falls_short_as_printed():
    # method §2.1: robots end about 2.3 m short and come within millimetres of each other
    task = create_task("fixed_swapping", robots=4, variant="paper")
    state, goal = task.sample_initial(100, torch.Generator().manual_seed(5))
    metrics = demonstration_metrics(task.simulate_expert(state, goal, 250), goal)
    assert 2.0 < metrics["final_distance_mean"] < 2.6
    assert metrics["min_inter_robot_distance"] < 0.05


def test_coincident_robots_give_nan_under_the_release_expert():
    task = create_task("fixed_swapping", robots=4)
    state = team([(1, 1), (1, 1), (-3, 2), (-3, -2)])
    assert torch.isnan(task.expert_control(state, torch.zeros_like(state))).any()


# ---------------------------------------------------------------------------------------
# Metrics
# ---------------------------------------------------------------------------------------


def test_demonstration_metrics_hand_example():
    # 2 samples, 2 teams, 3 robots
    trajectory = torch.zeros(2, 2, 3, 4)
    trajectory[0, 0, :, :2] = torch.tensor([[0, 0], [3, 0], [0, 4]])  # closest pair 3 m
    trajectory[1, 0, :, :2] = torch.tensor([[1, 0], [3, 0], [0, 4]])  # closest 2 m
    trajectory[0, 1, :, :2] = torch.tensor([[0, 0], [0.5, 0], [9, 9]])  # closest 0.5 m
    trajectory[1, 1, :, :2] = torch.tensor([[0, 0], [5, 0], [9, 9]])
    goal = torch.zeros(2, 3, 4)
    goal[0, :, :2] = torch.tensor([[1, 0], [3, 0], [0, 1]])  # final errors 0, 0, 3
    goal[1, :, :2] = torch.tensor([[0, 0], [5, 0], [9, 5]])  # final errors 0, 0, 4
    metrics = demonstration_metrics(trajectory, goal)
    assert metrics["final_distance_mean"] == pytest.approx(7 / 6)
    assert metrics["final_distance_max"] == pytest.approx(4.0)
    assert metrics["min_inter_robot_distance"] == pytest.approx(0.5)
    assert metrics["min_inter_robot_distance_mean"] == pytest.approx(1.25)
    assert metrics["nonfinite_trajectories"] == 0
    trajectory[1, 1, 0, 0] = float("nan")
    assert demonstration_metrics(trajectory, goal)["nonfinite_trajectories"] == 1


def test_min_distance_in_chunks_for_large_teams():
    generator = torch.Generator().manual_seed(0)
    trajectory = torch.rand(3, 2, 1024, 4, generator=generator) * 50
    chunked = min_inter_robot_distance(trajectory, max_elements=1 << 16)
    positions = trajectory[..., :2].double()
    offset = positions[:, :, None] - positions[:, :, :, None]
    squared = offset.pow(2).sum(-1) + torch.eye(1024, dtype=torch.float64) * 1e18
    exact = squared.amin(dim=(0, 2, 3)).sqrt()
    assert torch.allclose(chunked.double(), exact, rtol=1e-5)


@pytest.mark.parametrize("name", TASKS)
def test_pruned_min_distance_equals_all_pairs_at_all_samples(name):
    task = create_task(name, robots=24)
    state, goal = task.sample_initial(6, torch.Generator().manual_seed(2))
    trajectory = task.simulate_expert(state, goal, 120)
    exact = distances._min_distance_all_frames(trajectory)
    assert torch.equal(min_inter_robot_distance(trajectory), exact)
    assert torch.equal(min_inter_robot_distance(trajectory, max_elements=500, stride=5), exact)  # pair chunks
    # a close encounter between two measured samples is found
    walk = torch.randn(60, 3, 12, 4, generator=torch.Generator().manual_seed(0)).cumsum(0) * 0.2
    walk[:, :, :, :2] += torch.arange(12.0)[:, None] * 5.0
    walk[21, 1, 4, :2] = walk[21, 1, 7, :2] + torch.tensor([0.001, 0.0])  # sample 21 is not measured (stride 8)
    found = min_inter_robot_distance(walk)
    assert found[1].item() == pytest.approx(0.001, rel=1e-2)
    assert torch.equal(found, distances._min_distance_all_frames(walk))
    walk[35, 2, 0, 1] = float("nan")  # NaN between measured samples still propagates
    assert torch.isnan(min_inter_robot_distance(walk)[2]) and not torch.isnan(min_inter_robot_distance(walk)[0])
