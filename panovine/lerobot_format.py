"""The LeRobot dataset format (v3.0) for demonstration stores: export one, import one (ours or a lab's).

    export_lerobot("data/course.zarr", "out/course_lerobot")          # codec "h264" (default), "av1", "mjpeg"
    import_lerobot("out/course_lerobot", "data/imported.zarr")

Needs pyarrow and PyAV (the `lerobot` extra). What an export holds, as LeRobot v3.0 lays it out::

    meta/info.json                       codebase_version v3.0, fps, robot_type, features, totals, paths
    meta/stats.json                      per feature: min, max, mean, std, count (+ q01 .. q99 for numbers)
    meta/tasks.parquet                   task (the index, as pandas reads it) -> task_index
    meta/episodes/chunk-000/file-000.parquet   one row per episode: length, tasks, frame range, each
                                         video's file and time range, per-episode stats
    data/chunk-000/file-000.parquet      one row per frame: observation.state, action, timestamp,
                                         frame_index, episode_index, index, task_index, panovine.*
    videos/observation.images.camNN/chunk-000/file-000.mp4   one video per camera, episodes one after
                                         another (a new file past video_files_size_in_mb)
    meta/panovine.json                   what LeRobot has no place for: the store's metadata (robot model,
                                         calibration, cameras, JPEG quality) and each episode's seed,
                                         success and info

Features: `observation.state` and `action` are the 7-vectors [base length (m), joint 0..5 (rad)] of the
store (proprioception and the recorded target); `observation.images.<camera>` one per camera (the task
name is the task text). `panovine.robot_time` (the robot clock, s, float64), `panovine.encoder_ticks`,
`panovine.imu_quat` (6 x (w, x, y, z), flattened) and `panovine.camera_revealed` keep the rest of each
row, so that an export imports back with every value as it was. LeRobot's policies read only
`observation.*` and `action`.

Video: `h264` (default) and `av1` (LeRobot's own default) re-encode the frames (yuv420p; crf 23 and 30)
into small files that every LeRobot decoder, Rerun and browsers play, at the cost of a second lossy
compression; their import decodes and JPEG-encodes again at the store's quality. `mjpeg` puts the
recorded JPEG of every frame into the mp4 as it is, without decoding or encoding anything: exact and
the fastest, and an import gets the very same JPEG bytes back (a lossless round trip); ffmpeg-based
decoders (LeRobot's torchcodec or PyAV) read it, browsers and Rerun's video player do not.

Import takes any v3.0 dataset with `observation.state` and `action` of 7 values and at least one video
feature: a dataset recorded elsewhere gets encoder ticks from the robot model's calibration, level IMU
quaternions, cameras revealed by the model at the recorded length (when there are as many as the model
has) and the frame timestamps as the robot clock; its episodes count as successful demonstrations.
"""

from __future__ import annotations

import fractions
import json
import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from panovine.episodes import LOWDIM_NAMES, EpisodeStore, EpisodeWriter, StoreError, StoreMeta
from panovine.outputs import check_output, staged
from panovine.progress import progress_bar
from panovine.robot import ACTION_DIM, NUM_JOINTS

CODEBASE_VERSION = "v3.0"
ROBOT_TYPE = "panovine_vine"
CODECS = ("h264", "av1", "mjpeg")
STATE_NAMES = ["base_length", *(f"joint_{j}" for j in range(NUM_JOINTS))]
CHUNKS_SIZE = 1000  # files per chunk folder
DATA_FILE_MB = 100
VIDEO_FILE_MB = 200
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
VIDEO_PATH = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
EPISODES_PATH = "meta/episodes/chunk-000/file-000.parquet"
QUANTILES = (0.01, 0.10, 0.50, 0.90, 0.99)
IMAGE_STATS_FRAMES = 100  # frames per episode and camera sampled for image statistics (as LeRobot does)
_ENCODERS = {"h264": ("libx264", {"crf": "23"}), "av1": ("libsvtav1", {"crf": "30", "g": "2"})}
_TIME_TOLERANCE = 1e-4  # s: a frame at an episode's end timestamp belongs to the next episode


class LeRobotFormatError(StoreError):
    """A dataset that is not the LeRobot v3.0 layout this module reads; one line for the user."""


def image_key(camera_name: str) -> str:
    return f"observation.images.{camera_name}"


def _require_dependencies() -> None:
    try:
        import av  # noqa: F401
        import pyarrow  # noqa: F401
    except ImportError as err:
        raise LeRobotFormatError(f"the LeRobot format needs {err.name}: pip install 'panovine[lerobot]'") from None


# ------------------------------------------------------------------------------------------ features


def _lowdim_features(num_cameras: int) -> dict[str, dict]:
    quaternion_names = [f"imu{unit}.{axis}" for unit in range(6) for axis in "wxyz"]
    return {
        "observation.state": {"dtype": "float32", "shape": [ACTION_DIM], "names": STATE_NAMES},
        "action": {"dtype": "float32", "shape": [ACTION_DIM], "names": STATE_NAMES},
        "timestamp": {"dtype": "float32", "shape": [1], "names": None},
        "frame_index": {"dtype": "int64", "shape": [1], "names": None},
        "episode_index": {"dtype": "int64", "shape": [1], "names": None},
        "index": {"dtype": "int64", "shape": [1], "names": None},
        "task_index": {"dtype": "int64", "shape": [1], "names": None},
        "panovine.robot_time": {"dtype": "float64", "shape": [1], "names": None},
        "panovine.encoder_ticks": {"dtype": "int64", "shape": [12], "names": [f"joint{j}.{e}" for j in range(6) for e in "ab"]},
        "panovine.imu_quat": {"dtype": "float32", "shape": [24], "names": quaternion_names},
        "panovine.camera_revealed": {"dtype": "bool", "shape": [num_cameras], "names": None},
    }


def _arrow_type(feature: dict):
    import pyarrow as pa

    value = {"float32": pa.float32(), "float64": pa.float64(), "int64": pa.int64(), "bool": pa.bool_()}[feature["dtype"]]
    shape = feature["shape"]
    return value if list(shape) == [1] else pa.list_(value, shape[0])


def _frame_columns(store: EpisodeStore, episode: int, task_index: int, first_index: int) -> dict[str, np.ndarray]:
    """The data parquet's columns for one episode (numpy, one row per frame)."""
    info = store.episodes[episode]
    rows = {name: store.lowdim(name, episode) for name in LOWDIM_NAMES}
    length = info.length
    state = np.concatenate([rows["base_length"][:, None], rows["joint_angles"]], axis=1).astype(np.float32)
    return {
        "observation.state": state,
        "action": rows["action"].astype(np.float32),
        "timestamp": (np.arange(length) / store.meta.control_hz).astype(np.float32),
        "frame_index": np.arange(length, dtype=np.int64),
        "episode_index": np.full(length, episode, np.int64),
        "index": first_index + np.arange(length, dtype=np.int64),
        "task_index": np.full(length, task_index, np.int64),
        "panovine.robot_time": rows["t"].astype(np.float64),
        "panovine.encoder_ticks": rows["encoder_ticks"].astype(np.int64),
        "panovine.imu_quat": rows["imu_quat"].reshape(length, 24).astype(np.float32),
        "panovine.camera_revealed": rows["camera_revealed"].astype(bool),
    }


def _table(columns: dict[str, np.ndarray], features: dict[str, dict]):
    import pyarrow as pa

    arrays = []
    for name, values in columns.items():
        kind = _arrow_type(features[name])
        if pa.types.is_fixed_size_list(kind):
            flat = pa.array(np.ascontiguousarray(values).reshape(-1), type=kind.value_type)
            arrays.append(pa.FixedSizeListArray.from_arrays(flat, kind.list_size))
        else:
            arrays.append(pa.array(values, type=kind))
    return pa.Table.from_arrays(arrays, names=list(columns))


# ------------------------------------------------------------------------------------------ statistics


def _numeric_stats(values: np.ndarray) -> dict[str, list]:
    """LeRobot's per-feature statistics over axis 0 of (N, D) values."""
    data = np.asarray(values, np.float64).reshape(len(values), -1)
    stats = {"min": data.min(0), "max": data.max(0), "mean": data.mean(0), "std": data.std(0), "count": [len(data)]}
    for q in QUANTILES:
        stats[f"q{round(q * 100):02d}"] = np.quantile(data, q, axis=0)
    return {k: np.asarray(v).tolist() for k, v in stats.items()}


class _ImageStats:
    """Per-channel statistics of sampled frames in [0, 1], shaped (3, 1, 1) as LeRobot stores them."""

    def __init__(self) -> None:
        self.count = 0
        self.total = np.zeros(3)
        self.squares = np.zeros(3)
        self.low = np.full(3, np.inf)
        self.high = np.full(3, -np.inf)

    def add(self, rgb: np.ndarray) -> None:
        pixels = rgb.reshape(-1, 3)
        wide = pixels.astype(np.int32)
        self.count += 1
        self.total += pixels.sum(0, dtype=np.int64) / (255.0 * len(pixels))
        self.squares += np.einsum("ij,ij->j", wide, wide) / (255.0**2 * len(pixels))
        self.low = np.minimum(self.low, pixels.min(0) / 255.0)
        self.high = np.maximum(self.high, pixels.max(0) / 255.0)

    def merged(self, other: "_ImageStats") -> "_ImageStats":
        out = _ImageStats()
        out.count, out.total, out.squares = self.count + other.count, self.total + other.total, self.squares + other.squares
        out.low, out.high = np.minimum(self.low, other.low), np.maximum(self.high, other.high)
        return out

    def to_json(self) -> dict[str, list]:
        mean = self.total / max(self.count, 1)
        std = np.sqrt(np.maximum(self.squares / max(self.count, 1) - mean**2, 0.0))
        shaped = lambda v: np.asarray(v).reshape(3, 1, 1).tolist()  # noqa: E731
        return {"min": shaped(self.low), "max": shaped(self.high), "mean": shaped(mean), "std": shaped(std),
                "count": [self.count]}


def _decode_jpeg(jpeg: bytes) -> np.ndarray:
    return cv2.cvtColor(cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)


# ------------------------------------------------------------------------------------------ video


class _VideoWriter:
    """One camera's mp4: episodes appended one after another; a new file past VIDEO_FILE_MB."""

    def __init__(self, root: Path, key: str, codec: str, fps: int, size: tuple[int, int]):
        self.root, self.key, self.codec, self.fps, self.size = root, key, codec, fps, size
        self.chunk, self.file = 0, 0
        self.frames = 0  # in the current file
        self.bytes = 0  # of video muxed into the current file
        self.container = None
        self.stream = None

    @property
    def path(self) -> Path:
        return self.root / VIDEO_PATH.format(video_key=self.key, chunk_index=self.chunk, file_index=self.file)

    def _open(self) -> None:
        import av

        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.container = av.open(str(self.path), "w", format="mp4")
        height, width = self.size
        if self.codec == "mjpeg":
            self.stream = self.container.add_stream("mjpeg", rate=self.fps)
            self.stream.pix_fmt = "yuvj420p"
        else:
            name, options = _ENCODERS[self.codec]
            self.stream = self.container.add_stream(name, rate=self.fps, options=dict(options))
            self.stream.pix_fmt = "yuv420p"
        self.stream.width, self.stream.height = width, height
        self.frames = self.bytes = 0

    def start_episode(self) -> tuple[int, int, float]:
        """(chunk, file, from_timestamp) of the episode about to be written."""
        if self.container is not None and self.bytes >= VIDEO_FILE_MB * 1024 * 1024:
            self.close()
            self.file += 1
            if self.file == CHUNKS_SIZE:
                self.chunk, self.file = self.chunk + 1, 0
        if self.container is None:
            self._open()
        return self.chunk, self.file, self.frames / self.fps

    def add(self, jpeg: bytes) -> None:
        import av

        if self.codec == "mjpeg":  # the recorded JPEG, as it is
            packet = av.Packet(jpeg)
            packet.stream = self.stream
            packet.time_base = fractions.Fraction(1, self.fps)
            packet.pts = packet.dts = self.frames
            packet.is_keyframe = True
            self._mux(packet)
        else:
            frame = av.VideoFrame.from_ndarray(_decode_jpeg(jpeg), format="rgb24")
            frame.pts = self.frames
            frame.time_base = fractions.Fraction(1, self.fps)
            for packet in self.stream.encode(frame):
                self._mux(packet)
        self.frames += 1

    def _mux(self, packet) -> None:
        self.bytes += packet.size
        self.container.mux(packet)

    def info(self) -> dict:
        height, width = self.size
        return {"video.height": height, "video.width": width, "video.codec": self.codec,
                "video.pix_fmt": self.stream.pix_fmt if self.stream is not None else None, "video.is_depth_map": False,
                "video.fps": self.fps, "video.channels": 3, "has_audio": False}

    def close(self) -> None:
        if self.container is None:
            return
        if self.codec != "mjpeg":
            for packet in self.stream.encode():
                self._mux(packet)
        self.container.close()
        self.container = None


def _video_packets(path: Path) -> Iterator[tuple[float, bytes | np.ndarray, str]]:
    """(time, JPEG bytes for mjpeg else an RGB frame, codec) of every frame of one video file, in order."""
    import av

    with av.open(str(path)) as container:
        stream = container.streams.video[0]
        codec = stream.codec_context.name
        if codec == "mjpeg":
            for packet in container.demux(stream):
                if packet.size:
                    yield float(packet.pts * packet.time_base), bytes(packet), codec
        else:
            for frame in container.decode(stream):
                yield float(frame.pts * frame.time_base), frame.to_ndarray(format="rgb24"), codec


# ------------------------------------------------------------------------------------------ export


@dataclass(frozen=True)
class ExportSummary:
    out: Path
    episodes: int
    frames: int
    cameras: int
    codec: str


def _fps(control_hz: float) -> int:
    if abs(control_hz - round(control_hz)) > 1e-9:
        raise LeRobotFormatError(f"LeRobot datasets have a whole number of frames per second; this store runs at {control_hz:g} Hz")
    return int(round(control_hz))


def _pandas_index_metadata(index: str, columns: list[tuple[str, str, str]]) -> bytes:
    """The schema metadata with which pandas reads column `index` back as the table's index."""
    return json.dumps({
        "index_columns": [index], "column_indexes": [], "creator": {"library": "pyarrow"},
        "columns": [{"name": n, "field_name": n, "pandas_type": p, "numpy_type": t, "metadata": None} for n, p, t in columns],
    }).encode()


def export_lerobot(store_path: str | Path, out: str | Path, codec: str = "h264", progress: bool = True) -> ExportSummary:
    """Write the store at `store_path` as a LeRobot v3.0 dataset at `out` (a new folder): complete, or
    not there at all if anything fails."""
    if codec not in CODECS:
        raise ValueError(f"codec must be one of {CODECS}, got {codec!r}")
    _require_dependencies()
    import pyarrow as pa
    import pyarrow.parquet as pq

    store = EpisodeStore(store_path)
    out = check_output(out, directory=True, overwrite=False)
    if store.num_episodes == 0:
        raise LeRobotFormatError(f"{store.path} holds no episodes")
    meta = store.meta
    fps = _fps(meta.control_hz)
    height, width = meta.image_size
    if codec != "mjpeg" and (height % 2 or width % 2):
        raise LeRobotFormatError(f"{codec} needs even frame sizes, the store's are {height}x{width}: use --codec mjpeg")
    features = _lowdim_features(meta.num_cameras)
    tasks = sorted({ep.task for ep in store.episodes})
    task_index = {task: i for i, task in enumerate(tasks)}
    keys = [image_key(name) for name in meta.camera_names]
    with staged(out, directory=True) as partial:
        videos = [_VideoWriter(partial, key, codec, fps, meta.image_size) for key in keys]
        writer, data_file, episode_rows, all_columns = None, (0, 0), [], {name: [] for name in features}
        image_stats = [_ImageStats() for _ in keys]
        try:
            bar = progress_bar(total=store.num_frames, desc=f"exporting {store.path.name}", unit="frame", enabled=progress)
            with bar:
                for number, info in enumerate(store.episodes):
                    columns = _frame_columns(store, number, task_index[info.task], info.start)
                    if writer is not None and (partial / DATA_PATH.format(chunk_index=data_file[0], file_index=data_file[1])).stat().st_size >= DATA_FILE_MB * 1024 * 1024:
                        writer.close()
                        writer, data_file = None, (data_file[0] + (data_file[1] + 1) // CHUNKS_SIZE, (data_file[1] + 1) % CHUNKS_SIZE)
                    if writer is None:
                        path = partial / DATA_PATH.format(chunk_index=data_file[0], file_index=data_file[1])
                        path.parent.mkdir(parents=True, exist_ok=True)
                        writer = pq.ParquetWriter(str(path), _table(columns, features).schema)
                    writer.write_table(_table(columns, features))
                    row = {"episode_index": number, "tasks": [info.task], "length": info.length,
                           "data/chunk_index": data_file[0], "data/file_index": data_file[1],
                           "dataset_from_index": info.start, "dataset_to_index": info.end,
                           "meta/episodes/chunk_index": 0, "meta/episodes/file_index": 0}
                    sample = set(np.linspace(0, info.length - 1, min(IMAGE_STATS_FRAMES, info.length)).round().astype(int))
                    for camera, (key, video) in enumerate(zip(keys, videos)):
                        chunk, file, start = video.start_episode()
                        episode_stats = _ImageStats()
                        for offset in range(info.length):
                            jpeg = store.frame_jpeg(camera, info.start + offset)
                            video.add(jpeg)
                            if offset in sample:
                                episode_stats.add(_decode_jpeg(jpeg))
                        image_stats[camera] = image_stats[camera].merged(episode_stats)
                        row.update({f"videos/{key}/chunk_index": chunk, f"videos/{key}/file_index": file,
                                    f"videos/{key}/from_timestamp": start,
                                    f"videos/{key}/to_timestamp": start + info.length / fps})
                        row.update({f"stats/{key}/{k}": v for k, v in episode_stats.to_json().items()})
                    for name, values in columns.items():
                        all_columns[name].append(values)
                        row.update({f"stats/{name}/{k}": v for k, v in _numeric_stats(values).items()})
                    episode_rows.append(row)
                    bar.update(info.length)
        finally:
            if writer is not None:
                writer.close()
            for video in videos:
                video.close()
        stats = {name: _numeric_stats(np.concatenate(values)) for name, values in all_columns.items()}
        stats.update({key: s.to_json() for key, s in zip(keys, image_stats)})
        for key, video in zip(keys, videos):
            features[key] = {"dtype": "video", "shape": [height, width, 3], "names": ["height", "width", "channels"],
                             "info": video.info()}
        (partial / "meta/episodes/chunk-000").mkdir(parents=True)
        pq.write_table(pa.Table.from_pylist(episode_rows), str(partial / EPISODES_PATH))
        task_table = pa.table({"task_index": pa.array(range(len(tasks)), pa.int64()), "task": pa.array(tasks, pa.string())})
        task_table = task_table.replace_schema_metadata({b"pandas": _pandas_index_metadata(
            "task", [("task_index", "int64", "int64"), ("task", "unicode", "object")])})
        pq.write_table(task_table, str(partial / "meta/tasks.parquet"))
        info = {
            "codebase_version": CODEBASE_VERSION, "robot_type": ROBOT_TYPE, "fps": fps,
            "total_episodes": store.num_episodes, "total_frames": store.num_frames, "total_tasks": len(tasks),
            "chunks_size": CHUNKS_SIZE, "data_files_size_in_mb": DATA_FILE_MB, "video_files_size_in_mb": VIDEO_FILE_MB,
            "splits": {"train": f"0:{store.num_episodes}"}, "data_path": DATA_PATH, "video_path": VIDEO_PATH,
            "features": features,
        }
        _write_json(partial / "meta/info.json", info)
        _write_json(partial / "meta/stats.json", stats)
        _write_json(partial / "meta/panovine.json", {
            "store_meta": meta.to_json(),
            "episodes": [{"seed": ep.seed, "success": ep.success, "info": ep.info, "jpeg_quality": ep.jpeg_quality}
                         for ep in store.episodes],
        })
    return ExportSummary(out, store.num_episodes, store.num_frames, meta.num_cameras, codec)


def _write_json(path: Path, value) -> None:
    path.write_text(json.dumps(value, indent=2, allow_nan=False) + "\n")


# ------------------------------------------------------------------------------------------ import


@dataclass(frozen=True)
class ImportSummary:
    out: Path
    episodes: int
    frames: int
    cameras: int
    exact_images: bool  # the JPEGs came out of the videos as they went in (mjpeg)


def _read_json(path: Path) -> dict:
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise LeRobotFormatError(f"{path.parent.parent}: not a LeRobot dataset (no {path.relative_to(path.parent.parent)})") from None
    except json.JSONDecodeError as err:
        raise LeRobotFormatError(f"{path}: not valid JSON ({err})") from None


def _column(table, name: str, width: int | None = None) -> np.ndarray:
    column = table.column(name).combine_chunks()
    if width is None:
        return column.to_numpy(zero_copy_only=False)
    return column.flatten().to_numpy(zero_copy_only=False).reshape(len(column), width)


def import_lerobot(source: str | Path, out: str | Path, progress: bool = True) -> ImportSummary:
    """Read the LeRobot v3.0 dataset at `source` into a new demonstration store at `out`: complete, or not
    there at all. A dataset that is damaged, incomplete or not of this layout is a LeRobotFormatError."""
    _require_dependencies()
    import av
    import pyarrow as pa

    source = Path(source)
    out = check_output(out, directory=True, overwrite=False)
    try:
        return _import(source, out, progress)
    except (pa.ArrowException, av.error.FFmpegError) as err:  # a parquet or video file that does not read
        raise LeRobotFormatError(f"{source}: a file of the dataset is damaged ({str(err).splitlines()[0]})") from None
    except (FileNotFoundError, KeyError) as err:  # a file or a metadata field the layout has is not there
        raise LeRobotFormatError(f"{source}: not a complete LeRobot v3.0 dataset (missing {err})") from None


def _import(source: Path, out: Path, progress: bool) -> ImportSummary:
    import pyarrow.parquet as pq

    from panovine.robot_model import RobotModel

    info = _read_json(source / "meta/info.json")
    version = str(info.get("codebase_version", ""))
    if not version.startswith("v3."):
        raise LeRobotFormatError(f"{source}: LeRobot format {version or 'unknown'}; this reads v3.x (convert older ones with LeRobot's convert_dataset_v21_to_v30)")
    features = info.get("features", {})
    for name in ("observation.state", "action"):
        if name not in features or list(features[name].get("shape", [])) != [ACTION_DIM]:
            raise LeRobotFormatError(f"{source}: needs feature {name!r} of {ACTION_DIM} values ([base length, 6 joint angles])")
    keys = [k for k, f in features.items() if f.get("dtype") == "video"]
    if not keys:
        raise LeRobotFormatError(f"{source}: no video feature (observation.images.*) to import")
    ours = _read_json(source / "meta/panovine.json") if (source / "meta/panovine.json").is_file() else None
    height, width = features[keys[0]]["shape"][:2]
    model = RobotModel.load()
    if ours is not None:
        meta = StoreMeta.from_json(ours["store_meta"], f"{source}/meta/panovine.json: store_meta")
        if meta.num_cameras != len(keys):
            raise LeRobotFormatError(f"{source}: meta/panovine.json names {meta.num_cameras} cameras, the dataset has {len(keys)} videos")
        keys = [image_key(name) for name in meta.camera_names]
    else:
        names = tuple(k.removeprefix("observation.images.") for k in keys)
        meta = StoreMeta(camera_names=names, image_size=(int(height), int(width)), control_hz=float(info["fps"]),
                         robot_model=model.to_mapping(), calibration=model.calibration.to_mapping())
    if meta.robot_model:
        model = RobotModel.from_mapping(meta.robot_model, f"{source} robot model")
    tasks = pq.read_table(str(source / "meta/tasks.parquet"))
    task_names = dict(zip(_column(tasks, "task_index").tolist(), _column(tasks, "task").tolist()))
    episodes = sorted(pq.read_table(str(source / "meta/episodes")).to_pylist(), key=lambda e: e["episode_index"])
    readers: dict[str, tuple[tuple[int, int], Iterator, list]] = {}
    exact = True

    def frames_of(key: str, episode: dict, quality: int) -> Iterator[bytes]:
        """The JPEGs of `episode` from `key`'s video, read on from where the last episode stopped."""
        nonlocal exact
        where = (episode[f"videos/{key}/chunk_index"], episode[f"videos/{key}/file_index"])
        if key not in readers or readers[key][0] != where:
            path = source / info["video_path"].format(video_key=key, chunk_index=where[0], file_index=where[1])
            readers[key] = (where, _video_packets(path), [])
        _, packets, held = readers[key]
        start, end = episode[f"videos/{key}/from_timestamp"], episode[f"videos/{key}/to_timestamp"]
        while True:
            item = held.pop() if held else next(packets, None)
            if item is None:
                return
            t, content, codec = item
            if t < start - _TIME_TOLERANCE:
                continue
            if t >= end - _TIME_TOLERANCE:
                held.append(item)  # the next episode's first frame
                return
            image = cv2.imdecode(np.frombuffer(content, np.uint8), cv2.IMREAD_COLOR) if codec == "mjpeg" else content
            if image is None or image.shape[:2] != meta.image_size:  # the store's frames have one size
                got = "no JPEG" if image is None else f"{image.shape[0]}x{image.shape[1]}"
                raise LeRobotFormatError(f"{source}: the frame of {key} at {t:.3f} s is {got}, expected "
                                         f"{meta.image_size[0]}x{meta.image_size[1]}")
            if codec == "mjpeg":  # stored as it is
                yield content
            else:
                exact = False
                ok, jpeg = cv2.imencode(".jpg", cv2.cvtColor(content, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, quality])
                yield jpeg.tobytes()

    data_tables: dict[tuple[int, int], object] = {}
    total = sum(e["length"] for e in episodes)
    with staged(out, directory=True) as partial:
        with EpisodeWriter(partial, meta) as writer, \
                progress_bar(total=total, desc=f"importing {source.name}", unit="frame", enabled=progress) as bar:
            for episode in episodes:
                where = (episode["data/chunk_index"], episode["data/file_index"])
                if where not in data_tables:
                    data_tables.clear()  # episodes come in file order: one data file in memory at a time
                    data_tables[where] = pq.read_table(str(source / info["data_path"].format(chunk_index=where[0], file_index=where[1])))
                table = data_tables[where]
                indices = _column(table, "episode_index")
                rows = table.filter(indices == episode["episode_index"])
                order = np.argsort(_column(rows, "frame_index"), kind="stable")
                rows = rows.take(order)
                number = episode["episode_index"]
                extra = ours["episodes"][number] if ours is not None else {"seed": number, "success": True,
                                                                          "info": {"source": str(source), "episode_index": number},
                                                                          "jpeg_quality": meta.jpeg_quality}
                lowdim = _store_rows(rows, meta, model)
                if len(lowdim["t"]) != episode["length"]:
                    raise LeRobotFormatError(f"{source}: episode {number} has {len(lowdim['t'])} data rows, its metadata says {episode['length']}")
                task = task_names[int(_column(rows, "task_index")[0])] if len(rows) else episode["tasks"][0]
                writer.write_episode(task, extra["seed"], extra["success"], extra["info"], lowdim,
                                     lambda camera: frames_of(keys[camera], episode, extra["jpeg_quality"]),
                                     extra["jpeg_quality"])
                bar.update(episode["length"])
            count, frames = len(writer.episodes), writer.num_frames
    return ImportSummary(out, count, frames, meta.num_cameras, exact)


def _store_rows(rows, meta: StoreMeta, model) -> dict[str, np.ndarray]:
    """The store's low-dimensional arrays from a dataset's data rows (ours or another lab's)."""
    names = set(rows.column_names)
    state = _column(rows, "observation.state", ACTION_DIM).astype(np.float32)
    length = len(state)
    out = {
        "t": _column(rows, "panovine.robot_time") if "panovine.robot_time" in names else _column(rows, "timestamp"),
        "base_length": state[:, 0],
        "joint_angles": state[:, 1:],
        "action": _column(rows, "action", ACTION_DIM),
    }
    if "panovine.encoder_ticks" in names:
        out["encoder_ticks"] = _column(rows, "panovine.encoder_ticks", 12)
        out["imu_quat"] = _column(rows, "panovine.imu_quat", 24).reshape(length, 6, 4)
        out["camera_revealed"] = _column(rows, "panovine.camera_revealed", meta.num_cameras)
    else:  # recorded elsewhere: what the robot model says about these angles and lengths
        out["encoder_ticks"] = np.stack([model.calibration.encoder_ticks(angles) for angles in out["joint_angles"]])
        out["imu_quat"] = np.tile(np.array([1.0, 0.0, 0.0, 0.0], np.float32), (length, 6, 1))
        if meta.num_cameras == len(model.cameras):
            out["camera_revealed"] = np.stack([model.revealed_cameras(length_m) for length_m in out["base_length"]])
        else:
            out["camera_revealed"] = np.ones((length, meta.num_cameras), bool)
    out["t"] = np.asarray(out["t"], np.float64)
    return out
