"""`HardwareRobot` against the natively compiled firmware (its built-in motor/encoder plant) behind a real
pty, the simulated AK80-9 serving on a python-can virtual bus, and the camera array (no webcams here: the
configured devices are missing, and a video file stands in for a camera where frames must show)."""

from __future__ import annotations

import dataclasses
import shutil
import time
import uuid

import can
import cv2
import numpy as np
import pytest

from host_bus_support import wait_until
from panovine.calibration import LookupTable
from panovine.host.ak80 import SimulatedAK80
from panovine.host.cameras import CameraArray
from panovine.host.config import CameraConfig, load_example
from panovine.host.robot import HardwareRobot, RobotError, spool_config_at_length
from panovine.robot import PositionAction, RateAction
from test_host_e2e import InProcessSim

pytestmark = pytest.mark.skipif(shutil.which("cmake") is None, reason="the native firmware build needs cmake")

START_LENGTH = 1.4  # m deployed at start: cameras 0 (s = 0.5) and 1 (s = 1.3) are out, camera 2 (1.43) not yet
HOST_TIMEOUT_S = 0.25  # the lead's default host_timeout_ms, on its (simulated) clock
PATIENT = dict(handshake_timeout=5.0, node_timeout=5.0)  # two loaded cores share the simulation


@pytest.fixture
def lead(tmp_path):
    sim = InProcessSim(tmp_path / "lead")
    yield sim
    sim.close()


@pytest.fixture
def config():
    """The example robot with its spool on a fresh virtual CAN channel, served by a simulated AK80-9. The
    spool's watchdog (tested in test_host_spool) gets a second: two loaded cores can starve this process."""
    base = load_example()
    channel = f"test-robot-{uuid.uuid4().hex[:8]}"
    spool = dataclasses.replace(base.spool, can=dataclasses.replace(base.spool.can, interface="virtual", channel=channel),
                                watchdog_timeout=1.0)
    bus = can.Bus(interface="virtual", channel=channel)
    motor = SimulatedAK80(motor_id=spool.motor_id, reply_id=spool.reply_id, limits=spool.limits).serve(bus)
    yield dataclasses.replace(base, spool=spool)
    motor.stop()
    bus.shutdown()


@pytest.fixture(scope="module")
def red_video(tmp_path_factory):
    path = tmp_path_factory.mktemp("camera") / "red.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 30, (32, 24))
    for _ in range(30):
        writer.write(np.dstack([np.zeros((24, 32), np.uint8)] * 2 + [np.full((24, 32), 255, np.uint8)]))
    writer.release()
    return str(path)


def motors_stopped(sim) -> bool:
    return all(out.stopped for _, _, out in sim.motor_outputs())


def test_spool_table_is_shifted_so_the_zeroed_odometer_reads_the_start_length():
    spool = load_example().spool  # 0..169.2 rad -> 0..4.23 m
    shifted = spool_config_at_length(spool, 1.0).odometer_to_length
    assert shifted(0.0) == pytest.approx(1.0)
    assert shifted(40.0) == pytest.approx(2.0)
    assert shifted.y == spool.odometer_to_length.y
    assert shifted(-100.0) == 0.0  # fully retracted stays the table's end
    with pytest.raises(RobotError, match=r"deployed length at start 5 m is outside the spool's length table \(0..4.23 m\)"):
        spool_config_at_length(spool, 5.0)
    assert isinstance(shifted, LookupTable)


def test_observation_status_and_black_frames_for_hidden_and_dead_cameras(lead, config, red_video):
    cameras = CameraArray([CameraConfig(0, "base", red_video), CameraConfig(5, "pair1_cam5", red_video)],
                          image_size=(24, 32), backend=cv2.CAP_FFMPEG, stale_after=10)
    with HardwareRobot.open(config, lead.path, frames=cameras, deployed_length=START_LENGTH, **PATIENT) as robot:
        wait_until(lambda: cameras.read().alive[[0, 5]].all(), 5, "the video cameras")
        obs = robot.observe()
        assert obs.frames.shape == (19, 24, 32, 3)
        assert obs.camera_revealed.tolist() == [True, True] + [False] * 17
        assert obs.frames[0, ..., 0].mean() > 240  # camera 0 is out and delivers
        assert not obs.frames[1].any()  # out, but not configured: dead, black
        assert not obs.frames[5].any()  # delivers, but still inside the tube: black
        assert obs.proprio.base_length == pytest.approx(START_LENGTH, abs=1e-3)
        assert obs.proprio.encoder_ticks.shape == (12,) and np.abs(obs.proprio.joint_angles).max() < np.radians(1)
        unread = robot.observe(frames=False)  # proprioception only: every frame black
        assert unread.frames.shape == obs.frames.shape and not unread.frames.any()
        assert unread.proprio.base_length == pytest.approx(START_LENGTH, abs=1e-3)
        np.testing.assert_allclose(np.linalg.norm(obs.proprio.imu_quat, axis=1), 1.0, atol=1e-3)
        assert robot.now() == pytest.approx(time.monotonic(), abs=0.1) and obs.t <= robot.now()
        status = robot.status()
        assert status.ok and not status.estopped, status.messages
        assert "camera 1 (cam01) dead: not in the robot config" in status.messages
        assert status.pressure_kpa == pytest.approx(0.0, abs=0.5)  # the regulator's monitor reads 0 V


def test_position_action_reaches_joint_targets_through_the_tables_and_grows_by_the_p_law(lead, config):
    with HardwareRobot.open(config, lead.path, deployed_length=START_LENGTH, **PATIENT) as robot:
        target = np.radians([0, 0, 10, 0, -20, 0])
        robot.command(PositionAction(base_length=START_LENGTH + 0.12, joint_angles=target))
        wait_until(lambda: np.abs(robot.observe().proprio.joint_angles - target).max() < np.radians(0.1), 10,
                   "the joint targets")
        wait_until(lambda: abs(robot.observe().proprio.base_length - (START_LENGTH + 0.12)) <= robot.length_deadband + 1e-3,
                   10, "the base length target")
        # the local units track the tick targets the tables give, both motors of each joint
        ticks = [lead.call(lambda sim, u=u: sim.node_info(u).encoder_ticks) for u in (3, 5)]
        table = config.joints[2].encoder_to_angle
        assert ticks[0][0] == pytest.approx(table.inverse(np.radians(10)), abs=30)
        assert ticks[0][1] == pytest.approx(-table.inverse(np.radians(10)), abs=30)
        assert ticks[1][0] == pytest.approx(table.inverse(np.radians(-20)), abs=30)
        robot.set_pressure(50.0)
        assert "pressure 50.0 kPa limited to 35.0 kPa" in robot.status().messages


def test_growth_is_limited_to_the_configured_speed(lead, config):
    with HardwareRobot.open(config, lead.path, deployed_length=START_LENGTH, **PATIENT) as robot:
        t = robot.now()
        robot.command(PositionAction(base_length=START_LENGTH + 1.0, joint_angles=np.zeros(6)))
        robot.wait_until(t + 1.0)
        grown = robot.observe().proprio.base_length - START_LENGTH
        assert 0.05 < grown <= config.growth.max_speed * 1.0 + 0.01


def test_a_rate_command_without_a_successor_times_out_into_holding(lead, config):
    with HardwareRobot.open(config, lead.path, deployed_length=START_LENGTH, rate_timeout=0.3, **PATIENT) as robot:
        robot.command(RateAction(growth_velocity=0.08))
        wait_until(lambda: "no rate command for 0.3 s: holding" in robot.status().messages, 5, "the rate timeout")
        # the spool decelerates (its simulation runs on the wall clock, late on a loaded machine)
        wait_until(lambda: abs(robot.spool.state().velocity) < 0.05, 5, "the spool at rest")
        held = robot.observe().proprio.base_length
        assert held > START_LENGTH + 0.01
        # and stays there over the next fresh replies of the motor
        replies = {robot.spool.state().received_at}
        wait_until(lambda: (replies.add(robot.spool.state().received_at), len(replies) > 20)[1], 5, "20 spool replies")
        assert robot.observe().proprio.base_length == pytest.approx(held, abs=0.002)


def test_estop_latches_in_the_lead_blocks_commands_and_clears(lead, config):
    with HardwareRobot.open(config, lead.path, deployed_length=START_LENGTH, **PATIENT) as robot:
        robot.command(PositionAction(START_LENGTH, np.radians([30, 0, 0, 0, 0, 0])))
        robot.estop()
        wait_until(lambda: robot.status().estopped, 5, "the lead's e-stop flag")
        assert not robot.status().ok
        wait_until(lambda: lead.call(motors_stopped), 5, "every motor stopped")
        with pytest.raises(RobotError, match="e-stopped: call clear_estop"):
            robot.command(RateAction(0.0))
        robot.clear_estop()
        wait_until(lambda: not robot.status().estopped, 5, "the e-stop cleared")
        robot.command(PositionAction(START_LENGTH, np.radians([5, 0, 0, 0, 0, 0])))
        wait_until(lambda: abs(robot.observe().proprio.joint_angles[0] - np.radians(5)) < np.radians(0.2), 10,
                   "motion after clearing")


def test_open_refuses_a_latched_estop_unless_asked_to_clear_it(lead, config):
    with HardwareRobot.open(config, lead.path, **PATIENT) as robot:
        robot.estop()
    with pytest.raises(RobotError, match="e-stop latched .* --clear-estop"):
        HardwareRobot.open(config, lead.path, **PATIENT)
    with HardwareRobot.open(config, lead.path, clear_estop=True, **PATIENT) as robot:
        wait_until(lambda: not robot.status().estopped, 5, "the cleared e-stop")


def test_open_names_the_nodes_that_do_not_answer(lead, config):
    lead.call(lambda sim: sim.set_power(3, False))
    with pytest.raises(RobotError, match=r"local node\(s\) 3 on .* did not answer within 1 s"):
        HardwareRobot.open(config, lead.path, handshake_timeout=5.0, node_timeout=1.0)


def test_leaving_the_block_brakes_every_motor_and_releases_the_spool(lead, config):
    with HardwareRobot.open(config, lead.path, deployed_length=START_LENGTH, **PATIENT) as robot:
        robot.command(PositionAction(START_LENGTH + 0.5, np.radians([40, -40, 40, -40, 40, -40])))
        wait_until(lambda: not lead.call(motors_stopped), 5, "the motors driving")
        spool = robot.spool
    left_at = lead.call(lambda sim: sim.now)
    stopped_at = wait_until(lambda: lead.call(lambda sim: motors_stopped(sim) and sim.now), 5, "every motor stopped")
    assert stopped_at - left_at < HOST_TIMEOUT_S  # the exit braked them; the lead's host watchdog did not have to
    assert not spool.watchdog_tripped
    with pytest.raises(Exception, match="not in motor mode"):
        spool.set_growth_velocity(0.01)


def test_status_names_a_node_that_drops_out(lead, config):
    with HardwareRobot.open(config, lead.path, deployed_length=START_LENGTH, **PATIENT) as robot:
        lead.call(lambda sim: sim.set_power(3, False))
        wait_until(lambda: "node 3 does not answer" in robot.status().messages, 5, "node 3 missing in the status")
        assert not robot.status().ok
        lead.call(lambda sim: sim.set_power(3, True))
        wait_until(lambda: robot.status().ok, 10, "node 3 back")
