# PanoVine robot model: the body geometry shared by the simulator and the real robot.
#
# Material position s: metres of body wall measured from the base. Because a vine robot grows by
# everting material at its tip, a part mounted at s sits s metres along the body from the base and is
# out in the world (revealed) once the deployed length reaches s.
# Body frame at any point: tangent (towards the tip), left, up. Yaw bends about "up" (+ turns left),
# pitch about "left" (+ lifts the distal body up). Azimuth is measured around the tangent from "up",
# right-handed, so +90 is the body's right side.

body:
  length: 6.0      # m of tube: the longest deployment
  diameter: 0.16   # m

# Three pairs, proximal first: 0.15 m within a pair, 1 m between pairs, after a 1 m base segment.
joints:
  - {s: 1.00, axis: yaw,   limit_deg: 57}
  - {s: 1.15, axis: pitch, limit_deg: 57}
  - {s: 2.00, axis: yaw,   limit_deg: 57}
  - {s: 2.15, axis: pitch, limit_deg: 57}
  - {s: 3.00, axis: yaw,   limit_deg: 57}
  - {s: 3.15, axis: pitch, limit_deg: 57}

# 19 cameras: one between the base and joint 0, then six after each pair: on both sides of the body
# (near its equator, where a 60 deg tilt looks out level), a distal pair first so that both sides are
# watched as soon as a segment comes out, then a proximal pair and a lower distal pair; never
# underneath (where the body rests on the floor).
# Field of view: a camera tilted 60 deg off the body axis cannot see within (60 - hfov/2) deg of that
# axis. With the 70 deg of a plain webcam that is 25 deg: an object the tip is aimed at is out of
# every view for the whole approach, and the reach target was seen by at most two views for a moment
# (policy/README, "What the cameras see"). Wide-angle 110 deg modules leave 5 deg: the target stays
# in view while the body turns towards it.
cameras:
  tilt_deg: 60     # optical axis to body axis
  hfov_deg: 110
  mounts:
    - {s: 0.50, facing: distal,   azimuth_deg: 90,   offset: 0.03}
    - {s: 1.30, facing: distal,   azimuth_deg: 85,   offset: 0.03}
    - {s: 1.43, facing: distal,   azimuth_deg: -85,  offset: 0.03}
    - {s: 1.56, facing: proximal, azimuth_deg: 85,   offset: 0.03}
    - {s: 1.69, facing: proximal, azimuth_deg: -85,  offset: 0.03}
    - {s: 1.82, facing: distal,   azimuth_deg: 110,  offset: 0.025}
    - {s: 1.95, facing: distal,   azimuth_deg: -110, offset: 0.025}
    - {s: 2.30, facing: distal,   azimuth_deg: 85,   offset: 0.03}
    - {s: 2.43, facing: distal,   azimuth_deg: -85,  offset: 0.03}
    - {s: 2.56, facing: proximal, azimuth_deg: 85,   offset: 0.03}
    - {s: 2.69, facing: proximal, azimuth_deg: -85,  offset: 0.03}
    - {s: 2.82, facing: distal,   azimuth_deg: 110,  offset: 0.025}
    - {s: 2.95, facing: distal,   azimuth_deg: -110, offset: 0.025}
    - {s: 3.30, facing: distal,   azimuth_deg: 85,   offset: 0.03}
    - {s: 3.43, facing: distal,   azimuth_deg: -85,  offset: 0.03}
    - {s: 3.56, facing: proximal, azimuth_deg: 85,   offset: 0.03}
    - {s: 3.69, facing: proximal, azimuth_deg: -85,  offset: 0.03}
    - {s: 3.82, facing: distal,   azimuth_deg: 110,  offset: 0.025}
    - {s: 3.95, facing: distal,   azimuth_deg: -110, offset: 0.025}

# Local units (one IMU each), before and after each joint pair.
local_units:
  - {s: 0.90}
  - {s: 1.25}
  - {s: 1.90}
  - {s: 2.25}
  - {s: 2.90}
  - {s: 3.25}

# Encoder ticks -> joint angle per joint. "authors" is the table of panovine.calibration; a robot of
# its own gives {ticks: [...], degrees: [...]} per joint. Encoder b of each joint reads -1 x encoder a.
calibration:
  joints: authors
