"""`panovine deploy`: run a trained policy on a robot, the real one or a simulated one.

    panovine deploy --checkpoint runs/paper/latest --robot real --port /dev/ttyACM0 --config robot.yaml --duration 120
    panovine deploy --checkpoint runs/course/latest --robot fullstack --task course --seed 1000
    panovine deploy --checkpoint runs/course/latest --robot sim --task course --json

Every policy tick (5 Hz: the recording rate / the training's frame stride) the loop observes the robot
and gives `PolicyRunner` the observation; every `--execute-steps` ticks the runner predicts a chunk of
timestamped absolute targets. Between ticks the loop commands the chunk's targets, interpolated, at the
recording rate (15 Hz), as the demonstrations were recorded. A control step whose work (observation,
inference, command) is not done by the time the next one is due is an overrun: the loop does not
catch up in a burst, it carries on from the current time (and the runner drops targets whose time has
passed). Ctrl-C e-stops the robot (the real and the full-stack robot latch the lead's e-stop).

At the end it prints the inference latency (mean, 95th percentile, max), the overruns, and on a
simulated robot the task's verdict; `--json` prints that as one JSON object instead, with the control
loop's own accounting (the wall-clock work of a step, 95th percentile and max) besides.
"""

from __future__ import annotations

import argparse
import contextlib
import json
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from panovine.app import loop
from panovine.app.arguments import CommandError, UsageError, add_execute_steps_argument, check_device, note, positive_int_arg, positive_number, seed_arg
from panovine.app.rerun_view import add_rerun_arguments, check_rerun_arguments, open_listener
from panovine.app.robots import add_robot_arguments, build_robot, check_robot_arguments, is_simulated, \
    load_robot_config, robot_errors, robot_spec


def configure(parser: argparse.ArgumentParser) -> None:
    parser.description = ("Run a trained policy on a robot at 5 Hz, commanding its timestamped action chunks at the "
                          "control rate; reports latency and overruns; Ctrl-C e-stops.")
    parser.add_argument("--checkpoint", required=True, help="checkpoint directory (RUN/latest from `panovine train`)")
    add_robot_arguments(parser, frame_size=False)  # the checkpoint's recording size
    policy = parser.add_argument_group("policy")
    policy.add_argument("--duration", type=positive_number, default=None, metavar="S",
                        help="stop after S seconds of robot time (default: until the simulated task ends; required on "
                             "the real robot)")
    add_execute_steps_argument(policy)
    policy.add_argument("--no-ema", action="store_true", help="use the raw trained weights instead of the EMA average")
    policy.add_argument("--device", default="cpu", help="torch device for the policy, e.g. cuda (default cpu)")
    policy.add_argument("--threads", type=positive_int_arg, default=1, help="torch CPU threads (default 1)")
    policy.add_argument("--policy-seed", type=seed_arg, default=0, help="seed of the policy's sampling noise (default 0)")
    policy.add_argument("--json", action="store_true", help="print the report as one JSON object")
    add_rerun_arguments(parser)
    parser.set_defaults(func=run)


@dataclass
class DeployReport:
    robot: str
    steps: int = 0  # control steps commanded
    policy_ticks: int = 0
    predictions: int = 0
    overruns: int = 0
    duration_s: float = 0.0  # robot time
    latency_ms_mean: float | None = None
    latency_ms_p95: float | None = None
    latency_ms_max: float | None = None
    verdict: str | None = None  # simulated robots: success / the failure reason / running
    estopped: bool = False
    step_ms_p95: float | None = None  # wall-clock work of a control step (observe, infer, command)
    step_ms_max: float | None = None

    def measure(self, latencies_ms: list[float]) -> None:
        if latencies_ms:
            self.latency_ms_mean = round(float(np.mean(latencies_ms)), 2)
            self.latency_ms_p95 = round(float(np.percentile(latencies_ms, 95)), 2)
            self.latency_ms_max = round(float(np.max(latencies_ms)), 2)

    def text(self) -> str:
        latency = "no predictions" if self.latency_ms_mean is None else (
            f"inference {self.latency_ms_mean:.1f} ms mean, {self.latency_ms_p95:.1f} ms p95, {self.latency_ms_max:.1f} ms max")
        verdict = "" if self.verdict is None else f"; task: {self.verdict}"
        stopped = "; e-stopped (Ctrl-C)" if self.estopped else ""
        return (f"deploy on {self.robot}: {self.duration_s:.1f} s, {self.steps} steps, {self.policy_ticks} policy ticks, "
                f"{self.predictions} predictions, {latency}, {self.overruns} overruns{verdict}{stopped}")


def run(args: argparse.Namespace) -> int:
    check_robot_arguments(args)
    if args.robot == "real" and args.duration is None:
        raise UsageError("--duration is required on the real robot (Ctrl-C e-stops earlier)")
    import torch

    from panovine.policy.checkpoint import weights_note
    from panovine.policy.evaluation import PolicyController
    from panovine.policy.model import PolicyError
    from panovine.policy.runner import PolicyRunner

    check_device(args.device)
    check_rerun_arguments(args)
    torch.set_num_threads(args.threads)
    config = load_robot_config(args.config)
    try:
        runner = PolicyRunner.from_checkpoint(args.checkpoint, device=args.device, use_ema=not args.no_ema, seed=args.policy_seed)
        note(weights_note(Path(args.checkpoint), not args.no_ema))
        controller = PolicyController(runner, args.execute_steps)
    except PolicyError as err:
        raise CommandError(str(err)) from None
    report = DeployReport(robot=args.robot)
    # Simulated evaluation draws held-out scene options too, as `panovine eval` does.
    with build_robot(robot_spec(args, config, image_size=runner.info.image_size, demonstration=False)) as robot, \
            contextlib.ExitStack() as viewing:
        viewer = open_listener(args, f"deploy {args.robot}", robot)
        if viewer is not None:
            viewing.callback(viewer.close)
        try:
            deploy(robot, controller, runner.info.control_hz, args.duration, report, progress=not args.json,
                   listeners=[viewer] if viewer is not None else [])
        except PolicyError as err:
            raise CommandError(str(err)) from None
        except robot_errors() as err:  # leaving the block stops what can still be stopped
            raise CommandError(f"the robot stopped after {report.steps} steps: {err}") from None
        finally:
            report.measure(runner.latencies_ms)
    print(json.dumps(asdict(report)) if args.json else report.text())
    return 130 if report.estopped else 0


def deploy(robot, controller, control_hz: float, duration: float | None, report: DeployReport, progress: bool = True,
           listeners=()) -> None:
    """Run `controller` (a PolicyController) on `robot` on the control loop until `duration` (robot time) or
    the simulated task's verdict; Ctrl-C e-stops the robot (`estop()` where it has one, else `stop()`).
    `listeners` see every step besides the progress bar (a viewer)."""
    from panovine.app.controllers import ChunkFollower

    follower = ChunkFollower(controller, control_hz)
    bar = loop.Progress(f"deploy {report.robot}", hz=control_hz, duration=duration, enabled=progress)
    result = loop.LoopResult()
    try:
        loop.run(robot, follower, hz=control_hz, duration=duration, listeners=[bar, *listeners], interrupt="estop",
                 result=result)
    finally:
        report.policy_ticks, report.predictions = follower.ticks, follower.predictions
        report.steps, report.overruns = result.steps, result.overruns
        report.duration_s = round(result.duration_s, 3)
        report.estopped = result.interrupted
        stats = result.step_ms_stats()
        if stats["max"] is not None:
            report.step_ms_p95, report.step_ms_max = round(stats["p95"], 2), round(stats["max"], 2)
        if is_simulated(robot):
            status = robot.task_status()
            report.verdict = ("success" if status.success else status.failure) if status.done else "running"
