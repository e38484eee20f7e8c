"""`nerfpose pose estimate` end to end on the smoke build: real renders, real (tiny) networks.

Networks are narrow ResNets at a 32 x 24 crop, untrained (seeded) and saved through the pose
checkpoint functions, so the CLI loads them as it would any trained run. The refiner is
identity-initialised (its last layer is zero), which makes refining ground truth a fixed point.
Ground truth for the checks is read here from the BOP JSON files, not through the pose code.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from nerfpose.cli import main
from nerfpose.eval.results import Estimate, read_results, write_results
from nerfpose.pose.checkpoint import save_pose_checkpoint
from nerfpose.pose.networks import PoseNetwork

CROP = [32, 24]
SPLIT = "test"  # the smoke build's held-out scenes


@pytest.fixture(scope="module")
def checkpoints(tmp_path_factory) -> dict[str, Path]:
    torch.manual_seed(0)
    root = tmp_path_factory.mktemp("pose_ckpt")
    cfg = {"crop_size": CROP, "crop_scale": 1.4, "renderer": "mesh", "backbone": "narrow"}
    out = {}
    for head in ("coarse", "refiner"):
        net = PoseNetwork(head, backbone="narrow", render_channels=3)
        out[head] = save_pose_checkpoint(root / head, net, None, 0, cfg)
    head = torch.load(out["refiner"], weights_only=True)["network"]
    assert float(head["head.weight"].abs().sum() + head["head.bias"].abs().sum()) == 0.0  # identity refiner
    return out


def _gt(root: Path, split: str = SPLIT) -> dict[tuple[int, int], list[dict]]:
    """scene_gt.json entries (mm) with their visib_fract, read straight from the files."""
    out = {}
    for sdir in sorted((root / split).iterdir()):
        gt = json.loads((sdir / "scene_gt.json").read_text())
        info = json.loads((sdir / "scene_gt_info.json").read_text())
        for im, lst in gt.items():
            out[(int(sdir.name), int(im))] = [{**g, **i} for g, i in zip(lst, info[im])]
    return out


def _estimate(dataset: Path, ckpt: dict, out: Path, *extra: str, capsys=None) -> tuple[int, str]:
    argv = ["pose", "estimate", "--dataset", str(dataset), "--split", SPLIT, "--renderer", "mesh",
            "--coarse", str(ckpt["coarse"]), "--refiner", str(ckpt["refiner"]), "--out", str(out),
            "--device", "cpu", "--quiet", *extra]
    rc = main(argv)
    err = capsys.readouterr().err if capsys is not None else ""
    return rc, err


def test_pipeline_writes_a_csv_that_eval_scores(smoke_build, checkpoints, tmp_path, capsys):
    out = tmp_path / "res.csv"
    rc, err = _estimate(smoke_build, checkpoints, out, "--viz", str(tmp_path / "viz"), capsys=capsys)
    assert rc == 0, err
    rows = read_results(str(out))
    gt = _gt(smoke_build)
    wanted = sorted((s, i, g["obj_id"]) for (s, i), lst in gt.items() for g in lst if g["visib_fract"] > 0)
    assert sorted((e.scene_id, e.im_id, e.obj_id) for e in rows) == wanted
    for e in rows:
        assert np.allclose(e.R @ e.R.T, np.eye(3), atol=1e-6) and e.t[2] > 0 and 0.0 <= e.score <= 1.0
        # BOP's time is per image: every estimate of an image carries the same measured seconds
        same = {r.time for r in rows if (r.scene_id, r.im_id) == (e.scene_id, e.im_id)}
        assert len(same) == 1 and e.time > 0
    pictures = sorted(p.name for p in (tmp_path / "viz").iterdir())
    assert pictures == sorted({f"{s:06d}_{i:06d}.png" for s, i, _ in wanted})

    assert main(["eval", str(out), "--dataset", str(smoke_build), "--split", SPLIT,
                 "--out", str(tmp_path / "eval")]) == 0
    scores = json.loads((tmp_path / "eval" / "eval.json").read_text())
    for k in ("AR_BOP", "AR_MSSD", "AR_MSPD", "AR_ADD", "AR_ADI", "IoU50"):
        assert 0.0 <= scores[k] <= 1.0


def test_identity_refiner_keeps_ground_truth_init_poses(smoke_build, checkpoints, tmp_path, capsys):
    gt = _gt(smoke_build)
    init = [Estimate(s, i, g["obj_id"], 0.5, np.array(g["cam_R_m2c"], float).reshape(3, 3),
                     np.array(g["cam_t_m2c"], float) / 1000.0)
            for (s, i), lst in sorted(gt.items()) for g in lst if g["visib_fract"] > 0]
    write_results(str(tmp_path / "init.csv"), init)
    out = tmp_path / "refined.csv"
    rc, err = _estimate(smoke_build, checkpoints, out, "--init-poses", str(tmp_path / "init.csv"), capsys=capsys)
    assert rc == 0, err
    got = {(e.scene_id, e.im_id, e.obj_id): e for e in read_results(str(out))}
    assert len(got) == len(init)
    for e in init:
        r = got[(e.scene_id, e.im_id, e.obj_id)]
        np.testing.assert_allclose(r.R, e.R, atol=1e-12)
        np.testing.assert_allclose(r.t, e.t, atol=1e-12)
        assert r.score == e.score


def test_networks_seeing_normals_without_stem_pool_run_the_pipeline(smoke_build, tmp_path, capsys):
    # the 6-channel layout (render + normals from its depth) on both stages, one without the
    # stem's max-pool: loaded from their configs, fed what they were built for
    torch.manual_seed(1)
    cfg = {"crop_size": CROP, "crop_scale": 1.4, "renderer": "mesh", "backbone": "narrow", "render_input": "rgb+normals"}
    ckpt = {"coarse": save_pose_checkpoint(tmp_path / "c", PoseNetwork("coarse", "narrow", render_channels=6), None, 0, cfg),
            "refiner": save_pose_checkpoint(tmp_path / "r", PoseNetwork("refiner", "narrow", render_channels=6,
                                                                        stem_pool=False), None, 0, cfg)}
    rc, err = _estimate(smoke_build, ckpt, tmp_path / "res.csv", capsys=capsys)
    assert rc == 0, err
    wanted = sorted((s, i, g["obj_id"]) for (s, i), lst in _gt(smoke_build).items() for g in lst if g["visib_fract"] > 0)
    assert sorted((e.scene_id, e.im_id, e.obj_id) for e in read_results(str(tmp_path / "res.csv"))) == wanted
    # a training config that says another layout than the network's is refused, naming it
    bad = save_pose_checkpoint(tmp_path / "bad", PoseNetwork("refiner", "narrow", render_channels=6), None, 0,
                               {**cfg, "render_input": "rgb"})
    rc, err = _estimate(smoke_build, {**ckpt, "refiner": bad}, tmp_path / "bad.csv", capsys=capsys)
    assert rc == 2 and "render_input" in err and not (tmp_path / "bad.csv").exists()


def _detections(path: Path, smoke_build: Path, **change) -> Path:
    (s, i), lst = sorted(_gt(smoke_build).items())[0]
    det = {"scene_id": s, "image_id": i, "category_id": lst[0]["obj_id"], "bbox": lst[0]["bbox_visib"], "score": 0.9}
    path.write_text(json.dumps([{**det, **change}]))
    return path


def test_pose_hypotheses_with_an_identity_refiner_keep_the_coarse_pick(smoke_build, checkpoints, tmp_path, capsys):
    """With the refiner a fixed point, the K best hypotheses come back unchanged, and scoring them
    again (the box's crop, each rendered as it is) must reproduce their coarse logits: the K = 4 run
    then picks the K = 1 run's hypothesis with its score."""
    rc, err = _estimate(smoke_build, checkpoints, tmp_path / "k1.csv", capsys=capsys)
    assert rc == 0, err
    rc, err = _estimate(smoke_build, checkpoints, tmp_path / "k4.csv", "--pose-hypotheses", "4", capsys=capsys)
    assert rc == 0, err
    a = {(e.scene_id, e.im_id, e.obj_id): e for e in read_results(str(tmp_path / "k1.csv"))}
    b = {(e.scene_id, e.im_id, e.obj_id): e for e in read_results(str(tmp_path / "k4.csv"))}
    assert a.keys() == b.keys() and a
    for k in a:
        np.testing.assert_allclose(b[k].R, a[k].R, atol=1e-9)
        np.testing.assert_allclose(b[k].t, a[k].t, atol=1e-9)
        assert b[k].score == pytest.approx(a[k].score, abs=1e-5)


@pytest.mark.parametrize("case", ["unknown_object", "unknown_image", "box_outside_image", "missing_checkpoint",
                                  "coarse_as_refiner", "missing_split", "pose_hypotheses_out_of_range",
                                  "pose_hypotheses_with_init_poses"])
def test_bad_input_exits_2_naming_it_and_writes_nothing(smoke_build, checkpoints, tmp_path, capsys, case):
    out = tmp_path / "res.csv"
    ck = dict(checkpoints)
    extra: list[str] = ["--viz", str(tmp_path / "viz")]
    if case == "unknown_object":
        extra += ["--detections", str(_detections(tmp_path / "d.json", smoke_build, category_id=99))]
        named = "99"
    elif case == "unknown_image":
        extra += ["--detections", str(_detections(tmp_path / "d.json", smoke_build, image_id=777))]
        named = "777"
    elif case == "box_outside_image":  # e.g. detections made on images of another size
        extra += ["--detections", str(_detections(tmp_path / "d.json", smoke_build, bbox=[500.0, 10.0, 30.0, 20.0]))]
        named = "outside the"
    elif case == "missing_checkpoint":
        ck["refiner"] = tmp_path / "no_such_run"
        named = "no_such_run"
    elif case == "coarse_as_refiner":
        ck["refiner"] = ck["coarse"]
        named = "--refiner"
    elif case == "pose_hypotheses_out_of_range":
        extra += ["--pose-hypotheses", "105"]  # more than the 104 coarse hypotheses
        named = "--pose-hypotheses 105"
    elif case == "pose_hypotheses_with_init_poses":
        (s, i), lst = sorted(_gt(smoke_build).items())[0]
        g = lst[0]
        write_results(str(tmp_path / "init.csv"), [Estimate(s, i, g["obj_id"], 0.5, np.array(g["cam_R_m2c"], float).reshape(3, 3),
                                                            np.array(g["cam_t_m2c"], float) / 1000.0)])
        extra += ["--init-poses", str(tmp_path / "init.csv"), "--pose-hypotheses", "3"]
        named = "--pose-hypotheses 3"
    else:
        extra += ["--split", "no_such_split"]
        named = "no_such_split"
    rc, err = _estimate(smoke_build, ck, out, *extra, capsys=capsys)
    assert rc == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and named in lines[0], err
    assert not out.exists() and not (tmp_path / "viz").exists()
    assert not list(tmp_path.glob(".res.csv*"))


def test_detections_file_with_the_gt_boxes_gives_the_gt_run(smoke_build, checkpoints, tmp_path, capsys):
    """A COCO box [x, y, w + 1, h + 1] covers the same pixels as BOP's bbox_visib [x, y, w, h]
    (pixel indices, w = x_max - x_min), so a detections file of those boxes reproduces the
    --detections gt run; the detection score multiplies the coarse score."""
    dets = [{"scene_id": s, "image_id": i, "category_id": g["obj_id"], "score": 0.5,
             "bbox": [g["bbox_visib"][0], g["bbox_visib"][1], g["bbox_visib"][2] + 1, g["bbox_visib"][3] + 1]}
            for (s, i), lst in sorted(_gt(smoke_build).items()) for g in lst if g["visib_fract"] > 0]
    (tmp_path / "d.json").write_text(json.dumps(dets))
    rc, err = _estimate(smoke_build, checkpoints, tmp_path / "gt.csv", capsys=capsys)
    assert rc == 0, err
    rc, err = _estimate(smoke_build, checkpoints, tmp_path / "det.csv", "--detections", str(tmp_path / "d.json"),
                        capsys=capsys)
    assert rc == 0, err
    a = {(e.scene_id, e.im_id, e.obj_id): e for e in read_results(str(tmp_path / "gt.csv"))}
    b = {(e.scene_id, e.im_id, e.obj_id): e for e in read_results(str(tmp_path / "det.csv"))}
    assert a.keys() == b.keys() and len(a) == len(dets)
    for k in a:
        np.testing.assert_allclose(b[k].R, a[k].R, atol=1e-9)
        np.testing.assert_allclose(b[k].t, a[k].t, atol=1e-9)
        assert b[k].score == pytest.approx(0.5 * a[k].score)


def _gt_init_poses(smoke_build: Path, path: Path) -> list[Estimate]:
    init = [Estimate(s, i, g["obj_id"], 0.5, np.array(g["cam_R_m2c"], float).reshape(3, 3),
                     np.array(g["cam_t_m2c"], float) / 1000.0)
            for (s, i), lst in sorted(_gt(smoke_build).items()) for g in lst if g["visib_fract"] > 0]
    write_results(str(path), init)
    return init


def test_two_refiners_refine_with_the_mean_of_their_updates(smoke_build, checkpoints, tmp_path, capsys):
    """A refiner whose head is the negation of another's outputs exactly the negated update, so
    the two together (the mean of their outputs) are a zero update: ground truth comes back
    unchanged, where either alone moves it. A coarse checkpoint among them is refused by name."""
    torch.manual_seed(3)
    cfg = {"crop_size": CROP, "crop_scale": 1.4, "renderer": "mesh", "backbone": "narrow"}
    net = PoseNetwork("refiner", backbone="narrow", render_channels=3)
    torch.nn.init.normal_(net.head.weight, std=0.05)
    torch.nn.init.normal_(net.head.bias, std=0.05)
    plus = save_pose_checkpoint(tmp_path / "plus", net, None, 0, cfg)
    with torch.no_grad():
        net.head.weight.neg_()
        net.head.bias.neg_()
    minus = save_pose_checkpoint(tmp_path / "minus", net, None, 0, cfg)
    init = _gt_init_poses(smoke_build, tmp_path / "init.csv")
    want = {(e.scene_id, e.im_id, e.obj_id): e for e in init}

    def refined(*refiners, name):
        out = tmp_path / f"{name}.csv"
        rc, err = _estimate(smoke_build, {**checkpoints, "refiner": refiners[0]}, out, "--init-poses",
                            str(tmp_path / "init.csv"), "--refiner", *map(str, refiners), capsys=capsys)
        assert rc == 0, err
        return {(e.scene_id, e.im_id, e.obj_id): e for e in read_results(str(out))}

    alone = refined(plus, name="plus")
    assert alone.keys() == want.keys()
    moved = [float(np.linalg.norm(alone[k].t - want[k].t)) for k in want]
    assert min(moved) > 1e-5  # one member alone changes every pose
    both = refined(plus, minus, name="both")
    assert both.keys() == want.keys()
    for k, e in want.items():
        np.testing.assert_allclose(both[k].R, e.R, atol=1e-12)
        np.testing.assert_allclose(both[k].t, e.t, atol=1e-12)

    out = tmp_path / "bad.csv"
    rc, err = _estimate(smoke_build, checkpoints, out, "--init-poses", str(tmp_path / "init.csv"),
                        "--refiner", str(plus), str(checkpoints["coarse"]), capsys=capsys)
    assert rc == 2 and "--refiner" in err and "coarse" in err and not out.exists(), err


def _refine_at_the_left_edge(smoke_build, tmp_path, **train_config):
    """One iteration of an untrained refiner with ``train_config`` from a test pose moved so that
    its object straddles the image's left edge: (estimator, image record, target, pose, the
    network's rendered input, image size W x H)."""
    from PIL import Image

    from nerfpose.formats.bop_read import read_model_points
    from nerfpose.pose.checkpoint import load_pose_checkpoint
    from nerfpose.pose.detections import load_inputs
    from nerfpose.pose.estimation import PoseEstimator
    from nerfpose.pose.renderers import load_renderers

    cfg = {"crop_size": CROP, "crop_scale": 1.4, "renderer": "mesh", "backbone": "narrow", **train_config}
    torch.manual_seed(0)
    refiner = load_pose_checkpoint(save_pose_checkpoint(tmp_path / "r", PoseNetwork("refiner", backbone="narrow"),
                                                        None, 0, cfg), "cpu", head="refiner")
    inputs = load_inputs(str(smoke_build), SPLIT)
    (key, rec), = [(k, r) for k, r in sorted(inputs.images.items()) if r.gt][:1]
    g = rec.gt[0]
    points = {g.obj_id: read_model_points(str(smoke_build), g.obj_id)}
    est = PoseEstimator(None, refiner, load_renderers(str(smoke_build), "mesh", [g.obj_id]), iterations=1, points=points)
    T = g.T_cam_obj.copy()
    T[0, 3] = -rec.K[0, 2] * T[2, 3] / rec.K[0, 0]  # the origin projects onto u = 0
    captured = []
    hook = refiner.network.register_forward_hook(lambda module, inputs_, output: captured.append(inputs_))
    rgb = np.asarray(Image.open(rec.rgb_path).convert("RGB"))
    try:
        est.refine(rgb, rec.K, g.obj_id, T)
    finally:
        hook.remove()
    return est, rec, g, T, captured[0][1], (rgb.shape[1], rgb.shape[0])


@pytest.mark.parametrize("crop_in_image", [True, False])
def test_a_crop_in_image_refiner_is_cropped_about_the_part_the_image_shows(smoke_build, tmp_path, crop_in_image):
    """Estimation crops a refiner trained with --crop-in-image as training did: at a pose whose
    object straddles the image's left edge, the render is made at the crop camera of the projected
    box cut to the image (crops.clip_boxes); without it, at that of the whole projected box."""
    from nerfpose.pose.crops import clip_boxes, crop_cameras, project_boxes
    from nerfpose.pose.estimation import Timings

    est, rec, g, T, rendered, (W, H) = _refine_at_the_left_edge(smoke_build, tmp_path, crop_in_image=crop_in_image)
    whole_box = project_boxes(rec.K, T[None], est.points[g.obj_id])
    cut_box = clip_boxes(whole_box, W, H)
    assert whole_box[0, 0] < 0 and cut_box[0, 0] == 0  # the box leaves the image on the left
    want = {}
    for name, box in (("cut", cut_box), ("whole", whole_box)):
        want[name] = est._refiner_input(est.refiner, g.obj_id, crop_cameras(rec.K, box, *CROP, 1.4), T[None], Timings())
    assert not torch.equal(want["cut"], want["whole"])
    torch.testing.assert_close(rendered, want["cut" if crop_in_image else "whole"], rtol=0, atol=0)


@pytest.mark.parametrize("border_mask", [True, False])
def test_a_border_masked_refiner_sees_the_render_blanked_beyond_the_image(smoke_build, tmp_path, border_mask):
    """Estimation feeds a refiner trained with --border-mask what training fed it: at a pose
    whose object straddles the image's left edge, the render is zero where the crop leaves the
    image; a refiner trained without it sees the whole render there."""
    from nerfpose.pose.crops import crop_cameras, image_coverage, project_boxes
    from nerfpose.pose.estimation import Timings

    est, rec, g, T, rendered, (W, H) = _refine_at_the_left_edge(smoke_build, tmp_path, border_mask=border_mask)
    K_crop = crop_cameras(rec.K, project_boxes(rec.K, T[None], est.points[g.obj_id]), *CROP, 1.4)
    whole = est._refiner_input(est.refiner, g.obj_id, K_crop, T[None], Timings())
    cover = image_coverage(rec.K[None], K_crop, *CROP, (W, H))
    beyond = (cover == 0).expand_as(whole)
    assert beyond.any() and whole[beyond].abs().sum() > 0  # the render reaches beyond the border
    torch.testing.assert_close(rendered, whole * cover if border_mask else whole, rtol=0, atol=0)


def test_a_final_refiner_runs_the_last_iterations_at_its_own_crop(smoke_build, checkpoints, tmp_path, capsys):
    """--final-refiner B: the last --final-iterations iterations run B instead of --refiner. With an
    identity refiner (zero head) before it, three iterations are B's one from the initial pose; B
    works at its own crop size; an identity final refiner leaves the first iterations' pose."""
    torch.manual_seed(4)
    net = PoseNetwork("refiner", backbone="narrow", render_channels=3)
    torch.nn.init.normal_(net.head.weight, std=0.05)
    torch.nn.init.normal_(net.head.bias, std=0.05)
    cfg = {"crop_size": [40, 30], "crop_scale": 1.2, "renderer": "mesh", "backbone": "narrow"}
    moving = str(save_pose_checkpoint(tmp_path / "moving", net, None, 0, cfg))
    identity = str(checkpoints["refiner"])
    init = ["--init-poses", str(tmp_path / "init.csv")]
    _gt_init_poses(smoke_build, tmp_path / "init.csv")

    def refined(name, *extra):
        out = tmp_path / f"{name}.csv"
        rc, err = _estimate(smoke_build, checkpoints, out, *init, *extra, capsys=capsys)
        assert rc == 0, err
        return {(e.scene_id, e.im_id, e.obj_id): np.concatenate([e.R.ravel(), e.t]) for e in read_results(str(out))}

    once = refined("once", "--refiner", moving, "--iterations", "1")
    for name, extra in (("last", ("--refiner", identity, "--final-refiner", moving, "--iterations", "3")),
                        ("first", ("--refiner", moving, "--final-refiner", identity, "--iterations", "3",
                                   "--final-iterations", "2"))):
        got = refined(name, *extra)
        assert got.keys() == once.keys()
        for k in once:
            np.testing.assert_allclose(got[k], once[k], atol=1e-9)
    twice = refined("twice", "--refiner", moving, "--iterations", "2")
    assert max(float(np.abs(twice[k] - once[k]).max()) for k in once) > 1e-6  # so the order is seen

    for extra, named in ((("--final-refiner", str(checkpoints["coarse"])), "--final-refiner"),
                         (("--final-refiner", moving, "--final-iterations", "0"), "--final-iterations 0"),
                         (("--final-translation-refiner", str(checkpoints["coarse"])), "--final-translation-refiner"),
                         (("--final-iterations", "2"), "only with --final-refiner or --final-translation-refiner")):
        out = tmp_path / "bad.csv"
        rc, err = _estimate(smoke_build, checkpoints, out, *init, "--refiner", identity, *extra, capsys=capsys)
        assert rc == 2 and named in err and len(err.strip().splitlines()) == 1 and not out.exists(), err


def _constant_refiner(path, bias, size, scale):
    """A narrow refiner checkpoint at crop ``size`` / ``scale`` whose 9 raw head outputs are ``bias``
    whatever it sees (the image-plane pair is then scaled by the network's xy_output_scale)."""
    from nerfpose.pose.checkpoint import load_pose_checkpoint

    net = PoseNetwork("refiner", backbone="narrow", render_channels=3)
    with torch.no_grad():
        net.head.weight.zero_()
        net.head.bias.copy_(torch.tensor(bias, dtype=torch.float32))
    saved = save_pose_checkpoint(path, net, None, 0, {
        "crop_size": size, "crop_scale": scale, "renderer": "mesh", "backbone": "narrow"})
    return load_pose_checkpoint(saved, "cpu", head="refiner")


def _first_target(smoke_build):
    """(image record, its first ground-truth target, mesh renderers, model points, rgb) of the
    first test image with a target."""
    from PIL import Image

    from nerfpose.formats.bop_read import read_model_points
    from nerfpose.pose.detections import load_inputs
    from nerfpose.pose.renderers import load_renderers

    inputs = load_inputs(str(smoke_build), SPLIT)
    (key, rec), = [(k, r) for k, r in sorted(inputs.images.items()) if r.gt][:1]
    g = rec.gt[0]
    renderers = load_renderers(str(smoke_build), "mesh", [g.obj_id])
    points = {g.obj_id: read_model_points(str(smoke_build), g.obj_id)}
    return rec, g, renderers, points, np.asarray(Image.open(rec.rgb_path).convert("RGB"))


def test_refiners_at_different_crops_average_their_updates_in_normalised_coordinates(smoke_build, tmp_path):
    """Groups of refiners that see other crops (ensemble.load_refiner_groups) each get their own
    crop; the update is the members' mean with the image-plane part in crop pixels over the crop's
    focal length. A refiner whose output is a constant shift of (3, -2) crop pixels, saved at two
    crops, moves the pose by the member-weighted mean of 3 / fx and -2 / fy of the two crops."""
    from nerfpose.pose.crops import crop_cameras, project_boxes
    from nerfpose.pose.estimation import PoseEstimator

    xy = PoseNetwork("refiner", backbone="narrow", render_channels=3).xy_output_scale
    bias = [0, 0, 0, 0, 0, 0, 3.0 / xy, -2.0 / xy, 0]  # (3, -2) crop pixels
    rec, g, renderers, points, rgb = _first_target(smoke_build)
    cks = [_constant_refiner(tmp_path / name, bias, size, scale)
           for name, size, scale in (("a", [32, 24], 1.4), ("b", [48, 36], 1.2))]
    T0 = g.T_cam_obj
    for weights in ((1, 1), (3, 1)):
        est = PoseEstimator(None, list(zip(cks, weights)), renderers, iterations=1, points=points)
        alone = PoseEstimator(None, cks[0], renderers, iterations=1, points=points)
        T, _ = est.refine(rgb, rec.K, g.obj_id, T0)
        box = project_boxes(rec.K, T0[None], est.points[g.obj_id])
        f = np.array([crop_cameras(rec.K, box, *ck.crop_size, ck.crop_scale)[0][[0, 1], [0, 1]] for ck in cks])
        shift = np.average(np.array([3.0, -2.0])[None] / f, axis=0, weights=weights)
        assert abs(f[0, 0] - f[1, 0]) > 1.0  # the two crops' focal lengths differ
        np.testing.assert_allclose(T[:3, :3], T0[:3, :3], atol=1e-9)
        np.testing.assert_allclose(T[:2, 3], T0[:2, 3] + shift * T0[2, 3], rtol=1e-6, atol=1e-9)
        np.testing.assert_allclose(T[2, 3], T0[2, 3], rtol=1e-9)
        T1, _ = alone.refine(rgb, rec.K, g.obj_id, T0)  # one crop alone: its own shift
        np.testing.assert_allclose(T1[:2, 3], T0[:2, 3] + np.array([3.0, -2.0]) / f[0] * T0[2, 3], rtol=1e-6, atol=1e-9)


def test_a_final_translation_refiner_gives_the_translation_and_the_refiner_the_rotation(smoke_build, tmp_path):
    """final_translation B: the last final_iterations iterations take the rotation part of their
    update from the refiner A and the translation part (image plane, depth ratio) from B, each at
    its own crop. Two refiners with constant outputs that differ in every part, at two crops: one
    iteration ends at A-alone's rotation and B-alone's translation; before the last, A alone runs."""
    from nerfpose.pose.estimation import PoseEstimator

    a = _constant_refiner(tmp_path / "a", [0.1, 0, 0, 0, 0.05, 0, 0.3, -0.2, 0.05], [32, 24], 1.4)
    b = _constant_refiner(tmp_path / "b", [0, 0.08, 0, -0.06, 0, 0.1, -0.1, 0.4, -0.08], [48, 36], 1.2)
    rec, g, renderers, points, rgb = _first_target(smoke_build)
    T0 = g.T_cam_obj

    def refined(refiner, T, iterations=1, **kw):
        est = PoseEstimator(None, refiner, renderers, iterations=iterations, points=points, **kw)
        return est.refine(rgb, rec.K, g.obj_id, T)[0]

    Ta, Tb = refined(a, T0), refined(b, T0)
    assert np.abs(Ta[:3, :3] - Tb[:3, :3]).max() > 1e-3 and np.abs(Ta[:3, 3] - Tb[:3, 3]).max() > 1e-4
    mixed = refined(a, T0, final_translation=b)
    np.testing.assert_allclose(mixed[:3, :3], Ta[:3, :3], atol=1e-9)
    np.testing.assert_allclose(mixed[:3, 3], Tb[:3, 3], rtol=1e-9, atol=1e-12)
    # two iterations, the last mixed: A alone first, then the mix from where A left the pose
    two = refined(a, T0, iterations=2, final_translation=b)
    np.testing.assert_allclose(two, refined(a, Ta, final_translation=b), atol=1e-9)
    # with a final refiner as well, its rotation (not the refiner's) goes with B's translation
    Tb_then = refined([(a, 1)], T0, final_refiner=b, final_translation=a)
    np.testing.assert_allclose(Tb_then[:3, :3], Tb[:3, :3], atol=1e-9)
    np.testing.assert_allclose(Tb_then[:3, 3], Ta[:3, 3], rtol=1e-9, atol=1e-12)
