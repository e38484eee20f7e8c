"""Job processes (nerfpose/farm/launch.py): a fork of the warm server behaves as a fresh interpreter
(exit code, output, folder, environment), fails alone, and dies with the process that launched it."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from conftest import REPO
from nerfpose.farm import launch

# Builds in this test process fork their Blender jobs from a "blender" server: the probes use it too
# (a process has one server; a job of another family than the process's starts fresh, see below).
FAMILY = "blender"


def _state(pid: int) -> str | None:
    """The process's state letter (Z: exited, not yet reaped), or None once it is gone."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return None


@pytest.mark.parametrize("warm", [True, False])
def test_child_sees_what_a_fresh_interpreter_would(tmp_path, monkeypatch, warm):
    monkeypatch.setenv("NERFPOSE_PROBE", f"set after the server started, warm={warm}")
    log = tmp_path / "job.log"
    log.write_text("header\n")
    proc = launch.JobProcess("tests.launch_probe", ["echo", "7"], log, FAMILY if warm else None)
    assert proc.warm is (warm and launch.fork_server_usable() and launch.use_family(FAMILY))
    assert proc.wait(timeout=120) == 7
    lines = log.read_text().splitlines()
    assert lines[0] == "header" and "to stderr" in lines  # appended, stderr into the same log
    seen = json.loads(next(ln for ln in lines if ln.startswith("{")))
    assert seen["argv"] == ["echo", "7"] and seen["cwd"] == str(REPO) and seen["pid"] == proc.pid != os.getpid()
    assert seen["probe_env"] == f"set after the server started, warm={warm}"


def test_failing_child_gives_exit_code_1_and_its_traceback(tmp_path):
    log = tmp_path / "job.log"
    assert launch.run_module("tests.launch_probe", ["raise"], log, FAMILY) == 1
    assert "ValueError: the probe failed on purpose" in log.read_text()
    # the server is unharmed: the next job runs
    assert launch.run_module("tests.launch_probe", ["echo", "0"], tmp_path / "next.log", FAMILY) == 0


def test_fresh_interpreter_can_be_asked_for(tmp_path, monkeypatch):
    monkeypatch.setenv(launch.FRESH_ENV, "1")
    assert not launch.fork_server_usable()
    proc = launch.JobProcess("tests.launch_probe", ["echo", "5"], tmp_path / "job.log", FAMILY)
    assert not proc.warm and proc.wait(timeout=120) == 5


def test_timeout_and_kill(tmp_path):
    proc = launch.JobProcess("tests.launch_probe", ["sleep"], tmp_path / "job.log", FAMILY)
    with pytest.raises(subprocess.TimeoutExpired):
        proc.wait(timeout=0.5)
    assert proc.poll() is None
    proc.kill()
    assert proc.wait(timeout=30) == -signal.SIGKILL


@pytest.mark.skipif(not launch.fork_server_usable(), reason="no fork server on this platform")
def test_killed_launcher_takes_its_warm_child_and_the_server_with_it(tmp_path):
    log = tmp_path / "job.log"
    launcher = subprocess.Popen(
        [sys.executable, "-c", "import sys, time\nfrom nerfpose.farm import launch\n"
         f"p = launch.JobProcess('tests.launch_probe', ['sleep'], {str(log)!r}, 'blender')\nassert p.warm\n"
         "print(p.pid, flush=True)\ntime.sleep(600)\n"],
        cwd=REPO, stdout=subprocess.PIPE, text=True)
    child = int(launcher.stdout.readline().split()[0])
    t0 = time.monotonic()
    while "sleeping" not in (log.read_text() if log.is_file() else ""):  # the child runs its main
        assert time.monotonic() - t0 < 120 and launcher.poll() is None
        time.sleep(0.05)
    server = int(Path(f"/proc/{child}/stat").read_text().rsplit(")", 1)[1].split()[1])  # its parent
    assert server != launcher.pid and _state(server) not in (None, "Z")
    launcher.send_signal(signal.SIGKILL)
    launcher.wait()
    t0 = time.monotonic()
    while _state(child) not in (None, "Z") or _state(server) not in (None, "Z"):
        assert time.monotonic() - t0 < 10, f"child {_state(child)}, server {_state(server)} after the launcher was killed"
        time.sleep(0.02)


def test_one_family_per_process_the_others_start_fresh(tmp_path):
    """A process's first family sticks; a job of another family gets a fresh interpreter."""
    script = ("import sys\nfrom nerfpose.farm import launch\n"
              f"a = launch.JobProcess('tests.launch_probe', ['echo', '0'], {str(tmp_path / 'a.log')!r}, 'blender')\n"
              f"b = launch.JobProcess('tests.launch_probe', ['echo', '0'], {str(tmp_path / 'b.log')!r}, 'nerf')\n"
              "print(a.warm, b.warm, a.wait(120), b.wait(120), launch.use_family('pose'))\n")
    res = subprocess.run([sys.executable, "-c", script], cwd=REPO, capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    assert res.stdout.split() == [str(launch.fork_server_usable()), "False", "0", "0", "False"]
    with pytest.raises(ValueError, match="unknown fork server family 'gpu'"):
        launch.use_family("gpu")


def test_a_script_without_a_main_guard_gets_a_reason_that_says_so(tmp_path):
    """A fork re-runs the launching script's top-level code (multiprocessing's start-up), which
    fails before the job writes a byte: the failure record says what to change, not just "exit 1"."""
    script = tmp_path / "unguarded.py"
    script.write_text(
        "import json, sys\n"
        f"sys.path.insert(0, {str(REPO)!r})\n"
        "from nerfpose.farm.jobs import Job\n"
        "from nerfpose.farm.run import run_job\n"
        "job = Job('probe/one', 'drop_scene', ('probe/one',), {}, 'x' * 64, 0)\n"
        f"print(json.dumps(run_job({str(tmp_path / 'out')!r}, job, retries=0).reason))\n")
    env = {k: v for k, v in os.environ.items() if k != launch.FRESH_ENV}
    out = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=300, env=env, cwd=tmp_path)
    reason = json.loads(out.stdout.strip().splitlines()[-1])
    assert reason.startswith("exit code 1; the job's process died before it started")
    assert 'if __name__ == "__main__":' in reason and launch.FRESH_ENV in reason
    assert "An attempt has been made to start a new process" in out.stderr  # multiprocessing's own word
