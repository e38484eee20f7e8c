"""Run jobs: one process per job, a private work folder, rename into place when complete.

A job's process writes into ``<out>/.work/<job>-...`` and ends each of its output folders
with a marker holding its spec hash; only then are the folders renamed to their final
place, so a crash never leaves a half-written shard where the index would list it. A rerun
skips jobs whose markers match. Locally jobs go through joblib; on a cluster the same
``run_job`` function goes to Dask distributed workers.
"""

from __future__ import annotations

import json
import math
import os
import re
import shutil
import signal
import subprocess
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Callable

from .jobs import Job, write_spec
from .launch import JobProcess

MARKER = "_complete.json"
_VIEW_LINE = re.compile(r"\[\w+\] view (\d+)/(\d+)")


@dataclass
class JobResult:
    job_id: str
    status: str  # "done", "skipped", "failed"
    seconds: float
    attempts: int = 0
    reason: str = ""  # for failures: exit code or signal, and the last log lines
    images: int = 0


def check_execution(workers: int | None, timeout_s: float | None, retries: int | None) -> None:
    """ValueError naming the option when a given worker count, timeout or retry count is unusable:
    a negative retry count ran no attempt and failed on an empty list of reasons, a negative
    timeout failed every job, NaN slipped through as a float."""
    if workers is not None and workers < 1:
        raise ValueError(f"--workers {workers}: expected an integer >= 1")
    if timeout_s is not None and not 0 < timeout_s < math.inf:
        raise ValueError(f"--timeout {timeout_s}: expected a finite number of seconds > 0")
    if retries is not None and retries < 0:
        raise ValueError(f"--retries {retries}: expected an integer >= 0")


def marker_matches(folder: Path, spec_hash: str) -> bool:
    """True when ``folder`` holds a completion marker for exactly this spec hash."""
    try:
        return json.loads((folder / MARKER).read_text()).get("spec_hash") == spec_hash
    except (OSError, ValueError):
        return False


def is_complete(out_root: Path, job: Job) -> bool:
    return all(marker_matches(Path(out_root) / o, job.spec_hash) for o in job.outputs)


def job_module(kind: str) -> str:
    """The module a job's process runs: a ``blender_jobs`` module by its name (``nerf_capture``),
    or any module by its dotted path (``nerfpose.nerf.train_job``: NeRF training needs no Blender)."""
    return kind if "." in kind else f"blender_jobs.{kind}"


def job_slug(job_id: str) -> str:
    return job_id.replace("/", "__")


def log_path(out_root: Path, job_id: str) -> Path:
    return Path(out_root) / "logs" / f"{job_slug(job_id)}.log"


def failure_path(out_root: Path, job_id: str) -> Path:
    return Path(out_root) / "logs" / f"{job_slug(job_id)}.failed.json"


def _tail(path: Path, n: int = 12) -> str:
    try:
        lines = path.read_text(errors="replace").splitlines()
    except OSError:
        return ""
    # Blender's per-tile/"Saved:" chatter says little about a crash; keep the rest.
    useful = [ln for ln in lines if "| Saved:" not in ln and not ln.startswith("Fra:")]
    return "\n".join(useful[-n:])


# A fork of the warm server that exits before its first byte of log died in multiprocessing's
# start-up, whose usual cause is the launching program's top-level code run again (launch.py).
DIED_BEFORE_START = ("the job's process died before it started: if a script of yours launched it, "
                     "put its top-level code under `if __name__ == \"__main__\":` (the traceback is on "
                     "the script's stderr), or set NERFPOSE_FRESH_INTERPRETER=1")


def _describe_exit(rc: int | None, timeout_s: float | None) -> str:
    if rc is None:
        return f"timed out after {timeout_s:g} s"
    if rc < 0:
        try:
            return f"killed by signal {signal.Signals(-rc).name}"
        except ValueError:
            return f"killed by signal {-rc}"
    return f"exit code {rc}"


def _attempt(out_root: Path, job: Job, threads: int, gpu_index: int | None, timeout_s: float | None,
             on_views: Callable[[int], None] | None) -> tuple[bool, str]:
    """One run of the job process. Returns (success, failure reason)."""
    work = out_root / ".work" / f"{job_slug(job.job_id)}-{os.getpid()}-{time.time_ns()}"
    work.mkdir(parents=True)
    spec_file = work.with_name(work.name + ".spec.json")
    write_spec(job, spec_file, {"work_dir": str(work), "out_root": str(out_root), "threads": threads, "gpu_index": gpu_index})
    log = log_path(out_root, job.job_id)
    log.parent.mkdir(exist_ok=True)
    log.write_text("")
    start, views_seen, rc = time.monotonic(), 0, None
    try:
        # a fork of the warm server of the job's family (launch.py): nerf for the Python jobs (a
        # dotted kind: NeRF training), blender for the bpy ones
        proc = JobProcess(job_module(job.kind), [str(spec_file)], log, family="nerf" if "." in job.kind else "blender")
        try:
            while True:
                try:
                    rc = proc.wait(timeout=0.5)
                    break
                except subprocess.TimeoutExpired:
                    if timeout_s is not None and time.monotonic() - start > timeout_s:
                        proc.kill()
                        proc.wait()
                        rc = None
                        break
                if on_views:
                    views_seen = _report_views(log, views_seen, on_views)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
        if on_views:
            _report_views(log, views_seen, on_views)
        if rc == 0 and all(marker_matches(work / o, job.spec_hash) for o in job.outputs):
            _move_into_place(out_root, job, work, log)
            return True, ""
        why = _describe_exit(rc, timeout_s)
        if rc == 0:
            why = "exit code 0 but an output folder has no matching completion marker"
        elif proc.warm and rc is not None and rc > 0 and log.stat().st_size == 0:
            why += f"; {DIED_BEFORE_START}"
        return False, f"{why}; last lines of {log}:\n{_tail(log)}"
    finally:
        shutil.rmtree(work, ignore_errors=True)
        spec_file.unlink(missing_ok=True)


def _report_views(log: Path, seen: int, on_views: Callable[[int], None]) -> int:
    try:
        text = log.read_text(errors="replace")
    except OSError:
        return seen
    matches = _VIEW_LINE.findall(text)
    if matches:
        k = int(matches[-1][0])
        if k > seen:
            on_views(k - seen)
            return k
    return seen


def _move_into_place(out_root: Path, job: Job, work: Path, log: Path) -> None:
    for o in job.outputs:
        # Timings vary run to run: they go to the logs, so the shard itself is reproducible.
        if (work / o / "timings.json").is_file():
            os.replace(work / o / "timings.json", log.with_name(f"{log.stem}.timings.json"))
        final = out_root / o
        final.parent.mkdir(parents=True, exist_ok=True)
        if final.exists():
            shutil.rmtree(final)
        os.replace(work / o, final)


def run_job(out_root: Path, job: Job, threads: int = 0, gpu_index: int | None = None, timeout_s: float | None = None,
            retries: int = 1, on_views: Callable[[int], None] | None = None) -> JobResult:
    """Run one job (skipping it when complete), retrying up to ``retries`` times.

    Never raises for a job's own failure: the result says why, and a failure record goes to
    ``logs/<job>.failed.json`` (removed again once the job succeeds).
    """
    out_root = Path(out_root).resolve()
    if is_complete(out_root, job):
        return JobResult(job.job_id, "skipped", 0.0, images=job.n_images)
    t0 = time.perf_counter()
    reasons = []
    for attempt in range(1, retries + 2):
        ok, why = _attempt(out_root, job, threads, gpu_index, timeout_s, on_views)
        if ok:
            failure_path(out_root, job.job_id).unlink(missing_ok=True)
            return JobResult(job.job_id, "done", time.perf_counter() - t0, attempt, images=job.n_images)
        reasons.append(why)
    result = JobResult(job.job_id, "failed", time.perf_counter() - t0, retries + 1, reasons[-1], job.n_images)
    failure_path(out_root, job.job_id).write_text(json.dumps({**asdict(result), "spec_hash": job.spec_hash}, indent=1))
    return result


def threads_per_worker(workers: int, cores: int | None = None) -> int:
    """Blender threads for each of ``workers`` concurrent jobs so that workers x threads <= cores."""
    cores = cores or os.cpu_count() or 1
    return max(1, cores // max(1, workers))


def run_local(out_root: Path, jobs: list[Job], workers: int, timeout_s: float | None, retries: int,
              on_result: Callable[[JobResult], None],
              on_views: Callable[[str, int], None] | None = None, threads: int | None = None) -> list[JobResult]:
    """Jobs through joblib, ``workers`` at a time (threads suffice: each job is a process).

    ``on_views(job_id, n)`` hears about views as a job's log reports them. ``threads`` per job
    defaults to the cores shared out among the workers.
    """
    import queue

    from joblib import Parallel, delayed

    threads = threads or threads_per_worker(workers)
    # Each worker slot owns one GPU index (taken modulo the GPUs Cycles finds): with several
    # GPUs and workers, concurrent jobs render on different cards.
    slots: queue.Queue[int] = queue.Queue()
    for i in range(workers):
        slots.put(i)

    def one(job: Job) -> JobResult:
        views = (lambda n: on_views(job.job_id, n)) if on_views else None
        slot = slots.get()
        try:
            res = run_job(out_root, job, threads, slot, timeout_s, retries, views)
        finally:
            slots.put(slot)
        on_result(res)
        return res

    parallel = Parallel(n_jobs=workers, backend="threading", return_as="generator_unordered")
    return list(parallel(delayed(one)(j) for j in jobs))


def _dask_task(out_root: str, job: Job, timeout_s: float | None, retries: int, threads: int | None = None) -> JobResult:
    """Runs on a Dask worker: the same run_job, with threads shared among the worker's slots."""
    from distributed import get_worker

    return run_job(Path(out_root), job, threads or threads_per_worker(get_worker().state.nthreads), None, timeout_s, retries)


def run_dask(out_root: Path, jobs: list[Job], scheduler: str, timeout_s: float | None, retries: int,
             on_result: Callable[[JobResult], None], threads: int | None = None) -> list[JobResult]:
    """Jobs on an existing Dask distributed cluster (``tcp://host:port``); ``threads`` per job as run_local."""
    from distributed import Client, as_completed

    results = []
    with Client(scheduler, timeout="30s") as client:
        futures = [client.submit(_dask_task, str(out_root), j, timeout_s, retries, threads, pure=False, key=f"nerfpose-{job_slug(j.job_id)}-{time.time_ns()}")
                   for j in jobs]
        by_future = dict(zip(futures, jobs))
        for fut in as_completed(futures):
            try:
                res = fut.result()
            except Exception as exc:  # the worker itself died or could not run the task
                job = by_future[fut]
                res = JobResult(job.job_id, "failed", 0.0, 1, f"dask task error: {type(exc).__name__}: {exc}", job.n_images)
            on_result(res)
            results.append(res)
    return results
