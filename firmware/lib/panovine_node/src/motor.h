// One motor channel of a local unit: coast, brake, timed PWM pulse, or closed-loop position to an encoder
// tick target with deadband, duty limit and stall detection. Pure logic: it turns commands, time and the
// encoder position into a MotorDrive for the HAL.
#pragma once

#include <stdint.h>

#include "hal.h"
#include "panovine_protocol.h"

namespace panovine {
namespace node {

struct PositionLoopConfig {
  uint16_t deadband_ticks = 20;
  float gain = 0.0005f;          // duty fraction per tick of error
  uint32_t stall_timeout_us = 1000000;  // 0: never
};

class MotorChannel {
 public:
  // Progress the position loop must make (ticks closer to the target) to restart the stall timer.
  static constexpr int32_t kStallProgressTicks = 4;

  // Applies a command from NODE_COMMAND. A pwm_pulse restarts its timer with the given duration; the
  // position loop's stall latch clears only when the target, the limit or the mode changes.
  void command(const proto::MotorCommand& cmd, uint32_t now_us);
  // Brake now and forget the command (command timeout, e-stop).
  void stop();

  // One control step. encoder_ok false: the position loop cannot close, so the channel brakes.
  MotorDrive update(uint32_t now_us, int32_t ticks, bool encoder_ok, const PositionLoopConfig& loop);

  int16_t applied_duty() const { return applied_duty_; }  // signed, 1/10000 of full scale
  bool stalled() const { return stalled_; }
  bool on_target() const { return on_target_; }
  proto::MotorMode mode() const { return cmd_.mode; }

 private:
  MotorDrive drive_signed(int32_t duty);

  proto::MotorCommand cmd_{};  // mode kCoast: a fresh node lets its joints be backdriven
  uint32_t pulse_end_us_ = 0;
  bool pulse_active_ = false;
  bool stalled_ = false;
  bool on_target_ = false;
  bool stall_timer_running_ = false;
  uint32_t stall_since_us_ = 0;
  int32_t best_error_ = 0;
  int16_t applied_duty_ = 0;
};

}  // namespace node
}  // namespace panovine
