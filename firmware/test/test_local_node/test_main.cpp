// LocalNode: token discipline, reports, safety timeouts, config storage, stale grants, IMU scheduling.
#include <optional>

#include "bus_timing.h"
#include "fakes.h"
#include "local_node.h"
#include "unit_check.h"

using namespace panovine;
using node::LocalNode;
using proto::NodeStatus;

namespace {

struct Rig {
  fakes::Clock clock;
  fakes::Link bus;
  fakes::Motors motors;
  fakes::Analog analog;
  fakes::Imu imu{clock};
  fakes::Storage storage;
  fakes::Watchdog watchdog;
  std::optional<LocalNode> node;
  uint8_t lead_sequence = 0;

  explicit Rig(uint8_t address = 3) {
    imu.set_quaternion(16384, 0, 0, 0);
    boot(address);
  }
  void boot(uint8_t address) {
    node::LocalSettings settings;
    settings.default_address = address;
    node.emplace(node::LocalHal{clock, bus, motors, analog, imu, storage, watchdog}, settings,
                 proto::ResetCause::kPowerOn);
    node->begin();
  }
  void run(uint32_t duration_us, uint32_t step_us = 10) {
    const uint32_t end = clock.now + duration_us;
    while (static_cast<int32_t>(clock.now - end) < 0) {
      clock.now += step_us;
      node->poll();
    }
  }
  template <class M>
  void from_lead(const M& msg, uint8_t destination) {
    bus.receive(msg, proto::address::kLead, destination, lead_sequence++);
  }
  proto::NodeCommand command(proto::MotorMode mode, int16_t duty, uint16_t pulse_ms) {
    proto::NodeCommand c;
    for (auto& m : c.motors.motor) {
      m.mode = mode;
      m.duty = duty;
      m.pulse_ms = pulse_ms;
      m.max_duty = 10000;
    }
    return c;
  }
  // Grants a token like the lead: retried when the node dropped it (it had just blocked on the IMU).
  bool report(proto::NodeReport& r) {
    for (int attempt = 0; attempt < 3; ++attempt) {
      from_lead(proto::Token{}, node->address());
      run(20);
      for (const auto& f : bus.take())
        if (f.as(r)) return true;
    }
    return false;
  }
};

}  // namespace

TEST(answers_only_grants_addressed_to_it) {
  Rig rig(3);
  rig.run(1000);
  rig.from_lead(proto::Token{}, 4);
  rig.from_lead(proto::Token{}, proto::address::kBroadcast);
  rig.from_lead(proto::Ping{}, 5);
  rig.run(100);
  CHECK(rig.bus.take().empty());
  rig.from_lead(proto::Token{}, 3);
  rig.run(100);
  auto sent = rig.bus.take();
  CHECK_EQ(sent.size(), 1u);
  proto::NodeReport r;
  CHECK(sent[0].as(r));
  CHECK_EQ(sent[0].header.source, 3);
  CHECK_EQ(sent[0].header.destination, proto::address::kLead);
  rig.from_lead(proto::Ping{}, 3);
  rig.run(100);
  sent = rig.bus.take();
  CHECK_EQ(sent.size(), 1u);
  proto::Pong p;
  CHECK(sent[0].as(p));
  CHECK_EQ(p.schema_hash, proto::kSchemaHash);
  CHECK_EQ(p.config.address, 3);
  CHECK(p.reset_cause == proto::ResetCause::kPowerOn);
}

TEST(report_carries_encoders_command_sequence_and_counters) {
  Rig rig;
  rig.analog.raw[0] = 1234;
  rig.analog.raw[1] = 4000;
  rig.boot(3);
  rig.run(20000);
  rig.lead_sequence = 41;
  rig.from_lead(rig.command(proto::MotorMode::kBrake, 0, 0), 3);
  proto::NodeReport r;
  CHECK(rig.report(r));
  CHECK_EQ(r.command_sequence, 41);
  CHECK_EQ(r.encoder_raw[0], 1234);
  CHECK_EQ(r.encoder_ticks[0], 1234);
  CHECK_EQ(r.encoder_ticks[1], 4000);
  CHECK_EQ(r.counters.rx_ok, 2);  // the command and the token
  CHECK_EQ(r.imu_quat[0], 16384);
  CHECK(r.status & NodeStatus::kBooted);
  CHECK(r.status & NodeStatus::kDefaultAddress);
  CHECK(proto::valid(r));
}

TEST(pulse_command_drives_motors) {
  Rig rig;
  rig.from_lead(rig.command(proto::MotorMode::kPwmPulse, -2500, 100), 3);
  rig.run(1000);
  CHECK(!rig.motors.out[0].asleep);
  CHECK(rig.motors.out[0].reverse);
  CHECK_EQ(rig.motors.out[1].duty, 2500);
  rig.run(100000);
  CHECK_EQ(rig.motors.out[1].duty, 0);
}

TEST(command_timeout_stops_both_motors) {
  Rig rig;
  rig.from_lead(rig.command(proto::MotorMode::kPwmPulse, 5000, 60000), 3);
  rig.run(199000);
  CHECK_EQ(rig.motors.out[0].duty, 5000);
  rig.run(2000);
  CHECK_EQ(rig.motors.out[0].duty, 0);
  CHECK_EQ(rig.motors.out[1].duty, 0);
  CHECK(!rig.motors.out[0].asleep);  // braked, not coasting
  proto::NodeReport r;
  CHECK(rig.report(r));
  CHECK(r.status & NodeStatus::kCommandTimeout);
  CHECK_EQ(r.counters.command_timeouts, 1);
  rig.from_lead(rig.command(proto::MotorMode::kPwmPulse, 5000, 60000), 3);  // a new command clears it
  rig.run(1000);
  CHECK_EQ(rig.motors.out[0].duty, 5000);
  CHECK(rig.report(r));
  CHECK(!(r.status & NodeStatus::kCommandTimeout));
}

TEST(lead_estop_or_host_timeout_holds_motors_stopped) {
  for (uint16_t flag : {proto::LeadStatus::kEstop, proto::LeadStatus::kHostTimeout}) {
    Rig rig;
    proto::NodeCommand c = rig.command(proto::MotorMode::kPwmPulse, 5000, 60000);
    c.lead_status = flag;
    rig.from_lead(c, 3);
    rig.run(1000);
    CHECK_EQ(rig.motors.out[0].duty, 0);
    proto::NodeReport r;
    CHECK(rig.report(r));
    CHECK(r.status & NodeStatus::kEstop);
  }
}

TEST(invalid_command_is_ignored_and_counted) {
  Rig rig;
  proto::NodeCommand c = rig.command(proto::MotorMode::kPwmPulse, 5000, 60000);
  c.motors.motor[0].duty = 20000;  // out of range
  rig.from_lead(c, 3);
  rig.run(1000);
  CHECK(rig.motors.out[0].asleep);  // still the fresh coasting state
  proto::NodeReport r;
  CHECK(rig.report(r));
  CHECK_EQ(r.counters.framing_errors, 1);
}

TEST(node_config_moves_the_address_and_persists) {
  Rig rig(3);
  proto::NodeConfig msg;
  msg.config = node::default_node_config(5);
  msg.config.stall_timeout_ms = 1234;
  rig.from_lead(msg, 3);
  rig.run(1000);
  CHECK_EQ(rig.node->address(), 5);  // applied at once
  CHECK_EQ(rig.storage.writes, 0);   // the flash write waits for the confirming reply
  rig.from_lead(proto::Token{}, 3);
  rig.run(100);
  CHECK(rig.bus.take().empty());
  rig.from_lead(proto::Ping{}, 5);
  rig.run(100);
  proto::Pong pong;
  auto sent = rig.bus.take();
  CHECK_EQ(sent.size(), 1u);
  CHECK(sent[0].as(pong));
  CHECK_EQ(pong.config.stall_timeout_ms, 1234);
  CHECK_EQ(rig.storage.writes, static_cast<int>(node::ConfigStore::kRecordSize));  // one byte per write
  proto::NodeReport r;
  CHECK(rig.report(r));
  CHECK(!(r.status & NodeStatus::kDefaultAddress));
  rig.boot(3);  // a reset with the build-flag default 3: the stored address wins
  CHECK_EQ(rig.node->address(), 5);
  CHECK_EQ(rig.node->config().stall_timeout_ms, 1234);
}

TEST(flash_write_brakes_the_motors_and_lengthens_the_watchdog_meanwhile) {
  Rig rig(3);
  rig.from_lead(rig.command(proto::MotorMode::kPwmPulse, 6000, 5000), 3);
  rig.run(1000);
  CHECK(!rig.motors.out[0].asleep && rig.motors.out[0].duty == 6000);
  proto::NodeConfig msg;
  msg.config = node::default_node_config(3);
  msg.config.stall_timeout_ms = 4321;
  rig.from_lead(msg, 3);
  rig.from_lead(proto::Ping{}, 3);
  rig.run(200);
  CHECK_EQ(rig.storage.writes, static_cast<int>(node::ConfigStore::kRecordSize));
  // 2000 ms for the write (a byte may wait for a sector erase), then the board's normal timeout again.
  CHECK_EQ(rig.watchdog.timeouts_ms.size(), 2u);
  CHECK_EQ(rig.watchdog.timeouts_ms.at(0), node::kStorageWatchdogMs);
  CHECK_EQ(rig.watchdog.timeouts_ms.at(1), node::LocalSettings{}.watchdog_ms);
  for (const auto& out : rig.motors.out) CHECK(!out.asleep && out.duty == 0);  // braked, not left driving blind
}

TEST(broadcast_estop_stops_both_motors_at_once_and_latches_until_the_lead_clears_it) {
  Rig rig(3);
  proto::NodeCommand run = rig.command(proto::MotorMode::kPwmPulse, 6000, 5000);
  rig.from_lead(run, 3);
  rig.run(1000);
  CHECK_EQ(rig.motors.out[1].duty, 6000);
  rig.from_lead(proto::NodeEstop{}, proto::address::kBroadcast);
  rig.node->poll();  // the very next poll, not the next control step
  for (const auto& out : rig.motors.out) CHECK(!out.asleep && out.duty == 0);
  proto::NodeReport r;
  CHECK(rig.report(r));
  CHECK(r.status & NodeStatus::kEstop);
  // Still latched while the lead's commands say estop, whatever they ask the motors to do.
  proto::NodeCommand stopped = run;
  stopped.lead_status = proto::LeadStatus::kEstop;
  rig.from_lead(stopped, 3);
  rig.run(2000);
  CHECK_EQ(rig.motors.out[0].duty, 0);
  CHECK(rig.report(r));
  CHECK(r.status & NodeStatus::kEstop);
  // The lead cleared it: its next command moves the motors again.
  rig.from_lead(run, 3);
  rig.run(1000);
  CHECK_EQ(rig.motors.out[0].duty, 6000);
  CHECK(rig.report(r));
  CHECK(!(r.status & NodeStatus::kEstop));
}

TEST(a_node_estop_addressed_to_another_node_is_ignored) {
  Rig rig(3);
  rig.from_lead(rig.command(proto::MotorMode::kPwmPulse, 6000, 5000), 3);
  rig.run(1000);
  rig.from_lead(proto::NodeEstop{}, 4);
  rig.run(1000);
  CHECK_EQ(rig.motors.out[0].duty, 6000);
}

TEST(frames_with_the_broadcast_address_as_source_are_refused_and_counted) {
  Rig rig(3);
  rig.bus.receive(rig.command(proto::MotorMode::kPwmPulse, 6000, 5000), proto::address::kBroadcast, 3, 0);
  rig.bus.receive(proto::NodeEstop{}, proto::address::kBroadcast, proto::address::kBroadcast, 1);
  rig.run(1000);
  CHECK(rig.motors.out[0].asleep);  // neither applied
  proto::NodeReport r;
  CHECK(rig.report(r));
  CHECK(!(r.status & NodeStatus::kEstop));
  CHECK_EQ(r.counters.framing_errors, 2);
  CHECK_EQ(r.counters.rx_ok, 1);  // only the token
}

TEST(counts_crc_errors_and_sequence_gaps) {
  Rig rig;
  rig.from_lead(proto::Ping{}, 4);  // seq 0
  rig.lead_sequence = 3;            // seqs 1, 2 lost
  rig.from_lead(proto::Ping{}, 4);  // seq 3
  rig.bus.receive(proto::Ping{}, proto::address::kLead, 4, rig.lead_sequence++);
  uint8_t& b = rig.bus.rx[rig.bus.rx.size() - 3];  // inside the last frame: a CRC error, never a new 0x00
  b = static_cast<uint8_t>(b ^ ((b ^ 0x10) != 0 ? 0x10 : 0x20));
  rig.run(100);
  proto::NodeReport r;
  CHECK(rig.report(r));
  CHECK_EQ(r.counters.seq_gaps, 3);  // 1, 2 and the corrupted 4 (seen when the token came as 5)
  CHECK_EQ(r.counters.crc_errors, 1);
  CHECK_EQ(r.counters.rx_ok, 3);
}

TEST(grant_read_after_a_blocking_call_is_not_answered) {
  Rig rig;
  rig.imu.cost_us = 300;
  // Unpolled, the node reads the IMU whenever it is due; catch the poll that blocked.
  for (int i = 0; i < 100000; ++i) {
    const int before = rig.imu.transactions;
    rig.clock.now += 10;
    rig.node->poll();
    if (rig.imu.transactions > before) break;
  }
  rig.from_lead(proto::Token{}, 3);  // it arrived while the node was blocked
  rig.clock.now += 10;
  rig.node->poll();
  CHECK(rig.bus.take().empty());
  rig.from_lead(proto::Token{}, 3);
  rig.clock.now += 10;
  rig.node->poll();
  CHECK_EQ(rig.bus.take().size(), 1u);
}

TEST(imu_is_read_only_well_before_the_next_token) {
  Rig rig;
  const uint32_t interval = 1600;  // a 6-node cycle at 2 Mbaud
  uint32_t last_token = rig.clock.now;
  int reads = 0;
  for (int k = 0; k < 1000; ++k) {  // 1.6 s of tokens
    rig.from_lead(proto::Token{}, 3);
    last_token = rig.clock.now;
    while (rig.clock.now - last_token < interval) {
      const int before = rig.imu.transactions;
      const uint32_t t = rig.clock.now;
      rig.node->poll();
      if (rig.imu.transactions > before) {
        ++reads;
        CHECK(t - last_token + LocalNode::kI2cBudgetUs <= interval);
      }
      rig.clock.now += 10;
    }
  }
  CHECK(reads > 150);  // about 100 quaternion reads per second, plus the set-up
  CHECK_EQ(rig.node->reports_sent(), 1000u);  // and never a token missed for it
}

TEST(hunts_baud_when_nothing_valid_arrives) {
  Rig rig;
  CHECK_EQ(rig.bus.baud, node::kDefaultBaud);
  rig.run(190000, 100);
  CHECK_EQ(rig.bus.baud_changes.size(), 1u);  // only begin()
  rig.run(20000, 100);  // the command timeout (200 ms) without a valid frame
  CHECK_EQ(rig.bus.baud_changes.size(), 2u);
  CHECK_EQ(rig.bus.baud_changes[1], node::kSupportedBauds[1]);
  rig.run(11 * 50000, 100);  // 50 ms per rate (a quarter of the command timeout)
  // Every other try goes back to the last good rate; the others are tried in turn.
  const std::vector<uint32_t> expect = {2000000, 1000000, 2000000, 1500000, 2000000, 3000000, 2000000,
                                        4000000, 2000000, 6000000, 2000000, 1000000, 2000000};
  CHECK_EQ(rig.bus.baud_changes.size(), expect.size());
  for (size_t i = 0; i < expect.size(); ++i) CHECK_EQ(rig.bus.baud_changes[i], expect[i]);
  for (int i = 0; i < 50; ++i) {  // frames arrive at this rate: it stays
    rig.from_lead(proto::Ping{}, 6);
    rig.run(10000, 100);
  }
  CHECK_EQ(rig.bus.baud_changes.size(), expect.size());
}

TEST(watchdog_is_kicked_every_poll) {
  Rig rig;
  const int before = rig.watchdog.kicks;
  rig.run(1000, 10);
  CHECK_EQ(rig.watchdog.kicks - before, 100);
}

TEST(position_command_closes_the_loop_on_the_encoders) {
  Rig rig;
  proto::NodeCommand c;
  for (auto& m : c.motors.motor) {
    m.mode = proto::MotorMode::kPosition;
    m.target_ticks = 3000;
    m.max_duty = 10000;
  }
  double pos[2] = {1000, 3000};
  for (int k = 0; k < 400; ++k) {  // 2 s; commands every 5 ms, a toy plant moved by the outputs
    if (k % 10 == 0) rig.from_lead(c, 3);
    for (int s = 0; s < 50; ++s) {
      rig.clock.now += 10;
      rig.node->poll();
      for (int ch = 0; ch < 2; ++ch) {
        const auto& d = rig.motors.out[ch];
        pos[ch] += d.asleep ? 0.0 : (d.reverse ? -1.0 : 1.0) * d.duty / 10000.0 * 0.8;
        rig.analog.raw[ch] = static_cast<uint16_t>(static_cast<int>(pos[ch]) & 4095);
      }
    }
  }
  proto::NodeReport r;
  CHECK(rig.report(r));
  CHECK_NEAR(r.encoder_ticks[0], 3000, 25);
  CHECK_NEAR(r.encoder_ticks[1], 3000, 25);
  CHECK(r.status & NodeStatus::kMotor0OnTarget);
  CHECK(r.status & NodeStatus::kMotor1OnTarget);
}

int main() { return unit::run_all(); }
