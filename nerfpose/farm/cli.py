"""The ``nerfpose dataset`` verbs: build, validate, plan, verify, status, stats."""

from __future__ import annotations

import argparse
import functools
import json
import sys

from ..spec.manifest import ManifestError
from .lock import BuildLockedError


def _user_errors(cmd):
    """Turn the errors a user can fix (bad manifest, missing file, busy output) into one line and an exit code."""

    @functools.wraps(cmd)
    def wrapped(args) -> int:
        from .build import DeviceUnavailableError  # here: build imports trimesh, which every command would pay for

        try:
            return cmd(args)
        except BuildLockedError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 3
        except (ManifestError, DeviceUnavailableError, FileNotFoundError, ValueError) as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2

    return wrapped


def _cmd_build(args) -> int:
    from .build import build

    mode = "quiet" if args.quiet else args.log_format
    return build(args.manifest, args.out, workers=args.workers, scheduler=args.scheduler, progress=mode,
                 timeout_s=args.timeout, retries=args.retries)


def _cmd_validate(args) -> int:
    from ..spec.manifest import load_manifest
    from ..spec.resolve import resolve_objects

    m = load_manifest(args.manifest)
    for w in resolve_objects(m, args.manifest).warnings:
        print(f"warning: {w}", file=sys.stderr)
    print(f"{args.manifest}: ok ({len(m.objects)} objects)")
    return 0


def _cmd_plan(args) -> int:
    from .build import describe_plan, prepare

    prep = prepare(args.manifest)
    for w in prep.warnings:
        print(f"warning: {w}", file=sys.stderr)
    rows = describe_plan(prep)
    if args.json:
        print(json.dumps(rows, indent=1))
        return 0
    print(f"{'job':<30} {'kind':<14} {'images':>7} {'est. time':>10}  spec")
    for r in rows:
        print(f"{r['job_id']:<30} {r['kind']:<14} {r['images']:>7} {_hms(r['estimate_s']):>10}  {r['spec_hash']}")
    total = sum(r["estimate_s"] for r in rows)
    print(f"{len(rows)} jobs, {sum(r['images'] for r in rows)} images, about {_hms(total)} on one 2-core worker "
          f"(from the benchmark's per-view cost)")
    return 0


def _hms(seconds: float) -> str:
    s = int(round(seconds))
    return f"{s // 3600}:{s % 3600 // 60:02d}:{s % 60:02d}"


def _output_folder(value: str) -> str:
    """OUT, or a manifest standing for its output folder (``output``, else build/<name>): users
    who built with ``dataset build MANIFEST`` ask about it the same way."""
    from pathlib import Path

    path = Path(value)
    if path.is_file() and path.suffix.lower() in (".yaml", ".yml"):
        from ..spec.manifest import load_manifest
        from .build import default_output

        return str(default_output(load_manifest(path)).resolve())
    return value


def _cmd_verify(args) -> int:
    from .index import verify

    args.out = _output_folder(args.out)

    problems = verify(args.out)
    for p in problems:
        print(p)
    if problems:
        print(f"{args.out}: {len(problems)} problem(s)", file=sys.stderr)
        return 1
    print(f"{args.out}: every indexed file is present and unchanged")
    return 0


def _cmd_status(args) -> int:
    from .build import status

    args.out = _output_folder(args.out)
    rows, manifest = status(args.out)
    if args.json:
        print(json.dumps({"manifest": manifest, "jobs": rows}, indent=1))
    else:
        for r in rows:
            print(f"{r['state']:<8} {r['job_id']:<30} {r['images']:>6} img  {r['reason']}")
        counts = {s: sum(r["state"] == s for r in rows) for s in ("done", "pending", "failed")}
        print(f"{counts['done']} done, {counts['pending']} pending, {counts['failed']} failed ({manifest})")
    return 1 if any(r["state"] == "failed" for r in rows) else 0


def _cmd_stats(args) -> int:
    from pathlib import Path

    from ..viz.stats import plot_stats
    from .stats import dataset_stats, format_table

    args.out = _output_folder(args.out)
    stats = dataset_stats(args.out)
    summaries = [s.summary(args.min_box_px) for s in stats.values()]
    png = plot_stats(stats, args.png or Path(args.out) / "stats.png", args.min_box_px)
    if args.json:
        print(json.dumps({"splits": summaries, "png": str(png)}, indent=1))
    else:
        print(format_table(summaries))
        print(f"figures: {png}")
    return 0


def add_parser(subparsers: "argparse._SubParsersAction") -> argparse.ArgumentParser:
    """Register ``dataset`` (build / validate / plan / verify / status / stats) on ``subparsers``."""
    p = subparsers.add_parser("dataset", help="build and inspect datasets")
    ds = p.add_subparsers(dest="dataset_command", required=True)
    b = ds.add_parser("build", help="render a dataset from a manifest (resumes: only missing or changed jobs run)")
    b.add_argument("manifest")
    b.add_argument("--out", help="output root (default: the manifest's 'output', else build/<name>)")
    b.add_argument("--workers", type=int, help="local jobs at once; CPU threads are shared (default: execution.workers)")
    b.add_argument("--scheduler", help="Dask distributed scheduler, tcp://host:port (default: execution.scheduler)")
    b.add_argument("--timeout", type=float, help="seconds per job attempt (default: execution.timeout_s)")
    b.add_argument("--retries", type=int, help="extra attempts for a failing job (default: execution.retries)")
    b.add_argument("--log-format", choices=["bar", "json"], default="bar", help="progress bar, or one JSON line per job")
    b.add_argument("--quiet", action="store_true", help="no progress output, only the summary")
    b.set_defaults(func=_user_errors(_cmd_build))
    v = ds.add_parser("validate", help="check a manifest without rendering")
    v.add_argument("manifest")
    v.set_defaults(func=_user_errors(_cmd_validate))
    pl = ds.add_parser("plan", help="list the jobs, image count and estimated time without rendering")
    pl.add_argument("manifest")
    pl.add_argument("--json", action="store_true")
    pl.set_defaults(func=_user_errors(_cmd_plan))
    ve = ds.add_parser("verify", help="re-check every file listed in OUT/dataset.json")
    ve.add_argument("out", help="output folder, or the manifest it was built from")
    ve.set_defaults(func=_user_errors(_cmd_verify))
    st = ds.add_parser("status", help="done, pending and failed jobs of an output folder")
    st.add_argument("out", help="output folder, or the manifest it was built from")
    st.add_argument("--json", action="store_true")
    st.set_defaults(func=_user_errors(_cmd_status))
    sa = ds.add_parser("stats", help="per split: box sizes, visible fractions, exposure, objects per image, pose coverage")
    sa.add_argument("out", help="output folder, or the manifest it was built from")
    sa.add_argument("--png", help="where to draw the figures (default: OUT/stats.png)")
    sa.add_argument("--min-box-px", type=int, default=24, help="box side the '>=min' column counts (default 24)")
    sa.add_argument("--json", action="store_true", help="print the summaries as JSON instead of the table")
    sa.set_defaults(func=_user_errors(_cmd_stats))
    return p
