"""Same manifest and seed: identical JSON outputs, materials and file hashes (whether the jobs are forks
of the warm server or fresh interpreters); another seed changes them."""

from __future__ import annotations

import json
import os
import subprocess
import sys

from conftest import REPO, build, smoke_data, write_manifest
from nerfpose.farm import launch

JSON_FILES = ["capture.json", "transforms.json", "transforms_train.json", "transforms_val.json", "transforms_test.json"]


def _tiny(seed: int) -> dict:
    return smoke_data(
        seed=seed,
        objects=[{"id": 1, "mesh": {"procedural": "test_tube"}, "shader": "glass/tinted"},
                 {"id": 2, "mesh": {"procedural": "rod"}, "shader": "metal/brushed_aluminium"}],
        capture={"resolution": [16, 16], "spheres": {"radii": [1.5, 2.0, 2.6], "elevations_deg": [-20, 40], "azimuths": 2},
                 "splits": {"val": 0.2, "test": 0.2}},
        render={"samples": 1, "denoise": False},
    )


def _outputs(root):
    out = {}
    for cap in sorted((root / "captures").iterdir()):
        for name in JSON_FILES:
            out[f"{cap.name}/{name}"] = json.loads((cap / name).read_text())
    out["models_info"] = json.loads((root / "models" / "models_info.json").read_text())
    index = json.loads((root / "dataset.json").read_text())
    out["materials"] = [o["material"] for o in index["objects"]]
    out["files"] = index["files"]  # every written file, with its sha256
    return out


def test_same_seed_same_outputs_other_seed_differs(tmp_path):
    m0 = write_manifest(tmp_path / "seed0.yaml", _tiny(0))
    m0b = write_manifest(tmp_path / "seed0_again.yaml", _tiny(0))
    m1 = write_manifest(tmp_path / "seed1.yaml", {**_tiny(1), "scenes": None})  # only its captures are compared
    # a: Blender jobs forked from this process's warm server; b: each job a fresh interpreter
    assert launch.use_family("blender")
    a = _outputs(build(m0, tmp_path / "a"))
    res = subprocess.run([sys.executable, "-m", "nerfpose.cli", "dataset", "build", str(m0b), "--out", str(tmp_path / "b"),
                          "--workers", "1", "--quiet"], cwd=REPO, capture_output=True, text=True,
                         env={**os.environ, launch.FRESH_ENV: "1"})
    assert res.returncode == 0, res.stdout + res.stderr
    b = _outputs(tmp_path / "b")
    c = _outputs(build(m1, tmp_path / "c"))
    assert a == b
    assert a["materials"] != c["materials"]
    assert a["obj_000001/transforms.json"] != c["obj_000001/transforms.json"]
    # seed 0 is a valid seed and the drawn values are within the preset's ranges
    tube = a["materials"][0]
    assert tube["preset"] == "glass/tinted" and 0.95 <= tube["transmission"] <= 1.0
