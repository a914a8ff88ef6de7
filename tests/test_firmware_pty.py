"""`panovine firmware-sim` end to end: the simulated lead behind a real pseudo-terminal, opened with pyserial and
spoken to with the Python codec, exactly as the host library talks to the robot's USB serial port."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import termios
import threading
import time

import pytest
import serial

from panovine import protocol as P
from panovine.firmware import PtyLink, SimBus, build_native, run
from panovine.firmware.pty_link import MAX_CATCH_UP_S

CLI = [sys.executable, "-c", "import sys; from panovine.app.cli import main; sys.exit(main())", "firmware-sim"]


def _wait_for(predicate, timeout: float, what: str):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(0.01)
    raise AssertionError(f"no {what} within {timeout} s")


@pytest.fixture
def firmware_sim(tmp_path):
    build_native()  # so the subprocess finds the library built
    link = tmp_path / "panovine-lead"
    proc = subprocess.Popen([*CLI, "--nodes", "6", "--link", str(link)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        _wait_for(lambda: link.is_symlink() or proc.poll() is not None, 60, "pty link")
        assert proc.poll() is None, proc.stderr.read()
        yield proc, link
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            proc.wait(timeout=10)


def test_handshake_and_snapshots_over_the_pty(firmware_sim):
    proc, link = firmware_sim
    decoder = P.FrameDecoder()
    received: list[P.Packet] = []
    with serial.Serial(str(link), timeout=0.05) as port:
        port.reset_input_buffer()
        port.write(P.encode(P.Hello(nonce=0x5EED)))

        def hello_reply():
            received.extend(decoder.feed(port.read(4096)))
            return [p.message for p in received if isinstance(p.message, P.HelloReply)]

        reply = _wait_for(hello_reply, 5, "HELLO_REPLY")[0]
        assert reply.schema_hash == P.SCHEMA_HASH
        assert reply.nonce == 0x5EED
        received.clear()

        def snapshots():
            received.extend(decoder.feed(port.read(4096)))
            snaps = [p.message for p in received if isinstance(p.message, P.BusSnapshot)]
            return snaps if len(snaps) >= 100 else None

        # Real-time pacing gives ~600 cycles/s: 100 snapshots in ~0.2 s, later on a loaded machine.
        snaps = _wait_for(snapshots, 10, "100 BUS_SNAPSHOTs")
    assert all(b.cycle > a.cycle for a, b in zip(snaps, snaps[1:]))
    assert all(node.present for node in snaps[-1].nodes)
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(timeout=10) == 0
    assert not os.path.lexists(link)  # the link is removed on the way out


def test_fast_run_for_a_duration_exits_by_itself(tmp_path):
    build_native()
    link = tmp_path / "lead"
    proc = subprocess.run([*CLI, "--link", str(link), "--fast", "--duration", "0.3", "--quiet"],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert not os.path.lexists(link)


@pytest.mark.parametrize("args, message", [
    (["--nodes", "9"], "argument --nodes: must be in [1, 6], got 9"),
    (["--error-rate", "2"], "argument --error-rate: must be in [0, 1], got 2"),
])
def test_bad_arguments_are_one_line_errors(tmp_path, args, message):
    proc = subprocess.run([*CLI, "--link", str(tmp_path / "x"), *args], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2  # usage
    assert message in proc.stderr and len(proc.stderr.strip().splitlines()) == 1


def test_refuses_to_replace_a_regular_file(tmp_path):
    build_native()
    taken = tmp_path / "taken"
    taken.write_text("not a pty")
    proc = subprocess.run([*CLI, "--link", str(taken), "--fast", "--duration", "0.1"], capture_output=True,
                          text=True, timeout=60)
    assert proc.returncode == 2  # a --link that names someone else's file: usage
    assert "not a symlink" in proc.stderr
    assert taken.read_text() == "not a pty"


def test_a_late_client_is_not_buried_in_stale_snapshots(tmp_path):
    from panovine.firmware import PtyLink, SimBus

    with SimBus(nodes=6) as sim, PtyLink(sim, tmp_path / "lead") as link:
        for _ in range(200):  # 2 s of snapshots (about 250 kB) with nobody reading
            sim.advance(0.01)
            link.pump()
        with serial.Serial(str(tmp_path / "lead"), timeout=0) as port:
            port.write(P.encode(P.Hello(nonce=77)))
            decoder, stale_bytes, reply = P.FrameDecoder(), 0, None
            for _ in range(2000):
                sim.advance(1e-4)
                link.pump()
                data = port.read(65536)
                for packet in decoder.feed(data):
                    if isinstance(packet.message, P.HelloReply):
                        reply = packet.message
                if reply is not None:
                    break
                stale_bytes += len(data)
    assert reply is not None and reply.nonce == 77
    assert stale_bytes < 64 * 1024  # what a real lead's USB buffer would hold, not seconds of backlog
    assert link.bytes_dropped > 100_000


def test_real_time_pacing_after_a_stall_runs_late_instead_of_racing_through_the_backlog():
    with SimBus(nodes=1, seed=2) as sim, PtyLink(sim) as link:
        stop = threading.Event()
        after_stall: list[tuple[float, float]] = []  # (wall, virtual seconds done) once the stall is over
        stall: dict[str, float] = {}

        def on_step(done: float) -> None:
            if not stall and done >= 0.05:
                stall["virtual"] = done
                time.sleep(0.4)  # the process gets no CPU for 0.4 s
                stall["wall"] = time.monotonic()
            elif stall:
                after_stall.append((time.monotonic(), done))
                if after_stall[-1][0] - stall["wall"] > 0.2:
                    stop.set()

        run(link, realtime=True, stop=stop, on_step=on_step)
    assert after_stall
    # Virtual time never gets further ahead of the wall clock (since the stall) than the catch-up allowance
    # plus one catch-up chunk, so the host never sees 0.4 s of bus traffic in one burst.
    for wall, done in after_stall:
        assert done - stall["virtual"] <= (wall - stall["wall"]) + MAX_CATCH_UP_S + 0.011


def _late_client_reads(link: PtyLink, flush: bool) -> tuple[P.DecoderStats, list[int]]:
    """Open the terminal after a while of nobody reading (discarding what it holds if `flush`, as the host
    library does) and read until the backlog is drained: the decoder's counters and the snapshot cycles."""
    fd = os.open(link.device, os.O_RDONLY | os.O_NOCTTY | os.O_NONBLOCK)
    decoder = P.FrameDecoder()
    packets: list[P.Packet] = []
    try:
        if flush:
            termios.tcflush(fd, termios.TCIFLUSH)
        while True:  # pump() refills the terminal from the backlog at once
            link.pump()
            try:
                packets += decoder.feed(os.read(fd, 65536))
            except BlockingIOError:
                break  # nothing left
    finally:
        os.close(fd)
    return decoder.stats, [p.message.cycle for p in packets if isinstance(p.message, P.BusSnapshot)]


def test_a_client_that_reads_late_misses_whole_snapshots_never_parts_of_one():
    with SimBus(nodes=6, seed=3) as sim, PtyLink(sim) as link:
        def nobody_reads() -> None:  # 1.5 s of snapshots: more than the terminal and the backlog hold
            dropped = link.bytes_dropped
            for _ in range(1500):
                sim.advance(1e-3)
                link.pump()
            assert link.bytes_dropped > dropped

        nobody_reads()
        stats, cycles = _late_client_reads(link, flush=False)
        nobody_reads()
        fresh, fresh_cycles = _late_client_reads(link, flush=True)
    assert stats.crc_errors == stats.framing_errors == stats.overruns == 0  # no frame was cut
    assert len(cycles) > 50 and cycles[0] == 0
    assert cycles == sorted(cycles) and len(cycles) < cycles[-1] + 1  # some whole snapshots were dropped
    # With the terminal's content discarded, only the frame it held the start of is cut, and what follows
    # has no gap: the snapshots dropped were all older than the ones kept.
    assert fresh.crc_errors + fresh.framing_errors <= 1
    assert len(fresh_cycles) > 50 and fresh_cycles == list(range(fresh_cycles[0], fresh_cycles[0] + len(fresh_cycles)))
