"""Training loop: ray batches -> loss -> Adam, occupancy-grid updates, test PSNR, checkpoints.

Losses (colour in sRGB values, as in the PNGs):

* ``object`` mode — each ray is composited over a random background colour ``bg`` and
  compared with ``gt * mask + bg * (1 - mask)``, plus ``alpha_loss_weight * MSE(alpha,
  mask)`` and a small opacity term that pushes rays inside the mask to an optical depth at
  which early termination stops them (``TrainConfig.opacity_loss_weight``). The random background leaves no way to explain the background but alpha = 0, so
  the field learns the object alone (rays that miss the crop box are skipped: alpha is 0
  there by construction).
* ``room`` mode (the paper's) — every pixel, composited over a random colour, against the
  image: the room's walls, the object and whatever the glass shows all become density.
  The crop box cuts the object out at render time.

The number of rays per step adapts so that a step evaluates about ``target_samples``
samples (instant-ngp's batching), so early steps, when the occupancy grid is still full, do
not cost more than late ones.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from ..data.nerf_rays import CaptureViews, NerfRayDataset
from .capture_id import capture_fingerprint
from .checkpoint import load_checkpoint, resolve_device, save_checkpoint
from .config import NerfConfig
from .evaluate import EvalResult, evaluate_views
from .model import NerfModel
from .occupancy import carve_from_masks
from .optim import NerfOptimizer
from .renderer import NerfRenderer


def model_box(cfg: NerfConfig, views: CaptureViews) -> np.ndarray:
    """The box the field lives in for the config's mode (object frame, metres)."""
    if cfg.train.mode == "object":
        return views.crop_box
    # room: the textured cube, with a little margin so its walls lie inside the box
    h = 1.05 * views.room_half_size
    return np.array([[-h, -h, -h], [h, h, h]])


@dataclass
class StepStats:
    step: int
    loss: float
    psnr: float          # of the composited training batch
    rays: int
    samples: int         # samples evaluated
    occupancy: float     # fraction of occupied grid cells


class NerfTrainer:
    """Trains a :class:`NerfModel` on one object's rays.

    train_views: the training split (rays are built from it). test_views: views for the
    periodic PSNR (the test split). Everything random draws from one generator seeded by
    ``cfg.train.seed``.
    """

    def __init__(self, cfg: NerfConfig, train_views: CaptureViews, test_views: CaptureViews | None = None,
                 device: str | torch.device = "auto", meta: dict | None = None):
        self.cfg = cfg
        self.device = resolve_device(device)
        self.views, self.test_views = train_views, test_views
        # the capture's identity goes into every checkpoint (meta["capture_sha256"])
        self.meta = {"object_id": train_views.object_id, "capture_sha256": capture_fingerprint(train_views.capture_root),
                     **(meta or {})}
        self.model = NerfModel(cfg, model_box(cfg, train_views), train_views.crop_box, seed=cfg.train.seed).to(self.device)
        self.optimizer = NerfOptimizer(self.model.field, cfg.train.lr, cfg.train.lr_final_factor, cfg.train.weight_decay_mlp)
        self.generator = torch.Generator(device=self.device)
        self.generator.manual_seed(cfg.train.seed)
        ds = NerfRayDataset(train_views)
        keep = torch.ones(len(ds), dtype=torch.bool)
        if cfg.train.mode == "object":  # rays that miss the crop box have alpha 0 by construction
            t0, t1 = self.model.bounds(ds.origins.to(self.device), ds.directions.to(self.device), crop=True)
            keep = (t1 > t0).cpu()
        self.rays = {k: v[keep].to(self.device) for k, v in
                     (("o", ds.origins), ("d", ds.directions), ("rgb", ds.rgb), ("mask", ds.mask.float()))}
        self.n_rays_pool = int(keep.sum())
        if cfg.train.mode == "object" and cfg.occupancy.carve_with_masks:
            self.model.occupancy.restrict(carve_from_masks(self.model.occupancy, self.model.aabb, train_views.K,
                                                           train_views.T_obj_cam, train_views.mask))
        self.step = 0
        self.train_seconds = 0.0
        self.samples_per_ray = float(cfg.render.steps_per_diagonal)  # running estimate; the grid starts full
        self.history: list[dict] = []
        # when set, the learning rate decays over this much training time (s) instead of cfg.train.steps
        self.time_budget_s: float | None = None

    # -- one step ----------------------------------------------------------------------------

    def _n_rays(self) -> int:
        t = self.cfg.train
        return int(min(t.max_rays, max(t.min_rays, t.target_samples / max(1.0, self.samples_per_ray))))

    def _progress(self) -> float:
        """Fraction of the run done, for the learning-rate schedule: of the steps, or of the
        time budget when one is set, whichever is further."""
        f = self.step / max(1, self.cfg.train.steps)
        if self.time_budget_s:
            f = max(f, self.train_seconds / self.time_budget_s)
        return f

    def train_step(self) -> StepStats:
        """One optimisation step (its wall time is added to ``train_seconds``)."""
        t0 = time.perf_counter()
        t = self.cfg.train
        self.model.train()
        n = self._n_rays()
        idx = torch.randint(0, self.n_rays_pool, (n,), generator=self.generator, device=self.device)
        o, d, gt, m = (self.rays[k][idx] for k in ("o", "d", "rgb", "mask"))
        out = self.model.render_train(o, d, self.generator)
        if t.random_background:
            bg = torch.rand(n, 3, generator=self.generator, device=self.device)
        else:
            bg = torch.zeros(n, 3, device=self.device)
        pred = out["rgb"] + (1.0 - out["alpha"])[:, None] * bg
        if t.mode == "object":
            target = gt * m[:, None] + bg * (1.0 - m[:, None])
            loss = torch.mean((pred - target) ** 2)
            color_mse = loss.detach()
            loss = loss + t.alpha_loss_weight * torch.mean((out["alpha"] - m) ** 2)
            if t.opacity_loss_weight:
                short = torch.relu(1.0 - out["optical_depth"] / t.opaque_optical_depth)
                loss = loss + t.opacity_loss_weight * (short * m).sum() / m.sum().clamp(min=1.0)
        else:
            loss = torch.mean((pred - gt) ** 2)
            color_mse = loss.detach()
        self.optimizer.zero_grad()
        loss.backward()
        self.optimizer.step(self._progress())
        self.step += 1
        n_s = int(out["samples"].sum())
        self.samples_per_ray = 0.9 * self.samples_per_ray + 0.1 * (n_s / n) if self.step > 1 else max(1.0, n_s / n)
        if self.step % self.cfg.occupancy.update_every == 0:
            self.model.occupancy.update(self.model.density_normalized, self.step, self.generator)
        if self.device.type == "cuda":
            torch.cuda.synchronize(self.device)  # so the step's time is the GPU's too
        self.train_seconds += time.perf_counter() - t0
        return StepStats(self.step, float(loss.detach()), float(-10 * torch.log10(color_mse.clamp(min=1e-10))), n, n_s,
                         self.model.occupancy.occupancy_fraction())

    # -- evaluation ----------------------------------------------------------------------------

    def renderer(self, **kw) -> NerfRenderer:
        return NerfRenderer(self.model, **kw)

    def evaluate(self, views: CaptureViews | None = None, max_views: int | None = None, with_ssim: bool = False,
                 keep_renders: bool = False) -> EvalResult:
        views = views if views is not None else self.test_views
        if views is None:
            raise ValueError("no test views to evaluate on")
        res = evaluate_views(self.renderer(), views, max_views, with_ssim, keep_renders)
        self.model.train()
        return res

    # -- loop ----------------------------------------------------------------------------------

    def train(self, steps: int | None = None, seconds: float | None = None, out_dir: str | Path | None = None,
              progress: bool = True, on_eval: Callable[[int, float, float], None] | None = None) -> None:
        """Train until the step count reaches ``steps`` (default ``cfg.train.steps``) or
        ``train_seconds`` reaches ``seconds``, whichever comes first (with ``seconds`` the
        learning rate decays over that time). Evaluates every ``eval_every`` steps (time
        spent evaluating and saving is not training time) and checkpoints to
        ``out_dir/checkpoint.pt`` every ``checkpoint_every`` steps and at the end."""
        t = self.cfg.train
        total = steps if steps is not None else t.steps
        budget_before = self.time_budget_s
        if seconds is not None:
            self.time_budget_s = seconds
        bar = None
        if progress:
            from tqdm import tqdm

            bar = tqdm(total=total, initial=self.step, desc="nerf train", unit="step", dynamic_ncols=True, mininterval=1.0)
        last_psnr = float("nan")
        try:
            while self.step < total and (seconds is None or self.train_seconds < seconds):
                st = self.train_step()
                if t.eval_every and self.step % t.eval_every == 0 and self.test_views is not None:
                    last_psnr = self.evaluate(max_views=t.eval_views).mean_psnr
                    self.history.append({"step": self.step, "train_seconds": self.train_seconds, "test_psnr": last_psnr})
                    if on_eval:
                        on_eval(self.step, self.train_seconds, last_psnr)
                if out_dir is not None and t.checkpoint_every and self.step % t.checkpoint_every == 0:
                    self.save(Path(out_dir) / "checkpoint.pt")
                if bar is not None:
                    bar.update(1)
                    bar.set_postfix(loss=f"{st.loss:.4f}", psnr=f"{st.psnr:.1f}", test=f"{last_psnr:.1f}",
                                    rays=st.rays, spr=f"{st.samples / st.rays:.1f}", occ=f"{st.occupancy:.2f}")
        finally:
            if bar is not None:
                bar.close()
            self.time_budget_s = budget_before
        if out_dir is not None:
            self.save(Path(out_dir) / "checkpoint.pt")

    # -- checkpoints ---------------------------------------------------------------------------

    def state(self) -> dict:
        return {"step": self.step, "train_seconds": self.train_seconds, "samples_per_ray": self.samples_per_ray,
                "generator": self.generator.get_state(), "history": self.history}

    def save(self, path: str | Path) -> Path:
        return save_checkpoint(path, self.model, self.optimizer.state_dict(), self.state(), self.meta)

    def load(self, path: str | Path) -> None:
        """Resume from a checkpoint written by :meth:`save` (same config and data)."""
        payload = load_checkpoint(path)
        self.model.load_state_dict(payload["model"])
        if payload.get("optimizer"):
            self.optimizer.load_state_dict(payload["optimizer"])
        st = payload.get("trainer", {})
        self.step = int(st.get("step", 0))
        self.train_seconds = float(st.get("train_seconds", 0.0))
        self.samples_per_ray = float(st.get("samples_per_ray", self.samples_per_ray))
        if "generator" in st:
            self.generator.set_state(st["generator"])
        self.history = list(st.get("history", []))
