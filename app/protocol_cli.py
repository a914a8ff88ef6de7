"""`panovine protocol ...`: generate code from the spec, check it is fresh, write docs, run a round-trip demo."""

from __future__ import annotations

import argparse
from pathlib import Path

from panovine.app.arguments import CommandError, output_arg
from panovine.outputs import staged
from panovine.protocol import generate
from panovine.protocol.spec import SpecError, load_spec


def configure(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="action", metavar="ACTION")
    spec_help = "packet spec to read (default: the package's protocol/spec.yaml)"

    p = sub.add_parser("generate", help="write the C++ header and PROTOCOL.md from the spec")
    p.add_argument("--spec", type=Path, help=spec_help)
    p.add_argument("--root", type=Path, default=generate.REPO_ROOT, help="repository root to write into (default: %(default)s)")
    p.set_defaults(func=_generate)

    p = sub.add_parser("check", help="exit 1 if a generated file is missing or stale")
    p.add_argument("--spec", type=Path, help=spec_help)
    p.add_argument("--root", type=Path, default=generate.REPO_ROOT, help="repository root to check (default: %(default)s)")
    p.set_defaults(func=_check)

    p = sub.add_parser("docs", help="write the protocol reference (markdown)")
    p.add_argument("--spec", type=Path, help=spec_help)
    p.add_argument("--out", default="-", help="output file, or - for standard output (default)")
    p.set_defaults(func=_docs)

    p = sub.add_parser("demo", help="encode every message, corrupt a stream, decode it again, show the counters")
    p.add_argument("--seed", type=int, default=0, help="random seed for the corruption (default: %(default)s)")
    p.set_defaults(func=_demo)


def _spec(path: Path | None):
    try:
        return load_spec(path)
    except SpecError as err:
        raise CommandError(str(err)) from None


def _generate(args) -> int:
    written = generate.write(args.root, _spec(args.spec))
    for rel in written:
        print(f"wrote {rel}")
    if not written:
        print("generated files are up to date")
    return 0


def _check(args) -> int:
    stale = generate.stale(args.root, _spec(args.spec))
    if stale:
        raise CommandError(f"stale generated file(s): {', '.join(map(str, stale))}; run `panovine protocol generate`")
    print("generated files are up to date")
    return 0


def _docs(args) -> int:
    if args.out != "-":
        output_arg("--out", args.out)
    text = generate.render_docs(_spec(args.spec))
    if args.out == "-":
        print(text, end="")
    else:
        with staged(args.out) as partial:
            partial.write_text(text, encoding="utf-8")
        print(f"wrote {args.out}")
    return 0


def _demo(args) -> int:
    import random

    from panovine.protocol import codec

    rng = random.Random(args.seed)
    print(f"PanoVine protocol v{codec.PROTOCOL_VERSION}, schema 0x{codec.SCHEMA_HASH:08X}\n")
    print(f"{'message':<18}{'id':>5}{'payload':>9}{'frame':>7}  first bytes of the frame")
    frames = []
    for seq, msg in enumerate(codec.example_messages()):
        frame = codec.encode(msg, sequence=seq)
        frames.append((msg, frame))
        print(f"{msg.NAME:<18}0x{msg.TYPE_ID:02X}{len(codec.encode_payload(msg)):>9}{len(frame):>7}  {frame[:12].hex(' ')}")
    clean = codec.FrameDecoder().feed(b"".join(f for _, f in frames))
    assert [p.message for p in clean] == [m for m, _ in frames]
    print(f"\nclean stream: {len(clean)}/{len(frames)} messages decoded back equal")

    stream = bytearray()
    corrupted = 0
    for _, frame in frames:
        frame = bytearray(frame)
        if rng.random() < 0.3:
            frame[rng.randrange(len(frame) - 1)] ^= 1 << rng.randrange(8)  # one flipped bit
            corrupted += 1
        stream += frame
    decoder = codec.FrameDecoder()
    got = decoder.feed(bytes(stream))
    sent = {f for _, f in frames}
    assert all(codec.encode(p.message, source=p.source, destination=p.destination, sequence=p.sequence) in sent for p in got)
    print(f"stream with {corrupted} frames bit-flipped: {len(got)} decoded, every one equal to a frame sent")
    print("decoder counters:", ", ".join(f"{k}={v}" for k, v in decoder.stats.as_dict().items()))
    return 0
