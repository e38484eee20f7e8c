"""manifests/experiment.yaml: the paper's three splits, novel test objects, captures only where
a NeRF is needed; and the manifest fields it needs (objects[].capture, experiment)."""

from __future__ import annotations

import pytest

from conftest import REPO, smoke_data, write_manifest
from nerfpose.farm.build import prepare
from nerfpose.spec.manifest import ManifestError, load_manifest

EXPERIMENT = REPO / "manifests" / "experiment.yaml"


def test_experiment_manifest_splits_objects_and_captures():
    from nerfpose.spec.scenes import scene_sections

    manifest = load_manifest(EXPERIMENT)
    family = {o.id: o.shader.split("/")[0] for o in manifest.objects}
    sections = {sc.split: sorted(sc.objects) for _, sc in scene_sections(manifest.scenes)}
    assert sorted(sections) == ["pretrain", "test", "train_pbr"]
    pretrain, train, test = sections["pretrain"], sections["train_pbr"], sections["test"]
    assert manifest.experiment["finetune"]["split"] == "train_pbr" and manifest.experiment["test_split"] == "test"
    assert {family[i] for i in pretrain} == {"diffuse"}
    assert {family[i] for i in train} == {family[i] for i in test} == {"glass", "metal"}
    assert not set(train) & set(test)  # novel test objects
    names = {o.id: (o.mesh.procedural, tuple(sorted(o.mesh.params.items()))) for o in manifest.objects}
    assert not {names[i] for i in test} & {names[i] for i in pretrain + train}  # no test shape seen in training
    prep = prepare(EXPERIMENT)
    captured = sorted(j.spec["object"]["id"] for j in prep.jobs if j.kind == "nerf_capture")
    assert captured == sorted(train + test)  # a NeRF for every glass/metal object, none for the opaque ones
    scene_splits = {j.job_id.split("/")[1] for j in prep.jobs if j.kind == "drop_scene"}
    assert scene_splits == {"pretrain", "train_pbr", "test"}
    seeds = {}
    for j in prep.jobs:
        if j.kind == "drop_scene":
            for s in j.spec["scenes"]:
                seeds.setdefault(j.job_id.split("/")[1], set()).add(s["seed"])
    assert not (seeds["pretrain"] & seeds["train_pbr"]) and not (seeds["train_pbr"] & seeds["test"])


def test_capture_false_skips_the_capture_and_nothing_else(tmp_path):
    data = smoke_data()
    data["objects"][0]["capture"] = False
    prep = prepare(write_manifest(tmp_path / "m.yaml", data))
    assert [j.job_id for j in prep.jobs if j.kind == "nerf_capture"] == ["capture/obj_000002"]
    full = prepare(write_manifest(tmp_path / "all.yaml", smoke_data()))
    # the remaining capture and every scene group keep their specs (and so their hashes)
    assert {j.job_id: j.spec_hash for j in prep.jobs} == {j.job_id: j.spec_hash for j in full.jobs if j.job_id != "capture/obj_000001"}
    data["objects"][0]["capture"] = "no"
    with pytest.raises(ManifestError) as exc:
        load_manifest(write_manifest(tmp_path / "bad.yaml", data))
    assert "objects[0].capture" in str(exc.value)


# the libraries' real model counts: the paper manifest's scene sections list every id
PAPER_LIBS = {"YCBV_MODELS": 21, "HOPE_MODELS": 28, "HB_MODELS": 33, "RUAPC_MODELS": 14, "TLESS_MODELS": 30}


def test_paper_scale_experiment_manifest_validates_with_novel_test_objects(tmp_path, monkeypatch):
    from test_manifest_libraries import bop_models_folder

    from nerfpose.experiment.run import load_experiment, split_objects

    for var, n in PAPER_LIBS.items():
        bop_models_folder(tmp_path / var.lower() / "models", n)
        monkeypatch.setenv(var, str(tmp_path / var.lower() / "models"))
    manifest, exp = load_experiment(REPO / "manifests" / "experiment_paper.yaml")
    assert exp.pose.crop == (320, 240) and exp.pose.backbone == "resnet34"
    family = {o.id: o.shader.split("/")[0] for o in manifest.objects}
    train, test, pre = (split_objects(manifest, s) for s in ("train_pbr", "test", "pretrain"))
    assert {family[i] for i in pre} == {"diffuse"} and {family[i] for i in test} == {"glass", "metal"}
    assert not set(train) & set(test) and all(i // 100 in (5, 7) for i in test)  # T-LESS held out
    assert sum(sc.count * sc.views_per_scene for sc in manifest.scenes if sc.split == "train_pbr") == 6000
    assert {o.id for o in manifest.objects if o.capture} == set(train) | set(test)
