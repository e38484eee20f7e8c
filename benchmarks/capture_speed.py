"""Capture-job speed: seconds per view, views per hour and overhead at 128 px and 256 px.

Overhead ratio = whole job wall time (process start to rename into place, as the runner
sees it) / time Cycles spent rendering the beauty pass. Run: ``make bench`` or
``.venv/bin/python benchmarks/capture_speed.py [--views N] [--sizes 128 256]``.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import time
from pathlib import Path

import yaml

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from nerfpose.farm.run import run_job  # noqa: E402
from nerfpose.farm.build import write_models  # noqa: E402
from nerfpose.spec.manifest import load_manifest  # noqa: E402
from nerfpose.farm.plan import plan  # noqa: E402
from nerfpose.spec.resolve import load_object_asset  # noqa: E402


def bench_manifest(size: int, elevations: int, azimuths: int) -> dict:
    data = yaml.safe_load((REPO / "manifests" / "default.yaml").read_text())
    data.pop("output", None)
    data.pop("scenes", None)  # captures only
    data["objects"] = [data["objects"][0]]  # the glass beaker
    data["capture"]["resolution"] = [size, size]
    data["capture"]["spheres"]["elevations_deg"] = {"min": -30, "max": 70, "count": elevations}
    data["capture"]["spheres"]["azimuths"] = azimuths
    return data


def run_one(size: int, out: Path, elevations: int, azimuths: int) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    mpath = out / "bench.yaml"
    mpath.write_text(yaml.safe_dump(bench_manifest(size, elevations, azimuths)))
    manifest = load_manifest(mpath)
    assets = {o.id: load_object_asset(manifest, o) for o in manifest.objects}
    (job,) = plan(manifest, assets)
    write_models(manifest, assets, out)
    t0 = time.perf_counter()
    res = run_job(out, job)
    wall = time.perf_counter() - t0
    if res.status != "done":
        raise SystemExit(f"benchmark job failed: {res.reason}")
    timings = json.loads((out / "logs" / "capture__obj_000001.timings.json").read_text())
    n = timings["views"]
    return {"size": size, "views": n, "samples": manifest.render.samples, "wall_s": wall,
            "render_s_per_view": timings["render_s"] / n, "wall_s_per_view": wall / n,
            "views_per_hour": 3600.0 * n / wall, "overhead_ratio": wall / timings["render_s"]}


def manifest_preset() -> str:
    return load_manifest(REPO / "manifests" / "default.yaml").render.preset


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[128, 256])
    ap.add_argument("--elevations", type=int, default=2)
    ap.add_argument("--azimuths", type=int, default=4)
    ap.add_argument("--out", type=Path, default=REPO / "benchmarks" / "out" / "capture_speed")
    args = ap.parse_args()
    shutil.rmtree(args.out, ignore_errors=True)
    rows = [run_one(s, args.out / f"{s}px", args.elevations, args.azimuths) for s in args.sizes]
    print(f"\ncapture job, glass beaker, manifests/default.yaml render settings (preset {manifest_preset()}; one job, CPU)")
    print(f"{'size':>6} {'views':>6} {'spp':>4} {'render s/view':>14} {'wall s/view':>12} {'views/hour':>11} {'overhead':>9}")
    for r in rows:
        print(f"{r['size']:>5}px {r['views']:>6} {r['samples']:>4} {r['render_s_per_view']:>14.3f} {r['wall_s_per_view']:>12.3f}"
              f" {r['views_per_hour']:>11.0f} {r['overhead_ratio']:>9.2f}")
    (args.out / "capture_speed.json").write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
