"""The diffusion-transformer policy: observation encoder, DiT denoiser and the DDIM noise schedule.

Observation tokens, per history step: one token per camera (the view embedding of an encoder shared by
all cameras: the CLS token of a timm ViT, or the keypoints of the small CNN of `encoders.py`, projected
to the model width, plus an optional learned per-camera embedding) and one proprioception token
(absolute and relative channels, `relative.proprio_features`, normalised, with their sines and
cosines at `model.proprio_fourier` octaves if set), each plus a learned history-step
embedding. A time token (sinusoidal timestep embedding through an MLP) joins them. The denoiser is a
pre-norm transformer decoder over the T_p action tokens that cross-attends to those observation tokens
and predicts the noise (epsilon).

A policy with no camera (`data.cameras=[]`) is the proprioception-only lower bound; the privileged
upper bound (`data.privileged`) adds one token of the episode's scene vector and sees no camera.
Black frames (hidden, dead or dropped cameras) all share one encoder pass: they are the same image.
The auxiliary head (`model.aux_loss_weight`) classifies a scene choice from the latest step's view
embeddings, camera by camera, so that the encoder is rewarded for seeing the target; its label is used
only in training. With `model.aux_token` its belief (softmax, gradient stopped) is one more observation
token, computed from the views at inference as in training.

Noise schedule: diffusers `DDIMScheduler`, squared-cosine betas, 50 training steps. Inference takes 16
steps with `timestep_spacing="trailing"`, visiting t = 49, 46, 43, 40, 37, 33, 30, 27, 24, 21, 18, 15, 11,
8, 5, 2 (`inference_timesteps`), so denoising starts from pure noise at the last training step (the
"leading" default would start at t = 45 and end at 0). diffusers' DDIM step always goes to t - 3 (= 50 // 16)
and the last step lands on the clean sample (alpha = 1).

Pretrained weights: the paper preset loads CLIP ViT-B/16 from `encoder.weights_file` (timm's
`pretrained_cfg_overlay=dict(file=...)`) or from the Hugging Face hub; if neither works, `PolicyError`
says what to do. A checkpoint is rebuilt with `load_pretrained=False` since its own weights follow.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import timm
import torch
import torch.nn.functional as F
from diffusers import DDIMScheduler
from torch import nn
from torch.utils.checkpoint import checkpoint

from panovine.errors import UserError
from panovine.robot import ACTION_DIM

from . import relative
from .config import DiffusionConfig, EncoderConfig, PolicyConfig
from .encoders import ConvEncoder
from .images import ImagePipeline
from .normalizer import RangeNormalizer

CNN_ENCODER = "cnn"
# A spool target this far from the odometer is more than a chunk of growth could cover: a store that
# holds such targets (a rewind round's way backs once held targets 3.5 m below) stretches the action
# normaliser's length range until growing and holding differ by a few hundredths (policy/README, "A way
# back the action normaliser could not hold"). Training warns of them.
FAR_LENGTH_TARGET_M = 1.0
_CNN_MEAN_STD = (0.5, 0.5, 0.5), (0.5, 0.5, 0.5)  # from scratch: map [0, 1] to [-1, 1]


class PolicyError(UserError, RuntimeError):
    """A problem the user can fix (missing weights, wrong data); one clear line."""


def make_scheduler(config: DiffusionConfig) -> DDIMScheduler:
    return DDIMScheduler(
        num_train_timesteps=config.train_steps,
        beta_schedule=config.beta_schedule,
        prediction_type=config.prediction_type,
        timestep_spacing=config.timestep_spacing,
        clip_sample=config.clip_sample,
        set_alpha_to_one=True,
        steps_offset=0,
    )


def inference_timesteps(config: DiffusionConfig) -> list[int]:
    """The timesteps the sampler visits, in order."""
    scheduler = make_scheduler(config)
    scheduler.set_timesteps(config.inference_steps)
    return [int(t) for t in scheduler.timesteps]


def create_backbone(config: EncoderConfig, load_pretrained: bool) -> tuple[nn.Module, int, tuple, tuple]:
    """The image encoder (a timm model with its classifier removed, returning the pooled CLS token, or
    the small CNN), its square input size and the normalisation mean/std (a timm model's own pretrained
    config)."""
    if config.name == CNN_ENCODER:
        if config.image_size is None:
            raise PolicyError("model.encoder.image_size: the cnn encoder needs a square input size (e.g. 64)")
        try:
            encoder = ConvEncoder(**{k: tuple(v) if isinstance(v, list) else v for k, v in config.model_kwargs.items()})
        except (TypeError, ValueError) as err:
            raise PolicyError(f"model.encoder.model_kwargs: {err}") from None
        return encoder, config.image_size, *_CNN_MEAN_STD
    if not timm.is_model(config.name):
        raise PolicyError(f"model.encoder.name: timm has no model {config.name!r}")
    kwargs = dict(config.model_kwargs)
    kwargs["num_classes"] = 0
    if config.image_size is not None:
        kwargs["img_size"] = config.image_size
    pretrained = config.pretrained and load_pretrained
    if pretrained and config.weights_file is not None:
        weights = Path(config.weights_file).expanduser()
        if not weights.is_file():
            raise PolicyError(
                f"encoder weights file {str(weights)!r} does not exist "
                f"(model.encoder.weights_file; copy the timm weights of {config.name} there)"
            )
        kwargs["pretrained_cfg_overlay"] = dict(file=str(weights))
    try:
        backbone = timm.create_model(config.name, pretrained=pretrained, **kwargs)
    except Exception as err:  # timm/hub raise many kinds (offline, missing file, bad checkpoint)
        if not pretrained:
            raise
        where = f"file {config.weights_file!r}" if config.weights_file else "the Hugging Face hub"
        raise PolicyError(
            f"could not load pretrained weights for {config.name} from {where} ({type(err).__name__}: "
            f"{str(err).splitlines()[0] if str(err) else ''}); offline machines need "
            f"model.encoder.weights_file=PATH, or model.encoder.pretrained=false for random weights"
        ) from None
    data_config = backbone.pretrained_cfg
    size = config.image_size or int(data_config["input_size"][-1])
    return backbone, size, tuple(data_config["mean"]), tuple(data_config["std"])


class SinusoidalEmbedding(nn.Module):
    def __init__(self, dim: int):
        super().__init__()
        self.dim = dim

    def forward(self, t: torch.Tensor) -> torch.Tensor:
        half = self.dim // 2
        freqs = torch.exp(-math.log(10000.0) * torch.arange(half, device=t.device, dtype=torch.float32) / max(half - 1, 1))
        angles = t.float()[:, None] * freqs[None, :]
        return torch.cat([angles.sin(), angles.cos()], dim=-1)


def fourier_features(x: torch.Tensor, frequencies: int) -> torch.Tensor:
    """(..., F_in) -> (..., F_in * (1 + 2 * frequencies)): x, then sin and cos of pi * 2^k * x for each
    k < frequencies (`model.proprio_fourier`); x itself when frequencies is 0."""
    if not frequencies:
        return x
    angles = x[..., None] * (math.pi * 2.0 ** torch.arange(frequencies, device=x.device, dtype=x.dtype))
    return torch.cat([x, angles.sin().flatten(-2), angles.cos().flatten(-2)], dim=-1)


class DiffusionPolicy(nn.Module):
    """Batch layout (what the data loader yields and the runner builds):
    frames (B, T_o, C, 3, H, W) uint8 RGB, revealed (B, T_o, C) bool, proprio (B, T_o, 7) absolute,
    actions (B, T_p, 7) absolute targets (training only). C = number of cameras the policy sees."""

    def __init__(self, config: PolicyConfig, num_cameras: int, load_pretrained: bool = True, privileged_dim: int = 0, aux_classes: int = 0):
        super().__init__()
        self.config = config
        model = config.model
        self.num_cameras = num_cameras
        self.obs_history = model.obs_history
        self.action_horizon = model.action_horizon
        self.joints_relative = model.joint_actions == "relative"
        self.proprio_history = model.proprio_history or model.obs_history
        self.image_history = model.image_history or model.obs_history
        width = model.emb_dim

        self.backbone = self.images = self.view_proj = None
        if num_cameras:
            self.backbone, input_size, mean, std = create_backbone(model.encoder, load_pretrained)
            if model.grad_checkpointing:
                self.backbone.set_grad_checkpointing(True)
            self.images = ImagePipeline(input_size, mean, std, config.augment)
            self.view_proj = nn.Linear(self.backbone.num_features, width)
        self.privileged_proj = nn.Linear(privileged_dim, width) if privileged_dim else None
        self.privileged_normalizer = RangeNormalizer(privileged_dim) if privileged_dim else None
        # Per camera, so that which view sees the target (left or right of the body) reaches the head.
        self.aux_head = nn.Linear(num_cameras * width, aux_classes) if aux_classes and num_cameras else None
        self.aux_token_proj = nn.Linear(aux_classes, width) if model.aux_token and self.aux_head is not None else None
        self.proprio_fourier = model.proprio_fourier
        self.proprio_proj = nn.Linear(relative.PROPRIO_FEATURES * (1 + 2 * model.proprio_fourier), width)
        self.camera_emb = nn.Parameter(torch.zeros(num_cameras, width)) if model.camera_embedding and num_cameras else None
        self.history_emb = nn.Parameter(torch.zeros(model.obs_history, width))
        self.time_mlp = nn.Sequential(SinusoidalEmbedding(width), nn.Linear(width, 4 * width), nn.GELU(), nn.Linear(4 * width, width))
        self.action_in = nn.Linear(ACTION_DIM, width)
        self.action_pos = nn.Parameter(torch.zeros(model.action_horizon, width))
        self.memory_norm = nn.LayerNorm(width)
        self.layers = nn.ModuleList(
            nn.TransformerDecoderLayer(
                width, model.heads, 4 * width, dropout=model.attn_dropout, activation="gelu", batch_first=True, norm_first=True
            )
            for _ in range(model.depth)
        )
        self.out_norm = nn.LayerNorm(width)
        self.head = nn.Linear(width, ACTION_DIM)
        self.obs_normalizer = RangeNormalizer(relative.PROPRIO_FEATURES)
        self.action_normalizer = RangeNormalizer(ACTION_DIM)
        for p in (self.camera_emb, self.history_emb, self.action_pos):
            if p is not None:
                nn.init.normal_(p, std=0.02)

        self.scheduler = make_scheduler(config.diffusion)
        self.scheduler.set_timesteps(config.diffusion.inference_steps)
        self._grad_checkpointing = model.grad_checkpointing

    # --- observation encoding -------------------------------------------------------------------
    def encode_frames(self, frames: torch.Tensor, keep: torch.Tensor | None = None, generator: torch.Generator | None = None) -> torch.Tensor:
        """(..., 3, H, W) uint8 -> (..., D_enc) view embeddings. `keep` (training): False = black frame.
        Every black frame gets the embedding of one black image, computed once."""
        lead = frames.shape[:-3]
        flat = frames.reshape(-1, *frames.shape[-3:])
        lit = flat.flatten(1).amax(dim=1) > 0
        if keep is not None:
            lit &= keep.expand(lead).reshape(-1)
        black = self.backbone(self.images(torch.zeros_like(flat[:1])))
        if not lit.any():
            return black.expand(flat.shape[0], -1).reshape(*lead, -1)
        seen = self.backbone(self.images(flat[lit], None, generator))
        features = black.expand(flat.shape[0], -1).clone() if not lit.all() else torch.empty_like(black.expand(flat.shape[0], -1))
        features[lit] = seen.to(features.dtype)
        return features.reshape(*lead, -1)

    def observation_tokens(
        self, frame_features: torch.Tensor | None, proprio: torch.Tensor, revealed: torch.Tensor, privileged: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor | None]:
        """frame_features (B, I, C, D_enc) of the latest I = image_history steps (None without cameras),
        proprio (B, T_o, 7) absolute, revealed (B, T_o, C), privileged (B, P) -> tokens
        (B, I * C + K [+ 1], D), K the proprio steps read, and a key padding mask (True = ignore) when
        masking unrevealed cameras."""
        batch, steps = proprio.shape[:2]
        recent = proprio[:, -self.proprio_history :]
        obs = fourier_features(self.obs_normalizer.normalize(relative.proprio_features(recent)), self.proprio_fourier)
        parts = [self.proprio_proj(obs) + self.history_emb[None, -self.proprio_history :]]
        ignore = [torch.zeros(batch, self.proprio_history, dtype=torch.bool, device=proprio.device)]
        if self.num_cameras:
            views = self.view_proj(frame_features) + self.history_emb[None, -self.image_history :, None]
            if self.camera_emb is not None:
                views = views + self.camera_emb[None, None]
            parts.insert(0, views.reshape(batch, self.image_history * self.num_cameras, -1))
            ignore.insert(0, ~revealed[:, -self.image_history :].bool().reshape(batch, -1))
        single = []  # one token each, always attended to
        if self.aux_token_proj is not None:
            belief = self.aux_logits(frame_features[:, -1], revealed[:, -1]).softmax(dim=-1).detach()
            single.append(self.aux_token_proj(belief))
        if self.privileged_proj is not None:
            if privileged is None:
                raise PolicyError("this policy is the privileged upper bound: it needs the scene vector")
            single.append(self.privileged_proj(self.privileged_normalizer.normalize(privileged)))
        if single:
            parts.append(torch.stack(single, dim=1))
            ignore.append(torch.zeros(batch, len(single), dtype=torch.bool, device=proprio.device))
        tokens = torch.cat(parts, dim=1)
        if not (self.config.model.mask_unrevealed and self.num_cameras):
            return tokens, None
        return tokens, torch.cat(ignore, dim=1)

    # --- denoiser -------------------------------------------------------------------------------
    def denoise(self, noisy: torch.Tensor, timesteps: torch.Tensor, tokens: torch.Tensor, ignore: torch.Tensor | None) -> torch.Tensor:
        """Predict the noise in `noisy` (B, T_p, 7) at `timesteps` (B,) given observation tokens."""
        time_token = self.time_mlp(timesteps)[:, None]
        memory = self.memory_norm(torch.cat([time_token, tokens], dim=1))
        if ignore is not None:
            ignore = torch.cat([torch.zeros_like(ignore[:, :1]), ignore], dim=1)
        x = self.action_in(noisy) + self.action_pos[None]
        for layer in self.layers:
            if self._grad_checkpointing and self.training:
                x = checkpoint(layer, x, memory, None, None, None, ignore, use_reentrant=False)
            else:
                x = layer(x, memory, memory_key_padding_mask=ignore)
        return self.head(self.out_norm(x))

    # --- training -------------------------------------------------------------------------------
    def forward(self, batch: dict[str, torch.Tensor], generator: torch.Generator | None = None) -> torch.Tensor:
        """The training loss (the denoiser's MSE, plus the weighted auxiliary loss in training) on one batch;
        `generator` makes the noise reproducible."""
        proprio, actions = batch["proprio"], batch["actions"]
        size = proprio.shape[0]
        features = None
        if self.num_cameras:
            frames = batch["frames"]
            keep = self.images.camera_dropout_mask(size, self.num_cameras, frames.device, generator)[:, None] if self.training else None
            features = self.encode_frames(frames, keep, generator)
        tokens, ignore = self.observation_tokens(features, proprio, batch["revealed"], batch.get("privileged"))
        target = self.action_normalizer.normalize(relative.actions_to_relative(actions, relative.reference(proprio), self.joints_relative))
        noise = torch.randn(target.shape, generator=generator, device=target.device)
        perturbation = torch.randn(target.shape, generator=generator, device=target.device)
        timesteps = torch.randint(0, self.scheduler.config.num_train_timesteps, (size,), generator=generator, device=target.device)
        # Input perturbation: the input carries slightly more noise than the target says (Ning et al.).
        noisy = self.scheduler.add_noise(target, noise + self.config.diffusion.input_perturbation * perturbation, timesteps)
        loss = F.mse_loss(self.denoise(noisy, timesteps, tokens, ignore), self._denoiser_target(target, noise, timesteps))
        if self.training and self.aux_head is not None:
            loss = loss + self.config.model.aux_loss_weight * self.aux_loss(features, batch["revealed"], batch["aux_label"])
        return loss

    def _denoiser_target(self, clean: torch.Tensor, noise: torch.Tensor, timesteps: torch.Tensor) -> torch.Tensor:
        """What the denoiser is trained to output (diffusion.prediction_type): the noise, the clean chunk, or v."""
        kind = self.config.diffusion.prediction_type
        if kind == "epsilon":
            return noise
        if kind == "sample":
            return clean
        return self.scheduler.get_velocity(clean, noise, timesteps)

    def aux_logits(self, view_features: torch.Tensor, revealed: torch.Tensor) -> torch.Tensor:
        """The auxiliary head's logits (B, options) from one step's view embeddings (B, C, D_enc), camera
        by camera (hidden cameras zeroed by `revealed` (B, C))."""
        views = self.view_proj(view_features)
        if self.camera_emb is not None:
            views = views + self.camera_emb[None]
        views = views * revealed.to(views.dtype)[..., None]
        return self.aux_head(views.flatten(1))

    def aux_loss(self, features: torch.Tensor, revealed: torch.Tensor, labels: torch.Tensor) -> torch.Tensor:
        """Cross-entropy of the scene choice predicted from the latest step's view embeddings (label -1:
        unknown, ignored)."""
        logits = self.aux_logits(features[:, -1], revealed[:, -1])
        if bool((labels >= 0).any()):
            return F.cross_entropy(logits, labels, ignore_index=-1)
        return logits.sum() * 0.0

    # --- inference ------------------------------------------------------------------------------
    @torch.no_grad()
    def predict_actions(
        self, frame_features: torch.Tensor | None, proprio: torch.Tensor, revealed: torch.Tensor,
        generator: torch.Generator | None = None, privileged: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Absolute action chunk (B, T_p, 7) from encoded frames (B, T_o, C, D_enc) and proprio (B, T_o, 7)."""
        tokens, ignore = self.observation_tokens(frame_features, proprio, revealed, privileged)
        batch = proprio.shape[0]
        x = torch.randn((batch, self.action_horizon, ACTION_DIM), generator=generator, device=proprio.device)
        for t in self.scheduler.timesteps:
            predicted = self.denoise(x, t.expand(batch).to(proprio.device), tokens, ignore)
            x = self.scheduler.step(predicted, int(t), x).prev_sample
        rel = self.action_normalizer.unnormalize(x)
        return relative.actions_to_absolute(rel, relative.reference(proprio), self.joints_relative)

    def fit_normalizers(self, proprio_windows: np.ndarray, action_windows: np.ndarray, privileged: np.ndarray | None = None) -> list[str]:
        """Fit once on all training windows: proprio (N, T_o, 7) and actions (N, T_p, 7), absolute, and
        the privileged policy's scene vectors (M, P). Returns warnings about the data (none: all well)."""
        self.obs_normalizer.fit(relative.proprio_features(np.asarray(proprio_windows)[:, -self.proprio_history :]))
        actions = relative.actions_to_relative(action_windows, relative.reference(proprio_windows), self.joints_relative)
        self.action_normalizer.fit(actions)
        if self.privileged_normalizer is not None:
            self.privileged_normalizer.fit(privileged)
        lead = actions[..., 0]
        far = np.abs(lead) > FAR_LENGTH_TARGET_M
        if not far.any():
            return []
        return [f"{int(far.sum())} of {far.size} spool targets lie more than {FAR_LENGTH_TARGET_M} m from the odometer "
                f"(from {lead.min():+.2f} to {lead.max():+.2f} m): the action normaliser maps that whole span onto "
                "[-1, 1], which squeezes growing and holding together; look for the episodes that command them"]

    def parameter_groups(self) -> tuple[list[nn.Parameter], list[nn.Parameter]]:
        """(backbone parameters, everything else): they train at different learning rates."""
        backbone = [p for p in self.backbone.parameters() if p.requires_grad] if self.backbone is not None else []
        backbone_ids = {id(p) for p in backbone}
        rest = [p for p in self.parameters() if p.requires_grad and id(p) not in backbone_ids]
        return backbone, rest
