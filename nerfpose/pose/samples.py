"""Object-level pose-training samples: one item per annotated object instance of a BOP split.

Built on ``PoseSampleDataset`` (which lists and checks every file through the dataset index):
each (image, annotated object) with ``visib_fract >= min_visib_fract`` and a visible box of at
least ``min_box_px`` pixels on each side becomes an ``ObjectSample`` (K, box, ground-truth pose).
Per object: model points (subsampled, metres) from ``models/obj_<id>.ply`` for the losses and the
box fitting, and its symmetry transforms from ``models/models_info.json`` (as 4x4, metres).

Only annotations are read at construction; images are decoded when a batch needs them and kept
in a small cache (a training run revisits the same few images every epoch).
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from PIL import Image

from ..data.index import DatasetError
from ..data.pose_samples import PoseSampleDataset
from ..eval.symmetries import get_symmetry_transformations
from ..formats.bop_read import BOPFormatError, read_model_points, read_models_info
from ..geometry import from_integer_centre_K
from .detections import gt_box_to_xyxy
from .errors import PoseInputError


@dataclass(frozen=True)
class ObjectSample:
    """One annotated object in one image. ``box`` is the visible box, xyxy in our continuous
    pixel coordinates (``detections.gt_box_to_xyxy``: the pixels the BOP toolkit's box covers);
    ``K`` has centres at i + 0.5."""

    image: int              # index into PoseObjectSamples.dataset.samples
    scene_id: int
    im_id: int
    inst: int               # position of the object in the image's scene_gt list
    obj_id: int
    K: np.ndarray           # (3, 3) float64
    box: np.ndarray         # (4,) float64 xyxy
    T_cam_obj: np.ndarray   # (4, 4) float64 metres
    visib_fract: float


def symmetry_matrices(model_info: dict, max_sym_disc_step: float) -> np.ndarray:
    """The object's symmetry transforms (identity first) as (S, 4, 4) float64, metres.

    ``max_sym_disc_step`` (fraction of the diameter between consecutive discretised rotations of a
    continuous symmetry) is coarser for training than BOP's 0.01: the loss takes a min over them
    and 0.05 (63 rotations) already keeps the residual below 2.5 % of the diameter.
    """
    syms = get_symmetry_transformations(model_info, max_sym_disc_step=max_sym_disc_step)
    out = np.tile(np.eye(4), (max(1, len(syms)), 1, 1))
    for i, s in enumerate(syms):
        out[i, :3, :3], out[i, :3, 3] = s.R, np.asarray(s.t).reshape(3)
    return out


class PoseObjectSamples:
    """The object-level samples of one split of a dataset, with model points and symmetries."""

    def __init__(self, root: str | Path, split: str = "train_pbr", min_visib_fract: float = 0.1,
                 min_box_px: float = 4.0, n_points: int = 500, scene_ids: list[int] | None = None,
                 obj_ids: list[int] | None = None, seed: int = 0, max_sym_disc_step: float = 0.05,
                 hash_check: bool = True, image_cache: int = 512):
        self.root = Path(root)
        self.split = split
        try:
            self.dataset = PoseSampleDataset(root, split=split, load_depth=False, hash_check=hash_check)
        except DatasetError as exc:
            raise PoseInputError(f"--dataset {root}: {exc}") from None
        wanted_scenes = None if scene_ids is None else set(int(s) for s in scene_ids)
        wanted_objs = None if obj_ids is None else set(int(o) for o in obj_ids)
        self.items: list[ObjectSample] = []
        for i, ref in enumerate(self.dataset.samples):
            if wanted_scenes is not None and ref.scene_id not in wanted_scenes:
                continue
            scene = self.dataset.scenes[ref.scene_id]
            K = from_integer_centre_K(scene.camera[ref.im_id].K)
            gts = scene.gt.get(ref.im_id, [])
            infos = scene.gt_info.get(ref.im_id, [])
            for k, (gt, info) in enumerate(zip(gts, infos)):
                if wanted_objs is not None and gt.obj_id not in wanted_objs:
                    continue
                box = gt_box_to_xyxy(info["bbox_visib"])  # the same reading as estimation's GT boxes
                vf = float(info.get("visib_fract", 0.0))
                if vf < min_visib_fract or box[2] - box[0] < min_box_px or box[3] - box[1] < min_box_px:
                    continue
                self.items.append(ObjectSample(i, ref.scene_id, ref.im_id, k, int(gt.obj_id), K, box, gt.T_cam_obj, vf))
        if not self.items:
            raise PoseInputError(
                f"--dataset {root}: split {split} has no annotated object with visib_fract >= {min_visib_fract} "
                f"and a visible box >= {min_box_px} px" + (f" in scenes {sorted(wanted_scenes)}" if wanted_scenes else "")
                + (f" among objects {sorted(wanted_objs)}" if wanted_objs else ""))
        self.obj_ids = sorted({s.obj_id for s in self.items})
        try:
            info = read_models_info(str(self.root))
        except BOPFormatError as exc:
            raise PoseInputError(str(exc)) from None
        rng = np.random.default_rng(seed)
        self.points: dict[int, np.ndarray] = {}
        self.symmetries: dict[int, np.ndarray] = {}
        self.diameters: dict[int, float] = {}
        for oid in self.obj_ids:
            if oid not in info:
                raise PoseInputError(f"{self.root / 'models' / 'models_info.json'}: no entry for object {oid}")
            try:
                verts = read_model_points(str(self.root), oid)
            except BOPFormatError as exc:
                raise PoseInputError(str(exc)) from None
            # Fixed-size subsets so a batch stacks; with replacement only for tiny meshes.
            pick = rng.choice(len(verts), n_points, replace=len(verts) < n_points)
            self.points[oid] = verts[pick]
            self.symmetries[oid] = symmetry_matrices(info[oid], max_sym_disc_step)
            self.diameters[oid] = float(info[oid]["diameter"]) * 1e-3
        self._images: OrderedDict[int, torch.Tensor] = OrderedDict()
        self._image_cache = image_cache

    def __len__(self) -> int:
        return len(self.items)

    def __getitem__(self, i: int) -> ObjectSample:
        return self.items[i]

    def image(self, image_index: int) -> torch.Tensor:
        """The sample image (3, H, W) float32 in [0, 1]."""
        if image_index in self._images:
            self._images.move_to_end(image_index)
            return self._images[image_index]
        ref = self.dataset.samples[image_index]
        rgb = np.asarray(Image.open(self.dataset.index.root / ref.rgb).convert("RGB"))
        img = torch.from_numpy(rgb.copy()).permute(2, 0, 1).float().div_(255.0)
        self._images[image_index] = img
        if len(self._images) > self._image_cache:
            self._images.popitem(last=False)
        return img

    def stacked_symmetries(self, obj_ids: list[int]) -> np.ndarray:
        """(B, S, 4, 4) with S the largest count among ``obj_ids``; shorter sets are padded with
        their own identity (a repeated transform leaves a min over symmetries unchanged)."""
        S = max(len(self.symmetries[o]) for o in obj_ids)
        out = np.tile(np.eye(4), (len(obj_ids), S, 1, 1))
        for b, o in enumerate(obj_ids):
            out[b, :len(self.symmetries[o])] = self.symmetries[o]
        return out

    def describe(self) -> dict:
        """What a checkpoint records about its training data."""
        return {"root": str(self.root.resolve()), "split": self.split, "obj_ids": self.obj_ids,
                "n_samples": len(self.items), "n_images": len({s.image for s in self.items}),
                "scene_ids": sorted({s.scene_id for s in self.items})}
