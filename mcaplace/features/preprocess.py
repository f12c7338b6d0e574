"""The paper's image preprocessing: grayscale -> histogram equalisation at full resolution -> resize."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from mcaplace.featureconf import INTERPOLATION_NAMES

INTERPOLATIONS = {name: getattr(cv2, f"INTER_{name.upper()}") for name in INTERPOLATION_NAMES}


@dataclass(frozen=True)
class Preprocess:
    """Parameters of the preprocessing; defaults are the paper's (64x48, "histogram normalised").

    `size` is (cols, rows). Equalisation runs before resizing, at the recording's own resolution.
    A constant frame stays constant (OpenCV's equalisation leaves a one-value histogram alone).
    """

    size: tuple[int, int] = (64, 48)
    equalize: bool = True
    interpolation: str = "area"

    def __post_init__(self):
        if len(self.size) != 2 or min(self.size) < 8:
            raise ValueError(f"preprocess size must be (cols, rows) of at least 8 pixels, got {self.size}")
        if self.interpolation not in INTERPOLATIONS:
            raise ValueError(f"interpolation must be one of {sorted(INTERPOLATIONS)}, got {self.interpolation!r}")
        object.__setattr__(self, "size", tuple(int(v) for v in self.size))

    def __call__(self, image: np.ndarray) -> np.ndarray:
        """One frame (H, W) or (H, W, 3) BGR, any size -> uint8 (rows, cols)."""
        if image.ndim == 3:
            image = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
        if image.dtype != np.uint8:
            image = np.clip(image, 0, 255).astype(np.uint8)
        if self.equalize:
            image = cv2.equalizeHist(image)
        if image.shape[::-1] != self.size:
            image = cv2.resize(image, self.size, interpolation=INTERPOLATIONS[self.interpolation])
        return image

    def batch(self, images) -> np.ndarray:
        """Many frames -> uint8 (N, rows, cols)."""
        return np.stack([self(im) for im in images]) if len(images) else np.empty((0, self.size[1], self.size[0]), np.uint8)
