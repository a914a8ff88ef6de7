// A local node's NodeConfigData in non-volatile storage: magic, wire-encoded record, CRC-16. Anything else
// in the storage (erased flash, an older layout, a torn write) reads as "no stored config".
#pragma once

#include <stddef.h>
#include <stdint.h>

#include "hal.h"
#include "panovine_protocol.h"

namespace panovine {
namespace node {

class ConfigStore {
 public:
  static constexpr uint32_t kMagic = 0x314E5650u;  // "PVN1"
  static constexpr size_t kRecordSize = 4 + proto::NodeConfigData::kWireSize + 2;

  explicit ConfigStore(ConfigStorage& storage, size_t offset = 0) : storage_(storage), offset_(offset) {}

  // True and `out` filled when a valid record is stored.
  bool load(proto::NodeConfigData& out);
  bool save(const proto::NodeConfigData& config);

 private:
  ConfigStorage& storage_;
  size_t offset_;
};

// The settings a node runs on before anything was stored.
proto::NodeConfigData default_node_config(uint8_t address);

}  // namespace node
}  // namespace panovine
