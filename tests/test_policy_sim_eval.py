"""bench/sim_eval.py --quick: the whole comparison pipeline (collect, train per method, evaluate on the
same seeds, table) on a tiny model and 2-second scenes."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

BENCH = Path(__file__).resolve().parents[1] / "bench" / "sim_eval.py"


def test_sim_eval_quick_runs_every_method_and_prints_the_table(tmp_path):
    done = subprocess.run([sys.executable, str(BENCH), "--quick", "--out", str(tmp_path / "se")], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-3000:] + done.stdout[-3000:]
    lines = done.stdout.strip().splitlines()
    figures = json.loads(lines[-1])
    for cell in ("course_ours", "course_no_rebalancing", "course_replay", "reach_ours", "reach_single_camera", "reach_replay"):
        assert 0.0 <= figures[cell] <= 1.0
    assert figures["quick"] is True and figures["rollouts_per_cell"] == 1
    table = [line for line in lines if line.startswith("|")]
    assert table[0] == "| method | course | reach |"
    assert {row.split("|")[1].strip() for row in table[2:]} == {"expert (demos)", "ours", "no_rebalancing", "replay", "single_camera"}
    results = sorted(p.name for p in (tmp_path / "se" / "results").iterdir())
    assert len(results) == 6
    for name in results:  # every method ran on the same seeds
        assert [r["seed"] for r in json.loads((tmp_path / "se" / "results" / name).read_text())["per_rollout"]] == [1000]
