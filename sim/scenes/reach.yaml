# Object reaching (after the paper's): an object stands 2 m from the base at one of five placements;
# the robot grows out, turns towards it once it is in view, and must knock it over. Four object kinds
# differ in shape and colour; the panel is held out of demonstrations (an unseen object for evaluation).
# World: x forward from the base, y left, z up; floor top at z = 0. Lengths in m.
name: reach
description: knock over an object 2 m away at one of five placements
time_limit: 60
stuck_seconds: 6
side_view: x
base: {position: [0.0, 0.0], heading_deg: 0}
initial_length: [1.05, 1.25]

choices:
  placement:  # 2 m from the base at -28, -14, 0, 14, 28 degrees
    options:
      right_far: {shift: [1.766, -0.939, 0]}
      right_near: {shift: [1.941, -0.484, 0]}
      ahead: {shift: [2.0, 0.0, 0]}
      left_near: {shift: [1.941, 0.484, 0]}
      left_far: {shift: [1.766, 0.939, 0]}
  target_kind:
    options: {bottle: {}, carton: {}, can: {}, panel: {}}
    held_out: [panel]
offsets:
  target: [[-0.05, 0.05], [-0.05, 0.05], [0, 0]]

elements:
  - {name: floor, shape: box, center: [1.5, 0.0, -0.05], half: [3.0, 2.6, 0.05], color: [0.56, 0.56, 0.53], texture: checker}
  - {name: back_wall, shape: box, center: [3.6, 0.0, 0.5], half: [0.05, 2.5, 0.5], color: [0.72, 0.76, 0.82]}
  - {name: left_wall, shape: box, center: [1.5, 2.45, 0.25], half: [2.2, 0.05, 0.25], color: [0.80, 0.70, 0.54]}
  - {name: right_wall, shape: box, center: [1.5, -2.45, 0.25], half: [2.2, 0.05, 0.25], color: [0.80, 0.70, 0.54]}
  - {name: shelf, shape: box, center: [3.2, 1.6, 0.3], half: [0.25, 0.4, 0.3], color: [0.55, 0.40, 0.30]}
  - {name: crate, shape: box, center: [3.0, -1.7, 0.2], half: [0.3, 0.3, 0.2], rpy_deg: [0, 0, 20], color: [0.62, 0.52, 0.36]}

objects:
  - {name: bottle, role: target, shape: cylinder, position: [0, 0], radius: 0.05, half_height: 0.17, color: [0.15, 0.65, 0.30], when: {target_kind: bottle}, varies_with: placement, offset: target}
  - {name: carton, role: target, shape: box, position: [0, 0], half: [0.06, 0.06, 0.18], yaw_deg: 20, color: [0.20, 0.35, 0.85], when: {target_kind: carton}, varies_with: placement, offset: target}
  - {name: can, role: target, shape: cylinder, position: [0, 0], radius: 0.075, half_height: 0.12, color: [0.85, 0.15, 0.15], when: {target_kind: can}, varies_with: placement, offset: target}
  - {name: panel, role: target, shape: box, position: [0, 0], half: [0.025, 0.11, 0.16], color: [0.95, 0.80, 0.15], when: {target_kind: panel}, varies_with: placement, offset: target}

success:
  knocked: target
failures:  # grown past every placement without knocking the object over
  - reason: missed
    tip_in: {center: [3.2, 0.0, 0.5], half: [0.8, 2.6, 0.6]}
  - reason: missed
    tip_in: {center: [1.5, 1.9, 0.5], half: [2.5, 0.5, 0.6]}
  - reason: missed
    tip_in: {center: [1.5, -1.9, 0.5], half: [2.5, 0.5, 0.6]}

# The expert steers only on what the cameras show (panovine.sim.expert, `track`): it grows, and while
# the object is in view of a revealed camera it turns the most distal free yaw joint a little towards it.
expert:
  steps:
    - track: {role: target}
