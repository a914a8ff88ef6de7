// Firmware of a local unit (Teensy 4.0): two motors, two encoders, a BNO055, one node on the RS-485 bus.
// The bus address comes from the stored config (NODE_CONFIG), else from PANOVINE_NODE_ADDRESS (build flag).
#include <Arduino.h>
#include <Wire.h>

#include <new>

#include "arduino_hal.h"
#include "bus_timing.h"
#include "local_node.h"
#include "local_pins.h"
#include "teensy4_registers.h"

#ifndef PANOVINE_NODE_ADDRESS
#define PANOVINE_NODE_ADDRESS 1
#endif
static_assert(PANOVINE_NODE_ADDRESS >= 1 && PANOVINE_NODE_ADDRESS <= 6, "PANOVINE_NODE_ADDRESS must be 1..6");

// Namespace aliases, not `using namespace panovine`: the core declares its own global `namespace teensy`.
namespace hal = panovine::teensy_hal;
namespace node = panovine::node;
namespace pins = panovine::local_pins;
namespace proto = panovine::proto;
namespace teensy4 = panovine::teensy4;

namespace {

constexpr hal::Drv8838Pins kMotorPins[2] = {{pins::kMotor0Phase, pins::kMotor0Enable, pins::kMotor0Sleep},
                                            {pins::kMotor1Phase, pins::kMotor1Enable, pins::kMotor1Sleep}};
constexpr uint8_t kEncoderPins[2] = {pins::kEncoder0, pins::kEncoder1};

uint8_t bus_rx_memory[512];
uint8_t bus_tx_memory[256];

hal::MicrosClock clock_source;
hal::UartLink bus(Serial1, pins::kRs485De, bus_rx_memory, sizeof bus_rx_memory, bus_tx_memory, sizeof bus_tx_memory);
hal::Drv8838Outputs motors(kMotorPins, pins::kMotorPwmHz);
hal::AnalogEncoders encoders(kEncoderPins);
hal::WireI2c i2c(Wire);
hal::EepromStorage storage;
hal::RtWatchdog watchdog;

// Built in setup(), once the reset cause is known; no heap.
alignas(node::LocalNode) uint8_t node_memory[sizeof(node::LocalNode)];
node::LocalNode* local = nullptr;

}  // namespace

// The core calls this hook once clocks and fast GPIO are set up, about 300 ms before setup() (it waits for
// USB first). Until the UART takes DE over in setup(), a floating DE could let this booting unit drive the
// shared return pair and garble every other node's reports: hold it low from here on. The pull-down on DE
// (firmware/README.md, wiring) covers reset and the few milliseconds before this hook.
extern "C" void startup_middle_hook(void) {
  pinMode(pins::kRs485De, OUTPUT);
  digitalWrite(pins::kRs485De, LOW);
}

void setup() {
  const proto::ResetCause cause = teensy4::read_and_clear_reset_cause();
  teensy4::watchdog_start(pins::kWatchdogMs);
  motors.begin();
  encoders.begin();
  i2c.begin(pins::kI2cHz);
  bus.begin(node::kDefaultBaud);
  node::LocalSettings settings;
  settings.default_address = PANOVINE_NODE_ADDRESS;
  settings.encoder = pins::kEncoderSpec;
  settings.watchdog_ms = pins::kWatchdogMs;
  local = new (node_memory)
      node::LocalNode(node::LocalHal{clock_source, bus, motors, encoders, i2c, storage, watchdog}, settings, cause);
  local->begin();
}

void loop() { local->poll(); }
