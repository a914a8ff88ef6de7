// The firmware of one on-body local unit: two DRV8838 motor channels, two analog encoders, a BNO055, and the
// RS-485 bus on which it answers the lead only when granted (TOKEN -> NODE_REPORT, PING -> PONG).
//
// Call begin() once, then poll() as often as possible (every few microseconds on the Teensy). Nothing blocks
// except the IMU's I2C transactions and config writes, which poll() schedules away from the node's turn.
#pragma once

#include <stddef.h>
#include <stdint.h>

#include "bno055.h"
#include "config_store.h"
#include "encoder.h"
#include "hal.h"
#include "motor.h"
#include "panovine_protocol.h"

namespace panovine {
namespace node {

struct LocalHal {
  Clock& clock;
  ByteLink& bus;  // RX: forward pair; TX: return pair (the UART drives DE only while sending)
  MotorOutputs& motors;
  AnalogInputs& encoders;
  I2cBus& i2c;
  ConfigStorage& storage;
  Watchdog& watchdog;
};

struct LocalSettings {
  uint8_t default_address = 1;  // used until a NODE_CONFIG is stored (build flag on the Teensy)
  EncoderSpec encoder{};
  uint8_t imu_address = Bno055::kDefaultAddress;
  Bno055::FusionMode imu_mode = Bno055::FusionMode::kNdof;
  uint32_t control_period_us = 500;  // 2 kHz encoder sampling and position loop
  // Kept free before this node's next expected grant when it schedules a blocking call (IMU read, flash
  // write). A grant that may have waited through a blocking call is dropped, not answered: the lead has
  // moved on after its slot timeout and a late reply would collide with the next node's.
  uint32_t grant_margin_us = 50;
  uint32_t watchdog_ms = 500;  // the board's run-time watchdog timeout, restored after a flash write
};

class LocalNode {
 public:
  static constexpr uint32_t kBootedFlagUs = 1000000;
  static constexpr uint32_t kI2cBudgetUs = 400;       // longest IMU transaction, with margin
  static constexpr uint32_t kImuOverdueUs = 100000;   // read anyway after waiting this long for a quiet window
  static constexpr uint32_t kNotPolledUs = 50000;     // no grant this long: the node is not being polled
  static constexpr uint32_t kMinBaudDwellUs = 20000;  // baud hunting: shortest time per rate

  LocalNode(const LocalHal& hal, const LocalSettings& settings, proto::ResetCause reset_cause);

  void begin();
  void poll();
  // Earliest time poll() has work that no received byte would trigger (for event-driven simulation).
  uint32_t next_due_us() const;

  uint8_t address() const { return config_.address; }
  uint16_t status() const;
  proto::NodeCounters counters() const;
  const proto::NodeConfigData& config() const { return config_; }
  int32_t encoder_ticks(uint8_t channel) const { return encoders_[channel].ticks(); }
  uint16_t encoder_raw(uint8_t channel) const { return encoders_[channel].raw(); }
  int16_t applied_duty(uint8_t channel) const { return motors_[channel].applied_duty(); }
  uint32_t baud() const;
  uint32_t reports_sent() const { return reports_sent_; }

 private:
  void handle_frame(uint32_t now, bool may_reply);
  void apply_command(const proto::NodeCommand& cmd, uint8_t sequence, uint32_t now);
  void apply_config(const proto::NodeConfigData& config);
  void latch_estop(uint32_t now);
  void brake_now(uint32_t now);
  void note_grant(uint32_t now, bool token);
  void reply_report();
  void reply_pong(uint32_t now);
  template <class M>
  bool send(const M& msg);
  void control_step(uint32_t now);
  void check_command_timeout(uint32_t now);
  void hunt_baud(uint32_t now);
  void read_imu_when_quiet(uint32_t now);
  bool store_config_when_quiet(uint32_t now);
  uint32_t baud_dwell_us() const;
  uint32_t command_deadline_us() const;

  LocalHal hal_;
  LocalSettings settings_;
  proto::ResetCause reset_cause_;
  ConfigStore store_;
  Bno055 imu_;
  EncoderTracker encoders_[proto::kEncodersPerNode];
  MotorChannel motors_[proto::kMotorsPerNode];
  proto::FrameDecoder decoder_;

  proto::NodeConfigData config_;
  bool config_stored_ = false;
  bool store_pending_ = false;  // a NODE_CONFIG is applied but not yet written to storage
  bool replied_this_poll_ = false;
  PositionLoopConfig loop_{};

  uint32_t boot_us_ = 0;
  bool fresh_boot_ = true;
  uint32_t next_control_us_ = 0;
  uint32_t last_command_us_ = 0;
  bool had_command_ = false;
  bool command_timed_out_ = false;
  bool estop_ = false;          // motors held stopped: estop_latched_, or the lead's last command says so
  bool estop_latched_ = false;  // NODE_ESTOP received; cleared by a NODE_COMMAND without the estop flag
  uint8_t command_sequence_ = 0;

  uint8_t tx_sequence_ = 0;
  bool have_lead_sequence_ = false;
  uint8_t last_lead_sequence_ = 0;
  uint16_t seq_gaps_ = 0;
  uint16_t command_timeouts_ = 0;
  uint16_t invalid_frames_ = 0;  // well-formed frames with out-of-range fields
  uint32_t reports_sent_ = 0;

  size_t baud_index_ = 0;
  size_t good_baud_index_ = 0;  // where the lead was last heard
  bool hunting_ = false;
  uint32_t hunt_step_ = 0;
  uint32_t last_valid_frame_us_ = 0;

  bool had_token_ = false;
  uint32_t last_grant_us_ = 0;
  uint32_t grant_interval_us_ = 0;  // time between this node's last two tokens (0: unknown)
  bool rx_after_block_ = false;     // the last poll blocked: bytes waiting now may hold a stale grant

  uint8_t frame_[proto::kMaxFrameSize];
};

}  // namespace node
}  // namespace panovine
