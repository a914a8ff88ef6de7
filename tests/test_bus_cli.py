"""`panovine bus`: bad input gives one clear line and a non-zero exit; output formats; capture/decode.
These run against a scripted lead on a pty (fast, exact); tests/test_host_e2e.py runs every command
against the real firmware simulation."""

from __future__ import annotations

import dataclasses
import json
import re
import struct

import pytest

from host_bus_support import FakeLead, Pty, wait_until
from panovine import protocol as wire
from panovine.app.cli import main
from panovine.host.capture import MAGIC, CaptureWriter, decode_capture
from panovine.host.serial_link import RX, TX


BUS_CONFIG = wire.BusConfig(cycle_period_us=2500, slot_timeout_us=180, node_command_timeout_ms=300, host_timeout_ms=350,
                            enabled_mask=0x3F, stats_period_ms=0, reprobe_period_ms=120, bus_baud=2_000_000)


def node_settings(address: int) -> wire.NodeConfigData:
    """Stored settings unlike the firmware defaults, different for every node."""
    return wire.NodeConfigData(address=address, command_timeout_ms=300, position_deadband_ticks=10 + address,
                               position_gain=0.125, stall_timeout_ms=1500 + address, encoder_jump_limit=600)


def six_nodes(missing: tuple[int, ...] = ()) -> wire.HelloReply:
    return wire.HelloReply(
        schema_hash=wire.SCHEMA_HASH, protocol_version=wire.PROTOCOL_VERSION, firmware=wire.FirmwareVersion(0, 3, 1),
        config=BUS_CONFIG, node_count=6 - len(missing),
        nodes=[wire.NodeInfo(present=a not in missing, firmware=wire.FirmwareVersion(0, 3, 1),
                             reset_cause=wire.ResetCause.watchdog if a == 2 else wire.ResetCause.power_on,
                             schema_hash=wire.SCHEMA_HASH if a not in missing else 0, config=node_settings(a))
               for a in range(1, 7)],
    )


@pytest.fixture
def pty():
    p = Pty()
    yield p
    p.close()


def run(capsys, *argv: str) -> tuple[int, str, str]:
    code = main(["bus", *argv])
    out, err = capsys.readouterr()
    return code, out, err


def one_line_error(code: int, err: str, pattern: str, status: int = 1) -> None:
    import re

    assert code == status
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    assert re.search(pattern, lines[0]), lines[0]


# --- bad input ---------------------------------------------------------------------------------------


def test_bad_ports_give_one_line(capsys, tmp_path, monkeypatch):
    monkeypatch.delenv("PANOVINE_PORT", raising=False)
    one_line_error(*run(capsys, "scan")[::2], "no port: pass --port", status=2)
    one_line_error(*run(capsys, "scan", "--port", str(tmp_path / "ttyACM9"))[::2], "no such port .*ttyACM9")
    (tmp_path / "notes.txt").write_text("hello")
    one_line_error(*run(capsys, "stats", "--port", str(tmp_path / "notes.txt"))[::2], "is not a serial port")


def test_devices_that_are_not_a_panovine_lead(capsys, pty):
    with FakeLead(pty, hello=None):
        one_line_error(*run(capsys, "scan", "--port", str(pty.path), "--timeout", "0.3")[::2],
                       r"no answer from .* within 0\.3 s")
    with FakeLead(pty, hello_frame=lambda hello: b"\r\nNMEA $GPGGA,1234\r\n\0"):
        one_line_error(*run(capsys, "monitor", "--port", str(pty.path), "--timeout", "0.3")[::2],
                       "not a PanoVine lead")
    other = wire.HelloReply(schema_hash=0x12345678, protocol_version=wire.PROTOCOL_VERSION)
    with FakeLead(pty, hello=other):
        one_line_error(*run(capsys, "jog", "--port", str(pty.path), "--node", "1", "--motor", "0", "--duty", "0.2",
                            "--ms", "50")[::2],
                       "0x12345678.*firmware and host were built from different packet specs — reflash the lead")


def test_a_lead_without_snapshots_is_reported(capsys, pty):
    with FakeLead(pty, hello=six_nodes()):
        one_line_error(*run(capsys, "stats", "--port", str(pty.path), "--duration", "0.2")[::2],
                       "answers HELLO but sends no BUS_SNAPSHOT")


@pytest.mark.parametrize("argv, message", [
    (["jog", "--port", "x", "--node", "1", "--motor", "0", "--duty", "1.5", "--ms", "10"], "in \\[-1, 1\\]"),
    (["jog", "--port", "x", "--node", "7", "--motor", "0", "--duty", "0.5", "--ms", "10"], "invalid choice"),
    (["jog", "--port", "x", "--node", "1", "--motor", "0", "--duty", "0.5", "--ms", "0"], "in \\[1, 60000\\]"),
    (["stats", "--port", "x", "--duration", "-1"], "must be positive"),
])
def test_bad_arguments_are_usage_errors(capsys, argv, message):
    import re

    with pytest.raises(SystemExit) as exit_:
        main(["bus", *argv])
    assert exit_.value.code == 2
    assert re.search(message, capsys.readouterr().err)


# --- commands on a scripted lead --------------------------------------------------------------------


def test_scan_json_lists_every_address(capsys, pty):
    with FakeLead(pty, hello=six_nodes(missing=(4,))):
        code, out, _ = run(capsys, "scan", "--port", str(pty.path), "--json")
    assert code == 0
    data = json.loads(out)
    assert [n["address"] for n in data["nodes"]] == [1, 2, 3, 4, 5, 6]
    assert [n["present"] for n in data["nodes"]] == [True, True, True, False, True, True]
    assert data["nodes"][1] == {"address": 2, "present": True, "enabled": True, "firmware": "0.3.1", "reset_cause": "watchdog",
                                "schema_hash": wire.SCHEMA_HASH, "spec_mismatch": False,
                                "config": dataclasses.asdict(node_settings(2))}
    assert data["spec_mismatches"] == []
    assert data["nodes"][3]["firmware"] is None and data["nodes"][3]["reset_cause"] is None
    assert data["nodes"][3]["config"] is None
    assert data["lead"]["schema_hash"] == wire.SCHEMA_HASH and data["lead"]["config"] == dataclasses.asdict(BUS_CONFIG)


def test_scan_text(capsys, pty):
    with FakeLead(pty, hello=six_nodes(missing=(4,))):
        code, out, _ = run(capsys, "scan", "--port", str(pty.path))
    assert code == 0
    assert f"packet spec 0x{wire.SCHEMA_HASH:08X}" in out
    assert ("bus: 2 Mbaud, cycle every 2500 us, slot timeout 180 us, node command timeout 300 ms, host timeout 350 ms, "
            "stats on request, re-probe every 120 ms, nodes 1,2,3,4,5,6") in out
    assert "5 of 6 nodes answer" in out
    rows = {line.split()[0]: line.split() for line in out.splitlines() if line.split() and line.split()[0].isdigit()}
    assert rows["4"][:2] == ["4", "no"] and len(rows["4"]) == 4  # firmware and reset cause "-", no settings
    assert rows["6"] == ["6", "yes", "0.3.1", "power_on", "300", "16", "0.125", "1506", "600"]


def test_scan_marks_disabled_nodes(capsys, pty):
    hello = six_nodes(missing=(5, 6))
    hello.config = dataclasses.replace(BUS_CONFIG, enabled_mask=0x0F)
    with FakeLead(pty, hello=hello):
        code, out, _ = run(capsys, "scan", "--port", str(pty.path), "--json")
    assert code == 0
    data = json.loads(out)
    assert [n["enabled"] for n in data["nodes"]] == [True] * 4 + [False] * 2
    assert data["lead"]["config"]["enabled_mask"] == 0x0F


def with_foreign_node(hello: wire.HelloReply, node: int, schema_hash: int = 0xDEADBEEF) -> wire.HelloReply:
    """The lead's view of a node that answered PING with another packet spec's hash (it is not polled)."""
    hello.nodes[node - 1].schema_hash = schema_hash
    hello.node_count -= 1
    return hello


def test_scan_names_a_node_of_another_packet_spec_and_says_to_reflash_it(capsys, pty):
    with FakeLead(pty, hello=with_foreign_node(six_nodes(), 3)):
        code, out, _ = run(capsys, "scan", "--port", str(pty.path))
        assert code == 0
        rows = {line.split()[0]: line.split() for line in out.splitlines() if line.split() and line.split()[0].isdigit()}
        assert rows["3"][1] == "SPEC" and rows["2"][1] == "yes"
        assert "6 of 6 nodes answer, 1 with another packet spec" in out
        (line,) = [line for line in out.splitlines() if line.startswith("node 3 ")]
        assert "0xDEADBEEF" in line and f"0x{wire.SCHEMA_HASH:08X}" in line and "reflash" in line
        assert "pio run -e teensy_local -t upload" in line
        code, out, _ = run(capsys, "scan", "--port", str(pty.path), "--json")
    data = json.loads(out)
    assert [n["spec_mismatch"] for n in data["nodes"]] == [False, False, True, False, False, False]
    assert data["nodes"][2]["schema_hash"] == 0xDEADBEEF and len(data["spec_mismatches"]) == 1


def test_stats_shows_each_host_link_counter_and_a_foreign_node(capsys, pty):
    growth = {"host_unknown_types": 2, "host_version_mismatches": 3, "host_invalid_values": 5,
              "host_broadcast_sources": 7, "host_framing_errors": 11, "node_schema_mismatches": 13}
    with FakeLead(pty, hello=with_foreign_node(six_nodes(), 5), snapshot_rate=200, stats_growth=growth):
        code, out, _ = run(capsys, "stats", "--port", str(pty.path), "--duration", "0.2", "--json")
        assert code == 0
        data = json.loads(out)
        assert {name: data["lead"][name] for name in growth} == growth  # one GET_STATS apart
        (mismatch,) = data["spec_mismatches"]
        assert mismatch.startswith("node 5 ") and "reflash" in mismatch
        code, out, _ = run(capsys, "stats", "--port", str(pty.path), "--duration", "0.2")
    assert code == 0
    lead_line = next(line for line in out.splitlines() if line.startswith("lead over the window"))
    for text in ("host unknown types 2", "host version mismatches 3", "host invalid values 5",
                 "host broadcast sources 7", "host framing errors 11", "node schema mismatches 13"):
        assert text in lead_line
    assert any(line.startswith("node 5 ") and "0xDEADBEEF" in line for line in out.splitlines())


def test_monitor_shows_the_leads_counters(capsys, pty):
    growth = {"host_unknown_types": 2, "host_invalid_values": 5, "host_broadcast_sources": 7, "node_schema_mismatches": 1}
    with FakeLead(pty, hello=six_nodes(), snapshot_rate=100, stats_growth=growth):
        code, out, _ = run(capsys, "monitor", "--port", str(pty.path), "--duration", "0.3", "--json")
        assert code == 0
        counters = json.loads(out.splitlines()[-1])["lead_counters"]
        assert counters["host_unknown_types"] == 2 and counters["host_broadcast_sources"] == 7  # the first GET_STATS
        assert counters["host_version_mismatches"] == 0 and "host_crc_errors" in counters
        code, out, _ = run(capsys, "monitor", "--port", str(pty.path), "--duration", "0.2")
    assert code == 0
    text = " ".join(out.split())  # the caption wraps at the table's width
    assert re.search(r"lead since start: .*host invalid values \d+, host broadcast sources \d+", text), text


def test_monitor_shows_a_node_of_another_packet_spec(capsys, pty):
    with FakeLead(pty, hello=with_foreign_node(six_nodes(), 4), snapshot_rate=100,
                  lead_status=int(wire.LeadStatus.node_schema_mismatch)):
        code, out, _ = run(capsys, "monitor", "--port", str(pty.path), "--duration", "0.3", "--json")
        assert code == 0
        state = json.loads(out.splitlines()[-1])
        assert [m["node"] for m in state["spec_mismatches"]] == [4]
        assert state["spec_mismatches"][0]["schema_hash"] == 0xDEADBEEF
        assert "node_schema_mismatch" in state["lead_status"]
        code, out, _ = run(capsys, "monitor", "--port", str(pty.path), "--duration", "0.2")
    assert code == 0
    assert "other packet spec: reflash" in out and "node 4 (firmware" in out


def test_jog_refuses_a_missing_node(capsys, pty):
    with FakeLead(pty, hello=six_nodes(), snapshot_rate=200) as lead:
        one_line_error(*run(capsys, "jog", "--port", str(pty.path), "--node", "3", "--motor", "1", "--duty", "-0.4",
                            "--ms", "20")[::2], "node 3 does not answer")
        commands = lead.messages(wire.JointCommands)
    # nothing but the stop on exit was sent: every motor brakes
    assert all(m.mode == wire.MotorMode.brake for c in commands for n in c.nodes for m in n.motor)


def test_set_address_checks_both_addresses_and_keeps_the_nodes_settings(capsys, pty):
    with FakeLead(pty, hello=six_nodes(missing=(5,))) as lead:
        one_line_error(*run(capsys, "set-address", "--port", str(pty.path), "--node", "5", "--to", "2")[::2],
                       "no node answers at address 5")
        one_line_error(*run(capsys, "set-address", "--port", str(pty.path), "--node", "3", "--to", "2")[::2],
                       "address 2 is taken")
        code, out, _ = run(capsys, "set-address", "--port", str(pty.path), "--node", "3", "--to", "5")
        assert code == 0 and "node 3 now answers at address 5 (every other setting kept)" in out
        request = lead.messages(wire.SetNodeConfig)[-1]
        assert request.node == 3 and request.config == dataclasses.replace(node_settings(3), address=5)
        code, out, _ = run(capsys, "set-address", "--port", str(pty.path), "--node", "5", "--to", "3",
                           "--stall-timeout-ms", "700", "--position-gain", "0.5", "--json")
        assert code == 0
        request = lead.messages(wire.SetNodeConfig)[-1]
        assert request.node == 5
        assert request.config == dataclasses.replace(node_settings(3), stall_timeout_ms=700, position_gain=0.5)
        assert json.loads(out)["previous_config"] == dataclasses.asdict(dataclasses.replace(node_settings(3), address=5))
        lead.ack_result = wire.AckResult.timeout
        one_line_error(*run(capsys, "set-address", "--port", str(pty.path), "--node", "3", "--to", "5")[::2],
                       "did not take address 5: .*refused SET_NODE_CONFIG: timeout")
        requests = len(lead.messages(wire.SetNodeConfig))
    # Out of range: refused before the port is opened.
    one_line_error(*run(capsys, "set-address", "--port", "x", "--node", "3", "--to", "5",
                        "--command-timeout-ms", "5")[::2], "error: --command-timeout-ms = 5 is outside the declared range")
    one_line_error(*run(capsys, "set-address", "--port", "x", "--node", "3", "--to", "5",
                        "--encoder-jump-limit", "0")[::2], "error: --encoder-jump-limit = 0 is outside")
    assert len(lead.messages(wire.SetNodeConfig)) == requests


def test_set_address_help_names_every_node_setting(capsys):
    with pytest.raises(SystemExit):
        main(["bus", "set-address", "--help"])
    out = capsys.readouterr().out
    for option in ("--command-timeout-ms", "--position-deadband-ticks", "--position-gain", "--stall-timeout-ms",
                   "--encoder-jump-limit"):
        assert option in out
    assert "keep the node's current value" in out


def test_stats_and_monitor_json(capsys, pty):
    with FakeLead(pty, hello=six_nodes(), snapshot_rate=300):
        code, out, _ = run(capsys, "stats", "--port", str(pty.path), "--duration", "0.4", "--json")
        assert code == 0
        stats = json.loads(out)
        # On the lead's clock (the fake's is exact): however late this machine delivers the snapshots.
        assert stats["cycle_rate_hz"] == pytest.approx(300, rel=1e-3) and stats["snapshots_lost"] == 0
        assert sum(b["count"] for b in stats["latency"]["bins"]) == stats["snapshots"]
        assert [n["address"] for n in stats["nodes"]] == [1, 2, 3, 4, 5, 6]
        code, out, _ = run(capsys, "monitor", "--port", str(pty.path), "--duration", "1", "--refresh", "10", "--json")
        assert code == 0
        states = [json.loads(line) for line in out.splitlines()]
        assert len(states) >= 3  # about 10; a loaded machine may oversleep a few refreshes
        assert states[-1]["cycle"] > states[0]["cycle"] and len(states[-1]["nodes"]) == 6
        code, out, _ = run(capsys, "monitor", "--port", str(pty.path), "--duration", "0.2")
        assert code == 0 and "cycles/s" in out and "missing" in out


# --- capture and decode ------------------------------------------------------------------------------


def test_capture_then_decode_reproduces_the_frames(capsys, pty, tmp_path):
    path = tmp_path / "link.pvcap"
    with FakeLead(pty, hello=six_nodes(), snapshot_rate=400) as lead:
        # 1.5 s at 400 snapshots/s: the 50 frames asked for below arrive even on a machine running this slowly.
        code, out, _ = run(capsys, "capture", "--port", str(pty.path), str(path), "--duration", "1.5", "--json")
        sent = list(lead.sent)
    assert code == 0 and json.loads(out)["frames_ok"] > 50
    capture = decode_capture(path)
    rx = [f for f in capture.frames if f.direction == RX]
    tx = [f for f in capture.frames if f.direction == TX]
    assert [f.packet.type_id for f in tx] == [wire.Hello.TYPE_ID]
    decoded = [f.raw + b"\0" for f in rx if f.ok]
    start = sent.index(decoded[0])
    assert decoded == sent[start:start + len(decoded)]  # every frame, in order, byte for byte
    assert all(f.ok for f in rx[1:])  # only the first can be cut by the capture's start
    assert any(f.packet.type_id == wire.HelloReply.TYPE_ID for f in rx if f.ok)
    code, out, _ = run(capsys, "decode", str(path), "--json")
    frames = json.loads(out)["frames"]
    assert len(frames) == len(capture.frames)
    assert [f.get("type") for f in frames if f["ok"]] == [f.packet.message.NAME for f in capture.frames if f.ok]
    assert [f["type"] for f in frames if f["direction"] == "tx"] == ["HELLO"]
    code, out, _ = run(capsys, "decode", str(path))
    hello_rows = [line for line in out.splitlines() if "HELLO_REPLY" in line]
    assert code == 0 and len(hello_rows) == 1
    assert "6 nodes" in hello_rows[0] and "bus 2 Mbaud, cycle every 2500 us, slot timeout 180 us" in hello_rows[0]


def test_decode_shows_corrupt_frames_as_such(capsys, tmp_path):
    path = tmp_path / "bad.pvcap"
    good = [wire.encode(wire.BusSnapshot(cycle=c), sequence=c) for c in range(4)]
    body = wire.cobs_decode(good[2][:-1])
    flipped = wire.cobs_encode(body[:-2] + bytes([body[-2] ^ 0x5A, body[-1]])) + b"\0"  # the CRC is wrong
    with CaptureWriter(path, "/dev/ttyACM0") as writer:
        t0 = writer.start
        writer(t0 + 1.0, TX, wire.encode(wire.GetStats()))
        writer(t0 + 1.1, RX, good[0] + good[1][:7])  # a frame split across two reads
        writer(t0 + 1.2, RX, good[1][7:] + bytes(flipped) + good[3] + b"\x05\x01")
    with open(path, "ab") as f:
        f.write(struct.pack("<BdI", 0, 2.0, 100) + b"cut short")
    code, out, _ = run(capsys, "decode", str(path))
    assert code == 0
    lines = out.splitlines()
    rows = lines[2:7]  # after the title and the column header
    assert "GET_STATS" in rows[0] and "cycle 0," in rows[1] and "cycle 1," in rows[2]
    assert "CORRUPT: bad CRC" in rows[3] and "cycle 3," in rows[4]
    assert "5 frames, 1 corrupt" in out
    assert "2 bytes after the last rx delimiter" in out and "cut-short record (22 bytes ignored)" in out
    capture = decode_capture(path)
    assert [f.t for f in capture.frames] == pytest.approx([1.0, 1.1, 1.2, 1.2, 1.2])  # a frame's time is its delimiter's


def test_decode_refuses_what_is_not_a_capture(capsys, tmp_path):
    one_line_error(*run(capsys, "decode", str(tmp_path / "none.pvcap"))[::2], "cannot read capture")
    (tmp_path / "x.bin").write_bytes(b"\x00\x01\x02")
    one_line_error(*run(capsys, "decode", str(tmp_path / "x.bin"))[::2], "is not a PanoVine capture")
    (tmp_path / "y.bin").write_bytes(MAGIC + b"{}\n" + struct.pack("<BdI", 7, 0.0, 0))
    one_line_error(*run(capsys, "decode", str(tmp_path / "y.bin"))[::2], "unknown direction 7")


def test_capture_stops_when_the_device_goes(capsys, tmp_path):
    link = tmp_path / "lead"
    pty = Pty(link=link)
    with FakeLead(pty, hello=six_nodes(), snapshot_rate=200) as lead:
        import threading

        def unplug() -> None:
            wait_until(lambda: len(lead.sent) > 20, 3, "a few snapshots")
            pty.close()

        threading.Thread(target=unplug).start()
        code, out, err = run(capsys, "capture", "--port", str(link), str(tmp_path / "c.pvcap"), "--duration", "5")
    # Not a capture of the 5 s asked for: status 1, and what the link carried until then is kept.
    assert code == 1 and "disappeared after" in err and "holds the capture up to there" in err
    assert "captured" in out and any(f.ok and f.direction == RX for f in decode_capture(tmp_path / "c.pvcap").frames)


def test_monitor_shows_no_node_live_once_the_port_closed(capsys, tmp_path):
    # 10 snapshots/s: a node is stale only 0.5 s after its last data, long after the closed port is seen.
    link = tmp_path / "lead"
    pty = Pty(link=link)
    nodes = [wire.NodeSnapshot(present=True) for _ in range(6)]
    with FakeLead(pty, hello=six_nodes(), snapshot_rate=10, nodes=nodes) as lead:
        import threading

        def unplug() -> None:
            wait_until(lambda: len(lead.sent) > 10, 5, "a second of snapshots")
            pty.close()

        threading.Thread(target=unplug).start()
        code, out, err = run(capsys, "monitor", "--port", str(link), "--json", "--refresh", "50", "--give-up", "1")
    assert code == 1 and "(the port closed): giving up (--give-up 1)" in err
    states = [line for line in map(json.loads, out.splitlines()) if "cycle" in line]
    assert any(all(n["state"] == "live" for n in s["nodes"]) for s in states if s["link"]["state"] == "up")
    lost = [s for s in states if s["link"]["state"] == "lost"]
    assert lost and all(n["state"] == "stale" for s in lost for n in s["nodes"])
