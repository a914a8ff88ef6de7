# PanoVine robot configuration: the example robot, with the authors' calibration tables.
# Copy this file for your robot and replace the tables with your own (panovine.host.calibration builds
# them from recorded sweeps). Units are in the key names; angles are in degrees here, rad in code.
name: example-vine

# Geometry shared by every robot of this design; null = panovine/robot_model.yaml shipped with panovine.
# A path is relative to this file.
robot_model: null

# `templates` holds YAML anchors for reuse below (`*name`, or `<<: *name` to merge); it is not read itself.
templates:
  # The authors' encoder -> joint angle table (BRIEF.md section 2): primary encoder ticks -> degrees.
  # Every joint table has this form (`authors` alone also names this one).
  authors_table: &authors_table
    ticks: [-49888, -39916, -29944, -19972, 0, 19972, 29944, 39916, 49888]
    degrees: [57, 50, 41, 30, 0, -30, -41, -50, -57]
  # Settings shared by all six joints; a joint overrides any of them by naming it.
  joint_defaults: &joint_defaults
    encoder_to_degrees: *authors_table
    limits_deg: {min: -55, max: 55}
    max_rate_deg_s: 20            # teleop rate limit
    rate_at_full_duty_deg_s: 40   # joint speed at duty 1: the teleop rate -> duty gain
    max_duty: 0.8                 # cap for PWM pulses and for the local's position loop

# Joints from the base. Each joint has two antagonistic motors on one local unit; `sign` says how that
# motor's encoder ticks relate to the table's ticks (the second encoder reads the negative of the first).
joints:
  - {<<: *joint_defaults, name: pair1_proximal, primary: {node: 1, channel: 0, sign: 1}, antagonist: {node: 1, channel: 1, sign: -1}}
  - {<<: *joint_defaults, name: pair1_distal,   primary: {node: 2, channel: 0, sign: 1}, antagonist: {node: 2, channel: 1, sign: -1}}
  - {<<: *joint_defaults, name: pair2_proximal, primary: {node: 3, channel: 0, sign: 1}, antagonist: {node: 3, channel: 1, sign: -1}}
  - {<<: *joint_defaults, name: pair2_distal,   primary: {node: 4, channel: 0, sign: 1}, antagonist: {node: 4, channel: 1, sign: -1}}
  - {<<: *joint_defaults, name: pair3_proximal, primary: {node: 5, channel: 0, sign: 1}, antagonist: {node: 5, channel: 1, sign: -1}}
  - {<<: *joint_defaults, name: pair3_distal,   primary: {node: 6, channel: 0, sign: 1}, antagonist: {node: 6, channel: 1, sign: -1}}

joint_control:
  pulse_ms: 100                 # teleop pulse; longer than the 33 ms joystick period so pulses overlap

growth:
  max_speed_m_s: 0.10
  max_length_m: 4.23            # end of the authors' odometer -> length calibration

# Growth spool: CubeMars AK80-9 in MIT mode on CAN.
spool:
  can: {interface: socketcan, channel: can0, bitrate: 1000000}   # or gs_usb / slcan; virtual for tests
  motor_id: 1
  reply_id: 0                   # where the motor's replies go: its "master" id (some V1.x firmware: motor_id)
  mit_limits:                   # must match the motor firmware (these: current AK80-9 firmware)
    position_rad: 12.5
    velocity_rad_s: 50.0
    torque_nm: 18.0
    kp_max: 500.0
    kd_max: 5.0
  reply_temperature_offset_c: 40  # reply temperature byte = deg C + offset
  radius_m: 0.05
  gear_ratio: 1.0               # motor output revolutions per spool revolution
  payout_direction: 1           # +1: positive motor rotation pays material out
  payout_per_length: 2.0        # eversion: about 2 m of payout per m of growth
  velocity_kd: 2.0              # damping gain of the velocity mode used for growth
  watchdog_timeout_ms: 250      # host silent this long: zero torque, then exit motor mode
  reply_timeout_ms: 500
  # odometer (rad of motor rotation in the payout direction since zero) -> deployed length (m)
  odometer_to_length_m: {x: [0.0, 169.2], y: [0.0, 4.23]}

# Body pressure: Proportion-Air QB3-style regulator, 0-10 V command and monitor, 0-30 psi.
pressure:
  command_volts_to_kpa: {x: [0.0, 10.0], y: [0.0, 206.84]}
  monitor_volts_to_kpa: {x: [0.0, 10.0], y: [0.0, 206.84]}
  setpoint_pwm: {full_scale_counts: 4095, full_scale_volts: 10.0}   # lead PWM after filter + amplifier
  feedback_adc: {full_scale_counts: 4095, full_scale_volts: 10.0}   # lead ADC behind its divider
  max_kpa: 35.0
  default_kpa: 14.0
  step_kpa: 1.0                 # one joystick X/A press

# Cameras by USB path (camera 0 nearest the base). Spread them over USB controllers: 19 streams exceed
# one USB 2.0 bus.
cameras:
  - {index: 0, name: base, path: /dev/v4l/by-path/pci-0000:03:00.0-usb-0:1:1.0-video-index0}
  - {index: 1, name: pair1_cam1, path: /dev/v4l/by-path/pci-0000:04:00.0-usb-0:1:1.0-video-index0}
  - {index: 2, name: pair1_cam2, path: /dev/v4l/by-path/pci-0000:05:00.0-usb-0:1:1.0-video-index0}
  - {index: 3, name: pair1_cam3, path: /dev/v4l/by-path/pci-0000:06:00.0-usb-0:1:1.0-video-index0}
  - {index: 4, name: pair1_cam4, path: /dev/v4l/by-path/pci-0000:03:00.0-usb-0:2:1.0-video-index0}
  - {index: 5, name: pair1_cam5, path: /dev/v4l/by-path/pci-0000:04:00.0-usb-0:2:1.0-video-index0}
  - {index: 6, name: pair1_cam6, path: /dev/v4l/by-path/pci-0000:05:00.0-usb-0:2:1.0-video-index0}
  - {index: 7, name: pair2_cam1, path: /dev/v4l/by-path/pci-0000:06:00.0-usb-0:2:1.0-video-index0}
  - {index: 8, name: pair2_cam2, path: /dev/v4l/by-path/pci-0000:03:00.0-usb-0:3:1.0-video-index0}
  - {index: 9, name: pair2_cam3, path: /dev/v4l/by-path/pci-0000:04:00.0-usb-0:3:1.0-video-index0}
  - {index: 10, name: pair2_cam4, path: /dev/v4l/by-path/pci-0000:05:00.0-usb-0:3:1.0-video-index0}
  - {index: 11, name: pair2_cam5, path: /dev/v4l/by-path/pci-0000:06:00.0-usb-0:3:1.0-video-index0}
  - {index: 12, name: pair2_cam6, path: /dev/v4l/by-path/pci-0000:03:00.0-usb-0:4:1.0-video-index0}
  - {index: 13, name: pair3_cam1, path: /dev/v4l/by-path/pci-0000:04:00.0-usb-0:4:1.0-video-index0}
  - {index: 14, name: pair3_cam2, path: /dev/v4l/by-path/pci-0000:05:00.0-usb-0:4:1.0-video-index0}
  - {index: 15, name: pair3_cam3, path: /dev/v4l/by-path/pci-0000:06:00.0-usb-0:4:1.0-video-index0}
  - {index: 16, name: pair3_cam4, path: /dev/v4l/by-path/pci-0000:03:00.0-usb-0:5:1.0-video-index0}
  - {index: 17, name: pair3_cam5, path: /dev/v4l/by-path/pci-0000:04:00.0-usb-0:5:1.0-video-index0}
  - {index: 18, name: pair3_cam6, path: /dev/v4l/by-path/pci-0000:05:00.0-usb-0:5:1.0-video-index0}
