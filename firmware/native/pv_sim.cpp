// The C API of pv_sim.h over panovine::sim::SimBus.
#include "pv_sim.h"

#include <new>

#include "sim_bus.h"

using panovine::sim::SimBus;
using panovine::sim::Unit;

struct pv_sim {
  explicit pv_sim(const pv_sim_config& config) : bus(config) {}
  SimBus bus;
};

namespace {

bool valid_channel(uint32_t channel) { return channel < 2; }
bool valid_pair(int32_t pair) { return pair == PV_PAIR_FORWARD || pair == PV_PAIR_RETURN; }

}  // namespace

extern "C" {

void pv_sim_default_config(pv_sim_config* config) {
  *config = pv_sim_config{};
  config->num_nodes = 6;
  config->turnaround_ns = 2000;
  config->driver_release_ns = 1000;
  config->boot_ns = 300000000;  // Teensy 4: USB and clock start-up before setup() runs
  config->watchdog_ns = 500000000;
  config->host_queue_bytes = 4u << 20;
  config->seed = 1;
  config->encoder_noise_counts = 1.0;
  config->builtin_plant = 1;
  config->flash_program_ns = 400000;   // W25Q16JV page program, typical (3 ms at most)
  config->flash_erase_ns = 45000000;   // W25Q16JV 4 KB sector erase, typical (400 ms at most)
}

pv_sim* pv_sim_create(const pv_sim_config* config) {
  if (config == nullptr || config->num_nodes < 1 || config->num_nodes > panovine::proto::kNumLocals) return nullptr;
  return new (std::nothrow) pv_sim(*config);
}

void pv_sim_destroy(pv_sim* sim) { delete sim; }

uint32_t pv_sim_schema_hash(void) { return panovine::proto::kSchemaHash; }

void pv_sim_advance(pv_sim* sim, uint64_t duration_ns) { sim->bus.advance(duration_ns); }

uint64_t pv_sim_now_ns(const pv_sim* sim) { return sim->bus.now_ns(); }

uint64_t pv_sim_lead_clock_ns(const pv_sim* sim) { return sim->bus.lead_clock_ns(); }

size_t pv_sim_host_write(pv_sim* sim, const uint8_t* data, size_t length) { return sim->bus.host_write(data, length); }

size_t pv_sim_host_read(pv_sim* sim, uint8_t* out, size_t capacity) { return sim->bus.host_read(out, capacity); }

size_t pv_sim_host_pending(const pv_sim* sim) { return sim->bus.host_pending(); }

int pv_sim_motor_output(const pv_sim* sim, uint32_t unit, uint32_t channel, pv_motor_output* out) {
  const Unit* u = sim->bus.unit(unit);
  if (u == nullptr || !valid_channel(channel)) return -1;
  const panovine::node::MotorDrive& d = u->motors.outputs[channel];
  out->asleep = d.asleep;
  out->reverse = d.reverse;
  out->duty = d.duty;
  return 0;
}

int pv_sim_set_encoder_volts(pv_sim* sim, uint32_t unit, uint32_t channel, double volts) {
  Unit* u = sim->bus.unit(unit);
  if (u == nullptr || !valid_channel(channel)) return -1;
  u->plant.enabled = false;
  u->analog.counts[channel] = volts / 3.3 * 4095.0;
  return 0;
}

int pv_sim_set_builtin_plant(pv_sim* sim, uint32_t unit, int32_t enabled) {
  Unit* u = sim->bus.unit(unit);
  if (u == nullptr) return -1;
  u->plant.enabled = enabled != 0;
  return 0;
}

int pv_sim_set_imu_quaternion(pv_sim* sim, uint32_t unit, double w, double x, double y, double z) {
  Unit* u = sim->bus.unit(unit);
  if (u == nullptr) return -1;
  u->imu.quat[0] = w;
  u->imu.quat[1] = x;
  u->imu.quat[2] = y;
  u->imu.quat[3] = z;
  return 0;
}

int pv_sim_set_pressure_feedback_volts(pv_sim* sim, double volts) {
  sim->bus.set_pressure_feedback_volts(volts);
  return 0;
}

double pv_sim_pressure_setpoint_volts(const pv_sim* sim) { return sim->bus.pressure_setpoint_volts(); }

int pv_sim_set_byte_error_rate(pv_sim* sim, int32_t pair, double rate) {
  if (!valid_pair(pair) || rate < 0 || rate > 1) return -1;
  sim->bus.error_rate[pair] = rate;
  return 0;
}

int pv_sim_set_drop_rate(pv_sim* sim, int32_t pair, double rate) {
  if (!valid_pair(pair) || rate < 0 || rate > 1) return -1;
  sim->bus.drop_rate[pair] = rate;
  return 0;
}

int pv_sim_set_power(pv_sim* sim, uint32_t unit, int32_t on) {
  Unit* u = sim->bus.unit(unit);
  if (u == nullptr) return -1;
  sim->bus.set_power(*u, on != 0);
  return 0;
}

int pv_sim_set_mute(pv_sim* sim, uint32_t unit, int32_t mute) {
  Unit* u = sim->bus.unit(unit);
  if (u == nullptr) return -1;
  u->mute = mute != 0;
  return 0;
}

int pv_sim_set_stuck_driver(pv_sim* sim, uint32_t unit, int32_t stuck) {
  Unit* u = sim->bus.unit(unit);
  if (u == nullptr) return -1;
  sim->bus.set_stuck(*u, stuck != 0);
  return 0;
}

int pv_sim_set_hang(pv_sim* sim, uint32_t unit, int32_t hang) {
  Unit* u = sim->bus.unit(unit);
  if (u == nullptr) return -1;
  u->hung = hang != 0;
  return 0;
}

int pv_sim_set_de_float(pv_sim* sim, uint32_t unit, uint64_t ns) {
  Unit* u = sim->bus.unit(unit);
  if (u == nullptr) return -1;
  sim->bus.set_de_float(*u, ns);
  return 0;
}

int pv_sim_fill_flash(pv_sim* sim, uint32_t unit) {
  Unit* u = sim->bus.unit(unit);
  if (u == nullptr) return -1;
  u->storage.fill();
  return 0;
}

int pv_sim_set_imu_present(pv_sim* sim, uint32_t unit, int32_t present) {
  Unit* u = sim->bus.unit(unit);
  if (u == nullptr) return -1;
  u->imu.present = present != 0;
  return 0;
}

void pv_sim_bus_stats(const pv_sim* sim, pv_bus_stats* out) { sim->bus.bus_stats(*out); }

int pv_sim_node_info(const pv_sim* sim, uint32_t unit, pv_node_info* out) {
  const Unit* u = sim->bus.unit(unit);
  if (u == nullptr) return -1;
  sim->bus.node_info(*u, *out);
  return 0;
}

}  // extern "C"
