"""The refiner's pose update (CosyPose/MegaPose parametrisation), differentiable torch.

The network's 9 outputs ``out`` act on the input pose ``T_cam_obj`` in its crop camera:

* ``out[:, 0:6]`` is added to the identity's 6D representation and turned into ``dR``
  (nerfpose.pose.rotations); the object turns about its own origin, axes in the camera
  frame: ``R' = dR R``;
* ``out[:, 8]`` is the log of the depth ratio: ``z' = z exp(out8)`` (always > 0);
* ``out[:, 6:8]`` moves the projected object origin by (vx, vy) crop pixels:
  ``x'/z' = x/z + vx/fx'``, ``y'/z' = y/z + vy/fy'`` (fx', fy' the crop camera's focal
  lengths), so the origin lands at ``u + vx``, ``v + vy`` in the crop.

Zero output returns the input pose exactly (the depth ratio is exactly 1 and x, y are
multiplied by it rather than divided and remultiplied by z).
"""

from __future__ import annotations

import torch

from .rotations import IDENTITY_6D, rotation_6d_to_matrix


def _check(T: torch.Tensor, K_crop: torch.Tensor, out: torch.Tensor) -> None:
    if not isinstance(T, torch.Tensor) or T.ndim != 3 or T.shape[1:] != (4, 4):
        raise ValueError(f"T_cam_obj: expected a (B, 4, 4) tensor, got {tuple(getattr(T, 'shape', ()))}")
    B = T.shape[0]
    if K_crop.shape != (B, 3, 3):
        raise ValueError(f"K_crop: expected ({B}, 3, 3), got {tuple(K_crop.shape)}")
    if not isinstance(out, torch.Tensor) or out.shape != (B, 9):
        raise ValueError(f"out: expected a ({B}, 9) tensor, got {tuple(getattr(out, 'shape', ()))}")


def update_parts(T_cam_obj: torch.Tensor, K_crop, out: torch.Tensor):
    """The update's three parts: (R' (B,3,3), xy' (B,2) at depth z', z' (B,)) and the
    image-plane factor ``xy'/z'`` (B, 2), so the loss can recombine them with the truth."""
    K_crop = torch.as_tensor(K_crop, dtype=T_cam_obj.dtype, device=T_cam_obj.device)
    _check(T_cam_obj, K_crop, out)
    out = out.to(T_cam_obj.dtype)
    ident = torch.tensor(IDENTITY_6D, dtype=out.dtype, device=out.device)
    dR = rotation_6d_to_matrix(out[:, :6] + ident)
    R_new = dR @ T_cam_obj[:, :3, :3]
    z = T_cam_obj[:, 2, 3]
    ratio = torch.exp(out[:, 8])
    z_new = z * ratio
    fxfy = torch.stack([K_crop[:, 0, 0], K_crop[:, 1, 1]], dim=1)
    # x'/z' = x/z + v/f ; written as x * ratio + (v/f) z' so a zero update is exact
    xy_over_z = T_cam_obj[:, :2, 3] / z[:, None] + out[:, 6:8] / fxfy
    xy_new = T_cam_obj[:, :2, 3] * ratio[:, None] + (out[:, 6:8] / fxfy) * z_new[:, None]
    return R_new, xy_new, z_new, xy_over_z


def apply_refiner_update(T_cam_obj: torch.Tensor, K_crop, out: torch.Tensor) -> torch.Tensor:
    """Updated poses (B, 4, 4), same dtype as ``T_cam_obj``; gradients flow through ``out``."""
    R_new, xy_new, z_new, _ = update_parts(T_cam_obj, K_crop, out)
    B = T_cam_obj.shape[0]
    top = torch.cat([R_new, torch.cat([xy_new, z_new[:, None]], dim=1)[:, :, None]], dim=2)
    bottom = torch.tensor([0.0, 0.0, 0.0, 1.0], dtype=top.dtype, device=top.device).expand(B, 1, 4)
    return torch.cat([top, bottom], dim=1)
