"""Host end of the USB serial link to the lead MCU (or to `panovine firmware-sim`'s pty).

A reader thread reads whatever bytes have arrived, feeds them to the protocol's `FrameDecoder` and hands
every completed packet, stamped with the host time of the read that completed it, to `on_packet`. The
link never queues or drops packets itself: each frame it has read reaches the callback (consumers that
can fall behind keep their own bounded queues and count what they drop).

When the device disappears (USB unplug, the simulator restarted) the link closes the port and reopens
the same path until it is back; `connections` counts successful opens so a client can redo its handshake.
Bytes of a frame cut by the disconnect are discarded with that connection's decoder.

`send` is thread-safe: one lock covers the per-sender sequence number and the write, so frames from
several threads never interleave and their sequence numbers stay consecutive.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, fields
from typing import Any, Callable

import serial

from panovine import protocol
from panovine.errors import UserError

# USB CDC ignores the rate and a pty accepts it; a real UART bridge would need the lead's rate.
DEFAULT_BAUDRATE = 2_000_000
READ_TIMEOUT_S = 0.05  # how long one read blocks; bounds how late close() is noticed without cancel_read
WRITE_TIMEOUT_S = 0.5  # a device that stops reading must not hang the sender forever
RECONNECT_INTERVAL_S = 0.05

RX = "rx"  # direction tags for raw-byte listeners
TX = "tx"


class LinkError(UserError):
    """The port cannot be opened or written; the message is one line a user can act on."""


class LinkDown(LinkError):
    """The device is gone (unplugged, simulator stopped); the link keeps trying to reopen it."""


@dataclass(frozen=True)
class ReceivedPacket:
    host_time: float  # time.monotonic() when the read that completed the frame returned
    packet: protocol.Packet

    @property
    def message(self) -> Any:
        return self.packet.message


PacketCallback = Callable[[ReceivedPacket], None]
RawCallback = Callable[[float, str, bytes], None]  # (host monotonic time, RX or TX, bytes)
StateCallback = Callable[[bool], None]  # True: (re)connected, False: connection lost


def open_port(port: str, baudrate: int = DEFAULT_BAUDRATE) -> serial.Serial:
    """Open a serial port for the protocol, or raise LinkError with what went wrong."""
    try:
        ser = serial.Serial(port, baudrate, timeout=READ_TIMEOUT_S, write_timeout=WRITE_TIMEOUT_S, exclusive=True)
        ser.reset_input_buffer()  # bytes queued while nobody had the port open are stale
        return ser
    except serial.SerialException as err:
        text = str(err)
        if "No such file" in text:
            raise LinkError(f"no such port {port}: is the lead plugged in (or `panovine firmware-sim` running)?") from None
        if "exclusively lock" in text or "Resource temporarily unavailable" in text:
            raise LinkError(f"{port} is in use by another program (another `panovine bus`?)") from None
        if "Inappropriate ioctl" in text or "configure port" in text:
            raise LinkError(f"{port} is not a serial port") from None
        if "Permission denied" in text:
            raise LinkError(f"no permission to open {port}: add yourself to the dialout group") from None
        raise LinkError(f"cannot open {port}: {text}") from None


class SerialLink:
    def __init__(
        self,
        port: str,
        *,
        baudrate: int = DEFAULT_BAUDRATE,
        on_packet: PacketCallback | None = None,
        on_raw: RawCallback | None = None,
        on_state: StateCallback | None = None,
        reconnect: bool = True,
        source: int = protocol.HOST,
    ):
        self.port = port
        self.baudrate = baudrate
        self.reconnect = reconnect
        self.source = source
        self._on_packet = on_packet
        self._on_raw = on_raw
        self._on_state = on_state
        self._serial: serial.Serial | None = None
        self._decoder = protocol.FrameDecoder()
        self._earlier_stats = protocol.DecoderStats()  # decoders of closed connections
        self._write_lock = threading.Lock()  # sequence number + write + swapping self._serial
        self._sequence = 0
        self._closing = threading.Event()
        self._connected = threading.Event()
        self._thread: threading.Thread | None = None
        self.connections = 0  # successful opens, including the first
        self.bytes_received = 0

    # --- lifecycle ----------------------------------------------------------------------------------

    def open(self) -> "SerialLink":
        """Open the port (LinkError if it cannot be opened) and start the reader thread."""
        if self._thread is not None:
            return self
        self._attach(open_port(self.port, self.baudrate))
        self._thread = threading.Thread(target=self._read_loop, name=f"serial-link {self.port}", daemon=True)
        self._thread.start()
        return self

    def close(self) -> None:
        """Stop the reader and close the port. Idempotent."""
        self._closing.set()
        with self._write_lock:
            ser = self._serial
        if ser is not None:
            ser.cancel_read()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=2.0)
        self._detach(notify=False)

    def __enter__(self) -> "SerialLink":
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def connected(self) -> bool:
        return self._connected.is_set()

    def wait_connected(self, timeout: float) -> bool:
        return self._connected.wait(timeout)

    @property
    def decoder_stats(self) -> protocol.DecoderStats:
        """Frame decoder counters summed over every connection so far."""
        now = self._decoder.stats
        return protocol.DecoderStats(**{f.name: getattr(self._earlier_stats, f.name) + getattr(now, f.name)
                                        for f in fields(protocol.DecoderStats)})

    # --- sending ------------------------------------------------------------------------------------

    def send(self, message: Any, destination: int = protocol.LEAD) -> int:
        """Encode and write one message; returns the header sequence number it was sent with.
        Raises LinkDown while the device is gone, ProtocolValueError for an invalid message."""
        with self._write_lock:
            frame = protocol.encode(message, source=self.source, destination=destination, sequence=self._sequence)
            sequence = self._sequence
            ser = self._serial
            if ser is None:
                raise LinkDown(f"{self.port} is disconnected")
            try:
                ser.write(frame)
            except serial.SerialTimeoutException:
                raise LinkError(f"writing to {self.port} timed out: the device does not read its input") from None
            except (serial.SerialException, OSError) as err:
                lost = err
            else:
                lost = None
                self._sequence = (self._sequence + 1) & 0xFF
        if lost is not None:
            self._detach(ser)
            raise LinkDown(f"{self.port} disconnected while sending ({lost})")
        if self._on_raw is not None:
            self._on_raw(time.monotonic(), TX, frame)
        return sequence

    # --- reader thread ------------------------------------------------------------------------------

    def _read_loop(self) -> None:
        while not self._closing.is_set():
            ser = self._serial
            if ser is None:
                if not self.reconnect or not self._try_reopen():
                    self._closing.wait(RECONNECT_INTERVAL_S)
                continue
            try:
                data = ser.read(ser.in_waiting or 1)
            except (serial.SerialException, OSError, TypeError, AttributeError):
                # TypeError/AttributeError: pyserial's fd was closed under it by close().
                self._detach(ser)
                continue
            if data:
                self._deliver(time.monotonic(), data)

    def _deliver(self, now: float, data: bytes) -> None:
        self.bytes_received += len(data)
        if self._on_raw is not None:
            self._on_raw(now, RX, data)
        packets = self._decoder.feed(data)
        if self._on_packet is not None:
            for packet in packets:
                self._on_packet(ReceivedPacket(now, packet))

    def _try_reopen(self) -> bool:
        try:
            ser = open_port(self.port, self.baudrate)
        except LinkError:
            return False
        self._attach(ser)
        return True

    def _attach(self, ser: serial.Serial) -> None:
        with self._write_lock:
            self._serial = ser
            self.connections += 1
        self._connected.set()
        if self._on_state is not None:
            self._on_state(True)

    def _detach(self, ser: serial.Serial | None = None, *, notify: bool = True) -> None:
        """Close `ser` (default: the current port) if it is still the current port."""
        with self._write_lock:
            if self._serial is None or (ser is not None and self._serial is not ser):
                return
            ser, self._serial = self._serial, None
            self._connected.clear()
            for f in fields(protocol.DecoderStats):
                total = getattr(self._earlier_stats, f.name) + getattr(self._decoder.stats, f.name)
                setattr(self._earlier_stats, f.name, total)
            self._decoder = protocol.FrameDecoder()  # a frame cut by the disconnect must not join the next
        try:
            ser.close()
        except (serial.SerialException, OSError):
            pass  # the device is already gone
        if notify and self._on_state is not None:
            self._on_state(False)
