// The local unit's real main (firmware/teensy_local/main.cpp) and Teensy HAL on the recording fake core: the
// order it drives the RS-485 DE pin in at boot, and how it writes a config to the EEPROM emulation under the
// watchdog. Built and run by tests/test_firmware_boot.py (host compiler, no Teensyduino).
#include <Arduino.h>

#include <algorithm>

#include "config_store.h"
#include "fake_core.h"
#include "local_pins.h"
#include "panovine_protocol.h"
#include "unit_check.h"

#ifndef PANOVINE_NODE_ADDRESS
#error "build with -DPANOVINE_NODE_ADDRESS=<n>, as main.cpp is"
#endif

extern "C" void startup_middle_hook(void);
void setup();
void loop();

namespace proto = panovine::proto;
namespace pins = panovine::local_pins;
using fake_core::Event;
using fake_core::events;

namespace {

bool is(const Event& e, const char* what, uint32_t a) { return e.what == what && e.a == a; }

void boot_once() {
  static bool booted = false;
  if (booted) return;
  booted = true;
  startup_middle_hook();  // the core calls it before its USB delay, some 300 ms before setup()
  fake_core::now_us += 300000;
  setup();
  for (int i = 0; i < 2000; ++i) loop();
}

template <class M>
void from_lead(const M& msg, uint8_t destination) {
  static uint8_t sequence = 0;
  uint8_t frame[proto::kMaxFrameSize];
  const size_t n = proto::encode_message(msg, proto::address::kLead, destination, sequence++, frame, sizeof frame);
  fake_core::serial1_rx.insert(fake_core::serial1_rx.end(), frame, frame + n);
}

}  // namespace

TEST(de_is_driven_low_by_the_startup_hook_before_anything_else) {
  boot_once();
  CHECK(events.size() >= 2u);
  CHECK(is(events.at(0), "pinMode", pins::kRs485De) && events.at(0).b == OUTPUT);
  CHECK(is(events.at(1), "digitalWrite", pins::kRs485De) && events.at(1).b == LOW);
}

TEST(de_is_never_driven_high_or_released_until_the_uart_takes_it) {
  boot_once();
  auto handover = std::find_if(events.begin(), events.end(), [](const Event& e) { return is(e, "transmitterEnable", pins::kRs485De); });
  CHECK(handover != events.end());
  auto begin = std::find_if(events.begin(), events.end(), [](const Event& e) { return e.what == "Serial1.begin"; });
  CHECK(begin < handover);  // set_baud: begin(), then DE to the UART
  for (auto e = events.begin(); e != handover; ++e) {
    CHECK(!(is(*e, "digitalWrite", pins::kRs485De) && e->b == HIGH));
    CHECK(!(is(*e, "pinMode", pins::kRs485De) && e->b != OUTPUT));
  }
}

TEST(a_config_write_as_slow_as_a_sector_erase_per_byte_never_outlasts_the_watchdog) {
  boot_once();
  fake_core::eeprom_byte_write_us = panovine::node::kWorstByteWriteMs * 1000u;
  const size_t from = events.size();
  proto::NodeConfig msg;
  msg.config = panovine::node::default_node_config(3);
  msg.config.stall_timeout_ms = 4321;
  from_lead(msg, PANOVINE_NODE_ADDRESS);
  from_lead(proto::Ping{}, PANOVINE_NODE_ADDRESS);
  for (int i = 0; i < 200; ++i) loop();
  std::vector<Event> tail(events.begin() + static_cast<long>(from), events.end());
  const auto first_write = std::find_if(tail.begin(), tail.end(), [](const Event& e) { return e.what == "eeprom_write"; });
  const auto last_write = std::find_if(tail.rbegin(), tail.rend(), [](const Event& e) { return e.what == "eeprom_write"; });
  CHECK(first_write != tail.end());
  const long writes = std::count_if(tail.begin(), tail.end(), [](const Event& e) { return e.what == "eeprom_write"; });
  CHECK_EQ(writes, static_cast<long>(panovine::node::ConfigStore::kRecordSize));
  // The long timeout first, a refresh after every byte, the normal timeout back after the last.
  auto lengthened = std::find_if(tail.begin(), first_write, [](const Event& e) { return is(e, "watchdog_start", panovine::node::kStorageWatchdogMs); });
  CHECK(lengthened != first_write);
  for (auto e = first_write; e != last_write.base(); ++e)
    if (e->what == "eeprom_write") CHECK((e + 1)->what == "watchdog_refresh");
  auto restored = std::find_if(last_write.base(), tail.end(), [](const Event& e) { return e.what == "watchdog_start"; });
  CHECK(restored != tail.end() && restored->a == pins::kWatchdogMs);
  CHECK_EQ(fake_core::watchdog_overruns, 0);
}

int main() { return unit::run_all(); }
