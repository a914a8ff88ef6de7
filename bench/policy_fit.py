"""How closely a checkpoint reproduces its demonstrations open loop: for windows along recorded episodes
(one a second), the chunk the policy samples from the recorded observations against the chunk the
demonstration holds, as the mean absolute error of the joint targets (degrees) and of the base length
(metres), and the worst joint's error at the chunk's end (where a turn is aimed: a wrong decision shows
there, diluted in the mean). Windows are split by what the demonstration does in them: joints held or
turning (steering, as rebalancing counts it: `data.steering_threshold`), body growing or stopped. A
policy that fits badly here fails closed loop too; one that fits well may still fail closed loop (its
own states drift from the demonstrations'), which is what this tells apart. Prints one JSON line.

Whether a vision policy sees, open loop: `--black-frames` samples every window a second time with every
frame black (the same noise), and `--decisive` measures only the windows where a turn begins, ends or
reverses (`data.decisive_weight`'s windows), the ones the recent motion cannot predict. A policy that
uses its views there errs more blind; one that scores alike does not look. `--split val` keeps to the
episodes its training held out.

    .venv/bin/python bench/policy_fit.py CHECKPOINT --data STORE [--episodes 0,5,10] [--every 15]
    .venv/bin/python bench/policy_fit.py CHECKPOINT --data STORE --episodes all --split val --decisive --black-frames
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


def windows_of(data, episodes: set[int] | None, every: int, split: str = "all", decisive: bool = False):
    """(dataset, index) of every `every`-th window of the chosen episodes (or, `decisive`, each of their
    decisive windows), of the training and validation episodes or of one `split`."""
    picked = []
    for name, dataset in (("train", data.train), ("val", data.val)):
        if split not in ("all", name):
            continue
        windows = dataset.windows
        anchors = windows.obs_rows[:, -1]
        # An episode's windows are consecutive, one per row from its first.
        _, first_index, counts = np.unique(windows.episode, return_index=True, return_counts=True)
        since_start = anchors - np.repeat(anchors[first_index], counts)
        chosen = np.ones(len(anchors), bool) if episodes is None else np.isin(windows.episode, list(episodes))
        wanted = windows.decisive if decisive else since_start % every == 0
        picked += [(dataset, int(i)) for i in np.flatnonzero(chosen & wanted)]
    return picked


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("checkpoint", type=Path)
    parser.add_argument("--data", required=True, help="a demonstration store (the one the checkpoint was trained on, usually)")
    parser.add_argument("--episodes", default="0,5,10,15,20,25", help="comma-separated episode indices, or 'all'")
    parser.add_argument("--every", type=int, default=15, help="one window per this many recorded frames (15: a second)")
    parser.add_argument("--split", choices=("all", "train", "val"), default="all", help="the training or the held-out (validation) episodes only")
    parser.add_argument("--decisive", action="store_true", help="every decisive window of the episodes instead of one per --every")
    parser.add_argument("--black-frames", action="store_true", help="also with every frame black (the same noise): *_black figures")
    parser.add_argument("--seed", type=int, default=0, help="of the sampling noise")
    args = parser.parse_args(argv)

    torch.set_num_threads(1)
    policy, info = load_policy(args.checkpoint)
    config = dataclasses.replace(info.config, data=dataclasses.replace(info.config.data, store=args.data))
    data = load_policy_data(config)
    episodes = None if args.episodes == "all" else {int(e) for e in args.episodes.split(",")}
    if args.black_frames and config.data.cameras == ():
        print(f"{args.checkpoint}: --black-frames needs a policy that reads cameras", file=sys.stderr)
        return 1
    picked = windows_of(data, episodes, args.every, args.split, args.decisive)
    if not picked:
        print(f"{args.data}: no windows in episodes {args.episodes} ({args.split})", file=sys.stderr)
        return 1
    views = {"": lambda frames: frames}
    if args.black_frames:
        views["_black"] = torch.zeros_like
    generators = {name: torch.Generator().manual_seed(args.seed) for name in views}  # paired noise
    errors = {name: ([], [], []) for name in views}  # per window: joint (deg), the worst joint at the end (deg), length (m)
    turning, growing = [], []
    with torch.no_grad():
        for start in range(0, len(picked), 64):
            samples = [dataset[i] for dataset, i in picked[start : start + 64]]
            batch = {key: torch.stack([s[key] for s in samples]) for key in samples[0]}
            demo, body = batch["actions"].numpy(), batch["proprio"][:, -1].numpy()
            for name, view in views.items():
                features = policy.encode_frames(view(batch["frames"])) if "frames" in batch else None
                predicted = policy.predict_actions(features, batch["proprio"], batch["revealed"], generators[name], batch.get("privileged")).numpy()
                joint_error = np.rad2deg(np.abs(predicted[..., 1:] - demo[..., 1:]))
                errors[name][0].append(joint_error.mean(axis=(1, 2)))
                errors[name][1].append(joint_error[:, -1].max(axis=1))
                errors[name][2].append(np.abs(predicted[..., 0] - demo[..., 0]).mean(axis=1))
            turning.append(is_steering(demo, config.data.steering_threshold))
            growing.append(demo[:, -1, 0] - body[:, 0] > GROWING_M)
    turning, growing = np.concatenate(turning), np.concatenate(growing)

    def mean(x: np.ndarray) -> float | None:
        return round(float(x.mean()), 4) if len(x) else None

    figures = {"checkpoint": str(args.checkpoint), "store": args.data, "split": args.split,
               "chosen": "decisive" if args.decisive else f"one per {args.every} frames", "windows": len(turning)}
    for name, (joint, worst_end, length) in errors.items():
        joint, worst_end, length = map(np.concatenate, (joint, worst_end, length))
        figures |= {
            f"joint_error_deg{name}": mean(joint), f"worst_joint_end_error_deg{name}": mean(worst_end),
            f"joint_error_deg_held{name}": mean(joint[~turning]),
            f"joint_error_deg_turning{name}": mean(joint[turning]), f"length_error_m{name}": mean(length),
            f"length_error_m_growing{name}": mean(length[growing]), f"length_error_m_stopped{name}": mean(length[~growing]),
        }
    print(json.dumps(figures))
    return 0


if __name__ == "__main__":
    sys.exit(main())
