"""A job module for tests/test_launch.py: ``main(argv)`` as the launcher runs it."""

from __future__ import annotations

import json
import os
import sys
import time


def main(argv: list[str]) -> int:
    mode = argv[0]
    if mode == "echo":  # what a job sees of its process, then the exit code asked for
        print(json.dumps({"argv": argv, "cwd": os.getcwd(), "probe_env": os.environ.get("NERFPOSE_PROBE"),
                          "pid": os.getpid(), "stderr": bool(print("to stderr", file=sys.stderr))}), flush=True)
        return int(argv[1])
    if mode == "sleep":  # a job that runs until it is killed
        print(f"sleeping in {os.getpid()}", flush=True)
        time.sleep(600)
        return 0
    if mode == "raise":
        raise ValueError("the probe failed on purpose")
    return 3


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
