"""Training: the CLI end to end, exact resume, clear errors, and DDP with 2 CPU processes (gloo)."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys

import pytest
import torch
from safetensors.torch import load_file

from panovine.app.cli import main
from panovine.policy.checkpoint import load_policy, read_info
from panovine.policy.config import load_config
from panovine.policy.synthetic import write_synthetic_store
from panovine.policy.training import native_bf16, train
from policy_support import TINY_MODEL, TINY_TRAINING

TINY = [*TINY_MODEL, *TINY_TRAINING, "train.warmup_steps=2", "data.val_fraction=0.34"]


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    return write_synthetic_store(tmp_path_factory.mktemp("policy_train") / "demo.zarr", episodes=3, frames=24, image_size=(16, 16))


def read_log(run):
    return [json.loads(line) for line in (run / "log.jsonl").read_text().splitlines()]


def test_train_cli_writes_checkpoint_log_and_validation_loss(store, tmp_path, capsys):
    run = tmp_path / "run"
    args = ["train", "--preset", "sim-small", "--data", str(store), "--out", str(run), "--no-progress"]
    for override in [*TINY, "train.epochs=2"]:
        args += ["--set", override]
    assert main(args) == 0
    printed = capsys.readouterr()
    assert "checkpoint" in printed.out and "warning" not in printed.err  # no target stretches its channel
    log = read_log(run)
    start, *epochs, end = log
    assert start["event"] == "start" and start["train_episodes"] == 2 and start["val_episodes"] == 1
    assert start["steering_windows"] + start["growth_windows"] == start["train_windows"] == 48
    assert [e["epoch"] for e in epochs] == [1, 2] and epochs[-1]["step"] == 2 * (48 // 8)
    assert all(e["samples_per_s"] > 0 for e in epochs)
    assert end["val_loss"] is not None and 0 < end["val_loss"] < 10
    info = read_info(run / "latest")
    assert info.step == 12 and info.epoch == 2 and info.cameras == tuple(range(19))
    policy, _ = load_policy(run / "latest")
    assert bool(policy.action_normalizer.fitted)
    # a second run into the same directory is refused unless resumed
    assert main(args) == 1
    assert "pass --resume" in capsys.readouterr().err


def test_resume_continues_exactly_like_an_uninterrupted_run(store, tmp_path):
    straight = train(load_config("sim-small", [*TINY, f"data.store={store}", "train.epochs=2"]), tmp_path / "straight", progress=False)
    stopped_config = load_config("sim-small", [*TINY, f"data.store={store}", "train.epochs=2", "train.max_steps=6"])
    stopped = train(stopped_config, tmp_path / "resumed", progress=False)
    assert stopped.steps == 6 and stopped.epochs == 1
    resumed = train(load_config("sim-small", [*TINY, f"data.store={store}", "train.epochs=2"]), tmp_path / "resumed", resume=True, progress=False)
    assert resumed.steps == straight.steps == 12
    for name in ("model.safetensors", "ema.safetensors"):
        a = load_file(str(tmp_path / "straight" / "latest" / name))
        b = load_file(str(tmp_path / "resumed" / "latest" / name))
        for key in a:
            assert torch.equal(a[key], b[key]), f"{name}:{key} differs after resume"


def test_bf16_is_used_only_where_the_device_computes_it_natively(monkeypatch):
    assert native_bf16(torch.device("cuda"))
    monkeypatch.setattr(torch.cpu, "get_capabilities", lambda: {"avx512_bf16": False, "amx_bf16": False, "avx2": True})
    assert not native_bf16(torch.device("cpu"))
    monkeypatch.setattr(torch.cpu, "get_capabilities", lambda: {"avx512_bf16": True})
    assert native_bf16(torch.device("cpu"))
    monkeypatch.setattr(torch.cpu, "get_capabilities", lambda: {"amx_bf16": True})
    assert native_bf16(torch.device("cpu"))
    assert not native_bf16(torch.device("meta"))


@pytest.mark.skipif(not native_bf16(torch.device("cpu")), reason="this CPU has no native bfloat16: autocast stays off")
def test_bf16_autocasts_on_the_cpu_and_keeps_float32_weights(store, tmp_path):
    losses = {}
    for flag in ("false", "true"):
        result = train(load_config("sim-small", [*TINY, f"data.store={store}", "train.max_steps=3", f"train.bf16={flag}"]),
                       tmp_path / flag, progress=False)
        losses[flag] = result.train_loss
        assert read_log(tmp_path / flag)[0]["bf16"] == (flag == "true")
        assert all(t.dtype in (torch.float32, torch.bool) for t in load_file(result.checkpoint / "model.safetensors").values())
    # The same seed and batches: only the precision of the forward pass differs, a little.
    assert math.isfinite(losses["true"]) and losses["true"] != losses["false"]
    assert losses["true"] == pytest.approx(losses["false"], rel=0.1)


def test_cli_errors_are_one_line(store, tmp_path, capsys):
    assert main(["train", "--out", str(tmp_path / "none"), "--resume"]) == 1
    assert "nothing to resume" in capsys.readouterr().err
    assert main(["train", "--data", str(store), "--out", str(tmp_path / "r"), "--set", "train.epochs=zero"]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "train.epochs: expected an integer" in err
    assert main(["train", "--data", str(tmp_path / "missing.zarr"), "--out", str(tmp_path / "r2")]) == 1
    assert "no such store" in capsys.readouterr().err


def test_print_config_shows_the_resolved_preset(capsys):
    assert main(["train", "--preset", "paper", "--out", "x", "--set", "train.epochs=7", "--print-config"]) == 0
    out = capsys.readouterr().out
    assert "name: vit_base_patch16_clip_224.openai" in out and "epochs: 7" in out


def test_ddp_two_cpu_processes_keep_identical_replicas(store, tmp_path):
    run = tmp_path / "ddp"
    command = [
        sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2",
        "-m", "panovine", "train", "--preset", "sim-small", "--data", str(store), "--out", str(run), "--no-progress",
    ]
    for override in [*TINY, "train.epochs=2", "train.batch_size=4"]:
        command += ["--set", override]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    done = subprocess.run(command, capture_output=True, text=True, timeout=240, env=env)
    assert done.returncode == 0, done.stderr[-3000:]
    log = read_log(run)
    assert log[0]["world_size"] == 2
    replicas = next(e for e in log if e["event"] == "replicas")
    assert replicas["identical"] is True
    assert replicas["checksums"][0] == replicas["checksums"][1]
    # each rank took half of every epoch's samples: 48 windows / (2 ranks x 4) = 6 steps per epoch
    assert read_info(run / "latest").step == 12
