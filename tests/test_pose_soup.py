"""`nerfpose pose soup`: one network whose weights are the mean of several runs' weights.

- the written network's float tensors (weights and batch-norm statistics) are the members' mean,
  its integer counters their maximum, and it loads as a refiner like any run;
- a soup of one network with itself computes exactly what that network computes;
- members that cannot be averaged (another backbone, crop, renderer or border mask), a single member and an
  --out that already holds a checkpoint are one line naming the file, exit 2, nothing written;
- a soup has no training state: `pose train --resume` on it is refused by name.
"""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from nerfpose.cli import main
from nerfpose.pose.checkpoint import load_pose_checkpoint, save_pose_checkpoint
from nerfpose.pose.ensemble import load_refiner_groups
from nerfpose.pose.networks import PoseNetwork

CFG = {"crop_size": [32, 24], "crop_scale": 1.4, "renderer": "mesh", "backbone": "narrow"}


def _member(path: Path, seed: int, cfg: dict = CFG, backbone: str = "narrow") -> Path:
    """A refiner with seeded random weights, head and batch-norm statistics included."""
    torch.manual_seed(seed)
    net = PoseNetwork("refiner", backbone=backbone, render_channels=3)
    with torch.no_grad():
        for name, t in net.state_dict().items():
            if t.is_floating_point():
                t.copy_(torch.rand_like(t) + 0.5 if "running_var" in name else torch.randn_like(t))
            else:
                t.fill_(seed + 1)  # batch-norm's num_batches_tracked
    return save_pose_checkpoint(path, net, None, 100 * seed, cfg).parent


def _soup(out: Path, *members: Path, capsys) -> tuple[int, str]:
    rc = main(["pose", "soup", "--out", str(out), *map(str, members)])
    return rc, capsys.readouterr().err


def test_soup_is_the_mean_of_the_weights(tmp_path, capsys):
    a, b = _member(tmp_path / "a", 1), _member(tmp_path / "b", 2)
    rc, err = _soup(tmp_path / "ab", a, b, capsys=capsys)
    assert rc == 0, err
    wa, wb = (torch.load(p / "checkpoint.pt", weights_only=True)["network"] for p in (a, b))
    soup = load_pose_checkpoint(tmp_path / "ab", device="cpu", head="refiner")
    n_float = 0
    for name, t in soup.network.state_dict().items():
        if t.is_floating_point():
            torch.testing.assert_close(t, (wa[name] + wb[name]) / 2, rtol=0, atol=1e-6)
            n_float += 1
        else:
            assert int(t) == 3 and int(wa[name]) == 2 and int(wb[name]) == 3, name  # the larger counter
    assert n_float > 10
    assert any("running_mean" in k for k in wa)  # the statistics were averaged too
    assert soup.step == 200 and soup.optimizer_state is None
    assert [m["path"] for m in soup.extra["soup"]] == [str(a), str(b)]
    assert load_refiner_groups([tmp_path / "ab"], device="cpu")[0][0].network is not None  # usable as --refiner


def test_a_soup_of_one_network_with_itself_is_that_network(tmp_path, capsys):
    a = _member(tmp_path / "a", 4)
    rc, err = _soup(tmp_path / "aa", a, a, capsys=capsys)
    assert rc == 0, err
    one = load_pose_checkpoint(a, device="cpu").network
    soup = load_pose_checkpoint(tmp_path / "aa", device="cpu").network
    torch.manual_seed(0)
    observed, rendered = torch.rand(2, 3, 24, 32), torch.rand(2, 3, 24, 32)
    with torch.no_grad():
        assert torch.equal(one(observed, rendered), soup(observed, rendered))


@pytest.mark.parametrize("kind", ["backbone", "crop", "renderer", "border_mask", "crop_in_image"])
def test_members_that_cannot_be_averaged_are_refused_by_name(tmp_path, capsys, kind):
    a = _member(tmp_path / "a", 1)
    if kind == "backbone":
        b = _member(tmp_path / "other", 2, backbone="resnet18")
        want = "network"
    elif kind == "crop":
        b = _member(tmp_path / "other", 2, cfg={**CFG, "crop_size": [40, 30]})
        want = "crop_size"
    elif kind == "renderer":
        b = _member(tmp_path / "other", 2, cfg={**CFG, "renderer": "nerf"})
        want = "nerf renders"
    elif kind == "border_mask":  # trained on renders blanked beyond the image border: another input
        b = _member(tmp_path / "other", 2, cfg={**CFG, "border_mask": True})
        want = "border_mask True"
    else:  # cropped about the part of a cut object inside the image: another input
        b = _member(tmp_path / "other", 2, cfg={**CFG, "crop_in_image": True})
        want = "crop_in_image True"
    rc, err = _soup(tmp_path / "soup", a, b, capsys=capsys)
    lines = err.strip().splitlines()
    assert rc == 2 and len(lines) == 1 and "other" in lines[0] and want in lines[0], err
    assert not (tmp_path / "soup").exists()


def test_one_member_an_existing_out_and_a_missing_member_are_refused(tmp_path, capsys):
    a, b = _member(tmp_path / "a", 1), _member(tmp_path / "b", 2)
    rc, err = _soup(tmp_path / "soup", a, capsys=capsys)
    assert rc == 2 and "at least two" in err and not (tmp_path / "soup").exists()
    rc, err = _soup(a, a, b, capsys=capsys)
    assert rc == 2 and str(a) in err and "already holds" in err
    rc, err = _soup(tmp_path / "soup", a, tmp_path / "missing", capsys=capsys)
    assert rc == 2 and "missing" in err and not (tmp_path / "soup").exists()


def test_a_soup_cannot_be_resumed(tmp_path, capsys):
    a, b = _member(tmp_path / "a", 1), _member(tmp_path / "b", 2)
    assert _soup(tmp_path / "ab", a, b, capsys=capsys)[0] == 0
    rc = main(["pose", "train", "--dataset", str(tmp_path / "no_dataset"), "--stage", "refiner", "--renderer", "mesh",
               "--out", str(tmp_path / "ab"), "--resume", "--steps", "1"])
    err = capsys.readouterr().err
    assert rc == 2 and "training state" in err and "--init" in err, err


def test_the_benchmark_names_a_soup_and_its_members(tmp_path, capsys):
    from conftest import load_benchmark

    a, b = _member(tmp_path / "a", 1), _member(tmp_path / "b", 2)
    assert _soup(tmp_path / "ab", a, b, capsys=capsys)[0] == 0
    cost = load_benchmark("pose").training_cost(tmp_path / "ab")
    assert cost["soup_of"] == [{"path": str(a), "step": 100}, {"path": str(b), "step": 200}]
    assert cost["steps"] == 200
    assert "soup_of" not in load_benchmark("pose").training_cost(a)
