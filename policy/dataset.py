"""Training windows over a demonstration store, steering/growth rebalancing, and the data loaders.

A window is anchored at every recorded frame i (15 Hz) of an episode [start, end): its observations are
the frames i - (T_o - 1) * stride, ..., i - stride, i and its actions are the commands recorded at
i, i + stride, ..., i + (T_p - 1) * stride (stride 3: the policy runs at 5 Hz). Indices past an episode
edge repeat the edge frame (padding), so every frame anchors a window and the robot's first
observation and the final hold are both learned. Train and validation sets are split by episode.

Rebalancing: a window is "steering" when some joint target moves by more than `steering_threshold`
over its action horizon, else "growth". The training sampler draws each sample from the steering pool
with probability `rebalance_ratio` (with replacement inside each pool); `None` is a plain shuffle.
A window is "decisive" when its chunk leaves the path that would continue the joint motion commanded
over its observations: a turn begins, ends or reverses there, which the recent motion cannot predict
and the views must. They are drawn `decisive_weight` times as often as the other windows of their pool.
Validation is never rebalanced.

Episode-level inputs, read from each episode's `info` only when a config asks for them: the scene
vector (`scene_vector`, for the privileged upper bound) and the option of one scene choice
(`layout[aux_choice]`, the label of the auxiliary loss). A vision policy's samples carry neither.

Loading: the store's low-dimensional arrays (a few floats per frame) are read once; frames are read and
JPEG-decoded per sample in the DataLoader workers, each of which opens its own `EpisodeStore` on first
use. Samples are uint8; resizing, augmentation and normalisation happen batched on the training device
(`images.ImagePipeline`).
"""

from __future__ import annotations

import multiprocessing
from dataclasses import dataclass

import cv2
import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset, Sampler

from panovine.episodes import EpisodeInfo, EpisodeStore, StoreError

from .config import DataConfig, ModelConfig, PolicyConfig
from .model import PolicyError


def window_indices(start: int, end: int, obs_history: int, action_horizon: int, stride: int) -> tuple[np.ndarray, np.ndarray]:
    """Row indices of every window anchored in episode rows [start, end): (L, T_o) and (L, T_p)."""
    anchors = np.arange(start, end)[:, None]
    obs = anchors + stride * np.arange(-(obs_history - 1), 1)[None, :]
    actions = anchors + stride * np.arange(action_horizon)[None, :]
    return np.clip(obs, start, end - 1), np.clip(actions, start, end - 1)


def is_steering(action_windows: np.ndarray, threshold: float) -> np.ndarray:
    """(W, T_p, 7) absolute actions -> (W,) bool: does any joint target move more than `threshold`?"""
    joints = action_windows[..., 1:]
    span = joints.max(axis=1) - joints.min(axis=1)
    return (span > threshold).any(axis=-1)


def is_decisive(commanded_then: np.ndarray, action_windows: np.ndarray, threshold: float) -> np.ndarray:
    """(W, T_o, 7) targets commanded at the observation times and (W, T_p, 7) actions -> (W,) bool: the
    chunk's joint targets leave, by more than `threshold`, the path that continues the motion commanded
    over the observations (a turn begins, ends or reverses): what the recent motion cannot predict."""
    joints, chunk = commanded_then[..., 1:], action_windows[..., 1:]
    per_step = joints[:, -1] - joints[:, -2] if joints.shape[1] > 1 else np.zeros_like(joints[:, -1])
    continued = joints[:, -1:] + np.arange(chunk.shape[1])[None, :, None] * per_step[:, None]
    return (np.abs(chunk - continued).max(axis=1) > threshold).any(axis=-1)


@dataclass(frozen=True)
class Windows:
    obs_rows: np.ndarray  # (W, T_o) store rows of the observations
    action_rows: np.ndarray  # (W, T_p) store rows of the actions
    episode: np.ndarray  # (W,) episode index in the store
    steering: np.ndarray  # (W,) bool
    decisive: np.ndarray  # (W,) bool, a subset of steering

    def __len__(self) -> int:
        return len(self.episode)


def make_windows(episodes: list[EpisodeInfo], selected: list[int], actions: np.ndarray, model: ModelConfig, data: DataConfig) -> Windows:
    obs_parts, action_parts, episode_parts = [], [], []
    for e in selected:
        obs, act = window_indices(episodes[e].start, episodes[e].end, model.obs_history, model.action_horizon, data.frame_stride)
        obs_parts.append(obs)
        action_parts.append(act)
        episode_parts.append(np.full(len(obs), e))
    if not selected:
        empty = np.zeros((0, model.obs_history), np.int64)
        none = np.zeros(0, bool)
        return Windows(empty, np.zeros((0, model.action_horizon), np.int64), np.zeros(0, np.int64), none, none)
    obs_rows, action_rows = np.concatenate(obs_parts), np.concatenate(action_parts)
    return Windows(
        obs_rows=obs_rows,
        action_rows=action_rows,
        episode=np.concatenate(episode_parts),
        steering=is_steering(actions[action_rows], data.steering_threshold),
        decisive=is_decisive(actions[obs_rows], actions[action_rows], data.steering_threshold),
    )


def split_episodes(episodes: list[EpisodeInfo], data: DataConfig, seed: int) -> tuple[list[int], list[int]]:
    """(train, validation) episode indices; validation gets round(val_fraction * n) episodes, at least
    one when val_fraction > 0 and there are two or more."""
    eligible = [i for i, ep in enumerate(episodes) if ep.success or not data.only_successful]
    if not eligible:
        raise PolicyError("no episodes to train on" + (" (none succeeded; data.only_successful=false uses them all)" if episodes else ""))
    order = np.random.default_rng(seed).permutation(eligible).tolist()
    n_val = 0
    if data.val_fraction > 0 and len(order) >= 2:
        n_val = min(len(order) - 1, max(1, round(data.val_fraction * len(order))))
    return sorted(order[n_val:]), sorted(order[:n_val])


@dataclass(frozen=True)
class EpisodeInputs:
    """Per-episode inputs beyond the recorded arrays (None when the config does not ask for them)."""

    privileged: np.ndarray | None = None  # (E, P) scene vectors, float32
    aux_label: np.ndarray | None = None  # (E,) option index of data.aux_choice, -1 unknown
    aux_options: tuple[str, ...] = ()


class WindowDataset(Dataset):
    """Samples: frames (I, C, 3, H, W) uint8 of the latest I = image_history steps (only with cameras),
    revealed (T_o, C) bool, proprio
    (T_o, 7) and actions (T_p, 7) float32, absolute; `privileged` (P,) and `aux_label` () only when
    `episode_inputs` holds them."""

    def __init__(
        self, store_path: str, windows: Windows, cameras: tuple[int, ...], proprio: np.ndarray, actions: np.ndarray,
        revealed: np.ndarray, image_size: tuple[int, int], episode_inputs: EpisodeInputs = EpisodeInputs(),
        image_history: int | None = None,
    ):
        self.store_path = store_path
        self.windows = windows
        self.cameras = cameras
        self.proprio = proprio
        self.actions = actions
        self.revealed = revealed
        self.image_size = image_size
        self.episode_inputs = episode_inputs
        self.image_history = image_history or windows.obs_rows.shape[1]  # frames of the latest steps only
        self._store: EpisodeStore | None = None  # opened in the process that reads (each worker)

    def __len__(self) -> int:
        return len(self.windows)

    def __getitem__(self, index: int) -> dict[str, torch.Tensor]:
        obs_rows = self.windows.obs_rows[index]
        height, width = self.image_size
        image_rows = obs_rows[-self.image_history :]
        frames = np.empty((len(image_rows), len(self.cameras), 3, height, width), np.uint8)
        if self.cameras and self._store is None:
            self._store = EpisodeStore(self.store_path)
        for step, row in enumerate(image_rows):
            for slot, camera in enumerate(self.cameras):
                frames[step, slot] = self._store.frame(camera, int(row)).transpose(2, 0, 1)
        sample = {
            "revealed": torch.from_numpy(self.revealed[obs_rows][:, list(self.cameras)]),
            "proprio": torch.from_numpy(self.proprio[obs_rows]),
            "actions": torch.from_numpy(self.actions[self.windows.action_rows[index]]),
        }
        if self.cameras:
            sample["frames"] = torch.from_numpy(frames)
        episode = self.windows.episode[index]
        if self.episode_inputs.privileged is not None:
            sample["privileged"] = torch.from_numpy(self.episode_inputs.privileged[episode])
        if self.episode_inputs.aux_label is not None:
            sample["aux_label"] = torch.tensor(int(self.episode_inputs.aux_label[episode]))
        return sample


class WindowSampler(Sampler[int]):
    """Epoch-seeded sampler, rebalanced when `ratio` is set (decisive windows weighted inside their
    pool); for DDP each rank takes every world_size-th draw of the same epoch sequence, so the
    ranks see disjoint samples and the same number of them."""

    def __init__(
        self, steering: np.ndarray, ratio: float | None, seed: int, rank: int = 0, world_size: int = 1,
        decisive: np.ndarray | None = None, decisive_weight: float = 1.0,
    ):
        self.steering = np.asarray(steering, bool)
        self.ratio = ratio
        self.seed = seed
        self.rank = rank
        self.world_size = world_size
        self.epoch = 0
        self._steering_ids = np.flatnonzero(self.steering)
        self._growth_ids = np.flatnonzero(~self.steering)
        weights = np.ones(len(self.steering))
        if decisive is not None:
            weights[np.asarray(decisive, bool)] = decisive_weight
        self._steering_p = _probabilities(weights[self._steering_ids])
        self._growth_p = _probabilities(weights[self._growth_ids])

    def set_epoch(self, epoch: int) -> None:
        self.epoch = epoch

    def epoch_indices(self) -> np.ndarray:
        """Every rank's draws of this epoch, before the rank split."""
        rng = np.random.default_rng([self.seed, self.epoch])
        n = len(self.steering)
        if self.ratio is None or len(self._steering_ids) == 0 or len(self._growth_ids) == 0:
            return rng.permutation(n)
        from_steering = rng.random(n) < self.ratio
        out = rng.choice(self._growth_ids, n, p=self._growth_p)
        out[from_steering] = rng.choice(self._steering_ids, int(from_steering.sum()), p=self._steering_p)
        return out

    def __iter__(self):
        draws = self.epoch_indices()[: len(self) * self.world_size]
        return iter(draws[self.rank :: self.world_size].tolist())

    def __len__(self) -> int:
        return len(self.steering) // self.world_size


def _probabilities(weights: np.ndarray) -> np.ndarray | None:
    """Sampling probabilities from weights; None (uniform) when they are all equal."""
    if len(weights) == 0 or np.all(weights == weights[0]):
        return None
    return weights / weights.sum()


_WORKER_START = "forkserver" if "forkserver" in multiprocessing.get_all_start_methods() else "spawn"


def _worker_init(_: int) -> None:
    # Each worker decodes on one core; the training process owns the rest.
    torch.set_num_threads(1)
    cv2.setNumThreads(1)


@dataclass
class PolicyData:
    train: WindowDataset
    val: WindowDataset
    train_episodes: list[int]
    val_episodes: list[int]
    cameras: tuple[int, ...]
    camera_names: tuple[str, ...]
    image_size: tuple[int, int]
    control_hz: float
    episode_inputs: EpisodeInputs = EpisodeInputs()

    @property
    def privileged_dim(self) -> int:
        vectors = self.episode_inputs.privileged
        return 0 if vectors is None else int(vectors.shape[1])

    @property
    def aux_classes(self) -> int:
        return len(self.episode_inputs.aux_options)

    def summary(self) -> dict:
        steering = int(self.train.windows.steering.sum())
        return {
            "train_episodes": len(self.train_episodes),
            "val_episodes": len(self.val_episodes),
            "train_windows": len(self.train),
            "steering_windows": steering,
            "decisive_windows": int(self.train.windows.decisive.sum()),
            "growth_windows": len(self.train) - steering,
            "val_windows": len(self.val),
        }

    def normalizer_samples(self) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """Absolute proprio (W, T_o, 7) and actions (W, T_p, 7) of every training window, and the
        scene vectors of the training episodes (privileged policy only)."""
        windows = self.train.windows
        vectors = self.episode_inputs.privileged
        privileged = None if vectors is None else vectors[self.train_episodes]
        return self.train.proprio[windows.obs_rows], self.train.actions[windows.action_rows], privileged


def episode_inputs(episodes: list[EpisodeInfo], config: PolicyConfig) -> EpisodeInputs:
    """The scene vectors and auxiliary labels the config asks for, from each episode's info."""
    privileged = aux_label = None
    options: tuple[str, ...] = ()
    if config.data.privileged:
        vectors = [ep.info.get("scene_vector") for ep in episodes]
        missing = [i for i, v in enumerate(vectors) if v is None]
        if missing:
            raise PolicyError(f"data.privileged: episode {missing[0]} has no scene_vector (record it with `panovine sim collect`)")
        if len({len(v) for v in vectors}) > 1:
            raise PolicyError("data.privileged: the episodes' scene vectors differ in length (mixed scenes)")
        privileged = np.asarray(vectors, np.float32)
    choice = config.data.aux_choice
    if config.model.aux_loss_weight > 0:
        if choice is None:
            raise PolicyError("model.aux_loss_weight > 0 needs data.aux_choice (a scene choice, e.g. placement)")
        picked = [ep.info.get("layout", {}).get(choice) for ep in episodes]
        options = tuple(sorted({p for p in picked if p is not None}))
        if not options:
            raise PolicyError(f"data.aux_choice: no episode records the scene choice {choice!r}")
        aux_label = np.array([options.index(p) if p is not None else -1 for p in picked], np.int64)
    return EpisodeInputs(privileged, aux_label, options)


def load_policy_data(config: PolicyConfig) -> PolicyData:
    data = config.data
    if data.store is None:
        raise PolicyError("no demonstration store given (data.store, or --data PATH)")
    try:
        store = EpisodeStore(data.store)
    except StoreError as err:
        raise PolicyError(str(err)) from None
    meta = store.meta
    cameras = tuple(range(meta.num_cameras)) if data.cameras is None else data.cameras
    bad = [c for c in cameras if not 0 <= c < meta.num_cameras]
    inputs = episode_inputs(store.episodes, config)
    if bad:
        raise PolicyError(f"data.cameras: camera {bad[0]} does not exist (the store has {meta.num_cameras})")
    proprio = np.concatenate([store.lowdim("base_length")[:, None], store.lowdim("joint_angles")], axis=1).astype(np.float32)
    actions = store.lowdim("action").astype(np.float32)
    revealed = store.lowdim("camera_revealed").astype(bool)
    train_ids, val_ids = split_episodes(store.episodes, data, config.train.seed)

    def dataset(ids: list[int]) -> WindowDataset:
        windows = make_windows(store.episodes, ids, actions, config.model, data)
        return WindowDataset(str(store.path), windows, cameras, proprio, actions, revealed, meta.image_size, inputs, config.model.image_history)

    return PolicyData(
        train=dataset(train_ids),
        val=dataset(val_ids),
        train_episodes=train_ids,
        val_episodes=val_ids,
        cameras=cameras,
        camera_names=meta.camera_names,
        image_size=meta.image_size,
        control_hz=meta.control_hz,
        episode_inputs=inputs,
    )


def make_loader(dataset: WindowDataset, batch_size: int, num_workers: int, sampler: Sampler | None = None, pin_memory: bool = False) -> DataLoader:
    """Training loaders pass a WindowSampler (and drop the last partial batch); validation passes none."""
    return DataLoader(
        dataset,
        batch_size=batch_size,
        sampler=sampler,
        shuffle=False,
        drop_last=sampler is not None,
        num_workers=num_workers,
        persistent_workers=num_workers > 0,
        worker_init_fn=_worker_init if num_workers > 0 else None,
        # Not fork: a child forked from a process whose OpenCV thread pool (or zarr's I/O thread) is live
        # can deadlock on its first call into it. Workers start from a clean server process instead.
        multiprocessing_context=_WORKER_START if num_workers > 0 else None,
        pin_memory=pin_memory,
        prefetch_factor=4 if num_workers > 0 else None,
    )
