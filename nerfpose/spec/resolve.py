"""Turn manifest object entries into assets and drawn materials (shared by every job type)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..assets import ObjectAsset, load_mesh, make_procedural
from .manifest import Manifest, ObjectSpec
from .seeding import rng_for
from .shaders import load_presets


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
