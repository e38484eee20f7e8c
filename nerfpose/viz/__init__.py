"""Pictures people look at: camera rigs and contact sheets (rig), BOP overlays (bop), pose comparisons, dataset figures.

May import: geometry, formats and the results it draws (e.g. farm.stats); called by blender_jobs, the cli verbs and
stages saving pictures, so it never imports a module that imports viz (tests/test_layout.py checks for circles).
"""
