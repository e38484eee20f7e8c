"""manifests/experiment.yaml: the paper's three splits, novel test objects, captures only where
a NeRF is needed; and the manifest fields it needs (capture.objects, experiment)."""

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


def test_capture_objects_must_be_known_ids(tmp_path):
    data = smoke_data(capture={"objects": [1, 7]})
    with pytest.raises(ManifestError) as exc:
        load_manifest(write_manifest(tmp_path / "m.yaml", data))
    assert "capture.objects[1]" in str(exc.value) and "unknown object id 7" in str(exc.value)
    data = smoke_data(capture={"objects": [2]})
    prep = prepare(write_manifest(tmp_path / "ok.yaml", data))
    assert [j.job_id for j in prep.jobs if j.kind == "nerf_capture"] == ["capture/obj_000002"]
    # the capture spec (and so its hash) does not depend on which other objects are captured
    full = prepare(write_manifest(tmp_path / "all.yaml", smoke_data()))
    hashes = {j.job_id: j.spec_hash for j in full.jobs}
    assert all(hashes[j.job_id] == j.spec_hash for j in prep.jobs)
