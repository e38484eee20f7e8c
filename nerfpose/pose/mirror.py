"""The refiner's update averaged with the update it gives for the left-right mirrored inputs.

A left-right mirror of the crop pair (observed, rendered) is the image pair of the mirrored
scene: the world reflected in the plane x = const of the camera frame, ``M = diag(-1, 1, 1)``.
When the object has a mirror plane, the mirrored object is the object itself at a proper
pose, so the mirrored pair is one more input of the kind the refiner was trained on, with
the same light from above (a turn by 180 degrees is not: measured, it makes the refiner worse).
Its update maps back exactly (``unmirror_output``), and the mean of the two is one update of
the same kind; the two passes disagree by their noise, which the mean halves, as the mean of
two refiners does (``ensemble.py``) at one network's weights.

- ``mirror_inputs``: both crops flipped along their width; the rendered normals' x component
  (camera frame, ``render_input.py``) negated, as the mirror turns them.
- ``unmirror_output``: the 9 outputs of the mirrored pair (``update.py``'s parametrisation) as
  the update of the original pair: the rotation ``dR`` becomes ``M dR M``, which on the 6D
  columns ``(a1, a2)`` is ``a1 -> -M a1``, ``a2 -> M a2``; the image-plane move ``vx`` changes
  sign; ``vy`` and the depth ratio do not. Linear, so it applies to the raw outputs.
- ``mirror_plane``: whether an object mesh has a mirror plane, so that the average is only used
  where it is valid (a chiral object mirrored is another object).
"""

from __future__ import annotations

import numpy as np
import torch

#: Per-output factor mapping the mirrored pair's update to the original's (see the module doc).
UNMIRROR_SIGNS = (1.0, -1.0, -1.0, -1.0, 1.0, 1.0, -1.0, 1.0, 1.0)

#: How far (a fraction of the object's diameter) the mirrored surface may lie from the surface:
#: 2 % is about one pixel of a 64 x 48 crop, which the crop camera grows to 1.4 boxes.
MIRROR_TOLERANCE = 0.02


def mirror_inputs(observed: torch.Tensor, rendered: torch.Tensor, render_channels: int) -> tuple[torch.Tensor, torch.Tensor]:
    """(observed (B, 3, h, w), rendered (B, C, h, w)) mirrored left-right.

    ``render_channels`` 6 is ``rgb+normals``: channel 3 (the normals' x) changes sign.
    """
    obs = observed.flip(-1)
    ren = rendered.flip(-1)
    if int(render_channels) == 6:
        if rendered.shape[1] != 6:
            raise ValueError(f"rendered: expected 6 channels (rgb+normals, one view), got {rendered.shape[1]}")
        ren = ren.clone()
        ren[:, 3] = -ren[:, 3]
    return obs, ren


def unmirror_output(out: torch.Tensor) -> torch.Tensor:
    """The refiner's (B, 9) outputs for mirrored inputs, as outputs for the original inputs."""
    if out.ndim != 2 or out.shape[1] != 9:
        raise ValueError(f"out: expected (B, 9) refiner outputs, got {tuple(out.shape)}")
    return out * torch.tensor(UNMIRROR_SIGNS, dtype=out.dtype, device=out.device)


def mirror_plane(mesh, tolerance: float = MIRROR_TOLERANCE, samples: int = 1500, seed: int = 0):
    """A mirror plane of a mesh: ``(normal (3,), point (3,))`` in its own frame and units, or None.

    A plane is a mirror plane when every surface point reflected in it lies within
    ``tolerance`` times the mesh's diameter (the largest vertex distance) of the surface.
    Candidates pass through the surface's centroid, which any symmetry keeps: the frame's axes,
    the principal axes of the surface (a mirror's normal is one of them), and where two
    principal moments are equal (a body of revolution, a hexagonal nut) 24 directions in their
    plane, since the axes found there are arbitrary. The first that passes is returned.
    """
    import trimesh

    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise ValueError("mirror_plane: expected a trimesh.Trimesh with faces")
    rng = np.random.default_rng(seed)
    pts, _ = trimesh.sample.sample_surface(mesh, samples, seed=int(rng.integers(2**31)))
    pts = np.asarray(pts, dtype=np.float64)
    hull = np.asarray(mesh.convex_hull.vertices, dtype=np.float64)
    diameter = float(np.max(np.linalg.norm(hull[:, None] - hull[None], axis=-1)))
    c = pts.mean(axis=0)
    moments, axes = np.linalg.eigh(np.cov((pts - c).T))
    normals = list(np.eye(3)) + [axes[:, i] for i in range(3)]  # modelled objects are often axis-aligned
    scale = max(float(moments[-1]), 1e-30)
    for i in range(3):
        for j in range(i + 1, 3):
            if abs(moments[i] - moments[j]) <= 0.05 * scale:
                for a in np.linspace(0.0, np.pi, 24, endpoint=False):
                    normals.append(np.cos(a) * axes[:, i] + np.sin(a) * axes[:, j])
    query = trimesh.proximity.ProximityQuery(mesh)
    limit = tolerance * diameter
    for n in normals:
        n = n / np.linalg.norm(n)
        reflected = pts - 2.0 * ((pts - c) @ n)[:, None] * n[None]
        # a tenth of the points first: most candidates fail on them, at a tenth of the cost
        if all(np.abs(query.signed_distance(part)).max() <= limit
               for part in (reflected[::10], reflected)):
            return n, c
    return None


def mirror_symmetric_objects(dataset_root, obj_ids=None, tolerance: float = MIRROR_TOLERANCE) -> dict[int, bool]:
    """``{object id: whether its model has a mirror plane}`` for a dataset's objects (all when
    ``obj_ids`` is None); the models are checked against the index (``renderers.load_meshes``)."""
    from .renderers import load_meshes

    return mirror_symmetric(load_meshes(dataset_root, obj_ids), tolerance)


def mirror_symmetric(meshes: dict, tolerance: float = MIRROR_TOLERANCE) -> dict[int, bool]:
    """``{object id: whether its mesh has a mirror plane}`` for ``{object id: trimesh}``."""
    return {int(i): mirror_plane(m, tolerance) is not None for i, m in meshes.items()}
