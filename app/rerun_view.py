"""Runs and recordings in Rerun (`rerun-sdk`, the `viz` extra): `--rerun` spawns a viewer and streams to
it, `--rerun-save FILE.rrd` writes a recording (open it later with `rerun FILE.rrd`).

    view = open_view(args, "teleop sim", camera_names)       # None unless --rerun / --rerun-save
    listener = RerunListener(view)                           # a loop listener
    loop.run(robot, controller, listeners=[..., listener]); listener.close()

One time line, `step` (control steps since the run began: episodes follow each other), and `time` (robot
seconds since then). What each step shows, by entity path:

    cameras/camNN        the frames the step observed (revealed cameras only), as JPEG
    joints/jN/measured   joint angle, degrees; joints/jN/target the commanded target
    growth/measured      deployed length, m; growth/target
    world/body           the body centreline: the simulator's (fullstack, sim) or, on the real robot and
                         for recorded data, the robot model bent by the measured joint angles
    world/scene/...      the scene's fixed shapes; world/objects/N the free ones (simulated robots)
    world/plan           a policy's predicted action chunk: the path its targets move the tip along
    bus/nodeN/...        age_ms, lost, crc_errors of every joint node (robots on the real bus)
    events               episode starts and ends: success or the failure reason
    viewer/dropped_steps steps the viewer skipped to keep up

Off the control path: `on_step` (on the loop's thread) only copies what it needs and puts it in a
bounded queue, without waiting; a thread logs from there (JPEG encoding, Rerun's serialisation). When
the queue is full the step is dropped and counted, so a slow viewer or disk costs frames, never the
loop's rhythm.

A file recording is an output like any other (`panovine.outputs`): its path is checked before the work,
it is written under a hidden partial name and renamed into place when it is closed. It is closed, and
kept, also when the run it records ends in a robot fault or Ctrl-C: the recording of a failed run is the
one needed most. A recording with no step in it is not kept, and `close(keep=False)` (a command whose
own work failed) removes it; a process killed outright leaves the partial, readable up to its last
complete message.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import queue
import shutil
import sys
import threading
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from panovine.app import loop
from panovine.app.arguments import CommandError, output_arg
from panovine.app.robots import is_simulated, privileged
from panovine.outputs import Staging
from panovine.robot import NUM_JOINTS, Observation, PositionAction, Robot

INSTALL_HINT = "pip install 'panovine[viz]'"
QUEUE_STEPS = 16  # ~1 s at 15 Hz waiting for the viewer before new steps are dropped (19 x 240x320 frames: ~70 MB)
JPEG_QUALITY = 85
_FLOOR_HALF_EXTENT = 1.0  # m: a wider box whose top is at z <= 0 is the ground; the viewer draws its own grid
_BODY_COLOR = (235, 225, 200)
_PLAN_COLOR = (255, 120, 20)


def add_rerun_arguments(parser: argparse.ArgumentParser) -> None:
    group = parser.add_argument_group("viewer (Rerun; pip install 'panovine[viz]')")
    group.add_argument("--rerun", action="store_true", help="spawn a Rerun viewer and stream the run to it")
    group.add_argument("--rerun-save", type=Path, default=None, metavar="FILE.rrd",
                       help="write the run to a Rerun recording (open it with `rerun FILE.rrd`)")


def wants_view(args: argparse.Namespace) -> bool:
    return bool(getattr(args, "rerun", False) or getattr(args, "rerun_save", None) is not None)


def check_rerun_arguments(args: argparse.Namespace) -> None:
    """Before any work: the recording's path can be written (a usage error naming --rerun-save) and
    rerun-sdk is installed."""
    if not wants_view(args):
        return
    if args.rerun_save is not None:
        output_arg("--rerun-save", args.rerun_save, suffixes=(".rrd",))
    try:
        import rerun  # noqa: F401
    except ImportError:
        raise CommandError(f"--rerun needs rerun-sdk: {INSTALL_HINT}") from None


def open_view(args: argparse.Namespace, name: str, camera_names, model=None, bus: bool = False) -> "RerunView | None":
    """The view `--rerun` / `--rerun-save` ask for, or None. `model`: the robot model (default the shipped
    one); `bus`: the robot has a bus whose health to plot."""
    if not wants_view(args):
        return None
    check_rerun_arguments(args)
    return RerunView.open(name, camera_names, spawn=args.rerun, save=args.rerun_save, model=model, bus=bus)


def open_listener(args: argparse.Namespace, name: str, robot: Robot) -> "RerunListener | None":
    """A RerunListener on the view `--rerun` / `--rerun-save` ask for (for `robot`'s cameras, model and bus),
    or None."""
    view = open_view(args, name, robot.camera_names, robot.model, bus=hasattr(robot, "bus_health"))
    return None if view is None else RerunListener(view)


def _viewer_on_path() -> None:
    """rerun-sdk spawns the `rerun` executable from PATH; the one installed beside this Python (a venv's
    bin/, not activated) is found too."""
    beside = Path(sys.executable).parent
    if shutil.which("rerun") is None and (beside / "rerun").is_file():
        os.environ["PATH"] = f"{beside}{os.pathsep}{os.environ.get('PATH', '')}"


def blueprint(camera_names, joint_count: int = NUM_JOINTS, bus: bool = False):
    """The default layout: the 3-D world and the event log left, the cameras and the plots right."""
    import rerun.blueprint as rrb

    cameras = rrb.Grid(*[rrb.Spatial2DView(origin=f"cameras/{n}", name=n) for n in camera_names], grid_columns=5,
                       name="cameras")
    series = [rrb.TimeSeriesView(origin=f"joints/j{j}", name=f"joint {j} (deg)") for j in range(joint_count)]
    series.append(rrb.TimeSeriesView(origin="growth", name="growth (m)"))
    if bus:
        series.append(rrb.TimeSeriesView(origin="bus", name="bus health"))
    plots = rrb.Grid(*series, grid_columns=4, name="plots")
    left = rrb.Vertical(rrb.Spatial3DView(origin="world", name="body and scene"),
                        rrb.TextLogView(origin="events", name="events"), row_shares=[4, 1])
    return rrb.Blueprint(rrb.Horizontal(left, rrb.Vertical(cameras, plots, row_shares=[3, 2]), column_shares=[2, 3]),
                         collapse_panels=True)


@dataclass(frozen=True)
class WorldState:
    """What the simulator knows about one step's world, copied on the loop's thread."""

    body: np.ndarray  # (M, 3) centreline
    base: np.ndarray  # (4, 4) pose of the base (first body frame)
    objects: tuple[tuple[np.ndarray, np.ndarray], ...]  # free objects' (rotation, centre)


@dataclass
class StepRecord:
    """One control step as the viewer logs it; built cheaply, logged on the viewer's thread."""

    step: int  # since the run began
    t: float  # robot seconds since the run began
    proprio: np.ndarray | None  # (7,) [base length, joint angles] measured, if the step observed
    target: np.ndarray | None  # (7,) commanded target, if the step had one
    frames: np.ndarray | None = None  # (C, H, W, 3) RGB, if the step observed
    revealed: np.ndarray | None = None  # (C,) bool
    jpegs: list | None = None  # already encoded frames (recorded data), None where a camera is hidden
    plan: np.ndarray | None = None  # (K, 7) predicted targets
    world: WorldState | None = None
    base: np.ndarray | None = None  # (4, 4) base pose for a body drawn from the joint angles (default: origin)
    bus: list = field(default_factory=list)  # host.robot.NodeHealth


class RerunView:
    """A Rerun recording of one run, and how each thing in it is logged."""

    def __init__(self, recording, camera_names, model, staging: Staging | None = None):
        self.recording = recording
        self.camera_names = tuple(camera_names)
        self.model = model  # the robot model, for bodies and plans from joint angles
        self.staging = staging  # the --rerun-save file being written, if any
        self.dropped = 0
        self.steps_logged = 0
        self._scene_paths: list[str] = []  # the last episode's shapes, cleared when the next one begins

    @classmethod
    def open(cls, name: str, camera_names, *, spawn: bool = False, save: Path | None = None, model=None,
             bus: bool = False) -> "RerunView":
        import rerun as rr

        from panovine.robot_model import RobotModel

        model = model or RobotModel.load()
        recording, staging = _recording(name, blueprint(camera_names, len(model.joints), bus), spawn, save)
        view = cls(recording, camera_names, model, staging)
        recording.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        return view

    # ------------------------------------------------------------------------------------------ logging
    def _at(self, step: int, t: float) -> None:
        self.recording.set_time("step", sequence=step)
        self.recording.set_time("time", duration=t)

    def event(self, step: int, t: float, text: str, level: str = "INFO") -> None:
        import rerun as rr

        self._at(step, t)
        self.recording.log("events", rr.TextLog(text, level=level))

    def scene(self, step: int, t: float, elements: list, objects: list) -> None:
        """A scene at the start of its episode (`scene_shapes`): fixed shapes, free objects' shapes."""
        import rerun as rr

        self._at(step, t)
        for path in self._scene_paths:
            self.recording.log(path, rr.Clear(recursive=False))
        shapes = [(f"world/scene/{rr.escape_entity_path_part(name)}", shape, color) for name, shape, color in elements]
        shapes += [(f"world/objects/{index}", shape, color) for index, (shape, color) in enumerate(objects)]
        for path, shape, color in shapes:
            self._shape(path, shape, color)
        self._scene_paths = [path for path, _, _ in shapes]

    def _shape(self, path: str, shape, color) -> None:
        import rerun as rr

        rgb = np.clip(np.asarray(color, float) * 255, 0, 255).astype(np.uint8)
        self.recording.log(path, rr.Transform3D(translation=shape.center, mat3x3=shape.rotation))
        if shape.kind == "box":
            self.recording.log(path, rr.Boxes3D(half_sizes=[shape.size], colors=[rgb], fill_mode="solid"))
        elif shape.kind == "cylinder":
            self.recording.log(path, rr.Cylinders3D(lengths=[2 * shape.size[2]], radii=[shape.size[0]], colors=[rgb],
                                                    fill_mode="solid"))
        else:
            self.recording.log(path, rr.Ellipsoids3D(half_sizes=[shape.size], colors=[rgb], fill_mode="solid"))

    def step(self, record: StepRecord) -> None:
        import rerun as rr

        log = self.recording.log
        self._at(record.step, record.t)
        jpegs = record.jpegs if record.jpegs is not None else _encode(record.frames, record.revealed)
        for name, jpeg in zip(self.camera_names, jpegs or ()):
            if jpeg is not None:
                log(f"cameras/{name}", rr.EncodedImage(contents=jpeg, media_type="image/jpeg"))
        for kind, vector in (("measured", record.proprio), ("target", record.target)):
            if vector is None:
                continue
            log(f"growth/{kind}", rr.Scalars(float(vector[0])))
            for joint, angle in enumerate(vector[1:]):
                log(f"joints/j{joint}/{kind}", rr.Scalars(math.degrees(float(angle))))
        base = record.world.base if record.world is not None else record.base
        if record.world is not None:
            body = record.world.body
            for index, (rotation, center) in enumerate(record.world.objects):
                log(f"world/objects/{index}", rr.Transform3D(translation=center, mat3x3=rotation))
        elif record.proprio is not None:
            body = self.model.centerline(record.proprio[1:], record.proprio[0], base=base)
        else:
            body = None
        if body is not None and len(body) >= 2:
            radius = self.model.body_radius
            log("world/body", rr.LineStrips3D([body], colors=[_BODY_COLOR], radii=[radius]))
            log("world/tip", rr.Points3D([body[-1]], colors=[_BODY_COLOR], radii=[radius * 1.2]))
        if record.plan is not None and record.proprio is not None and body is not None and len(body):
            log("world/plan", rr.LineStrips3D([self.plan_path(record.plan, record.proprio, body[-1], base)],
                                              colors=[_PLAN_COLOR], radii=[0.02]))
        for node in record.bus:
            for key in ("age_ms", "lost", "crc_errors"):
                value = getattr(node, key)
                if value is not None:  # a node never heard has no age
                    log(f"bus/node{node.node}/{key}", rr.Scalars(float(value)))
        log("viewer/dropped_steps", rr.Scalars(float(self.dropped)))
        self.steps_logged += 1

    def plan_path(self, plan: np.ndarray, proprio: np.ndarray, tip: np.ndarray, base: np.ndarray | None) -> np.ndarray:
        """(K + 1, 3) where the plan's targets move the tip: the robot model's tip for each target, shifted
        so that the path starts at the tip as it is (the model ignores contact and droop)."""
        def model_tip(vector: np.ndarray) -> np.ndarray:
            return self.model.centerline(vector[1:], vector[0], base=base)[-1]

        now = model_tip(proprio)
        return np.vstack([tip, [tip + model_tip(target) - now for target in plan]])

    def close(self, keep: bool = True) -> None:
        """Flush and end the recording; a file recording is put in place (see the module docstring)."""
        _close_recording(self.recording, self.staging, keep and self.steps_logged > 0)


def _recording(name: str, layout, spawn: bool, save: Path | None) -> tuple[object, Staging | None]:
    """A Rerun recording stream named `name` to a viewer it spawns and/or to a file `save` (staged)."""
    import rerun as rr

    recording = rr.RecordingStream("panovine", recording_id=None)
    staging = None
    try:
        sinks = []
        if spawn:
            _viewer_on_path()
            recording.spawn(connect=save is None, default_blueprint=layout)
            sinks.append(rr.GrpcSink())
        if save is not None:
            staging = Staging(save)
            sinks.append(rr.FileSink(str(staging.partial)))
        if len(sinks) > 1:
            recording.set_sinks(*sinks, default_blueprint=layout)
        elif save is not None:
            recording.save(str(staging.partial), default_blueprint=layout)
    except Exception as err:  # the viewer binary or the file: one line for the user
        if staging is not None:
            staging.discard()
        raise CommandError(f"Rerun: {err}") from None
    recording.send_recording_name(name)
    return recording, staging


def _close_recording(recording, staging: Staging | None, keep: bool) -> None:
    try:
        recording.flush()
        recording.disconnect()
    except BaseException:
        if staging is not None:
            staging.discard()
        raise
    if staging is None:
        return
    if keep:
        staging.commit()
    else:
        staging.discard()


def _is_floor(shape) -> bool:
    top = shape.center[2] + np.abs(shape.rotation[2]) @ shape.size
    return shape.kind == "box" and top <= 1e-6 and min(shape.size[0], shape.size[1]) > _FLOOR_HALF_EXTENT


def _encode(frames: np.ndarray | None, revealed: np.ndarray | None) -> list:
    if frames is None:
        return []
    out = []
    for frame, shown in zip(frames, revealed if revealed is not None else np.ones(len(frames), bool)):
        if not shown:
            out.append(None)
            continue
        ok, jpeg = cv2.imencode(".jpg", cv2.cvtColor(frame, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
        out.append(jpeg.tobytes() if ok else None)
    return out


def _vector(action) -> np.ndarray | None:
    return action.vector() if isinstance(action, PositionAction) else None


def scene_shapes(robot: Robot) -> tuple[list, list]:
    """A simulated robot's fixed scene shapes [(name, Shape, colour)] (the floor left out) and its free
    objects' [(Shape, colour)] now."""
    with privileged(robot):
        elements = [(e.name, e.shape, e.color) for e in robot.scene.elements if not _is_floor(e.shape)]
        objects = [(obj.shape(), obj.color) for obj in robot.physics.objects]
    return elements, objects


def world_state(robot: Robot) -> WorldState | None:
    """A simulated robot's body, base pose and free objects now (None for other robots)."""
    if not (is_simulated(robot) and hasattr(robot, "physics")):
        return None
    with privileged(robot):
        physics = robot.physics
        base = np.eye(4)
        base[:3, :3], base[:3, 3] = physics.frames[0], physics.pos[0]
        shapes = [obj.shape() for obj in physics.objects]
        objects = tuple((shape.rotation.copy(), shape.center.copy()) for shape in shapes)
        return WorldState(physics.centerline(), base, objects)


class RerunListener(loop.Listener):
    """Hands each step to a logging thread through a bounded queue (see the module docstring). One
    listener serves a whole run: several episodes (loop runs) follow each other on its time line."""

    _END = object()

    def __init__(self, view: RerunView, queue_steps: int = QUEUE_STEPS):
        self.view = view
        # Steps are bounded (a full queue drops the step); the few events and scenes always go in, in order.
        self.queue: queue.SimpleQueue = queue.SimpleQueue()
        self._room = threading.BoundedSemaphore(queue_steps)
        self.steps_seen = 0
        self.step_offset, self.time_offset = 0, 0.0
        self.episodes = 0
        self._failure: BaseException | None = None
        self._thread = threading.Thread(target=self._drain, name="rerun logger", daemon=True)
        self._thread.start()

    @property
    def dropped(self) -> int:
        return self.view.dropped

    def _put_step(self, record: StepRecord) -> None:
        """Queue a step, or drop it (counted) when `queue_steps` steps are already waiting. Never blocks."""
        if self._room.acquire(blocking=False):
            self.queue.put(("step", record))
        else:
            self.view.dropped += 1

    def event(self, text: str, level: str = "INFO", t: float | None = None) -> None:
        """A text event at the current step."""
        step = self.step_offset + self.steps_seen
        self.queue.put(("event", step, self.time_offset if t is None else t, text, level))

    def wants_frames(self, step: int) -> bool:
        return True  # the views of every observation the loop takes (it takes none for the viewer)

    def on_step(self, robot: Robot, step: loop.Step) -> None:
        index = self.step_offset + step.index
        t = self.time_offset + step.t
        if step.index == 0:
            self.episodes += 1
            label = f"episode {self.episodes}"
            if is_simulated(robot):
                label += f": {robot.spec.name} seed {robot.seed}"
                self.queue.put(("scene", index, t, *scene_shapes(robot)))  # once per episode
            self.queue.put(("event", index, t, label, "INFO"))
        observation: Observation | None = step.observation
        record = StepRecord(
            step=index, t=t,
            proprio=None if observation is None else observation.proprio.vector(),
            target=_vector(step.decision.target) if step.decision.target is not None else _vector(step.decision.action),
            frames=None if observation is None else observation.frames,
            revealed=None if observation is None else np.asarray(observation.camera_revealed),
            plan=step.decision.plan,
            world=world_state(robot),
            bus=robot.bus_health() if hasattr(robot, "bus_health") else [],
        )
        self.steps_seen = step.index + 1
        self._put_step(record)

    def on_end(self, robot: Robot, result: loop.LoopResult) -> None:
        end_step, end_t = self.step_offset + result.steps, self.time_offset + result.duration_s
        if result.stop == "verdict":
            status = robot.task_status()
            text, level = ("success", "INFO") if status.success else (f"failure: {status.failure}", "WARN")
        elif result.stop == "running":  # the loop ended in an exception: a robot fault, a failing controller
            text, level = f"ended by a fault after {result.steps} steps", "ERROR"
        else:
            text, level = f"stopped ({result.stop}) after {result.steps} steps", "INFO"
        self.queue.put(("event", end_step, end_t, text, level))
        self.step_offset, self.time_offset, self.steps_seen = end_step, end_t, 0

    def _drain(self) -> None:
        while True:
            item = self.queue.get()
            if item is self._END:
                return
            try:
                kind = item[0]
                if kind == "step":
                    self.view.step(item[1])
                    self._room.release()
                elif kind == "scene":
                    self.view.scene(*item[1:])
                else:
                    self.view.event(*item[1:])
            except BaseException as err:  # noqa: BLE001 — kept and raised by close(), on the caller's thread
                self._failure = err
                return

    def close(self) -> None:
        """Log what is queued, then close the recording; re-raises a failure of the logging thread."""
        self.queue.put(self._END)
        self._thread.join()
        if self._failure is not None:
            with contextlib.suppress(Exception):
                self.view.close(keep=False)
            raise CommandError(f"Rerun logging failed: {self._failure}")
        self.view.close()


# ------------------------------------------------------------------------------------------ recorded data


def _simulated_scene(episode):
    """(scene shapes, base pose) of a simulated episode, rebuilt from its task, seed and recorded layout
    (`sim collect` records it); None for other episodes or a scene that no longer loads."""
    from panovine.config_file import ConfigError
    from panovine.sim.robot import SimRobot

    layout = episode.info.get("layout") if isinstance(episode.info, dict) else None
    if not isinstance(layout, dict):
        return None
    try:
        with SimRobot(task=episode.task, seed=episode.seed, picks=layout, render=False) as robot:
            base = np.eye(4)
            base[:3, :3], base[:3, 3] = robot.physics.frames[0], robot.physics.pos[0]
            return scene_shapes(robot), base
    except (ConfigError, KeyError, ValueError):
        return None


def log_store(view: RerunView, store, episodes: list[int], progress: bool = True) -> int:
    """Log episodes of a demonstration store, one step per recorded frame, episodes one after another;
    returns the steps logged. Frames go in as stored (JPEG, not re-encoded); the body is the robot model
    bent by the recorded joint angles, in the rebuilt scene for simulated episodes."""
    from panovine.progress import progress_bar

    names = ("t", "joint_angles", "base_length", "camera_revealed", "action")
    total = sum(store.episodes[e].length for e in episodes)
    step, t_offset = 0, 0.0
    with progress_bar(total=total, desc=f"logging {store.path.name}", unit="frame", enabled=progress) as bar:
        for number in episodes:
            episode = store.episodes[number]
            data = {name: store.lowdim(name, number) for name in names}
            simulated = _simulated_scene(episode)
            view.event(step, t_offset, f"episode {number}: {episode.task} seed {episode.seed}")
            if simulated is not None:
                view.scene(step, t_offset, *simulated[0])
            times = data["t"] - data["t"][0]
            for row in range(episode.length):
                revealed = data["camera_revealed"][row]
                jpegs = [store.frame_jpeg(c, episode.start + row) if revealed[c] else None
                         for c in range(store.meta.num_cameras)]
                proprio = np.concatenate([[data["base_length"][row]], data["joint_angles"][row]])
                view.step(StepRecord(step=step + row, t=t_offset + float(times[row]), proprio=proprio,
                                     target=data["action"][row], jpegs=jpegs,
                                     base=None if simulated is None else simulated[1]))
                bar.update()
            outcome = "success" if episode.success else f"failure: {episode.info.get('failure', 'operator')}"
            step += episode.length
            t_offset += float(times[-1]) + 1.0 / store.meta.control_hz
            view.event(step - 1, t_offset, outcome, "INFO" if episode.success else "WARN")
    return step


# ------------------------------------------------------------------------------------------ training


class TrainingCurves:
    """`panovine train --rerun`: each epoch's losses as scalars on an `epoch` time line."""

    def __init__(self, args: argparse.Namespace, name: str):
        import rerun.blueprint as rrb

        check_rerun_arguments(args)
        layout = rrb.Blueprint(rrb.Vertical(rrb.TimeSeriesView(origin="loss", name="loss"),
                                            rrb.TimeSeriesView(origin="throughput", name="samples/s")))
        self.recording, self.staging = _recording(name, layout, args.rerun, args.rerun_save)
        self.epochs_logged = 0

    def __call__(self, record: dict) -> None:
        import rerun as rr

        self.recording.set_time("epoch", sequence=int(record["epoch"]))
        self.recording.set_time("step", sequence=int(record["step"]))
        self.recording.log("loss/training", rr.Scalars(float(record["train_loss"])))
        if record.get("val_loss") is not None:
            self.recording.log("loss/validation", rr.Scalars(float(record["val_loss"])))
        self.recording.log("throughput/samples_per_s", rr.Scalars(float(record["samples_per_s"])))
        self.epochs_logged += 1

    def close(self) -> None:
        """As `RerunView.close`: the curves of a training run that stopped early are kept."""
        _close_recording(self.recording, self.staging, self.epochs_logged > 0)
