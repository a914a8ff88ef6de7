"""The generated C++ header against the Python codec: byte identity in both directions, identical stream
decoding and counters, reference vectors, and a bounded libFuzzer run under ASan + UBSan."""

from __future__ import annotations

import random
import subprocess

import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st

from panovine import protocol
from panovine.protocol.spec import SPEC_PATH
from protocol_support import any_message, build_harness, dump, have, parse_dump
from test_protocol_codec import corrupt_stream

VECTORS = yaml.safe_load((SPEC_PATH.parent / "vectors.yaml").read_text())
FUZZ_SECONDS = 30


class Harness:
    """A long-running harness process answering one request line with one answer line."""

    def __init__(self, exe, mode: str):
        self.proc = subprocess.Popen([str(exe), mode], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)

    def ask(self, line: str) -> str:
        self.proc.stdin.write(line + "\n")
        self.proc.stdin.flush()
        return self.proc.stdout.readline().strip()

    def close(self):
        self.proc.stdin.close()
        assert self.proc.wait(timeout=10) == 0


@pytest.fixture(scope="module")
def harness_exe(tmp_path_factory):
    return build_harness(tmp_path_factory.mktemp("native"), "protocol_harness.cpp",
                         extra=("-fsanitize=address,undefined", "-fno-sanitize-recover=undefined"))


@pytest.fixture(scope="module")
def decoder(harness_exe):
    h = Harness(harness_exe, "decode")
    yield h
    h.close()


@pytest.fixture(scope="module")
def encoder(harness_exe):
    h = Harness(harness_exe, "encode")
    yield h
    h.close()


@settings(max_examples=400, deadline=None)
@given(any_message, st.integers(0, 0xFE), st.integers(0, 0xFF), st.integers(0, 0xFF))
def test_python_frames_decode_in_cpp_to_equal_values_and_identical_bytes(decoder, encoder, msg, src, dst, seq):
    frame = protocol.encode(msg, source=src, destination=dst, sequence=seq)
    kind, type_id, c_src, c_dst, c_seq, reencoded, *fields = decoder.ask(frame.hex()).split(" ")
    assert kind == "FRAME"
    assert (int(type_id), int(c_src), int(c_dst), int(c_seq)) == (msg.TYPE_ID, src, dst, seq)
    assert parse_dump(fields) == dump(msg)
    assert bytes.fromhex(reencoded) == frame
    # and C++ encoding the same values from scratch gives the same bytes
    items = " ".join(f"{k}={v}" for k, v in dump(msg).items())
    assert bytes.fromhex(encoder.ask(f"{msg.TYPE_ID} {src} {dst} {seq} {items}")) == frame


def test_cpp_random_messages_decode_in_python(harness_exe):
    out = subprocess.run([str(harness_exe), "random", "3000", "7"], capture_output=True, text=True, check=True).stdout
    seen = set()
    for line in out.splitlines():
        frame_hex, *fields = line.split(" ")
        frame = bytes.fromhex(frame_hex)
        (packet,) = protocol.FrameDecoder().feed(frame)
        assert dump(packet.message) == parse_dump(fields)
        assert protocol.encode(packet.message, source=packet.source, destination=packet.destination, sequence=packet.sequence) == frame
        seen.add(packet.message.NAME)
    assert seen == set(protocol.MESSAGES)


@given(st.binary(max_size=600))
@settings(max_examples=200, deadline=None)
def test_cobs_and_crc_are_identical(harness_exe, data):
    # one process per call keeps this simple; the byte strings are small
    cobs = subprocess.run([str(harness_exe), "cobs"], input=data.hex() + "\n", capture_output=True, text=True, check=True).stdout.strip()
    crc = subprocess.run([str(harness_exe), "crc"], input=data.hex() + "\n", capture_output=True, text=True, check=True).stdout.strip()
    assert bytes.fromhex(cobs) == protocol.cobs_encode(data)
    assert int(crc, 16) == protocol.crc16(data)


def test_reference_vectors_in_cpp(harness_exe, decoder):
    crc = subprocess.run([str(harness_exe), "crc"], input=b"123456789".hex() + "\n", capture_output=True, text=True, check=True)
    assert int(crc.stdout, 16) == VECTORS["crc_check"]["crc"]
    for vector in VECTORS["frames"]:
        msg = protocol.message_class(vector["message"])(**vector["fields"])
        frame = bytes.fromhex(vector["frame"])
        kind, type_id, src, dst, seq, reencoded, *fields = decoder.ask(frame.hex()).split(" ")
        assert (kind, int(type_id), int(src), int(dst), int(seq)) == ("FRAME", msg.TYPE_ID, vector["source"], vector["destination"], vector["sequence"])
        assert bytes.fromhex(reencoded) == frame
        assert parse_dump(fields) == dump(msg)


@settings(max_examples=40, deadline=None, derandomize=True)
@given(st.lists(any_message, min_size=1, max_size=30), st.integers(0, 2**32 - 1))
def test_cpp_and_python_decode_a_corrupted_stream_identically(harness_exe, messages, seed):
    rng = random.Random(seed)
    frames = [protocol.encode(m, sequence=i) for i, m in enumerate(messages)]
    stream, touched = corrupt_stream(frames, rng, rate=0.01)
    stream += b"\x07" * (protocol.MAX_FRAME_SIZE + 3) + b"\0"  # and an overrun
    out = subprocess.run([str(harness_exe), "stream"], input=stream, capture_output=True, check=True).stdout.decode().splitlines()
    py = protocol.FrameDecoder()
    packets = py.feed(stream)
    cpp_frames = [bytes.fromhex(line) for line in out[:-1]]
    assert cpp_frames == [protocol.encode(p.message, source=p.source, destination=p.destination, sequence=p.sequence) for p in packets]
    assert set(cpp_frames) <= set(frames)  # no false accept in C++ either
    assert {p.sequence for p in packets} >= {i for i in range(len(frames)) if i not in touched}
    assert out[-1] == "COUNTERS " + " ".join(f"{k}={v}" for k, v in py.stats.as_dict().items())


@pytest.mark.skipif(not have("clang++"), reason="clang++ (libFuzzer) is installed by `make setup`")
def test_fuzz_the_cpp_frame_decoder(tmp_path):
    exe = build_harness(tmp_path, "fuzz_frame_decoder.cpp", compiler="clang++",
                        extra=("-fsanitize=fuzzer,address,undefined", "-fno-sanitize-recover=undefined"))
    corpus = tmp_path / "corpus"
    corpus.mkdir()
    for i, msg in enumerate(protocol.example_messages()):
        (corpus / f"seed{i}").write_bytes(protocol.encode(msg, sequence=i) * 2)
    result = subprocess.run([str(exe), str(corpus), f"-max_total_time={FUZZ_SECONDS}", "-timeout=5",
                             # The decoder never allocates; an ASan process's RSS depends on the host's page
                             # policy (CI once hit 1.5 GB in its first second), so bound allocations, not RSS.
                             "-rss_limit_mb=0", "-malloc_limit_mb=64",
                             "-print_final_stats=1"], capture_output=True, text=True, timeout=FUZZ_SECONDS + 120)
    tail = result.stderr[-3000:]
    assert result.returncode == 0, f"fuzzer found a failure:\n{tail}"
    assert "stat::number_of_executed_units" in result.stderr
    print(next(line for line in result.stderr.splitlines() if "number_of_executed_units" in line))
