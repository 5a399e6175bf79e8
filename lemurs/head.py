"""The port-Hamiltonian neural-ODE head shared by every backbone (paper Sec. LEMURS, method §3).

A backbone encodes each ego's neighbourhood tokens three times — for R, J and H — and this
head turns the encodings into ``J`` (skew), ``R`` (PSD) and ``H ≥ 0``, computes ``∇H`` by
autograd of ``Σ_i H^(i)`` (which sums the neighbour terms ``∂H^(j)/∂x_i`` exactly), the
policy ``u`` and rolls out the closed loop (forward Euler; torchdiffeq's other solvers). Two structures:

* ``"matched"`` (default, method §3.1): ``H = Σ_i ½‖v_i‖² + U(p)`` with ``U ≥ 0`` from the H
  backbone on position-only tokens, ``J = [[0, I], [−I, J_vv]]``, ``R = [[0, 0], [0, R_vv]]``.
  Then ``ṗ = ∂H/∂v = v`` exactly, so the desired flow *is* what the robots execute,
  ``u = −∇_p U + (J_vv − R_vv) v`` and along the executed closed loop ``dH/dt = −vᵀ R_vv v ≤ 0``
  for any weights (with the pair port, ``pair_force``, plus ``Σ_i v_i · f_i``: method §3.4).
  ``U`` is anchored at the task's goal layout (``U = 0``, ``∇U = 0`` with every robot on its
  goal). ``own_gains``: every robot's own learned spring and damping, ``u_i ⊃ −k (p_i − p̄_i) − c v_i``.
* ``"paper"`` (the paper's head as printed): ``R`` with 4×4 blocks
  ``[R]_ij = −(Z_ij + Z_ji)``, ``[R]_ii = Z_ii + Σ_j (Z_ij + Z_ji)``, ``Z_ij = B_ij B_ijᵀ``
  (**Decision**: ``B Bᵀ`` instead of the paper's plain reshape); ``J`` the per-robot gyrator
  ``[J]_ii = z_i [[0, I], [−I, 0]]`` (paper appendix) or ``[J]_ij = Z_ij − Z_jiᵀ``;
  ``H^(i) = vec(X_i)ᵀ M_i vec(X_i) + U_i`` on the printed tokens; ``u`` the velocity rows of
  ``(J − R)∇H``. Its passivity covers the desired flow only: the position rows of
  ``(J − R)∇H`` need not equal ``v`` (the matching residual), and what the robots execute,
  ``ṗ = v, v̇ = u``, carries no guarantee.

R and J are never formed as matrices in the hot path: ``R∇H`` and ``J∇H`` are computed per
(ego, member) pair and scattered, so the cost is O(edges). :meth:`dense_operators` builds
the full matrices for checks on small teams.
"""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor, nn
from torchdiffeq import odeint, odeint_adjoint

from lemurs.backbones import BACKBONES, Backbone, TokenSet, backbone_class, create_backbone
from lemurs.energy import EnergyTokens, matched_energy_tokens, pairwise_encoding, paper_energy_tokens
from lemurs.neighbourhood import CUTOFF_PLATEAU, expand_hops, gather_rows, live_edge_weights, relative_from_members
from lemurs.operators import dense_operators, laplacian_apply, skew_apply
from lemurs.pair_port import PairForce
from lemurs.tasks import Task, create_task
from lemurs.vector_field import ClosedLoop, Evaluation, euler_rollout
from lemurs.width_groups import encode, grouped_energies

J_FORMS = ("gyrator", "general")
DYNAMICS = ("robots", "desired")
SOLVERS = ("euler", "midpoint", "rk4", "dopri5")
STRUCTURES = ("matched", "paper")
ENERGY_CONTEXTS = ("neighbourhood", "pairwise")
#: How the matched head anchors its potential at the goal layout (method §3.1).
ANCHORS = ("deviation", "goal_offset", "none")

STATE = 4  # n_x: position (2) and velocity (2)
R_WIDTH = STATE * STATE  # B_ij, a 4×4 matrix per token
H_TOKEN = 6  # H token features
H_WIDTH = 25  # H encodings per token: 6 quadratic weights + 19 potential terms
H_QUADRATIC = H_TOKEN
VELOCITY = 2  # the velocity block of the matched structure
#: The matched R encodes a 2×8 factor B_ij per token, Z_ij = B_ij B_ijᵀ (2×2), so R keeps the
#: paper's 16 encodings per token (and every backbone its parameter count).
MATCHED_R_FACTOR = (VELOCITY, R_WIDTH // VELOCITY)
OWN_GAIN_INIT = 0.4328  # softplus⁻¹(0.5)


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
        structure: ``"matched"`` (default; the executed closed loop is port-Hamiltonian,
            method §3.1) or ``"paper"`` (the paper's head, method §3); see the module docstring.
        anchor: matched only, how ``U`` is anchored at the goal layout (method §3.1):
            ``"deviation"`` (default) each quadratic term uses its token's deviation from its
            value with every robot on its goal (same members); ``"goal_offset"`` the tokens
            carry each member's own goal offset ``p_m − p̄_m`` (as the authors' release does);
            ``"none"`` the printed tokens, unanchored. Tasks without a goal layout
            (flocking) anchor the self (goal-offset) token only; their pair terms use the
            printed tokens and the potential encodings.
        j_form: ``"gyrator"`` or ``"general"``; ``None`` takes the backbone's default.
        hops: ``k`` of the k-hop neighbourhoods ``N_i^k`` (1 or 2 …).
        dynamics: what a training rollout integrates: ``"robots"`` (default) the robots'
            known dynamics driven by the policy, ``ṗ = v, v̇ = u``; ``"desired"`` the desired
            flow ``ẋ = (J − R)∇H`` on all coordinates (method §3 **Decision**, as the release
            does). Identical under the matched structure. Evaluation always integrates what
            the robots execute (``rollout(..., dynamics="robots")``).
        solver: torchdiffeq method, ``euler`` (default), ``midpoint``, ``rk4``, ``dopri5``.
        adjoint: integrate gradients with ``odeint_adjoint`` instead of backpropagating
            through the solver (note: with Euler this is not the discrete gradient).
        norm_offset: δ of the smoothed norms in the H tokens.
        pair_force: matched only: ``None`` (default) or the bound ``F`` [m/s²] of the pair port's
            learned neighbour forces (:mod:`lemurs.pair_port`, method §3.1, §3.4).
        energy_context: what the H backbone sees for each slot's encodings:
            ``"neighbourhood"`` (default) the ego's whole token set; ``"pairwise"`` the self
            token alone for the self slot and (self, member) for each neighbour slot, so a
            neighbour entering or leaving a time-varying graph changes no other slot's energy
            term (with the range fade-out of the matched head, H stays continuous as edges
            change, for any backbone). Backbones that work at any team size only.
        cutoff_plateau: matched only, distance-based graphs: the fraction of the range over which
            the pair terms of ``U`` keep full weight before fading out (:func:`~lemurs.neighbourhood.range_cutoff`).
        damping_floor: matched only: ``c ≥ 0`` added to every robot's own velocity damping,
            ``R_vv + c I`` (still PSD), so no robot is left undamped where the learned ``R`` is ~0.
        own_gains: matched only: two learned scalars shared by every robot, a spring to its own
            goal and a damping, ``U += Σ_i ½ k ‖p_i − p̄_i‖²`` and ``R_vv += c I`` with
            ``k = softplus(κ)``, ``c = softplus(γ)`` (the form of the experts' own terms,
            ``−k_p (p_i − p̄_i) − k_v v_i``), so a robot with no neighbours still goes to its
            goal and rests there. Both are local: deployment needs nothing more.
        compile: roll out with the compiled vector field (:mod:`lemurs.compiled`: ``∇H`` by
            ``torch.func.grad``, checked against eager on the first rollout, eager with a
            warning where it differs). An execution choice, not part of :attr:`config`.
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
        structure: str = "matched",
        anchor: str | None = None,
        pair_force: float | None = None,
        energy_context: str = "neighbourhood",
        cutoff_plateau: float = CUTOFF_PLATEAU,
        damping_floor: float = 0.0,
        own_gains: bool = False,
        compile: bool = False,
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
        self.structure = _check_choice("head structure", structure, STRUCTURES)
        if self.structure == "paper":
            if anchor not in (None, "none"):
                raise ValueError(f"anchor {anchor!r} needs structure 'matched'; the paper's head is unanchored")
            self.anchor = "none"
        else:
            self.anchor = _check_choice("anchor", anchor or "deviation", ANCHORS)
        self.dynamics = _check_choice("dynamics", dynamics, DYNAMICS)
        self.solver = _check_choice("solver", solver, SOLVERS)
        self.adjoint = adjoint
        self.norm_offset = norm_offset
        self.energy_context = _check_choice("energy context", energy_context, ENERGY_CONTEXTS)
        if isinstance(cutoff_plateau, bool) or not isinstance(cutoff_plateau, (int, float)) or not 0 <= cutoff_plateau < 1:
            raise ValueError(f"cutoff_plateau must be a fraction of the range in [0, 1), got {cutoff_plateau!r}")
        self.cutoff_plateau = float(cutoff_plateau)
        if not damping_floor >= 0 or (damping_floor > 0 and self.structure != "matched"):
            raise ValueError(f"damping_floor must be ≥ 0 and needs structure 'matched', got {damping_floor!r}")
        self.damping_floor = float(damping_floor)
        if own_gains and self.structure != "matched":
            raise ValueError("own_gains needs structure 'matched'")
        self.own_gains = bool(own_gains)
        if self.own_gains:  # k = c = 0.5 at initialisation
            self.own_stiffness_raw = nn.Parameter(torch.tensor(OWN_GAIN_INIT))
            self.own_damping_raw = nn.Parameter(torch.tensor(OWN_GAIN_INIT))
        if pair_force is not None and self.structure != "matched":
            raise ValueError("pair_force needs structure 'matched'")
        self.pair_port = None if pair_force is None else PairForce(pair_force)
        self.rtol, self.atol = rtol, atol
        self.compile_enabled = bool(compile)
        j_width = 1 if self.j_form == "gyrator" else R_WIDTH
        common = dict(team_size=task.num_robots, **self.backbone_options)
        self.r_encoder: Backbone = create_backbone(self.backbone_name, in_features=STATE, out_features=R_WIDTH, role="R", **common)
        self.j_encoder: Backbone = create_backbone(self.backbone_name, in_features=STATE, out_features=j_width, role="J", **common)
        self.h_encoder: Backbone = create_backbone(self.backbone_name, in_features=H_TOKEN, out_features=H_WIDTH, role="H", **common)
        cls.tie_roles(self.r_encoder, self.j_encoder, self.h_encoder)  # weights shared across roles, if any
        if self.energy_context == "pairwise" and not self.h_encoder.any_team_size:
            raise ValueError(
                f"energy_context 'pairwise' needs a backbone that works at any team size; "
                f"{self.backbone_name!r} is sized for teams of {task.num_robots}"
            )
        self._tasks: dict[int, Task] = {task.num_robots: task}
        self._neighbourhood_cache: dict[tuple, tuple[Tensor, Tensor, Tensor]] = {}

    # -- configuration -------------------------------------------------------------
    @property
    def any_team_size(self) -> bool:
        return self.r_encoder.any_team_size

    @property
    def matched(self) -> bool:
        return self.structure == "matched"

    @property
    def config(self) -> dict[str, Any]:
        """Keyword arguments of :func:`create_policy` that rebuild this policy."""
        return {
            "backbone": self.backbone_name,
            "task": dict(self.task.config),
            "backbone_options": dict(self.backbone_options),
            "structure": self.structure,
            "anchor": self.anchor,
            "j_form": self.j_form,
            "hops": self.hops,
            "dynamics": self.dynamics,
            "solver": self.solver,
            "adjoint": self.adjoint,
            "norm_offset": self.norm_offset,
            "pair_force": None if self.pair_port is None else self.pair_port.bound,
            "energy_context": self.energy_context,
            "cutoff_plateau": self.cutoff_plateau,
            "damping_floor": self.damping_floor,
            "own_gains": self.own_gains,
        }

    def own_stiffness(self) -> Tensor | float:
        """``k`` of every robot's own spring to its goal (``own_gains``), else 0."""
        return nn.functional.softplus(self.own_stiffness_raw) if self.own_gains else 0.0

    def own_damping(self) -> Tensor | float:
        """Every robot's own velocity damping added to ``R_vv``: ``damping_floor`` (+ ``c``)."""
        if self.own_gains:
            return self.damping_floor + nn.functional.softplus(self.own_damping_raw)
        return self.damping_floor

    def num_parameters(self) -> int:
        return sum(p.numel() for p in self.parameters())

    def use_task(self, task: Task) -> None:
        """Run on ``task`` from now on, same weights: the task with other options (its team
        size and kind stay the policy's), e.g. flocking's ``evaluation_spread``."""
        if type(task) is not type(self.task) or task.num_robots != self.task.num_robots:
            raise ValueError(f"use_task needs a {self.task.name} task of {self.task.num_robots} robots, got {task!r}")
        self.task = task
        self._tasks = {task.num_robots: task}
        self._neighbourhood_cache.clear()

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
        member, mask, weight = task.neighbourhoods(state.detach())
        if self.hops > 1:
            member, mask, weight = expand_hops(member, mask, weight, self.hops)
        weight = weight.to(state.dtype)
        if not task.time_varying:
            self._neighbourhood_cache[key] = (member, mask, weight)
        return member, mask, weight

    def tokens(self, state: Tensor, goal: Tensor) -> tuple[TokenSet, TokenSet]:
        """R/J tokens (4 features) and the H backbone's tokens (6 features) of every ego."""
        rj_tokens, energy = self.token_sets(state, goal)
        return rj_tokens, energy.tokens

    def token_sets(self, state: Tensor, goal: Tensor) -> tuple[TokenSet, EnergyTokens]:
        """R/J tokens and everything ``H`` is computed from (method §3, §3.1)."""
        return self.tokens_of_members(*self.members(state, goal))

    def members(self, state: Tensor, goal: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor, int, int]:
        """What :meth:`tokens_of_members` reads: each ego's members' states and goals
        ``[N, S, 4]``, mask, member, weight ``[N, S]``, batch and team size."""
        self._check_state(state, goal)
        member, mask, weight = self.neighbourhoods(state)
        flat_state, flat_goal = state.reshape(-1, STATE), goal.reshape(-1, STATE)
        member_state = gather_rows(flat_state, member)
        task = self.task_for(state.shape[1])
        if task.time_varying and self.hops == 1:
            # A_ij as the function of the positions it is (the graph itself is built detached), so
            # ∇H includes the derivative through the edge weights of backbones that read them
            weight = live_edge_weights(task, member_state, mask, weight)
        return member_state, gather_rows(flat_goal, member), mask, member, weight, state.shape[0], state.shape[1]

    def ego_energies(self, state: Tensor, goal: Tensor) -> tuple[TokenSet, Tensor]:
        """R/J tokens and every ego's ``H^(i)``, ``[N]`` (large teams: by width groups)."""
        members = self.members(state, goal)
        grouped = grouped_energies(self, *members)
        if grouped is not None:
            return grouped
        rj, energy = self.tokens_of_members(*members)
        return rj, self.hamiltonian(energy)

    def tokens_of_members(
        self, member_state: Tensor, member_goal: Tensor, mask: Tensor, member: Tensor, weight: Tensor, batch: int, robots: int,
        with_energy: bool = True,
    ) -> tuple[TokenSet, EnergyTokens | None]:
        """Tokens from the states and goals of each ego's members (slot 0: the ego).

        The centralised head and one robot of the three-round protocol (``lemurs.deploy``)
        both build their tokens here (``with_energy=False``: the R/J tokens alone).

        Shapes:
            member_state, member_goal: ``[N, S, 4]``; mask, member, weight: ``[N, S]``
        """
        relative = relative_from_members(member_state, member_goal, mask)
        rj = TokenSet(relative, mask, member, weight, batch, robots)
        if not with_energy:
            energy = None
        elif not self.matched:
            energy = paper_energy_tokens(rj, self.norm_offset)
        else:
            anchor = self.anchor if self.task.goal_layout or self.anchor == "none" else "self"
            energy = matched_energy_tokens(rj, member_state, member_goal, anchor, self.task.communication_range, self.norm_offset, self.cutoff_plateau)
        return rj, energy

    def _check_state(self, state: Tensor, goal: Tensor) -> None:
        if state.dim() != 3 or state.shape[-1] != STATE:
            raise ValueError(f"state must be [batch, robots, 4], got {list(state.shape)}")
        if goal.shape != state.shape:
            raise ValueError(f"goal must have the state's shape {list(state.shape)}, got {list(goal.shape)}")

    # -- the three terms -------------------------------------------------------------
    def hamiltonian(self, energy: EnergyTokens) -> Tensor:
        """``H^(i)`` of every ego, ``[N]`` (see :class:`EnergyTokens`).

        **Decision** (the split of the 25 encodings): per token, the first 6 encodings
        squared are the diagonal of ``M_i`` for that token's 6 quadratic features, and the
        other 19 squared and summed are its share of the potential ``U_i``. Both are ≥ 0 for
        any weights, so ``H ≥ 0``. Anchored slots (matched structure) keep only the quadratic
        term of their deviation from the goal layout, so ``U = 0`` and ``∇U = 0`` there.
        """
        pairwise = self.energy_context == "pairwise"
        encoding = pairwise_encoding(self.h_encoder, energy.tokens) if pairwise else encode(self.h_encoder, energy.tokens)
        weight = energy.weight.unsqueeze(-1)
        quadratic = (encoding[..., :H_QUADRATIC].pow(2) * energy.quadratic.pow(2) * weight).sum((1, 2))
        potential_weight = weight * energy.potential.unsqueeze(-1).to(encoding.dtype)
        potential = (encoding[..., H_QUADRATIC:].pow(2) * potential_weight).sum((1, 2))
        total = quadratic + potential + energy.kinetic
        if self.own_gains and energy.own_offset is not None:
            total = total + 0.5 * self.own_stiffness() * energy.own_offset.pow(2).sum(-1)
        return total

    def flow_from_gradient(self, r_encoding: Tensor, j_encoding: Tensor, tokens: TokenSet, gradient: Tensor) -> Tensor:
        """``(J − R)∇H`` plus the pair port's forces on the velocity rows, if any: the closed
        loop's field from ``∇H`` (flat ``[N, 4]``), for the eager and the compiled paths alike."""
        flow = self.apply_interconnection(j_encoding, tokens, gradient) - self.apply_dissipation(r_encoding, tokens, gradient)
        if self.pair_port is None:
            return flow
        force = self.pair_port(tokens)
        return flow + torch.cat([torch.zeros_like(force), force], dim=-1)

    def dissipation_factor(self, encoding: Tensor) -> Tensor:
        """``B_ij`` per token: ``[N, S, 4, 4]`` (paper) or ``[N, S, 2, 8]`` (matched, velocity block)."""
        return encoding.unflatten(-1, MATCHED_R_FACTOR if self.matched else (STATE, STATE))

    def interconnection_block(self, encoding: Tensor) -> Tensor:
        """General-form ``Z^J_ij`` per token: ``[N, S, 4, 4]`` (paper) or ``[N, S, 2, 2]``
        (matched: ``B_a B_bᵀ`` of two 2×4 factors, the velocity block)."""
        if not self.matched:
            return encoding.unflatten(-1, (STATE, STATE))
        first, second = encoding[..., : R_WIDTH // 2], encoding[..., R_WIDTH // 2 :]
        first, second = first.unflatten(-1, (VELOCITY, 4)), second.unflatten(-1, (VELOCITY, 4))
        return (first.unsqueeze(-2) * second.unsqueeze(-3)).sum(-1)

    def apply_dissipation(self, encoding: Tensor, tokens: TokenSet, gradient: Tensor) -> Tensor:
        """``R g`` for ``g = ∇H`` (flat ``[N, 4]``), without forming R.

        ``R g|_i = Z_ii g_i + Σ_{j ∈ S_i∖i} Z_ij (g_i − g_j) + Σ_{j: i ∈ S_j} Z_ji (g_i − g_j)``
        on all four coordinates (paper) or on the velocity block only (matched: ``[0, R_vv g_v]``).
        """
        factor = self.dissipation_factor(encoding)
        if not self.matched:
            return laplacian_apply(factor, tokens, gradient)
        velocity = laplacian_apply(factor, tokens, gradient[:, VELOCITY:])
        if self.damping_floor or self.own_gains:
            velocity = velocity + self.own_damping() * gradient[:, VELOCITY:]
        return torch.cat([torch.zeros_like(velocity), velocity], dim=-1)

    def apply_interconnection(self, encoding: Tensor, tokens: TokenSet, gradient: Tensor) -> Tensor:
        """``J g`` for ``g = ∇H`` (flat ``[N, 4]``), without forming J.

        Paper, gyrator: ``J g|_i = z_i [g_v, −g_p]``; general: ``J g|_i = Σ_{j∈S_i} Z_ij g_j −
        Σ_{j: i∈S_j} Z_jiᵀ g_j``. Matched: ``J g = [g_v, −g_p + J_vv g_v]`` with ``J_vv`` the
        per-robot gyrator ``z_i [[0, 1], [−1, 0]]`` or the general form on the velocity block.
        """
        if not self.matched:
            if self.j_form == "gyrator":
                z = encoding[:, 0, :1]
                return z * torch.cat([gradient[:, 2:], -gradient[:, :2]], dim=-1)
            return skew_apply(self.interconnection_block(encoding), tokens, gradient)
        position, velocity = gradient[:, :VELOCITY], gradient[:, VELOCITY:]
        if self.j_form == "gyrator":
            z = encoding[:, 0, :1]
            coupled = z * torch.stack([velocity[:, 1], -velocity[:, 0]], dim=-1)
        else:
            coupled = skew_apply(self.interconnection_block(encoding), tokens, velocity)
        return torch.cat([velocity, coupled - position], dim=-1)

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
            rj_tokens, ego_energy = self.ego_energies(leaf, goal)
            energy = ego_energy.view(batch, robots).sum(1)
            (gradient,) = torch.autograd.grad(energy.sum(), leaf, create_graph=create_graph)
        if not create_graph:
            energy, gradient = energy.detach(), gradient.detach()
            rj_tokens = rj_tokens.with_features(rj_tokens.features.detach())
        flat_gradient = gradient.reshape(-1, STATE)
        r_encoding, j_encoding = encode(self.r_encoder, rj_tokens), encode(self.j_encoder, rj_tokens)
        flow = self.flow_from_gradient(r_encoding, j_encoding, rj_tokens, flat_gradient)
        return Evaluation(flow.view_as(state), gradient, energy, rj_tokens, r_encoding, j_encoding)

    def control(self, state: Tensor, goal: Tensor) -> Tensor:
        """The policy ``u = F_s† [(J − R)∇H − (J_s − R_s)∇H_s]``: velocity rows of ``(J − R)∇H``
        (matched: ``u = −∇_p U + (J_vv − R_vv) v``).

        Shapes:
            state, goal: ``[B, n, 4]``; output: ``[B, n, 2]``
        """
        return self.evaluate(state, goal).flow[..., 2:]

    def energy(self, state: Tensor, goal: Tensor) -> Tensor:
        """``H_θ(x) = Σ_i H^(i)``, ``[B]``."""
        return self.ego_energies(state, goal)[1].view(state.shape[0], state.shape[1]).sum(1)

    def vector_field(self, state: Tensor, goal: Tensor, dynamics: str | None = None) -> Tensor:
        """``dx/dt`` of a rollout: ``[v, u]`` (``"robots"``) or ``(J − R)∇H`` (``"desired"``);
        ``dynamics`` defaults to the policy's training mode."""
        flow = self.evaluate(state, goal).flow
        if (dynamics or self.dynamics) == "desired":
            return flow
        return torch.cat([state[..., 2:], flow[..., 2:]], dim=-1)

    def matching_error(self, state: Tensor, goal: Tensor) -> Tensor:
        """The matching condition's residual per robot, ``‖[(J − R)∇H]_p − v‖``, ``[B, n]``.

        Zero where the executed dynamics (``ṗ = v, v̇ = u``) equal the desired flow: by
        construction under the matched structure; the paper's passivity guarantee covers
        the desired flow only (method §3).
        """
        flow = self.evaluate(state, goal).flow
        return (flow[..., :2] - state[..., 2:]).norm(dim=-1)

    def rollout(
        self,
        state: Tensor,
        goal: Tensor,
        steps: int,
        step: float | None = None,
        solver: str | None = None,
        dynamics: str | None = None,
    ) -> Tensor:
        """Integrate the closed loop from ``state`` for ``steps`` samples of ``step`` seconds.

        ``dynamics``: ``"robots"`` (what the robots execute, ``ṗ = v, v̇ = u``) or
        ``"desired"``; default the policy's training mode.

        Shapes:
            state, goal: ``[B, n, 4]``; output: ``[steps + 1, B, n, 4]`` (``output[0] = state``)
        """
        self._check_state(state, goal)
        dt = self.task.step if step is None else step
        times = torch.arange(steps + 1, dtype=state.dtype, device=state.device) * dt
        method = _check_choice("solver", solver or self.solver, SOLVERS)
        options = {"rtol": self.rtol, "atol": self.atol} if method == "dopri5" else {}
        dynamics = _check_choice("dynamics", dynamics or self.dynamics, DYNAMICS)

        def integrate(field: nn.Module) -> Tensor:
            if self.adjoint and torch.is_grad_enabled():
                return odeint_adjoint(field, state, times, method=method, adjoint_params=tuple(self.parameters()), **options)
            return euler_rollout(field, state, times) if method == "euler" else odeint(field, state, times, method=method, **options)

        if self.compile_enabled:
            from lemurs import compiled

            euler = times if method == "euler" and not self.adjoint else None
            return compiled.rollout(self, state, goal, dynamics, integrate, lambda: ClosedLoop(self, goal, dynamics), euler)
        return integrate(ClosedLoop(self, goal, dynamics))

    def dense_operators(self, state: Tensor, goal: Tensor) -> tuple[Tensor, Tensor]:
        """Full ``J`` and ``R``, ``[B, 4n, 4n]`` each, for checks on small teams
        (:func:`lemurs.operators.dense_operators`)."""
        return dense_operators(self, state, goal)

    def forward(self, state: Tensor, goal: Tensor) -> Tensor:
        """Same as :meth:`control`."""
        return self.control(state, goal)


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
    :class:`PortHamiltonianPolicy` (``backbone_options``, ``structure``, ``anchor``,
    ``j_form``, ``hops``, ``dynamics``, ``solver``, ``adjoint``, ``norm_offset``, ``compile``).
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
