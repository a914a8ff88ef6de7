"""Body cameras without cameras: a missing device is black + flagged (and never blocks a read), and the
frame plumbing runs through the same reader class on a video file opened with OpenCV's FFMPEG backend."""

from __future__ import annotations

import logging
import time

import cv2
import numpy as np
import pytest

from host_bus_support import wait_until
from panovine.host.cameras import CameraArray, CameraReader
from panovine.host.config import CameraConfig, load_example

SIZE = (24, 32)  # (height, width) asked of every camera


@pytest.fixture(scope="module")
def video(tmp_path_factory):
    """An MJPG file whose frames are pure BGR red at 48x64: not the size the reader asks for."""
    path = tmp_path_factory.mktemp("cams") / "red.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 30, (64, 48))
    assert writer.isOpened()
    for _ in range(12):
        writer.write(np.dstack([np.zeros((48, 64), np.uint8), np.zeros((48, 64), np.uint8), np.full((48, 64), 255, np.uint8)]))
    writer.release()
    return str(path)


def test_missing_device_gives_black_flagged_frames_a_warning_and_a_fast_read(caplog):
    config = load_example()
    caplog.set_level(logging.WARNING, logger="panovine.host.cameras")
    with CameraArray(config.cameras, image_size=SIZE, reopen_interval=0.05) as cameras:
        started = time.monotonic()
        shot = cameras.read()
        assert time.monotonic() - started < 0.1  # no device to wait for
        assert shot.frames.shape == (19, *SIZE, 3) and shot.frames.dtype == np.uint8
        assert not shot.frames.any() and not shot.alive.any() and np.isnan(shot.timestamps).all()
        assert cameras.names[0] == "base" and cameras.names[18] == "pair3_cam6"
        wait_until(lambda: all(r.open_attempts >= 2 for r in cameras.readers), 5, "reopen attempts")
        messages = cameras.messages()
        assert len(messages) == 19
        assert messages[3].startswith("camera 3 (pair1_cam3) dead: no such device")
    warned = [r.getMessage() for r in caplog.records]
    assert any("camera base (/dev/v4l/by-path/pci-0000:03:00.0-usb-0:1:1.0-video-index0): no such device" in m
               and "retrying every 0.05 s" in m for m in warned)
    assert len(warned) == 19  # one warning per dead camera, not one per retry


def test_reader_delivers_rgb_frames_at_the_asked_size_and_reopens_a_source_that_ended(video):
    reader = CameraReader("file", video, image_size=SIZE, fps=60, backend=cv2.CAP_FFMPEG, reopen_interval=0.05,
                          stale_after=10)
    try:
        wait_until(lambda: reader.latest()[0] is not None, 5, "the first frame")
        frame, stamp = reader.latest()
        assert frame.shape == (*SIZE, 3) and frame.dtype == np.uint8
        assert frame[..., 0].mean() > 240 and frame[..., 1:].max() < 20  # red in RGB order
        assert abs(stamp - time.monotonic()) < 1
        wait_until(lambda: reader.open_attempts >= 2, 5, "a reopen after the file ended")
        wait_until(lambda: reader.frames_read > 12, 5, "frames after the reopen")
    finally:
        reader.close()


def test_reads_are_paced_to_the_frame_rate(video):
    reader = CameraReader("file", video, image_size=SIZE, fps=20, backend=cv2.CAP_FFMPEG, reopen_interval=10)
    try:
        wait_until(lambda: reader.frames_read >= 1, 5, "the first frame")
        first = time.monotonic()
        wait_until(lambda: reader.frames_read >= 8, 5, "eight frames")
        assert time.monotonic() - first >= 0.3  # 7 more frames at 20 fps take 0.35 s; a spinning file takes ms
    finally:
        reader.close()


def test_array_mixes_live_dead_and_unconfigured_cameras(video):
    cameras = [CameraConfig(0, "base", video), CameraConfig(2, "gone", "/dev/v4l/by-path/not-plugged-in")]
    with CameraArray(cameras, image_size=SIZE, backend=cv2.CAP_FFMPEG, reopen_interval=0.05, stale_after=10) as array:
        wait_until(lambda: array.read().alive[0], 5, "camera 0")
        # Each reader thread tries its device on its own schedule: until camera 2's has, it says "no frame yet".
        wait_until(lambda: any(m.startswith("camera 2 (gone) dead: no such device") for m in array.messages()), 5,
                   "camera 2's first open attempt")
        shot = array.read()
        assert shot.alive.tolist() == [True] + [False] * 18
        assert shot.frames[0, ..., 0].mean() > 240 and not shot.frames[1:].any()
        assert array.names[:3] == ("base", "cam01", "gone")
        messages = array.messages()
        assert "camera 1 (cam01) dead: not in the robot config" in messages
        assert not any(m.startswith("camera 0 ") for m in messages)


def test_a_camera_that_stops_delivering_goes_black_once_its_frame_is_stale(video):
    reader = CameraReader("file", video, image_size=SIZE, fps=60, backend=cv2.CAP_FFMPEG, reopen_interval=30,
                          stale_after=0.2)
    try:
        wait_until(lambda: reader.latest()[0] is not None, 5, "the first frame")
        wait_until(lambda: reader.latest()[0] is None, 5, "the stale frame to be dropped")
        assert reader.problem == "stopped delivering frames"
    finally:
        reader.close()


def test_camera_index_beyond_the_array_is_refused():
    with pytest.raises(ValueError, match="camera index 19 is outside 0..18"):
        CameraArray([CameraConfig(19, "extra", "/dev/v4l/by-path/x")])
