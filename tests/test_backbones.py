"""Registry-wide backbone tests: every registered backbone is picked up automatically.

Run with ``OMP_NUM_THREADS=1 pytest tests/test_backbones.py``.
"""

from __future__ import annotations

import copy

import pytest
import torch

from lemurs.backbones import BACKBONES, Backbone, TokenSet, backbone_class, create_backbone, list_backbones
from lemurs.head import create_policy
from lemurs.neighbourhood import energy_tokens, relative_states
from lemurs.tasks.graphs import padded_neighbourhoods
from lemurs.tasks import create_task, list_tasks

torch.set_num_threads(1)

ALL = list_backbones()
FIXED_SIZE = [name for name in ALL if not backbone_class(name).any_team_size]
ANY_SIZE = [name for name in ALL if backbone_class(name).any_team_size]
ROLES = [  # (role, in_features, out_features): method §3
    ("R", 4, 16),
    ("J", 4, 1),
    ("J", 4, 16),
    ("H", 6, 25),
]
PAPER_PARAMETERS = {"self_attention": 2208, "mlp": 4448, "gnn": 4448, "gnnsa": 4672}
TEAM = 4


def build_policy(name: str, task: str = "fixed_swapping", robots: int = TEAM, **options):
    """``create_policy`` plus the tie of roles that share parameters (GNNSA's attention).

    ``tie_roles`` is idempotent, so this stays correct once the head ties the roles itself.
    """
    policy = create_policy(name, task, robots=robots, **options)
    tie = getattr(backbone_class(name), "tie_roles", None)
    if tie is not None:
        tie(policy.r_encoder, policy.j_encoder, policy.h_encoder)
    return policy


def real_tokens(task_name: str, robots: int, batch: int = 3, seed: int = 0) -> tuple[TokenSet, TokenSet]:
    """R/J and H token sets of random starts, on the task's own communication graph."""
    task = create_task(task_name, robots=robots)
    state, goal = task.sample_initial(batch, torch.Generator().manual_seed(seed))
    member, mask, weight = padded_neighbourhoods(task.graph(state))
    relative = relative_states(state, goal, member, mask)
    rj = TokenSet(relative, mask, member, weight.to(state.dtype), batch, robots)
    return rj, rj.with_features(energy_tokens(relative, mask))


def build_backbone(name: str, in_features: int, out_features: int, role: str, robots: int = TEAM) -> Backbone:
    return create_backbone(name, in_features=in_features, out_features=out_features, role=role, team_size=robots)


def windows(policy, batch: int = 6, steps: int = 4, seed: int = 0):
    """A tiny batch of demonstration windows of the policy's task (expert rollouts)."""
    state, goal = policy.task.sample_initial(batch, torch.Generator().manual_seed(seed))
    return state, goal, policy.task.simulate_expert(state, goal, steps)


# -- every backbone -----------------------------------------------------------------------
@pytest.mark.parametrize("task_name", list_tasks())
@pytest.mark.parametrize("role,in_features,out_features", ROLES)
@pytest.mark.parametrize("name", ALL)
def test_forward_shapes(name, role, in_features, out_features, task_name):
    torch.manual_seed(0)
    rj, h = real_tokens(task_name, TEAM)
    tokens = h if in_features == 6 else rj
    backbone = build_backbone(name, in_features, out_features, role)
    encoding = backbone(tokens)
    assert encoding.shape == (tokens.num_egos, tokens.num_slots, out_features)
    assert torch.isfinite(encoding).all()
    real = encoding[tokens.mask]
    assert real.abs().sum() > 0, "the encodings of the real tokens are all zero"
    # the encodings depend on the tokens
    moved = backbone(tokens.with_features(tokens.features * 1.5))
    assert not torch.allclose(moved[tokens.mask], real)


@pytest.mark.parametrize("name", ALL)
def test_rollout_gradients_are_finite_for_every_parameter(name):
    torch.manual_seed(0)
    policy = build_policy(name)
    state, goal, target = windows(policy, batch=3)
    loss = (policy.rollout(state, goal, target.shape[0] - 1) - target).pow(2).mean()
    loss.backward()
    for parameter_name, parameter in policy.named_parameters():
        assert parameter.grad is not None, f"{parameter_name} gets no gradient through the rollout"
        assert torch.isfinite(parameter.grad).all(), f"{parameter_name} has a non-finite gradient"
    for encoder in (policy.r_encoder, policy.j_encoder, policy.h_encoder):
        norm = sum(p.grad.pow(2).sum() for p in encoder.parameters() if p.grad is not None)
        assert norm > 0, f"the {encoder.role} encoder gets a zero gradient"


@pytest.mark.parametrize("name", ALL)
def test_one_adam_step_lowers_the_rollout_loss(name):
    torch.manual_seed(0)
    policy = build_policy(name)
    state, goal, target = windows(policy, batch=8)
    steps = target.shape[0] - 1

    def loss() -> torch.Tensor:
        return (policy.rollout(state, goal, steps) - target).pow(2).mean()

    optimizer = torch.optim.Adam(policy.parameters(), lr=1e-3)
    before = loss()
    optimizer.zero_grad()
    before.backward()
    optimizer.step()
    with torch.no_grad():
        after = loss()
    assert after < before.detach(), f"{name}: loss {before.item():.6g} -> {after.item():.6g}"


@pytest.mark.parametrize("name", ALL)
def test_reset_parameters_redraws_every_weight(name):
    torch.manual_seed(0)
    backbone = build_backbone(name, 4, 16, "R")
    fresh = build_backbone(name, 4, 16, "R")
    with torch.no_grad():
        for parameter in backbone.parameters():
            parameter.fill_(0.3)
    torch.manual_seed(1)
    backbone.reset_parameters()
    first = {k: v.clone() for k, v in backbone.state_dict().items()}
    for key, value in first.items():
        assert not torch.all(value == 0.3), f"reset_parameters leaves {key} untouched"
        reference = fresh.state_dict()[key]
        if value.numel() >= 16 and reference.std() > 0:
            ratio = (value.std() / reference.std()).item()
            assert 0.5 < ratio < 2.0, f"{key} is not redrawn from its initial distribution (std ratio {ratio:.3g})"
    torch.manual_seed(1)
    backbone.reset_parameters()
    for key, value in backbone.state_dict().items():
        assert torch.equal(value, first[key]), f"{key}: reset_parameters does not draw from torch's generator"
    torch.manual_seed(2)
    backbone.reset_parameters()
    drawn = [key for key, value in backbone.state_dict().items() if value.std() > 0 or value.abs().sum() > 0]
    assert any(not torch.equal(backbone.state_dict()[key], first[key]) for key in drawn)


@pytest.mark.parametrize("name", ALL)
def test_policy_is_deterministic_and_survives_deepcopy(name):
    torch.manual_seed(0)
    policy = build_policy(name)
    state, goal, _ = windows(policy, batch=2)
    control = policy.control(state, goal)
    assert torch.equal(control, policy.control(state, goal))
    clone = copy.deepcopy(policy)
    assert clone.num_parameters() == policy.num_parameters()
    assert torch.allclose(clone.control(state, goal), control, atol=1e-6)


@pytest.mark.parametrize("name", ALL)
def test_two_hop_neighbourhoods_run(name):
    torch.manual_seed(0)
    policy = build_policy(name, robots=8, hops=2)
    state, goal, target = windows(policy, batch=2, steps=2)
    trajectory = policy.rollout(state, goal, 2)
    assert trajectory.shape == target.shape and torch.isfinite(trajectory).all()
    rj, _ = policy.tokens(state, goal)
    assert rj.num_slots == 5  # ring: i and i ± 1, i ± 2


# -- team sizes -------------------------------------------------------------------------------
@pytest.mark.parametrize("name", FIXED_SIZE)
def test_fixed_size_backbones_refuse_another_team_size(name):
    backbone = build_backbone(name, 4, 16, "R", robots=TEAM)
    rj, _ = real_tokens("flocking", 6)
    with pytest.raises(ValueError, match=rf"built for teams of {TEAM} robots.*team of 6"):
        backbone(rj)
    policy = build_policy(name, "flocking")
    state, goal = policy.task.with_robots(6).sample_initial(2, torch.Generator().manual_seed(0))
    with pytest.raises(ValueError, match=rf"{TEAM} robots"):
        policy.control(state, goal)


@pytest.mark.parametrize("name", FIXED_SIZE)
def test_fixed_size_backbones_need_a_team_size(name):
    with pytest.raises(ValueError, match="team_size"):
        create_backbone(name, in_features=4, out_features=16, role="R")
    with pytest.raises(ValueError, match="team_size"):
        create_backbone(name, in_features=4, out_features=16, role="R", team_size=0)


@pytest.mark.parametrize("name", ANY_SIZE)
def test_any_size_backbones_run_a_team_of_another_size(name):
    torch.manual_seed(0)
    policy = build_policy(name, "flocking")
    state, goal = policy.task.with_robots(7).sample_initial(2, torch.Generator().manual_seed(0))
    control = policy.control(state, goal)
    assert control.shape == (2, 7, 2) and torch.isfinite(control).all()


def test_the_registry_holds_the_paper_models_and_the_graph_backbones():
    assert {"self_attention", "mlp", "gnn", "gnnsa"} <= set(ALL)
    assert {"mlp", "gnn", "gnnsa"} <= set(FIXED_SIZE)
    assert len(ANY_SIZE) >= 3, ANY_SIZE
    for name in FIXED_SIZE:
        assert backbone_class(name).default_j_form == "general"


# -- parameter counts (paper Sec. Results, Appendix) ------------------------------------------------
@pytest.mark.parametrize("name,count", sorted(PAPER_PARAMETERS.items()))
def test_paper_parameter_counts(name, count):
    assert build_policy(name).num_parameters() == count


def test_baseline_layer_sizes():
    # R and J: (4n) x (16n); H: (6n) x (25n) (paper Appendix)
    policy = build_policy("mlp", robots=6)
    assert policy.r_encoder.layer.weight.shape == (16 * 6, 4 * 6)
    assert policy.j_encoder.layer.weight.shape == (16 * 6, 4 * 6)
    assert policy.h_encoder.layer.weight.shape == (25 * 6, 6 * 6)


# -- the baselines' structure -------------------------------------------------------------------------
def test_mlp_places_tokens_by_robot_index_relative_to_the_ego():
    from lemurs.backbones.layers import place_in_team_slots, team_slots

    rj, _ = real_tokens("fixed_swapping", 6, batch=2)
    placed = place_in_team_slots(rj.features, team_slots(rj), 6)
    for ego in range(rj.num_egos):
        robot = ego % 6
        for slot in range(rj.num_slots):
            if rj.mask[ego, slot]:
                k = (int(rj.member_robot[ego, slot]) - robot) % 6
                assert torch.equal(placed[ego, k], rj.features[ego, slot])
        # ring neighbours i - 1 and i + 1 sit in slots n - 1 and 1; the others are zero tokens
        assert placed[ego, 2:5].abs().sum() == 0


def test_gnn_shift_is_the_adjacency_of_the_neighbourhood_in_relative_slots():
    from lemurs.backbones.layers import relative_graph_shift

    rj, _ = real_tokens("time_varying_swapping", 6, batch=2, seed=3)
    shift = relative_graph_shift(rj)
    dense = torch.zeros(2 * 6, 6)
    for ego in range(rj.num_egos):
        for slot in range(rj.num_slots):
            if rj.mask[ego, slot]:
                dense[ego, rj.member_robot[ego, slot]] = rj.weight[ego, slot]
    for ego in range(rj.num_egos):
        team, robot = divmod(ego, 6)
        inside = {int(m) for m in rj.member_robot[ego][rj.mask[ego]]}
        for k in range(6):
            for l in range(6):
                a, b = (robot + k) % 6, (robot + l) % 6
                expected = dense[team * 6 + a, b] if a in inside and b in inside else 0.0
                assert shift[ego, k, l] == pytest.approx(float(expected))


def test_gnn_encodings_depend_only_on_the_neighbourhood():
    torch.manual_seed(0)
    rj, _ = real_tokens("fixed_swapping", 6, batch=1)
    backbone = build_backbone("gnn", 4, 16, "R", robots=6)
    encoding = backbone(rj)
    # ego 0's neighbourhood is {0, 1, 5}; change the tokens of the other egos only
    features = rj.features.clone()
    features[1:] += torch.randn_like(features[1:])
    changed = backbone(rj.with_features(features))
    assert torch.allclose(changed[0], encoding[0], atol=1e-7)
    assert not torch.allclose(changed[1:], encoding[1:])


def test_gnn_refuses_a_token_set_without_whole_teams():
    rj, _ = real_tokens("fixed_swapping", TEAM, batch=1)
    one_robot = TokenSet(rj.features[:1], rj.mask[:1], rj.member[:1], rj.weight[:1], 1, TEAM)
    assert build_backbone("mlp", 4, 16, "R")(one_robot).shape == (1, rj.num_slots, 16)
    with pytest.raises(ValueError, match="whole teams"):
        build_backbone("gnn", 4, 16, "R")(one_robot)


# -- GNNSA: one attention layer shared by R, J and H ----------------------------------------------------
def test_gnnsa_attention_is_owned_by_r_and_shared_with_j_and_h():
    policy = build_policy("gnnsa")
    r, j, h = policy.r_encoder, policy.j_encoder, policy.h_encoder
    assert r.owns_attention and not j.owns_attention and not h.owns_attention
    assert j.attention is r.attention and h.attention is r.attention
    keys = list(policy.state_dict())
    assert any(k.startswith("r_encoder.attention.") for k in keys)
    assert not any(k.startswith(("j_encoder.attention", "h_encoder.attention")) for k in keys)
    assert sum(p.numel() for p in r.attention.parameters()) == 3 * 8 * 4 + 8 * 16
    # the J and H paths train the shared layer
    rj, h_tokens = policy.tokens(*windows(policy, batch=2)[:2])
    for encoder, tokens in ((j, rj), (h, h_tokens)):
        policy.zero_grad()
        encoder(tokens).pow(2).sum().backward()
        assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in r.attention.parameters())
    # a tied copy keeps the sharing; a J reset leaves the R instance's layer alone
    clone = copy.deepcopy(policy)
    assert clone.j_encoder.attention is clone.r_encoder.attention is not r.attention
    before = [p.clone() for p in r.attention.parameters()]
    j.reset_parameters()
    assert all(torch.equal(a, b) for a, b in zip(before, r.attention.parameters()))
    # weights move between two tied policies with a strict state_dict
    other = build_policy("gnnsa")
    other.load_state_dict(policy.state_dict(), strict=True)
    state, goal, _ = windows(policy, batch=2)
    assert torch.allclose(other.control(state, goal), policy.control(state, goal), atol=1e-6)


def test_gnnsa_attention_weights_the_graph_shift_only_on_its_edges():
    from lemurs.backbones.layers import relative_graph_shift

    torch.manual_seed(0)
    rj, _ = real_tokens("time_varying_swapping", 6, batch=2, seed=3)
    backbone = build_backbone("gnnsa", 4, 16, "R", robots=6)
    weighted = backbone.shift(rj)
    plain = relative_graph_shift(rj)
    assert weighted.shape == plain.shape == (12, 6, 6)
    assert torch.all(weighted[plain == 0] == 0)
    assert not torch.allclose(weighted, plain)
    # the attention sees the ego's neighbourhood only: tokens of other egos do not matter
    features = rj.features.clone()
    features[1:] += 1.0
    assert torch.allclose(backbone.shift(rj.with_features(features))[0], weighted[0], atol=1e-7)


def test_gnnsa_attention_is_the_self_token_row_of_the_self_attention_layer():
    from lemurs.backbones.gnnsa import self_token_attention
    from lemurs.backbones.layers import SelfAttentionLayer

    torch.manual_seed(0)
    rj, _ = real_tokens("flocking", 8, batch=2, seed=1)
    assert not rj.mask.all()  # padding present
    layer = SelfAttentionLayer(4, 8, 16)
    assert torch.allclose(self_token_attention(layer, rj.features, rj.mask), layer(rj.features, rj.mask)[:, 0], atol=1e-6)


def test_a_lone_ego_encodes_as_with_a_masked_slot_beside_it():
    """The one-slot shortcut of the attention layer against the masked attention over two slots."""
    from lemurs.backbones.layers import SelfAttentionLayer

    torch.manual_seed(0)
    layer = SelfAttentionLayer(6, 8, 25).double()
    alone = torch.randn(7, 1, 6, dtype=torch.float64, requires_grad=True)
    padded = torch.cat([alone, torch.randn(7, 1, 6, dtype=torch.float64)], dim=1)
    mask = torch.tensor([[True, False]] * 7)
    shortcut, general = layer(alone, torch.ones(7, 1, dtype=torch.bool)), layer(padded, mask)[:, :1]
    assert torch.allclose(shortcut, general, rtol=1e-12, atol=1e-14)
    weights = torch.randn_like(shortcut)
    first = torch.autograd.grad((shortcut * weights).sum(), [alone, *layer.parameters()])
    second = torch.autograd.grad((general * weights).sum(), [alone, *layer.parameters()])
    for a, b in zip(first, second):
        assert torch.allclose(a, b, rtol=1e-10, atol=1e-12)


def test_gnnsa_tie_roles_checks_its_arguments():
    from lemurs.backbones.gnnsa import GNNSA

    r, j = build_backbone("gnnsa", 4, 16, "R"), build_backbone("gnnsa", 4, 16, "J")
    with pytest.raises(ValueError, match="teams of 4, 4 and 6 robots"):
        GNNSA.tie_roles(r, j, build_backbone("gnnsa", 6, 25, "H", robots=6))
    with pytest.raises(TypeError, match="three GNNSA instances, got a MLP"):
        GNNSA.tie_roles(r, j, build_backbone("mlp", 6, 25, "H"))


# -- options of the graph backbones ----------------------------------------------------------------
@pytest.mark.parametrize("name", [n for n in ("graph_transformer", "message_passing") if n in BACKBONES])
def test_graph_backbones_reject_bad_options(name):
    with pytest.raises(ValueError, match="valid patterns: complete, star"):
        create_backbone(name, in_features=4, out_features=16, pattern="ring")
    with pytest.raises(ValueError, match="layers must be a positive integer"):
        create_backbone(name, in_features=4, out_features=16, layers=0)


@pytest.mark.parametrize("name", [n for n in ("graph_transformer", "message_passing") if n in BACKBONES])
@pytest.mark.parametrize("pattern", ["complete", "star"])
def test_graph_backbones_are_equivariant_to_the_order_of_the_neighbours(name, pattern):
    torch.manual_seed(0)
    rj, _ = real_tokens("flocking", 8, batch=2, seed=1)
    backbone = create_backbone(name, in_features=4, out_features=16, pattern=pattern)
    encoding = backbone(rj)
    # reverse the neighbour slots of every ego (slot 0 stays the self token)
    order = torch.arange(rj.num_slots)
    flipped = torch.cat([order[:1], order[1:].flip(0)])
    permuted = TokenSet(rj.features[:, flipped], rj.mask[:, flipped], rj.member[:, flipped], rj.weight[:, flipped], 2, 8)
    assert torch.allclose(backbone(permuted)[:, flipped], encoding, atol=1e-6)


def test_attention_softmax_hand_worked():
    from lemurs.backbones.layers import softmax_last

    scores = torch.tensor([[0.0, float(torch.log(torch.tensor(3.0))), float("-inf")], [50.0, 50.0, 50.0]])
    expected = torch.tensor([[0.25, 0.75, 0.0], [1 / 3, 1 / 3, 1 / 3]])
    torch.testing.assert_close(softmax_last(scores), expected)
    # its gradient is softmax's, checked by finite differences in float64
    x = torch.randn(4, 3, 3, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(softmax_last, (x,))
    assert torch.autograd.gradgradcheck(softmax_last, (x,))


def test_gnnsa_attends_once_per_token_set_and_never_to_other_features():
    """R and J share one attention layer and one token set: the second encoder reuses the
    first's attention; a token set with other features (sharing the cache) does not."""
    policy = build_policy("gnnsa")
    rj, _ = real_tokens("fixed_swapping", TEAM, seed=2)

    def fresh(features):
        return TokenSet(features, rj.mask, rj.member, rj.weight, rj.batch_size, rj.num_robots)

    policy.j_encoder(rj)  # fills the cache
    torch.testing.assert_close(policy.r_encoder(rj), policy.r_encoder(fresh(rj.features)), rtol=0, atol=0)
    other = rj.with_features(rj.features * 0.5)  # same cache, other features
    torch.testing.assert_close(policy.r_encoder(other), policy.r_encoder(fresh(rj.features * 0.5)), rtol=0, atol=0)
