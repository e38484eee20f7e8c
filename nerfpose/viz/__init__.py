"""Pictures people look at: camera-rig plots and contact sheets (rig), BOP ground-truth overlays (bop).

May import: geometry, formats and itself (plus matplotlib / PIL); nothing imports viz except blender_jobs and tools.
"""
