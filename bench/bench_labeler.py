"""Labeler throughput in pedestrian instances per second on one core (target: > 100,000).

Labels synthetic sequences (a driving robot, walkers with boxes and visibility, like the
simulator's info) with ``labeler.labelling.label_sequence``: grounding, smoothed velocities,
prediction, interaction for every pedestrian, plus the marking of each frame. Building the
VQA text of the records is timed separately.

    python bench/bench_labeler.py [--frames 2000] [--peds 10] [--repeat 3]
"""
from __future__ import annotations

import argparse
import os
import time

import numpy as np

from labeler.config import LabelerConfig
from labeler.dataset import build_record
from labeler.labelling import label_sequence
from labeler.model import Camera, Frame, Pedestrian


def synthetic_frames(n_frames: int, n_peds: int, seed: int = 0) -> list[Frame]:
    rng = np.random.default_rng(seed)
    camera = Camera.pinhole(320, 240, 80.0)
    start = rng.uniform([-5, -8], [25, 8], size=(n_peds, 2))
    vel = rng.normal(0, 0.9, size=(n_peds, 2))
    frames = []
    for i in range(n_frames):
        t = 0.2 * i
        pos = start + vel * (t % 20.0)
        u = rng.uniform(0, 300, n_peds)
        peds = [Pedestrian(k, (float(pos[k, 0]), float(pos[k, 1])), (float(vel[k, 0]), float(vel[k, 1])),
                           (float(u[k]), 60.0, float(u[k]) + 20.0, 160.0) if k % 4 else None,
                           float(rng.uniform(0.0, 1.0)), k // 3 if k % 2 else None)
                for k in range(n_peds)]
        frames.append(Frame(t, (0.8 * t % 30.0, 0.0, 0.0), peds, (0.8, 0.0), camera, frame_id=i))
    return frames


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--frames", type=int, default=2000)
    parser.add_argument("--peds", type=int, default=10, help="pedestrians per frame")
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})  # one core
    frames = synthetic_frames(args.frames, args.peds)
    instances = args.frames * args.peds
    config = LabelerConfig()
    best = float("inf")
    for _ in range(args.repeat):
        start = time.perf_counter()
        labelled = label_sequence(frames, config)
        best = min(best, time.perf_counter() - start)
    marked = sum(len(lf.pedestrians) for lf in labelled)
    start = time.perf_counter()
    for lf in labelled:
        build_record(lf, f"bench-f{lf.frame.frame_id:04d}", "bench", "bench", 0)
    text_s = time.perf_counter() - start
    print(f"labeler: {instances} pedestrian instances ({args.frames} frames x {args.peds}) in {best:.3f} s "
          f"-> {instances / best:,.0f} instances/s on one core (target > 100,000)")
    print(f"VQA text: {len(labelled)} records, {marked} marked pedestrians in {text_s:.3f} s "
          f"-> {len(labelled) / text_s:,.0f} records/s")


if __name__ == "__main__":
    main()
