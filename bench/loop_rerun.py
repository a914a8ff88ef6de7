"""The control loop's period with and without the Rerun view (`--rerun-save`), in the same run.

The scripted expert drives the in-process simulator through a reach episode, observing every step (the
19 views rendered, as `sim collect` does), twice without and twice with a RerunListener writing an .rrd:
- free-running (virtual time, as fast as the machine goes): the wall-clock period of a step, which is
  what the viewer's work on the loop's thread (copying the step into its queue) adds to;
- paced to real time at 15 Hz (`realtime=True`, as a person at the joystick runs it): the period the
  loop holds, its overruns, and how many steps the viewer dropped to keep up.

    python bench/loop_rerun.py [--seconds 8]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np

from panovine.app import loop
from panovine.app.controllers import ExpertDriver
from panovine.app.rerun_view import RerunListener, RerunView
from panovine.app.robots import RobotSpec, build_robot
from panovine.robot import CONTROL_HZ
from panovine.sim.scenes import write_scene_with_time_limit


class Periods(loop.Listener):
    """Observes every step and notes the wall-clock time each one was handed over."""

    def __init__(self) -> None:
        self.times: list[float] = []

    def wants_observation(self, step: int) -> bool:
        return True

    def on_step(self, robot, step) -> None:
        self.times.append(time.perf_counter())


def run(scene: Path, folder: Path, viewer: bool, realtime: bool) -> dict:
    with build_robot(RobotSpec("sim", None, task=str(scene), seed=0)) as robot:
        periods = Periods()
        listeners: list[loop.Listener] = [periods]
        if viewer:
            view = RerunView.open("bench", robot.camera_names, save=folder / f"bench_{realtime}.rrd", model=robot.model)
            listeners.append(RerunListener(view))
        result = loop.run(robot, ExpertDriver(), listeners=listeners, realtime=realtime)
        if viewer:
            listeners[-1].close()
    ms = np.diff(periods.times) * 1000
    figures = {"steps": result.steps, "period_ms_mean": round(float(ms.mean()), 2),
               "period_ms_p95": round(float(np.percentile(ms, 95)), 2), "period_ms_max": round(float(ms.max()), 2),
               "overruns": result.overruns}
    if viewer:
        figures["dropped"] = listeners[-1].dropped
    return figures


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=8.0, help="length of the reach episode (default 8 s)")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        scene = write_scene_with_time_limit("reach", args.seconds, folder)
        run(scene, folder, viewer=False, realtime=False)  # warm-up: renderer, imports, caches
        free = {"baseline": run(scene, folder, False, False), "rerun": run(scene, folder, True, False)}
        paced = {"baseline": run(scene, folder, False, True), "rerun": run(scene, folder, True, True)}
    print(json.dumps({
        "bench": "loop_rerun",
        "control_hz": CONTROL_HZ,
        "free_running": free,
        "free_running_period_ratio": round(free["rerun"]["period_ms_mean"] / free["baseline"]["period_ms_mean"], 3),
        "realtime": paced,
        "realtime_period_ratio": round(paced["rerun"]["period_ms_mean"] / paced["baseline"]["period_ms_mean"], 3),
        "realtime_p95_ratio": round(paced["rerun"]["period_ms_p95"] / paced["baseline"]["period_ms_p95"], 3),
    }))


if __name__ == "__main__":
    main()
