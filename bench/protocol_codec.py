"""Python codec throughput (frames/s) for NODE_REPORT and BUS_SNAPSHOT, against a plain `struct` codec of
the same layouts measured in the same run. Both include the same framing (header, CRC, COBS); the
difference is the spec-driven payload codec (construct + validation + dataclasses) versus hand-written
format strings. Prints one JSON line.

    .venv/bin/python bench/protocol_codec.py [--seconds 1.0]
"""

from __future__ import annotations

import argparse
import json
import struct
import time

from panovine import protocol

# Hand-written layouts, as a baseline would be written without the spec.
NODE_REPORT = struct.Struct("<HBB2i2H2h4h7H")
NODE_SNAPSHOT = "?IH2i2H2h4h"
BUS_SNAPSHOT = struct.Struct("<IIHHH" + NODE_SNAPSHOT * 6)
HEADER = struct.Struct("<6B")


def struct_frame(type_id: int, src: int, dst: int, payload: bytes) -> bytes:
    body = HEADER.pack(protocol.PROTOCOL_VERSION, src, dst, type_id, 0, len(payload)) + payload
    return protocol.cobs_encode(body + protocol.crc16(body).to_bytes(2, "little")) + b"\0"


def struct_unframe(frame: bytes, layout: struct.Struct) -> tuple:
    body = protocol.cobs_decode(frame[:-1])
    if protocol.crc16(body[:-2]) != int.from_bytes(body[-2:], "little"):
        raise ValueError("crc")
    return layout.unpack_from(body, protocol.HEADER_SIZE)


def rate(fn, seconds: float) -> float:
    n, start = 0, time.perf_counter()
    while (elapsed := time.perf_counter() - start) < seconds:
        for _ in range(200):
            fn()
        n += 200
    return n / elapsed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=1.0, help="measuring time per figure")
    args = parser.parse_args()
    examples = {m.NAME: m for m in protocol.example_messages()}
    figures = {}
    for name, layout in (("NODE_REPORT", NODE_REPORT), ("BUS_SNAPSHOT", BUS_SNAPSHOT)):
        msg = examples[name]
        frame = protocol.encode(msg)
        body = protocol.cobs_decode(frame[:-1])
        values = layout.unpack_from(body, protocol.HEADER_SIZE)
        src, dst = body[1], body[2]
        assert struct_frame(msg.TYPE_ID, src, dst, layout.pack(*values)) == frame  # same bytes: a fair baseline
        decoder = protocol.FrameDecoder()
        key = name.lower()
        figures[f"{key}_encode_per_s"] = rate(lambda: protocol.encode(msg), args.seconds)
        figures[f"{key}_encode_struct_per_s"] = rate(lambda: struct_frame(msg.TYPE_ID, src, dst, layout.pack(*values)), args.seconds)
        figures[f"{key}_decode_per_s"] = rate(lambda: decoder.feed(frame), args.seconds)
        figures[f"{key}_decode_struct_per_s"] = rate(lambda: struct_unframe(frame, layout), args.seconds)
        figures[f"{key}_encode_ratio"] = figures[f"{key}_encode_per_s"] / figures[f"{key}_encode_struct_per_s"]
        figures[f"{key}_decode_ratio"] = figures[f"{key}_decode_per_s"] / figures[f"{key}_decode_struct_per_s"]
    print(json.dumps({k: round(v, 3 if k.endswith("ratio") else 0) for k, v in figures.items()}))


if __name__ == "__main__":
    main()
