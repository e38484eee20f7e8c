# The experiment at the paper's scale (issue 13), for GPUs and clusters: the five BOP mesh
# libraries of the paper's fine-tuning set, 6000 fine-tuning images at 640 x 480, crops 320 x 240,
# ResNet-34. Needs the BOP model folders (as manifests/paper.yaml):
#   export YCBV_MODELS=/data/bop/ycbv/models        HOPE_MODELS=/data/bop/hope/models
#   export HB_MODELS=/data/bop/hb/models            RUAPC_MODELS=/data/bop/ruapc/models
#   export TLESS_MODELS=/data/bop/tless/models_cad
# then: nerfpose dataset plan manifests/experiment_paper.yaml
#       nerfpose experiment manifests/experiment_paper.yaml --out build/experiment_paper --scheduler tcp://...
#
# Split of the libraries (ids offset per library and material, so they stay unique):
#   pretrain  (opaque, no NeRF): YCB-V 11xx, HOPE 12xx, HomebrewedDB 13xx, RU-APC 14xx in plastic/ceramic;
#   train_pbr (the paper's 6000 images): YCB-V 1xx, HOPE 2xx, HB 3xx glass, RU-APC 4xx glass, HB 6xx metal;
#   test      (novel objects): T-LESS 5xx in glass, T-LESS 7xx in metal.
# The paper fine-tuned on all five libraries (T-LESS included) and tested on real datasets
# (ClearPose, TRansPose, DIMO); with synthetic test scenes we hold T-LESS out so that the test
# objects are novel, as the paper's were. The id lists in scenes[*].objects are the libraries'
# full model counts (YCB-V 21, HOPE 28, HB 33, RU-APC 14, T-LESS 30).
version: 1
name: experiment_paper
seed: 2023
output: ../build/experiment_paper/dataset
objects:
  - {library: {folder: "${YCBV_MODELS}", unit: mm, id_offset: 100, name: ycbv}, shader: glass/clear}
  - {library: {folder: "${HOPE_MODELS}", unit: mm, id_offset: 200, name: hope}, shader: glass/tinted}
  - {library: {folder: "${HB_MODELS}", unit: mm, id_offset: 300, name: hb}, shader: glass/clear}
  - {library: {folder: "${RUAPC_MODELS}", unit: mm, id_offset: 400, name: ruapc}, shader: glass/frosted}
  - {library: {folder: "${HB_MODELS}", unit: mm, id_offset: 600, name: hb_metal}, shader: metal/brushed_aluminium}
  - {library: {folder: "${TLESS_MODELS}", unit: mm, id_offset: 500, name: tless}, shader: glass/borosilicate}
  - {library: {folder: "${TLESS_MODELS}", unit: mm, id_offset: 700, name: tless_metal}, shader: metal/polished_steel}
  - {library: {folder: "${YCBV_MODELS}", unit: mm, id_offset: 1100, name: ycbv_plastic}, shader: diffuse/matte_plastic, capture: false}
  - {library: {folder: "${HOPE_MODELS}", unit: mm, id_offset: 1200, name: hope_plastic}, shader: diffuse/glossy_plastic, capture: false}
  - {library: {folder: "${HB_MODELS}", unit: mm, id_offset: 1300, name: hb_ceramic}, shader: diffuse/ceramic, capture: false}
  - {library: {folder: "${RUAPC_MODELS}", unit: mm, id_offset: 1400, name: ruapc_plastic}, shader: diffuse/matte_plastic, capture: false}
capture:
  resolution: [400, 400]
  fov_deg: 40
  spheres:
    radii: [1.5, 2.0, 2.6]
    unit: diameter
    elevations_deg: {min: -60, max: 85, count: 10}
    azimuths: 36                    # 360 views per sphere, 1080 per object
    stagger: true
  splits: {val: 0.05, test: 0.05}
render:
  preset: final
  device: auto
scenes:
  - &train_pbr
    split: train_pbr                # 1000 scenes x 6 views = the paper's 6000 images
    objects:
      [101, 102, 103, 104, 105, 106, 107, 108, 109, 110, 111, 112, 113, 114, 115, 116, 117, 118,
       119, 120, 121, 201, 202, 203, 204, 205, 206, 207, 208, 209, 210, 211, 212, 213, 214, 215,
       216, 217, 218, 219, 220, 221, 222, 223, 224, 225, 226, 227, 228, 301, 302, 303, 304, 305,
       306, 307, 308, 309, 310, 311, 312, 313, 314, 315, 316, 317, 318, 319, 320, 321, 322, 323,
       324, 325, 326, 327, 328, 329, 330, 331, 332, 333, 401, 402, 403, 404, 405, 406, 407, 408,
       409, 410, 411, 412, 413, 414, 601, 602, 603, 604, 605, 606, 607, 608, 609, 610, 611, 612,
       613, 614, 615, 616, 617, 618, 619, 620, 621, 622, 623, 624, 625, 626, 627, 628, 629, 630,
       631, 632, 633]
    count: 1000
    scenes_per_job: 25
    objects_per_scene: [5, 12]
    size_groups: auto
    size_ratio: 3
    views_per_scene: 6
    resolution: [640, 480]
    fov_deg: 55
    samples: 64
    camera:
      box_px: [80, 240]
      elevation_deg: [20, 75]
      inplane_deg: 15
      min_distance_m: 0.05
    exposure: {mode: metered, target_mean: 115, max_saturated: 0.015}
    floor: {size_m: 4.0, textures: procedural}
    physics: {drop_height_m: [0.05, 0.6], max_time_s: 10, min_objects: 3}
  - <<: *train_pbr
    split: pretrain                 # opaque objects: MegaPose's generic set in miniature
    objects:
      [1101, 1102, 1103, 1104, 1105, 1106, 1107, 1108, 1109, 1110, 1111, 1112, 1113, 1114, 1115,
       1116, 1117, 1118, 1119, 1120, 1121, 1201, 1202, 1203, 1204, 1205, 1206, 1207, 1208, 1209,
       1210, 1211, 1212, 1213, 1214, 1215, 1216, 1217, 1218, 1219, 1220, 1221, 1222, 1223, 1224,
       1225, 1226, 1227, 1228, 1301, 1302, 1303, 1304, 1305, 1306, 1307, 1308, 1309, 1310, 1311,
       1312, 1313, 1314, 1315, 1316, 1317, 1318, 1319, 1320, 1321, 1322, 1323, 1324, 1325, 1326,
       1327, 1328, 1329, 1330, 1331, 1332, 1333, 1401, 1402, 1403, 1404, 1405, 1406, 1407, 1408,
       1409, 1410, 1411, 1412, 1413, 1414]
  - <<: *train_pbr
    split: test                     # novel objects
    objects:
      [501, 502, 503, 504, 505, 506, 507, 508, 509, 510, 511, 512, 513, 514, 515, 516, 517, 518,
       519, 520, 521, 522, 523, 524, 525, 526, 527, 528, 529, 530, 701, 702, 703, 704, 705, 706,
       707, 708, 709, 710, 711, 712, 713, 714, 715, 716, 717, 718, 719, 720, 721, 722, 723, 724,
       725, 726, 727, 728, 729, 730]
    count: 100
    scenes_per_job: 10
execution:
  workers: 1
  timeout_s: 86400
  retries: 2
experiment:
  # rendered normals beside the rendered RGB, as MegaPose's networks see a render (fine-tuning keeps
  # them: it starts from these networks); at CPU scale they helped the refiner (pose README)
  pretrain: {split: pretrain, renderer: mesh, coarse_steps: 50000, refiner_steps: 50000, render_input: rgb+normals}
  finetune: {split: train_pbr, renderer: nerf, coarse_steps: 20000, refiner_steps: 20000}
  test_split: test
  nerf: {steps: 20000}
  pose: {backbone: resnet34, crop: [320, 240], batch_size: 32, seed: 0, iterations: 3, device: auto}
  materials: [glass, metal]
  overlay_images: 8
