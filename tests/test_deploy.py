"""`panovine deploy`: a tiny checkpoint (trained here on a synthetic store) runs on the in-process and
the full-stack simulated robot; Ctrl-C e-stops the full-stack robot's lead; the one-line errors."""

from __future__ import annotations

import json
import shutil

import pytest

from panovine.app.cli import main
from panovine.policy.config import load_config
from panovine.app.deploy_cli import DeployReport, deploy
from panovine.policy.evaluation import PolicyController
from panovine.policy.runner import PolicyRunner
from panovine.policy.synthetic import write_synthetic_store
from panovine.policy.training import train
from panovine.robot import PositionAction
from panovine.sim.scenes import write_scene_with_time_limit
from policy_support import TINY_MODEL, TINY_TRAINING

TINY = [*TINY_MODEL, *TINY_TRAINING, "data.val_fraction=0", "train.epochs=1"]
needs_cmake = pytest.mark.skipif(shutil.which("cmake") is None, reason="the native firmware build needs cmake")


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    root = tmp_path_factory.mktemp("deploy")
    store = write_synthetic_store(root / "demo.zarr", episodes=2, frames=24, image_size=(16, 16))
    return str(train(load_config("sim-small", [*TINY, f"data.store={store}"]), root / "tiny", progress=False).checkpoint)


@pytest.fixture(scope="module")
def short_course(tmp_path_factory):
    return str(write_scene_with_time_limit("course", 2, tmp_path_factory.mktemp("scene")))


def run_deploy(capsys, *argv: str) -> tuple[int, dict | str, str]:
    code = main(["deploy", *argv])
    out, err = capsys.readouterr()
    return code, (json.loads(out) if "--json" in argv and code in (0, 130) else out), err


def test_deploy_on_the_simulated_robot_until_the_task_ends(capsys, checkpoint, short_course):
    code, report, err = run_deploy(capsys, "--checkpoint", checkpoint, "--robot", "sim", "--task", short_course, "--json")
    assert code == 0, err
    assert report["verdict"] == "timeout" and report["duration_s"] == pytest.approx(2.0, abs=0.1)
    assert 29 <= report["steps"] <= 31  # 15 Hz
    assert report["policy_ticks"] == pytest.approx(report["steps"] / 3, abs=1)  # 5 Hz
    assert report["predictions"] == pytest.approx(report["policy_ticks"] / 8, abs=1)  # the whole 8-step chunk
    assert report["overruns"] == 0  # virtual time waits for the policy
    assert 0 < report["latency_ms_mean"] <= report["latency_ms_p95"] <= report["latency_ms_max"]
    # a step's work includes the inference that happened in it
    assert report["latency_ms_max"] <= report["step_ms_max"] and 0 < report["step_ms_p95"] <= report["step_ms_max"]


@needs_cmake
def test_deploy_on_the_full_stack_robot_for_a_duration(capsys, checkpoint, short_course):
    code, report, err = run_deploy(capsys, "--checkpoint", checkpoint, "--robot", "fullstack", "--task", short_course,
                                   "--duration", "1.2", "--execute-steps", "2", "--json")
    assert code == 0, err
    # Real time: the loop ends at the first step due after 1.2 s, later by however late that step ran.
    assert 1.2 <= report["duration_s"] < 2.2 and report["steps"] <= 18
    assert report["verdict"] == "running" and report["predictions"] >= 1


def test_the_report_reads_as_one_line():
    report = DeployReport("fullstack", steps=18, policy_ticks=6, predictions=3, overruns=1, duration_s=1.234, verdict="running")
    report.measure([10.0, 20.0, 30.0])
    assert report.text() == ("deploy on fullstack: 1.2 s, 18 steps, 6 policy ticks, 3 predictions, "
                             "inference 20.0 ms mean, 29.0 ms p95, 30.0 ms max, 1 overruns; task: running")


@needs_cmake
def test_ctrl_c_estops_the_full_stack_robot(checkpoint, short_course):
    from panovine.app.fullstack import FullStackRobot

    class InterruptedRobot(FullStackRobot):
        """Ctrl-C arrives while the loop waits for its 6th control step."""

        waits = 0

        def wait_until(self, t: float) -> None:
            self.waits += 1
            if self.waits == 6:
                raise KeyboardInterrupt
            super().wait_until(t)

    runner = PolicyRunner.from_checkpoint(checkpoint)
    report = DeployReport(robot="fullstack")
    with InterruptedRobot(task=short_course, seed=0, image_size=(16, 16)) as robot:
        deploy(robot, PolicyController(runner), runner.info.control_hz, None, report, progress=False)
        assert report.estopped and report.steps == 6
        t = robot.now()
        robot.world.wait_until(t + 0.2)  # a few bus cycles for the lead's flag to come back
        assert robot.status().estopped  # latched in the lead's firmware
        with pytest.raises(Exception, match="e-stopped"):
            robot.command(PositionAction.from_vector(robot.observe().proprio.vector()))
    assert robot.motors_stopped_at_close


@pytest.mark.parametrize("argv, message", [
    (["--robot", "real"], "--duration is required on the real robot"),
    (["--robot", "sim", "--duration", "-1"], "argument --duration: must be positive, got -1"),
    (["--robot", "sim", "--can", "can1"], "--can applies to --robot real only"),
])
def test_one_line_usage_errors(capsys, checkpoint, argv, message):
    try:
        code, _, err = run_deploy(capsys, "--checkpoint", checkpoint, *argv)
    except SystemExit as exit_:  # argparse's own
        code, err = exit_.code, capsys.readouterr().err
    assert code == 2 and err.startswith("panovine deploy: error: ") and message in err and err.count("\n") == 1


def test_a_directory_that_is_no_checkpoint_is_one_line(capsys, tmp_path):
    code, _, err = run_deploy(capsys, "--checkpoint", str(tmp_path), "--robot", "sim")
    assert code == 1 and f"{tmp_path}: not a checkpoint directory" in err
