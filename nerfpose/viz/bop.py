"""Overlay picture of a BOP scene view: mask contours, projected 3D boxes and object axes.

Read entirely through :mod:`nerfpose.formats.bop` (the same reader users get), so the
picture shows what the files say: if the poses, intrinsics or masks were wrong the box and
axes would visibly miss the contour and the object. Pure numpy + Pillow.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw

from ..formats import bop

COLOURS = [(255, 64, 64), (64, 200, 255), (255, 210, 0), (120, 255, 120), (255, 120, 255), (255, 150, 60),
           (160, 120, 255), (0, 255, 200)]
AXIS_COLOURS = [(255, 0, 0), (0, 255, 0), (0, 96, 255)]  # x, y, z
BOX_EDGES = [(a, b) for a in range(8) for b in range(a + 1, 8) if bin(a ^ b).count("1") == 1]
MIN_WIDTH_PX = 384  # small renders are scaled up (nearest) so lines stay readable


def box_corners_m(info: dict) -> np.ndarray:
    """The 8 corners (metres, object frame) of a models_info entry's box (mm in the file);
    corner index bits = (x, y, z) at min (0) or max (1)."""
    lo = np.array([info["min_x"], info["min_y"], info["min_z"]], dtype=np.float64)
    size = np.array([info["size_x"], info["size_y"], info["size_z"]], dtype=np.float64)
    return np.array([lo + size * np.array([(c >> 2) & 1, (c >> 1) & 1, c & 1]) for c in range(8)]) / 1000.0


def project_bop(K_bop: np.ndarray, T_cam_obj: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Pixel coordinates in BOP's convention (pixel centres at integers) of object-frame points."""
    p = pts @ T_cam_obj[:3, :3].T + T_cam_obj[:3, 3]
    return np.stack([K_bop[0, 0] * p[:, 0] / p[:, 2] + K_bop[0, 2], K_bop[1, 1] * p[:, 1] / p[:, 2] + K_bop[1, 2]], axis=1)


def _contour(mask: np.ndarray) -> np.ndarray:
    """Pixels of the mask with a 4-neighbour outside it."""
    m = np.pad(mask, 1)
    inner = m[1:-1, 1:-1] & m[:-2, 1:-1] & m[2:, 1:-1] & m[1:-1, :-2] & m[1:-1, 2:]
    return mask & ~inner


def draw_overlay(rgb: np.ndarray, K_bop: np.ndarray, gts: list[tuple[int, np.ndarray]], masks: list[np.ndarray],
                 models_info: dict[int, dict], out_path: str | Path) -> None:
    """Write the overlay PNG: per object (``gts`` = [(obj_id, T_cam_obj)]), its mask contour,
    its projected 3D box and its axes (x red, y green, z blue, half a diameter long)."""
    h, w = rgb.shape[:2]
    s = max(1, math.ceil(MIN_WIDTH_PX / w))
    big = np.kron(rgb, np.ones((s, s, 1), dtype=np.uint8))
    img = Image.fromarray((0.75 * big).astype(np.uint8))  # dimmed so the lines stand out
    px = np.asarray(img).copy()
    for k, mask in enumerate(masks):
        edge = _contour(np.kron(mask, np.ones((s, s), dtype=bool)).astype(bool))
        px[edge] = COLOURS[k % len(COLOURS)]
    img = Image.fromarray(px)
    draw = ImageDraw.Draw(img)

    def to_canvas(uv: np.ndarray) -> list[tuple[float, float]]:
        # BOP pixel centre u -> continuous u + 0.5 -> scaled -> PIL (centres at integers)
        return [((u + 0.5) * s - 0.5, (v + 0.5) * s - 0.5) for u, v in uv]

    for k, (obj_id, T) in enumerate(gts):
        info = models_info[obj_id]
        if T[2, 3] <= 0:
            continue
        colour = COLOURS[k % len(COLOURS)]
        corners = to_canvas(project_bop(K_bop, T, box_corners_m(info)))
        for a, b in BOX_EDGES:
            draw.line([corners[a], corners[b]], fill=colour, width=max(1, s // 3))
        L = 0.5 * info["diameter"] / 1000.0
        axes = to_canvas(project_bop(K_bop, T, np.array([[0, 0, 0], [L, 0, 0], [0, L, 0], [0, 0, L]], dtype=np.float64)))
        for a in range(3):
            draw.line([axes[0], axes[a + 1]], fill=AXIS_COLOURS[a], width=max(1, s // 2))
        draw.text((corners[0][0] + 2, corners[0][1] + 2), f"{obj_id}", fill=colour)
    img.save(out_path)


def overlay_scene(root: str | Path, split: str, scene_id: int, im_id: int, out_path: str | Path,
                  models_root: str | Path | None = None) -> None:
    """Overlay of image ``im_id`` of a scene folder ``<root>/<split>/<scene:06d>``; models info
    from ``models_root`` (default: ``root``)."""
    root = str(root)
    scene = bop.read_scene(root, split, scene_id)
    info = bop.read_models_info(str(models_root or root))
    rgb = bop.read_rgb(root, split, scene_id, im_id)
    gts = [(g.obj_id, g.T_cam_obj) for g in scene.gt[im_id]]
    masks = [bop.read_mask(root, split, scene_id, im_id, k) for k in range(len(gts))]
    draw_overlay(rgb, scene.camera[im_id].K, gts, masks, info, out_path)
