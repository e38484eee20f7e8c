"""Mesh libraries and path variables: manifests/paper.yaml plans on BOP-style model folders."""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh
import yaml

from conftest import REPO
from nerfpose.farm.build import prepare
from nerfpose.cli import main
from nerfpose.spec.manifest import ManifestError, load_manifest

LIBS = {"YCBV_MODELS": 3, "HOPE_MODELS": 2, "HB_MODELS": 2, "RUAPC_MODELS": 1, "TLESS_MODELS": 2}


def bop_models_folder(folder, n):
    """A tiny BOP models/ folder: boxes in mm, one with a discrete symmetry in models_info."""
    folder.mkdir(parents=True)
    info = {}
    for i in range(1, n + 1):
        box = trimesh.creation.box(extents=[40.0 + 10 * i, 30.0, 20.0])
        box.export(folder / f"obj_{i:06d}.ply")
        flip = np.diag([-1.0, -1.0, 1.0, 1.0])  # 180 degrees about z: a box's true symmetry
        info[str(i)] = {"diameter": float(np.linalg.norm(box.extents)), "symmetries_discrete": [flip.ravel().tolist()]}
    (folder / "models_info.json").write_text(json.dumps(info))


@pytest.fixture()
def bop_env(tmp_path, monkeypatch):
    for var, n in LIBS.items():
        bop_models_folder(tmp_path / var.lower() / "models", n)
        monkeypatch.setenv(var, str(tmp_path / var.lower() / "models"))
    return tmp_path


def test_paper_manifest_expands_libraries_and_plans(bop_env, capsys):
    m = load_manifest(REPO / "manifests" / "paper.yaml")
    ids = [o.id for o in m.objects]
    assert ids == [101, 102, 103, 201, 202, 301, 302, 401, 501, 502]
    assert all(o.shader.startswith("glass/") for o in m.objects)
    prep = prepare(REPO / "manifests" / "paper.yaml")
    first = prep.assets[101]
    assert first.mesh.extents.max() == pytest.approx(0.05)  # mm converted to metres
    assert len(first.symmetries_discrete) == 1
    assert main(["dataset", "plan", str(REPO / "manifests" / "paper.yaml")]) == 0
    out = capsys.readouterr().out
    assert "capture/obj_000101" in out and "capture/obj_000502" in out


def test_unset_path_variable_names_the_field(tmp_path, monkeypatch):
    for var in LIBS:
        monkeypatch.delenv(var, raising=False)
    with pytest.raises(ManifestError) as exc:
        load_manifest(REPO / "manifests" / "paper.yaml")
    assert "objects[0].library.folder: environment variable YCBV_MODELS is not set" in str(exc.value)


def test_library_errors(tmp_path, monkeypatch):
    bop_models_folder(tmp_path / "lib", 2)
    base = yaml.safe_load((REPO / "manifests" / "smoke.yaml").read_text())
    base.pop("output")
    cases = [
        ({"library": {"folder": "lib", "ids": [7]}, "shader": "glass/clear"}, "objects[0].library.ids: no model obj_000007.ply"),
        ({"library": {"folder": "nowhere"}, "shader": "glass/clear"}, "objects[0].library.folder: expected a folder"),
        ({"library": {"folder": "lib"}, "id": 3, "shader": "glass/clear"}, "objects[0].id: a library takes"),
        ({"library": {"folder": "lib", "id_offset": 0}, "shader": "glass/clear"}, "duplicate object id 1"),
    ]
    for entry, expected in cases:
        data = {**base, "objects": [entry, *base["objects"]]}
        (tmp_path / "m.yaml").write_text(yaml.safe_dump(data))
        with pytest.raises(ManifestError) as exc:
            load_manifest(tmp_path / "m.yaml")
        assert expected in str(exc.value), str(exc.value)
