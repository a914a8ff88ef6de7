"""Success and failure of a task, judged from the world state after every physics step.

Failure reasons every scene has: `stuck` (the tip stalled with material waiting behind it for the
scene's `stuck_seconds`), `timeout` (the scene's time limit), `exhausted` (the whole body is deployed).
Scenes add their own (e.g. `wrong_branch`, `fell`, `collision`, `missed`). The first verdict stands.
"""

from __future__ import annotations

from dataclasses import dataclass

from panovine.sim.physics import VinePhysics
from panovine.sim.scenes import Condition, Region, SceneInstance


@dataclass(frozen=True)
class TaskStatus:
    done: bool
    success: bool
    failure: str | None  # None unless done without success
    t: float  # s, when the verdict was reached (or now, while running)

    def __str__(self) -> str:
        if not self.done:
            return f"running ({self.t:.1f} s)"
        return f"success at {self.t:.1f} s" if self.success else f"failed: {self.failure} at {self.t:.1f} s"


def _holds(condition: Condition, region: Region | None, physics: VinePhysics) -> bool:
    if condition.knocked is not None:
        return any(o.knocked_over for o in physics.objects if o.role == condition.knocked)
    return region is not None and region.contains(physics.tip())


def judge(scene: SceneInstance, physics: VinePhysics) -> TaskStatus:
    t = physics.t
    if _holds(scene.success, scene.success_region, physics):
        return TaskStatus(True, True, None, t)
    for reason, condition, region in scene.failures:
        if _holds(condition, region, physics):
            return TaskStatus(True, False, reason, t)
    if physics.stall_time >= scene.spec.stuck_seconds:
        return TaskStatus(True, False, "stuck", t)
    if physics.length >= physics.model.body_length - 1e-6:
        return TaskStatus(True, False, "exhausted", t)
    if t >= scene.spec.time_limit:
        return TaskStatus(True, False, "timeout", t)
    return TaskStatus(False, False, None, t)
