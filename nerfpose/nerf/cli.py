"""``nerfpose nerf train|render|eval``.

``add_parser(subparsers)`` registers ``nerf`` on the main parser's sub-parsers; ``run(args)``
executes a parsed command and returns the exit code (0; 2 with a one-line error naming the
file for a missing/changed dataset file or a bad checkpoint).

    nerfpose nerf train  --dataset OUT --object ID [--mode object|room] [--steps N | --minutes M] [--resume]
    nerfpose nerf train-all --dataset OUT [--workers N] [--scheduler tcp://...] [--steps N] [--objects 1,2]
    nerfpose nerf eval   --checkpoint CKPT [--split test] [--sheet PNG] [--json FILE]
    nerfpose nerf render --checkpoint CKPT --out DIR [--split test | --orbit N] [--width W --height H --fov DEG]

A run's folder (default ``OUT/nerf/obj_<id>``) holds ``checkpoint.pt``, ``config.json`` and,
after ``eval``, ``eval.json`` and ``test_sheet.png``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

# torch and the datasets are imported inside the commands, so that registering the
# sub-command costs the main CLI nothing.


def _run_dir(args) -> Path:
    return Path(args.out) if args.out else Path(args.dataset) / "nerf" / f"obj_{args.object:06d}"


def _set_threads(n: int | None) -> None:
    if n:
        import torch

        torch.set_num_threads(n)


def _apply_overrides(cfg, pairs: list[str]) -> None:
    """``section.name=value`` (e.g. ``field.grid.log2_table_size=16``) into the config dataclasses."""
    for pair in pairs:
        key, sep, value = pair.partition("=")
        if not sep:
            raise ValueError(f"--set {pair!r}: expected section.name=value")
        *path, name = key.split(".")
        obj = cfg
        for p in path:
            if not hasattr(obj, p):
                raise ValueError(f"--set {pair!r}: no config section {p!r}")
            obj = getattr(obj, p)
        if not hasattr(obj, name):
            raise ValueError(f"--set {pair!r}: {type(obj).__name__} has no field {name!r}")
        old = getattr(obj, name)
        if isinstance(old, bool):
            new = value.lower() in ("1", "true", "yes", "on")
        elif isinstance(old, (int, float)):
            new = type(old)(float(value)) if isinstance(old, int) else float(value)
        else:
            new = value
        setattr(obj, name, new)


def _cmd_train(args) -> int:
    from ..data.index import DatasetIndex
    from ..data.nerf_rays import load_views
    from .config import NerfConfig, default_config
    from .trainer import NerfTrainer

    _set_threads(args.threads)
    index = DatasetIndex.load(args.dataset)
    run_dir = _run_dir(args)
    ckpt = run_dir / "checkpoint.pt"
    resume = args.resume and ckpt.is_file()
    if resume:
        from .checkpoint import load_checkpoint

        cfg = NerfConfig.from_dict(load_checkpoint(ckpt)["config"])
    else:
        cfg = default_config(args.mode, args.field)
        if args.seed is not None:
            cfg.train.seed = args.seed
        _apply_overrides(cfg, args.set or [])
    if args.steps is not None:
        cfg.train.steps = args.steps
    if args.eval_every is not None:
        cfg.train.eval_every = args.eval_every
    if args.checkpoint_every is not None:
        cfg.train.checkpoint_every = args.checkpoint_every
    train = load_views(index, args.object, "train", load_depth=False)
    test = load_views(index, args.object, "test", load_depth=False)
    meta = {"dataset": str(index.root), "object_id": args.object, "capture": index.capture_folder(args.object)}
    trainer = NerfTrainer(cfg, train, test, device=args.device, meta=meta)
    if resume:
        trainer.load(ckpt)
        print(f"resumed {ckpt} at step {trainer.step}")
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / "config.json").write_text(json.dumps(cfg.to_dict(), indent=2) + "\n")
    print(f"training object {args.object} ({cfg.train.mode} mode, {cfg.field.kind} field) on {trainer.device}: "
          f"{len(train)} train views, {trainer.n_rays_pool} rays; checkpoints in {run_dir}")
    seconds = args.minutes * 60.0 if args.minutes else None
    trainer.train(steps=cfg.train.steps, seconds=seconds, out_dir=run_dir, progress=not args.quiet,
                  on_eval=None if not args.quiet else (lambda s, t, p: print(f"step {s} ({t:.0f} s): test PSNR {p:.2f} dB")))
    res = trainer.evaluate(max_views=cfg.train.eval_views)
    print(f"done: step {trainer.step}, {trainer.train_seconds:.0f} s of training, test PSNR {res.mean_psnr:.2f} dB "
          f"(inside the mask, {len(res.psnr)} views); checkpoint {ckpt}")
    return 0


def _cmd_train_all(args) -> int:
    from ..farm.lock import BuildLockedError
    from .train_all import train_all

    try:
        ids = [int(v) for v in args.objects.split(",")] if args.objects else None
    except ValueError:
        raise ValueError(f"--objects {args.objects!r}: expected comma-separated object ids") from None
    try:
        return train_all(args.dataset, workers=args.workers, scheduler=args.scheduler, steps=args.steps, object_ids=ids,
                         mode=args.mode, seed=args.seed, timeout_s=args.timeout, retries=args.retries, quiet=args.quiet,
                         threads=args.threads)
    except BuildLockedError as exc:  # as dataset build: exit 3 while another run writes there
        print(f"nerfpose nerf: error: {exc}", file=sys.stderr)
        return 3


def _load(args):
    from .checkpoint import checkpoint_path, load_checkpoint, model_from_checkpoint

    _set_threads(args.threads)
    args.checkpoint = str(checkpoint_path(args.checkpoint))  # a run folder names its checkpoint.pt
    payload = load_checkpoint(args.checkpoint)
    model = model_from_checkpoint(payload, args.device).eval()
    return model, payload.get("meta", {})


def _views_for(args, meta: dict, split: str):
    from ..data.index import DatasetError, DatasetIndex
    from ..data.nerf_rays import load_views

    dataset = args.dataset or meta.get("dataset")
    obj = args.object if args.object is not None else meta.get("object_id")
    if dataset is None or obj is None:
        raise DatasetError("the checkpoint does not name its dataset/object: pass --dataset and --object")
    return load_views(DatasetIndex.load(dataset), int(obj), split, load_depth=False)


def _cmd_eval(args) -> int:
    from .evaluate import comparison_sheet, evaluate_views
    from .renderer import NerfRenderer

    model, meta = _load(args)
    views = _views_for(args, meta, args.split)
    renderer = NerfRenderer(model, samples_per_pixel=args.spp, crop=not args.no_crop)
    res = evaluate_views(renderer, views, args.max_views, with_ssim=True, keep_renders=True)
    run_dir = Path(args.checkpoint).parent
    sheet = Path(args.sheet) if args.sheet else run_dir / f"{args.split}_sheet.png"
    comparison_sheet(views, res, sheet)
    out = {"checkpoint": str(args.checkpoint), "split": args.split, "samples_per_pixel": renderer.spp,
           "crop": not args.no_crop, **res.to_dict()}
    js = Path(args.json) if args.json else run_dir / "eval.json"
    js.write_text(json.dumps(out, indent=2) + "\n")
    for v in out["views"]:
        print(f"frame {v['frame']:4d}: PSNR {v['psnr']:6.2f} dB  SSIM {v['ssim']:.4f}")
    print(f"{args.split}: PSNR {res.mean_psnr:.2f} dB, SSIM {res.mean_ssim:.4f} inside the object mask "
          f"({len(res.psnr)} views); sheet {sheet}, metrics {js}")
    return 0


def _cmd_render(args) -> int:
    from PIL import Image

    from ..formats.images import write_depth_exr
    from ..geometry import intrinsics_from_fov, invert_pose, look_at, sphere_point
    from .renderer import NerfRenderer

    model, meta = _load(args)
    renderer = NerfRenderer(model, samples_per_pixel=args.spp, crop=not args.no_crop)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    jobs = []  # (name, K, T_cam_obj, w, h)
    if args.orbit:
        w, h = args.width or 128, args.height or 128
        K = intrinsics_from_fov(w, h, args.fov)
        lo, hi = model.crop_box.cpu().numpy()
        dist = args.distance or 2.5 * float(np.linalg.norm(hi - lo))
        for i in range(args.orbit):
            eye = sphere_point(dist, args.elevation, 360.0 * i / args.orbit)
            jobs.append((f"orbit_{i:04d}", K, invert_pose(look_at(eye, 0.5 * (lo + hi))), w, h))
    else:
        views = _views_for(args, meta, args.split)
        for v in range(len(views)):
            w, h, K = views.width, views.height, views.K
            if args.width or args.height or args.fov_override:
                w, h = args.width or w, args.height or h
                K = intrinsics_from_fov(w, h, args.fov) if args.fov_override else K * np.array([[w / views.width], [h / views.height], [1]])
            jobs.append((f"{args.split}_{views.frame_index[v]:04d}", K, invert_pose(views.T_obj_cam[v]), w, h))
    from tqdm import tqdm

    for name, K, T, w, h in tqdm(jobs, desc="nerf render", disable=args.quiet):
        r = renderer(K, T, w, h)
        rgba = np.concatenate([r["rgb"] / np.maximum(r["alpha"], 1e-6)[..., None] * (r["alpha"][..., None] > 0), r["alpha"][..., None]], -1)
        Image.fromarray((np.clip(rgba, 0, 1) * 255 + 0.5).astype(np.uint8), "RGBA").save(out / f"{name}.png")
        write_depth_exr(out / f"{name}_depth.exr", r["depth"])
    print(f"wrote {len(jobs)} RGBA PNGs (straight alpha) and planar depth EXRs (metres) to {out}")
    return 0


def add_parser(subparsers: "argparse._SubParsersAction") -> argparse.ArgumentParser:
    """Register ``nerf`` (train / render / eval) on ``subparsers``."""
    p = subparsers.add_parser("nerf", help="train, render and evaluate an object's NeRF",
                              description="Hash-grid NeRF of one object's capture (plain PyTorch, CPU or CUDA).")
    sub = p.add_subparsers(dest="nerf_command", required=True)

    def common(q, with_dataset: bool):
        q.add_argument("--device", default="auto", help="auto (CUDA when present, else CPU), cpu, cuda, cuda:1 ...")
        q.add_argument("--threads", type=int, default=None, help="CPU threads for torch (default: torch's choice)")
        if with_dataset:
            q.add_argument("--dataset", default=None, metavar="OUT", help="dataset root (default: the one the checkpoint names)")
            q.add_argument("--object", type=int, default=None, metavar="ID", help="object id (default: the checkpoint's)")
        q.add_argument("--quiet", action="store_true", help="no progress bar")

    t = sub.add_parser("train", help="train a NeRF on an object's capture")
    t.add_argument("--dataset", required=True, metavar="OUT", help="dataset root (holds dataset.json)")
    t.add_argument("--object", required=True, type=int, metavar="ID", help="object id")
    t.add_argument("--mode", choices=("object", "room"), default="object",
                   help="object: crop box only, mask-supervised (default); room: the paper's, learn the room, crop afterwards")
    t.add_argument("--field", choices=("hash", "pe"), default="hash", help="hash grid (default) or the positional-encoding baseline")
    t.add_argument("--out", default=None, metavar="DIR", help="run folder (default OUT/nerf/obj_<id>)")
    t.add_argument("--steps", type=int, default=None, help="training steps (default from the preset)")
    t.add_argument("--minutes", type=float, default=None, help="stop after this much training time")
    t.add_argument("--eval-every", type=int, default=None, help="steps between test-view PSNRs (0 = never)")
    t.add_argument("--checkpoint-every", type=int, default=None, help="steps between checkpoints")
    t.add_argument("--resume", action="store_true", help="continue from the run folder's checkpoint.pt")
    t.add_argument("--seed", type=int, default=None, help="training seed (default 0)")
    t.add_argument("--set", action="append", metavar="SECTION.NAME=VALUE",
                   help="override a config field, e.g. field.grid.log2_table_size=18 (repeatable)")
    common(t, with_dataset=False)
    t.set_defaults(func=run, nerf_func=_cmd_train)

    a = sub.add_parser("train-all", help="train every captured object's NeRF as farm jobs (resumable), index them",
                       description="One farm job per captured object (own process, marker with the spec hash, retries; "
                                   "joblib or Dask). Checkpoints in OUT/nerf/obj_<id>/, index in OUT/nerf/index.json.")
    a.add_argument("--dataset", required=True, metavar="OUT", help="dataset root (holds dataset.json)")
    a.add_argument("--workers", type=int, default=1, help="objects trained at once (torch threads are shared out)")
    a.add_argument("--scheduler", default=None, metavar="tcp://HOST:PORT", help="an existing Dask scheduler instead")
    a.add_argument("--steps", type=int, default=None, help="training steps per object (default from the preset)")
    a.add_argument("--objects", default=None, metavar="ID,ID", help="only these objects (default: every captured one)")
    a.add_argument("--mode", choices=("object", "room"), default="object", help="as for nerf train")
    a.add_argument("--seed", type=int, default=0, help="training seed (default 0)")
    a.add_argument("--timeout", type=float, default=None, metavar="S", help="per-job time limit, seconds")
    a.add_argument("--retries", type=int, default=1, help="retries of a failed job (default 1)")
    a.add_argument("--threads", type=int, default=None,
                   help="torch threads per job (default: the cores shared out among the workers; "
                        "1 when other work holds cores)")
    a.add_argument("--quiet", action="store_true", help="print failures only")
    a.set_defaults(func=run, nerf_func=_cmd_train_all)

    e = sub.add_parser("eval", help="PSNR and SSIM inside the object mask on a split, and a comparison sheet")
    e.add_argument("--checkpoint", required=True, metavar="CKPT", help="checkpoint.pt, or the run folder holding it")
    e.add_argument("--split", default="test", choices=("train", "val", "test"))
    e.add_argument("--spp", type=int, default=None, help="samples per pixel (default from the config: 1)")
    e.add_argument("--no-crop", action="store_true", help="integrate the whole model box, not just the crop box")
    e.add_argument("--max-views", type=int, default=None, help="evaluate at most this many views")
    e.add_argument("--sheet", default=None, metavar="PNG", help="comparison sheet (default: next to the checkpoint)")
    e.add_argument("--json", default=None, metavar="FILE", help="metrics file (default: eval.json next to the checkpoint)")
    common(e, with_dataset=True)
    e.set_defaults(func=run, nerf_func=_cmd_eval)

    r = sub.add_parser("render", help="render RGBA + depth of a split's cameras or of an orbit")
    r.add_argument("--checkpoint", required=True, metavar="CKPT", help="checkpoint.pt, or the run folder holding it")
    r.add_argument("--out", required=True, metavar="DIR")
    r.add_argument("--split", default="test", choices=("train", "val", "test"))
    r.add_argument("--orbit", type=int, default=0, metavar="N", help="render N views on a circle instead of a split")
    r.add_argument("--elevation", type=float, default=30.0, help="orbit elevation, degrees")
    r.add_argument("--distance", type=float, default=None, help="orbit radius, metres (default 2.5 x crop-box diagonal)")
    r.add_argument("--width", type=int, default=None)
    r.add_argument("--height", type=int, default=None)
    r.add_argument("--fov", type=float, default=40.0, help="horizontal field of view, degrees (orbit, or with --fov-override)")
    r.add_argument("--fov-override", action="store_true", help="split cameras: use --fov instead of the capture's K")
    r.add_argument("--spp", type=int, default=None, help="samples per pixel (the paper used 4)")
    r.add_argument("--no-crop", action="store_true", help="integrate the whole model box, not just the crop box")
    common(r, with_dataset=True)
    r.set_defaults(func=run, nerf_func=_cmd_render)
    return p


# (option, lowest value, highest value) of the numeric options, checked before anything is loaded:
# argparse's float() takes 'nan' and 'inf', and a negative count or size ran on as an empty loop
_OPTION_RANGES = (("steps", 0, None), ("minutes", 0, None), ("eval_every", 0, None), ("checkpoint_every", 0, None),
                  ("workers", 1, None), ("timeout", 0, None), ("retries", 0, None), ("orbit", 0, None),
                  ("elevation", -90, 90), ("distance", 0, None), ("width", 1, None), ("height", 1, None),
                  ("spp", 1, None), ("max_views", 1, None), ("threads", 1, None))
_STRICT = {"minutes", "timeout", "distance"}  # these must be above their lowest value


def _check_options(args: argparse.Namespace) -> None:
    for name, lo, hi in _OPTION_RANGES:
        v = getattr(args, name, None)
        if v is None:
            continue
        ok = math.isfinite(v) and (v > lo if name in _STRICT else v >= lo) and (hi is None or v <= hi)
        if not ok:
            want = f"{'>' if name in _STRICT else '>='} {lo}" if hi is None else f"within [{lo}, {hi}]"
            kind = "an integer" if isinstance(v, int) else "a finite number"
            raise ValueError(f"--{name.replace('_', '-')} {v}: expected {kind} {want}")


def run(args: argparse.Namespace) -> int:
    """Run a parsed ``nerf`` command; dataset and checkpoint problems give one line and exit code 2."""
    from ..data.index import DatasetError

    try:
        _check_options(args)
        return args.nerf_func(args)
    except (DatasetError, FileNotFoundError, ValueError) as exc:
        print(f"nerfpose nerf: error: {' '.join(str(exc).split())}", file=sys.stderr)
        return 2


def main(argv: list[str] | None = None) -> int:
    """Stand-alone entry (``python -m nerfpose.nerf.cli``)."""
    parser = argparse.ArgumentParser(prog="nerfpose")
    add_parser(parser.add_subparsers(dest="command", required=True))
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
