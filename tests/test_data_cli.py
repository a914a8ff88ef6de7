"""`panovine data info` and `panovine data video` on a small store the test records."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
from PIL import Image

from panovine.app.cli import main
from panovine.app.data_cli import _compact_ranges, episode_video_frames
from panovine.episodes import EpisodeStore, EpisodeWriter, StoreMeta
from panovine.robot import NUM_CAMERAS, Observation, PositionAction, Proprio

IMAGE_SIZE = (48, 64)
EPISODES = [("course", 3, True, 12), ("course", 4, False, 9), ("reach", 11, True, 6)]  # task, seed, success, steps


def _observation(step: int) -> Observation:
    """Camera c shows a solid colour of its own that brightens with the step; cameras reveal over time."""
    revealed = np.arange(NUM_CAMERAS) < 4 + step
    frames = np.zeros((NUM_CAMERAS, *IMAGE_SIZE, 3), np.uint8)
    for c in np.flatnonzero(revealed):
        frames[c] = (60 + 8 * step, (13 * c) % 200 + 40, 200 - 9 * c)
    proprio = Proprio(np.zeros(6, np.float32), 0.1 * step, np.zeros(12, np.int32), np.tile(np.float32([1, 0, 0, 0]), (6, 1)))
    return Observation(t=100.0 + step / 15, frames=frames, camera_revealed=revealed, proprio=proprio)


@pytest.fixture(scope="module")
def store_path(tmp_path_factory):
    path = tmp_path_factory.mktemp("data") / "demos.zarr"
    meta = StoreMeta(camera_names=tuple(f"cam{i:02d}" for i in range(NUM_CAMERAS)), image_size=IMAGE_SIZE)
    with EpisodeWriter(path, meta) as writer:
        for task, seed, success, steps in EPISODES:
            with writer.episode(task, seed) as ep:
                for step in range(steps):
                    ep.add(_observation(step), PositionAction(0.1 * step, np.zeros(6, np.float32)))
                ep.finish(success=success)
    return path


def test_info_json_summarises_the_store(store_path, capsys):
    assert main(["data", "info", str(store_path), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["episodes"] == 3 and summary["frames"] == 27 and summary["successes"] == 2
    assert summary["duration_s"] == pytest.approx(27 / 15)
    assert summary["episode_frames"] == {"min": 6, "mean": 9.0, "max": 12}
    assert summary["tasks"] == {
        "course": {"episodes": 2, "successes": 1, "frames": 21, "seeds": [3, 4]},
        "reach": {"episodes": 1, "successes": 1, "frames": 6, "seeds": [11]},
    }
    assert summary["image_size"] == [48, 64] and len(summary["cameras"]) == 19 and summary["cameras"][18] == "cam18"
    on_disk = sum(f.stat().st_size for f in store_path.rglob("*") if f.is_file())
    assert summary["size_bytes"] == on_disk > 0


def test_info_text_is_readable(store_path, capsys):
    assert main(["data", "info", str(store_path)]) == 0
    text = capsys.readouterr().out
    assert "episodes    3  (2 successful)" in text
    assert "27  (1.8 s at 15 Hz" in text
    assert "course: 2 episodes, 1/2 successful, 21 frames, seeds 3-4" in text
    assert "reach: 1 episode, 1/1 successful, 6 frames, seeds 11" in text
    assert "48x64 (HxW)" in text and "cameras     19: cam00, cam01" in text
    assert "on disk" in text


def test_compact_ranges():
    assert _compact_ranges([7, 0, 1, 2, 5, 8, 2]) == "0-2, 5, 7-8"
    assert _compact_ranges([]) == ""


def test_not_a_store_is_one_clear_line(tmp_path, capsys):
    (tmp_path / "notes").mkdir()
    assert main(["data", "info", str(tmp_path / "notes")]) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith("panovine data info: error:") and "not a PanoVine episode store" in err and "\n" not in err


def test_mp4_shows_every_step_of_the_episode(store_path, tmp_path, capsys):
    out = tmp_path / "ep0.mp4"
    assert main(["data", "video", str(store_path), "--episode", "0", "--out", str(out)]) == 0
    assert f"wrote {out} (12 frames" in capsys.readouterr().out
    expected = list(episode_video_frames(EpisodeStore(store_path), 0))
    capture = cv2.VideoCapture(str(out))
    decoded = []
    while True:
        ok, bgr = capture.read()
        if not ok:
            break
        decoded.append(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))
    assert len(decoded) == 12
    assert capture.get(cv2.CAP_PROP_FPS) == pytest.approx(15)
    for step in (0, 5, 11):
        want = expected[step]
        got = decoded[step][: want.shape[0], : want.shape[1]]
        assert np.abs(got.astype(int) - want).mean() < 8  # mp4v is lossy; a wrong frame is off by far more
    # The tiles change over time the way the store does (more cameras revealed, brighter colours).
    assert np.abs(decoded[11].astype(int) - decoded[0]).mean() > 10


def test_gif_with_every_and_default_fps(store_path, tmp_path, capsys):
    out = tmp_path / "ep1.gif"
    assert main(["data", "video", str(store_path), "--episode", "1", "--out", str(out), "--every", "3"]) == 0
    assert "(3 frames" in capsys.readouterr().out
    gif = Image.open(out)
    assert gif.n_frames == 3  # steps 0, 3, 6 of 9
    assert gif.info["duration"] == 200  # 15 Hz / 3 = 5 fps
    first = np.asarray(gif.convert("RGB"))
    want = next(episode_video_frames(EpisodeStore(store_path), 1))
    assert first.shape == want.shape and np.abs(first.astype(int) - want).mean() < 8


def test_video_default_name_is_in_the_current_folder(store_path, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(["data", "video", str(store_path), "--episode", "2"]) == 0
    assert (tmp_path / "demos_episode002.mp4").stat().st_size > 0


@pytest.mark.parametrize(
    "args, message",
    [
        (["--episode", "3"], "--episode 3 out of range: the store has episodes 0-2"),
        (["--out", "x.avi"], "--out x.avi: expected a .mp4 or .gif file name"),
        (["--out", "/nonexistent-folder/x.mp4"], "the folder /nonexistent-folder does not exist"),
    ],
)
def test_video_refuses_bad_arguments_in_one_line(store_path, capsys, args, message):
    assert main(["data", "video", str(store_path), *args]) == 2
    assert message in capsys.readouterr().err


def test_a_bad_option_value_is_one_usage_line(store_path, capsys):
    with pytest.raises(SystemExit) as exit_:
        main(["data", "video", str(store_path), "--every", "0"])
    err = capsys.readouterr().err
    assert exit_.value.code == 2 and err.count("\n") == 1
    assert "argument --every: must be at least 1, got 0" in err


def test_help_lists_the_actions(capsys):
    with pytest.raises(SystemExit):
        main(["data", "--help"])
    text = capsys.readouterr().out
    assert "info" in text and "video" in text
    assert main(["data"]) == 2  # no action: help, not a traceback


def test_merge_appends_every_episode_in_order_once(store_path, tmp_path, capsys):
    out = tmp_path / "merged.zarr"
    assert main(["data", "merge", str(out), str(store_path)]) == 0
    assert "appended 3 episodes; it now holds 3 episodes, 27 frames" in capsys.readouterr().out
    merged, source = EpisodeStore(out), EpisodeStore(store_path)
    assert [(e.task, e.seed, e.success) for e in merged.episodes] == [(t, s, ok) for t, s, ok, _ in EPISODES]
    assert merged.meta == source.meta
    assert merged.frame_jpeg(7, 20) == source.frame_jpeg(7, 20)
    np.testing.assert_array_equal(merged.lowdim("action"), source.lowdim("action"))
    # The same episodes again (twice over) are already there: run twice = run once.
    assert main(["data", "merge", str(out), str(store_path), str(store_path)]) == 0
    assert "appended 0 episodes (6 it already held were skipped); it now holds 3 episodes" in capsys.readouterr().out


def test_merge_refuses_mismatched_inputs_before_writing(store_path, tmp_path, capsys):
    other = tmp_path / "small.zarr"
    meta = StoreMeta(camera_names=tuple(f"cam{i:02d}" for i in range(NUM_CAMERAS)), image_size=(24, 32))
    with EpisodeWriter(other, meta) as writer, writer.episode("course", 0) as ep:
        obs = _observation(0)
        ep.add(Observation(obs.t, obs.frames[:, :24, :32], obs.camera_revealed, obs.proprio), PositionAction(0.0, np.zeros(6)))
        ep.finish(success=True)
    out = tmp_path / "merged.zarr"
    assert main(["data", "merge", str(out), str(store_path), str(other)]) == 1
    err = capsys.readouterr().err
    assert "small.zarr does not match" in err and "image size 48x64 != 24x32" in err
    assert not out.exists()
    assert main(["data", "merge", str(store_path), str(store_path)]) == 2
    assert "is also an input" in capsys.readouterr().err
