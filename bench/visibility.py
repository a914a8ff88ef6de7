"""What the reach target's cameras see along scripted-expert episodes: the model's cameras against the
70 deg webcams they replaced, on the same paths.

    python bench/visibility.py [--seeds 2] [--control-hz 15]

For each placement and seed, one expert episode (no rendering: the geometric visibility test of
`panovine.sim.visibility`, with occlusion) and, at every control step, the cameras that frame at least
3 of the target's sample points: with the robot model's field of view, and with 70 deg on the same
path (the baseline). Figures per placement: the share of steps the target is in some view, the mean
number of views that see it while it is seen, and the distinct cameras that ever see it.
The last line printed is one JSON object with every figure.
"""

from __future__ import annotations

import argparse
import dataclasses
import json

import numpy as np

from panovine.robot import CONTROL_HZ
from panovine.sim.expert import ScriptedExpert
from panovine.sim.robot import SimRobot
from panovine.sim.scenes import SceneSpec
from panovine.sim.visibility import in_view, object_sample_points

BASELINE_HFOV_DEG = 70.0  # a plain webcam's
MIN_POINTS = 3  # as the tracking expert asks


def episode_visibility(placement: str, seed: int, hfovs: dict[str, float], control_hz: float) -> dict[str, np.ndarray]:
    """(steps, cameras) bool per field of view, along one expert episode."""
    seen = {name: [] for name in hfovs}
    with SimRobot(task="reach", seed=seed, image_size=(64, 64), render=False, picks={"placement": placement}) as robot:
        models = {name: dataclasses.replace(robot.model, camera_hfov_deg=hfov) for name, hfov in hfovs.items()}
        expert = ScriptedExpert(robot)
        target = next(o for o in robot.physics.objects if o.role == "target")
        t = robot.now()
        while not robot.task_status().done:
            points = object_sample_points(target)
            for name, model in models.items():
                seen[name].append(in_view(robot.physics, model, points, min_points=MIN_POINTS))
            robot.command(expert.act())
            t += 1.0 / control_hz
            robot.wait_until(t)
    return {name: np.array(rows) for name, rows in seen.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=2, help="episodes per placement (default 2)")
    parser.add_argument("--control-hz", type=float, default=CONTROL_HZ)
    args = parser.parse_args()
    placements = list(SceneSpec.load("reach").choices["placement"].options)
    with SimRobot(task="reach", seed=0, image_size=(64, 64), render=False) as probe:
        hfovs = {"model": probe.model.camera_hfov_deg, "baseline": BASELINE_HFOV_DEG}
    figures: dict = {"hfov_deg": hfovs, "min_points": MIN_POINTS}
    print(f"{'placement':12s} {'fov':>8s} {'in view':>8s} {'views':>6s}  cameras")
    for placement in placements:
        runs = [episode_visibility(placement, seed, hfovs, args.control_hz) for seed in range(args.seeds)]
        for name in hfovs:
            seen = np.concatenate([r[name] for r in runs])
            any_view = seen.any(axis=1)
            views = float(seen[any_view].sum(axis=1).mean()) if any_view.any() else 0.0
            cameras = np.flatnonzero(seen.any(axis=0)).tolist()
            figures[f"{placement}_{name}_in_view_share"] = round(float(any_view.mean()), 3)
            figures[f"{placement}_{name}_views_when_seen"] = round(views, 2)
            figures[f"{placement}_{name}_cameras"] = cameras
            print(f"{placement:12s} {hfovs[name]:6.0f} deg {any_view.mean():8.0%} {views:6.2f}  {cameras}")
    print(json.dumps(figures))


if __name__ == "__main__":
    main()
