"""The one control loop: fixed rate on the robot's clock, no burst after an overrun, observations only when
wanted, the stop reasons, and Ctrl-C stopping or e-stopping the robot. On the in-process simulator and
on a robot whose clock a test moves by hand (to make steps late on purpose)."""

from __future__ import annotations

import numpy as np
import pytest

from panovine.app import loop
from panovine.app.controllers import ActionReplay, ExpertDriver
from panovine.robot import CONTROL_HZ, Observation, PositionAction, Proprio, Robot, RobotStatus
from panovine.sim.robot import SimRobot
from panovine.sim.scenes import write_scene_with_time_limit


@pytest.fixture(scope="module")
def short_course(tmp_path_factory):
    return str(write_scene_with_time_limit("course", 2, tmp_path_factory.mktemp("scene")))


class HandClockRobot(Robot):
    """A robot whose clock moves only in wait_until, and by `work_s[step]` extra during a command."""

    camera_names = ("cam",)
    image_size = (8, 8)

    def __init__(self, work_s: dict[int, float] | None = None, interrupt_at: int | None = None):
        self.t = 100.0
        self.work_s = work_s or {}
        self.interrupt_at = interrupt_at
        self.commands: list[tuple[float, PositionAction]] = []
        self.waits: list[float] = []
        self.observations = 0
        self.framed: list[bool] = []  # per observation: whether its frames were asked for
        self.stopped = self.estopped = False

    def now(self) -> float:
        return self.t

    def wait_until(self, t: float) -> None:
        self.waits.append(t)
        if len(self.waits) == self.interrupt_at:
            raise KeyboardInterrupt
        self.t = max(self.t, t)

    def observe(self, frames: bool = True) -> Observation:
        self.observations += 1
        self.framed.append(frames)
        proprio = Proprio(np.zeros(6, np.float32), 0.0, np.zeros(12, np.int32), np.zeros((6, 4), np.float32))
        return Observation(self.t, np.zeros((1, 8, 8, 3), np.uint8), np.ones(1, bool), proprio)

    def command(self, action) -> None:
        self.commands.append((self.t, action))
        self.t += self.work_s.get(len(self.commands) - 1, 0.0)

    def set_pressure(self, kpa: float) -> None:
        pass

    def status(self) -> RobotStatus:
        return RobotStatus(ok=True)

    def stop(self) -> None:
        self.stopped = True

    def estop(self) -> None:
        self.estopped = True


class Hold:
    """Commands the same target every step; observes every `every` steps, and reads the frames of every
    `frames_every` steps."""

    def __init__(self, every: int = 0, frames_every: int = 1):
        self.every = every
        self.frames_every = frames_every
        self.seen: list[int] = []

    def start(self, robot: Robot) -> None:
        self.started = True

    def wants_observation(self, step: int) -> bool:
        return bool(self.every) and step % self.every == 0

    def wants_frames(self, step: int) -> bool:
        return step % self.frames_every == 0

    def act(self, step, now, observation):
        if observation is not None:
            self.seen.append(step)
        return loop.Decision.position(PositionAction(1.0, np.zeros(6)))


def test_steps_are_due_at_a_fixed_rate_and_the_duration_ends_the_loop():
    robot = HandClockRobot()
    result = loop.run(robot, Hold(), duration=1.0)
    assert result.stop == "duration" and result.steps == CONTROL_HZ
    np.testing.assert_allclose([t for t, _ in robot.commands], 100.0 + np.arange(15) / CONTROL_HZ)
    assert result.overruns == 0 and result.duration_s == pytest.approx(1.0)


def test_a_late_step_is_an_overrun_and_the_rhythm_resumes_without_a_burst():
    robot = HandClockRobot(work_s={4: 0.2})  # step 4's command takes 0.2 s: three periods
    result = loop.run(robot, Hold(), duration=1.0)
    times = np.array([t for t, _ in robot.commands]) - 100.0
    gaps = np.diff(times)
    assert result.overruns == 1
    assert gaps[4] == pytest.approx(0.2)  # the next step starts when the late one is done...
    assert np.allclose(np.delete(gaps, 4), 1 / CONTROL_HZ)  # ...and every other gap is one period: no catching up
    assert result.steps < CONTROL_HZ


def test_only_the_steps_that_want_it_observe():
    robot = HandClockRobot()
    controller = Hold(every=3)
    loop.run(robot, controller, duration=1.0)
    assert controller.seen == [0, 3, 6, 9, 12] and robot.observations == 5


def test_frames_are_asked_for_only_where_the_controller_reads_them_or_a_listener_watches():
    class WatchStep(loop.Listener):
        def wants_observation(self, step: int) -> bool:
            return step == 4

    robot = HandClockRobot()
    controller = Hold(every=3, frames_every=2)
    loop.run(robot, controller, duration=1.0, listeners=[WatchStep()])
    assert controller.seen == [0, 3, 4, 6, 9, 12]  # step 4 for the listener, handed to the controller too
    assert robot.framed == [True, False, True, True, False, True]


@pytest.mark.parametrize("interrupt, stopped, estopped", [("stop", True, False), ("estop", False, True)])
def test_ctrl_c_stops_or_estops_the_robot_and_ends_the_loop(interrupt, stopped, estopped):
    robot = HandClockRobot(interrupt_at=6)
    ended = []

    class Watch(loop.Listener):
        def on_end(self, robot, result):
            ended.append(result.stop)

    result = loop.run(robot, Hold(), duration=10.0, interrupt=interrupt, listeners=[Watch()])
    assert result.interrupted and result.steps == 6 and ended == ["interrupted"]
    assert (robot.stopped, robot.estopped) == (stopped, estopped)


def test_the_simulated_task_verdict_ends_the_loop_before_another_command(short_course):
    robot = SimRobot(short_course, seed=0, render=False)
    commands = []

    class Count(loop.Listener):
        def on_step(self, robot, step):
            commands.append(step.t)

    result = loop.run(robot, ExpertDriver(), listeners=[Count()])
    assert result.stop == "verdict" and robot.task_status().failure == "timeout"
    assert len(commands) == result.steps and commands[-1] < robot.task_status().t


def test_a_finished_controller_ends_the_loop(short_course):
    robot = SimRobot(short_course, seed=0, render=False)
    actions = np.tile([[1.0, 0, 0, 0, 0, 0, 0]], (5, 1)).astype(np.float32)
    result = loop.run(robot, ActionReplay(actions, grace=0.2))
    assert result.stop == "controller" and result.steps == 5 + 3  # then held for 0.2 s (3 steps)
