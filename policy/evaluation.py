"""What closed-loop evaluation runs and what it reports: the methods as chunk controllers, and the
outcome of rollouts (success rate, failure reasons). The rollouts themselves run in the app ring
(`panovine.app.evaluation`), on the control loop that deployment uses too: once per policy tick (5 Hz)
the controller gets a fresh observation and may return a new action chunk, whose targets are followed
at the recording rate (15 Hz) until the next one. Methods:

- `PolicyController`: a trained checkpoint through `PolicyRunner`, predicting every `execute_steps`
  ticks (by default the checkpoint's `model.execute_steps`: the whole chunk unless set). The paper's
  other baselines are training flags of the same policy: no rebalancing (`data.rebalance_ratio=null`)
  and single camera (`data.cameras=[0]`), so they evaluate here unchanged.
- `ReplayController`: open-loop replay of one recorded demonstration's absolute action trajectory,
  blind to the observations (the paper's trajectory-replay baseline).

"""

from __future__ import annotations

import collections
import dataclasses
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from panovine.episodes import EpisodeStore
from panovine.robot import Observation

from .config import DataConfig
from .model import PolicyError
from .runner import ActionChunk, PolicyRunner


class PolicyController:
    """A checkpoint in closed loop. `black_frames` blanks every view before the policy sees it (the
    diagnosis row: a policy that scores the same blind has not learned to see). The privileged policy
    gets the episode's scene vector from the simulator; no other policy is ever given it."""

    observes = True

    def __init__(self, runner: PolicyRunner, execute_steps: int | None = None, black_frames: bool = False):
        if execute_steps is None:
            execute_steps = runner.info.config.model.steps_executed  # as the checkpoint's config says
        if not 1 <= execute_steps <= runner.policy.action_horizon:
            raise PolicyError(f"execute_steps must be in 1..{runner.policy.action_horizon}, got {execute_steps}")
        self.runner = runner
        self.execute_steps = execute_steps
        self.black_frames = black_frames
        self.period = runner.period
        self._tick = 0
        self._scene_vector: np.ndarray | None = None

    def reset(self, robot) -> None:
        self.runner.reset(clock=robot.now, episode=getattr(robot, "seed", None))  # a real robot has no episode seed
        self._tick = 0
        self._scene_vector = robot.scene_vector() if self.runner.needs_scene_vector else None

    def _frames_read(self) -> bool:
        """Whether a prediction will read the coming tick's frames."""
        return self.runner.frames_read_at(-self._tick % self.execute_steps)

    def wants_frames(self) -> bool:
        """Whether the coming tick needs the robot's views: those a prediction reads, none when blind."""
        return self._frames_read() and not self.black_frames

    def tick(self, obs: Observation, now: float) -> ActionChunk | None:
        predict = self._tick % self.execute_steps == 0
        keep_frames = self._frames_read()
        self._tick += 1
        if self.black_frames:
            obs = dataclasses.replace(obs, frames=np.zeros_like(obs.frames))
        return self.runner.step(obs, predict=predict, scene_vector=self._scene_vector, keep_frames=keep_frames)

    @property
    def latencies_ms(self) -> list[float]:
        return self.runner.latencies_ms


class ReplayController:
    """Replays the recorded actions of one demonstration at their recorded rate, from the rollout's start."""

    observes = False

    def wants_frames(self) -> bool:
        return False

    def __init__(self, actions: np.ndarray, control_hz: float, period: float):
        self.actions = np.asarray(actions, np.float32)
        self.control_hz = control_hz
        self.period = period
        self.latencies_ms: list[float] = []
        self._started = False

    @classmethod
    def from_store(cls, path: str | Path, episode: int | None, task: str,
                   frame_stride: int = DataConfig.frame_stride) -> "ReplayController":
        """Episode `episode` of the store, or its first successful episode of `task`; it ticks at the policy
        rate (`frame_stride` recorded frames, the training's default), as a policy would."""
        store = EpisodeStore(path)
        if episode is None:
            candidates = [i for i, e in enumerate(store.episodes) if e.success and e.task == task]
            if not candidates:
                raise PolicyError(f"{path}: no successful {task!r} episode to replay (pass --replay-episode)")
            episode = candidates[0]
        if not 0 <= episode < store.num_episodes:
            raise PolicyError(f"{path}: no episode {episode} (the store has {store.num_episodes})")
        info = store.episodes[episode]
        actions = store.lowdim("action")[info.start : info.end]
        return cls(actions, store.meta.control_hz, frame_stride / store.meta.control_hz)

    def reset(self, robot) -> None:
        self._started = False

    def tick(self, obs: Observation | None, now: float) -> ActionChunk | None:
        if self._started:
            return None
        self._started = True
        return ActionChunk(now + np.arange(len(self.actions)) / self.control_hz, self.actions)


@dataclass(frozen=True)
class Rollout:
    task: str
    seed: int
    success: bool
    failure: str | None
    duration_s: float  # simulated time until the verdict
    ticks: int  # policy ticks (observations)
    latency_ms_mean: float | None
    latency_ms_max: float | None
    video: str | None
    layout: dict[str, str] = field(default_factory=dict)  # the scene's options in this rollout
    tip_end: tuple[float, float, float] | None = None  # m, world: where the tip was at the verdict


@dataclass(frozen=True)
class EvalReport:
    method: str
    task: str
    rollouts: list[Rollout]

    @property
    def successes(self) -> int:
        return sum(r.success for r in self.rollouts)

    @property
    def success_rate(self) -> float:
        return self.successes / len(self.rollouts) if self.rollouts else 0.0

    @property
    def failures(self) -> dict[str, int]:
        return dict(collections.Counter(r.failure for r in self.rollouts if not r.success).most_common())

    def to_json(self) -> dict:
        return {
            "method": self.method,
            "task": self.task,
            "rollouts": len(self.rollouts),
            "successes": self.successes,
            "success_rate": self.success_rate,
            "failures": self.failures,
            "per_rollout": [asdict(r) for r in self.rollouts],
        }
