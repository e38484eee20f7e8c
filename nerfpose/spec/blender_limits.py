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
