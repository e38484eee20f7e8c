"""Farm benchmark: scheduling overhead per job and build throughput, side by side in one run.

1. Overhead: N no-render jobs (blender_jobs.noop: a process that only writes its marker),
   locally (joblib, 1 and 2 workers; forks of the warm server, and fresh interpreters) and on a
   2-worker Dask LocalCluster on 127.0.0.1 (fresh interpreters: daemonic workers): seconds per job.
2. Throughput of manifests/smoke.yaml (captures and any scenes), from scratch, with the same
   runners: images per minute.
Run: ``make bench`` or ``.venv/bin/python benchmarks/farm.py [--noop-jobs 20]``.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import shutil
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from nerfpose.farm.build import build, prepare  # noqa: E402
from nerfpose.farm.run import run_dask, run_local  # noqa: E402
from nerfpose.farm.jobs import Job, spec_hash  # noqa: E402


def noop_jobs(n: int, tag: str) -> list[Job]:
    jobs = []
    for i in range(n):
        spec = {"job_id": f"noop/{tag}_{i:04d}", "outputs": [f"noop/{tag}_{i:04d}"]}
        jobs.append(Job(spec["job_id"], "noop", tuple(spec["outputs"]), spec, spec_hash(spec), 0))
    return jobs


@contextlib.contextmanager
def fresh_interpreters(on: bool):
    """Jobs started as fresh interpreters instead of forks of the warm server (farm/launch.py)."""
    from nerfpose.farm.launch import FRESH_ENV

    before = os.environ.get(FRESH_ENV)
    if on:
        os.environ[FRESH_ENV] = "1"
    try:
        yield
    finally:
        if before is None:
            os.environ.pop(FRESH_ENV, None)
        else:
            os.environ[FRESH_ENV] = before


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--noop-jobs", type=int, default=20)
    ap.add_argument("--manifest", type=Path, default=REPO / "manifests" / "smoke.yaml")
    ap.add_argument("--out", type=Path, default=REPO / "benchmarks" / "out" / "farm")
    args = ap.parse_args()
    from distributed import LocalCluster

    shutil.rmtree(args.out, ignore_errors=True)
    args.out.mkdir(parents=True)
    rows = []
    with LocalCluster(n_workers=2, threads_per_worker=1, host="127.0.0.1", processes=True, dashboard_address=None, silence_logs=40) as cluster:
        addr = cluster.scheduler_address
        local = lambda n: lambda o, j: run_local(o, j, n, None, 0, lambda r: None)  # noqa: E731
        for label, runner, fresh in (("local, 1 worker", local(1), False), ("local, 1 worker, fresh", local(1), True),
                                     ("local, 2 workers", local(2), False), ("local, 2 workers, fresh", local(2), True),
                                     ("dask, 2 workers", lambda o, j: run_dask(o, j, addr, None, 0, lambda r: None), False)):
            out = (args.out / f"noop_{label.replace(', ', '_').replace(' ', '')}").resolve()
            out.mkdir()
            jobs = noop_jobs(args.noop_jobs, "x")
            t0 = time.perf_counter()
            with fresh_interpreters(fresh):
                res = runner(out, jobs)
            dt = time.perf_counter() - t0
            assert all(r.status == "done" for r in res), [r.reason for r in res if r.status != "done"]
            rows.append(("no-render job overhead", label, dt / len(jobs), "s/job"))
        n_images = sum(j.n_images for j in prepare(args.manifest).jobs)
        for label, kw, fresh in (("local, 1 worker", {"workers": 1}, False), ("local, 1 worker, fresh", {"workers": 1}, True),
                                 ("local, 2 workers", {"workers": 2}, False), ("local, 2 workers, fresh", {"workers": 2}, True),
                                 ("dask, 2 workers", {"scheduler": addr}, False)):
            out = args.out / f"smoke_{label.replace(', ', '_').replace(' ', '')}"
            t0 = time.perf_counter()
            with fresh_interpreters(fresh):
                rc = build(args.manifest, out, progress=False, **kw)
            dt = time.perf_counter() - t0
            assert rc == 0
            rows.append((f"{args.manifest.name} throughput ({n_images} images)", label, 60.0 * n_images / dt, "images/min"))
    print()
    print(f"{'measure':<40} {'runner':<24} {'value':>10}")
    for what, label, value, unit in rows:
        print(f"{what:<40} {label:<24} {value:>10.3f} {unit}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
