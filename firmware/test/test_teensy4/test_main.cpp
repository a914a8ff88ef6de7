// Reset cause from the i.MX RT1062 SRC_SRSR bits (and the Teensy core's fault-reboot mark in SRC_GPR5).
#include "teensy4_registers.h"
#include "unit_check.h"

using namespace panovine::teensy4;
using panovine::proto::ResetCause;

TEST(power_on_and_program_button_read_as_power_on) {
  CHECK(decode_reset_cause(kSrsrIppResetB, 0) == ResetCause::kPowerOn);
}

TEST(rtwdog_and_wdog1_are_watchdog) {
  CHECK(decode_reset_cause(kSrsrWdog3RstB, 0) == ResetCause::kWatchdog);
  CHECK(decode_reset_cause(kSrsrWdogRstB, 0) == ResetCause::kWatchdog);
}

TEST(watchdog_wins_over_the_reset_pin_bit) {
  CHECK(decode_reset_cause(kSrsrWdog3RstB | kSrsrIppResetB, 0) == ResetCause::kWatchdog);
}

TEST(sysresetreq_is_software_unless_the_fault_handler_marked_it) {
  CHECK(decode_reset_cause(kSrsrLockupSysresetreq, 0) == ResetCause::kSoftware);
  CHECK(decode_reset_cause(kSrsrLockupSysresetreq, kGpr5FaultReboot) == ResetCause::kLockup);
}

TEST(other_causes) {
  CHECK(decode_reset_cause(kSrsrTempsenseRstB, 0) == ResetCause::kTemperature);
  CHECK(decode_reset_cause(kSrsrJtagSwRst, 0) == ResetCause::kJtag);
  CHECK(decode_reset_cause(kSrsrJtagRstB, 0) == ResetCause::kJtag);
  CHECK(decode_reset_cause(kSrsrIppUserResetB, 0) == ResetCause::kExternalPin);
  CHECK(decode_reset_cause(0, 0) == ResetCause::kUnknown);
  CHECK(decode_reset_cause(kSrsrCsuResetB, 0) == ResetCause::kUnknown);
}

TEST(watchdog_runs_on_the_lpo_clock_enabled_and_reconfigurable) {
  const WatchdogSetup w = watchdog_setup(500);
  CHECK_EQ(w.toval, 500u * 32u);  // 32 LPO ticks per ms
  CHECK(w.cs & kCsEn);
  CHECK(w.cs & kCsUpdate);  // so a flash write can lengthen it and restore it
  CHECK(w.cs & kCsCmd32En);  // the 32-bit unlock and refresh keys
  CHECK_EQ(w.cs & (3u << 8), kCsClkLpo);
}

TEST(watchdog_timeout_is_clamped_to_what_toval_holds) {
  CHECK_EQ(watchdog_setup(0).toval, 1u);
  CHECK_EQ(watchdog_setup(kMaxWatchdogMs).toval, kMaxWatchdogMs * 32u);
  CHECK_EQ(watchdog_setup(60000).toval, kMaxWatchdogMs * 32u);
  CHECK(watchdog_setup(60000).toval <= 0xFFFFu);
}

int main() { return unit::run_all(); }
