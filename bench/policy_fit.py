"""How closely a checkpoint reproduces its demonstrations open loop: for windows along recorded episodes
(one a second), the chunk the policy samples from the recorded observations against the chunk the
demonstration holds, as the mean absolute error of the joint targets (degrees) and of the base length
(metres). Windows are split by what the demonstration does in them: joints held or turning (steering, as
rebalancing counts it: `data.steering_threshold`), body growing or stopped. A policy that fits badly here fails closed loop too; one that fits well may still
fail closed loop (its own states drift from the demonstrations'), which is what this tells apart.
Prints one JSON line.

    .venv/bin/python bench/policy_fit.py CHECKPOINT --data STORE [--episodes 0,5,10] [--every 15]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

import numpy as np
import torch

from panovine.policy.checkpoint import load_policy
from panovine.policy.dataset import is_steering, load_policy_data

GROWING_M = 0.02  # a base length target this far ahead of the body at the chunk's end is growing


def windows_of(data, episodes: set[int] | None, every: int):
    """(dataset, index) of every `every`-th window of the chosen episodes, training and validation alike."""
    picked = []
    for dataset in (data.train, data.val):
        windows = dataset.windows
        anchors = windows.obs_rows[:, -1]
        # An episode's windows are consecutive, one per row from its first.
        _, first_index, counts = np.unique(windows.episode, return_index=True, return_counts=True)
        since_start = anchors - np.repeat(anchors[first_index], counts)
        chosen = np.ones(len(anchors), bool) if episodes is None else np.isin(windows.episode, list(episodes))
        picked += [(dataset, int(i)) for i in np.flatnonzero(chosen & (since_start % every == 0))]
    return picked


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("checkpoint", type=Path)
    parser.add_argument("--data", required=True, help="a demonstration store (the one the checkpoint was trained on, usually)")
    parser.add_argument("--episodes", default="0,5,10,15,20,25", help="comma-separated episode indices, or 'all'")
    parser.add_argument("--every", type=int, default=15, help="one window per this many recorded frames (15: a second)")
    parser.add_argument("--seed", type=int, default=0, help="of the sampling noise")
    args = parser.parse_args(argv)

    torch.set_num_threads(1)
    policy, info = load_policy(args.checkpoint)
    config = dataclasses.replace(info.config, data=dataclasses.replace(info.config.data, store=args.data))
    data = load_policy_data(config)
    episodes = None if args.episodes == "all" else {int(e) for e in args.episodes.split(",")}
    picked = windows_of(data, episodes, args.every)
    if not picked:
        print(f"{args.data}: no windows in episodes {args.episodes}", file=sys.stderr)
        return 1
    generator = torch.Generator().manual_seed(args.seed)
    joint, length, turning, growing = [], [], [], []
    with torch.no_grad():
        for start in range(0, len(picked), 64):
            samples = [dataset[i] for dataset, i in picked[start : start + 64]]
            batch = {key: torch.stack([s[key] for s in samples]) for key in samples[0]}
            features = policy.encode_frames(batch["frames"]) if "frames" in batch else None
            predicted = policy.predict_actions(features, batch["proprio"], batch["revealed"], generator, batch.get("privileged")).numpy()
            demo, body = batch["actions"].numpy(), batch["proprio"][:, -1].numpy()
            joint.append(np.rad2deg(np.abs(predicted[..., 1:] - demo[..., 1:])).mean(axis=(1, 2)))
            length.append(np.abs(predicted[..., 0] - demo[..., 0]).mean(axis=1))
            turning.append(is_steering(demo, config.data.steering_threshold))
            growing.append(demo[:, -1, 0] - body[:, 0] > GROWING_M)
    joint, length, turning, growing = map(np.concatenate, (joint, length, turning, growing))

    def mean(x: np.ndarray) -> float | None:
        return round(float(x.mean()), 4) if len(x) else None

    print(json.dumps({
        "checkpoint": str(args.checkpoint), "store": args.data, "windows": len(joint),
        "joint_error_deg": mean(joint), "joint_error_deg_held": mean(joint[~turning]), "joint_error_deg_turning": mean(joint[turning]),
        "length_error_m": mean(length), "length_error_m_growing": mean(length[growing]), "length_error_m_stopped": mean(length[~growing]),
    }))
    return 0


if __name__ == "__main__":
    sys.exit(main())
