"""Concentric-sphere camera rig for NeRF captures (DESIGN §1.2).

Cameras lie on three (or more) spheres centred on one point, the centre of the object's tight
box (the object frame's origin can be anywhere, so cameras aimed at the origin would frame an
off-centre mesh badly). On each sphere the elevation x azimuth grid is dense and regular; a
per-sphere azimuth offset drawn from the seed staggers the spheres so that no two share a
meridian. Every camera looks at the centre with camera x horizontal (fixed in-plane rotation),
and all share one K. Poses stay in the object frame: only the eye and the target move.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .poses import look_at


@dataclass(frozen=True)
class RigView:
    """One camera of the rig: which sphere it sits on and its OpenCV camera-to-world pose."""

    sphere: int
    radius: float  # metres
    elevation_deg: float
    azimuth_deg: float
    T_world_cam: np.ndarray  # 4x4, OpenCV


def sphere_point(radius: float, elevation_deg: float, azimuth_deg: float) -> np.ndarray:
    """Cartesian point (metres) at an elevation above the XY plane and an azimuth from +X."""
    el, az = np.radians(elevation_deg), np.radians(azimuth_deg)
    return radius * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])


def concentric_sphere_rig(
    radii: list[float],
    elevations_deg: list[float],
    azimuth_count: int,
    rng: np.random.Generator,
    stagger: bool = True,
    centre: np.ndarray | None = None,
) -> list[RigView]:
    """Camera views on concentric spheres, deterministic for a given generator state.

    radii: sphere radii in metres (already resolved from diameter multiples).
    elevations_deg: the elevation rows used on every sphere (may include negative values).
    azimuth_count: cameras per elevation row, evenly spaced over 360°.
    stagger: draw one azimuth offset per sphere (uniform over one grid step) from ``rng``.
    centre: the point (metres, object frame) the spheres are centred on and every camera looks at;
        default the origin.
    """
    centre = np.zeros(3) if centre is None else np.asarray(centre, dtype=np.float64).reshape(3)
    if azimuth_count < 1:
        raise ValueError("azimuth_count must be >= 1")
    step = 360.0 / azimuth_count
    views: list[RigView] = []
    for s, radius in enumerate(radii):
        if radius <= 0:
            raise ValueError(f"sphere radius must be positive, got {radius}")
        offset = float(rng.uniform(0.0, step)) if stagger else 0.0
        for el in elevations_deg:
            for k in range(azimuth_count):
                az = (offset + k * step) % 360.0
                eye = centre + sphere_point(radius, el, az)
                views.append(RigView(s, float(radius), float(el), az, look_at(eye, centre)))
    return views


def split_views(n_views: int, val_fraction: float, test_fraction: float, rng: np.random.Generator) -> dict[str, list[int]]:
    """Disjoint train/val/test index lists covering range(n_views); at least one train view."""
    order = rng.permutation(n_views)
    n_val = int(round(val_fraction * n_views))
    n_test = int(round(test_fraction * n_views))
    if n_val + n_test >= n_views:
        raise ValueError(f"val+test fractions leave no training view out of {n_views}")
    return {
        "val": sorted(int(i) for i in order[:n_val]),
        "test": sorted(int(i) for i in order[n_val : n_val + n_test]),
        "train": sorted(int(i) for i in order[n_val + n_test :]),
    }
