"""On-the-fly synthetic pose-training samples (DESIGN §7, "cheap data where it serves").

A sample is a random object of the dataset at a random ground-truth pose in a virtual camera
(the dataset's own K and image size, taken from a random training image): a uniform random
rotation, then distance and image position fitted (``hypotheses.initial_poses``) so the
object's projected box has a random size drawn from the sizes the split's own objects have,
at a random place in the image.

Its observed image exists only through crop cameras: ``SyntheticSamples.observe(scenes, K_crop)``
renders the object *at* each crop camera (the refiner's crop of the current estimate, the coarse
crop of the box) with the mesh ray caster, shaded with a random albedo, ambient and light
strength (Lambert, a light at the camera), supersampled 2 x 2 so edges are anti-aliased like a
photograph, and composites it over a background: a random window of one of the dataset's own
images (the training split's rgb and the captures' images listed in the index), resampled into
the crop through the same ``crop_images`` the real images go through. The window is fixed per
sample (a virtual full image), so every iteration of the refiner sees the same scene. Then
Gaussian noise and the usual augmentation (``augment.py``), drawn from a per-sample seed, so
all iterations see the same brightness/contrast/blur.

Everything random is drawn from the numpy generator passed to ``draw`` (the trainer's), so a
run's samples are fixed by its seed and an exactly resumed run draws the same ones.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F
from PIL import Image

from ..data.index import DatasetIndex
from .augment import AugmentConfig, augment_images
from .crops import crop_images, project_boxes
from .errors import PoseInputError
from .hypotheses import initial_poses
from .renderers import MeshRenderer, load_renderers
from .samples import ObjectSample, PoseObjectSamples

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")


@dataclass
class SyntheticConfig:
    """Ranges of the random draws (uniform unless said)."""

    box_scale: tuple[float, float] = (0.8, 1.25)     # times a size drawn from the split's object boxes
    albedo: tuple[float, float] = (0.05, 1.0)        # per channel
    ambient: tuple[float, float] = (0.05, 0.5)
    light: tuple[float, float] = (0.4, 1.1)
    window: tuple[float, float] = (0.3, 1.0)         # background window side / largest that fits
    noise_std: tuple[float, float] = (0.0, 0.03)     # Gaussian pixel noise, [0, 1] units
    supersample: int = 2                             # object rendered at s x s rays per pixel


@dataclass(frozen=True)
class SyntheticScene:
    """One synthetic sample: the object, its pose in the virtual camera, and how it looks."""

    obj_id: int
    K: np.ndarray            # (3, 3) virtual camera, our pixel convention
    size: tuple[int, int]    # virtual image (width, height)
    T_cam_obj: np.ndarray    # (4, 4) ground truth
    box: np.ndarray          # (4,) xyxy projected model box, clipped to the image
    background: int          # index into SyntheticSamples.backgrounds
    K_background: np.ndarray  # (3, 3): the background image seen as a camera (window of it = virtual image)
    albedo: np.ndarray       # (3,)
    ambient: float
    light: float
    noise_std: float
    seed: int                # augmentation and noise draws

    def as_object_sample(self) -> ObjectSample:
        """The ``ObjectSample`` the trainer's code paths read (image -1: not a dataset image)."""
        return ObjectSample(-1, -1, -1, -1, self.obj_id, self.K, self.box, self.T_cam_obj, 1.0)


def background_paths(index: DatasetIndex, split: str, obj_ids=None) -> list[str]:
    """Relative paths of the images backgrounds are cut from: the split's rgb and the captures'
    images of ``obj_ids`` (all captures if None) — never another object's capture, so held-out
    test objects do not leak into training through the backgrounds."""
    keep = None if obj_ids is None else {f"obj_{int(i):06d}" for i in obj_ids}
    out = []
    for rel in sorted(index.files):
        parts = rel.split("/")
        if not rel.lower().endswith(IMAGE_SUFFIXES):
            continue
        if (parts[0] == split and len(parts) == 4 and parts[2] == "rgb") or \
                (parts[0] == "captures" and len(parts) == 4 and parts[2] == "images"
                 and (keep is None or parts[1] in keep)):
            out.append(rel)
    return out


def random_rotations(n: int, rng: np.random.Generator) -> np.ndarray:
    """(n, 3, 3) rotations uniform on SO(3) (normalised Gaussian quaternions)."""
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = q.T
    return np.stack([
        1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w),
        2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w),
        2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], axis=1).reshape(n, 3, 3)


def _uniform(rng: np.random.Generator, lo_hi, size=None):
    return rng.uniform(lo_hi[0], lo_hi[1], size=size)


class SyntheticSamples:
    """Draws synthetic samples for the objects of ``samples`` (a PoseObjectSamples of a training
    split: its cameras, box sizes, model points) and renders their observed crops."""

    def __init__(self, samples: PoseObjectSamples, cfg: SyntheticConfig | None = None, image_cache: int = 256):
        self.cfg = cfg or SyntheticConfig()
        self.samples = samples
        self.obj_ids = list(samples.obj_ids)
        index = samples.dataset.index
        self.root = index.root
        self.backgrounds = background_paths(index, samples.split, self.obj_ids)
        if not self.backgrounds:
            raise PoseInputError(f"{index.index_path}: no {samples.split}/*/rgb or captures/*/images files for backgrounds")
        # the observed object: the mesh, white, no ambient; albedo/ambient/light are applied per sample
        meshes = load_renderers(self.root, "mesh", self.obj_ids)
        self.white = {o: MeshRenderer(r.mesh, albedo=(1.0, 1.0, 1.0), ambient=0.0) for o, r in meshes.items()}
        # virtual cameras: the training images' own (K, size), one per image
        cams = {}
        for s in samples.items:
            if s.image not in cams:
                w, h = Image.open(self.root / samples.dataset.samples[s.image].rgb).size
                cams[s.image] = (s.K, (w, h))
        self.cameras = [cams[k] for k in sorted(cams)]
        # object box sizes (geometric mean side of the full projected box, pixels) seen in the split;
        # an instance reaching behind the camera (a close object, still partly visible) has no
        # finite full box and gives no size
        sizes = []
        for s in samples.items:
            try:
                b = project_boxes(s.K, s.T_cam_obj[None], samples.points[s.obj_id])[0]
            except ValueError:
                continue
            sizes.append(np.sqrt((b[2] - b[0]) * (b[3] - b[1])))
        if not sizes:
            raise PoseInputError(f"{index.index_path}: no {samples.split} object wholly in front of the camera "
                             "to take synthetic box sizes from")
        self.box_sizes = np.asarray(sizes, dtype=np.float64)
        self._images: OrderedDict[int, torch.Tensor] = OrderedDict()
        self._image_cache = image_cache

    # drawing ---------------------------------------------------------------------------------
    def draw(self, n: int, rng: np.random.Generator) -> list[SyntheticScene]:
        """``n`` random samples, every draw from ``rng``."""
        cfg = self.cfg
        out = []
        for _ in range(n):
            oid = self.obj_ids[int(rng.integers(len(self.obj_ids)))]
            K, (w, h) = self.cameras[int(rng.integers(len(self.cameras)))]
            side = float(self.box_sizes[int(rng.integers(len(self.box_sizes)))] * _uniform(rng, cfg.box_scale))
            side = min(side, 0.9 * min(w, h))
            cx, cy = _uniform(rng, (side / 2, w - side / 2)), _uniform(rng, (side / 2, h - side / 2))
            R = random_rotations(1, rng)
            pts = self.samples.points[oid]
            T = initial_poses(R, K, np.array([cx - side / 2, cy - side / 2, cx + side / 2, cy + side / 2]), pts)[0]
            box = project_boxes(K, T[None], pts)[0]
            box = np.clip(box, 0.0, [w, h, w, h])
            bg = int(rng.integers(len(self.backgrounds)))
            bw, bh = self._background_size(bg)
            s = min(bw / w, bh / h) * _uniform(rng, cfg.window)
            ox, oy = _uniform(rng, (0.0, bw - s * w)), _uniform(rng, (0.0, bh - s * h))
            K_bg = np.array([[s, 0.0, ox], [0.0, s, oy], [0.0, 0.0, 1.0]]) @ K
            out.append(SyntheticScene(
                oid, K, (w, h), T, box, bg, K_bg, _uniform(rng, cfg.albedo, 3), float(_uniform(rng, cfg.ambient)),
                float(_uniform(rng, cfg.light)), float(_uniform(rng, cfg.noise_std)), int(rng.integers(2 ** 62))))
        return out

    # images ----------------------------------------------------------------------------------
    def _background_size(self, i: int) -> tuple[int, int]:
        return tuple(self.background_image(i).shape[2:0:-1])

    def background_image(self, i: int) -> torch.Tensor:
        """Background source ``i`` as (3, H, W) float32 in [0, 1] (decoded once, LRU-cached)."""
        if i in self._images:
            self._images.move_to_end(i)
            return self._images[i]
        rgb = np.asarray(Image.open(self.root / self.backgrounds[i]).convert("RGB"))
        img = torch.from_numpy(rgb.copy()).permute(2, 0, 1).float().div_(255.0)
        self._images[i] = img
        if len(self._images) > self._image_cache:
            self._images.popitem(last=False)
        return img

    def render_object(self, scenes: list[SyntheticScene], K_crop: np.ndarray, w: int, h: int):
        """(rgb (n, 3, h, w) shaded object premultiplied, alpha (n, 1, h, w)), anti-aliased by
        supersampling: the crop camera scaled by s has s x s pixel centres inside each pixel."""
        s = max(1, int(self.cfg.supersample))
        n = len(scenes)
        shade = np.zeros((n, h * s, w * s), np.float32)
        alpha = np.zeros((n, h * s, w * s), np.float32)
        K_ss = np.diag([s, s, 1.0])[None] @ np.asarray(K_crop, dtype=np.float64)
        groups: dict[int, list[int]] = {}
        for b, sc in enumerate(scenes):
            groups.setdefault(sc.obj_id, []).append(b)
        for oid, idx in groups.items():
            r = self.white[oid].render_batch(K_ss[idx], np.stack([scenes[b].T_cam_obj for b in idx]), w * s, h * s)
            shade[idx], alpha[idx] = r["rgb"][..., 0], r["alpha"]
        albedo = np.stack([sc.albedo for sc in scenes]).astype(np.float32)[:, :, None, None]
        amb = np.array([sc.ambient for sc in scenes], np.float32)[:, None, None, None]
        light = np.array([sc.light for sc in scenes], np.float32)[:, None, None, None]
        a = torch.from_numpy(alpha)[:, None]
        rgb = torch.from_numpy(np.clip(albedo * (amb + light * shade[:, None]), 0.0, 1.0)) * a
        if s > 1:
            rgb, a = F.avg_pool2d(rgb, s), F.avg_pool2d(a, s)
        return rgb, a

    def observe(self, scenes: list[SyntheticScene], K_crop: np.ndarray, w: int, h: int, augment: bool = True,
                augmentation: AugmentConfig | None = None, return_alpha: bool = False):
        """The observed crops (n, 3, h, w) float32 in [0, 1] of ``scenes`` at crop cameras ``K_crop``
        (n, 3, 3) of their virtual cameras: object over background window, then noise and augmentation."""
        K_crop = np.asarray(K_crop, dtype=np.float64).reshape(-1, 3, 3)
        obj, alpha = self.render_object(scenes, K_crop, w, h)
        bg = torch.cat([crop_images(self.background_image(sc.background)[None], sc.K_background[None],
                                    K_crop[b:b + 1], w, h) for b, sc in enumerate(scenes)])
        obs = obj + (1.0 - alpha) * bg
        if augment:
            out = []
            for b, sc in enumerate(scenes):
                gen = torch.Generator().manual_seed(sc.seed)   # the same draws at every crop of this sample
                o = augment_images(obs[b:b + 1], gen, augmentation)
                o = o + sc.noise_std * torch.randn(o.shape, generator=gen)
                out.append(o.clamp(0.0, 1.0))
            obs = torch.cat(out)
        obs = obs.contiguous()
        return (obs, alpha[:, 0]) if return_alpha else obs
