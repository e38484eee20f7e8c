"""BOP datasets: the writer of our physics-dropped scenes, and the reader everyone imports.

Pure numpy + Pillow (no bpy). The layout is BOP's (DESIGN §4)::

    <root>/camera.json                       fx, fy, cx, cy, width, height, depth_scale
    <root>/models/obj_<id:06d>.ply, models_info.json      (written by assets.write_bop_models)
    <root>/<split>/<scene:06d>/rgb/<im:06d>.jpg|.png     JPEG in *_pbr splits, PNG otherwise (rgb_format_for_split)
                              depth/<im:06d>.png          uint16, value x the image's depth_scale = mm (planar z)
                              mask/<im:06d>_<gt:06d>.png  full silhouette (occluded parts included)
                              mask_visib/<im:06d>_<gt:06d>.png   front-most-surface partition
                              scene_gt.json, scene_camera.json, scene_gt_info.json

Conventions at this boundary: in memory metres, OpenCV camera frames, ``T_a_b`` 4x4 float64,
and our pixel convention (pixel centre at i + 0.5, so a centred ``cx = w / 2``); in the files
millimetres, ``cam_R_*`` row-major, and BOP's pixel convention (centre at integer i), so
``cam_K`` = ``to_integer_centre_K(K)``. Nothing else converts units or pixel conventions.

``scene_gt_info.json`` follows the BOP toolkit's ``calc_gt_info``: ``px_count_all`` and
``bbox_obj`` count the whole silhouette, truncated part included (the silhouette is given
on a canvas larger than the image, as the toolkit renders a 3x canvas), ``px_count_valid``
counts the in-image silhouette pixels with a depth value, and a bounding box is
``[x, y, w, h]`` with ``w = x_max - x_min`` (``-1`` everywhere when nothing is visible).

Reading: the functions of :mod:`nerfpose.formats.bop_read` (poses, cameras, models info) are
re-exported here, plus image readers (depth in metres, masks, RGB) and pose helpers, so
``from nerfpose.formats import bop`` is the one import for both directions.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image

from ..geometry import from_integer_centre_K, invert_pose, make_pose, to_integer_centre_K
from .bop_read import (  # re-exported: the reader of this module
    BOPFormatError,
    CameraInfo,
    GTPose,
    ImageCamera,
    Scene,
    list_scene_ids,
    load_json,
    model_path,
    read_camera,
    read_model_points,
    read_models_info,
    read_scene,
    read_split,
)

__all__ = [
    "BOPFormatError", "CameraInfo", "DEPTH_SCALE", "GTPose", "RGB_FORMATS", "rgb_format_for_split", "ImageCamera", "Scene", "ViewGroundTruth",
    "bbox_of", "camera_json", "depth_to_png_values", "gt_info_entry", "image_ids", "list_scene_ids",
    "load_json", "model_path", "pixel_centre_K", "read_camera", "read_depth", "read_mask", "read_model_points",
    "read_models_info", "read_rgb", "rgb_path", "read_scene", "read_scene_ground_truth", "read_split", "scene_camera_entry", "scene_dir",
    "scene_gt_entry", "T_world_cam_of", "write_camera_json", "write_depth_png", "write_json", "write_mask",
    "write_scene",
]

#: Colour image formats of scene splits, and their file extensions.
RGB_FORMATS = ("jpg", "png")


def rgb_format_for_split(split: str, requested: str | None = None) -> str:
    """The colour format of a scene split: ``requested`` if given, else by the split's name.

    BOP's physically-based training renders (``train_pbr``, any ``*_pbr``) are JPEG, and the
    toolkit's ``dataset_params`` looks for ``rgb/*.jpg`` there; its real ``test``/``val``
    images are PNG, so every other split (``test``, ``test_*``, ``val``) defaults to PNG.
    """
    if requested is not None:
        if requested not in RGB_FORMATS:
            raise ValueError(f"scenes.rgb_format: expected one of {', '.join(RGB_FORMATS)}, got {requested!r}")
        return requested
    return "jpg" if split.endswith("_pbr") else "png"


#: Depth PNG value x DEPTH_SCALE = millimetres, as in BOP's synthetic (PBR) sets: 0.1 mm steps
#: up to 6.5535 m. An image with a surface deeper than that gets a coarser scale of its own
#: (``depth_scale_for``), recorded in its ``scene_camera.json`` entry as BOP allows.
DEPTH_SCALE = 0.1
_UINT16_MAX = int(np.iinfo(np.uint16).max)
M_TO_MM = 1000.0
_R_DECIMALS = 12  # rotation entries (unitless); stable text, far below any pose error
_T_DECIMALS = 6  # translations in mm: nanometres


# --------------------------------------------------------------------------------------
# Small pieces (each used by the writer and tested on its own)
# --------------------------------------------------------------------------------------


def _clean(values, decimals: int) -> list[float]:
    """Rounded plain floats without -0.0, so equal poses give equal text."""
    return [float(round(float(v), decimals)) + 0.0 for v in np.asarray(values, dtype=np.float64).reshape(-1)]


def scene_dir(root: str | Path, scene_id: int, split: str = "train_pbr") -> Path:
    return Path(root) / split / f"{scene_id:06d}"


def camera_json(K: np.ndarray, width: int, height: int, depth_scale: float = DEPTH_SCALE) -> dict:
    """The dataset-root ``camera.json`` from our K (centre at i + 0.5), in BOP's convention."""
    Kb = to_integer_centre_K(K)
    return {"cx": float(Kb[0, 2]), "cy": float(Kb[1, 2]), "depth_scale": float(depth_scale),
            "fx": float(Kb[0, 0]), "fy": float(Kb[1, 1]), "height": int(height), "width": int(width)}


def scene_camera_entry(K: np.ndarray, T_world_cam: np.ndarray, depth_scale: float = DEPTH_SCALE) -> dict:
    """One image's ``scene_camera.json`` entry: ``cam_K`` (BOP pixel convention), depth scale and
    the world-to-camera pose (``cam_t_w2c`` in mm) of an OpenCV camera-to-world pose in metres."""
    T_cam_world = invert_pose(T_world_cam)
    return {"cam_K": _clean(to_integer_centre_K(K), 12),
            "cam_R_w2c": _clean(T_cam_world[:3, :3], _R_DECIMALS),
            "cam_t_w2c": _clean(T_cam_world[:3, 3] * M_TO_MM, _T_DECIMALS),
            "depth_scale": float(depth_scale)}


def scene_gt_entry(obj_id: int, T_cam_obj: np.ndarray) -> dict:
    """One ``scene_gt.json`` entry: ``cam_R_m2c`` row-major, ``cam_t_m2c`` in mm, ``obj_id``."""
    T = np.asarray(T_cam_obj, dtype=np.float64)
    return {"cam_R_m2c": _clean(T[:3, :3], _R_DECIMALS), "cam_t_m2c": _clean(T[:3, 3] * M_TO_MM, _T_DECIMALS),
            "obj_id": int(obj_id)}


def bbox_of(mask: np.ndarray, offset: tuple[int, int] = (0, 0)) -> list[int]:
    """``[x, y, w, h]`` of a mask as the BOP toolkit computes it (``w = x_max - x_min``);
    ``offset`` = (x, y) of the image origin inside the mask's canvas; ``[-1] * 4`` if empty."""
    ys, xs = np.nonzero(mask)
    if len(xs) == 0:
        return [-1, -1, -1, -1]
    x0, y0 = int(xs.min()) - offset[0], int(ys.min()) - offset[1]
    return [x0, y0, int(xs.max()) - int(xs.min()), int(ys.max()) - int(ys.min())]


def gt_info_entry(silhouette: np.ndarray, offset: tuple[int, int], mask_visib: np.ndarray, depth_png: np.ndarray) -> dict:
    """One ``scene_gt_info.json`` entry (BOP toolkit semantics, see the module docstring).

    ``silhouette`` is the object's full silhouette on a canvas in which the (h, w) image
    starts at ``offset`` = (x, y); ``mask_visib`` (h, w) its visible part; ``depth_png`` the
    image's depth values (0 = no depth).
    """
    h, w = mask_visib.shape
    in_image = silhouette[offset[1]:offset[1] + h, offset[0]:offset[0] + w]
    px_all = int(silhouette.sum())
    px_visib = int(mask_visib.sum())
    return {
        "bbox_obj": bbox_of(silhouette, offset) if px_visib > 0 else [-1, -1, -1, -1],
        "bbox_visib": bbox_of(mask_visib),
        "px_count_all": px_all,
        "px_count_valid": int((in_image & (depth_png > 0)).sum()),
        "px_count_visib": px_visib,
        "visib_fract": float(px_visib / px_all) if px_all > 0 else 0.0,
    }


def depth_scale_for(depth_m: np.ndarray, finest: float = DEPTH_SCALE) -> float:
    """The depth scale (mm per PNG value) for one image: ``finest`` when its deepest surface fits
    in uint16, else the first of finest x 2, 5, 10, 20, 50, ... that holds it.

    Without this a camera beyond 6.5535 m (a large object framed by ``box_px``, a far
    ``radius_m``) would write depth images of zeros without a word. ``depth_m`` in metres;
    0, inf and nan are "no surface" and do not count.
    """
    d = np.asarray(depth_m, dtype=np.float64)
    with np.errstate(invalid="ignore"):
        d = d[np.isfinite(d) & (d > 0)]
    if d.size == 0:
        return float(finest)
    deepest_mm = float(d.max()) * M_TO_MM
    decade = float(finest)
    while True:
        for step in (1.0, 2.0, 5.0):
            scale = decade * step
            if np.rint(deepest_mm / scale) <= _UINT16_MAX:
                return float(f"{scale:.12g}")  # 0.1 x 2 = 0.2, not 0.20000000000000001 in the JSON
        decade *= 10.0


def depth_to_png_values(depth_m: np.ndarray, depth_scale: float = DEPTH_SCALE) -> np.ndarray:
    """uint16 depth values (value x depth_scale = mm); no surface (0, inf, nan) or too deep -> 0."""
    d = np.asarray(depth_m, dtype=np.float64)
    with np.errstate(invalid="ignore", over="ignore"):
        v = np.rint(d * M_TO_MM / depth_scale)
        ok = np.isfinite(v) & (v > 0) & (v <= _UINT16_MAX)
    return np.where(ok, v, 0).astype(np.uint16)


def write_depth_png(path: str | Path, depth_m: np.ndarray, depth_scale: float = DEPTH_SCALE) -> np.ndarray:
    """Write planar depth (metres) as a 16-bit PNG; returns the values written."""
    values = depth_to_png_values(depth_m, depth_scale)
    Image.fromarray(values).save(path)  # uint16 arrays become 16-bit greyscale PNGs
    return values


def write_mask(path: str | Path, mask: np.ndarray) -> None:
    """An 8-bit mask PNG, 255 inside (BOP's masks)."""
    Image.fromarray(np.where(mask, 255, 0).astype(np.uint8), mode="L").save(path)


def _json_text(data: dict) -> str:
    """BOP-style JSON: one top-level key per line in numeric order, values compact; no timestamps."""
    keys = sorted(data, key=lambda k: (int(k) if str(k).isdigit() else float("inf"), str(k)))
    lines = [f"  {json.dumps(str(k))}: {json.dumps(data[k], sort_keys=True)}" for k in keys]
    return "{\n" + ",\n".join(lines) + "\n}\n"


def write_json(path: str | Path, data: dict) -> None:
    Path(path).write_text(_json_text(data))


def write_camera_json(root: str | Path, K: np.ndarray, width: int, height: int, depth_scale: float = DEPTH_SCALE) -> Path:
    """``<root>/camera.json`` (the dataset's default camera; every image repeats it in cam_K)."""
    path = Path(root) / "camera.json"
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(camera_json(K, width, height, depth_scale), indent=2, sort_keys=True) + "\n")
    os.replace(tmp, path)
    return path


# --------------------------------------------------------------------------------------
# Scene writer
# --------------------------------------------------------------------------------------


@dataclass
class ViewGroundTruth:
    """Everything the writer needs about one image, in metres and OpenCV frames.

    ``visib_index`` (h, w) holds k + 1 where instance k is the front-most surface and 0
    elsewhere (floor, background). ``silhouettes[k]`` is instance k's full silhouette on a
    canvas in which the image's top-left pixel sits at ``offset`` = (x, y); a canvas larger
    than the image keeps the truncated part for ``px_count_all`` and ``bbox_obj``.
    """

    T_world_cam: np.ndarray
    T_world_obj: list[np.ndarray]
    depth_m: np.ndarray
    visib_index: np.ndarray
    silhouettes: list[np.ndarray]
    offset: tuple[int, int] = (0, 0)


def write_scene(folder: str | Path, K: np.ndarray, obj_ids: list[int], views: list[ViewGroundTruth],
                depth_scale: float = DEPTH_SCALE) -> dict[str, dict]:
    """Write depth/, mask/, mask_visib/ and the three scene JSON files of one scene folder.

    ``rgb/`` is the renderer's (written before). Image ids are the view indices; ground-truth
    index k is instance k of ``obj_ids`` in every image (BOP lists every instance in every
    image, visible or not). ``depth_scale`` is the finest scale; an image whose deepest surface
    does not fit gets a coarser one (``depth_scale_for``) in its ``scene_camera.json`` entry.
    Returns the three JSON documents as written.
    """
    folder = Path(folder)
    for sub in ("depth", "mask", "mask_visib"):
        (folder / sub).mkdir(parents=True, exist_ok=True)
    scene_gt, scene_camera, scene_gt_info = {}, {}, {}
    for im_id, view in enumerate(views):
        if len(view.T_world_obj) != len(obj_ids) or len(view.silhouettes) != len(obj_ids):
            raise ValueError(f"view {im_id}: expected {len(obj_ids)} object poses and silhouettes")
        h, w = view.visib_index.shape
        ox, oy = view.offset
        im_scale = depth_scale_for(view.depth_m, depth_scale)
        depth_png = write_depth_png(folder / "depth" / f"{im_id:06d}.png", view.depth_m, im_scale)
        T_cam_world = invert_pose(view.T_world_cam)
        scene_camera[str(im_id)] = scene_camera_entry(K, view.T_world_cam, im_scale)
        scene_gt[str(im_id)] = [scene_gt_entry(oid, T_cam_world @ T) for oid, T in zip(obj_ids, view.T_world_obj)]
        infos = []
        for k, sil in enumerate(view.silhouettes):
            visib = view.visib_index == k + 1
            write_mask(folder / "mask" / f"{im_id:06d}_{k:06d}.png", sil[oy:oy + h, ox:ox + w])
            write_mask(folder / "mask_visib" / f"{im_id:06d}_{k:06d}.png", visib)
            infos.append(gt_info_entry(sil, view.offset, visib, depth_png))
        scene_gt_info[str(im_id)] = infos
    docs = {"scene_gt.json": scene_gt, "scene_camera.json": scene_camera, "scene_gt_info.json": scene_gt_info}
    for name, doc in docs.items():
        write_json(folder / name, doc)
    return docs


# --------------------------------------------------------------------------------------
# Reader extras (the rest is bop_read, re-exported above)
# --------------------------------------------------------------------------------------


def pixel_centre_K(K_bop: np.ndarray) -> np.ndarray:
    """A ``cam_K`` read from a BOP file, in our pixel convention (centre at i + 0.5)."""
    return from_integer_centre_K(K_bop)


def T_world_cam_of(camera: ImageCamera) -> np.ndarray:
    """OpenCV camera-to-world pose (metres) of an image with ``cam_R_w2c``/``cam_t_w2c``."""
    if camera.R_w2c is None or camera.t_w2c is None:
        raise BOPFormatError("scene_camera.json: this image has no cam_R_w2c / cam_t_w2c")
    return invert_pose(make_pose(camera.R_w2c, camera.t_w2c))


def image_ids(scene: Scene) -> list[int]:
    return sorted(scene.camera)


def _image_file(folder: Path, stem: str, exts: tuple[str, ...]) -> Path:
    for ext in exts:
        if (folder / f"{stem}{ext}").is_file():
            return folder / f"{stem}{ext}"
    raise BOPFormatError(f"{folder / stem}{exts[0]}: file not found")


def read_depth(root: str | Path, split: str, scene_id: int, im_id: int, depth_scale: float | None = None) -> np.ndarray:
    """Depth image in METRES (float64, planar z); 0 where the file has no depth.

    ``depth_scale`` defaults to the image's entry in ``scene_camera.json``.
    """
    sdir = scene_dir(root, scene_id, split)
    if depth_scale is None:
        cams = load_json(str(sdir / "scene_camera.json"))
        depth_scale = float(cams[str(im_id)].get("depth_scale", 1.0))
    path = _image_file(sdir / "depth", f"{im_id:06d}", (".png", ".tif"))
    values = np.asarray(Image.open(path), dtype=np.float64)
    return values * depth_scale / M_TO_MM


def read_mask(root: str | Path, split: str, scene_id: int, im_id: int, gt_id: int, visib: bool = False) -> np.ndarray:
    """Boolean mask of ground-truth ``gt_id`` in image ``im_id`` (``visib``: the visible part)."""
    folder = scene_dir(root, scene_id, split) / ("mask_visib" if visib else "mask")
    return np.asarray(Image.open(_image_file(folder, f"{im_id:06d}_{gt_id:06d}", (".png",))).convert("L")) > 127


def rgb_path(root: str | Path, split: str, scene_id: int, im_id: int) -> Path:
    """The colour image of an image id, whichever of PNG or JPEG the split holds."""
    return _image_file(scene_dir(root, scene_id, split) / "rgb", f"{im_id:06d}", (".png", ".jpg", ".jpeg"))


def read_rgb(root: str | Path, split: str, scene_id: int, im_id: int) -> np.ndarray:
    """(h, w, 3) uint8 colour image (PNG or JPEG)."""
    path = rgb_path(root, split, scene_id, im_id)
    return np.asarray(Image.open(path).convert("RGB"))


def read_scene_ground_truth(root: str | Path, scene_id: int, split: str = "train_pbr") -> dict[str, Any]:
    """A scene with its poses as 4x4 matrices (metres, OpenCV): ``{"scene": Scene, "T_cam_obj":
    {im_id: [4x4, ...]}, "T_world_cam": {im_id: 4x4}, "K": {im_id: K in our convention}}``."""
    scene = read_scene(str(root), split, scene_id)
    return {
        "scene": scene,
        "T_cam_obj": {im: [g.T_cam_obj for g in gts] for im, gts in scene.gt.items()},
        "T_world_cam": {im: T_world_cam_of(c) for im, c in scene.camera.items() if c.R_w2c is not None},
        "K": {im: pixel_centre_K(c.K) for im, c in scene.camera.items()},
    }
