"""Whole episodes on the in-process simulator, run by the one control loop: the scripted expert in closed
loop (optionally handing every step to a recorder), a policy's episode that the expert takes over
halfway or, after the policy failed, from a moment before its failure (correction data), and the open-loop replay of a recorded action sequence in another episode (the
paper's replay baseline). Used by `panovine sim`, the benchmark and the tests.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from panovine.app import loop
from panovine.app.controllers import REPLAY_GRACE_S, ActionReplay, ChunkFollower, ExpertDriver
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
    """Keeps every commanded position action; hands (observation, action) to `on_step` if given."""

    def __init__(self, on_step: Callable[[Observation, PositionAction], None] | None):
        self.on_step_callback = on_step
        self.vectors: list[np.ndarray] = []

    def wants_observation(self, step: int) -> bool:
        return self.on_step_callback is not None

    def on_step(self, robot, step: loop.Step) -> None:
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
    takes over from the state the policy left (joints held where they are, its plan resumed where the body
    is) and ends the episode. Only the expert's steps are handed to `on_step` and kept in the result's
    actions: none when the task ended before the handover. `listeners` see every step."""
    _drive_policy(robot, controller, control_hz, listeners, duration=at_s)
    return _drive_expert(robot, on_step, control_hz, listeners)


def _drive_policy(robot: SimRobot, controller, control_hz: float, listeners: Sequence[loop.Listener],
                  duration: float | None = None, extra: Sequence[loop.Listener] = ()) -> None:
    """The policy's part of an episode. The robot renders only the ticks whose views the policy reads
    (none for a camera-free or privileged policy) or a listener (a viewer) shows: rendering 19 views is
    most of such a tick's time."""
    loop.run(robot, ChunkFollower(controller, control_hz), hz=control_hz, duration=duration,
             listeners=[*extra, *listeners])


def _drive_expert(robot: SimRobot, on_step, control_hz: float, listeners: Sequence[loop.Listener]) -> EpisodeResult:
    """The scripted expert takes over the episode where it is and drives it to its end."""
    actions = _Actions(on_step)
    began = time.perf_counter()
    if not robot.task_status().done:
        loop.run(robot, ExpertDriver(resume=True), hz=control_hz, listeners=[actions, *listeners])
    return _result(robot, np.array(actions.vectors, np.float32).reshape(-1, 7), time.perf_counter() - began)


@dataclass(frozen=True)
class RewindResult:
    """`run_rewind_takeover`: the policy's own verdict, and the expert's part (`None` when the policy
    succeeded: nothing to correct)."""

    policy_status: TaskStatus
    trouble_s: float | None = None  # when the policy's failure began (see run_rewind_takeover)
    handover_s: float | None = None
    expert: EpisodeResult | None = None


SNAPSHOT_EVERY_S = 0.5  # s between the moments a rewind can go back to
_NEAR_FINAL_LENGTH = 0.02  # m: growth this close to the length at the verdict counts as having stopped


class _Snapshots(loop.Listener):
    """Keeps a snapshot of the episode every SNAPSHOT_EVERY_S and the body length at each step."""

    def __init__(self):
        self.taken: list = []
        self.lengths: list[tuple[float, float]] = []

    def on_step(self, robot, step: loop.Step) -> None:
        now = robot.now()
        self.lengths.append((now, robot.physics.length))
        if not self.taken or now - self.taken[-1].t >= SNAPSHOT_EVERY_S - 1e-9:
            self.taken.append(robot.snapshot())

    def trouble(self, verdict: TaskStatus) -> float:
        """When the failure began: the verdict's time, or earlier the moment the body stopped growing
        (a policy that got stuck or hovered until the time ran out went wrong then, not at the end)."""
        final = self.lengths[-1][1] if self.lengths else 0.0
        stopped = next((t for t, length in self.lengths if length >= final - _NEAR_FINAL_LENGTH), verdict.t)
        return min(verdict.t, stopped)

    def before(self, t: float):
        """The latest snapshot at or before `t` (the first one if none is)."""
        return next((s for s in reversed(self.taken) if s.t <= t + 1e-9), self.taken[0])


def run_rewind_takeover(
    robot: SimRobot,
    controller,
    back_s: float,
    on_step: Callable[[Observation, PositionAction], None] | None = None,
    control_hz: float = CONTROL_HZ,
    listeners: Sequence[loop.Listener] = (),
) -> RewindResult:
    """The chunk `controller` (a trained policy) drives the whole episode. Where it fails, the episode goes
    back to `back_s` seconds before the failure began (the verdict, or the moment the body stopped
    growing), and the scripted expert takes over from that state to the end: correction data exactly
    where the policy goes wrong. Only the expert's steps reach `on_step` and the expert result.
    `listeners` see both parts (time goes back between them)."""
    snapshots = _Snapshots()
    _drive_policy(robot, controller, control_hz, listeners, extra=[snapshots])
    verdict = robot.task_status()
    if verdict.success or not snapshots.taken:
        return RewindResult(verdict)
    trouble = snapshots.trouble(verdict)
    start = snapshots.before(trouble - back_s)
    robot.restore(start)
    return RewindResult(verdict, trouble, start.t, _drive_expert(robot, on_step, control_hz, listeners))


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
