"""``nerfpose dataset build|plan|status``: manifest -> plan -> jobs -> shards -> index."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tempfile
import threading
from dataclasses import dataclass
from pathlib import Path

from ..assets import write_bop_models
from ..assets.meshio import EVAL_CELL_FRACTION, write_bop_models_eval
from .estimate import estimate_job_seconds
from .run import JobResult, check_execution, failure_path, is_complete, run_dask, run_local
from .index import write_index
from .lock import BuildLock
from ..spec.manifest import Manifest, load_manifest
from .jobs import Job
from .plan import plan
from ..spec.resolve import resolve_objects

PLAN_RECORD = "build.json"


def default_output(manifest: Manifest) -> Path:
    """``output`` of the manifest (relative to the manifest's folder), else ``build/<name>``."""
    return manifest.resolve(manifest.output) if manifest.output else Path("build") / manifest.name


@dataclass
class Prepared:
    manifest_path: Path
    manifest: Manifest
    assets: dict
    jobs: list[Job]
    warnings: list[str]  # from resolving the objects (e.g. an implausible size); the index adds its own


def prepare(manifest_path: str | Path) -> Prepared:
    """Validate the manifest, then load and check its meshes (raises ManifestError, writes nothing), and plan."""
    manifest_path = Path(manifest_path)
    manifest = load_manifest(manifest_path)
    resolved = resolve_objects(manifest, manifest_path)
    jobs = plan(manifest, resolved.assets)
    warnings = list(resolved.warnings)
    if not jobs:  # valid (models/ alone), but rarely what was meant
        warnings.append("nothing to render: no object is captured (all 'capture: false') and there is no scenes section; "
                        "the build writes models/ only")
    return Prepared(manifest_path, manifest, resolved.assets, jobs, warnings)


def write_models(manifest: Manifest, assets: dict, out_root: Path) -> None:
    """Write every object's BOP model (mm) and models_info.json, and the resampled evaluation
    models (``models_eval/``, see ``assets.meshio.resample_for_eval``), each file replaced atomically."""
    for folder, writer in (("models", write_bop_models), ("models_eval", write_bop_models_eval)):
        models = out_root / folder
        models.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory(dir=out_root) as tmp:
            writer(assets, tmp)
            for f in sorted(Path(tmp).iterdir()):
                os.replace(f, models / f.name)


def write_plan_record(out_root: Path, prep: Prepared) -> None:
    """``build.json``: what this output folder is meant to hold, read by ``dataset status``."""
    record = {"manifest": str(prep.manifest_path.resolve()),
              "jobs": [{"job_id": j.job_id, "kind": j.kind, "outputs": list(j.outputs), "spec_hash": j.spec_hash,
                        "images": j.n_images} for j in prep.jobs]}
    tmp = out_root / (PLAN_RECORD + ".tmp")
    tmp.write_text(json.dumps(record, indent=1) + "\n")
    os.replace(tmp, out_root / PLAN_RECORD)


class Progress:
    """Progress over images: a tqdm bar with ETA, JSON lines for batch systems, or nothing."""

    def __init__(self, mode: str, total_images: int, n_jobs: int):
        self.mode, self.total, self.n_jobs = mode, total_images, n_jobs
        self.done_jobs = 0
        self._lock = threading.Lock()
        self._bar = None
        if mode == "bar":
            from tqdm import tqdm

            self._bar = tqdm(total=total_images, unit="img", desc="build", file=sys.stderr)

    def views(self, n: int) -> None:
        with self._lock:
            if self._bar:
                self._bar.update(n)

    def job(self, res: JobResult, counted_views: int = 0) -> None:
        with self._lock:
            self.done_jobs += 1
            if self._bar:
                self._bar.update(max(0, res.images - counted_views))
                self._bar.set_postfix_str(f"{res.job_id} {res.status}")
            elif self.mode == "json":
                print(json.dumps({"event": "job", "job_id": res.job_id, "status": res.status, "seconds": round(res.seconds, 3),
                                  "attempts": res.attempts, "images": res.images, "jobs_done": self.done_jobs,
                                  "jobs_total": self.n_jobs, "reason": res.reason or None}), flush=True)

    def close(self) -> None:
        if self._bar:
            self._bar.close()


def build(manifest_path: str | Path, out: str | Path | None = None, workers: int | None = None,
          scheduler: str | None = None, progress: bool | str = True, timeout_s: float | None = None,
          retries: int | None = None) -> int:
    """Validate, plan, render what is missing, index. Returns the exit code (0 ok, 1 failures).

    Raises ManifestError before writing anything, and BuildLockedError when another build
    holds the output folder.
    """
    check_execution(workers, timeout_s, retries)
    prep = prepare(manifest_path)
    m = prep.manifest
    note = check_device(m)  # raises before anything is written
    if note and progress not in (False, "json"):
        print(note, file=sys.stderr)
    ex = m.execution
    workers = workers or ex.workers
    scheduler = scheduler or ex.scheduler
    timeout_s = timeout_s or ex.timeout_s
    retries = ex.retries if retries is None else retries
    mode = progress if isinstance(progress, str) else ("bar" if progress else "quiet")
    if mode != "json":  # before rendering, so a wrong unit can be stopped early; json mode has them in the build event
        for w in prep.warnings:
            print(f"warning: {w}", file=sys.stderr)
    out_root = Path(out) if out else default_output(m)
    where = "--out" if out else "output"
    if out_root.exists() and not out_root.is_dir():
        raise ValueError(f"{where} {out_root}: exists and is not a folder")
    try:
        out_root.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ValueError(f"{where} {out_root}: cannot create the folder ({exc.strerror})") from None
    out_root = out_root.resolve()
    with BuildLock(out_root) as lock:
        if lock.took_over and mode != "json":
            print(f"note: took over a stale lock left by pid {lock.took_over.get('pid')} on {lock.took_over.get('host')}", file=sys.stderr)
        shutil.rmtree(out_root / ".work", ignore_errors=True)  # partial output of killed builds
        write_plan_record(out_root, prep)
        write_models(m, prep.assets, out_root)
        write_extra_root_files(prep, out_root)
        todo = [j for j in prep.jobs if not is_complete(out_root, j)]
        skipped = [JobResult(j.job_id, "skipped", 0.0, images=j.n_images) for j in prep.jobs if j not in todo]
        bar = Progress(mode, sum(j.n_images for j in todo), len(todo))
        if scheduler:
            results = run_dask(out_root, todo, scheduler, timeout_s, retries, on_result=bar.job)
        else:
            results = _run_local_with_views(out_root, todo, workers, timeout_s, retries, bar)
        bar.close()
        write_bop_dataset_files(prep, out_root)
        index = write_index(out_root, prep.manifest_path, m, prep.jobs, prep.warnings)
        shutil.rmtree(out_root / ".work", ignore_errors=True)
    results = skipped + results
    failed = [r for r in results if r.status == "failed"]
    done = sum(r.status == "done" for r in results)
    summary = f"built {out_root}: {done} jobs rendered, {len(skipped)} up to date, {len(failed)} failed"
    if mode == "json":
        print(json.dumps({"event": "build", "out": str(out_root), "rendered": done, "up_to_date": len(skipped),
                          "failed": [{"job_id": r.job_id, "reason": r.reason} for r in failed],
                          "warnings": index["warnings"]}), flush=True)
    else:
        for w in index["warnings"][len(prep.warnings):]:  # the index's own (objects in no scene)
            print(f"warning: {w}", file=sys.stderr)
        print(summary)
        for r in failed:
            print(f"FAILED {r.job_id} after {r.attempts} attempts: {r.reason}")
    return 1 if failed else 0


class DeviceUnavailableError(RuntimeError):
    """The manifest asks for a GPU backend this machine does not have."""


def check_device(manifest: Manifest) -> str | None:
    """Before any job: an explicit GPU backend must exist; ``auto`` says what it will use.

    Probing needs bpy, so it runs in a short child process like the jobs themselves.
    """
    device = manifest.render.device
    if device == "cpu":
        return None
    from .launch import REPO_ROOT, child_env

    proc = subprocess.run([sys.executable, "-m", "blender_jobs.probe_device"], capture_output=True, text=True, env=child_env(),
                          cwd=REPO_ROOT)
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("{")]
    backends = json.loads(lines[-1])["backends"] if proc.returncode == 0 and lines else {}
    if device == "auto":
        for name in ("OPTIX", "CUDA", "HIP", "ONEAPI", "METAL"):
            if name in backends:
                return f"render.device auto: rendering on {name} ({', '.join(backends[name])})"
        return "render.device auto: no GPU found by Cycles, rendering on the CPU"
    if device.upper() not in backends:
        have = ", ".join(f"{k}: {', '.join(v)}" for k, v in backends.items()) or "none"
        raise DeviceUnavailableError(f"render.device: {device!r} requested but Cycles finds no {device.upper()} device "
                                     f"on this machine (GPU devices found: {have}); use 'auto' or 'cpu'")
    return f"render.device {device}: {', '.join(backends[device.upper()])}"


def write_extra_root_files(prep: Prepared, out_root: Path) -> None:
    """Root files other stages need before their jobs run (hook for the scenes' camera.json)."""
    if prep.manifest.scenes is not None:
        from ..formats.bop import write_camera_json
        from ..geometry import intrinsics_from_fov
        from .plan_scenes import first_section

        sc = first_section(prep.manifest)  # every section has the same camera (spec.scenes.validate_scenes)

        write_camera_json(out_root, intrinsics_from_fov(*sc.resolution, sc.fov_deg), *sc.resolution)


def write_bop_dataset_files(prep: Prepared, out_root: Path) -> None:
    """After the jobs: what the BOP toolkit's scripts would derive from the finished scenes
    (``scene_gt_coco.json`` per scene, test targets per test split) and ``dataset_info.md``."""
    from importlib import metadata

    from .. import __version__
    from ..formats import bop_dataset
    from ..formats.bop import DEPTH_SCALE
    from ..spec.resolve import object_name

    m = prep.manifest
    scenes = sorted(o for j in prep.jobs if j.kind == "drop_scene" and is_complete(out_root, j) for o in j.outputs)
    obj_ids = [o.id for o in m.objects]
    bop_dataset.write_scene_files(out_root, scenes, obj_ids, m.name, __version__)
    try:
        blender = metadata.version("bpy")
    except metadata.PackageNotFoundError:
        blender = None
    captures = sorted(j.outputs[0] for j in prep.jobs if j.kind == "nerf_capture" and is_complete(out_root, j))
    text = bop_dataset.dataset_info_markdown(
        m.name, {"nerfpose": __version__, "blender": blender}, [(o.id, object_name(o)) for o in m.objects],
        bop_dataset.split_summary(out_root, scenes), captures, EVAL_CELL_FRACTION, DEPTH_SCALE)
    bop_dataset.write_if_changed(out_root / "dataset_info.md", text)


def _run_local_with_views(out_root, jobs, workers, timeout_s, retries, bar: Progress) -> list[JobResult]:
    # Views counted per job, so the bar moves during a job and does not double count at its end.
    seen: dict[str, int] = {}

    def on_views(job_id: str, n: int) -> None:
        seen[job_id] = seen.get(job_id, 0) + n
        bar.views(n)

    def on_result(res: JobResult) -> None:
        bar.job(res, seen.get(res.job_id, 0))

    return run_local(out_root, jobs, workers, timeout_s, retries, on_result, on_views if bar.mode == "bar" else None)


def status(out_root: str | Path) -> tuple[list[dict], str]:
    """Per-job state of an output folder (done, pending, failed) from its plan record."""
    out_root = Path(out_root)
    try:
        record = json.loads((out_root / PLAN_RECORD).read_text())
    except OSError:
        raise FileNotFoundError(f"{out_root / PLAN_RECORD}: no build was started in this folder") from None
    rows = []
    for j in record["jobs"]:
        job = Job(j["job_id"], j["kind"], tuple(j["outputs"]), {}, j["spec_hash"], j["images"])
        state, reason = "pending", ""
        if is_complete(out_root, job):
            state = "done"
        else:
            fp = failure_path(out_root, job.job_id)
            if fp.is_file():
                fail = json.loads(fp.read_text())
                if fail.get("spec_hash") == job.spec_hash:
                    state, reason = "failed", fail.get("reason", "").splitlines()[0]
        rows.append({"job_id": job.job_id, "state": state, "images": job.n_images, "reason": reason})
    return rows, record["manifest"]


def describe_plan(prep: Prepared) -> list[dict]:
    """Rows for ``dataset plan``: each job with its image count and estimated seconds."""
    return [{"job_id": j.job_id, "kind": j.kind, "images": j.n_images, "spec_hash": j.spec_hash[:12],
             "estimate_s": estimate_job_seconds(j)} for j in prep.jobs]
