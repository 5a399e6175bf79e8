"""Encoding large token sets in groups of similar neighbourhood size (``lemurs.width_groups``).

Every registered backbone is checked: its ``per_ego`` flag against encoding a subset of egos
on its own, and grouped encodings against one call on the whole set.
"""

from __future__ import annotations

import pytest
import torch

from lemurs import width_groups
from lemurs.backbones import TokenSet, backbone_class, create_backbone, list_backbones
from lemurs.head import create_policy
from lemurs.neighbourhood import energy_tokens, relative_states
from lemurs.tasks.graphs import padded_neighbourhoods
from lemurs.tasks import create_task

torch.set_num_threads(1)

ALL = list_backbones()
PER_EGO = [name for name in ALL if backbone_class(name).per_ego]
ROBOTS = 8  # small enough for the fixed-size baselines' team-sized layers
ROLES = [("R", 4, 16), ("H", 6, 25)]


@pytest.fixture
def small_groups(monkeypatch: pytest.MonkeyPatch) -> None:
    """Group token sets from 16 egos up (the default threshold is for thousands)."""
    monkeypatch.setattr(width_groups, "MIN_EGOS", 16)


def skewed_tokens(seed: int = 0, batch: int = 48) -> tuple[TokenSet, TokenSet]:
    """R/J and H tokens of time-varying swapping starts, 8 robots, where ``|S_e|`` varies."""
    task = create_task("time_varying_swapping", robots=ROBOTS)
    state, goal = task.sample_initial(batch, torch.Generator().manual_seed(seed))
    # pull a third of the teams together so that some neighbourhoods hold most of the team
    state[: batch // 3, :, :2] *= 0.15
    member, mask, weight = padded_neighbourhoods(task.graph(state))
    relative = relative_states(state, goal, member, mask)
    rj = TokenSet(relative, mask, member, weight.to(state.dtype), batch, ROBOTS)
    return rj, rj.with_features(energy_tokens(relative, mask))


def backbone(name: str, role: str, in_features: int, out_features: int):
    torch.manual_seed(0)
    return create_backbone(name, in_features=in_features, out_features=out_features, role=role, team_size=ROBOTS)


def test_groups_by_width_rounded_up_to_powers_of_two(small_groups):
    counts = [1, 1, 2, 3, 5] * 4  # 20 egos, padded width 5
    mask = torch.arange(5)[None, :] < torch.tensor(counts)[:, None]
    groups = width_groups.width_groups(mask)
    expected = {1: [0, 1], 2: [2], 4: [3], 5: [4]}  # 3 → 4; 5 → 8, capped at the padded width
    assert [width for width, _ in groups] == [1, 2, 4, 5]
    for width, egos in groups:
        assert egos.tolist() == [ego + 5 * k for k in range(4) for ego in expected[width]]


def test_no_groups_where_they_do_not_pay(small_groups, monkeypatch):
    full = torch.ones(40, 4, dtype=torch.bool)
    assert width_groups.width_groups(full) is None  # nothing to save
    almost = full.clone()
    almost[:5, 3] = False  # 5 of 160 slots saved: under MIN_SAVING
    assert width_groups.width_groups(almost) is None
    sparse = torch.zeros(40, 4, dtype=torch.bool)
    sparse[:, 0] = True
    sparse[0] = True
    assert width_groups.width_groups(sparse) is not None
    monkeypatch.setattr(width_groups, "MIN_EGOS", 41)
    assert width_groups.width_groups(sparse) is None  # too few egos
    monkeypatch.setattr(width_groups, "MIN_EGOS", 16)
    with width_groups.disabled():
        assert width_groups.width_groups(sparse) is None


@pytest.mark.parametrize("role,in_features,out_features", ROLES)
@pytest.mark.parametrize("name", ALL)
def test_per_ego_flag_is_true_to_the_backbone(name, role, in_features, out_features):
    """A ``per_ego`` backbone encodes a subset of egos, cut to its own width, exactly as it
    encodes them among all; one that is not must fail or differ on some subset."""
    rj, h = skewed_tokens()
    tokens = h if in_features == 6 else rj
    encoder = backbone(name, role, in_features, out_features)
    full = encoder(tokens)
    counts = tokens.counts
    outcomes = []
    for egos in (torch.arange(1, tokens.num_egos, 3), (counts <= 2).nonzero().squeeze(1)):
        width = int(counts[egos].max())
        part = TokenSet(
            tokens.features[egos, :width], tokens.mask[egos, :width], tokens.member[egos, :width],
            tokens.weight[egos, :width], tokens.batch_size, tokens.num_robots,
        )  # fmt: skip
        try:
            alone = encoder(part)
        except ValueError:
            outcomes.append(False)
            continue
        real = part.mask
        outcomes.append(torch.allclose(alone[real], full[egos, :width][real], rtol=1e-5, atol=1e-6))
    assert all(outcomes) == backbone_class(name).per_ego, outcomes


@pytest.mark.parametrize("role,in_features,out_features", ROLES)
@pytest.mark.parametrize("name", PER_EGO)
def test_grouped_encoding_equals_one_call(name, role, in_features, out_features, small_groups):
    rj, h = skewed_tokens(seed=1)
    tokens = h if in_features == 6 else rj
    assert width_groups.width_groups(tokens.mask) is not None, "the case must exercise the groups"
    encoder = backbone(name, role, in_features, out_features)
    features = tokens.features.clone().requires_grad_(True)
    reference = encoder(tokens.with_features(features))
    (reference_gradient,) = torch.autograd.grad(reference[tokens.mask].pow(2).sum(), features)
    grouped_features = tokens.features.clone().requires_grad_(True)
    grouped = width_groups.encode(encoder, TokenSet(grouped_features, tokens.mask, tokens.member, tokens.weight,
                                                    tokens.batch_size, tokens.num_robots))  # fmt: skip
    assert grouped.shape == reference.shape
    torch.testing.assert_close(grouped[tokens.mask], reference[tokens.mask], rtol=1e-5, atol=1e-6)
    (gradient,) = torch.autograd.grad(grouped[tokens.mask].pow(2).sum(), grouped_features)
    torch.testing.assert_close(gradient, reference_gradient, rtol=1e-4, atol=1e-6)


@pytest.mark.parametrize("slots", [1, 2, 3, 5, 8, 12])
@pytest.mark.parametrize("role,in_features,out_features", ROLES)
@pytest.mark.parametrize("name", ALL)
def test_ego_last_layout_changes_no_encoding_nor_gradient(name, role, in_features, out_features, slots):
    """Inside ``ego_last_layout`` (the width groups' layout for large teams) every registered
    backbone gives the encodings, input gradients and parameter gradients it gives outside,
    in float64 — whether it has an ego-last path (self-attention, 1 to 8 slots) or ignores it."""
    from lemurs.backbones.layers import ego_last_active, ego_last_layout

    generator = torch.Generator().manual_seed(slots)
    egos = 3 * ROBOTS
    mask = torch.rand(egos, slots, generator=generator) < 0.6
    mask[:, 0] = True
    member = (torch.arange(egos)[:, None] // ROBOTS) * ROBOTS + torch.randint(0, ROBOTS, (egos, slots), generator=generator)
    member[:, 0] = torch.arange(egos)
    features = torch.randn(egos, slots, in_features, generator=generator, dtype=torch.float64)
    weight = torch.rand(egos, slots, generator=generator, dtype=torch.float64)
    encoder = backbone(name, role, in_features, out_features).double()

    def run() -> tuple[torch.Tensor, ...]:
        leaf = features.clone().requires_grad_(True)
        encoded = encoder(TokenSet(leaf, mask, member, weight, 3, ROBOTS))
        loss = (encoded[mask] * torch.linspace(-1, 1, encoded[mask].numel(), dtype=torch.float64).view_as(encoded[mask])).sum()
        return (encoded[mask], *torch.autograd.grad(loss, [leaf, *encoder.parameters()]))

    token_major = run()
    with ego_last_layout():
        assert ego_last_active(slots) == (slots <= 8)
        ego_last = run()
    assert not ego_last_active(slots)
    for got, expected in zip(ego_last, token_major):
        torch.testing.assert_close(got, expected, rtol=1e-10, atol=1e-12)


def test_ego_last_layout_can_be_held_off():
    from lemurs.backbones.layers import ego_last_active, ego_last_layout

    with ego_last_layout(False, allowed=False):
        with ego_last_layout():  # what the width groups request
            assert not ego_last_active(4)
    with ego_last_layout():
        assert ego_last_active(4)


def test_backbones_that_read_neighbours_rows_are_never_grouped(small_groups):
    rj, _ = skewed_tokens()
    for name in sorted(set(ALL) - set(PER_EGO)):
        encoder = backbone(name, "R", 4, 16)
        torch.testing.assert_close(width_groups.encode(encoder, rj), encoder(rj), rtol=0, atol=0)


HEADS = [{"structure": "matched", "own_gains": True}, {"structure": "paper"}, {"energy_context": "pairwise"}]


@pytest.mark.parametrize("head", HEADS, ids=["matched-own-gains", "paper", "pairwise"])
@pytest.mark.parametrize("name", [name for name in PER_EGO if backbone_class(name).any_team_size])
def test_policy_flow_and_parameter_gradients_unchanged(name, head, small_groups):
    """The head on a large time-varying team: H, the flow and the parameter gradients with
    groups equal those of the head in one piece (``width_groups.disabled``)."""
    torch.manual_seed(0)
    policy = create_policy(name, "time_varying_swapping", robots=96, **head)
    state, goal = policy.task.sample_evaluation_initial(2, torch.Generator().manual_seed(3))
    mask = policy.neighbourhoods(state)[1]
    assert width_groups.width_groups(mask) is not None, "the case must exercise the groups"

    def flow_and_gradients():
        flow = policy.vector_field(state, goal, "robots")
        parameters = [p for p in policy.parameters() if p.requires_grad]
        gradients = torch.autograd.grad(flow.pow(2).mean(), parameters, allow_unused=True)
        energy = policy.energy(state, goal).detach()
        return energy, flow.detach(), [torch.zeros_like(p) if g is None else g for p, g in zip(parameters, gradients)]

    energy, flow, gradients = flow_and_gradients()
    with width_groups.disabled():
        reference_energy, reference_flow, reference_gradients = flow_and_gradients()
    torch.testing.assert_close(energy, reference_energy, rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(flow, reference_flow, rtol=1e-5, atol=1e-6)
    for gradient, reference in zip(gradients, reference_gradients):
        torch.testing.assert_close(gradient, reference, rtol=1e-4, atol=1e-6)


def test_rollout_bench_times_grouped_and_ungrouped_alike(small_groups):
    from lemurs.benchmarks.rollout import measure_case

    row = measure_case("time_varying_swapping", 64, 3, 1, "self_attention", None, 1, 2, ungrouped_too=True)
    assert row["finite"] and row["ungrouped_seconds"] > 0 and row["grouping_speedup"] > 0
    assert row["grouping_speedup"] == pytest.approx(row["ungrouped_seconds"] / row["seconds"])


def test_rollout_bench_times_the_two_layouts_alike(small_groups):
    from lemurs.benchmarks.rollout import measure_case

    row = measure_case("time_varying_swapping", 64, 3, 1, "self_attention", None, 1, 2, token_major_too=True)
    assert row["finite"] and row["token_major_seconds"] > 0
    assert row["ego_last_speedup"] == pytest.approx(row["token_major_seconds"] / row["seconds"])
