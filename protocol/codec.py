"""Python codec for the PanoVine wire format, built from `spec.yaml` at import time.

- Message and record types are dataclasses made from the spec (`Hello`, `BusSnapshot`, `MotorCommand`, ...),
  enums are `IntEnum`s and flag sets `IntFlag`s; every field defaults to zero.
- `encode(message)` validates every field (type, declared range, enum value, flag bits, array length) and
  returns a complete frame: COBS(header | payload | CRC-16/MCRF4XX) + 0x00.
- `FrameDecoder.feed(data)` returns the packets completed by `data`, with the same error counters, in the
  same order of checks, as the generated C++ decoder.
Struct layouts are `construct` structs compiled once; the CRC is crcmod's C implementation.
"""

from __future__ import annotations

import dataclasses
import enum
import math
import struct
from dataclasses import dataclass
from typing import Any, Callable, Iterator

import construct as cs
import crcmod.predefined

from .spec import HANDSHAKE_MESSAGE, PRIMITIVES, Field, MessageDef, RecordDef, Spec, load_spec

SPEC: Spec = load_spec()
SCHEMA_HASH: int = SPEC.schema_hash
PROTOCOL_VERSION: int = SPEC.version
MAX_PAYLOAD: int = SPEC.max_payload
MAX_FRAME_SIZE: int = SPEC.max_frame_size
HEADER_SIZE: int = SPEC.header_size
LEAD: int = SPEC.addresses["lead"]
HOST: int = SPEC.addresses["host"]
BROADCAST: int = SPEC.addresses["broadcast"]
LOCAL_ADDRESSES: range = range(SPEC.addresses["local_first"], SPEC.addresses["local_last"] + 1)

crc16 = crcmod.predefined.mkPredefinedCrcFun(SPEC.crc["name"])
_HEADER = struct.Struct("<" + "B" * HEADER_SIZE)
_CRC = struct.Struct("<H")


class ProtocolValueError(ValueError):
    """A message field that cannot be encoded (wrong type, out of its declared range, unknown enum value...)."""


# ---- types from the spec -------------------------------------------------------------------------------

ENUMS: dict[str, type[enum.IntEnum]] = {
    name: enum.IntEnum(name, e.values, module=__name__) for name, e in SPEC.enums.items()
}
FLAGS: dict[str, type[enum.IntFlag]] = {
    name: enum.IntFlag(name, {b: 1 << bit for b, bit in f.bits.items()}, module=__name__) for name, f in SPEC.flags.items()
}
for _name, _cls in {**ENUMS, **FLAGS}.items():
    _cls.__doc__ = (SPEC.enums.get(_name) or SPEC.flags[_name]).doc


def _python_type(f: Field) -> Any:
    if f.kind == "record":
        scalar: Any = f.type_name
    elif f.kind == "text":
        return str
    elif f.kind in ("enum", "flags"):
        scalar = f.type_name
    else:
        scalar = {"bool": bool, "f32": float}.get(f.type_name, int)
    return list[scalar] if f.is_array else scalar  # type: ignore[valid-type]


def _zero(f: Field) -> Callable[[], Any]:
    def scalar() -> Any:
        if f.kind == "record":
            return RECORDS[f.type_name]()
        if f.kind == "enum":
            cls = ENUMS[f.type_name]
            return cls(min(m.value for m in cls))
        if f.kind == "flags":
            return FLAGS[f.type_name](0)
        return {"bool": False, "f32": 0.0}.get(f.type_name, 0)

    if f.kind == "text":
        return str
    if f.is_array:
        return lambda: [scalar() for _ in range(f.length)]
    return scalar


def _make_dataclass(rec: RecordDef, name: str) -> type:
    cls = dataclasses.make_dataclass(
        name,
        [(f.name, _python_type(f), dataclasses.field(default_factory=_zero(f))) for f in rec.fields],
        namespace={"__doc__": rec.doc, "SPEC": rec},
    )
    cls.__module__ = __name__
    return cls


RECORDS: dict[str, type] = {}
for _rec in SPEC.records.values():  # the loader orders records so that dependencies come first
    RECORDS[_rec.name] = _make_dataclass(_rec, _rec.name)

MESSAGES: dict[str, type] = {}
MESSAGES_BY_ID: dict[int, type] = {}
for _msg in SPEC.messages.values():
    _cls = _make_dataclass(_msg, _msg.class_name)
    _cls.TYPE_ID = _msg.id
    _cls.NAME = _msg.name
    MESSAGES[_msg.name] = _cls
    MESSAGES_BY_ID[_msg.id] = _cls

globals().update(ENUMS)
globals().update(FLAGS)
globals().update(RECORDS)
globals().update({cls.__name__: cls for cls in MESSAGES.values()})


@dataclass(frozen=True)
class ForeignHelloReply:
    """A HELLO_REPLY from firmware built from a different packet spec: only its frozen prefix is readable."""

    schema_hash: int
    protocol_version: int
    firmware: tuple[int, int, int]
    NAME = HANDSHAKE_MESSAGE


# ---- validation and conversion ------------------------------------------------------------------------

def _check_scalar(f: Field, value: Any, path: str) -> Any:
    """Returns the plain value to pack, or raises ProtocolValueError naming the field path."""
    if f.kind == "enum":
        allowed = SPEC.enums[f.type_name].values
        if isinstance(value, bool) or not isinstance(value, int) or value not in allowed.values():
            raise ProtocolValueError(f"{path} = {value!r} is not a {f.type_name} (one of {sorted(allowed)})")
        return int(value)
    if f.kind == "flags":
        defined = sum(1 << b for b in SPEC.flags[f.type_name].bits.values())
        if isinstance(value, bool) or not isinstance(value, int) or value < 0 or value & ~defined:
            raise ProtocolValueError(f"{path} = {value!r} sets bits not defined in {f.type_name}")
        return int(value)
    if f.type_name == "bool":
        if value not in (0, 1):
            raise ProtocolValueError(f"{path} = {value!r} is not a bool")
        return int(value)
    if f.base.is_float:
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise ProtocolValueError(f"{path} = {value!r} must be a finite number")
    elif isinstance(value, bool) or not isinstance(value, int):
        raise ProtocolValueError(f"{path} = {value!r} must be an integer ({f.type_name})")
    lo, hi = f.range if f.range else (f.base.minimum, f.base.maximum)
    if not lo <= value <= hi:
        what = "declared range" if f.range else f"range of {f.type_name}"
        raise ProtocolValueError(f"{path} = {value!r} is outside the {what} [{lo:g}, {hi:g}]")
    return value


def _to_plain(rec: RecordDef, obj: Any, path: str) -> dict:
    """Dataclass -> plain dict for construct, validating on the way."""
    out = {}
    for f in rec.fields:
        value = getattr(obj, f.name)
        fpath = f"{path}.{f.name}"
        if f.kind == "text":
            if not isinstance(value, str):
                raise ProtocolValueError(f"{fpath} must be a str")
            raw = value.encode("utf-8")
            if len(raw) > f.length:
                raise ProtocolValueError(f"{fpath} is {len(raw)} bytes of UTF-8, at most {f.length} fit")
            out[f.name] = raw.ljust(f.length, b"\0")
            continue
        one = (lambda v, p: _to_plain(SPEC.records[f.type_name], v, p)) if f.kind == "record" else (lambda v, p: _check_scalar(f, v, p))
        if f.is_array:
            if not isinstance(value, (list, tuple)) or len(value) != f.length:
                raise ProtocolValueError(f"{fpath} must be a list of exactly {f.length} items")
            out[f.name] = [one(v, f"{fpath}[{i}]") for i, v in enumerate(value)]
        else:
            out[f.name] = one(value, fpath)
    return out


def _converter(rec: RecordDef) -> Callable[[Any], Any]:
    """construct Container -> dataclass, one closure per record, built once."""
    cls = RECORDS.get(rec.name) or MESSAGES[rec.name]
    steps: list[tuple[str, Callable[[Any], Any], bool]] = []
    for f in rec.fields:
        if f.kind == "record":
            conv = _converter(SPEC.records[f.type_name])
        elif f.kind == "enum":
            enum_cls, known = ENUMS[f.type_name], set(SPEC.enums[f.type_name].values.values())
            conv = lambda v, c=enum_cls, k=known: c(v) if v in k else v  # unknown values stay ints
        elif f.kind == "flags":
            conv = FLAGS[f.type_name]
        elif f.kind == "text":
            conv = lambda v: bytes(v).split(b"\0", 1)[0].decode("utf-8", errors="replace")
        elif f.type_name == "bool":
            conv = bool
        else:
            conv = None
        steps.append((f.name, conv, f.is_array))

    def convert(container: Any) -> Any:
        kwargs = {}
        for name, conv, is_array in steps:
            v = container[name]
            if conv is None:
                kwargs[name] = list(v) if is_array else v
            else:
                kwargs[name] = [conv(x) for x in v] if is_array else conv(v)
        return cls(**kwargs)

    return convert


_CONSTRUCT_PRIMITIVES = {
    "u8": cs.Int8ul, "i8": cs.Int8sl, "u16": cs.Int16ul, "i16": cs.Int16sl,
    "u32": cs.Int32ul, "i32": cs.Int32sl, "f32": cs.Float32l, "bool": cs.Int8ul,
}


def _construct(rec: RecordDef) -> cs.Construct:
    members = []
    for f in rec.fields:
        if f.kind == "text":
            sub = cs.Bytes(f.length)
        else:
            sub = _construct(SPEC.records[f.type_name]) if f.kind == "record" else _CONSTRUCT_PRIMITIVES[f.base.name]
            if f.is_array:
                sub = cs.Array(f.length, sub)
        members.append(f.name / sub)
    return cs.Struct(*members)


@dataclass
class _Layout:
    spec: MessageDef
    struct: Any  # compiled construct
    convert: Callable[[Any], Any]


_LAYOUTS: dict[int, _Layout] = {}
for _msg in SPEC.messages.values():
    _s = _construct(_msg)
    assert _s.sizeof() == _msg.wire_size, _msg.name
    _LAYOUTS[_msg.id] = _Layout(_msg, _s.compile(), _converter(_msg))


# ---- payloads and frames ------------------------------------------------------------------------------

def _layout_of(message: Any) -> _Layout:
    layout = _LAYOUTS.get(getattr(type(message), "TYPE_ID", -1))
    if layout is None or MESSAGES_BY_ID[layout.spec.id] is not type(message):
        raise ProtocolValueError(f"{type(message).__name__} is not a message type of this protocol")
    return layout


def encode_payload(message: Any) -> bytes:
    layout = _layout_of(message)
    return layout.struct.build(_to_plain(layout.spec, message, layout.spec.name))


def decode_payload(type_id: int, payload: bytes) -> Any:
    """Payload bytes -> message. Raises ValueError for an unknown type or a wrong length."""
    layout = _LAYOUTS.get(type_id)
    if layout is None:
        raise ValueError(f"unknown message type 0x{type_id:02X}")
    if len(payload) != layout.spec.wire_size:
        raise ValueError(f"{layout.spec.name} payload is {layout.spec.wire_size} bytes, got {len(payload)}")
    return layout.convert(layout.struct.parse(payload))


_DEFAULT_ROUTE = {  # direction -> (source, destination)
    "host->lead": (HOST, LEAD),
    "lead->host": (LEAD, HOST),
    "lead->locals": (LEAD, BROADCAST),
    "locals->lead": (LOCAL_ADDRESSES[0], LEAD),
}


def cobs_encode(data: bytes) -> bytes:
    """Consistent Overhead Byte Stuffing: each zero-separated run becomes blocks of at most 254 bytes."""
    out = bytearray()
    for run in data.split(b"\0"):
        while len(run) >= 254:
            out.append(0xFF)
            out += run[:254]
            run = run[254:]
        out.append(len(run) + 1)
        out += run
    return bytes(out)


def cobs_decode(data: bytes) -> bytes:
    """Inverse of cobs_encode; raises ValueError on a zero byte or a block that runs past the end."""
    out = bytearray()
    i, n = 0, len(data)
    while i < n:
        code = data[i]
        end = i + code
        if code == 0 or end > n:
            raise ValueError("invalid COBS block")
        out += data[i + 1 : end]
        if 0 in data[i + 1 : end]:
            raise ValueError("zero byte inside a COBS frame")
        i = end
        if code != 0xFF and i < n:
            out.append(0)
    return bytes(out)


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


@dataclass(frozen=True)
class Packet:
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

    def as_dict(self) -> dict[str, int]:
        return dataclasses.asdict(self)


_U32_MAX = 0xFFFFFFFF
_MAX_ENCODED = MAX_FRAME_SIZE - 1  # without the delimiter
_HANDSHAKE_ID = SPEC.messages[HANDSHAKE_MESSAGE].id
_HANDSHAKE_PREFIX = struct.Struct("<IB3B")


class FrameDecoder:
    """Stream decoder: feed it bytes as they arrive; it returns every packet they complete.

    Checks, in this order, at each delimiter: COBS, minimum size, CRC, header length, protocol version,
    type, payload size. A HELLO_REPLY from a different protocol version or layout is still returned, as a
    ForeignHelloReply carrying the sender's schema hash, so the handshake can say what is wrong."""

    def __init__(self) -> None:
        self.stats = DecoderStats()
        self._buffer = bytearray()
        self._discarding = False

    def _count(self, name: str) -> None:
        value = getattr(self.stats, name)
        if value < _U32_MAX:
            setattr(self.stats, name, value + 1)

    def feed(self, data: bytes) -> list[Packet]:
        packets: list[Packet] = []
        start = 0
        while True:
            stop = data.find(b"\0", start)
            chunk = data[start:] if stop < 0 else data[start:stop]
            if not self._discarding:
                if len(self._buffer) + len(chunk) > _MAX_ENCODED:
                    self._count("overruns")
                    self._discarding = True
                    self._buffer.clear()
                else:
                    self._buffer += chunk
            if stop < 0:
                return packets
            if not self._discarding and self._buffer:
                packet = self._frame(bytes(self._buffer))
                if packet is not None:
                    packets.append(packet)
            self._buffer.clear()
            self._discarding = False
            start = stop + 1

    def _frame(self, encoded: bytes) -> Packet | None:
        try:
            body = cobs_decode(encoded)
        except ValueError:
            self._count("framing_errors")
            return None
        if len(body) < HEADER_SIZE + 2:
            self._count("framing_errors")
            return None
        if crc16(body[:-2]) != _CRC.unpack_from(body, len(body) - 2)[0]:
            self._count("crc_errors")
            return None
        version, src, dst, type_id, seq, length = _HEADER.unpack_from(body)
        payload = body[HEADER_SIZE:-2]
        if length != len(payload):
            self._count("framing_errors")
            return None
        layout = _LAYOUTS.get(type_id)
        foreign = version != PROTOCOL_VERSION or (layout is not None and len(payload) != layout.spec.wire_size)
        if type_id == _HANDSHAKE_ID and foreign and len(payload) >= _HANDSHAKE_PREFIX.size:
            self._count("version_mismatches" if version != PROTOCOL_VERSION else "framing_errors")
            schema, proto, *fw = _HANDSHAKE_PREFIX.unpack_from(payload)
            return Packet(src, dst, seq, type_id, ForeignHelloReply(schema, proto, tuple(fw)), version)
        if version != PROTOCOL_VERSION:
            self._count("version_mismatches")
            return None
        if layout is None:
            self._count("unknown_types")
            return None
        if len(payload) != layout.spec.wire_size:
            self._count("framing_errors")
            return None
        self._count("frames_ok")
        return Packet(src, dst, seq, type_id, layout.convert(layout.struct.parse(payload)), version)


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


def flatten(obj: Any, prefix: str = "") -> list[tuple[str, Any]]:
    """(path, value) for every scalar of a message or record, in wire order, e.g. `nodes[0].motor[1].duty`.
    Enums and flags become ints. Used to compare with other implementations field by field."""
    out: list[tuple[str, Any]] = []
    for f in obj.SPEC.fields:
        value = getattr(obj, f.name)
        path = f"{prefix}{f.name}"
        items = list(enumerate(value)) if f.is_array else [(None, value)]
        for i, v in items:
            p = path if i is None else f"{path}[{i}]"
            if f.kind == "record":
                out.extend(flatten(v, p + "."))
            elif f.kind == "text":
                out.append((p, v))
            else:
                out.append((p, float(v) if f.base.is_float else int(v)))
    return out


assert all(PRIMITIVES[p].size == cs.Struct("v" / c).sizeof() for p, c in _CONSTRUCT_PRIMITIVES.items())
