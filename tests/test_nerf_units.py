"""NeRF building blocks against straightforward references (no training, a few seconds)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from nerfpose.geometry import intrinsics_from_fov, invert_pose, look_at, pixel_rays
from nerfpose.nerf.config import HashGridConfig, NerfConfig, default_config
from nerfpose.nerf.encoding import HashEncoding, spherical_harmonics, trunc_exp
from nerfpose.nerf.metrics import psnr, ssim
from nerfpose.nerf.model import NerfModel
from nerfpose.nerf.optim import NerfOptimizer
from nerfpose.nerf.renderer import NerfRenderer, camera_rays, subpixel_offsets
from nerfpose.nerf.rendering import PackedSamples, composite, ray_box


def reference_encoding(enc: HashEncoding, table: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    """The hash encoding written level by level and corner by corner, uint32 hash in int64."""
    T = enc.table_size
    out = []
    for lvl, r in enumerate(enc.resolutions):
        xs = x.clamp(0, 1 - 1e-6) * r
        x0 = xs.floor().long()
        f = xs - x0
        acc = 0
        for c in range(8):
            dx, dy, dz = c & 1, (c >> 1) & 1, (c >> 2) & 1
            cx, cy, cz = x0[:, 0] + dx, x0[:, 1] + dy, x0[:, 2] + dz
            if (r + 1) ** 3 <= T:
                idx = cx + cy * (r + 1) + cz * (r + 1) ** 2
            else:
                idx = ((cx * 1) ^ (cy * 2654435761) ^ (cz * 805459861)) & 0xFFFFFFFF
                idx = idx % T
            w = (f[:, 0] if dx else 1 - f[:, 0]) * (f[:, 1] if dy else 1 - f[:, 1]) * (f[:, 2] if dz else 1 - f[:, 2])
            acc = acc + w[:, None] * table[enc.level_offsets[lvl] + idx]
        out.append(acc)
    return torch.cat(out, -1)


def test_hash_encoding_matches_reference_values_and_gradients():
    torch.manual_seed(0)
    enc = HashEncoding(HashGridConfig(levels=6, features_per_level=2, log2_table_size=12, base_resolution=4, max_resolution=300, init_scale=1.0))
    assert any((r + 1) ** 3 <= 4096 for r in enc.resolutions) and any((r + 1) ** 3 > 4096 for r in enc.resolutions)
    x = torch.rand(500, 3)
    x[0] = torch.tensor([1.0, 0.0, 0.999999])  # the box's faces
    g_out = torch.randn(500, 12)
    (enc(x) * g_out).sum().backward()
    table = enc.table.detach().clone().requires_grad_(True)
    ref = reference_encoding(enc, table, x)
    torch.testing.assert_close(enc(x).detach(), ref.detach(), atol=1e-5, rtol=1e-5)
    (ref * g_out).sum().backward()
    torch.testing.assert_close(enc.table.grad, table.grad, atol=1e-4, rtol=1e-4)


def test_trunc_exp_is_finite():
    x = torch.tensor([-100.0, 0.0, 10.0, 100.0, 1e4], requires_grad=True)
    y = trunc_exp(x)
    y.sum().backward()
    y = y.detach()
    assert torch.isfinite(y).all() and torch.isfinite(x.grad).all()
    assert y[1] == 1.0 and float(y[-1]) == pytest.approx(math.exp(15.0), rel=1e-5)
    assert (x.grad > 0).all()  # never a dead gradient: densities can always come back down


def test_spherical_harmonics_are_orthonormal():
    # Monte Carlo check of <Y_i, Y_j> over the sphere = delta_ij / (4 pi) * 4 pi
    g = torch.Generator().manual_seed(0)
    d = torch.nn.functional.normalize(torch.randn(200000, 3, generator=g, dtype=torch.float64), dim=-1)
    Y = spherical_harmonics(d, 4)
    gram = (Y.T @ Y) / d.shape[0] * 4 * math.pi
    torch.testing.assert_close(gram, torch.eye(16, dtype=torch.float64), atol=0.03, rtol=0)


def test_ray_box():
    lo, hi = torch.tensor([-1.0, -1, -1]), torch.tensor([1.0, 1, 1])
    o = torch.tensor([[-3.0, 0, 0], [0, 0, 0], [-3.0, 5, 0]])
    d = torch.tensor([[1.0, 0, 0], [0, 0, 1], [1.0, 0, 0]])
    t0, t1 = ray_box(o, d, lo, hi)
    assert t0.tolist()[:2] == [2.0, 0.0] and t1.tolist()[:2] == [4.0, 1.0]
    assert t1[2] <= t0[2]  # a miss


def test_composite_matches_the_quadrature():
    # ray 0: samples at columns 0, 2, 3 (column 1 skipped as empty); ray 1: one sample; ray 2: none
    s = PackedSamples(ray=torch.tensor([0, 0, 0, 1]), k=torch.tensor([0, 2, 3, 5]), t=torch.tensor([1.0, 2.0, 3.0, 4.0]),
                      x=torch.zeros(4, 3), n_rays=3, K=6)
    sd = torch.tensor([0.5, 1.0, 2.0, 0.3])
    rgb = torch.tensor([[1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0], [1.0, 1.0, 1.0]])
    out = composite(sd, rgb, s)
    a = 1 - np.exp(-np.array([0.5, 1.0, 2.0]))
    T = np.array([1.0, 1 - a[0], (1 - a[0]) * (1 - a[1])])
    w = T * a
    np.testing.assert_allclose(out["rgb"][0].numpy(), w, rtol=1e-6)
    np.testing.assert_allclose(out["alpha"].numpy(), [w.sum(), 1 - np.exp(-0.3), 0.0], rtol=1e-6)
    np.testing.assert_allclose(out["t"][0].numpy(), (w * [1, 2, 3]).sum(), rtol=1e-6)


def test_camera_rays_follow_the_pixel_convention():
    K = intrinsics_from_fov(40, 30, 50.0)
    T = look_at(np.array([0.3, -0.2, 0.1]), np.zeros(3))
    o, d, z_per_t = camera_rays(K, T, 40, 30)
    o2, d2 = pixel_rays(K, T, 40, 30)
    np.testing.assert_allclose(d, d2.reshape(-1, 3), atol=1e-12)
    np.testing.assert_allclose(o, o2.reshape(-1, 3), atol=1e-12)
    np.testing.assert_allclose(z_per_t, d @ T[:3, 2], atol=1e-12)  # planar depth per metre of ray
    np.testing.assert_allclose(subpixel_offsets(4), [[0.25, 0.25], [0.75, 0.25], [0.25, 0.75], [0.75, 0.75]])
    assert subpixel_offsets(3).shape == (3, 2) and (subpixel_offsets(3) < 1).all()


def _dense_model(bias: float = 3.0, steps: int = 64) -> NerfModel:
    """An untrained model whose density is about exp(bias) per box diagonal everywhere."""
    cfg = default_config("object")
    cfg.field.grid = HashGridConfig(levels=4, features_per_level=2, log2_table_size=10, max_resolution=32, init_scale=0.5)
    cfg.render.steps_per_diagonal = steps
    cfg.render.march_chunk = 7
    box = torch.tensor([[-0.05, -0.04, -0.03], [0.05, 0.04, 0.03]])
    m = NerfModel(cfg, box, box, seed=1)
    with torch.no_grad():
        m.field.density_net[-1].bias[0] = bias
    return m.eval()


def _rays(n: int = 300, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    target = (torch.rand(n, 3, generator=g) - 0.5) * 0.06
    o = torch.nn.functional.normalize(torch.randn(n, 3, generator=g), dim=-1) * 0.2
    return o, torch.nn.functional.normalize(target - o, dim=-1)


def test_chunked_march_equals_one_pass():
    m = _dense_model(bias=2.0)
    o, d = _rays()
    with torch.no_grad():
        one = m.render_rays(o, d, early_stop=False)
        m.cfg.render.early_stop_transmittance = 0.0  # march chunk by chunk, never stop
        chunked = m.render_rays(o, d, early_stop=True)
    for k in ("rgb", "alpha", "t"):
        torch.testing.assert_close(one[k], chunked[k], atol=1e-5, rtol=1e-5)
    assert torch.equal(one["samples"], chunked["samples"])
    assert one["alpha"].max() > 0.5


def test_early_termination_skips_samples_behind_opaque_content():
    m = _dense_model(bias=6.0)  # opaque after a few steps
    o, d = _rays()
    with torch.no_grad():
        full = m.render_rays(o, d, use_occupancy=False, early_stop=False)
        fast = m.render_rays(o, d)
    hit = full["alpha"] > 0
    assert fast["samples"][hit].float().mean() < 0.3 * full["samples"][hit].float().mean()
    torch.testing.assert_close(fast["rgb"], full["rgb"], atol=2e-3, rtol=0)
    torch.testing.assert_close(m.uniform_samples_per_ray(o, d), full["samples"])


def test_renderer_contract():
    m = _dense_model(bias=3.0)
    r = NerfRenderer(m, samples_per_pixel=4)
    K = intrinsics_from_fov(24, 18, 45.0)
    T_cam_obj = invert_pose(look_at(np.array([0.0, -0.25, 0.1]), np.zeros(3)))
    out = r(K, T_cam_obj, 24, 18)
    assert out["rgb"].shape == (18, 24, 3) and out["alpha"].shape == (18, 24) and out["depth"].shape == (18, 24)
    assert all(v.dtype == np.float32 for v in out.values())
    assert 0 <= out["alpha"].min() and out["alpha"].max() <= 1 and out["alpha"].max() > 0.5
    assert (out["rgb"] <= out["alpha"][..., None] + 1e-5).all()  # premultiplied
    seen = out["alpha"] > 0.5
    # planar depth of what is seen lies between the box's nearest and farthest points
    assert (out["depth"][seen] > 0.25 - 0.08).all() and (out["depth"][seen] < 0.27 + 0.08).all()
    assert (out["depth"][out["alpha"] < m.cfg.render.depth_min_alpha] == 0).all()


def test_optimizer_schedule_and_config_round_trip():
    cfg = default_config("room")
    assert NerfConfig.from_dict(cfg.to_dict()) == cfg
    m = _dense_model()
    opt = NerfOptimizer(m.field, lr=1e-2, final_factor=0.1)
    assert opt.lr_at(0.0) == pytest.approx(1e-2) and opt.lr_at(1.0) == pytest.approx(1e-3) and opt.lr_at(0.5) == pytest.approx(1e-2 * 0.1**0.5)


def test_masked_metrics():
    rng = np.random.default_rng(0)
    a = rng.random((20, 30, 3))
    m = np.zeros((20, 30), bool)
    m[5:15, 5:25] = True
    b = a.copy()
    b[~m] = 0.0  # differences outside the mask do not count
    assert psnr(a, b, m) == float("inf")
    assert psnr(a, a + 0.1, m) == pytest.approx(20.0)
    assert ssim(a, b, m) == pytest.approx(1.0)
    assert ssim(a, a * 0.5, m) < 0.95


def test_device_rule_refuses_devices_this_machine_lacks():
    """One rule for the NeRF and pose stages: a named device must exist here, else one clear error
    (torch's own came later, as a traceback from deep inside a .to() call)."""
    import torch

    from nerfpose.nerf.checkpoint import resolve_device
    from nerfpose.pose.checkpoint import resolve_device as pose_device
    from nerfpose.pose.errors import PoseInputError

    assert resolve_device("cpu") == torch.device("cpu")
    assert resolve_device("auto").type == ("cuda" if torch.cuda.is_available() else "cpu")
    with pytest.raises(ValueError, match="device 'tpu': expected auto, cpu, cuda or cuda:N"):
        resolve_device("tpu")
    with pytest.raises(ValueError, match="device 'cuda:99'"):  # no machine here has 100 GPUs
        resolve_device("cuda:99")
    with pytest.raises(PoseInputError, match="--device 'cuda:99'"):
        pose_device("cuda:99")
