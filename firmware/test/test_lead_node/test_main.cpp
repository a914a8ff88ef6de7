// LeadNode: host protocol (handshake, config, e-stop, host watchdog, pressure) and the bus cycle against
// scripted locals: probing, token order, pipelined grants, slot timeouts, retries, loss and rejoin.
#include <string.h>

#include <optional>
#include <set>

#include "bus_timing.h"
#include "config_store.h"
#include "fakes.h"
#include "lead_node.h"
#include "unit_check.h"

using namespace panovine;
using node::LeadNode;

namespace {

struct Rig {
  fakes::Clock clock;
  fakes::Link host;
  fakes::Link bus;
  fakes::Pressure pressure;
  fakes::Watchdog watchdog;
  std::optional<LeadNode> lead;
  std::set<uint8_t> alive;    // addresses that answer their grants
  std::set<uint8_t> foreign;  // ... with another packet spec's hash in their PONG
  uint32_t reply_delay_us = 20;
  uint8_t host_sequence = 0;
  uint8_t node_sequence[7] = {};
  struct Pending {  // a reply on the return pair: byte k arrives at start + (k + 1) byte times
    uint32_t start;
    std::vector<uint8_t> bytes;
    size_t delivered = 0;
  };
  std::vector<Pending> replies;
  std::vector<fakes::Link::Sent> forward;  // every frame the lead put on the bus
  std::vector<fakes::Link::Sent> to_host;
  std::vector<uint32_t> grant_times;  // when each token's last byte left
  uint32_t forward_free = 0;
  uint32_t return_free = 0;  // when the last reply's last byte ends
  size_t replies_seen = 0;
  int overlapping_replies = 0;

  uint32_t bus_baud() const { return bus.baud ? bus.baud : node::kDefaultBaud; }

  Rig() {
    lead.emplace(node::LeadHal{clock, host, bus, pressure, watchdog}, node::LeadSettings{}, proto::ResetCause::kPowerOn);
    lead->begin();
    forward_free = return_free = clock.now;
  }
  template <class M>
  void from_host(const M& msg, uint8_t destination = proto::address::kLead, uint8_t source = proto::address::kHost) {
    host.receive(msg, source, destination, host_sequence++);
  }
  // A frame as the host would send it, but with the header's version and type as given.
  void raw_from_host(uint8_t version, uint8_t type, const uint8_t* payload, size_t length) {
    uint8_t body[proto::kHeaderSize + proto::kMaxPayload + proto::kCrcSize];
    const uint8_t header[proto::kHeaderSize] = {version, proto::address::kHost, proto::address::kLead, type,
                                                host_sequence++, static_cast<uint8_t>(length)};
    memcpy(body, header, sizeof header);
    memcpy(body + sizeof header, payload, length);
    const uint16_t crc = proto::crc16(body, sizeof header + length);
    body[sizeof header + length] = static_cast<uint8_t>(crc);
    body[sizeof header + length + 1] = static_cast<uint8_t>(crc >> 8);
    uint8_t out[proto::kMaxFrameSize];
    const size_t n = proto::cobs_encode(body, sizeof header + length + 2, out, sizeof out);
    host.rx.insert(host.rx.end(), out, out + n);
    host.rx.push_back(0);
  }
  template <class M>
  std::vector<uint8_t> frame(const M& msg, uint8_t source) {
    uint8_t f[proto::kMaxFrameSize];
    const size_t n = proto::encode_message(msg, source, proto::address::kLead, node_sequence[source]++, f, sizeof f);
    return std::vector<uint8_t>(f, f + n);
  }
  // Runs the lead; each granted, alive node answers reply_delay_us after its grant's last byte.
  void run(uint32_t duration_us, uint32_t step_us = 2) {
    const uint32_t end = clock.now + duration_us;
    while (static_cast<int32_t>(clock.now - end) < 0) {
      clock.now += step_us;
      const uint32_t byte_us = node::bytes_duration_us(1, bus_baud());
      for (size_t i = 0; i < replies.size();) {
        Pending& r = replies[i];
        while (r.delivered < r.bytes.size() &&
               static_cast<int32_t>(clock.now - (r.start + (r.delivered + 1) * byte_us)) >= 0)
          bus.rx.push_back(r.bytes[r.delivered++]);
        if (r.delivered == r.bytes.size()) {
          replies.erase(replies.begin() + static_cast<long>(i));
          --replies_seen;
        } else {
          ++i;
        }
      }
      lead->poll();
      for (auto& f : bus.take()) {
        const uint8_t to = f.header.destination;
        // The forward pair sends frames one after the other: this one ends when all before it have gone.
        if (static_cast<int32_t>(clock.now - forward_free) > 0) forward_free = clock.now;
        forward_free += node::bytes_duration_us(node::frame_bytes(f.payload.size()), bus_baud());
        const uint32_t grant_end = forward_free;
        if (f.header.type == proto::Token::kType) {
          grant_times.push_back(grant_end);
          if (alive.count(to)) {
            proto::NodeReport r;
            r.encoder_ticks[0] = 100 * to;
            replies.push_back({grant_end + reply_delay_us, frame(r, to), 0});
          }
        } else if (f.header.type == proto::Ping::kType && alive.count(to)) {
          proto::Pong p;
          p.schema_hash = foreign.count(to) ? proto::kSchemaHash ^ 0x1u : proto::kSchemaHash;
          p.config = node::default_node_config(to);
          p.config.stall_timeout_ms = static_cast<uint16_t>(1000 + to);  // tells the nodes' settings apart
          replies.push_back({grant_end + reply_delay_us, frame(p, to), 0});
        }
        if (replies.size() > replies_seen) {  // a new reply: it must start after the previous one ended
          const Pending& r = replies.back();
          if (static_cast<int32_t>(r.start - return_free) < 0) ++overlapping_replies;
          return_free = r.start + static_cast<uint32_t>(r.bytes.size()) * node::bytes_duration_us(1, bus_baud());
        }
        replies_seen = replies.size();
        forward.push_back(f);
      }
      for (auto& f : host.take()) to_host.push_back(f);
    }
  }
  template <class M>
  std::vector<M> host_messages() {
    std::vector<M> out;
    for (const auto& f : to_host) {
      M m;
      if (f.as(m)) out.push_back(m);
    }
    return out;
  }
  template <class M>
  std::vector<const fakes::Link::Sent*> forward_of() {
    std::vector<const fakes::Link::Sent*> out;
    for (const auto& f : forward)
      if (f.header.type == M::kType) out.push_back(&f);
    return out;
  }
  proto::NodeCommand last_command_to(uint8_t node) {
    proto::NodeCommand c;
    for (auto it = forward.rbegin(); it != forward.rend(); ++it)
      if (it->header.destination == node && it->as(c)) return c;
    return c;
  }
  void set_config(const proto::BusConfig& config) {
    proto::SetConfig msg;
    msg.config = config;
    from_host(msg);
  }
  proto::JointCommands pulses(int16_t duty, uint16_t ms) {
    proto::JointCommands jc;
    for (auto& n : jc.nodes)
      for (auto& m : n.motor) {
        m.mode = proto::MotorMode::kPwmPulse;
        m.duty = duty;
        m.pulse_ms = ms;
      }
    return jc;
  }
};

}  // namespace

TEST(hello_reply_carries_schema_hash_and_nonce) {
  Rig rig;
  proto::Hello hello;
  hello.nonce = 0xC0FFEE;
  rig.from_host(hello);
  rig.run(100);
  auto replies = rig.host_messages<proto::HelloReply>();
  CHECK_EQ(replies.size(), 1u);
  CHECK_EQ(replies[0].schema_hash, proto::kSchemaHash);
  CHECK_EQ(replies[0].nonce, 0xC0FFEEu);
  CHECK_EQ(replies[0].protocol_version, proto::kProtocolVersion);
  CHECK(replies[0].reset_cause == proto::ResetCause::kPowerOn);
  const proto::BusConfig defaults = node::default_bus_config();
  const proto::BusConfig& c = replies[0].config;
  CHECK_EQ(c.bus_baud, node::kDefaultBaud);
  CHECK_EQ(c.cycle_period_us, defaults.cycle_period_us);
  CHECK_EQ(c.slot_timeout_us, defaults.slot_timeout_us);
  CHECK_EQ(c.node_command_timeout_ms, defaults.node_command_timeout_ms);
  CHECK_EQ(c.host_timeout_ms, defaults.host_timeout_ms);
  CHECK_EQ(c.enabled_mask, defaults.enabled_mask);
  CHECK_EQ(c.stats_period_ms, defaults.stats_period_ms);
  CHECK_EQ(c.reprobe_period_ms, defaults.reprobe_period_ms);
}

TEST(hello_reply_reads_back_the_bus_config_and_each_nodes_stored_settings) {
  Rig rig;
  rig.alive = {2, 5};
  rig.run(20000);
  proto::BusConfig config = node::default_bus_config();
  config.cycle_period_us = 5000;
  config.slot_timeout_us = 321;
  config.host_timeout_ms = 400;
  config.stats_period_ms = 0;
  config.reprobe_period_ms = 250;
  rig.set_config(config);
  proto::Hello hello;
  hello.nonce = 7;
  rig.from_host(hello);
  rig.run(100);
  const auto replies = rig.host_messages<proto::HelloReply>();
  CHECK_EQ(replies.size(), 1u);
  const proto::BusConfig& c = replies[0].config;
  CHECK_EQ(c.cycle_period_us, 5000u);
  CHECK_EQ(c.slot_timeout_us, 321);
  CHECK_EQ(c.host_timeout_ms, 400);
  CHECK_EQ(c.stats_period_ms, 0);
  CHECK_EQ(c.reprobe_period_ms, 250);
  CHECK_EQ(c.node_command_timeout_ms, config.node_command_timeout_ms);
  CHECK_EQ(c.enabled_mask, config.enabled_mask);
  CHECK_EQ(c.bus_baud, config.bus_baud);
  for (uint8_t n : {2, 5}) {
    const proto::NodeInfo& info = replies[0].nodes[n - 1];
    CHECK(info.present);
    CHECK_EQ(info.config.address, n);
    CHECK_EQ(info.config.stall_timeout_ms, 1000 + n);
    CHECK_EQ(info.config.command_timeout_ms, node::default_node_config(n).command_timeout_ms);
  }
  CHECK(!replies[0].nodes[0].present);
  CHECK(proto::valid(replies[0]));
}

TEST(probes_each_node_then_polls_the_ones_that_answer_in_order) {
  Rig rig;
  rig.alive = {2, 5};
  rig.run(50000);
  std::vector<uint8_t> pinged;
  for (auto* f : rig.forward_of<proto::Ping>()) pinged.push_back(f->header.destination);
  CHECK(pinged.size() >= 6u);
  for (uint8_t n = 1; n <= 6; ++n) CHECK_EQ(pinged[n - 1], n);  // one probe per cycle, in address order
  CHECK(pinged.size() <= 6u + 6u);  // then only at the re-probe period (100 ms): none yet
  // Active nodes get NODE_COMMAND then TOKEN; once both joined, alternating 2, 5, 2, 5 ...
  std::vector<uint8_t> order;
  for (const auto& f : rig.forward)
    if (f.header.type == proto::Token::kType && (!order.empty() || f.header.destination == 5))
      order.push_back(f.header.destination);
  CHECK(order.size() > 50u);
  for (size_t i = 0; i < order.size(); ++i) CHECK_EQ(order[i], i % 2 == 0 ? 5 : 2);
  for (size_t i = 0; i + 1 < rig.forward.size(); ++i)
    if (rig.forward[i + 1].header.type == proto::Token::kType) {
      CHECK(rig.forward[i].header.type == proto::NodeCommand::kType);
      CHECK_EQ(rig.forward[i].header.destination, rig.forward[i + 1].header.destination);
    }
  auto snaps = rig.host_messages<proto::BusSnapshot>();
  CHECK(snaps.size() > 20u);
  const proto::BusSnapshot& s = snaps.back();
  CHECK(s.nodes[1].present);
  CHECK(s.nodes[4].present);
  CHECK(!s.nodes[0].present);
  CHECK_EQ(s.nodes[4].encoder_ticks[0], 500);
}

TEST(next_token_waits_for_the_current_report_to_end) {
  Rig rig;
  rig.alive = {1, 2, 3, 4, 5, 6};
  rig.run(100000);
  // The fake answers reply_delay after each grant, all at once; the lead saw the first byte then and
  // must not end the next grant before that report's predicted end (52 bytes at 5 us) plus the guard.
  const uint32_t report_us = node::bytes_duration_us(node::frame_bytes<proto::NodeReport>(), node::kDefaultBaud);
  int checked = 0;
  for (size_t i = 1; i < rig.grant_times.size(); ++i) {
    const uint32_t prev_reply_start = rig.grant_times[i - 1] + rig.reply_delay_us;
    CHECK(rig.grant_times[i] >= prev_reply_start + report_us);
    ++checked;
  }
  CHECK(checked > 100);
  CHECK_EQ(rig.overlapping_replies, 0);
}

TEST(silent_node_times_out_is_retried_then_dropped_to_reprobing) {
  Rig rig;
  rig.alive = {1, 2, 3};
  rig.run(30000);
  rig.alive = {1, 2};  // node 3 dies
  const size_t before = rig.forward.size();
  rig.run(20000);
  int tokens_to_3 = 0;
  for (size_t i = before; i < rig.forward.size(); ++i)
    if (rig.forward[i].header.type == proto::Token::kType && rig.forward[i].header.destination == 3) ++tokens_to_3;
  // 3 missed cycles, 3 attempts each, then no more tokens.
  CHECK_EQ(tokens_to_3, LeadNode::kMissedCyclesBeforeLost * LeadNode::kAttemptsPerReport);
  CHECK(!rig.lead->snapshot(3).present);
  CHECK(rig.lead->snapshot(2).present);
  CHECK_EQ(rig.lead->node_stats(3).timeouts, 9u);
  // Re-probed at the re-probe period; answering again brings it back.
  auto pings_to_3 = [&rig] {
    size_t n = 0;
    for (auto* f : rig.forward_of<proto::Ping>()) n += f->header.destination == 3;
    return n;
  };
  const size_t pings_before = pings_to_3();
  rig.run(250000);
  const size_t pings = pings_to_3() - pings_before;
  CHECK(pings >= 2u && pings <= 3u);
  rig.alive = {1, 2, 3};
  rig.run(120000);
  CHECK(rig.lead->snapshot(3).present);
}

TEST(host_silence_stops_every_motor) {
  Rig rig;
  rig.alive = {1};
  rig.run(10000);
  rig.from_host(rig.pulses(3000, 60000));
  rig.run(100000);
  proto::NodeCommand c = rig.last_command_to(1);
  CHECK(c.motors.motor[0].mode == proto::MotorMode::kPwmPulse);
  CHECK_EQ(c.lead_status & proto::LeadStatus::kHostTimeout, 0);
  rig.run(160000);  // 260 ms after the last JOINT_COMMANDS: past the 250 ms host timeout
  c = rig.last_command_to(1);
  CHECK(c.motors.motor[0].mode == proto::MotorMode::kBrake);
  CHECK(c.motors.motor[1].mode == proto::MotorMode::kBrake);
  CHECK(c.lead_status & proto::LeadStatus::kHostTimeout);
  rig.from_host(proto::GetStats{});
  rig.run(100);
  auto stats = rig.host_messages<proto::BusStats>();
  CHECK(!stats.empty());
  CHECK_EQ(stats.back().host_timeouts, 1u);
}

TEST(pulse_time_counts_down_in_repeated_commands) {
  Rig rig;
  rig.alive = {1};
  rig.run(10000);
  rig.from_host(rig.pulses(3000, 100));
  rig.run(1000);  // a cycle or two (each also re-probes one of the five missing nodes)
  const uint16_t first = rig.last_command_to(1).motors.motor[0].pulse_ms;
  rig.run(60000);
  const uint16_t later = rig.last_command_to(1).motors.motor[0].pulse_ms;
  CHECK(first >= 99 && first <= 100);
  CHECK(later >= 38 && later <= 40);
  rig.run(45000);
  CHECK(rig.last_command_to(1).motors.motor[0].mode == proto::MotorMode::kBrake);  // it has run out
}

TEST(estop_latches_until_cleared) {
  Rig rig;
  rig.alive = {1};
  rig.run(10000);
  rig.from_host(proto::Estop{});
  rig.run(100);
  auto acks = rig.host_messages<proto::Ack>();
  CHECK_EQ(acks.size(), 1u);
  CHECK_EQ(acks[0].acked_type, proto::Estop::kType);
  CHECK(acks[0].result == proto::AckResult::kOk);
  rig.from_host(rig.pulses(3000, 1000));  // ignored while e-stopped
  rig.run(5000);
  proto::NodeCommand c = rig.last_command_to(1);
  CHECK(c.lead_status & proto::LeadStatus::kEstop);
  CHECK(c.motors.motor[0].mode == proto::MotorMode::kBrake);
  rig.from_host(proto::ClearEstop{});
  rig.run(5000);
  c = rig.last_command_to(1);
  CHECK(!(c.lead_status & proto::LeadStatus::kEstop));
  CHECK(c.motors.motor[0].mode == proto::MotorMode::kBrake);  // old commands do not come back
  rig.from_host(rig.pulses(3000, 1000));
  rig.run(5000);
  CHECK(rig.last_command_to(1).motors.motor[0].mode == proto::MotorMode::kPwmPulse);
}

TEST(broadcast_estop_from_the_host_stops_every_node_at_once_and_latches) {
  Rig rig;
  rig.alive = {1, 2, 3};
  rig.run(20000);
  rig.from_host(rig.pulses(3000, 5000));
  rig.run(5000);
  const size_t before = rig.forward.size();
  rig.from_host(proto::Estop{}, proto::address::kBroadcast);
  rig.run(2);  // one poll
  // NODE_ESTOP to every local goes out in the same poll, not node by node as the cycle reaches them.
  bool broadcast = false;
  for (size_t i = before; i < rig.forward.size(); ++i)
    broadcast = broadcast || (rig.forward[i].header.type == proto::NodeEstop::kType &&
                              rig.forward[i].header.destination == proto::address::kBroadcast);
  CHECK(broadcast);
  auto acks = rig.host_messages<proto::Ack>();
  CHECK_EQ(acks.size(), 1u);
  CHECK_EQ(acks[0].acked_type, proto::Estop::kType);
  CHECK(acks[0].result == proto::AckResult::kOk);
  rig.from_host(rig.pulses(3000, 1000));  // ignored while latched
  rig.run(20000);
  for (uint8_t n = 1; n <= 3; ++n) {
    const proto::NodeCommand c = rig.last_command_to(n);
    CHECK(c.lead_status & proto::LeadStatus::kEstop);
    CHECK(c.motors.motor[0].mode == proto::MotorMode::kBrake);
  }
  rig.from_host(proto::ClearEstop{});
  rig.from_host(rig.pulses(3000, 1000));
  rig.run(5000);
  CHECK(!(rig.last_command_to(2).lead_status & proto::LeadStatus::kEstop));
  CHECK(rig.last_command_to(2).motors.motor[0].mode == proto::MotorMode::kPwmPulse);
}

TEST(host_frames_are_counted_apart_by_what_is_wrong_with_them) {
  Rig rig;
  rig.run(1000);
  const uint8_t nothing[1] = {0};
  rig.raw_from_host(proto::kProtocolVersion, 0x7E, nothing, 0);             // unknown type
  rig.raw_from_host(proto::kProtocolVersion + 1, proto::GetStats::kType, nothing, 0);  // another version
  rig.raw_from_host(proto::kProtocolVersion, proto::GetStats::kType, nothing, 1);      // wrong payload size
  proto::PressureSetpoint p;
  p.setpoint_mv = 20000;  // above the 10000 mV range
  rig.from_host(p);
  proto::BusConfig bad = node::default_bus_config();
  bad.bus_baud = 2500000;
  rig.set_config(bad);
  rig.from_host(proto::Estop{}, proto::address::kLead, proto::address::kBroadcast);  // refused: never a sender
  rig.host.rx.push_back(0x05);  // a torn frame: invalid COBS
  rig.host.rx.push_back(0x00);
  rig.run(100);
  CHECK(!(rig.lead->lead_status() & proto::LeadStatus::kEstop));
  rig.from_host(proto::GetStats{});
  rig.run(100);
  auto stats = rig.host_messages<proto::BusStats>();
  CHECK(!stats.empty());
  const proto::BusStats& s = stats.back();
  CHECK_EQ(s.host_unknown_types, 1u);
  CHECK_EQ(s.host_version_mismatches, 1u);
  CHECK_EQ(s.host_framing_errors, 2u);
  CHECK_EQ(s.host_invalid_values, 2u);
  CHECK_EQ(s.host_broadcast_sources, 1u);
  CHECK_EQ(s.host_crc_errors, 0u);
}

TEST(set_config_validates_and_applies) {
  Rig rig;
  proto::BusConfig bad = node::default_bus_config();
  bad.bus_baud = 2500000;  // not exact on the Teensy 4 UART clock
  rig.set_config(bad);
  proto::BusConfig good = node::default_bus_config();
  good.bus_baud = 6000000;
  good.enabled_mask = 0x01;
  rig.set_config(good);
  rig.run(100);
  auto acks = rig.host_messages<proto::Ack>();
  CHECK_EQ(acks.size(), 2u);
  CHECK(acks[0].result == proto::AckResult::kInvalidArgument);
  CHECK(acks[1].result == proto::AckResult::kOk);
  CHECK_EQ(acks[1].acked_sequence, 1);
  CHECK_EQ(rig.bus.baud, 6000000u);
  CHECK_EQ(rig.lead->bus_config().enabled_mask, 0x01);
  CHECK(!(rig.lead->lead_status() & proto::LeadStatus::kConfigDefault));
}

TEST(set_node_config_for_an_absent_node_is_refused) {
  Rig rig;
  rig.run(1000);
  proto::SetNodeConfig msg;
  msg.node = 4;
  msg.config = node::default_node_config(4);
  rig.from_host(msg);
  rig.run(100);
  auto acks = rig.host_messages<proto::Ack>();
  CHECK_EQ(acks.size(), 1u);
  CHECK(acks[0].result == proto::AckResult::kUnknownNode);
}

TEST(pressure_setpoint_and_feedback_are_scaled) {
  Rig rig;
  proto::PressureSetpoint p;
  p.setpoint_mv = 5000;
  rig.from_host(p);
  rig.pressure.feedback = 4095;
  rig.run(3000);
  CHECK_EQ(rig.pressure.setpoint, 2048);
  auto snaps = rig.host_messages<proto::BusSnapshot>();
  CHECK(!snaps.empty());
  CHECK_EQ(snaps.back().pressure_setpoint_mv, 5000);
  CHECK_EQ(snaps.back().pressure_feedback_mv, 10000);
}

TEST(node_with_another_packet_spec_is_not_polled) {
  Rig rig;
  rig.alive = {1, 2};
  rig.foreign = {2};
  rig.run(30000);
  for (const auto& f : rig.forward)
    if (f.header.type == proto::Token::kType) CHECK_EQ(f.header.destination, 1);
  CHECK(rig.lead->lead_status() & proto::LeadStatus::kNodeSchemaMismatch);
  CHECK(!rig.lead->snapshot(2).present);
  bool logged = false;
  for (const auto& log : rig.host_messages<proto::Log>())
    logged = logged || (log.node == 2 && log.level == proto::LogLevel::kError);
  CHECK(logged);
  proto::Hello hello;
  rig.from_host(hello);
  rig.run(100);
  const auto replies = rig.host_messages<proto::HelloReply>();
  CHECK(!replies.empty());
  CHECK_EQ(replies.back().nodes[1].schema_hash, proto::kSchemaHash ^ 0x1u);
  CHECK(replies.back().nodes[1].present);
  CHECK_EQ(replies.back().node_count, 1);
  rig.from_host(proto::GetStats{});
  rig.run(100);
  const auto stats = rig.host_messages<proto::BusStats>();
  CHECK(!stats.empty());
  CHECK(stats.back().node_schema_mismatches >= 1u);  // counted, every time the node is re-probed
}

TEST(disabled_nodes_are_neither_polled_nor_present) {
  Rig rig;
  rig.alive = {1, 2, 3};
  rig.run(20000);
  CHECK(rig.lead->snapshot(3).present);
  proto::BusConfig c = node::default_bus_config();
  c.enabled_mask = 0x03;
  rig.set_config(c);
  rig.run(1000);
  const size_t before = rig.forward.size();
  rig.run(20000);
  for (size_t i = before; i < rig.forward.size(); ++i) CHECK(rig.forward[i].header.destination != 3);
  CHECK(!rig.lead->snapshot(3).present);
  c.enabled_mask = 0x07;  // enabled again: probed, then polled
  rig.set_config(c);
  rig.run(20000);
  CHECK(rig.lead->snapshot(3).present);
}

int main() { return unit::run_all(); }
