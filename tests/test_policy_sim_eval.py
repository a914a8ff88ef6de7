"""bench/sim_eval.py --quick: the whole comparison pipeline (collect, train per method, evaluate on the
same seeds, table, JSON, chart) on a tiny model and 2-second scenes."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from panovine.app.rollouts import SNAPSHOT_EVERY_S
from panovine.episodes import EpisodeStore

BENCH = Path(__file__).resolve().parents[1] / "bench" / "sim_eval.py"
ROWS = {
    "course": {"expert", "ours", "ours_black_frames", "takeover", "takeover_black_frames", "no_rebalancing", "replay", "privileged",
               "proprio_only"},
    "reach": {"expert", "ours", "ours_black_frames", "ours_held_out_object", "takeover", "takeover_black_frames", "single_camera",
              "replay", "privileged", "proprio_only"},
}


def test_sim_eval_quick_runs_every_row_and_writes_table_json_and_chart(tmp_path):
    out = tmp_path / "se"
    done = subprocess.run([sys.executable, str(BENCH), "--quick", "--out", str(out)], capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:] + done.stdout[-3000:]
    lines = done.stdout.strip().splitlines()
    figures = json.loads(lines[-1])
    assert figures["rollouts_per_cell"] == 1
    for task, rows in ROWS.items():
        for row in rows:
            assert 0.0 <= figures[f"{task}_{row}"] <= 1.0
    table = [line for line in lines if line.startswith("|")]
    assert table[0] == "| method | course | reach |" and len(table) == 2 + 11

    report = json.loads((out / "sim_eval.json").read_text())
    assert report["quick"] is True and report["evaluation_seeds"] == "1000-1000"
    assert report["command"].endswith("--quick --out " + str(out)) and report["wall_s"] > 0
    assert report["jobs"]["reach.zarr"] > 0 and report["jobs"]["runs/takeover_reach/latest/config.json"] > 0
    assert report["jobs"]["results/ours_black_frames_course.json"] > 0 and len(report["jobs"]) == 2 + 10 + 2 + 19
    assert {task: set(cells) for task, cells in report["tasks"].items()} == ROWS
    for cells in report["tasks"].values():
        for c in cells.values():
            assert c["rollouts"] == 1 and c["successes"] in (0, 1)
            low, high = c["ci95"]
            assert 0.0 <= low <= c["success_rate"] <= high <= 1.0
    assert (out / "sim_eval.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (out / "sim_eval.md").read_text().splitlines()[0] == table[0]

    # every policy row ran on the same seed; the privileged and blind rows never saw a camera
    for path in (out / "results").glob("*.json"):
        data = json.loads(path.read_text())
        if "per_rollout" in data:
            assert [r["seed"] for r in data["per_rollout"]] == [1000]
    for task in ROWS:
        privileged = json.loads((out / "runs" / f"privileged_{task}" / "latest" / "config.json").read_text())
        assert privileged["cameras"] == [] and privileged["config"]["data"]["privileged"] is True and privileged["privileged_dim"] > 0
        ours = json.loads((out / "runs" / f"ours_{task}" / "latest" / "config.json").read_text())
        assert len(ours["cameras"]) == 19 and ours["config"]["data"]["privileged"] is False and ours["privileged_dim"] == 0
        assert ours["config"]["model"]["aux_loss_weight"] == 1.0 and privileged["config"]["model"]["aux_loss_weight"] == 0
        assert ours["config"]["model"]["aux_token"] is (task == "course") and privileged["config"]["model"]["aux_token"] is False
        # the bounds train like ours in all but sight: decisive windows oversampled alike
        assert privileged["config"]["data"]["decisive_weight"] == ours["config"]["data"]["decisive_weight"] == 10

    # one DAgger-style round per task: ours drove, the expert took over, and the same training ran on demos + recoveries
    for task in ROWS:
        demos = EpisodeStore(out / f"{task}.zarr").episodes
        aggregate = EpisodeStore(out / f"{task}_takeover.zarr").episodes
        assert [e.seed for e in aggregate[: len(demos)]] == [e.seed for e in demos]
        recoveries = aggregate[len(demos) :]
        assert recoveries and all(e.info["takeover_policy"] == str(out / "runs" / f"ours_{task}" / "latest") for e in recoveries)
        assert all(e.seed >= 500 for e in recoveries)
        if task == "reach":  # handed over at a time drawn in the first second
            assert all(0.0 <= e.info["takeover_s"] < 1.0 for e in recoveries)
        else:  # handed over in the second before ours' failure began (at the snapshot before that moment)
            assert all(e.info["policy_failure"]
                       and 0.0 <= e.info["policy_trouble_s"] - e.info["takeover_s"] <= 1.0 + SNAPSHOT_EVERY_S
                       for e in recoveries)
        takeover = json.loads((out / "runs" / f"takeover_{task}" / "latest" / "config.json").read_text())
        assert takeover["config"]["data"]["store"] == str(out / f"{task}_takeover.zarr")

    # a rerun in the same directory reuses every finished job and says so: the same table (every cell
    # finished in the directory), no job run; its videos are one success and one failure of the rows asked
    # for, each rerun on one seed
    videos = tmp_path / "videos"
    again = subprocess.run([sys.executable, str(BENCH), "--quick", "--out", str(out), "--videos", str(videos),
                            "--tasks", "course", "--methods", "ours,replay,expert"], capture_output=True, text=True, timeout=600)
    assert again.returncode == 0, again.stderr[-3000:]
    assert [line for line in again.stdout.splitlines() if line.startswith("|")] == table
    rerun = json.loads((out / "sim_eval.json").read_text())
    assert set(rerun["jobs"]) == {"course.zarr", "results/ours_course.json", "runs/ours_course/latest/config.json",
                                  "results/replay_course.json", "results/expert_course.json"}
    assert set(rerun["jobs"].values()) == {None} and rerun["tasks"] == report["tasks"]
    expected = set()
    for row in ("ours", "replay"):
        (rollout,) = json.loads((out / "results" / f"{row}_course.json").read_text())["per_rollout"]
        expected.add(f"course_{row}_{'success' if rollout['success'] else 'failure'}_seed1000.mp4")
    assert {p.name for p in videos.iterdir()} == expected
    assert all(p.stat().st_size > 1000 for p in videos.iterdir())

    bad = subprocess.run([sys.executable, str(BENCH), "--quick", "--out", str(out), "--methods", "ours,unknown"],
                         capture_output=True, text=True, timeout=600)
    assert bad.returncode == 2 and "unknown: expected some of" in bad.stderr
