"""The simulated lead's USB serial as a pseudo-terminal, and the loop that runs the simulation behind it."""

from __future__ import annotations

import errno
import hashlib
import os
import select
import socket
import threading
import time
import tty
from pathlib import Path
from typing import Callable

from .native import SimBus

# Lead -> host bytes kept while the terminal is full (no client reading); older frames are dropped, as the
# lead drops frames when its USB buffer is full. About what stands between a real lead and a host that
# stops reading (the lead's USB buffer, then the kernel's tty buffer of the ACM port, tens of KiB): half a
# second of snapshots at the fastest cycle, so a host that the machine starves that long loses none,
# while a client that connects late reads well under a second of stale ones before its HELLO's answer.
MAX_PENDING_TO_HOST = 64 << 10
# Real-time pacing: how far behind the wall clock the simulation may be and still catch up. A simulation
# that fell further behind (a loaded machine starved it) resumes real-time pace from where it is instead
# of racing through the backlog: racing would squeeze that much bus traffic into a burst no real lead
# sends (overflowing the host's buffers) and stretch the time between host commands in virtual time
# (tripping the lead's host watchdog although the host kept its pace).
MAX_CATCH_UP_S = 0.05


class LinkInUse(FileExistsError):
    """Another live simulation serves the link path."""


def _claim(link: Path) -> socket.socket:
    """Hold the link path for this process: an abstract Unix socket named after it (Linux), which the
    kernel releases when the process ends however it ends, so a killed simulation leaves no stale claim
    (and nothing on disk). A second simulation on the same path finds the name taken."""
    where = os.path.join(os.path.realpath(link.parent), link.name)  # the symlink itself, not its target
    claim = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    try:
        claim.bind(b"\0panovine-firmware-sim:" + hashlib.sha256(os.fsencode(where)).hexdigest().encode())
    except OSError as err:
        claim.close()
        if err.errno != errno.EADDRINUSE:
            raise
        raise LinkInUse(f"{link} is served by another running firmware simulation: stop it first, or choose "
                        "another path") from None
    return claim


class PtyLink:
    """A pty whose other end is `sim`'s host link; optionally symlinked at `link` (removed on close).
    A link path another live PtyLink serves is refused (LinkInUse), never taken from it.

    Bytes move only in pump(): call it between sim.advance() steps."""

    def __init__(self, sim: SimBus, link: str | os.PathLike | None = None):
        self.sim = sim
        self._master, self._slave = os.openpty()
        # Raw: no echo, no CR/LF translation, and 0x00 / XON / XOFF pass untouched (frames are binary).
        tty.setraw(self._slave)
        os.set_blocking(self._master, False)
        self.device = os.ttyname(self._slave)
        self.link = Path(link) if link is not None else None
        self._claim: socket.socket | None = None
        self._pending = bytearray()
        self._mid_frame = False  # the terminal holds the beginning of the backlog's first frame
        self.bytes_to_host = 0
        self.bytes_from_host = 0
        self.bytes_dropped = 0
        if self.link is not None:
            self._make_link()

    def _make_link(self) -> None:
        assert self.link is not None
        try:
            self._claim = _claim(self.link)
        except OSError:
            self.close()
            raise
        if self.link.is_symlink():
            self.link.unlink()  # a stale link from an earlier run (its simulation holds no claim)
        elif self.link.exists():
            self.close()
            raise FileExistsError(f"{self.link} exists and is not a symlink")
        self.link.symlink_to(self.device)

    def fileno(self) -> int:
        return self._master

    def pump(self) -> None:
        while True:
            try:
                data = os.read(self._master, 65536)
            except BlockingIOError:
                break
            except OSError as err:  # EIO: no client has the terminal open
                if err.errno == errno.EIO:
                    break
                raise
            if not data:
                break
            self.bytes_from_host += len(data)
            while data:
                n = self.sim.host_write(data)
                data = data[n:]
                if n == 0:
                    self.sim.advance(1e-4)  # the lead's receive buffer is full: let it read
        self._pending += self.sim.host_read()
        while self._pending:
            try:
                n = os.write(self._master, self._pending)
            except (BlockingIOError, OSError):
                break
            self.bytes_to_host += n
            if n:
                self._mid_frame = self._pending[n - 1] != 0
            del self._pending[:n]
        if len(self._pending) > MAX_PENDING_TO_HOST:
            self._drop_oldest_frames()

    def _drop_oldest_frames(self) -> None:
        """Trim the backlog to MAX_PENDING_TO_HOST by whole frames, as the lead drops a frame that does not
        fit its USB buffer: a client that reads late then misses snapshots, but never gets a spliced one.
        The rest of a frame whose beginning the terminal already holds is kept."""
        keep = self._pending.find(0) + 1 if self._mid_frame else 0
        if self._mid_frame and keep == 0:
            return  # (no delimiter yet: the frame in progress is all there is)
        cut = self._pending.find(0, keep + len(self._pending) - MAX_PENDING_TO_HOST - 1) + 1
        if cut <= keep:
            return
        del self._pending[keep:cut]
        self.bytes_dropped += cut - keep

    def close(self) -> None:
        if self.link is not None and self.link.is_symlink() and os.readlink(self.link) == self.device:
            self.link.unlink()
        if self._claim is not None:
            self._claim.close()
            self._claim = None
        for fd in (self._master, self._slave):
            try:
                os.close(fd)
            except OSError:
                pass
        self._master = self._slave = -1

    def __enter__(self) -> "PtyLink":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def run(
    link: PtyLink,
    *,
    realtime: bool = True,
    stop: threading.Event | None = None,
    duration_s: float | None = None,
    step_s: float = 1e-3,
    on_step: Callable[[float], None] | None = None,
) -> None:
    """Advance `link.sim` until `stop` is set or `duration_s` of virtual time has passed.

    realtime: virtual time follows the wall clock (host input is handled within a millisecond); after the
    process was starved it catches up at most MAX_CATCH_UP_S and then runs late. Otherwise as fast as the
    CPU allows, in `step_s` steps with the pty pumped between them.
    `on_step(virtual_seconds_done)` is called after every step (progress display)."""
    sim = link.sim
    stop = stop or threading.Event()
    start_virtual = sim.now
    start_wall = time.monotonic()
    while not stop.is_set():
        done = sim.now - start_virtual
        if duration_s is not None and done >= duration_s:
            break
        link.pump()
        step = step_s if duration_s is None else min(step_s, duration_s - done)
        if realtime:
            lag = (time.monotonic() - start_wall) - done
            if lag < step:
                select.select([link], [], [], step - max(lag, 0.0))  # wake early when the host writes
                continue
            if lag > MAX_CATCH_UP_S:
                start_wall += lag - MAX_CATCH_UP_S  # forgive the rest of the backlog
                lag = MAX_CATCH_UP_S
            step = min(lag, 10 * step_s)  # catch up in bounded chunks so the pty is pumped often
            if duration_s is not None:
                step = min(step, duration_s - done)
        sim.advance(step)
        link.pump()
        if on_step is not None:
            on_step(sim.now - start_virtual)
