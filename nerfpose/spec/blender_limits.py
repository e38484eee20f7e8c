"""Hard ranges of the Blender 5.0 properties that manifest fields set.

Blender clips a value outside a property's hard range without a word (``samples = 10**9``
renders 16 777 216 samples; a 176° field of view needs a lens under 1 mm and renders at
173.6°). The index would then record settings that did not render, so the manifest refuses
them at validation. Read off bpy 5.0.1's RNA (``bl_rna.properties[name].hard_min/hard_max``).
"""

from __future__ import annotations

MIN_RESOLUTION_PX = 4  # RenderSettings.resolution_x / resolution_y
MAX_SAMPLES = 1 << 24  # CyclesRenderSettings.samples
MAX_ADAPTIVE_MIN_SAMPLES = 4096
MAX_ADAPTIVE_THRESHOLD = 1.0
MIN_FILTER_WIDTH_PX, MAX_FILTER_WIDTH_PX = 0.01, 10.0
MAX_CLAMP = 1e8  # sample_clamp_direct / sample_clamp_indirect
MIN_TILE_SIZE_PX, MAX_TILE_SIZE_PX = 8, 8192
MAX_BOUNCES = 1024  # every *_bounces setting
MAX_RENDER_THREADS = 1024  # RenderSettings.threads
MIN_MASS_KG = 0.001  # RigidBodyObject.mass: a lighter body simulates as 1 g
MAX_SUBSTEPS = 32767  # RigidBodyWorld.substeps_per_frame
MAX_SOLVER_ITERATIONS = 1000  # RigidBodyWorld.solver_iterations
MAX_FPS = 32767  # RenderSettings.fps
MAX_FRAME = 1048574  # Scene.frame_end and PointCache.frame_end
# The jobs set Camera.lens (>= 1 mm) on a 36 mm sensor: fov = 2 atan(18 mm / lens) < 173.6°.
# A pinhole image that wide is all stretch; 170° keeps a margin (tests/test_blender_limits.py checks it).
MAX_FOV_DEG = 170.0
# Not a property's range but Blender's float32 geometry: a camera d metres from the scene places
# its rays to about d x 2^-24, while a pixel there spans about d x fov / width, so the rounding's
# share of a pixel depends on the angle per pixel alone, not on the distance. Measured (a beaker at
# 32 px against a float64 ray cast): 3.1e-4 deg per pixel (1.4 km away) keeps mask IoU 0.985 and
# depth within 0.002 %, 3.1e-5 (14 km) gives IoU 0.955, 3.1e-7 (1400 km) no overlap at all.
MIN_FOV_DEG_PER_PX = 3e-4


def check_fov_per_pixel(fov_deg: float, width_px: int) -> str | None:
    """Why a horizontal field of view ``fov_deg`` (degrees) over ``width_px`` pixels is too narrow
    for Blender's float32 geometry, or None when it is not."""
    if fov_deg / width_px >= MIN_FOV_DEG_PER_PX:
        return None
    return (f"expected at least {MIN_FOV_DEG_PER_PX * width_px:.3g} degrees over {width_px} px "
            f"({MIN_FOV_DEG_PER_PX:g} per pixel: below it Blender's float32 geometry misplaces pixels), got {fov_deg:g}")
