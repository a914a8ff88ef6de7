// i.MX RT1062 (Teensy 4.0) registers the firmware touches directly: the reset cause (SRC_SRSR) and the
// RTWDOG (WDOG3) hardware watchdog. Addresses and bits from the i.MX RT1060 reference manual, checked
// against the Teensy core (imxrt.h names SRC_SRSR_*, WDOG3_*, and CrashReport.cpp's use of SRC_GPR5).
// No Arduino.h: this file cross-compiles on its own.
#pragma once

#include <stdint.h>

#include "panovine_protocol.h"

namespace panovine {
namespace teensy4 {

// SRC_SRSR bits (write 1 to clear).
constexpr uint32_t kSrsrIppResetB = 1u << 0;         // reset pin: power-up, and the program button via the bootloader chip
constexpr uint32_t kSrsrLockupSysresetreq = 1u << 1; // CPU lockup or software SYSRESETREQ
constexpr uint32_t kSrsrCsuResetB = 1u << 2;         // security monitor
constexpr uint32_t kSrsrIppUserResetB = 1u << 3;     // ON/OFF button
constexpr uint32_t kSrsrWdogRstB = 1u << 4;          // WDOG1 or WDOG2
constexpr uint32_t kSrsrJtagRstB = 1u << 5;
constexpr uint32_t kSrsrJtagSwRst = 1u << 6;
constexpr uint32_t kSrsrWdog3RstB = 1u << 7;         // RTWDOG, the watchdog this firmware uses
constexpr uint32_t kSrsrTempsenseRstB = 1u << 8;
// The Teensy core's fault handler writes this to SRC_GPR5 before it reboots the MCU.
constexpr uint32_t kGpr5FaultReboot = 0x0BAD00F1u;

// Why the MCU started, from SRC_SRSR and SRC_GPR5 (pure: unit-testable). The most telling bit wins.
proto::ResetCause decode_reset_cause(uint32_t srsr, uint32_t gpr5);

// Reads the cause, then clears SRC_SRSR and SRC_GPR5 so the next boot reports only what happened next.
proto::ResetCause read_and_clear_reset_cause();

// RTWDOG on its 32 kHz low-power clock: resets the MCU unless refreshed within timeout_ms (1..2000).
void watchdog_start(uint32_t timeout_ms);
void watchdog_refresh();

}  // namespace teensy4
}  // namespace panovine
