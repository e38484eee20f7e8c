"""benchmarks/pose_response.py's measure: a perfect refiner has gain 1 in every part, one that
returns its input has gain 0, and a turn about a body of revolution's own axis needs no
correction. Pure geometry, no renderer and no network."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from conftest import load_benchmark
from nerfpose.pose.samples import symmetry_matrices


pose_response = load_benchmark("pose_response")

AMOUNTS = {"depth": pose_response.DEPTH_RATIOS, "x": pose_response.SHIFTS_M, "y": pose_response.SHIFTS_M}


def ground_truth() -> np.ndarray:
    """An object 0.3 m in front of the camera, off the optical axis, turned."""
    T = np.eye(4)
    T[:3, :3] = pose_response.axis_rotation(0, 30.0) @ pose_response.axis_rotation(1, -50.0)
    T[:3, 3] = [0.04, -0.02, 0.3]
    return T


def test_rotation_vector_of_an_axis_rotation_is_its_angle_on_that_axis():
    for axis in range(3):
        for deg in (-15.0, 7.5, 40.0):
            expected = np.zeros(3)
            expected[axis] = deg
            np.testing.assert_allclose(pose_response.rotation_vector_deg(pose_response.axis_rotation(axis, deg)),
                                       expected, atol=1e-9)


@pytest.mark.parametrize("part", pose_response.PARTS)
def test_a_perfect_refiner_has_gain_one_and_an_idle_one_gain_zero(part):
    T_gt, no_syms = ground_truth(), np.eye(4)[None]
    perfect, idle = [], []
    for amount in AMOUNTS.get(part, pose_response.ANGLES_DEG):
        T0 = pose_response.perturbed(T_gt, part, amount)
        assert not np.allclose(T0, T_gt)
        perfect.append(pose_response.needed_and_applied(T_gt, T0, T_gt, part, no_syms))
        idle.append(pose_response.needed_and_applied(T_gt, T0, T0, part, no_syms))
        need = perfect[-1][0]
        # the needed correction undoes the perturbation, in the part's own coordinate
        if part == "depth":
            assert need == pytest.approx(-amount)
        elif part in ("x", "y"):
            assert need == pytest.approx(-amount / T_gt[2, 3])
        else:
            assert need == pytest.approx(-amount)
    assert pose_response.gains(perfect)["gain"] == pytest.approx(1.0)
    assert pose_response.gains(idle)["gain"] == pytest.approx(0.0)


def test_a_turn_about_a_body_of_revolution_axis_needs_nothing():
    # object axis (model z) along the camera's optical axis: a camera-z turn spins it about itself
    T_gt = np.eye(4)
    T_gt[:3, 3] = [0.0, 0.0, 0.3]
    cylinder = symmetry_matrices({"diameter": 50.0, "symmetries_continuous": [{"axis": [0, 0, 1], "offset": [0, 0, 0]}]}, 0.01)
    for amount in pose_response.ANGLES_DEG:
        T0 = pose_response.perturbed(T_gt, "rot_z", amount)
        need, applied = pose_response.needed_and_applied(T_gt, T0, T0, "rot_z", cylinder)
        assert abs(need) < 1.0 and applied == pytest.approx(0.0)  # within the discretisation step
        T0_tilted = pose_response.perturbed(T_gt, "rot_x", amount)
        need_x, _ = pose_response.needed_and_applied(T_gt, T0_tilted, T0_tilted, "rot_x", cylinder)
        assert need_x == pytest.approx(-amount, abs=1.0)  # a tilt of the axis still needs undoing


def test_depth_only_refiner_keeps_a_loadable_run_per_milestone(smoke_build, tmp_path):
    """benchmarks/pose_depth_only.py trains a real refiner with only the depth perturbed and keeps
    a copy at each milestone that the pose stage loads as a refiner checkpoint."""
    depth_only = load_benchmark("pose_depth_only")
    from nerfpose.pose.checkpoint import load_pose_checkpoint

    assert depth_only.main(["--dataset", str(smoke_build), "--crop", "32", "24", "--out", str(tmp_path / "run"),
                            "--milestones", "2", "1"]) == 0
    for step in (1, 2):
        ck = load_pose_checkpoint(tmp_path / "run" / f"s{step}", device="cpu", head="refiner")
        assert ck.step == step
        cfg = ck.train_config
        assert (cfg["rot_noise_deg"], cfg["xy_noise_m"], cfg["depth_noise"], cfg["refiner_iterations"]) == (0.0, 0.0, 0.05, 1)


def test_a_refiner_started_from_another_and_its_depth_measured_under_jitter(smoke_build, tmp_path):
    """pose_depth_only.py with --init and rotation/xy noise fine-tunes a real refiner; pose_response.py
    measures that run's depth row alone with the rest of the pose jittered (two draws per ratio)."""
    depth_only = load_benchmark("pose_depth_only")
    from nerfpose.pose.checkpoint import load_pose_checkpoint

    common = ["--dataset", str(smoke_build), "--crop", "32", "24", "--milestones", "1"]
    assert depth_only.main([*common, "--out", str(tmp_path / "first")]) == 0
    assert depth_only.main([*common, "--out", str(tmp_path / "second"), "--init", str(tmp_path / "first" / "s1"),
                            "--rot-noise", "5", "--xy-noise", "0.003", "--lr", "1e-4", "--seed", "2"]) == 0
    cfg = load_pose_checkpoint(tmp_path / "second" / "s1", device="cpu", head="refiner").train_config
    assert (cfg["rot_noise_deg"], cfg["xy_noise_m"], cfg["lr"], cfg["seed"]) == (5.0, 0.003, 1e-4, 2)
    out = tmp_path / "resp.json"
    assert pose_response.main(["--dataset", str(smoke_build), "--refiner", str(tmp_path / "second" / "s1"),
                               "--instances", "2", "--parts", "depth", "--depth-jitter", "5", "0.003",
                               "--out", str(out)]) == 0
    res = json.loads(out.read_text())
    assert res["depth_jitter"] == [5.0, 0.003] and res["objects"]
    for r in res["objects"].values():
        assert set(r) == {"instances", "depth"}
        assert r["depth"]["n"] == r["instances"] * len(pose_response.DEPTH_RATIOS) * pose_response.JITTER_DRAWS
    with pytest.raises(SystemExit):
        pose_response.main(["--dataset", str(smoke_build), "--refiner", str(tmp_path / "second" / "s1"), "--parts", "depht"])


def test_depth_only_resume_continues_exactly_and_obj_ids_restrict_the_samples(smoke_build, tmp_path):
    """pose_depth_only.py --resume continues RUN/live to the later milestones with the weights an
    uninterrupted run reaches; --obj-ids trains on those objects' instances alone."""
    depth_only = load_benchmark("pose_depth_only")
    from nerfpose.pose.checkpoint import load_pose_checkpoint

    common = ["--dataset", str(smoke_build), "--crop", "32", "24", "--obj-ids", "1"]
    assert depth_only.main([*common, "--out", str(tmp_path / "once"), "--milestones", "1", "2"]) == 0
    assert depth_only.main([*common, "--out", str(tmp_path / "legs"), "--milestones", "1"]) == 0
    assert depth_only.main([*common, "--out", str(tmp_path / "legs"), "--milestones", "1", "2", "--resume"]) == 0
    once = load_pose_checkpoint(tmp_path / "once" / "s2", device="cpu", head="refiner")
    legs = load_pose_checkpoint(tmp_path / "legs" / "s2", device="cpu", head="refiner")
    assert once.step == legs.step == 2
    assert once.dataset["obj_ids"] == [1]
    a, b = once.network.state_dict(), legs.network.state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a)
    with pytest.raises(SystemExit):
        depth_only.main([*common, "--out", str(tmp_path / "none"), "--milestones", "1", "--resume"])
