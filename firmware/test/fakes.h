// Hand-driven HAL objects for the node-logic unit tests: time moves only when a test says so.
#pragma once

#include <stdint.h>
#include <string.h>

#include <deque>
#include <vector>

#include "bno055.h"
#include "hal.h"
#include "panovine_protocol.h"

namespace fakes {

using namespace panovine;

struct Clock final : node::Clock {
  uint32_t now = 0xFFFF0000u;  // close to the wrap, so every test also crosses it
  uint32_t micros() override { return now; }
};

struct Link final : node::ByteLink {
  std::deque<uint8_t> rx;
  std::vector<uint8_t> tx;
  size_t space = 1024;
  uint32_t baud = 0;
  std::vector<uint32_t> baud_changes;
  size_t available() override { return rx.size(); }
  int read() override {
    if (rx.empty()) return -1;
    const uint8_t b = rx.front();
    rx.pop_front();
    return b;
  }
  size_t write_space() override { return space; }
  size_t write(const uint8_t* data, size_t length) override {
    tx.insert(tx.end(), data, data + length);
    return length;
  }
  void set_baud(uint32_t b) override {
    baud = b;
    baud_changes.push_back(b);
  }

  template <class M>
  void receive(const M& msg, uint8_t source, uint8_t destination, uint8_t sequence) {
    uint8_t frame[proto::kMaxFrameSize];
    const size_t n = proto::encode_message(msg, source, destination, sequence, frame, sizeof frame);
    rx.insert(rx.end(), frame, frame + n);
  }

  // Every frame written so far, decoded (and the written bytes cleared).
  struct Sent {
    proto::Header header;
    std::vector<uint8_t> payload;
    template <class M>
    bool as(M& msg) const {
      return header.type == M::kType && proto::decode_payload(payload.data(), payload.size(), msg);
    }
  };
  std::vector<Sent> take() {
    std::vector<Sent> out;
    proto::FrameDecoder d;
    for (uint8_t b : tx)
      if (d.push(b)) out.push_back({d.header(), std::vector<uint8_t>(d.payload(), d.payload() + d.payload_length())});
    tx.clear();
    return out;
  }
};

struct Motors final : node::MotorOutputs {
  node::MotorDrive out[2];
  void apply(uint8_t channel, const node::MotorDrive& drive) override { out[channel] = drive; }
};

struct Analog final : node::AnalogInputs {
  uint16_t raw[2] = {1000, 3000};
  uint16_t read_encoder(uint8_t channel) override { return raw[channel]; }
};

// A BNO055 register file; every transaction costs `cost_us` on the shared clock, like a blocking I2C call.
struct Imu final : node::I2cBus {
  explicit Imu(Clock& c) : clock(c) {}
  Clock& clock;
  bool present = true;
  uint32_t cost_us = 250;
  uint8_t regs[0x40] = {};
  std::vector<std::vector<uint8_t>> writes;
  int transactions = 0;
  bool write(uint8_t address, const uint8_t* data, size_t length) override {
    ++transactions;
    clock.now += cost_us;
    if (!present || address != node::Bno055::kDefaultAddress) return false;
    writes.emplace_back(data, data + length);
    if (length == 2) regs[data[0]] = data[1];
    return true;
  }
  bool read(uint8_t address, uint8_t reg, uint8_t* out, size_t length) override {
    ++transactions;
    clock.now += cost_us;
    if (!present || address != node::Bno055::kDefaultAddress) return false;
    regs[node::Bno055::kRegChipId] = node::Bno055::kChipId;
    for (size_t i = 0; i < length; ++i) out[i] = regs[reg + i];
    return true;
  }
  void set_quaternion(int16_t w, int16_t x, int16_t y, int16_t z) {
    const int16_t q[4] = {w, x, y, z};
    for (int i = 0; i < 4; ++i) {
      regs[node::Bno055::kRegQuaternionW + 2 * i] = static_cast<uint8_t>(q[i]);
      regs[node::Bno055::kRegQuaternionW + 2 * i + 1] = static_cast<uint8_t>(static_cast<uint16_t>(q[i]) >> 8);
    }
  }
};

struct Storage final : node::ConfigStorage {
  std::vector<uint8_t> bytes = std::vector<uint8_t>(256, 0xFF);
  int writes = 0;
  bool read(size_t offset, uint8_t* out, size_t length) override {
    if (offset + length > bytes.size()) return false;
    memcpy(out, bytes.data() + offset, length);
    return true;
  }
  bool write(size_t offset, const uint8_t* data, size_t length) override {
    ++writes;
    if (offset + length > bytes.size()) return false;
    memcpy(bytes.data() + offset, data, length);
    return true;
  }
};

struct Watchdog final : node::Watchdog {
  int kicks = 0;
  std::vector<uint32_t> timeouts_ms;  // every set_timeout_ms(), in order
  void kick() override { ++kicks; }
  void set_timeout_ms(uint32_t ms) override { timeouts_ms.push_back(ms); }
};

struct Pressure final : node::PressureIo {
  uint16_t setpoint = 0;
  uint16_t feedback = 0;
  void write_setpoint_counts(uint16_t counts) override { setpoint = counts; }
  uint16_t read_feedback_counts() override { return feedback; }
};

}  // namespace fakes
