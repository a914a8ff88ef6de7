"""Safety of the lead's host link and of a booting or flash-writing local, on the simulated bus (the real node
logic in virtual time): broadcast e-stop, refused broadcast sources, counters kept apart, the RS-485 driver
enable of a booting unit, and a config write that outlasts the run-time watchdog."""

from __future__ import annotations

import dataclasses

import pytest

from panovine import protocol as P
from panovine.firmware import SimBus

from test_firmware_bus import ALL, Host, all_present, joint_commands

BAUD = 2_000_000


def _driving(sim: SimBus) -> list[tuple[int, int]]:
    return [(unit, ch) for unit, ch, out in sim.motor_outputs() if not out.stopped]


def _stats(host: Host) -> P.BusStats:
    return host.request(P.GetStats(), P.BusStats)


@pytest.fixture
def host():
    with SimBus(nodes=6, seed=21) as sim:
        h = Host(sim)
        h.run_until(lambda: all_present(h), timeout=0.2)
        yield h


def test_broadcast_estop_stops_every_node_within_a_fraction_of_a_cycle_and_latches(host):
    sim = host.sim
    host.send(joint_commands(P.MotorMode.pwm_pulse, duty=3000, pulse_ms=60000))
    host.run_until(lambda: len(_driving(sim)) == 12, timeout=0.05, step=1e-4)
    cycle_s = 1 / (_stats(host).cycles / sim.now)
    sent_at = sim.now
    sim.host_write(P.encode(P.Estop(), destination=P.BROADCAST, sequence=200))
    took = host.run_until(lambda: not _driving(sim), timeout=0.01, step=10e-6)
    # NODE_ESTOP reaches all six at once, behind the at most two frames already queued on the forward pair;
    # node by node the last one would wait most of a cycle for its NODE_COMMAND.
    assert took < 0.4 * cycle_s, f"stopped {took * 1e6:.0f} us after the e-stop, cycle {cycle_s * 1e6:.0f} us"
    ack = [m for t, m in host.timed(P.Ack, since=sent_at) if m.acked_type == P.Estop.TYPE_ID]
    assert ack and ack[0].result == P.AckResult.ok
    # Latched: commands change nothing, every node reports the e-stop, until CLEAR_ESTOP.
    host.send(joint_commands(P.MotorMode.pwm_pulse, duty=3000, pulse_ms=60000))
    host.run(0.05)
    assert not _driving(sim)
    snap = host.last_snapshot()
    assert P.LeadStatus.estop in P.LeadStatus(snap.lead_status)
    assert all(P.NodeStatus.estop in P.NodeStatus(snap.nodes[n - 1].status) for n in ALL)
    host.request(P.ClearEstop(), P.Ack)
    host.run(0.02)
    assert not _driving(sim)  # clearing never resumes what moved before
    host.send(joint_commands(P.MotorMode.pwm_pulse, duty=3000, pulse_ms=60000))
    host.run_until(lambda: len(_driving(sim)) == 12, timeout=0.05, step=1e-4)


def test_a_frame_from_the_broadcast_address_is_refused_and_counted(host):
    sim = host.sim
    host.send(joint_commands(P.MotorMode.pwm_pulse, duty=3000, pulse_ms=60000))
    host.run(0.01)
    # Built by hand: the codec refuses to encode a broadcast source.
    body = bytes([P.PROTOCOL_VERSION, P.BROADCAST, P.LEAD, P.Estop.TYPE_ID, 7, 0])
    sim.host_write(P.cobs_encode(body + P.crc16(body).to_bytes(2, "little")) + b"\0")
    host.run(0.02)
    assert len(_driving(sim)) == 12  # not e-stopped by it
    stats = _stats(host)
    assert stats.host_broadcast_sources == 1
    assert stats.host_framing_errors == 0 and stats.host_unknown_types == 0


def test_host_link_counters_say_what_was_wrong(host):
    sim = host.sim

    def raw(version: int, type_id: int, payload: bytes) -> bytes:
        body = bytes([version, P.HOST, P.LEAD, type_id, 9, len(payload)]) + payload
        return P.cobs_encode(body + P.crc16(body).to_bytes(2, "little")) + b"\0"

    sim.host_write(raw(P.PROTOCOL_VERSION, 0x7E, b""))  # unknown message id
    sim.host_write(raw(P.PROTOCOL_VERSION + 1, P.GetStats.TYPE_ID, b""))  # another protocol version
    sim.host_write(raw(P.PROTOCOL_VERSION, P.PressureSetpoint.TYPE_ID, (20000).to_bytes(2, "little")))  # out of range
    sim.host_write(raw(P.PROTOCOL_VERSION, P.GetStats.TYPE_ID, b"\x01"))  # payload of the wrong size
    host.run(0.005)
    stats = _stats(host)
    assert (stats.host_unknown_types, stats.host_version_mismatches, stats.host_invalid_values,
            stats.host_framing_errors, stats.host_crc_errors) == (1, 1, 1, 1, 0)


@pytest.mark.parametrize("float_s, collides", [(0.3, True), (0.0, False)])
def test_a_booting_unit_with_a_floating_driver_enable_garbles_the_others(float_s, collides):
    """What DE low from reset (a pull-down, then the firmware's startup hook) saves the others from: a unit
    whose DE floats while it boots drives the shared return pair over everyone's reports."""
    with SimBus(nodes=6, seed=5) as sim:
        host = Host(sim)
        host.run_until(lambda: all_present(host), timeout=0.2)
        sim.set_de_float(4, float_s)
        sim.set_power(4, False)
        host.run(0.02)
        before = sim.bus_stats()
        powered_at = sim.now
        sim.set_power(4, True)
        host.run(0.25)  # within its boot (0.3 s), before its firmware runs
        after = sim.bus_stats()
        others = [n for n in ALL if n != 4]
        window = host.messages(P.BusSnapshot, since=powered_at + 0.01)
        everyone = sum(all(s.nodes[n - 1].present for n in others) for s in window) / len(window)
        collided = after.collided_bytes - before.collided_bytes
        assert after.corrupted_reports_accepted == 0  # the CRC catches every garbled report
        if collides:
            assert collided > 0 and everyone < 0.5, (collided, everyone)
        else:
            assert collided == 0 and everyone == 1.0, (collided, everyone)


def test_a_node_writing_its_confirmed_config_is_not_dropped_meanwhile(host):
    """About 8 ms of flash programming right after the confirming PONG: the lead waits it out instead of
    declaring the node lost and re-probing it (which would hide it from `bus scan` for a re-probe period)."""
    stored = host.request(P.Hello(nonce=1), P.HelloReply).nodes[3].config
    sent_at = host.sim.now
    ack = host.request(P.SetNodeConfig(node=4, config=dataclasses.replace(stored, stall_timeout_ms=777)), P.Ack,
                       timeout=0.1)
    assert ack.result == P.AckResult.ok
    assert host.sim.node_info(4).storage_busy_s > 0.005
    for _ in range(12):  # 60 ms
        assert host.request(P.Hello(nonce=2), P.HelloReply).nodes[3].present
        host.run(0.005)
    assert not any("lost" in log.text for log in host.messages(P.Log, since=sent_at))
    assert host.last_snapshot().nodes[3].present


def test_a_config_write_longer_than_the_watchdog_completes_without_a_reset():
    """Worst case of the Teensy's EEPROM emulation: every byte in use and every sector's log full, the flash at
    its datasheet maxima (400 ms erase, 3 ms program). One byte then blocks 616 ms, longer than the 500 ms
    watchdog, and the whole record for seconds; the node must not reset mid-write."""
    with SimBus(nodes=3, seed=9, flash_program_s=3e-3, flash_erase_s=0.4) as sim:
        host = Host(sim)
        host.run_until(lambda: all_present(host, (1, 2, 3)), timeout=0.2)
        sim.fill_flash(2)
        host.send(joint_commands(P.MotorMode.pwm_pulse, duty=3000, pulse_ms=60000))
        host.run(0.01)
        stored = host.request(P.Hello(nonce=1), P.HelloReply).nodes[1].config
        ack = host.request(P.SetNodeConfig(node=2, config=dataclasses.replace(stored, address=5)), P.Ack, timeout=0.1)
        assert ack.result == P.AckResult.ok
        host.run(0.1)  # inside the write
        assert sim.node_info(2).storage_erases >= 1
        assert not any(unit == 2 for unit, _ in _driving(sim)), "motors left running through a blocking write"
        host.run_until(lambda: host.last_snapshot().nodes[4].present
                       and not host.last_snapshot().nodes[4].status & P.NodeStatus.default_address, timeout=8.0,
                       step=5e-3)
        info = sim.node_info(2)
        assert info.storage_busy_s > 0.5  # longer than the run-time watchdog
        assert info.storage_erases == 5  # the record spans 5 of the 15 sectors
        assert info.boots == 1 and info.reset_cause == P.ResetCause.power_on
        assert info.address == 5
        sim.set_power(2, False)  # and it is all there after a power cycle
        host.run(0.05)
        sim.set_power(2, True)
        host.run_until(lambda: host.last_snapshot().nodes[4].present, timeout=1.0, step=5e-3)
        assert sim.node_info(2).address == 5
