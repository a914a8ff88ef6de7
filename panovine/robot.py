"""The one interface between control loops (teleop, recorder, policy runner, evaluation) and the world.

Implementations: the real robot (host/), the in-process simulated robot (sim/), and the full-stack
simulation (simulated physics driving the natively compiled firmware through a pty).

Conventions, shared by every implementation:
- joints are numbered from the base: index 0 is the proximal joint of the first pair; angles in rad;
- base length is the deployed (everted) length in m, as the spool odometer calibration reports it;
- encoder ticks: two per joint, ordered [j0a, j0b, j1a, j1b, ...];
- IMU quaternions are (w, x, y, z), one per local unit, unit 0 nearest the base;
- frames are RGB uint8, camera 0 nearest the base; a hidden or dead camera gives an all-black frame;
- times are seconds on the robot's own clock (`Robot.now()`): wall-clock monotonic on hardware,
  virtual time in the in-process simulator.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass, field

import numpy as np

NUM_JOINTS = 6
NUM_ENCODERS = 2 * NUM_JOINTS
NUM_LOCAL_UNITS = 6
NUM_CAMERAS = 19
ACTION_DIM = 1 + NUM_JOINTS  # [base length, joint 0 .. joint 5]
# Every control loop commands, and every demonstration is recorded, at this rate; the policy runs at
# CONTROL_HZ / the training's frame stride (3: 5 Hz).
CONTROL_HZ = 15.0
# (height, width) of frames: the simulator's default for learning, and the robot's webcams (the paper's
# 320x240 views, also the size pictures for people are rendered at).
LEARNING_IMAGE_SIZE = (96, 96)
CAMERA_IMAGE_SIZE = (240, 320)


@dataclass(frozen=True)
class Proprio:
    joint_angles: np.ndarray  # (6,) float32, rad
    base_length: float  # m
    encoder_ticks: np.ndarray  # (12,) int32, multi-turn ticks as the local units report them
    imu_quat: np.ndarray  # (6, 4) float32, (w, x, y, z)

    def vector(self) -> np.ndarray:
        """The 7-vector [base length, joint angles] in the same order as an action."""
        return np.concatenate([[self.base_length], self.joint_angles]).astype(np.float32)


@dataclass(frozen=True)
class Observation:
    t: float  # s, robot clock, when the proprioception was sampled
    frames: np.ndarray  # (19, H, W, 3) uint8 RGB
    camera_revealed: np.ndarray  # (19,) bool: the camera's mount is everted (it can see anything at all)
    proprio: Proprio


@dataclass(frozen=True)
class PositionAction:
    """Absolute targets: what the policy and the scripted expert command."""

    base_length: float  # m
    joint_angles: np.ndarray  # (6,) rad

    def vector(self) -> np.ndarray:
        return np.concatenate([[self.base_length], self.joint_angles]).astype(np.float32)

    @classmethod
    def from_vector(cls, v: np.ndarray) -> "PositionAction":
        v = np.asarray(v, dtype=np.float32)
        if v.shape != (ACTION_DIM,):
            raise ValueError(f"action vector must have shape ({ACTION_DIM},), got {v.shape}")
        return cls(base_length=float(v[0]), joint_angles=v[1:].copy())


@dataclass(frozen=True)
class RateAction:
    """Rates: what a joystick commands (teleoperation)."""

    growth_velocity: float  # m/s of deployed length; negative retracts
    joint_rates: np.ndarray = field(default_factory=lambda: np.zeros(NUM_JOINTS, np.float32))  # rad/s


@dataclass(frozen=True)
class RobotStatus:
    ok: bool
    estopped: bool = False
    pressure_kpa: float = float("nan")
    messages: tuple[str, ...] = ()  # human-readable faults and warnings, newest last


class Robot(abc.ABC):
    """A vine robot that a control loop can observe and command. Use as a context manager:
    leaving the block (normally or by an exception) stops every motor and releases the robot."""

    camera_names: tuple[str, ...]
    image_size: tuple[int, int]  # (height, width) of every frame

    @abc.abstractmethod
    def now(self) -> float:
        """Current time on the robot's clock, s."""

    @abc.abstractmethod
    def wait_until(self, t: float) -> None:
        """Block until the robot's clock reaches t (the simulator integrates physics up to t)."""

    @abc.abstractmethod
    def observe(self, frames: bool = True) -> Observation:
        """The latest frames and proprioception; `frames=False`: proprioception only, every frame black
        (the caller will not read them: the simulator does not render them)."""

    @abc.abstractmethod
    def command(self, action: PositionAction | RateAction) -> None:
        """Set the targets (or rates) the robot tracks until the next command."""

    @abc.abstractmethod
    def set_pressure(self, kpa: float) -> None:
        """Body pressure setpoint (stiffness)."""

    @abc.abstractmethod
    def status(self) -> RobotStatus: ...

    @abc.abstractmethod
    def stop(self) -> None:
        """Stop growth and hold every joint where it is."""

    def close(self) -> None:
        """Release hardware or simulation resources. Idempotent."""

    def __enter__(self) -> "Robot":
        return self

    def __exit__(self, *exc) -> None:
        try:
            self.stop()
        finally:
            self.close()
