// Bosch BNO055 orientation IMU over I2C, register level: probe the chip id, switch to a fusion mode, read the
// quaternion (Q14, the same units as NODE_REPORT.imu_quat). Each poll() does at most one I2C transaction,
// so the caller decides when the bus may block (never while a reply is due).
#pragma once

#include <stdint.h>

#include "hal.h"

namespace panovine {
namespace node {

class Bno055 {
 public:
  enum class FusionMode : uint8_t {
    kImu = 0x08,   // accelerometer + gyroscope: relative heading, immune to motor magnetic fields
    kNdof = 0x0C,  // + magnetometer: absolute heading
  };
  static constexpr uint8_t kDefaultAddress = 0x28;  // ADR pin low (0x29 when high)

  // Registers (page 0) and values from the BNO055 datasheet.
  static constexpr uint8_t kRegChipId = 0x00;
  static constexpr uint8_t kRegPageId = 0x07;
  static constexpr uint8_t kRegQuaternionW = 0x20;  // w, x, y, z: int16 little-endian each, 2^14 = 1.0
  static constexpr uint8_t kRegOprMode = 0x3D;
  static constexpr uint8_t kRegPwrMode = 0x3E;
  static constexpr uint8_t kChipId = 0xA0;
  static constexpr uint8_t kModeConfig = 0x00;
  static constexpr uint8_t kPowerNormal = 0x00;

  static constexpr uint32_t kReadPeriodUs = 10000;    // fusion output rate is 100 Hz
  static constexpr uint32_t kRetryPeriodUs = 100000;  // probe again this often while it does not answer
  static constexpr uint32_t kToConfigUs = 20000;      // datasheet: any mode -> CONFIG takes 19 ms
  static constexpr uint32_t kToFusionUs = 10000;      // datasheet: CONFIG -> fusion mode takes 7 ms
  static constexpr uint8_t kFailuresBeforeFault = 3;

  Bno055(I2cBus& bus, uint8_t address = kDefaultAddress, FusionMode mode = FusionMode::kNdof);

  // Schedules the first probe for `now_us` (times are only compared by difference, so there is no "zero").
  void start(uint32_t now_us) { next_us_ = now_us; }
  // True when the next step is due (poll() would touch the bus).
  bool due(uint32_t now_us) const { return time_reached(now_us, next_us_); }
  uint32_t next_due_us() const { return next_us_; }
  // Runs the step if due; returns true when it used the bus.
  bool poll(uint32_t now_us);

  const int16_t* quaternion() const { return quat_; }  // w, x, y, z; the last good reading
  bool fault() const { return !running_ || failures_ >= kFailuresBeforeFault; }

 private:
  enum class Step : uint8_t { kProbe, kEnterConfig, kPowerUp, kSelectPage, kEnterFusion, kRead };

  bool write_register(uint8_t reg, uint8_t value);
  void restart(uint32_t now_us);

  I2cBus& bus_;
  uint8_t address_;
  FusionMode mode_;
  Step step_ = Step::kProbe;
  uint32_t next_us_ = 0;
  bool running_ = false;
  uint8_t failures_ = 0;
  int16_t quat_[4] = {16384, 0, 0, 0};
};

}  // namespace node
}  // namespace panovine
