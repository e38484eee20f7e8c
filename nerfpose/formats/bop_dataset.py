"""Dataset-level BOP files derived from finished scene folders (pure numpy + Pillow).

What the BOP toolkit's own scripts would add to a dataset after its scenes are written, with
the same fields and rules, so its evaluation and detector-training tools find them:

* ``<split>/<scene>/scene_gt_coco.json`` as ``scripts/calc_gt_coco.py`` writes it (amodal boxes,
  the default): ``images`` (``id`` = im_id, ``file_name`` relative to the scene folder,
  ``width``, ``height``, ``license``, ``date_captured``, ``coco_url``, ``flickr_url``) and
  ``annotations`` (``id`` counting from 1 per scene, ``image_id``, ``category_id`` = obj_id,
  ``iscrowd`` 0, ``area`` = pixels of ``mask_visib``, ``bbox`` [x, y, w, h] of the in-image full
  silhouette ``mask`` with COCO's ``w = x_max - x_min + 1`` (BOP's ``scene_gt_info`` boxes use
  ``x_max - x_min``), ``segmentation`` = uncompressed RLE of ``mask_visib`` (``counts`` a list,
  column-major, starting with the run of zeros; ``size`` [h, w]), ``width``, ``height``,
  ``ignore`` = visib_fract < 0.1). Instances with an empty ``mask_visib`` or ``mask`` get no
  annotation and use no id, as in the script. Test splits list the images of their BOP19
  targets (the script's default ``targets_filename``), other splits every image
  (``--use_all_gt``). The dates are left empty so that the same scenes give the same bytes.
* ``test_targets_bop19.json`` (``scripts/enumerate_test_targets.py``: per image, per object with
  at least one instance of visib_fract >= 0.1, ``{im_id, inst_count, obj_id, scene_id}``) and
  ``test_targets_bop24.json`` (the detection task's targets: ``{im_id, scene_id}`` per image),
  for every split whose name starts with ``test`` (``test`` -> ``test_targets_bop19.json``,
  ``test_x`` -> ``test_targets_bop19_x.json``, given to the toolkit's ``--targets_filename``).

Files are written in the toolkit's ``inout.save_json`` layout (one top-level key or list item
per line, keys sorted) and replaced only when their bytes change.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image

from .bop_read import load_json

#: GT instances less visible than this are not BOP19 targets and are COCO ``ignore`` (toolkit).
MIN_VISIB_FRACT = 0.1
COCO_NAME = "scene_gt_coco.json"


# --------------------------------------------------------------------------------------
# COCO pieces
# --------------------------------------------------------------------------------------


def coco_bbox(mask: np.ndarray) -> list[int]:
    """COCO ``[x, y, w, h]`` of a non-empty mask, ``w = x_max - x_min + 1`` (pycoco_utils)."""
    ys, xs = np.nonzero(mask)
    if len(xs) == 0:
        raise ValueError("coco_bbox: empty mask")
    return [int(xs.min()), int(ys.min()), int(xs.max() - xs.min() + 1), int(ys.max() - ys.min() + 1)]


def mask_to_rle(mask: np.ndarray) -> dict[str, list[int]]:
    """COCO's uncompressed RLE of a boolean (h, w) mask.

    Runs over the pixels in column-major (Fortran) order, alternating background and
    foreground and starting with background (a leading 0 when the first pixel is set);
    ``size`` is [h, w]. pycocotools' ``frPyObjects`` + ``decode`` read it back.
    """
    m = np.asarray(mask, dtype=bool)
    flat = m.reshape(-1, order="F")
    if flat.size == 0:
        return {"counts": [], "size": [int(m.shape[0]), int(m.shape[1])]}
    change = np.flatnonzero(flat[1:] != flat[:-1]) + 1
    edges = np.concatenate([[0], change, [flat.size]])
    counts = np.diff(edges).tolist()
    if flat[0]:
        counts = [0] + counts
    return {"counts": [int(c) for c in counts], "size": [int(m.shape[0]), int(m.shape[1])]}


def _read_mask(path: Path) -> np.ndarray:
    if not path.is_file():
        raise FileNotFoundError(f"{path}: mask file not found")
    with Image.open(path) as im:
        return np.asarray(im) > 0  # the toolkit: load_depth(path).astype(bool)


def _rgb_file(scene_folder: Path, im_id: int) -> str:
    for ext in (".jpg", ".png", ".jpeg"):
        if (scene_folder / "rgb" / f"{im_id:06d}{ext}").is_file():
            return f"rgb/{im_id:06d}{ext}"
    raise FileNotFoundError(f"{scene_folder / 'rgb' / f'{im_id:06d}'}.jpg or .png: colour image not found")


def scene_gt_coco(scene_folder: str | Path, obj_ids: list[int], dataset_name: str, split: str,
                  im_ids: list[int] | None = None, version: str = "") -> dict[str, Any]:
    """The ``scene_gt_coco.json`` document of one scene folder (see the module docstring).

    ``obj_ids``: every object of the dataset (COCO ``categories``); ``im_ids``: the images to
    list (default all of ``scene_gt.json``).
    """
    folder = Path(scene_folder)
    gt = {int(k): v for k, v in load_json(str(folder / "scene_gt.json")).items()}
    info = {int(k): v for k, v in load_json(str(folder / "scene_gt_info.json")).items()}
    keep = set(gt) if im_ids is None else set(im_ids)
    doc: dict[str, Any] = {
        "info": {"description": f"{dataset_name}_{split}", "url": "", "version": version, "year": "",
                 "contributor": "nerfpose", "date_created": ""},
        "licenses": [],
        "categories": [{"id": int(i), "name": str(int(i)), "supercategory": dataset_name} for i in obj_ids],
        "images": [],
        "annotations": [],
    }
    ann_id = 1
    for im_id in sorted(gt):
        if im_id not in keep:
            continue
        rgb = _rgb_file(folder, im_id)
        with Image.open(folder / rgb) as im:
            width, height = im.size
        doc["images"].append({"id": im_id, "file_name": rgb, "width": width, "height": height, "date_captured": "",
                              "license": 1, "coco_url": "", "flickr_url": ""})
        for k, inst in enumerate(gt[im_id]):
            visib = _read_mask(folder / "mask_visib" / f"{im_id:06d}_{k:06d}.png")
            if visib.sum() < 1:
                continue
            full = _read_mask(folder / "mask" / f"{im_id:06d}_{k:06d}.png")
            if full.sum() < 1:
                continue
            doc["annotations"].append({
                "id": ann_id, "image_id": im_id, "category_id": int(inst["obj_id"]), "iscrowd": 0,
                "area": int(visib.sum()), "bbox": coco_bbox(full), "segmentation": mask_to_rle(visib),
                "width": int(visib.shape[1]), "height": int(visib.shape[0]),
                "ignore": bool(info[im_id][k]["visib_fract"] < MIN_VISIB_FRACT),
            })
            ann_id += 1
    return doc


# --------------------------------------------------------------------------------------
# Test targets
# --------------------------------------------------------------------------------------


def _scene_id(folder: Path) -> int:
    return int(folder.name)


def targets_bop19(scene_folders: list[Path], min_visib_fract: float = MIN_VISIB_FRACT) -> list[dict]:
    """Localisation targets: per image, per object with instances at least ``min_visib_fract``
    visible, their count; objects in the order of their first such instance in scene_gt."""
    out = []
    for folder in sorted(scene_folders, key=_scene_id):
        gt = {int(k): v for k, v in load_json(str(folder / "scene_gt.json")).items()}
        info = {int(k): v for k, v in load_json(str(folder / "scene_gt_info.json")).items()}
        for im_id in sorted(gt):
            counts: dict[int, int] = {}
            for k, inst in enumerate(gt[im_id]):
                if info[im_id][k]["visib_fract"] >= min_visib_fract:
                    counts[int(inst["obj_id"])] = counts.get(int(inst["obj_id"]), 0) + 1
            out += [{"im_id": im_id, "inst_count": n, "obj_id": o, "scene_id": _scene_id(folder)} for o, n in counts.items()]
    return out


def targets_bop24(scene_folders: list[Path]) -> list[dict]:
    """Detection targets: every image of the split, ``{im_id, scene_id}``."""
    out = []
    for folder in sorted(scene_folders, key=_scene_id):
        gt = load_json(str(folder / "scene_gt.json"))
        out += [{"im_id": im_id, "scene_id": _scene_id(folder)} for im_id in sorted(int(k) for k in gt)]
    return out


def targets_file_names(split: str) -> tuple[str, str]:
    """(bop19, bop24) target file names of a test split: ``test`` -> the toolkit's defaults."""
    suffix = split[len("test"):]
    return f"test_targets_bop19{suffix}.json", f"test_targets_bop24{suffix}.json"


def is_test_split(split: str) -> bool:
    return split == "test" or split.startswith("test_")


# --------------------------------------------------------------------------------------
# Writing
# --------------------------------------------------------------------------------------


def toolkit_json_text(content: Any) -> str:
    """The layout of the toolkit's ``inout.save_json``: a dict one sorted key per line, a list
    one item per line, values compact with sorted keys."""
    if isinstance(content, dict):
        items = sorted(content.items(), key=lambda kv: kv[0])
        lines = [f'  "{k}": {json.dumps(v, sort_keys=True)}' for k, v in items]
        return "{\n" + ",\n".join(lines) + ("\n" if lines else "") + "}"
    if isinstance(content, list):
        lines = [f"  {json.dumps(e, sort_keys=True)}" for e in content]
        return "[\n" + ",\n".join(lines) + ("\n" if lines else "") + "]"
    return json.dumps(content, sort_keys=True)


def write_if_changed(path: Path, text: str) -> Path:
    """Write ``text`` atomically unless the file already holds exactly it."""
    data = text.encode("utf-8")
    if path.is_file() and path.read_bytes() == data:
        return path
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(data)
    os.replace(tmp, path)
    return path


def write_scene_files(out_root: str | Path, scene_folders: list[str], obj_ids: list[int], dataset_name: str,
                      version: str = "") -> list[Path]:
    """``scene_gt_coco.json`` in every scene folder and the target files of every test split.

    ``scene_folders``: ``<split>/<scene:06d>`` paths relative to ``out_root`` (complete scenes
    only). Returns the dataset-root files written (the target lists).
    """
    root = Path(out_root)
    by_split: dict[str, list[Path]] = {}
    for rel in scene_folders:
        split = Path(rel).parts[0]
        by_split.setdefault(split, []).append(root / rel)
    root_files = []
    for split, folders in sorted(by_split.items()):
        targets = targets_bop19(folders) if is_test_split(split) else None
        for folder in folders:
            im_ids = None
            if targets is not None:
                im_ids = sorted({t["im_id"] for t in targets if t["scene_id"] == _scene_id(folder)})
            doc = scene_gt_coco(folder, obj_ids, dataset_name, split, im_ids, version)
            write_if_changed(folder / COCO_NAME, toolkit_json_text(doc))
        if targets is not None:
            name19, name24 = targets_file_names(split)
            root_files.append(write_if_changed(root / name19, toolkit_json_text(targets)))
            root_files.append(write_if_changed(root / name24, toolkit_json_text(targets_bop24(folders))))
    for stale in sorted(root.glob("test_targets_bop*.json")):  # a test split the manifest no longer has
        if stale not in root_files:
            stale.unlink()
    return root_files


def split_summary(out_root: str | Path, scene_folders: list[str]) -> dict[str, dict[str, Any]]:
    """Per split: scene count, image count and the colour file extensions found."""
    root = Path(out_root)
    out: dict[str, dict[str, Any]] = {}
    for rel in sorted(scene_folders):
        split = Path(rel).parts[0]
        s = out.setdefault(split, {"scenes": 0, "images": 0, "rgb": set()})
        s["scenes"] += 1
        s["images"] += len(load_json(str(root / rel / "scene_camera.json")))
        s["rgb"].update(p.suffix for p in (root / rel / "rgb").iterdir())
    return {k: {**v, "rgb": sorted(v["rgb"])} for k, v in out.items()}


def dataset_info_markdown(name: str, versions: dict[str, str | None], objects: list[tuple[int, str]],
                          splits: dict[str, dict[str, Any]], captures: list[str], eval_cell_fraction: float,
                          depth_scale: float) -> str:
    """``dataset_info.md``: what a user of the BOP toolkit (or of the captures) must know.

    Only facts that follow from the build's inputs go in (no dates, no host names), so the same
    manifest gives the same file.
    """
    lines = [f"# {name}", "",
             f"Synthetic dataset made by nerfpose {versions.get('nerfpose') or '?'} "
             f"with Blender {versions.get('blender') or '?'} (Cycles), from the manifest recorded in `dataset.json`.", "",
             "## Objects", "", "| obj_id | name |", "| --- | --- |"]
    lines += [f"| {i} | {n} |" for i, n in objects]
    lines += ["", "## Splits", "", "| split | scenes | images | rgb |", "| --- | --- | --- | --- |"]
    lines += [f"| {k} | {v['scenes']} | {v['images']} | {', '.join(v['rgb'])} |" for k, v in sorted(splits.items())]
    tests = [k for k in sorted(splits) if is_test_split(k)]
    lines += ["", "Colour images are JPEG (quality 95, 4:4:4) in `*_pbr` splits and PNG in test/val splits, "
              "unless the manifest's `scenes.rgb_format` says otherwise."]
    if tests:
        lines += ["Test targets: " + ", ".join(f"`{targets_file_names(t)[0]}` and `{targets_file_names(t)[1]}` ({t})" for t in tests)
                  + f"; BOP19 targets are the instances with visib_fract >= {MIN_VISIB_FRACT}."]
    lines += ["", "## Units and conventions", "",
              "- Lengths in millimetres in every BOP file: models, `cam_t_m2c`, `cam_t_w2c`, `models_info.json`.",
              f"- Depth images: uint16 PNG, value x the image's `depth_scale` in `scene_camera.json` = millimetres, "
              f"planar z (distance along the optical axis); 0 = no surface. The scale is {depth_scale} unless a surface "
              f"of the image lies beyond 65535 x {depth_scale} mm; that image has a coarser one (x 2, 5, 10, ...).",
              "- Poses: `cam_R_m2c` row-major, model -> camera; camera frame OpenCV (x right, y down, z forward); "
              "world frame Z up.",
              "- `cam_K`: pixel centres at integer coordinates (BOP's convention).",
              "- `mask/`: the full silhouette of each instance from geometry (what is behind glass keeps its pixels); "
              "`mask_visib/`: the front-most surface of each pixel.",
              "- `scene_gt_info.json` as the toolkit's `calc_gt_info.py` (silhouettes on a 3x canvas for the truncated part); "
              "`scene_gt_coco.json` as its `calc_gt_coco.py` (amodal boxes, uncompressed RLE of `mask_visib`).",
              f"- `models/`: the meshes as rendered; `models_eval/`: the same surfaces resampled to about one vertex per "
              f"grid cell of {eval_cell_fraction:g} x the object's diameter (vertex spacing 0.4-1 cell), "
              "with their own `models_info.json`.",
              "- `nerfpose_scene.json` and `overlay.png` in each scene folder are nerfpose's extras (drop record, picture)."]
    if captures:
        lines += ["", "## NeRF captures", "",
                  f"{len(captures)} object captures under `captures/` (`transforms.json` for nerfstudio and instant-ngp, "
                  "`transforms_<split>.json` in the Blender synthetic convention). Poses are camera-to-world in the "
                  "object's frame, metres, OpenGL camera axes. Depth per view: `depth/<i>.exr` (float32 metres, exact) and "
                  "`depth/<i>.png` (uint16 millimetres: 1 mm steps, 0 = no depth, at most 65.535 m)."]
    return "\n".join(lines) + "\n"
