// ConfigStore: round trip, and everything that is not a valid record reads as "nothing stored".
#include "config_store.h"
#include "fakes.h"
#include "unit_check.h"

using panovine::node::ConfigStore;
using panovine::node::default_node_config;
using panovine::proto::NodeConfigData;

TEST(erased_storage_has_no_config) {
  fakes::Storage storage;
  ConfigStore store(storage);
  NodeConfigData c;
  CHECK(!store.load(c));
}

TEST(saved_config_loads_back) {
  fakes::Storage storage;
  fakes::Watchdog watchdog;
  ConfigStore store(storage, 16);
  NodeConfigData c = default_node_config(4);
  c.position_gain = 0.125f;
  c.stall_timeout_ms = 777;
  CHECK(store.save(c, watchdog));
  NodeConfigData back;
  CHECK(store.load(back));
  CHECK_EQ(back.address, 4);
  CHECK_EQ(back.stall_timeout_ms, 777);
  CHECK_EQ(back.position_gain, 0.125f);
  CHECK_EQ(back.command_timeout_ms, c.command_timeout_ms);
}

TEST(corrupted_record_is_rejected) {
  fakes::Storage storage;
  fakes::Watchdog watchdog;
  ConfigStore store(storage);
  CHECK(store.save(default_node_config(2), watchdog));
  storage.bytes[6] ^= 0x10;
  NodeConfigData c;
  CHECK(!store.load(c));
}

TEST(out_of_range_values_are_rejected_even_with_a_good_crc) {
  fakes::Storage storage;
  fakes::Watchdog watchdog;
  ConfigStore store(storage);
  NodeConfigData bad = default_node_config(2);
  bad.address = 9;  // not a local address
  CHECK(store.save(bad, watchdog));
  NodeConfigData c;
  CHECK(!store.load(c));
}

TEST(save_writes_one_byte_at_a_time_and_kicks_the_watchdog_after_each) {
  // A single byte can block for a flash sector erase: the watchdog must be fed between bytes, not once.
  fakes::Storage storage;
  fakes::Watchdog watchdog;
  ConfigStore store(storage);
  CHECK(store.save(default_node_config(3), watchdog));
  CHECK_EQ(storage.writes, static_cast<int>(ConfigStore::kRecordSize));
  CHECK_EQ(watchdog.kicks, static_cast<int>(ConfigStore::kRecordSize));
}

TEST(save_stops_at_the_first_failed_byte) {
  fakes::Storage storage;
  storage.bytes.resize(ConfigStore::kRecordSize + 2);
  fakes::Watchdog watchdog;
  ConfigStore store(storage, 5);  // the record would end 3 bytes past the storage
  CHECK(!store.save(default_node_config(3), watchdog));
  CHECK_EQ(storage.writes, static_cast<int>(ConfigStore::kRecordSize) - 2);
}

TEST(defaults_are_valid) {
  for (uint8_t a = 1; a <= 6; ++a) CHECK(panovine::proto::valid(default_node_config(a)));
}

int main() { return unit::run_all(); }
