// Firmware of the lead unit (Teensy 4.0): USB serial to the host, master of the RS-485 bus, pressure I/O.
#include <Arduino.h>

#include <new>

#include "arduino_hal.h"
#include "bus_timing.h"
#include "lead_node.h"
#include "lead_pins.h"
#include "teensy4_registers.h"

// Namespace aliases, not `using namespace panovine`: the core declares its own global `namespace teensy`.
namespace hal = panovine::teensy_hal;
namespace node = panovine::node;
namespace pins = panovine::lead_pins;
namespace proto = panovine::proto;
namespace teensy4 = panovine::teensy4;

namespace {

uint8_t bus_rx_memory[1024];
uint8_t bus_tx_memory[1024];

hal::MicrosClock clock_source;
hal::UsbLink host;
hal::UartLink bus(Serial1, -1, bus_rx_memory, sizeof bus_rx_memory, bus_tx_memory, sizeof bus_tx_memory);
hal::PwmPressureIo pressure(pins::kPressureSetpoint, pins::kPressureFeedback, pins::kPressurePwmHz);
hal::RtWatchdog watchdog;

alignas(node::LeadNode) uint8_t node_memory[sizeof(node::LeadNode)];
node::LeadNode* lead = nullptr;

}  // namespace

void setup() {
  const proto::ResetCause cause = teensy4::read_and_clear_reset_cause();
  teensy4::watchdog_start(pins::kWatchdogMs);
  pinMode(pins::kRs485De, OUTPUT);
  digitalWrite(pins::kRs485De, HIGH);
  Serial.begin(0);  // USB: the rate is the host's business
  pressure.begin();
  bus.begin(node::kDefaultBaud);
  lead = new (node_memory)
      node::LeadNode(node::LeadHal{clock_source, host, bus, pressure, watchdog}, node::LeadSettings{}, cause);
  lead->begin();
}

void loop() { lead->poll(); }
