"""Joint control: angles -> tick targets through the calibration inverse, rates -> PWM pulses, limits."""

from __future__ import annotations

import json

import numpy as np
import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st

from panovine.host.config import EXAMPLE_CONFIG, RobotConfig, load_example
from panovine.host.bus_client import MotorCommand, MotorMode
from panovine.host.joint_control import JointController

CONFIG = load_example()  # authors' table, limits +-55 deg, max rate 20 deg/s, 40 deg/s at duty 1, max duty 0.8


@pytest.fixture
def control() -> JointController:
    return JointController(CONFIG)


def test_position_targets_both_motors_through_the_table(control):
    # Authors' table: -19972 ticks <-> +30 deg; the antagonist's encoder reads the negative.
    targets = np.radians([30, 0, -30, 0, 0, 0])
    out = control.position(targets)
    assert out.limited == ()
    assert out.motors[0] == MotorCommand(1, 0, MotorMode.POSITION, target_ticks=-19972, max_duty=0.8)
    assert out.motors[1] == MotorCommand(1, 1, MotorMode.POSITION, target_ticks=19972, max_duty=0.8)
    assert [m.target_ticks for m in out.motors[4:6]] == [19972, -19972]
    assert [(m.node, m.channel) for m in out.motors] == [(n, c) for n in range(1, 7) for c in (0, 1)]


def test_position_beyond_a_limit_is_clamped_and_reported(control):
    out = control.position(np.radians([70, 0, 0, 0, -80, 0]))
    assert [(e.joint, e.quantity, e.reason) for e in out.limited] == [(0, "angle", "joint limit"), (4, "angle", "joint limit")]
    assert out.limited[0].applied == pytest.approx(np.radians(55))
    assert "joint 0 (pair1_proximal): angle 70.0 deg limited to 55.0 deg (joint limit)" in out.messages()
    assert out.motors[0].target_ticks == round(CONFIG.joints[0].encoder_to_angle.inverse(np.radians(55)))
    assert out.motors[1].target_ticks == -out.motors[0].target_ticks


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(-55, 55), min_size=6, max_size=6))
def test_reported_ticks_of_a_reached_target_give_back_the_angles(degrees):
    control = JointController(CONFIG)
    angles = np.radians(degrees)
    ticks = [m.target_ticks for m in control.position(angles).motors]
    # One tick is about 0.0015 deg in the authors' table; rounding to ticks costs at most half of that.
    np.testing.assert_allclose(control.joint_angles(ticks), angles, atol=2e-5)


def test_rates_become_signed_pulses(control):
    out = control.rates(np.radians([10, 0, -5, 0, 0, 0]), np.zeros(6))
    assert out.limited == ()
    # The authors' table lowers the angle as the ticks rise, so a positive rate drives the primary's ticks down.
    assert out.motors[0] == MotorCommand(1, 0, MotorMode.PWM_PULSE, duty=pytest.approx(-0.25), pulse_ms=100)
    assert out.motors[1].duty == pytest.approx(0.25)
    assert out.motors[4].duty == pytest.approx(0.125) and out.motors[5].duty == pytest.approx(-0.125)
    assert out.motors[2].mode is MotorMode.BRAKE  # zero rate holds the joint


@settings(max_examples=40, deadline=None)
@given(st.sampled_from(["authors", "rising"]), st.integers(0, 5), st.floats(-50, 50), st.sampled_from([-10.0, 10.0]))
def test_a_rate_drives_every_motor_toward_the_position_target_of_a_step_that_way(table, joint, degrees, rate_deg):
    config = CONFIG if table == "authors" else rising_table_config()
    control = JointController(config)
    angles = np.zeros(6)
    angles[joint] = np.radians(degrees)
    rates = np.zeros(6)
    rates[joint] = np.radians(rate_deg)
    stepped = angles + rates * 0.1
    here, there = control.position(angles).motors, control.position(stepped).motors
    pulses = control.rates(rates, angles).motors
    for k in (2 * joint, 2 * joint + 1):
        assert np.sign(pulses[k].duty) == np.sign(there[k].target_ticks - here[k].target_ticks)


def rising_table_config() -> RobotConfig:
    """The example config with every joint's table flipped so its angle rises with the ticks."""
    data = yaml.safe_load(EXAMPLE_CONFIG.read_text())
    table = data["templates"]["authors_table"]  # one object: every joint's YAML alias points at it
    table["ticks"], table["degrees"] = [-v for v in table["ticks"][::-1]], table["degrees"][::-1]
    return RobotConfig.from_mapping(data)


def test_rates_are_limited_in_speed_and_at_the_joint_limits(control):
    angles = np.radians([0, 55, 55, -55, 0, 0])
    out = control.rates(np.radians([30, 5, -5, -5, 0, 0]), angles)
    events = {e.joint: e for e in out.limited}
    assert set(events) == {0, 1, 3}
    assert events[0].reason == "rate limit" and events[0].applied == pytest.approx(np.radians(20))
    assert out.motors[0].duty == pytest.approx(-0.5) and abs(out.motors[0].duty) <= CONFIG.joints[0].max_duty
    assert events[1].reason == "at joint limit" and out.motors[2].mode is MotorMode.BRAKE
    assert out.motors[4].duty == pytest.approx(0.125)  # moving away from the limit is allowed
    assert events[3].reason == "at joint limit" and out.motors[6].mode is MotorMode.BRAKE


def test_coast_and_brake_cover_every_motor_once(control):
    for mode in (MotorMode.COAST, MotorMode.BRAKE):
        motors = control.all_motors(mode).motors
        assert {m.mode for m in motors} == {mode}
        assert sorted((m.node, m.channel) for m in motors) == [(n, c) for n in range(1, 7) for c in (0, 1)]
    with pytest.raises(ValueError, match="coast or brake"):
        control.all_motors(MotorMode.POSITION)


def test_encoder_vector_follows_the_configured_wiring():
    data = json.loads(json.dumps(yaml.safe_load(EXAMPLE_CONFIG.read_text())))
    # Joint 0 wired to node 6 with its channels swapped; joint 5 to node 1.
    data["joints"][0]["primary"], data["joints"][0]["antagonist"] = {"node": 6, "channel": 1, "sign": 1}, {"node": 6, "channel": 0, "sign": -1}
    data["joints"][5]["primary"], data["joints"][5]["antagonist"] = {"node": 1, "channel": 0, "sign": 1}, {"node": 1, "channel": 1, "sign": -1}
    control = JointController(RobotConfig.from_mapping(data, base_dir=EXAMPLE_CONFIG.parent))
    by_node = np.arange(12).reshape(6, 2) * 10  # node n channel c reads 10 * (2 (n - 1) + c)
    vector = control.encoder_vector(by_node)
    assert vector.dtype == np.int32
    assert vector[:2].tolist() == [110, 100] and vector[-2:].tolist() == [0, 10]
    assert vector[2:4].tolist() == [20, 30]


def test_joint_angle_is_the_mean_of_both_encoders(control):
    table = CONFIG.joints[0].encoder_to_angle
    ticks = np.zeros(12)
    ticks[0], ticks[1] = -19972, 29944  # primary says +30 deg, antagonist (negated) says +41 deg
    per_encoder = control.calibration.encoder_angles(ticks)
    assert per_encoder[0] == pytest.approx([np.radians(30), np.radians(41)])
    assert control.joint_angles(ticks)[0] == pytest.approx(np.radians(35.5), abs=1e-6)
    assert table(0.0) == 0.0 and control.joint_angles(np.zeros(12)).tolist() == [0.0] * 6


@pytest.mark.parametrize("call", [
    lambda c: c.position(np.zeros(5)),
    lambda c: c.position([0, 0, 0, 0, 0, np.nan]),
    lambda c: c.rates(np.zeros(6), np.zeros(7)),
    lambda c: c.joint_angles(np.zeros(6)),
    lambda c: c.encoder_vector(np.zeros(12)),
])
def test_wrong_shapes_and_nan_are_refused(control, call):
    with pytest.raises(ValueError, match="must"):
        call(control)
