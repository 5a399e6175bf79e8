"""The compiled closed loop: ``torch.compile`` of the head's vector field, checked against eager.

``create_policy(..., compile=True)`` (``model.compile: true``) makes every rollout of the policy
integrate a compiled right-hand side ``f(x) = [v, u]`` (or ``(J − R)∇H``). Under compile
``∇H = ∂(Σ_i H^(i))/∂x`` comes from :func:`torch.func.grad` (``torch.compile`` refuses
``autograd.grad(create_graph=True)``); the rest is the head's own code
(:meth:`~lemurs.head.PortHamiltonianPolicy.tokens_of_members`, ``hamiltonian``, the R and J
operators), traced whole (``fullgraph=True``). Without gradients (evaluation, closed-loop
validation), a time-varying graph whose task builds its neighbourhoods in a given number of
slots (``Task.neighbourhoods_in_slots``: the disk graphs of up to 256 robots) is built inside the
compiled function (:func:`slotted_field`; teams of up to 64 robots), in as many slots as its
largest neighbourhood (:func:`slot_width`); an Euler rollout makes one such call a step, which
also takes the step and counts the slots of the next (:func:`slotted_euler`). Larger such teams
build it in a compiled call of their own (:func:`compiled_neighbourhoods`). Other time-varying
graphs, and all of them in training, are rebuilt eagerly at every evaluation (as in eager).
Without gradients, more than 64 egos (teams of more than 64 robots, or k-hop neighbourhoods)
go to a field that runs the encoders by width groups of egos (:func:`compiled_grouped_field`,
:mod:`lemurs.compiled_fields`; group sizes dynamic, one graph per power-of-two width), the
others, rounded up to an even width (:func:`bucketed_slots`), to :func:`compiled_field`.
Graphs are otherwise static, one per batch size, team size and slot count
(:data:`DYNAMIC_SHAPES`), each compiled once per process. A short Euler rollout on a
fixed graph (a training window: at most :data:`UNROLL_MAX_STEPS` steps) is compiled whole
instead, one call for the window (:func:`euler_window`).

Each policy checks the compiled path once per grad mode, on its first rollout (or on the first
training batch, :func:`check_training_loss`): the loss — or the rollout — and the parameter
gradients must match eager to a relative :data:`RELATIVE_TOLERANCE`; otherwise, or if the
compile fails, the policy runs eager from then on, with a one-line :class:`CompileFallbackWarning`.
Adjoint training and the adaptive ``dopri5`` solver use the compiled field too (torchdiffeq
drives it). Inductor's on-disk cache (:data:`CACHE_ENVIRONMENT`, default
``~/.cache/lemurs/inductor``) makes a rerun in a fresh process pay seconds instead of the cold
compile (about a minute per graph on 2 CPU cores).

``policy`` arguments are :class:`~lemurs.head.PortHamiltonianPolicy` instances; this module does
not import the head (the head imports it), so the eager field is handed in by the caller.
"""

from __future__ import annotations

import os
import warnings
import weakref
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any, Callable, Iterator

import torch
from torch import Tensor, nn

from lemurs.compiled_fields import (
    STATE, VELOCITY, bucketed_slots, closed_loop_field, euler_window, group_inputs, group_width, grouped_field,
    pad_slots, slot_width, uses_groups,
)  # fmt: skip

#: Largest relative difference between compiled and eager losses (or rollouts) and parameter
#: gradients that the start-up check accepts.
RELATIVE_TOLERANCE = 1e-4
#: A parameter whose gradient norm is below this fraction of the whole gradient's is compared
#: against that fraction (measured: graph_transformer, float32, 1.4e-3 relative in one tiny
#: gradient, while float64 agrees to 1e-8).
GRADIENT_FLOOR = 1e-2
#: Inductor's cache folder (``TORCHINDUCTOR_CACHE_DIR``), set here unless already set.
CACHE_ENVIRONMENT = "TORCHINDUCTOR_CACHE_DIR"
#: ``dynamic`` of ``torch.compile``. Static graphs measured faster (2.8× eager against 2.2× with
#: dynamic shapes, self-attention, batch 100, n = 4) and cold-compile in half the time; a new
#: batch size, team size or neighbourhood bucket compiles its own graph (seconds once cached).
DYNAMIC_SHAPES: bool | None = False
#: Graphs one compiled field may hold (dynamo's per-function limit, shared by all policies).
RECOMPILE_LIMIT = 64
DEFAULT_CACHE = os.path.join(os.path.expanduser("~"), ".cache", "lemurs", "inductor")
#: Longest Euler rollout on a fixed graph compiled as one graph (:func:`euler_window`): a
#: training window (4 steps by default) is one call instead of one per step, so the guards, the
#: wrappers and the integrator's Python run once and Inductor fuses across the steps (measured
#: 1.1-1.4x per training step, batch 100, n = 4; docs/benchmarks.md). Longer rollouts (the
#: closed-loop validation, evaluation) keep one compiled call per step.
UNROLL_MAX_STEPS = 8
#: Graphs run without gradients (evaluation, closed-loop validation, no-grad rollouts) use
#: Inductor's C++ wrapper: the kernels are called from C++ instead of a Python function, measured
#: 1.26x per 64-robot step (fixed swapping, 0.83 -> 0.66 ms) and no slower to compile (20 s
#: against 27 s cold). Training graphs keep the Python wrapper: there it measured 1.19x per step
#: but doubled the cold compile (117 -> 240 s, batch 100, n = 4). docs/benchmarks.md.
CPP_WRAPPER_WITHOUT_GRAD = True
#: No-grad time-varying teams of up to this many robots build their neighbourhoods inside the
#: field's own compiled graph (:func:`slotted_field`); larger ones whose task builds them in
#: given slots, in a compiled call of their own (:func:`compiled_neighbourhoods`).
SLOTTED_FIELD_MAX_ROBOTS = 64


class CompileFallbackWarning(UserWarning):
    """The compiled head failed or disagreed with eager; the policy runs eager."""


@dataclass
class CompiledState:
    """What one policy's compiled path knows: its compiled fields and windows, the grad modes
    already checked against eager (per step and as windows), and why it fell back (``None``
    while it has not)."""

    fields: dict[str, Callable[..., Tensor]] = field(default_factory=dict)
    checked: set[bool] = field(default_factory=set)
    windows_checked: set[bool] = field(default_factory=set)
    loss_checked: bool = False  # the training loss of one batch (check_training_loss)
    exercised: set[str] = field(default_factory=set)  # "field", "window": what a check ran compiled
    windows: bool = True  # False: every rollout one compiled call per step (benchmarks' A/B)
    fallback: str | None = None
    forced: str | None = None  # "eager" or "compiled" while a check runs one of them


_STATES: "weakref.WeakKeyDictionary[nn.Module, CompiledState]" = weakref.WeakKeyDictionary()


def compiled_state(policy: Any) -> CompiledState:
    """The policy's :class:`CompiledState` (kept beside the policy, so it pickles and copies as before)."""
    if policy not in _STATES:
        _STATES[policy] = CompiledState()
    return _STATES[policy]


def execution_path(policy: Any) -> str:
    """How the policy's rollouts ran: ``"eager"``, ``"compiled"``, or ``"eager (compiled head
    REASON)"`` after a fallback."""
    if not getattr(policy, "compile_enabled", False):
        return "eager"
    reason = compiled_state(policy).fallback
    return "compiled" if reason is None else f"eager (compiled head {reason})"


def use_inductor_cache() -> str:
    """Point Inductor's on-disk cache at ``~/.cache/lemurs/inductor`` unless the user set
    ``TORCHINDUCTOR_CACHE_DIR``; returns the folder.

    Importing Lightning already asks Inductor for its folder, which writes torch's own default
    (a temporary folder, emptied on reboot) into the environment: that value counts as unset."""
    current = os.environ.get(CACHE_ENVIRONMENT)
    if current is None or os.path.abspath(current) == _torch_default_cache():
        os.environ[CACHE_ENVIRONMENT] = DEFAULT_CACHE
    return os.environ[CACHE_ENVIRONMENT]


def _torch_default_cache() -> str | None:
    """The folder Inductor falls back to when ``TORCHINDUCTOR_CACHE_DIR`` is unset."""
    try:
        from torch._inductor.runtime.runtime_utils import default_cache_dir
    except ImportError:
        return None
    return os.path.abspath(default_cache_dir())


# ---------------------------------------------------------------------------------------
# The right-hand side, written for torch.compile
# ---------------------------------------------------------------------------------------


def compiled_field(policy: Any, dynamics: str) -> Callable[..., Tensor]:
    """:func:`compile_function` of :func:`closed_loop_field` for this policy and dynamics (built
    once, kept in its :class:`CompiledState`)."""
    fields = compiled_state(policy).fields
    if dynamics not in fields:

        def field_of(state: Tensor, goal: Tensor, member: Tensor, mask: Tensor, weight: Tensor) -> Tensor:
            return closed_loop_field(policy, dynamics, state, goal, member, mask, weight)

        fields[dynamics] = compile_function(field_of)
    return fields[dynamics]


def compile_function(function: Callable[..., Tensor], dynamic: bool | None = DYNAMIC_SHAPES) -> Callable[..., Tensor]:
    """``torch.compile(function, fullgraph=True, dynamic=dynamic)`` with Inductor's on-disk
    cache and :data:`RECOMPILE_LIMIT`: the one place the head is compiled.

    Calls without gradients run a second compilation of ``function`` with Inductor's C++
    wrapper (:data:`CPP_WRAPPER_WITHOUT_GRAD`); calls with gradients the Python wrapper.
    ``dynamic=None``: sizes are static except those marked dynamic by the caller."""
    use_inductor_cache()
    dynamo = torch._dynamo.config
    dynamo.recompile_limit = max(dynamo.recompile_limit, RECOMPILE_LIMIT)
    with_grad = torch.compile(function, fullgraph=True, dynamic=dynamic)
    if not CPP_WRAPPER_WITHOUT_GRAD:
        return with_grad
    without_grad = torch.compile(function, fullgraph=True, dynamic=dynamic, options={"cpp_wrapper": True})

    def by_grad_mode(*inputs: Tensor) -> Tensor:
        return (with_grad if torch.is_grad_enabled() else without_grad)(*inputs)

    return by_grad_mode


def compiled_window(policy: Any, dynamics: str) -> Callable[..., Tensor]:
    """:func:`compile_function` of :func:`euler_window` for this policy and dynamics (one graph
    per number of steps, batch and team size; kept in its :class:`CompiledState`)."""
    fields = compiled_state(policy).fields
    key = f"window/{dynamics}"
    if key not in fields:

        def window_of(start: Tensor, goal: Tensor, times: Tensor, member: Tensor, mask: Tensor, weight: Tensor) -> Tensor:
            return euler_window(policy, dynamics, start, goal, times, member, mask, weight)

        fields[key] = compile_function(window_of)
    return fields[key]


def compiled_grouped_field(policy: Any, dynamics: str) -> Callable[..., Tensor]:
    """``neighbourhoods → dx/dt`` by :func:`~lemurs.compiled_fields.grouped_field`, compiled with
    the group sizes dynamic (one graph per team size and power-of-two width; kept in the
    policy's :class:`CompiledState`)."""
    fields = compiled_state(policy).fields
    key = f"grouped/{dynamics}"
    if key not in fields:

        def field_of(state: Tensor, goal: Tensor, member: Tensor, mask: Tensor, weight: Tensor, count: Tensor,
                     position: Tensor, *entries: Tensor) -> Tensor:  # fmt: skip
            return grouped_field(policy, dynamics, state, goal, member, mask, weight, list(entries), count, position)

        compiled = compile_function(field_of, dynamic=None)

        def grouped(state: Tensor, goal: Tensor, member: Tensor, mask: Tensor, weight: Tensor) -> Tensor:
            member, mask, weight = pad_slots(member, mask, weight, group_width(member.shape[1]))
            entries, count, position = group_inputs(mask)
            # only the marked sizes are dynamic: a new width is a graph of its own, not a symbol
            with torch._dynamo.config.patch(automatic_dynamic_shapes=False):
                return compiled(state, goal, member, mask, weight, count, position, *entries)

        fields[key] = grouped
    return fields[key]


def slotted_field(policy: Any, dynamics: str) -> Callable[..., tuple[Tensor, Tensor, Tensor]]:
    """:func:`compile_function` of ``(x, goal, Δt, slots) → (dx/dt, x + Δt·dx/dt, needed)``: the
    task's neighbourhoods of ``x`` in ``slots`` slots (``Task.neighbourhoods_in_slots``, detached
    as in eager), :func:`closed_loop_field` on them, and the Euler step; ``needed`` is the slots
    the neighbourhoods of ``x`` and of the stepped state need (``[2]``), so that a caller whose
    ``slots`` fell short evaluates again wider and the next step knows its width beforehand. One
    graph per slot count (kept in the policy's :class:`CompiledState`)."""
    fields = compiled_state(policy).fields
    key = f"slotted/{dynamics}"
    if key not in fields:

        def field_of(state: Tensor, goal: Tensor, increment: Tensor, slots: int) -> tuple[Tensor, Tensor, Tensor]:
            task = policy.task_for(state.shape[1])
            member, mask, weight, needed = task.neighbourhoods_in_slots(state.detach(), slots)
            flow = closed_loop_field(policy, dynamics, state, goal, member, mask, weight.to(state.dtype))
            following = state + increment * flow
            # only the count is used: the rest of these neighbourhoods is dead code to Inductor
            needed_after = task.neighbourhoods_in_slots(following.detach(), 1)[3]
            return flow, following, torch.stack([needed, needed_after])

        fields[key] = compile_function(field_of)
    return fields[key]


def builds_in_slots(policy: Any, state: Tensor) -> bool:
    """Whether a step from ``state`` can build its neighbourhoods in a compiled call: no
    gradients, a time-varying graph of one hop whose task builds it in given slots at this team
    size (disk graphs of up to 256 robots)."""
    task = policy.task_for(state.shape[1])
    if torch.is_grad_enabled() or not task.time_varying or policy.hops != 1:
        return False
    return task.neighbourhoods_in_slots(state.detach(), 1) is not None


def builds_slots_inside(policy: Any, state: Tensor) -> bool:
    """Whether a rollout from ``state`` builds its neighbourhoods inside the field's compiled
    call (:func:`slotted_field`): :func:`builds_in_slots`, teams of up to
    :data:`SLOTTED_FIELD_MAX_ROBOTS` robots. Training steps measured 7 % slower with them inside
    the graph (n = 4, batch 100), no-grad 64-robot rollouts 1.3x faster."""
    return state.shape[1] <= SLOTTED_FIELD_MAX_ROBOTS and builds_in_slots(policy, state)


def compiled_neighbourhoods(policy: Any) -> Callable[..., tuple[Tensor, Tensor, Tensor, Tensor]]:
    """:func:`compile_function` of ``(x, slots) → Task.neighbourhoods_in_slots(x, slots)``
    (detached, as in eager): the neighbourhoods of a larger team in a compiled call of their
    own, handed to the grouped field. One graph per slot count (kept in the policy's
    :class:`CompiledState`)."""
    fields = compiled_state(policy).fields
    if "neighbourhoods" not in fields:

        def neighbourhoods_of(state: Tensor, slots: int) -> tuple[Tensor, Tensor, Tensor, Tensor]:
            return policy.task_for(state.shape[1]).neighbourhoods_in_slots(state.detach(), slots)

        fields["neighbourhoods"] = compile_function(neighbourhoods_of)
    return fields["neighbourhoods"]


def slotted_euler(policy: Any, dynamics: str, start: Tensor, goal: Tensor, times: Tensor) -> Tensor:
    """Euler on the grid ``times`` (as :func:`~lemurs.vector_field.euler_rollout`) with one
    :func:`slotted_field` call a step, each in the slots its state needs (the previous call
    counted them; again wider if rounding put one more pair in range).

    Shapes:
        start, goal: ``[B, n, 4]``; times: ``[K + 1]``; output: ``[K + 1, B, n, 4]``
    """
    field = slotted_field(policy, dynamics)
    task = policy.task_for(start.shape[1])
    slots = slot_width(int(task.neighbourhoods_in_slots(start.detach(), 1)[3]))
    states = [start]
    for increment in (times[1:] - times[:-1]).unbind():
        _, following, needed = field(states[-1], goal, increment, slots)
        now, after = needed.tolist()
        if now > slots:
            slots = slot_width(now)
            _, following, needed = field(states[-1], goal, increment, slots)
            after = int(needed[1])
        states.append(following)
        slots = slot_width(after)
    return torch.stack(states)


class CompiledClosedLoop(nn.Module):
    """``f(t, x)`` for torchdiffeq: the compiled field on the graph of the current positions
    (a module, for the adjoint).

    Without gradients, where the task builds its time-varying neighbourhoods in given slots,
    they are built inside the compiled call (:func:`slotted_field`) in the slots the previous
    call needed (teams of up to 64 robots), or in a compiled call of their own
    (:meth:`neighbourhoods`, larger teams); else eagerly. They are then handed to
    :func:`compiled_grouped_field` (no-grad teams of more than 64 robots) or
    :func:`compiled_field`."""

    def __init__(self, policy: Any, goal: Tensor, dynamics: str) -> None:
        super().__init__()
        self.policy = policy
        self.goal = goal
        self.dynamics = dynamics
        self.field = compiled_field(policy, dynamics)
        self.slots: int | None = None  # slots of the next slotted call; 0: neighbourhoods built apart
        self.built: int | None = None  # slots of the next compiled neighbourhood build; 0: built eagerly

    def neighbourhoods(self, state: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """``policy.neighbourhoods(state)``: by :func:`compiled_neighbourhoods` where
        :func:`builds_in_slots`, in a power-of-two number of slots (the previous call's; again
        wider where a neighbourhood outgrew them), cut to the largest ``|S_i|``; else eagerly."""
        if self.built is None:
            self.built = group_width(1) if builds_in_slots(self.policy, state) else 0
        if not self.built:
            return self.policy.neighbourhoods(state)
        build = compiled_neighbourhoods(self.policy)
        member, mask, weight, needed = build(state, self.built)
        needed = int(needed)
        if needed > self.built:
            member, mask, weight, _ = build(state, group_width(needed))
        self.built = group_width(needed)
        weight = weight.to(state.dtype)
        return member[:, :needed].contiguous(), mask[:, :needed].contiguous(), weight[:, :needed].contiguous()

    def forward(self, time: Tensor, state: Tensor) -> Tensor:
        if torch.is_grad_enabled() and not state.requires_grad:
            # the start of a training rollout: the same graph as every later step (one compile)
            state = state.detach().requires_grad_(True)
        if self.slots is None:
            self.slots = slot_width(1) if builds_slots_inside(self.policy, state) else 0
        if self.slots:
            field = slotted_field(self.policy, self.dynamics)
            no_step = state.new_zeros(())
            flow, _, needed = field(state, self.goal, no_step, self.slots)
            needed = slot_width(int(needed[0]))
            if needed > self.slots:  # a neighbourhood outgrew the slots: again, wide enough
                flow, _, _ = field(state, self.goal, no_step, needed)
            self.slots = needed
            return flow
        member, mask, weight = self.neighbourhoods(state)
        if not self.policy.task_for(state.shape[1]).time_varying:
            return self.field(state, self.goal, member, mask, weight)
        if uses_groups(self.policy, member.shape[0]):
            return compiled_grouped_field(self.policy, self.dynamics)(state, self.goal, member, mask, weight)
        return self.field(state, self.goal, *bucketed_slots(member, mask, weight))


# ---------------------------------------------------------------------------------------
# Rollouts, the check against eager and the fallback
# ---------------------------------------------------------------------------------------


@contextmanager
def forced(policy: Any, path: str) -> Iterator[None]:
    """Run the policy's rollouts ``"eager"`` or ``"compiled"`` (unchecked) inside the block."""
    state = compiled_state(policy)
    previous, state.forced = state.forced, path
    try:
        yield
    finally:
        state.forced = previous


def fall_back(policy: Any, reason: str) -> None:
    """Switch the policy to eager for good, with a one-line warning."""
    state = compiled_state(policy)
    state.fallback = reason
    warnings.warn(f"lemurs: compiled head {reason}; running eager", CompileFallbackWarning, stacklevel=3)


def relative_difference(value: Tensor, reference: Tensor) -> float:
    """``‖value − reference‖ / ‖reference‖`` (the difference itself where the reference is 0)."""
    difference = float((value.detach() - reference.detach()).norm())
    scale = float(reference.detach().norm())
    return difference / scale if scale > 0 else difference


def _loss_and_gradients(policy: nn.Module, loss_of: Callable[[], Tensor]) -> tuple[Tensor, list[Tensor]]:
    parameters = [p for p in policy.parameters() if p.requires_grad]
    loss = loss_of()
    gradients = torch.autograd.grad(loss, parameters, allow_unused=True)
    return loss.detach(), [torch.zeros_like(p) if g is None else g for p, g in zip(parameters, gradients)]


def compare_with_eager(policy: Any, loss_of: Callable[[], Tensor]) -> str | None:
    """Evaluate ``loss_of()`` and its parameter gradients eager and compiled; ``None`` where
    they agree to :data:`RELATIVE_TOLERANCE`, else what differs. Leaves ``.grad`` untouched.

    Under ``torch.no_grad`` only the values are compared.
    """
    with forced(policy, "eager"):
        if torch.is_grad_enabled():
            eager_loss, eager_gradients = _loss_and_gradients(policy, loss_of)
        else:
            eager_loss, eager_gradients = loss_of(), []
    with forced(policy, "compiled"):
        if torch.is_grad_enabled():
            loss, gradients = _loss_and_gradients(policy, loss_of)
        else:
            loss, gradients = loss_of(), []
    if not bool(torch.isfinite(eager_loss).all()):
        return None  # nothing to compare against; the training's own checks report divergence
    loss_error = relative_difference(loss, eager_loss)
    if not loss_error <= RELATIVE_TOLERANCE:
        return f"differs from eager (relative {loss_error:.1e} in the loss)"
    total = float(torch.cat([g.reshape(-1) for g in eager_gradients]).norm()) if eager_gradients else 0.0
    for gradient, reference in zip(gradients, eager_gradients):
        # relative per parameter tensor; one whose gradient is under 1 % of the whole compares
        # against 1 % of the whole (float32 rounding dominates tiny gradients)
        scale = max(float(reference.norm()), GRADIENT_FLOOR * total, 1e-30)
        error = float((gradient - reference).norm()) / scale
        if not error <= RELATIVE_TOLERANCE:
            return f"differs from eager (relative {error:.1e} in a parameter gradient)"
    return None


def check(policy: Any, loss_of: Callable[[], Tensor], kind: str | None = "field") -> bool:
    """Check the compiled path on ``loss_of`` once for the current grad mode and ``kind``
    (``"field"``: one compiled call per step; ``"window"``: a short rollout as one
    :func:`euler_window`; ``None``: a training loss, whichever its rollouts use); ``True`` while
    the policy runs compiled. What the check ran compiled counts as checked. A compile error or
    a mismatch falls back to eager."""
    state = compiled_state(policy)
    grad_mode = torch.is_grad_enabled()
    checked = {"field": state.checked, "window": state.windows_checked}
    done = state.loss_checked if kind is None else grad_mode in checked[kind]
    if state.fallback is not None or done:
        return state.fallback is None
    state.exercised = set()
    try:
        problem = compare_with_eager(policy, loss_of)
    except Exception as error:  # noqa: BLE001 - any compile or runtime failure means eager
        problem = f"failed to compile ({type(error).__name__}: {str(error).splitlines()[0] if str(error) else ''})"
    if problem is not None:
        fall_back(policy, problem)
        return False
    for exercised in state.exercised | ({kind} if kind is not None else set()):
        checked[exercised].add(grad_mode)
    state.loss_checked = state.loss_checked or kind is None
    return True


def check_training_loss(policy: Any, loss_of: Callable[[], Tensor]) -> bool:
    """The start-up check of training: ``loss_of()`` (the loss of one batch) and its parameter
    gradients, compiled against eager (once; later calls return at once)."""
    with torch.enable_grad():
        return check(policy, loss_of, None)


def rollout(
    policy: Any,
    start: Tensor,
    goal: Tensor,
    dynamics: str,
    integrate: Callable[[nn.Module], Tensor],
    eager_field: Callable[[], nn.Module],
    euler_times: Tensor | None = None,
) -> Tensor:
    """A rollout of a ``compile=True`` policy: ``integrate(field)`` with the compiled field once
    it is checked, else with ``eager_field()`` (the head's :class:`~lemurs.head.ClosedLoop`).

    ``euler_times``: the time grid where the caller integrates by plain Euler (no adjoint); a
    fixed graph and at most :data:`UNROLL_MAX_STEPS` steps then run as one compiled
    :func:`euler_window`.

    The first rollout per grad mode checks the field at its start (one evaluation, so the
    check does not depend on the rollout's length, over which float rounding compounds):
    with gradients, the mean square of ``f(x_0)`` and its parameter gradients; without, ``f(x_0)``.
    The first window per grad mode is checked whole, the same way.
    """
    state = compiled_state(policy)

    def current_field() -> nn.Module:
        if state.forced == "eager" or state.fallback is not None:
            return eager_field()
        return CompiledClosedLoop(policy, goal, dynamics)

    steps = 0 if euler_times is None else euler_times.shape[0] - 1
    window = state.windows and 1 <= steps <= UNROLL_MAX_STEPS and not policy.task_for(start.shape[1]).time_varying

    def run(field: nn.Module) -> Tensor:
        if not isinstance(field, CompiledClosedLoop):
            return integrate(field)
        state.exercised.add("window" if window else "field")
        if not window and euler_times is not None and field.slots is None and builds_slots_inside(policy, start):
            return slotted_euler(policy, dynamics, start, goal, euler_times)
        if not window:
            return integrate(field)
        member, mask, weight = policy.neighbourhoods(start)
        return compiled_window(policy, dynamics)(start, goal, euler_times, member, mask, weight)

    def field_at_start() -> Tensor:
        value = current_field()(torch.zeros((), dtype=start.dtype), start)
        return value.pow(2).mean() if torch.is_grad_enabled() else value

    def whole_window() -> Tensor:
        value = run(current_field())
        return value.pow(2).mean() if torch.is_grad_enabled() else value

    if state.forced is None:
        check(policy, whole_window if window else field_at_start, "window" if window else "field")
    try:
        return run(current_field())
    except Exception as error:  # noqa: BLE001 - e.g. a recompile that fails on new shapes
        if state.forced is not None or state.fallback is not None:
            raise
        fall_back(policy, f"failed ({type(error).__name__})")
        return run(current_field())
