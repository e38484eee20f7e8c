"""The planner: a validated manifest becomes jobs with stable ids, derived seeds and spec hashes.

It composes the capture planner (:mod:`.plan_capture`) and the scene planner
(:mod:`.plan_scenes`); neither imports the other, both build on :mod:`.jobs`.
"""

from __future__ import annotations

from ..assets import ObjectAsset
from ..spec.manifest import Manifest
from ..spec.resolve import load_object_asset
from .jobs import Job
from .plan_capture import plan_capture
from .plan_scenes import plan_scene_jobs


def plan(manifest: Manifest, assets: dict[int, ObjectAsset] | None = None) -> list[Job]:
    """Every job of a manifest: the captures in manifest order, then the scene groups."""
    assets = assets or {obj.id: load_object_asset(manifest, obj) for obj in manifest.objects}
    jobs = [plan_capture(manifest, obj, assets[obj.id]) for obj in manifest.objects if obj.capture]
    if manifest.scenes is not None:
        jobs += plan_scene_jobs(manifest, assets)
    return jobs
