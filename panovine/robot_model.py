"""The robot's geometry, shared by the simulator and the real robot: body size, where the joints,
cameras and local units sit along the body (material position s), joint limits and the encoder
calibration of every joint.

Loaded from YAML (`panovine/robot_model.yaml` is the default) by the project's one YAML reader
(`panovine.config_file`); every error names the file, line and key, e.g.
``robot_model.yaml:31: cameras.mounts[3].facing: unknown value 'up' (one of: distal, proximal)``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np

from panovine.calibration import AUTHORS, Calibration, joint_table_mapping, read_joint_table
from panovine.config_file import Document, Fields, read_yaml
from panovine.robot import NUM_CAMERAS, NUM_JOINTS, NUM_LOCAL_UNITS

DEFAULT_MODEL_PATH = Path(__file__).with_name("robot_model.yaml")


@dataclass(frozen=True)
class JointSpec:
    s: float  # m, material position
    axis: Literal["yaw", "pitch"]
    limit: float  # rad, symmetric: the joint moves within [-limit, +limit]


@dataclass(frozen=True)
class CameraMount:
    s: float  # m, material position
    facing: Literal["distal", "proximal"]
    azimuth: float  # rad around the body axis from "up", +pi/2 = right side
    offset: float  # m, optical centre above the body surface


@dataclass(frozen=True)
class RobotModel:
    body_length: float
    body_diameter: float
    joints: tuple[JointSpec, ...]
    cameras: tuple[CameraMount, ...]
    camera_tilt: float  # rad between the optical axis and the body axis
    camera_hfov_deg: float
    local_units: tuple[float, ...]  # material positions
    calibration: Calibration  # encoder ticks <-> joint angles (encoder b reads -1 x encoder a)

    @property
    def body_radius(self) -> float:
        return self.body_diameter / 2

    @property
    def camera_names(self) -> tuple[str, ...]:
        return tuple(f"cam{i:02d}" for i in range(len(self.cameras)))

    @property
    def joint_s(self) -> np.ndarray:
        return np.array([j.s for j in self.joints])

    @property
    def joint_limits(self) -> np.ndarray:
        return np.array([j.limit for j in self.joints])

    @property
    def camera_s(self) -> np.ndarray:
        return np.array([c.s for c in self.cameras])

    def revealed_cameras(self, deployed_length: float) -> np.ndarray:
        """(19,) bool: which cameras are everted (out in the world) at this deployed length."""
        return self.camera_s <= deployed_length

    def revealed_joints(self, deployed_length: float) -> np.ndarray:
        return self.joint_s <= deployed_length

    def centerline(self, joint_angles: np.ndarray, deployed_length: float, base: np.ndarray | None = None,
                   spacing: float = 0.05) -> np.ndarray:
        """(M, 3) body centreline from the base to the tip as the joint angles alone shape it: straight
        between joints, each revealed joint turning everything distal to it (+ yaw left, + pitch up), no
        contact and no droop. `base`: (4, 4) world pose of the base (x along the body's first segment,
        z up); default the origin, heading +x, body radius above the floor. The simulator's conventions,
        so a real robot's body is drawn from its joint angles as the simulator would bend it in free air."""
        if base is None:
            base = np.eye(4)
            base[2, 3] = self.body_radius
        length = float(np.clip(deployed_length, 0.0, self.body_length))
        stations = np.unique(np.concatenate([np.arange(0.0, length, spacing), [length],
                                             [j.s for j in self.joints if j.s < length]]))
        frame = np.array(base[:3, :3], float)  # columns: tangent, left, up
        position = np.array(base[:3, 3], float)
        turns = {j.s: (j.axis, float(angle)) for j, angle in zip(self.joints, joint_angles)}
        points, previous = [position.copy()], 0.0
        for s in stations[1:]:
            position = position + (s - previous) * frame[:, 0]
            points.append(position.copy())
            previous = s
            if s in turns:
                axis, angle = turns[s]
                frame = _turned(frame, axis, angle)
        return np.array(points)

    @classmethod
    def load(cls, path: str | Path | None = None) -> "RobotModel":
        path = Path(path) if path is not None else DEFAULT_MODEL_PATH
        document = read_yaml(path, name=path.name)
        model = cls.read(document)
        document.close()
        return model

    @classmethod
    def from_mapping(cls, data: Any, source: str = "robot model") -> "RobotModel":
        """From plain data (a store's metadata); errors name `source` and the key."""
        return cls.read(Document(data, source))

    @classmethod
    def read(cls, document: Document) -> "RobotModel":
        top = document.fields()
        body = top.sub("body")
        length = body.number("length", minimum=0.1)
        diameter = body.number("diameter", minimum=0.01)
        body.finish()

        def material_position(fields: Fields) -> float:
            s = fields.number("s", minimum=0.0)
            if s >= length:
                raise fields.error("s", f"must lie on the body (< body.length = {length:g}), got {s:g}")
            return s

        joints = []
        for fields in top.sub_items("joints", NUM_JOINTS):
            joints.append(
                JointSpec(
                    s=material_position(fields),
                    axis=fields.text("axis", choices=("yaw", "pitch")),  # type: ignore[arg-type]
                    limit=float(np.deg2rad(fields.number("limit_deg", minimum=1.0, maximum=180.0))),
                )
            )
            fields.finish()
        if any(b.s <= a.s for a, b in zip(joints, joints[1:])):
            raise top.error("joints", "material positions s must increase from the base")

        camera_fields = top.sub("cameras")
        tilt = float(np.deg2rad(camera_fields.number("tilt_deg", minimum=0.0, maximum=180.0)))
        hfov = camera_fields.number("hfov_deg", minimum=1.0, maximum=170.0)
        cameras = []
        for fields in camera_fields.sub_items("mounts", NUM_CAMERAS):
            cameras.append(
                CameraMount(
                    s=material_position(fields),
                    facing=fields.text("facing", choices=("distal", "proximal")),  # type: ignore[arg-type]
                    azimuth=float(np.deg2rad(fields.number("azimuth_deg", minimum=-360.0, maximum=360.0))),
                    offset=fields.number("offset", minimum=0.0),
                )
            )
            fields.finish()
        if any(b.s < a.s for a, b in zip(cameras, cameras[1:])):
            raise camera_fields.error("mounts", "camera 0 must be nearest the base: s must not decrease")
        camera_fields.finish()

        units = []
        for fields in top.sub_items("local_units", NUM_LOCAL_UNITS):
            units.append(material_position(fields))
            fields.finish()

        calibration = top.sub("calibration")
        if calibration.raw("joints") == AUTHORS:  # one word for all six joints
            tables = tuple(read_joint_table(calibration, "joints") for _ in range(NUM_JOINTS))
        else:
            count = len(calibration.items("joints", NUM_JOINTS))
            tables = tuple(read_joint_table(calibration, "joints", i) for i in range(count))
        calibration.finish()
        top.finish()
        return cls(
            body_length=length,
            body_diameter=diameter,
            joints=tuple(joints),
            cameras=tuple(cameras),
            camera_tilt=tilt,
            camera_hfov_deg=hfov,
            local_units=tuple(units),
            calibration=Calibration.antagonistic(tables),
        )

    def to_mapping(self) -> dict:
        """The YAML form (plain types), as stored in the metadata of every recorded episode."""
        tables = [joint_table_mapping(t) for t in self.calibration.joint_tables]
        return {
            "body": {"length": self.body_length, "diameter": self.body_diameter},
            "joints": [{"s": j.s, "axis": j.axis, "limit_deg": float(np.rad2deg(j.limit))} for j in self.joints],
            "cameras": {
                "tilt_deg": float(np.rad2deg(self.camera_tilt)),
                "hfov_deg": self.camera_hfov_deg,
                "mounts": [
                    {"s": c.s, "facing": c.facing, "azimuth_deg": float(np.rad2deg(c.azimuth)), "offset": c.offset}
                    for c in self.cameras
                ],
            },
            "local_units": [{"s": s} for s in self.local_units],
            "calibration": {"joints": AUTHORS if all(t == AUTHORS for t in tables) else tables},
        }


def _turned(frame: np.ndarray, axis: str, angle: float) -> np.ndarray:
    """`frame` (tangent, left, up) after a joint bend, then levelled (left horizontal, no roll), as the
    simulator's body frames are."""
    tangent, left, up = frame.T
    c, s = np.cos(angle), np.sin(angle)
    if axis == "yaw":
        tangent = c * tangent + s * left
    else:
        tangent = c * tangent + s * up
    tangent /= np.linalg.norm(tangent)
    left = np.cross([0.0, 0.0, 1.0], tangent)
    if np.linalg.norm(left) < 1e-9:  # pointing straight up or down: keep the previous left
        left = frame[:, 1]
    left /= np.linalg.norm(left)
    return np.column_stack([tangent, left, np.cross(tangent, left)])


def default_robot_model() -> RobotModel:
    return RobotModel.load()
