"""The scripted expert solves both tasks (a few seeds here; `bench/sim_speed.py` and `panovine sim
expert` measure 20), turns its joints at an operator's rate, steers on reach only while a camera sees
the target, and the open-loop replay of one of its trajectories mostly fails elsewhere."""

from __future__ import annotations

import numpy as np
import pytest
import yaml

from panovine.sim.expert import TURN_RATE_DEG, ScriptedExpert
from panovine.sim.robot import SimRobot
from panovine.app.rollouts import replay, run_expert
from panovine.robot import CONTROL_HZ
from panovine.sim.visibility import in_view, object_sample_points


@pytest.mark.parametrize("seed", [3, 4])
def test_expert_finishes_the_course(seed):
    result = run_expert(SimRobot("course", seed=seed, render=False))
    assert result.status.success, result.status
    assert result.status.t < SimRobot("course", seed=seed, render=False).spec.time_limit


@pytest.mark.parametrize("placement", ["right_far", "right_near", "ahead", "left_near", "left_far"])
def test_expert_knocks_over_the_reach_target_at_every_placement(placement):
    result = run_expert(SimRobot("reach", seed=2, render=False, picks={"placement": placement}))
    assert result.status.success, result.status


@pytest.mark.parametrize("placement", ["right_far", "left_near", "ahead"])
def test_reach_expert_steers_only_while_a_camera_sees_the_target(placement):
    robot = SimRobot("reach", seed=2, render=False, picks={"placement": placement})
    (target,) = [o for o in robot.physics.objects if o.role == "target"]
    seen = []
    result = run_expert(robot, on_step=lambda obs, action: seen.append(
        bool(in_view(robot.physics, robot.model, object_sample_points(target)).any())))
    assert result.status.success, result.status
    seen = np.array(seen)
    turned = np.any(np.abs(np.diff(result.actions[:, 1:], axis=0)) > 1e-7, axis=1)
    # a joint target moves only on a step where the target was in view (nothing remembered)...
    assert not (turned & ~seen[1:]).any()
    if placement == "ahead":  # ... so straight ahead, in every camera's blind cone, it never turns
        assert not turned.any() and not seen.any()
    else:  # ... and it turns a little at a time, over many steps
        assert turned.sum() > 15 and seen.mean() > 0.1
        step = np.abs(np.diff(result.actions[:, 1:], axis=0)).max()
        assert step <= np.deg2rad(8.0) / CONTROL_HZ + 1e-6


def test_expert_also_knocks_over_the_held_out_object():
    robot = SimRobot("reach", seed=7, render=False, demonstration=False, picks={"target_kind": "panel"})
    assert robot.scene.objects[0].name == "panel"
    assert run_expert(robot).status.success


def test_expert_grows_mostly_and_turns_at_an_operators_rate():
    robot = SimRobot("course", seed=3, render=False)
    actions = run_expert(robot).actions
    joints = actions[:, 1:]
    change = np.abs(np.diff(joints, axis=0))
    moving = np.any(change > 1e-6, axis=1)
    # a few turns, each spread over many steps at the turn rate, never a jump
    onsets = np.count_nonzero(moving[1:] & ~moving[:-1]) + int(moving[0])
    assert 5 <= onsets <= 25
    assert change.max() <= np.deg2rad(TURN_RATE_DEG) / CONTROL_HZ + 1e-6
    assert moving.mean() < 0.35
    growing = np.diff(actions[:, 0]) > 1e-4
    assert growing.mean() > 0.6
    # the course's aims turn while growing, as an operator steers a vine; only its bends stand
    assert np.count_nonzero(moving & growing) > 2 * np.count_nonzero(moving & ~growing)
    # and the expert never buckles the base by feeding faster than the tip can grow
    assert robot.physics.buckles == 0


def floor_scene(tmp_path, name: str, aim: dict, success: dict, walls: tuple[dict, ...] = ()) -> str:
    """A floor scene of its own whose expert grows to 1.3 m, carries out `aim` and grows on: its path."""
    scene = {
        "name": name, "time_limit": 120, "stuck_seconds": 3, "base": {"position": [0, 0]},
        "initial_length": [1.1, 1.1],
        "elements": [{"name": "floor", "shape": "box", "center": [0, 0, -0.05], "half": [5, 5, 0.05], "color": [0.5, 0.5, 0.5]},
                     *walls],
        "success": {"tip_in": success},
        "expert": {"steps": [{"grow_until": {"length": 1.3}}, {"aim": aim}, {"grow_until": {"done": True}}]},
    }
    path = tmp_path / f"{name}.yaml"
    path.write_text(yaml.safe_dump(scene))
    return str(path)


def expert_on_a_floor(tmp_path, name: str, aim: dict, success: dict, walls: tuple[dict, ...] = ()):
    """The expert on `floor_scene`: its result, robot and the body's length at every step."""
    robot = SimRobot(floor_scene(tmp_path, name, aim, success, walls), seed=1, render=False)
    lengths = []
    result = run_expert(robot, on_step=lambda obs, action: lengths.append(robot.physics.length))
    return result, robot, lengths


def test_expert_backs_off_and_steers_again_when_the_tip_stalls(tmp_path):
    wall = {"name": "wall", "shape": "box", "center": [2.0, 0, 0.3], "half": [0.025, 1, 0.3], "color": [0.8, 0.7, 0.5]}
    result, robot, lengths = expert_on_a_floor(tmp_path, "dead_end", {"joint": 0, "heading_deg": 0},
                                               {"center": [4, 0, 0.1], "half": [0.1, 0.1, 0.1]}, walls=(wall,))
    assert result.status.failure == "stuck"  # nothing to steer around here
    expert_retreats = np.diff(np.array(lengths)) < -1e-4
    assert expert_retreats.sum() > 10  # it backed off (several times) instead of pushing on
    assert robot.physics.buckles <= 1  # and did not keep feeding into the wall


def test_open_loop_replay_mostly_fails_on_other_seeds():
    source = run_expert(SimRobot("reach", seed=0, render=False))
    assert source.status.success
    results = [replay(SimRobot("reach", seed=seed, render=False), source.actions) for seed in range(1, 5)]
    assert sum(r.status.success for r in results) <= 1
    assert all(r.status.failure in ("missed", "fell_short", "stuck", "timeout") for r in results if not r.status.success)
    # ... while replaying it in its own episode reproduces the success exactly (determinism).
    assert replay(SimRobot("reach", seed=0, render=False), source.actions).status.success


@pytest.mark.parametrize("grow", [0.0, 0.3])
def test_an_aim_stops_for_its_turn_or_with_grow_turns_while_growing(tmp_path, grow):
    target = [3.0, 1.2, 0.08]
    result, _, lengths = expert_on_a_floor(tmp_path, "open", {"joint": 0, "at": target, "grow": grow},
                                           {"center": target, "half": [0.15, 0.15, 0.2]})
    assert result.status.success, result.status  # the tip's path passes through the point
    turning = np.flatnonzero(np.abs(np.diff(result.actions[:, 1])) > 1e-6)
    assert len(turning) > 15  # a turn spread over many steps
    grown = lengths[turning[-1]] - lengths[turning[0]]
    if grow:
        assert grown > 0.05  # it grows on through the turn
    else:
        assert grown < 0.02  # it stops for the turn


def test_a_growing_aim_pinned_at_its_joints_limit_ends_once_the_joint_has_settled_there(tmp_path):
    # A point far to the side: at its limit joint 0 still leaves the tip's path short of it. The aim goes
    # on to the next step once the joint has settled there, not at the end of the time a whole turn may
    # take (on the course that grew on at the aim's slow feed for 10 s, policy/README).
    path = floor_scene(tmp_path, "aside", {"joint": 0, "at": [1.5, 3.0, 0.08], "grow": 0.3},
                       {"center": [4, 0, 0.1], "half": [0.1, 0.1, 0.1]})
    robot = SimRobot(path, seed=1, render=False)
    expert = ScriptedExpert(robot)
    began = ended = None
    while ended is None and robot.now() < 60:
        robot.command(expert.act())
        robot.wait_until(robot.now() + 1.0 / CONTROL_HZ)
        if began is None and expert.index == 1:
            began = robot.now()
        if expert.index == 2:
            ended = robot.now()
    limit = robot.model.joints[0].limit
    assert ended is not None
    assert abs(robot.physics.q[0]) > limit - np.deg2rad(2)  # it turned as far as the joint goes
    turn_time = limit / np.deg2rad(TURN_RATE_DEG)
    assert ended - began < turn_time + 3.0  # and went on soon after (the step's timeout: turn_time * 2 + 5)
