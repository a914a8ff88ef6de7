"""Nudges: disturbances that a demonstration's executed commands carry while its recorded actions stay
the expert's own (DART, Laskey et al. 2017: "Disturbances for Augmenting Robot Trajectories").

A policy trained on clean demonstrations sees only the states the expert passes through; a few degrees
off, it is somewhere no demonstration went and drifts on (policy/README, "Fitting the demonstrations is
not the gap"). With nudges the expert's episode wanders a little from its own way, and what the store
records is what the expert commands from there: how to come back, learnt from one pass of collection
instead of rounds of a policy taking turns with the expert.

A nudge turns one yaw joint that is out of the tube away from the expert's target by a few degrees, at an
operator's stick rate, holds it there a moment and turns it back. Nudges come only while the expert grows
on without steering (a `grow_until` step): there its joint targets do not depend on the joints' angles, so
the recorded target is the one to go back to. In an aim or a bend the expert reads the angle it turns
from, so an offset would leak into what it records; a nudge under way ends when such a step begins.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from panovine.robot import CONTROL_HZ

_OUT_OF_TUBE = 0.1  # m a joint must be out before it is nudged (one just out swings nothing)


@dataclass(frozen=True)
class NudgeConfig:
    every_s: float = 6.0  # mean seconds of straight growth between the starts of two nudges
    # How far a nudge moves the tip sideways, drawn uniformly (either way); its joint turns by that over its
    # distance to the tip, at most max_deg: the same degree that turns the last segment by a hand's breadth
    # sweeps three metres of body into the course's post.
    tip_m: tuple[float, float] = (0.03, 0.10)
    max_deg: float = 12.0
    hold_s: tuple[float, float] = (1.0, 3.0)  # how long it holds there, drawn uniformly
    rate_deg: float = 10.0  # deg/s it turns at, out and back
    # Yaw joints only: a pitch joint nudged while the body reaches over the course's gap drops it in, a
    # disturbance no steering undoes (seen on seed 0: 5 deg of joint 1 at the crossing, fell 4 s later).
    axes: tuple[str, ...] = ("yaw",)

    def __post_init__(self):
        if not self.every_s > 0:
            raise ValueError(f"nudges: every_s must be > 0, got {self.every_s}")
        for name in ("tip_m", "hold_s"):
            low, high = getattr(self, name)
            if not 0 <= low <= high:
                raise ValueError(f"nudges: {name} must be 0 <= low <= high, got {(low, high)}")
        for name in ("rate_deg", "max_deg"):
            if not getattr(self, name) > 0:
                raise ValueError(f"nudges: {name} must be > 0, got {getattr(self, name)}")


@dataclass
class Nudge:
    joint: int
    angle: float  # rad, signed
    began_s: float
    hold_s: float


class Nudges:
    """The offsets to add to the expert's joint targets, one call per control step (`offsets`)."""

    def __init__(self, config: NudgeConfig, rng: np.random.Generator):
        self.config = config
        self.rng = rng
        self.current: Nudge | None = None
        self.offset = 0.0  # rad, on the current nudge's joint
        self.log: list[Nudge] = []  # every nudge begun, for the episode's record

    def offsets(self, physics, growing_on: bool) -> np.ndarray:
        """Per-joint offsets (rad) for this step. `growing_on`: the expert's step is a plain `grow_until`."""
        config, dt = self.config, 1.0 / CONTROL_HZ
        joints = physics.model.joints
        out = np.zeros(len(joints))
        if not growing_on:
            self.current, self.offset = None, 0.0
            return out
        if self.current is None:
            candidates = [j for j, spec in enumerate(joints)
                          if spec.axis in config.axes and physics.length >= spec.s + _OUT_OF_TUBE]
            if not candidates or self.rng.random() >= dt / config.every_s:
                return out
            joint = int(self.rng.choice(candidates))
            lever = max(float(np.linalg.norm(physics.tip() - physics.pos[physics.joint_node[joint]])), 1e-3)
            angle = min(self.rng.uniform(*config.tip_m) / lever, np.deg2rad(config.max_deg))
            self.current = Nudge(joint=joint, angle=float(self.rng.choice((-1.0, 1.0)) * angle),
                                 began_s=float(physics.t), hold_s=float(self.rng.uniform(*config.hold_s)))
            self.log.append(self.current)
        nudge, step = self.current, np.deg2rad(config.rate_deg) * dt
        turning_out_for = abs(nudge.angle) / np.deg2rad(config.rate_deg)
        going_back = physics.t - nudge.began_s >= turning_out_for + nudge.hold_s
        goal = 0.0 if going_back else nudge.angle
        self.offset += float(np.clip(goal - self.offset, -step, step))
        if going_back and self.offset == 0.0:
            self.current = None
        out[nudge.joint] = self.offset
        return out

    def record(self) -> list[dict]:
        """The nudges begun so far, as the episode's info keeps them."""
        return [{"t": round(n.began_s, 3), "joint": n.joint, "deg": round(float(np.rad2deg(n.angle)), 2),
                 "hold_s": round(n.hold_s, 3)} for n in self.log]
