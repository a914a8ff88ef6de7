"""Simulator speed (and the scripted expert's success), each figure against a baseline from this run.

    python bench/sim_speed.py [--seeds 20] [--quick]

Figures (CPU seconds: the machines are shared, so wall time is printed too):
- physics: steps per CPU second over a whole expert `course` episode without rendering, against the
  same robot growing on an empty floor (contact and joints are what the course adds);
- render: ms for 19 views at 96x96 with the GL path and the numpy path (ratio numpy / GL), on the
  course as the expert left it at 60 s (most cameras out);
- episode: one full expert `course` episode with 19-view rendering at 96x96 and 15 Hz, against the
  goal of 60 s and against the same episode without rendering;
- expert success over `--seeds` course and reach seeds, and the open-loop replay of seed 0's expert
  actions over the same seeds (expected low: the paper's replay baseline scored 0%).
The last line printed is one JSON object with every figure.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from panovine.app import loop
from panovine.app.controllers import ExpertDriver
from panovine.app.rollouts import replay, run_expert
from panovine.robot import LEARNING_IMAGE_SIZE, RateAction
from panovine.sim.robot import SimRobot

GOAL_EPISODE_S = 60.0


def timed(fn):
    cpu, wall = time.process_time(), time.perf_counter()
    value = fn()
    return value, time.process_time() - cpu, time.perf_counter() - wall


def physics_speed(seed: int) -> dict:
    robot = SimRobot("course", seed=seed, render=False)
    result, cpu, _ = timed(lambda: run_expert(robot))
    substeps = result.status.t * robot.config.physics_hz
    floor = SimRobot("reach", seed=seed, render=False)  # open floor: the target is off to the side
    floor.command(RateAction(growth_velocity=0.08))
    _, floor_cpu, _ = timed(lambda: floor.wait_until(20.0))
    floor_rate = 20.0 * floor.config.physics_hz / floor_cpu
    return {
        "physics_steps_per_s": substeps / cpu,
        "physics_floor_steps_per_s": floor_rate,
        "physics_course_vs_floor": (substeps / cpu) / floor_rate,
        "physics_realtime_factor": result.status.t / cpu,
    }


def render_speed(seed: int, repeats: int) -> dict:
    figures = {}
    for backend in ("gl", "numpy"):
        robot = SimRobot("course", seed=seed, image_size=LEARNING_IMAGE_SIZE, render_backend=backend)
        loop.run(robot, ExpertDriver(), duration=60.0)  # frames are only rendered when asked for: physics only
        robot.render()  # warm up: context, shaders, buffers
        times = []
        for _ in range(repeats):
            start = time.perf_counter()
            robot.render()
            times.append(time.perf_counter() - start)
        figures[f"render_{robot.render_backend}_ms"] = 1e3 * float(np.median(times))
        robot.close()
    if "render_gl_ms" in figures and "render_numpy_ms" in figures:
        figures["render_numpy_vs_gl"] = figures["render_numpy_ms"] / figures["render_gl_ms"]
    return figures


def episode_speed(seed: int) -> dict:
    rendered = SimRobot("course", seed=seed, image_size=LEARNING_IMAGE_SIZE, render_backend="auto")
    frames = []
    result, cpu, wall = timed(lambda: run_expert(rendered, on_step=lambda obs, action: frames.append(obs.frames.shape)))
    plain, plain_cpu, _ = timed(lambda: run_expert(SimRobot("course", seed=seed, render=False)))
    return {
        "episode_cpu_s": cpu,
        "episode_wall_s": wall,
        "episode_sim_s": result.status.t,
        "episode_steps": result.steps,
        "episode_success": bool(result.status.success),
        "episode_renderer": rendered.render_backend,
        "episode_vs_goal": cpu / GOAL_EPISODE_S,
        "episode_vs_unrendered": cpu / plain_cpu,
    }


def success_rates(seeds: int) -> dict:
    figures = {}
    for task in ("course", "reach"):
        results = [run_expert(SimRobot(task, seed=s, render=False)) for s in range(seeds)]
        figures[f"expert_{task}_success"] = sum(r.status.success for r in results) / seeds
        failures = [r.status.failure for r in results if not r.status.success]
        figures[f"expert_{task}_failures"] = {f: failures.count(f) for f in sorted(set(failures))}
        source = results[0]
        replays = [replay(SimRobot(task, seed=s, render=False), source.actions) for s in range(1, seeds + 1)]
        figures[f"replay_{task}_success"] = sum(r.status.success for r in replays) / seeds
        failures = [r.status.failure for r in replays if not r.status.success]
        figures[f"replay_{task}_failures"] = {f: failures.count(f) for f in sorted(set(failures))}
    figures["success_seeds"] = seeds
    return figures


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seeds", type=int, default=20, help="seeds for the success figures (default 20)")
    parser.add_argument("--quick", action="store_true", help="smoke run: 2 seeds, few render repeats")
    args = parser.parse_args()
    seeds = 2 if args.quick else args.seeds
    figures = {}
    figures.update(physics_speed(seed=3))
    print(f"physics: {figures['physics_steps_per_s']:.0f} steps/s on the course "
          f"({figures['physics_course_vs_floor']:.2f}x the empty floor), {figures['physics_realtime_factor']:.1f}x real time")
    figures.update(render_speed(seed=3, repeats=5 if args.quick else 30))
    print("render 19 views 96x96: " + ", ".join(f"{k}={v:.1f}" for k, v in figures.items() if k.startswith("render")))
    figures.update(episode_speed(seed=3))
    print(f"course episode with rendering: {figures['episode_cpu_s']:.1f} s CPU ({figures['episode_wall_s']:.1f} s wall) "
          f"for {figures['episode_sim_s']:.1f} s simulated, {figures['episode_vs_goal']:.2f} of the 60 s goal")
    figures.update(success_rates(seeds))
    print(f"expert success: course {figures['expert_course_success']:.0%}, reach {figures['expert_reach_success']:.0%}; "
          f"replay: course {figures['replay_course_success']:.0%}, reach {figures['replay_reach_success']:.0%} over {seeds} seeds")
    print(json.dumps({k: (round(v, 4) if isinstance(v, float) else v) for k, v in figures.items()}))


if __name__ == "__main__":
    main()
