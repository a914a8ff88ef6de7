// libFuzzer harness for the generated C++ frame decoder (built with ASan + UBSan by
// tests/test_protocol_native.py). Invariants checked on every frame the decoder accepts:
// - the payload decodes as the type the header names (the decoder checked its size);
// - re-encoding it gives a frame that a fresh decoder accepts, and encoding is stable from then on
//   (decode(encode(x)) re-encodes to the same bytes; only bool bytes other than 0/1 normalise).
#include <stddef.h>
#include <stdint.h>
#include <string.h>

#include "panovine_protocol.h"

using namespace panovine::proto;

namespace {

template <class M>
void check_frame(const FrameDecoder& decoder) {
  M msg;
  if (!decoder.decode(msg)) __builtin_trap();
  const Header& h = decoder.header();
  uint8_t first[kMaxFrameSize];
  const size_t n = encode_message(msg, h.source, h.destination, h.sequence, first, sizeof first);
  if (n == 0 || n > kMaxFrameSize) __builtin_trap();
  FrameDecoder again;
  bool accepted = false;
  for (size_t i = 0; i < n; ++i) accepted = again.push(first[i]);
  if (!accepted || again.header().type != M::kType) __builtin_trap();
  M msg2;
  if (!again.decode(msg2)) __builtin_trap();
  uint8_t second[kMaxFrameSize];
  const size_t n2 = encode_message(msg2, h.source, h.destination, h.sequence, second, sizeof second);
  if (n2 != n || memcmp(first, second, n) != 0) __builtin_trap();
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  FrameDecoder decoder;
  uint32_t accepted = 0;
  for (size_t i = 0; i < size; ++i) {
    if (!decoder.push(data[i])) continue;
    ++accepted;
    if (!with_message_type(decoder.header().type, [&](auto& m) { check_frame<std::remove_reference_t<decltype(m)>>(decoder); }))
      __builtin_trap();  // the decoder accepted a type it does not know
  }
  if (decoder.counters().frames_ok != accepted) __builtin_trap();
  return 0;
}
