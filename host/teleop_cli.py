"""`panovine teleop`: drive a vine robot with the joystick and record demonstrations.

    panovine teleop --robot real --port /dev/ttyACM0 --config robot.yaml --record data/demos.zarr --task course
    panovine teleop --robot fullstack --task course --script expert --record data/fullstack.zarr
    panovine teleop --robot sim --task reach --joystick /dev/input/js0 --record data/sim.zarr

The loop runs at 15 Hz: joystick -> `RateAction` (RT/LT segment, right stick joints, left stick growth,
X/A pressure). With `--record`, START begins an episode; START again ends it as a success, BACK as a
failure (and on a simulated robot the task's verdict ends it too). Between episodes the joystick still
drives, unrecorded, so the robot can be brought back. Ctrl-C (or the end of `--duration`) stops the
robot and keeps only the finished episodes.

What is recorded as the action: the position setpoint integrated from the commanded rates (base length
and joint angles, starting from the episode's first observation, within the joint and length limits),
not the rates. The policy predicts absolute targets that the robot tracks in position mode, so its
training data must be targets; a setpoint is what the operator steered towards, whereas the measured
angles lag it by the motors' response, and a policy trained on them would learn to lag too.

`--script expert` (sim and fullstack only) lets the simulator's scripted expert drive instead of a
joystick; its position actions are recorded as they are. Each episode is then one task run, on seeds
`--seed`, `--seed`+1, ...
"""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

from panovine.cli import CommandError, image_size_arg
from panovine.host.bus_client import BusError
from panovine.host.robot import HardwareRobot, RobotError
from panovine.host.serial_link import LinkError
from panovine.host.spool import SpoolError
from panovine.robot import PositionAction, RateAction, Robot

CONTROL_HZ = 15.0
ROBOTS = ("real", "fullstack", "sim")
DEFAULT_PORT = "/dev/ttyACM0"
DEFAULT_SIM_SIZE = (96, 96)
DEFAULT_JOYSTICK = "/dev/input/js0"
ROBOT_ERRORS = (RobotError, LinkError, BusError, SpoolError)  # a robot that cannot go on: one line, no traceback


# --- choosing and opening a robot (shared with `panovine deploy`) ---------------------------------------


def add_robot_arguments(parser: argparse.ArgumentParser, frame_size: bool = True) -> None:
    """--robot and what each robot needs; `frame_size` False leaves out --size (a policy fixes it)."""
    robot = parser.add_argument_group("robot")
    robot.add_argument("--robot", choices=ROBOTS, required=True,
                       help="real: the robot on --port and the config's CAN bus; fullstack: the simulator driving the "
                            "native firmware behind a pty and a virtual CAN bus; sim: the in-process simulator")
    robot.add_argument("--config", type=Path, default=None,
                       help="robot config YAML (default: the example robot, host/configs/example_robot.yaml)")
    robot.add_argument("--port", default=None,
                       help=f"real: the lead's serial port (default $PANOVINE_PORT, else {DEFAULT_PORT})")
    robot.add_argument("--can", default=None, metavar="CHANNEL", help="real: CAN channel of the spool motor (default: the config's)")
    robot.add_argument("--deployed-length", type=float, default=0.0, metavar="M",
                       help="real: metres of body deployed now; the spool odometer is zeroed there (default 0: retracted)")
    robot.add_argument("--clear-estop", action="store_true", help="real: release an e-stop the lead still has latched")
    robot.add_argument("--task", default="course",
                       help="fullstack/sim: scene (course, reach or a scene YAML); the task name recorded with episodes "
                            "(default course)")
    robot.add_argument("--seed", type=int, default=0, help="fullstack/sim: episode seed (default 0)")
    if frame_size:
        robot.add_argument("--size", type=image_size_arg, default=None, metavar="HxW",
                           help=f"frame size (default: {DEFAULT_SIM_SIZE[0]}x{DEFAULT_SIM_SIZE[1]} simulated, 240x320 cameras)")
    robot.add_argument("--backend", choices=("auto", "gl", "numpy"), default="auto", help="fullstack/sim: renderer (default auto)")


def load_robot_config(args: argparse.Namespace):
    from panovine.host.config import ConfigError, RobotConfig, load_example

    try:
        return load_example() if args.config is None else RobotConfig.load(args.config)
    except ConfigError as err:
        raise CommandError(str(err)) from None


def check_robot_arguments(args: argparse.Namespace) -> None:
    """Refuse options the chosen robot does not use (before anything is opened)."""
    real_only = [flag for flag, given in (("--port", args.port is not None), ("--can", args.can is not None),
                                          ("--deployed-length", args.deployed_length != 0.0),
                                          ("--clear-estop", args.clear_estop)) if given]
    if args.robot != "real" and real_only:
        raise CommandError(f"{real_only[0]} applies to --robot real only")


def open_robot(args: argparse.Namespace, config, size: tuple[int, int] | None = None, seed: int | None = None,
               demonstration: bool = True) -> Robot:
    """The robot `args` chooses, connected; `size` overrides --size. Every failure is a CommandError."""
    from panovine.robot_model import ModelConfigError

    check_robot_arguments(args)
    size = size or getattr(args, "size", None)
    seed = args.seed if seed is None else seed
    try:
        if args.robot == "real":
            import dataclasses

            from panovine.host.cameras import DEFAULT_IMAGE_SIZE

            if args.can is not None:
                config = dataclasses.replace(config, spool=dataclasses.replace(
                    config.spool, can=dataclasses.replace(config.spool.can, channel=args.can)))
            port = args.port or os.environ.get("PANOVINE_PORT", DEFAULT_PORT)
            return HardwareRobot.open(config, port, image_size=size or DEFAULT_IMAGE_SIZE,
                                      deployed_length=args.deployed_length, clear_estop=args.clear_estop)
        if args.robot == "fullstack":
            from panovine.sim.fullstack import FullStackRobot

            return FullStackRobot(task=args.task, seed=seed, config=config, image_size=size or DEFAULT_SIM_SIZE,
                                  render_backend=args.backend, demonstration=demonstration)
        from panovine.sim.robot import SimRobot

        return SimRobot(task=args.task, seed=seed, image_size=size or DEFAULT_SIM_SIZE, render_backend=args.backend,
                        demonstration=demonstration, robot_model=_model(config))
    except (*ROBOT_ERRORS, ModelConfigError) as err:
        raise CommandError(str(err)) from None


def _model(config):
    from panovine.robot_model import RobotModel

    return RobotModel.load(config.robot_model_path)


def is_simulated(robot: Robot) -> bool:
    """A robot with a task verdict (SimRobot, FullStackRobot)."""
    return hasattr(robot, "task_status")


def privileged(robot: Robot):
    """Context in which the simulator's true state may be read: the full-stack world pauses."""
    return robot.paused() if hasattr(robot, "paused") else contextlib.nullcontext()


def store_meta(robot: Robot, config):
    """Recording metadata: the simulator's own for `sim` (so teleop and `panovine sim collect` stores
    merge), the robot config's calibration for the host robots."""
    from panovine.episodes import StoreMeta
    from panovine.sim.cli import store_meta as sim_store_meta

    if not isinstance(robot, HardwareRobot):  # the in-process simulator: no host config behind it
        return sim_store_meta(robot, robot.image_size)
    tables = [{"ticks": list(j.encoder_to_angle.x), "degrees": [math.degrees(v) for v in j.encoder_to_angle.y]}
              for j in config.joints]
    calibration = {"robot_config": config.name, "joints": tables,
                   "encoder_b": "each joint's antagonist encoder, through the same table with its sign",
                   "base_length": {"odometer_rad_to_m": config.spool.odometer_to_length.to_mapping()}}
    return StoreMeta(camera_names=robot.camera_names, image_size=robot.image_size, control_hz=CONTROL_HZ,
                     robot_model=robot.model.to_mapping(), calibration=calibration)


# --- teleop ------------------------------------------------------------------------------------------


def configure(parser: argparse.ArgumentParser) -> None:
    parser.description = ("Drive a vine robot with the joystick (RT/LT segment, right stick joints, left stick growth, "
                          "X/A pressure) and record demonstrations (START begins and ends an episode as a success, "
                          "BACK ends it as a failure; Ctrl-C keeps only finished episodes).")
    add_robot_arguments(parser)
    drive = parser.add_argument_group("teleoperation")
    drive.add_argument("--joystick", default=DEFAULT_JOYSTICK, metavar="DEVICE",
                       help=f"Linux joystick device of the F710 (default {DEFAULT_JOYSTICK})")
    drive.add_argument("--pad", choices=("xinput", "directinput"), default="xinput",
                       help="the F710's mode switch: X = xinput (default), D = directinput")
    drive.add_argument("--deadzone", type=float, default=None, help="stick dead zone, 0..1 of full deflection (default 0.15)")
    drive.add_argument("--script", choices=("expert",), default=None,
                       help="fullstack/sim: the scripted expert drives instead of a joystick")
    drive.add_argument("--record", type=Path, default=None, metavar="STORE",
                       help="demonstration store (.zarr) to append episodes to")
    drive.add_argument("--episodes", type=int, default=1,
                       help="with --script: task runs to record, on seeds --seed, --seed+1, ... (default 1)")
    drive.add_argument("--duration", type=float, default=None, metavar="S",
                       help="stop after S seconds of robot time (an unfinished episode is not kept)")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    check_robot_arguments(args)
    if args.script is not None and args.robot == "real":
        raise CommandError("--script drives a simulated robot: use --robot fullstack or sim")
    if args.episodes < 1:
        raise CommandError(f"--episodes must be at least 1, got {args.episodes}")
    if args.duration is not None and args.duration <= 0:
        raise CommandError(f"--duration must be positive, got {args.duration:g}")
    config = load_robot_config(args)
    session = _Session(args, config)
    with contextlib.ExitStack() as stack:
        joystick = None if args.script else stack.enter_context(_open_joystick(args, config))
        try:
            for number in range(args.episodes if args.script else 1):
                with open_robot(args, config, seed=args.seed + number) as robot:
                    if session.writer is None and args.record is not None:
                        session.writer = stack.enter_context(_open_store(args.record, store_meta(robot, config)))
                    if not session.drive(robot, joystick, seed=args.seed + number):
                        break
        except KeyboardInterrupt:  # the robot has stopped (leaving its block); the writer is still open
            session.interrupted()
            return 130
        except ROBOT_ERRORS as err:
            session.stopped_by(err)
            raise CommandError(f"the robot stopped: {err}") from None
    session.summary()
    return 0


def _open_store(path: Path, meta):
    from panovine.episodes import EpisodeWriter, StoreError

    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        return EpisodeWriter(path, meta)
    except (StoreError, OSError) as err:
        raise CommandError(str(err)) from None


def _open_joystick(args: argparse.Namespace, config):
    from panovine.host.joystick import DEFAULT_DEADZONE, LAYOUTS, Joystick, JoystickError, TeleopMapping

    deadzone = DEFAULT_DEADZONE if args.deadzone is None else args.deadzone
    if not 0 <= deadzone < 1:
        raise CommandError(f"--deadzone must be in [0, 1), got {deadzone:g}")
    try:
        return Joystick(args.joystick, TeleopMapping(config, _model(config), LAYOUTS[args.pad], deadzone))
    except JoystickError as err:
        hint = " (or let the scripted expert drive: --script expert)" if args.robot != "real" else ""
        raise CommandError(f"{err}{hint}") from None


class SetpointIntegrator:
    """The position setpoint the commanded rates lead to: [base length, joint angles], in the limits."""

    def __init__(self, config, start: np.ndarray):
        self.low = np.array([0.0, *(j.min_angle for j in config.joints)])
        self.high = np.array([config.growth.max_length, *(j.max_angle for j in config.joints)])
        self.vector = np.clip(np.asarray(start, float), self.low, self.high)

    def advance(self, rates: RateAction, dt: float) -> PositionAction:
        velocity = np.concatenate([[rates.growth_velocity], rates.joint_rates])
        self.vector = np.clip(self.vector + velocity * dt, self.low, self.high)
        return PositionAction.from_vector(self.vector)


class _Session:
    """The control loop over one or more robots; counts what it recorded."""

    def __init__(self, args: argparse.Namespace, config):
        from panovine.host.pressure import PressureScale

        self.args, self.config = args, config
        self.pressure = PressureScale(config.pressure)
        self.writer = None
        self.recording = None
        self.saved: list[str] = []
        self.robot_time = 0.0

    def drive(self, robot: Robot, joystick, seed: int) -> bool:
        """Run the loop on `robot` until its task ends (simulated), --duration passes or Ctrl-C. False when
        the session should end here (duration reached)."""
        expert = None
        if joystick is None:
            from panovine.sim.expert import ScriptedExpert

            with privileged(robot):
                expert = ScriptedExpert(robot)
        pace_to_wall = joystick is not None and not isinstance(robot, HardwareRobot)  # a person drives the in-process sim
        kpa = robot.status().pressure_kpa
        kpa = self.config.pressure.default_kpa if not math.isfinite(kpa) else kpa
        setpoint: SetpointIntegrator | None = None
        if expert is not None and self.writer is not None:
            self._begin(robot, seed)
        start = robot.now()
        wall_start = time.monotonic()
        step = 0
        bar = tqdm(desc=f"teleop {self.args.robot}", unit="step", dynamic_ncols=True,
                   total=None if self.args.duration is None else round((self.args.duration - self.robot_time) * CONTROL_HZ))
        try:
            while True:
                if self.args.duration is not None and self.robot_time + robot.now() - start >= self.args.duration - 1e-9:
                    self._discard("--duration reached")
                    return False
                obs = robot.observe()
                end = None  # "success" or "failure": the operator ends the episode being recorded
                if expert is not None:
                    with privileged(robot):
                        action = recorded = expert.act()
                else:
                    command = joystick.poll()
                    action = command.rates
                    if command.pressure_steps:
                        kpa = self.pressure.step(kpa, command.pressure_steps).kpa
                        robot.set_pressure(kpa)
                    if self.recording is not None:
                        end = "success" if command.start else "failure" if command.back else None
                    elif command.start and self.writer is not None:
                        self._begin(robot, seed)
                        setpoint = SetpointIntegrator(self.config, obs.proprio.vector())
                    recorded = setpoint.advance(command.rates, 1.0 / CONTROL_HZ) if setpoint is not None else None
                robot.command(action)
                if self.recording is not None:
                    self.recording.add(obs, recorded)
                verdict = robot.task_status() if is_simulated(robot) else None
                if self.recording is not None and (end is not None or (verdict is not None and verdict.done)):
                    success = end == "success" if end is not None else verdict.success
                    self._finish(robot, success, verdict)
                    setpoint = None
                if verdict is not None and verdict.done:
                    return True
                step += 1
                robot.wait_until(start + step / CONTROL_HZ)
                if pace_to_wall:
                    time.sleep(max(0.0, wall_start + step / CONTROL_HZ - time.monotonic()))
                bar.update()
                bar.set_postfix_str(self._postfix(robot, joystick, kpa), refresh=False)
        finally:
            self.robot_time += robot.now() - start
            bar.close()

    def _postfix(self, robot: Robot, joystick, kpa: float) -> str:
        state = f"recording {len(self.recording)}" if self.recording is not None else "idle"
        pad = ""
        if joystick is not None:
            pad = f", segment {joystick.mapping.segment}" + ("" if joystick.mapping.connected else ", JOYSTICK LOST")
        return f"{state}{pad}, {kpa:.0f} kPa, saved {len(self.saved)}"

    def _begin(self, robot: Robot, seed: int) -> None:
        task = robot.spec.name if hasattr(robot, "spec") else self.args.task
        self.recording = self.writer.episode(task=task, seed=seed)
        hint = "" if self.args.script else "; START ends it as a success, BACK as a failure"
        tqdm.write(f"recording episode {len(self.writer.episodes)} ({task}, seed {seed}){hint}")

    def _finish(self, robot: Robot, success: bool, verdict) -> None:
        info = {"robot": self.args.robot}
        if verdict is not None and verdict.done:
            info["failure"] = verdict.failure
        record = self.recording.finish(success=success, info=info)
        self.recording = None
        self.saved.append("success" if success else "failure")
        tqdm.write(f"saved episode {len(self.writer.episodes) - 1}: {'success' if success else 'failure'}, "
                   f"{record.length} steps")

    def _discard(self, why: str) -> None:
        if self.recording is not None:
            frames = len(self.recording)
            self.recording.discard()
            self.recording = None
            tqdm.write(f"{why}: unfinished episode ({frames} steps) not kept")

    def interrupted(self) -> None:
        self._discard("interrupted")
        self.summary()

    def stopped_by(self, error: Exception) -> None:
        self._discard(f"robot failure ({type(error).__name__})")
        self.summary()

    def summary(self) -> None:
        if self.writer is None:
            print(f"teleop on {self.args.robot}: {self.robot_time:.1f} s, nothing recorded")
            return
        print(f"{self.args.record}: {len(self.saved)} episode(s) saved this session "
              f"({self.saved.count('success')} success, {self.saved.count('failure')} failure); "
              f"the store holds {len(self.writer.episodes)}")
