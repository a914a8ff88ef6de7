"""bench/policy_fit.py: the open-loop chunk error of a real (tiny) checkpoint on its store's windows."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

from panovine.app.cli import main
from panovine.policy.synthetic import write_synthetic_store
from policy_support import TINY_MODEL, TINY_TRAINING

BENCH = Path(__file__).resolve().parents[1] / "bench" / "policy_fit.py"


def fit(*argv: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(BENCH), *argv], capture_output=True, text=True, timeout=300)


def test_policy_fit_measures_one_window_a_period_of_every_chosen_episode(tmp_path):
    store = write_synthetic_store(tmp_path / "demo.zarr", episodes=3, frames=24, image_size=(16, 16))
    run = tmp_path / "run"
    args = ["train", "--preset", "sim-small", "--data", str(store), "--out", str(run), "--no-progress"]
    for override in [*TINY_MODEL, *TINY_TRAINING, "train.max_steps=3", "data.val_fraction=0.34"]:
        args += ["--set", override]
    assert main(args) == 0
    # Validation episodes count as well as training ones: 3 episodes of 24 frames, one window in 6 frames.
    done = fit(str(run / "latest"), "--data", str(store), "--episodes", "all", "--every", "6")
    assert done.returncode == 0, done.stderr
    figures = json.loads(done.stdout.strip().splitlines()[-1])
    assert figures["windows"] == 3 * 4
    assert all(math.isfinite(figures[k]) and figures[k] >= 0 for k in ("joint_error_deg", "length_error_m"))
    one = json.loads(fit(str(run / "latest"), "--data", str(store), "--episodes", "1", "--every", "12").stdout)
    assert one["windows"] == 2
    missing = fit(str(run / "latest"), "--data", str(store), "--episodes", "7")
    assert missing.returncode == 1 and "no windows in episodes 7" in missing.stderr
