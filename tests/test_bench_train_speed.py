"""bench/train_speed.py: float32 and (where the CPU has it) bfloat16 training throughput on a store."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import torch

from panovine.policy.synthetic import write_synthetic_store
from panovine.policy.training import native_bf16

BENCH = Path(__file__).resolve().parents[1] / "bench" / "train_speed.py"
CNN_TINY = ["model.emb_dim=32", "model.depth=1", "model.heads=2", "model.encoder.image_size=16",
            "model.encoder.model_kwargs={channels: [8], strides: [2], keypoints: 4}", "train.batch_size=8", "data.num_workers=0"]


def test_train_speed_reports_both_precisions_on_a_store(tmp_path):
    store = write_synthetic_store(tmp_path / "demo.zarr", episodes=3, frames=24, image_size=(16, 16))
    argv = [sys.executable, str(BENCH), "--store", str(store), "--steps", "2", "--repeats", "2", "--train-steps", "4"]
    for override in CNN_TINY:
        argv += ["--set", override]
    done = subprocess.run(argv, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    figures = json.loads(done.stdout.strip().splitlines()[-1])
    precisions = ["float32", "bfloat16"] if native_bf16(torch.device("cpu")) else ["float32"]
    assert list(figures["step_samples_per_s"]) == list(figures["train_samples_per_s"]) == precisions
    assert all(rate > 0 for rate in [*figures["step_samples_per_s"].values(), *figures["train_samples_per_s"].values()])
    assert 0 < figures["lit_frame_share"] <= 1 and figures["batch_size"] == 8 and figures["threads"] == 1
    assert ("step_speedup" in figures) == (len(precisions) == 2)
    assert all(len(rounds) == 2 for rounds in figures["step_rounds_samples_per_s"].values())
