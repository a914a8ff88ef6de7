"""The one control loop: observe -> decide -> command at a fixed rate, for every job that drives a robot.

    result = run(robot, controller, listeners=[recorder, progress], duration=60.0)

Teleoperation (joystick or the scripted expert), recording demonstrations, deployment and evaluation
all run here; they differ only in the `Controller` that decides each step and in the `Listener`s that see
each step (an episode recorder, a video, a progress bar).

Each step k, due at t0 + k / hz on the robot's clock:
1. stop if the duration is over, the simulated task has its verdict, or the controller is done;
2. observe the robot, only if the controller or a listener wants this step's observation (a blind
   replay never renders), and with its frames only if the controller or a listener reads them (a
   policy following a chunk reads proprioception alone: the simulator then does not render);
3. the controller decides (`Decision`: what to command, and the absolute target it stands for);
4. command the robot, then hand the step to every listener;
5. wait for step k + 1. A step whose work ran past the next one's due time is an overrun: the loop does
   not catch up in a burst, it carries on the rhythm from now.
`realtime=True` also paces a robot with a virtual clock (the in-process simulator) to the wall clock,
for a person at the joystick.

Latency accounting: the wall-clock time of each step's work (observe, decide, command), its mean, 95th
percentile and maximum, and the overruns. Ctrl-C stops the robot (`interrupt="stop"`) or latches its
e-stop where it has one (`interrupt="estop"`), and the loop returns with `stop == "interrupted"`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Protocol, Sequence

import numpy as np

from panovine.progress import progress_bar
from panovine.robot import CONTROL_HZ, Observation, PositionAction, RateAction, Robot


@dataclass(frozen=True)
class Decision:
    action: PositionAction | RateAction  # what the robot is commanded this step
    target: PositionAction | None = None  # the absolute target it stands for: what a demonstration records
    plan: np.ndarray | None = field(default=None, repr=False)  # (K, 7) targets it predicted this step, if any

    @classmethod
    def position(cls, action: PositionAction) -> "Decision":
        return cls(action, action)


class Controller(Protocol):
    def start(self, robot: Robot) -> None:
        """Called once, just before the first step."""

    def wants_observation(self, step: int) -> bool: ...

    def wants_frames(self, step: int) -> bool:
        """Whether the controller reads the frames of this step's observation (if it wants one)."""

    def act(self, step: int, now: float, observation: Observation | None) -> Decision | None:
        """What to command at step `step` (`now`: the robot's clock); None: the controller is done."""


@dataclass(frozen=True)
class Step:
    index: int
    t: float  # robot time since the loop began
    observation: Observation | None
    decision: Decision


class Listener:
    """Sees every step after it was commanded; override what you need."""

    def wants_observation(self, step: int) -> bool:
        return False

    def wants_frames(self, step: int) -> bool:
        """Whether this step's observation, if one is taken, comes with its frames for this listener."""
        return self.wants_observation(step)

    def on_step(self, robot: Robot, step: Step) -> None:
        pass

    def on_end(self, robot: Robot, result: "LoopResult") -> None:
        pass


@dataclass
class LoopResult:
    steps: int = 0
    duration_s: float = 0.0  # robot time
    overruns: int = 0
    stop: str = "running"  # duration | verdict | controller | interrupted
    step_ms: list[float] = field(default_factory=list, repr=False)  # wall-clock work per step

    @property
    def interrupted(self) -> bool:
        return self.stop == "interrupted"

    def step_ms_stats(self) -> dict[str, float | None]:
        if not self.step_ms:
            return {"mean": None, "p95": None, "max": None}
        ms = np.asarray(self.step_ms)
        return {"mean": float(ms.mean()), "p95": float(np.percentile(ms, 95)), "max": float(ms.max())}


def task_done(robot: Robot) -> bool:
    """A simulated robot's task has its verdict (robots without a task never do)."""
    status = getattr(robot, "task_status", None)
    return status is not None and status().done


def run(
    robot: Robot,
    controller: Controller,
    *,
    hz: float = CONTROL_HZ,
    duration: float | None = None,
    listeners: Sequence[Listener] = (),
    realtime: bool = False,
    interrupt: str = "stop",
    result: LoopResult | None = None,
) -> LoopResult:
    """Run `controller` on `robot` until `duration` (robot time), the task's verdict or the controller's end.
    `result` (a fresh LoopResult) is filled in as the loop runs, so a caller still sees how far it got when
    a robot failure ends the loop with an exception."""
    if interrupt not in ("stop", "estop"):
        raise ValueError(f"interrupt must be 'stop' or 'estop', got {interrupt!r}")
    period = 1.0 / hz
    result = LoopResult() if result is None else result
    controller.start(robot)
    began = rhythm = robot.now()
    wall_began = time.monotonic()
    try:
        while True:
            if duration is not None and robot.now() - began >= duration - 1e-9:
                result.stop = "duration"
                break
            if task_done(robot):
                result.stop = "verdict"
                break
            work_began = time.perf_counter()
            index = result.steps
            wanted = controller.wants_observation(index) or any(l.wants_observation(index) for l in listeners)
            frames = controller.wants_frames(index) or any(l.wants_frames(index) for l in listeners)
            now = robot.now()
            observation = robot.observe(frames=frames) if wanted else None
            decision = controller.act(index, now, observation)
            if decision is None:
                result.stop = "controller"
                break
            robot.command(decision.action)
            result.step_ms.append((time.perf_counter() - work_began) * 1000)
            step = Step(index, now - began, observation, decision)
            for listener in listeners:
                listener.on_step(robot, step)
            result.steps += 1
            due = rhythm + result.steps * period
            late = robot.now() - due
            if late > 0:
                result.overruns += 1
                rhythm += late  # resume the rhythm from now: no burst of late steps
                due += late
            robot.wait_until(due)
            if realtime:
                time.sleep(max(0.0, wall_began + (due - began) - time.monotonic()))
    except KeyboardInterrupt:
        estop = getattr(robot, "estop", None) if interrupt == "estop" else None
        (estop or robot.stop)()
        result.stop = "interrupted"
    finally:
        result.duration_s = robot.now() - began
        for listener in listeners:
            listener.on_end(robot, result)
    return result


class Progress(Listener):
    """A progress bar of control steps; `postfix()` (if given) is shown beside it."""

    def __init__(self, desc: str, *, hz: float = CONTROL_HZ, duration: float | None = None, postfix=None,
                 enabled: bool = True):
        total = None if duration is None else round(duration * hz)
        self.bar = progress_bar(desc=desc, total=total, unit="step", enabled=enabled)
        self.postfix = postfix

    def on_step(self, robot: Robot, step: Step) -> None:
        if self.postfix is not None:  # before the count: a log line shows the numbers of its own step
            self.bar.set_postfix_str(self.postfix(), refresh=False)
        self.bar.update()

    def on_end(self, robot: Robot, result: LoopResult) -> None:
        self.bar.close()
