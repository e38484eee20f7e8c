"""Render-and-compare pose estimation of one object in one image (MegaPose's inference).

``PoseEstimator.estimate(rgb, K, obj_id, box)``:

1. coarse: the 104 rotations of ``hypotheses.coarse_rotations`` placed by
   ``hypotheses.initial_poses`` so each projected model fits the box; one crop camera K'
   from the box (``crops.crop_cameras``), the observed image resampled into it
   (``crops.crop_images``) and every hypothesis rendered *at* K' (``render_batch``, never
   cut out of a larger render); the coarse network scores all 104 in batches; the best
   (highest logit) goes on;
2. refiner, ``iterations`` times: crop camera from the current pose's projected model box,
   observed crop, render at K', network, ``update.apply_refiner_update``; the pose is detached
   between iterations (inference runs under ``torch.no_grad`` anyway). With a ``final_refiner``
   the last ``final_iterations`` of them run that network instead (its own crop size and scale):
   a refiner trained on the small residuals the first iterations leave, at a larger crop.
   With a ``final_translation`` refiner those iterations take the translation part of their
   update (image-plane offset and depth ratio) from it, and only the rotation part from the
   refiner (or final refiner): a network at a larger crop reads position and apparent size
   finer, one at the usual crop may keep a rotation the larger one has not learnt as well.
   The parametrisation is disentangled (``update.py``: the new translation does not depend on
   the rotation update), so the parts may come from different networks.
   Either may be several groups of refiners that see different inputs (``ensemble.
   load_refiner_groups``): each group gets its own crop and render, and the update is the mean of
   every member's, the image-plane parts in normalised image coordinates (crop pixels / focal).

With ``pose_hypotheses`` = K > 1 (MegaPose's ``n_pose_hypotheses``, its "multi-hypothesis"
models) the K best coarse hypotheses are refined each, and the coarse network scores the K
refined poses again (``score_poses``: the box's crop, each pose rendered as it is); the
highest-scoring one is the estimate. With the objects' ``symmetries`` given, the K are distinct
under them (``hypotheses.top_distinct``: the 104 rotations hold only 22 distinct ones for a body
of revolution). K = 1 is the single best hypothesis refined, as above.

``refine(rgb, K, obj_id, T_init)`` runs step 2 only (MegaPose refining external estimates).
The score is the coarse network's probability of the chosen hypothesis (sigmoid of its
logit; with K > 1, of the chosen refined pose); a refined external estimate keeps the score it
came with.

Timings (seconds, wall clock): ``render_s`` (all renders), ``network_s`` (forward passes,
synchronised on CUDA), ``total_s``, ``n_renders`` and ``render_per_hypothesis_s`` (the
coarse stage's render time / number of hypotheses).
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, field

import numpy as np
import torch

from . import crops, hypotheses, mirror
from .checkpoint import PoseCheckpoint, check_checkpoint, check_checkpoints
from .errors import PoseInputError
from .render_input import render_input, render_input_hwc, to_chw
from .update import apply_refiner_update
from .views import DEFAULT_VIEW_ANGLE_DEG, model_centres, stack_views, view_poses


def _groups(refiner) -> list[tuple[PoseCheckpoint, int]]:
    """A checkpoint as one group of one member; groups (``ensemble.load_refiner_groups``) as given."""
    if isinstance(refiner, PoseCheckpoint):
        return [(refiner, 1)]
    groups = [(ck, int(m)) for ck, m in refiner]
    if not groups or any(m < 1 for _, m in groups):
        raise ValueError("refiner: expected a checkpoint or (checkpoint, member count >= 1) groups")
    return groups


def _normalised(out: torch.Tensor, K_crop: np.ndarray) -> torch.Tensor:
    """A refiner update (1, 9) with its image-plane part in normalised image coordinates: crop
    pixels over the crop's focal lengths, as ``update.py`` applies them."""
    out = out.clone()
    out[:, 6] = out[:, 6] / float(K_crop[0, 0, 0])
    out[:, 7] = out[:, 7] / float(K_crop[0, 1, 1])
    return out


def _mean_update(outs: list[torch.Tensor], K_crops: list[np.ndarray], members: list[int]) -> torch.Tensor:
    """The member-weighted mean (1, 9) of groups' updates, each normalised at its own crop."""
    return sum(m * _normalised(o, Kc) for o, Kc, m in zip(outs, K_crops, members)) / sum(members)


@dataclass
class Timings:
    """Where one estimate's time went (seconds)."""

    render_s: float = 0.0
    network_s: float = 0.0
    total_s: float = 0.0
    n_renders: int = 0
    coarse_render_s: float = 0.0
    n_hypotheses: int = 0
    per_iteration: list[dict] = field(default_factory=list)

    @property
    def render_per_hypothesis_s(self) -> float:
        return self.coarse_render_s / self.n_hypotheses if self.n_hypotheses else 0.0

    def as_dict(self) -> dict:
        return {"render_s": self.render_s, "network_s": self.network_s, "total_s": self.total_s,
                "n_renders": self.n_renders, "coarse_render_s": self.coarse_render_s,
                "n_hypotheses": self.n_hypotheses, "render_per_hypothesis_s": self.render_per_hypothesis_s}


class PoseEstimator:
    """Coarse (optional) + refiner render-and-compare for objects with a renderer each.

    ``renderers``: obj_id → renderer with ``render_batch(K, T_cam_obj, w, h)``.
    ``points``: obj_id → (N, 3) model points (metres) for box fitting and projected boxes;
    when omitted they are taken from the renderer's mesh (``renderer.mesh.vertices``).
    ``symmetries``: obj_id → (S, 4, 4) symmetry transforms (identity included), used to keep
    the ``pose_hypotheses`` refined hypotheses distinct; an object without an entry has none.
    ``mirror_average``: the object ids whose refiner updates are the mean of the update and the
    one for the mirrored inputs (``mirror.py``; only valid for objects with a mirror plane,
    ``mirror_symmetric_objects``); every refiner iteration then costs two network passes.
    """

    def __init__(self, coarse: PoseCheckpoint | None, refiner: PoseCheckpoint | list, renderers: dict,
                 iterations: int = 3, points: dict[int, np.ndarray] | None = None,
                 batch_size: int = 104, max_points: int = 2000, seed: int = 0, pose_hypotheses: int = 1,
                 symmetries: dict[int, np.ndarray] | None = None, mirror_average=(),
                 final_refiner: PoseCheckpoint | list | None = None, final_iterations: int = 1,
                 final_translation: PoseCheckpoint | list | None = None):
        # a checkpoint, or [(checkpoint, member count)] groups that see different inputs
        self.refiner_groups = _groups(refiner)
        self.final_groups = _groups(final_refiner) if final_refiner is not None else None
        self.translation_groups = _groups(final_translation) if final_translation is not None else None
        refiner = self.refiner_groups[0][0]
        check_checkpoints(coarse, refiner)
        for groups, opt in ((self.refiner_groups[1:], "--refiner"), (self.final_groups or [], "--final-refiner"),
                            (self.translation_groups or [], "--final-translation-refiner")):
            for ck, _ in groups:
                check_checkpoint(ck, "refiner", opt)
        if int(iterations) < 0:
            raise ValueError(f"iterations: expected >= 0, got {iterations}")
        if int(final_iterations) < 1:
            raise PoseInputError(f"--final-iterations {final_iterations}: expected >= 1")
        self.final_iterations = int(final_iterations)
        n_rot = hypotheses.N_COARSE_ROTATIONS
        if not 1 <= int(pose_hypotheses) <= n_rot:
            raise ValueError(f"pose_hypotheses: expected 1 to {n_rot} (the coarse hypotheses), got {pose_hypotheses}")
        self.coarse, self.refiner, self.renderers = coarse, refiner, renderers
        self.iterations, self.batch_size = int(iterations), int(batch_size)
        self.pose_hypotheses = int(pose_hypotheses)
        self.symmetries = {int(o): np.asarray(S, dtype=np.float64) for o, S in (symmetries or {}).items()}
        self.mirror_average = {int(o) for o in mirror_average}
        for ck, _ in self.refiner_groups + (self.final_groups or []) + (self.translation_groups or []):
            if self.mirror_average and int(getattr(ck.network, "render_views", 1)) != 1:
                raise PoseInputError(f"mirror average: the refiner {ck.path} sees {ck.network.render_views} rendered "
                                     "views; the mirror applies to a refiner of one view")
        self.device = next(refiner.network.parameters()).device
        rng = np.random.default_rng(seed)
        self.points: dict[int, np.ndarray] = {}
        for oid, r in renderers.items():
            p = None if points is None else points.get(oid)
            if p is None and getattr(r, "mesh", None) is not None:
                p = np.asarray(r.mesh.vertices, dtype=np.float64)
            if p is None:
                raise PoseInputError(f"object {oid}: no model points given and its renderer has no mesh")
            p = np.asarray(p, dtype=np.float64)
            if len(p) > max_points:  # box fitting only needs the hull; a subset keeps it fast
                p = p[rng.choice(len(p), max_points, replace=False)]
            self.points[int(oid)] = p
        self.rotations = hypotheses.coarse_rotations()

    # -- helpers -----------------------------------------------------------------------------

    def _sync(self) -> None:
        if self.device.type == "cuda":
            torch.cuda.synchronize(self.device)

    def _renderer(self, obj_id: int):
        try:
            return self.renderers[int(obj_id)]
        except KeyError:
            raise PoseInputError(f"object {obj_id}: no renderer loaded (renderers for {sorted(self.renderers)})") from None

    @staticmethod
    def _image_tensor(rgb: np.ndarray, device) -> torch.Tensor:
        a = np.asarray(rgb)
        if a.ndim != 3 or a.shape[2] != 3 or a.dtype != np.uint8:
            raise ValueError(f"rgb: expected an (H, W, 3) uint8 image, got {a.shape} {a.dtype}")
        return torch.from_numpy(np.array(a, copy=True)).to(device).permute(2, 0, 1)[None].float().div_(255.0)

    def _render(self, obj_id, K_crop, T, w, h, tm: Timings) -> dict:
        t0 = time.perf_counter()
        out = self._renderer(obj_id).render_batch(K_crop, T, w, h)
        dt = time.perf_counter() - t0
        tm.render_s += dt
        tm.n_renders += len(T)
        return out, dt

    def _network(self, ck: PoseCheckpoint, observed: torch.Tensor, rendered: torch.Tensor, tm: Timings) -> torch.Tensor:
        self._sync()
        t0 = time.perf_counter()
        outs = []
        for i in range(0, rendered.shape[0], self.batch_size):
            r = rendered[i:i + self.batch_size].to(self.device)
            o = observed.expand(r.shape[0], -1, -1, -1) if observed.shape[0] == 1 else observed[i:i + self.batch_size]
            outs.append(ck.network(o, r))
        out = torch.cat(outs)
        self._sync()
        tm.network_s += time.perf_counter() - t0
        return out

    # -- stages ------------------------------------------------------------------------------

    @torch.no_grad()
    def score_poses(self, image: torch.Tensor, K: np.ndarray, obj_id: int, box, T: np.ndarray,
                    tm: Timings) -> tuple[np.ndarray, float]:
        """(coarse logits (B,), render seconds) of poses T (B, 4, 4) against the crop of ``box``."""
        ck = self.coarse
        w, h = ck.crop_size
        K_crop = crops.crop_cameras(K, np.asarray(box, dtype=np.float64)[None], w, h, ck.crop_scale)
        observed = crops.crop_images(image, K[None], K_crop, w, h)
        K_all = np.repeat(K_crop, len(T), axis=0)
        renders, dt = self._render(obj_id, K_all, T, w, h, tm)
        logits = self._network(ck, observed, render_input(renders, ck.render_channels, K_all), tm)
        return logits.float().cpu().numpy(), dt

    @torch.no_grad()
    def score_hypotheses(self, image: torch.Tensor, K: np.ndarray, obj_id: int, box, tm: Timings):
        """(T (104, 4, 4), logits (104,)) for the coarse hypotheses fitted to ``box``."""
        T = hypotheses.initial_poses(self.rotations, K, box, self.points[int(obj_id)])
        logits, dt = self.score_poses(image, K, obj_id, box, T, tm)
        tm.coarse_render_s += dt
        tm.n_hypotheses += len(T)
        return T, logits

    def refiners_at(self, i: int, n: int) -> list[tuple[PoseCheckpoint, int]]:
        """The refiner groups of iteration ``i`` (0-based) of ``n``: the final refiner's for the
        last ``final_iterations``, if there is one, else the refiner's."""
        if self.final_groups is not None and i >= n - self.final_iterations:
            return self.final_groups
        return self.refiner_groups

    def translation_refiners_at(self, i: int, n: int) -> list[tuple[PoseCheckpoint, int]] | None:
        """The groups whose mean gives the translation part of iteration ``i``'s update (the final
        translation refiner's for the last ``final_iterations``), or None: ``refiners_at``'s give all."""
        if self.translation_groups is not None and i >= n - self.final_iterations:
            return self.translation_groups
        return None

    def _refiner_crop(self, ck: PoseCheckpoint, image: torch.Tensor, K: np.ndarray, obj_id: int,
                      T: np.ndarray) -> np.ndarray:
        """``ck``'s crop camera (1, 3, 3) at the estimate T (1, 4, 4); ValueError when none can be
        made (the pose left the camera's front)."""
        w, h = ck.crop_size
        box = crops.project_boxes(K, T, self.points[int(obj_id)])
        if ck.train_config.get("crop_in_image", False):  # as the refiner was trained (TrainConfig)
            box = crops.clip_boxes(box, image.shape[-1], image.shape[-2])
        return crops.crop_cameras(K, box, w, h, ck.crop_scale)

    def _refiner_output(self, ck: PoseCheckpoint, image: torch.Tensor, K: np.ndarray, K_crop: np.ndarray,
                        obj_id: int, T: np.ndarray, tm: Timings) -> torch.Tensor:
        """``ck``'s update (1, 9) at the estimate T (1, 4, 4) seen through the crop camera K_crop."""
        w, h = ck.crop_size
        observed = crops.crop_images(image, K[None], K_crop, w, h)
        rendered = self._refiner_input(ck, obj_id, K_crop, T, tm)
        if ck.train_config.get("border_mask", False):  # as the refiner was trained (TrainConfig)
            rendered = rendered * crops.image_coverage(K[None], K_crop, w, h, (image.shape[-1], image.shape[-2]))
        if int(obj_id) in self.mirror_average:  # both passes in one batch, then their mean
            obs_m, ren_m = mirror.mirror_inputs(observed, rendered, ck.render_channels)
            out = self._network(ck, torch.cat([observed, obs_m]), torch.cat([rendered, ren_m]), tm)
            out = 0.5 * (out[:1] + mirror.unmirror_output(out[1:]))
        else:
            out = self._network(ck, observed, rendered, tm)
        return out.double().cpu()

    def _refiner_input(self, ck: PoseCheckpoint, obj_id: int, K_crop: np.ndarray, T: np.ndarray,
                       tm: Timings) -> torch.Tensor:
        """``ck``'s rendered input at the estimate T (1, 4, 4): one render, or its views."""
        w, h = ck.crop_size
        V = int(getattr(ck.network, "render_views", 1))
        angle = float(ck.train_config.get("view_angle_deg", DEFAULT_VIEW_ANGLE_DEG))
        T_views = view_poses(T, model_centres(self.points[int(obj_id)]), V, angle).reshape(-1, 4, 4)
        K_views = np.repeat(K_crop, V, axis=0)
        renders, _ = self._render(obj_id, K_views, T_views, w, h, tm)
        x = stack_views(render_input_hwc(renders, ck.render_channels, K_views), V)
        return to_chw(x)

    @torch.no_grad()
    def refine_pose(self, image: torch.Tensor, K: np.ndarray, obj_id: int, T_init: np.ndarray,
                    tm: Timings, iterations: int | None = None, trace: list | None = None) -> np.ndarray:
        """``iterations`` refiner steps from ``T_init``; ``trace`` collects the pose after each."""
        T = np.asarray(T_init, dtype=np.float64).reshape(1, 4, 4).copy()
        n = self.iterations if iterations is None else int(iterations)
        for i in range(n):
            groups, moving = self.refiners_at(i, n), self.translation_refiners_at(i, n)
            every = groups + (moving or [])
            try:
                K_crops = [self._refiner_crop(ck, image, K, obj_id, T) for ck, _ in every]
            except ValueError:
                # the pose left the camera's front (an untrained or diverging refiner): no
                # crop can be made, so keep the last valid pose rather than fail the image
                tm.per_iteration.append({"stopped": "pose behind the camera"})
                break
            outs = [self._refiner_output(ck, image, K, Kc, obj_id, T, tm) for (ck, _), Kc in zip(every, K_crops)]
            if len(outs) == 1:
                out, K_crop = outs[0], K_crops[0]
            else:  # each group's update in normalised image coordinates, then the members' mean
                out = _mean_update(outs[:len(groups)], K_crops[:len(groups)], [m for _, m in groups])
                if moving:  # the translation part (image plane, depth ratio) from its own networks
                    k = len(groups)
                    out[:, 6:9] = _mean_update(outs[k:], K_crops[k:], [m for _, m in moving])[:, 6:9]
                K_crop = np.eye(3)[None]  # a unit focal length applies a normalised update
            T_new = apply_refiner_update(torch.from_numpy(T), torch.from_numpy(K_crop), out)
            T = T_new.numpy().copy()  # detached: the next iteration starts from plain numbers
            if trace is not None:
                trace.append(T[0].copy())
        return T[0]

    # -- public API --------------------------------------------------------------------------

    def estimate(self, rgb: np.ndarray, K: np.ndarray, obj_id: int, box) -> tuple[np.ndarray, float, dict]:
        """(T_cam_obj (4, 4) float64, score in [0, 1], timings dict) for the object in ``box``."""
        if self.coarse is None:
            raise PoseInputError("estimate needs a coarse checkpoint (or use refine with initial poses)")
        t0 = time.perf_counter()
        tm = Timings()
        K = np.asarray(K, dtype=np.float64)
        image = self._image_tensor(rgb, self.device)
        T_hyp, logits = self.score_hypotheses(image, K, obj_id, box, tm)
        if self.pose_hypotheses == 1:
            best = int(np.argmax(logits))
            T = self.refine_pose(image, K, obj_id, T_hyp[best], tm)
        else:
            top = hypotheses.top_distinct(logits, T_hyp[:, :3, :3], self.pose_hypotheses,
                                          self.symmetries.get(int(obj_id)), min_angle_deg=2.0)
            T_ref = np.stack([self.refine_pose(image, K, obj_id, T_hyp[i], tm) for i in top])
            logits, _ = self.score_poses(image, K, obj_id, box, T_ref, tm)
            best = int(np.argmax(logits))
            T = T_ref[best]
        score = float(1.0 / (1.0 + np.exp(-float(logits[best]))))
        tm.total_s = time.perf_counter() - t0
        return T, score, tm.as_dict()

    def refine(self, rgb: np.ndarray, K: np.ndarray, obj_id: int, T_init: np.ndarray,
               iterations: int | None = None, trace: list | None = None) -> tuple[np.ndarray, dict]:
        """(T_cam_obj, timings) after the refiner alone from ``T_init``."""
        t0 = time.perf_counter()
        tm = Timings()
        K = np.asarray(K, dtype=np.float64)
        image = self._image_tensor(rgb, self.device)
        T = self.refine_pose(image, K, obj_id, T_init, tm, iterations, trace)
        tm.total_s = time.perf_counter() - t0
        return T, tm.as_dict()


# -- a whole split -----------------------------------------------------------------------------


def _members(groups) -> list[dict]:
    """Every member of refiner groups as {path, step}, in order."""
    return [m for ck, _ in groups for m in (ck.extra.get("members") or [{"path": str(ck.path), "step": ck.step}])]


def _read_rgb(path) -> np.ndarray:
    from PIL import Image

    with Image.open(path) as im:
        return np.asarray(im.convert("RGB")).copy()


def _silhouettes(renderers: dict, K: np.ndarray, poses: list[tuple[int, np.ndarray]], w: int, h: int, scale: int):
    """Mesh silhouettes at the full-image K, up-scaled ``scale`` times (sharp contours)."""
    Ks = np.diag([scale, scale, 1.0]) @ K
    out = []
    for obj_id, T in poses:
        if T[2, 3] <= 0:
            continue
        out.append((obj_id, renderers[obj_id](Ks, T, w * scale, h * scale)["alpha"] > 0.5))
    return out


def estimate_dataset(dataset: str, split: str, renderer_kind: str, coarse: str | None, refiner: str | list[str],
                     out_csv: str, iterations: int = 3, detections: str = "gt", init_poses: str | None = None,
                     viz_dir: str | None = None, nerf_root: str | None = None, device: str = "auto",
                     progress: bool = True, pose_hypotheses: int = 1, mirror_average: bool = False,
                     final_refiner: str | list[str] | None = None, final_iterations: int = 1,
                     final_translation: str | list[str] | None = None) -> dict:
    """Estimate every target of ``<dataset>/<split>`` and write a BOP19 results CSV.

    Every input is checked first (dataset index and split, detections or initial poses,
    checkpoints, renderers): a problem is a one-line :class:`PoseInputError` and nothing is
    written. ``refiner`` is one checkpoint or several, whose updates are averaged
    (``ensemble.load_refiner_groups``: members that see other crops get their own). The CSV is
    written to a temporary name and renamed at the end. ``time`` is, per image as BOP defines it, the seconds spent estimating all of that
    image's objects (image decoding excluded). With ``mirror_average`` the refiner's updates of
    every object whose model has a mirror plane are averaged with the mirrored inputs' (``mirror.py``);
    the summary lists those objects (``mirror_average``) and the others (``mirror_skipped``).
    ``final_refiner`` (one checkpoint or several, as ``refiner``) runs the last ``final_iterations``;
    ``final_translation`` (the same) gives those iterations' translation part (``PoseEstimator``).
    Returns a summary with the mean per-object timings.
    """
    from pathlib import Path

    from ..eval.results import Estimate, write_results
    from ..formats.bop_read import BOPFormatError, read_model_points
    from .checkpoint import load_pose_checkpoint, resolve_device
    from .detections import load_inputs
    from .ensemble import load_refiner_groups
    from .renderers import load_renderers

    # ---- validation: nothing below this block may fail on user input
    inputs = load_inputs(dataset, split, detections=detections, init_poses=init_poses)
    if init_poses is None and coarse is None:
        raise PoseInputError("--coarse: a coarse checkpoint is needed unless --init-poses gives the poses to refine")
    n_rot = hypotheses.N_COARSE_ROTATIONS
    if not 1 <= int(pose_hypotheses) <= n_rot:
        raise PoseInputError(f"--pose-hypotheses {pose_hypotheses}: expected 1 to {n_rot} (the coarse hypotheses)")
    if init_poses is not None and int(pose_hypotheses) != 1:
        raise PoseInputError(f"--pose-hypotheses {pose_hypotheses}: the coarse stage's option, and --init-poses "
                             "skips that stage (expected 1 with --init-poses)")
    dev = resolve_device(device)
    groups = load_refiner_groups(refiner, dev)  # several: the mean of their updates (ensemble.py)
    ck_refiner = groups[0][0]
    ck_coarse = load_pose_checkpoint(coarse, dev) if (coarse is not None and init_poses is None) else None
    final_groups = load_refiner_groups(final_refiner, dev, "--final-refiner") if final_refiner else None
    translation_groups = (load_refiner_groups(final_translation, dev, "--final-translation-refiner")
                          if final_translation else None)
    check_checkpoints(ck_coarse, ck_refiner)
    if int(final_iterations) < 1:
        raise PoseInputError(f"--final-iterations {final_iterations}: expected >= 1")
    obj_ids = sorted({t.obj_id for t in inputs.targets})
    renderers = load_renderers(dataset, renderer_kind, obj_ids, nerf_root=nerf_root, device=str(dev))
    try:
        points = {o: read_model_points(str(dataset), o) for o in obj_ids}
    except BOPFormatError as exc:
        raise PoseInputError(" ".join(str(exc).split())) from None
    symmetries = None
    if int(pose_hypotheses) > 1:  # only the K > 1 path uses them
        from ..formats.bop_read import read_models_info
        from .samples import symmetry_matrices
        try:
            info = read_models_info(str(dataset))
        except BOPFormatError as exc:
            raise PoseInputError(" ".join(str(exc).split())) from None
        symmetries = {o: symmetry_matrices(info[o], 0.01) for o in obj_ids if o in info}
    viz_renderers = None
    if viz_dir is not None:
        viz_ids = sorted(set(obj_ids) | {g.obj_id for r in inputs.images.values() for g in r.gt})
        viz_renderers = renderers if renderer_kind == "mesh" and set(viz_ids) <= set(obj_ids) \
            else load_renderers(dataset, "mesh", viz_ids)
    mirrored: dict[int, bool] = {}
    if mirror_average:
        from .mirror import mirror_symmetric, mirror_symmetric_objects
        # the mesh renderers hold the models already: no second read
        mirrored = (mirror_symmetric({o: r.mesh for o, r in renderers.items()}) if renderer_kind == "mesh"
                    else mirror_symmetric_objects(dataset, obj_ids))
    out_csv = Path(out_csv)
    if out_csv.exists() and out_csv.is_dir():
        raise PoseInputError(f"--out {out_csv}: is a folder, expected a results CSV path")
    estimator = PoseEstimator(ck_coarse, groups, renderers, iterations=iterations, points=points,
                              pose_hypotheses=pose_hypotheses, symmetries=symmetries,
                              mirror_average=[o for o, ok in mirrored.items() if ok],
                              final_refiner=final_groups, final_iterations=final_iterations,
                              final_translation=translation_groups)

    # ---- work, object by object (one progress bar each), timed per image
    from tqdm import tqdm

    by_obj: dict[int, list] = {}
    for t in inputs.targets:
        by_obj.setdefault(t.obj_id, []).append(t)
    results: list[tuple] = []   # (target, T, score, timings)
    image_time: dict[tuple[int, int], float] = {}
    cache: dict[tuple[int, int], np.ndarray] = {}
    for oid in sorted(by_obj):
        for t in tqdm(by_obj[oid], desc=f"pose obj {oid}", unit="obj", disable=not progress, dynamic_ncols=True):
            key = (t.scene_id, t.im_id)
            if key not in cache:
                if len(cache) >= 64:
                    cache.pop(next(iter(cache)))
                cache[key] = _read_rgb(inputs.images[key].rgb_path)
            rgb, K = cache[key], inputs.images[key].K
            if t.T_init is not None:
                T, tm = estimator.refine(rgb, K, oid, t.T_init)
                score = t.score
            else:
                T, score, tm = estimator.estimate(rgb, K, oid, t.box)
                score *= t.score
            image_time[key] = image_time.get(key, 0.0) + tm["total_s"]
            results.append((t, T, score, tm))

    estimates = [Estimate(t.scene_id, t.im_id, t.obj_id, float(s), T[:3, :3].copy(), T[:3, 3].copy(),
                          float(image_time[(t.scene_id, t.im_id)])) for t, T, s, _ in results]
    estimates.sort(key=lambda e: (e.scene_id, e.im_id, e.obj_id))
    tmp = out_csv.with_name(f".{out_csv.name}.tmp")
    write_results(str(tmp), estimates)
    os.replace(tmp, out_csv)

    if viz_dir is not None:
        from ..viz.pose import picture_scale, save_pose_comparison

        per_image: dict[tuple[int, int], list] = {}
        for t, T, _, _ in results:
            per_image.setdefault((t.scene_id, t.im_id), []).append((t.obj_id, T))
        for key, poses in sorted(per_image.items()):
            rec = inputs.images[key]
            rgb = _read_rgb(rec.rgb_path)
            h, w = rgb.shape[:2]
            s = picture_scale(w)
            est = _silhouettes(viz_renderers, rec.K, poses, w, h, s)
            gt = _silhouettes(viz_renderers, rec.K, [(g.obj_id, g.T_cam_obj) for g in rec.gt if g.visib_fract > 0], w, h, s)
            save_pose_comparison(Path(viz_dir) / f"{key[0]:06d}_{key[1]:06d}.png", rgb, est, gt, s)

    keys = ("render_s", "network_s", "total_s", "render_per_hypothesis_s")
    mean = {k: float(np.mean([r[3][k] for r in results])) if results else 0.0 for k in keys}
    return {"out": str(out_csv), "n_estimates": len(results), "n_images": len(image_time),
            "mean_per_object": mean,
            "per_estimate": [{"scene_id": t.scene_id, "im_id": t.im_id, "obj_id": t.obj_id, **tm}
                             for t, _, _, tm in results], "device": str(dev), "renderer": renderer_kind,
            "refiner_step": ck_refiner.step, "refiners": _members(groups),
            "final_refiners": _members(final_groups or []),
            "final_translation_refiners": _members(translation_groups or []),
            "final_iterations": int(final_iterations) if (final_groups or translation_groups) else 0,
            "coarse_step": ck_coarse.step if ck_coarse else None,
            "pose_hypotheses": int(pose_hypotheses),
            "mirror_average": sorted(o for o, ok in mirrored.items() if ok),
            "mirror_skipped": sorted(o for o, ok in mirrored.items() if not ok)}
