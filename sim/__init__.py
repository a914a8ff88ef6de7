"""Vine-robot simulator: physics, scenes, 19-camera renderer, scripted expert, the in-process SimRobot.

    from panovine.sim import SimRobot, ScriptedExpert
"""

from __future__ import annotations

_EXPORTS = {
    "SimRobot": "panovine.sim.robot",
    "ScriptedExpert": "panovine.sim.expert",
    "TaskStatus": "panovine.sim.task",
}


def __getattr__(name: str):
    # Lazy, so that `import panovine.sim.render` alone does not load the physics.
    if name in _EXPORTS:
        import importlib

        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'panovine.sim' has no attribute {name!r}")
