"""Speed of the pose stage's renderers on the coarse stage's workload: 104 hypotheses in one
``render_batch`` call at the CPU crop size (64 x 48 by default).

The workload is the real one: a 2D box in a 640 x 480 image, its crop camera K'
(``crops.crop_cameras``), the 104 coarse rotations with their box-fitted initial poses
(``hypotheses``), every hypothesis rendered *at* K'. Prints, per renderer, the best and median
wall seconds of ``--repeats`` calls, the best CPU seconds (robust to other jobs on a shared
machine) and, for the NeRF, the samples evaluated per ray.

NeRF: ``--checkpoint CKPT``, or (default) one trained here for ``--train-seconds`` on the
object's capture (object mode, the default preset), so the occupancy grid and early
termination are in the state a trained model has.

Run: ``OMP_NUM_THREADS=1 .venv/bin/python benchmarks/pose_render.py [--dataset OUT]
[--object 1] [--checkpoint CKPT | --train-seconds 20 | --train-steps N] [--threads 1] [--size 64x48]
[--repeats 5] [--device cpu]``. Without ``--dataset`` it uses build/default when built, else
builds manifests/smoke.yaml into a temporary folder first (~1 min).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from nerfpose.data import DatasetIndex, load_views  # noqa: E402
from nerfpose.geometry import intrinsics_from_fov  # noqa: E402
from nerfpose.nerf import NerfRenderer, NerfTrainer, default_config, load_model  # noqa: E402
from nerfpose.pose.crops import crop_cameras  # noqa: E402
from nerfpose.pose.hypotheses import coarse_rotations, initial_poses  # noqa: E402
from nerfpose.pose.renderers import load_renderers  # noqa: E402


def coarse_workload(points: np.ndarray, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """(K' (3, 3), T_cam_obj (104, 4, 4)): the coarse stage's renders for a box in a VGA image."""
    K = intrinsics_from_fov(640, 480, 60.0)
    box = np.array([300.0, 200.0, 380.0, 290.0])
    K_crop = crop_cameras(K, box[None], width, height)[0]
    return K_crop, initial_poses(coarse_rotations(), K, box, points)


def timed(fn, repeats: int) -> dict[str, float]:
    """Best and median wall seconds, and the best CPU seconds of this process (with one torch
    thread the CPU time is what a call costs on an idle core; wall time also counts the other
    jobs sharing the machine)."""
    wall, cpu = [], []
    for _ in range(repeats):
        w0, c0 = time.perf_counter(), time.process_time()
        fn()
        wall.append(time.perf_counter() - w0)
        cpu.append(time.process_time() - c0)
    return {"best": min(wall), "median": statistics.median(wall), "cpu": min(cpu)}


def dataset_root(arg: str | None) -> Path:
    if arg:
        return Path(arg)
    if (REPO / "build" / "default" / "dataset.json").is_file():
        return REPO / "build" / "default"
    from nerfpose.farm.build import build

    out = Path(tempfile.mkdtemp(prefix="pose_render_")) / "smoke"
    print(f"building manifests/smoke.yaml into {out} ...", flush=True)
    if build(REPO / "manifests" / "smoke.yaml", out, workers=1, progress=False) != 0:
        raise SystemExit("smoke build failed")
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--dataset", default=None)
    ap.add_argument("--object", type=int, default=1)
    ap.add_argument("--checkpoint", default=None, help="NeRF checkpoint (default: train one here)")
    ap.add_argument("--train-seconds", type=float, default=20.0)
    ap.add_argument("--train-steps", type=int, default=None, help="train this many steps instead (overrides seconds)")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--size", default="64x48", help="crop size WxH")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--device", default="cpu")
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    w, h = (int(v) for v in args.size.lower().split("x"))
    root = dataset_root(args.dataset)

    mesh = load_renderers(root, "mesh", [args.object])[args.object]
    K_crop, T = coarse_workload(np.asarray(mesh.mesh.vertices), w, h)
    n = len(T)
    out = mesh.render_batch(K_crop, T, w, h)
    coverage = float(out["alpha"].mean())
    t = timed(lambda: mesh.render_batch(K_crop, T, w, h), args.repeats)
    print(f"dataset {root}, object {args.object}, {n} hypotheses at {w}x{h}, torch threads {args.threads}, "
          f"object covers {100 * coverage:.0f} % of the crop")
    print(f"mesh ({mesh.backend}): per render_batch wall best {t['best']:.4f} s, median {t['median']:.4f} s; "
          f"CPU {t['cpu']:.4f} s ({n * w * h / t['cpu'] / 1e6:.2f} M rays per CPU second)")

    if args.checkpoint:
        model = load_model(args.checkpoint, device=args.device)
        trained = f"checkpoint {args.checkpoint}"
    else:
        index = DatasetIndex.load(root)
        trainer = NerfTrainer(default_config("object"), load_views(index, args.object, "train", load_depth=False),
                              None, device=args.device)
        if args.train_steps:
            trainer.train(steps=args.train_steps, progress=False)
        else:
            trainer.train(seconds=args.train_seconds, progress=False)
        model, trained = trainer.model, f"trained here: {trainer.step} steps, {trainer.train_seconds:.1f} s"
    nerf = NerfRenderer(model, samples_per_pixel=1)
    nerf.render_batch(K_crop, T, w, h)
    t = timed(lambda: nerf.render_batch(K_crop, T, w, h), args.repeats)
    st = nerf.last_stats
    print(f"nerf ({trained}; {args.device}, 1 spp): per render_batch wall best {t['best']:.3f} s, "
          f"median {t['median']:.3f} s; CPU {t['cpu']:.3f} s; {st['samples_per_ray']:.2f} samples/ray "
          f"({st['samples'] / t['cpu'] / 1e6:.2f} M samples per CPU second)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
