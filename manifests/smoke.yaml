# Tiny variant of default.yaml for tests: builds in well under a minute on 2 cores.
version: 1
name: smoke
seed: 0
output: ../build/smoke        # relative paths resolve against this file's folder
objects:
  - id: 1
    mesh: {procedural: beaker}
    shader: glass/clear
  - id: 2
    mesh: {procedural: hex_nut}
    shader: metal/polished_steel
capture:
  resolution: [32, 32]
  fov_deg: 40
  spheres:
    radii: [1.5, 2.0, 2.6]     # multiples of the object diameter
    unit: diameter
    elevations_deg: [-30, 15, 60]
    azimuths: 4
  splits: {val: 0.17, test: 0.17}
render:
  preset: draft
  samples: 4
  denoise: true
  device: cpu
scenes:                        # physics-dropped BOP scenes, tiny: one section per split
  - &train_pbr
    split: train_pbr
    count: 2
    scenes_per_job: 2
    objects_per_scene: [2, 2]
    views_per_scene: 3
    resolution: [48, 48]
    fov_deg: 50
    camera: {radius_m: [0.22, 0.35], elevation_deg: [30, 70], min_distance_m: 0.08}
  - <<: *train_pbr             # held-out test scenes: other seeds, each object framed by size
    split: test
    count: 1
    scenes_per_job: 1
    objects_per_scene: [1, 1]
    views_per_scene: 2
    size_groups: auto
    camera: {box_px: [20, 36], elevation_deg: [30, 70], min_distance_m: 0.01}
