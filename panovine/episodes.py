"""The demonstration store: episodes recorded at the control rate (15 Hz), written by the simulator's
`collect` and the real robot's teleop recorder, read by the policy's data loader::

    with EpisodeWriter("data/course.zarr", StoreMeta(camera_names, (96, 96))) as writer:
        with writer.episode(task="course", seed=3) as ep:
            for ...: ep.add(obs, action)        # Observation, PositionAction: one control step
            ep.finish(success=True, info={...})   # the episode exists from here on
    store = EpisodeStore("data/course.zarr")      # store.episodes, .lowdim("action"), .frame(cam, row)

Layout (a zarr v3 directory, readable with plain zarr-python; diffusion-policy's `data/` + `meta/`
convention)::

    STORE/zarr.json            root attributes: format name + version, `store_meta` (camera names and
                               order, image size, control rate, robot model, calibration, JPEG quality)
                               and `episodes` (task, seed, success, start, end, jpeg_quality, info each)
    STORE/data/t               (N,) f64            robot clock, s
    STORE/data/joint_angles    (N, 6) f32          rad
    STORE/data/base_length     (N,) f32            m
    STORE/data/encoder_ticks   (N, 12) i32
    STORE/data/imu_quat        (N, 6, 4) f32       (w, x, y, z)
    STORE/data/camera_revealed (N, C) bool
    STORE/data/action          (N, 7) f32          `PositionAction.vector()`
    STORE/data/camera_00 ...   (N,) variable-length bytes, chunk = 1 frame: one JPEG (RGB) per frame
    STORE/data/frame_crc32     (N, C) u32          CRC-32 of each frame's JPEG bytes (see Integrity)
    STORE/meta/episode_ends    (E,) i64            exclusive end row of each episode

Images: one JPEG per frame in a variable-length-bytes array (zarr-python's `vlen-bytes` codec) rather
than a custom JPEG codec behind a (N, H, W, 3) uint8 array. A custom codec makes the arrays unreadable
by any zarr that has not imported this module; with vlen-bytes, `zarr.open_group(p)["data/camera_00"]
[i:i+1][0]` is a standard JPEG file that any decoder opens (zarr-python stores the type as its
`variable_length_bytes` extension, which has no v3 specification yet, so other zarr libraries may not
read it; a custom codec would be no better there). Each frame is its own chunk object, and this
module reads and writes those objects straight from and to their files (`data/camera_00/c/<row>`,
checked at open to be exactly that layout), because zarr-python 3 spends ~1 ms per call on a frame
whose JPEG takes ~0.1 ms to encode or decode.

Crash safety: the commit point of an episode is one write of the root `zarr.json` (its `episodes`
attribute); everything else an episode writes happens before it, in rows at or past the committed frame
count. Frame files are written while recording, past every array's shape; at commit the arrays grow
over them, the low-dimensional rows and `episode_ends` are written, then the root metadata. zarr-python
>= 3.1.3 writes every LocalStore object through a temporary file and a rename, so a SIGKILL leaves each
file either old or new, never torn: committed rows that share a low-dimensional chunk with new rows
survive a kill during that chunk's rewrite (the writer refuses older zarr). Readers trust only the
`episodes` attribute, so rows of an unfinished episode are invisible to them; the next writer deletes
them before it appends. Durability against power loss (fsync) is not attempted.

Integrity: every frame's JPEG has its CRC-32 in `data/frame_crc32`, and every episode a `fingerprint`
(SHA-256 of its record, low-dimensional rows and frame checksums) in its record; `frame_checksums: true`
marks the episodes whose rows of `frame_crc32` are valid. Reading a frame checks its CRC (a flipped bit
in a stored JPEG is a StoreError naming the frame and episode, not a silently wrong image), and
`check_store` verifies a whole store (`panovine data check`). Both are optional in the format: a store
recorded before them (or appended to by such a panovine) still opens, and its episodes are reported as
unchecked, their frames verified by decoding instead; `merge_stores` skips episodes whose fingerprint the
target already holds, so merging is idempotent and an interrupted merge resumes.

Concurrency: one writer per store at a time (an advisory `flock` on the store directory, released by
the kernel if the writer dies); readers may open the store at any time, also while it is being
appended to, and in forked DataLoader workers (no open file handles are kept).
"""

from __future__ import annotations

import contextlib
import dataclasses
import fcntl
import json
import math
import os
import re
import hashlib
import struct
import warnings
import zlib
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from importlib.metadata import version as installed_version
from pathlib import Path

import cv2
import numpy as np
import zarr

from panovine.errors import UserError
from panovine.outputs import staged
from panovine.robot import ACTION_DIM, CONTROL_HZ, NUM_ENCODERS, NUM_JOINTS, NUM_LOCAL_UNITS, Observation, PositionAction

FORMAT_NAME = "panovine.episodes"
FORMAT_VERSION = 1

LOWDIM_NAMES = ("t", "joint_angles", "base_length", "encoder_ticks", "imu_quat", "camera_revealed", "action")
CHECKSUM_ARRAY = "frame_crc32"  # (N, C) uint32 under data/: CRC-32 of every frame's JPEG bytes
_LOWDIM_ROWS_PER_CHUNK = 2048  # ~2 min at 15 Hz; an episode commit rewrites at most one shared chunk
_ATOMIC_LOCAL_STORE_ZARR = (3, 1, 3)  # first zarr-python whose LocalStore writes by temp file + rename
_VLEN_HEADER = struct.Struct("<II")  # vlen-bytes chunk: item count, then (length, bytes) per item


def pack_frame_chunk(jpeg: bytes) -> bytes:
    """The chunk object zarr's vlen-bytes codec stores for a one-item chunk holding `jpeg`."""
    return _VLEN_HEADER.pack(1, len(jpeg)) + jpeg


def frame_checksum(jpeg: bytes) -> int:
    """The checksum a store keeps of one frame's JPEG bytes (CRC-32, as zlib computes it)."""
    return zlib.crc32(jpeg)


def unpack_frame_chunk(blob: bytes, where: str) -> bytes:
    """Inverse of pack_frame_chunk; refuses anything that is not exactly one item."""
    if len(blob) < _VLEN_HEADER.size:
        raise StoreError(f"{where}: truncated chunk")
    count, length = _VLEN_HEADER.unpack_from(blob)
    if count != 1 or len(blob) != _VLEN_HEADER.size + length:
        raise StoreError(f"{where}: not a one-frame vlen-bytes chunk (truncated or overwritten)")
    return blob[_VLEN_HEADER.size :]


class StoreError(UserError):
    """A store that cannot be opened or written as asked; the message is one line for the user."""


class LayoutMismatchError(StoreError):
    """Appending to a store whose camera layout or control rate differs from the writer's."""


def lowdim_layout(num_cameras: int) -> dict[str, tuple[np.dtype, tuple[int, ...]]]:
    """name -> (dtype, shape of one row)."""
    return {
        "t": (np.dtype(np.float64), ()),
        "joint_angles": (np.dtype(np.float32), (NUM_JOINTS,)),
        "base_length": (np.dtype(np.float32), ()),
        "encoder_ticks": (np.dtype(np.int32), (NUM_ENCODERS,)),
        "imu_quat": (np.dtype(np.float32), (NUM_LOCAL_UNITS, 4)),
        "camera_revealed": (np.dtype(bool), (num_cameras,)),
        "action": (np.dtype(np.float32), (ACTION_DIM,)),
    }


def image_array_name(camera: int) -> str:
    """Name of camera `camera`'s array under `data/` (camera names may hold '/', so arrays go by index)."""
    return f"camera_{camera:02d}"


def _json_normalised(value, where: str):
    """The value as JSON gives it back (tuples become lists), so stored and given metadata compare equal."""
    try:
        return json.loads(json.dumps(value, allow_nan=False))
    except (TypeError, ValueError) as err:
        raise ValueError(f"{where} must be JSON-serialisable ({err})") from None


# --------------------------------------------------------------------------------------------- metadata


@dataclass(frozen=True)
class StoreMeta:
    """What a store says about every episode in it. Camera names, their order, the image size and the
    control rate are the layout: an append must match them exactly."""

    camera_names: tuple[str, ...]
    image_size: tuple[int, int]  # (H, W)
    control_hz: float = CONTROL_HZ
    robot_model: dict = field(default_factory=dict)
    calibration: dict = field(default_factory=dict)
    jpeg_quality: int = 90

    def __post_init__(self) -> None:
        names = tuple(self.camera_names)
        if not names or not all(isinstance(n, str) and n for n in names):
            raise ValueError("camera_names must be a non-empty list of non-empty strings")
        if len(set(names)) != len(names):
            raise ValueError(f"camera_names must be unique, got {list(names)}")
        size = tuple(self.image_size)
        if len(size) != 2 or not all(isinstance(v, (int, np.integer)) and v > 0 for v in size):
            raise ValueError(f"image_size must be (height, width) in positive integers, got {self.image_size}")
        if not (isinstance(self.control_hz, (int, float)) and math.isfinite(self.control_hz) and self.control_hz > 0):
            raise ValueError(f"control_hz must be a positive number, got {self.control_hz!r}")
        if not (isinstance(self.jpeg_quality, (int, np.integer)) and 1 <= self.jpeg_quality <= 100):
            raise ValueError(f"jpeg_quality must be an integer in 1..100, got {self.jpeg_quality!r}")
        for key in ("robot_model", "calibration"):
            if not isinstance(getattr(self, key), dict):
                raise ValueError(f"{key} must be a dict, got {type(getattr(self, key)).__name__}")
            object.__setattr__(self, key, _json_normalised(getattr(self, key), key))
        object.__setattr__(self, "camera_names", names)
        object.__setattr__(self, "image_size", (int(size[0]), int(size[1])))
        object.__setattr__(self, "control_hz", float(self.control_hz))
        object.__setattr__(self, "jpeg_quality", int(self.jpeg_quality))

    @property
    def num_cameras(self) -> int:
        return len(self.camera_names)

    def to_json(self) -> dict:
        return {
            "camera_names": list(self.camera_names),
            "image_size": list(self.image_size),
            "control_hz": self.control_hz,
            "robot_model": self.robot_model,
            "calibration": self.calibration,
            "jpeg_quality": self.jpeg_quality,
        }

    @classmethod
    def from_json(cls, data, where: str = "store_meta") -> "StoreMeta":
        """Parse stored metadata; errors name the offending key."""
        if not isinstance(data, dict):
            raise StoreError(f"{where}: expected a mapping, got {type(data).__name__}")
        required = ("camera_names", "image_size", "control_hz", "robot_model", "calibration", "jpeg_quality")
        missing = [k for k in required if k not in data]
        if missing:
            raise StoreError(f"{where}: missing key {missing[0]!r}")
        unknown = sorted(set(data) - set(required))
        if unknown:
            raise StoreError(f"{where}: unknown key {unknown[0]!r}")
        fields = {}
        for key in required:
            try:
                fields[key] = cls._parse_field(key, data[key])
            except ValueError as err:
                raise StoreError(f"{where}.{key}: {err}") from None
        return cls(**fields)

    @staticmethod
    def _parse_field(key: str, value):
        if key == "camera_names":
            if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
                raise ValueError("expected a list of strings")
            return tuple(value)
        if key == "image_size":
            if not isinstance(value, list) or len(value) != 2 or not all(type(v) is int and v > 0 for v in value):
                raise ValueError("expected [height, width] in positive integers")
            return tuple(value)
        if key == "control_hz":
            if type(value) not in (int, float) or not value > 0:
                raise ValueError("expected a positive number")
            return float(value)
        if key == "jpeg_quality":
            if type(value) is not int or not 1 <= value <= 100:
                raise ValueError("expected an integer in 1..100")
            return value
        if not isinstance(value, dict):  # robot_model, calibration
            raise ValueError("expected a mapping")
        return value

    def layout_differences(self, other: "StoreMeta") -> list[str]:
        """Human-readable differences that make `other`'s frames incompatible with this store."""
        out = []
        if self.num_cameras != other.num_cameras:
            out.append(f"camera count {self.num_cameras} != {other.num_cameras}")
        elif self.camera_names != other.camera_names:
            first = next(i for i, (a, b) in enumerate(zip(self.camera_names, other.camera_names)) if a != b)
            out.append(
                f"camera names differ (first at index {first}: {self.camera_names[first]!r} != "
                f"{other.camera_names[first]!r})"
            )
        if self.image_size != other.image_size:
            out.append(f"image size {self.image_size[0]}x{self.image_size[1]} != {other.image_size[0]}x{other.image_size[1]}")
        if self.control_hz != other.control_hz:
            out.append(f"control rate {self.control_hz:g} Hz != {other.control_hz:g} Hz")
        if self.robot_model != other.robot_model:
            out.append("robot model differs")
        if self.calibration != other.calibration:
            out.append("calibration differs")
        return out


@dataclass(frozen=True)
class EpisodeInfo:
    """One committed episode: rows [start, end) of every array."""

    task: str
    seed: int
    success: bool
    start: int
    end: int
    info: dict  # free-form JSON object given to finish()
    jpeg_quality: int
    checksums: bool = False  # its rows of data/frame_crc32 hold its frames' checksums (False: older store)
    fingerprint: str | None = None  # `episode_fingerprint` at commit (None: older store)

    @property
    def length(self) -> int:
        return self.end - self.start

    def to_json(self) -> dict:
        record = {
            "task": self.task,
            "seed": self.seed,
            "success": self.success,
            "start": self.start,
            "end": self.end,
            "jpeg_quality": self.jpeg_quality,
            "info": self.info,
        }
        if self.checksums:
            record["frame_checksums"] = True
        if self.fingerprint is not None:
            record["fingerprint"] = self.fingerprint
        return record

    @classmethod
    def from_json(cls, data, where: str) -> "EpisodeInfo":
        fields = {"task": str, "seed": int, "success": bool, "start": int, "end": int, "jpeg_quality": int, "info": dict}
        optional = {"frame_checksums": ("checksums", bool), "fingerprint": ("fingerprint", str)}
        if not isinstance(data, dict):
            raise StoreError(f"{where}: expected a mapping")
        for key, kind in fields.items():
            if key not in data:
                raise StoreError(f"{where}: missing key {key!r}")
            if type(data[key]) is not kind:
                raise StoreError(f"{where}.{key}: expected {kind.__name__}, got {type(data[key]).__name__}")
        extra = {}
        for key, (name, kind) in optional.items():
            if key in data:
                if type(data[key]) is not kind:
                    raise StoreError(f"{where}.{key}: expected {kind.__name__}, got {type(data[key]).__name__}")
                extra[name] = data[key]
        return cls(**{key: data[key] for key in fields}, **extra)

    def label(self, index: int) -> str:
        """How messages name the episode: `episode 3 (course seed 12)`."""
        return f"episode {index} ({self.task} seed {self.seed})"


def episode_fingerprint(record: EpisodeInfo, lowdim: dict[str, np.ndarray], checksums: np.ndarray) -> str:
    """SHA-256 of what an episode is, wherever it is stored: its record (not its rows), every
    low-dimensional row and every frame checksum. Copies of an episode share it; any change does not."""
    digest = hashlib.sha256(json.dumps(
        [record.task, record.seed, record.success, record.jpeg_quality, record.info], sort_keys=True).encode())
    for name in LOWDIM_NAMES:
        rows = np.asarray(lowdim[name])
        digest.update(name.encode() + np.ascontiguousarray(rows, rows.dtype.newbyteorder("<")).tobytes())
    digest.update(np.ascontiguousarray(checksums, "<u4").tobytes())
    return digest.hexdigest()


def _read_header(root: zarr.Group, path: Path) -> tuple[StoreMeta, list[EpisodeInfo]]:
    attrs = root.attrs.asdict()
    if attrs.get("format") != FORMAT_NAME:
        raise StoreError(f"{path} is a zarr group but not a PanoVine episode store (no format {FORMAT_NAME!r})")
    version = attrs.get("format_version")
    if version != FORMAT_VERSION:
        raise StoreError(f"{path}: store format version {version!r}; this panovine reads version {FORMAT_VERSION}")
    meta = StoreMeta.from_json(attrs.get("store_meta"), where=f"{path}: store_meta")
    records = attrs.get("episodes")
    if not isinstance(records, list):
        raise StoreError(f"{path}: 'episodes' attribute must be a list")
    episodes = [EpisodeInfo.from_json(r, where=f"{path}: episodes[{i}]") for i, r in enumerate(records)]
    expected_start = 0
    for i, ep in enumerate(episodes):
        if ep.start != expected_start or ep.end <= ep.start:
            raise StoreError(f"{path}: episodes[{i}] spans rows {ep.start}..{ep.end}, expected to start at {expected_start}")
        expected_start = ep.end
    return meta, episodes


def _open_root(path: Path, mode: str) -> zarr.Group:
    if not path.exists():
        raise StoreError(f"{path}: no such store")
    if not (path / "zarr.json").is_file():
        raise StoreError(f"{path} is not a PanoVine episode store (no zarr.json)")
    try:
        return zarr.open_group(path, mode=mode)
    except Exception as err:  # zarr raises various types for malformed metadata
        raise StoreError(f"{path} is not a readable zarr group ({type(err).__name__}: {err})") from None


def _check_image_array_layout(path: Path, camera: int) -> Path:
    """The directory of camera `camera`'s chunks, after checking the array is one-JPEG-per-chunk vlen-bytes
    with '/'-separated keys: the layout the fast frame read relies on."""
    array_dir = path / "data" / image_array_name(camera)
    try:
        meta = json.loads((array_dir / "zarr.json").read_text())
    except (OSError, ValueError) as err:
        raise StoreError(f"{path}: image array {image_array_name(camera)} unreadable ({err})") from None
    layout = (
        meta.get("data_type"),
        meta.get("chunk_grid", {}).get("configuration", {}).get("chunk_shape"),
        [c.get("name") for c in meta.get("codecs", [])],
        meta.get("chunk_key_encoding"),
    )
    expected = ("variable_length_bytes", [1], ["vlen-bytes"], {"name": "default", "configuration": {"separator": "/"}})
    if layout != expected:
        raise StoreError(f"{path}: image array {image_array_name(camera)} has layout {layout}, expected {expected}")
    return array_dir / "c"


# ----------------------------------------------------------------------------------------------- reader


class EpisodeStore:
    """Read-only view of the episodes committed when it was opened. Cheap to construct (it reads the root
    metadata and each image array's metadata file); construct one per DataLoader worker."""

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        self._root = _open_root(self.path, mode="r")
        self.meta, self.episodes = _read_header(self._root, self.path)
        self.episode_ends = np.array([ep.end for ep in self.episodes], dtype=np.int64)
        self._chunk_dirs = [_check_image_array_layout(self.path, c) for c in range(self.meta.num_cameras)]
        self._checked = np.array([ep.checksums for ep in self.episodes], dtype=bool)
        self._checksums: np.ndarray | None = None  # data/frame_crc32, read at the first checked frame

    @property
    def num_episodes(self) -> int:
        return len(self.episodes)

    @property
    def num_frames(self) -> int:
        return int(self.episode_ends[-1]) if self.episodes else 0

    def __repr__(self) -> str:
        return f"EpisodeStore({str(self.path)!r}: {self.num_episodes} episodes, {self.num_frames} frames)"

    def lowdim(self, name: str, episode: int | None = None) -> np.ndarray:
        """The committed rows of one low-dimensional array (only episode `episode`'s rows if given), read
        from disk on each call."""
        if name not in LOWDIM_NAMES:
            raise KeyError(f"unknown array {name!r}; the store has {', '.join(LOWDIM_NAMES)}")
        if episode is None:
            return self._root["data"][name][: self.num_frames]
        ep = self.episodes[episode]
        return self._root["data"][name][ep.start : ep.end]

    def _check_frame_address(self, camera: int, index: int) -> None:
        if not 0 <= camera < self.meta.num_cameras:
            raise IndexError(f"camera {camera} out of range (store has {self.meta.num_cameras} cameras)")
        if not 0 <= index < self.num_frames:
            raise IndexError(f"frame {index} out of range (store has {self.num_frames} committed frames)")

    def episode_of(self, index: int) -> int:
        """The episode that frame row `index` belongs to."""
        return int(np.searchsorted(self.episode_ends, index, side="right"))

    @property
    def unchecked_episodes(self) -> list[int]:
        """Episodes recorded without frame checksums (by a panovine before them)."""
        return [i for i, ep in enumerate(self.episodes) if not ep.checksums]

    def stored_checksums(self, episode: int) -> np.ndarray | None:
        """(length, C) uint32: the frame checksums recorded with `episode`, None if it has none."""
        if not self._checked[episode]:
            return None
        ep = self.episodes[episode]
        if self._checksums is None:
            try:
                array = self._root["data"][CHECKSUM_ARRAY]
                self._checksums = np.asarray(array[: self.num_frames], np.uint32)
            except Exception as err:  # zarr raises KeyError, ValueError, codec errors ... for a damaged array
                raise StoreError(f"{self.path}: data/{CHECKSUM_ARRAY} unreadable ({type(err).__name__}: {err})") from None
        if self._checksums.shape != (self.num_frames, self.meta.num_cameras):
            raise StoreError(f"{self.path}: data/{CHECKSUM_ARRAY} has shape {self._checksums.shape}, the store needs "
                             f"{(self.num_frames, self.meta.num_cameras)}")
        return self._checksums[ep.start : ep.end]

    def fingerprint(self, episode: int) -> str:
        """The episode's fingerprint: as recorded, or (a store from before fingerprints) computed from
        its rows and frames now."""
        ep = self.episodes[episode]
        if ep.fingerprint is not None:
            return ep.fingerprint
        checksums = self.stored_checksums(episode)
        if checksums is None:
            checksums = np.array([[frame_checksum(self.frame_jpeg(camera, row, verify=False))
                                   for camera in range(self.meta.num_cameras)] for row in range(ep.start, ep.end)],
                                 np.uint32)
        return episode_fingerprint(ep, {name: self.lowdim(name, episode) for name in LOWDIM_NAMES}, checksums)

    def frame_jpeg(self, camera: int, index: int, verify: bool = True) -> bytes:
        """The stored JPEG of one frame, as plain zarr would return it; its checksum is verified where
        the episode has one (StoreError for a damaged frame)."""
        self._check_frame_address(camera, index)
        chunk = self._chunk_dirs[camera] / str(index)
        try:
            blob = chunk.read_bytes()
        except FileNotFoundError:
            raise StoreError(f"{self.path}: frame {index} of camera {camera} is missing ({chunk})") from None
        jpeg = unpack_frame_chunk(blob, where=f"{self.path}: frame {index} of camera {camera}")
        if verify:
            episode = self.episode_of(index)
            checksums = self.stored_checksums(episode)
            if checksums is not None and frame_checksum(jpeg) != checksums[index - self.episodes[episode].start, camera]:
                raise StoreError(f"{self.path}: frame {index} of camera {camera} ({self.episodes[episode].label(episode)}) "
                                 f"fails its checksum: the store is damaged (`panovine data check {self.path}` lists "
                                 "every damaged episode)")
        return jpeg

    def frame(self, camera: int, index: int) -> np.ndarray:
        """(H, W, 3) uint8 RGB."""
        out = np.empty((*self.meta.image_size, 3), np.uint8)
        self._decode_into(camera, index, out)
        return out

    def frames(self, index: int) -> np.ndarray:
        """(C, H, W, 3) uint8 RGB: every camera at one row."""
        out = np.empty((self.meta.num_cameras, *self.meta.image_size, 3), np.uint8)
        for camera in range(self.meta.num_cameras):
            self._decode_into(camera, index, out[camera])
        return out

    def _decode_into(self, camera: int, index: int, out: np.ndarray) -> None:
        cv2.cvtColor(self.check_decodes(self.frame_jpeg(camera, index), camera, index), cv2.COLOR_BGR2RGB, dst=out)

    def check_decodes(self, jpeg: bytes, camera: int, index: int) -> np.ndarray:
        """The frame decoded (BGR), or StoreError naming it if it is no JPEG of this store's frame size."""
        expected = (*self.meta.image_size, 3)
        bgr = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR)
        if bgr is None or bgr.shape != expected:
            got = "nothing (not a JPEG)" if bgr is None else f"{bgr.shape}"
            episode = self.episode_of(index)
            raise StoreError(f"{self.path}: frame {index} of camera {camera} ({self.episodes[episode].label(episode)}) "
                             f"decodes to {got}, expected {expected}")
        return bgr


# ----------------------------------------------------------------------------------------------- writer


def _require_atomic_local_store() -> None:
    found = installed_version("zarr")
    numbers = tuple(int(part) for part in re.findall(r"\d+", found)[:3])
    if numbers < _ATOMIC_LOCAL_STORE_ZARR:
        need = ".".join(map(str, _ATOMIC_LOCAL_STORE_ZARR))
        raise StoreError(f"recording needs zarr>={need} (atomic LocalStore writes make it crash-safe); found zarr {found}")


@contextlib.contextmanager
def _vlen_spec_warning_silenced():
    """zarr warns on each metadata write of a variable-length-bytes array that the type has no v3
    *specification* yet; zarr-python itself reads and writes it (see the module docstring)."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=r".*does not have a Zarr V3 specification")
        yield


def _create_array(group: zarr.Group, name: str, row_shape: tuple[int, ...], dtype, rows_per_chunk: int, **kwargs):
    return group.create_array(
        name,
        shape=(0, *row_shape),
        chunks=(rows_per_chunk, *row_shape),
        dtype=dtype,
        chunk_key_encoding={"name": "default", "separator": "/"},
        **kwargs,
    )


def _create_checksum_array(data: zarr.Group, num_cameras: int) -> zarr.Array:
    return _create_array(data, CHECKSUM_ARRAY, (num_cameras,), np.uint32, _LOWDIM_ROWS_PER_CHUNK)


def _create_store(path: Path, meta: StoreMeta) -> None:
    """Build an empty store beside `path` and rename it into place, so a crash never leaves half a store."""
    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        with staged(path, directory=True, replace=False) as staging:
            root = zarr.open_group(staging, mode="w")
            data = root.create_group("data")
            for name, (dtype, row_shape) in lowdim_layout(meta.num_cameras).items():
                _create_array(data, name, row_shape, dtype, _LOWDIM_ROWS_PER_CHUNK)
            _create_checksum_array(data, meta.num_cameras)
            with _vlen_spec_warning_silenced():
                for camera, camera_name in enumerate(meta.camera_names):
                    images = _create_array(data, image_array_name(camera), (), "variable_length_bytes", 1, compressors=None)
                    images.attrs.update(
                        {"camera_name": camera_name, "encoding": "jpeg", "colour": "RGB", "frame_shape": [*meta.image_size, 3]}
                    )
            _create_array(root.create_group("meta"), "episode_ends", (), np.int64, 1024)
            root.attrs.update(
                {"format": FORMAT_NAME, "format_version": FORMAT_VERSION, "store_meta": meta.to_json(), "episodes": []}
            )
    except OSError as err:
        if path.is_dir():  # another writer created it first: use theirs
            return
        raise StoreError(f"cannot create store at {path}: {err.strerror or err}") from None


def _encode_jpeg(rgb: np.ndarray, quality: int) -> bytes:
    ok, encoded = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise StoreError("OpenCV failed to JPEG-encode a frame")
    return encoded.tobytes()


class EpisodeWriter:
    """Creates the store at `path`, or opens it to append (its layout must match `meta`). One writer per
    store at a time. Use as a context manager, or call close()."""

    def __init__(self, path: str | os.PathLike, meta: StoreMeta, *, frames_per_block: int = 8):
        """`frames_per_block`: frames buffered before their JPEGs go to disk in one background write."""
        _require_atomic_local_store()
        if frames_per_block < 1:
            raise ValueError(f"frames_per_block must be at least 1, got {frames_per_block}")
        self.path = Path(path)
        self.meta = meta
        self.frames_per_block = frames_per_block
        if self.path.exists() and not self.path.is_dir():
            raise StoreError(f"{self.path} is a file, not a PanoVine episode store")
        if not self.path.exists() or not any(self.path.iterdir()):
            _create_store(self.path, meta)
        _read_header(_open_root(self.path, mode="r"), self.path)  # is it a store at all? (before the lock file)
        self._lock_fd = self._acquire_lock()
        try:
            self._root = _open_root(self.path, mode="r+")  # re-read under the lock: attributes are cached
            stored_meta, self._episodes = _read_header(self._root, self.path)
            differences = stored_meta.layout_differences(meta)
            if differences:
                raise LayoutMismatchError(f"{self.path}: store layout differs from the recorder's: " + "; ".join(differences))
            self._data = self._root["data"]
            self._lowdim_arrays = {name: self._data[name] for name in LOWDIM_NAMES}
            # A store from before frame checksums gets the array now; its old episodes stay unchecked.
            self._checksum_array = self._data[CHECKSUM_ARRAY] if CHECKSUM_ARRAY in self._data else \
                _create_checksum_array(self._data, meta.num_cameras)
            self._image_arrays = [self._data[image_array_name(c)] for c in range(meta.num_cameras)]
            self._chunk_dirs = [_check_image_array_layout(self.path, c) for c in range(meta.num_cameras)]
            for chunk_dir in self._chunk_dirs:
                chunk_dir.mkdir(exist_ok=True)  # zarr would create it with the first chunk
            self._episode_ends_array = self._root["meta"]["episode_ends"]
            self._trim_to_committed()
            self._remove_zarr_temporary_files()
        except BaseException:
            self._release_lock()
            raise
        self._io = ThreadPoolExecutor(max_workers=1, thread_name_prefix="episode-writer")
        self._recording: EpisodeRecording | None = None
        self._closed = False

    def _acquire_lock(self) -> int:
        # Lock the store directory itself: it is never replaced (zarr.json is, by rename) and a lock file
        # would show up to zarr as an unknown node.
        fd = os.open(self.path, os.O_RDONLY | os.O_DIRECTORY)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            raise StoreError(f"{self.path} is open by another recorder (one writer per store)") from None
        return fd

    def _release_lock(self) -> None:
        os.close(self._lock_fd)  # closing the descriptor drops the flock

    @property
    def episodes(self) -> list[EpisodeInfo]:
        return list(self._episodes)

    @property
    def num_frames(self) -> int:
        return self._episodes[-1].end if self._episodes else 0

    def _trim_to_committed(self) -> None:
        """Drop the rows of an episode that never committed."""
        rows = self.num_frames
        for array in (*self._lowdim_arrays.values(), self._checksum_array, *self._image_arrays):
            if array.shape[0] != rows:
                with _vlen_spec_warning_silenced():
                    array.resize((rows, *array.shape[1:]))
        for chunk_dir in self._chunk_dirs:
            # Frames written past the array's shape: from `rows` on, contiguous. Delete the last first so
            # that an interrupted trim still leaves a contiguous run for the next one to find.
            end = rows
            while (chunk_dir / str(end)).exists():
                end += 1
            for row in range(end - 1, rows - 1, -1):
                (chunk_dir / str(row)).unlink()
        ends = np.array([ep.end for ep in self._episodes], np.int64)
        if self._episode_ends_array.shape[0] != ends.size:
            self._episode_ends_array.resize((ends.size,))
            if ends.size:
                self._episode_ends_array[:] = ends

    def episode(self, task: str, seed: int) -> "EpisodeRecording":
        """Start recording an episode; it is stored only when finish() is called."""
        if self._closed:
            raise RuntimeError("the writer is closed")
        if self._recording is not None:
            raise RuntimeError("an episode is already being recorded by this writer")
        if not isinstance(task, str) or not task:
            raise ValueError(f"task must be a non-empty string, got {task!r}")
        self._recording = EpisodeRecording(self, task, int(seed), start=self.num_frames)
        return self._recording

    @property
    def fingerprints(self) -> set[str]:
        """The fingerprints of the committed episodes that have one."""
        return {ep.fingerprint for ep in self._episodes if ep.fingerprint is not None}

    def copy_episode(self, source: EpisodeStore, episode: int) -> EpisodeInfo:
        """Append episode `episode` of another store with the same layout, JPEGs byte for byte (merging
        stores that parallel workers or separate sessions recorded). Every frame is verified on the way
        (its checksum, or decoding where the source has none): a damaged source episode is a StoreError
        and is not appended."""
        if self._closed or self._recording is not None:
            raise RuntimeError("copy_episode needs an open writer with no episode being recorded")
        differences = self.meta.layout_differences(source.meta)
        if differences:
            raise LayoutMismatchError(f"{source.path}: layout differs from {self.path}: " + "; ".join(differences))
        copied = source.episodes[episode]

        def jpegs(camera: int) -> Iterator[bytes]:
            for row in range(copied.start, copied.end):
                jpeg = source.frame_jpeg(camera, row)  # its checksum verified, where the source has them
                if not copied.checksums:
                    source.check_decodes(jpeg, camera, row)
                yield jpeg

        return self.write_episode(copied.task, copied.seed, copied.success, copied.info,
                                  {name: source.lowdim(name, episode) for name in LOWDIM_NAMES}, jpegs,
                                  copied.jpeg_quality)

    def write_episode(self, task: str, seed: int, success: bool, info: dict, lowdim: dict[str, np.ndarray],
                      jpegs: Callable[[int], Iterable[bytes]], jpeg_quality: int) -> EpisodeInfo:
        """Append a whole episode whose frames are already JPEG-encoded (a copy, an import): `lowdim` holds
        every LOWDIM_NAMES array (one row per frame), `jpegs(camera)` yields that camera's JPEG of each
        frame in order. Frame checksums and the fingerprint are computed from what is written, as for a
        recorded episode; all or nothing, like one. Returns the record as stored."""
        if self._closed or self._recording is not None:
            raise RuntimeError("write_episode needs an open writer with no episode being recorded")
        layout = lowdim_layout(self.meta.num_cameras)
        if set(lowdim) != set(layout):
            raise ValueError(f"lowdim must hold exactly {sorted(layout)}, got {sorted(lowdim)}")
        length = len(lowdim["t"])
        rows = {}
        for name, (dtype, row_shape) in layout.items():
            value = np.asarray(lowdim[name])
            if value.shape != (length, *row_shape):
                raise ValueError(f"{name} must have shape {(length, *row_shape)}, got {value.shape}")
            rows[name] = value.astype(dtype)
        if length == 0:
            raise ValueError("cannot write an episode with no frames")
        start = self.num_frames
        record = EpisodeInfo(task, int(seed), bool(success), start, start + length, _json_normalised(info, "info"),
                             int(jpeg_quality))
        checksums = np.empty((length, self.meta.num_cameras), np.uint32)
        try:
            for camera in range(self.meta.num_cameras):
                written = 0
                for offset, jpeg in enumerate(jpegs(camera)):
                    if offset >= length:
                        raise ValueError(f"camera {camera} gives more than {length} frames")
                    checksums[offset, camera] = self._write_frame(camera, start + offset, jpeg)
                    written += 1
                if written != length:
                    raise ValueError(f"camera {camera} gives {written} frames, expected {length}")
            return self._commit(record, rows, checksums)
        except BaseException:
            self._trim_to_committed()
            raise

    def _remove_zarr_temporary_files(self) -> None:
        """zarr writes each object through `NAME.<hex>.partial`; a killed write leaves that file behind.
        Only metadata and low-dimensional chunks go through zarr (see _write_image_block)."""
        zarr_written = [self.path, self.path / "data", self.path / "meta", self.path / "meta" / "episode_ends"]
        zarr_written += [self.path / "data" / image_array_name(c) for c in range(self.meta.num_cameras)]
        leftovers = [p for d in zarr_written for p in d.glob("*.partial")]
        leftovers += [p for name in (*LOWDIM_NAMES, CHECKSUM_ARRAY) for p in (self.path / "data" / name).rglob("*.partial")]
        leftovers += list((self.path / "meta" / "episode_ends").rglob("*.partial"))
        for leftover in leftovers:
            leftover.unlink(missing_ok=True)

    def _write_image_block(self, start: int, block: np.ndarray, quality: int) -> np.ndarray:
        """Runs on the I/O thread: JPEG-encode (OpenCV releases the GIL) and write rows start.. of every
        camera as the chunk objects zarr would write, straight to their files: through zarr this costs
        ~1 ms per frame, 10x the JPEG encoding. No temporary file is needed: these rows are past the
        committed ones, and a torn file of a killed write is rewritten before its row can commit. The
        arrays' shapes grow at commit. Returns the block's frame checksums, (rows, cameras)."""
        checksums = np.empty(block.shape[:2], np.uint32)
        for camera in range(self.meta.num_cameras):
            for offset, frame in enumerate(block[:, camera]):
                checksums[offset, camera] = self._write_frame(camera, start + offset, _encode_jpeg(frame, quality))
        return checksums

    def _write_frame(self, camera: int, row: int, jpeg: bytes) -> int:
        """Write one frame's chunk; returns the frame's checksum."""
        (self._chunk_dirs[camera] / str(row)).write_bytes(pack_frame_chunk(jpeg))
        return frame_checksum(jpeg)

    def _commit(self, record: EpisodeInfo, lowdim: dict[str, np.ndarray], checksums: np.ndarray) -> EpisodeInfo:
        """Grow the arrays over the episode's rows, write its low-dimensional rows, frame checksums and
        episode_ends, then the one write that makes it visible; returns the record as stored."""
        record = dataclasses.replace(record, checksums=True, fingerprint=episode_fingerprint(record, lowdim, checksums))
        for array in self._image_arrays:
            with _vlen_spec_warning_silenced():
                array.resize((record.end,))
        for name, rows in lowdim.items():
            array = self._lowdim_arrays[name]
            array.resize((record.end, *array.shape[1:]))
            array[record.start : record.end] = rows
        self._checksum_array.resize((record.end, self.meta.num_cameras))
        self._checksum_array[record.start : record.end] = checksums
        count = len(self._episodes) + 1
        self._episode_ends_array.resize((count,))
        self._episode_ends_array[count - 1] = record.end
        self._root.attrs.update({"episodes": [ep.to_json() for ep in (*self._episodes, record)]})
        self._episodes.append(record)
        return record

    def _recording_done(self) -> None:
        self._recording = None

    def close(self) -> None:
        """Discard an unfinished episode, trim, release the store. Idempotent."""
        if self._closed:
            return
        try:
            if self._recording is not None:
                self._recording.discard()
        finally:
            self._io.shutdown(wait=True)
            self._release_lock()
            self._closed = True

    def __enter__(self) -> "EpisodeWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class EpisodeRecording:
    """One episode being recorded. Use as a context manager: leaving the block without finish() discards
    the frames (and, if no exception is on its way, raises, since silently losing a demo is a bug)."""

    _MAX_BLOCKS_IN_FLIGHT = 2  # bounds memory when the disk falls behind: add() then waits

    def __init__(self, writer: EpisodeWriter, task: str, seed: int, start: int):
        self._writer = writer
        self.task = task
        self.seed = seed
        self.start = start
        self._meta = writer.meta
        self._lowdim_rows: dict[str, list] = {name: [] for name in LOWDIM_NAMES}
        self._frame_shape = (self._meta.num_cameras, *self._meta.image_size, 3)
        self._block = self._new_block()
        self._block_fill = 0
        self._pending: list[Future] = []
        self._checksum_blocks: list[np.ndarray] = []  # of the blocks written so far, in row order
        self._open = True

    def __len__(self) -> int:
        return len(self._lowdim_rows["t"])

    def _new_block(self) -> np.ndarray:
        return np.empty((self._writer.frames_per_block, *self._frame_shape), np.uint8)

    def _check_open(self) -> None:
        if not self._open:
            raise RuntimeError("this episode is already finished or discarded")

    def add(self, obs: Observation, action: PositionAction) -> None:
        """Record one control step: the observation the action was chosen from, and that action."""
        self._check_open()
        frames = np.asarray(obs.frames)
        if frames.shape != self._frame_shape or frames.dtype != np.uint8:
            raise ValueError(f"frames must be {self._frame_shape} uint8 for this store, got {frames.shape} {frames.dtype}")
        row = {
            "t": obs.t,
            "joint_angles": obs.proprio.joint_angles,
            "base_length": obs.proprio.base_length,
            "encoder_ticks": obs.proprio.encoder_ticks,
            "imu_quat": obs.proprio.imu_quat,
            "camera_revealed": obs.camera_revealed,
            "action": action.vector(),
        }
        for name, (dtype, row_shape) in lowdim_layout(self._meta.num_cameras).items():
            value = np.asarray(row[name])
            if value.shape != row_shape:
                raise ValueError(f"{name} must have shape {row_shape}, got {value.shape}")
            row[name] = value.astype(dtype)
        self._collect_finished_writes(wait_for_room=True)
        for name, value in row.items():
            self._lowdim_rows[name].append(value)
        self._block[self._block_fill] = frames
        self._block_fill += 1
        if self._block_fill == self._writer.frames_per_block:
            self._flush_block()

    def _flush_block(self) -> None:
        if self._block_fill == 0:
            return
        first_row = self.start + len(self) - self._block_fill
        block = self._block[: self._block_fill]
        self._pending.append(self._writer._io.submit(self._writer._write_image_block, first_row, block, self._meta.jpeg_quality))
        self._block = self._new_block()
        self._block_fill = 0

    def _collect_finished_writes(self, wait_for_room: bool) -> None:
        while self._pending and (self._pending[0].done() or (wait_for_room and len(self._pending) >= self._MAX_BLOCKS_IN_FLIGHT)):
            # re-raises an I/O thread failure here, in the recording thread
            self._checksum_blocks.append(self._pending.pop(0).result())

    def finish(self, success: bool, info: dict | None = None) -> EpisodeInfo:
        """Write the remaining frames and commit the episode; returns what the store now lists for it."""
        self._check_open()
        if len(self) == 0:
            raise ValueError("cannot finish an episode with no frames")
        info = {} if info is None else info
        if not isinstance(info, dict):
            raise ValueError(f"info must be a dict, got {type(info).__name__}")
        info = _json_normalised(info, "info")
        self._flush_block()
        while self._pending:
            self._checksum_blocks.append(self._pending.pop(0).result())
        record = EpisodeInfo(
            task=self.task,
            seed=self.seed,
            success=bool(success),
            start=self.start,
            end=self.start + len(self),
            info=info,
            jpeg_quality=self._meta.jpeg_quality,
        )
        lowdim = {name: np.stack(rows) for name, rows in self._lowdim_rows.items()}
        self._close()
        try:
            return self._writer._commit(record, lowdim, np.concatenate(self._checksum_blocks))
        except BaseException:
            self._writer._trim_to_committed()
            raise

    def discard(self) -> None:
        """Drop everything recorded in this episode."""
        if not self._open:
            return
        self._close()
        for pending in self._pending:
            pending.exception()  # wait; its rows are being dropped anyway
        self._pending.clear()
        self._writer._trim_to_committed()

    def _close(self) -> None:
        self._open = False
        self._writer._recording_done()

    def __enter__(self) -> "EpisodeRecording":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if not self._open:
            return
        self.discard()
        if exc_type is None:
            raise RuntimeError(f"episode (task {self.task!r}, seed {self.seed}) left without finish(); discarded")


# ----------------------------------------------------------------------------------------------- merging


@dataclass(frozen=True)
class MergeResult:
    appended: int  # episodes copied this time
    skipped: int  # episodes the target already held (by fingerprint)
    episodes: int  # in the target now
    frames: int


def merging_path(out: str | os.PathLike) -> Path:
    """Where a merge builds a new store until it is complete (kept after an interruption, to resume)."""
    out = Path(out)
    return out.with_name(f".{out.name}.merging")


def merge_stores(out: str | os.PathLike, sources: Iterable[EpisodeStore],
                 on_episode: Callable[[], None] | None = None) -> MergeResult:
    """Append every episode of `sources`, in order, to the store `out` unless it already holds that
    episode (same fingerprint): running a merge twice is running it once, and a merge that was
    interrupted completes when run again. A new `out` is built under `merging_path(out)` and renamed
    into place when every episode is in; an existing one grows an episode at a time (each commit atomic)."""
    out = Path(out)
    sources = list(sources)
    new = not out.exists() or (out.is_dir() and not any(out.iterdir()))
    target = merging_path(out) if new else out
    appended = skipped = 0
    with EpisodeWriter(target, sources[0].meta) as writer:
        present = writer.fingerprints
        for source in sources:
            for episode in range(source.num_episodes):
                fingerprint = source.fingerprint(episode)
                if fingerprint in present:
                    skipped += 1
                else:
                    present.add(writer.copy_episode(source, episode).fingerprint)
                    appended += 1
                if on_episode is not None:
                    on_episode()
        episodes, frames = len(writer.episodes), writer.num_frames
    if new:
        try:
            os.rename(target, out)  # onto nothing, or an empty directory
        except OSError as err:
            raise StoreError(f"{out} appeared while merging: the merged store stays in {target} ({err.strerror})") from None
    return MergeResult(appended, skipped, episodes, frames)
