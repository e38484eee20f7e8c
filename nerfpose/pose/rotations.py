"""The continuous 6D rotation representation (Zhou et al., CVPR 2019), batched torch.

A rotation matrix is represented by its first two columns ``(a1, a2)`` flattened as
``[a1x, a1y, a1z, a2x, a2y, a2z]``; the matrix is rebuilt by Gram-Schmidt: ``b1 = a1/|a1|``,
``b3 = b1 x a2 / |b1 x a2|``, ``b2 = b3 x b1``. This is the convention CosyPose/MegaPose use for
the refiner's rotation output; the identity's representation is ``[1, 0, 0, 0, 1, 0]``, on
which the rebuild is exact in floating point.
"""

from __future__ import annotations

import torch

#: 6D representation of the identity rotation.
IDENTITY_6D = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0)


def _check_last_dims(x: torch.Tensor, shape: tuple[int, ...], name: str) -> None:
    if not isinstance(x, torch.Tensor):
        raise TypeError(f"{name}: expected a torch.Tensor, got {type(x).__name__}")
    if tuple(x.shape[-len(shape):]) != shape:
        raise ValueError(f"{name}: expected shape (..., {', '.join(map(str, shape))}), got {tuple(x.shape)}")


def rotation_6d_to_matrix(x: torch.Tensor) -> torch.Tensor:
    """(..., 6) 6D representations -> (..., 3, 3) rotation matrices (columns b1, b2, b3).

    Differentiable. ``a1`` and ``a2`` must not be parallel (the rotation is undefined there).
    """
    _check_last_dims(x, (6,), "rotation_6d_to_matrix")
    a1, a2 = x[..., 0:3], x[..., 3:6]
    b1 = torch.nn.functional.normalize(a1, dim=-1)
    b3 = torch.nn.functional.normalize(torch.cross(b1, a2, dim=-1), dim=-1)
    b2 = torch.cross(b3, b1, dim=-1)
    return torch.stack([b1, b2, b3], dim=-1)


def matrix_to_rotation_6d(R: torch.Tensor) -> torch.Tensor:
    """(..., 3, 3) rotation matrices -> (..., 6): the first two columns, flattened."""
    _check_last_dims(R, (3, 3), "matrix_to_rotation_6d")
    return torch.cat([R[..., :, 0], R[..., :, 1]], dim=-1)
