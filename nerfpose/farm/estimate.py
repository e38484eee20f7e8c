"""Time estimates for ``dataset plan``, from the measured per-view cost of the benchmarks.

Cycles' cost per view grows with pixels x samples; the constants below come from
``make bench`` (benchmarks/capture_speed.py) on a 2-core machine with bpy 5.0.1, glass
beaker, default light paths, OpenImageDenoise on. Update them when the benchmark moves.
"""

from __future__ import annotations

from .jobs import Job

# Fitted from the benchmark: seconds/view = BASE + PER_MEGAPIXEL_SAMPLE x (w x h x spp / 1e6)
SECONDS_PER_VIEW_BASE = 0.08
SECONDS_PER_MEGAPIXEL_SAMPLE = 4.7
SECONDS_PER_JOB = 3.0  # process start, scene set-up, geometry pass, writing
SECONDS_PER_SCENE = 2.0  # drop scenes: physics and the per-object ground-truth renders
# Adaptive sampling stops most pixels early: on the capture view, 256 spp at threshold 0.05
# cost what about 64 plain samples did (benchmarks/render_quality.py).
ADAPTIVE_SAMPLE_FRACTION = 0.25


def estimate_job_seconds(job: Job) -> float:
    """Estimated CPU seconds for one job on a 2-core machine."""
    spec = job.spec
    cam = spec.get("camera", {})
    pixels = cam.get("width", 0) * cam.get("height", 0)
    render = spec.get("render", {})
    spp = render.get("samples", 1)
    if render.get("adaptive_threshold", 0) > 0:
        spp = max(render.get("adaptive_min_samples", 0), ADAPTIVE_SAMPLE_FRACTION * spp)
    per_view = SECONDS_PER_VIEW_BASE + SECONDS_PER_MEGAPIXEL_SAMPLE * pixels * spp / 1e6
    scenes = len(job.outputs) if job.kind == "drop_scene" else 0
    exposure = spec.get("exposure") or {}
    if exposure.get("mode") == "metered":  # the scenes' quick metering render of every view
        metered = pixels * (exposure["resolution_percent"] / 100.0) ** 2 * exposure["samples"]
        per_view += SECONDS_PER_VIEW_BASE + SECONDS_PER_MEGAPIXEL_SAMPLE * metered / 1e6
    return SECONDS_PER_JOB + job.n_images * per_view + scenes * SECONDS_PER_SCENE
