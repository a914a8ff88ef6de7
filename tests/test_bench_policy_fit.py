"""bench/policy_fit.py: the open-loop chunk error of a real (tiny) checkpoint on its store's windows."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

from panovine.app.cli import main
from panovine.policy.synthetic import write_synthetic_store
from policy_support import TINY_MODEL, TINY_TRAINING

BENCH = Path(__file__).resolve().parents[1] / "bench" / "policy_fit.py"


def fit(*argv: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(BENCH), *argv], capture_output=True, text=True, timeout=300)


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A synthetic store of 3 episodes of 24 frames and a tiny checkpoint trained on 2 of them."""
    tmp_path = tmp_path_factory.mktemp("fit")
    store = write_synthetic_store(tmp_path / "demo.zarr", episodes=3, frames=24, image_size=(16, 16))
    run = tmp_path / "run"
    args = ["train", "--preset", "sim-small", "--data", str(store), "--out", str(run), "--no-progress"]
    for override in [*TINY_MODEL, *TINY_TRAINING, "train.max_steps=3", "data.val_fraction=0.34"]:
        args += ["--set", override]
    assert main(args) == 0
    return store, run / "latest"


def test_policy_fit_measures_one_window_a_period_of_every_chosen_episode(trained):
    store, checkpoint = map(str, trained)
    # Validation episodes count as well as training ones: 3 episodes of 24 frames, one window in 6 frames.
    done = fit(checkpoint, "--data", store, "--episodes", "all", "--every", "6")
    assert done.returncode == 0, done.stderr
    figures = json.loads(done.stdout.strip().splitlines()[-1])
    assert figures["windows"] == 3 * 4
    assert all(math.isfinite(figures[k]) and figures[k] >= 0 for k in ("joint_error_deg", "worst_joint_end_error_deg", "length_error_m"))
    one = json.loads(fit(checkpoint, "--data", store, "--episodes", "1", "--every", "12").stdout)
    assert one["windows"] == 2
    missing = fit(checkpoint, "--data", store, "--episodes", "7")
    assert missing.returncode == 1 and "no windows in episodes 7" in missing.stderr


def test_policy_fit_decisive_windows_of_the_held_out_episodes_with_and_without_views(trained):
    from panovine.policy.checkpoint import load_policy
    from panovine.policy.dataset import load_policy_data

    store, checkpoint = map(str, trained)
    data = load_policy_data(load_policy(checkpoint)[1].config)
    decisive_val = int(data.val.windows.decisive.sum())
    assert 0 < decisive_val < len(data.val.windows.decisive)  # the synthetic demonstrations turn now and then
    done = fit(checkpoint, "--data", store, "--episodes", "all", "--split", "val", "--decisive", "--black-frames")
    assert done.returncode == 0, done.stderr
    figures = json.loads(done.stdout.strip().splitlines()[-1])
    assert figures["windows"] == decisive_val and figures["chosen"] == "decisive"
    # blind, with the same noise, the chunks differ: the views reach the policy
    assert figures["joint_error_deg_black"] != figures["joint_error_deg"]
    train_only = json.loads(fit(checkpoint, "--data", store, "--episodes", "all", "--split", "train", "--every", "6").stdout)
    assert train_only["windows"] == 2 * 4 and "joint_error_deg_black" not in train_only
