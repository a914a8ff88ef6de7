"""Free objects standing on the ground: the body pushes them, tall ones tip about the edge they are
pushed towards and fall over once their centre of mass passes that edge (the knocked-over flag).
Squat ones slide instead. Objects do not collide with the static scene; they only answer the body.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from panovine.sim.geometry import Shape, axis_angle_matrix

_FALL_SPEED = 6.0  # rad/s once past the tipping point: a fall takes about a quarter of a second
_TIP_RATIO = 1.2  # height / width above which a pushed object tips rather than slides


@dataclass
class FreeObject:
    name: str
    role: str  # what the task makes of it: 'target', 'obstacle', ...
    kind: str  # 'box' | 'cylinder'
    size: np.ndarray  # box half extents / (radius, radius, half height)
    color: np.ndarray
    base_xy: np.ndarray  # centre of the footprint on the ground
    ground_z: float
    yaw: float
    tilt: float = 0.0  # rad about the support edge
    tilt_dir: np.ndarray = field(default_factory=lambda: np.array([1.0, 0.0]))
    knocked_over: bool = False
    start_xy: np.ndarray | None = None

    def __post_init__(self) -> None:
        self.base_xy = np.asarray(self.base_xy, float).copy()
        self.start_xy = self.base_xy.copy()

    @property
    def half_height(self) -> float:
        return float(self.size[2])

    def half_width_towards(self, direction: np.ndarray) -> float:
        """Distance from the footprint centre to its edge in a horizontal direction."""
        if self.kind == "cylinder":
            return float(self.size[0])
        c, s = np.cos(self.yaw), np.sin(self.yaw)
        ex, ey = np.array([c, s]), np.array([-s, c])
        return float(abs(direction @ ex) * self.size[0] + abs(direction @ ey) * self.size[1])

    @property
    def tipping_angle(self) -> float:
        return float(np.arctan2(self.half_width_towards(self.tilt_dir), self.half_height))

    @property
    def tips(self) -> bool:
        return 2 * self.half_height > _TIP_RATIO * 2 * self.half_width_towards(self.tilt_dir)

    @property
    def displacement(self) -> float:
        return float(np.linalg.norm(self.base_xy - self.start_xy))

    def shape(self) -> Shape:
        c, s = np.cos(self.yaw), np.sin(self.yaw)
        upright = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        center = np.array([self.base_xy[0], self.base_xy[1], self.ground_z + self.half_height])
        if self.tilt == 0.0:
            return Shape(self.kind, upright, center, np.asarray(self.size, float))
        direction = np.array([self.tilt_dir[0], self.tilt_dir[1], 0.0])
        pivot = center + self.half_width_towards(self.tilt_dir) * direction
        pivot[2] = self.ground_z
        # Tipping towards `direction` is a rotation about the horizontal axis z x direction.
        tilt = axis_angle_matrix(np.cross([0.0, 0.0, 1.0], direction), self.tilt)
        return Shape(self.kind, tilt @ upright, pivot + tilt @ (center - pivot), np.asarray(self.size, float))

    def push(self, contact_point: np.ndarray, push: np.ndarray) -> None:
        """The body pushes at `contact_point` (world) by the horizontal vector `push` (m): resolve the
        overlap by tipping (tall objects, about the far edge) or sliding (squat ones)."""
        amount = float(np.linalg.norm(push[:2]))
        if amount < 1e-9 or self.knocked_over:
            if self.knocked_over and amount >= 1e-9:
                self.base_xy = self.base_xy + push[:2]
            return
        direction = push[:2] / amount
        if self.tilt == 0.0:
            self.tilt_dir = direction
        if not self.tips:
            self.base_xy = self.base_xy + push[:2]
            return
        # Only the share of the push along the current tipping direction tips it; the rest slides.
        along = float(direction @ self.tilt_dir) * amount
        self.base_xy = self.base_xy + (push[:2] - along * self.tilt_dir) if along > 0 else self.base_xy + push[:2]
        if along > 0:
            lever = max(float(contact_point[2] - self.ground_z), 0.03)
            self.tilt += along / lever
            if self.tilt >= self.tipping_angle:
                self.knocked_over = True

    def settle(self, dt: float) -> bool:
        """A knocked-over object falls until it lies on the ground; a leaning one that is no longer
        pushed stays as it is (friction at the support edge). True if it moved."""
        if self.knocked_over and self.tilt < np.pi / 2:
            self.tilt = min(np.pi / 2, self.tilt + _FALL_SPEED * dt)
            return True
        return False
