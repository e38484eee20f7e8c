"""The refiner's one-step response to pure perturbations, per object: which parts of a pose it reads.

Benchmark (a) reports the medians of a pose error that mixes rotation, image-plane offset and
depth. This one takes the ground-truth pose of each clean instance (``visib_fract`` >= 0.9 and
the model's projected box inside the image) and perturbs one part at a time, at half and once
(a)'s noise in each sign: the depth ratio by +-2.5 % and +-5 % (along the ray, so the origin's
image position stays), the origin's image position x/z, y/z by the angle of +-0.5 cm and +-1 cm
at its depth, and the rotation by +-7.5 deg and +-15 deg about the camera's x, y and z axes
(about the object origin). One refiner iteration from each, then per object and part the
**gain**: the least-squares slope of the correction applied against the correction needed
(1: read and corrected in one step; 0: ignored; above 1: over-corrected), and the correlation of
the two. Corrections are compared in the perturbed coordinate: log depth ratio, x/z or y/z, and
the rotation vector's component along the axis turned about (degrees), with the needed rotation
taken to the ground truth's nearest symmetric copy, so a turn about a body of revolution's own
axis needs (and is scored for) nothing.

``--depth-jitter DEG M`` measures the depth row with the rest of the pose off, as after a refiner's
first iterations: before each depth perturbation the rotation and the image-plane offset are
drawn as training perturbs them (std DEG per Euler axis, M metres in x and y), two draws per
depth ratio. A network that reads depth only when all else is right loses its gain here.
``--parts`` measures only the parts named (e.g. ``depth``).

Run: ``OMP_NUM_THREADS=1 .venv/bin/python benchmarks/pose_response.py --dataset build/default
--refiner RUN [--renderer mesh|nerf] [--nerf-root DIR] [--split test] [--scenes ID ...]
[--instances 40] [--parts depth,x,...] [--depth-jitter DEG M] [--out benchmarks/out/pose_response.json]``. Prints a Markdown table and writes
the JSON.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch
from PIL import Image

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from nerfpose.eval.symmetries import rotation_about_axis  # noqa: E402
from nerfpose.formats.bop_read import read_model_points, read_models_info  # noqa: E402
from nerfpose.pose.checkpoint import load_pose_checkpoint  # noqa: E402
from nerfpose.pose.crops import project_boxes  # noqa: E402
from nerfpose.pose.detections import load_inputs  # noqa: E402
from nerfpose.pose.errors import PoseInputError  # noqa: E402
from nerfpose.pose.estimation import PoseEstimator  # noqa: E402
from nerfpose.pose.renderers import load_renderers  # noqa: E402
from nerfpose.pose.samples import symmetry_matrices  # noqa: E402
from nerfpose.pose.training import perturb_poses  # noqa: E402

PARTS = ("depth", "x", "y", "rot_x", "rot_y", "rot_z")
DEPTH_RATIOS = (-0.05, -0.025, 0.025, 0.05)     # (a)'s 5 % depth std, half and once, both signs
SHIFTS_M = (-0.01, -0.005, 0.005, 0.01)         # (a)'s 1 cm image-plane std
ANGLES_DEG = (-15.0, -7.5, 7.5, 15.0)           # (a)'s 15 deg per-axis std
JITTER_DRAWS = 2                                # --depth-jitter: rotation/xy draws per depth ratio


def axis_rotation(axis: int, deg: float) -> np.ndarray:
    """(3, 3) rotation by ``deg`` about camera axis 0, 1 or 2 (right-handed)."""
    return rotation_about_axis(np.radians(deg), np.eye(3)[axis])


def rotation_vector_deg(R: np.ndarray) -> np.ndarray:
    """Axis times angle (degrees) of a rotation matrix (angles below 180 deg)."""
    cos = np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)
    angle = np.arccos(cos)
    if angle < 1e-9:
        return np.zeros(3)
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]]) / (2.0 * np.sin(angle))
    return np.degrees(angle) * w


def perturbed(T_gt: np.ndarray, part: str, amount: float) -> np.ndarray:
    """The ground-truth pose with one part moved by ``amount`` (ratio, metres or degrees)."""
    T = T_gt.copy()
    if part == "depth":
        T[:3, 3] *= np.exp(amount)
    elif part in ("x", "y"):
        T[{"x": 0, "y": 1}[part], 3] += amount
    else:
        T[:3, :3] = axis_rotation(int("xyz".index(part[-1])), amount) @ T_gt[:3, :3]
    return T


def needed_and_applied(T_gt: np.ndarray, T0: np.ndarray, T1: np.ndarray, part: str, syms: np.ndarray) -> tuple[float, float]:
    """(correction needed, correction applied) from T0 in ``part``'s coordinate."""
    if part == "depth":
        return float(np.log(T_gt[2, 3] / T0[2, 3])), float(np.log(T1[2, 3] / T0[2, 3]))
    if part in ("x", "y"):
        k = {"x": 0, "y": 1}[part]
        u = lambda T: T[k, 3] / T[2, 3]  # noqa: E731 (the image-plane coordinate, at unit focal length)
        return u(T_gt) - u(T0), u(T1) - u(T0)
    axis = int("xyz".index(part[-1]))
    G = T_gt[:3, :3][None] @ syms[:, :3, :3]                      # equivalent ground truths
    cos = (np.einsum("ij,sij->s", T0[:3, :3], G) - 1.0) / 2.0
    nearest = G[int(np.argmax(cos))]
    need = rotation_vector_deg(nearest @ T0[:3, :3].T)[axis]
    applied = rotation_vector_deg(T1[:3, :3] @ T0[:3, :3].T)[axis]
    return float(need), float(applied)


def clean_targets(inputs, points: dict, scene_ids: set[int] | None, per_object: int) -> list:
    """(image record, gt) of fully visible, uncut instances, at most ``per_object`` per object."""
    out, count = [], {}
    for (sid, iid), rec in sorted(inputs.images.items()):
        if scene_ids is not None and sid not in scene_ids:
            continue
        w, h = Image.open(rec.rgb_path).size
        for g in rec.gt:
            if g.visib_fract < 0.9 or g.obj_id not in points or count.get(g.obj_id, 0) >= per_object:
                continue
            try:
                b = project_boxes(rec.K, g.T_cam_obj[None], points[g.obj_id])[0]
            except ValueError:
                continue
            if b[0] < 0 or b[1] < 0 or b[2] > w or b[3] > h:
                continue
            out.append((rec, g))
            count[g.obj_id] = count.get(g.obj_id, 0) + 1
    return out


def gains(rows: list[tuple[float, float]]) -> dict:
    a = np.asarray(rows)
    need, applied = a[:, 0], a[:, 1]
    denom = float(np.sum(need * need))
    corr = float(np.corrcoef(need, applied)[0, 1]) if np.std(need) > 0 and np.std(applied) > 0 else float("nan")
    return {"n": len(a), "gain": round(float(np.sum(need * applied)) / denom, 3) if denom > 0 else None,
            "corr": round(corr, 3)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--dataset", default=str(REPO / "build" / "default"))
    ap.add_argument("--refiner", required=True, metavar="RUN")
    ap.add_argument("--renderer", default="mesh", choices=("mesh", "nerf"))
    ap.add_argument("--nerf-root", default=None, metavar="DIR")
    ap.add_argument("--split", default="test")
    ap.add_argument("--scenes", type=int, nargs="+", default=None, metavar="ID")
    ap.add_argument("--instances", type=int, default=40, help="clean instances per object (default 40)")
    ap.add_argument("--parts", default=",".join(PARTS), help=f"comma list of {', '.join(PARTS)} (default all)")
    ap.add_argument("--depth-jitter", type=float, nargs=2, default=None, metavar=("DEG", "M"),
                    help="measure depth with the rotation and xy drawn off the truth by these stds")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--out", default=str(REPO / "benchmarks" / "out" / "pose_response.json"))
    args = ap.parse_args(argv)
    parts = [p for p in PARTS if p in args.parts.split(",")]
    unknown = sorted(set(args.parts.split(",")) - set(PARTS))
    if unknown or not parts:
        ap.error(f"--parts {args.parts!r}: expected a comma list of {', '.join(PARTS)}")
    if args.depth_jitter is not None and not all(np.isfinite(v) and v >= 0 for v in args.depth_jitter):
        ap.error(f"--depth-jitter {args.depth_jitter}: expected two finite stds >= 0 (degrees, metres)")
    torch.set_num_threads(args.threads)
    try:
        inputs = load_inputs(args.dataset, args.split)
        info = read_models_info(args.dataset)
        obj_ids = sorted({g.obj_id for r in inputs.images.values() for g in r.gt})
        points = {o: read_model_points(args.dataset, o) for o in obj_ids}
        syms = {o: symmetry_matrices(info[o], 0.01) for o in obj_ids}
        renderers = load_renderers(args.dataset, args.renderer, obj_ids, nerf_root=args.nerf_root, device=args.device)
        refiner = load_pose_checkpoint(args.refiner, args.device, head="refiner")
    except PoseInputError as exc:
        print(f"benchmarks/pose_response.py: {' '.join(str(exc).split())}", file=sys.stderr)
        return 2
    estimator = PoseEstimator(None, refiner, renderers, iterations=1, points=points)
    targets = clean_targets(inputs, points, None if args.scenes is None else set(args.scenes), args.instances)
    if not targets:
        print(f"benchmarks/pose_response.py: no instance with visib_fract >= 0.9 inside the image in {args.split}",
              file=sys.stderr)
        return 2
    rows: dict[int, dict[str, list]] = {}
    instances: dict[int, int] = {}
    jitter_rng = np.random.default_rng(0)
    amounts = {"depth": DEPTH_RATIOS, "x": SHIFTS_M, "y": SHIFTS_M}
    rgb_path = rgb = None
    for rec, g in targets:  # in image order: decode each image once
        if rec.rgb_path != rgb_path:
            rgb_path, rgb = rec.rgb_path, np.asarray(Image.open(rec.rgb_path).convert("RGB"))
        instances[g.obj_id] = instances.get(g.obj_id, 0) + 1
        for part in parts:
            for amount in amounts.get(part, ANGLES_DEG):
                starts = [g.T_cam_obj]
                if part == "depth" and args.depth_jitter is not None:
                    starts = perturb_poses(np.repeat(g.T_cam_obj[None], JITTER_DRAWS, axis=0), jitter_rng,
                                           args.depth_jitter[0], args.depth_jitter[1], 0.0)
                for T_start in starts:
                    T0 = perturbed(T_start, part, amount)
                    T1, _ = estimator.refine(rgb, rec.K, g.obj_id, T0, iterations=1)
                    rows.setdefault(g.obj_id, {}).setdefault(part, []).append(
                        needed_and_applied(g.T_cam_obj, T0, T1, part, syms[g.obj_id]))
    result = {"dataset": args.dataset, "split": args.split, "scenes": args.scenes, "renderer": args.renderer,
              "refiner": args.refiner, "depth_jitter": args.depth_jitter,
              "objects": {str(o): {"instances": instances[o], **{part: gains(p[part]) for part in parts}}
                          for o, p in sorted(rows.items())}}
    jitter = ("" if args.depth_jitter is None else
              f"; depth with rotation and xy jittered by {args.depth_jitter[0]:g} deg / {args.depth_jitter[1]:g} m")
    lines = [f"Refiner one-step gain (correlation) per part, {args.renderer} renderer, {args.split}{jitter}: "
             "1 = corrected in one step, 0 = ignored", "",
             "| object | instances | " + " | ".join(parts) + " |", "|---|---|" + "---|" * len(parts)]
    for o, r in result["objects"].items():
        cells = [f"{r[p]['gain']:.2f} ({r[p]['corr']:.2f})" if r[p]["gain"] is not None else "-" for p in parts]
        lines.append(f"| {o} | {r['instances']} | " + " | ".join(cells) + " |")
    md = "\n".join(lines) + "\n"
    print(md)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=1) + "\n")
    out.with_suffix(".md").write_text(md)
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
