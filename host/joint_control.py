"""Joint-space targets to per-motor commands, and encoder readings back to joint angles.

Each joint has two antagonistic motors (primary, antagonist) with an encoder each. A motor's `sign`
relates its encoder ticks to the joint table's ticks, and positive duty moves its ticks up, so the same
sign turns a joint command into both motors' commands (a rate is flipped once more where the table's
angle falls as its ticks rise, as the authors' table does). Limits are enforced here, on the host, as well as
in the firmware: out-of-range requests are clamped and reported in `JointCommands.limited`.

It sits on top of the bus client (transport only): the bus client sends each `MotorCommand` as the
protocol's JOINT_COMMANDS entry for (node, channel).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from panovine.host.bus_client import MotorCommand, MotorMode
from panovine.host.config import JointConfig, MotorChannel, RobotConfig
from panovine.robot import NUM_JOINTS, NUM_LOCAL_UNITS


@dataclass(frozen=True)
class LimitEvent:
    """A request the host changed to stay within the configured limits."""

    joint: int
    joint_name: str
    quantity: str  # "angle" or "rate"
    requested: float  # rad or rad/s
    applied: float
    reason: str

    def message(self) -> str:
        unit = "deg" if self.quantity == "angle" else "deg/s"
        return (f"joint {self.joint} ({self.joint_name}): {self.quantity} {np.degrees(self.requested):.1f} {unit} "
                f"limited to {np.degrees(self.applied):.1f} {unit} ({self.reason})")


@dataclass(frozen=True)
class MotorRange:
    """Where one motor's encoder may go: its joint's limits, in that encoder's ticks, inside the joint's
    calibration table (beyond it, the angle cannot be measured)."""

    joint: int
    joint_name: str
    low: int  # ticks of this encoder at the joint limit with the fewer ticks
    high: int
    low_deg: float  # the joint limit at `low`, and at `high`
    high_deg: float
    table_low: int  # the calibration table's ends, in this encoder's ticks
    table_high: int

    def contains(self, ticks: float) -> bool:
        return self.low <= ticks <= self.high

    def text(self) -> str:
        return (f"joint {self.joint_name}'s limits ({self.low}..{self.high} ticks on this encoder = "
                f"{self.low_deg:+.0f}..{self.high_deg:+.0f} deg; its calibration table spans "
                f"{self.table_low}..{self.table_high})")


@dataclass(frozen=True)
class JointCommands:
    motors: tuple[MotorCommand, ...]  # two per joint: [j0 primary, j0 antagonist, j1 primary, ...]
    limited: tuple[LimitEvent, ...] = ()

    def messages(self) -> tuple[str, ...]:
        return tuple(event.message() for event in self.limited)


class JointController:
    def __init__(self, config: RobotConfig):
        self.joints: tuple[JointConfig, ...] = config.joints
        self.calibration = config.calibration
        self.pulse_ms = config.joint_control.pulse_ms

    # --- commands ---------------------------------------------------------------------------------

    def position(self, angles_rad) -> JointCommands:
        """Joint-angle targets -> encoder tick targets for both motors of every joint."""
        angles = self._vector(angles_rad, "joint angle targets")
        motors, limited = [], []
        for i, (joint, requested) in enumerate(zip(self.joints, angles)):
            applied = float(np.clip(requested, joint.min_angle, joint.max_angle))
            if applied != requested:
                limited.append(LimitEvent(i, joint.name, "angle", requested, applied, "joint limit"))
            table_ticks = self.calibration.table_ticks(i, applied)
            motors += [
                MotorCommand(m.node, m.channel, MotorMode.POSITION, target_ticks=int(round(m.sign * table_ticks)),
                             max_duty=joint.max_duty)
                for m in joint.motors
            ]
        return JointCommands(tuple(motors), tuple(limited))

    def rates(self, rates_rad_s, current_angles_rad) -> JointCommands:
        """Joint rates (teleop) -> PWM pulses. A joint at a limit is not driven further into it;
        a zero rate brakes the joint so it holds."""
        rates = self._vector(rates_rad_s, "joint rates")
        angles = self._vector(current_angles_rad, "current joint angles")
        motors, limited = [], []
        for i, (joint, requested, angle) in enumerate(zip(self.joints, rates, angles)):
            applied = float(np.clip(requested, -joint.max_rate, joint.max_rate))
            reason = "rate limit"
            if (applied > 0 and angle >= joint.max_angle) or (applied < 0 and angle <= joint.min_angle):
                applied, reason = 0.0, "at joint limit"
            if applied != requested:
                limited.append(LimitEvent(i, joint.name, "rate", requested, applied, reason))
            duty = applied / joint.rate_at_full_duty  # within max_duty: the config guarantees it
            if not self.calibration.joint_tables[i].increasing:
                duty = -duty  # positive duty raises the table's ticks, which lowers the angle here
            motors += [self._pulse(m, m.sign * duty) for m in joint.motors]
        return JointCommands(tuple(motors), tuple(limited))

    def _pulse(self, motor: MotorChannel, duty: float) -> MotorCommand:
        if duty == 0.0:
            return MotorCommand(motor.node, motor.channel, MotorMode.BRAKE)
        return MotorCommand(motor.node, motor.channel, MotorMode.PWM_PULSE, duty=duty, pulse_ms=self.pulse_ms)

    def all_motors(self, mode: MotorMode) -> JointCommands:
        """Every motor in coast or brake."""
        if mode not in (MotorMode.COAST, MotorMode.BRAKE):
            raise ValueError(f"all_motors takes coast or brake, not {mode.value}")
        return JointCommands(tuple(MotorCommand(m.node, m.channel, mode) for j in self.joints for m in j.motors))

    def motor_range(self, node: int, channel: int) -> MotorRange | None:
        """The range of the encoder next to motor (node, channel); None if it drives no joint."""
        for i, joint in enumerate(self.joints):
            for motor in joint.motors:
                if (motor.node, motor.channel) != (node, channel):
                    continue
                table = self.calibration.joint_tables[i]
                at_limits = sorted((motor.sign * self.calibration.table_ticks(i, angle), np.degrees(angle))
                                   for angle in (joint.min_angle, joint.max_angle))
                ends = sorted(motor.sign * x for x in (table.x[0], table.x[-1]))
                (low, low_deg), (high, high_deg) = at_limits
                return MotorRange(i, joint.name, int(np.ceil(low)), int(np.floor(high)), float(low_deg),
                                  float(high_deg), int(ends[0]), int(ends[1]))
        return None

    # --- readings ---------------------------------------------------------------------------------

    def encoder_vector(self, ticks_by_node) -> np.ndarray:
        """Readings indexed [node - 1, channel] (as the bus reports them) -> the (12,) vector
        [j0 primary, j0 antagonist, j1 primary, ...] of `Proprio.encoder_ticks`."""
        ticks = np.asarray(ticks_by_node)
        if ticks.shape != (NUM_LOCAL_UNITS, 2):
            raise ValueError(f"encoder readings must have shape ({NUM_LOCAL_UNITS}, 2), got {ticks.shape}")
        return np.array([ticks[m.node - 1, m.channel] for j in self.joints for m in j.motors], dtype=np.int32)

    def joint_angles(self, encoder_ticks) -> np.ndarray:
        """(12,) ticks -> (6,) joint angles, rad, through the config's calibration."""
        return self.calibration.joint_angles(encoder_ticks)

    def _vector(self, values, what: str) -> np.ndarray:
        v = np.asarray(values, dtype=float)
        if v.shape != (NUM_JOINTS,):
            raise ValueError(f"{what} must have shape ({NUM_JOINTS},), got {v.shape}")
        if not np.all(np.isfinite(v)):
            raise ValueError(f"{what} must be finite, got {v.tolist()}")
        return v
