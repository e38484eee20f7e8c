"""A depth-only refiner: can a network read an object's depth from these images at all?

The full refiner (rotation, image-plane offset and depth at once, 3 iterations) leaves the
beaker's depth almost untouched (one-step gain 0.15-0.17 after 21 500 steps; EXPERIMENTS.md, "What
the refiner reads"). This trains the same network on one part only: rotation and image-plane
offset at the ground truth, the depth ratio perturbed (std 5 % of log depth, as (a)), one
iteration, the loss of ``nerfpose pose train`` (balanced scale). A copy of the run is kept at
each milestone so that ``benchmarks/pose_response.py --refiner RUN/s<step>`` can measure its
depth gain at matched steps across datasets (e.g. the same scenes rendered at two resolutions).

The controls of session 27 run the same one-iteration recipe with the rest of the pose perturbed
too: ``--rot-noise 15 --xy-noise 0.01`` is the full refiner's noise (one iteration), and
``--init RUN`` starts from an earlier refiner, e.g. a depth-only one, to see whether its depth
reading survives rotation and xy noise (``--rot-noise 5 --xy-noise 0.003``: a refiner's residual).

Run: ``OMP_NUM_THREADS=1 .venv/bin/python benchmarks/pose_depth_only.py --dataset OUT --crop 128 96
--out RUN --milestones 500 1000 1500 2000 2500 [--minutes 37] [--seed 1] [--lr 3e-4] [--init RUN0]
[--rot-noise DEG] [--xy-noise M] [--obj-ids ID ...] [--resume]``; prints one JSON line per milestone
(step, minutes, seconds per step, last loss). ``--resume`` continues ``RUN/live`` exactly (give the
run's own options again) to the milestones past its step.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from nerfpose.pose.renderers import load_renderers  # noqa: E402
from nerfpose.pose.samples import PoseObjectSamples  # noqa: E402
from nerfpose.pose.training import PoseTrainer, TrainConfig, init_network  # noqa: E402


def depth_only_config(dataset: str, crop: tuple[int, int], seed: int, first_steps: int, lr: float = 3e-4,
                      rot_noise_deg: float = 0.0, xy_noise_m: float = 0.0) -> TrainConfig:
    """The recipe of the refiner lineage L1 (narrow, rgb+normals, lr 3e-4, balanced loss) with one
    iteration and, by default, only the depth perturbed."""
    return TrainConfig(dataset=dataset, stage="refiner", renderer="mesh", backbone="narrow",
                       render_input="rgb+normals", crop_size=tuple(crop), batch_size=16, lr=lr, warmup_steps=50,
                       seed=seed, threads=1, refiner_iterations=1, rot_noise_deg=rot_noise_deg, xy_noise_m=xy_noise_m,
                       depth_noise=0.05, loss_scale="balanced", steps=first_steps, checkpoint_every=0)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--dataset", required=True)
    ap.add_argument("--crop", type=int, nargs=2, default=(64, 48), metavar=("W", "H"))
    ap.add_argument("--out", required=True, metavar="RUN")
    ap.add_argument("--milestones", type=int, nargs="+", required=True, metavar="STEP")
    ap.add_argument("--minutes", type=float, default=None, help="stop after the first milestone past this")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--lr", type=float, default=3e-4)
    ap.add_argument("--init", default=None, metavar="RUN0", help="start from this refiner's weights")
    ap.add_argument("--rot-noise", type=float, default=0.0, metavar="DEG", help="rotation std per Euler axis (default 0)")
    ap.add_argument("--xy-noise", type=float, default=0.0, metavar="M", help="x and y std in metres (default 0)")
    ap.add_argument("--obj-ids", type=int, nargs="+", default=None, metavar="ID",
                    help="train on these objects' instances only (default all)")
    ap.add_argument("--resume", action="store_true",
                    help="continue RUN/live exactly from its step (same options), to the milestones past it")
    args = ap.parse_args(argv)
    if args.resume and args.init:
        ap.error("--resume continues RUN/live; --init starts a new run: give one")
    milestones = sorted(set(args.milestones))
    out = Path(args.out)
    cfg = depth_only_config(args.dataset, args.crop, args.seed, milestones[0], args.lr, args.rot_noise, args.xy_noise)
    samples = PoseObjectSamples(cfg.dataset, split=cfg.split, min_visib_fract=cfg.min_visib_fract,
                                min_box_px=cfg.min_box_px, n_points=cfg.n_points, seed=cfg.seed, obj_ids=args.obj_ids)
    network = init_network(args.init, "refiner") if args.init else None
    trainer = PoseTrainer(cfg, samples, load_renderers(cfg.dataset, "mesh", obj_ids=samples.obj_ids), network=network,
                          init_from=args.init)
    if args.resume:
        live = out / "live" / "checkpoint.pt"
        if not live.is_file():
            ap.error(f"--resume: {live} does not exist")
        trainer.load_resume(live)
    t0 = time.time()
    for m in (m for m in milestones if m > trainer.step):
        trainer.cfg.steps = m
        s = trainer.train(out_dir=out / "live", progress=False)
        shutil.copytree(out / "live", out / f"s{m}", dirs_exist_ok=True)
        minutes = (time.time() - t0) / 60.0
        print(json.dumps({"step": m, "minutes": round(minutes, 2), "s_per_step": round(s["s_per_step"], 3),
                          "loss": s["last_loss"]}), flush=True)
        if args.minutes is not None and minutes > args.minutes:
            break
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
