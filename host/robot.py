"""`HardwareRobot`: the real vine robot behind the `panovine.robot.Robot` interface.

    config = RobotConfig.load("robot.yaml")
    with HardwareRobot.open(config, "/dev/ttyACM0") as robot:   # bus handshake, spool zeroed, cameras
        obs = robot.observe()
        robot.command(PositionAction(base_length=obs.proprio.base_length + 0.1, joint_angles=np.zeros(6)))
    # leaving the block holds, then brakes every joint motor and releases the spool motor

It is built from the host library's parts: `BusClient` (transport to the lead MCU: motor commands, encoder
ticks, IMUs, pressure millivolts), `JointController` on top of it (angles and rates to motor commands,
limits, the config's `Calibration`), `PressureScale` (kPa), `SpoolMotor` (growth, CAN) and a frame source (the
`CameraArray`, or anything with its `read()/messages()/close()`, such as the full-stack simulator's renderer).

Commands:
- `PositionAction`: joint angles -> encoder tick targets that the local units' position loops track;
  base length -> spool velocity by a bounded P-law on the deployed-length error (the length measured by
  the spool odometer through the config's length table), at `service_hz`.
- `RateAction`: joint rates -> PWM pulses (re-sent at `service_hz` with the current angles, so a joint
  stops at its limit), growth velocity -> spool velocity. Rates are followed until the next command, but
  a rate command older than `rate_timeout` is a lost control loop: the robot then holds where it is.
- `stop()`: hold every joint at its current angle (position mode) and the spool at zero velocity.
  `estop()` latches the lead's e-stop and holds the spool. Leaving the `with` block stops, then closes
  (the bus client brakes every motor, the spool motor leaves motor mode).

Observations: joint angles from the encoders through the calibration tables (both encoders of a joint
averaged), base length from the spool odometer, raw ticks, one IMU quaternion per local unit (node k is
local unit k - 1, counted from the base) and `camera_revealed` from the robot model at the measured
length. A camera that is not revealed yet (still inside the tube) or dead gives a black frame, as the
`Robot` contract and the simulator do. Times are on `clock` (wall-clock monotonic by default).

The spool odometer counts from `open()`, which zeroes it: tell `open()` how much body is deployed then
(`deployed_length`, 0 for a robot that starts retracted), and the length table is shifted to match.
"""

from __future__ import annotations

import contextlib
import dataclasses
import enum
import threading
import time
from typing import Callable, Protocol

import can
import numpy as np

from panovine import protocol as wire
from panovine.calibration import LookupTable
from panovine.errors import UserError
from panovine.host.bus_client import NEVER_HEARD_US, BusClient, BusError, BusTimeout
from panovine.host.cameras import CameraArray, FrameSource
from panovine.host.config import RobotConfig, SpoolConfig
from panovine.host.joint_control import JointCommands, JointController
from panovine.host.pressure import PressureScale
from panovine.host.serial_link import LinkError
from panovine.host.spool import SpoolError, SpoolMotor
from panovine.robot import (
    CAMERA_IMAGE_SIZE,
    NUM_LOCAL_UNITS,
    Observation,
    PositionAction,
    Proprio,
    RateAction,
    Robot,
    RobotStatus,
)
from panovine.robot_model import RobotModel

IMU_PER_COUNT = wire.NodeSnapshot.SCALES["imu_quat"]  # quaternion units per count (the spec says: Q14)
SNAPSHOT_STALE_S = 0.5  # bus data older than this means the lead (or the link) is not delivering
NODE_FLAG_MESSAGES = {
    wire.NodeStatus.encoder0_fault: "encoder 0 fault",
    wire.NodeStatus.encoder1_fault: "encoder 1 fault",
    wire.NodeStatus.imu_fault: "IMU not answering",
    wire.NodeStatus.motor0_stall: "motor 0 stalled",
    wire.NodeStatus.motor1_stall: "motor 1 stalled",
    wire.NodeStatus.command_timeout: "no command from the lead",
}


@dataclasses.dataclass(frozen=True)
class NodeHealth:
    """One local unit as the bus sees it: for a live view next to the control loop."""

    node: int
    present: bool
    age_ms: float | None  # since the lead last heard from it (lead's clock) plus the snapshot's age on the
    # host; None: never heard since the lead started
    lost: int  # tokens the node left unanswered (lead's slot timeouts), since the lead started
    crc_errors: int  # bad-CRC frames in its slot on the lead, plus those the node itself received


class RobotError(UserError, RuntimeError):
    """The robot cannot be brought up or used as asked; one line for the user."""


class RobotClock(Protocol):
    def now(self) -> float: ...

    def wait_until(self, t: float) -> None: ...


class WallClock:
    """time.monotonic(): the real robot's clock."""

    def now(self) -> float:
        return time.monotonic()

    def wait_until(self, t: float) -> None:
        remaining = t - time.monotonic()
        if remaining > 0:
            time.sleep(remaining)


def spool_config_at_length(spool: SpoolConfig, deployed_length: float) -> SpoolConfig:
    """The spool config for an odometer zeroed while `deployed_length` m of body were out: the length
    table shifted so that odometer 0 reads that length (the spool's own growth limits then hold too)."""
    table = spool.odometer_to_length
    low, high = table.y_range
    if not low <= deployed_length <= high:
        raise RobotError(f"deployed length at start {deployed_length:g} m is outside the spool's length table "
                         f"({low:g}..{high:g} m)")
    offset = table.inverse(deployed_length)
    shifted = LookupTable(tuple(x - offset for x in table.x), table.y, name=table.name)
    return dataclasses.replace(spool, odometer_to_length=shifted)


def connect(
    config: RobotConfig,
    port: str,
    *,
    deployed_length: float = 0.0,
    clear_estop: bool = False,
    can_bus: can.BusABC | None = None,
    handshake_timeout: float = 2.0,
    node_timeout: float = 2.0,
    prepare: Callable[[BusClient], None] | None = None,
) -> tuple[BusClient, SpoolMotor]:
    """The lead at `port` (handshake, then every node a joint uses must answer; a latched e-stop is
    released only with `clear_estop`) and the spool motor (odometer zeroed with `deployed_length` m of
    body out, then motor mode; on `can_bus`, else the config's CAN interface). `prepare(bus)` runs in
    between, for settings that take a while: once in motor mode the spool needs a command every
    watchdog timeout. Raises RobotError, LinkError, BusError or SpoolError with one line for the user;
    nothing stays open then."""
    with contextlib.ExitStack() as undo:
        bus = BusClient(port, handshake_timeout=handshake_timeout)
        bus.connect()
        undo.callback(bus.__exit__, None, None, None)
        needed = sorted({m.node for j in config.joints for m in j.motors})
        try:
            item = bus.wait_for_snapshot(lambda s: all(s.present()[n - 1] for n in needed), node_timeout)
        except BusTimeout:
            latest = bus.latest
            missing = needed if latest is None else [n for n in needed if not latest.present()[n - 1]]
            raise RobotError(f"local node(s) {', '.join(map(str, missing))} on {port} did not answer within "
                             f"{node_timeout:g} s: power, RS-485 wiring, addresses (panovine bus scan)") from None
        if wire.LeadStatus.estop in wire.LeadStatus(item.snapshot.lead_status):
            if not clear_estop:
                raise RobotError(f"the lead at {port} has its e-stop latched (an earlier Ctrl-C?): check the robot, "
                                 "then start again with --clear-estop")
            bus.clear_estop()
        if prepare is not None:
            prepare(bus)
        spool = SpoolMotor(spool_config_at_length(config.spool, deployed_length), config.growth, bus=can_bus)
        undo.callback(spool.close)
        spool.set_zero()
        spool.enter()
        undo.pop_all()
    return bus, spool


class _Mode(enum.Enum):
    HOLD = "hold"  # joints hold targets, spool at zero velocity
    POSITION = "position"  # joints hold targets, spool follows the length target
    RATE = "rate"  # joint pulses and growth velocity, while the rates are fresh
    ESTOP = "estop"  # the lead's e-stop is latched; the spool holds


class HardwareRobot(Robot):
    def __init__(
        self,
        config: RobotConfig,
        bus: BusClient,
        spool: SpoolMotor,
        frames: FrameSource,
        *,
        clock: RobotClock | None = None,
        length_gain: float = 2.0,
        length_deadband: float = 0.003,
        service_hz: float = 50.0,
        rate_timeout: float = 0.5,
    ):
        """Takes over connected parts (a handshaken `BusClient`, a `SpoolMotor` in motor mode) and closes
        them in `close()`. `length_gain` (1/s) and `length_deadband` (m) shape the P-law of base-length
        targets; `rate_timeout` (s) is how long a RateAction stays in force without a new one."""
        self.config, self.bus, self.spool, self.frames = config, bus, spool, frames
        self.clock = clock or WallClock()
        self.joints = JointController(config)
        self.calibration = config.calibration
        self.pressure = PressureScale(config.pressure)
        self.model = RobotModel.load(config.robot_model_path)
        self.camera_names = tuple(frames.names)
        self.image_size = tuple(frames.image_size)
        self.length_gain, self.length_deadband = length_gain, length_deadband
        self.rate_timeout = rate_timeout
        self._joint_nodes = sorted({m.node for j in config.joints for m in j.motors})
        # One lock for the control state and for everything sent from it, so that the service thread
        # never sends a stale mode's command after a newer command went out.
        self._drive = threading.RLock()
        self._mode = _Mode.HOLD
        self._joint_targets = np.zeros(len(config.joints))
        self._length_target = 0.0
        self._rates = RateAction(0.0)
        self._rates_at = 0.0
        self._joint_messages: tuple[str, ...] = ()
        self._growth_message: str | None = None
        self._pressure_message: str | None = None
        self._fault: str | None = None
        self._closed = False
        self.stop()  # from here on the robot holds where it is
        self._closing = threading.Event()
        self._service = threading.Thread(target=self._service_loop, args=(1.0 / service_hz,), name="robot service",
                                         daemon=True)
        self._service.start()

    @classmethod
    def open(
        cls,
        config: RobotConfig,
        port: str,
        *,
        frames: FrameSource | None = None,
        image_size: tuple[int, int] = CAMERA_IMAGE_SIZE,
        deployed_length: float = 0.0,
        clear_estop: bool = False,
        handshake_timeout: float = 2.0,
        node_timeout: float = 2.0,
        **kwargs,
    ) -> "HardwareRobot":
        """Connect everything (see `connect`) and the cameras (the config's, unless `frames` is given);
        `kwargs` go to the constructor."""
        bus, spool = connect(config, port, deployed_length=deployed_length, clear_estop=clear_estop,
                             handshake_timeout=handshake_timeout, node_timeout=node_timeout)
        with contextlib.ExitStack() as undo:
            undo.callback(spool.close)
            undo.callback(bus.__exit__, None, None, None)
            if frames is None:
                frames = CameraArray(config.cameras, image_size=image_size)
            undo.callback(frames.close)
            robot = cls(config, bus, spool, frames, **kwargs)
            undo.pop_all()
        return robot

    # --- Robot ------------------------------------------------------------------------------------

    def now(self) -> float:
        return self.clock.now()

    def wait_until(self, t: float) -> None:
        self.clock.wait_until(t)

    def observe(self, frames: bool = True) -> Observation:
        item = self.bus.latest
        if item is None:
            raise RobotError(f"no bus snapshot from {self.bus.port} yet")
        ticks = self.joints.encoder_vector(item.ticks())
        length = self.spool.state().deployed_length
        quats = np.array([n.imu_quat for n in item.snapshot.nodes[:NUM_LOCAL_UNITS]], np.float32) * IMU_PER_COUNT
        revealed = self.model.revealed_cameras(length)
        if frames:
            views = self.frames.read().frames
            views[~revealed] = 0  # inside the tube a camera sees fabric; the contract (and training) say black
        else:  # the caller reads none: the full stack's simulator does not render them
            views = np.zeros((len(self.camera_names), *self.image_size, 3), np.uint8)
        proprio = Proprio(joint_angles=self.calibration.joint_angles(ticks), base_length=float(length),
                          encoder_ticks=ticks, imu_quat=quats)
        return Observation(t=self.clock.now(), frames=views, camera_revealed=revealed, proprio=proprio)

    def command(self, action: PositionAction | RateAction) -> None:
        with self._drive:
            if self._mode is _Mode.ESTOP:
                raise RobotError("the robot is e-stopped: call clear_estop() first")
            if isinstance(action, PositionAction):
                self._mode = _Mode.POSITION
                self._joint_targets = np.asarray(action.joint_angles, float).copy()
                self._length_target = float(action.base_length)
            elif isinstance(action, RateAction):
                self._mode = _Mode.RATE
                self._rates = action
                self._rates_at = time.monotonic()
            else:
                raise TypeError(f"expected a PositionAction or RateAction, got {type(action).__name__}")
            self._drive_once()

    def set_pressure(self, kpa: float) -> None:
        setpoint = self.pressure.setpoint(kpa)
        self.bus.send_pressure_setpoint(setpoint.millivolts)
        self._pressure_message = setpoint.message() if setpoint.clamped else None

    def status(self) -> RobotStatus:
        messages: list[str] = []
        problem = False
        estopped = False
        pressure = float("nan")
        item = self.bus.latest
        age = float("inf") if item is None else time.monotonic() - item.host_time
        if age > SNAPSHOT_STALE_S:
            problem = True
            messages.append(f"no bus data from {self.bus.port} for {age:.1f} s" if item else f"no bus data from {self.bus.port}")
        if item is not None:
            snapshot = item.snapshot
            pressure = self.pressure.monitor_kpa(snapshot.pressure_feedback_mv / 1000)
            lead = wire.LeadStatus(snapshot.lead_status)
            estopped = wire.LeadStatus.estop in lead
            if wire.LeadStatus.host_timeout in lead and not estopped:
                messages.append("lead host timeout: motors stopped")
            for node in self._joint_nodes:
                info = snapshot.nodes[node - 1]
                if not info.present:
                    problem = True
                    messages.append(f"node {node} does not answer")
                    continue
                flags = wire.NodeStatus(info.status)
                messages += [f"node {node}: {text}" for flag, text in NODE_FLAG_MESSAGES.items() if flag in flags]
        try:
            self.spool.state()
            if self.spool.watchdog_tripped:
                raise SpoolError("spool watchdog tripped")
        except SpoolError as err:
            problem = True
            messages.append(str(err))
        if self._fault is not None:
            problem = True
            messages.append(self._fault)
        messages += [*self._joint_messages, *filter(None, (self._growth_message, self._pressure_message))]
        messages += self.frames.messages()
        return RobotStatus(ok=not (problem or estopped or self._closed), estopped=estopped, pressure_kpa=pressure,
                           messages=tuple(messages))

    def bus_health(self) -> list[NodeHealth]:
        """Every joint node's age, lost reports and CRC errors from the latest snapshot and BUS_STATS the
        bus client holds (nothing is asked of the bus; the lead sends stats every second by default).
        Counters are 0 until the first BUS_STATS; an empty list before the first snapshot."""
        item, stats = self.bus.latest, self.bus.latest_stats
        if item is None:
            return []
        host_age_ms = 1000.0 * (time.monotonic() - item.host_time)
        health = []
        for node in self._joint_nodes:
            data = item.snapshot.nodes[node - 1]
            counters = None if stats is None else stats.message.nodes[node - 1]
            health.append(NodeHealth(
                node=node,
                present=bool(data.present),
                age_ms=None if data.age_us == NEVER_HEARD_US else data.age_us / 1000.0 + host_age_ms,
                lost=0 if counters is None else int(counters.timeouts),
                crc_errors=0 if counters is None else int(counters.crc_errors + counters.node.crc_errors),
            ))
        return health

    def stop(self) -> None:
        if self._closed:
            return
        with self._drive:
            if self._mode is not _Mode.ESTOP:
                self._mode = _Mode.HOLD
            self._hold_here()
            self._drive_once()

    def estop(self) -> None:
        """Latch the lead's e-stop (every joint motor stops) and hold the spool; `clear_estop()` undoes it."""
        try:
            with self._drive:
                self._mode = _Mode.ESTOP
                self.spool.hold()
        finally:  # the lead's ACK is awaited outside the lock: the service thread keeps feeding the spool's watchdog
            self.bus.estop()

    def clear_estop(self) -> None:
        """Release the e-stop; the robot then holds where it is until the next command."""
        self.bus.clear_estop()
        with self._drive:
            self._mode = _Mode.HOLD
            self._hold_here()
            self._drive_once()

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self._closing.set()
        self._service.join(timeout=2.0)
        try:
            self.frames.close()
            self.spool.close()
        finally:
            self.bus.__exit__(None, None, None)  # brakes every motor (if the lead is there), closes the port

    # --- control --------------------------------------------------------------------------------------

    def _hold_here(self) -> None:
        item = self.bus.latest
        if item is not None:
            self._joint_targets = self._angles(item).astype(float)

    def _current_angles(self) -> np.ndarray:
        item = self.bus.latest
        if item is None:
            raise RobotError(f"no bus snapshot from {self.bus.port} yet")
        return self._angles(item)

    def _angles(self, item) -> np.ndarray:
        return self.calibration.joint_angles(self.joints.encoder_vector(item.ticks()))

    def _drive_once(self) -> None:
        """Send what the current mode asks for (called on every command and by the service thread)."""
        with self._drive:
            mode = self._mode
            if mode is _Mode.RATE and time.monotonic() - self._rates_at > self.rate_timeout:
                self._mode = mode = _Mode.HOLD
                self._hold_here()
                self._growth_message = f"no rate command for {self.rate_timeout:g} s: holding"
            if mode is _Mode.ESTOP:
                self.spool.hold()
                return
            # The spool first: a bus write that blocks (a lead that stops reading) must not starve its watchdog.
            if mode is _Mode.RATE:
                growth = self.spool.set_growth_velocity(self._rates.growth_velocity)
                self._growth_message = growth.message()
                self._send_joints(self.joints.rates(self._rates.joint_rates, self._current_angles()))
                return
            if mode is _Mode.POSITION:
                error = self._length_target - self.spool.state().deployed_length
                limit = self.config.growth.max_speed
                speed = 0.0 if abs(error) <= self.length_deadband else float(np.clip(self.length_gain * error, -limit, limit))
                growth = self.spool.set_growth_velocity(speed)  # limited there only at the length limits
                self._growth_message = growth.message()
            else:
                self.spool.hold()
            self._send_joints(self.joints.position(self._joint_targets))

    def _send_joints(self, commands: JointCommands) -> None:
        self.bus.send_motor_commands(commands.motors)
        self._joint_messages = commands.messages()

    def _service_loop(self, period: float) -> None:
        # Re-sending every period keeps the spool's watchdog fed, re-evaluates the length P-law and the
        # joint limits of rate pulses, and restores the joints after the bus client reconnected.
        while not self._closing.wait(period):
            try:
                self._drive_once()
                self._fault = None
            except (SpoolError, BusError, LinkError, RobotError) as err:
                self._fault = str(err)
