"""Coarse-stage pose hypotheses: 104 rotations and their initial translations (DESIGN §7).

Rotations: a camera on each of 26 viewpoints of a cube around the object (8 corners, 12 edge
midpoints, 6 face centres), looking at the object origin, with 4 in-plane rotations (0, 90,
180, 270 degrees about its optical axis).

Translation (MegaPose: start at 1 m, then fit the 2D box): the object is put at
``start_depth`` on the ray through the box centre, then depth and image position are fitted
so that the box of the projected model points matches the input box: the depth scales by
the ratio of the boxes' sizes (geometric mean of width and height ratios, exact for a
distant object). Perspective makes that step approximate for near objects, so the fit then
solves for depth and image position together (Gauss-Newton on three residuals: the
projected box centre minus the input box centre, and the log ratio of the boxes' geometric
mean sizes). The box's aspect ratio belongs to the rotation and is not fitted; with the
true rotation the fit recovers the box itself (tests/test_pose_geometry.py).
"""

from __future__ import annotations

import itertools

import numpy as np
from scipy.spatial import ConvexHull, QhullError

from .crops import _as_batch

#: how many rotations ``coarse_rotations`` returns: 26 cube viewpoints x 4 in-plane turns
N_COARSE_ROTATIONS = 26 * 4


def rotation_angles_deg(R_a: np.ndarray, R_b: np.ndarray) -> np.ndarray:
    """Geodesic angles (N, M) in degrees between rotations R_a (N, 3, 3) and R_b (M, 3, 3)."""
    tr = np.einsum("nij,mij->nm", R_a, R_b)
    return np.rad2deg(np.arccos(np.clip((tr - 1.0) / 2.0, -1.0, 1.0)))


def top_distinct(logits: np.ndarray, R: np.ndarray, k: int, symmetries: np.ndarray | None = None,
                 min_angle_deg: float = 1.0) -> np.ndarray:
    """Indices of the ``k`` highest ``logits`` whose rotations ``R`` (N, 3, 3) are pairwise
    distinct under the object's ``symmetries`` (S, 4, 4 or S, 3, 3; identity included).

    Hypotheses that a symmetry maps onto each other render the same object, so they score the
    same and refine the same way; counting them apart would spend several of the ``k`` slots on
    one pose. Two rotations are the same when ``R_a S`` is within ``min_angle_deg`` of ``R_b``
    for some symmetry S. Highest logit first; equal logits keep their order (a stable sort, so the
    first index is ``np.argmax``'s). Fewer than ``k`` come back only when fewer distinct exist.
    """
    order = np.argsort(-np.asarray(logits, dtype=np.float64), kind="stable")
    if symmetries is None or len(symmetries) <= 1:
        return order[:k]
    S = np.asarray(symmetries, dtype=np.float64)[:, :3, :3]
    kept: list[int] = []
    for i in order:
        if len(kept) == k:
            break
        if kept:
            # every symmetric copy of hypothesis i against the kept ones
            if rotation_angles_deg(R[i][None] @ S, R[kept]).min() < min_angle_deg:
                continue
        kept.append(int(i))
    return np.asarray(kept, dtype=np.int64)


def cube_viewpoints() -> np.ndarray:
    """(26, 3) unit directions from the object to the cameras: corners, edges, faces."""
    dirs = [d for d in itertools.product((-1.0, 0.0, 1.0), repeat=3) if any(d)]
    # order: 8 corners (3 non-zero), 12 edge midpoints (2), 6 face centres (1)
    dirs.sort(key=lambda d: -sum(c != 0 for c in d))
    v = np.asarray(dirs)
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def _look_at_origin(view_dir: np.ndarray) -> np.ndarray:
    """R_obj_cam (3, 3), OpenCV camera at ``view_dir`` (unit) looking at the origin."""
    z = -view_dir
    # 'down' of the camera toward -Z of the object where possible; a camera on the Z axis
    # takes -Y instead (any fixed choice works: the 4 in-plane turns cover the rest).
    down = np.array([0.0, 0.0, -1.0]) if abs(z[2]) < 0.99 else np.array([0.0, -1.0, 0.0])
    x = np.cross(down, z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return np.stack([x, y, z], axis=1)


def coarse_rotations() -> np.ndarray:
    """(104, 3, 3) R_cam_obj: 26 cube viewpoints x 4 in-plane rotations (viewpoint-major)."""
    out = []
    for d in cube_viewpoints():
        R_obj_cam = _look_at_origin(d)
        for k in range(4):
            c, s = np.cos(k * np.pi / 2), np.sin(k * np.pi / 2)
            Rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
            out.append((R_obj_cam @ Rz).T)
    return np.round(np.stack(out), 15) + 0.0  # clean -0.0 / 1e-17 residues


def _projected_boxes(K: np.ndarray, R: np.ndarray, t: np.ndarray, P: np.ndarray) -> np.ndarray:
    """(N, 4) xyxy of points P (M, 3) under poses (R (N,3,3), t (N,3))."""
    cam = np.einsum("nij,mj->nmi", R, P) + t[:, None, :]
    z = np.maximum(cam[..., 2], 1e-9)
    u = K[0, 0] * cam[..., 0] / z + K[0, 1] * cam[..., 1] / z + K[0, 2]
    v = K[1, 1] * cam[..., 1] / z + K[1, 2]
    return np.stack([u.min(1), v.min(1), u.max(1), v.max(1)], axis=1)


def initial_poses(R, K, box, points, start_depth: float = 1.0, iterations: int = 20,
                  tol: float = 1e-6) -> np.ndarray:
    """T_cam_obj (N, 4, 4) for rotations ``R`` (N, 3, 3) fitted to ``box`` (xyxy, K's pixels).

    ``points`` (M, 3): model points in the object frame (metres), e.g. mesh vertices.
    The fit stops when every residual (pixels) is below ``tol`` or after ``iterations``
    Gauss-Newton steps; the object is kept in front of the camera (nearest point z >= 1 mm).
    """
    Rb = _as_batch(R, (3, 3), "R")
    Kc = np.asarray(K, dtype=np.float64)
    if Kc.shape != (3, 3) or not np.all(np.isfinite(Kc)) or Kc[0, 0] <= 0 or Kc[1, 1] <= 0:
        raise ValueError(f"K: expected a (3, 3) intrinsic matrix with fx, fy > 0, got shape {Kc.shape}")
    b = np.asarray(box, dtype=np.float64)
    if b.shape != (4,) or not np.all(np.isfinite(b)) or b[2] <= b[0] or b[3] <= b[1]:
        raise ValueError(f"box: expected xyxy with x1 > x0 and y1 > y0, got {b.tolist()}")
    P = np.asarray(points, dtype=np.float64)
    if P.ndim != 2 or P.shape[1] != 3 or len(P) < 2 or not np.all(np.isfinite(P)):
        raise ValueError(f"points: expected (M, 3) finite model points with M >= 2, got {P.shape}")
    if not (np.isfinite(start_depth) and start_depth > 0):
        raise ValueError(f"start_depth: expected a positive number of metres, got {start_depth!r}")

    # A perspective projection maps segments in front of the camera to segments, so the
    # projected box of the points is that of their convex hull's vertices: fewer points.
    try:
        P = P[ConvexHull(P).vertices]
    except QhullError:  # flat or degenerate point sets: keep them all
        pass
    centre = np.array([0.5 * (b[0] + b[2]), 0.5 * (b[1] + b[3])])
    log_size = 0.5 * np.log((b[2] - b[0]) * (b[3] - b[1]))
    # nearest allowed depth of the origin: every point at z >= 1 mm
    log_min_z = np.log(np.maximum(1e-3 - np.einsum("nj,mj->nm", Rb[:, 2, :], P).min(axis=1), 1e-3))

    def residual(p: np.ndarray) -> np.ndarray:
        """(N, 3): box centre error (px) and log size ratio x the box size (px)."""
        z = np.exp(p[:, 2])
        t = np.stack([p[:, 0] * z, p[:, 1] * z, z], axis=1)
        pb = _projected_boxes(Kc, Rb, t, P)
        psize = np.maximum(pb[:, 2:] - pb[:, :2], 1e-12)
        r_c = 0.5 * (pb[:, :2] + pb[:, 2:]) - centre
        r_s = (0.5 * np.log(psize).sum(axis=1) - log_size) * np.exp(log_size)
        return np.concatenate([r_c, r_s[:, None]], axis=1)

    # unknowns per hypothesis: the origin's image direction (x/z, y/z) and log z
    ray = np.linalg.solve(Kc, [centre[0], centre[1], 1.0])
    n = len(Rb)
    p = np.tile([ray[0], ray[1], np.log(start_depth)], (n, 1))
    # first step (MegaPose): depth from the size ratio, which is exact for a distant object
    p[:, 2] += residual(p)[:, 2] / np.exp(log_size)
    p[:, 2] = np.maximum(p[:, 2], log_min_z)
    # then Gauss-Newton on the three residuals (numerical Jacobian, steps on log z limited)
    eps = 1e-7
    for _ in range(iterations):
        r = residual(p)
        if np.all(np.abs(r) < tol):
            break
        J = np.empty((n, 3, 3))
        for k in range(3):
            dp = np.zeros(3)
            dp[k] = eps
            J[:, :, k] = (residual(p + dp) - r) / eps
        step = -np.linalg.solve(J + 1e-12 * np.eye(3), r[:, :, None])[:, :, 0]
        step[:, 2] = np.clip(step[:, 2], -0.5, 0.5)
        p = p + step
        p[:, 2] = np.maximum(p[:, 2], log_min_z)
    z = np.exp(p[:, 2])
    t = np.stack([p[:, 0] * z, p[:, 1] * z, z], axis=1)
    T = np.zeros((n, 4, 4))
    T[:, :3, :3] = Rb
    T[:, :3, 3] = t
    T[:, 3, 3] = 1.0
    return T
