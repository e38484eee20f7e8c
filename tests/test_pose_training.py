"""Pose training on the smoke build: real mesh renders, real (narrow, 32 x 24) networks, no mocks.

- a refiner trained briefly on one scene refines that scene's perturbed ground truth better than
  before training (the untrained refiner returns its input: its last layer starts at zero). The
  poses are a fixed set of perturbations: in the seconds a test may take, a from-scratch network
  learns those, not yet the general correction (see nerfpose/pose/EXPERIMENTS.md, "Learning at test sizes");
- a coarse network's loss falls on a fixed batch, below the loss of the best constant guess;
- a run checkpointed and resumed gives exactly the losses of the uninterrupted run;
- ``--init`` starts from an earlier run's weights, with a new optimizer at step 0, and keeps its
  crop and refiner loss unless the command line names others;
- ``--border-mask``: the refiner's render is blanked exactly where its crop leaves the image;
- ``--partial-repeat K``: an epoch shows each sample under 0.9 visible K times, the others once;
- bad input: one line naming it, exit 2, nothing written.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from nerfpose.cli import main
from nerfpose.pose.checkpoint import load_pose_checkpoint, read_pose_payload
from nerfpose.pose.samples import PoseObjectSamples
from nerfpose.pose.crops import clip_boxes, crop_cameras, image_coverage, project_boxes
from nerfpose.pose.training import PoseTrainer, StepTimer, TrainConfig, refiner_point_error

CROP = (32, 24)


pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def data(smoke_pose_data):
    return smoke_pose_data


def _config(root, **kw) -> TrainConfig:
    base = dict(dataset=str(root), backbone="narrow", crop_size=CROP, batch_size=4, steps=10, warmup_steps=1,
                checkpoint_every=0)
    base.update(kw)
    return TrainConfig(**base)


def test_samples_are_the_visible_annotated_objects(data):
    root, samples, _ = data
    assert len(samples) > 0
    for s in samples.items:
        assert s.visib_fract >= 0.1
        assert s.box[2] - s.box[0] >= 4 and s.box[3] - s.box[1] >= 4
        # the ground-truth pose projects the model into (about) its visible box when unoccluded
        if s.visib_fract > 0.99:
            uvw = (s.T_cam_obj[:3, :3] @ samples.points[s.obj_id].T + s.T_cam_obj[:3, 3:]).T @ s.K.T
            uv = uvw[:, :2] / uvw[:, 2:]
            assert np.all(uv.min(0) > s.box[:2] - 2) and np.all(uv.max(0) < s.box[2:] + 2)
    for oid in samples.obj_ids:
        syms = samples.symmetries[oid]
        assert np.allclose(syms[0], np.eye(4))  # identity first
        assert samples.points[oid].shape == (500, 3)
        assert np.ptp(samples.points[oid], axis=0).max() < samples.diameters[oid] * 1.01


def test_refiner_trained_on_one_scene_reduces_its_pose_error(data):
    root, all_samples, renderers = data
    # the scene with the most objects of at least 8 px (the first such scene on a tie)
    usable = PoseObjectSamples(root, min_box_px=8)
    counts: dict[int, int] = {}
    for s in usable.items:
        counts[s.scene_id] = counts.get(s.scene_id, 0) + 1
    scene = max(counts, key=counts.get)
    samples = PoseObjectSamples(root, scene_ids=[scene], min_box_px=8)
    # "It can learn": 4 fixed MegaPose perturbations (15 deg, 1 cm, 5 % depth) per object of the
    # scene, refined in one iteration (three would triple the cost); the same poses before and after.
    cfg = _config(root, stage="refiner", batch_size=6, steps=150, lr=1e-3, warmup_steps=10, seed=1,
                  refiner_iterations=1, perturbation_pool=4, augment=False, scene_ids=[scene])
    trainer = PoseTrainer(cfg, samples, renderers)
    idx = list(range(len(samples)))
    start, untrained = refiner_point_error(trainer, idx, use_pool=True)
    assert untrained == pytest.approx(start, rel=1e-9)  # zero-initialised head: input returned
    trainer.train(progress=False)
    start2, trained = refiner_point_error(trainer, idx, use_pool=True)
    assert start2 == pytest.approx(start, rel=1e-12)
    assert trained < 0.7 * start, (start, trained)


def test_balanced_loss_scale_counts_translation_in_the_mean_diameter(data):
    root, samples, renderers = data
    idx = [i % len(samples) for i in range(4)]
    losses = {}
    for scale in ("diameter", "balanced"):
        trainer = PoseTrainer(_config(root, stage="refiner", augment=False, seed=5, loss_scale=scale,
                                      refiner_iterations=1), samples, renderers)
        losses[scale] = trainer.train_step(idx)["loss"]  # zero-initialised head: both score the same poses
    d = np.array([samples.diameters[samples[i].obj_id] for i in idx])
    assert len(set(d)) > 1  # objects of different sizes, or the two scales would agree
    assert np.isfinite(losses["balanced"]) and losses["balanced"] != pytest.approx(losses["diameter"], rel=1e-3)


def test_coarse_loss_falls_on_a_fixed_batch(data):
    root, samples, renderers = data
    cfg = _config(root, stage="coarse", lr=1e-3, augment=False)
    trainer = PoseTrainer(cfg, samples, renderers)
    idx = [i % len(samples) for i in range(4)]
    losses = [trainer.train_step(idx)["loss"] for _ in range(40)]
    # 1 positive in 5: a constant guess of 0.2 costs the entropy H(0.2) = 0.500
    h02 = -(0.2 * math.log(0.2) + 0.8 * math.log(0.8))
    assert np.mean(losses[-8:]) < min(np.mean(losses[:4]), h02) - 0.1, losses
    assert trainer.cache is not None and trainer.cache.hits > 0  # repeated negatives came from the cache


@pytest.mark.parametrize("ramp", [0, 5], ids=["full-noise", "noise-ramp"])
def test_resume_gives_the_uninterrupted_losses(data, tmp_path, ramp):
    root, samples, renderers = data
    cfg = dict(stage="refiner", batch_size=4, augment=True, seed=3, noise_ramp_steps=ramp, noise_ramp_start=0.2)
    full = PoseTrainer(_config(root, steps=6, **cfg), samples, renderers)
    full.train(progress=False)
    first = PoseTrainer(_config(root, steps=3, **cfg), samples, renderers)
    first.train(out_dir=tmp_path / "run", progress=False)
    second = PoseTrainer(_config(root, steps=6, **cfg), samples, renderers)
    second.load_resume(tmp_path / "run")
    assert second.step == 3
    second.train(progress=False)
    a = [h["loss"] for h in full.history]
    b = [h["loss"] for h in first.history] + [h["loss"] for h in second.history]
    assert a == b  # exactly: same draws, same weights, same Adam state
    for k, v in full.network.state_dict().items():
        assert torch.equal(v, second.network.state_dict()[k]), k


def test_cli_resume_and_init(data, tmp_path, capsys):
    root, _, _ = data
    common = ["pose", "train", "--dataset", str(root), "--renderer", "mesh", "--backbone", "narrow",
              "--crop", str(CROP[0]), str(CROP[1]), "--batch-size", "2", "--quiet"]
    run = tmp_path / "coarse"
    assert main(common + ["--stage", "coarse", "--steps", "2", "--out", str(run)]) == 0
    assert main(common + ["--stage", "coarse", "--steps", "3", "--out", str(run), "--resume"]) == 0
    ck = load_pose_checkpoint(run, device="cpu", head="coarse")
    assert ck.step == 3 and ck.crop_size == CROP and ck.renderer_kind == "mesh"
    assert ck.dataset["root"] == str(Path(root).resolve())
    # a setting that differs from the run's is refused, naming it, before anything is written
    # (it used to be ignored silently: the run went on with its own)
    before = (run / "checkpoint.pt").read_bytes()
    capsys.readouterr()
    assert main(common + ["--stage", "coarse", "--steps", "4", "--out", str(run), "--resume", "--lr", "0.01",
                          "--no-augment"]) == 2
    err = capsys.readouterr().err
    assert "--lr 0.01 (the run's: 0.0001)" in err and "--no-augment" in err and len(err.strip().splitlines()) == 1
    assert (run / "checkpoint.pt").read_bytes() == before
    # --init: the earlier weights, step 0 and an optimizer without state
    fine = tmp_path / "fine"
    assert main(common + ["--stage", "coarse", "--steps", "0", "--init", str(run), "--out", str(fine)]) == 0
    payload = read_pose_payload(fine)
    assert payload["step"] == 0 and payload["optimizer"]["state"] == {}
    assert payload["extra"]["init_from"] == str(run.resolve())
    for k, v in ck.network.state_dict().items():
        assert torch.equal(v, payload["network"][k]), k
    # the stronger augmentation is a setting of the run: saved, kept on resume, refused on a run without it
    strong = tmp_path / "strong"
    assert main(common + ["--stage", "coarse", "--steps", "1", "--out", str(strong), "--strong-augment"]) == 0
    assert json.loads((strong / "config.json").read_text())["augmentation"]["occlusion_p"] > 0
    assert main(common + ["--stage", "coarse", "--steps", "2", "--out", str(strong), "--resume", "--strong-augment"]) == 0
    capsys.readouterr()
    assert main(common + ["--stage", "coarse", "--steps", "5", "--out", str(run), "--resume", "--strong-augment"]) == 2
    assert "--strong-augment (the run's augmentation is the default)" in capsys.readouterr().err


def test_cli_init_into_normals_without_stem_pool_then_resume(data, tmp_path, capsys):
    root, _, _ = data
    common = ["pose", "train", "--dataset", str(root), "--renderer", "mesh", "--stage", "refiner",
              "--crop", str(CROP[0]), str(CROP[1]), "--batch-size", "2", "--quiet"]
    run = tmp_path / "rgb"
    assert main(common + ["--backbone", "narrow", "--steps", "1", "--out", str(run)]) == 0
    wide = tmp_path / "wide"
    assert main(common + ["--init", str(run), "--render-input", "rgb+normals", "--no-stem-pool", "--steps", "0",
                          "--out", str(wide)]) == 0
    before, after = read_pose_payload(run), read_pose_payload(wide)
    assert after["network_config"]["render_channels"] == 6 and after["network_config"]["stem_pool"] is False
    assert after["train_config"]["render_input"] == "rgb+normals" and after["train_config"]["stem_pool"] is False
    w0, w1 = before["network"]["backbone.conv1.weight"], after["network"]["backbone.conv1.weight"]
    assert torch.equal(w1[:, :6], w0) and torch.all(w1[:, 6:] == 0)  # observed + RGB kept, normals at zero
    # --resume rebuilds the same layout from the run's own config and trains it
    assert main(common + ["--steps", "2", "--resume", "--out", str(wide)]) == 0
    ck = load_pose_checkpoint(wide, device="cpu", head="refiner")
    assert ck.step == 2 and ck.render_channels == 6 and ck.network.stem_pool is False
    assert float(ck.network.backbone.conv1.weight.detach()[:, 6:].abs().sum()) > 0  # the new channels learn
    # fewer channels than the --init network's: refused, naming it, nothing written
    capsys.readouterr()
    assert main(common + ["--init", str(wide), "--render-input", "rgb", "--steps", "0", "--out", str(tmp_path / "x")]) == 2
    assert "fewer channels" in capsys.readouterr().err and not (tmp_path / "x").exists()


def test_cli_init_keeps_the_earlier_crop_and_loss_unless_given(data, tmp_path):
    """A fine-tune trains the problem the earlier network learnt: its crop and refiner loss carry
    over when the command line does not name them, and options that are given win."""
    root, _, _ = data
    common = ["pose", "train", "--dataset", str(root), "--renderer", "mesh", "--stage", "refiner",
              "--batch-size", "2", "--quiet"]
    crop = (CROP[0] + 8, CROP[1] + 6)  # not the default, so inheriting is visible
    run = tmp_path / "earlier"
    assert main(common + ["--backbone", "narrow", "--crop", str(crop[0]), str(crop[1]), "--loss-scale", "balanced",
                          "--rotation-weight", "2", "--steps", "1", "--out", str(run)]) == 0
    assert main(common + ["--init", str(run), "--steps", "0", "--out", str(tmp_path / "kept")]) == 0
    kept = read_pose_payload(tmp_path / "kept")["train_config"]
    assert tuple(kept["crop_size"]) == crop and kept["loss_scale"] == "balanced" and kept["rotation_weight"] == 2.0
    assert main(common + ["--init", str(run), "--crop", str(CROP[0]), str(CROP[1]), "--loss-scale", "metres",
                          "--steps", "0", "--out", str(tmp_path / "given")]) == 0
    given = read_pose_payload(tmp_path / "given")["train_config"]
    assert tuple(given["crop_size"]) == CROP and given["loss_scale"] == "metres" and given["rotation_weight"] == 2.0


@pytest.mark.parametrize("case", ["split", "renderer", "stage", "init_stage", "init_file", "init_scale", "existing_run", "lr_nan"])
def test_bad_input_exits_2_naming_it(data, tmp_path, capsys, case):
    root, _, _ = data
    out = tmp_path / "run"
    args = {"--dataset": str(root), "--stage": "refiner", "--renderer": "mesh", "--out": str(out), "--steps": "1"}
    expect = {"split": "val/", "renderer": "--renderer 'phong'", "stage": "--stage 'detector'",
              "init_stage": "expected a refiner checkpoint", "init_file": "not-a-ckpt.pt",
              "init_scale": "--xy-output-scale says 2", "existing_run": "--resume",
              "lr_nan": "--lr nan: expected a finite learning rate > 0"}[case]
    extra = ["--backbone", "narrow", "--crop", "32", "24", "--quiet"]
    if case == "split":
        args["--split"] = "val"
    elif case == "renderer":
        args["--renderer"] = "phong"
    elif case == "stage":
        args["--stage"] = "detector"
    elif case == "init_stage":
        coarse = tmp_path / "coarse"
        assert main(["pose", "train", "--dataset", str(root), "--stage", "coarse", "--renderer", "mesh", "--out",
                     str(coarse), "--steps", "0", *extra]) == 0
        args["--init"] = str(coarse)
    elif case == "init_scale":  # a refiner at the default scale (5 at 32 px), fine-tuned asking for another
        earlier = tmp_path / "earlier"
        assert main(["pose", "train", "--dataset", str(root), "--stage", "refiner", "--renderer", "mesh", "--out",
                     str(earlier), "--steps", "0", *extra]) == 0
        args["--init"] = str(earlier)
        args["--xy-output-scale"] = "2"
    elif case == "init_file":
        bad = tmp_path / "not-a-ckpt.pt"
        bad.write_bytes(b"not a checkpoint")
        args["--init"] = str(bad)
    elif case == "lr_nan":  # argparse's float() takes 'nan': torch's Adam refused it only after loading the data
        args["--lr"] = "nan"
    elif case == "existing_run":
        out.mkdir()
        (out / "checkpoint.pt").write_bytes(b"earlier run")
    capsys.readouterr()
    before = sorted(p.name for p in tmp_path.iterdir())
    rc = main(["pose", "train", *[x for kv in args.items() for x in kv], *extra])
    err = capsys.readouterr().err.strip()
    assert rc == 2
    assert len(err.splitlines()) == 1 and expect in err, err
    assert sorted(p.name for p in tmp_path.iterdir()) == before  # nothing written
    if case != "existing_run":
        assert not out.exists()


def test_loss_scale_default_and_old_configs_resume_in_metres():
    from nerfpose.pose.errors import PoseInputError

    assert TrainConfig().loss_scale == "diameter"
    old = TrainConfig().to_dict()
    del old["loss_scale"]  # a checkpoint written before the option existed
    assert TrainConfig.from_dict(old).loss_scale == "metres"
    with pytest.raises(PoseInputError, match="loss_scale"):
        TrainConfig(loss_scale="inches").validate()
    with pytest.raises(PoseInputError, match="rotation-weight"):
        TrainConfig(rotation_weight=-1.0).validate()
    TrainConfig(loss_scale="balanced").validate()


def test_xy_output_scale_default_and_old_configs_resume_unscaled():
    from nerfpose.pose.errors import PoseInputError
    from nerfpose.pose.training import new_network

    assert new_network(TrainConfig(crop_size=(64, 48))).xy_output_scale == 10.0  # crop width / 6.4
    assert new_network(TrainConfig(crop_size=(320, 240))).xy_output_scale == 50.0
    assert new_network(TrainConfig(crop_size=(64, 48), xy_output_scale=3.0)).xy_output_scale == 3.0
    assert new_network(TrainConfig(stage="coarse")).xy_output_scale == 1.0
    old = TrainConfig().to_dict()
    del old["xy_output_scale"]  # a run written before the option existed had an unscaled head
    assert new_network(TrainConfig.from_dict(old)).xy_output_scale == 1.0
    with pytest.raises(PoseInputError, match="xy-output-scale"):
        TrainConfig(xy_output_scale=0.0).validate()


def test_lr_decay_steps_schedule():
    from nerfpose.pose.errors import PoseInputError
    from nerfpose.pose.training import scheduled_lr

    cfg = TrainConfig(lr=1e-3, warmup_steps=4, lr_decay_steps=[10, 20], lr_decay=0.5)
    got = [scheduled_lr(cfg, s) for s in (0, 3, 9, 10, 19, 20, 500)]
    assert np.allclose(got, [2.5e-4, 1e-3, 1e-3, 5e-4, 5e-4, 2.5e-4, 2.5e-4]), got
    assert scheduled_lr(TrainConfig(lr=1e-3, warmup_steps=1), 10 ** 6) == 1e-3  # no steps: constant
    old = TrainConfig().to_dict()
    del old["lr_decay_steps"], old["lr_decay"]  # a run written before the options existed
    assert TrainConfig.from_dict(old).lr_decay_steps == []
    for bad, name in (({"lr_decay_steps": [20, 10]}, "--lr-decay-steps 20 10"), ({"lr_decay_steps": [0]}, "--lr-decay-steps 0"),
                      ({"lr_decay": 0.0}, "--lr-decay 0.0"), ({"lr_decay": 2.0}, "--lr-decay 2.0")):
        with pytest.raises(PoseInputError, match=name):
            TrainConfig(**bad).validate()


def test_noise_ramp_grows_rotation_and_xy_noise_and_keeps_depth_noise(data):
    from nerfpose.pose.errors import PoseInputError
    from nerfpose.pose.hypotheses import rotation_angles_deg
    from nerfpose.pose.training import noise_scale

    ramp = TrainConfig(noise_ramp_steps=100, noise_ramp_start=0.25)
    assert [noise_scale(ramp, s) for s in (0, 50, 100, 10 ** 6)] == [0.25, 0.625, 1.0, 1.0]
    assert noise_scale(TrainConfig(), 0) == 1.0  # no ramp: MegaPose's noise from the first step

    root, samples, renderers = data
    trainer = PoseTrainer(_config(root, stage="refiner", noise_ramp_steps=100), samples, renderers)
    idx = list(range(len(samples)))
    T_gt = np.stack([samples[i].T_cam_obj for i in idx])
    T0 = trainer.perturbed_starts(idx, T_gt)  # step 0, start 0: only the depth is off
    assert np.allclose(T0[:, :3, :3], T_gt[:, :3, :3]) and np.allclose(T0[:, :2, 3], T_gt[:, :2, 3])
    log_ratio = np.log(T0[:, 2, 3] / T_gt[:, 2, 3])
    assert np.all(log_ratio != 0) and 0.02 < np.std(log_ratio) < 0.1  # depth_noise 0.05, whole
    trainer.step = 100  # the end of the ramp: MegaPose's 15 deg per axis and 1 cm
    T1 = trainer.perturbed_starts(idx, T_gt)
    angles = rotation_angles_deg(T1[:, :3, :3], T_gt[:, :3, :3]).diagonal()
    assert np.median(angles) > 10 and np.all(np.abs(T1[:, :2, 3] - T_gt[:, :2, 3]) > 0)

    for bad, name in (({"noise_ramp_steps": -1}, "--noise-ramp -1"), ({"noise_ramp_start": 1.5}, "--noise-ramp-start 1.5"),
                      ({"noise_ramp_start": float("nan")}, "--noise-ramp-start nan"),
                      ({"noise_ramp_steps": 10, "perturbation_pool": 2}, "pool is drawn once"),
                      ({"noise_ramp_steps": 10, "stage": "coarse"}, "only the refiner")):
        with pytest.raises(PoseInputError, match=name):
            TrainConfig(**bad, steps=1).validate()


def test_cli_noise_ramp_is_saved_and_fixed_on_resume(data, tmp_path, capsys):
    root, _, _ = data
    common = ["pose", "train", "--dataset", str(root), "--renderer", "mesh", "--stage", "refiner", "--backbone",
              "narrow", "--crop", str(CROP[0]), str(CROP[1]), "--batch-size", "2", "--quiet", "--out", str(tmp_path / "r")]
    assert main(common + ["--noise-ramp", "50", "--noise-ramp-start", "0.3", "--steps", "1"]) == 0
    saved = read_pose_payload(tmp_path / "r")["train_config"]
    assert (saved["noise_ramp_steps"], saved["noise_ramp_start"]) == (50, 0.3)
    capsys.readouterr()
    assert main(common + ["--resume", "--noise-ramp", "80", "--steps", "2"]) == 2
    assert "--noise-ramp 80 (the run's: 50)" in capsys.readouterr().err
    assert main(common + ["--resume", "--steps", "2"]) == 0
    assert read_pose_payload(tmp_path / "r")["step"] == 2


@pytest.mark.parametrize("field,value,message", [
    ("lr", float("inf"), "--lr inf"), ("lr", 0.0, "--lr 0.0"), ("minutes", float("inf"), "--minutes inf"),
    ("warmup_steps", -5, "--warmup-steps -5"), ("rotation_weight", float("inf"), "--rotation-weight inf"),
    ("xy_output_scale", float("nan"), "--xy-output-scale nan"), ("depth_noise", float("nan"), "--depth-noise nan"),
    ("rot_noise_deg", -1.0, "--rot-noise -1.0"), ("threads", -1, "--threads -1"),
    ("checkpoint_every", -5, "--checkpoint-every -5"), ("seed", -1, "--seed -1"),
    ("weight_decay", -1.0, "--weight-decay -1.0"), ("weight_decay", float("inf"), "--weight-decay inf")])
def test_non_finite_or_negative_settings_are_refused(field, value, message):
    """float('nan') and float('inf') come through argparse; each would train a network of NaNs."""
    from nerfpose.pose.errors import PoseInputError

    with pytest.raises(PoseInputError, match=message.replace(".", r"\.")):
        TrainConfig(**{field: value, "steps": 1}).validate()


def test_resume_can_add_a_decay_step_after_its_checkpoint(data, tmp_path, capsys):
    root, _, _ = data
    common = ["pose", "train", "--dataset", str(root), "--stage", "refiner", "--renderer", "mesh", "--backbone",
              "narrow", "--crop", str(CROP[0]), str(CROP[1]), "--batch-size", "2", "--warmup-steps", "1", "--quiet"]
    whole, split = tmp_path / "whole", tmp_path / "split"
    assert main(common + ["--steps", "4", "--lr-decay-steps", "3", "--lr-decay", "0.5", "--out", str(whole)]) == 0
    assert main(common + ["--steps", "3", "--out", str(split)]) == 0  # the decay step is its next one
    assert main(common + ["--steps", "4", "--lr-decay-steps", "3", "--lr-decay", "0.5", "--out", str(split),
                          "--resume"]) == 0
    a, b = read_pose_payload(whole), read_pose_payload(split)
    assert b["train_config"]["lr_decay_steps"] == [3] and b["train_config"]["lr_decay"] == 0.5
    for k, v in a["network"].items():
        assert torch.equal(v, b["network"][k]), k  # the same run as the one scheduled from the start
    capsys.readouterr()
    assert main(common + ["--steps", "6", "--lr-decay-steps", "2", "--out", str(split), "--resume"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "at step 4" in err and "only steps from 4 on" in err, err
    assert read_pose_payload(split)["step"] == 4  # nothing written


def test_weight_decay_shrinks_conv_and_linear_weights_only(data):
    """One step from the same weights and batch: AdamW's decoupled decay is w0 * lr * wd on every
    weight of dimension >= 2 and nothing on biases and BatchNorm; the Adam part is the same."""
    root, samples, renderers = data
    lr, wd = 1e-3, 0.5
    runs = {}
    for decay in (0.0, wd):
        trainer = PoseTrainer(_config(root, stage="refiner", lr=lr, seed=5, weight_decay=decay), samples, renderers)
        w0 = {k: v.detach().clone() for k, v in trainer.network.named_parameters()}
        trainer.train_step()
        runs[decay] = trainer
    assert isinstance(runs[0.0].optimizer, torch.optim.Adam) and isinstance(runs[wd].optimizer, torch.optim.AdamW)
    plain, decayed = dict(runs[0.0].network.named_parameters()), dict(runs[wd].network.named_parameters())
    shrunk = 0
    for name, p in plain.items():
        if p.ndim >= 2:
            assert torch.allclose(decayed[name], p - lr * wd * w0[name], atol=1e-6, rtol=0), name
            shrunk += int(w0[name].abs().max() > 0)
        else:
            assert torch.allclose(decayed[name], p, atol=1e-7, rtol=0), name
    assert shrunk > 10  # the backbone's convolutions, not only a head


def test_cli_weight_decay_is_saved_and_fixed_on_resume(data, tmp_path, capsys):
    root, _, _ = data
    common = ["pose", "train", "--dataset", str(root), "--stage", "refiner", "--renderer", "mesh", "--backbone",
              "narrow", "--crop", str(CROP[0]), str(CROP[1]), "--batch-size", "2", "--quiet", "--out", str(tmp_path / "r")]
    assert main(common + ["--weight-decay", "0.05", "--steps", "1"]) == 0
    assert read_pose_payload(tmp_path / "r")["train_config"]["weight_decay"] == 0.05
    capsys.readouterr()
    assert main(common + ["--resume", "--weight-decay", "0.1", "--steps", "2"]) == 2
    assert "--weight-decay 0.1 (the run's: 0.05)" in capsys.readouterr().err
    assert main(common + ["--resume", "--steps", "2"]) == 0
    payload = read_pose_payload(tmp_path / "r")
    assert payload["step"] == 2 and len(payload["optimizer"]["param_groups"]) == 2
    old = TrainConfig().to_dict()
    del old["weight_decay"]  # a run written before the option existed: plain Adam
    assert TrainConfig.from_dict(old).weight_decay == 0.0


@pytest.mark.parametrize("border_mask", [True, False])
def test_border_mask_blanks_the_render_where_the_crop_leaves_the_image(data, border_mask):
    """A pose whose object straddles the image's left edge: with --border-mask the network's
    rendered input is the render times the observed crop's image coverage (0 beyond the border,
    where the observed crop is 0 too); without it, the whole render."""
    root, samples, renderers = data
    trainer = PoseTrainer(_config(root, stage="refiner", augment=False, refiner_iterations=1,
                                  border_mask=border_mask), samples, renderers)
    batch = trainer.batch_inputs([0], augment=False)
    T = batch["T_gt"].copy()
    K = batch["K"]
    T[0, 0, 3] = -K[0, 0, 2] * T[0, 2, 3] / K[0, 0, 0]  # the origin projects onto u = 0
    captured = []
    trainer.network.eval()  # batch-norm on one sample
    hook = trainer.network.register_forward_hook(lambda module, inputs, output: captured.append(inputs))
    try:
        trainer.refine(batch, T, StepTimer(), with_loss=False)
    finally:
        hook.remove()
    observed, rendered = captured[0]
    K_crop = crop_cameras(K, project_boxes(K, T, batch["points"][0]), *CROP, trainer.cfg.crop_scale)
    whole = torch.from_numpy(trainer.render_estimates(batch, K_crop, T)).permute(0, 3, 1, 2)
    H, W = batch["images"].shape[-2:]
    cover = image_coverage(K, K_crop, *CROP, (W, H))
    beyond = (cover == 0).expand_as(whole)
    assert beyond.any() and whole[beyond].abs().sum() > 0  # the render reaches beyond the border
    assert torch.all(observed[beyond[:, :3]] == 0)        # where the observed crop has no image
    if border_mask:
        torch.testing.assert_close(rendered, whole * cover, rtol=0, atol=0)
        assert torch.all(rendered[beyond] == 0)
    else:
        torch.testing.assert_close(rendered, whole, rtol=0, atol=0)


def test_cli_border_mask_is_saved_kept_by_init_fixed_on_resume_and_refiner_only(data, tmp_path, capsys):
    root, _, _ = data
    common = ["pose", "train", "--dataset", str(root), "--renderer", "mesh", "--backbone", "narrow",
              "--crop", str(CROP[0]), str(CROP[1]), "--batch-size", "2", "--quiet"]
    masked, plain = tmp_path / "masked", tmp_path / "plain"
    assert main(common + ["--stage", "refiner", "--border-mask", "--steps", "1", "--out", str(masked)]) == 0
    assert read_pose_payload(masked)["train_config"]["border_mask"] is True
    assert main(common + ["--stage", "refiner", "--init", str(masked), "--steps", "0", "--out", str(tmp_path / "ft")]) == 0
    assert read_pose_payload(tmp_path / "ft")["train_config"]["border_mask"] is True  # a fine-tune sees what it learnt on
    assert main(common + ["--stage", "refiner", "--steps", "1", "--out", str(plain)]) == 0
    assert read_pose_payload(plain)["train_config"]["border_mask"] is False
    capsys.readouterr()
    assert main(common + ["--stage", "refiner", "--resume", "--border-mask", "--steps", "2", "--out", str(plain)]) == 2
    assert "--border-mask (the run's renders are not blanked)" in capsys.readouterr().err
    assert main(common + ["--stage", "coarse", "--border-mask", "--steps", "1", "--out", str(tmp_path / "c")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--border-mask: only the refiner" in err and not (tmp_path / "c").exists()
    old = TrainConfig().to_dict()
    del old["border_mask"]  # a run written before the option existed: whole renders
    assert TrainConfig.from_dict(old).border_mask is False


def test_partial_repeat_shows_each_partial_sample_k_times_an_epoch(data):
    """--partial-repeat K: an epoch visits every sample under 0.9 visible K times and the others
    once; with 1 (the default) the epoch order is the one every earlier run drew."""
    from nerfpose.pose.training import PARTIAL_VISIB_FRACT

    root, samples, renderers = data
    partial = {i for i, s in enumerate(samples.items) if s.visib_fract < PARTIAL_VISIB_FRACT}
    assert 0 < len(partial) < len(samples)  # the smoke build has both kinds
    trainer = PoseTrainer(_config(root, partial_repeat=3, seed=5), samples, renderers)
    epoch = trainer.next_indices(len(samples) + 2 * len(partial))
    counts = np.bincount(epoch, minlength=len(samples))
    assert all(counts[i] == (3 if i in partial else 1) for i in range(len(samples)))
    assert trainer.epoch == 0 and trainer.next_indices(1) and trainer.epoch == 1

    plain = PoseTrainer(_config(root, seed=5), samples, renderers)
    np.testing.assert_array_equal(plain.perm, np.random.default_rng(5).permutation(len(samples)))
    with pytest.raises(Exception, match="--partial-repeat 0"):
        _config(root, partial_repeat=0).validate()


def test_cli_partial_repeat_is_saved_fixed_on_resume_and_not_inherited(data, tmp_path, capsys):
    root, _, _ = data
    common = ["pose", "train", "--dataset", str(root), "--stage", "refiner", "--renderer", "mesh", "--backbone",
              "narrow", "--crop", str(CROP[0]), str(CROP[1]), "--batch-size", "2", "--quiet"]
    run = ["--out", str(tmp_path / "r")]
    assert main(common + run + ["--partial-repeat", "4", "--steps", "1"]) == 0
    assert read_pose_payload(tmp_path / "r")["train_config"]["partial_repeat"] == 4
    capsys.readouterr()
    assert main(common + run + ["--resume", "--partial-repeat", "2", "--steps", "2"]) == 2
    assert "--partial-repeat 2 (the run's: 4)" in capsys.readouterr().err
    assert main(common + run + ["--resume", "--steps", "2"]) == 0
    assert main(common + ["--init", str(tmp_path / "r"), "--steps", "1", "--out", str(tmp_path / "ft")]) == 0
    assert read_pose_payload(tmp_path / "ft")["train_config"]["partial_repeat"] == 1  # a sampling choice of each run
    old = TrainConfig().to_dict()
    del old["partial_repeat"]  # a run written before the option existed
    assert TrainConfig.from_dict(old).partial_repeat == 1


def test_mirror_augment_trains_on_mirrored_pairs_with_their_updates_mapped_back(data):
    """--mirror-augment 1: the network sees each pair mirrored (mirror.py) and the pose moves by
    its output mapped back: a run without mirroring whose network answered with those mapped-back
    outputs ends at the same poses with the same loss, and saw the unmirrored pairs."""
    from nerfpose.pose.mirror import mirror_inputs, unmirror_output

    root, samples, renderers = data
    mirrored = PoseTrainer(_config(root, mirror_augment=1.0, refiner_iterations=2, seed=3), samples, renderers)
    plain = PoseTrainer(_config(root, refiner_iterations=2, seed=3), samples, renderers)
    assert mirrored.mirror_objects == set(samples.obj_ids)  # the smoke build's objects all have a mirror plane
    idx = plain.next_indices()
    batch = plain.batch_inputs(idx, augment=False)
    T0 = plain.perturbed_starts(idx, batch["T_gt"])
    seen_m, outs, seen = [], [], []

    def record(module, x, y):
        seen_m.append(x)
        outs.append(y.detach())

    def answer(module, x, y):  # returned, it replaces the network's own output
        seen.append(x)
        return unmirror_output(outs[len(seen) - 1])

    hook = mirrored.network.register_forward_hook(record)
    loss_m, T_m = mirrored.refine(batch, T0, StepTimer(), mirror=True)
    hook.remove()
    hook = plain.network.register_forward_hook(answer)
    loss_p, T_p = plain.refine(batch, T0, StepTimer(), mirror=True)  # mirror_augment 0: never mirrors
    hook.remove()
    assert len(seen) == len(seen_m) == 2
    for (obs, rend), (obs_m, rend_m) in zip(seen, seen_m):
        want = mirror_inputs(obs, rend, plain.network.render_channels)
        torch.testing.assert_close(obs_m, want[0], rtol=0, atol=0)
        torch.testing.assert_close(rend_m, want[1], rtol=0, atol=0)
    np.testing.assert_allclose(T_m, T_p, rtol=0, atol=1e-12)
    assert abs(float(loss_m.detach()) - float(loss_p.detach())) < 1e-9
    with pytest.raises(Exception, match="--mirror-augment 1.5"):
        _config(root, mirror_augment=1.5).validate()
    with pytest.raises(Exception, match="--mirror-augment"):
        _config(root, mirror_augment=0.5, stage="coarse").validate()


def test_cli_mirror_augment_is_saved_fixed_on_resume_and_resumes_exactly(data, tmp_path, capsys):
    root, _, _ = data
    common = ["pose", "train", "--dataset", str(root), "--stage", "refiner", "--renderer", "mesh", "--backbone",
              "narrow", "--crop", str(CROP[0]), str(CROP[1]), "--batch-size", "2", "--quiet", "--seed", "4"]
    assert main(common + ["--out", str(tmp_path / "whole"), "--mirror-augment", "0.5", "--steps", "3"]) == 0
    assert read_pose_payload(tmp_path / "whole")["train_config"]["mirror_augment"] == 0.5
    assert main(common + ["--out", str(tmp_path / "cut"), "--mirror-augment", "0.5", "--steps", "1"]) == 0
    capsys.readouterr()
    assert main(common + ["--out", str(tmp_path / "cut"), "--resume", "--mirror-augment", "0.2", "--steps", "3"]) == 2
    assert "--mirror-augment 0.2 (the run's: 0.5)" in capsys.readouterr().err
    assert main(common + ["--out", str(tmp_path / "cut"), "--resume", "--steps", "3"]) == 0
    whole = read_pose_payload(tmp_path / "whole")["network"]
    cut = read_pose_payload(tmp_path / "cut")["network"]
    for k in whole:  # the mirror draws resume with the rest of the state
        torch.testing.assert_close(cut[k], whole[k], rtol=0, atol=0)
    assert main(common + ["--init", str(tmp_path / "whole"), "--steps", "1", "--out", str(tmp_path / "ft")]) == 0
    assert read_pose_payload(tmp_path / "ft")["train_config"]["mirror_augment"] == 0.0
    old = TrainConfig().to_dict()
    del old["mirror_augment"]  # a run written before the option existed
    assert TrainConfig.from_dict(old).mirror_augment == 0.0


def test_truncate_augment_cuts_the_batch_images_from_its_own_stream(data):
    """--truncate-augment P: the batch's images cut as by the border (augment.truncate_images), last
    and from a generator of its own, so that the other draws are those of a run without it."""
    root, samples, renderers = data
    plain = PoseTrainer(_config(root, seed=6), samples, renderers)
    cut = PoseTrainer(_config(root, seed=6, truncate_augment=1.0), samples, renderers)
    idx = list(range(min(4, len(samples))))
    a, b = plain.batch_inputs(idx, augment=True), cut.batch_inputs(idx, augment=True)
    for i in range(len(idx)):
        zero = (b["images"][i] == 0).all(0)
        assert zero.any() and not (a["images"][i] == 0).all(0).any()
        assert torch.equal(b["images"][i][:, ~zero], a["images"][i][:, ~zero])  # the same augmentation draws
    assert torch.equal(plain.aug_gen.get_state(), cut.aug_gen.get_state())
    assert torch.equal(cut.batch_inputs(idx, augment=False)["images"], plain.batch_inputs(idx, augment=False)["images"])
    with pytest.raises(Exception, match="--truncate-augment 1.5"):
        _config(root, truncate_augment=1.5).validate()
    with pytest.raises(Exception, match="truncate_fraction"):
        _config(root, truncate_augment=0.5, truncate_fraction=(0.5, 1.0)).validate()


def test_cli_truncate_augment_is_saved_fixed_on_resume_and_resumes_exactly(data, tmp_path, capsys):
    root, _, _ = data
    common = ["pose", "train", "--dataset", str(root), "--stage", "refiner", "--renderer", "mesh", "--backbone",
              "narrow", "--crop", str(CROP[0]), str(CROP[1]), "--batch-size", "2", "--quiet", "--seed", "4"]
    assert main(common + ["--out", str(tmp_path / "whole"), "--truncate-augment", "0.5", "--steps", "3"]) == 0
    saved = read_pose_payload(tmp_path / "whole")["train_config"]
    assert saved["truncate_augment"] == 0.5 and tuple(saved["truncate_fraction"]) == (0.2, 0.7)
    assert main(common + ["--out", str(tmp_path / "cut"), "--truncate-augment", "0.5", "--steps", "1"]) == 0
    capsys.readouterr()
    assert main(common + ["--out", str(tmp_path / "cut"), "--resume", "--truncate-augment", "0.2", "--steps", "3"]) == 2
    assert "--truncate-augment 0.2 (the run's: 0.5)" in capsys.readouterr().err
    assert main(common + ["--out", str(tmp_path / "cut"), "--resume", "--steps", "3"]) == 0
    whole = read_pose_payload(tmp_path / "whole")["network"]
    cut = read_pose_payload(tmp_path / "cut")["network"]
    for k in whole:  # the cuts' draws resume with the rest of the state
        torch.testing.assert_close(cut[k], whole[k], rtol=0, atol=0)
    assert main(common + ["--init", str(tmp_path / "whole"), "--steps", "1", "--out", str(tmp_path / "ft")]) == 0
    assert read_pose_payload(tmp_path / "ft")["train_config"]["truncate_augment"] == 0.0
    old = TrainConfig().to_dict()
    del old["truncate_augment"], old["truncate_fraction"]  # a run written before the option existed
    assert TrainConfig.from_dict(old).truncate_augment == 0.0


@pytest.mark.parametrize("crop_in_image", [True, False])
def test_crop_in_image_crops_a_cut_estimate_about_the_part_inside_the_image(data, crop_in_image):
    """A pose whose object straddles the image's left edge: with --crop-in-image the refiner's
    render is made at the crop camera of the projected box cut to the image; without, of the whole box."""
    root, samples, renderers = data
    trainer = PoseTrainer(_config(root, stage="refiner", augment=False, refiner_iterations=1,
                                  crop_in_image=crop_in_image), samples, renderers)
    batch = trainer.batch_inputs([0], augment=False)
    T = batch["T_gt"].copy()
    K = batch["K"]
    T[0, 0, 3] = -K[0, 0, 2] * T[0, 2, 3] / K[0, 0, 0]  # the origin projects onto u = 0
    captured = []
    trainer.network.eval()
    hook = trainer.network.register_forward_hook(lambda module, inputs, output: captured.append(inputs))
    try:
        trainer.refine(batch, T, StepTimer(), with_loss=False)
    finally:
        hook.remove()
    _, rendered = captured[0]
    H, W = batch["images"].shape[-2:]
    box = project_boxes(K, T, batch["points"][0])
    if crop_in_image:
        box = clip_boxes(box, W, H)
        assert box[0, 0] == 0
    want = torch.from_numpy(trainer.render_estimates(batch, crop_cameras(K, box, *CROP, trainer.cfg.crop_scale), T))
    torch.testing.assert_close(rendered, want.permute(0, 3, 1, 2), rtol=0, atol=0)


def test_cli_crop_in_image_is_saved_kept_by_init_fixed_on_resume_and_refiner_only(data, tmp_path, capsys):
    root, _, _ = data
    common = ["pose", "train", "--dataset", str(root), "--renderer", "mesh", "--backbone", "narrow",
              "--crop", str(CROP[0]), str(CROP[1]), "--batch-size", "2", "--quiet"]
    cut, plain = tmp_path / "cut", tmp_path / "plain"
    assert main(common + ["--stage", "refiner", "--crop-in-image", "--steps", "1", "--out", str(cut)]) == 0
    assert read_pose_payload(cut)["train_config"]["crop_in_image"] is True
    assert main(common + ["--stage", "refiner", "--init", str(cut), "--steps", "0", "--out", str(tmp_path / "ft")]) == 0
    assert read_pose_payload(tmp_path / "ft")["train_config"]["crop_in_image"] is True  # a fine-tune sees what it learnt on
    assert main(common + ["--stage", "refiner", "--steps", "1", "--out", str(plain)]) == 0
    capsys.readouterr()
    assert main(common + ["--stage", "refiner", "--resume", "--crop-in-image", "--steps", "2", "--out", str(plain)]) == 2
    assert "--crop-in-image (the run's crops are the whole projected box)" in capsys.readouterr().err
    assert main(common + ["--stage", "coarse", "--crop-in-image", "--steps", "1", "--out", str(tmp_path / "c")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--crop-in-image: only the refiner" in err and not (tmp_path / "c").exists()
    old = TrainConfig().to_dict()
    del old["crop_in_image"]  # a run written before the option existed: whole boxes
    assert TrainConfig.from_dict(old).crop_in_image is False


def test_cli_refiner_noise_and_iterations_are_saved_fixed_on_resume_and_not_inherited(data, tmp_path, capsys):
    """--rot-noise, --xy-noise, --depth-noise, --train-iterations: the refiner's training perturbation
    and passes per sample (e.g. a refiner for the last iteration, trained at the residuals' size)."""
    root, _, _ = data
    common = ["pose", "train", "--dataset", str(root), "--stage", "refiner", "--renderer", "mesh", "--backbone",
              "narrow", "--crop", str(CROP[0]), str(CROP[1]), "--batch-size", "2", "--quiet", "--seed", "4"]
    small = ["--rot-noise", "5", "--xy-noise", "0.004", "--depth-noise", "0.02", "--train-iterations", "1"]
    run = str(tmp_path / "small")
    assert main(common + ["--out", run, *small, "--steps", "1"]) == 0
    saved = read_pose_payload(run)["train_config"]
    assert (saved["rot_noise_deg"], saved["xy_noise_m"], saved["depth_noise"], saved["refiner_iterations"]) == (5.0, 0.004, 0.02, 1)
    capsys.readouterr()
    assert main(common + ["--out", run, "--resume", "--rot-noise", "6", "--steps", "2"]) == 2
    assert "--rot-noise 6.0 (the run's: 5.0)" in capsys.readouterr().err
    assert main(common + ["--out", run, "--resume", "--train-iterations", "3", "--steps", "2"]) == 2
    assert "--train-iterations 3 (the run's: 1)" in capsys.readouterr().err
    assert main(common + ["--out", run, "--resume", *small, "--steps", "2"]) == 0
    assert read_pose_payload(run)["step"] == 2
    assert main(common + ["--init", run, "--steps", "1", "--out", str(tmp_path / "ft")]) == 0
    ft = read_pose_payload(tmp_path / "ft")["train_config"]
    assert (ft["rot_noise_deg"], ft["xy_noise_m"], ft["depth_noise"], ft["refiner_iterations"]) == (15.0, 0.01, 0.05, 3)
    capsys.readouterr()
    assert main(common + ["--out", str(tmp_path / "zero"), "--train-iterations", "0", "--steps", "1"]) == 2
    assert "--train-iterations 0: expected >= 1" in capsys.readouterr().err
    coarse = [a if a != "refiner" else "coarse" for a in common]
    assert main(coarse + ["--out", str(tmp_path / "coarse"), "--rot-noise", "5", "--steps", "1"]) == 2
    assert "only the refiner" in capsys.readouterr().err
    assert not (tmp_path / "zero").exists() and not (tmp_path / "coarse").exists()


@pytest.mark.parametrize("iterations", [1, 3])
def test_train_iterations_is_the_number_of_renders_per_sample_and_step(data, iterations):
    root, samples, renderers = data
    trainer = PoseTrainer(_config(root, seed=3, refiner_iterations=iterations), samples, renderers)
    real, calls = trainer.render_estimates, []

    def counted(batch, K_crop, T):
        calls.append(len(T))
        return real(batch, K_crop, T)

    trainer.render_estimates = counted
    rec = trainer.train_step()
    assert calls == [4] * iterations and np.isfinite(rec["loss"])


def test_cli_crop_scale_is_saved_fixed_on_resume_and_given_over_an_init(data, tmp_path, capsys):
    root, _, _ = data
    common = ["pose", "train", "--dataset", str(root), "--stage", "refiner", "--renderer", "mesh", "--backbone",
              "narrow", "--crop", str(CROP[0]), str(CROP[1]), "--batch-size", "2", "--quiet", "--seed", "4"]
    run = str(tmp_path / "tight")
    assert main(common + ["--out", run, "--crop-scale", "1.15", "--steps", "1"]) == 0
    assert read_pose_payload(run)["train_config"]["crop_scale"] == 1.15
    capsys.readouterr()
    assert main(common + ["--out", run, "--resume", "--crop-scale", "1.4", "--steps", "2"]) == 2
    assert "--crop-scale 1.4 (the run's: 1.15)" in capsys.readouterr().err
    assert main(common + ["--init", run, "--steps", "1", "--out", str(tmp_path / "kept")]) == 0
    assert read_pose_payload(tmp_path / "kept")["train_config"]["crop_scale"] == 1.15
    assert main(common + ["--init", run, "--crop-scale", "1.3", "--steps", "1", "--out", str(tmp_path / "given")]) == 0
    assert read_pose_payload(tmp_path / "given")["train_config"]["crop_scale"] == 1.3
    capsys.readouterr()
    assert main(common + ["--out", str(tmp_path / "small"), "--crop-scale", "0.9", "--steps", "1"]) == 2
    assert "--crop-scale 0.9: expected a finite factor >= 1" in capsys.readouterr().err
