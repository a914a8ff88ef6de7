#include "teensy4_registers.h"

namespace panovine {
namespace teensy4 {

namespace {

volatile uint32_t& reg(uintptr_t address) { return *reinterpret_cast<volatile uint32_t*>(address); }

// The unlock-and-configure sequence must finish within 128 bus clocks: no interrupt in between.
inline void interrupts_off() {
#if defined(__arm__)
  __asm__ volatile("cpsid i" ::: "memory");
#endif
}
inline void interrupts_on() {
#if defined(__arm__)
  __asm__ volatile("cpsie i" ::: "memory");
#endif
}

}  // namespace

proto::ResetCause decode_reset_cause(uint32_t srsr, uint32_t gpr5) {
  using proto::ResetCause;
  if (srsr & (kSrsrWdog3RstB | kSrsrWdogRstB)) return ResetCause::kWatchdog;
  if (srsr & kSrsrTempsenseRstB) return ResetCause::kTemperature;
  if (srsr & kSrsrLockupSysresetreq) return gpr5 == kGpr5FaultReboot ? ResetCause::kLockup : ResetCause::kSoftware;
  if (srsr & (kSrsrJtagRstB | kSrsrJtagSwRst)) return ResetCause::kJtag;
  if (srsr & kSrsrIppUserResetB) return ResetCause::kExternalPin;
  if (srsr & kSrsrIppResetB) return ResetCause::kPowerOn;
  return ResetCause::kUnknown;
}

proto::ResetCause read_and_clear_reset_cause() {
  const uint32_t srsr = reg(kSrcSrsr);
  const uint32_t gpr5 = reg(kSrcGpr5);
  reg(kSrcSrsr) = srsr;  // write-1-to-clear every bit that was set
  reg(kSrcGpr5) = 0;
  return decode_reset_cause(srsr, gpr5);
}

WatchdogSetup watchdog_setup(uint32_t timeout_ms) {
  uint32_t ticks = (timeout_ms > kMaxWatchdogMs ? kMaxWatchdogMs : timeout_ms) * (kLpoHz / 1000u);
  if (ticks < 1) ticks = 1;
  return WatchdogSetup{ticks, kCsCmd32En | kCsUpdate | kCsClkLpo | kCsFlg | kCsEn};
}

void watchdog_start(uint32_t timeout_ms) {
  const WatchdogSetup setup = watchdog_setup(timeout_ms);
  reg(kCcmCcgr5) |= kCcgr5Wdog3;
  interrupts_off();
  reg(kWdog3Cnt) = kUnlockKey;
  for (int spin = 0; spin < 1000 && !(reg(kWdog3Cs) & kCsUlk); ++spin) {
  }
  reg(kWdog3Win) = 0;
  reg(kWdog3Toval) = setup.toval;
  reg(kWdog3Cs) = setup.cs;
  interrupts_on();
  for (int spin = 0; spin < 100000 && !(reg(kWdog3Cs) & kCsRcs); ++spin) {
  }
}

void watchdog_refresh() { reg(kWdog3Cnt) = kRefreshKey; }

}  // namespace teensy4
}  // namespace panovine
