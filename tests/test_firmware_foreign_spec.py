"""The native build takes another packet spec's header: the simulated firmware then speaks that spec and says so
in its handshake (the host library's test uses this to check that it refuses a foreign firmware)."""

from __future__ import annotations

import re

from panovine import protocol as P
from panovine.firmware import SimBus, build_native, default_build_dir
from panovine.firmware.native import REPO_ROOT
from panovine.protocol import generate
from panovine.protocol.spec import SPEC_PATH, load_spec


def test_firmware_built_from_another_spec_reports_its_schema_hash():
    # A fixed place under build/, so later runs rebuild only what changed (the generator rewrites nothing
    # that is already up to date).
    root = REPO_ROOT / "build" / "foreign-spec"
    root.mkdir(parents=True, exist_ok=True)
    # Another spec the firmware still compiles against: one extra host->lead message.
    text = SPEC_PATH.read_text(encoding="utf-8")
    extra = ("  FOREIGN_PROBE:\n    id: 0x7E\n    direction: host->lead\n    doc: Only in the test's spec.\n"
             "    fields:\n      - {name: value, type: u8, doc: \"anything\"}\n")
    text = re.sub(r"(\nmessages:\n)", r"\1" + extra.replace("\\", "\\\\"), text, count=1)
    spec_file = root / "spec.yaml"
    if not spec_file.exists() or spec_file.read_text(encoding="utf-8") != text:
        spec_file.write_text(text, encoding="utf-8")
    generate.write(root, load_spec(spec_file))
    include = root / "firmware" / "lib" / "panovine_protocol"
    assert (include / "panovine_protocol.h").is_file()

    assert build_native(include) == default_build_dir(include) != default_build_dir()
    with SimBus(nodes=2, protocol_include=include) as sim:
        assert sim.schema_hash != P.SCHEMA_HASH
        sim.host_write(P.encode(P.Hello(nonce=42)))
        sim.advance(0.02)
        replies = [p.message for p in P.FrameDecoder().feed(sim.host_read()) if p.type_id == 0x02]
    assert replies, "no HELLO_REPLY"
    assert replies[0].schema_hash == sim.schema_hash  # the first fields of HELLO_REPLY are frozen: readable
    assert replies[0].schema_hash != P.SCHEMA_HASH
