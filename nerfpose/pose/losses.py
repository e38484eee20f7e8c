"""Training losses: the refiner's disentangled point matching and the coarse stage's BCE.

Refiner (CosyPose/MegaPose): the update predicted from ``T_in`` is split into its rotation,
image-plane (xy) and depth parts (nerfpose.pose.update); each part is combined with the
ground truth for the other two, so each is scored on its own:

* rotation: (R', t_gt);
* xy: (R_gt, [x'/z' * z_gt, y'/z' * z_gt, z_gt]) — the predicted image position at the
  true depth;
* depth: (R_gt, [x_gt, y_gt, z']).

Each part's score is the mean absolute coordinate difference (|dx|, |dy|, |dz| averaged
over model points and the 3 axes, metres; MegaPose's L1) between the points under that pose
and under the ground truth, minimised over the
object's symmetries (the ground truth ``T_gt @ S`` for every symmetry transform ``S``), so a
symmetric object posed by any of its equivalent poses costs nothing.

Symmetries come from the ``models_info.json`` entries through nerfpose.eval.symmetries
(continuous ones discretised as the BOP toolkit does): ``symmetry_stack``.
"""

from __future__ import annotations

from typing import Mapping, Sequence

import numpy as np
import torch
import torch.nn.functional as F

from nerfpose.eval.symmetries import DEFAULT_MAX_SYM_DISC_STEP, get_symmetry_transformations

from .update import update_parts


def symmetry_stack(model_info: Mapping, max_sym_disc_step: float = DEFAULT_MAX_SYM_DISC_STEP) -> np.ndarray:
    """(S, 4, 4) float64 symmetry transforms (metres, identity first) of one models_info entry."""
    syms = get_symmetry_transformations(model_info, max_sym_disc_step)
    out = np.tile(np.eye(4), (len(syms), 1, 1))
    for i, s in enumerate(syms):
        out[i, :3, :3] = s.R
        out[i, :3, 3] = s.t
    return out


def pad_symmetries(syms: Sequence, dtype=torch.float64, device=None) -> torch.Tensor:
    """Per-sample stacks (S_i, 4, 4) as one (B, max S_i, 4, 4) tensor, padded with the
    identity (a repeated identity does not change a minimum over symmetries)."""
    stacks = [torch.as_tensor(np.asarray(s) if not isinstance(s, torch.Tensor) else s,
                              dtype=dtype, device=device) for s in syms]
    for i, s in enumerate(stacks):
        if s.ndim != 3 or s.shape[1:] != (4, 4) or s.shape[0] == 0:
            raise ValueError(f"syms[{i}]: expected (S, 4, 4) with S >= 1, got {tuple(s.shape)}")
    n = max(s.shape[0] for s in stacks)
    eye = torch.eye(4, dtype=dtype, device=device)
    return torch.stack([torch.cat([s, eye.expand(n - s.shape[0], 4, 4)]) for s in stacks])


def _as_sym_tensor(syms, B: int, like: torch.Tensor) -> torch.Tensor:
    if syms is None:
        return torch.eye(4, dtype=like.dtype, device=like.device).expand(B, 1, 4, 4)
    if isinstance(syms, (list, tuple)):
        syms = pad_symmetries(syms, like.dtype, like.device)
    syms = torch.as_tensor(syms, dtype=like.dtype, device=like.device)
    if syms.ndim != 4 or syms.shape[0] != B or syms.shape[2:] != (4, 4):
        raise ValueError(f"syms: expected ({B}, S, 4, 4) or a list of {B} (S_i, 4, 4), got {tuple(syms.shape)}")
    return syms


def _transform(R: torch.Tensor, t: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
    """Points (B, N, 3) under (R (..., 3, 3), t (..., 3)) with any batch dims between B and N."""
    return torch.einsum("b...ij,bnj->b...ni", R, points) + t[..., None, :]


def symmetric_truths(T_gt: torch.Tensor, points: torch.Tensor, syms) -> torch.Tensor:
    """(B, S, N, 3) model points (B, N, 3) under every equivalent truth ``T_gt @ S`` (metres).

    The symmetry search of ``symmetric_point_distance`` needs these; a caller scoring many
    predictions against one batch of truths (the refiner's 3 parts x 3 iterations) computes
    them once and passes them as ``truths``.
    """
    B = T_gt.shape[0]
    S = _as_sym_tensor(syms, B, T_gt)
    T_sym = T_gt[:, None] @ S
    # contiguous, so that the search's flattening is a view, not a copy per call
    return _transform(T_sym[..., :3, :3], T_sym[..., :3, 3], points.to(T_gt.dtype)).contiguous()


def symmetric_point_distance(R_pred: torch.Tensor, t_pred: torch.Tensor, T_gt: torch.Tensor,
                             points: torch.Tensor, syms, chunk_elements: int = 1 << 23,
                             truths: torch.Tensor | None = None) -> torch.Tensor:
    """(B,) min over symmetries of the mean absolute coordinate difference of model points (B, N, 3)
    under (R_pred (B,3,3), t_pred (B,3)) and under ``T_gt @ S``.

    The minimum's gradient is the gradient at its argmin, so the best symmetry is searched
    without gradients and only the chosen one is evaluated with gradients. The search sums
    the absolute differences with ``torch.cdist(p=1)``, one fused pass (measured ~11x faster than
    subtracting, taking abs and averaging a (B, S, N, 3) tensor on the CPU). Its symmetric truths
    are ``truths`` (``symmetric_truths``) when given, else made ``chunk_elements`` point
    coordinates at a time (a cylinder has hundreds of symmetries: all of them at once need not
    fit in memory).
    """
    B = T_gt.shape[0]
    if points.ndim != 3 or points.shape[0] != B or points.shape[2] != 3:
        raise ValueError(f"points: expected ({B}, N, 3), got {tuple(points.shape)}")
    S = _as_sym_tensor(syms, B, T_gt)
    pred = _transform(R_pred, t_pred, points)  # (B, N, 3)
    n_sym = S.shape[1]
    if truths is not None and truths.shape != (B, n_sym, *points.shape[1:]):
        raise ValueError(f"truths: expected {(B, n_sym, *points.shape[1:])}, got {tuple(truths.shape)}")
    if n_sym == 1:
        best = torch.zeros(B, dtype=torch.long, device=T_gt.device)
    else:
        with torch.no_grad():
            flat = pred.detach().reshape(B, 1, -1)
            if truths is not None:
                sums = torch.cdist(flat, truths.reshape(B, n_sym, -1), p=1)[:, 0]
            else:
                step = max(1, chunk_elements // max(1, B * points.shape[1] * 3))
                sums = torch.cat([torch.cdist(flat, symmetric_truths(T_gt, points, S[:, s0:s0 + step])
                                              .reshape(B, -1, flat.shape[2]), p=1)[:, 0]
                                  for s0 in range(0, n_sym, step)], dim=1)
            best = sums.argmin(dim=1)
    T_best = T_gt @ S[torch.arange(B, device=S.device), best]
    gt = _transform(T_best[:, :3, :3], T_best[:, :3, 3], points)
    return (gt - pred).abs().mean(dim=(-1, -2))


def disentangled_point_matching(T_in: torch.Tensor, K_crop, out: torch.Tensor, T_gt: torch.Tensor,
                                points: torch.Tensor, syms, truths: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
    """Per-sample (B,) scores of the update's rotation, xy and depth parts (see module doc);
    ``truths``: ``symmetric_truths(T_gt, points, syms)`` if the caller has them."""
    T_gt = T_gt.to(T_in.dtype)
    points = torch.as_tensor(points, dtype=T_in.dtype, device=T_in.device)
    R_new, _, z_new, xy_over_z = update_parts(T_in, K_crop, out)
    R_gt, t_gt = T_gt[:, :3, :3], T_gt[:, :3, 3]
    z_gt = t_gt[:, 2:3]
    t_xy = torch.cat([xy_over_z * z_gt, z_gt], dim=1)
    t_z = torch.cat([t_gt[:, :2], z_new[:, None]], dim=1)
    return {
        "rotation": symmetric_point_distance(R_new, t_gt, T_gt, points, syms, truths=truths),
        "xy": symmetric_point_distance(R_gt, t_xy, T_gt, points, syms, truths=truths),
        "depth": symmetric_point_distance(R_gt, t_z, T_gt, points, syms, truths=truths),
    }


def refiner_loss(T_in: torch.Tensor, K_crop, out: torch.Tensor, T_gt: torch.Tensor,
                 points: torch.Tensor, syms, scale: torch.Tensor | None = None,
                 rotation_weight: float = 1.0, translation_scale: torch.Tensor | None = None,
                 truths: torch.Tensor | None = None) -> torch.Tensor:
    """Scalar: batch mean of the three disentangled parts' sum (the rotation part times
    ``rotation_weight``), in metres, or with ``scale`` (B,) (e.g. each sample's object
    diameter, metres) in units of it. ``translation_scale`` (B,), when given, is the unit of
    the xy and depth parts instead of ``scale`` (which then scales the rotation part alone).

    Why a scale: in metres a 20 deg error of a 16 mm nut costs ~3 mm of point distance and the
    same error of a 20 cm glass ~35 mm, so a batch mixing them hardly trains the nut's rotation.
    Why a rotation weight: in diameters the 1 cm / 5 % translation noise of a 16 mm nut costs
    ~10x its 15 deg rotation noise, so its loss (and the shared features) are mostly translation.
    ``truths``: ``symmetric_truths(T_gt, points, syms)``, for a caller scoring several updates
    against the same truths.
    """
    if not rotation_weight > 0:
        raise ValueError(f"rotation_weight: expected > 0, got {rotation_weight!r}")
    parts = disentangled_point_matching(T_in, K_crop, out, T_gt, points, syms, truths)
    rotation, translation = rotation_weight * parts["rotation"], parts["xy"] + parts["depth"]
    scale = _check_scale(scale, "scale", rotation)
    translation_scale = scale if translation_scale is None else _check_scale(translation_scale, "translation_scale", rotation)
    return (rotation / scale + translation / translation_scale).mean()


def _check_scale(scale, name: str, like: torch.Tensor) -> torch.Tensor:
    if scale is None:
        return torch.ones_like(like)
    scale = torch.as_tensor(scale, dtype=like.dtype, device=like.device)
    if scale.shape != like.shape or not bool(torch.all(scale > 0)):
        raise ValueError(f"{name}: expected {tuple(like.shape)} positive values, got {tuple(scale.shape)}")
    return scale


def coarse_loss(logits: torch.Tensor, labels: torch.Tensor) -> torch.Tensor:
    """Scalar binary cross-entropy of hypothesis logits (B,) against labels (B,) in {0, 1}."""
    if logits.ndim != 1 or labels.shape != logits.shape:
        raise ValueError(f"coarse_loss: expected logits (B,) and labels (B,), got {tuple(logits.shape)} "
                         f"and {tuple(labels.shape)}")
    labels = labels.to(logits.dtype)
    if torch.any((labels != 0) & (labels != 1)):
        raise ValueError("coarse_loss: labels must be 0 or 1")
    return F.binary_cross_entropy_with_logits(logits, labels)
