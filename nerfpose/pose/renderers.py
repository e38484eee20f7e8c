"""The pose stage's renderers: one contract for the object mesh and the object's NeRF.

Every renderer is called as ``renderer(K, T_cam_obj, w, h)`` and, batched, as
``renderer.render_batch(K (3, 3) or (B, 3, 3), T_cam_obj (B, 4, 4), w, h)``; both return
``{"rgb": (..., h, w, 3) float32 premultiplied over black, "alpha": (..., h, w) float32,
"depth": (..., h, w) float32 planar metres, 0 off the object}``. K uses our pixel convention
(pixel (i, j) has its centre at (i + 0.5, j + 0.5)); poses are OpenCV, metres.

* :class:`MeshRenderer` draws the mesh as MegaPose draws an object without texture (uniform
  albedo, Lambert + ambient, a light at the camera), by ray casting on the CPU with Intel
  Embree (``embreex``, through trimesh). One ray per pixel through its centre, so silhouette
  and depth are exact at those points (the captures' geometry masks use the same rays).
  There is no CUDA path yet: at the CPU crop sizes (64 x 48 x 104 views) Embree is fast
  enough (``benchmarks/pose_render.py``); a rasteriser on the GPU would be the next step.
* The NeRF renderer is :class:`nerfpose.nerf.renderer.NerfRenderer` (it has ``render_batch``).
* :func:`load_renderers` builds ``{object id: renderer}`` from a dataset index.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import trimesh
import trimesh.ray

from ..assets.meshio import load_bop_model
from ..data.index import DatasetError, DatasetIndex
from ..nerf.renderer import batch_camera_rays, batch_cameras
from ..spec.shaders import display_albedo
from .errors import PoseInputError

#: MegaPose-style textureless objects are uniform grey.
DEFAULT_ALBEDO = (0.7, 0.7, 0.7)
KINDS = ("mesh", "nerf")


def _intersector(mesh: trimesh.Trimesh):
    """Embree when embreex is importable (trimesh's ray_pyembree), else trimesh's pure-Python
    intersector (correct, ~100x slower)."""
    if trimesh.ray.has_embree:
        from trimesh.ray.ray_pyembree import RayMeshIntersector

        return RayMeshIntersector(mesh)
    from trimesh.ray.ray_triangle import RayMeshIntersector

    return RayMeshIntersector(mesh)


class MeshRenderer:
    """The object mesh (metres, object frame) ray cast through pixel centres.

    albedo: None -> uniform grey (DEFAULT_ALBEDO, MegaPose's textureless look), or an
    (r, g, b) in [0, 1]. Shading is ``albedo * (ambient + (1 - ambient) * cos)``, with cos the
    angle between the hit triangle's normal (flipped to face the camera, so open or
    inconsistently wound meshes shade the same) and the direction back to the camera: a
    point light at the camera centre. Alpha is 0 or 1 (one ray per pixel).
    """

    def __init__(self, mesh_m: trimesh.Trimesh, albedo: tuple[float, float, float] | None = None, ambient: float = 0.3):
        if not isinstance(mesh_m, trimesh.Trimesh) or len(mesh_m.faces) == 0:
            raise ValueError(f"MeshRenderer needs a trimesh.Trimesh with faces, got {type(mesh_m).__name__}")
        albedo = np.asarray(DEFAULT_ALBEDO if albedo is None else albedo, dtype=np.float64)
        if albedo.shape != (3,) or not np.all((albedo >= 0) & (albedo <= 1)):
            raise ValueError(f"albedo must be (r, g, b) in [0, 1], got {albedo.tolist()}")
        if not 0.0 <= ambient <= 1.0:
            raise ValueError(f"ambient must be in [0, 1], got {ambient}")
        self.mesh, self.albedo, self.ambient = mesh_m, albedo, float(ambient)
        self.intersector = _intersector(mesh_m)
        # the triangles' planes, float64: the hit distance is computed from them, not taken
        # from Embree's float32 arithmetic
        self._plane_point = np.asarray(mesh_m.triangles[:, 0, :], dtype=np.float64)
        self._plane_normal = np.asarray(mesh_m.face_normals, dtype=np.float64)
        self.last_stats: dict[str, float] = {}

    @property
    def backend(self) -> str:
        return "embree" if trimesh.ray.has_embree else "trimesh"

    def __call__(self, K: np.ndarray, T_cam_obj: np.ndarray, width: int, height: int) -> dict[str, np.ndarray]:
        T = np.asarray(T_cam_obj, dtype=np.float64)
        return {k: v[0] for k, v in self.render_batch(K, T[None], width, height).items()}

    def render_batch(self, K: np.ndarray, T_cam_obj: np.ndarray, width: int, height: int) -> dict[str, np.ndarray]:
        """All B views' rays in one intersector call; see the module docstring for the keys."""
        K, T_obj_cam = batch_cameras(K, T_cam_obj)
        B, n = len(K), width * height
        o, d, z_per_t = batch_camera_rays(K, T_obj_cam, width, height)
        tri = self.intersector.intersects_first(o, d)
        hit = np.nonzero(tri >= 0)[0]
        tri = tri[hit]
        normal = self._plane_normal[tri]
        cos = np.einsum("ij,ij->i", normal, d[hit])  # n . d, negative when n faces the camera
        # ray-plane distance of the hit triangle; cos is not 0 for a hit (Embree misses
        # triangles seen exactly edge-on)
        t = np.einsum("ij,ij->i", self._plane_point[tri] - o[hit], normal) / np.where(cos == 0.0, 1.0, cos)
        shade = self.ambient + (1.0 - self.ambient) * np.abs(cos)
        rgb = np.zeros((B * n, 3), dtype=np.float32)
        alpha = np.zeros(B * n, dtype=np.float32)
        depth = np.zeros(B * n, dtype=np.float32)
        rgb[hit] = shade[:, None] * self.albedo
        alpha[hit] = 1.0
        depth[hit] = t * z_per_t[hit]
        self.last_stats = {"rays": B * n, "hits": len(hit)}
        return {"rgb": rgb.reshape(B, height, width, 3), "alpha": alpha.reshape(B, height, width),
                "depth": depth.reshape(B, height, width)}


# -- registry ----------------------------------------------------------------------------------


def _object_ids(index: DatasetIndex, obj_ids) -> list[int]:
    if obj_ids is None:
        return sorted(index.objects)
    ids = [int(i) for i in obj_ids]
    for i in ids:
        if i not in index.objects:
            raise PoseInputError(f"object {i}: not in {index.index_path} (objects: {sorted(index.objects)})")
    return ids


def _checked_model(index: DatasetIndex, obj_id: int) -> Path:
    rel = index.object(obj_id).get("model") or f"models/obj_{obj_id:06d}.ply"
    try:
        return index.verify(rel)
    except DatasetError as exc:
        raise PoseInputError(f"object {obj_id}: model {rel}: {exc}") from None


def _mesh_renderer(obj_id: int, path: Path, material: dict | None) -> MeshRenderer:
    try:
        return MeshRenderer(load_bop_model(path), albedo=display_albedo(material))
    except ValueError as exc:
        raise PoseInputError(f"object {obj_id}: {exc}") from None


def _checked_checkpoint(index: DatasetIndex, obj_id: int, nerf_root: Path) -> dict:
    """The checkpoint payload of an object, after checking it is that object's, trained on
    the capture the index lists."""
    from ..nerf.capture_id import CAPTURE_ID_FILES
    from ..nerf.checkpoint import load_checkpoint

    path = nerf_root / f"obj_{obj_id:06d}" / "checkpoint.pt"
    if not path.is_file():
        raise PoseInputError(f"{path}: no NeRF checkpoint for object {obj_id} "
                             f"(expected one from: nerfpose nerf train --dataset {index.root} --object {obj_id})")
    try:
        payload = load_checkpoint(path)
    except Exception as exc:  # torch.load raises unpickling, zip and format errors alike
        raise PoseInputError(f"{path}: not a readable NeRF checkpoint for object {obj_id} ({exc})") from None
    meta = payload.get("meta") or {}
    if meta.get("object_id") != obj_id:
        raise PoseInputError(f"{path}: checkpoint is of object {meta.get('object_id')}, expected object {obj_id}")
    try:
        cap = index.capture_folder(obj_id)
    except DatasetError as exc:
        raise PoseInputError(f"object {obj_id}: {exc}") from None
    recorded = meta.get("capture_sha256")
    if not isinstance(recorded, dict):
        raise PoseInputError(f"{path}: checkpoint records no capture hashes (meta.capture_sha256); expected a "
                             f"checkpoint trained on {index.root / cap} by this version (retrain it)")
    for name in CAPTURE_ID_FILES:
        entry = index.files.get(f"{cap}/{name}")
        if entry is None or recorded.get(name) != entry.sha256:
            raise PoseInputError(f"{path}: trained on another capture of object {obj_id} ({name} sha256 "
                                 f"{str(recorded.get(name))[:12]}…, {index.index_path} lists "
                                 f"{entry.sha256[:12] if entry else 'none'}…)")
    return payload


def load_meshes(dataset_root: str | Path, obj_ids=None) -> dict[int, trimesh.Trimesh]:
    """``{object id: mesh}`` (metres, object frame) of a dataset's objects, each checked against
    the index as ``load_renderers`` checks it; a problem is a one-line PoseInputError."""
    try:
        index = DatasetIndex.load(dataset_root)
    except DatasetError as exc:
        raise PoseInputError(str(exc)) from None
    paths = {i: _checked_model(index, i) for i in _object_ids(index, obj_ids)}
    out = {}
    for i, p in paths.items():
        try:
            out[i] = load_bop_model(p)
        except ValueError as exc:
            raise PoseInputError(f"object {i}: {exc}") from None
    return out


def load_renderers(dataset_root: str | Path, kind: str, obj_ids=None, nerf_root: str | Path | None = None,
                   device: str = "auto") -> dict[int, object]:
    """``{object id: renderer}`` for the objects of a dataset (all of them when obj_ids is None).

    kind "mesh": MeshRenderer of models/obj_<id:06d>.ply (mm -> m), checked against the index,
    drawn with the object's base colour when its material is opaque (``spec.shaders.display_albedo``:
    the diffuse family), else MegaPose's uniform grey (glass, metal).
    kind "nerf": NerfRenderer of ``(nerf_root or dataset_root/nerf)/obj_<id:06d>/checkpoint.pt``
    on ``device``, whose recorded capture hashes must match the capture the index lists now.
    Every problem (unknown kind or object, missing or mismatched file) is a one-line
    PoseInputError, raised before any model is built.
    """
    if kind not in KINDS:
        raise PoseInputError(f"renderer kind {kind!r}: expected one of {KINDS}")
    try:
        index = DatasetIndex.load(dataset_root)
    except DatasetError as exc:
        raise PoseInputError(str(exc)) from None
    ids = _object_ids(index, obj_ids)
    # check every object's files first, then build: a bad one fails before the slow part
    if kind == "mesh":
        paths = {i: _checked_model(index, i) for i in ids}
        return {i: _mesh_renderer(i, p, index.object(i).get("material")) for i, p in paths.items()}
    from ..nerf.checkpoint import model_from_checkpoint
    from ..nerf.renderer import NerfRenderer

    nerf_root = Path(nerf_root) if nerf_root is not None else index.root / "nerf"
    payloads = {i: _checked_checkpoint(index, i, nerf_root) for i in ids}
    return {i: NerfRenderer(model_from_checkpoint(p, device).eval()) for i, p in payloads.items()}
