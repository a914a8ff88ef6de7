"""What the revealed cameras could see: which cameras have a world point in view, with the static scene
in the way or not. The scripted expert steers only on what passes this test (an operator steers from
the camera views, never from the scene file), and the visibility measurements of policy/README use it.

A point is in view of a camera when it lies in front of the lens (at least `MIN_RANGE_M`), inside the
pinhole frustum of the camera's field of view for the image's aspect, and no static scene shape cuts
the line of sight (sphere tracing against the scene's signed distance). The body itself and free
objects are not counted as occluders: the body lies behind or beside the cameras that ride on it, and
the scenes keep their objects apart.
"""

from __future__ import annotations

import numpy as np

from panovine.robot_model import RobotModel
from panovine.sim.geometry import ShapeSet
from panovine.sim.objects import FreeObject
from panovine.sim.physics import VinePhysics
from panovine.sim.views import camera_poses

MIN_RANGE_M = 0.05
_CLEAR_M = 0.004  # a line of sight passing this close to a surface counts as cut
_MAX_MARCH = 48


def object_sample_points(obj: FreeObject) -> np.ndarray:
    """(11, 3) points on an object that a camera may catch: its centre, high and low on its axis,
    and a ring around its middle at its half width."""
    centre = np.array([*obj.base_xy, obj.ground_z + obj.half_height])
    up = np.array([0.0, 0.0, 0.7 * obj.half_height])
    angles = np.linspace(0.0, 2 * np.pi, 8, endpoint=False)
    radius = 0.9 * min(obj.half_width_towards(np.array([np.cos(a), np.sin(a)])) for a in angles)
    ring = centre + radius * np.stack([np.cos(angles), np.sin(angles), np.zeros_like(angles)], axis=1)
    return np.vstack([centre, centre + up, centre - up, ring])


def in_view(
    physics: VinePhysics, model: RobotModel, points: np.ndarray, aspect: float = 1.0, occluders: ShapeSet | None = None,
    min_points: int = 1,
) -> np.ndarray:
    """(C,) bool: does revealed camera i see at least `min_points` of `points` (N, 3)? `aspect` is
    image height / width (the vertical field follows it, square pixels); `occluders` defaults to the
    physics' static scene."""
    poses, revealed = camera_poses(physics, model)
    tan_h = np.tan(np.deg2rad(model.camera_hfov_deg) / 2)
    tan_v = tan_h * aspect
    points = np.asarray(points, float).reshape(-1, 3)
    cameras = np.flatnonzero(revealed)
    local = np.einsum("cnk,ckj->cnj", points[None] - poses[cameras, None, :3, 3], poses[cameras, :3, :3])
    z = local[..., 2]
    framed = (z > MIN_RANGE_M) & (np.abs(local[..., 0]) <= tan_h * z) & (np.abs(local[..., 1]) <= tan_v * z)
    camera_of, point_of = np.nonzero(framed)
    seen = np.zeros(len(poses), bool)
    if len(camera_of):
        origins = poses[cameras[camera_of], :3, 3]
        clear = _clear(origins, points[point_of], occluders if occluders is not None else physics.static)
        counts = np.bincount(camera_of[clear], minlength=len(cameras))
        seen[cameras[counts >= min_points]] = True
    return seen


def _clear(origins: np.ndarray, targets: np.ndarray, occluders: ShapeSet) -> np.ndarray:
    """(N,) bool: each segment origins[i] -> targets[i] misses every occluder (sphere tracing)."""
    if len(occluders) == 0:
        return np.ones(len(targets), bool)
    offset = targets - origins
    distance = np.linalg.norm(offset, axis=1)
    direction = offset / distance[:, None]
    travelled = np.zeros(len(targets))
    blocked = np.zeros(len(targets), bool)
    active = np.ones(len(targets), bool)
    for _ in range(_MAX_MARCH):
        if not active.any():
            break
        rows = np.flatnonzero(active)
        d, _, _ = occluders.distance(origins[rows] + travelled[rows, None] * direction[rows])
        hit = d < _CLEAR_M
        blocked[rows[hit]] = True
        active[rows[hit]] = False
        travelled[rows] += np.maximum(d, 2 * _CLEAR_M)
        active &= travelled < distance
    # Rays still marching after the budget went through a long grazing pass: count them as cut.
    return ~blocked & ~active
