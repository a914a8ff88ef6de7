"""`panovine teleop`: recording with the scripted expert on the in-process and the full-stack simulated
robot, joystick recording through a FIFO written like /dev/input/js0, Ctrl-C keeping only finished
episodes, and the one-line errors. Scenes are the course with a 3 s time limit, so episodes are short."""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import signal
import sys
import threading
import time

import numpy as np
import pytest

from host_bus_support import wait_until
from panovine.app.cli import main
from panovine.episodes import EpisodeStore
from panovine.host.joystick import JS_EVENT_AXIS, JS_EVENT_BUTTON, JS_EVENT_INIT, XINPUT, JsEvent
from panovine.app.teleop_cli import SetpointIntegrator
from panovine.host.config import load_example
from panovine.robot import RateAction
from panovine.sim.scenes import write_scene_with_time_limit

STEP = 1 / 15


@pytest.fixture(scope="module")
def short_course(tmp_path_factory):
    return str(write_scene_with_time_limit("course", 3, tmp_path_factory.mktemp("scene")))


def teleop(capsys, *argv: str) -> tuple[int, str, str]:
    code = main(["teleop", *argv])
    out, err = capsys.readouterr()
    return code, out, err


def test_expert_recording_on_the_simulated_robot_gives_a_valid_store(capsys, tmp_path, short_course):
    store_path = tmp_path / "sim.zarr"
    code, out, err = teleop(capsys, "--robot", "sim", "--task", short_course, "--script", "expert", "--episodes", "2",
                            "--seed", "5", "--size", "24x24", "--record", str(store_path))
    assert code == 0, err
    assert "2 episode(s) saved this session (0 success, 2 failure); the store holds 2" in out
    store = EpisodeStore(store_path)
    assert [(e.task, e.seed, e.success, e.info["failure"]) for e in store.episodes] == [("course", 5, False, "timeout"),
                                                                                       ("course", 6, False, "timeout")]
    assert 40 <= store.episodes[0].length <= 48  # 3 s at 15 Hz
    assert store.meta.image_size == (24, 24) and store.meta.camera_names[0] == "cam00"  # as `panovine sim collect`
    actions, lengths = store.lowdim("action", 0), store.lowdim("base_length", 0)
    assert actions.shape[1] == 7 and np.all(np.diff(actions[:, 0]) >= -1e-6)  # the expert grows
    assert lengths[-1] > lengths[0] + 0.1
    assert store.frames(3).shape == (19, 24, 24, 3)


@pytest.mark.skipif(shutil.which("cmake") is None, reason="the native firmware build needs cmake")
def test_expert_recording_on_the_full_stack_robot(capsys, tmp_path, short_course):
    store_path = tmp_path / "fullstack.zarr"
    code, out, err = teleop(capsys, "--robot", "fullstack", "--task", short_course, "--script", "expert",
                            "--size", "24x24", "--record", str(store_path))
    assert code == 0, err[-300:]  # (the progress bar before it)
    store = EpisodeStore(store_path)
    (episode,) = store.episodes
    assert episode.info == {"robot": "fullstack", "failure": "timeout"}
    assert 38 <= episode.length <= 48  # the episode clock started at the first command, not at start-up
    assert store.meta.camera_names[0] == "base"  # the robot config's cameras
    # the host's calibration, the spool odometer's length table included (a simulator's store has none)
    assert store.meta.calibration == json.loads(json.dumps(load_example().calibration.to_mapping()))
    assert store.meta.calibration["base_length"] is not None
    ticks, angles = store.lowdim("encoder_ticks", 0), store.lowdim("joint_angles", 0)
    assert ticks.shape == (episode.length, 12) and np.all(np.isfinite(angles))
    lengths = store.lowdim("base_length", 0)
    assert lengths[-1] > lengths[0] + 0.1  # grown through the spool motor on CAN


def js(event_type: int, number: int, value: int, init: bool = False) -> bytes:
    return JsEvent(0, value, event_type | (JS_EVENT_INIT if init else 0), number).pack()


def press(number: int) -> bytes:
    return js(JS_EVENT_BUTTON, number, 1) + js(JS_EVENT_BUTTON, number, 0)


class Transcript:
    """Standard output as teleop writes it, passed on (to capsys) and kept, so an operator can wait for a line."""

    def __init__(self, stream):
        self.stream = stream
        self.text = ""
        self._grown = threading.Condition()

    def write(self, text: str) -> int:
        written = self.stream.write(text)
        with self._grown:
            self.text += text
            self._grown.notify_all()
        return written

    def __getattr__(self, name: str):
        return getattr(self.stream, name)

    def wait_for(self, line: str, timeout: float) -> None:
        with self._grown:
            if not self._grown.wait_for(lambda: line in self.text, timeout):
                raise AssertionError(f"teleop did not print {line!r} within {timeout:g} s")


@contextlib.contextmanager
def transcribed_stdout():
    """sys.stdout (capsys's, in a test) through a Transcript while the block runs."""
    transcript = Transcript(sys.stdout)
    sys.stdout = transcript
    try:
        yield transcript
    finally:
        sys.stdout = transcript.stream


class Operator(threading.Thread):
    """Writes the joystick's events into a FIFO, each step of `script` (when, bytes or a callable) once its
    `when` has come: None, teleop's store exists (the robot is up and the loop about to start); a str,
    teleop has printed it; a number, that many seconds after the step before. A step that never comes is
    kept in `error` (teleop then runs to its --duration) and ends the script."""

    def __init__(self, path, store, script, transcript=None):
        super().__init__(daemon=True)
        self.path, self.store, self.script, self.transcript = path, store, script, transcript
        self.error: AssertionError | None = None
        self.hang_up = threading.Event()  # the device stays open till then: a closed one reads as unplugged

    def run(self) -> None:
        fd = os.open(self.path, os.O_WRONLY)  # waits for teleop to open the "device"
        try:
            os.write(fd, js(JS_EVENT_AXIS, XINPUT.left_y, 0, init=True) + js(JS_EVENT_BUTTON, XINPUT.start, 0, init=True))
            previous = time.monotonic()
            for when, what in self.script:
                if when is None:
                    wait_until(lambda: (self.store / "zarr.json").exists(), 60, "teleop's store")
                elif isinstance(when, str):
                    self.transcript.wait_for(when, 60)
                else:
                    time.sleep(max(0.0, previous + when - time.monotonic()))
                previous = time.monotonic()
                what() if callable(what) else os.write(fd, what)
        except AssertionError as err:
            self.error = err
        finally:
            self.hang_up.wait(60)
            os.close(fd)


def test_joystick_recording_records_the_integrated_setpoint(capsys, tmp_path):
    fifo = tmp_path / "js0"
    os.mkfifo(fifo)
    grow = js(JS_EVENT_AXIS, XINPUT.left_y, -32767)
    store_path = tmp_path / "joystick.zarr"
    operator = Operator(fifo, store_path, [(None, press(XINPUT.start) + grow), (1.2, press(XINPUT.start))])
    operator.start()
    code, out, err = teleop(capsys, "--robot", "sim", "--task", "course", "--joystick", str(fifo), "--size", "16x16",
                            "--record", str(store_path), "--duration", "2.5")
    operator.hang_up.set()
    assert operator.error is None and code == 0, err
    store = EpisodeStore(store_path)
    (episode,) = store.episodes
    assert episode.success and episode.info == {"robot": "sim"}
    assert 10 <= episode.length <= 25  # about 1.2 s of recording at 15 Hz, paced to the wall clock
    assert store.frame(0, episode.start).any()  # the step whose START began the episode has its views too
    actions, first = store.lowdim("action", 0), store.lowdim("base_length", 0)[0]
    # the action is the setpoint integrated from the commanded growth (0.10 m/s at full stick), not the rate
    growing = np.flatnonzero(np.diff(actions[:, 0]) > 0)
    assert growing.size >= episode.length - 3
    np.testing.assert_allclose(np.diff(actions[growing[0]:, 0]), 0.10 * STEP, rtol=1e-4)
    assert actions[0, 0] <= first + 0.10 * STEP + 1e-6
    # no joint was steered: the joint setpoints stay at the angles the episode started from
    np.testing.assert_array_equal(actions[:, 1:], np.repeat(actions[:1, 1:], len(actions), axis=0))
    np.testing.assert_allclose(actions[0, 1:], store.lowdim("joint_angles", 0)[0], atol=1e-6)
    assert "recording episode 0 (course, seed 0); START ends it as a success, BACK as a failure" in out


def test_ctrl_c_keeps_finished_episodes_only(capsys, tmp_path, ctrl_c):
    fifo = tmp_path / "js0"
    os.mkfifo(fifo)
    interrupt = lambda: os.kill(os.getpid(), signal.SIGINT)  # noqa: E731  (what Ctrl-C sends)
    store_path = tmp_path / "interrupted.zarr"
    with transcribed_stdout() as transcript:
        # Each press once teleop shows the one before has taken effect, however late a loaded machine runs it.
        script = [(None, press(XINPUT.start)), ("recording episode 0", press(XINPUT.back)),  # one failure, kept
                  ("saved episode 0: failure", press(XINPUT.start)), ("recording episode 1", interrupt)]  # one dropped
        operator = Operator(fifo, store_path, script, transcript)
        operator.start()
        code, out, err = teleop(capsys, "--robot", "sim", "--task", "course", "--joystick", str(fifo),
                                "--size", "16x16", "--record", str(store_path), "--duration", "20")
    operator.hang_up.set()
    assert operator.error is None and code == 130, (operator.error, out, err)
    assert "interrupted: unfinished episode" in out and "not kept" in out
    store = EpisodeStore(store_path)
    assert [e.success for e in store.episodes] == [False]


def test_setpoint_stays_within_the_limits():
    config = load_example()  # joints +-55 deg, length up to 4.23 m
    setpoint = SetpointIntegrator(config, np.array([4.2, 0.9, 0, 0, 0, 0, 0]))
    for _ in range(30):
        action = setpoint.advance(RateAction(0.1, np.array([1.0, -1.0, 0, 0, 0, 0], np.float32)), STEP)
    assert action.base_length == pytest.approx(4.23)
    np.testing.assert_allclose(action.joint_angles[:2], np.radians([55, -55]), rtol=1e-6)


@pytest.mark.parametrize("argv, status, message", [
    (["--robot", "real", "--script", "expert"], 2, "--script drives a simulated robot: use --robot fullstack or sim"),
    (["--robot", "sim", "--port", "/dev/ttyACM0", "--script", "expert"], 2, "--port applies to --robot real only"),
    (["--robot", "sim", "--joystick", "/nonexistent/js0"], 1, "cannot open joystick /nonexistent/js0: No such file or "
                                                              "directory: is the F710's USB receiver plugged in"),
    (["--robot", "sim", "--script", "expert", "--config", "/nonexistent.yaml"], 1, "/nonexistent.yaml: cannot read"),
    (["--robot", "sim", "--script", "expert", "--episodes", "0"], 2, "argument --episodes: must be at least 1, got 0"),
])
def test_one_line_errors(capsys, argv, status, message):
    try:
        code, _, err = teleop(capsys, *argv)
    except SystemExit as exit_:  # argparse's own usage errors
        code, err = exit_.code, capsys.readouterr().err
    assert code == status
    assert err.startswith("panovine teleop: error: ") and message in err and err.count("\n") == 1


def test_real_robot_on_a_port_that_is_no_lead(capsys, tmp_path):
    fifo = tmp_path / "js0"
    os.mkfifo(fifo)
    code, _, err = teleop(capsys, "--robot", "real", "--port", str(tmp_path / "ttyACM9"), "--joystick", str(fifo))
    assert code == 1 and str(tmp_path / "ttyACM9") in err and err.count("\n") == 1


def test_help_mentions_every_robot(capsys):
    with pytest.raises(SystemExit):
        main(["teleop", "--help"])
    out = capsys.readouterr().out
    assert all(word in out for word in ("real", "fullstack", "sim", "--record", "--script", "START"))
