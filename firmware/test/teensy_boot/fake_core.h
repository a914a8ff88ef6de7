// A recording stand-in for the Teensy core behind firmware/test/teensy_api's declarations: enough of it to run a
// firmware main (startup hook, setup(), loop()) on the host and see what it does to its pins, its UART, the
// EEPROM emulation and the watchdog, in the order it does it. Time is fake: it moves when a test says so and
// when a blocking call (a flash write) takes time.
#pragma once

#include <stdint.h>

#include <deque>
#include <string>
#include <vector>

namespace fake_core {

struct Event {
  std::string what;  // "pinMode", "digitalWrite", "Serial1.begin", "transmitterEnable", "eeprom_write",
                     // "watchdog_start", "watchdog_refresh"
  uint32_t a = 0;    // pin, baud, address or timeout
  uint32_t b = 0;    // mode, value
  uint64_t at_us = 0;
};

extern std::vector<Event> events;
extern uint64_t now_us;
extern uint32_t eeprom_byte_write_us;  // what one eeprom_write_byte/block byte costs
extern std::deque<uint8_t> serial1_rx;  // bytes the bus delivers to Serial1
extern std::vector<uint8_t> serial1_tx;
// Watchdog as the firmware configures it: a refresh (or restart) later than the timeout since the last one
// means the MCU would have reset on the way.
extern uint32_t watchdog_timeout_ms;
extern uint64_t watchdog_fed_us;
extern int watchdog_overruns;

}  // namespace fake_core
