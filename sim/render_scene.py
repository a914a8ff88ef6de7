"""A fixed test scene for the renderer: checker floor, walls, a slope, a few objects, and a bent 4.6 m
body carrying 19 cameras at 60 degrees to its axis, alternately facing distal and proximal.

Used by the renderer's tests and benchmark, and to look at both backends side by side:

    panovine sim render-test --size 240x320 --out /tmp/render_scene
"""

from __future__ import annotations

import numpy as np

from panovine.sim.render import CameraSet, Primitive, Tube

BODY_RADIUS_M = 0.08
CAMERA_TILT_DEG = 60.0  # between the optical axis and the body axis
CAMERA_MOUNT_OFFSET_M = 0.005  # lens above the fabric
DEMO_HFOV_DEG = 70.0
_CAMERA_AZIMUTHS_DEG = (80.0, -80.0, 55.0, -55.0)  # 0 = on top of the body, positive = its right side

# The body's centreline as a turtle path: (length m, turn left deg, pitch up deg), each bend spread
# uniformly over its length.
_BODY_PATH = (
    (1.0, 0, 0),
    (0.5, -90, 0),
    (0.8, 0, 0),
    (0.5, 90, 0),
    (0.5, 0, 0),
    (0.3, 0, 35),
    (1.0, 0, 0),
)
_NODE_SPACING_M = 0.04


def _pose(translation, yaw_deg: float = 0.0, pitch_deg: float = 0.0) -> np.ndarray:
    """World from object: rotate about z by yaw, then about the rotated y by -pitch (nose up), then move."""
    yaw, pitch = np.deg2rad(yaw_deg), np.deg2rad(pitch_deg)
    rz = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]])
    ry = np.array([[np.cos(pitch), 0, -np.sin(pitch)], [0, 1, 0], [np.sin(pitch), 0, np.cos(pitch)]])
    pose = np.eye(4)
    pose[:3, :3] = rz @ ry
    pose[:3, 3] = translation
    return pose


def body_centerline() -> np.ndarray:
    """(N, 3) points every _NODE_SPACING_M along _BODY_PATH, starting on the floor at the origin."""
    points = [np.array([0.0, 0.0, BODY_RADIUS_M])]
    yaw = pitch = 0.0
    for length, turn_deg, pitch_deg in _BODY_PATH:
        steps = max(1, int(round(length / _NODE_SPACING_M)))
        for _ in range(steps):
            yaw += np.deg2rad(turn_deg) / steps
            pitch += np.deg2rad(pitch_deg) / steps
            heading = np.array([np.cos(pitch) * np.cos(yaw), np.cos(pitch) * np.sin(yaw), np.sin(pitch)])
            points.append(points[-1] + (length / steps) * heading)
    return np.array(points)


def body_colors(points: np.ndarray) -> np.ndarray:
    """Bands that make the body's own motion visible: alternating tones every 0.25 m, dark every 1 m."""
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))])
    mid = 0.5 * (s[:-1] + s[1:])
    colors = np.where((np.floor(mid / 0.25) % 2 == 0)[:, None], [0.93, 0.90, 0.80], [0.80, 0.74, 0.60])
    colors[np.abs(mid - np.round(mid)) < 0.04] = [0.25, 0.22, 0.20]
    return colors


def cameras_on_body(points: np.ndarray, material_positions: np.ndarray, hfov_deg: float = DEMO_HFOV_DEG) -> CameraSet:
    """Cameras on the surface at material positions s, mounted on the body's sides (azimuth from the top
    cycling through _CAMERA_AZIMUTHS_DEG), even ones facing distal and odd ones proximal; image 'down'
    points towards the body."""
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))])
    poses = []
    for index, s_cam in enumerate(material_positions):
        segment = int(np.clip(np.searchsorted(s, s_cam) - 1, 0, len(points) - 2))
        tangent = points[segment + 1] - points[segment]
        tangent /= np.linalg.norm(tangent)
        center = points[segment] + (s_cam - s[segment]) * tangent
        up = np.array([0.0, 0.0, 1.0]) - tangent[2] * tangent
        up /= np.linalg.norm(up)
        azimuth = np.deg2rad(_CAMERA_AZIMUTHS_DEG[index % len(_CAMERA_AZIMUTHS_DEG)])
        outward = np.cos(azimuth) * up + np.sin(azimuth) * np.cross(tangent, up)
        facing = tangent if index % 2 == 0 else -tangent
        tilt = np.deg2rad(CAMERA_TILT_DEG)
        forward = np.cos(tilt) * facing + np.sin(tilt) * outward
        down = -(outward - (outward @ forward) * forward)
        down /= np.linalg.norm(down)
        pose = np.eye(4)
        pose[:3, :3] = np.column_stack([np.cross(down, forward), down, forward])
        pose[:3, 3] = center + (BODY_RADIUS_M + CAMERA_MOUNT_OFFSET_M) * outward
        poses.append(pose)
    return CameraSet(np.array(poses), np.ones(len(poses), bool), hfov_deg)


def demo_scene(camera_count: int = 19) -> tuple[list[Primitive], list[Tube], CameraSet]:
    grey, checker = (0.78, 0.78, 0.74), "checker"
    primitives = [
        Primitive("box", _pose((3.0, 0.0, -0.05)), (5.0, 3.0, 0.05), grey, checker),  # floor, top at z = 0
        Primitive("box", _pose((3.0, 1.6, 0.75)), (5.0, 0.05, 0.75), (0.62, 0.70, 0.82)),
        Primitive("box", _pose((3.0, -2.4, 0.75)), (5.0, 0.05, 0.75), (0.82, 0.72, 0.60)),
        Primitive("box", _pose((7.0, -0.4, 0.75)), (0.05, 2.0, 0.75), (0.70, 0.80, 0.66)),
        # a 35-degree slope under the body's last metre, from the floor up to a platform
        Primitive("box", _pose((2.805, -1.436, 0.319), pitch_deg=35), (0.6, 0.45, 0.03), (0.90, 0.62, 0.35), checker),
        Primitive("box", _pose((3.78, -1.436, 0.3435)), (0.5, 0.45, 0.3435), (0.55, 0.55, 0.60)),
        Primitive("box", _pose((1.6, 0.6, 0.15), yaw_deg=25), (0.15, 0.15, 0.15), (0.85, 0.15, 0.12)),
        Primitive("cylinder", _pose((2.3, -0.2, 0.25)), (0.10, 0.10, 0.25), (0.15, 0.60, 0.25)),
        Primitive("sphere", _pose((0.6, -0.5, 0.12)), (0.12, 0.12, 0.12), (0.20, 0.35, 0.85)),
        Primitive("box", _pose((2.0, -2.0, 0.3), yaw_deg=-10), (0.12, 0.25, 0.3), (0.95, 0.85, 0.15)),
    ]
    points = body_centerline()
    length = np.linalg.norm(np.diff(points, axis=0), axis=1).sum()
    cameras = cameras_on_body(points, np.linspace(0.4, length - 0.3, camera_count))
    return primitives, [Tube(points, BODY_RADIUS_M, body_colors(points))], cameras
