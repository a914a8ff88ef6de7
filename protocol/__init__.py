"""The PanoVine wire protocol: one declarative spec (`spec.yaml`), a generator for the firmware's C++
header and the protocol reference, and this Python codec built from the same spec at import time."""

from .codec import (  # noqa: F401  (the public API)
    BROADCAST,
    ENUMS,
    FLAGS,
    HEADER_SIZE,
    HOST,
    LEAD,
    LOCAL_ADDRESSES,
    MAX_FRAME_SIZE,
    MAX_PAYLOAD,
    MESSAGES,
    PROTOCOL_VERSION,
    RECORDS,
    SCHEMA_HASH,
    SPEC,
    DecoderStats,
    ForeignHelloReply,
    FrameDecoder,
    Packet,
    ProtocolValueError,
    cobs_decode,
    cobs_encode,
    crc16,
    decode_payload,
    encode,
    encode_payload,
    example_messages,
    flatten,
    message_class,
)
from .codec import ENUMS as _E, FLAGS as _F, MESSAGES as _M, RECORDS as _R

globals().update(_E)
globals().update(_F)
globals().update(_R)
globals().update({cls.__name__: cls for cls in _M.values()})
