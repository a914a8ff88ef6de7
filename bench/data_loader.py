"""Is loading the bottleneck? Samples/s the policy's DataLoader delivers (JPEG decode of 2 x 19 frames per
sample in worker processes) against the samples/s a sim-small training step consumes (the baseline),
measured in the same run, plus the share of an actual training run spent waiting for data.

    .venv/bin/python bench/data_loader.py [--store data/course.zarr] [--batches 20] [--workers 1]

Without --store it writes a synthetic store (96 x 96 views, like the simulator's) to a temporary
directory. Prints one JSON line at the end.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import torch

from panovine.policy.config import load_config, with_overrides
from panovine.policy.dataset import WindowSampler, load_policy_data, make_loader
from panovine.policy.synthetic import write_synthetic_store
from panovine.policy.training import train
from train_speed import StepTimer


def loader_rate(data, batch_size: int, workers: int, batches: int) -> float:
    sampler = WindowSampler(data.train.windows.steering, 0.5, seed=0)
    loader = make_loader(data.train, batch_size, workers, sampler)
    iterator = iter(loader)
    next(iterator)  # worker start-up is paid once per run, not per batch
    started = time.perf_counter()
    count = 0
    for _ in range(batches):
        count += next(iterator)["actions"].shape[0]
    return count / (time.perf_counter() - started)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--store", help="demonstration store to read (default: a synthetic one)")
    parser.add_argument("--preset", default="sim-small", help="policy preset whose training step is the baseline")
    parser.add_argument("--batches", type=int, default=20, help="batches timed per measurement")
    parser.add_argument("--workers", type=int, default=None, help="DataLoader workers (default: the preset's)")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        store = args.store or str(write_synthetic_store(Path(tmp) / "bench.zarr", episodes=4, frames=150, image_size=(96, 96)))
        config = load_config(args.preset, [f"data.store={store}", "model.encoder.pretrained=false"])
        workers = config.data.num_workers if args.workers is None else args.workers
        data = load_policy_data(config)
        batch_size = config.train.batch_size
        delivered_main = loader_rate(data, batch_size, 0, max(2, args.batches // 4))
        delivered = loader_rate(data, batch_size, workers, args.batches) if workers > 0 else delivered_main
        batch = next(iter(make_loader(data.train, batch_size, 0, WindowSampler(data.train.windows.steering, 0.5, 0))))
        consumed = StepTimer(config, data, batch).rate(max(2, args.batches // 2))
        run = Path(tmp) / "run"
        train(with_overrides(config, [f"train.max_steps={max(2, args.batches // 2)}", f"data.num_workers={workers}"]), run, progress=False)
        epoch = next(json.loads(line) for line in (run / "log.jsonl").read_text().splitlines() if '"epoch"' in line and '"event": "epoch"' in line)
        figures = {
            "store": "synthetic 96x96" if args.store is None else store,
            "preset": args.preset,
            "batch_size": batch_size,
            "workers": workers,
            "threads": torch.get_num_threads(),
            "loader_samples_per_s": round(delivered, 1),
            "loader_samples_per_s_in_main_process": round(delivered_main, 1),
            "train_step_samples_per_s": round(consumed, 1),
            "loader_over_training": round(delivered / consumed, 2),
            "training_data_wait_fraction": round(epoch["data_wait_fraction"], 3),
        }
    print(f"loader {delivered:.0f} samples/s ({workers} workers) vs training {consumed:.0f} samples/s: x{delivered / consumed:.2f}", flush=True)
    print(json.dumps(figures))


if __name__ == "__main__":
    main()
