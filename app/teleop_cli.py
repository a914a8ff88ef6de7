"""`panovine teleop`: drive a vine robot with the joystick and record demonstrations.

    panovine teleop --robot real --port /dev/ttyACM0 --config robot.yaml --record data/demos.zarr --task course
    panovine teleop --robot fullstack --task course --script expert --record data/fullstack.zarr
    panovine teleop --robot sim --task reach --joystick /dev/input/js0 --record data/sim.zarr

The control loop (`panovine.app.loop`) runs at 15 Hz: joystick -> `RateAction` (RT/LT segment, right stick joints, left stick growth,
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
from pathlib import Path

import numpy as np

from panovine.app import loop
from panovine.app.arguments import CommandError, UsageError, output_arg, positive_int_arg, positive_number
from panovine.app.controllers import ExpertDriver
from panovine.app.rerun_view import add_rerun_arguments, check_rerun_arguments, open_listener
from panovine.app.robots import add_robot_arguments, build_robot, check_robot_arguments, load_robot_config, \
    robot_errors, robot_spec, store_meta
from panovine.progress import progress_print
from panovine.robot import CONTROL_HZ, Observation, PositionAction, RateAction, Robot

DEFAULT_JOYSTICK = "/dev/input/js0"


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
    drive.add_argument("--episodes", type=positive_int_arg, default=1,
                       help="with --script: task runs to record, on seeds --seed, --seed+1, ... (default 1)")
    drive.add_argument("--duration", type=positive_number, default=None, metavar="S",
                       help="stop after S seconds of robot time (an unfinished episode is not kept)")
    add_rerun_arguments(parser)
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    check_robot_arguments(args)
    if args.script is not None and args.robot == "real":
        raise UsageError("--script drives a simulated robot: use --robot fullstack or sim")
    if args.record is not None:  # before the robot comes up: a store is appended to, or made, there
        output_arg("--record", args.record, directory=True, parents=True)
    check_rerun_arguments(args)
    config = load_robot_config(args.config)
    recorder = _Recorder(args)
    robot_time = 0.0
    with contextlib.ExitStack() as stack:
        joystick = None if args.script else stack.enter_context(_open_joystick(args, config))
        try:
            for number in range(args.episodes if args.script else 1):
                seed = args.seed + number
                with build_robot(robot_spec(args, config, seed=seed)) as robot:
                    if recorder.writer is None and args.record is not None:
                        recorder.writer = stack.enter_context(_open_store(args.record, store_meta(robot)))
                    if recorder.viewer is None:
                        recorder.viewer = open_listener(args, f"teleop {args.robot}", robot)
                        if recorder.viewer is not None:
                            stack.callback(recorder.viewer.close)
                    recorder.seed = seed
                    if joystick is None:
                        driver = ExpertDriver()
                        if recorder.writer is not None:
                            recorder.begin(robot)
                    else:
                        driver = JoystickDriver(joystick, config, recorder)
                    remaining = None if args.duration is None else args.duration - robot_time
                    progress = loop.Progress(f"teleop {args.robot}", duration=remaining,
                                             postfix=lambda: _postfix(recorder, joystick, driver))
                    listeners = [recorder, progress] + ([recorder.viewer] if recorder.viewer is not None else [])
                    result = loop.run(robot, driver, duration=remaining, listeners=listeners,
                                      realtime=joystick is not None and args.robot == "sim")
                    robot_time += result.duration_s
                if result.interrupted:  # the robot has stopped (leaving its block); the writer is still open
                    recorder.discard("interrupted")
                    recorder.summary(robot_time)
                    return 130
                if result.stop == "duration":
                    recorder.discard("--duration reached")
                    break
        except robot_errors() as err:
            recorder.discard(f"robot failure ({type(err).__name__})")
            recorder.summary(robot_time)
            raise CommandError(f"the robot stopped: {err}") from None
    recorder.summary(robot_time)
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
    from panovine.robot_model import RobotModel

    deadzone = DEFAULT_DEADZONE if args.deadzone is None else args.deadzone
    if not 0 <= deadzone < 1:
        raise UsageError(f"--deadzone must be in [0, 1), got {deadzone:g}")
    try:
        return Joystick(args.joystick, TeleopMapping(config, RobotModel.load(config.robot_model_path), LAYOUTS[args.pad],
                                                     deadzone))
    except JoystickError as err:
        hint = " (or let the scripted expert drive: --script expert)" if args.robot != "real" else ""
        raise CommandError(f"{err}{hint}") from None


def _postfix(recorder: "_Recorder", joystick, driver) -> str:
    state = f"recording {len(recorder.recording)}" if recorder.recording is not None else "idle"
    pad = ""
    if joystick is not None:
        pad = f", segment {joystick.mapping.segment}" + ("" if joystick.mapping.connected else ", JOYSTICK LOST")
    kpa = f", {driver.kpa:.0f} kPa" if isinstance(driver, JoystickDriver) else ""
    return f"{state}{pad}{kpa}, saved {len(recorder.saved)}"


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


class JoystickDriver:
    """The operator at the F710: rates to the robot, X/A pressure steps, START/BACK to begin and end the
    recorded episode; what is recorded is the setpoint the rates integrate to (see the module docstring)."""

    def __init__(self, joystick, config, recorder: "_Recorder"):
        from panovine.host.pressure import PressureScale

        self.joystick, self.config, self.recorder = joystick, config, recorder
        self.pressure = PressureScale(config.pressure)
        self.setpoint: SetpointIntegrator | None = None
        self.kpa = config.pressure.default_kpa

    def start(self, robot: Robot) -> None:
        self.robot = robot
        kpa = robot.status().pressure_kpa
        self.kpa = kpa if math.isfinite(kpa) else self.config.pressure.default_kpa

    def wants_observation(self, step: int) -> bool:
        return True  # a recording starts from the observed position, and records what was observed

    def wants_frames(self, step: int) -> bool:
        # The driver reads the joints alone, but a START may begin a recording at any step, and that
        # step is recorded with its views.
        return self.recorder.writer is not None

    def act(self, step: int, now: float, observation: Observation | None) -> loop.Decision:
        command = self.joystick.poll()
        if command.pressure_steps:
            self.kpa = self.pressure.step(self.kpa, command.pressure_steps).kpa
            self.robot.set_pressure(self.kpa)
        if self.recorder.recording is not None:
            if command.start or command.back:
                self.recorder.end_after_this_step = "success" if command.start else "failure"
        elif command.start and self.recorder.writer is not None:
            self.recorder.begin(self.robot)
            self.setpoint = SetpointIntegrator(self.config, observation.proprio.vector())
        if self.recorder.recording is None:
            self.setpoint = None
        target = self.setpoint.advance(command.rates, 1.0 / CONTROL_HZ) if self.setpoint is not None else None
        return loop.Decision(command.rates, target)


class _Recorder(loop.Listener):
    """Puts the steps of the episode being recorded into the store; counts what it saved."""

    def __init__(self, args: argparse.Namespace):
        self.args = args
        self.writer = None
        self.viewer = None  # a RerunListener with --rerun / --rerun-save
        self.recording = None
        self.seed = args.seed
        self.saved: list[str] = []
        self.end_after_this_step: str | None = None  # "success" or "failure": the operator ends the episode

    def wants_observation(self, step: int) -> bool:
        return self.recording is not None

    def begin(self, robot: Robot) -> None:
        task = robot.spec.name if hasattr(robot, "spec") else self.args.task
        self.recording = self.writer.episode(task=task, seed=self.seed)
        hint = "" if self.args.script else "; START ends it as a success, BACK as a failure"
        progress_print(f"recording episode {len(self.writer.episodes)} ({task}, seed {self.seed}){hint}")

    def on_step(self, robot: Robot, step: loop.Step) -> None:
        if self.recording is None:
            return
        self.recording.add(step.observation, step.decision.target)
        if self.end_after_this_step is not None:
            self._finish(self.end_after_this_step == "success", None)

    def on_end(self, robot: Robot, result: loop.LoopResult) -> None:
        if result.stop == "verdict" and self.recording is not None:
            verdict = robot.task_status()
            self._finish(verdict.success, verdict)

    def _finish(self, success: bool, verdict) -> None:
        info = {"robot": self.args.robot}
        if verdict is not None:
            info["failure"] = verdict.failure
        record = self.recording.finish(success=success, info=info)
        self.recording, self.end_after_this_step = None, None
        self.saved.append("success" if success else "failure")
        if self.viewer is not None and verdict is None:  # the operator's verdict (the task's is logged anyway)
            self.viewer.event(f"operator ended the episode: {'success' if success else 'failure'}")
        progress_print(f"saved episode {len(self.writer.episodes) - 1}: {'success' if success else 'failure'}, "
                   f"{record.length} steps")

    def discard(self, why: str) -> None:
        if self.recording is not None:
            frames = len(self.recording)
            self.recording.discard()
            self.recording = None
            progress_print(f"{why}: unfinished episode ({frames} steps) not kept")

    def summary(self, robot_time: float) -> None:
        if self.writer is None:
            print(f"teleop on {self.args.robot}: {robot_time:.1f} s, nothing recorded")
            return
        print(f"{self.args.record}: {len(self.saved)} episode(s) saved this session "
              f"({self.saved.count('success')} success, {self.saved.count('failure')} failure); "
              f"the store holds {len(self.writer.episodes)}")
