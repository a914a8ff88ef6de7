"""`panovine eval`: closed-loop rollouts of a policy checkpoint (or an open-loop replay) in the simulator.

    panovine eval runs/course/latest --task course --seeds 1000-1019 --out results/course.json
    panovine eval runs/reach/latest --task reach --seeds 1000-1019 --video videos/
    panovine eval --replay data/course.zarr --task course --seeds 1000-1019      # replay baseline

The no-rebalancing and single-camera baselines are checkpoints trained with
`--set data.rebalance_ratio=null` and `--set data.cameras=[0]`; they evaluate with the same command.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from panovine.app.arguments import UsageError, add_execute_steps_argument, check_device, note, output_arg, pick_arg, positive_int_arg, seed_arg
from panovine.app.rerun_view import RerunListener, add_rerun_arguments, check_rerun_arguments, open_view
from panovine.outputs import staged


def parse_seeds(text: str) -> list[int]:
    """'1000-1009', '3,5,8' or a mix ('0-2,7'); seeds are whole numbers from 0."""
    seeds: list[int] = []
    try:
        for part in text.split(","):
            low, dash, high = part.strip().partition("-")
            first, last = int(low), int(high) if dash else int(low)
            if last < first:
                raise ValueError
            seeds.extend(range(first, last + 1))
    except ValueError:
        raise UsageError(f"--seeds {text!r}: expected seeds (whole numbers from 0) and ranges like 1000-1009 or 3,5,8") from None
    if len(set(seeds)) != len(seeds):
        raise UsageError(f"--seeds {text!r}: a seed appears twice")
    return seeds


def configure(parser: argparse.ArgumentParser) -> None:
    parser.description = "Evaluate a policy checkpoint in closed loop in the simulator (success rate, failure reasons, videos)."
    parser.add_argument("checkpoint", nargs="?", help="checkpoint directory (RUN/latest from `panovine train`)")
    parser.add_argument("--task", required=True, help="scene: course, reach, or a scene YAML path")
    parser.add_argument("--seeds", default="1000-1009", help="rollout seeds, e.g. 1000-1019 or 3,5,8 (default 1000-1009; demos usually use 0..N-1)")
    parser.add_argument("--replay", metavar="STORE", help="baseline: replay a recorded demonstration open loop instead of running a policy")
    parser.add_argument("--replay-episode", type=int, help="episode of --replay to play (default: its first successful one of --task)")
    add_execute_steps_argument(parser)
    parser.add_argument("--black-frames", action="store_true", help="diagnosis: blank every view before the policy sees it (a policy that scores the same has not learned to see)")
    parser.add_argument("--seen-only", action="store_true", help="draw only scene options the demonstrations saw (default: held-out options too, e.g. the unseen object)")
    parser.add_argument("--pick", action="append", default=[], type=pick_arg, metavar="CHOICE=OPTION", help="force a layout option in every rollout, e.g. --pick target_kind=panel (repeatable)")
    parser.add_argument("--cycle-layouts", action="store_true", help="seed S takes layout number S of the scene's cycle through its options (balanced rollouts)")
    parser.add_argument("--no-ema", action="store_true", help="use the raw trained weights instead of the EMA average")
    parser.add_argument("--device", default="cpu", help="torch device for the policy (default cpu)")
    parser.add_argument("--threads", type=positive_int_arg, default=1, help="torch CPU threads (default 1: a small policy's steps are too short to split, and threads fight the renderer)")
    parser.add_argument("--render-backend", default="auto", choices=["auto", "gl", "numpy"], help="simulator renderer")
    parser.add_argument("--video", metavar="DIR", help="write one mp4 of the 19-view grid per rollout into DIR")
    parser.add_argument("--out", metavar="FILE", help="write the report (per rollout and summary) as JSON")
    parser.add_argument("--seed", type=seed_arg, default=0, help="seed of the policy's sampling noise, drawn afresh for each rollout from it and the rollout's seed (default 0)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_rerun_arguments(parser)
    parser.set_defaults(func=run)


def build_controller(args: argparse.Namespace):
    """(controller, method name, image size, control rate) for a checkpoint or a replay."""
    from panovine.policy.checkpoint import weights_note
    from panovine.policy.evaluation import PolicyController, ReplayController
    from panovine.policy.runner import PolicyRunner

    if (args.checkpoint is None) == (args.replay is None):
        raise UsageError("give either a CHECKPOINT or --replay STORE")
    if args.replay is not None:
        from panovine.episodes import EpisodeStore
        from panovine.sim.scenes import SceneSpec

        scene = SceneSpec.load(args.task).name  # a scene file's episodes are recorded under its name
        controller = ReplayController.from_store(args.replay, args.replay_episode, scene)
        return controller, "replay", EpisodeStore(args.replay).meta.image_size, controller.control_hz
    runner = PolicyRunner.from_checkpoint(args.checkpoint, device=args.device, use_ema=not args.no_ema, seed=args.seed)
    note(weights_note(Path(args.checkpoint), not args.no_ema))
    controller = PolicyController(runner, args.execute_steps, black_frames=args.black_frames)
    note(f"each predicted chunk is followed for {controller.execute_steps} of its {runner.policy.action_horizon} steps")
    checkpoint = Path(args.checkpoint).resolve()
    run = checkpoint.parent if checkpoint.name == "latest" else checkpoint  # RUN/latest is named after RUN
    method = run.name + ("_black_frames" if args.black_frames else "")
    return controller, method, runner.info.image_size, runner.info.control_hz


def check_outputs(args: argparse.Namespace) -> None:
    """The report file, the video folder and the Rerun recording, before any rollout (they come at the end
    of long work)."""
    check_rerun_arguments(args)
    if args.out:
        output_arg("--out", args.out, suffixes=(".json",), parents=True)
    if args.video:
        video_dir = Path(args.video)
        # An existing folder must take files; a new one is made (at the first video) where it can be.
        output_arg("--video", video_dir / "probe.mp4" if video_dir.is_dir() else video_dir, directory=not video_dir.is_dir(),
                   parents=True)


def run(args: argparse.Namespace) -> int:
    from panovine.app.evaluation import evaluate

    seeds = parse_seeds(args.seeds)
    import torch

    from panovine.robot_model import RobotModel

    check_device(args.device)
    check_outputs(args)
    torch.set_num_threads(args.threads)
    controller, method, image_size, control_hz = build_controller(args)
    model = RobotModel.load()  # the simulated robot's
    view = open_view(args, f"eval {method} on {args.task}", model.camera_names, model)
    viewer = None if view is None else RerunListener(view)
    try:
        report = evaluate(
            controller, method, args.task, seeds, image_size, control_hz,
            video_dir=Path(args.video) if args.video else None, render_backend=args.render_backend,
            progress=not args.no_progress, listeners=[viewer] if viewer is not None else [],
            held_out=not args.seen_only, picks=dict(args.pick), cycle_layouts=args.cycle_layouts,
        )
    finally:
        if viewer is not None:
            viewer.close()
    failures = ", ".join(f"{reason} {count}" for reason, count in report.failures.items()) or "none"
    print(f"{method} on {args.task}: {report.successes}/{len(report.rollouts)} succeeded ({100 * report.success_rate:.0f}%); failures: {failures}")
    for r in report.rollouts:
        outcome = "success" if r.success else f"failed: {r.failure}"
        latency = "" if r.latency_ms_mean is None else f", {r.latency_ms_mean:.0f} ms/step"
        layout = "".join(f" {choice}={option}" for choice, option in r.layout.items())
        print(f"  seed {r.seed}{layout}: {outcome} after {r.duration_s:.1f} s{latency}")
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        with staged(args.out) as partial:
            partial.write_text(json.dumps(report.to_json(), indent=2) + "\n")
    return 0
