"""The BOP toolkit's readers and scripts find what they expect: models_eval, test targets, COCO.

``bop_toolkit_lib`` is not on PyPI (it is installed from its git repository), so its rules are
restated from its source (thodan/bop_toolkit, commit cea62d6):

* ``bop_toolkit_lib/inout.py``: ``load_json(keys_to_int=True)``; ``load_ply`` (header
  ``element vertex N`` / ``element face M``, vertex properties in header order, faces as
  ``property list uchar int vertex_indices`` with 3 corners); ``load_depth`` of a mask ->
  ``astype(bool)``;
* ``bop_toolkit_lib/misc.py``: ``calc_pts_diameter`` (largest distance between two vertices),
  ``calc_3d_bbox`` (min corner and size), ``reorganize_targets``;
* ``scripts/calc_model_info.py`` (models_info from the model's vertices);
* ``scripts/enumerate_test_targets.py`` (``min_visib_fract`` 0.1, per image and object the count of
  instances at least that visible);
* ``scripts/calc_gt_coco.py`` + ``bop_toolkit_lib/pycoco_utils.py`` (amodal ``bbox`` of ``mask``
  with ``w = x_max - x_min + 1``, ``area`` = visible pixels, uncompressed RLE of ``mask_visib``,
  ``ignore`` = visib_fract < 0.1, ids from 1 per scene, empty masks skipped);

and the RLE is decoded by an independent reader, pycocotools' ``mask`` (the one the toolkit
itself uses for compressed RLEs).
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import trimesh
from PIL import Image
from pycocotools import mask as coco_mask
from scipy.spatial import cKDTree
from scipy.spatial.distance import cdist

from nerfpose.assets.meshio import EVAL_CELL_FRACTION
from nerfpose.farm.index import verify
from nerfpose.formats import bop_dataset

MIN_VISIB_FRACT = 0.1


def load_json(path: Path, keys_to_int: bool = False):
    """inout.load_json."""
    def to_int(d):
        return {int(k) if k.lstrip("-").isdigit() else k: v for k, v in d.items()}
    with open(path) as f:
        return json.load(f, object_hook=to_int) if keys_to_int else json.load(f)


def load_ply_pts_faces(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """inout.load_ply for ASCII files: vertices (x, y, z) and triangle indices."""
    with open(path, "rb") as f:
        n_pts = n_faces = 0
        pt_props, section, face_list = [], None, False
        while True:
            line = f.readline().decode("utf8").rstrip("\n").rstrip("\r")
            if line.startswith("element vertex"):
                n_pts, section = int(line.split()[-1]), "vertex"
            elif line.startswith("element face"):
                n_faces, section = int(line.split()[-1]), "face"
            elif line.startswith("element"):
                section = None
            elif line.startswith("property list") and section == "face":
                face_list = line.split()[-1] in ("vertex_indices", "vertex_index")
            elif line.startswith("property") and section == "vertex":
                pt_props.append(line.split()[-1])
            elif line.startswith("format"):
                assert "binary" not in line
            elif line.startswith("end_header"):
                break
        pts = np.zeros((n_pts, 3))
        for i in range(n_pts):
            vals = dict(zip(pt_props, f.readline().decode("utf8").split()))
            pts[i] = [float(vals["x"]), float(vals["y"]), float(vals["z"])]
        faces = np.zeros((n_faces, 3), np.int64)
        for i in range(n_faces):
            elems = f.readline().decode("utf8").split()
            assert face_list and int(elems[0]) == 3, "Only triangular faces are supported."
            faces[i] = [int(e) for e in elems[1:4]]
    return pts, faces


def load_mask(path: Path) -> np.ndarray:
    with Image.open(path) as im:  # inout.load_depth(path).astype(bool)
        return np.asarray(im).astype(np.float32).astype(bool)


def scene_dirs(root: Path, split: str) -> list[Path]:
    return sorted(p for p in (root / split).iterdir() if p.name.isdigit())


# --------------------------------------------------------------------------------------
# models_eval
# --------------------------------------------------------------------------------------


def test_models_eval_load_and_their_info_is_calc_model_info(smoke_build):
    info = load_json(smoke_build / "models_eval" / "models_info.json", keys_to_int=True)
    full_info = load_json(smoke_build / "models" / "models_info.json", keys_to_int=True)
    assert sorted(info) == sorted(full_info) == [1, 2]
    for obj_id, entry in info.items():
        pts, faces = load_ply_pts_faces(smoke_build / "models_eval" / f"obj_{obj_id:06d}.ply")
        assert len(faces) > 0 and faces.max() < len(pts)
        # calc_model_info.py on models_eval: box and diameter of its own vertices (mm)
        lo, size = pts.min(0), pts.max(0) - pts.min(0)
        for k, axis in enumerate("xyz"):
            assert entry[f"min_{axis}"] == pytest.approx(lo[k], abs=1e-5)
            assert entry[f"size_{axis}"] == pytest.approx(size[k], abs=1e-5)
        assert entry["diameter"] == pytest.approx(cdist(pts, pts).max(), abs=1e-5)  # misc.calc_pts_diameter2
        # the same surface as the full model: diameter within a cell, symmetries kept
        assert entry["diameter"] == pytest.approx(full_info[obj_id]["diameter"], abs=EVAL_CELL_FRACTION * entry["diameter"])
        for key in ("symmetries_discrete", "symmetries_continuous"):
            assert entry.get(key) == full_info[obj_id].get(key)


def test_models_eval_vertices_are_on_the_surface_and_evenly_spaced(smoke_build):
    for obj_id in (1, 2):
        full_pts, full_faces = load_ply_pts_faces(smoke_build / "models" / f"obj_{obj_id:06d}.ply")
        full = trimesh.Trimesh(full_pts, full_faces, process=False)
        pts, _ = load_ply_pts_faces(smoke_build / "models_eval" / f"obj_{obj_id:06d}.ply")
        cell = EVAL_CELL_FRACTION * load_json(smoke_build / "models" / "models_info.json", True)[obj_id]["diameter"]
        _, dist, _ = trimesh.proximity.closest_point(full, pts)
        assert dist.max() < 1e-4  # mm: every evaluation vertex lies on the model's surface
        spacing = cKDTree(pts).query(pts, k=2)[0][:, 1]
        assert 0.3 * cell < np.percentile(spacing, 5) and np.percentile(spacing, 95) < 1.1 * cell
        # and the surface is covered: no surface point farther than ~a cell from a vertex
        samples = trimesh.sample.sample_surface(full, 5000, seed=0)[0]
        assert cKDTree(pts).query(samples)[0].max() < 1.3 * cell


# --------------------------------------------------------------------------------------
# scene_gt_coco.json
# --------------------------------------------------------------------------------------


def coco_bbox_of(mask: np.ndarray) -> list[int]:
    """pycoco_utils.bbox_from_binary_mask."""
    rows, cols = np.any(mask, axis=1), np.any(mask, axis=0)
    rmin, rmax = np.where(rows)[0][[0, -1]]
    cmin, cmax = np.where(cols)[0][[0, -1]]
    return [int(cmin), int(rmin), int(cmax - cmin + 1), int(rmax - rmin + 1)]


def test_scene_gt_coco_as_calc_gt_coco_and_pycocotools_decodes_mask_visib(smoke_build):
    obj_ids = sorted(load_json(smoke_build / "models" / "models_info.json", True))
    n_checked = 0
    for sdir in scene_dirs(smoke_build, "train_pbr"):
        coco = load_json(sdir / "scene_gt_coco.json")
        scene_gt = load_json(sdir / "scene_gt.json", keys_to_int=True)
        gt_info = load_json(sdir / "scene_gt_info.json", keys_to_int=True)
        assert [c["id"] for c in coco["categories"]] == obj_ids
        assert [c["name"] for c in coco["categories"]] == [str(i) for i in obj_ids]
        assert [im["id"] for im in coco["images"]] == sorted(scene_gt)  # train split: all GT (use_all_gt)
        for im in coco["images"]:
            with Image.open(sdir / im["file_name"]) as img:
                assert img.size == (im["width"], im["height"])
        # the annotations calc_gt_coco.py makes, in its order
        expected, seg_id = [], 1
        for im_id, insts in scene_gt.items():
            for k, inst in enumerate(insts):
                visib = load_mask(sdir / "mask_visib" / f"{im_id:06d}_{k:06d}.png")
                full = load_mask(sdir / "mask" / f"{im_id:06d}_{k:06d}.png")
                if visib.sum() < 1 or full.sum() < 1:
                    continue
                expected.append((seg_id, im_id, inst["obj_id"], int(visib.sum()), coco_bbox_of(full),
                                 gt_info[im_id][k]["visib_fract"] < MIN_VISIB_FRACT, visib))
                seg_id += 1
        anns = coco["annotations"]
        assert len(anns) == len(expected) > 0
        for ann, (i, im_id, obj_id, area, bbox, ignore, visib) in zip(anns, expected):
            assert (ann["id"], ann["image_id"], ann["category_id"], ann["area"], ann["bbox"], ann["ignore"]) == \
                (i, im_id, obj_id, area, bbox, ignore)
            assert ann["iscrowd"] == 0 and (ann["height"], ann["width"]) == visib.shape
            assert isinstance(ann["segmentation"]["counts"], list)  # uncompressed RLE, as the toolkit writes
            rle = coco_mask.frPyObjects(ann["segmentation"], *ann["segmentation"]["size"])
            decoded = coco_mask.decode(rle).astype(bool)
            assert (decoded == visib).all()
            assert int(coco_mask.area(rle)) == ann["area"]
            n_checked += 1
    assert n_checked > 0


def test_coco_api_reads_the_file(smoke_build):
    """pycocotools' COCO class (what detector training code calls) indexes every scene file."""
    from pycocotools.coco import COCO

    for sdir in scene_dirs(smoke_build, "train_pbr"):
        api = COCO(str(sdir / "scene_gt_coco.json"))
        assert sorted(api.getImgIds()) == sorted(load_json(sdir / "scene_gt.json", keys_to_int=True))
        for ann in api.loadAnns(api.getAnnIds()):
            m = api.annToMask(ann).astype(bool)
            x, y, w, h = ann["bbox"]  # amodal: the visible part lies inside the full box
            assert m.sum() == ann["area"] and not m[:, :x].any() and not m[:y].any()
            assert not m[:, x + w:].any() and not m[y + h:].any()


# --------------------------------------------------------------------------------------
# Test targets (a test split made of the smoke scenes, through the build's own writer)
# --------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def test_split_root(smoke_build, tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("bop_test_split")
    for sdir in scene_dirs(smoke_build, "train_pbr"):
        shutil.copytree(sdir, root / "test" / sdir.name)
    shutil.copytree(smoke_build / "models", root / "models")
    obj_ids = sorted(load_json(root / "models" / "models_info.json", True))
    bop_dataset.write_scene_files(root, [f"test/{p.name}" for p in scene_dirs(root, "test")], obj_ids, "smoke")
    return root


def test_targets_bop19_as_enumerate_test_targets(test_split_root):
    root = test_split_root
    targets = load_json(root / "test_targets_bop19.json")
    expected = []
    for sdir in scene_dirs(root, "test"):
        scene_gt = load_json(sdir / "scene_gt.json", keys_to_int=True)
        scene_gt_info = load_json(sdir / "scene_gt_info.json", keys_to_int=True)
        for im_id in sorted(scene_gt):
            counts = {}
            for gt_id, gt in enumerate(scene_gt[im_id]):
                if scene_gt_info[im_id][gt_id]["visib_fract"] >= MIN_VISIB_FRACT:
                    counts[gt["obj_id"]] = counts.get(gt["obj_id"], 0) + 1
            expected += [{"scene_id": int(sdir.name), "im_id": im_id, "obj_id": o, "inst_count": n} for o, n in counts.items()]
    assert targets == expected and len(targets) > 0
    # misc.reorganize_targets(organize_by_obj_ids=True) as eval_calc_errors.py uses it
    org = {}
    for t in targets:
        org.setdefault(t["scene_id"], {}).setdefault(t["im_id"], {})[t["obj_id"]] = t
    assert sum(len(objs) for ims in org.values() for objs in ims.values()) == len(targets)


def test_targets_bop24_every_image(test_split_root):
    root = test_split_root
    targets = load_json(root / "test_targets_bop24.json")
    expected = [{"im_id": im, "scene_id": int(s.name)} for s in scene_dirs(root, "test")
                for im in sorted(load_json(s / "scene_gt.json", keys_to_int=True))]
    assert targets == expected
    # calc_gt_coco.py on a test split keeps the images of the BOP19 targets
    bop19 = load_json(root / "test_targets_bop19.json")
    for s in scene_dirs(root, "test"):
        coco = load_json(s / "scene_gt_coco.json")
        assert [im["id"] for im in coco["images"]] == sorted({t["im_id"] for t in bop19 if t["scene_id"] == int(s.name)})


def test_toolkit_json_layout(test_split_root):
    """inout.save_json: a list one item per line with sorted keys."""
    text = (test_split_root / "test_targets_bop19.json").read_text()
    lines = text.split("\n")
    assert lines[0] == "[" and lines[-1] == "]"
    assert all(ln.startswith("  {") for ln in lines[1:-1])
    assert lines[1].rstrip(",") == "  " + json.dumps(json.loads(lines[1].rstrip(",")), sort_keys=True)


# --------------------------------------------------------------------------------------
# The index covers the new files
# --------------------------------------------------------------------------------------


def test_index_lists_and_verify_covers_the_bop_extras(smoke_build):
    index = load_json(smoke_build / "dataset.json")
    paths = {f["path"] for f in index["files"]}
    assert {"dataset_info.md", "models_eval/models_info.json", "models_eval/obj_000001.ply",
            "train_pbr/000000/scene_gt_coco.json", "train_pbr/000000/rgb/000000.jpg"} <= paths
    assert verify(smoke_build) == []
    info = (smoke_build / "dataset_info.md").read_text()
    assert "millimetres" in info and "nerfpose" in info and "Blender" in info
