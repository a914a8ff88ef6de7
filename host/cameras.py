"""The 19 body cameras: one reader thread per USB webcam, each keeping the newest frame.

    with CameraArray(config.cameras) as cameras:      # RobotConfig.cameras: index, name, /dev/v4l/by-path/...
        shot = cameras.read()                         # never blocks: newest frame of every camera
        shot.frames                                   # (19, 240, 320, 3) uint8 RGB; black where a camera is dead
        shot.alive, shot.timestamps                   # (19,) bool, (19,) time.monotonic() of each frame

Cameras are opened by their `/dev/v4l/by-path/...` name: 19 identical webcams have no serial numbers and
`/dev/videoN` numbers change between boots. Each is asked for MJPG at 320x240 and 30 fps through
OpenCV's V4L2 backend: 19 uncompressed YUYV streams at that rate exceed USB 2.0, MJPG fits. A camera
that delivers another size is resized, so every frame has the array's size.

A camera that cannot be opened, stops delivering or was never configured is *dead*: its slot holds a
black frame (what the policy was trained to expect of a dead camera) and `alive` is False. The read
never waits for it. Its reader retries opening every `reopen_interval` seconds (a USB camera that was
unplugged comes back) and logs a warning when it goes dead and when it comes back.
"""

from __future__ import annotations

import logging
import os
import threading
import time
from dataclasses import dataclass
from typing import Protocol, Sequence

import cv2
import numpy as np

from panovine.host.config import CameraConfig
from panovine.robot import CAMERA_IMAGE_SIZE, NUM_CAMERAS

log = logging.getLogger(__name__)

DEFAULT_FPS = 30.0
REOPEN_INTERVAL_S = 2.0  # a dead camera costs one open attempt this often, not a busy loop
STALE_AFTER_S = 0.5  # a camera without a new frame for this long counts as dead (15 frames at 30 fps)
MJPG = cv2.VideoWriter_fourcc(*"MJPG")


@dataclass(frozen=True)
class CameraFrames:
    """The newest frame of every camera at one moment."""

    frames: np.ndarray  # (N, H, W, 3) uint8 RGB; black for a dead camera
    alive: np.ndarray  # (N,) bool
    timestamps: np.ndarray  # (N,) float64, time.monotonic() when each frame arrived; NaN if none yet


class FrameSource(Protocol):
    """What `HardwareRobot` reads frames from: the camera array, or the full-stack simulator's renderer."""

    names: tuple[str, ...]
    image_size: tuple[int, int]  # (height, width)

    def read(self) -> CameraFrames:
        """Every camera's newest frame, in a new array (the caller may write into it); never blocks."""
        ...

    def messages(self) -> tuple[str, ...]:
        """Current problems, one line each (dead cameras)."""
        ...

    def close(self) -> None: ...


class CameraReader:
    """One camera: a daemon thread that reads frames as they come and keeps the newest.

    `source` is a device path opened with `backend` (V4L2 for webcams). Any source OpenCV's backend can
    open works the same way, e.g. a video file with `cv2.CAP_FFMPEG`: reads are paced to `fps`, so a
    file plays at camera speed instead of spinning, and a source that ends is reopened like an unplugged
    camera."""

    def __init__(
        self,
        name: str,
        source: str,
        *,
        image_size: tuple[int, int] = CAMERA_IMAGE_SIZE,
        fps: float = DEFAULT_FPS,
        backend: int = cv2.CAP_V4L2,
        reopen_interval: float = REOPEN_INTERVAL_S,
        stale_after: float = STALE_AFTER_S,
    ):
        self.name, self.source, self.backend = name, source, backend
        self.image_size = (int(image_size[0]), int(image_size[1]))
        self.fps, self.reopen_interval, self.stale_after = fps, reopen_interval, stale_after
        self._lock = threading.Lock()
        self._frame: np.ndarray | None = None
        self._stamp = float("nan")
        self._problem: str | None = "not opened yet"
        self.frames_read = 0
        self.open_attempts = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"camera {name}", daemon=True)
        self._thread.start()

    def latest(self) -> tuple[np.ndarray | None, float]:
        """(newest RGB frame or None, its time.monotonic() stamp); None once it is older than stale_after."""
        with self._lock:
            frame, stamp = self._frame, self._stamp
        if frame is None or time.monotonic() - stamp > self.stale_after:
            return None, stamp
        return frame, stamp

    @property
    def problem(self) -> str | None:
        """Why the camera gives no frames now (None while it delivers)."""
        frame, stamp = self.latest()
        if frame is not None:
            return None
        with self._lock:
            problem = self._problem
        if problem is None:  # opened, but the frames stopped coming (or have not started)
            return "no frame yet" if np.isnan(stamp) else f"no frame for {time.monotonic() - stamp:.1f} s"
        return problem

    def request_stop(self) -> None:
        self._stop.set()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)

    # --- reader thread ------------------------------------------------------------------------------

    def _run(self) -> None:
        dead_reported = False
        while not self._stop.is_set():
            capture, problem = self._open()
            if capture is None:
                self._set_problem(problem)
                if not dead_reported:
                    log.warning("camera %s (%s): %s; black frames until it works, retrying every %g s",
                                self.name, self.source, problem, self.reopen_interval)
                    dead_reported = True
                self._stop.wait(self.reopen_interval)
                continue
            if dead_reported:
                log.warning("camera %s (%s): delivering frames again", self.name, self.source)
                dead_reported = False
            self._set_problem(None)
            problem = self._read_until_failure(capture)
            capture.release()
            if self._stop.is_set():
                break
            self._set_problem(problem)
            log.warning("camera %s (%s): %s; reopening", self.name, self.source, problem)
            dead_reported = True
            self._stop.wait(self.reopen_interval)

    def _open(self) -> tuple[cv2.VideoCapture | None, str]:
        self.open_attempts += 1
        if not os.path.exists(self.source):
            return None, "no such device (unplugged, or another USB port than the config says?)"
        capture = cv2.VideoCapture(self.source, self.backend)
        if not capture.isOpened():
            capture.release()
            return None, "cannot open it (in use by another program, or no permission: join the video group)"
        # Requests: a device that cannot honour them still delivers; the size is fixed up per frame.
        capture.set(cv2.CAP_PROP_FOURCC, MJPG)
        capture.set(cv2.CAP_PROP_FRAME_HEIGHT, self.image_size[0])
        capture.set(cv2.CAP_PROP_FRAME_WIDTH, self.image_size[1])
        capture.set(cv2.CAP_PROP_FPS, self.fps)
        capture.set(cv2.CAP_PROP_BUFFERSIZE, 1)  # newest frame, not a queue of old ones
        return capture, ""

    def _read_until_failure(self, capture: cv2.VideoCapture) -> str:
        period = 1.0 / self.fps
        next_read = time.monotonic()
        while not self._stop.is_set():
            ok, bgr = capture.read()
            if not ok or bgr is None:
                return "stopped delivering frames"
            frame = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
            if frame.shape[:2] != self.image_size:
                frame = cv2.resize(frame, (self.image_size[1], self.image_size[0]), interpolation=cv2.INTER_AREA)
            with self._lock:
                self._frame, self._stamp = frame, time.monotonic()
            self.frames_read += 1
            next_read = max(next_read + period, time.monotonic() - period)
            self._stop.wait(max(0.0, next_read - time.monotonic()))
        return "closed"

    def _set_problem(self, problem: str | None) -> None:
        with self._lock:
            self._problem = problem


def camera_names(cameras: Sequence[CameraConfig], count: int = NUM_CAMERAS) -> tuple[str, ...]:
    """Names by index: the config's, or camNN for a slot the config leaves out."""
    by_index = {c.index: c.name for c in cameras}
    return tuple(by_index.get(i, f"cam{i:02d}") for i in range(count))


class CameraArray:
    """All body cameras in index order (camera 0 nearest the base); slots the config leaves out are dead."""

    def __init__(
        self,
        cameras: Sequence[CameraConfig],
        *,
        count: int = NUM_CAMERAS,
        image_size: tuple[int, int] = CAMERA_IMAGE_SIZE,
        fps: float = DEFAULT_FPS,
        backend: int = cv2.CAP_V4L2,
        reopen_interval: float = REOPEN_INTERVAL_S,
        stale_after: float = STALE_AFTER_S,
    ):
        by_index = {c.index: c for c in cameras}
        beyond = sorted(i for i in by_index if not 0 <= i < count)
        if beyond:
            raise ValueError(f"camera index {beyond[0]} is outside 0..{count - 1}")
        self.image_size = (int(image_size[0]), int(image_size[1]))
        self.names = camera_names(cameras, count)
        self.readers: list[CameraReader | None] = [
            CameraReader(by_index[i].name, by_index[i].path, image_size=self.image_size, fps=fps, backend=backend,
                         reopen_interval=reopen_interval, stale_after=stale_after) if i in by_index else None
            for i in range(count)
        ]

    def read(self) -> CameraFrames:
        frames = np.zeros((len(self.readers), *self.image_size, 3), np.uint8)
        alive = np.zeros(len(self.readers), bool)
        stamps = np.full(len(self.readers), np.nan)
        for i, reader in enumerate(self.readers):
            if reader is None:
                continue
            frame, stamps[i] = reader.latest()
            if frame is not None:
                frames[i], alive[i] = frame, True
        return CameraFrames(frames, alive, stamps)

    def messages(self) -> tuple[str, ...]:
        out = []
        for i, (name, reader) in enumerate(zip(self.names, self.readers)):
            problem = "not in the robot config" if reader is None else reader.problem
            if problem is not None:
                out.append(f"camera {i} ({name}) dead: {problem}")
        return tuple(out)

    def close(self) -> None:
        for reader in self.readers:
            if reader is not None:
                reader.request_stop()  # all first, then wait: 19 joins one after the other would add up
        for reader in self.readers:
            if reader is not None:
                reader.close()

    def __enter__(self) -> "CameraArray":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
