"""Crop cameras and image crops for render-and-compare (MegaPose/CosyPose style).

A crop is a virtual camera ``K'`` with square pixels whose ``width x height`` image shows a
window of the original image: the input box, centred, grown to the crop's aspect ratio and
multiplied by ``scale`` (MegaPose's margin, 1.4). The observed image is resampled into the
window with ``torchvision.ops.roi_align``; the renderers render directly *at* ``K'``.

Pixel convention (nerfpose.geometry.camera): pixel (i, j) covers [i, i+1) x [j, j+1), its
centre is at (i + 0.5, j + 0.5), and ``K`` maps camera points to these continuous coordinates.
A window [x0, x1] x [y0, y1] of the original image maps onto [0, width] x [0, height] of the
crop by ``u' = s (u - x0)``, ``v' = s (v - y0)`` with one scale ``s`` for both axes, so
``K' = S K`` with ``S = [[s, 0, -s x0], [0, s, -s y0], [0, 0, 1]]``, exact for any box.

Boxes are xyxy in the same continuous coordinates (the coarse stage takes the detection
box; the refiner takes the current pose's projected box, ``project_boxes``).
"""

from __future__ import annotations

import numpy as np
import torch
from torchvision.ops import roi_align


def _as_batch(a, shape: tuple[int, ...], name: str) -> np.ndarray:
    """``a`` as float64 (B, *shape); a single (*shape) becomes B = 1. Finite values only."""
    arr = np.asarray(a, dtype=np.float64)
    if arr.shape == shape:
        arr = arr[None]
    if arr.ndim != len(shape) + 1 or arr.shape[1:] != shape:
        raise ValueError(f"{name}: expected shape (B, {', '.join(map(str, shape))}), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: values must be finite")
    return arr


def _check_size(width: int, height: int) -> None:
    for name, v in (("width", width), ("height", height)):
        if not isinstance(v, (int, np.integer)) or isinstance(v, bool) or v <= 0:
            raise ValueError(f"crop {name}: expected a positive integer, got {v!r}")


def crop_windows(boxes, width: int, height: int, scale: float = 1.4) -> np.ndarray:
    """(B, 4) xyxy windows of the original image that the crops show.

    Each window has the box's centre, the aspect ratio ``width : height`` (the box is grown
    along its short side, never shrunk) and ``scale`` times the grown box's size.
    """
    _check_size(width, height)
    if not (np.isfinite(scale) and scale > 0):
        raise ValueError(f"crop scale: expected a positive number, got {scale!r}")
    b = _as_batch(boxes, (4,), "boxes")
    bw, bh = b[:, 2] - b[:, 0], b[:, 3] - b[:, 1]
    if np.any(bw <= 0) or np.any(bh <= 0):
        i = int(np.flatnonzero((bw <= 0) | (bh <= 0))[0])
        raise ValueError(f"boxes[{i}]: expected x1 > x0 and y1 > y0 (xyxy), got {b[i].tolist()}")
    aspect = width / height
    ww = np.maximum(bw, bh * aspect) * scale
    wh = ww / aspect
    cx, cy = 0.5 * (b[:, 0] + b[:, 2]), 0.5 * (b[:, 1] + b[:, 3])
    return np.stack([cx - ww / 2, cy - wh / 2, cx + ww / 2, cy + wh / 2], axis=1)


def crop_cameras(K, boxes, width: int, height: int, scale: float = 1.4) -> np.ndarray:
    """Crop cameras (B, 3, 3): ``K'`` whose ``width x height`` image shows ``crop_windows``.

    ``K``: (B, 3, 3) or one (3, 3) for every box; ``boxes``: (B, 4) xyxy in ``K``'s pixels.
    """
    Kb = _as_batch(K, (3, 3), "K")
    win = crop_windows(boxes, width, height, scale)
    if Kb.shape[0] == 1 and win.shape[0] > 1:
        Kb = np.broadcast_to(Kb, (win.shape[0], 3, 3))
    if Kb.shape[0] != win.shape[0]:
        raise ValueError(f"K: expected {win.shape[0]} cameras (one per box), got {Kb.shape[0]}")
    s = width / (win[:, 2] - win[:, 0])  # == height / window height by construction
    S = np.zeros((win.shape[0], 3, 3))
    S[:, 0, 0] = S[:, 1, 1] = s
    S[:, 0, 2] = -s * win[:, 0]
    S[:, 1, 2] = -s * win[:, 1]
    S[:, 2, 2] = 1.0
    return S @ Kb


def windows_from_cameras(K, K_crop, width: int, height: int) -> np.ndarray:
    """(B, 4) xyxy windows of the original image seen by crop cameras ``K_crop`` of ``K``.

    Inverse of ``crop_cameras``: ``S = K_crop K^-1`` must be a pure scale-and-shift (a crop
    camera of ``K``), else ValueError.
    """
    _check_size(width, height)
    Kb = _as_batch(K, (3, 3), "K")
    Kc = _as_batch(K_crop, (3, 3), "K_crop")
    if Kb.shape[0] == 1 and Kc.shape[0] > 1:
        Kb = np.broadcast_to(Kb, Kc.shape)
    if Kb.shape[0] != Kc.shape[0]:
        raise ValueError(f"K: expected {Kc.shape[0]} cameras (one per K_crop), got {Kb.shape[0]}")
    S = Kc @ np.linalg.inv(Kb)
    sx, sy = S[:, 0, 0], S[:, 1, 1]
    off = np.abs(S[:, [0, 1, 2, 2], [1, 0, 0, 1]]).max(axis=1)
    if np.any(off > 1e-9 * np.maximum(1.0, np.abs(sx))) or np.any(np.abs(S[:, 2, 2] - 1) > 1e-9) \
            or np.any(sx <= 0) or np.any(sy <= 0):
        raise ValueError("K_crop: expected crop cameras of K (K_crop = S K with S a scale and shift)")
    x0, y0 = -S[:, 0, 2] / sx, -S[:, 1, 2] / sy
    return np.stack([x0, y0, x0 + width / sx, y0 + height / sy], axis=1)


def crop_images(images: torch.Tensor, K, K_crop, width: int, height: int,
                sampling_ratio: int = 0) -> torch.Tensor:
    """Resample ``images`` (B, C, H, W) float into the crop cameras: (B, C, height, width); one
    image (B = 1) is resampled into every crop camera given.

    Crop pixel (i, j) takes the image at the original-image point that ``K_crop`` maps to
    (i + 0.5, j + 0.5), bilinearly interpolated between pixel centres. ``roi_align`` with
    ``aligned=True`` samples at ``x0 + (i + 0.5) * bin - 0.5`` in its integer-centre pixel
    coordinates, which is exactly that point in ours. ``sampling_ratio`` samples per bin and
    axis, averaged (anti-aliasing when the crop shrinks the image); 0 = adaptive
    (ceil(window / crop size)), 1 = a single bilinear sample at the pixel centre. Outside
    the image the edge is repeated for half a pixel, then zeros (roi_align's rule).
    """
    if not isinstance(images, torch.Tensor) or images.ndim != 4:
        raise ValueError(f"images: expected a (B, C, H, W) torch tensor, got {getattr(images, 'shape', type(images))}")
    if not images.is_floating_point():
        raise ValueError(f"images: expected a float tensor, got {images.dtype}")
    win = windows_from_cameras(K, K_crop, width, height)
    if win.shape[0] != images.shape[0] and images.shape[0] != 1:
        raise ValueError(f"K_crop: expected {images.shape[0]} crop cameras (one per image), got {win.shape[0]}")
    rois = torch.as_tensor(win, dtype=images.dtype, device=images.device)
    idx = (torch.arange(win.shape[0]) if images.shape[0] > 1 else torch.zeros(win.shape[0]))
    idx = idx.to(images.dtype).to(images.device)[:, None]
    return roi_align(images, torch.cat([idx, rois], dim=1), output_size=(height, width),
                     spatial_scale=1.0, sampling_ratio=int(sampling_ratio), aligned=True)


def image_coverage(K, K_crop, width: int, height: int, image_size: tuple[int, int],
                   sampling_ratio: int = 0) -> torch.Tensor:
    """(B, 1, height, width) float32: how much of each crop pixel of ``K_crop`` lies in the
    original image of ``image_size`` (W, H) seen by ``K``: 1 inside, 0 beyond its border.

    It is ``crop_images`` of an all-ones image with the same ``sampling_ratio`` (roi_align's
    border rule exactly), so a render multiplied by it is blanked where the observed crop is:
    a cut object is then cut the same way in the observed crop and in the render beside it.
    """
    W, H = (int(v) for v in image_size)
    if W <= 0 or H <= 0:
        raise ValueError(f"image_size: expected a positive (W, H), got {image_size!r}")
    return crop_images(torch.ones(1, 1, H, W), K, K_crop, width, height, sampling_ratio)


def clip_boxes(boxes, width: float, height: float, min_px: float = 4.0) -> np.ndarray:
    """(B, 4) xyxy ``boxes`` cut to the ``width`` x ``height`` image; a box with less than
    ``min_px`` of either side inside it is kept whole. For a crop about the part of an object
    cut by the border that the image shows (``--crop-in-image``)."""
    b = _as_batch(boxes, (4,), "boxes").copy()
    c = np.stack([np.clip(b[:, 0], 0, width), np.clip(b[:, 1], 0, height),
                  np.clip(b[:, 2], 0, width), np.clip(b[:, 3], 0, height)], axis=1)
    inside = (c[:, 2] - c[:, 0] >= min_px) & (c[:, 3] - c[:, 1] >= min_px)
    b[inside] = c[inside]
    return b


def project_boxes(K, T_cam_obj, points) -> np.ndarray:
    """(B, 4) xyxy boxes of ``points`` (N, 3, object frame, m) projected by each pose.

    ``K``: (3, 3) or (B, 3, 3); ``T_cam_obj``: (B, 4, 4). Every point must be in front of
    the camera (z > 0), else ValueError.
    """
    T = _as_batch(T_cam_obj, (4, 4), "T_cam_obj")
    Kb = _as_batch(K, (3, 3), "K")
    if Kb.shape[0] not in (1, T.shape[0]):
        raise ValueError(f"K: expected 1 or {T.shape[0]} cameras, got {Kb.shape[0]}")
    P = np.asarray(points, dtype=np.float64)
    if P.ndim != 2 or P.shape[1] != 3 or P.shape[0] == 0:
        raise ValueError(f"points: expected shape (N, 3) with N > 0, got {P.shape}")
    cam = P[None] @ T[:, :3, :3].transpose(0, 2, 1) + T[:, None, :3, 3]
    if np.any(cam[..., 2] <= 0):
        raise ValueError("T_cam_obj: some model points are behind the camera (z <= 0)")
    uvw = cam @ Kb.transpose(0, 2, 1)
    uv = uvw[..., :2] / uvw[..., 2:3]
    return np.concatenate([uv.min(axis=1), uv.max(axis=1)], axis=1)
