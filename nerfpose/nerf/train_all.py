"""``nerfpose nerf train-all``: every captured object's NeRF as a farm job, and the NeRF index.

Each object is one job of the farm runner (nerfpose/farm/run.py): its own process
(:mod:`nerfpose.nerf.train_job`), a private work folder renamed into ``OUT/nerf/obj_<id:06d>/``
when complete, a marker with the job's spec hash, retries, joblib locally or an existing Dask
cluster. The spec holds the training config and the SHA-256 of the capture files the dataset
index lists, so a rerun skips objects whose NeRF is up to date and retrains exactly those
whose capture or settings changed (or whose folder was removed).

The result is ``OUT/nerf/index.json`` beside ``dataset.json`` (a file of its own: a dataset
rebuild rewrites ``dataset.json``, and ``dataset verify`` keeps checking only what that lists):
per object the checkpoint with its size and SHA-256, the spec hash, steps, training seconds
and the PSNR on the capture's test views.
"""

from __future__ import annotations

import json
import os
import shutil
import sys
from pathlib import Path

from .. import __version__
from ..data.index import DatasetError, DatasetIndex
from ..farm.hashing import sha256_file
from ..farm.jobs import Job, spec_hash
from ..farm.lock import BuildLock
from ..farm.run import JobResult, check_execution, is_complete, job_slug, run_dask, run_local
from .capture_id import CAPTURE_ID_FILES
from .config import default_config
from .train_job import RESULT

JOB_KIND = "nerfpose.nerf.train_job"
NERF_INDEX = "nerf/index.json"


def run_folder(object_id: int) -> str:
    """The run folder of an object's NeRF, relative to the dataset root (``nerf train``'s default)."""
    return f"nerf/obj_{object_id:06d}"


def captured_objects(index: DatasetIndex) -> list[int]:
    return sorted(i for i, o in index.objects.items() if o.get("capture"))


def plan_nerf_jobs(index: DatasetIndex, object_ids: list[int] | None = None, steps: int | None = None,
                   mode: str = "object", seed: int = 0) -> list[Job]:
    """One training job per captured object (all of them by default)."""
    have = captured_objects(index)
    ids = have if object_ids is None else [int(i) for i in object_ids]
    for i in ids:
        if i not in have:
            raise DatasetError(f"--objects: object {i} has no capture in {index.index_path} "
                               f"(captured objects: {have})")
    jobs = []
    for obj in ids:
        cfg = default_config(mode)
        cfg.train.seed = seed
        if steps is not None:
            cfg.train.steps = int(steps)
        capture = index.capture_folder(obj)
        fingerprint = {}
        for name in CAPTURE_ID_FILES:
            entry = index.files.get(f"{capture}/{name}")
            if entry is None:
                raise DatasetError(f"{index.index_path}: capture of object {obj} lists no {capture}/{name}")
            fingerprint[name] = entry.sha256
        job_id = f"nerf/obj_{obj:06d}"
        spec = {"kind": JOB_KIND, "job_id": job_id, "outputs": [run_folder(obj)], "nerfpose_version": __version__,
                "object_id": obj, "capture": capture, "capture_sha256": fingerprint, "config": cfg.to_dict()}
        jobs.append(Job(job_id, JOB_KIND, (run_folder(obj),), spec, spec_hash(spec), 1))
    return jobs


def write_nerf_index(root: Path, jobs: list[Job]) -> dict:
    """``OUT/nerf/index.json`` for the jobs whose markers match (complete NeRFs only)."""
    entries, missing = [], []
    for job in jobs:
        folder = root / job.outputs[0]
        if not is_complete(root, job):
            missing.append(job.job_id)
            continue
        result = json.loads((folder / RESULT).read_text())
        ckpt = folder / "checkpoint.pt"
        entries.append({"object_id": job.spec["object_id"], "job_id": job.job_id, "spec_hash": job.spec_hash,
                        "capture": job.spec["capture"], "capture_sha256": job.spec["capture_sha256"],
                        "checkpoint": {"path": ckpt.relative_to(root).as_posix(), "size": ckpt.stat().st_size,
                                       "sha256": sha256_file(ckpt)},
                        "steps": result["steps"], "train_seconds": result["train_seconds"],
                        "test_psnr": result["test_psnr"], "test_views": result["test_views"], "device": result["device"]})
    index = {"format": "nerfpose.nerf_index", "version": 1, "objects": entries, "incomplete_jobs": missing}
    path = root / NERF_INDEX
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(index, indent=1) + "\n")
    os.replace(tmp, path)
    return index


def load_nerf_index(root: str | Path) -> dict:
    path = Path(root) / NERF_INDEX
    try:
        return json.loads(path.read_text())
    except OSError:
        raise DatasetError(f"{path}: no NeRF index (train them first: nerfpose nerf train-all --dataset {root})") from None


def train_all(dataset: str | Path, workers: int = 1, scheduler: str | None = None, steps: int | None = None,
              object_ids: list[int] | None = None, mode: str = "object", seed: int = 0, timeout_s: float | None = None,
              retries: int = 1, quiet: bool = False, threads: int | None = None) -> int:
    """Train what is missing, write the NeRF index. Returns 0, or 1 when a job failed.

    ``threads``: torch threads per job (default: the cores shared out among the workers). One
    thread per job is much faster when other work holds cores: a job with two threads beside two
    busy processes measured 5x slower than with one (nerfpose/pose/EXPERIMENTS.md, session 33).
    """
    check_execution(workers, timeout_s, retries)
    index = DatasetIndex.load(dataset)
    root = index.root
    # the index covers every captured object at these settings; --objects only limits what trains
    jobs = plan_nerf_jobs(index, None, steps, mode, seed)
    wanted = {j.job_id for j in plan_nerf_jobs(index, object_ids, steps, mode, seed)}
    say = (lambda *a: None) if quiet else (lambda msg: print(msg, flush=True))

    def on_result(res: JobResult) -> None:
        say(f"{res.job_id}: {res.status}" + (f" in {res.seconds:.1f} s" if res.status == "done" else "")
            + (f" ({res.reason.splitlines()[0]})" if res.reason else ""))

    with BuildLock(root):
        for stale in (root / ".work").glob("nerf__obj_*"):  # what a killed run left: work folders, spec files
            if stale.is_dir():
                shutil.rmtree(stale, ignore_errors=True)
            else:
                stale.unlink(missing_ok=True)
        todo = [j for j in jobs if j.job_id in wanted and not is_complete(root, j)]
        say(f"{len(wanted)} NeRFs: {len(wanted) - len(todo)} up to date, {len(todo)} to train"
            + (f" on {scheduler}" if scheduler else f" with {workers} worker(s)"))
        if scheduler:
            results = run_dask(root, todo, scheduler, timeout_s, retries, on_result=on_result, threads=threads)
        else:
            results = run_local(root, todo, workers, timeout_s, retries, on_result=on_result, threads=threads)
        nerf_index = write_nerf_index(root, jobs)
    failed = [r for r in results if r.status == "failed"]
    for e in nerf_index["objects"]:
        say(f"object {e['object_id']}: {e['steps']} steps, {e['train_seconds']:.1f} s, test PSNR {e['test_psnr']:.2f} dB "
            f"({e['test_views']} views) -> {e['checkpoint']['path']}")
    for r in failed:
        print(f"FAILED {r.job_id} after {r.attempts} attempts: {r.reason}", file=sys.stderr)
    say(f"NeRF index {root / NERF_INDEX}: {len(nerf_index['objects'])} of {len(jobs)} complete; logs in "
        f"{root / 'logs'}/{job_slug('nerf/obj_*')}.log")
    return 1 if failed else 0
