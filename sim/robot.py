"""`SimRobot`: the simulated vine robot in-process, behind the same `panovine.robot.Robot` interface as
the real one. Everything is seeded: the same (task, seed) gives the same episode, bit for bit.

    from panovine.sim.robot import SimRobot
    with SimRobot(task="course", seed=3, image_size=(96, 96), render_backend="auto") as robot:
        t = robot.now()
        while not robot.task_status().done:
            obs = robot.observe()                       # frames are rendered now, at obs.t
            robot.command(PositionAction(...))          # or RateAction(...) for teleoperation
            t += 1 / CONTROL_HZ
            robot.wait_until(t)                         # physics integrates in virtual time
        print(robot.task_status())                      # success, or failure reason

Constructor options:
- task: a scene name ("course", "reach") or a path to a scene YAML;
- seed: draws the scene layout, the robot's randomisation (backlash, lag, buckling, noise, camera
  brightness, initial length/orientation/joints) and the noise during the episode;
- image_size: (height, width) of every frame; render=False skips rendering (black frames, for fast
  expert runs and tests); render_backend: "auto" | "gl" | "numpy";
- demonstration: never draw held-out scene options (e.g. the reach task's unseen object); set False
  for evaluation, or force options with picks={"target_kind": "panel"}.

Going back in an episode: `snap = robot.snapshot()` keeps the moment (body, spool, joints, objects, the
noise to come and the verdict); `robot.restore(snap)` returns to it, as often as wanted, and the episode
goes on from there exactly as it did (correction data from just before a policy's failure).

Privileged state for the scripted expert and for tests: `robot.physics` (body, joints, spool, objects)
and `robot.scene` (the drawn geometry). Clock: `now()` is virtual time; `wait_until(t)` steps the
physics at physics.yaml's rate (the last step is shortened to land on t exactly).
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import numpy as np

from panovine.robot import LEARNING_IMAGE_SIZE, Observation, PositionAction, Proprio, RateAction, Robot, RobotStatus
from panovine.robot_model import RobotModel
from panovine.sim.geometry import ShapeSet
from panovine.sim.physics import EpisodeParams, PhysicsConfig, VinePhysics
from panovine.sim.scenes import SceneSpec, draw_scene, scene_vector
from panovine.sim.task import TaskStatus, judge
from panovine.sim.views import body_primitives, body_tube, camera_set, scene_primitives


@dataclass(frozen=True)
class SimSnapshot:
    """A moment of one episode (`SimRobot.snapshot`); `t` is its time."""

    t: float
    state: tuple  # (physics, noise generator, verdict): private copies, never run


class SimRobot(Robot):
    def __init__(
        self,
        task: str = "course",
        seed: int = 0,
        image_size: tuple[int, int] = LEARNING_IMAGE_SIZE,
        render_backend: str = "auto",
        render: bool = True,
        demonstration: bool = True,
        picks: dict[str, str] | None = None,
        robot_model: RobotModel | None = None,
        physics_config: PhysicsConfig | None = None,
        nominal: bool = False,
    ):
        """`nominal=True` replaces the robot's randomisation by mid-range values without noise
        (the scene layout still comes from the seed): for tests that check exact effects."""
        self.task = task
        self.seed = int(seed)
        self._episode_args = dict(task=task, seed=seed, demonstration=demonstration, picks=picks,
                                  robot_model=robot_model, physics_config=physics_config, nominal=nominal)
        self.model = robot_model or RobotModel.load()
        self.config = physics_config or PhysicsConfig.load()
        self.spec = SceneSpec.load(task)
        scene_seq, robot_seq, run_seq = np.random.SeedSequence(self.seed).spawn(3)
        self.scene = draw_scene(self.spec, np.random.default_rng(scene_seq), demonstration, picks)
        robot_rng = np.random.default_rng(robot_seq)
        n_joints, n_cameras = len(self.model.joints), len(self.model.cameras)
        if nominal:
            self.params = EpisodeParams.nominal(self.config.randomization, n_joints, n_cameras)
        else:
            self.params = EpisodeParams.draw(self.config.randomization, robot_rng, n_joints, n_cameras)
        base = self.scene.base_position + np.array([*self.params.base_offset, self.model.body_radius])
        self._noise = np.random.default_rng(run_seq)
        self.physics = VinePhysics(
            self.model,
            self.config,
            ShapeSet([e.shape for e in self.scene.elements]),
            list(self.scene.objects),
            base,
            self.scene.base_heading + self.params.base_heading,
            self.scene.initial_length,
            self.params,
            self._noise,
        )
        self.camera_names = self.model.camera_names
        self.image_size = (int(image_size[0]), int(image_size[1]))
        self.render_enabled = render
        self._render_backend = render_backend
        self._renderer = None
        self._dt = 1.0 / self.config.physics_hz
        self._status = judge(self.scene, self.physics)
        self._closed = False

    def replica(self, present: bool = False) -> "SimRobot":
        """The same episode without rendering: from its start (scene, robot and noise from the same seed),
        or with `present` as it is now, to go on from here exactly as this one would."""
        twin = SimRobot(**self._episode_args, render=False)
        if present:
            twin.restore(self.snapshot())
        return twin

    def snapshot(self) -> SimSnapshot:
        """The episode's state now, to come back to with `restore`."""
        return SimSnapshot(self.physics.t, self._copied((self.physics, self._noise, self._status)))

    def restore(self, snapshot: SimSnapshot) -> None:
        """Back to `snapshot` (taken of this episode); the snapshot stays as it was, for another restore."""
        self.physics, self._noise, self._status = self._copied(snapshot.state)

    def _copied(self, state: tuple) -> tuple:
        # One deepcopy keeps the generator that physics and observe() share a single one; what never
        # changes in an episode is shared, not copied.
        fixed = (self.model, self.config, self.params, self.physics.static)
        return copy.deepcopy(state, memo={id(x): x for x in fixed})

    # ----------------------------------------------------------------- Robot
    def now(self) -> float:
        return self.physics.t

    def wait_until(self, t: float) -> None:
        while self.physics.t < t - 1e-9:
            self.physics.step(min(self._dt, t - self.physics.t))
            if not self._status.done:
                self._status = judge(self.scene, self.physics)

    def observe(self, frames: bool = True) -> Observation:
        physics = self.physics
        ticks = physics.encoder_ticks()
        length_noise = self._noise.normal(0.0, self.params.length_noise) if self.params.length_noise else 0.0
        proprio = Proprio(
            joint_angles=self.model.calibration.joint_angles(ticks),
            base_length=float(physics.odometer_length + length_noise),
            encoder_ticks=ticks,
            imu_quat=self.imu_quaternions(),
        )
        revealed = self.model.revealed_cameras(physics.length)
        views = self.render() if frames else self._black_frames()
        return Observation(t=physics.t, frames=views, camera_revealed=revealed, proprio=proprio)

    def command(self, action: PositionAction | RateAction) -> None:
        if isinstance(action, PositionAction):
            self.physics.command_position(action.base_length, np.asarray(action.joint_angles, float))
        elif isinstance(action, RateAction):
            self.physics.command_rates(action.growth_velocity, np.asarray(action.joint_rates, float))
        else:
            raise TypeError(f"expected a PositionAction or RateAction, got {type(action).__name__}")

    def set_pressure(self, kpa: float) -> None:
        self.physics.pressure_kpa = float(max(0.0, kpa))

    def status(self) -> RobotStatus:
        messages = []
        if self.physics.stalled:
            messages.append("tip stalled")
        if self.physics.buckles:
            messages.append(f"base buckled {self.physics.buckles} times")
        if self._status.done and not self._status.success:
            messages.append(f"task failed: {self._status.failure}")
        return RobotStatus(ok=not self._closed, pressure_kpa=self.physics.pressure_kpa, messages=tuple(messages))

    def stop(self) -> None:
        self.physics.hold()

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
        self._closed = True

    # ----------------------------------------------------------------- simulator extras
    def task_status(self) -> TaskStatus:
        """Success or the failure reason, latched at the first verdict; `t` is the time of it."""
        return self._status if self._status.done else TaskStatus(False, False, None, self.physics.t)

    def scene_vector(self) -> np.ndarray:
        """The privileged description of this episode's scene (`panovine.sim.scenes.scene_vector`)."""
        return scene_vector(self.scene)

    def render(self) -> np.ndarray:
        """(19, H, W, 3) uint8 views of the current state, camera brightness applied."""
        h, w = self.image_size
        revealed = self.model.revealed_cameras(self.physics.length)
        if not self.render_enabled or not revealed.any():
            return self._black_frames()
        if self._renderer is None:
            from panovine.sim.backends import make_renderer

            self._renderer = make_renderer(h, w, backend=self._render_backend)
        tube = body_tube(self.physics, self.model)
        primitives = scene_primitives(self.scene, self.physics) + body_primitives(self.physics, self.model)
        frames = self._renderer.render(primitives, [tube] if tube is not None else [], camera_set(self.physics, self.model))
        gain = self.params.camera_brightness[:, None, None, None]
        return np.clip(frames.astype(np.float32) * gain, 0, 255).astype(np.uint8)

    def _black_frames(self) -> np.ndarray:
        return np.zeros((len(self.model.cameras), *self.image_size, 3), np.uint8)

    @property
    def calibration(self):
        """The robot model's encoder calibration (the simulator reports the base length in metres)."""
        return self.model.calibration

    @property
    def render_backend(self) -> str | None:
        return None if self._renderer is None else self._renderer.backend

    def imu_quaternions(self) -> np.ndarray:
        """(6, 4) (w, x, y, z) of every local unit's IMU, with the episode's IMU noise."""
        quats = np.zeros((len(self.model.local_units), 4), np.float32)
        for i, s in enumerate(self.model.local_units):
            # A unit still inside the tube rides near the base, oriented like it.
            _, frame = self.physics.point_at(s if s <= self.physics.length else 0.0)
            q = _quaternion(frame)
            if self.params.imu_noise:
                q = q + self._noise.normal(0.0, self.params.imu_noise, 4)
            quats[i] = q / np.linalg.norm(q)
        return quats


def _quaternion(rotation: np.ndarray) -> np.ndarray:
    """(w, x, y, z) of a rotation matrix, w >= 0."""
    m = rotation
    w = np.sqrt(max(0.0, 1.0 + m[0, 0] + m[1, 1] + m[2, 2])) / 2
    x = np.copysign(np.sqrt(max(0.0, 1.0 + m[0, 0] - m[1, 1] - m[2, 2])) / 2, m[2, 1] - m[1, 2])
    y = np.copysign(np.sqrt(max(0.0, 1.0 - m[0, 0] + m[1, 1] - m[2, 2])) / 2, m[0, 2] - m[2, 0])
    z = np.copysign(np.sqrt(max(0.0, 1.0 - m[0, 0] - m[1, 1] + m[2, 2])) / 2, m[1, 0] - m[0, 1])
    return np.array([w, x, y, z])

