"""Manifest -> jobs -> shards -> index: the capture and scene planners, runner (joblib / Dask), lock, index, build.

May import: spec, geometry, assets, formats and itself; never data, nerf, pose, eval or bpy (Blender runs in
blender_jobs/), nor viz except in cli.py (the dataset verbs may draw figures).
"""
