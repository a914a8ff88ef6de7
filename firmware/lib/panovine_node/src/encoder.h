// One analog magnetic rotary encoder: absolute angle within a motor turn from the ADC, unwrapped into signed
// multi-turn ticks, low-pass filtered, with implausible jumps and out-of-range signals flagged instead of counted.
#pragma once

#include <stdint.h>

namespace panovine {
namespace node {

// How the encoder's analog output maps onto one mechanical turn, in ADC counts. A reading outside
// [turn_min_raw - margin_raw, turn_max_raw + margin_raw] means a broken wire or a missing magnet.
struct EncoderSpec {
  uint16_t turn_min_raw = 0;
  uint16_t turn_max_raw = 4095;
  uint16_t margin_raw = 0;
};

class EncoderTracker {
 public:
  // A sample that jumps more than the limit is not counted; the fault flag stays up this many samples after
  // the last bad one, so a single glitch is still visible in a report a few milliseconds later.
  static constexpr uint16_t kFaultHoldSamples = 200;
  // After a real jump (the magnet slipped, a sample burst was lost) the tracker re-anchors on the new angle
  // once this many consecutive samples agree with each other; the jump itself is never added to the ticks.
  static constexpr uint16_t kReanchorSamples = 8;

  explicit EncoderTracker(const EncoderSpec& spec = EncoderSpec{});

  // The first sample fixes the turn count at zero: ticks start at the angle within the turn.
  void start(uint16_t raw);
  void update(uint16_t raw, uint16_t jump_limit);

  int32_t ticks() const;  // filtered multi-turn position
  uint16_t raw() const { return raw_; }
  bool fault() const { return fault_hold_ > 0; }
  int32_t ticks_per_turn() const { return period_; }

 private:
  bool in_range(uint16_t raw) const;
  int32_t angle_of(uint16_t raw) const;  // position within the turn, 0 .. period_-1
  int32_t wrapped_delta(int32_t from, int32_t to) const;

  EncoderSpec spec_;
  int32_t period_;
  uint16_t raw_ = 0;
  int32_t angle_ = 0;          // last accepted angle within the turn
  int32_t unwrapped_ = 0;      // multi-turn ticks before filtering
  int64_t filtered_q8_ = 0;    // unwrapped ticks * 256, low-pass filtered (64 bits: no overflow over many turns)
  int32_t candidate_ = 0;      // angle a run of mutually consistent but implausible samples agrees on
  uint16_t candidate_run_ = 0;
  uint16_t fault_hold_ = 0;
};

}  // namespace node
}  // namespace panovine
