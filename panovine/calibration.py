"""Calibration lookup tables: monotonic breakpoints, linear interpolation, clamped at the ends.

The authors calibrate each joint (encoder ticks -> joint angle) and the spool (odometer -> deployed
length) with such tables. They are per-robot data, loaded from YAML; this module is the one place that
interprets them, used by the host (real robot) and by the simulator (which produces raw readings through
the inverse so that the same tables apply).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


class CalibrationError(ValueError):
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
    def from_mapping(cls, data: dict, name: str) -> "LookupTable":
        """From YAML data of the form {x: [...], y: [...]}; errors name the table."""
        if not isinstance(data, dict) or set(data) != {"x", "y"}:
            raise CalibrationError(f"{name}: expected a mapping with exactly the keys 'x' and 'y'")
        try:
            return cls(tuple(float(v) for v in data["x"]), tuple(float(v) for v in data["y"]), name=name)
        except (TypeError, ValueError) as err:
            if isinstance(err, CalibrationError):
                raise
            raise CalibrationError(f"{name}: breakpoints must be lists of numbers ({err})") from None

    def to_mapping(self) -> dict:
        return {"x": list(self.x), "y": list(self.y)}


# The authors' joint table (BRIEF.md §2): encoder ticks -> joint angle in degrees. Shipped as the
# default so the simulator and the example robot config agree; real robots override it per joint.
AUTHORS_JOINT_TICKS = (-49888, -39916, -29944, -19972, 0, 19972, 29944, 39916, 49888)
AUTHORS_JOINT_DEGREES = (57, 50, 41, 30, 0, -30, -41, -50, -57)


def authors_joint_table() -> LookupTable:
    """Ticks -> radians, from the authors' table."""
    return LookupTable(
        tuple(float(t) for t in AUTHORS_JOINT_TICKS),
        tuple(float(np.deg2rad(d)) for d in AUTHORS_JOINT_DEGREES),
        name="authors_joint_table",
    )
