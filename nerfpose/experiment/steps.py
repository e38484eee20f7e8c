"""Resumable steps: one marker file per step, keyed by a hash of everything the step depends on.

A step's key hashes its own settings and the keys of the steps it consumes, so a changed
setting reruns that step and everything downstream, and nothing else. The marker is written
(atomically) only after the step succeeded: a step killed half-way has no marker and reruns;
steps that can continue their own work (the farm's jobs, a pose run's checkpoint) do so.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path
from typing import Callable

from ..farm.jobs import spec_hash


class ExperimentError(RuntimeError):
    """A step failed; the message names the step and where its log is."""


class Steps:
    def __init__(self, out_dir: Path, say: Callable[[str], None], create: bool = True):
        self.dir = Path(out_dir) / "steps"
        if create:
            self.dir.mkdir(parents=True, exist_ok=True)
        self.say = say
        self.seconds: dict[str, float] = {}  # measured time of each step (from its marker when skipped)

    def key(self, name: str, inputs: dict) -> str:
        return spec_hash({"step": name, "inputs": inputs})

    def marker(self, name: str) -> Path:
        return self.dir / f"{name}.json"

    def done(self, name: str, key: str) -> dict | None:
        try:
            m = json.loads(self.marker(name).read_text())
        except (OSError, ValueError):
            return None
        return m if m.get("key") == key else None

    def run(self, name: str, inputs: dict, fn: Callable[[], dict]) -> tuple[str, dict]:
        """Run ``fn`` unless the marker holds this key; returns (key, the step's result dict)."""
        key = self.key(name, inputs)
        m = self.done(name, key)
        if m is not None:
            self.seconds[name] = m["seconds"]
            self.say(f"[{name}] up to date ({m['seconds']:.0f} s when it ran)")
            return key, m["result"]
        self.marker(name).unlink(missing_ok=True)
        self.say(f"[{name}] running")
        t0 = time.perf_counter()
        result = fn()
        seconds = time.perf_counter() - t0
        self.seconds[name] = seconds
        tmp = self.marker(name).with_suffix(".tmp")
        tmp.write_text(json.dumps({"step": name, "key": key, "seconds": round(seconds, 3), "inputs": inputs,
                                   "result": result}, indent=1) + "\n")
        os.replace(tmp, self.marker(name))
        self.say(f"[{name}] done in {seconds:.0f} s")
        return key, result
