"""LeRobot v3.0 export and import. LeRobot itself cannot be installed beside the project's torch pin (its
v3-reading releases, 0.4.x, require torch<2.11; later ones need Python 3.12), so the export is checked
against the v3.0 layout with pyarrow and PyAV, and read with Rerun's own LeRobot reader, an independent
implementation of the format. Round trips keep every value (exactly, images included, with mjpeg)."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

pa = pytest.importorskip("pyarrow")
av = pytest.importorskip("av")
import pyarrow.parquet as pq  # noqa: E402

from panovine.app.cli import main  # noqa: E402
from panovine.episodes import LOWDIM_NAMES, EpisodeStore, StoreError  # noqa: E402
from panovine.lerobot_format import export_lerobot, import_lerobot  # noqa: E402
from panovine.sim.scenes import write_scene_with_time_limit  # noqa: E402
from panovine.store_check import check_store  # noqa: E402

CAMERAS = [f"observation.images.cam{i:02d}" for i in range(19)]


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    """Two short simulated reach episodes (31 frames each, 19 cameras, 96x96)."""
    folder = tmp_path_factory.mktemp("lerobot")
    scene = write_scene_with_time_limit("reach", 2.0, folder)
    path = folder / "demo.zarr"
    assert main(["sim", "collect", "--task", str(scene), "--episodes", "2", "--out", str(path)]) == 0
    return path


@pytest.fixture(scope="module")
def exported(store, tmp_path_factory):
    out = tmp_path_factory.mktemp("export") / "dataset"
    assert main(["data", "export", str(store), str(out), "--format", "lerobot"]) == 0
    return out


def video_frames(path):
    with av.open(str(path)) as container:
        stream = container.streams.video[0]
        frames = [(float(f.pts * f.time_base), f.to_ndarray(format="rgb24")) for f in container.decode(stream)]
        return stream.codec_context.name, frames


def test_the_export_has_the_v3_layout(store, exported):
    source = EpisodeStore(store)
    info = json.loads((exported / "meta/info.json").read_text())
    assert info["codebase_version"] == "v3.0" and info["fps"] == 15 and info["robot_type"] == "panovine_vine"
    assert (info["total_episodes"], info["total_frames"], info["total_tasks"]) == (2, source.num_frames, 1)
    assert info["splits"] == {"train": "0:2"}
    features = info["features"]
    assert features["observation.state"] == {"dtype": "float32", "shape": [7], "names": [
        "base_length", "joint_0", "joint_1", "joint_2", "joint_3", "joint_4", "joint_5"]}
    assert features["action"]["shape"] == [7]
    for key in ("timestamp", "frame_index", "episode_index", "index", "task_index"):
        assert features[key]["shape"] == [1]
    for key in CAMERAS:
        assert features[key]["dtype"] == "video" and features[key]["shape"] == [96, 96, 3]
        assert features[key]["info"]["video.codec"] == "h264" and features[key]["info"]["video.fps"] == 15

    data = pq.read_table(exported / info["data_path"].format(chunk_index=0, file_index=0))
    assert data.num_rows == source.num_frames
    assert {n for n, f in features.items() if f["dtype"] != "video"} == set(data.column_names)
    assert data.schema.field("observation.state").type == pa.list_(pa.float32(), 7)
    assert data.column("index").to_pylist() == list(range(source.num_frames))
    ep1 = source.episodes[1]
    assert data.column("frame_index").to_pylist()[ep1.start] == 0
    assert data.column("timestamp").to_pylist()[ep1.start + 3] == pytest.approx(3 / 15)
    state = np.array(data.column("observation.state").to_pylist(), np.float32)
    assert np.array_equal(state[:, 0], source.lowdim("base_length")) and np.array_equal(state[:, 1:], source.lowdim("joint_angles"))

    tasks = pq.read_table(exported / "meta/tasks.parquet")
    assert tasks.column("task").to_pylist() == ["reach"] and tasks.column("task_index").to_pylist() == [0]
    assert json.loads(tasks.schema.metadata[b"pandas"])["index_columns"] == ["task"]  # pandas reads task as the index

    episodes = pq.read_table(exported / "meta/episodes/chunk-000/file-000.parquet").to_pylist()
    assert [e["episode_index"] for e in episodes] == [0, 1]
    assert [(e["dataset_from_index"], e["dataset_to_index"]) for e in episodes] == [(0, ep1.start), (ep1.start, ep1.end)]
    assert episodes[1]["tasks"] == ["reach"] and episodes[1]["length"] == ep1.length
    for key in CAMERAS[:: 6]:
        assert episodes[1][f"videos/{key}/from_timestamp"] == pytest.approx(ep1.start / 15)
        assert episodes[1][f"videos/{key}/to_timestamp"] == pytest.approx(ep1.end / 15)
        codec, frames = video_frames(exported / info["video_path"].format(video_key=key, chunk_index=0, file_index=0))
        assert codec == "h264" and len(frames) == source.num_frames and frames[0][1].shape == (96, 96, 3)
        assert [t for t, _ in frames] == pytest.approx([i / 15 for i in range(source.num_frames)])
        row = ep1.start + 20  # a frame of the second episode, after re-encoding close to the recorded one
        error = np.abs(frames[row][1].astype(int) - source.frame(CAMERAS.index(key), row).astype(int))
        assert error.mean() < 4

    stats = json.loads((exported / "meta/stats.json").read_text())
    assert stats["observation.state"]["mean"] == pytest.approx(state.mean(0), rel=1e-6)
    assert stats["observation.state"]["count"] == [source.num_frames]
    assert np.array(stats["observation.images.cam00"]["mean"]).shape == (3, 1, 1)
    assert 0 < np.array(stats["observation.images.cam00"]["mean"]).min() < 1
    assert {"min", "max", "mean", "std", "count", "q01", "q99"} <= set(stats["action"])


def test_rerun_reads_the_export_with_its_own_lerobot_loader(store, exported):
    from rerun.experimental import LeRobotReader

    reader = LeRobotReader(exported)
    assert reader.version == "v3" and list(reader.episodes()) == [0, 1]
    entities = set()
    samples = 0
    for chunk in reader.stream(1):
        entities.add(chunk.entity_path)
        if chunk.entity_path == "/observation.images.cam05" and "VideoStream:sample" in chunk.to_record_batch().schema.names:
            samples += chunk.num_rows
    assert {"/observation.state", "/action", "/task", *(f"/{k}" for k in CAMERAS)} <= entities
    assert samples == EpisodeStore(store).episodes[1].length


def assert_same_store(a: EpisodeStore, b: EpisodeStore, images_exact: bool) -> None:
    """Every value of `a` in `b`; `b`'s frames have checksums (of its own JPEGs) that its check verifies."""
    assert a.meta == b.meta
    # The fingerprint covers the frame checksums: the same only where every JPEG byte came back.
    records = [[{k: v for k, v in e.to_json().items() if images_exact or k != "fingerprint"} for e in s.episodes] for s in (a, b)]
    assert records[0] == records[1]
    assert all(e.checksums and e.fingerprint for e in b.episodes)
    report = check_store(b.path)
    assert report.ok and not report.unchecked and report.frames_verified == b.num_frames * b.meta.num_cameras
    for name in LOWDIM_NAMES:
        x, y = a.lowdim(name), b.lowdim(name)
        assert x.dtype == y.dtype and np.array_equal(x, y), name
    for camera in range(a.meta.num_cameras):
        for row in range(0, a.num_frames, 7):
            if images_exact:
                assert a.frame_jpeg(camera, row) == b.frame_jpeg(camera, row)
            else:
                assert np.abs(a.frame(camera, row).astype(int) - b.frame(camera, row).astype(int)).mean() < 5


def test_a_round_trip_keeps_every_value(store, exported, tmp_path, capsys):
    exact = tmp_path / "exact"
    assert main(["data", "export", str(store), str(exact), "--codec", "mjpeg"]) == 0
    assert main(["data", "import", str(exact), str(tmp_path / "back.zarr"), "--format", "lerobot"]) == 0
    assert "frames as recorded" in capsys.readouterr().out
    assert_same_store(EpisodeStore(store), EpisodeStore(tmp_path / "back.zarr"), images_exact=True)
    # re-encoded video: every number, every episode's metadata; the images within the codec's loss
    summary = import_lerobot(exported, tmp_path / "back_h264.zarr", progress=False)
    assert not summary.exact_images
    assert_same_store(EpisodeStore(store), EpisodeStore(tmp_path / "back_h264.zarr"), images_exact=False)


def test_a_dataset_recorded_elsewhere_imports_with_what_the_robot_model_says(store, tmp_path):
    foreign = tmp_path / "foreign"
    export_lerobot(store, foreign, codec="av1", progress=False)
    (foreign / "meta/panovine.json").unlink()
    data_file = foreign / "data/chunk-000/file-000.parquet"
    table = pq.read_table(data_file)
    pq.write_table(table.drop_columns([n for n in table.column_names if n.startswith("panovine.")]), data_file)
    imported = EpisodeStore(import_lerobot(foreign, tmp_path / "foreign.zarr", progress=False).out)
    source = EpisodeStore(store)
    assert imported.num_episodes == 2 and imported.num_frames == source.num_frames
    assert [(e.task, e.seed, e.success) for e in imported.episodes] == [("reach", 0, True), ("reach", 1, True)]
    for name in ("joint_angles", "base_length", "action"):
        assert np.array_equal(imported.lowdim(name), source.lowdim(name))
    assert np.allclose(imported.lowdim("t")[:3], [0, 1 / 15, 2 / 15])  # the frame timestamps
    from panovine.robot_model import RobotModel

    model = RobotModel.load()
    assert np.array_equal(imported.lowdim("encoder_ticks")[5], model.calibration.encoder_ticks(source.lowdim("joint_angles")[5]))
    assert np.array_equal(imported.lowdim("camera_revealed")[5], model.revealed_cameras(source.lowdim("base_length")[5]))
    assert imported.frame(0, 5).shape == (96, 96, 3)


def test_an_export_that_fails_half_way_leaves_nothing_behind(store, tmp_path):
    # `data export` checks the store first (rows of tests/test_faults.py); the writer itself must still
    # leave nothing when a frame fails to read midway.
    broken = tmp_path / "broken.zarr"
    shutil.copytree(store, broken)
    (broken / "data/camera_07/c/40").unlink()  # a frame of the second episode lost on disk
    out = tmp_path / "half"
    with pytest.raises(StoreError, match="frame 40 of camera 7 is missing"):
        export_lerobot(broken, out, progress=False)
    assert not out.exists() and [p.name for p in tmp_path.iterdir() if p.name.startswith(".half")] == []
