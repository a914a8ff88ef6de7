"""The training loop: one process (CPU or one GPU) or many under `torchrun` (DistributedDataParallel).

A run directory holds `latest/` (the checkpoint, see checkpoint.py) and `log.jsonl` (one JSON object per
event: the data summary, then per-epoch train/validation losses, learning rate and throughput) and
`curves.png` (the losses per epoch, redrawn after each). Under
torchrun every rank builds the same model and normaliser from the same data, DDP averages gradients,
rank 0 alone keeps the EMA, validates and writes; at the end the ranks compare parameter checksums and
the log records whether the replicas stayed identical.

    torchrun --nproc_per_node 8 -m panovine train --preset paper --data demos.zarr --out runs/paper
"""

from __future__ import annotations

import json
import os
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.distributed as dist
from torch.nn.parallel import DistributedDataParallel

from panovine.plots import plot_training_curves
from panovine.progress import progress_bar, progress_print

from .checkpoint import CheckpointInfo, load_train_state, load_weights, read_info, save_checkpoint
from .config import PolicyConfig
from .dataset import PolicyData, WindowSampler, load_policy_data, make_loader
from .ema import EMA
from .model import DiffusionPolicy, PolicyError
from .optim import make_optimizer, set_learning_rates

LATEST = "latest"
CURVES = "curves.png"  # training and validation loss per epoch, redrawn after each one


@dataclass(frozen=True)
class Distributed:
    rank: int = 0
    world_size: int = 1
    local_rank: int = 0

    @property
    def enabled(self) -> bool:
        return self.world_size > 1

    @property
    def is_main(self) -> bool:
        return self.rank == 0


def init_distributed() -> Distributed:
    """Join the process group that torchrun describes in the environment; a single process otherwise."""
    world_size = int(os.environ.get("WORLD_SIZE", "1"))
    if world_size <= 1:
        return Distributed()
    env = Distributed(int(os.environ["RANK"]), world_size, int(os.environ.get("LOCAL_RANK", "0")))
    if not dist.is_initialized():
        dist.init_process_group(backend="nccl" if torch.cuda.is_available() else "gloo")
    return env


def native_bf16(device: torch.device) -> bool:
    """Whether `device` computes bfloat16 in hardware: CUDA, or a CPU with AVX512-BF16 or AMX. Elsewhere
    `train.bf16` leaves autocast off: its speed-up was measured only where the instructions exist."""
    if device.type == "cuda":
        return True
    capabilities = getattr(torch.cpu, "get_capabilities", dict)()  # absent from older torch: no native bf16 assumed
    return device.type == "cpu" and bool(capabilities.get("avx512_bf16") or capabilities.get("amx_bf16"))


def pick_device(requested: str | None, env: Distributed) -> torch.device:
    if requested is not None:
        return torch.device(requested)
    if torch.cuda.is_available():
        return torch.device("cuda", env.local_rank)
    return torch.device("cpu")


@dataclass(frozen=True)
class TrainResult:
    checkpoint: Path
    steps: int
    epochs: int
    train_loss: float
    val_loss: float | None
    samples_per_s: float
    replicas_identical: bool | None  # None for a single process
    policy: DiffusionPolicy  # the trained (not averaged) weights of this process


def parameter_checksum(module: torch.nn.Module) -> torch.Tensor:
    """Sum and a position-weighted sum of every parameter: differs when any replica drifts."""
    flat = torch.cat([p.detach().double().flatten() for p in module.parameters()])
    weights = torch.arange(1, flat.numel() + 1, dtype=torch.float64, device=flat.device).remainder_(1009)
    return torch.stack([flat.sum(), (flat * weights).sum()])


def _to_device(batch: dict[str, torch.Tensor], device: torch.device) -> dict[str, torch.Tensor]:
    return {k: v.to(device, non_blocking=True) for k, v in batch.items()}


@torch.no_grad()
def validation_loss(policy: DiffusionPolicy, loader, device: torch.device, seed: int, autocast: bool) -> float | None:
    """Mean loss over the held-out windows with fixed noise, so epochs compare like with like."""
    if len(loader.dataset) == 0:
        return None
    was_training = policy.training
    policy.eval()
    generator = torch.Generator(device=device).manual_seed(seed)
    total, count = 0.0, 0
    for batch in loader:
        batch = _to_device(batch, device)
        with torch.autocast(device.type, dtype=torch.bfloat16, enabled=autocast):
            loss = policy(batch, generator=generator)
        size = batch["actions"].shape[0]
        total += float(loss) * size
        count += size
    policy.train(was_training)
    return total / count


class _Log:
    def __init__(self, path: Path, enabled: bool):
        self.path = path
        self.enabled = enabled

    def write(self, **record) -> None:
        if self.enabled:
            with self.path.open("a") as f:
                f.write(json.dumps(record) + "\n")

    def epochs(self) -> list[dict]:
        """The epoch records of the whole run (earlier sessions of a resumed run too), for the curves: a
        validation loss repeated from an earlier epoch (not validated this one) is left out."""
        records = [json.loads(line) for line in self.path.read_text().splitlines() if line.strip()]
        epochs, previous = [], None
        for record in records:
            if record.get("event") != "epoch":
                continue
            validated = record.get("val_loss") is not None and record["val_loss"] != previous
            previous = record.get("val_loss")
            epochs.append({**record, "val_loss": record["val_loss"] if validated else None})
        return epochs


def _checkpoint_info(config: PolicyConfig, data: PolicyData, step: int, epoch: int) -> CheckpointInfo:
    return CheckpointInfo(
        config, data.cameras, data.camera_names, data.image_size, data.control_hz, step=step, epoch=epoch,
        privileged_dim=data.privileged_dim, aux_classes=data.aux_classes,
    )


def train(config: PolicyConfig, out_dir: str | Path, resume: bool = False, device: str | None = None, progress: bool = True,
          on_epoch: Callable[[dict], None] | None = None) -> TrainResult:
    """Train (or, with `resume`, continue training) the policy described by `config` into `out_dir`.
    After every epoch rank 0 redraws OUT/curves.png from the log and hands the epoch's record to
    `on_epoch` (a live plot)."""
    env = init_distributed()
    out_dir = Path(out_dir)
    latest = out_dir / LATEST
    if resume and not (latest / "config.json").is_file():
        raise PolicyError(f"{out_dir}: nothing to resume (no {LATEST}/config.json)")
    if not resume and latest.exists():
        raise PolicyError(f"{out_dir} already holds a run; pass --resume to continue it or choose another --out")
    if env.is_main:
        out_dir.mkdir(parents=True, exist_ok=True)
    target = pick_device(device, env)
    if target.type == "cuda":
        torch.cuda.set_device(target)
    autocast = config.train.bf16 and native_bf16(target)
    log = _Log(out_dir / "log.jsonl", env.is_main)

    torch.manual_seed(config.train.seed)
    data = load_policy_data(config)
    policy = DiffusionPolicy(
        config, num_cameras=len(data.cameras), load_pretrained=not resume,
        privileged_dim=data.privileged_dim, aux_classes=data.aux_classes,
    )
    start_epoch, step = 0, 0
    data_warnings: list[str] = []
    if resume:
        info = read_info(latest)
        load_weights(policy, latest / "model.safetensors")
        start_epoch, step = info.epoch, info.step
    else:
        data_warnings = policy.fit_normalizers(*data.normalizer_samples())
    policy.to(target).train()
    optimizer = make_optimizer(policy, config.train)
    ema = EMA(policy, config.train.ema_power, config.train.ema_max_decay, step=step) if env.is_main else None
    if resume:
        load_train_state(latest, optimizer)
        if ema is not None and (latest / "ema.safetensors").is_file():
            load_weights(ema.model, latest / "ema.safetensors")

    windows = data.train.windows
    sampler = WindowSampler(
        windows.steering, config.data.rebalance_ratio, config.train.seed, env.rank, env.world_size,
        windows.decisive, config.data.decisive_weight,
    )
    pin = target.type == "cuda"
    train_loader = make_loader(data.train, config.train.batch_size, config.data.num_workers, sampler, pin)
    val_loader = make_loader(data.val, config.train.batch_size, config.data.num_workers, None, pin) if env.is_main else None
    steps_per_epoch = len(train_loader)
    if steps_per_epoch == 0:
        raise PolicyError(
            f"{len(data.train)} training windows make no batch of {config.train.batch_size} per process; "
            "record more episodes or lower train.batch_size"
        )
    # The LR schedule spans every epoch even when max_steps stops the run early, so a stopped run
    # resumes exactly where an uninterrupted one would be.
    schedule_steps = steps_per_epoch * config.train.epochs
    total_steps = schedule_steps if config.train.max_steps is None else min(schedule_steps, config.train.max_steps)
    model = DistributedDataParallel(policy, broadcast_buffers=False) if env.enabled else policy

    summary = data.summary()
    drawn = sampler.epoch_indices()
    summary["steering_share_drawn"] = float(data.train.windows.steering[drawn].mean()) if len(drawn) else 0.0
    log.write(event="start", resume=resume, step=step, epoch=start_epoch, world_size=env.world_size, device=str(target),
              bf16=autocast, **summary)
    for warning in data_warnings:  # after the start record: the log's first line stays the run's description
        log.write(event="warning", text=warning)
        if env.is_main:
            print(f"warning: {warning}", file=sys.stderr)
    if env.is_main and progress:
        progress_print(
            f"train: {summary['train_episodes']} episodes, {summary['train_windows']} windows "
            f"({summary['steering_windows']} steering of which {summary['decisive_windows']} decisive, {summary['growth_windows']} growth; "
            f"rebalance ratio {config.data.rebalance_ratio}, drawn {summary['steering_share_drawn']:.2f}); "
            f"validation: {summary['val_episodes']} episodes, {summary['val_windows']} windows"
        )

    bar = progress_bar(total=total_steps, initial=step, unit="step", enabled=env.is_main and progress)
    train_loss, val_loss, rate = float("nan"), None, 0.0
    completed = start_epoch
    for epoch in range(start_epoch, config.train.epochs):
        if step >= total_steps:
            break
        sampler.set_epoch(epoch)
        # Noise and dropout seeded per (seed, rank, epoch): a resumed run continues exactly like an
        # uninterrupted one, and ranks draw different noise (DDP broadcasts rank 0's parameters).
        torch.manual_seed(int(np.random.SeedSequence([config.train.seed, env.rank, epoch]).generate_state(1)[0]))
        losses, samples, wait, started = [], 0, 0.0, time.perf_counter()
        fetched = time.perf_counter()
        for batch in train_loader:
            wait += time.perf_counter() - fetched
            batch = _to_device(batch, target)
            lr_scale = set_learning_rates(optimizer, step, config.train.warmup_steps, schedule_steps)
            with torch.autocast(target.type, dtype=torch.bfloat16, enabled=autocast):
                loss = model(batch)
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            if ema is not None:
                ema.update(policy)
            step += 1
            losses.append(float(loss.detach()))
            samples += batch["actions"].shape[0] * env.world_size
            rate = samples / (time.perf_counter() - started)
            bar.update(1)
            bar.set_postfix(epoch=epoch, loss=f"{np.mean(losses[-20:]):.4f}", samples_s=f"{rate:.1f}", refresh=False)
            if step >= total_steps:
                break
            fetched = time.perf_counter()
        train_loss = float(np.mean(losses))
        completed = done = epoch + 1
        finished = done == config.train.epochs or step >= total_steps
        if env.is_main and (done % config.train.val_every_epochs == 0 or finished):
            val_loss = validation_loss(ema.model, val_loader, target, config.train.seed, autocast)
        elapsed = time.perf_counter() - started
        record = dict(event="epoch", epoch=done, step=step, train_loss=train_loss, val_loss=val_loss, lr_scale=lr_scale,
                      samples_per_s=rate, data_wait_fraction=wait / elapsed if elapsed > 0 else 0.0)
        log.write(**record)
        if env.is_main:
            plot_training_curves(log.epochs(), out_dir / CURVES)
            if on_epoch is not None:
                on_epoch(record)
        if env.is_main and (done % config.train.checkpoint_every_epochs == 0 or finished):
            save_checkpoint(latest, _checkpoint_info(config, data, step, done), policy, ema.model, optimizer)
    bar.close()

    replicas_identical = None
    if env.enabled:
        mine = parameter_checksum(policy)
        every = [torch.zeros_like(mine) for _ in range(env.world_size)]
        dist.all_gather(every, mine)
        replicas_identical = all(torch.equal(every[0], other) for other in every[1:])
        log.write(event="replicas", identical=replicas_identical, checksums=[c.tolist() for c in every])
        dist.barrier()
        dist.destroy_process_group()
    log.write(event="end", step=step, epoch=completed, train_loss=train_loss, val_loss=val_loss)
    return TrainResult(latest, step, completed, train_loss, val_loss, rate, replicas_identical, policy)
