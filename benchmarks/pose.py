"""Pose estimation on a built dataset: refiner convergence, BOP scores, speed, training cost.

Per renderer (``mesh``, ``nerf``) and per material family (from ``dataset.json``'s objects'
shaders: glass, metal, ...):

(a) the refiner alone, from ground truth perturbed as in training (MegaPose's noise: 15 deg
    std per Euler axis, 1 cm std in x and y, 5 % std depth ratio): median rotation error
    (degrees, minimum over the object's symmetries) and translation error (cm) after 0, 1, 2
    and 3 iterations (``--iterations N``: 0 to N, to see where the refiner converges), with a
    95 % bootstrap interval of the last medians (instances resampled: on 30 test scenes it is
    several degrees wide, wider than most differences between refiners); ``--per-draw`` keeps
    every draw and splits each object's final depth and rotation errors into the image's offset
    (where the refiner ends on that image from any start) and the draws' scatter about it, and
    each family's draws by where the target's missing part is (``visibility_split``: visible,
    cut by the image border, hidden by other objects);
(b) the whole pipeline (104 coarse hypotheses, best -> refiner x 3; with ``--pose-hypotheses K``
    the K best refined and scored again by the coarse network) on the held-out ``test``
    split when the dataset has one (else ``train_pbr``, said so in the output) with
    ground-truth boxes, scored by ``nerfpose eval``: AR_BOP, AR_MSSD, AR_MSPD, ADD/ADI recall,
    3D IoU50;
(c) seconds per object: rendering per hypothesis, all rendering, networks, total;
(d) training cost per step (render / network) and the steps trained, from the checkpoints'
    own logs (the last steps' history they store).

Checkpoints: ``--coarse`` / ``--refiner`` (run folders), or, when not given, small narrow ones
trained here on ``train_pbr`` with the mesh renderer for ``--train-minutes`` each. Several
``--refiner`` runs refine together with the mean of their updates (``nerfpose/pose/ensemble.py``);
``--final-refiner`` runs the last iteration instead (``nerfpose pose estimate --final-refiner``), and
``--final-translation-refiner`` gives that iteration's translation part (``pose estimate`` likewise).

Run: ``.venv/bin/python benchmarks/pose.py [--dataset build/default] [--coarse RUN --refiner RUN [--nerf-refiner RUN]]
[--train-minutes 4] [--renderers mesh,nerf] [--nerf-root DIR] [--parts a,b] [--out benchmarks/out/pose.json]``.
``--parts a`` measures (a) alone (no coarse network needed; (d) for the refiner only).
Prints a Markdown table and writes the JSON.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from nerfpose.data.index import DatasetIndex  # noqa: E402
from nerfpose.eval.errors import re as rotation_error_deg  # noqa: E402
from nerfpose.eval.report import run_eval  # noqa: E402
from nerfpose.formats.bop_read import read_model_points, read_models_info  # noqa: E402
from nerfpose.pose.checkpoint import load_pose_checkpoint, resolve_device  # noqa: E402
from nerfpose.pose.detections import load_inputs  # noqa: E402
from nerfpose.pose.ensemble import load_refiner_groups  # noqa: E402
from nerfpose.pose.errors import PoseInputError  # noqa: E402
from nerfpose.pose.hypotheses import N_COARSE_ROTATIONS, rotation_angles_deg  # noqa: E402
from nerfpose.pose.mirror import mirror_symmetric_objects  # noqa: E402
from nerfpose.pose.estimation import PoseEstimator, estimate_dataset  # noqa: E402
from nerfpose.pose.render_input import layout_of  # noqa: E402
from nerfpose.pose.renderers import load_renderers  # noqa: E402
from nerfpose.pose.samples import symmetry_matrices  # noqa: E402
from nerfpose.pose.training import PARTIAL_VISIB_FRACT, perturb_poses  # noqa: E402

METRICS = ("AR_BOP", "AR_MSSD", "AR_MSPD", "AR_ADD", "AR_ADI", "IoU50")


def material_families(index: DatasetIndex) -> dict[int, str]:
    return {oid: str(o.get("shader", "unknown")).split("/")[0] for oid, o in index.objects.items()}


def pick_split(index: DatasetIndex) -> str:
    return "test" if any(p.startswith("test/") and p.endswith("/scene_gt.json") for p in index.files) else "train_pbr"


# -- checkpoints --------------------------------------------------------------------------------


def train_small(dataset: str, stage: str, minutes: float, out_dir: Path, device: str, threads: int) -> Path:
    """A narrow network trained on train_pbr with the mesh renderer (the benchmark's fallback)."""
    from nerfpose.pose.samples import PoseObjectSamples
    from nerfpose.pose.training import PoseTrainer, TrainConfig

    cfg = TrainConfig(dataset=str(dataset), split="train_pbr", stage=stage, renderer="mesh", backbone="narrow",
                      crop_size=(64, 48), batch_size=8, warmup_steps=20, steps=None, minutes=minutes,
                      device=device, checkpoint_every=0, threads=threads)
    samples = PoseObjectSamples(dataset, "train_pbr", n_points=cfg.n_points)
    trainer = PoseTrainer(cfg, samples, load_renderers(dataset, "mesh", samples.obj_ids))
    summary = trainer.train(out_dir, progress=False)
    (out_dir / "summary.json").write_text(json.dumps({**summary, "device": str(trainer.device)}, indent=2) + "\n")
    return out_dir


def training_cost(ckpt_path: str | Path) -> dict:
    """(d) from the checkpoint's own log: steps, mean seconds per step split render/network."""
    ck = load_pose_checkpoint(ckpt_path, "cpu")
    tail = ck.extra.get("history_tail") or []
    out = {"path": str(ck.path), "head": ck.head, "steps": ck.step, "renderer": ck.renderer_kind,
           "backbone": ck.network.config.get("backbone"), "crop_size": list(ck.crop_size),
           "render_input": layout_of(ck.render_channels), "stem_pool": ck.network.stem_pool,
           "render_views": int(getattr(ck.network, "render_views", 1)),
           "view_angle_deg": ck.train_config.get("view_angle_deg"),
           "border_mask": bool(ck.train_config.get("border_mask", False)),
           "batch_size": ck.train_config.get("batch_size"), "logged_steps": len(tail)}
    if ck.extra.get("soup"):  # `pose soup`: no log of its own; its step is the largest member's
        out["soup_of"] = [{"path": m["path"], "step": m["step"]} for m in ck.extra["soup"]]
    for k in ("seconds", "render", "network", "other"):
        vals = [float(r[k]) for r in tail if k in r]
        out[f"{k}_s_per_step"] = float(np.mean(vals)) if vals else None
    summary = ck.path.parent / "summary.json"   # `pose train` writes the whole run's means here
    if summary.is_file():
        sm = json.loads(summary.read_text())
        out["source"] = str(summary)
        out["seconds_s_per_step"] = sm.get("s_per_step", out["seconds_s_per_step"])
        out["render_s_per_step"] = sm.get("render_s_per_step", out["render_s_per_step"])
        out["network_s_per_step"] = sm.get("network_s_per_step", out["network_s_per_step"])
        out["device"] = sm.get("device")
    return out


# -- (a) refiner alone ------------------------------------------------------------------------


def _nearest_copy(T: np.ndarray, T_gt: np.ndarray, syms: np.ndarray) -> tuple[float, np.ndarray]:
    """(rotation error deg, that copy (4, 4)): the symmetric copy of the ground truth nearest to
    ``T`` in rotation."""
    G = T_gt[None] @ syms                      # equivalent ground-truth poses
    ang = rotation_angles_deg(T[None, :3, :3], G[:, :3, :3])[0]
    s = int(np.argmin(ang))
    return float(ang[s]), G[s]


def _errors(T: np.ndarray, T_gt: np.ndarray, syms: np.ndarray) -> tuple[float, float, float, float]:
    """(rotation error deg, translation error cm, its depth part |dz| cm, dz cm signed: + is too
    far), against the symmetric copy of the ground truth nearest in rotation."""
    ang, G = _nearest_copy(T, T_gt, syms)
    d = T[:3, 3] - G[:3, 3]
    return ang, float(100.0 * np.linalg.norm(d)), float(100.0 * abs(d[2])), float(100.0 * d[2])


def _error_rotation(T: np.ndarray, T_gt: np.ndarray, syms: np.ndarray) -> np.ndarray:
    """(3, 3) camera-frame rotation from the nearest symmetric copy of the ground truth to ``T``:
    R_T R_copy^T (its angle is ``_errors``' rotation error)."""
    return T[:3, :3] @ _nearest_copy(T, T_gt, syms)[1][:3, :3].T


def _angle_deg(R: np.ndarray) -> float:
    """Angle of the rotation ``R``, degrees (BOP's rotation error against the identity)."""
    return rotation_error_deg(R, np.eye(3))


def _mean_rotation(Rs: list[np.ndarray]) -> np.ndarray:
    """The rotation nearest (Frobenius) to the sum of ``Rs``: their chordal mean."""
    U, _, Vt = np.linalg.svd(np.sum(Rs, axis=0))
    return U @ np.diag([1.0, 1.0, np.linalg.det(U @ Vt)]) @ Vt


def fixed_point_split(draws: list[dict], iteration: int = -1) -> dict[str, dict]:
    """Per object, how much of the final signed depth error is the image's and how much the draw's.

    ``draws`` are ``refiner_alone``'s per-draw rows. For each instance (scene, image, object) the
    mean of its draws' signed dz after ``iteration`` is the image's offset, where the refiner ends
    whatever the start; the rest is the draw's scatter about it. Returns, per object id (str):
    ``image_offset_cm`` (median |offset|), ``draw_scatter_cm`` (median |dz - offset|) and
    ``image_share`` (the offsets' share of the dz variance, 0-1; 1: every draw of an image ends at
    the same depth, so more iterations or other starts cannot change it).

    Rows with the final ``rot_error`` (R_est R_gt^T, 9 numbers; ``iteration`` -1 only) split the
    rotation error the same way: ``rot_offset_deg`` (median angle of each instance's mean error
    rotation) and ``rot_scatter_deg`` (median angle of each draw's error rotation about it)."""
    by_inst: dict[tuple, list[dict]] = {}
    for r in draws:
        by_inst.setdefault((r["obj_id"], r["scene_id"], r["im_id"]), []).append(r)
    out: dict[str, dict] = {}
    for obj in sorted({k[0] for k in by_inst}):
        insts = [v for k, v in by_inst.items() if k[0] == obj]
        groups = [np.asarray([r["errors"][iteration][3] for r in v]) for v in insts]
        offsets = np.concatenate([np.full(len(g), g.mean()) for g in groups])
        dz = np.concatenate(groups)
        total = float(np.var(dz))
        row = {"instances": len(groups), "draws": int(dz.size),
               "image_offset_cm": round(float(np.median(np.abs([g.mean() for g in groups]))), 3),
               "draw_scatter_cm": round(float(np.median(np.abs(dz - offsets))), 3),
               "image_share": round(float(np.var(offsets) / total), 3) if total > 0 else 1.0}
        if iteration in (-1, len(draws[0]["errors"]) - 1) and all("rot_error" in r for v in insts for r in v):
            means, scatter = [], []
            for v in insts:
                Rs = [np.asarray(r["rot_error"], dtype=np.float64).reshape(3, 3) for r in v]
                M = _mean_rotation(Rs)
                means.append(_angle_deg(M))
                scatter += [_angle_deg(R @ M.T) for R in Rs]
            row["rot_offset_deg"] = round(float(np.median(means)), 3)
            row["rot_scatter_deg"] = round(float(np.median(scatter)), 3)
        out[str(obj)] = row
    return out


#: The groups of ``visibility_split``, in the order printed.
VISIBILITY_GROUPS = ("visible", "cut", "hidden", "edge")


def visibility_group(visib_fract: float, cut: bool, visible_min: float = PARTIAL_VISIB_FRACT) -> str:
    """Where a target's missing part is: ``visible`` (at least ``visible_min`` of it visible, its
    whole box inside the image), ``cut`` (less visible, its box leaves the image: the border
    hides it), ``hidden`` (less visible, its box inside: other objects hide it), ``edge`` (at
    least ``visible_min`` visible with its box leaving the image: a sliver cut by the border)."""
    if visib_fract >= visible_min:
        return "edge" if cut else "visible"
    return "cut" if cut else "hidden"


def visibility_split(draws: list[dict], families: dict[int, str],
                     visible_min: float = PARTIAL_VISIB_FRACT) -> dict[str, dict]:
    """Per material family and ``visibility_group``, the medians of the draws' start and final
    errors: ``start`` and ``last`` are [rotation (deg), translation (cm)], with the number of
    ``draws`` and ``instances``. ``draws`` are ``refiner_alone``'s per-draw rows (with ``cut``)."""
    out: dict[str, dict] = {}
    grouped: dict[tuple[str, str], list[dict]] = {}
    for r in draws:
        g = visibility_group(r["visib_fract"], r["cut"], visible_min)
        grouped.setdefault((families[r["obj_id"]], g), []).append(r)
    for (fam, g), rows in sorted(grouped.items(), key=lambda kv: (kv[0][0], VISIBILITY_GROUPS.index(kv[0][1]))):
        e = np.asarray([[r["errors"][0][:2], r["errors"][-1][:2]] for r in rows])  # (n, 2, 2)
        out.setdefault(fam, {})[g] = {
            "draws": len(rows), "instances": len({(r["obj_id"], r["scene_id"], r["im_id"]) for r in rows}),
            "start": np.median(e[:, 0], axis=0).round(3).tolist(), "last": np.median(e[:, 1], axis=0).round(3).tolist()}
        inward = [r["border_px"][2] for r in rows if "border_px" in r]
        if inward:  # cut and edge draws: the mean final offset into the image (border_offsets)
            out[fam][g]["inward_px"] = round(float(np.mean(inward)), 3)
    return out


def box_leaves_image(box_xyxy: np.ndarray | None, width: int, height: int) -> bool:
    """Whether a box (xyxy, continuous pixels) reaches beyond the width x height image."""
    if box_xyxy is None:
        return False
    x0, y0, x1, y1 = (float(v) for v in box_xyxy)
    return x0 < 0 or y0 < 0 or x1 > width or y1 > height


def inward_normal(box_xyxy: np.ndarray | None, width: int, height: int) -> np.ndarray | None:
    """The unit image-plane direction (x right, y down) from the border into the image for a box
    (xyxy, continuous pixels) that leaves the width x height image, each side weighted by how far
    the box overflows it; None for a box inside the image (or one overflowing opposite sides equally)."""
    if not box_leaves_image(box_xyxy, width, height):
        return None
    x0, y0, x1, y1 = (float(v) for v in box_xyxy)
    n = np.array([max(0.0, -x0) - max(0.0, x1 - width), max(0.0, -y0) - max(0.0, y1 - height)])
    norm = float(np.linalg.norm(n))
    return n / norm if norm > 0 else None


def border_offsets(T: np.ndarray, T_gt: np.ndarray, K: np.ndarray, normal: np.ndarray) -> list[float]:
    """[into the image, along the border] (pixels): where the estimate's object origin projects,
    less where the truth's does, resolved on the border's inward ``normal`` and its perpendicular.
    A refiner that pulls cut objects into the image has a positive mean of the first."""
    def px(t):
        p = K @ t
        return p[:2] / p[2]
    d = px(T[:3, 3]) - px(T_gt[:3, 3])
    return [float(d @ normal), float(d @ np.array([-normal[1], normal[0]]))]


def _medians(e: list, draws: int, resamples: int = 2000, seed: int = 0) -> dict:
    """Medians per iteration, and a 95 % bootstrap interval of the last iteration's rotation and
    translation medians with the *instances* resampled (rows come in blocks of ``draws`` per
    instance): the draws of one instance are not independent, the instances are."""
    a = np.asarray(e)  # (n, iterations + 1, 3)
    per_instance = a[:, -1, :2].reshape(-1, draws, 2)  # (instances, draws, rot / trans)
    idx = np.random.default_rng(seed).integers(0, len(per_instance), (resamples, len(per_instance)))
    meds = np.median(per_instance[idx].reshape(resamples, -1, 2), axis=1)  # (resamples, 2)
    lo, hi = np.percentile(meds, [2.5, 97.5], axis=0)
    return {"n": len(a), "instances": len(per_instance), "rot_deg": np.median(a[:, :, 0], axis=0).round(3).tolist(),
            "trans_cm": np.median(a[:, :, 1], axis=0).round(3).tolist(),
            "depth_cm": np.median(a[:, :, 2], axis=0).round(3).tolist(),
            "last_ci95": {"rot_deg": [round(float(lo[0]), 3), round(float(hi[0]), 3)],
                          "trans_cm": [round(float(lo[1]), 3), round(float(hi[1]), 3)]}}


def refiner_alone(estimator: PoseEstimator, inputs, families: dict[int, str], syms: dict[int, np.ndarray],
                  draws: int, seed: int, iterations: int = 3, scene_ids: set[int] | None = None,
                  per_draw: list | None = None) -> dict:
    """Medians per material family, and per object under ``"per_object"`` (same draws). A list
    given as ``per_draw`` receives one row per draw: the instance and its ``_errors`` after
    each iteration."""
    from PIL import Image

    rng = np.random.default_rng(seed)
    errs: dict[str, list] = {}
    per_obj: dict[int, list] = {}
    for (sid, iid), rec in sorted(inputs.images.items()):
        if scene_ids is not None and sid not in scene_ids:
            continue
        gts = [g for g in rec.gt if g.visib_fract >= 0.1 and g.obj_id in estimator.renderers]
        if not gts:
            continue
        rgb = np.asarray(Image.open(rec.rgb_path).convert("RGB"))
        for g in gts:
            cut = box_leaves_image(g.box_obj, rgb.shape[1], rgb.shape[0])
            normal = inward_normal(g.box_obj, rgb.shape[1], rgb.shape[0]) if per_draw is not None else None
            for T0 in perturb_poses(np.repeat(g.T_cam_obj[None], draws, axis=0), rng, 15.0, 0.01, 0.05):
                trace: list = []
                estimator.refine(rgb, rec.K, g.obj_id, T0, iterations=iterations, trace=trace)
                trace = [T0] + trace + [trace[-1] if trace else T0] * (iterations - len(trace))
                row = [_errors(T, g.T_cam_obj, syms[g.obj_id]) for T in trace]
                if per_draw is not None:
                    border = ({} if normal is None else {"border_px": [
                        round(v, 3) for v in border_offsets(trace[0], g.T_cam_obj, rec.K, normal)
                        + border_offsets(trace[-1], g.T_cam_obj, rec.K, normal)]})
                    per_draw.append({**border, "scene_id": sid, "im_id": iid, "obj_id": g.obj_id,
                                     "visib_fract": round(float(g.visib_fract), 4),
                                     "cut": cut,
                                     "depth_cm": round(100.0 * float(g.T_cam_obj[2, 3]), 3),
                                     "errors": [[round(v, 4) for v in e] for e in row],
                                     "rot_error": _error_rotation(trace[-1], g.T_cam_obj, syms[g.obj_id])
                                     .round(7).ravel().tolist()})
                row = [e[:3] for e in row]
                errs.setdefault(families[g.obj_id], []).append(row)
                per_obj.setdefault(g.obj_id, []).append(row)
    if not errs:
        raise PoseInputError("benchmark (a): no target with visib_fract >= 0.1"
                             + (f" in scenes {sorted(scene_ids)}" if scene_ids is not None else ""))
    out = {fam: _medians(e, draws) for fam, e in sorted(errs.items())}
    out["per_object"] = {str(o): _medians(e, draws) for o, e in sorted(per_obj.items())}
    return out


# -- (b), (c) the pipeline ----------------------------------------------------------------------


def pipeline(dataset: str, split: str, renderer: str, coarse: str, refiner: str, out_dir: Path,
             families: dict[int, str], nerf_root: str | None, device: str, pose_hypotheses: int = 1,
             mirror_average: bool = False, final_refiner: list[str] | None = None, final_iterations: int = 1,
             final_translation: list[str] | None = None) -> dict:
    csv = out_dir / f"results_{renderer}.csv"
    t0 = time.perf_counter()
    s = estimate_dataset(dataset, split, renderer, coarse, refiner, str(csv), nerf_root=nerf_root,
                         device=device, progress=False, pose_hypotheses=pose_hypotheses, mirror_average=mirror_average,
                         final_refiner=final_refiner, final_iterations=final_iterations,
                         final_translation=final_translation)
    wall = time.perf_counter() - t0
    ev = run_eval(str(csv), dataset, out_dir=str(out_dir / f"eval_{renderer}"), split=split, echo=False)
    per_fam: dict[str, dict] = {}
    for fam in sorted(set(families.values())):
        objs = [(o, r) for o, r in ev["per_object"].items() if families.get(int(o)) == fam and r["n_targets"] > 0]
        if not objs:
            continue
        n = sum(r["n_targets"] for _, r in objs)
        row = {k: sum(r[k] * r["n_targets"] for _, r in objs) / n for k in METRICS}
        ests = [e for e in s["per_estimate"] if families.get(e["obj_id"]) == fam]
        for k in ("render_per_hypothesis_s", "render_s", "network_s", "total_s"):
            row[k] = float(np.mean([e[k] for e in ests])) if ests else None
        row["n_targets"] = n
        per_fam[fam] = row
    n_all = sum(r["n_targets"] for r in ev["per_object"].values())
    return {"split": split, "all": {**{k: ev[k] for k in METRICS}, "n_targets": n_all}, "per_material": per_fam,
            "mean_per_object_s": s["mean_per_object"], "n_estimates": s["n_estimates"], "wall_s": wall,
            "csv": str(csv), "pose_hypotheses": pose_hypotheses}


# -- report -------------------------------------------------------------------------------------


def markdown(res: dict) -> str:
    L = [f"## Pose benchmark on `{res['dataset']}` (split `{res['split']}`, {res['device']}, "
         f"{res['threads']} torch threads)", ""]
    L += [f"Checkpoints: coarse `{res['coarse']}`, refiner `{res['refiner']}`"
          + (f" (nerf rows: `{res['nerf_refiner']}`)" if res.get("nerf_refiner") not in (None, res["refiner"]) else ""), ""]
    if res.get("final_refiner") or res.get("nerf_final_refiner"):
        k = res.get("final_iterations", 1)
        L += [(f"The last {k} iterations run" if k > 1 else "The last iteration runs") + f" the final refiner `{res.get('final_refiner')}`"
              + (f" (nerf rows: `{res['nerf_final_refiner']}`)"
                 if res.get("nerf_final_refiner") != res.get("final_refiner") else "") + ".", ""]
    if res.get("final_translation_refiner") or res.get("nerf_final_translation_refiner"):
        k = res.get("final_iterations", 1)
        L += [(f"The last {k} iterations take" if k > 1 else "The last iteration takes")
              + f" the translation part of the update from `{res.get('final_translation_refiner')}`"
              + (f" (nerf rows: `{res['nerf_final_translation_refiner']}`)"
                 if res.get("nerf_final_translation_refiner") != res.get("final_translation_refiner") else "") + ".", ""]
    if res["split"] != "test":
        L += [f"Note: split `{res['split']}` is not held out: networks trained here (or by default) saw these images.", ""]
    if res.get("mirror_average"):
        L += ["The refiner's updates are averaged with the mirrored crops' (`--mirror-average`) for objects "
              + ", ".join(map(str, res["mirror_average"])) + ".", ""]
    if res.get("scenes"):
        L += [f"Part (a) on scenes {' '.join(map(str, res['scenes']))} of the split only.", ""]
    steps = " / ".join(str(i) for i in range(res.get("iterations", 3) + 1))
    L += [f"### (a) Refiner alone from perturbed ground truth: median error after {steps} iterations", "",
          "The interval is the 95 % bootstrap interval of the last median, the instances (not the draws) resampled.", "",
          "| Renderer | Material | n (instances) | rotation (deg) | its interval | translation (cm) | its interval "
          "| its depth part, abs(dz) (cm) |",
          "|---|---|---|---|---|---|---|---|"]
    fixed_points, visibility = [], []
    for r, rr in res["renderers"].items():
        ra = dict(rr.get("refiner_alone", {}))
        per_obj = ra.pop("per_object", {})
        if "fixed_point" in ra:
            fixed_points.append((r, ra.pop("fixed_point")))
        if "visibility" in ra:
            visibility.append((r, ra.pop("visibility")))
        rows = list(ra.items()) + [(f"obj {o} ({res['families'].get(o, '?')})", a) for o, a in per_obj.items()]
        for fam, a in rows:
            ci = a["last_ci95"]
            L.append(f"| {r} | {fam} | {a['n']} ({a['instances']}) | {' / '.join(f'{v:.1f}' for v in a['rot_deg'])} | "
                     f"{ci['rot_deg'][0]:.1f}-{ci['rot_deg'][1]:.1f} | "
                     f"{' / '.join(f'{v:.2f}' for v in a['trans_cm'])} | {ci['trans_cm'][0]:.2f}-{ci['trans_cm'][1]:.2f} | "
                     f"{' / '.join(f'{v:.2f}' for v in a['depth_cm'])} |")
    if fixed_points:
        L += ["", "Where each draw ends (`--per-draw`): per instance, the mean signed dz of its draws after the "
              "last iteration (and the mean of their error rotations) is the image's offset; the draws scatter "
              "about it.", "",
              "| Renderer | object | instances | image offset, median abs (cm) | draw scatter, median abs (cm) "
              "| offsets' share of the dz variance | rotation: image offset (deg) | draw scatter (deg) |",
              "|---|---|---|---|---|---|---|---|"]
        for r, fp in fixed_points:
            for o, v in fp.items():
                rot = (f"{v['rot_offset_deg']:.1f} | {v['rot_scatter_deg']:.1f}" if "rot_offset_deg" in v else "- | -")
                L.append(f"| {r} | obj {o} ({res['families'].get(o, '?')}) | {v['instances']} | {v['image_offset_cm']:.2f} "
                         f"| {v['draw_scatter_cm']:.2f} | {v['image_share']:.2f} | {rot} |")
    if visibility:
        at = f"{PARTIAL_VISIB_FRACT:g}"
        L += ["", f"Where the missing part is (`--per-draw`): visible = visib_fract >= {at} and bbox_obj inside the "
              f"image; cut = under {at} with bbox_obj leaving the image (the border hides it); hidden = under {at} "
              f"inside it (other objects hide it); edge = at least {at} with bbox_obj leaving it. Medians, rotation "
              "(deg) / translation (cm), and the last over the start; for groups cut by the border, the mean of "
              "the final estimate's projected origin offset into the image, pixels (into).", "",
              "| Renderer | Material | group | draws (instances) | start | last | last / start | into (px) |",
              "|---|---|---|---|---|---|---|---|"]
        for r, vis in visibility:
            for fam, groups in vis.items():
                for g, v in groups.items():
                    (r0, t0), (r1, t1) = v["start"], v["last"]
                    ratio = f"{r1 / r0:.2f} / {t1 / t0:.2f}" if r0 > 0 and t0 > 0 else "-"
                    into = f"{v['inward_px']:+.2f}" if "inward_px" in v else "-"
                    L.append(f"| {r} | {fam} | {g} | {v['draws']} ({v['instances']}) | {r0:.2f} / {t0:.3f} "
                             f"| {r1:.2f} / {t1:.3f} | {ratio} | {into} |")
    k = res.get("pose_hypotheses", 1)
    L += ["", "### (b) Whole pipeline, ground-truth boxes (`nerfpose eval`, %) and (c) seconds per object", "",
          ("The best coarse hypothesis refined." if k == 1 else
           f"The {k} best coarse hypotheses refined, the one the coarse network scores highest kept."), "",
          "Targets: ground truth with visib_fract >= 0.1 (eval's); every instance with visib_fract > 0 is estimated "
          "and timed.", "",
          "| Renderer | Material | targets | " + " | ".join(METRICS) + " | render/hyp (ms) | render (s) | networks (s) | total (s) |",
          "|" + "---|" * (len(METRICS) + 7)]
    for r, rr in res["renderers"].items():
        if "skipped" in rr:
            L.append(f"| {r} | skipped: {rr['skipped']} |" + " |" * (len(METRICS) + 5))
            continue
        if "pipeline" not in rr:
            continue
        p = rr["pipeline"]
        rows = list(p["per_material"].items()) + [("all", {**p["all"], **p["mean_per_object_s"]})]
        for fam, m in rows:
            L.append(f"| {r} | {fam} | {m['n_targets']} | " + " | ".join(f"{100 * m[k]:.1f}" for k in METRICS)
                     + f" | {1e3 * m['render_per_hypothesis_s']:.2f} | {m['render_s']:.3f} | {m['network_s']:.3f} | {m['total_s']:.3f} |")
    L += ["", "### (d) Training cost (from the checkpoints' logs)", "",
          "| Network | steps | backbone | input | crop | batch | s/step | render s/step | network s/step |",
          "|---|---|---|---|---|---|---|---|---|"]
    for t in res["training"]:
        f = lambda v: "?" if v is None else f"{v:.3f}"  # noqa: E731
        arch = t['backbone'] + ("" if t.get('stem_pool', True) else ", no stem pool")
        views = t.get('render_views', 1)
        shown = t.get('render_input', 'rgb') + ("" if views == 1 else f", {views} views {t.get('view_angle_deg'):g} deg")
        shown += ", border mask" if t.get("border_mask") else ""
        soup = f", the weights' mean of {len(t['soup_of'])} runs (steps: largest)" if t.get("soup_of") else ""
        L.append(f"| {t['head']} ({t['renderer']}{soup}) | {t['steps']} | {arch} | {shown} | "
                 f"{t['crop_size'][0]}x{t['crop_size'][1]} | "
                 f"{t['batch_size']} | {f(t['seconds_s_per_step'])} | {f(t['render_s_per_step'])} | {f(t['network_s_per_step'])} |")
    return "\n".join(L) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--dataset", default=str(REPO / "build" / "default"))
    ap.add_argument("--coarse", default=None, metavar="RUN")
    ap.add_argument("--refiner", default=None, nargs="+", metavar="RUN",
                    help="refiner run(s); several refine with the mean of their updates (nerfpose/pose/ensemble.py)")
    ap.add_argument("--nerf-refiner", default=None, nargs="+", metavar="RUN",
                    help="refiner(s) for the nerf renderer's rows (e.g. fine-tuned on NeRF renders; default --refiner)")
    ap.add_argument("--final-refiner", default=None, nargs="+", metavar="RUN",
                    help="refiner(s) for the last iteration instead of --refiner (`pose estimate --final-refiner`)")
    ap.add_argument("--nerf-final-refiner", default=None, nargs="+", metavar="RUN",
                    help="the same for the nerf renderer's rows (default --final-refiner)")
    ap.add_argument("--final-translation-refiner", default=None, nargs="+", metavar="RUN",
                    help="refiner(s) giving the translation part of the last iteration's update "
                         "(`pose estimate --final-translation-refiner`)")
    ap.add_argument("--nerf-final-translation-refiner", default=None, nargs="+", metavar="RUN",
                    help="the same for the nerf renderer's rows (default --final-translation-refiner)")
    ap.add_argument("--final-iterations", type=int, default=1, metavar="K",
                    help="with --final-refiner or --final-translation-refiner: how many of the last iterations "
                         "they run (default 1)")
    ap.add_argument("--train-minutes", type=float, default=4.0, help="per network, when --coarse/--refiner are not given")
    ap.add_argument("--renderers", default="mesh,nerf")
    ap.add_argument("--nerf-root", default=None, metavar="DIR", help="NeRF checkpoints (default DATASET/nerf)")
    ap.add_argument("--split", default=None, help="default: test when the dataset has it, else train_pbr")
    ap.add_argument("--scenes", type=int, nargs="+", default=None, metavar="ID",
                    help="part (a) on these scene ids of the split only (e.g. training scenes both of two runs saw)")
    ap.add_argument("--pose-hypotheses", type=int, default=1, metavar="K",
                    help="(b): refine the K best coarse hypotheses, keep the best rescored (default 1)")
    ap.add_argument("--draws", type=int, default=2, help="perturbations per object for (a)")
    ap.add_argument("--iterations", type=int, default=3,
                    help="(a): refiner iterations (default 3, the acceptance's; more shows where it converges)")
    ap.add_argument("--per-draw", action="store_true",
                    help="(a): keep every draw's errors per iteration in the JSON, and split each object's final "
                         "depth and rotation errors into the image's offset and the draws' scatter "
                         "(fixed_point_split), and each family's draws into visible / cut / hidden / edge "
                         "(visibility_split)")
    ap.add_argument("--mirror-average", action="store_true",
                    help="refiner: average each update with the mirrored crops' for objects with a mirror plane "
                         "(nerfpose/pose/mirror.py; `nerfpose pose estimate --mirror-average`)")
    ap.add_argument("--threads", type=int, default=1,
                    help="torch CPU threads (default 1: on a shared 2-core machine 2 threads measured 6-8x slower)")
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--parts", default="a,b", help="comma list of a (refiner alone), b (pipeline, with (c)); (d) always")
    ap.add_argument("--out", default=str(REPO / "benchmarks" / "out" / "pose.json"),
                    help="the JSON report (a .md beside it); a folder gets pose.json inside it")
    args = ap.parse_args(argv)

    torch.set_num_threads(args.threads)
    if args.iterations < 1:
        print(f"benchmarks/pose.py: --iterations {args.iterations}: expected at least 1", file=sys.stderr)
        return 2
    finals = (args.final_refiner, args.nerf_final_refiner, args.final_translation_refiner,
              args.nerf_final_translation_refiner)
    if args.final_iterations < 1 or (args.final_iterations != 1 and not any(finals)):
        print(f"benchmarks/pose.py: --final-iterations {args.final_iterations}: expected >= 1, with --final-refiner "
              "or --final-translation-refiner", file=sys.stderr)
        return 2
    if not (Path(args.dataset) / "dataset.json").is_file():
        print(f"benchmarks/pose.py: {args.dataset}/dataset.json not found (build the dataset first: make dataset)", file=sys.stderr)
        return 2
    try:  # the device and the given checkpoints, before anything is written
        resolve_device(args.device)
        if args.coarse:
            load_pose_checkpoint(args.coarse, "cpu", head="coarse")
        for runs, option in ((args.refiner, "--refiner"), (args.nerf_refiner, "--nerf-refiner"),
                             (args.final_refiner, "--final-refiner"), (args.nerf_final_refiner, "--nerf-final-refiner"),
                             (args.final_translation_refiner, "--final-translation-refiner"),
                             (args.nerf_final_translation_refiner, "--nerf-final-translation-refiner")):
            if runs:
                load_refiner_groups(runs, "cpu", option)
    except PoseInputError as exc:
        print(f"benchmarks/pose.py: {' '.join(str(exc).split())}", file=sys.stderr)
        return 2
    out_path = Path(args.out)
    if out_path.is_dir():  # a folder: write into it rather than fail after the whole benchmark
        out_path = out_path / "pose.json"
    work = out_path.parent / (out_path.stem + "_work")
    work.mkdir(parents=True, exist_ok=True)
    index = DatasetIndex.load(args.dataset)
    families = material_families(index)
    split = args.split or pick_split(index)

    parts = set(args.parts.split(","))
    if not 1 <= args.pose_hypotheses <= N_COARSE_ROTATIONS:
        print(f"benchmarks/pose.py: --pose-hypotheses {args.pose_hypotheses}: expected 1 to {N_COARSE_ROTATIONS}",
              file=sys.stderr)
        return 2
    if args.scenes is not None and "b" in parts:
        print("benchmarks/pose.py: --scenes restricts part (a) only: pass --parts a", file=sys.stderr)
        return 2
    if not parts or not parts <= {"a", "b"}:
        print(f"benchmarks/pose.py: --parts {args.parts!r}: expected a comma list of a, b", file=sys.stderr)
        return 2
    coarse, refiner = args.coarse, args.refiner
    if coarse is None and "b" in parts:
        coarse = str(train_small(args.dataset, "coarse", args.train_minutes, work / "train_coarse", args.device, args.threads))
    if refiner is None:
        refiner = [str(train_small(args.dataset, "refiner", args.train_minutes, work / "train_refiner", args.device, args.threads))]
    nerf_refiner = args.nerf_refiner or refiner
    final, nerf_final = args.final_refiner, args.nerf_final_refiner or args.final_refiner
    moving = args.final_translation_refiner
    nerf_moving = args.nerf_final_translation_refiner or moving

    res = {"dataset": args.dataset, "split": split, "scenes": args.scenes, "device": args.device, "threads": args.threads,
           "coarse": coarse, "refiner": " + ".join(refiner), "nerf_refiner": " + ".join(nerf_refiner),
           "final_refiner": " + ".join(final) if final else None,
           "final_iterations": args.final_iterations if (final or nerf_final or moving or nerf_moving) else 0,
           "nerf_final_refiner": " + ".join(nerf_final) if nerf_final else None,
           "final_translation_refiner": " + ".join(moving) if moving else None,
           "nerf_final_translation_refiner": " + ".join(nerf_moving) if nerf_moving else None,
           "families": {str(k): v for k, v in families.items()}, "parts": sorted(parts), "pose_hypotheses": args.pose_hypotheses,
           "iterations": args.iterations, "mirror_average": [],
           "training": [training_cost(c) for c in dict.fromkeys((coarse, *refiner, *nerf_refiner, *(final or ()),
                                                                  *(nerf_final or ()), *(moving or ()),
                                                                  *(nerf_moving or ()))) if c],
           "renderers": {}}
    inputs = load_inputs(args.dataset, split)
    info = read_models_info(args.dataset)
    obj_ids = sorted({g.obj_id for r in inputs.images.values() for g in r.gt})
    syms = {o: symmetry_matrices(info[o], 0.01) for o in obj_ids}
    points = {o: read_model_points(args.dataset, o) for o in obj_ids}
    if args.mirror_average:
        res["mirror_average"] = sorted(o for o, ok in mirror_symmetric_objects(args.dataset, obj_ids).items() if ok)
    ck_c = load_pose_checkpoint(coarse, args.device, head="coarse") if coarse else None
    for r in args.renderers.split(","):
        t0 = time.perf_counter()
        try:
            renderers = load_renderers(args.dataset, r, obj_ids, nerf_root=args.nerf_root, device=args.device)
        except PoseInputError as exc:
            res["renderers"][r] = {"skipped": " ".join(str(exc).split())}
            print(f"{r}: skipped ({res['renderers'][r]['skipped']})", file=sys.stderr)
            continue
        refiner_r = nerf_refiner if r == "nerf" else refiner
        final_r = nerf_final if r == "nerf" else final
        ck_r = load_refiner_groups(refiner_r, args.device)
        moving_r = nerf_moving if r == "nerf" else moving
        ck_f = load_refiner_groups(final_r, args.device, "--final-refiner") if final_r else None
        ck_m = load_refiner_groups(moving_r, args.device, "--final-translation-refiner") if moving_r else None
        est = PoseEstimator(ck_c, ck_r, renderers, iterations=3, points=points, mirror_average=res["mirror_average"],
                            final_refiner=ck_f, final_iterations=args.final_iterations, final_translation=ck_m)
        scene_ids = None if args.scenes is None else set(args.scenes)
        draws_r: list | None = [] if args.per_draw else None
        rr = ({"refiner_alone": refiner_alone(est, inputs, families, syms, args.draws, args.seed, args.iterations,
                                                scene_ids=scene_ids, per_draw=draws_r)}
              if "a" in parts else {})
        if draws_r:
            rr["refiner_alone_draws"] = draws_r
            rr["refiner_alone"]["fixed_point"] = fixed_point_split(draws_r)
            rr["refiner_alone"]["visibility"] = visibility_split(draws_r, families)
        if "b" in parts:
            rr["pipeline"] = pipeline(args.dataset, split, r, coarse, refiner_r, work, families, args.nerf_root, args.device,
                                      args.pose_hypotheses, args.mirror_average, final_r, args.final_iterations,
                                      moving_r)
        rr["wall_s"] = time.perf_counter() - t0
        res["renderers"][r] = rr
        print(f"{r}: done in {rr['wall_s']:.0f} s", file=sys.stderr)
    md = markdown(res)
    print(md)
    out_path.write_text(json.dumps(res, indent=1) + "\n")
    out_path.with_suffix(".md").write_text(md)
    print(f"wrote {out_path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
