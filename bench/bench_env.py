"""Environment speed vs its raw parts, measured in one run on one scene with 10 pedestrians.

    python bench/bench_env.py [--steps 200]

Prints env steps/s with rendering (320x240, 640x480) and without, raw `getCameraImage` frames/s
for the same scene and camera, raw pysocialforce steps/s for the same pedestrians, and the ratios.
Targets: rendered env at 320x240 >= 0.8 x raw renderer; unrendered env >= 0.7 x raw pysocialforce.
"""
from __future__ import annotations

import argparse
import time

import numpy as np
import pybullet as p

from autospatial_sim import make_env
from autospatial_sim.camera import projection_matrix, view_matrix
from autospatial_sim.crowd import import_pysocialforce
from autospatial_sim.scene import parse_scene
from autospatial_sim.camera import CameraConfig

SCENE = {
    "name": "bench10", "time_limit": 1000.0, "dt": 0.2,
    "robot": {"start": [0.0, 0.0], "goal": [30.0, 0.0]},
    "pedestrians": {"on_goal": "new_goal", "flow": [
        {"count": 5, "start": [[3.0, 12.0], [4.0, 7.0]], "goal": [[3.0, 12.0], [-7.0, -4.0]]},
        {"count": 5, "start": [[3.0, 12.0], [-7.0, -4.0]], "goal": [[3.0, 12.0], [4.0, 7.0]]}]},
}


def interleaved_rates(ours, reference, n: int) -> tuple[float, float]:
    """Steps/s of two callables timed in alternation, so machine noise hits both alike."""
    ours(), reference()  # warm up (numba compiles on the first social-force step)
    spent = [0.0, 0.0]
    for _ in range(n):
        for k, fn in enumerate((ours, reference)):
            t0 = time.perf_counter()
            fn()
            spent[k] += time.perf_counter() - t0
    return n / spent[0], n / spent[1]


def make(**kw):
    env = make_env(parse_scene(SCENE), **kw)
    env.reset(seed=0)
    action = np.array([0.3, 0.05], np.float32)
    return env, lambda: env.step(action)


def raw_render(env):
    """getCameraImage alone, of the same world from the same (current) camera pose."""
    cam, client = env.camera, env.world.client
    proj = projection_matrix(cam)
    return lambda: client.getCameraImage(cam.width, cam.height, view_matrix(env.camera_pose()), proj,
                                         renderer=p.ER_TINY_RENDERER)


def raw_sfm(env):
    """pysocialforce alone on the env's pedestrians."""
    psf = import_pysocialforce()
    c = env.crowd
    state = np.hstack([c.positions, c.velocities, c.goals]).copy()
    segs = env.scene.obstacle_segments
    sim = psf.Simulator(state, groups=[], obstacles=[(a, c_, b, d) for a, b, c_, d in segs] or None)
    sim.peds.step_width = env.dt
    return sim.step_once


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=200, help="steps per measurement (default 200)")
    n = parser.parse_args().steps
    rows = []
    for w, h in ((320, 240), (640, 480)):
        env, step = make(camera=CameraConfig(width=w, height=h), renderer="tiny")
        rows.append((f"env rendered {w}x{h}", f"raw getCameraImage {w}x{h}",
                     *interleaved_rates(step, raw_render(env), n if w == 320 else n // 3)))
    env, step = make(camera=False)
    rows.append(("env without rendering", "raw pysocialforce step", *interleaved_rates(step, raw_sfm(env), n * 10)))
    print(f"{'measurement':<28}{'steps/s':>10}   {'reference':<28}{'steps/s':>10}{'ratio':>8}")
    for name, ref_name, ours, ref in rows:
        print(f"{name:<28}{ours:>10.1f}   {ref_name:<28}{ref:>10.1f}{ours / ref:>8.2f}")
    print("targets: rendered 320x240 >= 0.80, without rendering >= 0.70")


if __name__ == "__main__":
    main()
