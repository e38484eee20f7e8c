"""Scenes a pose network can learn from: exposure, object size in the image, held-out test split, stats.

Real bpy renders of tiny scenes (no mocks), read back with independent readers (json, PIL,
trimesh). The rules checked are the ones the issue states: no image blown out or dark
(<= 3 % saturated, mean 8-bit value 70..170), each view framing an object at the pixel size
the manifest asks for, size groups keeping a nut and a glass apart, and a test split whose
seeds and images never meet the training split's.
"""

from __future__ import annotations

import copy
import json
from pathlib import Path

import numpy as np
import pytest
import trimesh
import yaml
from PIL import Image

from conftest import smoke_data, write_manifest
from nerfpose.cli import main
from nerfpose.farm.build import write_models
from nerfpose.farm.exposure import choose_exposure, to_u8
from nerfpose.farm.plan_scenes import draw_scene_objects, plan_scene_jobs, scene_seed
from nerfpose.farm.run import run_job
from nerfpose.formats import bop
from nerfpose.spec.manifest import ManifestError, load_manifest
from nerfpose.spec.resolve import load_object_asset
from nerfpose.spec.scenes import scene_sections
from nerfpose.spec.seeding import derive_seed

MAX_SATURATED, MEAN_RANGE = 0.03, (70.0, 170.0)
NUT_AND_BEAKER = [{"id": 1, "mesh": {"procedural": "beaker"}, "shader": "glass/clear"},
                  {"id": 2, "mesh": {"procedural": "hex_nut"}, "shader": "metal/polished_steel"}]


def jload(path: Path):
    return json.loads(Path(path).read_text())


def rgb_files(scene_dir: Path) -> list[Path]:
    return sorted(p for p in (scene_dir / "rgb").iterdir() if p.suffix in (".png", ".jpg"))


def image_figures(path: Path) -> tuple[float, float]:
    """(saturated fraction, mean 8-bit value) of an image file, computed here from its pixels."""
    a = np.asarray(Image.open(path).convert("RGB")).astype(np.int64)
    return float((a >= 254).any(axis=-1).mean()), float(a.mean())


def build_scenes(manifest_path: Path, out: Path) -> Path:
    """Models, camera.json and the scene jobs of a manifest (no captures), through the runner."""
    m = load_manifest(manifest_path)
    assets = {o.id: load_object_asset(m, o) for o in m.objects}
    out.mkdir(parents=True, exist_ok=True)
    write_models(m, assets, out)
    jobs = plan_scene_jobs(m, assets)
    cam = jobs[0].spec["camera"]
    bop.write_camera_json(out, np.array(cam["K"]), cam["width"], cam["height"])
    for job in jobs:
        res = run_job(out, job, retries=0)
        assert res.status == "done", res.reason
    return out


def tiny_scene(tmp: Path, name: str, seed: int = 0, **scene) -> Path:
    data = smoke_data(seed=seed, objects=copy.deepcopy(NUT_AND_BEAKER))
    data["scenes"] = {"count": 1, "scenes_per_job": 1, "objects_per_scene": [2, 2], "views_per_scene": 2,
                      "resolution": [32, 32], "camera": {"radius_m": [0.25, 0.3], "min_distance_m": 0.05}, **scene}
    return build_scenes(write_manifest(tmp / f"{name}.yaml", data), tmp / name)


# ---------------------------------------------------------------------------------------
# Exposure
# ---------------------------------------------------------------------------------------


def test_exposure_rule_on_synthetic_images():
    """The metering rule itself: mean brought to the target, highlights capped, dark floors kept up."""
    rng = np.random.default_rng(0)
    floor = rng.uniform(0.02, 0.2, size=(40, 40, 3))
    got = choose_exposure(floor, 115.0, 0.015, (-10.0, 6.0))
    assert got["limited_by"] == "mean" and abs(got["predicted_mean"] - 115.0) < 0.1
    assert abs(to_u8(floor, got["stops"]).mean() - 115.0) < 0.1
    # 5 % of the pixels are a highlight 100x brighter: the mean rule alone would blow them out
    glare = floor.copy()
    glare[:2, :] = 20.0
    capped = choose_exposure(glare, 115.0, 0.015, (-10.0, 6.0))
    assert capped["limited_by"] == "saturation" and capped["stops"] < got["stops"]
    assert (to_u8(glare, capped["stops"]) >= 253.5).any(axis=-1).mean() <= 0.015
    # ... unless that would leave the image darker than min_mean
    floored = choose_exposure(glare, 115.0, 0.015, (-10.0, 6.0), min_mean=110.0)
    assert floored["limited_by"] == "min_mean" and abs(floored["predicted_mean"] - 110.0) < 0.1
    # 4x the light is exactly 2 stops less
    assert choose_exposure(4 * floor, 115.0, 0.015, (-10.0, 6.0))["stops"] == pytest.approx(got["stops"] - 2.0, abs=1e-6)


@pytest.fixture(scope="module")
def lit_scenes(tmp_path_factory) -> dict[str, Path]:
    """One tiny scene under very bright and very dim lights (same seed: same drop and cameras),
    and the bright one again at a fixed exposure of 0 (what the build did before metering)."""
    tmp = tmp_path_factory.mktemp("lit")
    bright = {"energy_w": [256, 256], "distance_m": [0.5, 0.5], "height_m": [0.5, 0.5]}
    dim = {**bright, "energy_w": [4, 4]}
    return {"bright": tiny_scene(tmp, "bright", lights=bright), "dim": tiny_scene(tmp, "dim", lights=dim),
            "fixed": tiny_scene(tmp, "fixed", lights=bright, exposure={"mode": "fixed", "fixed_stops": 0.0})}


def test_metered_images_neither_blown_out_nor_dark(lit_scenes):
    for name in ("bright", "dim"):
        sdir = lit_scenes[name] / "train_pbr" / "000000"
        record = jload(sdir / "nerfpose_scene.json")["exposure"]
        assert record["mode"] == "metered" and [v["im_id"] for v in record["views"]] == [0, 1]
        for f, view in zip(rgb_files(sdir), record["views"]):
            saturated, mean = image_figures(f)
            assert saturated <= MAX_SATURATED, f"{name} {f.name}: {saturated:.1%} saturated"
            assert MEAN_RANGE[0] <= mean <= MEAN_RANGE[1], f"{name} {f.name}: mean {mean:.1f}"
            # the quick metering render predicts the final image (Blender's Standard view = our sRGB curve)
            assert abs(mean - view["predicted_mean"]) < 12.0, f"{name} {f.name}: mean {mean:.1f}, metered {view['predicted_mean']}"
    # without metering the bright scene is blown out: the rule is doing the work
    fixed = [image_figures(f)[0] for f in rgb_files(lit_scenes["fixed"] / "train_pbr" / "000000")]
    assert max(fixed) > 0.2


def test_exposure_follows_the_light(lit_scenes):
    """64x the light energy, same scene: the metered exposure is 6 stops lower (within half a stop:
    the denoiser and Cycles' light-sampling threshold are not exactly linear in the light)."""
    views = {name: jload(lit_scenes[name] / "train_pbr" / "000000" / "nerfpose_scene.json")["exposure"]["views"]
             for name in ("bright", "dim")}
    for b, d in zip(views["bright"], views["dim"]):
        if b["limited_by"] == d["limited_by"] == "mean":
            assert d["stops"] - b["stops"] == pytest.approx(6.0, abs=0.5)
        else:  # highlights capped the bright view: it got less exposure, never more
            assert d["stops"] - b["stops"] >= 6.0 - 0.5


# ---------------------------------------------------------------------------------------
# Object size in the image
# ---------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def framed(tmp_path_factory) -> Path:
    tmp = tmp_path_factory.mktemp("framed")
    # seed 1: its two scenes draw one nut scene and one beaker scene
    return tiny_scene(tmp, "framed", seed=1, count=2, scenes_per_job=2, views_per_scene=2, resolution=[64, 64], size_groups="auto",
                      objects_per_scene=[1, 2], camera={"box_px": [28, 44], "min_distance_m": 0.01})


def model_vertices_m(root: Path, obj_id: int) -> np.ndarray:
    mesh = trimesh.load(root / "models" / f"obj_{obj_id:06d}.ply", process=False, force="mesh")
    return np.asarray(mesh.vertices, dtype=np.float64) / 1000.0


def test_each_view_frames_its_object_at_the_asked_pixel_size(framed):
    info = jload(framed / "models" / "models_info.json")
    sides, seen_ids = [], set()
    for sdir in sorted((framed / "train_pbr").iterdir()):
        rec, cams = jload(sdir / "nerfpose_scene.json"), jload(sdir / "scene_camera.json")
        gts, infos = jload(sdir / "scene_gt.json"), jload(sdir / "scene_gt_info.json")
        ids = [o["obj_id"] for o in rec["objects"]]
        assert len(set(ids)) == len(ids) and len(ids) == 1  # the 16 mm nut and the 84 mm beaker: never one scene
        seen_ids |= set(ids)
        for im, frame in enumerate(rec["cameras"]["framing"]):
            k = frame["target_gt_id"]
            K = np.array(cams[str(im)]["cam_K"]).reshape(3, 3)
            g = gts[str(im)][k]
            T_cam_obj = np.eye(4)
            T_cam_obj[:3, :3] = np.array(g["cam_R_m2c"]).reshape(3, 3)
            T_cam_obj[:3, 3] = np.array(g["cam_t_m2c"]) / 1000.0
            T_cam_world = np.eye(4)
            T_cam_world[:3, :3] = np.array(cams[str(im)]["cam_R_w2c"]).reshape(3, 3)
            T_cam_world[:3, 3] = np.array(cams[str(im)]["cam_t_w2c"]) / 1000.0
            T_world_obj = np.linalg.inv(T_cam_world) @ T_cam_obj
            v = model_vertices_m(framed, g["obj_id"]) @ T_world_obj[:3, :3].T + T_world_obj[:3, 3]
            # the object's box centre in the world (Z up), seen from the camera
            centre = T_cam_world[:3, :3] @ (0.5 * (v.min(0) + v.max(0))) + T_cam_world[:3, 3]
            # the object's diameter spans f * D / distance pixels: inside the manifest's box_px
            spanned = K[0, 0] * info[str(g["obj_id"])]["diameter"] / 1000.0 / np.linalg.norm(centre)
            assert 28 - 1e-3 <= spanned <= 44 + 1e-3, f"{sdir.name}/{im}: diameter spans {spanned:.2f} px"
            assert abs(centre[0] / centre[2]) < 1e-3 and abs(centre[1] / centre[2]) < 1e-3  # aimed at it
            e = infos[str(im)][k]
            assert e["visib_fract"] >= 0.1
            sides.append(max(e["bbox_visib"][2:]) + 1)
    assert seen_ids == {1, 2}, "both sizes of object drawn"
    # the box a view sees is most of the spanned diameter: at least 14 px here, however small the object
    assert min(sides) >= 14, sides


def test_size_groups_in_the_planner(tmp_path):
    data = smoke_data(objects=[{"id": 1, "mesh": {"procedural": "beaker"}, "shader": "glass/clear"},
                               {"id": 2, "mesh": {"procedural": "hex_nut"}, "shader": "metal/polished_steel"},
                               {"id": 3, "mesh": {"procedural": "bracket"}, "shader": "metal/brushed_aluminium"},
                               {"id": 4, "mesh": {"procedural": "wine_glass"}, "shader": "glass/tinted"}])
    data["scenes"] = {"count": 24, "scenes_per_job": 24, "objects_per_scene": [1, 4], "size_groups": "auto", "size_ratio": 3}
    m = load_manifest(write_manifest(tmp_path / "groups.yaml", data))
    diameters = {o.id: load_object_asset(m, o).diameter() for o in m.objects}
    (job,) = plan_scene_jobs(m)
    groups = job.spec["size_groups"]
    assert sorted(i for g in groups for i in g) == [1, 2, 3, 4]
    for g in groups:  # within a group: at most size_ratio between the largest and the smallest
        assert max(diameters[i] for i in g) <= 3 * min(diameters[i] for i in g)
    for a, b in zip(groups, groups[1:]):  # and a new group starts only when the next one is too large
        assert max(diameters[i] for i in b) > 3 * min(diameters[i] for i in a) or min(diameters[i] for i in b) > 3 * min(diameters[i] for i in a)
    for s in job.spec["scenes"]:
        ids = [o["id"] for o in s["objects"]]
        assert any(set(ids) <= set(g) for g in groups), ids
    # by hand: the nut alone, the others together
    data["scenes"]["size_groups"] = [[2], [1, 3, 4]]
    m2 = load_manifest(write_manifest(tmp_path / "by_hand.yaml", data))
    for s in range(24):
        ids = {o.id for o in draw_scene_objects(m2, s)}
        assert ids == {2} or 2 not in ids


# ---------------------------------------------------------------------------------------
# Held-out test split
# ---------------------------------------------------------------------------------------


def test_test_split_is_disjoint_from_train_pbr(smoke_build):
    index = jload(smoke_build / "dataset.json")
    splits = index["splits"]
    assert sorted(splits) == ["test", "train_pbr"]
    seeds = {}
    for split, entry in splits.items():
        assert entry["scenes"] == sorted(f"{split}/{p.name}" for p in (smoke_build / split).iterdir() if p.is_dir())
        seeds[split] = []
        for folder in entry["scenes"]:
            sdir = smoke_build / folder
            for name in ("scene_gt.json", "scene_camera.json", "scene_gt_info.json"):
                assert (sdir / name).is_file()
            for sub in ("rgb", "depth", "mask", "mask_visib"):
                assert any((sdir / sub).iterdir())
            rec = jload(sdir / "nerfpose_scene.json")
            assert rec["seed"] == derive_seed(0, "scene", split, sdir.name)  # keyed by the split's name
            seeds[split].append(rec["seed"])
        assert entry["images"] == sum(len(jload(smoke_build / f / "scene_camera.json")) for f in entry["scenes"])
    assert not set(seeds["test"]) & set(seeds["train_pbr"])
    assert seeds["test"] == [scene_seed(0, "test", 0)]
    # no image of one split is an image of the other
    digests = {split: {f.read_bytes() for folder in entry["scenes"] for f in rgb_files(smoke_build / folder)}
               for split, entry in splits.items()}
    assert digests["test"] and not digests["test"] & digests["train_pbr"]
    # the records say which split each image is in, and nothing else is listed
    records = [json.loads(line) for line in (smoke_build / "records" / "scene_images.jsonl").read_text().splitlines()]
    assert {r["split"] for r in records} == {"test", "train_pbr"}
    assert all(r["rgb"].startswith(r["split"] + "/") for r in records)
    # BOP readers see the test split as a split of its own
    assert sorted(bop.read_split(str(smoke_build), "test")) == [0]


def test_smoke_scene_images_meet_the_exposure_rule(smoke_build):
    for split in ("train_pbr", "test"):
        for sdir in sorted((smoke_build / split).iterdir()):
            for f in rgb_files(sdir):
                saturated, mean = image_figures(f)
                assert saturated <= MAX_SATURATED and MEAN_RANGE[0] <= mean <= MEAN_RANGE[1], f"{sdir}/{f.name}"


def test_planner_seeds_and_objects_per_split(tmp_path):
    data = smoke_data(objects=copy.deepcopy(NUT_AND_BEAKER) + [{"id": 3, "mesh": {"procedural": "jar"}, "shader": "glass/clear"}])
    base = {"count": 5, "scenes_per_job": 5, "objects_per_scene": [1, 2]}
    data["scenes"] = [{**base, "split": "train_pbr", "objects": [1, 2]}, {**base, "split": "test", "objects": [3]},
                      {**base, "split": "pretrain"}]
    m = load_manifest(write_manifest(tmp_path / "splits.yaml", data))
    jobs = plan_scene_jobs(m)
    assert [j.job_id for j in jobs] == ["scenes/train_pbr/group_000000", "scenes/test/group_000000", "scenes/pretrain/group_000000"]
    assert jobs[1].outputs == tuple(f"test/{i:06d}" for i in range(5))
    seeds = [s["seed"] for j in jobs for s in j.spec["scenes"]]
    assert len(set(seeds)) == 15  # no two scenes of any splits share a seed
    assert {o["id"] for s in jobs[0].spec["scenes"] for o in s["objects"]} <= {1, 2}
    assert {o["id"] for s in jobs[1].spec["scenes"] for o in s["objects"]} == {3}
    assert [p for p, _ in scene_sections(m.scenes)] == ["scenes[0]", "scenes[1]", "scenes[2]"]
    # a section is its own: renaming the test split changes none of the train_pbr specs
    data["scenes"][1]["split"] = "test_novel"
    again = plan_scene_jobs(load_manifest(write_manifest(tmp_path / "renamed.yaml", data)))
    assert again[0].spec_hash == jobs[0].spec_hash and again[1].spec["scenes"][0]["seed"] != jobs[1].spec["scenes"][0]["seed"]


BAD = [
    ([{"split": "train_pbr"}, {"split": "train_pbr"}], "scenes[1].split: duplicate split 'train_pbr' (also scenes[0])"),
    ([{"split": "test", "objects": [1, 7]}], "scenes[0].objects[1]: unknown object id 7 (expected one of: 1, 2)"),
    ({"split": "Test/1"}, "scenes.split: expected a folder name"),
    ({"split": "models"}, "scenes.split: expected a folder name"),
    ({"size_groups": [[1]]}, "scenes.size_groups: objects [2] are in no group"),
    ({"size_groups": [[1], [2, 5]]}, "scenes.size_groups[1][1]: object id 5 is not one this section draws from"),
    ({"camera": {"radius_m": [0.3, 0.4], "box_px": [20, 30]}}, "scenes.camera.box_px: expected either radius_m or box_px, not both"),
    ({"resolution": [48, 48], "camera": {"box_px": [20, 80]}}, "scenes.camera.box_px: expected at most the image's smaller side (48 px)"),
    ([{"split": "train_pbr"}, {"split": "test", "resolution": [64, 64]}], "scenes[1].resolution: expected the same as scenes[0].resolution"),
    ({"exposure": {"mode": "auto"}}, "scenes.exposure.mode: expected one of 'metered', 'fixed'"),
    ({"exposure": {"min_mean": 150}}, "scenes.exposure.min_mean: expected at most target_mean (115.0)"),
    ([], "scenes: expected at least 1 entries"),
]


@pytest.mark.parametrize("scenes,message", BAD, ids=[b[1].split(":")[0] + f"-{i}" for i, b in enumerate(BAD)])
def test_bad_scene_sections_fail_in_one_line_naming_the_field(tmp_path, scenes, message):
    data = smoke_data()
    data["scenes"] = scenes
    with pytest.raises(ManifestError) as exc:
        load_manifest(write_manifest(tmp_path / "bad.yaml", data))
    assert message in str(exc.value) and "\n" not in str(exc.value)


# ---------------------------------------------------------------------------------------
# dataset stats
# ---------------------------------------------------------------------------------------


def test_dataset_stats_reports_what_the_files_hold(smoke_build, tmp_path, capsys):
    png = tmp_path / "stats.png"
    assert main(["dataset", "stats", str(smoke_build), "--png", str(png), "--json"]) == 0
    got = {s["split"]: s for s in json.loads(capsys.readouterr().out)["splits"]}
    assert set(got) == {"train_pbr", "test", "captures"}
    with Image.open(png) as im:
        assert im.size[0] > 600 and im.size[1] > 400  # one row per split, six figures each
    for split in ("train_pbr", "test"):
        figures, sides = [], []
        for sdir in sorted((smoke_build / split).iterdir()):
            infos = jload(sdir / "scene_gt_info.json")
            for f in rgb_files(sdir):
                figures.append(image_figures(f))
                sides += [max(e["bbox_visib"][2:]) + 1 for e in infos[str(int(f.stem))] if e["visib_fract"] >= 0.1]
        s = got[split]
        assert s["images"] == len(figures)
        assert s["saturated_max"] == pytest.approx(max(f[0] for f in figures))
        assert s["mean_value_mean"] == pytest.approx(np.mean([f[1] for f in figures]))
        assert s["visible_instances"] == len(sides)
        assert s["box_side_px_median"] == pytest.approx(float(np.median(sides)))
        assert s["box_at_least_min"] == pytest.approx(float(np.mean(np.array(sides) >= 24)))
        assert 0 < s["pose_coverage"] <= 1
    # the table names every split
    assert main(["dataset", "stats", str(smoke_build), "--png", str(png)]) == 0
    table = capsys.readouterr().out
    assert all(line.split()[0] in table for line in ("train_pbr", "test", "captures"))


def test_dataset_stats_without_an_index_fails_in_one_line(tmp_path, capsys):
    assert main(["dataset", "stats", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "dataset.json" in err and err.count("\n") == 1
