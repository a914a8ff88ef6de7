"""Store integrity: frame checksums written with every recording and verified on every read, `check_store`
(`panovine data check`) naming each damaged episode, stores from before checksums still read, and merges
that are idempotent and resume after an interruption."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import zarr

from panovine.app.cli import main
from panovine.episodes import CHECKSUM_ARRAY, EpisodeStore, EpisodeWriter, StoreError, frame_checksum, merge_stores, \
    merging_path
from panovine.policy.synthetic import write_synthetic_store
from panovine.store_check import check_store
from policy_support import TINY_MODEL, TINY_TRAINING


@pytest.fixture(scope="module")
def pristine(tmp_path_factory) -> Path:
    return write_synthetic_store(tmp_path_factory.mktemp("check") / "demo.zarr", episodes=3, frames=24, image_size=(16, 16))


@pytest.fixture
def store(pristine, tmp_path) -> Path:
    copy = tmp_path / "demo.zarr"
    shutil.copytree(pristine, copy)
    return copy


def chunk(store: Path, camera: int, row: int) -> Path:
    return store / "data" / f"camera_{camera:02d}" / "c" / str(row)


def without_checksums(store: Path) -> None:
    """What a store recorded before frame checksums looks like: no array, no flags, no fingerprints."""
    meta_file = store / "zarr.json"
    meta = json.loads(meta_file.read_text())
    for record in meta["attributes"]["episodes"]:
        record.pop("frame_checksums"), record.pop("fingerprint")
    meta_file.write_text(json.dumps(meta))
    shutil.rmtree(store / "data" / CHECKSUM_ARRAY)


def test_every_frame_has_its_checksum_and_every_episode_its_fingerprint(store):
    opened = EpisodeStore(store)
    assert all(ep.checksums and len(ep.fingerprint) == 64 for ep in opened.episodes)
    sums = opened.stored_checksums(1)
    start = opened.episodes[1].start
    assert sums.shape == (24, 19)
    assert sums[7, 4] == frame_checksum(opened.frame_jpeg(4, start + 7, verify=False))
    assert opened.fingerprint(1) == opened.episodes[1].fingerprint
    report = check_store(store)
    assert report.ok and report.frames_verified == 3 * 24 * 19 and not report.unchecked


def test_a_flipped_bit_is_caught_on_read_and_by_the_check(store, capsys):
    path = chunk(store, 6, 25)  # episode 1
    data = bytearray(path.read_bytes())
    data[60] ^= 0x01
    path.write_bytes(bytes(data))
    with pytest.raises(StoreError, match=r"frame 25 of camera 6 \(episode 1 \(synthetic seed 1\)\) fails its checksum"):
        EpisodeStore(store).frame(6, 25)
    EpisodeStore(store).frame(6, 24)  # its neighbours read as before
    report = check_store(store)
    assert not report.ok and list(report.damaged) == [1]
    assert report.damaged[1] == ["frame 25 of camera 6 fails its checksum (its bytes changed)"]
    assert main(["data", "check", str(store), "--json"]) == 1
    out, err = capsys.readouterr()
    data = json.loads(out)
    assert data["ok"] is False and [d["episode"] for d in data["damaged_episodes"]] == [1]
    assert err.strip().splitlines()[-1].startswith("panovine data check: error: ") and "episode 1 (synthetic seed 1)" in err


@pytest.mark.parametrize("damage, episode, problem", [
    (lambda s: chunk(s, 2, 60).unlink(), 2, "camera 2: frame files missing: row 60"),
    (lambda s: chunk(s, 0, 3).write_bytes(b"\x01\x00\x00\x00\xff\x00\x00\x00cut"), 0,
     "frame 3 of camera 0: not a one-frame vlen-bytes chunk (truncated or overwritten)"),
    (lambda s: zarr.open_array(s / "data" / "joint_angles", mode="r+").__setitem__((30, 2), 0.25), 1,
     "its record or low-dimensional rows changed since it was recorded (fingerprint mismatch)"),
    (lambda s: zarr.open_array(s / "data" / "action", mode="r+").__setitem__((60, 0), np.nan), 2,
     "data/action holds a value that is not a finite number (row 60)"),
    (lambda s: zarr.open_array(s / "data" / "t", mode="r+").resize((50,)), 2,
     "data/t has 50 rows; the episode needs rows 48..71"),
    (lambda s: zarr.open_array(s / "meta" / "episode_ends", mode="r+").__setitem__(1, 39), 1,
     "meta/episode_ends says it ends at row 39, its record at row 48"),
])
def test_each_kind_of_damage_names_its_episode(store, damage, episode, problem):
    damage(store)
    report = check_store(store)
    assert list(report.damaged) == [episode] and problem in report.damaged[episode], report.damaged


def test_a_store_from_before_checksums_opens_and_is_reported_unchecked(store, capsys):
    without_checksums(store)
    opened = EpisodeStore(store)
    assert opened.unchecked_episodes == [0, 1, 2] and opened.stored_checksums(0) is None
    opened.frame(3, 5)  # reads as before, nothing to verify against
    report = check_store(store)
    assert report.ok and report.unchecked == [0, 1, 2] and report.frames_verified == 3 * 24 * 19  # by decoding
    assert main(["data", "check", str(store)]) == 0
    out, err = capsys.readouterr()
    assert "ok (3 episodes" in out and "3 of 3 episodes have no frame checksums" in err
    chunk(store, 1, 10).write_bytes(chunk(store, 1, 10).read_bytes()[:40])  # cut: no checksum, but no JPEG either
    assert check_store(store).damaged.keys() == {0}
    # Appending to it: the new episode carries checksums, the old ones stay unchecked.
    source = EpisodeStore(write_synthetic_store(store.parent / "more.zarr", episodes=1, frames=24, image_size=(16, 16), seed=9))
    with EpisodeWriter(store, opened.meta) as writer:
        writer.copy_episode(source, 0)
    grown = EpisodeStore(store)
    assert [ep.checksums for ep in grown.episodes] == [False, False, False, True]
    assert grown.stored_checksums(3).shape == (24, 19)


def test_merging_twice_is_merging_once(store, tmp_path):
    out = tmp_path / "all.zarr"
    other = write_synthetic_store(tmp_path / "other.zarr", episodes=2, frames=24, image_size=(16, 16), seed=7)
    first = merge_stores(out, [EpisodeStore(store), EpisodeStore(other)])
    assert (first.appended, first.skipped, first.episodes) == (5, 0, 5)
    again = merge_stores(out, [EpisodeStore(store), EpisodeStore(other)])
    assert (again.appended, again.skipped, again.episodes) == (0, 5, 5)
    merged = EpisodeStore(out)
    assert [ep.seed for ep in merged.episodes] == [0, 1, 2, 7, 8]
    assert [ep.fingerprint for ep in merged.episodes] == [*(ep.fingerprint for ep in EpisodeStore(store).episodes),
                                                           *(ep.fingerprint for ep in EpisodeStore(other).episodes)]
    assert check_store(out).ok


def test_an_interrupted_merge_leaves_no_store_and_resumes(store, tmp_path, monkeypatch):
    out = tmp_path / "all.zarr"
    sources = [EpisodeStore(store)]
    copied = []
    real_copy = EpisodeWriter.copy_episode

    def copy_then_interrupt(self, source, episode):
        if len(copied) == 2:
            raise KeyboardInterrupt
        copied.append(episode)
        return real_copy(self, source, episode)

    monkeypatch.setattr(EpisodeWriter, "copy_episode", copy_then_interrupt)
    with pytest.raises(KeyboardInterrupt):
        merge_stores(out, sources)
    assert not out.exists() and len(EpisodeStore(merging_path(out)).episodes) == 2  # complete episodes only
    monkeypatch.setattr(EpisodeWriter, "copy_episode", real_copy)
    resumed = merge_stores(out, sources)
    assert (resumed.appended, resumed.skipped, resumed.episodes) == (1, 2, 3)
    assert out.is_dir() and not merging_path(out).exists()
    assert [ep.seed for ep in EpisodeStore(out).episodes] == [0, 1, 2]


def test_merge_refuses_a_damaged_input_before_writing(store, pristine, tmp_path, capsys):
    chunk(store, 1, 2).unlink()
    out = tmp_path / "all.zarr"
    assert main(["data", "merge", str(out), str(pristine), str(store)]) == 1
    assert "DAMAGED" in capsys.readouterr().err
    assert not out.exists() and not merging_path(out).exists()


def test_a_killed_checksum_write_leaves_no_temporary_file_behind(store):
    # zarr writes each chunk through NAME.<hex>.partial; the writer removes what a killed one left,
    # in the checksum array as in the low-dimensional ones.
    leftover = store / "data" / CHECKSUM_ARRAY / "c" / "0" / "0.1f2e3d.partial"
    leftover.write_bytes(b"torn")
    with EpisodeWriter(store, EpisodeStore(store).meta):
        pass
    assert not leftover.exists() and check_store(store).ok


def test_a_check_of_chosen_cameras_reads_only_their_frames_and_every_row(store):
    path = chunk(store, 6, 25)  # episode 1
    data = bytearray(path.read_bytes())
    data[60] ^= 0x01
    path.write_bytes(bytes(data))
    spared = check_store(store, cameras=[0, 1])
    assert spared.ok and spared.frames_verified == 3 * 24 * 2 and spared.cameras_read == [0, 1]
    assert "rows and 144 frame images of cameras 0, 1 verified" in spared.summary()
    assert list(check_store(store, cameras=[6]).damaged) == [1]
    zarr.open_array(store / "data" / "joint_angles", mode="r+").__setitem__((5, 2), 0.25)  # episode 0
    rows_only = check_store(store, cameras=[])
    assert list(rows_only.damaged) == [0] and rows_only.frames_verified == 0
    with pytest.raises(ValueError, match="camera 19 does not exist"):
        check_store(store, cameras=[19])


def test_training_checks_the_frames_of_its_cameras_only(store, tmp_path, capsys):
    path = chunk(store, 6, 25)
    path.write_bytes(path.read_bytes()[:-8] + b"damaged!")

    def train(run: str, cameras: str) -> int:
        overrides = [*TINY_MODEL, *TINY_TRAINING, "train.epochs=1", f"data.cameras={cameras}"]
        return main(["train", "--preset", "sim-small", "--data", str(store), "--out", str(tmp_path / run), "--no-progress",
                     *[arg for o in overrides for arg in ("--set", o)]])

    assert train("spared", "[0,1]") == 0
    capsys.readouterr()
    assert train("hit", "[5,6]") == 1
    assert "episode 1 (synthetic seed 1)" in capsys.readouterr().err
    assert train("absent", "[25]") == 1
    assert "data.cameras: camera 25 does not exist (the store has 19)" in capsys.readouterr().err
