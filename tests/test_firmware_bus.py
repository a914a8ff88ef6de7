"""The lead and local firmware on the simulated RS-485 bus (panovine.firmware.SimBus), seen from the host.

Every test drives the real node logic through the host link with the Python codec, as the host library will.
"""

from __future__ import annotations

import dataclasses

import pytest
from hypothesis import given, settings, strategies as st

from panovine import protocol as P
from panovine.firmware import SimBus

ALL = (1, 2, 3, 4, 5, 6)


class Host:
    """The host end of the lead's USB serial: sends messages, timestamps everything the lead sends back."""

    def __init__(self, sim: SimBus):
        self.sim = sim
        self.decoder = P.FrameDecoder()
        self.sequence = 0
        self.received: list[tuple[float, P.Packet]] = []

    def send(self, message) -> int:
        seq = self.sequence
        self.sim.host_write(P.encode(message, sequence=seq))
        self.sequence = (seq + 1) % 256
        return seq

    def pump(self) -> list[P.Packet]:
        packets = self.decoder.feed(self.sim.host_read())
        self.received += [(self.sim.now, p) for p in packets]
        return packets

    def run(self, seconds: float, step: float = 1e-3) -> None:
        end = self.sim.now + seconds
        while self.sim.now < end - 1e-12:
            self.sim.advance(min(step, end - self.sim.now))
            self.pump()

    def run_until(self, predicate, timeout: float, step: float = 1e-3) -> float:
        """Advance until predicate() is true; returns the virtual time it took."""
        start = self.sim.now
        while not predicate():
            assert self.sim.now - start < timeout, f"not within {timeout} s"
            self.sim.advance(step)
            self.pump()
        return self.sim.now - start

    def messages(self, cls, since: float = 0.0) -> list:
        return [p.message for t, p in self.received if t >= since and isinstance(p.message, cls)]

    def timed(self, cls, since: float = 0.0) -> list[tuple[float, object]]:
        return [(t, p.message) for t, p in self.received if t >= since and isinstance(p.message, cls)]

    def last_snapshot(self) -> P.BusSnapshot:
        return self.messages(P.BusSnapshot)[-1]

    def request(self, message, reply_cls, timeout: float = 0.05, match=lambda reply: True):
        """Sends and waits for the first reply of reply_cls (that `match` accepts) received after it."""
        sent_at = self.sim.now
        self.send(message)
        replies = lambda: [m for t, m in self.timed(reply_cls) if t > sent_at and match(m)]  # noqa: E731
        self.run_until(replies, timeout)
        return replies()[0]

    def bus_config(self) -> P.BusConfig:
        """The lead's current bus settings, read back through the handshake."""
        return self.request(P.Hello(nonce=0xC0F1), P.HelloReply, match=lambda r: r.nonce == 0xC0F1).config

    def set_config(self, **changes) -> P.Ack:
        """SET_CONFIG with the current settings and these fields changed; returns the lead's ACK."""
        config = dataclasses.replace(self.bus_config(), **changes)
        return self.request(P.SetConfig(config=config), P.Ack)


def joint_commands(mode: P.MotorMode, *, duty: int = 0, pulse_ms: int = 0, target: int = 0, max_duty: int = 10000):
    command = P.MotorCommand(mode=mode, duty=duty, pulse_ms=pulse_ms, target_ticks=target, max_duty=max_duty)
    return P.JointCommands(nodes=[P.NodeMotors(motor=[command, command]) for _ in ALL])


def all_present(host: Host, nodes=ALL) -> bool:
    """The last snapshot has a fresh report from every node in `nodes`."""
    snaps = host.messages(P.BusSnapshot)
    return bool(snaps) and all(snaps[-1].nodes[n - 1].present and snaps[-1].nodes[n - 1].age_us < 10_000 for n in nodes)


@pytest.fixture
def sim():
    with SimBus(nodes=6, seed=7) as s:
        yield s


@pytest.fixture
def host(sim):
    h = Host(sim)
    h.run_until(lambda: all_present(h), timeout=0.2)
    return h


def test_handshake_reports_schema_firmware_and_nodes(host):
    reply = host.request(P.Hello(nonce=0xBEEF), P.HelloReply)
    assert reply.schema_hash == P.SCHEMA_HASH == host.sim.schema_hash
    assert reply.nonce == 0xBEEF
    assert reply.protocol_version == P.PROTOCOL_VERSION
    assert reply.node_count == 6
    assert reply.reset_cause == P.ResetCause.power_on
    assert reply.config == P.BusConfig(cycle_period_us=0, slot_timeout_us=150, node_command_timeout_ms=200,
                                       host_timeout_ms=250, enabled_mask=0x3F, stats_period_ms=1000,
                                       reprobe_period_ms=100, bus_baud=2_000_000)  # the firmware defaults
    assert all(info.present and info.schema_hash == P.SCHEMA_HASH for info in reply.nodes)
    # Each node's stored settings from its PONG: a fresh local has no stored config, so the build defaults.
    assert [info.config.address for info in reply.nodes] == list(ALL)
    assert all(info.config == P.NodeConfigData(address=info.config.address, command_timeout_ms=200,
                                               position_deadband_ticks=20,
                                               position_gain=pytest.approx(0.0005, rel=1e-6),  # an f32
                                               stall_timeout_ms=1000, encoder_jump_limit=512)
               for info in reply.nodes)


def test_set_config_is_read_back_field_by_field(host):
    assert host.set_config(cycle_period_us=4000, slot_timeout_us=300, host_timeout_ms=500, stats_period_ms=0,
                           reprobe_period_ms=200, enabled_mask=0x1F).result == P.AckResult.ok
    config = host.bus_config()
    assert (config.cycle_period_us, config.slot_timeout_us, config.host_timeout_ms, config.stats_period_ms,
            config.reprobe_period_ms, config.enabled_mask) == (4000, 300, 500, 0, 200, 0x1F)
    assert (config.node_command_timeout_ms, config.bus_baud) == (200, 2_000_000)  # untouched


def test_six_nodes_every_cycle_complete_and_never_two_drivers(host):
    before = host.sim.bus_stats()
    since = host.sim.now
    host.run(0.5)
    after = host.sim.bus_stats()
    cycles = after.cycles - before.cycles
    assert cycles > 250  # > 500 Hz
    assert after.complete_cycles - before.complete_cycles == cycles
    # (cycles overlap: a window's edges may cut one cycle's reports)
    assert abs(after.reports_accepted - before.reports_accepted - 6 * cycles) <= 6
    assert after.collisions == 0 and after.collided_bytes == 0 and after.max_drivers == 1
    snaps = host.messages(P.BusSnapshot, since)
    assert [s.cycle for s in snaps] == list(range(snaps[0].cycle, snaps[0].cycle + len(snaps)))  # none dropped
    assert all(node.present and node.age_us < 2000 for s in snaps for node in s.nodes)


def test_snapshots_are_stamped_with_the_lead_clock_which_wraps_in_the_first_second(host):
    host.run(0.8)  # the lead's clock starts half a second before its 32-bit microsecond counter wraps
    offset = host.sim.lead_clock - host.sim.now
    stamped = host.timed(P.BusSnapshot)
    # each snapshot reached the host soon after the lead stamped it (one frame at the USB link's rate)
    delays_us = [(round((t + offset) * 1e6) - s.lead_time_us) % 2**32 for t, s in stamped]
    assert max(delays_us) < 2000
    assert any(s.lead_time_us > 2**32 - 100_000 for _, s in stamped) and stamped[-1][1].lead_time_us < 400_000


def test_dead_node_is_missing_at_once_and_the_others_keep_their_rate(host):
    sim = host.sim
    assert host.set_config(cycle_period_us=2000).result == P.AckResult.ok
    host.run(0.1)
    reports = lambda: [sim.node_info(n).reports_sent for n in ALL]  # noqa: E731
    r0 = reports()
    host.run(0.3)
    rate_before = [(b - a) / 0.3 for a, b in zip(r0, reports())]
    sim.set_power(3, False)
    off_at = sim.now
    host.run_until(lambda: not host.last_snapshot().nodes[2].present, timeout=0.01, step=20e-6)
    # Missing in the snapshot of the first cycle that polled it: within a cycle period plus its slot timeouts.
    assert sim.now - off_at <= 2e-3 + 3 * 200e-6
    r1 = reports()
    host.run(0.3)
    rate_after = [(b - a) / 0.3 for a, b in zip(r1, reports())]
    for n in (1, 2, 4, 5, 6):
        assert rate_before[n - 1] == pytest.approx(500, rel=0.02)
        assert rate_after[n - 1] == pytest.approx(rate_before[n - 1], rel=0.02)
    stats = host.request(P.GetStats(), P.BusStats)
    assert stats.nodes[2].timeouts >= 3
    # Only the cycles that still retried it ran long; re-probing it later fits in the period.
    assert stats.cycle_overruns <= 3


def test_dead_node_as_fast_as_possible_the_others_get_faster(host):
    sim = host.sim
    r0 = [sim.node_info(n).reports_sent for n in ALL]
    host.run(0.2)
    before = [sim.node_info(n).reports_sent - r for n, r in zip(ALL, r0)]
    sim.set_mute(4, True)
    muted_at = sim.now
    host.run(0.05)
    r1 = [sim.node_info(n).reports_sent for n in ALL]
    host.run(0.2)
    after = [sim.node_info(n).reports_sent - r for n, r in zip(ALL, r1)]
    for n in (1, 2, 3, 5, 6):
        assert after[n - 1] > before[n - 1] * 1.1
    assert not host.last_snapshot().nodes[3].present
    assert [log.text for log in host.messages(P.Log, muted_at) if log.node == 4] == ["node lost: re-probing"]


def test_a_node_dying_in_mid_report_costs_the_next_node_nothing(host):
    # Powered off at phases across its report: the lead reads the next node's answer into the dead node's
    # slot, gives up on both, and must then wait for that answer to end before granting the retry (else
    # every later reply of the cycle is read one slot late and the next node misses the cycle).
    sim = host.sim

    def next_snapshot(step: float) -> P.BusSnapshot:
        for _ in range(round(0.01 / step)):  # within 10 ms: a cycle takes under 2 ms
            sim.advance(step)
            snapshots = [p.message for p in host.pump() if isinstance(p.message, P.BusSnapshot)]
            if snapshots:
                return snapshots[-1]
        raise AssertionError("no BUS_SNAPSHOT within 10 ms")

    for offset_us in range(500, 800, 25):  # node 3's report and the gaps around it
        for _ in range(150):  # within 1.5 s the node powered on at the end of the last round has rejoined
            if all(n.present for n in next_snapshot(10e-3).nodes):
                break
        else:
            raise AssertionError("node 3 did not rejoin within 1.5 s")
        next_snapshot(10e-6)  # a cycle ends: node 3 reports about 0.6 ms into the next one
        sim.advance(offset_us * 1e-6)
        sim.set_power(3, False)
        while (first_without := next_snapshot(20e-6)).nodes[2].present:
            pass
        assert [n.present for n in first_without.nodes] == [True, True, False, True, True, True], offset_us
        sim.set_power(3, True)


def test_rebooted_node_rejoins_within_a_second(host):
    sim = host.sim
    sim.set_power(2, False)
    host.run(0.3)
    assert not host.last_snapshot().nodes[1].present
    sim.set_power(2, True)
    took = host.run_until(lambda: host.last_snapshot().nodes[1].present, timeout=1.0)
    assert took < 1.0
    snap = host.last_snapshot().nodes[1]
    assert snap.status & P.NodeStatus.booted
    reply = host.request(P.Hello(nonce=1), P.HelloReply)
    assert reply.nodes[1].reset_cause == P.ResetCause.power_on
    assert sim.node_info(2).boots == 2


def test_hung_node_is_reset_by_its_watchdog_and_reports_why(host):
    sim = host.sim
    sim.set_hang(5, True)
    host.run_until(lambda: sim.node_info(5).boots == 2, timeout=0.9)  # 0.5 s watchdog, 0.3 s boot
    sim.set_hang(5, False)
    host.run_until(lambda: host.last_snapshot().nodes[4].present, timeout=1.0)
    assert sim.node_info(5).reset_cause == P.ResetCause.watchdog
    assert host.request(P.Hello(nonce=2), P.HelloReply).nodes[4].reset_cause == P.ResetCause.watchdog


def _driving(sim: SimBus) -> list[bool]:
    return [not out.stopped for _, _, out in sim.motor_outputs()]


def test_host_silence_stops_every_motor_within_the_host_timeout(host):
    sim = host.sim
    for _ in range(6):  # teleop at 50 Hz: 60 s pulses at half duty
        host.run(0.02)
        host.send(joint_commands(P.MotorMode.pwm_pulse, duty=5000, pulse_ms=60000))
    silent_at = sim.now  # the last command
    host.run(0.01)
    assert all(_driving(sim))
    assert all(out.duty == 0.5 for _, _, out in sim.motor_outputs())
    host.run_until(lambda: not any(_driving(sim)), timeout=0.4, step=0.25e-3)
    took = sim.now - silent_at
    assert 0.249 <= took <= 0.250 + 0.003  # the 250 ms host timeout, plus at most one cycle to reach the nodes
    assert host.last_snapshot().lead_status & P.LeadStatus.host_timeout
    assert host.request(P.GetStats(), P.BusStats).host_timeouts == 1


def test_lead_silence_stops_a_local_within_the_command_timeout(host):
    sim = host.sim
    command = joint_commands(P.MotorMode.pwm_pulse, duty=-4000, pulse_ms=60000)
    host.send(command)
    host.run(0.02)
    assert all(_driving(sim))
    sim.set_drop_rate("forward", 1.0)  # the forward pair is cut: the locals hear nothing
    cut_at = sim.now
    next_send = cut_at
    while any(_driving(sim)):  # the host keeps commanding, so only the locals' own timeout can act
        assert sim.now - cut_at < 0.4
        if sim.now >= next_send:
            host.send(command)
            next_send += 0.02
        host.run(0.25e-3, step=0.25e-3)
    took = sim.now - cut_at
    assert 0.197 <= took <= 0.2005  # 200 ms after the last command a node received (< 1 cycle before the cut)
    info = sim.node_info(1)
    assert info.status & P.NodeStatus.command_timeout
    assert info.counters["command_timeouts"] == 1
    sim.set_drop_rate("forward", 0.0)
    host.send(command)
    host.run_until(lambda: all(_driving(sim)), timeout=0.5)


@pytest.mark.parametrize("fault", ["corrupted", "dropped"])
def test_byte_errors_on_both_pairs_never_accept_a_corrupted_report(host, fault):
    sim = host.sim
    for pair in ("forward", "return"):
        (sim.set_byte_error_rate if fault == "corrupted" else sim.set_drop_rate)(pair, 1e-3)
    before = sim.bus_stats()
    host.run(2.0, step=5e-3)
    after = sim.bus_stats()
    cycles = after.cycles - before.cycles
    hit = getattr(after, f"return_{fault}") - getattr(before, f"return_{fault}")
    assert hit > 100  # errors really happened
    assert after.corrupted_reports_accepted == 0
    assert after.collisions == 0 and after.max_drivers == 1  # a garbled reply never makes the lead grant early
    assert (after.complete_cycles - before.complete_cycles) / cycles >= 0.95
    assert all_present(host)
    assert not [log for log in host.messages(P.Log) if "lost" in log.text]
    stats = host.request(P.GetStats(), P.BusStats)
    assert sum(n.crc_errors + n.framing_errors for n in stats.nodes) > 0
    assert sum(n.node.crc_errors for n in stats.nodes) > 0  # the locals count theirs too


def test_stuck_driver_collides_and_the_bus_recovers(host):
    sim = host.sim
    sim.set_stuck_driver(2, True)
    host.run(0.2)
    stats = sim.bus_stats()
    assert stats.collisions > 0 and stats.collided_bytes > 0
    assert stats.corrupted_reports_accepted == 0
    # Only the stuck node itself still gets its reports through: it is the one driving.
    assert [n.present for n in host.last_snapshot().nodes] == [False, True, False, False, False, False]
    sim.set_stuck_driver(2, False)
    host.run_until(lambda: all_present(host), timeout=1.0)


def test_position_mode_converges_on_the_builtin_plant(host):
    sim = host.sim
    host.send(joint_commands(P.MotorMode.position, target=6000, max_duty=8000))
    for _ in range(30):  # the host keeps its commands fresh (host watchdog)
        host.run(0.05)
        host.send(joint_commands(P.MotorMode.position, target=6000, max_duty=8000))
    snap = host.last_snapshot()
    for node in snap.nodes:
        assert node.status & P.NodeStatus.motor0_on_target and node.status & P.NodeStatus.motor1_on_target
        assert all(abs(t - 6000) <= 30 for t in node.encoder_ticks)
        assert node.applied_duty == [0, 0]
    angle = sim.node_info(1).shaft_angle[0]
    assert angle == pytest.approx(6000 / 4096 * 2 * 3.141592653589793, abs=0.06)


def test_plant_hooks_encoders_imu_and_pressure(host):
    sim = host.sim
    sim.set_encoder_volts(3, 0, 1.65)  # half a turn
    sim.set_imu_quaternion(3, 0.5, 0.5, 0.5, 0.5)
    sim.set_pressure_feedback_volts(2.5)
    host.send(P.PressureSetpoint(setpoint_mv=4000))
    host.run(0.1)
    snap = host.last_snapshot()
    assert abs(snap.nodes[2].encoder_raw[0] - 2048) <= 4
    assert snap.nodes[2].imu_quat == [8192, 8192, 8192, 8192]
    assert snap.pressure_setpoint_mv == 4000
    assert sim.pressure_setpoint_volts == pytest.approx(4.0, abs=0.003)
    assert snap.pressure_feedback_mv == pytest.approx(2500, abs=3)
    sim.set_imu_present(3, False)
    host.run(0.1)
    assert host.last_snapshot().nodes[2].status & P.NodeStatus.imu_fault
    assert host.last_snapshot().nodes[2].imu_quat == [8192, 8192, 8192, 8192]  # the last good one


def test_estop_latches_until_cleared(host):
    sim = host.sim
    host.send(joint_commands(P.MotorMode.pwm_pulse, duty=3000, pulse_ms=60000))
    host.run(0.01)
    assert all(_driving(sim))
    ack = host.request(P.Estop(), P.Ack)
    assert ack.acked_type == 0x06 and ack.result == P.AckResult.ok
    host.run(0.005)
    assert not any(_driving(sim))
    assert all(n.status & P.NodeStatus.estop for n in host.last_snapshot().nodes)
    host.send(joint_commands(P.MotorMode.pwm_pulse, duty=3000, pulse_ms=60000))
    host.run(0.01)
    assert not any(_driving(sim))
    assert host.request(P.ClearEstop(), P.Ack).result == P.AckResult.ok
    host.send(joint_commands(P.MotorMode.pwm_pulse, duty=3000, pulse_ms=60000))
    host.run(0.01)
    assert all(_driving(sim))


def test_baud_change_locals_follow(host):
    sim = host.sim
    ack = host.set_config(slot_timeout_us=100, stats_period_ms=0, reprobe_period_ms=50, bus_baud=6_000_000)
    assert ack.result == P.AckResult.ok
    host.run_until(lambda: all_present(host) and all(sim.node_info(n).baud == 6_000_000 for n in ALL), timeout=2.5)
    before = sim.bus_stats().cycles
    host.run(0.1)
    assert (sim.bus_stats().cycles - before) / 0.1 > 1500
    assert host.bus_config().bus_baud == 6_000_000
    with pytest.raises(P.ProtocolValueError, match="bus_baud = 2500000 is not one of the allowed values"):
        host.set_config(bus_baud=2_500_000)  # the host refuses what the spec does not allow...
    # ... and so does the lead, when a frame carries it all the same (its payload patched after encoding)
    payload = bytearray(P.encode_payload(P.SetConfig(config=host.bus_config())))
    payload[-4:] = (2_500_000).to_bytes(4, "little")  # bus_baud is the last field of BusConfig
    body = bytes([P.PROTOCOL_VERSION, P.HOST, P.LEAD, P.SetConfig.TYPE_ID, 200, len(payload)]) + payload
    sent_at = host.sim.now
    host.sim.host_write(P.cobs_encode(body + P.crc16(body).to_bytes(2, "little")) + b"\0")
    acks = lambda: [m for t, m in host.timed(P.Ack) if t > sent_at and m.acked_sequence == 200]  # noqa: E731
    host.run_until(acks, 0.05)
    assert acks()[0].result == P.AckResult.invalid_argument
    assert host.bus_config().bus_baud == 6_000_000  # refused: nothing applied


def test_set_node_config_moves_a_unit_to_a_free_address():
    with SimBus(nodes=5, seed=3) as sim:
        host = Host(sim)
        host.run_until(lambda: all_present(host, (1, 2, 3, 4, 5)), timeout=0.2)
        stored = host.request(P.Hello(nonce=4), P.HelloReply).nodes[2].config
        assert stored.address == 3
        config = dataclasses.replace(stored, address=6, stall_timeout_ms=2500)
        taken = host.request(P.SetNodeConfig(node=3, config=dataclasses.replace(config, address=4)), P.Ack)
        assert taken.result == P.AckResult.invalid_argument
        ack = host.request(P.SetNodeConfig(node=3, config=config), P.Ack, timeout=0.1)
        assert ack.result == P.AckResult.ok
        host.run(0.05)
        snap = host.last_snapshot()
        assert snap.nodes[5].present and not snap.nodes[2].present
        assert not snap.nodes[5].status & P.NodeStatus.default_address
        assert sim.node_info(3).address == 6
        reply = host.request(P.Hello(nonce=5), P.HelloReply)
        assert reply.nodes[5].present and reply.nodes[5].config == config
        assert not reply.nodes[2].present
        sim.set_power(3, False)  # stored: it comes back at 6 after a power cycle
        host.run(0.1)
        sim.set_power(3, True)
        host.run_until(lambda: host.last_snapshot().nodes[5].present, timeout=1.0)
        assert sim.node_info(3).address == 6


def test_command_timeout_from_set_config_reaches_the_nodes(host):
    sim = host.sim
    assert host.set_config(node_command_timeout_ms=50).result == P.AckResult.ok
    host.run(0.05)
    reply = host.request(P.Hello(nonce=3), P.HelloReply)
    assert reply.config.node_command_timeout_ms == 50
    assert all(info.present for info in reply.nodes)
    # The lead stored the new timeout in every node; the PONG that confirmed it is what HELLO_REPLY shows.
    assert all(info.config.command_timeout_ms == 50 and info.config.stall_timeout_ms == 1000 for info in reply.nodes)
    host.send(joint_commands(P.MotorMode.pwm_pulse, duty=2000, pulse_ms=60000))
    host.run(0.01)
    sim.set_drop_rate("forward", 1.0)
    took = host.run_until(lambda: not any(_driving(sim)), timeout=0.2, step=0.5e-3)
    assert took <= 0.052


# ---- properties ---------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def shared_host():
    with SimBus(nodes=6, seed=11) as sim:
        h = Host(sim)
        h.run_until(lambda: all_present(h), timeout=0.2)
        yield h


motor_commands = st.builds(
    P.MotorCommand,
    mode=st.sampled_from([P.MotorMode.coast, P.MotorMode.brake, P.MotorMode.pwm_pulse]),
    duty=st.integers(-10000, 10000),
    pulse_ms=st.integers(50, 60000),
    target_ticks=st.integers(-2**31, 2**31 - 1),
    max_duty=st.integers(0, 10000),
)


@settings(max_examples=25, deadline=None)
@given(st.lists(st.lists(motor_commands, min_size=2, max_size=2), min_size=6, max_size=6))
def test_every_joint_command_reaches_its_motor(shared_host, commands):
    host, sim = shared_host, shared_host.sim
    host.send(P.JointCommands(nodes=[P.NodeMotors(motor=pair) for pair in commands]))
    host.run(0.004, step=0.5e-3)  # two cycles
    for unit in ALL:
        for channel in (0, 1):
            cmd, out = commands[unit - 1][channel], sim.motor_output(unit, channel)
            if cmd.mode == P.MotorMode.coast:
                assert out.asleep
            elif cmd.mode == P.MotorMode.brake or cmd.duty == 0:
                assert not out.asleep and out.duty == 0
            else:
                assert out.signed_duty == pytest.approx(cmd.duty / 10000)


@settings(max_examples=25, deadline=None)
@given(st.binary(min_size=0, max_size=600), st.integers(0, 2**32 - 1))
def test_line_noise_on_the_host_link_never_stops_the_lead(shared_host, noise, nonce):
    host = shared_host
    host.sim.host_write(noise)
    # A noise tail without a delimiter may swallow the first frame after it, never the second.
    host.send(P.Hello(nonce=nonce))
    reply = host.request(P.Hello(nonce=nonce), P.HelloReply, timeout=0.01, match=lambda r: r.nonce == nonce)
    assert reply.schema_hash == P.SCHEMA_HASH
    assert all_present(host)
