"""Raw captures of the host link: every byte in both directions with its host time, decoded offline.

File format (little-endian, no pickles):
    b"PANOVINE-CAPTURE 1\\n"
    one line of JSON: {"port": ..., "started_unix": ..., "host_schema_hash": ...}
    records until the end: u8 direction (0 = lead->host, 1 = host->lead), f64 seconds since the capture
    started (host monotonic clock), u32 byte count, the bytes as read or written.
Records are flushed as they come, so a capture cut short by a crash is readable up to its last whole
record. Decoding splits each direction's byte stream at the 0x00 delimiters and runs every frame through
the protocol's own decoder, so a corrupt frame is shown as corrupt, with the check it failed.
"""

from __future__ import annotations

import dataclasses
import json
import struct
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, BinaryIO

from panovine import protocol as wire
from panovine.errors import UserError
from panovine.host.bus_client import bus_config_text
from panovine.host.serial_link import RX, TX

MAGIC = b"PANOVINE-CAPTURE 1\n"
_RECORD = struct.Struct("<BdI")
_DIRECTION_CODE = {RX: 0, TX: 1}
_DIRECTION_NAME = {code: name for name, code in _DIRECTION_CODE.items()}

# DecoderStats counter -> how a frame that raised it is described
_FAILURES = {
    "crc_errors": "bad CRC",
    "framing_errors": "framing error (invalid COBS, length or payload size)",
    "overruns": "too long for any frame",
    "unknown_types": "unknown message type",
    "version_mismatches": "another protocol version",
    "broadcast_sources": "source is the broadcast address (never a sender)",
}


class CaptureError(UserError, ValueError):
    """A file that is not a readable capture."""


class CaptureWriter:
    """Raw-byte listener for `SerialLink(on_raw=...)` that appends every chunk to a capture file."""

    def __init__(self, path: str | Path, port: str):
        self.path = Path(path)
        try:
            self._file: BinaryIO = open(self.path, "wb")
        except OSError as err:
            raise CaptureError(f"cannot write capture {self.path}: {err.strerror or err}") from None
        self.start = time.monotonic()  # host time of t = 0 in the file
        self._lock = threading.Lock()
        self.bytes = {RX: 0, TX: 0}
        header = {"port": port, "started_unix": time.time(), "host_schema_hash": wire.SCHEMA_HASH}
        self._file.write(MAGIC + json.dumps(header).encode() + b"\n")
        self._file.flush()

    def __call__(self, host_time: float, direction: str, data: bytes) -> None:
        with self._lock:
            if self._file.closed:
                return
            self._file.write(_RECORD.pack(_DIRECTION_CODE[direction], host_time - self.start, len(data)) + data)
            self._file.flush()
            self.bytes[direction] += len(data)

    def close(self) -> None:
        with self._lock:
            self._file.close()

    def __enter__(self) -> "CaptureWriter":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


@dataclass(frozen=True)
class Chunk:
    t: float  # s since the capture started
    direction: str  # RX (lead->host) or TX (host->lead)
    data: bytes


@dataclass(frozen=True)
class CapturedFrame:
    t: float  # s since the capture started, when the frame's delimiter was read or written
    direction: str
    raw: bytes  # the COBS-encoded frame without its delimiter
    packet: wire.Packet | None  # None: corrupt
    error: str | None = None  # why it is corrupt

    @property
    def ok(self) -> bool:
        return self.packet is not None


@dataclass(frozen=True)
class Capture:
    header: dict
    frames: list[CapturedFrame]
    unfinished: dict[str, bytes]  # bytes after the last delimiter, per direction
    truncated_bytes: int  # a last record cut short (the capture was killed mid-write)


def read_chunks(path: str | Path) -> tuple[dict, list[Chunk], int]:
    """(header, chunks, bytes of a cut-short last record) of a capture file."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as err:
        raise CaptureError(f"cannot read capture {path}: {err.strerror or err}") from None
    if not data.startswith(MAGIC):
        raise CaptureError(f"{path} is not a PanoVine capture (it does not start with {MAGIC.strip().decode()!r})")
    end = data.find(b"\n", len(MAGIC))
    try:
        header = json.loads(data[len(MAGIC):end])
    except ValueError:
        raise CaptureError(f"{path}: the capture header is not valid JSON") from None
    chunks, pos = [], end + 1
    while pos + _RECORD.size <= len(data):
        code, t, length = _RECORD.unpack_from(data, pos)
        if code not in _DIRECTION_NAME:
            raise CaptureError(f"{path}: record at byte {pos} has unknown direction {code}: the file is damaged")
        if pos + _RECORD.size + length > len(data):
            break
        start = pos + _RECORD.size
        chunks.append(Chunk(t, _DIRECTION_NAME[code], data[start:start + length]))
        pos = start + length
    return header, chunks, len(data) - pos


def classify(raw: bytes) -> tuple[wire.Packet | None, str | None]:
    """Run one frame (without its delimiter) through the protocol decoder: (packet, None) or (None, why)."""
    decoder = wire.FrameDecoder()
    packets = decoder.feed(raw + b"\0")
    if packets:
        return packets[0], None
    failed = [text for counter, text in _FAILURES.items() if getattr(decoder.stats, counter)]
    return None, failed[0] if failed else "not a frame"


def decode_capture(path: str | Path) -> Capture:
    header, chunks, truncated = read_chunks(path)
    pending = {RX: bytearray(), TX: bytearray()}
    frames: list[CapturedFrame] = []
    for chunk in chunks:
        buffer = pending[chunk.direction]
        buffer += chunk.data
        *complete, rest = bytes(buffer).split(b"\0")
        for raw in complete:
            if raw:  # consecutive delimiters are idle fill, not frames
                packet, error = classify(raw)
                frames.append(CapturedFrame(chunk.t, chunk.direction, raw, packet, error))
        pending[chunk.direction] = bytearray(rest)
    return Capture(header, frames, {d: bytes(b) for d, b in pending.items() if b}, truncated)


# --- presenting frames ----------------------------------------------------------------------------------


def _address(a: int) -> str:
    if a == wire.HOST:
        return "host"
    if a == wire.LEAD:
        return "lead"
    if a == wire.BROADCAST:
        return "all"
    return f"node{a}"


def _motor_text(m: Any) -> str:
    mode = m.mode.name if isinstance(m.mode, wire.MotorMode) else str(m.mode)
    if m.mode == wire.MotorMode.pwm_pulse:
        return f"pulse({m.duty / 100:+.0f}%,{m.pulse_ms}ms)"
    if m.mode == wire.MotorMode.position:
        return f"pos({m.target_ticks})"
    return mode


def summarize(message: Any) -> str:
    """One line describing a message: the fields a person looks for first."""
    if isinstance(message, wire.ForeignHelloReply):
        return (f"FOREIGN firmware: spec 0x{message.schema_hash:08X} protocol v{message.protocol_version}, "
                f"firmware {'.'.join(map(str, message.firmware))}")
    if isinstance(message, wire.HelloReply):
        fw = message.firmware
        return (f"spec 0x{message.schema_hash:08X} v{message.protocol_version}, firmware {fw.major}.{fw.minor}.{fw.patch}, "
                f"{message.node_count} nodes, nonce {message.nonce}; bus {bus_config_text(message.config)}")
    if isinstance(message, wire.SetConfig):
        return bus_config_text(message.config)
    if isinstance(message, wire.BusSnapshot):
        present = "".join(str(i) if n.present else "-" for i, n in enumerate(message.nodes, start=1))
        return (f"cycle {message.cycle}, lead {message.lead_time_us} us, nodes {present}, "
                f"status {int(message.lead_status):#06x}, pressure fb {message.pressure_feedback_mv} mV")
    if isinstance(message, wire.BusStats):
        timeouts = sum(n.timeouts for n in message.nodes)
        return f"cycles {message.cycles}, overruns {message.cycle_overruns}, node timeouts {timeouts}"
    if isinstance(message, wire.JointCommands):
        return " ".join(f"{i}:" + ",".join(_motor_text(m) for m in n.motor) for i, n in enumerate(message.nodes, start=1))
    if isinstance(message, wire.Log):
        return f"{message.level.name if isinstance(message.level, wire.LogLevel) else message.level}: {message.text}"
    text = ", ".join(f"{path}={value}" for path, value in wire.flatten(message))
    return text if len(text) <= 100 else text[:97] + "..."


def frame_record(frame: CapturedFrame) -> dict:
    """A capture frame as JSON-ready data (every field of a decoded message by its path)."""
    record: dict[str, Any] = {"t": frame.t, "direction": frame.direction, "bytes": len(frame.raw) + 1, "ok": frame.ok}
    if frame.packet is None:
        record.update(error=frame.error, raw_hex=frame.raw.hex())
        return record
    p, message = frame.packet, frame.packet.message
    record.update(source=p.source, destination=p.destination, sequence=p.sequence, type_id=p.type_id,
                  type=message.NAME, version=p.version)
    if isinstance(message, wire.ForeignHelloReply):
        record["fields"] = dataclasses.asdict(message)
    else:
        record["fields"] = dict(wire.flatten(message))
    return record


def frame_line(frame: CapturedFrame) -> str:
    head = f"{frame.t:10.6f}  {frame.direction}  {len(frame.raw) + 1:4d}  "
    if frame.packet is None:
        return head + f"CORRUPT: {frame.error} ({frame.raw[:12].hex()}{'...' if len(frame.raw) > 12 else ''})"
    p = frame.packet
    route = f"{_address(p.source)}>{_address(p.destination)}"
    return head + f"{route:<11} {p.message.NAME:<17} {p.sequence:3d}  {summarize(p.message)}"


FRAME_TABLE_HEADER = f"{'t [s]':>10}  dir  size  {'route':<11} {'type':<17} seq  content"
