"""Paired comparison of two `benchmarks/pose.py --per-draw` reports on the same draws.

    python benchmarks/pose_compare.py BASE.json OTHER.json [--renderer mesh|nerf] [--iteration -1]

Both reports must hold the same draws (same dataset, split, --seed and --draws): each draw's
final error in OTHER minus BASE, averaged per instance (the draws of one instance are not
independent, the instances are), then the mean over a family's instances with a 95 % bootstrap
interval (instances resampled). An interval that excludes 0 is a difference the draws can tell;
the medians of `pose.py` can move either way inside it.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np


def _draws(path: str, renderer: str) -> tuple[list[dict], dict[int, str]]:
    data = json.loads(Path(path).read_text())
    r = data.get("renderers", {}).get(renderer)
    if not r or "refiner_alone_draws" not in r:
        raise SystemExit(f"pose_compare.py: {path}: no {renderer} refiner_alone_draws (run pose.py with --per-draw)")
    return r["refiner_alone_draws"], {int(k): v for k, v in data["families"].items()}


def paired_differences(base: list[dict], other: list[dict], families: dict[int, str], iteration: int = -1,
                       resamples: int = 2000, seed: int = 0) -> dict[str, dict]:
    """Per family: rotation (deg) and translation (cm) error of ``other`` minus ``base`` after
    ``iteration``, as ``{"instances", "rot_deg": [mean, lo, hi], "trans_cm": [mean, lo, hi]}``."""
    keys = [(r["scene_id"], r["im_id"], r["obj_id"]) for r in base]
    if keys != [(r["scene_id"], r["im_id"], r["obj_id"]) for r in other]:
        raise ValueError("the two reports hold different draws (same dataset, split, --seed and --draws needed)")
    by_inst: dict[tuple, list[int]] = {}
    for i, k in enumerate(keys):
        by_inst.setdefault(k, []).append(i)
    rng = np.random.default_rng(seed)
    out = {}
    for fam in sorted(set(families.values())):
        insts = [v for k, v in by_inst.items() if families.get(k[2]) == fam]
        if not insts:
            continue
        row = {"instances": len(insts)}
        for j, name in ((0, "rot_deg"), (1, "trans_cm")):
            d = np.array([np.mean([other[i]["errors"][iteration][j] - base[i]["errors"][iteration][j] for i in v])
                          for v in insts])
            boot = d[rng.integers(0, len(d), (resamples, len(d)))].mean(axis=1)
            lo, hi = np.percentile(boot, [2.5, 97.5])
            row[name] = [round(float(d.mean()), 4), round(float(lo), 4), round(float(hi), 4)]
        out[fam] = row
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("base")
    ap.add_argument("other")
    ap.add_argument("--renderer", default="mesh")
    ap.add_argument("--iteration", type=int, default=-1, help="which iteration's errors (default the last)")
    args = ap.parse_args(argv)
    base, families = _draws(args.base, args.renderer)
    other, _ = _draws(args.other, args.renderer)
    try:
        res = paired_differences(base, other, families, args.iteration)
    except ValueError as exc:
        print(f"pose_compare.py: {exc}", file=sys.stderr)
        return 2
    print(f"{args.other} minus {args.base} ({args.renderer}), mean per-instance difference [95 % interval]:")
    for fam, row in res.items():
        r, t = row["rot_deg"], row["trans_cm"]
        print(f"  {fam} ({row['instances']} instances): rotation {r[0]:+.2f} deg [{r[1]:+.2f}, {r[2]:+.2f}], "
              f"translation {t[0]:+.3f} cm [{t[1]:+.3f}, {t[2]:+.3f}]")
    return 0


if __name__ == "__main__":
    sys.exit(main())
