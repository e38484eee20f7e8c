"""The refiner's extra rendered views (``nerfpose.pose.views``): geometry, layout, training,
estimation. Real mesh renders (Embree through trimesh) and real narrow networks, no mocks.

- the views are the estimate first, then turns by exactly the view angle about the camera's y
  and x axes, through the model's centre: an object whose origin lies off its geometry stays
  where it is in the crop (a turn about the origin would carry it away);
- views are stacked in channels, view 0 first; a single-view refiner widened to several views
  (new channels at zero weight) computes what it did, in training and in estimation;
- ``--render-views``: saved, rebuilt on ``--resume``, refused for the coarse stage and when it
  differs from a resumed run's, one line and exit 2.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
import trimesh

from nerfpose.cli import main
from nerfpose.pose.checkpoint import load_pose_checkpoint, read_pose_payload, save_pose_checkpoint
from nerfpose.pose.estimation import PoseEstimator
from nerfpose.pose.networks import PoseNetwork, adapted
from nerfpose.pose.renderers import MeshRenderer
from nerfpose.pose.training import PoseTrainer, TrainConfig, perturb_poses, rotation_angles_deg
from nerfpose.pose.views import model_centres, stack_views, view_poses, view_rotations

CROP = (32, 24)

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _look_at_poses(n: int, seed: int, distance: float = 0.4) -> np.ndarray:
    rng = np.random.default_rng(seed)
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, :3, :3] = perturb_poses(T, rng, 60.0, 0.0, 0.0)[:, :3, :3]
    T[:, :3, 3] = np.c_[rng.uniform(-0.03, 0.03, (n, 2)), np.full(n, distance)]
    return T


@pytest.mark.parametrize("n_views", [1, 3, 5])
def test_views_turn_the_estimate_by_the_angle_about_the_model_centre(n_views):
    T = _look_at_poses(6, seed=n_views)
    centre = np.array([0.04, -0.02, 0.01])  # an origin off the geometry, as user meshes may have
    V = view_poses(T, centre, n_views, 15.0)
    assert V.shape == (6, n_views, 4, 4)
    assert np.array_equal(V[:, 0], T)
    Q = view_rotations(n_views, 15.0)
    assert np.allclose(rotation_angles_deg(Q[:1], Q)[0], [0.0] + [15.0] * (n_views - 1))
    for b in range(6):
        c_cam = T[b, :3, :3] @ centre + T[b, :3, 3]
        for v in range(n_views):
            assert np.allclose(V[b, v, :3, :3] @ centre + V[b, v, :3, 3], c_cam, atol=1e-12)
            # the turn is applied in the camera frame: R_v = Q_v R
            assert np.allclose(V[b, v, :3, :3], Q[v] @ T[b, :3, :3], atol=1e-12)
    if n_views > 1:  # axes: view 1 about the camera's y, the last about its x
        assert np.allclose(Q[1] @ [0, 1, 0], [0, 1, 0]) and np.allclose(Q[-1] @ [1, 0, 0], [1, 0, 0])
    with pytest.raises(ValueError, match="render_views"):
        view_rotations(2, 15.0)
    with pytest.raises(ValueError, match="view_angle"):
        view_rotations(3, 0.0)


def test_turned_views_of_an_off_centre_mesh_stay_in_the_crop():
    # a 6 x 4 x 3 cm box whose origin sits 8 cm from its centre: rendered at the estimate and at
    # its views, every silhouette's centroid stays within a few pixels of the estimate's
    box = trimesh.creation.box(extents=(0.06, 0.04, 0.03))
    box.apply_translation((0.08, 0.0, 0.0))
    renderer = MeshRenderer(box)
    K = np.array([[300.0, 0, 32.0], [0, 300.0, 24.0], [0, 0, 1]])
    T = np.eye(4)
    T[:3, 3] = (-0.08, 0.0, 0.5)  # the box's centre on the optical axis
    V = view_poses(T[None], model_centres(box.vertices), 5, 15.0)[0]
    alpha = renderer.render_batch(np.repeat(K[None], 5, axis=0), V, 64, 48)["alpha"].reshape(5, 48, 64)
    v, u = np.mgrid[0:48, 0:64]
    centroids = np.array([[(a * u).sum() / a.sum(), (a * v).sum() / a.sum()] for a in alpha])
    assert np.all(alpha.reshape(5, -1).sum(1) > 300)  # ~36 x 24 px, whole in the 64 x 48 image
    assert not alpha[:, [0, -1]].any() and not alpha[:, :, [0, -1]].any()
    assert np.abs(centroids - centroids[0]).max() < 2.5, centroids
    # the views differ from the estimate (they are turned), pairwise
    masks = alpha > 0.5
    for i in range(1, 5):
        assert (masks[i] != masks[0]).sum() > 5
    # about the origin instead, the same turn carries the box ~2 cm (~12 px) aside
    far = view_poses(T[None], np.zeros(3), 5, 15.0)[0]
    a2 = renderer.render_batch(np.repeat(K[None], 5, axis=0), far, 64, 48)["alpha"].reshape(5, 48, 64)
    moved = np.array([[(a * u).sum() / a.sum(), (a * v).sum() / a.sum()] for a in a2])
    assert np.abs(moved - centroids[0]).max() > 1.5 * np.abs(centroids - centroids[0]).max()


def test_stack_views_puts_each_samples_views_side_by_side_in_channels():
    x = np.random.default_rng(0).random((3 * 5, 4, 6, 2)).astype(np.float32)
    y = stack_views(x, 5)
    assert y.shape == (3, 4, 6, 10)
    for b in range(3):
        for v in range(5):
            assert np.array_equal(y[b, :, :, 2 * v:2 * v + 2], x[5 * b + v])
    with pytest.raises(ValueError, match="5-view"):
        stack_views(x[:7], 5)


def test_a_single_view_refiner_widened_to_views_computes_the_same():
    torch.manual_seed(0)
    net = PoseNetwork("refiner", "narrow", render_channels=6, xy_output_scale=10.0)
    torch.nn.init.normal_(net.head.weight, std=0.1)  # not the zero start, so outputs differ from 0
    wide = adapted(net, 6, True, render_views=5)
    assert wide.config["render_views"] == 5 and wide.backbone.conv1.in_channels == 3 + 30
    net.eval(), wide.eval()
    g = torch.Generator().manual_seed(1)
    obs, ren = torch.rand(2, 3, 48, 64, generator=g), torch.rand(2, 30, 48, 64, generator=g)
    with torch.no_grad():
        assert torch.allclose(net(obs, ren[:, :6]), wide(obs, ren), atol=1e-6)
    clone = PoseNetwork.from_config(wide.config)
    clone.load_state_dict(wide.state_dict())
    with pytest.raises(ValueError, match="only the refiner"):
        PoseNetwork("coarse", "narrow", render_views=3)
    with pytest.raises(ValueError, match=r"expected \(B, 30, h, w\)"):
        wide(obs, ren[:, :6])
    with pytest.raises(ValueError, match="fewer"):
        adapted(wide, 6, True, render_views=3)


def test_training_with_views_renders_each_view_at_the_crop_camera(smoke_pose_data):
    root, samples, renderers = smoke_pose_data
    cfg = TrainConfig(dataset=str(root), backbone="narrow", crop_size=CROP, batch_size=3, steps=2, warmup_steps=1,
                      checkpoint_every=0, stage="refiner", render_input="rgb+normals", render_views=5, seed=2)
    trainer = PoseTrainer(cfg, samples, renderers)
    assert trainer.network.backbone.conv1.in_channels == 3 + 6 * 5
    idx = [i % len(samples) for i in range(3)]
    batch = trainer.batch_inputs(idx, augment=False)
    from nerfpose.pose.crops import crop_cameras
    from nerfpose.pose.training import render_crops

    T = perturb_poses(batch["T_gt"], np.random.default_rng(0), 15.0, 0.01, 0.05)
    K_crop = crop_cameras(batch["K"], batch["boxes"], *CROP, cfg.crop_scale)
    x = trainer.render_estimates(batch, K_crop, T)
    assert x.shape == (3, CROP[1], CROP[0], 30)
    single = render_crops(renderers, batch["obj_ids"], K_crop, T, *CROP, None, 6)
    assert np.array_equal(x[..., :6], single)  # view 0 is the render at the estimate
    for v in range(1, 5):  # the turned views see the object, differently
        assert np.abs(x[..., 6 * v:6 * v + 3] - single[..., :3]).max() > 0.05
        assert (x[..., 6 * v + 3:6 * v + 6] != 0).any()  # and have normals
    losses = [trainer.train_step(idx)["loss"] for _ in range(2)]
    assert all(np.isfinite(losses))


def test_estimation_with_a_widened_refiner_gives_the_single_view_poses(smoke_pose_data, tmp_path):
    root, samples, renderers = smoke_pose_data
    torch.manual_seed(3)
    single = PoseNetwork("refiner", "narrow", render_channels=6, xy_output_scale=5.0)
    torch.nn.init.normal_(single.head.weight, std=0.05)
    wide = adapted(single, 6, True, render_views=3)
    cfg = {"crop_size": list(CROP), "crop_scale": 1.4, "renderer": "mesh", "render_input": "rgb+normals",
           "view_angle_deg": 20.0}
    poses = {}
    s = samples[0]
    rgb = (samples.image(s.image).permute(1, 2, 0).numpy() * 255).round().astype(np.uint8)
    T0 = perturb_poses(s.T_cam_obj[None], np.random.default_rng(4), 15.0, 0.01, 0.05)[0]
    for name, net in (("single", single), ("wide", wide)):
        ck = load_pose_checkpoint(save_pose_checkpoint(tmp_path / name, net, None, 0, cfg), device="cpu", head="refiner")
        est = PoseEstimator(None, ck, renderers, iterations=2)
        T, tm = est.refine(rgb, s.K, s.obj_id, T0)
        poses[name] = (T, tm)
    assert not np.allclose(poses["single"][0], T0)  # the update is not the identity
    np.testing.assert_allclose(poses["wide"][0], poses["single"][0], atol=1e-6)
    assert poses["wide"][1]["n_renders"] == 3 * poses["single"][1]["n_renders"]


def test_cli_render_views_saved_resumed_and_refused_where_it_cannot_apply(smoke_pose_data, tmp_path, capsys):
    root, _, _ = smoke_pose_data
    common = ["pose", "train", "--dataset", str(root), "--renderer", "mesh", "--backbone", "narrow",
              "--crop", str(CROP[0]), str(CROP[1]), "--batch-size", "2", "--quiet"]
    run = tmp_path / "one"
    assert main(common + ["--stage", "refiner", "--steps", "1", "--out", str(run)]) == 0
    views = tmp_path / "views"
    assert main(common + ["--stage", "refiner", "--init", str(run), "--render-views", "3", "--view-angle", "10",
                          "--steps", "1", "--out", str(views)]) == 0
    payload = read_pose_payload(views)
    assert payload["network_config"]["render_views"] == 3
    assert payload["train_config"]["render_views"] == 3 and payload["train_config"]["view_angle_deg"] == 10.0
    assert main(common + ["--stage", "refiner", "--steps", "2", "--resume", "--out", str(views)]) == 0
    ck = load_pose_checkpoint(views, device="cpu", head="refiner")
    assert ck.step == 2 and ck.network.render_views == 3
    assert json.loads((views / "config.json").read_text())["view_angle_deg"] == 10.0
    capsys.readouterr()
    before = (views / "checkpoint.pt").read_bytes()
    assert main(common + ["--stage", "refiner", "--steps", "3", "--resume", "--render-views", "5",
                          "--out", str(views)]) == 2
    err = capsys.readouterr().err
    assert "--render-views 5 (the run's: 3)" in err and len(err.strip().splitlines()) == 1
    assert (views / "checkpoint.pt").read_bytes() == before
    assert main(common + ["--stage", "coarse", "--render-views", "3", "--steps", "1", "--out", str(tmp_path / "c")]) == 2
    assert "only the refiner" in capsys.readouterr().err and not (tmp_path / "c").exists()
    assert main(common + ["--stage", "refiner", "--init", str(views), "--render-views", "1", "--steps", "0",
                          "--out", str(tmp_path / "f")]) == 2
    assert "fewer" in capsys.readouterr().err and not (tmp_path / "f").exists()
    assert main(common + ["--stage", "refiner", "--view-angle", "30", "--steps", "1", "--out", str(tmp_path / "a")]) == 2
    assert "--view-angle 30: the refiner sees one view" in capsys.readouterr().err and not (tmp_path / "a").exists()
