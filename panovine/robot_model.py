"""The robot's geometry, shared by the simulator and the real robot: body size, where the joints,
cameras and local units sit along the body (material position s), joint limits and the encoder
calibration of every joint.

Loaded from YAML (`panovine/robot_model.yaml` is the default); every error names the offending key,
e.g. ``robot_model.yaml: cameras.mounts[3].facing: expected one of distal, proximal, got 'up'``.
`YamlFields` is the small reader that does the naming; the simulator's scene loader uses it too.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Any, Literal

import numpy as np
import yaml

from panovine.calibration import AUTHORS_JOINT_DEGREES, AUTHORS_JOINT_TICKS, CalibrationError, LookupTable
from panovine.robot import NUM_CAMERAS, NUM_JOINTS, NUM_LOCAL_UNITS

DEFAULT_MODEL_PATH = Path(__file__).with_name("robot_model.yaml")


class ModelConfigError(ValueError):
    """A YAML file that does not describe what it should; the message names the key."""


_REQUIRED = object()


class YamlFields:
    """One YAML mapping being read. Remembers its key path so that errors name it, and refuses
    keys nobody asked for (a typo must not silently fall back to a default)."""

    def __init__(self, data: Any, where: str, source: str):
        if not isinstance(data, dict):
            raise ModelConfigError(f"{source}: {where or 'top level'}: expected a mapping, got {type(data).__name__}")
        self._data = data
        self._where = where
        self._source = source
        self._read: set[str] = set()

    @property
    def where(self) -> str:
        return self._where

    @property
    def source(self) -> str:
        return self._source

    def _key(self, key: str) -> str:
        return f"{self._where}.{key}" if self._where else key

    def error(self, key: str | None, message: str) -> ModelConfigError:
        where = self._key(key) if key is not None else (self._where or "top level")
        return ModelConfigError(f"{self._source}: {where}: {message}")

    def keys(self) -> list[str]:
        return list(self._data)

    def has(self, key: str) -> bool:
        return key in self._data

    def raw(self, key: str, default: Any = _REQUIRED) -> Any:
        self._read.add(key)
        if key not in self._data:
            if default is _REQUIRED:
                raise self.error(key, "missing")
            return default
        return self._data[key]

    def number(self, key: str, default: Any = _REQUIRED, minimum: float | None = None, maximum: float | None = None) -> float:
        value = self.raw(key, default)
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not np.isfinite(value):
            raise self.error(key, f"expected a number, got {value!r}")
        if minimum is not None and value < minimum:
            raise self.error(key, f"must be >= {minimum:g}, got {value:g}")
        if maximum is not None and value > maximum:
            raise self.error(key, f"must be <= {maximum:g}, got {value:g}")
        return float(value)

    def vector(self, key: str, length: int, default: Any = _REQUIRED) -> np.ndarray:
        value = self.raw(key, default)
        if (
            not isinstance(value, (list, tuple))
            or len(value) != length
            or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value)
        ):
            raise self.error(key, f"expected a list of {length} numbers, got {value!r}")
        return np.asarray(value, dtype=float)

    def text(self, key: str, choices: tuple[str, ...] | None = None, default: Any = _REQUIRED) -> str:
        if default is not _REQUIRED and key not in self._data:
            self._read.add(key)
            return default
        value = self.raw(key)
        if not isinstance(value, str):
            raise self.error(key, f"expected a string, got {value!r}")
        if choices is not None and value not in choices:
            raise self.error(key, f"expected one of {', '.join(choices)}, got {value!r}")
        return value

    def sub(self, key: str, default: Any = _REQUIRED) -> "YamlFields":
        return YamlFields(self.raw(key, default), self._key(key), self._source)

    def items(self, key: str, count: int | None = None) -> list[Any]:
        value = self.raw(key)
        if not isinstance(value, list):
            raise self.error(key, f"expected a list, got {type(value).__name__}")
        if count is not None and len(value) != count:
            raise self.error(key, f"expected {count} entries, got {len(value)}")
        return value

    def sub_items(self, key: str, count: int | None = None) -> list["YamlFields"]:
        return [YamlFields(item, f"{self._key(key)}[{i}]", self._source) for i, item in enumerate(self.items(key, count))]

    def finish(self) -> None:
        unknown = sorted(set(self._data) - self._read)
        if unknown:
            raise self.error(unknown[0], "unknown key")


def load_yaml(path: Path) -> Any:
    try:
        with open(path) as f:
            return yaml.safe_load(f)
    except OSError as err:
        raise ModelConfigError(f"{path}: cannot read ({err.strerror})") from None
    except yaml.YAMLError as err:
        raise ModelConfigError(f"{path}: not valid YAML ({err})") from None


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
    joint_tables: tuple[LookupTable, ...]  # encoder a ticks -> joint angle (rad), one per joint
    uses_authors_tables: bool = True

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

    @cached_property
    def _shared_table(self) -> LookupTable | None:
        """The table every joint uses, when they all use the same one (then one call serves all)."""
        first = self.joint_tables[0]
        same = all(t.x == first.x and t.y == first.y for t in self.joint_tables)
        return first if same else None

    def joint_angles_from_ticks(self, ticks: np.ndarray) -> np.ndarray:
        """(12,) encoder ticks [j0a, j0b, ...] -> (6,) joint angles in rad, averaging both encoders
        (encoder b reads the negative of encoder a)."""
        ticks = np.asarray(ticks, dtype=float).reshape(len(self.joints), 2)
        if self._shared_table is not None:
            return (self._shared_table(ticks[:, 0]) + self._shared_table(-ticks[:, 1])) / 2
        return np.array([(table(a) + table(-b)) / 2 for table, (a, b) in zip(self.joint_tables, ticks)])

    def ticks_from_joint_angles(self, angles: np.ndarray) -> np.ndarray:
        """(6,) joint angles in rad -> (12,) int32 encoder ticks, through each joint's table inverse."""
        angles = np.asarray(angles, float)
        if self._shared_table is not None:
            a = np.asarray(self._shared_table.inverse(angles), float)
        else:
            a = np.array([table.inverse(q) for table, q in zip(self.joint_tables, angles)])
        return np.rint(np.stack([a, -a], axis=1).reshape(-1)).astype(np.int32)

    @classmethod
    def load(cls, path: str | Path | None = None) -> "RobotModel":
        path = Path(path) if path is not None else DEFAULT_MODEL_PATH
        return cls.from_mapping(load_yaml(path), source=path.name)

    @classmethod
    def from_mapping(cls, data: Any, source: str = "robot model") -> "RobotModel":
        top = YamlFields(data, "", source)
        body = top.sub("body")
        length = body.number("length", minimum=0.1)
        diameter = body.number("diameter", minimum=0.01)
        body.finish()

        def material_position(fields: YamlFields) -> float:
            s = fields.number("s", minimum=0.0)
            if s >= length:
                raise fields.error("s", f"must lie on the body (< body.length = {length:g}), got {s:g}")
            return s

        joints = []
        for fields in top.sub_items("joints", NUM_JOINTS):
            joints.append(
                JointSpec(
                    s=material_position(fields),
                    axis=fields.text("axis", ("yaw", "pitch")),  # type: ignore[arg-type]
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
                    facing=fields.text("facing", ("distal", "proximal")),  # type: ignore[arg-type]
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
        tables_spec = calibration.raw("joints")
        if tables_spec == "authors":
            tables = tuple(_authors_table(f"joint {i}") for i in range(NUM_JOINTS))
        else:
            tables = tuple(_joint_table(f) for f in calibration.sub_items("joints", NUM_JOINTS))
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
            joint_tables=tables,
            uses_authors_tables=tables_spec == "authors",
        )

    def to_mapping(self) -> dict:
        """The YAML form (plain types), as stored in the metadata of every recorded episode."""
        tables: str | list = "authors"
        if not self.uses_authors_tables:
            tables = [{"ticks": list(t.x), "degrees": [float(np.rad2deg(v)) for v in t.y]} for t in self.joint_tables]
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
            "calibration": {"joints": tables},
        }


def _authors_table(name: str) -> LookupTable:
    return LookupTable(
        tuple(float(t) for t in AUTHORS_JOINT_TICKS), tuple(float(np.deg2rad(d)) for d in AUTHORS_JOINT_DEGREES), name=name
    )


def _joint_table(fields: YamlFields) -> LookupTable:
    ticks = fields.raw("ticks")
    degrees = fields.raw("degrees")
    fields.finish()
    try:
        return LookupTable.from_mapping(
            {"x": ticks, "y": [float(np.deg2rad(d)) for d in degrees]}, name=fields.where
        )
    except (CalibrationError, TypeError) as err:
        raise ModelConfigError(f"{fields.source}: {fields.where}: {err}") from None


def default_robot_model() -> RobotModel:
    return RobotModel.load()
