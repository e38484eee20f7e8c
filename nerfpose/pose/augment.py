"""Online RGB augmentation of the observed images for pose training (paper: brightness,
contrast, sharpness and blur, applied during fine-tuning against overfitting).

Each image gets its own random draw of every operation, from a ``torch.Generator`` the caller
owns (so a resumed run draws exactly what an uninterrupted one would). The operations are
torchvision's ``transforms.v2.functional`` kernels on float tensors in [0, 1].

The ranges are narrower than MegaPose's Pillow ones (brightness 0.1-6, contrast 0.2-50,
sharpness 0-50): its images are 640 x 480 photographs of many objects; ours are small crops of
glass and metal, whose few highlight pixels such factors would wipe out.

``AugmentConfig.strong()`` adds hue and saturation shifts, pixel noise and occluding patches
(CosyPose-style random erasing, filled from another image of the batch) over part of the object's
box: glass shows the floor through it, so a refiner that fits its training floors generalises
less than its training error says. Off by default; an operation with probability 0 draws nothing,
so runs saved before these existed draw the same stream.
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
    # off unless asked for (strong())
    hue_p: float = 0.0
    hue: tuple[float, float] = (-0.05, 0.05)          # fraction of the hue circle
    saturation_p: float = 0.0
    saturation: tuple[float, float] = (0.5, 1.5)
    noise_p: float = 0.0
    noise_sigma: tuple[float, float] = (0.0, 0.03)   # std of per-pixel Gaussian noise, in [0, 1] units
    occlusion_p: float = 0.0
    occlusion_size: tuple[float, float] = (0.2, 0.5)  # patch side as a fraction of the box's side

    @classmethod
    def strong(cls) -> "AugmentConfig":
        """The default operations plus hue, saturation, noise and occluding patches."""
        return cls(hue_p=0.5, saturation_p=0.5, noise_p=0.5, occlusion_p=0.3)

    @property
    def is_strong(self) -> bool:
        return self.hue_p > 0 or self.saturation_p > 0 or self.noise_p > 0 or self.occlusion_p > 0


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
        if cfg.hue_p > 0 and float(torch.rand((), generator=gen)) < cfg.hue_p:
            img = TF.adjust_hue(img.clamp(0.0, 1.0), _uniform(gen, cfg.hue))
        if cfg.saturation_p > 0 and float(torch.rand((), generator=gen)) < cfg.saturation_p:
            img = TF.adjust_saturation(img, _uniform(gen, cfg.saturation))
        if cfg.noise_p > 0 and float(torch.rand((), generator=gen)) < cfg.noise_p:
            img = img + _uniform(gen, cfg.noise_sigma) * torch.randn(img.shape, generator=gen)
        out.append(img.clamp(0.0, 1.0))
    return torch.stack(out)


def occlude_images(images: torch.Tensor, boxes, gen: torch.Generator, cfg: AugmentConfig) -> torch.Tensor:
    """``images`` (B, 3, H, W) with, for each image with probability ``occlusion_p``, one rectangle
    over part of its object's box ``boxes[i]`` (x0, y0, x1, y1, pixels) replaced by the same window of
    another image of the batch (a textured occluder, not a flat colour the network could learn to
    ignore). With a batch of one image the window comes from that image mirrored."""
    if cfg.occlusion_p <= 0:
        return images
    out = images.clone()
    n, _, H, W = images.shape
    for i in range(n):
        if float(torch.rand((), generator=gen)) >= cfg.occlusion_p:
            continue
        x0, y0, x1, y1 = (float(v) for v in boxes[i])
        bw, bh = max(x1 - x0, 1.0), max(y1 - y0, 1.0)
        pw, ph = _uniform(gen, cfg.occlusion_size) * bw, _uniform(gen, cfg.occlusion_size) * bh
        cx, cy = x0 + bw * float(torch.rand((), generator=gen)), y0 + bh * float(torch.rand((), generator=gen))
        c0, c1 = int(max(0, round(cx - pw / 2))), int(min(W, round(cx + pw / 2)))
        r0, r1 = int(max(0, round(cy - ph / 2))), int(min(H, round(cy + ph / 2)))
        if n > 1:
            j = int(torch.randint(n - 1, (), generator=gen))
            src = images[j + (j >= i)]  # any image but this one
        else:
            src = images[i].flip(-1)
        if c1 > c0 and r1 > r0:
            out[i, :, r0:r1, c0:c1] = src[:, r0:r1, c0:c1]
    return out


def truncate_images(images: torch.Tensor, boxes, rng, p: float,
                    fraction: tuple[float, float] = (0.2, 0.7)) -> torch.Tensor:
    """``images`` (B, 3, H, W) with, for each image with probability ``p``, everything beyond a line
    through its object's box ``boxes[i]`` (x0, y0, x1, y1, pixels) set to 0, as beyond the image's
    border: a synthetic cut by the border.

    The line is parallel to an image side drawn uniformly (left, right, top, bottom) and removes a
    fraction of the box's width or height drawn from ``fraction``. The observed crop of a truly
    cut object is 0 beyond the border (``crops.crop_images``), and the render at the estimate stays
    whole, so a cut made here is seen as a real one is. Why: a refiner fine-tuned on the scenes'
    few cut objects fits them and pulls cut objects of new images into the image (EXPERIMENTS.md,
    session 50); every sample can be cut instead. ``rng`` is a ``numpy.random.Generator`` of its
    own: three numbers are drawn per image whatever the outcome, and none at ``p`` 0.
    """
    if p <= 0:
        return images
    out = images.clone()
    _, _, H, W = images.shape
    lo, hi = fraction
    for i in range(len(images)):
        u, side, f = rng.random(3)
        if u >= p:
            continue
        f = lo + (hi - lo) * f
        x0, y0, x1, y1 = (float(v) for v in boxes[i])
        side = int(side * 4)
        if side == 0:    # the left part goes
            out[i, :, :, :max(0, int(round(x0 + f * (x1 - x0))))] = 0.0
        elif side == 1:  # the right part
            out[i, :, :, min(W, int(round(x1 - f * (x1 - x0)))):] = 0.0
        elif side == 2:  # the top
            out[i, :, :max(0, int(round(y0 + f * (y1 - y0)))), :] = 0.0
        else:            # the bottom
            out[i, :, min(H, int(round(y1 - f * (y1 - y0)))):, :] = 0.0
    return out
