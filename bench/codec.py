"""Python codec throughput, against pymavlink's MAVLink 2 parser measured in the same run, and against a
hand-written `struct` codec of the same layouts (the floor of what Python can do).

Decode: `FrameDecoder.feed(frame)` on one whole frame vs pymavlink 2.4.50's `MAVLink.parse_buffer(frame)`
(MAVLink 2, common dialect) on the message of comparable size: NODE_REPORT (36-byte payload) vs ATTITUDE
(28), BUS_SNAPSHOT (210) vs FILE_TRANSFER_PROTOCOL (254). Both check the CRC and build a message object.
Encode: `encode(message)` (validates every field) vs `struct` packing of the same values with the same
framing. Prints one JSON line; `*_vs_pymavlink` >= 1 means at least as fast as pymavlink.

    .venv/bin/pip install '.[bench]'           # pymavlink, for this bench only
    .venv/bin/python bench/codec.py [--seconds 1.0]
"""

from __future__ import annotations

import argparse
import json
import struct
import sys
import time
from importlib.metadata import version

from panovine import protocol

# Hand-written layouts, as a baseline would be written without the spec.
NODE_REPORT = struct.Struct("<HBB2i2H2h4h7H")
NODE_SNAPSHOT = "?IH2i2H2h4h"
BUS_SNAPSHOT = struct.Struct("<IIHHH" + NODE_SNAPSHOT * 6)
HEADER = struct.Struct("<6B")


def struct_frame(type_id: int, src: int, dst: int, payload: bytes) -> bytes:
    body = HEADER.pack(protocol.PROTOCOL_VERSION, src, dst, type_id, 0, len(payload)) + payload
    return protocol.cobs_encode(body + protocol.crc16(body).to_bytes(2, "little")) + b"\0"


def rate(fn, seconds: float) -> float:
    """Calls per second of fn, over `seconds` of wall time."""
    n, start = 0, time.perf_counter()
    while (elapsed := time.perf_counter() - start) < seconds:
        for _ in range(200):
            fn()
        n += 200
    return n / elapsed


def mavlink_frames():
    """One MAVLink 2 frame each of ATTITUDE and FILE_TRANSFER_PROTOCOL (full payload), and a parser."""
    from pymavlink.dialects.v20 import common as mavlink

    sender = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    attitude = mavlink.MAVLink_attitude_message(123456, 0.1, -0.2, 0.3, 0.01, -0.02, 0.03).pack(sender)
    ftp = mavlink.MAVLink_file_transfer_protocol_message(0, 1, 1, bytes(range(251))).pack(sender)
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True
    for frame, kind in ((attitude, mavlink.MAVLink_attitude_message),
                        (ftp, mavlink.MAVLink_file_transfer_protocol_message)):
        (message,) = parser.parse_buffer(frame)  # decodes, with its CRC checked
        assert isinstance(message, kind)
    return parser, {"NODE_REPORT": ("attitude", attitude), "BUS_SNAPSHOT": ("file_transfer_protocol", ftp)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=1.0, help="measuring time per figure")
    args = parser.parse_args()
    try:
        mavlink, pairs = mavlink_frames()
    except ImportError:
        sys.exit("bench/codec.py needs pymavlink: .venv/bin/pip install '.[bench]'")
    examples = {m.NAME: m for m in protocol.example_messages()}
    figures: dict[str, float | str] = {"pymavlink": version("pymavlink")}
    for name, layout in (("NODE_REPORT", NODE_REPORT), ("BUS_SNAPSHOT", BUS_SNAPSHOT)):
        msg = examples[name]
        frame = protocol.encode(msg)
        body = protocol.cobs_decode(frame[:-1])
        values = layout.unpack_from(body, protocol.HEADER_SIZE)
        src, dst = body[1], body[2]
        assert struct_frame(msg.TYPE_ID, src, dst, layout.pack(*values)) == frame  # same bytes: a fair baseline
        decoder = protocol.FrameDecoder()
        (packet,) = decoder.feed(frame)
        assert packet.message == msg
        other, mav_frame = pairs[name]
        key = name.lower()
        figures[f"{key}_decode_per_s"] = rate(lambda: decoder.feed(frame), args.seconds)
        figures[f"{other}_pymavlink_decode_per_s"] = rate(lambda: mavlink.parse_buffer(mav_frame), args.seconds)
        figures[f"{key}_decode_vs_pymavlink"] = figures[f"{key}_decode_per_s"] / figures[f"{other}_pymavlink_decode_per_s"]
        figures[f"{key}_encode_per_s"] = rate(lambda: protocol.encode(msg), args.seconds)
        figures[f"{key}_encode_struct_per_s"] = rate(lambda: struct_frame(msg.TYPE_ID, src, dst, layout.pack(*values)), args.seconds)
        figures[f"{key}_encode_vs_struct"] = figures[f"{key}_encode_per_s"] / figures[f"{key}_encode_struct_per_s"]
        figures[f"{key}_frame_bytes"] = len(frame)
        figures[f"{other}_frame_bytes"] = len(mav_frame)
    print(json.dumps({k: v if isinstance(v, str) else round(v, 3 if k.endswith(("pymavlink", "struct")) else 0)
                      for k, v in figures.items()}))


if __name__ == "__main__":
    main()
