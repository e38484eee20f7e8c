"""One farm job: train the NeRF of one captured object, then score it on the capture's test views.

Run as ``python -m nerfpose.nerf.train_job SPEC.json`` by the farm runner (nerfpose/farm/run.py),
one process per object, exactly like the Blender jobs: the spec file holds ``{"spec": ...,
"spec_hash": ..., "run": {"work_dir", "out_root", "threads", "gpu_index"}}``. The job writes
``<work_dir>/nerf/obj_<id:06d>/`` (``checkpoint.pt``, ``config.json``, ``train_result.json``) and ends it
with the ``_complete.json`` marker holding the spec hash; the runner renames the folder into
``<out_root>/nerf/obj_<id:06d>/``, the default run folder of ``nerfpose nerf train``.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

MARKER = "_complete.json"
RESULT = "train_result.json"  # steps, training time, test PSNR (read into nerf/index.json)


def log(msg: str) -> None:
    print(f"[nerf_train] {msg}", flush=True)


def _device(gpu_index: int | None) -> str:
    import torch

    if not torch.cuda.is_available():
        return "cpu"
    # a worker slot owns one GPU (modulo the GPUs present), as for the Blender jobs
    return f"cuda:{(gpu_index or 0) % torch.cuda.device_count()}"


def run(spec: dict, spec_hash: str, run_cfg: dict) -> Path:
    import torch

    from ..data.index import DatasetIndex
    from ..data.nerf_rays import load_views
    from .config import NerfConfig
    from .trainer import NerfTrainer

    if run_cfg.get("threads"):
        torch.set_num_threads(int(run_cfg["threads"]))
    out_root = Path(run_cfg["out_root"])
    run_dir = Path(run_cfg["work_dir"]) / spec["outputs"][0]
    run_dir.mkdir(parents=True, exist_ok=True)
    index = DatasetIndex.load(out_root)
    obj = int(spec["object_id"])
    cfg = NerfConfig.from_dict(spec["config"])
    train = load_views(index, obj, "train", load_depth=False)
    test = load_views(index, obj, "test", load_depth=False)
    meta = {"dataset": str(index.root), "object_id": obj, "capture": spec["capture"], "job_id": spec["job_id"],
            "spec_hash": spec_hash}
    trainer = NerfTrainer(cfg, train, test, device=_device(run_cfg.get("gpu_index")), meta=meta)
    (run_dir / "config.json").write_text(json.dumps(cfg.to_dict(), indent=2) + "\n")
    log(f"object {obj}: {len(train)} train views, {trainer.n_rays_pool} rays, {cfg.train.steps} steps on {trainer.device}, "
        f"{torch.get_num_threads()} torch thread(s)")
    t0 = time.perf_counter()
    trainer.train(steps=cfg.train.steps, out_dir=run_dir, progress=False,
                  on_eval=lambda s, t, p: log(f"step {s} ({t:.0f} s): test PSNR {p:.2f} dB"))
    res = trainer.evaluate()  # every test view: the figure the NeRF index records
    result = {"object_id": obj, "steps": trainer.step, "train_seconds": round(trainer.train_seconds, 3),
              "test_psnr": round(float(res.mean_psnr), 4), "test_views": len(res.psnr), "device": str(trainer.device),
              "history": trainer.history}
    (run_dir / RESULT).write_text(json.dumps(result, indent=1) + "\n")
    (run_dir / "timings.json").write_text(json.dumps({"job_id": spec["job_id"], "seconds": time.perf_counter() - t0}) + "\n")
    log(f"done: step {trainer.step}, {trainer.train_seconds:.1f} s of training, test PSNR {res.mean_psnr:.2f} dB "
        f"over {len(res.psnr)} views")
    (run_dir / MARKER).write_text(json.dumps({"job_id": spec["job_id"], "spec_hash": spec_hash}) + "\n")
    return run_dir


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    job = json.loads(Path(argv[0]).read_text())
    run(job["spec"], job["spec_hash"], job["run"])
    return 0


if __name__ == "__main__":
    sys.exit(main())
