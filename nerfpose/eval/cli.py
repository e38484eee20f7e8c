"""The ``nerfpose eval`` sub-command: ``eval RESULTS.csv --dataset OUT [--out DIR] [--split S]``.

``add_parser(subparsers)`` registers it on an ``argparse`` sub-parsers object; ``run(args)``
executes it and returns the exit code (0, or 2 with a one-line error naming the file and,
for a malformed CSV, the line).
"""

from __future__ import annotations

import argparse
import sys
from typing import Sequence


def add_parser(subparsers: "argparse._SubParsersAction") -> argparse.ArgumentParser:
    """Register ``eval`` on ``subparsers`` (from ``ArgumentParser.add_subparsers()``)."""
    p = subparsers.add_parser(
        "eval",
        help="evaluate BOP-format pose results (AR_BOP, ADD/ADI, 3D IoU, 5deg2cm...)",
        description="Evaluate a BOP results CSV (scene_id,im_id,obj_id,score,R,t,time; t in mm) "
                    "against a BOP dataset folder; writes eval.md and eval.json.",
    )
    p.add_argument("results", metavar="RESULTS.csv", help="BOP results CSV")
    p.add_argument("--dataset", required=True, metavar="OUT",
                   help="dataset root (camera.json, models/, <split>/)")
    p.add_argument("--out", default=None, metavar="DIR",
                   help="folder for eval.md and eval.json (default: next to RESULTS.csv)")
    p.add_argument("--split", default="train_pbr", help="split folder to evaluate (default train_pbr)")
    p.add_argument("--targets", default=None, metavar="FILE",
                   help="optional BOP targets JSON restricting the images/objects evaluated")
    p.add_argument("--visib-gt-min", type=float, default=0.1,
                   help="GT with a smaller visible fraction is not a target (default 0.1)")
    p.add_argument("--add-normalized", action="store_true",
                   help="ADD/ADI thresholds 0.01-0.10 x diameter instead of 1-10 cm")
    p.add_argument("--legacy-nocs-iou", action="store_true",
                   help="3D IoU with the legacy NOCS computation (for comparison only)")
    p.set_defaults(func=run)
    return p


def run(args: argparse.Namespace) -> int:
    """Run the evaluation described by ``args``; returns the exit code."""
    # imported here: building the `nerfpose` parser (every command) should not pay for scipy
    from nerfpose.formats.bop_read import BOPFormatError

    from .report import run_eval
    from .results import ResultsFormatError

    visib = getattr(args, "visib_gt_min", 0.1)
    if not 0.0 <= visib <= 1.0:  # NaN too: every GT would drop out and every estimate count as a false positive
        print(f"nerfpose eval: error: --visib-gt-min {visib}: expected a visible fraction in [0, 1]", file=sys.stderr)
        return 2
    try:
        run_eval(args.results, args.dataset, out_dir=args.out, split=args.split,
                 targets_path=getattr(args, "targets", None),
                 visib_gt_min=visib,
                 add_normalized=getattr(args, "add_normalized", False),
                 legacy_nocs=getattr(args, "legacy_nocs_iou", False))
    except (FileNotFoundError, ResultsFormatError, BOPFormatError) as exc:
        # One line: the messages name the file (and line); tracebacks are for bugs.
        print(f"nerfpose eval: error: {' '.join(str(exc).split())}", file=sys.stderr)
        return 2
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Stand-alone entry (``python -m nerfpose.eval``) until the main CLI wires it in."""
    parser = argparse.ArgumentParser(prog="nerfpose")
    add_parser(parser.add_subparsers(dest="command", required=True))
    return run(parser.parse_args(argv))
