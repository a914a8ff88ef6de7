"""Verify a demonstration store: what `panovine data check` reports, and what `train`, `data video` and
`data merge` run before they start.

    report = check_store("data/course.zarr")             # every frame read and verified
    report = check_store(path, frames=False)               # structure only (index, lengths, files): fast
    report = check_store(path, cameras=[0, 1])              # rows, and the frames of cameras 0 and 1 only
    report.ok, report.damaged                               # {episode: [problem, ...]}

Checks, per episode where a problem belongs to one:
- the episode index: episode records contiguous (else the store does not open), `meta/episode_ends`
  equal to the records' ends;
- every low-dimensional array, the frame checksum array and every camera's frame array long enough for
  the committed rows, with the row shape the layout says; every frame file present;
- with `frames`: every low-dimensional row readable and finite, every frame's checksum (of `cameras` only,
  if given; episodes recorded
  before checksums: the frame decodes to the store's frame size instead) and the episode's fingerprint
  (its record, low-dimensional rows and frame checksums as they were committed).
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import zarr

from panovine.episodes import (
    CHECKSUM_ARRAY,
    LOWDIM_NAMES,
    EpisodeStore,
    StoreError,
    lowdim_layout,
    episode_fingerprint,
    frame_checksum,
    image_array_name,
)

MAX_FRAME_PROBLEMS = 5  # per episode and camera in the report; the rest are counted


@dataclass
class StoreReport:
    path: Path
    episodes: int = 0
    frames: int = 0
    cameras: int = 0
    opened: bool = False  # False: it does not open as a store (store_problems says why)
    frames_read: bool = False  # every frame was read (False: structure only)
    store_problems: list[str] = field(default_factory=list)  # not one episode's (the store did not open, ...)
    damaged: dict[int, list[str]] = field(default_factory=dict)  # episode -> its problems
    labels: dict[int, str] = field(default_factory=dict)  # episode -> "episode 3 (course seed 3)"
    unchecked: list[int] = field(default_factory=list)  # episodes without frame checksums
    frames_verified: int = 0
    cameras_read: list[int] | None = None  # the cameras whose frames were checked; None: every camera

    @property
    def ok(self) -> bool:
        return not self.store_problems and not self.damaged

    def add(self, episode: int, problem: str) -> None:
        self.damaged.setdefault(episode, []).append(problem)

    def lines(self) -> list[str]:
        """One line per problem, for people."""
        out = [problem if not self.opened else f"{self.path}: {problem}" for problem in self.store_problems]
        for episode in sorted(self.damaged):
            out += [f"{self.labels.get(episode, f'episode {episode}')}: {problem}" for problem in self.damaged[episode]]
        return out

    def summary(self) -> str:
        if not self.opened:
            return self.store_problems[0]
        what = f"{self.episodes} episodes, {self.frames} frames, {self.cameras} cameras"
        if not self.ok:
            names = ", ".join(self.labels.get(e, f"episode {e}") for e in sorted(self.damaged))
            return f"{self.path}: DAMAGED ({what}): " + (names or "its index or metadata")
        if not self.frames_read:
            return f"{self.path}: structure ok ({what}); frame contents not read (`panovine data check` reads them)"
        if self.cameras_read is not None and len(self.cameras_read) < self.cameras:
            of = f"cameras {', '.join(map(str, self.cameras_read))}" if self.cameras_read else "no camera"
            return f"{self.path}: ok ({what}; rows and {self.frames_verified} frame images of {of} verified)"
        return f"{self.path}: ok ({what}; {self.frames_verified} frame images verified)"

    def unchecked_note(self) -> str | None:
        if not self.unchecked:
            return None
        return (f"{len(self.unchecked)} of {self.episodes} episodes have no frame checksums (recorded by an older "
                f"panovine): {'their frames were verified by decoding' if self.frames_read else 'unchecked'}")

    def damage_text(self) -> str:
        """One line for an error: which episodes are damaged and how to see the details."""
        if not self.opened:
            return self.summary()
        return f"{self.summary()}; `panovine data check {self.path}` lists every problem"

    def to_json(self) -> dict:
        return {
            "path": str(self.path),
            "ok": self.ok,
            "opened": self.opened,
            "episodes": self.episodes,
            "frames": self.frames,
            "cameras": self.cameras,
            "frames_read": self.frames_read,
            "frames_verified": self.frames_verified,
            "cameras_read": self.cameras_read,
            "store_problems": self.store_problems,
            "damaged_episodes": [{"episode": e, "label": self.labels.get(e), "problems": self.damaged[e]}
                                 for e in sorted(self.damaged)],
            "unchecked_episodes": self.unchecked,
        }


def _rows_text(rows: list[int]) -> str:
    return f"row {rows[0]}" if len(rows) == 1 else f"{len(rows)} rows (first {rows[0]})"


def check_store(path: str | os.PathLike, *, frames: bool = True, episodes: Iterable[int] | None = None,
                cameras: Iterable[int] | None = None, progress: Callable[[int], None] | None = None) -> StoreReport:
    """Check the store at `path` (only `episodes` of it, and the frames of `cameras` only, if given:
    what a training on those cameras reads; ValueError for a camera the store lacks); `progress(frames)`
    after each episode's frames were read."""
    report = StoreReport(Path(path))
    try:
        store = EpisodeStore(path)
        root = zarr.open_group(store.path, mode="r")
    except StoreError as err:
        report.store_problems.append(str(err))
        return report
    report.opened = True
    report.episodes, report.frames, report.cameras = store.num_episodes, store.num_frames, store.meta.num_cameras
    selected = list(range(store.num_episodes)) if episodes is None else list(episodes)
    report.labels = {e: store.episodes[e].label(e) for e in range(store.num_episodes)}
    report.unchecked = [e for e in selected if not store.episodes[e].checksums]
    if cameras is not None:
        report.cameras_read = sorted(set(cameras))
        if bad := [c for c in report.cameras_read if not 0 <= c < store.meta.num_cameras]:
            raise ValueError(f"camera {bad[0]} does not exist (the store has {store.meta.num_cameras})")
    chosen_cameras = range(store.meta.num_cameras) if cameras is None else report.cameras_read
    missing_frames = _check_structure(store, root, selected, chosen_cameras, report)
    if frames:
        report.frames_read = True
        _check_contents(store, selected, chosen_cameras, missing_frames, report, progress)
    return report


def _short_rows(report: StoreReport, store: EpisodeStore, selected: list[int], what: str, rows: int) -> None:
    """The episodes whose rows lie past `rows`, the length an array has."""
    for e in selected:
        ep = store.episodes[e]
        if ep.end > rows:
            report.add(e, f"{what} has {rows} rows; the episode needs rows {ep.start}..{ep.end - 1}")


def _check_structure(store: EpisodeStore, root: zarr.Group, selected: list[int], cameras: Iterable[int],
                     report: StoreReport) -> dict:
    """Index, array lengths and frame files; returns {(episode, camera): [missing rows]}."""
    try:
        ends = np.asarray(root["meta"]["episode_ends"][:], np.int64)
    except Exception as err:  # zarr raises KeyError, ValueError, codec errors ... for a damaged array
        report.store_problems.append(f"meta/episode_ends unreadable ({type(err).__name__}: {err})")
    else:
        if ends.shape != store.episode_ends.shape:
            report.store_problems.append(f"the episode index is inconsistent: meta/episode_ends lists {ends.size} "
                                         f"episodes, the store's records {store.num_episodes}")
        else:
            for e in np.flatnonzero(ends != store.episode_ends):
                report.add(int(e), f"meta/episode_ends says it ends at row {ends[e]}, its record at row "
                                   f"{store.episode_ends[e]}")
    data = root["data"]
    layout = lowdim_layout(store.meta.num_cameras)
    layout[CHECKSUM_ARRAY] = (np.dtype(np.uint32), (store.meta.num_cameras,))
    for name, (dtype, row_shape) in layout.items():
        if name == CHECKSUM_ARRAY and not any(store.episodes[e].checksums for e in selected):
            continue  # a store from before frame checksums
        if name not in data:
            report.store_problems.append(f"data/{name} is missing")
            continue
        array = data[name]
        if tuple(array.shape[1:]) != row_shape or array.dtype != dtype:
            report.store_problems.append(f"data/{name} holds {array.dtype} rows of shape {tuple(array.shape[1:])}, "
                                         f"expected {dtype} rows of shape {row_shape}")
            continue
        _short_rows(report, store, selected, f"data/{name}", array.shape[0])
    missing: dict[tuple[int, int], list[int]] = {}
    for camera in cameras:
        name = image_array_name(camera)
        _short_rows(report, store, selected, f"data/{name}", data[name].shape[0])
        chunk_dir = store.path / "data" / name / "c"
        present = {int(entry) for entry in os.listdir(chunk_dir) if entry.isdigit()} if chunk_dir.is_dir() else set()
        for e in selected:
            ep = store.episodes[e]
            rows = [row for row in range(ep.start, ep.end) if row not in present]
            if rows:
                missing[(e, camera)] = rows
                report.add(e, f"camera {camera}: frame files missing: {_rows_text(rows)}")
    return missing


def _check_contents(store: EpisodeStore, selected: list[int], cameras: Iterable[int], missing: dict,
                    report: StoreReport, progress: Callable[[int], None] | None) -> None:
    with ThreadPoolExecutor(max_workers=min(4, os.cpu_count() or 1), thread_name_prefix="store-check") as pool:
        for e in selected:
            ep = store.episodes[e]
            lowdim = _read_lowdim(store, e, report)
            try:
                checksums = store.stored_checksums(e)
            except StoreError as err:
                report.add(e, str(err).removeprefix(f"{store.path}: "))
                checksums = None
            jobs = [(camera, [row for row in range(ep.start, ep.end) if row not in missing.get((e, camera), ())])
                    for camera in cameras]
            verified = 0
            for (camera, _), (problems, count, found) in zip(
                    jobs, pool.map(lambda job: _verify_frames(store, e, job[0], job[1], checksums), jobs)):
                verified += found
                report.damaged.setdefault(e, []).extend(problems)
                if count > len(problems):
                    report.add(e, f"camera {camera}: {count - len(problems)} more damaged frames")
            if not report.damaged.get(e):
                report.damaged.pop(e, None)
            report.frames_verified += verified
            if lowdim is not None and checksums is not None and ep.fingerprint is not None \
                    and e not in report.damaged and episode_fingerprint(ep, lowdim, checksums) != ep.fingerprint:
                report.add(e, "its record or low-dimensional rows changed since it was recorded (fingerprint mismatch)")
            if progress is not None:
                progress(ep.length * len(jobs))


def _read_lowdim(store: EpisodeStore, episode: int, report: StoreReport) -> dict[str, np.ndarray] | None:
    rows = {}
    for name in LOWDIM_NAMES:
        try:
            rows[name] = store.lowdim(name, episode)
        except Exception as err:  # a damaged chunk: zarr and its codecs raise many types
            report.add(episode, f"data/{name} rows unreadable ({type(err).__name__}: {err})")
            continue
        values = rows[name]
        if values.shape[0] != store.episodes[episode].length:
            continue  # reported by the structure check
        if values.dtype.kind == "f" and not np.all(np.isfinite(values)):
            bad = int(np.flatnonzero(~np.isfinite(values.reshape(len(values), -1)).all(axis=1))[0])
            report.add(episode, f"data/{name} holds a value that is not a finite number (row {store.episodes[episode].start + bad})")
    return rows if len(rows) == len(LOWDIM_NAMES) else None


def _verify_frames(store: EpisodeStore, episode: int, camera: int, rows: list[int],
                   checksums: np.ndarray | None) -> tuple[list[str], int, int]:
    """(the first problems, how many frames are damaged, how many read well) of one camera's frames."""
    problems, damaged, good = [], 0, 0
    start = store.episodes[episode].start
    for row in rows:
        try:
            jpeg = store.frame_jpeg(camera, row, verify=False)
            if checksums is not None:
                if frame_checksum(jpeg) != checksums[row - start, camera]:
                    raise StoreError(f"frame {row} of camera {camera} fails its checksum (its bytes changed)")
            else:
                store.check_decodes(jpeg, camera, row)
        except StoreError as err:
            damaged += 1
            if len(problems) < MAX_FRAME_PROBLEMS:
                problems.append(str(err).removeprefix(f"{store.path}: ").replace(f" ({store.episodes[episode].label(episode)})", ""))
        else:
            good += 1
    return problems, damaged, good
