"""Top and side schematics of a scene with the body in it, drawn with OpenCV: for `panovine sim view`
and for looking at what the physics did. The side view runs along the scene's `side_view` axis (the
course's is y, so both slopes and the gap show). Shapes are drawn half transparent, so walls do not
hide what stands behind them.
"""

from __future__ import annotations

import cv2
import numpy as np

from panovine.sim.geometry import Shape
from panovine.sim.physics import VinePhysics
from panovine.sim.scenes import Region, SceneInstance
from panovine.sim.views import JOINT_COLORS

_BACKGROUND = (250, 250, 247)
_BODY = (60, 60, 60)
_FLOOR_SIZE = 1.0  # m, half extent: a box this wide with its top at z = 0 is the floor (not drawn)


def _corners(shape: Shape) -> np.ndarray:
    """Points on the shape's outline in world coordinates (box corners, cylinder rims, sphere hull)."""
    if shape.kind == "box":
        signs = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float)
        local = signs * shape.size
    else:
        angles = np.linspace(0, 2 * np.pi, 24, endpoint=False)
        r = shape.size[0]
        ring = np.stack([r * np.cos(angles), r * np.sin(angles), np.zeros_like(angles)], axis=1)
        if shape.kind == "cylinder":
            local = np.vstack([ring + [0, 0, shape.size[2]], ring - [0, 0, shape.size[2]]])
        else:
            local = np.vstack([ring, ring[:, [0, 2, 1]], ring[:, [2, 0, 1]]])
    return shape.center + local @ shape.rotation.T


def _is_floor(shape: Shape) -> bool:
    """The ground: a wide box whose top is at (or below) z = 0."""
    top = shape.center[2] + np.abs(shape.rotation[2]) @ shape.size
    return shape.kind == "box" and top <= 1e-6 and min(shape.size[0], shape.size[1]) > _FLOOR_SIZE


class _Canvas:
    def __init__(self, width: int, height: int, lo: np.ndarray, hi: np.ndarray, title: str, flip_u: bool):
        self.image = np.full((height, width, 3), _BACKGROUND, np.uint8)
        margin = 18
        span = np.maximum(hi - lo, 1e-3)
        self.scale = min((width - 2 * margin) / span[0], (height - 2 * margin - 14) / span[1])
        self.lo, self.hi, self.margin, self.flip_u = lo, hi, margin, flip_u
        self.height = height
        cv2.putText(self.image, title, (6, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (40, 40, 40), 1, cv2.LINE_AA)

    def px(self, uv: np.ndarray) -> np.ndarray:
        uv = np.atleast_2d(uv)
        u = (self.hi[0] - uv[:, 0]) if self.flip_u else (uv[:, 0] - self.lo[0])
        x = self.margin + u * self.scale
        y = self.height - self.margin - (uv[:, 1] - self.lo[1]) * self.scale
        return np.stack([x, y], axis=1).round().astype(np.int32)

    def polygon(self, uv: np.ndarray, color, outline=(90, 90, 90), opacity: float = 0.55) -> None:
        hull = cv2.convexHull(self.px(uv))
        layer = self.image.copy()
        cv2.fillConvexPoly(layer, hull, color, cv2.LINE_AA)
        cv2.addWeighted(layer, opacity, self.image, 1 - opacity, 0, dst=self.image)
        cv2.polylines(self.image, [hull], True, outline, 1, cv2.LINE_AA)

    def box_outline(self, uv_lo, uv_hi, color) -> None:
        a, b = self.px(np.array(uv_lo))[0], self.px(np.array(uv_hi))[0]
        cv2.rectangle(self.image, tuple(int(v) for v in a), tuple(int(v) for v in b), color, 1, cv2.LINE_AA)


def draw_schematics(scene: SceneInstance, physics: VinePhysics, width: int = 640, height: int = 360) -> np.ndarray:
    """(height, 2 * width, 3) uint8 RGB: the top view on the left, the side view on the right."""
    shapes = [(e.shape, e.color) for e in scene.elements if not _is_floor(e.shape)]
    shapes += [(o.shape(), o.color) for o in physics.objects]
    body = physics.centerline()
    points = np.vstack([_corners(s) for s, _ in shapes] + [body]) if shapes else body
    lo, hi = points.min(axis=0) - 0.1, points.max(axis=0) + 0.1
    lo[2] = min(lo[2], 0.0)
    along = scene.spec.side_view_axis
    panels = []
    for title, axes, depth_axis, flip in (
        ("top (x right, y up)", (0, 1), 2, False),
        (f"side ({'x' if along == 0 else 'y'} along, z up)", (along, 2), 1 - along, along == 1),
    ):
        canvas = _Canvas(width, height, lo[list(axes)], hi[list(axes)], title, flip)
        # Far things first: in the top view the lowest, in the side view the farthest from the viewer.
        order = sorted(shapes, key=lambda sc: _corners(sc[0])[:, depth_axis].max() * (1 if depth_axis == 2 else -1))
        for shape, color in order:
            canvas.polygon(_corners(shape)[:, list(axes)], tuple(int(255 * c) for c in color))
        _draw_regions(canvas, scene, axes)
        _draw_body(canvas, physics, axes)
        panels.append(canvas.image)
    return np.concatenate(panels, axis=1)


def _draw_regions(canvas: _Canvas, scene: SceneInstance, axes) -> None:
    regions: list[tuple[Region, tuple[int, int, int]]] = []
    if scene.success_region is not None:
        regions.append((scene.success_region, (20, 160, 40)))
    regions += [(region, (200, 40, 40)) for _, _, region in scene.failures if region is not None]
    for region, color in regions:
        lo = (region.center - region.half)[list(axes)]
        hi = (region.center + region.half)[list(axes)]
        canvas.box_outline(lo, hi, color)


def _draw_body(canvas: _Canvas, physics: VinePhysics, axes) -> None:
    line = canvas.px(physics.centerline()[:, list(axes)])
    thickness = max(2, int(round(physics.model.body_diameter * canvas.scale)))
    cv2.polylines(canvas.image, [line], False, (235, 230, 210), thickness, cv2.LINE_AA)
    cv2.polylines(canvas.image, [line], False, _BODY, 1, cv2.LINE_AA)
    for joint, color in zip(physics.model.joints, JOINT_COLORS):
        if joint.s <= physics.length:
            point, _ = physics.point_at(joint.s)
            cv2.circle(canvas.image, tuple(int(v) for v in canvas.px(point[list(axes)])[0]), 4,
                       tuple(int(255 * c) for c in color), -1, cv2.LINE_AA)
    for mount in physics.model.cameras:
        if mount.s <= physics.length:
            point, _ = physics.point_at(mount.s)
            cv2.drawMarker(canvas.image, tuple(int(v) for v in canvas.px(point[list(axes)])[0]), (30, 30, 30),
                           cv2.MARKER_TILTED_CROSS, 5, 1)
    tip = canvas.px(physics.tip()[list(axes)])[0]
    cv2.circle(canvas.image, (int(tip[0]), int(tip[1])), 5, (220, 30, 30), 2, cv2.LINE_AA)
