"""Extra rendered views for the refiner: the object at the current estimate turned a little.

MegaPose's refiner sees several renders per iteration, not only the one at the current estimate
(its ``TCO+front_3views``: camera positions beside the current one, looking at the object). Why
it can help here too: the render at the estimate says *that* the pose is wrong; renders turned
by a known angle about the image axes say which way the observed object lies from it, much as a
finite difference gives the sign and size of a gradient. The network sees the views stacked in
channels (view 0 first), so one view is exactly the single-render refiner.

Views (``n_views``), each the estimate rotated about an axis through the model's centre (the
middle of its points' bounding box, so the object stays where it is in the crop whatever its
origin), axes in the camera frame (x right, y down):

- 1: the estimate only;
- 3: the estimate, ``+angle`` about the camera's y axis (the object turns left-right), ``+angle``
  about its x axis (it tilts towards or away from the camera);
- 5: the estimate, then ``±angle`` about y and ``±angle`` about x.

All views are rendered at the same crop camera as the estimate. The centre comes from the model
points at hand (training: the 500 surface samples; estimation: the mesh vertices): on the default
objects the two agree within 0.5 mm (wine glass, 196 mm across), which moves a view by far less
than a crop pixel.
"""

from __future__ import annotations

import numpy as np

RENDER_VIEWS = (1, 3, 5)
DEFAULT_VIEW_ANGLE_DEG = 15.0  # the refiner's perturbation std per axis: the copies bracket its error


def _axis_rotation(axis: int, angle_rad: float) -> np.ndarray:
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    R = np.eye(3)
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    R[i, i], R[i, j], R[j, i], R[j, j] = c, -s, s, c
    return R


def view_rotations(n_views: int, angle_deg: float) -> np.ndarray:
    """(n_views, 3, 3) camera-frame rotations of the views (identity first)."""
    if n_views not in RENDER_VIEWS:
        raise ValueError(f"render_views {n_views!r}: expected one of {RENDER_VIEWS}")
    if not 0.0 < float(angle_deg) <= 90.0:
        raise ValueError(f"view_angle_deg {angle_deg!r}: expected an angle in (0, 90] degrees")
    a = np.deg2rad(float(angle_deg))
    turns = {1: [], 3: [(1, a), (0, a)], 5: [(1, a), (1, -a), (0, a), (0, -a)]}[n_views]
    return np.stack([np.eye(3)] + [_axis_rotation(ax, ang) for ax, ang in turns])


def model_centres(points: np.ndarray) -> np.ndarray:
    """The middle of the bounding box of model points (N, 3) or (B, N, 3): (3,) or (B, 3)."""
    p = np.asarray(points, dtype=np.float64)
    return 0.5 * (p.min(axis=-2) + p.max(axis=-2))


def view_poses(T: np.ndarray, centres: np.ndarray, n_views: int, angle_deg: float) -> np.ndarray:
    """(B, n_views, 4, 4) poses: each of T (B, 4, 4) turned by ``view_rotations`` about its
    model centre (object frame, (B, 3) or (3,)) as seen in the camera frame; view 0 is T."""
    T = np.asarray(T, dtype=np.float64)
    Q = view_rotations(n_views, angle_deg)                            # (V, 3, 3)
    c = np.broadcast_to(np.asarray(centres, dtype=np.float64), (len(T), 3))
    c_cam = np.einsum("bij,bj->bi", T[:, :3, :3], c) + T[:, :3, 3]   # (B, 3) centre in the camera
    out = np.repeat(T[:, None], len(Q), axis=1)
    out[:, :, :3, :3] = np.einsum("vij,bjk->bvik", Q, T[:, :3, :3])
    # p' = Q (p_cam - c_cam) + c_cam, so t' = Q (t - c_cam) + c_cam
    out[:, :, :3, 3] = np.einsum("vij,bj->bvi", Q, T[:, :3, 3] - c_cam) + c_cam[:, None]
    out[:, 0] = T  # exactly, not through the rounding of an identity product
    return out


def stack_views(x: np.ndarray, n_views: int) -> np.ndarray:
    """Per-view network inputs (B * n_views, h, w, C), views of one sample adjacent, as
    (B, h, w, n_views * C) with view 0's channels first."""
    BV, h, w, C = x.shape
    if BV % n_views:
        raise ValueError(f"{BV} renders: not a whole number of {n_views}-view groups")
    return np.ascontiguousarray(x.reshape(BV // n_views, n_views, h, w, C).transpose(0, 2, 3, 1, 4)
                                ).reshape(BV // n_views, h, w, n_views * C)
