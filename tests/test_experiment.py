"""``nerfpose experiment``: the whole pipeline on a tiny manifest, its artefacts and tables, kill and
resume, and the experiment section's checks. Real builds, NeRFs, pose runs and evaluations."""

from __future__ import annotations

import json
import math
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from conftest import REPO, write_manifest

CONFIGS = ("MegaPose", "Ours", "Ours(f)")
SLUGS = ("mesh_pretrained", "nerf_pretrained", "nerf_finetuned")
POSE_KEYS = ("AR_BOP", "AR_MSPD", "AR_MSSD", "AR_ADD", "AR_ADI")
BOX_KEYS = ("IoU25", "IoU50", "IoU75", "5deg2cm", "5deg5cm", "10deg2cm", "10deg5cm")


def tiny_experiment() -> dict:
    """One glass fine-tuning object; a novel glass and a novel metal test object; one opaque
    pretraining object. Everything at the smallest sizes that still exercise every step."""
    section = {"split": "pretrain", "objects": [21], "count": 1, "scenes_per_job": 1, "objects_per_scene": [1, 2],
               "views_per_scene": 2, "resolution": [48, 48], "fov_deg": 50,
               "camera": {"box_px": [20, 36], "elevation_deg": [30, 70], "min_distance_m": 0.01}}
    return {
        "version": 1, "name": "tiny_experiment", "seed": 0,
        "objects": [{"id": 1, "mesh": {"procedural": "beaker"}, "shader": "glass/clear"},
                    {"id": 11, "mesh": {"procedural": "jar"}, "shader": "glass/tinted"},
                    {"id": 12, "mesh": {"procedural": "bracket"}, "shader": "metal/brushed_aluminium"},
                    {"id": 21, "mesh": {"procedural": "bowl"}, "shader": "diffuse/matte_plastic", "capture": False}],
        "capture": {"resolution": [24, 24], "fov_deg": 40,
                    "spheres": {"radii": [1.5, 2.0, 2.6], "unit": "diameter", "elevations_deg": [0, 40], "azimuths": 3},
                    "splits": {"val": 0.0, "test": 0.2}},
        "render": {"preset": "draft", "samples": 2, "denoise": False, "device": "cpu"},
        "scenes": [section, {**section, "split": "train_pbr", "objects": [1]},
                   # one test image, one glass and one metal target: the estimates dominate this file's time
                   {**section, "split": "test", "objects": [11, 12], "objects_per_scene": [2, 2], "views_per_scene": 1}],
        "experiment": {"pretrain": {"split": "pretrain", "renderer": "mesh", "coarse_steps": 2, "refiner_steps": 2,
                                    "source": "mixed", "lr_decay_at": [0.5], "render_input": "rgb+normals"},
                       "finetune": {"split": "train_pbr", "renderer": "nerf", "coarse_steps": 1, "refiner_steps": 1,
                                    "loss_scale": "balanced", "rotation_weight": 2.0},
                       "nerf": {"steps": 2}, "pose": {"backbone": "narrow", "crop": [32, 24], "batch_size": 2, "iterations": 1,
                                "pose_hypotheses": 2, "mirror_average": True},
                       "overlay_images": 2},
    }


def experiment(manifest: Path, out: Path, *extra: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "nerfpose.cli", "experiment", str(manifest), "--out", str(out), *extra],
                          capture_output=True, text=True, cwd=REPO)


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> tuple[Path, Path]:
    """One uninterrupted run: (manifest, experiment folder)."""
    tmp = tmp_path_factory.mktemp("experiment")
    manifest = write_manifest(tmp / "tiny.yaml", tiny_experiment())
    res = experiment(manifest, tmp / "ref")
    assert res.returncode == 0, res.stdout + res.stderr
    return manifest, tmp / "ref"


def test_every_artefact_exists_and_every_cell_is_computed_from_the_results(reference):
    from nerfpose.eval.report import run_eval

    _, out = reference
    for name in ("experiment.md", "experiment.json", "ar_bop.png", "overlays.png", "dataset/nerf/index.json"):
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    report = json.loads((out / "experiment.json").read_text())
    assert [c["name"] for c in report["configurations"]] == list(CONFIGS)
    assert report["test_objects"] == {"11": "glass/tinted", "12": "metal/brushed_aluminium"}
    md = (out / "experiment.md").read_text()
    for slug in SLUGS:  # the manifest's pose_hypotheses and mirror_average reached every estimate
        command = (out / "logs" / f"estimate_{slug}.log").read_text().splitlines()[0]
        assert "--pose-hypotheses 2" in command and "--mirror-average" in command
    for cfg, slug in zip(CONFIGS, SLUGS):
        csv = out / "results" / f"{slug}.csv"
        assert csv.is_file() and len(csv.read_text().splitlines()) > 1
        for mat in ("glass", "metal", "all"):
            cell = report["tables"][cfg][mat]
            for key in POSE_KEYS + BOX_KEYS:
                assert isinstance(cell[key], float) and 0.0 <= cell[key] <= 1.0 and not math.isnan(cell[key])
            # recomputed here from the CSV and the targets file: the table holds exactly that
            again = run_eval(str(csv), str(out / "dataset"), out_dir=str(out / "check" / slug / mat), split="test",
                             targets_path=str(out / "eval" / f"targets_{mat}.json"), echo=False)
            assert {k: again[k] for k in POSE_KEYS + BOX_KEYS} == {k: cell[k] for k in POSE_KEYS + BOX_KEYS}
            lo, hi = cell["AR_BOP_ci95"]
            assert lo <= cell["AR_BOP"] + 1e-9 and cell["AR_BOP"] <= hi + 1e-9
            row = next(ln for ln in md.splitlines() if ln.startswith(f"| {mat} | {cfg} | "))
            assert row.split(" | ")[2] == f"{100 * cell['AR_BOP']:.1f}"
    # the paired differences are differences of the table's AR_BOP cells, their intervals hold them
    assert set(report["comparisons"]) == {"Ours - MegaPose", "Ours(f) - Ours", "Ours(f) - MegaPose"}
    for name, per in report["comparisons"].items():
        other, base = name.split(" - ")
        for mat in ("glass", "metal", "all"):
            d = per[mat]
            want = report["tables"][other][mat]["AR_BOP"] - report["tables"][base][mat]["AR_BOP"]
            assert abs(d["difference"] - want) < 1e-12
            assert d["ci95"][0] - 1e-9 <= d["difference"] <= d["ci95"][1] + 1e-9
            assert 0.0 <= d["p_better"] + d["p_worse"] <= 1.0
            assert f"| {name} | {mat} | {100 * want:+.1f} |" in md
    # a configuration against itself: exactly no difference, in every resample
    from nerfpose.experiment.report import paired_bootstrap_difference

    same = out / "results" / f"{SLUGS[1]}.csv"
    d = paired_bootstrap_difference(str(same), str(same), out / "dataset", "test", str(out / "eval" / "targets_all.json"), n=50)
    assert d["difference"] == 0.0 and d["ci95"] == [0.0, 0.0] and d["p_better"] == d["p_worse"] == 0.0
    # materials split the targets: glass + metal = all
    targets = {m: json.loads((out / "eval" / f"targets_{m}.json").read_text()) for m in ("glass", "metal", "all")}
    assert {t["obj_id"] for t in targets["glass"]} == {11} and {t["obj_id"] for t in targets["metal"]} == {12}
    assert len(targets["glass"]) + len(targets["metal"]) == len(targets["all"]) > 0
    # the NeRFs of every glass/metal object, none of the opaque one
    nerfs = json.loads((out / "dataset" / "nerf" / "index.json").read_text())
    assert [e["object_id"] for e in nerfs["objects"]] == [1, 11, 12]
    index = json.loads((out / "dataset" / "dataset.json").read_text())
    assert {o["id"]: o["capture"] is not None for o in index["objects"]} == {1: True, 11: True, 12: True, 21: False}
    # fine-tuning started from the pretrained networks
    import torch

    for net in ("coarse", "refiner"):
        payload = torch.load(out / "runs" / f"finetune_{net}" / "checkpoint.pt", map_location="cpu", weights_only=False)
        assert payload["extra"]["init_from"] == str(out / "runs" / f"pretrain_{net}" / "checkpoint.pt")
        assert payload["train_config"]["split"] == "train_pbr" and payload["train_config"]["renderer"] == "nerf"
    # the stage's refiner loss settings reach the refiner's training (and only it)
    refiner = torch.load(out / "runs" / "finetune_refiner" / "checkpoint.pt", map_location="cpu", weights_only=False)
    assert refiner["train_config"]["loss_scale"] == "balanced" and refiner["train_config"]["rotation_weight"] == 2.0
    pre = torch.load(out / "runs" / "pretrain_refiner" / "checkpoint.pt", map_location="cpu", weights_only=False)
    assert pre["train_config"]["loss_scale"] == "diameter" and pre["train_config"]["rotation_weight"] == 1.0
    # the stage's lr decay reaches both of its networks, as steps of each one's own step count
    for net in ("coarse", "refiner"):
        cfg = torch.load(out / "runs" / f"pretrain_{net}" / "checkpoint.pt", map_location="cpu", weights_only=False)["train_config"]
        assert cfg["lr_decay_steps"] == [1] and cfg["lr_decay"] == 0.1
    assert refiner["train_config"]["lr_decay_steps"] == []
    # the pretrain stage's render input reaches both networks; fine-tuning, unset, keeps it (--init)
    for stage in ("pretrain", "finetune"):
        for net in ("coarse", "refiner"):
            payload = torch.load(out / "runs" / f"{stage}_{net}" / "checkpoint.pt", map_location="cpu", weights_only=False)
            assert payload["train_config"]["render_input"] == "rgb+normals", (stage, net)
            assert payload["network_config"]["render_channels"] == 6, (stage, net)


def _wait_for(cond, proc, timeout=300.0, what=""):
    t0 = time.monotonic()
    while not cond():
        assert proc.poll() is None, f"the experiment ended before {what}"
        assert time.monotonic() - t0 < timeout, f"timed out waiting for {what}"
        time.sleep(0.1)


def test_killed_during_nerf_and_finetuning_resumes_to_the_same_networks(reference, tmp_path):
    import torch

    manifest, ref = reference
    out = tmp_path / "killed"
    # The reference's build, pretraining and pretrained estimates are kept (the build's own resume
    # is tested in test_farm.py, a pose run's in test_pose_training.py); the NeRFs, the fine-tuning
    # and the fine-tuned estimate are removed, and the experiment is killed while it trains each.
    shutil.copytree(ref, out)
    for pattern in ("experiment.*", "dataset/nerf", "dataset/logs/nerf__*", "steps/nerf.json", "*/finetune_*",
                    "*/estimate_nerf_finetuned.*", "*/nerf_finetuned*"):
        for path in out.glob(pattern):
            shutil.rmtree(path) if path.is_dir() else path.unlink()
    assert sorted(p.stem for p in (out / "steps").iterdir()) == [
        "build", "estimate_mesh_pretrained", "estimate_nerf_pretrained", "pretrain_coarse", "pretrain_refiner"]
    for stage, cond in (("nerf", lambda: any((out / "dataset" / ".work").glob("nerf__obj_*/nerf"))),
                        ("finetune", lambda: (out / "logs" / "finetune_coarse.log").is_file())):
        proc = subprocess.Popen([sys.executable, "-m", "nerfpose.cli", "experiment", str(manifest), "--out", str(out)],
                                cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        _wait_for(cond, proc, what=f"{stage} to start")
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        assert not (out / "experiment.json").exists()
    # resumed up to the fine-tuning (the estimates are functions of these networks, and the report of
    # the estimates: the test above checks those against the reference folder)
    res = experiment(manifest, out, "--until", "finetune")
    assert res.returncode == 0, res.stdout + res.stderr
    for step in ("build", "nerf", "pretrain_coarse", "pretrain_refiner"):
        assert f"[{step}] up to date" in res.stdout, step
    assert "[finetune_coarse] running" in res.stdout and "estimate" not in res.stdout
    assert not (out / "experiment.json").exists()
    # the NeRFs retrained after a kill and the networks fine-tuned after another are the reference's, bit for bit
    for obj in (1, 11, 12):
        a, b = (torch.load(d / "dataset" / "nerf" / f"obj_{obj:06d}" / "checkpoint.pt", map_location="cpu",
                           weights_only=False)["model"] for d in (ref, out))
        assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a), f"NeRF of object {obj}"
    for net in ("coarse", "refiner"):
        a, b = (torch.load(d / "runs" / f"finetune_{net}" / "checkpoint.pt", map_location="cpu",
                           weights_only=False)["network"] for d in (ref, out))
        assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a), f"fine-tuned {net}"


def test_a_copied_experiment_folder_reads_its_own_files(reference, tmp_path):
    """Step markers hold absolute paths; the report must not follow them back to the old folder."""
    manifest, ref = reference
    out = tmp_path / "copy"
    shutil.copytree(ref, out)
    (out / "experiment.json").unlink()
    res = experiment(manifest, out)
    assert res.returncode == 0 and res.stdout.count("up to date") == 9, res.stdout + res.stderr
    a = json.loads((ref / "experiment.json").read_text())
    b = json.loads((out / "experiment.json").read_text())
    assert a["tables"] == b["tables"]
    assert [c["results"] for c in b["configurations"]] == [str(out / "results" / f"{s}.csv") for s in SLUGS]


def test_experiment_section_errors_name_the_field_before_anything_is_written(tmp_path, capsys):
    from nerfpose.cli import main

    def experiment(manifest: Path, out: Path):  # in-process: these fail before any work
        rc = main(["experiment", str(manifest), "--out", str(out)])
        return subprocess.CompletedProcess([], rc, *capsys.readouterr())

    data = tiny_experiment()
    data["experiment"]["finetune"]["split"] = "train_glass"
    res = experiment(write_manifest(tmp_path / "a.yaml", data), tmp_path / "a")
    assert res.returncode == 2 and "experiment.finetune.split" in res.stderr and "'train_glass'" in res.stderr
    data = tiny_experiment()
    data["scenes"][2]["objects"] = [1, 12]  # object 1 is a fine-tuning object
    res = experiment(write_manifest(tmp_path / "b.yaml", data), tmp_path / "b")
    assert res.returncode == 2 and "experiment.test_split" in res.stderr and "objects [1]" in res.stderr and "novel" in res.stderr
    data = tiny_experiment()
    data["experiment"]["pose"]["iterations"] = -1
    res = experiment(write_manifest(tmp_path / "c.yaml", data), tmp_path / "c")
    assert res.returncode == 2 and "experiment.pose.iterations" in res.stderr
    assert len(res.stderr.strip().splitlines()) == 1
    data = tiny_experiment()
    data["experiment"]["pose"]["pose_hypotheses"] = 105  # more than the 104 coarse hypotheses
    res = experiment(write_manifest(tmp_path / "c2.yaml", data), tmp_path / "c2")
    assert res.returncode == 2 and "experiment.pose.pose_hypotheses" in res.stderr and "105" in res.stderr
    data = tiny_experiment()
    data["experiment"]["pretrain"]["source"] = "real"
    res = experiment(write_manifest(tmp_path / "d.yaml", data), tmp_path / "d")
    assert res.returncode == 2 and "experiment.pretrain.source" in res.stderr and "'real'" in res.stderr
    data = tiny_experiment()
    data["experiment"]["finetune"]["loss_scale"] = "pixels"
    res = experiment(write_manifest(tmp_path / "e.yaml", data), tmp_path / "e")
    assert res.returncode == 2 and "experiment.finetune.loss_scale" in res.stderr and "'pixels'" in res.stderr
    data = tiny_experiment()
    data["experiment"]["finetune"]["lr_decay_at"] = [0.8, 1.5]
    res = experiment(write_manifest(tmp_path / "f.yaml", data), tmp_path / "f")
    assert res.returncode == 2 and "experiment.finetune.lr_decay_at" in res.stderr and "(0, 1)" in res.stderr
    data = tiny_experiment()
    data["experiment"]["finetune"]["lr_decay_at"] = [0.3, 0.6]  # both round to step 1 of 1
    res = experiment(write_manifest(tmp_path / "g.yaml", data), tmp_path / "g")
    assert res.returncode == 2 and "experiment.finetune.lr_decay_at" in res.stderr and "coarse_steps 1" in res.stderr
    data = tiny_experiment()
    data["experiment"]["finetune"]["render_input"] = "rgb"  # fewer channels than the pretrained networks'
    res = experiment(write_manifest(tmp_path / "h.yaml", data), tmp_path / "h")
    assert res.returncode == 2 and "experiment.finetune.render_input" in res.stderr and "'rgb+normals'" in res.stderr
    data["experiment"]["finetune"]["render_input"] = "normals"
    res = experiment(write_manifest(tmp_path / "i.yaml", data), tmp_path / "i")
    assert res.returncode == 2 and "experiment.finetune.render_input" in res.stderr and "'normals'" in res.stderr
    # what `pose train` refused only after the build and the NeRFs had run
    for name, (key, value) in {"j": ("backbone", "resnet9000"), "k": ("threads", -1), "l": ("crop", [8, 8]),
                               "m": ("device", "tpu")}.items():
        data = tiny_experiment()
        data["experiment"]["pose"][key] = value
        res = experiment(write_manifest(tmp_path / f"{name}.yaml", data), tmp_path / name)
        assert res.returncode == 2 and f"experiment.pose.{key}" in res.stderr, res.stderr
        assert len(res.stderr.strip().splitlines()) == 1
    assert not any((tmp_path / d).exists() for d in "abcdefghijklm")


def test_stage_keys_leave_unset_loss_fields_out():
    """Experiments written before loss_scale / rotation_weight / lr_decay_at existed keep their step
    keys; the coarse network's key ignores the refiner's loss settings."""
    from nerfpose.experiment.config import StageSpec

    old_fields = {"split", "renderer", "coarse_steps", "refiner_steps", "source", "synthetic_fraction"}
    plain = StageSpec("train_pbr", "nerf", 100, 100)
    assert set(plain.key_inputs("refiner")) == set(plain.key_inputs("coarse")) == old_fields
    tuned = StageSpec("train_pbr", "nerf", 100, 100, loss_scale="balanced", rotation_weight=3.0)
    assert tuned.key_inputs("coarse") == plain.key_inputs("coarse")
    assert tuned.key_inputs("refiner") == {**plain.key_inputs("refiner"), "loss_scale": "balanced", "rotation_weight": 3.0}
    decayed = StageSpec("train_pbr", "nerf", 100, 40, lr_decay_at=(0.75,))
    for net in ("coarse", "refiner"):
        assert decayed.key_inputs(net) == {**plain.key_inputs(net), "refiner_steps": 40, "lr_decay_at": (0.75,), "lr_decay": 0.1}
    assert decayed.decay_steps("coarse") == [75] and decayed.decay_steps("refiner") == [30]
    normals = StageSpec("train_pbr", "nerf", 100, 100, render_input="rgb+normals")
    for net in ("coarse", "refiner"):
        assert normals.key_inputs(net) == {**plain.key_inputs(net), "render_input": "rgb+normals"}


def test_dry_run_lists_done_steps_and_estimates_the_rest(reference, tmp_path, capsys):
    from nerfpose.cli import main

    manifest, ref = reference
    assert main(["experiment", str(manifest), "--out", str(ref), "--dry-run"]) == 0
    lines = capsys.readouterr().out.splitlines()
    rows = {ln.split()[0]: ln for ln in lines[1:-1]}
    assert list(rows) == ["build", "nerf", "pretrain_coarse", "pretrain_refiner", "finetune_coarse", "finetune_refiner",
                          "estimate_mesh_pretrained", "estimate_nerf_pretrained", "estimate_nerf_finetuned"]
    assert all(" done " in ln for ln in rows.values())
    fresh = tmp_path / "fresh"
    assert main(["experiment", str(manifest), "--out", str(fresh), "--dry-run"]) == 0
    lines = capsys.readouterr().out.splitlines()
    build = next(ln for ln in lines if ln.startswith("build "))
    assert "to run" in build and "farm jobs" in build
    assert not fresh.exists()  # a dry run writes nothing
