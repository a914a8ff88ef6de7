"""Load and validate the packet spec (`spec.yaml`) into a typed model shared by both code generators
and the Python codec. Every error names the file and the item (message, field) it is about."""

from __future__ import annotations

import json
import zlib
from dataclasses import dataclass, field
from pathlib import Path

import yaml

SPEC_PATH = Path(__file__).with_name("spec.yaml")


class SpecError(ValueError):
    pass


@dataclass(frozen=True)
class Primitive:
    name: str
    size: int
    struct_char: str  # Python `struct` format character (little-endian is applied by the user)
    cpp: str
    minimum: float
    maximum: float
    is_float: bool = False


PRIMITIVES: dict[str, Primitive] = {
    p.name: p
    for p in (
        Primitive("u8", 1, "B", "uint8_t", 0, 0xFF),
        Primitive("i8", 1, "b", "int8_t", -0x80, 0x7F),
        Primitive("u16", 2, "H", "uint16_t", 0, 0xFFFF),
        Primitive("i16", 2, "h", "int16_t", -0x8000, 0x7FFF),
        Primitive("u32", 4, "I", "uint32_t", 0, 0xFFFFFFFF),
        Primitive("i32", 4, "i", "int32_t", -0x80000000, 0x7FFFFFFF),
        Primitive("f32", 4, "f", "float", -3.4028234663852886e38, 3.4028234663852886e38, is_float=True),
        Primitive("bool", 1, "B", "bool", 0, 1),
        Primitive("char", 1, "B", "char", 0, 0xFF),
    )
}


@dataclass(frozen=True)
class EnumDef:
    name: str
    base: Primitive
    values: dict[str, int]
    value_docs: dict[str, str]
    doc: str


@dataclass(frozen=True)
class FlagsDef:
    name: str
    base: Primitive
    bits: dict[str, int]
    bit_docs: dict[str, str]
    doc: str


@dataclass(frozen=True)
class Field:
    name: str
    type_name: str
    kind: str  # "primitive" | "text" | "enum" | "flags" | "record"
    base: Primitive | None  # the wire scalar for primitive/text/enum/flags; None for records
    length: int | None  # fixed array length (always set for text)
    unit: str
    range: tuple[float, float] | None
    doc: str
    scale: float | None = None  # physical value = raw value x scale (in `unit`)
    values: tuple[float, ...] | None = None  # the only values allowed (e.g. the baud rates)
    default: float | None = None  # the value a new record holds (else zero, or the range's minimum)

    @property
    def is_array(self) -> bool:
        return self.length is not None and self.kind != "text"

    @property
    def initial(self) -> float:
        """The value a new numeric field holds: its default, else zero, else (a range that excludes zero)
        the range's minimum, so that a record made of initial values always encodes."""
        if self.default is not None:
            return self.default
        zero = 0.0 if self.base is not None and self.base.is_float else 0
        return self.range[0] if self.range and not self.range[0] <= zero <= self.range[1] else zero


@dataclass
class RecordDef:
    name: str
    fields: list[Field]
    doc: str
    wire_size: int = 0


@dataclass
class MessageDef(RecordDef):
    id: int = 0
    direction: str = ""

    @property
    def class_name(self) -> str:
        return "".join(part.capitalize() for part in self.name.split("_"))


@dataclass
class Spec:
    path: Path
    name: str
    version: int
    max_payload: int
    framing_doc: str
    delimiter: int
    crc: dict
    header: list[Field]
    header_size: int
    addresses: dict[str, int]
    constants: dict[str, int]
    enums: dict[str, EnumDef]
    flags: dict[str, FlagsDef]
    records: dict[str, RecordDef]
    messages: dict[str, MessageDef]  # in declaration order
    schema_hash: int = 0
    raw_text: str = field(default="", repr=False)

    def message_by_id(self, type_id: int) -> MessageDef | None:
        return next((m for m in self.messages.values() if m.id == type_id), None)

    @property
    def max_frame_size(self) -> int:
        """Largest encoded frame: COBS adds one byte per 254 data bytes (plus one), then the delimiter."""
        raw = self.header_size + self.max_payload + 2
        return raw + (raw + 253) // 254 + 1


# HELLO_REPLY starts with these fields in every protocol version, so a host can read a foreign
# firmware's identity even when the rest of the layout differs.
HANDSHAKE_MESSAGE = "HELLO_REPLY"
HANDSHAKE_PREFIX = (("schema_hash", "u32"), ("protocol_version", "u8"), ("firmware", "FirmwareVersion"))
HEADER_FIELDS = ("version", "source", "destination", "type", "sequence", "length")


def crc16_mcrf4xx_reference(data: bytes, poly: int, init: int, xor_out: int) -> int:
    """Bitwise reflected CRC-16, used only to check that the spec's CRC parameters match its check value."""
    reflected_poly = int(f"{poly:016b}"[::-1], 2)
    crc = init
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = (crc >> 1) ^ reflected_poly if crc & 1 else crc >> 1
    return crc ^ xor_out


class _Loader:
    def __init__(self, path: Path, text: str):
        self.path = path
        self.text = text

    def fail(self, where: str, what: str) -> SpecError:
        return SpecError(f"{self.path}: {where}: {what}")

    def require(self, data: dict, key: str, where: str, kind: type | tuple = object):
        if not isinstance(data, dict) or key not in data:
            raise self.fail(where, f"missing '{key}'")
        value = data[key]
        if not isinstance(value, kind) or (kind is int and isinstance(value, bool)):
            raise self.fail(where, f"'{key}' must be {getattr(kind, '__name__', kind)}, got {value!r}")
        return value

    def check_keys(self, data: dict, allowed: set[str], where: str) -> None:
        if not isinstance(data, dict):
            raise self.fail(where, f"expected a mapping, got {type(data).__name__}")
        unknown = set(data) - allowed
        if unknown:
            raise self.fail(where, f"unknown key(s) {sorted(unknown)}; allowed: {sorted(allowed)}")

    def load(self) -> Spec:
        try:
            doc = yaml.safe_load(self.text)
        except yaml.YAMLError as err:
            raise SpecError(f"{self.path}: not valid YAML: {err}") from None
        self.check_keys(doc, {"protocol", "framing", "addresses", "constants", "enums", "flags", "records", "messages"}, "top level")
        proto = self.require(doc, "protocol", "top level", dict)
        self.check_keys(proto, {"name", "version", "max_payload"}, "protocol")
        version = self.require(proto, "version", "protocol", int)
        max_payload = self.require(proto, "max_payload", "protocol", int)
        if not 0 <= version <= 255:
            raise self.fail("protocol.version", f"{version} does not fit the header's u8")
        if not 1 <= max_payload <= 255:
            raise self.fail("protocol.max_payload", f"{max_payload} must be 1..255 (the header length is a u8)")

        self.constants = {}
        for name, value in (doc.get("constants") or {}).items():
            if not isinstance(value, int) or isinstance(value, bool) or value <= 0:
                raise self.fail(f"constants.{name}", f"must be a positive integer, got {value!r}")
            self.constants[name] = value

        addresses = self._addresses(doc.get("addresses"))
        self.type_sections = {s: doc.get(s) or {} for s in ("enums", "flags", "records")}
        for section, names in self.type_sections.items():
            for name in names:
                self._unique_type_name(name, section)
        self.enums = {n: self._enum(n, d) for n, d in self.type_sections["enums"].items()}
        self.flags = {n: self._flags(n, d) for n, d in self.type_sections["flags"].items()}
        self.record_data = self.type_sections["records"]
        self.records: dict[str, RecordDef] = {}
        for name in self.record_data:
            self._record(name, ())

        framing = self.require(doc, "framing", "top level", dict)
        self.check_keys(framing, {"doc", "delimiter", "crc", "header"}, "framing")
        crc = self._crc(self.require(framing, "crc", "framing", dict))
        header = [self._field(d, "framing.header", i) for i, d in enumerate(self.require(framing, "header", "framing", list))]
        if tuple(f.name for f in header) != HEADER_FIELDS or any(f.type_name != "u8" for f in header):
            raise self.fail("framing.header", f"must be the u8 fields {list(HEADER_FIELDS)} in this order")
        delimiter = self.require(framing, "delimiter", "framing", int)
        if delimiter != 0:
            raise self.fail("framing.delimiter", "COBS framing needs the delimiter 0x00")

        messages: dict[str, MessageDef] = {}
        ids: dict[int, str] = {}
        for name, data in (self.require(doc, "messages", "top level", dict)).items():
            where = f"message {name}"
            if not name.isupper() or not name.replace("_", "").isalnum():
                raise self.fail(where, "message names are UPPER_SNAKE_CASE")
            self.check_keys(data, {"id", "direction", "doc", "fields"}, where)
            type_id = self.require(data, "id", where, int)
            if not 0 <= type_id <= 255:
                raise self.fail(where, f"id {type_id} does not fit the header's u8")
            if type_id in ids:
                raise self.fail(where, f"duplicate id 0x{type_id:02X} (also used by {ids[type_id]})")
            ids[type_id] = name
            msg = MessageDef(name=name, fields=self._fields(data.get("fields") or [], where), doc=str(data.get("doc", "")).strip(),
                             id=type_id, direction=str(self.require(data, "direction", where, str)))
            if msg.class_name in self.enums or msg.class_name in self.flags or msg.class_name in self.records:
                raise self.fail(where, f"its class name {msg.class_name} clashes with a type of the same name")
            msg.wire_size = self._size(msg.fields)
            if msg.wire_size > max_payload:
                raise self.fail(where, f"payload is {msg.wire_size} bytes, more than protocol.max_payload = {max_payload}")
            messages[name] = msg
        self._check_handshake(messages)

        spec = Spec(
            path=self.path, name=str(proto.get("name", "")), version=version, max_payload=max_payload,
            framing_doc=str(framing.get("doc", "")).strip(), delimiter=delimiter, crc=crc, header=header,
            header_size=len(header), addresses=addresses, constants=self.constants, enums=self.enums,
            flags=self.flags, records=self.records, messages=messages, raw_text=self.text,
        )
        spec.schema_hash = schema_hash(spec)
        return spec

    def _addresses(self, data) -> dict[str, int]:
        self.check_keys(data, {"lead", "local_first", "local_last", "host", "broadcast"}, "addresses")
        out = {k: self.require(data, k, "addresses", int) for k in ("lead", "local_first", "local_last", "host", "broadcast")}
        if any(not 0 <= v <= 255 for v in out.values()):
            raise self.fail("addresses", "every address must fit a u8")
        if not out["lead"] < out["local_first"] <= out["local_last"] < out["host"] < out["broadcast"]:
            raise self.fail("addresses", "expected lead < local_first <= local_last < host < broadcast")
        return out

    def _crc(self, data: dict) -> dict:
        self.check_keys(data, {"name", "poly", "init", "reflected", "xor_out", "check"}, "framing.crc")
        crc = {k: self.require(data, k, "framing.crc") for k in ("name", "poly", "init", "reflected", "xor_out", "check")}
        if crc["reflected"] is not True:
            raise self.fail("framing.crc", "only reflected CRC-16 is supported")
        got = crc16_mcrf4xx_reference(b"123456789", crc["poly"], crc["init"], crc["xor_out"])
        if got != crc["check"]:
            raise self.fail("framing.crc", f"parameters give check value 0x{got:04X}, spec says 0x{crc['check']:04X}")
        return crc

    def _unique_type_name(self, name: str, section: str) -> None:
        if name in PRIMITIVES:
            raise self.fail(f"{section}.{name}", "shadows a primitive type")
        taken = [s for s, names in self.type_sections.items() if name in names and s != section]
        if taken:
            raise self.fail(f"{section}.{name}", f"duplicate type name (also in {taken[0]})")
        if not name[:1].isupper():
            raise self.fail(f"{section}.{name}", "type names are CamelCase")

    def _base(self, data: dict, where: str, allowed: tuple[str, ...]) -> Primitive:
        base = self.require(data, "type", where, str)
        if base not in allowed:
            raise self.fail(where, f"type must be one of {list(allowed)}, got {base!r}")
        return PRIMITIVES[base]

    def _enum(self, name: str, data: dict) -> EnumDef:
        where = f"enum {name}"
        self.check_keys(data, {"type", "doc", "values"}, where)
        base = self._base(data, where, ("u8", "u16"))
        values, docs = {}, {}
        for vname, vdata in self.require(data, "values", where, dict).items():
            value = self.require(vdata, "value", f"{where}.{vname}", int)
            if not base.minimum <= value <= base.maximum:
                raise self.fail(f"{where}.{vname}", f"value {value} does not fit {base.name}")
            if value in values.values():
                raise self.fail(f"{where}.{vname}", f"duplicate value {value}")
            values[vname], docs[vname] = value, str(vdata.get("doc", ""))
        if not values:
            raise self.fail(where, "needs at least one value")
        return EnumDef(name, base, values, docs, str(data.get("doc", "")).strip())

    def _flags(self, name: str, data: dict) -> FlagsDef:
        where = f"flags {name}"
        self.check_keys(data, {"type", "doc", "bits"}, where)
        base = self._base(data, where, ("u8", "u16", "u32"))
        bits, docs = {}, {}
        for bname, bdata in self.require(data, "bits", where, dict).items():
            bit = self.require(bdata, "bit", f"{where}.{bname}", int)
            if not 0 <= bit < 8 * base.size:
                raise self.fail(f"{where}.{bname}", f"bit {bit} does not fit {base.name}")
            if bit in bits.values():
                raise self.fail(f"{where}.{bname}", f"duplicate bit {bit}")
            bits[bname], docs[bname] = bit, str(bdata.get("doc", ""))
        return FlagsDef(name, base, bits, docs, str(data.get("doc", "")).strip())

    def _record(self, name: str, stack: tuple[str, ...]) -> RecordDef:
        if name in self.records:
            return self.records[name]
        if name in stack:
            raise self.fail(f"record {name}", f"contains itself ({' -> '.join(stack + (name,))})")
        data = self.record_data[name]
        where = f"record {name}"
        self.check_keys(data, {"doc", "fields"}, where)
        fields = self._fields(self.require(data, "fields", where, list), where, stack + (name,))
        if not fields:
            raise self.fail(where, "needs at least one field")
        rec = RecordDef(name=name, fields=fields, doc=str(data.get("doc", "")).strip())
        rec.wire_size = self._size(fields)
        self.records[name] = rec
        return rec

    def _fields(self, items: list, where: str, stack: tuple[str, ...] = ()) -> list[Field]:
        if not isinstance(items, list):
            raise self.fail(where, "'fields' must be a list")
        fields = [self._field(item, where, i, stack) for i, item in enumerate(items)]
        seen: set[str] = set()
        for f in fields:
            if f.name in seen:
                raise self.fail(f"{where} field {f.name}", "duplicate field name")
            seen.add(f.name)
        return fields

    def _field(self, data: dict, where: str, index: int, stack: tuple[str, ...] = ()) -> Field:
        name = data.get("name") if isinstance(data, dict) else None
        fwhere = f"{where} field {name or f'#{index}'}"
        self.check_keys(data, {"name", "type", "length", "unit", "range", "doc", "scale", "values", "default"}, fwhere)
        name = self.require(data, "name", fwhere, str)
        if not name.isidentifier() or name != name.lower():
            raise self.fail(fwhere, "field names are lower_snake_case identifiers")
        type_name = self.require(data, "type", fwhere, str)
        length = data.get("length")
        if isinstance(length, str):
            if length not in self.constants:
                raise self.fail(fwhere, f"array length {length!r} is not a constant")
            length = self.constants[length]
        elif length is not None and (not isinstance(length, int) or isinstance(length, bool) or length <= 0):
            raise self.fail(fwhere, f"array length must be a positive integer or a constant, got {length!r}")

        if type_name == "char":
            kind, base = "text", PRIMITIVES["char"]
            if length is None:
                raise self.fail(fwhere, "char (text) fields need a length")
        elif type_name in PRIMITIVES:
            kind, base = "primitive", PRIMITIVES[type_name]
        elif type_name in self.enums:
            kind, base = "enum", self.enums[type_name].base
        elif type_name in self.flags:
            kind, base = "flags", self.flags[type_name].base
        elif type_name in self.record_data:
            kind, base = "record", None
            self._record(type_name, stack)
        else:
            raise self.fail(fwhere, f"unknown type {type_name!r}")

        value_range = data.get("range")
        if value_range is not None:
            if kind != "primitive" or type_name == "bool":
                raise self.fail(fwhere, "'range' applies only to numeric primitive fields")
            if (not isinstance(value_range, list) or len(value_range) != 2
                    or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value_range)):
                raise self.fail(fwhere, f"range must be [min, max], got {value_range!r}")
            lo, hi = value_range
            if lo > hi:
                raise self.fail(fwhere, f"range min {lo} is above max {hi}")
            if lo < base.minimum or hi > base.maximum:
                raise self.fail(fwhere, f"range [{lo}, {hi}] is outside what {type_name} can hold [{base.minimum:g}, {base.maximum:g}]")
            if not base.is_float and (lo != int(lo) or hi != int(hi)):
                raise self.fail(fwhere, f"range of an integer field must be integers, got [{lo}, {hi}]")
            value_range = (lo, hi)
        scale, values, default = self._value_metadata(data, fwhere, kind, type_name, base, length, value_range)
        return Field(name=name, type_name=type_name, kind=kind, base=base, length=length,
                     unit=str(data.get("unit", "")), range=value_range, doc=str(data.get("doc", "")),
                     scale=scale, values=values, default=default)

    def _value_metadata(self, data: dict, fwhere: str, kind: str, type_name: str, base: Primitive | None,
                        length: int | None, value_range: tuple[float, float] | None):
        """`scale`, `values` and `default` of a numeric field, checked against its type and range."""
        numeric = kind == "primitive" and type_name != "bool"

        def number(value, what: str) -> float:
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise self.fail(fwhere, f"{what} must be a number, got {value!r}")
            if not base.is_float and value != int(value):
                raise self.fail(fwhere, f"{what} of an integer field must be an integer, got {value!r}")
            lo, hi = value_range or (base.minimum, base.maximum)
            if not lo <= value <= hi:
                raise self.fail(fwhere, f"{what} {value!r} is outside [{lo:g}, {hi:g}]")
            return value

        scale = data.get("scale")
        if scale is not None and (not numeric or isinstance(scale, bool) or not isinstance(scale, (int, float)) or scale <= 0):
            raise self.fail(fwhere, f"scale must be a positive number on a numeric field, got {scale!r}")
        values = data.get("values")
        if values is not None:
            if not numeric or not isinstance(values, list) or not values:
                raise self.fail(fwhere, "values must be a non-empty list of numbers on a numeric field")
            values = tuple(number(v, "each of values") for v in values)
            if len(set(values)) != len(values):
                raise self.fail(fwhere, f"values repeat: {list(values)}")
        default = data.get("default")
        if default is not None:
            if not numeric or length is not None:
                raise self.fail(fwhere, "default applies only to a numeric field that is not an array")
            number(default, "default")
            if values is not None and default not in values:
                raise self.fail(fwhere, f"default {default!r} is not one of values {list(values)}")
        elif values is not None:
            raise self.fail(fwhere, "a field with values needs a default (zero is not one of them)")
        return (None if scale is None else float(scale)), values, default

    def _size(self, fields: list[Field]) -> int:
        total = 0
        for f in fields:
            one = self.records[f.type_name].wire_size if f.kind == "record" else f.base.size
            total += one * (f.length or 1)
        return total

    def _check_handshake(self, messages: dict[str, MessageDef]) -> None:
        msg = messages.get(HANDSHAKE_MESSAGE)
        if msg is None:
            raise self.fail("messages", f"{HANDSHAKE_MESSAGE} is required (the handshake)")
        prefix = tuple((f.name, f.type_name) for f in msg.fields[: len(HANDSHAKE_PREFIX)])
        if prefix != HANDSHAKE_PREFIX or any(f.length for f in msg.fields[: len(HANDSHAKE_PREFIX)]):
            expected = ", ".join(f"{n}: {t}" for n, t in HANDSHAKE_PREFIX)
            raise self.fail(f"message {HANDSHAKE_MESSAGE}", f"must start with the frozen fields ({expected})")


def load_spec(path: str | Path | None = None) -> Spec:
    path = Path(path) if path is not None else SPEC_PATH
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as err:
        raise SpecError(f"{path}: cannot read: {err.strerror}") from None
    return _Loader(path, text).load()


def canonical_form(spec: Spec) -> dict:
    """Everything that decides the bytes on the wire, and nothing else (no docs, units or ranges)."""

    def fields(fs: list[Field]) -> list:
        return [[f.name, f.type_name, f.length or 0] for f in fs]

    return {
        "version": spec.version,
        "max_payload": spec.max_payload,
        "crc": [spec.crc["poly"], spec.crc["init"], spec.crc["xor_out"]],
        "header": fields(spec.header),
        "addresses": spec.addresses,
        "enums": {n: [e.base.name, e.values] for n, e in spec.enums.items()},
        "flags": {n: [f.base.name, f.bits] for n, f in spec.flags.items()},
        "records": {n: fields(r.fields) for n, r in spec.records.items()},
        "messages": [[m.name, m.id, fields(m.fields)] for m in spec.messages.values()],
    }


def schema_hash(spec: Spec) -> int:
    """CRC-32 of the canonical form as compact, key-sorted JSON: 32 bits, reproducible anywhere."""
    text = json.dumps(canonical_form(spec), sort_keys=True, separators=(",", ":"))
    return zlib.crc32(text.encode("utf-8")) & 0xFFFFFFFF
