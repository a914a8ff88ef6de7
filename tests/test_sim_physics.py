"""Vine physics: length bookkeeping, joints, contact, droop over gaps, pushed and knocked-over objects.

Each test builds a small world directly (a VinePhysics over a few shapes) with the nominal robot
(mid-range parameters, no noise), so effects can be checked exactly."""

from __future__ import annotations

import numpy as np
import pytest

from panovine.robot_model import RobotModel
from panovine.sim.geometry import Shape, ShapeSet, rotation_from_euler_deg
from panovine.sim.objects import FreeObject
from panovine.sim.physics import EpisodeParams, PhysicsConfig, VinePhysics

MODEL = RobotModel.load()
CONFIG = PhysicsConfig.load()
R = MODEL.body_radius
DT = 1.0 / CONFIG.physics_hz
TOLERANCE = 0.0035  # the contact slop, plus rounding


def box(center, half, rpy=(0, 0, 0)) -> Shape:
    return Shape("box", rotation_from_euler_deg(*rpy), np.asarray(center, float), np.asarray(half, float))


FLOOR = box([0, 0, -0.05], [10, 10, 0.05])


def world(shapes=(), objects=(), length=1.3, base=(0.0, 0.0, R), heading=0.0, params=None) -> VinePhysics:
    params = params or EpisodeParams.nominal(CONFIG.randomization, len(MODEL.joints), len(MODEL.cameras))
    return VinePhysics(MODEL, CONFIG, ShapeSet([FLOOR, *shapes]), list(objects), np.array(base, float), heading,
                       length, params, np.random.default_rng(0))


def run(physics: VinePhysics, seconds: float) -> None:
    for _ in range(int(round(seconds / DT))):
        physics.step(DT)


def max_penetration(physics: VinePhysics) -> float:
    points = physics.centerline()
    distance, _, _ = physics.static.distance(points)
    return float(max(0.0, (R - distance).max()))


def heading_deg(v) -> float:
    return float(np.rad2deg(np.arctan2(v[1], v[0])))


def test_growth_follows_half_the_payout_and_the_odometer_reads_payout_over_two():
    p = world()
    start_tip, start_length, start_payout = p.tip().copy(), p.length, p.payout
    p.command_rates(0.05, np.zeros(6))  # m/s of deployed length: the spool pays out twice that
    run(p, 4.0)
    grown = p.length - start_length
    assert grown == pytest.approx(0.05 * 4.0, abs=0.012)  # less the spool's lag at the start
    assert p.payout - start_payout == pytest.approx(2 * grown, abs=0.002)
    assert p.odometer_length == pytest.approx(p.length + p.slack, abs=0.005)
    assert p.tip()[0] - start_tip[0] == pytest.approx(grown, abs=0.005)
    # nodes are laid down every node spacing of material, along the ground
    steps = np.linalg.norm(np.diff(p.pos[: p.count], axis=0), axis=1)
    assert np.allclose(steps, CONFIG.node_spacing, atol=1e-6) and np.allclose(p.pos[: p.count, 2], R)
    assert p.slack == 0.0 and p.buckles == 0


def test_position_mode_reaches_the_commanded_length():
    p = world()
    p.command_position(1.4, np.zeros(6))
    run(p, 6.0)
    assert p.odometer_length == pytest.approx(1.4, abs=0.002)
    assert p.length == pytest.approx(1.4, abs=0.005) and p.buckles == 0
    p.command_position(1.2, np.zeros(6))  # a lower target retracts
    run(p, 6.0)
    assert p.length == pytest.approx(1.2, abs=0.005)


def test_feeding_faster_than_the_tip_can_grow_buckles_the_base():
    p = world()
    p.command_rates(0.3, np.zeros(6))  # far beyond the tip's speed limit
    run(p, 3.0)
    assert p.buckles > 0 and p.slack > 0.05
    assert p.length < p.odometer_length - 0.05  # the deployed length falls short of what the odometer says


def test_tip_speed_drops_with_length_curvature_and_pressure():
    short, long = world(length=1.0), world(length=4.0)
    assert long.tip_speed_limit() < short.tip_speed_limit()
    bent = world(length=3.0)
    straight = world(length=3.0)
    bent.command_position(bent.odometer_length, np.deg2rad([40, 0, -40, 0, 40, 0]))
    run(bent, 4.0)
    assert bent.tip_speed_limit() < straight.tip_speed_limit()
    weak = world()
    weak.pressure_kpa = CONFIG.min_pressure_kpa - 1
    assert weak.tip_speed_limit() == 0.0
    start = weak.length
    weak.command_rates(0.05, np.zeros(6))
    run(weak, 1.0)
    assert weak.length == pytest.approx(start)


def test_a_head_on_wall_stalls_the_tip_and_buckles_the_base():
    wall = box([1.6, 0, 0.3], [0.025, 1.0, 0.3])
    p = world([wall])
    p.command_rates(0.06, np.zeros(6))
    run(p, 6.0)
    assert p.tip()[0] == pytest.approx(1.575 - R, abs=TOLERANCE)  # stopped at the wall's face
    assert p.stalled and p.stall_time > 1.0
    assert p.buckles >= 1 and p.slack > 0.05
    assert max_penetration(p) <= TOLERANCE


def test_an_oblique_wall_turns_the_tip_along_it():
    wall = box([1.8, 0, 0.3], [0.025, 1.5, 0.3], rpy=(0, 0, -50))  # 40 deg off head-on
    p = world([wall])
    p.command_rates(0.08, np.zeros(6))
    run(p, 10.0)
    assert not p.stalled
    wall_direction = rotation_from_euler_deg(0, 0, -50)[:, 1]  # the wall's long axis
    assert abs(p.tip_heading() @ wall_direction) == pytest.approx(1.0, abs=0.02)
    assert max_penetration(p) <= TOLERANCE


def test_retracting_inverts_the_tip_and_hides_cameras_again():
    p = world(length=1.5)
    assert MODEL.revealed_cameras(p.length)[1]
    p.command_rates(-0.06, np.zeros(6))
    run(p, 5.0)
    assert p.length < 1.25 and not MODEL.revealed_cameras(p.length)[1]
    assert p.count == int(np.floor(p.length / CONFIG.node_spacing + 1e-9)) + 1


def test_a_yaw_joint_swings_everything_distal_and_nothing_proximal():
    p = world(length=2.0)
    before = p.pos[: p.count].copy()
    k = p.joint_node[0]
    p.command_position(p.odometer_length, np.deg2rad([30, 0, 0, 0, 0, 0]))
    run(p, 4.0)
    assert np.rad2deg(p.q[0]) == pytest.approx(30, abs=1.0)
    assert np.allclose(p.pos[: k + 1], before[: k + 1])  # proximal part untouched
    assert heading_deg(p.tip_heading()) == pytest.approx(np.rad2deg(p.q[0]), abs=0.2)  # + yaw turns left
    pivot = p.pos[k]
    assert np.linalg.norm(p.tip() - pivot) == pytest.approx(2.0 - MODEL.joints[0].s, abs=1e-6)  # rigid swing
    assert p.tip()[1] > 0.4


def test_a_pitch_joint_lifts_the_distal_body():
    p = world(length=1.4)
    p.command_position(p.odometer_length, np.deg2rad([0, 20, 0, 0, 0, 0]))
    run(p, 3.0)
    assert np.rad2deg(p.q[1]) == pytest.approx(20, abs=1.0)
    lifted = (1.4 - MODEL.joints[1].s) * np.sin(p.q[1])
    assert p.tip()[2] == pytest.approx(R + lifted, abs=0.01)


def test_joint_limits_hold():
    p = world(length=2.0)
    p.command_rates(0.0, np.array([1.0, 0, 0, 0, 0, 0]))
    run(p, 4.0)
    assert p.q[0] == pytest.approx(MODEL.joints[0].limit, abs=1e-9)


def test_backlash_is_a_dead_band_on_reversal():
    p = world(length=2.0)
    p.command_rates(0.0, np.array([0.3, 0, 0, 0, 0, 0]))
    run(p, 1.0)
    p.command_rates(0.0, np.array([-0.3, 0, 0, 0, 0, 0]))
    history = []
    for _ in range(90):
        p.step(DT)
        history.append((p.motor[0], p.q[0]))
    motor, q = np.array(history).T
    # The joint stops where the motor turned round and waits while the motor crosses the play
    # (twice the half band) before it follows back.
    turned = int(np.argmax(motor))
    leaves = turned + int(np.nonzero(q[turned:] < q.max() - 1e-9)[0][0])
    assert motor[turned] - motor[leaves] == pytest.approx(2 * p.params.backlash[0], abs=0.006)
    assert np.all(q[turned:leaves] == q.max())
    assert q[-1] < q.max() - 0.05


def test_motor_speed_lags_like_a_first_order_system():
    p = world(length=2.0)
    p.command_rates(0.0, np.array([0.4, 0, 0, 0, 0, 0]))
    lag = p.params.lag[0]
    run(p, lag)
    assert p.motor_speed[0] / 0.4 == pytest.approx(1 - np.exp(-1), abs=0.05)


def test_encoders_report_the_joint_angle_through_the_calibration_table():
    p = world(length=2.0)
    p.command_position(p.odometer_length, np.deg2rad([-25, 12, 0, 0, 0, 0]))
    run(p, 3.0)
    ticks = p.encoder_ticks().reshape(6, 2)
    q_deg = np.rad2deg(p.q)
    assert q_deg[0] == pytest.approx(-25, abs=1.5) and q_deg[1] == pytest.approx(12, abs=1.5)  # the joints moved
    # The authors' table, written out (BRIEF.md): 19972 ticks <-> -30 deg, linear in between, angle falling as
    # ticks rise; the second encoder of each joint reads the negative of the first.
    expected = np.rint(-q_deg[:2] / 30 * 19972)
    np.testing.assert_allclose(ticks[:2, 0], expected, atol=1)
    np.testing.assert_array_equal(ticks[:, 1], -ticks[:, 0])
    np.testing.assert_array_equal(ticks[2:], 0)  # joints left straight read zero
    # and the robot's reading back of those ticks recovers the angles to a tick
    np.testing.assert_allclose(MODEL.calibration.joint_angles(ticks.reshape(-1)), p.q, atol=np.deg2rad(30 / 19972))


def test_a_joint_swinging_the_body_into_a_wall_is_blocked_and_winds_up():
    wall = box([1.5, 0.3, 0.3], [1.0, 0.025, 0.3])  # runs alongside the body, 0.3 m to its left
    p = world([wall], length=2.0)
    p.command_position(p.odometer_length, np.deg2rad([40, 0, 0, 0, 0, 0]))
    run(p, 4.0)
    assert np.rad2deg(p.q[0]) < 25  # stopped by the wall long before the target
    assert max_penetration(p) <= TOLERANCE
    wind_up = abs(p.motor[0] - p.q[0])
    assert wind_up <= p.params.backlash[0] + CONFIG.joint_wind_up + 1e-9
    # Swinging away from the wall is free.
    p.command_position(p.odometer_length, np.deg2rad([-20, 0, 0, 0, 0, 0]))
    run(p, 4.0)
    assert np.rad2deg(p.q[0]) == pytest.approx(-20, abs=1.0)


def test_an_overhang_stays_while_short_and_droops_once_past_the_collapse_length():
    platform = box([0.0, 0.0, 0.15], [1.0, 1.0, 0.15])  # ends at x = 1, 0.3 m high
    base = (-0.9, 0.0, 0.3 + R)
    p = world([platform], base=base, length=1.0)
    p.command_position(1.95, np.zeros(6))  # overhang 0.05 m past the edge
    run(p, 3.0)
    assert p.tip()[2] == pytest.approx(0.3 + R, abs=0.005)
    p.command_position(2.5, np.zeros(6))  # overhang 0.6 m: far beyond what bare fabric carries
    run(p, 10.0)
    assert p.tip()[2] < 0.3 - 0.15  # drooped down over the edge
    assert p.droop.max() > np.deg2rad(30)
    assert max_penetration(p) <= TOLERANCE


def test_a_lifting_pitch_joint_carries_a_longer_overhang():
    platform = box([0.0, 0.0, 0.15], [1.0, 1.0, 0.15])
    base = (-0.9, 0.0, 0.3 + R)
    joint_at_edge = 1.0 - base[0] - MODEL.joints[5].s  # put joint 5 about 0.1 m before the edge
    p = world([platform], base=(base[0] + joint_at_edge - 0.1, 0.0, base[2]), length=3.2)
    p.command_position(3.2, np.deg2rad([0, 0, 0, 0, 0, 20]))
    run(p, 3.0)
    p.command_rates(0.05, np.zeros(6))
    run(p, 8.0)
    assert p.length == pytest.approx(3.6, abs=0.02)
    assert p.tip()[2] > 0.3 + R  # still above the platform level, 0.35 m past the edge
    assert p.droop.max() == 0.0


def test_the_tip_knocks_a_tall_object_over_and_pushes_a_squat_one():
    tall = FreeObject("bottle", "target", "cylinder", np.array([0.05, 0.05, 0.17]), np.ones(3), np.array([1.7, 0.0]), 0.0, 0.0)
    squat = FreeObject("crate", "target", "box", np.array([0.15, 0.15, 0.06]), np.ones(3), np.array([1.7, 0.0]), 0.0, 0.0)
    for obj, knocked in ((tall, True), (squat, False)):
        p = world(objects=[obj])
        p.command_rates(0.06, np.zeros(6))
        run(p, 8.0)
        assert obj.knocked_over is knocked
        if knocked:
            assert obj.tilt == pytest.approx(np.pi / 2)  # lying on the ground
        else:
            assert obj.displacement > 0.1 and obj.tilt == 0.0


def test_frames_stay_orthonormal_and_upright_through_contact_and_bending():
    wall = box([1.8, 0, 0.3], [0.025, 1.5, 0.3], rpy=(0, 0, -50))
    p = world([wall], length=1.6)
    p.command_rates(0.08, np.array([0.2, 0.1, 0, 0, 0, 0]))
    run(p, 6.0)
    frames = p.frames[: p.count]
    assert np.allclose(np.einsum("nji,njk->nik", frames, frames), np.eye(3), atol=1e-9)
    assert np.allclose(frames[:, 2, 1], 0.0, atol=1e-9)  # "left" is horizontal: no roll
