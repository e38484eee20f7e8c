"""Render presets: Cycles settings whose quality and cost are measured, not guessed.

``draft``, ``default`` and ``final`` fill every render setting a manifest leaves out. The
figures quoted come from ``benchmarks/render_quality.py`` (glass beaker and steel nut in the
capture room, 128 px, 2-core CPU, bpy 5.0.1; PSNR against a 4096-sample, no-adaptive,
no-denoise reference); rerun it after changing a preset.
"""

from __future__ import annotations

_DEEP_PATHS = {"max": 32, "diffuse": 4, "glossy": 16, "transmission": 24, "transparent": 16, "volume": 0, "caustics": True}
_COMMON = {
    "adaptive_threshold": 0.0, "adaptive_min_samples": 0,
    "denoise": True, "denoiser": "openimagedenoise", "denoise_passes": "rgb_albedo_normal", "denoise_prefilter": "accurate",
    # Clamping cost ~2.5 dB against the reference on glass (it cuts the caustic paths);
    # deep light paths cost little (most paths end early) and keep glass bright.
    "filter_width": 1.5, "clamp_direct": 0.0, "clamp_indirect": 0.0, "tile_size": 2048, "persistent_data": True,
    "path_guiding": False,  # measured: no gain on the glass view at equal time
    "light_tree": False,  # four point lights: the tree only adds overhead (about 15 % measured)
    "light_paths": _DEEP_PATHS,
}

PRESETS: dict[str, dict] = {
    # The cheapest setting above 30 dB on glass.
    "draft": {**_COMMON, "samples": 8},
    # >= 35 dB on glass; adaptive sampling stops the walls early and spends samples on the glass.
    "default": {**_COMMON, "samples": 256, "adaptive_threshold": 0.05, "adaptive_min_samples": 16},
    # >= 38 dB on glass.
    "final": {**_COMMON, "samples": 1024, "adaptive_threshold": 0.03, "adaptive_min_samples": 32},
}

# What Blender 5.0 uses for a new scene (the baseline the acceptance ratios refer to).
BLENDER_DEFAULTS: dict = {
    "samples": 4096, "adaptive_threshold": 0.01, "adaptive_min_samples": 0,
    "denoise": True, "denoiser": "openimagedenoise", "denoise_passes": "rgb_albedo_normal", "denoise_prefilter": "accurate",
    "filter_width": 1.5, "clamp_direct": 0.0, "clamp_indirect": 10.0, "tile_size": 2048, "persistent_data": False, "path_guiding": False, "light_tree": True,
    "light_paths": {"max": 12, "diffuse": 4, "glossy": 4, "transmission": 12, "transparent": 8, "volume": 0, "caustics": True},
}

# A converged reference: many samples, nothing that biases the estimate.
REFERENCE: dict = {
    **BLENDER_DEFAULTS, "samples": 4096, "adaptive_threshold": 0.0, "denoise": False, "clamp_indirect": 0.0,
    "light_paths": _DEEP_PATHS,
}

# BlenderProc's default light paths (glossy 0, transmission 0, max 3): glass renders dark.
BLENDERPROC_LIGHT_PATHS = {"max": 3, "diffuse": 3, "glossy": 0, "transmission": 0, "transparent": 8, "volume": 0, "caustics": False}


def resolve(preset: str, overrides: dict) -> dict:
    """A preset's settings with the manifest's explicit values (``None`` = not given) on top."""
    out = {k: (dict(v) if isinstance(v, dict) else v) for k, v in PRESETS[preset].items()}
    for key, value in overrides.items():
        if value is None:
            continue
        if key == "light_paths":
            out["light_paths"].update({k: v for k, v in value.items() if v is not None})
        else:
            out[key] = value
    return out
