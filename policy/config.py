"""Typed policy configuration: dataclasses loaded from YAML presets, with command-line overrides.

The dataclass defaults are the paper's values (BRIEF.md §5); `presets/paper.yaml` spells them out and
`presets/sim-small.yaml` shrinks the model and images so training fits 2 CPU cores. Every error names the
offending key (`train.epochs: expected an integer, got 'ten'`).
"""

from __future__ import annotations

import dataclasses
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path

from panovine.config_file import ConfigError, plain, read_yaml, yaml_value

PRESET_DIR = Path(__file__).parent / "presets"


@dataclass(frozen=True)
class EncoderConfig:
    # "cnn" is the small convolutional encoder of policy/encoders.py (trained from scratch); any other
    # name is a timm model name (with its pretrained tag).
    name: str = "vit_base_patch16_clip_224.openai"
    pretrained: bool = True
    weights_file: str | None = None  # local weights for offline machines; None = the Hugging Face hub
    image_size: int | None = None  # square input size; None = the encoder's pretrained input size (cnn: the frames')
    model_kwargs: dict = field(default_factory=dict)  # timm.create_model / ConvEncoder keyword arguments


@dataclass(frozen=True)
class ModelConfig:
    obs_history: int = 2  # T_o, observation steps at the policy rate
    # Proprioception steps the policy reads, the latest ones; None = obs_history. 1 hides the joints'
    # recent motion: with it a policy can continue a turn by copying that motion instead of looking at
    # the views that started and will end it (the "copycat" shortcut).
    proprio_history: int | None = None
    # Camera frame steps the policy encodes, the latest ones; None = obs_history. 1 halves the encoder's
    # work (and hides the views' own motion, the same shortcut through the images).
    image_history: int | None = None
    # Sines and cosines of the normalised proprioception at F frequencies (pi * 2^0 .. pi * 2^(F-1)) beside
    # the channels themselves, before the proprioception token's projection; 0 = the channels alone. In
    # [-1, 1] a course body of 1.2 m and one of 1.56 m (where the first turn begins) differ by 0.14; at
    # F = 8 the finest features repeat every 4 cm of body. On the course F = 8 cut the privileged bound's
    # falls into the gap from 47 to 11 of 120 (policy/README, "Fourier features of the proprioception").
    proprio_fourier: int = 0
    action_horizon: int = 8  # T_p, predicted action steps at the policy rate
    # T_a: policy ticks each predicted chunk is followed before the next prediction, in evaluation and
    # deployment (their --execute-steps overrides it); None = the whole chunk. A policy asked again
    # halfway can drop a turn half done (policy/README: course 7/20 following all 8 steps, 4/20 following 4).
    execute_steps: int | None = None
    emb_dim: int = 768
    depth: int = 7
    heads: int = 8
    attn_dropout: float = 0.1
    camera_embedding: bool = True  # learned per-camera embedding added to each view token
    mask_unrevealed: bool = False  # cross-attention ignores cameras that are not yet everted
    grad_checkpointing: bool = False  # recompute encoder and decoder activations in backward (GPU memory)
    # Joint targets predicted relative to the latest joint angles (the paper) or as absolute angles; the
    # base length is always relative.
    joint_actions: str = "relative"
    # Training only: weight of an auxiliary loss that predicts the episode's `data.aux_choice` option
    # (e.g. the reach target's placement) from the view features; 0 = off. Its label is never needed at
    # inference (see aux_token for the one use of the head there).
    aux_loss_weight: float = 0.0
    # The auxiliary head's belief (its softmax over the options, gradient stopped) joins the decoder's
    # observation tokens, so that the actions can follow the choice the views show; the head then runs
    # at inference too, on the latest views (never on a label). Needs aux_loss_weight > 0.
    aux_token: bool = False
    encoder: EncoderConfig = field(default_factory=EncoderConfig)

    @property
    def steps_executed(self) -> int:
        """T_a: the ticks each chunk is followed (`execute_steps`, or the whole chunk)."""
        return self.action_horizon if self.execute_steps is None else self.execute_steps


@dataclass(frozen=True)
class DiffusionConfig:
    train_steps: int = 50
    inference_steps: int = 16
    beta_schedule: str = "squaredcos_cap_v2"
    prediction_type: str = "epsilon"
    # "trailing" starts denoising at t = train_steps - 1 (pure noise). diffusers' default "leading" would
    # start at t = 45 of 50 for 16 steps; see model.inference_timesteps.
    timestep_spacing: str = "trailing"
    input_perturbation: float = 0.1
    clip_sample: bool = True


@dataclass(frozen=True)
class AugmentConfig:
    brightness: float = 0.3
    contrast: float = 0.4
    saturation: float = 0.5
    hue: float = 0.08  # fraction of a full hue turn
    camera_dropout: float = 0.1  # probability that a camera is black for a whole training window
    shift: float = 0.0  # random translation of each image by up to this fraction of its side (edges repeated)


@dataclass(frozen=True)
class DataConfig:
    store: str | None = None  # demonstration store (zarr directory)
    frame_stride: int = 3  # recordings at 15 Hz, policy at 5 Hz
    cameras: tuple[int, ...] | None = None  # camera indices the policy sees; None = all
    val_fraction: float = 0.1  # held-out episodes for the validation loss
    only_successful: bool = True
    rebalance_ratio: float | None = 0.5  # share of steering windows per epoch; None = no rebalancing
    steering_threshold: float = 0.02  # rad: a joint target moving more than this over the horizon = steering
    # Decision oversampling: a steering window whose joint targets were still at rest over its
    # observations (the window where a turn begins) is drawn this many times as often as the others.
    decisive_weight: float = 1.0
    aux_choice: str | None = None  # scene choice whose option the auxiliary loss predicts (model.aux_loss_weight)
    # The privileged upper bound: the policy reads the episode's scene vector (choices, offsets, object
    # positions) instead of any camera. Never set for a vision policy: its input is the point of the row.
    privileged: bool = False
    num_workers: int = 4


@dataclass(frozen=True)
class TrainConfig:
    epochs: int = 500
    max_steps: int | None = None  # stop after this many optimiser steps; the LR schedule still spans all epochs
    batch_size: int = 32  # per process (under torchrun the global batch is this times the process count)
    lr: float = 3e-4
    backbone_lr: float = 3e-5
    weight_decay: float = 1e-6
    betas: tuple[float, float] = (0.95, 0.999)
    warmup_steps: int = 2000
    ema_power: float = 0.75
    ema_max_decay: float = 0.9999
    seed: int = 0
    bf16: bool = True  # autocast where the device computes bfloat16 natively (training.native_bf16)
    val_every_epochs: int = 10
    checkpoint_every_epochs: int = 50


@dataclass(frozen=True)
class PolicyConfig:
    model: ModelConfig = field(default_factory=ModelConfig)
    diffusion: DiffusionConfig = field(default_factory=DiffusionConfig)
    augment: AugmentConfig = field(default_factory=AugmentConfig)
    data: DataConfig = field(default_factory=DataConfig)
    train: TrainConfig = field(default_factory=TrainConfig)

    def to_dict(self) -> dict:
        return to_plain(self)


def to_plain(value):
    """Dataclasses -> dicts, tuples -> lists: what YAML and JSON hold."""
    if dataclasses.is_dataclass(value):
        return {f.name: to_plain(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, (tuple, list)):
        return [to_plain(v) for v in value]
    if isinstance(value, dict):
        return {k: to_plain(v) for k, v in value.items()}
    return value


def _type_name(tp) -> str:
    return getattr(tp, "__name__", str(tp))


def _convert(tp, value, key: str):
    """Check/convert one YAML value against a type hint; errors name the key."""
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = typing.get_args(tp)
        if value is None and type(None) in args:
            return None
        (inner,) = [a for a in args if a is not type(None)]
        return _convert(inner, value, key)
    if dataclasses.is_dataclass(tp):
        return from_dict(tp, value, key)
    if origin is tuple:
        args = typing.get_args(tp)
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{key}: expected a list, got {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(args[0], v, f"{key}[{i}]") for i, v in enumerate(value))
        if len(value) != len(args):
            raise ConfigError(f"{key}: expected a list of {len(args)} values, got {len(value)}")
        return tuple(_convert(a, v, f"{key}[{i}]") for i, (a, v) in enumerate(zip(args, value)))
    if tp is dict or origin is dict:
        if not isinstance(value, dict):
            raise ConfigError(f"{key}: expected a mapping, got {value!r}")
        return dict(value)
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{key}: expected true or false, got {value!r}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{key}: expected an integer, got {value!r}")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{key}: expected a number, got {value!r}")
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{key}: expected a string, got {value!r}")
        return value
    raise ConfigError(f"{key}: unsupported type {_type_name(tp)}")  # a programming error, named anyway


def from_dict(cls, data, prefix: str = ""):
    """Build dataclass `cls` from a mapping; missing keys keep their defaults, unknown keys are errors."""
    where = prefix or "config"
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(f"{where}: expected a mapping, got {data!r}")
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown:
        key = f"{prefix}.{unknown[0]}" if prefix else unknown[0]
        raise ConfigError(f"{key}: unknown key (known: {', '.join(sorted(names))})")
    values = {}
    for name, value in data.items():
        key = f"{prefix}.{name}" if prefix else name
        values[name] = _convert(hints[name], value, key)
    config = cls(**values)
    _validate(config, prefix)
    return config


def _validate(config, prefix: str) -> None:
    """Range checks that types alone cannot express."""

    def need(ok: bool, name: str, what: str) -> None:
        if not ok:
            key = f"{prefix}.{name}" if prefix else name
            raise ConfigError(f"{key}: {what}, got {getattr(config, name)!r}")

    if isinstance(config, ModelConfig):
        need(config.obs_history >= 1, "obs_history", "must be at least 1")
        need(config.action_horizon >= 1, "action_horizon", "must be at least 1")
        need(config.execute_steps is None or 1 <= config.execute_steps <= config.action_horizon, "execute_steps", "must be in 1..action_horizon or null")
        need(config.emb_dim > 0 and config.emb_dim % config.heads == 0, "emb_dim", "must be a positive multiple of heads")
        need(config.depth >= 1, "depth", "must be at least 1")
        need(0.0 <= config.attn_dropout < 1.0, "attn_dropout", "must be in [0, 1)")
        need(config.joint_actions in ("relative", "absolute"), "joint_actions", "must be relative or absolute")
        need(config.proprio_history is None or 1 <= config.proprio_history <= config.obs_history, "proprio_history", "must be in 1..obs_history or null")
        need(config.image_history is None or 1 <= config.image_history <= config.obs_history, "image_history", "must be in 1..obs_history or null")
        need(config.aux_loss_weight >= 0.0, "aux_loss_weight", "must be >= 0")
        need(0 <= config.proprio_fourier <= 16, "proprio_fourier", "must be in 0..16")
        need(not config.aux_token or config.aux_loss_weight > 0.0, "aux_token", "needs aux_loss_weight > 0 (the head it reads is trained by that loss)")
    elif isinstance(config, DiffusionConfig):
        need(1 <= config.inference_steps <= config.train_steps, "inference_steps", "must be in [1, train_steps]")
        need(config.timestep_spacing in ("leading", "trailing", "linspace"), "timestep_spacing", "must be leading, trailing or linspace")
        need(config.prediction_type in ("epsilon", "sample", "v_prediction"), "prediction_type", "must be epsilon, sample or v_prediction")
        need(config.input_perturbation >= 0.0, "input_perturbation", "must be >= 0")
    elif isinstance(config, AugmentConfig):
        need(0.0 <= config.camera_dropout < 1.0, "camera_dropout", "must be in [0, 1)")
        need(0.0 <= config.hue <= 0.5, "hue", "must be in [0, 0.5]")
        need(0.0 <= config.shift < 0.5, "shift", "must be in [0, 0.5)")
        for name in ("brightness", "contrast", "saturation"):
            need(0.0 <= getattr(config, name) < 1.0, name, "must be in [0, 1)")
    elif isinstance(config, DataConfig):
        need(config.frame_stride >= 1, "frame_stride", "must be at least 1")
        need(0.0 <= config.val_fraction < 1.0, "val_fraction", "must be in [0, 1)")
        need(config.rebalance_ratio is None or 0.0 < config.rebalance_ratio < 1.0, "rebalance_ratio", "must be in (0, 1) or null")
        need(config.cameras is None or len(set(config.cameras)) == len(config.cameras), "cameras", "must be a list of distinct indices ([] = proprioception only) or null")
        need(config.decisive_weight >= 1.0, "decisive_weight", "must be >= 1")
        need(not (config.privileged and config.cameras != ()), "privileged", "needs data.cameras=[] (the privileged policy sees no camera)")
        need(config.num_workers >= 0, "num_workers", "must be >= 0")
    elif isinstance(config, TrainConfig):
        need(config.epochs >= 1, "epochs", "must be at least 1")
        need(0 <= config.seed < 2**32, "seed", "must be a whole number in 0..2^32-1")
        need(config.max_steps is None or config.max_steps >= 1, "max_steps", "must be at least 1 or null")
        need(config.batch_size >= 1, "batch_size", "must be at least 1")
        need(config.warmup_steps >= 0, "warmup_steps", "must be >= 0")
        need(0.0 < config.ema_max_decay < 1.0, "ema_max_decay", "must be in (0, 1)")
        need(config.val_every_epochs >= 1, "val_every_epochs", "must be at least 1")
        need(config.checkpoint_every_epochs >= 1, "checkpoint_every_epochs", "must be at least 1")


def preset_names() -> list[str]:
    return sorted(p.stem for p in PRESET_DIR.glob("*.yaml"))


def apply_override(data: dict, assignment: str) -> None:
    """Apply `a.b.c=value` (value parsed as YAML) to a nested mapping in place."""
    key, sep, raw = assignment.partition("=")
    key = key.strip()
    if not sep or not key:
        raise ConfigError(f"override {assignment!r}: expected KEY=VALUE, e.g. train.epochs=10")
    value = yaml_value(raw, f"--set {key}")  # read as the preset files are (1e-4 is a number)
    node = data
    parts = key.split(".")
    for i, part in enumerate(parts[:-1]):
        child = node.setdefault(part, {})
        if not isinstance(child, dict):
            raise ConfigError(f"{'.'.join(parts[: i + 1])}: is a value, not a section")
        node = child
    node[parts[-1]] = value


def load_config(preset: str | Path = "paper", overrides: typing.Sequence[str] = ()) -> PolicyConfig:
    """A preset name (see presets/) or a YAML file path, then `key=value` overrides, validated."""
    path = Path(preset)
    if not path.suffix:
        path = PRESET_DIR / f"{preset}.yaml"
        if not path.is_file():
            raise ConfigError(f"preset {preset!r} does not exist (available: {', '.join(preset_names())})")
    elif not path.is_file():
        raise ConfigError(f"config file {str(path)!r} does not exist")
    data = plain(read_yaml(path).data) or {}  # the project's YAML reader: duplicate keys refused, lines named
    for assignment in overrides:
        apply_override(data, assignment)
    return from_dict(PolicyConfig, data)


def with_overrides(config: PolicyConfig, overrides: typing.Sequence[str]) -> PolicyConfig:
    """`config` with `key=value` overrides applied and validated again."""
    data = config.to_dict()
    for assignment in overrides:
        apply_override(data, assignment)
    return from_dict(PolicyConfig, data)


def config_from_plain(data: dict) -> PolicyConfig:
    """The inverse of PolicyConfig.to_dict (checkpoints store the config as JSON)."""
    return from_dict(PolicyConfig, data)
