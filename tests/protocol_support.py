"""Shared helpers for the protocol tests: hypothesis strategies built from the spec, the field-dump format
of tests/native/protocol_harness.cpp, and building that harness."""

from __future__ import annotations

import shutil
import struct
import subprocess
from pathlib import Path

from hypothesis import strategies as st

from panovine import protocol
from panovine.protocol.spec import Field, RecordDef

REPO = Path(__file__).resolve().parent.parent
NATIVE = Path(__file__).resolve().parent / "native"
PROTOCOL_INCLUDE = REPO / "firmware" / "lib" / "panovine_protocol"
SPEC = protocol.SPEC


def _scalar_strategy(f: Field) -> st.SearchStrategy:
    if f.kind == "record":
        return record_strategy(SPEC.records[f.type_name])
    if f.kind == "enum":
        return st.sampled_from(list(protocol.ENUMS[f.type_name]))
    if f.kind == "flags":
        cls = protocol.FLAGS[f.type_name]
        mask = sum(1 << b for b in SPEC.flags[f.type_name].bits.values())
        return st.integers(0, mask).map(lambda v: cls(v & mask))
    if f.type_name == "bool":
        return st.booleans()
    if f.values is not None:
        return st.sampled_from(f.values)
    lo, hi = f.range if f.range else (f.base.minimum, f.base.maximum)
    if f.base.is_float:
        return st.floats(lo, hi, width=32, allow_nan=False, allow_infinity=False)
    return st.integers(int(lo), int(hi))


def _text_strategy(length: int) -> st.SearchStrategy:
    return st.text(st.characters(blacklist_characters="\x00", blacklist_categories=("Cs",)), max_size=length).filter(
        lambda s: len(s.encode("utf-8")) <= length
    )


def record_strategy(rec: RecordDef) -> st.SearchStrategy:
    cls = protocol.RECORDS.get(rec.name) or protocol.MESSAGES[rec.name]
    fields = {}
    for f in rec.fields:
        if f.kind == "text":
            fields[f.name] = _text_strategy(f.length)
        elif f.is_array:
            fields[f.name] = st.lists(_scalar_strategy(f), min_size=f.length, max_size=f.length)
        else:
            fields[f.name] = _scalar_strategy(f)
    return st.builds(cls, **fields)


def message_strategy(name: str) -> st.SearchStrategy:
    return record_strategy(SPEC.messages[name])


any_message = st.one_of([message_strategy(name) for name in SPEC.messages])


def spec_of(obj) -> RecordDef:
    """The spec's description of a message or record instance."""
    return SPEC.messages[obj.NAME] if hasattr(type(obj), "TYPE_ID") else SPEC.records[type(obj).__name__]


def dump(obj, prefix: str = "") -> dict[str, str]:
    """A message as the harness prints it: path -> value text (floats as IEEE bits, text as padded hex)."""
    out: dict[str, str] = {}
    for f in spec_of(obj).fields:
        value = getattr(obj, f.name)
        path = prefix + f.name
        if f.kind == "text":
            out[path] = value.encode("utf-8").ljust(f.length, b"\0").hex()
            continue
        items = list(enumerate(value)) if f.is_array else [(None, value)]
        for i, v in items:
            p = path if i is None else f"{path}[{i}]"
            if f.kind == "record":
                out.update(dump(v, p + "."))
            elif f.base.is_float:
                out[p] = "f:" + struct.pack("<f", v)[::-1].hex()
            else:
                out[p] = str(int(v))
    return out


def parse_dump(items: list[str]) -> dict[str, str]:
    return dict(item.split("=", 1) for item in items if item)


def build_harness(out_dir: Path, source: str, compiler: str = "g++", extra: tuple[str, ...] = ()) -> Path:
    exe = out_dir / Path(source).stem
    cmd = [compiler, "-std=c++17", "-O1", "-g", "-Wall", "-Wextra", "-Werror", f"-I{PROTOCOL_INCLUDE}",
           str(NATIVE / source), "-o", str(exe), *extra]
    result = subprocess.run(cmd, capture_output=True, text=True)
    assert result.returncode == 0, f"building {source} failed:\n{result.stderr}"
    return exe


def have(tool: str) -> bool:
    return shutil.which(tool) is not None


# ---- an independent nested `construct` description of the spec, as an oracle for the flat codec ----

def construct_layout(rec: RecordDef):
    import construct as cs

    primitives = {"u8": cs.Int8ul, "i8": cs.Int8sl, "u16": cs.Int16ul, "i16": cs.Int16sl,
                  "u32": cs.Int32ul, "i32": cs.Int32sl, "f32": cs.Float32l, "bool": cs.Int8ul}
    members = []
    for f in rec.fields:
        if f.kind == "text":
            sub = cs.PaddedString(f.length, "utf8")
        elif f.kind == "record":
            sub = construct_layout(SPEC.records[f.type_name])
        else:
            sub = primitives[f.base.name]
        if f.is_array:
            sub = cs.Array(f.length, sub)
        members.append(f.name / sub)
    return cs.Struct(*members)


def plain(obj):
    """A dataclass message as nested dicts/lists of plain values (what construct builds from and parses to)."""
    out = {}
    for f in spec_of(obj).fields:
        value = getattr(obj, f.name)
        conv = plain if f.kind == "record" else (lambda v: v if isinstance(v, (str, float)) else int(v))
        out[f.name] = [conv(v) for v in value] if f.is_array else conv(value)
    return out


def construct_plain(container):
    """construct's parse result as nested dicts/lists, dropping its private keys."""
    if isinstance(container, dict):
        return {k: construct_plain(v) for k, v in container.items() if not k.startswith("_")}
    if isinstance(container, list):
        return [construct_plain(v) for v in container]
    return container
