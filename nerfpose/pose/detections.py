"""What ``pose estimate`` works on: the images of a split and, per image, the objects to estimate.

Targets come from one of three sources, all checked against the dataset *before* any image
is read or any network run (a bad input is a :class:`PoseInputError` naming the file, entry
and field):

* ground truth (``--detections gt``): the ``bbox_visib`` of every annotated instance with
  ``visib_fract > 0``, as BOP's targets are chosen;
* a detections JSON (BOP/COCO style): a list of ``{scene_id, image_id, category_id, bbox
  [x, y, w, h], score}`` (``im_id`` / ``obj_id`` accepted as aliases); a box may reach past the
  image's border but not lie wholly outside it;
* initial poses (``--init-poses``): a BOP19 results CSV from any method; each row is refined.

Boxes are xyxy in our continuous pixel coordinates (pixel i covers [i, i + 1), centre i + 0.5).
A detections JSON's ``[x, y, w, h]`` is COCO's continuous box (what detectors write), so it
becomes ``[x, y, x + w, y + h]``. A ground-truth ``bbox_visib`` is the BOP toolkit's box of
*pixel indices* (``w = x_max - x_min``, so a one-pixel-wide mask has w = 0): it covers pixels
x .. x + w inclusive, i.e. ``[x, y, x + w + 1, y + h + 1]``. K is converted from BOP's
integer-centre convention here.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..data.index import DatasetError
from ..data.pose_samples import PoseSampleDataset
from ..eval.results import ResultsFormatError, read_results
from ..geometry import from_integer_centre_K
from .errors import PoseInputError


@dataclass(frozen=True)
class GTObject:
    """One annotated instance of an image (for targets and pictures)."""

    obj_id: int
    T_cam_obj: np.ndarray        # (4, 4) float64, metres
    box_visib: np.ndarray        # (4,) xyxy, continuous pixels
    visib_fract: float
    box_obj: np.ndarray | None = None   # (4,) xyxy of the whole projected object (may leave the image)


@dataclass(frozen=True)
class ImageRecord:
    """One image of the split: where its RGB is, its K (pixel centres at i + 0.5), its GT."""

    scene_id: int
    im_id: int
    rgb_path: Path
    K: np.ndarray
    gt: tuple[GTObject, ...] = ()


@dataclass(frozen=True)
class Target:
    """One object to estimate in one image: a box (coarse + refiner) or an initial pose (refiner)."""

    scene_id: int
    im_id: int
    obj_id: int
    score: float = 1.0
    box: np.ndarray | None = None        # (4,) xyxy
    T_init: np.ndarray | None = None     # (4, 4) float64


@dataclass
class EstimationInputs:
    """The validated inputs: the split's images keyed by (scene_id, im_id) and the targets."""

    images: dict[tuple[int, int], ImageRecord]
    targets: list[Target]
    object_ids: list[int] = field(default_factory=list)   # every object id of the dataset

    def targets_by_image(self) -> dict[tuple[int, int], list[Target]]:
        out: dict[tuple[int, int], list[Target]] = {}
        for t in self.targets:
            out.setdefault((t.scene_id, t.im_id), []).append(t)
        return dict(sorted(out.items()))


def coco_box_to_xyxy(bbox) -> np.ndarray:
    """COCO/BOP-detections ``[x, y, w, h]`` (continuous) → xyxy in continuous pixel coordinates."""
    x, y, w, h = (float(v) for v in bbox)
    return np.array([x, y, x + w, y + h], dtype=np.float64)


def gt_box_to_xyxy(bbox) -> np.ndarray:
    """A BOP toolkit ``bbox_visib`` (pixel indices, ``w = x_max - x_min``) → the xyxy its pixels cover."""
    x, y, w, h = (float(v) for v in bbox)
    return np.array([x, y, x + w + 1.0, y + h + 1.0], dtype=np.float64)


def _whole_box(info: dict) -> np.ndarray | None:
    """A ``scene_gt_info`` entry's ``bbox_obj`` as xyxy; None where it is absent or BOP's [-1] * 4
    (an instance with no visible pixel)."""
    box = info.get("bbox_obj")
    if box is None or box[2] < 0 or box[3] < 0:
        return None
    return gt_box_to_xyxy(box)


def load_split_images(root: str | Path, split: str) -> dict[tuple[int, int], ImageRecord]:
    """Every image of ``<root>/<split>`` (found through the dataset index, files checked once)."""
    try:
        ds = PoseSampleDataset(root, split=split, load_depth=False)
    except DatasetError as exc:
        raise PoseInputError(f"{' '.join(str(exc).split())} (is split {split!r} built?)") from None
    images: dict[tuple[int, int], ImageRecord] = {}
    for ref in ds.samples:
        scene = ds.scenes[ref.scene_id]
        gts = scene.gt.get(ref.im_id, [])
        info = scene.gt_info.get(ref.im_id, [])
        objs = tuple(GTObject(g.obj_id, g.T_cam_obj, gt_box_to_xyxy(info[k]["bbox_visib"]),
                              float(info[k].get("visib_fract", 0.0)),
                              _whole_box(info[k]))
                     for k, g in enumerate(gts))
        K = from_integer_centre_K(scene.camera[ref.im_id].K)
        images[(ref.scene_id, ref.im_id)] = ImageRecord(ref.scene_id, ref.im_id, ds.index.root / ref.rgb, K, objs)
    return images


def dataset_object_ids(root: str | Path) -> list[int]:
    """The object ids the dataset index lists."""
    from ..data.index import DatasetIndex

    try:
        return sorted(DatasetIndex.load(root).objects)
    except DatasetError as exc:
        raise PoseInputError(" ".join(str(exc).split())) from None


def gt_targets(images: dict[tuple[int, int], ImageRecord]) -> list[Target]:
    """One target per annotated instance with ``visib_fract > 0``, box = its ``bbox_visib``."""
    out = []
    for (sid, iid), rec in sorted(images.items()):
        for g in rec.gt:
            if g.visib_fract > 0 and g.box_visib[0] >= 0:  # visible: BOP writes [-1]*4 only when not
                out.append(Target(sid, iid, g.obj_id, 1.0, box=g.box_visib.copy()))
    return out


def _field(entry: dict, names: tuple[str, ...], where: str):
    for n in names:
        if n in entry:
            return entry[n]
    raise PoseInputError(f"{where}: missing field {names[0]!r}")


def _check_known(where: str, sid: int, iid: int, obj_id: int, images, object_ids, split: str) -> None:
    if obj_id not in object_ids:
        raise PoseInputError(f"{where}: unknown object id {obj_id} (dataset objects: {object_ids})")
    if (sid, iid) not in images:
        raise PoseInputError(f"{where}: unknown image (scene_id {sid}, image_id {iid}) in split {split!r}")


def read_detections(path: str | Path, images: dict[tuple[int, int], ImageRecord],
                    object_ids: list[int], split: str) -> list[Target]:
    """Targets from a BOP/COCO-style detections JSON, every entry checked (see module doc)."""
    path = Path(path)
    if not path.is_file():
        raise PoseInputError(f"{path}: detections file not found")
    try:
        items = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise PoseInputError(f"{path}: not a readable JSON file ({type(exc).__name__})") from None
    if not isinstance(items, list):
        raise PoseInputError(f"{path}: expected a JSON list of detections, got a {type(items).__name__}")
    out, sizes = [], {}
    for n, d in enumerate(items):
        where = f"{path}: detection {n}"
        if not isinstance(d, dict):
            raise PoseInputError(f"{where}: expected an object with scene_id, image_id, category_id, bbox, score")
        try:
            sid = int(_field(d, ("scene_id",), where))
            iid = int(_field(d, ("image_id", "im_id"), where))
            oid = int(_field(d, ("category_id", "obj_id"), where))
            score = float(d.get("score", 1.0))
            bbox = [float(v) for v in _field(d, ("bbox",), where)]
        except (TypeError, ValueError):
            raise PoseInputError(f"{where}: scene_id, image_id, category_id must be integers, "
                                 f"bbox 4 numbers and score a number") from None
        if len(bbox) != 4 or not np.all(np.isfinite(bbox)) or bbox[2] <= 0 or bbox[3] <= 0:
            raise PoseInputError(f"{where}: bbox must be [x, y, w, h] with w, h > 0, got {bbox}")
        if not np.isfinite(score):
            raise PoseInputError(f"{where}: score must be finite, got {score}")
        _check_known(where, sid, iid, oid, images, object_ids, split)
        box = coco_box_to_xyxy(bbox)
        if (sid, iid) not in sizes:
            sizes[(sid, iid)] = _image_size(images[(sid, iid)].rgb_path)
        w, h = sizes[(sid, iid)]
        if box[0] >= w or box[1] >= h or box[2] <= 0 or box[3] <= 0:
            raise PoseInputError(f"{where}: bbox {bbox} lies outside the {w} x {h} image (scene_id {sid}, "
                                 f"image_id {iid}); are the detections for images of another size?")
        out.append(Target(sid, iid, oid, score, box=box))
    return out


def _image_size(path: Path) -> tuple[int, int]:
    """(width, height) from the image file's header (the pixels are not decoded)."""
    from PIL import Image

    try:
        with Image.open(path) as im:
            return im.size
    except OSError as exc:
        raise PoseInputError(f"{path}: not a readable image ({type(exc).__name__})") from None


def read_init_poses(path: str | Path, images: dict[tuple[int, int], ImageRecord],
                    object_ids: list[int], split: str) -> list[Target]:
    """Targets from a BOP19 results CSV: each row's pose is refined (its score is kept)."""
    path = Path(path)
    try:
        rows = read_results(str(path))
    except FileNotFoundError:
        raise PoseInputError(f"{path}: initial-poses file not found") from None
    except ResultsFormatError as exc:
        raise PoseInputError(" ".join(str(exc).split())) from None
    out = []
    for n, e in enumerate(rows, start=2):
        where = f"{path}:{n}"
        _check_known(where, e.scene_id, e.im_id, e.obj_id, images, object_ids, split)
        if e.t[2] <= 0:
            raise PoseInputError(f"{where}: t must put the object in front of the camera (z > 0), got z = {e.t[2]} m")
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = e.R, e.t
        out.append(Target(e.scene_id, e.im_id, e.obj_id, float(e.score), T_init=T))
    return out


def load_inputs(root: str | Path, split: str, detections: str = "gt",
                init_poses: str | Path | None = None) -> EstimationInputs:
    """Images of the split and the targets (``init_poses`` wins over ``detections``)."""
    root = Path(root)
    if not (root / "dataset.json").is_file():
        raise PoseInputError(f"{root / 'dataset.json'}: no dataset index here (build the dataset first)")
    object_ids = dataset_object_ids(root)
    images = load_split_images(root, split)
    if init_poses is not None:
        targets = read_init_poses(init_poses, images, object_ids, split)
    elif detections == "gt":
        targets = gt_targets(images)
    else:
        targets = read_detections(detections, images, object_ids, split)
    return EstimationInputs(images, targets, object_ids)
