"""`autospatial-sim preview`: one headless episode, a few camera frames and a top-down plot.

The robot drives with a plain go-to-goal controller (no policy package needed), so this shows
what the simulator renders and emits on a fresh install.
"""
from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np


def go_to_goal(goal_in_robot_frame: np.ndarray, v_max: float, omega_max: float) -> np.ndarray:
    heading_error = math.atan2(goal_in_robot_frame[1], goal_in_robot_frame[0])
    v = v_max * max(0.0, math.cos(heading_error))
    return np.array([v, np.clip(2.0 * heading_error, -omega_max, omega_max)], np.float32)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--scene", default="crossing", help="scene name (see scenes/) or path to a .toml (default: crossing)")
    parser.add_argument("--seed", type=int, default=0, help="episode seed (default: 0)")
    parser.add_argument("--out", default="runs/preview", help="output folder (default: runs/preview)")
    parser.add_argument("--frames", type=int, default=4, help="camera frames to save, evenly spread (default: 4)")
    parser.add_argument("--width", type=int, default=320, help="camera width in pixels (default: 320)")
    parser.add_argument("--height", type=int, default=240, help="camera height in pixels (default: 240)")


def main(args: argparse.Namespace) -> int:
    import cv2
    from tqdm import tqdm

    from . import make_env
    from .topdown import plot_topdown

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    env = make_env(args.scene, width=args.width, height=args.height)
    obs, info = env.reset(seed=args.seed)
    limit = int(round(env.scene.time_limit / env.dt))
    images, robot_path, ped_paths = [], [], {}
    r = info["robot"]
    for _ in tqdm(range(limit), desc=f"{env.scene.name} seed {args.seed}", unit="step"):
        images.append(obs["image"])
        robot_path.append((info["robot"]["x"], info["robot"]["y"]))
        for ped in info["pedestrians"]:
            ped_paths.setdefault(ped["id"], []).append(ped["world_position"])
        obs, _, terminated, truncated, info = env.step(go_to_goal(obs["goal"], r["max_speed"], r["max_angular_speed"]))
        if terminated or truncated:
            break
    robot_path.append((info["robot"]["x"], info["robot"]["y"]))
    env.close()
    picks = np.linspace(0, len(images) - 1, min(args.frames, len(images))).round().astype(int)
    frames = []
    for k in picks:
        path = out / f"frame_{k:04d}.png"
        cv2.imwrite(str(path), cv2.cvtColor(images[k], cv2.COLOR_RGB2BGR))
        frames.append(path)
    plot = plot_topdown(out / "topdown.png", np.array(robot_path), {k: np.array(v) for k, v in ped_paths.items()},
                        np.array(info["walls"]), info["robot"]["goal"], title=f"{env.scene.name}, seed {args.seed}")
    events = info["events"]
    outcome = "goal reached" if events["goal_reached"] else "collision" if events["collision"] else "time limit"
    print(f"episode: {outcome} after {info['t']:.1f} s")
    print("camera frames:", *map(str, frames), sep="\n  ")
    print(f"top-down plot: {plot}")
    return 0
