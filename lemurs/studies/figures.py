"""Pictures of evaluations: expert vs learned trajectories (paper Fig. 2), the learned energy
over time, attention weights, an animated rollout (GIF) and the scalability plot (paper
Fig. 3, right).

The trajectory panels reuse :func:`lemurs.plotting.plot_trajectories` (start: circle, goal:
cross, path: line) and add each robot's final position (filled dot). Every figure uses
matplotlib's non-interactive Agg backend (set by :mod:`lemurs.plotting`), and the GIF is
written with matplotlib's ``PillowWriter`` (no ffmpeg).

Inputs are time-first tensors or arrays of one team: trajectories ``[samples, robots, 4]``,
goals ``[robots, 4]``.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
import torch
from torch import Tensor

from lemurs.plotting import plot_trajectories  # noqa: I001 - selects the Agg backend first

import matplotlib.pyplot as plt  # noqa: E402

from lemurs.studies.panel_views import Limits, clip_to_view, out_of_view, panel_limits  # noqa: E402

PathLike = str | os.PathLike


def _numpy(value: Tensor | np.ndarray) -> np.ndarray:
    if isinstance(value, Tensor):
        return value.detach().cpu().double().numpy()
    return np.asarray(value, dtype=float)


def _check_team(trajectory: np.ndarray, goal: np.ndarray, name: str) -> None:
    if trajectory.ndim != 3 or trajectory.shape[-1] != 4:
        raise ValueError(f"{name} must be one team's trajectory [samples, robots, 4], got {list(trajectory.shape)}")
    if goal.shape != trajectory.shape[1:]:
        raise ValueError(f"goal must be [robots, 4] = {list(trajectory.shape[1:])}, got {list(goal.shape)}")


def _colour(robots: int, robot: int) -> Any:
    if robots <= 10:
        return plt.get_cmap("tab10")(robot % 10)
    return plt.get_cmap("turbo")(robot / max(1, robots - 1))


def _mark_out_of_view(ax: Any, trajectory: np.ndarray, limits: Limits) -> int:
    """Triangles on the edge for robots that end out of view, and a note; returns their count."""
    robots = trajectory.shape[1]
    outside = out_of_view(trajectory[-1], limits)
    if not outside.any():
        return 0
    edge = clip_to_view(trajectory[-1], limits)
    for robot in np.flatnonzero(outside):
        ax.plot(edge[robot, 0], edge[robot, 1], "^", color=_colour(robots, robot), markersize=8, markeredgecolor="k")
    count = int(outside.sum())
    ax.text(0.02, 0.02, f"{count} robot{'s' if count > 1 else ''} out of view (triangles on the edge)", transform=ax.transAxes,
            fontsize=8, color="crimson", va="bottom")
    return count


def _finish_team_axes(ax: Any, trajectory: np.ndarray, limits: tuple[tuple[float, float], tuple[float, float]]) -> None:
    robots = trajectory.shape[1]
    for robot in range(robots):
        end = trajectory[-1, robot, :2]
        if np.isfinite(end).all():
            ax.plot(end[0], end[1], "o", color=_colour(robots, robot), markersize=4.5)
    ax.plot([], [], "ko", markersize=4.5, label="end")
    ax.legend(loc="upper right", fontsize=8, framealpha=0.85)
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlim(limits[0])
    ax.set_ylim(limits[1])


def _save(figure: Any, path: PathLike, title: str | None, dpi: int) -> Path:
    """Title (if any) and write ``figure`` to ``path``; the caller closes it."""
    if title:
        figure.suptitle(title, fontsize=12)
    path = Path(path)
    figure.savefig(path, dpi=dpi)
    return path

def plot_expert_and_learned(
    expert: Tensor | np.ndarray,
    learned: Tensor | np.ndarray,
    goal: Tensor | np.ndarray,
    path: PathLike,
    *,
    title: str | None = None,
    expert_label: str = "expert",
    learned_label: str = "learned",
    dpi: int = 130,
) -> Path:
    """Expert (left) and learned (right) trajectories from the same start, as paper Fig. 2.

    Each panel has equal axes scaled to its own paths (:func:`panel_limits`), so a far-off
    learned robot never shrinks the expert's picture; robots beyond a clipped learned view
    are marked on its edge.

    Shapes:
        expert, learned: ``[samples, robots, 4]``; goal: ``[robots, 4]``
    """
    figure = expert_and_learned_figure(expert, learned, goal, expert_label=expert_label, learned_label=learned_label)
    try:
        return _save(figure, path, title, dpi)
    finally:
        plt.close(figure)


def expert_and_learned_figure(
    expert: Tensor | np.ndarray,
    learned: Tensor | np.ndarray,
    goal: Tensor | np.ndarray,
    *,
    expert_label: str = "expert",
    learned_label: str = "learned",
) -> Any:
    """The open figure of :func:`plot_expert_and_learned` (the caller closes it)."""
    expert, learned, goal = _numpy(expert), _numpy(learned), _numpy(goal)
    _check_team(expert, goal, "expert")
    _check_team(learned, goal, "learned")
    limits = panel_limits(expert, learned, goal)
    figure, axes = plt.subplots(1, 2, figsize=(11, 5.8), layout="constrained")
    for ax, trajectory, label, view in zip(axes, (expert, learned), (expert_label, learned_label), limits):
        plot_trajectories(torch.from_numpy(trajectory), torch.from_numpy(goal), title=label, ax=ax)
        _finish_team_axes(ax, trajectory, view)
        _mark_out_of_view(ax, trajectory, view)
    return figure


def plot_energy(
    times: Tensor | np.ndarray,
    energy: Mapping[int, Tensor | np.ndarray],
    matching: Mapping[int, tuple[Tensor | np.ndarray, Tensor | np.ndarray]] | None,
    path: PathLike,
    *,
    title: str | None = None,
    dpi: int = 130,
) -> Path:
    """The learned energy along the rollouts, relative to its start, per team size.

    Left: ``H_θ(x(t)) / H_θ(x(0))``, mean over trials with the min–max band (log scale).
    Right (when ``matching`` is given): the matching-condition residual
    ``‖[(J − R)∇H]_p − v‖`` averaged over robots and trials — where it is zero the executed
    dynamics follow the passive desired flow (method §3).

    Shapes:
        times: ``[samples]``; energy[n]: ``[samples, trials]``; matching[n]: ``(times [S], residual [S, trials, robots])``
    """
    times = _numpy(times)
    panels = 2 if matching else 1
    figure, axes = plt.subplots(1, panels, figsize=(6.2 * panels, 4.6), squeeze=False, layout="constrained")
    axes = axes[0]
    try:
        for index, robots in enumerate(sorted(energy)):
            colour = plt.get_cmap("viridis")(index / max(1, len(energy) - 1))
            values = _numpy(energy[robots])
            start = values[:1]
            with np.errstate(divide="ignore", invalid="ignore"):
                ratio = np.where(start > 0, values / start, np.nan)
            finite = np.isfinite(ratio).all(axis=0)
            if finite.any():
                kept = ratio[:, finite]
                axes[0].plot(times, kept.mean(axis=1), color=colour, label=f"n = {robots}")
                axes[0].fill_between(times, kept.min(axis=1), kept.max(axis=1), color=colour, alpha=0.2, linewidth=0)
            if matching:
                matching_times, residual = _numpy(matching[robots][0]), _numpy(matching[robots][1]).mean(axis=2)
                residual = residual[:, np.isfinite(residual).all(axis=0)]
                if residual.size:
                    axes[1].plot(matching_times, residual.mean(axis=1), color=colour, label=f"n = {robots}")
        axes[0].set_yscale("log")
        axes[0].set_xlabel("time [s]")
        axes[0].set_ylabel("H(t) / H(0)")
        axes[0].set_title("learned energy (mean, min–max over trials)")
        axes[0].grid(True, which="both", alpha=0.3)
        axes[0].legend(fontsize=8)
        if matching:
            axes[1].set_xlabel("time [s]")
            axes[1].set_ylabel("‖[(J − R)∇H]_p − v‖  [m/s]")
            axes[1].set_title("matching-condition residual (mean)")
            axes[1].grid(True, alpha=0.3)
            axes[1].legend(fontsize=8)
        return _save(figure, path, title, dpi)
    finally:
        plt.close(figure)


def plot_attention(
    positions: Tensor | np.ndarray,
    ego: int,
    members: Sequence[int],
    maps: Mapping[str, Sequence[Tensor | np.ndarray]],
    path: PathLike,
    *,
    goal: Tensor | np.ndarray | None = None,
    title: str | None = None,
    dpi: int = 130,
) -> Path:
    """Attention weights of one ego's token set, per encoder (R, J, H) and layer.

    Left: the team at that instant, the ego's edges drawn with a width proportional to the
    weight the ego's self token gives each member in the first layer of the last encoder
    listed (H).
    Right: each map ``softmax(S)`` (rows: queries, columns: keys; both the tokens of
    ``S_i``, self first), as in the self-attention backbone's ``attention_maps``.

    Shapes:
        positions: ``[robots, >= 2]``; members: ``|S_i|`` robot indices (self first);
        maps[role][layer]: ``[|S_i|, |S_i|]``
    """
    positions = _numpy(positions)
    roles = list(maps)
    layers = max(len(maps[role]) for role in roles)
    labels = [f"{member}" + (" (self)" if k == 0 else "") for k, member in enumerate(members)]
    size = len(members)
    figure = plt.figure(figsize=(4.6 + 3.1 * layers, 2.8 * len(roles) + 0.6), layout="constrained")
    grid = figure.add_gridspec(len(roles), layers + 1, width_ratios=[1.6] + [1.0] * layers)
    try:
        scene = figure.add_subplot(grid[:, 0])
        scene.scatter(positions[:, 0], positions[:, 1], s=18, color="0.6", zorder=2, label="robots")
        first = _numpy(maps[roles[-1]][0])[0]  # the ego's self-token row, first layer
        strongest = max(float(first[1:].max()), 1e-12) if size > 1 else 1.0
        for k, member in enumerate(members[1:], start=1):
            scene.plot(
                [positions[ego, 0], positions[member, 0]],
                [positions[ego, 1], positions[member, 1]],
                color="tab:red",
                linewidth=0.5 + 5.0 * float(first[k]) / strongest,
                alpha=0.8,
                zorder=1,
            )
            scene.annotate(f"{member}: {first[k]:.2f}", positions[member, :2], fontsize=7, xytext=(3, 3), textcoords="offset points")
        scene.scatter([positions[ego, 0]], [positions[ego, 1]], s=60, color="tab:red", zorder=3, label=f"ego {ego}")
        if goal is not None:
            goal = _numpy(goal)
            scene.plot(goal[ego, 0], goal[ego, 1], "x", color="tab:red", markersize=8, markeredgewidth=2, label="ego's goal")
        scene.set_aspect("equal", adjustable="datalim")
        scene.grid(True, alpha=0.3)
        scene.set_xlabel("x [m]")
        scene.set_ylabel("y [m]")
        scene.set_title(f"edges: the ego's {roles[-1]} attention to each neighbour (layer 1)", fontsize=9)
        scene.legend(fontsize=7, loc="best")
        image = None
        # one colour scale for every map, up to the largest weight (uniform attention is 1/|S_i|)
        top = max(float(_numpy(weights).max()) for role in roles for weights in maps[role])
        top = max(top, 1.0 / max(1, size)) * 1.02
        for row, role in enumerate(roles):
            for column, weights in enumerate(maps[role]):
                ax = figure.add_subplot(grid[row, column + 1])
                values = _numpy(weights)
                image = ax.imshow(values, vmin=0.0, vmax=top, cmap="magma")
                ax.set_xticks(range(size), labels, fontsize=7, rotation=45 if size > 4 else 0)
                ax.set_yticks(range(size), labels, fontsize=7)
                if size <= 6:
                    for i in range(size):
                        for j in range(size):
                            ax.text(j, i, f"{values[i, j]:.2f}", ha="center", va="center", fontsize=7,
                                    color="white" if values[i, j] < 0.6 * top else "black")
                ax.set_title(f"{role} encoder, layer {column + 1}", fontsize=9)
                if column == 0:
                    ax.set_ylabel("query token")
                if row == len(roles) - 1:
                    ax.set_xlabel("key token")
        if image is not None:
            figure.colorbar(image, ax=figure.axes[1:], shrink=0.8, label=f"attention weight (uniform: 1/{size} = {1 / size:.2f})")
        if title:
            figure.suptitle(title, fontsize=11)
        path = Path(path)
        figure.savefig(path, dpi=dpi, bbox_inches="tight")
    finally:
        plt.close(figure)
    return path


def animate_expert_and_learned(
    expert: Tensor | np.ndarray,
    learned: Tensor | np.ndarray,
    goal: Tensor | np.ndarray,
    path: PathLike,
    *,
    step: float,
    title: str | None = None,
    max_frames: int = 60,
    dpi: int = 80,
) -> Path:
    """An animated GIF of the expert (left) and learned (right) rollouts, side by side.

    At most ``max_frames`` evenly spaced samples are drawn (the last one always), each robot
    with its trail so far, its current position and its goal; the GIF plays in about real
    time (2 to 25 frames per second). Written with matplotlib's ``PillowWriter``.

    Shapes:
        expert, learned: ``[samples, robots, 4]``; goal: ``[robots, 4]``
    """
    from matplotlib.animation import PillowWriter

    expert, learned, goal = _numpy(expert), _numpy(learned), _numpy(goal)
    _check_team(expert, goal, "expert")
    _check_team(learned, goal, "learned")
    if max_frames < 2:
        raise ValueError(f"max_frames must be at least 2, got {max_frames}")
    samples = min(expert.shape[0], learned.shape[0])
    frames = sorted(set(np.linspace(0, samples - 1, min(samples, max_frames)).round().astype(int).tolist()))
    duration = (samples - 1) * step
    fps = min(25.0, max(2.0, len(frames) / duration)) if duration > 0 else 10.0
    robots = goal.shape[0]
    colours = [_colour(robots, robot) for robot in range(robots)]
    views = panel_limits(expert, learned, goal)
    figure, axes = plt.subplots(1, 2, figsize=(9, 4.8))
    artists = []
    for ax, trajectory, label, limits in zip(axes, (expert, learned), ("expert", "learned"), views):
        if out_of_view(trajectory[:, :, :2].reshape(-1, 2), limits).any():
            label = f"{label} (robots out of view drawn on the edge)"
        ax.scatter(goal[:, 0], goal[:, 1], marker="x", c=colours, s=40, linewidths=1.6, label="goal")
        trails = [ax.plot([], [], color=colours[r], linewidth=1.0, alpha=0.8)[0] for r in range(robots)]
        dots = ax.scatter(trajectory[0, :, 0], trajectory[0, :, 1], c=colours, s=28, zorder=3, label="robot")
        ax.set_xlim(limits[0])
        ax.set_ylim(limits[1])
        ax.set_aspect("equal", adjustable="box")
        ax.grid(True, alpha=0.3)
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.set_title(label)
        ax.legend(loc="upper right", fontsize=8)
        artists.append((trajectory, trails, dots))
    clock = figure.text(0.5, 0.01, "", ha="center", fontsize=10)
    if title:
        figure.suptitle(title, fontsize=11)
    figure.tight_layout(rect=(0, 0.04, 1, 1))
    path = Path(path)
    writer = PillowWriter(fps=fps)
    try:
        # Draw the static parts (axes, ticks, legends, goals) once, then every frame draws
        # only the trails, the robots and the clock over that picture: text layout dominates
        # the cost of a full redraw.
        figure.set_dpi(dpi)
        moving = [clock] + [artist for _, trails, dots in artists for artist in (*trails, dots)]
        for artist in moving:
            artist.set_visible(False)
        figure.canvas.draw()
        background = np.asarray(figure.canvas.buffer_rgba()).copy()
        for artist in figure.get_children():
            if artist is not clock and artist not in axes:
                artist.set_visible(False)
        for ax in axes:
            for artist in ax.get_children():
                artist.set_visible(False)
        figure.figimage(background, xo=0, yo=0, origin="upper", zorder=-10)
        for artist in moving:
            artist.set_visible(True)
        with writer.saving(figure, str(path), dpi):
            for frame in frames:
                for index, (trajectory, trails, dots) in enumerate(artists):
                    for robot, trail in enumerate(trails):
                        trail.set_data(trajectory[: frame + 1, robot, 0], trajectory[: frame + 1, robot, 1])
                    dots.set_offsets(clip_to_view(trajectory[frame], views[index]))
                clock.set_text(f"t = {frame * step:.2f} s")
                writer.grab_frame()
    finally:
        plt.close(figure)
    return path


def plot_scalability(
    rows: Sequence[Mapping[str, Any]],
    path: PathLike,
    *,
    metric: str = "loss_per_robot",
    ylabel: str = "test loss / n",
    title: str | None = None,
    dpi: int = 130,
) -> Path:
    """Test loss normalised by n against the evaluation team size (paper Fig. 3, right).

    One panel per task, one line per training team size, mean ± std over seeds (error bars
    and a band). ``rows`` are the aggregated rows of :func:`lemurs.studies.scalability.aggregate`:
    ``task``, ``train_robots``, ``robots``, ``{metric}_mean``, ``{metric}_std``.
    """
    tasks = sorted({row["task"] for row in rows})
    if not tasks:
        raise ValueError("nothing to plot: no evaluated runs")
    figure, axes = plt.subplots(1, len(tasks), figsize=(5.2 * len(tasks), 4.4), squeeze=False, layout="constrained")
    axes = axes[0]
    try:
        for ax, task in zip(axes, tasks):
            task_rows = [row for row in rows if row["task"] == task]
            trained = sorted({row["train_robots"] for row in task_rows})
            for index, train in enumerate(trained):
                line = sorted(
                    (row for row in task_rows if row["train_robots"] == train and row.get(f"{metric}_mean") is not None),
                    key=lambda row: row["robots"],
                )
                if not line:
                    continue
                x = np.array([row["robots"] for row in line], dtype=float)
                mean = np.array([row[f"{metric}_mean"] for row in line], dtype=float)
                std = np.array([row.get(f"{metric}_std") or 0.0 for row in line], dtype=float)
                colour = plt.get_cmap("tab10")(index % 10)
                seeds = max(int(row.get("runs", 1)) for row in line)
                ax.errorbar(x, mean, yerr=std, color=colour, marker="o", capsize=3, label=f"trained with n = {train} ({seeds} seeds)")
                low = np.clip(mean - std, a_min=mean * 1e-3, a_max=None)
                ax.fill_between(x, low, mean + std, color=colour, alpha=0.15, linewidth=0)
            sizes = sorted({row["robots"] for row in task_rows})
            ax.set_xscale("log", base=2)
            ax.set_xticks(sizes, [str(s) for s in sizes])
            ax.set_yscale("log")
            ax.set_xlabel("robots at evaluation, n")
            ax.set_ylabel(ylabel)
            ax.set_title(task)
            ax.grid(True, which="both", alpha=0.3)
            ax.legend(fontsize=8)
        return _save(figure, path, title, dpi)
    finally:
        plt.close(figure)


def attention_snapshot(policy: Any, trajectory: Tensor, goal: Tensor, ego: int | None = None) -> dict[str, Any] | None:
    """The attention maps of one ego at the rollout sample where its token set is largest.

    With ``ego=None`` the (sample, ego) pair with the most neighbours is chosen (ties: the
    earliest sample, then the lowest robot index), so a time-varying graph shows a crowded
    moment. Returns ``None`` for backbones without ``attention_maps`` (only self-attention
    encoders have one). Otherwise ``{"time_index", "ego", "positions" [n, 2], "members"
    [|S_i|] (robot indices, self first), "maps": {"R": [...], "J": [...], "H": [...]}}`` with
    each map ``[|S_i|, |S_i|]``.

    Shapes:
        trajectory: ``[samples, robots, 4]`` (one team); goal: ``[robots, 4]``
    """
    encoders = {"R": policy.r_encoder, "J": policy.j_encoder, "H": policy.h_encoder}
    if not all(hasattr(encoder, "attention_maps") for encoder in encoders.values()):
        return None
    robots = trajectory.shape[1]
    finite = torch.isfinite(trajectory).all(dim=(1, 2))
    if not bool(finite.any()):
        return None
    candidates = torch.nonzero(finite).flatten()
    with torch.no_grad():
        _, mask, _ = policy.neighbourhoods(trajectory[candidates])
        counts = mask.sum(dim=1).view(len(candidates), robots)
        if ego is None:
            flat = int(torch.argmax(counts.flatten()))  # first maximum: earliest sample, lowest ego
            best, ego = int(candidates[flat // robots]), flat % robots
        else:
            best = int(candidates[int(torch.argmax(counts[:, ego]))])
        state = trajectory[best].unsqueeze(0)
        rj_tokens, h_tokens = policy.tokens(state, goal.unsqueeze(0))
        maps = {}
        for role, encoder in encoders.items():
            tokens = h_tokens if role == "H" else rj_tokens
            size = int(tokens.mask[ego].sum())
            maps[role] = [layer[ego, :size, :size].clone() for layer in encoder.attention_maps(tokens)]
        members = rj_tokens.member_robot[ego, : int(rj_tokens.mask[ego].sum())].tolist()
    return {"time_index": best, "ego": ego, "positions": state[0, :, :2].clone(), "members": members, "maps": maps}


__all__ = [
    "animate_expert_and_learned",
    "attention_snapshot",
    "plot_attention",
    "plot_energy",
    "expert_and_learned_figure",
    "panel_limits",
    "plot_expert_and_learned",
    "plot_scalability",
]
