"""Policy data: windows and padding, episode split, steering labels, rebalancing sampler, loaders."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from panovine.episodes import EpisodeStore
from panovine.policy.config import load_config
from panovine.policy.dataset import (
    WindowSampler,
    is_steering,
    load_policy_data,
    make_loader,
    split_episodes,
    window_indices,
)
from panovine.policy.model import PolicyError
from panovine.policy.synthetic import write_synthetic_store


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    return write_synthetic_store(tmp_path_factory.mktemp("policy_data") / "demo.zarr", episodes=4, frames=30, image_size=(16, 16))


@settings(max_examples=100, deadline=None)
@given(
    start=st.integers(0, 50),
    length=st.integers(1, 40),
    history=st.integers(1, 3),
    horizon=st.integers(1, 10),
    stride=st.integers(1, 4),
)
def test_windows_stay_inside_their_episode_and_keep_the_stride(start, length, history, horizon, stride):
    end = start + length
    obs, act = window_indices(start, end, history, horizon, stride)
    assert obs.shape == (length, history) and act.shape == (length, horizon)
    assert obs.min() >= start and act.max() <= end - 1
    anchors = np.arange(start, end)
    np.testing.assert_array_equal(obs[:, -1], anchors)  # the latest observation is the anchor frame
    np.testing.assert_array_equal(act[:, 0], anchors)  # the first action is the one chosen there
    # unclamped steps are exactly `stride` apart; clamped ones repeat the edge frame
    np.testing.assert_array_equal(act, np.minimum(anchors[:, None] + stride * np.arange(horizon), end - 1))
    np.testing.assert_array_equal(obs, np.maximum(anchors[:, None] - stride * np.arange(history - 1, -1, -1), start))


def test_steering_label_uses_the_joint_span_over_the_horizon():
    windows = np.zeros((3, 8, 7), np.float32)
    windows[0, :, 0] = np.linspace(0, 2, 8)  # growth only: base length does not count
    windows[1, 4:, 3] = 0.05  # a joint steps by more than the threshold
    windows[2, 4:, 3] = 0.01
    np.testing.assert_array_equal(is_steering(windows, 0.02), [False, True, False])


def test_split_is_by_episode_and_deterministic(store):
    config = load_config("sim-small", [f"data.store={store}", "data.val_fraction=0.25"])
    data = load_policy_data(config)
    assert len(data.val_episodes) == 1 and len(data.train_episodes) == 3
    assert not set(data.train_episodes) & set(data.val_episodes)
    assert set(np.unique(data.train.windows.episode)) == set(data.train_episodes)
    assert set(np.unique(data.val.windows.episode)) == set(data.val_episodes)
    assert len(data.train) + len(data.val) == 4 * 30  # one window per recorded frame
    again = load_policy_data(config)
    assert again.val_episodes == data.val_episodes
    summary = data.summary()
    assert summary["steering_windows"] + summary["growth_windows"] == summary["train_windows"]
    assert 0 < summary["steering_windows"] < summary["train_windows"]


def test_split_refuses_when_nothing_succeeded():
    from panovine.episodes import EpisodeInfo

    episodes = [EpisodeInfo("t", 0, False, 0, 10, {}, 90)]
    with pytest.raises(PolicyError, match="only_successful=false"):
        split_episodes(episodes, load_config("sim-small").data, seed=0)


def test_samples_match_the_store(store):
    config = load_config("sim-small", [f"data.store={store}", "data.cameras=[0, 5]"])
    data = load_policy_data(config)
    reader = EpisodeStore(store)
    sample = data.train[7]
    assert sample["frames"].shape == (2, 2, 3, 16, 16) and sample["frames"].dtype.is_floating_point is False
    obs_rows = data.train.windows.obs_rows[7]
    np.testing.assert_array_equal(sample["frames"][1, 1].permute(1, 2, 0).numpy(), reader.frame(5, int(obs_rows[1])))
    expected_proprio = np.concatenate([reader.lowdim("base_length")[obs_rows, None], reader.lowdim("joint_angles")[obs_rows]], axis=1)
    np.testing.assert_allclose(sample["proprio"].numpy(), expected_proprio)
    np.testing.assert_allclose(sample["actions"].numpy(), reader.lowdim("action")[data.train.windows.action_rows[7]])
    np.testing.assert_array_equal(sample["revealed"].numpy(), reader.lowdim("camera_revealed")[obs_rows][:, [0, 5]])


def test_unknown_camera_is_a_clear_error(store):
    with pytest.raises(PolicyError, match="data.cameras: camera 19 does not exist"):
        load_policy_data(load_config("sim-small", [f"data.store={store}", "data.cameras=[19]"]))


def test_missing_store_is_a_clear_error(tmp_path):
    with pytest.raises(PolicyError, match="no such store"):
        load_policy_data(load_config("sim-small", [f"data.store={tmp_path / 'nope.zarr'}"]))


@pytest.mark.parametrize("ratio", [0.5, 0.2])
def test_sampler_hits_its_ratio(ratio):
    steering = np.zeros(20000, bool)
    steering[:1000] = True  # 5 % steering, as in long growth-dominated demonstrations
    sampler = WindowSampler(steering, ratio, seed=3)
    drawn = np.array(list(sampler))
    assert len(drawn) == len(steering)
    assert steering[drawn].mean() == pytest.approx(ratio, abs=0.015)
    sampler.set_epoch(1)
    assert not np.array_equal(np.array(list(sampler)), drawn)  # a new epoch draws anew


def test_sampler_without_rebalancing_is_a_permutation():
    steering = np.zeros(1000, bool)
    steering[:50] = True
    drawn = np.array(list(WindowSampler(steering, None, seed=0)))
    np.testing.assert_array_equal(np.sort(drawn), np.arange(1000))


def test_sampler_splits_ranks_disjointly():
    steering = np.zeros(101, bool)
    ranks = [list(WindowSampler(steering, None, seed=0, rank=r, world_size=2)) for r in range(2)]
    assert len(ranks[0]) == len(ranks[1]) == 50
    assert not set(ranks[0]) & set(ranks[1])


def test_loader_workers_open_the_store_lazily(store):
    config = load_config("sim-small", [f"data.store={store}"])
    data = load_policy_data(config)
    sampler = WindowSampler(data.train.windows.steering, 0.5, seed=0)
    loader = make_loader(data.train, batch_size=8, num_workers=1, sampler=sampler)
    batches = list(loader)
    assert data.train._store is None  # the parent never opened it: only the worker did
    assert len(batches) == len(data.train) // 8
    first = batches[0]
    assert first["frames"].shape == (8, 2, 19, 3, 16, 16)
    assert first["actions"].shape == (8, 8, 7) and first["proprio"].shape == (8, 2, 7)
