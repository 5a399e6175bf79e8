"""The views of the expert and learned panels: each scaled to its own paths.

A far-off learned robot must not shrink the expert's picture to a dot, so every panel gets
equal, square limits of its own data and the goals; a learned panel that would be more than
:data:`CLIP_FACTOR` times as wide as the expert's is clipped around the expert's view, and
the robots beyond it are drawn on its edge (:func:`clip_to_view`).
"""

from __future__ import annotations

from typing import Sequence

import numpy as np


def square_limits(arrays: Sequence[np.ndarray], margin: float = 0.08) -> tuple[tuple[float, float], tuple[float, float]]:
    """Common square-ish x and y limits of the finite positions of ``arrays`` ``[..., >= 2]``."""
    points = np.concatenate([a[..., :2].reshape(-1, 2) for a in arrays])
    points = points[np.isfinite(points).all(axis=1)]
    if points.size == 0:
        return (-1.0, 1.0), (-1.0, 1.0)
    low, high = points.min(axis=0), points.max(axis=0)
    centre, half = (low + high) / 2, max(float((high - low).max()) / 2, 0.5) * (1 + margin)
    return (centre[0] - half, centre[0] + half), (centre[1] - half, centre[1] + half)


#: A learned panel wider than this many times the expert's is clipped to that width.
CLIP_FACTOR = 3.0
Limits = tuple[tuple[float, float], tuple[float, float]]


def panel_limits(expert: np.ndarray, learned: np.ndarray, goal: np.ndarray) -> tuple[Limits, Limits]:
    """The expert and learned panels' limits, each scaled to its own paths and the goals.

    A learned panel whose robots stray so far that it would be more than :data:`CLIP_FACTOR`
    times as wide as the expert's is clipped to that width around the expert's view (robots
    out of view are then marked on its edge, see :func:`out_of_view`, :func:`clip_to_view`).
    """
    expert_limits, learned_limits = square_limits([expert, goal]), square_limits([learned, goal])
    expert_half = (expert_limits[0][1] - expert_limits[0][0]) / 2
    if (learned_limits[0][1] - learned_limits[0][0]) / 2 > CLIP_FACTOR * expert_half:
        half = CLIP_FACTOR * expert_half
        centre = [(low + high) / 2 for low, high in expert_limits]
        learned_limits = ((centre[0] - half, centre[0] + half), (centre[1] - half, centre[1] + half))
    return expert_limits, learned_limits


def out_of_view(positions: np.ndarray, limits: Limits) -> np.ndarray:
    """Which of ``positions`` ``[robots, >= 2]`` lie outside ``limits`` (non-finite ones included)."""
    x, y = positions[..., 0], positions[..., 1]
    inside = (x >= limits[0][0]) & (x <= limits[0][1]) & (y >= limits[1][0]) & (y <= limits[1][1])
    return ~inside


def clip_to_view(positions: np.ndarray, limits: Limits) -> np.ndarray:
    """``positions`` ``[robots, >= 2]`` moved onto the edge of the view where they leave it."""
    clipped = np.nan_to_num(positions[..., :2].copy(), nan=0.0)
    clipped[..., 0] = np.clip(clipped[..., 0], *limits[0])
    clipped[..., 1] = np.clip(clipped[..., 1], *limits[1])
    return clipped
