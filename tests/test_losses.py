"""Training losses (``model.loss``), against hand-worked values.

With every weight zero the matched head's energy is the kinetic energy alone and J_vv = R_vv = 0,
so u = 0 and each robot coasts: p(kT) = p(0) + k T v(0), v(kT) = v(0). The expected losses are
written out from that, by hand.
"""

from __future__ import annotations

import pytest
import torch

import lemurs
from lemurs.losses import GOAL_RELATIVE_FLOOR, LOSSES, list_losses
from lemurs.registry import UnknownNameError


def coasting_policy():
    policy = lemurs.create_policy("self_attention", "fixed_swapping", robots=2, structure="matched").double()
    with torch.no_grad():
        for parameter in policy.parameters():
            parameter.zero_()
    return policy


def windows():
    """Two windows of 3 samples, 2 robots; the demonstration stands still at its start."""
    start = torch.tensor(
        [
            [[1.0, 0.0, 1.0, 0.0], [-1.0, 0.0, 0.0, 0.0]],  # robot 0 moves at 1 m/s along x
            [[0.0, 2.0, 0.0, 0.0], [0.0, -2.0, 0.0, 0.5]],  # robot 1 moves at 0.5 m/s along y
        ],
        dtype=torch.float64,
    )
    demonstration = start.expand(3, 2, 2, 4).clone()
    demonstration[..., 2:] = 0.0  # the demonstrated velocities after the start are zero
    demonstration[0] = start
    goal = torch.zeros(2, 2, 4, dtype=torch.float64)
    return demonstration, goal


def hand_errors(step: float) -> list[float]:
    """Per window: mean over samples 1, 2 of the summed squared error of the coasting rollout."""
    # window 0: robot 0 at x = 1 + kT with v = 1 against x = 1, v = 0: (kT)² + 1² per sample
    first = sum((k * step) ** 2 + 1.0 for k in (1, 2)) / 2
    # window 1: robot 1 at y = −2 + 0.5 kT, v = 0.5 against y = −2, v = 0: (0.5 kT)² + 0.25
    second = sum((0.5 * k * step) ** 2 + 0.25 for k in (1, 2)) / 2
    return [first, second]


def test_window_loss_hand_worked():
    policy = coasting_policy()
    demonstration, goal = windows()
    loss, rollout = LOSSES.get("window")(policy, demonstration, goal)
    errors = hand_errors(policy.task.step)
    assert loss.item() == pytest.approx(sum(errors) / 2, rel=1e-12)
    assert rollout[2, 0, 0, 0].item() == pytest.approx(1.0 + 2 * policy.task.step, rel=1e-12)


def test_goal_relative_loss_hand_worked():
    policy = coasting_policy()
    demonstration, goal = windows()
    loss, _ = LOSSES.get("goal_relative")(policy, demonstration, goal)
    errors = hand_errors(policy.task.step)
    # ‖x(0) − x̄‖² per robot: window 0 (1 + 1 + 1) / 2, window 1 (4 + 4 + 0.25) / 2
    scales = [3.0 / 2 + GOAL_RELATIVE_FLOOR, 8.25 / 2 + GOAL_RELATIVE_FLOOR]
    expected = (errors[0] / scales[0] + errors[1] / scales[1]) / 2 * (sum(scales) / 2)
    assert loss.item() == pytest.approx(expected, rel=1e-12)


@pytest.mark.parametrize("name", list_losses())
def test_every_loss_trains(name):
    """Every registered loss is finite, differentiable and lowered by one Adam step."""
    torch.manual_seed(0)
    policy = lemurs.create_policy("self_attention", "fixed_swapping", robots=4)
    task = policy.task
    state, goal = task.sample_initial(8, torch.Generator().manual_seed(1))
    demonstration = task.simulate_expert(state, goal, 4)
    loss_function = LOSSES.get(name)
    optimizer = torch.optim.Adam(policy.parameters(), lr=1e-2)
    before, _ = loss_function(policy, demonstration, goal)
    before.backward()
    assert all(torch.isfinite(p.grad).all() for p in policy.parameters() if p.grad is not None)
    optimizer.step()
    after, _ = loss_function(policy, demonstration, goal)
    assert torch.isfinite(before) and after.item() < before.item()


def test_unknown_loss_lists_the_valid_ones():
    with pytest.raises(UnknownNameError, match="unknown loss 'l2'; valid losses: " + ", ".join(list_losses())):
        LOSSES.resolve("l2")
