"""Width groups inside the compiled no-grad field (``lemurs.compiled_fields.grouped_field``).

The grouped field is checked eager against the head's own ``vector_field`` (autograd ∇H on
the whole padded token set) for every registered backbone that encodes per ego; the groups
against hand-worked ones. The compiled rollout of a large team is in the slow suite (one cold
compile per power-of-two width, one to two minutes each on 2 CPU cores).
"""

from __future__ import annotations

import warnings

import pytest
import torch

from lemurs import compiled
from lemurs.backbones import list_backbones
from lemurs.compiled_fields import (
    EXTRA_ENTRIES, MIN_EGOS, group_inputs, group_width, grouped_field, ladder, pad_slots, uses_groups,
)  # fmt: skip
from lemurs.head import STRUCTURES, create_policy



def _encodes_per_ego(backbone: str) -> bool:
    policy = create_policy(backbone, "time_varying_swapping", robots=4)
    return all(encoder.per_ego for encoder in (policy.h_encoder, policy.r_encoder, policy.j_encoder))


PER_EGO = [name for name in list_backbones() if _encodes_per_ego(name)]  # picked up from the registry


def test_ladder_and_widths_by_hand() -> None:
    assert ladder(1) == (1,)
    assert ladder(2) == (1, 2)
    assert ladder(6) == (1, 2, 4, 6)
    assert ladder(8) == (1, 2, 4, 8)
    assert [group_width(slots) for slots in (1, 2, 3, 4, 5, 8, 9, 14)] == [2, 2, 4, 4, 8, 8, 16, 16]


def test_groups_by_hand() -> None:
    """|S_i| = 1, 3, 2, 1, 4 in 4 slots: widths 1, 2, 4 hold egos {0, 3}, {2}, {1, 4}, each
    followed by two copies of ego 0 that count zero."""
    counts = torch.tensor([1, 3, 2, 1, 4])
    mask = torch.arange(4) < counts[:, None]
    entries, count, position = group_inputs(mask)
    assert [part.tolist() for part in entries] == [[0, 3, 0, 0], [2, 0, 0], [1, 4, 0, 0]]
    assert count.tolist() == [1, 1, 0, 0, 1, 0, 0, 1, 1, 0, 0]
    assert position.tolist() == [0, 7, 4, 1, 8]


def test_an_empty_width_still_has_two_entries() -> None:
    entries, count, position = group_inputs(torch.tensor([[True, False], [True, False]]))
    assert [part.tolist() for part in entries] == [[0, 1, 0, 0], [0] * EXTRA_ENTRIES]
    assert count.tolist() == [1, 1, 0, 0, 0, 0] and position.tolist() == [0, 1]


@pytest.mark.parametrize("hops", [1, 2])
@pytest.mark.parametrize("structure", STRUCTURES)
@pytest.mark.parametrize("backbone", PER_EGO)
def test_grouped_field_is_the_vector_field(backbone: str, structure: str, hops: int) -> None:
    """Eager, float64, on a time-varying team padded to the next power of two: the grouped
    field equals the head's ``vector_field`` for both dynamics."""
    torch.manual_seed(0)
    policy = create_policy(backbone, "time_varying_swapping", robots=12, structure=structure, hops=hops).double()
    state, goal = policy.task.sample_evaluation_initial(2, torch.Generator().manual_seed(3))
    state, goal = state.double(), goal.double()
    member, mask, weight = policy.neighbourhoods(state)
    assert len(set(mask.sum(1).tolist())) > 1  # egos of several widths
    member, mask, weight = pad_slots(member, mask, weight, group_width(member.shape[1]) * 2)
    entries, count, position = group_inputs(mask)
    for dynamics in ("robots", "desired"):
        field = grouped_field(policy, dynamics, state, goal, member, mask, weight, entries, count, position)
        torch.testing.assert_close(field, policy.vector_field(state, goal, dynamics), rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("backbone", list_backbones())
def test_groups_only_where_every_encoder_reads_its_own_ego(backbone: str) -> None:
    assert "self_attention" in PER_EGO and "gnn" not in PER_EGO  # the GNN's shift reads its neighbours' rows
    policy = create_policy(backbone, "time_varying_swapping", robots=4)
    with torch.no_grad():
        assert uses_groups(policy, MIN_EGOS) == (backbone in PER_EGO)
        assert not uses_groups(policy, MIN_EGOS - 1)
    assert not uses_groups(policy, MIN_EGOS)  # with gradients: the padded field


def test_no_groups_for_a_pairwise_energy() -> None:
    """A pairwise H encodes every (ego, member) pair apart: the padded field."""
    pairwise = create_policy("self_attention", "time_varying_swapping", robots=4, energy_context="pairwise")
    with torch.no_grad():
        assert not uses_groups(pairwise, MIN_EGOS)


@pytest.mark.slow
def test_compiled_rollout_of_a_large_team_by_groups() -> None:
    """A no-grad compiled rollout of 100 robots on time-varying swapping builds its
    neighbourhoods in a compiled call, runs by groups, stays compiled and equals eager over 30
    steps."""
    torch.manual_seed(0)
    eager = create_policy("self_attention", "time_varying_swapping", robots=100)
    fast = create_policy("self_attention", "time_varying_swapping", robots=100, compile=True)
    fast.load_state_dict(eager.state_dict())
    state, goal = eager.task.sample_evaluation_initial(1, torch.Generator().manual_seed(0))
    with torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("error", compiled.CompileFallbackWarning)
        trajectory = fast.rollout(state, goal, 30)
        reference = eager.rollout(state, goal, 30)
    assert {"grouped/robots", "neighbourhoods"} <= set(compiled.compiled_state(fast).fields)
    assert compiled.execution_path(fast) == "compiled"
    torch.testing.assert_close(trajectory, reference, rtol=1e-4, atol=1e-4)
