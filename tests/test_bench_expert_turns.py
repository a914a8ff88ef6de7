"""bench/expert_turns.py: its two variants of a scene are the same plan, every aim standing or growing."""

from __future__ import annotations

import importlib.util
from pathlib import Path

from panovine.sim.expert import Aim, ScriptedExpert
from panovine.sim.robot import SimRobot

BENCH = Path(__file__).resolve().parents[1] / "bench" / "expert_turns.py"


def load_bench():
    spec = importlib.util.spec_from_file_location("expert_turns", BENCH)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_variants_differ_in_every_aims_growth_and_nothing_else(tmp_path):
    bench = load_bench()
    standing, growing = (ScriptedExpert(SimRobot(str(bench.with_aims_growing("course", grow, tmp_path)), seed=2, render=False)).plan
                         for grow in (0.0, 0.3))
    assert len(growing) == len(standing) and sum(isinstance(step, Aim) for step in standing) >= 3
    for still, moving in zip(standing, growing):
        if isinstance(still, Aim):
            assert still.grow == 0.0 and moving.grow == 0.3
            assert repr(moving).replace("grow=0.3", "grow=0.0") == repr(still)
        else:
            assert repr(moving) == repr(still)
