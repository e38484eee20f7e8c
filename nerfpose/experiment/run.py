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
as the farm runs one per job; forks of a server that imported torch once, farm/launch.py): a
crash takes down one step, a killed experiment kills its child, and a pose run killed half-way
continues from its checkpoint (``--resume``; exact).
"""

from __future__ import annotations

import hashlib
import json
import shutil
from pathlib import Path
from typing import Callable

import yaml

from .config import CONFIGURATIONS, ExperimentSpec, StageSpec, parse_experiment
from .steps import ExperimentError, Steps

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
    """``nerfpose <cmd>`` in a child process (a fork of the warm server: farm/launch.py) that dies
    with us, its output in ``log``."""
    from ..farm.launch import run_module

    log.parent.mkdir(parents=True, exist_ok=True)
    log.write_text("$ nerfpose " + " ".join(cmd) + "\n")
    rc = run_module("nerfpose.cli", cmd, log)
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
    cmd = ["pose", "train", "--dataset", str(dataset), "--split", stage.split,
           "--stage", net, "--renderer", stage.renderer, "--out", str(run_dir), "--steps", str(steps),
           "--batch-size", str(p.batch_size), "--seed", str(p.seed), "--device", p.device, "--quiet"]
    if p.threads:
        cmd += ["--threads", str(p.threads)]
    if resume:
        cmd.append("--resume")
    else:
        cmd += ["--backbone", p.backbone, "--crop", str(p.crop[0]), str(p.crop[1]), "--source", stage.source,
                "--lr", str(p.lr)]
        if stage.source == "mixed":
            cmd += ["--synthetic-fraction", str(stage.synthetic_fraction)]
        if init is not None:
            cmd += ["--init", str(init)]
        if net == "refiner" and stage.loss_scale is not None:
            cmd += ["--loss-scale", stage.loss_scale]
        if net == "refiner" and stage.rotation_weight is not None:
            cmd += ["--rotation-weight", str(stage.rotation_weight)]
        if stage.render_input is not None:
            cmd += ["--render-input", stage.render_input]
        if stage.lr_decay_at is not None:
            cmd += ["--lr-decay-steps", *map(str, stage.decay_steps(net)), "--lr-decay", str(stage.lr_decay)]
    _run_child(cmd, out / "logs" / f"{name}.log", name)
    summary = json.loads((run_dir / "summary.json").read_text())
    return {"run": str(run_dir), "checkpoint": str(ckpt), "resumed": resume, "summary": summary}


def config_outputs(out: Path, cfg_name: str) -> tuple[Path, Path]:
    """(results CSV, viz folder) of a configuration: fixed paths inside the experiment folder."""
    slug = config_slug(cfg_name)
    return out / "results" / f"{slug}.csv", out / "viz" / slug


def _estimate(out: Path, dataset: Path, cfg_name: str, renderer: str, coarse: str, refiner: str, exp: ExperimentSpec) -> dict:
    slug = config_slug(cfg_name)
    csv, viz = config_outputs(out, cfg_name)
    shutil.rmtree(viz, ignore_errors=True)
    csv.parent.mkdir(parents=True, exist_ok=True)
    cmd = ["pose", "estimate", "--dataset", str(dataset), "--split", exp.test_split,
           "--renderer", renderer, "--coarse", coarse, "--refiner", refiner, "--iterations", str(exp.pose.iterations),
           "--out", str(csv), "--device", exp.pose.device, "--quiet"]
    if exp.pose.threads:
        cmd += ["--threads", str(exp.pose.threads)]
    if exp.pose.pose_hypotheses != 1:
        cmd += ["--pose-hypotheses", str(exp.pose.pose_hypotheses)]
    if exp.pose.mirror_average:
        cmd += ["--mirror-average"]
    if exp.overlay_images:
        cmd += ["--viz", str(viz)]
    _run_child(cmd, out / "logs" / f"estimate_{slug}.log", f"estimate_{slug}")
    return {"results": str(csv), "viz": str(viz) if exp.overlay_images else None}


class Step:
    """One step: its name, the inputs its key hashes, and how to run it (``fn() -> result dict``)."""

    def __init__(self, name: str, inputs: dict, fn: Callable[[], dict], work: str):
        self.name, self.inputs, self.fn, self.work = name, inputs, fn, work


def experiment_steps(manifest_path: Path, manifest, exp: ExperimentSpec, out: Path, steps: Steps, workers: int,
                     scheduler: str | None, quiet: bool) -> list[Step]:
    """Every step in order, with keys chained from the steps each consumes; paths are fixed
    (``DIR/runs/<step>/checkpoint.pt``), so the list is known before anything runs."""
    from ..farm.build import build
    from ..nerf.train_all import load_nerf_index, train_all

    dataset = out / "dataset"
    shaders = {o.id: o.shader for o in manifest.objects}
    captured = sorted(o.id for o in manifest.objects if o.capture and family(o.shader) in exp.materials)
    result: list[Step] = []

    def do_build() -> dict:
        rc = build(manifest_path, dataset, workers=workers, scheduler=scheduler, progress=False)
        if rc != 0:
            raise ExperimentError(f"step build: some jobs failed; see {dataset / 'logs'} and rerun")
        return {"dataset": str(dataset)}

    build_inputs = {"manifest": _manifest_key(manifest_path)}
    k_build = steps.key("build", build_inputs)
    result.append(Step("build", build_inputs, do_build, "dataset build (captures and scenes)"))

    def do_nerf() -> dict:
        if train_all(dataset, workers=workers, scheduler=scheduler, steps=exp.nerf.steps, object_ids=captured,
                     quiet=quiet) != 0:
            raise ExperimentError(f"step nerf: some NeRFs failed; see {dataset / 'logs'}/nerf__obj_*.log and rerun")
        idx = load_nerf_index(dataset)
        return {"psnr": {str(e["object_id"]): e["test_psnr"] for e in idx["objects"]},
                "train_seconds": {str(e["object_id"]): e["train_seconds"] for e in idx["objects"]}}

    nerf_inputs = {"build": k_build, "steps": exp.nerf.steps, "objects": captured}
    k_nerf = steps.key("nerf", nerf_inputs)
    result.append(Step("nerf", nerf_inputs, do_nerf, f"{len(captured)} NeRFs x {exp.nerf.steps} steps"))

    keys: dict[tuple[str, str], str] = {}
    for stage_name, stage in (("pretrain", exp.pretrain), ("finetune", exp.finetune)):
        for net in NETWORKS:
            name = f"{stage_name}_{net}"
            inputs = {"build": k_build, "stage": stage.key_inputs(net), "pose": {**exp.pose.__dict__, "crop": list(exp.pose.crop)},
                      "net": net}
            if stage.renderer == "nerf":
                inputs["nerf"] = k_nerf
            init = None
            if stage_name == "finetune":
                inputs["init"] = keys[("pretrain", net)]
                init = out / "runs" / f"pretrain_{net}" / "checkpoint.pt"
            key = steps.key(name, inputs)
            keys[(stage_name, net)] = key
            n = stage.coarse_steps if net == "coarse" else stage.refiner_steps
            result.append(Step(name, inputs, lambda name=name, stage=stage, net=net, key=key, init=init:
                               _pose_train(out, dataset, name, stage, net, exp, key, init),
                               f"pose train {net} on {stage.split} ({stage.renderer} renders), {n} steps x batch {exp.pose.batch_size}"))

    for cfg_name, renderer, trained in CONFIGURATIONS:
        slug = config_slug(cfg_name)
        inputs = {"coarse": keys[(trained, "coarse")], "refiner": keys[(trained, "refiner")], "renderer": renderer,
                  "iterations": exp.pose.iterations, "split": exp.test_split, "overlay": exp.overlay_images > 0}
        if exp.pose.pose_hypotheses != 1:  # unset stays out of the key: older experiment folders stay up to date
            inputs["pose_hypotheses"] = exp.pose.pose_hypotheses
        if exp.pose.mirror_average:  # likewise
            inputs["mirror_average"] = True
        if renderer == "nerf":
            inputs["nerf"] = k_nerf
        coarse, refiner = (str(out / "runs" / f"{trained}_{net}" / "checkpoint.pt") for net in NETWORKS)
        result.append(Step(f"estimate_{slug}", inputs,
                           lambda cfg_name=cfg_name, renderer=renderer, coarse=coarse, refiner=refiner:
                           _estimate(out, dataset, cfg_name, renderer, coarse, refiner, exp),
                           f"pose estimate on {exp.test_split}: {cfg_name} ({renderer} renderer, {trained} networks)"))
    return result


def _measured_rate(out: Path, step: Step) -> float | None:
    """Seconds per unit of work this machine measured in an earlier (even partial) run, if any."""
    try:
        if step.name == "nerf":
            idx = json.loads((out / "dataset" / "nerf" / "index.json").read_text())
            rates = [e["train_seconds"] / max(1, e["steps"]) for e in idx["objects"]]
            return sum(rates) / len(rates) if rates else None
        if step.name.startswith(("pretrain_", "finetune_")):
            return float(json.loads((out / "runs" / step.name / "summary.json").read_text())["s_per_step"])
    except (OSError, ValueError, KeyError):
        return None
    return None


def describe_experiment(manifest_path: str | Path, out_dir: str | Path) -> list[dict]:
    """``--dry-run``: every step with its state (done or to run), its work and an estimate of its
    seconds where there is a basis (the farm's estimate for the build; this machine's measured
    rates from an earlier run of the same folder for NeRF and pose training; else none)."""
    from ..farm.build import prepare
    from ..farm.estimate import estimate_job_seconds
    from ..farm.run import is_complete

    manifest_path = Path(manifest_path).resolve()
    manifest, exp = load_experiment(manifest_path)
    out = Path(out_dir).resolve()
    steps = Steps(out, lambda m: None, create=False)
    rows = []
    for st in experiment_steps(manifest_path, manifest, exp, out, steps, 1, None, True):
        done = steps.done(st.name, steps.key(st.name, st.inputs)) is not None
        est, basis = None, "no measured rate yet"
        if done:
            est, basis = 0.0, "done"
        elif st.name == "build":
            prep = prepare(manifest_path)
            todo = [j for j in prep.jobs if not is_complete(out / "dataset", j)]
            est, basis = sum(estimate_job_seconds(j) for j in todo), f"{len(todo)} farm jobs, dataset plan's estimate"
        else:
            rate = _measured_rate(out, st)
            if rate is not None:
                if st.name == "nerf":
                    units = st.inputs["steps"] * len(st.inputs["objects"])
                else:
                    stage = exp.pretrain if st.name.startswith("pretrain") else exp.finetune
                    units = stage.coarse_steps if st.name.endswith("coarse") else stage.refiner_steps
                est, basis = rate * units, f"{rate:.3f} s per step measured here"
        rows.append({"step": st.name, "state": "done" if done else "to run", "work": st.work,
                     "estimate_s": None if est is None else round(est, 1), "basis": basis})
    return rows


def run_experiment(manifest_path: str | Path, out_dir: str | Path, workers: int = 1, scheduler: str | None = None,
                   quiet: bool = False, until: str | None = None) -> dict:
    """Run (or resume) every step; returns experiment.json's content (empty when stopped by ``until``)."""
    from ..farm.lock import BuildLock
    from .report import compare_configurations, evaluate_configurations, write_report

    manifest_path = Path(manifest_path).resolve()
    manifest, exp = load_experiment(manifest_path)
    out = Path(out_dir).resolve()
    out.mkdir(parents=True, exist_ok=True)
    say: Callable[[str], None] = (lambda m: None) if quiet else (lambda m: print(m, flush=True))
    steps = Steps(out, say)
    shaders = {o.id: o.shader for o in manifest.objects}
    with BuildLock(out):
        from ..farm.launch import use_family

        use_family("pose")  # warm forks for the NeRF jobs and pose steps; the build's Blender jobs start fresh
        done: dict[str, dict] = {}
        for st in experiment_steps(manifest_path, manifest, exp, out, steps, workers, scheduler, quiet):
            _, done[st.name] = steps.run(st.name, st.inputs, st.fn)
            if until and (st.name == until or st.name == f"{until}_refiner"
                          or (until == "estimate" and st.name == "estimate_nerf_finetuned")):
                return {}
        # paths from this folder, not from the markers: a moved or copied experiment folder reads its own files
        outputs = {c: config_outputs(out, c) for c, _, _ in CONFIGURATIONS}
        results = {c: str(csv) for c, (csv, _) in outputs.items()}
        viz = {c: str(v) if exp.overlay_images else None for c, (_, v) in outputs.items()}
        # The tables are recomputed from the results CSVs every time (seconds): they are never
        # stale, and a changed evaluation reads the same estimates.
        tables = evaluate_configurations(out / "dataset", exp, results, shaders, out / "eval")
        comparisons = compare_configurations(out / "dataset", exp, results, out / "eval")
        report = write_report(out, exp, tables, results, viz, done["nerf"], steps.seconds, shaders, comparisons)
    say(f"experiment: {out / 'experiment.md'}")
    return report
