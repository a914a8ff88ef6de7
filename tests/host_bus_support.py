"""Helpers for the host link and bus-client tests: a pseudo-terminal the host opens like a USB port, and
a scripted lead on its master side that answers the way the firmware's lead does (HELLO, ACK, snapshot
stream). End-to-end tests use the real `panovine firmware-sim` instead (tests/test_host_e2e.py)."""

from __future__ import annotations

import dataclasses
import os
import select
import threading
import time
import tty
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

from panovine import protocol as wire


def wait_until(condition: Callable[[], Any], timeout: float, what: str) -> Any:
    """Poll `condition` until it returns something truthy; AssertionError naming `what` after `timeout`."""
    deadline = time.monotonic() + timeout
    while True:
        value = condition()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout:g} s waiting for {what}")
        time.sleep(0.005)


class Pty:
    """A pseudo-terminal: the test holds the master, the host opens `path` (a symlink to the slave)."""

    def __init__(self, link: Path | None = None):
        self.master, slave = os.openpty()
        tty.setraw(slave)  # no echo or line editing before the host opens it
        self.slave_name = os.ttyname(slave)
        os.close(slave)
        self.path = link or Path(self.slave_name)
        if link is not None:
            tmp = link.with_name(link.name + ".new")
            tmp.unlink(missing_ok=True)
            tmp.symlink_to(self.slave_name)
            tmp.replace(link)

    def write(self, data: bytes) -> None:
        if self.master < 0:  # unplugged: the bytes go nowhere
            return
        view = memoryview(data)
        try:
            while view:
                view = view[os.write(self.master, view):]
        except OSError:
            if self.master >= 0:
                raise  # only a close from another thread may interrupt a write

    def read_available(self, timeout: float = 0.05) -> bytes:
        if self.master < 0:  # closed by the test: the device is unplugged
            time.sleep(timeout)
            return b""
        try:
            readable, _, _ = select.select([self.master], [], [], timeout)
            return os.read(self.master, 65536) if readable else b""
        except (OSError, ValueError):  # EIO: the slave side is not open (yet); EBADF/-1: closed meanwhile
            time.sleep(timeout)
            return b""

    def close(self) -> None:
        if self.master >= 0:
            os.close(self.master)
            self.master = -1


@dataclass
class FakeLead:
    """Lead side of a Pty, scripted: answers HELLO with `hello` (or the raw `hello_frame`), ACKs requests
    with `ack_result` (None: never) and, when that is ok, applies SET_CONFIG and SET_NODE_CONFIG to `hello`
    as the lead would; streams `snapshot_rate` snapshots per second, and records every message the host sent.

    Its lead clock is virtual: each snapshot's lead_time_us is 1/snapshot_rate after the previous one's, so
    rates measured on the lead's clock are exact however late a loaded machine runs this thread."""

    pty: Pty
    hello: Any = field(default_factory=lambda: wire.HelloReply(schema_hash=wire.SCHEMA_HASH,
                                                               protocol_version=wire.PROTOCOL_VERSION))
    hello_frame: Callable[[Any], bytes] | None = None  # HELLO -> raw bytes to answer with
    ack_result: Any = wire.AckResult.ok
    snapshot_rate: float = 0.0
    lead_status: int = 0  # of every snapshot
    nodes: list | None = None  # the NodeSnapshots of every snapshot (default: the protocol's defaults)
    stats_growth: dict[str, int] = field(default_factory=dict)  # BUS_STATS counter -> increase per GET_STATS
    received: list[tuple[float, wire.Packet]] = field(default_factory=list)
    sent: list[bytes] = field(default_factory=list)  # every frame this lead wrote, in order

    def __post_init__(self) -> None:
        self._decoder = wire.FrameDecoder()
        self._sequence = 0
        self._cycle = 0
        self._lead_time_us = 0.0
        self._stats_requests = 0
        self._stop = threading.Event()
        self._streaming_stopped = threading.Event()
        self._lock = threading.Lock()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def __enter__(self) -> "FakeLead":
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(timeout=2)

    def send(self, message: Any) -> None:
        with self._lock:
            frame = wire.encode(message, sequence=self._sequence)
            self._sequence = (self._sequence + 1) & 0xFF
            self.sent.append(frame)
            self.pty.write(frame)

    def stop_snapshots(self) -> int:
        """Stop the stream; returns the last cycle sent, once no other snapshot can follow it."""
        self.snapshot_rate = 0
        self._streaming_stopped.clear()
        if not self._streaming_stopped.wait(5):
            raise AssertionError("the fake lead's thread did not come round to stop its snapshots")
        return self._cycle

    def messages(self, cls: type) -> list[Any]:
        with self._lock:
            return [p.message for _, p in self.received if isinstance(p.message, cls)]

    def timed(self, cls: type) -> list[tuple[float, Any]]:
        with self._lock:
            return [(t, p.message) for t, p in self.received if isinstance(p.message, cls)]

    def _run(self) -> None:
        next_snapshot = time.monotonic()
        while not self._stop.is_set():
            data = self.pty.read_available(0.002)
            now = time.monotonic()
            for packet in self._decoder.feed(data):
                with self._lock:
                    self.received.append((now, packet))
                self._answer(packet)
            rate = self.snapshot_rate  # once: a test may set it to 0 at any moment
            if not rate:
                self._streaming_stopped.set()
            elif now >= next_snapshot:
                self._cycle += 1
                self._lead_time_us += 1e6 / rate
                nodes = {} if self.nodes is None else {"nodes": self.nodes}
                self.send(wire.BusSnapshot(cycle=self._cycle, lead_time_us=int(self._lead_time_us) & 0xFFFFFFFF,
                                           lead_status=wire.LeadStatus(self.lead_status), **nodes))
                next_snapshot += 1 / rate

    def _apply(self, request: Any) -> None:
        """What the firmware's lead does with an accepted request: its HELLO_REPLY shows the new settings."""
        if isinstance(request, wire.SetConfig):
            self.hello.config = request.config
        elif isinstance(request, wire.SetNodeConfig):
            nodes = self.hello.nodes
            moved = dataclasses.replace(nodes[request.node - 1], config=request.config)
            nodes[request.node - 1] = wire.NodeInfo()  # nobody there any more, unless it stayed
            nodes[request.config.address - 1] = moved

    def _answer(self, packet: wire.Packet) -> None:
        m = packet.message
        if isinstance(m, wire.Hello):
            if self.hello_frame is not None:
                self.pty.write(self.hello_frame(m))
            elif self.hello is not None:
                self.hello.nonce = m.nonce
                self.send(self.hello)
        elif isinstance(m, (wire.SetConfig, wire.Estop, wire.ClearEstop, wire.SetNodeConfig)) and self.ack_result is not None:
            if self.ack_result == wire.AckResult.ok and self.hello is not None:
                self._apply(m)
            self.send(wire.Ack(acked_type=packet.type_id, acked_sequence=packet.sequence, result=self.ack_result))
        elif isinstance(m, wire.GetStats):
            self._stats_requests += 1
            self.send(wire.BusStats(cycles=self._cycle,
                                    **{name: n * self._stats_requests for name, n in self.stats_growth.items()}))
