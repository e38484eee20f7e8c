"""Scene-job speed: seconds per scene and per image, split into set-up, physics, render,
ground-truth pass and writing, for the default manifest's scene settings.

Runs the first scene groups of ``manifests/default.yaml`` (models, camera.json, then the
``drop_scene`` jobs through the farm runner, no captures) and reads each job's
``logs/<job>.timings.json``. "process" is what the runner sees beyond the scenes themselves
(Python + bpy start, loading the models). Run: ``make bench`` or
``.venv/bin/python benchmarks/scene_speed.py [--scenes N] [--manifest PATH]``.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import time
from pathlib import Path

import numpy as np
import yaml

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from nerfpose.farm.build import write_models  # noqa: E402
from nerfpose.farm.run import run_job  # noqa: E402
from nerfpose.formats.bop import write_camera_json  # noqa: E402
from nerfpose.spec.manifest import load_manifest  # noqa: E402
from nerfpose.farm.plan_scenes import first_section, plan_scene_jobs  # noqa: E402
from nerfpose.spec.resolve import load_object_asset  # noqa: E402

PARTS = ("setup_s", "physics_s", "render_s", "gt_s", "write_s")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--manifest", type=Path, default=REPO / "manifests" / "default.yaml")
    ap.add_argument("--scenes", type=int, default=None, help="scenes to run (default: the manifest's count)")
    ap.add_argument("--out", type=Path, default=REPO / "benchmarks" / "out" / "scene_speed")
    args = ap.parse_args()
    shutil.rmtree(args.out, ignore_errors=True)
    args.out.mkdir(parents=True)
    data = yaml.safe_load(args.manifest.read_text())
    data.pop("output", None)
    if args.scenes:  # the first scenes section (train_pbr)
        (data["scenes"][0] if isinstance(data["scenes"], list) else data["scenes"])["count"] = args.scenes
    mpath = args.out / "bench.yaml"
    # relative paths of the manifest keep resolving against its own folder
    for o in data["objects"]:
        if "file" in o.get("mesh", {}):
            o["mesh"]["file"] = str(args.manifest.parent.resolve() / o["mesh"]["file"])
    mpath.write_text(yaml.safe_dump(data))
    manifest = load_manifest(mpath)
    assets = {o.id: load_object_asset(manifest, o) for o in manifest.objects}
    write_models(manifest, assets, args.out)
    jobs = plan_scene_jobs(manifest, assets)
    write_camera_json(args.out, np.array(jobs[0].spec["camera"]["K"]), *first_section(manifest).resolution)
    scenes, walls = [], []
    for job in jobs:
        t0 = time.perf_counter()
        res = run_job(args.out, job, retries=0)
        walls.append(time.perf_counter() - t0)
        if res.status != "done":
            raise SystemExit(f"benchmark job failed: {res.reason}")
        t = json.loads((args.out / "logs" / (job.job_id.replace("/", "__") + ".timings.json")).read_text())
        scenes += t["scenes"]
    n_scenes, n_images = len(scenes), sum(s["views"] for s in scenes)
    total = {p: sum(s[p] for s in scenes) for p in PARTS}
    process = sum(walls) - sum(s["wall_s"] for s in scenes)
    sc = first_section(manifest)
    spp = jobs[0].spec["render"]["samples"]
    print(f"\nscene jobs, {args.manifest.name}: {n_scenes} scenes, {n_images} images at {sc.resolution[0]}x{sc.resolution[1]}, "
          f"{spp} spp, {sc.objects_per_scene[0]}-{sc.objects_per_scene[1]} objects, {len(jobs)} job(s), device {scenes[0]['device']}")
    print(f"{'part':>10} {'s/scene':>9} {'s/image':>9} {'share':>7}")
    wall = sum(walls)
    for p in PARTS:
        print(f"{p[:-2]:>10} {total[p] / n_scenes:>9.3f} {total[p] / n_images:>9.3f} {total[p] / wall:>7.1%}")
    print(f"{'process':>10} {process / n_scenes:>9.3f} {process / n_images:>9.3f} {process / wall:>7.1%}")
    print(f"{'total':>10} {wall / n_scenes:>9.3f} {wall / n_images:>9.3f} {1:>7.1%}")
    dropped = sum(s["dropped"] for s in scenes)
    print(f"objects kept {sum(s['objects'] for s in scenes)}, dropped {dropped}, simulations {sum(s['sim_runs'] for s in scenes)}")
    (args.out / "scene_speed.json").write_text(json.dumps({"scenes": scenes, "job_wall_s": walls}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
