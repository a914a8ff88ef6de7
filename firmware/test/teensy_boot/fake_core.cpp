#include "fake_core.h"

#include <Arduino.h>
#include <Wire.h>
#include <avr/eeprom.h>

#include "teensy4_registers.h"

namespace fake_core {

std::vector<Event> events;
uint64_t now_us = 1000;
uint32_t eeprom_byte_write_us = 400;
std::deque<uint8_t> serial1_rx;
std::vector<uint8_t> serial1_tx;
uint32_t watchdog_timeout_ms = 0;
uint64_t watchdog_fed_us = 0;
int watchdog_overruns = 0;

namespace {
std::vector<uint8_t> eeprom(E2END + 1, 0xFF);  // erased flash

void record(const char* what, uint32_t a = 0, uint32_t b = 0) { events.push_back(Event{what, a, b, now_us}); }

void feed_watchdog() {
  if (watchdog_timeout_ms > 0 && now_us - watchdog_fed_us > uint64_t{watchdog_timeout_ms} * 1000u) ++watchdog_overruns;
  watchdog_fed_us = now_us;
}
}  // namespace

}  // namespace fake_core

using fake_core::record;

extern "C" {
uint32_t micros(void) { return static_cast<uint32_t>(fake_core::now_us += 2); }  // a loop takes some time
void pinMode(uint8_t pin, uint8_t mode) { record("pinMode", pin, mode); }
void digitalWrite(uint8_t pin, uint8_t val) { record("digitalWrite", pin, val); }
void analogWrite(uint8_t, int) {}
uint32_t analogWriteRes(uint32_t bits) { return bits; }
void analogWriteFrequency(uint8_t, float) {}
int analogRead(uint8_t) { return 2048; }
void analogReadRes(unsigned int) {}
void analogReadAveraging(unsigned int) {}

uint8_t eeprom_read_byte(const uint8_t* addr) { return fake_core::eeprom.at(reinterpret_cast<uintptr_t>(addr)); }
void eeprom_read_block(void* buf, const void* addr, uint32_t len) {
  for (uint32_t i = 0; i < len; ++i)
    static_cast<uint8_t*>(buf)[i] = eeprom_read_byte(static_cast<const uint8_t*>(addr) + i);
}
void eeprom_write_byte(uint8_t* addr, uint8_t value) {
  fake_core::eeprom.at(reinterpret_cast<uintptr_t>(addr)) = value;
  fake_core::now_us += fake_core::eeprom_byte_write_us;  // interrupts off, nothing else runs
  record("eeprom_write", static_cast<uint32_t>(reinterpret_cast<uintptr_t>(addr)), value);
}
void eeprom_write_block(const void* buf, void* addr, uint32_t len) {
  for (uint32_t i = 0; i < len; ++i)
    eeprom_write_byte(static_cast<uint8_t*>(addr) + i, static_cast<const uint8_t*>(buf)[i]);
}
}

size_t Print::write(const uint8_t* buffer, size_t size) {
  for (size_t i = 0; i < size; ++i) write(buffer[i]);
  return size;
}

HardwareSerialIMXRT Serial1;
void HardwareSerialIMXRT::begin(uint32_t baud, uint16_t) { record("Serial1.begin", baud); }
void HardwareSerialIMXRT::end() {}
int HardwareSerialIMXRT::available() { return static_cast<int>(fake_core::serial1_rx.size()); }
int HardwareSerialIMXRT::peek() { return fake_core::serial1_rx.empty() ? -1 : fake_core::serial1_rx.front(); }
void HardwareSerialIMXRT::flush() {}
size_t HardwareSerialIMXRT::write(uint8_t c) {
  fake_core::serial1_tx.push_back(c);
  return 1;
}
int HardwareSerialIMXRT::read() {
  if (fake_core::serial1_rx.empty()) return -1;
  const uint8_t b = fake_core::serial1_rx.front();
  fake_core::serial1_rx.pop_front();
  return b;
}
void HardwareSerialIMXRT::transmitterEnable(uint8_t pin) { record("transmitterEnable", pin); }
int HardwareSerialIMXRT::availableForWrite() { return 256; }
void HardwareSerialIMXRT::addMemoryForRead(void*, size_t) {}
void HardwareSerialIMXRT::addMemoryForWrite(void*, size_t) {}

usb_serial_class Serial;
void usb_serial_class::begin(long) {}
int usb_serial_class::available() { return 0; }
int usb_serial_class::read() { return -1; }
int usb_serial_class::peek() { return -1; }
size_t usb_serial_class::write(uint8_t) { return 1; }
size_t usb_serial_class::write(const uint8_t*, size_t size) { return size; }
int usb_serial_class::availableForWrite() { return 1024; }

TwoWire Wire;  // no IMU on this bench: every transaction is NACKed
void TwoWire::begin() {}
void TwoWire::setClock(uint32_t) {}
void TwoWire::beginTransmission(uint8_t) {}
uint8_t TwoWire::endTransmission(uint8_t) { return 2; }
uint8_t TwoWire::endTransmission(void) { return 2; }
uint8_t TwoWire::requestFrom(uint8_t, uint8_t) { return 0; }
size_t TwoWire::write(uint8_t) { return 1; }
size_t TwoWire::write(const uint8_t*, size_t quantity) { return quantity; }
int TwoWire::available(void) { return 0; }
int TwoWire::read(void) { return -1; }
int TwoWire::peek(void) { return -1; }

// The register-level calls (panovine_teensy4), recorded instead of poking i.MX RT addresses.
namespace panovine {
namespace teensy4 {
proto::ResetCause read_and_clear_reset_cause() { return proto::ResetCause::kPowerOn; }
void watchdog_start(uint32_t timeout_ms) {
  fake_core::feed_watchdog();
  fake_core::watchdog_timeout_ms = timeout_ms;
  record("watchdog_start", timeout_ms);
}
void watchdog_refresh() {
  fake_core::feed_watchdog();
  record("watchdog_refresh");
}
}  // namespace teensy4
}  // namespace panovine
