"""`PolicyRunner`: the trained policy as a controller of a `panovine.robot.Robot`.

Call `step(obs)` once per policy tick (1 / policy_hz = frame_stride / control_hz, 0.2 s for the paper's
5 Hz). The runner keeps the last T_o observations. A frame set is encoded once, when a prediction
first reads it, and its embeddings are cached: a prediction costs one encoder pass per camera (19) for
each of its image-history steps not encoded yet, not T_o x 19, and a tick that only keeps the history
costs none (following whole chunks with one image step, 7 ticks in 8 encode nothing). A tick whose
frames no prediction will read can be stepped with `keep_frames=False`: its frames are not touched (the
control loop then lets the simulator skip rendering them). At the first
step the history is padded with that observation, as training pads episode starts. The prediction is
made relative to the latest proprioception and turned back into absolute targets; it comes back as a
timestamped `ActionChunk` (action k at obs.t + k / policy_hz). Given the robot's clock
(`reset(clock=robot.now)`), actions whose time has passed when the prediction is ready (a slow
inference on hardware) are dropped. The latency of every predicting step is kept in `latencies_ms`.
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from panovine.robot import Observation, PositionAction

from .checkpoint import CheckpointInfo, load_policy
from .model import DiffusionPolicy, PolicyError

_TIME_TOLERANCE = 1e-6  # s: an action due exactly now is not stale


@dataclass(frozen=True)
class ActionChunk:
    times: np.ndarray  # (K,) robot clock, s, increasing
    actions: np.ndarray  # (K, 7) absolute [base length, joints]

    def __len__(self) -> int:
        return len(self.times)

    def pending(self, now: float) -> "ActionChunk":
        """The actions whose time has not passed at `now`."""
        keep = self.times >= now - _TIME_TOLERANCE
        return ActionChunk(self.times[keep], self.actions[keep])

    def action_at(self, t: float) -> PositionAction:
        """Targets at time t: linear between chunk points, held before the first and after the last."""
        if len(self) == 0:
            raise ValueError("empty action chunk")
        vector = np.array([np.interp(t, self.times, self.actions[:, d]) for d in range(self.actions.shape[1])], np.float32)
        return PositionAction.from_vector(vector)


@dataclass
class _HistoryEntry:
    t: float
    frames: torch.Tensor | None  # (C, 3, H, W) uint8; with the cache dropped once encoded; None if not kept
    features: torch.Tensor | None  # (C, D_enc), with the cache once a prediction has read this entry
    proprio: torch.Tensor  # (7,)
    revealed: torch.Tensor  # (C,)


class PolicyRunner:
    def __init__(self, policy: DiffusionPolicy, info: CheckpointInfo, device: str | torch.device = "cpu", cache_embeddings: bool = True, seed: int = 0):
        self.policy = policy.to(device).eval()
        self.info = info
        self.device = torch.device(device)
        self.cache_embeddings = cache_embeddings
        self.period = 1.0 / info.policy_hz
        self.cameras = list(info.cameras)
        self.seed = seed
        self.latencies_ms: list[float] = []
        self.encoder_passes = 0  # images through the backbone since construction
        self.reset()

    @classmethod
    def from_checkpoint(cls, path: str | Path, device: str | torch.device = "cpu", use_ema: bool = True, **kwargs) -> "PolicyRunner":
        policy, info = load_policy(path, device, use_ema)
        return cls(policy, info, device, **kwargs)

    def reset(self, clock: Callable[[], float] | None = None, episode: int | None = None) -> None:
        """Start an episode: forget the history, restart the noise sequence, and read staleness against
        `clock` (the robot's `now`; None keeps every action). The sequence comes from the seed and
        `episode` (a rollout's seed) together: one sequence for every episode would give each rollout of
        an evaluation the same draws at the same ticks, and so the same luck (policy/README, "One noise
        sequence per rollout"); None: from the seed alone."""
        self.clock = clock
        self._history: deque[_HistoryEntry] = deque(maxlen=self.policy.obs_history)
        noise_seed = self.seed if episode is None else int(np.random.SeedSequence([self.seed, episode]).generate_state(1)[0])
        self._generator = torch.Generator(device=self.device).manual_seed(noise_seed)

    def _encode(self, frames: torch.Tensor) -> torch.Tensor:
        self.encoder_passes += frames.shape[0] * (frames.shape[1] if frames.dim() == 5 else 1)
        return self.policy.encode_frames(frames)

    def _cached_features(self, entries: list[_HistoryEntry]) -> torch.Tensor:
        """(len(entries), C, D_enc), encoding in one batch the entries no prediction has read yet (the
        first step's padding repeats one entry: it is encoded once)."""
        missing = list({id(e): e for e in entries if e.features is None}.values())
        if missing:
            for entry, features in zip(missing, self._encode(_stacked_frames(missing))):
                entry.features, entry.frames = features, None
        return torch.stack([e.features for e in entries])

    def frames_read_at(self, ticks_to_next_prediction: int) -> bool:
        """Whether a prediction will read the frames of a tick that is `ticks_to_next_prediction` ticks
        before the next one (0: it predicts itself): those of the policy's last `image_history` ticks."""
        return bool(self.cameras) and ticks_to_next_prediction < self.policy.image_history

    @property
    def needs_scene_vector(self) -> bool:
        """The privileged upper bound: `step` needs the simulator's scene vector."""
        return self.info.privileged_dim > 0

    @torch.no_grad()
    def step(self, obs: Observation, predict: bool = True, scene_vector: np.ndarray | None = None,
             keep_frames: bool = True) -> ActionChunk | None:
        """Add `obs` to the history and (unless `predict` is False: a tick that keeps executing an
        earlier chunk) predict the next chunk, without the actions already due by the clock. Call on
        every policy tick, predicting or not, so the history is spaced as in training. Only the
        privileged policy takes (and needs) `scene_vector`. `keep_frames=False`: no prediction will read
        this tick's frames (`frames_read_at`), so they are not kept; one that does raises PolicyError."""
        started = time.perf_counter()
        if self.cameras and obs.frames.shape[0] <= max(self.cameras):
            raise PolicyError(f"observation has {obs.frames.shape[0]} cameras; the policy reads camera {max(self.cameras)}")
        if self.needs_scene_vector and scene_vector is None:
            raise PolicyError("this is the privileged policy: it needs the simulator's scene vector")
        frames = None
        if self.cameras and keep_frames:
            frames = torch.from_numpy(np.ascontiguousarray(obs.frames[self.cameras])).permute(0, 3, 1, 2).to(self.device)
        entry = _HistoryEntry(
            t=float(obs.t),
            frames=frames,
            features=None,
            proprio=torch.from_numpy(obs.proprio.vector()).to(self.device),
            revealed=torch.from_numpy(np.asarray(obs.camera_revealed)[self.cameras]).to(self.device),
        )
        if not self._history:
            self._history.extend([entry] * self.policy.obs_history)
        else:
            self._history.append(entry)
        if not predict:
            return None
        features = None
        if self.cameras:
            recent = list(self._history)[-self.policy.image_history :]
            stacked = self._cached_features(recent) if self.cache_embeddings else self._encode(_stacked_frames(recent))
            features = stacked[None]
        privileged = None
        if self.needs_scene_vector:
            privileged = torch.as_tensor(np.asarray(scene_vector, np.float32), device=self.device)[None]
        actions = self.policy.predict_actions(
            features,
            torch.stack([e.proprio for e in self._history])[None],
            torch.stack([e.revealed for e in self._history])[None],
            self._generator,
            privileged,
        )[0].cpu().numpy()
        chunk = ActionChunk(entry.t + self.period * np.arange(len(actions)), actions)
        self.latencies_ms.append(1e3 * (time.perf_counter() - started))
        return chunk if self.clock is None else chunk.pending(self.clock())


def _stacked_frames(entries: list[_HistoryEntry]) -> torch.Tensor:
    if any(e.frames is None for e in entries):
        raise PolicyError("a prediction reads the frames of a tick stepped with keep_frames=False")
    return torch.stack([e.frames for e in entries])
