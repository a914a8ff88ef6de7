"""A packet-spec mismatch is reported to the user, never taken for line noise: the lead's own (counted, and
refused at the handshake) and a local's (named with its hash and what to do)."""

from __future__ import annotations

import dataclasses

import pytest

from host_bus_support import FakeLead, Pty
from test_host_bus_client import lead_with_nodes
from panovine import protocol as wire
from panovine.host.bus_client import BusClient, SchemaMismatch, node_spec_mismatches


@pytest.fixture
def pty():
    p = Pty()
    yield p
    p.close()


def test_hello_replies_of_another_spec_are_counted_and_refused(pty):
    hello = wire.HelloReply(schema_hash=wire.SCHEMA_HASH ^ 0x5A5A, protocol_version=wire.PROTOCOL_VERSION)
    client = BusClient(str(pty.path), handshake_timeout=0.5)
    with FakeLead(pty, hello=hello), pytest.raises(SchemaMismatch, match="reflash the lead"):
        client.connect()
    assert client.foreign_hello_replies >= 1


def test_locals_of_another_spec_are_named_with_their_hash_and_what_to_do(pty):
    hello = lead_with_nodes(1, 2, 3)
    hello.nodes[1] = dataclasses.replace(hello.nodes[1], schema_hash=0x12345678, firmware=wire.FirmwareVersion(0, 9, 2))
    with FakeLead(pty, hello=hello), BusClient(str(pty.path), handshake_timeout=1.0) as bus:
        (mismatch,) = bus.node_spec_mismatches()
        assert bus.foreign_hello_replies == 0  # the lead itself matches
    assert (mismatch.node, mismatch.schema_hash, mismatch.firmware) == (2, 0x12345678, "0.9.2")
    text = mismatch.message()
    assert "node 2 (firmware 0.9.2) runs packet spec 0x12345678" in text and f"this host 0x{wire.SCHEMA_HASH:08X}" in text
    assert "reflash it (pio run -e teensy_local -t upload" in text


def test_absent_nodes_are_not_mismatches():
    hello = lead_with_nodes(1)  # nodes 2-6 absent, their hash fields zero
    assert node_spec_mismatches(hello) == []
