"""The one place that builds a robot from a config: the real robot, the full-stack simulation or the
in-process simulator, all behind the `panovine.robot.Robot` contract.

    robot = build_robot(RobotSpec("sim", load_example(), task="reach", seed=3))

Commands add the choice with `add_robot_arguments(parser)` and turn their arguments into a `RobotSpec`
with `robot_spec(args)`. Every failure to bring a robot up is one `CommandError` line.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import os
from dataclasses import dataclass
from pathlib import Path

from panovine.app.arguments import CommandError, UsageError, image_size_arg, seed_arg
from panovine.robot import CAMERA_IMAGE_SIZE, CONTROL_HZ, LEARNING_IMAGE_SIZE, Robot

KINDS = ("real", "fullstack", "sim")
DEFAULT_PORT = "/dev/ttyACM0"
PORT_ENV = "PANOVINE_PORT"


@dataclass(frozen=True)
class RobotSpec:
    """Which robot to build, and what it needs. `config` is a host RobotConfig: the full-stack and real
    robots run the host code on it, the simulator takes its robot model (None: the shipped one)."""

    kind: str  # real | fullstack | sim
    config: object
    task: str = "course"  # fullstack/sim: scene name or YAML
    seed: int = 0
    image_size: tuple[int, int] | None = None  # None: LEARNING_IMAGE_SIZE simulated, CAMERA_IMAGE_SIZE real
    render: bool = True
    render_backend: str = "auto"
    demonstration: bool = True  # False: held-out scene options may appear (evaluation)
    picks: dict | None = None
    port: str | None = None  # real: the lead's serial port (default $PANOVINE_PORT, else /dev/ttyACM0)
    can_channel: str | None = None  # real: overrides the config's spool CAN channel
    deployed_length: float = 0.0  # real: body deployed at start (the spool odometer is zeroed there)
    clear_estop: bool = False  # real: release an e-stop the lead still has latched


def robot_errors() -> tuple[type[Exception], ...]:
    """The failures after which a robot cannot go on: reported as one line, no traceback."""
    from panovine.host.bus_client import BusError
    from panovine.host.robot import RobotError
    from panovine.host.serial_link import LinkError
    from panovine.host.spool import SpoolError

    return (RobotError, LinkError, BusError, SpoolError)


def build_robot(spec: RobotSpec) -> Robot:
    """The robot `spec` describes, connected and holding still."""
    from panovine.config_file import ConfigError

    if spec.kind not in KINDS:
        raise ValueError(f"robot kind must be one of {KINDS}, got {spec.kind!r}")
    config = spec.config
    try:
        if spec.kind == "real":
            from panovine.host.robot import HardwareRobot

            if spec.can_channel is not None:
                config = dataclasses.replace(config, spool=dataclasses.replace(
                    config.spool, can=dataclasses.replace(config.spool.can, channel=spec.can_channel)))
            port = spec.port or os.environ.get(PORT_ENV, DEFAULT_PORT)
            return HardwareRobot.open(config, port, image_size=spec.image_size or CAMERA_IMAGE_SIZE,
                                      deployed_length=spec.deployed_length, clear_estop=spec.clear_estop)
        size = spec.image_size or LEARNING_IMAGE_SIZE
        if spec.kind == "fullstack":
            from panovine.app.fullstack import FullStackRobot

            return FullStackRobot(task=spec.task, seed=spec.seed, config=config, image_size=size, render=spec.render,
                                  render_backend=spec.render_backend, demonstration=spec.demonstration, picks=spec.picks)
        from panovine.robot_model import RobotModel
        from panovine.sim.robot import SimRobot

        return SimRobot(task=spec.task, seed=spec.seed, image_size=size, render=spec.render,
                        render_backend=spec.render_backend, demonstration=spec.demonstration, picks=spec.picks,
                        robot_model=None if config is None else RobotModel.load(config.robot_model_path))
    except (*robot_errors(), ConfigError) as err:
        raise CommandError(str(err)) from None


def load_robot_config(path: Path | None):
    """The robot config at `path` (every problem of the file reported, as `panovine config check` lists
    them), or the shipped example robot."""
    from panovine.host.config import RobotConfig, load_example

    return load_example() if path is None else RobotConfig.load(path, collect=True)


def is_simulated(robot: Robot) -> bool:
    """A robot with a task verdict (the in-process and the full-stack simulator)."""
    return hasattr(robot, "task_status")


def privileged(robot: Robot):
    """Context in which the simulator's true state may be read: the full-stack world pauses."""
    return robot.paused() if hasattr(robot, "paused") else contextlib.nullcontext()


def store_meta(robot: Robot):
    """Recording metadata of a demonstration store: cameras, frame size, rate, robot model and the
    calibration the robot measures its joints and length with (so stores of one robot merge)."""
    from panovine.episodes import StoreMeta

    return StoreMeta(camera_names=robot.camera_names, image_size=robot.image_size, control_hz=CONTROL_HZ,
                     robot_model=robot.model.to_mapping(), calibration=robot.calibration.to_mapping())


# --- command-line arguments ----------------------------------------------------------------------------


def add_robot_arguments(parser: argparse.ArgumentParser, frame_size: bool = True) -> None:
    """--robot and what each robot needs; `frame_size` False leaves out --size (a policy fixes it)."""
    robot = parser.add_argument_group("robot")
    robot.add_argument("--robot", choices=KINDS, required=True,
                       help="real: the robot on --port and the config's CAN bus; fullstack: the simulator driving the "
                            "native firmware behind a pty and a virtual CAN bus; sim: the in-process simulator")
    robot.add_argument("--config", type=Path, default=None,
                       help="robot config YAML (default: the example robot, host/configs/example_robot.yaml)")
    robot.add_argument("--port", default=None,
                       help=f"real: the lead's serial port (default ${PORT_ENV}, else {DEFAULT_PORT})")
    robot.add_argument("--can", default=None, metavar="CHANNEL", help="real: CAN channel of the spool motor (default: the config's)")
    robot.add_argument("--deployed-length", type=float, default=0.0, metavar="M",
                       help="real: metres of body deployed now; the spool odometer is zeroed there (default 0: retracted)")
    robot.add_argument("--clear-estop", action="store_true", help="real: release an e-stop the lead still has latched")
    robot.add_argument("--task", default="course",
                       help="fullstack/sim: scene (course, reach or a scene YAML); the task name recorded with episodes "
                            "(default course)")
    robot.add_argument("--seed", type=seed_arg, default=0, help="fullstack/sim: episode seed (default 0)")
    if frame_size:
        robot.add_argument("--size", type=image_size_arg, default=None, metavar="HxW",
                           help=f"frame size (default: {LEARNING_IMAGE_SIZE[0]}x{LEARNING_IMAGE_SIZE[1]} simulated, "
                                f"{CAMERA_IMAGE_SIZE[0]}x{CAMERA_IMAGE_SIZE[1]} cameras)")
    robot.add_argument("--backend", choices=("auto", "gl", "numpy"), default="auto", help="fullstack/sim: renderer (default auto)")


def check_robot_arguments(args: argparse.Namespace) -> None:
    """Refuse options the chosen robot does not use (before anything is opened)."""
    real_only = [flag for flag, given in (("--port", args.port is not None), ("--can", args.can is not None),
                                          ("--deployed-length", args.deployed_length != 0.0),
                                          ("--clear-estop", args.clear_estop)) if given]
    if args.robot != "real" and real_only:
        raise UsageError(f"{real_only[0]} applies to --robot real only")


def robot_spec(args: argparse.Namespace, config, **changes) -> RobotSpec:
    """The RobotSpec of `add_robot_arguments`' options; `changes` override fields (seed, image_size, ...)."""
    check_robot_arguments(args)
    spec = RobotSpec(kind=args.robot, config=config, task=args.task, seed=args.seed,
                     image_size=getattr(args, "size", None), render_backend=args.backend, port=args.port,
                     can_channel=args.can, deployed_length=args.deployed_length, clear_estop=args.clear_estop)
    return dataclasses.replace(spec, **changes)
