// Wiring of the lead's Teensy 4.0 (the table in firmware/README.md lists the same pins).
#pragma once

#include <stdint.h>

namespace panovine {
namespace lead_pins {

// RS-485 full-duplex transceiver on Serial1: TX1 (pin 1) onto the forward pair with DE on pin 2 held high
// (the lead is its only driver), RX1 (pin 0) from the shared return pair (RE tied low).
constexpr uint8_t kRs485De = 2;

// Pressure regulator (Proportion-Air QB3 or similar, 0-10 V command and monitor): PWM on pin 22 into an RC
// filter and a x3.03 amplifier; the monitor through a 10 V -> 3.3 V divider into A9 (pin 23).
constexpr uint8_t kPressureSetpoint = 22;
constexpr uint8_t kPressureFeedback = 23;
constexpr float kPressurePwmHz = 36621.09f;  // the ideal 12-bit PWM rate at the default CPU clock

constexpr uint32_t kWatchdogMs = 500;

}  // namespace lead_pins
}  // namespace panovine
