"""Reading dataset images."""
from __future__ import annotations

from pathlib import Path

import numpy as np


def load_rgb(path: str | Path) -> np.ndarray:
    """An (H, W, 3) RGB uint8 array from an image file (a clear error naming the file)."""
    import cv2

    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if image is None:
        raise ValueError(f"{path}: cannot read image (missing or not an image)")
    return np.ascontiguousarray(image[..., ::-1])
