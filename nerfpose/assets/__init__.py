"""Object assets: procedural glassware and metal parts, user meshes, BOP model files.

Everything in memory is in metres in the object frame; BOP files are in millimetres.
"""

from .meshio import (
    MESH_EXTENSIONS,
    UNITS,
    ContinuousSymmetry,
    ObjectAsset,
    count_nonfinite_vertices,
    load_bop_model,
    load_mesh,
    models_info_entry,
    write_bop_models,
)
from .procedural import (
    PROCEDURAL,
    UnknownProceduralError,
    make_procedural,
    procedural_defaults,
    procedural_names,
)

__all__ = [
    "MESH_EXTENSIONS",
    "PROCEDURAL",
    "UNITS",
    "ContinuousSymmetry",
    "ObjectAsset",
    "UnknownProceduralError",
    "count_nonfinite_vertices",
    "load_bop_model",
    "load_mesh",
    "make_procedural",
    "models_info_entry",
    "procedural_defaults",
    "procedural_names",
    "write_bop_models",
]
