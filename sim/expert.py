"""The privileged scripted expert: solves a scene the way a teleoperator would, from the true state of
the world (body, tip, joints, objects) and the plan the scene file gives under `expert:`.

A plan is a list of steps, carried out in order:
- `grow_until: {tip_in: REGION | length: L | length_grown: D | done: true}`: grow at a pace the tip
  can take (never faster, so the base does not buckle), steering nothing;
- `aim: {joint: J, at: POINT}`: stop growing, turn yaw joint J so that the tip's straight-on path passes
  through POINT (computed from where the body actually is), wait until the joint has settled, and
  correct once more if backlash or a blocked body left it off; `aim: {joint: J, heading_deg: H}`
  does the same for a direction of the tip in the horizontal plane (degrees from +x towards +y);
  with `grow: G` (0 < G <= 1) it does not stop: it grows on at G of the cruise feed and aims again from
  where the body is at every step, until the tip's path passes through the point (a turn made while
  growing, as an operator steers a vine), or until the joint has settled at its limit short of that;
- `bend: {joint: J, angle_deg: A}`: stop growing and move joint J to A (a pitch lift, say); a joint
  the scene blocks is left where it stopped;
- `track: {role: R}`: grow until the task ends, and steer only on what the cameras show: while an
  object of role R is in view of a revealed camera (`panovine.sim.visibility`), turn the most distal
  yaw joint that is out of the tube a little towards it every step, growing slower while the turn
  still to go is large; with nothing in view, hold the joints and grow on. It is a function of the
  views and the body alone (no memory of where the object was), so a policy that sees the same can
  learn it.
Aims and bends turn the joint at most `rate_deg` per second (default `TURN_RATE_DEG`, like an
operator's stick), not in one jump, so that a turn spans many control steps.
POINT and REGION may carry `varies_with` / `offset` like scene items, so they follow the episode's
layout (a privileged expert knows where the obstacle is). A joint that is not out of the tube yet is
first grown out. Output: one `PositionAction` per call, meant for 15 Hz.

Taking over mid-episode (`resume=True`, from the state a policy left): the expert first runs the same
episode from its start on a replica (no rendering, a few seconds for the course) and notes the body
length at which each of its steps began. It then resumes with the `grow_until` that was under way at the
body's present length (a little slack: a policy stops for a turn a few cm earlier or later), preceded by
the aims and bends that led into it, carried out again from the actual state: a turn the policy made
short is corrected, one it made right costs a moment. Aims at points already behind the tip are skipped
(nothing behind can be aimed at). Body length, not where the tip is: turning a joint swings the whole
body beyond it, so the tip leaves the region it stopped in.
A body that has left the expert's way often cannot go on from its length: a turn made too early, too far
or the wrong way has put everything beyond it somewhere the rest of the plan does not fit (into the gap,
along a wall, past the post on its wrong side). So the replica also keeps its body as it was each time
it first reached a new length, and each point of the body, from the base out, is compared with the same
material point of those replica bodies (from the one that had just grown it to the one as long as the
body now: a turn made a little earlier or later swings it at another moment, not elsewhere). The ways
back retract (the tip inverts back along the body's own path) to the last point within `_ON_WAY` before
the first point more than `_OFF_WAY` from all of them (where the body went astray), or more than
`_ON_WAY` (where it began to deviate at all), turn the joints to the replica's angles at that length and
resume the plan there: what an operator does with a vine that went astray, since everting material
cannot be steered back from its end. Position alone does not say whether a body can go on, though: a
turn a few degrees short moves a long body's far end more than `_OFF_WAY` and the plan's next aims still
correct it, while retracting metres would not fit into the time left. So the expert tries its ways on
on copies of the episode as it is (`SimRobot.replica(present=True)`, unrendered, a few seconds each), not
retracting first, then the shorter way back, and takes the first that finishes; if none does, the way
back from where the body went astray.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from panovine.robot import CONTROL_HZ, PositionAction
from panovine.config_file import ConfigError, Document, Fields
from panovine.sim.scenes import Placement, Region, SceneInstance
from panovine.sim.visibility import in_view, object_sample_points

CRUISE = 0.85  # fraction of the tip's speed limit that the expert feeds
_SETTLE_SPEED = np.deg2rad(1.0)  # rad/s: a joint slower than this has settled
_AIM_TOLERANCE = np.deg2rad(1.5)
_STEP_TIMEOUT = 5.0  # s a steering step may take before the expert moves on (a blocked joint)
_CORRECTIONS = 2
_STALL_PATIENCE = 0.5  # s of stalled tip before the expert backs off
_BACK_OFF = 0.12  # m it retracts before steering again
_RECOVERIES = 3
TURN_RATE_DEG = 10.0  # deg/s an aim or bend turns its joint: an operator's stick, not a jump
_TRACK_RATE_DEG = 8.0
_TRACK_SLOW_ABOVE_DEG = 5.0  # a track grows slower while more than this is still to turn
_TRACK_SLOW = 0.3  # share of the cruise feed while turning
_OUT_OF_TUBE = 0.05  # m a joint must be out before a track turns it
_CLEAR_OF_TUBE = 0.03  # m a joint must be out before an aim or bend turns it
# A track steers on an object only when a view shows a good part of it (this many of its 11 sample
# points, about a third): a sliver at the edge of one view is nothing an operator, or a policy, acts on.
_TRACK_MIN_POINTS = 3
_RESUME_SLACK = 0.05  # m: a takeover at a length this short of a step's counts as having reached it
_OFF_WAY = 0.2  # m a body point may lie from the expert's own body at that length before the body counts as astray
_ON_WAY = 0.08  # m: a body point this close to the expert's still lies on its way (where a retraction stops)
_REWAY_MIN = 0.1  # m: a shorter retraction than this is not worth it (the plan's aims correct that much)
_RETRACTED_WITHIN = 0.01  # m: a retraction this close to its length is done (the spool closes in on its target)
# m: a retraction's spool target leads the body back by this much (as an operator retracts with the stick),
# enough for the tip's full retraction speed. One target metres below the odometer, held for the whole way
# back, stretched a policy's action normaliser over the way back: trained on such corrections, the growth
# commands shrank into the denoiser's noise and the policy stood still (policy/README, "Way backs").
_RETRACT_LEAD = 0.05


@dataclass(frozen=True)
class GrowUntil:
    """Grow until one condition holds; with none, until the task ends."""

    region: Region | None = None
    length: float | None = None
    length_grown: float | None = None


@dataclass(frozen=True)
class Aim:
    joint: int
    at: np.ndarray | None = None  # a point the tip's path must pass through
    heading: np.ndarray | None = None  # or a horizontal direction for the tip
    rate: float = np.deg2rad(TURN_RATE_DEG)  # rad/s
    grow: float = 0.0  # share of the cruise feed while turning; 0: stop for the turn


@dataclass(frozen=True)
class Bend:
    joint: int
    angle: float
    rate: float = np.deg2rad(TURN_RATE_DEG)


@dataclass(frozen=True)
class Track:
    """Grow to the end, turning towards objects of `role` while a camera sees one."""

    role: str
    rate: float = np.deg2rad(_TRACK_RATE_DEG)  # rad/s


@dataclass(frozen=True)
class Retract:
    """Not in plans: the expert's own back-off when the tip stalls, or its way back to where a body that
    went astray still lay on the expert's way (then `joints`: the angles to turn every joint to when
    it is done)."""

    length: float
    joints: np.ndarray | None = None


Step = GrowUntil | Aim | Bend | Track


def read_plan(scene: SceneInstance, joint_axes: tuple[str, ...]) -> list[Step]:
    """The scene's `expert:` plan as steps in this episode's coordinates; errors name the key."""
    spec = scene.spec
    top = Document({"expert": spec.expert}, f"{spec.name} scene").fields()
    plan = top.sub("expert")
    steps: list[Step] = []

    def placed(fields: Fields, key: str) -> np.ndarray:
        point = fields.vector(key, 3)
        return scene.transform.point(point, Placement.read(fields, spec.choices, spec.offsets))

    def joint(fields: Fields, axis: str | None) -> int:
        j = int(fields.number("joint", minimum=0, maximum=len(joint_axes) - 1))
        if axis is not None and joint_axes[j] != axis:
            raise fields.error("joint", f"joint {j} is a {joint_axes[j]} joint; aim needs a {axis} joint")
        return j

    def rate(fields: Fields, default: float) -> float:
        return float(np.deg2rad(fields.number("rate_deg", default, minimum=0.1)))

    roles = {o.role for o in spec.objects}
    for fields in plan.sub_items("steps"):
        kinds = [k for k in ("grow_until", "aim", "bend", "track") if fields.has(k)]
        if len(kinds) != 1:
            raise fields.error(None, "each step needs exactly one of grow_until, aim, bend, track")
        step = fields.sub(kinds[0])
        if kinds[0] == "grow_until":
            if step.has("tip_in"):
                r = step.sub("tip_in")
                steps.append(GrowUntil(region=Region(placed(r, "center"), r.vector("half", 3))))
                r.finish()
            elif step.has("length"):
                steps.append(GrowUntil(length=step.number("length", minimum=0)))
            elif step.has("length_grown"):
                steps.append(GrowUntil(length_grown=step.number("length_grown", minimum=0)))
            elif step.raw("done", False) is True:
                steps.append(GrowUntil())
            else:
                raise step.error(None, "give one of tip_in, length, length_grown, done: true")
        elif kinds[0] == "aim":
            j = joint(step, "yaw")
            if step.has("at") == step.has("heading_deg"):
                raise step.error(None, "give exactly one of at, heading_deg")
            turn_rate = rate(step, TURN_RATE_DEG)
            grow = float(step.number("grow", 0.0, minimum=0.0, maximum=1.0))
            if step.has("at"):
                steps.append(Aim(joint=j, at=placed(step, "at"), rate=turn_rate, grow=grow))
            else:
                angle = np.deg2rad(step.number("heading_deg"))
                direction = np.array([np.cos(angle), np.sin(angle), 0.0])
                placement = Placement.read(step, spec.choices, spec.offsets)
                steps.append(Aim(joint=j, heading=scene.transform.direction(direction, placement), rate=turn_rate, grow=grow))
        elif kinds[0] == "bend":
            angle = float(np.deg2rad(step.number("angle_deg")))
            steps.append(Bend(joint=joint(step, None), angle=angle, rate=rate(step, TURN_RATE_DEG)))
        else:
            role = step.text("role")
            if role not in roles:
                raise step.error("role", f"no object has role {role!r}")
            steps.append(Track(role=role, rate=rate(step, _TRACK_RATE_DEG)))
        step.finish()
        fields.finish()
    plan.finish()
    if not steps:
        raise ConfigError(f"{spec.name} scene: expert.steps is empty")
    return steps


class ScriptedExpert:
    """Call `act()` once per control step (after `robot.observe()` if you record); it returns the
    PositionAction to send. Uses `robot.physics` and `robot.scene` (privileged).

    Reacting like an operator: when the tip stalls against something while growing, it stops feeding
    (no buckling), backs the tip off a little and repeats the last steering step, now from the state
    the body is really in; it gives up on that after `_RECOVERIES` tries."""

    def __init__(self, robot, resume: bool = False):
        self.robot = robot
        self.physics = robot.physics
        self.plan = read_plan(robot.scene, tuple(j.axis for j in robot.model.joints))
        self.agenda: list[Step | Retract] = list(self.plan)
        self.index = 0
        self.begin_lengths: dict[int, float] = {}  # plan step -> body length when it began
        self.targets = self.physics.q.copy()  # hold the joints as the episode found them
        self.recoveries = 0
        self._aspect = robot.image_size[0] / robot.image_size[1]  # what the views frame
        self._step_started: float | None = None
        self._step_length = 0.0
        self._retract_to = 0.0  # spool target of a retraction under way
        self._corrections = 0
        self._stalled_since: float | None = None
        self._goal = 0.0  # where the current aim or bend turns its joint to
        self._last_call: float | None = None
        self._dt = 1.0 / CONTROL_HZ  # s since the previous call
        self.ways_tried: list[tuple[float | None, bool]] = []  # a takeover's trials: (length retracted to, finished)
        self.astray_back_to: float | None = None  # a takeover: where the body left the expert's way, if it did
        if resume and any(isinstance(step, GrowUntil) for step in self.plan):  # else it starts at the start anyway
            with robot.replica() as replica:
                own = _own_run(replica)
            self._take_over(own, self._choose_way_on(own))

    @property
    def step(self) -> Step | Retract | None:
        return self.agenda[self.index] if self.index < len(self.agenda) else None

    def act(self) -> PositionAction:
        physics = self.physics
        if self._last_call is not None:
            self._dt = min(max(physics.t - self._last_call, 0.0), 0.2)
        self._last_call = physics.t
        length = physics.odometer_length  # hold the spool unless a step grows or retracts
        while (step := self.step) is not None:
            if self._step_started is None:
                self._begin(step)
            if isinstance(step, Retract):
                allowed = _STEP_TIMEOUT + step.length / physics.config.retract_speed
                if self._step_length - physics.length >= step.length - _RETRACTED_WITHIN or physics.t - self._step_started > allowed:
                    if step.joints is not None:
                        self._rejoin(step.joints)
                    self._next()
                    continue
                length = max(self._retract_to, physics.length + physics.slack - _RETRACT_LEAD)
                break
            if isinstance(step, GrowUntil):
                if self._grown_enough(step):
                    self._next()
                    continue
                if self._stalled_too_long() and self._recover():
                    continue
                length = self._feed()
                break
            if isinstance(step, Track):
                length = self._track(step)
                break
            if physics.length < physics.model.joints[step.joint].s + _CLEAR_OF_TUBE:
                length = self._feed()  # grow the joint out of the tube first
                break
            if self._steer(step):
                self._next()
                continue
            if isinstance(step, Aim) and step.grow:
                length = physics.odometer_length + step.grow * (self._feed() - physics.odometer_length)
            break
        return PositionAction(base_length=length, joint_angles=self.targets.astype(np.float32))

    def _take_over(self, own: "_OwnRun", retract_to: float | None) -> None:
        """Start a takeover: retract to the body length `retract_to` (None: not at all), then the plan from there."""
        physics = self.physics
        if retract_to is None:
            self.index = self._resume_index(own.begin_lengths, physics.length, physics.tip(), physics.tip_heading())
            return
        tip, frame = physics.point_at(retract_to)
        self.index = self._resume_index(own.begin_lengths, retract_to, tip, frame[:, 0])
        self.agenda.insert(self.index, Retract(physics.length - retract_to, joints=own.joints_at(retract_to)))

    def _choose_way_on(self, own: "_OwnRun") -> float | None:
        """How far a takeover retracts first. The ways on (see `_ways_on`) are tried in turn on a copy of the
        episode as it is now, the shortest way back first, and the first that finishes is taken: a body off the
        expert's way by its far end (a turn a few degrees off, far behind) often still finishes from where it
        is, and retracting metres for it would not fit into the time left. If none finishes, the way back from
        where the body went astray (`_OFF_WAY`), else none."""
        ways, self.astray_back_to = self._ways_on(own)
        if ways == [None]:
            return None
        for way in ways:
            with self.robot.replica(present=True) as twin:
                trial = ScriptedExpert(twin)
                trial._take_over(own, way)
                finished = _drive_to_end(twin, trial, observe=True).success
            self.ways_tried.append((way, finished))
            if finished:
                return way
        return self.astray_back_to

    def _ways_on(self, own: "_OwnRun") -> tuple[list[float | None], float | None]:
        """The body lengths a takeover may retract to, shortest way back first (None: not retracting),
        and among them the one back to where the body went astray (more than `_OFF_WAY` from the expert's
        own body; None if it did not). Each point of the body is compared with the same material point of
        the own run's body at every length from that point's to the present one: later turns swing it,
        an early or late turn swings it at another moment, and neither makes it astray. The ways back
        lead to the last point within `_ON_WAY` before the first point farther than `_OFF_WAY`, or than
        `_ON_WAY` (the whole deviation undone)."""
        physics = self.physics
        n = physics.count
        reached = max(1, int(np.searchsorted(own.lengths, physics.length, side="right")))
        off = np.linalg.norm(own.nodes[:reached, :n] - physics.pos[:n], axis=2)  # nan: not grown yet then
        nearest = np.min(np.where(np.isnan(off), np.inf, off), axis=0)
        back_to = []
        for tolerance in (_OFF_WAY, _ON_WAY):
            beyond = np.flatnonzero(nearest > tolerance)
            if not len(beyond):
                back_to.append(None)
                continue
            on_way = np.flatnonzero(nearest[: beyond[0]] <= _ON_WAY)
            length = max(float(on_way[-1] if len(on_way) else 0) * physics.ds, own.start_length)
            back_to.append(length if physics.length - length >= _REWAY_MIN else None)
        ways = [None] + sorted({way for way in back_to if way is not None}, reverse=True)
        return ways, back_to[0]

    def _resume_index(self, begin_lengths: dict[int, float], length: float, tip: np.ndarray, heading: np.ndarray) -> int:
        """The plan step to take over at, for a body of `length` whose tip is at `tip` (see the module's doc)."""
        under_way = [i for i, step in enumerate(self.plan)
                     if isinstance(step, GrowUntil) and begin_lengths.get(i, np.inf) <= length + _RESUME_SLACK]
        if not under_way:
            return 0
        start = under_way[-1]
        while start > 0 and isinstance(self.plan[start - 1], (Aim, Bend)):
            start -= 1
        while isinstance(aim := self.plan[start], Aim) and aim.at is not None and (aim.at - tip) @ heading < 0:
            start += 1
        return start

    def _begin(self, step: Step | Retract) -> None:
        plan_index = next((i for i, planned in enumerate(self.plan) if planned is step), None)  # None: a back-off
        if plan_index is not None:
            self.begin_lengths.setdefault(plan_index, self.physics.length)
        self._step_started = self.physics.t
        self._step_length = self.physics.length
        if isinstance(step, Retract):  # where the spool stops: the way back's end
            self._retract_to = max(self.physics.odometer_length - step.length, 0.0)
        self._corrections = 0
        self._stalled_since = None
        if isinstance(step, Bend):
            self._goal = self._clip(step.joint, step.angle)
        elif isinstance(step, Aim):
            self._goal = self._clip(step.joint, self.physics.q[step.joint] + self._aim_correction(step))

    def _rejoin(self, joints: np.ndarray) -> None:
        """After a way back: joints in the tube take their angles at once (nothing of the body moves), the
        others turn there as bends before the plan goes on."""
        physics = self.physics
        bends = []
        for j, spec in enumerate(physics.model.joints):
            if physics.length < spec.s + _CLEAR_OF_TUBE:
                self.targets[j] = joints[j]
            elif abs(joints[j] - physics.q[j]) > _AIM_TOLERANCE:
                bends.append(Bend(joint=j, angle=float(joints[j])))
        self.agenda[self.index + 1 : self.index + 1] = bends

    def _next(self) -> None:
        self.index += 1
        self._step_started = None

    def _grown_enough(self, step: GrowUntil) -> bool:
        physics = self.physics
        if step.region is not None:
            return step.region.contains(physics.tip())
        if step.length is not None:
            return physics.length >= step.length
        if step.length_grown is not None:
            return physics.length - self._step_length >= step.length_grown
        return False  # until the task ends

    def _stalled_too_long(self) -> bool:
        if not self.physics.stalled:
            self._stalled_since = None
            return False
        if self._stalled_since is None:
            self._stalled_since = self.physics.t
        return self.physics.t - self._stalled_since >= _STALL_PATIENCE

    def _recover(self) -> bool:
        """Back off and steer again with the last aim before this step; False when there is none
        or the tries are used up."""
        aims = [s for s in self.agenda[: self.index] if isinstance(s, Aim)]
        if not aims or self.recoveries >= _RECOVERIES:
            return False
        self.recoveries += 1
        self.agenda[self.index : self.index] = [Retract(_BACK_OFF), aims[-1]]
        self._step_started = None
        return True

    def _steer(self, step: Aim | Bend) -> bool:
        """Drive the step's joint; True once it is done."""
        physics = self.physics
        j = step.joint
        if isinstance(step, Aim) and step.grow:
            return self._steer_growing(step)
        if self.targets[j] != self._goal:
            self.targets[j] = _toward(self.targets[j], self._goal, step.rate * self._dt)
            self._step_started = physics.t  # settling and its timeout count from the end of the turn
            return False
        settled = self._still(j) and physics.t - self._step_started > 0.3
        timed_out = physics.t - self._step_started > _STEP_TIMEOUT
        if not (settled or timed_out):
            return False
        if isinstance(step, Bend) or timed_out:
            return True
        # Settled: backlash, lag or a blocked body may have left the aim off; correct it.
        error = self._aim_correction(step)
        if abs(error) <= _AIM_TOLERANCE or self._corrections >= _CORRECTIONS:
            return True
        self._corrections += 1
        self._goal = self._clip(j, self.targets[j] + error)
        self._step_started = physics.t
        return False

    def _steer_growing(self, step: Aim) -> bool:
        """An aim made while growing: the joint's goal is aimed again at every step, from where the body
        is now; done once the tip's path passes through the point, once the joint has settled at its limit
        short of that (it can turn no further), or after the time a whole turn takes (a joint the scene
        blocks). Without the limit's end, a turn pinned there grew on at the aim's slow feed until that
        timeout, 10 s more in 17 of 40 course demonstrations, and those reached the next turn
        with another body (policy/README, "An aim pinned at its joint's limit")."""
        physics = self.physics
        j = step.joint
        error = self._aim_correction(step)
        self._goal = self._clip(j, physics.q[j] + error)
        self.targets[j] = _toward(self.targets[j], self._goal, step.rate * self._dt)
        limit = physics.model.joints[j].limit
        pinned = abs(self.targets[j]) >= limit and np.sign(self.targets[j]) == np.sign(error) and self._still(j)
        allowed = _STEP_TIMEOUT + limit * 2 / step.rate
        return abs(error) <= _AIM_TOLERANCE or pinned or physics.t - self._step_started > allowed

    def _still(self, j: int) -> bool:
        """Whether joint `j` has settled (turns slower than `_SETTLE_SPEED`)."""
        return abs(self.physics.motor_speed[j]) < _SETTLE_SPEED

    def _track(self, step: Track) -> float:
        """One step of a `track`: the spool target, after turning towards what is in view."""
        physics = self.physics
        feed = self._feed()
        in_sight = [
            o for o in physics.objects
            if o.role == step.role and not o.knocked_over
            and in_view(physics, physics.model, object_sample_points(o), self._aspect, min_points=_TRACK_MIN_POINTS).any()
        ]
        joints = physics.model.joints
        out = [j for j, spec in enumerate(joints) if spec.axis == "yaw" and physics.length >= spec.s + _OUT_OF_TUBE]
        if not in_sight or not out:
            return feed
        tip = physics.tip()
        goal_point = min((o.shape().center for o in in_sight), key=lambda c: float(np.linalg.norm(c - tip)))
        for j in reversed(out):  # the most distal joint that can make the whole turn, else the first
            goal = physics.q[j] + self._aim_correction(Aim(joint=j, at=goal_point))
            if abs(goal) <= joints[j].limit or j == out[0]:
                break
        goal = self._clip(j, goal)
        self.targets[j] = _toward(self.targets[j], goal, step.rate * self._dt)
        if abs(goal - physics.q[j]) > np.deg2rad(_TRACK_SLOW_ABOVE_DEG):
            return physics.odometer_length + _TRACK_SLOW * (feed - physics.odometer_length)
        return feed

    def _aim_correction(self, step: Aim) -> float:
        """How far to turn joint `step.joint` so that the tip's path passes through `step.at` (or
        points along `step.heading`): rotating the distal body by delta about the joint axis moves
        tip r and heading h to R r, R h; the line through them meets target T when R^-1 T lies on
        the line r + lambda h."""
        physics = self.physics
        k = physics.joint_node[step.joint]
        pivot, frame = physics.pos[k], physics.frames[k]
        axis = frame[:, 2]
        e1 = frame[:, 0] - (frame[:, 0] @ axis) * axis
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(axis, e1)

        def planar(v: np.ndarray) -> np.ndarray:
            return np.array([v @ e1, v @ e2])

        heading = planar(physics.tip_heading())
        heading /= max(np.linalg.norm(heading), 1e-9)
        beta = np.arctan2(heading[1], heading[0])
        if step.heading is not None:
            wanted = planar(step.heading)
            return _wrap(np.arctan2(wanted[1], wanted[0]) - beta)
        target = planar(step.at - pivot)
        tip = planar(physics.tip() - pivot)
        rho = np.linalg.norm(target)
        if rho < 1e-6:
            return 0.0
        offset = heading[0] * tip[1] - heading[1] * tip[0]  # signed distance of the tip's line from the pivot
        alpha = np.arctan2(target[1], target[0])
        return _wrap(alpha - beta - np.arcsin(np.clip(offset / rho, -1.0, 1.0)))

    def _clip(self, j: int, angle: float) -> float:
        limit = self.physics.model.joints[j].limit
        return float(np.clip(angle, -limit, limit))

    def _feed(self) -> float:
        """Spool target while growing: the odometer plus the lead that feeds material as fast as the
        tip can take it; nothing more while material is still waiting behind the tip."""
        physics = self.physics
        waiting = physics.payout / 2 - physics.slack - physics.length
        speed = CRUISE * physics.tip_speed_limit()
        return physics.odometer_length + max(0.0, speed / physics.config.spool_gain - max(waiting, 0.0))


@dataclass
class _OwnRun:
    """The expert's own run of an episode: the body length at which each plan step began, and its body
    (centreline nodes) and joint angles when it first reached each length."""

    begin_lengths: dict[int, float]
    lengths: np.ndarray  # (S,) increasing
    nodes: np.ndarray  # (S, max nodes, 3), nan beyond the body's end
    joints: np.ndarray  # (S, joints)

    @property
    def start_length(self) -> float:
        return float(self.lengths[0])

    def joints_at(self, length: float) -> np.ndarray:
        """The joint angles when the own run's body first was at least `length` long (its last if never)."""
        return self.joints[min(int(np.searchsorted(self.lengths, length)), len(self.lengths) - 1)]


def _own_run(robot) -> _OwnRun:
    """Run the expert on `robot` (a fresh episode) to its end, keeping what a takeover compares with."""
    expert = ScriptedExpert(robot)
    physics = robot.physics
    lengths, bodies, joints = [], [], []

    def keep() -> None:
        lengths.append(physics.length)
        body = np.full((physics.max_nodes, 3), np.nan)
        body[: physics.count] = physics.pos[: physics.count]
        bodies.append(body)
        joints.append(physics.q.copy())

    def keep_if_longer() -> None:
        if physics.length > lengths[-1] + physics.ds / 2:
            keep()

    keep()
    _drive_to_end(robot, expert, on_step=keep_if_longer)
    return _OwnRun(expert.begin_lengths, np.array(lengths), np.stack(bodies), np.stack(joints))


def _drive_to_end(robot, expert: ScriptedExpert, observe: bool = False, on_step=None):
    """`expert` drives `robot` (unrendered) until the task's verdict, which it returns. With `observe`, every
    step observes the robot as a recording does (observing draws sensor noise), so that a copy of an
    episode goes on exactly as the recorded episode will."""
    while not robot.task_status().done:
        if observe:
            robot.observe()
        robot.command(expert.act())
        robot.wait_until(robot.now() + 1.0 / CONTROL_HZ)
        if on_step is not None:
            on_step()
    return robot.task_status()


def _toward(value: float, goal: float, step: float) -> float:
    return float(value + np.clip(goal - value, -step, step))


def _wrap(angle: float) -> float:
    return float((angle + np.pi) % (2 * np.pi) - np.pi)
