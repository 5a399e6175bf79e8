"""Expert and learned panels are scaled to their own paths; far-off robots are marked, not lost."""

from __future__ import annotations

from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import pytest
from PIL import Image

from lemurs.studies.figures import animate_expert_and_learned, expert_and_learned_figure, panel_limits


def teams(stray: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """12 robots moving from a circle of radius 2 to the opposite side; one learned robot strays."""
    angles = np.linspace(0, 2 * np.pi, 12, endpoint=False)
    start = np.stack([2 * np.cos(angles), 2 * np.sin(angles)], axis=-1)
    times = np.linspace(0, 1, 26)[:, None, None]
    positions = start * (1 - 2 * times)  # [26, 12, 2]
    expert = np.concatenate([positions, np.zeros_like(positions)], axis=-1)
    learned = expert.copy()
    learned[:, 5, 0] += stray * times[:, 0, 0]  # robot 5 drifts `stray` metres away along x
    goal = np.concatenate([-start, np.zeros_like(start)], axis=-1)
    return expert, learned, goal


def test_a_far_off_learned_robot_leaves_the_expert_panel_at_its_own_scale() -> None:
    expert, learned, goal = teams(stray=500.0)
    figure = expert_and_learned_figure(expert, learned, goal)
    try:
        left, right = figure.axes[:2]
        for axis, (low, high) in ((left.get_xlim(), (-2, 2)), (left.get_ylim(), (-2, 2))):
            assert axis[0] <= low and axis[1] >= high  # all of the expert's paths in view
            assert axis[1] - axis[0] < 6  # ... at their own scale (data span 4 m), not 500 m wide
        width = right.get_xlim()[1] - right.get_xlim()[0]
        assert width < 20  # the learned panel is clipped, not 500 m wide
        notes = [text.get_text() for text in right.texts]
        assert any("1 robot out of view" in note for note in notes), notes
        assert not left.texts
    finally:
        plt.close(figure)


def test_panels_of_close_paths_are_not_clipped() -> None:
    expert, learned, goal = teams(stray=1.0)
    expert_view, learned_view = panel_limits(expert, learned, goal)
    assert learned_view[0][1] >= learned[:, :, 0].max() and learned_view[0][0] <= learned[:, :, 0].min()
    x_width, y_width = (high - low for low, high in expert_view)
    assert x_width == pytest.approx(y_width) and 4 <= x_width < 6  # square, the expert's own 4 m


def test_the_gif_expert_panel_keeps_its_scale_too(tmp_path: Path) -> None:
    expert, learned, goal = teams(stray=500.0)
    path = animate_expert_and_learned(expert, learned, goal, tmp_path / "rollout.gif", step=0.04, max_frames=4)
    with Image.open(path) as gif:
        gif.seek(gif.n_frames - 1)
        frame = np.asarray(gif.convert("RGB")).astype(int)
    left = frame[:, : frame.shape[1] // 2]
    coloured = (np.abs(left - left.mean(axis=-1, keepdims=True)).sum(axis=-1) > 60)  # robots, trails, goals
    rows, columns = np.nonzero(coloured)
    assert columns.max() - columns.min() > left.shape[1] * 0.3  # spread over the panel, not one dot
