"""``nerfpose experiment MANIFEST --out DIR [--workers N] [--scheduler tcp://...] [--until STEP] [--dry-run]``.

Bad input (a manifest error, an experiment section naming a split no scenes section writes,
test objects that are also fine-tuning objects) is one line and exit code 2, before anything is
written; a failed step is one line naming the step and its log, exit code 1; rerunning resumes.
"""

from __future__ import annotations

import argparse
import sys

UNTIL = ("build", "nerf", "pretrain", "finetune", "estimate")


def add_parser(subparsers: "argparse._SubParsersAction") -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "experiment", help="the paper's comparison end to end: mesh vs NeRF vs fine-tuned NeRF on novel glass/metal",
        description="build -> NeRFs -> pretrain (mesh renders) -> fine-tune (NeRF renders) -> estimate on the test "
                    "split in three configurations -> eval -> DIR/experiment.md, experiment.json, ar_bop.png, "
                    "overlays.png. Every step is resumable: kill it and rerun.")
    p.add_argument("manifest", metavar="MANIFEST", help="dataset manifest with an experiment: section (manifests/experiment.yaml)")
    p.add_argument("--out", required=True, metavar="DIR", help="experiment folder (dataset/, runs/, results/, the report)")
    p.add_argument("--workers", type=int, default=1, help="farm workers for the build and the NeRFs")
    p.add_argument("--scheduler", default=None, metavar="tcp://HOST:PORT", help="an existing Dask scheduler for those")
    p.add_argument("--until", choices=UNTIL, default=None, help="stop after this step")
    p.add_argument("--dry-run", action="store_true",
                   help="run nothing: list the steps, which are done, their work and estimated seconds")
    p.add_argument("--quiet", action="store_true", help="print errors only")
    p.set_defaults(func=run)
    return p


def run(args: argparse.Namespace) -> int:
    from ..data.index import DatasetError
    from ..farm.lock import BuildLockedError
    from ..spec.schema import SchemaError
    from .run import run_experiment
    from .steps import ExperimentError

    try:
        if args.dry_run:
            return _dry_run(args)
        run_experiment(args.manifest, args.out, workers=args.workers, scheduler=args.scheduler, quiet=args.quiet,
                       until=args.until)
    except (SchemaError, DatasetError, FileNotFoundError) as exc:
        print(f"nerfpose experiment: error: {' '.join(str(exc).split())}", file=sys.stderr)
        return 2
    except BuildLockedError as exc:
        print(f"nerfpose experiment: error: {exc}", file=sys.stderr)
        return 3
    except ExperimentError as exc:
        print(f"nerfpose experiment: {exc}", file=sys.stderr)
        return 1
    return 0


def _dry_run(args) -> int:
    import datetime

    from .run import describe_experiment

    rows = describe_experiment(args.manifest, args.out)
    width = max(len(r["work"]) for r in rows)
    print(f"{'step':26s} {'state':7s} {'work':{width}s} {'estimate':>9s}  basis")
    known = 0.0
    for r in rows:
        est = "-" if r["estimate_s"] is None else str(datetime.timedelta(seconds=round(r["estimate_s"])))
        known += r["estimate_s"] or 0.0
        print(f"{r['step']:26s} {r['state']:7s} {r['work']:{width}s} {est:>9s}  {r['basis']}")
    unknown = [r["step"] for r in rows if r["estimate_s"] is None]
    print(f"estimated {datetime.timedelta(seconds=round(known))} for the steps with a basis"
          + (f"; not estimated: {', '.join(unknown)} (run once, or part-way, to measure)" if unknown else ""))
    return 0
