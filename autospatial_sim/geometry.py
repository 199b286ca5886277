"""Planar geometry shared by the crowd, the collision checks and the renderer."""
from __future__ import annotations

import numpy as np


def rotation_2d(yaw: float) -> np.ndarray:
    """Rotation matrix that turns robot-frame vectors into world-frame vectors."""
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s], [s, c]])


def point_segment_distance(points: np.ndarray, segments: np.ndarray) -> np.ndarray:
    """Distance from each point (N, 2) to each segment (M, 4: x0, y0, x1, y1) -> (N, M)."""
    points = np.atleast_2d(np.asarray(points, float))
    segments = np.asarray(segments, float).reshape(-1, 4)
    a, b = segments[:, :2], segments[:, 2:]
    ab = b - a
    length_sq = np.maximum((ab**2).sum(axis=1), 1e-12)
    ap = points[:, None, :] - a[None, :, :]
    t = np.clip((ap * ab[None]).sum(axis=2) / length_sq, 0.0, 1.0)
    closest = a[None] + t[..., None] * ab[None]
    return np.linalg.norm(points[:, None, :] - closest, axis=2)


def box_segments(center: tuple[float, float], size: tuple[float, float], yaw: float = 0.0) -> np.ndarray:
    """The four edges (4, 4) of a rectangle of `size` (length along x, width along y)."""
    hx, hy = size[0] / 2.0, size[1] / 2.0
    corners = np.array([[hx, hy], [-hx, hy], [-hx, -hy], [hx, -hy]]) @ rotation_2d(yaw).T + center
    return np.hstack([corners, np.roll(corners, -1, axis=0)])
