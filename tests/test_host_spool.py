"""AK80-9 spool motor: MIT codec, unwrapping, the simulated motor, and the driver on python-can's virtual bus."""

from __future__ import annotations

import dataclasses
import time
import uuid

import can
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from panovine.calibration import LookupTable
from panovine.host import ak80
from panovine.host.ak80 import MitCommand, MitLimits, MitReply, SimulatedAK80
from panovine.host.config import load_example
from panovine.host.spool import PositionUnwrapper, SpoolError, SpoolMotor, SpoolMotorFault

LIMITS = MitLimits()  # AK80-9 current firmware: P 12.5 rad, V 50 rad/s, T 18 N·m, Kp 500, Kd 5
CONFIG = load_example()


# --- codec -----------------------------------------------------------------------------------------

def test_special_frames():
    assert ak80.ENTER_MOTOR_MODE.hex() == "fffffffffffffffc"
    assert ak80.EXIT_MOTOR_MODE.hex() == "fffffffffffffffd"
    assert ak80.SET_ZERO.hex() == "fffffffffffffffe"


limit_sets = st.builds(
    MitLimits,
    position_rad=st.floats(1, 100), velocity_rad_s=st.floats(1, 100), torque_nm=st.floats(1, 200),
    kp_max=st.floats(1, 1000), kd_max=st.floats(0.1, 10),
)


def commands_within(limits: MitLimits):
    return st.builds(
        MitCommand,
        position=st.floats(-limits.position_rad, limits.position_rad),
        velocity=st.floats(-limits.velocity_rad_s, limits.velocity_rad_s),
        kp=st.floats(0, limits.kp_max), kd=st.floats(0, limits.kd_max),
        torque=st.floats(-limits.torque_nm, limits.torque_nm),
    )


FIELDS = ("position", "velocity", "kp", "kd", "torque")


@settings(max_examples=300)
@given(st.data())
def test_command_round_trip_within_half_a_step(data):
    limits = data.draw(limit_sets)
    command = data.draw(commands_within(limits))
    decoded = ak80.decode_command(ak80.encode_command(command, limits), limits)
    for field in FIELDS:
        assert abs(getattr(decoded, field) - getattr(command, field)) <= limits.step(field) / 2 * (1 + 1e-9), field


def _independent_code_to_float(code: int, low: float, high: float, bits: int) -> float:
    return code * (high - low) / (2**bits - 1) + low


@settings(max_examples=300)
@given(commands_within(LIMITS))
def test_command_bytes_follow_the_manual_layout(command):
    """Decode the 8 bytes by hand, byte by byte, as the AK-series manual draws them."""
    d = ak80.encode_command(command, LIMITS)
    p = d[0] << 8 | d[1]
    v = d[2] << 4 | d[3] >> 4
    kp = (d[3] & 0x0F) << 8 | d[4]
    kd = d[5] << 4 | d[6] >> 4
    t = (d[6] & 0x0F) << 8 | d[7]
    decoded = {
        "position": _independent_code_to_float(p, -12.5, 12.5, 16),
        "velocity": _independent_code_to_float(v, -50, 50, 12),
        "kp": _independent_code_to_float(kp, 0, 500, 12),
        "kd": _independent_code_to_float(kd, 0, 5, 12),
        "torque": _independent_code_to_float(t, -18, 18, 12),
    }
    half_steps = {"position": 25 / 65535 / 2, "velocity": 100 / 4095 / 2, "kp": 500 / 4095 / 2, "kd": 5 / 4095 / 2,
                  "torque": 36 / 4095 / 2}
    for field in FIELDS:
        assert abs(decoded[field] - getattr(command, field)) <= half_steps[field] * (1 + 1e-9), field


def test_command_known_bytes_and_clamping():
    # Centre codes: position 32768 (0x8000), velocity/torque 2048 (0x800); gains at 0 and at full scale.
    assert ak80.encode_command(MitCommand(kp=500, kd=5), LIMITS).hex() == "8000800fff fff800".replace(" ", "")
    # Beyond the range saturates at the end codes rather than wrapping.
    assert ak80.encode_command(MitCommand(position=99, velocity=-99, torque=99), LIMITS).hex() == "ffff000000000fff"
    with pytest.raises(ak80.Ak80Error, match="finite"):
        ak80.encode_command(MitCommand(torque=float("nan")), LIMITS)


@settings(max_examples=300)
@given(
    motor_id=st.integers(0, 255),
    position=st.floats(-12.5, 12.5), velocity=st.floats(-50, 50), torque=st.floats(-18, 18),
    temperature=st.integers(-40, 215), error=st.integers(0, 7),
)
def test_reply_bytes_decode_by_hand_and_by_the_codec(motor_id, position, velocity, torque, temperature, error):
    reply = MitReply(motor_id, position, velocity, torque, temperature, error)
    d = ak80.encode_reply(reply, LIMITS, temperature_offset_c=40)
    assert len(d) == 8 and d[0] == motor_id and d[6] == temperature + 40 and d[7] == error
    by_hand = (
        _independent_code_to_float(d[1] << 8 | d[2], -12.5, 12.5, 16),
        _independent_code_to_float(d[3] << 4 | d[4] >> 4, -50, 50, 12),
        _independent_code_to_float((d[4] & 0x0F) << 8 | d[5], -18, 18, 12),
    )
    decoded = ak80.decode_reply(d, LIMITS, temperature_offset_c=40)
    assert (decoded.motor_id, decoded.temperature_c, decoded.error_code) == (motor_id, temperature, error)
    for got, hand, sent, step in zip((decoded.position, decoded.velocity, decoded.torque), by_hand,
                                     (position, velocity, torque), (25 / 65535, 100 / 4095, 36 / 4095)):
        assert got == pytest.approx(hand, abs=1e-12)
        assert abs(got - sent) <= step / 2 * (1 + 1e-9)


def test_six_byte_replies_of_older_firmware():
    d = ak80.encode_reply(MitReply(3, 1.0, -2.0, 0.5), LIMITS)
    assert len(d) == 6
    reply = ak80.decode_reply(d, LIMITS)
    assert reply.motor_id == 3 and reply.temperature_c is None and reply.error_code is None and not reply.faulted
    with pytest.raises(ak80.Ak80Error, match="6 or 8 bytes, got 7"):
        ak80.decode_reply(d + b"\x00", LIMITS)


def test_error_codes_read_as_words():
    assert ak80.describe_error(5) == "error code 5: encoder fault"
    assert ak80.describe_error(42).startswith("error code 42 (no checked meaning")


# --- unwrapping ------------------------------------------------------------------------------------

@settings(max_examples=150)
@given(st.lists(st.floats(-12.0, 12.0), min_size=1, max_size=100), st.floats(-100, 100))
def test_unwrapping_follows_any_walk_with_steps_under_half_a_period(steps, start):
    unwrapper = PositionUnwrapper(25.0)
    true = start + np.cumsum([0.0, *steps])
    unwrapped = np.array([unwrapper.update(ak80.wrap_position(p, 12.5)) for p in true])
    # The first reading fixes the frame (the odometer is relative to it); every move after it is exact.
    np.testing.assert_allclose(unwrapped - unwrapped[0], true - true[0], atol=1e-6)


def test_unwrapping_across_many_turns_both_ways():
    unwrapper = PositionUnwrapper(25.0)
    true = np.concatenate([np.linspace(0, 1000, 2001), np.linspace(1000, -300, 2601)])  # 40 wraps out, 52 back
    unwrapped = np.array([unwrapper.update(ak80.wrap_position(p, 12.5)) for p in true])
    np.testing.assert_allclose(unwrapped, true, atol=1e-9)
    assert unwrapper.turns == -12  # -300 rad is 12 periods below the reported 0


# --- simulated motor in virtual time ---------------------------------------------------------------

def test_simulated_motor_tracks_an_mit_position_command():
    motor = SimulatedAK80()
    motor.handle(ak80.ENTER_MOTOR_MODE)
    motor.handle(ak80.encode_command(MitCommand(position=2.0, kp=50, kd=1.5), LIMITS))
    motor.advance(2.0)
    assert motor.position == pytest.approx(2.0, abs=0.01) and abs(motor.velocity) < 0.05
    reply = ak80.decode_reply(motor.handle(ak80.encode_command(MitCommand(position=2.0, kp=50, kd=1.5), LIMITS)), LIMITS)
    assert reply.position == pytest.approx(2.0, abs=0.01) and reply.temperature_c == 30 and reply.error_code == 0


def test_simulated_motor_clamps_torque_goes_limp_and_zeroes():
    motor = SimulatedAK80(damping_nm_s=0.0)
    motor.handle(ak80.ENTER_MOTOR_MODE)
    motor.handle(ak80.encode_command(MitCommand(position=10.0, kp=500, torque=18.0), LIMITS))
    motor.advance(0.1)  # kp * 10 rad + 18 asks for far more than 18 N·m; the firmware clamps
    assert motor.torque == pytest.approx(18.0) and motor.velocity == pytest.approx(18.0 / 0.01 * 0.1, rel=1e-6)
    motor.handle(ak80.EXIT_MOTOR_MODE)
    before = motor.velocity
    motor.advance(0.1)
    assert motor.torque == 0.0 and motor.velocity == pytest.approx(before)  # limp, no damping: coasts
    motor.handle(ak80.SET_ZERO)
    assert motor.reported_position == 0.0
    motor.advance(0.1)
    assert -12.5 <= motor.reported_position < 12.5  # 18 rad/s for 0.1 s more: still reported wrapped


# --- driver on the virtual bus ---------------------------------------------------------------------

@pytest.fixture
def channel() -> str:
    return f"spool-{uuid.uuid4().hex}"


def spool_config(channel: str, **changes):
    spool = dataclasses.replace(CONFIG.spool, can=dataclasses.replace(CONFIG.spool.can, interface="virtual", channel=channel))
    return dataclasses.replace(spool, **changes)


@pytest.fixture
def simulated(channel):
    bus = can.Bus(interface="virtual", channel=channel)
    motor = SimulatedAK80(limits=CONFIG.spool.limits).serve(bus)
    yield motor
    motor.stop()
    bus.shutdown()


def drive(spool: SpoolMotor, seconds: float, command) -> None:
    """A host loop at about 100 Hz."""
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        command()
        time.sleep(0.01)


def eventually(condition, timeout: float = 2.0) -> bool:
    """Poll with a deadline: frames reach the simulated motor on its own thread."""
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.005)
    return True


def test_growth_velocity_and_odometer_across_turns(channel, simulated):
    with SpoolMotor(spool_config(channel), CONFIG.growth) as spool:
        spool.enter()
        drive(spool, 1.5, lambda: spool.set_motor_velocity(45.0))  # about 2.7 wraps of the 25 rad range
        assert spool.state().velocity == pytest.approx(45.0 * 2 / 2.02, abs=0.5)  # kd / (kd + damping) of it
        drive(spool, 0.3, spool.hold)  # stop, so the motor's position and the last reply agree
        state = spool.state()
        assert simulated.position > 50  # really crossed the wrap several times
        assert state.position == pytest.approx(simulated.position, abs=0.01)
        growth = spool.set_growth_velocity(0.05)
        assert growth.limited_by is None and growth.motor_velocity == pytest.approx(2.0)
        fast = spool.set_growth_velocity(0.5)
        assert fast.applied == pytest.approx(0.1) and fast.message() == "growth +0.500 m/s limited to +0.100 m/s (max growth speed)"
        assert state.deployed_length == pytest.approx(CONFIG.spool.odometer_to_length(state.odometer))
    assert eventually(lambda: not simulated.in_motor_mode)  # leaving the block exits motor mode


def test_growth_stops_at_the_length_limits(channel, simulated):
    config = spool_config(channel, odometer_to_length=LookupTable((-20.0, 20.0), (0.0, 1.0)))
    growth = dataclasses.replace(CONFIG.growth, max_length=0.4)
    with SpoolMotor(config, growth) as spool:
        spool.enter()  # odometer near 0 -> 0.5 m deployed, beyond max_length
        command = spool.set_growth_velocity(0.05)
        assert command.applied == 0.0 and command.limited_by == "at max length 0.4 m"
        assert spool.set_growth_velocity(-0.05).applied == pytest.approx(-0.05)


def test_watchdog_sends_zero_torque_then_exit_when_the_host_stalls(channel, simulated):
    observer = can.Bus(interface="virtual", channel=channel)
    try:
        with SpoolMotor(spool_config(channel), CONFIG.growth) as spool:
            spool.enter()
            last_command = [0.0]

            def feed() -> None:
                spool.set_motor_velocity(10.0)
                last_command[0] = time.monotonic()

            drive(spool, 0.3, feed)  # fed every 10 ms: no trip
            assert not spool.watchdog_tripped
            # The host loop stopped at its last command (not when this test got round to noticing, which a
            # loaded machine may delay by the loop's oversleep).
            stalled_at = last_command[0]
            frames, deadline = [], stalled_at + 3.0
            while time.monotonic() < deadline:  # the host loop has stopped; watch the bus
                message = observer.recv(timeout=0.05)
                if message is not None and message.arbitration_id == CONFIG.spool.motor_id:
                    frames.append((time.monotonic(), bytes(message.data)))
                    if frames[-1][1] == ak80.EXIT_MOTOR_MODE:
                        break
            payloads = [data for _, data in frames]
            assert payloads[-1] == ak80.EXIT_MOTOR_MODE, [p.hex() for p in payloads]
            zero = ak80.decode_command(payloads[-2], LIMITS)
            assert zero.kp == 0 and zero.kd == 0 and abs(zero.torque) <= LIMITS.step("torque") / 2
            assert frames[-1][0] - stalled_at >= CONFIG.spool.watchdog_timeout - 0.02
            assert spool.watchdog_tripped
            assert eventually(lambda: not simulated.in_motor_mode)  # the motor may not have read it yet
            with pytest.raises(SpoolError, match="spool watchdog tripped: no command for"):
                spool.set_growth_velocity(0.05)
            spool.enter()  # resuming is explicit
            spool.hold()
            assert not spool.watchdog_tripped and eventually(lambda: simulated.in_motor_mode)
    finally:
        observer.shutdown()


def test_motor_fault_is_raised_as_a_readable_error(channel, simulated):
    with SpoolMotor(spool_config(channel), CONFIG.growth) as spool:
        spool.enter()
        simulated.temperature_c, simulated.fault_code = 96, 1
        deadline = time.monotonic() + 2.0
        with pytest.raises(SpoolMotorFault, match=r"spool motor \(CAN id 1\) reports error code 1: over-temperature, motor at 96 °C"):
            while time.monotonic() < deadline:
                spool.hold()
                time.sleep(0.01)


@pytest.mark.parametrize("reply_bytes, reply_id", [(6, 0), (8, 1)], ids=["6-byte replies", "replies on the motor's own id"])
def test_older_firmware_variants(channel, reply_bytes, reply_id):
    bus = can.Bus(interface="virtual", channel=channel)
    motor = SimulatedAK80(reply_bytes=reply_bytes, reply_id=reply_id).serve(bus)
    try:
        with SpoolMotor(spool_config(channel, reply_id=reply_id), CONFIG.growth) as spool:
            state = spool.enter()
            assert (state.temperature_c is None) == (reply_bytes == 6) and (state.error_code is None) == (reply_bytes == 6)
            drive(spool, 0.2, lambda: spool.set_motor_velocity(5.0))
            assert spool.state().velocity > 4.0
    finally:
        motor.stop()
        bus.shutdown()


def test_no_motor_on_the_bus_is_a_clear_error(channel):
    with SpoolMotor(spool_config(channel, reply_timeout=0.1), CONFIG.growth) as spool:
        with pytest.raises(SpoolError, match=r"no reply from spool motor \(CAN id 1\) on virtual .* within 0.1 s: check power"):
            spool.enter()


def test_commands_need_motor_mode_and_set_zero_needs_it_off(channel, simulated):
    with SpoolMotor(spool_config(channel), CONFIG.growth) as spool:
        with pytest.raises(SpoolError, match="not in motor mode: call enter"):
            spool.hold()
        simulated.position = 7.0
        assert spool.set_zero().position == pytest.approx(0.0, abs=1e-3)
        spool.enter()
        with pytest.raises(SpoolError, match="call exit"):
            spool.set_zero()


def test_an_interface_that_cannot_open_is_a_clear_error():
    config = dataclasses.replace(CONFIG.spool, can=dataclasses.replace(CONFIG.spool.can, interface="slcan", channel="/dev/no-such-adapter"))
    with pytest.raises(SpoolError, match=r"^cannot open CAN interface slcan channel '/dev/no-such-adapter' at 1000000 bit/s"):
        SpoolMotor(config, CONFIG.growth)
