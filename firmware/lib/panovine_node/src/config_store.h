// A local node's NodeConfigData in non-volatile storage: magic, wire-encoded record, CRC-16. Anything else
// in the storage (erased flash, an older layout, a torn write) reads as "no stored config".
#pragma once

#include <stddef.h>
#include <stdint.h>

#include "hal.h"
#include "panovine_protocol.h"

namespace panovine {
namespace node {

// One byte written to the Teensy 4.0's EEPROM emulation (the core's teensy4/eeprom.c) normally costs one
// flash page program, but a byte whose 4 KB sector has no free log entry left makes the core erase that
// sector and program back every byte it holds (at most 72 on a Teensy 4.0: 1080 bytes over 15 sectors).
// With the W25Q16JV flash's maxima (sector erase 400 ms, page program 3 ms) that is 400 + 72 * 3 = 616 ms.
constexpr uint32_t kWorstByteWriteMs = 616;
// The watchdog timeout while a record is written (kicked after each byte): above one worst-case byte.
constexpr uint32_t kStorageWatchdogMs = 2000;
static_assert(kStorageWatchdogMs > kWorstByteWriteMs, "the storage watchdog must outlast one sector erase");

class ConfigStore {
 public:
  static constexpr uint32_t kMagic = 0x314E5650u;  // "PVN1"
  static constexpr size_t kRecordSize = 4 + proto::NodeConfigData::kWireSize + 2;

  explicit ConfigStore(ConfigStorage& storage, size_t offset = 0) : storage_(storage), offset_(offset) {}

  // True and `out` filled when a valid record is stored.
  bool load(proto::NodeConfigData& out);
  // One byte per storage write, the watchdog kicked after each (see kWorstByteWriteMs).
  bool save(const proto::NodeConfigData& config, Watchdog& watchdog);

 private:
  ConfigStorage& storage_;
  size_t offset_;
};

// The settings a node runs on before anything was stored.
proto::NodeConfigData default_node_config(uint8_t address);

}  // namespace node
}  // namespace panovine
