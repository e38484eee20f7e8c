"""``nerfpose nerf train-all``: every captured object's NeRF as a farm job, resumable, indexed."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from conftest import REPO
from nerfpose.farm.hashing import sha256_file
from nerfpose.farm.index import verify

STEPS = "3"  # the farm mechanics are under test, not the NeRF's quality


def train_all(out: Path, *extra: str, **kw) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "nerfpose.cli", "nerf", "train-all", "--dataset", str(out), "--steps", STEPS, *extra],
                          capture_output=True, text=True, cwd=REPO, env={**os.environ, "OMP_NUM_THREADS": "1"}, **kw)


def mtimes(folder: Path) -> dict:
    return {p.name: p.stat().st_mtime_ns for p in folder.iterdir()}


@pytest.fixture()
def dataset(tmp_path, smoke_build) -> Path:
    out = tmp_path / "out"
    shutil.copytree(smoke_build, out)  # the session's build is shared: train into a copy
    return out


def test_train_all_trains_indexes_skips_and_reruns_only_what_is_missing(dataset):
    res = train_all(dataset, "--workers", "2")
    assert res.returncode == 0, res.stderr
    index = json.loads((dataset / "nerf" / "index.json").read_text())
    data = json.loads((dataset / "dataset.json").read_text())
    captured = sorted(o["id"] for o in data["objects"] if o["capture"])
    assert captured == [1, 2] and [e["object_id"] for e in index["objects"]] == captured
    for e in index["objects"]:
        ckpt = dataset / e["checkpoint"]["path"]
        assert e["checkpoint"]["path"] == f"nerf/obj_{e['object_id']:06d}/checkpoint.pt"  # nerf train's default folder
        assert e["checkpoint"]["sha256"] == sha256_file(ckpt) and e["checkpoint"]["size"] == ckpt.stat().st_size
        assert e["steps"] == int(STEPS) and np.isfinite(e["test_psnr"]) and e["test_views"] > 0
        import torch

        meta = torch.load(ckpt, map_location="cpu", weights_only=True)["meta"]
        assert meta["object_id"] == e["object_id"] and meta["capture"] == e["capture"]
        capture_files = {f["path"]: f["sha256"] for f in data["files"]}
        assert meta["capture_sha256"] == {n: capture_files[f"{e['capture']}/{n}"] for n in ("transforms.json", "capture.json")}
    assert verify(dataset) == []  # the dataset index's own checks still pass
    before = {i: mtimes(dataset / "nerf" / f"obj_{i:06d}") for i in captured}

    # a rerun trains nothing
    res = train_all(dataset)
    assert res.returncode == 0 and "2 up to date, 0 to train" in res.stdout
    assert {i: mtimes(dataset / "nerf" / f"obj_{i:06d}") for i in captured} == before

    # each job's torch threads: the cores shared out among the workers, unless --threads says
    log = (dataset / "logs" / "nerf__obj_000001.log").read_text()
    assert f"{max(1, (os.cpu_count() or 1) // 2)} torch thread(s)" in log

    # a removed checkpoint folder retrains that object only (here on the one thread asked for)
    shutil.rmtree(dataset / "nerf" / "obj_000002")
    res = train_all(dataset, "--threads", "1")
    assert res.returncode == 0 and "1 up to date, 1 to train" in res.stdout and "nerf/obj_000002: done" in res.stdout
    assert "1 torch thread(s)" in (dataset / "logs" / "nerf__obj_000002.log").read_text()
    assert mtimes(dataset / "nerf" / "obj_000001") == before[1]
    assert [e["object_id"] for e in json.loads((dataset / "nerf" / "index.json").read_text())["objects"]] == [1, 2]

    # other settings (more steps) are another spec: the object asked for retrains
    res = subprocess.run([sys.executable, "-m", "nerfpose.cli", "nerf", "train-all", "--dataset", str(dataset), "--steps", "4",
                          "--objects", "1"], capture_output=True, text=True, cwd=REPO)
    assert res.returncode == 0 and "0 up to date, 1 to train" in res.stdout
    assert json.loads((dataset / "nerf" / "obj_000001" / "train_result.json").read_text())["steps"] == 4
    index = json.loads((dataset / "nerf" / "index.json").read_text())
    assert [e["object_id"] for e in index["objects"]] == [1] and index["incomplete_jobs"] == ["nerf/obj_000002"]


def test_killed_run_leaves_no_partial_checkpoint_and_resumes(dataset):
    proc = subprocess.Popen([sys.executable, "-m", "nerfpose.cli", "nerf", "train-all", "--dataset", str(dataset), "--steps", "2000",
                             "--objects", "1"],
                            cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    log = dataset / "logs" / "nerf__obj_000001.log"
    t0 = time.monotonic()
    while not (log.is_file() and "train views" in log.read_text()):  # the job is training
        assert time.monotonic() - t0 < 120 and proc.poll() is None, "training never started"
        time.sleep(0.1)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert not (dataset / "nerf" / "obj_000001").exists()  # only a complete run is renamed into place
    res = train_all(dataset, "--objects", "1")
    assert res.returncode == 0 and "0 up to date, 1 to train" in res.stdout, res.stderr
    assert not list((dataset / ".work").glob("nerf__*"))  # the killed run's work folder and spec file are gone
    assert [e["object_id"] for e in json.loads((dataset / "nerf" / "index.json").read_text())["objects"]] == [1]


def test_unknown_object_is_one_line_naming_it(dataset):
    res = train_all(dataset, "--objects", "1,7")
    assert res.returncode == 2 and "object 7 has no capture" in res.stderr and len(res.stderr.strip().splitlines()) == 1
    assert not (dataset / "nerf").exists()


def test_dask_local_cluster_trains_through_the_same_runner(dataset):
    from distributed import LocalCluster

    from nerfpose.nerf.train_all import train_all as run_train_all

    with LocalCluster(n_workers=1, threads_per_worker=1, host="127.0.0.1", processes=True,
                      dashboard_address=None, silence_logs=40) as cluster:
        assert cluster.scheduler_address.startswith("tcp://127.0.0.1:")
        assert run_train_all(dataset, scheduler=cluster.scheduler_address, steps=int(STEPS), object_ids=[2], quiet=True) == 0
    index = json.loads((dataset / "nerf" / "index.json").read_text())
    # the index covers every captured object at these settings; object 1 was not trained here
    assert [e["object_id"] for e in index["objects"]] == [2] and index["incomplete_jobs"] == ["nerf/obj_000001"]
