"""Controllers for the control loop (`panovine.app.loop`) that wrap what lower layers decide:

- `ExpertDriver`: the simulator's scripted expert (it reads the simulator's true state, so the full-stack
  world pauses while it looks);
- `ChunkFollower`: a chunk controller of the policy layer (`PolicyController`: a trained policy;
  `ReplayController`: a recorded demonstration) ticked at its own period, whose timestamped targets are
  followed, interpolated, at the control rate in between;
- `ActionReplay`: a recorded action sequence sent open loop, one action per step, then held a while.
"""

from __future__ import annotations

import numpy as np

from panovine.app.loop import Decision
from panovine.app.robots import privileged
from panovine.robot import CONTROL_HZ, Observation, PositionAction, Robot

REPLAY_GRACE_S = 10.0  # s a replay holds its last action before it counts as having fallen short


class ExpertDriver:
    """The scripted expert at the controls of a simulated robot; with `resume`, it takes over an episode
    under way and goes on with its plan from where the body already is."""

    def __init__(self, resume: bool = False):
        self.resume = resume

    def start(self, robot: Robot) -> None:
        from panovine.sim.expert import ScriptedExpert

        self.robot = robot
        with privileged(robot):
            self.expert = ScriptedExpert(robot, resume=self.resume)

    def wants_observation(self, step: int) -> bool:
        return False  # the expert acts on the simulator's state

    def wants_frames(self, step: int) -> bool:
        return False

    def act(self, step: int, now: float, observation: Observation | None) -> Decision:
        with privileged(self.robot):
            return Decision.position(self.expert.act())


class ChunkFollower:
    """Ticks `controller` every `controller.period` (in whole control steps) with a fresh observation when
    it observes, and commands its latest chunk's target for the current time."""

    def __init__(self, controller, hz: float = CONTROL_HZ):
        self.controller = controller
        self.steps_per_tick = max(1, round(controller.period * hz))
        self.ticks = 0
        self.predictions = 0
        self.chunk = None

    def start(self, robot: Robot) -> None:
        self.controller.reset(robot)
        self.chunk = None

    def is_tick(self, step: int) -> bool:
        return step % self.steps_per_tick == 0

    def wants_observation(self, step: int) -> bool:
        return self.controller.observes and self.is_tick(step)

    def wants_frames(self, step: int) -> bool:
        return self.wants_observation(step) and self.controller.wants_frames()

    def act(self, step: int, now: float, observation: Observation | None) -> Decision:
        fresh = None
        if self.is_tick(step):
            fresh = self.controller.tick(observation, now)
            self.ticks += 1
            if fresh is not None:
                self.predictions += 1
                self.chunk = fresh if len(fresh) else self.chunk  # all stale: keep following the last one
        if self.chunk is None:
            from panovine.policy.model import PolicyError

            raise PolicyError("the controller gave no actions at its first tick")
        action = self.chunk.action_at(now)
        plan = fresh.actions if fresh is not None and len(fresh) else None
        return Decision(action, action, plan)


class ActionReplay:
    """One recorded action per step, open loop, then the last one held for `grace` seconds; done after that
    (an episode still running then has fallen short of its goal)."""

    def __init__(self, actions: np.ndarray, hz: float = CONTROL_HZ, grace: float = REPLAY_GRACE_S):
        self.actions = np.asarray(actions, np.float32)
        self.last_step = len(self.actions) + round(grace * hz)

    def start(self, robot: Robot) -> None:
        pass

    def wants_observation(self, step: int) -> bool:
        return False

    def wants_frames(self, step: int) -> bool:
        return False

    def act(self, step: int, now: float, observation: Observation | None) -> Decision | None:
        if step >= self.last_step:
            return None
        return Decision.position(PositionAction.from_vector(self.actions[min(step, len(self.actions) - 1)]))
