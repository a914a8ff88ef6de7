#include "local_node.h"

#include "bus_timing.h"
#include "version.h"

namespace panovine {
namespace node {

using proto::NodeStatus;

LocalNode::LocalNode(const LocalHal& hal, const LocalSettings& settings, proto::ResetCause reset_cause)
    : hal_(hal),
      settings_(settings),
      reset_cause_(reset_cause),
      store_(hal.storage),
      imu_(hal.i2c, settings.imu_address, settings.imu_mode),
      encoders_{EncoderTracker(settings.encoder), EncoderTracker(settings.encoder)},
      config_(default_node_config(settings.default_address)) {}

void LocalNode::begin() {
  proto::NodeConfigData stored;
  if (store_.load(stored)) {
    config_ = stored;
    config_stored_ = true;
  }
  apply_config(config_);
  const uint32_t now = hal_.clock.micros();
  boot_us_ = now;
  last_command_us_ = now;
  last_valid_frame_us_ = now;
  next_control_us_ = now;
  last_grant_us_ = now;  // as if granted at boot: the IMU waits for the bus's rhythm, or kNotPolledUs
  imu_.start(now);
  for (uint8_t ch = 0; ch < proto::kEncodersPerNode; ++ch) encoders_[ch].start(hal_.encoders.read_encoder(ch));
  for (uint8_t ch = 0; ch < proto::kMotorsPerNode; ++ch) hal_.motors.apply(ch, MotorDrive{});
  hal_.bus.set_baud(kSupportedBauds[baud_index_]);
}

void LocalNode::apply_config(const proto::NodeConfigData& config) {
  config_ = config;
  loop_.deadband_ticks = config.position_deadband_ticks;
  loop_.gain = config.position_gain;
  loop_.stall_timeout_us = static_cast<uint32_t>(config.stall_timeout_ms) * 1000u;
}

uint32_t LocalNode::baud() const { return kSupportedBauds[baud_index_]; }

void LocalNode::poll() {
  const uint32_t now = hal_.clock.micros();
  hal_.watchdog.kick();
  const bool may_reply = !rx_after_block_;
  rx_after_block_ = false;
  while (hal_.bus.available() > 0) {
    const int byte = hal_.bus.read();
    if (byte < 0) break;
    if (decoder_.push(static_cast<uint8_t>(byte))) handle_frame(now, may_reply);
  }
  if (fresh_boot_ && now - boot_us_ >= kBootedFlagUs) fresh_boot_ = false;  // (not again after the clock wraps)
  if (time_reached(now, next_control_us_)) control_step(now);
  check_command_timeout(now);
  hunt_baud(now);
  if (!store_config_when_quiet(now)) read_imu_when_quiet(now);
}

bool LocalNode::store_config_when_quiet(uint32_t now) {
  // Flash writes block for milliseconds: do it right after a reply, when this node's next grant is furthest
  // away (the lead's confirming PING then already has its answer), or when nobody polls.
  if (!store_pending_ || !(replied_this_poll_ || time_reached(now, last_grant_us_ + kNotPolledUs))) {
    replied_this_poll_ = false;
    return false;
  }
  replied_this_poll_ = false;
  store_pending_ = false;
  // A byte that finds its flash sector full blocks for a sector erase (up to kWorstByteWriteMs, longer than
  // the run-time watchdog): the motors are braked rather than left running blind, and the watchdog gets
  // the storage timeout for the write (kicked after every byte), so it cannot reset the node mid-record.
  brake_now(now);
  hal_.watchdog.set_timeout_ms(kStorageWatchdogMs);
  config_stored_ = store_.save(config_, hal_.watchdog) || config_stored_;
  hal_.watchdog.set_timeout_ms(settings_.watchdog_ms);
  rx_after_block_ = true;
  return true;
}

void LocalNode::brake_now(uint32_t now) {
  for (uint8_t ch = 0; ch < proto::kMotorsPerNode; ++ch) {
    motors_[ch].stop();
    const EncoderTracker& enc = encoders_[ch];
    hal_.motors.apply(ch, motors_[ch].update(now, enc.ticks(), !enc.fault(), loop_));
  }
}

void LocalNode::latch_estop(uint32_t now) {
  estop_latched_ = true;
  estop_ = true;
  brake_now(now);
}

void LocalNode::handle_frame(uint32_t now, bool may_reply) {
  const proto::Header& h = decoder_.header();
  if (h.source != proto::address::kLead) return;
  if (have_lead_sequence_) bump(seq_gaps_, static_cast<uint8_t>(h.sequence - last_lead_sequence_ - 1));
  have_lead_sequence_ = true;
  last_lead_sequence_ = h.sequence;
  last_valid_frame_us_ = now;
  good_baud_index_ = baud_index_;
  hunting_ = false;
  // Broadcast: only NODE_ESTOP. A broadcast grant would make every node answer at once.
  if (h.destination == proto::address::kBroadcast) {
    if (h.type == proto::NodeEstop::kType) latch_estop(now);
    return;
  }
  if (h.destination != config_.address) return;

  switch (h.type) {
    case proto::NodeCommand::kType: {
      proto::NodeCommand cmd;
      if (decoder_.decode(cmd) && proto::valid(cmd)) {
        apply_command(cmd, h.sequence, now);
      } else {
        bump(invalid_frames_);
      }
      break;
    }
    case proto::Token::kType:
      note_grant(now, true);
      if (may_reply) reply_report();
      break;
    case proto::Ping::kType:
      note_grant(now, false);
      if (may_reply) reply_pong(now);
      break;
    case proto::NodeConfig::kType: {
      proto::NodeConfig msg;
      if (decoder_.decode(msg) && proto::valid(msg)) {
        apply_config(msg.config);  // at once; written to flash after the PING that confirms it
        store_pending_ = true;
      } else {
        bump(invalid_frames_);
      }
      break;
    }
    default:
      break;  // nothing else is addressed to a local
  }
}

void LocalNode::apply_command(const proto::NodeCommand& cmd, uint8_t sequence, uint32_t now) {
  command_sequence_ = sequence;
  last_command_us_ = now;
  had_command_ = true;
  command_timed_out_ = false;
  // The lead's commands carry its e-stop from the moment it latched it (they queue behind its NODE_ESTOP),
  // so one without the flag means the lead has cleared it.
  if (!(cmd.lead_status & proto::LeadStatus::kEstop)) estop_latched_ = false;
  estop_ = estop_latched_ || (cmd.lead_status & (proto::LeadStatus::kEstop | proto::LeadStatus::kHostTimeout)) != 0;
  for (uint8_t ch = 0; ch < proto::kMotorsPerNode; ++ch) {
    if (estop_) {
      motors_[ch].stop();
    } else {
      motors_[ch].command(cmd.motors.motor[ch], now);
    }
  }
}

void LocalNode::note_grant(uint32_t now, bool token) {
  // The time between two tokens predicts the next one; PINGs (re-probes) come at another rate.
  const uint32_t interval = now - last_grant_us_;
  if (token) grant_interval_us_ = had_token_ && interval < kNotPolledUs ? interval : 0;
  had_token_ = had_token_ || token;
  last_grant_us_ = now;
}

template <class M>
bool LocalNode::send(const M& msg) {
  const size_t n = proto::encode_message(msg, config_.address, proto::address::kLead, tx_sequence_, frame_, sizeof frame_);
  if (n == 0 || hal_.bus.write_space() < n) return false;
  hal_.bus.write(frame_, n);
  ++tx_sequence_;
  replied_this_poll_ = true;
  return true;
}

void LocalNode::reply_report() {
  proto::NodeReport r;
  r.status = status();
  r.reset_cause = reset_cause_;
  r.command_sequence = command_sequence_;
  for (uint8_t ch = 0; ch < proto::kEncodersPerNode; ++ch) {
    r.encoder_ticks[ch] = encoders_[ch].ticks();
    r.encoder_raw[ch] = encoders_[ch].raw();
  }
  for (uint8_t ch = 0; ch < proto::kMotorsPerNode; ++ch) r.applied_duty[ch] = motors_[ch].applied_duty();
  for (int i = 0; i < 4; ++i) r.imu_quat[i] = imu_.quaternion()[i];
  r.counters = counters();
  if (send(r)) ++reports_sent_;
}

void LocalNode::reply_pong(uint32_t now) {
  proto::Pong p;
  p.schema_hash = proto::kSchemaHash;
  p.firmware = kFirmwareVersion;
  p.reset_cause = reset_cause_;
  p.uptime_ms = (now - boot_us_) / 1000u;
  p.config = config_;
  send(p);
}

void LocalNode::control_step(uint32_t now) {
  next_control_us_ += settings_.control_period_us;
  if (time_reached(now, next_control_us_)) next_control_us_ = now + settings_.control_period_us;  // fell behind
  for (uint8_t ch = 0; ch < proto::kEncodersPerNode; ++ch)
    encoders_[ch].update(hal_.encoders.read_encoder(ch), config_.encoder_jump_limit);
  for (uint8_t ch = 0; ch < proto::kMotorsPerNode; ++ch) {
    const EncoderTracker& enc = encoders_[ch];
    hal_.motors.apply(ch, motors_[ch].update(now, enc.ticks(), !enc.fault(), loop_));
  }
}

uint32_t LocalNode::command_deadline_us() const {
  return last_command_us_ + static_cast<uint32_t>(config_.command_timeout_ms) * 1000u;
}

void LocalNode::check_command_timeout(uint32_t now) {
  if (command_timed_out_ || !time_reached(now, command_deadline_us())) return;
  command_timed_out_ = true;
  if (had_command_) bump(command_timeouts_);
  for (uint8_t ch = 0; ch < proto::kMotorsPerNode; ++ch) motors_[ch].stop();
}

uint32_t LocalNode::baud_dwell_us() const {
  const uint32_t quarter = static_cast<uint32_t>(config_.command_timeout_ms) * 250u;
  return quarter > kMinBaudDwellUs ? quarter : kMinBaudDwellUs;
}

void LocalNode::hunt_baud(uint32_t now) {
  // Silent for a whole command timeout: the lead may have moved to another rate (SET_CONFIG), or the cable
  // is out. Try the other rates in turn, going back to the last good one every other step, so a node
  // finds a new rate within 10 dwells and is back within 2 when the old one returns.
  const uint32_t wait = hunting_ ? baud_dwell_us() : static_cast<uint32_t>(config_.command_timeout_ms) * 1000u;
  if (!time_reached(now, last_valid_frame_us_ + wait)) return;
  constexpr size_t kRates = sizeof kSupportedBauds / sizeof kSupportedBauds[0];
  hunting_ = true;
  ++hunt_step_;
  size_t next = good_baud_index_;
  if (hunt_step_ % 2 == 1) next = (good_baud_index_ + 1 + (hunt_step_ / 2) % (kRates - 1)) % kRates;
  baud_index_ = next;
  hal_.bus.set_baud(kSupportedBauds[baud_index_]);
  decoder_.reset();
  last_valid_frame_us_ = now;
}

void LocalNode::read_imu_when_quiet(uint32_t now) {
  if (!imu_.due(now)) return;
  // Quiet: not polled lately, or the next token (one interval after the last) is far enough away.
  bool quiet = time_reached(now, last_grant_us_ + kNotPolledUs);
  if (!quiet && grant_interval_us_ > 0)
    quiet = time_reached(last_grant_us_ + grant_interval_us_, now + kI2cBudgetUs + settings_.grant_margin_us);
  const bool overdue = time_reached(now, imu_.next_due_us() + kImuOverdueUs);
  if ((quiet || overdue) && imu_.poll(now)) rx_after_block_ = true;
}

uint32_t LocalNode::next_due_us() const {
  uint32_t due = next_control_us_;
  auto earliest = [&due](uint32_t t) {
    if (static_cast<int32_t>(t - due) < 0) due = t;
  };
  if (!command_timed_out_) earliest(command_deadline_us());
  earliest(last_valid_frame_us_ + (hunting_ ? baud_dwell_us() : static_cast<uint32_t>(config_.command_timeout_ms) * 1000u));
  earliest(imu_.next_due_us());
  return due;
}

uint16_t LocalNode::status() const {
  const uint32_t now = hal_.clock.micros();
  uint16_t s = 0;
  if (command_timed_out_) s |= NodeStatus::kCommandTimeout;
  if (estop_) s |= NodeStatus::kEstop;
  if (encoders_[0].fault()) s |= NodeStatus::kEncoder0Fault;
  if (encoders_[1].fault()) s |= NodeStatus::kEncoder1Fault;
  if (imu_.fault()) s |= NodeStatus::kImuFault;
  if (motors_[0].stalled()) s |= NodeStatus::kMotor0Stall;
  if (motors_[1].stalled()) s |= NodeStatus::kMotor1Stall;
  if (fresh_boot_ && now - boot_us_ < kBootedFlagUs) s |= NodeStatus::kBooted;
  if (!config_stored_) s |= NodeStatus::kDefaultAddress;
  if (motors_[0].on_target()) s |= NodeStatus::kMotor0OnTarget;
  if (motors_[1].on_target()) s |= NodeStatus::kMotor1OnTarget;
  return s;
}

proto::NodeCounters LocalNode::counters() const {
  const proto::FrameDecoder::Counters& d = decoder_.counters();
  proto::NodeCounters c;
  c.rx_ok = saturate16(d.frames_ok);
  c.crc_errors = saturate16(d.crc_errors);
  c.framing_errors = saturate16(d.framing_errors + d.unknown_types + d.broadcast_sources + invalid_frames_);
  c.overruns = saturate16(d.overruns);
  c.seq_gaps = seq_gaps_;
  c.command_timeouts = command_timeouts_;
  c.schema_mismatches = saturate16(d.version_mismatches);
  return c;
}

}  // namespace node
}  // namespace panovine
