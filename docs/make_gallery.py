"""Render `docs/images/gallery.png`: one camera frame of every shipped scene, seed 0.

    python docs/make_gallery.py [--renderer tiny|egl|auto] [--width 240 --height 180] [--cols 6] [--steps 8]

Each tile is the env's own observation (the world as a policy sees it) after a few steps of the
robot driving straight, labelled with the scene's name.
"""
from __future__ import annotations

import argparse
from pathlib import Path

import cv2
import numpy as np

from autospatial_common.args import positive_int
from autospatial_sim import make_env
from autospatial_sim.camera import CameraConfig
from autospatial_sim.scene import available_scenes

OUT = Path(__file__).resolve().parent / "images" / "gallery.png"


def frame(scene: str, renderer: str, camera: CameraConfig, steps: int) -> np.ndarray:
    env = make_env(scene, camera=camera, renderer=renderer)
    try:
        obs, _ = env.reset(seed=0)
        for _ in range(steps):
            obs, _, terminated, truncated, _ = env.step(np.array([0.6, 0.0], np.float32))
            if terminated or truncated:
                break
        image = np.ascontiguousarray(obs["image"][:, :, ::-1])
    finally:
        env.close()
    cv2.putText(image, scene, (6, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 3, cv2.LINE_AA)
    cv2.putText(image, scene, (6, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA)
    return image


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--renderer", default="tiny", choices=["tiny", "egl", "auto"])
    parser.add_argument("--width", type=positive_int, default=240)
    parser.add_argument("--height", type=positive_int, default=180)
    parser.add_argument("--cols", type=positive_int, default=6, help="tiles per row (default 6)")
    parser.add_argument("--steps", type=positive_int, default=8, help="steps before the frame (default 8)")
    parser.add_argument("--out", type=Path, default=OUT)
    args = parser.parse_args()
    camera = CameraConfig(width=args.width, height=args.height)
    tiles = [frame(s, args.renderer, camera, args.steps) for s in available_scenes()]
    cols = args.cols
    while len(tiles) % cols:
        tiles.append(np.zeros_like(tiles[0]))
    grid = np.vstack([np.hstack(tiles[r:r + cols]) for r in range(0, len(tiles), cols)])
    args.out.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(args.out), grid)
    print(f"wrote {args.out} ({grid.shape[1]}x{grid.shape[0]})")


if __name__ == "__main__":
    main()
