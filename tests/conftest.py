"""Shared fixtures: real builds of small manifests (real bpy renders, no mocks)."""

from __future__ import annotations

import os
from pathlib import Path

# `make test` runs two pytest processes on two cores: one torch/OpenMP thread each, and the same
# for the child processes tests start (pose and NeRF CLIs), else four spinning threads share two
# cores and every parallel region stalls. Set before torch is imported anywhere.
if os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1") != "1":
    os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np
import pytest
import trimesh
import yaml

REPO = Path(__file__).resolve().parent.parent


def load_benchmark(name: str):
    """benchmarks/<name>.py as a module (the benchmarks are scripts, not a package)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location(name, REPO / "benchmarks" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


SMOKE = REPO / "manifests" / "smoke.yaml"

# Seconds of work of the slow test files (pytest --durations=0 on the 2-core machine, rounded). With
# `make test`'s `--dist loadfile --no-loadscope-reorder`, pytest-xdist hands files out in collection
# order, so sorting them longest first lets the short files fill the end, where xdist's default
# (most tests first) left test_experiment.py, 6 tests and the longest file, for last while the
# other process idled. Only the wall time depends on this list; files not in it keep their order.
FILE_SECONDS = {"test_experiment.py": 210, "test_nerf_train_all.py": 150, "test_nerf_train.py": 125,
                "test_farm.py": 105, "test_scenes.py": 85, "test_scene_quality.py": 80, "test_pose_training.py": 70,
                "test_determinism.py": 55, "test_pose_renderers.py": 40, "test_render_settings.py": 35,
                "test_user_meshes.py": 30, "test_manifest_libraries.py": 20, "test_diffuse.py": 18}


def pytest_collection_modifyitems(config, items):
    items.sort(key=lambda item: -FILE_SECONDS.get(item.path.name, 0))  # stable: each file's tests keep their order


def write_manifest(path: Path, data: dict) -> Path:
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def smoke_data(**overrides) -> dict:
    """smoke.yaml as a dict, with top-level sections replaced or merged by ``overrides``."""
    data = yaml.safe_load(SMOKE.read_text())
    data.pop("output", None)
    for key, value in overrides.items():
        if isinstance(value, dict) and isinstance(data.get(key), dict):
            data[key] = {**data[key], **value}
        else:
            data[key] = value
    return data


def build(manifest: Path, out: Path) -> Path:
    from nerfpose.farm.build import build as run_build

    assert run_build(manifest, out, workers=1, progress=False) == 0
    return out


@pytest.fixture()
def one_torch_thread():
    """Torch on one thread for the test: two threads on a busy 2-core machine spin and run slower."""
    import torch

    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


@pytest.fixture(scope="session")
def smoke_build(tmp_path_factory) -> Path:
    """manifests/smoke.yaml built once per test run, shared by the pytest-xdist workers (the first
    to ask builds it under a file lock; tests only read it, those that write copy it first)."""
    if not os.environ.get("PYTEST_XDIST_WORKER"):  # not under xdist
        return build(SMOKE, tmp_path_factory.mktemp("smoke") / "out")
    from filelock import FileLock

    shared = tmp_path_factory.getbasetemp().parent  # the run's folder, common to all workers
    out, done = shared / "smoke_build" / "out", shared / "smoke_build" / "built"
    with FileLock(str(shared / "smoke_build.lock")):
        if not done.is_file():  # a build that failed in another worker resumes here
            build(SMOKE, out)
            done.touch()
    return out


@pytest.fixture(scope="module")
def smoke_pose_data(smoke_build):
    """(smoke build, its PoseObjectSamples, mesh renderers): what the pose training tests train on
    (module scope: each test module gets its own, so none sees another's sample state)."""
    from nerfpose.pose.renderers import load_renderers
    from nerfpose.pose.samples import PoseObjectSamples

    samples = PoseObjectSamples(smoke_build)
    return smoke_build, samples, load_renderers(smoke_build, "mesh", obj_ids=samples.obj_ids)


def load_model_m(path: Path) -> trimesh.Trimesh:
    """A BOP model PLY (mm) as a trimesh in metres, read independently of the job code."""
    mesh = trimesh.load(path, process=False, force="mesh")
    return trimesh.Trimesh(np.asarray(mesh.vertices) / 1000.0, mesh.faces, process=False)


def raycast(mesh: trimesh.Trimesh, K: np.ndarray, T_world_cam_cv: np.ndarray, w: int, h: int):
    """Independent ray cast through pixel centres (i + 0.5): (hit mask, planar depth in m)."""
    i, j = np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5)
    d_cam = np.stack([(i - K[0, 2]) / K[0, 0], (j - K[1, 2]) / K[1, 1], np.ones_like(i)], -1).reshape(-1, 3)
    d_world = d_cam @ T_world_cam_cv[:3, :3].T
    d_world /= np.linalg.norm(d_world, axis=1, keepdims=True)
    origins = np.broadcast_to(T_world_cam_cv[:3, 3], d_world.shape)
    locs, ray_idx, _ = mesh.ray.intersects_location(origins, d_world, multiple_hits=False)
    hit = np.zeros(w * h, bool)
    depth = np.full(w * h, np.nan)
    hit[ray_idx] = True
    # planar depth: the hit point's z in the OpenCV camera frame
    depth[ray_idx] = (locs - T_world_cam_cv[:3, 3]) @ T_world_cam_cv[:3, 2]
    return hit.reshape(h, w), depth.reshape(h, w)


def iou(a: np.ndarray, b: np.ndarray) -> float:
    return float((a & b).sum() / max(1, (a | b).sum()))
