#include "lead_node.h"

#include <string.h>

#include "bus_timing.h"
#include "version.h"

namespace panovine {
namespace node {

using proto::AckResult;
using proto::LeadStatus;
using proto::LogLevel;
using proto::MotorMode;

proto::BusConfig default_bus_config() {
  proto::BusConfig c;
  c.cycle_period_us = 0;
  c.slot_timeout_us = 150;
  c.node_command_timeout_ms = 200;
  c.host_timeout_ms = 250;
  c.enabled_mask = 0x3F;
  c.stats_period_ms = 1000;
  c.reprobe_period_ms = 100;
  c.bus_baud = kDefaultBaud;
  return c;
}

namespace {

proto::NodeMotors braked_motors() {
  proto::NodeMotors m;
  for (auto& ch : m.motor) ch.mode = MotorMode::kBrake;
  return m;
}

bool same_config(const proto::NodeConfigData& a, const proto::NodeConfigData& b) {
  return a.address == b.address && a.command_timeout_ms == b.command_timeout_ms &&
         a.position_deadband_ticks == b.position_deadband_ticks && a.position_gain == b.position_gain &&
         a.stall_timeout_ms == b.stall_timeout_ms && a.encoder_jump_limit == b.encoder_jump_limit;
}

uint16_t scale(uint32_t value, uint32_t from_full, uint32_t to_full) {
  if (from_full == 0) return 0;
  const uint32_t v = (value * to_full + from_full / 2) / from_full;
  return saturate16(v > to_full ? to_full : v);
}

}  // namespace

LeadNode::LeadNode(const LeadHal& hal, const LeadSettings& settings, proto::ResetCause reset_cause,
                   LeadObserver* observer)
    : hal_(hal), settings_(settings), reset_cause_(reset_cause), observer_(observer), config_(default_bus_config()) {
  clear_host_commands();
}

void LeadNode::begin() {
  const uint32_t now = hal_.clock.micros();
  hal_.bus.set_baud(config_.bus_baud);
  last_host_command_us_ = now;
  next_cycle_us_ = now;
  forward_idle_us_ = now;
  return_quiet_us_ = now;
  last_bus_byte_us_ = now;
  next_pressure_us_ = now;
  next_stats_us_ = now + static_cast<uint32_t>(config_.stats_period_ms) * 1000u;
  hal_.pressure.write_setpoint_counts(0);
  log(LogLevel::kInfo, 0, "lead started");
}

uint32_t LeadNode::bytes_us(size_t n) const { return bytes_duration_us(n, config_.bus_baud); }

uint16_t LeadNode::lead_status() const {
  uint16_t s = 0;
  if (host_timed_out_) s |= LeadStatus::kHostTimeout;
  if (estop_) s |= LeadStatus::kEstop;
  for (const NodeEntry& e : nodes_)
    if (e.presence == Presence::kForeign) s |= LeadStatus::kNodeSchemaMismatch;
  if (!configured_) s |= LeadStatus::kConfigDefault;
  return s;
}

void LeadNode::poll() {
  const uint32_t now = hal_.clock.micros();
  last_poll_us_ = now;
  hal_.watchdog.kick();
  while (hal_.host.available() > 0) {
    const int byte = hal_.host.read();
    if (byte < 0) break;
    if (host_decoder_.push(static_cast<uint8_t>(byte))) handle_host_frame(now);
  }
  while (hal_.bus.available() > 0) {
    const int byte = hal_.bus.read();
    if (byte < 0) break;
    on_bus_byte(static_cast<uint8_t>(byte), now);
  }
  check_slot_timeouts(now);
  check_host_timeout(now);
  plan_cycle(now);
  pump_bus(now);
  sample_pressure(now);
  if (config_.stats_period_ms > 0 && time_reached(now, next_stats_us_)) {
    send_stats();
    next_stats_us_ = now + static_cast<uint32_t>(config_.stats_period_ms) * 1000u;
  }
  flush_logs();
}

// ---- host link -------------------------------------------------------------------------------------------

template <class M>
bool LeadNode::send_host(const M& msg) {
  const size_t n = proto::encode_message(msg, proto::address::kLead, proto::address::kHost, host_sequence_, frame_,
                                         sizeof frame_);
  if (n == 0 || hal_.host.write_space() < n) return false;  // host not reading: drop rather than block
  hal_.host.write(frame_, n);
  ++host_sequence_;
  return true;
}

void LeadNode::handle_host_frame(uint32_t now) {
  const proto::Header& h = host_decoder_.header();
  // The lead is the host link's only receiver: a broadcast is for it as much as a frame addressed to it.
  if (h.destination != proto::address::kLead && h.destination != proto::address::kBroadcast) return;
  switch (h.type) {
    case proto::Hello::kType: {
      proto::Hello msg;
      if (host_decoder_.decode(msg)) send_hello_reply(msg.nonce);
      break;
    }
    case proto::SetConfig::kType: {
      proto::SetConfig msg;
      if (host_decoder_.decode(msg)) handle_set_config(msg.config, h.sequence);
      break;
    }
    case proto::JointCommands::kType: {
      proto::JointCommands msg;
      if (!host_decoder_.decode(msg) || !proto::valid(msg)) {
        bump(invalid_host_frames_);
        break;
      }
      last_host_command_us_ = now;
      if (host_timed_out_) log(LogLevel::kInfo, 0, "host commands resumed");
      host_timed_out_ = false;
      if (estop_) break;  // e-stopped: commands feed the watchdog but move nothing
      for (size_t n = 0; n < proto::kNumLocals; ++n) {
        host_commands_[n] = msg.nodes[n];
        for (size_t ch = 0; ch < proto::kMotorsPerNode; ++ch)
          pulse_end_us_[n][ch] = now + static_cast<uint32_t>(msg.nodes[n].motor[ch].pulse_ms) * 1000u;
      }
      break;
    }
    case proto::PressureSetpoint::kType: {
      proto::PressureSetpoint msg;
      if (!host_decoder_.decode(msg) || !proto::valid(msg)) {
        bump(invalid_host_frames_);
        break;
      }
      pressure_setpoint_mv_ = msg.setpoint_mv;
      const PressureScale& ps = settings_.pressure;
      hal_.pressure.write_setpoint_counts(scale(msg.setpoint_mv, ps.setpoint_full_scale_mv, ps.setpoint_max_counts));
      break;
    }
    case proto::Estop::kType:
      if (!estop_) log(LogLevel::kWarning, 0, "e-stop latched");
      estop_ = true;
      clear_host_commands();
      // Every local at once, not one by one as the cycle reaches it: the commands already queued on the
      // forward pair go out first, and every later one carries the e-stop flag.
      send_bus(proto::NodeEstop{}, proto::address::kBroadcast, now);
      send_ack(h.type, h.sequence, AckResult::kOk);
      break;
    case proto::ClearEstop::kType:
      if (estop_) log(LogLevel::kInfo, 0, "e-stop cleared");
      estop_ = false;
      clear_host_commands();  // nothing moves again until the host commands it anew
      send_ack(h.type, h.sequence, AckResult::kOk);
      break;
    case proto::GetStats::kType:
      send_stats();
      break;
    case proto::SetNodeConfig::kType: {
      proto::SetNodeConfig msg;
      if (host_decoder_.decode(msg)) handle_set_node_config(msg, h.sequence);
      break;
    }
    default:
      break;  // frames meant for others (the host never sends them)
  }
}

void LeadNode::handle_set_config(const proto::BusConfig& msg, uint8_t sequence) {
  if (!proto::valid(msg) || !is_supported_baud(msg.bus_baud)) {
    bump(invalid_host_frames_);
    send_ack(proto::SetConfig::kType, sequence, AckResult::kInvalidArgument);
    return;
  }
  const proto::BusConfig old = config_;
  config_ = msg;
  configured_ = true;
  const uint32_t now = last_poll_us_;
  if (msg.bus_baud != old.bus_baud) {
    hal_.bus.set_baud(msg.bus_baud);  // the locals follow by hunting through the supported rates
    log(LogLevel::kInfo, 0, "bus baud set to ", msg.bus_baud, true);
  }
  next_cycle_us_ = now;
  next_stats_us_ = now + static_cast<uint32_t>(msg.stats_period_ms) * 1000u;
  for (uint8_t node = proto::address::kLocalFirst; node <= proto::address::kLocalLast; ++node) {
    if (enabled(node)) continue;
    NodeEntry& e = nodes_[node - 1];  // not polled any more: not present; probed afresh if enabled again
    if (e.ack_pending) send_ack(proto::SetNodeConfig::kType, e.ack_sequence, AckResult::kUnknownNode);
    e.ack_pending = false;
    e.presence = Presence::kUnknown;
    e.probed = false;
    e.config_pending = false;
    e.snapshot.present = false;
    e.info.present = false;
  }
  if (msg.node_command_timeout_ms != old.node_command_timeout_ms) {
    for (NodeEntry& e : nodes_) {
      if (e.presence != Presence::kActive || e.config_pending ||
          e.info.config.command_timeout_ms == msg.node_command_timeout_ms)
        continue;
      e.pending = e.info.config;
      e.pending.command_timeout_ms = msg.node_command_timeout_ms;
      e.config_pending = true;
      e.config_attempts = 0;
      e.ack_pending = false;
    }
  }
  send_ack(proto::SetConfig::kType, sequence, AckResult::kOk);
}

void LeadNode::handle_set_node_config(const proto::SetNodeConfig& msg, uint8_t sequence) {
  if (!proto::valid(msg)) {
    bump(invalid_host_frames_);
    send_ack(proto::SetNodeConfig::kType, sequence, AckResult::kInvalidArgument);
    return;
  }
  for (const NodeEntry& e : nodes_) {
    if (e.ack_pending) {
      send_ack(proto::SetNodeConfig::kType, sequence, AckResult::kBusy);
      return;
    }
  }
  NodeEntry& e = nodes_[msg.node - 1];
  if (e.presence != Presence::kActive) {
    send_ack(proto::SetNodeConfig::kType, sequence, AckResult::kUnknownNode);
    return;
  }
  const uint8_t target = msg.config.address;
  if (target != msg.node && (!enabled(target) || nodes_[target - 1].presence == Presence::kActive)) {
    send_ack(proto::SetNodeConfig::kType, sequence, AckResult::kInvalidArgument);  // disabled or taken
    return;
  }
  e.pending = msg.config;
  e.config_pending = true;
  e.config_attempts = 0;
  e.ack_pending = true;
  e.ack_sequence = sequence;
}

void LeadNode::send_ack(uint8_t type, uint8_t sequence, AckResult result) {
  proto::Ack ack;
  ack.acked_type = type;
  ack.acked_sequence = sequence;
  ack.result = result;
  send_host(ack);
}

void LeadNode::send_hello_reply(uint32_t nonce) {
  proto::HelloReply r;
  r.schema_hash = proto::kSchemaHash;
  r.protocol_version = proto::kProtocolVersion;
  r.firmware = kFirmwareVersion;
  r.nonce = nonce;
  r.reset_cause = reset_cause_;
  r.node_count = 0;
  for (size_t n = 0; n < proto::kNumLocals; ++n) {
    if (nodes_[n].presence == Presence::kActive) ++r.node_count;
    r.nodes[n] = nodes_[n].info;
  }
  r.config = config_;
  send_host(r);
}

void LeadNode::send_stats() {
  const proto::FrameDecoder::Counters& h = host_decoder_.counters();
  stats_.host_crc_errors = h.crc_errors;
  stats_.host_framing_errors = h.framing_errors;
  stats_.host_overruns = h.overruns;
  stats_.host_unknown_types = h.unknown_types;
  stats_.host_version_mismatches = h.version_mismatches;
  stats_.host_invalid_values = invalid_host_frames_;
  stats_.host_broadcast_sources = h.broadcast_sources;
  for (size_t n = 0; n < proto::kNumLocals; ++n) stats_.nodes[n] = nodes_[n].stats;
  send_host(stats_);
}

void LeadNode::send_snapshot(uint32_t cycle, uint32_t now) {
  proto::BusSnapshot s;
  s.cycle = cycle;
  s.lead_time_us = now;
  s.lead_status = lead_status();
  s.pressure_setpoint_mv = pressure_setpoint_mv_;
  s.pressure_feedback_mv = pressure_feedback_mv_;
  for (size_t n = 0; n < proto::kNumLocals; ++n) {
    const NodeEntry& e = nodes_[n];
    s.nodes[n] = e.snapshot;
    s.nodes[n].age_us = e.have_data ? now - e.data_us : UINT32_MAX;
  }
  send_host(s);
}

void LeadNode::log(LogLevel level, uint8_t node, const char* text, uint32_t number, bool with_number) {
  if (log_count_ == kLogQueue) return;  // a burst of events: keep the first ones
  proto::Log& m = logs_[(log_head_ + log_count_) % kLogQueue];
  ++log_count_;
  m = proto::Log{};
  m.level = level;
  m.node = node;
  size_t n = 0;
  for (; text[n] != '\0' && n < proto::kLogTextLength; ++n) m.text[n] = text[n];
  if (!with_number) return;
  char digits[10];
  size_t d = 0;
  do {
    digits[d++] = static_cast<char>('0' + number % 10);
    number /= 10;
  } while (number > 0);
  while (d > 0 && n < proto::kLogTextLength) m.text[n++] = digits[--d];
}

void LeadNode::flush_logs() {
  while (log_count_ > 0 && send_host(logs_[log_head_])) {
    log_head_ = (log_head_ + 1) % kLogQueue;
    --log_count_;
  }
}

void LeadNode::clear_host_commands() {
  for (auto& m : host_commands_) m = braked_motors();
}

void LeadNode::check_host_timeout(uint32_t now) {
  if (host_timed_out_) return;
  if (!time_reached(now, last_host_command_us_ + static_cast<uint32_t>(config_.host_timeout_ms) * 1000u)) return;
  host_timed_out_ = true;
  bump(stats_.host_timeouts);
  clear_host_commands();
  log(LogLevel::kWarning, 0, "host timeout: motors stopped");
}

void LeadNode::sample_pressure(uint32_t now) {
  if (!time_reached(now, next_pressure_us_)) return;
  next_pressure_us_ = now + kPressureSamplePeriodUs;
  const PressureScale& ps = settings_.pressure;
  pressure_feedback_mv_ = scale(hal_.pressure.read_feedback_counts(), ps.feedback_max_counts, ps.feedback_full_scale_mv);
}

// ---- bus ---------------------------------------------------------------------------------------------------

proto::NodeCommand LeadNode::make_command(uint8_t node, uint32_t now) const {
  proto::NodeCommand cmd;
  cmd.lead_status = lead_status();
  if (estop_ || host_timed_out_) {
    cmd.motors = braked_motors();
    return cmd;
  }
  cmd.motors = host_commands_[node - 1];
  for (size_t ch = 0; ch < proto::kMotorsPerNode; ++ch) {
    proto::MotorCommand& m = cmd.motors.motor[ch];
    if (m.mode != MotorMode::kPwmPulse) continue;
    // Repeated every cycle, so send the time still left: the node's own timer then ends it on time.
    const int32_t left_us = static_cast<int32_t>(pulse_end_us_[node - 1][ch] - now);
    if (left_us <= 0) {
      m = proto::MotorCommand{};
      m.mode = MotorMode::kBrake;
    } else {
      m.pulse_ms = static_cast<uint16_t>((static_cast<uint32_t>(left_us) + 999u) / 1000u);
    }
  }
  return cmd;
}

size_t LeadNode::reply_bytes(const Slot& slot) const {
  return slot.kind == SlotKind::kReport || slot.kind == SlotKind::kRetry ? frame_bytes<proto::NodeReport>()
                                                                         : frame_bytes<proto::Pong>();
}

size_t LeadNode::grant_bytes(const Slot& slot) const {
  (void)slot;
  static_assert(proto::Token::kWireSize == proto::Ping::kWireSize, "both grants are empty frames");
  return frame_bytes<proto::Token>();
}

void LeadNode::insert_slot(size_t index, const Slot& slot) {
  if (slot_count_ == kMaxSlots) return;  // cannot happen with 6 nodes (see kMaxSlots); never overwrite
  for (size_t i = slot_count_; i > index; --i) slots_[i] = slots_[i - 1];
  slots_[index] = slot;
  ++slot_count_;
  ++open_slots_[slot.cycle & 1];
}

void LeadNode::pop_front() {
  for (size_t i = 1; i < slot_count_; ++i) slots_[i - 1] = slots_[i];
  --slot_count_;
}

void LeadNode::plan_cycle(uint32_t now) {
  const uint32_t live = planned_cycles_ - finished_cycles_;
  if (config_.cycle_period_us == 0) {
    // As fast as the wire allows: plan the next cycle as soon as the current one has nothing left to
    // grant, so its first node's command and token overlap the current cycle's last report.
    if (live >= 2 || (live == 1 && issued_ < slot_count_)) return;
  } else if (live > 0) {
    return;
  }
  if (!time_reached(now, next_cycle_us_)) return;

  const uint32_t cycle = planned_cycles_;
  const size_t idx = cycle & 1;
  open_slots_[idx] = 0;
  expected_mask_[idx] = 0;
  reported_mask_[idx] = 0;
  cycle_start_us_[idx] = now;
  for (uint8_t node = proto::address::kLocalFirst; node <= proto::address::kLocalLast; ++node) {
    if (!enabled(node)) continue;
    const NodeEntry& e = nodes_[node - 1];
    if (e.config_pending) {
      insert_slot(slot_count_, Slot{SlotKind::kConfig, e.pending.address, node, 1, cycle, false, 0, false, 0, 0});
    } else if (e.presence == Presence::kActive) {
      insert_slot(slot_count_, Slot{SlotKind::kReport, node, node, 1, cycle, false, 0, false, 0, 0});
      expected_mask_[idx] = static_cast<uint8_t>(expected_mask_[idx] | (1u << (node - 1)));
    }
  }
  // At most one probe per cycle, round robin over the missing nodes: a dead node costs at most one slot
  // timeout per cycle. With nobody to poll the bus would be idle, so then probe every cycle.
  const uint32_t reprobe_us = expected_mask_[idx] != 0 ? static_cast<uint32_t>(config_.reprobe_period_ms) * 1000u : 0;
  for (uint8_t n = 1; n <= proto::kNumLocals; ++n) {
    const uint8_t node = static_cast<uint8_t>(1 + (probe_cursor_ + n - 1) % proto::kNumLocals);
    NodeEntry& e = nodes_[node - 1];
    if (!enabled(node) || e.presence == Presence::kActive || e.config_pending) continue;
    if (e.probed && !time_reached(now, e.last_probe_us + reprobe_us)) continue;
    e.probed = true;
    e.last_probe_us = now;
    probe_cursor_ = node;
    insert_slot(slot_count_, Slot{SlotKind::kProbe, node, node, 1, cycle, false, 0, false, 0, 0});
    break;
  }
  ++planned_cycles_;
  if (config_.cycle_period_us > 0) {
    next_cycle_us_ += config_.cycle_period_us;
    if (time_reached(now, next_cycle_us_)) next_cycle_us_ = now + config_.cycle_period_us;
  } else {
    next_cycle_us_ = expected_mask_[idx] == 0 ? now + kIdleCyclePeriodUs : now;  // no reports: no rush
  }
  finish_ready_cycles(now);  // an empty cycle (nobody to poll or probe) ends at once
}

bool LeadNode::slot_still_wanted(const Slot& slot) const {
  const NodeEntry& e = nodes_[slot.entry - 1];
  switch (slot.kind) {
    case SlotKind::kReport:
    case SlotKind::kRetry:
      return e.presence == Presence::kActive && !e.config_pending;
    case SlotKind::kConfig:
      return e.config_pending;
    case SlotKind::kProbe:
      return e.presence != Presence::kActive;
  }
  return false;
}

template <class M>
void LeadNode::send_bus(const M& msg, uint8_t destination, uint32_t now) {
  const size_t n =
      proto::encode_message(msg, proto::address::kLead, destination, bus_sequence_, frame_, sizeof frame_);
  if (n == 0 || hal_.bus.write_space() < n) return;  // the slot then times out and is retried
  hal_.bus.write(frame_, n);
  ++bus_sequence_;
  forward_idle_us_ = (time_reached(now, forward_idle_us_) ? now : forward_idle_us_) + bytes_us(n);
}

void LeadNode::write_prefix(Slot& slot, uint32_t now) {
  slot.prefix_sent = true;
  if (slot.kind == SlotKind::kReport) {
    send_bus(make_command(slot.node, now), slot.node, now);
  } else if (slot.kind == SlotKind::kConfig) {
    proto::NodeConfig msg;
    msg.config = nodes_[slot.entry - 1].pending;
    send_bus(msg, slot.entry, now);
  }
}

void LeadNode::write_grant(Slot& slot, uint32_t now) {
  if (slot.kind == SlotKind::kReport || slot.kind == SlotKind::kRetry) {
    send_bus(proto::Token{}, slot.node, now);
  } else {
    send_bus(proto::Ping{}, slot.node, now);
  }
  slot.grant_end_us = time_reached(now, forward_idle_us_) ? now : forward_idle_us_;
  slot.first_byte = false;
}

uint32_t LeadNode::grant_write_time(const Slot& next) const {
  // The next token must end after the return pair falls quiet (the last reply's predicted last byte),
  // plus two byte times of receiver latency and the guard.
  const uint32_t after_reply = return_quiet_us_ + bytes_us(2) + settings_.grant_guard_us - bytes_us(grant_bytes(next));
  if (issued_ > 0) return after_reply;  // pipelined behind a reply in progress: its end is predicted
  // Nothing granted, yet bytes still arrive: the rest of a reply the lead gave up on (its slot timed out
  // while a node that died mid-report held the front). Grant only once they stop, or this grant's answer
  // would be read as their tail, and every slot after it one reply late.
  const uint32_t silence_us = bytes_us(kSilenceBytes);
  if (last_poll_us_ - last_bus_byte_us_ >= silence_us) return after_reply;
  const uint32_t silent_at = last_bus_byte_us_ + silence_us;
  return static_cast<int32_t>(silent_at - after_reply) > 0 ? silent_at : after_reply;
}

void LeadNode::pump_bus(uint32_t now) {
  while (issued_ < slot_count_ && issued_ < 2) {
    Slot& s = slots_[issued_];
    if (!slot_still_wanted(s)) {
      const Slot dropped = s;
      for (size_t i = issued_ + 1; i < slot_count_; ++i) slots_[i - 1] = slots_[i];
      --slot_count_;
      slot_done(dropped.cycle, now);
      continue;
    }
    if (!s.prefix_sent) write_prefix(s, now);
    if (issued_ == 1 && !slots_[0].first_byte) break;  // the front may still answer
    if (!time_reached(now, grant_write_time(s))) break;
    write_grant(s, now);
    ++issued_;
  }
}

void LeadNode::on_bus_byte(uint8_t byte, uint32_t now) {
  last_bus_byte_us_ = now;
  if (issued_ == 0) return;  // nobody holds the return pair: noise (or a node stuck driving it)
  Slot& s = slots_[0];
  if (!s.first_byte) {
    if (!time_reached(now, s.grant_end_us)) return;  // before the grant ended: not an answer to it
    s.first_byte = true;
    s.first_byte_us = now;
    s.bytes = 0;
    bus_decoder_.reset();
    // The node sends its whole frame whatever we decode: a byte garbled into 0x00 ends our frame early,
    // not its transmission. Nobody else is granted before this predicted end.
    const uint32_t end = now + bytes_us(reply_bytes(s) - 1);
    if (static_cast<int32_t>(end - return_quiet_us_) > 0) return_quiet_us_ = end;
  }
  ++s.bytes;
  if (!bus_decoder_.push(byte)) {
    if (byte == 0) {
      finish_front(Outcome::kBadFrame, now);
    } else if (s.bytes >= reply_bytes(s)) {
      finish_front(Outcome::kTruncated, now);  // a whole reply's worth and no delimiter: it was lost
    }
    return;
  }
  const proto::Header& h = bus_decoder_.header();
  bool accepted = false;
  if (h.destination == proto::address::kLead && h.source == s.node) {
    if (s.kind == SlotKind::kReport || s.kind == SlotKind::kRetry) {
      proto::NodeReport r;
      if (bus_decoder_.decode(r) && proto::valid(r)) {
        accept_report(nodes_[s.node - 1], s, r, h.sequence, now);
        accepted = true;
      }
    } else {
      proto::Pong p;
      accepted = bus_decoder_.decode(p) && proto::valid(p) && accept_pong(s, p, now);
    }
  }
  finish_front(accepted ? Outcome::kFrame : Outcome::kBadFrame, now);
}

void LeadNode::check_slot_timeouts(uint32_t now) {
  while (issued_ > 0) {
    const Slot& f = slots_[0];
    const uint32_t deadline = f.first_byte ? f.first_byte_us + bytes_us(reply_bytes(f)) + config_.slot_timeout_us
                                           : f.grant_end_us + config_.slot_timeout_us;
    if (!time_reached(now, deadline)) return;
    finish_front(f.first_byte ? Outcome::kTruncated : Outcome::kTimeout, now);
  }
}

void LeadNode::attribute_decoder_errors(uint8_t node) {
  const proto::FrameDecoder::Counters& c = bus_decoder_.counters();
  proto::NodeStats& st = nodes_[node - 1].stats;
  bump(st.crc_errors, c.crc_errors - bus_counters_seen_.crc_errors);
  bump(st.framing_errors, (c.framing_errors - bus_counters_seen_.framing_errors) +
                              (c.unknown_types - bus_counters_seen_.unknown_types) +
                              (c.overruns - bus_counters_seen_.overruns) +
                              (c.version_mismatches - bus_counters_seen_.version_mismatches) +
                              (c.broadcast_sources - bus_counters_seen_.broadcast_sources));
  bus_counters_seen_ = c;
}

void LeadNode::finish_front(Outcome outcome, uint32_t now) {
  const Slot s = slots_[0];
  attribute_decoder_errors(s.entry);
  pop_front();
  --issued_;
  if (outcome == Outcome::kTruncated) bus_decoder_.reset();
  if (outcome != Outcome::kFrame) {
    if (outcome == Outcome::kTruncated) bump(nodes_[s.entry - 1].stats.framing_errors);
    if (s.kind == SlotKind::kReport || s.kind == SlotKind::kRetry) {
      report_failed(s, outcome == Outcome::kTimeout);
    } else if (s.kind == SlotKind::kConfig) {
      config_failed(nodes_[s.entry - 1], s.entry);
    }
  }
  slot_done(s.cycle, now);
}

void LeadNode::report_failed(const Slot& slot, bool timed_out) {
  NodeEntry& e = nodes_[slot.node - 1];
  if (timed_out) bump(e.stats.timeouts);
  e.snapshot.present = false;
  if (slot.attempt < kAttemptsPerReport) {
    // Retry right after whatever is already granted; the cycle is complete only when it is done.
    insert_slot(issued_, Slot{SlotKind::kRetry, slot.node, slot.entry, static_cast<uint8_t>(slot.attempt + 1),
                              slot.cycle, true, 0, false, 0, 0});
  }
}

void LeadNode::config_failed(NodeEntry& e, uint8_t node) {
  if (++e.config_attempts < kConfigAttempts) return;  // try again next cycle
  e.config_pending = false;
  if (e.ack_pending) {
    e.ack_pending = false;
    send_ack(proto::SetNodeConfig::kType, e.ack_sequence, AckResult::kTimeout);
  }
  log(LogLevel::kWarning, node, "node config not confirmed");
}

void LeadNode::accept_report(NodeEntry& e, const Slot& slot, const proto::NodeReport& r, uint8_t sequence,
                             uint32_t now) {
  bump(e.stats.reports_ok);
  if (e.have_sequence) bump(e.stats.seq_gaps, static_cast<uint8_t>(sequence - e.last_sequence - 1));
  e.have_sequence = true;
  e.last_sequence = sequence;
  e.stats.node = r.counters;
  e.info.reset_cause = r.reset_cause;
  proto::NodeSnapshot& s = e.snapshot;
  s.present = true;
  s.status = r.status;
  for (size_t i = 0; i < proto::kEncodersPerNode; ++i) {
    s.encoder_ticks[i] = r.encoder_ticks[i];
    s.encoder_raw[i] = r.encoder_raw[i];
  }
  for (size_t i = 0; i < proto::kMotorsPerNode; ++i) s.applied_duty[i] = r.applied_duty[i];
  for (size_t i = 0; i < 4; ++i) s.imu_quat[i] = r.imu_quat[i];
  e.have_data = true;
  e.data_us = now;
  reported_mask_[slot.cycle & 1] = static_cast<uint8_t>(reported_mask_[slot.cycle & 1] | (1u << (slot.node - 1)));
  if (observer_ != nullptr) observer_->report_accepted(slot.node, sequence, r);
}

bool LeadNode::accept_pong(const Slot& slot, const proto::Pong& pong, uint32_t now) {
  if (slot.kind == SlotKind::kConfig) {
    NodeEntry& old = nodes_[slot.entry - 1];
    if (!same_config(pong.config, old.pending)) return false;
    old.config_pending = false;
    const bool ack = old.ack_pending;
    const uint8_t ack_sequence = old.ack_sequence;
    old.ack_pending = false;
    if (slot.node != slot.entry) {
      nodes_[slot.node - 1] = old;  // the unit moved: its history goes with it
      old = NodeEntry{};
      old.probed = true;
      old.last_probe_us = now;
      log(LogLevel::kInfo, slot.node, "node moved from address ", slot.entry, true);
    }
    NodeEntry& e = nodes_[slot.node - 1];
    e.info.config = pong.config;
    e.presence = Presence::kActive;
    e.have_sequence = false;
    e.storing = true;
    e.storing_since_us = now;
    if (ack) send_ack(proto::SetNodeConfig::kType, ack_sequence, AckResult::kOk);
    return true;
  }
  NodeEntry& e = nodes_[slot.node - 1];
  e.info.present = true;
  e.info.firmware = pong.firmware;
  e.info.reset_cause = pong.reset_cause;
  e.info.schema_hash = pong.schema_hash;
  e.info.config = pong.config;
  e.have_sequence = false;
  if (pong.schema_hash != proto::kSchemaHash) {
    bump(stats_.node_schema_mismatches);
    if (e.presence != Presence::kForeign) log(LogLevel::kError, slot.node, "node runs another packet spec: reflash it; not polled");
    e.presence = Presence::kForeign;
    e.snapshot.present = false;
    return true;
  }
  if (e.presence != Presence::kActive) log(LogLevel::kInfo, slot.node, "node joined");
  e.presence = Presence::kActive;
  e.missed_cycles = 0;
  e.snapshot.present = true;
  if (configured_ && pong.config.command_timeout_ms != config_.node_command_timeout_ms) {
    e.pending = pong.config;
    e.pending.command_timeout_ms = config_.node_command_timeout_ms;
    e.config_pending = true;
    e.config_attempts = 0;
    e.ack_pending = false;
  }
  return true;
}

void LeadNode::slot_done(uint32_t cycle, uint32_t now) {
  --open_slots_[cycle & 1];
  finish_ready_cycles(now);
}

void LeadNode::finish_ready_cycles(uint32_t now) {
  while (finished_cycles_ != planned_cycles_ && open_slots_[finished_cycles_ & 1] == 0) {
    finish_cycle(finished_cycles_, now);
    ++finished_cycles_;
  }
}

void LeadNode::finish_cycle(uint32_t cycle, uint32_t now) {
  const size_t idx = cycle & 1;
  for (NodeEntry& e : nodes_)  // data older than half the clock's range: its age could no longer be told
    if (e.have_data && now - e.data_us > 0x7FFFFFFFu) e.have_data = false;
  for (uint8_t node = proto::address::kLocalFirst; node <= proto::address::kLocalLast; ++node) {
    const uint8_t bit = static_cast<uint8_t>(1u << (node - 1));
    if (!(expected_mask_[idx] & bit)) continue;
    NodeEntry& e = nodes_[node - 1];
    if (reported_mask_[idx] & bit) {
      e.missed_cycles = 0;
      e.storing = false;
      continue;
    }
    e.snapshot.present = false;
    if (e.storing && now - e.storing_since_us < kConfigStoreGraceUs) continue;  // busy writing its flash
    e.storing = false;
    if (++e.missed_cycles >= kMissedCyclesBeforeLost && e.presence == Presence::kActive) {
      e.presence = Presence::kLost;
      e.info.present = false;
      e.probed = true;
      e.last_probe_us = now;
      log(LogLevel::kWarning, node, "node lost: re-probing");
    }
  }
  bump(stats_.cycles);
  if (config_.cycle_period_us > 0 && time_reached(now, cycle_start_us_[idx] + config_.cycle_period_us))
    bump(stats_.cycle_overruns);
  if (observer_ != nullptr) observer_->cycle_finished(cycle, expected_mask_[idx], reported_mask_[idx]);
  send_snapshot(cycle, now);
}

uint32_t LeadNode::next_due_us() const {
  const uint32_t now = last_poll_us_;
  uint32_t due = next_pressure_us_;
  auto earliest = [&due, now](uint32_t t) {
    if (static_cast<int32_t>(t - now) < 0) t = now;
    if (static_cast<int32_t>(t - due) < 0) due = t;
  };
  if (!host_timed_out_) earliest(last_host_command_us_ + static_cast<uint32_t>(config_.host_timeout_ms) * 1000u);
  if (config_.stats_period_ms > 0) earliest(next_stats_us_);
  if (log_count_ > 0) earliest(now);  // waiting for room on the host link
  if (planned_cycles_ == finished_cycles_ || (config_.cycle_period_us == 0 && issued_ == slot_count_))
    earliest(next_cycle_us_);
  if (issued_ > 0) {
    const Slot& f = slots_[0];
    earliest(f.first_byte ? f.first_byte_us + bytes_us(reply_bytes(f)) + config_.slot_timeout_us
                          : f.grant_end_us + config_.slot_timeout_us);
    if (issued_ == 1 && slot_count_ > 1 && f.first_byte) earliest(grant_write_time(slots_[1]));
  } else if (slot_count_ > 0) {
    earliest(grant_write_time(slots_[0]));
  }
  return due;
}

}  // namespace node
}  // namespace panovine
