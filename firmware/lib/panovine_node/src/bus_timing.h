// Frame sizes and byte times on the RS-485 pairs (8N1: 10 bit times per byte).
#pragma once

#include <stddef.h>
#include <stdint.h>

#include "panovine_protocol.h"

namespace panovine {
namespace node {

// Bytes on the wire for a message with `payload` bytes: header, payload and CRC, COBS-stuffed (one code byte
// per 254 data bytes, at least one), plus the 0x00 delimiter.
constexpr size_t frame_bytes(size_t payload) {
  return (proto::kHeaderSize + payload + proto::kCrcSize) + (proto::kHeaderSize + payload + proto::kCrcSize) / 254 +
         1 + 1;
}
template <class M>
constexpr size_t frame_bytes() {
  return frame_bytes(M::kWireSize);
}

constexpr uint32_t kBitsPerByte = 10;

// Time to send `bytes` at `baud`, rounded up to whole microseconds.
constexpr uint32_t bytes_duration_us(size_t bytes, uint32_t baud) {
  return static_cast<uint32_t>((static_cast<uint64_t>(bytes) * kBitsPerByte * 1000000u + baud - 1) / baud);
}

// The rates the Teensy 4 UART clock (24 MHz) divides exactly: the packet spec's BusConfig.bus_baud values,
// its default first (a local that lost the lead tries it first). SET_CONFIG accepts only these.
constexpr uint32_t kSupportedBauds[] = {2000000, 1000000, 1500000, 3000000, 4000000, 6000000};
constexpr uint32_t kDefaultBaud = kSupportedBauds[0];

template <size_t N, size_t M>
constexpr bool same_values(const uint32_t (&a)[N], const uint32_t (&b)[M]) {
  if (N != M) return false;
  for (size_t i = 0; i < N; ++i) {
    bool found = false;
    for (size_t j = 0; j < M; ++j) found = found || a[i] == b[j];
    if (!found) return false;
  }
  return true;
}
static_assert(kDefaultBaud == proto::BusConfig::kBusBaudDefault, "the packet spec's default bus baud comes first");
static_assert(same_values(kSupportedBauds, proto::BusConfig::kBusBaudValues), "the packet spec's bus baud values");

inline bool is_supported_baud(uint32_t baud) {
  for (uint32_t b : kSupportedBauds)
    if (b == baud) return true;
  return false;
}

// Saturating increments for the protocol's counters.
inline void bump(uint16_t& counter, uint32_t by = 1) {
  const uint32_t sum = static_cast<uint32_t>(counter) + by;
  counter = sum > UINT16_MAX ? UINT16_MAX : static_cast<uint16_t>(sum);
}
inline void bump(uint32_t& counter, uint32_t by = 1) { counter = counter > UINT32_MAX - by ? UINT32_MAX : counter + by; }
inline uint16_t saturate16(uint32_t value) { return value > UINT16_MAX ? UINT16_MAX : static_cast<uint16_t>(value); }

}  // namespace node
}  // namespace panovine
