"""What makes a small policy learn to see, piece by piece: the CNN encoder and its keypoints, black
frames sharing one encoder pass, decision oversampling, the auxiliary loss, joint actions absolute or
relative, the proprioception-only and privileged rows and the privileged input's isolation."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from panovine.policy import relative
from panovine.policy.checkpoint import CheckpointInfo, load_policy, save_checkpoint
from panovine.policy.config import ConfigError, load_config
from panovine.policy.dataset import WindowSampler, is_decisive, load_policy_data
from panovine.policy.encoders import ConvEncoder, SpatialSoftmax
from panovine.policy.model import DiffusionPolicy, PolicyError
from panovine.policy.synthetic import first_turn_sign, write_synthetic_store
from policy_support import TINY_TRAINING

CNN = ["model.emb_dim=32", "model.depth=1", "model.heads=2", "model.encoder.image_size=16",
       "model.encoder.model_kwargs={channels: [8, 8], strides: [2, 2], keypoints: 4}"]


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    return write_synthetic_store(tmp_path_factory.mktemp("levers") / "demo.zarr", episodes=4, frames=30, image_size=(16, 16))


def _batch(data, count=6):
    samples = [data.train[i] for i in range(count)]
    return {key: torch.stack([s[key] for s in samples]) for key in samples[0]}


def _fitted(config, data) -> DiffusionPolicy:
    torch.manual_seed(0)
    policy = DiffusionPolicy(config, num_cameras=len(data.cameras), privileged_dim=data.privileged_dim, aux_classes=data.aux_classes)
    policy.fit_normalizers(*data.normalizer_samples())
    return policy


# --- encoder --------------------------------------------------------------------------------------


def test_cnn_encoder_shapes_and_every_parameter_learns():
    encoder = ConvEncoder(channels=(8, 16), strides=(2, 2), keypoints=5)
    images = torch.rand(3, 3, 32, 32)
    features = encoder(images)
    assert features.shape == (3, 15) == (3, encoder.num_features)
    features.square().sum().backward()
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in encoder.parameters())


@pytest.mark.parametrize("row, column", [(1, 6), (5, 2), (3, 3)])
def test_spatial_softmax_finds_where_a_channel_fires(row, column):
    head = SpatialSoftmax(channels=1, keypoints=1)
    with torch.no_grad():
        head.project.weight.fill_(1.0)
        head.project.bias.zero_()
        head.log_temperature.fill_(np.log(0.05))  # sharp
    maps = torch.zeros(1, 1, 8, 8)
    maps[0, 0, row, column] = 1.0
    x, y, peak = head(maps)[0]
    assert x.item() == pytest.approx(-1 + 2 * column / 7, abs=0.02)
    assert y.item() == pytest.approx(-1 + 2 * row / 7, abs=0.02)
    assert peak.item() == pytest.approx(20.0)
    assert head(torch.zeros(1, 1, 8, 8))[0, 2].item() == 0.0  # nothing fires: no peak


def test_black_frames_share_one_encoder_pass_and_change_nothing():
    policy = DiffusionPolicy(load_config("sim-cnn", CNN), num_cameras=4).eval()
    frames = torch.randint(1, 256, (2, 2, 4, 3, 16, 16), dtype=torch.uint8)
    frames[:, :, 1:3] = 0  # hidden cameras
    calls = []
    policy.backbone.register_forward_hook(lambda module, args, out: calls.append(args[0].shape[0]))
    shared = policy.encode_frames(frames)
    assert sum(calls) == 2 * 2 * 2 + 1  # the lit frames, and one black image
    one_by_one = torch.stack([policy.encode_frames(f[None])[0] for f in frames.reshape(-1, 3, 16, 16)]).reshape(shared.shape)
    torch.testing.assert_close(shared, one_by_one)


def test_cnn_encoder_needs_an_input_size():
    with pytest.raises(PolicyError, match="image_size"):
        DiffusionPolicy(load_config("sim-cnn", ["model.encoder.image_size=null"]), num_cameras=2)


# --- decision oversampling ------------------------------------------------------------------------


def test_decisive_windows_are_where_the_recent_motion_does_not_predict_the_chunk():
    commanded = np.zeros((5, 2, 7), np.float32)
    actions = np.zeros((5, 8, 7), np.float32)
    actions[0, 5:, 2] = 0.2  # at rest, then a turn inside the chunk: it begins
    commanded[1, :, 2] = [0.0, 0.03]  # turning while observed ...
    actions[1, :, 2] = 0.03 + 0.03 * np.arange(8)  # ... and turning on at that rate: predictable
    commanded[2, :, 2] = [0.0, 0.03]  # turning while observed ...
    actions[2, :, 2] = np.minimum(0.03 + 0.03 * np.arange(8), 0.09)  # ... and stopping: it ends
    actions[3, :, 0] = np.linspace(0, 1, 8)  # growth only
    commanded[4, :, 2] = 0.2  # a turn that ended before
    actions[4, :, 2] = 0.2
    np.testing.assert_array_equal(is_decisive(commanded, actions, 0.02), [True, False, True, False, False])


def test_sampler_draws_decisive_windows_as_often_as_their_weight_says():
    steering = np.array([True] * 10 + [False] * 10)
    decisive = np.zeros(20, bool)
    decisive[[0, 1, 10]] = True
    sampler = WindowSampler(steering, 0.5, seed=0, decisive=decisive, decisive_weight=15.0)
    draws = []
    for epoch in range(200):
        sampler.set_epoch(epoch)
        draws.append(sampler.epoch_indices())
    per_window = np.bincount(np.concatenate(draws), minlength=20)
    assert 12 < per_window[:2].mean() / per_window[2:10].mean() < 18  # inside the steering pool
    assert 12 < per_window[10] / per_window[11:].mean() < 18  # and inside the growth pool
    assert abs(steering[np.concatenate(draws)].mean() - 0.5) < 0.02  # the steering share is untouched


# --- auxiliary loss, proprioception only, privileged ---------------------------------------------


def test_auxiliary_labels_come_from_the_episode_layout_and_train_the_encoder(store):
    config = load_config("sim-cnn", [*CNN, *TINY_TRAINING, f"data.store={store}", "data.val_fraction=0",
                                     "model.aux_loss_weight=1.0", "data.aux_choice=side"])
    data = load_policy_data(config)
    assert data.episode_inputs.aux_options == ("left", "right")
    labels = data.episode_inputs.aux_label
    assert [first_turn_sign(e) > 0 for e in range(4)] == [data.episode_inputs.aux_options[l] == "left" for l in labels]
    policy = _fitted(config, data).train()
    batch = _batch(data)
    assert "aux_label" in batch
    policy(batch).backward()
    assert policy.aux_head.weight.grad.abs().sum() > 0
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in policy.backbone.parameters())
    # inference never runs the head: the evaluation loss has no auxiliary term
    policy.eval()
    generator = torch.Generator().manual_seed(0)
    plain = policy(batch, generator=torch.Generator().manual_seed(0))
    policy.aux_head = None
    assert policy(batch, generator=generator).item() == pytest.approx(plain.item())


def test_auxiliary_token_conditions_the_actions_on_the_heads_belief_only(store, tmp_path):
    config = load_config("sim-cnn", [*CNN, *TINY_TRAINING, f"data.store={store}", "data.val_fraction=0",
                                     "model.aux_loss_weight=1.0", "data.aux_choice=side", "model.aux_token=true"])
    data = load_policy_data(config)
    policy = _fitted(config, data)
    batch = _batch(data)
    features = policy.encode_frames(batch["frames"])
    tokens, ignore = policy.observation_tokens(features, batch["proprio"], batch["revealed"])
    cameras = len(data.cameras) * policy.image_history
    assert tokens.shape[1] == cameras + policy.proprio_history + 1 and ignore.shape == tokens.shape[:2]
    # the denoising loss trains the token's projection, never the head through it (belief detached)
    policy.eval()
    policy(batch).backward()
    assert policy.aux_token_proj.weight.grad.abs().sum() > 0
    assert policy.aux_head.weight.grad is None or policy.aux_head.weight.grad.abs().sum() == 0
    # at inference the head runs on the views: another belief gives other actions from the same noise
    def predict():
        return policy.predict_actions(features, batch["proprio"], batch["revealed"], torch.Generator().manual_seed(0))
    before = predict()
    torch.testing.assert_close(predict(), before)
    with torch.no_grad():
        policy.aux_head.bias.copy_(torch.tensor([20.0, -20.0]))
        policy.aux_head.weight.zero_()
        left = predict()
        policy.aux_head.bias.copy_(torch.tensor([-20.0, 20.0]))
        right = predict()
    assert (left - right).abs().max() > 1e-4
    # the checkpoint keeps the token: the reloaded policy predicts the same
    info = CheckpointInfo(config, data.cameras, data.camera_names, data.image_size, data.control_hz, step=0, epoch=0,
                          aux_classes=data.aux_classes)
    reloaded, _ = load_policy(save_checkpoint(tmp_path / "latest", info, policy), use_ema=False)
    torch.testing.assert_close(reloaded.predict_actions(features, batch["proprio"], batch["revealed"], torch.Generator().manual_seed(0)), right)


def test_auxiliary_token_needs_the_auxiliary_loss():
    with pytest.raises(ConfigError, match="aux_token"):
        load_config("sim-cnn", ["model.aux_token=true"])


def test_auxiliary_loss_needs_a_choice_the_store_records(store):
    with pytest.raises(PolicyError, match="aux_choice"):
        load_policy_data(load_config("sim-cnn", [f"data.store={store}", "model.aux_loss_weight=1.0"]))
    with pytest.raises(PolicyError, match="placement"):
        load_policy_data(load_config("sim-cnn", [f"data.store={store}", "model.aux_loss_weight=1.0", "data.aux_choice=placement"]))


def test_proprioception_only_policy_has_no_encoder_and_predicts(store):
    config = load_config("sim-cnn", [*CNN, *TINY_TRAINING, f"data.store={store}", "data.cameras=[]"])
    data = load_policy_data(config)
    batch = _batch(data)
    assert "frames" not in batch
    policy = _fitted(config, data)
    assert policy.backbone is None and policy.parameter_groups()[0] == []
    policy(batch).backward()
    actions = policy.eval().predict_actions(None, batch["proprio"], batch["revealed"])
    assert actions.shape == (6, 8, 7) and torch.isfinite(actions).all()


def test_privileged_input_reaches_only_the_privileged_policy(store):
    vision = load_config("sim-cnn", [*CNN, *TINY_TRAINING, f"data.store={store}"])
    data = load_policy_data(vision)
    assert data.episode_inputs.privileged is None and "privileged" not in data.train[0]
    policy = _fitted(vision, data)
    assert policy.privileged_proj is None and not any("privileged" in name for name, _ in policy.named_parameters())

    privileged = load_config("sim-cnn", [*CNN, *TINY_TRAINING, f"data.store={store}", "data.cameras=[]", "data.privileged=true"])
    data = load_policy_data(privileged)
    assert data.privileged_dim == 2 and "frames" not in data.train[0]
    policy = _fitted(privileged, data)
    batch = _batch(data)
    torch.testing.assert_close(batch["privileged"][:, 0].abs(), torch.ones(6))
    policy(batch).backward()
    assert policy.privileged_proj.weight.grad.abs().sum() > 0
    with pytest.raises(PolicyError, match="scene vector"):
        policy.eval().predict_actions(None, batch["proprio"], batch["revealed"])


def test_privileged_policy_may_not_see_cameras():
    with pytest.raises(ConfigError, match="data.privileged"):
        load_config("sim-cnn", ["data.privileged=true"])


# --- joint actions absolute or relative ------------------------------------------------------------


def test_absolute_joint_actions_keep_the_joints_and_make_only_length_relative():
    ref = torch.tensor([[1.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6]])
    actions = torch.rand(1, 8, 7)
    absolute_joints = relative.actions_to_relative(actions, ref, joints_relative=False)
    torch.testing.assert_close(absolute_joints[..., 1:], actions[..., 1:])
    torch.testing.assert_close(absolute_joints[..., 0], actions[..., 0] - 1.0)
    torch.testing.assert_close(relative.actions_to_absolute(absolute_joints, ref, joints_relative=False), actions)
    both = relative.actions_to_relative(actions, ref)
    torch.testing.assert_close(both, actions - ref[:, None])
    # numpy too
    np.testing.assert_allclose(relative.actions_to_relative(actions.numpy(), ref.numpy(), False), absolute_joints.numpy(), rtol=1e-6)
