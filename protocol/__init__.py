"""The PanoVine wire protocol: one declarative spec (`spec.yaml`); a generator (`generate.py`) for the
firmware's C++ header, the typed Python message module (`messages.py`) and the protocol reference; and
the Python codec's runtime (`codec.py`: framing, validation, the stream decoder).

    from panovine import protocol
    frame = protocol.encode(protocol.Hello(nonce=7))
    packets = protocol.FrameDecoder().feed(frame)
"""

# The runtime is loaded on first use, not at import: it needs a messages.py generated from the current
# spec.yaml, while `python -m panovine.protocol.generate` must run exactly when it is not.
_CODEC_NAMES = frozenset({
    "LOCAL_ADDRESSES", "SPEC", "DecoderStats", "ForeignHelloReply", "FrameDecoder", "Packet", "cobs_decode",
    "cobs_encode", "crc16", "decode_payload", "encode", "encode_payload", "example_messages", "flatten",
    "message_class",
})


_SUBMODULES = frozenset({"codec", "messages", "spec", "generate"})


def __getattr__(name: str):
    if name in _SUBMODULES:  # asked while importing one of them: not loaded yet
        raise AttributeError(f"module 'panovine.protocol' has no attribute {name!r}")
    from . import codec, messages

    if name in _CODEC_NAMES:
        return getattr(codec, name)
    if not name.startswith("_") and hasattr(messages, name):
        return getattr(messages, name)  # every message, record, enum and flag type, and the constants
    raise AttributeError(f"module 'panovine.protocol' has no attribute {name!r}")
