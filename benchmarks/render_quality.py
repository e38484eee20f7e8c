"""Render quality per cost: presets and sample sweeps against a converged reference.

One glass view (beaker) and one metal view (hex nut) of the capture room at 128 px are
rendered at a converged reference (4096 samples, no adaptive sampling, no denoising, deep
light paths; cached under benchmarks/out/render_quality/cache), at Blender's default
settings, with BlenderProc-style light paths, at each preset and over a sweep of sample
counts. Prints seconds (Cycles' own render time for the view) and PSNR/SSIM against the
reference, the three acceptance ratios, and writes a PSNR-vs-seconds plot. Exits non-zero
when a preset misses its target. Run: ``make bench`` or
``.venv/bin/python benchmarks/render_quality.py [--size 128] [--device cpu]``.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import re
import shutil
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import yaml
from PIL import Image

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from nerfpose.farm.build import write_models  # noqa: E402
from nerfpose.farm.run import log_path, run_job  # noqa: E402
from nerfpose.nerf.metrics import psnr, ssim  # noqa: E402
from nerfpose.spec.manifest import LightPathsSpec, load_manifest  # noqa: E402
from nerfpose.farm.plan import plan  # noqa: E402
from nerfpose.spec.render_presets import BLENDER_DEFAULTS, BLENDERPROC_LIGHT_PATHS, PRESETS, REFERENCE  # noqa: E402
from nerfpose.spec.resolve import load_object_asset  # noqa: E402

OBJECTS = {"glass": {"id": 1, "mesh": {"procedural": "beaker"}, "shader": "glass/clear"},
           "metal": {"id": 3, "mesh": {"procedural": "hex_nut"}, "shader": "metal/polished_steel"}}
SWEEP = [2, 4, 8, 16, 32, 64, 128, 256]
ADAPTIVE = [(256, 0.05, 16), (512, 0.05, 16), (1024, 0.02, 32), (2048, 0.02, 32)]


def one_view_manifest(tmp: Path, material: str, size: int, device: str) -> Path:
    data = yaml.safe_load((REPO / "manifests" / "default.yaml").read_text())
    data.pop("output", None)
    data.pop("scenes", None)  # captures only
    data["objects"] = [OBJECTS[material]]
    data["capture"]["resolution"] = [size, size]
    data["capture"]["spheres"] = {"radii": [2.0, 2.5, 3.0], "elevations_deg": [25.0], "azimuths": 1, "stagger": False}
    data["capture"]["splits"] = {"val": 0.0, "test": 0.0}
    data["render"] = {"device": device}
    path = tmp / f"{material}.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def render(manifest_path: Path, settings: dict, out: Path, cache: Path | None) -> tuple[np.ndarray, float]:
    """Render the first view with ``settings``; returns (image in [0, 1], Cycles seconds)."""
    manifest = load_manifest(manifest_path)
    lp = settings["light_paths"]
    r = replace(manifest.render, **{k: v for k, v in settings.items() if k != "light_paths"}, light_paths=LightPathsSpec(**lp))
    object.__setattr__(manifest, "render", r)
    assets = {o.id: load_object_asset(manifest, o) for o in manifest.objects}
    job = plan(manifest, assets)[0]
    # Only the first sphere's view is kept: the rig has one view per sphere.
    spec = {**job.spec, "views": job.spec["views"][:1], "splits": {"train": [0], "val": [], "test": []}}
    from nerfpose.farm.jobs import Job, spec_hash

    job = Job(job.job_id, job.kind, job.outputs, spec, spec_hash(spec), 1)
    key = hashlib.sha256(json.dumps(spec, sort_keys=True).encode()).hexdigest()[:16]
    if cache and (cache / f"{key}.png").is_file():
        meta = json.loads((cache / f"{key}.json").read_text())
        return np.asarray(Image.open(cache / f"{key}.png").convert("RGB")) / 255.0, meta["seconds"]
    shutil.rmtree(out, ignore_errors=True)
    out.mkdir(parents=True)
    write_models(manifest, assets, out)
    res = run_job(out, job, retries=0)
    if res.status != "done":
        raise SystemExit(f"render failed: {res.reason}")
    timings = json.loads(log_path(out, job.job_id).with_name(f"{log_path(out, job.job_id).stem}.timings.json").read_text())
    img_path = out / job.outputs[0] / "images" / "0000.png"
    if cache:
        cache.mkdir(parents=True, exist_ok=True)
        shutil.copy(img_path, cache / f"{key}.png")
        (cache / f"{key}.json").write_text(json.dumps({"seconds": timings["render_s"]}))
    return np.asarray(Image.open(img_path).convert("RGB")) / 255.0, timings["render_s"]


def configs() -> list[tuple[str, dict]]:
    out = [("blender defaults", BLENDER_DEFAULTS),
           ("blenderproc light paths", {**PRESETS["default"], "light_paths": BLENDERPROC_LIGHT_PATHS})]
    out += [(f"preset {name}", PRESETS[name]) for name in ("draft", "default", "final")]
    base = {**PRESETS["draft"], "adaptive_threshold": 0.0}
    out = out[:5] + [(f"{n} spp + denoise", {**base, "samples": n}) for n in SWEEP]
    out += [(f"{n} spp adaptive {t} + denoise", {**base, "samples": n, "adaptive_threshold": t, "adaptive_min_samples": m})
            for n, t, m in ADAPTIVE]
    out += [(f"{n} spp, no denoise", {**base, "samples": n, "denoise": False}) for n in (64, 256)]
    out += [("128 spp + denoise, clamp 10", {**base, "samples": 128, "clamp_indirect": 10.0})]
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=128)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--out", type=Path, default=REPO / "benchmarks" / "out" / "render_quality")
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    cache = args.out / "cache"
    tables, failures = {}, []
    for material in ("glass", "metal"):
        mpath = one_view_manifest(args.out, material, args.size, args.device)
        ref, ref_s = render(mpath, REFERENCE, args.out / "work", cache)
        rows = []
        for name, settings in configs():
            img, secs = render(mpath, settings, args.out / "work", None)
            Image.fromarray((img * 255).round().astype(np.uint8)).save(args.out / f"{material}_{name.replace(' ', '_')}.png")
            rows.append({"config": name, "seconds": secs, "psnr": psnr(img, ref), "ssim": ssim(img, ref)})
            print(f"{material:<6} {name:<26} {secs:8.2f} s {rows[-1]['psnr']:7.2f} dB  SSIM {rows[-1]['ssim']:.4f}", flush=True)
        tables[material] = {"reference_seconds": ref_s, "rows": rows}
    (args.out / f"render_quality_{args.device}.json").write_text(json.dumps(tables, indent=1))
    print(f"\nRender quality at {args.size} px on {args.device} (PSNR/SSIM vs 4096-spp reference; seconds = Cycles render time)")
    for material, t in tables.items():
        print(f"\n{material} (reference: {t['reference_seconds']:.1f} s)")
        print(f"| {'setting':<26} | {'seconds':>8} | {'PSNR dB':>8} | {'SSIM':>6} |")
        print(f"|{'-' * 28}|{'-' * 10}|{'-' * 10}|{'-' * 8}|")
        for r in t["rows"]:
            print(f"| {r['config']:<26} | {r['seconds']:>8.2f} | {r['psnr']:>8.2f} | {r['ssim']:>6.4f} |")
    g = {r["config"]: r for r in tables["glass"]["rows"]}
    base = g["blender defaults"]["seconds"]
    checks = [
        ("default >= 35 dB at <= 1/20 of Blender defaults' time", g["preset default"]["psnr"] >= 35 and g["preset default"]["seconds"] <= base / 20,
         f"{g['preset default']['psnr']:.2f} dB, time ratio 1/{base / g['preset default']['seconds']:.1f}"),
        ("final >= 38 dB at <= 1/4 of Blender defaults' time", g["preset final"]["psnr"] >= 38 and g["preset final"]["seconds"] <= base / 4,
         f"{g['preset final']['psnr']:.2f} dB, time ratio 1/{base / g['preset final']['seconds']:.1f}"),
    ]
    above30 = [r for r in tables["glass"]["rows"] if r["psnr"] > 30 and r["config"] not in ("blender defaults",)]
    cheapest = min(above30, key=lambda r: r["seconds"]) if above30 else None
    draft = g["preset draft"]
    draft_ok = draft["psnr"] > 30 and cheapest is not None and draft["seconds"] <= cheapest["seconds"] * 1.15
    checks.append(("draft is the cheapest setting above 30 dB", draft_ok,
                   f"{draft['psnr']:.2f} dB in {draft['seconds']:.2f} s; cheapest above 30 dB: "
                   f"{cheapest['config'] if cheapest else 'none'} ({cheapest['seconds'] if cheapest else float('nan'):.2f} s); "
                   f"time ratio 1/{base / draft['seconds']:.1f}"))
    print("\nAcceptance (glass view):")
    for what, ok, detail in checks:
        print(f"  [{'ok' if ok else 'FAIL'}] {what}: {detail}")
        if not ok:
            failures.append(what)
    plot(tables, args.out / f"render_quality_{args.device}.png")
    print(f"\nplot: {args.out / f'render_quality_{args.device}.png'}")
    return 1 if failures else 0


def plot(tables: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4.5))
    for ax, (material, t) in zip(axes, tables.items()):
        sweep = [r for r in t["rows"] if re.fullmatch(r"\d+ spp \+ denoise", r["config"])]
        ax.plot([r["seconds"] for r in sweep], [r["psnr"] for r in sweep], "o-", label="samples sweep + denoise")
        for r in t["rows"]:
            if r not in sweep:
                ax.scatter(r["seconds"], r["psnr"], marker="s")
                ax.annotate(r["config"], (r["seconds"], r["psnr"]), fontsize=7, xytext=(3, 3), textcoords="offset points")
        ax.set_xscale("log")
        ax.set_xlabel("seconds per view (Cycles)")
        ax.set_ylabel("PSNR vs reference [dB]")
        ax.set_title(material)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


if __name__ == "__main__":
    sys.exit(main())
