"""Demonstration store speed: can recording keep up with 15 Hz x 19 cameras, and how cheap is a random frame?

Writes episodes of synthetic camera frames (blurred noise plus boxes: JPEG sizes like textured scenes,
not like flat colour) at 96x96 and 320x240 as fast as possible (throughput), then once more at 15 Hz
(add() latency as a control loop sees it), then reads random frames back. Baselines measured in the same
run: bare OpenCV JPEG encoding of the same frames (what any JPEG recorder must pay) and frame reads
through plain zarr (what the reader's direct chunk read replaces).

    .venv/bin/python bench/episode_store.py [--steps 300] [--episodes 2]

Prints one JSON line at the end.
"""

from __future__ import annotations

import argparse
import json
import shutil
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
import zarr

from panovine.episodes import EpisodeStore, EpisodeWriter, StoreMeta, image_array_name
from panovine.robot import CONTROL_HZ, NUM_CAMERAS, Observation, PositionAction, Proprio


def synthetic_frame_bank(height: int, width: int, count: int, seed: int = 0) -> np.ndarray:
    """(count, 19, H, W, 3) uint8 frames with texture and edges."""
    rng = np.random.default_rng(seed)
    bank = np.empty((count, NUM_CAMERAS, height, width, 3), np.uint8)
    for i in range(count):
        for c in range(NUM_CAMERAS):
            noise = rng.normal(128, 60, (height // 4 + 1, width // 4 + 1, 3)).clip(0, 255).astype(np.uint8)
            frame = cv2.resize(noise, (width, height), interpolation=cv2.INTER_CUBIC)
            for _ in range(3):
                x, y = rng.integers(0, width), rng.integers(0, height)
                cv2.rectangle(frame, (int(x), int(y)), (int(x) + width // 5, int(y) + height // 5), rng.integers(0, 255, 3).tolist(), -1)
            bank[i, c] = frame
    return bank


def observation(frames: np.ndarray, step: int) -> Observation:
    proprio = Proprio(np.zeros(6, np.float32), step * 0.01, np.zeros(12, np.int32), np.tile(np.float32([1, 0, 0, 0]), (6, 1)))
    return Observation(step / CONTROL_HZ, frames, np.ones(NUM_CAMERAS, bool), proprio)


def bench_write(path: Path, bank: np.ndarray, steps: int, episodes: int) -> dict:
    height, width = bank.shape[2:4]
    meta = StoreMeta(tuple(f"cam{i:02d}" for i in range(NUM_CAMERAS)), (height, width), CONTROL_HZ)
    add_ms, finish_ms = [], []
    action = PositionAction(0.0, np.zeros(6, np.float32))
    start = time.perf_counter()
    with EpisodeWriter(path, meta) as writer:
        for episode in range(episodes):
            with writer.episode("bench", episode) as ep:
                for step in range(steps):
                    t0 = time.perf_counter()
                    ep.add(observation(bank[step % len(bank)], step), action)
                    add_ms.append((time.perf_counter() - t0) * 1e3)
                t0 = time.perf_counter()
                ep.finish(success=True)
                finish_ms.append((time.perf_counter() - t0) * 1e3)
    wall = time.perf_counter() - start

    t0 = time.perf_counter()
    for step in range(steps):
        for frame in bank[step % len(bank)]:
            cv2.imencode(".jpg", cv2.cvtColor(frame, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, meta.jpeg_quality])
    encode_only_steps_per_s = steps / (time.perf_counter() - t0)

    steps_per_s = episodes * steps / wall
    image_bytes = sum(f.stat().st_size for f in path.glob("data/camera_*/c/*"))
    return {
        "steps_per_s": round(steps_per_s, 1),
        "realtime_factor_vs_15hz": round(steps_per_s / CONTROL_HZ, 2),
        "encode_only_steps_per_s": round(encode_only_steps_per_s, 1),
        "store_vs_encode_only": round(steps_per_s / encode_only_steps_per_s, 2),
        "add_ms_p50": round(float(np.percentile(add_ms, 50)), 3),
        "add_ms_p99": round(float(np.percentile(add_ms, 99)), 3),
        "add_ms_max": round(max(add_ms), 2),
        "finish_ms_mean": round(float(np.mean(finish_ms)), 1),
        "jpeg_kb_per_frame": round(image_bytes / (episodes * steps * NUM_CAMERAS) / 1024, 2),
    }


def bench_paced_add(path: Path, bank: np.ndarray, steps: int) -> dict:
    """add() latency when called at the control rate, as a teleop or policy loop calls it."""
    height, width = bank.shape[2:4]
    meta = StoreMeta(tuple(f"cam{i:02d}" for i in range(NUM_CAMERAS)), (height, width), CONTROL_HZ)
    action = PositionAction(0.0, np.zeros(6, np.float32))
    add_ms = []
    with EpisodeWriter(path, meta) as writer, writer.episode("paced", 0) as ep:
        next_tick = time.perf_counter()
        for step in range(steps):
            t0 = time.perf_counter()
            ep.add(observation(bank[step % len(bank)], step), action)
            add_ms.append((time.perf_counter() - t0) * 1e3)
            next_tick += 1 / CONTROL_HZ
            time.sleep(max(0.0, next_tick - time.perf_counter()))
        ep.finish(success=True)
    return {"paced_add_ms_p50": round(float(np.percentile(add_ms, 50)), 3), "paced_add_ms_max": round(max(add_ms), 2)}


def bench_read(path: Path, samples: int) -> dict:
    t0 = time.perf_counter()
    for _ in range(20):
        EpisodeStore(path)
    open_ms = (time.perf_counter() - t0) / 20 * 1e3
    store = EpisodeStore(path)
    rng = np.random.default_rng(1)
    picks = [(int(rng.integers(NUM_CAMERAS)), int(rng.integers(store.num_frames))) for _ in range(samples)]

    t0 = time.perf_counter()
    for camera, index in picks:
        store.frame(camera, index)
    frame_ms = (time.perf_counter() - t0) / samples * 1e3

    arrays = [zarr.open_array(path / "data" / image_array_name(c), mode="r") for c in range(NUM_CAMERAS)]
    t0 = time.perf_counter()
    for camera, index in picks:
        jpeg = arrays[camera][index : index + 1][0]
        cv2.cvtColor(cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
    plain_zarr_frame_ms = (time.perf_counter() - t0) / samples * 1e3

    rows = [index for _, index in picks[: max(1, samples // NUM_CAMERAS)]]
    t0 = time.perf_counter()
    for index in rows:
        store.frames(index)
    frames_ms = (time.perf_counter() - t0) / len(rows) * 1e3

    t0 = time.perf_counter()
    store.lowdim("joint_angles")
    lowdim_ms = (time.perf_counter() - t0) * 1e3
    return {
        "open_ms": round(open_ms, 2),
        "random_frame_ms": round(frame_ms, 3),
        "plain_zarr_random_frame_ms": round(plain_zarr_frame_ms, 3),
        "frame_speedup_vs_plain_zarr": round(plain_zarr_frame_ms / frame_ms, 1),
        "frames_19_cameras_ms": round(frames_ms, 2),
        "lowdim_whole_array_ms": round(lowdim_ms, 2),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=300, help="control steps per episode (default 300 = 20 s)")
    parser.add_argument("--episodes", type=int, default=2, help="episodes per image size (default 2)")
    parser.add_argument("--paced-steps", type=int, default=45, help="steps recorded at 15 Hz per size (default 45 = 3 s)")
    parser.add_argument("--read-samples", type=int, default=1000, help="random frames read per size")
    args = parser.parse_args()
    figures = {"cameras": NUM_CAMERAS, "steps_per_episode": args.steps, "episodes": args.episodes}
    workdir = Path(tempfile.mkdtemp(prefix="episode-store-bench-"))
    try:
        for height, width in ((96, 96), (240, 320)):
            bank = synthetic_frame_bank(height, width, count=16)
            path = workdir / f"{height}x{width}.zarr"
            write = bench_write(path, bank, args.steps, args.episodes)
            write.update(bench_paced_add(workdir / f"paced-{height}x{width}.zarr", bank, args.paced_steps))
            read = bench_read(path, args.read_samples)
            print(f"{height}x{width}: write {write}\n{height}x{width}: read  {read}", flush=True)
            figures[f"{height}x{width}"] = {"write": write, "read": read}
    finally:
        shutil.rmtree(workdir, ignore_errors=True)
    print(json.dumps(figures))


if __name__ == "__main__":
    main()
