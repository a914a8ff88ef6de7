# Vine-robot physics: nominal constants and the per-episode randomisation ranges ([low, high], drawn
# uniformly from the episode seed). Lengths in m, times in s, angles in degrees.

node_spacing: 0.05      # material distance between body nodes (joints snap to the nearest node)
physics_hz: 60          # integration rate; control loops run slower and the simulator substeps

growth:
  max_tip_speed: 0.15   # m/s at nominal pressure for a short straight body
  length_drag: 0.06     # tail drag: speed / (1 + length_drag * deployed length)
  curvature_drag: 0.06  # internal friction around bends: speed * exp(-curvature_drag * total turning, rad)
  retract_speed: 0.08
  nominal_pressure_kpa: 20
  min_pressure_kpa: 8   # no growth below this
  stall_angle_deg: 25   # a tip meeting a surface within this angle of its normal stalls; beyond it slides
  buckle_threshold: 0.04   # m of paid-out length waiting behind the tip (blocked, or fed too fast) before the base buckles

spool:
  max_payout_speed: 0.35  # m/s of material (the tip moves at half of it)
  gain: 4.0               # 1/s, position mode
  lag: 0.1                # s, first-order lag of the payout speed

joints:
  gain: 3.0             # 1/s: joint speed command per rad of error (position mode)
  deadband_deg: 0.4     # the local controller rests within this of the target
  wind_up_deg: 6        # how far a blocked joint's motor winds up past the joint (compliance)

# An unsupported span ending at the tip kinks down at its root (the last node resting on something)
# once its weight moment about the root (m of body x m of horizontal lever) passes a limit, which
# scales with pressure. A pitch joint bent up carries the span beyond it far better than bare fabric.
droop:
  fabric_moment: 0.015  # about a 0.17 m horizontal overhang
  joint_moment: 0.28    # about a 0.75 m horizontal overhang, from a lifting pitch joint
  collapse_speed_deg: 90  # per s, while a span kinks down
  support_gap: 0.012    # a node this close above an up-facing surface rests on it

randomization:
  backlash_deg: [1.0, 4.0]
  lag_s: [0.12, 0.35]
  max_joint_speed_deg: [28, 40]
  tip_speed_factor: [0.8, 1.1]
  initial_buckle: [0.0, 0.2]      # the odometer reads this much more than the deployed length
  buckle_extra: [0.02, 0.10]      # each buckle swallows up to this (per episode) more of the following payout
  initial_joint_deg: 4
  base_heading_deg: 3
  base_offset: 0.02
  encoder_noise_ticks: 40
  length_noise: 0.002
  imu_noise: 0.004
  camera_brightness: [0.7, 1.25]
