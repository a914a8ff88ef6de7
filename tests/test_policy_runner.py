"""PolicyRunner: history and padding as in training, the embedding cache, timestamps, stale actions."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from panovine.episodes import EpisodeStore
from panovine.policy.checkpoint import CheckpointInfo
from panovine.policy.config import load_config
from panovine.policy.dataset import load_policy_data
from panovine.policy.model import DiffusionPolicy, PolicyError
from panovine.policy.runner import ActionChunk, PolicyRunner
from panovine.policy.synthetic import write_synthetic_store
from panovine.robot import Observation, Proprio
from policy_support import TINY_MODEL

TINY = [*TINY_MODEL, "data.val_fraction=0"]


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    store_path = write_synthetic_store(tmp_path_factory.mktemp("runner") / "demo.zarr", episodes=1, frames=30, image_size=(16, 16))
    config = load_config("sim-small", [*TINY, f"data.store={store_path}", "data.cameras=[0, 2, 4, 6, 8]", "model.mask_unrevealed=true"])
    data = load_policy_data(config)
    torch.manual_seed(0)
    policy = DiffusionPolicy(config, num_cameras=len(data.cameras))
    policy.fit_normalizers(*data.normalizer_samples())
    policy.eval()
    info = CheckpointInfo(config, data.cameras, data.camera_names, data.image_size, data.control_hz, step=0, epoch=0)
    return EpisodeStore(store_path), data, policy, info


def observation(store: EpisodeStore, row: int) -> Observation:
    joints = store.lowdim("joint_angles")[row]
    return Observation(
        t=float(store.lowdim("t")[row]),
        frames=store.frames(row),
        camera_revealed=store.lowdim("camera_revealed")[row],
        proprio=Proprio(joints, float(store.lowdim("base_length")[row]), store.lowdim("encoder_ticks")[row], store.lowdim("imu_quat")[row]),
    )


def predict_window(policy, data, anchor: int, seed: int) -> np.ndarray:
    index = int(np.flatnonzero(data.train.windows.obs_rows[:, -1] == anchor)[0])
    sample = data.train[index]
    features = policy.encode_frames(sample["frames"][None])
    generator = torch.Generator().manual_seed(seed)
    return policy.predict_actions(features, sample["proprio"][None], sample["revealed"][None], generator)[0].numpy()


def test_runner_sees_what_training_saw(setup):
    """Feeding the recorded observations every stride gives exactly the prediction for the training
    window anchored there: same padding, history order, camera subset and relative frame."""
    store, data, policy, info = setup
    runner = PolicyRunner(policy, info, seed=11)
    first = runner.step(observation(store, 0))
    np.testing.assert_allclose(first.actions, predict_window(policy, data, 0, seed=11), rtol=0, atol=1e-5)
    runner.reset()
    for row in (0, 3):
        assert runner.step(observation(store, row), predict=False) is None  # history only
    runner._generator.manual_seed(5)
    chunk = runner.step(observation(store, 6))
    np.testing.assert_allclose(chunk.actions, predict_window(policy, data, 6, seed=5), rtol=0, atol=1e-5)
    assert chunk.times[0] == pytest.approx(6 / 15.0)
    np.testing.assert_allclose(np.diff(chunk.times), 0.2)  # 5 Hz: 15 Hz recordings, stride 3


def test_each_episode_draws_its_own_reproducible_noise(setup):
    """The rollouts of an evaluation must not share one noise sequence (each would get the same luck at
    the same tick); the same rollout seed gives the same draws again."""
    store, _, policy, info = setup
    runner = PolicyRunner(policy, info, seed=3)
    obs = observation(store, 0)

    def first_chunk(episode):
        runner.reset(episode=episode)
        return runner.step(obs).actions

    a, b = first_chunk(1000), first_chunk(1001)
    assert np.abs(a - b).max() > 1e-4
    np.testing.assert_array_equal(first_chunk(1000), a)
    assert np.abs(PolicyRunner(policy, info, seed=4).step(obs).actions - first_chunk(None)).max() > 1e-4  # the seed counts too


def test_embedding_cache_halves_encoder_passes_and_changes_nothing(setup):
    store, _, policy, info = setup
    cached, uncached = PolicyRunner(policy, info, cache_embeddings=True), PolicyRunner(policy, info, cache_embeddings=False)
    for row in (0, 3, 6, 9):
        a, b = cached.step(observation(store, row)), uncached.step(observation(store, row))
        # Only lit frames go through the encoder, so the two encode batches of different sizes, whose
        # matrix products round differently (~1e-7, grown by the 16 denoising steps).
        np.testing.assert_allclose(a.actions, b.actions, rtol=0, atol=1e-4)
    cameras = len(info.cameras)
    assert cached.encoder_passes == 4 * cameras
    assert uncached.encoder_passes == 4 * 2 * cameras
    assert len(cached.latencies_ms) == 4 and all(ms > 0 for ms in cached.latencies_ms)


def test_frames_are_encoded_only_when_a_prediction_reads_them(setup):
    """Following a chunk, the ticks between predictions only keep the history: their frames are encoded
    when a prediction reads them (here the policy's 2 image steps), or never; the chunks are the same."""
    store, _, policy, info = setup
    cameras = len(info.cameras)
    lazy, every_tick = PolicyRunner(policy, info, seed=2), PolicyRunner(policy, info, seed=2, cache_embeddings=False)
    for runner in (lazy, every_tick):
        runner.step(observation(store, 0))
        for row in (3, 6):
            assert runner.step(observation(store, row), predict=False) is None
    assert lazy.encoder_passes == cameras  # the first step's padding: one frame set, encoded once
    a, b = lazy.step(observation(store, 9)), every_tick.step(observation(store, 9))
    assert lazy.encoder_passes == 3 * cameras  # rows 6 and 9 for this prediction; row 3 never
    np.testing.assert_allclose(a.actions, b.actions, rtol=0, atol=1e-4)
    lazy.step(observation(store, 12))
    assert lazy.encoder_passes == 4 * cameras  # row 9's embeddings were kept


def test_frames_not_kept_are_never_read(setup):
    """A tick stepped with keep_frames=False must be one no prediction reads (`frames_read_at`): the
    policy's 2 image steps read the predicting tick and the one before."""
    store, _, policy, info = setup
    runner = PolicyRunner(policy, info)
    assert [runner.frames_read_at(k) for k in range(4)] == [True, True, False, False]
    runner.step(observation(store, 0))
    runner.step(observation(store, 3), predict=False, keep_frames=False)
    runner.step(observation(store, 6), predict=False)
    assert len(runner.step(observation(store, 9))) == policy.action_horizon
    runner.step(observation(store, 12), predict=False, keep_frames=False)
    with pytest.raises(PolicyError, match="keep_frames=False"):
        runner.step(observation(store, 15))


def test_stale_actions_are_dropped(setup):
    store, _, policy, info = setup
    runner = PolicyRunner(policy, info)
    obs = observation(store, 9)
    runner.reset(clock=lambda: obs.t + 0.45)  # inference took 0.45 s of robot time
    chunk = runner.step(obs)
    assert len(chunk) == 8 - 3 and chunk.times[0] == pytest.approx(obs.t + 0.6)
    runner.reset(clock=lambda: obs.t)
    assert len(runner.step(obs)) == 8  # an action due now is kept


def test_action_chunk_interpolates_and_holds():
    chunk = ActionChunk(np.array([1.0, 1.2]), np.array([[0.0] * 7, [1.0] * 7], np.float32))
    assert chunk.action_at(1.1).base_length == pytest.approx(0.5)
    np.testing.assert_allclose(chunk.action_at(0.0).joint_angles, 0.0)
    np.testing.assert_allclose(chunk.action_at(5.0).joint_angles, 1.0)
