"""Turn manifest object entries into assets and drawn materials (shared by every job type).

:func:`resolve_objects` is the step after the schema (:func:`nerfpose.spec.manifest.load_manifest`)
and before any planning: it loads every mesh once, refuses what no job could use (a file that
does not parse, a flat or degenerate mesh, cameras inside the object) with one line naming
``objects[i].mesh``, and collects warnings about what is probably a mistake (an implausible size).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial import ConvexHull, QhullError

from ..assets import ObjectAsset, count_nonfinite_vertices, load_mesh, make_procedural
from .manifest import Manifest, ManifestError, ObjectSpec
from .seeding import rng_for
from .shaders import load_presets

# Diameters outside this range are almost always a wrong ``mesh.unit`` (a model in mm read as
# metres is 1000x too big); they still build, with a warning.
PLAUSIBLE_DIAMETER_M = (0.005, 2.0)
# A mesh thinner than this fraction of its length along some direction has no usable volume
# (no convex hull for the physics, no inside for masks); 1e-6 of 1 m is a micrometre.
FLAT_FRACTION = 1e-6


@dataclass
class ResolvedObjects:
    """Every object's asset by id, and the warnings to show in the build output and dataset.json."""

    assets: dict[int, ObjectAsset]
    warnings: list[str]


def resolve_objects(manifest: Manifest, manifest_file: Path | str) -> ResolvedObjects:
    """Load and check every object's mesh; raises ManifestError naming ``objects[i].mesh``."""
    origins = manifest.object_origins or tuple(f"objects[{i}]" for i in range(len(manifest.objects)))
    assets: dict[int, ObjectAsset] = {}
    warnings: list[str] = []
    spheres = manifest.capture.spheres
    for obj, where in zip(manifest.objects, origins):
        try:
            asset = load_object_asset(manifest, obj)
        except (ValueError, KeyError, OSError) as exc:
            raise ManifestError(f"{where}.mesh", str(exc).strip("'\""), manifest_file) from exc
        problem = degenerate_mesh(np.asarray(asset.mesh.vertices, dtype=np.float64))
        if problem:
            raise ManifestError(f"{where}.mesh", f"{asset.source or object_name(obj)}: {problem}; expected a solid "
                                "(vertices spanning three dimensions, a hull with volume)", manifest_file)
        diameter = asset.diameter()
        if spheres.unit == "m" and spheres.radii[0] <= diameter / 2:
            raise ManifestError("capture.spheres.radii[0]", f"expected > {diameter / 2:.4f} m (half the diameter of object {obj.id}), "
                                f"got {spheres.radii[0]}", manifest_file)
        bad = count_nonfinite_vertices(manifest.resolve(obj.mesh.file)) if obj.mesh and obj.mesh.file else 0
        if bad:
            warnings.append(f"{where} (id {obj.id}, {object_name(obj)}): {asset.source}: {bad} vertices with a NaN or "
                            "infinite coordinate were dropped with the faces that use them")
        lo, hi = PLAUSIBLE_DIAMETER_M
        if not lo <= diameter <= hi:
            hint = f"is mesh.unit {obj.mesh.unit!r} right?" if obj.mesh.file else "check mesh.params"
            warnings.append(f"{where} (id {obj.id}, {object_name(obj)}): diameter {_length(diameter)} is outside "
                            f"{_length(lo)} - {_length(hi)}; {hint}")
        assets[obj.id] = asset
    return ResolvedObjects(assets, warnings)


def degenerate_mesh(vertices: np.ndarray) -> str | None:
    """Why the vertices bound no volume (all on a point, a line or a plane), or None for a solid."""
    pts = np.unique(vertices, axis=0)
    if len(pts) < 4:
        return f"only {len(pts)} distinct vertices"
    centred = pts - pts.mean(axis=0)
    # Extent along the principal axes: exact zero-thickness test independent of how the mesh is turned.
    axes = np.linalg.svd(centred, full_matrices=False)[2]
    extent = np.ptp(centred @ axes.T, axis=0)
    if extent[0] <= 0:
        return "all vertices coincide"
    if extent[1] <= FLAT_FRACTION * extent[0]:
        return f"all vertices lie on a line ({_length(extent[0])} long)"
    if extent[2] <= FLAT_FRACTION * extent[0]:
        return f"all vertices lie on a plane ({_length(extent[0])} x {_length(extent[1])}, no thickness)"
    try:
        volume = ConvexHull(pts).volume
    except (QhullError, ValueError):
        return "its convex hull cannot be built (degenerate vertices)"
    if volume <= 0:
        return "its convex hull has zero volume"
    return None


def _length(metres: float) -> str:
    """A length for people: mm below 1 m, metres above."""
    return f"{metres * 1000:.3g} mm" if metres < 1.0 else f"{metres:.3g} m"


def load_object_asset(manifest: Manifest, obj: ObjectSpec) -> ObjectAsset:
    """The object's mesh in metres in its own frame (procedural or loaded with its unit)."""
    if obj.mesh.procedural is not None:
        return make_procedural(obj.mesh.procedural, **obj.mesh.params)
    path = manifest.resolve(obj.mesh.file)
    sym = bop_symmetries(manifest.resolve(obj.mesh.models_info), path) if obj.mesh.models_info else {}
    return load_mesh(path, unit=obj.mesh.unit, **sym)


def bop_symmetries(models_info: Path, model_path: Path) -> dict:
    """Symmetries of a BOP model from its models_info.json (mm there, metres here)."""
    stem = model_path.stem
    if not (stem.startswith("obj_") and stem[4:].isdigit()):
        raise ValueError(f"{model_path}: models_info needs a model named obj_<id>.ply to find its entry")
    try:
        info = json.loads(Path(models_info).read_text())
    except (OSError, ValueError) as exc:
        raise ValueError(f"{models_info}: cannot read models_info ({exc})") from exc
    entry = info.get(str(int(stem[4:])), {})
    discrete = []
    for m in entry.get("symmetries_discrete", []):
        T = np.array(m, dtype=np.float64).reshape(4, 4)
        T[:3, 3] /= 1000.0
        discrete.append(T)
    continuous = [{"axis": c["axis"], "offset": [v / 1000.0 for v in c.get("offset", [0, 0, 0])]}
                  for c in entry.get("symmetries_continuous", [])]
    return {"symmetries_discrete": discrete, "symmetries_continuous": continuous}


def object_name(obj: ObjectSpec) -> str:
    if obj.name:
        return obj.name
    if obj.mesh.procedural:
        return obj.mesh.procedural
    return obj.mesh.file.rsplit("/", 1)[-1].rsplit(".", 1)[0]


def draw_material(manifest: Manifest, obj: ObjectSpec) -> dict:
    """The object's material, drawn once from its preset with a seed keyed by the object id.

    Keyed by id (not by list position or job), so the capture and every scene that shows the
    object get the same values.
    """
    presets = load_presets(manifest.resolve(manifest.shaders) if manifest.shaders else None)
    return presets[obj.shader].draw(rng_for(manifest.seed, "material", obj.id))
