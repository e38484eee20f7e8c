"""Pose-stage geometry: hypotheses, initial poses, crop cameras and crops, the refiner
update, 6D rotations and the point-matching loss. No Blender; renders are independent
trimesh ray casts (tests/conftest.py ``raycast``)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
import trimesh

from conftest import iou, raycast
from nerfpose.assets.meshio import models_info_entry
from nerfpose.assets.procedural import make_procedural
from nerfpose.eval.symmetries import continuous_step_count
from nerfpose.pose.crops import crop_cameras, crop_images, crop_windows, image_coverage, project_boxes
from nerfpose.pose.hypotheses import coarse_rotations, cube_viewpoints, initial_poses, top_distinct
from nerfpose.pose.losses import pad_symmetries, refiner_loss, symmetric_point_distance, symmetric_truths, symmetry_stack
from nerfpose.pose.rotations import matrix_to_rotation_6d, rotation_6d_to_matrix
from nerfpose.pose.samples import symmetry_matrices
from nerfpose.pose.update import apply_refiner_update


def random_rotations(rng: np.random.Generator, n: int) -> np.ndarray:
    """Uniform random rotations (QR of Gaussian matrices, sign-fixed, det +1)."""
    q, r = np.linalg.qr(rng.normal(size=(n, 3, 3)))
    q = q * np.sign(np.diagonal(r, axis1=1, axis2=2))[:, None, :]
    q[np.linalg.det(q) < 0, :, 0] *= -1
    return q


def pose(R: np.ndarray, t) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    return T


def random_K(rng: np.random.Generator) -> tuple[np.ndarray, int, int]:
    w, h = int(rng.integers(320, 1280)), int(rng.integers(240, 960))
    f = rng.uniform(0.6, 1.6) * w
    K = np.array([[f, 0, w / 2 + rng.uniform(-20, 20)], [0, f * rng.uniform(0.98, 1.02), h / 2 + rng.uniform(-20, 20)],
                  [0, 0, 1.0]])
    return K, w, h


def rotz(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


# ---------------------------------------------------------------- hypotheses

def test_coarse_rotations_are_104_distinct_rotations_looking_from_the_cube():
    R = coarse_rotations()
    assert R.shape == (104, 3, 3)
    assert np.allclose(R @ R.transpose(0, 2, 1), np.eye(3), atol=1e-12)
    assert np.allclose(np.linalg.det(R), 1.0)
    cos = np.clip((np.einsum("aij,bij->ab", R, R) - 1) / 2, -1, 1)
    ang = np.degrees(np.arccos(cos))
    np.fill_diagonal(ang, np.inf)
    assert ang.min() > 1.0
    # each camera looks at the object origin from one of the 26 cube directions, 4 times
    cam_centre_dirs = -np.einsum("nji,nj->ni", R, np.tile([0, 0, 1.0], (104, 1)))  # d = -R^T z_cam
    views = cube_viewpoints()
    assert len(views) == 26 and len({tuple(np.round(v, 6)) for v in views}) == 26
    match = np.abs(cam_centre_dirs[:, None, :] - views[None]).max(-1) < 1e-9
    assert np.all(match.sum(1) == 1) and np.all(match.sum(0) == 4)


def test_top_distinct_hypotheses_skip_symmetric_copies():
    R = coarse_rotations()
    logits = np.random.default_rng(3).normal(size=104)
    logits[[7, 40]] = logits.max() + 1.0  # a tie at the top: the stable order keeps 7 first
    plain = top_distinct(logits, R, 5)
    assert plain.tolist() == [7, 40] + np.argsort(-logits)[2:5].tolist()

    # a body of revolution about the object's z: two hypotheses are one pose when they put that
    # axis on the same camera direction (R e_z), whatever their turn about it
    syms = symmetry_matrices(models_info_entry(make_procedural("bottle")), 0.01)
    axes = np.round(R[:, :, 2], 9)
    n_axes = len({tuple(a) for a in axes})
    kept = top_distinct(logits, R, 104, syms, min_angle_deg=2.0)
    assert len(kept) == n_axes == 22  # of the 104 rotations, 22 distinct axis directions
    assert len({tuple(a) for a in axes[kept]}) == n_axes
    assert kept[0] == 7  # the best comes first, its copy (if any) is gone, the rest by logit
    for i in range(104):  # each skipped hypothesis is a copy of a better kept one
        if i not in kept:
            better = [k for k in kept if logits[k] > logits[i] or (logits[k] == logits[i] and k < i)]
            assert any(np.allclose(axes[k], axes[i]) for k in better)
    assert top_distinct(logits, R, 5, syms, 2.0).tolist() == kept[:5].tolist()
    # a non-symmetric object keeps all 104 apart
    assert len(top_distinct(logits, R, 104, np.eye(4)[None])) == 104


@pytest.mark.parametrize("name", ["bottle", "bracket", "hex_nut"])
def test_initial_pose_with_true_rotation_reproduces_the_box_all_over_the_sphere(name):
    rng = np.random.default_rng(12)
    P = np.asarray(make_procedural(name).mesh.vertices)
    diam = np.linalg.norm(P.max(0) - P.min(0))
    for R in random_rotations(rng, 60):
        K, w, h = random_K(rng)
        z = rng.uniform(2.0, 12.0) * diam
        t = [rng.uniform(-0.3, 0.3) * z, rng.uniform(-0.25, 0.25) * z, z]
        box = project_boxes(K, pose(R, t)[None], P)[0]
        T0 = initial_poses(R[None], K, box, P)
        got = project_boxes(K, T0, P)[0]
        size = max(box[2] - box[0], box[3] - box[1])
        assert np.abs(got - box).max() <= 0.02 * size, (got, box)
        assert np.allclose(T0[0, :3, :3], R)


def test_initial_poses_fit_any_box_for_all_104_hypotheses():
    rng = np.random.default_rng(3)
    P = np.asarray(make_procedural("wine_glass").mesh.vertices)
    R = coarse_rotations()
    for _ in range(10):
        K, w, h = random_K(rng)
        bw, bh = rng.uniform(20, 300), rng.uniform(20, 300)
        x0, y0 = rng.uniform(0, w - bw), rng.uniform(0, h - bh)
        box = np.array([x0, y0, x0 + bw, y0 + bh])
        T = initial_poses(R, K, box, P)
        assert T.shape == (104, 4, 4) and np.all(T[:, 3] == [0, 0, 0, 1])
        got = project_boxes(K, T, P)
        # the box aspect ratio belongs to the rotation; centre and size are fitted
        centre_err = np.abs(0.5 * (got[:, :2] + got[:, 2:]) - 0.5 * (box[:2] + box[2:])).max()
        gsize = np.sqrt(np.prod(got[:, 2:] - got[:, :2], axis=1))
        assert centre_err <= 0.02 * math.sqrt(bw * bh)
        assert np.abs(gsize / math.sqrt(bw * bh) - 1).max() <= 0.02


def test_initial_poses_bad_box_names_the_field():
    with pytest.raises(ValueError, match="box"):
        initial_poses(coarse_rotations(), np.eye(3), [10, 10, 5, 20], np.ones((4, 3)))


# ---------------------------------------------------------------- crops

def test_crop_camera_maps_the_box_onto_the_crop_exactly():
    rng = np.random.default_rng(5)
    width, height, scale = 64, 48, 1.4
    for _ in range(50):
        K, w, h = random_K(rng)
        bw, bh = rng.uniform(5, 400), rng.uniform(5, 400)
        x0, y0 = rng.uniform(-50, w), rng.uniform(-50, h)
        box = np.array([x0, y0, x0 + bw, y0 + bh])
        Kc = crop_cameras(K, box[None], width, height, scale)[0]
        # a camera-frame point on the ray through each box corner, projected by K'
        corners = np.array([[x0, y0, 1], [x0 + bw, y0 + bh, 1], [x0, y0 + bh, 1]])
        rays = corners @ np.linalg.inv(K).T * rng.uniform(0.2, 3.0)
        uv = rays @ Kc.T
        uv = uv[:, :2] / uv[:, 2:]
        s = min(width / (bw * scale), height / (bh * scale))  # box grown to the aspect, times scale
        expect = np.array([[width / 2 - s * bw / 2, height / 2 - s * bh / 2],
                           [width / 2 + s * bw / 2, height / 2 + s * bh / 2],
                           [width / 2 - s * bw / 2, height / 2 + s * bh / 2]])
        assert np.allclose(uv, expect, atol=1e-9)
        assert math.isclose(Kc[0, 0] / Kc[1, 1], K[0, 0] / K[1, 1], rel_tol=1e-12)  # square pixels kept
        # the binding side fills width/scale or height/scale exactly
        assert math.isclose(max(s * bw / (width / scale), s * bh / (height / scale)), 1.0, rel_tol=1e-12)


def test_crop_images_equals_the_analytic_resampling_of_a_linear_image():
    H, W = 60, 80
    ys, xs = np.meshgrid(np.arange(H) + 0.5, np.arange(W) + 0.5, indexing="ij")
    coef = np.array([[0.1, 0.007, -0.003], [0.9, -0.005, 0.002], [0.3, 0.001, 0.009]])

    def f(u, v):  # channel-wise linear function of the continuous pixel coordinates
        return np.stack([a + b * u + c * v for a, b, c in coef])

    K = np.array([[70.0, 0, 41.0], [0, 70.0, 29.5], [0, 0, 1]])
    boxes = np.array([[20.3, 15.2, 50.1, 40.7],   # shrinks the window (~1.3 px per crop px)
                      [30.0, 22.0, 37.0, 27.5],   # magnifies it (~6 crop px per image px)
                      [10.25, 20.5, 66.0, 39.0]])
    width, height = 48, 36
    Kc = crop_cameras(K, boxes, width, height, scale=1.2)
    win = crop_windows(boxes, width, height, scale=1.2)
    assert np.all(win[:, :2] >= 0.5) and np.all(win[:, 2] <= W - 0.5) and np.all(win[:, 3] <= H - 0.5)
    image = torch.tensor(np.stack([f(xs, ys)] * 3), dtype=torch.float32)
    for ratio in (1, 0):  # a single sample, and adaptive averaging
        crops = crop_images(image, np.stack([K] * 3), Kc, width, height, sampling_ratio=ratio).double().numpy()
        assert crops.shape == (3, 3, height, width)
        for b in range(3):
            i, j = np.meshgrid(np.arange(width) + 0.5, np.arange(height) + 0.5)
            # crop pixel centre -> original image point, through the crop camera
            uv = np.stack([i, j, np.ones_like(i)], -1) @ np.linalg.inv(Kc[b] @ np.linalg.inv(K)).T
            assert np.abs(crops[b] - f(uv[..., 0], uv[..., 1])).max() < 1e-4


def test_image_coverage_is_one_inside_the_image_zero_beyond_it_and_the_observed_crops_rule():
    """The border mask of the refiner's render: exactly where ``crop_images`` takes image pixels
    (a ones image cropped alike), 1 at crop pixels whose centre maps well inside the image and 0
    at those that map beyond the half pixel roi_align repeats at the edge."""
    rng = np.random.default_rng(11)
    W, H, width, height = 80, 60, 48, 36
    K = np.array([[70.0, 0, 41.0], [0, 70.0, 29.5], [0, 0, 1]])
    for _ in range(20):
        x0, y0 = rng.uniform(-30, W - 10), rng.uniform(-30, H - 10)
        box = np.array([[x0, y0, x0 + rng.uniform(8, 40), y0 + rng.uniform(8, 40)]])
        Kc = crop_cameras(K, box, width, height)
        for ratio in (1, 0):
            cover = image_coverage(K[None], Kc, width, height, (W, H), sampling_ratio=ratio)
            ones = crop_images(torch.ones(1, 3, H, W), K[None], Kc, width, height, sampling_ratio=ratio)
            assert cover.shape == (1, 1, height, width)
            torch.testing.assert_close(cover.expand_as(ones), ones, rtol=0, atol=1e-6)
        i, j = np.meshgrid(np.arange(width) + 0.5, np.arange(height) + 0.5)
        uv = np.stack([i, j, np.ones_like(i)], -1) @ np.linalg.inv(Kc[0] @ np.linalg.inv(K)).T
        u, v = uv[..., 0], uv[..., 1]
        c = image_coverage(K[None], Kc, width, height, (W, H), sampling_ratio=1)[0, 0].numpy()
        inside = (u >= 0.5) & (u <= W - 0.5) & (v >= 0.5) & (v <= H - 0.5)
        beyond = (u < -0.5 - 1e-6) | (u > W + 0.5 + 1e-6) | (v < -0.5 - 1e-6) | (v > H + 0.5 + 1e-6)
        assert np.allclose(c[inside], 1.0, atol=1e-6) and np.all(c[beyond] == 0.0)
    boxes = np.array([[-20.0, 10.0, 15.0, 40.0], [60.0, 45.0, 95.0, 70.0], [30.0, 25.0, 40.0, 33.0]])
    many = crop_cameras(K, boxes, width, height)  # one image into several crop cameras at once
    torch.testing.assert_close(image_coverage(K[None], many, width, height, (W, H)),
                               torch.cat([image_coverage(K[None], many[i:i + 1], width, height, (W, H))
                                          for i in range(3)]), rtol=0, atol=0)
    fully_inside = crop_cameras(K, np.array([[30.0, 25.0, 40.0, 33.0]]), width, height)
    assert torch.allclose(image_coverage(K[None], fully_inside, width, height, (W, H)), torch.ones(1), atol=1e-6)
    with pytest.raises(ValueError, match="image_size"):
        image_coverage(K[None], fully_inside, width, height, (0, H))


def test_crop_images_rejects_a_non_crop_camera():
    K = np.array([[70.0, 0, 41.0], [0, 70.0, 29.5], [0, 0, 1]])
    Kc = K.copy()
    Kc[0, 1] = 3.0
    with pytest.raises(ValueError, match="K_crop"):
        crop_images(torch.zeros(1, 3, 10, 10), K[None], Kc[None], 8, 6)


def _silhouette_and_depth(mesh, K, T_cam_obj, w, h):
    return raycast(mesh, K, np.linalg.inv(T_cam_obj), w, h)


def test_render_at_crop_camera_matches_the_window_of_a_4x_render():
    asset = make_procedural("bracket")
    mesh = asset.mesh
    R = random_rotations(np.random.default_rng(7), 1)[0]
    T = pose(R, [0.01, -0.005, 0.3])
    w, h = 64, 48
    K = np.array([[160.0, 0, 32.0], [0, 160.0, 24.0], [0, 0, 1]])
    K4 = np.diag([4.0, 4.0, 1.0]) @ K
    hit4, depth4 = _silhouette_and_depth(mesh, K4, T, 4 * w, 4 * h)
    cw, ch = 64, 48
    box = project_boxes(K, T[None], mesh.vertices)[0]

    # (a) a general crop (about 1.6 crop pixels per image pixel): compare every crop pixel
    # with the 4x pixel under its centre
    Kc = crop_cameras(K, box[None], cw, ch)[0]
    hit_c, depth_c = _silhouette_and_depth(mesh, Kc, T, cw, ch)
    i, j = np.meshgrid(np.arange(cw) + 0.5, np.arange(ch) + 0.5)
    uv = np.stack([i, j, np.ones_like(i)], -1) @ np.linalg.inv(Kc @ np.linalg.inv(K4)).T
    col, row = np.floor(uv[..., 0]).astype(int), np.floor(uv[..., 1]).astype(int)
    assert col.min() >= 0 and row.min() >= 0 and col.max() < 4 * w and row.max() < 4 * h
    hit_w, depth_w = hit4[row, col], depth4[row, col]
    assert hit_c.sum() > 200 and (~hit_c).sum() > 200
    assert iou(hit_c, hit_w) >= 0.95
    both = hit_c & hit_w
    assert np.median(np.abs(depth_c[both] - depth_w[both])) < 1e-3

    # (b) a crop whose pixels are exactly the 4x render's pixels (window on the 4x grid):
    # the same rays, so the same silhouette and depth
    # centred on the object's pixels (the L's box centre can be empty), on the 4x grid
    rows, cols = np.nonzero(hit4)
    centre = np.round([cols.mean(), rows.mean()]) / 4  # K pixels
    exact_box = np.concatenate([centre - [cw / 8, ch / 8], centre + [cw / 8, ch / 8]])
    Kx = crop_cameras(K, exact_box[None], cw, ch, scale=1.0)[0]
    assert np.allclose(Kx[[0, 1], [0, 1]], K4[[0, 1], [0, 1]])
    hit_x, depth_x = _silhouette_and_depth(mesh, Kx, T, cw, ch)
    c0, r0 = int(round(4 * exact_box[0])), int(round(4 * exact_box[1]))
    assert hit_x.sum() > 200 and (~hit_x).sum() > 200
    assert iou(hit_x, hit4[r0:r0 + ch, c0:c0 + cw]) >= 0.995
    m = hit_x & hit4[r0:r0 + ch, c0:c0 + cw]
    assert np.abs(depth_x[m] - depth4[r0:r0 + ch, c0:c0 + cw][m]).max() < 1e-6


# ---------------------------------------------------------------- rotations and update

def test_6d_round_trip_and_gram_schmidt():
    rng = np.random.default_rng(1)
    R = torch.tensor(random_rotations(rng, 100))
    x = matrix_to_rotation_6d(R)
    assert x.shape == (100, 6)
    assert torch.allclose(rotation_6d_to_matrix(x), R, atol=1e-12)
    # any (non-degenerate) 6D vector gives a rotation whose first column is along a1
    y = torch.tensor(rng.normal(size=(7, 5, 6)))
    Ry = rotation_6d_to_matrix(y)
    assert Ry.shape == (7, 5, 3, 3)
    assert torch.allclose(Ry @ Ry.transpose(-1, -2), torch.eye(3, dtype=y.dtype).expand(7, 5, 3, 3), atol=1e-12)
    assert torch.allclose(torch.linalg.det(Ry), torch.ones(7, 5, dtype=y.dtype))
    assert torch.allclose(Ry[..., :, 0], torch.nn.functional.normalize(y[..., :3], dim=-1))


def _random_poses_and_crop_K(rng, B):
    T = np.stack([pose(R, [rng.uniform(-0.1, 0.1), rng.uniform(-0.1, 0.1), rng.uniform(0.3, 1.5)])
                  for R in random_rotations(rng, B)])
    K = np.array([[600.0, 0, 320], [0, 600, 240], [0, 0, 1]])
    boxes = project_boxes(K, T, np.random.default_rng(0).uniform(-0.05, 0.05, (50, 3)))
    return torch.tensor(T), torch.tensor(crop_cameras(K, boxes, 64, 48))


def test_zero_refiner_output_leaves_the_pose_unchanged():
    T, Kc = _random_poses_and_crop_K(np.random.default_rng(2), 16)
    out = torch.zeros(16, 9, dtype=torch.float64)
    assert torch.abs(apply_refiner_update(T, Kc, out) - T).max() < 1e-9


def test_refiner_update_moves_origin_by_crop_pixels_and_scales_depth():
    rng = np.random.default_rng(4)
    T, Kc = _random_poses_and_crop_K(rng, 8)
    out = torch.zeros(8, 9, dtype=torch.float64)
    out[:, 6:8] = torch.tensor(rng.uniform(-5, 5, (8, 2)))
    out[:, 8] = torch.tensor(rng.uniform(-0.2, 0.2, 8))
    out[:, :6] = torch.tensor(rng.normal(scale=0.3, size=(8, 6)))
    T2 = apply_refiner_update(T, Kc, out)

    def origin_px(T):
        p = torch.einsum("bij,bj->bi", Kc, T[:, :3, 3])
        return p[:, :2] / p[:, 2:]

    assert torch.allclose(origin_px(T2) - origin_px(T), out[:, 6:8], atol=1e-9)
    assert torch.allclose(T2[:, 2, 3], T[:, 2, 3] * torch.exp(out[:, 8]))
    dR = rotation_6d_to_matrix(out[:, :6] + torch.tensor([1.0, 0, 0, 0, 1, 0], dtype=torch.float64))
    assert torch.allclose(T2[:, :3, :3], dR @ T[:, :3, :3])
    # differentiable in the network output
    o = out.clone().requires_grad_(True)
    apply_refiner_update(T, Kc, o).sum().backward()
    assert o.grad is not None and torch.all(torch.isfinite(o.grad)) and o.grad.abs().sum() > 0


# ---------------------------------------------------------------- losses

def test_point_matching_loss_zero_at_truth_and_for_a_cylinder_turned_about_its_axis():
    rng = np.random.default_rng(6)
    asset = make_procedural("rod")  # a cylinder, continuous symmetry about z
    info = models_info_entry(asset)
    syms = symmetry_stack(info)
    n_steps = continuous_step_count(info["diameter"])
    # every discrete symmetry (identity and the rod's end-for-end flip) x every axis turn
    assert len(syms) == n_steps * (1 + len(info.get("symmetries_discrete", [])))
    assert np.allclose(syms[0], np.eye(4))
    P = torch.tensor(np.asarray(asset.mesh.vertices))
    B = 6
    T_gt, Kc = _random_poses_and_crop_K(rng, B)
    points = P.expand(B, -1, -1)
    S = torch.tensor(syms).expand(B, -1, -1, -1)
    zero = torch.zeros(B, 9, dtype=torch.float64)
    assert refiner_loss(T_gt, Kc, zero, T_gt, points, S).item() == pytest.approx(0.0, abs=1e-12)

    # the input pose turned about the object's own axis by whole discretisation steps
    k = rng.integers(1, n_steps, B)
    turn = torch.tensor(np.stack([pose(rotz(2 * math.pi * ki / n_steps), [0, 0, 0]) for ki in k]))
    T_in = T_gt @ turn
    assert refiner_loss(T_in, Kc, zero, T_gt, points, S).item() == pytest.approx(0.0, abs=1e-12)
    # ... and by any angle: at most the discretisation's residual (< 1 % of the diameter)
    turn_any = torch.tensor(np.stack([pose(rotz(a), [0, 0, 0]) for a in rng.uniform(0, 6.3, B)]))
    assert refiner_loss(T_gt @ turn_any, Kc, zero, T_gt, points, S).item() < 0.01 * info["diameter"] / 1000
    # without the symmetries that turn costs; and a turn about x costs even with them
    assert refiner_loss(T_in, Kc, zero, T_gt, points, None).item() > 1e-4
    tilt = torch.tensor(np.stack([pose(rotz(0.3)[[2, 0, 1]][:, [2, 0, 1]], [0, 0, 0])] * B))  # about x
    assert refiner_loss(T_gt @ tilt, Kc, zero, T_gt, points, S).item() > 1e-4
    # the wrong translation costs too: each part is scored separately
    out = zero.clone()
    out[:, 6] = 2.0
    assert refiner_loss(T_gt, Kc, out, T_gt, points, S).item() > 1e-5
    out = zero.clone()
    out[:, 8] = 0.05
    assert refiner_loss(T_gt, Kc, out, T_gt, points, S).item() > 1e-5


def test_point_matching_loss_per_object_symmetry_lists_and_gradient():
    rng = np.random.default_rng(8)
    nut = make_procedural("hex_nut")
    bracket = make_procedural("bracket")
    syms = [symmetry_stack(models_info_entry(a)) for a in (nut, bracket)]
    assert pad_symmetries(syms).shape[1] == max(len(s) for s in syms)
    T_gt, Kc = _random_poses_and_crop_K(rng, 2)
    points = torch.tensor(np.stack([trimesh.sample.sample_surface(a.mesh, 200, seed=0)[0] for a in (nut, bracket)]))
    out = torch.tensor(rng.normal(scale=0.05, size=(2, 9)), requires_grad=True)
    loss = refiner_loss(T_gt, Kc, out, T_gt, points, syms)
    assert loss.item() > 0
    loss.backward()
    assert out.grad.abs().sum() > 0


def test_symmetry_search_in_chunks_equals_the_full_minimum():
    rng = np.random.default_rng(9)
    asset = make_procedural("hex_nut")
    syms = torch.tensor(symmetry_stack(models_info_entry(asset)))
    B = 4
    T_gt, _ = _random_poses_and_crop_K(rng, B)
    R_pred = torch.tensor(random_rotations(rng, B))
    t_pred = T_gt[:, :3, 3] + torch.tensor(rng.normal(scale=0.01, size=(B, 3)))
    points = torch.tensor(trimesh.sample.sample_surface(asset.mesh, 100, seed=1)[0]).expand(B, -1, -1)
    S = syms.expand(B, -1, -1, -1)
    # brute force: every equivalent truth at once
    T_sym = T_gt[:, None] @ S
    gt = torch.einsum("bsij,bnj->bsni", T_sym[..., :3, :3], points) + T_sym[..., None, :3, 3]
    pred = torch.einsum("bij,bnj->bni", R_pred, points) + t_pred[:, None]
    brute = (gt - pred[:, None]).abs().mean(dim=(-1, -2)).min(dim=1).values
    for chunk in (1, 7 * B * 100 * 3, 1 << 23):
        got = symmetric_point_distance(R_pred, t_pred, T_gt, points, S, chunk_elements=chunk)
        assert torch.allclose(got, brute, rtol=0, atol=1e-15)
    # the truths made once (as a training step does for its 3 parts x 3 iterations) give the same
    truths = symmetric_truths(T_gt, points, S)
    assert torch.allclose(truths, gt, rtol=0, atol=1e-15)
    got = symmetric_point_distance(R_pred, t_pred, T_gt, points, S, truths=truths)
    assert torch.allclose(got, brute, rtol=0, atol=1e-15)
    with pytest.raises(ValueError, match="truths: expected"):
        symmetric_point_distance(R_pred, t_pred, T_gt, points, S, truths=truths[:, :5])


def test_refiner_loss_scale_divides_each_sample_by_its_own_scale():
    from nerfpose.pose.losses import disentangled_point_matching

    rng = np.random.default_rng(3)
    B = 3
    T_gt = np.tile(np.eye(4), (B, 1, 1))
    T_gt[:, :3, 3] = [[0.0, 0.0, 0.4], [0.05, -0.02, 0.3], [-0.03, 0.01, 0.5]]
    T_in = torch.as_tensor(T_gt.copy())
    T_in[:, :3, 3] += torch.as_tensor(rng.normal(0, 0.01, (B, 3)))
    T_gt = torch.as_tensor(T_gt)
    K = torch.as_tensor(np.tile([[80.0, 0, 32], [0, 80.0, 24], [0, 0, 1]], (B, 1, 1)))
    out = torch.as_tensor(rng.normal(0, 0.05, (B, 9)))
    pts = torch.as_tensor(rng.normal(0, 0.02, (B, 50, 3)))
    scale = torch.tensor([0.016, 0.06, 0.2], dtype=torch.float64)
    parts = disentangled_point_matching(T_in, K, out, T_gt, pts, None)
    per = parts["rotation"] + parts["xy"] + parts["depth"]
    assert refiner_loss(T_in, K, out, T_gt, pts, None).item() == pytest.approx(per.mean().item(), rel=1e-12)
    assert refiner_loss(T_in, K, out, T_gt, pts, None, scale).item() == pytest.approx((per / scale).mean().item(), rel=1e-12)
    with pytest.raises(ValueError, match="scale"):
        refiner_loss(T_in, K, out, T_gt, pts, None, torch.tensor([1.0, 0.0, 1.0], dtype=torch.float64))
    # the rotation weight multiplies the rotation part alone
    weighted = (4.0 * parts["rotation"] + parts["xy"] + parts["depth"]) / scale
    assert refiner_loss(T_in, K, out, T_gt, pts, None, scale, rotation_weight=4.0).item() == pytest.approx(
        weighted.mean().item(), rel=1e-12)
    with pytest.raises(ValueError, match="rotation_weight"):
        refiner_loss(T_in, K, out, T_gt, pts, None, scale, rotation_weight=0.0)
    # balanced: the rotation part in each sample's scale, translation in a shared one
    tscale = torch.full((B,), 0.09, dtype=torch.float64)
    balanced = parts["rotation"] / scale + (parts["xy"] + parts["depth"]) / tscale
    assert refiner_loss(T_in, K, out, T_gt, pts, None, scale, translation_scale=tscale).item() == pytest.approx(
        balanced.mean().item(), rel=1e-12)
    with pytest.raises(ValueError, match="translation_scale"):
        refiner_loss(T_in, K, out, T_gt, pts, None, scale, translation_scale=tscale[:2])


def test_clip_boxes_cuts_boxes_to_the_image_and_keeps_slivers_whole():
    from nerfpose.pose.crops import clip_boxes

    boxes = np.array([[10.0, 20.0, 40.0, 60.0],     # inside: as it is
                      [-30.0, 10.0, 50.0, 140.0],   # leaves left and bottom: cut to the image
                      [125.0, -5.0, 180.0, 30.0],   # 3 px of it inside: kept whole
                      [-20.0, -20.0, 200.0, 200.0]])  # larger than the image: the image
    out = clip_boxes(boxes, 128, 128)
    np.testing.assert_array_equal(out, [[10.0, 20.0, 40.0, 60.0], [0.0, 10.0, 50.0, 128.0],
                                        [125.0, -5.0, 180.0, 30.0], [0.0, 0.0, 128.0, 128.0]])
    assert out is not boxes and boxes[1, 0] == -30.0
