"""``nerfpose dataset stats OUT``: is a built dataset fit for training? Figures per split.

Read through the index only (``dataset.json`` and its JSONL records), never by walking
folders: per BOP scene split (``train_pbr``, ``test``, ...) the distribution of object box
sizes in pixels, visible fractions, saturated and black pixel fractions, mean pixel value
and luma, visible objects per image, and pose coverage (the camera's elevation and azimuth
in each object's frame); the NeRF captures get the image figures as one more row, so the
scenes' exposure can be compared with theirs. Colour images may be PNG or JPEG.

Definitions (the same as the scene job's exposure rule, ``nerfpose.farm.exposure``): a
pixel is saturated when any channel is >= 254 and black when every channel is <= 2; the
mean value is over all pixels and channels (0..255). An instance counts as visible when its
``visib_fract`` >= 0.1; its box side is the longer side of ``bbox_visib`` in pixels
(BOP's ``w``/``h`` + 1: the boxes hold pixel indices, ``x .. x + w``).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from PIL import Image

from .exposure import black_fraction, mean_luma, mean_value, saturated_fraction
from .index import load_index

VISIBLE_FRACT = 0.1
CAPTURES = "captures"  # the row of the NeRF capture images
AZIMUTH_BINS, ELEVATION_BINS = 12, 6  # pose coverage: equal-area cells (uniform in sin(elevation))


@dataclass
class SplitStats:
    """Per-image and per-instance values of one split (arrays), and its summary."""

    name: str
    saturated: list[float] = field(default_factory=list)
    black: list[float] = field(default_factory=list)
    mean_value: list[float] = field(default_factory=list)
    luma: list[float] = field(default_factory=list)
    objects_per_image: list[int] = field(default_factory=list)
    visib_fract: list[float] = field(default_factory=list)  # every annotated instance
    box_side_px: list[int] = field(default_factory=list)  # visible instances
    elevation_deg: list[float] = field(default_factory=list)  # visible instances, camera in the object frame
    azimuth_deg: list[float] = field(default_factory=list)
    images_only: bool = False  # the captures row: no instances

    def add_image(self, rgb: np.ndarray) -> None:
        self.saturated.append(saturated_fraction(rgb))
        self.black.append(black_fraction(rgb))
        self.mean_value.append(mean_value(rgb))
        self.luma.append(mean_luma(rgb))

    def summary(self, min_box_px: int) -> dict:
        s = {"split": self.name, "images": len(self.mean_value)}
        if not s["images"]:
            return s
        s.update({"saturated_mean": float(np.mean(self.saturated)), "saturated_max": float(np.max(self.saturated)),
                  "black_mean": float(np.mean(self.black)), "black_max": float(np.max(self.black)),
                  "mean_value_min": float(np.min(self.mean_value)), "mean_value_mean": float(np.mean(self.mean_value)),
                  "mean_value_max": float(np.max(self.mean_value)), "luma_mean": float(np.mean(self.luma))})
        if self.images_only:
            return s
        box = np.asarray(self.box_side_px, dtype=np.float64)
        s.update({"instances": len(self.visib_fract), "visible_instances": len(box),
                  "visib_fract_median": float(np.median(self.visib_fract)) if self.visib_fract else None,
                  "objects_per_image_mean": float(np.mean(self.objects_per_image)),
                  "box_side_px_p10": float(np.percentile(box, 10)) if len(box) else None,
                  "box_side_px_median": float(np.median(box)) if len(box) else None,
                  "box_side_px_p90": float(np.percentile(box, 90)) if len(box) else None,
                  "min_box_px": min_box_px,
                  "box_at_least_min": float(np.mean(box >= min_box_px)) if len(box) else None,
                  "pose_coverage": pose_coverage(self.elevation_deg, self.azimuth_deg)})
        return s


def camera_in_object(T_cam_obj: np.ndarray) -> tuple[float, float]:
    """(elevation, azimuth) in degrees of the camera centre seen from the object's origin, in its frame."""
    T = np.asarray(T_cam_obj, dtype=np.float64)
    c = -T[:3, :3].T @ T[:3, 3]  # camera centre in the object frame
    r = float(np.linalg.norm(c))
    return math.degrees(math.asin(max(-1.0, min(1.0, c[2] / r)))), math.degrees(math.atan2(c[1], c[0]))


def pose_cell(elevation_deg: float, azimuth_deg: float) -> tuple[int, int]:
    """The equal-area cell (row by sin(elevation), column by azimuth) a viewing direction falls in."""
    row = min(ELEVATION_BINS - 1, int((math.sin(math.radians(elevation_deg)) + 1.0) / 2.0 * ELEVATION_BINS))
    col = min(AZIMUTH_BINS - 1, int((azimuth_deg % 360.0) / 360.0 * AZIMUTH_BINS))
    return row, col


def pose_coverage(elevation_deg: list[float], azimuth_deg: list[float]) -> float:
    """Fraction of the sphere's equal-area cells that hold at least one viewing direction."""
    cells = {pose_cell(e, a) for e, a in zip(elevation_deg, azimuth_deg)}
    return len(cells) / (AZIMUTH_BINS * ELEVATION_BINS)


def _read_rgb(path: Path) -> np.ndarray:
    try:
        with Image.open(path) as im:
            return np.asarray(im.convert("RGB"))
    except OSError as exc:
        raise FileNotFoundError(f"{path}: cannot read the image the index lists ({exc})") from exc


def _records(out_root: Path, index: dict, name: str) -> list[dict]:
    entry = index.get("records", {}).get(name)
    if entry is None:
        return []
    path = out_root / entry["path"]
    try:
        return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
    except OSError as exc:
        raise FileNotFoundError(f"{path}: the index lists these records but they cannot be read ({exc.strerror})") from exc


def dataset_stats(out_root: str | Path, captures: bool = True) -> dict[str, SplitStats]:
    """Split name -> its values, scene splits in name order, then the captures (when asked and present)."""
    out_root = Path(out_root)
    index = load_index(out_root)
    splits: dict[str, SplitStats] = {}
    for rec in _records(out_root, index, "scene_images"):
        name = rec.get("split") or Path(rec["rgb"]).parts[0]
        st = splits.setdefault(name, SplitStats(name))
        st.add_image(_read_rgb(out_root / rec["rgb"]))
        visible = 0
        for obj in rec["objects"]:
            vf = obj.get("visib_fract")
            if vf is None:
                continue
            st.visib_fract.append(float(vf))
            if vf < VISIBLE_FRACT:
                continue
            visible += 1
            _, _, w, h = obj["bbox_visib"]
            st.box_side_px.append(int(max(w, h)) + 1)
            el, az = camera_in_object(np.array(obj["T_cam_obj"]))
            st.elevation_deg.append(el)
            st.azimuth_deg.append(az)
        st.objects_per_image.append(visible)
    out = {k: splits[k] for k in sorted(splits)}
    if captures:
        frames = _records(out_root, index, "nerf_frames")
        if frames:
            st = SplitStats(CAPTURES, images_only=True)
            for fr in frames:
                st.add_image(_read_rgb(out_root / fr["image"]))
            out[CAPTURES] = st
    if not out:
        raise ValueError(f"{out_root / 'dataset.json'}: the index lists no scene images and no capture frames")
    return out


def _fmt(v, spec: str, scale: float = 1.0) -> str:
    return "-" if v is None else format(v * scale, spec)


def format_table(summaries: list[dict]) -> str:
    """The summaries as a fixed-width text table (percentages for fractions)."""
    head = (f"{'split':<10} {'images':>6} {'inst':>5} {'box px p10/med/p90':>19} {'>=min':>6} {'visib':>6} "
            f"{'sat% mean/max':>14} {'black% mean/max':>16} {'value min/mean/max':>19} {'luma':>6} {'obj/img':>7} {'poses':>6}")
    lines = [head]
    for s in summaries:
        if not s["images"]:
            continue
        box = ("-" if s.get("box_side_px_median") is None else
               f"{s['box_side_px_p10']:.0f}/{s['box_side_px_median']:.0f}/{s['box_side_px_p90']:.0f}")
        sat = f"{_fmt(s['saturated_mean'], '.2f', 100)}/{_fmt(s['saturated_max'], '.2f', 100)}"
        black = f"{_fmt(s['black_mean'], '.2f', 100)}/{_fmt(s['black_max'], '.2f', 100)}"
        value = f"{s['mean_value_min']:.1f}/{s['mean_value_mean']:.1f}/{s['mean_value_max']:.1f}"
        lines.append(
            f"{s['split']:<10} {s['images']:>6} {s.get('visible_instances', '-'):>5} {box:>19} "
            f"{_fmt(s.get('box_at_least_min'), '.1%'):>6} {_fmt(s.get('visib_fract_median'), '.2f'):>6} "
            f"{sat:>14} {black:>16} {value:>19} {s['luma_mean']:>6.1f} "
            f"{_fmt(s.get('objects_per_image_mean'), '.2f'):>7} {_fmt(s.get('pose_coverage'), '.0%'):>6}")
    min_box = next((s["min_box_px"] for s in summaries if "min_box_px" in s), None)
    lines.append(f"inst: instances with visib_fract >= {VISIBLE_FRACT}; box: longer side of bbox_visib; "
                 f">=min: share of them with a box side >= {min_box} px; visib: median visib_fract of all instances; "
                 f"sat: any channel >= 254; black: all channels <= 2; value: mean 8-bit value per image; "
                 f"obj/img: visible instances per image; poses: share of {AZIMUTH_BINS}x{ELEVATION_BINS} equal-area "
                 f"viewing-direction cells covered")
    return "\n".join(lines)
