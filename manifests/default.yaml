# The embedded default dataset: procedural glass and metal objects, no downloads.
# `make dataset` builds it into build/default.
version: 1
name: default
seed: 0
output: ../build/default      # relative paths resolve against this file's folder
objects:
  - id: 1
    mesh: {procedural: beaker}
    shader: glass/clear
  - id: 2
    mesh: {procedural: wine_glass}
    shader: glass/tinted
  - id: 3
    mesh: {procedural: hex_nut}
    shader: metal/polished_steel
  - id: 4
    mesh: {procedural: bracket}
    shader: metal/brushed_aluminium
  # A user mesh: {file: path/to/mesh.obj, unit: mm}  (OBJ, PLY, STL, GLB)
capture:
  resolution: [128, 128]      # width, height [px]
  fov_deg: 40                 # horizontal field of view
  spheres:
    radii: [1.5, 2.0, 2.6]    # three concentric spheres, in object diameters
    unit: diameter
    elevations_deg: {min: -30, max: 70, count: 5}
    azimuths: 10              # per elevation row: 5 x 10 = 50 views per sphere, 150 in all
    stagger: true             # per-sphere azimuth offset from the seed
  splits: {val: 0.1, test: 0.1}
  room:
    half_size: 1.6            # multiple of the largest radius
    textures: procedural      # or a folder of images
  lights:
    intensity: 1.0
    height: 0.35
render:
  preset: draft               # draft | default | final (measured: see README), plus overrides
  device: cpu                 # auto | cpu | cuda | optix | hip
scenes:                       # physics-dropped BOP scenes, one section per split; seeds keyed by the split name
  - &train_pbr
    split: train_pbr          # the fine-tuning scenes, BOP layout in train_pbr/
    count: 600                # 2400 images: with 30 (120) the refiner learnt the training images, not the task
    scenes_per_job: 3         # one Blender process per 3 scenes
    objects_per_scene: [2, 4] # distinct objects per scene, drawn per scene from the seed
    size_groups: auto         # objects more than size_ratio apart in diameter never share a scene:
    size_ratio: 3             #   here the 16 mm nut, the bracket with the beaker, the 20 cm glass
    views_per_scene: 4        # one keyframed animation render per scene
    resolution: [128, 128]
    fov_deg: 50
    camera:
      box_px: [40, 90]        # view i frames object i mod n: its diameter spans 40-90 px
      elevation_deg: [25, 70]
      inplane_deg: 10         # random roll about the optical axis, +-
      min_distance_m: 0.01    # nothing nearer to a camera than this
    exposure:                 # per image, from a quick metering render (recorded in nerfpose_scene.json)
      mode: metered
      target_mean: 115        # mean 8-bit value, as the NeRF captures
      max_saturated: 0.015    # at most 1.5 % of pixels with a channel >= 254
    lights:                   # four point lights, one per quadrant
      distance_m: [0.5, 1.0]
      height_m: [0.4, 1.0]
      energy_w: [15, 45]
      saturation: [0.0, 0.25]
    floor:
      size_m: 1.5
      textures: procedural    # or a folder of images
    physics:
      drop_height_m: [0.02, 0.25]
      friction: 0.8
      linear_damping: 0.4
      angular_damping: 0.9
      max_time_s: 8           # stop early once everything rests
      settle_window_s: 0.5    # at rest = every hull vertex moved < settle_mm in the last window
      settle_mm: 0.5
      min_objects: 1          # fewer left after removing misfits: redraw the drop
  - <<: *train_pbr            # held-out test scenes (test/<scene>/): same settings, disjoint seeds
    split: test
    count: 30                 # 120 images: with 6 (24) one glass target moved a glass AR cell by ~17 points
