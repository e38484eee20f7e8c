"""Pose-estimation pictures: the estimated model's contour over the image, ground truth beside it.

Pure drawing (numpy + Pillow): the caller hands in silhouettes already rendered at the
image's own camera (``nerfpose pose estimate --viz`` renders them with the mesh renderer at
the full-image K, scaled up with the picture so the contour stays sharp), so this module
needs nothing from the pose stage.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw

COLOURS = [(255, 64, 64), (64, 200, 255), (255, 210, 0), (120, 255, 120), (255, 120, 255), (255, 150, 60),
           (160, 120, 255), (0, 255, 200)]
MIN_WIDTH_PX = 320  # small images are scaled up so a one-pixel contour is still visible


def picture_scale(width: int) -> int:
    """Integer up-scaling factor for an image ``width`` pixels wide."""
    return max(1, int(np.ceil(MIN_WIDTH_PX / max(1, width))))


def contour(mask: np.ndarray, thickness: int = 1) -> np.ndarray:
    """Pixels of ``mask`` (h, w) bool within ``thickness`` 4-neighbour steps of its outside."""
    m = np.asarray(mask, dtype=bool)
    inner = m.copy()
    for _ in range(max(1, int(thickness))):
        p = np.pad(inner, 1, constant_values=False)
        inner = p[1:-1, 1:-1] & p[:-2, 1:-1] & p[2:, 1:-1] & p[1:-1, :-2] & p[1:-1, 2:]
    return m & ~inner


def _panel(rgb: np.ndarray, silhouettes: list[tuple[int, np.ndarray]], scale: int, label: str) -> Image.Image:
    h, w = rgb.shape[:2]
    big = np.repeat(np.repeat(np.asarray(rgb, dtype=np.uint8), scale, axis=0), scale, axis=1).copy()
    for k, (obj_id, mask) in enumerate(silhouettes):
        m = np.asarray(mask, dtype=bool)
        if m.shape != big.shape[:2]:
            raise ValueError(f"silhouette of object {obj_id}: expected shape {big.shape[:2]} (image x {scale}), got {m.shape}")
        big[contour(m, thickness=max(1, scale // 3))] = COLOURS[obj_id % len(COLOURS)]
    img = Image.fromarray(big)
    d = ImageDraw.Draw(img)
    d.rectangle([0, 0, 8 * len(label) + 6, 14], fill=(0, 0, 0))
    d.text((3, 2), label, fill=(255, 255, 255))
    return img


def pose_comparison(rgb: np.ndarray, estimated: list[tuple[int, np.ndarray]], ground_truth: list[tuple[int, np.ndarray]],
                    scale: int | None = None, title: str = "") -> Image.Image:
    """Side by side: ``rgb`` with the estimated contours (left) and the ground-truth ones (right).

    ``estimated`` / ``ground_truth``: (obj_id, silhouette) with silhouettes of the image's size
    times ``scale`` (default :func:`picture_scale`); the colour follows the object id.
    """
    rgb = np.asarray(rgb)
    scale = scale or picture_scale(rgb.shape[1])
    left = _panel(rgb, estimated, scale, "estimate " + title)
    right = _panel(rgb, ground_truth, scale, "ground truth")
    out = Image.new("RGB", (left.width + right.width + 4, left.height), (255, 255, 255))
    out.paste(left, (0, 0))
    out.paste(right, (left.width + 4, 0))
    return out


def save_pose_comparison(path: str | Path, rgb: np.ndarray, estimated, ground_truth, scale: int | None = None,
                         title: str = "") -> Path:
    """Write :func:`pose_comparison` as a PNG (parent folders created)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    pose_comparison(rgb, estimated, ground_truth, scale, title).save(path)
    return path
