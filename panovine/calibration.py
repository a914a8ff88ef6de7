"""Calibration: lookup tables (monotonic breakpoints, linear interpolation, clamped at the ends) and the
typed `Calibration` of a robot, the one place that turns encoder readings into joint angles and back.

The authors calibrate each joint (encoder ticks -> joint angle) and the spool (odometer -> deployed
length) with such tables. They are per-robot data, loaded from YAML in one schema, written by
`joint_table_mapping` and read by `read_joint_table` wherever they appear (the robot model, a robot
config, a demonstration store's metadata):

    {ticks: [-49888, ..., 49888], degrees: [57, ..., -57]}     # or the word `authors`

The host reads the real robot's encoders through it, the simulator produces raw readings through its
inverse (so that the same tables apply), and recorders store it with every demonstration.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from panovine.errors import UserError

if TYPE_CHECKING:
    from panovine.config_file import Fields


class CalibrationError(UserError, ValueError):
    pass


@dataclass(frozen=True)
class LookupTable:
    """y = f(x) by linear interpolation between breakpoints; x strictly increasing, y strictly monotonic
    (either direction) so that the inverse exists. Inputs outside the table clamp to the end values."""

    x: tuple[float, ...]
    y: tuple[float, ...]
    name: str = "table"

    def __post_init__(self) -> None:
        x, y = np.asarray(self.x, float), np.asarray(self.y, float)
        if x.ndim != 1 or x.shape != y.shape:
            raise CalibrationError(f"{self.name}: x and y must be lists of equal length (got {x.size} and {y.size})")
        if x.size < 2:
            raise CalibrationError(f"{self.name}: needs at least 2 breakpoints, got {x.size}")
        if not (np.all(np.isfinite(x)) and np.all(np.isfinite(y))):
            raise CalibrationError(f"{self.name}: breakpoints must be finite numbers")
        if np.any(np.diff(x) <= 0):
            i = int(np.argmax(np.diff(x) <= 0))
            raise CalibrationError(f"{self.name}: x must be strictly increasing (x[{i}]={x[i]:g}, x[{i + 1}]={x[i + 1]:g})")
        dy = np.diff(y)
        if not (np.all(dy > 0) or np.all(dy < 0)):
            raise CalibrationError(f"{self.name}: y must be strictly increasing or strictly decreasing")

    @property
    def increasing(self) -> bool:
        return self.y[-1] > self.y[0]

    def __call__(self, x):
        """Forward map; accepts scalars or arrays."""
        out = np.interp(x, self.x, self.y)
        return float(out) if np.ndim(out) == 0 else out

    def inverse(self, y):
        """Inverse map (y -> x), clamped to the table's x range."""
        ys, xs = (self.y, self.x) if self.increasing else (self.y[::-1], self.x[::-1])
        out = np.interp(y, ys, xs)
        return float(out) if np.ndim(out) == 0 else out

    @property
    def y_range(self) -> tuple[float, float]:
        return (min(self.y[0], self.y[-1]), max(self.y[0], self.y[-1]))

    @classmethod
    def from_mapping(cls, data: dict, name: str, keys: tuple[str, str] = ("x", "y")) -> "LookupTable":
        """From YAML data of the form {x: [...], y: [...]} (or the two `keys` given); errors name the table."""
        x_key, y_key = keys
        if not isinstance(data, dict) or set(data) != {x_key, y_key}:
            raise CalibrationError(f"{name}: expected a mapping with exactly the keys '{x_key}' and '{y_key}'")
        try:
            return cls(tuple(float(v) for v in data[x_key]), tuple(float(v) for v in data[y_key]), name=name)
        except (TypeError, ValueError) as err:
            if isinstance(err, CalibrationError):
                raise
            raise CalibrationError(f"{name}: breakpoints must be lists of numbers ({err})") from None

    def to_mapping(self) -> dict:
        return {"x": list(self.x), "y": list(self.y)}

    def scaled(self, y_scale: float) -> "LookupTable":
        return LookupTable(self.x, tuple(v * y_scale for v in self.y), name=self.name)


# The authors' joint table (BRIEF.md §2): encoder ticks -> joint angle in degrees. Shipped as the
# default so the simulator and the example robot config agree; real robots override it per joint.
AUTHORS_JOINT_TICKS = (-49888, -39916, -29944, -19972, 0, 19972, 29944, 39916, 49888)
AUTHORS_JOINT_DEGREES = (57, 50, 41, 30, 0, -30, -41, -50, -57)


AUTHORS = "authors"  # a joint table written as this word is the authors' table
JOINT_TABLE_KEYS = ("ticks", "degrees")


def authors_joint_table(name: str = "authors_joint_table") -> LookupTable:
    """Ticks -> radians, from the authors' table."""
    return LookupTable(
        tuple(float(t) for t in AUTHORS_JOINT_TICKS),
        tuple(float(np.deg2rad(d)) for d in AUTHORS_JOINT_DEGREES),
        name=name,
    )


def joint_table_from_mapping(data: Any, name: str) -> LookupTable:
    """A joint table (primary encoder ticks -> rad) from its YAML form: `authors` or {ticks, degrees}."""
    if data == AUTHORS:
        return authors_joint_table(name)
    return LookupTable.from_mapping(data, name, keys=JOINT_TABLE_KEYS).scaled(np.pi / 180)


def read_joint_table(fields: "Fields", key: str, index: int | None = None) -> LookupTable:
    """The joint table under `key` of a YAML mapping being read (entry `index` of the list there, if
    given); errors name the key and its line."""
    data = fields.raw(key) if index is None else fields.items(key)[index]
    name = fields.key(key) if index is None else f"{fields.key(key)}[{index}]"
    try:
        return joint_table_from_mapping(data, name)
    except CalibrationError as err:
        message = str(err).removeprefix(f"{name}: ")
        raise (fields.error(key, message) if index is None else fields.item_error(key, index, message)) from None


def joint_table_mapping(table: LookupTable) -> str | dict:
    """The YAML form of a joint table (rad inside, degrees on disk); the authors' table as its name."""
    authors = authors_joint_table()
    if table.x == authors.x and np.allclose(table.y, authors.y, rtol=0, atol=1e-12):
        return AUTHORS
    return {"ticks": list(table.x), "degrees": [float(np.rad2deg(v)) for v in table.y]}


@dataclass(frozen=True)
class Calibration:
    """How a robot measures its joints and its length.

    joint_tables[j]: primary-encoder ticks -> angle (rad) of joint j. encoder_signs[j]: how each of joint
    j's two encoders (primary, antagonist) reads relative to its table: encoder ticks = sign x table
    ticks (the authors' second encoder reads the negative of the first: (1, -1)). length_table: spool
    odometer (rad) -> deployed length (m); None where the base length is measured in metres already (the
    simulator). Encoder readings are (12,) vectors [j0 primary, j0 antagonist, j1 primary, ...]."""

    joint_tables: tuple[LookupTable, ...]
    encoder_signs: tuple[tuple[int, int], ...]
    length_table: LookupTable | None = None

    def __post_init__(self) -> None:
        if len(self.encoder_signs) != len(self.joint_tables):
            raise CalibrationError(f"{len(self.joint_tables)} joint tables but {len(self.encoder_signs)} sign pairs")
        if any(sign not in (1, -1) for pair in self.encoder_signs for sign in pair):
            raise CalibrationError(f"encoder signs must be +1 or -1, got {self.encoder_signs}")

    @classmethod
    def antagonistic(cls, joint_tables: tuple[LookupTable, ...], length_table: LookupTable | None = None) -> "Calibration":
        """Every joint's second encoder reading the negative of its first."""
        return cls(tuple(joint_tables), ((1, -1),) * len(joint_tables), length_table)

    @property
    def _shared_table(self) -> LookupTable | None:
        """The table every joint uses, when they all use the same one (then one call serves all)."""
        first = self.joint_tables[0]
        return first if all(t.x == first.x and t.y == first.y for t in self.joint_tables) else None

    def encoder_angles(self, encoder_ticks) -> np.ndarray:
        """(12,) ticks -> (6, 2) the angle each encoder alone implies, rad: [:, 0] primary, [:, 1] antagonist."""
        ticks = np.asarray(encoder_ticks, dtype=float)
        joints = len(self.joint_tables)
        if ticks.shape != (2 * joints,):
            raise ValueError(f"encoder ticks must have shape ({2 * joints},), got {ticks.shape}")
        table_ticks = ticks.reshape(joints, 2) * np.asarray(self.encoder_signs, float)
        shared = self._shared_table
        if shared is not None:
            return np.asarray(shared(table_ticks), float)
        return np.array([table(pair) for table, pair in zip(self.joint_tables, table_ticks)])

    def joint_angles(self, encoder_ticks) -> np.ndarray:
        """(12,) ticks -> (6,) joint angles, rad: the mean of both encoders, so one slack tendon's encoder
        moves the estimate only half as far."""
        return self.encoder_angles(encoder_ticks).mean(axis=1).astype(np.float32)

    def table_ticks(self, joint: int, angle: float) -> float:
        """The table's (primary-frame) ticks of `joint` at `angle` rad, clamped to its table."""
        return float(self.joint_tables[joint].inverse(angle))

    def encoder_ticks(self, angles) -> np.ndarray:
        """(6,) joint angles, rad -> (12,) int32 ticks both encoders of every joint read there."""
        angles = np.asarray(angles, float)
        shared = self._shared_table
        table = (np.asarray(shared.inverse(angles), float) if shared is not None
                 else np.array([t.inverse(q) for t, q in zip(self.joint_tables, angles)]))
        return np.rint(table[:, None] * np.asarray(self.encoder_signs, float)).reshape(-1).astype(np.int32)

    def length(self, odometer: float) -> float:
        if self.length_table is None:
            raise CalibrationError("this robot reports its base length in metres: there is no odometer table")
        return self.length_table(odometer)

    def to_mapping(self) -> dict:
        """The YAML/JSON form, as stored with every recorded episode."""
        return {
            "joints": [joint_table_mapping(t) for t in self.joint_tables],
            "encoder_signs": [list(pair) for pair in self.encoder_signs],
            "base_length": None if self.length_table is None else self.length_table.to_mapping(),
        }
