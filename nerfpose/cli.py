"""The ``nerfpose`` command line: one entry point; each stage registers its verbs from its own cli.py."""

from __future__ import annotations

import argparse
import sys


def make_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="nerfpose", description="Synthetic data and training for 6D pose of glass and metal objects.")
    sub = parser.add_subparsers(dest="command", required=True)
    from .farm import cli as farm_cli

    farm_cli.add_parser(sub)
    from .eval import cli as eval_cli

    eval_cli.add_parser(sub)
    from .nerf import cli as nerf_cli

    nerf_cli.add_parser(sub)
    from .pose import cli as pose_cli

    pose_cli.add_parser(sub)
    from .experiment import cli as experiment_cli

    experiment_cli.add_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = make_parser().parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
