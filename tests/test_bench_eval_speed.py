"""bench/eval_speed.py: closed-loop rollouts rendering only the ticks a prediction reads, against every tick."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

BENCH = Path(__file__).resolve().parents[1] / "bench" / "eval_speed.py"


def test_eval_speed_times_both_ways_of_rendering_and_they_roll_out_alike():
    done = subprocess.run([sys.executable, str(BENCH), "--seeds", "1000", "--rounds", "1"], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    figures = json.loads(done.stdout.strip().splitlines()[-1])
    assert figures["checkpoint"] == "sim-reach" and figures["rollouts"] == 1 and figures["policy_ticks"] > 10
    assert figures["same_rollouts"] is True  # the views no prediction reads change nothing
    assert figures["s_per_rollout_read_ticks"] > 0 and figures["s_per_rollout_every_tick"] > 0
