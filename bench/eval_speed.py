"""Closed-loop evaluation speed: wall seconds per rollout of a checkpoint in the simulator when the robot
renders only the ticks whose views a prediction reads (what `panovine eval` does) against rendering
every policy tick (the baseline, in the same run). The two take turns, round after round, because rounds
on a shared VM differ by up to half; each figure is the median over rounds of one pass over the seeds.
Both must give the same rollouts.

    .venv/bin/python bench/eval_speed.py [CHECKPOINT] [--task reach] [--seeds 1000-1004] [--rounds 3]

Prints one JSON line at the end.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

import torch

from panovine.app.eval_cli import parse_seeds
from panovine.app.evaluation import evaluate
from panovine.policy.evaluation import PolicyController
from panovine.policy.runner import PolicyRunner

SHIPPED = Path(__file__).resolve().parents[1] / "policy" / "checkpoints" / "sim-reach"


class EveryTickViews(PolicyController):
    """The baseline: the robot renders every policy tick, as evaluation did until 2026-12-24."""

    def wants_frames(self) -> bool:
        return not self.black_frames


def timed_pass(controller, task: str, seeds: list[int], image_size: tuple[int, int]):
    began = time.perf_counter()
    report = evaluate(controller, "bench", task, seeds, image_size, progress=False, held_out=False, cycle_layouts=True)
    outcome = [(r.success, r.failure, r.duration_s, r.ticks) for r in report.rollouts]
    return time.perf_counter() - began, outcome


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("checkpoint", nargs="?", default=str(SHIPPED), help="checkpoint directory (default: the shipped sim-reach)")
    parser.add_argument("--task", default="reach", help="scene (default reach)")
    parser.add_argument("--seeds", default="1000-1004", help="rollout seeds of one pass (default 1000-1004)")
    parser.add_argument("--rounds", type=int, default=3, help="passes per way of rendering, taking turns (default 3)")
    parser.add_argument("--threads", type=int, default=1, help="torch CPU threads (default 1, as `panovine eval`)")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    seeds = parse_seeds(args.seeds)
    runner = PolicyRunner.from_checkpoint(args.checkpoint)
    image_size = tuple(runner.info.image_size)
    ways = {"read_ticks": PolicyController(runner), "every_tick": EveryTickViews(runner)}
    seconds: dict[str, list[float]] = {way: [] for way in ways}
    outcomes: dict[str, list] = {}
    for round_index in range(args.rounds):
        for way, controller in ways.items():
            wall, outcome = timed_pass(controller, args.task, seeds, image_size)
            seconds[way].append(wall)
            outcomes.setdefault(way, outcome)
            print(f"round {round_index + 1} {way}: {wall / len(seeds):.2f} s per rollout", flush=True)
    per_rollout = {way: statistics.median(s) / len(seeds) for way, s in seconds.items()}
    ticks = sum(t for *_, t in outcomes["read_ticks"])
    figures = {
        "checkpoint": Path(args.checkpoint).name,
        "task": args.task,
        "rollouts": len(seeds),
        "rounds": args.rounds,
        "policy_ticks": ticks,
        "successes": sum(s for s, *_ in outcomes["read_ticks"]),
        "s_per_rollout_read_ticks": round(per_rollout["read_ticks"], 2),
        "s_per_rollout_every_tick": round(per_rollout["every_tick"], 2),
        "ms_per_tick_read_ticks": round(1e3 * per_rollout["read_ticks"] * len(seeds) / ticks, 1),
        "ms_per_tick_every_tick": round(1e3 * per_rollout["every_tick"] * len(seeds) / ticks, 1),
        "speedup": round(per_rollout["every_tick"] / per_rollout["read_ticks"], 2),
        "same_rollouts": outcomes["read_ticks"] == outcomes["every_tick"],
    }
    print(json.dumps(figures))


if __name__ == "__main__":
    main()
