"""Training throughput with bfloat16 autocast against float32 (the baseline), measured in the same run:
samples/s of the optimiser step alone on one batch of the store (the median of --repeats rounds, the
two precisions taking turns, since rounds on this 2-core VM differ by up to half), and of `train()` end
to end (the loader, the EMA and the step; one run each), at the given thread count.

    .venv/bin/python bench/train_speed.py [--store data/course.zarr] [--preset sim-cnn] [--threads 1] \
        [--steps 10] [--repeats 5] [--train-steps 120] [--set key=value ...]

Without --store it writes a synthetic store of 64 x 64 views. A step costs about in proportion to the
share of frames that are lit (a camera still inside the base is black and encoded once per batch), so
the figures carry that share. Autocast runs only where the CPU computes bfloat16 natively
(`native_bf16`); elsewhere the script says so and measures float32 alone. Prints one JSON line at the end.
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from pathlib import Path

import torch

from panovine.policy.config import load_config, with_overrides
from panovine.policy.dataset import WindowSampler, load_policy_data, make_loader
from panovine.policy.model import DiffusionPolicy
from panovine.policy.optim import make_optimizer
from panovine.policy.synthetic import write_synthetic_store
from panovine.policy.training import native_bf16, train


class StepTimer:
    """The optimiser step of a fresh policy on one fixed batch, timed (no loader, no EMA)."""

    def __init__(self, config, data, batch):
        self.batch = batch
        self.policy = DiffusionPolicy(config, num_cameras=len(data.cameras), load_pretrained=False,
                                      privileged_dim=data.privileged_dim, aux_classes=data.aux_classes)
        self.policy.fit_normalizers(*data.normalizer_samples())
        self.optimizer = make_optimizer(self.policy, config.train)
        self.policy.train()

    def step(self, bf16: bool) -> None:
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
            loss = self.policy(self.batch)
        self.optimizer.zero_grad()
        loss.backward()
        self.optimizer.step()

    def rate(self, steps: int, bf16: bool = False) -> float:
        """Samples/s over `steps` steps, after one untimed step (kernel selection)."""
        self.step(bf16)
        started = time.perf_counter()
        for _ in range(steps):
            self.step(bf16)
        return steps * self.batch["actions"].shape[0] / (time.perf_counter() - started)


def end_to_end_rate(config, out_dir: Path, bf16: bool) -> float:
    """Samples/s of `train()` over its epochs (stopped at train.max_steps), validation left out."""
    train(with_overrides(config, [f"train.bf16={str(bf16).lower()}"]), out_dir, progress=False)
    records = [json.loads(line) for line in (out_dir / "log.jsonl").read_text().splitlines()]
    steps = [0] + [r["step"] for r in records if r.get("event") == "epoch"]
    rates = [r["samples_per_s"] for r in records if r.get("event") == "epoch"]
    seconds = sum((after - before) * config.train.batch_size / rate for before, after, rate in zip(steps, steps[1:], rates))
    return steps[-1] * config.train.batch_size / seconds


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--store", help="demonstration store to read (default: a synthetic one)")
    parser.add_argument("--preset", default="sim-cnn", help="policy preset (default sim-cnn)")
    parser.add_argument("--threads", type=int, default=1, help="torch threads, as `panovine train --threads` (default 1)")
    parser.add_argument("--steps", type=int, default=10, help="optimiser steps per timed round on one batch (default 10)")
    parser.add_argument("--repeats", type=int, default=5, help="timed rounds per precision, taking turns (default 5)")
    parser.add_argument("--train-steps", type=int, default=120,
                        help="steps of each end-to-end training; its loader's start-up counts in (default 120)")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                        help="config override, as for `panovine train` (repeatable)")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    cpu = torch.device("cpu")
    with tempfile.TemporaryDirectory() as tmp:
        store = args.store or str(write_synthetic_store(Path(tmp) / "bench.zarr", episodes=4, frames=150, image_size=(64, 64)))
        config = load_config(args.preset, [f"data.store={store}", "model.encoder.pretrained=false", *args.overrides])
        data = load_policy_data(config)
        batch_size = config.train.batch_size
        batch = next(iter(make_loader(data.train, batch_size, 0, WindowSampler(data.train.windows.steering, 0.5, 0))))
        lit = float((batch["frames"].flatten(3).amax(dim=-1) > 0).float().mean()) if "frames" in batch else 0.0
        precisions = ("float32", "bfloat16") if native_bf16(cpu) else ("float32",)
        if len(precisions) == 1:
            print("this CPU has no native bfloat16 (AVX512-BF16 or AMX): float32 only", flush=True)
        timer = StepTimer(config, data, batch)
        rounds = {precision: [] for precision in precisions}
        for _ in range(args.repeats):
            for precision in precisions:
                rounds[precision].append(timer.rate(args.steps, bf16=precision == "bfloat16"))
        step_rate = {precision: statistics.median(rates) for precision, rates in rounds.items()}
        timed = with_overrides(config, [f"train.max_steps={args.train_steps}"])
        train_rate = {precision: end_to_end_rate(timed, Path(tmp) / f"run_{precision}", precision == "bfloat16")
                      for precision in precisions}
        figures = {
            "store": "synthetic 64x64" if args.store is None else store,
            "preset": args.preset,
            "overrides": args.overrides,
            "threads": args.threads,
            "batch_size": batch_size,
            "lit_frame_share": round(lit, 3),
            "step_samples_per_s": {k: round(v, 1) for k, v in step_rate.items()},
            "step_rounds_samples_per_s": {k: [round(r, 1) for r in v] for k, v in rounds.items()},
            "train_samples_per_s": {k: round(v, 1) for k, v in train_rate.items()},
        }
        if "bfloat16" in step_rate:
            figures["step_speedup"] = round(step_rate["bfloat16"] / step_rate["float32"], 2)
            figures["train_speedup"] = round(train_rate["bfloat16"] / train_rate["float32"], 2)
    for precision in precisions:
        print(f"{precision}: step {step_rate[precision]:.0f} samples/s, train() {train_rate[precision]:.0f} samples/s", flush=True)
    print(json.dumps(figures))


if __name__ == "__main__":
    main()
