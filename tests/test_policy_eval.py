"""Evaluation: the rollout loop's timing, open-loop replay, and `panovine eval` end to end in the
simulator (on the course scene with a short time limit, so each rollout takes seconds)."""

from __future__ import annotations

import dataclasses
import json

import cv2
import numpy as np
import pytest
import torch

from panovine.app.arguments import UsageError
from panovine.app.cli import main
from panovine.app.eval_cli import parse_seeds
from panovine.app.evaluation import rollout
from panovine.config_file import ConfigError
from panovine.policy.evaluation import PolicyController, ReplayController
from panovine.policy.model import PolicyError
from panovine.policy.runner import PolicyRunner
from panovine.policy.synthetic import write_synthetic_store
from panovine.policy.training import train
from panovine.policy.config import load_config, with_overrides
from panovine.sim.robot import SimRobot
from panovine.sim.scenes import write_scene_with_time_limit
from policy_support import TINY_MODEL, TINY_TRAINING

TINY = [*TINY_MODEL, *TINY_TRAINING, "data.val_fraction=0", "train.epochs=1"]


@pytest.fixture(scope="module")
def short_course(tmp_path_factory):
    return str(write_scene_with_time_limit("course", 3, tmp_path_factory.mktemp("scene")))


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    return write_synthetic_store(tmp_path_factory.mktemp("eval") / "demo.zarr", episodes=2, frames=24, image_size=(16, 16))


@pytest.fixture(scope="module")
def checkpoint(store, tmp_path_factory):
    config = load_config("sim-small", [*TINY, f"data.store={store}"])
    return train(config, tmp_path_factory.mktemp("run") / "tiny", progress=False).checkpoint


class SpyRobot(SimRobot):
    """The simulated robot, remembering when it was commanded what and how often it rendered."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.commands: list[tuple[float, np.ndarray]] = []
        self.observations = 0
        self.rendered_ticks: list[int] = []  # the observations (counted from 0) that rendered the views

    def command(self, action):
        self.commands.append((self.now(), action.vector()))
        super().command(action)

    def observe(self, frames: bool = True):
        self.observations += 1
        return super().observe(frames)

    def render(self):
        self.rendered_ticks.append(self.observations - 1)
        return super().render()


def test_parse_seeds():
    assert parse_seeds("1000-1003") == [1000, 1001, 1002, 1003]
    assert parse_seeds("3,5,8") == [3, 5, 8]
    assert parse_seeds("0-2,7") == [0, 1, 2, 7]
    for bad in ("a", "5-3", "1,1"):
        with pytest.raises(UsageError):
            parse_seeds(bad)


def test_replay_commands_the_recorded_actions_at_their_rate_without_looking(short_course):
    actions = np.zeros((30, 7), np.float32)
    actions[:, 0] = 1.2 + 0.01 * np.arange(30)
    actions[10:, 3] = 0.3
    controller = ReplayController(actions, control_hz=15.0, period=0.2)
    with SpyRobot(task=short_course, seed=1000, image_size=(16, 16), render=False, demonstration=False) as robot:
        result = rollout(robot, controller, control_hz=15.0)
    assert not result.success and result.failure in ("timeout", "stuck", "collision")
    times = np.array([t for t, _ in robot.commands])
    np.testing.assert_allclose(times, np.arange(len(times)) / 15.0, atol=1e-9)  # one command per 1/15 s
    commanded = np.stack([a for _, a in robot.commands])
    n = min(len(commanded), len(actions))
    np.testing.assert_allclose(commanded[:n], actions[:n], atol=1e-6)  # exactly the recording
    if len(commanded) > len(actions):
        np.testing.assert_allclose(commanded[len(actions):] - actions[-1], 0.0, atol=1e-6)  # then it holds
    assert robot.observations == 0  # open loop: never looks
    assert result.ticks == pytest.approx(result.duration_s / 0.2, abs=1.01)


def test_policy_controller_follows_the_checkpoints_execution_horizon(checkpoint, short_course):
    runner = PolicyRunner.from_checkpoint(checkpoint)
    assert runner.info.config.model.execute_steps is None and runner.policy.action_horizon == 8

    def predicting_ticks(controller, ticks=16):
        with SimRobot(task=short_course, seed=1000, image_size=(16, 16), render=False) as robot:
            controller.reset(robot)
            return [i for i in range(ticks) if controller.tick(robot.observe(), robot.now()) is not None]

    assert predicting_ticks(PolicyController(runner)) == [0, 8]  # unset: the whole chunk
    assert predicting_ticks(PolicyController(runner, execute_steps=3)) == [0, 3, 6, 9, 12, 15]  # --execute-steps
    runner.info = dataclasses.replace(runner.info, config=with_overrides(runner.info.config, ["model.execute_steps=4"]))
    assert predicting_ticks(PolicyController(runner)) == [0, 4, 8, 12]  # the checkpoint's setting
    with pytest.raises(PolicyError, match="execute_steps must be in 1..8"):
        PolicyController(runner, execute_steps=9)
    with pytest.raises(ConfigError, match="model.execute_steps: must be in 1..action_horizon"):
        with_overrides(runner.info.config, ["model.execute_steps=9"])


def test_each_rollout_draws_the_noise_of_its_own_seed(checkpoint, short_course):
    runner = PolicyRunner.from_checkpoint(checkpoint)
    controller = PolicyController(runner)
    states = {}
    for seed in (1000, 1001):
        with SimRobot(task=short_course, seed=seed, image_size=(16, 16), render=False) as robot:
            controller.reset(robot)
            states[seed] = runner._generator.get_state()
    runner.reset(episode=1000)
    assert torch.equal(states[1000], runner._generator.get_state())
    assert not torch.equal(states[1000], states[1001])


def test_a_rollout_renders_only_the_ticks_whose_views_a_prediction_reads(store, checkpoint, short_course, tmp_path, monkeypatch):
    """Rendering is most of a tick's time. A camera-free policy (the privileged and proprioception-only
    bounds) or black frames need no view; a policy following whole chunks reads the views of its
    `image_history` ticks before each prediction (here 2 of every 8). Skipping the rest changes nothing
    the policy is given."""
    import panovine.app.evaluation as app_evaluation

    config = load_config("sim-small", [*TINY, f"data.store={store}", "data.cameras=[]"])
    blind = PolicyRunner.from_checkpoint(train(config, tmp_path / "blind", progress=False).checkpoint)
    robots = []

    def spy_build_robot(spec):
        robots.append(SpyRobot(task=spec.task, seed=spec.seed, image_size=spec.image_size, render=spec.render, demonstration=spec.demonstration))
        return robots[-1]

    monkeypatch.setattr(app_evaluation, "build_robot", spy_build_robot)
    camera_policy = PolicyRunner.from_checkpoint(checkpoint)
    assert camera_policy.policy.image_history == 2 and camera_policy.policy.action_horizon == 8
    for controller in (PolicyController(blind), PolicyController(camera_policy, black_frames=True), PolicyController(camera_policy)):
        app_evaluation.evaluate(controller, "x", short_course, [1000], (16, 16), progress=False)
    assert [r.rendered_ticks for r in robots[:2]] == [[], []]
    ticks = robots[2].observations
    assert ticks >= 15 and robots[2].rendered_ticks == [i for i in range(ticks) if i % 8 in (0, 7)]

    class EveryView(PolicyController):
        def wants_frames(self) -> bool:
            return True

    def commands(controller, render=True):
        with SpyRobot(task=short_course, seed=1000, image_size=(16, 16), render=render) as robot:
            rollout(robot, controller, control_hz=15.0)
            return np.stack([a for _, a in robot.commands])

    np.testing.assert_array_equal(commands(PolicyController(blind), render=False), commands(PolicyController(blind)))
    np.testing.assert_array_equal(commands(PolicyController(camera_policy)), commands(EveryView(camera_policy)))


def test_eval_cli_runs_a_checkpoint_with_video_and_report(checkpoint, short_course, tmp_path, capsys):
    out, videos = tmp_path / "report.json", tmp_path / "videos"
    args = ["eval", str(checkpoint), "--task", short_course, "--seeds", "1000-1001", "--video", str(videos), "--out", str(out), "--no-progress", "--execute-steps", "2"]
    assert main(args) == 0
    printed = capsys.readouterr().out
    assert "tiny on" in printed and "0/2 succeeded" in printed
    report = json.loads(out.read_text())
    assert report["rollouts"] == 2 and report["successes"] == 0 and report["success_rate"] == 0.0
    assert sum(report["failures"].values()) == 2
    for r, seed in zip(report["per_rollout"], (1000, 1001)):
        assert r["seed"] == seed and r["latency_ms_mean"] > 0 and r["ticks"] >= 5
        assert set(r["layout"]) == {"end_side"} and r["layout"]["end_side"] in ("left", "right")
        assert len(r["tip_end"]) == 3 and r["tip_end"][0] > 1.0  # grown past the base, along +x
        capture = cv2.VideoCapture(r["video"])
        assert int(capture.get(cv2.CAP_PROP_FRAME_COUNT)) == r["ticks"] + 1  # every tick plus the verdict
        ok, frame = capture.read()
        assert ok and frame.shape[1] >= 7 * 128


def test_eval_cli_replay_baseline_and_errors(store, short_course, capsys):
    assert main(["eval", "--replay", str(store), "--task", short_course, "--seeds", "1000", "--no-progress"]) == 1
    assert "no successful" in capsys.readouterr().err
    assert main(["eval", "--replay", str(store), "--replay-episode", "1", "--task", short_course, "--seeds", "1000", "--no-progress"]) == 0
    assert "replay on" in capsys.readouterr().out
    assert main(["eval", "--task", "course"]) == 2  # neither a checkpoint nor --replay: usage
    assert "either a CHECKPOINT or --replay" in capsys.readouterr().err
    assert main(["eval", "--replay", str(store), "--replay-episode", "0", "--task", "nowhere", "--seeds", "1", "--no-progress"]) == 1
    assert "no scene named 'nowhere'" in capsys.readouterr().err
