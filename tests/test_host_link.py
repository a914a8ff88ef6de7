"""Serial link on a real pseudo-terminal: every frame read is delivered in order, corruption costs only
the frames it hits, sends from many threads never interleave, and the link comes back after the device
disappears and reappears at the same path."""

from __future__ import annotations

import threading
import time

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from host_bus_support import Pty, wait_until
from panovine import protocol as wire
from panovine.host.serial_link import RX, TX, LinkDown, LinkError, SerialLink


class Collector:
    def __init__(self) -> None:
        self.packets = []
        self.raw = []
        self.states = []
        self.lock = threading.Lock()

    def packet(self, received) -> None:
        with self.lock:
            self.packets.append(received)

    def raw_bytes(self, t, direction, data) -> None:
        with self.lock:
            self.raw.append((t, direction, data))

    def state(self, connected) -> None:
        self.states.append(connected)

    def cycles(self) -> list[int]:
        with self.lock:
            return [p.message.cycle for p in self.packets if isinstance(p.message, wire.BusSnapshot)]


def snapshot_frame(cycle: int) -> bytes:
    return wire.encode(wire.BusSnapshot(cycle=cycle, lead_time_us=cycle * 2000), sequence=cycle & 0xFF)


@pytest.fixture
def pty():
    p = Pty()
    yield p
    p.close()


@pytest.fixture
def link_on(pty):
    collector = Collector()
    link = SerialLink(str(pty.path), on_packet=collector.packet, on_raw=collector.raw_bytes, on_state=collector.state)
    with link:
        yield link, collector


@settings(max_examples=15, deadline=None)
@given(cuts=st.lists(st.integers(1, 600), min_size=0, max_size=40), count=st.integers(1, 60))
def test_every_frame_arrives_in_order_however_the_bytes_are_split(cuts, count):
    pty = Pty()
    collector = Collector()
    try:
        with SerialLink(str(pty.path), on_packet=collector.packet):
            stream = b"".join(snapshot_frame(c) for c in range(count))
            pos = 0
            for cut in cuts:
                pty.write(stream[pos:pos + cut])
                pos += cut
            pty.write(stream[pos:])
            wait_until(lambda: len(collector.cycles()) >= count, 5, f"{count} snapshots")
            assert collector.cycles() == list(range(count))
            times = [p.host_time for p in collector.packets]
            assert times == sorted(times)
    finally:
        pty.close()


def test_a_corrupt_byte_costs_only_the_frame_it_is_in(link_on, pty):
    link, collector = link_on
    frames = [bytearray(snapshot_frame(c)) for c in range(20)]
    frames[5][10] ^= 0x40  # bad CRC
    frames[11] = frames[11][:30] + frames[11][-1:]  # truncated: framing error
    pty.write(b"\x13\x37garbage\0" + b"".join(frames))  # the tail of a frame whose start was missed
    wait_until(lambda: 19 in collector.cycles(), 5, "the last snapshot")
    assert collector.cycles() == [c for c in range(20) if c not in (5, 11)]
    stats = link.decoder_stats
    assert stats.crc_errors + stats.framing_errors == 3  # the garbage prefix, the flipped bit, the truncation


def test_raw_listener_sees_every_byte_in_both_directions(link_on, pty):
    link, collector = link_on
    stream = b"".join(snapshot_frame(c) for c in range(50))
    pty.write(stream)
    wait_until(lambda: len(collector.cycles()) == 50, 5, "50 snapshots")
    sent = link.send(wire.GetStats())
    rx = b"".join(d for _, direction, d in collector.raw if direction == RX)
    tx = [d for _, direction, d in collector.raw if direction == TX]
    assert rx == stream
    assert tx == [wire.encode(wire.GetStats(), sequence=sent)]
    assert link.bytes_received == len(stream)


def test_sends_from_many_threads_arrive_whole_with_consecutive_sequence_numbers(link_on, pty):
    link, _ = link_on
    per_thread, threads = 150, 4
    total = per_thread * threads
    got: list[wire.Packet] = []
    decoder = wire.FrameDecoder()

    def drain() -> None:  # the lead's side reads while the host writes
        deadline = time.monotonic() + 5
        while len(got) < total and time.monotonic() < deadline:
            got.extend(decoder.feed(pty.read_available(0.01)))

    reader = threading.Thread(target=drain)
    reader.start()

    def sender(node: int) -> None:
        for i in range(per_thread):
            link.send(wire.PressureSetpoint(setpoint_mv=node * 1000 + i))

    workers = [threading.Thread(target=sender, args=(n,)) for n in range(threads)]
    for w in workers:
        w.start()
    for w in workers:
        w.join()
    reader.join()
    assert decoder.stats.crc_errors == decoder.stats.framing_errors == 0
    assert [p.sequence for p in got] == [i & 0xFF for i in range(total)]
    for node in range(threads):  # each thread's own frames stay in its order
        mine = [p.message.setpoint_mv for p in got if p.message.setpoint_mv // 1000 == node]
        assert mine == [node * 1000 + i for i in range(per_thread)]


def test_reconnects_when_the_device_disappears_and_comes_back(tmp_path):
    path = tmp_path / "lead"
    first = Pty(link=path)
    collector = Collector()
    with SerialLink(str(path), on_packet=collector.packet, on_state=collector.state) as link:
        first.write(b"".join(snapshot_frame(c) for c in range(10)) + snapshot_frame(10)[:20])  # unplugged mid-frame
        wait_until(lambda: len(collector.cycles()) == 10, 5, "frames before the unplug")
        first.close()
        path.unlink()
        wait_until(lambda: not link.connected, 5, "the link to notice the unplug")
        with pytest.raises(LinkDown):
            link.send(wire.GetStats())
        second = Pty(link=path)  # plugged back in: a new device node behind the same path
        try:
            wait_until(lambda: link.connected and link.connections == 2, 5, "the reconnect")
            second.write(snapshot_frame(11) + snapshot_frame(12))
            wait_until(lambda: 12 in collector.cycles(), 5, "frames after the reconnect")
            assert collector.cycles() == list(range(10)) + [11, 12]  # the cut frame did not merge into 11
            assert collector.states == [True, False, True]
            link.send(wire.GetStats())
            assert wire.FrameDecoder().feed(second.read_available(1.0))[0].type_id == wire.GetStats.TYPE_ID
        finally:
            second.close()


def test_open_errors_are_one_clear_line(tmp_path, pty):
    with pytest.raises(LinkError, match="no such port .*firmware-sim"):
        SerialLink(str(tmp_path / "missing")).open()
    regular = tmp_path / "file"
    regular.write_text("")
    with pytest.raises(LinkError, match="is not a serial port"):
        SerialLink(str(regular)).open()
    with SerialLink(str(pty.path)):
        with pytest.raises(LinkError, match="in use by another program"):
            SerialLink(str(pty.path)).open()


def test_close_is_prompt_and_idempotent(pty):
    link = SerialLink(str(pty.path)).open()
    start = time.monotonic()
    link.close()
    link.close()
    assert time.monotonic() - start < 0.5
    assert not link.connected
    with pytest.raises(LinkDown):
        link.send(wire.GetStats())
