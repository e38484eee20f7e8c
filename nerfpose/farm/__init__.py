"""Manifest -> jobs -> shards -> index: the capture and scene planners, runner (joblib / Dask), lock, index, build.

May import: spec, geometry, assets, formats and itself; never data, nerf, pose, eval, viz or bpy (Blender runs in blender_jobs/).
"""
