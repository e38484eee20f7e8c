"""NeRF capture folders in the instant-ngp / nerfstudio ``transforms.json`` format (DESIGN §4).

Writers build plain dicts (pure numpy, no bpy) so the Blender job and the tests share them;
``load_capture`` reads a folder back into OpenCV camera-to-world poses and our K convention.
Extra keys of ours sit under the single key ``"nerfpose"`` (top level and per frame), which
both readers ignore.

Depth is written twice per view: ``depth/<i>.exr`` (float32 planar metres, exact; what our
own readers use, named per frame by ``nerfpose.depth_exr``) and ``depth/<i>.png`` (uint16
planar millimetres, 1 mm steps, 0 = no depth), the form other tools read with their default
settings: nerfstudio's ``depth_file_path`` (value x ``depth_unit_scale_factor`` 1e-3 = metres)
and instant-ngp's ``depth_path`` with the top-level ``integer_depth_scale`` (value x 1e-3 =
metres, the unit of ``transform_matrix``).

``transforms_<split>.json`` follow the Blender synthetic convention instead: ``file_path``
without its extension (nerfstudio's ``blender-data`` parser appends ``.png``; instant-ngp
tries the image extensions) and ``camera_angle_x``; the full intrinsics stay in them too.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..geometry import cv_to_gl, gl_to_cv
from ..geometry.camera import fov_from_intrinsics
from .images import DEPTH_PNG_M_PER_UNIT

EXTRA_KEY = "nerfpose"
SPLITS = ("train", "val", "test")


def frame_names(index: int) -> dict[str, str]:
    """Relative paths of one view's files as ``transforms.json`` names them (extensions included).

    ``depth_file_path`` (nerfstudio) and ``depth_path`` (instant-ngp) are the same 16-bit
    millimetre PNG; the exact float EXR is :func:`depth_exr_name`.
    """
    stem = f"{index:04d}"
    return {"file_path": f"images/{stem}.png", "depth_file_path": f"depth/{stem}.png", "depth_path": f"depth/{stem}.png",
            "mask_path": f"masks/{stem}.png"}


def depth_exr_name(index: int) -> str:
    """Relative path of one view's float32 planar-metres depth EXR (our readers' depth)."""
    return f"depth/{index:04d}.exr"


def blender_file_path(file_path: str) -> str:
    """``images/0002.png`` -> ``images/0002``: the Blender synthetic convention (no extension)."""
    stem, dot, _ = file_path.rpartition(".")
    return stem if dot else file_path


def ngp_scale_and_aabb(crop_radius_m: float, room_half_size_m: float) -> tuple[float, int]:
    """instant-ngp ``scale`` (metres -> its units) and ``aabb_scale`` for a capture.

    The crop box (radius ``crop_radius_m`` about the origin) maps into instant-ngp's unit
    cube, and ``aabb_scale`` (a power of two, at most 128) is large enough to hold the room,
    so instant-ngp loads the file unchanged and still trains in the object's frame.
    """
    scale = 0.5 / crop_radius_m
    needed = 2.0 * room_half_size_m * scale
    aabb = 1
    while aabb < needed and aabb < 128:
        aabb *= 2
    return scale, aabb


def _matrix(T: np.ndarray) -> list[list[float]]:
    return [[float(v) for v in row] for row in np.asarray(T, dtype=np.float64)]


def build_transforms(
    K: np.ndarray,
    width: int,
    height: int,
    poses_world_cam_cv: list[np.ndarray],
    frame_extras: list[dict],
    splits: dict[str, list[int]],
    extra: dict,
    ngp_scale: float,
    aabb_scale: int,
) -> dict[str, dict]:
    """All transforms files of a capture: ``{"transforms.json": {...}, "transforms_train.json": ...}``.

    poses_world_cam_cv: camera-to-world poses, OpenCV; written as OpenGL ``transform_matrix``.
    """
    fov_x, fov_y = fov_from_intrinsics(K, width, height)
    header = {
        "camera_model": "OPENCV",
        "fl_x": float(K[0, 0]), "fl_y": float(K[1, 1]),
        "cx": float(K[0, 2]), "cy": float(K[1, 2]),
        "w": int(width), "h": int(height),
        "camera_angle_x": fov_x, "camera_angle_y": fov_y,
        "k1": 0.0, "k2": 0.0, "p1": 0.0, "p2": 0.0,
        "aabb_scale": int(aabb_scale),
        "scale": float(ngp_scale),
        "offset": [0.5, 0.5, 0.5],
        # instant-ngp: depth_path value x integer_depth_scale = the unit of transform_matrix (m).
        "integer_depth_scale": DEPTH_PNG_M_PER_UNIT,
    }
    frames = []
    for i, (T, fx) in enumerate(zip(poses_world_cam_cv, frame_extras)):
        frames.append({**frame_names(i), "transform_matrix": _matrix(cv_to_gl(T)),
                       EXTRA_KEY: {**fx, "depth_exr": depth_exr_name(i)}})
    split_files = {s: [frames[i]["file_path"] for i in splits[s]] for s in SPLITS}
    files = {
        "transforms.json": {
            **header,
            **{f"{s}_filenames": split_files[s] for s in SPLITS},
            EXTRA_KEY: extra,
            "frames": frames,
        }
    }
    for s in SPLITS:
        blender_frames = [{**frames[i], "file_path": blender_file_path(frames[i]["file_path"])} for i in splits[s]]
        files[f"transforms_{s}.json"] = {**header, EXTRA_KEY: {**extra, "split": s}, "frames": blender_frames}
    return files


def write_json(path: str | Path, data: dict) -> None:
    """Deterministic JSON (stable key order by construction, 2-space indent, trailing newline)."""
    Path(path).write_text(json.dumps(data, indent=2) + "\n")


@dataclass
class CaptureFrame:
    index: int
    image_path: Path
    depth_path: Path  # float32 planar metres (EXR)
    mask_path: Path
    T_world_cam: np.ndarray  # OpenCV camera-to-world, metres
    extra: dict
    depth_png_path: Path | None = None  # uint16 millimetres, for other tools


@dataclass
class Capture:
    root: Path
    K: np.ndarray  # our convention: pixel centres at i + 0.5
    width: int
    height: int
    frames: list[CaptureFrame]
    splits: dict[str, list[int]]
    extra: dict

    def split_frames(self, split: str) -> list[CaptureFrame]:
        return [self.frames[i] for i in self.splits[split]]


def load_capture(root: str | Path) -> Capture:
    """Read ``transforms.json`` of a capture folder back into numpy (OpenCV poses)."""
    root = Path(root)
    path = root / "transforms.json"
    try:
        data = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise ValueError(f"{path}: cannot read capture transforms ({exc})") from exc
    K = np.array([[data["fl_x"], 0.0, data["cx"]], [0.0, data["fl_y"], data["cy"]], [0.0, 0.0, 1.0]])
    frames = []
    by_file = {}
    for i, fr in enumerate(data["frames"]):
        T = gl_to_cv(np.array(fr["transform_matrix"], dtype=np.float64))
        extra = fr.get(EXTRA_KEY, {})
        # Captures written before the millimetre PNG existed name the EXR in depth_file_path.
        exr = extra.get("depth_exr", fr["depth_file_path"])
        png = fr.get("depth_path")
        frames.append(CaptureFrame(i, root / fr["file_path"], root / exr, root / fr["mask_path"], T, extra,
                                   root / png if png else None))
        by_file[fr["file_path"]] = i
    splits = {s: [by_file[f] for f in data.get(f"{s}_filenames", [])] for s in SPLITS}
    return Capture(root, K, int(data["w"]), int(data["h"]), frames, splits, data.get(EXTRA_KEY, {}))


def crop_box_radius(box_min: np.ndarray, box_max: np.ndarray) -> float:
    """Largest distance from the origin to a corner of an axis-aligned box (metres)."""
    corners = np.array([[x, y, z] for x in (box_min[0], box_max[0]) for y in (box_min[1], box_max[1]) for z in (box_min[2], box_max[2])])
    return float(np.max(np.linalg.norm(corners, axis=1)))


