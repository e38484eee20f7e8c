"""Rendering a trained NeRF at any intrinsics, pose and image size.

:class:`NerfRenderer` has the call signature the pose stage uses for every renderer (NeRF or
mesh)::

    renderer(K, T_cam_obj, width, height) -> {"rgb": (h, w, 3), "alpha": (h, w), "depth": (h, w)}

``K`` is 3x3 in pixels with our convention (pixel (i, j) has its centre at (i + 0.5, j + 0.5));
``T_cam_obj`` is the OpenCV model -> camera pose in metres. ``rgb`` is premultiplied
(composited over black) float32 in [0, 1]; ``alpha`` float32 in [0, 1]; ``depth`` planar z
in metres (distance along the optical axis, as in the captures), 0 where alpha is below
``RenderConfig.depth_min_alpha``. With ``crop=True`` only the 1.1 crop box is integrated, so
the object comes out alone.

The batched form ``renderer.render_batch(K, T_cam_obj, width, height)`` takes ``K`` (3, 3) or
(B, 3, 3) and ``T_cam_obj`` (B, 4, 4) and returns the same keys with a leading B; it renders
every view's rays in one chunked pass (the pose stage's 104 hypotheses in one call).
"""

from __future__ import annotations

import math

import numpy as np
import torch

from ..geometry import invert_pose
from .model import NerfModel


def subpixel_offsets(n: int) -> np.ndarray:
    """(n, 2) sample positions inside a pixel, in [0, 1)^2.

    1 -> the centre; a square number -> a stratified sqrt(n) x sqrt(n) grid of cell centres
    (4 -> the 2x2 pattern); otherwise the first n points of the 2-D Halton sequence (bases 2,
    3). Deterministic, so the same call renders the same image.
    """
    if n < 1:
        raise ValueError(f"samples_per_pixel must be >= 1, got {n}")
    r = math.isqrt(n)
    if r * r == n:
        g = (np.arange(r) + 0.5) / r
        u, v = np.meshgrid(g, g)
        return np.stack([u.ravel(), v.ravel()], -1)

    def halton(i: int, b: int) -> float:
        f, x = 1.0, 0.0
        while i > 0:
            f /= b
            x += f * (i % b)
            i //= b
        return x

    return np.array([[halton(i + 1, 2), halton(i + 1, 3)] for i in range(n)])


def camera_rays(K: np.ndarray, T_obj_cam: np.ndarray, width: int, height: int,
                offset: tuple[float, float] = (0.5, 0.5)) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rays through (i + offset_x, j + offset_y) of every pixel, object frame.

    Returns origins (h*w, 3), unit directions (h*w, 3) and ``z_per_t`` (h*w,): planar depth per
    metre along the ray, so ``depth = t * z_per_t``. ``offset=(0.5, 0.5)`` gives the same
    rays as ``geometry.pixel_rays``.
    """
    i, j = np.meshgrid(np.arange(width) + offset[0], np.arange(height) + offset[1])
    d_cam = np.stack([(i - K[0, 2]) / K[0, 0], (j - K[1, 2]) / K[1, 1], np.ones_like(i)], -1).reshape(-1, 3)
    norm = np.linalg.norm(d_cam, axis=1)
    d = (d_cam / norm[:, None]) @ T_obj_cam[:3, :3].T
    o = np.broadcast_to(T_obj_cam[:3, 3], d.shape)
    return o, d, 1.0 / norm


def batch_cameras(K: np.ndarray, T_cam_obj: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Batched renderer inputs -> (K (B, 3, 3), T_obj_cam (B, 4, 4)), float64.

    K (3, 3) is shared by all B poses; T_cam_obj must be (B, 4, 4) with B >= 1.
    """
    T = np.asarray(T_cam_obj, dtype=np.float64)
    if T.ndim != 3 or T.shape[1:] != (4, 4) or len(T) == 0:
        raise ValueError(f"T_cam_obj must be (B, 4, 4) with B >= 1, got shape {T.shape}")
    K = np.asarray(K, dtype=np.float64)
    if K.shape == (3, 3):
        K = np.broadcast_to(K, (len(T), 3, 3))
    elif K.shape != (len(T), 3, 3):
        raise ValueError(f"K must be (3, 3) or ({len(T)}, 3, 3) for {len(T)} poses, got shape {K.shape}")
    return K, np.stack([invert_pose(t) for t in T])


def batch_camera_rays(K: np.ndarray, T_obj_cam: np.ndarray, width: int, height: int,
                      offset: tuple[float, float] = (0.5, 0.5)) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``camera_rays`` of B views (K (B, 3, 3), T_obj_cam (B, 4, 4)) concatenated view after
    view: origins, directions (B*h*w, 3) and z_per_t (B*h*w,)."""
    parts = [camera_rays(k, t, width, height, offset) for k, t in zip(K, T_obj_cam)]
    return tuple(np.concatenate(p) for p in zip(*parts))


class NerfRenderer:
    """Callable renderer of a :class:`NerfModel` (see the module docstring for the contract).

    samples_per_pixel: sub-pixel rays averaged per pixel (default from the model's config).
    crop: integrate only inside the 1.1 crop box. ``last_stats`` holds the samples evaluated
    in the last call.
    """

    def __init__(self, model: NerfModel, samples_per_pixel: int | None = None, crop: bool = True,
                 use_occupancy: bool = True, early_stop: bool = True, chunk_rays: int | None = None):
        self.model = model.eval()
        self.spp = samples_per_pixel or model.cfg.render.samples_per_pixel
        self.offsets = subpixel_offsets(self.spp)
        self.crop, self.use_occupancy, self.early_stop = crop, use_occupancy, early_stop
        self.chunk = chunk_rays or model.cfg.render.chunk_rays
        self.last_stats: dict[str, float] = {}

    @property
    def device(self) -> torch.device:
        return self.model.aabb.device

    @torch.no_grad()
    def render_rays(self, o: np.ndarray | torch.Tensor, d: np.ndarray | torch.Tensor) -> dict[str, torch.Tensor]:
        """Render (N, 3) rays in chunks; returns tensors rgb (N, 3), alpha, t (distance of
        the visible content, 0 where alpha is 0), samples (N,)."""
        o = torch.as_tensor(np.ascontiguousarray(o), dtype=torch.float32, device=self.device)
        d = torch.as_tensor(np.ascontiguousarray(d), dtype=torch.float32, device=self.device)
        parts = [self.model.render_rays(o[s:s + self.chunk], d[s:s + self.chunk], crop=self.crop,
                                        use_occupancy=self.use_occupancy, early_stop=self.early_stop)
                 for s in range(0, o.shape[0], self.chunk)]
        out = {k: torch.cat([p[k] for p in parts]) for k in parts[0]}
        # expected distance of what is seen, given that something is seen
        out["t"] = torch.where(out["alpha"] > 0, out["t"] / out["alpha"].clamp(min=1e-10), torch.zeros_like(out["t"]))
        return out

    def __call__(self, K: np.ndarray, T_cam_obj: np.ndarray, width: int, height: int) -> dict[str, np.ndarray]:
        T = np.asarray(T_cam_obj, dtype=np.float64)
        return {k: v[0] for k, v in self.render_batch(K, T[None], width, height).items()}

    def render_batch(self, K: np.ndarray, T_cam_obj: np.ndarray, width: int, height: int) -> dict[str, np.ndarray]:
        """B views in one chunked render: K (3, 3) or (B, 3, 3), T_cam_obj (B, 4, 4) ->
        rgb (B, h, w, 3), alpha (B, h, w), depth (B, h, w); per view the same as a single call
        (rays are independent, so batching changes nothing but the chunking)."""
        K, T_obj_cam = batch_cameras(K, T_cam_obj)
        B, n = len(K), width * height
        rgb = np.zeros((B * n, 3))
        alpha = np.zeros(B * n)
        zsum = np.zeros(B * n)
        samples = 0
        for off in self.offsets:
            o, d, z_per_t = batch_camera_rays(K, T_obj_cam, width, height, (float(off[0]), float(off[1])))
            out = self.render_rays(o, d)
            a = out["alpha"].double().cpu().numpy()
            rgb += out["rgb"].double().cpu().numpy()
            alpha += a
            zsum += a * out["t"].double().cpu().numpy() * z_per_t
            samples += int(out["samples"].sum())
        rgb /= len(self.offsets)
        depth = np.where(alpha > 0, zsum / np.maximum(alpha, 1e-12), 0.0)
        alpha /= len(self.offsets)
        depth[alpha < self.model.cfg.render.depth_min_alpha] = 0.0
        rays = B * n * len(self.offsets)
        self.last_stats = {"samples": samples, "rays": rays, "samples_per_ray": samples / max(1, rays)}
        return {
            "rgb": np.clip(rgb, 0.0, 1.0).reshape(B, height, width, 3).astype(np.float32),
            "alpha": np.clip(alpha, 0.0, 1.0).reshape(B, height, width).astype(np.float32),
            "depth": depth.reshape(B, height, width).astype(np.float32),
        }
