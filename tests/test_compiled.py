"""The compiled head (``lemurs.compiled``) against eager, the independent reference.

Cold compiles take about a minute each on 2 CPU cores, so the default suite compiles one small
case; the matrix over every registered backbone, both head structures and the head's options
is marked ``slow`` (``pytest -m slow tests/test_compiled.py``). The functional field itself
(``torch.func.grad`` for ∇H) and the fixed-size token graphs are checked eager for every
backbone, at no compile cost.
"""

from __future__ import annotations

import math
import warnings

import pytest
import torch
from torchdiffeq import odeint

from lemurs import compiled
from lemurs.backbones import list_backbones
from lemurs.backbones.base import TokenSet
from lemurs.head import STRUCTURES, create_policy
from lemurs.tasks import create_task, list_tasks
from lemurs.vector_field import ClosedLoop

ROBOTS = 4
BATCH = 3
WINDOW_STEPS = 3
TIME_VARYING = [name for name in list_tasks() if create_task(name).time_varying]  # picked up from the registry


def _pair(backbone: str, structure: str = "matched", task: str = "fixed_swapping", **options):
    """A compiled policy and an eager one with the same weights (float64)."""
    torch.manual_seed(0)
    eager = create_policy(backbone, task, robots=ROBOTS, structure=structure, **options).double()
    fast = create_policy(backbone, task, robots=ROBOTS, structure=structure, compile=True, **options).double()
    fast.load_state_dict(eager.state_dict())
    state, goal = eager.task.sample_initial(BATCH, torch.Generator().manual_seed(1))
    return eager, fast, state.double(), goal.double()


def _loss_and_gradients(policy, state, goal, steps=WINDOW_STEPS):
    trajectory = policy.rollout(state, goal, steps)
    loss = trajectory[1:].pow(2).sum((-1, -2)).mean()
    parameters = list(policy.parameters())
    gradients = torch.autograd.grad(loss, parameters, allow_unused=True)
    return loss, [torch.zeros_like(p) if g is None else g for p, g in zip(parameters, gradients)]


def assert_compiled_matches_eager(
    backbone: str, structure: str = "matched", task: str = "fixed_swapping", steps: int = WINDOW_STEPS,
    no_grad_too: bool = True, **options,
):  # fmt: skip
    eager, fast, state, goal = _pair(backbone, structure, task, **options)
    with warnings.catch_warnings():
        warnings.simplefilter("error", compiled.CompileFallbackWarning)
        fast_loss, fast_gradients = _loss_and_gradients(fast, state, goal, steps)
    checks = compiled.compiled_state(fast)
    kind = checks.checked if fast.task.time_varying else checks.windows_checked  # fixed graph: one window
    assert kind == {True} and checks.fallback is None
    eager_loss, eager_gradients = _loss_and_gradients(eager, state, goal, steps)
    torch.testing.assert_close(fast_loss, eager_loss, rtol=1e-9, atol=0)
    for fast_gradient, eager_gradient in zip(fast_gradients, eager_gradients):
        torch.testing.assert_close(fast_gradient, eager_gradient, rtol=1e-8, atol=1e-12)
    if not no_grad_too:
        return
    with torch.no_grad():  # no-grad rollouts (validation, evaluation) run compiled too
        torch.testing.assert_close(fast.rollout(state, goal, steps), eager.rollout(state, goal, steps))
    assert kind == {True, False}


# -- no compile: the functional field and the fixed-size token graphs, every backbone -----------


@pytest.mark.parametrize("structure", STRUCTURES)
@pytest.mark.parametrize("backbone", list_backbones())
def test_functional_field_matches_vector_field(backbone: str, structure: str) -> None:
    """``closed_loop_field`` (∇H by torch.func.grad) equals ``vector_field`` and its gradients, eager."""
    eager, _, state, goal = _pair(backbone, structure, "time_varying_swapping")
    state = state.requires_grad_(True)
    member, mask, weight = eager.neighbourhoods(state)
    field = compiled.closed_loop_field(eager, "robots", state, goal, member, mask, weight)
    reference = eager.vector_field(state, goal)
    torch.testing.assert_close(field, reference, rtol=1e-10, atol=1e-12)
    probe = torch.randn_like(reference)
    parameters = [state, *eager.parameters()]
    ours = torch.autograd.grad((field * probe).sum(), parameters, allow_unused=True)
    theirs = torch.autograd.grad((reference * probe).sum(), parameters, allow_unused=True)
    for mine, expected in zip(ours, theirs):
        if expected is None:
            assert mine is None or not mine.any()
        else:
            torch.testing.assert_close(mine, expected, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("backbone", list_backbones())
def test_euler_window_is_the_euler_rollout(backbone: str) -> None:
    """``euler_window`` (a short rollout as one function, what a training window compiles to)
    equals torchdiffeq's Euler over the eager vector field, values and parameter gradients."""
    eager, _, state, goal = _pair(backbone, "matched")
    times = torch.arange(WINDOW_STEPS + 1, dtype=state.dtype) * eager.task.step
    member, mask, weight = eager.neighbourhoods(state)
    window = compiled.euler_window(eager, "robots", state.requires_grad_(True), goal, times, member, mask, weight)
    reference = odeint(ClosedLoop(eager, goal, "robots"), state, times, method="euler")
    torch.testing.assert_close(window, reference, rtol=1e-12, atol=1e-12)
    parameters = list(eager.parameters())
    ours = torch.autograd.grad(window[1:].pow(2).sum(), parameters, allow_unused=True)
    theirs = torch.autograd.grad(reference[1:].pow(2).sum(), parameters, allow_unused=True)
    for mine, expected in zip(ours, theirs):
        if expected is None:
            assert mine is None or not mine.any()
        else:
            torch.testing.assert_close(mine, expected, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("backbone", ["gnnsa", "graph_transformer"])
def test_padding_slot_buckets_change_nothing(backbone: str) -> None:
    eager, _, state, goal = _pair(backbone, "matched", "time_varying_swapping")
    member, mask, weight = eager.neighbourhoods(state)
    padded = (torch.cat([member, member[:, :1]], 1), torch.cat([mask, mask[:, :1] & False], 1), torch.cat([weight, 0 * weight[:, :1]], 1))
    assert compiled.bucketed_slots(*padded)[0].shape[1] == padded[0].shape[1] + padded[0].shape[1] % 2
    reference = compiled.closed_loop_field(eager, "robots", state, goal, member, mask, weight)
    field = compiled.closed_loop_field(eager, "robots", state, goal, *compiled.bucketed_slots(*padded))
    torch.testing.assert_close(field, reference, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("pattern", ["complete", "star"])
def test_fixed_size_token_graph_aggregates_as_the_masked_one(pattern: str, monkeypatch: pytest.MonkeyPatch) -> None:
    """The compile-friendly token graph gives every real token the encodings of the masked one."""
    from lemurs.backbones import create_backbone

    torch.manual_seed(0)
    mask = torch.tensor([[True, True, False, False], [True, True, True, True], [True, False, False, False]])
    features = torch.randn(3, 4, 4, dtype=torch.float64) * mask.unsqueeze(-1)
    member = torch.arange(3).unsqueeze(1).expand(3, 4)
    for name in ("graph_transformer", "message_passing"):
        encoder = create_backbone(name, in_features=4, out_features=5, pattern=pattern).double()
        reference = encoder(TokenSet(features, mask, member, mask.double(), 1, 3))
        monkeypatch.setattr(torch.compiler, "is_compiling", lambda: True)
        fixed = encoder(TokenSet(features, mask, member, mask.double(), 1, 3))
        monkeypatch.undo()
        torch.testing.assert_close(fixed[mask], reference[mask], rtol=1e-12, atol=1e-12)


def test_compile_forms_of_the_backbones_match_eager(monkeypatch: pytest.MonkeyPatch) -> None:
    """What the backbones compute differently under compile (broadcast attention products, the
    mask-free GNN adjacency) equals their eager encodings."""
    for backbone in list_backbones():
        policy, _, state, goal = _pair(backbone, "paper", "time_varying_swapping")
        rj, energy = policy.token_sets(state, goal)
        reference = [policy.r_encoder(rj), policy.h_encoder(energy.tokens)]
        monkeypatch.setattr(torch.compiler, "is_compiling", lambda: True)
        rj, energy = policy.token_sets(state, goal)
        under_compile = [policy.r_encoder(rj), policy.h_encoder(energy.tokens)]
        monkeypatch.undo()
        for mine, expected in zip(under_compile, reference):
            torch.testing.assert_close(mine[rj.mask], expected[rj.mask], rtol=1e-12, atol=1e-12)


def test_forced_mismatch_falls_back_to_eager_with_a_warning(monkeypatch: pytest.MonkeyPatch) -> None:
    """A compiled field that disagrees with eager is caught on the first rollout: one-line
    warning, the eager rollout returned, eager from then on."""
    eager, fast, state, goal = _pair("self_attention")

    monkeypatch.setattr(compiled, "compile_function", lambda function, dynamic=None: lambda *inputs: 1.01 * function(*inputs))
    with pytest.warns(compiled.CompileFallbackWarning, match="differs from eager") as caught:
        trajectory = fast.rollout(state, goal, WINDOW_STEPS)
    assert len(caught) == 1 and "\n" not in str(caught[0].message)
    assert compiled.compiled_state(fast).fallback is not None
    torch.testing.assert_close(trajectory, eager.rollout(state, goal, WINDOW_STEPS))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        torch.testing.assert_close(fast.rollout(state, goal, WINDOW_STEPS), eager.rollout(state, goal, WINDOW_STEPS))


def test_compile_error_falls_back_to_eager(monkeypatch: pytest.MonkeyPatch) -> None:
    eager, fast, state, goal = _pair("self_attention")

    def broken(function, dynamic=None):
        def compiled_function(*inputs):
            raise RuntimeError("backend exploded\nsecond line")

        return compiled_function

    monkeypatch.setattr(compiled, "compile_function", broken)
    with pytest.warns(compiled.CompileFallbackWarning, match="failed to compile .RuntimeError: backend exploded.") as caught:
        with torch.no_grad():
            trajectory = fast.rollout(state, goal, WINDOW_STEPS)
    assert "\n" not in str(caught[0].message)
    with torch.no_grad():
        torch.testing.assert_close(trajectory, eager.rollout(state, goal, WINDOW_STEPS))


def test_inductor_cache_is_ours_unless_the_user_chose_one(monkeypatch: pytest.MonkeyPatch, tmp_path) -> None:
    """Importing Lightning asks Inductor for its folder, which writes torch's temporary default
    into the environment; the compiled head still caches under ``~/.cache/lemurs/inductor``,
    and a folder the user set is kept."""
    from torch._inductor.runtime.runtime_utils import cache_dir

    monkeypatch.delenv(compiled.CACHE_ENVIRONMENT, raising=False)
    torch_default = cache_dir()  # what `import lightning` does
    assert torch_default != compiled.DEFAULT_CACHE
    assert compiled.use_inductor_cache() == compiled.DEFAULT_CACHE
    assert cache_dir() == compiled.DEFAULT_CACHE  # where Inductor now writes

    monkeypatch.setenv(compiled.CACHE_ENVIRONMENT, str(tmp_path))
    assert compiled.use_inductor_cache() == str(tmp_path)


def test_training_check_uses_the_loss_and_leaves_gradients_alone(monkeypatch: pytest.MonkeyPatch) -> None:
    """``check_training_loss`` compares the given loss; ``.grad`` stays as it was."""
    monkeypatch.setattr(compiled, "compile_function", lambda function, dynamic=None: function)
    _, fast, state, goal = _pair("mlp", "paper")
    losses = []

    def loss_of():
        losses.append(fast.rollout(state, goal, WINDOW_STEPS).pow(2).mean())
        return losses[-1]

    assert compiled.check_training_loss(fast, loss_of)
    assert len(losses) == 2 and all(p.grad is None for p in fast.parameters())
    assert compiled.check_training_loss(fast, loss_of) and len(losses) == 2  # once


# -- real compiles -------------------------------------------------------------------------


def test_compiled_matches_eager_small_case() -> None:
    """One real compile in the default suite: a one-layer self-attention head, float64, a
    two-step training window (the cold compile grows with the steps of a window; the no-grad
    graphs are compiled in the slow matrix)."""
    assert_compiled_matches_eager("self_attention", steps=2, no_grad_too=False, backbone_options={"hidden_features": ()})


def test_compile_function_uses_the_cpp_wrapper_without_gradients_only(monkeypatch: pytest.MonkeyPatch) -> None:
    """One compilation per grad mode: calls without gradients go to the one with Inductor's C++
    wrapper, calls with gradients to the default (Python-wrapper) one."""
    made: list[dict] = []

    def fake_compile(function, **settings):
        made.append(settings.get("options") or {})
        tag = len(made)
        return lambda *inputs: (tag, function(*inputs))

    monkeypatch.setattr(torch, "compile", fake_compile)
    function = compiled.compile_function(lambda value: value + 1)
    assert sorted(bool(options.get("cpp_wrapper")) for options in made) == [False, True]
    cpp_tag = 1 + [bool(options.get("cpp_wrapper")) for options in made].index(True)
    with torch.no_grad():
        tag, value = function(torch.ones(()))
    assert tag == cpp_tag and float(value) == 2.0
    tag, _ = function(torch.ones(()))
    assert tag != cpp_tag


def test_compiled_no_grad_rollout_matches_eager_small_case() -> None:
    """A no-grad compiled rollout (the C++-wrapper graphs: evaluation, closed-loop validation),
    a fixed-graph window and the per-step field of a longer rollout, against eager."""
    eager, fast, state, goal = _pair("self_attention", backbone_options={"hidden_features": ()})
    with warnings.catch_warnings(), torch.no_grad():
        warnings.simplefilter("error", compiled.CompileFallbackWarning)
        short = fast.rollout(state, goal, 2)
        long = fast.rollout(state, goal, compiled.UNROLL_MAX_STEPS + 1)
        torch.testing.assert_close(short, eager.rollout(state, goal, 2), rtol=1e-9, atol=1e-12)
        torch.testing.assert_close(long, eager.rollout(state, goal, compiled.UNROLL_MAX_STEPS + 1), rtol=1e-9, atol=1e-12)
    checks = compiled.compiled_state(fast)
    assert checks.fallback is None and checks.checked == {False} and checks.windows_checked == {False}


@pytest.mark.slow
@pytest.mark.parametrize("structure", STRUCTURES)
@pytest.mark.parametrize("backbone", list_backbones())
def test_compiled_matches_eager_every_backbone(backbone: str, structure: str) -> None:
    assert_compiled_matches_eager(backbone, structure)


@pytest.mark.slow
@pytest.mark.parametrize(
    "options",
    [
        {"energy_context": "pairwise"},
        {"own_gains": True},
        {"damping_floor": 0.3},
        {"structure": "paper", "j_form": "general"},
    ],
    ids=["pairwise", "own_gains", "damping_floor", "paper_general_j"],
)
def test_compiled_matches_eager_options_on_a_time_varying_graph(options: dict) -> None:
    """Time-varying swapping: neighbourhoods change size along the rollout, one dynamic graph."""
    assert_compiled_matches_eager("self_attention", task="time_varying_swapping", **options)


# -- training and the benchmarks, with the compile itself replaced by the eager functional field --


@pytest.fixture
def uncompiled_field(monkeypatch: pytest.MonkeyPatch) -> None:
    """The compiled path's plumbing without the compile (seconds instead of minutes)."""
    monkeypatch.setattr(compiled, "compile_function", lambda function, dynamic=None: function)


def test_training_step_checks_the_loss_once(uncompiled_field: None) -> None:
    from lemurs.benchmarks.train_step import expert_windows
    from lemurs.training import LemursModule

    module = LemursModule(backbone="gnn", structure="paper", compile=True)
    assert "compile" not in module.policy.config  # an execution choice, not part of the model
    batch = expert_windows("fixed_swapping", 4, 3, 4)
    with warnings.catch_warnings():
        warnings.simplefilter("error", compiled.CompileFallbackWarning)
        warnings.filterwarnings("ignore", message=".*self.trainer.*")  # no Trainer: logging is a no-op
        loss = module.training_step(batch, 0)
    checks = compiled.compiled_state(module.policy)
    assert checks.loss_checked and checks.windows_checked == {True} and checks.checked == set()  # a window, fixed graph
    eager = LemursModule(backbone="gnn", structure="paper")
    eager.load_state_dict(module.state_dict())
    torch.testing.assert_close(loss, eager.compute_loss(batch, training=True)[0], rtol=1e-5, atol=0)


@pytest.mark.parametrize("suite", ["backbones", "train-step", "rollout", "finetune"])
def test_bench_suites_report_compiled_rows(suite: str, uncompiled_field: None, tmp_path) -> None:
    import json

    from lemurs.bench import main as bench
    from lemurs.checkpoints import save_policy

    output = tmp_path / "bench.json"
    common = ["--repeats", "1", "--in-process", "--json", str(output), "--compile"]
    short = create_policy("self_attention", "fixed_swapping", robots=4, task_options={"samples": 12})
    checkpoint = str(save_policy(short, tmp_path / "short.ckpt"))
    options = {
        "backbones": ["--backbones", "mlp", "--batch", "3", "--robots", "4", "--structures", "matched", "paper", "--warmup", "0"],
        "train-step": ["--batch", "3", "4", "--structures", "paper", "--warmup", "0"],
        "rollout": ["--robots", "6", "--steps", "3", "--tasks", "time_varying_swapping", "--eager-too"],
        "finetune": ["--checkpoints", checkpoint, "--robots", "4", "6", "--trials", "2"],
    }[suite]
    assert bench([suite, *common, *options]) == 0
    rows = json.loads(output.read_text())["rows"]
    compiled_rows = [row for row in rows if row["mode"] == "compiled"]
    if suite == "finetune":  # the same step both ways: the same objective
        assert [row["rollouts"] for row in rows] == ["eager", "compiled"] and compiled_rows[0]["first_step_s"] > 0
        assert compiled_rows[0]["objective_rel_diff"] < 1e-5 and compiled_rows[0]["speedup"] > 0
        return
    assert compiled_rows and all(row["fallback"] == "no" and row["compile_s"] > 0 and row["speedup"] > 0 for row in compiled_rows)
    if suite != "rollout":
        assert len(rows) == 2 * len(compiled_rows)  # eager beside every compiled row


@pytest.mark.parametrize("robots", [6, 66])
@pytest.mark.parametrize("task", TIME_VARYING)
def test_time_varying_neighbourhoods_inside_the_compiled_field(uncompiled_field: None, task: str, robots: int) -> None:
    """A compiled no-grad time-varying rollout builds its disk neighbourhoods inside the compiled
    call (teams of up to 64): the start-up check evaluates in two slots and again wider where a
    neighbourhood outgrew them (a crowded start where every robot hears every other), then the
    Euler rollout makes one call a step in the slots its state needs, and matches eager; 66
    robots (by width groups, without gradients) build them in a compiled call of their own, and
    training rollouts (with gradients) eagerly, and match eager too."""
    torch.manual_seed(0)
    options = dict(robots=robots, backbone_options={"hidden_features": ()})
    eager = create_policy("self_attention", task, **options).double()
    fast = create_policy("self_attention", task, compile=True, **options).double()
    fast.load_state_dict(eager.state_dict())
    state, goal = eager.task.sample_initial(2, torch.Generator().manual_seed(1))
    state, goal = state.double(), goal.double()
    state[0, :, :2] = 0.01 * torch.rand(robots, 2, generator=torch.Generator().manual_seed(2), dtype=torch.float64)
    calls: list[int] = []
    field_of = compiled.slotted_field(fast, "robots")

    def counted(state, goal, increment, slots):
        calls.append(slots)
        return field_of(state, goal, increment, slots)

    compiled.compiled_state(fast).fields["slotted/robots"] = counted
    builds: list[int] = []
    build_of = compiled.compiled_neighbourhoods(fast)

    def counted_build(state, slots):
        builds.append(slots)
        return build_of(state, slots)

    compiled.compiled_state(fast).fields["neighbourhoods"] = counted_build
    with warnings.catch_warnings():
        warnings.simplefilter("error", compiled.CompileFallbackWarning)
        with torch.no_grad():
            trajectory = fast.rollout(state, goal, 12)
        without_grad, without_builds = list(calls), list(builds)
        loss, gradients = _loss_and_gradients(fast, state, goal, 3)
    assert calls == without_grad and builds == without_builds  # training builds them eagerly
    with torch.no_grad():
        torch.testing.assert_close(trajectory, eager.rollout(state, goal, 12), rtol=1e-9, atol=1e-12)
    eager_loss, eager_gradients = _loss_and_gradients(eager, state, goal, 3)
    torch.testing.assert_close(loss, eager_loss, rtol=1e-9, atol=0)
    for gradient, reference in zip(gradients, eager_gradients):
        torch.testing.assert_close(gradient, reference, rtol=1e-8, atol=1e-12)
    if robots > 64:
        assert calls == [] and "grouped/robots" in compiled.compiled_state(fast).fields  # by width groups
        # the neighbourhoods in a compiled call of their own, in the power of two of the previous
        # call's largest |S_i| (2 at first), again wider where one outgrew it: the check's
        # crowded start needs 66 slots (128), then every step of the rollout
        needed = [int(eager.neighbourhoods(x)[1].sum(-1).max()) for x in trajectory[:-1]]
        expected, slots = [2, 128], 2
        for width in needed:
            expected += [slots] if width <= slots else [slots, compiled.group_width(width)]
            slots = compiled.group_width(width)
        assert builds == expected and needed[0] == robots
        return
    assert builds == []
    crowded = compiled.slot_width(robots)
    assert calls[:2] == [2, crowded]  # the check's first call fell short, the second was wide enough
    # then one call a step, in the slots its own state needs (at least 2), counted by the previous call
    needed = [int(fast.neighbourhoods(x)[1].sum(-1).max()) for x in trajectory[:-1]]
    assert calls[2:] == [max(2, width) for width in needed]
    assert needed[0] == robots
    # a ring closing in at 4 ranges a second: the neighbourhoods grow, each step in its own slots
    calls.clear()
    angle = torch.arange(robots, dtype=torch.float64) * (2 * math.pi / robots)
    unit, reach = torch.stack([angle.cos(), angle.sin()], -1), fast.task.communication_range
    ring = torch.cat([2 * reach * unit, -4 * reach * unit], -1).unsqueeze(0)
    with torch.no_grad():
        closing = fast.rollout(ring, goal[:1], 12)
    widths = [int(fast.neighbourhoods(x)[1].sum(-1).max()) for x in closing[:-1]]
    assert calls == [max(2, width) for width in widths] and widths[0] == 1 and widths[-1] == robots


def test_windows_off_runs_one_compiled_call_per_step(uncompiled_field: None, tmp_path) -> None:
    """``CompiledState.windows = False`` (the bench's ``--per-step-too``) keeps short rollouts on
    the per-step path: the field is checked, no window; the bench reports both side by side."""
    import json

    from lemurs.bench import main as bench

    _, fast, state, goal = _pair("mlp", "paper")
    compiled.compiled_state(fast).windows = False
    fast.rollout(state, goal, WINDOW_STEPS)
    checks = compiled.compiled_state(fast)
    assert checks.checked == {True} and checks.windows_checked == set()
    output = tmp_path / "bench.json"
    options = ["--backbones", "mlp", "--batch", "3", "--structures", "paper", "--warmup", "0", "--per-step-too"]
    assert bench(["backbones", "--repeats", "1", "--in-process", "--json", str(output), "--compile", *options]) == 0
    rows = {row["mode"]: row for row in json.loads(output.read_text())["rows"]}
    assert set(rows) == {"eager", "compiled", "compiled per step"}
    assert rows["compiled"]["window_speedup"] > 0 and rows["compiled per step"]["fallback"] == "no"


@pytest.mark.slow
def test_fit_with_model_compile(tmp_path) -> None:
    """``lemurs fit --model.compile true``: a few real compiled steps and validations, no fallback."""
    from pathlib import Path

    from lemurs.training import fit

    base = Path(__file__).resolve().parents[1] / "configs" / "base.yaml"
    with warnings.catch_warnings():
        warnings.simplefilter("error", compiled.CompileFallbackWarning)
        summary = fit(["--config", str(base), "--run_root", str(tmp_path / "runs"), "--wandb_mode", "disabled",
                       "--model.compile", "true", "--data.cache_dir", str(tmp_path / "data"),
                       "--data.trajectories", "4", "--data.samples", "20", "--data.batch_size", "8",
                       "--data.eval_windows", "8", "--trainer.max_steps", "3", "--trainer.val_check_interval", "3",
                       "--trainer.enable_progress_bar", "false"])  # fmt: skip
    assert summary["status"] == "completed"
