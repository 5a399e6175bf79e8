"""The port-Hamiltonian neural-ODE head shared by every backbone (paper Sec. LEMURS, spec §3).

A backbone encodes each ego's neighbourhood tokens three times — for R, J and H — and this
head turns the encodings into

* ``R`` positive semidefinite, ``[R]_ij = −(Z_ij + Z_ji)``, ``[R]_ii = Z_ii + Σ_j (Z_ij + Z_ji)``
  with ``Z_ij = B_ij B_ijᵀ`` (**Decision**: ``B Bᵀ`` instead of the paper's plain reshape);
* ``J`` skew-symmetric, the per-robot gyrator ``[J]_ii = z_i [[0, I], [−I, 0]]`` (paper
  appendix) or the general block form ``[J]_ij = Z_ij − Z_jiᵀ``;
* ``H = Σ_i H^(i) ≥ 0``, ``H^(i) = vec(X_i)ᵀ M_i vec(X_i) + U_i`` (paper Eq. (Hestimate));

computes ``∇H`` by autograd of ``Σ_i H^(i)`` (which sums the neighbour terms
``∂H^(j)/∂x_i`` exactly), the policy ``u`` = velocity rows of ``(J − R)∇H`` (paper Eq.
(open_loop_intro_controller_ind_distributed) for the double integrator), and rolls out the
closed loop with torchdiffeq.

R and J are never formed as matrices in the hot path: ``R∇H`` and ``J∇H`` are computed per
(ego, member) pair and scattered, so the cost is O(edges). :meth:`dense_operators` builds
the full matrices for checks on small teams.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch
from torch import Tensor, nn
from torchdiffeq import odeint, odeint_adjoint

from lemurs.backbones import BACKBONES, Backbone, TokenSet, backbone_class, create_backbone
from lemurs.neighbourhood import energy_tokens, expand_hops, padded_neighbourhoods, relative_states
from lemurs.tasks import Task, create_task

J_FORMS = ("gyrator", "general")
DYNAMICS = ("robots", "desired")
SOLVERS = ("euler", "midpoint", "rk4", "dopri5")

STATE = 4  # n_x: position (2) and velocity (2)
R_WIDTH = STATE * STATE  # B_ij, a 4×4 matrix per token
H_TOKEN = 6  # H token features
H_WIDTH = 25  # H encodings per token: 6 quadratic weights + 19 potential terms
H_QUADRATIC = H_TOKEN


@dataclass
class Evaluation:
    """Everything one evaluation of the head computes.

    Shapes:
        flow: ``[B, n, 4]``, ``(J − R)∇H``
        gradient: ``[B, n, 4]``, ``∇H``
        energy: ``[B]``, ``H``
    """

    flow: Tensor
    gradient: Tensor
    energy: Tensor
    tokens: TokenSet
    r_encoding: Tensor
    j_encoding: Tensor


def _check_choice(name: str, value: str, choices: tuple[str, ...]) -> str:
    if value not in choices:
        raise ValueError(f"unknown {name} {value!r}; valid choices: {', '.join(choices)}")
    return value


class PortHamiltonianPolicy(nn.Module):
    """A distributed port-Hamiltonian policy: backbone encoders + the common head.

    Args:
        task: the demonstration task (graph, step, dynamics) the policy is trained on.
        backbone: registered backbone name (``lemurs.backbones.list_backbones()``).
        backbone_options: extra keyword arguments for the three backbone instances.
        j_form: ``"gyrator"`` or ``"general"``; ``None`` takes the backbone's default.
        hops: ``k`` of the k-hop neighbourhoods ``N_i^k`` (1 or 2 …).
        dynamics: what the rollout integrates: ``"robots"`` (default) the robots' known
            dynamics driven by the policy, ``ṗ = v, v̇ = u``; ``"desired"`` the desired flow
            ``ẋ = (J − R)∇H`` on all coordinates (spec §3 **Decision**, as the release does).
        solver: torchdiffeq method, ``euler`` (default), ``midpoint``, ``rk4``, ``dopri5``.
        adjoint: integrate gradients with ``odeint_adjoint`` instead of backpropagating
            through the solver (note: with Euler this is not the discrete gradient).
        norm_offset: δ of the smoothed norms in the H tokens.
    """

    def __init__(
        self,
        task: Task,
        backbone: str = "self_attention",
        backbone_options: dict[str, Any] | None = None,
        j_form: str | None = None,
        hops: int = 1,
        dynamics: str = "robots",
        solver: str = "euler",
        adjoint: bool = False,
        norm_offset: float = 1e-3,
        rtol: float = 1e-6,
        atol: float = 1e-7,
    ) -> None:
        super().__init__()
        self.task = task
        self.backbone_name = BACKBONES.resolve(backbone)
        self.backbone_options = dict(backbone_options or {})
        cls = backbone_class(self.backbone_name)
        self.j_form = _check_choice("J form", j_form or cls.default_j_form, J_FORMS)
        if hops < 1:
            raise ValueError(f"hops must be a positive integer, got {hops}")
        self.hops = hops
        self.dynamics = _check_choice("dynamics", dynamics, DYNAMICS)
        self.solver = _check_choice("solver", solver, SOLVERS)
        self.adjoint = adjoint
        self.norm_offset = norm_offset
        self.rtol, self.atol = rtol, atol
        j_width = 1 if self.j_form == "gyrator" else R_WIDTH
        common = dict(team_size=task.num_robots, **self.backbone_options)
        self.r_encoder: Backbone = create_backbone(self.backbone_name, in_features=STATE, out_features=R_WIDTH, role="R", **common)
        self.j_encoder: Backbone = create_backbone(self.backbone_name, in_features=STATE, out_features=j_width, role="J", **common)
        self.h_encoder: Backbone = create_backbone(self.backbone_name, in_features=H_TOKEN, out_features=H_WIDTH, role="H", **common)
        cls.tie_roles(self.r_encoder, self.j_encoder, self.h_encoder)  # weights shared across roles, if any
        self._tasks: dict[int, Task] = {task.num_robots: task}
        self._neighbourhood_cache: dict[tuple, tuple[Tensor, Tensor, Tensor]] = {}

    # -- configuration -------------------------------------------------------------
    @property
    def any_team_size(self) -> bool:
        return self.r_encoder.any_team_size

    @property
    def config(self) -> dict[str, Any]:
        """Keyword arguments of :func:`create_policy` that rebuild this policy."""
        return {
            "backbone": self.backbone_name,
            "task": dict(self.task.config),
            "backbone_options": dict(self.backbone_options),
            "j_form": self.j_form,
            "hops": self.hops,
            "dynamics": self.dynamics,
            "solver": self.solver,
            "adjoint": self.adjoint,
            "norm_offset": self.norm_offset,
        }

    def num_parameters(self) -> int:
        return sum(p.numel() for p in self.parameters())

    def task_for(self, robots: int) -> Task:
        """The policy's task with another team size (same graph rule, goals and step)."""
        if robots not in self._tasks:
            self._tasks[robots] = self.task.with_robots(robots)
        return self._tasks[robots]

    # -- neighbourhoods and tokens -------------------------------------------------
    def neighbourhoods(self, state: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """Padded k-hop neighbourhoods (member, mask, weight) of the current graph.

        Time-varying tasks rebuild the graph from the current positions at every call;
        a fixed graph is cached per (batch, team size, device).
        """
        batch, robots = state.shape[0], state.shape[1]
        task = self.task_for(robots)
        key = (batch, robots, state.device, state.dtype)
        if not task.time_varying and key in self._neighbourhood_cache:
            return self._neighbourhood_cache[key]
        graph = task.graph(state.detach())
        member, mask, weight = padded_neighbourhoods(graph)
        if self.hops > 1:
            member, mask, weight = expand_hops(member, mask, weight, self.hops)
        weight = weight.to(state.dtype)
        if not task.time_varying:
            self._neighbourhood_cache[key] = (member, mask, weight)
        return member, mask, weight

    def tokens(self, state: Tensor, goal: Tensor) -> tuple[TokenSet, TokenSet]:
        """R/J tokens (4 features) and H tokens (6 features) of every ego (spec §3)."""
        self._check_state(state, goal)
        member, mask, weight = self.neighbourhoods(state)
        relative = relative_states(state, goal, member, mask)
        rj = TokenSet(relative, mask, member, weight, state.shape[0], state.shape[1])
        return rj, rj.with_features(energy_tokens(relative, mask, self.norm_offset))

    def _check_state(self, state: Tensor, goal: Tensor) -> None:
        if state.dim() != 3 or state.shape[-1] != STATE:
            raise ValueError(f"state must be [batch, robots, 4], got {list(state.shape)}")
        if goal.shape != state.shape:
            raise ValueError(f"goal must have the state's shape {list(state.shape)}, got {list(goal.shape)}")

    # -- the three terms -------------------------------------------------------------
    def hamiltonian(self, h_tokens: TokenSet) -> Tensor:
        """``H^(i)`` of every ego, ``[N]``.

        **Decision** (the split of the 25 encodings): per token, the first 6 encodings
        squared are the diagonal of ``M_i`` for that token's 6 features, and the other 19
        squared and summed are its share of the potential ``U_i``. Both are ≥ 0 for any
        weights, so ``H ≥ 0``.
        """
        encoding = self.h_encoder(h_tokens)
        mask = h_tokens.mask.unsqueeze(-1).to(encoding.dtype)
        quadratic = (encoding[..., :H_QUADRATIC].pow(2) * h_tokens.features.pow(2) * mask).sum((1, 2))
        potential = (encoding[..., H_QUADRATIC:].pow(2) * mask).sum((1, 2))
        return quadratic + potential

    @staticmethod
    def apply_dissipation(encoding: Tensor, tokens: TokenSet, gradient: Tensor) -> Tensor:
        """``R g`` for ``g = ∇H`` (flat ``[N, 4]``), without forming R.

        ``R g|_i = Z_ii g_i + Σ_{j ∈ S_i∖i} Z_ij (g_i − g_j) + Σ_{j: i ∈ S_j} Z_ji (g_i − g_j)``:
        each (ego e, member m) pair adds ``d = Z_em (g_e − g_m)`` to row e and ``−d`` to row m.
        """
        factor = encoding.unflatten(-1, (STATE, STATE)) * tokens.mask[..., None, None].to(encoding.dtype)
        difference = gradient.unsqueeze(1) - gradient[tokens.member]
        is_self = torch.arange(tokens.num_slots, device=gradient.device) == 0
        vector = torch.where(is_self[None, :, None], gradient.unsqueeze(1), difference)
        # Z v = B (Bᵀ v), per token, as broadcast products (tiny matrices: faster than bmm)
        projected = (factor * vector.unsqueeze(-1)).sum(-2)  # Bᵀ v
        z_times = (factor * projected.unsqueeze(-2)).sum(-1)
        result = z_times.sum(1)
        return result.index_add(0, tokens.member[:, 1:].reshape(-1), -z_times[:, 1:].reshape(-1, STATE))

    def apply_interconnection(self, encoding: Tensor, tokens: TokenSet, gradient: Tensor) -> Tensor:
        """``J g`` for ``g = ∇H`` (flat ``[N, 4]``), without forming J.

        Gyrator: ``J g|_i = z_i [g_v, −g_p]``. General: ``J g|_i = Σ_{j∈S_i} Z_ij g_j −
        Σ_{j: i∈S_j} Z_jiᵀ g_j``, each (ego e, member m) pair adding ``Z_em g_m`` to row e
        and ``−Z_emᵀ g_e`` to row m.
        """
        if self.j_form == "gyrator":
            z = encoding[:, 0, :1]
            return z * torch.cat([gradient[:, 2:], -gradient[:, :2]], dim=-1)
        block = encoding.unflatten(-1, (STATE, STATE)) * tokens.mask[..., None, None].to(encoding.dtype)
        forward = (block * gradient[tokens.member].unsqueeze(-2)).sum((-1, 1))  # Σ_s Z_es g_m
        backward = (block * gradient[:, None, :, None]).sum(-2)  # Z_esᵀ g_e
        return forward.index_add(0, tokens.member.reshape(-1), -backward.reshape(-1, STATE))

    # -- evaluation --------------------------------------------------------------------
    def evaluate(self, state: Tensor, goal: Tensor) -> Evaluation:
        """H, ∇H and ``(J − R)∇H`` at ``state``.

        ``∇H`` keeps its graph (``create_graph``) whenever gradients are enabled (training,
        adjoint); under ``torch.no_grad`` it is computed locally with grad enabled and
        detached, so rollouts work in ``Trainer.validate`` and evaluation. It does not work
        under ``torch.inference_mode`` (set ``inference_mode=False`` in the Trainer).

        Shapes:
            state, goal: ``[B, n, 4]``
        """
        if torch.is_inference_mode_enabled():
            raise RuntimeError(
                "the port-Hamiltonian head needs autograd for ∇H and cannot run under torch.inference_mode; "
                "use torch.no_grad() (or Trainer(inference_mode=False))"
            )
        create_graph = torch.is_grad_enabled()
        batch, robots = state.shape[0], state.shape[1]
        with torch.enable_grad():
            leaf = state if state.requires_grad else state.detach().requires_grad_(True)
            rj_tokens, h_tokens = self.tokens(leaf, goal)
            energy = self.hamiltonian(h_tokens).view(batch, robots).sum(1)
            (gradient,) = torch.autograd.grad(energy.sum(), leaf, create_graph=create_graph)
        if not create_graph:
            energy, gradient = energy.detach(), gradient.detach()
            rj_tokens = rj_tokens.with_features(rj_tokens.features.detach())
        flat_gradient = gradient.reshape(-1, STATE)
        r_encoding = self.r_encoder(rj_tokens)
        j_encoding = self.j_encoder(rj_tokens)
        flow = self.apply_interconnection(j_encoding, rj_tokens, flat_gradient) - self.apply_dissipation(
            r_encoding, rj_tokens, flat_gradient
        )
        return Evaluation(flow.view_as(state), gradient, energy, rj_tokens, r_encoding, j_encoding)

    def control(self, state: Tensor, goal: Tensor) -> Tensor:
        """The policy ``u = F_s† [(J − R)∇H − (J_s − R_s)∇H_s]``: velocity rows of ``(J − R)∇H``.

        Shapes:
            state, goal: ``[B, n, 4]``; output: ``[B, n, 2]``
        """
        return self.evaluate(state, goal).flow[..., 2:]

    def energy(self, state: Tensor, goal: Tensor) -> Tensor:
        """``H_θ(x) = Σ_i H^(i)``, ``[B]``."""
        self._check_state(state, goal)
        rj_tokens, h_tokens = self.tokens(state, goal)
        return self.hamiltonian(h_tokens).view(state.shape[0], state.shape[1]).sum(1)

    def vector_field(self, state: Tensor, goal: Tensor) -> Tensor:
        """``dx/dt`` of the rollout: ``[v, u]`` (robots) or ``(J − R)∇H`` (desired)."""
        flow = self.evaluate(state, goal).flow
        if self.dynamics == "desired":
            return flow
        return torch.cat([state[..., 2:], flow[..., 2:]], dim=-1)

    def matching_error(self, state: Tensor, goal: Tensor) -> Tensor:
        """The matching condition's residual per robot, ``‖[(J − R)∇H]_p − v‖``, ``[B, n]``.

        Zero where the executed dynamics (``ṗ = v, v̇ = u``) equal the desired flow; the
        passivity guarantee covers the desired flow only (spec §3).
        """
        flow = self.evaluate(state, goal).flow
        return (flow[..., :2] - state[..., 2:]).norm(dim=-1)

    def rollout(
        self, state: Tensor, goal: Tensor, steps: int, step: float | None = None, solver: str | None = None
    ) -> Tensor:
        """Integrate the closed loop from ``state`` for ``steps`` samples of ``step`` seconds.

        Shapes:
            state, goal: ``[B, n, 4]``; output: ``[steps + 1, B, n, 4]`` (``output[0] = state``)
        """
        self._check_state(state, goal)
        dt = self.task.step if step is None else step
        times = torch.arange(steps + 1, dtype=state.dtype, device=state.device) * dt
        method = _check_choice("solver", solver or self.solver, SOLVERS)
        options = {"rtol": self.rtol, "atol": self.atol} if method == "dopri5" else {}
        field = ClosedLoop(self, goal)
        if self.adjoint and torch.is_grad_enabled():
            return odeint_adjoint(field, state, times, method=method, adjoint_params=tuple(self.parameters()), **options)
        return odeint(field, state, times, method=method, **options)

    def dense_operators(self, state: Tensor, goal: Tensor) -> tuple[Tensor, Tensor]:
        """Full ``J`` and ``R``, ``[B, 4n, 4n]`` each, for checks on small teams.

        Built by applying the same pairwise operators as the hot path to the basis
        vectors, so it checks what the policy really uses.
        """
        batch, robots = state.shape[0], state.shape[1]
        with torch.no_grad():
            rj_tokens, _ = self.tokens(state, goal)
            r_encoding, j_encoding = self.r_encoder(rj_tokens), self.j_encoder(rj_tokens)
            size = robots * STATE
            columns_j, columns_r = [], []
            for k in range(size):
                basis = torch.zeros(batch, size, dtype=state.dtype, device=state.device)
                basis[:, k] = 1.0
                flat = basis.view(-1, STATE)
                columns_j.append(self.apply_interconnection(j_encoding, rj_tokens, flat).view(batch, size))
                columns_r.append(self.apply_dissipation(r_encoding, rj_tokens, flat).view(batch, size))
        return torch.stack(columns_j, dim=-1), torch.stack(columns_r, dim=-1)

    def forward(self, state: Tensor, goal: Tensor) -> Tensor:
        """Same as :meth:`control`."""
        return self.control(state, goal)


class ClosedLoop(nn.Module):
    """The right-hand side ``f(t, x)`` handed to torchdiffeq (a module, for the adjoint)."""

    def __init__(self, policy: PortHamiltonianPolicy, goal: Tensor) -> None:
        super().__init__()
        self.policy = policy
        self.goal = goal

    def forward(self, time: Tensor, state: Tensor) -> Tensor:
        return self.policy.vector_field(state, self.goal)


def create_policy(
    backbone: str = "self_attention",
    task: str | Task = "fixed_swapping",
    *,
    robots: int | None = None,
    variant: str | None = None,
    task_options: dict[str, Any] | None = None,
    **kwargs: Any,
) -> PortHamiltonianPolicy:
    """Build a policy: ``create_policy("self_attention", "fixed_swapping", robots=4)``.

    ``task`` is a registered task name (built with ``robots``, ``variant`` and
    ``task_options``) or a :class:`~lemurs.tasks.Task`; other keyword arguments go to
    :class:`PortHamiltonianPolicy` (``backbone_options``, ``j_form``, ``hops``, ``dynamics``,
    ``solver``, ``adjoint``, ``norm_offset``).
    """
    if isinstance(task, dict):
        task_options = {**task, **(task_options or {})}
        task = task_options.pop("name")
    if isinstance(task, str):
        options = dict(task_options or {})
        if robots is not None:
            options["robots"] = robots
        if variant is not None:
            options["variant"] = variant
        task = create_task(task, **options)
    elif robots is not None and robots != task.num_robots:
        task = task.with_robots(robots)
    return PortHamiltonianPolicy(task, backbone, **kwargs)
