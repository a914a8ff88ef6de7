# The navigation course (after the paper's): 6 m long, up to 1.5 m tall. From the base the robot
# grows along an entry corridor, turns ~90 deg right into a branch (straight on is a dead end),
# climbs a 45 deg slope onto a platform, crosses an unsupported gap onto a higher platform (lift, then
# bend down), passes a post that stands left or right of its way (steer the other way), makes a late
# sharp turn into a narrow chute on that side and climbs a second slope to the exit sign.
# World: x forward from the base, y left, z up; floor top at z = 0. Lengths in m.
name: course
description: branch, slope, unsupported gap, obstacle, sharp turn, second slope to the exit
time_limit: 200
stuck_seconds: 6
side_view: y
base: {position: [0.0, 0.0], heading_deg: 0}
initial_length: [1.05, 1.25]

choices:
  # Which side the post leaves free, and with it the side of the final chute: the far part of the
  # course is mirrored about the branch's centre line.
  end_side:
    options:
      right: {}
      left: {mirror: {axis: x, about: 1.4}}
offsets:
  far: [[0, 0], [-0.05, 0.05], [0, 0]]  # where the far side of the gap begins (gap 0.25..0.35 m)
  obstacle: [[-0.05, 0.05], [-0.1, 0.1], [0, 0]]

elements:
  - {name: floor, shape: box, center: [1.2, -1.6, -0.05], half: [3.6, 3.0, 0.05], color: [0.56, 0.56, 0.53], texture: checker}
  # entry corridor (y in [-0.3, 0.3]) and the dead end straight on
  - {name: entry_left, shape: box, center: [1.1, 0.325, 0.3], half: [1.475, 0.025, 0.3], color: [0.80, 0.70, 0.54]}
  - {name: entry_right, shape: box, center: [0.35, -0.325, 0.3], half: [0.70, 0.025, 0.3], color: [0.80, 0.70, 0.54]}
  - {name: entry_back, shape: box, center: [-0.375, 0.0, 0.3], half: [0.025, 0.35, 0.3], color: [0.80, 0.70, 0.54]}
  - {name: dead_end_right, shape: box, center: [2.175, -0.325, 0.3], half: [0.40, 0.025, 0.3], color: [0.80, 0.70, 0.54]}
  - {name: dead_end, shape: box, center: [2.6, 0.0, 0.3], half: [0.025, 0.35, 0.3], color: [0.62, 0.36, 0.30]}
  # the branch to the right (x in [1.05, 1.75], heading -y), open beside the platform so joints there can swing
  - {name: branch_west, shape: box, center: [1.025, -0.95, 0.3], half: [0.025, 0.6, 0.3], color: [0.80, 0.70, 0.54]}
  - {name: branch_east, shape: box, center: [1.775, -0.95, 0.3], half: [0.025, 0.6, 0.3], color: [0.80, 0.70, 0.54]}
  # 45 deg slope up to a platform 0.35 m high, which ends at the gap (long enough to land on after the crest)
  - {name: slope, shape: box, center: [1.4, -1.410, 0.140], half: [0.35, 0.2475, 0.05], rpy_deg: [-45, 0, 0], texture: checker, color: [0.42, 0.52, 0.72]}
  - {name: platform, shape: box, center: [1.4, -1.775, 0.175], half: [0.35, 0.225, 0.175], texture: checker, color: [0.42, 0.52, 0.72]}
  # the gap (y in [-2.3, -2.0]) and the far platform, 0.12 m higher than the near one
  - {name: far_platform, shape: box, center: [1.4, -2.775, 0.235], half: [1.25, 0.475, 0.235], texture: checker, color: [0.50, 0.62, 0.50], offset: far}
  - {name: far_wall, shape: box, center: [0.55, -3.275, 0.6], half: [2.15, 0.025, 0.6], color: [0.80, 0.70, 0.54], varies_with: end_side, offset: far}
  - {name: far_outer, shape: box, center: [2.675, -2.800, 0.77], half: [0.025, 0.5, 0.3], color: [0.80, 0.70, 0.54], varies_with: end_side, offset: far}
  - {name: far_inner, shape: box, center: [0.125, -2.575, 0.77], half: [0.025, 0.275, 0.3], color: [0.80, 0.70, 0.54], varies_with: end_side, offset: far}
  # the narrow chute at the far corner: level for 0.25 m (so the tip is lined up with it before it
  # climbs), its slope and the exit
  - {name: chute_wall, shape: box, center: [-0.6, -2.825, 0.77], half: [0.75, 0.025, 0.45], color: [0.80, 0.70, 0.54], varies_with: end_side, offset: far}
  - {name: chute_floor, shape: box, center: [0.025, -3.050, 0.235], half: [0.125, 0.2, 0.235], texture: checker, color: [0.50, 0.62, 0.50], varies_with: end_side, offset: far}
  - {name: chute_slope, shape: box, center: [-0.285, -3.050, 0.585], half: [0.212, 0.2, 0.05], rpy_deg: [0, 45, 0], texture: checker, color: [0.42, 0.52, 0.72], varies_with: end_side, offset: far}
  - {name: chute_fill, shape: box, center: [-0.25, -3.050, 0.235], half: [0.15, 0.2, 0.235], color: [0.42, 0.52, 0.72], varies_with: end_side, offset: far}
  - {name: exit_platform, shape: box, center: [-0.8, -3.050, 0.385], half: [0.4, 0.2, 0.385], texture: checker, color: [0.42, 0.52, 0.72], varies_with: end_side, offset: far}
  - {name: exit_end, shape: box, center: [-1.225, -3.050, 0.77], half: [0.025, 0.25, 0.6], color: [0.80, 0.70, 0.54], varies_with: end_side, offset: far}
  - {name: exit_sign, shape: box, center: [-1.18, -3.050, 1.04], half: [0.02, 0.2, 0.14], color: [0.10, 0.78, 0.22], varies_with: end_side, offset: far}

objects:
  - {name: post, role: obstacle, shape: cylinder, position: [1.5, -2.85], ground_z: 0.47, radius: 0.06, half_height: 0.2, color: [0.90, 0.35, 0.10], varies_with: end_side, offset: [far, obstacle]}

success:
  tip_in: {center: [-0.7, -3.050, 0.85], half: [0.35, 0.2, 0.2], varies_with: end_side, offset: far}
failures:
  - reason: wrong_branch
    tip_in: {center: [2.25, 0.0, 0.3], half: [0.35, 0.35, 0.35]}
  - reason: fell
    tip_in: {center: [1.4, -2.150, 0.12], half: [0.7, 0.15, 0.14]}
  - reason: collision
    knocked: obstacle

# The privileged expert's plan (panovine.sim.expert): grow, and steer only where the course needs it,
# aiming from the body's actual state each time. Aims turn while growing at 0.3 of the feed, as an
# operator steers a vine: a policy learned from such turns gets further along the course than one
# learned from turns made standing (policy/README); at 1.0 the body outruns its turns and misses the
# branch or stalls. The second turn begins at 2.1 m of body, before the body beyond the first can reach the
# branch's east wall: begun at 2.2 m, the wall had already straightened the tip in a third of the
# episodes and the turn came out 30 deg smaller there, two kinds of demonstration at one state that no
# policy input tells apart (policy/README, "An aim pinned at its joint's limit").
expert:
  steps:
    - grow_until: {tip_in: {center: [1.65, 0.0, 0.08], half: [0.1, 0.3, 0.2]}}
    - aim: {joint: 0, at: [1.6, -1.0, 0.08], grow: 0.3}
    - grow_until: {length: 2.1}
    - aim: {joint: 2, at: [1.42, -2.1, 0.45], grow: 0.3}
    - grow_until: {tip_in: {center: [1.4, -1.950, 0.6], half: [0.4, 0.05, 0.3]}}
    - aim: {joint: 4, at: [1.27, -3.0, 0.55], varies_with: end_side, offset: [far, obstacle], grow: 0.3}
    - bend: {joint: 5, angle_deg: 22}
    - grow_until: {tip_in: {center: [1.4, -2.6, 0.9], half: [1.0, 0.15, 0.4], offset: far}}
    - bend: {joint: 5, angle_deg: 6}
    - grow_until: {length_grown: 0.1}
    - aim: {joint: 4, at: [1.27, -3.0, 0.55], varies_with: end_side, offset: [far, obstacle], grow: 0.3}
    - grow_until: {tip_in: {center: [1.4, -3.0, 0.55], half: [1.0, 0.06, 0.3], varies_with: end_side, offset: far}}
    - aim: {joint: 4, heading_deg: -125, varies_with: end_side, grow: 0.3}
    - grow_until: {done: true}
