"""Photometric augmentation of the camera image: exposure, white balance, sensor noise, motion
blur and JPEG compression, drawn per episode from the seed.

Pixels only: no box, mask or pose is touched, so the ground truth is the same with it or without.
Built to cost little per frame (a lookup table, a precomputed noise field, one small filter and one
JPEG round trip): the env must keep up with the raw renderer.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
from numba import njit

NOISE_PAD = 32   # px: the noise field is this much larger than the image, cropped at a random offset


@dataclass(frozen=True)
class Photometric:
    exposure_stops: float
    gains: tuple[float, float, float]   # white balance, R G B
    noise_std: float                    # grey levels
    blur_px: float                      # motion blur length
    blur_angle_deg: float
    jpeg_quality: int


def draw_photometric(world: dict, rng: np.random.Generator) -> Photometric:
    """One episode's camera response, within the ranges of a scene's ``[world]`` table."""
    wb = rng.uniform(*world["white_balance"])
    return Photometric(
        exposure_stops=float(rng.uniform(*world["exposure_stops"])),
        gains=(1.0 + wb, 1.0, 1.0 - wb),   # warm (wb > 0) to cool (wb < 0)
        noise_std=float(rng.uniform(*world["noise_std"])),
        blur_px=float(rng.uniform(*world["motion_blur_px"])),
        blur_angle_deg=float(rng.uniform(-20.0, 20.0)),   # mostly sideways: the robot turns and drives
        jpeg_quality=int(rng.integers(world["jpeg_quality"][0], world["jpeg_quality"][1] + 1)))


@njit(cache=True)
def _gain_and_noise(rgb, lut, noise, oy, ox):
    """lut[rgb] + noise (cropped at oy, ox), clipped: one pass instead of numpy's four temporaries."""
    h, w, _ = rgb.shape
    out = np.empty_like(rgb)
    for y in range(h):
        for x in range(w):
            for c in range(3):
                v = np.int16(lut[rgb[y, x, c], c]) + noise[y + oy, x + ox, c]
                out[y, x, c] = 0 if v < 0 else (255 if v > 255 else v)
    return out


class Augmenter:
    """Applies one episode's :class:`Photometric` to every frame; the per-frame noise comes from
    its own generator, so the same seed gives the same images."""

    def __init__(self, params: Photometric, width: int, height: int, rng: np.random.Generator):
        self.params = params
        gain = (2.0 ** params.exposure_stops) * np.asarray(params.gains)
        levels = np.arange(256, dtype=np.float64)[:, None] * gain[None, :]
        self._lut = np.clip(np.round(levels), 0, 255).astype(np.uint8).reshape(1, 256, 3)
        self._noise = None
        if params.noise_std > 0.05:
            field = rng.normal(0.0, params.noise_std, (height + NOISE_PAD, width + NOISE_PAD, 3))
            self._noise = np.round(field).astype(np.int16)
        self._kernel = None
        if params.blur_px >= 1.0:
            n = int(math.ceil(params.blur_px)) | 1
            k = np.zeros((n, n), np.float32)
            a = math.radians(params.blur_angle_deg)
            c = n // 2
            dx, dy = math.cos(a) * params.blur_px / 2, math.sin(a) * params.blur_px / 2
            cv2.line(k, (round(c - dx), round(c - dy)), (round(c + dx), round(c + dy)), 1.0, 1)
            self._kernel = k / k.sum()
        self._rng = rng

    def skip(self) -> None:
        """A frame the env does not render still takes its noise draw, so the frames after it
        are those of an env that rendered every step."""
        if self._noise is not None:
            self._rng.integers(0, NOISE_PAD, 2)

    def __call__(self, rgb: np.ndarray) -> np.ndarray:
        # the order light takes: blur in the optics and while moving, then the sensor's gain and
        # noise, then the compression
        out = cv2.filter2D(rgb, -1, self._kernel) if self._kernel is not None else rgb
        if self._noise is not None:
            y, x = self._rng.integers(0, NOISE_PAD, 2)
            out = _gain_and_noise(out, self._lut[0], self._noise, int(y), int(x))
        else:
            out = cv2.LUT(out, self._lut)
        if self.params.jpeg_quality < 100:
            ok, buf = cv2.imencode(".jpg", out, [cv2.IMWRITE_JPEG_QUALITY, self.params.jpeg_quality])
            out = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED)
        return np.ascontiguousarray(out)
