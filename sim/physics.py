"""Vine-robot physics in material coordinates.

The body is a chain of nodes every `node_spacing` metres of material from the base. Node k carries a
position and the frame (tangent, left, up) of the segment that leaves it; the tip lies on the last
segment at the deployed length L. A vine robot grows at the tip and everted material does not slide
over the ground, so the state only changes by

- growth: the tip advances along its heading; new nodes are laid down where the tip has been;
- rotations of everything distal to one node: a joint bending, or an unsupported span collapsing.

Node frames carry no roll (the body lies on its underside): "left" stays horizontal, so a yaw joint
turns about the most vertical axis it can and a pitch joint about a horizontal one.

Every change is checked against the scene (the body is a chain of spheres of the body radius): the
tip slides along a surface it meets obliquely (along the crease where two meet) and stalls on one it
meets head-on; a rotation that would push the body into the scene is cut short (the joint is blocked
and its motor winds up, which is the joint's compliance), except that nodes resting on a surface or
moving along it ride over it. Free objects do not block: they are pushed, tipped and knocked over.

Droop: the span from the last node resting on something to the tip hangs on that root; once its
weight moment (length times horizontal lever) passes a limit it kinks down there until it lands or
hangs. Bare fabric carries little (a ~0.17 m overhang); a pitch joint bent up carries much more, so
crossing a gap means lifting with a joint near the edge and bending down again over the far side.

Growth: the spool pays out material; the tip advances by half the payout speed at most, limited by
pressure, tail drag and the friction of bends. Material the tip cannot take waits behind it; past a
threshold the base buckles, which makes the deployed length fall short of the odometer (payout / 2)
by a random amount. Joints: motor speed follows the local controller (rate or position mode) with a
first-order lag; the joint follows the motor through backlash. Encoders report the joint angle
through the inverse of the calibration table, so the same tables turn them back into angles.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from panovine.config_file import Fields, read_yaml
from panovine.robot_model import RobotModel
from panovine.sim.geometry import ShapeSet, axis_angle_matrix
from panovine.sim.objects import FreeObject

DEFAULT_PHYSICS_PATH = Path(__file__).with_name("physics.yaml")
_PENETRATION_TOLERANCE = 0.003  # m: contact resolution slop
_SUPPORT_NORMAL_Z = 0.3  # a surface whose normal points at least this much up can carry the body
_HANGING_LIMIT = np.deg2rad(80)  # a collapsing span stops once it hangs this steeply
_LIFTING_ANGLE = np.deg2rad(5)  # a pitch joint bent up more than this carries the span beyond it
_JOINT_CARRY = 0.2  # m past a lifting joint within which a span's root still hangs from that joint
_MAX_RIDE_UP = 0.03  # m: deeper than this into a surface, a rotation is blocked instead of riding over
_BLOCKED_RETRY = 0.2  # s before a blocked joint tries the same way again
_QUERY_CUTOFF = 0.15  # m: contact queries ignore shapes farther than this beyond the body surface
_SLIDE_RATIO = 0.5  # a node moving into a surface by less than this share of its motion slides along it


@dataclass(frozen=True)
class Range:
    low: float
    high: float

    def draw(self, rng: np.random.Generator, size: int | None = None):
        return rng.uniform(self.low, self.high, size)


@dataclass(frozen=True)
class RandomizationConfig:
    backlash: Range  # rad
    lag: Range  # s
    max_joint_speed: Range  # rad/s
    tip_speed_factor: Range
    initial_buckle: Range  # m
    buckle_extra: Range  # m
    initial_joint: float  # rad, +- uniform
    base_heading: float  # rad, +-
    base_offset: float  # m, +- per horizontal axis
    encoder_noise_ticks: float
    length_noise: float
    imu_noise: float
    camera_brightness: Range


@dataclass(frozen=True)
class PhysicsConfig:
    node_spacing: float
    physics_hz: float
    max_tip_speed: float
    length_drag: float
    curvature_drag: float
    retract_speed: float
    nominal_pressure_kpa: float
    min_pressure_kpa: float
    stall_cos: float  # cos of the stall angle
    buckle_threshold: float
    spool_max_payout_speed: float
    spool_gain: float
    spool_lag: float
    joint_gain: float
    joint_deadband: float
    joint_wind_up: float
    fabric_moment: float
    joint_moment: float
    collapse_speed: float
    support_gap: float
    randomization: RandomizationConfig

    @classmethod
    def load(cls, path: str | Path | None = None) -> "PhysicsConfig":
        path = Path(path) if path is not None else DEFAULT_PHYSICS_PATH
        document = read_yaml(path, name=path.name)
        top = document.fields()
        growth, spool, joints, droop, rand = (top.sub(k) for k in ("growth", "spool", "joints", "droop", "randomization"))

        def span(fields: Fields, key: str, scale: float = 1.0) -> Range:
            low, high = fields.vector(key, 2) * scale
            if high < low:
                raise fields.error(key, f"expected [low, high] with low <= high, got [{low:g}, {high:g}]")
            return Range(float(low), float(high))

        deg = np.pi / 180
        config = cls(
            node_spacing=top.number("node_spacing", minimum=0.005),
            physics_hz=top.number("physics_hz", minimum=5),
            max_tip_speed=growth.number("max_tip_speed", minimum=0.001),
            length_drag=growth.number("length_drag", minimum=0),
            curvature_drag=growth.number("curvature_drag", minimum=0),
            retract_speed=growth.number("retract_speed", minimum=0.001),
            nominal_pressure_kpa=growth.number("nominal_pressure_kpa", minimum=0.1),
            min_pressure_kpa=growth.number("min_pressure_kpa", minimum=0),
            stall_cos=float(np.cos(growth.number("stall_angle_deg", minimum=0, maximum=89) * deg)),
            buckle_threshold=growth.number("buckle_threshold", minimum=0.001),
            spool_max_payout_speed=spool.number("max_payout_speed", minimum=0.001),
            spool_gain=spool.number("gain", minimum=0.01),
            spool_lag=spool.number("lag", minimum=0),
            joint_gain=joints.number("gain", minimum=0.01),
            joint_deadband=joints.number("deadband_deg", minimum=0) * deg,
            joint_wind_up=joints.number("wind_up_deg", minimum=0) * deg,
            fabric_moment=droop.number("fabric_moment", minimum=0.0001),
            joint_moment=droop.number("joint_moment", minimum=0.0001),
            collapse_speed=droop.number("collapse_speed_deg", minimum=1) * deg,
            support_gap=droop.number("support_gap", minimum=0),
            randomization=RandomizationConfig(
                backlash=span(rand, "backlash_deg", deg),
                lag=span(rand, "lag_s"),
                max_joint_speed=span(rand, "max_joint_speed_deg", deg),
                tip_speed_factor=span(rand, "tip_speed_factor"),
                initial_buckle=span(rand, "initial_buckle"),
                buckle_extra=span(rand, "buckle_extra"),
                initial_joint=rand.number("initial_joint_deg", minimum=0) * deg,
                base_heading=rand.number("base_heading_deg", minimum=0) * deg,
                base_offset=rand.number("base_offset", minimum=0),
                encoder_noise_ticks=rand.number("encoder_noise_ticks", minimum=0),
                length_noise=rand.number("length_noise", minimum=0),
                imu_noise=rand.number("imu_noise", minimum=0),
                camera_brightness=span(rand, "camera_brightness"),
            ),
        )
        for fields in (growth, spool, joints, droop, rand, top):
            fields.finish()
        document.close()
        return config


@dataclass(frozen=True)
class EpisodeParams:
    """The per-episode draw of everything the randomisation varies about the robot itself."""

    backlash: np.ndarray  # (6,) rad, half of the dead band
    lag: np.ndarray  # (6,) s
    max_joint_speed: np.ndarray  # (6,) rad/s
    tip_speed_factor: float
    initial_buckle: float
    buckle_extra: float  # m, the most one buckle swallows beyond the waiting material
    initial_joints: np.ndarray  # (6,) rad
    base_heading: float  # rad, added to the scene's
    base_offset: np.ndarray  # (2,) m
    encoder_noise_ticks: float
    length_noise: float
    imu_noise: float
    camera_brightness: np.ndarray  # (19,)

    @classmethod
    def draw(cls, config: RandomizationConfig, rng: np.random.Generator, joints: int, cameras: int) -> "EpisodeParams":
        return cls(
            backlash=config.backlash.draw(rng, joints) / 2,
            lag=config.lag.draw(rng, joints),
            max_joint_speed=config.max_joint_speed.draw(rng, joints),
            tip_speed_factor=float(config.tip_speed_factor.draw(rng)),
            initial_buckle=float(config.initial_buckle.draw(rng)),
            buckle_extra=float(config.buckle_extra.draw(rng)),
            initial_joints=rng.uniform(-config.initial_joint, config.initial_joint, joints),
            base_heading=float(rng.uniform(-config.base_heading, config.base_heading)),
            base_offset=rng.uniform(-config.base_offset, config.base_offset, 2),
            encoder_noise_ticks=config.encoder_noise_ticks,
            length_noise=config.length_noise,
            imu_noise=config.imu_noise,
            camera_brightness=config.camera_brightness.draw(rng, cameras),
        )

    @classmethod
    def nominal(cls, config: RandomizationConfig, joints: int, cameras: int) -> "EpisodeParams":
        """Mid-range robot, no noise, no initial offsets: for tests that want exact answers."""
        mid = lambda r: (r.low + r.high) / 2  # noqa: E731
        return cls(
            backlash=np.full(joints, mid(config.backlash) / 2),
            lag=np.full(joints, mid(config.lag)),
            max_joint_speed=np.full(joints, mid(config.max_joint_speed)),
            tip_speed_factor=1.0,
            initial_buckle=0.0,
            buckle_extra=0.0,
            initial_joints=np.zeros(joints),
            base_heading=0.0,
            base_offset=np.zeros(2),
            encoder_noise_ticks=0.0,
            length_noise=0.0,
            imu_noise=0.0,
            camera_brightness=np.ones(cameras),
        )


class VinePhysics:
    """The simulated robot's body, joints, spool and the free objects around it, in one world.
    Commands are set with `command_position` / `command_rates`; `step(dt)` integrates."""

    def __init__(
        self,
        model: RobotModel,
        config: PhysicsConfig,
        static: ShapeSet,
        objects: list[FreeObject],
        base_position: np.ndarray,
        base_heading: float,
        initial_length: float,
        params: EpisodeParams,
        rng: np.random.Generator,
        pressure_kpa: float | None = None,
    ):
        self.model, self.config, self.static, self.objects = model, config, static, objects
        self.params, self.rng = params, rng
        self.radius = model.body_radius
        self.ds = config.node_spacing
        self.t = 0.0
        self.pressure_kpa = config.nominal_pressure_kpa if pressure_kpa is None else pressure_kpa
        n_joints = len(model.joints)
        self.joint_node = np.rint(model.joint_s / self.ds).astype(int)
        self.joint_is_yaw = np.array([j.axis == "yaw" for j in model.joints])
        self.max_nodes = int(np.floor(model.body_length / self.ds + 1e-9)) + 1
        self.pos = np.zeros((self.max_nodes, 3))
        self.frames = np.zeros((self.max_nodes, 3, 3))  # columns: tangent, left, up
        self.clearance = np.zeros(self.max_nodes)  # signed distance of each node's sphere surface to the scene
        self.normal = np.zeros((self.max_nodes, 3))
        self.droop = np.zeros(self.max_nodes)  # rad of collapse at each node, for bookkeeping
        self._object_set = ShapeSet([o.shape() for o in objects])

        # Joints: q is the joint angle; the motor drives it through backlash. Joints still in the tube
        # start at their initial angles; those already out bend the laid-down body below.
        initial_joints = np.clip(params.initial_joints, -model.joint_limits, model.joint_limits)
        hidden = model.joint_s > initial_length
        self.q = np.where(hidden, initial_joints, 0.0)
        self.motor = self.q.copy()
        self.motor_speed = np.zeros(n_joints)
        self.joint_mode = "position"
        self.joint_targets = self.q.copy()
        self.joint_rate_commands = np.zeros(n_joints)
        self._blocked_until = np.zeros(n_joints)
        self._blocked_sign = np.zeros(n_joints)

        # Spool: payout is material released, the odometer length is payout / 2.
        self.length = 0.0
        self.slack = params.initial_buckle
        self.buckle_debt = 0.0
        self.buckles = 0
        self.payout = 2 * (initial_length + self.slack)
        self.payout_speed = 0.0
        self.spool_mode = "position"
        self.length_target = self.payout / 2
        self.growth_rate_command = 0.0
        self.stalled = False
        self.stall_time = 0.0
        self.collapsing_root = -1

        c, s = np.cos(base_heading), np.sin(base_heading)
        self.pos[0] = base_position
        self.frames[0] = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        self.count = 1
        self._update_clearance(np.array([0]))
        self._lay_down_to(initial_length)
        for j in np.nonzero(~hidden)[0]:  # as far as the ground lets them
            self.q[j] = self._bend_joint(j, initial_joints[j])
        self.motor = self.q + rng.uniform(-1, 1, n_joints) * params.backlash

    # ----------------------------------------------------------------- state the world can see
    @property
    def last(self) -> int:
        return self.count - 1

    @property
    def odometer_length(self) -> float:
        return self.payout / 2

    def tip(self) -> np.ndarray:
        k = self.last
        return self.pos[k] + (self.length - k * self.ds) * self.frames[k][:, 0]

    def tip_heading(self) -> np.ndarray:
        return self.frames[self.last][:, 0].copy()

    def centerline(self) -> np.ndarray:
        """(M, 3) body centreline from the base to the tip."""
        points = self.pos[: self.count]
        if self.length - self.last * self.ds > 1e-6:
            points = np.vstack([points, self.tip()])
        return points.copy()

    def point_at(self, s: float) -> tuple[np.ndarray, np.ndarray]:
        """Centreline point and segment frame at material position s (clamped to the deployed body)."""
        s = float(np.clip(s, 0.0, self.length))
        k = min(int(s / self.ds), self.last)
        return self.pos[k] + (s - k * self.ds) * self.frames[k][:, 0], self.frames[k]

    def total_turning(self) -> float:
        t = self.frames[: self.count, :, 0]
        if len(t) < 2:
            return 0.0
        return float(np.sum(np.arccos(np.clip(np.einsum("ni,ni->n", t[:-1], t[1:]), -1.0, 1.0))))

    def tip_speed_limit(self) -> float:
        c = self.config
        pressure = np.clip((self.pressure_kpa - c.min_pressure_kpa) / (c.nominal_pressure_kpa - c.min_pressure_kpa), 0.0, 1.5)
        drag = np.exp(-c.curvature_drag * self.total_turning()) / (1.0 + c.length_drag * self.length)
        return float(c.max_tip_speed * self.params.tip_speed_factor * pressure * drag)

    def revealed_joints(self) -> np.ndarray:
        return self.model.revealed_joints(self.length)

    def encoder_ticks(self) -> np.ndarray:
        ticks = self.model.calibration.encoder_ticks(self.q)
        noise = self.rng.normal(0.0, self.params.encoder_noise_ticks, ticks.shape) if self.params.encoder_noise_ticks else 0
        return np.rint(ticks + noise).astype(np.int32)

    # ----------------------------------------------------------------- commands
    def command_position(self, base_length: float, joint_angles: np.ndarray) -> None:
        self.spool_mode = "position"
        self.length_target = float(np.clip(base_length, 0.0, self.model.body_length))
        self.joint_mode = "position"
        self.joint_targets = np.clip(np.asarray(joint_angles, float), -self.model.joint_limits, self.model.joint_limits)

    def command_rates(self, growth_velocity: float, joint_rates: np.ndarray) -> None:
        self.spool_mode = "rate"
        self.growth_rate_command = float(growth_velocity)
        self.joint_mode = "rate"
        self.joint_rate_commands = np.asarray(joint_rates, float).copy()

    def hold(self) -> None:
        """Stop growth and hold every joint where it is."""
        self.command_position(self.odometer_length, self.q.copy())

    # ----------------------------------------------------------------- integration
    def step(self, dt: float) -> None:
        self._step_spool(dt)
        self._step_joints(dt)
        self._step_growth(dt)
        self._step_droop(dt)
        if any(obj.settle(dt) for obj in self.objects):
            self._object_set = ShapeSet([o.shape() for o in self.objects])
        self.stall_time = self.stall_time + dt if self.stalled else 0.0
        self.t += dt

    def _step_spool(self, dt: float) -> None:
        c = self.config
        if self.spool_mode == "position":
            wanted = c.spool_gain * (2 * self.length_target - self.payout)
        else:
            wanted = 2 * self.growth_rate_command
        wanted = float(np.clip(wanted, -c.spool_max_payout_speed, c.spool_max_payout_speed))
        self.payout_speed += (wanted - self.payout_speed) * min(1.0, dt / max(c.spool_lag, dt))
        self.payout = float(np.clip(self.payout + self.payout_speed * dt, 0.0, 2 * self.model.body_length))

    def _step_joints(self, dt: float) -> None:
        c, p = self.config, self.params
        limits = self.model.joint_limits
        if self.joint_mode == "position":
            measured = self.model.calibration.joint_angles(self.encoder_ticks())
            error = self.joint_targets - measured
            wanted = np.where(np.abs(error) > c.joint_deadband, c.joint_gain * error, 0.0)
        else:
            wanted = self.joint_rate_commands
        wanted = np.clip(wanted, -p.max_joint_speed, p.max_joint_speed)
        self.motor_speed += (wanted - self.motor_speed) * np.minimum(1.0, dt / p.lag)
        self.motor = np.clip(self.motor + self.motor_speed * dt, -limits - p.backlash, limits + p.backlash)
        # Backlash: the joint only moves when the motor has taken up the play on one side.
        driven = np.clip(np.clip(self.q, self.motor - p.backlash, self.motor + p.backlash), -limits, limits)
        for j in np.nonzero(np.abs(driven - self.q) > 1e-9)[0]:
            delta = driven[j] - self.q[j]
            if self.t < self._blocked_until[j] and np.sign(delta) == self._blocked_sign[j]:
                continue  # pressed against something a moment ago: try again shortly, not every step
            applied = self._bend_joint(j, delta)
            self.q[j] += applied
            if applied == 0.0:
                self._blocked_until[j], self._blocked_sign[j] = self.t + _BLOCKED_RETRY, np.sign(delta)
        # A blocked joint's motor winds up only so far before it stalls against the load.
        reach = p.backlash + c.joint_wind_up
        self.motor = np.clip(self.motor, self.q - reach, self.q + reach)

    def _bend_joint(self, j: int, delta: float) -> float:
        """Bend joint j by up to `delta`; returns what the scene allowed."""
        k = self.joint_node[j]
        if k > self.last or self.length < self.model.joints[j].s:
            return delta  # still inside the tube: nothing distal to swing
        frame = self.frames[k]
        axis = frame[:, 2] if self.joint_is_yaw[j] else -frame[:, 1]  # + yaw turns left, + pitch lifts
        return self._rotate_distal_limited(k, axis, delta)

    def _rotate_distal_limited(self, k: int, axis: np.ndarray, angle: float) -> float:
        for fraction in (1.0, 0.5, 0.25):
            if self._try_rotate_distal(k, axis_angle_matrix(axis, angle * fraction)):
                return angle * fraction
        return 0.0

    def _try_rotate_distal(self, k: int, rotation: np.ndarray) -> bool:
        """Rotate everything distal to node k about it, unless that pushes the body into the scene.
        A node that the rotation presses a little into a surface rides out over it instead when it
        rests on that surface or moves mostly along it (sliding past an edge); one driven into a
        surface is blocked, and so is the whole rotation."""
        pivot = self.pos[k]
        moved = slice(k + 1, self.count)
        along = self.length - self.last * self.ds
        new_pos = pivot + (self.pos[moved] - pivot) @ rotation.T
        new_frames = _upright(rotation @ self.frames[k : self.count])
        new_tip = (new_pos[-1] if new_pos.size else pivot) + along * new_frames[-1][:, 0]
        points = np.vstack([new_pos, new_tip])
        distance, normal, _ = self.static.distance(points, _QUERY_CUTOFF)
        clearance = distance - self.radius
        old = np.append(self.clearance[moved], self._tip_clearance())
        # Nothing may sink deeper than the slop, nor deeper than it already was.
        sinking = clearance < np.minimum(old, -_PENETRATION_TOLERANCE)
        if np.any(sinking):
            motion = points - np.vstack([self.pos[moved], self.tip()])
            into = -np.einsum("ij,ij->i", motion, normal)
            sliding = into <= _SLIDE_RATIO * np.linalg.norm(motion, axis=1)
            rides = sinking & ((normal[:, 2] > _SUPPORT_NORMAL_Z) | sliding) & (clearance > -_MAX_RIDE_UP)
            if np.any(sinking & ~rides):
                return False
            points[rides] -= clearance[rides, None] * normal[rides]
            clearance[rides] = 0.0
            chain = np.vstack([pivot, points])
            new_frames = _upright(_align_frames(new_frames, np.diff(chain, axis=0)))
            new_pos = points[:-1]
        self.pos[moved] = new_pos
        self.frames[k : self.count] = new_frames
        self.clearance[moved] = clearance[:-1]
        self.normal[moved] = normal[:-1]
        self._push_objects(points)
        return True

    def _tip_clearance(self) -> float:
        distance, _, _ = self.static.distance(self.tip()[None], _QUERY_CUTOFF)
        return float(distance[0] - self.radius)

    def _step_growth(self, dt: float) -> None:
        c = self.config
        feed = self.payout / 2 - self.slack - self.length  # released length not yet everted
        if feed > 0 and self.buckle_debt > 0:  # a buckled base swallows the next payout first
            taken = min(feed, self.buckle_debt)
            self.slack += taken
            self.buckle_debt -= taken
            feed -= taken
        if feed < -1e-6:
            self._set_length(max(0.0, self.length - min(-feed, c.retract_speed * dt)))
            self.stalled = False
            return
        wanted = min(feed, self.tip_speed_limit() * dt, self.model.body_length - self.length)
        if wanted > 1e-7:
            # Stalled: pushed and got nowhere; it stays stalled (even while a buckle has just taken
            # up the waiting material) until the tip moves again.
            self.stalled = not self._advance_tip(wanted)
        waiting = self.payout / 2 - self.slack - self.length
        if waiting > c.buckle_threshold:
            # The base buckles: the waiting material folds up there for good, and the fold goes on
            # to swallow a random share of what the spool pays out next.
            self.slack += waiting
            self.buckle_debt += float(self.rng.uniform(0.0, self.params.buckle_extra))
            self.buckles += 1

    def _advance_tip(self, advance: float) -> bool:
        """Grow by `advance`; slide along the surfaces met obliquely (along their crease when two meet).
        False when the tip is blocked: a surface met head-on, or a corner with nowhere to slide."""
        k = self.last
        reach = self.length - k * self.ds + advance
        heading = self.frames[k][:, 0]
        direction = heading
        normals: list[np.ndarray] = []
        for _ in range(3):
            candidate = self.pos[k] + reach * direction
            distance, normal, _ = self.static.distance(candidate[None], _QUERY_CUTOFF)
            if distance[0] - self.radius >= -_PENETRATION_TOLERANCE:
                break
            n = normal[0]
            if -direction @ n > self.config.stall_cos:
                return False
            normals.append(n)
            if len(normals) == 1:
                slid = direction - (direction @ n) * n
            else:
                crease = np.cross(normals[0], normals[1])
                if np.linalg.norm(crease) < 1e-6:
                    return False
                slid = crease * np.sign(crease @ heading)
            norm = np.linalg.norm(slid)
            if norm < 1e-6 or slid @ heading <= 0:
                return False
            direction = slid / norm
        else:
            return False
        if normals:
            self._turn_segment(k, heading, direction)
        self._push_objects(candidate[None])
        self._lay_down_to(self.length + advance)
        return True

    def _turn_segment(self, k: int, old: np.ndarray, new: np.ndarray) -> None:
        """Turn the last segment (tip only: node k stays) so its tangent goes from old to new."""
        axis = np.cross(old, new)
        sin = np.linalg.norm(axis)
        if sin < 1e-12:
            return
        angle = np.arctan2(sin, float(old @ new))
        self.frames[k] = _upright((axis_angle_matrix(axis / sin, angle) @ self.frames[k])[None])[0]

    def _lay_down_to(self, length: float) -> None:
        """Extend the deployed length, laying down a node each node spacing along the heading."""
        new_nodes = []
        while self.count < self.max_nodes and self.count * self.ds <= length + 1e-9:
            k = self.count
            self.pos[k] = self.pos[k - 1] + self.ds * self.frames[k - 1][:, 0]
            self.frames[k] = self.frames[k - 1]
            joint = np.nonzero(self.joint_node == k)[0]
            if joint.size:  # material of a bent joint comes out bent
                j = int(joint[0])
                axis = self.frames[k][:, 2] if self.joint_is_yaw[j] else -self.frames[k][:, 1]
                self.frames[k] = _upright((axis_angle_matrix(axis, self.q[j]) @ self.frames[k])[None])[0]
            self.droop[k] = 0.0
            self.count += 1
            new_nodes.append(k)
        self.length = min(length, self.model.body_length)
        if new_nodes:
            self._update_clearance(np.array(new_nodes))

    def _set_length(self, length: float) -> None:
        """Retract: material inverts back into the tube from the tip."""
        self.length = length
        self.count = max(1, int(np.floor(length / self.ds + 1e-9)) + 1)

    def _update_clearance(self, nodes: np.ndarray) -> None:
        distance, normal, _ = self.static.distance(self.pos[nodes], _QUERY_CUTOFF)
        self.clearance[nodes] = distance - self.radius
        self.normal[nodes] = normal

    # ----------------------------------------------------------------- support and droop
    def _supported_nodes(self) -> np.ndarray:
        n = self.count
        supported = (self.clearance[:n] < self.config.support_gap) & (self.normal[:n, 2] > _SUPPORT_NORMAL_Z)
        supported[0] = True  # the base holds the body
        return supported

    def _last_supported_node(self) -> int:
        return int(np.nonzero(self._supported_nodes())[0][-1])

    def _tip_supported(self) -> bool:
        distance, normal, _ = self.static.distance(self.tip()[None], _QUERY_CUTOFF)
        return bool(distance[0] - self.radius < self.config.support_gap and normal[0, 2] > _SUPPORT_NORMAL_Z)

    def cantilever(self) -> tuple[int, float]:
        """The unsupported span ending at the tip: (root node, weight moment about the root in m^2
        of body length times lever). (last node, 0) when the tip rests on something."""
        if self._tip_supported():
            return self.last, 0.0
        root = self._last_supported_node()
        points = np.vstack([self.pos[root + 1 : self.count], self.tip()])
        weights = np.full(len(points), self.ds)
        weights[-1] = self.length - self.last * self.ds
        levers = np.linalg.norm((points - self.pos[root])[:, :2], axis=1)
        return root, float(weights @ levers)

    def _step_droop(self, dt: float) -> None:
        c = self.config
        root, moment = self.cantilever()
        # Fabric folds under little weight; a span that a pitch joint lifts hangs from its motor
        # (also while the first nodes past the joint still graze the ground it is lifting them off).
        after_joint = root - self.joint_node
        lifting = (after_joint >= 0) & (after_joint * self.ds <= _JOINT_CARRY) & ~self.joint_is_yaw & (self.q > _LIFTING_ANGLE)
        limit = c.joint_moment if np.any(lifting) else c.fabric_moment
        limit *= max(self.pressure_kpa, 1e-3) / c.nominal_pressure_kpa
        if moment <= limit * (0.5 if root == self.collapsing_root else 1.0):
            self.collapsing_root = -1
            return
        # Collapse: the span kinks down at its root (and keeps going once kinked) until it hangs
        # or lands on something.
        span = self.tip() - self.pos[root]
        horizontal = np.array([span[0], span[1], 0.0])
        norm = np.linalg.norm(horizontal)
        first = self.frames[root][:, 0]
        if norm < 1e-6 or np.arcsin(np.clip(-first[2], -1, 1)) > _HANGING_LIMIT:
            return
        applied = self._rotate_distal_limited(root, np.cross([0.0, 0.0, 1.0], horizontal / norm), c.collapse_speed * dt)
        self.droop[root] += applied
        self.collapsing_root = root if applied > 0 else -1

    # ----------------------------------------------------------------- free objects
    def _push_objects(self, points: np.ndarray) -> None:
        if not self.objects:
            return
        pushed = False
        low, high = points.min(axis=0) - self.radius, points.max(axis=0) + self.radius
        for i, obj in enumerate(self.objects):
            shape = self._object_set.shapes[i]
            reach = float(np.linalg.norm(shape.size))
            if np.any(shape.center + reach < low) or np.any(shape.center - reach > high):
                continue  # nowhere near the moved part of the body
            distance = self._object_set.distance_to(points, i)
            inside = distance < self.radius
            if not np.any(inside):
                continue
            deepest = int(np.argmin(distance))
            # Push along the shape's normal at the deepest point, away from the body.
            _, normal, _ = ShapeSet([shape]).distance(points[deepest][None])
            depth = self.radius - distance[deepest]
            obj.push(points[deepest], -normal[0] * depth)
            pushed = True
        if pushed:
            self._object_set = ShapeSet([o.shape() for o in self.objects])


def _align_frames(frames: np.ndarray, segments: np.ndarray) -> np.ndarray:
    """Turn each frame by the smallest rotation that takes its tangent onto its segment's direction
    (segments too short to have one keep their frame)."""
    lengths = np.linalg.norm(segments, axis=1)
    out = frames.copy()
    for i in np.nonzero(lengths > 1e-6)[0]:
        old = frames[i][:, 0]
        new = segments[i] / lengths[i]
        axis = np.cross(old, new)
        sin = np.linalg.norm(axis)
        if sin > 1e-9:
            out[i] = axis_angle_matrix(axis / sin, np.arctan2(sin, old @ new)) @ frames[i]
    return out


def _upright(frames: np.ndarray) -> np.ndarray:
    """Frames without roll: "left" horizontal, "up" in the vertical plane of the tangent. The body
    lies on its underside, so joints keep yawing about the most vertical axis they can and pitching
    about a horizontal one. A tangent (nearly) straight up or down keeps its frame."""
    tx, ty, tz = frames[:, 0, 0], frames[:, 1, 0], frames[:, 2, 0]
    norm = np.hypot(tx, ty)  # left = z x tangent = (-ty, tx, 0)
    ok = norm > 1e-3
    out = frames.copy()
    lx, ly = -ty[ok] / norm[ok], tx[ok] / norm[ok]
    out[ok, 0, 1], out[ok, 1, 1], out[ok, 2, 1] = lx, ly, 0.0
    # up = tangent x left
    out[ok, 0, 2] = -tz[ok] * ly
    out[ok, 1, 2] = tz[ok] * lx
    out[ok, 2, 2] = tx[ok] * ly - ty[ok] * lx
    return out
