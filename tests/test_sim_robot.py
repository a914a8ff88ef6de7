"""SimRobot behind the Robot interface: observations, commands (position and teleop rates), virtual
time, status, and the camera poses it renders from."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from panovine.robot import NUM_CAMERAS, NUM_ENCODERS, NUM_JOINTS, PositionAction, RateAction, Robot
from panovine.sim.robot import SimRobot
from panovine.sim.views import camera_poses

SIZE = (24, 32)


@pytest.fixture(scope="module")
def grown():
    """A course robot grown out to 2.3 m with joint 0 turned right, rendered with the numpy path."""
    robot = SimRobot("course", seed=3, image_size=SIZE, render_backend="numpy")
    robot.command(RateAction(growth_velocity=0.08))
    robot.wait_until(12.0)
    robot.command(PositionAction(robot.physics.odometer_length, np.deg2rad([-40, 0, 0, 0, 0, 0])))
    robot.wait_until(15.0)
    yield robot
    robot.close()


def test_simrobot_is_a_robot_and_names_its_cameras():
    robot = SimRobot("reach", seed=0, render=False)
    assert isinstance(robot, Robot)
    assert robot.camera_names == tuple(f"cam{i:02d}" for i in range(NUM_CAMERAS))
    assert robot.image_size == (96, 96)


def test_observation_shapes_and_hidden_cameras_are_black(grown):
    obs = grown.observe()
    assert obs.t == pytest.approx(15.0)
    assert obs.frames.shape == (NUM_CAMERAS, *SIZE, 3) and obs.frames.dtype == np.uint8
    revealed = grown.model.revealed_cameras(grown.physics.length)
    assert np.array_equal(obs.camera_revealed, revealed) and 2 < revealed.sum() < NUM_CAMERAS
    assert not obs.frames[~revealed].any()
    assert all(frame.any() for frame in obs.frames[revealed])
    p = obs.proprio
    assert p.joint_angles.shape == (NUM_JOINTS,) and p.encoder_ticks.shape == (NUM_ENCODERS,)
    assert p.encoder_ticks.dtype == np.int32 and p.imu_quat.shape == (6, 4)
    assert np.allclose(np.linalg.norm(p.imu_quat, axis=1), 1.0, atol=1e-5)
    assert np.allclose(p.joint_angles, grown.physics.q, atol=np.deg2rad(0.5))  # encoder noise only
    assert p.base_length == pytest.approx(grown.physics.odometer_length, abs=0.01)


def test_imu_of_a_unit_past_a_turned_joint_turns_with_it(grown):
    w, x, y, z = grown.observe().proprio.imu_quat[1]  # unit 1 sits past joint 0
    yaw = np.rad2deg(2 * np.arctan2(z, w)) if abs(x) + abs(y) < 0.05 else None
    assert yaw == pytest.approx(np.rad2deg(grown.physics.q[0]) + np.rad2deg(grown.params.base_heading), abs=1.5)


def test_camera_brightness_is_applied_per_camera(grown):
    plain = dataclasses.replace(grown.params, camera_brightness=np.ones(NUM_CAMERAS))
    dim = dataclasses.replace(grown.params, camera_brightness=np.full(NUM_CAMERAS, 0.5))
    grown.params = plain
    bright_frames = grown.render().astype(float)
    grown.params = dim
    dim_frames = grown.render().astype(float)
    lit = bright_frames > 20
    assert np.allclose(dim_frames[lit], np.floor(bright_frames[lit] * 0.5), atol=1.0)


def test_camera_poses_follow_the_mounts(grown):
    poses, revealed = camera_poses(grown.physics, grown.model)
    rotation = poses[:, :3, :3]
    assert np.allclose(np.einsum("nji,njk->nik", rotation, rotation), np.eye(3), atol=1e-9)
    assert np.allclose(np.linalg.det(rotation), 1.0)
    for i in np.nonzero(revealed)[0]:
        mount = grown.model.cameras[i]
        center, frame = grown.physics.point_at(mount.s)
        forward, down = rotation[i][:, 2], rotation[i][:, 1]
        sign = 1.0 if mount.facing == "distal" else -1.0
        # 60 degrees off the body axis, towards the tip or the base
        assert np.rad2deg(np.arccos(sign * forward @ frame[:, 0])) == pytest.approx(60.0, abs=1e-6)
        assert np.linalg.norm(poses[i, :3, 3] - center) == pytest.approx(grown.model.body_radius + mount.offset)
        assert down @ frame[:, 2] < 0  # image "down" is the body's down: side cameras see a level horizon


def test_teleop_rates_grow_and_bend_and_stop_holds():
    robot = SimRobot("reach", seed=2, render=False, nominal=True)
    start = robot.physics.length
    robot.command(RateAction(growth_velocity=0.05, joint_rates=np.array([0.2, 0, 0, 0, 0, 0])))
    robot.wait_until(2.0)
    assert robot.now() == pytest.approx(2.0)
    assert robot.physics.length - start == pytest.approx(0.1, abs=0.015)
    assert robot.physics.q[0] > 0.2
    robot.stop()
    length, q = robot.physics.length, robot.physics.q.copy()
    robot.wait_until(4.0)
    assert robot.physics.length == pytest.approx(length, abs=0.01)
    assert np.allclose(robot.physics.q, q, atol=np.deg2rad(1.0))


def test_low_pressure_stops_growth_and_status_reports_it():
    robot = SimRobot("reach", seed=2, render=False)
    robot.set_pressure(2.0)
    start = robot.physics.length
    robot.command(RateAction(growth_velocity=0.05))
    robot.wait_until(2.0)
    assert robot.physics.length == pytest.approx(start)
    status = robot.status()
    assert status.ok and status.pressure_kpa == 2.0
    assert any("buckled" in m for m in status.messages)  # fed material piles up at the base


def test_task_status_latches_the_first_verdict():
    robot = SimRobot("reach", seed=2, render=False)
    robot.command(RateAction(growth_velocity=0.1))  # straight on: misses a target off to the side
    while not robot.task_status().done:
        robot.wait_until(robot.now() + 1.0)
    status = robot.task_status()
    assert status.done and not status.success and status.failure in ("missed", "stuck")
    robot.wait_until(robot.now() + 5.0)
    assert robot.task_status() == status


def test_commands_must_be_actions():
    with SimRobot("reach", seed=0, render=False) as robot:
        with pytest.raises(TypeError, match="PositionAction or RateAction"):
            robot.command(np.zeros(7))
    assert not robot.status().ok  # closed by the with block
