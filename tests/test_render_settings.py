"""Render presets, light-path guard for glass, and device selection (real renders)."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from PIL import Image

from conftest import REPO, build, smoke_data, write_manifest
from nerfpose.spec.manifest import load_manifest
from nerfpose.spec.render_presets import BLENDERPROC_LIGHT_PATHS, PRESETS


def _glass_manifest(tmp, name, render):
    data = smoke_data(
        objects=[{"id": 1, "mesh": {"procedural": "jar"}, "shader": "glass/clear"}],
        capture={"resolution": [32, 32], "spheres": {"radii": [1.5, 2.0, 2.6], "elevations_deg": [0, 30], "azimuths": 2},
                 "splits": {"val": 0.0, "test": 0.0}},
        render=render,
        scenes=None,  # captures only: these tests look at the glass in the capture room
    )
    data["render"] = render
    return write_manifest(tmp / f"{name}.yaml", data)


def _object_to_wall_ratio(capture) -> float:
    t = json.loads((capture / "transforms.json").read_text())
    ratios = []
    for fr in t["frames"]:
        rgb = np.asarray(Image.open(capture / fr["file_path"]).convert("RGB"), dtype=np.float64) / 255.0
        mask = np.asarray(Image.open(capture / fr["mask_path"])) > 127
        ratios.append(rgb[mask].mean() / rgb[~mask].mean())
    return float(np.mean(ratios))


def test_draft_glass_is_not_dark_and_the_guard_catches_blenderproc_paths(tmp_path):
    draft = build(_glass_manifest(tmp_path, "draft", {"preset": "draft"}), tmp_path / "draft")
    dark = build(_glass_manifest(tmp_path, "bproc", {"preset": "draft", "light_paths": BLENDERPROC_LIGHT_PATHS}), tmp_path / "bproc")
    good = _object_to_wall_ratio(draft / "captures" / "obj_000001")
    bad = _object_to_wall_ratio(dark / "captures" / "obj_000001")
    assert good > 0.75, f"draft glass / wall brightness {good:.2f}"
    assert bad < 0.6 * good, f"BlenderProc-style paths should render glass dark: {bad:.2f} vs {good:.2f}"


def test_presets_fill_gaps_and_overrides_win(tmp_path):
    path = _glass_manifest(tmp_path, "m", {"preset": "final", "samples": 77, "light_paths": {"glossy": 3}})
    r = load_manifest(path).render
    assert r.samples == 77 and r.light_paths.glossy == 3
    assert r.light_paths.transmission == PRESETS["final"]["light_paths"]["transmission"]
    assert r.denoise_prefilter == PRESETS["final"]["denoise_prefilter"]
    assert load_manifest(_glass_manifest(tmp_path, "d", {})).render.samples == PRESETS["default"]["samples"]


def test_explicit_gpu_without_one_fails_before_rendering(tmp_path):
    path = _glass_manifest(tmp_path, "cuda", {"preset": "draft", "device": "cuda"})
    proc = subprocess.run([sys.executable, "-m", "nerfpose.cli", "dataset", "build", str(path), "--out", str(tmp_path / "o")],
                          capture_output=True, text=True, cwd=REPO)
    assert proc.returncode == 2, proc.stderr
    assert "render.device: 'cuda' requested but Cycles finds no CUDA device" in proc.stderr
    assert not (tmp_path / "o").exists()


def test_auto_device_falls_back_to_cpu_and_says_so(tmp_path):
    path = _glass_manifest(tmp_path, "auto", {"preset": "draft", "samples": 1, "device": "auto"})
    proc = subprocess.run([sys.executable, "-m", "nerfpose.cli", "dataset", "build", str(path), "--out", str(tmp_path / "o"), "--quiet"],
                          capture_output=True, text=True, cwd=REPO)
    assert proc.returncode == 0, proc.stderr
    cj = json.loads((tmp_path / "o" / "captures" / "obj_000001" / "capture.json").read_text())
    log = (tmp_path / "o" / "logs" / "capture__obj_000001.log").read_text()
    try:
        import torch
        has_gpu = torch.cuda.is_available()
    except ImportError:
        has_gpu = False
    if has_gpu:
        assert cj["render"]["device_used"] != "CPU"
    else:
        assert cj["render"]["device_used"] == "CPU (auto: no GPU found)"
        assert "device: CPU (auto: no GPU found)" in log
        assert "no GPU found by Cycles, rendering on the CPU" in proc.stderr
