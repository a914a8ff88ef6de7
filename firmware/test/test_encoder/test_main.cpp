// EncoderTracker: unwrapping across turns, filtering, and fault detection.
#include "encoder.h"
#include "unit_check.h"

using panovine::node::EncoderSpec;
using panovine::node::EncoderTracker;

namespace {
constexpr uint16_t kJumpLimit = 512;

uint16_t raw_at(int32_t position) {  // the analog reading of a shaft at `position` ticks (4096 per turn)
  return static_cast<uint16_t>(((position % 4096) + 4096) % 4096);
}

void settle(EncoderTracker& enc, int32_t position, int samples = 40) {
  for (int i = 0; i < samples; ++i) enc.update(raw_at(position), kJumpLimit);
}
}  // namespace

TEST(counts_forward_across_five_turns) {
  EncoderTracker enc;
  enc.start(raw_at(100));
  int32_t pos = 100;
  for (int i = 0; i < 5 * 4096 / 100; ++i) {
    pos += 100;
    enc.update(raw_at(pos), kJumpLimit);
    CHECK(!enc.fault());
  }
  settle(enc, pos);
  CHECK_EQ(enc.ticks(), pos);
  CHECK(pos > 5 * 4096);
}

TEST(counts_backward_below_zero) {
  EncoderTracker enc;
  enc.start(raw_at(50));
  int32_t pos = 50;
  for (int i = 0; i < 3 * 4096 / 300; ++i) {
    pos -= 300;
    enc.update(raw_at(pos), kJumpLimit);
  }
  settle(enc, pos);
  CHECK_EQ(enc.ticks(), pos);
  CHECK(pos < -2 * 4096);
}

TEST(step_of_exactly_the_limit_is_counted) {
  EncoderTracker enc;
  enc.start(raw_at(4000));
  enc.update(raw_at(4000 + kJumpLimit), kJumpLimit);  // crosses the wrap point too
  settle(enc, 4000 + kJumpLimit);
  CHECK(!enc.fault());
  CHECK_EQ(enc.ticks(), 4000 + kJumpLimit);
}

TEST(noise_is_filtered) {
  EncoderTracker enc;
  enc.start(raw_at(2000));
  // +-4 count alternating noise around 2000: the raw spread is 8, the filtered one must be much smaller.
  int32_t lo = INT32_MAX, hi = INT32_MIN;
  for (int i = 0; i < 200; ++i) {
    enc.update(raw_at(2000 + ((i & 1) ? 4 : -4)), kJumpLimit);
    if (i > 20) {
      lo = enc.ticks() < lo ? enc.ticks() : lo;
      hi = enc.ticks() > hi ? enc.ticks() : hi;
    }
  }
  CHECK(hi - lo <= 4);
  CHECK_NEAR(enc.ticks(), 2000, 3);
}

TEST(glitch_is_flagged_and_not_counted) {
  EncoderTracker enc;
  enc.start(raw_at(1000));
  settle(enc, 1000);
  enc.update(raw_at(3000), kJumpLimit);  // half a turn in one sample: implausible
  CHECK(enc.fault());
  settle(enc, 1000, 5);
  CHECK_EQ(enc.ticks(), 1000);
  CHECK(enc.fault());  // still held, so a report shows it
  settle(enc, 1000, EncoderTracker::kFaultHoldSamples);
  CHECK(!enc.fault());
  CHECK_EQ(enc.ticks(), 1000);
}

TEST(real_jump_reanchors_without_counting_the_jump) {
  EncoderTracker enc;
  enc.start(raw_at(1000));
  settle(enc, 1000);
  // The magnet slipped by 1800 ticks: after a few consistent samples counting resumes from there.
  for (int i = 0; i < EncoderTracker::kReanchorSamples + 2; ++i) enc.update(raw_at(2800), kJumpLimit);
  CHECK(enc.fault());
  settle(enc, 2800);
  CHECK_EQ(enc.ticks(), 1000);
  for (int32_t p = 2800; p <= 3800; p += 100) enc.update(raw_at(p), kJumpLimit);  // then real motion
  settle(enc, 3800);
  CHECK_EQ(enc.ticks(), 2000);
}

TEST(signal_out_of_range_freezes_ticks) {
  EncoderSpec spec;  // output swings 10 %..90 % of the ADC over a turn; 0 V means a broken wire
  spec.turn_min_raw = 410;
  spec.turn_max_raw = 3686;
  spec.margin_raw = 40;
  EncoderTracker enc(spec);
  CHECK_EQ(enc.ticks_per_turn(), 3277);
  enc.start(1000);
  for (int i = 0; i < 40; ++i) enc.update(1000, kJumpLimit);
  const int32_t before = enc.ticks();
  for (int i = 0; i < 10; ++i) enc.update(0, kJumpLimit);
  CHECK(enc.fault());
  CHECK_EQ(enc.ticks(), before);
  enc.update(400, kJumpLimit);  // inside the margin: plausible, clamped to the turn's start
  for (int i = 0; i < 40; ++i) enc.update(1000, kJumpLimit);
  CHECK_EQ(enc.ticks(), before);
}

TEST(starting_out_of_range_is_a_fault) {
  EncoderSpec spec;
  spec.turn_min_raw = 410;
  spec.turn_max_raw = 3686;
  EncoderTracker enc(spec);
  enc.start(4095);
  CHECK(enc.fault());
}

int main() { return unit::run_all(); }
