"""`panovine sim view / render-test / collect / expert` end to end, on small views and short episodes."""

from __future__ import annotations

import json
import subprocess
import sys

import cv2
import numpy as np
import pytest

from panovine.app.cli import main
from panovine.episodes import EpisodeStore


def test_view_writes_the_grid_and_schematics(tmp_path, capsys):
    out = tmp_path / "views.png"
    assert main(["sim", "view", "--task", "reach", "--seed", "1", "--at", "6", "--size", "48x64", "--out", str(out)]) == 0
    image = cv2.imread(str(out))
    assert image is not None and image.shape[1] > 7 * 64 and image.shape[0] > 3 * 48
    assert "reach seed 1 at 6.0 s" in capsys.readouterr().out


def test_render_test_pictures_the_fixed_scene_with_each_backend(tmp_path, capsys):
    assert main(["sim", "render-test", "--size", "24x32", "--out", str(tmp_path / "scene")]) == 0
    out = capsys.readouterr().out
    numpy_view = cv2.imread(str(tmp_path / "scene_numpy.png"))
    assert numpy_view is not None and numpy_view.shape[0] > 2 * 24  # the 19 views as a grid
    assert "numpy:" in out and "ms (first frame)" in out
    assert numpy_view.std() > 10  # a scene, not a blank image
    if (tmp_path / "scene_gl.png").exists():  # GL where an EGL context can be made
        gl_view = cv2.imread(str(tmp_path / "scene_gl.png"))
        assert gl_view.shape == numpy_view.shape and np.mean(np.abs(gl_view.astype(int) - numpy_view)) < 20


def test_collect_records_expert_episodes_into_a_store(tmp_path, capsys):
    out = tmp_path / "reach.zarr"
    args = ["sim", "collect", "--task", "reach", "--episodes", "1", "--seed-start", "4", "--size", "24x32", "--out", str(out)]
    assert main(args) == 0
    store = EpisodeStore(out)
    assert store.num_episodes == 1 and [e.seed for e in store.episodes] == [4]
    assert all(e.success and e.task == "reach" for e in store.episodes)
    assert store.meta.image_size == (24, 32) and len(store.meta.camera_names) == 19
    assert store.meta.robot_model["body"]["length"] == 6.0
    actions, lengths = store.lowdim("action"), store.lowdim("base_length")
    assert actions.shape == (store.num_frames, 7) and np.all(np.diff(store.lowdim("t")[: store.episodes[0].end]) > 0)
    assert np.all(actions[:, 0] >= lengths - 0.01)  # the expert grows or holds (odometer noise aside), never retracts
    revealed = store.lowdim("camera_revealed")
    last = store.episodes[0].end - 1
    assert revealed[last].sum() > revealed[0].sum()  # cameras came out as the body grew
    frame = store.frame(int(np.argmax(revealed[last])), last)
    assert frame.shape == (24, 32, 3) and frame.any()
    assert "recorded 1 reach episode(s)" in capsys.readouterr().out
    # appending more of the same layout works
    assert main(["sim", "collect", "--task", "reach", "--episodes", "1", "--seed-start", "5", "--size", "24x32", "--out", str(out)]) == 0
    assert [e.seed for e in EpisodeStore(out).episodes] == [4, 5]


def test_collect_with_parallel_workers_keeps_seed_order(tmp_path):
    out = tmp_path / "reach.zarr"
    # In a fresh interpreter, as a user runs it (spawned workers re-import the main module).
    result = subprocess.run([sys.executable, "-m", "panovine", "sim", "collect", "--task", "reach", "--episodes", "2",
                             "--workers", "2", "--size", "16x16", "--out", str(out)], capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    assert [e.seed for e in EpisodeStore(out).episodes] == [0, 1]
    assert not list(tmp_path.glob(".reach.zarr.*"))  # the workers' part stores are gone


def test_expert_command_reports_success_rates_as_json(capsys):
    assert main(["sim", "expert", "--task", "reach", "--episodes", "2", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["mode"] == "expert" and report["episodes"] == 2 and report["success_rate"] == 1.0


def test_replay_baseline_command(capsys):
    assert main(["sim", "expert", "--task", "reach", "--episodes", "3", "--replay-from", "0", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["mode"] == "replay" and report["episodes"] == 2  # the source seed is left out
    assert report["successes"] <= 1


@pytest.mark.parametrize(
    "args, status, message",
    [
        (["sim", "view", "--task", "maze"], 1, "no scene named 'maze'"),
        (["sim", "view", "--task", "reach", "--pick", "target_kind"], 2, "--pick: expects CHOICE=OPTION"),
        (["sim", "view", "--task", "reach", "--pick", "target_kind=cube"], 1, "no option 'cube'"),
    ],
)
def test_user_errors_are_one_line(args, status, message, tmp_path):
    result = subprocess.run([sys.executable, "-m", "panovine", *args, "--out", str(tmp_path / "v.png")],
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == status
    assert message in result.stderr and "Traceback" not in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1


def test_sim_sheet_checks_its_output_before_the_episode(tmp_path, capsys):
    out = tmp_path / "sheet.txt"
    assert main(["sim", "sheet", "--task", "reach", "--out", str(out)]) == 2
    assert "--out" in capsys.readouterr().err and not out.exists()
