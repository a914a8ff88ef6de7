"""The full-stack simulated robot: `HardwareRobot` over the native firmware behind a real pty and the AK80
on a python-can virtual bus, all driven by the simulator's physics in real time.

Each robot here runs a few seconds of wall-clock time (the world is paced to real time)."""

from __future__ import annotations

import os
import shutil
from dataclasses import dataclass

import numpy as np
import pytest

from panovine.robot import Observation, PositionAction, RateAction
from panovine.sim.expert import ScriptedExpert

pytestmark = pytest.mark.skipif(shutil.which("cmake") is None, reason="the native firmware build needs cmake")

DT = 1 / 15
# Encoder ticks are 0.0015 deg in the authors' table. A snapshot's reading lags the encoders at the
# snapshot's own time by a bus cycle and the encoder filter's time constant, a few ms of simulated time:
# at the joints' top speed (about 40 deg/s) some 0.1 deg. Compared at that time, not at the host's, the
# check does not depend on how late a loaded machine reads the pty.
FOLLOW_TOLERANCE = np.radians(0.4)
SETTLED_TOLERANCE = np.radians(0.05)


@dataclass(frozen=True)
class Step:
    obs: Observation
    encoders: np.ndarray  # the joint angles the simulated encoders read when the step was recorded
    odometer: float  # the physics' odometer length then
    sim_time: float  # the firmware's simulated time then
    reading_time: float | None  # simulated time of the bus snapshot obs was read from (None: not found)


def run_for(robot, seconds: float, action) -> list[Step]:
    """Command `action` (or `action(obs)`) at 15 Hz for `seconds`; returns each step's observation with
    what the simulation held at that moment."""
    seen = []
    robot.bus.drain_snapshots()
    received = []  # every snapshot since, to find the one each observation was read from
    t = robot.now()
    for _ in range(round(seconds / DT)):
        obs = robot.observe()
        with robot.paused():
            firmware = robot.world.firmware
            received += robot.bus.drain_snapshots()
            used = next((s for s in reversed(received) if np.array_equal(robot.joints.encoder_vector(s.ticks()), obs.proprio.encoder_ticks)), None)
            reading_time = None if used is None else used.lead_time - (firmware.lead_clock - firmware.now)
            seen.append(Step(obs, robot.world.encoder_angles.copy(), robot.physics.odometer_length, firmware.now, reading_time))
        robot.command(action(obs) if callable(action) else action)
        t += DT
        robot.wait_until(t)
    return seen


def follow_errors(seen: list[Step], joint: int) -> np.ndarray:
    """How far each observed angle is from what the encoders read at its snapshot's time."""
    times = np.array([s.sim_time for s in seen])
    angles = np.array([s.encoders[joint] for s in seen])
    timed = [s for s in seen if s.reading_time is not None and s.reading_time >= times[0]]
    assert len(timed) >= 0.8 * len(seen)
    return np.array([abs(s.obs.proprio.joint_angles[joint] - np.interp(s.reading_time, times, angles)) for s in timed])


def test_position_commands_grow_the_body_and_bend_a_joint_through_the_firmware():
    from panovine.app.fullstack import FullStackRobot

    with FullStackRobot(task="course", seed=1, render=False) as robot:
        assert os.path.realpath(robot.bus.port).startswith("/dev/pts/")  # pyserial on the pty
        assert robot.spool.config.can.interface == "virtual"
        first = robot.observe()
        assert first.t == 0.0 and robot.now() == 0.0  # the world stands still until the first command
        with robot.paused():
            assert first.proprio.base_length == pytest.approx(robot.physics.odometer_length, abs=1e-3)
        target = np.zeros(6)
        target[0] = np.radians(15)
        goal = PositionAction(base_length=first.proprio.base_length + 0.15, joint_angles=target)
        seen = run_for(robot, 4.0, goal)
        last, odometer = seen[-1].obs, seen[-1].odometer
        with robot.paused():
            q = robot.physics.q.copy()
        # the joint: the observation follows the simulated encoders all along, and ends near the target
        errors = follow_errors(seen, 0)
        assert errors.max() < FOLLOW_TOLERANCE
        assert abs(last.proprio.joint_angles[0] - q[0]) < SETTLED_TOLERANCE
        assert abs(q[0] - target[0]) < np.radians(3)  # backlash and the loop's dead band
        assert np.abs(q[1:]).max() < np.radians(1)  # the other joints held still
        # growth: the spool paid out through the P-law; the odometer the host reads is the physics' payout
        assert last.proprio.base_length - first.proprio.base_length > 0.12
        assert last.proprio.base_length == pytest.approx(odometer, abs=0.005)
        assert last.t == pytest.approx(4.0, abs=DT)
        status = robot.status()
        assert status.ok, status.messages
        assert status.pressure_kpa == pytest.approx(robot.physics.pressure_kpa, abs=0.5)
        # IMUs: each unit's quaternion went through the firmware and the bus (Q14) and is a rotation
        norms = np.linalg.norm(last.proprio.imu_quat, axis=1)
        np.testing.assert_allclose(norms, 1.0, atol=0.01)
    assert robot.motors_stopped_at_close  # joints braked, the spool out of motor mode


def test_stop_holds_growth_and_joints_and_pressure_follows_the_regulator():
    from panovine.app.fullstack import FullStackRobot

    with FullStackRobot(task="course", seed=2, render=False) as robot:
        run_for(robot, 1.0, RateAction(growth_velocity=0.08))
        robot.stop()
        robot.set_pressure(26.0)
        t = robot.now()
        robot.wait_until(t + 0.5)  # the spool decelerates, the joints' motors settle
        before = robot.observe()
        robot.wait_until(t + 2.0)
        after = robot.observe()
        assert abs(after.proprio.base_length - before.proprio.base_length) < 0.003
        np.testing.assert_allclose(after.proprio.joint_angles, before.proprio.joint_angles, atol=np.radians(0.2))
        with robot.paused():
            assert robot.physics.pressure_kpa == pytest.approx(26.0, abs=1.0)  # the lead's regulator output
        assert robot.status().pressure_kpa == pytest.approx(26.0, abs=1.0)  # and its monitor input
        assert robot.world.spool_motor.in_motor_mode
    assert robot.motors_stopped_at_close and not robot.world.spool_motor.in_motor_mode


def test_scripted_expert_drives_the_full_stack_robot():
    from panovine.app.fullstack import FullStackRobot

    with FullStackRobot(task="course", seed=3, render=False) as robot:
        with robot.paused():
            expert = ScriptedExpert(robot)
            start = robot.physics.length

        def act(_obs):
            with robot.paused():
                return expert.act()

        run_for(robot, 2.0, act)
        with robot.paused():
            assert robot.physics.length - start > 0.08  # it grew at the expert's pace
        assert robot.status().ok, robot.status().messages


def test_rate_commands_move_a_joint_the_way_they_ask():
    from panovine.app.fullstack import FullStackRobot

    rates = np.zeros(6, np.float32)
    rates[0] = np.radians(10)
    with FullStackRobot(task="course", seed=4, render=False) as robot:
        seen = run_for(robot, 1.5, RateAction(growth_velocity=0.0, joint_rates=rates))
    assert seen[-1].encoders[0] > np.radians(5)


def test_frames_come_from_the_renderer_and_hidden_cameras_are_black():
    from panovine.app.fullstack import FullStackRobot

    with FullStackRobot(task="course", seed=1, image_size=(32, 32)) as robot:
        obs = robot.observe()
        assert obs.frames.shape == (19, 32, 32, 3)
        assert robot.camera_names[0] == "base"  # the robot config's names
        assert obs.camera_revealed.any() and not obs.camera_revealed.all()
        assert obs.frames[obs.camera_revealed].any()
        assert not obs.frames[~obs.camera_revealed].any()
