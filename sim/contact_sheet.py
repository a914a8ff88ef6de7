"""A contact sheet of one expert episode: what every camera sees, at evenly spaced moments, one row per
moment. Tiles of cameras that have an object of the watched role in view (`panovine.sim.visibility`)
get a green frame, so the sheet shows at a glance when, and in how many views, the target is visible.

    panovine sim sheet --task reach --pick placement=left_far --rows 8 --out sheet.png
"""

from __future__ import annotations

import cv2
import numpy as np

from panovine.sim.expert import ScriptedExpert
from panovine.sim.visibility import in_view, object_sample_points

SEEN = (40, 200, 60)
_LABEL_WIDTH = 120
_GAP = 2
_FONT = cv2.FONT_HERSHEY_SIMPLEX


def episode_end(make_robot, control_hz: float = 15.0) -> float:
    """Seconds until the expert's episode ends (a run without rendering; the same seed repeats it)."""
    with make_robot(render=False) as robot:
        expert = ScriptedExpert(robot)
        t = robot.now()
        while not robot.task_status().done:
            robot.command(expert.act())
            t += 1.0 / control_hz
            robot.wait_until(t)
        return robot.now()


def contact_sheet(make_robot, rows: int, role: str, control_hz: float = 15.0) -> np.ndarray:
    """(H, W, 3) uint8 RGB: `rows` moments of the expert episode that `make_robot(render=...)` opens,
    from its start to its end; the camera views of each moment side by side."""
    end = episode_end(make_robot, control_hz)
    moments = list(np.linspace(0.0, end, rows))
    lines = []
    with make_robot(render=True) as robot:
        expert = ScriptedExpert(robot)
        aspect = robot.image_size[0] / robot.image_size[1]
        t = robot.now()
        while moments:
            if robot.now() >= moments[0] - 1e-9 or robot.task_status().done:
                moments.pop(0)
                lines.append(_row(robot, role, aspect))
                continue
            robot.command(expert.act())
            t += 1.0 / control_hz
            robot.wait_until(t)
    return np.vstack([_header(robot), *lines])


def _row(robot, role: str, aspect: float) -> np.ndarray:
    frames = robot.render()
    seen = np.zeros(len(frames), bool)
    for obj in robot.physics.objects:
        if obj.role == role:
            seen |= in_view(robot.physics, robot.model, object_sample_points(obj), aspect)
    tiles = []
    for frame, mark in zip(frames, seen):
        tile = frame.copy()
        if mark:
            cv2.rectangle(tile, (0, 0), (tile.shape[1] - 1, tile.shape[0] - 1), SEEN, 2)
        tiles.append(tile)
    height = frames.shape[1]
    label = np.full((height, _LABEL_WIDTH, 3), 255, np.uint8)
    text = [f"t {robot.now():5.1f} s", f"L {robot.physics.length:.2f} m", f"seen by {int(seen.sum())}"]
    for i, line in enumerate(text):
        cv2.putText(label, line, (4, 16 + 16 * i), _FONT, 0.42, (0, 0, 0), 1, cv2.LINE_AA)
    return _join([label, *tiles], height)


def _header(robot) -> np.ndarray:
    height, width = 16, robot.image_size[1]
    cells = [np.full((height, _LABEL_WIDTH, 3), 255, np.uint8)]
    for i, mount in enumerate(robot.model.cameras):
        cell = np.full((height, width, 3), 255, np.uint8)
        cv2.putText(cell, f"{i}{mount.facing[0]}", (2, 12), _FONT, 0.38, (0, 0, 0), 1, cv2.LINE_AA)
        cells.append(cell)
    return _join(cells, height)


def _join(cells: list[np.ndarray], height: int) -> np.ndarray:
    gap = np.full((height, _GAP, 3), 255, np.uint8)
    parts = []
    for cell in cells:
        parts += [cell, gap]
    row = np.hstack(parts[:-1])
    return np.vstack([row, np.full((_GAP, row.shape[1], 3), 255, np.uint8)])
