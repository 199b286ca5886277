"""The PyBullet world seen by the robot's camera: ground, walls, props, pedestrians.

One `BulletClient` in DIRECT mode per environment. The tiny (CPU) renderer by default; the EGL
plugin when asked for, or on `auto` where a GPU device node exists.
"""
from __future__ import annotations

import importlib.util
import math
import os

import numpy as np
from numba import njit

from . import _pybullet  # noqa: F401  (imported quietly first)
import pybullet as p
import pybullet_data
from pybullet_utils import bullet_client

from . import visibility
from .bodies import BODY_TYPES, random_style
from .quiet import quiet_native_output
from .camera import CameraConfig, project, projection_matrix, view_matrix
from .scene import SceneSpec

WALL_COLOR = (0.78, 0.74, 0.68, 1.0)
PROP_COLOR = (0.45, 0.33, 0.22, 1.0)


def egl_available() -> bool:
    return importlib.util.find_spec("eglRenderer") is not None


def choose_renderer(name: str) -> str:
    if name not in ("auto", "tiny", "egl"):
        raise ValueError(f"renderer must be 'auto', 'tiny' or 'egl', got {name!r}")
    if name == "auto":
        return "egl" if egl_available() and os.path.exists("/dev/nvidiactl") else "tiny"
    if name == "egl" and not egl_available():
        raise RuntimeError("renderer='egl' asked for, but the eglRenderer plugin is not installed")
    return name


class WorldRenderer:
    def __init__(self, camera: CameraConfig, renderer: str = "auto"):
        self.camera = camera
        self.renderer = choose_renderer(renderer)
        with quiet_native_output():  # the native library greets on stdout
            self.client = bullet_client.BulletClient(connection_mode=p.DIRECT)
        self.client.setAdditionalSearchPath(pybullet_data.getDataPath())
        if self.renderer == "egl":
            plugin = importlib.util.find_spec("eglRenderer").origin
            self.client.loadPlugin(plugin, "_eglRendererPlugin")
        self._projection = projection_matrix(camera)
        self.bodies: list = []
        self._first_uid = 0

    def close(self) -> None:
        try:
            self.client.disconnect()
        except p.error:  # already disconnected
            pass

    # ---------------------------------------------------------------- building
    def build(self, spec: SceneSpec, n_pedestrians: int, rng: np.random.Generator) -> None:
        c = self.client
        c.resetSimulation()
        with quiet_native_output():
            c.loadURDF("plane.urdf", useFixedBase=True)
        for (x0, y0, x1, y1), h, t in zip(spec.walls, spec.wall_heights, spec.wall_thickness):
            length = math.hypot(x1 - x0, y1 - y0)
            self._box(((x0 + x1) / 2, (y0 + y1) / 2), (length + t, t, h), math.atan2(y1 - y0, x1 - x0), WALL_COLOR)
        for prop in spec.props:
            self._box(prop["center"], prop["size"], math.radians(prop["yaw_deg"]), PROP_COLOR)
        body_type = BODY_TYPES[spec.body]
        self.bodies = [body_type(c, random_style(rng)) for _ in range(n_pedestrians)]
        self._heights = np.array([b.height for b in self.bodies])
        self._faces, self._face_heights = spec.obstacle_segments, spec.obstacle_heights
        # pedestrians are created last, so their body ids are one contiguous run
        ids = [b.uid for b in self.bodies]
        self._first_uid = ids[0] if ids else 0
        assert ids == list(range(self._first_uid, self._first_uid + len(ids)))

    def _box(self, center, size, yaw, color) -> int:
        half = [size[0] / 2, size[1] / 2, size[2] / 2]
        col = self.client.createCollisionShape(p.GEOM_BOX, halfExtents=half)
        vis = self.client.createVisualShape(p.GEOM_BOX, halfExtents=half, rgbaColor=color)
        return self.client.createMultiBody(0, col, vis, [center[0], center[1], half[2]],
                                           p.getQuaternionFromEuler([0, 0, yaw]))

    def restyle(self, index: int, rng: np.random.Generator) -> None:
        """A replaced pedestrian is a new person: new clothes (the body keeps its height)."""
        self.bodies[index].apply_style(random_style(rng))

    # ---------------------------------------------------------------- per step
    def set_pedestrians(self, positions: np.ndarray, yaws: np.ndarray, walked: np.ndarray, moving: np.ndarray) -> None:
        for body, (x, y), yaw, w, m in zip(self.bodies, positions.tolist(), yaws.tolist(), walked.tolist(),
                                           moving.tolist()):
            body.set_pose(x, y, yaw, w, m)

    def render(self, T_world_camera: np.ndarray) -> tuple[np.ndarray, list[list[int] | None]]:
        """RGB image (H, W, 3) uint8, and the visible 2-D box [x0, y0, x1, y1] (x1, y1 exclusive) of
        each pedestrian in it, from the segmentation mask; None for those not seen."""
        cam = self.camera
        renderer = p.ER_BULLET_HARDWARE_OPENGL if self.renderer == "egl" else p.ER_TINY_RENDERER
        _, _, rgba, _, seg = self.client.getCameraImage(
            cam.width, cam.height, view_matrix(T_world_camera), self._projection, renderer=renderer,
            flags=p.ER_NO_SEGMENTATION_MASK if not self.bodies else 0)
        rgb = np.ascontiguousarray(np.asarray(rgba, np.uint8).reshape(cam.height, cam.width, 4)[:, :, :3])
        if not self.bodies:
            return rgb, []
        seg = np.asarray(seg, np.int32).reshape(cam.height, cam.width)
        boxes = _boxes(seg, self._first_uid, len(self.bodies)).tolist()
        return rgb, [box if box[0] >= 0 else None for box in boxes]

    def visible_fractions(self, T_world_camera: np.ndarray, positions: np.ndarray) -> np.ndarray:
        """Fraction of sample points on each body that are in the image and not hidden (see visibility)."""
        n = len(self.bodies)
        if n == 0:
            return np.zeros(0)
        cam = self.camera
        eye = T_world_camera[:3, 3]
        pts = visibility.sample_points(eye, positions, self._heights)
        uv, depth = project(pts.reshape(-1, 3), T_world_camera, cam.K)
        in_view = ((depth > cam.near) & (depth < cam.far) & (uv[:, 0] >= 0) & (uv[:, 0] < cam.width)
                   & (uv[:, 1] >= 0) & (uv[:, 1] < cam.height)).reshape(pts.shape[:2])
        hidden = visibility.hidden_points(eye, pts, positions, self._heights, self._faces, self._face_heights)
        return (in_view & ~hidden).mean(axis=1)


@njit(cache=True)
def _boxes(seg, first_uid, n):
    """Bounding box (x1, y1 exclusive) of the pixels of body ids first_uid .. first_uid + n - 1 in
    one pass over the mask; rows of -1 for ids not in it."""
    box = np.full((n, 4), -1, np.int64)
    for y in range(seg.shape[0]):
        for x in range(seg.shape[1]):
            k = seg[y, x] - first_uid
            if 0 <= k < n:
                if box[k, 0] < 0:
                    box[k, 0], box[k, 1], box[k, 2], box[k, 3] = x, y, x + 1, y + 1
                else:
                    box[k, 0], box[k, 2] = min(box[k, 0], x), max(box[k, 2], x + 1)
                    box[k, 3] = y + 1  # rows come in order
    return box
