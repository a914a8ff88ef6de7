"""`panovine data`: look at demonstration stores, and share them.

    panovine data info data/course.zarr [--json]
    panovine data check data/course.zarr [--json]       # every frame verified; exit 1 naming damaged episodes
    panovine data video data/course.zarr --episode 0 [--out ep0.mp4|ep0.gif] [--fps 15] [--every 1]
    panovine data merge data/all.zarr data/part0.zarr data/part1.zarr
    panovine data view data/course.zarr [--episode 3] [--rerun-save course.rrd]     # Rerun (app/rerun_view.py)
    panovine data export data/course.zarr --format lerobot out/course [--codec h264|av1|mjpeg]
    panovine data import --format lerobot out/course data/imported.zarr          # panovine/lerobot_format.py

`info` checks the store's structure (index, array lengths, frame files) and exits 1 on a damaged one;
`check` also reads every frame (checksums) and row; `video`, `view` and `export` check their episodes and
`merge` its inputs the same way before they start. Every output (video, merged store, recording, dataset,
imported store) is written under a temporary name, renamed when complete, and its path is checked first.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np

from panovine.app.arguments import CommandError, UsageError, episode_arg, note, output_arg, positive_int_arg, \
    positive_number
from panovine.episodes import EpisodeStore, StoreError, merge_stores, merging_path
from panovine.montage import view_grid
from panovine.outputs import staged
from panovine.progress import progress_bar
from panovine.store_check import StoreReport, check_store

VIDEO_SUFFIXES = (".mp4", ".gif")


def configure(parser: argparse.ArgumentParser) -> None:
    actions = parser.add_subparsers(metavar="ACTION")

    info = actions.add_parser(
        "info",
        help="summarise a store: episodes, frames, duration, tasks, seeds, success, cameras, size",
        description="Summarise a demonstration store.",
    )
    info.add_argument("path", type=Path, help="the store (a .zarr directory)")
    info.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    info.set_defaults(func=run_info)

    _configure_check(actions)

    video = actions.add_parser(
        "video",
        help="write one episode's 19-view grid over time as mp4 or gif",
        description="Write one episode as a video of all camera views side by side.",
    )
    video.add_argument("path", type=Path, help="the store (a .zarr directory)")
    video.add_argument("--episode", type=episode_arg, default=0, help="episode index (default 0)")
    video.add_argument("--out", type=Path, help="output .mp4 or .gif (default STORE_episodeNNN.mp4 in the current folder)")
    video.add_argument("--fps", type=positive_number, help="frames per second of the video (default: real time, the control rate / --every)")
    video.add_argument("--every", type=positive_int_arg, default=1, help="use every Nth recorded step (default 1; try 3 for a small gif)")
    video.add_argument("--columns", type=positive_int_arg, default=7, help="views per row of the grid (default 7)")
    video.set_defaults(func=run_video)

    merge = actions.add_parser(
        "merge",
        help="append every episode of one or more stores to another (created if missing); idempotent",
        description="Append every episode of the input stores, in order, to OUT (created if missing), except "
        "the episodes OUT already holds: running it twice is running it once, and an interrupted merge "
        "completes when run again. The inputs are checked first (as `data check` does); a new OUT appears "
        "only when complete. All stores must have the same camera layout and control rate; JPEGs are "
        "copied, not re-encoded.",
    )
    merge.add_argument("out", type=Path, help="the store to append to")
    merge.add_argument("inputs", type=Path, nargs="+", help="stores whose episodes are copied")
    merge.set_defaults(func=run_merge)

    _configure_view(actions)
    _configure_exchange(actions)


def _check_episode(store: EpisodeStore, episode: int) -> None:
    if episode >= store.num_episodes:
        raise UsageError(f"--episode {episode} out of range: the store has episodes 0-{store.num_episodes - 1}")


def _open(path: Path) -> EpisodeStore:
    try:
        return EpisodeStore(path)
    except StoreError as err:
        raise CommandError(str(err)) from None


def _size_on_disk(path: Path) -> int:
    total = 0
    for folder, _, files in os.walk(path):
        total += sum(os.path.getsize(os.path.join(folder, name)) for name in files)
    return total


def _compact_ranges(numbers: list[int]) -> str:
    """[0, 1, 2, 5, 7, 8] -> '0-2, 5, 7-8'."""
    parts, values = [], sorted(set(numbers))
    start = prev = None
    for value in [*values, None]:
        if start is not None and value is not None and value == prev + 1:
            prev = value
            continue
        if start is not None:
            parts.append(str(start) if start == prev else f"{start}-{prev}")
        start = prev = value
    return ", ".join(parts)


def summarize(store: EpisodeStore) -> dict:
    """Everything `data info` reports, as JSON-ready values."""
    meta = store.meta
    tasks: dict[str, dict] = {}
    for ep in store.episodes:
        entry = tasks.setdefault(ep.task, {"episodes": 0, "successes": 0, "frames": 0, "seeds": []})
        entry["episodes"] += 1
        entry["successes"] += int(ep.success)
        entry["frames"] += ep.length
        entry["seeds"].append(ep.seed)
    lengths = [ep.length for ep in store.episodes]
    return {
        "path": str(store.path),
        "episodes": store.num_episodes,
        "frames": store.num_frames,
        "duration_s": store.num_frames / meta.control_hz,
        "episode_frames": {"min": min(lengths, default=0), "mean": float(np.mean(lengths)) if lengths else 0.0, "max": max(lengths, default=0)},
        "successes": sum(ep.success for ep in store.episodes),
        "tasks": tasks,
        "control_hz": meta.control_hz,
        "image_size": list(meta.image_size),
        "cameras": list(meta.camera_names),
        "jpeg_quality": sorted({ep.jpeg_quality for ep in store.episodes} or {meta.jpeg_quality}),
        "size_bytes": _size_on_disk(store.path),
    }


def _human_bytes(count: float) -> str:
    units = ("B", "KiB", "MiB", "GiB", "TiB")
    power = 0
    while count >= 1024 and power < len(units) - 1:
        count /= 1024
        power += 1
    return f"{count:.0f} B" if power == 0 else f"{count:.1f} {units[power]}"


def _plural(count: int, noun: str) -> str:
    return f"{count} {noun}" if count == 1 else f"{count} {noun}s"


def _format_summary(summary: dict) -> str:
    frames = summary["episode_frames"]
    height, width = summary["image_size"]
    lines = [
        f"store       {summary['path']}",
        f"episodes    {summary['episodes']}  ({summary['successes']} successful)",
        f"frames      {summary['frames']}  ({summary['duration_s']:.1f} s at {summary['control_hz']:g} Hz; "
        f"per episode min {frames['min']}, mean {frames['mean']:.1f}, max {frames['max']})",
    ]
    for task, entry in sorted(summary["tasks"].items()):
        lines.append(
            f"task        {task}: {_plural(entry['episodes'], 'episode')}, {entry['successes']}/{entry['episodes']} successful, "
            f"{entry['frames']} frames, seeds {_compact_ranges(entry['seeds'])}"
        )
    lines += [
        f"images      {height}x{width} (HxW) RGB, JPEG quality {', '.join(map(str, summary['jpeg_quality']))}",
        f"cameras     {len(summary['cameras'])}: {', '.join(summary['cameras'])}",
        f"on disk     {_human_bytes(summary['size_bytes'])}",
    ]
    return "\n".join(lines)


def run_info(args: argparse.Namespace) -> int:
    summary = summarize(_open(args.path))
    report = check_store(args.path, frames=False)  # a damaged store must not read as a good one
    summary["integrity"] = report.to_json()
    if args.json:
        print(json.dumps(summary))
    else:
        print(_format_summary(summary))
        print(f"integrity   {'structure ok; frames not read (`panovine data check` reads them)' if report.ok else 'DAMAGED'}")
        for line in report.lines():
            print(f"            {line}")
        if (unchecked := report.unchecked_note()) is not None:
            print(f"            {unchecked}")
    if not report.ok:
        raise CommandError(report.damage_text())
    return 0


# --- check ----------------------------------------------------------------------------------------------


def _configure_check(actions) -> None:
    check = actions.add_parser(
        "check",
        help="verify every frame (checksum), row and the episode index; exit 1 naming each damaged episode",
        description="Verify a demonstration store: the episode index, that every array has the committed rows, "
        "every frame file is there and matches its checksum (episodes recorded before checksums: that it "
        "decodes), every low-dimensional row is readable and finite, and each episode's fingerprint. "
        "Exit status 1 naming each damaged episode.",
    )
    check.add_argument("path", type=Path, help="the store (a .zarr directory)")
    check.add_argument("--json", action="store_true", help="print the report as one JSON object")
    check.set_defaults(func=run_check)


def _checked(path: Path, episodes: list[int] | None = None, cameras: Sequence[int] | None = None) -> StoreReport:
    """`check_store` with a progress bar (log lines off a terminal)."""
    try:
        store = EpisodeStore(path)
        chosen = range(store.num_episodes) if episodes is None else episodes
        total = sum(store.episodes[e].length for e in chosen) * (store.meta.num_cameras if cameras is None else len(set(cameras)))
    except StoreError:
        total = 0  # check_store says what is wrong
    with progress_bar(total=total, unit="frame", desc=f"checking {path.name}", leave=False) as bar:
        return check_store(path, episodes=episodes, cameras=cameras, progress=bar.update)


def verified_store(path: Path, episodes: list[int] | None = None, cameras: Sequence[int] | None = None) -> StoreReport:
    """The check `data check` runs (of `episodes` only, and the frames of `cameras` only, if given);
    CommandError naming the damaged episodes. `train` (the cameras it trains on), `data video` and
    `data merge` run it before they start."""
    report = _checked(path, episodes, cameras)
    if not report.ok:
        raise CommandError(report.damage_text())
    return report


def run_check(args: argparse.Namespace) -> int:
    report = _checked(args.path)
    _print_check(args, report)
    if not report.ok:
        raise CommandError(report.damage_text())
    return 0


def _print_check(args: argparse.Namespace, report: StoreReport) -> None:
    if args.json:
        print(json.dumps(report.to_json()))
        return
    for line in report.lines():  # diagnostics on stderr; the verdict of a good store on stdout
        print(line, file=sys.stderr)
    if (unchecked := report.unchecked_note()) is not None:
        print(f"note: {unchecked}", file=sys.stderr)
    if report.ok:
        print(report.summary())


def _title_strip(text: str, width: int) -> np.ndarray:
    strip = np.full((22, width, 3), 24, np.uint8)
    cv2.putText(strip, text, (6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (235, 235, 235), 1, cv2.LINE_AA)
    return strip


def episode_video_frames(store: EpisodeStore, episode: int, every: int = 1, columns: int = 7):
    """Yields one RGB image per used step: a title line (episode, task, seed, time) above the view grid."""
    ep = store.episodes[episode]
    labels = [f"{i:02d} {name}" for i, name in enumerate(store.meta.camera_names)]
    times = store.lowdim("t")[ep.start : ep.end]
    outcome = "success" if ep.success else "failure"
    for row in range(ep.start, ep.end, every):
        grid = view_grid(store.frames(row), labels=labels, columns=columns)
        step = row - ep.start
        title = (
            f"episode {episode}  {ep.task} seed {ep.seed}  step {step}/{ep.length}  "
            f"t={times[step] - times[0]:.2f} s  ({outcome})"
        )
        yield np.concatenate([_title_strip(title, grid.shape[1]), grid])


def _even(image: np.ndarray) -> np.ndarray:
    """mp4 encoders want even frame sizes: pad by one grey row/column where needed."""
    pad_h, pad_w = image.shape[0] % 2, image.shape[1] % 2
    return np.pad(image, ((0, pad_h), (0, pad_w), (0, 0)), constant_values=96) if pad_h or pad_w else image


def _write_mp4(path: Path, frames, fps: float, total: int, name: str) -> tuple[int, int]:
    writer = None
    try:
        for image in progress_bar(frames, total=total, unit="frame", desc=f"writing {name}"):
            image = _even(image)
            if writer is None:
                writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), fps, (image.shape[1], image.shape[0]))
                if not writer.isOpened():
                    raise CommandError(f"OpenCV cannot write an mp4 to {name}")
            writer.write(cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
    finally:
        if writer is not None:
            writer.release()
    return image.shape[1], image.shape[0]


def _write_gif(path: Path, frames, fps: float, total: int, name: str) -> tuple[int, int]:
    from PIL import Image  # only gifs need Pillow

    # Palette images (1 byte per pixel): Pillow keeps every gif frame in memory until it writes.
    images = [
        Image.fromarray(image).quantize(colors=256, method=Image.Quantize.FASTOCTREE)
        for image in progress_bar(frames, total=total, unit="frame", desc=f"rendering {name}")
    ]
    # gif frame delays are in 1/100 s
    images[0].save(path, format="GIF", save_all=True, append_images=images[1:], duration=max(20, round(1000 / fps, -1)), loop=0)
    return images[0].size


def run_video(args: argparse.Namespace) -> int:
    store = _open(args.path)
    if store.num_episodes == 0:
        raise CommandError(f"{args.path} holds no episodes")
    _check_episode(store, args.episode)
    fps = store.meta.control_hz / args.every if args.fps is None else args.fps
    out = output_arg("--out", args.out or Path(f"{args.path.stem}_episode{args.episode:03d}.mp4"), suffixes=VIDEO_SUFFIXES)
    verified_store(args.path, [args.episode])  # a damaged frame must not stop the video half-way

    total = len(range(0, store.episodes[args.episode].length, args.every))
    frames = episode_video_frames(store, args.episode, every=args.every, columns=args.columns)
    write = _write_gif if out.suffix.lower() == ".gif" else _write_mp4
    with staged(out) as partial:
        width, height = write(partial, frames, fps, total, out.name)
    print(f"wrote {out} ({total} frames, {width}x{height}, {fps:g} fps)")
    return 0


def run_merge(args: argparse.Namespace) -> int:
    sources = [_open(path) for path in args.inputs]
    if args.out.resolve() in {source.path.resolve() for source in sources}:
        raise UsageError(f"{args.out} is also an input; merge into a new or different store")
    output_arg("OUT", args.out, directory=True, parents=True)
    meta = sources[0].meta
    for source in sources[1:]:
        differences = meta.layout_differences(source.meta)
        if differences:
            raise CommandError(f"{source.path} does not match {sources[0].path}: " + "; ".join(differences))
    target = args.out if args.out.is_dir() and any(args.out.iterdir()) else merging_path(args.out)
    if target.exists():  # the store being appended to, or the one an interrupted merge left to resume
        differences = meta.layout_differences(_open(target).meta)
        if differences:
            raise CommandError(f"{target} does not match {sources[0].path}: " + "; ".join(differences))
    for source in sources:  # before anything is written: a damaged input stops the merge here
        verified_store(source.path)
    total = sum(source.num_episodes for source in sources)
    try:
        with progress_bar(total=total, unit="episode", desc=f"merging into {args.out.name}") as bar:
            result = merge_stores(args.out, sources, on_episode=bar.update)
    except KeyboardInterrupt:
        if target != args.out:
            print(f"interrupted: the episodes merged so far wait in {target}; run the same command again to finish",
                  file=sys.stderr)
        raise
    skipped = f" ({result.skipped} it already held were skipped)" if result.skipped else ""
    print(f"{args.out}: appended {result.appended} episodes{skipped}; it now holds {result.episodes} episodes, "
          f"{result.frames} frames")
    return 0


# ----------------------------------------------------------------------------------------------- view


def _configure_view(actions) -> None:
    from panovine.app.rerun_view import add_rerun_arguments

    view = actions.add_parser(
        "view",
        help="play a store's episodes in a Rerun viewer (or write them to an .rrd)",
        description="Log a store's episodes to Rerun, one step per recorded frame: the revealed cameras, joint "
        "angles and targets, growth, the body drawn from the joint angles (in the rebuilt scene for simulated "
        "episodes), and each episode's outcome. Spawns a viewer unless --rerun-save is given.",
    )
    view.add_argument("path", type=Path, help="the store (a .zarr directory)")
    view.add_argument("--episode", type=episode_arg, action="append", default=None, metavar="N",
                      help="episode to show (repeatable; default every episode, one after another)")
    add_rerun_arguments(view)
    view.set_defaults(func=run_view)


def run_view(args: argparse.Namespace) -> int:
    from panovine.app.rerun_view import check_rerun_arguments, log_store, open_view
    from panovine.config_file import ConfigError
    from panovine.robot_model import RobotModel

    store = _open(args.path)
    if store.num_episodes == 0:
        raise CommandError(f"{args.path} holds no episodes")
    episodes = list(range(store.num_episodes)) if args.episode is None else args.episode
    for episode in episodes:
        _check_episode(store, episode)
    if args.rerun_save is None:
        args.rerun = True  # nothing to write: show it
    check_rerun_arguments(args)
    verified_store(args.path, episodes)  # a damaged frame must not end the recording half-way
    try:
        model = RobotModel.from_mapping(store.meta.robot_model, f"{args.path} robot_model") if store.meta.robot_model else None
    except ConfigError as err:  # a store of another robot model version: draw with the shipped one
        note(f"{args.path}: robot model not readable ({err}); drawing the body with the shipped model")
        model = None
    view = open_view(args, f"data {args.path.name}", store.meta.camera_names, model)
    try:
        steps = log_store(view, store, episodes)
    except BaseException:
        view.close(keep=False)
        raise
    view.close()
    where = args.rerun_save if args.rerun_save is not None else "the viewer"
    print(f"{args.path}: {len(episodes)} episode(s), {steps} steps logged to {where}")
    return 0


# ----------------------------------------------------------------------------------------------- export / import


def _configure_exchange(actions) -> None:
    from panovine.lerobot_format import CODECS

    export = actions.add_parser(
        "export",
        help="write a store as a LeRobot dataset (format v3.0)",
        description="Write a store as a LeRobot v3.0 dataset in a new folder OUT: data parquet, one mp4 per camera, "
        "meta/info.json, stats, tasks and episodes. Nothing is left behind if it fails.",
    )
    export.add_argument("path", type=Path, help="the store (a .zarr directory)")
    export.add_argument("out", type=Path, help="the dataset folder to create")
    export.add_argument("--format", choices=("lerobot",), default="lerobot", help="dataset format (lerobot: LeRobot v3.0)")
    export.add_argument("--codec", choices=CODECS, default="h264",
                        help="video: h264 (default) or av1 = re-encoded, small, played by LeRobot, Rerun and browsers, "
                             "lossy; mjpeg = the recorded JPEGs as they are: exact (an import gives back every byte), "
                             "fast, larger, read by ffmpeg-based decoders only")
    export.set_defaults(func=run_export)

    imported = actions.add_parser(
        "import",
        help="read a LeRobot dataset (format v3.0) into a new store",
        description="Read a LeRobot v3.0 dataset (one exported here, or recorded elsewhere with observation.state "
        "and action of [base length, 6 joint angles] and one video per camera) into a new store OUT.",
    )
    imported.add_argument("path", type=Path, help="the dataset folder")
    imported.add_argument("out", type=Path, help="the store to create (a .zarr directory)")
    imported.add_argument("--format", choices=("lerobot",), default="lerobot", help="dataset format (lerobot: LeRobot v3.0)")
    imported.set_defaults(func=run_import)


def run_export(args: argparse.Namespace) -> int:
    from panovine.lerobot_format import export_lerobot

    _open(args.path)
    output_arg("OUT", args.out, directory=True, overwrite=False)
    verified_store(args.path)  # every frame it will copy or re-encode, before the dataset is begun
    summary = export_lerobot(args.path, args.out, codec=args.codec)
    print(f"{summary.out}: LeRobot v3.0 dataset of {summary.episodes} episode(s), {summary.frames} frames, "
          f"{summary.cameras} cameras ({summary.codec} video)")
    return 0


def run_import(args: argparse.Namespace) -> int:
    from panovine.lerobot_format import import_lerobot

    output_arg("OUT", args.out, directory=True, overwrite=False)
    summary = import_lerobot(args.path, args.out)
    images = "frames as recorded" if summary.exact_images else "frames decoded and JPEG-encoded again"
    print(f"{summary.out}: imported {summary.episodes} episode(s), {summary.frames} frames, {summary.cameras} cameras ({images})")
    return 0
