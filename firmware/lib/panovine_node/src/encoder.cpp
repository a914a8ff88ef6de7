#include "encoder.h"

namespace panovine {
namespace node {

namespace {
// Filter weight 1/4 per sample: at the 2 kHz control rate a 2 ms time constant, small against the motor's.
constexpr int32_t kFilterShift = 2;
}  // namespace

EncoderTracker::EncoderTracker(const EncoderSpec& spec)
    : spec_(spec), period_(static_cast<int32_t>(spec.turn_max_raw) - spec.turn_min_raw + 1) {}

bool EncoderTracker::in_range(uint16_t raw) const {
  const int32_t lo = static_cast<int32_t>(spec_.turn_min_raw) - spec_.margin_raw;
  const int32_t hi = static_cast<int32_t>(spec_.turn_max_raw) + spec_.margin_raw;
  return raw >= lo && raw <= hi;
}

int32_t EncoderTracker::angle_of(uint16_t raw) const {
  int32_t a = static_cast<int32_t>(raw) - spec_.turn_min_raw;  // readings in the margins clamp to the ends
  if (a < 0) a = 0;
  if (a >= period_) a = period_ - 1;
  return a;
}

int32_t EncoderTracker::wrapped_delta(int32_t from, int32_t to) const {
  int32_t d = to - from;
  if (d >= period_ / 2) d -= period_;
  if (d < -(period_ / 2)) d += period_;
  return d;
}

void EncoderTracker::start(uint16_t raw) {
  raw_ = raw;
  angle_ = angle_of(raw);
  unwrapped_ = angle_;
  filtered_q8_ = static_cast<int64_t>(unwrapped_) * 256;
  candidate_run_ = 0;
  fault_hold_ = in_range(raw) ? 0 : kFaultHoldSamples;
}

void EncoderTracker::update(uint16_t raw, uint16_t jump_limit) {
  raw_ = raw;
  if (fault_hold_ > 0) --fault_hold_;
  if (!in_range(raw)) {
    fault_hold_ = kFaultHoldSamples;
    candidate_run_ = 0;
    return;
  }
  const int32_t angle = angle_of(raw);
  const int32_t delta = wrapped_delta(angle_, angle);
  if (delta > jump_limit || delta < -static_cast<int32_t>(jump_limit)) {
    fault_hold_ = kFaultHoldSamples;
    const bool continues_run =
        candidate_run_ > 0 && wrapped_delta(candidate_, angle) <= jump_limit &&
        wrapped_delta(candidate_, angle) >= -static_cast<int32_t>(jump_limit);
    candidate_run_ = continues_run ? static_cast<uint16_t>(candidate_run_ + 1) : 1;
    candidate_ = angle;
    if (candidate_run_ >= kReanchorSamples) {
      angle_ = angle;  // counting resumes from here; the jump is not added
      candidate_run_ = 0;
    }
    return;
  }
  candidate_run_ = 0;
  angle_ = angle;
  unwrapped_ += delta;
  filtered_q8_ += (static_cast<int64_t>(unwrapped_) * 256 - filtered_q8_) >> kFilterShift;
}

int32_t EncoderTracker::ticks() const {
  // Round to nearest (the arithmetic shift of a negative value rounds toward minus infinity, as wanted).
  return static_cast<int32_t>((filtered_q8_ + 128) >> 8);
}

}  // namespace node
}  // namespace panovine
