// Bno055 driver: init sequence, one transaction per poll, quaternion reads, fault and recovery.
#include "bno055.h"
#include "fakes.h"
#include "unit_check.h"

using panovine::node::Bno055;

namespace {
// Polls whenever the driver is due, letting time run; returns the number of polls that used the bus.
int run_for(Bno055& imu, fakes::Clock& clock, uint32_t duration_us) {
  const uint32_t end = clock.now + duration_us;
  int used = 0;
  while (static_cast<int32_t>(clock.now - end) < 0) {
    if (imu.poll(clock.now)) ++used;
    clock.now += 100;
  }
  return used;
}
}  // namespace

TEST(configures_fusion_mode_then_reads_quaternion) {
  fakes::Clock clock;
  fakes::Imu bus(clock);
  bus.set_quaternion(8192, 8192, 8192, 8192);  // |q| = 1 in Q14
  Bno055 imu(bus, Bno055::kDefaultAddress, Bno055::FusionMode::kImu);
  imu.start(clock.now);
  CHECK(imu.fault());
  run_for(imu, clock, 50000);
  CHECK(!imu.fault());
  CHECK_EQ(imu.quaternion()[0], 8192);
  CHECK_EQ(imu.quaternion()[3], 8192);
  // Writes in order: CONFIG mode, normal power, page 0, then the fusion mode.
  CHECK(bus.writes.size() >= 4);
  CHECK_EQ(bus.writes[0][0], Bno055::kRegOprMode);
  CHECK_EQ(bus.writes[0][1], Bno055::kModeConfig);
  CHECK_EQ(bus.writes[1][0], Bno055::kRegPwrMode);
  CHECK_EQ(bus.writes[2][0], Bno055::kRegPageId);
  CHECK_EQ(bus.writes[3][0], Bno055::kRegOprMode);
  CHECK_EQ(bus.writes[3][1], static_cast<uint8_t>(Bno055::FusionMode::kImu));
}

TEST(each_poll_is_at_most_one_transaction) {
  fakes::Clock clock;
  fakes::Imu bus(clock);
  bus.set_quaternion(16384, 0, 0, 0);
  Bno055 imu(bus);
  imu.start(clock.now);
  for (int i = 0; i < 2000; ++i) {
    const int before = bus.transactions;
    imu.poll(clock.now);
    CHECK(bus.transactions - before <= 1);
    clock.now += 100;
  }
}

TEST(reads_at_the_fusion_rate) {
  fakes::Clock clock;
  fakes::Imu bus(clock);
  bus.set_quaternion(16384, 0, 0, 0);
  Bno055 imu(bus);
  imu.start(clock.now);
  run_for(imu, clock, 100000);
  const int reads = run_for(imu, clock, 1000000);
  CHECK_NEAR(reads, 1000000 / Bno055::kReadPeriodUs, 2);
}

TEST(zero_quaternion_before_first_fusion_estimate_is_not_used) {
  fakes::Clock clock;
  fakes::Imu bus(clock);  // registers all zero
  Bno055 imu(bus);
  imu.start(clock.now);
  run_for(imu, clock, 100000);
  CHECK(imu.fault());
  CHECK_EQ(imu.quaternion()[0], 16384);  // still the identity it started with
}

TEST(stops_answering_sets_fault_and_keeps_last_good) {
  fakes::Clock clock;
  fakes::Imu bus(clock);
  bus.set_quaternion(0, 16384, 0, 0);
  Bno055 imu(bus);
  imu.start(clock.now);
  run_for(imu, clock, 60000);
  CHECK(!imu.fault());
  bus.present = false;
  run_for(imu, clock, 10000 * Bno055::kFailuresBeforeFault + 10000);
  CHECK(imu.fault());
  CHECK_EQ(imu.quaternion()[1], 16384);
  // While absent it is probed only at the retry period, not hammered.
  const int polls = run_for(imu, clock, 1000000);
  CHECK_NEAR(polls, 1000000 / Bno055::kRetryPeriodUs, 1);
  bus.present = true;
  bus.set_quaternion(0, 0, 16384, 0);
  run_for(imu, clock, 200000);
  CHECK(!imu.fault());
  CHECK_EQ(imu.quaternion()[2], 16384);
}

TEST(wrong_chip_id_is_not_configured) {
  fakes::Clock clock;
  fakes::Imu bus(clock);
  Bno055 imu(bus, 0x29);  // nothing answers at 0x29 in the fake
  imu.start(clock.now);
  run_for(imu, clock, 300000);
  CHECK(imu.fault());
  CHECK(bus.writes.empty());
}

int main() { return unit::run_all(); }
