"""What the 19 cameras see: their world poses from the body state, and the scene and body as the
renderer's primitives and tube.

Camera pose: the mount at material position s sits on the body surface at its azimuth, `offset` above
the fabric; its optical axis leans `tilt` from the body axis towards the outside, facing the tip
(distal) or the base (proximal). Image "down" is the body's "down" as seen by the camera, so a camera on
the side of a body lying on the floor has a level horizon. OpenCV convention: +z forward, +x right, +y down.

The body is drawn in fabric white with faint bands every 0.25 m (so its own motion shows), one bright
colour per joint, and a small dark housing under each camera, so that the policy can tell which part of
the body it is looking at.
"""

from __future__ import annotations

import numpy as np

from panovine.robot_model import RobotModel
from panovine.sim.physics import VinePhysics
from panovine.sim.render import CameraSet, Primitive, Tube
from panovine.sim.scenes import SceneInstance

FABRIC = np.array([0.93, 0.91, 0.84])
FABRIC_BAND = np.array([0.82, 0.79, 0.70])
JOINT_COLORS = np.array(
    [[0.85, 0.15, 0.15], [0.95, 0.55, 0.10], [0.75, 0.80, 0.10], [0.10, 0.70, 0.70], [0.15, 0.30, 0.90], [0.75, 0.20, 0.75]]
)
HOUSING = np.array([0.12, 0.12, 0.14])
BASE_COLOR = np.array([0.25, 0.27, 0.30])
_HOUSING_HALF = np.array([0.022, 0.022, 0.011])  # along tangent, around the body, outwards


def camera_poses(physics: VinePhysics, model: RobotModel) -> tuple[np.ndarray, np.ndarray]:
    """(19, 4, 4) world-from-camera poses and (19,) revealed flags (hidden cameras get the base pose)."""
    revealed = model.revealed_cameras(physics.length)
    poses = np.tile(np.eye(4), (len(model.cameras), 1, 1))
    for i, mount in enumerate(model.cameras):
        center, frame = physics.point_at(mount.s if revealed[i] else 0.0)
        outward = _outward(frame, mount.azimuth)
        tangent, up = frame[:, 0], frame[:, 2]
        facing = tangent if mount.facing == "distal" else -tangent
        forward = np.cos(model.camera_tilt) * facing + np.sin(model.camera_tilt) * outward
        forward /= np.linalg.norm(forward)
        down = -(up - (up @ forward) * forward)
        if np.linalg.norm(down) < 1e-6:  # looking straight along the body's up: use the tangent instead
            down = -(tangent - (tangent @ forward) * forward)
        down /= np.linalg.norm(down)
        poses[i, :3, :3] = np.column_stack([np.cross(down, forward), down, forward])
        poses[i, :3, 3] = center + (model.body_radius + mount.offset) * outward
    return poses, revealed


def _outward(frame: np.ndarray, azimuth: float) -> np.ndarray:
    tangent, up = frame[:, 0], frame[:, 2]
    return np.cos(azimuth) * up + np.sin(azimuth) * np.cross(tangent, up)


def body_tube(physics: VinePhysics, model: RobotModel) -> Tube | None:
    points = physics.centerline()
    if len(points) < 2:
        return None
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))])
    middle = (s[:-1] + s[1:]) / 2
    colors = np.where((np.floor(middle / 0.25) % 2 == 0)[:, None], FABRIC, FABRIC_BAND)
    for joint, color in zip(model.joints, JOINT_COLORS):
        colors[np.abs(middle - joint.s) < physics.ds] = color
    return Tube(points, model.body_radius, colors)


def body_primitives(physics: VinePhysics, model: RobotModel) -> list[Primitive]:
    """Camera housings on the revealed part of the body, and the base (spool box) behind node 0."""
    primitives = []
    for mount in model.cameras:
        if mount.s > physics.length:
            continue
        center, frame = physics.point_at(mount.s)
        outward = _outward(frame, mount.azimuth)
        tangent = frame[:, 0]
        pose = np.eye(4)
        pose[:3, :3] = np.column_stack([tangent, np.cross(outward, tangent), outward])
        pose[:3, 3] = center + (model.body_radius + _HOUSING_HALF[2]) * outward
        primitives.append(Primitive("box", pose, _HOUSING_HALF, HOUSING))
    base = np.eye(4)
    base[:3, :3] = physics.frames[0]
    base[:3, 3] = physics.pos[0] - 0.2 * physics.frames[0][:, 0] + np.array([0.0, 0.0, 0.07])
    primitives.append(Primitive("box", base, np.array([0.12, 0.2, 0.15]), BASE_COLOR))
    return primitives


def scene_primitives(scene: SceneInstance, physics: VinePhysics) -> list[Primitive]:
    primitives = [Primitive(e.shape.kind, e.shape.pose, e.shape.size, e.color, e.texture) for e in scene.elements]
    for obj in physics.objects:
        shape = obj.shape()
        primitives.append(Primitive(shape.kind, shape.pose, shape.size, obj.color))
    return primitives


def camera_set(physics: VinePhysics, model: RobotModel) -> CameraSet:
    poses, revealed = camera_poses(physics, model)
    return CameraSet(poses, revealed, model.camera_hfov_deg)
