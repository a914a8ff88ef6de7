// The node HAL over the Teensyduino core (Arduino.h, Wire, EEPROM emulation). Shared by both mains.
// Every core call here was checked against PaulStoffregen/cores teensy4/ at Teensyduino 1.62 (core_pins.h,
// HardwareSerial.h, usb_serial.h, avr_functions.h, avr/eeprom.h) and PaulStoffregen/Wire (WireIMXRT.h);
// tests/test_firmware_core.py compiles it against such a checkout (TEENSY_CORE_DIR).
//
// Its namespace is teensy_hal, not teensy: the core declares a global `namespace teensy` (inplace_function.h,
// included by Arduino.h), so `teensy::` would be ambiguous wherever `panovine` is a using-directive.
#pragma once

#include <Arduino.h>
#include <Wire.h>

#include "encoder.h"
#include "hal.h"
#include "teensy4_registers.h"

namespace panovine {
namespace teensy_hal {

class MicrosClock final : public node::Clock {
 public:
  uint32_t micros() override { return ::micros(); }
};

// A hardware UART on an RS-485 transceiver. de_pin >= 0: the UART itself drives DE while it sends
// (transmitterEnable), as a local must; de_pin < 0: DE is wired or held high elsewhere (the lead).
// Serial1..8 are HardwareSerialIMXRT since Teensyduino 1.59; HardwareSerial is now an abstract base without
// addMemoryFor*() and transmitterEnable().
class UartLink final : public node::ByteLink {
 public:
  UartLink(HardwareSerialIMXRT& port, int de_pin, uint8_t* rx_memory, size_t rx_size, uint8_t* tx_memory, size_t tx_size);
  void begin(uint32_t baud);
  size_t available() override { return static_cast<size_t>(port_.available()); }
  int read() override { return port_.read(); }
  size_t write_space() override { return static_cast<size_t>(port_.availableForWrite()); }
  size_t write(const uint8_t* data, size_t length) override { return port_.write(data, length); }
  void set_baud(uint32_t baud) override;

 private:
  HardwareSerialIMXRT& port_;
  int de_pin_;
  uint8_t* rx_memory_;
  size_t rx_size_;
  uint8_t* tx_memory_;
  size_t tx_size_;
};

// The USB serial to the host (baud is meaningless on USB).
class UsbLink final : public node::ByteLink {
 public:
  size_t available() override { return static_cast<size_t>(Serial.available()); }
  int read() override { return Serial.read(); }
  size_t write_space() override { return static_cast<size_t>(Serial.availableForWrite()); }
  size_t write(const uint8_t* data, size_t length) override { return Serial.write(data, length); }
  void set_baud(uint32_t) override {}
};

struct Drv8838Pins {
  uint8_t phase;   // PH: direction
  uint8_t enable;  // EN: PWM
  uint8_t sleep;   // nSLEEP: low = coast
};

class Drv8838Outputs final : public node::MotorOutputs {
 public:
  static constexpr uint32_t kPwmBits = 12;  // analogWrite 0..4096 (4096 = always high)

  Drv8838Outputs(const Drv8838Pins (&pins)[2], float pwm_hz) : pins_{pins[0], pins[1]}, pwm_hz_(pwm_hz) {}
  void begin();
  void apply(uint8_t channel, const node::MotorDrive& drive) override;

 private:
  Drv8838Pins pins_[2];
  float pwm_hz_;
};

class AnalogEncoders final : public node::AnalogInputs {
 public:
  explicit AnalogEncoders(const uint8_t (&pins)[2]) : pins_{pins[0], pins[1]} {}
  void begin();
  uint16_t read_encoder(uint8_t channel) override { return static_cast<uint16_t>(analogRead(pins_[channel])); }

 private:
  uint8_t pins_[2];
};

class WireI2c final : public node::I2cBus {
 public:
  explicit WireI2c(TwoWire& wire) : wire_(wire) {}
  void begin(uint32_t clock_hz);
  bool write(uint8_t address, const uint8_t* data, size_t length) override;
  bool read(uint8_t address, uint8_t reg, uint8_t* out, size_t length) override;

 private:
  TwoWire& wire_;
};

class EepromStorage final : public node::ConfigStorage {
 public:
  bool read(size_t offset, uint8_t* out, size_t length) override;
  bool write(size_t offset, const uint8_t* data, size_t length) override;
};

class RtWatchdog final : public node::Watchdog {
 public:
  void kick() override { teensy4::watchdog_refresh(); }
  void set_timeout_ms(uint32_t ms) override { teensy4::watchdog_start(ms); }
};

// The pressure regulator: PWM into an RC filter and amplifier (setpoint), ADC through a divider (monitor).
class PwmPressureIo final : public node::PressureIo {
 public:
  PwmPressureIo(uint8_t setpoint_pin, uint8_t feedback_pin, float pwm_hz)
      : setpoint_pin_(setpoint_pin), feedback_pin_(feedback_pin), pwm_hz_(pwm_hz) {}
  void begin();
  void write_setpoint_counts(uint16_t counts) override { analogWrite(setpoint_pin_, counts); }
  uint16_t read_feedback_counts() override { return static_cast<uint16_t>(analogRead(feedback_pin_)); }

 private:
  uint8_t setpoint_pin_;
  uint8_t feedback_pin_;
  float pwm_hz_;
};

}  // namespace teensy_hal
}  // namespace panovine
