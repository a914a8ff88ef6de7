"""Closed-loop evaluation in the simulator: rollouts on fixed seeds, on the control loop, with video.

Rollouts use the simulated robot with `demonstration=False`, so held-out scene options (the reach task's
unseen object) appear. Every method is a chunk controller of `panovine.policy.evaluation`, followed by
`ChunkFollower`. The robot renders only the ticks whose frames a prediction reads (none for a replay, the
camera-free bounds or black frames; one tick in 8 following whole chunks), unless a video or a viewer is
asked for.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from panovine.app import loop
from panovine.app.controllers import ChunkFollower
from panovine.app.robots import RobotSpec, build_robot
from panovine.montage import view_grid
from panovine.outputs import Staging
from panovine.policy.evaluation import EvalReport, Rollout
from panovine.progress import progress_bar
from panovine.robot import CONTROL_HZ, Robot


class _Video(loop.Listener):
    """The 19-view grid at every policy tick, with the time and verdict in a strip below it; written under
    a temporary name and renamed when the rollout ended (a failed or interrupted one leaves no video)."""

    MIN_TILE_WIDTH = 128  # small learning views are enlarged so that people can see them

    def __init__(self, path: Path, follower: ChunkFollower, fps: float):
        self.path = path
        self.follower = follower
        self.fps = fps
        self._writer = None
        self._staging: Staging | None = None

    def wants_observation(self, step: int) -> bool:
        return self.follower.is_tick(step)

    def on_step(self, robot: Robot, step: loop.Step) -> None:
        if step.observation is not None:
            self.add(step.observation, f"t={step.t:5.1f}s")

    def on_end(self, robot: Robot, result: loop.LoopResult) -> None:
        complete = False
        try:
            if result.stop == "verdict":  # the last frame shows how it ended
                status = robot.task_status()
                verdict = "SUCCESS" if status.success else f"FAILED: {status.failure}"
                self.add(robot.observe(), f"t={result.duration_s:5.1f}s {verdict}")
            complete = result.stop in ("verdict", "duration", "controller")  # not interrupted, no exception
        finally:
            self.close(complete)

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
            self._staging = Staging(self.path)
            self._writer = cv2.VideoWriter(str(self._staging.partial), cv2.VideoWriter_fourcc(*"mp4v"), self.fps,
                                           (grid.shape[1], grid.shape[0]))
        self._writer.write(cv2.cvtColor(grid, cv2.COLOR_RGB2BGR))

    def close(self, complete: bool = True) -> None:
        if self._writer is not None:
            self._writer.release()
            self._writer = None
        if self._staging is not None:
            staging, self._staging = self._staging, None
            if complete:
                staging.commit()
            else:
                staging.discard()


def rollout(robot, controller, control_hz: float = CONTROL_HZ, video: Path | None = None, listeners=()) -> Rollout:
    """Run one episode on `robot` (a simulated robot) until the task judges it; returns the outcome.
    `listeners` see every step too (a viewer)."""
    first_latency = len(controller.latencies_ms)
    follower = ChunkFollower(controller, control_hz)
    listeners = list(listeners) + ([] if video is None else [_Video(video, follower, 1.0 / controller.period)])
    start = robot.now()
    loop.run(robot, follower, hz=control_hz, listeners=listeners)
    status = robot.task_status()
    latencies = controller.latencies_ms[first_latency:]
    return Rollout(
        task=robot.task,
        seed=robot.seed,
        success=bool(status.success),
        failure=status.failure,
        duration_s=round(status.t - start, 3),
        ticks=follower.ticks,
        latency_ms_mean=round(float(np.mean(latencies)), 2) if latencies else None,
        latency_ms_max=round(float(np.max(latencies)), 2) if latencies else None,
        video=str(video) if video is not None else None,
        layout=dict(robot.scene.picks),
        tip_end=tuple(round(float(x), 3) for x in robot.physics.tip()),
    )


def evaluate(
    controller,
    method: str,
    task: str,
    seeds: list[int],
    image_size: tuple[int, int],
    control_hz: float = CONTROL_HZ,
    video_dir: Path | None = None,
    render_backend: str = "auto",
    progress: bool = True,
    listeners=(),
    held_out: bool = True,
    picks: dict[str, str] | None = None,
    cycle_layouts: bool = False,
) -> EvalReport:
    """Roll `controller` out once per seed on `task`; `listeners` see every step of every rollout (a
    viewer). `held_out`: the scene's held-out options may be drawn (False: only what demonstrations see);
    `picks` forces options; `cycle_layouts` gives seed S layout number S of the scene's cycle
    (`sim.scenes.cycled_picks`), so that any 5 consecutive seeds of reach cover its 5 placements."""
    from panovine.sim.scenes import SceneSpec, cycled_picks

    scene = SceneSpec.load(task) if cycle_layouts else None
    rollouts = []
    bar = progress_bar(seeds, desc=f"{method} on {task}", unit="rollout", enabled=progress)
    for seed in bar:
        video = None if video_dir is None else Path(video_dir) / f"{method}_{task}_seed{seed}.mp4"
        layout = {**(cycled_picks(scene, seed, demonstration=not held_out) if scene is not None else {}), **(picks or {})}
        spec = RobotSpec("sim", None, task=task, seed=seed, image_size=image_size, render_backend=render_backend,
                         demonstration=not held_out, picks=layout)
        with build_robot(spec) as robot:
            rollouts.append(rollout(robot, controller, control_hz, video, listeners))
        bar.set_postfix(success=f"{sum(r.success for r in rollouts)}/{len(rollouts)}")
    return EvalReport(method, task, rollouts)
