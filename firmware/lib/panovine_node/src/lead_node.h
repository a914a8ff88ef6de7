// The firmware of the lead unit at the base: host link over USB serial, bus master on the RS-485 pairs,
// host watchdog and e-stop, pressure regulator I/O.
//
// Bus cycle: for every enabled node in address order, a NODE_COMMAND (that node's motors) then a TOKEN; the
// node answers with a NODE_REPORT on the shared return pair. The lead pipelines: the next node's command and
// token go out on the forward pair while the current report is still arriving, timed so the token ends just
// after that report's last byte (+ guard), so the return pair carries reports back to back. A report that
// fails (no answer within the slot timeout, bad CRC, truncated) is retried in the same cycle; a node that
// misses whole cycles is dropped to re-probing (PING) at the re-probe period and rejoins when it answers.
// After each cycle: BUS_SNAPSHOT to the host.
#pragma once

#include <stddef.h>
#include <stdint.h>

#include "hal.h"
#include "panovine_protocol.h"

namespace panovine {
namespace node {

struct LeadHal {
  Clock& clock;
  ByteLink& host;  // USB serial
  ByteLink& bus;   // TX: forward pair (always driven by the lead); RX: return pair
  PressureIo& pressure;
  Watchdog& watchdog;
};

// Volts <-> raw units of the pressure regulator stage: mV = counts * full_scale_mv / max_counts.
struct PressureScale {
  uint16_t setpoint_full_scale_mv = 10000;  // PWM at max_counts, after the analog stage
  uint16_t setpoint_max_counts = 4095;      // 12-bit PWM
  uint16_t feedback_full_scale_mv = 10000;  // monitor voltage that reads max_counts, through the divider
  uint16_t feedback_max_counts = 4095;      // 12-bit ADC
};

struct LeadSettings {
  PressureScale pressure{};
  // Gap kept between one report's last byte and the next node's token end, beyond two byte times of
  // receiver latency: covers the previous driver's release and clock error.
  uint32_t grant_guard_us = 2;
};

// The bus settings a fresh lead runs on (SET_CONFIG replaces them until reset; HELLO_REPLY reports them).
proto::BusConfig default_bus_config();

// Diagnostics hook (the simulator's; nullptr on the board): sees every report the lead accepts.
class LeadObserver {
 public:
  virtual void report_accepted(uint8_t node, uint8_t sequence, const proto::NodeReport& report) = 0;
  virtual void cycle_finished(uint32_t cycle, uint8_t expected_mask, uint8_t reported_mask) = 0;

 protected:
  ~LeadObserver() = default;
};

class LeadNode {
 public:
  static constexpr uint8_t kMissedCyclesBeforeLost = 3;
  static constexpr uint8_t kAttemptsPerReport = 3;  // first try + 2 retries within the cycle
  static constexpr uint8_t kConfigAttempts = 5;
  static constexpr uint32_t kPressureSamplePeriodUs = 1000;
  static constexpr uint32_t kIdleCyclePeriodUs = 1000;  // cycle rate when there is nobody to poll
  // The return pair counts as silent after this many byte times without a byte: a frame's bytes come
  // back to back, and the UART hands them over in pairs (RX watermark 2) or after one idle character.
  static constexpr size_t kSilenceBytes = 4;
  static constexpr size_t kMaxSlots = 40;  // 2 live cycles x (6 nodes x 3 attempts + 1 probe) = 38
  static constexpr size_t kLogQueue = 8;
  // A node writes a confirmed config to flash right after its PONG and answers nothing meanwhile (19 page
  // programs, about 8 ms; longer when a flash sector must be erased): its missed cycles do not count
  // towards losing it for this long.
  static constexpr uint32_t kConfigStoreGraceUs = 100000;

  LeadNode(const LeadHal& hal, const LeadSettings& settings, proto::ResetCause reset_cause,
           LeadObserver* observer = nullptr);

  void begin();
  void poll();
  // Earliest time poll() has work that no received byte would trigger (for event-driven simulation).
  uint32_t next_due_us() const;

  const proto::BusConfig& bus_config() const { return config_; }
  uint16_t lead_status() const;
  uint32_t cycles() const { return stats_.cycles; }
  const proto::NodeSnapshot& snapshot(uint8_t node) const { return nodes_[node - 1].snapshot; }
  const proto::NodeStats& node_stats(uint8_t node) const { return nodes_[node - 1].stats; }

 private:
  enum class Presence : uint8_t { kUnknown, kActive, kLost, kForeign };
  enum class SlotKind : uint8_t { kReport, kRetry, kProbe, kConfig };
  enum class Outcome : uint8_t { kFrame, kBadFrame, kTimeout, kTruncated };

  struct Slot {
    SlotKind kind;
    uint8_t node;     // address the grant goes to (the new address for kConfig)
    uint8_t entry;    // the node's table entry (its address before a kConfig)
    uint8_t attempt;  // 1 = first try
    uint32_t cycle;
    bool prefix_sent;
    uint32_t grant_end_us;
    bool first_byte;
    uint32_t first_byte_us;
    size_t bytes;  // reply bytes received so far
  };

  struct NodeEntry {
    Presence presence = Presence::kUnknown;
    uint8_t missed_cycles = 0;
    bool probed = false;
    uint32_t last_probe_us = 0;
    bool have_data = false;
    uint32_t data_us = 0;
    bool have_sequence = false;
    uint8_t last_sequence = 0;
    proto::NodeSnapshot snapshot{};
    proto::NodeInfo info{};  // identity and stored settings from the last PONG
    proto::NodeStats stats{};
    // A NODE_CONFIG to deliver (SET_NODE_CONFIG, or a new command timeout from SET_CONFIG).
    bool config_pending = false;
    proto::NodeConfigData pending{};
    uint8_t config_attempts = 0;
    bool ack_pending = false;
    uint8_t ack_sequence = 0;
    bool storing = false;  // confirmed a config: writing it to flash until a report comes or the grace ends
    uint32_t storing_since_us = 0;
  };

  // host link
  void handle_host_frame(uint32_t now);
  void handle_set_config(const proto::BusConfig& msg, uint8_t sequence);
  void handle_set_node_config(const proto::SetNodeConfig& msg, uint8_t sequence);
  void send_ack(uint8_t type, uint8_t sequence, proto::AckResult result);
  void send_hello_reply(uint32_t nonce);
  void send_stats();
  void send_snapshot(uint32_t cycle, uint32_t now);
  void log(proto::LogLevel level, uint8_t node, const char* text, uint32_t number = 0, bool with_number = false);
  void flush_logs();
  template <class M>
  bool send_host(const M& msg);
  void check_host_timeout(uint32_t now);
  void clear_host_commands();

  // bus
  void plan_cycle(uint32_t now);
  void pump_bus(uint32_t now);
  void on_bus_byte(uint8_t byte, uint32_t now);
  void check_slot_timeouts(uint32_t now);
  void finish_front(Outcome outcome, uint32_t now);
  void slot_done(uint32_t cycle, uint32_t now);
  void finish_ready_cycles(uint32_t now);
  void finish_cycle(uint32_t cycle, uint32_t now);
  void accept_report(NodeEntry& e, const Slot& slot, const proto::NodeReport& r, uint8_t sequence, uint32_t now);
  bool accept_pong(const Slot& slot, const proto::Pong& pong, uint32_t now);
  void report_failed(const Slot& slot, bool timed_out);
  void config_failed(NodeEntry& e, uint8_t node);
  bool slot_still_wanted(const Slot& slot) const;
  void write_prefix(Slot& slot, uint32_t now);
  void write_grant(Slot& slot, uint32_t now);
  template <class M>
  void send_bus(const M& msg, uint8_t destination, uint32_t now);
  proto::NodeCommand make_command(uint8_t node, uint32_t now) const;
  size_t reply_bytes(const Slot& slot) const;
  size_t grant_bytes(const Slot& slot) const;
  uint32_t grant_write_time(const Slot& next) const;
  void insert_slot(size_t index, const Slot& slot);
  void pop_front();
  void attribute_decoder_errors(uint8_t node);
  bool enabled(uint8_t node) const { return (config_.enabled_mask >> (node - 1)) & 1u; }
  uint32_t bytes_us(size_t n) const;
  void sample_pressure(uint32_t now);

  LeadHal hal_;
  LeadSettings settings_;
  proto::ResetCause reset_cause_;
  LeadObserver* observer_;
  proto::BusConfig config_;
  bool configured_ = false;

  proto::FrameDecoder host_decoder_;
  proto::FrameDecoder bus_decoder_;
  proto::FrameDecoder::Counters bus_counters_seen_{};
  uint8_t host_sequence_ = 0;  // one sequence per link, so the locals see gaps only for frames they lost
  uint8_t bus_sequence_ = 0;
  uint32_t invalid_host_frames_ = 0;  // well-formed host frames with out-of-range fields
  uint32_t last_poll_us_ = 0;

  NodeEntry nodes_[proto::kNumLocals];
  proto::NodeMotors host_commands_[proto::kNumLocals]{};
  uint32_t pulse_end_us_[proto::kNumLocals][proto::kMotorsPerNode]{};
  bool estop_ = false;
  bool host_timed_out_ = true;  // nothing commanded yet: motors stay stopped
  uint32_t last_host_command_us_ = 0;

  uint16_t pressure_setpoint_mv_ = 0;
  uint16_t pressure_feedback_mv_ = 0;
  uint32_t next_pressure_us_ = 0;

  Slot slots_[kMaxSlots];
  size_t slot_count_ = 0;
  size_t issued_ = 0;  // slots_[0, issued_) are granted and awaiting their reply; at most 2
  uint32_t planned_cycles_ = 0;
  uint32_t finished_cycles_ = 0;
  uint8_t open_slots_[2] = {0, 0};  // not-finished slots of cycle c, indexed by c & 1
  uint8_t expected_mask_[2] = {0, 0};
  uint8_t reported_mask_[2] = {0, 0};
  uint32_t cycle_start_us_[2] = {0, 0};
  uint8_t probe_cursor_ = 0;  // the last node probed (0: none yet)
  uint32_t next_cycle_us_ = 0;
  uint32_t forward_idle_us_ = 0;  // when the forward pair has sent everything written so far
  uint32_t return_quiet_us_ = 0;  // predicted end of the last reply on the return pair
  uint32_t last_bus_byte_us_ = 0;  // when the return pair last delivered a byte

  proto::BusStats stats_{};
  uint32_t next_stats_us_ = 0;

  proto::Log logs_[kLogQueue];
  size_t log_head_ = 0;
  size_t log_count_ = 0;

  uint8_t frame_[proto::kMaxFrameSize];
};

}  // namespace node
}  // namespace panovine
