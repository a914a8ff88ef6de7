"""The Rerun view: recordings of short simulated runs and of a store, read back with Rerun's own .rrd
reader (entity paths, steps, an image's size, the outcome); steps dropped, never waited for, when the
viewer falls behind; the body from the joint angles; bus health from the real host code."""

from __future__ import annotations

import collections
import shutil
import threading

import cv2
import numpy as np
import pytest

rr = pytest.importorskip("rerun")
from rerun.chunk import RrdReader  # noqa: E402

# The policy modules load torch's triton (its own LLVM) before anything renders with Mesa's llvmpipe
# (another LLVM): the other way round the process crashes in triton's import, on these machines.
from panovine.policy.config import load_config  # noqa: E402
from panovine.policy.synthetic import write_synthetic_store  # noqa: E402
from panovine.policy.training import train  # noqa: E402

from host_bus_support import wait_until  # noqa: E402
from panovine.app import loop  # noqa: E402
from panovine.app.cli import main  # noqa: E402
from panovine.app.controllers import ExpertDriver  # noqa: E402
from panovine.app.rerun_view import RerunListener, RerunView, StepRecord  # noqa: E402
from panovine.app.robots import RobotSpec, build_robot  # noqa: E402
from panovine.episodes import EpisodeStore  # noqa: E402
from panovine.host.robot import HardwareRobot  # noqa: E402
from panovine.robot import PositionAction  # noqa: E402
from panovine.robot_model import RobotModel  # noqa: E402
from panovine.sim.scenes import write_scene_with_time_limit  # noqa: E402
from test_host_robot import PATIENT, START_LENGTH, config, lead  # noqa: E402, F401 (fixtures)

needs_native_build = pytest.mark.skipif(shutil.which("cmake") is None, reason="the native firmware build needs cmake")

JOINT_ENTITIES = {f"/joints/j{j}/{kind}" for j in range(6) for kind in ("measured", "target")}


class Recording:
    """What an .rrd holds, read with Rerun's own chunk reader: rows and `step` values per entity."""

    def __init__(self, path):
        self.rows = collections.Counter()
        self.steps: dict[str, set[int]] = collections.defaultdict(set)
        self.columns: dict[str, dict[str, list]] = collections.defaultdict(lambda: collections.defaultdict(list))
        for chunk in RrdReader(path).store().stream():
            batch = chunk.to_record_batch()
            self.rows[chunk.entity_path] += chunk.num_rows
            for name in batch.schema.names:
                if name in ("log_time", "time", "rerun.controls.RowId"):  # time stamps: not asserted
                    continue
                values = batch.column(name).to_pylist()
                self.columns[chunk.entity_path][name] += values
                if name == "step":
                    self.steps[chunk.entity_path].update(values)

    @property
    def entities(self) -> set[str]:
        return set(self.rows)

    def texts(self) -> list[str]:
        return [t for batch in self.columns["/events"]["TextLog:text"] for t in batch]

    def image(self, entity: str, index: int = 0) -> np.ndarray:
        blob = bytes(self.columns[entity]["EncodedImage:blob"][index][0])
        return cv2.imdecode(np.frombuffer(blob, np.uint8), cv2.IMREAD_COLOR)


class ObserveEveryStep(loop.Listener):
    def wants_observation(self, step: int) -> bool:
        return True


@pytest.fixture(scope="module")
def short_reach(tmp_path_factory):
    return write_scene_with_time_limit("reach", 2.0, tmp_path_factory.mktemp("scene"))


def test_a_simulated_episode_reads_back_with_every_step_its_cameras_body_scene_and_verdict(short_reach, tmp_path):
    path = tmp_path / "run.rrd"
    with build_robot(RobotSpec("sim", None, task=str(short_reach), seed=0)) as robot:
        view = RerunView.open("test", robot.camera_names, save=path, model=robot.model)
        listener = RerunListener(view, queue_steps=10_000)  # room for every step: none may be dropped
        result = loop.run(robot, ExpertDriver(), listeners=[ObserveEveryStep(), listener])
        listener.close()
        revealed_at_end = robot.model.revealed_cameras(robot.physics.length)
    assert result.stop == "verdict" and listener.dropped == 0
    recording = Recording(path)
    assert JOINT_ENTITIES <= recording.entities
    assert {"/growth/measured", "/growth/target", "/world/body", "/world/tip", "/events", "/cameras/cam00"} <= recording.entities
    assert any(e.startswith("/world/scene/") for e in recording.entities)  # the reach scene's walls and shelf
    assert any(e.startswith("/world/objects/") for e in recording.entities)  # its free object
    for entity in ("/joints/j0/measured", "/growth/target", "/world/body"):
        assert recording.steps[entity] == set(range(result.steps)), entity
    # only revealed cameras: the first is out from the start, the last never in a 2 s reach
    assert recording.steps["/cameras/cam00"] == set(range(result.steps))
    assert "/cameras/cam18" not in recording.entities and not revealed_at_end[18]
    assert recording.image("/cameras/cam00").shape == (96, 96, 3)
    texts = recording.texts()
    assert texts[0].startswith("episode 1: reach seed 0") and texts[-1] == "failure: timeout"


class SlowView(RerunView):
    """The real view, with each step held until the test lets it go: a viewer that cannot keep up."""

    def __init__(self, *args):
        super().__init__(*args)
        self.release = threading.Event()
        self.logged: list[int] = []

    def step(self, record) -> None:
        self.release.wait()
        super().step(record)
        self.logged.append(record.step)


def test_a_viewer_that_falls_behind_costs_steps_not_loop_time(short_reach, tmp_path):
    model = RobotModel.load()
    recording = rr.RecordingStream("panovine-test")
    recording.save(str(tmp_path / "slow.rrd"))
    view = SlowView(recording, model.camera_names, model)
    listener = RerunListener(view, queue_steps=4)
    with build_robot(RobotSpec("sim", None, task=str(short_reach), seed=1, render=False)) as robot:
        result = loop.run(robot, ExpertDriver(), listeners=[listener])  # would hang here if on_step waited
    assert result.steps == 31
    view.release.set()
    listener.close()
    # a step's place is freed only once it is logged: the first 4 steps waited, the rest were dropped
    assert view.logged == [0, 1, 2, 3] and listener.dropped == result.steps - 4


def test_sim_collect_and_data_view_write_recordings_of_every_step(short_reach, tmp_path, capsys):
    store, live, replayed = tmp_path / "demo.zarr", tmp_path / "live.rrd", tmp_path / "replayed.rrd"
    assert main(["sim", "collect", "--task", str(short_reach), "--episodes", "2", "--out", str(store),
                 "--rerun-save", str(live)]) == 0
    frames = EpisodeStore(store).num_frames
    recording = Recording(live)
    dropped = int(recording.columns["/viewer/dropped_steps"]["Scalars:scalars"][-1][0])
    assert len(recording.steps["/joints/j0/measured"]) + dropped == frames  # episodes follow each other
    assert [t for t in recording.texts() if t.startswith("episode")] == ["episode 1: reach seed 0", "episode 2: reach seed 1"]

    assert main(["data", "view", str(store), "--episode", "1", "--rerun-save", str(replayed)]) == 0
    assert "1 episode(s)" in capsys.readouterr().out
    recording = Recording(replayed)
    length = EpisodeStore(store).episodes[1].length
    assert recording.steps["/joints/j0/target"] == set(range(length))
    assert recording.steps["/world/body"] == set(range(length))
    assert any(e.startswith("/world/scene/") for e in recording.entities)  # rebuilt from the recorded layout
    assert recording.image("/cameras/cam00").shape == (96, 96, 3)
    assert recording.texts() == ["episode 1: reach seed 1", "failure: timeout"]


class FaultAfter(ExpertDriver):
    """The expert, until the robot fails at step `steps` (a motor that stops answering)."""

    def __init__(self, steps: int):
        super().__init__()
        self.steps = steps

    def act(self, step, now, observation):
        if step == self.steps:
            raise RuntimeError("motor fault")
        return super().act(step, now, observation)


def partials(folder) -> list[str]:
    return [p.name for p in folder.iterdir() if ".partial" in p.name]


def test_a_recording_appears_when_closed_and_a_failed_run_keeps_its_own(short_reach, tmp_path):
    # Bad --rerun-save values are rows of tests/test_faults.py.
    path = tmp_path / "fault.rrd"
    model = RobotModel.load()
    listener = RerunListener(RerunView.open("test", model.camera_names, save=path, model=model), queue_steps=10_000)
    with build_robot(RobotSpec("sim", None, task=str(short_reach), seed=0, render=False)) as robot:
        with pytest.raises(RuntimeError, match="motor fault"):
            loop.run(robot, FaultAfter(5), listeners=[listener])
    assert not path.exists() and len(partials(tmp_path)) == 1  # written under its partial name
    listener.close()
    assert path.is_file() and not partials(tmp_path)
    recording = Recording(path)
    assert recording.steps["/viewer/dropped_steps"] == set(range(5))  # every step up to the fault
    assert recording.texts()[-1] == "ended by a fault after 5 steps"

    empty, discarded = tmp_path / "empty.rrd", tmp_path / "discarded.rrd"
    RerunView.open("test", model.camera_names, save=empty, model=model).close()  # no step: nothing to keep
    view = RerunView.open("test", model.camera_names, save=discarded, model=model)
    view.step(StepRecord(step=0, t=0.0, proprio=np.zeros(7), target=None))
    view.close(keep=False)  # the command's own work failed
    assert not empty.exists() and not discarded.exists() and not partials(tmp_path)

def test_the_body_is_drawn_from_the_joint_angles_as_the_simulator_bends_it():
    model = RobotModel.load()
    straight = model.centerline(np.zeros(6), 2.5)
    assert np.allclose(straight[-1], [2.5, 0.0, model.body_radius])
    assert np.allclose(np.linalg.norm(np.diff(straight, axis=0), axis=1).sum(), 2.5)
    left = model.centerline(np.array([0.5, 0, 0, 0, 0, 0]), 2.5)  # joint 0 (yaw, s = 1 m): + turns left
    assert left[-1, 1] == pytest.approx(1.5 * np.sin(0.5)) and left[-1, 2] == pytest.approx(model.body_radius)
    up = model.centerline(np.array([0, 0.4, 0, 0, 0, 0]), 2.5)  # joint 1 (pitch, s = 1.15 m): + lifts
    assert up[-1, 2] == pytest.approx(model.body_radius + 1.35 * np.sin(0.4))
    hidden = model.centerline(np.array([0, 0, 0.7, 0, 0, 0]), 1.9)  # joint 2 (s = 2 m) is still in the tube
    assert np.allclose(hidden[-1], [1.9, 0.0, model.body_radius])


class HoldStill:
    """Observes every step and commands the same position: a robot standing by while it is watched."""

    def __init__(self, length: float):
        self.action = PositionAction(length, np.zeros(6, np.float32))

    def start(self, robot) -> None:
        pass

    def wants_observation(self, step: int) -> bool:
        return True

    def wants_frames(self, step: int) -> bool:
        return False  # the listener that watches asks for them

    def act(self, step, now, observation):
        return loop.Decision.position(self.action)


@needs_native_build
def test_the_real_robots_view_has_bus_health_and_a_body_from_its_joint_angles(lead, config, tmp_path):
    path = tmp_path / "real.rrd"
    with HardwareRobot.open(config, lead.path, deployed_length=START_LENGTH, **PATIENT) as robot:
        wait_until(lambda: robot.bus.latest_stats is not None, 5, "the lead's first BUS_STATS")
        health = robot.bus_health()
        assert [n.node for n in health] == [1, 2, 3, 4, 5, 6]
        assert all(n.present and 0 <= n.age_ms < 500 and n.lost >= 0 and n.crc_errors == 0 for n in health)
        view = RerunView.open("real", robot.camera_names, save=path, model=robot.model, bus=True)
        listener = RerunListener(view, queue_steps=10_000)
        result = loop.run(robot, HoldStill(START_LENGTH), duration=10 / 15, listeners=[listener])
        listener.close()
    recording = Recording(path)
    for node in range(1, 7):
        for key in ("age_ms", "lost", "crc_errors"):
            assert recording.steps[f"/bus/node{node}/{key}"] == set(range(result.steps))
    assert recording.steps["/world/body"] == set(range(result.steps))
    assert not any(e.startswith("/world/scene") for e in recording.entities)  # no scene on the real robot
    body = np.array(recording.columns["/world/body"]["LineStrips3D:strips"][-1][0])
    measured = recording.columns["/growth/measured"]["Scalars:scalars"][-1][0]
    assert np.linalg.norm(np.diff(body, axis=0), axis=1).sum() == pytest.approx(measured, abs=1e-3)
    assert measured == pytest.approx(START_LENGTH, abs=0.05)


def test_a_node_never_heard_has_no_age_on_the_plot(tmp_path):
    # The lead's age of a node it never heard saturates (NEVER_HEARD_US); bus_health says None, not 71 minutes.
    from panovine.host.robot import NodeHealth

    path = tmp_path / "absent.rrd"
    model = RobotModel.load()
    view = RerunView.open("absent node", model.camera_names, save=path, model=model, bus=True)
    health = [NodeHealth(node=2, present=True, age_ms=3.0, lost=0, crc_errors=0),
              NodeHealth(node=3, present=False, age_ms=None, lost=12, crc_errors=0)]
    view.step(StepRecord(step=0, t=0.0, proprio=np.zeros(7), target=None, bus=health))
    view.close()
    entities = Recording(path).entities
    assert {"/bus/node2/age_ms", "/bus/node3/lost", "/bus/node3/crc_errors"} <= entities
    assert "/bus/node3/age_ms" not in entities


def test_eval_and_deploy_show_the_policys_plan_ahead_of_the_tip(tmp_path):
    from policy_support import TINY_MODEL, TINY_TRAINING

    store = write_synthetic_store(tmp_path / "demo.zarr", episodes=2, frames=24, image_size=(16, 16))
    config = load_config("sim-small", [*TINY_MODEL, *TINY_TRAINING, "data.val_fraction=0", "train.epochs=1", f"data.store={store}"])
    checkpoint = train(config, tmp_path / "tiny", progress=False).checkpoint
    scene = write_scene_with_time_limit("course", 2.0, tmp_path)
    evaluated, deployed = tmp_path / "eval.rrd", tmp_path / "deploy.rrd"
    assert main(["eval", str(checkpoint), "--task", str(scene), "--seeds", "1000", "--no-progress", "--execute-steps", "4",
                 "--rerun-save", str(evaluated)]) == 0
    assert main(["deploy", "--checkpoint", str(checkpoint), "--robot", "sim", "--task", str(scene), "--duration", "1",
                 "--execute-steps", "4", "--json", "--rerun-save", str(deployed)]) == 0
    for path in (evaluated, deployed):
        recording = Recording(path)
        steps = recording.steps["/joints/j0/target"]
        assert steps == set(range(len(steps)))  # every control step
        # a policy tick every 3 control steps (5 Hz), a prediction every 4 ticks: the plan is drawn then
        assert recording.steps["/world/plan"] == set(range(0, len(steps), 12))
        ticks = range(0, len(steps), 3)
        assert recording.steps["/joints/j0/measured"] == set(ticks)  # what the policy saw
        # the views of every tick, also of those whose views no prediction reads (2 ticks in 4 here)
        assert recording.steps["/cameras/cam00"] == set(ticks)
        assert all(recording.image("/cameras/cam00", i).any() for i in range(len(ticks)))
        plan = np.array(recording.columns["/world/plan"]["LineStrips3D:strips"][0][0])
        assert plan.shape == (1 + 8, 3)  # from the tip, one point per predicted action
        tip = np.array(recording.columns["/world/tip"]["Points3D:positions"][0][0])
        assert np.allclose(plan[0], tip)
        assert recording.image("/cameras/cam00").shape == (16, 16, 3)
    assert Recording(evaluated).texts()[-1].startswith("failure")


def test_teleop_with_the_scripted_expert_records_its_episodes_on_one_time_line(short_reach, tmp_path):
    path = tmp_path / "teleop.rrd"
    assert main(["teleop", "--robot", "sim", "--task", str(short_reach), "--script", "expert", "--episodes", "2",
                 "--record", str(tmp_path / "t.zarr"), "--rerun-save", str(path)]) == 0
    recording = Recording(path)
    assert recording.texts() == ["episode 1: reach seed 0", "failure: timeout", "episode 2: reach seed 1", "failure: timeout"]
    frames = EpisodeStore(tmp_path / "t.zarr").num_frames
    dropped = int(recording.columns["/viewer/dropped_steps"]["Scalars:scalars"][-1][0])
    assert len(recording.steps["/joints/j0/target"]) + dropped == frames
    assert max(recording.steps["/joints/j0/target"]) <= frames - 1
