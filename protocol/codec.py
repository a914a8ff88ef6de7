"""The PanoVine wire format's runtime: framing, validation and the stream decoder, around the typed
message classes that `panovine protocol generate` writes into `messages.py` from the spec.

- Message and record types are the generated dataclasses (`Hello`, `BusSnapshot`, `MotorCommand`, ...),
  enums are `IntEnum`s and flag sets `IntFlag`s; every field starts at its spec default (else zero).
- `encode(message)` validates every field (type, declared range, allowed values, enum value, flag bits,
  array length) and returns a complete frame: COBS(header | payload | CRC-16/MCRF4XX) + 0x00.
- `FrameDecoder.feed(data)` returns the packets completed by `data`, with the same error counters, in the
  same order of checks, as the generated C++ decoder.
The decode path is C all the way but for building the message: COBS by the `cobs` package, the CRC by
crcmod (checked over header, payload and CRC at once: the CRC's residue), and header, payload and CRC
unpacked by one precompiled `struct.Struct` per message.
"""

from __future__ import annotations

import dataclasses
import math
import struct
from dataclasses import dataclass
from typing import Any, Callable, Iterator, NamedTuple

import crcmod.predefined
from cobs import cobs

from . import messages
from .messages import (  # noqa: F401  (re-exported)
    BROADCAST,
    ENUMS,
    FLAGS,
    HEADER_SIZE,
    HOST,
    LEAD,
    MAX_FRAME_SIZE,
    MAX_PAYLOAD,
    MESSAGES,
    PROTOCOL_VERSION,
    RECORDS,
    SCHEMA_HASH,
    ProtocolValueError,
)
from .spec import HANDSHAKE_MESSAGE, PRIMITIVES, Field, MessageDef, RecordDef, Spec, load_spec

SPEC: Spec = load_spec()  # the model behind messages.py: field docs, units and ranges for validation and tools
if SPEC.schema_hash != SCHEMA_HASH:
    raise ImportError(f"protocol/messages.py (schema 0x{SCHEMA_HASH:08X}) is stale for protocol/spec.yaml "
                      f"(0x{SPEC.schema_hash:08X}): run `python -m panovine.protocol.generate` (the panovine command "
                      f"cannot start before)")
LOCAL_ADDRESSES: range = range(messages.LOCAL_FIRST, messages.LOCAL_LAST + 1)

crc16 = crcmod.predefined.mkPredefinedCrcFun(SPEC.crc["name"])
_HEADER = struct.Struct("<" + "B" * HEADER_SIZE)
_CRC = struct.Struct("<H")
# The CRC of a body followed by its own CRC (little-endian) is this constant, whatever the body.
_CRC_RESIDUE = crc16(b"\xa5" + _CRC.pack(crc16(b"\xa5")))


class _Invalid(ValueError):
    """Why a single value cannot be encoded; the caller adds the field path."""


def _scalar_check(f: Field) -> Callable[[Any], Any]:
    """A function that returns the value to pack for one scalar of field `f`, or raises _Invalid."""
    if f.kind == "text":
        def text(value: Any) -> bytes:
            if not isinstance(value, str):
                raise _Invalid("must be a str")
            raw = value.encode("utf-8")
            if len(raw) > f.length:
                raise _Invalid(f"is {len(raw)} bytes of UTF-8, at most {f.length} fit")
            return raw
        return text
    if f.kind == "enum":
        allowed = frozenset(SPEC.enums[f.type_name].values.values())
        names = sorted(SPEC.enums[f.type_name].values)

        def enum_value(value: Any) -> int:
            if isinstance(value, bool) or not isinstance(value, int) or value not in allowed:
                raise _Invalid(f"is not a {f.type_name} (one of {names})")
            return int(value)
        return enum_value
    if f.kind == "flags":
        defined = sum(1 << b for b in SPEC.flags[f.type_name].bits.values())

        def flags(value: Any) -> int:
            if isinstance(value, bool) or not isinstance(value, int) or value < 0 or value & ~defined:
                raise _Invalid(f"sets bits not defined in {f.type_name}")
            return int(value)
        return flags
    if f.type_name == "bool":
        def boolean(value: Any) -> int:
            if value not in (0, 1):
                raise _Invalid("is not a bool")
            return int(value)
        return boolean
    lo, hi = f.range if f.range else (f.base.minimum, f.base.maximum)
    what = "declared range" if f.range else f"range of {f.type_name}"
    if f.values is not None:
        allowed_values = frozenset(f.values)
        listed = ", ".join(f"{v:g}" if f.base.is_float else str(int(v)) for v in f.values)

        def one_of(value: Any) -> Any:
            if isinstance(value, bool) or not isinstance(value, (int, float)) or value not in allowed_values:
                raise _Invalid(f"is not one of the allowed values ({listed})")
            return value
        return one_of
    if f.base.is_float:
        def real(value: Any) -> float:
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise _Invalid("must be a finite number")
            if not lo <= value <= hi:
                raise _Invalid(f"is outside the {what} [{lo:g}, {hi:g}]")
            return value
        return real

    def integer(value: Any) -> int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise _Invalid(f"must be an integer ({f.type_name})")
        if not lo <= value <= hi:
            raise _Invalid(f"is outside the {what} [{lo:g}, {hi:g}]")
        return value
    return integer


def _scalar_fields(rec: RecordDef, path: str) -> Iterator[tuple[str, Field]]:
    """(path, field) of every scalar of `rec` in wire order: the order of the generated flatten."""
    for f in rec.fields:
        paths = [f"{path}{f.name}[{i}]" for i in range(f.length)] if f.is_array else [f"{path}{f.name}"]
        for p in paths:
            if f.kind == "record":
                yield from _scalar_fields(SPEC.records[f.type_name], p + ".")
            else:
                yield p, f


class _Layout:
    """One message type: its generated class, flatten and build, its validators, and two precompiled
    structs (the payload alone, and header + payload + CRC)."""

    def __init__(self, msg: MessageDef):
        self.spec = msg
        self.cls, payload_format, self.flatten, self.build = messages.LAYOUTS[msg.id]
        scalars = list(_scalar_fields(msg, ""))
        self.paths = [p for p, _ in scalars]  # e.g. "nodes[0].motor[1].duty"
        self.checks: list[Callable[[Any], Any]] = [_scalar_check(f) for _, f in scalars]
        self.payload = struct.Struct(payload_format)
        self.frame = struct.Struct("<" + "B" * HEADER_SIZE + payload_format[1:] + "H")
        if self.payload.size != msg.wire_size or len(self.paths) != len(self.payload.unpack(bytes(msg.wire_size))):
            raise ImportError(f"protocol/messages.py disagrees with the spec about {msg.name}: regenerate it")

    def pack(self, message: Any) -> bytes:
        values = self.flatten(message)
        checks = self.checks
        i = 0
        try:
            for i in range(len(values)):
                values[i] = checks[i](values[i])
        except _Invalid as err:
            raise ProtocolValueError(f"{self.spec.name}.{self.paths[i]} = {values[i]!r} {err}") from None
        return self.payload.pack(*values)

    def unpack(self, payload: bytes) -> Any:
        return self.build((0,) * HEADER_SIZE + self.payload.unpack(payload))


_LAYOUTS: dict[int, _Layout] = {m.id: _Layout(m) for m in SPEC.messages.values()}


@dataclass(frozen=True)
class ForeignHelloReply:
    """A HELLO_REPLY from firmware built from a different packet spec: only its frozen prefix is readable."""

    schema_hash: int
    protocol_version: int
    firmware: tuple[int, int, int]
    NAME = HANDSHAKE_MESSAGE


# ---- payloads and frames ------------------------------------------------------------------------------

def _layout_of(message: Any) -> _Layout:
    layout = _LAYOUTS.get(getattr(type(message), "TYPE_ID", -1))
    if layout is None or layout.cls is not type(message):
        raise ProtocolValueError(f"{type(message).__name__} is not a message type of this protocol")
    return layout


def encode_payload(message: Any) -> bytes:
    """Validates every field and packs the payload (no header, no framing)."""
    return _layout_of(message).pack(message)


def decode_payload(type_id: int, payload: bytes) -> Any:
    """Payload bytes -> message. Raises ValueError for an unknown type or a wrong length."""
    layout = _LAYOUTS.get(type_id)
    if layout is None:
        raise ValueError(f"unknown message type 0x{type_id:02X}")
    if len(payload) != layout.spec.wire_size:
        raise ValueError(f"{layout.spec.name} payload is {layout.spec.wire_size} bytes, got {len(payload)}")
    return layout.unpack(payload)


_DEFAULT_ROUTE = {  # direction -> (source, destination)
    "host->lead": (HOST, LEAD),
    "lead->host": (LEAD, HOST),
    "lead->locals": (LEAD, BROADCAST),
    "locals->lead": (LOCAL_ADDRESSES[0], LEAD),
}


def cobs_encode(data: bytes) -> bytes:
    """Consistent Overhead Byte Stuffing: each zero-separated run becomes blocks of at most 254 bytes.
    A last run of a whole number of full blocks gets the empty block after it, as the firmware's encoder
    writes it (the `cobs` package leaves it out; both decode alike), so frames are identical byte for byte."""
    out = cobs.encode(data)
    last_run = len(data) - data.rfind(b"\0") - 1
    return out + b"\x01" if last_run and last_run % 254 == 0 else out


def cobs_decode(data: bytes) -> bytes:
    """Inverse of cobs_encode; raises ValueError on a zero byte or a block that runs past the end."""
    try:
        return cobs.decode(data)
    except cobs.DecodeError as err:
        raise ValueError(f"invalid COBS frame ({err})") from None


def encode(message: Any, *, source: int | None = None, destination: int | None = None, sequence: int = 0) -> bytes:
    """A complete frame (COBS-stuffed, with the trailing 0x00) for `message`. Source and destination
    default from the message's direction (host->lead: host to lead, lead->locals: lead to broadcast...)."""
    layout = _layout_of(message)
    default_src, default_dst = _DEFAULT_ROUTE[layout.spec.direction]
    src = default_src if source is None else source
    dst = default_dst if destination is None else destination
    for name, value in (("source", src), ("destination", dst), ("sequence", sequence)):
        if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= 0xFF:
            raise ProtocolValueError(f"header {name} = {value!r} must be an integer 0..255")
    if src == BROADCAST:
        raise ProtocolValueError("the broadcast address is never a source")
    payload = encode_payload(message)
    body = _HEADER.pack(PROTOCOL_VERSION, src, dst, layout.spec.id, sequence, len(payload)) + payload
    return cobs_encode(body + _CRC.pack(crc16(body))) + b"\0"


class Packet(NamedTuple):
    source: int
    destination: int
    sequence: int
    type_id: int
    message: Any
    version: int = PROTOCOL_VERSION


@dataclass
class DecoderStats:
    """Same counters, same meaning, as the C++ FrameDecoder::Counters. Each saturates at 2**32 - 1."""

    frames_ok: int = 0
    crc_errors: int = 0
    framing_errors: int = 0  # invalid COBS, too short, header length disagrees, wrong payload size
    overruns: int = 0  # more bytes than the largest frame before a delimiter
    unknown_types: int = 0
    version_mismatches: int = 0
    broadcast_sources: int = 0  # the source field says broadcast, which never sends: refused

    def as_dict(self) -> dict[str, int]:
        return dataclasses.asdict(self)

    @property
    def rejected(self) -> int:
        """Frames that failed a check (every counter but frames_ok)."""
        return sum(value for name, value in self.as_dict().items() if name != "frames_ok")


_U32_MAX = 0xFFFFFFFF
_MAX_ENCODED = MAX_FRAME_SIZE - 1  # without the delimiter
_MIN_BODY = HEADER_SIZE + _CRC.size
_HANDSHAKE_ID = SPEC.messages[HANDSHAKE_MESSAGE].id
_HANDSHAKE_PREFIX = struct.Struct("<IB3B")
_FRAME_LAYOUTS = {type_id: (layout.frame.size, layout.frame.unpack, layout.build) for type_id, layout in _LAYOUTS.items()}


class FrameDecoder:
    """Stream decoder: feed it bytes as they arrive; it returns every packet they complete.

    Checks, in this order, at each delimiter: COBS, minimum size, CRC, header length, source (never
    broadcast), protocol version, type, payload size. A HELLO_REPLY from a different protocol version or layout is still returned, as a
    ForeignHelloReply carrying the sender's schema hash, so the handshake can say what is wrong."""

    def __init__(self) -> None:
        self.stats = DecoderStats()
        self._buffer = bytearray()  # the start of a frame whose delimiter has not arrived yet
        self._discarding = False  # the frame being received is too long: dropped up to its delimiter

    def _count(self, name: str) -> None:
        value = getattr(self.stats, name)
        if value < _U32_MAX:
            setattr(self.stats, name, value + 1)

    def feed(self, data: bytes) -> list[Packet]:
        packets: list[Packet] = []
        start = 0
        while True:
            stop = data.find(b"\0", start)
            if stop < 0:
                self._keep(data[start:])
                return packets
            if self._buffer or self._discarding:
                self._keep(data[start:stop])
                encoded = None if self._discarding else bytes(self._buffer)
                self._buffer.clear()
                self._discarding = False
            elif stop - start > _MAX_ENCODED:
                self._count("overruns")
                encoded = None
            else:
                encoded = data[start:stop]
            if encoded:
                packet = self._frame(encoded)
                if packet is not None:
                    packets.append(packet)
            start = stop + 1

    def _keep(self, chunk: bytes) -> None:
        """Bytes of a frame whose delimiter is still to come."""
        if self._discarding or not chunk:
            return
        if len(self._buffer) + len(chunk) > _MAX_ENCODED:
            self._count("overruns")
            self._discarding = True
            self._buffer.clear()
        else:
            self._buffer += chunk

    def _frame(self, encoded: bytes) -> Packet | None:
        try:
            body = cobs.decode(encoded)
        except cobs.DecodeError:
            self._count("framing_errors")
            return None
        size = len(body)
        if size < _MIN_BODY:
            self._count("framing_errors")
            return None
        if crc16(body) != _CRC_RESIDUE:
            self._count("crc_errors")
            return None
        if body[5] != size - _MIN_BODY:  # the header's payload length
            self._count("framing_errors")
            return None
        if body[1] == BROADCAST:  # the header's source: broadcast never sends
            self._count("broadcast_sources")
            return None
        version, type_id = body[0], body[3]
        layout = _FRAME_LAYOUTS.get(type_id)
        if version != PROTOCOL_VERSION or layout is None or size != layout[0]:
            return self._odd_frame(body, version, type_id, layout)
        values = layout[1](body)
        stats = self.stats
        if stats.frames_ok < _U32_MAX:
            stats.frames_ok += 1
        return Packet(values[1], values[2], values[4], type_id, layout[2](values), version)

    def _odd_frame(self, body: bytes, version: int, type_id: int, layout) -> Packet | None:
        """A frame of another protocol version, an unknown type or a wrong payload size: counted, and
        returned only as a foreign HELLO_REPLY (which says which spec the sender was built from)."""
        payload = body[HEADER_SIZE:-_CRC.size]
        if type_id == _HANDSHAKE_ID and len(payload) >= _HANDSHAKE_PREFIX.size:
            self._count("version_mismatches" if version != PROTOCOL_VERSION else "framing_errors")
            schema, proto, *fw = _HANDSHAKE_PREFIX.unpack_from(payload)
            return Packet(body[1], body[2], body[4], type_id, ForeignHelloReply(schema, proto, tuple(fw)), version)
        if version != PROTOCOL_VERSION:
            self._count("version_mismatches")
        elif layout is None:
            self._count("unknown_types")
        else:
            self._count("framing_errors")
        return None


# ---- examples -----------------------------------------------------------------------------------------

def _example_value(f: Field, index: int) -> Any:
    """A valid, non-trivial value for a field: mid-range numbers, the last enum value, the first flag bit."""
    if f.kind == "record":
        return _example_record(SPEC.records[f.type_name], index)
    if f.kind == "enum":
        return ENUMS[f.type_name](max(SPEC.enums[f.type_name].values.values()))
    if f.kind == "flags":
        bits = SPEC.flags[f.type_name].bits
        return FLAGS[f.type_name](1 << min(bits.values())) if bits else FLAGS[f.type_name](0)
    if f.type_name == "bool":
        return index % 2 == 0
    if f.values is not None:
        return f.values[index % len(f.values)]
    lo, hi = f.range if f.range else (max(f.base.minimum, -1000), min(f.base.maximum, 1000))
    if f.base.is_float:
        return float(struct.unpack("<f", struct.pack("<f", lo + (hi - lo) * 0.375))[0])
    return int(lo + (hi - lo) * (index + 1) // (index + 3))


def _example_record(rec: RecordDef, index: int = 0) -> Any:
    cls = RECORDS.get(rec.name) or MESSAGES[rec.name]
    kwargs = {}
    for f in rec.fields:
        if f.kind == "text":
            kwargs[f.name] = f"example {rec.name.lower()}"[: f.length]
        elif f.is_array:
            kwargs[f.name] = [_example_value(f, i) for i in range(f.length)]
        else:
            kwargs[f.name] = _example_value(f, index)
    return cls(**kwargs)


def example_messages() -> Iterator[Any]:
    """One valid instance of every message type, in spec order."""
    for msg in SPEC.messages.values():
        yield _example_record(msg)


def message_class(name: str) -> type:
    """The dataclass of a message by its spec name (`"BUS_SNAPSHOT"`) or class name (`"BusSnapshot"`)."""
    if name in MESSAGES:
        return MESSAGES[name]
    for cls in MESSAGES.values():
        if cls.__name__ == name:
            return cls
    raise KeyError(f"no message {name!r}; known: {', '.join(MESSAGES)}")


def flatten(message: Any) -> list[tuple[str, Any]]:
    """(path, value) for every scalar of a message in wire order, e.g. `("nodes[0].motor[1].duty", -42)`;
    enums and flags as ints, text as str. For tables and for comparing with other implementations."""
    layout = _layout_of(message)
    values = layout.flatten(message)
    return [(path, v if isinstance(v, (str, float)) else int(v)) for path, v in zip(layout.paths, values)]
