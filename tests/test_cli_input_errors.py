"""Command-line input errors exit 2 with one line naming the option or path, before anything is
written.

Numeric options out of range are refused before anything is loaded. argparse's float() takes 'nan' and 'inf'; before these checks a
negative --retries ended a build with a traceback, --visib-gt-min nan scored every estimate as a
false positive, and nerf train --minutes nan trained nothing and saved the untrained model."""

from __future__ import annotations

import pytest

from conftest import REPO
from nerfpose.cli import main

SMOKE = str(REPO / "manifests" / "smoke.yaml")

CASES = [  # (argv after `nerfpose`, with OUT for the output folder; text the error must contain)
    (["dataset", "build", SMOKE, "--out", "OUT", "--retries", "-1"], "--retries -1: expected an integer >= 0"),
    (["dataset", "build", SMOKE, "--out", "OUT", "--workers", "0"], "--workers 0: expected an integer >= 1"),
    (["dataset", "build", SMOKE, "--out", "OUT", "--timeout", "nan"], "--timeout nan: expected a finite number of seconds > 0"),
    (["dataset", "build", SMOKE, "--out", "OUT", "--timeout", "-5"], "--timeout -5.0: expected a finite number of seconds > 0"),
    (["nerf", "train", "--dataset", "OUT", "--object", "1", "--minutes", "nan"], "--minutes nan: expected a finite number > 0"),
    (["nerf", "train", "--dataset", "OUT", "--object", "1", "--steps", "-3"], "--steps -3: expected an integer >= 0"),
    (["nerf", "train-all", "--dataset", "OUT", "--timeout", "inf"], "--timeout inf: expected a finite number > 0"),
    (["nerf", "train-all", "--dataset", "OUT", "--threads", "0"], "--threads 0: expected an integer >= 1"),
    (["nerf", "render", "--checkpoint", "OUT", "--out", "OUT", "--orbit", "2", "--elevation", "nan"],
     "--elevation nan: expected a finite number within [-90, 90]"),
    (["nerf", "render", "--checkpoint", "OUT", "--out", "OUT", "--orbit", "2", "--distance", "-1"],
     "--distance -1.0: expected a finite number > 0"),
    (["nerf", "render", "--checkpoint", "OUT", "--out", "OUT", "--orbit", "-2"], "--orbit -2: expected an integer >= 0"),
    (["eval", "--dataset", "OUT", "--split", "test", "--out", "OUT", "--visib-gt-min", "nan", "OUT/results.csv"],
     "--visib-gt-min nan: expected a visible fraction in [0, 1]"),
    (["eval", "--dataset", "OUT", "--split", "test", "--out", "OUT", "--visib-gt-min", "2", "OUT/results.csv"],
     "--visib-gt-min 2.0: expected a visible fraction in [0, 1]"),
]


@pytest.mark.parametrize("argv,expected", CASES, ids=[" ".join(c[0][:2] + c[0][-2:]) for c in CASES])
def test_out_of_range_option_exits_2_naming_it(tmp_path, capsys, argv, expected):
    out = tmp_path / "out"
    argv = [a.replace("OUT", str(out)) for a in argv]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and expected in err, err
    assert not out.exists()


@pytest.mark.parametrize("argv", [
    ["dataset", "build", SMOKE, "--out", "FILE"],
    ["pose", "train", "--dataset", "DATA", "--stage", "refiner", "--renderer", "mesh", "--out", "FILE", "--steps", "0",
     "--crop", "32", "24", "--quiet"],
    ["nerf", "train", "--dataset", "DATA", "--object", "1", "--out", "FILE", "--steps", "0", "--quiet"],
], ids=["dataset build", "pose train", "nerf train"])
def test_an_output_folder_that_is_a_file_exits_2_naming_it(smoke_build, tmp_path, capsys, argv):
    """Each verb made its output folder with mkdir and let FileExistsError through as a traceback."""
    blocker = tmp_path / "a_file"
    blocker.write_text("in the way\n")
    argv = [str(blocker) if a == "FILE" else str(smoke_build) if a == "DATA" else a for a in argv]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and f"{blocker}: exists and is not a folder" in err, err
    assert blocker.read_text() == "in the way\n" and sorted(p.name for p in tmp_path.iterdir()) == ["a_file"]


def test_status_verify_and_stats_take_the_manifest_for_its_output(smoke_build, tmp_path, capsys):
    """`dataset status MANIFEST` said "no build was started in this folder": the verbs that read an
    output folder now also take the manifest it was built from (its `output`)."""
    import yaml

    data = yaml.safe_load((REPO / "manifests" / "smoke.yaml").read_text())
    data["output"] = str(smoke_build)
    manifest = tmp_path / "smoke_here.yaml"
    manifest.write_text(yaml.safe_dump(data, sort_keys=False))
    for verb in ("status", "verify"):
        assert main(["dataset", verb, str(smoke_build)]) == 0
        by_folder = capsys.readouterr().out
        assert main(["dataset", verb, str(manifest)]) == 0
        assert capsys.readouterr().out == by_folder


@pytest.mark.parametrize("extra,expected", [
    (["--refiner", "NOWHERE"], "NOWHERE: no such pose checkpoint"),
    (["--refiner", "NOWHERE", "--device", "tpu"], "--device 'tpu': expected auto, cpu, cuda or cuda:N"),
    (["--iterations", "0"], "--iterations 0: expected at least 1"),
    (["--final-translation-refiner", "NOWHERE"], "NOWHERE: no such pose checkpoint"),
    (["--final-iterations", "2"], "with --final-refiner or --final-translation-refiner"),
])
def test_pose_benchmark_refuses_bad_checkpoints_and_devices_before_writing(smoke_build, tmp_path, capsys, extra, expected):
    """benchmarks/pose.py raised a PoseInputError traceback after making its work folder."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("pose_benchmark", REPO / "benchmarks" / "pose.py")
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    extra = [str(tmp_path / "nowhere") if a == "NOWHERE" else a for a in extra]
    out = tmp_path / "report" / "pose.json"
    assert bench.main(["--dataset", str(smoke_build), "--parts", "a", "--out", str(out), *extra]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and expected.replace("NOWHERE", str(tmp_path / "nowhere")) in err, err
    assert not (tmp_path / "report").exists()
