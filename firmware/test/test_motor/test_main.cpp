// MotorChannel: modes, pulse timing, position loop convergence, stall detection.
#include "motor.h"
#include "unit_check.h"

using panovine::node::MotorChannel;
using panovine::node::MotorDrive;
using panovine::node::PositionLoopConfig;
using panovine::proto::MotorCommand;
using panovine::proto::MotorMode;

namespace {
MotorCommand pulse(int16_t duty, uint16_t ms) {
  MotorCommand c;
  c.mode = MotorMode::kPwmPulse;
  c.duty = duty;
  c.pulse_ms = ms;
  return c;
}

MotorCommand position(int32_t target, uint16_t max_duty) {
  MotorCommand c;
  c.mode = MotorMode::kPosition;
  c.target_ticks = target;
  c.max_duty = max_duty;
  return c;
}

// A motor whose speed follows the duty with lag and a little friction: ticks per 0.5 ms step.
struct ToyMotor {
  double position = 0, speed = 0;
  void step(const MotorDrive& d) {
    const double duty = d.asleep ? 0.0 : (d.reverse ? -1.0 : 1.0) * d.duty / 10000.0;
    const double target = (d.asleep ? speed : duty * 40.0);  // 40 ticks per step at full duty
    speed += (target - speed) * 0.2;
    if (!d.asleep && d.duty == 0) speed *= 0.5;  // brake
    position += speed;
  }
};
}  // namespace

TEST(fresh_channel_coasts) {
  MotorChannel m;
  const MotorDrive d = m.update(0, 0, true, PositionLoopConfig{});
  CHECK(d.asleep);
  CHECK_EQ(m.applied_duty(), 0);
}

TEST(brake_is_awake_with_zero_duty) {
  MotorChannel m;
  MotorCommand c;
  c.mode = MotorMode::kBrake;
  m.command(c, 0);
  const MotorDrive d = m.update(0, 0, true, PositionLoopConfig{});
  CHECK(!d.asleep);
  CHECK_EQ(d.duty, 0);
}

TEST(pulse_drives_for_its_duration_then_brakes) {
  MotorChannel m;
  const uint32_t t0 = 0xFFFFFF00u;  // the pulse spans the clock wrap
  m.command(pulse(-3000, 50), t0);
  MotorDrive d = m.update(t0, 0, true, PositionLoopConfig{});
  CHECK(!d.asleep);
  CHECK(d.reverse);
  CHECK_EQ(d.duty, 3000);
  d = m.update(t0 + 49999, 0, true, PositionLoopConfig{});
  CHECK_EQ(d.duty, 3000);
  CHECK_EQ(m.applied_duty(), -3000);
  d = m.update(t0 + 50000, 0, true, PositionLoopConfig{});
  CHECK(!d.asleep);
  CHECK_EQ(d.duty, 0);
  CHECK_EQ(m.applied_duty(), 0);
}

TEST(new_pulse_command_restarts_the_timer) {
  MotorChannel m;
  m.command(pulse(2000, 50), 0);
  m.command(pulse(2000, 50), 30000);
  CHECK_EQ(m.update(79000, 0, true, PositionLoopConfig{}).duty, 2000);
  CHECK_EQ(m.update(80000, 0, true, PositionLoopConfig{}).duty, 0);
}

TEST(zero_length_pulse_brakes_at_once) {
  MotorChannel m;
  m.command(pulse(5000, 0), 0);
  CHECK_EQ(m.update(0, 0, true, PositionLoopConfig{}).duty, 0);
}

TEST(position_loop_converges_within_deadband) {
  MotorChannel m;
  ToyMotor motor;
  PositionLoopConfig loop;
  loop.deadband_ticks = 20;
  loop.gain = 0.0005f;
  m.command(position(5000, 8000), 0);
  uint32_t t = 0;
  bool reached = false;
  for (int i = 0; i < 4000 && !reached; ++i, t += 500) {
    const MotorDrive d = m.update(t, static_cast<int32_t>(motor.position), true, loop);
    CHECK(d.duty <= 8000);  // max_duty respected
    motor.step(d);
    reached = m.on_target();
  }
  CHECK(reached);
  CHECK_NEAR(motor.position, 5000, 40);
  CHECK(!m.stalled());
  for (int i = 0; i < 400; ++i, t += 500) motor.step(m.update(t, static_cast<int32_t>(motor.position), true, loop));
  CHECK_NEAR(motor.position, 5000, 40);  // and stays there
}

TEST(position_loop_drives_backwards_toward_negative_targets) {
  MotorChannel m;
  ToyMotor motor;
  PositionLoopConfig loop;
  m.command(position(-3000, 10000), 0);
  uint32_t t = 0;
  for (int i = 0; i < 4000; ++i, t += 500) motor.step(m.update(t, static_cast<int32_t>(motor.position), true, loop));
  CHECK_NEAR(motor.position, -3000, loop.deadband_ticks + 20);
}

TEST(stall_turns_the_output_off_until_a_new_target) {
  MotorChannel m;
  PositionLoopConfig loop;
  loop.stall_timeout_us = 200000;
  m.command(position(4000, 6000), 0);
  uint32_t t = 0;
  MotorDrive d;
  for (; t < 199000; t += 500) d = m.update(t, 0, true, loop);  // the joint is blocked at 0
  CHECK(!m.stalled());
  CHECK_EQ(d.duty, 6000);
  for (; t < 202000; t += 500) d = m.update(t, 0, true, loop);
  CHECK(m.stalled());
  CHECK_EQ(d.duty, 0);
  m.command(position(4000, 6000), t);  // the same command repeated: still latched
  CHECK_EQ(m.update(t, 0, true, loop).duty, 0);
  m.command(position(3000, 6000), t);  // a new target clears it
  CHECK(!m.stalled());
  CHECK(m.update(t, 0, true, loop).duty > 0);
}

TEST(slow_progress_keeps_the_stall_timer_reset) {
  MotorChannel m;
  PositionLoopConfig loop;
  loop.stall_timeout_us = 100000;
  m.command(position(100000, 10000), 0);
  int32_t pos = 0;
  for (uint32_t t = 0; t < 1000000; t += 500) {
    m.update(t, pos, true, loop);
    if (t % 50000 == 0) pos += 10;  // crawls: 10 ticks every 50 ms
  }
  CHECK(!m.stalled());
}

TEST(encoder_fault_brakes_position_mode) {
  MotorChannel m;
  m.command(position(5000, 10000), 0);
  const MotorDrive d = m.update(0, 0, false, PositionLoopConfig{});
  CHECK(!d.asleep);
  CHECK_EQ(d.duty, 0);
}

TEST(stop_brakes_and_forgets_the_command) {
  MotorChannel m;
  m.command(pulse(4000, 1000), 0);
  m.stop();
  CHECK_EQ(m.update(10, 0, true, PositionLoopConfig{}).duty, 0);
  CHECK(m.mode() == MotorMode::kBrake);
}

int main() { return unit::run_all(); }
