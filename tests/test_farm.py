"""Batch farm: kill and resume, locks, verify, crashes and retries, Dask, selective reruns."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from conftest import REPO, build, smoke_data, write_manifest
from nerfpose.farm.build import prepare, status, write_models
from nerfpose.cli import main
from nerfpose.farm.run import run_job, run_local
from nerfpose.farm.index import load_index, verify, write_index


def farm_manifest(tmp: Path, views_az: int = 4, **render) -> Path:
    data = smoke_data(
        scenes=None,  # captures only: these tests count jobs
        objects=[{"id": 1, "mesh": {"procedural": "rod"}, "shader": "metal/chrome"},
                 {"id": 2, "mesh": {"procedural": "jar"}, "shader": "glass/clear"}],
        capture={"resolution": [16, 16], "spheres": {"radii": [1.5, 2.0, 2.6], "elevations_deg": [-20, 10, 40, 70], "azimuths": views_az},
                 "splits": {"val": 0.1, "test": 0.1}},
        render={"samples": 1, "denoise": False, **render},
    )
    return write_manifest(tmp / "farm.yaml", data)


def cli(*args, **kw) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "nerfpose.cli", *args], capture_output=True, text=True, cwd=REPO, **kw)


def _wait_for(cond, timeout=120.0, what=""):
    t0 = time.monotonic()
    while not cond():
        if time.monotonic() - t0 > timeout:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.05)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a zombie is dead for our purposes
        return "Z" not in Path(f"/proc/{pid}/stat").read_text().split(")")[1].split()[0]
    except OSError:
        return False


def _children(pid: int) -> list[int]:
    out = subprocess.run(["pgrep", "-P", str(pid)], capture_output=True, text=True).stdout.split()
    return [int(p) for p in out]


def _descendants(pid: int) -> list[int]:
    """Children, grandchildren...: a job may be forked from a fork server the build started."""
    found, todo = [], _children(pid)
    while todo:
        p = todo.pop()
        found.append(p)
        todo += _children(p)
    return found


def _signal_all(pids: list[int], sig: int) -> None:
    for p in pids:
        try:
            os.kill(p, sig)
        except ProcessLookupError:
            pass


def test_kill_resume_lock_and_verify(tmp_path):
    manifest = farm_manifest(tmp_path, views_az=10)  # 120 views per job: long enough to kill mid-render
    out = tmp_path / "out"
    first = subprocess.Popen([sys.executable, "-m", "nerfpose.cli", "dataset", "build", str(manifest), "--out", str(out), "--quiet"],
                             cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    done_marker = out / "captures" / "obj_000001" / "_complete.json"
    work = out / ".work"
    _wait_for(lambda: done_marker.is_file() and any(work.glob("capture__obj_000002-*/captures/obj_000002/images/*.png")),
              what="job 1 done and job 2 rendering")
    # Freeze job 2 mid-render: the lock check below takes seconds, in which a fast machine would
    # otherwise finish the job, and the kill would no longer be mid-render. (The build commits a
    # job's folder itself, so a frozen job cannot complete.)
    job_procs = _descendants(first.pid)
    _signal_all(job_procs, signal.SIGSTOP)
    # a second build into the same folder refuses while the first one runs
    second = cli("dataset", "build", str(manifest), "--out", str(out), "--quiet")
    assert second.returncode == 3 and "another build is writing here" in second.stderr and str(first.pid) in second.stderr
    first.send_signal(signal.SIGKILL)
    first.wait()
    _signal_all(job_procs, signal.SIGCONT)
    for pid in job_procs:  # the job process dies with its build (no orphan keeps rendering)
        _wait_for(lambda: not _alive(pid), timeout=10, what=f"job process {pid} to die")
    assert not (out / "captures" / "obj_000002").exists()
    assert (out / ".build.lock").is_file()  # the killed build's lock file is left behind...
    mtime_obj1 = {p: p.stat().st_mtime_ns for p in (out / "captures" / "obj_000001").rglob("*")}

    rerun = cli("dataset", "build", str(manifest), "--out", str(out), "--quiet")
    assert rerun.returncode == 0, rerun.stderr
    assert "took over a stale lock" in rerun.stderr  # ...and taken over as stale
    assert "1 jobs rendered, 1 up to date, 0 failed" in rerun.stdout
    assert {p: p.stat().st_mtime_ns for p in (out / "captures" / "obj_000001").rglob("*")} == mtime_obj1
    assert not work.exists()
    index = load_index(out)
    assert all(not f["path"].startswith(".work") for f in index["files"])
    assert len(index["shards"]) == 2 and index["incomplete_jobs"] == []
    assert cli("dataset", "verify", str(out)).returncode == 0

    # corrupt one rendered file and delete another: verify names both and fails
    png = out / "captures" / "obj_000002" / "images" / "0003.png"
    png.write_bytes(png.read_bytes()[:-10] + b"0123456789")
    (out / "captures" / "obj_000001" / "depth" / "0005.exr").unlink()
    res = cli("dataset", "verify", str(out))
    assert res.returncode == 1
    assert "changed: captures/obj_000002/images/0003.png" in res.stdout
    assert "missing: captures/obj_000001/depth/0005.exr" in res.stdout
    assert sorted(verify(out)) == sorted(res.stdout.strip().splitlines())


def test_crash_is_retried_and_reported_while_others_complete(tmp_path):
    prep = prepare(farm_manifest(tmp_path))
    out = (tmp_path / "out").resolve()
    out.mkdir()
    write_models(prep.manifest, prep.assets, out)
    # The validator loaded the mesh; the file then breaks under the job (as a truncated copy on a
    # network disk would): the job process itself crashes on it.
    (out / "models" / "obj_000002.ply").write_text("ply\nformat ascii 1.0\nelement vertex 99\nend_header\n1 2\n")
    results = {r.job_id: r for r in run_local(out, prep.jobs, workers=2, timeout_s=120, retries=1, on_result=lambda r: None)}
    bad, good = results["capture/obj_000002"], results["capture/obj_000001"]
    assert good.status == "done"
    assert bad.status == "failed" and bad.attempts == 2
    assert "exit code 1" in bad.reason and "obj_000002.ply" in bad.reason  # exit code and the log's last lines
    index = write_index(out, prep.manifest_path, prep.manifest, prep.jobs)
    assert [s["job_id"] for s in index["shards"]] == ["capture/obj_000001"]
    assert index["incomplete_jobs"] == ["capture/obj_000002"]
    assert all(f["path"].startswith(("models/", "models_eval/", "captures/obj_000001/", "records/"))
               or f["path"] in ("camera.json", "dataset_info.md") for f in index["files"])
    assert verify(out) == []
    # records list the complete capture's frames only
    frames = [json.loads(ln) for ln in (out / "records" / "nerf_frames.jsonl").read_text().splitlines()]
    assert len(frames) == prep.jobs[0].n_images and {f["object_id"] for f in frames} == {1}
    # status: reads the plan record written by a build; write one the way build() does
    from nerfpose.farm.build import write_plan_record
    write_plan_record(out, prep)
    rows, _ = status(out)
    assert {r["job_id"]: r["state"] for r in rows} == {"capture/obj_000001": "done", "capture/obj_000002": "failed"}


def test_timeout_gives_a_reason_and_leaves_nothing(tmp_path):
    prep = prepare(farm_manifest(tmp_path))
    out = (tmp_path / "out").resolve()
    out.mkdir()
    write_models(prep.manifest, prep.assets, out)
    res = run_job(out, prep.jobs[0], timeout_s=0.3, retries=0)
    assert res.status == "failed" and "timed out after 0.3 s" in res.reason
    assert not (out / "captures").exists() and not any((out / ".work").glob("*"))


def test_changing_one_shader_reruns_only_that_object(tmp_path):
    manifest = farm_manifest(tmp_path, views_az=2)
    out = tmp_path / "out"
    build(manifest, out)
    before = {p: p.stat().st_mtime_ns for p in (out / "captures" / "obj_000001").rglob("*")}
    data = yaml.safe_load(manifest.read_text())
    data["objects"][1]["shader"] = "glass/frosted"
    manifest.write_text(yaml.safe_dump(data))
    res = cli("dataset", "build", str(manifest), "--out", str(out), "--log-format", "json")
    assert res.returncode == 0, res.stderr
    events = [json.loads(ln) for ln in res.stdout.splitlines() if ln.startswith("{")]
    assert [e["job_id"] for e in events if e["event"] == "job"] == ["capture/obj_000002"]
    assert events[-1]["event"] == "build" and events[-1]["rendered"] == 1 and events[-1]["up_to_date"] == 1
    assert {p: p.stat().st_mtime_ns for p in (out / "captures" / "obj_000001").rglob("*")} == before
    mat = json.loads((out / "captures" / "obj_000002" / "capture.json").read_text())["material"]
    assert mat["preset"] == "glass/frosted"
    # a rerun with nothing changed renders nothing
    assert "0 jobs rendered, 2 up to date" in cli("dataset", "build", str(manifest), "--out", str(out), "--quiet").stdout


def test_plan_prints_jobs_images_and_estimate(capsys):
    assert main(["dataset", "plan", str(REPO / "manifests" / "default.yaml")]) == 0
    out = capsys.readouterr().out
    total = sum(j.n_images for j in prepare(REPO / "manifests" / "default.yaml").jobs)
    assert "capture/obj_000001" in out and "scenes/train_pbr/group_000000" in out and f"{total} images" in out and "about" in out
    assert main(["dataset", "plan", str(REPO / "manifests" / "smoke.yaml"), "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert all(r["estimate_s"] > 0 for r in rows)


@pytest.fixture(scope="module")
def dask_cluster():
    from distributed import LocalCluster

    with LocalCluster(n_workers=2, threads_per_worker=1, host="127.0.0.1", processes=True,
                      dashboard_address=None, silence_logs=40) as cluster:
        yield cluster


def _annotations(root: Path) -> dict:
    index = load_index(root)
    json_files = {f["path"]: f["sha256"] for f in index["files"] if f["path"].endswith((".json", ".jsonl", ".ply"))}
    return {"objects": index["objects"], "shards": index["shards"], "records": index["records"],
            "json_files": json_files, "manifest": index["manifest"]["sha256"]}


def test_dask_local_cluster_builds_the_same_index(tmp_path, dask_cluster, smoke_build):
    out = tmp_path / "dask"
    from nerfpose.farm.build import build as run_build

    assert run_build(REPO / "manifests" / "smoke.yaml", out, scheduler=dask_cluster.scheduler_address, progress=False) == 0
    assert dask_cluster.scheduler_address.startswith("tcp://127.0.0.1:")
    a, b = _annotations(smoke_build), _annotations(out)
    assert a == b
    for name in ("nerf_frames.jsonl", "scene_images.jsonl"):
        assert (smoke_build / "records" / name).read_text() == (out / "records" / name).read_text()
    assert verify(out) == []


def test_shader_change_touches_only_the_jobs_showing_the_object(tmp_path):
    """Reruns follow spec hashes: after a shader change only the object's capture and the
    scene groups that contain it get new hashes (and so rerun)."""
    data = smoke_data(objects=[{"id": i, "mesh": {"procedural": p}, "shader": "glass/clear"}
                               for i, p in ((1, "beaker"), (2, "rod"), (3, "jar"), (4, "bowl"))],
                      scenes={"count": 8, "scenes_per_job": 1, "objects_per_scene": [1, 2]})
    before = {j.job_id: j for j in prepare(write_manifest(tmp_path / "a.yaml", data)).jobs}
    data["objects"][2]["shader"] = "glass/frosted"
    after = {j.job_id: j for j in prepare(write_manifest(tmp_path / "b.yaml", data)).jobs}
    changed = {jid for jid in before if before[jid].spec_hash != after[jid].spec_hash}
    showing = {jid for jid, j in before.items() if j.kind == "drop_scene"
               and any(o["id"] == 3 for s in j.spec["scenes"] for o in s["objects"])}
    assert 0 < len(showing) < 8  # the draw gives both kinds of scene
    assert changed == {"capture/obj_000003"} | showing
