"""Distances between the robots of a team over a trajectory, and the summary metrics of
demonstrations (method §4): the one home of the minimum inter-robot distance, of the
close-pair count, of the final distance to the goals and of the test loss against the expert
(:func:`trajectory_loss`), used by the dataset metadata, the closed-loop validation of
training and the evaluation (:mod:`lemurs.studies.metrics`).

Pairs are the unordered robot pairs ``i < j`` of a team; the pairwise work is chunked so
that about ``max_elements`` pair distances exist at once, whatever the team size or horizon.
Trajectories are time first, ``[samples, batch, robots, 4]``.
"""

from __future__ import annotations

import torch
from torch import Tensor

from lemurs.tasks.base import STATE_DIM
from lemurs.tasks.graphs import squared_norm, upper_pairs


def _as_time_batch(trajectory: Tensor, goal: Tensor) -> tuple[Tensor, Tensor]:
    if trajectory.dim() == 3:
        trajectory = trajectory[:, None]
    if goal.dim() == 2:
        goal = goal[None]
    if trajectory.dim() != 4 or trajectory.shape[-1] != STATE_DIM:
        raise ValueError(f"trajectory must be [samples, batch, robots, 4], got {list(trajectory.shape)}")
    if goal.shape != trajectory.shape[1:]:
        raise ValueError(f"goal must be [batch, robots, 4] = {list(trajectory.shape[1:])}, got {list(goal.shape)}")
    return trajectory, goal


def _check_against_expert(
    rollout: Tensor, expert: Tensor, name: str, shape_of: str, measure: str, needs_a_step: bool = True
) -> None:
    """ValueError unless ``rollout`` is ``[samples, trials, robots, 4]``, ``expert`` has its shape and
    (``needs_a_step``) there is a sample after the start."""
    if rollout.dim() != 4 or rollout.shape[-1] != STATE_DIM:
        raise ValueError(f"{name} must be [samples, trials, robots, 4], got {list(rollout.shape)}")
    if expert.shape != rollout.shape:
        raise ValueError(f"expert must have {shape_of} shape {list(rollout.shape)}, got {list(expert.shape)}")
    if needs_a_step and rollout.shape[0] < 2:
        raise ValueError(f"{measure} needs at least one step after the start (samples >= 2)")


def trajectory_loss(learned: Tensor, expert: Tensor, per_robot: bool = True, include_start: bool = False) -> Tensor:
    """Test loss of the learned rollout against the expert's, per trial (method §4, paper Eq. (loss_function)).

    ``ℓ = (1/K) Σ_{r=1}^{K} Σ_i ‖x_i(rT) − x̄_i(rT)‖²``, divided by ``n`` when ``per_robot``
    (the paper's scalability plot normalises the test loss by the team size).

    **Decision**: the average runs over the ``K`` predicted samples ``r = 1 … K``; the start
    (``r = 0``) is shared by construction and adds zero error. ``include_start=True``
    averages over all ``K + 1`` samples instead.

    Shapes:
        learned, expert: ``[K + 1, trials, robots, 4]``; output: ``[trials]``
    """
    _check_against_expert(learned, expert, "learned", "the learned trajectory's", "trajectory_loss", not include_start)
    error = (learned - expert).pow(2)
    if not include_start:
        error = error[1:]
    loss = error.sum(dim=(2, 3)).mean(dim=0)
    return loss / learned.shape[2] if per_robot else loss


def tracking_error(trajectory: Tensor, expert: Tensor) -> Tensor:
    """How far a rollout's robots are from the expert's over the horizon, per trial (method §4):
    ``(1/(K n)) Σ_{r=1}^{K} Σ_i ‖p_i(rT) − p̄ᵉ_i(rT)‖`` with ``pᵉ`` the expert's positions from
    the same start (the start itself, shared, is left out as in :func:`trajectory_loss`).

    Divided by the same quantity for the task's no-interaction reference it is the
    *interaction ratio* of an evaluation.

    Shapes:
        trajectory, expert: ``[K + 1, trials, robots, 4]``; output: ``[trials]``
    """
    _check_against_expert(trajectory, expert, "trajectory", "the trajectory's", "tracking_error")
    distance = torch.linalg.vector_norm(trajectory[1:, ..., :2] - expert[1:, ..., :2], dim=-1)
    return distance.mean(dim=(0, 2))


def interaction_ratio(trajectory: Tensor, reference: Tensor, expert: Tensor) -> Tensor:
    """The interaction ratio per trial (method §4.4): ``tracking_error(trajectory, expert)`` over
    ``tracking_error(reference, expert)``, the reference being the task's no-interaction
    rollout from the same start; NaN where the reference follows the expert exactly (the
    expert's interaction terms never acted), the ratio being undefined there.

    Shapes:
        trajectory, reference, expert: ``[K + 1, trials, robots, 4]``; output: ``[trials]``
    """
    ignoring = tracking_error(reference, expert)
    return torch.where(ignoring > 0, tracking_error(trajectory, expert) / ignoring, torch.full_like(ignoring, float("nan")))


def final_goal_distance(trajectory: Tensor, goal: Tensor) -> tuple[Tensor, Tensor]:
    """Distance of every robot's final position to its goal position, mean and max over robots.

    ``d_i = ‖p_i(K) − p̄_i‖``. For flocking ``p̄_i`` is the origin, so this is the distance
    of each robot to the origin (which the flock's spacing keeps away from zero). The one
    home of the final goal distance: training's closed-loop score and the evaluation use it.

    Shapes:
        trajectory: ``[samples, trials, robots, 4]``; goal: ``[trials, robots, 4]``
        output: ``(mean, max)``, ``[trials]`` each
    """
    if trajectory.dim() != 4 or trajectory.shape[-1] != STATE_DIM:
        raise ValueError(f"trajectory must be [samples, trials, robots, 4], got {list(trajectory.shape)}")
    if goal.shape != trajectory.shape[1:]:
        raise ValueError(f"goal must be [trials, robots, 4] = {list(trajectory.shape[1:])}, got {list(goal.shape)}")
    distance = torch.linalg.vector_norm(trajectory[-1, ..., :2] - goal[..., :2], dim=-1)
    return distance.mean(dim=-1), distance.amax(dim=-1)


def _pair_squared(x: Tensor, y: Tensor, low: Tensor, high: Tensor) -> Tensor:
    """Squared distances of the robot pairs (low, high); x, y ``[..., n]`` → ``[..., P]``."""
    return squared_norm(x.index_select(-1, high) - x.index_select(-1, low), y.index_select(-1, high) - y.index_select(-1, low))


def _closest_all_frames(trajectory: Tensor, max_elements: int, closer_than: float | None) -> tuple[Tensor, Tensor | None]:
    """Every pair at every sample, in chunks: the minimum distance per team and, with
    ``closer_than``, the number of pairs closer than it (strictly) at some sample.
    ``[K, B, n, 4] → ([B], [B] long or None)``."""
    samples, batch, robots, _ = trajectory.shape
    result = trajectory.new_full((batch,), float("inf"))
    close = None if closer_than is None else torch.zeros(batch, dtype=torch.long, device=trajectory.device)
    if robots < 2:
        return result, close
    low, high = upper_pairs(robots, str(trajectory.device))
    pairs = low.numel()
    x, y = trajectory[..., 0], trajectory[..., 1]
    team_chunk = max(1, min(batch, max_elements // pairs))
    time_chunk = max(1, max_elements // (team_chunk * pairs))
    threshold = None if closer_than is None else float(closer_than) ** 2
    for b0 in range(0, batch, team_chunk):
        best = result[b0 : b0 + team_chunk]
        came_close = None if threshold is None else torch.zeros(best.numel(), pairs, dtype=torch.bool, device=trajectory.device)
        for t0 in range(0, samples, time_chunk):
            chunk_x = x[t0 : t0 + time_chunk, b0 : b0 + team_chunk].contiguous()
            chunk_y = y[t0 : t0 + time_chunk, b0 : b0 + team_chunk].contiguous()
            squared = _pair_squared(chunk_x, chunk_y, low, high)  # [t, b, P]
            best = torch.minimum(best, squared.amin(dim=(0, 2)))  # NaN propagates
            if came_close is not None:
                came_close |= (squared < threshold).any(dim=0)
        result[b0 : b0 + team_chunk] = best
        if close is not None and came_close is not None:
            close[b0 : b0 + team_chunk] = came_close.sum(dim=1)
    return torch.sqrt(result), close


def _min_distance_all_frames(trajectory: Tensor, max_elements: int = 1 << 18) -> Tensor:
    """Reference: every pair at every sample, in chunks. ``[K, B, n, 4] → [B]``."""
    return _closest_all_frames(trajectory, max_elements, None)[0]


def closest_approach(trajectory: Tensor, closer_than: float, max_elements: int = 1 << 20) -> tuple[Tensor, Tensor]:
    """Minimum inter-robot distance and number of close pairs over a trajectory, per team.

    * minimum: ``min_{t, i ≠ j} ‖p_i(t) − p_j(t)‖`` (the value of :func:`min_inter_robot_distance`);
    * close pairs: the unordered pairs ``{i, j}`` closer than ``closer_than`` (strictly) at
      one sample at least (a pair that approaches twice counts once).

    Every pair is measured at every sample (the count needs them all), in chunks of about
    ``max_elements`` pair distances. NaN propagates to the minimum.

    Shapes:
        trajectory: ``[samples, batch, robots, 4]`` → ``([batch], [batch] long)``
    """
    minimum, close = _closest_all_frames(trajectory, max_elements, closer_than)
    assert close is not None
    return minimum, close


def min_inter_robot_distance(trajectory: Tensor, max_elements: int = 1 << 20, stride: int = 8) -> Tensor:
    """Smallest distance between two robots of the same team over time, per team (exact).

    Every pair is measured at every ``stride``-th sample (and the last). That gives an
    upper bound U on each team's minimum; between two measured samples a pair's distance
    cannot drop below ``max(d_start, d_end) − (path length of both robots in between)``
    (triangle inequality), so only the (pair, segment) combinations whose bound is below U
    are measured at every sample. The result equals all pairs at all samples
    (:func:`_min_distance_all_frames`) at several times less work on smooth trajectories.
    Still O(n²) per measured sample (metrics, not the ODE hot path), chunked so that about
    ``max_elements`` pair distances exist at once (works for n = 1024). NaN propagates: a
    team with a NaN position anywhere gets NaN.

    Shapes:
        trajectory: ``[samples, batch, robots, 4]`` → ``[batch]``
    """
    samples, batch, robots, _ = trajectory.shape
    if robots < 2:
        return trajectory.new_full((batch,), float("inf"))
    if samples <= 2 * stride or robots <= 8:
        return _min_distance_all_frames(trajectory, max_elements)
    device = trajectory.device
    low, high = upper_pairs(robots, str(device))
    pairs = low.numel()
    measured = torch.arange(0, samples, stride, device=device)
    if int(measured[-1]) != samples - 1:
        measured = torch.cat([measured, torch.tensor([samples - 1], device=device)])
    segment_start, segment_end = measured[:-1], measured[1:]
    x = trajectory[..., 0].contiguous()  # [K, B, n]
    y = trajectory[..., 1].contiguous()
    flat_x, flat_y = x.view(-1), y.view(-1)
    step_length = torch.sqrt(squared_norm(x[1:] - x[:-1], y[1:] - y[:-1]))  # [K-1, B, n]
    path = torch.cat([step_length.new_zeros(1, batch, robots), step_length.cumsum(0)])  # from sample 0
    segment_path = path[segment_end] - path[segment_start]  # [S-1, B, n]
    offsets = torch.arange(1, stride, device=device)
    per_team = measured.numel() * pairs
    team_chunk = max(1, min(batch, max_elements // per_team))
    pair_chunk = max(1, min(pairs, max_elements // (team_chunk * measured.numel())))
    measured_x, measured_y = x[measured], y[measured]  # [S, B, n]
    result = trajectory.new_full((batch,), float("inf"))  # squared
    for b0 in range(0, batch, team_chunk):
        teams = slice(b0, b0 + team_chunk)
        chunk_x, chunk_y = measured_x[:, teams].contiguous(), measured_y[:, teams].contiguous()
        pair_blocks = [(low[p0 : p0 + pair_chunk], high[p0 : p0 + pair_chunk]) for p0 in range(0, pairs, pair_chunk)]
        kept = len(pair_blocks) == 1  # one block: keep its distances for the second pass
        best = result[teams].clone()
        distances = []
        for block_low, block_high in pair_blocks:  # pass 1: the bound from the measured samples
            squared = _pair_squared(chunk_x, chunk_y, block_low, block_high)  # [S, b, P']
            best = torch.minimum(best, squared.amin(dim=(0, 2)))
            if kept:
                distances.append(squared)
        bound = torch.sqrt(best)
        threshold = (bound + 1e-5 * (1.0 + bound))[None, :, None]  # float rounding margin
        for index, (block_low, block_high) in enumerate(pair_blocks):  # pass 2: segments that may dip below
            squared = distances[index] if kept else _pair_squared(chunk_x, chunk_y, block_low, block_high)
            distance = torch.sqrt(squared)
            block_path = segment_path[:, teams]
            motion = block_path.index_select(-1, block_low) + block_path.index_select(-1, block_high)
            lower = torch.maximum(distance[:-1], distance[1:]) - motion
            segment, team, pair = (lower < threshold).nonzero(as_tuple=True)
            if segment.numel() == 0:
                continue
            frames = torch.minimum(segment_start[segment][:, None] + offsets, segment_end[segment][:, None])
            row = (frames * batch + (team + b0)[:, None]) * robots  # [C, stride - 1]
            first, second = row + block_low[pair][:, None], row + block_high[pair][:, None]
            candidate = squared_norm(
                flat_x.take(second) - flat_x.take(first), flat_y.take(second) - flat_y.take(first)
            ).amin(1)
            best = best.scatter_reduce(0, team, candidate, reduce="amin")
        result[teams] = best
    broken = ~(torch.isfinite(x).all(dim=(0, 2)) & torch.isfinite(y).all(dim=(0, 2)))  # NaN between measured samples too
    return torch.sqrt(torch.where(broken, float("nan"), result))


def demonstration_metrics(trajectory: Tensor, goal: Tensor) -> dict[str, float]:
    """Summary metrics of trajectories against their goals.

    Args:
        trajectory: ``[samples, batch, robots, 4]`` (time first) or ``[samples, robots, 4]``.
        goal: ``[batch, robots, 4]`` (or ``[robots, 4]``); flocking's goal is the origin.

    Returns:
        ``final_distance_mean`` / ``final_distance_max``: ‖p_i(K) − p̄_i‖ at the last sample,
        averaged / maximised over teams and robots; ``min_inter_robot_distance``: the smallest
        distance between two robots of a team over the whole trajectory, over all teams;
        ``min_inter_robot_distance_mean``: that minimum per team, averaged over teams;
        ``nonfinite_trajectories``: teams containing NaN or inf (excluded from the others).
    """
    trajectory, goal = _as_time_batch(trajectory, goal)
    finite = torch.isfinite(trajectory).all(dim=(0, 2, 3))
    nonfinite = int((~finite).sum())
    trajectory, goal = trajectory[:, finite], goal[finite]
    if trajectory.shape[1] == 0:
        nan = float("nan")
        return {
            "final_distance_mean": nan,
            "final_distance_max": nan,
            "min_inter_robot_distance": nan,
            "min_inter_robot_distance_mean": nan,
            "nonfinite_trajectories": nonfinite,
        }
    final = torch.linalg.vector_norm(trajectory[-1, ..., :2] - goal[..., :2], dim=-1)
    closest = min_inter_robot_distance(trajectory)
    return {
        "final_distance_mean": float(final.mean()),
        "final_distance_max": float(final.max()),
        "min_inter_robot_distance": float(closest.min()),
        "min_inter_robot_distance_mean": float(closest.mean()),
        "nonfinite_trajectories": nonfinite,
    }
