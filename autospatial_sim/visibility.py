"""How much of each pedestrian the camera sees: sample points on the body, sight lines tested
against the other bodies (upright cylinders) and the walls and props (vertical faces).

Pure numpy, so it costs nothing per moved body (the physics engine's own ray test would first
recompute the bounds of every articulated link that moved).
"""
from __future__ import annotations

import numpy as np

BODY_RADIUS = 0.22      # m, the body seen from the side, narrower than the 0.3 m personal radius
HEIGHT_FRACTIONS = np.array([0.08, 0.25, 0.42, 0.58, 0.75, 0.92])
SIDE_FRACTIONS = np.array([-0.8, 0.0, 0.8])  # of BODY_RADIUS, across the line of sight


def sample_points(eye: np.ndarray, positions: np.ndarray, heights: np.ndarray) -> np.ndarray:
    """(n, k, 3) points spread over each body, facing the camera."""
    n = len(positions)
    to_ped = positions - eye[:2]
    side = np.stack([-to_ped[:, 1], to_ped[:, 0]], axis=1)
    side /= np.maximum(np.sqrt((side * side).sum(axis=1)), 1e-9)[:, None]
    xy = positions[:, None, :] + side[:, None, :] * (SIDE_FRACTIONS * BODY_RADIUS)[None, :, None]  # (n, S, 2)
    z = heights[:, None] * HEIGHT_FRACTIONS[None, :]                                               # (n, H)
    h, s = len(HEIGHT_FRACTIONS), len(SIDE_FRACTIONS)
    pts = np.empty((n, h, s, 3))
    pts[..., :2] = xy[:, None, :, :]
    pts[..., 2] = z[:, :, None]
    return pts.reshape(n, h * s, 3)


def blocked_by_bodies(eye: np.ndarray, pts: np.ndarray, positions: np.ndarray, heights: np.ndarray) -> np.ndarray:
    """(n, k) True where another pedestrian's cylinder stands between the eye and the point."""
    n, k, _ = pts.shape
    d = pts - eye                                                     # (n, k, 3) sight lines
    len_sq = np.maximum((d[..., :2] ** 2).sum(axis=-1), 1e-12)        # (n, k)
    c = positions - eye[:2]                                           # (m, 2) occluder centres
    t = (d[..., None, 0] * c[:, 0] + d[..., None, 1] * c[:, 1]) / len_sq[..., None]  # (n, k, m)
    closest = d[..., None, :2] * t[..., None] - c                     # (n, k, m, 2)
    near = (closest**2).sum(axis=-1) < BODY_RADIUS**2
    z = eye[2] + t * d[..., None, 2]
    block = near & (t > 0) & (t < 1) & (z >= 0) & (z <= heights)
    block[np.arange(n), :, np.arange(n)] = False                      # a body does not hide itself
    return block.any(axis=-1)


def blocked_by_walls(eye: np.ndarray, pts: np.ndarray, walls: np.ndarray, wall_heights: np.ndarray) -> np.ndarray:
    """(n, k) True where a wall or prop face (segment x height) crosses the sight line."""
    if not len(walls):
        return np.zeros(pts.shape[:2], bool)
    d = pts[..., None, :2] - eye[:2]                                  # (n, k, 1, 2)
    a, e = walls[:, :2], walls[:, 2:] - walls[:, :2]                  # (w, 2)
    ae = a - eye[:2]
    denom = d[..., 0] * e[:, 1] - d[..., 1] * e[:, 0]                 # (n, k, w)
    safe = np.where(np.abs(denom) < 1e-12, 1e-12, denom)
    t = (ae[:, 0] * e[:, 1] - ae[:, 1] * e[:, 0]) / safe              # along the sight line
    s = (ae[:, 0] * d[..., 1] - ae[:, 1] * d[..., 0]) / safe          # along the wall
    z = eye[2] + t * (pts[..., None, 2] - eye[2])
    return ((np.abs(denom) >= 1e-12) & (t > 0) & (t < 1) & (s >= 0) & (s <= 1) & (z <= wall_heights)).any(axis=-1)
