// i.MX RT1062 (Teensy 4.0) registers the firmware touches directly: the reset cause (SRC_SRSR) and the
// RTWDOG (WDOG3) hardware watchdog with its clock gate. Every address and bit below is from the i.MX RT1060
// Processor Reference Manual (IMXRT1060RM, rev. 3), in its CCM, SRC and RTWDOG chapters.
// tests/test_firmware_registers.py checks each one against that manual's bit positions and, given a
// Teensy core checkout (TEENSY_CORE_DIR), against the core's imxrt.h.
// No Arduino.h: this file cross-compiles on its own.
#pragma once

#include <stdint.h>

#include "panovine_protocol.h"

namespace panovine {
namespace teensy4 {

// ---- register addresses ----
constexpr uintptr_t kSrcSrsr = 0x400F8008u;     // SRC base 0x400F_8000 + 0x08: SRC Reset Status Register
constexpr uintptr_t kSrcGpr5 = 0x400F8030u;     // SRC base + 0x30: General Purpose Register 5
constexpr uintptr_t kCcmCcgr5 = 0x400FC07Cu;    // CCM base 0x400F_C000 + 0x7C: CCM Clock Gating Register 5
constexpr uintptr_t kWdog3Cs = 0x400BC000u;     // RTWDOG (WDOG3) base 0x400B_C000 + 0x0: Control and Status
constexpr uintptr_t kWdog3Cnt = 0x400BC004u;    // + 0x4: Counter (unlock and refresh keys are written here)
constexpr uintptr_t kWdog3Toval = 0x400BC008u;  // + 0x8: Timeout Value
constexpr uintptr_t kWdog3Win = 0x400BC00Cu;    // + 0xC: Window

// ---- CCM_CCGR5 ----
// CG2 (bits 5:4) gates the WDOG3 (RTWDOG) clock; 0b11: on in run and wait modes. (CG10, bits 21:20, is SAI2.)
constexpr uint32_t kCcgr5Wdog3 = 3u << 4;

// ---- RTWDOG CS fields ----
constexpr uint32_t kCsUpdate = 1u << 5;   // UPDATE: the configuration may be changed again after unlocking
constexpr uint32_t kCsEn = 1u << 7;       // EN: watchdog enabled
constexpr uint32_t kCsClkLpo = 1u << 8;   // CLK (bits 9:8) = 0b01: the 32 kHz low-power oscillator (LPO_CLK)
constexpr uint32_t kCsRcs = 1u << 10;     // RCS: the new configuration has taken effect
constexpr uint32_t kCsUlk = 1u << 11;     // ULK: unlocked
constexpr uint32_t kCsCmd32En = 1u << 13; // CMD32EN: unlock and refresh are single 32-bit writes
constexpr uint32_t kCsFlg = 1u << 14;     // FLG: interrupt flag, write 1 to clear
constexpr uint32_t kUnlockKey = 0xD928C520u;
constexpr uint32_t kRefreshKey = 0xB480A602u;
constexpr uint32_t kLpoHz = 32000;
constexpr uint32_t kMaxWatchdogMs = 0xFFFFu / (kLpoHz / 1000u);  // TOVAL is 16 bits: 2047 ms without prescaler

// ---- SRC_SRSR bits (write 1 to clear) ----
constexpr uint32_t kSrsrIppResetB = 1u << 0;         // reset pin: power-up, and the program button via the bootloader chip
constexpr uint32_t kSrsrLockupSysresetreq = 1u << 1; // CPU lockup or software SYSRESETREQ
constexpr uint32_t kSrsrCsuResetB = 1u << 2;         // security monitor
constexpr uint32_t kSrsrIppUserResetB = 1u << 3;     // ON/OFF button
constexpr uint32_t kSrsrWdogRstB = 1u << 4;          // WDOG1 or WDOG2
constexpr uint32_t kSrsrJtagRstB = 1u << 5;
constexpr uint32_t kSrsrJtagSwRst = 1u << 6;
constexpr uint32_t kSrsrWdog3RstB = 1u << 7;         // RTWDOG, the watchdog this firmware uses
constexpr uint32_t kSrsrTempsenseRstB = 1u << 8;
// The Teensy core's fault handler writes this to SRC_GPR5 before it reboots the MCU (not a manual value).
constexpr uint32_t kGpr5FaultReboot = 0x0BAD00F1u;

// Why the MCU started, from SRC_SRSR and SRC_GPR5 (pure: unit-testable). The most telling bit wins.
proto::ResetCause decode_reset_cause(uint32_t srsr, uint32_t gpr5);

// Reads the cause, then clears SRC_SRSR and SRC_GPR5 so the next boot reports only what happened next.
proto::ResetCause read_and_clear_reset_cause();

// What watchdog_start() writes (pure: unit-testable).
struct WatchdogSetup {
  uint32_t toval;  // LPO ticks, 1..0xFFFF
  uint32_t cs;
};
WatchdogSetup watchdog_setup(uint32_t timeout_ms);

// RTWDOG on its 32 kHz low-power clock: resets the MCU unless refreshed within timeout_ms (1..2047).
// Called again, it reconfigures the running watchdog (CS[UPDATE] stays set) and restarts its count.
void watchdog_start(uint32_t timeout_ms);
void watchdog_refresh();

}  // namespace teensy4
}  // namespace panovine
