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


# a path given on the command line that cannot be used as asked: a file where an output folder
# goes, a folder where a file goes, no permission. Every verb's own handler has let these through.
PATH_ERRORS = (FileExistsError, NotADirectoryError, IsADirectoryError, PermissionError)


def main(argv: list[str] | None = None) -> int:
    args = make_parser().parse_args(argv)
    try:
        return args.func(args)
    except PATH_ERRORS as exc:
        what = {FileExistsError: "exists and is not a folder", NotADirectoryError: "a file stands where a folder is needed",
                IsADirectoryError: "is a folder, expected a file"}.get(type(exc), exc.strerror)
        print(f"nerfpose {args.command}: error: {exc.filename}: {what}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
