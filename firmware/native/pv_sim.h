/* Plain C API of the PanoVine native bus simulation: one lead and N locals running the real node logic on a
 * virtual-time RS-485 model. Used from Python through ctypes (panovine.firmware); see that module's docstring.
 *
 * Units are numbered 1..N: unit k starts with bus address k (its build-flag default) and keeps its number
 * even if a NODE_CONFIG moves it to another address. Times are virtual nanoseconds. Functions taking a unit
 * or a channel return 0 on success and -1 for an index out of range. */
#ifndef PANOVINE_PV_SIM_H
#define PANOVINE_PV_SIM_H

#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

typedef struct pv_sim pv_sim;

typedef struct {
  uint32_t num_nodes;          /* 1..6 */
  uint32_t turnaround_ns;      /* a local's reply latency: grant received -> first start bit on the return pair */
  uint32_t driver_release_ns;  /* a local keeps DE asserted this long after its last stop bit */
  uint32_t boot_ns;            /* time from power-on (or watchdog reset) to the firmware running */
  uint32_t watchdog_ns;        /* hardware watchdog timeout */
  uint32_t host_queue_bytes;   /* lead -> host buffer; the lead drops frames when it is full */
  uint64_t seed;               /* random source of the error injection and the encoder noise */
  double encoder_noise_counts; /* standard deviation of the simulated ADC noise */
  int32_t builtin_plant;       /* 1: every unit's motors drive a simple shaft model that sets its encoders */
  uint32_t flash_program_ns;   /* EEPROM emulation: one flash page program (one changed byte) */
  uint32_t flash_erase_ns;     /* EEPROM emulation: one 4 KB sector erase (a byte whose sector log is full) */
} pv_sim_config;

typedef struct {
  int32_t asleep;  /* nSLEEP low: coast */
  int32_t reverse; /* PH */
  uint32_t duty;   /* EN duty, 0..10000; 0 while awake = brake */
} pv_motor_output;

typedef struct {
  uint64_t forward_bytes;       /* bytes the lead put on the forward pair */
  uint64_t return_bytes;        /* bytes the locals put on the return pair */
  uint64_t forward_corrupted;   /* receptions corrupted by injection or baud mismatch (per receiver) */
  uint64_t forward_dropped;
  uint64_t return_corrupted;    /* corrupted by injection, baud mismatch or collision */
  uint64_t return_dropped;
  uint64_t collisions;          /* times a driver switched on while another one was driving */
  uint64_t collided_bytes;      /* return-pair bytes garbled by a second driver */
  uint32_t max_drivers;         /* most drivers ever on the return pair at once */
  uint32_t reserved;
  uint64_t reports_accepted;    /* NODE_REPORTs the lead accepted */
  uint64_t corrupted_reports_accepted; /* ... whose bytes differ from what the node sent (must stay 0) */
  uint64_t cycles;              /* bus cycles the lead finished */
  uint64_t complete_cycles;     /* ... in which every node it expected reported */
} pv_bus_stats;

typedef struct {
  int32_t powered;
  int32_t running;          /* powered, booted, not hung */
  uint32_t address;
  uint32_t status;          /* NodeStatus bits, as the node would report them now */
  uint32_t reset_cause;     /* ResetCause of the current boot */
  uint32_t boots;
  uint32_t baud;
  uint32_t reports_sent;
  int32_t encoder_ticks[2];
  uint32_t encoder_raw[2];
  int32_t applied_duty[2];
  uint32_t rx_ok, crc_errors, framing_errors, overruns, seq_gaps, command_timeouts, schema_mismatches;
  double shaft_angle[2];    /* built-in plant, radians */
  uint64_t storage_busy_ns; /* time spent writing the EEPROM emulation, since the sim started */
  uint32_t storage_erases;  /* flash sector erases of the EEPROM emulation */
  uint32_t reserved;
} pv_node_info;

enum { PV_PAIR_FORWARD = 0, PV_PAIR_RETURN = 1 };

void pv_sim_default_config(pv_sim_config* config);
pv_sim* pv_sim_create(const pv_sim_config* config);
void pv_sim_destroy(pv_sim* sim);
uint32_t pv_sim_schema_hash(void);

void pv_sim_advance(pv_sim* sim, uint64_t duration_ns);
uint64_t pv_sim_now_ns(const pv_sim* sim);
/* The lead's clock now, ns: the time its BUS_SNAPSHOTs are stamped with (lead_time_us), unwrapped. */
uint64_t pv_sim_lead_clock_ns(const pv_sim* sim);

/* The lead's USB serial. */
size_t pv_sim_host_write(pv_sim* sim, const uint8_t* data, size_t length);
size_t pv_sim_host_read(pv_sim* sim, uint8_t* out, size_t capacity);
size_t pv_sim_host_pending(const pv_sim* sim);

/* Plant hooks. */
int pv_sim_motor_output(const pv_sim* sim, uint32_t unit, uint32_t channel, pv_motor_output* out);
int pv_sim_set_encoder_volts(pv_sim* sim, uint32_t unit, uint32_t channel, double volts); /* turns the unit's built-in plant off */
int pv_sim_set_builtin_plant(pv_sim* sim, uint32_t unit, int32_t enabled);
int pv_sim_set_imu_quaternion(pv_sim* sim, uint32_t unit, double w, double x, double y, double z);
int pv_sim_set_pressure_feedback_volts(pv_sim* sim, double volts);
double pv_sim_pressure_setpoint_volts(const pv_sim* sim);

/* Fault injection. */
int pv_sim_set_byte_error_rate(pv_sim* sim, int32_t pair, double rate);
int pv_sim_set_drop_rate(pv_sim* sim, int32_t pair, double rate);
int pv_sim_set_power(pv_sim* sim, uint32_t unit, int32_t on);
int pv_sim_set_mute(pv_sim* sim, uint32_t unit, int32_t mute);          /* keeps running, never drives the return pair */
int pv_sim_set_stuck_driver(pv_sim* sim, uint32_t unit, int32_t stuck); /* drives the return pair all the time */
int pv_sim_set_hang(pv_sim* sim, uint32_t unit, int32_t hang);          /* firmware stops running: the watchdog resets it */
int pv_sim_set_imu_present(pv_sim* sim, uint32_t unit, int32_t present);
/* After each reset while powered, the unit's RS-485 DE floats high for `ns` (no pull-down, firmware not yet
 * driving it low): its transceiver drives the return pair meanwhile. 0 (default): DE low from reset. */
int pv_sim_set_de_float(pv_sim* sim, uint32_t unit, uint64_t ns);
/* The EEPROM emulation's worst case: every byte holds data and every sector's log is full, so the next changed
 * byte of each sector erases it and programs its 72 bytes back. */
int pv_sim_fill_flash(pv_sim* sim, uint32_t unit);

/* Counters. */
void pv_sim_bus_stats(const pv_sim* sim, pv_bus_stats* out);
int pv_sim_node_info(const pv_sim* sim, uint32_t unit, pv_node_info* out);

#ifdef __cplusplus
}
#endif

#endif /* PANOVINE_PV_SIM_H */
