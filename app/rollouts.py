"""Whole episodes on the in-process simulator, run by the one control loop: the scripted expert in closed
loop (optionally handing every step to a recorder), a policy's episode that the expert takes over
halfway (correction data), and the open-loop replay of a recorded action sequence in another episode (the
paper's replay baseline). Used by `panovine sim`, the benchmark and the tests.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from panovine.app import loop
from panovine.app.controllers import REPLAY_GRACE_S, ActionReplay, ChunkFollower, ExpertDriver, Takeover
from panovine.robot import CONTROL_HZ, Observation, PositionAction
from panovine.sim.robot import SimRobot
from panovine.sim.task import TaskStatus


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


class _Actions(loop.Listener):
    """Keeps every commanded position action; hands (observation, action) to `on_step` if given, for the
    steps that `recording()` (default: all) says are recorded."""

    def __init__(self, on_step: Callable[[Observation, PositionAction], None] | None, recording: Callable[[], bool] = lambda: True):
        self.on_step_callback = on_step
        self.recording = recording
        self.vectors: list[np.ndarray] = []

    def wants_observation(self, step: int) -> bool:
        return self.on_step_callback is not None and self.recording()

    def on_step(self, robot, step: loop.Step) -> None:
        if not self.recording():
            return
        if self.on_step_callback is not None:
            self.on_step_callback(step.observation, step.decision.action)
        self.vectors.append(step.decision.action.vector())


def run_expert(
    robot: SimRobot,
    on_step: Callable[[Observation, PositionAction], None] | None = None,
    control_hz: float = CONTROL_HZ,
    listeners: Sequence[loop.Listener] = (),
) -> EpisodeResult:
    """Drive `robot` with the scripted expert until the task ends. With `on_step`, every control step
    observes the robot (frames rendered if the robot renders) and hands (observation, action) over.
    `listeners` see every step too (a viewer)."""
    actions = _Actions(on_step)
    start = time.perf_counter()
    loop.run(robot, ExpertDriver(), hz=control_hz, listeners=[actions, *listeners])
    return _result(robot, np.array(actions.vectors, np.float32).reshape(-1, 7), time.perf_counter() - start)


def run_takeover(
    robot: SimRobot,
    controller,
    at_s: float,
    on_step: Callable[[Observation, PositionAction], None] | None = None,
    control_hz: float = CONTROL_HZ,
    listeners: Sequence[loop.Listener] = (),
) -> EpisodeResult:
    """The chunk `controller` (a trained policy) drives `robot` for `at_s` seconds, then the scripted expert
    takes over and ends the episode. Only the expert's steps are handed to `on_step` and kept in the
    result's actions: none when the task ended before the handover. `listeners` see every step."""
    takeover = Takeover(ChunkFollower(controller, control_hz), at_s, control_hz)
    actions = _Actions(on_step, recording=lambda: takeover.taken)
    start = time.perf_counter()
    loop.run(robot, takeover, hz=control_hz, listeners=[actions, *listeners])
    return _result(robot, np.array(actions.vectors, np.float32).reshape(-1, 7), time.perf_counter() - start)


def replay(robot: SimRobot, actions: np.ndarray, control_hz: float = CONTROL_HZ, grace: float = REPLAY_GRACE_S) -> EpisodeResult:
    """Send a recorded action sequence open loop, one per control step, then hold the last one for
    `grace` seconds. An episode still running then has fallen short of its goal (failure
    "fell_short"): the recorded growth was not enough here, e.g. because the base buckled more."""
    start = time.perf_counter()
    loop.run(robot, ActionReplay(actions, control_hz, grace), hz=control_hz)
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
