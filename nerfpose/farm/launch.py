"""Job processes: forks of a warm server that imported the heavy modules once, or fresh interpreters.

Every farm job and every step of an experiment is a process of its own (a crash or a kill takes
down one job; a killed parent takes its children with it). A fresh interpreter, though, pays
seconds of imports on a 2-core machine before any work: torch ~3.5 s and ``torch._dynamo`` ~3 s
(pulled in by the first ``torch.optim`` optimiser and by ``torchvision.ops``) for a NeRF job or a
pose step, numpy, scipy and trimesh ~1.5 s for a Blender job; often more than a small job's own
work. So jobs are started as forks of CPython's multiprocessing *fork server*, preloaded with
those modules: a single-threaded process that only imported and never ran them (no torch thread
pool, no CUDA context), which is what makes forking it safe. Each fork is still a separate
process with its own log, exit code and environment, and it dies with the process that launched
it; only the imports are shared.

A process has one fork server (CPython's is a singleton) of one *family*, fixed by its first job
or by ``use_family``: ``nerf`` or ``pose`` (torch; NeRF jobs and pose steps fork from either), or
``blender`` (never bpy, which starts threads when imported and so is imported by each child, nor
torch, whose globally loaded libraries must not meet Blender's). A job of another family than
the server's gets a fresh interpreter, as it does where a fork server cannot be used: outside
Linux, inside a daemonic process (a Dask worker), or when ``NERFPOSE_FRESH_INTERPRETER=1`` asks
for it.

An entry module has ``main(argv) -> int``; a fresh interpreter runs it as ``python -m module``.
The launching program's main module must be import-safe (``if __name__ == "__main__":``), as for
any multiprocessing start method other than fork.
"""

from __future__ import annotations

import ctypes
import importlib
import multiprocessing
import os
import signal
import subprocess
import sys
import threading
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[2]
# What a fork server imports once, per family (an import that fails is skipped by multiprocessing):
# the least that saves a NeRF job its imports (more would cost a one-job `nerf train-all` more than
# a fresh interpreter), more for the pose steps, and the Blender jobs' own.
_NERF = ("torch", "torch._dynamo", "torch.optim", "nerfpose.nerf.trainer", "nerfpose.nerf.train_job")
FAMILIES: dict[str, tuple[str, ...]] = {
    "nerf": _NERF,
    "pose": _NERF + ("torchvision", "trimesh", "nerfpose.cli", "nerfpose.pose.cli", "nerfpose.pose.training",
                     "nerfpose.pose.estimation"),
    "blender": ("numpy", "scipy.spatial", "trimesh", "yaml", "PIL.Image", "OpenEXR", "nerfpose.formats.bop",
                "nerfpose.formats.images", "nerfpose.formats.nerf_capture", "nerfpose.farm.plan_scenes",
                "nerfpose.farm.exposure", "nerfpose.spec.shaders", "nerfpose.spec.seeding"),
}
# The server families a job of each family may fork from (torch jobs from either torch server).
_RUNS_ON = {"nerf": {"nerf", "pose"}, "pose": {"pose", "nerf"}, "blender": {"blender"}}
FRESH_ENV = "NERFPOSE_FRESH_INTERPRETER"


def die_with_parent() -> None:
    """Child-side: get SIGKILL when the parent process dies, so no orphan keeps working."""
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def child_env() -> dict[str, str]:
    """A job's environment: ours, with the repository first on PYTHONPATH (blender_jobs, nerfpose)."""
    return {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [str(REPO_ROOT), os.environ.get("PYTHONPATH")]))}


def fork_server_usable() -> bool:
    return (sys.platform.startswith("linux") and os.environ.get(FRESH_ENV, "") in ("", "0")
            and not multiprocessing.current_process().daemon)


_family: str | None = None  # this process's fork server family, once chosen
_context = None


def use_family(family: str) -> bool:
    """Choose this process's fork server family, unless one is chosen already; True when a job of
    ``family`` may fork from the process's server. Starts nothing."""
    global _family
    if family not in FAMILIES:
        raise ValueError(f"unknown fork server family {family!r} (known: {sorted(FAMILIES)})")
    if _family is None:
        _family = family
    return _family in _RUNS_ON[family]


def _fork_server():
    """The process's fork server, started on first use (it imports in the background)."""
    global _context
    if _context is None:
        from multiprocessing import forkserver

        ctx = multiprocessing.get_context("forkserver")
        ctx.set_forkserver_preload(list(FAMILIES[_family]))
        forkserver.ensure_running()
        _context = ctx
    return _context


def _die_with_launcher() -> None:
    """In the forked child: die at once when the process that launched us dies.

    Our parent is the fork server, not the launcher. The launcher holds the write end of the pipe
    multiprocessing hands us as ``parent_process().sentinel``: it reads EOF the moment the
    launcher is gone, and a watcher thread then kills us (the fork server's own exit would take
    seconds, long enough for a restarted run to meet its predecessor's orphan). The
    death-with-parent signal still covers the fork server dying.
    """
    from multiprocessing import forkserver
    from multiprocessing.connection import wait

    die_with_parent()
    # Every fork inherits the write end of the server's "alive" pipe (so that it could start forks
    # of its own); holding it would keep the server running after the launcher died: close it.
    alive = forkserver._forkserver._forkserver_alive_fd
    if alive is not None:
        os.close(alive)
        forkserver._forkserver._forkserver_alive_fd = None
    sentinel = multiprocessing.parent_process().sentinel

    def watch() -> None:
        wait([sentinel])
        os.kill(os.getpid(), signal.SIGKILL)

    threading.Thread(target=watch, name="die-with-launcher", daemon=True).start()


def _child_main(module: str, argv: list[str], log: str, cwd: str, env: dict) -> None:
    """In the forked child: the launcher's environment and folder as a fresh interpreter would have
    them, output appended to the log, then the module's ``main(argv)``."""
    _die_with_launcher()
    for stream in (sys.stdout, sys.stderr):
        stream.flush()
    fd = os.open(log, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
    os.dup2(fd, 1)
    os.dup2(fd, 2)
    os.close(fd)
    for stream in (sys.stdout, sys.stderr):
        stream.reconfigure(line_buffering=True)  # a killed job's log keeps what it printed
    os.environ.clear()
    os.environ.update(env)
    os.chdir(cwd)
    if cwd not in sys.path:  # as PYTHONPATH gives a fresh interpreter
        sys.path.insert(0, cwd)
    sys.argv = [module, *argv]
    sys.exit(importlib.import_module(module).main(argv))


class JobProcess:
    """A started job: ``wait(timeout)`` (raises subprocess.TimeoutExpired), ``poll()``, ``kill()``;
    return codes as subprocess's (negative: killed by that signal)."""

    def __init__(self, module: str, argv: list[str], log: Path, family: str | None = None):
        """``family``: the fork server family the job may start from (``None``: a fresh interpreter)."""
        log = Path(log)
        env = child_env()
        self.warm = family is not None and fork_server_usable() and use_family(family)
        if self.warm:
            self._proc = _fork_server().Process(target=_child_main, args=(module, list(argv), str(log), str(REPO_ROOT), env),
                                                name=f"{module} {' '.join(argv)[:60]}")
            self._proc.start()
        else:
            with open(log, "a") as fh:
                self._proc = subprocess.Popen([sys.executable, "-m", module, *argv], stdout=fh, stderr=subprocess.STDOUT,
                                              env=env, cwd=REPO_ROOT,
                                              preexec_fn=die_with_parent if sys.platform.startswith("linux") else None)

    @property
    def pid(self) -> int:
        return self._proc.pid

    def poll(self) -> int | None:
        return self._proc.exitcode if self.warm else self._proc.poll()

    def wait(self, timeout: float | None = None) -> int:
        if not self.warm:
            return self._proc.wait(timeout=timeout)
        self._proc.join(timeout)
        if self._proc.exitcode is None:
            raise subprocess.TimeoutExpired(self._proc.name, timeout)
        return self._proc.exitcode

    def kill(self) -> None:
        if self.poll() is None:
            self._proc.kill()


def run_module(module: str, argv: list[str], log: Path, family: str | None = "pose") -> int:
    """Run ``module``'s ``main(argv)`` in a child process with its output appended to ``log``;
    returns its exit code (the child is killed if we are interrupted)."""
    proc = JobProcess(module, argv, log, family)
    try:
        return proc.wait()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
