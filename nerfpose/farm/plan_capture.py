"""Capture planner: one NeRF capture job per object (DESIGN §1.2).

A job spec is plain JSON holding everything its Blender process needs (poses, intrinsics,
drawn materials, wall textures, lights, render settings), so a job is reproducible from its
spec alone and its hash says exactly when it must rerun.
"""

from __future__ import annotations

import colorsys
from dataclasses import asdict

import numpy as np

from .. import __version__
from ..assets import ObjectAsset
from ..formats.nerf_capture import crop_box_radius, ngp_scale_and_aabb
from ..geometry import concentric_sphere_rig, cv_to_gl, intrinsics_from_fov, split_views
from ..spec.manifest import Manifest, ObjectSpec, texture_images
from ..spec.resolve import draw_material, object_name
from ..spec.seeding import cycles_seed, derive_seed, rng_for
from .jobs import PROCEDURAL_TEXTURES, Job, model_relpath, spec_hash

WALL_NAMES = ("+x", "-x", "+y", "-y", "+z", "-z")
CROP_FACTOR = 1.1
# Point-light power per squared metre of light-to-object distance at intensity 1: it keeps the
# object's irradiance (and so the exposure) the same whatever the room size.
LIGHT_W_PER_M2 = 8.0


def _box(lo: np.ndarray, hi: np.ndarray) -> dict:
    return {"min": [float(v) for v in lo], "max": [float(v) for v in hi]}


def _wall_textures(manifest: Manifest, rng: np.random.Generator) -> list[dict]:
    """One texture per wall, all different kinds, colours drawn with good contrast."""
    folder = manifest.capture.room.textures
    images = texture_images(manifest.resolve(folder)) if folder != "procedural" else []
    kinds = [PROCEDURAL_TEXTURES[i] for i in rng.permutation(len(PROCEDURAL_TEXTURES))]
    walls = []
    for name, kind in zip(WALL_NAMES, kinds):
        h = float(rng.uniform(0, 1))
        c1 = colorsys.hsv_to_rgb(h, float(rng.uniform(0.3, 0.8)), float(rng.uniform(0.55, 0.9)))
        c2 = colorsys.hsv_to_rgb((h + float(rng.uniform(0.3, 0.7))) % 1.0, float(rng.uniform(0.2, 0.7)), float(rng.uniform(0.08, 0.35)))
        tex = {"kind": kind, "scale": float(rng.uniform(3.0, 8.0)),
               "color1": [round(c, 6) for c in c1], "color2": [round(c, 6) for c in c2]}
        if images:
            tex = {"kind": "image", "scale": 1.0, "color1": tex["color1"], "color2": tex["color2"],
                   "image": str(images[int(rng.integers(len(images)))].resolve())}
        walls.append({"name": name, "texture": tex})
    return walls


def _lights(manifest: Manifest, half: float) -> list[dict]:
    """Four point lights, one near each side wall, at the manifest's height."""
    spec = manifest.capture.lights
    d, z = 0.8 * half, spec.height * half
    lights = []
    for x, y in ((d, 0.0), (-d, 0.0), (0.0, d), (0.0, -d)):
        dist2 = x * x + y * y + z * z
        lights.append({"location": [x, y, z], "energy_w": spec.intensity * LIGHT_W_PER_M2 * dist2,
                       "radius_m": spec.radius * half, "color": [1.0, 1.0, 1.0]})
    return lights


def plan_capture(manifest: Manifest, obj: ObjectSpec, asset: ObjectAsset) -> Job:
    """The NeRF capture job of one object."""
    job_id = f"capture/obj_{obj.id:06d}"
    seed = derive_seed(manifest.seed, job_id)
    cap = manifest.capture
    diameter = asset.diameter()
    scale = diameter if cap.spheres.unit == "diameter" else 1.0
    radii = [float(r * scale) for r in cap.spheres.radii]
    lo, hi = asset.tight_box()
    clo, chi = asset.crop_box(CROP_FACTOR)
    # The rig is centred on the tight box, not on the origin: a user mesh's origin can lie far
    # from its geometry. The object frame itself never moves (poses, boxes stay in it).
    centre = 0.5 * (lo + hi)
    rng = np.random.default_rng(seed)
    views = concentric_sphere_rig(radii, cap.spheres.elevation_list(), cap.spheres.azimuths, rng, cap.spheres.stagger,
                                  centre=centre)
    splits = split_views(len(views), cap.splits.val, cap.splits.test, rng)
    # The room stays centred on the origin (the frame the capture is written in); it grows by the
    # rig's offset so the farthest camera keeps the same clearance from the walls.
    half = cap.room.half_size * radii[-1] + float(np.max(np.abs(centre)))
    width, height = cap.resolution
    K = intrinsics_from_fov(width, height, cap.fov_deg)
    ngp_scale, aabb = ngp_scale_and_aabb(crop_box_radius(clo, chi), half)
    spec = {
        "kind": "nerf_capture",
        "job_id": job_id,
        "outputs": [f"captures/obj_{obj.id:06d}"],
        "nerfpose_version": __version__,
        "seed": seed,
        "cycles_seed": cycles_seed(seed),
        "object": {"id": obj.id, "name": object_name(obj), "source": asset.source, "model": model_relpath(obj.id),
                   "diameter_m": diameter, "tight_box": _box(lo, hi), "crop_box": _box(clo, chi), "crop_factor": CROP_FACTOR},
        "material": draw_material(manifest, obj),
        "camera": {"width": width, "height": height, "K": K.tolist(), "fov_x_deg": cap.fov_deg},
        "rig": {"radii_m": radii, "elevations_deg": cap.spheres.elevation_list(), "azimuths": cap.spheres.azimuths,
                "stagger": cap.spheres.stagger, "centre_m": [float(v) for v in centre]},
        "views": [{"sphere": v.sphere, "radius_m": v.radius, "elevation_deg": v.elevation_deg, "azimuth_deg": v.azimuth_deg,
                   "T_world_cam": v.T_world_cam.tolist(), "T_world_cam_gl": cv_to_gl(v.T_world_cam).tolist()} for v in views],
        "splits": splits,
        "room": {"half_size_m": half, "walls": _wall_textures(manifest, rng_for(seed, "walls"))},
        "lights": _lights(manifest, half),
        "render": asdict(manifest.render),
        "ngp": {"scale": ngp_scale, "aabb_scale": aabb},
    }
    return Job(job_id, "nerf_capture", tuple(spec["outputs"]), spec, spec_hash(spec), len(views))
