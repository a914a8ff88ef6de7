# PanoVine packet spec: the single source of truth for every byte on the host link and the RS-485 bus.
#
# Edit this file, then run `panovine protocol generate` (C++ header + PROTOCOL.md); the Python codec reads
# it at import time. Rules: little-endian, packed, fields in declaration order; add new fields only at the
# end of a message; never reuse a message id. The schema hash covers names, types, order, array lengths,
# enum values, flag bits, ids and framing constants (not docs, units or ranges), so changing any of those
# makes old firmware and new hosts refuse each other at the handshake instead of misreading bytes.
#
# Field types: u8 i8 u16 i16 u32 i32 f32 bool (u8 0/1) char (text, needs a length), or the name of an enum,
# flag set or record below. `length` makes a fixed array (a number or a constant's name). `range` is the
# valid [min, max] of the value (checked when encoding in Python, by `valid()` in C++); `values` lists the
# only values allowed (checked the same way), `default` is the value a new record holds (else zero, or the
# range's minimum), `unit` the physical unit and `scale` what one count of the raw value is in it
# (physical = raw x scale). None of these change the bytes, so none is in the schema hash.

protocol:
  name: panovine
  version: 1
  max_payload: 255          # bytes; the header's length field is a u8

framing:
  doc: >-
    frame = COBS(header | payload | crc16) followed by one 0x00 delimiter. The CRC covers every header and
    payload byte and is sent little-endian. A corrupt or lost byte costs at most the frame it is in: the
    decoder resynchronises at the next 0x00.
  delimiter: 0x00
  crc:
    name: crc-16-mcrf4xx    # crcmod's predefined name
    poly: 0x1021
    init: 0xFFFF
    reflected: true
    xor_out: 0x0000
    check: 0x6F91           # CRC of the ASCII bytes "123456789"
  header:
    - {name: version, type: u8, doc: "protocol.version of the sender's spec"}
    - {name: source, type: u8, doc: "sender address (never broadcast)"}
    - {name: destination, type: u8, doc: "receiver address, or broadcast"}
    - {name: type, type: u8, doc: "message id"}
    - {name: sequence, type: u8, doc: "per-sender counter, +1 per frame sent, wraps; receivers count gaps per sender"}
    - {name: length, type: u8, doc: "payload bytes that follow the header"}

addresses:
  lead: 0
  local_first: 1
  local_last: 6
  host: 0xFE
  broadcast: 0xFF

constants:
  num_locals: 6
  motors_per_node: 2
  encoders_per_node: 2
  log_text_length: 80

enums:
  MotorMode:
    type: u8
    doc: What a motor channel does with its command.
    values:
      coast: {value: 0, doc: "driver asleep (nSLEEP low): the joint is backdrivable"}
      brake: {value: 1, doc: "both outputs low: the motor resists motion"}
      pwm_pulse: {value: 2, doc: "drive at the signed duty for pulse_ms, then brake by itself (teleop rate control)"}
      position: {value: 3, doc: "closed loop to target_ticks, duty limited to max_duty"}
  ResetCause:
    type: u8
    doc: Why the MCU last started (Teensy 4 SRC_SRSR), reported after boot.
    values:
      unknown: {value: 0, doc: "not determined"}
      power_on: {value: 1, doc: "power applied"}
      watchdog: {value: 2, doc: "the hardware watchdog fired: the firmware hung"}
      software: {value: 3, doc: "firmware-requested reset (SYSRESETREQ)"}
      external_pin: {value: 4, doc: "reset button or reset pin"}
      lockup: {value: 5, doc: "CPU lockup (fault inside a fault handler)"}
      jtag: {value: 6, doc: "debugger reset"}
      temperature: {value: 7, doc: "die over-temperature"}
  LogLevel:
    type: u8
    doc: Severity of a LOG message.
    values:
      debug: {value: 0, doc: "detail for developers"}
      info: {value: 1, doc: "normal event"}
      warning: {value: 2, doc: "degraded but working"}
      error: {value: 3, doc: "something failed"}
  AckResult:
    type: u8
    doc: Outcome of a request that the lead acknowledges.
    values:
      ok: {value: 0, doc: "applied"}
      invalid_argument: {value: 1, doc: "a field was out of range or inconsistent; nothing applied"}
      unknown_node: {value: 2, doc: "no such node, or it did not answer"}
      busy: {value: 3, doc: "another request of this kind is in progress"}
      not_permitted: {value: 4, doc: "refused in the current state (e.g. while e-stopped)"}
      timeout: {value: 5, doc: "the node did not confirm in time"}

flags:
  NodeStatus:
    type: u16
    doc: State of one local unit, set by the local itself.
    bits:
      command_timeout: {bit: 0, doc: "no valid NODE_COMMAND within the command timeout: both motors stopped"}
      estop: {bit: 1, doc: "NODE_ESTOP latched, or the lead's commands say e-stop or host timeout: motors held stopped"}
      encoder0_fault: {bit: 2, doc: "encoder 0 jumped implausibly or its signal is out of range: its ticks are frozen"}
      encoder1_fault: {bit: 3, doc: "encoder 1 jumped implausibly or its signal is out of range: its ticks are frozen"}
      imu_fault: {bit: 4, doc: "the IMU stopped answering: the quaternion is the last good one"}
      motor0_stall: {bit: 5, doc: "motor 0 position loop made no progress within the stall timeout: output off"}
      motor1_stall: {bit: 6, doc: "motor 1 position loop made no progress within the stall timeout: output off"}
      booted: {bit: 7, doc: "less than one second since reset: reset_cause is fresh"}
      default_address: {bit: 8, doc: "no stored config: the address is the build-flag default"}
      motor0_on_target: {bit: 9, doc: "motor 0 is within the deadband of its position target"}
      motor1_on_target: {bit: 10, doc: "motor 1 is within the deadband of its position target"}
  LeadStatus:
    type: u16
    doc: State of the lead.
    bits:
      host_timeout: {bit: 0, doc: "no valid host command within the host timeout: every motor commanded to stop"}
      estop: {bit: 1, doc: "e-stop latched (ESTOP received): motors stopped until CLEAR_ESTOP"}
      node_schema_mismatch: {bit: 2, doc: "a local answered PING with a different schema hash: it is not polled"}
      config_default: {bit: 3, doc: "no stored config: running on defaults"}

records:
  FirmwareVersion:
    doc: Semantic version of a firmware image.
    fields:
      - {name: major, type: u8, doc: "incompatible changes"}
      - {name: minor, type: u8, doc: "features"}
      - {name: patch, type: u8, doc: "fixes"}
  MotorCommand:
    doc: One motor channel's command.
    fields:
      - {name: mode, type: MotorMode, doc: "what the channel does"}
      - {name: duty, type: i16, unit: "full scale", scale: 0.0001, range: [-10000, 10000], doc: "signed duty for pwm_pulse (sign = direction)"}
      - {name: pulse_ms, type: u16, unit: ms, range: [0, 60000], doc: "pwm_pulse duration; a new command restarts it"}
      - {name: target_ticks, type: i32, unit: ticks, doc: "position target, multi-turn encoder ticks"}
      - {name: max_duty, type: u16, unit: "full scale", scale: 0.0001, range: [0, 10000], doc: "position-mode duty limit"}
  NodeMotors:
    doc: Both motor channels of one local unit.
    fields:
      - {name: motor, type: MotorCommand, length: motors_per_node, doc: "channel 0 and channel 1"}
  NodeCounters:
    doc: A local's own receive and safety counters; each saturates at its maximum instead of wrapping.
    fields:
      - {name: rx_ok, type: u16, doc: "frames received intact"}
      - {name: crc_errors, type: u16, doc: "frames with a bad CRC"}
      - {name: framing_errors, type: u16, doc: "invalid COBS, bad length, unknown type, a broadcast source, or a field out of range"}
      - {name: overruns, type: u16, doc: "frames longer than the receive buffer, or UART overruns"}
      - {name: seq_gaps, type: u16, doc: "frames missed from the lead, by sequence number"}
      - {name: command_timeouts, type: u16, doc: "times the command timeout stopped the motors"}
      - {name: schema_mismatches, type: u16, doc: "frames with another protocol version"}
  NodeConfigData:
    doc: A local's stored settings (non-volatile); applied at once and kept across resets.
    fields:
      - {name: address, type: u8, range: [1, 6], doc: "bus address of the node"}
      - {name: command_timeout_ms, type: u16, unit: ms, range: [10, 10000], doc: "stop both motors after this long without a valid NODE_COMMAND"}
      - {name: position_deadband_ticks, type: u16, unit: ticks, doc: "position loop: no drive within this distance of the target"}
      - {name: position_gain, type: f32, unit: "duty per tick", range: [0, 1], doc: "position loop proportional gain (duty fraction per tick of error)"}
      - {name: stall_timeout_ms, type: u16, unit: ms, range: [0, 60000], doc: "position loop: output off after this long driving without progress (0 = never)"}
      - {name: encoder_jump_limit, type: u16, unit: ticks, range: [1, 65535], doc: "largest plausible change between two encoder samples"}
  NodeSnapshot:
    doc: The lead's latest data from one local unit.
    fields:
      - {name: present, type: bool, doc: "the node answered its last token (or was re-probed successfully)"}
      - {name: age_us, type: u32, unit: us, doc: "time since this node's data was received (saturates)"}
      - {name: status, type: NodeStatus, doc: "the node's status flags"}
      - {name: encoder_ticks, type: i32, length: encoders_per_node, unit: ticks, doc: "multi-turn encoder position"}
      - {name: encoder_raw, type: u16, length: encoders_per_node, unit: "ADC counts", doc: "raw analog reading of each encoder"}
      - {name: applied_duty, type: i16, length: motors_per_node, unit: "full scale", scale: 0.0001, range: [-10000, 10000], doc: "duty the driver applies now"}
      - {name: imu_quat, type: i16, length: 4, unit: "1 (unit quaternion, Q14)", scale: 0.00006103515625, range: [-16384, 16384], doc: "IMU orientation quaternion w, x, y, z"}
  NodeInfo:
    doc: What the lead knows about one local from its last PONG.
    fields:
      - {name: present, type: bool, doc: "the node answers"}
      - {name: firmware, type: FirmwareVersion, doc: "the node's firmware version"}
      - {name: reset_cause, type: ResetCause, doc: "why the node last started"}
      - {name: schema_hash, type: u32, doc: "the node's packet spec hash"}
      - {name: config, type: NodeConfigData, doc: "the node's stored settings, from its last PONG"}
  NodeStats:
    doc: Per-node bus counters kept by the lead, plus the node's own counters from its last report.
    fields:
      - {name: reports_ok, type: u32, doc: "valid reports received"}
      - {name: timeouts, type: u32, doc: "tokens that got no valid report within the slot timeout"}
      - {name: crc_errors, type: u32, doc: "return-pair frames with a bad CRC during this node's slot"}
      - {name: framing_errors, type: u32, doc: "return-pair framing errors during this node's slot"}
      - {name: seq_gaps, type: u32, doc: "reports missed, by the node's sequence number"}
      - {name: node, type: NodeCounters, doc: "the node's own counters"}
  BusConfig:
    doc: The lead's bus settings (SET_CONFIG writes them, HELLO_REPLY reads them back); kept until reset.
    fields:
      - {name: cycle_period_us, type: u32, unit: us, range: [0, 1000000], doc: "bus cycle period; 0 = as fast as the wire allows"}
      - {name: slot_timeout_us, type: u16, unit: us, range: [20, 60000], doc: "how long the lead waits for a report after granting the token"}
      - {name: node_command_timeout_ms, type: u16, unit: ms, range: [10, 10000], doc: "locals stop their motors after this long without a command"}
      - {name: host_timeout_ms, type: u16, unit: ms, range: [10, 10000], doc: "the lead stops every motor after this long without a valid host command"}
      - {name: enabled_mask, type: u8, doc: "bit k-1 enables node k"}
      - {name: stats_period_ms, type: u16, unit: ms, doc: "BUS_STATS period; 0 = only on GET_STATS"}
      - {name: reprobe_period_ms, type: u16, unit: ms, range: [10, 60000], doc: "how often a missing node is probed again"}
      - {name: bus_baud, type: u32, unit: baud, values: [1000000, 1500000, 2000000, 3000000, 4000000, 6000000], default: 2000000, doc: "RS-485 rate: the rates the Teensy 4 UART clock (24 MHz) divides exactly"}

messages:
  # ---- host -> lead -------------------------------------------------------------------------------
  HELLO:
    id: 0x01
    direction: host->lead
    doc: Handshake request; the lead answers HELLO_REPLY.
    fields:
      - {name: nonce, type: u32, doc: "echoed in the reply, to pair request and answer"}
  SET_CONFIG:
    id: 0x03
    direction: host->lead
    doc: Bus settings; the lead answers ACK and keeps them until reset (HELLO_REPLY reads them back).
    fields:
      - {name: config, type: BusConfig, doc: "the settings to run on"}
  JOINT_COMMANDS:
    id: 0x04
    direction: host->lead
    doc: >-
      Every node's motor commands; the lead forwards entry k-1 in node k's NODE_COMMAND of every cycle until
      the next JOINT_COMMANDS (a pwm_pulse counts down on the lead, so repeating it never lengthens it). Also
      feeds the host watchdog.
    fields:
      - {name: nodes, type: NodeMotors, length: num_locals, doc: "index k-1 is node k"}
  PRESSURE_SETPOINT:
    id: 0x05
    direction: host->lead
    doc: Pressure regulator command voltage; the host converts pressure to volts with the robot config.
    fields:
      - {name: setpoint_mv, type: u16, unit: V, scale: 0.001, range: [0, 10000], doc: "regulator command input"}
  ESTOP:
    id: 0x06
    direction: host->lead
    doc: >-
      Latch the e-stop until CLEAR_ESTOP: the lead broadcasts NODE_ESTOP and brakes every motor; answered by ACK.
      Addressed to the lead or to broadcast.
    fields: []
  CLEAR_ESTOP:
    id: 0x07
    direction: host->lead
    doc: Release the e-stop; answered by ACK.
    fields: []
  GET_STATS:
    id: 0x08
    direction: host->lead
    doc: Ask for BUS_STATS now.
    fields: []
  SET_NODE_CONFIG:
    id: 0x09
    direction: host->lead
    doc: Write a local's stored config (e.g. its address); the lead answers ACK once the node answers PING at its (new) address.
    fields:
      - {name: node, type: u8, range: [1, 6], doc: "the node's current address"}
      - {name: config, type: NodeConfigData, doc: "the settings to store"}

  # ---- lead -> host -------------------------------------------------------------------------------
  HELLO_REPLY:
    id: 0x02
    direction: lead->host
    doc: >-
      Handshake answer. Its first three fields are frozen for all protocol versions, so a host can always
      read a foreign firmware's schema hash and say so.
    fields:
      - {name: schema_hash, type: u32, doc: "hash of the lead firmware's packet spec"}
      - {name: protocol_version, type: u8, doc: "protocol.version of the lead firmware's spec"}
      - {name: firmware, type: FirmwareVersion, doc: "lead firmware version"}
      - {name: nonce, type: u32, doc: "the HELLO's nonce"}
      - {name: reset_cause, type: ResetCause, doc: "why the lead last started"}
      - {name: node_count, type: u8, range: [0, 6], doc: "locals present now"}
      - {name: config, type: BusConfig, doc: "the bus settings the lead runs on now"}
      - {name: nodes, type: NodeInfo, length: num_locals, doc: "index k-1 is node k"}
  BUS_SNAPSHOT:
    id: 0x10
    direction: lead->host
    doc: Sent after every bus cycle.
    fields:
      - {name: cycle, type: u32, doc: "bus cycle counter"}
      - {name: lead_time_us, type: u32, unit: us, doc: "lead clock when the cycle ended (wraps)"}
      - {name: lead_status, type: LeadStatus, doc: "the lead's flags"}
      - {name: pressure_setpoint_mv, type: u16, unit: V, scale: 0.001, doc: "regulator command being output"}
      - {name: pressure_feedback_mv, type: u16, unit: V, scale: 0.001, doc: "regulator monitor input"}
      - {name: nodes, type: NodeSnapshot, length: num_locals, doc: "index k-1 is node k"}
  BUS_STATS:
    id: 0x11
    direction: lead->host
    doc: Counters of the lead and of every node; periodically and on GET_STATS.
    fields:
      - {name: cycles, type: u32, doc: "bus cycles run"}
      - {name: cycle_overruns, type: u32, doc: "cycles that took longer than the cycle period"}
      - {name: host_crc_errors, type: u32, doc: "host-link frames with a bad CRC"}
      - {name: host_framing_errors, type: u32, doc: "host-link frames with invalid COBS, a bad length or a payload of the wrong size"}
      - {name: host_overruns, type: u32, doc: "host-link frames too long for the buffer"}
      - {name: host_timeouts, type: u32, doc: "times the host watchdog stopped the motors"}
      - {name: nodes, type: NodeStats, length: num_locals, doc: "index k-1 is node k"}
      - {name: host_unknown_types, type: u32, doc: "host-link frames with a message id this firmware does not know"}
      - {name: host_version_mismatches, type: u32, doc: "host-link frames of another protocol version"}
      - {name: host_invalid_values, type: u32, doc: "well-formed host-link frames with a field out of its range (refused)"}
      - {name: host_broadcast_sources, type: u32, doc: "host-link frames whose source is the broadcast address (refused)"}
      - {name: node_schema_mismatches, type: u32, doc: "PONGs carrying another packet spec's schema hash; such a node is not polled, and HELLO_REPLY names it and its hash"}
  LOG:
    id: 0x12
    direction: lead->host
    doc: A short text event from the lead (or about a node).
    fields:
      - {name: level, type: LogLevel, doc: "severity"}
      - {name: node, type: u8, range: [0, 6], doc: "0 = the lead itself, else the node concerned"}
      - {name: text, type: char, length: log_text_length, doc: "UTF-8, NUL-padded"}
  ACK:
    id: 0x13
    direction: lead->host
    doc: Outcome of SET_CONFIG, ESTOP, CLEAR_ESTOP or SET_NODE_CONFIG.
    fields:
      - {name: acked_type, type: u8, doc: "message id of the request"}
      - {name: acked_sequence, type: u8, doc: "header sequence of the request"}
      - {name: result, type: AckResult, doc: "outcome"}

  # ---- lead <-> locals (RS-485) -------------------------------------------------------------------
  NODE_COMMAND:
    id: 0x20
    direction: lead->locals
    doc: >-
      One node's motor commands, addressed to it just before its TOKEN in every cycle. Per node rather than one
      broadcast for all six: a 34-byte frame fits on the forward pair while the previous node's 52-byte report
      is on the return pair, so the return pair never waits for a long broadcast.
    fields:
      - {name: lead_status, type: LeadStatus, doc: "e-stop and host-timeout state (motors already zeroed)"}
      - {name: motors, type: NodeMotors, doc: "this node's channels; pwm_pulse carries the pulse time still left"}
  TOKEN:
    id: 0x21
    direction: lead->locals
    doc: Grants the addressed node the return pair for one NODE_REPORT; sent right after its NODE_COMMAND.
    fields: []
  NODE_REPORT:
    id: 0x22
    direction: locals->lead
    doc: A local's answer to its TOKEN.
    fields:
      - {name: status, type: NodeStatus, doc: "the node's flags"}
      - {name: reset_cause, type: ResetCause, doc: "why the node last started"}
      - {name: command_sequence, type: u8, doc: "header sequence of the last NODE_COMMAND applied"}
      - {name: encoder_ticks, type: i32, length: encoders_per_node, unit: ticks, doc: "multi-turn encoder position"}
      - {name: encoder_raw, type: u16, length: encoders_per_node, unit: "ADC counts", doc: "raw analog reading"}
      - {name: applied_duty, type: i16, length: motors_per_node, unit: "full scale", scale: 0.0001, range: [-10000, 10000], doc: "duty applied now"}
      - {name: imu_quat, type: i16, length: 4, unit: "1 (unit quaternion, Q14)", scale: 0.00006103515625, range: [-16384, 16384], doc: "orientation w, x, y, z"}
      - {name: counters, type: NodeCounters, doc: "the node's receive and safety counters"}
  NODE_CONFIG:
    id: 0x23
    direction: lead->locals
    doc: Store and apply a config in the addressed node (no answer; the lead PINGs the new address).
    fields:
      - {name: config, type: NodeConfigData, doc: "the settings"}
  PING:
    id: 0x24
    direction: lead->locals
    doc: Probe the addressed node; grants the return pair for one PONG.
    fields: []
  PONG:
    id: 0x25
    direction: locals->lead
    doc: A local's identity and settings.
    fields:
      - {name: schema_hash, type: u32, doc: "hash of the node firmware's packet spec"}
      - {name: firmware, type: FirmwareVersion, doc: "node firmware version"}
      - {name: reset_cause, type: ResetCause, doc: "why the node last started"}
      - {name: uptime_ms, type: u32, unit: ms, doc: "time since reset (wraps)"}
      - {name: config, type: NodeConfigData, doc: "the node's current settings"}
  NODE_ESTOP:
    id: 0x26
    direction: lead->locals
    doc: >-
      Broadcast by the lead the moment it latches the e-stop, ahead of the next NODE_COMMANDs: every local brakes
      both motors at once and keeps them braked until a NODE_COMMAND whose lead_status no longer says estop.
    fields: []
