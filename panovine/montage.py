"""A labelled grid of camera views, for people to look at (`panovine sim view`, `panovine data video`).

Each tile gets a label strip above it and a gap around it in a grey that no camera produces by
accident, so an all-black frame (hidden or dead camera) still reads as a tile with its label.
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np

_GAP_GREY = 96  # separators and empty slots of the last row
_LABEL_BACKGROUND = 24
_LABEL_TEXT = (235, 235, 235)
_FONT = cv2.FONT_HERSHEY_SIMPLEX


def default_labels(count: int) -> list[str]:
    return [f"cam {i:02d}" for i in range(count)]


def _font_scale(tile_width: int) -> float:
    # ~0.35 is the smallest Hershey size that stays legible; grow with the tile so 320-wide tiles
    # do not get a speck of text.
    return float(np.clip(tile_width / 260.0, 0.35, 0.8))


def view_grid(frames: np.ndarray, labels: Sequence[str] | None = None, columns: int = 7) -> np.ndarray:
    """Tile (C, H, W, 3) uint8 frames row by row into one (H', W', 3) uint8 image, `columns` per row,
    each with its label ("cam 00", "cam 01", ... when `labels` is None) in a strip above it."""
    frames = np.asarray(frames)
    if frames.ndim != 4 or frames.shape[-1] != 3 or frames.dtype != np.uint8:
        raise ValueError(f"frames must be a (C, H, W, 3) uint8 array, got {frames.shape} {frames.dtype}")
    count, height, width, _ = frames.shape
    if count == 0:
        raise ValueError("frames is empty: nothing to tile")
    if columns < 1:
        raise ValueError(f"columns must be at least 1, got {columns}")
    labels = default_labels(count) if labels is None else list(labels)
    if len(labels) != count:
        raise ValueError(f"got {len(labels)} labels for {count} frames")

    columns = min(columns, count)
    rows = -(-count // columns)
    scale = _font_scale(width)
    thickness = 1
    text_height = cv2.getTextSize("Ag", _FONT, scale, thickness)[0][1]
    strip = text_height + max(4, text_height // 2) * 2
    gap = max(2, width // 64)
    cell_h, cell_w = strip + height + gap, width + gap

    grid = np.full((rows * cell_h + gap, columns * cell_w + gap, 3), _GAP_GREY, np.uint8)
    for index, (frame, label) in enumerate(zip(frames, labels)):
        top = gap + (index // columns) * cell_h
        left = gap + (index % columns) * cell_w
        grid[top : top + strip, left : left + width] = _LABEL_BACKGROUND
        grid[top + strip : top + strip + height, left : left + width] = frame
        # Clip long labels to the tile: a label must never spill into its neighbour.
        label_area = np.ascontiguousarray(grid[top : top + strip, left : left + width])
        baseline_y = (strip + text_height) // 2
        cv2.putText(label_area, label, (3, baseline_y), _FONT, scale, _LABEL_TEXT, thickness, cv2.LINE_AA)
        grid[top : top + strip, left : left + width] = label_area
    return grid
