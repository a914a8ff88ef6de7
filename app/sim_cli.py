"""`panovine sim`: the simulated robot from the command line.

    panovine sim view --task course --seed 3 --out views.png [--at 40] [--size 240x320]
    panovine sim sheet --task reach --pick placement=left_far --out sheet.png [--rows 8]
    panovine sim collect --task course --episodes 40 --out data/course.zarr [--workers 2]
    panovine sim expert --task reach --episodes 20 [--replay-from 0] [--json]

`view` runs the scripted expert (to the end of the episode, or to `--at` seconds) and writes the 19
camera views as a labelled grid above a top and a side schematic of the body in the scene.
`sheet` writes a contact sheet: every view at evenly spaced moments of an expert episode, the views that
see the target framed green.
`collect` records expert demonstrations at 15 Hz into a demonstration store (appending if it exists);
with `--takeover CHECKPOINT` a trained policy drives each episode first and the expert takes over at a
time drawn per seed, so the store gains demonstrations of recovering from where the policy goes wrong;
with `--takeover-rewind SECONDS` instead, the policy drives the whole episode and, where it fails, the
episode goes back to a moment drawn in the SECONDS before the failure and the expert takes over there.
`expert` measures the expert's success rate without rendering; with `--replay-from` it instead replays
that seed's expert actions open loop in every episode (the replay baseline).
"""

from __future__ import annotations

import argparse
import functools
import json
import math
import multiprocessing
import shutil
import tempfile
from collections import Counter
from pathlib import Path

import cv2
import numpy as np

from panovine.app.arguments import CommandError, UsageError, image_size_arg, output_arg, pick_arg, positive_int_arg, positive_number, seed_arg
from panovine.app.rerun_view import add_rerun_arguments, check_rerun_arguments, open_listener, wants_view
from panovine.app.robots import RobotSpec, build_robot, store_meta
from panovine.outputs import staged
from panovine.progress import progress_bar
from panovine.robot import CAMERA_IMAGE_SIZE, CONTROL_HZ, LEARNING_IMAGE_SIZE


def configure(parser: argparse.ArgumentParser) -> None:
    actions = parser.add_subparsers(metavar="ACTION")

    view = actions.add_parser("view", help="write the 19 camera views and top/side schematics of an episode to PNG",
                              description="Run the scripted expert and picture one moment of the episode.")
    _scene_arguments(view)
    view.add_argument("--seed", type=seed_arg, default=0, help="episode seed (default 0)")
    view.add_argument("--out", type=Path, default=Path("views.png"), help="PNG to write (default views.png)")
    view.add_argument("--at", type=float, default=None, metavar="SECONDS",
                      help="picture this moment of the episode (default: when the task ends); 0 = the start")
    _size_argument(view, CAMERA_IMAGE_SIZE)
    view.set_defaults(func=run_view)

    sheet = actions.add_parser("sheet", help="write a contact sheet of an expert episode: every view at evenly spaced moments",
                               description="Run the scripted expert and write what every camera sees at ROWS evenly spaced "
                                           "moments, one row each; views with an object of --role in sight are framed green.")
    _scene_arguments(sheet)
    sheet.add_argument("--seed", type=seed_arg, default=0, help="episode seed (default 0)")
    sheet.add_argument("--rows", type=positive_int_arg, default=8, help="moments from the start to the end (default 8)")
    sheet.add_argument("--role", default="target", help="objects whose visibility is marked (default target)")
    sheet.add_argument("--out", type=Path, default=Path("sheet.png"), help="PNG to write (default sheet.png)")
    _size_argument(sheet, LEARNING_IMAGE_SIZE)
    sheet.set_defaults(func=run_sheet)

    collect = actions.add_parser("collect", help="record scripted-expert demonstrations into a store",
                                 description=f"Record expert demonstrations at {CONTROL_HZ:g} Hz into a demonstration store "
                                             "(created, or appended to when it exists).")
    _scene_arguments(collect)
    _episode_arguments(collect, 40)
    collect.add_argument("--out", type=Path, required=True, help="the store (.zarr directory)")
    collect.add_argument("--workers", type=positive_int_arg, default=1, help="parallel processes (default 1)")
    collect.add_argument("--takeover", type=Path, default=None, metavar="CHECKPOINT",
                         help="correction data: this policy drives each episode first and the expert takes over from "
                              "where it left the robot (retracting first to where a body gone astray left its way); "
                              "only the expert's part is recorded")
    handover = collect.add_mutually_exclusive_group()
    handover.add_argument("--takeover-within", type=positive_number, default=None, metavar="SECONDS",
                          help=f"with --takeover: the handover comes at a time drawn per seed in [0, SECONDS) "
                               f"(default {TAKEOVER_WITHIN_S:g})")
    handover.add_argument("--takeover-rewind", type=positive_number, default=None, metavar="SECONDS",
                          help="with --takeover: the policy drives the whole episode; where it fails, the episode goes "
                               "back to a moment drawn per seed in the SECONDS before the failure began and the expert "
                               "takes over from there (nothing is recorded where the policy succeeds)")
    _layout_argument(collect)
    _size_argument(collect, LEARNING_IMAGE_SIZE)
    add_rerun_arguments(collect)
    collect.set_defaults(func=run_collect)

    expert = actions.add_parser("expert", help="measure the scripted expert (or open-loop replay) over seeds",
                                description="Run the scripted expert without rendering over a range of seeds "
                                            "and report success and failure reasons.")
    _scene_arguments(expert)
    _episode_arguments(expert, 20)
    expert.add_argument("--replay-from", type=seed_arg, default=None, metavar="SEED",
                        help="replay this seed's expert actions open loop instead (that seed itself is skipped)")
    _layout_argument(expert)
    expert.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    expert.add_argument("--out", type=Path, default=None, help="also write the JSON report to this file")
    expert.set_defaults(func=run_expert_command)

    render_test = actions.add_parser("render-test", help="render the renderer's fixed test scene with both backends to PNG",
                                     description="Render the renderer's test scene (sim/render_scene.py) with the GL and "
                                                 "the numpy backend, to compare them by eye.")
    _size_argument(render_test, LEARNING_IMAGE_SIZE)
    render_test.add_argument("--out", type=Path, default=Path("render_scene"),
                             help="output path prefix: writes PREFIX_gl.png and PREFIX_numpy.png (default render_scene)")
    render_test.set_defaults(func=run_render_test)


IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")  # what OpenCV writes by the file name


def write_image(path: Path, rgb: np.ndarray) -> None:
    """An RGB image to `path` (checked with `output_arg` before the work), complete or not at all."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with staged(path) as partial:
        if not cv2.imwrite(str(partial), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)):
            raise CommandError(f"cannot write {path}")


def _size_argument(parser: argparse.ArgumentParser, default: tuple[int, int]) -> None:
    parser.add_argument("--size", type=image_size_arg, default=default, metavar="HxW",
                        help=f"view size (default {default[0]}x{default[1]})")


def _episode_arguments(parser: argparse.ArgumentParser, episodes: int) -> None:
    parser.add_argument("--episodes", type=positive_int_arg, default=episodes, help=f"episodes (default {episodes})")
    parser.add_argument("--seed-start", type=seed_arg, default=0,
                        help="seed of the first episode; the others follow it (default 0)")


def _layout_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--layouts", choices=("cycle", "draw"), default="cycle",
                        help="cycle: episode SEED takes layout number SEED of a cycle through every combination of "
                             "the scene's options (balanced episodes; --pick still forces a choice); "
                             "draw: each seed draws its own (default cycle)")


def _scene_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--task", default="course", help="scene name (course, reach) or a scene YAML file (default course)")
    parser.add_argument("--pick", action="append", default=[], type=pick_arg, metavar="CHOICE=OPTION",
                        help="force a layout option, e.g. --pick target_kind=panel (repeatable)")
    parser.add_argument("--held-out", action="store_true",
                        help="also draw options the scene holds out of demonstrations (evaluation)")
    parser.add_argument("--backend", choices=("auto", "gl", "numpy"), default="auto", help="renderer (default auto)")



def _robot(args: argparse.Namespace, seed: int, render: bool, size=LEARNING_IMAGE_SIZE):
    picks = dict(args.pick)
    if getattr(args, "layouts", "draw") == "cycle":
        from panovine.sim.scenes import SceneSpec, cycled_picks

        picks = {**cycled_picks(SceneSpec.load(args.task), seed, demonstration=not args.held_out), **picks}
    return build_robot(RobotSpec("sim", None, task=args.task, seed=seed, image_size=size, render=render,
                                 render_backend=args.backend, demonstration=not args.held_out, picks=picks))


# ----------------------------------------------------------------------------------------- view
def run_view(args: argparse.Namespace) -> int:
    from panovine.app import loop
    from panovine.app.controllers import ExpertDriver
    from panovine.montage import view_grid
    from panovine.sim.schematic import draw_schematics

    output_arg("--out", args.out, suffixes=IMAGE_SUFFIXES, parents=True)
    robot = _robot(args, args.seed, render=True, size=args.size)
    with robot:
        until = robot.spec.time_limit if args.at is None else args.at
        whole_steps = math.floor(until * CONTROL_HZ + 1e-9)
        loop.run(robot, ExpertDriver(), duration=whole_steps / CONTROL_HZ)
        if not robot.task_status().done:
            robot.wait_until(until)  # the rest of the last step, holding the last command
        frames = robot.render()
        labels = [f"{name} {mount.facing}" for name, mount in zip(robot.camera_names, robot.model.cameras)]
        grid = view_grid(frames, labels=labels, columns=7)
        half = grid.shape[1] // 2
        schematic = draw_schematics(robot.scene, robot.physics, width=half, height=int(half * 0.55))
        pad = np.full((schematic.shape[0], grid.shape[1] - schematic.shape[1], 3), 255, np.uint8)
        picture = np.vstack([grid, np.hstack([schematic, pad])])
        write_image(args.out, picture)
        print(f"{args.out}: {robot.spec.name} seed {args.seed} at {robot.now():.1f} s, {robot.task_status()}, "
              f"deployed {robot.physics.length:.2f} m, {int(robot.model.revealed_cameras(robot.physics.length).sum())} "
              f"cameras out, layout {robot.scene.picks}, renderer {robot.render_backend}")
    return 0


def run_sheet(args: argparse.Namespace) -> int:
    from panovine.sim.contact_sheet import contact_sheet

    output_arg("--out", args.out, suffixes=IMAGE_SUFFIXES, parents=True)
    picture = contact_sheet(lambda render: _robot(args, args.seed, render=render, size=args.size), args.rows, args.role)
    write_image(args.out, picture)
    print(f"{args.out}: {args.rows} moments of {args.task} seed {args.seed}")
    return 0


# ----------------------------------------------------------------------------------------- collect
def _record_episode(job: tuple, listeners=()) -> tuple[int, str, dict]:
    """One episode into its own store at `part` (so that parallel workers never share a writer);
    `listeners` (in-process only) see its steps too."""
    from panovine.episodes import EpisodeWriter
    from panovine.app.rollouts import run_expert, run_rewind_takeover, run_takeover

    args, seed, part = job
    robot = _robot(args, seed, render=True, size=args.size)
    draw = np.random.default_rng([seed, 7])
    with robot, EpisodeWriter(part, store_meta(robot)) as writer:
        with writer.episode(task=robot.spec.name, seed=seed) as episode:
            info = {}
            if args.takeover is None:
                result = run_expert(robot, on_step=episode.add, listeners=listeners)
            elif args.takeover_rewind is not None:
                back_s = float(draw.uniform(0.0, args.takeover_rewind))
                rewind = run_rewind_takeover(robot, _takeover_policy(args.takeover), back_s, on_step=episode.add,
                                             listeners=listeners)
                if rewind.expert is None:  # the policy succeeded: nothing to correct
                    episode.discard()
                    return seed, None, {"success": None, "failure": POLICY_SUCCEEDED, "wall": 0.0}
                result = rewind.expert
                info = {"takeover_s": round(rewind.handover_s, 3), "takeover_policy": str(args.takeover),
                        "policy_failure": rewind.policy_status.failure, "policy_trouble_s": round(rewind.trouble_s, 3)}
            else:
                at_s = float(draw.uniform(0.0, args.takeover_within or TAKEOVER_WITHIN_S))
                result = run_takeover(robot, _takeover_policy(args.takeover), at_s, on_step=episode.add, listeners=listeners)
                info = {"takeover_s": round(at_s, 3), "takeover_policy": str(args.takeover)}
                if not result.steps:  # the policy ended the episode before the handover: nothing to learn from
                    episode.discard()
                    return seed, None, {"success": None, "failure": NO_HANDOVER, "wall": result.wall_seconds}
            info = {"failure": result.status.failure, "duration_s": round(result.status.t, 3),
                    "layout": result.picks, "buckles": result.buckles, "renderer": robot.render_backend,
                    "scene_vector": robot.scene_vector().tolist(), **info}
            episode.finish(success=result.status.success, info=info)
    return seed, part, {"success": result.status.success, "failure": result.status.failure, "wall": result.wall_seconds}


NO_HANDOVER = "ended_before_takeover"  # a takeover episode the policy ended first: nothing recorded
POLICY_SUCCEEDED = "policy_succeeded"  # a rewind takeover the policy succeeded: nothing recorded
TAKEOVER_WITHIN_S = 12.0


@functools.lru_cache(maxsize=1)
def _takeover_policy(checkpoint: Path):
    """The policy a collect worker's episodes start with (loaded once per worker process)."""
    import torch

    from panovine.policy.evaluation import PolicyController
    from panovine.policy.runner import PolicyRunner

    torch.set_num_threads(1)
    return PolicyController(PolicyRunner.from_checkpoint(checkpoint, device="cpu"))


def run_collect(args: argparse.Namespace) -> int:
    from panovine.episodes import EpisodeStore, EpisodeWriter

    seeds = list(range(args.seed_start, args.seed_start + args.episodes))
    if args.workers > 1 and wants_view(args):
        raise UsageError("--rerun and --rerun-save show one episode after another: use --workers 1")
    output_arg("--out", args.out, directory=True, parents=True)
    check_rerun_arguments(args)
    if args.takeover is None and (args.takeover_within is not None or args.takeover_rewind is not None):
        raise UsageError("--takeover-within and --takeover-rewind need --takeover CHECKPOINT")
    if args.takeover is not None:
        _takeover_policy(args.takeover)  # a checkpoint that does not load fails here, before any episode
    probe = _robot(args, seeds[0], render=False, size=args.size)
    meta = store_meta(probe)
    try:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        writer = EpisodeWriter(args.out, meta)
    except OSError as err:
        raise CommandError(f"{args.out}: {err.strerror or err}") from None
    # Workers record into stores of their own here (scratch, not an output: removed however it ends).
    parts = Path(tempfile.mkdtemp(prefix=f".{args.out.name}.", suffix=".parts", dir=args.out.parent))
    jobs = [(args, seed, str(parts / f"seed_{seed}.zarr")) for seed in seeds]
    outcomes = Counter()
    viewer = open_listener(args, f"sim collect {probe.spec.name}", probe)
    try:
        with writer, progress_bar(total=len(jobs), desc=f"collect {probe.spec.name}", unit="episode") as bar:
            done: dict[int, str] = {}
            next_seed = 0

            def commit_ready() -> None:
                # Episodes go into the store in seed order, whatever order the workers finish in.
                nonlocal next_seed
                while next_seed < len(seeds) and seeds[next_seed] in done:
                    part = done.pop(seeds[next_seed])
                    if part is not None:  # None: nothing recorded (a takeover that never came)
                        writer.copy_episode(EpisodeStore(part), 0)
                        shutil.rmtree(part, ignore_errors=True)
                    next_seed += 1

            def record(result) -> None:
                seed, part, summary = result
                done[seed] = part
                outcomes["success" if summary["success"] else summary["failure"]] += 1
                bar.set_postfix(success=f"{outcomes['success']}/{sum(outcomes.values())}")
                bar.update()
                commit_ready()

            if args.workers == 1:
                for job in jobs:
                    record(_record_episode(job, [viewer] if viewer is not None else []))
            else:
                with multiprocessing.get_context("spawn").Pool(args.workers) as pool:
                    for result in pool.imap_unordered(_record_episode, jobs):
                        record(result)
    finally:
        shutil.rmtree(parts, ignore_errors=True)
        if viewer is not None:
            viewer.close()
    summary = ", ".join(f"{k}: {v}" for k, v in sorted(outcomes.items()))
    recorded = len(seeds) - outcomes[NO_HANDOVER] - outcomes[POLICY_SUCCEEDED]
    print(f"{args.out}: recorded {recorded} {probe.spec.name} episode(s) (seeds {seeds[0]}..{seeds[-1]}); {summary}")
    return 0


# ----------------------------------------------------------------------------------------- expert
def run_expert_command(args: argparse.Namespace) -> int:
    from panovine.app.rollouts import replay, run_expert
    if args.out is not None:
        output_arg("--out", args.out, suffixes=(".json",))

    seeds = [s for s in range(args.seed_start, args.seed_start + args.episodes) if s != args.replay_from]
    actions = None
    if args.replay_from is not None:
        source = run_expert(_robot(args, args.replay_from, render=False))
        if not source.status.success:
            raise CommandError(f"the expert failed seed {args.replay_from} ({source.status.failure}); replay a success")
        actions = source.actions
    results = []
    for seed in progress_bar(seeds, desc="replay" if actions is not None else "expert", unit="episode", enabled=not args.json):
        robot = _robot(args, seed, render=False)
        results.append(replay(robot, actions) if actions is not None else run_expert(robot))
    successes = sum(r.status.success for r in results)
    reasons = Counter(r.status.failure for r in results if not r.status.success)
    report = {
        "task": results[0].task if results else args.task,
        "mode": "replay" if actions is not None else "expert",
        "replay_from": args.replay_from,
        "episodes": len(results),
        "successes": successes,
        "success_rate": successes / max(len(results), 1),
        "failures": dict(reasons),
        "mean_episode_s": float(np.mean([r.status.t for r in results])) if results else 0.0,
        "per_seed": {r.seed: ("success" if r.status.success else r.status.failure) for r in results},
    }
    if args.out is not None:
        from panovine.outputs import staged

        with staged(args.out) as partial:
            partial.write_text(json.dumps(report, indent=2) + "\n")
    if args.json:
        print(json.dumps(report))
    else:
        for r in results:
            print(f"seed {r.seed:4d}  {str(r.status):32s} layout {r.picks}")
        print(f"{report['mode']} on {report['task']}: {successes}/{len(results)} succeeded "
              f"({100 * report['success_rate']:.0f}%); failures {dict(reasons) or 'none'}")
    return 0


# ----------------------------------------------------------------------------------------- render-test
def run_render_test(args: argparse.Namespace) -> int:
    import time

    from panovine.montage import view_grid
    from panovine.sim.backends import make_renderer
    from panovine.sim.render_scene import demo_scene

    primitives, tubes, cameras = demo_scene()
    for backend in ("gl", "numpy"):
        output_arg("--out", args.out.with_name(f"{args.out.name}_{backend}.png"), parents=True)
    for backend in ("gl", "numpy"):
        try:
            renderer = make_renderer(*args.size, backend=backend)
        except RuntimeError as err:
            print(f"{backend}: {err}")
            continue
        with renderer:
            start = time.perf_counter()
            frames = renderer.render(primitives, tubes, cameras)
            elapsed = time.perf_counter() - start
        path = args.out.with_name(f"{args.out.name}_{backend}.png")
        write_image(path, view_grid(frames))
        print(f"{backend}: {elapsed * 1e3:.1f} ms (first frame) -> {path}")
    return 0
