#include "arduino_hal.h"

#include <avr/eeprom.h>

namespace panovine {
namespace teensy_hal {

UartLink::UartLink(HardwareSerialIMXRT& port, int de_pin, uint8_t* rx_memory, size_t rx_size, uint8_t* tx_memory,
                   size_t tx_size)
    : port_(port), de_pin_(de_pin), rx_memory_(rx_memory), rx_size_(rx_size), tx_memory_(tx_memory), tx_size_(tx_size) {}

void UartLink::begin(uint32_t baud) {
  // Serial1..7 have small rings (a NODE_REPORT is 52 bytes, a cycle's forward traffic 264): add memory.
  port_.addMemoryForRead(rx_memory_, rx_size_);
  port_.addMemoryForWrite(tx_memory_, tx_size_);
  set_baud(baud);
}

void UartLink::set_baud(uint32_t baud) {
  port_.begin(baud, SERIAL_8N1);
  if (de_pin_ >= 0) port_.transmitterEnable(static_cast<uint8_t>(de_pin_));
}

void Drv8838Outputs::begin() {
  analogWriteResolution(kPwmBits);
  for (const Drv8838Pins& p : pins_) {
    pinMode(p.sleep, OUTPUT);
    digitalWrite(p.sleep, LOW);  // asleep (coast) until commanded
    pinMode(p.phase, OUTPUT);
    digitalWrite(p.phase, LOW);
    analogWriteFrequency(p.enable, pwm_hz_);
    analogWrite(p.enable, 0);
  }
}

void Drv8838Outputs::apply(uint8_t channel, const node::MotorDrive& drive) {
  const Drv8838Pins& p = pins_[channel];
  digitalWrite(p.sleep, drive.asleep ? LOW : HIGH);
  digitalWrite(p.phase, drive.reverse ? HIGH : LOW);
  const uint32_t full = 1u << kPwmBits;
  analogWrite(p.enable, static_cast<int>((static_cast<uint32_t>(drive.asleep ? 0 : drive.duty) * full + 5000) / 10000));
}

void AnalogEncoders::begin() {
  analogReadResolution(12);
  analogReadAveraging(1);  // no averaging across the wrap point (see hal.h); the tracker filters
}

void WireI2c::begin(uint32_t clock_hz) {
  wire_.begin();
  wire_.setClock(clock_hz);
}

bool WireI2c::write(uint8_t address, const uint8_t* data, size_t length) {
  wire_.beginTransmission(address);
  wire_.write(data, length);
  return wire_.endTransmission() == 0;
}

bool WireI2c::read(uint8_t address, uint8_t reg, uint8_t* out, size_t length) {
  wire_.beginTransmission(address);
  wire_.write(reg);
  if (wire_.endTransmission(0) != 0) return false;  // repeated start: keep the bus
  if (wire_.requestFrom(address, static_cast<uint8_t>(length)) != length) return false;
  for (size_t i = 0; i < length; ++i) out[i] = static_cast<uint8_t>(wire_.read());
  return true;
}

bool EepromStorage::read(size_t offset, uint8_t* out, size_t length) {
  if (offset + length > E2END + 1) return false;
  eeprom_read_block(out, reinterpret_cast<const void*>(offset), length);
  return true;
}

bool EepromStorage::write(size_t offset, const uint8_t* data, size_t length) {
  if (offset + length > E2END + 1) return false;
  eeprom_write_block(data, reinterpret_cast<void*>(offset), length);
  return true;
}

void PwmPressureIo::begin() {
  analogWriteResolution(Drv8838Outputs::kPwmBits);
  analogWriteFrequency(setpoint_pin_, pwm_hz_);
  analogWrite(setpoint_pin_, 0);
  analogReadResolution(12);
  analogReadAveraging(4);
}

}  // namespace teensy_hal
}  // namespace panovine
