"""What a planner hands the runner: a job (id, Blender module, owned outputs, spec) and its hash.

Shared by the capture and scene planners, the runner, the index and the Blender jobs; it
imports nothing of the farm, so every planner can build on it without importing another.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path

# Procedural texture kinds the room walls and the scene floors draw from (blender_jobs/_room.py).
PROCEDURAL_TEXTURES = ("checker", "bricks", "voronoi", "noise", "wave", "magic")


@dataclass(frozen=True)
class Job:
    job_id: str  # stable: "capture/obj_000001"
    kind: str  # the blender_jobs module that runs it
    outputs: tuple[str, ...]  # folders it owns, relative to the output root
    spec: dict
    spec_hash: str
    n_images: int


def spec_hash(spec: dict) -> str:
    """sha256 of the canonical JSON of a spec (sorted keys, no whitespace)."""
    return hashlib.sha256(json.dumps(spec, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


def model_relpath(object_id: int) -> str:
    return f"models/obj_{object_id:06d}.ply"


def write_spec(job: Job, path: Path, run: dict) -> None:
    """The file a job process reads: the hashed spec plus run-time settings (not hashed)."""
    path.write_text(json.dumps({"spec": job.spec, "spec_hash": job.spec_hash, "run": run}, indent=1))
