// Virtual-time simulation of the PanoVine bus: the real LeadNode and LocalNode code on simulated HALs.
//
// The RS-485 model works byte by byte: a byte occupies its transmitter for 10 bit times at that UART's baud
// and reaches the receivers when it ends. The forward pair has one driver (the lead) and every local hears
// it; the return pair is shared: a local asserts DE from its first start bit until driver_release_ns after
// its last stop bit, and a byte that overlaps another driver's DE reaches the lead garbled (a collision).
// Nodes are polled when a byte reaches them or when their own next_due_us() comes, like a firmware loop that
// always finds work ready; blocking HAL calls (I2C, config writes) keep a node busy for their duration.
#pragma once

#include <stddef.h>
#include <stdint.h>

#include <memory>
#include <optional>
#include <vector>

#include "bus_timing.h"
#include "hal.h"
#include "lead_node.h"
#include "local_node.h"
#include "pv_sim.h"

namespace panovine {
namespace sim {

constexpr uint64_t kNever = UINT64_MAX;

class Rng {
 public:
  explicit Rng(uint64_t seed) : state_(seed ? seed : 0x9E3779B97F4A7C15ull) {}
  uint64_t next();
  double uniform();  // [0, 1)
  double normal();
  bool chance(double p) { return p > 0 && uniform() < p; }

 private:
  uint64_t state_;
};

class ByteQueue {
 public:
  explicit ByteQueue(size_t capacity) : data_(capacity) {}
  size_t size() const { return size_; }
  size_t space() const { return data_.size() - size_; }
  bool empty() const { return size_ == 0; }
  bool push(uint8_t b);
  int pop();
  void clear() { head_ = size_ = 0; }

 private:
  std::vector<uint8_t> data_;
  size_t head_ = 0;
  size_t size_ = 0;
};

class SimBus;

// Per-node bookkeeping shared by that node's HAL objects: time spent blocked inside the current poll, and the
// watchdog (its timeout as the firmware last set it; a gap between two kicks inside one blocking poll counts).
struct PollContext {
  SimBus* bus;
  uint64_t clock_offset_ns;
  uint64_t elapsed_ns = 0;
  uint64_t last_kick_ns = 0;
  uint64_t watchdog_timeout_ns = 0;
  bool watchdog_fired = false;  // during the current poll: the MCU is in reset from then on
  uint64_t now_ns() const;
  void feed_watchdog();
};

class SimClock final : public node::Clock {
 public:
  explicit SimClock(PollContext& ctx) : ctx_(ctx) {}
  uint32_t micros() override { return static_cast<uint32_t>((ctx_.now_ns() + ctx_.clock_offset_ns) / 1000u); }

 private:
  PollContext& ctx_;
};

class SimWatchdog final : public node::Watchdog {
 public:
  explicit SimWatchdog(PollContext& ctx) : ctx_(ctx) {}
  void kick() override { ctx_.feed_watchdog(); }
  void set_timeout_ms(uint32_t ms) override {
    ctx_.feed_watchdog();  // reconfiguring restarts the count
    ctx_.watchdog_timeout_ns = uint64_t{ms} * 1000000u;
  }

 private:
  PollContext& ctx_;
};

// A UART endpoint on an RS-485 pair: RX queue filled by the wire, TX queue drained by it.
struct Unit;

class SimUart final : public node::ByteLink {
 public:
  SimUart(PollContext& ctx, Unit* owner, size_t rx_capacity, size_t tx_capacity)
      : ctx_(ctx), owner_(owner), rx(rx_capacity), tx(tx_capacity) {}
  size_t available() override { return rx.size(); }
  int read() override { return rx.pop(); }
  size_t write_space() override { return tx.space(); }
  size_t write(const uint8_t* data, size_t length) override;
  void set_baud(uint32_t b) override { baud = b; }

  // A byte off the wire: into the 4-byte hardware FIFO, which the Teensy core's ISR empties into the
  // ring (rx) once it holds 2 bytes (its RX watermark) or the line has been idle for one character.
  // Returns true when bytes became readable.
  bool receive(uint8_t byte, uint64_t now_ns);
  bool flush_fifo_if_idle(uint64_t now_ns);
  void clear();

  PollContext& ctx_;
  Unit* owner_;  // nullptr: the lead's UART
  ByteQueue rx;
  ByteQueue tx;
  uint32_t baud = node::kDefaultBaud;
  uint64_t last_write_ns = 0;  // when the firmware last queued bytes (a transmission starts after it)
  uint8_t fifo[4] = {};
  size_t fifo_count = 0;
  uint64_t fifo_flush_ns = UINT64_MAX;  // the idle-line interrupt (kNever when the FIFO is empty)
};

// The USB serial between the lead and the host: two byte queues, no timing.
class SimHostLink final : public node::ByteLink {
 public:
  SimHostLink(size_t to_host_capacity) : from_host(1 << 20), to_host(to_host_capacity) {}
  size_t available() override { return from_host.size(); }
  int read() override { return from_host.pop(); }
  size_t write_space() override { return to_host.space(); }
  size_t write(const uint8_t* data, size_t length) override;
  void set_baud(uint32_t) override {}

  ByteQueue from_host;
  ByteQueue to_host;
};

class SimMotors final : public node::MotorOutputs {
 public:
  void apply(uint8_t channel, const node::MotorDrive& drive) override { outputs[channel] = drive; }
  node::MotorDrive outputs[2];
};

class SimAnalog final : public node::AnalogInputs {
 public:
  SimAnalog(Rng& rng, double noise) : rng_(rng), noise_(noise) {}
  uint16_t read_encoder(uint8_t channel) override;
  double counts[2] = {0, 0};  // the built-in plant starts both shafts at angle 0

 private:
  Rng& rng_;
  double noise_;
};

// A BNO055's register map as seen over I2C at 400 kHz, with transaction times charged to the node.
class SimBno055 final : public node::I2cBus {
 public:
  explicit SimBno055(PollContext& ctx) : ctx_(ctx) {}
  bool write(uint8_t address, const uint8_t* data, size_t length) override;
  bool read(uint8_t address, uint8_t reg, uint8_t* out, size_t length) override;
  void power_cycle() { mode = 0; }

  bool present = true;
  uint8_t mode = 0;  // OPR_MODE
  double quat[4] = {1, 0, 0, 0};

 private:
  bool answers(uint8_t address);
  PollContext& ctx_;
};

// The Teensy 4.0 EEPROM emulation (the core's teensy4/eeprom.c): 1080 bytes over 15 flash sectors of 4 KB, each
// a log of 2-byte entries. Writing a changed byte appends one entry (a page program); a byte whose sector log
// is full erases the sector and programs back every byte it holds. Times from pv_sim_config.
class SimStorage final : public node::ConfigStorage {
 public:
  static constexpr size_t kSize = 1080;
  static constexpr size_t kSectors = 15;
  static constexpr size_t kEntriesPerSector = 2048;

  explicit SimStorage(PollContext& ctx) : ctx_(ctx), bytes(kSize, 0xFF) {}
  bool read(size_t offset, uint8_t* out, size_t length) override;
  bool write(size_t offset, const uint8_t* data, size_t length) override;
  // The worst case: every byte holds data and every sector's log is full, so the next changed byte of each
  // sector erases it and programs 72 bytes back.
  void fill();

 private:
  void write_byte(size_t address, uint8_t value);
  PollContext& ctx_;

 public:
  std::vector<uint8_t> bytes;
  size_t log_entries[kSectors] = {};
  uint64_t busy_ns = 0;  // total time spent in write()
  uint32_t erases = 0;
};

class SimPressure final : public node::PressureIo {
 public:
  void write_setpoint_counts(uint16_t counts) override { setpoint_counts = counts; }
  uint16_t read_feedback_counts() override { return feedback_counts; }
  uint16_t setpoint_counts = 0;
  uint16_t feedback_counts = 0;
};

// One byte on a pair and the transmitter sending it.
struct Transmitter {
  bool on_wire = false;
  uint8_t byte = 0;
  uint32_t baud = node::kDefaultBaud;
  uint64_t start_ns = 0;
  uint64_t end_ns = 0;
  uint64_t next_start_ns = kNever;  // when the next queued byte goes out (idle: kNever)
  // Return pair only: the driver-enable window.
  bool de = false;
  uint64_t de_since_ns = 0;
  uint64_t de_until_ns = 0;
};

struct Plant {
  bool enabled = true;
  double angle[2] = {0, 0};     // rad
  double velocity[2] = {0, 0};  // rad/s
};

struct Unit {
  Unit(SimBus& bus, uint32_t number, uint64_t clock_offset_ns);
  uint32_t number;
  PollContext ctx;
  SimClock clock;
  SimWatchdog watchdog;
  SimUart uart;
  SimMotors motors;
  SimAnalog analog;
  SimBno055 imu;
  SimStorage storage;
  std::optional<node::LocalNode> node;
  Transmitter tx;
  Plant plant;
  proto::FrameDecoder sent;  // decodes what this unit transmits, to check what the lead accepts
  struct SentReport {
    uint8_t address, sequence;
    uint8_t payload[proto::NodeReport::kWireSize];
  } sent_reports[16];
  size_t sent_next = 0;

  bool powered = true;
  bool hung = false;
  bool mute = false;
  bool stuck = false;
  uint64_t de_float_ns = 0;  // after each reset while powered, DE floats high (no pull-down) this long
  uint64_t boot_at_ns = 0;  // firmware starts running then (kNever: running)
  proto::ResetCause boot_cause = proto::ResetCause::kPowerOn;
  uint32_t boots = 0;
  bool pending = false;     // bytes arrived since the last poll
  uint64_t busy_until_ns = 0;
  uint64_t due_ns = 0;
  bool running() const { return powered && !hung && node.has_value(); }
};

class SimBus final : public node::LeadObserver {
 public:
  explicit SimBus(const pv_sim_config& config);
  SimBus(const SimBus&) = delete;
  SimBus& operator=(const SimBus&) = delete;

  void advance(uint64_t duration_ns);
  uint64_t now_ns() const { return now_ns_; }
  // The lead's own clock in ns (its micros() times 1000, not wrapped at 32 bits), which its snapshots carry.
  uint64_t lead_clock_ns() const { return now_ns_ + lead_ctx_.clock_offset_ns; }

  size_t host_write(const uint8_t* data, size_t length);
  size_t host_read(uint8_t* out, size_t capacity);
  size_t host_pending() const { return host_.to_host.size(); }

  Unit* unit(uint32_t number);
  const Unit* unit(uint32_t number) const;
  void set_power(Unit& u, bool on);
  void set_stuck(Unit& u, bool stuck);
  void set_de_float(Unit& u, uint64_t ns) { u.de_float_ns = ns; }
  void set_pressure_feedback_volts(double volts);
  double pressure_setpoint_volts() const;
  void bus_stats(pv_bus_stats& out) const;
  void node_info(const Unit& u, pv_node_info& out) const;

  double error_rate[2] = {0, 0};
  double drop_rate[2] = {0, 0};

  // node::LeadObserver
  void report_accepted(uint8_t node, uint8_t sequence, const proto::NodeReport& report) override;
  void cycle_finished(uint32_t cycle, uint8_t expected_mask, uint8_t reported_mask) override;

  // Called by a SimUart after the firmware queued bytes.
  void uart_written(Unit* owner, const uint8_t* data, size_t length);
  Rng& rng() { return rng_; }
  const pv_sim_config& config() const { return config_; }

 private:
  uint64_t next_event_ns() const;
  void run_events();
  void start_next_byte(Transmitter& tx, ByteQueue& queue, uint32_t baud);
  void finish_forward_byte();
  void finish_return_byte(Unit& u);
  void boot(Unit& u);
  void reset(Unit& u, proto::ResetCause cause);
  void poll_lead();
  void poll_unit(Unit& u);
  uint64_t due_from_us(const PollContext& ctx, uint32_t due_us) const;
  void step_plant(Unit& u, double dt);
  uint8_t garble(uint8_t byte);

  pv_sim_config config_;
  uint64_t now_ns_ = 0;
  Rng rng_;
  PollContext lead_ctx_;
  SimClock lead_clock_;
  SimWatchdog lead_watchdog_;
  SimHostLink host_;
  SimUart lead_uart_;
  SimPressure pressure_;
  std::optional<node::LeadNode> lead_;
  Transmitter forward_;
  bool lead_pending_ = true;
  uint64_t lead_due_ns_ = 0;
  std::vector<std::unique_ptr<Unit>> units_;
  uint64_t next_plant_ns_ = 0;

  pv_bus_stats stats_{};
};

}  // namespace sim
}  // namespace panovine
