"""Small synthetic demonstration stores, written with the real recorder, for tests and benchmarks that
must not depend on the simulator: the body grows steadily and steers in a few sparse, decisive steps
(like a teleoperator), cameras reveal with length, and each camera's frame shows a bar whose position
follows the commanded steering, so images carry the information the actions need. Each episode's
info names the side of its first turn as a scene choice (`layout: {side: left|right}`) and carries a
matching `scene_vector`, like the simulator's episodes (auxiliary labels, the privileged policy).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from panovine.episodes import EpisodeWriter, StoreMeta
from panovine.robot import CONTROL_HZ, NUM_CAMERAS, NUM_ENCODERS, NUM_JOINTS, NUM_LOCAL_UNITS, Observation, PositionAction, Proprio

GROWTH_SPEED = 0.1  # m/s
CAMERA_SPACING = 0.3  # m of deployed length between camera reveals


def first_turn_sign(seed: int) -> float:
    """+1 or -1: the direction of the first turn of episode `seed` (the draw synthetic_episode makes)."""
    return 1.0 if seed % 2 == 0 else -1.0


def synthetic_episode(seed: int, frames: int, image_size: tuple[int, int], control_hz: float = CONTROL_HZ):
    """Yield (Observation, PositionAction) pairs of one episode."""
    rng = np.random.default_rng(seed)
    height, width = image_size
    targets = np.zeros(NUM_JOINTS, np.float32)
    joints = np.zeros(NUM_JOINTS, np.float32)
    length = 0.2
    steer_at = set(rng.choice(np.arange(10, max(11, frames - 10)), size=3, replace=False).tolist())
    columns = np.arange(width)[None, :]
    first = min(steer_at)
    for i in range(frames):
        if i in steer_at:
            joint = int(rng.integers(NUM_JOINTS))
            turn = 0.4 * first_turn_sign(seed) if i == first else rng.choice([-0.4, 0.4])
            targets[joint] = np.clip(targets[joint] + turn, -0.9, 0.9)
        joints += 0.3 * (targets - joints)  # first-order lag towards the targets
        length += GROWTH_SPEED / control_hz
        revealed = length > 0.2 + CAMERA_SPACING * np.arange(NUM_CAMERAS)
        images = np.zeros((NUM_CAMERAS, height, width, 3), np.uint8)
        bar = int((0.5 + 0.5 * np.tanh(targets.sum())) * (width - 1))
        for camera in np.flatnonzero(revealed):
            images[camera, :, :, 1] = 60 + 3 * camera
            images[camera, :, max(0, bar - 2) : bar + 2, 0] = 255
            images[camera, :, :, 2] = (columns * 255 // max(1, width - 1)).astype(np.uint8)
        proprio = Proprio(
            joint_angles=joints.copy(),
            base_length=float(length),
            encoder_ticks=np.zeros(NUM_ENCODERS, np.int32),
            imu_quat=np.tile(np.array([1, 0, 0, 0], np.float32), (NUM_LOCAL_UNITS, 1)),
        )
        obs = Observation(t=i / control_hz, frames=images, camera_revealed=revealed, proprio=proprio)
        yield obs, PositionAction(base_length=length + 0.05, joint_angles=targets.copy())


def write_synthetic_store(path: str | Path, episodes: int = 2, frames: int = 40, image_size: tuple[int, int] = (32, 32), task: str = "synthetic", seed: int = 0) -> Path:
    meta = StoreMeta(camera_names=tuple(f"cam{c:02d}" for c in range(NUM_CAMERAS)), image_size=image_size)
    with EpisodeWriter(path, meta) as writer:
        for e in range(episodes):
            with writer.episode(task, seed + e) as recording:
                for obs, action in synthetic_episode(seed + e, frames, image_size):
                    recording.add(obs, action)
                sign = first_turn_sign(seed + e)
                layout = {"side": "left" if sign > 0 else "right"}
                recording.finish(success=True, info={"layout": layout, "scene_vector": [sign, 0.5]})
    return Path(path)
