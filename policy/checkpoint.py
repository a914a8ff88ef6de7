"""Checkpoints: a directory of safetensors files and JSON, never pickles.

    config.json              format/version, the full PolicyConfig, cameras, image size, rates, progress
    model.safetensors        the trained weights, normaliser statistics included (buffers)
    ema.safetensors          the EMA weights (what evaluation and deployment use by default)
    train_state.safetensors  optimiser moments, for --resume
    train_state.json         optimiser hyper-parameters (param groups) and non-tensor state

A checkpoint is rebuilt from config.json alone (no class paths, no pretrained download) and is written
under a temporary name first, then renamed (`panovine.outputs.staged`), so a crash never leaves a
half-written checkpoint. Loading one that is damaged (a truncated or foreign safetensors file, weights of
another shape than config.json describes, a malformed config.json) is one PolicyError line naming the file.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file

from panovine.outputs import staged

from .config import ConfigError, PolicyConfig, config_from_plain
from .model import DiffusionPolicy, PolicyError

FORMAT = "panovine-policy"
VERSION = 1
WEIGHTS = "model.safetensors"
EMA_WEIGHTS = "ema.safetensors"


@dataclass(frozen=True)
class CheckpointInfo:
    config: PolicyConfig
    cameras: tuple[int, ...]  # store camera indices the policy sees, in token order
    camera_names: tuple[str, ...]  # all cameras of the store it was trained on
    image_size: tuple[int, int]  # (H, W) of the recorded frames
    control_hz: float  # recording rate; the policy runs at control_hz / frame_stride
    step: int
    epoch: int
    privileged_dim: int = 0  # length of the scene vector the privileged policy reads (0: none)
    aux_classes: int = 0  # options of the training-only auxiliary head (0: none)

    @property
    def policy_hz(self) -> float:
        return self.control_hz / self.config.data.frame_stride

    def to_json(self) -> dict:
        return {
            "format": FORMAT,
            "version": VERSION,
            "config": self.config.to_dict(),
            "cameras": list(self.cameras),
            "camera_names": list(self.camera_names),
            "image_size": list(self.image_size),
            "control_hz": self.control_hz,
            "step": self.step,
            "epoch": self.epoch,
            "privileged_dim": self.privileged_dim,
            "aux_classes": self.aux_classes,
        }

    @classmethod
    def from_json(cls, data: dict, where: str) -> "CheckpointInfo":
        if data.get("format") != FORMAT:
            raise PolicyError(f"{where}: not a PanoVine policy checkpoint (format {data.get('format')!r})")
        if data.get("version") != VERSION:
            raise PolicyError(f"{where}: checkpoint version {data.get('version')!r}, this code reads version {VERSION}")
        try:
            config = config_from_plain(data["config"])
            return cls(
                config=config,
                cameras=tuple(int(c) for c in data["cameras"]),
                camera_names=tuple(str(name) for name in data["camera_names"]),
                image_size=(int(data["image_size"][0]), int(data["image_size"][1])),
                control_hz=float(data["control_hz"]),
                step=int(data["step"]),
                epoch=int(data["epoch"]),
                privileged_dim=int(data.get("privileged_dim", 0)),
                aux_classes=int(data.get("aux_classes", 0)),
            )
        except ConfigError as err:
            raise PolicyError(f"{where}: {err}") from None
        except KeyError as err:
            raise PolicyError(f"{where}/config.json: missing {err.args[0]!r}") from None
        except (TypeError, ValueError, IndexError) as err:
            raise PolicyError(f"{where}/config.json: malformed ({err})") from None


def _state_dict(module: torch.nn.Module) -> dict[str, torch.Tensor]:
    return {k: v.detach().contiguous().cpu() for k, v in module.state_dict().items()}


def _optimizer_to_files(optimizer: torch.optim.Optimizer) -> tuple[dict[str, torch.Tensor], dict]:
    state = optimizer.state_dict()
    tensors, plain_state = {}, {}
    for index, entry in state["state"].items():
        for name, value in entry.items():
            if isinstance(value, torch.Tensor):
                tensors[f"optim.{index}.{name}"] = value.detach().contiguous().cpu()
            else:
                plain_state.setdefault(str(index), {})[name] = value
    return tensors, {"param_groups": state["param_groups"], "state": plain_state}


def _optimizer_from_files(tensors: dict[str, torch.Tensor], plain: dict) -> dict:
    state: dict[int, dict] = {}
    for key, value in tensors.items():
        if key.startswith("optim."):
            _, index, name = key.split(".", 2)
            state.setdefault(int(index), {})[name] = value
    for index, entries in plain["state"].items():
        state.setdefault(int(index), {}).update(entries)
    return {"state": state, "param_groups": plain["param_groups"]}


def save_checkpoint(
    path: Path,
    info: CheckpointInfo,
    policy: DiffusionPolicy,
    ema_policy: DiffusionPolicy | None = None,
    optimizer: torch.optim.Optimizer | None = None,
) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with staged(path, directory=True) as staging:
        (staging / "config.json").write_text(json.dumps(info.to_json(), indent=2) + "\n")
        save_file(_state_dict(policy), staging / WEIGHTS, metadata={"format": FORMAT})
        if ema_policy is not None:
            save_file(_state_dict(ema_policy), staging / EMA_WEIGHTS, metadata={"format": FORMAT})
        if optimizer is not None:
            tensors, plain = _optimizer_to_files(optimizer)
            save_file(tensors, staging / "train_state.safetensors")
            (staging / "train_state.json").write_text(json.dumps(plain) + "\n")
    return path


def read_info(path: Path) -> CheckpointInfo:
    path = Path(path)
    config_file = path / "config.json"
    if not config_file.is_file():
        raise PolicyError(f"{path}: not a checkpoint directory (no config.json)")
    try:
        data = json.loads(config_file.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise PolicyError(f"{config_file}: not valid JSON ({err})") from None
    if not isinstance(data, dict):
        raise PolicyError(f"{config_file}: not a checkpoint description (expected a JSON object)")
    return CheckpointInfo.from_json(data, str(path))


def build_policy(info: CheckpointInfo, load_pretrained: bool = False) -> DiffusionPolicy:
    return DiffusionPolicy(
        info.config, num_cameras=len(info.cameras), load_pretrained=load_pretrained,
        privileged_dim=info.privileged_dim, aux_classes=info.aux_classes,
    )


def read_tensors(file: Path) -> dict[str, torch.Tensor]:
    """Every tensor of a safetensors file; PolicyError naming the file if it is not one (truncated, foreign)."""
    try:
        return load_file(str(file))
    except SafetensorError as err:
        raise PolicyError(f"{file}: not a readable safetensors file ({str(err).splitlines()[0]}): the checkpoint "
                          "is damaged or incomplete") from None
    except OSError as err:
        raise PolicyError(f"{file}: cannot read ({err.strerror or err})") from None


def load_weights(policy: torch.nn.Module, file: Path) -> None:
    """Load `file` into `policy`; PolicyError naming the file when its tensors do not fit the model (a
    checkpoint of another shape than its config.json describes, or another model's weights)."""
    tensors = read_tensors(file)
    expected = policy.state_dict()
    reshaped = [(k, list(tensors[k].shape), list(v.shape)) for k, v in expected.items()
                if k in tensors and tensors[k].shape != v.shape]
    missing = [k for k in expected if k not in tensors]
    unexpected = [k for k in tensors if k not in expected]
    if reshaped or missing or unexpected:
        parts = []
        if reshaped:
            key, got, want = reshaped[0]
            parts.append(f"{len(reshaped)} of another shape (first {key}: {got} in the file, {want} in the model)")
        if missing:
            parts.append(f"{len(missing)} missing (first {missing[0]})")
        if unexpected:
            parts.append(f"{len(unexpected)} the model does not have (first {unexpected[0]})")
        raise PolicyError(f"{file}: its weights do not fit the model that config.json describes: " + "; ".join(parts))
    policy.load_state_dict(tensors, strict=True)


def weights_file(path: Path, use_ema: bool = True) -> Path:
    """The weights a checkpoint is evaluated with: the EMA average when asked for and present, else the
    trained weights (callers say so when the EMA was asked for: see `EMA_WEIGHTS`)."""
    path = Path(path)
    weights = path / EMA_WEIGHTS
    if not (use_ema and weights.is_file()):
        weights = path / WEIGHTS
    if not weights.is_file():
        raise PolicyError(f"{path}: checkpoint has no {weights.name}")
    return weights


def weights_note(path: Path, use_ema: bool = True) -> str | None:
    """What to tell the user when the EMA weights were asked for and the checkpoint has none."""
    used = weights_file(path, use_ema)
    if use_ema and used.name != EMA_WEIGHTS:
        return f"{path} has no {EMA_WEIGHTS}: using the raw trained weights ({used.name}) instead of their EMA average"
    return None


def load_policy(path: Path, device: str | torch.device = "cpu", use_ema: bool = True) -> tuple[DiffusionPolicy, CheckpointInfo]:
    """The policy in eval mode on `device`; EMA weights when present and asked for (`weights_file`)."""
    path = Path(path)
    info = read_info(path)
    weights = weights_file(path, use_ema)
    policy = build_policy(info)
    load_weights(policy, weights)
    return policy.to(device).eval(), info


def load_train_state(path: Path, optimizer: torch.optim.Optimizer) -> None:
    """Restore the optimiser moments saved next to the weights (training reseeds per epoch, so no RNG
    state is needed to continue exactly)."""
    path = Path(path)
    tensors = read_tensors(path / "train_state.safetensors")
    try:
        plain = json.loads((path / "train_state.json").read_text())
        optimizer.load_state_dict(_optimizer_from_files(tensors, plain))
    except (OSError, ValueError, KeyError, TypeError) as err:
        raise PolicyError(f"{path}: its optimiser state cannot be restored for --resume ({err})") from None
