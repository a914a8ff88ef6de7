"""bench/expert_turns.py: the growing-aims variant of a scene is the same plan with every aim growing."""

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


def test_the_growing_variant_changes_every_aim_and_nothing_else(tmp_path):
    variant = load_bench().with_growing_aims("course", 0.3, tmp_path)
    shipped = ScriptedExpert(SimRobot("course", seed=2, render=False)).plan
    growing = ScriptedExpert(SimRobot(str(variant), seed=2, render=False)).plan
    assert len(growing) == len(shipped) and sum(isinstance(s, Aim) for s in shipped) >= 3
    for before, after in zip(shipped, growing):
        if isinstance(before, Aim):
            assert before.grow == 0.0 and after.grow == 0.3
            assert repr(after).replace("grow=0.3", "grow=0.0") == repr(before)
        else:
            assert repr(after) == repr(before)
