"""The simulator policy shipped in the repository (policy/checkpoints/sim-reach): small, loadable
without training, and it drives the simulated robot (README: `panovine eval policy/checkpoints/sim-reach`)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from panovine.policy.checkpoint import read_info
from panovine.policy.runner import PolicyRunner
from panovine.sim.robot import SimRobot

SHIPPED = Path(__file__).resolve().parents[1] / "policy" / "checkpoints" / "sim-reach"


def test_the_shipped_checkpoint_is_a_few_megabytes_of_safetensors_and_json():
    files = sorted(p.name for p in SHIPPED.iterdir())
    assert files == ["config.json", "ema.safetensors"]
    assert sum(p.stat().st_size for p in SHIPPED.iterdir()) < 5_000_000
    info = read_info(SHIPPED)
    assert len(info.cameras) == 19 and info.privileged_dim == 0 and info.image_size == (64, 64)


def test_the_shipped_policy_predicts_a_chunk_from_the_simulated_robot():
    runner = PolicyRunner.from_checkpoint(SHIPPED)
    with SimRobot(task="reach", seed=1001, image_size=runner.info.image_size, picks={"placement": "right_near"}) as robot:
        runner.reset(clock=robot.now)
        chunk = runner.step(robot.observe())
    assert chunk is not None and len(chunk) > 0
    assert np.isfinite(chunk.actions).all()
    # It grows out and turns towards the object on the right (joint 0 negative), as the expert would.
    assert chunk.actions[-1, 0] > chunk.actions[0, 0] - 1e-3
    assert chunk.actions[-1, 1] < 0.0
