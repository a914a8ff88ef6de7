"""Python codec: round trips, validation, reference vectors, framing and stream robustness."""

from __future__ import annotations

import random

import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st

from panovine import protocol
from panovine.protocol.spec import SPEC_PATH, crc16_mcrf4xx_reference
from protocol_support import any_message, construct_layout, construct_plain, message_strategy, plain, spec_of

VECTORS = yaml.safe_load((SPEC_PATH.parent / "vectors.yaml").read_text())


@pytest.mark.parametrize("name", list(protocol.MESSAGES))
def test_every_message_round_trips(name):
    @settings(max_examples=40, deadline=None)
    @given(message_strategy(name), st.integers(0, 0xFE), st.integers(0, 0xFF), st.integers(0, 0xFF))
    def round_trip(msg, src, dst, seq):
        frame = protocol.encode(msg, source=src, destination=dst, sequence=seq)
        assert frame.endswith(b"\0") and b"\0" not in frame[:-1]
        assert len(frame) <= protocol.MAX_FRAME_SIZE
        (packet,) = protocol.FrameDecoder().feed(frame)
        assert (packet.source, packet.destination, packet.sequence, packet.type_id) == (src, dst, seq, msg.TYPE_ID)
        assert packet.message == msg
        assert protocol.decode_payload(msg.TYPE_ID, protocol.encode_payload(msg)) == msg

    round_trip()


def test_example_messages_cover_every_type_and_are_valid():
    examples = list(protocol.example_messages())
    assert [m.NAME for m in examples] == list(protocol.MESSAGES)
    for msg in examples:
        assert protocol.FrameDecoder().feed(protocol.encode(msg))[0].message == msg


def test_crc_check_value():
    data = VECTORS["crc_check"]["input_ascii"].encode()
    assert protocol.crc16(data) == VECTORS["crc_check"]["crc"] == 0x6F91
    assert crc16_mcrf4xx_reference(data, 0x1021, 0xFFFF, 0) == 0x6F91


@pytest.mark.parametrize("vector", VECTORS["frames"], ids=lambda v: v["name"])
def test_reference_frames(vector):
    msg = protocol.message_class(vector["message"])(**vector["fields"])
    frame = protocol.encode(msg, source=vector["source"], destination=vector["destination"], sequence=vector["sequence"])
    assert frame == bytes.fromhex(vector["frame"])
    (packet,) = protocol.FrameDecoder().feed(frame)
    assert packet.message == msg


@given(st.binary(max_size=700))
def test_cobs_round_trip_and_no_zeros(data):
    encoded = protocol.cobs_encode(data)
    assert b"\0" not in encoded
    assert len(encoded) <= len(data) + len(data) // 254 + 1
    assert protocol.cobs_decode(encoded) == data


def test_cobs_long_runs_use_full_blocks():
    assert protocol.cobs_encode(b"\x01" * 254) == b"\xff" + b"\x01" * 254 + b"\x01"
    assert protocol.cobs_encode(b"\x01" * 254 + b"\0") == b"\xff" + b"\x01" * 254 + b"\x01\x01"
    assert protocol.cobs_encode(b"") == b"\x01"
    with pytest.raises(ValueError):
        protocol.cobs_decode(b"\x05\x01\x02")  # block runs past the end


@pytest.mark.parametrize(
    "make, message",
    [
        (lambda: protocol.PressureSetpoint(setpoint_mv=10001), "PRESSURE_SETPOINT.setpoint_mv = 10001 is outside the declared range [0, 10000]"),
        (lambda: protocol.PressureSetpoint(setpoint_mv=-1), "outside the declared range"),
        (lambda: protocol.Hello(nonce=2**32), "HELLO.nonce = 4294967296 is outside the range of u32"),
        (lambda: protocol.Hello(nonce=1.5), "must be an integer"),
        (lambda: protocol.Log(level=9), "LOG.level = 9 is not a LogLevel"),
        (lambda: protocol.Log(text="x" * 81), "is 81 bytes of UTF-8, at most 80 fit"),
        (lambda: protocol.BusSnapshot(lead_status=1 << 9), "sets bits not defined in LeadStatus"),
        (lambda: protocol.SetNodeConfig(config=protocol.NodeConfigData(position_gain=float("nan"))), "must be a finite number"),
        (lambda: protocol.SetNodeConfig(config=protocol.NodeConfigData(address=7)), "SET_NODE_CONFIG.config.address = 7"),
        (lambda: protocol.JointCommands(nodes=[protocol.NodeMotors()] * 5), "JOINT_COMMANDS.nodes must be a list of exactly 6 items"),
    ],
)
def test_encoding_out_of_range_raises_a_clear_error(make, message):
    msg = make()
    with pytest.raises(protocol.ProtocolValueError, match=message.replace("[", r"\[").replace("]", r"\]").replace(".", r"\.")):
        protocol.encode(msg)


def test_nested_array_error_names_the_full_path():
    cmds = protocol.JointCommands()
    cmds.nodes[2].motor[1].duty = 20000
    with pytest.raises(protocol.ProtocolValueError, match=r"JOINT_COMMANDS\.nodes\[2\]\.motor\[1\]\.duty = 20000"):
        protocol.encode(cmds)


def test_broadcast_is_never_a_source():
    with pytest.raises(protocol.ProtocolValueError, match="never a source"):
        protocol.encode(protocol.Hello(), source=protocol.BROADCAST)


@given(any_message, st.integers(0, 255), st.integers(0, 255))
def test_a_frame_from_the_broadcast_address_is_refused_and_counted(msg, destination, sequence):
    body = bytearray(protocol.cobs_decode(protocol.encode(msg, destination=destination, sequence=sequence)[:-1]))
    body[1] = protocol.BROADCAST  # the source, with a CRC that fits: only the rule can refuse it
    body[-2:] = protocol.crc16(bytes(body[:-2])).to_bytes(2, "little")
    decoder = protocol.FrameDecoder()
    assert decoder.feed(protocol.cobs_encode(bytes(body)) + b"\0") == []
    assert decoder.stats.broadcast_sources == 1 and decoder.stats.rejected == 1


def test_decoder_counts_each_kind_of_error():
    good = protocol.encode(protocol.Hello(nonce=7))
    body = protocol.cobs_decode(good[:-1])

    def frame(data: bytes) -> bytes:
        return protocol.cobs_encode(data) + b"\0"

    def with_crc(data: bytes) -> bytes:
        return data + protocol.crc16(data).to_bytes(2, "little")

    bad_crc = bytearray(body)
    bad_crc[7] ^= 0x10
    stream = b"".join([
        good,
        frame(bytes(bad_crc)),  # crc
        b"\x05\x01\0",  # invalid COBS
        frame(with_crc(body[:5])),  # shorter than a header
        frame(with_crc(body[:5] + b"\x09" + body[6:-2])),  # header length disagrees
        frame(with_crc(b"\x09" + body[1:-2])),  # other protocol version
        frame(with_crc(body[:3] + b"\x7f" + body[4:-2])),  # unknown type
        frame(with_crc(body[:1] + bytes([protocol.BROADCAST]) + body[2:-2])),  # broadcast as the source
        frame(with_crc(body[:5] + b"\x03" + body[6:-3])),  # wrong payload size for HELLO
        b"\x01" * (protocol.MAX_FRAME_SIZE + 10) + b"\0",  # overrun
        b"\0\0\0",  # empty frames are ignored
        good,
    ])
    decoder = protocol.FrameDecoder()
    packets = decoder.feed(stream)
    assert [p.message for p in packets] == [protocol.Hello(nonce=7)] * 2
    assert decoder.stats.as_dict() == dict(frames_ok=2, crc_errors=1, framing_errors=4, overruns=1, unknown_types=1, version_mismatches=1,
                                            broadcast_sources=1)
    assert decoder.stats.rejected == 9


@given(st.lists(any_message, min_size=1, max_size=6), st.data())
@settings(max_examples=60, deadline=None)
def test_feeding_in_arbitrary_pieces_gives_the_same_packets(messages, data):
    stream = b"".join(protocol.encode(m, sequence=i) for i, m in enumerate(messages))
    cuts = sorted(data.draw(st.lists(st.integers(0, len(stream)), max_size=8)))
    decoder = protocol.FrameDecoder()
    packets = []
    for a, b in zip([0] + cuts, cuts + [len(stream)]):
        packets += decoder.feed(stream[a:b])
    assert [p.message for p in packets] == messages


def test_foreign_hello_reply_is_reported_with_its_schema_hash():
    """A lead built from another spec still gets its hash read, so the host can name the mismatch."""
    reply = protocol.HelloReply(schema_hash=0xDEADBEEF, protocol_version=9, firmware=protocol.FirmwareVersion(major=2, minor=1, patch=0))
    payload = protocol.encode_payload(reply) + b"\x01\x02"  # a longer layout than ours
    body = bytes([9, protocol.LEAD, protocol.HOST, reply.TYPE_ID, 3, len(payload)]) + payload
    frame = protocol.cobs_encode(body + protocol.crc16(body).to_bytes(2, "little")) + b"\0"
    decoder = protocol.FrameDecoder()
    (packet,) = decoder.feed(frame)
    assert packet.message == protocol.ForeignHelloReply(0xDEADBEEF, 9, (2, 1, 0))
    assert decoder.stats.version_mismatches == 1


# ---- stream robustness -------------------------------------------------------------------------------

def _corrupt_body_bits(frame: bytes, rng: random.Random, flips: int) -> bytes:
    """Flip `flips` distinct bits of the frame's content (header, payload, CRC), then re-stuff it."""
    body = bytearray(protocol.cobs_decode(frame[:-1]))
    for bit in rng.sample(range(8 * len(body)), flips):
        body[bit // 8] ^= 1 << (bit % 8)
    return protocol.cobs_encode(bytes(body)) + b"\0"


@settings(max_examples=150, deadline=None, derandomize=True)
@given(st.lists(any_message, min_size=2, max_size=8), st.integers(0, 2**32 - 1))
def test_up_to_three_flipped_bits_per_frame_are_never_accepted(messages, seed):
    rng = random.Random(seed)
    frames = [protocol.encode(m, sequence=i) for i, m in enumerate(messages)]
    corrupted = {i for i in range(len(frames)) if rng.random() < 0.5}
    stream = b"".join(_corrupt_body_bits(f, rng, rng.randint(1, 3)) if i in corrupted else f for i, f in enumerate(frames))
    packets = protocol.FrameDecoder().feed(stream)
    # Exactly the untouched frames come out, in order: no false accept, and every intact frame recovered.
    assert [p.sequence for p in packets] == [i for i in range(len(frames)) if i not in corrupted]
    assert [p.message for p in packets] == [messages[i] for i in range(len(frames)) if i not in corrupted]


def corrupt_stream(frames: list[bytes], rng: random.Random, rate: float) -> tuple[bytes, set[int]]:
    """Apply byte faults on the wire (bit flips, drops, inserted and duplicated bytes) at `rate` per byte.
    Returns the stream and the indices of the frames a fault touched, including the frame after a damaged
    delimiter (the two merge)."""
    out = bytearray()
    touched: set[int] = set()
    for i, frame in enumerate(frames):
        for j, byte in enumerate(frame):
            if rng.random() >= rate:
                out.append(byte)
                continue
            touched.add(i)
            if j == len(frame) - 1:
                touched.add(i + 1)
            fault = rng.randrange(4)
            if fault == 0:
                out.append(byte ^ (1 << rng.randrange(8)))
            elif fault == 2:
                out += bytes([byte, rng.randrange(256)])
            elif fault == 3:
                out += bytes([byte, byte])
            # fault 1: dropped
            if fault in (2, 3) and out[-1] == 0:
                touched.add(i + 1)
    return bytes(out), touched


@settings(max_examples=100, deadline=None, derandomize=True)
@given(st.lists(any_message, min_size=1, max_size=10), st.integers(0, 2**32 - 1))
def test_wire_faults_lose_only_the_frames_they_touch(messages, seed):
    rng = random.Random(seed)
    frames = [protocol.encode(m, sequence=i) for i, m in enumerate(messages)]
    stream, touched = corrupt_stream(frames, rng, rate=0.02)
    packets = protocol.FrameDecoder().feed(stream)
    sent = set(frames)
    for p in packets:  # no false accept
        assert protocol.encode(p.message, source=p.source, destination=p.destination, sequence=p.sequence) in sent
    got = {p.sequence for p in packets}
    assert {i for i in range(len(frames)) if i not in touched} <= got  # recovery at the next delimiter


def test_long_noisy_stream_has_no_false_accepts():
    """20 000 frames at a byte error rate of 1e-3: a statistical check of the CRC + length checks."""
    rng = random.Random(1234)
    examples = list(protocol.example_messages())
    messages = [examples[rng.randrange(len(examples))] for _ in range(20_000)]
    frames = [protocol.encode(m, sequence=i % 256) for i, m in enumerate(messages)]
    stream, touched = corrupt_stream(frames, rng, rate=1e-3)
    decoder = protocol.FrameDecoder()
    packets = decoder.feed(stream)
    sent = set(frames)
    assert all(protocol.encode(p.message, source=p.source, destination=p.destination, sequence=p.sequence) in sent for p in packets)
    assert len(packets) >= len(frames) - len(touched)
    assert len(touched) > 500  # the faults really happened


@settings(max_examples=300, deadline=None)
@given(any_message)
def test_flat_layouts_agree_with_a_nested_construct_description(msg):
    layout = construct_layout(spec_of(msg))
    payload = protocol.encode_payload(msg)
    assert layout.sizeof() == len(payload) == spec_of(msg).wire_size
    assert construct_plain(layout.parse(payload)) == plain(msg)
    assert layout.build(plain(msg)) == payload
