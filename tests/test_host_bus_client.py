"""BusClient against a scripted lead on a pty: handshake checks, command mapping, the snapshot queue,
acknowledged requests, keep-alive and the stop-on-exit guarantee. (Against the real firmware
simulation: tests/test_host_e2e.py.)"""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from host_bus_support import FakeLead, Pty, wait_until
from panovine import protocol as wire
from panovine.host.bus_client import (
    SPEC_MISMATCH_ADVICE,
    AckError,
    BusClient,
    BusError,
    BusTimeout,
    HandshakeTimeout,
    NotALead,
    SchemaMismatch,
    _LeadClock,
    wire_joint_commands,
)
from panovine.host.config import load_example
from panovine.host.pressure import PressureScale
from panovine.host.bus_client import MotorCommand, MotorMode
from panovine.host.joint_control import JointController


@pytest.fixture
def pty():
    p = Pty()
    yield p
    p.close()


@pytest.fixture(scope="module")
def config():
    return load_example()


# Settings unlike the firmware defaults, so a test sees that they were read back rather than assumed.
LEAD_CONFIG = wire.BusConfig(cycle_period_us=3000, slot_timeout_us=220, node_command_timeout_ms=180, host_timeout_ms=400,
                             enabled_mask=0x2F, stats_period_ms=500, reprobe_period_ms=150, bus_baud=3_000_000)


def node_settings(address: int) -> wire.NodeConfigData:
    return wire.NodeConfigData(address=address, command_timeout_ms=100 + address, position_deadband_ticks=30 + address,
                               position_gain=0.25, stall_timeout_ms=2000 + address, encoder_jump_limit=700 + address)


def lead_with_nodes(*present: int) -> wire.HelloReply:
    return wire.HelloReply(
        schema_hash=wire.SCHEMA_HASH, protocol_version=wire.PROTOCOL_VERSION, config=LEAD_CONFIG, node_count=len(present),
        nodes=[wire.NodeInfo(present=a in present, schema_hash=wire.SCHEMA_HASH if a in present else 0,
                             config=node_settings(a)) for a in range(1, 7)])


def client(pty, **kwargs) -> BusClient:
    kwargs.setdefault("handshake_timeout", 0.5)
    return BusClient(str(pty.path), **kwargs)


# --- handshake --------------------------------------------------------------------------------------


def test_handshake_returns_the_lead_reply(pty):
    hello = wire.HelloReply(schema_hash=wire.SCHEMA_HASH, protocol_version=wire.PROTOCOL_VERSION,
                            firmware=wire.FirmwareVersion(1, 2, 3), config=LEAD_CONFIG, node_count=6)
    with FakeLead(pty, hello=hello) as lead, client(pty) as bus:
        assert bus.hello.firmware == wire.FirmwareVersion(1, 2, 3)
        assert bus.hello.config == LEAD_CONFIG
        assert lead.messages(wire.Hello)[-1].nonce == bus.hello.nonce


def test_another_schema_hash_is_refused_naming_both(pty):
    other = wire.SCHEMA_HASH ^ 0x00C0FFEE
    hello = wire.HelloReply(schema_hash=other, protocol_version=wire.PROTOCOL_VERSION)
    with FakeLead(pty, hello=hello), pytest.raises(SchemaMismatch) as err:
        client(pty).connect()
    text = str(err.value)
    assert f"0x{other:08X}" in text and f"0x{wire.SCHEMA_HASH:08X}" in text and SPEC_MISMATCH_ADVICE in text


def test_a_foreign_protocol_version_is_refused_by_its_hash(pty):
    def foreign_reply(hello):  # a v9 firmware whose HELLO_REPLY has grown: only its frozen prefix is readable
        body = bytes([9, wire.LEAD, wire.HOST, wire.HelloReply.TYPE_ID, 0, 90])
        payload = (0xDEADBEEF).to_bytes(4, "little") + bytes([9, 4, 0, 1]) + bytes(82)
        body += payload
        return wire.cobs_encode(body + wire.crc16(body).to_bytes(2, "little")) + b"\0"

    with FakeLead(pty, hello_frame=foreign_reply), pytest.raises(SchemaMismatch) as err:
        client(pty).connect()
    assert "0xDEADBEEF (protocol v9)" in str(err.value) and "firmware 4.0.1" in str(err.value)
    assert SPEC_MISMATCH_ADVICE in str(err.value)


def test_silence_and_noise_are_told_apart(pty):
    with FakeLead(pty, hello=None), pytest.raises(HandshakeTimeout, match="no answer from .* within 0.3 s"):
        client(pty, handshake_timeout=0.3).connect()
    with FakeLead(pty, hello_frame=lambda hello: b"AT+OK\r\n\0" * 3), pytest.raises(NotALead, match="not a PanoVine lead"):
        client(pty, handshake_timeout=0.3).connect()


def test_handshake_survives_a_lead_that_misses_the_first_hello(pty):
    answered = []

    def second_only(hello):
        answered.append(hello.nonce)
        if len(answered) == 1:
            return b""
        return wire.encode(wire.HelloReply(schema_hash=wire.SCHEMA_HASH, protocol_version=wire.PROTOCOL_VERSION,
                                           nonce=hello.nonce))

    with FakeLead(pty, hello_frame=second_only), client(pty, handshake_timeout=1.0) as bus:
        assert len(answered) >= 2 and bus.hello.nonce == answered[0]


# --- commands ----------------------------------------------------------------------------------------


def test_joint_controller_output_lands_on_each_motors_entry(config):
    angles = np.radians([10, -20, 30, -40, 5, 0])
    commands = JointController(config).position(angles)
    message = wire_joint_commands(commands.motors)
    for motor in commands.motors:
        entry = message.nodes[motor.node - 1].motor[motor.channel]
        assert entry.mode == wire.MotorMode.position
        assert entry.target_ticks == motor.target_ticks
        assert entry.max_duty == round(motor.max_duty * 10_000)
    joint = config.joints[2]
    assert message.nodes[joint.primary.node - 1].motor[joint.primary.channel].target_ticks == \
        round(joint.encoder_to_angle.inverse(math.radians(30)))
    assert message.nodes[joint.antagonist.node - 1].motor[joint.antagonist.channel].target_ticks == \
        -round(joint.encoder_to_angle.inverse(math.radians(30)))
    wire.encode(message)  # every entry is in its declared range


@settings(max_examples=50, deadline=None)
@given(node=st.integers(1, 6), channel=st.integers(0, 1), duty=st.floats(-1, 1), ms=st.integers(0, 60000))
def test_a_pulse_for_one_motor_brakes_every_other(node, channel, duty, ms):
    message = wire_joint_commands([MotorCommand(node, channel, MotorMode.PWM_PULSE, duty=duty, pulse_ms=ms)])
    decoded = wire.FrameDecoder().feed(wire.encode(message))[0].message
    for n, entry in enumerate(decoded.nodes, start=1):
        for c, m in enumerate(entry.motor):
            if (n, c) == (node, channel):
                assert m.mode == wire.MotorMode.pwm_pulse and m.pulse_ms == ms
                assert abs(m.duty / 10_000 - duty) <= 0.5 / 10_000
            else:
                assert m.mode == wire.MotorMode.brake


def test_bad_motor_commands_are_refused():
    with pytest.raises(ValueError, match="commanded twice"):
        wire_joint_commands([MotorCommand(1, 0, MotorMode.BRAKE), MotorCommand(1, 0, MotorMode.COAST)])
    with pytest.raises(ValueError, match="no motor node 7"):
        wire_joint_commands([MotorCommand(7, 0, MotorMode.BRAKE)])
    with pytest.raises(ValueError, match="duty must be within"):
        wire_joint_commands([MotorCommand(1, 0, MotorMode.PWM_PULSE, duty=1.5, pulse_ms=10)])


def test_pressure_is_sent_in_regulator_millivolts(pty, config):
    setpoint = PressureScale(config.pressure).setpoint(20.0)  # the scale sits on top of the transport
    assert setpoint.millivolts == pytest.approx(20.0 / 206.84 * 10_000, abs=3)
    assert PressureScale(config.pressure).setpoint(500.0).clamped
    with FakeLead(pty) as lead, client(pty) as bus:
        bus.send_pressure_setpoint(setpoint.millivolts)
        wait_until(lambda: lead.messages(wire.PressureSetpoint), 2, "PRESSURE_SETPOINT")
        assert lead.messages(wire.PressureSetpoint)[-1].setpoint_mv == setpoint.millivolts


def test_acknowledged_requests(pty):
    with FakeLead(pty) as lead, client(pty) as bus:
        ack = bus.estop()
        assert ack.acked_type == wire.Estop.TYPE_ID and ack.result == wire.AckResult.ok
        bus.clear_estop()
        bus.set_node_config(3, wire.NodeConfigData(address=4))
        assert lead.messages(wire.SetNodeConfig)[-1].config == wire.NodeConfigData(address=4)
        lead.ack_result = wire.AckResult.not_permitted
        with pytest.raises(AckError, match="refused SET_CONFIG: not_permitted"):
            bus.set_config(wire.BusConfig())
        lead.ack_result = None
        with pytest.raises(AckError, match="did not acknowledge ESTOP within 0.2 s"):
            bus.estop(timeout=0.2)


def test_set_config_changes_only_the_fields_named(pty):
    with FakeLead(pty, hello=lead_with_nodes(1, 2, 3)) as lead, client(pty) as bus:
        assert bus.bus_config() == LEAD_CONFIG
        sent = bus.set_config(cycle_period_us=0, bus_baud=6_000_000)
        expected = dataclasses.replace(LEAD_CONFIG, cycle_period_us=0, bus_baud=6_000_000)
        assert sent == expected and lead.messages(wire.SetConfig)[-1].config == expected
        assert bus.bus_config() == expected  # read back from the lead
        base = wire.BusConfig(enabled_mask=0x3F)
        assert bus.set_config(base, host_timeout_ms=300) == dataclasses.replace(base, host_timeout_ms=300)
        assert lead.messages(wire.SetConfig)[-1].config.host_timeout_ms == 300
        requests = len(lead.messages(wire.SetConfig))
        with pytest.raises(ValueError, match="BusConfig has no field baud .*bus_baud"):
            bus.set_config(baud=1_000_000)
        with pytest.raises(wire.ProtocolValueError, match="host_timeout_ms = 5 is outside"):
            bus.set_config(host_timeout_ms=5)
        assert len(lead.messages(wire.SetConfig)) == requests  # neither was sent


def test_set_node_config_keeps_the_nodes_other_settings(pty):
    with FakeLead(pty, hello=lead_with_nodes(1, 2, 3)) as lead, client(pty) as bus:
        assert bus.node_config(3) == node_settings(3)
        sent = bus.set_node_config(3, address=5)
        request = lead.messages(wire.SetNodeConfig)[-1]
        assert request.node == 3 and request.config == sent == dataclasses.replace(node_settings(3), address=5)
        assert bus.node_config(5) == sent  # the lead now reports the unit at its new address
        with pytest.raises(BusError, match="no node answers at address 3"):
            bus.node_config(3)
        sent = bus.set_node_config(2, stall_timeout_ms=0)
        assert sent == dataclasses.replace(node_settings(2), stall_timeout_ms=0)
        with pytest.raises(ValueError, match="no node address 7"):
            bus.node_config(7)


def test_stats_on_request(pty):
    with FakeLead(pty, snapshot_rate=200) as lead, client(pty) as bus:
        bus.next_snapshot(timeout=1)
        stats = bus.request_stats()
        assert lead.messages(wire.GetStats)
        assert stats.message.cycles >= 1 and bus.latest_stats is stats


# --- readback ----------------------------------------------------------------------------------------


def test_a_slow_consumer_loses_the_oldest_snapshots_and_is_told(pty):
    with FakeLead(pty, snapshot_rate=500) as lead, client(pty, queue_size=16) as bus:
        start = bus.next_snapshot(timeout=1).snapshot.cycle
        dropped_before = bus.dropped_snapshots
        wait_until(lambda: bus.latest.snapshot.cycle >= start + 40, 3, "40 more snapshots")
        queued = bus.drain_snapshots()
        assert len(queued) == 16
        cycles = [q.snapshot.cycle for q in queued]
        assert cycles == list(range(cycles[0], cycles[0] + 16))  # the newest, in order
        assert bus.dropped_snapshots - dropped_before == cycles[0] - (start + 1)  # every older one, counted
        assert bus.latest.snapshot.cycle >= cycles[-1]
        item = bus.next_snapshot(timeout=1)
        assert item.snapshot.cycle > cycles[-1]
        assert item.host_time <= time.monotonic()
        last = lead.stop_snapshots()
        wait_until(lambda: bus.latest.snapshot.cycle == last, 5, "the snapshots already on their way")
        bus.drain_snapshots()
        with pytest.raises(BusTimeout, match="no BUS_SNAPSHOT"):
            bus.next_snapshot(timeout=0.1)


def test_snapshots_queued_before_the_handshake_are_discarded_as_stale(pty):
    stale = [wire.encode(wire.BusSnapshot(cycle=50_000 + c)) for c in range(16)]  # fits the pty buffer

    def behind_a_backlog(hello):  # the reply comes after snapshots the lead queued while nobody listened
        reply = wire.HelloReply(schema_hash=wire.SCHEMA_HASH, protocol_version=wire.PROTOCOL_VERSION, nonce=hello.nonce)
        return b"".join(stale[8:]) + wire.encode(reply)

    pty.write(b"".join(stale[:8]))  # waiting in the port before anybody opened it
    with FakeLead(pty, hello_frame=behind_a_backlog, snapshot_rate=300), client(pty) as bus:
        assert bus.next_snapshot(timeout=1).snapshot.cycle < 50_000
        assert bus.dropped_snapshots == 0


def test_lead_clock_unwraps_across_the_32_bit_wrap():
    clock = _LeadClock()
    raw = [0xFFFF_0000, 0xFFFF_FFF0, 0x10, 0x2000, 0xFFFF_FF00, 0x100]
    seconds = [clock.seconds(r) for r in raw]
    assert seconds[2] == pytest.approx((0x1_0000_0010) * 1e-6)
    assert seconds[5] == pytest.approx((0x2_0000_0100) * 1e-6)
    assert seconds[:4] == sorted(seconds[:4])


# --- safety ------------------------------------------------------------------------------------------


def spy_on_commands(bus: BusClient) -> list[tuple[float, object]]:
    """(host time, message) of every JOINT_COMMANDS `bus` sends from now on, stamped as it is handed to the
    link: the receiving end's clock would add its own scheduling delays to the intervals a test checks."""
    sent: list[tuple[float, object]] = []
    send = bus.link.send

    def send_and_record(message):
        now = time.monotonic()
        sequence = send(message)
        if isinstance(message, wire.JointCommands):
            sent.append((now, message))
        return sequence

    bus.link.send = send_and_record
    return sent


def test_keepalive_repeats_the_last_command_and_never_lengthens_a_pulse(pty):
    with FakeLead(pty) as lead, client(pty, keepalive_period=0.05) as bus:
        spied = spy_on_commands(bus)
        time.sleep(0.2)
        assert not spied  # nothing commanded yet: nothing to keep alive
        bus.send_motor_commands([MotorCommand(2, 1, MotorMode.PWM_PULSE, duty=0.5, pulse_ms=300),
                                 MotorCommand(4, 0, MotorMode.POSITION, target_ticks=1234, max_duty=0.5)])
        wait_until(lambda: len(lead.messages(wire.JointCommands)) >= 12, 5, "keep-alives")
        sent = list(spied)
        assert [m for _, m in sent[:12]] == lead.messages(wire.JointCommands)[:12]  # what the lead got
        first_time = sent[0][0]
        gaps = np.diff([t for t, _ in sent])
        assert np.median(gaps) < 0.1 and gaps.max() < 0.25  # inside the lead's 250 ms host timeout
        for t, message in sent:
            assert message.nodes[3].motor[0].target_ticks == 1234
            pulse = message.nodes[1].motor[1]
            elapsed_ms = (t - first_time) * 1000
            if pulse.mode == wire.MotorMode.pwm_pulse:
                assert pulse.pulse_ms <= 300 - elapsed_ms + 50  # ends when the first one would have (+ jitter)
            else:
                assert pulse.mode == wire.MotorMode.brake and elapsed_ms > 250
        assert sent[-1][1].nodes[1].motor[1].mode == wire.MotorMode.brake


def test_clearing_an_estop_never_resumes_the_last_command(pty):
    with FakeLead(pty) as lead, client(pty, keepalive_period=0.05) as bus:
        bus.send_motor_commands([MotorCommand(3, 0, MotorMode.POSITION, target_ticks=9000, max_duty=0.5)])
        wait_until(lambda: len(lead.messages(wire.JointCommands)) >= 3, 2, "keep-alives")
        bus.estop()
        bus.clear_estop()
        count = len(lead.messages(wire.JointCommands))
        time.sleep(0.3)
        assert len(lead.messages(wire.JointCommands)) == count


def test_leaving_the_block_by_an_exception_brakes_every_motor(pty):
    with FakeLead(pty) as lead:
        with pytest.raises(RuntimeError, match="control loop crashed"):
            with client(pty) as bus:
                bus.send_motor_commands([MotorCommand(1, 0, MotorMode.POSITION, target_ticks=500, max_duty=0.3)])
                raise RuntimeError("control loop crashed")
        last = wait_until(lambda: lead.messages(wire.JointCommands)[-1:] and
                          lead.messages(wire.JointCommands)[-1].nodes[0].motor[0].mode == wire.MotorMode.brake
                          and lead.messages(wire.JointCommands)[-1], 2, "the stop command")
        assert all(m.mode == wire.MotorMode.brake for node in last.nodes for m in node.motor)
        count = len(lead.messages(wire.JointCommands))
        time.sleep(0.3)
        assert len(lead.messages(wire.JointCommands)) == count  # closed: no keep-alive after exit


def test_after_a_reconnect_the_client_handshakes_again_and_forgets_the_last_command(tmp_path):
    path = tmp_path / "lead"
    first = Pty(link=path)
    with FakeLead(first) as lead, BusClient(str(path), keepalive_period=0.05) as bus:
        bus.send_motor_commands([MotorCommand(1, 0, MotorMode.POSITION, target_ticks=500, max_duty=0.3)])
        wait_until(lambda: len(lead.messages(wire.JointCommands)) >= 3, 2, "keep-alives")
        first.close()
        second = Pty(link=path)
        try:
            with FakeLead(second) as relead:
                wait_until(lambda: relead.messages(wire.Hello) and bus.hello.nonce == relead.messages(wire.Hello)[-1].nonce,
                           3, "the second handshake")
                time.sleep(0.3)
                assert not relead.messages(wire.JointCommands)  # the robot stays stopped until commanded
                bus.stop_motors()
                wait_until(lambda: relead.messages(wire.JointCommands), 2, "commands to the new lead")
        finally:
            second.close()
