# The paper's experiment in miniature (issue 13): `make experiment` / `nerfpose experiment
# manifests/experiment.yaml --out build/experiment`. Procedural meshes only, no downloads.
#
# Three scene splits, seeds keyed by the split name (so disjoint):
#   pretrain  - opaque (diffuse) objects; pretraining with mesh renders stands in for MegaPose's
#               generic training set;
#   train_pbr - glass and metal objects: the fine-tuning set (the paper's 6000 images, here 96);
#   test      - other glass and metal objects, none of them in train_pbr (novel objects).
# NeRF captures for every glass/metal object (fine-tuning renders the train_pbr ones, testing
# the novel ones); the diffuse objects need none (capture: false).
# The pretraining shapes are the fine-tuning shapes in plastic and ceramic: no test shape is
# seen in any training split (the M12 nut is a larger relative of the M8 one).
version: 1
name: experiment
seed: 0
output: ../build/experiment/dataset
objects:
  # fine-tuning set (train_pbr)
  - {id: 1, mesh: {procedural: beaker}, shader: glass/clear}
  - {id: 2, mesh: {procedural: bottle}, shader: glass/tinted}
  - {id: 3, mesh: {procedural: bowl}, shader: glass/frosted}
  - {id: 4, mesh: {procedural: hex_nut}, shader: metal/polished_steel}
  - {id: 5, mesh: {procedural: rod}, shader: metal/copper}
  # novel test objects (test)
  - {id: 11, mesh: {procedural: wine_glass}, shader: glass/clear}
  - {id: 12, mesh: {procedural: jar}, shader: glass/tinted}
  - {id: 13, mesh: {procedural: test_tube}, shader: glass/borosilicate}
  - {id: 14, mesh: {procedural: bracket}, shader: metal/brushed_aluminium}
  - {id: 15, mesh: {procedural: hex_nut, params: {width_across_flats: 0.019, thickness: 0.01, hole_diameter: 0.012}},
     shader: metal/chrome, name: hex_nut_m12}
  # opaque pretraining objects (pretrain)
  - {id: 21, mesh: {procedural: beaker}, shader: diffuse/matte_plastic, name: beaker_plastic, capture: false}
  - {id: 22, mesh: {procedural: bottle}, shader: diffuse/glossy_plastic, name: bottle_plastic, capture: false}
  - {id: 23, mesh: {procedural: bowl}, shader: diffuse/ceramic, name: bowl_ceramic, capture: false}
  - {id: 24, mesh: {procedural: hex_nut}, shader: diffuse/matte_plastic, name: hex_nut_plastic, capture: false}
  - {id: 25, mesh: {procedural: rod}, shader: diffuse/glossy_plastic, name: rod_plastic, capture: false}
capture:
  resolution: [96, 96]
  fov_deg: 40
  spheres:
    radii: [1.5, 2.0, 2.6]
    unit: diameter
    elevations_deg: {min: -30, max: 70, count: 4}
    azimuths: 8               # 4 x 8 = 32 views per sphere, 96 per object
    stagger: true
  splits: {val: 0.1, test: 0.1}
render:
  preset: draft
  device: cpu
scenes:
  - &pretrain
    split: pretrain
    objects: [21, 22, 23, 24, 25]
    count: 24                 # 96 images
    scenes_per_job: 4
    objects_per_scene: [2, 3]
    size_groups: auto         # the 16 mm nut never shares a camera with a 20 cm bottle
    size_ratio: 3
    views_per_scene: 4
    resolution: [128, 128]
    fov_deg: 50
    camera:
      box_px: [40, 90]        # each view frames one object at 40-90 px
      elevation_deg: [25, 70]
      inplane_deg: 10
      min_distance_m: 0.01
    exposure: {mode: metered, target_mean: 115, max_saturated: 0.015}
  - <<: *pretrain
    split: train_pbr
    objects: [1, 2, 3, 4, 5]
  - <<: *pretrain
    split: test
    objects: [11, 12, 13, 14, 15]
    count: 12                 # 48 test images: ~50 targets, enough for a bootstrap interval
    scenes_per_job: 3
experiment:
  # pretraining sees the pretrain scenes and, for most samples, on-the-fly synthetic crops of the
  # same opaque objects (mesh renders over the dataset's images; DESIGN §7): a few dozen scene
  # instances alone do not generalise (nerfpose/pose/README.md)
  pretrain: {split: pretrain, renderer: mesh, coarse_steps: 800, refiner_steps: 1200, source: mixed, synthetic_fraction: 0.8}
  finetune: {split: train_pbr, renderer: nerf, coarse_steps: 150, refiner_steps: 300}
  test_split: test
  nerf: {steps: 1500}
  # the narrow ResNet-18 (half widths) and one torch thread for a 2-core CPU (the paper's
  # resnet34 at 320 x 240: experiment_paper.yaml)
  pose: {backbone: narrow, crop: [64, 48], batch_size: 16, lr: 3.0e-4, seed: 0, iterations: 3, threads: 1}
  materials: [glass, metal]
  overlay_images: 4
