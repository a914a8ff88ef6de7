"""Correction data by expert takeover: a policy drives, the scripted expert takes the controls at a set
time from the state the policy left, and only the expert's part is recorded (`panovine sim collect
--takeover`); or the policy drives to its failure and the episode goes back to a snapshot before it
(`--takeover-rewind`). On the course, the expert's plan resumes where the body is."""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np
import pytest

from panovine.app.cli import main
from panovine.app.rollouts import SNAPSHOT_EVERY_S, run_expert, run_rewind_takeover, run_takeover
from panovine.episodes import EpisodeStore
from panovine.policy.config import load_config
from panovine.policy.evaluation import ReplayController
from panovine.policy.synthetic import write_synthetic_store
from panovine.policy.training import train
from panovine.robot import PositionAction
from panovine.sim.expert import Aim, Bend, GrowUntil, Retract, ScriptedExpert
from panovine.sim.robot import SimRobot
from panovine.sim.scenes import write_scene_with_time_limit
from policy_support import TINY_MODEL, TINY_TRAINING


class SpyRobot(SimRobot):
    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.commands: list[np.ndarray] = []

    def command(self, action):
        self.commands.append(action.vector())
        super().command(action)


def wrong_turn(steps: int) -> np.ndarray:
    """Grow a little while turning joint 0 hard to the left: somewhere no demonstration goes."""
    actions = np.zeros((steps, 7), np.float32)
    actions[:, 0] = 1.2 + 0.004 * np.arange(steps)
    actions[:, 1] = np.deg2rad(-40.0)
    return actions


def test_the_expert_takes_over_where_the_policy_left_the_robot_and_only_its_steps_are_recorded():
    recorded = []
    with SpyRobot(task="reach", seed=3, image_size=(16, 16), render=True, picks={"placement": "left_near"}) as robot:
        policy = ReplayController(wrong_turn(300), control_hz=15.0, period=0.2)
        result = run_takeover(robot, policy, at_s=2.0, on_step=lambda obs, action: recorded.append((obs, action)))
    handover = 30  # 2 s at 15 Hz
    commanded = np.stack(robot.commands)
    np.testing.assert_allclose(commanded[:handover], wrong_turn(300)[:handover], atol=1e-6)  # the policy's part
    assert len(recorded) == len(commanded) - handover == result.steps  # the expert's part, every step of it
    np.testing.assert_allclose(np.stack([a.vector() for _, a in recorded]), commanded[handover:], atol=1e-6)
    assert all(obs is not None and obs.frames.shape[0] == 19 for obs, _ in recorded)
    # The expert starts from the policy's wrong turn (it holds the joints where it finds them) and steers back.
    first = recorded[0][1].joint_angles[0]
    assert first < np.deg2rad(-20.0)
    assert max(a.joint_angles[0] for _, a in recorded) > first + np.deg2rad(10.0)


class ViewSpy(SimRobot):
    """Notes, at each observation, its time and whether any of its views was rendered."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.views: list[tuple[float, bool]] = []

    def observe(self, frames: bool = True):
        observation = super().observe(frames)
        self.views.append((observation.t, bool(observation.frames.any())))
        return observation


class LookingReplay(ReplayController):
    """A replayed policy that takes an observation every tick, with or without looking at the views."""

    observes = True

    def __init__(self, actions: np.ndarray, sees: bool):
        super().__init__(actions, control_hz=15.0, period=0.2)
        self.sees = sees

    def wants_frames(self) -> bool:
        return self.sees


@pytest.mark.parametrize("rewind", [False, True])
def test_a_policy_that_sees_no_view_drives_an_unrendered_robot_and_the_expert_part_is_rendered(rewind, tmp_path):
    scene = write_scene_with_time_limit("reach", 5, tmp_path)
    runs = {}
    for sees in (True, False):
        recorded = []
        with ViewSpy(task=str(scene), seed=3, image_size=(16, 16), render=True) as robot:
            policy = LookingReplay(grow_then_hold(75, 45), sees)
            on_step = lambda obs, action: recorded.append(action.vector())  # noqa: E731
            if rewind:
                handover = run_rewind_takeover(robot, policy, back_s=1.0, on_step=on_step).handover_s
            else:
                handover = 2.0
                run_takeover(robot, policy, at_s=handover, on_step=on_step)
            assert robot.render_enabled  # as the robot was made, after both parts
        policy_views = [rendered for t, rendered in robot.views[: -len(recorded)]]
        expert_views = [rendered for t, rendered in robot.views[-len(recorded):]]
        assert robot.views[-len(recorded)][0] == pytest.approx(handover)
        assert len(policy_views) >= 10 and all(expert_views)  # the recorded part always has its views
        assert all(policy_views) if sees else not any(policy_views)
        runs[sees] = np.stack(recorded)
    np.testing.assert_array_equal(runs[True], runs[False])  # rendering draws no noise: the same episode


def test_no_expert_steps_when_the_task_ends_before_the_handover(tmp_path):
    scene = write_scene_with_time_limit("reach", 1, tmp_path)
    with SimRobot(task=str(scene), seed=0, image_size=(16, 16), render=False) as robot:
        result = run_takeover(robot, ReplayController(wrong_turn(60), 15.0, 0.2), at_s=5.0)
    assert result.status.done and result.steps == 0


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    store = write_synthetic_store(tmp_path_factory.mktemp("takeover") / "demo.zarr", episodes=2, frames=24, image_size=(16, 16))
    config = load_config("sim-small", [*TINY_MODEL, *TINY_TRAINING, "data.val_fraction=0", "train.epochs=1", f"data.store={store}"])
    return train(config, tmp_path_factory.mktemp("run") / "tiny", progress=False).checkpoint


def test_collect_with_takeover_appends_the_expert_parts_as_demonstrations(checkpoint, tmp_path, capsys):
    out = tmp_path / "corrections.zarr"
    args = ["sim", "collect", "--task", "reach", "--episodes", "2", "--seed-start", "40", "--size", "16x16",
            "--takeover", str(checkpoint), "--takeover-within", "3", "--out", str(out)]
    assert main(args) == 0
    episodes = EpisodeStore(out).episodes
    assert f"recorded {len(episodes)} reach episode(s)" in capsys.readouterr().out
    assert [e.seed for e in episodes] == [40, 41]
    for e in episodes:
        assert 0.0 <= e.info["takeover_s"] < 3.0 and e.info["takeover_policy"] == str(checkpoint)
        # Only the expert's part: the recording is shorter than the episode by the policy's seconds.
        assert e.end - e.start == pytest.approx(15.0 * (e.info["duration_s"] - e.info["takeover_s"]), abs=2)


def test_collect_refuses_a_takeover_checkpoint_that_does_not_load(tmp_path, capsys):
    bad = tmp_path / "nothing"
    bad.mkdir()
    out = tmp_path / "corrections.zarr"
    code = main(["sim", "collect", "--task", "reach", "--episodes", "1", "--takeover", str(bad), "--out", str(out)])
    assert code in (1, 2)
    assert str(bad) in capsys.readouterr().err
    assert not out.exists()


def test_collect_keeps_no_episode_for_a_handover_that_never_came(checkpoint, tmp_path, capsys):
    scene = write_scene_with_time_limit("reach", 1.5, tmp_path)  # handovers at 0.47 s and 2.65 s for seeds 40, 41
    out = tmp_path / "corrections.zarr"
    args = ["sim", "collect", "--task", str(scene), "--episodes", "2", "--seed-start", "40", "--size", "16x16",
            "--takeover", str(checkpoint), "--takeover-within", "3", "--out", str(out)]
    assert main(args) == 0
    assert "recorded 1 reach episode(s)" in capsys.readouterr().out
    assert [(e.seed, e.info["takeover_s"]) for e in EpisodeStore(out).episodes] == [(40, pytest.approx(0.47, abs=0.01))]


def drive(robot, actions: np.ndarray) -> list[tuple]:
    """Send `actions` one per control step; what the episode looks like after each."""
    states = []
    for action in actions:
        robot.command(PositionAction.from_vector(action))
        robot.wait_until(robot.now() + 1 / 15)
        states.append((robot.physics.pos.copy(), robot.physics.q.copy(), robot.observe().proprio.base_length,
                       robot.task_status().done))
    return states


def test_a_restored_snapshot_goes_on_exactly_as_the_episode_did_and_can_be_restored_again():
    actions = wrong_turn(150)
    with SimRobot(task="course", seed=5, image_size=(16, 16), render=False) as robot:
        drive(robot, actions[:60])
        snap = robot.snapshot()
        first = drive(robot, actions[60:])
        for _ in range(2):  # restoring leaves the snapshot as it was
            robot.restore(snap)
            assert robot.now() == snap.t == pytest.approx(4.0)
            again = drive(robot, actions[60:])
            for (pos_a, q_a, length_a, done_a), (pos_b, q_b, length_b, done_b) in zip(first, again):
                np.testing.assert_array_equal(pos_a, pos_b)
                np.testing.assert_array_equal(q_a, q_b)
                assert length_a == length_b and done_a == done_b  # the noise to come is restored too


def test_a_replica_of_the_present_goes_on_exactly_as_the_episode_does_and_leaves_it_alone():
    actions = wrong_turn(150)
    with SimRobot(task="course", seed=5, image_size=(16, 16), render=True, render_backend="numpy") as robot:
        drive(robot, actions[:60])
        with robot.replica(present=True) as twin:
            assert not twin.render_enabled and twin.now() == robot.now()
            ahead = drive(twin, actions[60:])  # first, all of it: sharing anything with the robot would show
        for (pos_a, q_a, length_a, done_a), (pos_b, q_b, length_b, done_b) in zip(ahead, drive(robot, actions[60:])):
            np.testing.assert_array_equal(pos_a, pos_b)
            np.testing.assert_array_equal(q_a, q_b)
            assert length_a == length_b and done_a == done_b


def test_a_restored_snapshot_takes_the_verdict_back():
    scene = write_scene_with_time_limit("reach", 2, Path(tempfile.mkdtemp()))
    with SimRobot(task=str(scene), seed=0, image_size=(16, 16), render=False) as robot:
        drive(robot, wrong_turn(15))
        snap = robot.snapshot()
        drive(robot, wrong_turn(30))
        assert robot.task_status().failure == "timeout"
        robot.restore(snap)
        assert not robot.task_status().done


def grow_then_hold(steps: int, grow_steps: int) -> np.ndarray:
    """The wrong turn, but the spool stops paying out after `grow_steps`: a policy that stops and hovers."""
    actions = wrong_turn(steps)
    actions[grow_steps:, 0] = actions[grow_steps - 1, 0]
    return actions


def test_a_rewind_takeover_hands_over_before_the_policy_stopped_making_progress(tmp_path):
    scene = write_scene_with_time_limit("reach", 8, tmp_path)
    recorded = []
    with SpyRobot(task=str(scene), seed=3, image_size=(16, 16), render=True) as robot:
        policy = ReplayController(grow_then_hold(150, 45), control_hz=15.0, period=0.2)
        result = run_rewind_takeover(robot, policy, back_s=1.0, on_step=lambda obs, action: recorded.append((obs, action)))
    assert result.policy_status.failure == "timeout" and result.policy_status.t == pytest.approx(8.0, abs=0.05)
    # The body stops growing when the spool stops paying out (3 s): the trouble began about then, not at 8 s.
    assert 2.5 <= result.trouble_s < 4.0
    assert result.trouble_s - 1.0 - SNAPSHOT_EVERY_S < result.handover_s <= result.trouble_s - 1.0
    # The expert's part starts at the handover, from the state the policy had left then.
    assert recorded[0][0].t == pytest.approx(result.handover_s)
    assert len(recorded) == result.expert.steps == pytest.approx(15 * (8.0 - result.handover_s), abs=1)
    assert result.expert.status.done
    policy_steps = len(robot.commands) - len(recorded)
    assert policy_steps == pytest.approx(120, abs=1)  # the policy drove to its verdict first
    assert recorded[0][1].joint_angles[0] < np.deg2rad(-20.0)  # held where the wrong turn left it


def test_a_rewind_takeover_records_nothing_where_the_policy_succeeds():
    with SimRobot(task="reach", seed=4, image_size=(16, 16), render=False) as robot:
        expert = run_expert(robot)
    assert expert.status.success
    with SimRobot(task="reach", seed=4, image_size=(16, 16), render=False) as robot:
        result = run_rewind_takeover(robot, ReplayController(expert.actions, 15.0, 0.2), back_s=2.0)
    assert result.policy_status.success and result.expert is None and result.handover_s is None


def test_collect_with_a_rewind_takeover_records_the_expert_from_before_each_failure(checkpoint, tmp_path, capsys):
    scene = write_scene_with_time_limit("reach", 4, tmp_path)  # the untrained policy cannot reach in 4 s
    out = tmp_path / "corrections.zarr"
    args = ["sim", "collect", "--task", str(scene), "--episodes", "2", "--seed-start", "40", "--size", "16x16",
            "--takeover", str(checkpoint), "--takeover-rewind", "2", "--out", str(out)]
    assert main(args) == 0
    assert "recorded 2 reach episode(s)" in capsys.readouterr().out
    store = EpisodeStore(out)
    for e, episode in enumerate(store.episodes):
        info = episode.info
        assert info["policy_failure"] == "timeout" and 0 < info["policy_trouble_s"] <= 4.0
        assert info["policy_trouble_s"] - 2.0 - SNAPSHOT_EVERY_S <= info["takeover_s"] <= info["policy_trouble_s"]
        assert store.lowdim("t", e)[0] == pytest.approx(info["takeover_s"])
    assert main(["sim", "collect", "--task", "reach", "--takeover-rewind", "2", "--out", str(tmp_path / "x.zarr")]) == 2
    assert "need --takeover CHECKPOINT" in capsys.readouterr().err


def expert_run(seed: int):
    """The course expert's own episode: its action and the plan step it was in at every control step."""
    robot = SimRobot("course", seed=seed, render=False)
    expert = ScriptedExpert(robot)
    actions, steps = [], []
    while not robot.task_status().done:
        actions.append(expert.act())
        steps.append(expert.index)
        robot.command(actions[-1])
        robot.wait_until(robot.now() + 1 / 15)
    assert robot.task_status().success
    return expert.plan, actions, steps


def test_a_course_takeover_resumes_the_plan_at_the_turn_that_led_into_the_growth_under_way():
    plan, actions, steps = expert_run(seed=3)
    for at_s in (12.0, 45.0):  # growing on after the first turn; on the far platform after the lift
        n = round(at_s * 15)
        assert isinstance(plan[steps[n - 1]], GrowUntil)
        robot = SimRobot("course", seed=3, render=False)
        for action in actions[:n]:
            robot.command(action)
            robot.wait_until(robot.now() + 1 / 15)
        resumed = ScriptedExpert(robot, resume=True)
        # The steering steps just before the growth under way, carried out again from the actual state.
        first = steps[n - 1]
        while isinstance(plan[first - 1], (Aim, Bend)):
            first -= 1
        assert resumed.index == first < steps[n - 1]
        assert resumed.step is resumed.plan[first]  # on the expert's own way: no retraction first
    assert ScriptedExpert(SimRobot("course", seed=3, render=False), resume=True).index == 0  # at the start: from the start


def test_a_course_takeover_corrects_a_short_turn_the_policy_made():
    """The policy's course failure (policy/README): joint 2 turned to -13 deg at the slope where the expert
    turns it to about -40. The expert, taking over a few seconds later, turns it the rest of the way."""
    _, actions, _ = expert_run(seed=3)
    vectors = np.stack([a.vector() for a in actions])
    aim_starts = int(np.argmax(np.abs(vectors[:, 3]) > np.deg2rad(5)))
    short = vectors.copy()
    short[:, 3] = np.maximum(short[:, 3], np.deg2rad(-13))
    with SimRobot("course", seed=3, render=False) as robot:
        result = run_takeover(robot, ReplayController(short, 15.0, 0.2), at_s=aim_starts / 15 + 4)
    assert result.status.success, result.status
    assert result.actions[:, 3].min() < np.deg2rad(-30)


def test_a_course_takeover_of_a_body_gone_astray_retracts_to_where_it_left_the_way_and_finishes():
    """The policy grows straight on where the expert turns into the branch: 0.75 m of body runs
    on towards the dead end. Turning there swings that body into the corridor's wall, and growing on
    from its length ends in the dead end; the expert retracts to the turn first and finishes."""
    _, actions, _ = expert_run(seed=3)
    vectors = np.stack([a.vector() for a in actions])
    turn = int(np.argmax(np.abs(vectors[:, 1]) > np.deg2rad(5)))
    straight_on = vectors[: turn + 45].copy()
    straight_on[turn:, 1] = 0.0
    straight_on[turn:, 0] = straight_on[turn, 0] + 0.06 / 15 * np.arange(len(straight_on) - turn)
    with SimRobot("course", seed=3, render=False) as robot:
        for action in straight_on:
            robot.command(PositionAction.from_vector(action))
            robot.wait_until(robot.now() + 1 / 15)
        astray = robot.physics.length
        resumed = ScriptedExpert(robot, resume=True)
        assert isinstance(resumed.step, Retract)
        way_back = astray - resumed.step.length
        spool = robot.physics.odometer_length
        assert abs(way_back - straight_on[turn, 0]) < 0.15  # back to about where the turn was due
        odometer = []
        result = run_takeover(robot, ReplayController(np.zeros((0, 7), np.float32), 15.0, 0.2), at_s=0.0,
                              on_step=lambda obs, action: odometer.append(obs.proprio.base_length))
    assert result.status.success, result.status
    # The way back's spool targets lead the body back a few centimetres at a time, as an operator retracts
    # with the stick, down to the way back's end and never below it: what a policy can learn to do.
    end = spool - (astray - way_back)
    lead = result.actions[:, 0] - np.array(odometer)
    back = int(np.argmax(result.actions[:, 0] <= end + 1e-4))
    assert back > 15 and np.all(lead[:back] < -0.01) and np.all(lead[:back] > -0.08)
    assert result.actions[:, 0].min() == pytest.approx(end, abs=1e-4)
    assert result.actions[:, 1].min() < np.deg2rad(-40)  # and turned into the branch


@pytest.mark.parametrize("off_deg, retracts", [(-4, False), (-8, True)])
def test_a_course_takeover_tries_the_shortest_way_on_first_and_takes_the_first_that_finishes(off_deg, retracts):
    """Joint 3's turn on the slope made a few degrees short: 60 s later the body's far end lies more than
    0.2 m from the expert's, so by position alone it went astray, metres back. 4 degrees short it still
    finishes from where it is, and the expert goes on without retracting; 8 degrees short it does not, and
    the expert takes the way back (each tried first on a copy of the episode as it is)."""
    _, actions, _ = expert_run(seed=3)
    vectors = np.stack([a.vector() for a in actions])[: 60 * 15]
    turn = int(np.argmax(np.abs(vectors[:, 3]) > np.deg2rad(5)))
    vectors[turn:, 3] += np.deg2rad(off_deg) * np.sign(vectors[turn:, 3])
    with SimRobot("course", seed=3, render=False) as robot:
        for action in vectors:
            robot.command(PositionAction.from_vector(action))
            robot.wait_until(robot.now() + 1 / 15)
        assert not robot.task_status().done
        resumed = ScriptedExpert(robot, resume=True)
        assert robot.physics.length - resumed.astray_back_to > 1.0  # astray by position, metres back
        tried = [finished for _, finished in resumed.ways_tried]
        assert resumed.ways_tried[0][0] is None  # not retracting is tried first
        assert tried == ([False, True] if retracts else [True])
        assert isinstance(resumed.step, Retract) == retracts
        if retracts:
            assert robot.physics.length - resumed.step.length == pytest.approx(resumed.ways_tried[1][0])
        result = run_takeover(robot, ReplayController(np.zeros((0, 7), np.float32), 15.0, 0.2), at_s=0.0)
    assert result.status.success, result.status
