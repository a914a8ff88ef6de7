"""The spec loader rejects invalid specs with messages naming file, message and field; the schema hash
covers exactly what decides the bytes; generated files are checked fresh."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from panovine import protocol
from panovine.protocol import generate
from panovine.protocol.spec import SPEC_PATH, SpecError, load_spec

BASE = yaml.safe_load(SPEC_PATH.read_text())


def write_spec(tmp_path: Path, mutate) -> Path:
    data = yaml.safe_load(SPEC_PATH.read_text())
    mutate(data)
    path = tmp_path / "spec.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def field(data, message, name):
    return next(f for f in data["messages"][message]["fields"] if f["name"] == name)


def test_the_shipped_spec_loads():
    spec = load_spec()
    assert spec.version == BASE["protocol"]["version"]
    assert 0 <= spec.schema_hash < 2**32
    assert all(m.wire_size <= spec.max_payload for m in spec.messages.values())


@pytest.mark.parametrize(
    "mutate, expected",
    [
        (lambda d: field(d, "HELLO", "nonce").update(type="u24"), "message HELLO field nonce: unknown type 'u24'"),
        (lambda d: d["messages"]["ESTOP"].update(id=0x01), "message ESTOP: duplicate id 0x01 (also used by HELLO)"),
        (lambda d: d["messages"]["HELLO"]["fields"].append({"name": "nonce", "type": "u8"}), "message HELLO field nonce: duplicate field name"),
        (lambda d: d["records"].update(MotorMode={"fields": [{"name": "x", "type": "u8"}]}), "enums.MotorMode: duplicate type name (also in records)"),
        (lambda d: d["messages"]["LOG"]["fields"][2].pop("length"), "message LOG field text: char (text) fields need a length"),
        (lambda d: field(d, "PRESSURE_SETPOINT", "setpoint_mv").update(range=[0, 70000]), "message PRESSURE_SETPOINT field setpoint_mv: range [0, 70000] is outside what u16 can hold"),
        (lambda d: field(d, "PRESSURE_SETPOINT", "setpoint_mv").update(range=[10, 5]), "range min 10 is above max 5"),
        (lambda d: field(d, "PRESSURE_SETPOINT", "setpoint_mv").update(length="no_such_constant"), "array length 'no_such_constant' is not a constant"),
        (lambda d: field(d, "JOINT_COMMANDS", "nodes").update(length=12), "message JOINT_COMMANDS: payload is 264 bytes, more than protocol.max_payload = 255"),
        (lambda d: d["enums"]["MotorMode"]["values"].update(extra={"value": 300}), "enum MotorMode.extra: value 300 does not fit u8"),
        (lambda d: d["flags"]["NodeStatus"]["bits"].update(extra={"bit": 16}), "flags NodeStatus.extra: bit 16 does not fit u16"),
        (lambda d: d["records"]["NodeMotors"]["fields"].append({"name": "loop", "type": "NodeMotors"}), "record NodeMotors: contains itself"),
        (lambda d: d["messages"]["HELLO_REPLY"]["fields"].reverse(), "message HELLO_REPLY: must start with the frozen fields"),
        (lambda d: d["framing"]["crc"].update(check=0x1234), "framing.crc: parameters give check value 0x6F91, spec says 0x1234"),
        (lambda d: d["messages"]["HELLO"].update(colour="red"), "message HELLO: unknown key(s) ['colour']"),
    ],
)
def test_invalid_specs_are_rejected_naming_file_message_and_field(tmp_path, mutate, expected):
    path = write_spec(tmp_path, mutate)
    with pytest.raises(SpecError) as err:
        load_spec(path)
    assert str(err.value).startswith(str(path))
    assert expected in str(err.value)


def test_schema_hash_ignores_docs_and_follows_the_layout(tmp_path):
    base = load_spec().schema_hash

    def redoc(d):
        field(d, "HELLO", "nonce")["doc"] = "reworded"
        field(d, "PRESSURE_SETPOINT", "setpoint_mv")["unit"] = "millivolt"

    assert load_spec(write_spec(tmp_path, redoc)).schema_hash == base
    changes = [
        lambda d: field(d, "HELLO", "nonce").update(type="i32"),
        lambda d: field(d, "HELLO", "nonce").update(name="token"),
        lambda d: d["messages"]["HELLO"]["fields"].append({"name": "extra", "type": "u8"}),
        lambda d: d["enums"]["MotorMode"]["values"]["brake"].update(value=9),
        lambda d: d["messages"]["ESTOP"].update(id=0x0E),
        lambda d: d["protocol"].update(version=2),
    ]
    hashes = {load_spec(write_spec(tmp_path, change)).schema_hash for change in changes}
    assert base not in hashes and len(hashes) == len(changes)


def test_generated_files_are_fresh():
    assert generate.stale() == []


def test_check_command_names_a_stale_file(tmp_path):
    root = tmp_path / "repo"
    generate.write(root)
    assert generate.stale(root) == []
    header = root / generate.CPP_HEADER
    header.write_text(header.read_text().replace("kSchemaHash", "kSchemaHashEdited"))
    result = subprocess.run([sys.executable, "-m", "panovine", "protocol", "check", "--root", str(root)], capture_output=True, text=True)
    assert result.returncode == 1
    assert str(generate.CPP_HEADER) in result.stderr and "panovine protocol generate" in result.stderr
    ok = subprocess.run([sys.executable, "-m", "panovine", "protocol", "check"], capture_output=True, text=True)
    assert ok.returncode == 0, ok.stderr


def test_generated_files_say_so_in_their_first_line():
    for rel, text in generate.outputs().items():
        first = text.splitlines()[0]
        assert "GENERATED by `panovine protocol generate` from protocol/spec.yaml" in first, rel


def test_generate_rejects_a_bad_spec_with_one_line(tmp_path):
    path = write_spec(tmp_path, lambda d: field(d, "HELLO", "nonce").update(type="u24"))
    result = subprocess.run([sys.executable, "-m", "panovine", "protocol", "generate", "--spec", str(path), "--root", str(tmp_path)],
                            capture_output=True, text=True)
    assert result.returncode == 1
    assert result.stderr.strip().count("\n") == 0 and "unknown type 'u24'" in result.stderr
    assert "Traceback" not in result.stderr


def test_docs_list_every_message_with_units_and_ranges():
    text = generate.render_docs(load_spec())
    for name in BASE["messages"]:
        assert f"### {name}" in text
    assert "| `setpoint_mv` | u16 | × 0.001 V | 0 … 10000 |" in text


def test_the_python_messages_are_static_typed_dataclasses_with_the_specs_docs():
    import dataclasses
    import inspect
    import typing

    from panovine.protocol import messages

    source = inspect.getsource(messages.BusConfig)  # written out in the module, not made at import time
    assert "class BusConfig:" in source and "bus_baud: int = 2000000" in source
    hints = typing.get_type_hints(messages.BusSnapshot)
    assert hints["lead_status"] is messages.LeadStatus and hints["nodes"] == list[messages.NodeSnapshot]
    assert typing.get_type_hints(messages.Log)["text"] is str
    spec = protocol.SPEC
    for name, cls in messages.MESSAGES.items():
        assert dataclasses.is_dataclass(cls) and cls.TYPE_ID == spec.messages[name].id
        assert [f.name for f in dataclasses.fields(cls)] == [f.name for f in spec.messages[name].fields]
        assert cls.__doc__.startswith(" ".join(spec.messages[name].doc.split())[:40])
    # the spec's units, scales and allowed values reach the classes and the field docs
    assert messages.NodeSnapshot.SCALES["imu_quat"] == 1 / 16384
    assert messages.BusConfig.ALLOWED["bus_baud"] == (1_000_000, 1_500_000, 2_000_000, 3_000_000, 4_000_000, 6_000_000)
    assert '"""IMU orientation quaternion w, x, y, z [x 6.10352e-05 1 (unit quaternion, Q14); range [-16384, 16384]]"""' \
        in inspect.getsource(messages.NodeSnapshot)


def test_defaults_and_allowed_values_are_checked_against_the_type(tmp_path):
    def spec_with(**changes) -> Path:
        data = yaml.safe_load(SPEC_PATH.read_text())
        baud = next(f for f in data["records"]["BusConfig"]["fields"] if f["name"] == "bus_baud")
        baud.update(changes)
        path = tmp_path / "spec.yaml"
        path.write_text(yaml.safe_dump(data, sort_keys=False))
        return path

    for changes, message in [
        ({"default": 2_500_000}, "default 2500000 is not one of values"),
        ({"values": [1_000_000, 1_000_000]}, "values repeat"),
        ({"values": [2**33], "default": 2**33}, "outside"),
        ({"default": None}, "a field with values needs a default"),
        ({"scale": -1}, "scale must be a positive number"),
    ]:
        with pytest.raises(SpecError, match=message):
            load_spec(spec_with(**changes))
