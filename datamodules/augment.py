"""Training-only augmentation of the BOP reader's images: photometric, and the camera-roll draw
(its geometry is in ``roll``)."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

__all__ = ["Augment"]


@dataclass
class Augment:
    """Training-only photometric augmentation (all probabilities / strengths configurable).

    Attributes:
        color_prob: chance of a colour jitter: brightness x U(1 -+ brightness), contrast
            x U(1 -+ contrast), saturation x U(1 -+ saturation).
        blur_prob: chance of a Gaussian blur with sigma ~ U(0.3, blur_sigma) pixels.
        noise_prob: chance of additive Gaussian noise of std ~ U(0, noise_std).
        bg_prob: chance of replacing the background (pixels outside every visible mask) with
            random smooth colour noise; only where the split has masks.
        roll_prob: chance of rolling the camera about its optical axis by U(-roll_deg,
            roll_deg) degrees (``datamodules.roll``: image, depth, masks, poses and the
            neighbour views together; a geometric change, applied before the photometric ones).
            0 draws nothing, so the other draws are those of a run without the option.
    """

    color_prob: float = 0.8
    brightness: float = 0.3
    contrast: float = 0.3
    saturation: float = 0.3
    blur_prob: float = 0.3
    blur_sigma: float = 1.5
    noise_prob: float = 0.3
    noise_std: float = 0.03
    bg_prob: float = 0.3
    roll_prob: float = 0.0
    roll_deg: float = 30.0

    def __post_init__(self) -> None:
        if not 0.0 <= float(self.roll_prob) <= 1.0:
            raise ValueError(f"data.augment.roll_prob must be in [0, 1], got {self.roll_prob}")
        if not 0.0 <= float(self.roll_deg) <= 180.0:
            raise ValueError(f"data.augment.roll_deg must be in [0, 180] degrees, got {self.roll_deg}")

    def roll_angle(self, rng: np.random.Generator) -> float | None:
        """The camera roll of one training view, radians, or ``None`` for none."""
        if self.roll_prob <= 0 or self.roll_deg <= 0 or rng.random() >= self.roll_prob:
            return None
        return float(np.deg2rad(rng.uniform(-self.roll_deg, self.roll_deg)))

    def __call__(self, rgb: np.ndarray, fg: np.ndarray | None, rng: np.random.Generator) -> np.ndarray:
        """``rgb (H, W, 3)`` float [0, 1]; ``fg (H, W)`` bool union of visible masks or ``None``."""
        out = rgb
        if fg is not None and rng.random() < self.bg_prob:
            H, W = fg.shape
            small = rng.uniform(0, 1, (max(H // 16, 2), max(W // 16, 2), 3)).astype(np.float32)
            bg = cv2.resize(small, (W, H), interpolation=cv2.INTER_CUBIC).clip(0, 1)
            out = np.where(fg[..., None], out, bg)
        if rng.random() < self.color_prob:
            b = rng.uniform(1 - self.brightness, 1 + self.brightness)
            c = rng.uniform(1 - self.contrast, 1 + self.contrast)
            s = rng.uniform(1 - self.saturation, 1 + self.saturation)
            mean = out.mean()
            out = (out - mean) * c + mean
            gray = out.mean(-1, keepdims=True)
            out = (gray + (out - gray) * s) * b
        if rng.random() < self.blur_prob:
            out = cv2.GaussianBlur(out.astype(np.float32), (0, 0), rng.uniform(0.3, self.blur_sigma))
        if rng.random() < self.noise_prob:
            out = out + rng.normal(0, rng.uniform(0, self.noise_std), out.shape)
        return np.clip(out, 0, 1).astype(np.float32)
