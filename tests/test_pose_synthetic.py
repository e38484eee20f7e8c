"""On-the-fly synthetic pose samples (nerfpose/pose/synthetic.py) on the smoke build: real mesh
renders, the dataset's own images as backgrounds, no mocks.

- the samples are fixed by the generator's seed (poses, looks, observed pixels);
- the observed object lies where its ground-truth pose projects it in the crop: IoU >= 0.95 with
  an independent render (the full virtual image, finer than the crop, resampled into it);
- the background is a window of one of the dataset's images (train split rgb or capture
  images), checked against PIL's own resampling of that window;
- a synthetic refiner's loss falls on a fixed batch; a mixed run resumes exactly.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from PIL import Image

from nerfpose.pose.crops import crop_cameras, crop_images, project_boxes
from nerfpose.pose.synthetic import SyntheticConfig, SyntheticSamples
from nerfpose.pose.training import PoseTrainer, TrainConfig, perturb_poses

CROP = (32, 24)


pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def data(smoke_pose_data):
    root, samples, renderers = smoke_pose_data
    return root, samples, renderers, SyntheticSamples(samples)


def _crop_cams(syn, scenes, rng, w, h):
    """Crop cameras of perturbed poses' boxes, as the refiner builds them."""
    T0 = perturb_poses(np.stack([s.T_cam_obj for s in scenes]), rng, 15.0, 0.01, 0.05)
    boxes = np.stack([project_boxes(s.K, T0[i:i + 1], syn.samples.points[s.obj_id])[0] for i, s in enumerate(scenes)])
    return crop_cameras(np.stack([s.K for s in scenes]), boxes, w, h, 1.4)


def test_samples_are_fixed_by_the_seed(data):
    _, _, _, syn = data
    a = syn.draw(4, np.random.default_rng(7))
    b = syn.draw(4, np.random.default_rng(7))
    c = syn.draw(4, np.random.default_rng(8))
    for x, y in zip(a, b):
        assert x.obj_id == y.obj_id and np.array_equal(x.T_cam_obj, y.T_cam_obj) and x.seed == y.seed
    assert not all(np.array_equal(x.T_cam_obj, y.T_cam_obj) for x, y in zip(a, c))
    Kc = _crop_cams(syn, a, np.random.default_rng(1), *CROP)
    oa, ob = syn.observe(a, Kc, *CROP), syn.observe(b, Kc, *CROP)
    assert torch.equal(oa, ob)
    assert oa.shape == (4, 3, CROP[1], CROP[0]) and float(oa.min()) >= 0.0 and float(oa.max()) <= 1.0


def test_observed_silhouette_is_where_the_ground_truth_projects(data):
    _, _, renderers, syn = data
    rng = np.random.default_rng(3)
    scenes = syn.draw(6, rng)
    w, h = 64, 48
    Kc = _crop_cams(syn, scenes, rng, w, h)
    _, alpha = syn.observe(scenes, Kc, w, h, augment=False, return_alpha=True)
    for b, sc in enumerate(scenes):
        # independent: the dataset's (grey) renderer over the whole virtual image, finer than the
        # crop's pixels (at least 4x, 2 samples per crop pixel), then resampled into the crop
        W, H = sc.size
        f = int(min(32, max(4, np.ceil(2 * Kc[b, 0, 0] / sc.K[0, 0]))))
        K4 = np.diag([f, f, 1.0]) @ sc.K
        full = renderers[sc.obj_id](K4, sc.T_cam_obj, f * W, f * H)["alpha"]
        ref = crop_images(torch.from_numpy(full)[None, None].expand(1, 3, -1, -1).contiguous(), K4[None],
                          Kc[b:b + 1], w, h)[0, 0].numpy() > 0.5
        obs = alpha[b].numpy() > 0.5
        assert ref.sum() > 20, "the object should be in the crop"
        iou = (obs & ref).sum() / (obs | ref).sum()
        assert iou >= 0.95, (b, iou)


def test_backgrounds_are_windows_of_the_dataset_images(data):
    root, samples, _, syn = data
    split = samples.split
    assert syn.backgrounds and all(
        (p.startswith(f"{split}/") and "/rgb/" in p) or (p.startswith("captures/") and "/images/" in p)
        for p in syn.backgrounds)
    assert any(p.startswith("captures/") for p in syn.backgrounds) and any(p.startswith(split) for p in syn.backgrounds)
    assert all(p in samples.dataset.index.files for p in syn.backgrounds)
    rng = np.random.default_rng(5)
    for sc in syn.draw(4, rng):
        W, H = sc.size
        # crop camera = the virtual camera itself: the observed image is the whole virtual image
        obs, alpha = syn.observe([sc], sc.K[None], W, H, augment=False, return_alpha=True)
        s, ox, oy = sc.K_background[0, 0] / sc.K[0, 0], *(sc.K_background[:2, 2] - sc.K_background[0, 0] / sc.K[0, 0] * sc.K[:2, 2])
        src = Image.open(root / syn.backgrounds[sc.background]).convert("RGB")
        ref = np.asarray(src.resize((W, H), Image.BILINEAR, box=(ox, oy, ox + s * W, oy + s * H)), np.float32) / 255.0
        bg = alpha[0].numpy() == 0.0
        diff = np.abs(obs[0].permute(1, 2, 0).numpy() - ref)[bg]
        assert bg.mean() > 0.5 and diff.mean() < 0.03, diff.mean()


def _config(root, **kw) -> TrainConfig:
    base = dict(dataset=str(root), backbone="narrow", crop_size=CROP, batch_size=4, steps=10, warmup_steps=1,
                checkpoint_every=0, stage="refiner")
    base.update(kw)
    return TrainConfig(**base)


def test_synthetic_refiner_loss_falls_on_a_fixed_batch(data):
    root, samples, renderers, _ = data
    trainer = PoseTrainer(_config(root, source="synthetic", lr=1e-3, refiner_iterations=1, seed=2), samples, renderers)
    state = trainer.rng.bit_generator.state
    losses = []
    for _ in range(30):
        trainer.rng.bit_generator.state = state       # the same synthetic samples and perturbations
        losses.append(trainer.train_step()["loss"])
    assert np.mean(losses[-5:]) < 0.7 * np.mean(losses[:3]), losses


def test_mixed_source_resumes_exactly(data, tmp_path):
    root, samples, renderers, _ = data
    cfg = dict(source="mixed", synthetic_fraction=0.5, seed=4)
    full = PoseTrainer(_config(root, steps=4, **cfg), samples, renderers)
    full.train(progress=False)
    first = PoseTrainer(_config(root, steps=2, **cfg), samples, renderers)
    first.train(out_dir=tmp_path / "run", progress=False)
    second = PoseTrainer(_config(root, steps=4, **cfg), samples, renderers)
    second.load_resume(tmp_path / "run")
    second.train(progress=False)
    assert [h["loss"] for h in full.history] == [h["loss"] for h in first.history + second.history]


def test_an_instance_reaching_behind_the_camera_gives_no_box_size(data):
    """A training instance so close that some model points are behind the camera (it happens in
    larger builds) has no full box: the synthetic sizes skip it instead of stopping the run."""
    import copy
    from dataclasses import replace

    _, samples, _, syn = data
    s0 = samples.items[0]
    T = s0.T_cam_obj.copy()
    T[2, 3] = 0.0  # the object's origin on the camera plane: half its points behind the camera
    with pytest.raises(ValueError):
        project_boxes(s0.K, T[None], samples.points[s0.obj_id])
    straddling = copy.copy(samples)
    straddling.items = [replace(s0, T_cam_obj=T)] + list(samples.items[1:])
    syn2 = SyntheticSamples(straddling)
    assert len(syn2.box_sizes) == len(syn.box_sizes) - 1
    assert np.array_equal(syn2.box_sizes, syn.box_sizes[1:])
