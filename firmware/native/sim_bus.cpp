#include "sim_bus.h"

#include <math.h>
#include <string.h>

#include <algorithm>

namespace panovine {
namespace sim {

namespace {

constexpr uint64_t kPlantStepNs = 100000;
constexpr double kPlantStepS = 1e-4;
constexpr uint64_t kI2cBitNs = 2500;          // 400 kHz
constexpr uint64_t kStorageReadNs = 20000;  // the core scans a sector's log for the byte's latest entry
constexpr double kAdcFullScaleVolts = 3.3;
constexpr double kAdcMaxCounts = 4095.0;
constexpr double kPressureFullScaleVolts = 10.0;  // the lead's default PressureScale (10000 mV at 4095)
constexpr double kPi = 3.14159265358979323846;
// Built-in plant: a geared DC motor and its shaft encoder.
constexpr double kMaxSpeedRadS = 2 * kPi * 20;  // 1200 rpm at full duty
constexpr double kDriveTauS = 0.02;
constexpr double kBrakeTauS = 0.005;
constexpr double kCoastTauS = 0.2;
// Every node's clock starts half a second before its 32-bit microsecond counter wraps.
constexpr uint64_t kClockOffsetNs = (uint64_t{1} << 32) * 1000u - 500000000u;

uint64_t byte_ns(uint32_t baud) { return (uint64_t{10} * 1000000000u + baud / 2) / baud; }

uint64_t i2c_ns(size_t bytes) { return (bytes * 9 + 2) * kI2cBitNs; }

bool overlaps(const Transmitter& t, uint64_t start, uint64_t end) {
  return t.de && t.de_since_ns < end && t.de_until_ns > start;
}

}  // namespace

// ---- small parts ------------------------------------------------------------------------------------------

uint64_t Rng::next() {
  state_ ^= state_ >> 12;
  state_ ^= state_ << 25;
  state_ ^= state_ >> 27;
  return state_ * 0x2545F4914F6CDD1Dull;
}

double Rng::uniform() { return static_cast<double>(next() >> 11) * (1.0 / 9007199254740992.0); }

double Rng::normal() {
  const double u1 = uniform() + 1e-300;
  const double u2 = uniform();
  return sqrt(-2.0 * log(u1)) * cos(2 * kPi * u2);
}

bool ByteQueue::push(uint8_t b) {
  if (size_ == data_.size()) return false;
  data_[(head_ + size_) % data_.size()] = b;
  ++size_;
  return true;
}

int ByteQueue::pop() {
  if (size_ == 0) return -1;
  const uint8_t b = data_[head_];
  head_ = (head_ + 1) % data_.size();
  --size_;
  return b;
}

uint64_t PollContext::now_ns() const { return bus->now_ns() + elapsed_ns; }

void PollContext::feed_watchdog() {
  const uint64_t t = now_ns();
  if (t - last_kick_ns >= watchdog_timeout_ns) watchdog_fired = true;
  last_kick_ns = t;
}

size_t SimUart::write(const uint8_t* data, size_t length) {
  size_t n = 0;
  while (n < length && tx.push(data[n])) ++n;
  last_write_ns = ctx_.now_ns();
  ctx_.bus->uart_written(owner_, data, n);
  return n;
}

bool SimUart::receive(uint8_t byte, uint64_t now_ns) {
  constexpr size_t kWatermark = 2;
  if (fifo_count < sizeof fifo) fifo[fifo_count++] = byte;  // a full FIFO drops it (an overrun)
  if (fifo_count < kWatermark) {
    fifo_flush_ns = now_ns + byte_ns(baud);
    return false;
  }
  for (size_t i = 0; i < fifo_count; ++i) rx.push(fifo[i]);
  fifo_count = 0;
  fifo_flush_ns = kNever;
  return true;
}

bool SimUart::flush_fifo_if_idle(uint64_t now_ns) {
  if (fifo_count == 0 || fifo_flush_ns > now_ns) return false;
  for (size_t i = 0; i < fifo_count; ++i) rx.push(fifo[i]);
  fifo_count = 0;
  fifo_flush_ns = kNever;
  return true;
}

void SimUart::clear() {
  rx.clear();
  tx.clear();
  fifo_count = 0;
  fifo_flush_ns = kNever;
}

size_t SimHostLink::write(const uint8_t* data, size_t length) {
  size_t n = 0;
  while (n < length && to_host.push(data[n])) ++n;
  return n;
}

uint16_t SimAnalog::read_encoder(uint8_t channel) {
  double v = counts[channel] + (noise_ > 0 ? noise_ * rng_.normal() : 0.0);
  v = floor(v + 0.5);
  return static_cast<uint16_t>(std::min(std::max(v, 0.0), kAdcMaxCounts));
}

bool SimBno055::answers(uint8_t address) { return present && address == node::Bno055::kDefaultAddress; }

bool SimBno055::write(uint8_t address, const uint8_t* data, size_t length) {
  if (!answers(address)) {
    ctx_.elapsed_ns += i2c_ns(1);  // NACK after the address byte
    return false;
  }
  ctx_.elapsed_ns += i2c_ns(1 + length);
  if (length >= 2 && data[0] == node::Bno055::kRegOprMode) mode = data[1];
  return true;
}

bool SimBno055::read(uint8_t address, uint8_t reg, uint8_t* out, size_t length) {
  if (!answers(address)) {
    ctx_.elapsed_ns += i2c_ns(1);
    return false;
  }
  ctx_.elapsed_ns += i2c_ns(2) + i2c_ns(1 + length);
  uint8_t regs[0x40] = {};
  regs[node::Bno055::kRegChipId] = node::Bno055::kChipId;
  regs[node::Bno055::kRegOprMode] = mode;
  if (mode != node::Bno055::kModeConfig) {
    for (int i = 0; i < 4; ++i) {
      const double q = std::min(std::max(quat[i], -1.0), 1.0);
      const int16_t v = static_cast<int16_t>(lround(q * 16384.0));
      regs[node::Bno055::kRegQuaternionW + 2 * i] = static_cast<uint8_t>(v);
      regs[node::Bno055::kRegQuaternionW + 2 * i + 1] = static_cast<uint8_t>(static_cast<uint16_t>(v) >> 8);
    }
  }
  for (size_t i = 0; i < length; ++i) out[i] = reg + i < sizeof regs ? regs[reg + i] : 0;
  return true;
}

bool SimStorage::read(size_t offset, uint8_t* out, size_t length) {
  ctx_.elapsed_ns += kStorageReadNs;
  if (offset + length > bytes.size()) return false;
  memcpy(out, bytes.data() + offset, length);
  return true;
}

bool SimStorage::write(size_t offset, const uint8_t* data, size_t length) {
  if (offset + length > bytes.size()) return false;
  const uint64_t start = ctx_.elapsed_ns;
  for (size_t i = 0; i < length && !ctx_.watchdog_fired; ++i) write_byte(offset + i, data[i]);
  busy_ns += ctx_.elapsed_ns - start;
  return !ctx_.watchdog_fired;  // the MCU went into reset mid-write: the rest never reached the flash
}

void SimStorage::write_byte(size_t address, uint8_t value) {
  // eeprom.c's layout: 4 consecutive addresses share a sector, sectors taken round robin.
  const size_t sector = (address >> 2) % kSectors;
  const uint64_t program_ns = ctx_.bus->config().flash_program_ns;
  ctx_.elapsed_ns += kStorageReadNs;
  if (bytes[address] == value) return;  // the core skips a byte that is already stored
  bytes[address] = value;
  if (log_entries[sector] < kEntriesPerSector) {
    ++log_entries[sector];
    ctx_.elapsed_ns += program_ns;
    return;
  }
  size_t held = 0;
  for (size_t a = 0; a < kSize; ++a)
    if ((a >> 2) % kSectors == sector && bytes[a] != 0xFF) ++held;
  ctx_.elapsed_ns += ctx_.bus->config().flash_erase_ns + held * program_ns;
  log_entries[sector] = held;
  ++erases;
}

void SimStorage::fill() {
  for (uint8_t& b : bytes) b = 0x5A;
  for (size_t& n : log_entries) n = kEntriesPerSector;
}

Unit::Unit(SimBus& bus, uint32_t n, uint64_t clock_offset_ns)
    : number(n),
      ctx{&bus, clock_offset_ns},
      clock(ctx),
      watchdog(ctx),
      uart(ctx, this, 1024, 192),  // Teensy: 64-byte rings plus addMemoryForRead/Write
      analog(bus.rng(), bus.config().encoder_noise_counts),
      imu(ctx),
      storage(ctx) {}

// ---- the bus ------------------------------------------------------------------------------------------------

SimBus::SimBus(const pv_sim_config& config)
    : config_(config),
      rng_(config.seed),
      lead_ctx_{this, kClockOffsetNs, 0, 0, config.watchdog_ns},
      lead_clock_(lead_ctx_),
      lead_watchdog_(lead_ctx_),
      host_(config.host_queue_bytes),
      lead_uart_(lead_ctx_, nullptr, 4096, 1024),
      forward_{} {
  for (uint32_t n = 1; n <= config.num_nodes; ++n) {
    units_.push_back(std::make_unique<Unit>(*this, n, kClockOffsetNs - uint64_t{37000000} * n));
    Unit& u = *units_.back();
    u.plant.enabled = config.builtin_plant != 0;
    u.boot_at_ns = 0;
  }
  lead_.emplace(node::LeadHal{lead_clock_, host_, lead_uart_, pressure_, lead_watchdog_}, node::LeadSettings{},
                proto::ResetCause::kPowerOn, this);
  lead_->begin();
  for (auto& u : units_) boot(*u);
}

Unit* SimBus::unit(uint32_t number) {
  return number >= 1 && number <= units_.size() ? units_[number - 1].get() : nullptr;
}
const Unit* SimBus::unit(uint32_t number) const {
  return number >= 1 && number <= units_.size() ? units_[number - 1].get() : nullptr;
}

uint8_t SimBus::garble(uint8_t byte) {
  uint8_t flip = static_cast<uint8_t>(1u << (rng_.next() % 8));
  return static_cast<uint8_t>(byte ^ flip);
}

void SimBus::boot(Unit& u) {
  node::LocalSettings settings;
  settings.default_address = static_cast<uint8_t>(u.number);
  settings.watchdog_ms = static_cast<uint32_t>(config_.watchdog_ns / 1000000u);
  u.ctx.elapsed_ns = 0;
  u.node.emplace(node::LocalHal{u.clock, u.uart, u.motors, u.analog, u.imu, u.storage, u.watchdog}, settings,
                 u.boot_cause);
  u.ctx.last_kick_ns = now_ns_;
  u.ctx.watchdog_timeout_ns = config_.watchdog_ns;  // the board's main starts it before the node
  u.ctx.watchdog_fired = false;
  u.node->begin();
  u.busy_until_ns = now_ns_ + u.ctx.elapsed_ns;
  u.boot_at_ns = kNever;
  u.pending = false;
  u.due_ns = u.busy_until_ns;
  ++u.boots;
}

void SimBus::reset(Unit& u, proto::ResetCause cause) {
  u.node.reset();
  u.uart.clear();
  u.uart.baud = node::kDefaultBaud;
  u.tx.on_wire = false;  // a byte cut off mid-frame simply never arrives
  u.tx.next_start_ns = kNever;
  if (u.tx.de && u.tx.de_until_ns > now_ns_ && !u.stuck) u.tx.de_until_ns = now_ns_;
  for (auto& out : u.motors.outputs) out = node::MotorDrive{};  // pins float: the drivers' nSLEEP pull-down
  u.imu.power_cycle();
  u.sent.reset();
  u.boot_cause = cause;
  u.boot_at_ns = now_ns_ + config_.boot_ns;
  if (u.powered && u.de_float_ns > 0 && !u.stuck) {  // no pull-down: the floating DE reads high meanwhile
    u.tx.de = true;
    u.tx.de_since_ns = now_ns_;
    u.tx.de_until_ns = now_ns_ + u.de_float_ns;
  }
}

void SimBus::set_power(Unit& u, bool on) {
  if (on == u.powered) return;
  u.powered = on;
  reset(u, proto::ResetCause::kPowerOn);
  if (!on) u.boot_at_ns = kNever;
}

void SimBus::set_stuck(Unit& u, bool stuck) {
  u.stuck = stuck;
  if (stuck) {
    u.tx.de = true;
    u.tx.de_since_ns = now_ns_;
    u.tx.de_until_ns = kNever;
    ++stats_.collisions;  // counted like any second driver: the bus now always has one more
  } else if (!u.tx.on_wire) {
    u.tx.de_until_ns = now_ns_;
  }
}

void SimBus::uart_written(Unit* owner, const uint8_t* data, size_t length) {
  if (owner == nullptr) {
    if (!forward_.on_wire && forward_.next_start_ns == kNever) forward_.next_start_ns = lead_uart_.last_write_ns;
    return;
  }
  Unit& u = *owner;
  if (u.mute) {
    u.uart.tx.clear();  // its driver never switches on
    return;
  }
  for (size_t i = 0; i < length; ++i) {
    if (!u.sent.push(data[i])) continue;
    proto::NodeReport r;
    if (!u.sent.decode(r)) continue;
    Unit::SentReport& rec = u.sent_reports[u.sent_next++ % (sizeof u.sent_reports / sizeof u.sent_reports[0])];
    rec.address = u.sent.header().source;
    rec.sequence = u.sent.header().sequence;
    proto::encode_payload(r, rec.payload);
  }
  if (!u.tx.on_wire && u.tx.next_start_ns == kNever) {
    const uint64_t t = u.uart.last_write_ns;
    const bool driver_on = u.tx.de && u.tx.de_until_ns > t;
    u.tx.next_start_ns = driver_on ? t : t + config_.turnaround_ns;
  }
}

void SimBus::start_next_byte(Transmitter& tx, ByteQueue& queue, uint32_t baud) {
  const int b = queue.pop();
  tx.next_start_ns = kNever;
  if (b < 0) return;
  tx.on_wire = true;
  tx.byte = static_cast<uint8_t>(b);
  tx.baud = baud;
  tx.start_ns = now_ns_;
  tx.end_ns = now_ns_ + byte_ns(baud);
}

void SimBus::finish_forward_byte() {
  forward_.on_wire = false;
  ++stats_.forward_bytes;
  for (auto& up : units_) {
    Unit& u = *up;
    if (!u.powered || !u.node.has_value()) continue;
    if (rng_.chance(drop_rate[PV_PAIR_FORWARD])) {
      ++stats_.forward_dropped;
      continue;
    }
    uint8_t b = forward_.byte;
    if (u.uart.baud != forward_.baud || rng_.chance(error_rate[PV_PAIR_FORWARD])) {
      b = garble(b);
      ++stats_.forward_corrupted;
    }
    if (u.uart.receive(b, now_ns_)) u.pending = true;
  }
  if (!lead_uart_.tx.empty()) forward_.next_start_ns = now_ns_;
}

void SimBus::finish_return_byte(Unit& u) {
  u.tx.on_wire = false;
  ++stats_.return_bytes;
  bool collided = false;
  for (auto& other : units_)
    if (other.get() != &u && overlaps(other->tx, u.tx.start_ns, u.tx.end_ns)) collided = true;
  if (collided) ++stats_.collided_bytes;
  if (rng_.chance(drop_rate[PV_PAIR_RETURN])) {
    ++stats_.return_dropped;
  } else {
    uint8_t b = u.tx.byte;
    if (collided || lead_uart_.baud != u.tx.baud || rng_.chance(error_rate[PV_PAIR_RETURN])) {
      b = garble(b);
      ++stats_.return_corrupted;
    }
    if (lead_uart_.receive(b, now_ns_)) lead_pending_ = true;
  }
  if (!u.uart.tx.empty()) {
    u.tx.next_start_ns = now_ns_;
  } else if (!u.stuck) {
    u.tx.de_until_ns = now_ns_ + config_.driver_release_ns;
  }
}

uint64_t SimBus::due_from_us(const PollContext& ctx, uint32_t due_us) const {
  const uint64_t local_ns = now_ns_ + ctx.clock_offset_ns;
  const uint32_t now_us = static_cast<uint32_t>(local_ns / 1000u);
  const int32_t delta = static_cast<int32_t>(due_us - now_us);
  if (delta <= 0) return now_ns_;
  return (local_ns / 1000u + static_cast<uint64_t>(delta)) * 1000u - ctx.clock_offset_ns;
}

void SimBus::poll_lead() {
  lead_ctx_.elapsed_ns = 0;
  lead_->poll();
  lead_pending_ = false;
  // A loop with work still due now spins: next look one microsecond later.
  lead_due_ns_ = std::max(due_from_us(lead_ctx_, lead_->next_due_us()), now_ns_ + 1000u);
}

void SimBus::poll_unit(Unit& u) {
  u.ctx.elapsed_ns = 0;
  u.node->poll();
  if (u.ctx.watchdog_fired) {  // a blocking call outlasted the watchdog
    reset(u, proto::ResetCause::kWatchdog);
    return;
  }
  u.busy_until_ns = now_ns_ + u.ctx.elapsed_ns;
  u.pending = false;
  u.due_ns = std::max({due_from_us(u.ctx, u.node->next_due_us()), u.busy_until_ns, now_ns_ + 1000u});
}

void SimBus::step_plant(Unit& u, double dt) {
  for (int ch = 0; ch < 2; ++ch) {
    const node::MotorDrive& d = u.motors.outputs[ch];
    double target = 0, tau = kCoastTauS;
    if (!d.asleep) {
      tau = d.duty == 0 ? kBrakeTauS : kDriveTauS;
      target = (d.reverse ? -1.0 : 1.0) * (d.duty / 10000.0) * kMaxSpeedRadS;
    }
    u.plant.velocity[ch] += (target - u.plant.velocity[ch]) * std::min(1.0, dt / tau);
    u.plant.angle[ch] += u.plant.velocity[ch] * dt;
    const double turns = u.plant.angle[ch] / (2 * kPi);
    u.analog.counts[ch] = (turns - floor(turns)) * 4096.0;
  }
}

uint64_t SimBus::next_event_ns() const {
  uint64_t t = kNever;
  auto consider = [&t](uint64_t v) { t = std::min(t, v); };
  consider(forward_.on_wire ? forward_.end_ns : forward_.next_start_ns);
  consider(lead_pending_ ? now_ns_ : lead_due_ns_);
  consider(lead_uart_.fifo_flush_ns);
  bool plant = false;
  for (const auto& up : units_) {
    const Unit& u = *up;
    if (!u.powered) continue;
    consider(u.tx.on_wire ? u.tx.end_ns : u.tx.next_start_ns);
    consider(u.uart.fifo_flush_ns);
    consider(u.boot_at_ns);
    if (!u.node.has_value()) continue;
    consider(u.ctx.last_kick_ns + u.ctx.watchdog_timeout_ns);
    plant = plant || u.plant.enabled;
    if (u.hung) continue;
    consider(std::max(u.busy_until_ns, u.pending ? now_ns_ : u.due_ns));
  }
  if (plant) consider(next_plant_ns_);
  return std::max(t, now_ns_);
}

void SimBus::run_events() {
  if (forward_.on_wire && forward_.end_ns <= now_ns_) finish_forward_byte();
  if (!forward_.on_wire && forward_.next_start_ns <= now_ns_)
    start_next_byte(forward_, lead_uart_.tx, lead_uart_.baud);
  for (auto& up : units_) {
    Unit& u = *up;
    if (!u.powered) continue;
    if (u.tx.on_wire && u.tx.end_ns <= now_ns_) finish_return_byte(u);
    if (!u.tx.on_wire && u.tx.next_start_ns <= now_ns_) {
      if (!(u.tx.de && u.tx.de_until_ns > now_ns_)) {
        // The driver switches on: anyone else already driving makes this a collision.
        size_t others = 0;
        for (auto& o : units_)
          if (o.get() != &u && o->tx.de && o->tx.de_until_ns > now_ns_) ++others;
        if (others > 0) ++stats_.collisions;
        stats_.max_drivers = std::max<uint32_t>(stats_.max_drivers, static_cast<uint32_t>(others + 1));
        u.tx.de = true;
        u.tx.de_since_ns = now_ns_;
      }
      u.tx.de_until_ns = kNever;
      start_next_byte(u.tx, u.uart.tx, u.uart.baud);
      if (!u.tx.on_wire && !u.stuck) u.tx.de_until_ns = now_ns_ + config_.driver_release_ns;
    }
    if (u.boot_at_ns <= now_ns_) boot(u);
    if (u.node.has_value() && u.ctx.last_kick_ns + u.ctx.watchdog_timeout_ns <= now_ns_)
      reset(u, proto::ResetCause::kWatchdog);
  }
  if (lead_uart_.flush_fifo_if_idle(now_ns_)) lead_pending_ = true;
  for (auto& up : units_)
    if (up->uart.flush_fifo_if_idle(now_ns_)) up->pending = true;
  if (next_plant_ns_ <= now_ns_) {
    for (auto& up : units_)
      if (up->powered && up->plant.enabled) step_plant(*up, kPlantStepS);
    next_plant_ns_ = now_ns_ + kPlantStepNs;
  }
  if (lead_pending_ || lead_due_ns_ <= now_ns_) poll_lead();
  for (auto& up : units_) {
    Unit& u = *up;
    if (!u.running() || u.busy_until_ns > now_ns_) continue;
    if (u.pending || u.due_ns <= now_ns_) poll_unit(u);
  }
}

void SimBus::advance(uint64_t duration_ns) {
  const uint64_t end = now_ns_ + duration_ns;
  while (true) {
    const uint64_t t = next_event_ns();
    if (t > end) break;
    now_ns_ = t;
    run_events();
  }
  now_ns_ = end;
}

size_t SimBus::host_write(const uint8_t* data, size_t length) {
  size_t n = 0;
  while (n < length && host_.from_host.push(data[n])) ++n;
  if (n > 0) lead_pending_ = true;
  return n;
}

size_t SimBus::host_read(uint8_t* out, size_t capacity) {
  size_t n = 0;
  while (n < capacity) {
    const int b = host_.to_host.pop();
    if (b < 0) break;
    out[n++] = static_cast<uint8_t>(b);
  }
  return n;
}

void SimBus::set_pressure_feedback_volts(double volts) {
  const double counts = std::min(std::max(volts / kPressureFullScaleVolts, 0.0), 1.0) * kAdcMaxCounts;
  pressure_.feedback_counts = static_cast<uint16_t>(lround(counts));
}

double SimBus::pressure_setpoint_volts() const {
  return pressure_.setpoint_counts / kAdcMaxCounts * kPressureFullScaleVolts;
}

void SimBus::report_accepted(uint8_t node, uint8_t sequence, const proto::NodeReport& report) {
  ++stats_.reports_accepted;
  uint8_t payload[proto::NodeReport::kWireSize];
  proto::encode_payload(report, payload);
  for (const auto& up : units_)
    for (const auto& rec : up->sent_reports)
      if (rec.address == node && rec.sequence == sequence && memcmp(rec.payload, payload, sizeof payload) == 0) return;
  ++stats_.corrupted_reports_accepted;
}

void SimBus::cycle_finished(uint32_t, uint8_t expected_mask, uint8_t reported_mask) {
  ++stats_.cycles;
  if (expected_mask != 0 && reported_mask == expected_mask) ++stats_.complete_cycles;
}

void SimBus::bus_stats(pv_bus_stats& out) const { out = stats_; }

void SimBus::node_info(const Unit& u, pv_node_info& out) const {
  out = pv_node_info{};
  out.powered = u.powered;
  out.running = u.running();
  out.boots = u.boots;
  out.reset_cause = static_cast<uint32_t>(u.boot_cause);
  for (int ch = 0; ch < 2; ++ch) out.shaft_angle[ch] = u.plant.angle[ch];
  out.storage_busy_ns = u.storage.busy_ns;
  out.storage_erases = u.storage.erases;
  if (!u.node.has_value()) return;
  const node::LocalNode& n = *u.node;
  out.address = n.address();
  out.status = n.status();
  out.baud = n.baud();
  out.reports_sent = n.reports_sent();
  for (uint8_t ch = 0; ch < 2; ++ch) {
    out.encoder_ticks[ch] = n.encoder_ticks(ch);
    out.encoder_raw[ch] = n.encoder_raw(ch);
    out.applied_duty[ch] = n.applied_duty(ch);
  }
  const proto::NodeCounters c = n.counters();
  out.rx_ok = c.rx_ok;
  out.crc_errors = c.crc_errors;
  out.framing_errors = c.framing_errors;
  out.overruns = c.overruns;
  out.seq_gaps = c.seq_gaps;
  out.command_timeouts = c.command_timeouts;
  out.schema_mismatches = c.schema_mismatches;
}

}  // namespace sim
}  // namespace panovine
