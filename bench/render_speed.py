"""How long do all 19 views take? Milliseconds per call of `Renderer.render` on the renderer's test scene
(floor, walls, slope, objects, a bent 4.6 m body with 19 cameras), for the GL and the numpy backends at
96x96 (learning) and 320x240 (looking). The body sways a little every frame, so each frame rebuilds and
uploads its geometry as in the simulator.

Baseline, measured in the same run: the same GL renderer called once per camera (19 draws and 19
readbacks per frame instead of one instanced draw and one readback); `gl_one_pass_speedup` is the ratio.

    .venv/bin/python bench/render_speed.py [--frames 30] [--numpy-frames 3]

Prints one JSON line at the end. Goal: gl_96x96_ms <= 20 on 2 CPU cores (llvmpipe).
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np

from panovine.sim.backends import make_renderer
from panovine.sim.render import CameraSet, Tube
from panovine.sim.render_scene import demo_scene

SIZES = {"96x96": (96, 96), "320x240": (240, 320)}
GL_TARGET_MS = 20.0


def swaying_scenes(frames: int):
    """The demo scene with the body swayed sideways by up to 5 cm, a new pose per frame."""
    primitives, (tube,), cameras = demo_scene()
    s = np.linspace(0.0, 1.0, len(tube.points))[:, None]
    for frame in range(frames):
        offset = 0.05 * np.sin(0.3 * frame) * s * np.array([0.0, 1.0, 0.0])
        poses = cameras.world_from_camera.copy()
        poses[:, 1, 3] += 0.05 * np.sin(0.3 * frame) * np.linspace(0.0, 1.0, len(poses))
        swayed = Tube(tube.points + offset, tube.radius, tube.colors)
        yield primitives, [swayed], CameraSet(poses, cameras.visible, cameras.hfov_deg)


def ms_per_frame(renderer, frames: int, per_camera: bool = False) -> float:
    """Median wall milliseconds per frame (after one warm-up frame)."""
    times = []
    for index, (primitives, tubes, cameras) in enumerate(swaying_scenes(frames + 1)):
        started = time.perf_counter()
        if per_camera:
            for camera in range(len(cameras.visible)):
                one = slice(camera, camera + 1)
                single = CameraSet(cameras.world_from_camera[one], cameras.visible[one], cameras.hfov_deg)
                renderer.render(primitives, tubes, single)
        else:
            renderer.render(primitives, tubes, cameras)
        if index:
            times.append(time.perf_counter() - started)
    return float(np.median(times) * 1e3)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=30, help="GL frames per size (default 30)")
    parser.add_argument("--numpy-frames", type=int, default=3, help="numpy frames per size (default 3)")
    args = parser.parse_args()

    figures: dict[str, object] = {"cameras": 19, "cpu_cores": os.cpu_count()}
    for name, (height, width) in SIZES.items():
        with make_renderer(height, width, "gl") as gl:
            figures[f"gl_{name}_ms"] = round(ms_per_frame(gl, args.frames), 2)
            if name == "96x96":
                figures["gl_per_camera_96x96_ms"] = round(ms_per_frame(gl, args.frames, per_camera=True), 2)
        with make_renderer(height, width, "numpy") as ray_caster:
            figures[f"numpy_{name}_ms"] = round(ms_per_frame(ray_caster, args.numpy_frames), 1)
        print(f"{name}: gl {figures[f'gl_{name}_ms']} ms, numpy {figures[f'numpy_{name}_ms']} ms", flush=True)
    figures["gl_one_pass_speedup"] = round(figures["gl_per_camera_96x96_ms"] / figures["gl_96x96_ms"], 2)
    figures["numpy_over_gl_96x96"] = round(figures["numpy_96x96_ms"] / figures["gl_96x96_ms"], 1)
    figures["gl_96x96_within_target"] = figures["gl_96x96_ms"] <= GL_TARGET_MS
    print(json.dumps(figures))


if __name__ == "__main__":
    main()
