"""Seconds per pose-training step, split into render / network / other (crops, box fitting).

    .venv/bin/python benchmarks/pose_train_speed.py --dataset OUT [--renderers mesh nerf]
        [--backbones resnet18 narrow] [--threads 1 2] [--stages refiner coarse]
        [--crop 64 48] [--batch-size 16] [--steps 3] [--json FILE]

One warm-up step, then the mean of ``--steps`` steps per configuration: wall-clock seconds split
into render / network / other, and the process's CPU seconds (all threads together) per step and
for render and network: on a shared machine the wall clock includes waiting for a core. The NeRF renderer needs
OUT/nerf/obj_<id>/checkpoint.pt (``nerfpose nerf train``) for every object of the split; the coarse
stage's render cache is off here so the figure is the cost of fresh renders.
"""

from __future__ import annotations

import argparse
import json
import time

import torch


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--dataset", required=True)
    ap.add_argument("--split", default="train_pbr")
    ap.add_argument("--renderers", nargs="+", default=["mesh", "nerf"])
    ap.add_argument("--backbones", nargs="+", default=["resnet18", "narrow"])
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--stages", nargs="+", default=["refiner", "coarse"])
    ap.add_argument("--crop", type=int, nargs=2, default=[64, 48])
    ap.add_argument("--batch-size", type=int, default=16)
    ap.add_argument("--steps", type=int, default=3)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--json", default=None)
    args = ap.parse_args()

    from nerfpose.pose.renderers import load_renderers
    from nerfpose.pose.samples import PoseObjectSamples
    from nerfpose.pose.training import PoseTrainer, TrainConfig

    samples = PoseObjectSamples(args.dataset, split=args.split)
    rows = []
    print(f"{len(samples)} object samples, objects {samples.obj_ids}; crop {args.crop[0]}x{args.crop[1]}, "
          f"batch {args.batch_size}, device {args.device}")
    print(f"{'renderer':8} {'stage':8} {'backbone':9} {'thr':>3} {'s/step':>7} {'render':>7} {'network':>7} {'other':>7} | {'cpu s':>7} {'render':>7} {'network':>7}")
    for kind in args.renderers:
        renderers = load_renderers(args.dataset, kind, obj_ids=samples.obj_ids, device=args.device)
        for stage in args.stages:
            for backbone in args.backbones:
                for threads in args.threads:
                    torch.set_num_threads(threads)
                    cfg = TrainConfig(dataset=args.dataset, split=args.split, stage=stage, renderer=kind,
                                      backbone=backbone, crop_size=tuple(args.crop), batch_size=args.batch_size,
                                      steps=args.steps + 1, device=args.device, render_cache_mb=0)
                    tr = PoseTrainer(cfg, samples, renderers)
                    tr.train_step()  # warm-up: first-call allocations, Embree BVH, CUDA kernels
                    recs = [tr.train_step() for _ in range(args.steps)]
                    m = {k: sum(r[k] for r in recs) / len(recs) for k in recs[0] if k not in ("step", "loss")}
                    row = {"renderer": kind, "stage": stage, "backbone": backbone, "threads": threads,
                           "crop": args.crop, "batch_size": args.batch_size, "device": args.device, **m}
                    rows.append(row)
                    print(f"{kind:8} {stage:8} {backbone:9} {threads:>3} {m['seconds']:7.3f} {m['render']:7.3f} "
                          f"{m['network']:7.3f} {m['other']:7.3f} | {m['cpu_seconds']:7.3f} {m['render_cpu']:7.3f} "
                          f"{m['network_cpu']:7.3f}", flush=True)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=2)


if __name__ == "__main__":
    t0 = time.time()
    main()
    print(f"({time.time() - t0:.0f} s)")
