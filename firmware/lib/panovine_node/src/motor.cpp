#include "motor.h"

namespace panovine {
namespace node {

namespace {
constexpr int32_t kFullDuty = 10000;

int32_t magnitude(int32_t v) { return v < 0 ? -v : v; }
}  // namespace

void MotorChannel::command(const proto::MotorCommand& cmd, uint32_t now_us) {
  const bool new_goal = cmd.mode != cmd_.mode || cmd.target_ticks != cmd_.target_ticks || cmd.max_duty != cmd_.max_duty;
  if (new_goal) {
    stalled_ = false;
    stall_timer_running_ = false;
  }
  cmd_ = cmd;
  if (cmd.mode == proto::MotorMode::kPwmPulse) {
    pulse_end_us_ = now_us + static_cast<uint32_t>(cmd.pulse_ms) * 1000u;
    pulse_active_ = cmd.pulse_ms > 0;
  }
}

void MotorChannel::stop() {
  cmd_ = proto::MotorCommand{};
  cmd_.mode = proto::MotorMode::kBrake;
  pulse_active_ = false;
  stall_timer_running_ = false;
}

MotorDrive MotorChannel::drive_signed(int32_t duty) {
  if (duty > kFullDuty) duty = kFullDuty;
  if (duty < -kFullDuty) duty = -kFullDuty;
  applied_duty_ = static_cast<int16_t>(duty);
  MotorDrive d;
  d.asleep = false;
  d.reverse = duty < 0;
  d.duty = static_cast<uint16_t>(magnitude(duty));
  return d;
}

MotorDrive MotorChannel::update(uint32_t now_us, int32_t ticks, bool encoder_ok, const PositionLoopConfig& loop) {
  on_target_ = false;
  switch (cmd_.mode) {
    case proto::MotorMode::kCoast: {
      applied_duty_ = 0;
      return MotorDrive{};
    }
    case proto::MotorMode::kBrake:
      return drive_signed(0);
    case proto::MotorMode::kPwmPulse:
      if (pulse_active_ && time_reached(now_us, pulse_end_us_)) pulse_active_ = false;
      return drive_signed(pulse_active_ ? cmd_.duty : 0);
    case proto::MotorMode::kPosition:
      break;
  }
  if (!encoder_ok || stalled_) {
    stall_timer_running_ = false;
    return drive_signed(0);
  }
  const int32_t error = cmd_.target_ticks - ticks;
  if (magnitude(error) <= loop.deadband_ticks) {
    on_target_ = true;
    stall_timer_running_ = false;
    return drive_signed(0);
  }
  const float wanted = loop.gain * static_cast<float>(error) * static_cast<float>(kFullDuty);
  const float limit = static_cast<float>(cmd_.max_duty);
  const float duty = wanted > limit ? limit : (wanted < -limit ? -limit : wanted);
  // Stall: driving but not getting closer for the whole timeout.
  if (loop.stall_timeout_us > 0) {
    if (!stall_timer_running_ || magnitude(error) <= best_error_ - kStallProgressTicks) {
      stall_timer_running_ = true;
      stall_since_us_ = now_us;
      best_error_ = magnitude(error);
    } else if (time_reached(now_us, stall_since_us_ + loop.stall_timeout_us)) {
      stalled_ = true;
      stall_timer_running_ = false;
      return drive_signed(0);
    }
  }
  return drive_signed(static_cast<int32_t>(duty));
}

}  // namespace node
}  // namespace panovine
