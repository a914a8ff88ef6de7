#include "bno055.h"

namespace panovine {
namespace node {

Bno055::Bno055(I2cBus& bus, uint8_t address, FusionMode mode) : bus_(bus), address_(address), mode_(mode) {}

bool Bno055::write_register(uint8_t reg, uint8_t value) {
  const uint8_t data[2] = {reg, value};
  return bus_.write(address_, data, sizeof data);
}

void Bno055::restart(uint32_t now_us) {
  running_ = false;
  failures_ = 0;
  step_ = Step::kProbe;
  next_us_ = now_us + kRetryPeriodUs;
}

bool Bno055::poll(uint32_t now_us) {
  if (!due(now_us)) return false;
  switch (step_) {
    case Step::kProbe: {
      uint8_t id = 0;
      if (bus_.read(address_, kRegChipId, &id, 1) && id == kChipId) {
        step_ = Step::kEnterConfig;
        next_us_ = now_us;
      } else {
        restart(now_us);
      }
      return true;
    }
    case Step::kEnterConfig:
      if (!write_register(kRegOprMode, kModeConfig)) {
        restart(now_us);
      } else {
        step_ = Step::kPowerUp;
        next_us_ = now_us + kToConfigUs;
      }
      return true;
    case Step::kPowerUp:
      if (!write_register(kRegPwrMode, kPowerNormal)) {
        restart(now_us);
      } else {
        step_ = Step::kSelectPage;
        next_us_ = now_us;
      }
      return true;
    case Step::kSelectPage:
      if (!write_register(kRegPageId, 0)) {
        restart(now_us);
      } else {
        step_ = Step::kEnterFusion;
        next_us_ = now_us;
      }
      return true;
    case Step::kEnterFusion:
      if (!write_register(kRegOprMode, static_cast<uint8_t>(mode_))) {
        restart(now_us);
      } else {
        step_ = Step::kRead;
        next_us_ = now_us + kToFusionUs;
      }
      return true;
    case Step::kRead:
      break;
  }
  uint8_t raw[8];
  next_us_ = now_us + kReadPeriodUs;
  if (!bus_.read(address_, kRegQuaternionW, raw, sizeof raw)) {
    if (++failures_ >= kFailuresBeforeFault) restart(now_us);
    return true;
  }
  int16_t q[4];
  int64_t norm2 = 0;
  for (int i = 0; i < 4; ++i) {
    q[i] = static_cast<int16_t>(raw[2 * i] | (raw[2 * i + 1] << 8));
    norm2 += static_cast<int64_t>(q[i]) * q[i];
  }
  failures_ = 0;
  // All zeros until the fusion has its first estimate; accept only near-unit quaternions (+-25% in norm^2).
  constexpr int64_t kUnit2 = int64_t{16384} * 16384;
  if (norm2 > kUnit2 * 3 / 4 && norm2 < kUnit2 * 5 / 4) {
    for (int i = 0; i < 4; ++i) quat_[i] = q[i];
    running_ = true;
  }
  return true;
}

}  // namespace node
}  // namespace panovine
