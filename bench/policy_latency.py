"""Policy inference latency on this machine: ms per PolicyRunner step (19 cameras, 16 DDIM steps) for the
sim-small preset and the paper preset (random weights: CLIP ViT-B/16 at 224, DiT 768 x 7), each with and
without the per-frame embedding cache; the baseline is the uncached runner in the same run.

    .venv/bin/python bench/policy_latency.py [--steps 5] [--skip-paper] [--threads 1]

Prints one JSON line at the end.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import numpy as np
import torch

from panovine.policy.checkpoint import CheckpointInfo
from panovine.policy.config import load_config
from panovine.policy.model import DiffusionPolicy
from panovine.policy.runner import PolicyRunner
from panovine.robot import CONTROL_HZ, NUM_CAMERAS, Observation, Proprio

# What each preset meets at run time: the simulator's learning views, the real robot's webcams.
FRAME_SIZE = {"sim-small": (96, 96), "paper": (240, 320)}


def observations(count: int, size: tuple[int, int], seed: int = 0):
    rng = np.random.default_rng(seed)
    for i in range(count):
        yield Observation(
            t=0.2 * i,
            frames=rng.integers(0, 256, (NUM_CAMERAS, *size, 3), dtype=np.uint8),
            camera_revealed=np.ones(NUM_CAMERAS, bool),
            proprio=Proprio(rng.normal(size=6).astype(np.float32), 1.0 + 0.1 * i, np.zeros(12, np.int32), np.tile([1.0, 0, 0, 0], (6, 1)).astype(np.float32)),
        )


def build(preset: str) -> tuple[DiffusionPolicy, CheckpointInfo]:
    config = load_config(preset, ["model.encoder.pretrained=false"])
    torch.manual_seed(0)
    policy = DiffusionPolicy(config, NUM_CAMERAS, load_pretrained=False)
    rng = np.random.default_rng(0)
    policy.fit_normalizers(rng.normal(size=(64, 2, 7)), rng.normal(size=(64, 8, 7)))
    info = CheckpointInfo(config, tuple(range(NUM_CAMERAS)), tuple(f"cam{c}" for c in range(NUM_CAMERAS)), FRAME_SIZE[preset], CONTROL_HZ, 0, 0)
    return policy.eval(), info


def step_ms(policy, info, steps: int) -> tuple[float, float]:
    """Median ms per step (cached, uncached). The two runners alternate on the same observations so
    that load from other processes on a shared machine hits both alike."""
    cached, uncached = PolicyRunner(policy, info, cache_embeddings=True), PolicyRunner(policy, info, cache_embeddings=False)
    for obs in observations(steps + 1, info.image_size):
        cached.step(obs)
        uncached.step(obs)
    # the first step pays one-off allocation
    return statistics.median(cached.latencies_ms[1:]), statistics.median(uncached.latencies_ms[1:])


@torch.no_grad()
def denoise_ms(policy: DiffusionPolicy, steps: int) -> float:
    """The diffusion part alone: 16 DiT passes on cached features."""
    features = torch.randn(1, policy.obs_history, policy.num_cameras, policy.backbone.num_features)
    proprio, revealed = torch.randn(1, policy.obs_history, 7), torch.ones(1, policy.obs_history, policy.num_cameras, dtype=torch.bool)
    times = []
    for _ in range(steps + 1):
        started = time.perf_counter()
        policy.predict_actions(features, proprio, revealed)
        times.append(1e3 * (time.perf_counter() - started))
    return statistics.median(times[1:])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=5, help="timed steps per configuration (after one warm-up)")
    parser.add_argument("--paper-steps", type=int, default=2, help="timed steps for the paper preset (seconds each on CPU)")
    parser.add_argument("--skip-paper", action="store_true", help="time only sim-small")
    parser.add_argument("--threads", type=int, help="torch CPU threads (default: torch's choice)")
    args = parser.parse_args()
    if args.threads is not None:
        torch.set_num_threads(args.threads)
    figures: dict[str, float | int | str] = {"threads": torch.get_num_threads(), "device": "cpu"}
    for preset, steps in (("sim-small", args.steps), ("paper", args.paper_steps)):
        if preset == "paper" and args.skip_paper:
            continue
        policy, info = build(preset)
        key = preset.replace("-", "_")
        cached, uncached = step_ms(policy, info, steps)
        figures[f"{key}_params_M"] = round(sum(p.numel() for p in policy.parameters()) / 1e6, 2)
        figures[f"{key}_step_ms_cached"] = round(cached, 1)
        figures[f"{key}_step_ms_uncached"] = round(uncached, 1)
        figures[f"{key}_cache_speedup"] = round(uncached / cached, 2)
        figures[f"{key}_denoise_ms"] = round(denoise_ms(policy, steps), 1)
        print(f"{preset}: {cached:.1f} ms/step cached, {uncached:.1f} ms/step uncached (x{uncached / cached:.2f}); denoising {figures[f'{key}_denoise_ms']} ms", flush=True)
    print(json.dumps(figures))


if __name__ == "__main__":
    main()
