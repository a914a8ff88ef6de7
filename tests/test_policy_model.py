"""Policy model parts: config, relative representation, image pipeline, DiT, DDIM, EMA, LR, checkpoints."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from panovine.policy import relative
from panovine.policy.checkpoint import CheckpointInfo, load_policy, load_train_state, save_checkpoint
from panovine.policy.config import ConfigError, PolicyConfig, config_from_plain, load_config
from panovine.policy.ema import EMA, ema_decay
from panovine.policy.model import DiffusionPolicy, PolicyError, fourier_features, inference_timesteps
from panovine.policy.optim import lr_factor, make_optimizer, set_learning_rates
from policy_support import TINY_MODEL


def tiny_config(*extra: str) -> PolicyConfig:
    return load_config("sim-small", [*TINY_MODEL, *extra])


def random_batch(batch=2, cameras=19, size=24, seed=0):
    g = torch.Generator().manual_seed(seed)
    return {
        "frames": torch.randint(0, 256, (batch, 2, cameras, 3, size, size), dtype=torch.uint8, generator=g),
        "revealed": torch.rand(batch, 2, cameras, generator=g) > 0.3,
        "proprio": torch.randn(batch, 2, 7, generator=g),
        "actions": torch.randn(batch, 8, 7, generator=g),
    }


def fitted_policy(config=None, cameras=19) -> DiffusionPolicy:
    torch.manual_seed(0)
    policy = DiffusionPolicy(config or tiny_config(), num_cameras=cameras)
    batch = random_batch(4, cameras)
    policy.fit_normalizers(batch["proprio"].numpy(), batch["actions"].numpy())
    return policy


# --- config -------------------------------------------------------------------------------------


def test_presets_load_and_paper_values():
    paper = load_config("paper")
    assert paper.model.emb_dim == 768 and paper.model.depth == 7 and paper.model.heads == 8
    assert paper.model.encoder.name == "vit_base_patch16_clip_224.openai"
    assert paper.train.betas == (0.95, 0.999) and paper.train.warmup_steps == 2000
    assert paper.diffusion.train_steps == 50 and paper.diffusion.inference_steps == 16
    assert paper == PolicyConfig()  # the YAML spells out the dataclass defaults
    small = load_config("sim-small", ["train.epochs=3", "data.cameras=[0]", "data.rebalance_ratio=null"])
    assert small.train.epochs == 3 and small.data.cameras == (0,) and small.data.rebalance_ratio is None
    assert config_from_plain(small.to_dict()) == small


@pytest.mark.parametrize(
    "override, message",
    [
        ("train.epochs=ten", "train.epochs: expected an integer"),
        ("model.encoder.colour=1", "model.encoder.colour: unknown key"),
        ("data.rebalance_ratio=1.5", "data.rebalance_ratio: must be in (0, 1)"),
        ("train.betas=[0.9]", "train.betas: expected a list of 2 values"),
        ("model.emb_dim=102", "model.emb_dim: must be a positive multiple of heads"),
        ("train", "expected KEY=VALUE"),
        ("diffusion.prediction_type=x0", "diffusion.prediction_type: must be epsilon, sample or v_prediction"),
        ("model.proprio_fourier=17", "model.proprio_fourier: must be in 0..16"),
    ],
)
def test_config_errors_name_the_key(override, message):
    with pytest.raises(ConfigError, match=message.replace("(", r"\(").replace(")", r"\)")):
        load_config("sim-small", [override])


def test_unknown_preset_lists_the_known_ones():
    with pytest.raises(ConfigError, match="paper"):
        load_config("nope")


# --- relative representation --------------------------------------------------------------------

finite = st.floats(-10, 10, allow_nan=False, width=32)


@settings(max_examples=50, deadline=None)
@given(arrays(np.float32, (3, 2, 7), elements=finite), arrays(np.float32, (3, 8, 7), elements=finite))
def test_relative_round_trip(proprio, actions):
    ref = relative.reference(proprio)
    back = relative.actions_to_absolute(relative.actions_to_relative(actions, ref), ref)
    np.testing.assert_allclose(back, actions, atol=1e-5)
    features = relative.proprio_features(proprio)
    assert features.shape == (3, 2, 14)
    np.testing.assert_array_equal(features[..., :7], proprio)
    np.testing.assert_array_equal(features[:, -1, 7:], 0.0)  # the latest step is the reference
    torch_features = relative.proprio_features(torch.from_numpy(proprio))
    np.testing.assert_allclose(torch_features.numpy(), features)


# --- image pipeline -----------------------------------------------------------------------------


def test_image_pipeline_uses_encoder_normalisation_and_jitter_only_in_training():
    policy = fitted_policy()
    pipeline = policy.images
    expected_mean = torch.tensor(policy.backbone.pretrained_cfg["mean"]).view(1, 3, 1, 1)
    torch.testing.assert_close(pipeline.mean, expected_mean)
    frames = torch.full((4, 3, 40, 40), 128, dtype=torch.uint8)
    pipeline.eval()
    a, b = pipeline(frames), pipeline(frames)
    assert a.shape == (4, 3, 16, 16)
    torch.testing.assert_close(a, b)  # deterministic: no jitter at inference
    torch.testing.assert_close(a[0, :, 0, 0], ((128 / 255 - pipeline.mean) / pipeline.std).view(3))
    pipeline.train()
    jittered = pipeline(frames)
    assert not torch.allclose(jittered, a)
    assert not torch.allclose(jittered[0], jittered[1])  # per-image, not per-batch parameters


def sequential_jitter(x, augment, generator):
    """Reference: the four jitter steps one after the other, with the same random draws."""
    n = x.shape[0]
    b, c, s = (1.0 + a * (2.0 * torch.rand(n, generator=generator) - 1.0) for a in (augment.brightness, augment.contrast, augment.saturation))
    angle = (2.0 * torch.rand(n, generator=generator) - 1.0) * augment.hue * 2.0 * math.pi
    gray_w = torch.tensor([0.299, 0.587, 0.114]).view(1, 3, 1, 1)
    x = x * b.view(n, 1, 1, 1)
    mean = (x * gray_w).sum(1, keepdim=True).mean((2, 3), keepdim=True)
    x = (x - mean) * c.view(n, 1, 1, 1) + mean
    gray = (x * gray_w).sum(1, keepdim=True)
    x = (x - gray) * s.view(n, 1, 1, 1) + gray
    yiq = torch.tensor([[0.299, 0.587, 0.114], [0.596, -0.274, -0.322], [0.211, -0.523, 0.312]])
    y = torch.einsum("ij,njhw->nihw", yiq, x)
    cos, sin = angle.cos().view(n, 1, 1), angle.sin().view(n, 1, 1)
    y = torch.stack([y[:, 0], cos * y[:, 1] - sin * y[:, 2], sin * y[:, 1] + cos * y[:, 2]], 1)
    return torch.einsum("ij,njhw->nihw", torch.linalg.inv(yiq), y).clamp(0, 1)


def test_color_jitter_is_the_composition_of_its_steps_and_keeps_black_black():
    from panovine.policy.images import color_jitter

    augment = load_config("paper").augment
    x = torch.rand(6, 3, 8, 8) * 0.8 + 0.1
    x[0] = 0.0  # a black frame (hidden or dead camera)
    out = color_jitter(x, augment, torch.Generator().manual_seed(3))
    torch.testing.assert_close(out, sequential_jitter(x, augment, torch.Generator().manual_seed(3)), rtol=1e-4, atol=1e-5)
    assert torch.equal(out[0], torch.zeros(3, 8, 8))
    assert out.min() >= 0 and out.max() <= 1


def test_clip_preset_takes_clip_statistics_not_imagenet():
    config = load_config("paper", ["model.encoder.pretrained=false", "model.depth=1", "model.emb_dim=64"])
    policy = DiffusionPolicy(config, num_cameras=1)
    torch.testing.assert_close(policy.images.mean.flatten(), torch.tensor([0.48145466, 0.4578275, 0.40821073]))
    assert policy.images.input_size == 224


@pytest.mark.parametrize("height, width", [(12, 12), (10, 14)])
def test_random_shift_translates_each_image_by_whole_pixels_within_the_bound(height, width):
    from panovine.policy.images import random_shift

    images = torch.rand(64, 3, height, width)
    shifted = random_shift(images, 2, torch.Generator().manual_seed(0))
    assert shifted.shape == images.shape and shifted.is_contiguous()
    padded = torch.nn.functional.pad(images, (2, 2, 2, 2), mode="replicate")
    offsets = set()
    for image, out in zip(padded, shifted):
        found = [(dy, dx) for dy in range(5) for dx in range(5) if torch.equal(image[:, dy : dy + height, dx : dx + width], out)]
        assert len(found) == 1  # exactly one whole-pixel crop of the padded image
        offsets.add(found[0])
    assert len(offsets) > 10  # per image, not one shift for the batch
    assert torch.equal(random_shift(images, 0), images)
    black = torch.zeros(4, 3, 12, 12)
    assert torch.equal(random_shift(black, 3), black)  # a dropped or hidden camera stays black


def test_shift_is_training_only():
    policy = fitted_policy(tiny_config("augment.shift=0.2", "augment.brightness=0", "augment.contrast=0", "augment.saturation=0", "augment.hue=0"))
    frames = torch.randint(1, 256, (4, 3, 16, 16), dtype=torch.uint8)
    pipeline = policy.images
    pipeline.eval()
    torch.testing.assert_close(pipeline(frames), pipeline(frames))
    pipeline.train()
    assert not torch.allclose(pipeline(frames, None, torch.Generator().manual_seed(1)), pipeline.eval()(frames))


def test_camera_dropout_gives_black_frames_for_the_whole_window():
    policy = fitted_policy(tiny_config("augment.camera_dropout=0.5"))
    pipeline = policy.images.train()
    g = torch.Generator().manual_seed(1)
    keep = pipeline.camera_dropout_mask(8, 19, "cpu", g)
    assert 0 < (~keep).sum() < keep.numel()
    frames = torch.randint(1, 256, (8, 2, 19, 3, 16, 16), dtype=torch.uint8)
    out = pipeline(frames, keep[:, None], g)
    black = ((0.0 - pipeline.mean) / pipeline.std).view(3, 1, 1)
    for b, c in zip(*torch.nonzero(~keep, as_tuple=True)):
        for step in range(2):
            torch.testing.assert_close(out[b, step, c], black.expand(3, 16, 16))
    kept = torch.nonzero(keep)[0]
    assert not torch.allclose(out[kept[0], 0, kept[1]], black.expand(3, 16, 16))
    pipeline.eval()
    clean = pipeline(frames, keep[:, None])
    dropped = clean[:, 0][~keep]  # (n, 3, 16, 16): frames that training would have blacked out
    assert not torch.allclose(dropped, black.expand_as(dropped))  # no dropout at inference


# --- model --------------------------------------------------------------------------------------


def test_shapes_through_the_whole_model_and_unrevealed_mask():
    policy = fitted_policy(tiny_config("model.mask_unrevealed=true")).eval()
    batch = random_batch()
    features = policy.encode_frames(batch["frames"])
    assert features.shape == (2, 2, 19, 32)
    tokens, ignore = policy.observation_tokens(features, batch["proprio"], batch["revealed"])
    assert tokens.shape == (2, 2 * 20, 32)
    assert ignore.shape == (2, 40) and ignore.sum() == (~batch["revealed"]).sum()
    assert not ignore.reshape(2, 2, 20)[:, :, -1].any()  # proprio tokens are never masked
    actions = policy.predict_actions(features, batch["proprio"], batch["revealed"], torch.Generator().manual_seed(0))
    assert actions.shape == (2, 8, 7) and torch.isfinite(actions).all()


@settings(max_examples=30, deadline=None)
@given(arrays(np.float32, (2, 3), elements=st.floats(-1, 1, width=32)), st.integers(0, 5))
def test_fourier_features_are_the_channels_then_their_sines_and_cosines(x, frequencies):
    out = fourier_features(torch.from_numpy(x), frequencies).numpy()
    assert out.shape == (2, 3 * (1 + 2 * frequencies))
    np.testing.assert_array_equal(out[:, :3], x)
    for k in range(frequencies):
        angle = np.pi * 2.0**k * x
        np.testing.assert_allclose(out[:, 3 + k : 3 + 3 * frequencies : frequencies], np.sin(angle), atol=2e-5)
        np.testing.assert_allclose(out[:, 3 + 3 * frequencies + k :: frequencies], np.cos(angle), atol=2e-5)


def test_fourier_proprioception_tells_nearby_lengths_apart_and_trains():
    """Two bodies whose lengths differ by 1 % of the normalised range: the proprioception token's input
    moves by 0.01 without the Fourier features and by far more with them; their weights are trained."""
    batch = random_batch(cameras=1)
    spread = {}
    for frequencies in (0, 8):
        policy = fitted_policy(tiny_config(f"model.proprio_fourier={frequencies}"), cameras=1)
        assert policy.proprio_proj.in_features == relative.PROPRIO_FEATURES * (1 + 2 * frequencies)
        near = batch["proprio"].clone()
        near[..., 0] += 0.01 * policy.obs_normalizer.half_range[0]

        def token_input(proprio):
            return fourier_features(policy.obs_normalizer.normalize(relative.proprio_features(proprio)), frequencies)

        spread[frequencies] = (token_input(batch["proprio"]) - token_input(near)).abs().max().item()
        policy.train()
        policy(batch).backward()
        assert policy.proprio_proj.weight.grad[:, -1].abs().sum() > 0  # the last (a cosine at F = 8) is trained
    assert spread[0] == pytest.approx(0.01, rel=1e-3) and spread[8] > 20 * spread[0]


def test_spool_targets_far_from_the_odometer_are_reported_and_near_ones_are_not():
    rng = np.random.default_rng(0)
    proprio = np.zeros((400, 2, 7), np.float32)
    proprio[..., 0] = rng.uniform(0.5, 3.0, (400, 1))  # the odometer
    actions = proprio[:, -1:, :] + rng.uniform(-0.3, 0.3, (400, 8, 7)).astype(np.float32)
    policy = DiffusionPolicy(tiny_config(), num_cameras=19)
    assert policy.fit_normalizers(proprio, actions) == []
    far = actions.copy()
    far[:2, :, 0] -= 3.5  # a way back holding its target metres below the odometer
    warnings = policy.fit_normalizers(proprio, far)
    assert len(warnings) == 1 and warnings[0].startswith("16 of 3200 spool targets") and "from -3.7" in warnings[0]
    assert policy.action_normalizer.center[0].item() < -1.5  # fitted on every target all the same


def test_one_training_step_gives_finite_loss_and_changes_weights():
    policy = fitted_policy().train()
    optimizer = make_optimizer(policy, policy.config.train)
    set_learning_rates(optimizer, 10, 100, 1000)
    before = {k: v.clone() for k, v in policy.state_dict().items()}
    loss = policy(random_batch())
    assert torch.isfinite(loss) and loss.item() > 0
    loss.backward()
    optimizer.step()
    after = policy.state_dict()
    changed = [k for k in before if not torch.equal(before[k], after[k])]
    assert any(k.startswith("backbone.") for k in changed)
    assert any(k.startswith("layers.") for k in changed)
    assert "action_normalizer.center" not in changed  # statistics are fitted once, not trained


def test_parameter_groups_split_backbone_and_rest():
    policy = fitted_policy()
    optimizer = make_optimizer(policy, load_config("paper").train)
    backbone, rest = optimizer.param_groups
    assert backbone["lr"] == 3e-5 and rest["lr"] == 3e-4
    assert backbone["weight_decay"] == 1e-6 and rest["betas"] == (0.95, 0.999)
    assert sum(p.numel() for p in backbone["params"]) == sum(p.numel() for p in policy.backbone.parameters())
    assert len(backbone["params"]) + len(rest["params"]) == len(list(policy.parameters()))


def test_ddim_timesteps_are_the_documented_ones():
    config = load_config("paper").diffusion
    assert inference_timesteps(config) == [49, 46, 43, 40, 37, 33, 30, 27, 24, 21, 18, 15, 11, 8, 5, 2]
    policy = fitted_policy()
    assert policy.scheduler.config.beta_schedule == "squaredcos_cap_v2"
    assert policy.scheduler.config.prediction_type == "epsilon"
    assert policy.scheduler.timesteps.tolist() == inference_timesteps(policy.config.diffusion)


@pytest.mark.parametrize("prediction_type", ["epsilon", "sample", "v_prediction"])
def test_a_denoiser_that_hits_its_training_target_samples_the_clean_chunk(prediction_type):
    # An oracle denoiser that outputs, for the noisy chunk it is given, exactly what training asks of it
    # (for that chunk's clean value and implied noise): the sampler must then end at the clean chunk.
    policy = fitted_policy(tiny_config(f"diffusion.prediction_type={prediction_type}")).eval()
    batch = random_batch()
    reference = relative.reference(batch["proprio"])
    clean = policy.action_normalizer.normalize(relative.actions_to_relative(batch["actions"], reference)).clamp(-1, 1)
    alphas = policy.scheduler.alphas_cumprod

    def oracle(noisy, timesteps, tokens, ignore):
        a = alphas[timesteps].view(-1, 1, 1)
        noise = (noisy - a.sqrt() * clean) / (1 - a).sqrt()
        return policy._denoiser_target(clean, noise, timesteps)

    policy.denoise = oracle
    features = policy.encode_frames(batch["frames"])
    actions = policy.predict_actions(features, batch["proprio"], batch["revealed"], torch.Generator().manual_seed(0))
    expected = relative.actions_to_absolute(policy.action_normalizer.unnormalize(clean), reference)
    assert torch.allclose(actions, expected, atol=1e-4)


def test_ema_decay_follows_its_formula_and_averages():
    for step in (1, 2, 10, 1000, 10**6):
        assert ema_decay(step, 0.75, 0.9999) == pytest.approx(min(0.9999, 1 - (1 + step) ** -0.75))
    assert ema_decay(0, 0.75, 0.9999) == 0.0
    assert ema_decay(10**9, 0.75, 0.9999) == 0.9999
    model = torch.nn.Linear(1, 1, bias=False)
    ema = EMA(model, power=0.75, max_decay=0.9999)
    with torch.no_grad():
        model.weight.fill_(2.0)
    ema.update(model)  # decay 0: a copy
    assert ema.model.weight.item() == pytest.approx(2.0)
    with torch.no_grad():
        model.weight.fill_(4.0)
    ema.update(model)
    d = 1 - 2**-0.75
    assert ema.model.weight.item() == pytest.approx(d * 2.0 + (1 - d) * 4.0)


def test_cosine_schedule_with_warmup():
    assert lr_factor(0, 100, 1000) == 0.0
    assert lr_factor(50, 100, 1000) == pytest.approx(0.5)
    assert lr_factor(100, 100, 1000) == pytest.approx(1.0)
    assert lr_factor(550, 100, 1000) == pytest.approx(0.5)
    assert lr_factor(1000, 100, 1000) == pytest.approx(0.0)
    assert lr_factor(5000, 100, 1000) == pytest.approx(0.0)
    factors = [lr_factor(s, 100, 1000) for s in range(100, 1001)]
    assert all(a >= b for a, b in zip(factors, factors[1:]))


def test_save_load_gives_identical_predictions(tmp_path):
    policy = fitted_policy().train()
    optimizer = make_optimizer(policy, policy.config.train)
    policy(random_batch()).backward()
    optimizer.step()
    ema = EMA(policy)
    ema.update(policy)
    info = CheckpointInfo(policy.config, tuple(range(19)), tuple(f"cam{i}" for i in range(19)), (24, 24), 15.0, step=1, epoch=0)
    save_checkpoint(tmp_path / "ckpt", info, policy, ema.model, optimizer)
    assert sorted(p.name for p in (tmp_path / "ckpt").iterdir()) == [
        "config.json", "ema.safetensors", "model.safetensors", "train_state.json", "train_state.safetensors"
    ]
    loaded, loaded_info = load_policy(tmp_path / "ckpt", use_ema=False)
    assert loaded_info == info and not loaded.training
    batch = random_batch(seed=3)
    policy.eval()
    outputs = []
    for model in (policy, loaded):
        features = model.encode_frames(batch["frames"])
        outputs.append(model.predict_actions(features, batch["proprio"], batch["revealed"], torch.Generator().manual_seed(5)))
    torch.testing.assert_close(outputs[0], outputs[1], rtol=0, atol=0)
    # optimiser moments survive too
    fresh = make_optimizer(loaded, loaded.config.train)
    load_train_state(tmp_path / "ckpt", fresh)
    saved, restored = optimizer.state_dict()["state"], fresh.state_dict()["state"]
    assert saved.keys() == restored.keys()
    for index in saved:
        torch.testing.assert_close(saved[index]["exp_avg_sq"], restored[index]["exp_avg_sq"])
        torch.testing.assert_close(saved[index]["step"], restored[index]["step"])


def test_not_a_checkpoint_is_a_clear_error(tmp_path):
    with pytest.raises(PolicyError, match="not a checkpoint directory"):
        load_policy(tmp_path)


def test_paper_preset_builds_and_reports_its_size():
    policy = DiffusionPolicy(load_config("paper", ["model.encoder.pretrained=false"]), num_cameras=19, load_pretrained=False)
    backbone = sum(p.numel() for p in policy.backbone.parameters())
    total = sum(p.numel() for p in policy.parameters())
    print(f"paper preset: {total / 1e6:.1f} M parameters ({backbone / 1e6:.1f} M in the CLIP ViT-B/16)")
    assert backbone == pytest.approx(85.8e6, rel=0.01)
    assert 140e6 < total < 170e6
    assert policy.images.input_size == 224


def test_missing_weights_file_is_a_clear_error(tmp_path):
    config = load_config("paper", [f"model.encoder.weights_file={tmp_path / 'clip.safetensors'}"])
    with pytest.raises(PolicyError, match=r"encoder weights file .*clip\.safetensors.* does not exist"):
        DiffusionPolicy(config, num_cameras=19)


def test_hub_unavailable_is_a_clear_error(monkeypatch):
    import huggingface_hub.constants

    monkeypatch.setattr(huggingface_hub.constants, "HF_HUB_OFFLINE", True)  # read per call; no network wait
    with pytest.raises(PolicyError, match="model.encoder.weights_file=PATH"):
        DiffusionPolicy(tiny_config("model.encoder.pretrained=true", "model.encoder.name=vit_tiny_patch16_224.augreg_in21k"), num_cameras=1)


def test_encoder_weights_load_from_a_local_file(tmp_path):
    from safetensors.torch import save_file

    source = fitted_policy()
    file = tmp_path / "encoder.safetensors"
    save_file({k: v.contiguous() for k, v in source.backbone.state_dict().items()}, str(file))
    torch.manual_seed(123)  # a different random init, overwritten by the file
    loaded = DiffusionPolicy(tiny_config("model.encoder.pretrained=true", f"model.encoder.weights_file={file}"), num_cameras=19)
    for (name, a), b in zip(source.backbone.state_dict().items(), loaded.backbone.state_dict().values()):
        torch.testing.assert_close(a, b, msg=name)
    assert math.isfinite(loaded.encode_frames(random_batch()["frames"]).sum().item())


def test_gradient_checkpointing_gives_the_same_gradients():
    grads = []
    for flag in ("false", "true"):
        policy = fitted_policy(tiny_config(f"model.grad_checkpointing={flag}", "model.attn_dropout=0")).train()
        policy(random_batch(), generator=torch.Generator().manual_seed(4)).backward()
        grads.append({n: p.grad.clone() for n, p in policy.named_parameters() if p.grad is not None})
    assert grads[0].keys() == grads[1].keys()
    for name in grads[0]:
        torch.testing.assert_close(grads[0][name], grads[1][name], rtol=1e-4, atol=1e-6, msg=name)
