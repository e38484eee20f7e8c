"""Farm benchmark: scheduling overhead per job and build throughput, side by side in one run.

1. Overhead: N no-render jobs (blender_jobs.noop: a process that only writes its marker),
   locally (joblib, 1 worker) and on a 2-worker Dask LocalCluster on 127.0.0.1: seconds per job.
2. Throughput of manifests/smoke.yaml (captures and any scenes), from scratch, with 1 and 2
   local workers and with the 2-worker Dask cluster: images per minute.
Run: ``make bench`` or ``.venv/bin/python benchmarks/farm.py [--noop-jobs 20]``.
"""

from __future__ import annotations

import argparse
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
        for label, runner in (("local, 1 worker", lambda o, j: run_local(o, j, 1, None, 0, lambda r: None)),
                              ("local, 2 workers", lambda o, j: run_local(o, j, 2, None, 0, lambda r: None)),
                              ("dask, 2 workers", lambda o, j: run_dask(o, j, addr, None, 0, lambda r: None))):
            out = (args.out / f"noop_{label.replace(', ', '_').replace(' ', '')}").resolve()
            out.mkdir()
            jobs = noop_jobs(args.noop_jobs, "x")
            t0 = time.perf_counter()
            res = runner(out, jobs)
            dt = time.perf_counter() - t0
            assert all(r.status == "done" for r in res), [r.reason for r in res if r.status != "done"]
            rows.append(("no-render job overhead", label, dt / len(jobs), "s/job"))
        n_images = sum(j.n_images for j in prepare(args.manifest).jobs)
        for label, kw in (("local, 1 worker", {"workers": 1}), ("local, 2 workers", {"workers": 2}),
                          ("dask, 2 workers", {"scheduler": addr})):
            out = args.out / f"smoke_{label.replace(', ', '_').replace(' ', '')}"
            t0 = time.perf_counter()
            rc = build(args.manifest, out, progress=False, **kw)
            dt = time.perf_counter() - t0
            assert rc == 0
            rows.append((f"{args.manifest.name} throughput ({n_images} images)", label, 60.0 * n_images / dt, "images/min"))
    print()
    print(f"{'measure':<40} {'runner':<18} {'value':>10}")
    for what, label, value, unit in rows:
        print(f"{what:<40} {label:<18} {value:>10.3f} {unit}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
