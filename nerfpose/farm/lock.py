"""One build per output folder: an advisory lock that a crashed build cannot leave held.

The lock is an ``fcntl.flock`` on ``<out>/.build.lock``; the kernel releases it when the
holder dies, so a lock file left behind by a killed build is recognised as stale and taken
over, while a live build makes a second one refuse with a message naming it.
"""

from __future__ import annotations

import fcntl
import json
import os
import socket
import time
from pathlib import Path

LOCK_NAME = ".build.lock"


class BuildLockedError(RuntimeError):
    """Another build holds the output folder."""


class BuildLock:
    def __init__(self, out_root: Path):
        self.path = Path(out_root) / LOCK_NAME
        self._fd: int | None = None
        self.took_over: dict | None = None  # the stale holder's record, when we replaced one

    def __enter__(self) -> "BuildLock":
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)  # not inherited by job processes
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = _read(fd)
            os.close(fd)
            who = f"pid {holder.get('pid')} on {holder.get('host')} since {holder.get('started')}" if holder else "another process"
            raise BuildLockedError(f"{self.path.parent}: another build is writing here ({who}); "
                                   "wait for it to finish or use another --out") from None
        previous = _read(fd)
        if previous:
            self.took_over = previous
        os.ftruncate(fd, 0)
        os.pwrite(fd, json.dumps({"pid": os.getpid(), "host": socket.gethostname(),
                                  "started": time.strftime("%Y-%m-%dT%H:%M:%S%z")}).encode(), 0)
        self._fd = fd
        return self

    def __exit__(self, *exc) -> None:
        if self._fd is not None:
            os.ftruncate(self._fd, 0)  # an empty file means "released cleanly"
            fcntl.flock(self._fd, fcntl.LOCK_UN)
            os.close(self._fd)
            self._fd = None


def _read(fd: int) -> dict:
    try:
        data = os.pread(fd, 4096, 0)
        return json.loads(data) if data.strip() else {}
    except (OSError, ValueError):
        return {}
