"""What a manifest says and how it resolves: schema, manifest, scenes section, render presets, shaders, seeds, objects.

May import: geometry, assets, formats (pure helpers) and itself; never farm, data, nerf, pose, eval, viz or bpy.
"""
