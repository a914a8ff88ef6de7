"""AK80-9 spool safety: a hold holds a position (no creep from the half-step bias or the body's pull), no
ordinary command encodes to a special frame, and fault codes are reported by number with checked meanings.

The hold is judged twice: on the driver's frames fed to an independent MIT-mode plant written here (byte
fields decoded by hand, a minute of virtual time), and live on python-can's virtual bus against the
simulated motor, including a hold whose load pushes the motor across its position wrap."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from panovine.host import ak80
from panovine.host.ak80 import MitCommand, MitLimits
from panovine.host.spool import SpoolError, SpoolMotor

from test_host_spool import CONFIG, LIMITS, channel, drive, eventually, limit_sets, simulated, spool_config  # noqa: F401

SYMMETRIC = ("position", "velocity", "torque")


# --- zero is not a code -------------------------------------------------------------------------------

@settings(max_examples=200)
@given(limit_sets)
def test_zero_is_sent_half_a_step_high_in_the_symmetric_fields_and_exactly_in_the_gains(limits):
    for field in SYMMETRIC:
        assert limits.zero_bias(field) == pytest.approx(limits.step(field) / 2, rel=1e-6), field
    assert limits.zero_bias("kp") == 0.0 and limits.zero_bias("kd") == 0.0


def test_the_documented_biases_are_the_ak80_9_ones():
    for field, text, value in (("position", "+0.000191 rad", 0.000191), ("velocity", "+0.0122 rad/s", 0.0122),
                               ("torque", "+0.00440 N·m", 0.00440)):
        assert text in ak80.__doc__
        assert LIMITS.zero_bias(field) == pytest.approx(value, rel=5e-3), field


# --- special frames ---------------------------------------------------------------------------------

any_value = st.floats(allow_nan=False, allow_infinity=False, min_value=-1e6, max_value=1e6)


@settings(max_examples=500)
@given(limit_sets, any_value, any_value, any_value, any_value, any_value)
def test_no_command_ever_encodes_to_a_special_frame(limits, p, v, kp, kd, t):
    frame = ak80.encode_command(MitCommand(p, v, kp, kd, t).clamped(limits), limits)
    assert frame[:7] != bytes([0xFF] * 7), frame.hex()
    assert frame not in ak80.SPECIAL_FRAMES


def test_every_torque_at_full_position_velocity_and_gains_stays_an_ordinary_command():
    """The whole danger zone, code by code: p, v, kp, kd at their maxima and any torque code."""
    step = LIMITS.step("torque")
    for code in range(4096):
        command = MitCommand(12.5, 50.0, 500.0, 5.0, -18.0 + code * step)
        frame = ak80.encode_command(command, LIMITS)
        assert frame[:7] != bytes([0xFF] * 7)
        decoded = ak80.decode_command(frame, LIMITS)  # the motor reads it as a command, not enter/exit/zero
        assert decoded.torque == pytest.approx(command.torque, abs=step / 2 + 1e-9)
        if code >= 0xF00:  # only there is kd lowered, by one code
            assert decoded.kd == pytest.approx(5.0 - LIMITS.step("kd"))
        else:
            assert decoded.kd == pytest.approx(5.0)


def test_the_issues_example_is_sent_with_kd_one_code_lower():
    for torque in (17.97, 17.98, 17.99):
        frame = ak80.encode_command(MitCommand(12.5, 50.0, 500.0, 5.0, torque), LIMITS)
        assert frame not in ak80.SPECIAL_FRAMES and frame[:5] == bytes([0xFF] * 5) and frame[5:7] != b"\xff\xff"


# --- fault codes ------------------------------------------------------------------------------------

def test_every_fault_meaning_cites_its_source_and_every_code_keeps_its_number():
    assert ak80.FAULT_MEANINGS and all(source for _, source in ak80.FAULT_MEANINGS.values())
    assert ak80.describe_error(0) == "no fault (0)"
    assert ak80.describe_error(1) == "error code 1: over-temperature"
    assert ak80.describe_error(6) == "error code 6: phase current unbalance (the hardware may be damaged)"
    for code in (7, 8, 42, 255):  # no checked meaning: the number alone, and where to look
        assert ak80.describe_error(code).startswith(f"error code {code} (no checked meaning")
    for code in range(256):
        assert str(code) in ak80.describe_error(code)


# --- the hold, on an independent plant --------------------------------------------------------------

def _decode_by_hand(frame: bytes, limits: MitLimits) -> dict[str, float]:
    """The MIT command fields straight from the bytes (not through ak80.decode_command)."""
    def value(code: int, low: float, high: float, bits: int) -> float:
        return low + code * (high - low) / (2**bits - 1)

    return {
        "p": value(frame[0] << 8 | frame[1], -limits.position_rad, limits.position_rad, 16),
        "v": value(frame[2] << 4 | frame[3] >> 4, -limits.velocity_rad_s, limits.velocity_rad_s, 12),
        "kp": value((frame[3] & 0x0F) << 8 | frame[4], 0, limits.kp_max, 12),
        "kd": value(frame[5] << 4 | frame[6] >> 4, 0, limits.kd_max, 12),
        "t": value((frame[6] & 0x0F) << 8 | frame[7], -limits.torque_nm, limits.torque_nm, 12),
    }


def _drift_over(frame: bytes, seconds: float, load_nm: float, start: float = 1.0) -> float:
    """Where a motor obeying `frame` (MIT law, torque-limited, inertia 0.01, viscous 0.02) ends, from rest
    at `start` rad."""
    c = _decode_by_hand(frame, LIMITS)
    p, w, h = start, 0.0, 1e-3
    for _ in range(round(seconds / h)):
        tau = c["kp"] * (c["p"] - p) + c["kd"] * (c["v"] - w) + c["t"]
        tau = max(-LIMITS.torque_nm, min(LIMITS.torque_nm, tau))
        w += (tau + load_nm - 0.02 * w) / 0.01 * h
        p += w * h
    return p - start


def _frames_sent(spool_command, channel_name: str) -> list[bytes]:
    import can

    observer = can.Bus(interface="virtual", channel=channel_name)
    try:
        spool_command()
        frames = []
        while (message := observer.recv(timeout=0.2)) is not None:
            if message.arbitration_id == CONFIG.spool.motor_id:
                frames.append(bytes(message.data))
        return frames
    finally:
        observer.shutdown()


def test_hold_frames_keep_the_spool_still_for_a_minute_where_velocity_zero_creeps(channel, simulated):
    simulated.position = 1.0  # the plant below starts there too
    with SpoolMotor(spool_config(channel), CONFIG.growth) as spool:
        spool.enter()
        (hold,) = _frames_sent(spool.hold, channel)
        (velocity_zero,) = _frames_sent(lambda: spool.set_motor_velocity(0.0), channel)
    assert _decode_by_hand(hold, LIMITS)["kp"] == pytest.approx(spool.hold_kp, abs=LIMITS.step("kp"))
    # No load: velocity zero creeps at its half-step bias, the hold stays within the position field's bias.
    creep = _drift_over(velocity_zero, 60.0, load_nm=0.0)
    assert creep > 0.5  # about +0.73 rad per minute
    assert abs(_drift_over(hold, 60.0, load_nm=0.0)) < 1e-3
    # Under the body's pull the velocity "hold" pays out at load / kd; the hold deflects by load / kp and stays.
    assert _drift_over(velocity_zero, 60.0, load_nm=3.0) > 60
    held = _drift_over(hold, 60.0, load_nm=3.0)
    assert held == pytest.approx(3.0 / spool.hold_kp, rel=0.05)


# --- the hold, live on the virtual bus ----------------------------------------------------------------

def test_a_hold_captures_the_position_once_and_holds_it_against_a_load(channel, simulated):
    with SpoolMotor(spool_config(channel), CONFIG.growth) as spool:
        spool.enter()
        drive(spool, 0.3, lambda: spool.set_motor_velocity(10.0))
        assert spool.hold_position is None
        simulated.load_torque = 2.0
        drive(spool, 0.6, spool.hold)
        target = spool.hold_position
        assert target is not None
        first = simulated.position
        drive(spool, 0.6, spool.hold)
        assert abs(simulated.position - first) < 0.005  # no creep
        assert simulated.position - target == pytest.approx(2.0 / spool.hold_kp, abs=0.02)
        assert spool.hold_position == target  # repeated holds keep the first target
        spool.set_growth_velocity(0.0)  # zero growth is a hold too
        assert spool.hold_position == target
        spool.set_growth_velocity(0.02)
        assert spool.hold_position is None


def test_a_hold_across_the_position_wrap_settles_instead_of_running_away(channel, simulated):
    """The motor compares p_des with its wrapped position: a hold target must follow the motor into its
    next turn, or the error jumps by a whole range (25 rad) and the spool spins on at full torque."""
    simulated.position = 12.35  # just below the +12.5 rad wrap
    with SpoolMotor(spool_config(channel), CONFIG.growth) as spool:
        spool.enter()
        drive(spool, 0.2, spool.hold)
        target = spool.hold_position
        simulated.load_torque = 8.0  # pushes 0.16 rad at kp 50: past the wrap
        drive(spool, 1.0, spool.hold)
        assert simulated.reported_position < 0  # it did cross
        assert abs(simulated.velocity) < 0.5
        assert 0 < simulated.position - target < 0.5  # deflected, not spinning
        assert eventually(lambda: abs(spool.state().position - simulated.position) < 0.01)


def test_the_hold_stiffness_must_be_in_the_motors_kp_range(channel):
    with pytest.raises(SpoolError, match=r"hold_kp 600 must be in \(0, 500\]"):
        SpoolMotor(spool_config(channel), CONFIG.growth, hold_kp=600.0)
