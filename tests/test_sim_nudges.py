"""Nudged demonstrations (`panovine.sim.nudges`, `panovine sim collect --nudge-every`): the robot is
commanded the expert's targets plus a nudge, the store keeps the expert's own targets, nudges turn yaw
joints out of the tube by a tip displacement at the stick rate and go back, and only while the expert
grows on."""

from __future__ import annotations

import json

import numpy as np
import pytest

from panovine.app import loop
from panovine.app.cli import main
from panovine.app.controllers import ExpertDriver
from panovine.app.rollouts import run_expert
from panovine.episodes import EpisodeStore
from panovine.robot import CONTROL_HZ
from panovine.sim.nudges import NudgeConfig, Nudges
from panovine.sim.robot import SimRobot
from panovine.sim.scenes import write_scene_with_time_limit

OFTEN = NudgeConfig(every_s=0.5, tip_m=(0.05, 0.10), hold_s=(0.5, 1.0))


class Decisions(loop.Listener):
    def __init__(self):
        self.commanded, self.targets = [], []

    def wants_observation(self, step: int) -> bool:
        return False

    def on_step(self, robot, step: loop.Step) -> None:
        self.commanded.append(step.decision.action.vector())
        self.targets.append(step.decision.target.vector())


def nudged_course(seconds: float, tmp_path, seed: int = 3, config: NudgeConfig = OFTEN):
    robot = SimRobot(str(write_scene_with_time_limit("course", seconds, tmp_path)), seed=seed, render=False)
    nudges = Nudges(config, np.random.default_rng(seed))
    decisions = Decisions()
    result = run_expert(robot, nudges=nudges, listeners=[decisions])
    return robot, nudges, result, np.array(decisions.commanded), np.array(decisions.targets)


def test_a_nudged_episode_records_the_experts_targets_and_commands_them_nudged(tmp_path):
    robot, nudges, result, commanded, targets = nudged_course(30, tmp_path)
    assert len(nudges.log) >= 3
    np.testing.assert_array_equal(result.actions, targets)  # what a store keeps: the expert's own targets
    offsets = commanded[:, 1:] - targets[:, 1:]
    assert np.abs(offsets).max() > np.deg2rad(0.5)
    np.testing.assert_array_equal(commanded[:, 0], targets[:, 0])  # the spool is never nudged
    yaw = [j for j, spec in enumerate(robot.model.joints) if spec.axis == "yaw"]
    assert not np.any(np.delete(offsets, yaw, axis=1))  # pitch joints never
    # out and back at the stick rate, or at once back to none where a steering step begins
    change = np.abs(np.diff(offsets, axis=0))
    assert np.all((change <= np.deg2rad(OFTEN.rate_deg) / CONTROL_HZ + 1e-6) | (offsets[1:] == 0))
    assert (change > 0).sum() > 20
    assert np.abs(offsets).max() <= np.deg2rad(OFTEN.max_deg) + 1e-6
    # each nudge goes back: between nudges the robot is commanded the expert's targets exactly
    assert (np.abs(offsets).sum(axis=1) == 0).mean() > 0.2
    # a clean run of the same seed goes elsewhere: the nudges move the robot
    clean = run_expert(SimRobot(str(write_scene_with_time_limit("course", 30, tmp_path)), seed=3, render=False))
    assert not np.array_equal(clean.actions, result.actions)


@pytest.mark.parametrize("max_deg", [30.0, 0.5])
def test_a_nudge_turns_its_joint_by_the_tip_displacement_over_its_lever(tmp_path, max_deg):
    robot = SimRobot(str(write_scene_with_time_limit("course", 25, tmp_path)), seed=3, render=False)
    run_expert(robot)  # 25 s in: the body is out past several joints
    physics = robot.physics
    levers = {}
    for draw in range(12):
        nudges = Nudges(NudgeConfig(every_s=1e-3, tip_m=(0.05, 0.05), max_deg=max_deg), np.random.default_rng(draw))
        first = nudges.offsets(physics, growing_on=True)
        joint = nudges.current.joint
        assert robot.model.joints[joint].axis == "yaw" and physics.length >= robot.model.joints[joint].s + 0.1
        levers[joint] = float(np.linalg.norm(physics.tip() - physics.pos[physics.joint_node[joint]]))
        assert abs(nudges.current.angle) == pytest.approx(min(0.05 / levers[joint], np.deg2rad(max_deg)))
        assert abs(first[joint]) == pytest.approx(min(np.deg2rad(10.0) / CONTROL_HZ, abs(nudges.current.angle)))
    assert len(levers) >= 2  # more than one joint is out to be drawn


def test_nudges_pause_while_the_expert_steers_and_wait_for_the_joint_to_leave_the_tube():
    robot = SimRobot("course", seed=3, render=False)
    nudges = Nudges(NudgeConfig(every_s=1e-3), np.random.default_rng(0))
    # at the start only joints already out of the tube could be nudged; with none out there are none
    out = [j for j, spec in enumerate(robot.model.joints) if robot.physics.length >= spec.s + 0.1]
    first = nudges.offsets(robot.physics, growing_on=True)
    assert (nudges.current is None) == (not [j for j in out if robot.model.joints[j].axis == "yaw"])
    if nudges.current is not None:
        assert abs(first[nudges.current.joint]) > 0
    # a steering step ends the nudge under way at once
    assert not nudges.offsets(robot.physics, growing_on=False).any() and nudges.current is None


def test_nudge_config_refuses_nonsense():
    with pytest.raises(ValueError, match="every_s"):
        NudgeConfig(every_s=0)
    with pytest.raises(ValueError, match="tip_m"):
        NudgeConfig(tip_m=(0.1, 0.05))
    with pytest.raises(ValueError, match="max_deg"):
        NudgeConfig(max_deg=0)


def test_collect_with_nudges_keeps_them_in_the_episode_info(tmp_path, capsys):
    scene = write_scene_with_time_limit("course", 20, tmp_path)
    out = tmp_path / "nudged.zarr"
    args = ["sim", "collect", "--task", str(scene), "--episodes", "1", "--seed-start", "3", "--size", "16x16",
            "--nudge-every", "1", "--out", str(out)]
    assert main(args) == 0
    store = EpisodeStore(out)
    (episode,) = store.episodes
    nudges = episode.info["nudges"]
    assert nudges and all(set(n) == {"t", "joint", "deg", "hold_s"} for n in nudges)
    # what was recorded is the expert's targets, not what the robot was commanded: between the steps of a
    # plain grow_until they stay put while a nudge turns the joint itself away
    joints, measured = store.lowdim("action")[:, 1:], store.lowdim("joint_angles")
    t = store.lowdim("t")
    during = (t >= nudges[0]["t"] + 0.5) & (t <= nudges[0]["t"] + 0.5 + nudges[0]["hold_s"])
    j = nudges[0]["joint"]
    assert np.ptp(joints[during, j]) < np.deg2rad(0.5) < np.ptp(measured[: np.flatnonzero(during)[-1] + 1, j])


def test_nudges_refuse_takeovers_and_replays(tmp_path, capsys):
    assert main(["sim", "collect", "--task", "reach", "--episodes", "1", "--nudge-every", "5", "--takeover", str(tmp_path),
                 "--out", str(tmp_path / "x.zarr")]) == 2
    assert "--nudge-every" in capsys.readouterr().err
    assert main(["sim", "expert", "--task", "reach", "--episodes", "2", "--nudge-every", "5", "--replay-from", "0"]) == 2
    assert "--replay-from" in capsys.readouterr().err


def test_expert_command_reports_the_nudges(capsys):
    assert main(["sim", "expert", "--task", "reach", "--episodes", "1", "--nudge-every", "3", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["nudge_every_s"] == 3.0
