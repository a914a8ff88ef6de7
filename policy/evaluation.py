"""Closed-loop evaluation in the simulator: rollouts on fixed seeds, success rate, failure reasons, video.

One loop serves every method. It commands the robot at the recording rate (15 Hz) and, once per policy
tick (5 Hz), gives the controller a fresh observation; the controller may return a new action chunk,
whose targets the loop follows (interpolated between chunk points) until the next one. Methods:

- `PolicyController`: a trained checkpoint through `PolicyRunner`, predicting every `execute_steps`
  ticks. The paper's other baselines are training flags of the same policy: no rebalancing
  (`data.rebalance_ratio=null`) and single camera (`data.cameras=[0]`), so they evaluate here unchanged.
- `ReplayController`: open-loop replay of one recorded demonstration's absolute action trajectory,
  blind to the observations (the paper's trajectory-replay baseline).

Rollouts use `SimRobot(..., demonstration=False)`, so held-out scene options (the reach task's unseen
object) appear. This module is the only part of the policy package that imports the simulator.
"""

from __future__ import annotations

import collections
import dataclasses
from dataclasses import asdict, dataclass
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from panovine.episodes import EpisodeStore
from panovine.montage import view_grid
from panovine.robot import Observation

from .model import PolicyError
from .runner import ActionChunk, PolicyRunner


class PolicyController:
    """A checkpoint in closed loop. `black_frames` blanks every view before the policy sees it (the
    diagnosis row: a policy that scores the same blind has not learned to see). The privileged policy
    gets the episode's scene vector from the simulator; no other policy is ever given it."""

    observes = True

    def __init__(self, runner: PolicyRunner, execute_steps: int = 4, black_frames: bool = False):
        if not 1 <= execute_steps <= runner.policy.action_horizon:
            raise PolicyError(f"execute_steps must be in 1..{runner.policy.action_horizon}, got {execute_steps}")
        self.runner = runner
        self.execute_steps = execute_steps
        self.black_frames = black_frames
        self.period = runner.period
        self._tick = 0
        self._scene_vector: np.ndarray | None = None

    def reset(self, robot) -> None:
        self.runner.reset(clock=robot.now)
        self._tick = 0
        self._scene_vector = robot.scene_vector() if self.runner.needs_scene_vector else None

    def tick(self, obs: Observation, now: float) -> ActionChunk | None:
        predict = self._tick % self.execute_steps == 0
        self._tick += 1
        if self.black_frames:
            obs = dataclasses.replace(obs, frames=np.zeros_like(obs.frames))
        return self.runner.step(obs, predict=predict, scene_vector=self._scene_vector)

    @property
    def latencies_ms(self) -> list[float]:
        return self.runner.latencies_ms


class ReplayController:
    """Replays the recorded actions of one demonstration at their recorded rate, from the rollout's start."""

    observes = False

    def __init__(self, actions: np.ndarray, control_hz: float, period: float):
        self.actions = np.asarray(actions, np.float32)
        self.control_hz = control_hz
        self.period = period
        self.latencies_ms: list[float] = []
        self._started = False

    @classmethod
    def from_store(cls, path: str | Path, episode: int | None, task: str, frame_stride: int = 3) -> "ReplayController":
        """Episode `episode` of the store, or its first successful episode of `task`."""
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


class _Video:
    """The 19-view grid at every policy tick, with the time and verdict in a strip below it."""

    MIN_TILE_WIDTH = 128  # small learning views are enlarged so that people can see them

    def __init__(self, path: Path, fps: float):
        self.path = path
        self.fps = fps
        self._writer = None

    def add(self, obs: Observation, text: str) -> None:
        frames = obs.frames
        scale = int(np.ceil(self.MIN_TILE_WIDTH / frames.shape[2]))
        if scale > 1:
            frames = frames.repeat(scale, axis=1).repeat(scale, axis=2)
        grid = view_grid(frames)
        strip = np.zeros((28, grid.shape[1], 3), np.uint8)
        cv2.putText(strip, text, (8, 19), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (255, 255, 255), 1, cv2.LINE_AA)
        grid = np.concatenate([grid, strip], axis=0)
        if self._writer is None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._writer = cv2.VideoWriter(str(self.path), cv2.VideoWriter_fourcc(*"mp4v"), self.fps, (grid.shape[1], grid.shape[0]))
        self._writer.write(cv2.cvtColor(grid, cv2.COLOR_RGB2BGR))

    def close(self) -> None:
        if self._writer is not None:
            self._writer.release()


def rollout(robot, controller, control_hz: float, video: Path | None = None) -> Rollout:
    """Run one episode on `robot` (a SimRobot) until the task judges it; returns the outcome."""
    controller.reset(robot)
    first_latency = len(controller.latencies_ms)
    recorder = _Video(video, 1.0 / controller.period) if video is not None else None
    observe = controller.observes or recorder is not None
    start = robot.now()
    next_tick, ticks, chunk = start, 0, None
    step = 0
    try:
        while not robot.task_status().done:
            now = robot.now()
            if now >= next_tick - 1e-9:
                obs = robot.observe() if observe else None
                fresh = controller.tick(obs, now)
                chunk = fresh if fresh is not None and len(fresh) else chunk
                ticks += 1
                next_tick = start + ticks * controller.period
                if recorder is not None:
                    recorder.add(obs, f"t={now - start:5.1f}s")
            if chunk is None:
                raise PolicyError("the controller gave no actions at its first tick")
            robot.command(chunk.action_at(now))
            step += 1
            robot.wait_until(start + step / control_hz)
        status = robot.task_status()
        if recorder is not None:
            verdict = "SUCCESS" if status.success else f"FAILED: {status.failure}"
            recorder.add(robot.observe(), f"t={robot.now() - start:5.1f}s {verdict}")
    finally:
        if recorder is not None:
            recorder.close()
    latencies = controller.latencies_ms[first_latency:]
    return Rollout(
        task=robot.task,
        seed=robot.seed,
        success=bool(status.success),
        failure=status.failure,
        duration_s=round(status.t - start, 3),
        ticks=ticks,
        latency_ms_mean=round(float(np.mean(latencies)), 2) if latencies else None,
        latency_ms_max=round(float(np.max(latencies)), 2) if latencies else None,
        video=str(video) if video is not None else None,
    )


def evaluate(
    controller,
    method: str,
    task: str,
    seeds: list[int],
    image_size: tuple[int, int],
    control_hz: float = 15.0,
    video_dir: Path | None = None,
    render_backend: str = "auto",
    progress: bool = True,
    held_out: bool = True,
    picks: dict[str, str] | None = None,
    cycle_layouts: bool = False,
) -> EvalReport:
    """Roll `controller` out once per seed on `task`. `held_out`: the scene's held-out options may be
    drawn (False: only what demonstrations see); `picks` forces options; `cycle_layouts` gives seed S
    layout number S of the scene's cycle (`sim.scenes.cycled_picks`), so that any 5 consecutive seeds
    of reach cover its 5 placements."""
    from panovine.sim.robot import SimRobot
    from panovine.sim.scenes import SceneSpec, cycled_picks

    spec = SceneSpec.load(task) if cycle_layouts else None
    rollouts = []
    bar = tqdm(seeds, desc=f"{method} on {task}", unit="rollout", disable=not progress, dynamic_ncols=True)
    for seed in bar:
        video = None if video_dir is None else Path(video_dir) / f"{method}_{task}_seed{seed}.mp4"
        render = controller.observes or video is not None
        layout = {**(cycled_picks(spec, seed, demonstration=not held_out) if spec is not None else {}), **(picks or {})}
        with SimRobot(task=task, seed=seed, image_size=image_size, render=render, render_backend=render_backend,
                      demonstration=not held_out, picks=layout or None) as robot:
            rollouts.append(rollout(robot, controller, control_hz, video))
        bar.set_postfix(success=f"{sum(r.success for r in rollouts)}/{len(rollouts)}")
    return EvalReport(method, task, rollouts)
