"""How the scripted expert turns: every `aim` of a scene's plan made standing still (`grow: 0`, the
baseline) against every aim made while growing (`grow: G`), on the same seeds.

    python bench/expert_turns.py [--task course] [--grow 0.3] [--seeds 6]

For each variant, the expert's success over the seeds and, per episode (15 Hz actions, no rendering):
its length, the time some joint target moves (turning), and how much of that the spool stands
(commanded length not rising) or grows.
The last line printed is one JSON object with every figure.
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

import numpy as np

from panovine.app.rollouts import run_expert
from panovine.robot import CONTROL_HZ
from panovine.sim.robot import SimRobot
from panovine.sim.scenes import write_scene_variant

MOVING_RAD = 1e-6  # a joint target that changed between two actions
GROWING_M = 1e-4  # a spool target that rose between two actions


def with_aims_growing(task: str, grow: float, directory: Path) -> Path:
    """A copy of scene `task` whose every aim turns while growing at `grow` of the cruise feed (0: standing)."""
    def change(spec: dict) -> None:
        for step in spec["expert"]["steps"]:
            if "aim" in step:
                step["aim"]["grow"] = grow
    return write_scene_variant(task, directory, f"grow{grow:g}", change)


def turning(task: str, seeds: range) -> dict:
    episodes, turns, standing, successes = [], [], [], 0
    for seed in seeds:
        result = run_expert(SimRobot(task, seed=seed, render=False))
        successes += result.status.success
        actions = result.actions
        moving = np.any(np.abs(np.diff(actions[:, 1:], axis=0)) > MOVING_RAD, axis=1)
        growing = np.diff(actions[:, 0]) > GROWING_M
        episodes.append(len(actions) / CONTROL_HZ)
        turns.append(moving.sum() / CONTROL_HZ)
        standing.append((moving & ~growing).sum() / CONTROL_HZ)
    return {
        "successes": successes,
        "episodes": len(seeds),
        "episode_s": float(np.mean(episodes)),
        "turning_s": float(np.mean(turns)),
        "turning_standing_s": float(np.mean(standing)),
        "turning_growing_s": float(np.mean(turns) - np.mean(standing)),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="course", help="scene name (default course)")
    parser.add_argument("--grow", type=float, default=0.3, help="share of the cruise feed while turning (default 0.3)")
    parser.add_argument("--seeds", type=int, default=6, help="expert episodes per variant, seeds 0..N-1 (default 6)")
    args = parser.parse_args()
    seeds = range(args.seeds)
    with tempfile.TemporaryDirectory() as tmp:
        figures = {"task": args.task, "grow": args.grow,
                   "standing": turning(str(with_aims_growing(args.task, 0.0, Path(tmp))), seeds),
                   "growing": turning(str(with_aims_growing(args.task, args.grow, Path(tmp))), seeds)}
    for name in ("standing", "growing"):
        f = figures[name]
        print(f"{name:9s}: {f['successes']}/{f['episodes']} succeeded; episode {f['episode_s']:.1f} s, turning "
              f"{f['turning_s']:.1f} s ({f['turning_standing_s']:.1f} standing, {f['turning_growing_s']:.1f} growing)")
    print(json.dumps(figures))


if __name__ == "__main__":
    main()
