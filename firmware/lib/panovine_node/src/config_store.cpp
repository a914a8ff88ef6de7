#include "config_store.h"

namespace panovine {
namespace node {

bool ConfigStore::load(proto::NodeConfigData& out) {
  uint8_t record[kRecordSize];
  if (!storage_.read(offset_, record, sizeof record)) return false;
  const uint8_t* p = record;
  uint32_t magic = 0;
  proto::wire::get(p, magic);
  if (magic != kMagic) return false;
  const uint16_t crc = static_cast<uint16_t>(record[kRecordSize - 2] | (record[kRecordSize - 1] << 8));
  if (proto::crc16(record, kRecordSize - 2) != crc) return false;
  proto::NodeConfigData config;
  proto::decode_fields(config, p);
  if (!proto::valid(config)) return false;
  out = config;
  return true;
}

bool ConfigStore::save(const proto::NodeConfigData& config, Watchdog& watchdog) {
  uint8_t record[kRecordSize];
  uint8_t* p = record;
  proto::wire::put(p, kMagic);
  proto::encode_fields(config, p);
  const uint16_t crc = proto::crc16(record, kRecordSize - 2);
  record[kRecordSize - 2] = static_cast<uint8_t>(crc);
  record[kRecordSize - 1] = static_cast<uint8_t>(crc >> 8);
  for (size_t i = 0; i < sizeof record; ++i) {
    const bool ok = storage_.write(offset_ + i, &record[i], 1);
    watchdog.kick();
    if (!ok) return false;
  }
  return true;
}

proto::NodeConfigData default_node_config(uint8_t address) {
  proto::NodeConfigData c;
  c.address = address;
  c.command_timeout_ms = 200;
  c.position_deadband_ticks = 20;
  c.position_gain = 0.0005f;  // full duty at 2000 ticks (about half a motor turn) of error
  c.stall_timeout_ms = 1000;
  c.encoder_jump_limit = 512;  // 1/8 turn per 0.5 ms sample: 15000 rpm, above any motor here
  return c;
}

}  // namespace node
}  // namespace panovine
