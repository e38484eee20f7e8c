"""Online RGB augmentation of the observed images for pose training (paper: brightness,
contrast, sharpness and blur, applied during fine-tuning against overfitting).

Each image gets its own random draw of every operation, from a ``torch.Generator`` the caller
owns (so a resumed run draws exactly what an uninterrupted one would). The operations are
torchvision's ``transforms.v2.functional`` kernels on float tensors in [0, 1].

The ranges are narrower than MegaPose's Pillow ones (brightness 0.1-6, contrast 0.2-50,
sharpness 0-50): its images are 640 x 480 photographs of many objects; ours are small crops of
glass and metal, whose few highlight pixels such factors would wipe out.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torchvision.transforms.v2.functional as TF


@dataclass
class AugmentConfig:
    """Probability and range of each operation (factor 1 = unchanged)."""

    brightness_p: float = 0.5
    brightness: tuple[float, float] = (0.6, 1.4)
    contrast_p: float = 0.5
    contrast: tuple[float, float] = (0.6, 1.4)
    sharpness_p: float = 0.3
    sharpness: tuple[float, float] = (0.0, 4.0)
    blur_p: float = 0.4
    blur_sigma: tuple[float, float] = (0.1, 1.2)   # pixels of the augmented image
    blur_kernel: int = 5


def _uniform(gen: torch.Generator, lo_hi: tuple[float, float]) -> float:
    lo, hi = lo_hi
    return float(lo + (hi - lo) * torch.rand((), generator=gen))


def augment_images(images: torch.Tensor, gen: torch.Generator, cfg: AugmentConfig | None = None) -> torch.Tensor:
    """Augmented copies of ``images`` (B, 3, H, W) float in [0, 1], one random draw per image.

    Every decision is drawn for every image whether applied or not, so the generator advances by
    the same amount for any outcome (the stream stays aligned between runs).
    """
    cfg = cfg or AugmentConfig()
    if images.ndim != 4 or images.shape[1] != 3:
        raise ValueError(f"images: expected (B, 3, H, W), got {tuple(images.shape)}")
    out = []
    for img in images:
        u = torch.rand(4, generator=gen).tolist()
        b, c, s, sigma = (_uniform(gen, r) for r in (cfg.brightness, cfg.contrast, cfg.sharpness, cfg.blur_sigma))
        if u[0] < cfg.brightness_p:
            img = TF.adjust_brightness(img, b)
        if u[1] < cfg.contrast_p:
            img = TF.adjust_contrast(img, c)
        if u[2] < cfg.sharpness_p:
            img = TF.adjust_sharpness(img, s)
        if u[3] < cfg.blur_p:
            img = TF.gaussian_blur(img, [cfg.blur_kernel, cfg.blur_kernel], [sigma, sigma])
        out.append(img.clamp(0.0, 1.0))
    return torch.stack(out)
