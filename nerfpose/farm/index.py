"""The dataset index (``dataset.json``), per-sample JSONL records, and ``verify``.

Consumers read only the index: it lists every object, every complete shard and every file
with its size and sha256, plus JSONL records (one line per NeRF frame, one per scene image)
holding paths, K and poses so training code never walks folders. Only shards whose markers
match their spec are listed, so partial output never reaches a consumer.
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import asdict
from importlib import metadata
from pathlib import Path

import numpy as np
import yaml

from .. import __version__
from .run import is_complete
from ..geometry import from_integer_centre_K, gl_to_cv
from ..spec.manifest import Manifest
from .jobs import Job
from ..spec.resolve import draw_material, object_name
from .hashing import sha256_file

INDEX_NAME = "dataset.json"
RECORDS_DIR = "records"


def file_entry(out_root: Path, path: Path) -> dict:
    return {"path": path.relative_to(out_root).as_posix(), "size": path.stat().st_size, "sha256": sha256_file(path)}


def _package_version(name: str) -> str | None:
    try:
        return metadata.version(name)
    except metadata.PackageNotFoundError:
        return None


def nerf_frame_records(out_root: Path, job: Job) -> list[dict]:
    """One record per view of a complete capture (OpenCV camera-to-world, our K convention)."""
    folder = job.outputs[0]
    t = json.loads((out_root / folder / "transforms.json").read_text())
    split_of = {f: s for s in ("train", "val", "test") for f in t[f"{s}_filenames"]}
    K = [[t["fl_x"], 0.0, t["cx"]], [0.0, t["fl_y"], t["cy"]], [0.0, 0.0, 1.0]]
    records = []
    for i, fr in enumerate(t["frames"]):
        records.append({
            "object_id": t["nerfpose"]["object_id"], "capture": folder, "index": i, "split": split_of[fr["file_path"]],
            "image": f"{folder}/{fr['file_path']}", "depth": f"{folder}/{fr['nerfpose'].get('depth_exr', fr['depth_file_path'])}", "mask": f"{folder}/{fr['mask_path']}",
            "width": t["w"], "height": t["h"], "K": K,
            "T_world_cam": gl_to_cv(np.array(fr["transform_matrix"])).tolist(),
            "sphere": fr["nerfpose"]["sphere"],
        })
    return records


def _first_existing(folder: Path, stem: str, suffixes=(".png", ".jpg", ".tif")) -> str:
    for s in suffixes:
        if (folder / f"{stem}{s}").is_file():
            return f"{stem}{s}"
    return f"{stem}.png"


def scene_image_records(out_root: Path, folder: str) -> list[dict]:
    """One record per image of a BOP scene folder (poses in metres, OpenCV, our K convention)."""
    root = out_root / folder
    cams = json.loads((root / "scene_camera.json").read_text())
    gts = json.loads((root / "scene_gt.json").read_text())
    infos = json.loads((root / "scene_gt_info.json").read_text()) if (root / "scene_gt_info.json").is_file() else {}
    scene_id = int(Path(folder).name)
    records = []
    for im_key in sorted(cams, key=int):
        im = int(im_key)
        cam = cams[im_key]
        T_cam_world = None
        if "cam_R_w2c" in cam:
            T = np.eye(4)
            T[:3, :3] = np.array(cam["cam_R_w2c"]).reshape(3, 3)
            T[:3, 3] = np.array(cam["cam_t_w2c"]) / 1000.0
            T_cam_world = T.tolist()
        objects = []
        for k, gt in enumerate(gts.get(im_key, [])):
            T = np.eye(4)
            T[:3, :3] = np.array(gt["cam_R_m2c"]).reshape(3, 3)
            T[:3, 3] = np.array(gt["cam_t_m2c"]) / 1000.0
            info = infos.get(im_key, [{}] * (k + 1))[k]
            objects.append({"obj_id": gt["obj_id"], "T_cam_obj": T.tolist(),
                            "mask": f"{folder}/mask/{im:06d}_{k:06d}.png", "mask_visib": f"{folder}/mask_visib/{im:06d}_{k:06d}.png",
                            "bbox_obj": info.get("bbox_obj"), "bbox_visib": info.get("bbox_visib"), "visib_fract": info.get("visib_fract")})
        records.append({
            "split": Path(folder).parts[0], "scene_id": scene_id, "im_id": im,
            "rgb": f"{folder}/rgb/{_first_existing(root / 'rgb', f'{im:06d}')}", "depth": f"{folder}/depth/{im:06d}.png",
            "K": from_integer_centre_K(np.array(cam["cam_K"]).reshape(3, 3)).tolist(), "depth_scale": cam.get("depth_scale"),
            "T_cam_world": T_cam_world, "objects": objects,
        })
    return records


def _write_jsonl(path: Path, records: list[dict]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    with open(tmp, "w") as f:
        for r in records:
            f.write(json.dumps(r, separators=(",", ":")) + "\n")
    os.replace(tmp, path)


def dropped_object_warnings(out_root: Path, manifest: Manifest, scene_jobs: list[Job]) -> list[str]:
    """One warning per object drawn into scenes but removed by the physics from every one of them.

    What was drawn comes from the job specs; what stayed and why the rest went, from each scene's
    ``nerfpose_scene.json`` (``objects`` kept, ``dropped`` with the reason).
    """
    drawn: dict[int, int] = {}
    kept: set[int] = set()
    reasons: dict[int, list[str]] = {}
    for job in scene_jobs:
        for scene in job.spec["scenes"]:
            record = json.loads((Path(out_root) / scene["output"] / "nerfpose_scene.json").read_text())
            for o in scene["objects"]:
                drawn[o["id"]] = drawn.get(o["id"], 0) + 1
            kept.update(o["obj_id"] for o in record["objects"])
            for d in record.get("dropped", []):
                reasons.setdefault(d["obj_id"], []).append(d["detail"])
    warnings = []
    for i, o in enumerate(manifest.objects):
        if drawn.get(o.id) and o.id not in kept:
            why = "; ".join(sorted(set(reasons.get(o.id, [])))) or "no reason recorded"
            warnings.append(f"objects[{i}] (id {o.id}, {object_name(o)}): removed from all {drawn[o.id]} scene(s) it was "
                            f"drawn into ({why}); it is in no scene image")
    return warnings


def write_index(out_root: Path, manifest_path: Path, manifest: Manifest, jobs: list[Job],
                warnings: list[str] | None = None) -> dict:
    """Write records and ``dataset.json`` for every complete job; returns the index.

    ``warnings`` (e.g. from resolving the objects) go into the index's ``warnings`` list, followed
    by one per object the physics removed from every scene it was drawn into.
    """
    out_root = Path(out_root)
    complete = [j for j in jobs if is_complete(out_root, j)]
    warnings = list(warnings or []) + dropped_object_warnings(out_root, manifest, [j for j in complete if j.kind == "drop_scene"])
    captures = {j.spec["object"]["id"]: j for j in complete if j.kind == "nerf_capture"}
    frames = [r for j in complete if j.kind == "nerf_capture" for r in nerf_frame_records(out_root, j)]
    scene_folders = sorted(o for j in complete if j.kind == "drop_scene" for o in j.outputs)
    images = [r for folder in scene_folders for r in scene_image_records(out_root, folder)]
    records = {"nerf_frames": (f"{RECORDS_DIR}/nerf_frames.jsonl", frames), "scene_images": (f"{RECORDS_DIR}/scene_images.jsonl", images)}
    for rel, recs in records.values():
        _write_jsonl(out_root / rel, recs)
    text = Path(manifest_path).read_text()
    listed = [out_root / "models", out_root / "models_eval"] + [out_root / o for j in complete for o in j.outputs]
    files = [file_entry(out_root, p) for folder in listed for p in sorted(folder.rglob("*")) if p.is_file()]
    files += [file_entry(out_root, out_root / rel) for rel, _ in records.values()]
    # BOP dataset-root files (camera, dataset_info.md, test targets), so verify covers them too
    root_files = [out_root / "camera.json", out_root / "dataset_info.md", *sorted(out_root.glob("test_targets_bop*.json"))]
    files += [file_entry(out_root, p) for p in root_files if p.is_file()]
    index = {
        "format": "nerfpose.dataset", "version": 1,
        "versions": {"nerfpose": __version__, "blender": _package_version("bpy")},
        "manifest": {"path": str(manifest_path), "sha256": hashlib.sha256(text.encode()).hexdigest(),
                     "content": yaml.safe_load(text)},
        "seed": manifest.seed,
        "render": asdict(manifest.render),
        "objects": [{"id": o.id, "name": object_name(o), "model": f"models/obj_{o.id:06d}.ply", "shader": o.shader,
                     "material": draw_material(manifest, o),
                     "capture": captures[o.id].outputs[0] if o.id in captures else None} for o in manifest.objects],
        "shards": [{"job_id": j.job_id, "kind": j.kind, "outputs": list(j.outputs), "spec_hash": j.spec_hash,
                    "seed": j.spec.get("seed"), "images": j.n_images} for j in complete],
        "incomplete_jobs": [j.job_id for j in jobs if j not in complete],
        "warnings": warnings,  # sentences for people: implausible sizes, objects in no scene
        "records": {name: {"path": rel, "count": len(recs)} for name, (rel, recs) in records.items()},
        # the BOP scene splits (train_pbr, test, ...): their complete scene folders and image counts
        "splits": {split: {"scenes": [f for f in scene_folders if Path(f).parts[0] == split],
                           "images": sum(r["split"] == split for r in images)}
                   for split in sorted({Path(f).parts[0] for f in scene_folders})},
        "files": files,
    }
    tmp = out_root / (INDEX_NAME + ".tmp")
    tmp.write_text(json.dumps(index, indent=1) + "\n")
    os.replace(tmp, out_root / INDEX_NAME)
    return index


def load_index(out_root: Path) -> dict:
    path = Path(out_root) / INDEX_NAME
    try:
        return json.loads(path.read_text())
    except OSError as exc:
        raise FileNotFoundError(f"{path}: no dataset index (build the dataset first)") from exc
    except ValueError as exc:
        raise ValueError(f"{path}: dataset index is not valid JSON ({exc})") from exc


def verify(out_root: Path) -> list[str]:
    """Re-check every file the index lists; one problem per line, empty when all is well."""
    out_root = Path(out_root)
    problems = []
    for entry in load_index(out_root)["files"]:
        p = out_root / entry["path"]
        if not p.is_file():
            problems.append(f"missing: {entry['path']}")
        elif p.stat().st_size != entry["size"]:
            problems.append(f"changed: {entry['path']} (size {p.stat().st_size}, index says {entry['size']})")
        elif sha256_file(p) != entry["sha256"]:
            problems.append(f"changed: {entry['path']} (sha256 differs from the index)")
    return problems
