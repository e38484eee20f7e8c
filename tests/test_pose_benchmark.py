"""benchmarks/pose.py's error arithmetic: the signed depth error's sign, the split of the final
depth error into each image's offset and each draw's scatter, and the split of the draws by where
the target's missing part is (and the whole-object box it reads from the smoke build)."""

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


def test_visibility_groups_name_where_the_missing_part_is():
    assert pose.visibility_group(0.95, cut=False) == "visible"
    assert pose.visibility_group(0.90, cut=False) == "visible"      # the threshold is visible
    assert pose.visibility_group(0.50, cut=True) == "cut"
    assert pose.visibility_group(0.50, cut=False) == "hidden"
    assert pose.visibility_group(0.97, cut=True) == "edge"
    assert pose.visibility_group(0.85, cut=False, visible_min=0.8) == "visible"


def test_a_box_leaves_the_image_only_beyond_its_pixels():
    W, H = 128, 96
    assert not pose.box_leaves_image(np.array([0.0, 0.0, 128.0, 96.0]), W, H)   # the whole image
    assert pose.box_leaves_image(np.array([-1.0, 10.0, 40.0, 50.0]), W, H)
    assert pose.box_leaves_image(np.array([10.0, 10.0, 40.0, 97.0]), W, H)
    assert pose.box_leaves_image(np.array([100.0, 10.0, 129.0, 50.0]), W, H)
    assert not pose.box_leaves_image(None, W, H)                              # no bbox_obj recorded


def _vis_row(obj, scene, im, visib, cut, start, last):
    return {"obj_id": obj, "scene_id": scene, "im_id": im, "visib_fract": visib, "cut": cut,
            "errors": [[*start, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0], [*last, 0.0, 0.0]]}


def test_visibility_split_takes_each_groups_medians_from_its_first_and_last_errors():
    families = {1: "glass", 2: "metal"}
    rows = [_vis_row(1, 0, 0, 1.0, False, (10.0, 1.0), (2.0, 0.2)),
            _vis_row(1, 0, 0, 1.0, False, (20.0, 3.0), (4.0, 0.4)),
            _vis_row(1, 0, 1, 0.5, True, (15.0, 2.0), (12.0, 1.5)),
            _vis_row(2, 1, 0, 0.6, False, (30.0, 1.0), (25.0, 0.9)),
            _vis_row(2, 1, 1, 0.95, True, (8.0, 1.0), (2.0, 0.3))]
    vis = pose.visibility_split(rows, families)
    assert list(vis) == ["glass", "metal"] and list(vis["glass"]) == ["visible", "cut"]
    assert vis["glass"]["visible"] == {"draws": 2, "instances": 1, "start": [15.0, 2.0], "last": [3.0, 0.3]}
    assert vis["glass"]["cut"] == {"draws": 1, "instances": 1, "start": [15.0, 2.0], "last": [12.0, 1.5]}
    assert list(vis["metal"]) == ["hidden", "edge"]
    assert vis["metal"]["hidden"]["last"] == [25.0, 0.9]
    md = pose.markdown({"dataset": "d", "split": "test", "device": "cpu", "threads": 1, "coarse": None,
                        "refiner": "r", "families": {"1": "glass", "2": "metal"}, "training": [],
                        "renderers": {"mesh": {"refiner_alone": {"visibility": vis}}}})
    assert "| mesh | glass | cut | 1 (1) | 15.00 / 2.000 | 12.00 / 1.500 | 0.80 / 0.75 | - |" in md
    rows[2]["border_px"] = [1.0, 2.0, 3.0, -1.0]
    rows.append({**_vis_row(1, 0, 2, 0.4, True, (15.0, 2.0), (12.0, 1.5)), "border_px": [0.0, 0.0, -1.0, 5.0]})
    vis = pose.visibility_split(rows, families)
    assert vis["glass"]["cut"]["inward_px"] == 1.0 and "inward_px" not in vis["glass"]["visible"]


def test_border_offsets_resolve_the_projected_origin_on_the_borders_inward_normal():
    W, H = 128, 96
    assert pose.inward_normal(np.array([10.0, 10.0, 40.0, 50.0]), W, H) is None
    np.testing.assert_allclose(pose.inward_normal(np.array([-5.0, 10.0, 40.0, 50.0]), W, H), [1.0, 0.0])
    np.testing.assert_allclose(pose.inward_normal(np.array([100.0, 10.0, 130.0, 100.0]), W, H),
                               np.array([-2.0, -4.0]) / np.sqrt(20.0))  # right by 2, bottom by 4
    K = np.array([[100.0, 0.0, 64.0], [0.0, 100.0, 48.0], [0.0, 0.0, 1.0]])
    T_gt = np.eye(4)
    T_gt[:3, 3] = [-0.3, 0.0, 0.5]            # projects to x = 4 px, by the left border
    T = T_gt.copy()
    T[:3, 3] = [-0.3 + 0.01, 0.005, 0.5]      # 2 px right (into the image), 1 px down
    into, along = pose.border_offsets(T, T_gt, K, np.array([1.0, 0.0]))
    assert abs(into - 2.0) < 1e-9 and abs(along - 1.0) < 1e-9


def test_ground_truth_records_carry_the_whole_box_which_holds_the_visible_one(smoke_build):
    """The split's cut flag reads ``bbox_obj``: it must be the whole projected box, the visible
    box inside it, and the same box where all of the object is visible inside the image."""
    import json

    from PIL import Image

    from nerfpose.pose.detections import load_split_images

    checked, cut = 0, 0
    for split in ("train_pbr", "test"):
        for (sid, iid), rec in load_split_images(smoke_build, split).items():
            info = json.loads((smoke_build / split / f"{sid:06d}" / "scene_gt_info.json").read_text())[str(iid)]
            W, H = Image.open(rec.rgb_path).size
            for g, raw in zip(rec.gt, info):
                if raw["px_count_visib"] == 0:
                    assert g.box_obj is None
                    continue
                x, y, w, h = raw["bbox_obj"]
                np.testing.assert_array_equal(g.box_obj, [x, y, x + w + 1, y + h + 1])
                assert np.all(g.box_obj[:2] <= g.box_visib[:2]) and np.all(g.box_obj[2:] >= g.box_visib[2:])
                if raw["px_count_visib"] == raw["px_count_all"]:
                    np.testing.assert_array_equal(g.box_obj, g.box_visib)
                if pose.box_leaves_image(g.box_obj, W, H):
                    # the visible box stays inside the image, and the border hid part of the object
                    assert not pose.box_leaves_image(g.box_visib, W, H)
                    assert raw["px_count_visib"] < raw["px_count_all"]
                    cut += 1
                checked += 1
    assert checked > 0 and cut > 0   # the smoke build's training scenes hold a target cut by the border


def test_pose_compare_gives_the_paired_mean_difference_per_family():
    compare = load_benchmark("pose_compare")
    families = {1: "glass", 2: "metal"}
    rng = np.random.default_rng(0)
    base, other = [], []
    for inst in range(6):
        for _ in range(4):
            obj = 1 + inst % 2
            e = [float(v) for v in rng.uniform(1, 10, 2)]
            row = {"scene_id": inst, "im_id": 0, "obj_id": obj}
            base.append({**row, "errors": [[20.0, 2.0], e]})
            # glass 1 degree and 0.1 cm better on every draw, metal unchanged
            other.append({**row, "errors": [[20.0, 2.0], [e[0] - (obj == 1), e[1] - 0.1 * (obj == 1)]]})
    res = compare.paired_differences(base, other, families)
    assert res["glass"]["instances"] == res["metal"]["instances"] == 3
    np.testing.assert_allclose(res["glass"]["rot_deg"], [-1, -1, -1], atol=1e-9)
    np.testing.assert_allclose(res["glass"]["trans_cm"], [-0.1, -0.1, -0.1], atol=1e-9)
    np.testing.assert_allclose(res["metal"]["rot_deg"], [0, 0, 0], atol=1e-9)
    with pytest.raises(ValueError, match="different draws"):
        compare.paired_differences(base, other[1:] + other[:1], families)
