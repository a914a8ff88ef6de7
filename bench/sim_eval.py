"""The paper's comparison in the simulator, with the rows that show whether a policy sees, from scratch
(on 2 CPU cores about 100 minutes, estimated from its jobs' times: the reach column alone took 38,
and the course's takeover chain is the long pole; policy/README, "The bench again, from scratch", has
each job's time).

1. collect scripted-expert demonstrations of `course` and `reach` (`panovine sim collect`, layouts cycled
   through every scene option, so the demonstrations are balanced over the scene);
2. train one policy per method and task (`panovine train --preset sim-cnn`);
3. evaluate every method on the same held-out seeds (`panovine eval`, seeds never used for
   demonstrations, layouts cycled, only the options demonstrations saw) as soon as it is trained; the
   reach task's held-out object is a row of its own;
4. write the table (method x task -> successes / rollouts, the 95% Wilson interval, failures by kind) as
   markdown, as `bench/results/sim_eval.json` (with the command, the git commit and the wall time) and
   as a bar chart, then print one JSON line.

Methods:
- expert: the scripted expert itself on the evaluation seeds (what the demonstrations show);
- ours: the vision policy (19 cameras, steering/growth rebalancing, decision oversampling, the auxiliary
  placement/side loss; on reach the latest proprioception, on course the last two with Fourier
  features and the loss head's belief as a token);
- ours, every frame black: the same checkpoint, blind. A policy that sees must fall well below ours;
- ours, held-out object (reach): the object no demonstration showed;
- ours + expert takeover: correction data. Ours drives a fresh set of demonstration seeds and the
  scripted expert takes over (`panovine sim collect --takeover`): on reach at a time drawn per seed, on
  the course at a moment drawn in the 30 s before ours' failure began (`--takeover-rewind`), from where
  the expert finds its way on; the same training runs again on the demonstrations plus these
  recoveries (one DAgger-style round). It is shown blind as well;
- no rebalancing (course) and single camera (reach): the paper's ablations of ours;
- replay: the first demonstration's actions, open loop (the paper's trajectory-replay baseline);
- privileged: the same model and training, given the scene vector (choices, offsets, object positions)
  instead of any camera: what a policy that knew the layout reaches (an upper bound);
- proprio only: the same without any camera: what the body state alone allows (a lower bound).

    .venv/bin/python bench/sim_eval.py              # full run, outputs in out/sim_eval/ and bench/results/
    .venv/bin/python bench/sim_eval.py --quick      # smoke run: tiny model, 2-s scenes, a minute

Jobs run as subprocesses, `--jobs` at a time, one torch thread each; with --jobs 1 they run one after
the other in this process. Finished stores, trainings and evaluations are reused when the output
directory already holds them (`--fresh` starts over).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import shutil
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

TASKS = ("course", "reach")
SEED_BASE = 1000  # evaluation seeds; demonstrations use 0..N-1
TAKEOVER_SEED_BASE = 500  # the seeds of expert-takeover episodes: neither demonstrations nor evaluation
# Runs stop at --train-steps with the cosine LR schedule laid over this many epochs, i.e. still near its
# peak: how policy/README's ladder was measured. (No pass over a store before it exists: the takeover
# row's store is collected in its chain.)
SCHEDULE_EPOCHS = 100
# Takeover episodes per task, how the handover is drawn and over how many seconds. Reach: in the first
# 10 s, where its policy turns (its expert episodes take about 12 s). Course: in the 30 s before the
# policy's failure began (the policy drives the whole episode; nothing is recorded where it succeeds): on
# the privileged bound one such round lifted 15/120 to 29/120, where handovers drawn over the first
# 60-80 s took two rounds for about as much (policy/README, "Turns made while growing").
TAKEOVER = {"course": (60, "--takeover-rewind", 30.0), "reach": (120, "--takeover-within", 10.0)}
AUX_CHOICE = {"course": "end_side", "reach": "placement"}  # what the auxiliary loss predicts
# On top of OURS per task. Course: the last two proprioception steps; with the latest alone the policy
# never stopped growing for the first turn (wrong branch 14/20, when the expert stood for its turns):
# the stop is a change of mode at the same state, and two steps show the mode. And the auxiliary head's
# belief as a token (`model.aux_token`): on demonstrations plus corrections it finished 18/40 and 17/40
# (training seeds 0, 1) against 8/40 without; on the 40 demonstrations alone 4/40 against 6/40, within
# chance (policy/README, "The belief token, a second training seed"). And Fourier features of the
# proprioception (`model.proprio_fourier=8`): on the 40 demonstrations the privileged bound finished
# 15/120 against 8/120 and fell into the gap 11 times against 47, ours 10/80 against 5/60 (policy/README,
# "Fourier features of the proprioception"); the rows without cameras and without rebalancing get it too.
OURS_FOR_TASK = {"course": ("model.proprio_history=2", "model.aux_token=true", "model.proprio_fourier=8"), "reach": ()}
RESULTS = Path(__file__).parent / "results"


@dataclass(frozen=True)
class Method:
    name: str
    label: str
    tasks: tuple[str, ...] = TASKS
    train: tuple[str, ...] | None = None  # overrides on top of OURS; None: nothing to train
    uses: str | None = None  # the method whose checkpoint this one evaluates
    eval_flags: tuple[str, ...] = ()
    cost: int = 0  # relative training time, to start the longest chains first
    corrects: str | None = None  # trained on the demonstrations plus the expert taking over from this method's policy


# Ours: what the levers measured in policy/README give together.
OURS = ("model.proprio_history=1", "model.image_history=1", "model.aux_loss_weight=1.0", "data.decisive_weight=10",
        "augment.shift=0.0625")
BLIND = ("data.cameras=[]", "model.aux_loss_weight=0", "model.aux_token=false")  # ours' levers less sight
METHODS = (
    Method("expert", "expert (scripted)"),
    Method("ours", "ours", train=(), cost=5),
    Method("ours_black_frames", "ours, every frame black", uses="ours", eval_flags=("--black-frames",)),
    Method("ours_held_out_object", "ours, held-out object", tasks=("reach",), uses="ours", eval_flags=("--pick", "target_kind=panel")),
    Method("takeover", "ours + expert takeover (DAgger-style)", train=(), corrects="ours", cost=5),
    Method("takeover_black_frames", "ours + expert takeover, every frame black", uses="takeover",
           eval_flags=("--black-frames",)),
    Method("no_rebalancing", "no rebalancing", tasks=("course",), train=("data.rebalance_ratio=null", "data.decisive_weight=1"), cost=5),
    Method("single_camera", "single camera", tasks=("reach",), train=("data.cameras=[0]",), cost=2),
    Method("replay", "trajectory replay"),
    Method("privileged", "privileged (scene vector, no camera)", train=(*BLIND, "data.privileged=true"), cost=1),
    Method("proprio_only", "proprioception only", train=BLIND, cost=1),
)
QUICK_MODEL = (  # a model that trains in a second
    "model.emb_dim=32",
    "model.depth=1",
    "model.heads=2",
    "model.encoder.image_size=16",
    "model.encoder.model_kwargs={channels: [8, 8], strides: [2, 2], keypoints: 4}",
    "train.batch_size=8",
    "train.max_steps=2",
    "data.num_workers=0",
    "data.val_fraction=0",
    "data.only_successful=false",  # 2-s demonstrations never reach the goal
)


@dataclass
class Job:
    args: list[str]
    log: Path
    output: Path  # exists once the job has finished
    seconds: float | None = field(default=None)  # None: not run by this bench (its output was there)
    writes: Path | None = None  # written under this name (removed first) and renamed to `output` when done
    starts_from: Path | None = None  # copied to `writes` first: the job appends to it


def names_arg(allowed: set[str]):
    """argparse type: a comma-separated list of names out of `allowed`."""

    def parse(text: str) -> list[str]:
        names = [name.strip() for name in text.split(",") if name.strip()]
        unknown = [name for name in names if name not in allowed]
        if unknown or not names:
            raise argparse.ArgumentTypeError(f"{', '.join(unknown) or 'nothing'}: expected some of {', '.join(sorted(allowed))}")
        return names

    return parse


def run_logged(job: Job, in_process: bool) -> None:
    """Run `panovine ARGS` with its output in the job's log: in this process or as a subprocess (one
    torch thread); a failure stops the bench with the log's tail."""
    job.log.parent.mkdir(parents=True, exist_ok=True)
    if job.writes is not None:
        shutil.rmtree(job.writes, ignore_errors=True)  # what an interrupted bench left
        if job.starts_from is not None:
            shutil.copytree(job.starts_from, job.writes)
    started = time.perf_counter()
    with job.log.open("w") as f:
        if in_process:
            from panovine.app.cli import main as panovine_main

            with contextlib.redirect_stdout(f), contextlib.redirect_stderr(f):
                code = panovine_main(job.args)
        else:
            env = {**os.environ, "OMP_NUM_THREADS": "1"}
            code = subprocess.run([sys.executable, "-m", "panovine", *job.args], stdout=f, stderr=subprocess.STDOUT, env=env).returncode
    job.seconds = round(time.perf_counter() - started, 1)
    if code != 0:
        tail = "".join(job.log.read_text().splitlines(keepends=True)[-15:])
        raise SystemExit(f"failed ({code}): panovine {' '.join(job.args)}\n{tail}")
    if job.writes is not None:
        job.writes.rename(job.output)


def run_chains(chains: list[list[Job]], parallel: int, label: str) -> list[Job]:
    """Each chain's jobs in order, `parallel` chains at a time (the caller orders them longest first);
    jobs whose output exists are skipped (a rerun continues an interrupted bench). Returns every job."""
    todo = [[job for job in chain if not job.output.exists()] for chain in chains]
    todo = [chain for chain in todo if chain]
    print(f"{label}: {sum(map(len, todo))} job(s) in {len(todo)} chain(s), {parallel} at a time", flush=True)

    def run_chain(chain: list[Job]) -> None:
        for job in chain:
            run_logged(job, in_process=parallel == 1)
            print(f"  done in {job.seconds:7.1f} s: panovine {' '.join(job.args[:2])} -> {job.output.name}", flush=True)

    if parallel == 1:
        for chain in todo:
            run_chain(chain)
    else:
        with ThreadPoolExecutor(max_workers=parallel) as pool:
            for future in [pool.submit(run_chain, chain) for chain in todo]:
                future.result()
    return [job for chain in chains for job in chain]


def git_commit() -> str | None:
    try:
        return subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, check=True,
                              cwd=Path(__file__).parent).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return None


def cell(report: dict) -> dict:
    from panovine.plots import wilson_interval

    successes = report["successes"]
    rollouts = report["rollouts"] if "rollouts" in report else report["episodes"]  # eval / sim expert reports
    low, high = wilson_interval(successes, rollouts)
    return {"successes": successes, "rollouts": rollouts, "success_rate": successes / max(rollouts, 1),
            "ci95": [round(low, 3), round(high, 3)], "failures": report["failures"]}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="out/sim_eval", help="working directory (default out/sim_eval)")
    parser.add_argument("--course-demos", type=int, default=40, help="expert demonstrations of course (default 40)")
    parser.add_argument("--reach-demos", type=int, default=180, help="expert demonstrations of reach (default 180)")
    parser.add_argument("--seeds", type=int, default=20, help="evaluation rollouts per method and task (default 20)")
    parser.add_argument("--train-steps", type=int, default=4000, help="optimiser steps per model (default 4000)")
    parser.add_argument("--image-size", type=int, default=64, help="recorded view size (default 64)")
    parser.add_argument("--jobs", type=int, default=None, help="subprocesses at a time (default 2, one per core; --quick: 1, in this process)")
    parser.add_argument("--quick", action="store_true", help="smoke run: tiny model, 2-s scenes, 2 demos, 1 seed, all in this process")
    parser.add_argument("--methods", type=names_arg({m.name for m in METHODS}), default=[m.name for m in METHODS],
                        help="only these rows, comma-separated (default all; what they use is trained too)")
    parser.add_argument("--tasks", type=names_arg(set(TASKS)), default=list(TASKS), help="only these tasks, comma-separated (default all)")
    parser.add_argument("--fresh", action="store_true", help="delete --out first instead of reusing finished jobs")
    parser.add_argument("--videos", type=Path, default=None, metavar="DIR",
                        help="at the end, record one success and one failure of every policy row (and replay) as mp4 in DIR")
    parser.add_argument("--results", type=Path, default=None,
                        help=f"where the JSON and the chart go (default {RESULTS}; --quick: inside --out)")
    args = parser.parse_args()
    command = " ".join([Path(sys.argv[0]).as_posix(), *sys.argv[1:]])

    if args.jobs is None:
        args.jobs = 1 if args.quick else 2
    # Jobs that run in this process may render: torch (triton) and torchvision must load before the
    # renderer makes its EGL context (the other order segfaults with llvmpipe).
    import panovine.policy.training  # noqa: F401

    out = Path(args.out)
    if args.fresh and out.exists():
        shutil.rmtree(out)
    results_dir = args.results or (out if args.quick else RESULTS)
    results_dir.mkdir(parents=True, exist_ok=True)
    from panovine.outputs import check_output

    for name in ("sim_eval.json", "sim_eval.md", "sim_eval.png"):  # written at the end of an hour of work: writable now
        check_output(results_dir / name)
    if args.videos is not None:
        check_output(args.videos, directory=True, parents=True)
    demos = {"course": 2, "reach": 2} if args.quick else {"course": args.course_demos, "reach": args.reach_demos}
    seeds, size = (1, 32) if args.quick else (args.seeds, args.image_size)
    if args.quick:
        from panovine.sim.scenes import write_scene_with_time_limit

        scenes = {task: str(write_scene_with_time_limit(task, 2.0, out)) for task in TASKS}
    else:
        scenes = {task: task for task in TASKS}
    started = time.perf_counter()

    # 1. demonstrations, one task after the other, each spread over the workers
    stores = {task: out / f"{task}.zarr" for task in TASKS}
    jobs = []
    for task in args.tasks:
        partial = stores[task].with_name(stores[task].name + ".partial")  # renamed once complete
        collect = Job(["sim", "collect", "--task", scenes[task], "--episodes", str(demos[task]), "--out", str(partial),
                       "--size", f"{size}x{size}", "--workers", str(args.jobs)], out / "logs" / f"collect_{task}.log", stores[task],
                      writes=partial)
        jobs += run_chains([[collect]], 1, f"collect {task}")
    collect_s = time.perf_counter() - started

    # 2.-3. train each method, then evaluate it (and the rows that use its checkpoint) on the same seeds
    seed_range = f"{SEED_BASE}-{SEED_BASE + seeds - 1}"
    result = {(m.name, task): out / "results" / f"{m.name}_{task}.json" for m in METHODS for task in m.tasks}
    run_dir = {(m.name, task): out / "runs" / f"{m.name}_{task}" for m in METHODS for task in m.tasks if m.train is not None}
    chains = []

    def selected(method: Method, task: str) -> bool:
        return method.name in args.methods and task in args.tasks

    def evaluation_job(method: Method, task: str) -> Job:
        return evaluation(method, task, scenes[task], stores[task], run_dir, seed_range, seeds, result, out, args.quick)

    def training_and_rows(method: Method, task: str, store: Path) -> list[Job]:
        """Train `method` on `store`, then evaluate it and the selected rows that use its checkpoint."""
        jobs = []
        if method.train is not None:
            run = run_dir[(method.name, task)]
            if not (run / "latest" / "config.json").is_file():
                shutil.rmtree(run, ignore_errors=True)  # an unfinished run of an earlier bench
            overrides = [*OURS, f"data.aux_choice={AUX_CHOICE[task]}", *OURS_FOR_TASK[task], *method.train,
                         *(QUICK_MODEL if args.quick else ())]
            if not args.quick:
                overrides += [f"train.max_steps={args.train_steps}", f"train.epochs={SCHEDULE_EPOCHS}"]
            train = ["train", "--preset", "sim-cnn", "--data", str(store), "--out", str(run), "--threads", "1", "--no-progress"]
            for override in overrides:
                train += ["--set", override]
            jobs.append(Job(train, out / "logs" / f"train_{method.name}_{task}.log", run / "latest" / "config.json"))
        for row in [method, *(m for m in METHODS if m.uses == method.name and task in m.tasks)]:
            if selected(row, task):
                jobs.append(evaluation_job(row, task))
        return jobs

    def needed(method: Method, task: str) -> bool:
        """A selected row is `method`'s, or uses or corrects its checkpoint (and so on down)."""
        return selected(method, task) or any(needed(m, task) for m in METHODS
                                             if (m.uses == method.name or m.corrects == method.name) and task in m.tasks)

    for method in sorted(METHODS, key=lambda m: m.cost, reverse=True):
        for task in method.tasks:
            if method.uses is not None or method.corrects is not None or not needed(method, task):
                continue  # in the chain of the method it uses or corrects, or not asked for
            chain = training_and_rows(method, task, stores[task])
            for corrector in (m for m in METHODS if m.corrects == method.name and task in m.tasks and needed(m, task)):
                # The demonstrations plus the expert's recoveries: collect appends to a copy of the demo store.
                aggregate = out / f"{task}_{corrector.name}.zarr"
                partial = aggregate.with_name(aggregate.name + ".partial")
                episodes, handover, seconds = TAKEOVER[task]
                if args.quick:
                    episodes, seconds = 2, 1.0
                # As many workers as the bench has jobs: the course's chain is the bench's long pole, and
                # whatever still runs beside it takes turns on the cores instead of waiting for it.
                chain.append(Job(["sim", "collect", "--task", scenes[task], "--episodes", str(episodes),
                                  "--seed-start", str(TAKEOVER_SEED_BASE), "--size", f"{size}x{size}", "--workers", str(args.jobs),
                                  "--takeover", str(run_dir[(method.name, task)] / "latest"), "--out", str(partial),
                                  handover, str(seconds)],
                                 out / "logs" / f"collect_{corrector.name}_{task}.log", aggregate, writes=partial,
                                 starts_from=stores[task]))
                chain += training_and_rows(corrector, task, aggregate)
            chains.append(chain)
    train_started = time.perf_counter()
    jobs += run_chains(chains, args.jobs, "train and evaluate")
    train_and_eval_s = time.perf_counter() - train_started

    # 4. the table, the JSON, the chart: every cell finished in --out, by this run or an earlier one
    cells = {key: cell(json.loads(path.read_text())) for key, path in result.items() if path.is_file()}
    lines = ["| method | " + " | ".join(TASKS) + " |", "|---|" + "---|" * len(TASKS)]
    for method in METHODS:
        row = []
        for task in TASKS:
            c = cells.get((method.name, task))
            if c is None:
                row.append("—")
                continue
            failures = ", ".join(f"{k} {v}" for k, v in c["failures"].items())
            row.append(f"{c['successes']}/{c['rollouts']} [{c['ci95'][0]:.2f}, {c['ci95'][1]:.2f}]" + (f" ({failures})" if failures else ""))
        lines.append(f"| {method.label} | " + " | ".join(row) + " |")
    table = "\n".join(lines)
    print(table)
    wall = round(time.perf_counter() - started, 1)
    report = {
        "command": command,
        "git_commit": git_commit(),
        "wall_s": wall,
        "collect_s": round(collect_s, 1),
        "train_and_eval_s": round(train_and_eval_s, 1),
        # Where a rerun reused finished jobs, the wall time is not that of the whole table: each job's own
        # seconds, or null where this run found its output already there.
        "jobs": {job.output.relative_to(out).as_posix(): job.seconds for job in jobs},
        "rollouts_per_cell": seeds,
        "evaluation_seeds": seed_range,
        "demonstrations": demos,
        "image_size": size,
        "train_steps": {f"{m}_{t}": json.loads((run / "latest" / "config.json").read_text())["step"] for (m, t), run in run_dir.items()
                        if (run / "latest" / "config.json").is_file()},
        "quick": args.quick,
        "methods": {m.name: m.label for m in METHODS},
        "tasks": {task: {m.name: cells[(m.name, task)] for m in METHODS if (m.name, task) in cells} for task in TASKS},
    }
    from panovine.outputs import staged
    from panovine.plots import SuccessCount, plot_success_rates

    with staged(results_dir / "sim_eval.json") as partial:
        partial.write_text(json.dumps(report, indent=2) + "\n")
    with staged(results_dir / "sim_eval.md") as partial:
        partial.write_text(table + "\n")
    counts = [SuccessCount(m.label, task, cells[(m.name, task)]["successes"], cells[(m.name, task)]["rollouts"])
              for task in TASKS for m in METHODS if (m.name, task) in cells]
    plot_success_rates(counts, results_dir / "sim_eval.png", title=f"simulated benchmark, {seeds} rollouts per cell, 95% intervals")
    if args.videos is not None:
        asked = [(m, task) for m in METHODS for task in m.tasks if selected(m, task) and m.name != "expert"]
        videos = video_jobs(asked, evaluation_job, out)
        run_chains([[job] for job, _ in videos], args.jobs, "videos")
        for job, name in videos:
            copy_video(job, name, args.videos)
    print(json.dumps({f"{task}_{name}": c["success_rate"] for task, row in report["tasks"].items() for name, c in row.items()}
                     | {"wall_s": wall, "rollouts_per_cell": seeds}))


def evaluation(method: Method, task: str, scene: str, store: Path, run_dir: dict, seed_range: str, seeds: int,
               result: dict, out: Path, quick: bool) -> Job:
    """The job that fills `result[(method, task)]`."""
    output = result[(method.name, task)]
    log = out / "logs" / f"eval_{method.name}_{task}.log"
    if method.name == "expert":
        return Job(["sim", "expert", "--task", scene, "--seed-start", str(SEED_BASE), "--episodes", str(seeds),
                    "--layouts", "cycle", "--json", "--out", str(output)], log, output)
    held_out = "--pick" in method.eval_flags  # the held-out object: the one row that draws it
    common = ["--task", scene, "--seeds", seed_range, "--cycle-layouts", "--out", str(output), "--threads", "1", "--no-progress",
              *(() if held_out else ("--seen-only",)), *method.eval_flags]
    if method.name == "replay":
        return Job(["eval", "--replay", str(store), *(["--replay-episode", "0"] if quick else []), *common], log, output)
    checkpoint = run_dir[(method.uses or method.name, task)] / "latest"
    return Job(["eval", str(checkpoint), *common], log, output)


def video_jobs(rows: list[tuple[Method, str]], evaluation_job, out: Path) -> list[tuple[Job, str]]:
    """Rerun the first successful and the first failed seed of each row (the expert's episodes are the
    contact sheets instead) with a video: the row's evaluation job on one seed. Each with its video's
    name, TASK_METHOD."""
    jobs = []
    for method, task in rows:
        evaluated = evaluation_job(method, task)
        per_rollout = json.loads(evaluated.output.read_text())["per_rollout"]
        name = method.name
        for success in (True, False):
            seed = next((r["seed"] for r in per_rollout if r["success"] == success), None)
            if seed is None:
                continue
            folder = out / "videos" / f"{name}_{task}_seed{seed}"
            args = list(evaluated.args)
            args[args.index("--seeds") + 1] = str(seed)
            args[args.index("--out") + 1] = str(folder / "report.json")
            job = Job([*args, "--video", str(folder)], out / "logs" / f"video_{name}_{task}_seed{seed}.log", folder / "report.json")
            jobs.append((job, f"{task}_{name}"))
    return jobs


def copy_video(job: Job, name: str, videos: Path) -> None:
    """Copy a rerun's mp4 to VIDEOS/NAME_{success,failure}_seedS.mp4, named by the rerun's own outcome."""
    (rollout,) = json.loads(job.output.read_text())["per_rollout"]
    videos.mkdir(parents=True, exist_ok=True)
    outcome = "success" if rollout["success"] else "failure"
    shutil.copyfile(rollout["video"], videos / f"{name}_{outcome}_seed{rollout['seed']}.mp4")


if __name__ == "__main__":
    main()
