"""Online augmentation of the observed images (nerfpose/pose/augment.py)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from nerfpose.pose.augment import AugmentConfig, augment_images, occlude_images, truncate_images


def _images(n=4, h=24, w=32, seed=0):
    g = torch.Generator().manual_seed(seed)
    return torch.rand((n, 3, h, w), generator=g)


def _run(cfg, images, seed=7):
    gen = torch.Generator().manual_seed(seed)
    out = augment_images(images, gen, cfg)
    return out, gen.get_state()


def test_default_is_seeded_in_range_and_ops_at_probability_zero_draw_nothing():
    images = _images()
    a, state_a = _run(AugmentConfig(), images)
    b, _ = _run(AugmentConfig(), images)
    assert torch.equal(a, b) and a.shape == images.shape and 0.0 <= a.min() and a.max() <= 1.0
    assert not torch.equal(a, images)  # something was applied to some image
    # the strong-only operations with probability 0 (other ranges) leave output and stream as they were:
    # runs saved before they existed resume drawing the same numbers
    c, state_c = _run(AugmentConfig(hue=(0.2, 0.3), noise_sigma=(0.5, 0.6), saturation=(0.0, 0.1)), images)
    assert torch.equal(a, c) and torch.equal(state_a, state_c)


def test_strong_adds_colour_shifts_and_noise():
    flat = torch.zeros((8, 3, 16, 16))
    flat[:, 0] = 0.8  # a flat red image: brightness/contrast/sharpness/blur keep it hue-pure, grey-free
    flat[:, 1] = 0.2
    flat[:, 2] = 0.2
    cfg = AugmentConfig(brightness_p=0, contrast_p=0, sharpness_p=0, blur_p=0, hue_p=1.0, hue=(0.1, 0.1))
    out, _ = _run(cfg, flat)
    # a tenth of the hue circle from red is orange: green rises, blue stays lowest
    assert torch.all(out[:, 1] > flat[:, 1] + 0.1) and torch.allclose(out[:, 2], flat[:, 2], atol=1e-3)
    noisy, _ = _run(AugmentConfig(brightness_p=0, contrast_p=0, sharpness_p=0, blur_p=0, noise_p=1.0,
                                  noise_sigma=(0.05, 0.05)), flat)
    assert 0.03 < float((noisy - flat).std()) < 0.07
    strong = AugmentConfig.strong()
    assert strong.is_strong and not AugmentConfig().is_strong and strong.brightness == AugmentConfig().brightness


def test_occluding_patch_stays_in_the_box_and_comes_from_another_image():
    images = _images(n=3, h=40, w=50)
    boxes = np.array([[10.0, 5.0, 30.0, 25.0], [0.0, 0.0, 50.0, 40.0], [40.0, 30.0, 50.0, 40.0]])
    cfg = AugmentConfig(occlusion_p=1.0, occlusion_size=(0.3, 0.5))
    out = occlude_images(images, boxes, torch.Generator().manual_seed(3), cfg)
    assert out.shape == images.shape and torch.equal(images, _images(n=3, h=40, w=50))  # input untouched
    for i, (x0, y0, x1, y1) in enumerate(boxes):
        changed = (out[i] != images[i]).any(0)
        assert changed.any(), f"image {i}: no patch"
        rows, cols = np.nonzero(changed.numpy())
        # the patch is centred inside the box and at most half its side: it stays within a quarter-box margin
        mx, my = 0.25 * (x1 - x0) + 1, 0.25 * (y1 - y0) + 1
        assert cols.min() >= x0 - mx and cols.max() < x1 + mx and rows.min() >= y0 - my and rows.max() < y1 + my
        # every changed pixel holds another image's pixel at the same place
        others = [j for j in range(3) if j != i]
        assert any(torch.equal(out[i][:, changed], images[j][:, changed]) for j in others)
    assert occlude_images(images, boxes, torch.Generator(), AugmentConfig()) is images  # off by default


def test_truncation_zeroes_the_image_beyond_a_line_through_the_box():
    images = _images(n=40, h=40, w=50) + 0.01  # no pixel is 0 before the cut
    boxes = np.array([[10.0, 5.0, 30.0, 25.0], [0.0, 0.0, 50.0, 40.0], [35.0, 20.0, 50.0, 40.0], [5.0, 8.0, 45.0, 36.0]] * 10)
    out = truncate_images(images, boxes, np.random.default_rng(5), 1.0, (0.2, 0.7))
    assert out.shape == images.shape and bool((images > 0).all())  # input untouched
    sides = set()
    for i, (x0, y0, x1, y1) in enumerate(boxes):
        zero = (out[i] == 0).all(0).numpy()
        assert zero.any(), f"image {i}: not cut"
        assert torch.equal(out[i][:, ~torch.from_numpy(zero)], images[i][:, ~torch.from_numpy(zero)])  # the rest as it was
        cols, rows = np.nonzero(zero.all(0))[0], np.nonzero(zero.all(1))[0]
        if len(cols):  # a band of whole columns from the left or right side
            assert zero.sum() == len(cols) * 40 and np.array_equal(cols, np.arange(cols[0], cols[-1] + 1))
            if cols[0] == 0:
                sides.add("left")
                f = (cols[-1] + 1 - x0) / (x1 - x0)
            else:
                assert cols[-1] == 49
                sides.add("right")
                f = (x1 - cols[0]) / (x1 - x0)
            tol = 0.5 / (x1 - x0)
        else:  # whole rows from the top or bottom
            assert zero.sum() == len(rows) * 50 and np.array_equal(rows, np.arange(rows[0], rows[-1] + 1))
            if rows[0] == 0:
                sides.add("top")
                f = (rows[-1] + 1 - y0) / (y1 - y0)
            else:
                assert rows[-1] == 39
                sides.add("bottom")
                f = (y1 - rows[0]) / (y1 - y0)
            tol = 0.5 / (y1 - y0)
        assert 0.2 - tol <= f <= 0.7 + tol, f"image {i}: {f:.3f} of the box cut"
    assert sides == {"left", "right", "top", "bottom"}
    rng = np.random.default_rng(5)
    assert truncate_images(images, boxes, rng, 0.0) is images  # off: nothing drawn
    assert rng.random() == np.random.default_rng(5).random()
    half = truncate_images(images, boxes, np.random.default_rng(6), 0.5)
    cut = [bool((half[i] == 0).all(0).any()) for i in range(len(boxes))]
    assert 8 <= sum(cut) <= 32  # about half of the 40
