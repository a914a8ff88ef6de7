// Hardware abstraction for the PanoVine node logic: the few things a LocalNode or LeadNode needs from a board.
//
// The Teensy HALs (firmware/teensy_local, firmware/lead_mcu) implement these over the Arduino core; the native
// simulation (firmware/native) implements them over a virtual-time bus model. Every call is non-blocking
// except the ones documented as blocking (I2C, config storage), which the node logic schedules outside the
// reply path. Interfaces have protected destructors: nodes never own or delete their HAL objects.
#pragma once

#include <stddef.h>
#include <stdint.h>

static_assert(__cplusplus >= 201703L, "the PanoVine firmware is C++17 (the pinned Teensy platform compiles gnu++17)");

namespace panovine {
namespace node {

// Free-running microsecond clock. It wraps after about 71.6 minutes: compare times only by differences.
class Clock {
 public:
  virtual uint32_t micros() = 0;

 protected:
  ~Clock() = default;
};

// True when `now` is at or past `deadline` (both from Clock::micros(), valid across the wrap).
inline bool time_reached(uint32_t now, uint32_t deadline) { return static_cast<int32_t>(now - deadline) >= 0; }

// One UART-like byte stream. write() never blocks: it queues at most write_space() bytes and returns how
// many it took. set_baud() is only meaningful for the RS-485 links (USB ignores it).
class ByteLink {
 public:
  virtual size_t available() = 0;
  virtual int read() = 0;  // next received byte, or -1 when none
  virtual size_t write_space() = 0;
  virtual size_t write(const uint8_t* data, size_t length) = 0;
  virtual void set_baud(uint32_t baud) = 0;

 protected:
  ~ByteLink() = default;
};

// What one DRV8838 channel is told to do. asleep: nSLEEP low (coast). Otherwise EN is PWM at `duty`
// (0..10000 of full scale) with PH = `reverse`; duty 0 while awake is brake (both outputs low).
struct MotorDrive {
  bool asleep = true;
  bool reverse = false;
  uint16_t duty = 0;
};

class MotorOutputs {
 public:
  virtual void apply(uint8_t channel, const MotorDrive& drive) = 0;

 protected:
  ~MotorOutputs() = default;
};

// The two analog encoder inputs, in ADC counts (the HAL fixes the resolution; no averaging in hardware,
// since averaging two samples either side of the wrap point gives a value in the middle of the turn).
class AnalogInputs {
 public:
  virtual uint16_t read_encoder(uint8_t channel) = 0;

 protected:
  ~AnalogInputs() = default;
};

// Register-level I2C master. Blocking: a transaction takes ~25 us per byte at 400 kHz.
class I2cBus {
 public:
  virtual bool write(uint8_t address, const uint8_t* data, size_t length) = 0;
  // Writes `reg`, then reads `length` bytes with a repeated start.
  virtual bool read(uint8_t address, uint8_t reg, uint8_t* out, size_t length) = 0;

 protected:
  ~I2cBus() = default;
};

// Non-volatile bytes (EEPROM emulation on the Teensy). Blocking: a write of one byte usually takes a flash
// page program (0.4 ms typical, 3 ms at most), but one that finds its flash sector's log full erases and
// rewrites that sector first, up to kWorstByteWriteMs (config_store.h). Callers write one byte per call and kick the watchdog
// in between (ConfigStore::save).
class ConfigStorage {
 public:
  virtual bool read(size_t offset, uint8_t* out, size_t length) = 0;
  virtual bool write(size_t offset, const uint8_t* data, size_t length) = 0;

 protected:
  ~ConfigStorage() = default;
};

// The hardware watchdog: kick() at least once per timeout or the MCU resets (and reports ResetCause::kWatchdog).
// set_timeout_ms() reconfigures it (and restarts its count); the board's main starts it with its normal timeout.
class Watchdog {
 public:
  virtual void kick() = 0;
  virtual void set_timeout_ms(uint32_t ms) = 0;

 protected:
  ~Watchdog() = default;
};

// The lead's pressure-regulator I/O in raw units: a PWM output into an analog stage and an ADC input.
class PressureIo {
 public:
  virtual void write_setpoint_counts(uint16_t counts) = 0;
  virtual uint16_t read_feedback_counts() = 0;

 protected:
  ~PressureIo() = default;
};

}  // namespace node
}  // namespace panovine
