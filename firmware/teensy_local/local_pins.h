// Wiring of a local unit's Teensy 4.0 (the table in firmware/README.md lists the same pins).
#pragma once

#include <stdint.h>

#include "encoder.h"

namespace panovine {
namespace local_pins {

// RS-485 full-duplex transceiver (e.g. THVD1451 / MAX3491) on Serial1: RX1 (pin 0) from the forward pair
// (RE tied low), TX1 (pin 1) onto the return pair, DE on pin 2 driven by the UART only while this node sends.
// DE has a pull-down and is driven low from the core's startup_middle_hook: a unit in reset or booting never
// drives the shared return pair.
constexpr uint8_t kRs485De = 2;

// Two DRV8838 (PH/EN mode). EN pins 6 and 9 are both FlexPWM2 submodule 2: one 20 kHz setting serves both.
constexpr uint8_t kMotor0Sleep = 4;
constexpr uint8_t kMotor0Phase = 5;
constexpr uint8_t kMotor0Enable = 6;
constexpr uint8_t kMotor1Sleep = 7;
constexpr uint8_t kMotor1Phase = 8;
constexpr uint8_t kMotor1Enable = 9;
constexpr float kMotorPwmHz = 20000.0f;

// Analog magnetic encoders (0..3.3 V over one turn): A0 and A1.
constexpr uint8_t kEncoder0 = 14;
constexpr uint8_t kEncoder1 = 15;
constexpr node::EncoderSpec kEncoderSpec{0, 4095, 0};  // full-range analog output; set margins for 10-90 % parts

// BNO055 on Wire (SDA0 pin 18, SCL0 pin 19; ADR low: 0x28).
constexpr uint32_t kI2cHz = 400000;

// Run-time watchdog. A config write to flash lengthens it to node::kStorageWatchdogMs meanwhile (a sector
// erase can block for longer than this).
constexpr uint32_t kWatchdogMs = 500;

}  // namespace local_pins
}  // namespace panovine
