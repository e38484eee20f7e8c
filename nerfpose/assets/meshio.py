"""Object assets, user-mesh import and the BOP model writer.

Units: everything an :class:`ObjectAsset` holds is in metres, in the object frame (the
mesh's own frame, never re-centred). The BOP files written here are in millimetres, as the
BOP toolkit expects; the conversion happens only in :func:`models_info_entry`,
:func:`write_bop_models` and :func:`load_bop_model`.

The asset types live in this module (rather than a separate ``types`` module) so that
``procedural`` and the I/O code share them without an import cycle.
"""

from __future__ import annotations

import io
import json
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import trimesh
from scipy.spatial import ConvexHull, QhullError

#: Factor from each supported source unit to metres.
UNITS: dict[str, float] = {"m": 1.0, "cm": 0.01, "mm": 0.001, "in": 0.0254}

#: File extensions :func:`load_mesh` accepts (lower case, with the dot).
MESH_EXTENSIONS: tuple[str, ...] = (".obj", ".ply", ".stl", ".glb", ".gltf")

_M_TO_MM = 1000.0
# Tolerance on R^T R = I and det R = 1 for symmetry transforms given by callers.
_ROTATION_TOL = 1e-6


# --------------------------------------------------------------------------------------
# Asset types
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ContinuousSymmetry:
    """A continuous rotational symmetry: any rotation about ``axis`` through ``offset``.

    ``axis`` is a unit vector in the object frame (normalised here if needed); ``offset``
    is a point on the axis in metres.
    """

    axis: tuple[float, float, float]
    offset: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        axis = np.asarray(self.axis, dtype=np.float64).reshape(-1)
        offset = np.asarray(self.offset, dtype=np.float64).reshape(-1)
        if axis.shape != (3,) or offset.shape != (3,):
            raise ValueError(
                f"ContinuousSymmetry: axis and offset must be 3-vectors, got {self.axis!r}, {self.offset!r}"
            )
        norm = float(np.linalg.norm(axis))
        if not np.all(np.isfinite(axis)) or norm < 1e-12:
            raise ValueError(f"ContinuousSymmetry: axis must be a non-zero finite vector, got {self.axis!r}")
        if not np.all(np.isfinite(offset)):
            raise ValueError(f"ContinuousSymmetry: offset must be finite, got {self.offset!r}")
        # frozen dataclass: normalise through object.__setattr__
        object.__setattr__(self, "axis", tuple(float(a) for a in axis / norm))
        object.__setattr__(self, "offset", tuple(float(o) for o in offset))


@dataclass
class ObjectAsset:
    """One object: its mesh in metres (object frame) and its symmetries.

    ``symmetries_discrete`` are 4x4 float64 rigid transforms (translation in metres) that
    map the object onto itself, the identity not included. ``unit_scale`` is the factor
    that was applied to the source file's coordinates to get metres.
    """

    name: str
    mesh: trimesh.Trimesh
    symmetries_discrete: list[np.ndarray] = field(default_factory=list)
    symmetries_continuous: list[ContinuousSymmetry] = field(default_factory=list)
    source: str = ""
    unit_scale: float = 1.0

    def __post_init__(self) -> None:
        if not isinstance(self.mesh, trimesh.Trimesh):
            raise ValueError(f"ObjectAsset {self.name!r}: mesh must be a trimesh.Trimesh, got {type(self.mesh).__name__}")
        what = f"ObjectAsset {self.name!r}"
        self.symmetries_discrete = [_as_symmetry_matrix(t, f"{what}: symmetries_discrete[{i}]")
                                    for i, t in enumerate(self.symmetries_discrete)]
        self.symmetries_continuous = [_as_continuous(s, f"{what}: symmetries_continuous[{i}]")
                                      for i, s in enumerate(self.symmetries_continuous)]

    def diameter(self) -> float:
        """Largest distance between any two vertices, in metres.

        Exact: the farthest pair of a point set is always a pair of convex-hull vertices,
        so only those are compared.
        """
        return _max_pairwise_distance(np.asarray(self.mesh.vertices, dtype=np.float64))

    def tight_box(self) -> tuple[np.ndarray, np.ndarray]:
        """Axis-aligned (min corner, max corner) of the mesh in the object frame, metres."""
        bounds = np.asarray(self.mesh.bounds, dtype=np.float64)
        return bounds[0].copy(), bounds[1].copy()

    def crop_box(self, factor: float = 1.1) -> tuple[np.ndarray, np.ndarray]:
        """The tight box scaled by ``factor`` about its centre: (min, max) in metres."""
        if not (isinstance(factor, (int, float)) and math.isfinite(factor) and factor > 0):
            raise ValueError(f"crop_box: factor must be a positive number, got {factor!r}")
        lo, hi = self.tight_box()
        centre = 0.5 * (lo + hi)
        half = 0.5 * (hi - lo) * float(factor)
        return centre - half, centre + half


def _as_symmetry_matrix(value: Any, what: str) -> np.ndarray:
    """Check that ``value`` is a 4x4 proper rigid transform and return it as float64."""
    try:
        mat = np.array(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{what}: expected a 4x4 matrix of numbers ({exc})") from exc
    if mat.shape == (16,):
        mat = mat.reshape(4, 4)
    if mat.shape != (4, 4) or not np.all(np.isfinite(mat)):
        raise ValueError(f"{what}: expected a finite 4x4 matrix, got shape {mat.shape}")
    if not np.allclose(mat[3], [0.0, 0.0, 0.0, 1.0], atol=_ROTATION_TOL):
        raise ValueError(f"{what}: last row must be [0, 0, 0, 1], got {mat[3].tolist()}")
    rot = mat[:3, :3]
    # Only proper rotations are symmetries of a physical object (a mirror is not a pose).
    if not np.allclose(rot.T @ rot, np.eye(3), atol=_ROTATION_TOL) or np.linalg.det(rot) < 0:
        raise ValueError(f"{what}: the 3x3 block must be a proper rotation (orthonormal, det +1)")
    return mat


def _as_continuous(value: Any, what: str) -> ContinuousSymmetry:
    """Accept a :class:`ContinuousSymmetry` or a mapping with ``axis`` and ``offset`` (metres)."""
    if isinstance(value, ContinuousSymmetry):
        return value
    if isinstance(value, Mapping) and "axis" in value:
        try:
            return ContinuousSymmetry(tuple(value["axis"]), tuple(value.get("offset", (0.0, 0.0, 0.0))))
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{what}: {exc}") from exc
    raise ValueError(f"{what}: expected a ContinuousSymmetry or a dict with 'axis' and 'offset', got {value!r}")


def _max_pairwise_distance(points: np.ndarray) -> float:
    """Exact diameter of a point set (same units as ``points``)."""
    pts = np.unique(points, axis=0)
    if len(pts) < 2:
        return 0.0
    try:
        pts = pts[ConvexHull(pts).vertices]
    except (QhullError, ValueError):
        # Flat or degenerate sets have no 3D hull; compare all points instead.
        pass
    best = 0.0
    # Chunked so that large user meshes do not build an n x n matrix at once.
    chunk = 2048
    for start in range(0, len(pts), chunk):
        block = pts[start:start + chunk]
        d2 = ((block[:, None, :] - pts[None, :, :]) ** 2).sum(axis=-1)
        best = max(best, float(d2.max()))
    return math.sqrt(best)


# --------------------------------------------------------------------------------------
# User meshes
# --------------------------------------------------------------------------------------


def load_mesh(
    path: str | Path,
    unit: str = "m",
    *,
    symmetries_discrete: Iterable[Any] | None = None,
    symmetries_continuous: Iterable[Any] | None = None,
) -> ObjectAsset:
    """Load a user mesh (OBJ, PLY, STL, GLB/GLTF) as an :class:`ObjectAsset` in metres.

    ``unit`` is the unit of the file's coordinates (one of ``m``, ``cm``, ``mm``, ``in``);
    vertices are multiplied by the matching factor, recorded as ``unit_scale``. The mesh is
    NOT re-centred: the object frame is the file's frame. A scene (GLB/GLTF, multi-object
    OBJ) is flattened into one mesh with every node transform applied. Symmetries, if
    given, are in the object frame after scaling (translations in metres).

    Raises ValueError naming the file for a missing file, an unsupported extension, an
    unknown unit, a parse failure or a file without triangles.
    """
    path = Path(path)
    if unit not in UNITS:
        raise ValueError(f"{path}: unknown unit {unit!r}; expected one of {', '.join(UNITS)}")
    if not path.is_file():
        raise ValueError(f"{path}: mesh file not found")
    ext = path.suffix.lower()
    if ext not in MESH_EXTENSIONS:
        raise ValueError(
            f"{path}: unsupported mesh extension {path.suffix!r}; expected one of {', '.join(MESH_EXTENSIONS)}"
        )
    try:
        scene = trimesh.load_scene(str(path), file_type=ext[1:])
    except Exception as exc:  # trimesh raises many types; all mean "could not parse"
        raise ValueError(f"{path}: could not parse {ext[1:].upper()} file: {type(exc).__name__}: {exc}") from exc

    mesh = _flatten_scene(scene)
    if mesh is None or len(mesh.faces) == 0:
        raise ValueError(f"{path}: the file contains no triangles (faces); a mesh surface is required")
    scale = UNITS[unit]
    if scale != 1.0:
        # apply_scale scales about the origin, so the object frame is preserved.
        mesh.apply_scale(scale)

    what = f"{path}"
    discrete = [_as_symmetry_matrix(t, f"{what}: symmetries_discrete[{i}]")
                for i, t in enumerate(symmetries_discrete or [])]
    continuous = [_as_continuous(s, f"{what}: symmetries_continuous[{i}]")
                  for i, s in enumerate(symmetries_continuous or [])]
    return ObjectAsset(
        name=path.stem,
        mesh=mesh,
        symmetries_discrete=discrete,
        symmetries_continuous=continuous,
        source=str(path),
        unit_scale=scale,
    )


def count_nonfinite_vertices(path: str | Path) -> int:
    """Vertices with a NaN or infinite coordinate in the file as written. ``load_mesh`` never sees
    them: trimesh's processing drops them and every face that uses them, without a word. A second,
    unprocessed read of the file, so only for reporting (a warning)."""
    ext = Path(path).suffix.lower()
    try:
        scene = trimesh.load_scene(str(path), file_type=ext[1:], process=False)
    except Exception:  # load_mesh has read it already; a reader that fails here reports nothing
        return 0
    return int(sum((~np.isfinite(np.asarray(g.vertices, dtype=np.float64))).any(axis=1).sum()
                   for g in scene.geometry.values() if isinstance(g, trimesh.Trimesh)))


def _flatten_scene(scene: trimesh.Scene) -> trimesh.Trimesh | None:
    """Bake every node transform and concatenate the triangle meshes of a scene.

    Non-mesh geometry (paths, point clouds) is dropped. A single mesh keeps its visual;
    several are concatenated as geometry only, since materials are assigned by the farm.
    Order follows the scene graph (file order), so the result is deterministic.
    """
    parts: list[trimesh.Trimesh] = []
    for node in scene.graph.nodes_geometry:
        transform, geom_name = scene.graph[node]
        geom = scene.geometry.get(geom_name)
        if not isinstance(geom, trimesh.Trimesh) or len(geom.faces) == 0:
            continue
        part = geom.copy()
        part.apply_transform(np.asarray(transform, dtype=np.float64))
        parts.append(part)
    if not parts:
        return None
    if len(parts) == 1:
        return parts[0]
    vertices, faces, offset = [], [], 0
    for part in parts:
        vertices.append(np.asarray(part.vertices, dtype=np.float64))
        faces.append(np.asarray(part.faces, dtype=np.int64) + offset)
        offset += len(part.vertices)
    return trimesh.Trimesh(vertices=np.vstack(vertices), faces=np.vstack(faces), process=True)


# --------------------------------------------------------------------------------------
# BOP models
# --------------------------------------------------------------------------------------


def _clean_float(value: float, decimals: int = 6) -> float:
    """Round for stable text output and turn -0.0 into 0.0."""
    return float(round(float(value), decimals)) + 0.0


def models_info_entry(asset: ObjectAsset) -> dict:
    """The BOP ``models_info.json`` entry of one asset, in MILLIMETRES.

    Keys: ``diameter``, ``min_x``, ``min_y``, ``min_z``, ``size_x``, ``size_y``,
    ``size_z``; plus ``symmetries_discrete`` (list of 16 row-major floats per transform,
    translation in mm) and ``symmetries_continuous`` (list of ``{"axis", "offset"}``,
    offset in mm) only when the asset has any, as the BOP toolkit writes them.
    """
    lo, hi = asset.tight_box()
    lo_mm, size_mm = lo * _M_TO_MM, (hi - lo) * _M_TO_MM
    entry: dict[str, Any] = {"diameter": _clean_float(asset.diameter() * _M_TO_MM)}
    for axis, i in (("x", 0), ("y", 1), ("z", 2)):
        entry[f"min_{axis}"] = _clean_float(lo_mm[i])
    for axis, i in (("x", 0), ("y", 1), ("z", 2)):
        entry[f"size_{axis}"] = _clean_float(size_mm[i])
    if asset.symmetries_discrete:
        mats = []
        for t in asset.symmetries_discrete:
            t_mm = np.array(t, dtype=np.float64)
            t_mm[:3, 3] *= _M_TO_MM
            mats.append([_clean_float(v, 12) for v in t_mm.reshape(-1)])
        entry["symmetries_discrete"] = mats
    if asset.symmetries_continuous:
        entry["symmetries_continuous"] = [
            {
                "axis": [_clean_float(a, 12) for a in s.axis],
                "offset": [_clean_float(o * _M_TO_MM) for o in s.offset],
            }
            for s in asset.symmetries_continuous
        ]
    return entry


def _ply_ascii(mesh: trimesh.Trimesh) -> bytes:
    """ASCII PLY of ``mesh`` with vertices converted to millimetres and vertex normals.

    Fixed-precision formatting (1e-6 mm, normals 1e-6) makes the bytes a pure function of
    the mesh arrays.
    """
    verts_mm = np.round(np.asarray(mesh.vertices, dtype=np.float64) * _M_TO_MM, 6) + 0.0
    normals = np.round(np.asarray(mesh.vertex_normals, dtype=np.float64), 6) + 0.0
    faces = np.asarray(mesh.faces, dtype=np.int64)
    header = "\n".join([
        "ply",
        "format ascii 1.0",
        "comment nerfpose BOP model, units: millimetres",
        f"element vertex {len(verts_mm)}",
        "property float x",
        "property float y",
        "property float z",
        "property float nx",
        "property float ny",
        "property float nz",
        f"element face {len(faces)}",
        "property list uchar int vertex_indices",
        "end_header",
    ]) + "\n"
    buf = io.StringIO()
    buf.write(header)
    np.savetxt(buf, np.hstack([verts_mm, normals]), fmt="%.6f", delimiter=" ", newline="\n")
    np.savetxt(buf, np.hstack([np.full((len(faces), 1), 3), faces]), fmt="%d", delimiter=" ", newline="\n")
    return buf.getvalue().encode("ascii")


def write_bop_models(assets: dict[int, ObjectAsset], models_dir: str | Path) -> dict[int, Path]:
    """Write ``obj_{id:06d}.ply`` (ASCII, mm, with vertex normals) and ``models_info.json``.

    ``models_info.json`` maps each id, as a decimal string in numeric order, to
    :func:`models_info_entry`. Output bytes depend only on the input. Returns id -> PLY path.
    """
    models_dir = Path(models_dir)
    ids = list(assets)
    for obj_id in ids:
        if isinstance(obj_id, bool) or not isinstance(obj_id, (int, np.integer)) or obj_id <= 0:
            raise ValueError(f"write_bop_models: object ids must be positive integers, got {obj_id!r}")
        if not isinstance(assets[obj_id], ObjectAsset):
            raise ValueError(f"write_bop_models: assets[{obj_id}] must be an ObjectAsset")
    models_dir.mkdir(parents=True, exist_ok=True)

    paths: dict[int, Path] = {}
    info: dict[str, dict] = {}
    for obj_id in sorted(int(i) for i in ids):
        asset = assets[obj_id]
        ply_path = models_dir / f"obj_{obj_id:06d}.ply"
        ply_path.write_bytes(_ply_ascii(asset.mesh))
        paths[obj_id] = ply_path
        info[str(obj_id)] = models_info_entry(asset)
    text = json.dumps(info, indent=2) + "\n"
    (models_dir / "models_info.json").write_bytes(text.encode("ascii"))
    return paths


def load_bop_model(path: str | Path) -> trimesh.Trimesh:
    """Read a BOP model PLY (millimetres) and return it in METRES.

    Vertex order and faces are kept as in the file (no processing), so indices match.
    """
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path}: BOP model file not found")
    try:
        mesh = trimesh.load_mesh(str(path), file_type="ply", process=False)
    except Exception as exc:
        raise ValueError(f"{path}: could not parse PLY file: {type(exc).__name__}: {exc}") from exc
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise ValueError(f"{path}: the PLY file contains no triangles")
    # Normals are unit vectors, unchanged by the mm -> m scale; trimesh keeps the ones
    # read from the file (and computes them only if the file had none).
    return trimesh.Trimesh(
        vertices=np.asarray(mesh.vertices, dtype=np.float64) / _M_TO_MM,
        faces=np.asarray(mesh.faces, dtype=np.int64),
        vertex_normals=np.asarray(mesh.vertex_normals, dtype=np.float64),
        process=False,
    )


# --------------------------------------------------------------------------------------
# BOP evaluation models (models_eval/)
# --------------------------------------------------------------------------------------

#: Grid cell of the evaluation models, as a fraction of the object's diameter: about one
#: vertex per cell the surface passes through, i.e. ~area / cell^2 vertices whatever the
#: object's size (a 16 mm nut gets 0.32 mm spacing, a 150 mm bottle 3 mm).
EVAL_CELL_FRACTION = 0.02


def resample_for_eval(mesh: trimesh.Trimesh, cell: float) -> trimesh.Trimesh:
    """The surface of ``mesh`` with a roughly uniform vertex density (spacing ~``cell``).

    The BOP toolkit computes ADD/ADI/MSSD/MSPD over the vertices of ``models_eval``, which it
    makes "uniformly resampled" (MeshLab's uniform resampling, then decimation): a mesh whose
    vertices crowd where the modeller needed small triangles would weight those parts more.
    Here: subdivide every triangle until no edge is longer than ``cell`` (long faces gain
    vertices), then keep one vertex per ``cell``-sized grid cell, the original or subdivision
    vertex nearest the mean of that cell's vertices (so every kept vertex lies on the input
    surface, exactly), and re-index the faces onto the kept vertices (faces that collapse
    are dropped). Deterministic: the same mesh gives the same arrays.
    """
    if not (math.isfinite(cell) and cell > 0):
        raise ValueError(f"resample_for_eval: cell must be a positive length, got {cell!r}")
    v, f = trimesh.remesh.subdivide_to_size(np.asarray(mesh.vertices, dtype=np.float64),
                                            np.asarray(mesh.faces, dtype=np.int64), max_edge=cell, max_iter=64)
    keys = np.floor(v / cell).astype(np.int64)
    keys -= keys.min(axis=0)
    # one integer per cell, in the same (x, y, z) lexicographic order as np.unique(axis=0), but fast
    lin = np.ravel_multi_index(keys.T, tuple(int(k) + 1 for k in keys.max(axis=0)))
    _, cell_of = np.unique(lin, return_inverse=True)
    cell_of = cell_of.reshape(-1)
    n_cells = int(cell_of.max()) + 1
    mean = np.zeros((n_cells, 3))
    np.add.at(mean, cell_of, v)
    mean /= np.bincount(cell_of, minlength=n_cells)[:, None]
    d2 = ((v - mean[cell_of]) ** 2).sum(axis=1)
    # the representative of each cell: its vertex nearest the cell mean (lowest index on ties)
    order = np.lexsort((np.arange(len(v)), d2, cell_of))
    first = np.ones(len(order), dtype=bool)
    first[1:] = cell_of[order][1:] != cell_of[order][:-1]
    rep = order[first]  # rep[c] = vertex kept for cell c (cells come out sorted)
    faces = cell_of[f]
    ok = (faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2]) & (faces[:, 0] != faces[:, 2])
    faces = faces[ok]
    if len(faces):  # one copy of each face (same three cells), first occurrence, its winding
        fs = np.sort(faces, axis=1)
        _, first_of = np.unique((fs[:, 0] * n_cells + fs[:, 1]) * n_cells + fs[:, 2], return_index=True)
        faces = faces[np.sort(first_of)]
    # A cell whose vertex is left in no face keeps it: the evaluation uses only the points.
    return trimesh.Trimesh(vertices=v[rep], faces=faces.reshape(-1, 3), process=False)


def eval_asset(asset: ObjectAsset, cell_fraction: float = EVAL_CELL_FRACTION) -> ObjectAsset:
    """The asset with its mesh resampled for evaluation (same frame, symmetries and name)."""
    cell = asset.diameter() * float(cell_fraction)
    return ObjectAsset(name=asset.name, mesh=resample_for_eval(asset.mesh, cell),
                       symmetries_discrete=list(asset.symmetries_discrete),
                       symmetries_continuous=list(asset.symmetries_continuous), source=asset.source,
                       unit_scale=asset.unit_scale)


def write_bop_models_eval(assets: dict[int, ObjectAsset], models_eval_dir: str | Path,
                          cell_fraction: float = EVAL_CELL_FRACTION) -> dict[int, Path]:
    """``models_eval/``: every model resampled by :func:`resample_for_eval` (cell =
    ``cell_fraction`` x the model's diameter), with its own ``models_info.json`` computed from
    the resampled vertices (as the toolkit's ``calc_model_info`` would) and the symmetries of
    the full model. Same file format as :func:`write_bop_models`."""
    return write_bop_models({i: eval_asset(a, cell_fraction) for i, a in assets.items()}, models_eval_dir)
