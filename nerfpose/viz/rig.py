"""Pictures people check captures with: a contact sheet of views and a camera-rig plot."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from PIL import Image


def contact_sheet(image_paths: list[Path], out_path: Path, max_tiles: int = 64, tile: int = 96) -> None:
    """A grid of up to ``max_tiles`` views (evenly sub-sampled), each scaled to ``tile`` px wide."""
    paths = list(image_paths)
    if len(paths) > max_tiles:
        paths = [paths[int(i)] for i in np.linspace(0, len(paths) - 1, max_tiles)]
    first = Image.open(paths[0])
    th = max(1, round(tile * first.height / first.width))
    cols = math.ceil(math.sqrt(len(paths)))
    rows = math.ceil(len(paths) / cols)
    sheet = Image.new("RGB", (cols * tile, rows * th), (32, 32, 32))
    for k, p in enumerate(paths):
        im = Image.open(p).convert("RGB").resize((tile, th), Image.NEAREST if first.width < tile else Image.BILINEAR)
        sheet.paste(im, ((k % cols) * tile, (k // cols) * th))
    sheet.save(out_path)


def _frustum_lines(T_world_cam: np.ndarray, K: np.ndarray, w: int, h: int, depth: float) -> list[np.ndarray]:
    corners_px = np.array([[0, 0, 1], [w, 0, 1], [w, h, 1], [0, h, 1]], dtype=np.float64)
    rays = corners_px @ np.linalg.inv(K).T * depth
    pts = rays @ T_world_cam[:3, :3].T + T_world_cam[:3, 3]
    c = T_world_cam[:3, 3]
    lines = [np.stack([c, p]) for p in pts]
    lines += [np.stack([pts[i], pts[(i + 1) % 4]]) for i in range(4)]
    up = (pts[0] + pts[1]) / 2  # top edge midpoint: shows the in-plane rotation
    lines.append(np.stack([c, up]))
    return lines


def plot_rig(poses_world_cam: list[np.ndarray], spheres: list[int], K: np.ndarray, w: int, h: int,
             radii: list[float], tight_box: dict, out_path: Path) -> None:
    """3D plot of the concentric spheres (wireframes), each camera as a frustum, and the object box.

    The spheres are drawn about the centre of ``tight_box``, where the capture planner centres the rig.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from mpl_toolkits.mplot3d.art3d import Line3DCollection

    fig = plt.figure(figsize=(7, 7))
    ax = fig.add_subplot(projection="3d")
    colors = ["tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple"]
    lo, hi = np.array(tight_box["min"]), np.array(tight_box["max"])
    centre = 0.5 * (lo + hi)
    u, v = np.meshgrid(np.linspace(0, 2 * np.pi, 25), np.linspace(-np.pi / 2, np.pi / 2, 13))
    for s, r in enumerate(radii):
        ax.plot_wireframe(centre[0] + r * np.cos(v) * np.cos(u), centre[1] + r * np.cos(v) * np.sin(u), centre[2] + r * np.sin(v),
                          color=colors[s % len(colors)], alpha=0.12, linewidth=0.5)
    depth = 0.12 * max(radii)
    for T, s in zip(poses_world_cam, spheres):
        ax.add_collection3d(Line3DCollection(_frustum_lines(T, K, w, h, depth), colors=colors[s % len(colors)], linewidths=0.6))
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    edges = [(a, b) for a in range(8) for b in range(a + 1, 8) if bin(a ^ b).count("1") == 1]
    ax.add_collection3d(Line3DCollection([corners[[a, b]] for a, b in edges], colors="k", linewidths=1.0))
    lim = max(radii) * 1.15
    ax.set_xlim(centre[0] - lim, centre[0] + lim), ax.set_ylim(centre[1] - lim, centre[1] + lim)
    ax.set_zlim(centre[2] - lim, centre[2] + lim)
    ax.set_box_aspect((1, 1, 1))
    ax.set_xlabel("x [m]"), ax.set_ylabel("y [m]"), ax.set_zlabel("z [m]")
    ax.set_title(f"{len(poses_world_cam)} cameras on {len(radii)} spheres (r = {', '.join(f'{r:.3f}' for r in radii)} m)")
    fig.tight_layout()
    fig.savefig(out_path, dpi=90)
    plt.close(fig)
