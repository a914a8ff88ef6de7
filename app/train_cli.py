"""`panovine train`: train the diffusion-transformer policy on a demonstration store.

    panovine train --preset sim-small --data data/course.zarr --out runs/course
    panovine train --preset paper --data demos.zarr --out runs/paper --set model.encoder.weights_file=clip.safetensors
    panovine train --out runs/course --resume --set train.epochs=60      # continue (and extend) a run
    torchrun --nproc_per_node 4 -m panovine train --preset paper ...  # one process per GPU (DDP)
"""

from __future__ import annotations

import argparse
from pathlib import Path

import yaml

from panovine.app.arguments import CommandError, check_device, output_arg, positive_int_arg, seed_arg
from panovine.app.rerun_view import add_rerun_arguments, check_rerun_arguments, wants_view
from panovine.policy.config import load_config, preset_names, with_overrides


def configure(parser: argparse.ArgumentParser) -> None:
    parser.description = "Train the whole-body diffusion-transformer policy on recorded demonstrations."
    parser.epilog = "Multi-GPU: torchrun --nproc_per_node N -m panovine train ... (DistributedDataParallel)."
    parser.add_argument("--preset", default="sim-small", help=f"config preset ({', '.join(preset_names())}) or a YAML file; default sim-small")
    parser.add_argument("--data", help="demonstration store (zarr directory) written by `panovine sim collect` or the recorder")
    parser.add_argument("--out", required=True, help="run directory: checkpoint in OUT/latest, log in OUT/log.jsonl")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE", help="override a config value, e.g. --set train.epochs=10 (repeatable)")
    parser.add_argument("--seed", type=seed_arg, help="random seed (same as --set train.seed=N)")
    parser.add_argument("--resume", action="store_true", help="continue the run in --out from its latest checkpoint (its config, plus --set)")
    parser.add_argument("--device", help="torch device, e.g. cpu or cuda:1 (default: the local GPU if any, else cpu)")
    parser.add_argument("--threads", type=positive_int_arg, help="torch CPU threads (default: torch's choice; 1 avoids thrashing on a busy or shared CPU)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--print-config", action="store_true", help="print the resolved config as YAML and exit")
    add_rerun_arguments(parser)
    parser.set_defaults(func=run)


def _resolve_config(args: argparse.Namespace):
    overrides = list(args.overrides)
    if args.data is not None:
        overrides.append(f"data.store={args.data}")
    if args.seed is not None:
        overrides.append(f"train.seed={args.seed}")
    if args.resume:
        from panovine.policy.checkpoint import read_info
        from panovine.policy.training import LATEST

        latest = Path(args.out) / LATEST
        if not (latest / "config.json").is_file():
            raise CommandError(f"{args.out}: nothing to resume (no {LATEST}/config.json)")
        return with_overrides(read_info(latest).config, overrides)
    return load_config(args.preset, overrides)


def check_run_dir(out: Path) -> None:
    """The run directory takes the checkpoint, the log and the curves, checked before the data loads."""
    output_arg("--out", out / "log.jsonl" if out.is_dir() else out, directory=not out.is_dir(), parents=True)


def run(args: argparse.Namespace) -> int:
    from panovine.app.data_cli import verified_store

    config = _resolve_config(args)
    if args.print_config:
        print(yaml.safe_dump(config.to_dict(), sort_keys=False), end="")
        return 0
    if args.device is not None:
        check_device(args.device)
    check_run_dir(Path(args.out))
    check_rerun_arguments(args)
    if config.data.store is not None:  # every row and frame it will train on, before the first epoch
        try:
            verified_store(Path(config.data.store), cameras=config.data.cameras)
        except ValueError as err:
            raise CommandError(f"data.cameras: {err}") from None
    if args.threads is not None:
        import torch

        torch.set_num_threads(args.threads)
    from panovine.policy.training import CURVES, train

    curves = None
    if wants_view(args):
        from panovine.app.rerun_view import TrainingCurves

        curves = TrainingCurves(args, f"train {args.out}")
    try:
        result = train(config, args.out, resume=args.resume, device=args.device, progress=not args.no_progress,
                       on_epoch=curves)
    finally:
        if curves is not None:
            curves.close()
    val = "n/a" if result.val_loss is None else f"{result.val_loss:.4f}"
    print(
        f"checkpoint {result.checkpoint}: {result.steps} steps, {result.epochs} epochs, "
        f"train loss {result.train_loss:.4f}, validation loss {val}, {result.samples_per_s:.1f} samples/s; "
        f"curves in {Path(args.out) / CURVES}"
    )
    return 0
