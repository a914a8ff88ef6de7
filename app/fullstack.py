"""`FullStackRobot`: the real robot's host code (`HardwareRobot`) driving simulated devices, end to end.

    with FullStackRobot(task="course", seed=3, image_size=(64, 64)) as robot:
        obs = robot.observe()
        robot.command(PositionAction(...))
        robot.wait_until(robot.now() + 1 / CONTROL_HZ)

What runs, and what it talks through:
- the simulator's physics (`SimRobot`: body, joints, spool payout, contact, task judging) drives the
  natively compiled lead and local firmware (`panovine.firmware.SimBus`) through its plant hooks: the
  local units' motor outputs become the joints' motor speeds, the joint angles become encoder volts
  (through the robot config's calibration tables), the body's orientation becomes the IMU quaternions,
  and the lead's pressure-regulator command becomes the body pressure (with the regulator's monitor
  output fed back);
- the lead's USB link is a real pseudo-terminal (`PtyLink`), opened by `BusClient` with pyserial;
- the spool is a `SimulatedAK80` on a python-can `virtual` bus, opened by `SpoolMotor`; its shaft
  position is the physics' payout;
- frames come from the simulator's renderer.

Physics, firmware and spool advance in lock-step virtual time in one background thread, paced to the
wall clock (the firmware-sim loop `run`): the host library keeps its own timing (keep-alives, the spool
watchdog) in wall-clock time, as on the robot, so the simulation must not run faster than real time or
the lead's host watchdog (virtual time) would trip between the host's keep-alives. The world stands
still (the firmware runs, holding the joints) until the first `command` or `wait_until`: that is the
episode's t = 0, so setting up a recorder costs no episode time. `now()` is the simulation's time since
then; `wait_until` waits for the simulation to get there, so a loaded machine slows the episode down
instead of skipping control steps.

Every physics step (physics.yaml's rate) reads the motor outputs, integrates the physics one step ahead
and then feeds the firmware encoder volts interpolated along that step every millisecond, so the
local units see a smooth signal (their encoder tracker rejects implausible jumps). A joint's motor
speed is `rate_at_full_duty` x the duty its two motors apply in the joint's direction; the local units'
position loops are tuned at start-up (SET_NODE_CONFIG, as a user would tune a robot) to the gain and
dead band of the simulator's own joint controller.

The robot powers up with its joints straight (the physics' initial joint randomisation is off): the
firmware counts encoder turns from power-up, so a joint's ticks match its table only if it starts where
the table puts the turn count at zero, as a real robot must. The spool odometer is zeroed at start with
the simulated body's deployed length (as a user would tell `HardwareRobot.open`).

It combines the simulator, the host library and the native firmware, so it lives in the app ring.
"""

from __future__ import annotations

import contextlib
import dataclasses
import threading
import time
import uuid

import can
import numpy as np

from panovine.firmware import PtyLink, SimBus, run
from panovine.host.ak80 import SimulatedAK80
from panovine.host.cameras import CameraFrames, camera_names
from panovine.host.config import CanConfig, RobotConfig, load_example
from panovine.host.pressure import PressureScale
from panovine.host.robot import HardwareRobot, RobotError, connect
from panovine.robot import LEARNING_IMAGE_SIZE, NUM_LOCAL_UNITS
from panovine.robot_model import RobotModel
from panovine.sim.physics import PhysicsConfig
from panovine.sim.robot import SimRobot
from panovine.sim.task import TaskStatus

ENCODER_COUNTS_PER_TURN = 4096  # the local's 12-bit ADC spans one magnet turn
ADC_FULL_SCALE_VOLTS, ADC_MAX_COUNTS = 3.3, 4095
REGULATOR_TIME_CONSTANT_S = 0.3  # the pressure regulator settles in about a second
FIRMWARE_STEP_S = 1e-3  # the firmware simulation advances in these steps; encoder volts follow each
BOOT_TIMEOUT_S = 20.0  # wall s for the simulated lead and nodes to boot and answer (a loaded machine)
# The lead's default cycles as fast as the wire allows (some 600 snapshots/s for 6 nodes at 2 Mbaud);
# 250 Hz is far beyond what 15 Hz control needs and saves most of the host's decoding on a shared machine.
BUS_CYCLE_US = 4000
# The spool driver's watchdog counts wall-clock time, the simulated motor virtual time: a machine that
# starves this process for a moment stalls both, yet the watchdog would see a silent host. Trips under
# load would be artefacts of the simulation, so it gets a second (the real robot keeps its config's).
SPOOL_WATCHDOG_S = 1.0
CLOSE_SETTLE_S = 0.5  # virtual s the world keeps running after close, for the stop to reach the motors


class _World:
    """The simulated devices and the thread that advances them together."""

    def __init__(self, sim: SimRobot, config: RobotConfig, can_channel: str, seed: int):
        self.sim, self.config = sim, config
        self.physics = sim.physics
        self.dt = 1.0 / sim.config.physics_hz
        self.lock = threading.RLock()  # physics state: the world thread, renders and the privileged expert
        self.firmware = SimBus(nodes=NUM_LOCAL_UNITS, seed=seed)
        self.link = PtyLink(self.firmware)
        spool = config.spool
        self.can = can.Bus(interface="virtual", channel=can_channel)
        self.spool_motor = SimulatedAK80(motor_id=spool.motor_id, reply_id=spool.reply_id, limits=spool.limits,
                                         temperature_offset_c=spool.reply_temperature_offset_c)
        # deployed length (odometer, m) per rad of motor shaft: the same chain as the host's velocity mode
        self.length_per_rad = spool.payout_direction * spool.radius / (spool.gear_ratio * spool.payout_per_length)
        self._motors = [[(m.node, m.channel, m.sign) for m in j.motors] for j in config.joints]
        self.calibration = config.calibration
        self._direction = np.array([1.0 if t.increasing else -1.0 for t in self.calibration.joint_tables])
        self._full_duty_rate = np.array([j.rate_at_full_duty for j in config.joints])
        self._angles_from = self.physics.q.copy()  # encoder interpolation over the current physics step
        self._angles_to = self.physics.q.copy()
        self.encoder_angles = self.physics.q.copy()  # the joint angles the simulated encoders read now
        self._angles_sent = np.full(len(self._motors), np.nan)  # what the encoder volts say (NaN: not set yet)
        self._started_at: float | None = None  # firmware time at the episode's t = 0
        self._start_length = 0.0
        self._start_shaft = 0.0
        self._time = 0.0  # episode time, published after every firmware step
        self.joint_motors_stopped = True
        self._last_firmware_time = 0.0
        self._clock = threading.Condition()
        self._stop = threading.Event()
        self.error: BaseException | None = None
        self._set_encoders(self.encoder_angles)
        self._set_pressure_feedback()
        self._thread = threading.Thread(target=self._run, name="full-stack world", daemon=True)
        self._thread.start()

    # --- control from the robot ---------------------------------------------------------------------

    @property
    def started(self) -> bool:
        return self._started_at is not None

    def start_episode(self) -> None:
        """Physics and spool start moving from here; the episode clock starts at 0."""
        with self.lock:
            self._start_length = self.physics.odometer_length
            self._start_shaft = self.spool_motor.position
            self._started_at = self._last_firmware_time

    def now(self) -> float:
        return self._time

    def wait_until(self, t: float) -> None:
        with self._clock:
            while self._time < t - 1e-9:
                if self.error is not None or not self._thread.is_alive():
                    why = "it was closed" if self.error is None else f"{type(self.error).__name__}: {self.error}"
                    raise RobotError(f"the full-stack simulation stopped ({why})")
                self._clock.wait(0.5)

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)
        self.can.shutdown()
        self.link.close()
        self.firmware.close()

    # --- the world thread -----------------------------------------------------------------------------

    def _run(self) -> None:
        try:
            run(self.link, realtime=True, stop=self._stop, step_s=FIRMWARE_STEP_S, on_step=self._on_step)
        except BaseException as err:  # surfaced by wait_until and the robot's status
            self.error = err
        finally:
            with self._clock:
                self._clock.notify_all()

    def _on_step(self, _done: float) -> None:
        now = self.firmware.now
        self.spool_motor.advance(now - self._last_firmware_time)
        self._last_firmware_time = now
        self._serve_can()
        if self._started_at is None:
            return  # booting: the firmware runs, the world stands still
        t = now - self._started_at
        with self.lock:
            while self.physics.t <= t:
                self._step_physics()
            alpha = 1.0 - (self.physics.t - t) / self.dt
            self.encoder_angles = self._angles_from + alpha * (self._angles_to - self._angles_from)
            self._set_encoders(self.encoder_angles)
        with self._clock:
            self._time = t
            self._clock.notify_all()

    def _serve_can(self) -> None:
        while (message := self.can.recv(timeout=0)) is not None:
            if message.is_extended_id or message.arbitration_id != self.spool_motor.motor_id or len(message.data) != 8:
                continue
            reply = self.spool_motor.handle(message.data)
            self.can.send(can.Message(arbitration_id=self.spool_motor.reply_id, data=reply, is_extended_id=False))

    def _step_physics(self) -> None:
        """One physics step ahead, with the motor outputs and the spool as they are now."""
        physics = self.physics
        rates = np.zeros(len(self._motors))
        stopped = True
        for j, motors in enumerate(self._motors):
            outputs = [(sign, self.firmware.motor_output(node, channel)) for node, channel, sign in motors]
            duty = np.mean([sign * out.signed_duty for sign, out in outputs])
            rates[j] = self._direction[j] * duty * self._full_duty_rate[j]  # positive duty: ticks up
            stopped = stopped and all(out.stopped for _, out in outputs)
        self.joint_motors_stopped = stopped
        length = self._start_length + self.length_per_rad * (self.spool_motor.position - self._start_shaft)
        growth = self.length_per_rad * self.spool_motor.velocity
        physics.command_rates(growth, rates)
        physics.payout, physics.payout_speed = 2 * length, 2 * growth  # the spool is the AK80's shaft
        target = self.config.pressure.command_volts_to_kpa(self.firmware.pressure_setpoint_volts)
        physics.pressure_kpa += (target - physics.pressure_kpa) * min(1.0, self.dt / REGULATOR_TIME_CONSTANT_S)
        self._angles_from = physics.q.copy()
        self.sim.wait_until(physics.t + self.dt)  # one step; also judges the task
        self._angles_to = physics.q.copy()
        self._set_pressure_feedback()
        for unit, quat in enumerate(self.sim.imu_quaternions(), start=1):
            self.firmware.set_imu_quaternion(unit, *map(float, quat))

    def _set_encoders(self, angles: np.ndarray) -> None:
        """Encoder volts for these joint angles; only joints that moved (most hold still most of the time,
        and each volts update is a call into the simulation)."""
        for j in np.flatnonzero(angles != self._angles_sent):
            table_ticks = self.calibration.table_ticks(j, float(angles[j]))
            for node, channel, sign in self._motors[j]:
                counts = (sign * table_ticks) % ENCODER_COUNTS_PER_TURN
                self.firmware.set_encoder_volts(node, channel, counts / ADC_MAX_COUNTS * ADC_FULL_SCALE_VOLTS)
        self._angles_sent = angles.copy()

    def _set_pressure_feedback(self) -> None:
        self.firmware.set_pressure_feedback_volts(self.config.pressure.monitor_volts_to_kpa.inverse(self.physics.pressure_kpa))

    def motors_stopped(self) -> bool:
        """Every joint motor driver was off or at zero duty at the last physics step, and the spool motor is
        out of motor mode."""
        return self.joint_motors_stopped and not self.spool_motor.in_motor_mode

    def run_until(self, condition, virtual_seconds: float) -> bool:
        """Let the world run until `condition()` holds or `virtual_seconds` more have passed."""
        deadline = self._time + virtual_seconds
        while not condition():
            if self._time >= deadline or not self._thread.is_alive():
                return condition()
            time.sleep(0.005)
        return True


class _RenderedCameras:
    """The simulator's 19 views as the robot's frame source (rendered at each read, physics held still)."""

    def __init__(self, world: _World, names: tuple[str, ...]):
        self.world, self.names = world, names
        self.image_size = world.sim.image_size

    def read(self) -> CameraFrames:
        with self.world.lock:
            frames = self.world.sim.render()
        count = len(frames)
        return CameraFrames(frames, np.ones(count, bool), np.full(count, time.monotonic()))

    def messages(self) -> tuple[str, ...]:
        return ()

    def close(self) -> None:
        pass  # the world owns the renderer


def straight_at_power_up(config: PhysicsConfig) -> PhysicsConfig:
    """The physics with joints starting straight (see the module docstring)."""
    return dataclasses.replace(config, randomization=dataclasses.replace(config.randomization, initial_joint=0.0))


def local_loop_settings(config: RobotConfig, physics: PhysicsConfig) -> dict[int, dict[str, float]]:
    """Per local node: the position-loop gain (duty per tick) and dead band (ticks) that make the
    firmware's loop behave like the simulator's joint controller (gain in 1/s, dead band in rad), and a
    stall timeout long enough for a reversing motor to take up the widest backlash at the dead band's
    speed (1.5 x for the motor's lag): the default 1 s would call that a stall and switch the motor off."""
    r = physics.randomization
    stall_s = 1.5 * r.backlash.high / (physics.joint_gain * physics.joint_deadband)
    by_node: dict[int, list[tuple[float, float]]] = {}
    for joint, table in zip(config.joints, config.calibration.joint_tables):
        ticks_per_rad = (table.x[-1] - table.x[0]) / abs(table.y[-1] - table.y[0])
        gain = physics.joint_gain / (joint.rate_at_full_duty * ticks_per_rad)
        for motor in joint.motors:
            by_node.setdefault(motor.node, []).append((gain, physics.joint_deadband * ticks_per_rad))
    return {node: {"position_gain": float(np.mean([g for g, _ in v])),
                   "position_deadband_ticks": int(round(np.mean([d for _, d in v]))),
                   "stall_timeout_ms": int(np.ceil(1000 * stall_s))} for node, v in by_node.items()}


class FullStackRobot(HardwareRobot):
    def __init__(
        self,
        task: str = "course",
        seed: int = 0,
        *,
        config: RobotConfig | None = None,
        image_size: tuple[int, int] = LEARNING_IMAGE_SIZE,
        render: bool = True,
        render_backend: str = "auto",
        demonstration: bool = True,
        picks: dict[str, str] | None = None,
        can_channel: str | None = None,
        **kwargs,
    ):
        """Scene and randomisation as `SimRobot(task, seed, ...)`; `config` is the robot config the host
        side runs with (default: the example robot; its CAN interface is replaced by a virtual bus on
        `can_channel`, a fresh name by default). `kwargs` go to `HardwareRobot`."""
        config = config or load_example()
        channel = can_channel or f"panovine-fullstack-{uuid.uuid4().hex[:8]}"
        config = dataclasses.replace(config, spool=dataclasses.replace(
            config.spool, can=CanConfig("virtual", channel, config.spool.can.bitrate),
            watchdog_timeout=max(config.spool.watchdog_timeout, SPOOL_WATCHDOG_S)))
        physics_config = straight_at_power_up(PhysicsConfig.load())
        self.sim = SimRobot(task=task, seed=seed, image_size=image_size, render=render, render_backend=render_backend,
                            demonstration=demonstration, picks=picks, robot_model=RobotModel.load(config.robot_model_path),
                            physics_config=physics_config)
        self.task, self.seed, self.scene, self.spec = self.sim.task, self.sim.seed, self.sim.scene, self.sim.spec
        self.world = _World(self.sim, config, channel, seed)
        with contextlib.ExitStack() as undo:
            undo.callback(self._shut_down_world)
            bus, spool = connect(config, self.world.link.device, deployed_length=self.sim.physics.odometer_length,
                                 handshake_timeout=BOOT_TIMEOUT_S, node_timeout=BOOT_TIMEOUT_S,
                                 prepare=lambda bus: self._tune(bus, config, physics_config))
            undo.callback(spool.close)
            undo.callback(bus.__exit__, None, None, None)
            super().__init__(config, bus, spool, _RenderedCameras(self.world, camera_names(config.cameras)),
                             clock=self.world, **kwargs)
            undo.pop_all()

    def _tune(self, bus, config: RobotConfig, physics_config: PhysicsConfig) -> None:
        """The bus cycle at BUS_CYCLE_US, the local units' position loops as the simulator's joints want
        them, and the regulator at the physics' starting pressure (so the world starts without a
        pressure transient)."""
        bus.set_config(cycle_period_us=BUS_CYCLE_US)
        for node, settings in local_loop_settings(config, physics_config).items():
            bus.set_node_config(node, **settings)
        setpoint = PressureScale(config.pressure).setpoint(self.sim.physics.pressure_kpa)
        bus.send_pressure_setpoint(setpoint.millivolts)
        bus.wait_for_snapshot(lambda s: s.snapshot.pressure_setpoint_mv == setpoint.millivolts, BOOT_TIMEOUT_S)

    # --- the simulator's view (privileged: the scripted expert, tests) -------------------------------

    @property
    def physics(self):
        return self.sim.physics

    def paused(self):
        """Hold the world still (a context manager): for reading privileged state consistently."""
        return self.world.lock

    def command(self, action) -> None:
        if not self.world.started:
            self.world.start_episode()
        super().command(action)

    def wait_until(self, t: float) -> None:
        if not self.world.started:
            self.world.start_episode()
        super().wait_until(t)

    def task_status(self) -> TaskStatus:
        with self.world.lock:
            return self.sim.task_status()

    def status(self):
        status = super().status()
        if self.world.error is not None:
            return dataclasses.replace(status, ok=False,
                                       messages=(*status.messages, f"simulation stopped: {self.world.error!r}"))
        return status

    def close(self) -> None:
        if self._closed:
            return
        try:
            super().close()  # brakes the joints, the spool leaves motor mode
            self.motors_stopped_at_close = self.world.run_until(self.world.motors_stopped, CLOSE_SETTLE_S)
        finally:
            self._shut_down_world()

    def _shut_down_world(self) -> None:
        self.world.stop()
        self.sim.close()
