"""The networks' rendered input: which channels of a render they see, in one place.

Layouts, named by what they stack (channels last in the renderer's output, first in the
network's input):

- ``rgb`` (3): the render, premultiplied over black (MegaPose's textureless look for a mesh);
- ``rgb+alpha`` (4): the same and the silhouette;
- ``rgb+normals`` (6): the same and the surface normals in the camera frame (x right, y down,
  z forward; unit length, facing the camera; 0 off the object). MegaPose feeds rendered
  normals because a light at the camera shades by the normal's angle to the ray only, not by
  which way the surface tilts, and the tilt is what a rotation update needs.

The normals are computed from the render's planar depth, not asked of the renderer, so the
mesh and NeRF renderers give them by the same definition: each pixel's point is back-projected
through its centre (the captures' ``u + 0.5`` convention), and the normal is the cross product
of its horizontal and vertical derivatives: central differences on smooth surface, and beside
a depth edge (a silhouette, a self-occlusion, a crease) the one-sided difference with the
smaller depth step, so the edge does not bend the normals next to it; a pixel without a
neighbour on the object in either direction gets none (0).
"""

from __future__ import annotations

import numpy as np

RENDER_INPUTS = {"rgb": 3, "rgb+alpha": 4, "rgb+normals": 6}


def layout_of(channels: int) -> str:
    """The layout name of a network with ``channels`` rendered channels (ValueError if none)."""
    for name, c in RENDER_INPUTS.items():
        if c == channels:
            return name
    raise ValueError(f"render_channels {channels}: expected one of "
                     + ", ".join(f"{c} ({n})" for n, c in RENDER_INPUTS.items()))


def _neighbour_difference(P: np.ndarray, valid: np.ndarray, axis: int) -> tuple[np.ndarray, np.ndarray]:
    """The derivative of P (B, h, w, 3) along image ``axis`` (1: rows, 2: columns), per pixel
    step, and where it is defined. Central where both neighbours are on the object and their
    depth steps agree (within half the larger: a smooth surface); else the one-sided
    difference with the smaller depth step (one side crosses an edge); else only the one there is."""
    n = P.shape[axis]
    fwd = np.zeros_like(P)
    bwd = np.zeros_like(P)
    fv = np.zeros_like(valid)
    bv = np.zeros_like(valid)
    a, b = [slice(None)] * 4, [slice(None)] * 4
    a[axis], b[axis] = slice(0, n - 1), slice(1, n)
    a, b = tuple(a), tuple(b)
    both = valid[a[:3]] & valid[b[:3]]
    fwd[a] = P[b] - P[a]
    fv[a[:3]] = both
    bwd[b] = P[b] - P[a]
    bv[b[:3]] = both
    fz, bz = np.abs(fwd[..., 2]), np.abs(bwd[..., 2])
    smooth = fv & bv & (np.abs(fwd[..., 2] - bwd[..., 2]) <= 0.5 * np.maximum(fz, bz))
    use_fwd = fv & (~bv | (fz <= bz))
    one_sided = np.where(use_fwd[..., None], fwd, bwd)
    return np.where(smooth[..., None], 0.5 * (fwd + bwd), one_sided), fv | bv


def depth_normals(depth: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Camera-frame unit normals (B, h, w, 3) float32 from planar depth (B, h, w) in metres
    (0 = no surface) seen by cameras K (B, 3, 3) or (3, 3), pixels; 0 where none is defined."""
    z = np.asarray(depth, dtype=np.float64)
    if z.ndim == 2:
        z = z[None]
    B, h, w = z.shape
    K = np.broadcast_to(np.asarray(K, dtype=np.float64), (B, 3, 3))
    u = np.arange(w, dtype=np.float64) + 0.5
    v = np.arange(h, dtype=np.float64) + 0.5
    x = (u[None, None, :] - K[:, 0, 2, None, None]) / K[:, 0, 0, None, None]
    y = (v[None, :, None] - K[:, 1, 2, None, None]) / K[:, 1, 1, None, None]
    P = np.stack(np.broadcast_arrays(x * z, y * z, z), axis=-1)
    valid = z > 0
    du, du_ok = _neighbour_difference(P, valid, 2)
    dv, dv_ok = _neighbour_difference(P, valid, 1)
    n = np.cross(du, dv)
    length = np.linalg.norm(n, axis=-1)
    ok = valid & du_ok & dv_ok & (length > 0)
    n = n / np.where(ok, length, 1.0)[..., None]
    n = np.where((np.einsum("...i,...i->...", n, P) > 0)[..., None], -n, n)  # face the camera
    return np.where(ok[..., None], n, 0.0).astype(np.float32)


def render_input_hwc(renders: dict, channels: int, K: np.ndarray) -> np.ndarray:
    """(B, h, w, C) float32 network input from a renderer's output at cameras K (B, 3, 3)."""
    layout = layout_of(channels)
    rgb = np.asarray(renders["rgb"], dtype=np.float32)
    if rgb.ndim == 3:
        rgb = rgb[None]
    if layout == "rgb":
        return rgb
    if layout == "rgb+alpha":
        alpha = np.asarray(renders["alpha"], dtype=np.float32).reshape(rgb.shape[:3])
        return np.concatenate([rgb, alpha[..., None]], axis=-1)
    normals = depth_normals(np.asarray(renders["depth"]).reshape(rgb.shape[:3]), K)
    return np.concatenate([rgb, normals], axis=-1)


def to_chw(x: np.ndarray, device=None) -> "torch.Tensor":
    """A (B, h, w, C) float32 array as the networks' (B, C, h, w) tensor, on ``device``."""
    import torch  # here, so that the CLI's parser can read RENDER_INPUTS without torch

    t = torch.from_numpy(x).permute(0, 3, 1, 2).contiguous()
    return t if device is None else t.to(device)


def render_input(renders: dict, channels: int, K: np.ndarray) -> "torch.Tensor":
    """The same as ``render_input_hwc``, as the network's (B, C, h, w) float32 tensor."""
    return to_chw(render_input_hwc(renders, channels, K))
