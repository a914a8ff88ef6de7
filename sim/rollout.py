"""Running whole episodes: the scripted expert in closed loop (optionally recording what the robot saw
and did), and the open-loop replay of a recorded action sequence in another episode (the paper's
replay baseline). Used by `panovine sim`, the benchmark and the tests.
"""

from __future__ import annotations

import itertools
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from panovine.robot import Observation, PositionAction
from panovine.sim.expert import ScriptedExpert
from panovine.sim.robot import SimRobot
from panovine.sim.task import TaskStatus

CONTROL_HZ = 15.0
REPLAY_GRACE_S = 10.0  # s a replay holds its last action before it counts as having fallen short


@dataclass(frozen=True)
class EpisodeResult:
    task: str
    seed: int
    status: TaskStatus
    actions: np.ndarray  # (N, 7) PositionAction vectors, one per control step
    wall_seconds: float
    picks: dict[str, str]
    buckles: int
    deployed_length: float

    @property
    def steps(self) -> int:
        return len(self.actions)


def run_expert(
    robot: SimRobot,
    on_step: Callable[[Observation, PositionAction], None] | None = None,
    control_hz: float = CONTROL_HZ,
) -> EpisodeResult:
    """Drive `robot` with the scripted expert until the task ends. With `on_step`, every control step
    observes the robot (frames rendered if the robot renders) and hands (observation, action) over."""
    expert = ScriptedExpert(robot)
    actions = []
    start = time.perf_counter()
    t = robot.now()
    while not robot.task_status().done:
        observation = robot.observe() if on_step is not None else None
        action = expert.act()
        if on_step is not None:
            on_step(observation, action)
        actions.append(action.vector())
        robot.command(action)
        t += 1.0 / control_hz
        robot.wait_until(t)
    return _result(robot, np.array(actions, np.float32).reshape(-1, 7), time.perf_counter() - start)


def replay(robot: SimRobot, actions: np.ndarray, control_hz: float = CONTROL_HZ, grace: float = REPLAY_GRACE_S) -> EpisodeResult:
    """Send a recorded action sequence open loop, one per control step, then hold the last one for
    `grace` seconds. An episode still running then has fallen short of its goal (failure
    "fell_short"): the recorded growth was not enough here, e.g. because the base buckled more."""
    start = time.perf_counter()
    t = robot.now()
    for i in itertools.count():
        if robot.task_status().done or i >= len(actions) + grace * control_hz:
            break
        robot.command(PositionAction.from_vector(actions[min(i, len(actions) - 1)]))
        t += 1.0 / control_hz
        robot.wait_until(t)
    status = robot.task_status()
    if not status.done:
        status = TaskStatus(True, False, "fell_short", robot.now())
    return _result(robot, np.asarray(actions, np.float32), time.perf_counter() - start, status)


def _result(robot: SimRobot, actions: np.ndarray, wall: float, status: TaskStatus | None = None) -> EpisodeResult:
    return EpisodeResult(
        task=robot.spec.name,
        seed=robot.seed,
        status=status or robot.task_status(),
        actions=actions,
        wall_seconds=wall,
        picks=dict(robot.scene.picks),
        buckles=robot.physics.buckles,
        deployed_length=robot.physics.length,
    )
