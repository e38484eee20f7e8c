"""Training the coarse and refiner networks (MegaPose's recipe, the paper's fine-tuning numbers).

One step takes ``batch_size`` object samples (``samples.PoseObjectSamples``), augments their
images (``augment``), and:

* refiner: perturbs each ground-truth pose (MegaPose's ``add_noise``: rotation noise per Euler
  axis in the object frame, std ``rot_noise_deg`` = 15 deg; image-plane translation std
  ``xy_noise_m`` = 1 cm; depth as a ratio, ``z *= exp(N(0, depth_noise))`` with 0.05 — our objects
  sit 0.2-0.6 m away, where MegaPose's 5 cm would be 10-25 % of the depth; ``noise_ramp_steps``
  grows the rotation and xy noise from ``noise_ramp_start`` of their std, a curriculum), then runs
  ``refiner_iterations`` = 3 render-and-compare iterations. Each iteration's crop camera is built
  from the box of the current estimate's projected model points (as at inference), the render is
  made at that camera, the loss (disentangled point matching, min over symmetries) is scored on the
  update, and the updated pose is detached before the next iteration. The loss is the mean over
  iterations.
* coarse: ``n_hypotheses`` = 5 rotations per sample with exactly one positive: the ground truth
  rotated by a small noise (std ``positive_rot_noise_deg`` = 10 deg per axis); the others drawn
  from the 104 coarse rotations at least ``negative_min_angle_deg`` = 45 deg (geodesic, min over
  the object's symmetries) from the truth. Every hypothesis's translation is box-fitted to the
  sample's visible box (``hypotheses.initial_poses``), the crop camera comes from that box, so the
  network sees what it sees at inference. Loss: binary cross-entropy.

Adam, lr 1e-4 with a linear warm-up over ``warmup_steps``, times ``lr_decay`` from each step of
``lr_decay_steps`` on (none by default; pose README: a lower learning rate after a plateau);
``weight_decay`` > 0 makes it AdamW, decaying the conv and linear weights only.
Renders of one object in a batch go to its renderer in one ``render_batch`` call. A render cache
keyed by (object, pose, crop camera) serves repeated coarse negatives (the same sample,
hypothesis and box give the same render every epoch); refiner inputs are freshly perturbed
every time and never repeat, so it is off there.

Training data (``source``): ``scenes`` — the split's object instances; ``synthetic`` — samples
made on the fly (``synthetic.SyntheticSamples``: a random object at a random pose in the dataset's
camera, mesh-rendered with a random albedo over a random window of the dataset's own images);
``mixed`` — each sample of a batch synthetic with probability ``synthetic_fraction``. Synthetic
samples are drawn from the run's numpy generator, so they too resume exactly.

Exact resume: a checkpoint stores the weights, Adam's state, the numpy generator (perturbations,
sampling), the torch generator (augmentation), the epoch permutation and position in it, and the
elapsed time; continuing from it gives the same losses as never stopping.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from collections import OrderedDict
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from .augment import AugmentConfig, augment_images, occlude_images, truncate_images
from .checkpoint import load_pose_checkpoint, read_pose_payload, resolve_device, save_pose_checkpoint
from .crops import clip_boxes, crop_cameras, crop_images, image_coverage, project_boxes
from .errors import PoseInputError
from .hypotheses import coarse_rotations, initial_poses, rotation_angles_deg  # noqa: F401 (re-exported)
from .mirror import mirror_inputs, mirror_symmetric, unmirror_output
from .losses import coarse_loss, refiner_loss, symmetric_point_distance, symmetric_truths
from .networks import BACKBONES, PoseNetwork, default_xy_output_scale
from .render_input import RENDER_INPUTS, layout_of, render_input_hwc, to_chw
from .samples import ObjectSample, PoseObjectSamples
from .update import apply_refiner_update
from .views import DEFAULT_VIEW_ANGLE_DEG, RENDER_VIEWS, model_centres, stack_views, view_poses

STAGES = ("coarse", "refiner")
PARTIAL_VISIB_FRACT = 0.9  # under it a sample is partial: the benchmark's cut and hidden draws
SOURCES = ("scenes", "synthetic", "mixed")
RENDERERS = ("mesh", "nerf")
LOSS_SCALES = ("diameter", "balanced", "metres")


@dataclass
class TrainConfig:
    """Everything a pose training run depends on (saved in the checkpoint and config.json)."""

    dataset: str = ""
    split: str = "train_pbr"
    stage: str = "refiner"                      # coarse | refiner
    renderer: str = "mesh"                      # mesh | nerf
    nerf_root: str | None = None                # default DATASET/nerf
    scene_ids: list[int] | None = None          # restrict to these scenes (None = all)
    source: str = "scenes"                      # scenes | synthetic | mixed (module docstring)
    synthetic_fraction: float = 0.5             # mixed: probability that a sample is synthetic
    backbone: str = "resnet34"                  # resnet34 | resnet18 | narrow
    render_input: str = "rgb"                   # rgb | rgb+alpha | rgb+normals (render_input.py)
    stem_pool: bool = True                      # False: no max-pool after the stem (networks.py)
    render_views: int = 1                       # refiner: renders per iteration, 1 | 3 | 5 (views.py)
    view_angle_deg: float = DEFAULT_VIEW_ANGLE_DEG  # how far the extra views turn the estimate (MegaPose's: 45)
    crop_size: tuple[int, int] = (64, 48)       # (width, height); MegaPose: 320 x 240
    crop_scale: float = 1.4                     # box growth of the crop camera
    batch_size: int = 16
    lr: float = 1e-4
    warmup_steps: int = 100                     # linear warm-up from lr / warmup_steps to lr
    lr_decay_steps: list[int] = field(default_factory=list)  # lr times lr_decay from each of these steps
    lr_decay: float = 0.1                       # (CosyPose's step decay); no steps: a constant lr
    weight_decay: float = 0.0                   # > 0: AdamW's decoupled decay of the conv and linear weights
                                                # (not biases or BatchNorm); 0: plain Adam, as every run before it
    steps: int | None = 1000
    minutes: float | None = None                # wall-clock budget instead of (or as well as) steps
    seed: int = 0
    device: str = "auto"
    threads: int | None = None                  # torch CPU threads (None = torch's default)
    # refiner
    refiner_iterations: int = 3
    rot_noise_deg: float = 15.0                 # std per Euler axis, object frame (MegaPose)
    xy_noise_m: float = 0.01                    # std of x and y in the camera frame (MegaPose)
    depth_noise: float = 0.05                   # std of log(z ratio)
    perturbation_pool: int = 0                  # 0: a fresh perturbation every time (MegaPose); N > 0: N fixed
                                                # perturbations per sample drawn once (a finite set to overfit)
    noise_ramp_steps: int = 0                   # > 0: the rotation and xy noise grow linearly over these steps,
    noise_ramp_start: float = 0.0               # from this fraction of their std to all of it; depth noise stays
                                                # whole (EXPERIMENTS.md: depth is read only when the rest is right)
    loss_scale: str = "diameter"                # diameter: point distances in units of each object's diameter
                                                # (a 16 mm nut weighs as much as a 20 cm glass); balanced: rotation
                                                # part in the object's diameter, xy and depth in the mean diameter
                                                # of the split's objects (translation errors count in length, as
                                                # the benchmark's cm); metres: MegaPose's
    rotation_weight: float = 1.0                # weight of the loss's rotation part (xy and depth: 1)
    border_mask: bool = False                   # refiner: blank the render where its crop lies beyond the
                                                # observed image's border, as the observed crop is there, so a
                                                # cut object is cut alike in both (crops.image_coverage)
    crop_in_image: bool = False                 # refiner: the crop box is the estimate's projected box cut to
                                                # the image (crops.clip_boxes), so an object cut by the border
                                                # is cropped about the part the image shows
    mirror_augment: float = 0.0                 # refiner: the probability that a sample's crop pair is mirrored
                                                # left-right (mirror.py: its update mapped back), objects with a
                                                # mirror plane only; 0: never, as every run before it
    xy_output_scale: float | None = None        # a new refiner's crop pixels per raw xy output (networks.py);
                                                # None: crop width / 6.4 (10 at 64 px); 1 before it existed
    # coarse
    n_hypotheses: int = 5
    positive_rot_noise_deg: float = 10.0
    negative_min_angle_deg: float = 45.0
    # samples
    min_visib_fract: float = 0.1
    min_box_px: float = 4.0
    truncate_augment: float = 0.0               # the probability that a sample's image is cut as by the image
                                                # border (augment.truncate_images); 0: never, as every run before it
    truncate_fraction: tuple[float, float] = (0.2, 0.7)  # of the visible box's side removed by such a cut
    partial_repeat: int = 1                     # samples under PARTIAL_VISIB_FRACT visible (cut by the border or
                                                # hidden by other objects: (a)'s misses) appear this many times an
                                                # epoch; 1: every sample once, as every run before it
    n_points: int = 500
    # bookkeeping
    checkpoint_every: int = 100
    render_cache_mb: float = 256.0              # 0 disables the render cache
    augment: bool = True
    augmentation: AugmentConfig = field(default_factory=AugmentConfig)

    def validate(self) -> None:
        if self.stage not in STAGES:
            raise PoseInputError(f"--stage {self.stage!r}: expected one of {STAGES}")
        if self.renderer not in RENDERERS:
            raise PoseInputError(f"--renderer {self.renderer!r}: expected one of {RENDERERS}")
        if self.backbone not in BACKBONES:
            raise PoseInputError(f"--backbone {self.backbone!r}: expected one of {BACKBONES}")
        if self.render_input not in RENDER_INPUTS:
            raise PoseInputError(f"--render-input {self.render_input!r}: expected one of {list(RENDER_INPUTS)}")
        if self.render_views not in RENDER_VIEWS:
            raise PoseInputError(f"--render-views {self.render_views}: expected one of {RENDER_VIEWS}")
        if self.render_views != 1 and self.stage != "refiner":
            raise PoseInputError(f"--render-views {self.render_views}: only the refiner sees several views")
        if not 0.0 < self.view_angle_deg <= 90.0:
            raise PoseInputError(f"--view-angle {self.view_angle_deg}: expected an angle in (0, 90] degrees")
        w, h = self.crop_size
        if w < 16 or h < 16:
            raise PoseInputError(f"--crop {w} {h}: expected at least 16 x 16 pixels")
        if not 1.0 <= self.crop_scale < math.inf:
            raise PoseInputError(f"--crop-scale {self.crop_scale}: expected a finite factor >= 1 (the crop holds the box)")
        if self.batch_size < 1:
            raise PoseInputError(f"--batch-size {self.batch_size}: expected >= 1")
        if self.steps is None and self.minutes is None:
            raise PoseInputError("--steps or --minutes: one is needed")
        if self.steps is not None and self.steps < 0:
            raise PoseInputError(f"--steps {self.steps}: expected >= 0")
        if self.minutes is not None and not 0 < self.minutes < math.inf:
            raise PoseInputError(f"--minutes {self.minutes}: expected a finite number > 0")
        if not 0 < self.lr < math.inf:  # argparse's float() takes 'nan' and 'inf'
            raise PoseInputError(f"--lr {self.lr}: expected a finite learning rate > 0")
        resolve_device(self.device)  # a device this machine lacks: refused before the data loads
        if self.warmup_steps < 0:
            raise PoseInputError(f"--warmup-steps {self.warmup_steps}: expected >= 0")
        if self.seed < 0:  # numpy's generators refuse it, after the data has loaded
            raise PoseInputError(f"--seed {self.seed}: expected >= 0")
        if self.threads is not None and self.threads < 0:
            raise PoseInputError(f"--threads {self.threads}: expected >= 0 (0: torch's default)")
        if self.checkpoint_every < 0:
            raise PoseInputError(f"--checkpoint-every {self.checkpoint_every}: expected >= 0 (0: only at the end)")
        if self.source not in SOURCES:
            raise PoseInputError(f"--source {self.source!r}: expected one of {SOURCES}")
        if not 0.0 <= self.synthetic_fraction <= 1.0:
            raise PoseInputError(f"--synthetic-fraction {self.synthetic_fraction}: expected a probability in [0, 1]")
        if self.source != "scenes" and self.perturbation_pool > 0:
            raise PoseInputError("perturbation_pool: only with --source scenes (synthetic samples never repeat)")
        if self.loss_scale not in LOSS_SCALES:
            raise PoseInputError(f"loss_scale {self.loss_scale!r}: expected one of {LOSS_SCALES}")
        if not 0 < self.rotation_weight < math.inf:
            raise PoseInputError(f"--rotation-weight {self.rotation_weight}: expected a finite number > 0")
        if self.xy_output_scale is not None and not 0 < self.xy_output_scale < math.inf:
            raise PoseInputError(f"--xy-output-scale {self.xy_output_scale}: expected a finite number > 0")
        for name, v in (("--rot-noise", self.rot_noise_deg), ("--xy-noise", self.xy_noise_m), ("--depth-noise", self.depth_noise)):
            if not 0 <= v < math.inf:
                raise PoseInputError(f"{name} {v}: expected a finite number >= 0")
        if self.refiner_iterations < 1:
            raise PoseInputError(f"--train-iterations {self.refiner_iterations}: expected >= 1")
        if self.stage != "refiner" and (self.rot_noise_deg, self.xy_noise_m, self.depth_noise,
                                        self.refiner_iterations) != (15.0, 0.01, 0.05, 3):
            raise PoseInputError("--rot-noise, --xy-noise, --depth-noise, --train-iterations: only the refiner's "
                                 "inputs are perturbed and iterated")
        if self.noise_ramp_steps < 0:
            raise PoseInputError(f"--noise-ramp {self.noise_ramp_steps}: expected a number of steps >= 0 (0: no ramp)")
        if not 0.0 <= self.noise_ramp_start <= 1.0:
            raise PoseInputError(f"--noise-ramp-start {self.noise_ramp_start}: expected a fraction in [0, 1]")
        if self.noise_ramp_steps and self.perturbation_pool > 0:
            raise PoseInputError("--noise-ramp with perturbation_pool: the pool is drawn once, it cannot grow")
        if self.partial_repeat < 1:
            raise PoseInputError(f"--partial-repeat {self.partial_repeat}: expected a count >= 1 (1: every sample once)")
        if self.crop_in_image and self.stage != "refiner":
            raise PoseInputError("--crop-in-image: only the refiner's crops follow the estimate's box")
        if self.border_mask and self.stage != "refiner":
            raise PoseInputError("--border-mask: only the refiner's renders are blanked beyond the image border")
        if not 0.0 <= self.truncate_augment <= 1.0:
            raise PoseInputError(f"--truncate-augment {self.truncate_augment}: expected a probability in [0, 1]")
        lo, hi = self.truncate_fraction
        if not 0.0 <= lo <= hi < 1.0:
            raise PoseInputError(f"truncate_fraction {self.truncate_fraction}: expected 0 <= low <= high < 1")
        if not 0.0 <= self.mirror_augment <= 1.0:
            raise PoseInputError(f"--mirror-augment {self.mirror_augment}: expected a probability in [0, 1]")
        if self.mirror_augment and (self.stage != "refiner" or self.render_views != 1):
            raise PoseInputError("--mirror-augment: only a refiner that sees one rendered view is trained on mirrored pairs")
        if self.noise_ramp_steps and self.stage != "refiner":
            raise PoseInputError("--noise-ramp: only the refiner's inputs are perturbed")
        if any(int(s) != s or s < 1 for s in self.lr_decay_steps) or list(self.lr_decay_steps) != sorted(set(self.lr_decay_steps)):
            raise PoseInputError(f"--lr-decay-steps {' '.join(map(str, self.lr_decay_steps))}: "
                                 "expected increasing step numbers >= 1")
        if not 0.0 < self.lr_decay <= 1.0:
            raise PoseInputError(f"--lr-decay {self.lr_decay}: expected a factor in (0, 1]")
        if not 0.0 <= self.weight_decay < math.inf:
            raise PoseInputError(f"--weight-decay {self.weight_decay}: expected a finite number >= 0 (0: none)")
        if not self.augment and self.augmentation.is_strong:
            raise PoseInputError("--strong-augment with --no-augment: choose one")
        if self.n_hypotheses < 2:
            raise PoseInputError(f"n_hypotheses {self.n_hypotheses}: expected >= 2 (one positive, negatives)")

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["crop_size"] = list(self.crop_size)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "TrainConfig":
        d = dict(d)
        # runs saved before loss_scale existed were trained in metres: resume them as they were
        d.setdefault("loss_scale", "metres")
        d.setdefault("xy_output_scale", 1.0)  # and their refiners had unscaled xy outputs
        aug = AugmentConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in (d.pop("augmentation", None) or {}).items()})
        names = {f.name for f in dataclasses.fields(cls)}
        kw = {k: v for k, v in d.items() if k in names}
        if "crop_size" in kw:
            kw["crop_size"] = tuple(int(v) for v in kw["crop_size"])
        if "truncate_fraction" in kw:
            kw["truncate_fraction"] = tuple(float(v) for v in kw["truncate_fraction"])
        return cls(**kw, augmentation=aug)


# -- geometry helpers -------------------------------------------------------------------------


def euler_xyz_matrices(angles_rad: np.ndarray) -> np.ndarray:
    """(N, 3, 3) rotations Rx(a) Ry(b) Rz(c) for angles (N, 3) (MegaPose's euler2mat 'sxyz')."""
    a, b, c = angles_rad[:, 0], angles_rad[:, 1], angles_rad[:, 2]
    one, zero = np.ones_like(a), np.zeros_like(a)
    Rx = np.stack([one, zero, zero, zero, np.cos(a), -np.sin(a), zero, np.sin(a), np.cos(a)], -1).reshape(-1, 3, 3)
    Ry = np.stack([np.cos(b), zero, np.sin(b), zero, one, zero, -np.sin(b), zero, np.cos(b)], -1).reshape(-1, 3, 3)
    Rz = np.stack([np.cos(c), -np.sin(c), zero, np.sin(c), np.cos(c), zero, zero, zero, one], -1).reshape(-1, 3, 3)
    # 'sxyz' static axes: x first, then y, then z -> R = Rz Ry Rx
    return Rz @ Ry @ Rx


def make_optimizer(network: torch.nn.Module, cfg: TrainConfig) -> torch.optim.Optimizer:
    """Adam at ``cfg.lr``; with ``cfg.weight_decay`` > 0, AdamW whose decay (times the scheduled
    lr, as torch applies it) shrinks only the weights of dimension >= 2: biases and BatchNorm's
    scales and shifts are left alone, as is usual for ResNets, since decaying them only fights
    the normalisation."""
    if cfg.weight_decay == 0:
        return torch.optim.Adam(network.parameters(), lr=cfg.lr)
    params = [p for p in network.parameters() if p.requires_grad]
    groups = [{"params": [p for p in params if p.ndim >= 2], "weight_decay": cfg.weight_decay},
              {"params": [p for p in params if p.ndim < 2], "weight_decay": 0.0}]
    return torch.optim.AdamW(groups, lr=cfg.lr)


def scheduled_lr(cfg: TrainConfig, step: int) -> float:
    """Learning rate of step ``step`` (0-based): linear warm-up to ``cfg.lr``, then times
    ``cfg.lr_decay`` once for every step of ``cfg.lr_decay_steps`` reached."""
    drops = sum(1 for s in cfg.lr_decay_steps if step >= s)
    return cfg.lr * min(1.0, (step + 1) / max(1, cfg.warmup_steps)) * cfg.lr_decay ** drops


def noise_scale(cfg: TrainConfig, step: int) -> float:
    """Fraction of ``rot_noise_deg`` and ``xy_noise_m`` used at step ``step`` (0-based): 1 without a
    ramp; with one, linear from ``noise_ramp_start`` at step 0 to 1 at ``noise_ramp_steps``. A
    function of the step alone, so a resumed run perturbs as one that never stopped."""
    if cfg.noise_ramp_steps <= 0:
        return 1.0
    t = min(1.0, step / cfg.noise_ramp_steps)
    return cfg.noise_ramp_start + (1.0 - cfg.noise_ramp_start) * t


def epoch_items(samples: PoseObjectSamples, partial_repeat: int) -> np.ndarray:
    """The sample indices one epoch visits, in order (the epoch shuffles them): each sample once,
    and a partial one (``visib_fract`` under PARTIAL_VISIB_FRACT) ``partial_repeat`` times. With 1
    it is ``arange(len(samples))``, so a permutation of it is the one every earlier run drew."""
    counts = [partial_repeat if s.visib_fract < PARTIAL_VISIB_FRACT else 1 for s in samples.items]
    return np.repeat(np.arange(len(samples)), counts)


def perturb_poses(T: np.ndarray, rng: np.random.Generator, rot_deg: float, xy_m: float, depth_ratio: float) -> np.ndarray:
    """Ground-truth poses (B, 4, 4) with MegaPose-style noise (see the module docstring)."""
    B = len(T)
    out = T.copy()
    R_noise = euler_xyz_matrices(np.deg2rad(rng.normal(0.0, rot_deg, size=(B, 3))))
    out[:, :3, :3] = T[:, :3, :3] @ R_noise
    out[:, :2, 3] += rng.normal(0.0, xy_m, size=(B, 2))
    out[:, 2, 3] *= np.exp(rng.normal(0.0, depth_ratio, size=B))
    return out


def safe_project_boxes(K: np.ndarray, T: np.ndarray, points: np.ndarray, fallback: np.ndarray) -> np.ndarray:
    """project_boxes per sample; a pose whose points reach behind the camera (a wild early update)
    keeps its ``fallback`` box instead of stopping the run."""
    try:
        return project_boxes(K, T, points)
    except ValueError:
        pass
    out = np.array(fallback, dtype=np.float64, copy=True)
    for b in range(len(T)):
        try:
            out[b] = project_boxes(K[b], T[b:b + 1], points)[0]
        except ValueError:
            pass
    return out


# -- rendering ---------------------------------------------------------------------------------


class RenderCache:
    """Renders keyed by (object, pose, crop camera, size), both quantised to float32, LRU-bounded."""

    def __init__(self, max_mb: float):
        self.max_bytes = int(max_mb * 2 ** 20)
        self.bytes = 0
        self.store: OrderedDict[bytes, np.ndarray] = OrderedDict()
        self.hits = self.misses = 0

    @staticmethod
    def key(obj_id: int, K: np.ndarray, T: np.ndarray, w: int, h: int) -> bytes:
        return (np.array([obj_id, w, h], np.int64).tobytes() + K.astype(np.float32).tobytes()
                + T[:3].astype(np.float32).tobytes())

    def get(self, k: bytes):
        v = self.store.get(k)
        if v is None:
            self.misses += 1
            return None
        self.hits += 1
        self.store.move_to_end(k)
        return v

    def put(self, k: bytes, v: np.ndarray) -> None:
        if self.max_bytes <= 0 or k in self.store:
            return
        self.store[k] = v
        self.bytes += v.nbytes
        while self.bytes > self.max_bytes and self.store:
            _, old = self.store.popitem(last=False)
            self.bytes -= old.nbytes


def render_crops(renderers: dict, obj_ids: list[int], K_crop: np.ndarray, T: np.ndarray, w: int, h: int,
                 cache: RenderCache | None = None, channels: int = 3) -> np.ndarray:
    """(B, h, w, channels) float32 network inputs (``render_input``'s layouts): one
    render_batch call per object for the views not cached."""
    B = len(obj_ids)
    out = np.zeros((B, h, w, channels), np.float32)
    todo: dict[int, list[int]] = {}
    keys: list[bytes | None] = [None] * B
    for b, oid in enumerate(obj_ids):
        if cache is not None:
            keys[b] = cache.key(oid, K_crop[b], T[b], w, h)
            hit = cache.get(keys[b])
            if hit is not None:
                out[b] = hit
                continue
        todo.setdefault(oid, []).append(b)
    for oid, idx in todo.items():
        r = render_input_hwc(renderers[oid].render_batch(K_crop[idx], T[idx], w, h), channels, K_crop[idx])
        out[idx] = r
        if cache is not None:
            for j, b in enumerate(idx):
                cache.put(keys[b], r[j].copy())
    return out


# -- the trainer -------------------------------------------------------------------------------


class StepTimer:
    """Seconds of one step per phase (render / network / other), wall clock and process CPU time
    (all threads): on a shared machine the wall clock includes waiting for a core, CPU time does not."""

    PHASES = ("render", "network", "other")

    def __init__(self):
        self.wall = dict.fromkeys(self.PHASES, 0.0)
        self.cpu = dict.fromkeys(self.PHASES, 0.0)
        self.start()

    def start(self) -> None:
        self._mark = (time.perf_counter(), time.process_time())

    def lap(self, phase: str) -> None:
        """Charge the time since the last mark to ``phase``."""
        w, c = time.perf_counter(), time.process_time()
        self.wall[phase] += w - self._mark[0]
        self.cpu[phase] += c - self._mark[1]
        self._mark = (w, c)

    def record(self) -> dict:
        """The phases' wall seconds, ``<phase>_cpu`` CPU seconds, and both totals."""
        return {**self.wall, **{f"{k}_cpu": v for k, v in self.cpu.items()},
                "seconds": sum(self.wall.values()), "cpu_seconds": sum(self.cpu.values())}


class PoseTrainer:
    """Trains one PoseNetwork (``cfg.stage``) on ``samples`` with ``renderers`` ({obj id: renderer})."""

    def __init__(self, cfg: TrainConfig, samples: PoseObjectSamples, renderers: dict, network: PoseNetwork | None = None,
                 init_from: str | None = None, mirror_objects=None):
        """``mirror_objects``: the object ids with a mirror plane, which ``cfg.mirror_augment`` may
        mirror (default: found from the renderers' meshes, ``mirror.mirror_plane``)."""
        cfg.validate()
        self.cfg = cfg
        self.samples = samples
        self.renderers = renderers
        self.device = resolve_device(cfg.device)
        if cfg.threads:
            torch.set_num_threads(int(cfg.threads))
        torch.manual_seed(cfg.seed)  # the network's initial weights
        self.network = (network or new_network(cfg)).to(self.device)
        if cfg.stage == "refiner":  # record the scale in use (an --init network brings its own)
            cfg.xy_output_scale = self.network.xy_output_scale
        # and its layout, so that --resume rebuilds the same network
        cfg.render_input, cfg.stem_pool = layout_of(self.network.render_channels), self.network.stem_pool
        cfg.render_views = self.network.render_views
        self.init_from = init_from
        self.optimizer = make_optimizer(self.network, cfg)
        self.rng = np.random.default_rng(cfg.seed)
        self.aug_gen = torch.Generator().manual_seed(cfg.seed + 1)
        # its own stream, so that a run without mirroring draws what every earlier run drew
        self.mirror_rng = np.random.default_rng([cfg.seed, 3])
        self.truncate_rng = np.random.default_rng([cfg.seed, 4])  # likewise for --truncate-augment's cuts
        self.mirror_objects: set[int] = set()
        if cfg.mirror_augment:
            self.mirror_objects = self._mirror_objects(mirror_objects)
        self.step = 0
        self.epoch = 0
        self.epoch_items = epoch_items(samples, cfg.partial_repeat)
        self.perm = self.rng.permutation(self.epoch_items)
        self.pos = 0
        self.elapsed = 0.0
        self.cache = RenderCache(cfg.render_cache_mb) if (cfg.stage == "coarse" and cfg.render_cache_mb > 0) else None
        self.rotations = coarse_rotations()
        self.history: list[dict] = []
        self.synthetic = None
        if cfg.source != "scenes":
            from .synthetic import SyntheticSamples

            self.synthetic = SyntheticSamples(samples)
        self.pool = None
        if cfg.stage == "refiner" and cfg.perturbation_pool > 0:
            # drawn from its own generator so the pool does not depend on where training stops
            pool_rng = np.random.default_rng([cfg.seed, 2])
            T_gt = np.stack([s.T_cam_obj for s in samples.items])
            flat = np.repeat(T_gt, cfg.perturbation_pool, axis=0)
            self.pool = perturb_poses(flat, pool_rng, cfg.rot_noise_deg, cfg.xy_noise_m, cfg.depth_noise
                                      ).reshape(len(samples), cfg.perturbation_pool, 4, 4)

    def _mirror_objects(self, given) -> set[int]:
        if given is not None:
            return {int(o) for o in given}
        meshes = {o: getattr(self.renderers.get(o), "mesh", None) for o in self.samples.obj_ids}
        lacking = [o for o, m in meshes.items() if m is None]
        if lacking:
            raise PoseInputError(f"--mirror-augment: object {lacking[0]}'s renderer has no mesh to check for a mirror "
                                 "plane (pass mirror_objects)")
        return {o for o, ok in mirror_symmetric(meshes).items() if ok}

    # sampling ---------------------------------------------------------------------------------
    def next_indices(self, n: int | None = None) -> list[int]:
        """The next ``n`` (default a batch) sample indices: epochs of random permutations, wrapping mid-batch."""
        n = self.cfg.batch_size if n is None else n
        out = []
        while len(out) < n:
            if self.pos >= len(self.perm):
                self.epoch += 1
                self.perm = self.rng.permutation(self.epoch_items)
                self.pos = 0
            take = min(n - len(out), len(self.perm) - self.pos)
            out.extend(int(i) for i in self.perm[self.pos:self.pos + take])
            self.pos += take
        return out

    def lr_at(self, step: int) -> float:
        return scheduled_lr(self.cfg, step)

    # inputs -----------------------------------------------------------------------------------
    def batch_inputs(self, idx: list[int], augment: bool, n_synthetic: int = 0) -> dict:
        """The batch of samples ``idx`` followed by ``n_synthetic`` synthetic ones (drawn now).
        ``observe(K_crop)`` gives every sample's observed crop at crop cameras ``K_crop``."""
        items = [self.samples[i] for i in idx]
        images = torch.stack([self.samples.image(s.image) for s in items]) if items else None
        if augment and items:
            images = augment_images(images, self.aug_gen, self.cfg.augmentation)
            images = occlude_images(images, [s.box for s in items], self.aug_gen, self.cfg.augmentation)
            # last, so the cut stays 0 as the image's real border does (blur does not cross it)
            images = truncate_images(images, [s.box for s in items], self.truncate_rng, self.cfg.truncate_augment,
                                     self.cfg.truncate_fraction)
        scenes = self.synthetic.draw(n_synthetic, self.rng) if n_synthetic else []
        items = items + [sc.as_object_sample() for sc in scenes]
        obj_ids = [s.obj_id for s in items]
        K_all = np.stack([s.K for s in items])
        n_real = len(idx)

        def observe(K_crop: np.ndarray) -> torch.Tensor:
            w, h = self.cfg.crop_size
            parts = []
            if n_real:
                parts.append(crop_images(images, K_all[:n_real], K_crop[:n_real], w, h))
            if scenes:
                parts.append(self.synthetic.observe(scenes, K_crop[n_real:], w, h, augment, self.cfg.augmentation))
            return torch.cat(parts).to(self.device)

        return {
            "items": items, "images": images, "obj_ids": obj_ids, "observe": observe, "synthetic": scenes,
            "K": K_all,
            "T_gt": np.stack([s.T_cam_obj for s in items]),
            "boxes": np.stack([s.box for s in items]),
            "points": np.stack([self.samples.points[o] for o in obj_ids]),
            "syms": self.samples.stacked_symmetries(obj_ids),
        }

    def observed_crops(self, images: torch.Tensor, K: np.ndarray, K_crop: np.ndarray) -> torch.Tensor:
        w, h = self.cfg.crop_size
        return crop_images(images, K, K_crop, w, h).to(self.device)

    # refiner ----------------------------------------------------------------------------------
    def refine(self, batch: dict, T_start: np.ndarray, timer: StepTimer, with_loss: bool = True, mirror: bool = False):
        """``refiner_iterations`` render-and-compare updates from T_start; returns (mean loss or None, T_final).
        With ``mirror`` (training), each sample of an object in ``mirror_objects`` is mirrored with
        probability ``mirror_augment``, drawn once for all its iterations."""
        cfg, dev = self.cfg, self.device
        w, h = cfg.crop_size
        K = batch["K"]
        pts_np = batch["points"]
        pts = torch.as_tensor(pts_np, dtype=torch.float64, device=dev)
        T_gt = torch.as_tensor(batch["T_gt"], dtype=torch.float64, device=dev)
        syms = torch.as_tensor(batch["syms"], dtype=torch.float64, device=dev)
        scale = translation_scale = None
        if cfg.loss_scale in ("diameter", "balanced"):
            scale = torch.tensor([self.samples.diameters[o] for o in batch["obj_ids"]], dtype=torch.float64, device=dev)
        if cfg.loss_scale == "balanced":
            translation_scale = torch.full_like(scale, float(np.mean(list(self.samples.diameters.values()))))
        truths = symmetric_truths(T_gt, pts, syms) if with_loss else None  # one set for 3 parts x iterations
        T = T_start.copy()
        prev_boxes = batch["boxes"]
        losses = []
        flip = None
        if mirror and cfg.mirror_augment:
            flip = (self.mirror_rng.random(len(T)) < cfg.mirror_augment) & np.isin(batch["obj_ids"], list(self.mirror_objects))
            flip = torch.as_tensor(flip, device=dev) if flip.any() else None
        for _ in range(cfg.refiner_iterations):
            boxes = np.stack([safe_project_boxes(K[b:b + 1], T[b:b + 1], pts_np[b], prev_boxes[b:b + 1])[0]
                              for b in range(len(T))])
            prev_boxes = boxes
            if cfg.crop_in_image and batch["images"] is not None:
                boxes = self.clip_real_boxes(boxes, batch)
            K_crop = crop_cameras(K, boxes, w, h, cfg.crop_scale)
            obs = batch["observe"](K_crop)
            timer.lap("other")
            rend = to_chw(self.render_estimates(batch, K_crop, T), dev)
            if cfg.border_mask and batch["images"] is not None:
                rend = self.blank_beyond_border(rend, batch, K_crop)
            timer.lap("render")
            if flip is not None:  # the mirrored pairs' outputs mapped back, so the loss sees the pose's own update
                obs_m, rend_m = mirror_inputs(obs, rend, self.network.render_channels)
                f4 = flip[:, None, None, None]
                out = self.network(torch.where(f4, obs_m, obs), torch.where(f4, rend_m, rend))
                out = torch.where(flip[:, None], unmirror_output(out), out)
            else:
                out = self.network(obs, rend)
            T_in = torch.as_tensor(T, dtype=torch.float64, device=dev)
            K_crop_t = torch.as_tensor(K_crop, dtype=torch.float64, device=dev)
            if with_loss:
                losses.append(refiner_loss(T_in, K_crop_t, out, T_gt, pts, syms, scale, cfg.rotation_weight,
                                           translation_scale, truths))
            T = apply_refiner_update(T_in, K_crop_t, out).detach().cpu().numpy()
            timer.lap("network")
        return (torch.stack(losses).mean() if with_loss else None), T

    @staticmethod
    def n_real(batch: dict) -> int:
        """How many of the batch's samples are real (they come first, the synthetic ones after)."""
        return len(batch["items"]) - len(batch["synthetic"])

    @staticmethod
    def clip_real_boxes(boxes: np.ndarray, batch: dict) -> np.ndarray:
        """``boxes`` with the real samples' cut to their image (crops.clip_boxes); the synthetic
        ones come after them and are composited inside their windows: left whole."""
        n = PoseTrainer.n_real(batch)
        H, W = batch["images"].shape[-2:]
        out = np.array(boxes, dtype=np.float64, copy=True)
        out[:n] = clip_boxes(out[:n], W, H)
        return out

    @staticmethod
    def blank_beyond_border(rend: torch.Tensor, batch: dict, K_crop: np.ndarray) -> torch.Tensor:
        """``rend`` with the real samples' renders zero where their crops leave the image (the
        synthetic ones come after them and are composited inside their windows: left whole)."""
        n = PoseTrainer.n_real(batch)
        H, W = batch["images"].shape[-2:]
        w, h = rend.shape[-1], rend.shape[-2]
        cover = image_coverage(batch["K"][:n], K_crop[:n], w, h, (W, H)).to(rend.device, rend.dtype)
        return torch.cat([rend[:n] * cover, rend[n:]])

    def render_estimates(self, batch: dict, K_crop: np.ndarray, T: np.ndarray) -> np.ndarray:
        """(B, h, w, C x views) refiner input: the renders at the estimates T and, with several
        ``render_views``, at their turned copies (views.py), all at the crop cameras K_crop."""
        w, h = self.cfg.crop_size
        V, C = self.network.render_views, self.network.render_channels
        T_views = view_poses(T, model_centres(batch["points"]), V, self.cfg.view_angle_deg).reshape(-1, 4, 4)
        obj_rep = [o for o in batch["obj_ids"] for _ in range(V)]
        x = render_crops(self.renderers, obj_rep, np.repeat(K_crop, V, axis=0), T_views, w, h, self.cache, C)
        return stack_views(x, V)

    def perturbed_starts(self, idx: list[int], T_gt: np.ndarray) -> np.ndarray:
        """The refiner's starting poses for this step: a draw from the fixed pool, or a fresh
        perturbation of ``T_gt`` at this step's share of the noise (``noise_scale``)."""
        cfg = self.cfg
        if self.pool is not None:
            return self.pool[idx, self.rng.integers(cfg.perturbation_pool, size=len(idx))]
        k = noise_scale(cfg, self.step)
        return perturb_poses(T_gt, self.rng, k * cfg.rot_noise_deg, k * cfg.xy_noise_m, cfg.depth_noise)

    def refiner_loss_for(self, idx: list[int], timer: StepTimer, n_synthetic: int = 0) -> torch.Tensor:
        batch = self.batch_inputs(idx, self.cfg.augment, n_synthetic)
        loss, _ = self.refine(batch, self.perturbed_starts(idx, batch["T_gt"]), timer, mirror=True)
        return loss

    # coarse -----------------------------------------------------------------------------------
    def coarse_hypotheses(self, item: ObjectSample) -> tuple[np.ndarray, np.ndarray, list]:
        """(n, 4, 4) box-fitted hypotheses, (n,) labels with one 1, and cache ids per hypothesis."""
        cfg = self.cfg
        R_gt = item.T_cam_obj[:3, :3]
        R_pos = R_gt @ euler_xyz_matrices(np.deg2rad(self.rng.normal(0.0, cfg.positive_rot_noise_deg, size=(1, 3))))[0]
        syms = self.samples.symmetries[item.obj_id]
        # angle of every coarse rotation to every symmetric copy of the truth (R_gt S_R)
        ang = rotation_angles_deg(self.rotations, R_gt[None] @ syms[:, :3, :3]).min(axis=1)
        far = np.nonzero(ang >= cfg.negative_min_angle_deg)[0]
        n_neg = cfg.n_hypotheses - 1
        neg = self.rng.choice(far, n_neg, replace=len(far) < n_neg)
        order = self.rng.permutation(cfg.n_hypotheses)  # where the positive lands
        Rs = np.concatenate([R_pos[None], self.rotations[neg]])[order]
        labels = (order == 0).astype(np.float32)
        T = initial_poses(Rs, item.K, item.box, self.samples.points[item.obj_id])
        return T, labels, Rs

    def coarse_logits(self, batch: dict, timer: StepTimer):
        cfg, dev = self.cfg, self.device
        w, h = cfg.crop_size
        n = cfg.n_hypotheses
        Ts, labels = [], []
        for item in batch["items"]:
            T, lab, _ = self.coarse_hypotheses(item)
            Ts.append(T)
            labels.append(lab)
        T = np.concatenate(Ts)
        K_crop = crop_cameras(batch["K"], batch["boxes"], w, h, cfg.crop_scale)
        obs = batch["observe"](K_crop).repeat_interleave(n, dim=0)
        obj_rep = [o for o in batch["obj_ids"] for _ in range(n)]
        timer.lap("other")
        rend = to_chw(render_crops(self.renderers, obj_rep, np.repeat(K_crop, n, axis=0), T, w, h, self.cache,
                                   self.network.render_channels), dev)
        timer.lap("render")
        logits = self.network(obs, rend)
        timer.lap("network")
        return logits, torch.as_tensor(np.concatenate(labels), device=dev)

    def coarse_loss_for(self, idx: list[int], timer: StepTimer, n_synthetic: int = 0) -> torch.Tensor:
        logits, labels = self.coarse_logits(self.batch_inputs(idx, self.cfg.augment, n_synthetic), timer)
        return coarse_loss(logits, labels)

    # one optimisation step --------------------------------------------------------------------
    def batch_split(self) -> tuple[list[int], int]:
        """(scene sample indices, number of synthetic samples) of the next batch, by ``source``."""
        cfg = self.cfg
        if cfg.source == "scenes":
            return self.next_indices(), 0
        if cfg.source == "synthetic":
            return [], cfg.batch_size
        n_syn = int((self.rng.random(cfg.batch_size) < cfg.synthetic_fraction).sum())
        return self.next_indices(cfg.batch_size - n_syn), n_syn

    def train_step(self, idx: list[int] | None = None, n_synthetic: int = 0) -> dict:
        """One step on ``idx`` + ``n_synthetic`` synthetic samples (default: the next batch by
        ``source``). Returns loss and timings."""
        self.network.train()
        if idx is None and not n_synthetic:
            idx, n_synthetic = self.batch_split()
        for g in self.optimizer.param_groups:
            g["lr"] = self.lr_at(self.step)
        timer = StepTimer()
        loss = (self.refiner_loss_for if self.cfg.stage == "refiner" else self.coarse_loss_for)(idx, timer, n_synthetic)
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.optimizer.step()
        timer.lap("network")
        rec = {"step": self.step + 1, "loss": float(loss.detach()), **timer.record()}
        self.step += 1
        self.elapsed += rec["seconds"]
        self.history.append(rec)
        return rec

    def done(self) -> bool:
        cfg = self.cfg
        if cfg.steps is not None and self.step >= cfg.steps:
            return True
        return cfg.minutes is not None and self.elapsed >= cfg.minutes * 60.0

    def train(self, out_dir: str | Path | None = None, progress: bool = True) -> dict:
        """Steps until ``steps`` or ``minutes``; checkpoints every ``checkpoint_every`` and at the end."""
        from tqdm import tqdm

        cfg = self.cfg
        total = cfg.steps if cfg.steps is not None else None
        bar = tqdm(total=total, initial=self.step, disable=not progress, unit="step", dynamic_ncols=True,
                   desc=f"pose {cfg.stage} ({cfg.renderer})")
        sums = dict.fromkeys(("render", "network", "other", "seconds", "render_cpu", "network_cpu", "other_cpu",
                              "cpu_seconds"), 0.0)
        n = 0
        while not self.done():
            rec = self.train_step()
            n += 1
            for k in sums:
                sums[k] += rec[k]
            bar.update(1)
            bar.set_postfix(loss=f"{rec['loss']:.4g}", render=f"{rec['render']:.2f}s", net=f"{rec['network']:.2f}s")
            if out_dir is not None and cfg.checkpoint_every and self.step % cfg.checkpoint_every == 0:
                self.save(out_dir)
        bar.close()
        if out_dir is not None:
            self.save(out_dir)
        return self.summary(sums, n)

    def summary(self, sums: dict, n: int) -> dict:
        per = {k: (v / n if n else 0.0) for k, v in sums.items()}
        out = {"steps": self.step, "steps_this_run": n, "elapsed_s": self.elapsed,
               "s_per_step": per["seconds"], "render_s_per_step": per["render"],
               "network_s_per_step": per["network"], "other_s_per_step": per["other"],
               "cpu_s_per_step": per["cpu_seconds"], "render_cpu_s_per_step": per["render_cpu"],
               "network_cpu_s_per_step": per["network_cpu"], "other_cpu_s_per_step": per["other_cpu"],
               "last_loss": self.history[-1]["loss"] if self.history else None}
        if self.cache is not None:
            out["render_cache"] = {"hits": self.cache.hits, "misses": self.cache.misses, "mb": self.cache.bytes / 2 ** 20}
        return out

    # checkpoints ------------------------------------------------------------------------------
    def resume_state(self) -> dict:
        return {
            "numpy_rng": json.dumps(self.rng.bit_generator.state),
            "augment_rng": self.aug_gen.get_state(),
            "mirror_rng": json.dumps(self.mirror_rng.bit_generator.state),
            "truncate_rng": json.dumps(self.truncate_rng.bit_generator.state),
            "torch_rng": torch.get_rng_state(),
            "epoch": self.epoch, "pos": self.pos,
            "perm": torch.as_tensor(self.perm, dtype=torch.int64),
            "elapsed": self.elapsed,
        }

    def save(self, out_dir: str | Path) -> Path:
        extra = {"dataset": self.samples.describe(), "resume": self.resume_state(),
                 "init_from": self.init_from, "history_tail": self.history[-20:]}
        return save_pose_checkpoint(out_dir, self.network, self.optimizer, self.step, self.cfg.to_dict(), extra)

    def load_resume(self, path: str | Path) -> None:
        """Continue exactly where the checkpoint stopped (weights, Adam, generators, sampler)."""
        payload = read_pose_payload(path)
        self.network.load_state_dict(payload["network"])
        self.optimizer.load_state_dict(payload["optimizer"])
        st = payload["extra"]["resume"]
        self.rng.bit_generator.state = json.loads(st["numpy_rng"])
        self.aug_gen.set_state(st["augment_rng"])
        if "mirror_rng" in st:  # saved before it existed: such a run never mirrored
            self.mirror_rng.bit_generator.state = json.loads(st["mirror_rng"])
        if "truncate_rng" in st:  # likewise: such a run never cut
            self.truncate_rng.bit_generator.state = json.loads(st["truncate_rng"])
        torch.set_rng_state(st["torch_rng"])
        self.epoch, self.pos = int(st["epoch"]), int(st["pos"])
        self.perm = st["perm"].numpy().copy()
        self.elapsed = float(st["elapsed"])
        self.step = int(payload["step"])


def new_network(cfg: TrainConfig) -> PoseNetwork:
    """The untrained network of ``cfg.stage`` (a refiner with its xy output scale)."""
    channels = RENDER_INPUTS[cfg.render_input]
    if cfg.stage != "refiner":
        return PoseNetwork(cfg.stage, cfg.backbone, render_channels=channels, stem_pool=cfg.stem_pool)
    scale = cfg.xy_output_scale if cfg.xy_output_scale is not None else default_xy_output_scale(cfg.crop_size[0])
    return PoseNetwork(cfg.stage, cfg.backbone, render_channels=channels, xy_output_scale=scale,
                       stem_pool=cfg.stem_pool, render_views=cfg.render_views)


def init_network(path: str | Path, stage: str) -> PoseNetwork:
    """The weights of an earlier run for fine-tuning (``--init``): a checkpoint of the same stage."""
    return load_pose_checkpoint(path, device="cpu", head=stage).network.train()


# -- evaluation used by tests and the benchmark -------------------------------------------------


@torch.no_grad()
def refiner_point_error(trainer: PoseTrainer, idx: list[int], n_draws: int = 4, seed: int = 1234,
                        iterations: int | None = None, use_pool: bool = False) -> tuple[float, float]:
    """Mean symmetric point distance (mean absolute coordinate difference over model points, metres)
    of perturbed ground-truth poses before and after refinement by ``trainer.network``, over
    ``n_draws`` fresh perturbations of each sample in ``idx`` -- or, with ``use_pool``, over the
    trainer's fixed perturbation pool. No augmentation; the trainer's generators are not touched."""
    net = trainer.network
    was_training = net.training
    net.eval()
    rng = np.random.default_rng(seed)
    cfg = trainer.cfg
    before, after = [], []
    saved_iters = cfg.refiner_iterations
    if iterations is not None:
        cfg.refiner_iterations = iterations
    try:
        draws = range(trainer.pool.shape[1]) if use_pool else range(n_draws)
        for d in draws:
            batch = trainer.batch_inputs(idx, augment=False)
            T0 = trainer.pool[idx, d] if use_pool else perturb_poses(batch["T_gt"], rng, cfg.rot_noise_deg,
                                                                     cfg.xy_noise_m, cfg.depth_noise)
            _, T1 = trainer.refine(batch, T0, StepTimer(), with_loss=False)
            T_gt = torch.as_tensor(batch["T_gt"], dtype=torch.float64)
            pts = torch.as_tensor(batch["points"], dtype=torch.float64)
            syms = torch.as_tensor(batch["syms"], dtype=torch.float64)
            for T, acc in ((T0, before), (T1, after)):
                Tt = torch.as_tensor(T, dtype=torch.float64)
                acc.append(symmetric_point_distance(Tt[:, :3, :3], Tt[:, :3, 3], T_gt, pts, syms).numpy())
    finally:
        cfg.refiner_iterations = saved_iters
        net.train(was_training)
    return float(np.concatenate(before).mean()), float(np.concatenate(after).mean())
