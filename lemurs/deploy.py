"""Distributed deployment: each robot computes its own control from neighbours' messages
in three communication rounds (paper Sec. "Deploying LEMURS", method §3).

1. robot i receives ``x_j`` (and, for the matched head's anchor, the goal ``x̄_j``) from
   every neighbour and computes ``Z^J_ij``, ``Z^R_ij``,
   ``H^(i)`` and ``∂H^(i)/∂x_j`` for ``j ∈ S_i``;
2. it receives ``∂H^(j)/∂x_i``, ``Z^J_ji``, ``Z^R_ji`` and computes ``∂H/∂x_i``,
   ``[J]_ij`` and ``[R]_ij``;
3. it receives ``∂H/∂x_j`` and computes ``u_i``.

Each :class:`RobotController` sees only its own state and goal and what its neighbours
send it; :class:`DistributedTeam` routes the messages along the task's graph and counts
them. The result equals :meth:`PortHamiltonianPolicy.control` (tests check 1e-5). Backbones that encode an ego
from its own tokens deploy this way (self_attention, mlp, the PyG encoders); ``gnn`` and
``gnnsa`` shift tokens with the neighbours' adjacency rows, which these rounds do not carry,
and refuse a one-robot token set with a clear error. This module simulates a team robot by
robot, so it loops over robots by design; it is not the training hot path. One-hop neighbourhoods only (k = 1): for k > 1 messages would have to be
relayed, which the paper's protocol does not describe.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch
from torch import Tensor

from lemurs.backbones.base import TokenSet
from lemurs.head import STATE, VELOCITY, PortHamiltonianPolicy
from lemurs.tasks.graphs import padded_neighbourhoods

_GYRATOR = torch.tensor([[0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0], [-1.0, 0.0, 0.0, 0.0], [0.0, -1.0, 0.0, 0.0]])
#: ``[[0, 1], [−1, 0]]`` on the velocity block, the matched head's gyrator ``J_vv``.
_VELOCITY_GYRATOR = torch.zeros(STATE, STATE)
_VELOCITY_GYRATOR[2, 3], _VELOCITY_GYRATOR[3, 2] = 1.0, -1.0


def _embed(policy: PortHamiltonianPolicy, blocks: Tensor) -> Tensor:
    """Per-slot blocks as 4×4 state blocks: the matched head's 2×2 velocity blocks go to the
    velocity rows and columns (zeros elsewhere); the paper's 4×4 blocks stay as they are."""
    if not policy.matched:
        return blocks
    full = blocks.new_zeros(*blocks.shape[:-2], STATE, STATE)
    full[..., VELOCITY:, VELOCITY:] = blocks
    return full


@dataclass
class Traffic:
    """Messages and floats one robot sent in one control step, per round."""

    messages: list[int] = field(default_factory=lambda: [0, 0, 0])
    floats: list[int] = field(default_factory=lambda: [0, 0, 0])

    def send(self, round_: int, tensors: list[Tensor]) -> None:
        self.messages[round_] += 1
        self.floats[round_] += sum(t.numel() for t in tensors)


class RobotController:
    """Robot ``index``'s side of the three-round protocol.

    Args:
        policy: the trained policy (its three backbones are shared by every robot).
        index: this robot's identifier within the team.
        team_size: n, needed only by fixed-size backbones.
    """

    def __init__(self, policy: PortHamiltonianPolicy, index: int, team_size: int) -> None:
        if policy.hops != 1:
            raise ValueError(f"distributed deployment supports one-hop neighbourhoods only, the policy uses k = {policy.hops}")
        self.policy = policy
        self.index = index
        self.team_size = team_size

    def round_one(
        self,
        state: Tensor,
        goal: Tensor,
        neighbours: dict[int, Tensor],
        weights: dict[int, float],
        neighbour_goals: dict[int, Tensor] | None = None,
    ) -> dict[int, tuple[Tensor, ...]]:
        """From ``x_j`` (and ``x̄_j``) of the neighbours: this robot's encodings, ``H^(i)`` and
        ``∂H^(i)/∂x_j``.

        Returns the round-two message for every neighbour ``j``:
        ``(∂H^(i)/∂x_j, Z^J_ij, Z^R_ij)`` (``Z^J`` empty for the gyrator J).
        """
        policy = self.policy
        order = [self.index, *sorted(neighbours)]
        goals = neighbour_goals or {}
        member_goal = torch.stack([goal, *(goals.get(j, torch.zeros_like(goal)) for j in order[1:])]).unsqueeze(0)
        mask = torch.ones(1, len(order), dtype=torch.bool)
        member = torch.tensor([order])
        weight = torch.tensor([[weights[j] for j in order]], dtype=state.dtype)
        with torch.enable_grad():
            states = torch.stack([state, *(neighbours[j] for j in order[1:])]).detach().requires_grad_(True)
            rj, energy_terms = policy.tokens_of_members(states.unsqueeze(0), member_goal, mask, member, weight, 1, self.team_size)
            energy = policy.hamiltonian(energy_terms).sum()
            (energy_gradient,) = torch.autograd.grad(energy, states)
        with torch.no_grad():
            rj = rj.with_features(rj.features.detach())
            factor = policy.dissipation_factor(policy.r_encoder(rj))[0]
            # Z^R_ij = B Bᵀ: [S, 4, 4] (paper) or the velocity block [S, 2, 2] (matched), sent as is
            self.z_r = factor @ factor.transpose(-1, -2)
            j_encoding = policy.j_encoder(rj)
            general = policy.j_form == "general"
            self.z_j = policy.interconnection_block(j_encoding)[0] if general else j_encoding[0]
            # the pair port's force on this robot, from the neighbour states it already has
            self.pair_force = None if policy.pair_port is None else policy.pair_port(rj)[0]
        self.order = order
        self.own_energy_gradient = energy_gradient[0]
        outgoing = {}
        for slot, j in enumerate(order[1:], start=1):
            j_block = self.z_j[slot] if policy.j_form == "general" else torch.empty(0)
            outgoing[j] = (energy_gradient[slot], j_block, self.z_r[slot])
        return outgoing

    def round_two(self, received: dict[int, tuple[Tensor, ...]]) -> Tensor:
        """From ``(∂H^(j)/∂x_i, Z^J_ji, Z^R_ji)``: ``∂H/∂x_i`` and the blocks of row i of J and R.

        Returns ``∂H/∂x_i``, the round-three message for every neighbour.
        """
        self.energy_gradient = self.own_energy_gradient + sum(message[0] for message in received.values())
        own_r = self.z_r[0]
        self.r_blocks = {}
        self.j_blocks = {}
        for slot, j in enumerate(self.order[1:], start=1):
            edge = self.z_r[slot] + received[j][2]  # Z^R_ij + Z^R_ji
            self.r_blocks[j] = -edge
            own_r = own_r + edge
            if self.policy.j_form == "general":
                self.j_blocks[j] = _embed(self.policy, self.z_j[slot] - received[j][1].T)
        self.r_blocks = {j: _embed(self.policy, block) for j, block in self.r_blocks.items()}
        if self.policy.damping_floor or self.policy.own_gains:  # R_vv + c I: the robot's own damping
            own_r = own_r + self.policy.own_damping() * torch.eye(own_r.shape[-1], dtype=own_r.dtype)
        own_r = _embed(self.policy, own_r)
        self.r_blocks[self.index] = own_r
        if self.policy.matched:
            # [J]_ii = [[0, I], [−I, J_vv,ii]]: the canonical block plus the velocity coupling
            if self.policy.j_form == "general":
                coupling = _embed(self.policy, self.z_j[0] - self.z_j[0].T)
            else:
                coupling = self.z_j[0, 0] * _VELOCITY_GYRATOR.to(own_r)
            self.j_blocks[self.index] = _GYRATOR.to(own_r) + coupling
        elif self.policy.j_form == "general":
            self.j_blocks[self.index] = self.z_j[0] - self.z_j[0].T
        else:
            self.j_blocks[self.index] = self.z_j[0, 0] * _GYRATOR.to(own_r)
        return self.energy_gradient

    def round_three(self, received: dict[int, Tensor]) -> Tensor:
        """From ``∂H/∂x_j``: ``u_i``, the velocity rows of ``Σ_j ([J]_ij − [R]_ij) ∂H/∂x_j``."""
        gradients = {**received, self.index: self.energy_gradient}
        flow = torch.zeros(STATE, dtype=self.energy_gradient.dtype)
        for j, gradient in gradients.items():
            block = -self.r_blocks[j]
            if j in self.j_blocks:
                block = block + self.j_blocks[j]
            flow = flow + block @ gradient
        return flow[2:] if self.pair_force is None else flow[2:] + self.pair_force


class DistributedTeam:
    """Runs one :class:`RobotController` per robot and routes their messages.

    ``team.control(state, goal)`` returns the team's controls and, per robot, the messages
    and floats it sent in each round of that step (:attr:`traffic`).
    """

    def __init__(self, policy: PortHamiltonianPolicy) -> None:
        self.policy = policy
        self.traffic: list[Traffic] = []

    def control(self, state: Tensor, goal: Tensor) -> Tensor:
        """Shapes: state, goal ``[B, n, 4]``; output ``[B, n, 2]``."""
        controls = [self._control_team(state[b : b + 1], goal[b : b + 1]) for b in range(state.shape[0])]
        return torch.cat(controls)

    def _control_team(self, state: Tensor, goal: Tensor) -> Tensor:
        robots = state.shape[1]
        graph = self.policy.task_for(robots).graph(state)
        member, mask, weight = padded_neighbourhoods(graph)  # who hears whom (sensing, not messages)
        neighbours = {i: [int(j) for j in member[i, 1:][mask[i, 1:]]] for i in range(robots)}
        weights = {i: {int(j): float(w) for j, w in zip(member[i][mask[i]], weight[i][mask[i]])} for i in range(robots)}
        robots_ = [RobotController(self.policy, i, robots) for i in range(robots)]
        traffic = [Traffic() for _ in range(robots)]
        x, g = state[0], goal[0]
        # round 1: every robot broadcasts its state to its neighbours
        share_goals = self.policy.matched and self.policy.anchor != "none"  # the anchor reads x̄_j
        inbox_one = {i: {} for i in range(robots)}
        goals_one = {i: {} for i in range(robots)}
        for i in range(robots):
            for j in neighbours[i]:
                inbox_one[j][i] = x[i]
                if share_goals:
                    goals_one[j][i] = g[i]
                traffic[i].send(0, [x[i], g[i]] if share_goals else [x[i]])
        outbox_two = {
            i: robots_[i].round_one(x[i], g[i], inbox_one[i], weights[i], goals_one[i]) for i in range(robots)
        }
        # round 2: ∂H^(i)/∂x_j, Z^J_ij, Z^R_ij to each neighbour j
        inbox_two = {i: {} for i in range(robots)}
        for i in range(robots):
            for j, message in outbox_two[i].items():
                inbox_two[j][i] = message
                traffic[i].send(1, list(message))
        outbox_three = {i: robots_[i].round_two(inbox_two[i]) for i in range(robots)}
        # round 3: ∂H/∂x_i to each neighbour
        inbox_three = {i: {} for i in range(robots)}
        for i in range(robots):
            for j in neighbours[i]:
                inbox_three[j][i] = outbox_three[i]
                traffic[i].send(2, [outbox_three[i]])
        controls = torch.stack([robots_[i].round_three(inbox_three[i]) for i in range(robots)])
        self.traffic = traffic
        return controls.unsqueeze(0)

    def traffic_summary(self) -> dict[str, float]:
        """Mean messages and floats sent per robot in the last step (all three rounds)."""
        if not self.traffic:
            return {"messages_per_robot": 0.0, "floats_per_robot": 0.0}
        messages = [sum(t.messages) for t in self.traffic]
        floats = [sum(t.floats) for t in self.traffic]
        return {
            "messages_per_robot": sum(messages) / len(messages),
            "floats_per_robot": sum(floats) / len(floats),
            "max_messages": float(max(messages)),
            "max_floats": float(max(floats)),
        }
