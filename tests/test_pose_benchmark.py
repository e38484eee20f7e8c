"""benchmarks/pose.py's error arithmetic: the signed depth error's sign, and the split of the
final depth error into each image's offset and each draw's scatter. Pure numbers, no renderer."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import load_benchmark

pose = load_benchmark("pose")


def _row(obj, scene, im, dz_final):
    # one draw, errors after iterations 0 and 1: (rot, trans, |dz|, dz)
    return {"obj_id": obj, "scene_id": scene, "im_id": im,
            "errors": [[10.0, 2.0, 2.0, 2.0], [1.0, abs(dz_final), abs(dz_final), dz_final]]}


def test_signed_depth_error_is_positive_too_far_and_taken_at_the_nearest_symmetric_copy():
    T_gt = np.eye(4)
    T_gt[:3, 3] = [0.01, 0.0, 0.40]
    T = T_gt.copy()
    T[2, 3] += 0.012                      # 1.2 cm too far
    rot, trans, abs_dz, dz = pose._errors(T, T_gt, np.eye(4)[None])
    assert (rot, trans, abs_dz, dz) == pytest.approx((0.0, 1.2, 1.2, 1.2))
    T[2, 3] -= 0.02                       # 0.8 cm too near
    assert pose._errors(T, T_gt, np.eye(4)[None])[3] == pytest.approx(-0.8)
    # a symmetry whose copy sits 2 cm further along the camera axis: the estimate turned by it
    # is measured against that copy, so its depth error is 0, not 2 cm
    S = np.eye(4)
    S[:3, :3] = np.diag([-1.0, -1.0, 1.0])   # half turn about the model z axis
    S[2, 3] = 0.02
    syms = np.stack([np.eye(4), S])
    T_sym = T_gt @ S
    assert pose._errors(T_sym, T_gt, syms) == pytest.approx((0.0, 0.0, 0.0, 0.0), abs=1e-6)


def test_fixed_point_split_separates_each_images_offset_from_the_draws_scatter():
    # object 1: two images whose draws end at +1 and -2 cm, each draw 0.1 cm either side
    rows = [_row(1, 0, 0, 1.1), _row(1, 0, 0, 0.9), _row(1, 0, 1, -1.9), _row(1, 0, 1, -2.1)]
    # object 2: one image, draws scattered about 0 with no offset
    rows += [_row(2, 3, 0, 0.5), _row(2, 3, 0, -0.5)]
    fp = pose.fixed_point_split(rows)
    assert fp["1"]["instances"] == 2 and fp["1"]["draws"] == 4
    assert fp["1"]["image_offset_cm"] == pytest.approx(1.5)      # median of |+1|, |-2|
    assert fp["1"]["draw_scatter_cm"] == pytest.approx(0.1)
    # offsets' variance 2.25 of the total 2.26
    assert fp["1"]["image_share"] == pytest.approx(2.25 / 2.26, abs=1e-3)
    assert fp["2"] == {"instances": 1, "draws": 2, "image_offset_cm": 0.0, "draw_scatter_cm": 0.5, "image_share": 0.0}
    # an earlier iteration is read when asked: there every draw is at +2 cm, no spread at all
    assert pose.fixed_point_split(rows, iteration=0)["1"]["image_share"] == 1.0



def _about(axis: int, deg: float) -> np.ndarray:
    c, s = np.cos(np.radians(deg)), np.sin(np.radians(deg))
    i, j = [k for k in range(3) if k != axis]
    R = np.eye(3)
    R[i, i], R[i, j], R[j, i], R[j, j] = c, -s, s, c
    return R


def test_fixed_point_split_of_the_rotation_error():
    # image A: draws end 4 and 6 deg about z off (mean 5, each 1 from it); image B: both 2 deg about x
    rows = []
    for im, R in [(0, _about(2, 4.0)), (0, _about(2, 6.0)), (1, _about(0, -2.0)), (1, _about(0, -2.0))]:
        rows.append({**_row(1, 0, im, 0.0), "rot_error": R.ravel().tolist()})
    fp = pose.fixed_point_split(rows)["1"]
    assert fp["rot_offset_deg"] == pytest.approx(3.5, abs=1e-3)   # median of 5 and 2
    assert fp["rot_scatter_deg"] == pytest.approx(0.5, abs=1e-3)   # median of 1, 1, 0, 0
    # rows without it (an older JSON) give the depth split alone
    assert "rot_offset_deg" not in pose.fixed_point_split([_row(1, 0, 0, 0.1)])["1"]


def test_error_rotation_is_taken_at_the_nearest_symmetric_copy():
    T_gt = np.eye(4)
    T_gt[:3, :3] = _about(1, 30.0)
    T_gt[2, 3] = 0.3
    S = np.eye(4)
    S[:3, :3] = _about(2, 180.0)             # a half turn about the model's z axis
    T = T_gt @ S
    T[:3, :3] = _about(0, 3.0) @ T[:3, :3]   # 3 deg off that copy, about the camera's x axis
    E = pose._error_rotation(T, T_gt, np.stack([np.eye(4), S]))
    np.testing.assert_allclose(E, _about(0, 3.0), atol=1e-9)
    assert pose._angle_deg(E) == pytest.approx(pose._errors(T, T_gt, np.stack([np.eye(4), S]))[0])
