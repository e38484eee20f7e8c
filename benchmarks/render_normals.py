"""How well the NeRF renderer's normals (from its depth, ``nerfpose.pose.render_input``) agree
with the mesh renderer's, and their silhouettes, at the crop cameras the refiner sees.

For the first ``--views`` annotated instances of each object in ``--split`` (ground-truth pose,
crop camera from the visible box, 64 x 48 by default) both renderers render the object; per
object it prints the silhouette IoU (alpha > 0.5), the pixels where both have a normal, the
angle between the two normals there (median, 75th and 90th percentile, degrees) and the NeRF's
milliseconds per view. The mesh's normals are exact up to the depth-derived definition (the
pose tests check them against spheres, boxes and planes), so the angle is the NeRF's error.

Run: ``OMP_NUM_THREADS=1 .venv/bin/python benchmarks/render_normals.py --dataset build/default
[--split test] [--views 12] [--size 64x48] [--nerf-root DIR]`` (needs the dataset's NeRFs).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from nerfpose.pose.crops import crop_cameras  # noqa: E402
from nerfpose.pose.render_input import depth_normals  # noqa: E402
from nerfpose.pose.renderers import load_renderers  # noqa: E402
from nerfpose.pose.samples import PoseObjectSamples  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--dataset", default="build/default")
    ap.add_argument("--split", default="test")
    ap.add_argument("--views", type=int, default=12, help="instances per object (default 12)")
    ap.add_argument("--size", default="64x48", help="crop W x H (default 64x48)")
    ap.add_argument("--nerf-root", default=None)
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    w, h = (int(v) for v in args.size.lower().split("x"))
    samples = PoseObjectSamples(args.dataset, split=args.split)
    mesh = load_renderers(args.dataset, "mesh", obj_ids=samples.obj_ids)
    nerf = load_renderers(args.dataset, "nerf", obj_ids=samples.obj_ids, nerf_root=args.nerf_root, device="cpu")
    by_object: dict[int, list] = {}
    for item in samples.items:
        by_object.setdefault(item.obj_id, []).append(item)
    print("| object | views | silhouette IoU | pixels with both normals | angle median / p75 / p90 (deg) | NeRF ms/view |")
    print("|---|---|---|---|---|---|")
    for obj_id, items in sorted(by_object.items()):
        items = items[:args.views]
        K = crop_cameras(np.stack([i.K for i in items]), np.stack([i.box for i in items]), w, h, 1.4)
        T = np.stack([i.T_cam_obj for i in items])
        m = mesh[obj_id].render_batch(K, T, w, h)
        t0 = time.perf_counter()
        n = nerf[obj_id].render_batch(K, T, w, h)
        ms = 1e3 * (time.perf_counter() - t0) / len(items)
        nm, nn = depth_normals(m["depth"], K), depth_normals(n["depth"], K)
        both = (np.linalg.norm(nm, axis=-1) > 0) & (np.linalg.norm(nn, axis=-1) > 0)
        angle = np.degrees(np.arccos(np.clip(np.einsum("...i,...i->...", nm, nn)[both], -1.0, 1.0)))
        a, b = m["alpha"] > 0.5, n["alpha"] > 0.5
        iou = (a & b).sum() / max(1, (a | b).sum())
        p = np.percentile(angle, [50, 75, 90]) if angle.size else [float("nan")] * 3
        print(f"| {obj_id} | {len(items)} | {iou:.3f} | {int(both.sum())} | {p[0]:.1f} / {p[1]:.1f} / {p[2]:.1f} | {ms:.0f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
