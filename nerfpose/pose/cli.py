"""``nerfpose pose train|estimate|soup``.

``add_parser(subparsers)`` registers ``pose`` on the main parser's sub-parsers; each verb has its
own ``add_*_parser`` and run function; the work itself lives in training.py, estimation.py and soup.py.

    nerfpose pose train --dataset OUT --stage coarse|refiner --renderer mesh|nerf --out RUN
                        [--init CKPT | --resume] [--steps N | --minutes M] [--backbone B]
                        [--crop W H] [--batch-size B] [--lr LR] [--seed S] [--device D]
                        [--threads T] [--nerf-root DIR] [--scenes ID ...] [--checkpoint-every N] [--quiet]
                        [--source scenes|synthetic|mixed] [--synthetic-fraction F] [--loss-scale diameter|balanced|metres] [--rotation-weight W]
                        [--render-input rgb|rgb+alpha|rgb+normals] [--no-stem-pool]
                        [--render-views 1|3|5] [--view-angle DEG] [--noise-ramp STEPS] [--noise-ramp-start F]
                        [--partial-repeat K] [--mirror-augment P] [--truncate-augment P]
                        [--crop-in-image]
    nerfpose pose soup --out RUN CKPT CKPT [CKPT ...]

Bad input (a dataset without the split, an --init that is not a checkpoint of the same stage, an
unknown renderer, an existing run without --resume) is one line naming it and exit code 2, before
anything is written.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

# torch, the datasets and the networks are imported inside the commands: registering the verbs
# costs the main CLI nothing.


def add_parser(subparsers: "argparse._SubParsersAction") -> argparse.ArgumentParser:
    """Register ``pose`` and its verbs on ``subparsers`` (from ``ArgumentParser.add_subparsers()``)."""
    p = subparsers.add_parser("pose", help="render-and-compare pose: train the coarse/refiner networks, estimate poses",
                              description="Render-and-compare 6D pose estimation (MegaPose-style, NeRF or mesh renderer).")
    verbs = p.add_subparsers(dest="pose_command", required=True)
    add_train_parser(verbs)
    add_estimate_parser(verbs)
    add_soup_parser(verbs)
    return p


# -- pose train ---------------------------------------------------------------------------------


def add_train_parser(verbs) -> None:
    from .render_input import RENDER_INPUTS  # numpy only

    p = verbs.add_parser(
        "train", help="train the coarse or refiner network on a dataset's BOP scenes",
        description="Train (or, with --init, fine-tune) a pose network on the object instances of a split of "
                    "the dataset's BOP scenes, rendering its inputs with the mesh or NeRF renderer. RUN/ gets "
                    "checkpoint.pt, config.json and summary.json; --resume continues a run exactly.")
    p.add_argument("--dataset", required=True, metavar="OUT", help="dataset root (dataset.json, models/, <split>/)")
    p.add_argument("--split", default=None, help="split of the training scenes (default train_pbr)")
    p.add_argument("--stage", required=True, help="coarse | refiner")
    p.add_argument("--renderer", required=True, help="mesh | nerf: what renders the network's inputs")
    p.add_argument("--out", required=True, metavar="RUN", help="run folder (checkpoint.pt, config.json, summary.json)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--init", default=None, metavar="CKPT", help="start from the weights of this run (same stage; new optimizer, step 0; its backbone, render "
                   "input, crop and, for the refiner, loss scale and rotation weight unless given)")
    g.add_argument("--resume", action="store_true", help="continue RUN/checkpoint.pt exactly with its own settings (options that differ from them are refused; a larger --steps/--minutes total extends it, --device, --threads and --lr-decay-steps may change)")
    p.add_argument("--steps", type=int, default=None, help="total optimisation steps (default 1000 unless --minutes)")
    p.add_argument("--minutes", type=float, default=None, help="budget of training time, minutes (a total: with --resume the earlier runs' time counts)")
    p.add_argument("--backbone", default=None, help="resnet34 (default) | resnet18 | narrow")
    p.add_argument("--crop", type=int, nargs=2, default=None, metavar=("W", "H"), help="crop size (default 64 48; with --init the earlier run's)")
    p.add_argument("--crop-scale", type=float, default=None, metavar="F",
                   help="crop camera's box growth: the crop spans F times the box (default 1.4, MegaPose's; with "
                   "--init the earlier run's)")
    p.add_argument("--batch-size", type=int, default=None, help="object samples per step (default 16)")
    p.add_argument("--lr", type=float, default=None, help="Adam learning rate after warm-up (default 1e-4)")
    p.add_argument("--warmup-steps", type=int, default=None, help="linear warm-up steps (default 100)")
    p.add_argument("--lr-decay-steps", type=int, nargs="+", default=None, metavar="STEP",
                   help="multiply the learning rate by --lr-decay from each of these steps on (default: none). "
                   "With --resume, steps from the checkpoint's on may be added or changed")
    p.add_argument("--lr-decay", type=float, default=None, help="factor at each --lr-decay-steps step (default 0.1)")
    p.add_argument("--weight-decay", type=float, default=None,
                   help="AdamW's decoupled weight decay of the conv and linear weights, not biases or BatchNorm "
                   "(default 0: plain Adam)")
    p.add_argument("--seed", type=int, default=None, help="random seed (default 0)")
    p.add_argument("--device", default=None, help="auto | cpu | cuda[:N] (default auto)")
    p.add_argument("--threads", type=int, default=None, help="torch CPU threads")
    p.add_argument("--nerf-root", default=None, metavar="DIR", help="NeRF checkpoints (default OUT/nerf)")
    p.add_argument("--scenes", type=int, nargs="+", default=None, metavar="ID", help="train on these scene ids only")
    p.add_argument("--source", default=None, help="scenes (default: the split's object instances) | synthetic (made "
                   "on the fly: mesh with a random albedo over windows of the dataset's images) | mixed")
    p.add_argument("--synthetic-fraction", type=float, default=None,
                   help="with --source mixed: probability that a sample is synthetic (default 0.5)")
    p.add_argument("--loss-scale", default=None, choices=("diameter", "balanced", "metres"),
                   help="refiner point distances in units of each object's diameter (default), balanced (rotation in "
                   "the object's diameter, translation in the mean diameter of the split's objects) or in metres (MegaPose); with --init the earlier run's")
    p.add_argument("--rotation-weight", type=float, default=None,
                   help="refiner: weight of the loss's rotation part, xy and depth weigh 1 (default 1; with --init the "
                   "earlier run's)")
    p.add_argument("--xy-output-scale", type=float, default=None,
                   help="refiner from scratch: crop pixels per unit of the network's raw image-plane outputs "
                   "(default crop width / 6.4, i.e. 10 at 64 px; 1 is the unscaled head of runs before it existed)")
    p.add_argument("--render-input", default=None, choices=tuple(RENDER_INPUTS),
                   help="what the network sees of a render besides the observed crop (default rgb; with --init the "
                   "earlier network's, or one with more channels, the new ones starting at zero weight)")
    p.add_argument("--no-stem-pool", action="store_true",
                   help="no max-pool after the backbone's stem: feature maps twice as large each way, about twice "
                   "the network's time (narrow, 64 x 48, CPU; with --init, the earlier weights in the new layout)")
    p.add_argument("--render-views", type=int, default=None, choices=(1, 3, 5),
                   help="refiner: renders per iteration, the estimate and turned copies of it (views.py; default 1; "
                   "with --init the earlier network's, or more, the new views starting at zero weight)")
    p.add_argument("--view-angle", type=float, default=None, metavar="DEG",
                   help="refiner with --render-views 3 or 5: how far the extra views turn the estimate about the "
                   "camera's y and x axes (default 15; MegaPose's views are 45 apart)")
    p.add_argument("--noise-ramp", type=int, default=None, metavar="STEPS",
                   help="refiner: grow the rotation and xy perturbation linearly over the first STEPS steps (a "
                   "curriculum; the depth noise stays whole; default 0: the full noise from the start)")
    p.add_argument("--noise-ramp-start", type=float, default=None, metavar="F",
                   help="with --noise-ramp: the fraction of the rotation and xy noise at step 0 (default 0)")
    p.add_argument("--rot-noise", type=float, default=None, metavar="DEG",
                   help="refiner: std of the training perturbation's rotation per Euler axis, degrees (default 15, "
                   "MegaPose's; not taken from an --init run)")
    p.add_argument("--xy-noise", type=float, default=None, metavar="M",
                   help="refiner: std of its image-plane translation, metres (default 0.01; not taken from an --init run)")
    p.add_argument("--depth-noise", type=float, default=None, metavar="R",
                   help="refiner: std of its log depth ratio (default 0.05; not taken from an --init run)")
    p.add_argument("--train-iterations", type=int, default=None, metavar="N",
                   help="refiner: render-and-compare iterations per training sample, each scored (default 3, "
                   "MegaPose's; not taken from an --init run)")
    p.add_argument("--border-mask", action="store_true",
                   help="refiner: blank the render where its crop lies beyond the image's border, as the observed "
                   "crop is there, so a cut object is cut alike in both (default off; with --init the earlier run's)")
    p.add_argument("--crop-in-image", action="store_true",
                   help="refiner: crop about the part of the estimate's projected box inside the image (an object cut "
                   "by the border is cropped about what the image shows; default off; with --init the earlier run's)")
    p.add_argument("--partial-repeat", type=int, default=None, metavar="K",
                   help="show each sample under 0.9 visible (cut by the image border or hidden by other objects) "
                   "K times an epoch, the others once (default 1; not taken from an --init run)")
    p.add_argument("--mirror-augment", type=float, default=None, metavar="P",
                   help="refiner: mirror each sample's crop pair left-right with probability P, its update mapped "
                   "back (mirror.py), for objects whose model has a mirror plane (default 0; not taken from an --init run)")
    p.add_argument("--truncate-augment", type=float, default=None, metavar="P",
                   help="cut each sample's image with probability P as the image border cuts an object: 0 beyond a "
                   "line through 0.2-0.7 of its visible box, from a side drawn at random (augment.truncate_images; "
                   "default 0; not taken from an --init run)")
    p.add_argument("--checkpoint-every", type=int, default=None, help="checkpoint every N steps (default 100)")
    p.add_argument("--no-augment", action="store_true", help="no brightness/contrast/sharpness/blur augmentation")
    p.add_argument("--strong-augment", action="store_true",
                   help="also hue, saturation, pixel noise and occluding patches over the object (augment.py)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run_train_cli)


def _error(msg: str) -> int:
    print(f"nerfpose pose train: error: {' '.join(str(msg).split())}", file=sys.stderr)
    return 2


# Options that set what a run trains (TrainConfig fields), which --resume takes from the checkpoint:
# a differing value would be ignored silently, so it is refused instead. --steps/--minutes,
# --device, --threads and the lr decay steps may change on resume.
_RESUME_FIXED = {**{name: name for name in ("split", "backbone", "batch_size", "lr", "seed", "warmup_steps",
                                             "checkpoint_every", "source", "synthetic_fraction", "loss_scale",
                                             "rotation_weight", "xy_output_scale", "render_input", "render_views",
                                             "weight_decay", "partial_repeat", "mirror_augment",
                                             "truncate_augment")},
                 "rot_noise": "rot_noise_deg", "xy_noise": "xy_noise_m", "depth_noise": "depth_noise",
                 "train_iterations": "refiner_iterations",
                 "noise_ramp": "noise_ramp_steps", "noise_ramp_start": "noise_ramp_start",
                 "crop": "crop_size", "crop_scale": "crop_scale", "scenes": "scene_ids", "view_angle": "view_angle_deg"}  # argument name -> TrainConfig field


def resume_conflicts(args, cfg) -> list[str]:
    """The given options whose values differ from the resumed run's config, as 'OPTION X (the run's: Y)'."""
    out = []
    for arg, field in _RESUME_FIXED.items():
        given = getattr(args, arg)
        if given is None:
            continue
        saved = getattr(cfg, field)
        same = (list(given) == list(saved)) if isinstance(given, (list, tuple)) and saved is not None else given == saved
        if not same:
            shown = " ".join(map(str, given)) if isinstance(given, (list, tuple)) else given
            out.append(f"--{arg.replace('_', '-')} {shown} (the run's: {saved})")
    if args.no_augment and cfg.augment:
        out.append("--no-augment (the run augments)")
    if args.strong_augment and not cfg.augmentation.is_strong:
        out.append("--strong-augment (the run's augmentation is the default)")
    if args.crop_in_image and not cfg.crop_in_image:
        out.append("--crop-in-image (the run's crops are the whole projected box)")
    if args.border_mask and not cfg.border_mask:
        out.append("--border-mask (the run's renders are not blanked)")
    if args.no_stem_pool and cfg.stem_pool:
        out.append("--no-stem-pool (the run's network has the max-pool)")
    return out


def train_config_from_args(args):
    """The TrainConfig an invocation asks for (defaults where an option is not given)."""
    from .training import TrainConfig

    cfg = TrainConfig(dataset=str(args.dataset), split=args.split or "train_pbr", stage=args.stage, renderer=args.renderer,
                      nerf_root=args.nerf_root, scene_ids=args.scenes)
    overrides = {"backbone": args.backbone, "batch_size": args.batch_size, "lr": args.lr, "seed": args.seed,
                 "device": args.device, "threads": args.threads, "warmup_steps": args.warmup_steps,
                 "lr_decay_steps": args.lr_decay_steps, "lr_decay": args.lr_decay,
                 "weight_decay": args.weight_decay, "partial_repeat": args.partial_repeat,
                 "mirror_augment": args.mirror_augment, "truncate_augment": args.truncate_augment,
                 "checkpoint_every": args.checkpoint_every,
                 "source": args.source, "synthetic_fraction": args.synthetic_fraction, "loss_scale": args.loss_scale,
                 "rotation_weight": args.rotation_weight, "xy_output_scale": args.xy_output_scale,
                 "render_input": args.render_input, "render_views": args.render_views,
                 "view_angle_deg": args.view_angle,
                 "noise_ramp_steps": args.noise_ramp, "noise_ramp_start": args.noise_ramp_start,
                 "rot_noise_deg": args.rot_noise, "xy_noise_m": args.xy_noise, "depth_noise": args.depth_noise,
                 "refiner_iterations": args.train_iterations,
                 "crop_size": tuple(args.crop) if args.crop else None, "crop_scale": args.crop_scale}
    for k, v in overrides.items():
        if v is not None:
            setattr(cfg, k, v)
    if args.no_augment:
        cfg.augment = False
    if args.strong_augment:
        from .augment import AugmentConfig

        cfg.augmentation = AugmentConfig.strong()
    if args.no_stem_pool:
        cfg.stem_pool = False
    if args.border_mask:
        cfg.border_mask = True
    if args.crop_in_image:
        cfg.crop_in_image = True
    if args.steps is not None or args.minutes is not None:
        cfg.steps, cfg.minutes = args.steps, args.minutes
    return cfg


def _reschedule(cfg, step: int, decay_steps, decay) -> None:
    """A resumed run's learning-rate schedule with new milestones from ``step`` (the next step to
    run) on; its past stays what it was, so the run is still one run: a plateau found late can
    still be followed by a drop."""
    from .errors import PoseInputError

    new_steps = list(cfg.lr_decay_steps if decay_steps is None else decay_steps)
    new_decay = cfg.lr_decay if decay is None else decay
    past = [s for s in cfg.lr_decay_steps if s < step]
    if [s for s in new_steps if s < step] != past or (past and new_decay != cfg.lr_decay):
        saved = " ".join(map(str, cfg.lr_decay_steps)) or "none"
        raise PoseInputError(f"--resume: the checkpoint is at step {step} and its lr decay steps are {saved} "
                             f"(factor {cfg.lr_decay:g}): only steps from {step} on can be added or changed")
    cfg.lr_decay_steps, cfg.lr_decay = new_steps, new_decay


def prepare_training(args):
    """Every check and every load, before anything is written: (trainer, run folder, resume file)."""
    from .checkpoint import CHECKPOINT_NAME, load_pose_checkpoint, read_pose_payload
    from .errors import PoseInputError
    from .networks import adapted
    from .render_input import RENDER_INPUTS, layout_of
    from .renderers import load_renderers
    from .samples import PoseObjectSamples
    from .training import PoseTrainer, TrainConfig

    run = Path(args.out)
    ckpt = run / CHECKPOINT_NAME
    if args.resume:
        if not ckpt.is_file():
            raise PoseInputError(f"--resume: {ckpt} does not exist (nothing to resume)")
        saved = read_pose_payload(ckpt)
        if saved.get("optimizer") is None or "resume" not in (saved.get("extra") or {}):
            raise PoseInputError(f"--resume: {ckpt} holds weights without a training state (a `pose soup` or a "
                                 f"hand-made checkpoint): fine-tune it with --init {run} and another --out")
        cfg = TrainConfig.from_dict(saved["train_config"])
        if cfg.stage != args.stage:
            raise PoseInputError(f"--resume: {ckpt} is a {cfg.stage} run, --stage says {args.stage}")
        if cfg.renderer != args.renderer:
            raise PoseInputError(f"--resume: {ckpt} was rendered with {cfg.renderer}, --renderer says {args.renderer}")
        conflicts = resume_conflicts(args, cfg)
        if conflicts:
            raise PoseInputError(f"--resume: {ckpt} continues with its own settings; {', '.join(conflicts)} "
                                 f"(repeat its values or leave them out; --init {run} starts a run with new ones)")
        if args.steps is not None or args.minutes is not None:
            cfg.steps, cfg.minutes = args.steps, args.minutes
        if args.device is not None:
            cfg.device = args.device
        if args.threads is not None:
            cfg.threads = args.threads
        if args.lr_decay_steps is not None or args.lr_decay is not None:
            _reschedule(cfg, saved["step"], args.lr_decay_steps, args.lr_decay)
    else:
        if ckpt.exists():
            raise PoseInputError(f"--out {run}: already holds {CHECKPOINT_NAME} (pass --resume to continue it, or another --out)")
        cfg = train_config_from_args(args)
    cfg.validate()
    network = None
    if args.init:
        try:
            init = load_pose_checkpoint(args.init, device="cpu", head=cfg.stage)
        except PoseInputError as exc:
            raise PoseInputError(f"--init {exc}") from None
        init_backbone = init.network.config["backbone"]
        if args.backbone is not None and args.backbone != init_backbone:
            raise PoseInputError(f"--init {args.init}: a {init_backbone} network, --backbone says {args.backbone}")
        cfg.backbone = init_backbone
        init_scale = init.network.xy_output_scale
        if cfg.stage == "refiner" and args.xy_output_scale is not None and args.xy_output_scale != init_scale:
            raise PoseInputError(f"--init {args.init}: its xy output scale is {init_scale:g}, "
                                 f"--xy-output-scale says {args.xy_output_scale:g}")
        # what the earlier network learnt to see and to minimise carries over unless given: a
        # fine-tune that fell back to the defaults would silently train another problem
        earlier = init.train_config
        if args.crop is None and earlier.get("crop_size"):
            cfg.crop_size = tuple(int(v) for v in earlier["crop_size"])
        if args.crop_scale is None and "crop_scale" in earlier:
            cfg.crop_scale = float(earlier["crop_scale"])
        if cfg.stage == "refiner":
            for key, given in (("loss_scale", args.loss_scale), ("rotation_weight", args.rotation_weight)):
                if given is None and key in earlier:
                    setattr(cfg, key, earlier[key])
            cfg.border_mask = cfg.border_mask or bool(earlier.get("border_mask", False))
            cfg.crop_in_image = cfg.crop_in_image or bool(earlier.get("crop_in_image", False))
        network = init.network.train()
        init_layout = layout_of(network.render_channels)
        if args.render_input is None:
            cfg.render_input = init_layout
        if not args.no_stem_pool:
            cfg.stem_pool = network.stem_pool  # an --init without the max-pool keeps its layout
        if RENDER_INPUTS[cfg.render_input] < network.render_channels:
            raise PoseInputError(f"--init {args.init}: its network sees {init_layout}, --render-input "
                                 f"{cfg.render_input} has fewer channels")
        if args.render_views is None:
            cfg.render_views = network.render_views
        if args.view_angle is None and "view_angle_deg" in earlier:
            cfg.view_angle_deg = float(earlier["view_angle_deg"])
        if cfg.render_views < network.render_views:
            raise PoseInputError(f"--init {args.init}: its network sees {network.render_views} views, "
                                 f"--render-views {cfg.render_views} is fewer")
        if (cfg.render_input != init_layout or cfg.stem_pool != network.stem_pool
                or cfg.render_views != network.render_views):
            network = adapted(network, RENDER_INPUTS[cfg.render_input], cfg.stem_pool, cfg.render_views)
        cfg.validate()
    if args.view_angle is not None and cfg.render_views == 1:
        raise PoseInputError(f"--view-angle {args.view_angle:g}: the refiner sees one view (give --render-views 3 or 5)")
    samples = PoseObjectSamples(cfg.dataset, split=cfg.split, min_visib_fract=cfg.min_visib_fract,
                                min_box_px=cfg.min_box_px, n_points=cfg.n_points, scene_ids=cfg.scene_ids,
                                seed=cfg.seed)
    renderers = load_renderers(cfg.dataset, cfg.renderer, obj_ids=samples.obj_ids, nerf_root=cfg.nerf_root,
                               device=cfg.device)
    mirror_objects = None
    if cfg.mirror_augment:  # from the models, so that NeRF-rendered training checks them too
        from .mirror import mirror_symmetric_objects

        found = mirror_symmetric_objects(cfg.dataset, samples.obj_ids)
        mirror_objects = [o for o, ok in found.items() if ok]
        if len(mirror_objects) < len(found) and not args.quiet:
            print(f"pose train: --mirror-augment: objects {', '.join(str(o) for o, ok in found.items() if not ok)} have "
                  "no mirror plane and are never mirrored", file=sys.stderr)
    trainer = PoseTrainer(cfg, samples, renderers, network=network,
                          init_from=str(Path(args.init).resolve()) if args.init else None, mirror_objects=mirror_objects)
    if args.resume:
        trainer.load_resume(ckpt)
    return trainer, run


def run_train_cli(args) -> int:
    """``nerfpose pose train``: 0 on success, 2 with one line naming the bad input."""
    from ..data.index import DatasetError
    from .errors import PoseInputError

    try:
        trainer, run = prepare_training(args)
    except (PoseInputError, DatasetError) as exc:
        return _error(exc)
    cfg = trainer.cfg
    if not args.quiet:
        d = trainer.samples.describe()
        start = f"from step {trainer.step}" if args.resume else (f"from {args.init}" if args.init else "from scratch")
        print(f"pose train: {cfg.stage} ({cfg.backbone}, crop {cfg.crop_size[0]}x{cfg.crop_size[1]}, batch {cfg.batch_size}) "
              f"with the {cfg.renderer} renderer on {trainer.device}, {start}: {d['n_samples']} object samples in "
              f"{d['n_images']} images of {cfg.split} (objects {d['obj_ids']}); checkpoints in {run}")
    summary = trainer.train(out_dir=run, progress=not args.quiet)
    (run / "summary.json").write_text(json.dumps({**summary, "device": str(trainer.device)}, indent=2) + "\n")
    if not args.quiet:
        print(f"done: step {summary['steps']}, {summary['s_per_step']:.3f} s per step (render {summary['render_s_per_step']:.3f}, "
              f"network {summary['network_s_per_step']:.3f}, other {summary['other_s_per_step']:.3f}; CPU "
              f"{summary['cpu_s_per_step']:.3f} s, render {summary['render_cpu_s_per_step']:.3f}); "
              f"last loss {summary['last_loss']}; checkpoint {run / 'checkpoint.pt'}")
    return 0


# -- pose estimate ------------------------------------------------------------------------------


def add_estimate_parser(subparsers) -> None:
    """Register ``estimate`` on the ``pose`` verb's sub-parsers."""
    p = subparsers.add_parser(
        "estimate", help="estimate object poses in a split's images (coarse + refiner), write a BOP19 CSV",
        description="Render-and-compare pose estimation: per object box, 104 coarse hypotheses scored by the "
                    "coarse network, the best refined --iterations times (with --pose-hypotheses K, the K best "
                    "refined and scored again by the coarse network); or, with --init-poses, the given poses "
                    "refined. Writes a BOP19 results CSV that `nerfpose eval` scores.")
    p.add_argument("--dataset", required=True, metavar="OUT", help="dataset root (dataset.json, models/, <split>/)")
    p.add_argument("--split", default="test", help="split folder of the images (default test)")
    p.add_argument("--renderer", required=True, choices=("mesh", "nerf"), help="what renders the hypotheses")
    p.add_argument("--coarse", default=None, metavar="CKPT", help="coarse run folder or checkpoint.pt")
    p.add_argument("--refiner", required=True, nargs="+", metavar="CKPT",
                   help="refiner run folder or checkpoint.pt; several refine with the mean of their updates (those "
                        "seeing another crop or render input each from their own)")
    p.add_argument("--iterations", type=int, default=3, help="refiner iterations (default 3)")
    p.add_argument("--final-refiner", default=None, nargs="+", metavar="CKPT",
                   help="refiner(s) for the last --final-iterations iterations instead of --refiner (e.g. one trained "
                        "on small residuals at a larger crop; its own crop size and scale); default none")
    p.add_argument("--final-translation-refiner", default=None, nargs="+", metavar="CKPT",
                   help="refiner(s) whose translation (image-plane offset and depth ratio) the last --final-iterations "
                        "iterations take, their rotation staying --final-refiner's or --refiner's (e.g. a network at a "
                        "larger crop, which reads position and size finer); default none")
    p.add_argument("--final-iterations", type=int, default=1, metavar="K",
                   help="with --final-refiner or --final-translation-refiner: how many of the last iterations they "
                        "run (default 1)")
    p.add_argument("--pose-hypotheses", type=int, default=1, metavar="K",
                   help="refine the K best coarse hypotheses and keep the one the coarse network scores highest "
                        "after refinement (MegaPose's n_pose_hypotheses; default 1, the best hypothesis only)")
    p.add_argument("--mirror-average", action="store_true",
                   help="refiner: average each update with the one for the left-right mirrored crops, for every "
                        "object whose model has a mirror plane (checked per object; others are refined plainly); "
                        "two network passes per iteration")
    p.add_argument("--detections", default="gt", metavar="gt|FILE",
                   help="'gt' (bbox_visib of annotated objects with visib_fract > 0) or a BOP/COCO detections JSON")
    p.add_argument("--init-poses", default=None, metavar="CSV",
                   help="BOP19 results CSV of initial poses: skip the coarse stage and refine these")
    p.add_argument("--out", required=True, metavar="results.csv", help="the BOP19 results CSV to write")
    p.add_argument("--viz", default=None, metavar="DIR", help="write one PNG per image (estimate | ground truth)")
    p.add_argument("--nerf-root", default=None, metavar="DIR", help="NeRF checkpoints (default OUT/nerf)")
    p.add_argument("--device", default="auto", help="auto | cpu | cuda[:N] (default auto)")
    p.add_argument("--threads", type=int, default=None,
                   help="torch CPU threads (default torch's; 1 is fastest on a loaded machine)")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.set_defaults(func=run_estimate_cli)


def run_estimate_cli(args) -> int:
    """``nerfpose pose estimate``: 0 on success, 2 with one line naming the bad input."""
    import torch

    from .errors import PoseInputError
    from .estimation import estimate_dataset

    bad = (f"--iterations {args.iterations}: expected >= 0" if args.iterations < 0 else
           f"--final-iterations {args.final_iterations}: expected >= 1" if args.final_iterations < 1 else
           "--final-iterations: only with --final-refiner or --final-translation-refiner"
           if args.final_iterations != 1 and not (args.final_refiner or args.final_translation_refiner) else
           f"--threads {args.threads}: expected >= 1" if args.threads is not None and args.threads < 1 else None)
    if bad:
        print(f"nerfpose pose estimate: error: {bad}", file=sys.stderr)
        return 2
    if args.threads is not None:
        torch.set_num_threads(args.threads)
    try:
        s = estimate_dataset(args.dataset, args.split, args.renderer, args.coarse, args.refiner, args.out,
                             iterations=args.iterations, detections=args.detections, init_poses=args.init_poses,
                             viz_dir=args.viz, nerf_root=args.nerf_root, device=args.device,
                             progress=not args.quiet, pose_hypotheses=args.pose_hypotheses,
                             mirror_average=args.mirror_average, final_refiner=args.final_refiner,
                             final_iterations=args.final_iterations,
                             final_translation=args.final_translation_refiner)
    except PoseInputError as exc:
        print(f"nerfpose pose estimate: error: {' '.join(str(exc).split())}", file=sys.stderr)
        return 2
    m = s["mean_per_object"]
    if s["mirror_skipped"]:
        print(f"nerfpose pose estimate: --mirror-average: objects {', '.join(map(str, s['mirror_skipped']))} "
              "have no mirror plane and were refined without it", file=sys.stderr)
    if not args.quiet:
        print(f"{s['out']}: {s['n_estimates']} estimates in {s['n_images']} images ({s['renderer']} renderer, "
              f"{s['device']}); per object {m['total_s']:.3f} s (render {m['render_s']:.3f} s, "
              f"{1e3 * m['render_per_hypothesis_s']:.2f} ms per hypothesis; networks {m['network_s']:.3f} s)")
    return 0


# -- pose soup ----------------------------------------------------------------------------------


def add_soup_parser(subparsers) -> None:
    """Register ``soup`` on the ``pose`` verb's sub-parsers."""
    p = subparsers.add_parser(
        "soup", help="average the weights of several runs into one network (a model soup)",
        description="Write one run folder whose network's weights are the mean of the given runs' weights "
                    "(batch-norm statistics included). Use it for fine-tunes of one parent; it costs one "
                    "network at estimation, where --refiner A B costs two. It has no optimiser state: "
                    "fine-tune it with --init, not --resume.")
    p.add_argument("members", nargs="+", metavar="CKPT", help="run folders or checkpoint.pt files (two or more; "
                   "same network, inputs and renderer; repeat one to weight it)")
    p.add_argument("--out", required=True, metavar="RUN", help="the run folder to write (must not hold a checkpoint)")
    p.set_defaults(func=run_soup_cli)


def run_soup_cli(args) -> int:
    """``nerfpose pose soup``: 0 on success, 2 with one line naming the bad input (nothing written)."""
    from .errors import PoseInputError
    from .soup import write_soup

    try:
        ckpt = write_soup(args.out, args.members)
    except PoseInputError as exc:
        print(f"nerfpose pose soup: error: {' '.join(str(exc).split())}", file=sys.stderr)
        return 2
    print(f"{ckpt}: the mean of {len(args.members)} networks' weights ({', '.join(args.members)})")
    return 0
