#include "teensy4_registers.h"

namespace panovine {
namespace teensy4 {

namespace {

// Register addresses (i.MX RT1060 RM: SRC at 0x400F8000, RTWDOG/WDOG3 at 0x400BC000, CCM at 0x400FC000).
constexpr uintptr_t kSrcSrsr = 0x400F8008u;
constexpr uintptr_t kSrcGpr5 = 0x400F8030u;
constexpr uintptr_t kCcmCcgr5 = 0x400FC07Cu;
constexpr uintptr_t kWdog3Cs = 0x400BC000u;
constexpr uintptr_t kWdog3Cnt = 0x400BC004u;
constexpr uintptr_t kWdog3Toval = 0x400BC008u;
constexpr uintptr_t kWdog3Win = 0x400BC00Cu;

constexpr uint32_t kCcgr5Wdog3 = 3u << 20;  // clock gate CG10: on in run and wait modes
constexpr uint32_t kCsUpdate = 1u << 5;
constexpr uint32_t kCsEn = 1u << 7;
constexpr uint32_t kCsClkLpo = 1u << 8;  // CLK = 01: the 32 kHz low-power oscillator
constexpr uint32_t kCsRcs = 1u << 10;
constexpr uint32_t kCsUlk = 1u << 11;
constexpr uint32_t kCsCmd32En = 1u << 13;
constexpr uint32_t kCsFlg = 1u << 14;
constexpr uint32_t kUnlockKey = 0xD928C520u;
constexpr uint32_t kRefreshKey = 0xB480A602u;
constexpr uint32_t kLpoHz = 32000;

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

void watchdog_start(uint32_t timeout_ms) {
  uint32_t ticks = timeout_ms * (kLpoHz / 1000u);
  if (ticks < 1) ticks = 1;
  if (ticks > 0xFFFF) ticks = 0xFFFF;
  reg(kCcmCcgr5) |= kCcgr5Wdog3;
  interrupts_off();
  reg(kWdog3Cnt) = kUnlockKey;
  for (int spin = 0; spin < 1000 && !(reg(kWdog3Cs) & kCsUlk); ++spin) {
  }
  reg(kWdog3Win) = 0;
  reg(kWdog3Toval) = ticks;
  reg(kWdog3Cs) = kCsCmd32En | kCsUpdate | kCsClkLpo | kCsFlg | kCsEn;
  interrupts_on();
  for (int spin = 0; spin < 100000 && !(reg(kWdog3Cs) & kCsRcs); ++spin) {
  }
}

void watchdog_refresh() { reg(kWdog3Cnt) = kRefreshKey; }

}  // namespace teensy4
}  // namespace panovine
