"""``run_experiment``: the paper's comparison as a chain of resumable steps (see __init__).

Layout of ``DIR``::

    dataset/                the built dataset (nerfpose dataset build), NeRFs in dataset/nerf/
    runs/<stage>_<net>/     pose training runs (pretrain_coarse, ..., finetune_refiner)
    results/<config>.csv    BOP19 results of each configuration on the test split
    viz/<config>/           per-image pictures of the estimates (pose estimate --viz)
    eval/<config>/<material>/eval.{json,md}, eval/targets_<material>.json
    steps/<step>.json       one marker per step (steps.py)
    logs/<step>.log         the output of each step's process
    experiment.md, experiment.json, ar_bop.png, overlays.png

Pose training and estimation run through their CLIs in child processes (one process per step,
as the farm runs one per job): a crash takes down one step, a killed experiment kills its
child, and a pose run killed half-way continues from its checkpoint (``--resume``; exact).
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Callable

import yaml

from .config import CONFIGURATIONS, ExperimentSpec, StageSpec, parse_experiment
from .steps import ExperimentError, Steps

REPO_ROOT = Path(__file__).resolve().parents[2]
NETWORKS = ("coarse", "refiner")


def config_slug(name: str) -> str:
    return {"MegaPose": "mesh_pretrained", "Ours": "nerf_pretrained", "Ours(f)": "nerf_finetuned"}[name]


def split_objects(manifest, split: str) -> list[int]:
    """The object ids a scenes section draws from (all of the manifest's when it lists none)."""
    from ..spec.scenes import scene_sections

    for _, sc in scene_sections(manifest.scenes):
        if sc.split == split:
            return sorted(sc.objects) if sc.objects is not None else sorted(o.id for o in manifest.objects)
    return []


def family(shader: str) -> str:
    return shader.split("/", 1)[0]


def load_experiment(manifest_path: Path):
    """The dataset manifest (validated) and its experiment section; every check that needs no
    render happens here, before anything is written."""
    from ..spec.manifest import ManifestError, load_manifest
    from ..spec.scenes import scene_sections

    manifest = load_manifest(manifest_path)
    exp = parse_experiment(getattr(manifest, "experiment", None))
    splits = [sc.split for _, sc in scene_sections(manifest.scenes)]
    for path, split in (("experiment.pretrain.split", exp.pretrain.split), ("experiment.finetune.split", exp.finetune.split),
                        ("experiment.test_split", exp.test_split)):
        if split not in splits:
            raise ManifestError(path, f"no scenes section writes split {split!r} (the manifest's splits: {splits})", manifest_path)
    shaders = {o.id: o.shader for o in manifest.objects}
    test_ids = split_objects(manifest, exp.test_split)
    seen_in_finetune = sorted(set(test_ids) & set(split_objects(manifest, exp.finetune.split)))
    if seen_in_finetune:
        raise ManifestError("experiment.test_split", f"objects {seen_in_finetune} are in both {exp.test_split!r} and "
                            f"{exp.finetune.split!r}: the test objects must be novel", manifest_path)
    odd = sorted(i for i in test_ids if family(shaders[i]) not in exp.materials)
    if odd:
        raise ManifestError("experiment.materials", f"test objects {odd} have shaders of other families "
                            f"({sorted({shaders[i] for i in odd})}); expected one of {list(exp.materials)}", manifest_path)
    return manifest, exp


def _manifest_key(manifest_path: Path) -> str:
    """What the dataset depends on: the manifest without its experiment section."""
    data = yaml.safe_load(manifest_path.read_text())
    data.pop("experiment", None)
    return hashlib.sha256(json.dumps(data, sort_keys=True).encode()).hexdigest()


def _run_child(cmd: list[str], log: Path, step: str) -> None:
    from ..farm.run import _die_with_parent  # the child dies with us: no orphan keeps training

    log.parent.mkdir(parents=True, exist_ok=True)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [str(REPO_ROOT), os.environ.get("PYTHONPATH")]))}
    with open(log, "w") as fh:
        fh.write("$ " + " ".join(cmd) + "\n")
        fh.flush()
        rc = subprocess.run(cmd, stdout=fh, stderr=subprocess.STDOUT, env=env, cwd=REPO_ROOT,
                            preexec_fn=_die_with_parent if sys.platform.startswith("linux") else None).returncode
    if rc != 0:
        tail = "\n".join(log.read_text(errors="replace").splitlines()[-5:])
        raise ExperimentError(f"step {step} failed (exit code {rc}); log {log}:\n{tail}")


def _pose_train(out: Path, dataset: Path, name: str, stage: StageSpec, net: str, exp: ExperimentSpec, key: str,
                init: Path | None) -> dict:
    run_dir = out / "runs" / name
    ckpt, key_file = run_dir / "checkpoint.pt", run_dir / "experiment_key"
    # a run killed half-way continues from its checkpoint, if it was started for these settings
    resume = ckpt.is_file() and key_file.is_file() and key_file.read_text().strip() == key
    if not resume and run_dir.exists():
        shutil.rmtree(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    key_file.write_text(key + "\n")
    p = exp.pose
    steps = stage.coarse_steps if net == "coarse" else stage.refiner_steps
    cmd = [sys.executable, "-m", "nerfpose.cli", "pose", "train", "--dataset", str(dataset), "--split", stage.split,
           "--stage", net, "--renderer", stage.renderer, "--out", str(run_dir), "--steps", str(steps),
           "--batch-size", str(p.batch_size), "--seed", str(p.seed), "--device", p.device, "--quiet"]
    if resume:
        cmd.append("--resume")
    else:
        cmd += ["--backbone", p.backbone, "--crop", str(p.crop[0]), str(p.crop[1])]
        if init is not None:
            cmd += ["--init", str(init)]
    _run_child(cmd, out / "logs" / f"{name}.log", name)
    summary = json.loads((run_dir / "summary.json").read_text())
    return {"run": str(run_dir), "checkpoint": str(ckpt), "resumed": resume, "summary": summary}


def _estimate(out: Path, dataset: Path, cfg_name: str, renderer: str, coarse: str, refiner: str, exp: ExperimentSpec) -> dict:
    slug = config_slug(cfg_name)
    csv, viz = out / "results" / f"{slug}.csv", out / "viz" / slug
    shutil.rmtree(viz, ignore_errors=True)
    csv.parent.mkdir(parents=True, exist_ok=True)
    cmd = [sys.executable, "-m", "nerfpose.cli", "pose", "estimate", "--dataset", str(dataset), "--split", exp.test_split,
           "--renderer", renderer, "--coarse", coarse, "--refiner", refiner, "--iterations", str(exp.pose.iterations),
           "--out", str(csv), "--device", exp.pose.device, "--quiet"]
    if exp.overlay_images:
        cmd += ["--viz", str(viz)]
    _run_child(cmd, out / "logs" / f"estimate_{slug}.log", f"estimate_{slug}")
    return {"results": str(csv), "viz": str(viz) if exp.overlay_images else None}


def run_experiment(manifest_path: str | Path, out_dir: str | Path, workers: int = 1, scheduler: str | None = None,
                   quiet: bool = False, until: str | None = None) -> dict:
    """Run (or resume) every step; returns experiment.json's content (or the results so far with ``until``)."""
    from ..farm.build import build
    from ..farm.lock import BuildLock
    from ..nerf.train_all import load_nerf_index, train_all
    from .report import evaluate_configurations, write_report

    manifest_path = Path(manifest_path).resolve()
    manifest, exp = load_experiment(manifest_path)
    out = Path(out_dir).resolve()
    out.mkdir(parents=True, exist_ok=True)
    dataset = out / "dataset"
    say: Callable[[str], None] = (lambda m: None) if quiet else (lambda m: print(m, flush=True))
    steps = Steps(out, say)
    shaders = {o.id: o.shader for o in manifest.objects}

    def stop(name: str) -> bool:
        return until == name

    with BuildLock(out):
        def do_build() -> dict:
            rc = build(manifest_path, dataset, workers=workers, scheduler=scheduler, progress=False)
            if rc != 0:
                raise ExperimentError(f"step build: {rc} — some jobs failed; see {dataset / 'logs'} and rerun")
            return {"dataset": str(dataset)}

        k_build, _ = steps.run("build", {"manifest": _manifest_key(manifest_path)}, do_build)
        if stop("build"):
            return {}

        captured = sorted(i for i, s in shaders.items() if family(s) in exp.materials)

        def do_nerf() -> dict:
            if train_all(dataset, workers=workers, scheduler=scheduler, steps=exp.nerf.steps, object_ids=captured,
                         quiet=quiet) != 0:
                raise ExperimentError(f"step nerf: some NeRFs failed; see {dataset / 'logs'}/nerf__obj_*.log and rerun")
            idx = load_nerf_index(dataset)
            return {"psnr": {str(e["object_id"]): e["test_psnr"] for e in idx["objects"]},
                    "train_seconds": {str(e["object_id"]): e["train_seconds"] for e in idx["objects"]}}

        k_nerf, nerf = steps.run("nerf", {"build": k_build, "steps": exp.nerf.steps, "objects": captured}, do_nerf)
        if stop("nerf"):
            return {}

        checkpoints: dict[tuple[str, str], str] = {}
        keys: dict[tuple[str, str], str] = {}
        for stage_name, stage in (("pretrain", exp.pretrain), ("finetune", exp.finetune)):
            for net in NETWORKS:
                name = f"{stage_name}_{net}"
                inputs = {"build": k_build, "stage": stage.__dict__, "pose": {**exp.pose.__dict__, "crop": list(exp.pose.crop)},
                          "net": net}
                if stage.renderer == "nerf":
                    inputs["nerf"] = k_nerf
                init = None
                if stage_name == "finetune":
                    inputs["init"] = keys[("pretrain", net)]
                    init = Path(checkpoints[("pretrain", net)])
                key = steps.key(name, inputs)
                _, res = steps.run(name, inputs, lambda: _pose_train(out, dataset, name, stage, net, exp, key, init))
                checkpoints[(stage_name, net)], keys[(stage_name, net)] = res["checkpoint"], key
            if stop(stage_name):
                return {}

        results: dict[str, str] = {}
        viz: dict[str, str | None] = {}
        for cfg_name, renderer, trained in CONFIGURATIONS:
            slug = config_slug(cfg_name)
            inputs = {"coarse": keys[(trained, "coarse")], "refiner": keys[(trained, "refiner")], "renderer": renderer,
                      "iterations": exp.pose.iterations, "split": exp.test_split, "overlay": exp.overlay_images > 0}
            if renderer == "nerf":
                inputs["nerf"] = k_nerf
            _, res = steps.run(f"estimate_{slug}", inputs, lambda: _estimate(
                out, dataset, cfg_name, renderer, checkpoints[(trained, "coarse")], checkpoints[(trained, "refiner")], exp))
            results[cfg_name], viz[cfg_name] = res["results"], res["viz"]
        if stop("estimate"):
            return {}

        # The tables are recomputed from the results CSVs every time (seconds): they are never
        # stale, and a changed evaluation reads the same estimates.
        tables = evaluate_configurations(dataset, exp, results, shaders, out / "eval")
        report = write_report(out, exp, tables, results, viz, nerf, steps.seconds, shaders)
    say(f"experiment: {out / 'experiment.md'}")
    return report
