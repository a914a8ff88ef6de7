"""The demonstration store: round trips, crash safety under a real SIGKILL, append, refusals.

This file is also the recording child of the SIGKILL tests (`python tests/test_episodes.py record ...`),
so the child and the checks share one synthetic-episode generator.
"""

from __future__ import annotations

import json
import multiprocessing
import os
import signal
import subprocess
import sys
import tempfile
import time
import warnings
from itertools import count
from pathlib import Path

import cv2
import numpy as np
import pytest
import zarr
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from panovine.episodes import (
    LOWDIM_NAMES,
    EpisodeStore,
    EpisodeWriter,
    LayoutMismatchError,
    StoreError,
    StoreMeta,
    image_array_name,
    pack_frame_chunk,
    unpack_frame_chunk,
)
from panovine.robot import Observation, PositionAction, Proprio

SMALL_SIZE = (24, 32)  # (H, W): small enough to keep the tests fast, not square so H/W mix-ups show
MEAN_JPEG_ERROR = 3.0  # smooth synthetic images at quality 90 come back within this mean |error|


def small_meta(num_cameras: int = 19, image_size=SMALL_SIZE, **overrides) -> StoreMeta:
    fields = dict(
        camera_names=tuple(f"usb-0000:00:14.0-{i}" for i in range(num_cameras)),
        image_size=image_size,
        robot_model={"joints": {"pair_spacing_m": 1.0, "within_pair_m": 0.15}, "length_m": 6.0},
        calibration={"joint_0": {"x": [-49888, 0, 49888], "y": [0.99, 0.0, -0.99]}},
    )
    fields.update(overrides)
    return StoreMeta(**fields)


def episode_length(seed: int) -> int:
    return 4 + seed % 9


def synthetic_step(seed: int, step: int, meta: StoreMeta) -> tuple[Observation, PositionAction]:
    """Deterministic in (seed, step): smooth images (JPEG-friendly), hidden cameras black, random lowdim."""
    num_cameras, (height, width) = meta.num_cameras, meta.image_size
    rng = np.random.default_rng([seed, step])
    y, x = np.mgrid[0:height, 0:width] / np.array([height, width]).reshape(2, 1, 1)
    frames = np.zeros((num_cameras, height, width, 3), np.uint8)
    revealed = np.arange(num_cameras) < 1 + (step + seed) % num_cameras
    for c in np.flatnonzero(revealed):
        phase = seed / 7 + step / 11 + c / num_cameras
        frames[c, ..., 0] = 128 + 100 * np.sin(np.pi * (x + phase))  # half a period per image: smooth
        frames[c, ..., 1] = 128 + 100 * np.cos(np.pi * (y - phase))
        frames[c, ..., 2] = (40 + 11 * c) % 256
    proprio = Proprio(
        joint_angles=rng.normal(size=6).astype(np.float32),
        base_length=float(rng.uniform(0, 6)),
        encoder_ticks=rng.integers(-50000, 50000, 12).astype(np.int32),
        imu_quat=rng.normal(size=(6, 4)).astype(np.float32),
    )
    obs = Observation(t=seed * 1000 + step / meta.control_hz, frames=frames, camera_revealed=revealed, proprio=proprio)
    return obs, PositionAction(base_length=float(rng.uniform(0, 6)), joint_angles=rng.normal(size=6).astype(np.float32))


def expected_lowdim(seed: int, meta: StoreMeta) -> dict[str, np.ndarray]:
    steps = [synthetic_step(seed, i, meta) for i in range(episode_length(seed))]
    return {
        "t": np.array([o.t for o, _ in steps]),
        "joint_angles": np.stack([o.proprio.joint_angles for o, _ in steps]),
        "base_length": np.array([o.proprio.base_length for o, _ in steps], np.float32),
        "encoder_ticks": np.stack([o.proprio.encoder_ticks for o, _ in steps]),
        "imu_quat": np.stack([o.proprio.imu_quat for o, _ in steps]),
        "camera_revealed": np.stack([o.camera_revealed for o, _ in steps]),
        "action": np.stack([a.vector() for _, a in steps]),
    }


def record_episode(writer: EpisodeWriter, seed: int, task: str = "course", success: bool = True):
    with writer.episode(task=task, seed=seed) as ep:
        for step in range(episode_length(seed)):
            ep.add(*synthetic_step(seed, step, writer.meta))
        return ep.finish(success=success, info={"seed_twice": 2 * seed, "reason": None if success else "stuck"})


def assert_episode_matches(store: EpisodeStore, index: int, frame_rows=None) -> None:
    """Every low-dimensional value exact, the images (all, or `frame_rows` of the episode) within JPEG error."""
    ep = store.episodes[index]
    assert ep.length == episode_length(ep.seed)
    assert ep.info == {"seed_twice": 2 * ep.seed, "reason": None if ep.success else "stuck"}
    for name, values in expected_lowdim(ep.seed, store.meta).items():
        got = store.lowdim(name)[ep.start : ep.end]
        assert got.dtype == values.dtype, name
        np.testing.assert_array_equal(got, values, err_msg=name)
    for step in range(ep.length) if frame_rows is None else frame_rows:
        obs, _ = synthetic_step(ep.seed, step, store.meta)
        frames = store.frames(ep.start + step)
        assert frames.shape == obs.frames.shape and frames.dtype == np.uint8
        error = np.abs(frames.astype(int) - obs.frames)
        assert error.mean() < MEAN_JPEG_ERROR, (index, step, error.mean())
        assert np.all(frames[~obs.camera_revealed] <= 2)  # hidden cameras stay black


# ------------------------------------------------------------------------------------------ round trip


def test_round_trip_of_every_field(tmp_path):
    meta = small_meta()
    with EpisodeWriter(tmp_path / "s.zarr", meta, frames_per_block=3) as writer:
        infos = [record_episode(writer, 5), record_episode(writer, 7, task="reach", success=False)]
    store = EpisodeStore(tmp_path / "s.zarr")
    assert store.meta == meta
    assert store.num_episodes == 2 and store.num_frames == episode_length(5) + episode_length(7)
    assert store.episodes == infos
    assert [(e.task, e.seed, e.success) for e in store.episodes] == [("course", 5, True), ("reach", 7, False)]
    np.testing.assert_array_equal(store.episode_ends, [episode_length(5), store.num_frames])
    assert store.episode_ends.dtype == np.int64
    assert store.episodes[1].start == store.episodes[0].end
    for index in range(2):
        assert_episode_matches(store, index)
    single = store.frame(4, 2)
    np.testing.assert_array_equal(single, store.frames(2)[4])
    assert set(LOWDIM_NAMES) == {"t", "joint_angles", "base_length", "encoder_ticks", "imu_quat", "camera_revealed", "action"}


def test_plain_zarr_reads_the_same_store(tmp_path):
    """No panovine code needed to read it: the arrays, episode_ends and one standard JPEG per frame."""
    meta = small_meta(num_cameras=3)
    with EpisodeWriter(tmp_path / "s.zarr", meta) as writer:
        record_episode(writer, 1)
        record_episode(writer, 2)
    store = EpisodeStore(tmp_path / "s.zarr")
    root = zarr.open_group(tmp_path / "s.zarr", mode="r")
    np.testing.assert_array_equal(root["meta/episode_ends"][:], store.episode_ends)
    assert root.attrs["store_meta"]["camera_names"] == list(meta.camera_names)
    assert [e["seed"] for e in root.attrs["episodes"]] == [1, 2]
    for name in LOWDIM_NAMES:
        np.testing.assert_array_equal(root["data"][name][:], store.lowdim(name))
    images = root["data"][image_array_name(2)]
    assert images.shape == (store.num_frames,) and images.attrs["camera_name"] == meta.camera_names[2]
    for row in (0, 5, store.num_frames - 1):
        jpeg = images[row : row + 1][0]
        assert jpeg == store.frame_jpeg(2, row)  # the fast path reads exactly what zarr stores
        rgb = cv2.cvtColor(cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
        np.testing.assert_array_equal(rgb, store.frame(2, row))


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    seeds=st.lists(st.integers(0, 10_000), min_size=1, max_size=4),
    frames_per_block=st.integers(1, 5),
    num_cameras=st.integers(1, 4),
    image_size=st.tuples(st.integers(16, 40), st.integers(16, 40)),
)
def test_round_trip_for_any_episode_lengths_and_block_sizes(seeds, frames_per_block, num_cameras, image_size):
    meta = small_meta(num_cameras=num_cameras, image_size=image_size)
    with tempfile.TemporaryDirectory() as tmp:
        with EpisodeWriter(Path(tmp) / "s.zarr", meta, frames_per_block=frames_per_block) as writer:
            for seed in seeds:
                record_episode(writer, seed)
        store = EpisodeStore(Path(tmp) / "s.zarr")
        np.testing.assert_array_equal(store.episode_ends, np.cumsum([episode_length(s) for s in seeds]))
        for index in range(len(seeds)):
            assert_episode_matches(store, index, frame_rows=[0, episode_length(seeds[index]) - 1])


json_values = st.recursive(
    st.none() | st.booleans() | st.integers(-(2**40), 2**40) | st.floats(allow_nan=False, allow_infinity=False) | st.text(max_size=8),
    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=6), inner, max_size=3),
    max_leaves=12,
)


@settings(max_examples=60, deadline=None)
@given(
    names=st.lists(st.text(min_size=1, max_size=20), min_size=1, max_size=19, unique=True),
    size=st.tuples(st.integers(1, 2000), st.integers(1, 2000)),
    hz=st.floats(0.1, 1000),
    quality=st.integers(1, 100),
    robot_model=st.dictionaries(st.text(max_size=6), json_values, max_size=4),
    calibration=st.dictionaries(st.text(max_size=6), json_values, max_size=4),
)
def test_store_meta_json_round_trip(names, size, hz, quality, robot_model, calibration):
    meta = StoreMeta(tuple(names), size, hz, robot_model, calibration, quality)
    again = StoreMeta.from_json(json.loads(json.dumps(meta.to_json())))
    assert again == meta
    assert again.layout_differences(meta) == []


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda d: d.pop("image_size"), "missing key 'image_size'"),
        (lambda d: d.update(image_size=[24]), "store_meta.image_size"),
        (lambda d: d.update(control_hz="15"), "store_meta.control_hz"),
        (lambda d: d.update(camera_names=[1, 2]), "store_meta.camera_names"),
        (lambda d: d.update(jpeg_quality=101), "store_meta.jpeg_quality"),
        (lambda d: d.update(extra=1), "unknown key 'extra'"),
    ],
)
def test_store_meta_errors_name_the_key(edit, message):
    data = small_meta().to_json()
    edit(data)
    with pytest.raises(StoreError, match=message):
        StoreMeta.from_json(data)


def test_store_meta_rejects_bad_values():
    with pytest.raises(ValueError, match="unique"):
        StoreMeta(camera_names=("a", "a"), image_size=(8, 8))
    with pytest.raises(ValueError, match="image_size"):
        StoreMeta(camera_names=("a",), image_size=(0, 8))
    with pytest.raises(ValueError, match="JSON"):
        StoreMeta(camera_names=("a",), image_size=(8, 8), robot_model={"x": object()})


# --------------------------------------------------------------------------------- append and discard


def test_append_keeps_earlier_episodes(tmp_path):
    path = tmp_path / "s.zarr"
    with EpisodeWriter(path, small_meta()) as writer:
        record_episode(writer, 3)
    before = EpisodeStore(path)
    with EpisodeWriter(path, small_meta(jpeg_quality=60)) as writer:
        assert [e.seed for e in writer.episodes] == [3]
        info = record_episode(writer, 4)
    assert info.start == before.num_frames and info.jpeg_quality == 60
    after = EpisodeStore(path)
    assert [e.seed for e in after.episodes] == [3, 4]
    assert after.meta.jpeg_quality == 90  # the store's setting; each episode says what it used
    for name in LOWDIM_NAMES:
        np.testing.assert_array_equal(after.lowdim(name)[: before.num_frames], before.lowdim(name))
    assert_episode_matches(after, 0)
    assert_episode_matches(after, 1)
    # A reader opened before the append still sees (only) what was committed when it opened.
    assert before.num_episodes == 1 and before.lowdim("t").shape[0] == before.num_frames


def test_exception_in_episode_discards_it_and_the_next_one_reuses_its_rows(tmp_path):
    path = tmp_path / "s.zarr"
    with EpisodeWriter(path, small_meta(), frames_per_block=2) as writer:
        record_episode(writer, 1)
        with pytest.raises(KeyError):
            with writer.episode("course", 99) as ep:
                for step in range(7):
                    ep.add(*synthetic_step(99, step, writer.meta))
                raise KeyError("operator aborted")
        assert len(writer.episodes) == 1
        assert not (path / "data" / image_array_name(0) / "c" / str(episode_length(1))).exists()  # dropped at once
        record_episode(writer, 2)
    store = EpisodeStore(path)
    assert [e.seed for e in store.episodes] == [1, 2]
    assert_episode_matches(store, 1)


def test_leaving_without_finish_discards_and_says_so(tmp_path):
    with EpisodeWriter(tmp_path / "s.zarr", small_meta()) as writer:
        with pytest.raises(RuntimeError, match="without finish"):
            with writer.episode("course", 1) as ep:
                ep.add(*synthetic_step(1, 0, writer.meta))
        assert writer.episodes == []
        with pytest.raises(ValueError, match="no frames"):
            with writer.episode("course", 2) as ep:
                ep.finish(success=True)
        with writer.episode("course", 3) as ep:
            ep.add(*synthetic_step(3, 0, writer.meta))
            ep.discard()
            with pytest.raises(RuntimeError, match="finished or discarded"):
                ep.add(*synthetic_step(3, 1, writer.meta))
    assert EpisodeStore(tmp_path / "s.zarr").num_episodes == 0


def test_add_refuses_frames_that_do_not_fit_the_store(tmp_path):
    with EpisodeWriter(tmp_path / "s.zarr", small_meta()) as writer:
        obs, action = synthetic_step(0, 0, writer.meta)
        with writer.episode("course", 0) as ep:
            with pytest.raises(ValueError, match=r"frames must be \(19, 24, 32, 3\) uint8"):
                ep.add(Observation(obs.t, obs.frames[:, :, :16], obs.camera_revealed, obs.proprio), action)
            with pytest.raises(ValueError, match="camera_revealed"):
                ep.add(Observation(obs.t, obs.frames, obs.camera_revealed[:5], obs.proprio), action)
            ep.add(obs, action)
            ep.finish(success=True)
            with pytest.raises(ValueError, match="info must be JSON"):
                with writer.episode("course", 1) as bad:
                    bad.add(obs, action)
                    bad.finish(success=True, info={"array": np.zeros(2)})
    assert EpisodeStore(tmp_path / "s.zarr").num_episodes == 1


def test_copy_episode_appends_jpegs_byte_for_byte(tmp_path):
    with EpisodeWriter(tmp_path / "a.zarr", small_meta()) as writer:
        record_episode(writer, 1)
        record_episode(writer, 2, success=False)
    source = EpisodeStore(tmp_path / "a.zarr")
    with EpisodeWriter(tmp_path / "b.zarr", small_meta()) as writer:
        record_episode(writer, 3)
        copied = writer.copy_episode(source, 1)
        with pytest.raises(LayoutMismatchError, match="camera count 19 != 2"):
            writer.copy_episode(EpisodeStore(_two_camera_store(tmp_path)), 0)
    merged = EpisodeStore(tmp_path / "b.zarr")
    assert [(e.seed, e.success) for e in merged.episodes] == [(3, True), (2, False)]
    assert copied == merged.episodes[1] and copied.start == episode_length(3)
    assert_episode_matches(merged, 1)
    for camera in (0, 18):
        for offset in range(copied.length):
            assert merged.frame_jpeg(camera, copied.start + offset) == source.frame_jpeg(camera, source.episodes[1].start + offset)
    for name in LOWDIM_NAMES:
        np.testing.assert_array_equal(merged.lowdim(name, 1), source.lowdim(name, 1))


def _two_camera_store(tmp_path) -> Path:
    with EpisodeWriter(tmp_path / "two.zarr", small_meta(num_cameras=2)) as writer:
        record_episode(writer, 0)
    return tmp_path / "two.zarr"


@settings(max_examples=40, deadline=None)
@given(payload=st.binary(min_size=1, max_size=3000))
def test_frame_chunk_is_what_zarr_vlen_bytes_writes_and_reads(payload):
    """The writer and reader handle image chunks without zarr: both directions must agree with zarr."""
    assert unpack_frame_chunk(pack_frame_chunk(payload), "test") == payload
    with tempfile.TemporaryDirectory() as tmp, warnings.catch_warnings():
        warnings.simplefilter("ignore")
        array = zarr.create_array(
            Path(tmp) / "a", shape=(2,), chunks=(1,), dtype="variable_length_bytes", compressors=None,
            chunk_key_encoding={"name": "default", "separator": "/"},
        )
        values = np.empty(1, dtype=object)
        values[0] = payload
        array[0:1] = values
        assert (Path(tmp) / "a" / "c" / "0").read_bytes() == pack_frame_chunk(payload)
        (Path(tmp) / "a" / "c" / "1").write_bytes(pack_frame_chunk(payload[::-1]))
        assert array[1:2][0] == payload[::-1]
    for broken in (pack_frame_chunk(payload)[:-1], pack_frame_chunk(payload) + b"x", b"\x02\x00\x00\x00" + pack_frame_chunk(payload)[4:]):
        with pytest.raises(StoreError, match="not a one-frame|truncated"):
            unpack_frame_chunk(broken, "test")


# ---------------------------------------------------------------------------------------- refusals


@pytest.mark.parametrize(
    "meta, message",
    [
        (small_meta(num_cameras=18), "camera count 19 != 18"),
        (small_meta(camera_names=tuple(f"usb-{i}" for i in range(19))), "camera names differ .first at index 0"),
        (small_meta(image_size=(32, 24)), "image size 24x32 != 32x24"),
        (small_meta(control_hz=30.0), "control rate 15 Hz != 30 Hz"),
        (small_meta(calibration={}), "calibration differs"),
    ],
)
def test_append_refuses_a_different_layout(tmp_path, meta, message):
    path = tmp_path / "s.zarr"
    with EpisodeWriter(path, small_meta()) as writer:
        record_episode(writer, 1)
    with pytest.raises(LayoutMismatchError, match=message):
        EpisodeWriter(path, meta)
    with EpisodeWriter(path, small_meta()) as writer:  # the refusal left the store (and its lock) as it was
        record_episode(writer, 2)
    assert EpisodeStore(path).num_episodes == 2


def test_refuses_paths_that_are_not_stores(tmp_path):
    with pytest.raises(StoreError, match="no such store"):
        EpisodeStore(tmp_path / "missing.zarr")
    (tmp_path / "photos").mkdir()
    (tmp_path / "photos" / "a.jpg").write_bytes(b"x")
    for open_store in (lambda p: EpisodeStore(p), lambda p: EpisodeWriter(p, small_meta())):
        with pytest.raises(StoreError, match="not a PanoVine episode store"):
            open_store(tmp_path / "photos")
    zarr.open_group(tmp_path / "other.zarr", mode="w").attrs["format"] = "something-else"
    with pytest.raises(StoreError, match="zarr group but not a PanoVine episode store"):
        EpisodeStore(tmp_path / "other.zarr")
    with pytest.raises(StoreError, match="zarr group but not a PanoVine episode store"):
        EpisodeWriter(tmp_path / "other.zarr", small_meta())
    assert sorted(os.listdir(tmp_path / "photos")) == ["a.jpg"]  # nothing written into a foreign folder
    (tmp_path / "file.zarr").write_text("")
    with pytest.raises(StoreError, match="is a file"):
        EpisodeWriter(tmp_path / "file.zarr", small_meta())


def test_one_writer_per_store(tmp_path):
    path = tmp_path / "s.zarr"
    with EpisodeWriter(path, small_meta()):
        with pytest.raises(StoreError, match="open by another recorder"):
            EpisodeWriter(path, small_meta())
    with EpisodeWriter(path, small_meta()) as writer:  # released on close
        record_episode(writer, 1)


def test_reader_bounds_and_names(tmp_path):
    with EpisodeWriter(tmp_path / "s.zarr", small_meta(num_cameras=2)) as writer:
        record_episode(writer, 0)
    store = EpisodeStore(tmp_path / "s.zarr")
    with pytest.raises(IndexError, match="frame 4 out of range"):
        store.frame(0, 4)
    with pytest.raises(IndexError, match="camera 2 out of range"):
        store.frame(2, 0)
    with pytest.raises(KeyError, match="unknown array"):
        store.lowdim("pressure")


# ------------------------------------------------------------------------------- workers and crashes


_worker_store: EpisodeStore | None = None


def _frames_checksum(index: int) -> int:
    return int(_worker_store.frames(index).astype(np.int64).sum())


def test_store_opened_before_fork_reads_in_worker_processes(tmp_path):
    global _worker_store
    with EpisodeWriter(tmp_path / "s.zarr", small_meta()) as writer:
        record_episode(writer, 8)
    _worker_store = EpisodeStore(tmp_path / "s.zarr")
    expected = [_frames_checksum(i) for i in range(_worker_store.num_frames)]  # zarr used in the parent too
    _worker_store.lowdim("t")
    with multiprocessing.get_context("fork").Pool(2) as pool:
        assert pool.map(_frames_checksum, range(_worker_store.num_frames)) == expected


def _start_recorder(path: Path, first_seed: int, mode: str) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, __file__, "record", str(path), str(first_seed), mode],
        stdout=subprocess.PIPE,
        text=True,
    )


def _kill(child: subprocess.Popen) -> None:
    child.send_signal(signal.SIGKILL)
    child.wait(timeout=10)
    assert child.returncode == -signal.SIGKILL


def _wait_for(condition, timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not condition():
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.01)


def test_sigkill_mid_episode_keeps_earlier_episodes_and_the_store_appendable(tmp_path):
    path = tmp_path / "s.zarr"
    child = _start_recorder(path, first_seed=10, mode="hang-in-third-episode")
    try:
        assert child.stdout.readline().strip() == "recording"
        assert child.stdout.readline().split() == ["committed", "10"]
        assert child.stdout.readline().split() == ["committed", "11"]
        committed = episode_length(10) + episode_length(11)
        # Kill only once frames of the third episode have reached the disk.
        third_frame_on_disk = path / "data" / image_array_name(18) / "c" / str(committed + 2)
        _wait_for(third_frame_on_disk.exists, 30, "the third episode's frames on disk")
    finally:
        _kill(child)

    store = EpisodeStore(path)
    assert [e.seed for e in store.episodes] == [10, 11]
    assert store.num_frames == committed
    assert_episode_matches(store, 0)
    assert_episode_matches(store, 1)

    with EpisodeWriter(path, small_meta()) as writer:
        assert not third_frame_on_disk.exists()  # the partial episode's frames are gone before appending
        record_episode(writer, 12)
    store = EpisodeStore(path)
    assert [e.seed for e in store.episodes] == [10, 11, 12]
    for index in range(3):
        assert_episode_matches(store, index)
    assert not list(path.rglob("*.partial"))


def test_sigkill_at_random_moments_never_corrupts_committed_episodes(tmp_path):
    """Kills land anywhere: mid-frame, mid-block write, mid-commit. Every store state must open, hold only
    complete episodes with their exact data, and take further appends."""
    path = tmp_path / "s.zarr"
    rng = np.random.default_rng(1)
    seen = 0
    for round_ in range(4):
        child = _start_recorder(path, first_seed=1000 * (round_ + 1), mode="forever")
        try:
            assert child.stdout.readline().strip() == "recording"
            time.sleep(rng.uniform(0.2, 1.0))  # the point is a random kill moment, not synchronisation
        finally:
            _kill(child)
        store = EpisodeStore(path)
        assert store.num_episodes >= seen
        seen = store.num_episodes
        for index in range(store.num_episodes):
            assert_episode_matches(store, index, frame_rows=[0, store.episodes[index].length - 1])
    with EpisodeWriter(path, small_meta()) as writer:
        record_episode(writer, 7)
    store = EpisodeStore(path)
    assert store.num_episodes == seen + 1
    assert_episode_matches(store, seen)


def _record_main(path: str, first_seed: int, mode: str) -> None:
    """The recording child of the SIGKILL tests."""
    meta = small_meta()
    with EpisodeWriter(path, meta, frames_per_block=2) as writer:
        print("recording", flush=True)
        for seed in count(first_seed):
            if mode == "hang-in-third-episode" and seed == first_seed + 2:
                with writer.episode("course", seed) as ep:
                    for step in count():
                        ep.add(*synthetic_step(seed, step % episode_length(seed), meta))
                        time.sleep(0.005)
            record_episode(writer, seed, success=seed % 3 != 0)
            if mode != "forever":
                print("committed", seed, flush=True)


if __name__ == "__main__":
    if sys.argv[1] == "record":
        _record_main(sys.argv[2], int(sys.argv[3]), sys.argv[4])
