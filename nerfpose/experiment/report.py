"""The experiment's tables, chart and overlay sheet, computed from the results CSVs.

Per configuration and material, ``nerfpose eval`` (``eval.report.run_eval``) scores the
configuration's results CSV on the test split restricted to that material's targets (a BOP
targets file per material, written from the split's ground truth: every instance with
``visib_fract`` >= 0.1), so each table cell is the BOP toolkit's pooled recall over exactly those
targets. AR_BOP also gets a 95 % bootstrap interval over targets (image-object groups resampled
with replacement) so a reader can judge the noise of a small test set, and each of the paper's
comparisons (NeRF vs mesh, fine-tuned vs not) a paired bootstrap interval of the difference: both
configurations scored on the same resampled targets.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from ..eval.report import BOX_RT_KEYS, POSE_KEYS, run_eval
from .config import CONFIGURATIONS, ExperimentSpec

VISIB_GT_MIN = 0.1
BOOTSTRAP_SAMPLES = 1000
_HEAD = {"AR_BOP": "AR_BOP", "AR_MSPD": "AR_MSPD", "AR_MSSD": "AR_MSSD", "AR_ADD": "AR_ADD", "AR_ADI": "AR_ADI",
         "IoU25": "IoU25", "IoU50": "IoU50", "IoU75": "IoU75", "5deg2cm": "5°2cm", "5deg5cm": "5°5cm",
         "10deg2cm": "10°2cm", "10deg5cm": "10°5cm"}


def material_targets(dataset: Path, split: str, shaders: dict[int, str], materials) -> dict[str, list[dict]]:
    """BOP19-style targets (``scene_id, im_id, obj_id, inst_count``) of the split per material, and ``all``."""
    from ..formats import bop_read

    out: dict[str, list[dict]] = {m: [] for m in (*materials, "all")}
    for scene_id, scene in sorted(bop_read.read_split(str(dataset), split).items()):
        for im_id, gts in sorted(scene.gt.items()):
            counts: dict[int, int] = {}
            for k, g in enumerate(gts):
                if scene.gt_info[im_id][k]["visib_fract"] >= VISIB_GT_MIN:
                    counts[g.obj_id] = counts.get(g.obj_id, 0) + 1
            for obj_id, n in sorted(counts.items()):
                t = {"scene_id": scene_id, "im_id": im_id, "obj_id": obj_id, "inst_count": n}
                fam = shaders[obj_id].split("/", 1)[0]
                if fam in out:
                    out[fam].append(t)
                out["all"].append(t)
    return out


class _ScoredGroups:
    """One results CSV's image-object target groups on a targets file, with their errors, and
    AR_BOP of any resample of them (the BOP toolkit's pooled recall, as ``nerfpose eval``)."""

    def __init__(self, results_csv: str, dataset: Path, split: str, targets_path: str):
        from ..eval import recall as RC
        from ..eval.evaluate import EvalConfig, build_groups, build_object_model
        from ..eval.report import load_ground_truth
        from ..eval.results import read_results
        from ..formats import bop_read

        cfg = EvalConfig(visib_gt_min=VISIB_GT_MIN)
        images = load_ground_truth(str(dataset), split, targets_path)
        infos = bop_read.read_models_info(str(dataset))
        obj_ids = sorted({g.obj_id for img in images for g in img.instances})
        self.models = {o: build_object_model(o, bop_read.read_model_points(str(dataset), o), infos[o]) for o in obj_ids}
        groups, _ = build_groups(read_results(results_csv), images, self.models, cfg)
        # keyed by (scene, image, object): two configurations' groups pair up by key
        self.groups = {(g.scene_id, g.im_id, g.obj_id): g for g in groups if g.n_targets > 0}
        self.keys = sorted(self.groups)
        self._index = {k: i for i, k in enumerate(self.keys)}
        width = bop_read.read_camera(str(dataset)).width
        thresholds = {"MSSD": lambda o: RC.MSSD_FRACTIONS * self.models[o].diameter,
                      "MSPD": lambda o: RC.mspd_thresholds_px(width)}
        # Each group's matched-target counts once; AR_BOP of any resample is then a weighted sum
        # (exact integers: the same numbers as scoring the resampled groups one by one).
        ordered = [self.groups[k] for k in self.keys]
        self._targets = np.array([g.n_targets for g in ordered], dtype=np.int64)
        self._matched = {name: RC.matched_counts(ordered, name, thr) for name, thr in thresholds.items()}

    def ar_bop_of_counts(self, counts: np.ndarray) -> float:
        """AR_BOP of a multiset of groups: ``counts[i]`` copies of ``self.keys[i]``."""
        counts = np.asarray(counts, dtype=np.int64)
        total = int(counts @ self._targets)
        if total == 0:
            return 0.0
        return 0.5 * sum(float(np.mean((counts @ self._matched[n]) / total)) for n in ("MSSD", "MSPD"))

    def ar_bop(self, keys) -> float:
        """AR_BOP over the groups ``keys`` (repeats count again), as ``nerfpose eval`` pools them."""
        return self.ar_bop_of_counts(np.bincount([self._index[k] for k in keys], minlength=len(self.keys)))

    def resample_counts(self, rng: np.random.Generator) -> np.ndarray:
        """One bootstrap resample: as many groups as there are, drawn with replacement, as counts."""
        n = len(self.keys)
        return np.bincount(rng.integers(0, n, n), minlength=n)


def bootstrap_ar_bop(results_csv: str, dataset: Path, split: str, targets_path: str, n: int = BOOTSTRAP_SAMPLES,
                     seed: int = 0) -> tuple[float, float] | None:
    """95 % percentile interval of AR_BOP over image-object groups resampled with replacement."""
    scored = _ScoredGroups(results_csv, dataset, split, targets_path)
    if not scored.keys:
        return None
    rng = np.random.default_rng(seed)
    values = [scored.ar_bop_of_counts(scored.resample_counts(rng)) for _ in range(n)]
    lo, hi = np.percentile(values, [2.5, 97.5])
    return float(lo), float(hi)


def paired_bootstrap_difference(csv_a: str, csv_b: str, dataset: Path, split: str, targets_path: str,
                                n: int = BOOTSTRAP_SAMPLES, seed: int = 0) -> dict | None:
    """AR_BOP(b) - AR_BOP(a) on the same targets, with a 95 % interval from resampling the
    image-object groups *once for both* (a paired bootstrap: the two methods face the same
    resampled test set, so target difficulty cancels and the interval is narrower than the
    two single intervals suggest). Also the fraction of resamples where b is better."""
    return _paired_difference(_ScoredGroups(csv_a, dataset, split, targets_path),
                              _ScoredGroups(csv_b, dataset, split, targets_path), n, seed)


def _paired_difference(a: _ScoredGroups, b: _ScoredGroups, n: int = BOOTSTRAP_SAMPLES, seed: int = 0) -> dict | None:
    keys = a.keys
    if not keys or b.keys != keys:
        return None
    rng = np.random.default_rng(seed)
    diffs = []
    for _ in range(n):
        counts = a.resample_counts(rng)  # the same resample for both
        diffs.append(b.ar_bop_of_counts(counts) - a.ar_bop_of_counts(counts))
    lo, hi = np.percentile(diffs, [2.5, 97.5])
    return {"difference": b.ar_bop(keys) - a.ar_bop(keys), "ci95": [float(lo), float(hi)],
            "p_better": float(np.mean(np.asarray(diffs) > 0)), "p_worse": float(np.mean(np.asarray(diffs) < 0)),
            "groups": len(keys)}


#: The comparisons the paper's claims rest on: (name, baseline, challenger).
COMPARISONS = (("Ours - MegaPose", "MegaPose", "Ours"), ("Ours(f) - Ours", "Ours", "Ours(f)"),
               ("Ours(f) - MegaPose", "MegaPose", "Ours(f)"))


def compare_configurations(dataset: Path, exp: ExperimentSpec, results: dict[str, str], eval_dir: Path) -> dict:
    """``{comparison: {material: paired_bootstrap_difference}}`` for the configurations present."""
    out: dict[str, dict] = {}
    scored: dict[tuple[str, str], _ScoredGroups] = {}  # each (CSV, targets) scored once, used by every comparison

    def groups_of(cfg: str, path: Path) -> _ScoredGroups:
        if (cfg, str(path)) not in scored:
            scored[(cfg, str(path))] = _ScoredGroups(results[cfg], dataset, exp.test_split, str(path))
        return scored[(cfg, str(path))]

    for name, base, other in COMPARISONS:
        if base not in results or other not in results:
            continue
        out[name] = {}
        for mat in (*exp.materials, "all"):
            path = eval_dir / f"targets_{mat}.json"
            if not path.is_file() or not json.loads(path.read_text()):
                continue
            d = _paired_difference(groups_of(base, path), groups_of(other, path))
            if d is not None:
                out[name][mat] = d
    return out


def evaluate_configurations(dataset: Path, exp: ExperimentSpec, results: dict[str, str], shaders: dict[int, str],
                            eval_dir: Path) -> dict:
    """``{configuration: {material: eval.json + n_targets + AR_BOP_ci95}}`` (materials and ``all``)."""
    eval_dir.mkdir(parents=True, exist_ok=True)
    targets = material_targets(dataset, exp.test_split, shaders, exp.materials)
    paths = {}
    for mat, items in targets.items():
        paths[mat] = eval_dir / f"targets_{mat}.json"
        paths[mat].write_text(json.dumps(items, indent=1) + "\n")
    tables: dict[str, dict] = {}
    for cfg_name, csv in results.items():
        tables[cfg_name] = {}
        for mat, items in targets.items():
            if not items:
                continue
            slug = Path(csv).stem
            res = run_eval(csv, str(dataset), out_dir=str(eval_dir / slug / mat), split=exp.test_split,
                           targets_path=str(paths[mat]), visib_gt_min=VISIB_GT_MIN, echo=False)
            res["n_targets"] = int(sum(t["inst_count"] for t in items))
            res["AR_BOP_ci95"] = bootstrap_ar_bop(csv, dataset, exp.test_split, str(paths[mat]))
            tables[cfg_name][mat] = res
    return tables


def _pct(v) -> str:
    return f"{100.0 * v:.1f}"


def markdown(exp: ExperimentSpec, tables: dict, nerf: dict, seconds: dict, test_objects: dict[int, str],
             comparisons: dict | None = None) -> str:
    mats = [m for m in (*exp.materials, "all") if any(m in t for t in tables.values())]
    cfgs = [c for c, _, _ in CONFIGURATIONS if c in tables]
    lines = ["# Experiment: mesh vs NeRF vs fine-tuned NeRF on novel glass and metal objects", "",
             "MegaPose = mesh renderer + pretrained networks; Ours = NeRF renderer + pretrained networks; "
             "Ours(f) = NeRF renderer + networks fine-tuned on the glass/metal scenes. Recalls in %.", "",
             "## 6D pose (average recall)", "",
             "| Material | Method | " + " | ".join(_HEAD[k] for k in POSE_KEYS) + " | AR_BOP 95 % CI | Targets |",
             "|" + "---|" * (len(POSE_KEYS) + 4)]
    for m in mats:
        for c in cfgs:
            r = tables[c].get(m)
            if r is None:
                continue
            ci = r.get("AR_BOP_ci95")
            ci_s = f"{_pct(ci[0])}–{_pct(ci[1])}" if ci else "–"
            lines.append(f"| {m} | {c} | " + " | ".join(_pct(r[k]) for k in POSE_KEYS) + f" | {ci_s} | {r['n_targets']} |")
    if comparisons:
        lines += ["", "## Differences (AR_BOP, percentage points, paired bootstrap)", "",
                  "Both configurations scored on the same resampled image-object targets "
                  f"({BOOTSTRAP_SAMPLES} resamples); P(better) is the share of resamples where the first is ahead.", "",
                  "| Comparison | Material | Difference | 95 % CI | P(better) | Target groups |", "|---|---|---|---|---|---|"]
        for name, per in comparisons.items():
            for m in mats:
                d = per.get(m)
                if d is not None:
                    lines.append(f"| {name} | {m} | {100 * d['difference']:+.1f} | {100 * d['ci95'][0]:+.1f} to "
                                 f"{100 * d['ci95'][1]:+.1f} | {d['p_better']:.2f} | {d['groups']} |")
    lines += ["", "## 3D IoU and rotation/translation (recall)", "",
              "| Material | Method | " + " | ".join(_HEAD[k] for k in BOX_RT_KEYS) + " |",
              "|" + "---|" * (len(BOX_RT_KEYS) + 2)]
    for m in mats:
        for c in cfgs:
            r = tables[c].get(m)
            if r is not None:
                lines.append(f"| {m} | {c} | " + " | ".join(_pct(r[k]) for k in BOX_RT_KEYS) + " |")
    lines += ["", "## Per test object (AR_BOP, %)", "", "| Object | Shader | " + " | ".join(cfgs) + " | Targets |",
              "|" + "---|" * (len(cfgs) + 3)]
    for obj_id, shader in sorted(test_objects.items()):
        row = [tables[c].get("all", {}).get("per_object", {}).get(str(obj_id)) for c in cfgs]
        if all(r is None for r in row):
            continue
        n = next(r["n_targets"] for r in row if r is not None)
        lines.append(f"| {obj_id} | {shader} | " + " | ".join(_pct(r["AR_BOP"]) if r else "–" for r in row) + f" | {n} |")
    if nerf.get("psnr"):
        lines += ["", "## NeRFs (test-view PSNR inside the mask, dB)", "",
                  "| Object | PSNR | Training s |", "|---|---|---|"]
        for o, p in sorted(nerf["psnr"].items(), key=lambda kv: int(kv[0])):
            lines.append(f"| {o} | {p:.2f} | {nerf['train_seconds'][o]:.0f} |")
    lines += ["", "## Time per step (s, as measured when the step ran)", "", "| Step | Seconds |", "|---|---|"]
    lines += [f"| {k} | {v:.0f} |" for k, v in seconds.items()]
    lines += ["", "Pictures: `ar_bop.png` (AR_BOP by configuration and material), `overlays.png` "
              "(estimated contours beside ground truth, a few test images per configuration)."]
    return "\n".join(lines) + "\n"


def bar_chart(path: Path, exp: ExperimentSpec, tables: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    mats = [m for m in exp.materials if any(m in t for t in tables.values())]
    cfgs = [c for c, _, _ in CONFIGURATIONS if c in tables]
    fig, ax = plt.subplots(figsize=(1.6 + 1.8 * len(mats), 3.2), dpi=100)
    width = 0.8 / max(1, len(cfgs))
    for i, c in enumerate(cfgs):
        vals = [100 * tables[c][m]["AR_BOP"] if m in tables[c] else 0.0 for m in mats]
        err = [[100 * (tables[c][m]["AR_BOP"] - tables[c][m]["AR_BOP_ci95"][0]) if tables[c].get(m, {}).get("AR_BOP_ci95") else 0 for m in mats],
               [100 * (tables[c][m]["AR_BOP_ci95"][1] - tables[c][m]["AR_BOP"]) if tables[c].get(m, {}).get("AR_BOP_ci95") else 0 for m in mats]]
        ax.bar(np.arange(len(mats)) + (i - (len(cfgs) - 1) / 2) * width, vals, width, yerr=np.maximum(err, 0),
               capsize=3, label=c)
    ax.set_xticks(np.arange(len(mats)), mats)
    ax.set_ylabel("AR_BOP (%)")
    ax.set_ylim(0, 100)
    ax.set_title("AR_BOP on novel test objects (95 % bootstrap CI)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def overlay_sheet(path: Path, viz: dict[str, str | None], n_images: int) -> bool:
    """A grid: one row per configuration, the same first ``n_images`` test images in each."""
    from PIL import Image, ImageDraw

    dirs = {c: Path(v) for c, v in viz.items() if v and Path(v).is_dir()}
    if not dirs or n_images == 0:
        return False
    common = sorted(set.intersection(*[{p.name for p in d.glob("*.png")} for d in dirs.values()]))[:n_images]
    if not common:
        return False
    tiles = {c: [Image.open(d / name).convert("RGB") for name in common] for c, d in dirs.items()}
    tw = max(im.width for row in tiles.values() for im in row)
    th = max(im.height for row in tiles.values() for im in row)
    label_h = 14
    sheet = Image.new("RGB", (tw * len(common), (th + label_h) * len(dirs)), "white")
    draw = ImageDraw.Draw(sheet)
    for r, (c, row) in enumerate(tiles.items()):
        y = r * (th + label_h)
        draw.text((2, y + 1), f"{c}", fill="black")
        for k, im in enumerate(row):
            sheet.paste(im, (k * tw, y + label_h))
            draw.text((k * tw + 60, y + 1), common[k].removesuffix(".png"), fill="grey")
    sheet.save(path)
    return True


def write_report(out: Path, exp: ExperimentSpec, tables: dict, results: dict, viz: dict, nerf: dict,
                 seconds: dict, shaders: dict[int, str], comparisons: dict | None = None) -> dict:
    test_objects = {int(o): shaders[int(o)] for t in tables.values() for r in t.values() for o in r.get("per_object", {})}
    report = {"format": "nerfpose.experiment", "version": 1, "test_split": exp.test_split,
              "configurations": [{"name": c, "renderer": r, "networks": t, "results": results.get(c)} for c, r, t in CONFIGURATIONS],
              "materials": list(exp.materials), "test_objects": {str(k): v for k, v in sorted(test_objects.items())},
              "tables": tables, "comparisons": comparisons or {}, "nerf": nerf, "seconds": {k: round(v, 3) for k, v in seconds.items()}}
    md = markdown(exp, tables, nerf, seconds, test_objects, comparisons)
    (out / "experiment.md").write_text(md)
    tmp = out / "experiment.json.tmp"
    tmp.write_text(json.dumps(report, indent=1) + "\n")
    os.replace(tmp, out / "experiment.json")
    bar_chart(out / "ar_bop.png", exp, tables)
    report["overlays"] = overlay_sheet(out / "overlays.png", viz, exp.overlay_images)
    return report
