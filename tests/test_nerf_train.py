"""NeRF acceptance on real captures: short CPU trainings, novel-view silhouettes, checkpoints,
empty-space skipping, the room mode and the CLI.

All trainings run on one CPU thread: the suite shares two cores with Blender jobs, and with
two threads a busy machine stalls every parallel region (measured 2-10x slower).
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from PIL import Image

from conftest import build, iou, load_model_m, raycast, smoke_data, write_manifest
from nerfpose.data import DatasetIndex, load_views
from nerfpose.formats.images import read_depth_exr
from nerfpose.geometry import intrinsics_from_fov, invert_pose, look_at, sphere_point
from nerfpose.nerf import NerfRenderer, NerfTrainer, default_config, load_model
from nerfpose.nerf.metrics import psnr
from nerfpose.nerf.renderer import camera_rays

PSNR_GAIN_DB = 6.0          # trained minus untrained test PSNR, inside the mask
IOU_MIN = 0.85
SKIP_PSNR_MIN_DB = 35.0     # occupancy + early termination render vs uniform sampling
SKIP_SAMPLE_RATIO = 4.0     # uniform samples / evaluated samples, at least


@pytest.fixture(scope="module", autouse=True)
def one_thread():
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


def small_config(mode: str = "object"):
    """The object preset with a smaller table and coarser steps, sized for 32-64 px tests."""
    cfg = default_config(mode)
    cfg.field.grid.levels = 8
    cfg.field.grid.features_per_level = 2
    cfg.field.grid.log2_table_size = 15
    cfg.render.steps_per_diagonal = 128
    cfg.train.eval_every = 0
    return cfg


def views(root, obj):
    index = DatasetIndex.load(root)
    return load_views(index, obj, "train", load_depth=False), load_views(index, obj, "test", load_depth=True)


def test_training_raises_test_psnr(beaker64_trained):
    _, before, after = beaker64_trained
    assert after >= before + PSNR_GAIN_DB, (before, after)
    assert after >= 15.0


def test_checkpoint_reload_renders_the_same(beaker64_trained, tmp_path):
    trainer = beaker64_trained[0]
    path = trainer.save(tmp_path / "ckpt.pt")
    model = load_model(path, device="cpu")
    t = trainer.test_views
    K = intrinsics_from_fov(48, 40, 33.0)
    for T_cam_obj in (invert_pose(t.T_obj_cam[0]), invert_pose(look_at(np.array([0.05, -0.12, 0.08]), np.zeros(3)))):
        a = NerfRenderer(trainer.model, samples_per_pixel=4)(K, T_cam_obj, 48, 40)
        b = NerfRenderer(model, samples_per_pixel=4)(K, T_cam_obj, 48, 40)
        for k in ("rgb", "alpha", "depth"):
            assert np.abs(a[k] - b[k]).max() <= 1e-6, k
        assert a["alpha"].max() > 0.5


def test_resume_continues_exactly(smoke_build, tmp_path):
    """8 steps, save, 8 more == 8 steps, save, reload into a fresh trainer, 8 more."""
    train, test = views(smoke_build, 2)
    cfg = small_config()
    a = NerfTrainer(cfg, train, test, device="cpu")
    a.train(steps=8, progress=False, out_dir=tmp_path)
    a.train(steps=16, progress=False)
    b = NerfTrainer(cfg, train, test, device="cpu")
    b.load(tmp_path / "checkpoint.pt")
    assert b.step == 8
    b.train(steps=16, progress=False)
    K, T = test.K, invert_pose(test.T_obj_cam[1])
    ra, rb = NerfRenderer(a.model)(K, T, 32, 32), NerfRenderer(b.model)(K, T, 32, 32)
    for k in ("rgb", "alpha", "depth"):
        assert np.abs(ra[k] - rb[k]).max() <= 1e-6, k


def test_occupancy_grid_skips_empty_space(beaker64_trained):
    """Samples evaluated per pixel with the occupancy grid and early termination, against a
    uniform sampler (every step through the crop box); the renders agree to SKIP_PSNR_MIN_DB.
    The reference render evaluates every step too, except in space the masks carved away
    (empty by definition: the field is never trained there)."""
    trainer = beaker64_trained[0]
    model, t = trainer.model, trainer.test_views
    fast, reference = NerfRenderer(model), NerfRenderer(model, use_occupancy=False, early_stop=False)
    evaluated = reference_count = uniform_count = 0
    for v in range(len(t)):
        T_cam_obj = invert_pose(t.T_obj_cam[v])
        a, b = fast(t.K, T_cam_obj, t.width, t.height), reference(t.K, T_cam_obj, t.width, t.height)
        evaluated += fast.last_stats["samples"]
        reference_count += reference.last_stats["samples"]
        o, d, _ = camera_rays(t.K, t.T_obj_cam[v], t.width, t.height)
        uniform_count += int(model.uniform_samples_per_ray(torch.tensor(o, dtype=torch.float32), torch.tensor(d, dtype=torch.float32)).sum())
        p, pa = psnr(a["rgb"], b["rgb"]), psnr(a["alpha"], b["alpha"])
        assert p >= SKIP_PSNR_MIN_DB and pa >= SKIP_PSNR_MIN_DB, (v, p, pa)
    px = len(t) * t.width * t.height
    print(f"\nsamples per pixel: {evaluated / px:.1f} with occupancy grid + early termination, "
          f"{reference_count / px:.1f} every step outside carved space, {uniform_count / px:.1f} uniform "
          f"({uniform_count / evaluated:.1f}x fewer)")
    assert uniform_count >= SKIP_SAMPLE_RATIO * evaluated
    assert reference_count >= 2.0 * evaluated


def test_room_mode_learns_the_room_and_crops(smoke_build):
    """The paper's mode: the whole room, then the crop box cuts the object out."""
    train, test = views(smoke_build, 2)
    cfg = small_config("room")
    cfg.field.grid.max_resolution = 512
    cfg.occupancy.resolution = 32
    cfg.render.steps_per_diagonal = 256
    trainer = NerfTrainer(cfg, train, test, device="cpu")

    def full_psnr():
        r = NerfRenderer(trainer.model, crop=False)
        return np.mean([psnr(r(test.K, invert_pose(T), 32, 32)["rgb"], img) for T, img in zip(test.T_obj_cam, test.rgb)])

    before = full_psnr()
    trainer.train(steps=40, progress=False)  # measured: +8.5 dB at 40 steps, +9.0 at 80
    after = full_psnr()
    print(f"\nroom mode: full-image test PSNR {before:.2f} -> {after:.2f} dB")
    assert after >= before + 5.0
    # cropped: pixels whose rays miss the crop box are exactly transparent
    T_cam_obj = invert_pose(test.T_obj_cam[0])
    out = NerfRenderer(trainer.model)(test.K, T_cam_obj, 32, 32)
    o, d, _ = camera_rays(test.K, test.T_obj_cam[0], 32, 32)
    t0, t1 = trainer.model.bounds(torch.tensor(o, dtype=torch.float32), torch.tensor(d, dtype=torch.float32), crop=True)
    miss = (t1 <= t0).numpy().reshape(32, 32)
    assert miss.any() and (out["alpha"][miss] == 0).all()


def test_pe_baseline_trains(smoke_build):
    train, test = views(smoke_build, 1)
    cfg = default_config("object", "pe")
    cfg.field.pe_width, cfg.field.pe_depth, cfg.field.pe_skip = 64, 4, 2
    cfg.render.steps_per_diagonal = 64
    cfg.train.target_samples = 4096
    trainer = NerfTrainer(cfg, train, test, device="cpu")
    first = trainer.train_step().loss
    for _ in range(30):
        last = trainer.train_step().loss
    assert last < first


# -- novel views against the mesh ---------------------------------------------------------------


@pytest.fixture(scope="module")
def beaker64(tmp_path_factory):
    """One glass beaker at 64 px, 48 views on three spheres (no scenes)."""
    data = smoke_data(
        objects=[{"id": 1, "mesh": {"procedural": "beaker"}, "shader": "glass/clear"}],
        capture={"resolution": [64, 64], "spheres": {"radii": [1.5, 2.0, 2.6], "unit": "diameter",
                                                       "elevations_deg": [-30, 0, 30, 60], "azimuths": 4},
                 "splits": {"val": 0.1, "test": 0.1}},
    )
    data.pop("scenes", None)
    tmp = tmp_path_factory.mktemp("beaker64")
    return build(write_manifest(tmp / "beaker64.yaml", data), tmp / "out")


@pytest.fixture(scope="module")
def beaker64_trained(beaker64):
    """The 64 px glass beaker trained 100 steps: (trainer, test PSNR inside the mask before, after).
    Measured here: +11.2 dB (11.7 -> 23.0), novel-view IoU >= 0.957 from 80 steps (0.94 at 60),
    depth error < 2.2 % of the diagonal, 5.8x fewer samples than uniform."""
    train, test = views(beaker64, 1)
    trainer = NerfTrainer(small_config(), train, test, device="cpu")
    before = trainer.evaluate().mean_psnr
    trainer.train(steps=100, progress=False)
    after = trainer.evaluate().mean_psnr
    print(f"\n64 px beaker: test PSNR inside the mask {before:.2f} dB untrained -> {after:.2f} dB "
          f"after {trainer.step} steps ({trainer.train_seconds:.1f} s)")
    return trainer, before, after


NOVEL_CAMERAS = [  # (width, height, horizontal fov deg, elevation, azimuth, distance in crop diagonals)
    (80, 60, 28.0, 40.0, 17.0, 1.9),
    (72, 96, 35.0, -20.0, 200.0, 1.6),
    (90, 70, 24.0, 10.0, 111.0, 2.4),
]


def test_novel_view_silhouette_and_depth(beaker64_trained):
    trainer = beaker64_trained[0]
    views_ = trainer.views
    mesh = load_model_m(views_.model_path)
    diag = float(np.linalg.norm(views_.crop_box[1] - views_.crop_box[0]))
    renderer = NerfRenderer(trainer.model, samples_per_pixel=4)
    assert not np.allclose(intrinsics_from_fov(80, 60, 28.0)[0, 0], views_.K[0, 0])
    ious, depth_err = [], []
    for w, h, fov, el, az, dist in NOVEL_CAMERAS:
        K = intrinsics_from_fov(w, h, fov)
        T_obj_cam = look_at(sphere_point(dist * diag, el, az), np.zeros(3))
        out = renderer(K, invert_pose(T_obj_cam), w, h)
        hit, depth = raycast(mesh, K, T_obj_cam, w, h)
        sil = out["alpha"] > 0.5
        ious.append(iou(sil, hit))
        both = sil & hit
        depth_err.append(float(np.median(np.abs(out["depth"][both] - depth[both]))))
    print(f"\nnovel-view silhouette IoU {np.round(ious, 3).tolist()}, median depth error (mm) "
          f"{np.round(np.array(depth_err) * 1000, 2).tolist()} after {trainer.step} steps ({trainer.train_seconds:.1f} s)")
    assert min(ious) >= IOU_MIN
    assert max(depth_err) < 0.05 * diag


def test_training_views_keep_planar_depth(beaker64_trained):
    """Depth rendered at a test camera vs the capture's own planar depth inside the mask."""
    trainer = beaker64_trained[0]
    t = trainer.test_views
    out = NerfRenderer(trainer.model)(t.K, invert_pose(t.T_obj_cam[0]), t.width, t.height)
    m = t.mask[0] & (out["alpha"] > 0.5)
    err = np.median(np.abs(out["depth"][m] - t.depth[0][m]))
    assert err < 0.05 * float(np.linalg.norm(t.crop_box[1] - t.crop_box[0])), err


# -- command line ----------------------------------------------------------------------------------


def test_cli_train_resume_eval_render(smoke_build, tmp_path, capsys):
    from nerfpose.cli import main

    run = tmp_path / "run"
    common = ["--threads", "1", "--quiet"]
    small = ["--set", "field.grid.log2_table_size=14", "--set", "render.steps_per_diagonal=128"]
    assert main(["nerf", "train", "--dataset", str(smoke_build), "--object", "2", "--steps", "20",
                 "--eval-every", "10", "--out", str(run), *small, *common]) == 0
    assert "test PSNR" in capsys.readouterr().out
    ckpt = run / "checkpoint.pt"
    assert ckpt.is_file() and json.loads((run / "config.json").read_text())["field"]["grid"]["log2_table_size"] == 14
    assert main(["nerf", "train", "--dataset", str(smoke_build), "--object", "2", "--steps", "30", "--resume",
                 "--out", str(run), *common]) == 0
    assert "resumed" in capsys.readouterr().out
    assert torch.load(ckpt, weights_only=True)["trainer"]["step"] == 30

    assert main(["nerf", "eval", "--checkpoint", str(ckpt), *common]) == 0
    res = json.loads((run / "eval.json").read_text())
    n_test = len(json.loads((smoke_build / "captures/obj_000002/transforms.json").read_text())["test_filenames"])
    assert len(res["views"]) == n_test and np.isfinite(res["mean_psnr"]) and 0 < res["mean_ssim"] <= 1
    sheet = Image.open(run / "test_sheet.png")
    assert sheet.size == (3 * 32 * 8, n_test * 32 * 8)  # GT | render | difference, 8x up-scaled

    out = tmp_path / "renders"
    assert main(["nerf", "render", "--checkpoint", str(ckpt), "--out", str(out), "--orbit", "2",
                 "--width", "40", "--height", "30", "--spp", "4", *common]) == 0
    png = Image.open(out / "orbit_0001.png")
    assert png.mode == "RGBA" and png.size == (40, 30)
    assert read_depth_exr(out / "orbit_0001_depth.exr").shape == (30, 40)

    assert main(["nerf", "train", "--dataset", str(tmp_path / "nowhere"), "--object", "1", *common]) == 2
    assert "no dataset index" in capsys.readouterr().err

    # the run folder stands for its checkpoint.pt, as it does for the pose commands
    by_folder = tmp_path / "renders_by_folder"
    assert main(["nerf", "render", "--checkpoint", str(run), "--out", str(by_folder), "--orbit", "2",
                 "--width", "40", "--height", "30", "--spp", "4", *common]) == 0
    assert np.array_equal(np.asarray(Image.open(by_folder / "orbit_0001.png")), np.asarray(png))
    garbage = tmp_path / "garbage.pt"
    garbage.write_bytes(b"not a checkpoint")
    capsys.readouterr()
    assert main(["nerf", "eval", "--checkpoint", str(garbage), *common]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and f"{garbage}: not a readable checkpoint" in err, err
